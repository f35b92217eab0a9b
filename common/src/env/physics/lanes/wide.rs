//! Arithmetic on one value per lane: [`F32s`] (an f32 per lane), [`V2s`] (a [`Vec2`] per
//! lane) and [`Mask`] (a flag per lane). Every operation is an element-wise loop over the
//! lanes doing the scalar operation its name says, in [`super::super::math`]'s order, which
//! the compiler turns into SIMD instructions; nothing is fused, reordered or reassociated, so
//! each lane gets the bits that the scalar code gets.

use std::ops::{Add, BitAnd, BitOr, Mul, Neg, Not, Sub};

use super::super::math::Vec2;
use super::LANES;

/// One f32 per lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct F32s([f32; LANES]);

/// One flag per lane.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Mask([bool; LANES]);

/// One [`Vec2`] per lane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct V2s {
    pub x: F32s,
    pub y: F32s,
}

impl F32s {
    /// 0 in every lane.
    pub const ZERO: F32s = F32s([0.0; LANES]);

    /// Lane `l`.
    #[inline(always)]
    pub fn get(&self, l: usize) -> f32 {
        self.0[l]
    }

    /// Sets lane `l`.
    #[inline(always)]
    pub fn set(&mut self, l: usize, value: f32) {
        self.0[l] = value;
    }

    #[inline(always)]
    fn zip(self, o: F32s, f: impl Fn(f32, f32) -> f32) -> F32s {
        F32s(std::array::from_fn(|l| f(self.0[l], o.0[l])))
    }

    #[inline(always)]
    fn compare(self, o: F32s, f: impl Fn(f32, f32) -> bool) -> Mask {
        Mask(std::array::from_fn(|l| f(self.0[l], o.0[l])))
    }

    /// `self < o` per lane.
    #[inline(always)]
    pub fn lt(self, o: F32s) -> Mask {
        self.compare(o, |a, b| a < b)
    }

    /// `self > o` per lane.
    #[inline(always)]
    pub fn gt(self, o: F32s) -> Mask {
        self.compare(o, |a, b| a > b)
    }

    /// `self >= o` per lane.
    #[inline(always)]
    pub fn ge(self, o: F32s) -> Mask {
        self.compare(o, |a, b| a >= b)
    }

    /// [`f32::clamp`] per lane, as it is written (below `lo` gives `lo`, then above `hi`
    /// gives `hi`), without its check that `lo ≤ hi`.
    #[inline(always)]
    pub fn clamp(self, lo: F32s, hi: F32s) -> F32s {
        let x = self.lt(lo).select(lo, self);
        x.gt(hi).select(hi, x)
    }

    /// `f32::max(self, 0.0)` per lane.
    #[inline(always)]
    pub fn max_zero(self) -> F32s {
        F32s(self.0.map(|a| a.max(0.0)))
    }
}

impl Mask {
    /// No lane set.
    pub const NONE: Mask = Mask([false; LANES]);

    /// Sets lane `l`.
    #[inline(always)]
    pub fn set(&mut self, l: usize, value: bool) {
        self.0[l] = value;
    }

    /// Per lane, `a` where set, else `b`.
    #[inline(always)]
    pub fn select(self, a: F32s, b: F32s) -> F32s {
        F32s(std::array::from_fn(
            |l| if self.0[l] { a.0[l] } else { b.0[l] },
        ))
    }

    /// [`Mask::select`] for vectors.
    #[inline(always)]
    pub fn select2(self, a: V2s, b: V2s) -> V2s {
        V2s {
            x: self.select(a.x, b.x),
            y: self.select(a.y, b.y),
        }
    }

    /// Whether any lane is set.
    pub fn any(self) -> bool {
        self.0.contains(&true)
    }

    /// Whether every lane is set.
    pub fn all(self) -> bool {
        !self.0.contains(&false)
    }
}

