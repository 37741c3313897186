//! [`Bundle::open`] on synthetic bundles, each broken in one way: every
//! check names the file and the manifest field at fault.

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::Value;

use super::Bundle;
use super::manifest::{MANIFEST_FILE, NetworkId, sha256_hex};
use crate::Error;
use crate::onnx::mlp::eval::{T, run};
use crate::onnx::proto::{decode_model, encode_model, tensor_shape_proto::dimension, type_proto};
use crate::synth::{SynthBundle, SynthSpec, file_name, write_bundle};

/// A fresh small bundle in its own temporary folder.
fn fresh() -> (tempfile::TempDir, SynthBundle) {
    let tmp = tempfile::tempdir().unwrap();
    let sb = write_bundle(tmp.path(), &SynthSpec::small(42)).unwrap();
    (tmp, sb)
}

fn edit_json(dir: &Path, f: impl FnOnce(&mut Value)) {
    let path = dir.join(MANIFEST_FILE);
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

/// Rewrites one network's file through `f` and records its new sha256,
/// so only the change under test is wrong.
fn edit_model(dir: &Path, id: NetworkId, f: impl FnOnce(&mut crate::onnx::proto::ModelProto)) {
    let path = dir.join(file_name(id));
    let mut model = decode_model(&std::fs::read(&path).unwrap()).unwrap();
    f(&mut model);
    write_and_rehash(dir, id, &encode_model(&model));
}

fn write_and_rehash(dir: &Path, id: NetworkId, bytes: &[u8]) {
    std::fs::write(dir.join(file_name(id)), bytes).unwrap();
    let sha = sha256_hex(bytes);
    edit_json(dir, |v| {
        v["networks"][id.name()]["sha256"] = Value::String(sha)
    });
}

fn set_file(dir: &Path, id: NetworkId, file: &str) {
    edit_json(dir, |v| {
        v["networks"][id.name()]["file"] = Value::String(file.into())
    });
}

/// Opens `dir`, expecting failure; returns the error and its message.
fn open_err(dir: &Path) -> (Error, String) {
    let e = Bundle::open(dir).expect_err("bundle should be refused");
    let msg = e.to_string();
    (e, msg)
}

fn manifest_field(e: &Error) -> &str {
    match e {
        Error::Manifest { field, .. } => field,
        other => panic!("expected a manifest error, got {other:?}"),
    }
}

#[test]
fn opens_and_matches_the_returned_networks() {
    let (tmp, sb) = fresh();
    let bundle = Bundle::open(tmp.path()).unwrap();
    assert_eq!(bundle.manifest, sb.manifest);
    assert_eq!(bundle.opponent_indices(), vec![2, 3, 4, 9, 10, 11]);
    assert_eq!(bundle.attacker_self_indices(), Some(vec![0, 1, 2, 6, 7, 8]));
    assert_eq!(bundle.networks().count(), 6);
    let m = &bundle.manifest;
    assert!(
        m.agents
            .victim
            .obs_scale
            .iter()
            .any(|&s| (s - 1.0).abs() > 0.2)
    );
    assert_eq!(m.agents.victim.log_std.as_ref().unwrap().len(), 4);
    assert_eq!(m.detector.residual_threshold, 3.0);
    assert_eq!(m.agents.attacker.act_low, vec![-1.0; 3]);

    // Each file computes what its Mlp computes (graph interpreter vs f64 reference).
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut x = |n: usize| -> Vec<f64> { (0..n).map(|_| rng.random_range(-3.0..3.0)).collect() };
    let (oa, ov, aa, av) = (12, 14, 3, 4);
    let (sa, sv, ua, uv) = (x(oa), x(ov), x(aa), x(av));
    let row = |v: &Vec<f64>| T::matrix(1, v.len(), v.clone());
    let model = |id| &bundle.network(id).unwrap().model;
    let close = |a: &[f64], b: &[f64]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .for_each(|(p, q)| assert!((p - q).abs() < 1e-4, "{p} vs {q}"));
    };
    let out = run(model(NetworkId::VictimPolicy), &[("obs", row(&sv))]);
    close(
        &out["mean"].data,
        &sb.networks[NetworkId::VictimPolicy].forward_f64(&sv),
    );
    let out = run(model(NetworkId::AttackerValue), &[("obs", row(&sa))]);
    close(
        &out["value"].data,
        &sb.networks[NetworkId::AttackerValue].forward_f64(&sa),
    );
    let out = run(
        model(NetworkId::RsQ),
        &[("obs", row(&sv)), ("act", row(&uv))],
    );
    close(
        &out["q"].data,
        &sb.networks[NetworkId::RsQ].forward_f64(&[&sv[..], &uv].concat()),
    );
    let out = run(
        model(NetworkId::Dynamics),
        &[
            ("obs_att", row(&sa)),
            ("obs_vic", row(&sv)),
            ("act_att", row(&ua)),
            ("act_vic", row(&uv)),
        ],
    );
    let want = sb.networks[NetworkId::Dynamics].forward_f64(&[&sa[..], &sv, &ua, &uv].concat());
    close(&out["dobs_att"].data, &want[..oa]);
    close(&out["dobs_vic"].data, &want[oa..]);
    // The normalisation inside the victim's graphs uses obs_scale.
    assert_eq!(
        sb.networks[NetworkId::VictimPolicy]
            .norm
            .as_ref()
            .unwrap()
            .std,
        m.agents.victim.obs_scale
    );
}

