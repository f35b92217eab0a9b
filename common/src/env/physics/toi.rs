//! Closest distance between convex shapes, and their time of impact under sweeps.
//!
//! Sources: Box2D 2.3 (`b2Distance`, `b2TimeOfImpact`); E. Catto, "Computing Distance"
//! (GDC 2010) and "Continuous Collision" (GDC 2013). The method and its f32 arithmetic follow
//! Box2D's (operation for operation, through [`super::math`]), so that the answers agree with
//! the Box2D build Gymnasium uses to the last bits or close to them; the tests hold them to
//! answers recorded from pybox2d (`tools/gym-reference/record_toi.py`).
//!
//! - [`distance`]: GJK on the Minkowski difference of two convex polygons, warm-started from
//!   and writing back a [`SimplexCache`].
//! - [`time_of_impact`]: conservative advancement. At the current time the distance query
//!   gives a separating axis; the root finder then advances time to where the deepest points
//!   along that axis come within the target gap, and the loop repeats until the gap is
//!   reached, the sweep ends separated, or the algorithm gives up.

use super::math::{Rot, Transform, Vec2, cross, dot};

/// Box2D's collision and constraint tolerance (`b2_linearSlop`), metres.
const LINEAR_SLOP: f32 = 0.005;
/// The most vertices a polygon has (`b2_maxPolygonVertices`); also the bound on the
/// time-of-impact push-back loop.
const MAX_POLYGON_VERTICES: usize = 8;
/// Box2D's `b2_epsilon`, `FLT_EPSILON`.
const EPSILON: f32 = f32::EPSILON;
/// GJK gives up after this many support-point evaluations.
const GJK_MAX_ITERATIONS: usize = 20;
/// The time-of-impact outer loop gives up after this many separating axes.
const TOI_MAX_ITERATIONS: usize = 20;
/// The 1-D root finder gives up after this many evaluations.
const ROOT_MAX_ITERATIONS: usize = 50;

/// A convex polygon as the distance queries see it: its vertices in the body's frame and a
/// skin `radius` around them (Box2D's `b2DistanceProxy`; polygons and edges carry a skin of
/// `b2_polygonRadius`, 0.01 m). An edge is a proxy of two vertices.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Proxy {
    /// 1 to 8 vertices, in the body's frame, in the order Box2D stores them (counter-clockwise
    /// for a polygon). The order matters: ties in [`Proxy::support`] and the simplex cache's
    /// indices refer to it.
    pub vertices: Vec<Vec2>,
    /// The skin radius, metres.
    pub radius: f32,
}

impl Proxy {
    /// The proxy of `vertices` (1 to 8 of them) with skin `radius`.
    pub fn new(vertices: &[Vec2], radius: f32) -> Proxy {
        debug_assert!(
            (1..=MAX_POLYGON_VERTICES).contains(&vertices.len()),
            "a proxy has 1 to {MAX_POLYGON_VERTICES} vertices, not {}",
            vertices.len()
        );
        Proxy {
            vertices: vertices.to_vec(),
            radius,
        }
    }

    /// The index of the vertex furthest along `d` (the first of equals).
    pub fn support(&self, d: Vec2) -> usize {
        let mut best = 0;
        let mut best_value = dot(self.vertices[0], d);
        for (i, &v) in self.vertices.iter().enumerate().skip(1) {
            let value = dot(v, d);
            if value > best_value {
                best = i;
                best_value = value;
            }
        }
        best
    }

    /// Vertex `i`.
    fn vertex(&self, i: usize) -> Vec2 {
        self.vertices[i]
    }
}

/// A body's motion over a step, as Box2D's `b2Sweep` holds it: the centre of mass moves
/// linearly from `c0` to `c` and the angle from `a0` to `a`, over the part of the step from
/// `alpha0` to its end. Time-of-impact queries take `beta` in `[0, 1]` over that interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Sweep {
    /// The centre of mass in the body's frame.
    pub local_center: Vec2,
    /// The centre of mass, world frame, at `alpha0`.
    pub c0: Vec2,
    /// The centre of mass, world frame, at the end of the step.
    pub c: Vec2,
    /// The angle at `alpha0`, radians.
    pub a0: f32,
    /// The angle at the end of the step, radians.
    pub a: f32,
    /// The fraction of the step that `c0` and `a0` belong to.
    pub alpha0: f32,
}

impl Sweep {
    /// The body's transform at `beta` (0 is `alpha0`, 1 the end of the step): centre of mass
    /// and angle interpolated linearly, then the origin put back at the centre of mass minus
    /// the rotated `local_center`.
    pub fn transform(&self, beta: f32) -> Transform {
        let p = (1.0 - beta) * self.c0 + beta * self.c;
        let angle = (1.0 - beta) * self.a0 + beta * self.a;
        let q = Rot::new(angle);
        Transform {
            p: p - q.apply(self.local_center),
            q,
        }
    }

