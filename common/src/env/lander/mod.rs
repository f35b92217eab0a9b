//! Gymnasium's LunarLanderContinuous-v3, stepped as Box2D 2.3 steps it
//! (docs/lunar-lander.md describes what is reproduced and how closely).
//!
//! Layout:
//! - [`constants`]: every constant of the original.
//! - [`moon`]: the seeded terrain with its helipad.
//! - [`scene`]: the world: edges, lander, legs, engines, contact flags.
//! - [`reference`]: Gymnasium's recorded lander data and its replay.
//! - [`LunarLander`]: observation, reward, termination, time limit.

pub mod constants;
pub mod moon;
pub mod reference;
pub mod scene;

use constants::*;
use moon::Moon;
use scene::{EnginePower, LanderScene};

use super::np_random::NpRandom;
use super::vec_env::Outcome;
use super::{Env, EnvError, Observation, Step, validate_action};

/// Settings of a [`LunarLander`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LanderConfig {
    /// Steps after which an episode is truncated; `None`: Gymnasium's 1000.
    pub max_episode_steps: Option<u32>,
}

impl LanderConfig {
    /// LunarLanderContinuous-v3 (wind and turbulence off, as Gymnasium's default).
    pub fn continuous() -> LanderConfig {
        LanderConfig {
            max_episode_steps: None,
        }
    }

    /// The episode length in steps.
    pub fn time_limit(&self) -> u32 {
        self.max_episode_steps.unwrap_or(MAX_EPISODE_STEPS)
    }
}

impl Default for LanderConfig {
    fn default() -> Self {
        LanderConfig::continuous()
    }
}

/// One LunarLanderContinuous env. Every episode is a pure function of its seed: the world,
/// terrain and generator are rebuilt at each reset, as Gymnasium rebuilds its world.
#[derive(Debug, Clone)]
pub struct LunarLander {
    config: LanderConfig,
    rng: NpRandom,
    moon: Moon,
    scene: LanderScene,
    steps: u32,
    prev_shaping: Option<f64>,
    /// The observation in the original's double precision (shaping reads these).
    state: [f64; OBS_DIM],
    obs: Observation,
    done: bool,
    outcome: Option<Outcome>,
}

impl LunarLander {
    /// Creates an env, already reset with seed 0.
    pub fn new(config: LanderConfig) -> LunarLander {
        let mut rng = NpRandom::from_seed(0);
        let moon = Moon::generate(&mut rng);
        let scene = LanderScene::new(&moon, (0.0, 0.0));
        let mut env = LunarLander {
            config,
            rng,
            moon,
            scene,
            steps: 0,
            prev_shaping: None,
            state: [0.0; OBS_DIM],
            obs: Observation::new(&[0.0; OBS_DIM]),
            done: false,
            outcome: None,
        };
        env.reset(0);
        env
    }

    /// The configuration.
    pub fn config(&self) -> &LanderConfig {
        &self.config
    }

    /// The current episode's terrain.
    pub fn moon(&self) -> &Moon {
        &self.moon
    }

    /// The physics scene, for inspection.
    pub fn scene(&self) -> &LanderScene {
        &self.scene
    }

    /// The latest observation.
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// One step of the original's `step`: engines (drawing the dispersion), physics,
    /// observation, reward; returns the reward and whether the episode terminated.
    fn advance(&mut self, action: [f64; 2]) -> (f64, bool) {
        let dispersion = [
            self.rng.uniform(-1.0, 1.0) / SCALE,
            self.rng.uniform(-1.0, 1.0) / SCALE,
        ];
        let power: EnginePower = self.scene.fire_engines(action, dispersion);
        self.scene.step();
        self.observe();
        let s = &self.state;
        let shaping = -100.0 * (s[0] * s[0] + s[1] * s[1]).sqrt()
            - 100.0 * (s[2] * s[2] + s[3] * s[3]).sqrt()
            - 100.0 * s[4].abs()
            + 10.0 * s[6]
            + 10.0 * s[7];
        let mut reward = self.prev_shaping.map_or(0.0, |prev| shaping - prev);
        self.prev_shaping = Some(shaping);
        reward -= power.main * MAIN_ENGINE_COST;
        reward -= power.side * SIDE_ENGINE_COST;
        self.outcome = None;
        let mut terminated = false;
        if self.scene.lander_contact() || s[0].abs() >= 1.0 {
            terminated = true;
            reward = f64::from(CRASH_REWARD);
            self.outcome = Some(Outcome::Fell);
        }
        if !self.scene.is_awake() {
            terminated = true;
            reward = f64::from(REST_REWARD);
            self.outcome = Some(Outcome::Finished);
        }
        (reward, terminated)
    }

