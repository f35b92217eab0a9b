//! The physics scene on rapier2d: terrain colliders, the walker's bodies, joints and motors,
//! contact flags and lidar. This is the only module that talks to rapier.

use rapier2d::prelude::*;

use super::constants::{
    ACT_DIM, DT, GRAVITY, HIP_LIMITS, HULL_DENSITY, HULL_FRICTION, HULL_POLYGON, KNEE_LIMITS,
    LEG_DENSITY, LEG_DOWN, LEG_FRICTION, LEG_H, LEG_W, MOTORS_TORQUE, SPEED_HIP, SPEED_KNEE,
    TERRAIN_FRICTION,
};
use super::terrain::Terrain;

/// Box2D category of terrain (bit 0x0001).
const GROUND: Group = Group::GROUP_1;
/// Box2D category of robot parts (bit 0x0020).
const ROBOT: Group = Group::GROUP_6;

/// Solver settings of the scene. The defaults reproduce Box2D's rigid joints and motors closely
/// enough for the env tests (env-spec.md §11) at the lowest cost measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsSettings {
    /// rapier substeps per 0.02 s step (`IntegrationParameters::num_solver_iterations`).
    pub substeps: usize,
    /// PGS iterations inside each substep; one lets a loaded motor drift (stack-notes §1.3).
    pub pgs_iterations: usize,
    /// Damping factor of the velocity motors; large values approach Box2D's rigid motor.
    pub motor_factor: f32,
    /// Contact skin on terrain colliders in metres: Box2D keeps resting shapes about 0.015 m
    /// apart (two 0.01 m polygon skins minus 0.005 m slop), which sets the hull's height.
    pub terrain_skin: f32,
}

impl Default for PhysicsSettings {
    fn default() -> Self {
        PhysicsSettings {
            substeps: 4,
            pgs_iterations: 2,
            motor_factor: 1.0e5,
            terrain_skin: 0.015,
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

/// A body's position (origin, metres) and angle (radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    /// Body origin.
    pub position: (f32, f32),
    /// Rotation.
    pub angle: f32,
}

/// The poses the walker's bodies start from: the hull and the legs in Gymnasium's order,
/// upper(−1), lower(−1), upper(+1), lower(+1). Joints need not be satisfied: the solver pulls
/// violated joints together at a bounded speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartPose {
    /// Hull pose.
    pub hull: BodyPose,
    /// Leg poses.
    pub legs: [BodyPose; 4],
}

impl StartPose {
    /// A pose with every joint satisfied, from the hull pose and the joint angles
    /// `[hip0, knee0, hip1, knee1]` in Box2D's convention.
    pub fn assembled(hull: (f32, f32), hull_angle: f32, joints: [f32; 4]) -> StartPose {
        let mut legs = [BodyPose {
            position: hull,
            angle: hull_angle,
        }; 4];
        for (side, &i) in LEG_SIDES.iter().enumerate() {
            let hip_anchor = transform(hull, hull_angle, (0.0, LEG_DOWN));
            let upper_angle = hull_angle + i * HIP_REFERENCE + joints[2 * side];
            let upper_centre = transform(hip_anchor, upper_angle, (0.0, -LEG_H / 2.0));
            let knee_anchor = transform(upper_centre, upper_angle, (0.0, -LEG_H / 2.0));
            let lower_angle = upper_angle + joints[2 * side + 1];
            let lower_centre = transform(knee_anchor, lower_angle, (0.0, -LEG_H / 2.0));
            legs[2 * side] = BodyPose {
                position: upper_centre,
                angle: upper_angle,
            };
            legs[2 * side + 1] = BodyPose {
                position: lower_centre,
                angle: lower_angle,
            };
        }
        StartPose {
            hull: BodyPose {
                position: hull,
                angle: hull_angle,
            },
            legs,
        }
    }
}

impl StartPose {
    /// Lowest point of the two lower legs' boxes (the feet).
    pub fn lowest_foot_point(&self) -> f32 {
        [self.legs[1], self.legs[3]]
            .iter()
            .flat_map(|leg| {
                let (hw, hh) = (0.8 * LEG_W / 2.0, LEG_H / 2.0);
                [(-hw, -hh), (hw, -hh)].map(|c| transform(leg.position, leg.angle, c).1)
            })
            .fold(f32::INFINITY, f32::min)
    }

