//! The walker's physics scene: terrain shapes, the walker's bodies, joints and motors, and
//! the contact flags, on [`super::physics`], which steps the world as Box2D 2.3 does
//! (docs/env-fidelity.md §2). This is the only module that talks to the solver.

use super::constants::{
    ACT_DIM, DT, GRAVITY, HIP_LIMITS, HULL_DENSITY, HULL_FRICTION, HULL_POLYGON, KNEE_LIMITS,
    LEG_DENSITY, LEG_DOWN, LEG_FRICTION, LEG_H, LEG_W, MOTORS_TORQUE, SPEED_HIP, SPEED_KNEE,
    TERRAIN_FRICTION,
};
use super::physics::joint::RevoluteJoint;
use super::physics::math::Vec2;
use super::physics::shape::Polygon;
use super::physics::world::{StaticShape, StepSettings, World, step_together};
use super::terrain::Terrain;
use super::variation::PhysicsScales;

/// Solver settings of the scene. The defaults are Gymnasium's: `world.Step(1/50, 6·30, 2·30)`
/// with Box2D's continuous physics on; docs/env-fidelity.md has the trace error and speed of
/// the other settings tried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsSettings {
    /// Velocity passes per step (Box2D's `velocityIterations`).
    pub velocity_iterations: usize,
    /// Largest number of position passes per step (Box2D's `positionIterations`).
    pub position_iterations: usize,
    /// Time-of-impact sub-steps for bodies that would end a step too deep in the terrain
    /// (Box2D's continuous physics).
    pub continuous: bool,
}

impl Default for PhysicsSettings {
    fn default() -> Self {
        PhysicsSettings {
            velocity_iterations: 180,
            position_iterations: 60,
            continuous: true,
        }
    }
}

/// A rigid body's pose and velocity, read after a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyState {
    /// Body origin in world metres.
    pub position: (f32, f32),
    /// Rotation in radians, wrapped to (-π, π].
    pub angle: f32,
    /// Linear velocity of the centre of mass, m/s.
    pub linvel: (f32, f32),
    /// Angular velocity, rad/s.
    pub angvel: f32,
}

/// A body's position (origin, metres), angle (radians) and velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    /// Body origin.
    pub position: (f32, f32),
    /// Rotation.
    pub angle: f32,
    /// Linear velocity of the centre of mass, m/s.
    pub linvel: (f32, f32),
    /// Angular velocity, rad/s.
    pub angvel: f32,
}

impl BodyPose {
    /// A body at rest.
    pub fn at_rest(position: (f32, f32), angle: f32) -> BodyPose {
        BodyPose {
            position,
            angle,
            linvel: (0.0, 0.0),
            angvel: 0.0,
        }
    }
}

/// The states the walker's bodies start from: the hull and the legs in Gymnasium's order,
/// upper(−1), lower(−1), upper(+1), lower(+1). Joints need not be satisfied.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPose {
    /// Hull pose.
    pub hull: BodyPose,
    /// Leg poses.
    pub legs: [BodyPose; 4],
}

impl StartPose {
    /// The bodies as Gymnasium creates them at reset, before its reset step: the hull at
    /// (init_x, init_y), each upper leg's centre `LEG_H/2 + LEG_DOWN` below it and each lower
    /// leg's `3·LEG_H/2 + LEG_DOWN` below, tilted by ±0.05 rad, all at rest (positions
    /// computed in f64 as Python does, then stored in f32 as Box2D does).
    pub fn created() -> StartPose {
        let scale = 30.0f64;
        let (step, leg_h, leg_down) = (14.0 / scale, 34.0 / scale, -8.0 / scale);
        let init_x = step * 20.0 / 2.0;
        let init_y = 400.0 / scale / 4.0 + 2.0 * leg_h;
        let at = |y: f64, angle: f64| BodyPose::at_rest((init_x as f32, y as f32), angle as f32);
        let mut legs = [at(0.0, 0.0); 4];
        for (side, &i) in LEG_SIDES.iter().enumerate() {
            let tilt = f64::from(i) * 0.05;
            legs[2 * side] = at(init_y - leg_h / 2.0 - leg_down, tilt);
            legs[2 * side + 1] = at(init_y - leg_h * 3.0 / 2.0 - leg_down, tilt);
        }
        StartPose {
            hull: at(init_y, 0.0),
            legs,
        }
    }

