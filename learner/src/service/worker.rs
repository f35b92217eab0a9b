//! The update thread: a dedicated OS thread (never the async runtime) that takes accepted
//! fragments from a bounded channel, feeds the [`BatchAssembler`], runs PPO updates and
//! publishes each new version to the books, the run directory (metrics and checkpoints, when
//! the learner has one) and the weights broadcast.
//!
//! Reproducible mode (a [`Round`] is given): fragments are not trained on as they come. Each
//! is filed under its env slots in the round of the current version; once every slot has
//! delivered, the round is merged in slot order into one fragment (a whole PPO batch, since
//! `fragment_steps == num_steps`) and trained on, and version + 1 is published. Actors wait
//! for that version before stepping on, so every slot's trajectory, the normaliser and
//! reward-scaler updates, values, GAE and the update see the same numbers in the same order
//! whichever actors held the slots and whenever their fragments arrived. What it does not
//! cover: an actor that dies loses its slots' env state; the learner frees the slots when its
//! upload stream ends (or it deregisters) and hands them to the next actor to register, whose
//! fresh copies restart the slots' seed streams, so from then on the run is still valid
//! training but no longer bit-identical to an undisturbed one. A fragment for a slot that
//! already delivered this round (such a replacement's) is dropped with a warning.
//!
//! Preempting mode ([`Preempting`]): actors still act one fragment per version and wait, but
//! fragments are trained on as they come (as in asynchronous mode), and the round closes (an
//! update runs on the batch as it stands and the next version is published) once the fresh
//! fragments hold the configured share of what the round is owed (a fragment from each
//! streaming or joining actor, [`super::board::Board::round_owed`]), once the batch is full,
//! or at the deadline after the round's first fragment. Stragglers and hung actors hold a
//! round for at most that deadline; their late fragments join a later round with the
//! stale-policy correction or are dropped past the lag limit. An actor whose upload stream
//! ends or that deregisters is owed nothing from then on, and the round is checked again at
//! that moment ([`Work::StreamClosed`], [`Work::ActorLeft`]), so a killed actor costs no wait.
//! It is checked again, too, when a joining actor that has sent nothing stops being owed (its
//! grace, the deadline after it registered, ends).

use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Instant;

use stride_common::rollout::Fragment;
use tokio::runtime::Handle;
use tokio::sync::{OwnedSemaphorePermit, mpsc};
use tokio_util::sync::CancellationToken;
use tracing::{debug, error, info, warn};

use super::config::Preemption;
use super::round::Round;
use super::state::{Published, Shared};
use super::status::UpdateReport;
use crate::error::Error;
use crate::ppo::{BatchAssembler, Verdict};
use crate::runs::{Recorder, UpdateRecord};

/// A message to the update thread.
#[derive(Debug)]
pub enum Work {
    /// A fragment that passed admission, with its room in the queue.
    Fragment(Box<Fragment>, OwnedSemaphorePermit),
    /// An actor deregistered; its reward-scaling streams can go, and a preempting round owes
    /// it nothing any more.
    ActorLeft(u64),
    /// An upload stream ended: a preempting round may owe less than it did.
    StreamClosed,
    /// Finish: the service has stopped.
    Stop,
}

/// How the update thread decides when to update.
#[derive(Debug)]
pub enum Rounds {
    /// Whenever the batch is full.
    Asynchronous,
    /// Reproducible rounds: once every env slot has delivered this version's fragment.
    Reproducible(Round),
    /// Preempting rounds.
    Preempting(Preempting),
}

/// The round preempting mode is collecting: what closes it and what it holds so far.
#[derive(Debug)]
pub struct Preempting {
    rule: Preemption,
    /// Samples of the current version in the batch.
    fresh: u64,
    /// When the round's first fragment was taken in.
    opened: Option<Instant>,
}

impl Preempting {
    /// An empty round under `rule`.
    pub fn new(rule: Preemption) -> Self {
        Self {
            rule,
            fresh: 0,
            opened: None,
        }
    }

    /// When the open round must close; `None` while it holds nothing.
    fn deadline(&self) -> Option<Instant> {
        self.opened.map(|t| t + self.rule.deadline)
    }

