//! The constants of Gymnasium 1.4's `lunar_lander.py` (LunarLander-v3), in Box2D units where
//! the original divides pixels by [`SCALE`]. docs/lunar-lander.md lists them with their
//! meaning. Values the original computes in double precision are kept as `f64` and rounded
//! to `f32` where Box2D receives them, as pybox2d does.

/// Simulation steps per second.
pub const FPS: f64 = 50.0;
/// Pixels per metre.
pub const SCALE: f64 = 30.0;
/// Gravity along y, m/s² (the env's default `gravity`).
pub const GRAVITY: f32 = -10.0;
/// Impulse scale of the main engine.
pub const MAIN_ENGINE_POWER: f64 = 13.0;
/// Impulse scale of the side engines.
pub const SIDE_ENGINE_POWER: f64 = 0.6;
/// Bound of the initial force's components, N.
pub const INITIAL_RANDOM: f64 = 1000.0;
/// The lander's outline, pixels.
pub const LANDER_POLY: [(f64, f64); 6] = [
    (-14.0, 17.0),
    (-17.0, 0.0),
    (-17.0, -10.0),
    (17.0, -10.0),
    (17.0, 0.0),
    (14.0, 17.0),
];
/// Lander density, kg/m².
pub const LANDER_DENSITY: f32 = 5.0;
/// Lander friction.
pub const LANDER_FRICTION: f32 = 0.1;
/// Legs' horizontal offset from the lander's centre, pixels.
pub const LEG_AWAY: f64 = 20.0;
/// Legs' vertical offset of the joint on the leg, pixels.
pub const LEG_DOWN: f64 = 18.0;
/// Leg half-width, pixels (`polygonShape(box=...)` takes half-extents).
pub const LEG_W: f64 = 2.0;
/// Leg half-height, pixels.
pub const LEG_H: f64 = 8.0;
/// Leg density, kg/m².
pub const LEG_DENSITY: f32 = 1.0;
/// Leg friction (Box2D's default fixture friction; the original sets none).
pub const LEG_FRICTION: f32 = 0.2;
/// The leg joints' motor torque budget, N·m: the "spring" that holds the legs out.
pub const LEG_SPRING_TORQUE: f32 = 40.0;
/// The side engines' height above the lander's origin, pixels.
pub const SIDE_ENGINE_HEIGHT: f64 = 14.0;
/// The side engines' distance from the lander's axis, pixels.
pub const SIDE_ENGINE_AWAY: f64 = 12.0;
/// The offset the original uses in place of [`SIDE_ENGINE_HEIGHT`] along the lander's x
/// direction when placing a side engine's impulse, pixels.
pub const SIDE_ENGINE_X_OFFSET: f64 = 17.0;
/// The main engine's distance below the lander's origin, pixels.
pub const MAIN_ENGINE_Y_LOCATION: f64 = 4.0;
/// Viewport width, pixels.
pub const VIEWPORT_W: f64 = 600.0;
/// Viewport height, pixels.
pub const VIEWPORT_H: f64 = 400.0;
/// Terrain chunks (points of the surface).
pub const CHUNKS: usize = 11;
/// Friction of the surface edges.
pub const MOON_FRICTION: f32 = 0.1;
/// Friction of the bottom edge (Box2D's default; the original sets none).
pub const FLOOR_FRICTION: f32 = 0.2;
/// Episode length of `LunarLanderContinuous-v3` (its `TimeLimit`).
pub const MAX_EPISODE_STEPS: u32 = 1000;
/// Gymnasium's `reward_threshold`: the mean return at which the env counts as solved.
pub const REWARD_THRESHOLD: f32 = 200.0;
/// Observation width: position, velocity, angle, angular velocity, two leg contacts.
pub const OBS_DIM: usize = 8;
/// Action width: main engine throttle, side engines.
pub const ACT_DIM: usize = 2;
/// Fuel cost per step of the main engine at full power.
pub const MAIN_ENGINE_COST: f64 = 0.30;
/// Fuel cost per step of a side engine at full power.
pub const SIDE_ENGINE_COST: f64 = 0.03;
/// Reward of a crash or of leaving the screen.
pub const CRASH_REWARD: f32 = -100.0;
/// Reward of coming to rest.
pub const REST_REWARD: f32 = 100.0;

/// Width of the world, m.
pub const W: f64 = VIEWPORT_W / SCALE;
/// Height of the world, m.
pub const H: f64 = VIEWPORT_H / SCALE;
