//! The lander's terrain: Gymnasium's surface of [`CHUNKS`] points with a flat helipad in
//! the middle, drawn from the episode's generator (docs/lunar-lander.md §1).

use super::constants::{CHUNKS, H, W};
use crate::env::np_random::NpRandom;

/// One episode's surface, in the original's double precision.
#[derive(Debug, Clone, PartialEq)]
pub struct Moon {
    /// The surface points, left to right, m.
    pub points: [(f64, f64); CHUNKS],
    /// The helipad's ends along x, m.
    pub helipad_x: (f64, f64),
    /// The helipad's height, m.
    pub helipad_y: f64,
}

impl Moon {
    /// Draws `CHUNKS + 1` heights in `[0, H/2)`, flattens the five around the middle to the
    /// helipad height `H/4`, and smooths them: point `i` is at `0.33·(h[i−1] + h[i] + h[i+1])`,
    /// where `h[−1]` is the last height (Python's negative index).
    pub fn generate(rng: &mut NpRandom) -> Moon {
        let mut height = [0.0f64; CHUNKS + 1];
        for h in &mut height {
            *h = rng.uniform(0.0, H / 2.0);
        }
        let chunk_x: [f64; CHUNKS] = std::array::from_fn(|i| W / (CHUNKS - 1) as f64 * i as f64);
        let helipad_y = H / 4.0;
        for h in &mut height[CHUNKS / 2 - 2..=CHUNKS / 2 + 2] {
            *h = helipad_y;
        }
        let points = std::array::from_fn(|i| {
            let before = if i == 0 {
                height[CHUNKS]
            } else {
                height[i - 1]
            };
            (chunk_x[i], 0.33 * (before + height[i] + height[i + 1]))
        });
        Moon {
            points,
            helipad_x: (chunk_x[CHUNKS / 2 - 1], chunk_x[CHUNKS / 2 + 1]),
            helipad_y,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_helipad_is_flat_and_the_surface_inside_the_world() {
        for seed in 0..20 {
            let moon = Moon::generate(&mut NpRandom::from_seed(seed));
            for p in &moon.points[CHUNKS / 2 - 1..=CHUNKS / 2 + 1] {
                // The three points over the helipad average three helipad heights.
                assert!(
                    (p.1 - 0.99 * moon.helipad_y).abs() < 1e-12,
                    "seed {seed}: {p:?}"
                );
            }
            assert_eq!(moon.points[0].0, 0.0);
            assert!((moon.points[CHUNKS - 1].0 - W).abs() < 1e-12);
            assert!(
                moon.points
                    .iter()
                    .all(|p| p.1 >= 0.0 && p.1 < 0.99 * H / 2.0)
            );
        }
    }
}
