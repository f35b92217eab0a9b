//! Box2D's recorded manifolds against [`super::collide`] (to be written).
