//! A rigid-body solver following Box2D 2.3's published method, for the walker's world
//! (docs/env-fidelity.md §2 says why stride reproduces Box2D's step rather than using a
//! general engine's):
//!
//! - [`math`]: f32 vectors, rotations and transforms.
//! - [`shape`]: polygons and edges as Box2D stores them, their mass and bounding boxes.
//! - [`collide`]: edge-polygon and polygon-polygon contact manifolds.
//! - [`toi`]: closest distance and time of impact of convex shapes.
//! - [`contact`]: the contact constraints (velocity, block solver, position).
//! - [`joint`]: the revolute joint with motor and limit.
//! - [`lanes`]: the velocity passes of several worlds at once, one world per SIMD lane.
//! - [`world`]: bodies, contacts and the step: collide, solve, broad phase, time of impact.

pub(crate) mod collide;
pub(crate) mod contact;
pub(crate) mod joint;
pub(crate) mod lanes;
pub(crate) mod math;
pub(crate) mod shape;
pub(crate) mod toi;
pub(crate) mod world;

#[cfg(test)]
mod collide_cases;
#[cfg(test)]
mod recorded;