    /// Moves the start of the sweep forward to step fraction `alpha` (which must be below 1):
    /// `c0` and `a0` become the pose at `alpha`, and `alpha0 = alpha`.
    ///
    /// The pose is interpolated as `(1 − β)·c0 + β·c` with `β = (alpha − alpha0) / (1 −
    /// alpha0)`, the form of the Box2D build Gymnasium uses (pybox2d 2.3.10); Box2D 2.3.0's
    /// `c0 += β·(c − c0)` differs from it in the last bit.
    pub fn advance(&mut self, alpha: f32) {
        debug_assert!(self.alpha0 < 1.0, "a sweep that has ended cannot advance");
        let beta = (alpha - self.alpha0) / (1.0 - self.alpha0);
        self.c0 = (1.0 - beta) * self.c0 + beta * self.c;
        self.a0 = (1.0 - beta) * self.a0 + beta * self.a;
        self.alpha0 = alpha;
    }

    /// Subtracts from both angles the multiple of 2π that brings `a0` into `[0, 2π)`.
    pub fn normalize(&mut self) {
        let two_pi = 2.0 * std::f32::consts::PI;
        let d = two_pi * (self.a0 / two_pi).floor();
        self.a0 -= d;
        self.a -= d;
    }
}

/// What [`distance`] leaves for the next query between the same two proxies: the simplex it
/// ended with (vertex indices into each proxy) and its size measure, so that the next query
/// starts where this one stopped (Box2D's `b2SimplexCache`). `SimplexCache::default()` is
/// the empty cache.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct SimplexCache {
    /// The simplex's length (2 vertices) or twice its signed area (3); 0 for 1 vertex.
    pub metric: f32,
    /// Vertices in the simplex: 0 (empty cache) to 3.
    pub count: usize,
    /// Each simplex vertex's index into proxy A.
    pub index_a: [usize; 3],
    /// Each simplex vertex's index into proxy B.
    pub index_b: [usize; 3],
}

/// The answer of [`distance`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DistanceOutput {
    /// The closest point on shape A, world frame.
    pub point_a: Vec2,
    /// The closest point on shape B, world frame.
    pub point_b: Vec2,
    /// The distance between them; 0 where the shapes overlap.
    pub distance: f32,
    /// GJK iterations (support-point evaluations) taken.
    pub iterations: usize,
}

/// One vertex of the GJK simplex: a support point of each shape and their difference.
#[derive(Debug, Clone, Copy, Default)]
struct SimplexVertex {
    /// Support point on A, world frame.
    wa: Vec2,
    /// Support point on B, world frame.
    wb: Vec2,
    /// `wb − wa`, a point of the Minkowski difference B − A.
    w: Vec2,
    /// Barycentric weight of this vertex in the closest point.
    a: f32,
    /// Index of `wa` in proxy A.
    index_a: usize,
    /// Index of `wb` in proxy B.
    index_b: usize,
}

impl SimplexVertex {
    /// The simplex vertex of proxy A's vertex `index_a` and proxy B's `index_b`.
    fn of(
        a: &Proxy,
        xf_a: &Transform,
        index_a: usize,
        b: &Proxy,
        xf_b: &Transform,
        index_b: usize,
    ) -> SimplexVertex {
        let wa = xf_a.apply(a.vertex(index_a));
        let wb = xf_b.apply(b.vertex(index_b));
        SimplexVertex {
            wa,
            wb,
            w: wb - wa,
            a: 0.0,
            index_a,
            index_b,
        }
    }
}

/// The GJK simplex: a point, segment or triangle of the Minkowski difference.
#[derive(Debug, Clone, Copy)]
struct Simplex {
    v: [SimplexVertex; 3],
    count: usize,
}

impl Simplex {
    /// The simplex the cache describes at the current transforms, or the first vertices'
    /// point where the cache is empty or its size changed by more than a factor of 2 (or
    /// collapsed), so that a stale cache cannot mislead the search.
    fn from_cache(
        cache: &SimplexCache,
        a: &Proxy,
        xf_a: &Transform,
        b: &Proxy,
        xf_b: &Transform,
    ) -> Simplex {
        let mut simplex = Simplex {
            v: [SimplexVertex::default(); 3],
            count: cache.count.min(3),
        };
        for i in 0..simplex.count {
            simplex.v[i] = SimplexVertex::of(a, xf_a, cache.index_a[i], b, xf_b, cache.index_b[i]);
        }
        if simplex.count > 1 {
            let old = cache.metric;
            let new = simplex.metric();
            if new < 0.5 * old || 2.0 * old < new || new < EPSILON {
                simplex.count = 0;
            }
        }
        if simplex.count == 0 {
            simplex.v[0] = SimplexVertex::of(a, xf_a, 0, b, xf_b, 0);
            simplex.v[0].a = 1.0;
            simplex.count = 1;
        }
        simplex
    }

    /// Stores this simplex in `cache`.
    fn write_cache(&self, cache: &mut SimplexCache) {
        cache.metric = self.metric();
        cache.count = self.count;
        for i in 0..self.count {
            cache.index_a[i] = self.v[i].index_a;
            cache.index_b[i] = self.v[i].index_b;
        }
    }

    /// 0 for a point, the length of a segment, twice the signed area of a triangle.
    fn metric(&self) -> f32 {
        let [v1, v2, v3] = &self.v;
        match self.count {
            2 => (v1.w - v2.w).length(),
            3 => cross(v2.w - v1.w, v3.w - v1.w),
            _ => 0.0,
        }
    }

