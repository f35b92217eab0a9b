//! Capped exponential backoff with seeded jitter for reconnecting to the learner. A plain
//! state machine: it computes delays, the caller sleeps.

use std::time::Duration;

use crate::error::ActorError;

/// Bounds of the reconnection delays: the first retry waits about `initial`, each further
/// one twice as long, never more than `max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackoffConfig {
    /// Delay before the first retry.
    pub initial: Duration,
    /// Largest delay.
    pub max: Duration,
    /// Whether to draw each delay uniformly from `[d/2, d]` instead of waiting exactly `d`,
    /// so that many actors that lost the same learner do not come back in lockstep.
    pub jitter: bool,
}

impl Default for BackoffConfig {
    /// 100 ms doubling to 5 s, jittered.
    fn default() -> Self {
        Self {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(5),
            jitter: true,
        }
    }
}

impl BackoffConfig {
    /// Rejects a zero initial delay and a cap below it.
    pub fn validate(&self) -> Result<(), ActorError> {
        if self.initial.is_zero() || self.max < self.initial {
            return Err(ActorError::InvalidConfig(format!(
                "backoff needs 0 < initial ({:?}) <= max ({:?})",
                self.initial, self.max
            )));
        }
        Ok(())
    }
}

/// The retry state: how many attempts have failed since the last success.
#[derive(Debug, Clone)]
pub struct Backoff {
    config: BackoffConfig,
    failures: u32,
    rng: u64,
}

impl Backoff {
    /// A fresh state; `seed` fixes the jitter sequence.
    pub fn new(config: BackoffConfig, seed: u64) -> Self {
        Self {
            config,
            failures: 0,
            rng: seed,
        }
    }

    /// Failed attempts since the last [`Backoff::reset`].
    pub fn failures(&self) -> u32 {
        self.failures
    }

    /// Records a failure and returns how long to wait before the next attempt.
    pub fn next_delay(&mut self) -> Duration {
        let doublings = self.failures.min(31);
        self.failures = self.failures.saturating_add(1);
        let ceiling = self
            .config
            .initial
            .saturating_mul(1u32 << doublings)
            .min(self.config.max);
        if !self.config.jitter {
            return ceiling;
        }
        // Uniform in [ceiling/2, ceiling], from the top 53 bits of a SplitMix64 draw.
        let unit = (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        ceiling.mul_f64(0.5 + 0.5 * unit)
    }

    /// Forgets past failures after a success: the next delay is `initial` again.
    pub fn reset(&mut self) {
        self.failures = 0;
    }

    fn next_u64(&mut self) -> u64 {
        self.rng = self.rng.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.rng;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    #[test]
    fn delays_double_up_to_the_cap_and_reset() {
        let config = BackoffConfig {
            jitter: false,
            ..BackoffConfig::default()
        };
        let mut b = Backoff::new(config, 0);
        let delays: Vec<Duration> = (0..9).map(|_| b.next_delay()).collect();
        let ms: Vec<u128> = delays.iter().map(Duration::as_millis).collect();
        assert_eq!(ms, [100, 200, 400, 800, 1600, 3200, 5000, 5000, 5000]);
        assert_eq!(b.failures(), 9);
        for _ in 0..100 {
            assert_eq!(b.next_delay(), 5000 * MS, "no overflow after many failures");
        }
        b.reset();
        assert_eq!(b.next_delay(), 100 * MS);
    }

    #[test]
    fn jitter_stays_in_the_upper_half_and_is_a_function_of_the_seed() {
        let run = |seed| {
            let mut b = Backoff::new(BackoffConfig::default(), seed);
            (0..12).map(|_| b.next_delay()).collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        let mut ceiling = 100 * MS;
        for d in &a {
            assert!(
                *d >= ceiling / 2 && *d <= ceiling,
                "{d:?} outside [{ceiling:?}/2, {ceiling:?}]"
            );
            ceiling = (ceiling * 2).min(5000 * MS);
        }
    }
}
