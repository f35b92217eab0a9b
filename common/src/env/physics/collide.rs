//! Contact manifolds as Box2D 2.3's narrow phase builds them: a terrain edge or obstacle
//! polygon (shape A, static, at the identity transform) against one of the walker's polygons
//! (shape B).
//!
//! Both colliders are separating-axis tests (E. Catto, "Contact Manifolds", GDC 2007; the
//! Box2D 2.3 manual): find the axis of least penetration, take the face it belongs to as the
//! reference, clip the most anti-parallel face of the other shape (the incident face) to the
//! reference face's side planes, and keep the clipped points within the two skins. Each point
//! carries the features it came from, so the solver can carry its impulses to the next step.
//! The edge collider prefers the edge's own axis (a polygon axis wins only if it beats
//! `0.98 · edge separation + 0.001`); the polygon collider prefers shape A's the same way (B
//! wins only if it beats `0.98 · A's separation + 0.001`), and finds each polygon's axis by
//! Box2D 2.3.0's local search from the face towards the other polygon's centroid: the
//! Box2D that pybox2d 2.3.10, and so Gymnasium, builds. Terrain edges have no neighbour
//! (ghost) vertices, as Gymnasium creates them. `collide_cases.rs` holds both colliders to
//! Box2D's recorded manifolds.

use super::math::{Transform, Vec2, dot};
use super::shape::{MAX_VERTICES, POLYGON_RADIUS, Polygon};

/// Box2D's `b2_linearSlop`, m.
pub(crate) const LINEAR_SLOP: f32 = 0.005;
/// The distance within which two skinned shapes have contact points: both skins.
const TOTAL_RADIUS: f32 = 2.0 * POLYGON_RADIUS;

/// The features a contact point comes from (Box2D's `b2ContactFeature`); two points of
/// successive manifolds are the same point when these agree.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct FeatureId {
    pub index_a: u8,
    pub index_b: u8,
    /// 0: vertex, 1: face.
    pub type_a: u8,
    pub type_b: u8,
}

const VERTEX: u8 = 0;
const FACE: u8 = 1;

impl FeatureId {
    fn swapped(self) -> FeatureId {
        FeatureId {
            index_a: self.index_b,
            index_b: self.index_a,
            type_a: self.type_b,
            type_b: self.type_a,
        }
    }
}

/// Which face the manifold's normal belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ManifoldKind {
    /// Shape A's face: `local_normal` and `local_point` in A's frame, the points in B's.
    FaceA,
    /// Shape B's face: `local_normal` and `local_point` in B's frame, the points in A's.
    FaceB,
}

/// One manifold point and the impulses the solver found for it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct ManifoldPoint {
    /// The incident shape's point, in its body's frame.
    pub local_point: Vec2,
    pub normal_impulse: f32,
    pub tangent_impulse: f32,
    pub id: FeatureId,
}

/// A contact manifold of 0, 1 or 2 points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Manifold {
    pub kind: ManifoldKind,
    pub local_normal: Vec2,
    pub local_point: Vec2,
    pub points: [ManifoldPoint; 2],
    pub count: usize,
}

impl Manifold {
    /// A manifold without points.
    pub const EMPTY: Manifold = Manifold {
        kind: ManifoldKind::FaceA,
        local_normal: Vec2::ZERO,
        local_point: Vec2::ZERO,
        points: [ManifoldPoint {
            local_point: Vec2::ZERO,
            normal_impulse: 0.0,
            tangent_impulse: 0.0,
            id: FeatureId {
                index_a: 0,
                index_b: 0,
                type_a: 0,
                type_b: 0,
            },
        }; 2],
        count: 0,
    };
}

/// A point of a feature being clipped, with the features it came from.
#[derive(Debug, Clone, Copy)]
struct ClipVertex {
    v: Vec2,
    id: FeatureId,
}

