//! [`VecEnv`]: N copies of one env stepped together, with auto-reset and a record of every
//! finished episode.

use super::constants::FINISH_X;
use super::{Env, EnvError, Observation, Step, Variation, validate_action};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Outcome {
    /// A termination short of the goal: the walker's hull touched the ground or it left the
    /// course to the left; the lander crashed or left the screen.
    Fell,
    /// A termination at the goal: the walker's hull passed the finish line; the lander came
    /// to rest.
    Finished,
    /// The time limit ended the episode.
    TimeLimit,
}

impl Outcome {
    /// How a walker episode that just ended did: a termination past the finish line is a
    /// finish, any other termination a fall, and the end of an episode without termination
    /// the time limit. `final_x` is the hull's x at the end.
    pub fn of_end(terminated: bool, final_x: f32) -> Outcome {
        if !terminated {
            Outcome::TimeLimit
        } else if final_x > FINISH_X {
            Outcome::Finished
        } else {
            Outcome::Fell
        }
    }

    /// Lower-case name, as metric files write it.
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Fell => "fell",
            Outcome::Finished => "finished",
            Outcome::TimeLimit => "time_limit",
        }
    }
}

/// A finished episode: what the vectorised env reports, fragments carry to the learner, and
/// evaluation returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// The copy (env column) that ran it; 0 in an evaluation, which runs one env per episode.
    pub env: usize,
    /// The seed it was reset with.
    pub seed: u64,
    /// Undiscounted sum of rewards.
    pub episode_return: f64,
    /// Steps taken.
    pub length: u32,
    /// How it ended.
    pub outcome: Outcome,
    /// The env's main body's x when it ended (the walker's hull, the lander), metres.
    pub final_x: f32,
}

/// The result of stepping every copy once.
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep {
    /// Observations to act on next, `num_envs × obs_dim`: for a copy whose episode just ended,
    /// the first observation of its next episode.
    pub obs: Vec<f32>,
    /// Rewards, one per copy.
    pub rewards: Vec<f32>,
    /// Termination flags, one per copy.
    pub terminated: Vec<bool>,
    /// Truncation flags, one per copy.
    pub truncated: Vec<bool>,
    /// For each copy whose episode just ended, its true final observation (needed to bootstrap
    /// the value at a time limit).
    pub final_obs: Vec<Option<Observation>>,
    /// Episodes that ended in this step.
    pub episodes: Vec<EpisodeSummary>,
}

/// The episode seeds of one copy: episode `j` uses `first + j·stride` (wrapping).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeedStream {
    /// Seed of the copy's first episode.
    pub first: u64,
    /// Distance between the seeds of consecutive episodes.
    pub stride: u64,
}

/// What builds the copies of a [`VecEnv`]: an env's config ([`super::WalkerConfig`],
/// [`super::LanderConfig`]) or a registry entry ([`super::EnvConfig`]).
pub trait MakeEnv {
    /// `n` fresh copies.
    fn copies(&self, n: usize) -> Box<dyn EnvCopies>;
}

/// N copies of one env, stepped together ([`Env::step_copies`]).
pub trait EnvCopies: Send {
    /// Values per observation.
    fn obs_dim(&self) -> usize;
    /// Values per action.
    fn act_dim(&self) -> usize;
    /// Number of copies.
    fn len(&self) -> usize;
    /// Whether there are no copies.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Resets copy `k` with `seed`.
    fn reset(&mut self, k: usize, seed: u64) -> Observation;
    /// Sets every copy's training variation ([`Env::set_variation`]).
    fn set_variation(&mut self, variation: &Variation);
    /// Steps every copy with its slice of `actions`; nothing moves unless all are valid.
    fn step(&mut self, actions: &[f32]) -> Result<Vec<Step>, EnvError>;
    /// Steps the copies marked `active` with their slices of `actions` (one slice per copy,
    /// inactive ones ignored) and leaves the others; `None` for an inactive copy. Nothing
    /// moves unless every action is valid. The results are those of stepping each active
    /// copy.
    fn step_some(
        &mut self,
        actions: &[f32],
        active: &[bool],
    ) -> Result<Vec<Option<Step>>, EnvError>;
    /// Copy `k`'s steps in its episode, its outcome and its main body's x (read after an
    /// episode's last step).
    fn end_of(&self, k: usize) -> (u32, Outcome, f32);
}

