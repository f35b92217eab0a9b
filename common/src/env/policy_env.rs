//! How a policy meets its env: [`ObsStack`], the last `k` observations a policy decided on,
//! and [`PolicyEnv`], a [`VecEnv`] whose copies are seen through a stack and stepped with each
//! decision repeated for `r` env frames. The stack and repeat are a policy's
//! ([`crate::policy::PolicySpec::obs_stack`], [`crate::policy::PolicySpec::action_repeat`]);
//! with both 1 a [`PolicyEnv`] steps exactly as its [`VecEnv`] does.

use super::EnvError;
use super::vec_env::{EpisodeSummary, VecEnv};

/// The policy inputs of `copies` env copies: each the last `k` observations of `obs_dim`
/// values, oldest first, concatenated (`k × obs_dim` values per copy). A copy whose episode
/// starts is filled with `k` copies of its first observation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObsStack {
    k: usize,
    obs_dim: usize,
    values: Vec<f32>,
}

impl ObsStack {
    /// Stacks of `k` observations of `obs_dim` values for `copies` copies, all zero until
    /// [`ObsStack::reset`].
    pub fn new(copies: usize, k: usize, obs_dim: usize) -> Self {
        Self {
            k,
            obs_dim,
            values: vec![0.0; copies * k * obs_dim],
        }
    }

    /// Values per copy: `k × obs_dim`.
    pub fn width(&self) -> usize {
        self.k * self.obs_dim
    }

    /// Every copy's input, `copies × k × obs_dim`.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// Copy `copy`'s input.
    pub fn get(&self, copy: usize) -> &[f32] {
        let w = self.width();
        &self.values[copy * w..(copy + 1) * w]
    }

    /// Starts copy `copy`'s episode: every slot holds `first`.
    pub fn reset(&mut self, copy: usize, first: &[f32]) {
        let (w, d) = (self.width(), self.obs_dim);
        for slot in self.values[copy * w..(copy + 1) * w].chunks_exact_mut(d) {
            slot.copy_from_slice(first);
        }
    }

    /// Drops copy `copy`'s oldest observation and appends `obs` as its newest.
    pub fn push(&mut self, copy: usize, obs: &[f32]) {
        let (w, d) = (self.width(), self.obs_dim);
        let row = &mut self.values[copy * w..(copy + 1) * w];
        row.copy_within(d.., 0);
        row[w - d..].copy_from_slice(obs);
    }

    /// What copy `copy`'s input would be after [`ObsStack::push`] of `obs`, leaving the stack
    /// as it is.
    pub fn pushed(&self, copy: usize, obs: &[f32]) -> Vec<f32> {
        let d = self.obs_dim;
        let mut out = Vec::with_capacity(self.width());
        out.extend_from_slice(&self.get(copy)[d..]);
        out.extend_from_slice(obs);
        out
    }
}

/// One decision of every copy of a [`PolicyEnv`].
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyStep {
    /// Per copy, the sum of the rewards of the decision's frames.
    pub rewards: Vec<f32>,
    /// Per copy, whether its episode ended by itself in the decision's last frame.
    pub terminated: Vec<bool>,
    /// Per copy, whether its episode hit the time limit in the decision's last frame.
    pub truncated: Vec<bool>,
    /// For each copy whose episode ended, the input its final observation makes (the stack
    /// with that observation pushed), `k × obs_dim` values; needed to bootstrap the value at
    /// a time limit.
    pub final_obs: Vec<Option<Vec<f32>>>,
    /// Episodes that ended in the decision, with the env's own per-frame returns and frame
    /// counts.
    pub episodes: Vec<EpisodeSummary>,
    /// Env frames stepped, summed over the copies: between `copies` and `copies × r`.
    pub frames: u64,
}

/// A [`VecEnv`] as a policy with an observation stack of `k` and an action repeat of `r` sees
/// it: [`PolicyEnv::observations`] are the copies' stacks, and [`PolicyEnv::step`] applies
/// each copy's action for `r` frames, stopping a copy early at the end of its episode (the
/// copy then resets and waits for the next decision).
pub struct PolicyEnv {
    env: VecEnv,
    stack: ObsStack,
    repeat: usize,
}