    /// The same pose moved vertically by `dy`.
    pub fn raised(mut self, dy: f32) -> StartPose {
        self.hull.position.1 += dy;
        for leg in &mut self.legs {
            leg.position.1 += dy;
        }
        self
    }
}

/// Magnitude of the hips' reference angle: the upper legs are assembled tilted by ±0.05 rad.
const HIP_REFERENCE: f32 = 0.05;

/// Which leg a part belongs to: the i = −1 leg (observation "leg 0") or the i = +1 leg.
const LEG_SIDES: [f32; 2] = [-1.0, 1.0];

/// The physics world of one episode.
pub struct Scene {
    world: PhysicsWorld,
    hull: RigidBodyHandle,
    /// Bodies in Gymnasium's list order: upper(−1), lower(−1), upper(+1), lower(+1).
    legs: [RigidBodyHandle; 4],
    joints: [ImpulseJointHandle; 4],
    /// Reference angles of the joints (θ_child − θ_parent at assembly).
    reference: [f32; 4],
    hull_collider: ColliderHandle,
    feet: [ColliderHandle; 2],
    /// Terrain colliders each foot touched after the previous step.
    foot_touching: [Vec<ColliderHandle>; 2],
    /// Spare buffer for the next step's contact set.
    touching_scratch: Vec<ColliderHandle>,
    ground_contact: [bool; 2],
    hull_contact: bool,
    motor_factor: f32,
}

impl Scene {
    /// Builds the world: one static segment per terrain edge, one static box per obstacle, and
    /// the walker assembled in `pose` with every joint consistent.
    pub fn build(terrain: &Terrain, pose: &StartPose, settings: &PhysicsSettings) -> Scene {
        let mut world = PhysicsWorld {
            gravity: Vector::new(0.0, GRAVITY),
            ..PhysicsWorld::default()
        };
        let params = &mut world.integration_parameters;
        params.dt = DT;
        params.num_solver_iterations = settings.substeps;
        params.num_internal_pgs_iterations = settings.pgs_iterations;

        let ground = world.insert_body(RigidBodyBuilder::fixed());
        let terrain_groups = InteractionGroups::new(GROUND, Group::ALL, InteractionTestMode::And);
        let terrain_collider = |shape: ColliderBuilder| {
            shape
                .friction(TERRAIN_FRICTION)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution(0.0)
                .contact_skin(settings.terrain_skin)
                .collision_groups(terrain_groups)
        };
        // One collider per edge: a foot crossing from one edge to the next gets a begin event on
        // the new edge before the end event on the old, which the contact flags depend on.
        for edge in terrain.points.windows(2) {
            let (a, b) = (edge[0], edge[1]);
            let segment = ColliderBuilder::segment(Vector::new(a.0, a.1), Vector::new(b.0, b.1));
            world.insert_collider(terrain_collider(segment), Some(ground));
        }
        for obstacle in &terrain.obstacles {
            let half = (
                (obstacle.max.0 - obstacle.min.0) / 2.0,
                (obstacle.max.1 - obstacle.min.1) / 2.0,
            );
            let centre = Vector::new(obstacle.min.0 + half.0, obstacle.min.1 + half.1);
            let cuboid = ColliderBuilder::cuboid(half.0, half.1).translation(centre);
            world.insert_collider(terrain_collider(cuboid), Some(ground));
        }

        let robot_groups = InteractionGroups::new(ROBOT, GROUND, InteractionTestMode::And);
        let part = |shape: ColliderBuilder, density: f32, friction: f32| {
            shape
                .density(density)
                .friction(friction)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution(0.0)
                .collision_groups(robot_groups)
        };
        // Box2D wakes the bodies every step through the motor setters; never sleeping is the
        // same behaviour.
        let body = |position: (f32, f32), angle: f32| {
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(position.0, position.1))
                .rotation(angle)
                .can_sleep(false)
                .ccd_enabled(true)
        };

        let hull = world.insert_body(body(pose.hull.position, pose.hull.angle));
        let hull_points: Vec<Vector> = HULL_POLYGON
            .iter()
            .map(|&(x, y)| Vector::new(x, y))
            .collect();
        // The hull polygon is a fixed convex constant, so this cannot fail.
        let hull_shape = ColliderBuilder::convex_polyline(hull_points)
            .unwrap_or_else(|| unreachable!("the hull polygon is convex"));
        let hull_collider =
            world.insert_collider(part(hull_shape, HULL_DENSITY, HULL_FRICTION), Some(hull));