impl<E: Env + Send + 'static> EnvCopies for Vec<E> {
    fn obs_dim(&self) -> usize {
        self.first().map_or(0, |e| e.obs_dim())
    }
    fn act_dim(&self) -> usize {
        self.first().map_or(0, |e| e.act_dim())
    }
    fn len(&self) -> usize {
        self.as_slice().len()
    }
    fn reset(&mut self, k: usize, seed: u64) -> Observation {
        self[k].reset(seed)
    }
    fn set_variation(&mut self, variation: &Variation) {
        self.iter_mut().for_each(|e| e.set_variation(variation));
    }
    fn step(&mut self, actions: &[f32]) -> Result<Vec<Step>, EnvError> {
        E::step_copies(self, actions)
    }
    fn step_some(
        &mut self,
        actions: &[f32],
        active: &[bool],
    ) -> Result<Vec<Option<Step>>, EnvError> {
        if active.len() == self.len() && active.iter().all(|&a| a) {
            return Ok(E::step_copies(self, actions)?
                .into_iter()
                .map(Some)
                .collect());
        }
        let width = EnvCopies::act_dim(self);
        validate_action(actions, self.len() * width)?;
        if self.iter().zip(active).any(|(e, &on)| on && e.is_done()) {
            return Err(EnvError::EpisodeOver);
        }
        self.iter_mut()
            .zip(actions.chunks_exact(width.max(1)))
            .zip(active.iter().chain(std::iter::repeat(&false)))
            .map(|((env, action), &on)| on.then(|| env.step(action)).transpose())
            .collect()
    }
    fn end_of(&self, k: usize) -> (u32, Outcome, f32) {
        let e = &self[k];
        (e.steps(), e.outcome(), e.body_x())
    }
}

/// N copies of one env. With [`VecEnv::new`], episode `j` of copy `k` uses seed
/// `base_seed + j·N + k`, so no two episodes of one `VecEnv` share a seed and the whole run is
/// a function of `base_seed`; [`VecEnv::with_seeds`] gives each copy its own stream instead.
pub struct VecEnv {
    envs: Box<dyn EnvCopies>,
    obs_dim: usize,
    streams: Vec<SeedStream>,
    episodes_started: Vec<u64>,
    seeds: Vec<u64>,
    returns: Vec<f64>,
    obs: Vec<f32>,
}

impl VecEnv {
    /// Creates `num_envs` copies and resets each with its first seed.
    pub fn new(env: impl MakeEnv, num_envs: usize, base_seed: u64) -> VecEnv {
        let streams = (0..num_envs as u64)
            .map(|k| SeedStream {
                first: base_seed.wrapping_add(k),
                stride: num_envs as u64,
            })
            .collect();
        Self::with_seeds(env, streams)
    }

    /// Creates one copy per seed stream (copy `k`'s episode `j` uses
    /// `streams[k].first + j·streams[k].stride`) and resets each with its first seed. A copy's
    /// episodes then depend only on its own stream, not on how many copies share the
    /// `VecEnv` (what reproducible mode's env slots need).
    pub fn with_seeds(env: impl MakeEnv, streams: Vec<SeedStream>) -> VecEnv {
        let num_envs = streams.len();
        let envs = env.copies(num_envs);
        let obs_dim = envs.obs_dim();
        let mut vec = VecEnv {
            envs,
            obs_dim,
            streams,
            episodes_started: vec![0; num_envs],
            seeds: vec![0; num_envs],
            returns: vec![0.0; num_envs],
            obs: vec![0.0; num_envs * obs_dim],
        };
        for k in 0..num_envs {
            vec.reset_copy(k);
        }
        vec
    }

    /// Number of copies.
    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Values per observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Values per action.
    pub fn act_dim(&self) -> usize {
        self.envs.act_dim()
    }

    /// Current observations, `num_envs × obs_dim`.
    pub fn observations(&self) -> &[f32] {
        &self.obs
    }