    /// The observation from the lander's state, in double precision as the original
    /// computes it, then rounded to `f32`.
    fn observe(&mut self) {
        let lander = self.scene.lander();
        let contact = self.scene.leg_contact();
        let (x, y) = (f64::from(lander.position.0), f64::from(lander.position.1));
        let (vx, vy) = (f64::from(lander.linvel.0), f64::from(lander.linvel.1));
        let flag = |c: bool| if c { 1.0 } else { 0.0 };
        self.state = [
            (x - VIEWPORT_W / SCALE / 2.0) / (VIEWPORT_W / SCALE / 2.0),
            (y - (self.moon.helipad_y + LEG_DOWN / SCALE)) / (VIEWPORT_H / SCALE / 2.0),
            vx * (VIEWPORT_W / SCALE / 2.0) / FPS,
            vy * (VIEWPORT_H / SCALE / 2.0) / FPS,
            f64::from(lander.angle),
            20.0 * f64::from(lander.angvel) / FPS,
            flag(contact[0]),
            flag(contact[1]),
        ];
        self.obs = Observation::new(&self.state.map(|s| s as f32));
    }
}

impl Env for LunarLander {
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }

    fn act_dim(&self) -> usize {
        ACT_DIM
    }

    fn reset(&mut self, seed: u64) -> Observation {
        // Gymnasium's generator for the seed, drawn in its order: the terrain heights, the
        // initial force, then two dispersion draws per step (the reset step's included).
        self.rng = NpRandom::from_seed(seed);
        self.moon = Moon::generate(&mut self.rng);
        let force = (
            self.rng.uniform(-INITIAL_RANDOM, INITIAL_RANDOM),
            self.rng.uniform(-INITIAL_RANDOM, INITIAL_RANDOM),
        );
        self.scene = LanderScene::new(&self.moon, force);
        self.prev_shaping = None;
        self.advance([0.0, 0.0]);
        self.steps = 0;
        self.done = false;
        self.outcome = None;
        self.obs
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        validate_action(action, ACT_DIM)?;
        if self.done {
            return Err(EnvError::EpisodeOver);
        }
        let clipped = [0, 1].map(|k| f64::from(action[k]).clamp(-1.0, 1.0));
        let (reward, terminated) = self.advance(clipped);
        self.steps += 1;
        let truncated = self.steps >= self.config.time_limit();
        self.done = terminated || truncated;
        Ok(Step {
            obs: self.obs,
            reward: reward as f32,
            terminated,
            truncated,
        })
    }

    fn steps(&self) -> u32 {
        self.steps
    }

    fn is_done(&self) -> bool {
        self.done
    }

    fn body_x(&self) -> f32 {
        self.scene.lander().position.0
    }

    /// A landing (coming to rest) is [`Outcome::Finished`], a crash or leaving the screen
    /// [`Outcome::Fell`].
    fn outcome(&self) -> Outcome {
        self.outcome.unwrap_or(Outcome::TimeLimit)
    }
}