#[test]
fn realistic_bundle_opens() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = SynthSpec::realistic(3);
    let sb = write_bundle(tmp.path(), &spec).unwrap();
    let bundle = Bundle::open(tmp.path()).unwrap();
    assert_eq!(bundle.opponent_indices().len(), 15);
    assert_eq!(bundle.attacker_self_indices().unwrap().len(), 15);
    assert_eq!(sb.networks[NetworkId::Dynamics].layers[0].out_dim, 256);
    assert_eq!(sb.networks[NetworkId::Dynamics].in_dim(), 137 + 137 + 8 + 8);
    assert_eq!(
        sb.networks[NetworkId::VictimPolicy]
            .layers
            .iter()
            .map(|l| l.out_dim)
            .collect::<Vec<_>>(),
        [64, 64, 8]
    );
}

#[test]
fn optional_parts_may_be_absent() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = SynthSpec {
        with_rs_q: false,
        self_block: None,
        ..SynthSpec::small(1)
    };
    write_bundle(tmp.path(), &spec).unwrap();
    let bundle = Bundle::open(tmp.path()).unwrap();
    assert!(bundle.network(NetworkId::RsQ).is_none());
    assert_eq!(bundle.attacker_self_indices(), None);
    assert!(!tmp.path().join("rs_q.onnx").exists());
}

#[test]
fn missing_manifest_is_an_io_error() {
    let tmp = tempfile::tempdir().unwrap();
    let (e, msg) = open_err(tmp.path());
    assert!(
        matches!(e, Error::Io { .. }) && msg.contains("bundle.json"),
        "{msg}"
    );
}

#[test]
fn wrong_schema_version() {
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| v["schema_version"] = 2.into());
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "schema_version");
    assert!(
        msg.contains("bundle.json") && msg.contains("unsupported schema version 2"),
        "{msg}"
    );
}

#[test]
fn parse_error_names_line_and_column() {
    let (tmp, _) = fresh();
    let path = tmp.path().join(MANIFEST_FILE);
    let text = std::fs::read_to_string(&path).unwrap();
    // NaN is not JSON: a manifest cannot smuggle one in.
    let text = text.replacen(
        "\"residual_threshold\": 3.0",
        "\"residual_threshold\": NaN",
        1,
    );
    std::fs::write(&path, text).unwrap();
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "(json)");
    assert!(
        msg.contains("bundle.json") && msg.contains(" line ") && msg.contains(" column "),
        "{msg}"
    );
}

#[test]
fn bad_sha_in_manifest() {
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| {
        v["networks"]["victim_value"]["sha256"] = "0".repeat(64).into()
    });
    let (e, msg) = open_err(tmp.path());
    match &e {
        Error::ShaMismatch { file, field, .. } => {
            assert_eq!(file, &tmp.path().join("victim_value.onnx"));
            assert_eq!(field, "networks.victim_value.sha256");
        }
        other => panic!("{other:?}"),
    }
    assert!(msg.contains("victim_value.onnx"), "{msg}");
}

#[test]
fn modified_file_fails_its_hash() {
    let (tmp, _) = fresh();
    let path = tmp.path().join("dynamics.onnx");
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&path, bytes).unwrap();
    let (e, _) = open_err(tmp.path());
    assert!(
        matches!(&e, Error::ShaMismatch { field, .. } if field == "networks.dynamics.sha256"),
        "{e:?}"
    );
}

