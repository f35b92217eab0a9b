//! In-process training: [`SerialTrainer`] is the service's pipeline without the service, a
//! [`Sampler`] holding every env slot of a reproducible round and the [`BatchAssembler`]
//! that trains on it, so a serial run and a synchronous service run of the same config and
//! seed give bit-identical weights. [`train_run`] drives it in a run directory, with the
//! service's recorder: the same metric files and checkpoints, and resume.

use std::path::Path;
use std::time::Instant;

use stride_common::config::TrainConfig;
use stride_common::env::{EnvConfig, MakeEnv};
use stride_common::policy::PolicyBundle;
use stride_common::rollout::EpisodeSummary;
use stride_common::sampler::Sampler;
use tracing::warn;

use crate::error::Error;
use crate::ppo::{BatchAssembler, UpdateStats, Verdict};
use crate::runs::{Recorder, RunDir, StartedFrom, UpdateRecord, load_init};
use crate::seeds::{ROUND_ACTOR, round_sampler};
use crate::training_state::{AssemblerState, Books, InitFrom};

/// What one collect-and-update iteration did.
#[derive(Clone, Debug, PartialEq)]
pub struct IterationReport {
    /// Env steps trained on so far, all copies together.
    pub env_steps: u64,
    /// The policy version after the update.
    pub version: u64,
    /// The update's statistics.
    pub update: UpdateStats,
    /// Episodes that finished in the rollout.
    pub episodes: Vec<EpisodeSummary>,
}

/// How a trainer's policy begins.
enum Start {
    Fresh,
    From(InitFrom),
    Resume(AssemblerState),
}

/// Rollouts of all `num_envs` env slots acted by the current policy, and PPO updates on
/// them, on the calling thread.
pub struct SerialTrainer {
    sampler: Sampler,
    assembler: BatchAssembler,
    /// The current policy as actors decode it from the broadcast (its normalisation
    /// statistics in the bundle's form), so acting here matches acting in an actor.
    acting: PolicyBundle,
}

impl SerialTrainer {
    /// A trainer with a fresh policy for `env`; validates `cfg`.
    pub fn new(env: impl MakeEnv, cfg: &TrainConfig) -> Result<Self, Error> {
        Self::start(env, cfg, Start::Fresh, 0)
    }

    /// A trainer that continues from a checkpoint's training state, in session
    /// `generation` of the run (which picks fresh episode seeds, as a resumed service run
    /// does).
    pub fn resume(
        env: impl MakeEnv,
        cfg: &TrainConfig,
        state: AssemblerState,
        generation: u64,
    ) -> Result<Self, Error> {
        Self::start(env, cfg, Start::Resume(state), generation)
    }

    /// A trainer for a fresh run that starts from a trained policy ([`InitFrom`]).
    pub fn init_from(env: impl MakeEnv, cfg: &TrainConfig, init: InitFrom) -> Result<Self, Error> {
        Self::start(env, cfg, Start::From(init), 0)
    }

    fn start(
        env: impl MakeEnv,
        cfg: &TrainConfig,
        start: Start,
        generation: u64,
    ) -> Result<Self, Error> {
        cfg.validate()?;
        let mut sampler = Sampler::new(env, round_sampler(cfg, generation))?;
        let (od, ad) = (sampler.obs_dim(), sampler.act_dim());
        let assembler = match start {
            Start::Fresh => BatchAssembler::new(cfg, od, ad, 0)?,
            Start::From(init) => BatchAssembler::init_from(cfg, od, ad, 0, init)?,
            Start::Resume(state) => BatchAssembler::resume(cfg, od, ad, 0, state)?,
        };
        let acting = published(&assembler.bundle())?;
        sampler.set_variation(&assembler.variation());
        Ok(Self {
            sampler,
            assembler,
            acting,
        })
    }

    /// Runs the PPO updates on `threads` threads (1 or 2; the weights are the same).
    pub fn set_learner_threads(&mut self, threads: usize) {
        self.assembler.set_learner_threads(threads);
    }

    /// Env steps trained on so far.
    pub fn env_steps(&self) -> u64 {
        self.assembler.env_steps()
    }

