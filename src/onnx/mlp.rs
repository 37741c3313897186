//! Multi-layer perceptrons written as ONNX models.
//!
//! This is the one place that knows how an MLP becomes ONNX, shared by the
//! synthetic test bundle and the trainer's exporter, so that what the trainer
//! ships and what the runtime is tested on are the same graphs. The graphs use
//! only `Sub`, `Div`, `Clip`, `Gemm` (`transB = 1`), `Tanh`, `Relu`, `Concat`
//! and `Slice` — ops the runtime's graph tools must support anyway, since a
//! `torch.onnx.export` of the same network produces them.
//!
//! Observation normalisation is part of the graph (docs/runtime.md, "Bundles":
//! graphs take raw observations), so a perturbation expressed in raw units
//! reaches the network exactly as it would in deployment.

use rand::Rng;

use super::proto::{
    AttributeProto, GraphProto, ModelProto, NodeProto, TensorProto, ValueInfoProto,
};
use crate::{Error, Result};

pub use super::proto::{IR_VERSION, OPSET, model_from_graph};

/// Canonical tensor names of the networks dmat writes. Bundles from other
/// exporters may use other names: the manifest lists them.
pub mod names {
    pub const OBS: &str = "obs";
    pub const ACT: &str = "act";
    pub const MEAN: &str = "mean";
    pub const LOG_STD: &str = "log_std";
    pub const VALUE: &str = "value";
    pub const Q: &str = "q";
    pub const OBS_ATT: &str = "obs_att";
    pub const OBS_VIC: &str = "obs_vic";
    pub const ACT_ATT: &str = "act_att";
    pub const ACT_VIC: &str = "act_vic";
    pub const DOBS_ATT: &str = "dobs_att";
    pub const DOBS_VIC: &str = "dobs_vic";
}

/// Element-wise non-linearity after a layer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Tanh,
    Relu,
    /// No node at all: the layer's output is used as is.
    Identity,
}

impl Activation {
    fn apply(self, v: f64) -> f64 {
        match self {
            Activation::Tanh => v.tanh(),
            Activation::Relu => v.max(0.0),
            Activation::Identity => v,
        }
    }

