//! Terrain generation (docs/env-fidelity.md §1, "Terrain"): the grass random walk and, in hardcore mode, stumps,
//! stairs and pits, plus the cosmetic clouds. Pure data and RNG draws; no physics.

use super::constants::{
    SCALE, TERRAIN_GRASS, TERRAIN_LENGTH, TERRAIN_STARTPAD, TERRAIN_STEP, VIEWPORT_H,
};
use super::np_random::NpRandom;

/// The terrain step in f64, as the original computes it (14 / 30), not widened from f32: the
/// surface is computed in f64 and only then stored as f32, so the f64 value decides the bits.
const TS: f64 = 14.0 / SCALE as f64;
/// The terrain height in f64 (400 / 30 / 4), for the same reason.
const TH: f64 = VIEWPORT_H as f64 / SCALE as f64 / 4.0;

/// The kind of a terrain feature (the generator's states other than grass).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FeatureKind {
    /// A square box sitting on the surface, 1 or 2 terrain steps wide.
    Stump,
    /// A flight of 3 or 4 stairs going up or down.
    Stairs,
    /// A hole 4 terrain steps deep between two walls.
    Pit,
}

/// One terrain feature: where it starts and what it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// What the feature is.
    pub kind: FeatureKind,
    /// Index of the terrain point at which it starts.
    pub start: usize,
}

/// An axis-aligned static box (a stump, one stair, or a pit wall), in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obstacle {
    /// The feature this box belongs to.
    pub kind: FeatureKind,
    /// Lower-left corner.
    pub min: (f32, f32),
    /// Upper-right corner.
    pub max: (f32, f32),
}

impl Obstacle {
    /// The four corners, counter-clockwise from the lower left.
    pub fn polygon(&self) -> [(f32, f32); 4] {
        let (x0, y0) = self.min;
        let (x1, y1) = self.max;
        [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    }
}

/// A cloud: a five-vertex polygon drawn with half-speed parallax. Cosmetic only, but its random
/// draws are part of the reset's draw order.
#[derive(Debug, Clone, PartialEq)]
pub struct Cloud {
    /// Vertices in cloud coordinates (metres, before parallax).
    pub polygon: Vec<(f32, f32)>,
    /// Smallest vertex x, for culling.
    pub x1: f32,
    /// Largest vertex x, for culling.
    pub x2: f32,
}

/// A generated terrain: the surface polyline, the obstacle boxes and the clouds.
#[derive(Debug, Clone, PartialEq)]
pub struct Terrain {
    /// Surface points `(x_i, y_i)`, `x_i = i * TERRAIN_STEP`, `TERRAIN_LENGTH` of them.
    pub points: Vec<(f32, f32)>,
    /// Static boxes of stumps, stairs and pit walls.
    pub obstacles: Vec<Obstacle>,
    /// The features in the order they were generated.
    pub features: Vec<Feature>,
    /// Background clouds.
    pub clouds: Vec<Cloud>,
}

/// Generator state labels, in the order the original draws them (`integers(1, 4)` picks a
/// non-grass state).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Grass,
    Stump,
    Stairs,
    Pit,
}

/// numpy's `sign`: 0 at 0.
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

impl Terrain {
    /// Generates a terrain with Gymnasium's algorithm (docs/env-fidelity.md, "Terrain")
    /// followed by the clouds, drawing from `rng` in the original's order, so that the
    /// generator of `np_random(seed)` gives Gymnasium's terrain for that seed. The surface is
    /// computed in f64, as the original does, and stored as f32 (as Box2D stores it).
    pub fn generate(rng: &mut NpRandom, hardcore: bool) -> Terrain {
        Self::build(rng, hardcore.then_some(1.0))
    }

