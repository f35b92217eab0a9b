//! Box2D's recorded manifolds against [`super::collide`]: the walker's thigh, shin and hull
//! posed within a few centimetres of terrain edges ([`edge_polygon`], Box2D's
//! `b2CollideEdgeAndPolygon`) and of hardcore mode's obstacle boxes ([`polygons`], Box2D's
//! `b2CollidePolygons`), near faces and corners, tilted, lying and just out of contact range.
//! The cases and Box2D 2.3.10's answers are recorded by
//! `tools/gym-reference/record_manifolds.py` into `manifold_cases.json`; every input is the
//! float32 value Box2D held, so each answer is reproduced to the last bit or the test says by
//! how much it is not.

use serde_json::Value;

use super::collide::{FeatureId, Manifold, ManifoldKind, edge_polygon, polygons};
use super::math::{Transform, Vec2};
use super::recorded::{load, nums, point, transform};
use super::shape::Polygon;

/// The largest difference allowed in a normal, a point or a manifold point, m.
const TOLERANCE: f32 = 1e-6;

fn points(v: &Value) -> Vec<Vec2> {
    v.as_array().expect("points").iter().map(point).collect()
}

/// A recorded shape, built as stride builds it.
enum Shape {
    Polygon(Polygon),
    Edge(Vec2, Vec2),
}

/// The shape table, each shape checked against the vertices (and for polygons the normals and
/// centroid) Box2D stored.
fn shapes(data: &Value) -> Vec<Shape> {
    let mut out = Vec::new();
    for s in data["shapes"].as_array().expect("shapes") {
        let name = s["name"].as_str().expect("name");
        let stored = points(&s["v"]);
        if name == "edge" {
            assert_eq!(points(&s["in"]), stored, "an edge keeps its vertices");
            out.push(Shape::Edge(stored[0], stored[1]));
            continue;
        }
        let polygon = match name {
            // b2PolygonShape(box=(hx, hy)).
            "thigh" | "shin" => {
                let h = nums(&s["in"]);
                Polygon::boxed(h[0], h[1])
            }
            // b2PolygonShape(vertices=...): the hull and Gymnasium's obstacle boxes.
            "hull" | "stump" | "stair" | "pit" => {
                let made_from: Vec<(f32, f32)> =
                    points(&s["in"]).iter().map(|v| v.tuple()).collect();
                Polygon::hull(&made_from)
            }
            other => panic!("unknown shape {other}"),
        };
        // Box2D's vertex order (its hull starts at the rightmost, lowest point), normals and
        // centroid, to the bit.
        assert_eq!(polygon.vertices, stored, "{name}: vertex order");
        assert_eq!(polygon.normals, points(&s["n"]), "{name}: normals");
        assert_eq!(polygon.centroid, point(&s["c"]), "{name}: centroid");
        out.push(Shape::Polygon(polygon));
    }
    out
}

fn polygon<'a>(shapes: &'a [Shape], index: &Value) -> &'a Polygon {
    match &shapes[index.as_u64().expect("a shape index") as usize] {
        Shape::Polygon(p) => p,
        Shape::Edge(..) => panic!("a polygon expected"),
    }
}

fn edge(shapes: &[Shape], index: &Value) -> (Vec2, Vec2) {
    match &shapes[index.as_u64().expect("a shape index") as usize] {
        Shape::Edge(v1, v2) => (*v1, *v2),
        Shape::Polygon(_) => panic!("an edge expected"),
    }
}

/// The largest differences seen, and the cases of each (collider, type, point count).
#[derive(Default)]
struct Tally {
    normal: f32,
    plane_point: f32,
    points: f32,
    kinds: std::collections::BTreeMap<(String, String, usize), usize>,
}

fn distance(a: Vec2, b: Vec2) -> f32 {
    (a.x - b.x).abs().max((a.y - b.y).abs())
}

/// Box2D's recorded manifold against ours: the differences, or what disagrees.
fn compare(expected: &Value, ours: &Manifold, tally: &mut Tally) -> Result<(), String> {
    let kind = match expected["t"].as_str() {
        Some("faceA") => Some(ManifoldKind::FaceA),
        Some("faceB") => Some(ManifoldKind::FaceB),
        None => None,
        Some(other) => return Err(format!("recorded type {other}")),
    };
    let expected_points = expected["p"].as_array().expect("points");
    if ours.count != expected_points.len() {
        return Err(format!(
            "{} points, Box2D {}",
            ours.count,
            expected_points.len()
        ));
    }
    match kind {
        // Box2D returned before it chose a reference face (a separating axis): no points.
        None => {
            if ours.count != 0 {
                return Err("points where Box2D found a separating axis".into());
            }
        }
        Some(kind) if kind != ours.kind => {
            return Err(format!("type {:?}, Box2D {kind:?}", ours.kind));
        }
        Some(_) => {}
    }
    // Box2D sets the normal and plane point once the incident face survives clipping.
    if !expected["ln"].is_null() {
        let d = distance(ours.local_normal, point(&expected["ln"]));
        tally.normal = tally.normal.max(d);
        let p = distance(ours.local_point, point(&expected["lp"]));
        tally.plane_point = tally.plane_point.max(p);
        if d > TOLERANCE || p > TOLERANCE {
            return Err(format!(
                "normal {:?} point {:?}, Box2D {} {}",
                ours.local_normal, ours.local_point, expected["ln"], expected["lp"]
            ));
        }
    } else if ours.count != 0 {
        return Err("points without Box2D's normal".into());
    }
    for (i, e) in expected_points.iter().enumerate() {
        let x = nums(e);
        let id = FeatureId {
            index_a: x[2] as u8,
            index_b: x[3] as u8,
            type_a: x[4] as u8,
            type_b: x[5] as u8,
        };
        let ours_point = ours.points[i];
        if ours_point.id != id {
            return Err(format!("point {i}: id {:?}, Box2D {id:?}", ours_point.id));
        }
        let d = distance(ours_point.local_point, Vec2::new(x[0], x[1]));
        tally.points = tally.points.max(d);
        if d > TOLERANCE {
            return Err(format!(
                "point {i}: {:?}, Box2D ({}, {})",
                ours_point.local_point, x[0], x[1]
            ));
        }
    }
    Ok(())
}