/// The part of segment `input` on the inner side of `dot(normal, x) = offset`; a point cut
/// out of the segment takes the side plane's vertex `vertex_a` as its feature. `None` if
/// fewer than two points remain.
fn clip(
    input: [ClipVertex; 2],
    normal: Vec2,
    offset: f32,
    vertex_a: u8,
) -> Option<[ClipVertex; 2]> {
    let d0 = dot(normal, input[0].v) - offset;
    let d1 = dot(normal, input[1].v) - offset;
    let mut out = [input[0]; 2];
    let mut n = 0;
    if d0 <= 0.0 {
        out[n] = input[0];
        n += 1;
    }
    if d1 <= 0.0 {
        out[n] = input[1];
        n += 1;
    }
    if d0 * d1 < 0.0 && n < 2 {
        let t = d0 / (d0 - d1);
        out[n] = ClipVertex {
            v: input[0].v + t * (input[1].v - input[0].v),
            id: FeatureId {
                index_a: vertex_a,
                index_b: input[0].id.index_b,
                type_a: VERTEX,
                type_b: FACE,
            },
        };
        n += 1;
    }
    (n == 2).then_some(out)
}

/// The manifold of the static edge `v1 → v2` (world frame) with `polygon` at `xf_b`.
pub(crate) fn edge_polygon(v1: Vec2, v2: Vec2, polygon: &Polygon, xf_b: &Transform) -> Manifold {
    let mut manifold = Manifold::EMPTY;
    let count = polygon.vertices.len();
    let mut vertices = [Vec2::ZERO; MAX_VERTICES];
    let mut normals = [Vec2::ZERO; MAX_VERTICES];
    for i in 0..count {
        vertices[i] = xf_b.apply(polygon.vertices[i]);
        normals[i] = xf_b.q.apply(polygon.normals[i]);
    }
    let centroid = xf_b.apply(polygon.centroid);

    let edge = (v2 - v1).normalized().0;
    let normal1 = edge.right_perp();
    let front = dot(normal1, centroid - v1) >= 0.0;
    let normal = if front { normal1 } else { -normal1 };

    // The edge's axis: the deepest polygon vertex, measured along the normal on its side.
    let mut edge_separation = f32::MAX;
    for &v in &vertices[..count] {
        edge_separation = edge_separation.min(dot(normal, v - v1));
    }
    if edge_separation > TOTAL_RADIUS {
        return manifold;
    }
    // The polygon's axes, each against the nearer edge end.
    let mut polygon_axis: Option<(usize, f32)> = None;
    for i in 0..count {
        let n = -normals[i];
        let s = dot(n, vertices[i] - v1).min(dot(n, vertices[i] - v2));
        if s > TOTAL_RADIUS {
            return manifold;
        }
        if polygon_axis.is_none_or(|(_, best)| s > best) {
            polygon_axis = Some((i, s));
        }
    }
    let polygon_face = polygon_axis
        .filter(|&(_, s)| s > 0.98 * edge_separation + 0.001)
        .map(|(i, _)| i);

    let id = |index_a, index_b, type_a, type_b| FeatureId {
        index_a,
        index_b,
        type_a,
        type_b,
    };
    // The incident feature and the reference face (its ends, normal and side-plane indices).
    let (incident, ref_v1, ref_v2, ref_normal, (i1, i2)) = match polygon_face {
        None => {
            let mut best = 0;
            let mut best_dot = f32::MAX;
            for (i, &n) in normals[..count].iter().enumerate() {
                let d = dot(normal, n);
                if d < best_dot {
                    best_dot = d;
                    best = i;
                }
            }
            let next = (best + 1) % count;
            let incident = [
                ClipVertex {
                    v: vertices[best],
                    id: id(0, best as u8, FACE, VERTEX),
                },
                ClipVertex {
                    v: vertices[next],
                    id: id(0, next as u8, FACE, VERTEX),
                },
            ];
            if front {
                (incident, v1, v2, normal1, (0, 1))
            } else {
                (incident, v2, v1, -normal1, (1, 0))
            }
        }
        Some(i) => {
            let incident = [
                ClipVertex {
                    v: v1,
                    id: id(0, i as u8, VERTEX, FACE),
                },
                ClipVertex {
                    v: v2,
                    id: id(0, i as u8, VERTEX, FACE),
                },
            ];
            let next = (i + 1) % count;
            (
                incident,
                vertices[i],
                vertices[next],
                normals[i],
                (i as u8, next as u8),
            )
        }
    };
    let side1 = ref_normal.right_perp();
    let side2 = -side1;
    let Some(clipped) = clip(incident, side1, dot(side1, ref_v1), i1)
        .and_then(|c| clip(c, side2, dot(side2, ref_v2), i2))
    else {
        return manifold;
    };
    match polygon_face {
        None => {
            manifold.kind = ManifoldKind::FaceA;
            manifold.local_normal = ref_normal;
            manifold.local_point = ref_v1;
        }
        Some(i) => {
            manifold.kind = ManifoldKind::FaceB;
            manifold.local_normal = polygon.normals[i];
            manifold.local_point = polygon.vertices[i];
        }
    }
    for c in clipped {
        if dot(ref_normal, c.v - ref_v1) <= TOTAL_RADIUS {
            let point = &mut manifold.points[manifold.count];
            if polygon_face.is_none() {
                point.local_point = xf_b.apply_inverse(c.v);
                point.id = c.id;
            } else {
                point.local_point = c.v;
                point.id = c.id.swapped();
            }
            manifold.count += 1;
        }
    }
    manifold
}