    /// Sets the training variation ([`Env::set_variation`]) of every copy's episodes from
    /// its next reset on; the episodes under way keep theirs.
    pub fn set_variation(&mut self, variation: &Variation) {
        self.envs.set_variation(variation);
    }

    fn reset_copy(&mut self, k: usize) {
        let stream = self.streams[k];
        let seed = stream
            .first
            .wrapping_add(self.episodes_started[k].wrapping_mul(stream.stride));
        self.episodes_started[k] += 1;
        self.seeds[k] = seed;
        self.returns[k] = 0.0;
        let obs = self.envs.reset(k, seed);
        let d = self.obs_dim;
        self.obs[k * d..(k + 1) * d].copy_from_slice(&obs);
    }

    /// Steps every copy with its slice of `actions` (`num_envs × act_dim`). Invalid actions
    /// are refused before any copy moves.
    pub fn step(&mut self, actions: &[f32]) -> Result<VecStep, EnvError> {
        let steps = self.envs.step(actions)?;
        Ok(self.record(steps.into_iter().map(Some)))
    }

    /// Steps the copies marked `active` (one flag per copy) with their slices of `actions`
    /// (`num_envs × act_dim`) and leaves the others as they are: an inactive copy has reward
    /// 0, no flags and no final observation in the result. Invalid actions are refused before
    /// any copy moves.
    pub fn step_some(&mut self, actions: &[f32], active: &[bool]) -> Result<VecStep, EnvError> {
        let steps = self.envs.step_some(actions, active)?;
        Ok(self.record(steps))
    }

    /// Books one step of the copies, in copy order (`None`: the copy did not move): returns,
    /// episode records, auto-resets and the result.
    fn record(&mut self, steps: impl IntoIterator<Item = Option<Step>>) -> VecStep {
        let n = self.envs.len();
        let d = self.obs_dim;
        let mut out = VecStep {
            obs: Vec::new(),
            rewards: Vec::with_capacity(n),
            terminated: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
            final_obs: vec![None; n],
            episodes: Vec::new(),
        };
        for (k, step) in steps.into_iter().enumerate() {
            let Some(step) = step else {
                out.rewards.push(0.0);
                out.terminated.push(false);
                out.truncated.push(false);
                continue;
            };
            self.returns[k] += f64::from(step.reward);
            out.rewards.push(step.reward);
            out.terminated.push(step.terminated);
            out.truncated.push(step.truncated);
            self.obs[k * d..(k + 1) * d].copy_from_slice(&step.obs);
            if step.terminated || step.truncated {
                let (length, outcome, final_x) = self.envs.end_of(k);
                out.episodes.push(EpisodeSummary {
                    env: k,
                    seed: self.seeds[k],
                    episode_return: self.returns[k],
                    length,
                    outcome,
                    final_x,
                });
                out.final_obs[k] = Some(step.obs);
                self.reset_copy(k);
            }
        }
        out.obs = self.obs.clone();
        out
    }
}

#[cfg(test)]
mod tests {
    use super::super::constants::OBS_DIM;
    use super::super::walker::{BipedalWalker, WalkerConfig};
    use super::*;

    #[test]
    fn episodes_end_with_a_record_and_the_copy_resets() {
        let config = WalkerConfig {
            max_episode_steps: Some(30),
            ..WalkerConfig::normal()
        };
        let mut envs = VecEnv::new(config, 3, 100);
        let mut records = Vec::new();
        for t in 0..65 {
            // Copy 0 stands still (truncated at 30 steps); copies 1 and 2 push hard.
            let actions = [
                0.0, 0.0, 0.0, 0.0, 1.0, -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0,
            ];
            let step = envs.step(&actions).expect("valid actions");
            for k in 0..3 {
                let ended = step.terminated[k] || step.truncated[k];
                assert_eq!(step.final_obs[k].is_some(), ended);
                if ended {
                    // The observation to act on is the next episode's first one.
                    let ended_seed = step
                        .episodes
                        .iter()
                        .find(|r| r.env == k)
                        .expect("a record")
                        .seed;
                    let reset = BipedalWalker::new(config).reset(ended_seed + 3);
                    assert_eq!(&step.obs[k * OBS_DIM..(k + 1) * OBS_DIM], &reset[..]);
                }
            }
            for r in &step.episodes {
                assert!(r.length <= 30, "step {t}: {r:?}");
            }
            records.extend(step.episodes);
        }
        let first = records.iter().find(|r| r.env == 0).expect("copy 0 ended");
        assert_eq!(
            (first.outcome, first.length, first.seed),
            (Outcome::TimeLimit, 30, 100)
        );
        let second = records
            .iter()
            .filter(|r| r.env == 0)
            .nth(1)
            .expect("copy 0 ended twice");
        assert_eq!(second.seed, 103, "episode 1 of copy 0 uses base + 1·N + 0");
        assert!(records.iter().any(|r| r.env == 2 && r.seed == 102));
    }

