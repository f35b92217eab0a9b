//! The world step of Box2D 2.3 (`b2World::Step`, `b2Island`, `b2ContactManager`), for a world
//! of static terrain shapes and dynamic one-polygon bodies joined by revolute joints, whose
//! bodies collide only with the terrain (the walker's collision filter).
//!
//! One step, in Box2D's order:
//! 1. **Collide**: every contact whose fattened boxes still overlap gets its manifold at the
//!    current poses (impulses carried over by feature), and reports begin/end-touching
//!    events; the others are destroyed.
//! 2. **Solve** the island of awake bodies: gravity into the velocities, the contact
//!    constraints built and warm-started, the joints' velocity rows initialised, then
//!    `velocity_iterations` passes (joints, then contacts); positions integrated (at most
//!    2 m and 90° per step); then up to `position_iterations` position passes (contacts,
//!    then joints), stopping once all are within their slops. Constraint order follows
//!    Box2D's depth-first island search from the newest body, each body's contacts and
//!    joints newest first.
//! 3. **Broad phase**: a body whose swept box leaves its fattened box (0.1 m margin, plus
//!    twice the step's displacement ahead) gets a new one, and new overlaps become contacts.
//! 4. **Time of impact** (continuous physics): for each contact, the time in the step at
//!    which the body, moving from its start pose to its end pose, first comes within the
//!    target distance of the static shape; the earliest event moves that body back there,
//!    re-collides its contacts, pushes it out (20 position passes at Baumgarte 0.75), solves
//!    its contacts' velocities alone (no joints, no warm start) and moves it on for the rest
//!    of the step; repeated until no event is left (at most 8 per contact).
//!
//! Sources: Box2D 2.3's manual and headers for the method and its constants; E. Catto's GDC
//! talks (2005-2013) for the solver, contacts and continuous collision.

use super::collide::{self, LINEAR_SLOP, Manifold};
use super::contact::{BAUMGARTE, BodyMass, ContactConstraint, SolverBody, TOI_BAUMGARTE};
use super::joint::RevoluteJoint;
use super::lanes::{LANES, Lanes};
use super::math::{Transform, Vec2};
use super::shape::{Aabb, POLYGON_RADIUS, Polygon, edge_aabb};
use super::toi::{Proxy, Sweep, ToiState, time_of_impact};

/// Box2D's `b2_aabbExtension`: margin of a proxy's fattened box, m.
const AABB_EXTENSION: f32 = 0.1;
/// Box2D's `b2_aabbMultiplier`: how far ahead of its motion a fattened box reaches.
const AABB_MULTIPLIER: f32 = 2.0;
/// Box2D's `b2_maxTranslation` per step, m.
const MAX_TRANSLATION: f32 = 2.0;
/// Box2D's `b2_maxRotation` per step, rad.
const MAX_ROTATION: f32 = 0.5 * std::f32::consts::PI;
/// Box2D's `b2_maxSubSteps`: time-of-impact events per contact and step.
const MAX_SUB_STEPS: u32 = 8;
/// Position passes of a time-of-impact sub-step.
const TOI_POSITION_ITERATIONS: usize = 20;

/// How the world steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StepSettings {
    pub dt: f32,
    pub gravity: Vec2,
    pub velocity_iterations: usize,
    pub position_iterations: usize,
    /// Box2D's continuous physics (time-of-impact sub-steps).
    pub continuous: bool,
    /// Box2D's sleeping: once every body has moved slower than the sleep tolerances for
    /// [`TIME_TO_SLEEP`] and the position passes converged, the world falls asleep.
    pub allow_sleep: bool,
}

/// Box2D's `b2_linearSleepTolerance`, m/s.
const LINEAR_SLEEP_TOLERANCE: f32 = 0.01;
/// Box2D's `b2_angularSleepTolerance` (2°), rad/s.
const ANGULAR_SLEEP_TOLERANCE: f32 = 2.0 / 180.0 * std::f32::consts::PI;
/// Box2D's `b2_timeToSleep`, s.
const TIME_TO_SLEEP: f32 = 0.5;

/// A static terrain shape.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum StaticShape {
    /// A two-sided segment without neighbour vertices.
    Edge(Vec2, Vec2),
    /// A convex polygon in world coordinates.
    Polygon(Polygon),
}

#[derive(Debug, Clone)]
struct Static {
    shape: StaticShape,
    friction: f32,
    fat: Aabb,
    proxy: Proxy,
    /// The start of the static sweep's interval (Box2D advances static sweeps too).
    alpha0: f32,
}

#[derive(Debug, Clone)]
struct Body {
    polygon: Polygon,
    proxy: Proxy,
    friction: f32,
    mass: BodyMass,
    sweep: Sweep,
    xf: Transform,
    v: Vec2,
    w: f32,
    force: Vec2,
    fat: Aabb,
    moved: bool,
}

