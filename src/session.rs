//! ONNX Runtime: finding and loading the shared library (once per process),
//! and [`Net`], one inference session per network.
//!
//! ONNX Runtime is loaded dynamically (`ort`'s `load-dynamic`), so nothing
//! links against it at build time. [`init_runtime_library`] picks the library
//! file, checks that it really is an ONNX Runtime new enough for the C API
//! version `ort` was built for, and only then hands it to `ort`. `ort` itself
//! panics when no library can be opened; every path here checks first, and a
//! `catch_unwind` around `ort`'s initialisation is the last line of defence,
//! so the caller always gets an [`Error::Library`] instead of a panic.

use std::ffi::{CStr, CString, OsString};
use std::os::unix::ffi::OsStrExt;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ndarray::{ArrayD, ArrayViewD};
use ort::environment::Environment;
use ort::session::builder::GraphOptimizationLevel;
use ort::session::{Session, SessionInputValue};
use ort::value::{Tensor, TensorElementType, TensorRef, ValueType};

use crate::error::{Error, Result};
use crate::onnx::proto::{ModelProto, encode_model};

/// Environment variable naming the ONNX Runtime library file (or a folder holding it).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// File name looked for in a folder; `libonnxruntime.so.<version>` is also accepted.
const LIB_NAME: &str = "libonnxruntime.so";

/// The process-wide ONNX Runtime: where it was loaded from, and its environment
/// (ort allows one environment per process, ever, so it lives as long as the process).
struct Runtime {
    path: PathBuf,
    env: Environment,
}

static RUNTIME: OnceLock<Runtime> = OnceLock::new();

/// Serialises initialisation. Holds the file `ort` has bound itself to, if
/// `ort::init_from` succeeded but building the environment did not: `ort`
/// cannot be pointed at another file after that, so later attempts must use
/// the same one.
static INIT: Mutex<Option<PathBuf>> = Mutex::new(None);

/// Loads ONNX Runtime for this process and returns the library file used.
///
/// The library is looked for, in this order, and the first source that is
/// *given* decides (a given source that does not hold a usable library is an
/// error; the search does not silently fall through to the next one):
///
/// 1. `explicit`, if `Some`;
/// 2. the `ORT_DYLIB_PATH` environment variable, if set and not empty;
/// 3. the folder of the file holding this library's code (`libdmat.so`, or
///    the executable it is statically linked into).
///
/// Each may name the library file itself or a folder; in a folder,
/// `libonnxruntime.so` is taken, else the highest `libonnxruntime.so.<version>`.
///
/// The library must export `OrtGetApiBase` and provide the C API version
/// `ort` was built for (ONNX Runtime ≥ 1.[`ort::MINOR_VERSION`]).
///
/// Loading happens once per process: **the first successful call wins**. Later
/// calls return the path loaded then, whatever `explicit` says (a different
/// explicit path is not an error, it is ignored). Every failure is an
/// [`Error::Library`] whose message lists what was tried; nothing panics.
pub fn init_runtime_library(explicit: Option<&Path>) -> Result<PathBuf> {
    Ok(runtime(explicit)?.path.clone())
}

/// The process's ONNX Runtime environment, loading the library (sources as in
/// [`init_runtime_library`] with no explicit path) if that has not happened.
/// Call this before any other `ort` API: `ort` panics if it has to find the
/// library on its own and cannot.
pub(crate) fn environment() -> Result<&'static Environment> {
    Ok(&runtime(None)?.env)
}

