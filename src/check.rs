//! Online robustness checks (docs/runtime.md, "Checks").

use ndarray::{Array2, ArrayView2};

use crate::attack::AttackConfig;

/// Settings of [`crate::Runtime::check`].
#[derive(Clone, Debug, PartialEq)]
pub struct CheckConfig {
    /// The forward-looking attack whose strength is measured (its `kind` is
    /// ignored: `fla` with this reading, horizon, ε, steps and seed).
    pub fla: AttackConfig,
    /// The MAD attack used for the action deviation (ε, steps, seed).
    pub mad: AttackConfig,
    /// Return the victim observation with a flagged opponent block replaced
    /// by the dynamics model's prediction.
    pub filter: bool,
}

impl Default for CheckConfig {
    fn default() -> Self {
        CheckConfig {
            fla: AttackConfig::new(crate::attack::AttackKind::Fla),
            mad: AttackConfig::new(crate::attack::AttackKind::Mad),
            filter: false,
        }
    }
}

/// The previous step, for the dynamics residual: the observations as they
/// were received (not a filtered one), and the actions taken. The threshold
/// is calibrated on residuals from received observations; predicting from
/// an earlier prediction drifts, so after one false flag the flags cascade.
#[derive(Clone, Copy, Debug)]
pub struct Previous<'a> {
    pub obs_att: ArrayView2<'a, f32>,
    pub obs_vic: ArrayView2<'a, f32>,
    pub act_att: ArrayView2<'a, f32>,
    pub act_vic: ArrayView2<'a, f32>,
}

/// Per-sample answers of a check.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckReport {
    /// How far the strongest `fla` perturbation inside ε lowers the victim's
    /// objective: `J(δ*) − J(0)` of the fla objective of the reading asked
    /// (`CheckConfig::fla.reading`), `≥ 0`.
    pub fla_drop: Vec<f32>,
    /// `‖μ_v(s_v + δ_mad) − μ_v(s_v)‖₂` under the MAD perturbation.
    pub mad_deviation: Vec<f32>,
    /// RMS over the opponent block of `(observed − predicted) / obs_scale`,
    /// when the previous step was given.
    pub residual: Option<Vec<f32>>,
    /// `residual > detector.residual_threshold`.
    pub flagged: Option<Vec<bool>>,
    /// The victim observation with flagged opponent blocks replaced by the
    /// prediction (only with `filter` and a previous step).
    pub filtered_obs_vic: Option<Array2<f32>>,
}

/// The dynamics residual check of one step on its own, without the attacks
/// of a full check ([`crate::Runtime::residuals`]): the same numbers as the
/// `residual`, `flagged` and `filtered_obs_vic` of a [`CheckReport`].
#[derive(Clone, Debug, PartialEq)]
pub struct Residuals {
    /// RMS over the opponent block of `(observed − predicted) / obs_scale`.
    pub residual: Vec<f32>,
    /// `residual > detector.residual_threshold`.
    pub flagged: Vec<bool>,
    /// The victim observation with flagged opponent blocks replaced by the
    /// prediction (only when asked for).
    pub filtered_obs_vic: Option<Array2<f32>>,
}

impl Residuals {
    /// Residuals of `observed` against `predicted` on `block`, flagged above
    /// `threshold`; with `filter`, the observation with each flagged row's
    /// block replaced by the prediction.
    pub(crate) fn compute(
        observed: ArrayView2<'_, f32>,
        predicted: ArrayView2<'_, f32>,
        block: &[usize],
        scale: &[f32],
        threshold: f32,
        filter: bool,
    ) -> Residuals {
        let residual = residuals(observed, predicted, block, scale);
        let flagged: Vec<bool> = residual.iter().map(|&r| r > threshold).collect();
        let filtered_obs_vic = filter.then(|| {
            let mut f = observed.to_owned();
            for (b, &fl) in flagged.iter().enumerate() {
                if fl {
                    for &j in block {
                        f[[b, j]] = predicted[[b, j]];
                    }
                }
            }
            f
        });
        Residuals {
            residual,
            flagged,
            filtered_obs_vic,
        }
    }
}

/// RMS residual of the opponent block in `obs_scale` units, per sample.
pub(crate) fn residuals(
    observed: ArrayView2<'_, f32>,
    predicted: ArrayView2<'_, f32>,
    block: &[usize],
    scale: &[f32],
) -> Vec<f32> {
    observed
        .rows()
        .into_iter()
        .zip(predicted.rows())
        .map(|(o, p)| {
            let ss: f32 = block
                .iter()
                .map(|&j| {
                    let r = (o[j] - p[j]) / scale[j];
                    r * r
                })
                .sum();
            (ss / block.len() as f32).sqrt()
        })
        .collect()
}
