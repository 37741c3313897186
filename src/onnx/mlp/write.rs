//! Writing an MLP as ONNX nodes and initializers, alone or composed into
//! the policy, value, Q and dynamics models of a bundle.

use super::types::Mlp;
use super::{model_from_graph, names};
use crate::onnx::proto::{
    AttributeProto, GraphProto, ModelProto, NodeProto, TensorProto, ValueInfoProto,
};

impl Mlp {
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