impl Body {
    fn synchronize_transform(&mut self) {
        self.xf = self.mass.transform(self.sweep.c, self.sweep.a);
    }

    /// Box2D's `b2Body::Advance`: the sweep's start moved to `alpha`, the body put there.
    fn advance(&mut self, alpha: f32) {
        self.sweep.advance(alpha);
        self.sweep.c = self.sweep.c0;
        self.sweep.a = self.sweep.a0;
        self.synchronize_transform();
    }

    /// Refits the fattened box around the motion from the sweep's start to the current pose.
    fn synchronize_fixture(&mut self) {
        let xf1 = self.mass.transform(self.sweep.c0, self.sweep.a0);
        let aabb = self.polygon.aabb(&xf1).union(&self.polygon.aabb(&self.xf));
        if self.fat.contains(&aabb) {
            return;
        }
        let mut fat = aabb.grown(AABB_EXTENSION);
        let d = AABB_MULTIPLIER * (self.xf.p - xf1.p);
        if d.x < 0.0 {
            fat.lower.x += d.x;
        } else {
            fat.upper.x += d.x;
        }
        if d.y < 0.0 {
            fat.lower.y += d.y;
        } else {
            fat.upper.y += d.y;
        }
        self.fat = fat;
        self.moved = true;
    }
}

#[derive(Debug, Clone)]
struct Contact {
    shape: usize,
    body: usize,
    friction: f32,
    manifold: Manifold,
    touching: bool,
    enabled: bool,
    /// The cached time of impact in this step, if computed.
    toi: Option<f32>,
    toi_count: u32,
}

/// A time-of-impact sub-step's island between its position and velocity passes: the body,
/// its state in the solver (the island's contacts act on solver body 0), and the rest of the
/// step, s.
#[derive(Debug, Clone)]
struct ToiIsland {
    body: usize,
    solver: [SolverBody; 1],
    h: f32,
}

/// A change in whether a body touches a terrain shape, in the order Box2D reports them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ContactEvent {
    pub body: usize,
    pub shape: usize,
    /// `true`: began touching; `false`: stopped.
    pub begin: bool,
}

/// Static shapes, bodies, joints and contacts.
#[derive(Debug, Clone)]
pub(crate) struct World {
    settings: StepSettings,
    statics: Vec<Static>,
    bodies: Vec<Body>,
    joints: Vec<RevoluteJoint>,
    /// Newest first, as Box2D's contact list.
    contacts: Vec<Contact>,
    new_fixtures: bool,
    /// `1 / dt` of the previous step (0 before the first), for the warm start's ratio.
    inv_dt0: f32,
    events: Vec<ContactEvent>,
    /// `false` once the world has fallen asleep (only with `allow_sleep`).
    awake: bool,
    /// How long each body has moved slower than the sleep tolerances, s.
    sleep_times: Vec<f32>,
    // Reused buffers.
    solver_bodies: Vec<SolverBody>,
    masses: Vec<BodyMass>,
    constraints: Vec<ContactConstraint>,
    island_contacts: Vec<usize>,
    island_joints: Vec<usize>,
}

impl World {
    /// An empty world.
    pub fn new(settings: StepSettings) -> World {
        World {
            settings,
            statics: Vec::new(),
            bodies: Vec::new(),
            joints: Vec::new(),
            contacts: Vec::new(),
            new_fixtures: false,
            inv_dt0: 0.0,
            events: Vec::new(),
            awake: true,
            sleep_times: Vec::new(),
            solver_bodies: Vec::new(),
            masses: Vec::new(),
            constraints: Vec::new(),
            island_contacts: Vec::new(),
            island_joints: Vec::new(),
        }
    }

    /// Adds a static shape; shapes count as created in the order added.
    pub fn add_static(&mut self, shape: StaticShape, friction: f32) -> usize {
        let (aabb, vertices) = match &shape {
            StaticShape::Edge(v1, v2) => (edge_aabb(*v1, *v2), vec![*v1, *v2]),
            StaticShape::Polygon(p) => (p.aabb(&Transform::IDENTITY), p.vertices.clone()),
        };
        self.statics.push(Static {
            shape,
            friction,
            fat: aabb.grown(AABB_EXTENSION),
            proxy: Proxy::new(&vertices, POLYGON_RADIUS),
            alpha0: 0.0,
        });
        self.new_fixtures = true;
        self.statics.len() - 1
    }

