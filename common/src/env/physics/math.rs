//! Vectors, rotations and transforms in f32, with the operation order of Box2D 2.3's
//! `b2Math.h` (so that results agree with Box2D's to the last bits where the inputs do).

use std::ops::{Add, AddAssign, Mul, Neg, Sub, SubAssign};

/// A 2-D vector.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct Vec2 {
    pub x: f32,
    pub y: f32,
}

impl Vec2 {
    /// The zero vector.
    pub const ZERO: Vec2 = Vec2 { x: 0.0, y: 0.0 };

    /// `(x, y)`.
    pub const fn new(x: f32, y: f32) -> Vec2 {
        Vec2 { x, y }
    }

    /// From a tuple.
    pub fn from_tuple(t: (f32, f32)) -> Vec2 {
        Vec2::new(t.0, t.1)
    }

    /// As a tuple.
    pub fn tuple(self) -> (f32, f32) {
        (self.x, self.y)
    }

    /// Euclidean length.
    pub fn length(self) -> f32 {
        (self.x * self.x + self.y * self.y).sqrt()
    }

    /// Squared length.
    pub fn length_squared(self) -> f32 {
        self.x * self.x + self.y * self.y
    }

    /// This vector scaled to unit length, and the length it had; a vector shorter than
    /// `f32::EPSILON` is left as it is and reports length 0 (Box2D's `Normalize`).
    pub fn normalized(self) -> (Vec2, f32) {
        let length = self.length();
        if length < f32::EPSILON {
            return (self, 0.0);
        }
        let inv = 1.0 / length;
        (Vec2::new(self.x * inv, self.y * inv), length)
    }

    /// The vector turned by −90°: `cross(v, 1)` in Box2D's notation.
    pub fn right_perp(self) -> Vec2 {
        Vec2::new(self.y, -self.x)
    }

    /// The vector turned by +90°: `cross(1, v)`.
    pub fn left_perp(self) -> Vec2 {
        Vec2::new(-self.y, self.x)
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}

impl AddAssign for Vec2 {
    fn add_assign(&mut self, o: Vec2) {
        self.x += o.x;
        self.y += o.y;
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}

impl SubAssign for Vec2 {
    fn sub_assign(&mut self, o: Vec2) {
        self.x -= o.x;
        self.y -= o.y;
    }
}

impl Neg for Vec2 {
    type Output = Vec2;
    fn neg(self) -> Vec2 {
        Vec2::new(-self.x, -self.y)
    }
}

impl Mul<Vec2> for f32 {
    type Output = Vec2;
    fn mul(self, v: Vec2) -> Vec2 {
        Vec2::new(self * v.x, self * v.y)
    }
}

/// `a · b`.
pub(crate) fn dot(a: Vec2, b: Vec2) -> f32 {
    a.x * b.x + a.y * b.y
}

/// `a × b` (the z of the 3-D cross product).
pub(crate) fn cross(a: Vec2, b: Vec2) -> f32 {
    a.x * b.y - a.y * b.x
}

/// `s × v` for a scalar (z-axis) `s`: `(−s·v.y, s·v.x)`.
pub(crate) fn cross_sv(s: f32, v: Vec2) -> Vec2 {
    Vec2::new(-s * v.y, s * v.x)
}

/// A rotation, stored as its sine and cosine.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Rot {
    pub s: f32,
    pub c: f32,
}

impl Rot {
    /// No rotation.
    pub const IDENTITY: Rot = Rot { s: 0.0, c: 1.0 };

    /// The rotation by `angle` radians.
    pub fn new(angle: f32) -> Rot {
        Rot {
            s: angle.sin(),
            c: angle.cos(),
        }
    }

    /// `R · v`.
    pub fn apply(self, v: Vec2) -> Vec2 {
        Vec2::new(self.c * v.x - self.s * v.y, self.s * v.x + self.c * v.y)
    }

    /// `Rᵀ · v`.
    pub fn apply_inverse(self, v: Vec2) -> Vec2 {
        Vec2::new(self.c * v.x + self.s * v.y, -self.s * v.x + self.c * v.y)
    }
}

/// A rigid transform: rotation `q` then translation `p`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Transform {
    pub p: Vec2,
    pub q: Rot,
}

impl Transform {
    /// The identity.
    pub const IDENTITY: Transform = Transform {
        p: Vec2::ZERO,
        q: Rot::IDENTITY,
    };

    /// The transform of a body at origin `p` with angle `angle`.
    pub fn new(p: Vec2, angle: f32) -> Transform {
        Transform {
            p,
            q: Rot::new(angle),
        }
    }

    /// `q · v + p`.
    pub fn apply(&self, v: Vec2) -> Vec2 {
        Vec2::new(
            (self.q.c * v.x - self.q.s * v.y) + self.p.x,
            (self.q.s * v.x + self.q.c * v.y) + self.p.y,
        )
    }

    /// `qᵀ · (v − p)`.
    pub fn apply_inverse(&self, v: Vec2) -> Vec2 {
        let px = v.x - self.p.x;
        let py = v.y - self.p.y;
        Vec2::new(
            self.q.c * px + self.q.s * py,
            -self.q.s * px + self.q.c * py,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_transform_and_its_inverse_cancel() {
        let xf = Transform::new(Vec2::new(1.5, -2.0), 0.7);
        let v = Vec2::new(0.3, 0.9);
        let back = xf.apply_inverse(xf.apply(v));
        assert!((back - v).length() < 1e-6, "{back:?}");
    }

    #[test]
    fn crosses_follow_the_right_hand_rule() {
        let x = Vec2::new(1.0, 0.0);
        let y = Vec2::new(0.0, 1.0);
        assert_eq!(cross(x, y), 1.0);
        assert_eq!(cross_sv(1.0, x), y);
        assert_eq!(x.right_perp(), Vec2::new(0.0, -1.0));
        assert_eq!(x.left_perp(), y);
    }
}
