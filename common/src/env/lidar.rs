//! The lidar (docs/env-fidelity.md §1, "Lidar"): ten rays from the hull origin, fanned from straight down towards
//! +x, that see only the terrain. Cast analytically against the terrain's own geometry (the
//! surface edges near the ray and the obstacle boxes), which is exact for these shapes and
//! skips a broad-phase traversal per ray.

use super::constants::{LIDAR_RANGE, LIDAR_RAYS, TERRAIN_STEP};
use super::terrain::Terrain;

/// One lidar reading: the hit fraction of [`LIDAR_RANGE`] (1.0 without a hit) and the end point
/// of the ray (the hit point, or the full-range end).
pub type LidarRay = (f32, (f32, f32));

/// Casts all rays from `origin`.
pub fn scan(terrain: &Terrain, origin: (f32, f32)) -> [LidarRay; LIDAR_RAYS] {
    std::array::from_fn(|i| {
        let theta = 1.5 * i as f32 / LIDAR_RAYS as f32;
        let dir = (theta.sin() * LIDAR_RANGE, -theta.cos() * LIDAR_RANGE);
        let fraction = cast(terrain, origin, dir);
        (
            fraction,
            (origin.0 + dir.0 * fraction, origin.1 + dir.1 * fraction),
        )
    })
}

/// The closest terrain hit along `origin + t·dir`, t in [0, 1], or 1.0. `dir.0` must be ≥ 0
/// (every lidar ray points down and forward). Edges are hit from either side, boxes from
/// outside, as in Box2D.
pub fn cast(terrain: &Terrain, origin: (f32, f32), dir: (f32, f32)) -> f32 {
    let mut best = 1.0f32;
    let points = &terrain.points;
    let (x0, x1) = (origin.0, origin.0 + dir.0);
    // Only the edges whose x-range meets the ray's can be hit.
    let first = ((x0 / TERRAIN_STEP).floor() as isize - 1).max(0) as usize;
    let last = ((x1 / TERRAIN_STEP).ceil() as isize + 1).clamp(0, points.len() as isize) as usize;
    for i in first..last.min(points.len().saturating_sub(1)) {
        if let Some(t) = ray_segment(origin, dir, points[i], points[i + 1]) {
            best = best.min(t);
        }
    }
    for obstacle in &terrain.obstacles {
        if obstacle.max.0 < x0 || obstacle.min.0 > x1 {
            continue;
        }
        if let Some(t) = ray_box(origin, dir, obstacle.min, obstacle.max) {
            best = best.min(t);
        }
    }
    best
}

/// Parameter t in [0, 1] where the ray meets segment ab, if it does.
fn ray_segment(o: (f32, f32), d: (f32, f32), a: (f32, f32), b: (f32, f32)) -> Option<f32> {
    let e = (b.0 - a.0, b.1 - a.1);
    let denom = d.0 * e.1 - d.1 * e.0;
    if denom.abs() < 1e-12 {
        return None; // parallel: a grazing ray is caught by the neighbouring edges
    }
    let ao = (a.0 - o.0, a.1 - o.1);
    let t = (ao.0 * e.1 - ao.1 * e.0) / denom;
    let s = (ao.0 * d.1 - ao.1 * d.0) / denom;
    ((0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&s)).then_some(t)
}

