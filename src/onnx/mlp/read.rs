//! Reading an MLP back from the graph the writer made.

use super::types::{Activation, Linear, Mlp, ObsNorm};
use crate::onnx::proto::ModelProto;
use crate::{Error, Result};

/// Reads back an MLP that [`Mlp::append_to_graph`] wrote into `model` with
/// `prefix`, from its initializer and node names: how a bundle's networks
/// become trainable again (the trainer imports shipped bundles, so a long
/// training can continue on another machine from what was committed).
/// A graph of another shape is an error naming what is missing.
pub fn read_mlp(model: &ModelProto, prefix: &str) -> Result<Mlp> {
    let what = || {
        format!(
            "MLP `{prefix}` in graph `{}`",
            model.graph.as_ref().map_or("", |g| g.name.as_str())
        )
    };
    let g = model
        .graph
        .as_ref()
        .ok_or_else(|| Error::invalid(what(), "model has no graph"))?;
    let tensor = |name: &str| -> Result<Option<(Vec<usize>, Vec<f32>)>> {
        match g.initializer.iter().find(|t| t.name == name) {
            None => Ok(None),
            Some(t) => {
                let data = t
                    .to_f32()
                    .map_err(|e| Error::invalid(format!("{} initializer `{name}`", what()), e))?;
                Ok(Some((t.dims.iter().map(|&d| d as usize).collect(), data)))
            }
        }
    };
    let activation = |node: &str| -> Result<Activation> {
        match g
            .node
            .iter()
            .find(|n| n.name == node)
            .map(|n| n.op_type.as_str())
        {
            None => Ok(Activation::Identity),
            Some("Tanh") => Ok(Activation::Tanh),
            Some("Relu") => Ok(Activation::Relu),
            Some(op) => Err(Error::invalid(
                what(),
                format!("activation `{op}` of node `{node}` is not one dmat writes"),
            )),
        }
    };
    let norm = match (
        tensor(&format!("{prefix}norm.mean"))?,
        tensor(&format!("{prefix}norm.std"))?,
        tensor(&format!("{prefix}norm.clip_max"))?,
    ) {
        (Some((_, mean)), Some((_, std)), Some((_, clip))) if clip.len() == 1 => Some(ObsNorm {
            mean,
            std,
            clip: clip[0],
        }),
        (None, None, None) => None,
        _ => {
            return Err(Error::invalid(
                what(),
                "incomplete input normalisation (norm.mean, norm.std, norm.clip_max)",
            ));
        }
    };
    let mut layers = Vec::new();
    while let Some((dims, weight)) = tensor(&format!("{prefix}l{}.weight", layers.len()))? {
        let k = layers.len();
        let (_, bias) = tensor(&format!("{prefix}l{k}.bias"))?
            .ok_or_else(|| Error::invalid(what(), format!("layer {k} has a weight but no bias")))?;
        if dims.len() != 2 || bias.len() != dims[0] {
            return Err(Error::invalid(
                what(),
                format!("layer {k}: weight {dims:?}, bias [{}]", bias.len()),
            ));
        }
        layers.push(Linear {
            in_dim: dims[1],
            out_dim: dims[0],
            weight,
            bias,
        });
    }
    if layers.is_empty() {
        return Err(Error::invalid(
            what(),
            format!("no initializer `{prefix}l0.weight`"),
        ));
    }
    let last = layers.len() - 1;
    let mlp = Mlp {
        norm,
        hidden_activation: if last > 0 {
            activation(&format!("{prefix}l0.act"))?
        } else {
            Activation::Tanh
        },
        output_activation: activation(&format!("{prefix}l{last}.act"))?,
        layers,
    };
    mlp.validate()?;
    Ok(mlp)
}
