//! [`Stepper`]: the actor's [`Sampler`] on a dedicated thread, following the policy versions
//! the weight stream delivers. It adopts a newer policy only between fragments, so every
//! fragment is acted by one version.

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use stride_common::env::{EnvConfig, EnvId, Variation};
use stride_common::policy::PolicyBundle;
use stride_common::rollout::Fragment;
use stride_common::sampler::{Sampler, SamplerSettings};
use stride_proto::convert::fragment_to_pb;
use stride_proto::pb;
use tokio::runtime::Handle;
use tokio::sync::{mpsc, oneshot, watch};
use tokio_util::sync::CancellationToken;

use crate::error::ActorError;

/// A decoded policy version, shared between the weight follower and the stepping thread.
#[derive(Debug, Clone)]
pub struct PolicyUpdate {
    /// The version the learner gave it.
    pub version: u64,
    /// Weights and observation statistics.
    pub bundle: Arc<PolicyBundle>,
    /// How the learner has this version's episodes start (the default: the env as
    /// registered).
    pub variation: Variation,
}

/// The newest policy the actor has received (`None` until the first arrives).
pub type PolicyWatch = watch::Receiver<Option<PolicyUpdate>>;

/// Checks that a policy acts on `env`: its observations in, its actions out, and
/// observation statistics (if any) of the observation width.
pub fn check_policy(bundle: &PolicyBundle, env: EnvId) -> Result<(), ActorError> {
    stride_common::sampler::check_policy(bundle, env.obs_dim(), env.act_dim())
        .map_err(|e| ActorError::IncompatiblePolicy(format!("{env}: {e}")))
}

/// What one registration tells the stepper.
#[derive(Debug, Clone, PartialEq)]
pub struct StepperSettings {
    /// The environment.
    pub env: EnvConfig,
    /// The seeds, sampling streams and fragment shape assigned.
    pub sampler: SamplerSettings,
}

/// Time spent in the two halves of stepping, for throughput reports.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepperStats {
    /// Env steps taken (copies × steps), including those of discarded fragments.
    pub env_steps: u64,
    /// Time in the physics (and in recording each step into the fragment).
    pub env_time: Duration,
    /// Time in normalisation, the policy network and sampling.
    pub inference_time: Duration,
}

/// The sampler and the policy versions it acts with.
pub struct Stepper {
    sampler: Sampler,
    env_id: EnvId,
    policy_rx: PolicyWatch,
    policy: PolicyUpdate,
    stats: StepperStats,
    step_delay: Duration,
}

impl Stepper {
    /// Resets the env copies from the assigned seeds and takes the current policy from
    /// `policy_rx`, which must already hold one.
    pub fn new(settings: StepperSettings, mut policy_rx: PolicyWatch) -> Result<Self, ActorError> {
        let policy = policy_rx
            .borrow_and_update()
            .clone()
            .ok_or_else(|| ActorError::Stepper("started before the first policy arrived".into()))?;
        let env_id = settings.env.id;
        check_policy(&policy.bundle, env_id)?;
        let mut sampler = Sampler::new(settings.env, settings.sampler)?;
        sampler.set_variation(&policy.variation);
        Ok(Self {
            sampler,
            env_id,
            policy_rx,
            policy,
            stats: StepperStats::default(),
            step_delay: Duration::ZERO,
        })
    }

    /// The version the next fragment will be acted by, unless a newer one arrives first.
    pub fn policy_version(&self) -> u64 {
        self.policy.version
    }

    /// Sleeps `delay` after every env step: a slow actor on purpose, for fault-injection
    /// tests of the learner's lag rule. Zero (the default) in normal use.
    pub fn with_step_delay(mut self, delay: Duration) -> Self {
        self.step_delay = delay;
        self
    }

    /// Stepping totals so far.
    pub fn stats(&self) -> StepperStats {
        self.stats
    }

    /// Current observations of the copies (what the next step acts on).
    pub fn observations(&self) -> &[f32] {
        self.sampler.observations()
    }

    /// Steps one fragment with the newest policy, adopted before the first step and kept to
    /// the last. `keep_going` is asked before every step; when it says no, the partial
    /// fragment is discarded and `None` returned.
    pub fn next_fragment(
        &mut self,
        keep_going: &mut dyn FnMut() -> bool,
    ) -> Result<Option<Fragment>, ActorError> {
        self.adopt_newest_policy()?;
        self.sampler.begin(self.policy.version);
        while !self.sampler.is_full() {
            if !keep_going() {
                self.sampler.begin(self.policy.version);
                return Ok(None);
            }
            let started = Instant::now();
            self.sampler.act(&self.policy.bundle)?;
            let acted = Instant::now();
            let stepped = self.sampler.step_env();
            self.stats.inference_time += acted - started;
            self.stats.env_time += acted.elapsed();
            self.stats.env_steps = self.sampler.env_steps();
            stepped?;
            if !self.step_delay.is_zero() {
                std::thread::sleep(self.step_delay);
            }
        }
        Ok(Some(self.sampler.finish()?))
    }

