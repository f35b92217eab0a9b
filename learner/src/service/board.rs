//! The learner's books: registered actors and the counters a run keeps (steps, versions,
//! updates, episodes, rejections), behind one mutex; time is passed in. What a fragment must
//! pass to be trained on is in `admission`, what `GetStatus` reports of the books in `status`.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use stride_common::rollout::EpisodeSummary;

use super::admission::{NANO_STEPS, RateLimit};
use super::reject::{Rejection, RejectionCounts};
use super::status::{LagHistogram, RateMeter, UpdateReport};
use crate::training_state::{Books, EPISODE_WINDOW};

/// One registered actor.
#[derive(Clone, Debug)]
pub struct ActorRecord {
    /// Its name.
    pub name: String,
    /// Its address as the learner saw it at registration.
    pub peer: String,
    /// Env copies.
    pub num_envs: u32,
    pub(super) registered: Instant,
    pub(super) last_seen: Instant,
    pub(super) next_sequence: u64,
    pub(super) env_steps: u64,
    pub(super) rate: RateMeter,
    pub(super) last_lag: u64,
    pub(super) accepted: u64,
    pub(super) dropped: u64,
    pub(super) diverged: u64,
    pub(super) streams: u32,
    /// Env steps of it in the batch being filled.
    pub(super) batch_steps: u64,
    /// Its share of the env steps of the last batch trained on.
    pub(super) batch_share: f64,
    /// Time it spent idle as the learner sees it (see [`Board::note_delivered`] and
    /// [`Board::add_idle`]).
    pub(super) idle: Duration,
    /// Synchronous rounds: when it delivered a fragment of the current version, after which
    /// it waits for the next one.
    pub(super) waiting_since: Option<Instant>,
    /// Reproducible mode: the env slots it holds, in the order of its columns.
    pub(super) slots: Vec<u32>,
    /// Its rate-limit bucket, as of `refilled`, in billionths of an env step (so that refills
    /// of nanoseconds × steps per second are exact integers).
    pub(super) tokens: u128,
    pub(super) refilled: Instant,
}

impl ActorRecord {
    /// Registered less than `grace` before `now` and has sent nothing yet.
    fn joining(&self, grace: Duration, now: Instant) -> bool {
        self.next_sequence == 0 && now.saturating_duration_since(self.registered) < grace
    }
}

