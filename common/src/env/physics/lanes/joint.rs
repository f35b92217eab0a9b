//! One revolute joint of every lane's world: [`RevoluteJoint::solve_velocity`] per lane.

use super::super::joint::{LimitState, RevoluteJoint};
use super::wide::{F32s, Mask, V2s, cross, cross_sv, cross3, dot3};
use super::{BodyLanes, Velocities};

/// What [`RevoluteJoint::solve_velocity`] reads and writes, per lane, for a joint between
/// the same two bodies in every lane.
#[derive(Debug, Clone)]
pub(super) struct JointLanes {
    a: usize,
    b: usize,
    m_a: F32s,
    m_b: F32s,
    i_a: F32s,
    i_b: F32s,
    r_a: V2s,
    r_b: V2s,
    /// The effective mass's columns.
    mass: [[F32s; 3]; 3],
    ey_cross_ez: [F32s; 3],
    inv_det33: F32s,
    inv_det22: F32s,
    motor_mass: F32s,
    motor_speed: F32s,
    /// The motor's impulse bound, `dt · max_motor_torque`.
    max_motor_impulse: F32s,
    /// The limit holds (at either side), and holds at its lower side.
    limited: Mask,
    at_lower: Mask,
    impulse: [F32s; 3],
    motor_impulse: F32s,
}

impl JointLanes {
    /// A joint between bodies `a` and `b`, zero in every lane.
    pub fn new(a: usize, b: usize) -> JointLanes {
        JointLanes {
            a,
            b,
            m_a: F32s::ZERO,
            m_b: F32s::ZERO,
            i_a: F32s::ZERO,
            i_b: F32s::ZERO,
            r_a: V2s::ZERO,
            r_b: V2s::ZERO,
            mass: [[F32s::ZERO; 3]; 3],
            ey_cross_ez: [F32s::ZERO; 3],
            inv_det33: F32s::ZERO,
            inv_det22: F32s::ZERO,
            motor_mass: F32s::ZERO,
            motor_speed: F32s::ZERO,
            max_motor_impulse: F32s::ZERO,
            limited: Mask::NONE,
            at_lower: Mask::NONE,
            impulse: [F32s::ZERO; 3],
            motor_impulse: F32s::ZERO,
        }
    }

    /// Lane `l` set from `joint` (between the same bodies) as its velocity passes start in
    /// a step of `dt` seconds.
    pub fn load(&mut self, l: usize, joint: &RevoluteJoint, dt: f32) {
        assert_eq!((joint.a, joint.b), (self.a, self.b), "the joint's bodies");
        let [m_a, m_b, i_a, i_b] = joint.inv;
        self.m_a.set(l, m_a);
        self.m_b.set(l, m_b);
        self.i_a.set(l, i_a);
        self.i_b.set(l, i_b);
        self.r_a.set(l, joint.r_a);
        self.r_b.set(l, joint.r_b);
        for (column, values) in self.mass.iter_mut().zip(joint.mass) {
            for (lanes, value) in column.iter_mut().zip(values) {
                lanes.set(l, value);
            }
        }
        for (lanes, value) in self.ey_cross_ez.iter_mut().zip(joint.ey_cross_ez) {
            lanes.set(l, value);
        }
        self.inv_det33.set(l, joint.inv_det33);
        self.inv_det22.set(l, joint.inv_det22);
        self.motor_mass.set(l, joint.motor_mass);
        self.motor_speed.set(l, joint.motor_speed);
        self.max_motor_impulse.set(l, dt * joint.max_motor_torque);
        self.limited
            .set(l, joint.limit_state != LimitState::Inactive);
        self.at_lower
            .set(l, joint.limit_state == LimitState::AtLower);
        let (x, y, z) = joint.impulse;
        for (lanes, value) in self.impulse.iter_mut().zip([x, y, z]) {
            lanes.set(l, value);
        }
        self.motor_impulse.set(l, joint.motor_impulse);
    }

    /// Writes lane `l`'s impulses (all a velocity pass changes of a joint) to `joint`.
    pub fn store(&self, l: usize, joint: &mut RevoluteJoint) {
        let [x, y, z] = self.impulse.map(|i| i.get(l));
        joint.impulse = (x, y, z);
        joint.motor_impulse = self.motor_impulse.get(l);
    }

