//! [`BipedalWalker`]: one env copy. Builds the scene from a seeded terrain, turns the physics
//! state into the 24-value observation, and computes reward, termination and the time limit.

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;

use super::constants::{
    ACT_DIM, FALL_REWARD, FINISH_X, FPS, INITIAL_RANDOM, LIDAR_RAYS, MAX_STEPS_HARDCORE,
    MAX_STEPS_NORMAL, OBS_DIM, SCALE, SPEED_HIP, SPEED_KNEE, TORQUE_COST, VIEWPORT_H, VIEWPORT_W,
};
use super::lidar::{self, LidarRay};
use super::np_random::NpRandom;
use super::scene::{PhysicsSettings, Scene};
use super::terrain::Terrain;
use super::vec_env::Outcome;
use super::{Env, EnvError, Observation, PhysicsScales, Step, Variation, validate_action};

/// Configuration of one env copy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WalkerConfig {
    /// BipedalWalkerHardcore-v3 terrain (stumps, stairs, pits) instead of grass only.
    pub hardcore: bool,
    /// Time limit in steps; `None` uses the registered one (1600, or 2000 in hardcore).
    pub max_episode_steps: Option<u32>,
    /// Solver settings.
    pub physics: PhysicsSettings,
}

impl WalkerConfig {
    /// BipedalWalker-v3.
    pub fn normal() -> WalkerConfig {
        WalkerConfig {
            hardcore: false,
            max_episode_steps: None,
            physics: PhysicsSettings::default(),
        }
    }

    /// BipedalWalkerHardcore-v3.
    pub fn hardcore() -> WalkerConfig {
        WalkerConfig {
            hardcore: true,
            ..WalkerConfig::normal()
        }
    }

    /// The time limit in effect.
    pub fn time_limit(&self) -> u32 {
        self.max_episode_steps.unwrap_or(if self.hardcore {
            MAX_STEPS_HARDCORE
        } else {
            MAX_STEPS_NORMAL
        })
    }
}

impl Default for WalkerConfig {
    fn default() -> Self {
        WalkerConfig::normal()
    }
}

/// One BipedalWalker env. Every episode is a pure function of its seed: the world is rebuilt
/// at each reset, so a reused env and a fresh one give bit-identical episodes.
pub struct BipedalWalker {
    config: WalkerConfig,
    /// The training variation of the episodes reset from now on ([`Env::set_variation`]).
    variation: Variation,
    terrain: Terrain,
    scene: Scene,
    steps: u32,
    prev_shaping: f64,
    lidar: [LidarRay; LIDAR_RAYS],
    obs: Observation,
    done: bool,
    outcome: Outcome,
}

impl BipedalWalker {
    /// Creates an env, already reset with seed 0.
    pub fn new(config: WalkerConfig) -> BipedalWalker {
        let terrain = Terrain::generate(&mut NpRandom::from_seed(0), config.hardcore);
        let scene = Scene::reset(&terrain, 0.0, &config.physics, &PhysicsScales::default());
        let mut env = BipedalWalker {
            config,
            variation: Variation::default(),
            terrain,
            scene,
            steps: 0,
            prev_shaping: 0.0,
            lidar: [(1.0, (0.0, 0.0)); LIDAR_RAYS],
            obs: Observation::new(&[0.0; OBS_DIM]),
            done: false,
            outcome: Outcome::TimeLimit,
        };
        env.reset(0);
        env
    }

    /// The configuration.
    pub fn config(&self) -> &WalkerConfig {
        &self.config
    }