#[test]
fn uppercase_sha_is_accepted() {
    let (tmp, sb) = fresh();
    let sha = sb
        .manifest
        .networks
        .get(NetworkId::Dynamics)
        .unwrap()
        .sha256
        .to_uppercase();
    edit_json(tmp.path(), |v| {
        v["networks"]["dynamics"]["sha256"] = sha.into()
    });
    Bundle::open(tmp.path()).unwrap();
}

#[test]
fn missing_file() {
    let (tmp, _) = fresh();
    std::fs::remove_file(tmp.path().join("dynamics.onnx")).unwrap();
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "networks.dynamics.file");
    assert!(
        msg.contains("bundle.json") && msg.contains("`dynamics.onnx` does not exist"),
        "{msg}"
    );
}

#[test]
fn missing_required_network() {
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| {
        v["networks"]
            .as_object_mut()
            .unwrap()
            .remove("attacker_value");
    });
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "networks.attacker_value");
    assert!(msg.contains("missing"), "{msg}");
}

#[test]
fn parent_dir_in_file_name() {
    let (tmp, _) = fresh();
    set_file(tmp.path(), NetworkId::VictimPolicy, "../x.onnx");
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "networks.victim_policy.file");
    assert!(msg.contains("`..`"), "{msg}");
}

#[test]
fn absolute_file_name() {
    let (tmp, _) = fresh();
    // Even an absolute path to the bundle's own file is refused: a
    // bundle must stay valid when its folder is moved.
    let abs = tmp
        .path()
        .join("victim_policy.onnx")
        .to_str()
        .unwrap()
        .to_string();
    set_file(tmp.path(), NetworkId::VictimPolicy, &abs);
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "networks.victim_policy.file");
    assert!(msg.contains("absolute path"), "{msg}");
}

#[cfg(unix)]
#[test]
fn symlink_out_of_the_bundle() {
    let (tmp, _) = fresh();
    let outside = tempfile::tempdir().unwrap();
    let target = outside.path().join("evil.onnx");
    std::fs::copy(tmp.path().join("victim_value.onnx"), &target).unwrap();
    std::os::unix::fs::symlink(&target, tmp.path().join("link.onnx")).unwrap();
    set_file(tmp.path(), NetworkId::VictimValue, "link.onnx");
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "networks.victim_value.file");
    assert!(msg.contains("outside the bundle folder"), "{msg}");

    // A link that stays inside, and a subfolder, are fine.
    std::fs::create_dir(tmp.path().join("nets")).unwrap();
    std::fs::rename(
        tmp.path().join("victim_value.onnx"),
        tmp.path().join("nets/v.onnx"),
    )
    .unwrap();
    std::fs::remove_file(tmp.path().join("link.onnx")).unwrap();
    std::os::unix::fs::symlink("nets/v.onnx", tmp.path().join("link.onnx")).unwrap();
    Bundle::open(tmp.path()).unwrap();
    set_file(tmp.path(), NetworkId::VictimValue, "./nets/v.onnx");
    Bundle::open(tmp.path()).unwrap();
}

#[test]
fn block_out_of_range() {
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| {
        v["opponent_block"][1] = serde_json::json!([9, 15])
    });
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "opponent_block[1]");
    assert!(
        msg.contains("ends past the observation") && msg.contains("14"),
        "{msg}"
    );
}

#[test]
fn overlapping_ranges() {
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| {
        v["opponent_block"][1] = serde_json::json!([4, 7])
    });
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "opponent_block[1]");
    assert!(msg.contains("overlaps range 0"), "{msg}");
}

#[test]
fn self_block_of_other_length() {
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| {
        v["attacker_self_block"] = serde_json::json!([[0, 5]])
    });
    let (e, msg) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "attacker_self_block");
    assert!(
        msg.contains("covers 5 entries but opponent_block covers 6"),
        "{msg}"
    );
}

#[test]
fn obs_scale_zero_or_negative() {
    for bad in [0.0, -1.0] {
        let (tmp, _) = fresh();
        edit_json(tmp.path(), |v| {
            v["agents"]["victim"]["obs_scale"][3] = bad.into()
        });
        let (e, msg) = open_err(tmp.path());
        assert_eq!(manifest_field(&e), "agents.victim.obs_scale[3]");
        assert!(msg.contains("not a positive finite number"), "{msg}");
    }
    // NaN cannot be written in JSON; null in its place is a parse error.
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| {
        v["agents"]["victim"]["obs_scale"][3] = Value::Null
    });
    let (e, _) = open_err(tmp.path());
    assert_eq!(manifest_field(&e), "(json)");
}

