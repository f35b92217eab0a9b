//! Status: the meters and windows the books keep for `GetStatus` (steps per second over a
//! window, the recent episodes, the policy-lag histogram, the last update) and the books'
//! snapshot in wire form.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use stride_proto::pb;

use super::board::Board;
use crate::ppo::UpdateStats;
use crate::training_state::Books;

/// Most buckets of the lag histogram.
const MAX_LAG_BUCKETS: usize = 64;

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

/// The recent episodes of `books` in wire form: their count, the run's total, and the mean,
/// least and greatest return and the mean length of the window.
pub fn episode_window(books: &Books) -> pb::EpisodeWindow {
    let recent = &books.recent_episodes;
    let count = recent.len();
    let (mut min, mut max) = (f64::INFINITY, f64::NEG_INFINITY);
    for &(r, _) in recent {
        min = min.min(r);
        max = max.max(r);
    }
    let (mean_return, mean_length) = books.recent_means().unwrap_or((0.0, 0.0));
    pb::EpisodeWindow {
        count: count as u32,
        total: books.episodes_total,
        mean_return,
        min_return: if count == 0 { 0.0 } else { min },
        max_return: if count == 0 { 0.0 } else { max },
        mean_length,
    }
}

/// Policy lag of received fragments: one bucket per lag up to `max_policy_lag + 1`, the last
/// counting every larger lag.
#[derive(Clone, Debug)]
pub struct LagHistogram {
    pub(super) counts: Vec<u64>,
    pub(super) dropped: u64,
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

/// The last update, as status reports it.
#[derive(Clone, Copy, Debug, Default)]
pub struct UpdateReport {
    /// The update's statistics.
    pub stats: UpdateStats,
    /// Seconds it took.
    pub seconds: f64,
}

impl Board {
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
                fragments_diverged: a.diverged,
                connected: a.streams > 0,
                batch_share: a.batch_share,
                idle_seconds: a.idle.as_secs_f64(),
            })
            .collect();
        let r = &self.rejections;
        pb::TrainingStatus {
            env_id: self.env_id.clone(),
            env_steps: self.books.env_steps,
            policy_version: self.version,
            updates: self.books.updates,
            steps_per_second: self.rate.rate(now, self.started),
            uptime_seconds: now.saturating_duration_since(self.started).as_secs_f64(),
            total_steps: self.total_steps,
            finished: self.finished,
            episodes: Some(episode_window(&self.books)),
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
            update_seconds_total: self.books.update_seconds_total,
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
    use crate::service::board::tests::board;
    use crate::service::reject::Rejection;
    use stride_common::env::Outcome;
    use stride_common::rollout::EpisodeSummary;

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
        let mut books = Books::default();
        assert_eq!(episode_window(&books).count, 0);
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
        books.book_episodes(&eps);
        let p = episode_window(&books);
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
            later,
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
            later,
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

    #[test]
    fn actors_get_their_share_of_each_batch_and_their_idle_time() {
        let t = Instant::now();
        let ms = Duration::from_millis;
        let mut b = board(t).with_synchronous_rounds(true);
        let (x, y) = (
            b.register("x".into(), "p".into(), 2, t),
            b.register("y".into(), "p".into(), 2, t),
        );
        // Round 0: x delivers at 10 ms, y at 40 ms after waiting 5 ms for queue room; the
        // update publishes version 1 at 100 ms.
        b.note_delivered(x, 0, t + ms(10));
        b.record_accepted(x, 48, 0, &[], t + ms(10));
        b.add_idle(y, ms(5));
        b.note_delivered(y, 0, t + ms(40));
        b.record_accepted(y, 16, 0, &[], t + ms(40));
        b.record_update(1, UpdateReport::default(), t + ms(100));
        let s = b.snapshot(t + ms(100));
        let (sx, sy) = (&s.actors[0], &s.actors[1]);
        assert_eq!((sx.batch_share, sy.batch_share), (0.75, 0.25));
        assert!(
            (sx.idle_seconds - 0.090).abs() < 1e-9,
            "{}",
            sx.idle_seconds
        );
        assert!(
            (sy.idle_seconds - 0.065).abs() < 1e-9,
            "{}",
            sy.idle_seconds
        );
        // Round 1: only y; x's late fragment of version 0 finds version 1 waiting, so it
        // does not make x idle.
        b.note_delivered(x, 0, t + ms(110));
        b.note_delivered(y, 1, t + ms(120));
        b.record_accepted(y, 64, 0, &[], t + ms(120));
        b.record_update(2, UpdateReport::default(), t + ms(200));
        let s = b.snapshot(t + ms(200));
        let (sx, sy) = (&s.actors[0], &s.actors[1]);
        assert_eq!((sx.batch_share, sy.batch_share), (0.0, 1.0));
        assert!(
            (sx.idle_seconds - 0.090).abs() < 1e-9,
            "{}",
            sx.idle_seconds
        );
        assert!(
            (sy.idle_seconds - 0.145).abs() < 1e-9,
            "{}",
            sy.idle_seconds
        );
        // Asynchronous books count only the queue waits.
        let mut b = board(t);
        let z = b.register("z".into(), "p".into(), 2, t);
        b.note_delivered(z, 0, t);
        b.record_update(1, UpdateReport::default(), t + ms(100));
        assert_eq!(b.snapshot(t + ms(100)).actors[0].idle_seconds, 0.0);
    }
}
