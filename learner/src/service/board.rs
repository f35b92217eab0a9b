//! The learner's books: registered actors, the admission checks every fragment passes
//! (actor, shape against the registration, version, sequence, lag), and the counters and
//! windows that `GetStatus` reports. Plain data behind one mutex; time is passed in.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use stride_common::rollout::{EpisodeSummary, Fragment};
use stride_proto::pb;

use super::reject::{Rejection, RejectionCounts};
use crate::ppo::UpdateStats;
use crate::training_state::{Books, EPISODE_WINDOW};

/// Most buckets of the lag histogram.
const MAX_LAG_BUCKETS: usize = 64;

/// Units of a rate-limit bucket per env step.
const NANO_STEPS: u128 = 1_000_000_000;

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

/// Steps per second over a sliding window.
#[derive(Clone, Debug)]
pub struct RateMeter {
    window: Duration,
    samples: VecDeque<(Instant, u64)>,
}

impl RateMeter {
    /// An empty meter over `window`.
    pub fn new(window: Duration) -> Self {
        Self {
            window,
            samples: VecDeque::new(),
        }
    }

    /// Records `steps` at `now`, forgetting samples older than the window.
    pub fn add(&mut self, now: Instant, steps: u64) {
        self.samples.push_back((now, steps));
        while let Some(&(t, _)) = self.samples.front() {
            if now.saturating_duration_since(t) > self.window {
                self.samples.pop_front();
            } else {
                break;
            }
        }
    }

    /// Steps per second over the last window, or since `start` if that is more recent.
    pub fn rate(&self, now: Instant, start: Instant) -> f64 {
        let span = now.saturating_duration_since(start).min(self.window);
        if span.is_zero() {
            return 0.0;
        }
        let steps: u64 = self
            .samples
            .iter()
            .filter(|(t, _)| now.saturating_duration_since(*t) <= self.window)
            .map(|(_, s)| s)
            .sum();
        steps as f64 / span.as_secs_f64()
    }
}

/// The most recent finished episodes.
#[derive(Clone, Debug, Default)]
pub struct EpisodeWindow {
    recent: VecDeque<(f64, u32)>,
    total: u64,
}

impl EpisodeWindow {
    /// Adds finished episodes, keeping the last [`EPISODE_WINDOW`].
    pub fn extend(&mut self, episodes: &[EpisodeSummary]) {
        for e in episodes {
            if self.recent.len() == EPISODE_WINDOW {
                self.recent.pop_front();
            }
            self.recent.push_back((e.episode_return, e.length));
            self.total += 1;
        }
    }

    /// The window in wire form.
    pub fn to_pb(&self) -> pb::EpisodeWindow {
        let count = self.recent.len();
        let (mut sum, mut min, mut max, mut len) = (0.0, f64::INFINITY, f64::NEG_INFINITY, 0.0);
        for &(r, l) in &self.recent {
            sum += r;
            min = min.min(r);
            max = max.max(r);
            len += f64::from(l);
        }
        let mean = |x: f64| if count == 0 { 0.0 } else { x / count as f64 };
        pb::EpisodeWindow {
            count: count as u32,
            total: self.total,
            mean_return: mean(sum),
            min_return: if count == 0 { 0.0 } else { min },
            max_return: if count == 0 { 0.0 } else { max },
            mean_length: mean(len),
        }
    }
}

/// Policy lag of received fragments: one bucket per lag up to `max_policy_lag + 1`, the last
/// counting every larger lag.
#[derive(Clone, Debug)]
pub struct LagHistogram {
    counts: Vec<u64>,
    dropped: u64,
}

impl LagHistogram {
    /// Buckets for lags `0..=max_lag` plus one for larger lags.
    pub fn new(max_lag: u64) -> Self {
        let buckets = (max_lag as usize).saturating_add(2).min(MAX_LAG_BUCKETS);
        Self {
            counts: vec![0; buckets],
            dropped: 0,
        }
    }

    /// Counts one fragment with policy lag `lag`.
    pub fn record(&mut self, lag: u64, dropped: bool) {
        let last = self.counts.len() - 1;
        self.counts[(lag as usize).min(last)] += 1;
        if dropped {
            self.dropped += 1;
        }
    }

    /// The counts, bucket by bucket.
    pub fn counts(&self) -> &[u64] {
        &self.counts
    }
}