    /// Adds a dynamic body with one polygon at origin `position` and `angle`, at rest.
    pub fn add_body(
        &mut self,
        polygon: Polygon,
        density: f32,
        friction: f32,
        position: Vec2,
        angle: f32,
    ) -> usize {
        let data = polygon.mass(density);
        let mass = 0.0 + data.mass;
        let inv_mass = 1.0 / mass;
        let weighted = mass * data.center;
        let local_center = inv_mass * weighted;
        let inertia = data.inertia - mass * super::math::dot(local_center, local_center);
        let body_mass = BodyMass {
            inv_mass,
            inv_inertia: 1.0 / inertia,
            local_center,
        };
        let xf = Transform::new(position, angle);
        let c = xf.apply(local_center);
        let sweep = Sweep {
            local_center,
            c0: c,
            c,
            a0: angle,
            a: angle,
            alpha0: 0.0,
        };
        let fat = polygon.aabb(&xf).grown(AABB_EXTENSION);
        let proxy = Proxy::new(&polygon.vertices, POLYGON_RADIUS);
        self.bodies.push(Body {
            polygon,
            proxy,
            friction,
            mass: body_mass,
            sweep,
            xf,
            v: Vec2::ZERO,
            w: 0.0,
            force: Vec2::ZERO,
            fat,
            moved: true,
        });
        self.sleep_times.push(0.0);
        self.new_fixtures = true;
        self.bodies.len() - 1
    }

    /// Sets body `b`'s velocity (of its centre of mass) and angular velocity.
    pub fn set_velocity(&mut self, b: usize, v: Vec2, w: f32) {
        self.bodies[b].v = v;
        self.bodies[b].w = w;
    }

    /// Adds a joint; returns its index.
    pub fn add_joint(&mut self, joint: RevoluteJoint) -> usize {
        self.joints.push(joint);
        self.joints.len() - 1
    }

    /// The joint `k`, to set its motor.
    pub fn joint_mut(&mut self, k: usize) -> &mut RevoluteJoint {
        &mut self.joints[k]
    }

    /// The joint `k`.
    pub fn joint(&self, k: usize) -> &RevoluteJoint {
        &self.joints[k]
    }

    /// Adds `force` (N, at the centre of mass) to body `b` for the next step.
    pub fn apply_force_to_center(&mut self, b: usize, force: Vec2) {
        self.wake();
        self.bodies[b].force += force;
    }

    /// Box2D's `ApplyLinearImpulse` (waking the body): `impulse` (N·s) at world point
    /// `point` changes body `b`'s velocity at once, `Δv = impulse / m` and
    /// `Δω = (point − centre) × impulse / I`.
    pub fn apply_linear_impulse(&mut self, b: usize, impulse: Vec2, point: Vec2) {
        self.wake();
        let body = &mut self.bodies[b];
        body.v += body.mass.inv_mass * impulse;
        body.w += body.mass.inv_inertia * super::math::cross(point - body.sweep.c, impulse);
    }

    /// Whether the world is awake: always, unless `allow_sleep` let it fall asleep.
    pub fn is_awake(&self) -> bool {
        self.awake
    }

    /// Box2D's `SetAwake(true)`: a sleeping world wakes with every sleep timer at 0.
    fn wake(&mut self) {
        if !self.awake {
            self.awake = true;
            self.sleep_times.fill(0.0);
        }
    }

    /// Body `b`'s origin.
    pub fn position(&self, b: usize) -> Vec2 {
        self.bodies[b].xf.p
    }

    /// Body `b`'s angle (not wrapped).
    pub fn angle(&self, b: usize) -> f32 {
        self.bodies[b].sweep.a
    }

    /// Body `b`'s linear velocity (of its centre of mass) and angular velocity.
    pub fn velocity(&self, b: usize) -> (Vec2, f32) {
        (self.bodies[b].v, self.bodies[b].w)
    }

    /// Body `b`'s transform.
    pub fn transform(&self, b: usize) -> Transform {
        self.bodies[b].xf
    }

    /// The events of the last step, in the order they occurred.
    pub fn events(&self) -> &[ContactEvent] {
        &self.events
    }

    /// How many terrain shapes body `b` touches now.
    pub fn touching_count(&self, b: usize) -> usize {
        self.contacts
            .iter()
            .filter(|c| c.body == b && c.touching)
            .count()
    }

    /// Advances the world by one step (see the module documentation). A sleeping world
    /// stays where it is: no contact is updated and nothing moves.
    pub fn step(&mut self) {
        if !self.awake {
            self.events.clear();
            self.finish_step();
            return;
        }
        self.begin_step();
        for _ in 0..self.settings.velocity_iterations {
            self.velocity_pass();
        }
        self.end_step();
    }

    /// The step up to the velocity passes: collide, build the island, integrate gravity,
    /// initialise and warm-start the constraints.
    fn begin_step(&mut self) {
        self.events.clear();
        if self.new_fixtures {
            self.find_new_contacts();
            self.new_fixtures = false;
        }
        let dt_ratio = self.inv_dt0 * self.settings.dt;
        self.collide();
        self.init_solve(dt_ratio);
    }