    /// Blocks the calling (non-runtime) thread until a version newer than `version` arrives;
    /// false if `stop` fires or the weight follower is gone.
    pub fn wait_for_newer(&mut self, version: u64, stop: &CancellationToken, rt: &Handle) -> bool {
        let rx = &mut self.policy_rx;
        rt.block_on(async {
            tokio::select! {
                _ = stop.cancelled() => false,
                r = rx.wait_for(|p| p.as_ref().is_some_and(|p| p.version > version)) => r.is_ok(),
            }
        })
    }

    fn adopt_newest_policy(&mut self) -> Result<(), ActorError> {
        // Compare versions rather than trust `has_changed`: `wait_for_newer` has already
        // marked the newest value as seen. A closed channel (the follower ended) keeps the
        // current policy; the session notices the follower's end on its own.
        let newer = match self.policy_rx.borrow_and_update().as_ref() {
            Some(update) if update.version != self.policy.version => Some(update.clone()),
            _ => None,
        };
        if let Some(update) = newer {
            check_policy(&update.bundle, self.env_id)?;
            self.sampler.set_variation(&update.variation);
            self.policy = update;
        }
        Ok(())
    }
}

/// A running stepping thread: its handle and the report it sends when it ends.
pub(crate) struct StepperThread {
    pub(crate) handle: JoinHandle<()>,
    pub(crate) done: oneshot::Receiver<Result<StepperStats, ActorError>>,
}

/// Starts the stepping thread. It sends finished fragments into `out` (waiting while the
/// queue is full) until `stop` fires or `out` closes; the partial fragment is then discarded.
/// With `sync_rounds` it waits for a newer policy after each fragment.
pub(crate) fn spawn(
    mut stepper: Stepper,
    out: mpsc::Sender<pb::RolloutFragment>,
    stop: CancellationToken,
    sync_rounds: bool,
) -> Result<StepperThread, ActorError> {
    let rt = Handle::current();
    let (done_tx, done) = oneshot::channel();
    let handle = std::thread::Builder::new()
        .name("stride-stepper".into())
        .spawn(move || {
            let result = step_until_stopped(&mut stepper, &out, &stop, sync_rounds, &rt)
                .map(|()| stepper.stats());
            // The receiver is gone only if the session already ended; nobody needs the report.
            let _ = done_tx.send(result);
        })
        .map_err(|e| ActorError::Stepper(format!("cannot start the stepping thread: {e}")))?;
    Ok(StepperThread { handle, done })
}

