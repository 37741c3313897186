//! The C ABI (`include/dmat.h`, generated from this module by cbindgen).
//!
//! Conventions, for every function here:
//! - the body sits in the panic boundary (`panic.rs`); nothing unwinds into C;
//! - it returns a [`DmatStatus`] and, on failure, sets the thread's last error
//!   (`dmat_last_error()`) to a message naming the function and the argument;
//! - every pointer and `(pointer, length)` pair is checked before use
//!   (`args.rs`), lengths against `batch x dim`, inputs for NaN/Inf before
//!   anything is computed; outputs must not overlap inputs;
//! - outputs are written only when the call succeeds;
//! - argument order: the object, its options, inputs, then outputs, each
//!   buffer followed by its `size_t` count.
//!
//! The safety contract of every function is the header's: each pointer is
//! NULL only where its `Nullable:` line allows, and otherwise valid for the
//! count given with it.

#![allow(
    clippy::missing_safety_doc,
    reason = "the contract of each function is in its header comment"
)]
#![allow(
    clippy::too_many_arguments,
    reason = "C signatures pass every buffer with its count"
)]

mod args;
mod detect;
mod error;
mod error_text;
mod handle;
mod panic;

use std::ffi::{CStr, c_char};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use ndarray::ArrayView2;

use self::args::{
    Out, c_str, expect_batch, expect_disjoint, expect_finite, expect_len, flag, input,
    optional_input, optional_ref,
};
pub use self::detect::{DmatChain, DmatDetectResult};
pub use self::error::DmatStatus;
use self::error::{FfiError, fail};
use self::handle::{BoxedHandle, free_handle, handle_ref, into_handle};
use self::panic::boundary;
use crate::{
    Agent, AttackConfig, AttackKind, Backend, CheckConfig, FlaReading, Previous, Runtime,
    RuntimeInfo, RuntimeOptions, Start,
};

/// Version of the C ABI described by this header; dmat_abi_version() returns
/// the library's. They differ when the program was compiled against another
/// dmat.h than the libdmat it runs with. Raised whenever a function, struct
/// or enum changes (2: DmatOpenOptions.backend, DmatBackend,
/// dmat_runtime_backend(), dmat_runtime_backend_for(); 3:
/// DmatAttackOptions.reading, DmatFlaReading). Additions that leave
/// every existing function, struct and enum as it was (DmatChain,
/// DmatDetectResult, dmat_detect() and the dmat_chain_* functions) keep it,
/// so programs built against the previous header still start.
pub const DMAT_ABI_VERSION: u32 = 3;

/// Version of dmat this header was generated from (major).
pub const DMAT_VERSION_MAJOR: u32 = 0;
/// Version of dmat this header was generated from (minor).
pub const DMAT_VERSION_MINOR: u32 = 1;
/// Version of dmat this header was generated from (patch).
pub const DMAT_VERSION_PATCH: u32 = 0;

/// The integers C passes where the header says `DmatAgent`, `DmatAttack`,
/// `DmatBackend`, `DmatFlaReading`, `DmatStart` or `DmatStatus`. C may pass any `uint32_t`,
/// so dmat receives a plain `u32` and converts it: an unknown value is
/// `DMAT_STATUS_INVALID_ARGUMENT`, never undefined behaviour. cbindgen
/// writes each under its enum's name, whose C typedef is this `uint32_t`.
/// cbindgen:ignore
pub mod raw {
    pub type DmatAgent = u32;
    pub type DmatAttack = u32;
    pub type DmatBackend = u32;
    pub type DmatFlaReading = u32;
    pub type DmatStart = u32;
    pub type DmatStatus = u32;
}

/// One of the two players.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DmatAgent {
    /// The agent that attacks the victim's observation.
    Attacker = 0,
    /// The agent whose observation is attacked.
    Victim = 1,
}

/// Which attack computes a perturbation (see docs/runtime.md, "Perturbations").
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DmatAttack {
    /// Uniform noise in the eps ball.
    Random = 0,
    /// Minimise the victim's value.
    Vdiff = 1,
    /// Maximise the KL between the clean and perturbed victim policies.
    Mad = 2,
    /// Minimise the Robust Sarsa critic (needs rs_q in the bundle).
    Rs = 3,
    /// RS plus mad_weight x MAD (needs rs_q in the bundle).
    RsMad = 4,
    /// Forward-looking attack through the dynamics model, horizon h.
    Fla = 5,
}

/// Which objective DMAT_ATTACK_FLA maximises (see docs/method.md, "Two
/// readings of the forward-looking attack").
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DmatFlaReading {
    /// Sum over i = 0..h of V_a - V_v along the imagined rollout from the
    /// perturbed pair: delta moves the imagined state itself (the default).
    Literal = 0,
    /// Sum over i = 1..h of V_a - V_v along the imagined rollout from the
    /// true pair stepped with the victim's action on its perturbed
    /// observation: delta acts through that action only. Needs horizon >= 1.
    Consequence = 1,
}

/// Where projected gradient ascent starts.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DmatStart {
    /// delta = 0, except MAD and RS_MAD, which start at a random point.
    Auto = 0,
    /// delta = 0.
    Zero = 1,
    /// A uniform point in the ball, from the seed.
    Random = 2,
}

/// Which executor runs the networks and attacks of a runtime's calls. Both
/// run the same graphs and agree to within float rounding.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DmatBackend {
    /// dmat's own executor for small batches, ONNX Runtime for large ones
    /// (dmat_runtime_backend_for() says which a batch size gets).
    Auto = 0,
    /// dmat's own executor at every batch size.
    Native = 1,
    /// ONNX Runtime at every batch size.
    Ort = 2,
}

impl DmatAgent {
    fn to_agent(code: raw::DmatAgent, name: &str) -> Result<Agent, FfiError> {
        match code {
            c if c == DmatAgent::Attacker as u32 => Ok(Agent::Attacker),
            c if c == DmatAgent::Victim as u32 => Ok(Agent::Victim),
            _ => fail!(
                InvalidArgument,
                "{name} is {code}, not a DmatAgent (DMAT_AGENT_ATTACKER 0, DMAT_AGENT_VICTIM 1)"
            ),
        }
    }
}