    /// The direction from the simplex towards the origin: away from the point, or the normal
    /// of the segment on the origin's side.
    fn search_direction(&self) -> Vec2 {
        let [v1, v2, _] = &self.v;
        match self.count {
            1 => -v1.w,
            2 => {
                let e12 = v2.w - v1.w;
                if cross(e12, -v1.w) > 0.0 {
                    e12.left_perp()
                } else {
                    e12.right_perp()
                }
            }
            _ => Vec2::ZERO,
        }
    }

    /// The closest points on A and on B that the weights give.
    fn witness_points(&self) -> (Vec2, Vec2) {
        let [v1, v2, v3] = &self.v;
        match self.count {
            1 => (v1.wa, v1.wb),
            2 => (v1.a * v1.wa + v2.a * v2.wa, v1.a * v1.wb + v2.a * v2.wb),
            3 => {
                let p = v1.a * v1.wa + v2.a * v2.wa + v3.a * v3.wa;
                (p, p)
            }
            _ => (Vec2::ZERO, Vec2::ZERO),
        }
    }

    /// Reduces a segment to the part of it (vertex or interior) nearest the origin, with the
    /// weights of the closest point.
    fn solve2(&mut self) {
        let w1 = self.v[0].w;
        let w2 = self.v[1].w;
        let e12 = w2 - w1;

        // Beyond w1: the weight of w2 would be negative.
        let d12_2 = -dot(w1, e12);
        if d12_2 <= 0.0 {
            self.v[0].a = 1.0;
            self.count = 1;
            return;
        }
        // Beyond w2.
        let d12_1 = dot(w2, e12);
        if d12_1 <= 0.0 {
            self.v[1].a = 1.0;
            self.count = 1;
            self.v[0] = self.v[1];
            return;
        }
        let inv_d12 = 1.0 / (d12_1 + d12_2);
        self.v[0].a = d12_1 * inv_d12;
        self.v[1].a = d12_2 * inv_d12;
        self.count = 2;
    }

    /// Reduces a triangle to its feature (vertex, edge or interior) nearest the origin, with
    /// the weights of the closest point; the feature's vertices come first.
    fn solve3(&mut self) {
        let w1 = self.v[0].w;
        let w2 = self.v[1].w;
        let w3 = self.v[2].w;

        // Edge 12's barycentric coordinates (unnormalised).
        let e12 = w2 - w1;
        let d12_1 = dot(w2, e12);
        let d12_2 = -dot(w1, e12);
        // Edge 13.
        let e13 = w3 - w1;
        let d13_1 = dot(w3, e13);
        let d13_2 = -dot(w1, e13);
        // Edge 23.
        let e23 = w3 - w2;
        let d23_1 = dot(w3, e23);
        let d23_2 = -dot(w2, e23);
        // The triangle's, signed by its orientation.
        let n123 = cross(e12, e13);
        let d123_1 = n123 * cross(w2, w3);
        let d123_2 = n123 * cross(w3, w1);
        let d123_3 = n123 * cross(w1, w2);

        // Vertex 1.
        if d12_2 <= 0.0 && d13_2 <= 0.0 {
            self.v[0].a = 1.0;
            self.count = 1;
            return;
        }
        // Edge 12.
        if d12_1 > 0.0 && d12_2 > 0.0 && d123_3 <= 0.0 {
            let inv_d12 = 1.0 / (d12_1 + d12_2);
            self.v[0].a = d12_1 * inv_d12;
            self.v[1].a = d12_2 * inv_d12;
            self.count = 2;
            return;
        }
        // Edge 13.
        if d13_1 > 0.0 && d13_2 > 0.0 && d123_2 <= 0.0 {
            let inv_d13 = 1.0 / (d13_1 + d13_2);
            self.v[0].a = d13_1 * inv_d13;
            self.v[2].a = d13_2 * inv_d13;
            self.count = 2;
            self.v[1] = self.v[2];
            return;
        }
        // Vertex 2.
        if d12_1 <= 0.0 && d23_2 <= 0.0 {
            self.v[1].a = 1.0;
            self.count = 1;
            self.v[0] = self.v[1];
            return;
        }
        // Vertex 3.
        if d13_1 <= 0.0 && d23_1 <= 0.0 {
            self.v[2].a = 1.0;
            self.count = 1;
            self.v[0] = self.v[2];
            return;
        }
        // Edge 23.
        if d23_1 > 0.0 && d23_2 > 0.0 && d123_1 <= 0.0 {
            let inv_d23 = 1.0 / (d23_1 + d23_2);
            self.v[1].a = d23_1 * inv_d23;
            self.v[2].a = d23_2 * inv_d23;
            self.count = 2;
            self.v[0] = self.v[2];
            return;
        }
        // The interior: the origin is inside.
        let inv_d123 = 1.0 / (d123_1 + d123_2 + d123_3);
        self.v[0].a = d123_1 * inv_d123;
        self.v[1].a = d123_2 * inv_d123;
        self.v[2].a = d123_3 * inv_d123;
        self.count = 3;
    }
}

