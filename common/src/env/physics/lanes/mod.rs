//! The velocity passes of several worlds at once, one world per lane: every f32 that the
//! joints' and contacts' velocity rows read or write is held as one value per lane
//! ([`wide`]), and each operation of [`RevoluteJoint::solve_velocity`] and
//! [`ContactConstraint::solve_velocity`] is done for all lanes by one element-wise loop,
//! which the compiler turns into SIMD instructions.
//!
//! Contract: in every lane the operations are the scalar solver's, the same IEEE f32
//! operations in the same order (Rust neither fuses nor reassociates them, on any instruction
//! set), so each world ends its passes with bit for bit the velocities and impulses of
//! [`super::world::World`]'s own passes. Where the scalar solver branches (the joint limit
//! active or not, at its lower or upper side, its impulse changing sign; a contact's one
//! point or two, the block solver's four cases), the lanes compute both sides and each takes
//! its own; lanes without a given constraint keep their values.
//!
//! The worlds must share their joints: the same bodies joined in the same order. Their
//! contacts may differ: a contact touches one body (the other side is static terrain), so
//! contacts on different bodies commute exactly, and a world's contacts are solved in lanes by
//! body, each body's in the world's order ([`ContactLanes`] holds the k-th contact on one body
//! of every world that has one).

mod contact;
mod joint;
mod wide;

use std::sync::LazyLock;

use super::contact::{ContactConstraint, SolverBody};
use super::joint::RevoluteJoint;
use contact::ContactLanes;
use joint::JointLanes;
use wide::{F32s, V2s};

/// Worlds solved together.
pub(crate) const LANES: usize = 16;

/// The instruction-set level of this CPU, detected once.
static ARCH: LazyLock<pulp::Arch> = LazyLock::new(pulp::Arch::new);

/// A solver body's velocities per lane.
#[derive(Debug, Clone, Copy)]
struct BodyLanes {
    v: V2s,
    w: F32s,
}

/// Two bodies' velocities: `(v_a, w_a, v_b, w_b)`.
type Velocities = (V2s, F32s, V2s, F32s);

/// The solver bodies' velocities, joints and contact constraints of up to [`LANES`] worlds
/// that share their joints, between their velocity passes' start and end.
#[derive(Debug, Clone)]
pub(crate) struct Lanes {
    bodies: Vec<BodyLanes>,
    joints: Vec<JointLanes>,
    /// Per body, its first, second, … contact constraint of each world.
    contacts: Vec<Vec<ContactLanes>>,
    dt: f32,
}

impl Lanes {
    /// Lanes for worlds of `body_count` solver bodies whose joints, in solving order, join
    /// the bodies `joints` (two distinct bodies each), stepped by `dt` seconds. Lanes left
    /// unloaded solve zeros.
    pub fn new(body_count: usize, joints: &[(usize, usize)], dt: f32) -> Lanes {
        let joints = joints
            .iter()
            .map(|&(a, b)| {
                assert!(a != b && a.max(b) < body_count, "joint between {a} and {b}");
                JointLanes::new(a, b)
            })
            .collect();
        let body = BodyLanes {
            v: V2s::ZERO,
            w: F32s::ZERO,
        };
        Lanes {
            bodies: vec![body; body_count],
            joints,
            contacts: vec![Vec::new(); body_count],
            dt,
        }
    }

    /// Loads lane `l` with a world's solver bodies and contact constraints (in solving
    /// order) as its velocity passes start.
    pub fn load(&mut self, l: usize, bodies: &[SolverBody], contacts: &[ContactConstraint]) {
        assert_eq!(bodies.len(), self.bodies.len(), "solver bodies");
        for (lanes, b) in self.bodies.iter_mut().zip(bodies) {
            lanes.v.set(l, b.v);
            lanes.w.set(l, b.w);
        }
        let mut rank = vec![0; self.bodies.len()];
        for c in contacts {
            let slots = &mut self.contacts[c.body];
            if slots.len() == rank[c.body] {
                slots.push(ContactLanes::new(c.body));
            }
            slots[rank[c.body]].load(l, c);
            rank[c.body] += 1;
        }
    }

    /// Loads lane `l`'s joint `slot` (in solving order; joining the bodies given to
    /// [`Lanes::new`]) as its velocity passes start.
    pub fn load_joint(&mut self, l: usize, slot: usize, joint: &RevoluteJoint) {
        self.joints[slot].load(l, joint, self.dt);
    }

    /// Writes lane `l`'s velocities and contact impulses back to the world it was loaded
    /// from.
    pub fn store(&self, l: usize, bodies: &mut [SolverBody], contacts: &mut [ContactConstraint]) {
        for (lanes, b) in self.bodies.iter().zip(bodies) {
            b.v = lanes.v.get(l);
            b.w = lanes.w.get(l);
        }
        let mut rank = vec![0; self.bodies.len()];
        for c in contacts {
            self.contacts[c.body][rank[c.body]].store(l, c);
            rank[c.body] += 1;
        }
    }

    /// Writes lane `l`'s joint `slot`'s impulses back to the joint it was loaded from.
    pub fn store_joint(&self, l: usize, slot: usize, joint: &mut RevoluteJoint) {
        self.joints[slot].store(l, joint);
    }

    /// `passes` velocity passes: in each, every lane's joints in order, then its contacts.
    /// Compiled for the widest SIMD level this CPU has (SSE2, AVX2 or AVX-512); the bits
    /// are the same on each.
    pub fn solve(&mut self, passes: usize) {
        ARCH.dispatch(Passes {
            lanes: self,
            passes,
        });
    }

    /// One velocity pass.
    #[inline(always)]
    fn pass(&mut self) {
        for j in &mut self.joints {
            j.solve_velocity(&mut self.bodies);
        }
        // Rank by rank across the bodies, so that neighbouring solves are independent.
        let ranks = self.contacts.iter().map(Vec::len).max().unwrap_or(0);
        for rank in 0..ranks {
            for slots in &mut self.contacts {
                if let Some(c) = slots.get_mut(rank) {
                    c.solve_velocity(&mut self.bodies);
                }
            }
        }
    }
}

/// [`Lanes::solve`]'s passes, as pulp compiles them once per SIMD level.
struct Passes<'a> {
    lanes: &'a mut Lanes,
    passes: usize,
}

impl pulp::WithSimd for Passes<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        for _ in 0..self.passes {
            self.lanes.pass();
        }
    }
}
