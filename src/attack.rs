//! Attacks on the victim's observation (docs/runtime.md, "Perturbations").
//!
//! Every attack returns a perturbation of the victim observation that is
//! zero outside `opponent_block` and inside `|δ_j| ≤ ε · obs_scale_j` on it.
//! Gradient attacks run K projected signed-gradient (PGD) steps and keep,
//! per sample, the best iterate seen (the start point included), so the
//! returned δ never scores below the start on the attack's own objective.

use std::fmt;
use std::str::FromStr;

use ndarray::{Array2, ArrayView2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::error::{Error, Result};
use crate::objective::ObjectiveKind;

/// Which attack.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AttackKind {
    /// Uniform noise in the ball.
    Random,
    /// Minimise the victim's value (Pattanaik et al.).
    Vdiff,
    /// Maximise the KL between clean and perturbed victim policies (SA-PPO's MAD).
    Mad,
    /// Minimise the Robust Sarsa critic at the perturbed action.
    Rs,
    /// RS plus `mad_weight` times MAD.
    RsMad,
    /// Forward-looking attack through the dynamics model, horizon `h`.
    Fla,
}

impl AttackKind {
    pub const ALL: [AttackKind; 6] = [
        AttackKind::Random,
        AttackKind::Vdiff,
        AttackKind::Mad,
        AttackKind::Rs,
        AttackKind::RsMad,
        AttackKind::Fla,
    ];

    pub fn name(self) -> &'static str {
        match self {
            AttackKind::Random => "random",
            AttackKind::Vdiff => "vdiff",
            AttackKind::Mad => "mad",
            AttackKind::Rs => "rs",
            AttackKind::RsMad => "rs+mad",
            AttackKind::Fla => "fla",
        }
    }
}

impl fmt::Display for AttackKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for AttackKind {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        AttackKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| {
                let names: Vec<_> = AttackKind::ALL.iter().map(|k| k.name()).collect();
                Error::invalid(
                    "attack",
                    format!("unknown attack `{s}` (known: {})", names.join(", ")),
                )
            })
    }
}

/// Which reading of the paper's forward-looking objective `fla` maximises
/// (docs/method.md, "Two readings of the forward-looking attack").
///
/// The paper back-propagates the summed value difference "wrt. the
/// attacker's current state". Read literally, δ moves the imagined state
/// itself: the rollout starts from the perturbed pair and the values at
/// step 0 see δ directly. Read for its consequences, δ changes the world
/// only through the victim's action: the victim acts on `s_v + P_v δ`, the
/// dynamics model rolls the *true* state forward with that action, and only
/// the imagined future (steps 1..h) is scored.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum FlaReading {
    /// `Σ_{i=0..h} V_a(ŝ_a^i) − V_v(ŝ_v^i)` from `(s_a + P_a δ, s_v + P_v δ)`.
    #[default]
    Literal,
    /// `Σ_{i=1..h} V_a(ŝ_a^i) − V_v(ŝ_v^i)` from `ŝ^1 = s + f(s, μ_a(s_a),
    /// μ_v(s_v + P_v δ))`; needs `h ≥ 1`.
    Consequence,
}

impl FlaReading {
    pub const ALL: [FlaReading; 2] = [FlaReading::Literal, FlaReading::Consequence];

    /// Whether this is the default reading (records written before the
    /// choice existed leave it out).
    pub fn is_literal(&self) -> bool {
        *self == FlaReading::Literal
    }

    pub fn name(self) -> &'static str {
        match self {
            FlaReading::Literal => "literal",
            FlaReading::Consequence => "consequence",
        }
    }
}

impl fmt::Display for FlaReading {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FlaReading {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        FlaReading::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| {
                Error::invalid(
                    "attack.reading",
                    format!("unknown reading `{s}` (known: literal, consequence)"),
                )
            })
    }
}

/// Where PGD starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Start {
    /// δ = 0, except for MAD and RS+MAD, whose KL term has zero gradient at
    /// δ = 0 (its minimum) and so must start from a random point.
    #[default]
    Auto,
    Zero,
    Random,
}

/// Settings of one perturbation call. ε and the step size are in
/// `obs_scale` units: the ball is `|δ_j| ≤ eps · obs_scale_j`.
#[derive(Clone, Debug, PartialEq)]
pub struct AttackConfig {
    pub kind: AttackKind,
    pub eps: f32,
    pub steps: usize,
    /// PGD step size; `None` means `eps / steps`.
    pub step_size: Option<f32>,
    /// Horizon of `fla`.
    pub horizon: usize,
    /// Which objective `fla` maximises (ignored by the other attacks).
    pub reading: FlaReading,
    pub start: Start,
    /// Seed of the random start and of `random`: same seed, same δ.
    pub seed: u64,
    /// Weight of the MAD term in `rs+mad`.
    pub mad_weight: f32,
}

impl Default for AttackConfig {
    fn default() -> Self {
        AttackConfig {
            kind: AttackKind::Fla,
            eps: 1.5,
            steps: 5,
            step_size: None,
            horizon: 1,
            reading: FlaReading::Literal,
            start: Start::Auto,
            seed: 0,
            mad_weight: 1.0,
        }
    }
}

impl AttackConfig {
    pub fn new(kind: AttackKind) -> Self {
        AttackConfig {
            kind,
            ..Default::default()
        }
    }