    fn op_type(self) -> Option<&'static str> {
        match self {
            Activation::Tanh => Some("Tanh"),
            Activation::Relu => Some("Relu"),
            Activation::Identity => None,
        }
    }

    /// Orthogonal-init gain that keeps activations' scale roughly constant
    /// through the layer (the usual values for each non-linearity).
    fn gain(self) -> f64 {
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

impl Linear {
    /// A layer with orthogonal weights scaled by `gain` and small uniform
    /// biases. Biases are deliberately non-zero so tests exercise them.
    pub fn random(in_dim: usize, out_dim: usize, gain: f64, rng: &mut impl Rng) -> Linear {
        let weight = orthogonal(out_dim, in_dim, rng)
            .into_iter()
            .map(|v| (v * gain) as f32)
            .collect();
        let bias = (0..out_dim)
            .map(|_| rng.random_range(-0.1f32..0.1f32))
            .collect();
        Linear {
            in_dim,
            out_dim,
            weight,
            bias,
        }
    }
}

impl Mlp {
    /// A randomly initialised MLP with layer sizes `dims` (`[in, hidden..., out]`,
    /// at least two entries), no normalisation, `act` between layers and an
    /// identity output. Weights are orthogonal (gain of `act` for hidden
    /// layers, 1 for the output layer), as in common PPO implementations.
    ///
    /// # Panics
    /// If `dims` has fewer than two entries or a zero entry.
    pub fn random(dims: &[usize], act: Activation, rng: &mut impl Rng) -> Mlp {
        assert!(
            dims.len() >= 2,
            "an MLP needs at least input and output sizes"
        );
        assert!(dims.iter().all(|&d| d > 0), "MLP sizes must be positive");
        let last = dims.len() - 2;
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(i, w)| {
                let gain = if i == last { 1.0 } else { act.gain() };
                Linear::random(w[0], w[1], gain, rng)
            })
            .collect();
        Mlp {
            norm: None,
            layers,
            hidden_activation: act,
            output_activation: Activation::Identity,
        }
    }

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

    /// Appends this MLP's nodes and initializers to `graph`, reading the
    /// `[N, in_dim]` value `input` and producing the `[N, out_dim]` value
    /// `output`. Every internal name starts with `prefix`, so several
    /// networks can live in one graph (the trainer's and the tests' composed
    /// models).
    ///
    /// # Panics
    /// If [`Mlp::validate`] fails: the writers are only ever given networks
    /// the caller built, so an inconsistent one is a programming error.
    pub fn append_to_graph(&self, graph: &mut GraphProto, input: &str, output: &str, prefix: &str) {
        if let Err(e) = self.validate() {
            panic!("cannot write an inconsistent MLP to ONNX: {e}");
        }
        let mut cur = input.to_string();
        if let Some(n) = &self.norm {
            let d = n.mean.len();
            let mean = format!("{prefix}norm.mean");
            let std = format!("{prefix}norm.std");
            let lo = format!("{prefix}norm.clip_min");
            let hi = format!("{prefix}norm.clip_max");
            graph
                .initializer
                .push(TensorProto::from_f32(&mean, &[d], &n.mean));
            graph
                .initializer
                .push(TensorProto::from_f32(&std, &[d], &n.std));
            // Clip's bounds are rank-0 tensors since opset 11.
            graph
                .initializer
                .push(TensorProto::from_f32(&lo, &[], &[-n.clip]));
            graph
                .initializer
                .push(TensorProto::from_f32(&hi, &[], &[n.clip]));
            let centred = format!("{prefix}norm.centred");
            let scaled = format!("{prefix}norm.scaled");
            let clipped = format!("{prefix}norm.out");
            graph.node.push(NodeProto::new(
                "Sub",
                &format!("{prefix}norm.sub"),
                &[&cur, &mean],
                &centred,
                vec![],
            ));
            graph.node.push(NodeProto::new(
                "Div",
                &format!("{prefix}norm.div"),
                &[&centred, &std],
                &scaled,
                vec![],
            ));
            graph.node.push(NodeProto::new(
                "Clip",
                &format!("{prefix}norm.clip"),
                &[&scaled, &lo, &hi],
                &clipped,
                vec![],
            ));
            cur = clipped;
        }
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            let act = if i == last {
                self.output_activation
            } else {
                self.hidden_activation
            };
            let w = format!("{prefix}l{i}.weight");
            let b = format!("{prefix}l{i}.bias");
            graph
                .initializer
                .push(TensorProto::from_f32(&w, &[l.out_dim, l.in_dim], &l.weight));
            graph
                .initializer
                .push(TensorProto::from_f32(&b, &[l.out_dim], &l.bias));
            let pre = if i == last && act.op_type().is_none() {
                output.to_string()
            } else {
                format!("{prefix}l{i}.pre")
            };
            graph.node.push(NodeProto::new(
                "Gemm",
                &format!("{prefix}l{i}.gemm"),
                &[&cur, &w, &b],
                &pre,
                vec![AttributeProto::int("transB", 1)],
            ));
            cur = pre;
            if let Some(op) = act.op_type() {
                let out = if i == last {
                    output.to_string()
                } else {
                    format!("{prefix}l{i}.out")
                };
                graph.node.push(NodeProto::new(
                    op,
                    &format!("{prefix}l{i}.act"),
                    &[&cur],
                    &out,
                    vec![],
                ));
                cur = out;
            }
        }
    }
}

