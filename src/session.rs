//! [`Net`], one ONNX Runtime inference session per network. The library
//! itself is loaded by [`crate::ort_library`].

use ndarray::{ArrayD, ArrayViewD};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{Session, SessionInputValue};
use ort::value::{Tensor, TensorElementType, TensorRef, ValueType};

use crate::error::{Error, Result};
use crate::onnx::proto::{ModelProto, encode_model};
use crate::ort_library::environment;

/// One network, as one ONNX Runtime session: CPU, all graph optimisations,
/// sequential execution, `intra_threads` threads inside an op, one between ops.
///
/// Inputs and outputs are `f32` tensors, fed and returned by position in the
/// graph's declared order ([`Net::input_names`], [`Net::output_names`]).
/// Running needs `&mut self`: an ONNX Runtime session must not run from two
/// threads at once.
pub struct Net {
    session: Session,
    context: String,
    input_names: Vec<String>,
    output_names: Vec<String>,
}

impl std::fmt::Debug for Net {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Net")
            .field("context", &self.context)
            .field("inputs", &self.input_names)
            .field("outputs", &self.output_names)
            .finish_non_exhaustive()
    }
}

impl Net {
    /// Builds a session from an in-memory model. `context` names the network
    /// in every error (a file path, or e.g. `fla(h=3) gradient graph`).
    /// `intra_threads` is passed to ONNX Runtime as is (1 runs on the calling
    /// thread only; 0 means ONNX Runtime's default, one per core).
    pub fn from_model(model: &ModelProto, context: &str, intra_threads: usize) -> Result<Net> {
        Net::from_bytes(&encode_model(model), context, intra_threads)
    }

    /// Builds a session from serialized ONNX bytes; see [`Net::from_model`].
    pub fn from_bytes(bytes: &[u8], context: &str, intra_threads: usize) -> Result<Net> {
        let env = environment()?;
        let err = |e: &dyn std::fmt::Display| Error::ort(context, e);
        let session = Session::builder(env)
            .map_err(|e| err(&e))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| err(&e))?
            .with_intra_threads(intra_threads)
            .map_err(|e| err(&e))?
            .with_inter_threads(1)
            .map_err(|e| err(&e))?
            .with_parallel_execution(false)
            .map_err(|e| err(&e))?
            .commit_from_memory(bytes)
            .map_err(|e| err(&e))?;

