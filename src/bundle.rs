//! Opening a bundle: `bundle.json` plus its ONNX files (docs/runtime.md, "Bundles").
//!
//! [`Bundle::open`] checks everything that can be checked without running a
//! network — the manifest ([`Manifest::validate`]), where each file really
//! is, its sha256, that it decodes, and that each graph's inputs and outputs
//! have the names, order, element type and sizes the manifest promises —
//! and keeps the decoded models, so no file is read twice and no session is
//! ever built from a bundle that would fail halfway through an attack.

use std::path::{Path, PathBuf};

use crate::manifest::{MANIFEST_FILE, Manifest, NetworkSpec, Port, PortShape, sha256_hex};
use crate::onnx::proto::{
    DeclaredDim, GraphProto, ModelProto, ValueInfoProto, data_type, decode_model,
};
use crate::{Error, Result};

pub use crate::manifest::NetworkId;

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
    networks: Vec<LoadedNetwork>,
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
        let mut networks = Vec::new();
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
            networks.push(LoadedNetwork {
                id,
                spec: spec.clone(),
                path,
                model,
            });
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
        self.networks.iter().find(|n| n.id == id)
    }

    /// Every network the bundle has, in [`NetworkId::ALL`] order.
    pub fn networks(&self) -> impl Iterator<Item = &LoadedNetwork> {
        self.networks.iter()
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

/// A graph's real inputs: `graph.input` minus initializers, which older
/// exporters (IR < 4, and `torch.onnx.export` with `keep_initializers_as_inputs`)
/// also list as inputs.
pub fn real_inputs(graph: &GraphProto) -> impl Iterator<Item = &ValueInfoProto> {
    graph
        .input
        .iter()
        .filter(|v| !graph.initializer.iter().any(|t| t.name == v.name))
}

/// Checks names (count and order), element types and shapes of a graph's
/// inputs and outputs against the manifest entry and the sizes it implies.
fn check_interface(
    id: NetworkId,
    spec: &NetworkSpec,
    manifest: &Manifest,
    graph: &GraphProto,
    path: &Path,
) -> Result<()> {
    let ports = id.ports(&manifest.agents);
    let out_ports: Vec<Port> = ports
        .outputs
        .iter()
        .chain(&ports.optional_outputs)
        .copied()
        .collect();
    let inputs: Vec<&ValueInfoProto> = real_inputs(graph).collect();
    let outputs: Vec<&ValueInfoProto> = graph.output.iter().collect();
    for (kind, one, values, names, ports) in [
        ("inputs", "input", &inputs, &spec.inputs, &ports.inputs[..]),
        ("outputs", "output", &outputs, &spec.outputs, &out_ports[..]),
    ] {
        let err = |field: String, msg: String| Error::Interface {
            file: path.to_path_buf(),
            field,
            msg,
        };
        let field = format!("networks.{id}.{kind}");
        let graph_names: Vec<&str> = values.iter().map(|v| v.name.as_str()).collect();
        if values.len() != names.len() {
            return Err(err(
                field,
                format!(
                    "manifest lists {} {kind} {:?}, the graph has {} {:?}{}",
                    names.len(),
                    names,
                    values.len(),
                    graph_names,
                    if kind == "inputs" {
                        " (initializers excluded)"
                    } else {
                        ""
                    }
                ),
            ));
        }
        for (i, (v, name)) in values.iter().zip(names).enumerate() {
            let field = format!("{field}[{i}]");
            if &v.name != name {
                return Err(err(
                    field,
                    format!(
                        "manifest names `{name}`, graph {one} {i} is `{}` (graph {kind}: {graph_names:?})",
                        v.name
                    ),
                ));
            }
            check_port(v, &ports[i])
                .map_err(|msg| err(field, format!("`{}` ({}): {msg}", v.name, ports[i].role)))?;
        }
    }
    Ok(())
}

fn check_port(v: &ValueInfoProto, port: &Port) -> std::result::Result<(), String> {
    match v.elem_type() {
        Some(data_type::FLOAT) => {}
        Some(t) => return Err(format!("element type is {t}, expected float (1)")),
        None => return Err("declares no tensor type".into()),
    }
    let shape = v.declared_shape().ok_or("declares no shape")?;
    let fixed = |d: &DeclaredDim, n: usize| *d == DeclaredDim::Fixed(n as i64);
    let ok = match (port.shape, shape.as_slice()) {
        (PortShape::Rows(d), [_, x]) => fixed(x, d),
        (PortShape::PerRow, [_, x]) => fixed(x, 1),
        (PortShape::PerRow, [_]) => true,
        (PortShape::RowsOrVector(d), [_, x]) | (PortShape::RowsOrVector(d), [x]) => fixed(x, d),
        _ => false,
    };
    if ok {
        return Ok(());
    }
    let from = if port.size_field.is_empty() {
        String::new()
    } else {
        format!(" ({} from {})", size_of(port.shape), port.size_field)
    };
    Err(format!(
        "shape is {}, expected {}{from}",
        show_shape(&shape),
        port.shape
    ))
}

fn size_of(s: PortShape) -> String {
    match s {
        PortShape::Rows(d) | PortShape::RowsOrVector(d) => d.to_string(),
        PortShape::PerRow => "1".into(),
    }
}

fn show_shape(shape: &[DeclaredDim]) -> String {
    let dims: Vec<String> = shape
        .iter()
        .map(|d| match d {
            DeclaredDim::Fixed(n) => n.to_string(),
            DeclaredDim::Symbolic(s) => s.clone(),
            DeclaredDim::Unknown => "?".into(),
        })
        .collect();
    format!("[{}]", dims.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::proto::ValueInfoProto;

    fn port(shape: PortShape) -> Port {
        Port {
            role: "x",
            shape,
            size_field: "agents.victim.obs_dim",
        }
    }

    fn unknown_batch(d: i64) -> ValueInfoProto {
        let mut v = ValueInfoProto::float_tensor("x", &[Some(1), Some(d)]);
        if let Some(crate::onnx::proto::type_proto::Value::TensorType(t)) =
            v.r#type.as_mut().and_then(|t| t.value.as_mut())
        {
            t.shape.as_mut().unwrap().dim[0].value = None;
        }
        v
    }

    #[test]
    fn batch_dim_may_be_symbolic_unknown_or_fixed() {
        let p = port(PortShape::Rows(5));
        check_port(&ValueInfoProto::float_tensor("x", &[None, Some(5)]), &p).unwrap();
        check_port(&ValueInfoProto::float_tensor("x", &[Some(7), Some(5)]), &p).unwrap();
        let v = unknown_batch(5);
        assert_eq!(show_shape(&v.declared_shape().unwrap()), "[?, 5]");
        check_port(&v, &p).unwrap();
        let e = check_port(&ValueInfoProto::float_tensor("x", &[None, Some(4)]), &p).unwrap_err();
        assert_eq!(
            e,
            "shape is [N, 4], expected [N, 5] (5 from agents.victim.obs_dim)"
        );
        // A symbolic feature size cannot be checked, so it is refused.
        assert!(check_port(&ValueInfoProto::float_tensor("x", &[None, None]), &p).is_err());
        assert!(check_port(&ValueInfoProto::float_tensor("x", &[Some(5)]), &p).is_err());
    }

    #[test]
    fn per_row_and_log_std_shapes() {
        let per_row = port(PortShape::PerRow);
        check_port(
            &ValueInfoProto::float_tensor("v", &[None, Some(1)]),
            &per_row,
        )
        .unwrap();
        check_port(&ValueInfoProto::float_tensor("v", &[None]), &per_row).unwrap();
        assert!(
            check_port(
                &ValueInfoProto::float_tensor("v", &[None, Some(2)]),
                &per_row
            )
            .is_err()
        );
        let ls = port(PortShape::RowsOrVector(3));
        check_port(&ValueInfoProto::float_tensor("l", &[None, Some(3)]), &ls).unwrap();
        check_port(&ValueInfoProto::float_tensor("l", &[Some(3)]), &ls).unwrap();
        assert!(check_port(&ValueInfoProto::float_tensor("l", &[Some(2)]), &ls).is_err());
    }

    #[test]
    fn element_type_and_missing_shape() {
        let p = port(PortShape::Rows(2));
        let mut v = ValueInfoProto::float_tensor("x", &[None, Some(2)]);
        if let Some(crate::onnx::proto::type_proto::Value::TensorType(t)) =
            v.r#type.as_mut().and_then(|t| t.value.as_mut())
        {
            t.elem_type = data_type::DOUBLE;
        }
        assert!(
            check_port(&v, &p)
                .unwrap_err()
                .contains("element type is 11")
        );
        let untyped = ValueInfoProto {
            name: "x".into(),
            ..Default::default()
        };
        assert!(
            check_port(&untyped, &p)
                .unwrap_err()
                .contains("no tensor type")
        );
    }

    #[test]
    fn initializers_listed_as_inputs_are_not_real_inputs() {
        let g = GraphProto {
            input: vec![
                ValueInfoProto::float_tensor("obs", &[None, Some(2)]),
                ValueInfoProto::float_tensor("w", &[Some(2), Some(2)]),
            ],
            initializer: vec![crate::onnx::proto::TensorProto::from_f32(
                "w",
                &[2, 2],
                &[0.0; 4],
            )],
            ..Default::default()
        };
        let names: Vec<_> = real_inputs(&g).map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["obs"]);
    }
}
