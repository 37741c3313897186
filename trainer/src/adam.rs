//! Adam whose moments are part of the checkpoint: tch's optimiser keeps its
//! state inside libtorch with no way to save it, and a resumed run must end
//! where an uninterrupted one does, so the update is written here (Kingma &
//! Ba, with bias correction), over parameters in a fixed (name) order.

use std::path::Path;

use tch::{Kind, Tensor};

use crate::error::{Result, TrainError};

/// Adam's state for one list of parameters.
#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub t: i64,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl Adam {
    pub fn new(params: &[(String, Tensor)], lr: f64) -> Adam {
        let zeros = || params.iter().map(|(_, p)| p.zeros_like()).collect();
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-5,
            t: 0,
            m: zeros(),
            v: zeros(),
        }
    }

    /// Zeroes every parameter's gradient.
    pub fn zero_grad(params: &[(String, Tensor)]) {
        for (_, p) in params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// Scales the gradients so their global l2 norm is at most `max_norm`;
    /// returns the norm before scaling.
    pub fn clip_grad_norm(params: &[(String, Tensor)], max_norm: f64) -> f64 {
        let grads: Vec<Tensor> = params
            .iter()
            .map(|(_, p)| p.grad())
            .filter(|g| g.defined())
            .collect();
        let total: f64 = grads
            .iter()
            .map(|g| g.pow_tensor_scalar(2).sum(Kind::Double).double_value(&[]))
            .sum::<f64>()
            .sqrt();
        if total > max_norm {
            let s = max_norm / (total + 1e-6);
            tch::no_grad(|| {
                for g in &grads {
                    let mut g = g.shallow_clone();
                    let _ = g.g_mul_scalar_(s);
                }
            });
        }
        total
    }

    /// One update with the gradients the parameters hold.
    pub fn step(&mut self, params: &[(String, Tensor)]) {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        tch::no_grad(|| {
            for (k, (_, p)) in params.iter().enumerate() {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let m = &mut self.m[k];
                let v = &mut self.v[k];
                *m = &*m * self.beta1 + &g * (1.0 - self.beta1);
                *v = &*v * self.beta2 + g.pow_tensor_scalar(2) * (1.0 - self.beta2);
                let update = (&*m / bc1) / ((&*v / bc2).sqrt() + self.eps) * self.lr;
                let mut p = p.shallow_clone();
                let _ = p.g_sub_(&update);
            }
        });
    }

    /// Writes the moments and the step count.
    pub fn save(&self, path: &Path) -> Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (k, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            named.push((format!("m{k}"), m.shallow_clone()));
            named.push((format!("v{k}"), v.shallow_clone()));
        }
        named.push(("t".into(), Tensor::from_slice(&[self.t])));
        Tensor::save_multi(&named, path).map_err(TrainError::from)
    }

    /// Reads what [`Adam::save`] wrote, for the same parameter list.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        let bad = |msg: String| TrainError::checkpoint(path, msg);
        let named = Tensor::load_multi(path).map_err(|e| bad(format!("unreadable: {e}")))?;
        let map: std::collections::HashMap<String, Tensor> = named.into_iter().collect();
        let get = |name: &str, like: &Tensor| -> Result<Tensor> {
            let t = map
                .get(name)
                .ok_or_else(|| bad(format!("no optimiser tensor `{name}`")))?;
            if t.size() != like.size() {
                return Err(bad(format!(
                    "optimiser tensor `{name}` has shape {:?}, the parameter {:?}",
                    t.size(),
                    like.size()
                )));
            }
            Ok(t.shallow_clone())
        };
        let mut m = Vec::new();
        let mut v = Vec::new();
        for k in 0..self.m.len() {
            m.push(get(&format!("m{k}"), &self.m[k])?);
            v.push(get(&format!("v{k}"), &self.v[k])?);
        }
        let t = map
            .get("t")
            .ok_or_else(|| bad("no optimiser step count".into()))?
            .int64_value(&[0]);
        self.m = m;
        self.v = v;
        self.t = t;
        Ok(())
    }
}