/// The separation of `poly2` from face `edge1` of `poly1`, measured at `poly2`'s vertex
/// deepest along the face's normal (Box2D 2.3.0's `b2EdgeSeparation`).
fn edge_separation(
    poly1: &Polygon,
    xf1: &Transform,
    edge1: usize,
    poly2: &Polygon,
    xf2: &Transform,
) -> f32 {
    let normal1_world = xf1.q.apply(poly1.normals[edge1]);
    let normal1 = xf2.q.apply_inverse(normal1_world);
    let (mut index, mut min_dot) = (0, f32::MAX);
    for (i, &v) in poly2.vertices.iter().enumerate() {
        let d = dot(v, normal1);
        if d < min_dot {
            min_dot = d;
            index = i;
        }
    }
    let v1 = xf1.apply(poly1.vertices[edge1]);
    let v2 = xf2.apply(poly2.vertices[index]);
    dot(v2 - v1, normal1_world)
}

/// The largest separation of `poly2` from a face of `poly1`, and that face, found as Box2D
/// 2.3.0's `b2FindMaxSeparation` finds it (the version pybox2d 2.3.10, hence Gymnasium,
/// builds): from the face whose normal points most towards `poly2`'s centroid, a local
/// search over the neighbouring faces while the separation grows. (Later Box2D versions try
/// every face; the two can pick different faces, and so different manifolds, near corners.)
fn max_separation(
    poly1: &Polygon,
    xf1: &Transform,
    poly2: &Polygon,
    xf2: &Transform,
) -> (usize, f32) {
    let count1 = poly1.vertices.len();
    let d = xf2.apply(poly2.centroid) - xf1.apply(poly1.centroid);
    let d_local1 = xf1.q.apply_inverse(d);
    let (mut edge, mut max_dot) = (0, -f32::MAX);
    for (i, &n) in poly1.normals.iter().enumerate() {
        let d = dot(n, d_local1);
        if d > max_dot {
            max_dot = d;
            edge = i;
        }
    }
    let separation = |edge| edge_separation(poly1, xf1, edge, poly2, xf2);
    let previous = |edge: usize| if edge == 0 { count1 - 1 } else { edge - 1 };
    let next = |edge: usize| if edge + 1 < count1 { edge + 1 } else { 0 };
    let s = separation(edge);
    let s_previous = separation(previous(edge));
    let s_next = separation(next(edge));
    // The search direction, and the best face so far.
    let (backward, mut best_edge, mut best) = if s_previous > s && s_previous > s_next {
        (true, previous(edge), s_previous)
    } else if s_next > s {
        (false, next(edge), s_next)
    } else {
        return (edge, s);
    };
    loop {
        let edge = if backward {
            previous(best_edge)
        } else {
            next(best_edge)
        };
        let s = separation(edge);
        if s > best {
            best_edge = edge;
            best = s;
        } else {
            return (best_edge, best);
        }
    }
}