impl DmatAttack {
    const ALL: [(DmatAttack, AttackKind); 6] = [
        (DmatAttack::Random, AttackKind::Random),
        (DmatAttack::Vdiff, AttackKind::Vdiff),
        (DmatAttack::Mad, AttackKind::Mad),
        (DmatAttack::Rs, AttackKind::Rs),
        (DmatAttack::RsMad, AttackKind::RsMad),
        (DmatAttack::Fla, AttackKind::Fla),
    ];

    fn to_kind(code: raw::DmatAttack, name: &str) -> Result<AttackKind, FfiError> {
        match Self::ALL.iter().find(|(c, _)| *c as u32 == code) {
            Some(&(_, k)) => Ok(k),
            None => fail!(
                InvalidArgument,
                "{name} is {code}, not a DmatAttack (DMAT_ATTACK_RANDOM 0 .. DMAT_ATTACK_FLA 5)"
            ),
        }
    }

    fn from_kind(kind: AttackKind) -> DmatAttack {
        Self::ALL
            .iter()
            .find(|(_, k)| *k == kind)
            .map(|&(c, _)| c)
            .expect("every attack kind has a C code")
    }
}

impl DmatFlaReading {
    const ALL: [(DmatFlaReading, FlaReading); 2] = [
        (DmatFlaReading::Literal, FlaReading::Literal),
        (DmatFlaReading::Consequence, FlaReading::Consequence),
    ];

    fn to_reading(code: raw::DmatFlaReading, name: &str) -> Result<FlaReading, FfiError> {
        match Self::ALL.iter().find(|(c, _)| *c as u32 == code) {
            Some(&(_, r)) => Ok(r),
            None => fail!(
                InvalidArgument,
                "{name} is {code}, not a DmatFlaReading (DMAT_FLA_READING_LITERAL 0, DMAT_FLA_READING_CONSEQUENCE 1)"
            ),
        }
    }

    fn from_reading(reading: FlaReading) -> DmatFlaReading {
        Self::ALL
            .iter()
            .find(|(_, r)| *r == reading)
            .map(|&(c, _)| c)
            .expect("every reading has a C code")
    }
}

impl DmatStart {
    const ALL: [(DmatStart, Start); 3] = [
        (DmatStart::Auto, Start::Auto),
        (DmatStart::Zero, Start::Zero),
        (DmatStart::Random, Start::Random),
    ];

    fn to_start(code: raw::DmatStart, name: &str) -> Result<Start, FfiError> {
        match Self::ALL.iter().find(|(c, _)| *c as u32 == code) {
            Some(&(_, s)) => Ok(s),
            None => fail!(
                InvalidArgument,
                "{name} is {code}, not a DmatStart (DMAT_START_AUTO 0, DMAT_START_ZERO 1, DMAT_START_RANDOM 2)"
            ),
        }
    }

    fn from_start(start: Start) -> DmatStart {
        Self::ALL
            .iter()
            .find(|(_, s)| *s == start)
            .map(|&(c, _)| c)
            .expect("every start has a C code")
    }
}

impl DmatBackend {
    const ALL: [(DmatBackend, Backend); 3] = [
        (DmatBackend::Auto, Backend::Auto),
        (DmatBackend::Native, Backend::Native),
        (DmatBackend::Ort, Backend::Ort),
    ];

    fn to_backend(code: raw::DmatBackend, name: &str) -> Result<Backend, FfiError> {
        match Self::ALL.iter().find(|(c, _)| *c as u32 == code) {
            Some(&(_, b)) => Ok(b),
            None => fail!(
                InvalidArgument,
                "{name} is {code}, not a DmatBackend (DMAT_BACKEND_AUTO 0, DMAT_BACKEND_NATIVE 1, DMAT_BACKEND_ORT 2)"
            ),
        }
    }

    fn from_backend(backend: Backend) -> DmatBackend {
        Self::ALL
            .iter()
            .find(|(_, b)| *b == backend)
            .map(|&(c, _)| c)
            .expect("every backend has a C code")
    }
}

/// An opened bundle (networks, ONNX Runtime sessions, attack graphs).
/// Thread safety: the handle is internally locked, so it may be used from
/// several threads at once; calls on one handle run one at a time (open one
/// runtime per thread to run in parallel). Free it with dmat_runtime_free().
pub struct DmatRuntime {
    _private: [u8; 0],
}

/// What a `DmatRuntime*` points to.
pub(crate) struct RuntimeHandle {
    /// Immutable after open: read without the lock.
    info: RuntimeInfo,
    /// The backend asked for at open (`Runtime::backend`); immutable too.
    backend: Backend,
    runtime: Mutex<Runtime>,
}

impl BoxedHandle for DmatRuntime {
    type Rust = RuntimeHandle;
}

const _: () = {
    const fn shared_across_threads<T: Send + Sync>() {}
    shared_across_threads::<RuntimeHandle>();
};

/// How to open a runtime; a NULL options pointer, or a zeroed struct, means
/// all defaults.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct DmatOpenOptions {
    /// ONNX Runtime shared library (the file, or a folder holding it), UTF-8.
    /// NULL: $ORT_DYLIB_PATH, then beside libdmat. Loaded once per process:
    /// the first successful load wins and later paths are ignored. Loaded
    /// whatever the backend.
    pub ort_library: *const c_char,
    /// Intra-op threads of every session; 0 means the default, 1.
    pub intra_threads: u32,
    /// Which executor runs the calls; 0 is DMAT_BACKEND_AUTO (the default).
    pub backend: raw::DmatBackend,
}

/// Sizes of an opened bundle.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DmatInfo {
    /// Attacker observation size (one row of an attacker obs batch).
    pub obs_att: usize,
    /// Victim observation size.
    pub obs_vic: usize,
    /// Attacker action size.
    pub act_att: usize,
    /// Victim action size.
    pub act_vic: usize,
    /// Number of victim observation entries an attack may change (see
    /// dmat_runtime_opponent_block()).
    pub opponent_block_len: usize,
    /// 1 if the bundle has the Robust Sarsa critic (RS attacks), else 0.
    pub has_rs_q: u32,
    /// The horizon the bundle was trained with (1 when it does not say).
    pub horizon: u32,
}