    /// The step after the velocity passes: positions, broad phase, time of impact.
    fn end_step(&mut self) {
        self.finish_solve();
        if self.settings.continuous && self.awake {
            self.solve_toi();
        }
        self.finish_step();
    }

    /// The very end of a step: its length kept for the next warm start, forces cleared.
    fn finish_step(&mut self) {
        self.inv_dt0 = 1.0 / self.settings.dt;
        for b in &mut self.bodies {
            b.force = Vec2::ZERO;
        }
    }

    /// One velocity pass over the island: the joints, then the contacts.
    #[inline]
    fn velocity_pass(&mut self) {
        let h = self.settings.dt;
        let bodies = &mut self.solver_bodies;
        for &k in &self.island_joints {
            self.joints[k].solve_velocity(bodies, h);
        }
        for c in &mut self.constraints {
            c.solve_velocity(bodies);
        }
    }

    /// The bodies of the island's joints, in solving order.
    fn island_joint_bodies(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let joints = &self.joints;
        self.island_joints
            .iter()
            .map(|&k| (joints[k].a, joints[k].b))
    }

    /// Re-collides every contact, destroying those whose fattened boxes no longer overlap.
    fn collide(&mut self) {
        let mut i = 0;
        while i < self.contacts.len() {
            let c = &self.contacts[i];
            if !self.statics[c.shape].fat.overlaps(&self.bodies[c.body].fat) {
                let c = self.contacts.remove(i);
                if c.touching {
                    self.events.push(ContactEvent {
                        body: c.body,
                        shape: c.shape,
                        begin: false,
                    });
                }
                continue;
            }
            self.update_contact(i);
            i += 1;
        }
    }

    /// Box2D's `b2Contact::Update`: the manifold at the current poses, impulses carried
    /// over by feature, and the touching events.
    fn update_contact(&mut self, i: usize) {
        let c = &self.contacts[i];
        let body = &self.bodies[c.body];
        let mut manifold = match &self.statics[c.shape].shape {
            StaticShape::Edge(v1, v2) => collide::edge_polygon(*v1, *v2, &body.polygon, &body.xf),
            StaticShape::Polygon(p) => {
                collide::polygons(p, &Transform::IDENTITY, &body.polygon, &body.xf)
            }
        };
        let old = c.manifold;
        for point in &mut manifold.points[..manifold.count] {
            if let Some(o) = old.points[..old.count].iter().find(|o| o.id == point.id) {
                point.normal_impulse = o.normal_impulse;
                point.tangent_impulse = o.tangent_impulse;
            }
        }
        let touching = manifold.count > 0;
        let c = &mut self.contacts[i];
        let was = c.touching;
        c.enabled = true;
        c.manifold = manifold;
        c.touching = touching;
        if touching != was {
            self.events.push(ContactEvent {
                body: c.body,
                shape: c.shape,
                begin: touching,
            });
        }
    }

    /// New contacts for every moved body's fattened box that overlaps a static shape's,
    /// created in Box2D's pair order (static shape, then body, by creation) and each put at
    /// the front of the contact list.
    fn find_new_contacts(&mut self) {
        let mut pairs = Vec::new();
        for (b, body) in self.bodies.iter_mut().enumerate() {
            if !std::mem::take(&mut body.moved) {
                continue;
            }
            for (s, shape) in self.statics.iter().enumerate() {
                if shape.fat.overlaps(&body.fat)
                    && !self.contacts.iter().any(|c| c.shape == s && c.body == b)
                {
                    pairs.push((s, b));
                }
            }
        }
        pairs.sort_unstable();
        for (shape, body) in pairs {
            let friction = (self.statics[shape].friction * self.bodies[body].friction).sqrt();
            self.contacts.insert(
                0,
                Contact {
                    shape,
                    body,
                    friction,
                    manifold: Manifold::EMPTY,
                    touching: false,
                    enabled: true,
                    toi: None,
                    toi_count: 0,
                },
            );
        }
    }

    /// The island's contacts and joints in Box2D's order: a depth-first search from the
    /// newest body, each body's touching contacts and then its joints, newest first.
    fn build_island(&mut self) {
        self.island_contacts.clear();
        self.island_joints.clear();
        let n = self.bodies.len();
        let mut visited = vec![false; n];
        let mut stack = Vec::with_capacity(n);
        for seed in (0..n).rev() {
            if visited[seed] {
                continue;
            }
            visited[seed] = true;
            stack.push(seed);
            while let Some(b) = stack.pop() {
                for (i, c) in self.contacts.iter().enumerate() {
                    if c.body == b && c.enabled && c.touching {
                        self.island_contacts.push(i);
                    }
                }
                for (k, j) in self.joints.iter().enumerate().rev() {
                    if (j.a == b || j.b == b) && !self.island_joints.contains(&k) {
                        self.island_joints.push(k);
                        let other = if j.a == b { j.b } else { j.a };
                        if !visited[other] {
                            visited[other] = true;
                            stack.push(other);
                        }
                    }
                }
            }
        }
    }