/// The manifold of polygon `a` at `xf_a` with polygon `b` at `xf_b` (Box2D's
/// `b2CollidePolygons`).
pub(crate) fn polygons(a: &Polygon, xf_a: &Transform, b: &Polygon, xf_b: &Transform) -> Manifold {
    let mut manifold = Manifold::EMPTY;
    let (edge_a, separation_a) = max_separation(a, xf_a, b, xf_b);
    if separation_a > TOTAL_RADIUS {
        return manifold;
    }
    let (edge_b, separation_b) = max_separation(b, xf_b, a, xf_a);
    if separation_b > TOTAL_RADIUS {
        return manifold;
    }
    // Box2D 2.3.0's hysteresis (the edge collider's tolerances).
    let flip = separation_b > 0.98 * separation_a + 0.001;
    let (poly1, xf1, poly2, xf2, edge1) = if flip {
        manifold.kind = ManifoldKind::FaceB;
        (b, xf_b, a, xf_a, edge_b)
    } else {
        manifold.kind = ManifoldKind::FaceA;
        (a, xf_a, b, xf_b, edge_a)
    };
    // The incident face: poly2's face most against the reference normal.
    let normal1 = xf2.q.apply_inverse(xf1.q.apply(poly1.normals[edge1]));
    let mut index = 0;
    let mut min_dot = f32::MAX;
    for (i, &n) in poly2.normals.iter().enumerate() {
        let d = dot(normal1, n);
        if d < min_dot {
            min_dot = d;
            index = i;
        }
    }
    let n2 = poly2.vertices.len();
    let (j1, j2) = (index, (index + 1) % n2);
    let incident = [
        ClipVertex {
            v: xf2.apply(poly2.vertices[j1]),
            id: FeatureId {
                index_a: edge1 as u8,
                index_b: j1 as u8,
                type_a: FACE,
                type_b: VERTEX,
            },
        },
        ClipVertex {
            v: xf2.apply(poly2.vertices[j2]),
            id: FeatureId {
                index_a: edge1 as u8,
                index_b: j2 as u8,
                type_a: FACE,
                type_b: VERTEX,
            },
        },
    ];
    let n1 = poly1.vertices.len();
    let (iv1, iv2) = (edge1, (edge1 + 1) % n1);
    let (v11, v12) = (poly1.vertices[iv1], poly1.vertices[iv2]);
    let local_tangent = (v12 - v11).normalized().0;
    let local_normal = local_tangent.right_perp();
    let plane_point = 0.5 * (v11 + v12);
    let tangent = xf1.q.apply(local_tangent);
    let normal = tangent.right_perp();
    let (v11, v12) = (xf1.apply(v11), xf1.apply(v12));
    let front_offset = dot(normal, v11);
    let side_offset1 = -dot(tangent, v11) + TOTAL_RADIUS;
    let side_offset2 = dot(tangent, v12) + TOTAL_RADIUS;
    let Some(clipped) = clip(incident, -tangent, side_offset1, iv1 as u8)
        .and_then(|c| clip(c, tangent, side_offset2, iv2 as u8))
    else {
        return manifold;
    };
    manifold.local_normal = local_normal;
    manifold.local_point = plane_point;
    for c in clipped {
        if dot(normal, c.v) - front_offset <= TOTAL_RADIUS {
            let point = &mut manifold.points[manifold.count];
            point.local_point = xf2.apply_inverse(c.v);
            point.id = if flip { c.id.swapped() } else { c.id };
            manifold.count += 1;
        }
    }
    manifold
}

