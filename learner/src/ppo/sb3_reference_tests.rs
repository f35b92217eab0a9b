//! stride's GAE and PPO update held to Stable-Baselines3's on the same rollouts.
//!
//! `data/sb3-reference/ppo_updates.json` (recorded by
//! `tools/gym-reference/record_sb3_update.py`) holds two consecutive updates of SB3 2.9.2's PPO
//! on BipedalWalker-v3 with the v3 preset's values (4 envs × 128 steps, 10 epochs of 8
//! minibatches of 64): each rollout buffer as SB3 collected it, the advantages and returns SB3
//! computed, the minibatch order of every epoch, and the parameters before and after. The
//! tests start stride's learner from SB3's parameters, feed it the same samples in the same
//! minibatch order, and compare what comes out with what SB3 produced.
//!
//! The minibatch order: stride shuffles its batch rows with its own generator at the start of
//! every epoch, SB3 draws a NumPy permutation. Running stride one epoch per update call (its
//! Adam moments and step count carry over between calls, as between epochs) and laying the
//! rows out so that stride's next permutation picks SB3's samples in SB3's order gives every
//! minibatch the same samples in the same order as SB3's.

use std::path::Path;

use rand::seq::SliceRandom;
use serde::Deserialize;
use stride_common::config::PpoConfig;
use stride_common::policy::{ActorCritic, PolicyCache, PolicySpec, gaussian};

use super::PpoLearner;
use crate::ppo::{Batch, GaeInputs, compute_gae};

#[derive(Deserialize)]
struct Recording {
    num_envs: usize,
    num_steps: usize,
    obs_dim: usize,
    act_dim: usize,
    hidden_sizes: Vec<usize>,
    ppo: PpoConfig,
    updates: Vec<Update>,
}

/// One update: its rollout (time-major arrays, index `step * num_envs + env`, as SB3's
/// buffer holds them before training), SB3's GAE, its minibatch orders (indices into the
/// env-major flattening `env * num_steps + step`) and the parameters around it, by stride's
/// tensor names.
#[derive(Deserialize)]
struct Update {
    params_before: Tensors,
    observations: Vec<f32>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    episode_starts: Vec<bool>,
    last_values: Vec<f32>,
    dones: Vec<bool>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    orders: Vec<Vec<usize>>,
    params_after: Tensors,
    logged: Logged,
}

type Tensors = std::collections::BTreeMap<String, Vec<f32>>;

/// SB3's logged terms of the update: means over all minibatches, except `approx_kl`, the
/// mean over the last epoch's.
#[derive(Deserialize)]
struct Logged {
    policy_gradient_loss: f64,
    value_loss: f64,
    entropy_loss: f64,
    approx_kl: f64,
    clip_fraction: f64,
}

fn recording() -> Recording {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/sb3-reference/ppo_updates.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (see the module docs)", path.display()));
    serde_json::from_str(&text).expect("the recording's format")
}

impl Recording {
    fn spec(&self) -> PolicySpec {
        PolicySpec::new(self.obs_dim, self.act_dim, self.hidden_sizes.clone())
    }

    fn samples(&self) -> usize {
        self.num_envs * self.num_steps
    }

    /// The time-major index of SB3's env-major sample `k`.
    fn time_major(&self, k: usize) -> usize {
        let (env, step) = (k / self.num_steps, k % self.num_steps);
        step * self.num_envs + env
    }
}

/// A flat parameter vector in stride's layout from named tensors.
fn flat(spec: &PolicySpec, tensors: &Tensors) -> Vec<f32> {
    let layout = ActorCritic::layout_for(spec).expect("spec");
    assert_eq!(
        layout.entries().len(),
        tensors.len(),
        "the recording's tensors: {:?}",
        tensors.keys().collect::<Vec<_>>()
    );
    let mut params = vec![0.0; layout.len()];
    for entry in layout.entries() {
        let values = &tensors[&entry.name];
        assert_eq!(values.len(), entry.len(), "{}", entry.name);
        params[entry.range()].copy_from_slice(values);
    }
    params
}

/// Row `row` of `batch` set to SB3's env-major sample `k` of update `u`.
fn put(rec: &Recording, u: &Update, batch: &mut Batch, row: usize, k: usize) {
    let (od, ad) = (rec.obs_dim, rec.act_dim);
    let i = rec.time_major(k);
    batch.obs[row * od..(row + 1) * od].copy_from_slice(&u.observations[i * od..(i + 1) * od]);
    batch.actions[row * ad..(row + 1) * ad].copy_from_slice(&u.actions[i * ad..(i + 1) * ad]);
    batch.log_probs[row] = u.log_probs[i];
    batch.weights[row] = 1.0;
    batch.values[row] = u.values[i];
    batch.advantages[row] = u.advantages[i];
    batch.returns[row] = u.returns[i];
}