    /// A pose at rest with every joint satisfied, from the hull pose and the joint angles
    /// `[hip0, knee0, hip1, knee1]` in Box2D's convention.
    pub fn assembled(hull: (f32, f32), hull_angle: f32, joints: [f32; 4]) -> StartPose {
        let mut legs = [BodyPose::at_rest(hull, hull_angle); 4];
        for (side, &i) in LEG_SIDES.iter().enumerate() {
            let hip_anchor = transform(hull, hull_angle, (0.0, LEG_DOWN));
            let upper_angle = hull_angle + i * HIP_REFERENCE + joints[2 * side];
            let upper_centre = transform(hip_anchor, upper_angle, (0.0, -LEG_H / 2.0));
            let knee_anchor = transform(upper_centre, upper_angle, (0.0, -LEG_H / 2.0));
            let lower_angle = upper_angle + joints[2 * side + 1];
            let lower_centre = transform(knee_anchor, lower_angle, (0.0, -LEG_H / 2.0));
            legs[2 * side] = BodyPose::at_rest(upper_centre, upper_angle);
            legs[2 * side + 1] = BodyPose::at_rest(lower_centre, lower_angle);
        }
        StartPose {
            hull: BodyPose::at_rest(hull, hull_angle),
            legs,
        }
    }
}

/// Magnitude of the hips' reference angle: the upper legs are created tilted by ±0.05 rad.
const HIP_REFERENCE: f32 = 0.05;

/// Which leg a part belongs to: the i = −1 leg (observation "leg 0") or the i = +1 leg.
const LEG_SIDES: [f32; 2] = [-1.0, 1.0];

/// Body indices in the world, in Gymnasium's creation order.
const HULL: usize = 0;
/// The legs: upper(−1), lower(−1), upper(+1), lower(+1).
const LEGS: [usize; 4] = [1, 2, 3, 4];
/// The lower legs, whose contacts set the observation's flags.
const FEET: [usize; 2] = [2, 4];

/// The physics world of one episode.
pub struct Scene {
    world: World,
    ground_contact: [bool; 2],
    /// Latched: the hull has touched the terrain in this episode (Gymnasium's `game_over`).
    hull_contact: bool,
    /// The motors' torque budget at |action| = 1, N·m (Gymnasium's 80 unless randomised).
    motor_torque: f32,
}

impl Scene {
    /// Gymnasium's reset: the terrain shapes (obstacles, then the surface edges), the walker
    /// created as Gymnasium creates it (hips 0.53 m apart, knees at 0, which is past their
    /// limit), the initial push `push` (N, along x) on the hull, and one step with the motors
    /// off, which brings the walker together and down onto the start pad. `scales` multiply
    /// the densities, frictions and motor torque (1: Gymnasium's).
    pub fn reset(
        terrain: &Terrain,
        push: f32,
        settings: &PhysicsSettings,
        scales: &PhysicsScales,
    ) -> Scene {
        let mut scene = Scene::build(terrain, &StartPose::created(), settings, scales);
        scene
            .world
            .apply_force_to_center(HULL, Vec2::new(push, 0.0));
        scene.set_motors(&[0.0; ACT_DIM]);
        scene.step();
        scene
    }

