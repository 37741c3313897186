//! Running observation statistics (Welford, in f64), exported inside each
//! graph as `clip((x − mean)/std, ±clip)`: the bundle's networks take raw
//! observations, and the victim's std is the bundle's `obs_scale`, the unit
//! of ε.

use serde::{Deserialize, Serialize};
use tch::Tensor;

use dmat::onnx::mlp::ObsNorm;

/// Normalised inputs are clipped to ±this, as the original zoo policies were.
pub const CLIP: f32 = 5.0;
/// Floor under every std: constant dimensions (a fixed ring radius) would
/// otherwise divide by zero and give ε no size.
pub const MIN_STD: f64 = 1e-2;

/// Mean and variance of every dimension over all rows seen so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningNorm {
    pub count: f64,
    pub mean: Vec<f64>,
    /// Sum of squared deviations from the mean.
    pub m2: Vec<f64>,
}

impl RunningNorm {
    pub fn new(dim: usize) -> RunningNorm {
        RunningNorm {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Adds `rows` (row-major, `dim` columns), merged as one batch (Chan et al.).
    pub fn update(&mut self, rows: &[f32]) {
        let d = self.dim();
        let n = (rows.len() / d) as f64;
        if n == 0.0 {
            return;
        }
        let mut bm = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for (m, &x) in bm.iter_mut().zip(r) {
                *m += f64::from(x);
            }
        }
        bm.iter_mut().for_each(|m| *m /= n);
        let mut bm2 = vec![0.0f64; d];
        for r in rows.chunks_exact(d) {
            for ((s, &x), m) in bm2.iter_mut().zip(r).zip(&bm) {
                let dx = f64::from(x) - m;
                *s += dx * dx;
            }
        }
        let total = self.count + n;
        for j in 0..d {
            let delta = bm[j] - self.mean[j];
            self.mean[j] += delta * n / total;
            self.m2[j] += bm2[j] + delta * delta * self.count * n / total;
        }
        self.count = total;
    }

    /// Per-dimension std (population), floored at [`MIN_STD`]; 1 before any data.
    pub fn std(&self) -> Vec<f64> {
        self.m2
            .iter()
            .map(|&s| {
                if self.count < 2.0 {
                    1.0
                } else {
                    (s / self.count).sqrt().max(MIN_STD)
                }
            })
            .collect()
    }

    /// The exported form (f32), the same numbers [`RunningNorm::apply`] uses.
    pub fn to_obs_norm(&self) -> ObsNorm {
        ObsNorm {
            mean: self.mean.iter().map(|&m| m as f32).collect(),
            std: self.std().iter().map(|&s| s as f32).collect(),
            clip: CLIP,
        }
    }

    /// `clip((x − mean)/std, ±CLIP)` on a `[N, dim]` tensor, with the f32
    /// constants the ONNX graph holds, so tch and the export agree.
    pub fn apply(&self, x: &Tensor) -> Tensor {
        let n = self.to_obs_norm();
        let mean = Tensor::from_slice(&n.mean);
        let std = Tensor::from_slice(&n.std);
        ((x - mean) / std).clamp(-f64::from(CLIP), f64::from(CLIP))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Merging batches gives the two-pass mean and variance of all rows.
    #[test]
    fn batches_merge_to_the_two_pass_statistics() {
        let rows: Vec<f32> = (0..30).map(|k| ((k * 7) % 11) as f32 * 0.5 - 1.0).collect();
        let mut n = RunningNorm::new(3);
        n.update(&rows[..9]);
        n.update(&rows[9..21]);
        n.update(&rows[21..]);
        for j in 0..3 {
            let col: Vec<f64> = rows
                .iter()
                .skip(j)
                .step_by(3)
                .map(|&x| f64::from(x))
                .collect();
            let m = col.iter().sum::<f64>() / col.len() as f64;
            let v = col.iter().map(|x| (x - m).powi(2)).sum::<f64>() / col.len() as f64;
            assert!((n.mean[j] - m).abs() < 1e-12);
            assert!((n.std()[j] - v.sqrt().max(MIN_STD)).abs() < 1e-12);
        }
        assert_eq!(n.count, 10.0);
    }
}