fn empty_batch(rec: &Recording) -> Batch {
    let n = rec.samples();
    Batch {
        obs: vec![0.0; n * rec.obs_dim],
        actions: vec![0.0; n * rec.act_dim],
        log_probs: vec![0.0; n],
        weights: vec![0.0; n],
        values: vec![0.0; n],
        advantages: vec![0.0; n],
        returns: vec![0.0; n],
        ..Batch::new(rec.obs_dim, rec.act_dim)
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn the_policy_gives_sb3s_log_probs_and_values_of_its_rollout() {
    let rec = recording();
    let spec = rec.spec();
    for (n, u) in rec.updates.iter().enumerate() {
        let policy = ActorCritic::from_params(spec.clone(), flat(&spec, &u.params_before))
            .expect("parameters");
        let mut cache = PolicyCache::default();
        policy.forward(&u.observations, &mut cache).expect("shapes");
        let mut log_probs = vec![0.0; rec.samples()];
        gaussian::log_probs(cache.means(), policy.log_std(), &u.actions, &mut log_probs);
        let (dl, dv) = (
            max_abs_diff(&log_probs, &u.log_probs),
            max_abs_diff(cache.values(), &u.values),
        );
        assert!(dl < 2e-5, "update {n}: log-probs differ by up to {dl}");
        assert!(dv < 2e-5, "update {n}: values differ by up to {dv}");
    }
}

#[test]
fn gae_gives_sb3s_advantages_and_returns() {
    let rec = recording();
    let (ne, n) = (rec.num_envs, rec.samples());
    for (k, u) in rec.updates.iter().enumerate() {
        // SB3 marks where an episode starts; the step before it ended one. A time limit is
        // folded into the reward by SB3 before GAE (γ·V of the final observation), so every
        // end here is a termination to GAE.
        let terminated: Vec<bool> = (0..n)
            .map(|i| {
                if i + ne < n {
                    u.episode_starts[i + ne]
                } else {
                    u.dones[i % ne]
                }
            })
            .collect();
        assert!(
            terminated.iter().any(|&d| d),
            "update {k} has an episode end"
        );
        let (mut adv, mut ret) = (vec![0.0; n], vec![0.0; n]);
        let inp = GaeInputs {
            num_envs: ne,
            rewards: &u.rewards,
            values: &u.values,
            terminated: &terminated,
            truncated: &vec![false; n],
            final_values: &vec![0.0; n],
            last_values: &u.last_values,
            ratios: None,
        };
        compute_gae(&inp, rec.ppo.gamma, rec.ppo.gae_lambda, &mut adv, &mut ret).expect("gae");
        let (da, dr) = (
            max_abs_diff(&adv, &u.advantages),
            max_abs_diff(&ret, &u.returns),
        );
        assert!(da < 1e-4, "update {k}: advantages differ by up to {da}");
        assert!(dr < 1e-4, "update {k}: returns differ by up to {dr}");
    }
}

#[test]
fn two_updates_end_where_sb3s_end() {
    let rec = recording();
    let spec = rec.spec();
    let epochs = rec.ppo.n_epochs;
    let per_epoch = PpoConfig {
        n_epochs: 1,
        ..rec.ppo.clone()
    };
    let start = flat(&spec, &rec.updates[0].params_before);
    let policy = ActorCritic::from_params(spec.clone(), start).expect("parameters");
    let mut learner = PpoLearner::new(policy, per_epoch, 0).expect("config");
    let layout = ActorCritic::layout_for(&spec).expect("spec");
    for (n, u) in rec.updates.iter().enumerate() {
        assert_eq!(u.orders.len(), epochs, "update {n}: one order per epoch");
        let mut sums = [0.0f64; 4];
        let mut last_kl = 0.0;
        for order in &u.orders {
            // stride's coming permutation of the rows, then each row placed where it sends
            // SB3's sample of the same position.
            let mut rng = learner.rng.clone();
            let mut coming: Vec<usize> = (0..rec.samples()).collect();
            coming.shuffle(&mut rng);
            let mut batch = empty_batch(&rec);
            for (&row, &k) in coming.iter().zip(order) {
                put(&rec, u, &mut batch, row, k);
            }
            let s = learner.update(&batch, 1.0).expect("update");
            for (sum, term) in
                sums.iter_mut()
                    .zip([s.policy_loss, s.value_loss, s.entropy, s.clipfrac])
            {
                *sum += f64::from(term);
            }
            last_kl = f64::from(s.approx_kl);
        }
        let after = flat(&spec, &u.params_after);
        let before = flat(&spec, &u.params_before);
        let got = learner.policy().params();
        // Per tensor: how far stride ended from SB3, against how far SB3 moved it.
        for entry in layout.entries() {
            let r = entry.range();
            let off = max_abs_diff(&got[r.clone()], &after[r.clone()]);
            let moved = max_abs_diff(&after[r.clone()], &before[r]);
            assert!(
                moved > 1e-4,
                "update {n}: SB3 moved {} by only {moved}",
                entry.name
            );
            assert!(
                off < 1e-3 * moved,
                "update {n}: {} ends {off} from SB3's, which moved it by {moved}",
                entry.name
            );
        }
        let l = &u.logged;
        let means = sums.map(|s| s / epochs as f64);
        for (what, got, want, tol) in [
            ("policy loss", means[0], l.policy_gradient_loss, 1e-6),
            ("value loss", means[1], l.value_loss, 1e-6 * l.value_loss),
            ("entropy", means[2], -l.entropy_loss, 1e-6),
            ("clip fraction", means[3], l.clip_fraction, 1e-3),
            ("last epoch's approx KL", last_kl, l.approx_kl, 1e-6),
        ] {
            assert!(
                (got - want).abs() <= tol,
                "update {n}: {what} {got}, SB3 {want}"
            );
        }
    }
}
