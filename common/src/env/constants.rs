//! The constants of Gymnasium's BipedalWalker (docs/env-fidelity.md §1), in metres, seconds and
//! radians. Lengths the original states in pixels are divided by [`SCALE`] here, once.

/// Simulation steps per second; one physics step per env step.
pub const FPS: f32 = 50.0;
/// Length of one env step in seconds.
pub const DT: f32 = 1.0 / FPS;
/// Pixels per metre of the original renderer; observation scaling is expressed with it.
pub const SCALE: f32 = 30.0;
/// Gravity in m/s², Box2D's default.
pub const GRAVITY: f32 = -10.0;

/// Maximum motor torque in N·m, reached at |action| = 1.
pub const MOTORS_TORQUE: f32 = 80.0;
/// Hip motor target speed in rad/s.
pub const SPEED_HIP: f32 = 4.0;
/// Knee motor target speed in rad/s.
pub const SPEED_KNEE: f32 = 6.0;
/// Magnitude bound of the random horizontal push given to the hull at reset, in N.
pub const INITIAL_RANDOM: f32 = 5.0;

/// Hull polygon in body coordinates (metres), counter-clockwise.
pub const HULL_POLYGON: [(f32, f32); 5] = [
    (-30.0 / SCALE, -8.0 / SCALE),
    (34.0 / SCALE, -8.0 / SCALE),
    (34.0 / SCALE, 1.0 / SCALE),
    (6.0 / SCALE, 9.0 / SCALE),
    (-30.0 / SCALE, 9.0 / SCALE),
];
/// Hull density in kg/m².
pub const HULL_DENSITY: f32 = 5.0;
/// Hull friction coefficient.
pub const HULL_FRICTION: f32 = 0.1;
/// Vertical offset of the hip anchor below the hull origin (negative: below).
pub const LEG_DOWN: f32 = -8.0 / SCALE;
/// Width of the upper leg box; the lower leg is 0.8 times as wide.
pub const LEG_W: f32 = 8.0 / SCALE;
/// Length of each leg box.
pub const LEG_H: f32 = 34.0 / SCALE;
/// Leg density in kg/m².
pub const LEG_DENSITY: f32 = 1.0;
/// Leg friction: the original leaves it unset, so Box2D's default 0.2 applies.
pub const LEG_FRICTION: f32 = 0.2;

/// Hip joint limits (lower, upper) in radians.
pub const HIP_LIMITS: [f32; 2] = [-0.8, 1.1];
/// Knee joint limits (lower, upper) in radians.
pub const KNEE_LIMITS: [f32; 2] = [-1.6, -0.1];

/// Lidar ray length in metres.
pub const LIDAR_RANGE: f32 = 160.0 / SCALE;
/// Number of lidar rays.
pub const LIDAR_RAYS: usize = 10;

/// Frame width in pixels.
pub const VIEWPORT_W: f32 = 600.0;
/// Frame height in pixels.
pub const VIEWPORT_H: f32 = 400.0;

/// Horizontal distance between terrain points.
pub const TERRAIN_STEP: f32 = 14.0 / SCALE;
/// Number of terrain points.
pub const TERRAIN_LENGTH: usize = 200;
/// Nominal terrain height (the start pad's height).
pub const TERRAIN_HEIGHT: f32 = VIEWPORT_H / SCALE / 4.0;
/// Upper bound (exclusive) of a grass stretch's length in points; the lower bound is half of it.
pub const TERRAIN_GRASS: usize = 10;
/// Number of flat points at the start.
pub const TERRAIN_STARTPAD: usize = 20;
/// Friction of every terrain surface.
pub const TERRAIN_FRICTION: f32 = 2.5;

/// Hull x beyond which the episode ends as finished: `(TERRAIN_LENGTH - TERRAIN_GRASS) * TERRAIN_STEP`.
pub const FINISH_X: f32 = (TERRAIN_LENGTH - TERRAIN_GRASS) as f32 * TERRAIN_STEP;
/// Hull spawn x: the middle of the start pad.
pub const INIT_X: f32 = TERRAIN_STEP * TERRAIN_STARTPAD as f32 / 2.0;

/// Time limit of BipedalWalker-v3, in env steps.
pub const MAX_STEPS_NORMAL: u32 = 1600;
/// Time limit of BipedalWalkerHardcore-v3, in env steps.
pub const MAX_STEPS_HARDCORE: u32 = 2000;
/// Return over 100 episodes at which the task counts as solved.
pub const REWARD_THRESHOLD: f32 = 300.0;

/// Torque cost per unit of |action| per joint and step: `0.00035 * MOTORS_TORQUE`.
pub const TORQUE_COST: f64 = 0.00035 * MOTORS_TORQUE as f64;
/// Reward given (instead of the step's reward) when the walker falls or leaves to the left.
pub const FALL_REWARD: f32 = -100.0;

/// Observation length.
pub const OBS_DIM: usize = 24;
/// Action length: hip and knee torques of both legs, `[hip0, knee0, hip1, knee1]`.
pub const ACT_DIM: usize = 4;
