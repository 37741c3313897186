//! Random initialisation: orthogonal weights, as in common PPO
//! implementations, from a seeded generator so files reproduce.

use rand::Rng;

use super::types::{Activation, Linear, Mlp};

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