    /// When the open round must be looked at again if no message comes first: its
    /// deadline, or earlier, when a joining actor that has sent nothing stops being owed
    /// (its grace is the deadline too). `None` while the round holds nothing.
    fn alarm(&self, shared: &Shared) -> Option<Alarm> {
        let deadline = self.deadline()?;
        let grace_end = shared
            .board()
            .next_grace_end(self.rule.deadline, Instant::now());
        Some(match grace_end {
            Some(at) if at < deadline => Alarm::GraceEnds(at),
            _ => Alarm::Deadline(deadline),
        })
    }

    /// Books a fragment taken into the batch.
    fn took(&mut self, steps: u64, lag: u64, now: Instant) {
        self.opened.get_or_insert(now);
        if lag == 0 {
            self.fresh += steps;
        }
    }

    /// Whether the round holds the rule's share of the `owed` env steps in fresh samples.
    fn enough(&self, owed: u64) -> bool {
        self.fresh as f64 >= f64::from(self.rule.share) * owed as f64
    }

    /// Opens the next round.
    fn reset(&mut self) {
        self.fresh = 0;
        self.opened = None;
    }

    /// Whether the round closes now, with `asm`'s batch: the batch is full, or it holds
    /// samples and the fresh ones are the rule's share of what the round is owed at this
    /// moment. A closing round is reset.
    fn closes(&mut self, asm: &BatchAssembler, shared: &Shared) -> bool {
        let owed = shared
            .board()
            .round_owed(self.rule.deadline, Instant::now());
        let close = asm.ready() || (asm.pending() > 0 && self.enough(owed));
        if close {
            self.reset();
        }
        close
    }
}

/// A time at which the update thread looks at an open preempting round without a message.
#[derive(Clone, Copy, Debug)]
enum Alarm {
    /// The round's deadline: it closes on what it holds.
    Deadline(Instant),
    /// A joining actor's grace ends: the round owes less and may close.
    GraceEnds(Instant),
}

impl Alarm {
    fn at(self) -> Instant {
        match self {
            Alarm::Deadline(at) | Alarm::GraceEnds(at) => at,
        }
    }
}

/// Starts the update thread. It runs until [`Work::Stop`] arrives or every sender is gone;
/// once `stop` is cancelled it discards queued fragments instead of training on them. A
/// failed update cancels `stop` (so the server shuts down) and is the thread's result. Call it
/// inside the server's runtime: preempting rounds time their deadline on it.
pub fn spawn(
    assembler: BatchAssembler,
    rounds: Rounds,
    shared: Arc<Shared>,
    rx: mpsc::Receiver<Work>,
    stop: CancellationToken,
    mut recorder: Option<Recorder>,
) -> std::io::Result<JoinHandle<Result<(), Error>>> {
    let rt = Handle::current();
    std::thread::Builder::new()
        .name("stride-update".into())
        .spawn(move || {
            let result = run(
                assembler,
                rounds,
                &shared,
                rx,
                &stop,
                &rt,
                recorder.as_mut(),
            );
            if let Err(e) = &result {
                error!("update thread failed, stopping the learner: {e}");
                stop.cancel();
            }
            result
        })
}

/// The next message, or `Err(())` once `alarm` has passed.
fn next_work(
    rx: &mut mpsc::Receiver<Work>,
    alarm: Option<Instant>,
    rt: &Handle,
) -> Result<Option<Work>, ()> {
    match alarm {
        None => Ok(rx.blocking_recv()),
        // The timer is made inside the runtime, whose time driver runs it.
        Some(at) => rt
            .block_on(async { tokio::time::timeout_at(at.into(), rx.recv()).await })
            .map_err(|_elapsed| ()),
    }
}