    /// Hardcore terrain with fewer obstacles, for a training curriculum: each grass stretch
    /// is followed by an obstacle (stump, stairs or pit, chosen as in Hardcore) with
    /// probability `obstacle_share`, else by more grass. At 1 or above this is
    /// [`Terrain::generate`]'s Hardcore terrain, draw for draw; below 1 every choice draws
    /// one more uniform number first, so the terrain of a seed is no longer Gymnasium's.
    pub fn generate_with_obstacle_share(rng: &mut NpRandom, obstacle_share: f32) -> Terrain {
        Self::build(rng, Some(obstacle_share))
    }

    /// The generator; `obstacle_share` is `None` for BipedalWalker-v3's grass, else the
    /// share of grass stretches followed by an obstacle.
    fn build(rng: &mut NpRandom, obstacle_share: Option<f32>) -> Terrain {
        let (ts, th) = (TS, TH);
        let mut state = State::Grass;
        let mut velocity = 0.0f64;
        let mut y = th;
        let mut counter = TERRAIN_STARTPAD;
        let mut oneshot = false;
        let (mut stair_steps, mut stair_width, mut stair_height) = (0usize, 0usize, 0i32);
        let mut original_y = 0.0f64;

        let mut points = Vec::with_capacity(TERRAIN_LENGTH);
        let mut obstacles = Vec::new();
        let mut features = Vec::new();
        let mut push_box = |kind, x0: f64, y0: f64, x1: f64, y1: f64| {
            obstacles.push(Obstacle {
                kind,
                min: (x0 as f32, y0 as f32),
                max: (x1 as f32, y1 as f32),
            });
        };

        for i in 0..TERRAIN_LENGTH {
            let x = i as f64 * ts;
            match (state, oneshot) {
                (State::Grass, false) => {
                    velocity = 0.8 * velocity + 0.01 * sign(th - y);
                    if i > TERRAIN_STARTPAD {
                        velocity += rng.uniform(-1.0, 1.0) / f64::from(SCALE);
                    }
                    y += velocity;
                }
                (State::Pit, true) => {
                    let c = rng.integers(3, 5) as usize;
                    let shift = ts * c as f64;
                    // The right wall is the left one's corners moved by c steps, each corner
                    // shifted on its own, as the original does.
                    push_box(FeatureKind::Pit, x, y - 4.0 * ts, x + ts, y);
                    push_box(
                        FeatureKind::Pit,
                        x + shift,
                        y - 4.0 * ts,
                        (x + ts) + shift,
                        y,
                    );
                    features.push(Feature {
                        kind: FeatureKind::Pit,
                        start: i,
                    });
                    counter = c + 2;
                    original_y = y;
                }
                (State::Pit, false) => {
                    y = original_y;
                    if counter > 1 {
                        y -= 4.0 * ts;
                    }
                }
                (State::Stump, true) => {
                    let c = rng.integers(1, 3) as usize;
                    let size = c as f64 * ts;
                    push_box(FeatureKind::Stump, x, y, x + size, y + size);
                    features.push(Feature {
                        kind: FeatureKind::Stump,
                        start: i,
                    });
                    counter = c;
                }
                (State::Stairs, true) => {
                    stair_height = if rng.random() > 0.5 { 1 } else { -1 };
                    stair_width = rng.integers(4, 5) as usize;
                    stair_steps = rng.integers(3, 5) as usize;
                    original_y = y;
                    let (w, h) = (stair_width as f64, f64::from(stair_height));
                    for s in 0..stair_steps {
                        let s = s as f64;
                        push_box(
                            FeatureKind::Stairs,
                            x + s * w * ts,
                            y + (s * h - 1.0) * ts,
                            x + (s + 1.0) * w * ts,
                            y + s * h * ts,
                        );
                    }
                    features.push(Feature {
                        kind: FeatureKind::Stairs,
                        start: i,
                    });
                    counter = stair_steps * stair_width;
                }
                (State::Stairs, false) => {
                    let total = (stair_steps * stair_width) as f64;
                    let s = total - counter as f64 - f64::from(stair_height);
                    let w = stair_width as f64;
                    y = original_y + (s / w) * f64::from(stair_height) * ts;
                }
                // Grass right after a feature and the tail of a stump keep the previous height.
                (State::Grass, true) | (State::Stump, false) => {}
            }
            oneshot = false;
            points.push((x as f32, y as f32));
            counter -= 1;
            if counter == 0 {
                counter = rng.integers(TERRAIN_GRASS as i64 / 2, TERRAIN_GRASS as i64) as usize;
                let obstacle = match obstacle_share {
                    Some(share) if state == State::Grass => {
                        share >= 1.0 || rng.random() < f64::from(share)
                    }
                    _ => false,
                };
                state = if obstacle {
                    match rng.integers(1, 4) {
                        1 => State::Stump,
                        2 => State::Stairs,
                        _ => State::Pit,
                    }
                } else {
                    State::Grass
                };
                oneshot = true;
            }
        }

        let clouds = generate_clouds(rng);
        Terrain {
            points,
            obstacles,
            features,
            clouds,
        }
    }