fn runtime(explicit: Option<&Path>) -> Result<&'static Runtime> {
    if let Some(rt) = RUNTIME.get() {
        return Ok(rt);
    }
    let mut bound = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(rt) = RUNTIME.get() {
        return Ok(rt);
    }
    let path = locate_library(
        explicit,
        std::env::var_os(ORT_DYLIB_ENV),
        own_image_path().as_deref(),
    )
    .map_err(Error::Library)?;
    if let Some(previous) = bound.as_ref()
        && *previous != path
    {
        return Err(Error::Library(format!(
            "ONNX Runtime was already loaded from `{}` in this process, but its initialisation \
             failed; it cannot be replaced by `{}` (restart the process)",
            previous.display(),
            path.display()
        )));
    }
    probe_library(&path).map_err(Error::Library)?;

    let outcome = catch_unwind(AssertUnwindSafe(
        || -> std::result::Result<Environment, String> {
            ort::init_from(&path)
                .map_err(|e| format!("`{}`: {e}", path.display()))?
                .with_name("dmat")
                .with_telemetry(false)
                .build()
                .map_err(|e| format!("`{}`: creating the environment: {e}", path.display()))
        },
    ));
    let env = match outcome {
        Ok(Ok(env)) => env,
        Ok(Err(msg)) => {
            note_bound(&mut bound, &path);
            return Err(Error::Library(msg));
        }
        Err(panic) => {
            note_bound(&mut bound, &path);
            let what = panic
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| panic.downcast_ref::<&str>().copied())
                .unwrap_or("(no message)");
            return Err(Error::Library(format!(
                "`{}`: ort panicked while initialising: {what}",
                path.display()
            )));
        }
    };
    Ok(RUNTIME.get_or_init(|| Runtime { path, env }))
}

/// After `ort::init_from` has opened a file, `ort` stays bound to it.
fn note_bound(bound: &mut Option<PathBuf>, path: &Path) {
    // `init_from` fails before binding only when the file cannot be opened,
    // which `probe_library` has just ruled out; assume bound.
    *bound = Some(path.to_path_buf());
}

/// Picks the library file from the three sources, in order; the first source
/// that is given decides. `env` is the value of `ORT_DYLIB_PATH`, `own_image`
/// the file holding this crate's code. Errors list what was tried.
fn locate_library(
    explicit: Option<&Path>,
    env: Option<OsString>,
    own_image: Option<&Path>,
) -> std::result::Result<PathBuf, String> {
    if let Some(p) = explicit {
        return resolve_candidate(p).map_err(|e| format!("explicit path: {e}"));
    }
    let mut tried = vec!["no explicit path given".to_string()];
    match env {
        Some(v) if !v.is_empty() => {
            return resolve_candidate(Path::new(&v)).map_err(|e| format!("{ORT_DYLIB_ENV}: {e}"));
        }
        _ => tried.push(format!("{ORT_DYLIB_ENV} not set")),
    }
    match own_image.and_then(Path::parent) {
        Some(dir) => match find_in_dir(dir) {
            Ok(Some(p)) => return Ok(p),
            Ok(None) => tried.push(format!(
                "no {LIB_NAME} or {LIB_NAME}.* in `{}` (the folder of `{}`)",
                dir.display(),
                own_image.unwrap_or(dir).display()
            )),
            Err(e) => tried.push(e),
        },
        None => tried.push("could not find the file holding libdmat's code".into()),
    }
    Err(format!(
        "not found: {}; point {ORT_DYLIB_ENV} at libonnxruntime.so.<version> \
         (`eval \"$(bash scripts/setup.sh)\"` installs one)",
        tried.join("; ")
    ))
}

/// A given path: the library file itself, or a folder holding it. Returned absolute.
fn resolve_candidate(p: &Path) -> std::result::Result<PathBuf, String> {
    let meta = std::fs::metadata(p).map_err(|e| format!("`{}`: {e}", p.display()))?;
    let abs = std::fs::canonicalize(p).map_err(|e| format!("`{}`: {e}", p.display()))?;
    if meta.is_dir() {
        find_in_dir(&abs)?.ok_or_else(|| {
            format!(
                "`{}` is a folder with no {LIB_NAME} or {LIB_NAME}.* in it",
                p.display()
            )
        })
    } else if meta.is_file() {
        Ok(abs)
    } else {
        Err(format!("`{}` is not a regular file", p.display()))
    }
}

/// `libonnxruntime.so` in `dir`, else the highest-versioned `libonnxruntime.so.X.Y.Z`.
fn find_in_dir(dir: &Path) -> std::result::Result<Option<PathBuf>, String> {
    let plain = dir.join(LIB_NAME);
    if plain.is_file() {
        return Ok(Some(plain));
    }
    let entries = std::fs::read_dir(dir).map_err(|e| format!("`{}`: {e}", dir.display()))?;
    let prefix = format!("{LIB_NAME}.");
    let mut best: Option<(Vec<u64>, PathBuf)> = None;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(version) = name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(parse_version)
        else {
            continue;
        };
        let path = entry.path();
        if path.is_file() && best.as_ref().is_none_or(|(v, _)| version > *v) {
            best = Some((version, path));
        }
    }
    Ok(best.map(|(_, p)| p))
}