impl super::vec_env::MakeEnv for LanderConfig {
    fn copies(&self, n: usize) -> Box<dyn super::vec_env::EnvCopies> {
        Box::new((0..n).map(|_| LunarLander::new(*self)).collect::<Vec<_>>())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(seed: u64, mut policy: impl FnMut(&Observation) -> [f32; 2]) -> (f64, u32, Outcome) {
        let mut env = LunarLander::new(LanderConfig::continuous());
        let mut obs = env.reset(seed);
        let mut total = 0.0;
        loop {
            let step = env.step(&policy(&obs)).expect("valid action");
            total += f64::from(step.reward);
            obs = step.obs;
            if step.terminated || step.truncated {
                return (total, env.steps(), env.outcome());
            }
        }
    }

    #[test]
    fn an_idle_lander_falls_and_crashes() {
        for seed in 0..5 {
            let (total, steps, outcome) = run(seed, |_| [0.0, 0.0]);
            assert_eq!(outcome, Outcome::Fell, "seed {seed}");
            assert!(
                steps < 200 && total < -100.0,
                "seed {seed}: {steps} steps, {total}"
            );
        }
    }

    #[test]
    fn the_main_engine_at_full_power_lifts_the_lander_off_the_screen() {
        // Thrust 13 · 4/30 ≈ 1.7 N·s per step against a weight-impulse of about 0.9.
        let mut env = LunarLander::new(LanderConfig::continuous());
        let start = env.reset(3)[1];
        for _ in 0..20 {
            env.step(&[1.0, 0.0]).expect("valid");
        }
        assert!(
            env.observation()[1] > start,
            "rose from {start}: {:?}",
            env.observation()
        );
        assert!(env.observation()[3] > 0.0, "climbing");
    }

    #[test]
    fn a_side_engine_turns_the_lander() {
        let mut env = LunarLander::new(LanderConfig::continuous());
        env.reset(1);
        let w0 = env.observation()[5];
        env.step(&[0.0, 1.0]).expect("valid");
        let right = env.observation()[5] - w0;
        env.reset(1);
        env.step(&[0.0, -1.0]).expect("valid");
        let left = env.observation()[5] - w0;
        assert!(right * left < 0.0, "opposite turns: {right} vs {left}");
        // |a| ≤ 0.5 leaves the side engines off.
        env.reset(1);
        env.step(&[0.0, 0.5]).expect("valid");
        let off = env.observation()[5] - w0;
        assert!(off.abs() < right.abs() / 10.0, "{off} vs {right}");
    }

    #[test]
    fn a_hovering_controller_lands_and_the_lander_comes_to_rest() {
        // A proportional-derivative controller: lean towards the pad and against the
        // drift, descend at a rate that shrinks with height, cut the side engines on touch.
        let controller = |s: &Observation| {
            let pd = |error: f32, rate: f32, kp: f32, kd: f32| kp * error - kd * rate;
            let lean = (0.5 * s[0] + s[2]).clamp(-0.4, 0.4);
            let mut turn = pd(lean - s[4], s[5], 10.0, 20.0);
            let mut lift = pd(0.55 * s[0].abs() - s[1], s[3], 10.0, 10.0);
            if s[6] > 0.0 || s[7] > 0.0 {
                turn = 0.0;
                lift = -10.0 * s[3];
            }
            [(lift - 1.0).clamp(-1.0, 1.0), (-turn).clamp(-1.0, 1.0)]
        };
        let landed = (0..10)
            .map(|seed| run(seed, controller))
            .filter(|&(total, _, outcome)| outcome == Outcome::Finished && total > 200.0)
            .count();
        assert!(landed >= 7, "{landed} of 10 landed");
    }

    #[test]
    fn reset_gives_the_same_episode_for_the_same_seed() {
        let mut a = LunarLander::new(LanderConfig::continuous());
        let mut b = LunarLander::new(LanderConfig::continuous());
        b.reset(99);
        for _ in 0..30 {
            b.step(&[0.7, -0.8]).expect("valid");
        }
        assert_eq!(a.reset(5), b.reset(5));
        for _ in 0..50 {
            assert_eq!(a.step(&[0.6, 0.9]), b.step(&[0.6, 0.9]));
        }
    }

    #[test]
    fn the_time_limit_truncates() {
        let mut env = LunarLander::new(LanderConfig {
            max_episode_steps: Some(5),
        });
        env.reset(2);
        for k in 1..=5 {
            let step = env.step(&[0.8, 0.0]).expect("valid");
            assert_eq!(step.truncated, k == 5);
        }
        assert_eq!(env.step(&[0.0, 0.0]), Err(EnvError::EpisodeOver));
    }
}