    /// The current episode's terrain (surface points, obstacle boxes, clouds).
    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }

    /// Hull body origin in metres.
    pub fn hull_position(&self) -> (f32, f32) {
        self.scene.hull().position
    }

    /// Steps taken in the current episode (the reset step not counted).
    pub fn steps(&self) -> u32 {
        self.steps
    }

    /// The latest observation.
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// Whether the current episode has ended (a reset is needed before the next step).
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Lidar rays of the latest observation: origin and end point (hit or full range) of each.
    pub fn lidar_rays(&self) -> [((f32, f32), (f32, f32)); LIDAR_RAYS] {
        let origin = self.hull_position();
        self.lidar.map(|(_, end)| (origin, end))
    }

    /// The physics scene, for inspection.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// World-space polygons of the robot in draw order: legs[0..3], then the hull.
    pub fn body_polygons(&self) -> Vec<Vec<(f32, f32)>> {
        self.scene.body_polygons()
    }

    /// Reads the scene into the observation.
    fn observe(&mut self) {
        let hull = self.scene.hull();
        self.lidar = lidar::scan(&self.terrain, hull.position);
        let joints = self.scene.joints();
        let contact = self.scene.ground_contact();
        let flag = |c: bool| if c { 1.0 } else { 0.0 };
        let mut o = [0.0f32; OBS_DIM];
        o[0] = hull.angle;
        o[1] = 2.0 * hull.angvel / FPS;
        o[2] = 0.3 * hull.linvel.0 * (VIEWPORT_W / SCALE) / FPS;
        o[3] = 0.3 * hull.linvel.1 * (VIEWPORT_H / SCALE) / FPS;
        for side in 0..2 {
            let base = 4 + 5 * side;
            let (hip_angle, hip_speed) = joints[2 * side];
            let (knee_angle, knee_speed) = joints[2 * side + 1];
            o[base] = hip_angle;
            o[base + 1] = hip_speed / SPEED_HIP;
            o[base + 2] = knee_angle + 1.0;
            o[base + 3] = knee_speed / SPEED_KNEE;
            o[base + 4] = flag(contact[side]);
        }
        for (i, &(fraction, _)) in self.lidar.iter().enumerate() {
            o[14 + i] = fraction;
        }
        self.obs = Observation::new(&o);
    }

    /// shaping = 130·x/SCALE − 5·|hull angle|, in f64 as the original computes it.
    fn shaping(&self) -> f64 {
        let x = f64::from(self.hull_position().0);
        130.0 * x / f64::from(SCALE) - 5.0 * f64::from(self.obs[0]).abs()
    }
}

impl Env for BipedalWalker {
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }

    fn act_dim(&self) -> usize {
        ACT_DIM
    }

    fn steps(&self) -> u32 {
        self.steps
    }

    fn is_done(&self) -> bool {
        self.done
    }

    fn body_x(&self) -> f32 {
        self.hull_position().0
    }

    /// Past the finish line is [`Outcome::Finished`], a fall or leaving to the left
    /// [`Outcome::Fell`].
    fn outcome(&self) -> Outcome {
        self.outcome
    }

    fn step_copies(envs: &mut [Self], actions: &[f32]) -> Result<Vec<Step>, EnvError> {
        step_all(envs, actions)
    }

    /// The physics scales of each episode are drawn from its seed; in Hardcore the
    /// difficulty is the share of grass stretches followed by an obstacle (clamped to
    /// [0, 1]). BipedalWalker-v3 has no obstacles to share.
    fn set_variation(&mut self, variation: &Variation) {
        self.variation = *variation;
    }

    fn reset(&mut self, seed: u64) -> Observation {
        // Gymnasium's generator for the seed, drawn in its order: terrain, clouds, then the
        // initial push.
        let mut rng = NpRandom::from_seed(seed);
        let share = self.variation.difficulty.clamp(0.0, 1.0);
        self.terrain = if self.config.hardcore && share < 1.0 {
            Terrain::generate_with_obstacle_share(&mut rng, share)
        } else {
            Terrain::generate(&mut rng, self.config.hardcore)
        };
        let push = rng.uniform(-f64::from(INITIAL_RANDOM), f64::from(INITIAL_RANDOM)) as f32;
        // Gymnasium's creation of the walker and its reset step, with this push.
        let scales = self.variation.randomize.draw(seed);
        self.scene = Scene::reset(&self.terrain, push, &self.config.physics, &scales);
        self.observe();
        self.prev_shaping = self.shaping();
        self.steps = 0;
        self.done = false;
        self.obs
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        let action = self.begin_step(action)?;
        self.scene.step();
        Ok(self.finish_step(&action))
    }
}

impl BipedalWalker {
    /// Checks an action and sets the motors from it, before the physics step.
    fn begin_step(&mut self, action: &[f32]) -> Result<[f32; ACT_DIM], EnvError> {
        validate_action(action, ACT_DIM)?;
        if self.done {
            return Err(EnvError::EpisodeOver);
        }
        let action: [f32; ACT_DIM] = std::array::from_fn(|k| action[k]);
        self.scene.set_motors(&action);
        Ok(action)
    }

