//! The episode seeds and sampling seeds a learner assigns: actors' disjoint seed ranges, and
//! the seeds of reproducible rounds' env slots, which the serial trainer uses too, so that a
//! serial run samples exactly what a one-actor synchronous service run samples.

use stride_common::config::TrainConfig;
use stride_common::sampler::SamplerSettings;

/// The actor id a reproducible round's merged fragment carries (and the serial trainer's
/// fragments): no registered actor has it (ids start at 1), so the reward scaler's streams of
/// a round are the slots' own.
pub const ROUND_ACTOR: u64 = 0;

/// Size of each actor's seed range: `2^32` episode seeds.
pub const SEED_RANGE: u64 = 1 << 32;

/// The first episode seed of an actor's range. Ranges are blocks of [`SEED_RANGE`] seeds at
/// `seed · 2^40 + actor_id · 2^32` (mod `2^64`): disjoint for every actor of one run, since
/// distinct ids give distinct, aligned blocks, and no range wraps past `2^64`.
pub fn seed_start(run_seed: u64, actor_id: u64) -> u64 {
    run_seed
        .wrapping_shl(40)
        .wrapping_add(actor_id.wrapping_mul(SEED_RANGE))
}

/// The seed an actor derives its action-sampling generators from: a SplitMix64 hash of the run
/// seed and the actor id, so actors never share a sampling stream.
pub fn sampling_seed(run_seed: u64, actor_id: u64) -> u64 {
    let mut z = run_seed ^ actor_id.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The key a reproducible run's slots draw their seeds under ([`seed_start`],
/// [`sampling_seed`]) in session `generation` of the run (0 for the first, one more after
/// each resume): 0 first, then keys from the top of the key space, which no actor id reaches,
/// so a resumed run's slots get fresh episodes.
pub fn slot_key(generation: u64) -> u64 {
    match generation {
        0 => 0,
        g => u64::MAX - (g - 1),
    }
}

/// What a sampler holding every env slot of a reproducible round steps in session
/// `generation`: `cfg.num_envs` slots in order, whole `num_steps` rollouts, the slots' seeds,
/// under [`ROUND_ACTOR`], the id the merged round carries.
pub fn round_sampler(cfg: &TrainConfig, generation: u64) -> SamplerSettings {
    let key = slot_key(generation);
    SamplerSettings {
        actor_id: ROUND_ACTOR,
        num_envs: cfg.num_envs,
        fragment_steps: cfg.num_steps,
        seed_start: seed_start(cfg.seed, key),
        seed_count: SEED_RANGE,
        sampling_seed: sampling_seed(cfg.seed, key),
        slots: (0..cfg.num_envs as u32).collect(),
        slot_count: cfg.num_envs as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_ranges_are_disjoint_and_sampling_seeds_distinct() {
        for run_seed in [0u64, 1, 7, u64::MAX] {
            let mut starts: Vec<u64> = (1..=300).map(|id| seed_start(run_seed, id)).collect();
            // No range wraps past 2^64.
            assert!(
                starts
                    .iter()
                    .all(|s| s.checked_add(SEED_RANGE - 1).is_some())
            );
            starts.sort_unstable();
            assert!(starts.windows(2).all(|w| w[1] - w[0] >= SEED_RANGE));
        }
        assert_ne!(seed_start(0, 1), seed_start(1, 1));
        let mut seeds: Vec<u64> = (1..=1000).map(|id| sampling_seed(3, id)).collect();
        seeds.sort_unstable();
        seeds.dedup();
        assert_eq!(seeds.len(), 1000);
    }

    #[test]
    fn each_session_of_a_reproducible_run_draws_fresh_slot_seeds() {
        let cfg = TrainConfig::default();
        let starts: Vec<u64> = (0..4).map(|g| round_sampler(&cfg, g).seed_start).collect();
        let mut distinct = starts.clone();
        distinct.sort_unstable();
        distinct.dedup();
        assert_eq!(distinct.len(), 4, "{starts:?}");
        assert_eq!(starts[0], seed_start(cfg.seed, 0));
        // No actor id (they count up from 1) reaches the keys of resumed sessions.
        assert_eq!(slot_key(1), u64::MAX);
        let s = round_sampler(&cfg, 0);
        assert_eq!(s.slots.len(), cfg.num_envs);
        assert_eq!(
            (s.slot_count, s.fragment_steps),
            (cfg.num_envs as u64, cfg.num_steps)
        );
    }
}