    /// [`RevoluteJoint::solve_velocity`] in every lane: the motor, then the point alone
    /// where the limit is inactive and the point with the limit where it holds (each side
    /// computed only if some lane takes it).
    #[inline(always)]
    pub fn solve_velocity(&mut self, bodies: &mut [BodyLanes]) {
        let (ba, bb) = (bodies[self.a], bodies[self.b]);
        let (mut wa, mut wb) = (ba.w, bb.w);

        let cdot = wb - wa - self.motor_speed;
        let impulse = -self.motor_mass * cdot;
        let old = self.motor_impulse;
        let max = self.max_motor_impulse;
        self.motor_impulse = (old + impulse).clamp(-max, max);
        let impulse = self.motor_impulse - old;
        wa = wa - self.i_a * impulse;
        wb = wb + self.i_b * impulse;

        let start = (ba.v, wa, bb.v, wb);
        let (velocities, impulse) = if !self.limited.any() {
            self.solve_free(start)
        } else if self.limited.all() {
            self.solve_limited(start)
        } else {
            let (free, free_impulse) = self.solve_free(start);
            let (limited, limited_impulse) = self.solve_limited(start);
            let m = self.limited;
            let velocities = (
                m.select2(limited.0, free.0),
                m.select(limited.1, free.1),
                m.select2(limited.2, free.2),
                m.select(limited.3, free.3),
            );
            // Written out: as `array::from_fn` the selection is not always inlined.
            let (l, f) = (limited_impulse, free_impulse);
            let impulse = [
                m.select(l[0], f[0]),
                m.select(l[1], f[1]),
                m.select(l[2], f[2]),
            ];
            (velocities, impulse)
        };
        self.impulse = impulse;
        let (va, wa, vb, wb) = velocities;
        bodies[self.a] = BodyLanes { v: va, w: wa };
        bodies[self.b] = BodyLanes { v: vb, w: wb };
    }

    /// The point constraint alone (the limit inactive): the bodies' velocities and the
    /// accumulated impulses after it.
    #[inline(always)]
    fn solve_free(&self, (va, wa, vb, wb): Velocities) -> (Velocities, [F32s; 3]) {
        let cdot = vb + cross_sv(wb, self.r_b) - va - cross_sv(wa, self.r_a);
        let impulse = self.solve22(-cdot);
        let accumulated = [
            self.impulse[0] + impulse.x,
            self.impulse[1] + impulse.y,
            self.impulse[2],
        ];
        let velocities = (
            va - self.m_a * impulse,
            wa - self.i_a * cross(self.r_a, impulse),
            vb + self.m_b * impulse,
            wb + self.i_b * cross(self.r_b, impulse),
        );
        (velocities, accumulated)
    }

    /// The point and the limit together, or the point re-solved alone where the limit's
    /// accumulated impulse would cross to the wrong side: the bodies' velocities and the
    /// accumulated impulses after it.
    #[inline(always)]
    fn solve_limited(&self, (va, wa, vb, wb): Velocities) -> (Velocities, [F32s; 3]) {
        let cdot1 = vb + cross_sv(wb, self.r_b) - va - cross_sv(wa, self.r_a);
        let cdot2 = wb - wa;
        let solved = self.solve33([cdot1.x, cdot1.y, cdot2]);
        let impulse = [-solved[0], -solved[1], -solved[2]];
        let held = self.impulse[2];
        let new_limit = held + impulse[2];
        let flips = (self.at_lower & new_limit.lt(F32s::ZERO))
            | (!self.at_lower & new_limit.gt(F32s::ZERO));
        let ez = self.mass[2];
        let rhs = V2s {
            x: -cdot1.x + held * ez[0],
            y: -cdot1.y + held * ez[1],
        };
        let reduced = self.solve22(rhs);
        let impulse = [
            flips.select(reduced.x, impulse[0]),
            flips.select(reduced.y, impulse[1]),
            flips.select(-held, impulse[2]),
        ];
        let accumulated = [
            self.impulse[0] + impulse[0],
            self.impulse[1] + impulse[1],
            flips.select(F32s::ZERO, held + impulse[2]),
        ];
        let p = V2s {
            x: impulse[0],
            y: impulse[1],
        };
        let velocities = (
            va - self.m_a * p,
            wa - self.i_a * (cross(self.r_a, p) + impulse[2]),
            vb + self.m_b * p,
            wb + self.i_b * (cross(self.r_b, p) + impulse[2]),
        );
        (velocities, accumulated)
    }

    /// The joint module's `solve33` per lane.
    #[inline(always)]
    fn solve33(&self, b: [F32s; 3]) -> [F32s; 3] {
        let [ex, ey, ez] = self.mass;
        let det = self.inv_det33;
        [
            det * dot3(b, self.ey_cross_ez),
            det * dot3(ex, cross3(b, ez)),
            det * dot3(ex, cross3(ey, b)),
        ]
    }

    /// The joint module's `solve22` per lane.
    #[inline(always)]
    fn solve22(&self, b: V2s) -> V2s {
        let [ex, ey, _] = self.mass;
        let det = self.inv_det22;
        V2s {
            x: det * (ey[1] * b.x - ey[0] * b.y),
            y: det * (ex[0] * b.y - ex[1] * b.x),
        }
    }
}