        let mut legs = [hull; 4];
        let mut joints = Vec::with_capacity(4);
        let mut reference = [0.0; 4];
        let mut feet = [hull_collider; 2];
        for (side, &i) in LEG_SIDES.iter().enumerate() {
            let hip_reference = i * HIP_REFERENCE;
            let (upper_pose, lower_pose) = (pose.legs[2 * side], pose.legs[2 * side + 1]);
            let upper = world.insert_body(body(upper_pose.position, upper_pose.angle));
            world.insert_collider(
                part(
                    ColliderBuilder::cuboid(LEG_W / 2.0, LEG_H / 2.0),
                    LEG_DENSITY,
                    LEG_FRICTION,
                ),
                Some(upper),
            );
            let lower = world.insert_body(body(lower_pose.position, lower_pose.angle));
            feet[side] = world.insert_collider(
                part(
                    ColliderBuilder::cuboid(0.8 * LEG_W / 2.0, LEG_H / 2.0),
                    LEG_DENSITY,
                    LEG_FRICTION,
                ),
                Some(lower),
            );
            legs[2 * side] = upper;
            legs[2 * side + 1] = lower;

            let hip = revolute(
                (0.0, LEG_DOWN),
                (0.0, LEG_H / 2.0),
                hip_reference,
                HIP_LIMITS,
                settings.motor_factor,
            );
            joints.push(world.insert_impulse_joint(hull, upper, hip));
            reference[2 * side] = hip_reference;
            let knee = revolute(
                (0.0, -LEG_H / 2.0),
                (0.0, LEG_H / 2.0),
                0.0,
                KNEE_LIMITS,
                settings.motor_factor,
            );
            joints.push(world.insert_impulse_joint(upper, lower, knee));
        }

        Scene {
            world,
            hull,
            legs,
            joints: [joints[0], joints[1], joints[2], joints[3]],
            reference,
            hull_collider,
            feet,
            foot_touching: [Vec::new(), Vec::new()],
            touching_scratch: Vec::new(),
            ground_contact: [false; 2],
            hull_contact: false,
            motor_factor: settings.motor_factor,
        }
    }

    /// Gives the hull a horizontal push: a force of `fx` newtons acting for one step, applied
    /// as the equivalent impulse because rapier forces persist across steps.
    pub fn push_hull(&mut self, fx: f32) {
        if let Some(hull) = self.world.bodies.get_mut(self.hull) {
            hull.apply_impulse(Vector::new(fx * DT, 0.0), true);
        }
    }

    /// Sets the motors from an action (env-spec.md §3.2): the sign picks the target speed
    /// ±S_k, the magnitude the torque budget 80·min(|a|, 1); a = 0 leaves the joint passive.
    pub fn set_motors(&mut self, action: &[f32; ACT_DIM]) {
        for (k, &a) in action.iter().enumerate() {
            let speed = if k % 2 == 0 { SPEED_HIP } else { SPEED_KNEE };
            let target = speed * sign(a);
            let torque = MOTORS_TORQUE * a.abs().min(1.0);
            if let Some(joint) = self.world.impulse_joints.get_mut(self.joints[k], true) {
                joint
                    .data
                    .set_motor_velocity(JointAxis::AngX, target, self.motor_factor)
                    .set_motor_max_force(JointAxis::AngX, torque);
            }
        }
    }

    /// Advances the world by one env step and updates the contact flags.
    pub fn step(&mut self) {
        self.world.step();
        self.update_contacts();
    }

    /// Applies Box2D's contact-listener semantics (env-spec.md §8): a foot's flag is set when it
    /// starts touching any terrain collider and cleared when it stops touching one, the last
    /// event winning; begin events are applied before end events, as Box2D reports a newly
    /// touched edge before the one just left. Any hull contact ends the episode.
    fn update_contacts(&mut self) {
        let narrow = &self.world.narrow_phase;
        for side in 0..2 {
            let foot = self.feet[side];
            // Reuse last step's buffer: the contact sets are tiny and this runs every step.
            let mut now = std::mem::take(&mut self.touching_scratch);
            now.clear();
            now.extend(
                narrow
                    .contact_pairs_with(foot)
                    .filter(|pair| pair.has_any_active_contact())
                    .map(|pair| {
                        if pair.collider1 == foot {
                            pair.collider2
                        } else {
                            pair.collider1
                        }
                    }),
            );
            let before = &self.foot_touching[side];
            if now.iter().any(|c| !before.contains(c)) {
                self.ground_contact[side] = true;
            }
            if before.iter().any(|c| !now.contains(c)) {
                self.ground_contact[side] = false;
            }
            self.touching_scratch = std::mem::replace(&mut self.foot_touching[side], now);
        }
        self.hull_contact = narrow
            .contact_pairs_with(self.hull_collider)
            .any(|pair| pair.has_any_active_contact());
    }

    /// The hull's state.
    pub fn hull(&self) -> BodyState {
        self.body_state(self.hull)
    }

    /// The legs' states in Gymnasium's order: upper(−1), lower(−1), upper(+1), lower(+1).
    pub fn legs(&self) -> [BodyState; 4] {
        self.legs.map(|h| self.body_state(h))
    }