/// The closest points of convex proxies `a` at `xf_a` and `b` at `xf_b`, and their distance
/// (Box2D's `b2Distance`).
///
/// GJK: the simplex starts from `cache` (or a single vertex pair, see [`SimplexCache`]),
/// is reduced to its feature nearest the origin, and grows by the support points along the
/// direction to the origin until a support point repeats (the main termination), the origin
/// is inside a triangle (overlap), the direction degenerates, or 20 support points have been
/// taken. The final simplex is written back to `cache`, which must belong to this pair of
/// proxies (its indices are vertex indices into them).
///
/// With `use_radii` false the answer is the distance between the core polygons (0 where they
/// overlap). With `use_radii` true the skins count: where the core distance exceeds
/// `a.radius + b.radius` (and ε), the points move out onto the skins along the line between
/// them and the distance shrinks by the radii; otherwise both points become their midpoint
/// and the distance is 0.
pub(crate) fn distance(
    a: &Proxy,
    xf_a: &Transform,
    b: &Proxy,
    xf_b: &Transform,
    cache: &mut SimplexCache,
    use_radii: bool,
) -> DistanceOutput {
    let mut simplex = Simplex::from_cache(cache, a, xf_a, b, xf_b);

    // The last simplex's vertex pairs, to detect a repeated support point.
    let mut saved_a = [0usize; 3];
    let mut saved_b = [0usize; 3];

    let mut iterations = 0;
    while iterations < GJK_MAX_ITERATIONS {
        let saved_count = simplex.count;
        for i in 0..saved_count {
            saved_a[i] = simplex.v[i].index_a;
            saved_b[i] = simplex.v[i].index_b;
        }

        match simplex.count {
            2 => simplex.solve2(),
            3 => simplex.solve3(),
            _ => {}
        }
        // The origin is inside the triangle: the shapes overlap.
        if simplex.count == 3 {
            break;
        }

        let d = simplex.search_direction();
        // The origin is (numerically) on the segment or point: overlap or touching, which
        // the witness points below tell apart as well as the search could.
        if d.length_squared() < EPSILON * EPSILON {
            break;
        }

        let index_a = a.support(xf_a.q.apply_inverse(-d));
        let index_b = b.support(xf_b.q.apply_inverse(d));
        simplex.v[simplex.count] = SimplexVertex::of(a, xf_a, index_a, b, xf_b, index_b);
        iterations += 1;

        let repeated = (0..saved_count).any(|i| saved_a[i] == index_a && saved_b[i] == index_b);
        if repeated {
            break;
        }
        simplex.count += 1;
    }

    let (mut point_a, mut point_b) = simplex.witness_points();
    let mut distance = (point_a - point_b).length();
    simplex.write_cache(cache);

    if use_radii {
        let (ra, rb) = (a.radius, b.radius);
        if distance > ra + rb && distance > EPSILON {
            distance -= ra + rb;
            let (normal, _) = (point_b - point_a).normalized();
            point_a += ra * normal;
            point_b -= rb * normal;
        } else {
            let p = 0.5 * (point_a + point_b);
            point_a = p;
            point_b = p;
            distance = 0.0;
        }
    }

    DistanceOutput {
        point_a,
        point_b,
        distance,
        iterations,
    }
}

/// How a time-of-impact query ended (Box2D's `b2TOIOutput::State`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) enum ToiState {
    /// No answer yet: the state before the query (the default), which [`time_of_impact`]
    /// never returns.
    #[default]
    Unknown,
    /// The algorithm gave up (the root finder or the outer loop ran out of iterations); `t` is
    /// the last time known to be safe.
    Failed,
    /// The core shapes already overlap at the start; `t` is 0.
    Overlapped,
    /// The shapes come within the target gap at `t`.
    Touching,
    /// The shapes stay apart over the whole sweep; `t` is `t_max`.
    Separated,
}

/// Which separating axis a [`SeparationFunction`] measures along.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SeparationKind {
    /// The direction between a vertex of A and a vertex of B, fixed in the world.
    Points,
    /// The normal of an edge of A, turning with A.
    FaceA,
    /// The normal of an edge of B, turning with B.
    FaceB,
}

/// The separation of the two sweeping shapes along one axis chosen from the distance
/// simplex, as a function of time (Box2D's `b2SeparationFunction`).
struct SeparationFunction<'p> {
    a: &'p Proxy,
    b: &'p Proxy,
    sweep_a: Sweep,
    sweep_b: Sweep,
    kind: SeparationKind,
    /// The midpoint of the face (for the face kinds), in that shape's frame.
    local_point: Vec2,
    /// The axis: world frame for `Points`, the face's body frame for the face kinds, pointing
    /// from the face's shape to the other.
    axis: Vec2,
}

impl<'p> SeparationFunction<'p> {
    /// The axis of the cached simplex (1 or 2 vertices) at time `t1`: the line between the two
    /// points where it is one vertex pair; the normal of B's edge where both vertices share
    /// A's vertex; otherwise the normal of A's edge. A face normal is turned to point towards
    /// the other shape at `t1`.
    fn new(
        cache: &SimplexCache,
        a: &'p Proxy,
        sweep_a: &Sweep,
        b: &'p Proxy,
        sweep_b: &Sweep,
        t1: f32,
    ) -> SeparationFunction<'p> {
        debug_assert!(cache.count == 1 || cache.count == 2, "{}", cache.count);
        let xf_a = sweep_a.transform(t1);
        let xf_b = sweep_b.transform(t1);
        let mut f = SeparationFunction {
            a,
            b,
            sweep_a: *sweep_a,
            sweep_b: *sweep_b,
            kind: SeparationKind::Points,
            local_point: Vec2::ZERO,
            axis: Vec2::ZERO,
        };