fn step_until_stopped(
    stepper: &mut Stepper,
    out: &mpsc::Sender<pb::RolloutFragment>,
    stop: &CancellationToken,
    sync_rounds: bool,
    rt: &Handle,
) -> Result<(), ActorError> {
    loop {
        let Some(fragment) = stepper.next_fragment(&mut || !stop.is_cancelled())? else {
            return Ok(());
        };
        let version = fragment.policy_version;
        let message = fragment_to_pb(&fragment);
        let queued = rt.block_on(async {
            tokio::select! {
                biased;
                _ = stop.cancelled() => false,
                r = out.send(message) => r.is_ok(),
            }
        });
        if !queued || (sync_rounds && !stepper.wait_for_newer(version, stop, rt)) {
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::env::VecEnv;
    use stride_common::env::constants::{ACT_DIM, OBS_DIM};
    use stride_common::policy::{ActorCritic, ObsNormalizer, PolicyCache, PolicySpec, gaussian};

    pub(crate) fn bundle(version: u64, seed: u64, log_std: f32) -> PolicyBundle {
        let mut policy = ActorCritic::new(PolicySpec::new(OBS_DIM, ACT_DIM, vec![16, 16]), seed)
            .expect("valid spec");
        policy.fill_log_std(log_std);
        let mut norm = ObsNormalizer::new(OBS_DIM, 10.0, 1e-8);
        let raw: Vec<f32> = (0..OBS_DIM * 4).map(|i| (i as f32 * 0.37).sin()).collect();
        norm.update(&raw).expect("shape");
        PolicyBundle {
            version,
            policy,
            obs_norm: Some(norm),
            return_stats: None,
        }
    }

    fn update(b: PolicyBundle) -> Option<PolicyUpdate> {
        Some(PolicyUpdate {
            version: b.version,
            bundle: Arc::new(b),
            variation: Variation::default(),
        })
    }

    fn settings(steps: usize) -> StepperSettings {
        StepperSettings {
            env: EnvConfig {
                id: EnvId::BipedalWalker,
                max_episode_steps: Some(6),
            },
            sampler: SamplerSettings {
                actor_id: 3,
                num_envs: 2,
                fragment_steps: steps,
                seed_start: 1000,
                seed_count: 1 << 20,
                sampling_seed: 11,
                slots: vec![],
                slot_count: 0,
            },
        }
    }

    /// Log-probabilities of a fragment's actions under `b`, recomputed from its raw
    /// observations.
    fn log_probs_under(b: &PolicyBundle, f: &Fragment) -> Vec<f32> {
        let mut obs = vec![0.0; f.observations.len()];
        let norm = b.obs_norm.as_ref().expect("has stats");
        norm.normalize(&f.observations, &mut obs).expect("shape");
        let mut cache = PolicyCache::default();
        b.policy.forward_actor(&obs, &mut cache).expect("shape");
        let mut out = vec![0.0; f.log_probs.len()];
        gaussian::log_probs(cache.means(), b.policy.log_std(), &f.actions, &mut out);
        out
    }

    fn close(a: &[f32], b: &[f32]) -> bool {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-4 * (1.0 + y.abs()))
    }

    #[test]
    fn each_versions_difficulty_reaches_the_envs_it_acts_in() {
        // Hardcore episodes of 6 steps: an 8-step fragment starts a second episode per copy.
        let hardcore = || {
            let mut s = settings(8);
            s.env.id = EnvId::BipedalWalkerHardcore;
            s
        };
        let easier = |difficulty| Variation {
            difficulty,
            ..Variation::default()
        };
        let fragment_at = |difficulty| {
            let mut first = update(bundle(1, 5, 0.0)).expect("an update");
            first.variation = easier(difficulty);
            let (_tx, rx) = watch::channel(Some(first));
            let mut s = Stepper::new(hardcore(), rx).expect("stepper");
            s.next_fragment(&mut || true)
                .expect("steps")
                .expect("not stopped")
        };
        let (full, also_full, none) = (fragment_at(1.0), fragment_at(1.0), fragment_at(0.0));
        assert_eq!(full.observations, also_full.observations);
        // The first episodes were reset before any policy spoke; the second ones start on
        // terrain without obstacles, which the lidar sees.
        let width = 2 * OBS_DIM;
        let (first, second) = full.observations.split_at(6 * width);
        assert_eq!(first, &none.observations[..6 * width]);
        assert_ne!(second, &none.observations[6 * width..]);
        // And a later version's difficulty is taken up with it.
        let (tx, rx) = watch::channel(update(bundle(1, 5, 0.0)));
        let mut s = Stepper::new(hardcore(), rx).expect("stepper");
        let mut next = update(bundle(2, 5, 0.0)).expect("an update");
        next.variation = easier(0.0);
        tx.send_replace(Some(next));
        let adopted = s
            .next_fragment(&mut || true)
            .expect("steps")
            .expect("not stopped");
        assert_eq!(adopted.policy_version, 2);
        assert_eq!(
            adopted.observations[6 * width..],
            none.observations[6 * width..]
        );
    }

    #[test]
    fn a_newer_policy_is_adopted_only_at_a_fragment_boundary() {
        let (tx, rx) = watch::channel(update(bundle(1, 5, 0.0)));
        let mut s = Stepper::new(settings(4), rx).expect("stepper");
        let mut calls = 0;
        // Version 2 (other weights, much narrower Gaussian) arrives during the first step.
        let first = s
            .next_fragment(&mut || {
                calls += 1;
                if calls == 1 {
                    tx.send_replace(update(bundle(2, 6, -2.0)));
                }
                true
            })
            .expect("steps")
            .expect("not stopped");
        let second = s
            .next_fragment(&mut || true)
            .expect("steps")
            .expect("not stopped");
        assert_eq!((first.sequence, first.policy_version), (0, 1));
        assert_eq!((second.sequence, second.policy_version), (1, 2));
        let (v1, v2) = (bundle(1, 5, 0.0), bundle(2, 6, -2.0));
        assert!(
            close(&first.log_probs, &log_probs_under(&v1, &first)),
            "all of fragment 0 acted by v1"
        );
        assert!(!close(&first.log_probs, &log_probs_under(&v2, &first)));
        assert!(
            close(&second.log_probs, &log_probs_under(&v2, &second)),
            "fragment 1 by v2"
        );
    }

    #[test]
    fn fragments_chain_validate_and_repeat_for_the_same_seeds() {
        let run = || {
            let (_tx, rx) = watch::channel(update(bundle(7, 5, 0.0)));
            let mut s = Stepper::new(settings(4), rx).expect("stepper");
            let first_obs = s.observations().to_vec();
            let frags: Vec<Fragment> = (0..4)
                .map(|_| {
                    s.next_fragment(&mut || true)
                        .expect("steps")
                        .expect("not stopped")
                })
                .collect();
            (first_obs, frags)
        };
        let (first_obs, frags) = run();
        let reference = VecEnv::new(settings(4).env, 2, 1000);
        assert_eq!(
            first_obs,
            reference.observations(),
            "envs start from seed_start"
        );
        assert_eq!(
            &frags[0].observations[..2 * OBS_DIM],
            reference.observations()
        );
        for (i, f) in frags.iter().enumerate() {
            assert_eq!(f.validate(OBS_DIM, ACT_DIM, 8), Ok(()));
            assert_eq!((f.actor_id, f.sequence, f.policy_version), (3, i as u64, 7));
        }
        for pair in frags.windows(2) {
            assert_eq!(
                pair[0].bootstrap_observations,
                pair[1].observations[..2 * OBS_DIM],
                "bootstrap = the next step's observations"
            );
        }
        // 16 steps per copy under a 6-step limit: each copy ends episodes, with the seeds
        // seed_start + j·N + k, and truncations carry final observations (validate checks
        // that they are present exactly where needed).
        let seeds: Vec<(usize, u64)> = frags
            .iter()
            .flat_map(|f| f.episodes.iter().map(|e| (e.env, e.seed)))
            .collect();
        assert!(
            seeds.contains(&(0, 1000)) && seeds.contains(&(1, 1001)) && seeds.contains(&(0, 1002)),
            "{seeds:?}"
        );
        assert!(frags.iter().any(|f| !f.final_observations.is_empty()));
        assert_eq!(frags, run().1, "same seeds, same fragments");
    }

    #[test]
    fn a_slot_steps_alike_whichever_slots_share_the_actor() {
        // Twelve slots in one actor (a batch big enough for gemm), or slots 4 and 1 alone:
        // the columns of slots 4 and 1 must match bit for bit, episodes and seeds included.
        let reproducible = |slots: Vec<u32>| StepperSettings {
            sampler: SamplerSettings {
                num_envs: slots.len(),
                slots,
                slot_count: 12,
                seed_start: 5000,
                ..settings(4).sampler
            },
            ..settings(4)
        };
        let column = |f: &Fragment, k: usize| {
            let n = f.num_envs;
            let pick = |v: &[f32], w: usize| -> Vec<u32> {
                (0..f.num_steps)
                    .flat_map(|t| v[(t * n + k) * w..(t * n + k + 1) * w].to_vec())
                    .map(f32::to_bits)
                    .collect()
            };
            let mut seeds: Vec<u64> = f
                .episodes
                .iter()
                .filter(|e| e.env == k)
                .map(|e| e.seed)
                .collect();
            seeds.sort_unstable();
            (
                pick(&f.observations, OBS_DIM),
                pick(&f.actions, ACT_DIM),
                pick(&f.log_probs, 1),
                pick(&f.rewards, 1),
                seeds,
            )
        };
        let run = |slots: Vec<u32>| {
            let (_tx, rx) = watch::channel(update(bundle(1, 5, 0.0)));
            let mut s = Stepper::new(reproducible(slots), rx).expect("stepper");
            (0..3)
                .map(|_| s.next_fragment(&mut || true).expect("steps").expect("full"))
                .collect::<Vec<_>>()
        };
        let all = run((0..12).collect());
        let two = run(vec![4, 1]);
        for (a, b) in all.iter().zip(&two) {
            assert_eq!(b.slots, [4, 1]);
            assert_eq!(column(a, 4), column(b, 0), "slot 4");
            assert_eq!(column(a, 1), column(b, 1), "slot 1");
        }
        let seeds: Vec<u64> = two
            .iter()
            .flat_map(|f| f.episodes.iter())
            .map(|e| e.seed)
            .collect();
        // A 6-step limit over 12 steps: slot 4's first two episodes use 5004 and 5016.
        assert!(seeds.contains(&5004) && seeds.contains(&5016), "{seeds:?}");
        assert_ne!(column(&all[0], 4), column(&all[0], 1), "slots differ");
    }

    #[test]
    fn stopping_discards_the_partial_fragment_and_seeds_are_bounded() {
        let (_tx, rx) = watch::channel(update(bundle(1, 5, 0.0)));
        let mut s = Stepper::new(settings(4), rx).expect("stepper");
        let mut budget = 2;
        let stopped = s.next_fragment(&mut || {
            budget -= 1;
            budget >= 0
        });
        assert!(matches!(stopped, Ok(None)));
        assert_eq!(s.stats().env_steps, 4, "two steps of two copies were taken");
        let f = s.next_fragment(&mut || true).expect("steps").expect("full");
        assert_eq!(f.sequence, 0, "the discarded fragment used no number");

        // A range of 4 seeds covers two episodes per copy; the third reset runs out.
        let (_tx, rx) = watch::channel(update(bundle(1, 5, 0.0)));
        let tight = StepperSettings {
            sampler: SamplerSettings {
                seed_count: 4,
                ..settings(4).sampler
            },
            ..settings(4)
        };
        let mut s = Stepper::new(tight, rx).expect("stepper");
        let err = (0..10)
            .find_map(|_| s.next_fragment(&mut || true).err())
            .expect("runs out of seeds");
        assert!(
            matches!(
                err,
                ActorError::SeedsExhausted {
                    start: 1000,
                    end: 1004
                }
            ),
            "{err}"
        );
        let (_tx, rx) = watch::channel(None);
        assert!(Stepper::new(settings(4), rx).is_err(), "no policy yet");
    }

    #[test]
    fn policies_of_the_wrong_shape_are_refused() {
        let wrong = PolicyBundle {
            version: 1,
            policy: ActorCritic::new(PolicySpec::new(10, 4, vec![8]), 0).expect("spec"),
            obs_norm: None,
            return_stats: None,
        };
        assert!(matches!(
            check_policy(&wrong, EnvId::BipedalWalker),
            Err(ActorError::IncompatiblePolicy(_))
        ));
        assert!(check_policy(&bundle(1, 0, 0.0), EnvId::BipedalWalker).is_ok());
        // A walker policy does not act on the lander.
        let err = check_policy(&bundle(1, 0, 0.0), EnvId::LunarLanderContinuous)
            .expect_err("24 x 4 on an 8 x 2 env")
            .to_string();
        assert!(
            err.contains("LunarLanderContinuous-v3: ") && err.contains("the env has 8 and 2"),
            "{err}"
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn in_synchronous_rounds_the_thread_waits_for_each_new_version() {
        let (tx, rx) = watch::channel(update(bundle(1, 5, 0.0)));
        let stepper = Stepper::new(settings(4), rx).expect("stepper");
        let (out_tx, mut out) = mpsc::channel(4);
        let stop = CancellationToken::new();
        let thread = spawn(stepper, out_tx, stop.clone(), true).expect("thread");
        let first = out.recv().await.expect("a fragment");
        assert_eq!((first.sequence, first.policy_version), (0, 1));
        let waited = tokio::time::timeout(Duration::from_millis(200), out.recv()).await;
        assert!(waited.is_err(), "no second fragment before version 2");
        tx.send_replace(update(bundle(2, 6, 0.0)));
        let second = out.recv().await.expect("a fragment");
        assert_eq!((second.sequence, second.policy_version), (1, 2));
        stop.cancel();
        let report = thread.done.await.expect("reported").expect("clean stop");
        assert_eq!(report.env_steps, 2 * 2 * 4);
        tokio::task::spawn_blocking(move || thread.handle.join())
            .await
            .expect("join task")
            .expect("no panic");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_thread_blocked_on_a_full_queue_stops_when_told() {
        let (_tx, rx) = watch::channel(update(bundle(1, 5, 0.0)));
        let stepper = Stepper::new(settings(2), rx).expect("stepper");
        let (out_tx, mut out) = mpsc::channel(1);
        let stop = CancellationToken::new();
        let thread = spawn(stepper, out_tx, stop.clone(), false).expect("thread");
        // Nobody reads: one fragment fills the queue, the next send waits.
        tokio::time::sleep(Duration::from_millis(100)).await;
        stop.cancel();
        let report = tokio::time::timeout(Duration::from_secs(5), thread.done)
            .await
            .expect("stops promptly")
            .expect("reported");
        assert!(report.is_ok());
        assert_eq!(out.recv().await.map(|f| f.sequence), Some(0));
        assert!(out.recv().await.is_none(), "the thread dropped its sender");
    }
}
