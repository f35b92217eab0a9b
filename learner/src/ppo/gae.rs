//! Generalised advantage estimation over a time-major rollout, distinguishing termination
//! (no bootstrap) from truncation (bootstrap from the value of the true final observation),
//! with V-trace's truncated importance weights for steps acted by an older policy.
//!
//! On-policy (every ratio 1, or `ratios: None`) this is plain GAE, bit for bit. Off-policy,
//! with `ρ_t = min(ρ̄, π/μ)` and `c_t = min(c̄, π/μ)` for the action taken at `t` (π the
//! policy being improved, μ the one that acted):
//! - the value target is V-trace's `v_t = V_t + D_t` with `D_t = ρ_t·δ_t + γλ·c_t·D_{t+1}`
//!   (Espeholt et al. 2018, eq. 1, with Retrace's λ in the traces);
//! - the policy advantage is `G_t = δ_t + γλ·D_{t+1}`: the action at `t` is the one being
//!   judged, so its own ratio is not in the estimate (the loss weights the sample by `ρ_t`
//!   instead), while the steps after it are corrected through `D_{t+1}`. With every ratio 1,
//!   `G_t = D_t` is GAE's advantage; V-trace's own `r_t + γ·v_{t+1} − V_t` is the `λ = 1`
//!   case of the first link.

use crate::error::Error;

/// One rollout's per-step data, time-major: index `t * num_envs + env`.
#[derive(Clone, Copy, Debug)]
pub struct GaeInputs<'a> {
    /// Parallel envs.
    pub num_envs: usize,
    /// Reward received for the step (after any scaling).
    pub rewards: &'a [f32],
    /// `V(s_t)`, the critic's value of the observation the action was taken in.
    pub values: &'a [f32],
    /// The step ended the episode in a terminal state (a fall): nothing to bootstrap from.
    pub terminated: &'a [bool],
    /// The step hit the time limit: the episode was cut, not finished.
    pub truncated: &'a [bool],
    /// Where `truncated` (and not `terminated`): the value of the true final observation, from
    /// which the return is bootstrapped. Ignored elsewhere.
    pub final_values: &'a [f32],
    /// `V(s_T)` of the observation after the last step, one per env.
    pub last_values: &'a [f32],
    /// `π(a_t | s_t) / μ(a_t | s_t)` of each step's action: the policy being improved over
    /// the one that acted. `None` = on-policy (every ratio 1).
    pub ratios: Option<&'a [f32]>,
}

/// V-trace's ρ̄: the largest importance weight of a step's own TD error (and of the sample
/// in the loss). IMPALA's value, 1.
pub const RHO_BAR: f32 = 1.0;

/// V-trace's c̄: the largest trace coefficient carrying later TD errors back. IMPALA's
/// value, 1.
pub const C_BAR: f32 = 1.0;

