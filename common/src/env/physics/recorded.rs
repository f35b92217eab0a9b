//! Readers for Box2D's recorded answers to single queries (`toi_cases.json`,
//! `manifold_cases.json` in `common/data/gym-reference/`), shared by the tests that hold
//! [`super::toi`] and [`super::collide`] to them.

use serde_json::Value;

use super::math::{Rot, Transform, Vec2};

/// The recorded file `name`, parsed.
pub(crate) fn load(name: &str) -> Value {
    let path = crate::env::reference::data_dir().join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A number, as the f32 Box2D held.
pub(crate) fn num(v: &Value) -> f32 {
    v.as_f64().expect("a number") as f32
}

/// An array of numbers.
pub(crate) fn nums(v: &Value) -> Vec<f32> {
    v.as_array().expect("an array").iter().map(num).collect()
}

/// `[x, y]`.
pub(crate) fn point(v: &Value) -> Vec2 {
    let xy = nums(v);
    assert_eq!(xy.len(), 2, "a point: {v}");
    Vec2::new(xy[0], xy[1])
}

/// `[px, py, sin, cos]`, the rotation as Box2D stored it.
pub(crate) fn transform(v: &Value) -> Transform {
    let x = nums(v);
    Transform {
        p: Vec2::new(x[0], x[1]),
        q: Rot { s: x[2], c: x[3] },
    }
}
