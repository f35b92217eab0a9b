//! Convex polygons and terrain edges as Box2D 2.3 stores them: vertex order, face normals,
//! centroid, mass properties and bounding boxes (`b2PolygonShape`, `b2EdgeShape`).

use super::math::{Transform, Vec2, cross};

/// Box2D's `b2_polygonRadius`: the skin around every polygon and edge, m.
pub(crate) const POLYGON_RADIUS: f32 = 0.01;
/// Box2D's `b2_maxPolygonVertices`.
pub(crate) const MAX_VERTICES: usize = 8;

/// A convex polygon in its body's frame, counter-clockwise, with each face's outward normal
/// (`normals[i]` belongs to the face from vertex `i` to `i + 1`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Polygon {
    /// Vertices, at most [`MAX_VERTICES`].
    pub vertices: Vec<Vec2>,
    /// Unit outward face normals.
    pub normals: Vec<Vec2>,
    /// Area centroid.
    pub centroid: Vec2,
}

/// A shape's mass, centre of mass (body frame) and rotational inertia about the body origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MassData {
    pub mass: f32,
    pub center: Vec2,
    pub inertia: f32,
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Aabb {
    pub lower: Vec2,
    pub upper: Vec2,
}

impl Aabb {
    /// Whether the two boxes overlap (touching counts).
    pub fn overlaps(&self, o: &Aabb) -> bool {
        !(o.lower.x > self.upper.x
            || o.lower.y > self.upper.y
            || self.lower.x > o.upper.x
            || self.lower.y > o.upper.y)
    }

    /// Whether `o` lies inside this box.
    pub fn contains(&self, o: &Aabb) -> bool {
        self.lower.x <= o.lower.x
            && self.lower.y <= o.lower.y
            && o.upper.x <= self.upper.x
            && o.upper.y <= self.upper.y
    }

    /// The smallest box holding both.
    pub fn union(&self, o: &Aabb) -> Aabb {
        Aabb {
            lower: Vec2::new(self.lower.x.min(o.lower.x), self.lower.y.min(o.lower.y)),
            upper: Vec2::new(self.upper.x.max(o.upper.x), self.upper.y.max(o.upper.y)),
        }
    }

    /// The box grown by `r` on every side.
    pub fn grown(&self, r: f32) -> Aabb {
        Aabb {
            lower: Vec2::new(self.lower.x - r, self.lower.y - r),
            upper: Vec2::new(self.upper.x + r, self.upper.y + r),
        }
    }

    fn of_points(points: impl Iterator<Item = Vec2>, radius: f32) -> Aabb {
        let mut lower = Vec2::new(f32::MAX, f32::MAX);
        let mut upper = Vec2::new(-f32::MAX, -f32::MAX);
        for p in points {
            lower = Vec2::new(lower.x.min(p.x), lower.y.min(p.y));
            upper = Vec2::new(upper.x.max(p.x), upper.y.max(p.y));
        }
        Aabb { lower, upper }.grown(radius)
    }
}

impl Polygon {
    /// A `2·hx` × `2·hy` box centred on the origin, in Box2D's `SetAsBox` order (from the
    /// lower left corner).
    pub fn boxed(hx: f32, hy: f32) -> Polygon {
        Polygon {
            vertices: vec![
                Vec2::new(-hx, -hy),
                Vec2::new(hx, -hy),
                Vec2::new(hx, hy),
                Vec2::new(-hx, hy),
            ],
            normals: vec![
                Vec2::new(0.0, -1.0),
                Vec2::new(1.0, 0.0),
                Vec2::new(0.0, 1.0),
                Vec2::new(-1.0, 0.0),
            ],
            centroid: Vec2::ZERO,
        }
    }

    /// The convex hull of `points` in the order Box2D's `Set` leaves it: starting from the
    /// rightmost point (the lowest of those), counter-clockwise by gift wrapping.
    pub fn hull(points: &[(f32, f32)]) -> Polygon {
        let ps: Vec<Vec2> = points.iter().map(|&p| Vec2::from_tuple(p)).collect();
        let mut start = 0;
        for (i, p) in ps.iter().enumerate().skip(1) {
            let best = ps[start];
            if p.x > best.x || (p.x == best.x && p.y < best.y) {
                start = i;
            }
        }
        let mut order = Vec::with_capacity(ps.len());
        let mut current = start;
        loop {
            order.push(current);
            let mut next = 0;
            for j in 1..ps.len() {
                if next == current {
                    next = j;
                    continue;
                }
                let r = ps[next] - ps[current];
                let v = ps[j] - ps[current];
                let c = cross(r, v);
                if c < 0.0 || (c == 0.0 && v.length_squared() > r.length_squared()) {
                    next = j;
                }
            }
            current = next;
            if next == start || order.len() > ps.len() {
                break;
            }
        }
        let vertices: Vec<Vec2> = order.iter().map(|&i| ps[i]).collect();
        let n = vertices.len();
        let normals = (0..n)
            .map(|i| {
                (vertices[(i + 1) % n] - vertices[i])
                    .right_perp()
                    .normalized()
                    .0
            })
            .collect();
        let centroid = centroid(&vertices);
        Polygon {
            vertices,
            normals,
            centroid,
        }
    }

