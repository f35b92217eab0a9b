//! Terrain generation (env-spec.md §4): the grass random walk and, in hardcore mode, stumps,
//! stairs and pits, plus the cosmetic clouds. Pure data and RNG draws; no physics.

use rand::RngExt;
use rand_pcg::Pcg64;

use super::constants::{
    SCALE, TERRAIN_GRASS, TERRAIN_HEIGHT, TERRAIN_LENGTH, TERRAIN_STARTPAD, TERRAIN_STEP,
    VIEWPORT_H,
};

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
    /// Generates a terrain with the algorithm of env-spec.md §4.2 followed by the clouds of §4.4.
    /// The surface is computed in f64, as the original does, and stored as f32.
    pub fn generate(rng: &mut Pcg64, hardcore: bool) -> Terrain {
        let ts = f64::from(TERRAIN_STEP);
        let th = f64::from(TERRAIN_HEIGHT);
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
                        velocity += rng.random_range(-1.0..1.0) / f64::from(SCALE);
                    }
                    y += velocity;
                }
                (State::Pit, true) => {
                    let c = rng.random_range(3..5usize);
                    let shift = c as f64 * ts;
                    push_box(FeatureKind::Pit, x, y - 4.0 * ts, x + ts, y);
                    push_box(FeatureKind::Pit, x + shift, y - 4.0 * ts, x + shift + ts, y);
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
                    let c = rng.random_range(1..3usize);
                    let size = c as f64 * ts;
                    push_box(FeatureKind::Stump, x, y, x + size, y + size);
                    features.push(Feature {
                        kind: FeatureKind::Stump,
                        start: i,
                    });
                    counter = c;
                }
                (State::Stairs, true) => {
                    stair_height = if rng.random::<f64>() > 0.5 { 1 } else { -1 };
                    stair_width = rng.random_range(4..5usize);
                    stair_steps = rng.random_range(3..5usize);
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
                counter = rng.random_range(TERRAIN_GRASS / 2..TERRAIN_GRASS);
                state = if state == State::Grass && hardcore {
                    match rng.random_range(1..4u32) {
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

/// Ten clouds along the course (env-spec.md §4.4); note the original's 3.14 for π.
#[allow(clippy::approx_constant)]
fn generate_clouds(rng: &mut Pcg64) -> Vec<Cloud> {
    let ts = f64::from(TERRAIN_STEP);
    let cy = f64::from(VIEWPORT_H / SCALE) * 3.0 / 4.0;
    (0..TERRAIN_LENGTH / 20)
        .map(|_| {
            let cx = rng.random_range(0.0..TERRAIN_LENGTH as f64) * ts;
            let polygon: Vec<(f32, f32)> = (0..5)
                .map(|a| {
                    let phase = 3.14 * 2.0 * f64::from(a) / 5.0;
                    let px = cx + 15.0 * ts * phase.sin() + rng.random_range(0.0..5.0 * ts);
                    let py = cy + 5.0 * ts * phase.cos() + rng.random_range(0.0..5.0 * ts);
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
    use rand::SeedableRng;

    fn terrain(seed: u64, hardcore: bool) -> Terrain {
        Terrain::generate(&mut Pcg64::seed_from_u64(seed), hardcore)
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
        // Gymnasium's heights over seeds 0..199 lie in [2.706, 4.012] m (env-spec.md §4.2);
        // allow a little more for a different random stream.
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for seed in 0..200 {
            let t = terrain(seed, false);
            assert!(t.obstacles.is_empty() && t.features.is_empty());
            for &(_, y) in &t.points {
                lo = lo.min(y);
                hi = hi.max(y);
            }
        }
        assert!(lo > 2.5 && hi < 4.2, "heights in [{lo}, {hi}]");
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

    #[test]
    fn same_seed_same_terrain() {
        assert_eq!(terrain(7, true), terrain(7, true));
        assert_ne!(terrain(7, true).points, terrain(8, true).points);
    }
}
