//! The MLP itself: layers, activations, input normalisation, the checks a
//! writer relies on, and the f64 reference forward pass tests compare with.

use crate::{Error, Result};

/// Element-wise non-linearity after a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Tanh,
    Relu,
    /// No node at all: the layer's output is used as is.
    Identity,
}

impl Activation {
    pub(super) fn apply(self, v: f64) -> f64 {
        match self {
            Activation::Tanh => v.tanh(),
            Activation::Relu => v.max(0.0),
            Activation::Identity => v,
        }
    }

    pub(super) fn op_type(self) -> Option<&'static str> {
        match self {
            Activation::Tanh => Some("Tanh"),
            Activation::Relu => Some("Relu"),
            Activation::Identity => None,
        }
    }

    /// Orthogonal-init gain that keeps activations' scale roughly constant
    /// through the layer (the usual values for each non-linearity).
    pub(super) fn gain(self) -> f64 {
        match self {
            Activation::Tanh => 5.0 / 3.0,
            Activation::Relu => std::f64::consts::SQRT_2,
            Activation::Identity => 1.0,
        }
    }
}

/// A fully connected layer `y = W x + b`.
#[derive(Clone, Debug, PartialEq)]
pub struct Linear {
    pub in_dim: usize,
    pub out_dim: usize,
    /// Row-major `[out_dim, in_dim]`, the layout of `torch.nn.Linear.weight`,
    /// so the trainer can copy its tensors without transposing.
    pub weight: Vec<f32>,
    /// `[out_dim]`.
    pub bias: Vec<f32>,
}

/// Input normalisation `clip((x - mean) / std, -clip, clip)`.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsNorm {
    pub mean: Vec<f32>,
    /// Strictly positive.
    pub std: Vec<f32>,
    /// Strictly positive.
    pub clip: f32,
}

/// An MLP: optional input normalisation, then linear layers with
/// `hidden_activation` after every layer but the last, which gets
/// `output_activation`.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    pub norm: Option<ObsNorm>,
    pub layers: Vec<Linear>,
    pub hidden_activation: Activation,
    pub output_activation: Activation,
}

impl Mlp {
    /// Size of the input vector (0 for an MLP without layers).
    pub fn in_dim(&self) -> usize {
        self.layers.first().map_or(0, |l| l.in_dim)
    }

    /// Size of the output vector (0 for an MLP without layers).
    pub fn out_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out_dim)
    }

    /// Checks that the sizes chain and every number is usable, so a writer
    /// never emits a graph that ONNX Runtime would reject or that computes
    /// something else than [`Mlp::forward_f64`].
    pub fn validate(&self) -> Result<()> {
        let what = |s: String| format!("mlp: {s}");
        if self.layers.is_empty() {
            return Err(Error::invalid("mlp", "has no layers"));
        }
        for (i, l) in self.layers.iter().enumerate() {
            if l.in_dim == 0 || l.out_dim == 0 {
                return Err(Error::invalid(
                    what(format!("layers[{i}]")),
                    "zero-sized layer",
                ));
            }
            if l.weight.len() != l.in_dim * l.out_dim {
                return Err(Error::invalid(
                    what(format!("layers[{i}].weight")),
                    format!(
                        "has {} values, [out_dim, in_dim] = [{}, {}] needs {}",
                        l.weight.len(),
                        l.out_dim,
                        l.in_dim,
                        l.in_dim * l.out_dim
                    ),
                ));
            }
            if l.bias.len() != l.out_dim {
                return Err(Error::invalid(
                    what(format!("layers[{i}].bias")),
                    format!("has {} values, out_dim is {}", l.bias.len(), l.out_dim),
                ));
            }
            if let Some(j) = l.weight.iter().chain(&l.bias).position(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    what(format!("layers[{i}]")),
                    format!("non-finite parameter at flat index {j}"),
                ));
            }
            if i > 0 && self.layers[i - 1].out_dim != l.in_dim {
                return Err(Error::invalid(
                    what(format!("layers[{i}].in_dim")),
                    format!(
                        "is {}, previous layer outputs {}",
                        l.in_dim,
                        self.layers[i - 1].out_dim
                    ),
                ));
            }
        }
        if let Some(n) = &self.norm {
            let d = self.in_dim();
            if n.mean.len() != d || n.std.len() != d {
                return Err(Error::invalid(
                    what("norm".into()),
                    format!(
                        "mean/std have {}/{} values, input size is {d}",
                        n.mean.len(),
                        n.std.len()
                    ),
                ));
            }
            if let Some(j) = n.mean.iter().position(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    what(format!("norm.mean[{j}]")),
                    "not finite",
                ));
            }
            if let Some(j) = n.std.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(Error::invalid(
                    what(format!("norm.std[{j}]")),
                    format!("{} is not a positive finite number", n.std[j]),
                ));
            }
            if !(n.clip.is_finite() && n.clip > 0.0) {
                return Err(Error::invalid(
                    what("norm.clip".into()),
                    format!("{} is not a positive finite number", n.clip),
                ));
            }
        }
        Ok(())
    }

    /// Reference forward pass of one input vector in f64, independent of the
    /// ONNX graph, for tests to compare ONNX Runtime's f32 results against.
    ///
    /// # Panics
    /// If `x.len() != self.in_dim()`.
    pub fn forward_f64(&self, x: &[f64]) -> Vec<f64> {
        assert_eq!(x.len(), self.in_dim(), "input size");
        let mut h: Vec<f64> = match &self.norm {
            Some(n) => x
                .iter()
                .zip(&n.mean)
                .zip(&n.std)
                .map(|((&v, &m), &s)| {
                    let c = n.clip as f64;
                    ((v - m as f64) / s as f64).clamp(-c, c)
                })
                .collect(),
            None => x.to_vec(),
        };
        let last = self.layers.len().saturating_sub(1);
        for (i, l) in self.layers.iter().enumerate() {
            let act = if i == last {
                self.output_activation
            } else {
                self.hidden_activation
            };
            h = (0..l.out_dim)
                .map(|o| {
                    let row = &l.weight[o * l.in_dim..(o + 1) * l.in_dim];
                    let z = row
                        .iter()
                        .zip(&h)
                        .fold(l.bias[o] as f64, |acc, (&w, &v)| acc + w as f64 * v);
                    act.apply(z)
                })
                .collect();
        }
        h
    }
}
