//! Writing a bundle: the ONNX files, then `bundle.json` with their hashes.
//!
//! The synthetic bundle and the trainer's exporter both write through
//! [`write()`], so every bundle this repository makes names and orders its
//! files the same way.

use std::path::{Path, PathBuf};

use super::interface::real_inputs;
use super::manifest::{
    MANIFEST_FILE, Manifest, NetworkId, NetworkSpec, check_file_name, sha256_hex,
};
use super::networks::Networks;
use crate::onnx::proto::{ModelProto, encode_model};
use crate::{Error, Result};

/// File name of a network inside a bundle written by [`write()`].
pub fn file_name(id: NetworkId) -> String {
    format!("{}.onnx", id.name())
}

/// Writes `models` into `dir` (created if needed; files there are replaced),
/// each as [`file_name`] in [`NetworkId::ALL`] order, then `bundle.json`:
/// `manifest` with its `networks` set to the entries of the files written.
/// Returns that manifest.
pub fn write(dir: &Path, manifest: &Manifest, models: &Networks<ModelProto>) -> Result<Manifest> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut manifest = manifest.clone();
    manifest.networks = Networks::new();
    for (id, model) in models.iter() {
        let entry = NetworkSpec::write_model(dir, &file_name(id), model)?;
        manifest.networks.set(id, Some(entry));
    }
    manifest.write(dir)?;
    Ok(manifest)
}

impl NetworkSpec {
    /// Serialises `model` to `dir/file` and returns its entry: the sha256 of
    /// the bytes written, and the graph's real inputs (those that are not
    /// initializers) and outputs in graph order. Writers that build their
    /// graphs with the inputs in runtime order (as [`crate::onnx::mlp`]
    /// does) thus never list names by hand.
    pub fn write_model(dir: &Path, file: &str, model: &ModelProto) -> Result<NetworkSpec> {
        check_file_name(file)
            .map_err(|msg| Error::invalid(format!("network file `{file}`"), msg))?;
        let graph = model.graph.as_ref().ok_or_else(|| {
            Error::invalid(format!("network file `{file}`"), "model has no graph")
        })?;
        let bytes = encode_model(model);
        let path = dir.join(file);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
        std::fs::write(&path, &bytes).map_err(|e| Error::io(&path, e))?;
        Ok(NetworkSpec {
            file: file.into(),
            sha256: sha256_hex(&bytes),
            inputs: real_inputs(graph).map(|v| v.name.clone()).collect(),
            outputs: graph.output.iter().map(|v| v.name.clone()).collect(),
        })
    }
}

impl Manifest {
    /// Validates, then writes `dir/bundle.json`; returns its path. Write the
    /// network files first ([`NetworkSpec::write_model`]) so their hashes are
    /// known.
    pub fn write(&self, dir: &Path) -> Result<PathBuf> {
        let file = dir.join(MANIFEST_FILE);
        self.validate(&file)?;
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        std::fs::write(&file, self.to_json()).map_err(|e| Error::io(&file, e))?;
        Ok(file)
    }
}