/// A one-input, one-output MLP model `[N, in] -> [N, out]`.
pub fn mlp_model(net: &Mlp, graph_name: &str, input: &str, output: &str) -> ModelProto {
    let mut g = GraphProto {
        name: graph_name.into(),
        input: vec![ValueInfoProto::float_tensor(
            input,
            &[None, Some(net.in_dim() as i64)],
        )],
        output: vec![ValueInfoProto::float_tensor(
            output,
            &[None, Some(net.out_dim() as i64)],
        )],
        ..Default::default()
    };
    net.append_to_graph(&mut g, input, output, "");
    model_from_graph(g)
}

/// Policy: `obs [N, obs_dim] -> mean [N, act_dim]`.
pub fn policy_model(net: &Mlp) -> ModelProto {
    mlp_model(net, "policy", names::OBS, names::MEAN)
}

/// State-value function: `obs [N, obs_dim] -> value [N, 1]`.
///
/// # Panics
/// If `net` does not output exactly one number.
pub fn value_model(net: &Mlp) -> ModelProto {
    assert_eq!(net.out_dim(), 1, "a value network outputs one number");
    mlp_model(net, "value", names::OBS, names::VALUE)
}

/// Action-value function (Robust Sarsa's critic): `obs [N, obs_dim]` and
/// `act [N, act_dim]`, concatenated in that order, `-> q [N, 1]`.
///
/// # Panics
/// If `net`'s sizes disagree with `obs_dim + act_dim -> 1`.
pub fn q_model(net: &Mlp, obs_dim: usize, act_dim: usize) -> ModelProto {
    assert_eq!(net.in_dim(), obs_dim + act_dim, "q network input size");
    assert_eq!(net.out_dim(), 1, "a q network outputs one number");
    let mut g = GraphProto {
        name: "rs_q".into(),
        input: vec![
            ValueInfoProto::float_tensor(names::OBS, &[None, Some(obs_dim as i64)]),
            ValueInfoProto::float_tensor(names::ACT, &[None, Some(act_dim as i64)]),
        ],
        output: vec![ValueInfoProto::float_tensor(names::Q, &[None, Some(1)])],
        ..Default::default()
    };
    g.node.push(NodeProto::new(
        "Concat",
        "concat",
        &[names::OBS, names::ACT],
        "x",
        vec![AttributeProto::int("axis", 1)],
    ));
    net.append_to_graph(&mut g, "x", names::Q, "");
    model_from_graph(g)
}

/// Dynamics model (paper eq. 2–3): inputs `obs_att [N, obs_att]`,
/// `obs_vic [N, obs_vic]`, `act_att [N, act_att]`, `act_vic [N, act_vic]`,
/// concatenated in that order into `net`, whose output is split into
/// `dobs_att [N, obs_att]` and `dobs_vic [N, obs_vic]`.
///
/// # Panics
/// If `net`'s sizes disagree with the four given sizes.
pub fn dynamics_model(
    net: &Mlp,
    obs_att: usize,
    obs_vic: usize,
    act_att: usize,
    act_vic: usize,
) -> ModelProto {
    assert_eq!(
        net.in_dim(),
        obs_att + obs_vic + act_att + act_vic,
        "dynamics input size"
    );
    assert_eq!(net.out_dim(), obs_att + obs_vic, "dynamics output size");
    let dim = |d: usize| [None, Some(d as i64)];
    let mut g = GraphProto {
        name: "dynamics".into(),
        input: vec![
            ValueInfoProto::float_tensor(names::OBS_ATT, &dim(obs_att)),
            ValueInfoProto::float_tensor(names::OBS_VIC, &dim(obs_vic)),
            ValueInfoProto::float_tensor(names::ACT_ATT, &dim(act_att)),
            ValueInfoProto::float_tensor(names::ACT_VIC, &dim(act_vic)),
        ],
        output: vec![
            ValueInfoProto::float_tensor(names::DOBS_ATT, &dim(obs_att)),
            ValueInfoProto::float_tensor(names::DOBS_VIC, &dim(obs_vic)),
        ],
        ..Default::default()
    };
    g.node.push(NodeProto::new(
        "Concat",
        "concat",
        &[
            names::OBS_ATT,
            names::OBS_VIC,
            names::ACT_ATT,
            names::ACT_VIC,
        ],
        "x",
        vec![AttributeProto::int("axis", 1)],
    ));
    net.append_to_graph(&mut g, "x", "delta", "");
    let (a, v) = (obs_att as i64, obs_vic as i64);
    for (tag, start, end, out) in [
        ("att", 0, a, names::DOBS_ATT),
        ("vic", a, a + v, names::DOBS_VIC),
    ] {
        let s = format!("slice_{tag}.starts");
        let e = format!("slice_{tag}.ends");
        let ax = format!("slice_{tag}.axes");
        g.initializer
            .push(TensorProto::from_i64(&s, &[1], &[start]));
        g.initializer.push(TensorProto::from_i64(&e, &[1], &[end]));
        g.initializer.push(TensorProto::from_i64(&ax, &[1], &[1]));
        g.node.push(NodeProto::new(
            "Slice",
            &format!("slice_{tag}"),
            &["delta", &s, &e, &ax],
            out,
            vec![],
        ));
    }
    model_from_graph(g)
}

