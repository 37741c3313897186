//! The ONNX side of a bundle's checks: that each graph's inputs and outputs
//! have the names, order, element type and sizes its manifest entry and the
//! agents' sizes promise.

use std::path::Path;

use super::manifest::{Manifest, NetworkId, NetworkSpec, Port, PortShape};
use crate::onnx::proto::{DeclaredDim, GraphProto, ValueInfoProto, data_type};
use crate::{Error, Result};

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
pub(super) fn check_interface(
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
