//! A rigid-body solver following Box2D 2.3's published method, for the walker scene (to be
//! written: see the submodules).

pub(crate) mod math;
pub(crate) mod toi;
