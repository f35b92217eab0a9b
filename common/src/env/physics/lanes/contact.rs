//! One contact constraint per lane, all on the same body:
//! [`ContactConstraint::solve_velocity`] per lane, lanes without a constraint left alone.

use super::super::contact::ContactConstraint;
use super::BodyLanes;
use super::wide::{F32s, Mask, V2s, cross, cross_sv, dot};

/// One point's velocity rows per lane.
#[derive(Debug, Clone, Copy)]
struct PointLanes {
    r_b: V2s,
    normal_impulse: F32s,
    tangent_impulse: F32s,
    normal_mass: F32s,
    tangent_mass: F32s,
}

/// What [`ContactConstraint::solve_velocity`] reads and writes, per lane, for constraints on
/// the same body in every lane that has one.
#[derive(Debug, Clone)]
pub(super) struct ContactLanes {
    body: usize,
    /// Lanes whose constraint solves one point, and two (with the block solver); a lane in
    /// neither has no constraint here.
    one: Mask,
    two: Mask,
    inv_mass: F32s,
    inv_inertia: F32s,
    friction: F32s,
    normal: V2s,
    points: [PointLanes; 2],
    /// The block solver's matrix and its inverse.
    k: [[F32s; 2]; 2],
    normal_mass: [[F32s; 2]; 2],
}

impl ContactLanes {
    /// Constraints on `body`, none in any lane yet.
    pub fn new(body: usize) -> ContactLanes {
        let point = PointLanes {
            r_b: V2s::ZERO,
            normal_impulse: F32s::ZERO,
            tangent_impulse: F32s::ZERO,
            normal_mass: F32s::ZERO,
            tangent_mass: F32s::ZERO,
        };
        ContactLanes {
            body,
            one: Mask::NONE,
            two: Mask::NONE,
            inv_mass: F32s::ZERO,
            inv_inertia: F32s::ZERO,
            friction: F32s::ZERO,
            normal: V2s::ZERO,
            points: [point; 2],
            k: [[F32s::ZERO; 2]; 2],
            normal_mass: [[F32s::ZERO; 2]; 2],
        }
    }

    /// Lane `l` set from `c` (on this body) as its velocity passes start.
    pub fn load(&mut self, l: usize, c: &ContactConstraint) {
        assert_eq!(c.body, self.body, "the constraint's body");
        self.one.set(l, c.count == 1);
        self.two.set(l, c.count == 2);
        self.inv_mass.set(l, c.inv.0);
        self.inv_inertia.set(l, c.inv.1);
        self.friction.set(l, c.friction);
        self.normal.set(l, c.normal);
        for (lanes, p) in self.points.iter_mut().zip(&c.points) {
            lanes.r_b.set(l, p.r_b);
            lanes.normal_impulse.set(l, p.normal_impulse);
            lanes.tangent_impulse.set(l, p.tangent_impulse);
            lanes.normal_mass.set(l, p.normal_mass);
            lanes.tangent_mass.set(l, p.tangent_mass);
        }
        for (lanes, values) in self.k.iter_mut().zip(c.k) {
            for (lanes, value) in lanes.iter_mut().zip(values) {
                lanes.set(l, value);
            }
        }
        for (lanes, values) in self.normal_mass.iter_mut().zip(c.normal_mass) {
            for (lanes, value) in lanes.iter_mut().zip(values) {
                lanes.set(l, value);
            }
        }
    }

    /// Writes lane `l`'s impulses (all a velocity pass changes of a constraint) to `c`.
    pub fn store(&self, l: usize, c: &mut ContactConstraint) {
        for (lanes, p) in self.points.iter().zip(&mut c.points) {
            p.normal_impulse = lanes.normal_impulse.get(l);
            p.tangent_impulse = lanes.tangent_impulse.get(l);
        }
    }

    /// [`ContactConstraint::solve_velocity`] in every lane that has a constraint: the
    /// friction rows, then the normal row of one point or the block solver of two (each
    /// computed only if some lane takes it). Other lanes' velocities are not changed.
    #[inline(always)]
    pub fn solve_velocity(&mut self, bodies: &mut [BodyLanes]) {
        let (mb, ib) = (self.inv_mass, self.inv_inertia);
        let normal = self.normal;
        let tangent = normal.right_perp();
        let body = bodies[self.body];
        let (mut v, mut w) = (body.v, body.w);
        for (j, solves) in [self.one | self.two, self.two].into_iter().enumerate() {
            let p = &mut self.points[j];
            let dv = v + cross_sv(w, p.r_b);
            let vt = dot(dv, tangent);
            let lambda = p.tangent_mass * -vt;
            let max_friction = self.friction * p.normal_impulse;
            let new = (p.tangent_impulse + lambda).clamp(-max_friction, max_friction);
            let lambda = new - p.tangent_impulse;
            p.tangent_impulse = solves.select(new, p.tangent_impulse);
            let impulse = lambda * tangent;
            v = solves.select2(v + mb * impulse, v);
            w = solves.select(w + ib * cross(p.r_b, impulse), w);
        }
        if self.one.any() {
            let p = &mut self.points[0];
            let dv = v + cross_sv(w, p.r_b);
            let vn = dot(dv, normal);
            let lambda = -p.normal_mass * vn;
            let new = (p.normal_impulse + lambda).max_zero();
            let lambda = new - p.normal_impulse;
            p.normal_impulse = self.one.select(new, p.normal_impulse);
            let impulse = lambda * normal;
            v = self.one.select2(v + mb * impulse, v);
            w = self.one.select(w + ib * cross(p.r_b, impulse), w);
        }
        if self.two.any() {
            (v, w) = self.solve_block((v, w));
        }
        bodies[self.body] = BodyLanes { v, w };
    }

    /// The two-point block solver in the lanes that use it: the total impulses x ≥ 0 with
    /// relative normal velocities vn = K·x + b ≥ 0 and x·vn = 0, trying both points active,
    /// the first alone, the second alone, then neither (no change where none fits).
    #[inline(always)]
    fn solve_block(&mut self, (v, w): (V2s, F32s)) -> (V2s, F32s) {
        let (mb, ib) = (self.inv_mass, self.inv_inertia);
        let normal = self.normal;
        let zero = F32s::ZERO;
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
        let both = x_both.0.ge(zero) & x_both.1.ge(zero);
        let x1 = -self.points[0].normal_mass * b.0;
        let first = x1.ge(zero) & (k[0][1] * x1 + b.1).ge(zero);
        let x2 = -self.points[1].normal_mass * b.1;
        let second = x2.ge(zero) & (k[1][0] * x2 + b.0).ge(zero);
        let neither = b.0.ge(zero) & b.1.ge(zero);
        let x = (
            both.select(x_both.0, first.select(x1, zero)),
            both.select(x_both.1, (!first & second).select(x2, zero)),
        );
        let solves = self.two & (both | first | second | neither);
        let d = (x.0 - a.0, x.1 - a.1);
        let p1 = d.0 * normal;
        let p2 = d.1 * normal;
        let v = solves.select2(v + mb * (p1 + p2), v);
        let w = solves.select(w + ib * (cross(r1, p1) + cross(r2, p2)), w);
        self.points[0].normal_impulse = solves.select(x.0, a.0);
        self.points[1].normal_impulse = solves.select(x.1, a.1);
        (v, w)
    }
}