    /// Observation, reward and termination after the physics step.
    fn finish_step(&mut self, action: &[f32; ACT_DIM]) -> Step {
        self.steps += 1;
        self.observe();

        let shaping = self.shaping();
        let mut reward = shaping - self.prev_shaping;
        self.prev_shaping = shaping;
        reward -= action
            .iter()
            .map(|a| TORQUE_COST * f64::from(a.abs().min(1.0)))
            .sum::<f64>();

        let x = self.hull_position().0;
        let mut terminated = false;
        let mut reward = reward as f32;
        if self.scene.hull_contact() || x < 0.0 {
            reward = FALL_REWARD;
            terminated = true;
        }
        if x > FINISH_X {
            terminated = true;
        }
        let truncated = self.steps >= self.config.time_limit();
        self.done = terminated || truncated;
        self.outcome = Outcome::of_end(terminated, x);
        Step {
            obs: self.obs,
            reward,
            terminated,
            truncated,
        }
    }
}

/// Steps every walker once with its slice of `actions` (`envs.len() × ACT_DIM`), the physics
/// of all of them together ([`Scene::step_together`]); the same results as stepping each.
/// Nothing moves unless every action is valid and every episode is running.
fn step_all(envs: &mut [BipedalWalker], actions: &[f32]) -> Result<Vec<Step>, EnvError> {
    validate_action(actions, envs.len() * ACT_DIM)?;
    if envs.iter().any(|e| e.done) {
        return Err(EnvError::EpisodeOver);
    }
    let mut chosen = Vec::with_capacity(envs.len());
    for (env, action) in envs.iter_mut().zip(actions.chunks_exact(ACT_DIM)) {
        chosen.push(env.begin_step(action)?);
    }
    let mut scenes: Vec<&mut Scene> = envs.iter_mut().map(|e| &mut e.scene).collect();
    Scene::step_together(&mut scenes);
    Ok(envs
        .iter_mut()
        .zip(&chosen)
        .map(|(env, action)| env.finish_step(action))
        .collect())
}

/// Resets a new env with `seed` and plays up to `steps` uniformly random actions (drawn from
/// a generator seeded with `seed`), stopping early if the episode ends. The result is a pure
/// function of its arguments, which makes it a handy probe of determinism and rendering.
pub fn play_random(config: WalkerConfig, seed: u64, steps: u32) -> BipedalWalker {
    let mut env = BipedalWalker::new(config);
    env.reset(seed);
    let mut rng = Pcg64::seed_from_u64(seed ^ RANDOM_ACTIONS_STREAM);
    while env.steps() < steps && !env.is_done() {
        let action: [f32; ACT_DIM] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        // Actions drawn from [-1, 1) are always valid.
        let _ = env.step(&action);
    }
    env
}

/// Separates the action generator of [`play_random`] from the terrain generator of the same seed.
const RANDOM_ACTIONS_STREAM: u64 = 0x5EED_AC71_0000_0001;

