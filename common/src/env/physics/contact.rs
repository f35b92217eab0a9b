//! The contact constraints of one step, as Box2D 2.3's contact solver treats them
//! (`b2ContactSolver`; E. Catto, "Iterative Dynamics with Temporal Coherence", 2005, and
//! "Solver" in the Box2D manual): sequential impulses with friction solved before the normal
//! rows, the normal rows of a two-point manifold solved as one 2 × 2 mixed complementarity
//! problem (the "block solver"), impulses carried from the last step (warm starting), and a
//! non-linear Gauss-Seidel position pass that moves bodies without touching velocities.
//!
//! In the walker's world every contact is between a static terrain shape (A, at the identity
//! transform) and one dynamic body (B), so the A terms of Box2D's rows are identically zero
//! and are left out; the arithmetic on B is Box2D's.

use super::collide::{LINEAR_SLOP, Manifold, ManifoldKind, WorldManifold};
use super::math::{Rot, Transform, Vec2, cross, cross_sv, dot};
use super::shape::POLYGON_RADIUS;

/// Box2D's `b2_baumgarte`: the share of the position error a position iteration removes.
pub(crate) const BAUMGARTE: f32 = 0.2;
/// Box2D's `b2_toiBaugarte`, the same for time-of-impact sub-steps.
pub(crate) const TOI_BAUMGARTE: f32 = 0.75;
/// Box2D's `b2_maxLinearCorrection`, m.
const MAX_LINEAR_CORRECTION: f32 = 0.2;
/// Box2D's `b2_maxConditionNumber` for the block solver's matrix.
const MAX_CONDITION_NUMBER: f32 = 1000.0;

/// A dynamic body's state inside the solver: centre of mass, angle, velocities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SolverBody {
    pub c: Vec2,
    pub a: f32,
    pub v: Vec2,
    pub w: f32,
}

/// What resists moving a body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct BodyMass {
    pub inv_mass: f32,
    pub inv_inertia: f32,
    /// Centre of mass in the body frame.
    pub local_center: Vec2,
}

impl BodyMass {
    /// The body's transform (origin and rotation) with its centre of mass at `c`.
    pub fn transform(&self, c: Vec2, a: f32) -> Transform {
        let q = Rot::new(a);
        Transform {
            q,
            p: c - q.apply(self.local_center),
        }
    }
}

/// One point's velocity rows (the velocity solver's state, which the lane solver,
/// `super::lanes`, also reads and writes).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct PointConstraint {
    /// From the body's centre of mass to the contact point.
    pub r_b: Vec2,
    pub normal_impulse: f32,
    pub tangent_impulse: f32,
    pub normal_mass: f32,
    pub tangent_mass: f32,
}

/// One contact's velocity and position constraint for one (sub-)step.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ContactConstraint {
    /// The dynamic body (index into the solver's body arrays).
    pub body: usize,
    // The velocity solver's state, which the lane solver (`super::lanes`) also reads and
    // writes.
    pub(super) friction: f32,
    pub(super) normal: Vec2,
    pub(super) points: [PointConstraint; 2],
    /// Points the velocity rows use (a badly conditioned pair is solved as one point).
    pub(super) count: usize,
    /// The body's inverse mass and inertia.
    pub(super) inv: (f32, f32),
    /// The block solver's matrix and its inverse.
    pub(super) k: [[f32; 2]; 2],
    pub(super) normal_mass: [[f32; 2]; 2],
    /// The manifold (its geometry; the impulses are `points`'), for the world manifold and
    /// the position pass.
    manifold: Manifold,
}

impl ContactConstraint {
    /// The constraint of `manifold` on `body`, starting from the manifold's impulses scaled
    /// by `warm_start` (the ratio of this step's length to the last; `None` starts from zero).
    pub fn new(
        manifold: &Manifold,
        body: usize,
        friction: f32,
        warm_start: Option<f32>,
    ) -> ContactConstraint {
        let mut points = [PointConstraint::default(); 2];
        for (p, mp) in points.iter_mut().zip(&manifold.points[..manifold.count]) {
            if let Some(ratio) = warm_start {
                p.normal_impulse = ratio * mp.normal_impulse;
                p.tangent_impulse = ratio * mp.tangent_impulse;
            }
        }
        ContactConstraint {
            body,
            friction,
            normal: Vec2::ZERO,
            points,
            count: manifold.count,
            inv: (0.0, 0.0),
            k: [[0.0; 2]; 2],
            normal_mass: [[0.0; 2]; 2],
            manifold: *manifold,
        }
    }