    /// Whether the step budget is used up.
    pub fn is_done(&self) -> bool {
        self.assembler.finished()
    }

    /// The current policy with its normalisation statistics, versioned by the update count.
    pub fn bundle(&self) -> PolicyBundle {
        self.assembler.bundle()
    }

    /// The training state a checkpoint keeps.
    pub fn state(&self) -> AssemblerState {
        self.assembler.state()
    }

    /// Steps one rollout of every slot with the current policy and adds it to the batch;
    /// returns the episodes that finished in it.
    pub fn collect(&mut self) -> Result<Vec<EpisodeSummary>, Error> {
        let fragment = self.sampler.next_fragment(&self.acting)?;
        match self.assembler.add(&fragment)? {
            Verdict::Accepted { .. } => Ok(fragment.episodes),
            Verdict::Stale { lag } | Verdict::Diverged { lag, .. } => Err(Error::BadBatch(
                format!("a rollout of the current policy was judged {lag} versions old"),
            )),
        }
    }

    /// Runs one PPO update on the collected batch and moves to the next version.
    pub fn update(&mut self) -> Result<UpdateStats, Error> {
        let stats = self.assembler.update()?;
        self.acting = published(&self.assembler.bundle())?;
        self.sampler.set_variation(&self.assembler.variation());
        Ok(stats)
    }

    /// [`collect`](Self::collect), then [`update`](Self::update).
    pub fn train_iteration(&mut self) -> Result<IterationReport, Error> {
        let episodes = self.collect()?;
        let update = self.update()?;
        Ok(IterationReport {
            env_steps: self.env_steps(),
            version: self.assembler.version(),
            update,
            episodes,
        })
    }
}

/// `bundle` as an actor holds it after the broadcast: encoded and decoded. Acting with it
/// is acting as an actor does.
pub fn published(bundle: &PolicyBundle) -> Result<PolicyBundle, Error> {
    Ok(PolicyBundle::from_bytes(&bundle.to_bytes())?)
}

/// What [`train_run`] tells its caller after each update.
#[derive(Clone, Debug)]
pub struct UpdateProgress {
    /// The iteration.
    pub report: IterationReport,
    /// The run's step budget.
    pub total_timesteps: u64,
    /// Mean return and length of the recent episodes.
    pub recent: Option<(f64, f64)>,
    /// Seconds since this session started.
    pub elapsed: f64,
}

/// What one session of [`train_run`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct SessionSummary {
    /// Env steps trained on in this session.
    pub env_steps: u64,
    /// Env steps of the whole run.
    pub run_env_steps: u64,
    /// The policy version at the end.
    pub version: u64,
    /// The session's wall time, seconds.
    pub seconds: f64,
    /// Of which in PPO updates.
    pub update_seconds: f64,
    /// Whether the run was resumed from a checkpoint.
    pub resumed: bool,
}