    /// The terrain shapes and the walker's bodies in the states of `pose`, joined by its
    /// joints (which `pose` need not satisfy), with the densities, frictions and motor torque
    /// multiplied by `scales`.
    pub fn build(
        terrain: &Terrain,
        pose: &StartPose,
        settings: &PhysicsSettings,
        scales: &PhysicsScales,
    ) -> Scene {
        let terrain_friction = TERRAIN_FRICTION * scales.friction;
        let (hull_density, leg_density) = (HULL_DENSITY * scales.mass, LEG_DENSITY * scales.mass);
        let (hull_friction, leg_friction) = (
            HULL_FRICTION * scales.friction,
            LEG_FRICTION * scales.friction,
        );
        let mut world = World::new(StepSettings {
            dt: DT,
            gravity: Vec2::new(0.0, GRAVITY),
            velocity_iterations: settings.velocity_iterations,
            position_iterations: settings.position_iterations,
            continuous: settings.continuous,
            // Gymnasium's walker can fall asleep at rest, but its next action wakes it (setting
            // a motor wakes both bodies); stride's never sleeps (docs/env-fidelity.md §2).
            allow_sleep: false,
        });
        // Gymnasium creates the obstacles while it generates the terrain, and the edges after.
        for obstacle in &terrain.obstacles {
            let polygon = Polygon::hull(&obstacle.polygon());
            world.add_static(StaticShape::Polygon(polygon), terrain_friction);
        }
        for edge in terrain.points.windows(2) {
            let (a, b) = (Vec2::from_tuple(edge[0]), Vec2::from_tuple(edge[1]));
            world.add_static(StaticShape::Edge(a, b), terrain_friction);
        }
        let add = |world: &mut World, polygon, density, friction, p: &BodyPose| {
            let b = world.add_body(
                polygon,
                density,
                friction,
                Vec2::from_tuple(p.position),
                p.angle,
            );
            world.set_velocity(b, Vec2::from_tuple(p.linvel), p.angvel);
            b
        };
        add(
            &mut world,
            Polygon::hull(&HULL_POLYGON),
            hull_density,
            hull_friction,
            &pose.hull,
        );
        for (side, &i) in LEG_SIDES.iter().enumerate() {
            let upper = add(
                &mut world,
                Polygon::boxed(LEG_W / 2.0, LEG_H / 2.0),
                leg_density,
                leg_friction,
                &pose.legs[2 * side],
            );
            world.add_joint(RevoluteJoint::new(
                (HULL, upper),
                (Vec2::new(0.0, LEG_DOWN), Vec2::new(0.0, LEG_H / 2.0)),
                i * HIP_REFERENCE,
                HIP_LIMITS,
            ));
            let lower = add(
                &mut world,
                Polygon::boxed(0.8 * LEG_W / 2.0, LEG_H / 2.0),
                leg_density,
                leg_friction,
                &pose.legs[2 * side + 1],
            );
            world.add_joint(RevoluteJoint::new(
                (upper, lower),
                (Vec2::new(0.0, -LEG_H / 2.0), Vec2::new(0.0, LEG_H / 2.0)),
                0.0,
                KNEE_LIMITS,
            ));
        }
        Scene {
            world,
            ground_contact: [false; 2],
            hull_contact: false,
            motor_torque: MOTORS_TORQUE * scales.torque,
        }
    }

    /// Sets the motors from an action (docs/env-fidelity.md §1, "Actions"): the sign picks
    /// the target speed ±S_k, the magnitude the torque budget 80·min(|a|, 1) (times the
    /// episode's torque scale); a = 0 leaves the joint passive.
    pub fn set_motors(&mut self, action: &[f32; ACT_DIM]) {
        for (k, &a) in action.iter().enumerate() {
            let speed = if k % 2 == 0 { SPEED_HIP } else { SPEED_KNEE };
            let joint = self.world.joint_mut(k);
            joint.motor_speed = speed * sign(a);
            joint.max_motor_torque = self.motor_torque * a.abs().min(1.0);
        }
    }

    /// Advances the world by one env step and applies the step's contact events as
    /// Gymnasium's contact listener does (docs/env-fidelity.md §1, "Contact flags"): a foot's
    /// flag is set when it begins touching any terrain shape and cleared when it stops
    /// touching one, the last event winning; any hull contact ends the episode.
    pub fn step(&mut self) {
        self.world.step();
        self.apply_events();
    }

    /// Steps several scenes as [`Scene::step`] steps each, their velocity passes solved
    /// together in SIMD lanes ([`step_together`]).
    pub(crate) fn step_together(scenes: &mut [&mut Scene]) {
        let mut worlds: Vec<&mut World> = scenes.iter_mut().map(|s| &mut s.world).collect();
        step_together(&mut worlds);
        for s in scenes.iter_mut() {
            s.apply_events();
        }
    }