    /// Step 2 of the module documentation up to the velocity passes.
    fn init_solve(&mut self, dt_ratio: f32) {
        let h = self.settings.dt;
        let gravity = self.settings.gravity;
        self.build_island();
        self.solver_bodies.clear();
        self.masses.clear();
        for b in &mut self.bodies {
            b.sweep.c0 = b.sweep.c;
            b.sweep.a0 = b.sweep.a;
            let v = b.v + h * (gravity + b.mass.inv_mass * b.force);
            self.solver_bodies.push(SolverBody {
                c: b.sweep.c,
                a: b.sweep.a,
                v,
                w: b.w,
            });
            self.masses.push(b.mass);
        }
        self.constraints.clear();
        for &i in &self.island_contacts {
            let c = &self.contacts[i];
            self.constraints.push(ContactConstraint::new(
                &c.manifold,
                c.body,
                c.friction,
                Some(dt_ratio),
            ));
        }
        let (bodies, masses) = (&mut self.solver_bodies, &self.masses);
        for c in &mut self.constraints {
            c.init_velocity(bodies, masses);
        }
        for c in &self.constraints {
            c.warm_start(bodies, masses);
        }
        for &k in &self.island_joints {
            self.joints[k].init_velocity(bodies, masses, dt_ratio);
        }
    }

    /// Step 2 of the module documentation after the velocity passes, then the broad-phase
    /// update.
    fn finish_solve(&mut self) {
        let h = self.settings.dt;
        let (bodies, masses) = (&mut self.solver_bodies, &self.masses);
        for (c, &i) in self.constraints.iter().zip(&self.island_contacts) {
            c.store_impulses(&mut self.contacts[i].manifold);
        }
        for b in bodies.iter_mut() {
            integrate(b, h);
        }
        let mut position_solved = false;
        for _ in 0..self.settings.position_iterations {
            let mut min_separation = 0.0f32;
            for c in &self.constraints {
                min_separation = min_separation.min(c.solve_position(bodies, masses, BAUMGARTE));
            }
            let contacts_ok = min_separation >= -3.0 * LINEAR_SLOP;
            let mut joints_ok = true;
            for &k in &self.island_joints {
                joints_ok &= self.joints[k].solve_position(bodies, masses);
            }
            if contacts_ok && joints_ok {
                position_solved = true;
                break;
            }
        }
        for (b, s) in self.bodies.iter_mut().zip(bodies.iter()) {
            b.sweep.c = s.c;
            b.sweep.a = s.a;
            b.v = s.v;
            b.w = s.w;
            b.synchronize_transform();
        }
        if self.settings.allow_sleep {
            self.update_sleep(position_solved);
        }
        for b in &mut self.bodies {
            b.synchronize_fixture();
        }
        self.find_new_contacts();
    }

    /// Box2D's island sleep: each body's timer grows by the step while it moves slower than
    /// the tolerances and restarts otherwise; once the smallest timer reaches
    /// [`TIME_TO_SLEEP`] in a step whose position passes converged, every body stops (its
    /// velocity and force zeroed) and the world sleeps.
    fn update_sleep(&mut self, position_solved: bool) {
        let h = self.settings.dt;
        let lin_tol_sqr = LINEAR_SLEEP_TOLERANCE * LINEAR_SLEEP_TOLERANCE;
        let ang_tol_sqr = ANGULAR_SLEEP_TOLERANCE * ANGULAR_SLEEP_TOLERANCE;
        let mut min_sleep_time = f32::MAX;
        for (b, t) in self.bodies.iter().zip(&mut self.sleep_times) {
            if b.w * b.w > ang_tol_sqr || super::math::dot(b.v, b.v) > lin_tol_sqr {
                *t = 0.0;
                min_sleep_time = 0.0;
            } else {
                *t += h;
                min_sleep_time = min_sleep_time.min(*t);
            }
        }
        if min_sleep_time >= TIME_TO_SLEEP && position_solved {
            self.awake = false;
            self.sleep_times.fill(0.0);
            for b in &mut self.bodies {
                b.v = Vec2::ZERO;
                b.w = 0.0;
                b.force = Vec2::ZERO;
            }
        }
    }

    /// Step 4 of the module documentation.
    fn solve_toi(&mut self) {
        self.begin_toi();
        while let Some(mut island) = self.next_toi_island() {
            for _ in 0..self.settings.velocity_iterations {
                for c in &mut self.constraints {
                    c.solve_velocity(&mut island.solver);
                }
            }
            self.finish_toi_island(island);
        }
    }

