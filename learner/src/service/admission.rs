//! Admission: the checks every well-formed fragment passes before it is trained on (the run
//! is not finished, the actor is registered, the fragment fits its registration and its env
//! slots, its version is not in the future, its sequence is the next one, the per-actor rate
//! limit, the policy lag), and reproducible mode's env slots. Methods of the books
//! ([`Board`]), whose state they read and update.

use std::time::Instant;

use stride_common::rollout::Fragment;

use super::board::Board;
use super::reject::Rejection;

/// Units of a rate-limit bucket per env step.
pub(super) const NANO_STEPS: u128 = 1_000_000_000;

/// The per-actor rate limit on uploaded env steps: a token bucket per actor that holds up to
/// `burst_fragments` whole fragments (the actor's registered env count × `fragment_steps`)
/// and refills at `steps_per_second`. Admission takes a fragment's env steps from its actor's
/// bucket and refuses the fragment ([`Rejection::RateLimited`]) when the bucket holds fewer.
/// The bucket starts full; any single fragment the shape checks allow fits in it, so only a
/// sustained excess is refused. One actor identity is limited; a client with the token can
/// still register more identities (the token is the trust boundary).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RateLimit {
    /// Sustained env steps per second per actor.
    pub steps_per_second: u64,
    /// Bucket size in whole fragments of the actor's shape.
    pub burst_fragments: u32,
}

impl RateLimit {
    /// The bucket size in env steps for an actor of `num_envs` envs.
    pub fn burst_steps(&self, num_envs: u32, fragment_steps: u32) -> u64 {
        u64::from(self.burst_fragments)
            .saturating_mul(u64::from(num_envs))
            .saturating_mul(u64::from(fragment_steps))
    }
}

/// What admission decided for a well-formed fragment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Admission {
    /// Queue it for training; `lag` is its lag now.
    Queue {
        /// Learner version minus the fragment's.
        lag: u64,
    },
    /// Too old; counted as dropped already.
    Stale {
        /// Learner version minus the fragment's.
        lag: u64,
    },
}

impl Board {
    /// Registers an actor in reproducible mode, giving it the `want` lowest free slots (or all
    /// that are left); refused when none are free.
    pub fn register_slots(
        &mut self,
        name: String,
        peer: String,
        want: u32,
        now: Instant,
    ) -> Result<(u64, Vec<u32>), Rejection> {
        let free: Vec<u32> = (0..self.slot_owner.len() as u32)
            .filter(|&s| self.slot_owner[s as usize].is_none())
            .take(want as usize)
            .collect();
        if free.is_empty() {
            return Err(Rejection::NoSlots(self.slot_owner.len() as u32));
        }
        let id = self.register(name, peer, free.len() as u32, now);
        for &s in &free {
            self.slot_owner[s as usize] = Some(id);
        }
        if let Some(a) = self.actors.get_mut(&id) {
            a.slots.clone_from(&free);
        }
        Ok((id, free))
    }

    /// Frees the slots an actor holds (it left, or its upload stream ended).
    pub(super) fn release_slots(&mut self, id: u64) {
        for owner in &mut self.slot_owner {
            if *owner == Some(id) {
                *owner = None;
            }
        }
        if let Some(a) = self.actors.get_mut(&id) {
            a.slots.clear();
        }
    }

    /// Counts an open (`+1`) or closed (`-1`) rollout stream of an actor. In reproducible
    /// mode an actor whose last stream closes loses its slots, so that it (re-registering
    /// after the error) or a replacement can take them.
    pub fn stream_opened(&mut self, id: u64, open: bool) {
        let mut idle = false;
        if let Some(a) = self.actors.get_mut(&id) {
            a.streams = if open {
                a.streams + 1
            } else {
                a.streams.saturating_sub(1)
            };
            idle = a.streams == 0;
        }
        if idle && !open {
            self.release_slots(id);
        }
    }

