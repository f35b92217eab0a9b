//! [`Variation`]: how training changes the episodes an env starts, never the env a policy is
//! scored on: the share of Hardcore's obstacles (an obstacle curriculum's difficulty) and
//! per-episode scale factors of the walker's physics (domain randomisation). The learner
//! decides it for each policy version; evaluation always runs [`Variation::default`], the
//! env as registered.

use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};

/// The training-time changes an env applies to the episodes it resets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Variation {
    /// In [0, 1]; 1 is the env as registered. The Hardcore walker: the share of its grass
    /// stretches followed by an obstacle. Envs without obstacles ignore it.
    pub difficulty: f32,
    /// The walker's physics scaled per episode; the lander ignores it.
    pub randomize: Randomization,
}

impl Default for Variation {
    /// The env as registered.
    fn default() -> Self {
        Variation {
            difficulty: 1.0,
            randomize: Randomization::default(),
        }
    }
}

/// Domain randomisation (`[train_env.randomize]`): the half-widths of the uniform scale
/// factors drawn for each episode, e.g. `mass = 0.05` draws a factor in [0.95, 1.05] that
/// multiplies the walker's densities (so its masses and inertias). 0 (the default of each)
/// leaves the quantity as Gymnasium has it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Randomization {
    /// The hull's and the legs' densities.
    pub mass: f32,
    /// The friction of every contact (the walker's bodies' and the terrain's coefficients,
    /// so their mixed friction, scale together).
    pub friction: f32,
    /// The motors' torque budget (80 N·m at |action| = 1); the reward's torque cost stays
    /// the env's, as it is a function of the action.
    pub torque: f32,
}

/// Generator stream of the factors: a constant mixed into the episode seed, so the factors
/// are a function of the seed and independent of the terrain's draws.
const FACTORS_STREAM: u64 = 0x6d61_7373_6672_6963;

impl Randomization {
    /// Whether every factor is 1.
    pub fn is_none(&self) -> bool {
        self.mass == 0.0 && self.friction == 0.0 && self.torque == 0.0
    }

    /// The factors of the episode reset with `seed`: each uniform in [1 − w, 1 + w] for its
    /// half-width w, drawn in the order mass, friction, torque; all 1 without randomisation.
    pub fn draw(&self, seed: u64) -> PhysicsScales {
        if self.is_none() {
            return PhysicsScales::default();
        }
        let mut rng = Pcg64::seed_from_u64(seed ^ FACTORS_STREAM);
        let mut factor = |w: f32| 1.0 + w * (2.0 * rng.random::<f32>() - 1.0);
        PhysicsScales {
            mass: factor(self.mass),
            friction: factor(self.friction),
            torque: factor(self.torque),
        }
    }
}

/// Scale factors of one episode's physics ([`Randomization::draw`]); 1 is Gymnasium's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsScales {
    /// Multiplies the walker's densities.
    pub mass: f32,
    /// Multiplies every friction coefficient.
    pub friction: f32,
    /// Multiplies the motors' torque budget.
    pub torque: f32,
}

impl Default for PhysicsScales {
    fn default() -> Self {
        PhysicsScales {
            mass: 1.0,
            friction: 1.0,
            torque: 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factors_are_a_function_of_the_seed_within_their_ranges() {
        let r = Randomization {
            mass: 0.05,
            friction: 0.1,
            torque: 0.0,
        };
        let draws: Vec<PhysicsScales> = (0..200).map(|seed| r.draw(seed)).collect();
        assert_eq!(draws[7], r.draw(7));
        for d in &draws {
            assert!((0.95..=1.05).contains(&d.mass), "{d:?}");
            assert!((0.9..=1.1).contains(&d.friction), "{d:?}");
            assert_eq!(d.torque, 1.0);
        }
        // They spread over their ranges, not all alike.
        let (lo, hi) = draws.iter().fold((f32::MAX, f32::MIN), |(lo, hi), d| {
            (lo.min(d.mass), hi.max(d.mass))
        });
        assert!(lo < 0.96 && hi > 1.04, "masses in [{lo}, {hi}]");
        assert_eq!(Randomization::default().draw(7), PhysicsScales::default());
    }
}