    /// The start of step 4: every sweep and contact back at the step's start.
    fn begin_toi(&mut self) {
        for b in &mut self.bodies {
            b.sweep.alpha0 = 0.0;
        }
        for s in &mut self.statics {
            s.alpha0 = 0.0;
        }
        for c in &mut self.contacts {
            c.toi = None;
            c.toi_count = 0;
        }
    }

    /// The next time-of-impact event of step 4, its island ready for the velocity passes
    /// (on its `solver` body and `self.constraints`), or `None` when no event is left.
    fn next_toi_island(&mut self) -> Option<ToiIsland> {
        loop {
            let mut min: Option<(usize, f32)> = None;
            for i in 0..self.contacts.len() {
                let c = &self.contacts[i];
                if !c.enabled || c.toi_count > MAX_SUB_STEPS {
                    continue;
                }
                let alpha = match c.toi {
                    Some(alpha) => alpha,
                    None => {
                        let alpha = self.contact_toi(i);
                        self.contacts[i].toi = Some(alpha);
                        alpha
                    }
                };
                if alpha < min.map_or(1.0, |(_, m)| m) {
                    min = Some((i, alpha));
                }
            }
            let (i, alpha) = min.filter(|&(_, a)| a <= 1.0 - 10.0 * f32::EPSILON)?;
            let (shape, body) = (self.contacts[i].shape, self.contacts[i].body);
            let backup = (self.statics[shape].alpha0, self.bodies[body].sweep);
            self.statics[shape].alpha0 = alpha;
            self.bodies[body].advance(alpha);
            self.update_contact(i);
            let c = &mut self.contacts[i];
            c.toi = None;
            c.toi_count += 1;
            if !c.enabled || !c.touching {
                c.enabled = false;
                self.statics[shape].alpha0 = backup.0;
                let b = &mut self.bodies[body];
                b.sweep = backup.1;
                b.synchronize_transform();
                continue;
            }
            // The island: this contact and the body's other contacts touching at the new pose
            // (their static shapes' sweeps advanced there too).
            self.island_contacts.clear();
            self.island_contacts.push(i);
            for j in 0..self.contacts.len() {
                if j == i || self.contacts[j].body != body {
                    continue;
                }
                let other = self.contacts[j].shape;
                let backup = self.statics[other].alpha0;
                self.statics[other].alpha0 = alpha;
                self.update_contact(j);
                let c = &self.contacts[j];
                if c.enabled && c.touching {
                    self.island_contacts.push(j);
                } else {
                    self.statics[other].alpha0 = backup;
                }
            }
            return Some(self.prepare_toi_island(body, (1.0 - alpha) * self.settings.dt));
        }
    }

    /// The time (as a fraction of the step, from the sweeps' common start) at which contact
    /// `i`'s shapes come within the target distance, or 1.
    fn contact_toi(&mut self, i: usize) -> f32 {
        let (s, b) = (self.contacts[i].shape, self.contacts[i].body);
        let (shape, body) = (&mut self.statics[s], &mut self.bodies[b]);
        let mut alpha0 = shape.alpha0;
        if shape.alpha0 < body.sweep.alpha0 {
            alpha0 = body.sweep.alpha0;
            shape.alpha0 = alpha0;
        } else if body.sweep.alpha0 < shape.alpha0 {
            alpha0 = shape.alpha0;
            body.sweep.advance(alpha0);
        }
        let static_sweep = Sweep {
            local_center: Vec2::ZERO,
            c0: Vec2::ZERO,
            c: Vec2::ZERO,
            a0: 0.0,
            a: 0.0,
            alpha0,
        };
        let (state, beta) =
            time_of_impact(&shape.proxy, &static_sweep, &body.proxy, &body.sweep, 1.0);
        if state == ToiState::Touching {
            (alpha0 + (1.0 - alpha0) * beta).min(1.0)
        } else {
            1.0
        }
    }

    /// Box2D's `b2Island::SolveTOI` for one body and its touching contacts over the rest of
    /// the step, `h` seconds, up to the velocity passes: the position passes, and the
    /// contacts' velocity rows in `self.constraints`.
    fn prepare_toi_island(&mut self, body: usize, h: f32) -> ToiIsland {
        let b = &self.bodies[body];
        let mut bodies = [SolverBody {
            c: b.sweep.c,
            a: b.sweep.a,
            v: b.v,
            w: b.w,
        }];
        let masses = [b.mass];
        self.constraints.clear();
        for &i in &self.island_contacts {
            let c = &self.contacts[i];
            self.constraints
                .push(ContactConstraint::new(&c.manifold, 0, c.friction, None));
        }
        for _ in 0..TOI_POSITION_ITERATIONS {
            let mut min_separation = 0.0f32;
            for c in &self.constraints {
                min_separation =
                    min_separation.min(c.solve_position(&mut bodies, &masses, TOI_BAUMGARTE));
            }
            if min_separation >= -1.5 * LINEAR_SLOP {
                break;
            }
        }
        let b = &mut self.bodies[body];
        b.sweep.c0 = bodies[0].c;
        b.sweep.a0 = bodies[0].a;
        for c in &mut self.constraints {
            c.init_velocity(&bodies, &masses);
        }
        ToiIsland {
            body,
            solver: bodies,
            h,
        }
    }