/// A `[rows, cols]` row-major matrix whose rows (if `rows <= cols`) or
/// columns (otherwise) are orthonormal: Gram–Schmidt on Gaussian vectors,
/// the same distribution as QR-based orthogonal init. Gaussians come from
/// Box–Muller so no extra distribution crate is needed.
fn orthogonal(rows: usize, cols: usize, rng: &mut impl Rng) -> Vec<f64> {
    let (k, n) = if rows <= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    let mut vs: Vec<Vec<f64>> = Vec::with_capacity(k);
    while vs.len() < k {
        let mut v: Vec<f64> = (0..n).map(|_| gaussian(rng)).collect();
        // Two passes of modified Gram–Schmidt keep the result orthogonal to
        // rounding error even for 256-wide layers.
        for _ in 0..2 {
            for u in &vs {
                let dot: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
            }
        }
        let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
        // A (practically impossible) degenerate draw is simply redrawn.
        if norm > 1e-6 {
            v.iter_mut().for_each(|a| *a /= norm);
            vs.push(v);
        }
    }
    let mut m = vec![0.0; rows * cols];
    for (i, v) in vs.iter().enumerate() {
        for (j, &x) in v.iter().enumerate() {
            if rows <= cols {
                m[i * cols + j] = x;
            } else {
                m[j * cols + i] = x;
            }
        }
    }
    m
}

fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]: ln is finite
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A small f64 interpreter of exactly the ops the writers above emit, for
/// tests: an oracle independent of ONNX Runtime that checks the graphs'
/// wiring (names, attribute values, initializer layout) against
/// [`Mlp::forward_f64`].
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

#[cfg(test)]
pub(crate) mod eval {
    use std::collections::HashMap;

    use crate::onnx::proto::{GraphProto, ModelProto};

    /// A dense tensor: shape and row-major values.
    #[derive(Clone, Debug)]
    pub struct T {
        pub shape: Vec<usize>,
        pub data: Vec<f64>,
    }

    impl T {
        pub fn matrix(rows: usize, cols: usize, data: Vec<f64>) -> T {
            assert_eq!(rows * cols, data.len());
            T {
                shape: vec![rows, cols],
                data,
            }
        }

        /// Row `r` of a rank-2 tensor.
        pub fn row(&self, r: usize) -> &[f64] {
            let c = self.shape[1];
            &self.data[r * c..(r + 1) * c]
        }
    }

    fn attr_i(n: &crate::onnx::proto::NodeProto, name: &str, default: i64) -> i64 {
        n.attribute
            .iter()
            .find(|a| a.name == name)
            .map_or(default, |a| a.i)
    }