    #[test]
    fn a_copy_with_its_own_seed_stream_runs_alike_in_any_vec_env() {
        let config = WalkerConfig {
            max_episode_steps: Some(20),
            ..WalkerConfig::normal()
        };
        let stream = |s: u64| SeedStream {
            first: 500 + s,
            stride: 6,
        };
        // Copy "slot 4" alone, and next to slot 1 in a two-copy VecEnv.
        let mut alone = VecEnv::with_seeds(config, vec![stream(4)]);
        let mut pair = VecEnv::with_seeds(config, vec![stream(1), stream(4)]);
        assert_eq!(alone.observations(), &pair.observations()[OBS_DIM..]);
        let mut seeds = Vec::new();
        for _ in 0..45 {
            let a = alone.step(&[0.3, -0.2, 0.1, 0.0]).expect("valid");
            let p = pair
                .step(&[0.0, 0.0, 0.0, 0.0, 0.3, -0.2, 0.1, 0.0])
                .expect("valid");
            assert_eq!(a.obs, p.obs[OBS_DIM..]);
            assert_eq!(
                (a.rewards[0], a.truncated[0]),
                (p.rewards[1], p.truncated[1])
            );
            seeds.extend(a.episodes.iter().map(|r| r.seed));
        }
        assert_eq!(seeds[..2], [504, 510], "episode j uses first + j·stride");
        // VecEnv::new is the special case first = base + k, stride = N.
        let streams = (0..3)
            .map(|k| SeedStream {
                first: 100 + k,
                stride: 3,
            })
            .collect();
        let (a, b) = (
            VecEnv::new(config, 3, 100),
            VecEnv::with_seeds(config, streams),
        );
        assert_eq!(a.observations(), b.observations());
    }

    #[test]
    fn a_record_holds_the_sum_of_the_episode_rewards() {
        let mut envs = VecEnv::new(WalkerConfig::normal(), 1, 7);
        let mut total = 0.0f64;
        loop {
            let step = envs.step(&[0.0; 4]).expect("valid");
            total += f64::from(step.rewards[0]);
            if let Some(record) = step.episodes.first() {
                assert_eq!(record.outcome, Outcome::Fell);
                assert!((record.episode_return - total).abs() < 1e-9);
                assert!(record.final_x < FINISH_X && record.final_x > 0.0);
                break;
            }
        }
    }

    #[test]
    fn invalid_actions_leave_every_copy_unchanged() {
        let mut envs = VecEnv::new(WalkerConfig::normal(), 2, 0);
        let before = envs.observations().to_vec();
        let mut actions = [0.5; 8];
        actions[6] = f32::NAN;
        assert!(matches!(
            envs.step(&actions),
            Err(EnvError::NonFiniteAction { index: 6, .. })
        ));
        assert!(matches!(
            envs.step(&[0.0; 7]),
            Err(EnvError::WrongActionLength {
                got: 7,
                expected: 8
            })
        ));
        assert_eq!(envs.observations(), &before[..]);
        // Had a copy moved, the same valid step would now differ from a fresh VecEnv's.
        let fresh = VecEnv::new(WalkerConfig::normal(), 2, 0)
            .step(&[0.5; 8])
            .expect("valid");
        assert_eq!(envs.step(&[0.5; 8]).expect("valid"), fresh);
    }
}