/// Entry parameter t in [0, 1] of the ray into an axis-aligned box, if the origin is outside
/// and the ray enters it (slab method).
fn ray_box(o: (f32, f32), d: (f32, f32), min: (f32, f32), max: (f32, f32)) -> Option<f32> {
    let mut enter = f32::NEG_INFINITY;
    let mut exit = f32::INFINITY;
    for (o, d, lo, hi) in [(o.0, d.0, min.0, max.0), (o.1, d.1, min.1, max.1)] {
        if d.abs() < 1e-12 {
            if o < lo || o > hi {
                return None;
            }
        } else {
            let (a, b) = ((lo - o) / d, (hi - o) / d);
            enter = enter.max(a.min(b));
            exit = exit.min(a.max(b));
        }
    }
    (enter <= exit && enter > 0.0 && enter <= 1.0).then_some(enter)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::constants::TERRAIN_HEIGHT;
    use crate::env::np_random::NpRandom;
    use rand::{RngExt, SeedableRng};
    use rand_pcg::Pcg64;

    #[test]
    fn rays_read_one_with_nothing_in_range() {
        let terrain = Terrain::generate(&mut NpRandom::from_seed(0), false);
        let high = (10.0, TERRAIN_HEIGHT + LIDAR_RANGE + 0.5);
        assert!(scan(&terrain, high).iter().all(|&(f, _)| f == 1.0));
    }

    #[test]
    fn rays_over_flat_ground_read_height_over_range_and_cosine() {
        let terrain = Terrain::generate(&mut NpRandom::from_seed(0), false);
        // Over the start pad; rays reaching past the pad's end (x = 9.33 m) are not flat.
        let origin = (2.0, TERRAIN_HEIGHT + 2.0);
        for (i, &(fraction, end)) in scan(&terrain, origin).iter().enumerate() {
            let theta = 1.5 * i as f32 / LIDAR_RAYS as f32;
            let expected = (2.0 / (LIDAR_RANGE * theta.cos())).min(1.0);
            assert!(
                (fraction - expected).abs() < 1e-5,
                "ray {i}: {fraction} vs {expected}"
            );
            if fraction < 1.0 {
                assert!((end.1 - TERRAIN_HEIGHT).abs() < 1e-4);
            }
        }
    }

    /// The terrain as rapier colliders (one segment per edge, one box per obstacle): an
    /// independent ray caster to check the analytic one against.
    struct RapierTerrain(rapier2d::prelude::PhysicsWorld);

    impl RapierTerrain {
        fn new(terrain: &Terrain) -> RapierTerrain {
            use rapier2d::prelude::*;
            let mut world = PhysicsWorld::default();
            let ground = world.insert_body(RigidBodyBuilder::fixed());
            for edge in terrain.points.windows(2) {
                let (a, b) = (edge[0], edge[1]);
                let segment =
                    ColliderBuilder::segment(Vector::new(a.0, a.1), Vector::new(b.0, b.1));
                world.insert_collider(segment, Some(ground));
            }
            for o in &terrain.obstacles {
                let half = ((o.max.0 - o.min.0) / 2.0, (o.max.1 - o.min.1) / 2.0);
                let centre = Vector::new(o.min.0 + half.0, o.min.1 + half.1);
                let cuboid = ColliderBuilder::cuboid(half.0, half.1).translation(centre);
                world.insert_collider(cuboid, Some(ground));
            }
            world.step(); // fills the broad phase, which ray casts search
            RapierTerrain(world)
        }

        /// The hit fraction along `dir` from `origin` (1.0 without a hit).
        fn cast(&self, origin: (f32, f32), dir: (f32, f32)) -> f32 {
            use rapier2d::prelude::*;
            let pipeline = self.0.query_pipeline_with_filter(QueryFilter::only_fixed());
            let ray = Ray::new(Vector::new(origin.0, origin.1), Vector::new(dir.0, dir.1));
            pipeline
                .cast_ray(&ray, 1.0, true)
                .map_or(1.0, |(_, toi)| toi)
        }
    }

    #[test]
    fn analytic_rays_agree_with_rapier_on_hardcore_terrain() {
        let mut rng = Pcg64::seed_from_u64(1);
        for seed in 0..20 {
            let terrain = Terrain::generate(&mut NpRandom::from_seed(seed), true);
            let rapier = RapierTerrain::new(&terrain);
            let mut hits = 0;
            for _ in 0..50 {
                let x = rng.random_range(1.0..85.0f32);
                let origin = (x, terrain.height_at(x) + rng.random_range(0.3..3.0f32));
                // rapier reports 0 from inside a solid box, Box2D (and the lidar) no hit.
                let inside = |o: &crate::env::Obstacle| {
                    (o.min.0..=o.max.0).contains(&origin.0)
                        && (o.min.1..=o.max.1).contains(&origin.1)
                };
                if terrain.obstacles.iter().any(inside) {
                    continue;
                }
                for &(fraction, end) in &scan(&terrain, origin) {
                    let dir = (end.0 - origin.0, end.1 - origin.1);
                    let dir = if fraction > 0.0 {
                        (dir.0 / fraction, dir.1 / fraction)
                    } else {
                        continue;
                    };
                    let reference = rapier.cast(origin, dir);
                    assert!(
                        (fraction - reference).abs() < 1e-4,
                        "seed {seed} {origin:?}: {fraction} vs {reference}"
                    );
                    hits += usize::from(fraction < 1.0);
                }
            }
            assert!(hits > 100);
        }
    }
}
