//! Generalised advantage estimation over a time-major rollout, distinguishing termination
//! (no bootstrap) from truncation (bootstrap from the value of the true final observation).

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
}

/// Computes advantages and returns (`advantage + value`) with
/// `δ_t = r_t + γ·V_next·[not terminated] − V(s_t)` and
/// `A_t = δ_t + γλ·[not done]·A_{t+1}`, where `V_next` is the final observation's value at a
/// truncation, `last_values` after the last step, and `V(s_{t+1})` otherwise; an episode end
/// (terminated or truncated) stops the sum from reaching into the next episode.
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
        let mut next_adv = 0.0f32;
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
            let carry = if term || trunc { 0.0 } else { next_adv };
            let delta = inp.rewards[i] + gamma * next_value - inp.values[i];
            next_adv = delta + gamma * lambda * carry;
            advantages[i] = next_adv;
            returns[i] = next_adv + inp.values[i];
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
}