    /// The flags from the last step's contact events.
    fn apply_events(&mut self) {
        for e in self.world.events() {
            if e.body == HULL && e.begin {
                self.hull_contact = true;
            }
            if let Some(side) = FEET.iter().position(|&f| f == e.body) {
                self.ground_contact[side] = e.begin;
            }
        }
    }

    /// The hull's state.
    pub fn hull(&self) -> BodyState {
        self.body_state(HULL)
    }

    /// The legs' states in Gymnasium's order: upper(−1), lower(−1), upper(+1), lower(+1).
    pub fn legs(&self) -> [BodyState; 4] {
        LEGS.map(|b| self.body_state(b))
    }

    fn body_state(&self, b: usize) -> BodyState {
        let (v, w) = self.world.velocity(b);
        BodyState {
            position: self.world.position(b).tuple(),
            angle: self.world.angle(b),
            linvel: v.tuple(),
            angvel: w,
        }
    }

    /// Joint angles and speeds `[(angle, speed); 4]` in Box2D's convention: angle = θ_child −
    /// θ_parent − reference (not wrapped), speed = ω_child − ω_parent.
    pub fn joints(&self) -> [(f32, f32); 4] {
        std::array::from_fn(|k| {
            let j = self.world.joint(k);
            let angle = j.angle(self.world.angle(j.a), self.world.angle(j.b));
            let speed = self.world.velocity(j.b).1 - self.world.velocity(j.a).1;
            (angle, speed)
        })
    }

    /// Ground-contact flags of the two lower legs.
    pub fn ground_contact(&self) -> [bool; 2] {
        self.ground_contact
    }

    /// How many terrain shapes each lower leg touches now (the flags follow begin/end
    /// events, so a flag can read 0 while this is positive).
    pub fn foot_touch_counts(&self) -> [usize; 2] {
        FEET.map(|f| self.world.touching_count(f))
    }

    /// Whether the hull has touched the terrain in this episode (the fall condition).
    pub fn hull_contact(&self) -> bool {
        self.hull_contact
    }

    /// World-space polygons of the robot's parts in draw order: legs[0..3], then the hull.
    pub fn body_polygons(&self) -> Vec<Vec<(f32, f32)>> {
        let local = |b: usize| -> Vec<(f32, f32)> {
            if b == HULL {
                HULL_POLYGON.to_vec()
            } else {
                let hw = if b % 2 == 1 {
                    LEG_W / 2.0
                } else {
                    0.8 * LEG_W / 2.0
                };
                let hh = LEG_H / 2.0;
                vec![(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)]
            }
        };
        LEGS.iter()
            .chain(std::iter::once(&HULL))
            .map(|&b| {
                let xf = self.world.transform(b);
                local(b)
                    .into_iter()
                    .map(|p| xf.apply(Vec2::from_tuple(p)).tuple())
                    .collect()
            })
            .collect()
    }
}

/// `origin + R(angle) · local`.
fn transform(origin: (f32, f32), angle: f32, local: (f32, f32)) -> (f32, f32) {
    let (s, c) = angle.sin_cos();
    (
        origin.0 + local.0 * c - local.1 * s,
        origin.1 + local.0 * s + local.1 * c,
    )
}