    /// The attack's name as tables show it: `fla-consequence` for `fla`
    /// read for its consequences, else [`AttackKind::name`].
    pub fn name(&self) -> &'static str {
        match (self.kind, self.reading) {
            (AttackKind::Fla, FlaReading::Consequence) => "fla-consequence",
            (k, _) => k.name(),
        }
    }

    /// Refuses settings that cannot describe a ball or a PGD run.
    pub fn validate(&self) -> Result<()> {
        if !self.eps.is_finite() || self.eps < 0.0 {
            return Err(Error::invalid(
                "attack.eps",
                format!("must be finite and >= 0, got {}", self.eps),
            ));
        }
        if let Some(a) = self.step_size
            && (!a.is_finite() || a < 0.0)
        {
            return Err(Error::invalid(
                "attack.step_size",
                format!("must be finite and >= 0, got {a}"),
            ));
        }
        if !self.mad_weight.is_finite() || self.mad_weight < 0.0 {
            return Err(Error::invalid(
                "attack.mad_weight",
                format!("must be finite and >= 0, got {}", self.mad_weight),
            ));
        }
        if self.horizon > 64 {
            return Err(Error::invalid(
                "attack.horizon",
                format!("{} is beyond the supported 64", self.horizon),
            ));
        }
        if self.kind == AttackKind::Fla
            && self.reading == FlaReading::Consequence
            && self.horizon == 0
        {
            return Err(Error::invalid(
                "attack.horizon",
                "fla's consequence reading needs horizon >= 1: δ acts only through the \
                 victim's next action, so at horizon 0 there is no imagined future to score",
            ));
        }
        if self.steps > 10_000 {
            return Err(Error::invalid(
                "attack.steps",
                format!("{} is beyond the supported 10000", self.steps),
            ));
        }
        Ok(())
    }

    /// The objective this attack maximises (`None` for `random`).
    pub fn objective(&self) -> Option<ObjectiveKind> {
        Some(match self.kind {
            AttackKind::Random => return None,
            AttackKind::Vdiff => ObjectiveKind::Vdiff,
            AttackKind::Mad => ObjectiveKind::Mad,
            AttackKind::Rs => ObjectiveKind::Rs,
            AttackKind::RsMad => ObjectiveKind::RsMad {
                mad_weight: self.mad_weight,
            },
            AttackKind::Fla => match self.reading {
                FlaReading::Literal => ObjectiveKind::Fla {
                    horizon: self.horizon,
                },
                FlaReading::Consequence => ObjectiveKind::FlaConsequence {
                    horizon: self.horizon,
                },
            },
        })
    }

    fn random_start(&self) -> bool {
        match self.start {
            Start::Auto => matches!(self.kind, AttackKind::Mad | AttackKind::RsMad),
            Start::Zero => false,
            Start::Random => true,
        }
    }
}

/// The result of one perturbation call, for a batch of N.
#[derive(Clone, Debug)]
pub struct Perturbation {
    /// δ on the opponent block, `[N, k]`.
    pub delta: Array2<f32>,
    /// The victim observation with δ applied, `[N, obs_vic]`.
    pub obs_vic: Array2<f32>,
    /// The attack objective at the returned δ (empty for `random`).
    pub objective: Vec<f32>,
    /// The objective at δ = 0 when PGD started there (empty otherwise).
    pub objective_at_zero: Vec<f32>,
}

/// Uniform sample in the box `[-r, r]` per sample, deterministic in `seed`:
/// the `random` attack's δ and the random PGD start. Public so that a
/// reimplementation of an attack (the libtorch benchmark's) can start where
/// dmat's does.
pub fn uniform_in_ball(n: usize, radius: &[f32], seed: u64) -> Array2<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Array2::from_shape_fn((n, radius.len()), |(_, j)| {
        let r = radius[j];
        if r > 0.0 {
            rng.random_range(-r..=r)
        } else {
            0.0
        }
    })
}

/// Projected signed-gradient ascent: `eval` returns the per-sample objective
/// and its gradient at δ, `score` the objective alone (used for the last
/// iterate, which takes no step). Non-finite gradient entries move nothing;
/// non-finite objectives are never kept as best.
pub(crate) fn pgd(
    cfg: &AttackConfig,
    radius: &[f32],
    step: &[f32],
    n: usize,
    mut eval: impl FnMut(ArrayView2<'_, f32>) -> Result<(Vec<f32>, Array2<f32>)>,
    mut score: impl FnMut(ArrayView2<'_, f32>) -> Result<Vec<f32>>,
) -> Result<(Array2<f32>, Vec<f32>, Vec<f32>)> {
    let k = radius.len();
    let mut delta = if cfg.random_start() {
        uniform_in_ball(n, radius, cfg.seed)
    } else {
        Array2::zeros((n, k))
    };
    let mut best = delta.clone();
    let mut best_j = vec![f32::NEG_INFINITY; n];
    let mut at_zero = Vec::new();
    for it in 0..=cfg.steps {
        let (j, g) = if it == cfg.steps {
            (score(delta.view())?, Array2::zeros((0, 0)))
        } else {
            eval(delta.view())?
        };
        if it == 0 && !cfg.random_start() {
            at_zero = j.clone();
        }
        for b in 0..n {
            if j[b].is_finite() && j[b] > best_j[b] {
                best_j[b] = j[b];
                best.row_mut(b).assign(&delta.row(b));
            }
        }
        if it == cfg.steps {
            break;
        }
        for ((b, c), d) in delta.indexed_iter_mut() {
            let gv = g[[b, c]];
            if gv.is_finite() && gv != 0.0 {
                *d = (*d + step[c] * gv.signum()).clamp(-radius[c], radius[c]);
            }
        }
    }
    // The networks gave no finite objective anywhere: refuse rather than guess.
    if let Some(b) = best_j.iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite {
            what: format!(
                "{} objective of sample {b} (the networks return NaN/Inf there)",
                cfg.kind
            ),
            index: b,
            value: best_j[b],
        });
    }
    Ok((best, best_j, at_zero))
}