/// Settings of one perturbation. eps and step_size are in obs_scale units:
/// the ball is |delta_j| <= eps * obs_scale_j on the opponent block.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DmatAttackOptions {
    /// Which attack.
    pub kind: raw::DmatAttack,
    /// Radius of the ball, >= 0 (default 1.5).
    pub eps: f32,
    /// PGD steps, <= 10000 (default 5).
    pub steps: u32,
    /// PGD step size; <= 0 means eps / steps (the default).
    pub step_size: f32,
    /// Horizon h of DMAT_ATTACK_FLA, <= 64 (default 1).
    pub horizon: u32,
    /// Where PGD starts (default DMAT_START_AUTO).
    pub start: raw::DmatStart,
    /// Seed of random starts and of DMAT_ATTACK_RANDOM: same seed, same delta.
    pub seed: u64,
    /// Weight of the MAD term of DMAT_ATTACK_RS_MAD, >= 0 (default 1).
    pub mad_weight: f32,
    /// Which objective DMAT_ATTACK_FLA maximises (default
    /// DMAT_FLA_READING_LITERAL); DMAT_FLA_READING_CONSEQUENCE needs
    /// horizon >= 1. Ignored by the other attacks.
    pub reading: raw::DmatFlaReading,
}

/// Settings of dmat_check().
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DmatCheckOptions {
    /// The forward-looking attack whose strength is measured, in the reading
    /// its `reading` names (kind and start are ignored: DMAT_ATTACK_FLA from
    /// delta = 0).
    pub fla: DmatAttackOptions,
    /// The MAD attack used for the action deviation (kind ignored).
    pub mad: DmatAttackOptions,
    /// 1: write the victim observation with a flagged opponent block replaced
    /// by the dynamics model's prediction (needs the previous step); 0: don't.
    pub filter: u32,
}

/// Per-sample answers of dmat_check().
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DmatCheckResult {
    /// How far the strongest FLA perturbation inside eps lowers the victim's
    /// objective, >= 0.
    pub fla_drop: f32,
    /// ||mu_v(s_v + delta_mad) - mu_v(s_v)||_2 under the MAD perturbation.
    pub mad_deviation: f32,
    /// RMS over the opponent block of (observed - predicted) / obs_scale; 0
    /// when no previous step was given (never NaN).
    pub residual: f32,
    /// 1 if residual was computed (a previous step was given), else 0.
    pub has_residual: u32,
    /// 1 if residual exceeds the bundle's calibrated threshold, else 0.
    pub flagged: u32,
}

impl From<&AttackConfig> for DmatAttackOptions {
    fn from(c: &AttackConfig) -> DmatAttackOptions {
        DmatAttackOptions {
            kind: DmatAttack::from_kind(c.kind) as u32,
            eps: c.eps,
            steps: u32::try_from(c.steps).unwrap_or(u32::MAX),
            step_size: c.step_size.unwrap_or(0.0),
            horizon: u32::try_from(c.horizon).unwrap_or(u32::MAX),
            start: DmatStart::from_start(c.start) as u32,
            seed: c.seed,
            mad_weight: c.mad_weight,
            reading: DmatFlaReading::from_reading(c.reading) as u32,
        }
    }
}

impl DmatAttackOptions {
    /// The attack these options describe; `kind` replaces the C one when given.
    fn to_config(self, name: &str, kind: Option<AttackKind>) -> Result<AttackConfig, FfiError> {
        let cfg = AttackConfig {
            kind: match kind {
                Some(k) => k,
                None => DmatAttack::to_kind(self.kind, &format!("{name}.kind"))?,
            },
            eps: self.eps,
            steps: self.steps as usize,
            // NaN is not <= 0: it stays, and validate() refuses it.
            step_size: (self.step_size > 0.0 || self.step_size.is_nan()).then_some(self.step_size),
            horizon: self.horizon as usize,
            start: DmatStart::to_start(self.start, &format!("{name}.start"))?,
            seed: self.seed,
            mad_weight: self.mad_weight,
            reading: DmatFlaReading::to_reading(self.reading, &format!("{name}.reading"))?,
        };
        cfg.validate()
            .map_err(|e| FfiError::new(DmatStatus::InvalidArgument, format!("{name}: {e}")))?;
        Ok(cfg)
    }
}

/// The version of the C ABI this libdmat implements; compare it with
/// DMAT_ABI_VERSION from the header the program was compiled with.
/// Returns the ABI version.
/// Nullable: none.
#[unsafe(no_mangle)]
pub extern "C" fn dmat_abi_version() -> u32 {
    boundary!("dmat_abi_version", DMAT_ABI_VERSION, || DMAT_ABI_VERSION)
}

const VERSION: &CStr =
    match CStr::from_bytes_with_nul(concat!(env!("CARGO_PKG_VERSION"), "\0").as_bytes()) {
        Ok(v) => v,
        Err(_) => panic!("the crate version holds a NUL byte"),
    };

/// The version of this libdmat, e.g. "0.1.0" (DMAT_VERSION_MAJOR.MINOR.PATCH
/// of its own header).
/// Returns a static NUL-terminated string.
/// Nullable: none (never returns NULL).
#[unsafe(no_mangle)]
pub extern "C" fn dmat_version() -> *const c_char {
    boundary!("dmat_version", VERSION.as_ptr(), || VERSION.as_ptr())
}

/// Opens the bundle in the folder bundle_dir (bundle.json plus its ONNX
/// files), validates it, loads ONNX Runtime if needed and prepares every
/// attack; on success *out is a new runtime to free with dmat_runtime_free().
/// Returns DMAT_STATUS_OK; NULL_POINTER, UTF8, INVALID_ARGUMENT, IO, MANIFEST,
/// SHA_MISMATCH, ONNX, UNSUPPORTED_OP, GRAPH, LIBRARY, ORT; *out is left
/// unchanged on failure (an unknown options->backend is INVALID_ARGUMENT,
/// refused before the bundle is read or ONNX Runtime loaded).
/// Nullable: options (all defaults).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_runtime_open(
    bundle_dir: *const c_char,
    options: *const DmatOpenOptions,
    out: *mut *mut DmatRuntime,
) -> DmatStatus {
    boundary!("dmat_runtime_open", || {
        let out = unsafe { Out::one(out, "out") }?;
        let dir = unsafe { c_str(bundle_dir, "bundle_dir") }?;
        let mut opts = RuntimeOptions::default();
        if let Some(o) = unsafe { optional_ref(options, "options") }? {
            if !o.ort_library.is_null() {
                let lib = unsafe { c_str(o.ort_library, "options->ort_library") }?;
                opts.ort_library = Some(PathBuf::from(lib));
            }
            if o.intra_threads > 0 {
                opts.intra_threads = o.intra_threads as usize;
            }
            opts.backend = DmatBackend::to_backend(o.backend, "options->backend")?;
        }
        let runtime = Runtime::open(Path::new(dir), &opts)?;
        let handle = RuntimeHandle {
            info: runtime.info().clone(),
            backend: runtime.backend(),
            runtime: Mutex::new(runtime),
        };
        let ptr = into_handle::<DmatRuntime>(handle);
        out.write(std::iter::once(ptr))
    })
}