#[test]
fn wrong_onnx_input_name() {
    let (tmp, _) = fresh();
    edit_model(tmp.path(), NetworkId::VictimPolicy, |m| {
        let g = m.graph.as_mut().unwrap();
        g.input[0].name = "observation".into();
        for n in &mut g.node {
            n.input
                .iter_mut()
                .filter(|i| *i == "obs")
                .for_each(|i| *i = "observation".into());
        }
    });
    let (e, msg) = open_err(tmp.path());
    match &e {
        Error::Interface { file, field, .. } => {
            assert_eq!(file, &tmp.path().join("victim_policy.onnx"));
            assert_eq!(field, "networks.victim_policy.inputs[0]");
        }
        other => panic!("{other:?}"),
    }
    assert!(
        msg.contains("manifest names `obs`, graph input 0 is `observation`"),
        "{msg}"
    );
}

#[test]
fn swapped_dynamics_inputs() {
    let (tmp, _) = fresh();
    edit_json(tmp.path(), |v| {
        v["networks"]["dynamics"]["inputs"] =
            serde_json::json!(["obs_vic", "obs_att", "act_att", "act_vic"]);
    });
    let (e, _) = open_err(tmp.path());
    assert!(
        matches!(&e, Error::Interface { field, .. } if field == "networks.dynamics.inputs[0]"),
        "{e:?}"
    );
}

#[test]
fn wrong_dim() {
    let (tmp, _) = fresh();
    edit_model(tmp.path(), NetworkId::AttackerValue, |m| {
        let g = m.graph.as_mut().unwrap();
        let Some(type_proto::Value::TensorType(t)) =
            g.input[0].r#type.as_mut().unwrap().value.as_mut()
        else {
            unreachable!()
        };
        t.shape.as_mut().unwrap().dim[1].value = Some(dimension::Value::DimValue(13));
    });
    let (e, msg) = open_err(tmp.path());
    assert!(
        matches!(&e, Error::Interface { field, .. } if field == "networks.attacker_value.inputs[0]"),
        "{e:?}"
    );
    assert!(
        msg.contains("shape is [N, 13], expected [N, 12] (12 from agents.attacker.obs_dim)"),
        "{msg}"
    );
}

#[test]
fn wrong_output_dim() {
    let (tmp, _) = fresh();
    edit_model(tmp.path(), NetworkId::Dynamics, |m| {
        let g = m.graph.as_mut().unwrap();
        g.output.swap(0, 1);
        g.output[0].name = "dobs_att".into();
        g.output[1].name = "dobs_vic".into();
    });
    let (e, msg) = open_err(tmp.path());
    assert!(
        matches!(&e, Error::Interface { field, .. } if field == "networks.dynamics.outputs[0]"),
        "{e:?}"
    );
    assert!(msg.contains("expected [N, 12]"), "{msg}");
}

#[test]
fn extra_graph_input() {
    let (tmp, _) = fresh();
    edit_model(tmp.path(), NetworkId::VictimValue, |m| {
        let g = m.graph.as_mut().unwrap();
        g.input
            .push(crate::onnx::proto::ValueInfoProto::float_tensor(
                "extra",
                &[None, Some(1)],
            ));
    });
    let (e, msg) = open_err(tmp.path());
    assert!(
        matches!(&e, Error::Interface { field, .. } if field == "networks.victim_value.inputs"),
        "{e:?}"
    );
    assert!(msg.contains("manifest lists 1 inputs"), "{msg}");
}

#[test]
fn truncated_onnx() {
    let (tmp, _) = fresh();
    let bytes = std::fs::read(tmp.path().join("attacker_policy.onnx")).unwrap();
    write_and_rehash(
        tmp.path(),
        NetworkId::AttackerPolicy,
        &bytes[..bytes.len() / 2],
    );
    let (e, msg) = open_err(tmp.path());
    match &e {
        Error::OnnxDecode { file, .. } => {
            assert_eq!(file, &tmp.path().join("attacker_policy.onnx"))
        }
        other => panic!("{other:?}"),
    }
    assert!(msg.contains("networks.attacker_policy"), "{msg}");
}

#[test]
fn model_without_graph() {
    let (tmp, _) = fresh();
    edit_model(tmp.path(), NetworkId::AttackerPolicy, |m| m.graph = None);
    let (e, msg) = open_err(tmp.path());
    assert!(
        matches!(e, Error::OnnxDecode { .. }) && msg.contains("no graph"),
        "{msg}"
    );
}