impl PolicyEnv {
    /// Wraps `env`, filling each copy's stack with its current observation (the first of its
    /// episode when `env` is fresh). `k` and `r` are at least 1.
    pub fn new(env: VecEnv, k: usize, r: usize) -> Self {
        let mut wrapped = Self {
            stack: ObsStack::new(0, 1, 0),
            env,
            repeat: 1,
        };
        wrapped.restack(k, r);
        wrapped
    }

    /// Changes the stack to `k` and the repeat to `r` (each at least 1), filling each copy's
    /// stack with its current observation, as [`PolicyEnv::new`] does.
    pub fn restack(&mut self, k: usize, r: usize) {
        let (n, d) = (self.env.num_envs(), self.env.obs_dim());
        self.stack = ObsStack::new(n, k.max(1), d);
        for c in 0..n {
            self.stack
                .reset(c, &self.env.observations()[c * d..(c + 1) * d]);
        }
        self.repeat = r.max(1);
    }

    /// Sets the wrapped env's training variation ([`VecEnv::set_variation`]).
    pub fn set_variation(&mut self, variation: &super::Variation) {
        self.env.set_variation(variation);
    }

    /// The wrapped env.
    pub fn vec_env(&self) -> &VecEnv {
        &self.env
    }

    /// The wrapped env, its stacks dropped.
    pub fn into_inner(self) -> VecEnv {
        self.env
    }

    /// Number of copies.
    pub fn num_envs(&self) -> usize {
        self.env.num_envs()
    }

    /// Values per policy input: `k ×` the env's observation width.
    pub fn input_dim(&self) -> usize {
        self.stack.width()
    }

    /// Observations stacked per input.
    pub fn obs_stack(&self) -> usize {
        self.stack.k
    }

    /// Env frames per decision.
    pub fn action_repeat(&self) -> usize {
        self.repeat
    }

    /// Current inputs, `num_envs × k × obs_dim`.
    pub fn observations(&self) -> &[f32] {
        self.stack.values()
    }