    /// Mass properties at `density` (Box2D's `ComputeMass`: triangles fanned from the vertex
    /// average).
    pub fn mass(&self, density: f32) -> MassData {
        let n = self.vertices.len();
        let mut s = Vec2::ZERO;
        for &v in &self.vertices {
            s += v;
        }
        s = (1.0 / n as f32) * s;
        let inv3 = 1.0 / 3.0;
        let (mut area, mut center, mut inertia) = (0.0f32, Vec2::ZERO, 0.0f32);
        for i in 0..n {
            let e1 = self.vertices[i] - s;
            let e2 = self.vertices[(i + 1) % n] - s;
            let d = cross(e1, e2);
            let triangle = 0.5 * d;
            area += triangle;
            center += (triangle * inv3) * (e1 + e2);
            let intx2 = e1.x * e1.x + e2.x * e1.x + e2.x * e2.x;
            let inty2 = e1.y * e1.y + e2.y * e1.y + e2.y * e2.y;
            inertia += (0.25 * inv3 * d) * (intx2 + inty2);
        }
        let mass = density * area;
        let local = (1.0 / area) * center;
        let center = local + s;
        let inertia = density * inertia
            + mass * (super::math::dot(center, center) - super::math::dot(local, local));
        MassData {
            mass,
            center,
            inertia,
        }
    }

    /// The bounding box at `xf`, skin included.
    pub fn aabb(&self, xf: &Transform) -> Aabb {
        Aabb::of_points(self.vertices.iter().map(|&v| xf.apply(v)), POLYGON_RADIUS)
    }
}

/// The bounding box of the edge `v1`–`v2` (world frame), skin included.
pub(crate) fn edge_aabb(v1: Vec2, v2: Vec2) -> Aabb {
    Aabb::of_points([v1, v2].into_iter(), POLYGON_RADIUS)
}

/// Area centroid by triangles fanned from the origin (Box2D's `ComputeCentroid`).
fn centroid(vs: &[Vec2]) -> Vec2 {
    let n = vs.len();
    let inv3 = 1.0 / 3.0;
    let (mut c, mut area) = (Vec2::ZERO, 0.0f32);
    for i in 0..n {
        let (p2, p3) = (vs[i], vs[(i + 1) % n]);
        let triangle = 0.5 * cross(p2, p3);
        area += triangle;
        c += (triangle * inv3) * (p2 + p3);
    }
    (1.0 / area) * c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_box_has_the_textbook_mass_and_inertia() {
        let m = Polygon::boxed(0.5, 1.0).mass(2.0);
        assert!((m.mass - 4.0).abs() < 1e-6);
        assert!(m.center.length() < 1e-7);
        // m (w² + h²) / 12 = 4 · (1 + 4) / 12
        assert!((m.inertia - 4.0 * 5.0 / 12.0).abs() < 1e-5, "{}", m.inertia);
    }

    #[test]
    fn the_hull_starts_at_the_rightmost_lowest_point_and_turns_counter_clockwise() {
        let p = Polygon::hull(&[(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (0.0, 1.0)]);
        let v: Vec<(f32, f32)> = p.vertices.iter().map(|v| v.tuple()).collect();
        assert_eq!(v, vec![(2.0, 0.0), (2.0, 1.0), (0.0, 1.0), (0.0, 0.0)]);
        assert_eq!(p.normals[0].tuple(), (1.0, 0.0));
        assert!((p.centroid - Vec2::new(1.0, 0.5)).length() < 1e-6);
        // An off-centre polygon's mass centre is its centroid.
        let m = p.mass(1.0);
        assert!((m.center - p.centroid).length() < 1e-6 && (m.mass - 2.0).abs() < 1e-6);
    }
}