/// One registered actor.
#[derive(Clone, Debug)]
pub struct ActorRecord {
    /// Its name.
    pub name: String,
    /// Its address as the learner saw it at registration.
    pub peer: String,
    /// Env copies.
    pub num_envs: u32,
    registered: Instant,
    last_seen: Instant,
    next_sequence: u64,
    env_steps: u64,
    rate: RateMeter,
    last_lag: u64,
    accepted: u64,
    dropped: u64,
    streams: u32,
    /// Reproducible mode: the env slots it holds, in the order of its columns.
    slots: Vec<u32>,
    /// Its rate-limit bucket, as of `refilled`, in billionths of an env step (so that refills
    /// of nanoseconds × steps per second are exact integers).
    tokens: u128,
    refilled: Instant,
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

/// The last update, as status reports it.
#[derive(Clone, Copy, Debug)]
pub struct UpdateReport {
    /// The update's statistics.
    pub stats: UpdateStats,
    /// Seconds it took.
    pub seconds: f64,
}

/// Everything status reports, and the per-actor state admission needs.
#[derive(Debug)]
pub struct Board {
    env_id: String,
    total_steps: u64,
    max_lag: u64,
    fragment_steps: u32,
    started: Instant,
    next_actor_id: u64,
    actors: BTreeMap<u64, ActorRecord>,
    env_steps: u64,
    version: u64,
    updates: u64,
    finished: bool,
    rate: RateMeter,
    window: Duration,
    episodes: EpisodeWindow,
    last_update: Option<UpdateReport>,
    /// Seconds spent in updates so far.
    update_seconds_total: f64,
    rejections: RejectionCounts,
    lag: LagHistogram,
    /// Reproducible mode: the holder of each env slot (else empty).
    slot_owner: Vec<Option<u64>>,
    /// The per-actor rate limit; none by default.
    rate_limit: Option<RateLimit>,
}

impl Board {
    /// Empty books for a run of `total_steps` env steps.
    pub fn new(
        env_id: &str,
        total_steps: u64,
        max_lag: u64,
        fragment_steps: u32,
        window: Duration,
        now: Instant,
    ) -> Self {
        Self {
            env_id: env_id.into(),
            total_steps,
            max_lag,
            fragment_steps,
            started: now,
            next_actor_id: 1,
            actors: BTreeMap::new(),
            env_steps: 0,
            version: 0,
            updates: 0,
            finished: false,
            rate: RateMeter::new(window),
            window,
            episodes: EpisodeWindow::default(),
            last_update: None,
            update_seconds_total: 0.0,
            rejections: RejectionCounts::default(),
            lag: LagHistogram::new(max_lag),
            slot_owner: Vec::new(),
            rate_limit: None,
        }
    }

    /// Books that limit each actor's uploads with `limit` (see [`RateLimit`]).
    pub fn with_rate_limit(mut self, limit: RateLimit) -> Self {
        self.rate_limit = Some(limit);
        self
    }

    /// Books for reproducible mode with `num_slots` env slots, all free.
    pub fn with_slots(mut self, num_slots: u32) -> Self {
        self.slot_owner = vec![None; num_slots as usize];
        self
    }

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
    fn release_slots(&mut self, id: u64) {
        for owner in &mut self.slot_owner {
            if *owner == Some(id) {
                *owner = None;
            }
        }
        if let Some(a) = self.actors.get_mut(&id) {
            a.slots.clear();
        }
    }

    /// The current policy version.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The counters a checkpoint keeps.
    pub fn books(&self) -> Books {
        Books {
            env_steps: self.env_steps,
            updates: self.updates,
            episodes_total: self.episodes.total,
            recent_episodes: self.episodes.recent.iter().copied().collect(),
            update_seconds_total: self.update_seconds_total,
            next_actor_id: self.next_actor_id,
        }
    }

    /// Continues the books of a resumed run at policy `version`.
    pub fn restore(&mut self, books: &Books, version: u64) {
        self.env_steps = books.env_steps;
        self.updates = books.updates;
        self.version = version;
        self.episodes = EpisodeWindow {
            recent: books
                .recent_episodes
                .iter()
                .rev()
                .take(EPISODE_WINDOW)
                .rev()
                .copied()
                .collect(),
            total: books.episodes_total,
        };
        self.update_seconds_total = books.update_seconds_total;
        self.next_actor_id = self.next_actor_id.max(books.next_actor_id);
    }

    /// Whether the step budget is used up.
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// The budget, for the refusal that says it is used up.
    pub fn total_steps(&self) -> u64 {
        self.total_steps
    }