    /// Applies each copy's slice of `actions` for up to `r` frames. Invalid actions are
    /// refused before any copy moves.
    pub fn step(&mut self, actions: &[f32]) -> Result<PolicyStep, EnvError> {
        let n = self.env.num_envs();
        let d = self.env.obs_dim();
        let mut out = PolicyStep {
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            final_obs: vec![None; n],
            episodes: Vec::new(),
            frames: 0,
        };
        let mut active = vec![true; n];
        for frame in 0..self.repeat {
            let step = if frame == 0 {
                self.env.step(actions)?
            } else {
                self.env.step_some(actions, &active)?
            };
            for (k, on) in active.iter_mut().enumerate() {
                if !*on {
                    continue;
                }
                out.frames += 1;
                // The first frame's reward as it is (so a repeat of 1 is the env's reward
                // bit for bit), later ones added.
                out.rewards[k] = if frame == 0 {
                    step.rewards[k]
                } else {
                    out.rewards[k] + step.rewards[k]
                };
                if let Some(last) = &step.final_obs[k] {
                    out.terminated[k] = step.terminated[k];
                    out.truncated[k] = step.truncated[k];
                    out.final_obs[k] = Some(self.stack.pushed(k, last));
                    self.stack.reset(k, &step.obs[k * d..(k + 1) * d]);
                    *on = false;
                } else if frame + 1 == self.repeat {
                    self.stack.push(k, &step.obs[k * d..(k + 1) * d]);
                }
            }
            out.episodes.extend(step.episodes);
            if !active.contains(&true) {
                break;
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::super::walker::WalkerConfig;
    use super::super::{
        BipedalWalker, Env, EnvCopies, MakeEnv, OBS_DIM, Observation, Outcome, SeedStream, Step,
    };
    use super::*;

    #[test]
    fn the_stack_keeps_the_last_k_oldest_first_and_fills_at_a_reset() {
        let mut s = ObsStack::new(2, 3, 2);
        s.reset(1, &[1.0, 1.5]);
        assert_eq!(s.get(1), [1.0, 1.5, 1.0, 1.5, 1.0, 1.5]);
        assert_eq!(s.get(0), [0.0; 6], "copy 0 untouched");
        s.push(1, &[2.0, 2.5]);
        s.push(1, &[3.0, 3.5]);
        assert_eq!(s.get(1), [1.0, 1.5, 2.0, 2.5, 3.0, 3.5]);
        assert_eq!(s.pushed(1, &[4.0, 4.5]), [2.0, 2.5, 3.0, 3.5, 4.0, 4.5]);
        assert_eq!(s.get(1), [1.0, 1.5, 2.0, 2.5, 3.0, 3.5], "pushed leaves it");
        s.push(1, &[4.0, 4.5]);
        assert_eq!(s.get(1), [2.0, 2.5, 3.0, 3.5, 4.0, 4.5], "oldest dropped");
        s.reset(1, &[9.0, 9.5]);
        assert_eq!(s.get(1), [9.0, 9.5, 9.0, 9.5, 9.0, 9.5]);
    }

    fn walker(limit: u32) -> WalkerConfig {
        WalkerConfig {
            max_episode_steps: Some(limit),
            ..WalkerConfig::normal()
        }
    }

    /// A stack of 2 and a repeat of 3 on one copy, against the env stepped frame by frame:
    /// inputs are the observations at decision points, rewards are summed over the frames,
    /// the time limit cuts a decision short, and the episode record is the env's own.
    #[test]
    fn stack_and_repeat_match_the_env_stepped_by_hand() {
        let action = [0.4, -0.3, 0.2, 0.1];
        let mut wrapped = PolicyEnv::new(VecEnv::new(walker(7), 1, 11), 2, 3);
        assert_eq!(wrapped.input_dim(), 2 * OBS_DIM);
        let mut env = BipedalWalker::new(walker(7));
        let first = env.reset(11).to_vec();
        assert_eq!(
            wrapped.observations(),
            [first.clone(), first.clone()].concat()
        );
        // Decision 1: frames 1-3.
        let mut reward = 0.0f32;
        let mut obs = Vec::new();
        let mut total = 0.0f64;
        for _ in 0..3 {
            let s = env.step(&action).expect("valid");
            reward += s.reward;
            total += f64::from(s.reward);
            obs = s.obs.to_vec();
        }
        let d1 = wrapped.step(&action).expect("valid");
        assert_eq!(d1.frames, 3);
        assert!((d1.rewards[0] - reward).abs() < 1e-6, "{d1:?} vs {reward}");
        assert!(!d1.terminated[0] && !d1.truncated[0] && d1.episodes.is_empty());
        assert_eq!(
            wrapped.observations(),
            [first.clone(), obs.clone()].concat()
        );
        // Decision 2: frames 4-6; decision 3: frame 7 only, the time limit.
        let prev = obs.clone();
        for _ in 0..3 {
            let s = env.step(&action).expect("valid");
            total += f64::from(s.reward);
            obs = s.obs.to_vec();
        }
        wrapped.step(&action).expect("valid");
        assert_eq!(wrapped.observations(), [prev, obs.clone()].concat());
        let last = env.step(&action).expect("valid");
        total += f64::from(last.reward);
        assert!(last.truncated);
        let d3 = wrapped.step(&action).expect("valid");
        assert_eq!(d3.frames, 1, "stops at the episode's end");
        assert!(d3.truncated[0]);
        assert_eq!(d3.rewards[0], last.reward);
        assert_eq!(
            d3.final_obs[0].as_deref(),
            Some(&[obs, last.obs.to_vec()].concat()[..])
        );
        let record = d3.episodes[0];
        assert_eq!((record.length, record.seed), (7, 11));
        assert!((record.episode_return - total).abs() < 1e-9);
        // The next episode (seed 12) starts with a filled stack.
        let next = BipedalWalker::new(walker(7)).reset(12).to_vec();
        assert_eq!(wrapped.observations(), [next.clone(), next].concat());
    }

    /// An env whose episode of seed `s` lasts `s` frames: observation `[frame, seed]`,
    /// reward the frame's number plus the action.
    struct Count {
        seed: u64,
        t: u32,
    }

    impl Env for Count {
        fn obs_dim(&self) -> usize {
            2
        }
        fn act_dim(&self) -> usize {
            1
        }
        fn reset(&mut self, seed: u64) -> Observation {
            (self.seed, self.t) = (seed, 0);
            Observation::new(&[0.0, seed as f32])
        }
        fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
            super::super::validate_action(action, 1)?;
            if self.is_done() {
                return Err(EnvError::EpisodeOver);
            }
            self.t += 1;
            Ok(Step {
                obs: Observation::new(&[self.t as f32, self.seed as f32]),
                reward: self.t as f32 + action[0],
                terminated: false,
                truncated: self.is_done(),
            })
        }
        fn steps(&self) -> u32 {
            self.t
        }
        fn is_done(&self) -> bool {
            u64::from(self.t) >= self.seed
        }
        fn body_x(&self) -> f32 {
            0.0
        }
        fn outcome(&self) -> Outcome {
            Outcome::TimeLimit
        }
    }

    struct Counts;

    impl MakeEnv for Counts {
        fn copies(&self, n: usize) -> Box<dyn EnvCopies> {
            Box::new((0..n).map(|_| Count { seed: 0, t: 0 }).collect::<Vec<_>>())
        }
    }

    /// Two copies whose episodes last 4 and 7 frames, a stack of 2 and a repeat of 3: the copy
    /// that ends mid-decision stops there and restarts with a filled stack while the other
    /// runs the decision's every frame; rewards sum the frames, frames count each copy's own.
    #[test]
    fn a_copy_that_ends_early_stops_while_the_other_goes_on() {
        let streams = [4, 7]
            .map(|first| SeedStream { first, stride: 100 })
            .to_vec();
        let mut env = PolicyEnv::new(VecEnv::with_seeds(Counts, streams), 2, 3);
        assert_eq!(env.observations(), [0., 4., 0., 4., 0., 7., 0., 7.]);
        let d1 = env.step(&[0.5, 0.0]).expect("valid");
        assert_eq!(d1.frames, 6);
        assert_eq!(d1.rewards, [1.5 + 2.5 + 3.5, 6.0]);
        assert_eq!(env.observations(), [0., 4., 3., 4., 0., 7., 3., 7.]);
        let d2 = env.step(&[0.0, 0.0]).expect("valid");
        assert_eq!(d2.frames, 1 + 3, "copy 0 stops after frame 4");
        assert_eq!(d2.rewards, [4.0, 4.0 + 5.0 + 6.0]);
        assert_eq!(
            (d2.truncated.clone(), d2.terminated.clone()),
            (vec![true, false], vec![false; 2])
        );
        assert_eq!(d2.final_obs, [Some(vec![3., 4., 4., 4.]), None]);
        assert_eq!(d2.episodes.len(), 1);
        assert_eq!(
            (d2.episodes[0].length, d2.episodes[0].episode_return),
            (4, 1.5 + 2.5 + 3.5 + 4.0)
        );
        // Copy 0's next episode (seed 104) starts with copies of its first observation.
        assert_eq!(env.observations(), [0., 104., 0., 104., 3., 7., 6., 7.]);
        let d3 = env.step(&[0.0, 0.0]).expect("valid");
        assert_eq!(d3.frames, 3 + 1);
        assert_eq!(d3.final_obs[1], Some(vec![6., 7., 7., 7.]));
        assert_eq!((d3.episodes[0].env, d3.episodes[0].length), (1, 7));
    }

    #[test]
    fn one_and_one_steps_as_the_vec_env_does() {
        let mut plain = VecEnv::new(walker(30), 3, 100);
        let mut wrapped = PolicyEnv::new(VecEnv::new(walker(30), 3, 100), 1, 1);
        for t in 0..70 {
            let a: Vec<f32> = (0..12)
                .map(|i| ((t * 12 + i) as f32 * 0.37).sin())
                .collect();
            let p = plain.step(&a).expect("valid");
            let w = wrapped.step(&a).expect("valid");
            assert_eq!(w.rewards, p.rewards);
            assert_eq!((&w.terminated, &w.truncated), (&p.terminated, &p.truncated));
            assert_eq!(w.episodes, p.episodes);
            assert_eq!(w.frames, 3);
            assert_eq!(wrapped.observations(), &p.obs[..]);
            let finals: Vec<Option<Vec<f32>>> =
                p.final_obs.iter().map(|o| o.map(|o| o.to_vec())).collect();
            assert_eq!(w.final_obs, finals);
        }
    }
}
