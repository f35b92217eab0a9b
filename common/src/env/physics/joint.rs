//! A revolute joint with a motor and an angle limit, as Box2D 2.3 solves it
//! (`b2RevoluteJoint`; E. Catto, "Modeling and Solving Constraints", GDC 2009).
//!
//! Velocity rows: the motor (a target relative speed, its impulse bounded by the torque
//! budget times the step), then either the point constraint (2 × 2) or, while the limit is
//! active, the point and the limit together (3 × 3, the limit's impulse kept on its side and
//! the point re-solved alone when it would change sign). Whether the limit is active is
//! decided once per step, from the angle at the start: inside its range a joint is free for
//! the whole step, even if a motor carries it past the limit. Position pass: the limit
//! (beyond a 2° slop, at most 8° per iteration), then the point, moving the bodies only.

use super::collide::LINEAR_SLOP;
use super::contact::{BodyMass, SolverBody};
use super::math::{Rot, Vec2, cross, cross_sv};

/// Box2D's `b2_angularSlop`: limit violation left alone, rad (2°).
const ANGULAR_SLOP: f32 = 2.0 / 180.0 * std::f32::consts::PI;
/// Box2D's `b2_maxAngularCorrection`: the largest limit correction per iteration, rad (8°).
const MAX_ANGULAR_CORRECTION: f32 = 8.0 / 180.0 * std::f32::consts::PI;

/// Which side of its range a joint's limit holds in this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum LimitState {
    Inactive,
    AtLower,
    AtUpper,
}

/// A revolute joint between bodies `a` (parent) and `b` (child).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RevoluteJoint {
    pub a: usize,
    pub b: usize,
    /// Anchors in the bodies' frames (relative to their origins).
    pub local_anchor_a: Vec2,
    pub local_anchor_b: Vec2,
    /// θ_b − θ_a at which the joint angle reads 0.
    pub reference: f32,
    pub lower: f32,
    pub upper: f32,
    /// Motor target speed, rad/s, and torque budget, N·m.
    pub motor_speed: f32,
    pub max_motor_torque: f32,
    // The velocity solver's state, which the lane solver (`super::lanes`) also reads and
    // writes.
    /// Accumulated impulses (point x, point y, limit) and the motor's, kept between steps.
    pub(super) impulse: (f32, f32, f32),
    pub(super) motor_impulse: f32,
    pub(super) limit_state: LimitState,
    // Per step:
    pub(super) r_a: Vec2,
    pub(super) r_b: Vec2,
    /// The 3 × 3 effective mass, column-major (`ex`, `ey`, `ez`).
    pub(super) mass: [[f32; 3]; 3],
    pub(super) motor_mass: f32,
    /// Inverse masses and inertias of `a` and `b` for the step.
    pub(super) inv: [f32; 4],
    /// The parts of Cramer's rule that stay fixed through the step: `ey × ez`, the inverse
    /// determinants of the 3 × 3 matrix and of its upper-left 2 × 2 block (0 where singular).
    pub(super) ey_cross_ez: [f32; 3],
    pub(super) inv_det33: f32,
    pub(super) inv_det22: f32,
}

impl RevoluteJoint {
    /// A joint at rest: no impulses, the limit inactive.
    pub fn new(
        (a, b): (usize, usize),
        (local_anchor_a, local_anchor_b): (Vec2, Vec2),
        reference: f32,
        [lower, upper]: [f32; 2],
    ) -> RevoluteJoint {
        RevoluteJoint {
            a,
            b,
            local_anchor_a,
            local_anchor_b,
            reference,
            lower,
            upper,
            motor_speed: 0.0,
            max_motor_torque: 0.0,
            impulse: (0.0, 0.0, 0.0),
            motor_impulse: 0.0,
            limit_state: LimitState::Inactive,
            r_a: Vec2::ZERO,
            r_b: Vec2::ZERO,
            mass: [[0.0; 3]; 3],
            motor_mass: 0.0,
            inv: [0.0; 4],
            ey_cross_ez: [0.0; 3],
            inv_det33: 0.0,
            inv_det22: 0.0,
        }
    }

    /// The joint angle of bodies at angles `a_a`, `a_b`.
    pub fn angle(&self, a_a: f32, a_b: f32) -> f32 {
        a_b - a_a - self.reference
    }