/// "1.31.1" → [1, 31, 1]; anything but dot-separated numbers → None.
fn parse_version(s: &str) -> Option<Vec<u64>> {
    s.split('.').map(|p| p.parse().ok()).collect()
}

/// The file (shared library or executable) holding this crate's code, from
/// `dladdr` on one of its functions; the executable if `dladdr` says nothing useful.
fn own_image_path() -> Option<PathBuf> {
    let addr = own_image_path as fn() -> Option<PathBuf> as *const libc::c_void;
    // SAFETY: `dladdr` only reads the loader's tables and fills `info`; the
    // name it returns points into them and is copied before returning.
    let from_dladdr = unsafe {
        let mut info: libc::Dl_info = std::mem::zeroed();
        if libc::dladdr(addr, &mut info) != 0 && !info.dli_fname.is_null() {
            let bytes = CStr::from_ptr(info.dli_fname).to_bytes();
            Some(PathBuf::from(std::ffi::OsStr::from_bytes(bytes)))
        } else {
            None
        }
    };
    from_dladdr
        .filter(|p| p.is_absolute() && p.is_file())
        .or_else(|| std::env::current_exe().ok())
        .map(|p| std::fs::canonicalize(&p).unwrap_or(p))
}

/// Opens `path` with `dlopen` and checks it is an ONNX Runtime that provides
/// the C API version `ort` needs, before `ort` (which panics on some of these
/// failures) sees it. On success the handle is kept open, so `ort`'s own
/// `dlopen` finds the library already loaded.
fn probe_library(path: &Path) -> std::result::Result<(), String> {
    let shown = path.display();
    let c_path = CString::new(path.as_os_str().as_bytes())
        .map_err(|_| format!("`{shown}`: path contains a NUL byte"))?;
    // SAFETY: plain libdl calls on a NUL-terminated path; the symbol is the
    // documented ONNX Runtime entry point `const OrtApiBase* OrtGetApiBase(void)`,
    // whose two functions take/return plain values and static strings.
    unsafe {
        let handle = libc::dlopen(c_path.as_ptr(), libc::RTLD_NOW | libc::RTLD_LOCAL);
        if handle.is_null() {
            return Err(format!("`{shown}`: cannot be loaded: {}", dl_error()));
        }
        let fail = |msg: String| {
            libc::dlclose(handle);
            Err(format!("`{shown}`: {msg}"))
        };
        let sym = libc::dlsym(handle, c"OrtGetApiBase".as_ptr());
        if sym.is_null() {
            return fail("does not export `OrtGetApiBase`: not an ONNX Runtime library".into());
        }
        let get_base: unsafe extern "C" fn() -> *const ort::sys::OrtApiBase =
            std::mem::transmute::<*mut libc::c_void, _>(sym);
        let base = get_base();
        if base.is_null() {
            return fail("`OrtGetApiBase` returned null".into());
        }
        let version_ptr = ((*base).GetVersionString)();
        let version = if version_ptr.is_null() {
            "unknown".to_string()
        } else {
            CStr::from_ptr(version_ptr).to_string_lossy().into_owned()
        };
        let minor = version
            .split('.')
            .nth(1)
            .and_then(|m| m.parse::<u32>().ok());
        if minor.is_none_or(|m| m < ort::MINOR_VERSION) {
            return fail(format!(
                "ONNX Runtime {version} is too old: dmat needs 1.{}.0 or newer (C API {})",
                ort::MINOR_VERSION,
                ort::MINOR_VERSION
            ));
        }
        if ((*base).GetApi)(ort::MINOR_VERSION).is_null() {
            return fail(format!(
                "ONNX Runtime {version} does not provide C API version {}",
                ort::MINOR_VERSION
            ));
        }
    }
    Ok(())
}