fn run(
    mut asm: BatchAssembler,
    mut rounds: Rounds,
    shared: &Shared,
    mut rx: mpsc::Receiver<Work>,
    stop: &CancellationToken,
    rt: &Handle,
    mut recorder: Option<&mut Recorder>,
) -> Result<(), Error> {
    loop {
        let alarm = match &rounds {
            Rounds::Preempting(p) => p.alarm(shared),
            _ => None,
        };
        let Ok(work) = next_work(&mut rx, alarm.map(Alarm::at), rt) else {
            if let Some(Alarm::GraceEnds(_)) = alarm {
                close_if_owed_less(&mut asm, &mut rounds, shared, stop, recorder.as_deref_mut())?;
                continue;
            }
            // The deadline passed: the round closes on what it holds.
            if let Rounds::Preempting(p) = &mut rounds {
                debug!(fresh = p.fresh, "a round closed at its deadline");
                p.reset();
            }
            if !stop.is_cancelled() && asm.pending() > 0 {
                update_and_publish(&mut asm, shared, recorder.as_deref_mut())?;
            }
            note_finished(&asm, shared);
            continue;
        };
        let Some(work) = work else { break };
        // The permit frees the fragment's room in the queue at the end of this iteration.
        let (f, _room) = match work {
            Work::Stop => break,
            Work::ActorLeft(id) => {
                asm.forget_actor(id);
                close_if_owed_less(&mut asm, &mut rounds, shared, stop, recorder.as_deref_mut())?;
                continue;
            }
            Work::StreamClosed => {
                close_if_owed_less(&mut asm, &mut rounds, shared, stop, recorder.as_deref_mut())?;
                continue;
            }
            Work::Fragment(f, room) => (f, room),
        };
        if stop.is_cancelled() || asm.finished() {
            continue;
        }
        if let Rounds::Reproducible(round) = &mut rounds {
            play_round(&mut asm, round, &f, shared, stop, recorder.as_deref_mut())?;
            continue;
        }
        match asm.add(&f) {
            Ok(Verdict::Accepted { steps, frames, lag }) => {
                let now = Instant::now();
                if let Rounds::Preempting(p) = &mut rounds {
                    p.took(steps, lag, now);
                }
                shared
                    .board()
                    .record_accepted(f.actor_id, frames, lag, &f.episodes, now);
                if let Some(r) = recorder.as_deref_mut() {
                    r.episodes(asm.env_steps(), asm.version(), f.actor_id, &f.episodes);
                }
            }
            Ok(Verdict::Stale { lag }) => shared.board().record_stale(f.actor_id, lag),
            Ok(Verdict::Diverged { lag, kl }) => {
                debug!(
                    actor = f.actor_id,
                    lag, kl, "dropped a fragment past the KL bound"
                );
                shared.board().record_diverged(f.actor_id, lag);
            }
            // Admission validated the fragment, so this is a bug, not bad input: skip the
            // fragment rather than stop training.
            Err(e) => {
                error!(
                    actor = f.actor_id,
                    sequence = f.sequence,
                    "fragment skipped: {e}"
                );
                continue;
            }
        }
        let close = match &mut rounds {
            Rounds::Preempting(p) => p.closes(&asm, shared),
            _ => asm.ready(),
        };
        if close {
            update_and_publish(&mut asm, shared, recorder.as_deref_mut())?;
        }
        note_finished(&asm, shared);
    }
    Ok(())
}

/// Preempting rounds, after an actor left, a stream ended or a joining actor's grace ended:
/// closes the round if what it holds is now enough, rather than waiting for the next
/// fragment or the deadline.
fn close_if_owed_less(
    asm: &mut BatchAssembler,
    rounds: &mut Rounds,
    shared: &Shared,
    stop: &CancellationToken,
    recorder: Option<&mut Recorder>,
) -> Result<(), Error> {
    let Rounds::Preempting(p) = rounds else {
        return Ok(());
    };
    if stop.is_cancelled() || asm.finished() || !p.closes(asm, shared) {
        return Ok(());
    }
    debug!("a round closed when what it was owed shrank");
    update_and_publish(asm, shared, recorder)?;
    note_finished(asm, shared);
    Ok(())
}