impl BitAnd for Mask {
    type Output = Mask;
    #[inline(always)]
    fn bitand(self, o: Mask) -> Mask {
        Mask(std::array::from_fn(|l| self.0[l] & o.0[l]))
    }
}

impl BitOr for Mask {
    type Output = Mask;
    #[inline(always)]
    fn bitor(self, o: Mask) -> Mask {
        Mask(std::array::from_fn(|l| self.0[l] | o.0[l]))
    }
}

impl Not for Mask {
    type Output = Mask;
    #[inline(always)]
    fn not(self) -> Mask {
        Mask(self.0.map(|m| !m))
    }
}

impl Add for F32s {
    type Output = F32s;
    #[inline(always)]
    fn add(self, o: F32s) -> F32s {
        self.zip(o, |a, b| a + b)
    }
}

impl Sub for F32s {
    type Output = F32s;
    #[inline(always)]
    fn sub(self, o: F32s) -> F32s {
        self.zip(o, |a, b| a - b)
    }
}

impl Mul for F32s {
    type Output = F32s;
    #[inline(always)]
    fn mul(self, o: F32s) -> F32s {
        self.zip(o, |a, b| a * b)
    }
}

impl Neg for F32s {
    type Output = F32s;
    #[inline(always)]
    fn neg(self) -> F32s {
        F32s(self.0.map(|a| -a))
    }
}

impl V2s {
    /// The zero vector in every lane.
    pub const ZERO: V2s = V2s {
        x: F32s::ZERO,
        y: F32s::ZERO,
    };

    /// Lane `l`.
    #[inline(always)]
    pub fn get(&self, l: usize) -> Vec2 {
        Vec2::new(self.x.get(l), self.y.get(l))
    }

    /// Sets lane `l`.
    #[inline(always)]
    pub fn set(&mut self, l: usize, v: Vec2) {
        self.x.set(l, v.x);
        self.y.set(l, v.y);
    }

    /// [`Vec2::right_perp`] per lane.
    #[inline(always)]
    pub fn right_perp(self) -> V2s {
        V2s {
            x: self.y,
            y: -self.x,
        }
    }
}

impl Add for V2s {
    type Output = V2s;
    #[inline(always)]
    fn add(self, o: V2s) -> V2s {
        V2s {
            x: self.x + o.x,
            y: self.y + o.y,
        }
    }
}

impl Sub for V2s {
    type Output = V2s;
    #[inline(always)]
    fn sub(self, o: V2s) -> V2s {
        V2s {
            x: self.x - o.x,
            y: self.y - o.y,
        }
    }
}

impl Neg for V2s {
    type Output = V2s;
    #[inline(always)]
    fn neg(self) -> V2s {
        V2s {
            x: -self.x,
            y: -self.y,
        }
    }
}

impl Mul<V2s> for F32s {
    type Output = V2s;
    #[inline(always)]
    fn mul(self, v: V2s) -> V2s {
        V2s {
            x: self * v.x,
            y: self * v.y,
        }
    }
}

/// [`super::super::math::dot`] per lane.
#[inline(always)]
pub(super) fn dot(a: V2s, b: V2s) -> F32s {
    a.x * b.x + a.y * b.y
}

/// [`super::super::math::cross`] per lane.
#[inline(always)]
pub(super) fn cross(a: V2s, b: V2s) -> F32s {
    a.x * b.y - a.y * b.x
}

/// [`super::super::math::cross_sv`] per lane.
#[inline(always)]
pub(super) fn cross_sv(s: F32s, v: V2s) -> V2s {
    V2s {
        x: -s * v.y,
        y: s * v.x,
    }
}

/// The joint module's `cross3` per lane.
#[inline(always)]
pub(super) fn cross3(u: [F32s; 3], v: [F32s; 3]) -> [F32s; 3] {
    [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ]
}

/// The joint module's `dot3` per lane.
#[inline(always)]
pub(super) fn dot3(u: [F32s; 3], v: [F32s; 3]) -> F32s {
    u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
}