    /// Broadcasts `b` (rank 0, 1 or equal shape) against rank-2 `a`.
    fn binary(a: &T, b: &T, f: impl Fn(f64, f64) -> f64) -> T {
        let cols = a.shape[1];
        let data = a
            .data
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let y = match b.shape.len() {
                    0 => b.data[0],
                    1 => b.data[i % cols],
                    _ => b.data[i],
                };
                f(x, y)
            })
            .collect();
        T {
            shape: a.shape.clone(),
            data,
        }
    }

    /// Runs `model` on named inputs; returns every graph output by name.
    pub fn run(model: &ModelProto, inputs: &[(&str, T)]) -> HashMap<String, T> {
        let g: &GraphProto = model.graph.as_ref().expect("graph");
        let mut env: HashMap<String, T> = HashMap::new();
        for init in &g.initializer {
            let data = if init.data_type == crate::onnx::proto::data_type::INT64 {
                init.to_i64()
                    .unwrap()
                    .into_iter()
                    .map(|v| v as f64)
                    .collect()
            } else {
                init.to_f32().unwrap().into_iter().map(f64::from).collect()
            };
            let shape = init.dims.iter().map(|&d| d as usize).collect();
            env.insert(init.name.clone(), T { shape, data });
        }
        for (name, t) in inputs {
            env.insert(name.to_string(), t.clone());
        }
        for n in &g.node {
            let x = |i: usize| -> &T {
                env.get(&n.input[i])
                    .unwrap_or_else(|| panic!("node {} reads undefined `{}`", n.name, n.input[i]))
            };
            let out = match n.op_type.as_str() {
                "Sub" => binary(x(0), x(1), |a, b| a - b),
                "Div" => binary(x(0), x(1), |a, b| a / b),
                "Clip" => {
                    let (lo, hi) = (x(1).data[0], x(2).data[0]);
                    binary(x(0), x(1), |a, _| a.clamp(lo, hi))
                }
                "Tanh" => binary(x(0), x(0), |a, _| a.tanh()),
                "Relu" => binary(x(0), x(0), |a, _| a.max(0.0)),
                "Gemm" => {
                    assert_eq!(attr_i(n, "transB", 0), 1, "writer uses transB = 1");
                    assert_eq!(attr_i(n, "transA", 0), 0);
                    let (a, w, b) = (x(0), x(1), x(2));
                    let (rows, k) = (a.shape[0], a.shape[1]);
                    let (out, kw) = (w.shape[0], w.shape[1]);
                    assert_eq!(k, kw, "Gemm inner size in {}", n.name);
                    let mut data = vec![0.0; rows * out];
                    for r in 0..rows {
                        for o in 0..out {
                            data[r * out + o] = b.data[o]
                                + (0..k)
                                    .map(|j| a.data[r * k + j] * w.data[o * k + j])
                                    .sum::<f64>();
                        }
                    }
                    T::matrix(rows, out, data)
                }
                "Concat" => {
                    assert_eq!(attr_i(n, "axis", 0), 1);
                    let parts: Vec<&T> = (0..n.input.len()).map(x).collect();
                    let rows = parts[0].shape[0];
                    let cols: usize = parts.iter().map(|p| p.shape[1]).sum();
                    let mut data = Vec::with_capacity(rows * cols);
                    for r in 0..rows {
                        for p in &parts {
                            data.extend_from_slice(p.row(r));
                        }
                    }
                    T::matrix(rows, cols, data)
                }
                "Slice" => {
                    let (d, s, e, ax) = (x(0), x(1).data[0], x(2).data[0], x(3).data[0]);
                    assert_eq!(ax, 1.0);
                    let (s, e) = (s as usize, e as usize);
                    let rows = d.shape[0];
                    let data = (0..rows).flat_map(|r| d.row(r)[s..e].to_vec()).collect();
                    T::matrix(rows, e - s, data)
                }
                op => panic!("eval: op {op} not emitted by the writers"),
            };
            assert_eq!(n.output.len(), 1);
            env.insert(n.output[0].clone(), out);
        }
        g.output
            .iter()
            .map(|o| (o.name.clone(), env[&o.name].clone()))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::eval::{T, run};
    use super::*;
    use crate::onnx::proto::{DeclaredDim, decode_model, default_opset, encode_model};

    fn rng(seed: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed)
    }

    fn with_norm(mut net: Mlp, rng: &mut ChaCha8Rng) -> Mlp {
        let d = net.in_dim();
        net.norm = Some(ObsNorm {
            mean: (0..d).map(|_| rng.random_range(-1.0..1.0)).collect(),
            std: (0..d).map(|_| rng.random_range(0.3..3.0)).collect(),
            clip: 2.5,
        });
        net
    }

    /// `rows` input vectors with values in [-4, 4], wide enough that some
    /// normalised entries hit the clip bounds.
    fn batch(rows: usize, cols: usize, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
        (0..rows)
            .map(|_| (0..cols).map(|_| rng.random_range(-4.0..4.0)).collect())
            .collect()
    }

    fn to_t(xs: &[Vec<f64>]) -> T {
        T::matrix(xs.len(), xs[0].len(), xs.concat())
    }

    fn assert_close(a: &[f64], b: &[f64], tol: f64) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * (1.0 + y.abs()),
                "index {i}: {x} vs {y}"
            );
        }
    }

    fn is_batch_then(v: &ValueInfoProto, d: i64) -> bool {
        v.elem_type() == Some(crate::onnx::proto::data_type::FLOAT)
            && v.declared_shape()
                == Some(vec![
                    DeclaredDim::Symbolic("N".into()),
                    DeclaredDim::Fixed(d),
                ])
    }

    #[test]
    fn hand_computed_two_layer_net() {
        // x = [1, 2]; norm: ((1-1)/1, (2-0)/0.5) = (0, 4) clipped to (0, 3);
        // layer 0: W = [[1, -1], [0.5, 0.5]], b = [0, 1] -> (-3, 2.5), relu -> (0, 2.5);
        // layer 1: W = [[2, 1]], b = [-1] -> 1.5, identity.
        let net = Mlp {
            norm: Some(ObsNorm {
                mean: vec![1.0, 0.0],
                std: vec![1.0, 0.5],
                clip: 3.0,
            }),
            layers: vec![
                Linear {
                    in_dim: 2,
                    out_dim: 2,
                    weight: vec![1.0, -1.0, 0.5, 0.5],
                    bias: vec![0.0, 1.0],
                },
                Linear {
                    in_dim: 2,
                    out_dim: 1,
                    weight: vec![2.0, 1.0],
                    bias: vec![-1.0],
                },
            ],
            hidden_activation: Activation::Relu,
            output_activation: Activation::Identity,
        };
        assert_eq!(net.forward_f64(&[1.0, 2.0]), vec![1.5]);
        let out = run(
            &value_model(&net),
            &[("obs", T::matrix(1, 2, vec![1.0, 2.0]))],
        );
        assert_eq!(out["value"].data, vec![1.5]);
    }

    #[test]
    fn random_weights_are_orthogonal_and_deterministic() {
        for (rows, cols) in [(8, 5), (5, 8), (6, 6)] {
            let l = Linear::random(cols, rows, 1.0, &mut rng(3));
            assert_eq!(l, Linear::random(cols, rows, 1.0, &mut rng(3)));
            assert_ne!(l, Linear::random(cols, rows, 1.0, &mut rng(4)));
            // W Wᵀ = I when rows <= cols, Wᵀ W = I otherwise.
            let w = |r: usize, c: usize| l.weight[r * cols + c] as f64;
            let (k, n) = if rows <= cols {
                (rows, cols)
            } else {
                (cols, rows)
            };
            for a in 0..k {
                for b in 0..k {
                    let dot: f64 = (0..n)
                        .map(|j| {
                            if rows <= cols {
                                w(a, j) * w(b, j)
                            } else {
                                w(j, a) * w(j, b)
                            }
                        })
                        .sum();
                    let want = if a == b { 1.0 } else { 0.0 };
                    assert!((dot - want).abs() < 1e-5, "{rows}x{cols} ({a},{b}): {dot}");
                }
            }
            assert!(l.bias.iter().all(|b| b.abs() <= 0.1) && l.bias.iter().any(|&b| b != 0.0));
        }
    }

    #[test]
    fn policy_graph_matches_reference() {
        let mut r = rng(7);
        for act in [Activation::Tanh, Activation::Relu, Activation::Identity] {
            let mut net = with_norm(Mlp::random(&[6, 16, 16, 3], act, &mut r), &mut r);
            net.output_activation = act;
            let model = policy_model(&net);
            assert_eq!(model.ir_version, 8);
            assert_eq!(default_opset(&model), Some(17));
            let g = model.graph.as_ref().unwrap();
            assert!(is_batch_then(&g.input[0], 6) && g.input[0].name == "obs");
            assert!(is_batch_then(&g.output[0], 3) && g.output[0].name == "mean");
            assert!(g.node.iter().any(|n| n.op_type == "Clip"));
            let xs = batch(5, 6, &mut r);
            let out = run(&model, &[("obs", to_t(&xs))]);
            assert_eq!(out["mean"].shape, vec![5, 3]);
            for (i, x) in xs.iter().enumerate() {
                assert_close(out["mean"].row(i), &net.forward_f64(x), 1e-5);
            }
        }
    }

    #[test]
    fn q_graph_concatenates_obs_then_act() {
        let mut r = rng(8);
        let net = with_norm(Mlp::random(&[7, 12, 1], Activation::Tanh, &mut r), &mut r);
        let model = q_model(&net, 5, 2);
        let g = model.graph.as_ref().unwrap();
        let names: Vec<_> = g.input.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(names, ["obs", "act"]);
        assert!(is_batch_then(&g.output[0], 1) && g.output[0].name == "q");
        let xs = batch(4, 7, &mut r);
        let obs: Vec<Vec<f64>> = xs.iter().map(|x| x[..5].to_vec()).collect();
        let act: Vec<Vec<f64>> = xs.iter().map(|x| x[5..].to_vec()).collect();
        let out = run(&model, &[("obs", to_t(&obs)), ("act", to_t(&act))]);
        for (i, x) in xs.iter().enumerate() {
            assert_close(out["q"].row(i), &net.forward_f64(x), 1e-5);
        }
    }

    #[test]
    fn dynamics_graph_splits_output() {
        let mut r = rng(9);
        let (oa, ov, aa, av) = (4, 5, 2, 3);
        let net = Mlp::random(
            &[oa + ov + aa + av, 20, 20, oa + ov],
            Activation::Tanh,
            &mut r,
        );
        let model = dynamics_model(&net, oa, ov, aa, av);
        // Survives a serialisation round trip unchanged.
        assert_eq!(decode_model(&encode_model(&model)).unwrap(), model);
        let g = model.graph.as_ref().unwrap();
        let ins: Vec<_> = g.input.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(ins, ["obs_att", "obs_vic", "act_att", "act_vic"]);
        let outs: Vec<_> = g.output.iter().map(|v| v.name.as_str()).collect();
        assert_eq!(outs, ["dobs_att", "dobs_vic"]);
        for (v, d) in g.input.iter().zip([oa, ov, aa, av]) {
            assert!(is_batch_then(v, d as i64));
        }
        assert!(is_batch_then(&g.output[0], oa as i64) && is_batch_then(&g.output[1], ov as i64));
        // Node and initializer names are unique (ONNX requires SSA form).
        let mut seen = HashSet::new();
        for name in g
            .node
            .iter()
            .flat_map(|n| &n.output)
            .chain(g.initializer.iter().map(|t| &t.name))
        {
            assert!(seen.insert(name.clone()), "duplicate value name {name}");
        }
        let xs = batch(3, oa + ov + aa + av, &mut r);
        let part =
            |a: usize, b: usize| to_t(&xs.iter().map(|x| x[a..b].to_vec()).collect::<Vec<_>>());
        let out = run(
            &model,
            &[
                ("obs_att", part(0, oa)),
                ("obs_vic", part(oa, oa + ov)),
                ("act_att", part(oa + ov, oa + ov + aa)),
                ("act_vic", part(oa + ov + aa, oa + ov + aa + av)),
            ],
        );
        for (i, x) in xs.iter().enumerate() {
            let want = net.forward_f64(x);
            assert_close(out["dobs_att"].row(i), &want[..oa], 1e-5);
            assert_close(out["dobs_vic"].row(i), &want[oa..], 1e-5);
        }
    }

    #[test]
    fn prefixed_networks_share_a_graph() {
        let mut r = rng(10);
        let a = Mlp::random(&[3, 4, 2], Activation::Tanh, &mut r);
        let b = Mlp::random(&[2, 4, 1], Activation::Relu, &mut r);
        let mut g = GraphProto {
            input: vec![ValueInfoProto::float_tensor("x", &[None, Some(3)])],
            output: vec![ValueInfoProto::float_tensor("y", &[None, Some(1)])],
            ..Default::default()
        };
        a.append_to_graph(&mut g, "x", "mid", "a/");
        b.append_to_graph(&mut g, "mid", "y", "b/");
        let x = vec![0.3, -1.2, 2.0];
        let out = run(&model_from_graph(g), &[("x", T::matrix(1, 3, x.clone()))]);
        assert_close(&out["y"].data, &b.forward_f64(&a.forward_f64(&x)), 1e-5);
    }

    #[test]
    fn validate_names_the_bad_part() {
        let mut r = rng(11);
        let good = Mlp::random(&[3, 4, 2], Activation::Tanh, &mut r);
        good.validate().unwrap();
        let mut bad = good.clone();
        bad.layers[1].in_dim = 5;
        bad.layers[1].weight = vec![0.0; 10];
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("layers[1].in_dim")
        );
        let mut bad = good.clone();
        bad.layers[0].bias.pop();
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("layers[0].bias")
        );
        let mut bad = good.clone();
        bad.layers[0].weight[2] = f32::NAN;
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("layers[0]")
        );
        let mut bad = good.clone();
        bad.norm = Some(ObsNorm {
            mean: vec![0.0; 3],
            std: vec![1.0, 0.0, 1.0],
            clip: 5.0,
        });
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("norm.std[1]")
        );
        let bad = Mlp {
            layers: vec![],
            ..good
        };
        assert!(bad.validate().is_err());
    }

    /// What the writers write, the reader reads back exactly: policies,
    /// values, the Q network and the dynamics model.
    #[test]
    fn read_mlp_inverts_every_writer() {
        let mut r = rng(17);
        let net = with_norm(Mlp::random(&[5, 7, 6, 3], Activation::Tanh, &mut r), &mut r);
        for model in [
            policy_model(&net),
            decode_model(&encode_model(&policy_model(&net))).unwrap(),
        ] {
            assert_eq!(read_mlp(&model, "").unwrap(), net);
        }
        let v = with_norm(Mlp::random(&[5, 4, 1], Activation::Relu, &mut r), &mut r);
        assert_eq!(read_mlp(&value_model(&v), "").unwrap(), v);
        let q = with_norm(
            Mlp::random(&[5 + 2, 4, 1], Activation::Tanh, &mut r),
            &mut r,
        );
        assert_eq!(read_mlp(&q_model(&q, 5, 2), "").unwrap(), q);
        let d = Mlp::random(&[3 + 4 + 1 + 2, 8, 3 + 4], Activation::Tanh, &mut r);
        assert_eq!(read_mlp(&dynamics_model(&d, 3, 4, 1, 2), "").unwrap(), d);
        let err = read_mlp(&policy_model(&net), "other.")
            .unwrap_err()
            .to_string();
        assert!(err.contains("no initializer `other.l0.weight`"), "{err}");
    }
}