/// Frees a runtime from dmat_runtime_open(); it must not be in use by another
/// thread, and must not be used afterwards.
/// Returns nothing.
/// Nullable: rt (then nothing happens).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_runtime_free(rt: *mut DmatRuntime) {
    boundary!("dmat_runtime_free", (), || {
        // SAFETY: NULL or a live handle no one else uses, by the contract.
        unsafe { free_handle(rt) }
    })
}

/// Writes the sizes of the opened bundle to *out.
/// Returns DMAT_STATUS_OK or NULL_POINTER.
/// Nullable: none.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_runtime_info(
    rt: *const DmatRuntime,
    out: *mut DmatInfo,
) -> DmatStatus {
    boundary!("dmat_runtime_info", || {
        let h = unsafe { handle_ref(rt, "rt") }?;
        let out = unsafe { Out::one(out, "out") }?;
        let i = &h.info;
        let info = DmatInfo {
            obs_att: i.obs_att,
            obs_vic: i.obs_vic,
            act_att: i.act_att,
            act_vic: i.act_vic,
            opponent_block_len: i.opponent_block.len(),
            has_rs_q: u32::from(i.has_rs_q),
            horizon: u32::try_from(i.horizon).unwrap_or(u32::MAX),
        };
        out.write(std::iter::once(info))
    })
}

/// Writes the indices of the victim observation entries an attack may change
/// (the opponent block, ascending) to out[0 .. opponent_block_len).
/// Returns DMAT_STATUS_OK; NULL_POINTER; LENGTH if out_len < opponent_block_len.
/// Nullable: out when out_len is 0 and the block is empty.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_runtime_opponent_block(
    rt: *const DmatRuntime,
    out: *mut usize,
    out_len: usize,
) -> DmatStatus {
    boundary!("dmat_runtime_opponent_block", || {
        let h = unsafe { handle_ref(rt, "rt") }?;
        let block = &h.info.opponent_block;
        if out.is_null() && out_len == 0 && block.is_empty() {
            return Ok(());
        }
        if out_len < block.len() {
            fail!(
                Length,
                "out_len is {out_len} but the opponent block has {} entries",
                block.len()
            );
        }
        // Only the first opponent_block_len entries are written.
        let out = unsafe { Out::new(out, block.len(), "out") }?;
        out.write(block.iter().copied())
    })
}

/// Writes to *out the backend asked for at open (options->backend;
/// DMAT_BACKEND_AUTO for NULL options).
/// Returns DMAT_STATUS_OK or NULL_POINTER.
/// Nullable: none.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_runtime_backend(
    rt: *const DmatRuntime,
    out: *mut raw::DmatBackend,
) -> DmatStatus {
    boundary!("dmat_runtime_backend", || {
        let h = unsafe { handle_ref(rt, "rt") }?;
        let out = unsafe { Out::one(out, "out") }?;
        out.write(std::iter::once(DmatBackend::from_backend(h.backend) as u32))
    })
}

/// Writes to *out the executor a call of batch rows runs on:
/// DMAT_BACKEND_NATIVE or DMAT_BACKEND_ORT, never DMAT_BACKEND_AUTO (which
/// picks one by the batch size).
/// Returns DMAT_STATUS_OK; NULL_POINTER, INVALID_ARGUMENT (batch 0).
/// Nullable: none.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_runtime_backend_for(
    rt: *const DmatRuntime,
    batch: usize,
    out: *mut raw::DmatBackend,
) -> DmatStatus {
    boundary!("dmat_runtime_backend_for", || {
        let h = unsafe { handle_ref(rt, "rt") }?;
        expect_batch(batch)?;
        let out = unsafe { Out::one(out, "out") }?;
        // Runtime::backend_for without the lock: it depends on the backend
        // asked at open and the batch only (tested below).
        let b = h.backend.resolve(batch);
        out.write(std::iter::once(DmatBackend::from_backend(b) as u32))
    })
}

/// A checked `[batch, dim]` input and the memory it covers.
struct Rows<'a> {
    view: ArrayView2<'a, f32>,
    span: args::Span,
}

/// Checks `(ptr, len)` as `batch` rows of `dim` values; the slice is made
/// only once `len` is known to be `batch x dim`. Finiteness is checked
/// separately ([`finite`]), after every pointer and length.
///
/// # Safety
/// As [`args::input`].
unsafe fn rows<'a>(
    ptr: *const f32,
    len: usize,
    name: &'static str,
    batch: usize,
    (dim_name, dim): (&str, usize),
) -> Result<Rows<'a>, FfiError> {
    if ptr.is_null() {
        fail!(NullPointer, "{name} is NULL");
    }
    expect_len(&format!("{name}_len"), len, batch, dim_name, dim)?;
    let (values, span) = unsafe { input(ptr, len, name) }?;
    let view = ArrayView2::from_shape((batch, dim), values)
        .map_err(|e| FfiError::new(DmatStatus::Length, format!("{name}: {e}")))?;
    Ok(Rows { view, span })
}

/// The finiteness check of [`rows`], run once every pointer and length is known good.
fn finite(name: &str, r: &Rows<'_>) -> Result<(), FfiError> {
    let dim = r.view.ncols();
    expect_finite(name, r.view.as_slice().unwrap_or(&[]), dim)
}

fn obs_dim(info: &RuntimeInfo, agent: Agent) -> (&'static str, usize) {
    match agent {
        Agent::Attacker => ("obs_att", info.obs_att),
        Agent::Victim => ("obs_vic", info.obs_vic),
    }
}