    /// Registers an actor and returns its id (1, 2, ...; never reused).
    pub fn register(&mut self, name: String, peer: String, num_envs: u32, now: Instant) -> u64 {
        let id = self.next_actor_id;
        self.next_actor_id += 1;
        let tokens = self.rate_limit.map_or(0, |l| {
            u128::from(l.burst_steps(num_envs, self.fragment_steps)) * NANO_STEPS
        });
        self.actors.insert(
            id,
            ActorRecord {
                name,
                peer,
                num_envs,
                registered: now,
                last_seen: now,
                next_sequence: 0,
                env_steps: 0,
                rate: RateMeter::new(self.window),
                last_lag: 0,
                accepted: 0,
                dropped: 0,
                streams: 0,
                slots: Vec::new(),
                tokens,
                refilled: now,
            },
        );
        id
    }

    /// Removes an actor.
    pub fn deregister(&mut self, id: u64) -> Result<(), Rejection> {
        self.release_slots(id);
        self.actors
            .remove(&id)
            .map(|_| ())
            .ok_or(Rejection::UnknownActor(id))
    }

    /// Notes that an actor called; fails for ids the learner does not know.
    pub fn touch(&mut self, id: u64, now: Instant) -> Result<(), Rejection> {
        let a = self
            .actors
            .get_mut(&id)
            .ok_or(Rejection::UnknownActor(id))?;
        a.last_seen = now;
        Ok(())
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

    /// Counts a rejection under its reason.
    pub fn count(&mut self, r: &Rejection) {
        self.rejections.count(r);
    }

    /// The rejection counters.
    pub fn rejections(&self) -> RejectionCounts {
        self.rejections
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

    /// Books a fragment the update thread trained on.
    pub fn record_accepted(
        &mut self,
        actor: u64,
        steps: u64,
        lag: u64,
        episodes: &[EpisodeSummary],
        now: Instant,
    ) {
        self.env_steps += steps;
        self.rate.add(now, steps);
        self.episodes.extend(episodes);
        self.lag.record(lag, false);
        if let Some(a) = self.actors.get_mut(&actor) {
            a.env_steps += steps;
            a.rate.add(now, steps);
            a.last_lag = lag;
            a.accepted += 1;
        }
    }

    /// Books a fragment dropped for policy lag.
    pub fn record_stale(&mut self, actor: u64, lag: u64) {
        self.lag.record(lag, true);
        if let Some(a) = self.actors.get_mut(&actor) {
            a.last_lag = lag;
            a.dropped += 1;
        }
    }

    /// Books an update that produced `version`.
    pub fn record_update(&mut self, version: u64, report: UpdateReport) {
        self.version = version;
        self.updates += 1;
        self.update_seconds_total += report.seconds;
        self.last_update = Some(report);
    }

    /// Marks the step budget as used up.
    pub fn set_finished(&mut self) {
        self.finished = true;
    }

    /// The status in wire form.
    pub fn snapshot(&self, now: Instant) -> pb::TrainingStatus {
        let actors = self
            .actors
            .iter()
            .map(|(&id, a)| pb::ActorStatus {
                actor_id: id,
                name: a.name.clone(),
                peer: a.peer.clone(),
                num_envs: a.num_envs,
                env_steps: a.env_steps,
                steps_per_second: a.rate.rate(now, a.registered),
                seconds_since_seen: now.saturating_duration_since(a.last_seen).as_secs_f64(),
                last_lag: a.last_lag,
                fragments_accepted: a.accepted,
                fragments_dropped: a.dropped,
                connected: a.streams > 0,
            })
            .collect();
        let r = &self.rejections;
        pb::TrainingStatus {
            env_id: self.env_id.clone(),
            env_steps: self.env_steps,
            policy_version: self.version,
            updates: self.updates,
            steps_per_second: self.rate.rate(now, self.started),
            uptime_seconds: now.saturating_duration_since(self.started).as_secs_f64(),
            total_steps: self.total_steps,
            finished: self.finished,
            episodes: Some(self.episodes.to_pb()),
            last_update: self.last_update.map(|u| pb::UpdateMetrics {
                policy_loss: f64::from(u.stats.policy_loss),
                value_loss: f64::from(u.stats.value_loss),
                entropy: f64::from(u.stats.entropy),
                approx_kl: f64::from(u.stats.approx_kl),
                clipfrac: f64::from(u.stats.clipfrac),
                explained_variance: f64::from(u.stats.explained_variance),
                learning_rate: f64::from(u.stats.learning_rate),
                grad_norm: f64::from(u.stats.grad_norm),
                seconds: u.seconds,
            }),
            update_seconds_total: self.update_seconds_total,
            actors,
            rejections: Some(pb::RejectionCounts {
                bad_shape: r.bad_shape,
                non_finite: r.non_finite,
                unknown_actor: r.unknown_actor,
                future_version: r.future_version,
                bad_sequence: r.bad_sequence,
                oversized: r.oversized,
                unauthenticated: r.unauthenticated,
                other: r.other,
                rate_limited: r.rate_limited,
            }),
            policy_lag: Some(pb::LagHistogram {
                counts: self.lag.counts.clone(),
                dropped: self.lag.dropped,
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::env::Outcome;

    fn fragment(actor: u64, seq: u64, version: u64, envs: usize, steps: usize) -> Fragment {
        Fragment {
            actor_id: actor,
            sequence: seq,
            policy_version: version,
            num_envs: envs,
            num_steps: steps,
            ..Fragment::default()
        }
    }

    fn board(now: Instant) -> Board {
        Board::new(
            "BipedalWalker-v3",
            1000,
            1,
            16,
            Duration::from_secs(10),
            now,
        )
    }

    #[test]
    fn rate_meter_averages_over_its_window() {
        let t0 = Instant::now();
        let mut m = RateMeter::new(Duration::from_secs(10));
        assert_eq!(m.rate(t0, t0), 0.0);
        m.add(t0 + Duration::from_secs(1), 100);
        m.add(t0 + Duration::from_secs(2), 100);
        // Two seconds since the start: 200 steps / 2 s.
        assert_eq!(m.rate(t0 + Duration::from_secs(2), t0), 100.0);
        // Much later the window holds only the newest sample: 50 / 10 s.
        m.add(t0 + Duration::from_secs(30), 50);
        assert_eq!(m.rate(t0 + Duration::from_secs(30), t0), 5.0);
    }

    #[test]
    fn episode_window_keeps_the_last_hundred() {
        let mut w = EpisodeWindow::default();
        assert_eq!(w.to_pb().count, 0);
        let eps: Vec<EpisodeSummary> = (0..150)
            .map(|i| EpisodeSummary {
                env: 0,
                seed: i,
                episode_return: i as f64,
                length: 10,
                outcome: Outcome::Fell,
                final_x: 0.0,
            })
            .collect();
        w.extend(&eps);
        let p = w.to_pb();
        assert_eq!((p.count, p.total), (100, 150));
        assert_eq!(
            (p.min_return, p.max_return, p.mean_return),
            (50.0, 149.0, 99.5)
        );
        assert_eq!(p.mean_length, 10.0);
    }

    #[test]
    fn lag_histogram_folds_large_lags_into_the_last_bucket() {
        let mut h = LagHistogram::new(1);
        for lag in [0, 0, 1, 2, 7] {
            h.record(lag, lag > 1);
        }
        assert_eq!((h.counts(), h.dropped), (&[2, 1, 2][..], 2));
    }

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
        assert_eq!(s.policy_lag.expect("histogram").dropped, 1);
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

    #[test]
    fn snapshot_reports_every_section() {
        let t = Instant::now();
        let mut b = board(t);
        let id = b.register("a".into(), "10.0.0.2:5000".into(), 2, t);
        b.stream_opened(id, true);
        let later = t + Duration::from_secs(2);
        b.record_accepted(id, 64, 0, &[], later);
        b.record_update(
            1,
            UpdateReport {
                stats: UpdateStats {
                    policy_loss: 0.5,
                    ..UpdateStats::default()
                },
                seconds: 0.25,
            },
        );
        b.count(&Rejection::NonFinite("x".into()));
        let s = b.snapshot(later);
        assert_eq!((s.env_steps, s.policy_version, s.updates), (64, 1, 1));
        assert_eq!(s.steps_per_second, 32.0);
        assert_eq!(s.uptime_seconds, 2.0);
        assert_eq!(s.total_steps, 1000);
        let a = &s.actors[0];
        assert_eq!(
            (a.actor_id, a.peer.as_str(), a.num_envs),
            (1, "10.0.0.2:5000", 2)
        );
        assert_eq!(
            (a.env_steps, a.fragments_accepted, a.connected),
            (64, 1, true)
        );
        assert_eq!(a.seconds_since_seen, 2.0);
        let u = s.last_update.expect("an update");
        assert_eq!((u.policy_loss, u.seconds), (0.5, 0.25));
        assert_eq!(s.update_seconds_total, 0.25);
        assert_eq!(s.rejections.expect("counts").non_finite, 1);
        b.record_update(
            2,
            UpdateReport {
                stats: UpdateStats::default(),
                seconds: 0.5,
            },
        );
        assert_eq!(
            b.snapshot(later).update_seconds_total,
            0.75,
            "update time accumulates"
        );
        assert_eq!(s.policy_lag.expect("histogram").counts, vec![1, 0, 0]);
        b.stream_opened(id, false);
        assert!(!b.snapshot(later).actors[0].connected);
    }
}
