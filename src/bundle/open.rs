//! Opening a bundle: [`Bundle::open`] checks everything that can be checked
//! without running a network — the manifest ([`Manifest::validate`]), where each file really
//! is, its sha256, that it decodes, and that each graph's inputs and outputs
//! have the names, order, element type and sizes the manifest promises —
//! and keeps the decoded models, so no file is read twice and no session is
//! ever built from a bundle that would fail halfway through an attack.

use std::path::{Path, PathBuf};

use super::interface::check_interface;
use super::manifest::{MANIFEST_FILE, Manifest, NetworkId, NetworkSpec, Networks, sha256_hex};
use crate::onnx::proto::{ModelProto, decode_model};
use crate::{Error, Result};

/// One network of an opened bundle.
#[derive(Clone, Debug)]
pub struct LoadedNetwork {
    pub id: NetworkId,
    /// Its manifest entry.
    pub spec: NetworkSpec,
    /// The bundle folder joined with `spec.file` (the name used in errors).
    pub path: PathBuf,
    /// The decoded model, as read and hashed.
    pub model: ModelProto,
}

/// A validated bundle.
#[derive(Clone, Debug)]
pub struct Bundle {
    pub manifest: Manifest,
    dir: PathBuf,
    networks: Networks<LoadedNetwork>,
}

impl Bundle {
    /// Reads and validates the bundle in `dir`. Each kind of problem is its
    /// own error naming the file and the manifest field; see the module docs
    /// for the order of the checks.
    pub fn open(dir: &Path) -> Result<Bundle> {
        let manifest_path = dir.join(MANIFEST_FILE);
        let text =
            std::fs::read_to_string(&manifest_path).map_err(|e| Error::io(&manifest_path, e))?;
        let manifest = Manifest::from_json(&text, &manifest_path)?;
        let root = dir.canonicalize().map_err(|e| Error::io(dir, e))?;
        let mut networks = Networks::new();
        for id in NetworkId::ALL {
            let Some(spec) = manifest.networks.get(id) else {
                continue; // a missing required network was refused by validate
            };
            let path = dir.join(&spec.file);
            let field = format!("networks.{id}");
            let file_err = |msg: String| Error::Manifest {
                file: manifest_path.clone(),
                field: format!("{field}.file"),
                msg,
            };
            // Canonicalising resolves every symlink on the way, so a link
            // pointing outside the folder is caught however it is nested.
            let real = match path.canonicalize() {
                Ok(p) => p,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                    return Err(file_err(format!(
                        "`{}` does not exist ({})",
                        spec.file,
                        path.display()
                    )));
                }
                Err(e) => return Err(Error::io(&path, e)),
            };
            if !real.starts_with(&root) {
                return Err(file_err(format!(
                    "`{}` resolves to {}, outside the bundle folder {}",
                    spec.file,
                    real.display(),
                    root.display()
                )));
            }
            if !real.is_file() {
                return Err(file_err(format!("`{}` is not a regular file", spec.file)));
            }
            let bytes = std::fs::read(&real).map_err(|e| Error::io(&path, e))?;
            let actual = sha256_hex(&bytes);
            if actual != spec.sha256.to_ascii_lowercase() {
                return Err(Error::ShaMismatch {
                    file: path,
                    field: format!("{field}.sha256"),
                    expected: spec.sha256.clone(),
                    actual,
                });
            }
            let model = decode_model(&bytes).map_err(|e| Error::OnnxDecode {
                file: path.clone(),
                msg: format!("{e} (manifest `{field}`)"),
            })?;
            let graph = model.graph.as_ref().ok_or_else(|| Error::OnnxDecode {
                file: path.clone(),
                msg: format!("the model has no graph (manifest `{field}`)"),
            })?;
            check_interface(id, spec, &manifest, graph, &path)?;
            networks.insert(
                id,
                LoadedNetwork {
                    id,
                    spec: spec.clone(),
                    path,
                    model,
                },
            );
        }
        Ok(Bundle {
            manifest,
            dir: dir.to_path_buf(),
            networks,
        })
    }

    /// The folder the bundle was opened from.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// A network, if the bundle has it (every network but `rs_q` always is).
    pub fn network(&self, id: NetworkId) -> Option<&LoadedNetwork> {
        self.networks.get(id)
    }

    /// Every network the bundle has, in [`NetworkId::ALL`] order.
    pub fn networks(&self) -> impl Iterator<Item = &LoadedNetwork> {
        self.networks.values()
    }

    /// The networks as a table, for lookups by [`NetworkId`].
    pub fn network_table(&self) -> &Networks<LoadedNetwork> {
        &self.networks
    }

    /// See [`Manifest::opponent_indices`].
    pub fn opponent_indices(&self) -> Vec<usize> {
        self.manifest.opponent_indices()
    }

    /// See [`Manifest::attacker_self_indices`].
    pub fn attacker_self_indices(&self) -> Option<Vec<usize>> {
        self.manifest.attacker_self_indices()
    }
}