/// Runs an agent's policy on a batch of observations (obs: batch x obs_dim of
/// the agent) and writes its deterministic actions (actions: batch x act_dim):
/// the policy mean clipped to the bundle's action bounds.
/// Returns DMAT_STATUS_OK; NULL_POINTER, LENGTH, NON_FINITE, INVALID_ARGUMENT
/// (unknown agent, batch 0, overlapping buffers), ORT, PANIC.
/// Nullable: none.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_act(
    rt: *mut DmatRuntime,
    agent: raw::DmatAgent,
    obs: *const f32,
    obs_len: usize,
    batch: usize,
    actions: *mut f32,
    actions_len: usize,
) -> DmatStatus {
    boundary!("dmat_act", || {
        let h = unsafe { handle_ref(rt.cast_const(), "rt") }?;
        let agent = DmatAgent::to_agent(agent, "agent")?;
        expect_batch(batch)?;
        let (act_name, ad) = match agent {
            Agent::Attacker => ("act_att", h.info.act_att),
            Agent::Victim => ("act_vic", h.info.act_vic),
        };
        let obs = unsafe { rows(obs, obs_len, "obs", batch, obs_dim(&h.info, agent)) }?;
        let out = unsafe { Out::new(actions, actions_len, "actions") }?;
        expect_len("actions_len", actions_len, batch, act_name, ad)?;
        expect_disjoint(&[out.span()], &[obs.span])?;
        finite("obs", &obs)?;
        let a = panic::lock(&h.runtime)?.act(agent, obs.view)?;
        out.write(a.iter().copied())
    })
}

/// Runs an agent's value network on a batch of observations (obs: batch x
/// obs_dim of the agent) and writes one value per row (values: batch).
/// Returns DMAT_STATUS_OK; NULL_POINTER, LENGTH, NON_FINITE, INVALID_ARGUMENT,
/// ORT, PANIC.
/// Nullable: none.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_value(
    rt: *mut DmatRuntime,
    agent: raw::DmatAgent,
    obs: *const f32,
    obs_len: usize,
    batch: usize,
    values: *mut f32,
    values_len: usize,
) -> DmatStatus {
    boundary!("dmat_value", || {
        let h = unsafe { handle_ref(rt.cast_const(), "rt") }?;
        let agent = DmatAgent::to_agent(agent, "agent")?;
        expect_batch(batch)?;
        let obs = unsafe { rows(obs, obs_len, "obs", batch, obs_dim(&h.info, agent)) }?;
        let out = unsafe { Out::new(values, values_len, "values") }?;
        if values_len != batch {
            fail!(
                Length,
                "values_len is {values_len} but batch is {batch} (one value per row)"
            );
        }
        expect_disjoint(&[out.span()], &[obs.span])?;
        finite("obs", &obs)?;
        let v = panic::lock(&h.runtime)?.value(agent, obs.view)?;
        out.write(v.into_iter())
    })
}

/// Writes the defaults to *out: DMAT_ATTACK_FLA, eps 1.5, 5 steps, step
/// size eps / steps, horizon 1, DMAT_START_AUTO, seed 0, mad_weight 1,
/// DMAT_FLA_READING_LITERAL.
/// Returns nothing.
/// Nullable: out (then nothing happens).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_attack_options_default(out: *mut DmatAttackOptions) {
    boundary!("dmat_attack_options_default", (), || {
        if let Ok(out) = unsafe { Out::one(out, "out") } {
            let _ = out.write(std::iter::once(DmatAttackOptions::from(
                &AttackConfig::default(),
            )));
        }
    })
}

/// Perturbs the victim's observation with an attack: writes to
/// perturbed_obs_vic (batch x obs_vic) the victim observation with delta
/// added on the opponent block, |delta_j| <= eps * obs_scale_j; every other
/// entry is copied unchanged. obs_att is batch x obs_att, obs_vic batch x obs_vic.
/// Returns DMAT_STATUS_OK; NULL_POINTER, LENGTH, NON_FINITE, INVALID_ARGUMENT
/// (bad options, batch 0, perturbed_obs_vic overlapping an input),
/// MISSING_NETWORK (RS attacks without rs_q), ORT, PANIC.
/// Nullable: opts (the defaults of dmat_attack_options_default()).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_perturb(
    rt: *mut DmatRuntime,
    opts: *const DmatAttackOptions,
    obs_att: *const f32,
    obs_att_len: usize,
    obs_vic: *const f32,
    obs_vic_len: usize,
    batch: usize,
    perturbed_obs_vic: *mut f32,
    perturbed_len: usize,
) -> DmatStatus {
    boundary!("dmat_perturb", || {
        let h = unsafe { handle_ref(rt.cast_const(), "rt") }?;
        let cfg = match unsafe { optional_ref(opts, "opts") }? {
            Some(o) => o.to_config("opts", None)?,
            None => AttackConfig::default(),
        };
        expect_batch(batch)?;
        let i = &h.info;
        let oa = unsafe {
            rows(
                obs_att,
                obs_att_len,
                "obs_att",
                batch,
                ("obs_att", i.obs_att),
            )
        }?;
        let ov = unsafe {
            rows(
                obs_vic,
                obs_vic_len,
                "obs_vic",
                batch,
                ("obs_vic", i.obs_vic),
            )
        }?;
        let out = unsafe { Out::new(perturbed_obs_vic, perturbed_len, "perturbed_obs_vic") }?;
        expect_len("perturbed_len", perturbed_len, batch, "obs_vic", i.obs_vic)?;
        expect_disjoint(&[out.span()], &[oa.span, ov.span])?;
        finite("obs_att", &oa)?;
        finite("obs_vic", &ov)?;
        let p = panic::lock(&h.runtime)?.perturb(oa.view, ov.view, &cfg)?;
        out.write(p.obs_vic.iter().copied())
    })
}

/// Writes the defaults to *out: fla and mad as dmat_attack_options_default()
/// with kind DMAT_ATTACK_FLA and DMAT_ATTACK_MAD, filter 0.
/// Returns nothing.
/// Nullable: out (then nothing happens).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_check_options_default(out: *mut DmatCheckOptions) {
    boundary!("dmat_check_options_default", (), || {
        if let Ok(out) = unsafe { Out::one(out, "out") } {
            let d = CheckConfig::default();
            let opts = DmatCheckOptions {
                fla: DmatAttackOptions::from(&d.fla),
                mad: DmatAttackOptions::from(&d.mad),
                filter: u32::from(d.filter),
            };
            let _ = out.write(std::iter::once(opts));
        }
    })
}