/// Reproducible mode: files `f` in the round; once the round is complete, trains on it in
/// slot order and publishes the next version.
fn play_round(
    asm: &mut BatchAssembler,
    round: &mut Round,
    f: &Fragment,
    shared: &Shared,
    stop: &CancellationToken,
    mut recorder: Option<&mut Recorder>,
) -> Result<(), Error> {
    let version = asm.version();
    debug_assert_eq!(round.version(), version, "one round per version");
    if f.policy_version != version {
        // Admission lets lag up to max_policy_lag through, but a round trains only on the
        // version it was opened for.
        shared
            .board()
            .record_stale(f.actor_id, version.saturating_sub(f.policy_version));
        return Ok(());
    }
    if let Err(e) = round.insert(f) {
        warn!(
            actor = f.actor_id,
            sequence = f.sequence,
            "fragment left out of the round: {e}"
        );
        return Ok(());
    }
    let Some((merged, contributions)) = round.take() else {
        return Ok(());
    };
    match asm.add(&merged)? {
        Verdict::Accepted { .. } => {
            let now = Instant::now();
            let mut board = shared.board();
            for c in &contributions {
                board.record_accepted(c.actor_id, c.steps, 0, &c.episodes, now);
                if let Some(r) = recorder.as_deref_mut() {
                    r.episodes(asm.env_steps(), version, c.actor_id, &c.episodes);
                }
            }
        }
        // Cannot happen (the round is of the current version), but never train on it.
        Verdict::Stale { lag } | Verdict::Diverged { lag, .. } => {
            warn!(lag, "a round went stale")
        }
    }
    if asm.ready() && !stop.is_cancelled() {
        update_and_publish(asm, shared, recorder)?;
    }
    note_finished(asm, shared);
    Ok(())
}

/// Runs a PPO update on the full batch and publishes the new version: the books, the
/// run directory, the weights broadcast.
fn update_and_publish(
    asm: &mut BatchAssembler,
    shared: &Shared,
    recorder: Option<&mut Recorder>,
) -> Result<(), Error> {
    let started = Instant::now();
    let stats = asm.update()?;
    let seconds = started.elapsed().as_secs_f64();
    if stats.skipped_steps > 0 {
        warn!(
            skipped = stats.skipped_steps,
            "minibatches with a gradient that is not finite took no step \
             (log-probs that do not belong to their actions?)"
        );
    }
    let bundle = asm.bundle();
    let bytes = Arc::new(bundle.to_bytes());
    let version = bundle.version;
    // The books move first, so an actor that receives the new weights is never told its
    // fragments come from the future.
    let (books, sps, recent, actors) = {
        let mut board = shared.board();
        let now = Instant::now();
        board.record_update(version, UpdateReport { stats, seconds }, now);
        let status = board.snapshot(now);
        let recent = status
            .episodes
            .filter(|e| e.count > 0)
            .map(|e| (e.mean_return, e.mean_length));
        let actors = status.actors.iter().filter(|a| a.connected).count();
        (board.books(), status.steps_per_second, recent, actors)
    };
    // The checkpoint is written before the broadcast, so once actors see the last version
    // (and the run reports finished) the run directory holds it. A failed write is logged,
    // not fatal: training goes on and the next update tries again.
    if let Some(r) = recorder {
        let record = UpdateRecord {
            state: asm.state(),
            books,
            stats,
            sps,
            recent,
            actors,
        };
        if let Err(e) = r.update(record) {
            error!("cannot write the checkpoint: {e}");
        }
    }
    shared.weights.send_replace(Published {
        version,
        bytes: Arc::clone(&bytes),
        variation: asm.variation(),
    });
    info!(
        version,
        env_steps = asm.env_steps(),
        seconds,
        policy_loss = stats.policy_loss,
        value_loss = stats.value_loss,
        approx_kl = stats.approx_kl,
        difficulty = asm.variation().difficulty,
        stale_share = stats.stale_share,
        behaviour_kl = stats.behaviour_kl,
        "published weights"
    );
    Ok(())
}

fn note_finished(asm: &BatchAssembler, shared: &Shared) {
    if asm.finished() && !shared.board().finished() {
        shared.board().set_finished();
        info!(
            env_steps = asm.env_steps(),
            "step budget reached; training finished"
        );
    }
}