    /// Box2D's `InitializeVelocityConstraints`: the world manifold at the bodies' positions,
    /// each point's effective masses, and the block solver's matrix.
    pub fn init_velocity(&mut self, bodies: &[SolverBody], masses: &[BodyMass]) {
        let (b, m) = (&bodies[self.body], &masses[self.body]);
        let (mb, ib) = (m.inv_mass, m.inv_inertia);
        self.inv = (mb, ib);
        let xf_b = m.transform(b.c, b.a);
        let world = WorldManifold::new(&self.manifold, &Transform::IDENTITY, &xf_b);
        self.normal = world.normal;
        let tangent = self.normal.right_perp();
        for (j, p) in self.points[..self.count].iter_mut().enumerate() {
            p.r_b = world.points[j] - b.c;
            let rn = cross(p.r_b, self.normal);
            let k_normal = mb + ib * rn * rn;
            p.normal_mass = if k_normal > 0.0 { 1.0 / k_normal } else { 0.0 };
            let rt = cross(p.r_b, tangent);
            let k_tangent = mb + ib * rt * rt;
            p.tangent_mass = if k_tangent > 0.0 {
                1.0 / k_tangent
            } else {
                0.0
            };
        }
        if self.count == 2 {
            let rn1 = cross(self.points[0].r_b, self.normal);
            let rn2 = cross(self.points[1].r_b, self.normal);
            let k11 = mb + ib * rn1 * rn1;
            let k22 = mb + ib * rn2 * rn2;
            let k12 = mb + ib * rn1 * rn2;
            if k11 * k11 < MAX_CONDITION_NUMBER * (k11 * k22 - k12 * k12) {
                self.k = [[k11, k12], [k12, k22]];
                let det = k11 * k22 - k12 * k12;
                let det = if det != 0.0 { 1.0 / det } else { det };
                self.normal_mass = [[det * k22, -det * k12], [-det * k12, det * k11]];
            } else {
                self.count = 1;
            }
        }
    }

    /// Applies the carried impulses to the body.
    pub fn warm_start(&self, bodies: &mut [SolverBody], masses: &[BodyMass]) {
        let (mb, ib) = (masses[self.body].inv_mass, masses[self.body].inv_inertia);
        let tangent = self.normal.right_perp();
        let b = &mut bodies[self.body];
        for p in &self.points[..self.count] {
            let impulse = p.normal_impulse * self.normal + p.tangent_impulse * tangent;
            b.w += ib * cross(p.r_b, impulse);
            b.v += mb * impulse;
        }
    }