/// Online robustness check of the current state (obs_att: batch x obs_att,
/// obs_vic: batch x obs_vic), one DmatCheckResult per row (results: batch):
/// the FLA drop, the MAD action deviation and, given the previous step
/// (prev_obs_att, prev_obs_vic: batch x obs dims; prev_act_att, prev_act_vic:
/// batch x act dims; the observations as received, not filtered ones), the
/// dynamics residual and whether it is flagged. With
/// filtered_obs_vic (batch x obs_vic; needs the previous step and
/// opts->filter = 1) it also writes the victim observation with each
/// flagged row's opponent block replaced by the dynamics prediction.
/// Returns DMAT_STATUS_OK; NULL_POINTER (also: only some prev_* given),
/// LENGTH, NON_FINITE, INVALID_ARGUMENT, MISSING_NETWORK, ORT, PANIC.
/// Nullable: opts (dmat_check_options_default()); prev_obs_att, prev_obs_vic,
/// prev_act_att, prev_act_vic (all four or none, with counts 0: no residual);
/// filtered_obs_vic (with filtered_len 0).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn dmat_check(
    rt: *mut DmatRuntime,
    opts: *const DmatCheckOptions,
    obs_att: *const f32,
    obs_att_len: usize,
    obs_vic: *const f32,
    obs_vic_len: usize,
    prev_obs_att: *const f32,
    prev_obs_att_len: usize,
    prev_obs_vic: *const f32,
    prev_obs_vic_len: usize,
    prev_act_att: *const f32,
    prev_act_att_len: usize,
    prev_act_vic: *const f32,
    prev_act_vic_len: usize,
    batch: usize,
    results: *mut DmatCheckResult,
    results_len: usize,
    filtered_obs_vic: *mut f32,
    filtered_len: usize,
) -> DmatStatus {
    boundary!("dmat_check", || {
        let h = unsafe { handle_ref(rt.cast_const(), "rt") }?;
        let cfg = match unsafe { optional_ref(opts, "opts") }? {
            Some(o) => CheckConfig {
                fla: o.fla.to_config("opts->fla", Some(AttackKind::Fla))?,
                mad: o.mad.to_config("opts->mad", Some(AttackKind::Mad))?,
                filter: flag(o.filter, "opts->filter")?,
            },
            None => CheckConfig::default(),
        };
        expect_batch(batch)?;
        let i = &h.info;
        let oa = unsafe {
            rows(
                obs_att,
                obs_att_len,
                "obs_att",
                batch,
                ("obs_att", i.obs_att),
            )
        }?;
        let ov = unsafe {
            rows(
                obs_vic,
                obs_vic_len,
                "obs_vic",
                batch,
                ("obs_vic", i.obs_vic),
            )
        }?;

        // The previous step: all four arrays or none.
        let prev_args = [
            (
                prev_obs_att,
                prev_obs_att_len,
                "prev_obs_att",
                ("obs_att", i.obs_att),
            ),
            (
                prev_obs_vic,
                prev_obs_vic_len,
                "prev_obs_vic",
                ("obs_vic", i.obs_vic),
            ),
            (
                prev_act_att,
                prev_act_att_len,
                "prev_act_att",
                ("act_att", i.act_att),
            ),
            (
                prev_act_vic,
                prev_act_vic_len,
                "prev_act_vic",
                ("act_vic", i.act_vic),
            ),
        ];
        let given: Vec<&str> = prev_args
            .iter()
            .filter(|a| !a.0.is_null())
            .map(|a| a.2)
            .collect();
        let mut prev = Vec::new();
        for (ptr, len, name, dim) in prev_args {
            if given.is_empty() {
                unsafe { optional_input(ptr, len, name, &format!("{name}_len")) }?;
            } else if ptr.is_null() {
                fail!(
                    NullPointer,
                    "{name} is NULL but {} given: pass all four previous-step arrays, or none",
                    given.join(", ")
                );
            } else {
                prev.push((name, unsafe { rows(ptr, len, name, batch, dim) }?));
            }
        }

        let out = unsafe { Out::new(results, results_len, "results") }?;
        if results_len != batch {
            fail!(Length, "results_len is {results_len} but batch is {batch}");
        }
        let filtered = if filtered_obs_vic.is_null() {
            if filtered_len != 0 {
                fail!(
                    NullPointer,
                    "filtered_obs_vic is NULL but filtered_len is {filtered_len}"
                );
            }
            None
        } else {
            if prev.is_empty() {
                fail!(
                    InvalidArgument,
                    "filtered_obs_vic is given but no previous step: filtering needs prev_*"
                );
            }
            if !cfg.filter {
                fail!(
                    InvalidArgument,
                    "filtered_obs_vic is given but opts->filter is 0 (or opts is NULL)"
                );
            }
            let f = unsafe { Out::new(filtered_obs_vic, filtered_len, "filtered_obs_vic") }?;
            expect_len("filtered_len", filtered_len, batch, "obs_vic", i.obs_vic)?;
            Some(f)
        };

        let mut inputs = vec![oa.span, ov.span];
        inputs.extend(prev.iter().map(|(_, r)| r.span));
        let mut outputs = vec![out.span()];
        outputs.extend(filtered.as_ref().map(Out::span));
        expect_disjoint(&outputs, &inputs)?;
        finite("obs_att", &oa)?;
        finite("obs_vic", &ov)?;
        for (name, r) in &prev {
            finite(name, r)?;
        }

        let previous = match &prev[..] {
            [(_, oa), (_, ov), (_, aa), (_, av)] => Some(Previous {
                obs_att: oa.view,
                obs_vic: ov.view,
                act_att: aa.view,
                act_vic: av.view,
            }),
            _ => None,
        };
        let report = panic::lock(&h.runtime)?.check(oa.view, ov.view, previous, &cfg)?;
        if report.fla_drop.len() != batch || report.mad_deviation.len() != batch {
            fail!(
                Length,
                "the check returned {} results for batch {batch}",
                report.fla_drop.len()
            );
        }
        let per_row = (0..batch).map(|b| DmatCheckResult {
            fla_drop: report.fla_drop[b],
            mad_deviation: report.mad_deviation[b],
            residual: report.residual.as_ref().map_or(0.0, |r| r[b]),
            has_residual: u32::from(report.residual.is_some()),
            flagged: u32::from(report.flagged.as_ref().is_some_and(|f| f[b])),
        });
        match (filtered, &report.filtered_obs_vic) {
            (Some(f), Some(values)) => f.write(values.iter().copied())?,
            (Some(_), None) => fail!(
                InvalidArgument,
                "the check returned no filtered observation"
            ),
            (None, _) => {}
        }
        out.write(per_row)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_version_matches_the_crate() {
        let v = |s: &str| s.parse::<u32>().unwrap();
        assert_eq!(DMAT_VERSION_MAJOR, v(env!("CARGO_PKG_VERSION_MAJOR")));
        assert_eq!(DMAT_VERSION_MINOR, v(env!("CARGO_PKG_VERSION_MINOR")));
        assert_eq!(DMAT_VERSION_PATCH, v(env!("CARGO_PKG_VERSION_PATCH")));
        // SAFETY: a static C string.
        let s = unsafe { CStr::from_ptr(dmat_version()) };
        assert_eq!(s.to_str().unwrap(), env!("CARGO_PKG_VERSION"));
        assert_eq!(dmat_abi_version(), DMAT_ABI_VERSION);
    }

    #[test]
    fn enums_are_u32_and_codes_round_trip() {
        assert_eq!(size_of::<DmatStatus>(), 4);
        for (c, k) in DmatAttack::ALL {
            assert_eq!(DmatAttack::to_kind(c as u32, "k").unwrap(), k);
            assert_eq!(DmatAttack::from_kind(k), c);
        }
        for (c, s) in DmatStart::ALL {
            assert_eq!(DmatStart::to_start(c as u32, "s").unwrap(), s);
        }
        let e = DmatAttack::to_kind(6, "opts.kind").unwrap_err();
        assert_eq!(e.status, DmatStatus::InvalidArgument);
        assert!(
            e.msg.starts_with("opts.kind is 6, not a DmatAttack"),
            "{}",
            e.msg
        );
        assert_eq!(DmatAgent::to_agent(1, "agent").unwrap(), Agent::Victim);
        assert!(DmatAgent::to_agent(2, "agent").is_err());
        for (c, b) in DmatBackend::ALL {
            assert_eq!(DmatBackend::to_backend(c as u32, "b").unwrap(), b);
            assert_eq!(DmatBackend::from_backend(b), c);
        }
        assert_eq!(
            DmatBackend::Auto as u32,
            0,
            "a zeroed DmatOpenOptions is auto"
        );
        let e = DmatBackend::to_backend(3, "options->backend").unwrap_err();
        assert_eq!(e.status, DmatStatus::InvalidArgument);
        assert!(
            e.msg
                .starts_with("options->backend is 3, not a DmatBackend"),
            "{}",
            e.msg
        );
    }

    #[test]
    fn default_options_round_trip_to_the_rust_defaults() {
        let mut o = DmatAttackOptions::from(&AttackConfig::new(AttackKind::Random));
        unsafe { dmat_attack_options_default(&mut o) };
        assert_eq!(o.to_config("opts", None).unwrap(), AttackConfig::default());
        assert_eq!(o.kind, DmatAttack::Fla as u32);
        assert_eq!((o.eps, o.steps, o.step_size, o.horizon), (1.5, 5, 0.0, 1));
        let mut c = DmatCheckOptions {
            fla: o,
            mad: o,
            filter: 7,
        };
        unsafe { dmat_check_options_default(&mut c) };
        assert_eq!((c.mad.kind, c.filter), (DmatAttack::Mad as u32, 0));
        unsafe { dmat_attack_options_default(std::ptr::null_mut()) };
        unsafe { dmat_check_options_default(std::ptr::null_mut()) };

        let bad = DmatAttackOptions { eps: -1.0, ..o };
        let e = bad.to_config("opts", None).unwrap_err();
        assert_eq!(e.status, DmatStatus::InvalidArgument);
        assert!(e.msg.starts_with("opts: attack.eps"), "{}", e.msg);
        let nan_step = DmatAttackOptions {
            step_size: f32::NAN,
            ..o
        };
        assert!(nan_step.to_config("opts", None).is_err());
        let explicit = DmatAttackOptions {
            step_size: 0.1,
            ..o
        };
        assert_eq!(
            explicit.to_config("opts", None).unwrap().step_size,
            Some(0.1)
        );
    }

    #[test]
    fn argument_errors_before_any_runtime() {
        let mut rt: *mut DmatRuntime = std::ptr::null_mut();
        let s = unsafe { dmat_runtime_open(std::ptr::null(), std::ptr::null(), &mut rt) };
        assert_eq!(s, DmatStatus::NullPointer);
        assert!(error::last_error_string().starts_with("dmat_runtime_open: bundle_dir is NULL"));
        let s = unsafe {
            dmat_runtime_open(
                c"/nonexistent/dmat/bundle".as_ptr(),
                std::ptr::null(),
                &mut rt,
            )
        };
        assert_eq!(s, DmatStatus::Io, "{}", error::last_error_string());
        assert!(rt.is_null(), "out is untouched on failure");
        let mut info = DmatInfo::default();
        assert_eq!(
            unsafe { dmat_runtime_info(std::ptr::null(), &mut info) },
            DmatStatus::NullPointer
        );
        let (obs, mut act) = ([0f32; 4], [0f32; 4]);
        let s = unsafe {
            dmat_act(
                std::ptr::null_mut(),
                0,
                obs.as_ptr(),
                4,
                1,
                act.as_mut_ptr(),
                4,
            )
        };
        assert_eq!(s, DmatStatus::NullPointer);
        assert_eq!(error::last_error_string(), "dmat_act: rt is NULL");
        unsafe { dmat_runtime_free(std::ptr::null_mut()) };
    }

    /// options->backend reaches the runtime; dmat_runtime_backend_for() says
    /// what Runtime::backend_for() says; an unknown backend is refused.
    #[test]
    fn backend_option_and_queries() {
        let tmp = tempfile::tempdir().unwrap();
        crate::synth::write_bundle(tmp.path(), &crate::synth::SynthSpec::small(3)).unwrap();
        let dir = std::ffi::CString::new(tmp.path().to_str().unwrap()).unwrap();
        let zeroed = DmatOpenOptions {
            ort_library: std::ptr::null(),
            intra_threads: 0,
            backend: 0,
        };
        let mut rt: *mut DmatRuntime = std::ptr::null_mut();
        let bad = DmatOpenOptions {
            backend: 3,
            ..zeroed
        };
        let s = unsafe { dmat_runtime_open(dir.as_ptr(), &bad, &mut rt) };
        assert_eq!(s, DmatStatus::InvalidArgument);
        assert_eq!(
            error::last_error_string(),
            "dmat_runtime_open: options->backend is 3, not a DmatBackend \
             (DMAT_BACKEND_AUTO 0, DMAT_BACKEND_NATIVE 1, DMAT_BACKEND_ORT 2)"
        );
        assert!(rt.is_null(), "out is untouched on failure");

        let batches = [
            1,
            crate::NATIVE_MAX_BATCH,
            crate::NATIVE_MAX_BATCH + 1,
            4096,
        ];
        for (code, backend) in DmatBackend::ALL {
            let opts = DmatOpenOptions {
                backend: code as u32,
                ..zeroed
            };
            let s = unsafe { dmat_runtime_open(dir.as_ptr(), &opts, &mut rt) };
            assert_eq!(s, DmatStatus::Ok, "{}", error::last_error_string());
            let mut got = u32::MAX;
            assert_eq!(
                unsafe { dmat_runtime_backend(rt, &mut got) },
                DmatStatus::Ok
            );
            assert_eq!(got, code as u32);
            let h = unsafe { handle_ref(rt.cast_const(), "rt") }.unwrap();
            let runtime = h.runtime.lock().unwrap();
            assert_eq!(runtime.backend(), backend);
            for batch in batches {
                let s = unsafe { dmat_runtime_backend_for(rt, batch, &mut got) };
                assert_eq!(s, DmatStatus::Ok);
                let want = runtime.backend_for(batch);
                assert_eq!(
                    got,
                    DmatBackend::from_backend(want) as u32,
                    "{backend} {batch}"
                );
                assert_ne!(got, DmatBackend::Auto as u32);
            }
            drop(runtime);
            got = 77;
            let s = unsafe { dmat_runtime_backend_for(rt, 0, &mut got) };
            assert_eq!(s, DmatStatus::InvalidArgument);
            assert_eq!(
                error::last_error_string(),
                "dmat_runtime_backend_for: batch is 0; it must be at least 1"
            );
            let s = unsafe { dmat_runtime_backend_for(rt, 1, std::ptr::null_mut()) };
            assert_eq!(s, DmatStatus::NullPointer);
            let s = unsafe { dmat_runtime_backend_for(std::ptr::null(), 1, &mut got) };
            assert_eq!(s, DmatStatus::NullPointer);
            let s = unsafe { dmat_runtime_backend(rt, std::ptr::null_mut()) };
            assert_eq!(s, DmatStatus::NullPointer);
            let s = unsafe { dmat_runtime_backend(std::ptr::null(), &mut got) };
            assert_eq!(s, DmatStatus::NullPointer);
            assert_eq!(got, 77, "out is untouched on failure");
            unsafe { dmat_runtime_free(rt) };
            rt = std::ptr::null_mut();
        }

        let s = unsafe { dmat_runtime_open(dir.as_ptr(), std::ptr::null(), &mut rt) };
        assert_eq!(s, DmatStatus::Ok, "{}", error::last_error_string());
        let mut got = u32::MAX;
        assert_eq!(
            unsafe { dmat_runtime_backend(rt, &mut got) },
            DmatStatus::Ok
        );
        assert_eq!(got, DmatBackend::Auto as u32, "NULL options: auto");
        unsafe { dmat_runtime_free(rt) };
    }

    /// The header promises a handle may be shared by threads: concurrent
    /// calls on one runtime give what a lone call gives.
    #[test]
    fn one_runtime_shared_by_threads() {
        let tmp = tempfile::tempdir().unwrap();
        crate::synth::write_bundle(tmp.path(), &crate::synth::SynthSpec::small(3)).unwrap();
        let dir = std::ffi::CString::new(tmp.path().to_str().unwrap()).unwrap();
        let mut rt: *mut DmatRuntime = std::ptr::null_mut();
        let s = unsafe { dmat_runtime_open(dir.as_ptr(), std::ptr::null(), &mut rt) };
        assert_eq!(s, DmatStatus::Ok, "{}", error::last_error_string());
        let mut info = DmatInfo::default();
        assert_eq!(unsafe { dmat_runtime_info(rt, &mut info) }, DmatStatus::Ok);

        let batch = 2;
        let (na, nv) = (info.obs_att, info.obs_vic);
        let oa: Vec<f32> = (0..batch * na).map(|k| (k as f32 * 0.37).sin()).collect();
        let ov: Vec<f32> = (0..batch * nv).map(|k| (k as f32 * 0.53).cos()).collect();
        let perturb = |rt: *mut DmatRuntime| {
            let mut out = vec![0f32; batch * nv];
            let s = unsafe {
                dmat_perturb(
                    rt,
                    std::ptr::null(),
                    oa.as_ptr(),
                    oa.len(),
                    ov.as_ptr(),
                    ov.len(),
                    batch,
                    out.as_mut_ptr(),
                    out.len(),
                )
            };
            assert_eq!(s, DmatStatus::Ok, "{}", error::last_error_string());
            out
        };
        let alone = perturb(rt);

        /// The raw handle, shared as the header allows.
        #[derive(Clone, Copy)]
        struct Shared(*mut DmatRuntime);
        // SAFETY: DmatRuntime is internally locked (RuntimeHandle: Send + Sync).
        unsafe impl Send for Shared {}
        unsafe impl Sync for Shared {}
        let shared = Shared(rt);
        std::thread::scope(|s| {
            let workers: Vec<_> = (0..4)
                .map(|_| {
                    s.spawn(|| {
                        let h = shared;
                        (0..3).map(|_| perturb(h.0)).collect::<Vec<_>>()
                    })
                })
                .collect();
            for w in workers {
                for out in w.join().unwrap() {
                    assert_eq!(out, alone);
                }
            }
        });
        unsafe { dmat_runtime_free(rt) };
    }
}