/// Trains `cfg` serially in the run directory `dir` until the step budget is used up: a
/// fresh run, or (if `dir` holds a checkpoint of this config) the run resumed from it. After
/// every update the recorder writes the metric rows and checkpoints exactly as the service's
/// update thread does (`last` always, `best` on a better recent mean return, a periodic one
/// every `checkpoint_every` updates); each update runs on `learner_threads` threads; a fresh
/// run starts from the trained policy at `init_from`'s path if given, keeping its optimiser's
/// moments if its flag says so ([`load_init`]; a resumed run ignores it); `on_update` hears
/// of each update.
pub fn train_run(
    cfg: &TrainConfig,
    dir: &RunDir,
    checkpoint_every: u64,
    learner_threads: usize,
    init_from: Option<(&Path, bool)>,
    on_update: &mut dyn FnMut(&UpdateProgress),
) -> Result<SessionSummary, Error> {
    let resumed = dir.prepare(cfg)?;
    let started_from = init_from.map(|(path, keep)| StartedFrom::new(path, keep));
    let mut recorder = Recorder::open(
        dir.clone(),
        resumed.as_ref(),
        checkpoint_every,
        started_from,
    )?;
    let generation = recorder.progress().generation;
    let env = EnvConfig::new(cfg.env_id);
    let was_resumed = resumed.is_some();
    let (mut trainer, mut books) = match resumed {
        Some(c) => (
            SerialTrainer::resume(env, cfg, c.state, generation)?,
            c.books,
        ),
        None => match init_from {
            None => (SerialTrainer::new(env, cfg)?, Books::default()),
            Some((path, keep_optimizer)) => {
                let init = load_init(path, keep_optimizer)?;
                (SerialTrainer::init_from(env, cfg, init)?, Books::default())
            }
        },
    };
    trainer.set_learner_threads(learner_threads);
    let start_steps = trainer.env_steps();
    let started = Instant::now();
    let mut update_seconds = 0.0;
    while !trainer.is_done() {
        let version = trainer.assembler.version();
        let episodes = trainer.collect()?;
        recorder.episodes(trainer.env_steps(), version, ROUND_ACTOR, &episodes);
        let update_started = Instant::now();
        let update = trainer.update()?;
        let seconds = update_started.elapsed().as_secs_f64();
        update_seconds += seconds;
        books.env_steps = trainer.env_steps();
        books.updates += 1;
        books.update_seconds_total += seconds;
        books.book_episodes(&episodes);
        let elapsed = started.elapsed().as_secs_f64();
        let recent = books.recent_means();
        let record = UpdateRecord {
            state: trainer.state(),
            books: books.clone(),
            stats: update,
            sps: (trainer.env_steps() - start_steps) as f64 / elapsed.max(1e-9),
            recent,
            actors: 1,
        };
        // As in the service: a failed write is reported and the next update tries again.
        if let Err(e) = recorder.update(record) {
            warn!("cannot write the checkpoint: {e}");
        }
        on_update(&UpdateProgress {
            report: IterationReport {
                env_steps: trainer.env_steps(),
                version: trainer.assembler.version(),
                update,
                episodes,
            },
            total_timesteps: cfg.total_timesteps,
            recent,
            elapsed,
        });
    }
    Ok(SessionSummary {
        env_steps: trainer.env_steps() - start_steps,
        run_env_steps: trainer.env_steps(),
        version: trainer.assembler.version(),
        seconds: started.elapsed().as_secs_f64(),
        update_seconds,
        resumed: was_resumed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;
    use stride_common::config::{NormalizeConfig, PolicyConfig, PpoConfig};
    use stride_common::env::{
        Env, EnvCopies, EnvError, EnvId, Observation, Outcome, Step, VecEnv, validate_action,
    };
    use stride_common::policy::{PolicyCache, PolicyRng, rng_from_seed};

    /// A 1-D point mass that must reach a target: observation `[position, target]`, action a
    /// velocity command clipped to ±1 (moving 0.1 per step), reward `1 − |position − target|`
    /// per step, termination when it leaves `[−1.5, 1.5]` and truncation after 32 steps.
    /// Start and target are uniform in `[−1, 1]`, drawn from the episode's seed. Driving
    /// straight to the target and holding it scores about 29 per episode; standing still
    /// about 10, random actions less.
    #[derive(Clone)]
    struct PointMass {
        pos: f32,
        target: f32,
        t: u32,
        done: bool,
    }

    const HORIZON: u32 = 32;

    impl PointMass {
        fn obs(&self) -> Observation {
            Observation::new(&[self.pos, self.target])
        }
    }

    impl Env for PointMass {
        fn obs_dim(&self) -> usize {
            2
        }
        fn act_dim(&self) -> usize {
            1
        }
        fn reset(&mut self, seed: u64) -> Observation {
            let mut rng: PolicyRng = rng_from_seed(seed, 0xE4);
            self.pos = rng.random_range(-1.0..1.0);
            self.target = rng.random_range(-1.0..1.0);
            self.t = 0;
            self.done = false;
            self.obs()
        }
        fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
            validate_action(action, 1)?;
            if self.done {
                return Err(EnvError::EpisodeOver);
            }
            self.pos += 0.1 * action[0].clamp(-1.0, 1.0);
            self.t += 1;
            let terminated = self.pos.abs() > 1.5;
            let truncated = !terminated && self.t >= HORIZON;
            self.done = terminated || truncated;
            Ok(Step {
                obs: self.obs(),
                reward: 1.0 - (self.pos - self.target).abs(),
                terminated,
                truncated,
            })
        }
        fn steps(&self) -> u32 {
            self.t
        }
        fn is_done(&self) -> bool {
            self.done
        }
        fn body_x(&self) -> f32 {
            self.pos
        }
        fn outcome(&self) -> Outcome {
            if self.pos.abs() > 1.5 {
                Outcome::Fell
            } else {
                Outcome::TimeLimit
            }
        }
    }

    struct PointMasses;

    impl MakeEnv for PointMasses {
        fn copies(&self, n: usize) -> Box<dyn EnvCopies> {
            let env = PointMass {
                pos: 0.0,
                target: 0.0,
                t: 0,
                done: true,
            };
            Box::new(vec![env; n])
        }
    }

    fn config(seed: u64) -> TrainConfig {
        TrainConfig {
            // The trainer steps the point-mass env it is given and never reads the id.
            env_id: EnvId::BipedalWalker,
            seed,
            total_timesteps: 40 * 8 * 64,
            num_envs: 8,
            num_steps: 64,
            policy: PolicyConfig::default(),
            ppo: PpoConfig {
                gamma: 0.95,
                gae_lambda: 0.9,
                n_epochs: 4,
                minibatch_size: 64,
                learning_rate: 1e-3,
                ..PpoConfig::default()
            },
            normalize: NormalizeConfig {
                obs: true,
                reward: true,
                ..NormalizeConfig::default()
            },
            train_env: Default::default(),
        }
    }

    /// Mean return over `episodes` episodes of the bundle's mean action (or of uniformly
    /// random actions), on 4 copies from seed 9.
    fn mean_return(bundle: Option<&PolicyBundle>, episodes: usize) -> f64 {
        let mut env = VecEnv::new(PointMasses, 4, 9);
        let mut rng = rng_from_seed(77, 0);
        let (mut cache, mut obs, mut actions) = (PolicyCache::default(), vec![0.0; 8], vec![]);
        let mut returns = Vec::new();
        while returns.len() < episodes {
            match bundle {
                Some(b) => {
                    let norm = b.obs_norm.as_ref().expect("normalised");
                    norm.normalize(env.observations(), &mut obs).expect("shape");
                    b.policy
                        .act_deterministic(&obs, &mut cache, &mut actions)
                        .expect("shape");
                }
                None => actions = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect(),
            }
            let step = env.step(&actions).expect("valid actions");
            returns.extend(step.episodes.iter().map(|e| e.episode_return));
        }
        returns.iter().take(episodes).sum::<f64>() / episodes as f64
    }

    const THRESHOLD: f64 = 24.0;

    /// PPO learns the point-mass task: after 20k steps the deterministic policy's mean return
    /// clears a bar that random actions and the untrained policy cannot reach.
    #[test]
    fn ppo_learns_point_mass() {
        let mut trainer = SerialTrainer::new(PointMasses, &config(1)).expect("config");
        let untrained = mean_return(Some(&trainer.bundle()), 40);
        let mut last = None;
        while !trainer.is_done() {
            let r = trainer.train_iteration().expect("iteration");
            assert!(r.update.policy_loss.is_finite() && r.update.value_loss.is_finite());
            last = Some(r);
        }
        let bundle = trainer.bundle();
        let (after, random) = (mean_return(Some(&bundle), 40), mean_return(None, 40));
        let last = last.expect("at least one iteration");
        assert_eq!((last.version, last.env_steps), (40, 40 * 8 * 64));
        assert!(random < THRESHOLD - 5.0, "random actions score {random}");
        assert!(
            untrained < THRESHOLD - 5.0,
            "untrained policy scores {untrained}"
        );
        assert!(
            after > THRESHOLD,
            "trained policy scores {after} (untrained {untrained}, random {random}); last update {last:?}"
        );
        assert!(
            last.update.explained_variance > 0.5,
            "critic learned: {:?}",
            last.update
        );
    }

    #[test]
    fn same_seed_same_training() {
        let run = |seed| {
            let mut cfg = config(seed);
            cfg.total_timesteps = 2 * 8 * 64;
            let mut t = SerialTrainer::new(PointMasses, &cfg).expect("config");
            let reports: Vec<_> = (0..2)
                .map(|_| t.train_iteration().expect("iteration"))
                .collect();
            (t.bundle().policy.params().to_vec(), reports)
        };
        let (a, ra) = run(3);
        let (b, rb) = run(3);
        let (c, _) = run(4);
        assert_eq!(a, b);
        assert_eq!(ra, rb);
        assert_ne!(a, c);
    }

    /// A trainer resumed from another's state (in the same session's seeds) trains on
    /// exactly as the uninterrupted one, given the same env copies: here both start their
    /// envs afresh after update 1, so the continuation must match bit for bit.
    #[test]
    fn a_resumed_trainer_continues_from_the_state_with_the_sessions_seeds() {
        let mut cfg = config(2);
        cfg.total_timesteps = 3 * 8 * 64;
        let mut first = SerialTrainer::new(PointMasses, &cfg).expect("config");
        first.train_iteration().expect("iteration");
        let mut a = SerialTrainer::resume(PointMasses, &cfg, first.state(), 1).expect("resume");
        let mut b = SerialTrainer::resume(PointMasses, &cfg, first.state(), 1).expect("resume");
        assert_eq!(a.env_steps(), 8 * 64);
        for t in [&mut a, &mut b] {
            while !t.is_done() {
                t.train_iteration().expect("iteration");
            }
        }
        assert_eq!(a.state(), b.state());
        assert_eq!(a.bundle().version, 3);
        // A later session draws other episodes, so its training differs.
        let mut c = SerialTrainer::resume(PointMasses, &cfg, first.state(), 2).expect("resume");
        while !c.is_done() {
            c.train_iteration().expect("iteration");
        }
        assert_ne!(c.bundle().policy.params(), a.bundle().policy.params());
    }

    #[test]
    fn bad_configs_are_refused() {
        let mut bad = config(0);
        bad.ppo.minibatch_size = 10_000;
        assert!(SerialTrainer::new(PointMasses, &bad).is_err());
    }

    /// A 50-step time limit, so that a 64-step rollout is sure to finish episodes (by
    /// truncation if the walker does not fall first) and the time-limit bootstrap runs.
    fn short_walker() -> EnvConfig {
        EnvConfig {
            id: EnvId::BipedalWalker,
            max_episode_steps: Some(50),
        }
    }

    #[test]
    fn the_serial_trainer_runs_on_the_walker_and_is_deterministic() {
        let cfg = TrainConfig {
            seed: 5,
            total_timesteps: 2 * 2 * 64,
            num_envs: 2,
            num_steps: 64,
            ppo: PpoConfig {
                gamma: 0.999,
                n_epochs: 2,
                minibatch_size: 64,
                ..PpoConfig::default()
            },
            ..TrainConfig::default()
        };
        let run = |seed| {
            let cfg = TrainConfig {
                seed,
                ..cfg.clone()
            };
            let mut t = SerialTrainer::new(short_walker(), &cfg).expect("config");
            let mut reports = Vec::new();
            while !t.is_done() {
                reports.push(t.train_iteration().expect("iteration"));
            }
            (t.bundle().policy.params().to_vec(), reports)
        };
        let (params, reports) = run(5);
        assert_eq!(reports.len(), 2);
        assert_eq!(reports[1].env_steps, 256);
        let episodes: Vec<_> = reports.iter().flat_map(|r| r.episodes.clone()).collect();
        // 128 steps per copy under a 50-step limit: at least two episodes each.
        assert!(episodes.len() >= 4, "{episodes:?}");
        assert!(
            episodes
                .iter()
                .all(|e| (e.outcome == Outcome::TimeLimit) == (e.length == 50)),
            "{episodes:?}"
        );
        let again = run(5);
        assert_eq!(params, again.0, "same seed, bit-identical weights");
        assert_eq!(reports, again.1);
        assert_ne!(params, run(6).0);
    }
}