        let check_f32 = |kind: &str, name: &str, ty: &ValueType| match ty {
            ValueType::Tensor {
                ty: TensorElementType::Float32,
                ..
            } => Ok(()),
            other => Err(Error::invalid(
                format!("{context}: {kind} `{name}`"),
                format!("is {other}; dmat networks take and return f32 tensors only"),
            )),
        };
        for o in session.inputs() {
            check_f32("input", o.name(), o.dtype())?;
        }
        for o in session.outputs() {
            check_f32("output", o.name(), o.dtype())?;
        }
        let input_names = session
            .inputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect();
        let output_names = session
            .outputs()
            .iter()
            .map(|o| o.name().to_string())
            .collect();
        Ok(Net {
            session,
            context: context.to_string(),
            input_names,
            output_names,
        })
    }

    /// The graph's input names, in the order [`Net::run`] takes them.
    pub fn input_names(&self) -> &[String] {
        &self.input_names
    }

    /// The graph's output names, in the order [`Net::run`] returns them.
    pub fn output_names(&self) -> &[String] {
        &self.output_names
    }

    /// The name this network has in error messages.
    pub fn context(&self) -> &str {
        &self.context
    }

    /// Runs the network on `inputs` (one per graph input, in order) and
    /// returns every output, in order, copied out of ONNX Runtime.
    ///
    /// Inputs in standard (row-major, contiguous) layout are handed to ONNX
    /// Runtime without copying; any other layout is copied once first.
    pub fn run(&mut self, inputs: &[ArrayViewD<'_, f32>]) -> Result<Vec<ArrayD<f32>>> {
        if inputs.len() != self.input_names.len() {
            return Err(Error::invalid(
                format!("{}: inputs", self.context),
                format!(
                    "the network takes {} inputs ({}), {} were given",
                    self.input_names.len(),
                    self.input_names.join(", "),
                    inputs.len()
                ),
            ));
        }
        let context = &self.context;
        let values = inputs
            .iter()
            .zip(&self.input_names)
            .map(|(x, name)| -> Result<SessionInputValue<'_>> {
                let made = if x.is_standard_layout() {
                    TensorRef::from_array_view(x.view()).map(SessionInputValue::from)
                } else {
                    Tensor::from_array(x.as_standard_layout().into_owned())
                        .map(SessionInputValue::from)
                };
                made.map_err(|e| Error::ort(format!("{context}: input `{name}`"), e))
            })
            .collect::<Result<Vec<_>>>()?;
        let outputs = self
            .session
            .run(values.as_slice())
            .map_err(|e| Error::ort(context.as_str(), e))?;
        self.output_names
            .iter()
            .enumerate()
            .map(|(i, name)| {
                outputs[i]
                    .try_extract_array::<f32>()
                    .map(|a| a.to_owned())
                    .map_err(|e| Error::ort(format!("{context}: output `{name}`"), e))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::onnx::proto::{
        AttributeProto, GraphProto, NodeProto, OperatorSetIdProto, TensorProto, ValueInfoProto,
        attribute_type,
    };
    use ndarray::{Array2, ArrayD, IxDyn};
    use std::path::{Path, PathBuf};

    use crate::ort_library::tests::image_of;
    use crate::ort_library::{ORT_DYLIB_ENV, RUNTIME, init_runtime_library};

    const W: [[f32; 3]; 2] = [[0.5, -1.0, 0.25], [2.0, 0.0, -0.75]];
    const B: [f32; 2] = [0.1, -0.2];

    fn node(
        op: &str,
        inputs: &[&str],
        outputs: &[&str],
        attribute: Vec<AttributeProto>,
    ) -> NodeProto {
        NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outputs.iter().map(|s| s.to_string()).collect(),
            name: format!("{op}_{}", outputs[0]),
            op_type: op.into(),
            attribute,
            ..Default::default()
        }
    }

    fn model(graph: GraphProto) -> ModelProto {
        ModelProto {
            ir_version: 8,
            opset_import: vec![OperatorSetIdProto {
                domain: String::new(),
                version: 17,
            }],
            producer_name: "dmat-test".into(),
            graph: Some(graph),
            ..Default::default()
        }
    }

    /// y = tanh(x Wᵀ + b), x: [N, 3], y: [N, 2].
    fn gemm_tanh() -> ModelProto {
        let trans_b = AttributeProto {
            name: "transB".into(),
            r#type: attribute_type::INT,
            i: 1,
            ..Default::default()
        };
        model(GraphProto {
            name: "gemm_tanh".into(),
            node: vec![
                node("Gemm", &["x", "W", "b"], &["h"], vec![trans_b]),
                node("Tanh", &["h"], &["y"], vec![]),
            ],
            initializer: vec![
                TensorProto::from_f32("W", &[2, 3], W.as_flattened()),
                TensorProto::from_f32("b", &[2], &B),
            ],
            input: vec![ValueInfoProto::float_tensor("x", &[None, Some(3)])],
            output: vec![ValueInfoProto::float_tensor("y", &[None, Some(2)])],
            ..Default::default()
        })
    }

    /// Two inputs, two outputs declared in the order (diff, sum).
    fn two_by_two() -> ModelProto {
        model(GraphProto {
            name: "two_by_two".into(),
            node: vec![
                node("Add", &["a", "b"], &["sum"], vec![]),
                node("Sub", &["a", "b"], &["diff"], vec![]),
            ],
            input: vec![
                ValueInfoProto::float_tensor("a", &[None, Some(2)]),
                ValueInfoProto::float_tensor("b", &[None, Some(2)]),
            ],
            output: vec![
                ValueInfoProto::float_tensor("diff", &[None, Some(2)]),
                ValueInfoProto::float_tensor("sum", &[None, Some(2)]),
            ],
            ..Default::default()
        })
    }

    /// The oracle: the same layer by hand, in f64.
    fn by_hand(x: &Array2<f32>) -> Array2<f32> {
        Array2::from_shape_fn((x.nrows(), 2), |(n, j)| {
            let mut h = B[j] as f64;
            for k in 0..3 {
                h += x[(n, k)] as f64 * W[j][k] as f64;
            }
            h.tanh() as f32
        })
    }

    fn assert_close(got: &ArrayD<f32>, want: &Array2<f32>) {
        assert_eq!(got.shape(), want.shape());
        for (g, w) in got.iter().zip(want.iter()) {
            assert!((g - w).abs() <= 1e-6, "got {got}, want {want}");
        }
    }

    #[test]
    fn gemm_tanh_matches_hand_computation_at_batch_1_and_5() {
        let mut net = Net::from_model(&gemm_tanh(), "test gemm_tanh", 1).unwrap();
        assert_eq!(net.input_names(), ["x"]);
        assert_eq!(net.output_names(), ["y"]);

        let x1 = Array2::from_shape_vec((1, 3), vec![0.3, -0.7, 1.9]).unwrap();
        let out = net.run(&[x1.view().into_dyn()]).unwrap();
        assert_eq!(out.len(), 1);
        assert_close(&out[0], &by_hand(&x1));

        let x5 = Array2::from_shape_fn((5, 3), |(n, k)| {
            (n as f32 - 2.0) * 0.6 + k as f32 * 0.35 - 0.4
        });
        let out = net.run(&[x5.view().into_dyn()]).unwrap();
        assert_close(&out[0], &by_hand(&x5));

        // The same session again, back at batch 1: shapes may change between runs.
        let out = net.run(&[x1.view().into_dyn()]).unwrap();
        assert_close(&out[0], &by_hand(&x1));
    }

    #[test]
    fn non_contiguous_input_gives_the_same_numbers() {
        let mut net = Net::from_model(&gemm_tanh(), "test gemm_tanh", 1).unwrap();
        // Stored [3, 5], viewed transposed as [5, 3]: not standard layout.
        let xt = Array2::from_shape_fn((3, 5), |(k, n)| n as f32 * 0.3 - k as f32 * 0.45);
        let x = xt.t();
        assert!(!x.is_standard_layout());
        let out = net.run(&[x.into_dyn()]).unwrap();
        assert_close(&out[0], &by_hand(&x.to_owned()));
    }

    #[test]
    fn inputs_by_position_outputs_in_declared_order() {
        let mut net = Net::from_model(&two_by_two(), "test two_by_two", 1).unwrap();
        assert_eq!(net.input_names(), ["a", "b"]);
        assert_eq!(net.output_names(), ["diff", "sum"]);
        let a = ArrayD::from_shape_vec(IxDyn(&[2, 2]), vec![1.0, 2.0, 3.0, 4.0]).unwrap();
        let b = ArrayD::from_shape_vec(IxDyn(&[2, 2]), vec![10.0, 20.0, 30.0, 40.0]).unwrap();
        let out = net.run(&[a.view(), b.view()]).unwrap();
        assert_eq!(out[0].as_slice().unwrap(), [-9.0, -18.0, -27.0, -36.0]);
        assert_eq!(out[1].as_slice().unwrap(), [11.0, 22.0, 33.0, 44.0]);
    }

    #[test]
    fn wrong_input_count_names_the_context() {
        let mut net = Net::from_model(&two_by_two(), "bundle/x.onnx", 1).unwrap();
        let a = ArrayD::<f32>::zeros(IxDyn(&[1, 2]));
        let err = net.run(&[a.view()]).unwrap_err();
        assert!(matches!(err, Error::InvalidArgument { .. }), "{err:?}");
        let msg = err.to_string();
        assert!(
            msg.contains("bundle/x.onnx") && msg.contains("2 inputs"),
            "{msg}"
        );
        let err = net.run(&[a.view(), a.view(), a.view()]).unwrap_err();
        assert!(matches!(err, Error::InvalidArgument { .. }), "{err:?}");
    }

    #[test]
    fn wrong_shape_is_an_ort_error_naming_the_context() {
        let mut net = Net::from_model(&gemm_tanh(), "bundle/policy.onnx", 1).unwrap();
        let x = ArrayD::<f32>::zeros(IxDyn(&[2, 4]));
        let err = net.run(&[x.view()]).unwrap_err();
        match &err {
            Error::Ort { context, .. } => assert_eq!(context, "bundle/policy.onnx"),
            other => panic!("expected Error::Ort, got {other:?}"),
        }
    }

    #[test]
    fn garbage_bytes_are_an_ort_error_naming_the_context() {
        let err = Net::from_bytes(b"definitely not onnx", "bundle/garbage.onnx", 1).unwrap_err();
        match &err {
            Error::Ort { context, .. } => assert_eq!(context, "bundle/garbage.onnx"),
            other => panic!("expected Error::Ort, got {other:?}"),
        }
    }

    #[test]
    fn non_f32_input_is_refused_at_load() {
        let mut m = two_by_two();
        let g = m.graph.as_mut().unwrap();
        g.node = vec![node("Identity", &["a"], &["diff"], vec![])];
        g.input.truncate(1);
        g.output.truncate(1);
        for v in g.input.iter_mut().chain(g.output.iter_mut()) {
            if let Some(crate::onnx::proto::type_proto::Value::TensorType(t)) =
                v.r#type.as_mut().and_then(|t| t.value.as_mut())
            {
                t.elem_type = crate::onnx::proto::data_type::INT64;
            }
        }
        let err = Net::from_model(&m, "int graph", 1).unwrap_err();
        assert!(matches!(err, Error::InvalidArgument { .. }), "{err:?}");
        assert!(err.to_string().contains("input `a`"), "{err}");
    }

    /// Environment variable that marks the child process of
    /// `bogus_paths_in_a_fresh_process_are_errors_not_panics`.
    const CHILD: &str = "DMAT_SESSION_TEST_CHILD_REAL_ORT";

    /// Runs `child_fresh_process_bogus_paths` in a new process of this test
    /// binary: `ort`'s loading is process-global, so only a fresh process can
    /// show what happens when the *first* attempt names a bogus library.
    #[test]
    fn bogus_paths_in_a_fresh_process_are_errors_not_panics() {
        let real = init_runtime_library(None).unwrap();
        let out = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "--exact",
                "session::tests::child_fresh_process_bogus_paths",
                "--nocapture",
                "--test-threads=1",
            ])
            .env(CHILD, &real)
            .env(ORT_DYLIB_ENV, "/nonexistent/dir/libonnxruntime.so.1.31.1")
            .output()
            .unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(out.status.success(), "child failed:\n{text}");
        assert!(
            text.contains("child: all checks passed"),
            "child did not run its checks:\n{text}"
        );
    }

    #[test]
    fn child_fresh_process_bogus_paths() {
        let Some(real) = std::env::var_os(CHILD) else {
            return; // only meaningful when started by the test above
        };
        let real = PathBuf::from(real);
        assert!(
            RUNTIME.get().is_none(),
            "runtime already initialised in the child"
        );

        // Missing explicit file.
        let err =
            init_runtime_library(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap_err();
        eprintln!("child: {err}");
        assert!(matches!(err, Error::Library(_)), "{err:?}");
        // A file that is not a library.
        let dir = tempfile::tempdir().unwrap();
        let fake = dir.path().join("libonnxruntime.so");
        std::fs::write(&fake, b"not an ELF file").unwrap();
        let err = init_runtime_library(Some(&fake)).unwrap_err();
        eprintln!("child: {err}");
        assert!(matches!(err, Error::Library(_)), "{err:?}");
        // A folder holding only a fake versioned library.
        let fake_dir = tempfile::tempdir().unwrap();
        std::fs::write(fake_dir.path().join("libonnxruntime.so.1.31.1"), b"junk").unwrap();
        let err = init_runtime_library(Some(fake_dir.path())).unwrap_err();
        eprintln!("child: {err}");
        assert!(matches!(err, Error::Library(_)), "{err:?}");
        // A real shared library that is not ONNX Runtime: the C library itself.
        let libc_path = image_of(libc::malloc as *const libc::c_void);
        let err = init_runtime_library(Some(&libc_path)).unwrap_err();
        eprintln!("child: {err}");
        assert!(
            matches!(&err, Error::Library(m) if m.contains("OrtGetApiBase")),
            "{err:?}"
        );
        // ORT_DYLIB_PATH (set to a bogus file by the parent) decides when no explicit path is given.
        let err = init_runtime_library(None).unwrap_err();
        eprintln!("child: {err}");
        assert!(
            matches!(&err, Error::Library(m) if m.contains(ORT_DYLIB_ENV)),
            "{err:?}"
        );
        // Creating a network surfaces the same error instead of ort's panic.
        let err = Net::from_model(&gemm_tanh(), "child", 1).unwrap_err();
        eprintln!("child: {err}");
        assert!(matches!(err, Error::Library(_)), "{err:?}");

        // None of that poisoned anything: the real library still loads and runs.
        let got = init_runtime_library(Some(&real)).unwrap();
        assert_eq!(got, std::fs::canonicalize(&real).unwrap());
        let mut net = Net::from_model(&gemm_tanh(), "child", 1).unwrap();
        let x = Array2::from_shape_vec((1, 3), vec![0.3, -0.7, 1.9]).unwrap();
        let out = net.run(&[x.view().into_dyn()]).unwrap();
        assert_close(&out[0], &by_hand(&x));
        // And now the first load wins over any later path.
        assert_eq!(init_runtime_library(Some(&fake)).unwrap(), got);
        println!("child: all checks passed");
    }
}
