//! The physics scene on rapier2d: terrain colliders, the walker's bodies, joints and motors,
//! contact flags and lidar. This is the only module that talks to rapier.

use rapier2d::prelude::*;

use super::constants::{
    ACT_DIM, DT, GRAVITY, HIP_LIMITS, HULL_DENSITY, HULL_FRICTION, HULL_POLYGON, KNEE_LIMITS,
    LEG_DENSITY, LEG_DOWN, LEG_FRICTION, LEG_H, LEG_W, MOTORS_TORQUE, SPEED_HIP, SPEED_KNEE,
    TERRAIN_FRICTION,
};
use super::projection;
use super::terrain::Terrain;

/// Box2D category of terrain (bit 0x0001).
const GROUND: Group = Group::GROUP_1;
/// Box2D category of robot parts (bit 0x0020).
const ROBOT: Group = Group::GROUP_6;

/// Solver settings of the scene, chosen on Gymnasium's recorded traces (docs/env-fidelity.md
/// has the trace error and speed of every setting tried).
///
/// How the scene models Box2D's step: rapier (`substeps` × `pgs_iterations`) solves the
/// velocities of contacts, motors and joints, with the joints' positional stiffness off; then
/// [`projection::project`] removes the joints' position errors (points and active limits) by
/// Box2D's non-linear Gauss-Seidel projection, leaving velocities alone. Box2D itself runs 180
/// velocity and 60 position iterations per step; its velocity solution is approached by
/// raising rapier's iterations, which is the main cost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsSettings {
    /// rapier substeps per 0.02 s step (`IntegrationParameters::num_solver_iterations`).
    pub substeps: usize,
    /// PGS iterations inside each substep. Few iterations leave a loaded joint or motor
    /// unconverged: the walker's collapse under zero action takes ~40 % longer at 2 than at
    /// Box2D's stiffness.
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
            substeps: 2,
            pgs_iterations: 30,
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

/// Box2D's position iterations per step in Gymnasium (`world.Step(1/FPS, 6·30, 2·30)`).
const PROJECTION_ITERATIONS: usize = 60;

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
    /// The upper legs' colliders.
    leg_colliders: [ColliderHandle; 2],
    /// The terrain's edge colliders, in surface order.
    edges: Vec<ColliderHandle>,
    /// Terrain colliders each foot touched after the previous step.
    foot_touching: [Vec<ColliderHandle>; 2],
    /// Spare buffer for the next step's contact set.
    touching_scratch: Vec<ColliderHandle>,
    ground_contact: [bool; 2],
    hull_contact: bool,
    motor_factor: f32,
    /// The next step's projection includes the feet's contacts with the start pad (set by
    /// [`Scene::start_on_ground`]).
    project_next_step: bool,
    /// The limit each joint holds in the current step (Box2D's rule, see `activate_limits`).
    limit_state: [projection::LimitState; 4],
}