    /// One sequential-impulse pass: friction rows, then the normal rows.
    #[inline]
    pub fn solve_velocity(&mut self, bodies: &mut [SolverBody]) {
        let (mb, ib) = self.inv;
        let normal = self.normal;
        let tangent = normal.right_perp();
        let b = &mut bodies[self.body];
        let (mut v, mut w) = (b.v, b.w);
        for p in &mut self.points[..self.count] {
            let dv = v + cross_sv(w, p.r_b);
            let vt = dot(dv, tangent);
            let lambda = p.tangent_mass * -vt;
            let max_friction = self.friction * p.normal_impulse;
            let new = (p.tangent_impulse + lambda).clamp(-max_friction, max_friction);
            let lambda = new - p.tangent_impulse;
            p.tangent_impulse = new;
            let impulse = lambda * tangent;
            v += mb * impulse;
            w += ib * cross(p.r_b, impulse);
        }
        if self.count == 1 {
            let p = &mut self.points[0];
            let dv = v + cross_sv(w, p.r_b);
            let vn = dot(dv, normal);
            let lambda = -p.normal_mass * vn;
            let new = (p.normal_impulse + lambda).max(0.0);
            let lambda = new - p.normal_impulse;
            p.normal_impulse = new;
            let impulse = lambda * normal;
            v += mb * impulse;
            w += ib * cross(p.r_b, impulse);
        } else if self.count == 2 {
            // The total impulses x ≥ 0 with relative normal velocities vn = K·x + b ≥ 0 and
            // x·vn = 0: try both points active, the first alone, the second alone, neither.
            let (r1, r2) = (self.points[0].r_b, self.points[1].r_b);
            let a = (self.points[0].normal_impulse, self.points[1].normal_impulse);
            let vn1 = dot(v + cross_sv(w, r1), normal);
            let vn2 = dot(v + cross_sv(w, r2), normal);
            let k = self.k;
            let b = (
                vn1 - (k[0][0] * a.0 + k[0][1] * a.1),
                vn2 - (k[1][0] * a.0 + k[1][1] * a.1),
            );
            let nm = self.normal_mass;
            let x_both = (
                -(nm[0][0] * b.0 + nm[0][1] * b.1),
                -(nm[1][0] * b.0 + nm[1][1] * b.1),
            );
            let x = if x_both.0 >= 0.0 && x_both.1 >= 0.0 {
                Some(x_both)
            } else {
                let x1 = -self.points[0].normal_mass * b.0;
                let vn2 = k[0][1] * x1 + b.1;
                if x1 >= 0.0 && vn2 >= 0.0 {
                    Some((x1, 0.0))
                } else {
                    let x2 = -self.points[1].normal_mass * b.1;
                    let vn1 = k[1][0] * x2 + b.0;
                    if x2 >= 0.0 && vn1 >= 0.0 {
                        Some((0.0, x2))
                    } else if b.0 >= 0.0 && b.1 >= 0.0 {
                        Some((0.0, 0.0))
                    } else {
                        None
                    }
                }
            };
            if let Some(x) = x {
                let d = (x.0 - a.0, x.1 - a.1);
                let p1 = d.0 * normal;
                let p2 = d.1 * normal;
                v += mb * (p1 + p2);
                w += ib * (cross(r1, p1) + cross(r2, p2));
                self.points[0].normal_impulse = x.0;
                self.points[1].normal_impulse = x.1;
            }
        }
        b.v = v;
        b.w = w;
    }

    /// Writes the impulses back to the manifold for the next step's warm start.
    pub fn store_impulses(&self, manifold: &mut Manifold) {
        for (mp, p) in manifold.points[..manifold.count]
            .iter_mut()
            .zip(&self.points)
        {
            mp.normal_impulse = p.normal_impulse;
            mp.tangent_impulse = p.tangent_impulse;
        }
    }

    /// One position pass over the manifold's points with the given Baumgarte factor;
    /// returns the smallest separation met.
    pub fn solve_position(
        &self,
        bodies: &mut [SolverBody],
        masses: &[BodyMass],
        baumgarte: f32,
    ) -> f32 {
        let m = &masses[self.body];
        let (mb, ib) = (m.inv_mass, m.inv_inertia);
        let b = &mut bodies[self.body];
        let (mut c, mut a) = (b.c, b.a);
        let mut min_separation = 0.0f32;
        let manifold = &self.manifold;
        for point in &manifold.points[..manifold.count] {
            let xf_b = m.transform(c, a);
            let (normal, point, separation) = match manifold.kind {
                ManifoldKind::FaceA => {
                    let normal = manifold.local_normal;
                    let clip = xf_b.apply(point.local_point);
                    let s =
                        dot(clip - manifold.local_point, normal) - POLYGON_RADIUS - POLYGON_RADIUS;
                    (normal, clip, s)
                }
                ManifoldKind::FaceB => {
                    let normal = xf_b.q.apply(manifold.local_normal);
                    let plane = xf_b.apply(manifold.local_point);
                    let clip = point.local_point;
                    let s = dot(clip - plane, normal) - POLYGON_RADIUS - POLYGON_RADIUS;
                    (-normal, clip, s)
                }
            };
            let r_b = point - c;
            min_separation = min_separation.min(separation);
            let correction =
                (baumgarte * (separation + LINEAR_SLOP)).clamp(-MAX_LINEAR_CORRECTION, 0.0);
            let rn = cross(r_b, normal);
            let k = mb + ib * rn * rn;
            let impulse = if k > 0.0 { -correction / k } else { 0.0 };
            let p = impulse * normal;
            c += mb * p;
            a += ib * cross(r_b, p);
        }
        b.c = c;
        b.a = a;
        min_separation
    }
}