/// numpy's `sign`: 0 at 0.
fn sign(a: f32) -> f32 {
    if a > 0.0 {
        1.0
    } else if a < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::np_random::NpRandom;
    use crate::env::terrain::Terrain;

    /// A walker in free fall far above the terrain: every body falls alike, so the joints
    /// carry no load.
    fn floating() -> Scene {
        let terrain = Terrain::generate(&mut NpRandom::from_seed(0), false);
        let pose = StartPose::assembled((4.7, 200.0), 0.0, [0.0, -0.8, 0.0, -0.8]);
        Scene::build(
            &terrain,
            &pose,
            &PhysicsSettings::default(),
            &PhysicsScales::default(),
        )
    }

    fn drive(scene: &mut Scene, action: [f32; 4], steps: usize) {
        for _ in 0..steps {
            scene.set_motors(&action);
            scene.step();
        }
    }

    #[test]
    fn unloaded_joints_saturate_at_their_speed_with_box2d_signs() {
        for (joint, speed) in [
            (0, SPEED_HIP),
            (1, SPEED_KNEE),
            (2, SPEED_HIP),
            (3, SPEED_KNEE),
        ] {
            for sign in [1.0f32, -1.0] {
                let mut scene = floating();
                let mut action = [0.0; 4];
                action[joint] = sign;
                // Few enough steps that no limit is reached.
                drive(&mut scene, action, 4);
                let (_, measured) = scene.joints()[joint];
                assert!(
                    (measured - sign * speed).abs() < 0.05 * speed,
                    "joint {joint} at a = {sign}: {measured} rad/s"
                );
            }
        }
    }

    #[test]
    fn zero_action_leaves_a_joint_passive() {
        let mut scene = floating();
        drive(&mut scene, [1.0, 0.0, 0.0, 0.0], 4);
        let spinning = scene.joints()[0].1;
        drive(&mut scene, [0.0; 4], 2);
        // A motor with torque would pull the speed to its target of 0; a passive joint only
        // trades a little momentum with the dangling lower leg.
        assert!(
            scene.joints()[0].1 > 0.6 * spinning,
            "{} vs {spinning}",
            scene.joints()[0].1
        );
    }

    #[test]
    fn joint_limits_stop_the_joints_in_box2d_convention() {
        for (joint, sign, limit) in [
            (0, 1.0, HIP_LIMITS[1]),
            (0, -1.0, HIP_LIMITS[0]),
            (1, 1.0, KNEE_LIMITS[1]),
            (1, -1.0, KNEE_LIMITS[0]),
        ] {
            let mut scene = floating();
            let mut action = [0.0; 4];
            action[joint] = sign;
            drive(&mut scene, action, 40);
            let (angle, _) = scene.joints()[joint];
            assert!(
                (angle - limit).abs() < 0.05,
                "joint {joint}, a = {sign}: {angle} vs {limit}"
            );
        }
    }

    #[test]
    fn the_reset_step_leaves_gymnasium_s_post_reset_state() {
        // start_states.json: Gymnasium's body states after reset(seed) for 300 seeds, each
        // with its push. The walker is created as Gymnasium creates it and the reset step is
        // simulated, so this checks the solver on the 0.53 m joint violation it resolves.
        let path = crate::env::reference::data_dir().join("start_states.json");
        let text = std::fs::read_to_string(path).expect("recorded starts");
        let data: serde_json::Value = serde_json::from_str(&text).expect("json");
        let starts = data["starts"].as_array().expect("starts");
        assert!(starts.len() >= 300);
        let terrain = Terrain::generate(&mut NpRandom::from_seed(0), false);
        let mut worst = [0.0f32; 6];
        for s in starts {
            let push = s["push"].as_f64().expect("push") as f32;
            let scene = Scene::reset(
                &terrain,
                push,
                &PhysicsSettings::default(),
                &PhysicsScales::default(),
            );
            let legs = scene.legs();
            let bodies = [scene.hull(), legs[0], legs[1], legs[2], legs[3]];
            let state = s["state"].as_array().expect("state");
            for (b, body) in bodies.iter().enumerate() {
                let ours = [
                    body.position.0,
                    body.position.1,
                    body.angle,
                    body.linvel.0,
                    body.linvel.1,
                    body.angvel,
                ];
                for (q, &v) in ours.iter().enumerate() {
                    let want = state[6 * b + q].as_f64().expect("value") as f32;
                    worst[q] = worst[q].max((v - want).abs());
                }
            }
            assert_eq!(scene.ground_contact(), [true, true], "seed {}", s["seed"]);
        }
        // Positions and angles to 1e-4, velocities to 1e-3.
        assert!(
            worst[..3].iter().all(|&e| e < 1e-4) && worst[3..].iter().all(|&e| e < 1e-3),
            "largest errors (x, y, angle, vx, vy, w): {worst:?}"
        );
    }
}