    /// Box2D's `InitVelocityConstraints`: arms, effective masses, the limit's state for the
    /// step, and the warm start (impulses scaled by `dt_ratio`) applied to the bodies.
    pub fn init_velocity(&mut self, bodies: &mut [SolverBody], masses: &[BodyMass], dt_ratio: f32) {
        let (ma, mb) = (&masses[self.a], &masses[self.b]);
        let (m_a, m_b, i_a, i_b) = (ma.inv_mass, mb.inv_mass, ma.inv_inertia, mb.inv_inertia);
        let (a_a, a_b) = (bodies[self.a].a, bodies[self.b].a);
        self.r_a = Rot::new(a_a).apply(self.local_anchor_a - ma.local_center);
        self.r_b = Rot::new(a_b).apply(self.local_anchor_b - mb.local_center);
        let (ra, rb) = (self.r_a, self.r_b);
        let ex = [
            m_a + m_b + ra.y * ra.y * i_a + rb.y * rb.y * i_b,
            -ra.y * ra.x * i_a - rb.y * rb.x * i_b,
            -ra.y * i_a - rb.y * i_b,
        ];
        let ey = [
            ex[1],
            m_a + m_b + ra.x * ra.x * i_a + rb.x * rb.x * i_b,
            ra.x * i_a + rb.x * i_b,
        ];
        let ez = [ex[2], ey[2], i_a + i_b];
        self.mass = [ex, ey, ez];
        self.inv = [m_a, m_b, i_a, i_b];
        self.ey_cross_ez = cross3(ey, ez);
        self.inv_det33 = inverse_or_zero(dot3(ex, self.ey_cross_ez));
        self.inv_det22 = inverse_or_zero(ex[0] * ey[1] - ey[0] * ex[1]);
        self.motor_mass = i_a + i_b;
        if self.motor_mass > 0.0 {
            self.motor_mass = 1.0 / self.motor_mass;
        }
        let angle = self.angle(a_a, a_b);
        if angle <= self.lower {
            if self.limit_state != LimitState::AtLower {
                self.impulse.2 = 0.0;
            }
            self.limit_state = LimitState::AtLower;
        } else if angle >= self.upper {
            if self.limit_state != LimitState::AtUpper {
                self.impulse.2 = 0.0;
            }
            self.limit_state = LimitState::AtUpper;
        } else {
            self.limit_state = LimitState::Inactive;
            self.impulse.2 = 0.0;
        }
        self.impulse = (
            dt_ratio * self.impulse.0,
            dt_ratio * self.impulse.1,
            dt_ratio * self.impulse.2,
        );
        self.motor_impulse *= dt_ratio;
        let p = Vec2::new(self.impulse.0, self.impulse.1);
        let (motor, limit) = (self.motor_impulse, self.impulse.2);
        let (ba, bb) = pair_mut(bodies, self.a, self.b);
        ba.v -= m_a * p;
        ba.w -= i_a * (cross(ra, p) + motor + limit);
        bb.v += m_b * p;
        bb.w += i_b * (cross(rb, p) + motor + limit);
    }

    /// One velocity pass: the motor, then the point (and the limit while it is active).
    #[inline]
    pub fn solve_velocity(&mut self, bodies: &mut [SolverBody], dt: f32) {
        let [m_a, m_b, i_a, i_b] = self.inv;
        let (ra, rb) = (self.r_a, self.r_b);
        let (ba, bb) = pair_mut(bodies, self.a, self.b);
        let (mut va, mut wa, mut vb, mut wb) = (ba.v, ba.w, bb.v, bb.w);

        let cdot = wb - wa - self.motor_speed;
        let impulse = -self.motor_mass * cdot;
        let old = self.motor_impulse;
        let max = dt * self.max_motor_torque;
        self.motor_impulse = (old + impulse).clamp(-max, max);
        let impulse = self.motor_impulse - old;
        wa -= i_a * impulse;
        wb += i_b * impulse;

        if self.limit_state != LimitState::Inactive {
            let cdot1 = vb + cross_sv(wb, rb) - va - cross_sv(wa, ra);
            let cdot2 = wb - wa;
            let mut impulse = self.solve33((cdot1.x, cdot1.y, cdot2));
            impulse = (-impulse.0, -impulse.1, -impulse.2);
            let new_limit = self.impulse.2 + impulse.2;
            let flips = match self.limit_state {
                LimitState::AtLower => new_limit < 0.0,
                _ => new_limit > 0.0,
            };
            if flips {
                let ez = self.mass[2];
                let rhs = Vec2::new(
                    -cdot1.x + self.impulse.2 * ez[0],
                    -cdot1.y + self.impulse.2 * ez[1],
                );
                let reduced = self.solve22(rhs);
                impulse = (reduced.x, reduced.y, -self.impulse.2);
                self.impulse.0 += reduced.x;
                self.impulse.1 += reduced.y;
                self.impulse.2 = 0.0;
            } else {
                self.impulse.0 += impulse.0;
                self.impulse.1 += impulse.1;
                self.impulse.2 += impulse.2;
            }
            let p = Vec2::new(impulse.0, impulse.1);
            va -= m_a * p;
            wa -= i_a * (cross(ra, p) + impulse.2);
            vb += m_b * p;
            wb += i_b * (cross(rb, p) + impulse.2);
        } else {
            let cdot = vb + cross_sv(wb, rb) - va - cross_sv(wa, ra);
            let impulse = self.solve22(-cdot);
            self.impulse.0 += impulse.x;
            self.impulse.1 += impulse.y;
            va -= m_a * impulse;
            wa -= i_a * cross(ra, impulse);
            vb += m_b * impulse;
            wb += i_b * cross(rb, impulse);
        }
        ba.v = va;
        ba.w = wa;
        bb.v = vb;
        bb.w = wb;
    }