/// Computes advantages and value targets with
/// `δ_t = r_t + γ·V_next·[not terminated] − V(s_t)`,
/// `D_t = ρ_t·δ_t + γλ·c_t·[not done]·D_{t+1}`, `advantages[t] = δ_t + γλ·[not done]·D_{t+1}`
/// and `returns[t] = V(s_t) + D_t`, where `V_next` is the final observation's value at a
/// truncation, `last_values` after the last step, and `V(s_{t+1})` otherwise; an episode end
/// (terminated or truncated) stops the sum from reaching into the next episode. On-policy
/// (`ρ_t = c_t = 1`) both are GAE's `A_t = δ_t + γλ·[not done]·A_{t+1}` and `A_t + V(s_t)`.
pub fn compute_gae(
    inp: &GaeInputs<'_>,
    gamma: f32,
    lambda: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) -> Result<(), Error> {
    let n = inp.num_envs;
    let len = inp.rewards.len();
    if n == 0 || !len.is_multiple_of(n) {
        return Err(Error::BadBatch(format!(
            "{len} rewards do not fill rows of {n} envs"
        )));
    }
    for (what, got) in [
        ("values", inp.values.len()),
        ("terminated", inp.terminated.len()),
        ("truncated", inp.truncated.len()),
        ("final_values", inp.final_values.len()),
        ("ratios", inp.ratios.map_or(len, <[f32]>::len)),
        ("advantages", advantages.len()),
        ("returns", returns.len()),
    ] {
        if got != len {
            return Err(Error::BadBatch(format!(
                "{what} has {got} entries, rewards {len}"
            )));
        }
    }
    if inp.last_values.len() != n {
        return Err(Error::BadBatch(format!(
            "last_values has {} entries for {n} envs",
            inp.last_values.len()
        )));
    }
    let steps = len / n;
    for e in 0..n {
        // D_{t+1}: how far the value target after this step lies above the value.
        let mut next_dev = 0.0f32;
        for t in (0..steps).rev() {
            let i = t * n + e;
            let (term, trunc) = (inp.terminated[i], inp.truncated[i]);
            let next_value = if term {
                0.0
            } else if trunc {
                inp.final_values[i]
            } else if t + 1 == steps {
                inp.last_values[e]
            } else {
                inp.values[i + n]
            };
            let carry = if term || trunc { 0.0 } else { next_dev };
            let delta = inp.rewards[i] + gamma * next_value - inp.values[i];
            let advantage = delta + gamma * lambda * carry;
            next_dev = match inp.ratios {
                None => advantage,
                Some(r) => {
                    if !r[i].is_finite() || r[i] < 0.0 {
                        return Err(Error::BadBatch(format!(
                            "importance ratio {} at step {i}",
                            r[i]
                        )));
                    }
                    r[i].min(RHO_BAR) * delta + gamma * lambda * r[i].min(C_BAR) * carry
                }
            };
            advantages[i] = advantage;
            returns[i] = next_dev + inp.values[i];
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::policy::rng::{fill_standard_normal, rng_from_seed};

    /// The textbook definition, episode by episode: split each env's sequence at episode ends,
    /// compute `A_t = Σ_k (γλ)^k δ_{t+k}` directly (quadratic, no recursion), with the bootstrap
    /// value chosen per segment end.
    fn naive(inp: &GaeInputs<'_>, gamma: f64, lambda: f64) -> Vec<f64> {
        let n = inp.num_envs;
        let steps = inp.rewards.len() / n;
        let mut adv = vec![0.0; inp.rewards.len()];
        for e in 0..n {
            let idx = |t: usize| t * n + e;
            let mut start = 0;
            while start < steps {
                let mut end = start;
                while end < steps && !inp.terminated[idx(end)] && !inp.truncated[idx(end)] {
                    end += 1;
                }
                // Segment is start..=end (end == steps means it runs off the rollout).
                let last = end.min(steps - 1);
                let delta = |t: usize| -> f64 {
                    let v_next = if t < last {
                        f64::from(inp.values[idx(t + 1)])
                    } else if end == steps {
                        f64::from(inp.last_values[e])
                    } else if inp.terminated[idx(t)] {
                        0.0
                    } else {
                        f64::from(inp.final_values[idx(t)])
                    };
                    f64::from(inp.rewards[idx(t)]) + gamma * v_next - f64::from(inp.values[idx(t)])
                };
                for t in start..=last {
                    adv[idx(t)] = (t..=last)
                        .map(|k| (gamma * lambda).powi((k - t) as i32) * delta(k))
                        .sum();
                }
                start = last + 1;
            }
        }
        adv
    }

    #[test]
    fn matches_naive_sum_with_mid_batch_termination_and_truncation() {
        let (n, steps) = (3, 12);
        let len = n * steps;
        let mut rng = rng_from_seed(2, 0);
        let mut rewards = vec![0.0; len];
        let mut values = vec![0.0; len];
        let mut final_values = vec![0.0; len];
        let mut last_values = vec![0.0; n];
        fill_standard_normal(&mut rng, &mut rewards);
        fill_standard_normal(&mut rng, &mut values);
        fill_standard_normal(&mut rng, &mut final_values);
        fill_standard_normal(&mut rng, &mut last_values);
        let mut terminated = vec![false; len];
        let mut truncated = vec![false; len];
        // env 0: a fall at t=3 and a time limit at t=8; env 1: time limit at the last step;
        // env 2: fall at the last step and both flags at t=5 (termination wins).
        terminated[3 * n] = true;
        truncated[8 * n] = true;
        truncated[(steps - 1) * n + 1] = true;
        terminated[(steps - 1) * n + 2] = true;
        terminated[5 * n + 2] = true;
        truncated[5 * n + 2] = true;
        let inp = GaeInputs {
            num_envs: n,
            rewards: &rewards,
            values: &values,
            terminated: &terminated,
            truncated: &truncated,
            final_values: &final_values,
            last_values: &last_values,
            ratios: None,
        };
        let (mut adv, mut ret) = (vec![0.0; len], vec![0.0; len]);
        compute_gae(&inp, 0.97, 0.9, &mut adv, &mut ret).expect("shapes");
        let want = naive(&inp, 0.97, 0.9);
        for i in 0..len {
            assert!(
                (f64::from(adv[i]) - want[i]).abs() < 1e-5,
                "step {i}: {} vs {}",
                adv[i],
                want[i]
            );
            assert!((ret[i] - adv[i] - values[i]).abs() < 1e-6);
        }
        // Spot checks of the semantics themselves.
        assert!(
            (adv[3 * n] - (rewards[3 * n] - values[3 * n])).abs() < 1e-6,
            "no bootstrap at a fall"
        );
        let t8 = 8 * n;
        let want8 = rewards[t8] + 0.97 * final_values[t8] - values[t8];
        assert!(
            (adv[t8] - want8).abs() < 1e-6,
            "bootstrap from the final observation at truncation"
        );
    }

    #[test]
    fn lambda_one_gives_discounted_returns_and_rejects_bad_shapes() {
        let rewards = [1.0f32, 1.0, 1.0];
        let values = [0.0f32; 3];
        let flags = [false; 3];
        let inp = GaeInputs {
            num_envs: 1,
            rewards: &rewards,
            values: &values,
            terminated: &flags,
            truncated: &flags,
            final_values: &values,
            last_values: &[2.0],
            ratios: None,
        };
        let (mut adv, mut ret) = ([0.0f32; 3], [0.0f32; 3]);
        compute_gae(&inp, 0.5, 1.0, &mut adv, &mut ret).expect("shapes");
        // Return at t=0: 1 + 0.5 + 0.25 + 0.125 · 2.
        assert!((ret[0] - 2.0).abs() < 1e-6);
        let bad = GaeInputs {
            last_values: &[],
            ..inp
        };
        assert!(compute_gae(&bad, 0.5, 1.0, &mut adv, &mut ret).is_err());
    }

    /// A rollout of three envs with a fall, a time limit and both flags at once, as in
    /// `matches_naive_sum_with_mid_batch_termination_and_truncation`.
    struct Rollout {
        n: usize,
        rewards: Vec<f32>,
        values: Vec<f32>,
        final_values: Vec<f32>,
        last_values: Vec<f32>,
        terminated: Vec<bool>,
        truncated: Vec<bool>,
        ratios: Vec<f32>,
    }

    impl Rollout {
        fn new(seed: u64) -> Self {
            let (n, steps) = (3, 12);
            let len = n * steps;
            let mut rng = rng_from_seed(seed, 0);
            let mut draw = |len: usize| {
                let mut v = vec![0.0; len];
                fill_standard_normal(&mut rng, &mut v);
                v
            };
            let (rewards, values, final_values, last_values) =
                (draw(len), draw(len), draw(len), draw(n));
            // Ratios between about 0.2 and 5, so both sides of the truncation occur.
            let ratios = draw(len).iter().map(|z| (0.8 * z).exp()).collect();
            let (mut terminated, mut truncated) = (vec![false; len], vec![false; len]);
            terminated[3 * n] = true;
            truncated[8 * n] = true;
            truncated[(steps - 1) * n + 1] = true;
            terminated[5 * n + 2] = true;
            truncated[5 * n + 2] = true;
            Self {
                n,
                rewards,
                values,
                final_values,
                last_values,
                terminated,
                truncated,
                ratios,
            }
        }

        fn inputs<'a>(&'a self, ratios: Option<&'a [f32]>) -> GaeInputs<'a> {
            GaeInputs {
                num_envs: self.n,
                rewards: &self.rewards,
                values: &self.values,
                terminated: &self.terminated,
                truncated: &self.truncated,
                final_values: &self.final_values,
                last_values: &self.last_values,
                ratios,
            }
        }
    }

    /// V-trace from its definition (Espeholt et al. 2018, eq. 1, traces `λ·min(c̄, r)`),
    /// segment by segment, as a quadratic sum in f64: returns (policy advantages, targets).
    fn naive_vtrace(inp: &GaeInputs<'_>, gamma: f64, lambda: f64) -> (Vec<f64>, Vec<f64>) {
        let n = inp.num_envs;
        let steps = inp.rewards.len() / n;
        let ratios = inp.ratios.expect("ratios");
        let len = inp.rewards.len();
        let (mut adv, mut target) = (vec![0.0; len], vec![0.0; len]);
        for e in 0..n {
            let idx = |t: usize| t * n + e;
            let done = |t: usize| inp.terminated[idx(t)] || inp.truncated[idx(t)];
            let v = |t: usize| f64::from(inp.values[idx(t)]);
            let next_value = |t: usize| -> f64 {
                if inp.terminated[idx(t)] {
                    0.0
                } else if inp.truncated[idx(t)] {
                    f64::from(inp.final_values[idx(t)])
                } else if t + 1 == steps {
                    f64::from(inp.last_values[e])
                } else {
                    v(t + 1)
                }
            };
            let delta = |t: usize| f64::from(inp.rewards[idx(t)]) + gamma * next_value(t) - v(t);
            let rho = |t: usize| f64::from(ratios[idx(t)]).min(1.0);
            // v_s − V_s = Σ_{t ≥ s} γ^{t−s} (Π_{s ≤ i < t} λ c_i) ρ_t δ_t, within the episode.
            let deviation = |s: usize| -> f64 {
                let (mut sum, mut trace) = (0.0, 1.0);
                for t in s..steps {
                    sum += trace * rho(t) * delta(t);
                    if done(t) {
                        break;
                    }
                    trace *= gamma * lambda * rho(t);
                }
                sum
            };
            for s in 0..steps {
                target[idx(s)] = v(s) + deviation(s);
                let later = if done(s) || s + 1 == steps {
                    0.0
                } else {
                    deviation(s + 1)
                };
                adv[idx(s)] = delta(s) + gamma * lambda * later;
            }
        }
        (adv, target)
    }

    #[test]
    fn off_policy_steps_follow_the_vtrace_definition() {
        let r = Rollout::new(7);
        let inp = r.inputs(Some(&r.ratios));
        let len = r.rewards.len();
        let (mut adv, mut ret) = (vec![0.0; len], vec![0.0; len]);
        compute_gae(&inp, 0.97, 0.9, &mut adv, &mut ret).expect("shapes");
        let (want_adv, want_ret) = naive_vtrace(&inp, 0.97, 0.9);
        for i in 0..len {
            assert!(
                (f64::from(adv[i]) - want_adv[i]).abs() < 1e-5,
                "advantage {i}"
            );
            assert!((f64::from(ret[i]) - want_ret[i]).abs() < 1e-5, "target {i}");
        }
        // The ratios matter: the same rollout on-policy gives other targets.
        let (mut on_adv, mut on_ret) = (vec![0.0; len], vec![0.0; len]);
        compute_gae(&r.inputs(None), 0.97, 0.9, &mut on_adv, &mut on_ret).expect("shapes");
        assert!(on_ret.iter().zip(&ret).any(|(a, b)| (a - b).abs() > 1e-3));
        assert!(on_adv.iter().zip(&adv).any(|(a, b)| (a - b).abs() > 1e-3));
        // A step's own ratio leaves its advantage alone (the loss weights it instead).
        let mut bumped = r.ratios.clone();
        bumped[4 * r.n + 1] = 0.25;
        let (mut adv2, mut ret2) = (vec![0.0; len], vec![0.0; len]);
        compute_gae(&r.inputs(Some(&bumped)), 0.97, 0.9, &mut adv2, &mut ret2).expect("shapes");
        assert_eq!(adv2[4 * r.n + 1], adv[4 * r.n + 1]);
        assert_ne!(ret2[4 * r.n + 1], ret[4 * r.n + 1]);
        assert_ne!(
            adv2[3 * r.n + 1],
            adv[3 * r.n + 1],
            "the step before sees it"
        );
    }

    #[test]
    fn ratios_of_one_give_plain_gae_bit_for_bit() {
        let r = Rollout::new(8);
        let len = r.rewards.len();
        let ones = vec![1.0; len];
        let (mut adv, mut ret) = (vec![0.0; len], vec![0.0; len]);
        compute_gae(&r.inputs(None), 0.999, 0.95, &mut adv, &mut ret).expect("shapes");
        let (mut adv1, mut ret1) = (vec![0.0; len], vec![0.0; len]);
        compute_gae(&r.inputs(Some(&ones)), 0.999, 0.95, &mut adv1, &mut ret1).expect("shapes");
        assert_eq!(adv, adv1);
        assert_eq!(ret, ret1);
        let mut bad = ones.clone();
        bad[5] = f32::NAN;
        assert!(compute_gae(&r.inputs(Some(&bad)), 0.9, 0.9, &mut adv, &mut ret).is_err());
        assert!(compute_gae(&r.inputs(Some(&ones[1..])), 0.9, 0.9, &mut adv, &mut ret).is_err());
    }
}
