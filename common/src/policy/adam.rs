//! Adam over a flat f32 parameter buffer, with denormal flushing of its moment estimates.

use super::backend;
use crate::error::{Error, check_len};

/// Adam's state and hyperparameters (PyTorch's formulation, no weight decay).
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    beta1: f32,
    beta2: f32,
    eps: f32,
    step: u64,
    m: Vec<f32>,
    v: Vec<f32>,
}

/// Moments smaller than this are set to zero, so that they never decay into subnormal floats
/// (whose arithmetic is slow; see docs/design-choices.md).
const FLUSH: f32 = 1e-30;

impl Adam {
    /// An optimiser for `n` parameters; PPO uses `beta1 = 0.9`, `beta2 = 0.999`, `eps = 1e-5`.
    pub fn new(n: usize, beta1: f32, beta2: f32, eps: f32) -> Self {
        Self {
            beta1,
            beta2,
            eps,
            step: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }

    /// An optimiser that continues from saved state: `step` steps taken and the moment
    /// estimates `m` and `v` (one per parameter), as [`steps`](Self::steps) and
    /// [`moments`](Self::moments) report them.
    pub fn from_state(
        beta1: f32,
        beta2: f32,
        eps: f32,
        step: u64,
        m: Vec<f32>,
        v: Vec<f32>,
    ) -> Result<Self, Error> {
        check_len(
            "Adam second moments (one per first moment)",
            m.len(),
            v.len(),
        )?;
        Ok(Self {
            beta1,
            beta2,
            eps,
            step,
            m,
            v,
        })
    }

    /// Number of steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The first and second moment estimates.
    pub fn moments(&self) -> (&[f32], &[f32]) {
        (&self.m, &self.v)
    }

    /// The first and second moment estimates, to update ranges of them with
    /// [`AdamStep::apply`].
    pub fn moments_mut(&mut self) -> (&mut [f32], &mut [f32]) {
        (&mut self.m, &mut self.v)
    }

    /// The coefficients of the coming steps at learning rate `lr`, apart from the optimiser
    /// (so that its moments can be borrowed while they are used).
    pub fn schedule(&self, lr: f32) -> AdamSchedule {
        AdamSchedule {
            lr,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            steps: self.step,
        }
    }

    /// Counts `n` steps taken through [`AdamStep::apply`].
    pub fn advance(&mut self, n: u64) {
        self.step += n;
    }

    /// One update: `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`,
    /// `p ← p − lr · (m / (1−β₁ᵗ)) / (√(v / (1−β₂ᵗ)) + ε)`.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32) -> Result<(), Error> {
        check_len("Adam parameters", self.m.len(), params.len())?;
        check_len("Adam gradients", self.m.len(), grads.len())?;
        let c = self.schedule(lr).step(1);
        c.apply(params, grads, &mut self.m, &mut self.v);
        self.step += 1;
        Ok(())
    }
}

/// The coefficients of an optimiser's coming steps ([`Adam::schedule`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamSchedule {
    lr: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    steps: u64,
}

impl AdamSchedule {
    /// The coefficients of step number `steps + ahead` (`ahead ≥ 1`), `steps` being the
    /// optimiser's count when the schedule was taken.
    pub fn step(&self, ahead: u64) -> AdamStep {
        let t = i32::try_from(self.steps.saturating_add(ahead)).unwrap_or(i32::MAX);
        let bc1 = 1.0 - f64::from(self.beta1).powi(t);
        let bc2 = 1.0 - f64::from(self.beta2).powi(t);
        AdamStep {
            step_size: (f64::from(self.lr) / bc1) as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
        }
    }
}

/// The coefficients of one Adam step. The update is element-wise, so applying it to the
/// ranges of a parameter vector one by one (or on several threads) gives the bits of applying
/// it to the whole vector.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamStep {
    step_size: f32,
    inv_sqrt_bc2: f32,
    beta1: f32,
    beta2: f32,
    eps: f32,
}