        if cache.count == 1 {
            let point_a = xf_a.apply(a.vertex(cache.index_a[0]));
            let point_b = xf_b.apply(b.vertex(cache.index_b[0]));
            f.axis = (point_b - point_a).normalized().0;
            return f;
        }

        // A face of one shape against a vertex of the other.
        let (kind, face, face_xf, face_indices, other, other_xf, other_index) =
            if cache.index_a[0] == cache.index_a[1] {
                (
                    SeparationKind::FaceB,
                    b,
                    &xf_b,
                    [cache.index_b[0], cache.index_b[1]],
                    a,
                    &xf_a,
                    cache.index_a[0],
                )
            } else {
                (
                    SeparationKind::FaceA,
                    a,
                    &xf_a,
                    [cache.index_a[0], cache.index_a[1]],
                    b,
                    &xf_b,
                    cache.index_b[0],
                )
            };
        let p1 = face.vertex(face_indices[0]);
        let p2 = face.vertex(face_indices[1]);
        f.kind = kind;
        f.axis = (p2 - p1).right_perp().normalized().0;
        let normal = face_xf.q.apply(f.axis);
        f.local_point = 0.5 * (p1 + p2);
        let face_point = face_xf.apply(f.local_point);
        let other_point = other_xf.apply(other.vertex(other_index));
        if dot(other_point - face_point, normal) < 0.0 {
            f.axis = -f.axis;
        }
        f
    }

    /// The deepest pair of points along the axis at time `t`: `(index_a, index_b,
    /// separation)`. For a face kind, the face's own index is meaningless (0).
    fn find_min_separation(&self, t: f32) -> (usize, usize, f32) {
        let xf_a = self.sweep_a.transform(t);
        let xf_b = self.sweep_b.transform(t);
        let (index_a, index_b) = match self.kind {
            SeparationKind::Points => (
                self.a.support(xf_a.q.apply_inverse(self.axis)),
                self.b.support(xf_b.q.apply_inverse(-self.axis)),
            ),
            SeparationKind::FaceA => {
                let normal = xf_a.q.apply(self.axis);
                (0, self.b.support(xf_b.q.apply_inverse(-normal)))
            }
            SeparationKind::FaceB => {
                let normal = xf_b.q.apply(self.axis);
                (self.a.support(xf_a.q.apply_inverse(-normal)), 0)
            }
        };
        let separation = self.separation_of(&xf_a, &xf_b, index_a, index_b);
        (index_a, index_b, separation)
    }

    /// The separation of the given points (as [`Self::find_min_separation`] returns them)
    /// along the axis at time `t`.
    fn evaluate(&self, index_a: usize, index_b: usize, t: f32) -> f32 {
        let xf_a = self.sweep_a.transform(t);
        let xf_b = self.sweep_b.transform(t);
        self.separation_of(&xf_a, &xf_b, index_a, index_b)
    }

    /// The separation at the given transforms.
    fn separation_of(
        &self,
        xf_a: &Transform,
        xf_b: &Transform,
        index_a: usize,
        index_b: usize,
    ) -> f32 {
        match self.kind {
            SeparationKind::Points => {
                let point_a = xf_a.apply(self.a.vertex(index_a));
                let point_b = xf_b.apply(self.b.vertex(index_b));
                dot(point_b - point_a, self.axis)
            }
            SeparationKind::FaceA => {
                let normal = xf_a.q.apply(self.axis);
                let point_a = xf_a.apply(self.local_point);
                let point_b = xf_b.apply(self.b.vertex(index_b));
                dot(point_b - point_a, normal)
            }
            SeparationKind::FaceB => {
                let normal = xf_b.q.apply(self.axis);
                let point_b = xf_b.apply(self.local_point);
                let point_a = xf_a.apply(self.a.vertex(index_a));
                dot(point_a - point_b, normal)
            }
        }
    }
}