fn dl_error() -> String {
    // SAFETY: `dlerror` returns null or a NUL-terminated string owned by libdl.
    unsafe {
        let e = libc::dlerror();
        if e.is_null() {
            "unknown dlopen error".into()
        } else {
            CStr::from_ptr(e).to_string_lossy().into_owned()
        }
    }
}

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

    #[test]
    fn init_returns_the_same_path_every_time() {
        let first = init_runtime_library(None).unwrap();
        assert!(
            first.is_absolute() && first.is_file(),
            "{}",
            first.display()
        );
        // A different explicit path later is ignored: the first load wins.
        let again =
            init_runtime_library(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap();
        assert_eq!(first, again);
    }

    #[test]
    fn own_image_is_this_test_executable() {
        let own = own_image_path().unwrap();
        let exe = std::fs::canonicalize(std::env::current_exe().unwrap()).unwrap();
        assert_eq!(own, exe);
    }

    #[test]
    fn locate_library_order_and_messages() {
        let dir = tempfile::tempdir().unwrap();
        let versioned_old = dir.path().join("libonnxruntime.so.1.9.0");
        let versioned = dir.path().join("libonnxruntime.so.1.31.1");
        std::fs::write(&versioned_old, b"x").unwrap();
        std::fs::write(&versioned, b"x").unwrap();
        std::fs::write(dir.path().join("libonnxruntime.so.1.31.1.debug"), b"x").unwrap();
        let image = dir.path().join("libdmat.so");
        let canon = |p: &Path| std::fs::canonicalize(p).unwrap();

        // A folder: the highest numeric version (1.31.1 > 1.9.0), not other files.
        let got = locate_library(Some(dir.path()), None, None).unwrap();
        assert_eq!(got, canon(&versioned));
        // Explicit wins over the environment variable and the own folder.
        let got = locate_library(
            Some(&versioned_old),
            Some(versioned.clone().into()),
            Some(&image),
        );
        assert_eq!(got.unwrap(), canon(&versioned_old));
        // A given source decides: an explicit path that does not exist is an error.
        let err = locate_library(
            Some(Path::new("/nonexistent/libonnxruntime.so")),
            Some(versioned.clone().into()),
            Some(&image),
        )
        .unwrap_err();
        assert!(
            err.contains("explicit path") && err.contains("/nonexistent/libonnxruntime.so"),
            "{err}"
        );
        // The environment variable, then the own folder.
        let got = locate_library(None, Some(versioned_old.clone().into()), Some(&image));
        assert_eq!(got.unwrap(), canon(&versioned_old));
        let err = locate_library(None, Some("/nonexistent/ort".into()), Some(&image)).unwrap_err();
        assert!(err.contains(ORT_DYLIB_ENV), "{err}");
        let got = locate_library(None, Some(OsString::new()), Some(&image));
        assert_eq!(got.unwrap(), versioned);
        // A plain libonnxruntime.so is preferred.
        let plain = dir.path().join("libonnxruntime.so");
        std::fs::write(&plain, b"x").unwrap();
        assert_eq!(locate_library(None, None, Some(&image)).unwrap(), plain);
        // Nothing anywhere: the message lists all three sources.
        let empty = tempfile::tempdir().unwrap();
        let err = locate_library(None, None, Some(&empty.path().join("libdmat.so"))).unwrap_err();
        assert!(err.contains("no explicit path"), "{err}");
        assert!(err.contains("ORT_DYLIB_PATH not set"), "{err}");
        assert!(err.contains(&empty.path().display().to_string()), "{err}");
        let err = locate_library(Some(empty.path()), None, None).unwrap_err();
        assert!(err.contains("is a folder with no"), "{err}");
    }

    /// The file a symbol was loaded from.
    fn image_of(addr: *const libc::c_void) -> PathBuf {
        // SAFETY: as in `own_image_path`.
        unsafe {
            let mut info: libc::Dl_info = std::mem::zeroed();
            assert_ne!(libc::dladdr(addr, &mut info), 0);
            PathBuf::from(std::ffi::OsStr::from_bytes(
                CStr::from_ptr(info.dli_fname).to_bytes(),
            ))
        }
    }

    #[test]
    fn probe_refuses_a_file_that_is_not_a_library() {
        let dir = tempfile::tempdir().unwrap();
        let fake = dir.path().join("libonnxruntime.so");
        std::fs::write(&fake, b"not an ELF file").unwrap();
        let err = probe_library(&fake).unwrap_err();
        assert!(err.contains("cannot be loaded"), "{err}");
        // libc is a real library, but not ONNX Runtime.
        let err = probe_library(&image_of(libc::malloc as *const libc::c_void)).unwrap_err();
        assert!(err.contains("OrtGetApiBase"), "{err}");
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