impl AdamStep {
    /// Updates `params` from `grads` and the moments `m` and `v` of the same elements (all
    /// of one length; extra elements of the longer slices are left alone).
    pub fn apply(&self, params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32]) {
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        let (step_size, inv_sqrt_bc2) = (self.step_size, self.inv_sqrt_bc2);
        // Element-wise, so every SIMD level gives the same bits.
        backend::simd(|| {
            for (((p, g), m), v) in params.iter_mut().zip(grads).zip(m).zip(v) {
                let mut mi = b1 * *m + (1.0 - b1) * g;
                let mut vi = b2 * *v + (1.0 - b2) * g * g;
                if mi.abs() < FLUSH {
                    mi = 0.0;
                }
                if vi < FLUSH {
                    vi = 0.0;
                }
                *m = mi;
                *v = vi;
                *p -= step_size * mi / (vi.sqrt() * inv_sqrt_bc2 + eps);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_restored_optimiser_continues_exactly() {
        let grads = [0.3f32, -1.2, 0.05];
        let (mut a, mut pa) = (Adam::new(3, 0.9, 0.999, 1e-5), [1.0f32, 2.0, 3.0]);
        a.step(&mut pa, &grads, 0.01).expect("step");
        let (m, v) = a.moments();
        let mut b =
            Adam::from_state(0.9, 0.999, 1e-5, a.steps(), m.to_vec(), v.to_vec()).expect("state");
        let mut pb = pa;
        a.step(&mut pa, &grads, 0.01).expect("step");
        b.step(&mut pb, &grads, 0.01).expect("step");
        assert_eq!(pa, pb);
        assert_eq!(a, b);
        assert!(Adam::from_state(0.9, 0.999, 1e-5, 1, vec![0.0; 2], vec![0.0; 3]).is_err());
    }

    /// Three steps on a small example against the textbook formula evaluated in f64.
    #[test]
    fn steps_match_the_formula() {
        let (b1, b2, eps, lr) = (0.9f64, 0.999f64, 1e-5f64, 0.01f64);
        let mut opt = Adam::new(3, b1 as f32, b2 as f32, eps as f32);
        let mut p = [0.5f32, -1.0, 2.0];
        let grads = [[0.1f32, -0.2, 0.0], [0.3, 0.1, 0.05], [-0.4, 0.2, 1e-3]];
        let mut rp: Vec<f64> = p.iter().map(|&x| f64::from(x)).collect();
        let (mut rm, mut rv) = (vec![0.0f64; 3], vec![0.0f64; 3]);
        for (t, g) in grads.iter().enumerate() {
            opt.step(&mut p, g, lr as f32).expect("shapes");
            let t = (t + 1) as i32;
            for i in 0..3 {
                let gi = f64::from(g[i]);
                rm[i] = b1 * rm[i] + (1.0 - b1) * gi;
                rv[i] = b2 * rv[i] + (1.0 - b2) * gi * gi;
                let mh = rm[i] / (1.0 - b1.powi(t));
                let vh = rv[i] / (1.0 - b2.powi(t));
                rp[i] -= lr * mh / (vh.sqrt() + eps);
            }
            for i in 0..3 {
                assert!(
                    (f64::from(p[i]) - rp[i]).abs() < 1e-6,
                    "step {t} param {i}: {} vs {}",
                    p[i],
                    rp[i]
                );
            }
        }
        // First step moves each parameter by about lr against the gradient's sign.
        assert_eq!(opt.steps(), 3);
    }

    #[test]
    fn zero_gradient_leaves_parameters_and_flushes_tiny_moments() {
        let mut opt = Adam::new(2, 0.9, 0.999, 1e-5);
        let mut p = [1.0f32, 2.0];
        opt.step(&mut p, &[1e-20, 0.0], 1e-3).expect("shapes");
        assert_eq!(p[1], 2.0);
        let (_, v) = opt.moments();
        // (1 - β₂) · 1e-40 would be subnormal; it is flushed to exactly zero.
        assert_eq!(v[0], 0.0);
        assert!(opt.step(&mut p, &[0.0], 1e-3).is_err());
    }
}