/// The first time in `[0, t_max]` (fractions of the sweeps' interval) at which `a` moving by
/// `sweep_a` and `b` moving by `sweep_b` come within Box2D's target gap, and how the query
/// ended (Box2D's `b2TimeOfImpact`).
///
/// The target gap between the core polygons is `max(linear slop, rA + rB − 3 · linear slop)`
/// (5 mm for two 0.01 m skins), met to within a quarter of the slop. The time is
/// conservative (the shapes do not pass through each other before it), but the swept
/// separating axes may miss a contact that begins and ends inside the sweep without
/// tunnelling:
///
/// - [`ToiState::Overlapped`], `t = 0`: the core shapes overlap at the start.
/// - [`ToiState::Touching`], `t`: within the target gap at `t` (possibly 0).
/// - [`ToiState::Separated`], `t = t_max`: apart for the whole sweep.
/// - [`ToiState::Failed`], `t`: gave up (20 separating axes, or a root finder that ran out
///   of its 50 iterations); `t` is the last time known to be apart.
///
/// The sweeps' angles are first normalised (on copies), as Box2D does, so the times are
/// those of Box2D's own query on the same sweeps.
pub(crate) fn time_of_impact(
    a: &Proxy,
    sweep_a: &Sweep,
    b: &Proxy,
    sweep_b: &Sweep,
    t_max: f32,
) -> (ToiState, f32) {
    let mut sweep_a = *sweep_a;
    let mut sweep_b = *sweep_b;
    // Large angles make the root finder fail.
    sweep_a.normalize();
    sweep_b.normalize();

    let total_radius = a.radius + b.radius;
    let reach = total_radius - 3.0 * LINEAR_SLOP;
    let target = if LINEAR_SLOP > reach {
        LINEAR_SLOP
    } else {
        reach
    };
    let tolerance = 0.25 * LINEAR_SLOP;
    debug_assert!(target > tolerance);

    let mut t1 = 0.0_f32;
    let mut cache = SimplexCache::default();

    // Each pass takes a new separating axis at t1 and advances t1 along it.
    for _ in 0..TOI_MAX_ITERATIONS {
        let xf_a = sweep_a.transform(t1);
        let xf_b = sweep_b.transform(t1);
        let gap = distance(a, &xf_a, b, &xf_b, &mut cache, false).distance;

        if gap <= 0.0 {
            return (ToiState::Overlapped, 0.0);
        }
        if gap < target + tolerance {
            return (ToiState::Touching, t1);
        }

        let f = SeparationFunction::new(&cache, a, &sweep_a, b, &sweep_b, t1);

        // Resolve the deepest point along the axis at t2, then the next deepest, and so on:
        // at most one pass per vertex.
        let mut t2 = t_max;
        for _ in 0..MAX_POLYGON_VERTICES {
            let (index_a, index_b, mut s2) = f.find_min_separation(t2);

            if s2 > target + tolerance {
                return (ToiState::Separated, t_max);
            }
            if s2 > target - tolerance {
                // t2 is safe and close: take a new axis there.
                t1 = t2;
                break;
            }

            let mut s1 = f.evaluate(index_a, index_b, t1);
            if s1 < target - tolerance {
                // Already too deep at t1: the root finder ran out of iterations earlier.
                return (ToiState::Failed, t1);
            }
            if s1 <= target + tolerance {
                return (ToiState::Touching, t1);
            }

            // The root of s(t) = target in [t1, t2]: bisection on even steps (progress) and the
            // secant rule on odd ones (speed), keeping the bracket.
            let (mut lo, mut hi) = (t1, t2);
            for iteration in 0..ROOT_MAX_ITERATIONS {
                let t = if iteration % 2 == 1 {
                    lo + (target - s1) * (hi - lo) / (s2 - s1)
                } else {
                    0.5 * (lo + hi)
                };
                let s = f.evaluate(index_a, index_b, t);
                if (s - target).abs() < tolerance {
                    t2 = t;
                    break;
                }
                if s > target {
                    lo = t;
                    s1 = s;
                } else {
                    hi = t;
                    s2 = s;
                }
            }
        }
    }
    // Stuck: the last safe time.
    (ToiState::Failed, t1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::physics::recorded::{load, num, nums, point, transform};
    use serde_json::Value;

    /// Box2D's skin on polygons and edges, `b2_polygonRadius`.
    const SKIN: f32 = 2.0 * LINEAR_SLOP;

    /// `[localCenter.x, localCenter.y, c0.x, c0.y, c.x, c.y, a0, a, alpha0]`.
    fn sweep(v: &Value) -> Sweep {
        let x = nums(v);
        Sweep {
            local_center: Vec2::new(x[0], x[1]),
            c0: Vec2::new(x[2], x[3]),
            c: Vec2::new(x[4], x[5]),
            a0: x[6],
            a: x[7],
            alpha0: x[8],
        }
    }

    fn shapes(data: &Value) -> Vec<Proxy> {
        data["shapes"]
            .as_array()
            .expect("shapes")
            .iter()
            .map(|s| {
                let vertices: Vec<Vec2> = s["v"]
                    .as_array()
                    .expect("vertices")
                    .iter()
                    .map(point)
                    .collect();
                Proxy::new(&vertices, num(&s["r"]))
            })
            .collect()
    }

    fn index(v: &Value) -> usize {
        v.as_u64().expect("an index") as usize
    }

    fn state_named(name: &str) -> ToiState {
        match name {
            "unknown" => ToiState::Unknown,
            "failed" => ToiState::Failed,
            "overlapped" => ToiState::Overlapped,
            "touching" => ToiState::Touching,
            "separated" => ToiState::Separated,
            other => panic!("unknown TOI state {other}"),
        }
    }

    /// The largest error seen and where.
    #[derive(Default)]
    struct Worst {
        error: f32,
        case: usize,
    }

    impl Worst {
        fn see(&mut self, error: f32, case: usize) {
            if error > self.error || error.is_nan() {
                self.error = error;
                self.case = case;
            }
        }
    }

    fn gap(p: Vec2, q: Vec2) -> f32 {
        (p - q).length()
    }

    #[test]
    fn distances_agree_with_box2d() {
        let data = load("toi_cases.json");
        let proxies = shapes(&data);
        let cases = data["distance"].as_array().expect("distance cases");
        assert!(cases.len() >= 150, "{} distance cases", cases.len());
        let (mut worst_d, mut worst_p) = (Worst::default(), Worst::default());
        let mut iterations_differ = 0;
        let mut overlapping = 0;
        for (k, c) in cases.iter().enumerate() {
            let mut cache = SimplexCache::default();
            let out = distance(
                &proxies[index(&c["a"])],
                &transform(&c["xa"]),
                &proxies[index(&c["b"])],
                &transform(&c["xb"]),
                &mut cache,
                c["radii"].as_bool().expect("radii"),
            );
            worst_d.see((out.distance - num(&c["d"])).abs(), k);
            worst_p.see(gap(out.point_a, point(&c["pa"])), k);
            worst_p.see(gap(out.point_b, point(&c["pb"])), k);
            if out.iterations as u64 != c["it"].as_u64().expect("iterations") {
                iterations_differ += 1;
            }
            if num(&c["d"]) == 0.0 {
                overlapping += 1;
            }
        }
        println!(
            "{} distance cases: largest differences from Box2D: distance {:e} m, points {:e} m",
            cases.len(),
            worst_d.error,
            worst_p.error
        );
        assert!(
            worst_d.error <= 1e-5 && worst_p.error <= 1e-5,
            "largest differences from Box2D: distance {:e} m (case {}), points {:e} m (case {})",
            worst_d.error,
            worst_d.case,
            worst_p.error,
            worst_p.case
        );
        assert_eq!(
            iterations_differ, 0,
            "cases whose GJK iteration count differs"
        );
        assert!(overlapping >= 20, "only {overlapping} cases at distance 0");
    }

    #[test]
    fn times_of_impact_agree_with_box2d() {
        let data = load("toi_cases.json");
        let proxies = shapes(&data);
        let cases = data["toi"].as_array().expect("toi cases");
        assert!(cases.len() >= 350, "{} TOI cases", cases.len());
        let mut wrong_state = Vec::new();
        let mut counts = [0usize; 5];
        let mut worst_t = Worst::default();
        let (mut worst_xf, mut worst_d) = (Worst::default(), Worst::default());
        for (k, c) in cases.iter().enumerate() {
            let (a, b) = (&proxies[index(&c["a"])], &proxies[index(&c["b"])]);
            let (sweep_a, sweep_b) = (sweep(&c["sa"]), sweep(&c["sb"]));
            let expected = state_named(c["state"].as_str().expect("state"));
            let expected_t = num(&c["t"]);
            let (state, t) = time_of_impact(a, &sweep_a, b, &sweep_b, num(&c["tmax"]));
            counts[expected as usize] += 1;
            if state != expected {
                wrong_state.push((k, expected, state));
            }
            worst_t.see((t - expected_t).abs(), k);

            // The sweeps' poses at Box2D's t, and the core distance there.
            let at = &c["at"];
            let (xa, xb) = (transform(&at["xa"]), transform(&at["xb"]));
            for (ours, theirs) in [
                (sweep_a.transform(expected_t), xa),
                (sweep_b.transform(expected_t), xb),
            ] {
                let e = gap(ours.p, theirs.p)
                    .max((ours.q.s - theirs.q.s).abs())
                    .max((ours.q.c - theirs.q.c).abs());
                worst_xf.see(e, k);
            }
            let out = distance(a, &xa, b, &xb, &mut SimplexCache::default(), false);
            worst_d.see((out.distance - num(&at["d"])).abs(), k);
            worst_d.see(gap(out.point_a, point(&at["pa"])), k);
            worst_d.see(gap(out.point_b, point(&at["pb"])), k);
        }
        println!(
            "{} TOI cases (states {counts:?}): largest differences from Box2D: t {:e}, \
             transform at t {:e}, distance and points at t {:e} m",
            cases.len(),
            worst_t.error,
            worst_xf.error,
            worst_d.error
        );
        assert!(
            wrong_state.is_empty(),
            "{} of {} cases end in another state than Box2D's (case, Box2D's, ours): {:?}",
            wrong_state.len(),
            cases.len(),
            &wrong_state[..wrong_state.len().min(10)]
        );
        assert!(
            worst_t.error <= 1e-4,
            "largest difference from Box2D's t: {:e} (case {})",
            worst_t.error,
            worst_t.case
        );
        assert!(
            worst_xf.error <= 1e-6 && worst_d.error <= 1e-5,
            "largest differences from Box2D at t: transform {:e} (case {}), distance and \
             points {:e} m (case {})",
            worst_xf.error,
            worst_xf.case,
            worst_d.error,
            worst_d.case
        );
        let [unknown, failed, overlapped, touching, separated] = counts;
        assert_eq!(unknown, 0);
        assert!(
            failed >= 2 && overlapped >= 30 && touching >= 100 && separated >= 100,
            "too few cases of some state: failed {failed}, overlapped {overlapped}, touching \
             {touching}, separated {separated}"
        );
    }

    #[test]
    fn sweep_methods_agree_with_box2d() {
        let data = load("toi_cases.json");
        let cases = data["sweeps"].as_array().expect("sweep cases");
        assert!(cases.len() >= 20);
        for (k, c) in cases.iter().enumerate() {
            let s = sweep(&c["s"]);
            let ours = s.transform(num(&c["beta"]));
            let theirs = transform(&c["xf"]);
            let e = gap(ours.p, theirs.p)
                .max((ours.q.s - theirs.q.s).abs())
                .max((ours.q.c - theirs.q.c).abs());
            assert!(
                e <= 1e-6,
                "case {k}: transform {ours:?} vs Box2D's {theirs:?}"
            );

            let mut advanced = s;
            advanced.advance(num(&c["alpha"]));
            assert_eq!(advanced, sweep(&c["advanced"]), "case {k}: advance");
            let mut normalized = s;
            normalized.normalize();
            assert_eq!(normalized, sweep(&c["normalized"]), "case {k}: normalize");
        }
    }

    /// A walker thigh, 0.267 × 1.133 m, as Box2D's `SetAsBox` orders its corners.
    fn thigh() -> Proxy {
        let (hx, hy) = (4.0 / 30.0, 17.0 / 30.0);
        Proxy::new(
            &[
                Vec2::new(-hx, -hy),
                Vec2::new(hx, -hy),
                Vec2::new(hx, hy),
                Vec2::new(-hx, hy),
            ],
            SKIN,
        )
    }

    fn ground_edge() -> Proxy {
        Proxy::new(&[Vec2::new(-5.0, 0.0), Vec2::new(5.0, 0.0)], SKIN)
    }

    fn fixed() -> Sweep {
        Sweep {
            local_center: Vec2::ZERO,
            c0: Vec2::ZERO,
            c: Vec2::ZERO,
            a0: 0.0,
            a: 0.0,
            alpha0: 0.0,
        }
    }

    /// A sweep of an upright box from centre height `y0` to `y1`, moving `dx` sideways.
    fn upright(y0: f32, y1: f32, dx: f32) -> Sweep {
        Sweep {
            local_center: Vec2::ZERO,
            c0: Vec2::new(0.0, y0),
            c: Vec2::new(dx, y1),
            a0: 0.0,
            a: 0.0,
            alpha0: 0.0,
        }
    }

    #[test]
    fn a_falling_box_touches_the_ground_at_the_target_gap() {
        let box_ = thigh();
        let half_height = 17.0 / 30.0;
        // The bottom face 0.1 m above the edge, falling 0.2 m over the step.
        let sweep = upright(half_height + 0.1, half_height - 0.1, 0.0);
        let (state, t) = time_of_impact(&box_, &sweep, &ground_edge(), &fixed(), 1.0);
        assert_eq!(state, ToiState::Touching);
        // The target core gap is 2·skin − 3·slop = 5 mm, met to a quarter of the slop.
        let target = 2.0 * SKIN - 3.0 * LINEAR_SLOP;
        let expected = (0.1 - target) / 0.2;
        let tolerance = 0.25 * LINEAR_SLOP / 0.2;
        assert!(
            (t - expected).abs() <= tolerance,
            "t = {t}, expected about {expected}"
        );

        // There, the core distance is the target gap.
        let xf = sweep.transform(t);
        let mut cache = SimplexCache::default();
        let out = distance(
            &box_,
            &xf,
            &ground_edge(),
            &Transform::IDENTITY,
            &mut cache,
            false,
        );
        assert!(
            (out.distance - target).abs() < 0.25 * LINEAR_SLOP,
            "{out:?}"
        );
        // With the skins counted the shapes overlap by 15 mm: the points meet midway.
        let skinned = distance(
            &box_,
            &xf,
            &ground_edge(),
            &Transform::IDENTITY,
            &mut cache,
            true,
        );
        assert_eq!(skinned.distance, 0.0);
        assert_eq!(skinned.point_a, skinned.point_b);
    }

    #[test]
    fn a_box_moving_parallel_to_the_ground_stays_separated() {
        let box_ = thigh();
        let half_height = 17.0 / 30.0;
        let y = half_height + 0.05;
        let (state, t) = time_of_impact(&box_, &upright(y, y, 0.2), &ground_edge(), &fixed(), 1.0);
        assert_eq!((state, t), (ToiState::Separated, 1.0));
        // Starting inside the ground, it is overlapped at once.
        let (state, t) = time_of_impact(
            &box_,
            &upright(half_height - 0.05, half_height - 0.05, 0.2),
            &ground_edge(),
            &fixed(),
            1.0,
        );
        assert_eq!((state, t), (ToiState::Overlapped, 0.0));
    }

    #[test]
    fn distance_takes_the_skins_off_separated_shapes_and_reuses_its_cache() {
        let box_ = thigh();
        let xf = Transform::new(Vec2::new(0.3, 17.0 / 30.0 + 0.5), 0.0);
        let mut cache = SimplexCache::default();
        let core = distance(
            &box_,
            &xf,
            &ground_edge(),
            &Transform::IDENTITY,
            &mut cache,
            false,
        );
        assert!((core.distance - 0.5).abs() < 1e-5, "{core:?}");
        assert_eq!(cache.count, 2);
        let skinned = distance(
            &box_,
            &xf,
            &ground_edge(),
            &Transform::IDENTITY,
            &mut cache,
            true,
        );
        assert!(
            (skinned.distance - (0.5 - 2.0 * SKIN)).abs() < 1e-5,
            "{skinned:?}"
        );
        assert!((skinned.point_a.y - core.point_a.y + SKIN).abs() < 1e-6);
        assert!((skinned.point_b.y - SKIN).abs() < 1e-6);
        // Warm-started from the cache, the same query settles at once.
        assert!(skinned.iterations <= 1, "{skinned:?}");
    }
}