fn check(collider: &str, cases: &[Value], shapes: &[Shape], tally: &mut Tally) -> Vec<String> {
    let mut failures = Vec::new();
    for (n, case) in cases.iter().enumerate() {
        let xf = transform(&case["xf"]);
        let body = polygon(shapes, &case["b"]);
        let ours = match collider {
            "edge" => {
                let (v1, v2) = edge(shapes, &case["a"]);
                edge_polygon(v1, v2, body, &xf)
            }
            _ => {
                let obstacle = polygon(shapes, &case["a"]);
                if case["swap"].as_bool().unwrap_or(false) {
                    polygons(body, &xf, obstacle, &Transform::IDENTITY)
                } else {
                    polygons(obstacle, &Transform::IDENTITY, body, &xf)
                }
            }
        };
        let expected = &case["m"];
        let kind = match expected["t"].as_str() {
            Some("faceA") => Some(ManifoldKind::FaceA),
            Some("faceB") => Some(ManifoldKind::FaceB),
            _ => None,
        };
        let count = expected["p"].as_array().map_or(0, Vec::len);
        *tally
            .kinds
            .entry((collider.to_string(), format!("{kind:?}"), count))
            .or_default() += 1;
        if let Err(why) = compare(expected, &ours, tally) {
            failures.push(format!(
                "{collider} case {n} ({}, shapes {} {}{}): {why}",
                case["k"],
                case["a"],
                case["b"],
                if case["swap"].as_bool().unwrap_or(false) {
                    ", swapped"
                } else {
                    ""
                }
            ));
        }
    }
    failures
}

#[test]
fn every_recorded_manifold_is_box2d_s() {
    let data = load("manifold_cases.json");
    let shapes = shapes(&data);
    let mut tally = Tally::default();
    let mut failures = Vec::new();
    for collider in ["edge", "polygon"] {
        let cases = data[collider].as_array().expect("cases");
        assert!(cases.len() >= 500, "{collider}: {} cases", cases.len());
        failures.extend(check(collider, cases, &shapes, &mut tally));
    }
    println!(
        "largest differences: normal {:e}, plane point {:e}, points {:e}",
        tally.normal, tally.plane_point, tally.points
    );
    for (key, n) in &tally.kinds {
        println!("{key:?}: {n}");
    }
    assert!(
        failures.is_empty(),
        "{} of the recorded manifolds disagree:\n{}",
        failures.len(),
        failures.join("\n")
    );
    // Neither collider passes vacuously: both reference faces, and 0, 1 and 2 points.
    let cases = |collider: &str, kind: Option<ManifoldKind>, count: usize| {
        tally
            .kinds
            .get(&(collider.to_string(), format!("{kind:?}"), count))
            .copied()
            .unwrap_or(0)
    };
    for collider in ["edge", "polygon"] {
        let empty: usize = [None, Some(ManifoldKind::FaceA), Some(ManifoldKind::FaceB)]
            .into_iter()
            .map(|k| cases(collider, k, 0))
            .sum();
        assert!(empty >= 40, "{collider}: {empty} cases without points");
        for kind in [ManifoldKind::FaceA, ManifoldKind::FaceB] {
            for count in [1, 2] {
                let n = cases(collider, Some(kind), count);
                let least = match (kind, count) {
                    (ManifoldKind::FaceA, _) => 100,
                    (ManifoldKind::FaceB, 1) => 40,
                    (ManifoldKind::FaceB, _) => 10,
                };
                assert!(
                    n >= least,
                    "{collider}: {n} {kind:?} cases of {count} points"
                );
            }
        }
    }
    let swapped = data["polygon"]
        .as_array()
        .expect("cases")
        .iter()
        .filter(|c| c["swap"].as_bool().unwrap_or(false))
        .count();
    assert!(
        swapped >= 50,
        "{swapped} cases with the walker part as shape A"
    );
}