    /// One position pass; returns whether the joint is within the slops.
    pub fn solve_position(&self, bodies: &mut [SolverBody], masses: &[BodyMass]) -> bool {
        let (ma, mb) = (&masses[self.a], &masses[self.b]);
        let (m_a, m_b, i_a, i_b) = (ma.inv_mass, mb.inv_mass, ma.inv_inertia, mb.inv_inertia);
        let (ba, bb) = pair_mut(bodies, self.a, self.b);
        let (mut ca, mut aa, mut cb, mut ab) = (ba.c, ba.a, bb.c, bb.a);
        let mut angular_error = 0.0f32;
        if self.limit_state != LimitState::Inactive {
            let angle = self.angle(aa, ab);
            let c = if self.limit_state == LimitState::AtLower {
                let c = angle - self.lower;
                angular_error = -c;
                (c + ANGULAR_SLOP).clamp(-MAX_ANGULAR_CORRECTION, 0.0)
            } else {
                let c = angle - self.upper;
                angular_error = c;
                (c - ANGULAR_SLOP).clamp(0.0, MAX_ANGULAR_CORRECTION)
            };
            let limit_impulse = -self.motor_mass * c;
            aa -= i_a * limit_impulse;
            ab += i_b * limit_impulse;
        }
        let ra = Rot::new(aa).apply(self.local_anchor_a - ma.local_center);
        let rb = Rot::new(ab).apply(self.local_anchor_b - mb.local_center);
        let c = cb + rb - ca - ra;
        let position_error = c.length();
        let k11 = m_a + m_b + i_a * ra.y * ra.y + i_b * rb.y * rb.y;
        let k21 = -i_a * ra.x * ra.y - i_b * rb.x * rb.y;
        let k22 = m_a + m_b + i_a * ra.x * ra.x + i_b * rb.x * rb.x;
        let impulse = -solve2((k11, k21, k21, k22), c);
        ca -= m_a * impulse;
        aa -= i_a * cross(ra, impulse);
        cb += m_b * impulse;
        ab += i_b * cross(rb, impulse);
        ba.c = ca;
        ba.a = aa;
        bb.c = cb;
        bb.a = ab;
        position_error <= LINEAR_SLOP && angular_error <= ANGULAR_SLOP
    }

    /// `mass⁻¹ · b` for the full 3 × 3 matrix, by Cramer's rule (`b2Mat33::Solve33`).
    fn solve33(&self, b: (f32, f32, f32)) -> (f32, f32, f32) {
        let [ex, ey, ez] = self.mass;
        let b = [b.0, b.1, b.2];
        let det = self.inv_det33;
        (
            det * dot3(b, self.ey_cross_ez),
            det * dot3(ex, cross3(b, ez)),
            det * dot3(ex, cross3(ey, b)),
        )
    }

    /// The upper-left 2 × 2 block's inverse times `b` (`b2Mat33::Solve22`).
    fn solve22(&self, b: Vec2) -> Vec2 {
        let [ex, ey, _] = self.mass;
        let det = self.inv_det22;
        Vec2::new(
            det * (ey[1] * b.x - ey[0] * b.y),
            det * (ex[0] * b.y - ex[1] * b.x),
        )
    }
}

/// `u × v` for 3-vectors.
fn cross3(u: [f32; 3], v: [f32; 3]) -> [f32; 3] {
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

/// `u · v` for 3-vectors.
fn dot3(u: [f32; 3], v: [f32; 3]) -> f32 {
    u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
}

/// `1 / x`, or 0 for `x = 0` (Box2D's convention for singular matrices).
fn inverse_or_zero(x: f32) -> f32 {
    if x != 0.0 { 1.0 / x } else { x }
}

/// `A⁻¹ · b` for `A` given as columns (`ex.x, ex.y, ey.x, ey.y`), zero where singular.
fn solve2((a11, a21, a12, a22): (f32, f32, f32, f32), b: Vec2) -> Vec2 {
    let mut det = a11 * a22 - a12 * a21;
    if det != 0.0 {
        det = 1.0 / det;
    }
    Vec2::new(det * (a22 * b.x - a12 * b.y), det * (a11 * b.y - a21 * b.x))
}

/// Mutable references to two distinct elements.
#[inline]
fn pair_mut<T>(items: &mut [T], a: usize, b: usize) -> (&mut T, &mut T) {
    assert_ne!(a, b, "a joint joins two bodies");
    if a < b {
        let (left, right) = items.split_at_mut(b);
        (&mut left[a], &mut right[0])
    } else {
        let (left, right) = items.split_at_mut(a);
        (&mut right[0], &mut left[b])
    }
}