impl Scene {
    /// Builds the world: one static segment per terrain edge, one static box per obstacle, and
    /// the walker's bodies in the states of `pose`, joined by its joints.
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
        let edges = terrain
            .points
            .windows(2)
            .map(|edge| {
                let (a, b) = (edge[0], edge[1]);
                let segment =
                    ColliderBuilder::segment(Vector::new(a.0, a.1), Vector::new(b.0, b.1));
                world.insert_collider(terrain_collider(segment), Some(ground))
            })
            .collect();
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
        let body = |pose: &BodyPose| {
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(pose.position.0, pose.position.1))
                .rotation(pose.angle)
                .linvel(Vector::new(pose.linvel.0, pose.linvel.1))
                .angvel(pose.angvel)
                .can_sleep(false)
                .ccd_enabled(true)
        };

        let hull = world.insert_body(body(&pose.hull));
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
        let mut leg_colliders = [hull_collider; 2];
        for (side, &i) in LEG_SIDES.iter().enumerate() {
            let hip_reference = i * HIP_REFERENCE;
            let (upper_pose, lower_pose) = (pose.legs[2 * side], pose.legs[2 * side + 1]);
            let upper = world.insert_body(body(&upper_pose));
            leg_colliders[side] = world.insert_collider(
                part(
                    ColliderBuilder::cuboid(LEG_W / 2.0, LEG_H / 2.0),
                    LEG_DENSITY,
                    LEG_FRICTION,
                ),
                Some(upper),
            );
            let lower = world.insert_body(body(&lower_pose));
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
            leg_colliders,
            edges,
            foot_touching: [Vec::new(), Vec::new()],
            touching_scratch: Vec::new(),
            ground_contact: [false; 2],
            hull_contact: false,
            motor_factor: settings.motor_factor,
            project_next_step: false,
            limit_state: [projection::LimitState::Inactive; 4],
        }
    }

    /// Marks both feet as standing on the terrain edges under them, as Box2D's contact
    /// listener has it after Gymnasium's reset step: both flags set, and each foot touching
    /// every edge its lowest corners' x range overlaps, so that lifting the foot clears the
    /// flag.
    pub fn start_on_ground(&mut self) {
        for side in 0..2 {
            let Some(collider) = self.world.colliders.get(self.feet[side]) else {
                unreachable!("scene colliders are never removed")
            };
            let aabb = collider.compute_aabb();
            let step = super::constants::TERRAIN_STEP;
            let first = (aabb.mins.x / step).floor().max(0.0) as usize;
            let last = ((aabb.maxs.x / step).floor().max(0.0) as usize).min(self.edges.len() - 1);
            self.foot_touching[side] = self.edges[first.min(last)..=last].to_vec();
            self.ground_contact[side] = true;
        }
        self.project_next_step = true;
    }

    /// Sets the motors from an action (docs/env-fidelity.md §1, "Actions"): the sign picks
    /// the target speed ±S_k, the magnitude the torque budget 80·min(|a|, 1); a = 0 leaves
    /// the joint passive.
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

    /// Advances the world by one env step (see [`PhysicsSettings`] for how) and updates the
    /// contact flags.
    pub fn step(&mut self) {
        self.activate_limits();
        // The first step's projection also holds the feet on the start pad, as Box2D's does;
        // the contacts are those at the start of the step.
        let start = std::mem::take(&mut self.project_next_step);
        let start_contacts = if start {
            self.ground_contacts_on_start_pad()
        } else {
            Vec::new()
        };
        self.world.step();
        // rapier's manifolds were computed at the start of this step, as Box2D's are.
        let contacts = if start {
            start_contacts
        } else {
            self.manifold_contacts()
        };
        self.project_joints(&contacts);
        self.update_contacts();
    }

    /// Box2D's limit rule: a joint's limit takes part in a step only if the joint is at or
    /// beyond it when the step starts; inside its range the joint moves freely for the whole
    /// step (a motor can carry it past the limit, to be pushed back in the next step). rapier
    /// would enforce the limit within the step, so the limit is switched on and off here.
    fn activate_limits(&mut self) {
        let angles = self.joints();
        for (k, &handle) in self.joints.iter().enumerate() {
            let [lower, upper] = if k % 2 == 0 { HIP_LIMITS } else { KNEE_LIMITS };
            let angle = angles[k].0;
            self.limit_state[k] = if angle <= lower {
                projection::LimitState::AtLower(lower)
            } else if angle >= upper {
                projection::LimitState::AtUpper(upper)
            } else {
                projection::LimitState::Inactive
            };
            let active = self.limit_state[k] != projection::LimitState::Inactive;
            if let Some(joint) = self.world.impulse_joints.get_mut(handle, true) {
                let axis = JointAxesMask::from(JointAxis::AngX);
                if active {
                    joint.data.set_limits(JointAxis::AngX, [lower, upper]);
                } else {
                    joint.data.limit_axes.remove(axis);
                }
            }
        }
    }

    /// The walker's five bodies, hull first, then the legs in Gymnasium's order.
    fn body_handles(&self) -> [RigidBodyHandle; 5] {
        [
            self.hull,
            self.legs[0],
            self.legs[1],
            self.legs[2],
            self.legs[3],
        ]
    }

    /// The projection's view of the walker's five bodies, in [`Scene::body_handles`] order.
    fn projection_bodies(&self) -> [projection::Body; 5] {
        self.body_handles().map(|h| {
            let Some(body) = self.world.bodies.get(h) else {
                unreachable!("scene bodies are never removed")
            };
            let props = &body.mass_properties().local_mprops;
            let com = body.center_of_mass();
            projection::Body {
                com: (com.x, com.y),
                angle: body.rotation().angle(),
                inv_mass: props.inv_mass,
                inv_inertia: props.inv_principal_inertia,
                local_com: (props.local_com.x, props.local_com.y),
            }
        })
    }

    /// The contacts of the lower legs with the flat start pad now, as Box2D's collision step
    /// hands them to the position solver at the start of the first step: each bottom corner
    /// within the skins of the ground; and for each terrain vertex under a foot's bottom face,
    /// the face point above the vertex (the edge on the lowest corner's side clips there) and
    /// the vertex against the face (the other edge takes the face as reference).
    fn ground_contacts_on_start_pad(&self) -> Vec<projection::GroundContact> {
        use projection::GroundContact::{OnGround, VertexOnFace};
        let bodies = self.projection_bodies();
        let (hw, hh) = (0.8 * LEG_W / 2.0, LEG_H / 2.0);
        let ground_y = super::constants::TERRAIN_HEIGHT;
        let step = super::constants::TERRAIN_STEP;
        let mut contacts = Vec::new();
        // Box2D's island meets the newest body's contacts first.
        for body in [4, 2] {
            for point in [(-hw, -hh), (hw, -hh)] {
                let contact = OnGround {
                    body,
                    point,
                    plane_point: (0.0, ground_y),
                    normal: (0.0, 1.0),
                };
                if contact.touching(&bodies) {
                    contacts.push(contact);
                }
            }
            let b = bodies[body];
            let (s, c) = b.angle.sin_cos();
            let world = |p: (f32, f32)| {
                let q = (p.0 - b.local_com.0, p.1 - b.local_com.1);
                (b.com.0 + q.0 * c - q.1 * s, b.com.1 + q.0 * s + q.1 * c)
            };
            let (left, right) = (world((-hw, -hh)), world((hw, -hh)));
            let first = (left.0.min(right.0) / step).ceil() as i32;
            let last = (left.0.max(right.0) / step).floor() as i32;
            for i in first..=last {
                let vertex = (i as f32 * step, ground_y);
                // Where the bottom face passes over the vertex, in the body frame.
                let t = (vertex.0 - left.0) / (right.0 - left.0);
                let above = (-hw + t * 2.0 * hw, -hh);
                let on_face = VertexOnFace {
                    body,
                    vertex,
                    face_point: (-hw, -hh),
                    face_normal: (0.0, -1.0),
                };
                if on_face.touching(&bodies) {
                    contacts.push(OnGround {
                        body,
                        point: above,
                        plane_point: (0.0, ground_y),
                        normal: (0.0, 1.0),
                    });
                    contacts.push(on_face);
                }
            }
        }
        contacts
    }

    /// The robot's contacts with the terrain from rapier's manifolds, in the ground-face form:
    /// each point fixed on the robot body, against the terrain's normal and surface there.
    fn manifold_contacts(&self) -> Vec<projection::GroundContact> {
        let mut contacts = Vec::new();
        let colliders = [
            (0, self.hull_collider),
            (1, self.leg_colliders[0]),
            (2, self.feet[0]),
            (3, self.leg_colliders[1]),
            (4, self.feet[1]),
        ];
        for (body, collider) in colliders {
            for pair in self.world.narrow_phase.contact_pairs_with(collider) {
                let robot_first = pair.collider1 == collider;
                let terrain = if robot_first {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let Some(terrain) = self.world.colliders.get(terrain) else {
                    continue;
                };
                let pose = terrain.position();
                for manifold in pair.manifolds() {
                    let local_n = if robot_first {
                        manifold.local_n2
                    } else {
                        manifold.local_n1
                    };
                    let n = pose.rotation.transform_vector(local_n);
                    for point in &manifold.points {
                        let (robot, ground) = if robot_first {
                            (point.local_p1, point.local_p2)
                        } else {
                            (point.local_p2, point.local_p1)
                        };
                        let g = pose * ground;
                        contacts.push(projection::GroundContact::OnGround {
                            body,
                            point: (robot.x, robot.y),
                            plane_point: (g.x, g.y),
                            normal: (n.x, n.y),
                        });
                    }
                }
            }
        }
        contacts
    }

    /// Closes the hip and knee joints by Box2D's position projection (with the given ground
    /// contacts) and moves the rapier bodies there, keeping their velocities.
    fn project_joints(&mut self, contacts: &[projection::GroundContact]) {
        let mut bodies = self.projection_bodies();
        // Box2D's island order: its depth-first search starts from the newest body (lower
        // leg +1) and meets the joints as knee(+1), hip(+1), hip(−1), knee(−1). Gauss-Seidel
        // results depend on the order.
        let limit = |k: usize| self.limit_state[k];
        let knee = |upper, lower, k| projection::PointJoint {
            a: upper,
            b: lower,
            anchor_a: (0.0, -LEG_H / 2.0),
            anchor_b: (0.0, LEG_H / 2.0),
            reference: 0.0,
            limit: limit(k),
        };
        let hip = |upper, k, i: f32| projection::PointJoint {
            a: 0,
            b: upper,
            anchor_a: (0.0, LEG_DOWN),
            anchor_b: (0.0, LEG_H / 2.0),
            reference: i * HIP_REFERENCE,
            limit: limit(k),
        };
        let joints = [
            knee(3, 4, 3),
            hip(3, 2, 1.0),
            hip(1, 0, -1.0),
            knee(1, 2, 1),
        ];
        projection::project(&mut bodies, &joints, contacts, PROJECTION_ITERATIONS);
        for (handle, b) in self.body_handles().into_iter().zip(bodies) {
            if let Some(body) = self.world.bodies.get_mut(handle) {
                let origin = b.origin();
                body.set_position(Pose::new(Vector::new(origin.0, origin.1), b.angle), true);
            }
        }
    }

    /// Applies Box2D's contact-listener semantics (docs/env-fidelity.md §1, "Contact flags"):
    /// a foot's flag is set when it starts touching any terrain collider and cleared when it
    /// stops touching one, the last event winning; begin events are applied before end events,
    /// as Box2D reports a newly touched edge before the one just left. Any hull contact ends
    /// the episode.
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
                    .filter(|pair| box2d_touching(pair))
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
            .any(box2d_touching);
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
        // No positional stiffness: rapier solves only the joint's velocity rows, and
        // `projection` removes the position error after the step, as Box2D does.
        .softness(SpringCoefficients::new(0.0, 1.0))
        .into();
    joint.local_frame1.rotation = Rotation::new(reference);
    joint
}

/// Box2D's touching test: a contact begins once the core shapes are within the two polygon
/// skins (2 × `b2_polygonRadius` = 0.02 m), when its manifold gets a point. rapier's own
/// "active" contacts start earlier (its prediction distance, and speculatively from the
/// velocities), which would end episodes before the hull touches.
fn box2d_touching(pair: &ContactPair) -> bool {
    pair.manifolds()
        .iter()
        .any(|m| m.points.iter().any(|p| p.dist <= BOX2D_TOUCHING_DISTANCE))
}

/// Core distance at which Box2D shapes touch, m.
const BOX2D_TOUCHING_DISTANCE: f32 = 0.02;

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