    /// Surface height at `x` by linear interpolation between points (clamped at both ends).
    pub fn height_at(&self, x: f32) -> f32 {
        let i = (x / TERRAIN_STEP).floor();
        if i < 0.0 {
            return self.points[0].1;
        }
        let i = i as usize;
        if i + 1 >= self.points.len() {
            return self.points[self.points.len() - 1].1;
        }
        let (x0, y0) = self.points[i];
        let (x1, y1) = self.points[i + 1];
        y0 + (y1 - y0) * (x - x0) / (x1 - x0)
    }
}

/// Ten clouds along the course (docs/env-fidelity.md §1, "Terrain"); note the original's 3.14 for π.
#[allow(clippy::approx_constant)]
fn generate_clouds(rng: &mut NpRandom) -> Vec<Cloud> {
    let ts = TS;
    let cy = f64::from(VIEWPORT_H) / f64::from(SCALE) * 3.0 / 4.0;
    (0..TERRAIN_LENGTH / 20)
        .map(|_| {
            let cx = rng.uniform(0.0, TERRAIN_LENGTH as f64) * ts;
            let polygon: Vec<(f32, f32)> = (0..5)
                .map(|a| {
                    let phase = 3.14 * 2.0 * f64::from(a) / 5.0;
                    let px = cx + 15.0 * ts * phase.sin() + rng.uniform(0.0, 5.0 * ts);
                    let py = cy + 5.0 * ts * phase.cos() + rng.uniform(0.0, 5.0 * ts);
                    (px as f32, py as f32)
                })
                .collect();
            let x1 = polygon.iter().map(|p| p.0).fold(f32::INFINITY, f32::min);
            let x2 = polygon
                .iter()
                .map(|p| p.0)
                .fold(f32::NEG_INFINITY, f32::max);
            Cloud { polygon, x1, x2 }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::constants::TERRAIN_HEIGHT;

    fn terrain(seed: u64, hardcore: bool) -> Terrain {
        Terrain::generate(&mut NpRandom::from_seed(seed), hardcore)
    }

    #[test]
    fn start_pad_is_flat_at_terrain_height() {
        for seed in 0..20 {
            for hardcore in [false, true] {
                let t = terrain(seed, hardcore);
                assert_eq!(t.points.len(), TERRAIN_LENGTH);
                for (i, &(x, y)) in t.points.iter().take(TERRAIN_STARTPAD + 1).enumerate() {
                    assert_eq!(y, TERRAIN_HEIGHT, "seed {seed} point {i}");
                    assert!((x - i as f32 * TERRAIN_STEP).abs() < 1e-5);
                }
            }
        }
    }

    #[test]
    fn normal_mode_is_grass_within_the_observed_range() {
        // Gymnasium's heights over seeds 0..199 lie in [2.706, 4.012] m; the generator is
        // Gymnasium's, so the same seeds give the same range.
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for seed in 0..200 {
            let t = terrain(seed, false);
            assert!(t.obstacles.is_empty() && t.features.is_empty());
            for &(_, y) in &t.points {
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
        assert!(
            (lo - 2.706).abs() < 1e-3 && (hi - 4.012).abs() < 1e-3,
            "heights in [{lo}, {hi}]"
        );
        assert!(hi - lo > 0.6, "terrain is suspiciously flat: [{lo}, {hi}]");
    }

    #[test]
    fn hardcore_mode_has_every_feature_kind() {
        let mut counts = [0usize; 3];
        let mut boxes = 0;
        for seed in 0..100 {
            let t = terrain(seed, true);
            boxes += t.obstacles.len();
            for f in &t.features {
                counts[f.kind as usize] += 1;
            }
        }
        // Uniform choice among three kinds: each should take about a third of the features.
        let total: usize = counts.iter().sum();
        for (kind, &n) in counts.iter().enumerate() {
            assert!(
                n * 4 > total && n * 2 < total,
                "kind {kind}: {n} of {total} features"
            );
        }
        // Gymnasium averages 29.0 boxes per hardcore episode.
        let mean_boxes = boxes as f32 / 100.0;
        assert!(
            (22.0..36.0).contains(&mean_boxes),
            "{mean_boxes} boxes per episode"
        );
    }

    #[test]
    fn a_full_obstacle_share_is_the_hardcore_terrain_and_a_smaller_one_has_fewer_features() {
        let with_share = |seed, share| {
            Terrain::generate_with_obstacle_share(&mut NpRandom::from_seed(seed), share)
        };
        let mut features = [0usize; 3];
        for seed in 0..100 {
            let full = terrain(seed, true);
            assert_eq!(with_share(seed, 1.0), full, "seed {seed}");
            let none = with_share(seed, 0.0);
            assert!(none.obstacles.is_empty() && none.features.is_empty());
            features[0] += full.features.len();
            features[1] += with_share(seed, 0.5).features.len();
            features[2] += none.features.len();
        }
        // Half the grass stretches lead to an obstacle: fewer features, but far from none.
        let [full, half, none] = features;
        assert!(
            none == 0 && half * 4 > full && half * 4 < full * 3,
            "features over 100 seeds: {full} at share 1, {half} at 0.5"
        );
    }

    #[test]
    fn pits_are_four_steps_deep_between_two_walls() {
        let mut pits = 0;
        for seed in 0..50 {
            let t = terrain(seed, true);
            // A pit begun at the last point has no bottom on the course.
            let inside = |f: &&Feature| f.kind == FeatureKind::Pit && f.start + 1 < t.points.len();
            for f in t.features.iter().filter(inside) {
                pits += 1;
                let rim = t.points[f.start].1;
                let bottom = t.points[f.start + 1].1;
                assert!(
                    (rim - bottom - 4.0 * TERRAIN_STEP).abs() < 1e-4,
                    "seed {seed}"
                );
                let walls: Vec<_> = t
                    .obstacles
                    .iter()
                    .filter(|o| o.kind == FeatureKind::Pit && o.min.0 >= t.points[f.start].0 - 1e-4)
                    .take(2)
                    .collect();
                assert_eq!(walls.len(), 2);
                for w in walls {
                    assert!((w.max.1 - w.min.1 - 4.0 * TERRAIN_STEP).abs() < 1e-4);
                    assert!((w.max.1 - rim).abs() < 1e-4);
                }
            }
        }
        assert!(pits > 10);
    }

    #[test]
    fn stumps_sit_on_the_surface_and_stairs_step_by_one_terrain_step() {
        for seed in 0..50 {
            let t = terrain(seed, true);
            for f in &t.features {
                let surface = t.points[f.start].1;
                let boxes: Vec<_> = t
                    .obstacles
                    .iter()
                    .filter(|o| o.kind == f.kind && (o.min.0 - t.points[f.start].0).abs() < 1e-4)
                    .collect();
                match f.kind {
                    FeatureKind::Stump => {
                        let b = boxes[0];
                        assert!((b.min.1 - surface).abs() < 1e-4);
                        let side = b.max.0 - b.min.0;
                        assert!((side - (b.max.1 - b.min.1)).abs() < 1e-4);
                    }
                    FeatureKind::Stairs => {
                        let b = boxes[0];
                        assert!((b.max.1 - b.min.1 - TERRAIN_STEP).abs() < 1e-4);
                        assert!((b.max.0 - b.min.0 - 4.0 * TERRAIN_STEP).abs() < 1e-4);
                    }
                    FeatureKind::Pit => {}
                }
            }
        }
    }

    /// Gymnasium's terrains, recorded by tools/gym-reference/record.py.
    fn recorded() -> Vec<serde_json::Value> {
        let path = crate::env::reference::data_dir().join("terrains.json");
        let text = std::fs::read_to_string(path).expect("recorded terrains");
        let data: serde_json::Value = serde_json::from_str(&text).expect("json");
        data["terrains"].as_array().expect("terrains").clone()
    }

    fn f64s(v: &serde_json::Value) -> Vec<f64> {
        v.as_array()
            .expect("array")
            .iter()
            .map(|x| x.as_f64().expect("number"))
            .collect()
    }

    #[test]
    fn every_vertex_obstacle_cloud_and_push_equals_gymnasiums_for_the_same_seed() {
        let recorded = recorded();
        assert!(recorded.len() > 100);
        let mut boxes = 0;
        for r in &recorded {
            let seed = r["seed"].as_u64().expect("seed");
            let hardcore = r["hardcore"].as_bool().expect("mode");
            let mut rng = NpRandom::from_seed(seed);
            let t = Terrain::generate(&mut rng, hardcore);
            let (xs, ys) = (f64s(&r["terrain_x"]), f64s(&r["terrain_y"]));
            assert_eq!(t.points.len(), xs.len());
            for (i, (&(x, y), (&gx, &gy))) in t.points.iter().zip(xs.iter().zip(&ys)).enumerate() {
                // Box2D stores the f64 surface as f32: the same bits, not merely close.
                assert_eq!((x, y), (gx as f32, gy as f32), "seed {seed} point {i}");
            }
            // Gymnasium keeps its terrain bodies in reverse creation order.
            let theirs = r["obstacles"].as_array().expect("obstacles");
            assert_eq!(t.obstacles.len(), theirs.len(), "seed {seed}");
            for (ours, polygon) in t.obstacles.iter().zip(theirs.iter().rev()) {
                let mut want: Vec<(f32, f32)> = polygon
                    .as_array()
                    .expect("polygon")
                    .iter()
                    .map(|v| {
                        let v = f64s(v);
                        (v[0] as f32, v[1] as f32)
                    })
                    .collect();
                let mut got = ours.polygon().to_vec();
                let key = |p: &(f32, f32)| (p.0.to_bits(), p.1.to_bits());
                want.sort_by_key(key);
                got.sort_by_key(key);
                assert_eq!(got, want, "seed {seed} obstacle");
                boxes += 1;
            }
            let clouds = r["clouds"].as_array().expect("clouds");
            assert_eq!(t.clouds.len(), clouds.len());
            for (ours, theirs) in t.clouds.iter().zip(clouds) {
                for (&(x, y), v) in ours.polygon.iter().zip(theirs.as_array().expect("cloud")) {
                    let v = f64s(v);
                    assert!(
                        (f64::from(x) - v[0]).abs() < 1e-5 && (f64::from(y) - v[1]).abs() < 1e-5
                    );
                }
            }
            // The initial push is the draw right after the clouds.
            let push = rng.uniform(-5.0, 5.0);
            assert_eq!(push, r["push"].as_f64().expect("push"), "seed {seed}");
        }
        assert!(boxes > 1000, "{boxes} obstacles compared");
    }

    #[test]
    fn same_seed_same_terrain() {
        assert_eq!(terrain(7, true), terrain(7, true));
        assert_ne!(terrain(7, true).points, terrain(8, true).points);
    }
}