    fn body_state(&self, handle: RigidBodyHandle) -> BodyState {
        let Some(body) = self.world.bodies.get(handle) else {
            unreachable!("scene bodies are never removed")
        };
        let p = body.translation();
        let v = body.linvel();
        BodyState {
            position: (p.x, p.y),
            angle: body.rotation().angle(),
            linvel: (v.x, v.y),
            angvel: body.angvel(),
        }
    }

    /// Joint angles and speeds `[(angle, speed); 4]` in Box2D's convention: angle = θ_child −
    /// θ_parent − reference (wrapped to (-π, π]), speed = ω_child − ω_parent.
    pub fn joints(&self) -> [(f32, f32); 4] {
        let hull = self.hull();
        let legs = self.legs();
        let parents = [hull, legs[0], hull, legs[2]];
        let children = [legs[0], legs[1], legs[2], legs[3]];
        std::array::from_fn(|k| {
            let angle = wrap_angle(children[k].angle - parents[k].angle - self.reference[k]);
            (angle, children[k].angvel - parents[k].angvel)
        })
    }

    /// Ground-contact flags of the two lower legs.
    pub fn ground_contact(&self) -> [bool; 2] {
        self.ground_contact
    }

    /// How many terrain colliders each lower leg touched in the last step (the flags follow
    /// begin/end events, so a flag can read 0 while this is positive).
    pub fn foot_touch_counts(&self) -> [usize; 2] {
        [self.foot_touching[0].len(), self.foot_touching[1].len()]
    }

    /// Whether the hull touched the terrain in the last step (the fall condition).
    pub fn hull_contact(&self) -> bool {
        self.hull_contact
    }

    /// Casts a ray from `origin` along `dir` against the terrain colliders with rapier's query
    /// pipeline and returns the hit fraction (1.0 without a hit). The lidar computes the same
    /// thing analytically ([`super::lidar`]); this is its reference in tests.
    pub fn cast_terrain_ray(&self, origin: (f32, f32), dir: (f32, f32)) -> f32 {
        let pipeline = self
            .world
            .query_pipeline_with_filter(QueryFilter::only_fixed());
        let ray = Ray::new(Vector::new(origin.0, origin.1), Vector::new(dir.0, dir.1));
        pipeline
            .cast_ray(&ray, 1.0, true)
            .map_or(1.0, |(_, toi)| toi)
    }

    /// World-space polygons of the robot's parts in draw order: legs[0..3], then the hull.
    pub fn body_polygons(&self) -> Vec<Vec<(f32, f32)>> {
        let half_widths = [
            LEG_W / 2.0,
            0.8 * LEG_W / 2.0,
            LEG_W / 2.0,
            0.8 * LEG_W / 2.0,
        ];
        let mut polygons: Vec<Vec<(f32, f32)>> = self
            .legs()
            .iter()
            .zip(half_widths)
            .map(|(leg, hw)| {
                let hh = LEG_H / 2.0;
                [(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)]
                    .iter()
                    .map(|&p| transform(leg.position, leg.angle, p))
                    .collect()
            })
            .collect();
        let hull = self.hull();
        polygons.push(
            HULL_POLYGON
                .iter()
                .map(|&p| transform(hull.position, hull.angle, p))
                .collect(),
        );
        polygons
    }
}

/// A revolute joint between two bodies. The reference angle goes into the first body's joint
/// frame so that rapier's angle, limits and motor use Box2D's convention.
fn revolute(
    anchor1: (f32, f32),
    anchor2: (f32, f32),
    reference: f32,
    limits: [f32; 2],
    motor_factor: f32,
) -> GenericJoint {
    let mut joint: GenericJoint = RevoluteJointBuilder::new()
        .local_anchor1(Vector::new(anchor1.0, anchor1.1))
        .local_anchor2(Vector::new(anchor2.0, anchor2.1))
        .limits(limits)
        .motor_model(MotorModel::AccelerationBased)
        .motor_velocity(0.0, motor_factor)
        .motor_max_force(0.0)
        .contacts_enabled(false)
        .into();
    joint.local_frame1.rotation = Rotation::new(reference);
    joint
}

/// `origin + R(angle) · local`.
fn transform(origin: (f32, f32), angle: f32, local: (f32, f32)) -> (f32, f32) {
    let (s, c) = angle.sin_cos();
    (
        origin.0 + local.0 * c - local.1 * s,
        origin.1 + local.0 * s + local.1 * c,
    )
}

/// Wraps an angle to (-π, π].
pub(crate) fn wrap_angle(a: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    let mut a = a % two_pi;
    if a > std::f32::consts::PI {
        a -= two_pi;
    } else if a <= -std::f32::consts::PI {
        a += two_pi;
    }
    a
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
        Scene::build(&terrain, &pose, &PhysicsSettings::default())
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
}