/// A manifold in world coordinates: the normal from A to B, and each point midway between
/// the two skins' surfaces with its separation (Box2D's `b2WorldManifold`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct WorldManifold {
    pub normal: Vec2,
    pub points: [Vec2; 2],
    pub separations: [f32; 2],
}

impl WorldManifold {
    /// `manifold` at the shapes' transforms.
    pub fn new(manifold: &Manifold, xf_a: &Transform, xf_b: &Transform) -> WorldManifold {
        let mut w = WorldManifold {
            normal: Vec2::ZERO,
            points: [Vec2::ZERO; 2],
            separations: [0.0; 2],
        };
        if manifold.count == 0 {
            return w;
        }
        let (ra, rb) = (POLYGON_RADIUS, POLYGON_RADIUS);
        match manifold.kind {
            ManifoldKind::FaceA => {
                let normal = xf_a.q.apply(manifold.local_normal);
                let plane = xf_a.apply(manifold.local_point);
                for i in 0..manifold.count {
                    let clip = xf_b.apply(manifold.points[i].local_point);
                    let ca = clip + (ra - dot(clip - plane, normal)) * normal;
                    let cb = clip - rb * normal;
                    w.points[i] = 0.5 * (ca + cb);
                    w.separations[i] = dot(cb - ca, normal);
                }
                w.normal = normal;
            }
            ManifoldKind::FaceB => {
                let normal = xf_b.q.apply(manifold.local_normal);
                let plane = xf_b.apply(manifold.local_point);
                for i in 0..manifold.count {
                    let clip = xf_a.apply(manifold.points[i].local_point);
                    let cb = clip + (rb - dot(clip - plane, normal)) * normal;
                    let ca = clip - ra * normal;
                    w.points[i] = 0.5 * (ca + cb);
                    w.separations[i] = dot(ca - cb, normal);
                }
                w.normal = -normal;
            }
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_far_above_an_edge_has_no_points_and_one_resting_on_it_has_two() {
        let (v1, v2) = (Vec2::new(0.0, 0.0), Vec2::new(2.0, 0.0));
        let foot = Polygon::boxed(0.1, 0.5);
        let far = Transform::new(Vec2::new(1.0, 0.6), 0.0);
        assert_eq!(edge_polygon(v1, v2, &foot, &far).count, 0);
        let resting = Transform::new(Vec2::new(1.0, 0.51), 0.0);
        let m = edge_polygon(v1, v2, &foot, &resting);
        assert_eq!(m.count, 2, "{m:?}");
        assert_eq!(m.kind, ManifoldKind::FaceA);
        assert_eq!(m.local_normal, Vec2::new(0.0, 1.0));
        let w = WorldManifold::new(&m, &Transform::IDENTITY, &resting);
        // Core gap 0.01 minus the two skins.
        assert!((w.separations[0] + 0.01).abs() < 1e-6, "{w:?}");
    }

    #[test]
    fn a_box_resting_on_a_box_touches_on_the_lower_box_s_top_face() {
        let ground = Polygon::hull(&[(0.0, -1.0), (4.0, -1.0), (4.0, 0.0), (0.0, 0.0)]);
        let foot = Polygon::boxed(0.1, 0.5);
        let xf = Transform::new(Vec2::new(2.0, 0.505), 0.0);
        let m = polygons(&ground, &Transform::IDENTITY, &foot, &xf);
        assert_eq!(m.count, 2, "{m:?}");
        let w = WorldManifold::new(&m, &Transform::IDENTITY, &xf);
        assert!((w.normal - Vec2::new(0.0, 1.0)).length() < 1e-6, "{w:?}");
        assert!((w.separations[0] + 0.015).abs() < 1e-5, "{w:?}");
        // The same points again (features agree) after a small slide.
        let moved = Transform::new(Vec2::new(2.01, 0.505), 0.0);
        let m2 = polygons(&ground, &Transform::IDENTITY, &foot, &moved);
        assert_eq!(m.points[0].id, m2.points[0].id);
        assert_eq!(m.points[1].id, m2.points[1].id);
    }
}
