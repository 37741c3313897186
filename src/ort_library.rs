//! ONNX Runtime's shared library: finding and loading it, once per process
//! (sessions are [`crate::session::Net`]).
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

use ort::environment::Environment;

use crate::error::{Error, Result};

/// Environment variable naming the ONNX Runtime library file (or a folder holding it).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// File name looked for in a folder; `libonnxruntime.so.<version>` is also accepted.
const LIB_NAME: &str = "libonnxruntime.so";

/// The process-wide ONNX Runtime: where it was loaded from, and its environment
/// (ort allows one environment per process, ever, so it lives as long as the process).
pub(crate) struct Runtime {
    path: PathBuf,
    env: Environment,
}

pub(crate) static RUNTIME: OnceLock<Runtime> = OnceLock::new();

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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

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
    pub(crate) fn image_of(addr: *const libc::c_void) -> PathBuf {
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
}