    /// `b2Island::SolveTOI` after the velocity passes: the body moved on for the rest of the
    /// step; then its contacts' times of impact forgotten and new contacts found.
    fn finish_toi_island(&mut self, mut island: ToiIsland) {
        let solver = &mut island.solver[0];
        integrate(solver, island.h);
        let b = &mut self.bodies[island.body];
        b.sweep.c = solver.c;
        b.sweep.a = solver.a;
        b.v = solver.v;
        b.w = solver.w;
        b.synchronize_transform();
        b.synchronize_fixture();
        for c in &mut self.contacts {
            if c.body == island.body {
                c.toi = None;
            }
        }
        self.find_new_contacts();
    }
}

/// Steps every world once, as [`World::step`] does each, with the velocity passes of up to
/// [`LANES`] worlds at a time solved together in SIMD lanes ([`super::lanes`]): those of the
/// step's island, and those of the time-of-impact sub-steps, whose islands the worlds take
/// in turn (each world's first, then each one's second, …). Each world's arithmetic is
/// unchanged: the results are bit for bit those of stepping the worlds one by one. A group of
/// worlds that differ in their settings or joint structure is solved world by world.
pub(crate) fn step_together(worlds: &mut [&mut World]) {
    for w in worlds.iter_mut() {
        debug_assert!(
            !w.settings.allow_sleep,
            "worlds stepped together never sleep"
        );
        w.begin_step();
    }
    for group in worlds.chunks_mut(LANES) {
        if !solve_in_lanes(group) {
            for w in group.iter_mut() {
                for _ in 0..w.settings.velocity_iterations {
                    w.velocity_pass();
                }
            }
        }
    }
    for w in worlds.iter_mut() {
        w.finish_solve();
        if w.settings.continuous {
            w.begin_toi();
        }
    }
    let mut pending: Vec<usize> = (0..worlds.len())
        .filter(|&k| worlds[k].settings.continuous)
        .collect();
    while !pending.is_empty() {
        let mut islands: Vec<(usize, ToiIsland)> = pending
            .iter()
            .filter_map(|&k| Some((k, worlds[k].next_toi_island()?)))
            .collect();
        pending = islands.iter().map(|&(k, _)| k).collect();
        for group in islands.chunks_mut(LANES) {
            solve_toi_islands(worlds, group);
        }
        for (k, island) in islands {
            worlds[k].finish_toi_island(island);
        }
    }
    for w in worlds.iter_mut() {
        w.finish_step();
    }
}

/// The velocity passes of `group` (at most [`LANES`] worlds after `begin_step`) solved in
/// lanes ([`Lanes`]); `false` (and nothing done) if the worlds differ in their settings or
/// in the bodies and order of their island's joints.
fn solve_in_lanes(group: &mut [&mut World]) -> bool {
    let first = &group[0];
    let (settings, body_count) = (first.settings, first.solver_bodies.len());
    let joints: Vec<(usize, usize)> = first.island_joint_bodies().collect();
    let same = |w: &World| {
        w.settings == settings
            && w.solver_bodies.len() == body_count
            && w.island_joint_bodies().eq(joints.iter().copied())
    };
    if group.len() > LANES || !group.iter().all(|w| same(w)) || joints.iter().any(|(a, b)| a == b) {
        return false;
    }
    let mut lanes = Lanes::new(body_count, &joints, settings.dt);
    for (l, w) in group.iter().enumerate() {
        lanes.load(l, &w.solver_bodies, &w.constraints);
        for (slot, &k) in w.island_joints.iter().enumerate() {
            lanes.load_joint(l, slot, &w.joints[k]);
        }
    }
    lanes.solve(settings.velocity_iterations);
    for (l, w) in group.iter_mut().enumerate() {
        lanes.store(l, &mut w.solver_bodies, &mut w.constraints);
        for (slot, &k) in w.island_joints.iter().enumerate() {
            lanes.store_joint(l, slot, &mut w.joints[k]);
        }
    }
    true
}