    /// Checks a fragment whose shapes and values are valid against the books, in order: the
    /// run is not finished, the actor is registered, the fragment fits its registration, its
    /// version is not in the future, its sequence is the next one, its actor's rate-limit
    /// bucket holds its env steps; then measures its lag and drops it (counted) if over the
    /// limit. A fragment that passes consumes its sequence number (and its steps from the
    /// bucket) whether queued or dropped; a refused one does not.
    pub fn admit(&mut self, f: &Fragment, now: Instant) -> Result<Admission, Rejection> {
        if self.finished {
            return Err(Rejection::Finished(self.total_steps));
        }
        let current = self.version;
        let a = self
            .actors
            .get_mut(&f.actor_id)
            .ok_or(Rejection::UnknownActor(f.actor_id))?;
        a.last_seen = now;
        if f.num_envs != a.num_envs as usize {
            return Err(Rejection::BadShape(format!(
                "fragment has {} env columns, actor {} registered {}",
                f.num_envs, f.actor_id, a.num_envs
            )));
        }
        if !self.slot_owner.is_empty() && f.slots != a.slots {
            return Err(Rejection::BadShape(format!(
                "fragment is for env slots {:?}, actor {} holds {:?}; re-register to get slots",
                f.slots, f.actor_id, a.slots
            )));
        }
        if f.num_steps > self.fragment_steps as usize {
            return Err(Rejection::BadShape(format!(
                "fragment has {} steps per env, more than the learner's fragment_steps of {}",
                f.num_steps, self.fragment_steps
            )));
        }
        if f.policy_version > current {
            return Err(Rejection::FutureVersion {
                actor: f.actor_id,
                version: f.policy_version,
                current,
            });
        }
        if f.sequence != a.next_sequence {
            return Err(Rejection::BadSequence {
                actor: f.actor_id,
                got: f.sequence,
                expected: a.next_sequence,
            });
        }
        if let Some(limit) = self.rate_limit {
            let burst = limit.burst_steps(a.num_envs, self.fragment_steps);
            let earned = now
                .saturating_duration_since(a.refilled)
                .as_nanos()
                .saturating_mul(u128::from(limit.steps_per_second));
            a.tokens = a
                .tokens
                .saturating_add(earned)
                .min(u128::from(burst) * NANO_STEPS);
            a.refilled = a.refilled.max(now);
            let cost = f.steps() as u128 * NANO_STEPS;
            if cost > a.tokens {
                return Err(Rejection::RateLimited {
                    actor: f.actor_id,
                    steps_per_second: limit.steps_per_second,
                    burst_steps: burst,
                });
            }
            a.tokens -= cost;
        }
        a.next_sequence += 1;
        let lag = current - f.policy_version;
        if lag > self.max_lag {
            self.record_stale(f.actor_id, lag);
            return Ok(Admission::Stale { lag });
        }
        Ok(Admission::Queue { lag })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ppo::UpdateStats;
    use crate::service::board::tests::{board, fragment};
    use crate::service::status::UpdateReport;

    #[test]
    fn admission_checks_in_order_and_consumes_sequences() {
        let t = Instant::now();
        let mut b = board(t);
        let id = b.register("a".into(), "127.0.0.1:1".into(), 2, t);
        assert_eq!(id, 1);
        assert_eq!(b.register("b".into(), "p".into(), 1, t), 2);
        let admit = |b: &mut Board, f: Fragment| b.admit(&f, t);
        assert_eq!(
            admit(&mut b, fragment(9, 0, 0, 2, 4)),
            Err(Rejection::UnknownActor(9))
        );
        assert!(matches!(
            admit(&mut b, fragment(id, 0, 0, 3, 4)),
            Err(Rejection::BadShape(m)) if m.contains("registered 2")
        ));
        assert!(matches!(
            admit(&mut b, fragment(id, 0, 0, 2, 17)),
            Err(Rejection::BadShape(m)) if m.contains("fragment_steps of 16")
        ));
        assert!(matches!(
            admit(&mut b, fragment(id, 0, 1, 2, 4)),
            Err(Rejection::FutureVersion {
                version: 1,
                current: 0,
                ..
            })
        ));
        assert_eq!(
            admit(&mut b, fragment(id, 1, 0, 2, 4)),
            Err(Rejection::BadSequence {
                actor: id,
                got: 1,
                expected: 0
            })
        );
        assert_eq!(
            admit(&mut b, fragment(id, 0, 0, 2, 4)),
            Ok(Admission::Queue { lag: 0 })
        );
        assert!(matches!(
            admit(&mut b, fragment(id, 0, 0, 2, 4)),
            Err(Rejection::BadSequence {
                got: 0,
                expected: 1,
                ..
            })
        ));
        b.record_update(
            2,
            UpdateReport {
                stats: UpdateStats::default(),
                seconds: 0.1,
            },
            t,
        );
        assert_eq!(
            admit(&mut b, fragment(id, 1, 1, 2, 4)),
            Ok(Admission::Queue { lag: 1 })
        );
        assert_eq!(
            admit(&mut b, fragment(id, 2, 0, 2, 4)),
            Ok(Admission::Stale { lag: 2 })
        );
        // The stale fragment consumed sequence 2.
        assert_eq!(
            admit(&mut b, fragment(id, 3, 2, 2, 4)),
            Ok(Admission::Queue { lag: 0 })
        );
        let s = b.snapshot(t);
        assert_eq!(s.actors[0].fragments_dropped, 1);
        assert_eq!(s.actors[0].fragments_diverged, 0);
        assert_eq!(s.policy_lag.expect("histogram").dropped, 1);
        // The update thread drops one within the lag limit for its KL: dropped and diverged.
        b.record_diverged(id, 1);
        let s = b.snapshot(t);
        assert_eq!(
            (
                s.actors[0].fragments_dropped,
                s.actors[0].fragments_diverged
            ),
            (2, 1)
        );
        assert_eq!(s.policy_lag.expect("histogram").dropped, 2);
        b.set_finished();
        assert_eq!(
            admit(&mut b, fragment(id, 4, 2, 2, 4)),
            Err(Rejection::Finished(1000))
        );
        b.deregister(id).expect("registered");
        assert_eq!(b.deregister(id), Err(Rejection::UnknownActor(id)));
    }

    #[test]
    fn slots_are_handed_out_lowest_first_checked_and_freed() {
        let t = Instant::now();
        let mut b = board(t).with_slots(5);
        let (a, sa) = b
            .register_slots("a".into(), "p".into(), 2, t)
            .expect("free");
        let (c, sc) = b
            .register_slots("c".into(), "p".into(), 9, t)
            .expect("free");
        assert_eq!((sa, sc), (vec![0, 1], vec![2, 3, 4]));
        assert_eq!(
            b.register_slots("d".into(), "p".into(), 1, t),
            Err(Rejection::NoSlots(5))
        );
        let mut f = fragment(a, 0, 0, 2, 4);
        f.slots = vec![1, 0];
        assert!(
            matches!(b.admit(&f, t), Err(Rejection::BadShape(m)) if m.contains("holds [0, 1]"))
        );
        f.slots = vec![0, 1];
        assert_eq!(b.admit(&f, t), Ok(Admission::Queue { lag: 0 }));
        // The stream of c closes (it died): its slots are free for the next actor.
        b.stream_opened(c, true);
        b.stream_opened(c, false);
        let (_, sd) = b
            .register_slots("d".into(), "p".into(), 3, t)
            .expect("freed");
        assert_eq!(sd, vec![2, 3, 4]);
        b.deregister(a).expect("registered");
        let (_, se) = b
            .register_slots("e".into(), "p".into(), 1, t)
            .expect("freed");
        assert_eq!(se, vec![0]);
    }
}