/// Everything status reports, and the per-actor state admission needs.
#[derive(Debug)]
pub struct Board {
    pub(super) env_id: String,
    pub(super) total_steps: u64,
    pub(super) max_lag: u64,
    pub(super) fragment_steps: u32,
    pub(super) started: Instant,
    pub(super) actors: BTreeMap<u64, ActorRecord>,
    /// The run's counters, as a checkpoint keeps them: env steps trained on, updates, the
    /// recent episodes, seconds spent in updates, the next actor id.
    pub(super) books: Books,
    pub(super) version: u64,
    pub(super) finished: bool,
    pub(super) rate: RateMeter,
    pub(super) window: Duration,
    pub(super) last_update: Option<UpdateReport>,
    pub(super) rejections: RejectionCounts,
    pub(super) lag: LagHistogram,
    /// Reproducible mode: the holder of each env slot (else empty).
    pub(super) slot_owner: Vec<Option<u64>>,
    /// The per-actor rate limit; none by default.
    pub(super) rate_limit: Option<RateLimit>,
    /// Whether actors wait for a new version after each fragment.
    pub(super) synchronous: bool,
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
            actors: BTreeMap::new(),
            books: Books {
                next_actor_id: 1,
                ..Books::default()
            },
            version: 0,
            finished: false,
            rate: RateMeter::new(window),
            window,
            last_update: None,
            rejections: RejectionCounts::default(),
            lag: LagHistogram::new(max_lag),
            slot_owner: Vec::new(),
            rate_limit: None,
            synchronous: false,
        }
    }

    /// Books for synchronous rounds, in which an actor that delivered a fragment of the
    /// current version is idle until the next version is published.
    pub fn with_synchronous_rounds(mut self, synchronous: bool) -> Self {
        self.synchronous = synchronous;
        self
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

    /// The current policy version.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The counters a checkpoint keeps.
    pub fn books(&self) -> Books {
        self.books.clone()
    }

    /// Continues the books of a resumed run at policy `version`.
    pub fn restore(&mut self, books: &Books, version: u64) {
        let skip = books.recent_episodes.len().saturating_sub(EPISODE_WINDOW);
        self.books = Books {
            recent_episodes: books.recent_episodes[skip..].to_vec(),
            next_actor_id: self.books.next_actor_id.max(books.next_actor_id),
            ..books.clone()
        };
        self.version = version;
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
        let id = self.books.next_actor_id;
        self.books.next_actor_id += 1;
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
                diverged: 0,
                streams: 0,
                batch_steps: 0,
                batch_share: 0.0,
                idle: Duration::ZERO,
                waiting_since: None,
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

    /// Counts a rejection under its reason.
    pub fn count(&mut self, r: &Rejection) {
        self.rejections.count(r);
    }

    /// The rejection counters.
    pub fn rejections(&self) -> RejectionCounts {
        self.rejections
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
        self.books.env_steps += steps;
        self.rate.add(now, steps);
        self.books.book_episodes(episodes);
        self.lag.record(lag, false);
        if let Some(a) = self.actors.get_mut(&actor) {
            a.env_steps += steps;
            a.batch_steps += steps;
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

    /// Books a fragment within the lag limit dropped because its policy had drifted past the
    /// KL bound; it counts as dropped too.
    pub fn record_diverged(&mut self, actor: u64, lag: u64) {
        self.record_stale(actor, lag);
        if let Some(a) = self.actors.get_mut(&actor) {
            a.diverged += 1;
        }
    }

    /// Synchronous rounds: notes that an actor delivered a fragment of `version` at `now`. If
    /// that is the current version, the actor now waits for the next one, and the wait counts
    /// as idle time once it is published; a fragment of an older version finds a newer policy
    /// waiting.
    pub fn note_delivered(&mut self, actor: u64, version: u64, now: Instant) {
        if !self.synchronous || version != self.version {
            return;
        }
        if let Some(a) = self.actors.get_mut(&actor) {
            a.waiting_since.get_or_insert(now);
        }
    }

    /// Synchronous rounds: the env steps a round is owed, one fragment from each actor that
    /// is streaming, or that registered less than `grace` ago and has sent nothing yet (one
    /// that is joining). An actor whose stream ended (it died, or its link did) owes nothing
    /// until it streams again.
    pub fn round_owed(&self, grace: Duration, now: Instant) -> u64 {
        self.actors
            .values()
            .filter(|a| a.streams > 0 || a.joining(grace, now))
            .map(|a| u64::from(a.num_envs) * u64::from(self.fragment_steps))
            .sum()
    }

    /// Synchronous rounds: the first moment after `now` at which a joining actor (one counted
    /// by [`Self::round_owed`] only for its `grace`) stops being owed; `None` if none is
    /// joining.
    pub fn next_grace_end(&self, grace: Duration, now: Instant) -> Option<Instant> {
        self.actors
            .values()
            .filter(|a| a.streams == 0 && a.joining(grace, now))
            .map(|a| a.registered + grace)
            .min()
    }

    /// Adds time an actor spent waiting, e.g. for room in the update thread's queue.
    pub fn add_idle(&mut self, actor: u64, waited: Duration) {
        if let Some(a) = self.actors.get_mut(&actor) {
            a.idle += waited;
        }
    }

    /// Books an update that produced `version`, published at `now`: each actor's share of the
    /// batch it trained on, and the idle time of the actors that waited for it.
    pub fn record_update(&mut self, version: u64, report: UpdateReport, now: Instant) {
        let batch: u64 = self.actors.values().map(|a| a.batch_steps).sum();
        for a in self.actors.values_mut() {
            a.batch_share = if batch > 0 {
                a.batch_steps as f64 / batch as f64
            } else {
                0.0
            };
            a.batch_steps = 0;
            if let Some(since) = a.waiting_since.take() {
                a.idle += now.saturating_duration_since(since);
            }
        }
        self.version = version;
        self.books.updates += 1;
        self.books.update_seconds_total += report.seconds;
        self.last_update = Some(report);
    }

    /// Marks the step budget as used up.
    pub fn set_finished(&mut self) {
        self.finished = true;
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use stride_common::rollout::Fragment;

    pub(in crate::service) fn fragment(
        actor: u64,
        seq: u64,
        version: u64,
        envs: usize,
        steps: usize,
    ) -> Fragment {
        Fragment {
            actor_id: actor,
            sequence: seq,
            policy_version: version,
            num_envs: envs,
            num_steps: steps,
            ..Fragment::default()
        }
    }

    pub(in crate::service) fn board(now: Instant) -> Board {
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
    fn a_grace_ends_only_for_a_joining_actor_without_a_stream() {
        let (t0, grace, second) = (
            Instant::now(),
            Duration::from_secs(10),
            Duration::from_secs(1),
        );
        let mut b = board(t0).with_synchronous_rounds(true);
        let first = b.register("first".into(), "peer".into(), 1, t0);
        let later = b.register("later".into(), "peer".into(), 1, t0 + second);
        let now = t0 + 2 * second;
        assert_eq!(
            b.next_grace_end(grace, now),
            Some(t0 + grace),
            "the earliest"
        );
        assert_eq!(b.round_owed(grace, now), 2 * 16);
        // An open stream is owed while it lasts, whatever its grace.
        b.actors.get_mut(&first).expect("registered").streams = 1;
        assert_eq!(b.next_grace_end(grace, now), Some(t0 + second + grace));
        // One that has sent is no longer joining.
        b.actors.get_mut(&later).expect("registered").next_sequence = 1;
        assert_eq!(b.next_grace_end(grace, now), None);
        b.actors.get_mut(&later).expect("registered").next_sequence = 0;
        // Past its grace it is owed nothing and has no grace left to end.
        let after = t0 + second + grace;
        assert_eq!(b.next_grace_end(grace, after), None);
        assert_eq!(b.round_owed(grace, after), 16);
    }
}