/// The velocity passes of the time-of-impact islands `group` (at most [`LANES`], each of
/// the world whose index it comes with, those worlds distinct): in lanes where the worlds
/// agree on the number of passes, else island by island.
fn solve_toi_islands(worlds: &mut [&mut World], group: &mut [(usize, ToiIsland)]) {
    let passes = worlds[group[0].0].settings.velocity_iterations;
    let same = group
        .iter()
        .all(|&(k, _)| worlds[k].settings.velocity_iterations == passes);
    if group.len() > LANES || !same {
        for (k, island) in group.iter_mut() {
            for _ in 0..worlds[*k].settings.velocity_iterations {
                for c in &mut worlds[*k].constraints {
                    c.solve_velocity(&mut island.solver);
                }
            }
        }
        return;
    }
    // One body, no joints (`dt` only serves joint motors).
    let mut lanes = Lanes::new(1, &[], 0.0);
    for (l, (k, island)) in group.iter().enumerate() {
        lanes.load(l, &island.solver, &worlds[*k].constraints);
    }
    lanes.solve(passes);
    for (l, (k, island)) in group.iter_mut().enumerate() {
        lanes.store(l, &mut island.solver, &mut worlds[*k].constraints);
    }
}

/// Moves a body by its velocities over `h`, limited to Box2D's largest step motion.
fn integrate(b: &mut SolverBody, h: f32) {
    let translation = h * b.v;
    if super::math::dot(translation, translation) > MAX_TRANSLATION * MAX_TRANSLATION {
        let ratio = MAX_TRANSLATION / translation.length();
        b.v = ratio * b.v;
    }
    let rotation = h * b.w;
    if rotation * rotation > MAX_ROTATION * MAX_ROTATION {
        let ratio = MAX_ROTATION / rotation.abs();
        b.w *= ratio;
    }
    b.c += h * b.v;
    b.a += h * b.w;
}

#[cfg(test)]
mod tests {
    use super::super::joint::LimitState;
    use super::*;

    /// A box on the ground with an arm at a motor-driven, limited joint (and, with `extra`,
    /// a second arm), started at `speed`.
    fn arm_world(speed: f32, extra: bool) -> World {
        let mut w = World::new(StepSettings {
            dt: 0.02,
            gravity: Vec2::new(0.0, -10.0),
            velocity_iterations: 180,
            position_iterations: 60,
            continuous: true,
            allow_sleep: false,
        });
        w.add_static(
            StaticShape::Edge(Vec2::new(-50.0, 0.0), Vec2::new(50.0, 0.0)),
            0.8,
        );
        let base = w.add_body(
            Polygon::boxed(0.5, 0.25),
            5.0,
            0.8,
            Vec2::new(0.0, 0.3),
            0.0,
        );
        w.set_velocity(base, Vec2::new(speed, 0.0), 0.0);
        for k in 0..1 + usize::from(extra) {
            let arm = w.add_body(Polygon::boxed(0.1, 0.4), 1.0, 0.2, Vec2::new(0.0, 0.9), 0.0);
            let mut joint = RevoluteJoint::new(
                (base, arm),
                (Vec2::new(0.0, 0.25), Vec2::new(0.0, -0.4)),
                0.0,
                [-0.5, 0.5],
            );
            joint.motor_speed = if k == 0 { 3.0 } else { -2.0 };
            joint.max_motor_torque = 40.0;
            w.add_joint(joint);
        }
        w
    }

    fn state(w: &World) -> Vec<u32> {
        w.bodies
            .iter()
            .flat_map(|b| [b.xf.p.x, b.xf.p.y, b.sweep.a, b.v.x, b.v.y, b.w])
            .map(f32::to_bits)
            .collect()
    }

    #[test]
    fn worlds_stepped_together_move_bit_for_bit_as_worlds_stepped_alone() {
        // The first group of LANES worlds holds one of another structure (so it is solved
        // world by world); the last three fill their lanes partly.
        let make = || -> Vec<World> {
            (0..LANES + 3)
                .map(|k| arm_world(k as f32 - 8.0, k == 1))
                .collect()
        };
        let (mut together, mut alone) = (make(), make());
        for step in 0..300 {
            if step % 50 == 25 {
                for worlds in [&mut together, &mut alone] {
                    for (k, w) in worlds.iter_mut().enumerate() {
                        w.joint_mut(0).motor_speed *= if k % 2 == 0 { -1.0 } else { 1.5 };
                    }
                }
            }
            let mut refs: Vec<&mut World> = together.iter_mut().collect();
            step_together(&mut refs);
            for (k, w) in alone.iter_mut().enumerate() {
                w.step();
                assert_eq!(state(w), state(&together[k]), "world {k}, step {step}");
            }
        }
        let limited = |w: &World| {
            w.joints
                .iter()
                .any(|j| j.limit_state != LimitState::Inactive)
        };
        assert!(together.iter().any(limited), "no limit reached");
    }
}