impl super::vec_env::MakeEnv for WalkerConfig {
    fn copies(&self, n: usize) -> Box<dyn super::vec_env::EnvCopies> {
        Box::new(
            (0..n)
                .map(|_| BipedalWalker::new(*self))
                .collect::<Vec<_>>(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::constants::MAX_STEPS_HARDCORE;
    use rand::RngExt;

    fn run_episode(
        env: &mut BipedalWalker,
        seed: u64,
        mut policy: impl FnMut() -> [f32; 4],
    ) -> (f64, u32, Step) {
        env.reset(seed);
        let mut total = 0.0;
        loop {
            let step = env.step(&policy()).expect("valid action");
            total += f64::from(step.reward);
            if step.terminated || step.truncated {
                return (total, env.steps(), step);
            }
        }
    }

    // Agreement with Gymnasium (reset state, first steps, zero-action falls, random
    // returns) is tested against the recorded traces in common/tests/fidelity.rs.

    /// The bits of a step's observation, reward and flags.
    fn step_bits(step: &Step) -> (Vec<u32>, u32, bool, bool) {
        let obs = step.obs.iter().map(|v| v.to_bits()).collect();
        (obs, step.reward.to_bits(), step.terminated, step.truncated)
    }

    #[test]
    fn walkers_stepped_together_move_bit_for_bit_as_walkers_stepped_alone() {
        // 16 walkers fill the solver's lanes (physics::lanes); 1000 steps with random actions
        // and resets put them through limits held and free, feet on and off the ground, one
        // and two contact points and time-of-impact sub-steps, each walker at its own moment;
        // with randomised physics, each walker with its own masses, frictions and torque.
        const WALKERS: usize = 16;
        let randomised = Variation {
            randomize: crate::env::Randomization {
                mass: 0.2,
                friction: 0.2,
                torque: 0.2,
            },
            ..Variation::default()
        };
        for (config, variation) in [
            (WalkerConfig::normal(), Variation::default()),
            (WalkerConfig::hardcore(), Variation::default()),
            (WalkerConfig::hardcore(), randomised),
        ] {
            let mut rng = Pcg64::seed_from_u64(9);
            let start = || -> Vec<BipedalWalker> {
                (0..WALKERS as u64)
                    .map(|s| {
                        let mut e = BipedalWalker::new(config);
                        e.set_variation(&variation);
                        e.reset(s);
                        e
                    })
                    .collect()
            };
            let (mut together, mut alone) = (start(), start());
            let mut next_seed = WALKERS as u64;
            let (mut episodes, mut contact_flags) = (0, [false; 2]);
            for _ in 0..1000 {
                let actions: Vec<f32> = (0..WALKERS * ACT_DIM)
                    .map(|_| rng.random_range(-1.0..1.0))
                    .collect();
                let steps = step_all(&mut together, &actions).expect("valid");
                for (k, env) in alone.iter_mut().enumerate() {
                    let step = env
                        .step(&actions[k * ACT_DIM..(k + 1) * ACT_DIM])
                        .expect("valid");
                    assert_eq!(step_bits(&step), step_bits(&steps[k]), "walker {k}");
                    for flag in [step.obs[8], step.obs[13]] {
                        contact_flags[usize::from(flag > 0.5)] = true;
                    }
                    if env.is_done() {
                        episodes += 1;
                        let obs = together[k].reset(next_seed);
                        assert_eq!(obs, env.reset(next_seed));
                        next_seed += 1;
                    }
                }
            }
            assert!(episodes >= WALKERS, "{episodes} episodes ended");
            assert_eq!(contact_flags, [true; 2]);
        }
    }

    #[test]
    fn same_seed_gives_a_bit_identical_episode_fresh_or_reused() {
        let trajectory = |env: &mut BipedalWalker, seed: u64| {
            let mut rng = Pcg64::seed_from_u64(99);
            let mut out = vec![env.reset(seed)];
            for _ in 0..300 {
                let action: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let step = env.step(&action).expect("valid action");
                out.push(step.obs);
                if step.terminated || step.truncated {
                    break;
                }
            }
            out.iter()
                .flat_map(|o| o.iter().map(|v| v.to_bits()))
                .collect::<Vec<u32>>()
        };
        let mut reused = BipedalWalker::new(WalkerConfig::hardcore());
        let first = trajectory(&mut reused, 3);
        trajectory(&mut reused, 4);
        let again = trajectory(&mut reused, 3);
        let fresh = trajectory(&mut BipedalWalker::new(WalkerConfig::hardcore()), 3);
        assert_eq!(first, again);
        assert_eq!(first, fresh);
        assert_ne!(first, trajectory(&mut reused, 5));
    }

    #[test]
    fn a_lower_difficulty_takes_hardcore_obstacles_away_from_the_next_reset_on() {
        let obstacles = |env: &BipedalWalker| env.terrain().obstacles.len();
        let mut env = BipedalWalker::new(WalkerConfig::hardcore());
        env.reset(3);
        let full = env.terrain().clone();
        assert!(obstacles(&env) > 0);
        let easiest = Variation {
            difficulty: 0.0,
            ..Variation::default()
        };
        env.set_variation(&easiest);
        assert_eq!(
            env.terrain(),
            &full,
            "the episode under way keeps its terrain"
        );
        env.reset(3);
        assert_eq!(obstacles(&env), 0);
        env.set_variation(&Variation::default());
        env.reset(3);
        assert_eq!(
            env.terrain(),
            &full,
            "difficulty 1 is Gymnasium's terrain again"
        );
        // BipedalWalker-v3 has no obstacles to take away: its terrain does not change.
        let mut normal = BipedalWalker::new(WalkerConfig::normal());
        normal.reset(3);
        let grass = normal.terrain().clone();
        normal.set_variation(&easiest);
        normal.reset(3);
        assert_eq!(normal.terrain(), &grass);
    }

    #[test]
    fn randomised_physics_change_an_episode_as_a_function_of_its_seed_only() {
        let run = |variation: Option<Variation>, seed| {
            let mut env = BipedalWalker::new(WalkerConfig::normal());
            if let Some(v) = variation {
                env.set_variation(&v);
            }
            env.reset(seed);
            let mut obs = Vec::new();
            for t in 0..60 {
                let a = [(t as f32 * 0.3).sin(), 0.8, -(t as f32 * 0.2).cos(), -0.5];
                let step = env.step(&a).expect("valid");
                obs.extend(step.obs.iter().copied());
                if step.terminated {
                    break;
                }
            }
            obs
        };
        let each = |mass, friction, torque| {
            Some(Variation {
                randomize: crate::env::Randomization {
                    mass,
                    friction,
                    torque,
                },
                ..Variation::default()
            })
        };
        let gymnasium = run(None, 4);
        assert_eq!(run(each(0.0, 0.0, 0.0), 4), gymnasium);
        for (name, v) in [
            ("mass", each(0.3, 0.0, 0.0)),
            ("friction", each(0.0, 0.3, 0.0)),
            ("torque", each(0.0, 0.0, 0.3)),
        ] {
            let randomised = run(v, 4);
            assert_ne!(randomised, gymnasium, "{name} changed nothing");
            assert_eq!(
                run(v, 4),
                randomised,
                "{name}: the same seed, the same episode"
            );
        }
    }

    /// Bits of a 200-step random episode, hashed (FNV-1a).
    fn episode_fingerprint(seed: u64) -> u64 {
        let env = play_random(WalkerConfig::hardcore(), seed, 200);
        let mut hash = 0xcbf2_9ce4_8422_2325u64;
        for v in env
            .observation()
            .iter()
            .chain([env.hull_position().0, env.hull_position().1].iter())
        {
            hash = (hash ^ u64::from(v.to_bits())).wrapping_mul(0x0100_0000_01b3);
        }
        hash
    }

    #[test]
    fn same_seed_gives_the_same_episode_in_another_process() {
        const CHILD: &str = "STRIDE_FINGERPRINT_CHILD";
        if std::env::var_os(CHILD).is_some() {
            println!("fingerprint={}", episode_fingerprint(11));
            return;
        }
        let exe = std::env::current_exe().expect("test binary path");
        let output = std::process::Command::new(exe)
            .args([
                "--exact",
                "env::walker::tests::same_seed_gives_the_same_episode_in_another_process",
                "--nocapture",
            ])
            .env(CHILD, "1")
            .output()
            .expect("rerun the test binary");
        let stdout = String::from_utf8_lossy(&output.stdout);
        let theirs = stdout
            .lines()
            .find_map(|l| l.strip_prefix("fingerprint="))
            .unwrap_or_else(|| panic!("child printed no fingerprint: {stdout}"));
        assert_eq!(theirs, episode_fingerprint(11).to_string());
    }

    #[test]
    fn bad_actions_are_refused_and_leave_the_env_unchanged() {
        let mut env = BipedalWalker::new(WalkerConfig::normal());
        let mut twin = BipedalWalker::new(WalkerConfig::normal());
        env.reset(1);
        twin.reset(1);
        assert_eq!(
            env.step(&[0.0; 3]),
            Err(EnvError::WrongActionLength {
                got: 3,
                expected: 4
            })
        );
        assert!(matches!(
            env.step(&[0.0, f32::NAN, 0.0, 0.0]),
            Err(EnvError::NonFiniteAction { index: 1, .. })
        ));
        assert!(matches!(
            env.step(&[0.0, 0.0, f32::INFINITY, 0.0]),
            Err(EnvError::NonFiniteAction { index: 2, .. })
        ));
        assert_eq!(env.steps(), 0);
        let action = [0.3, -0.2, 0.5, 1.0];
        assert_eq!(env.step(&action), twin.step(&action));
    }

    #[test]
    fn actions_beyond_one_behave_as_one() {
        let mut big = BipedalWalker::new(WalkerConfig::normal());
        let mut unit = BipedalWalker::new(WalkerConfig::normal());
        big.reset(2);
        unit.reset(2);
        for _ in 0..30 {
            let a = big.step(&[3.0, -1.5, 7.0, -100.0]).expect("finite");
            let b = unit.step(&[1.0, -1.0, 1.0, -1.0]).expect("finite");
            assert_eq!(a, b);
        }
    }

    #[test]
    fn time_limit_truncates_and_stepping_after_the_end_is_refused() {
        assert_eq!(WalkerConfig::normal().time_limit(), MAX_STEPS_NORMAL);
        assert_eq!(WalkerConfig::hardcore().time_limit(), MAX_STEPS_HARDCORE);
        let config = WalkerConfig {
            max_episode_steps: Some(20),
            ..WalkerConfig::normal()
        };
        let mut env = BipedalWalker::new(config);
        let (_, length, last) = run_episode(&mut env, 0, || [0.0; 4]);
        assert_eq!(length, 20);
        assert!(last.truncated && !last.terminated);
        assert_eq!(env.step(&[0.0; 4]), Err(EnvError::EpisodeOver));
        env.reset(0);
        assert!(env.step(&[0.0; 4]).is_ok());
    }

    #[test]
    fn reward_is_progress_minus_tilt_change_minus_torque_cost() {
        // Gymnasium's reward, with its constants written out: 130/SCALE = 130/30 per metre of
        // hull progress, 5 per radian of change in |hull angle|, 0.00035·80 = 0.028 per unit
        // of |action| (clipped to 1) per joint, and exactly −100 on a fall.
        let mut rng = Pcg64::seed_from_u64(8);
        let mut env = BipedalWalker::new(WalkerConfig::normal());
        let (mut checked, mut falls) = (0, 0);
        for seed in 0..5 {
            env.reset(seed);
            loop {
                let (x0, angle0) = (env.hull_position().0, env.observation()[0]);
                let action: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
                let step = env.step(&action).expect("valid");
                if step.terminated && env.hull_position().0 <= FINISH_X {
                    assert_eq!(step.reward, -100.0);
                    falls += 1;
                    break;
                }
                let (x1, angle1) = (env.hull_position().0, step.obs[0]);
                let progress = 130.0 / 30.0 * (f64::from(x1) - f64::from(x0));
                let tilt = 5.0 * (f64::from(angle1.abs()) - f64::from(angle0.abs()));
                let torque: f64 = action
                    .iter()
                    .map(|a| 0.028 * f64::from(a.abs().min(1.0)))
                    .sum();
                let expected = progress - tilt - torque;
                assert!(
                    (f64::from(step.reward) - expected).abs() < 1e-5,
                    "seed {seed}: {} vs {expected}",
                    step.reward
                );
                checked += 1;
                if step.truncated {
                    break;
                }
            }
        }
        assert!(checked > 100 && falls > 0, "{checked} steps, {falls} falls");
    }

    #[test]
    fn contact_flags_follow_begin_and_end_events() {
        // Box2D's flags are "last event wins" over one collider per terrain edge: a foot that
        // slides onto the next edge can read 0 while touching (31 % of touching leg-steps in
        // Gymnasium), but a flag never reads 1 without contact.
        let mut rng = Pcg64::seed_from_u64(5);
        let mut env = BipedalWalker::new(WalkerConfig::normal());
        let (mut touching, mut touching_flag_off) = (0u32, 0u32);
        for seed in 0..20 {
            env.reset(seed);
            loop {
                let action: [f32; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
                let step = env.step(&action).expect("valid");
                let counts = env.scene().foot_touch_counts();
                for (side, flag) in [(0, step.obs[8]), (1, step.obs[13])] {
                    if counts[side] > 0 {
                        touching += 1;
                        touching_flag_off += u32::from(flag == 0.0);
                    } else {
                        assert_eq!(flag, 0.0, "flag set without contact");
                    }
                }
                if step.terminated || step.truncated {
                    break;
                }
            }
        }
        let share = f64::from(touching_flag_off) / f64::from(touching);
        assert!(
            touching > 1000 && (0.02..0.6).contains(&share),
            "{touching_flag_off}/{touching}"
        );
    }
}
