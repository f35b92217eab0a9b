//! The PPO update: epochs of shuffled minibatch gradient steps on one batch, with global
//! gradient-norm clipping, Adam, optional annealing and an optional target-KL early stop.

use rand::seq::SliceRandom;
use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex};
use stride_common::config::PpoConfig;
use stride_common::policy::backend::{scale_inplace, sum_squares};

use stride_common::policy::{
    ActorCritic, Adam, AdamSchedule, AdamStep, Mlp, PolicyRng, rng_from_seed,
};

use super::batch::Batch;
use super::loss::{
    ActorScratch, CriticScratch, LossCoefs, LossScratch, MinibatchStats, actor_loss_and_grad,
    critic_loss_and_grad,
};
use crate::error::Error;

/// Adam's β₁ and β₂ (PyTorch's defaults, which SB3's PPO uses).
const ADAM_BETAS: (f32, f32) = (0.9, 0.999);

/// What one update did, with the conventional names (`losses/*` in TensorBoard terms).
/// Loss terms are means over the minibatches processed.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Clipped surrogate loss.
    pub policy_loss: f32,
    /// Value loss.
    pub value_loss: f32,
    /// Mean policy entropy.
    pub entropy: f32,
    /// Approximate KL between the rollout policy and the updated one.
    pub approx_kl: f32,
    /// Fraction of samples whose probability ratio was clipped.
    pub clipfrac: f32,
    /// `1 − Var(returns − values) / Var(returns)` of the rollout's value predictions (NaN when
    /// the returns have no variance).
    pub explained_variance: f32,
    /// Learning rate used (after annealing).
    pub learning_rate: f32,
    /// Clip range used (after annealing).
    pub clip_range: f32,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f32,
    /// Gradient steps taken.
    pub gradient_steps: u32,
    /// Epochs started.
    pub epochs: u32,
    /// Whether the target-KL rule stopped the epoch loop.
    pub early_stopped: bool,
    /// Share of the batch's samples acted by an older policy than the one updated.
    pub stale_share: f32,
    /// Mean estimated KL(μ ‖ π_prox) of those samples' behaviour policies from the updated
    /// one (0 without any).
    pub behaviour_kl: f32,
    /// Minibatches whose gradient was not finite (an infinite importance ratio, say, from
    /// log-probs that do not belong to the actions), so no step was taken on them.
    pub skipped_steps: u32,
}

/// The learner's optimisation state: the policy, Adam's moments, the shuffling RNG and
/// scratch buffers. [`PpoLearner::update`] is the one entry point the learner service, the
/// serial trainer and the tests share.
#[derive(Clone, Debug)]
pub struct PpoLearner {
    policy: ActorCritic,
    adam: Adam,
    cfg: PpoConfig,
    rng: PolicyRng,
    scratch: LossScratch,
    grads: Vec<f32>,
    indices: Vec<usize>,
    updates: u64,
    threads: usize,
}

/// What a checkpoint keeps of a [`PpoLearner`] besides the policy, so that a resumed run
/// updates exactly as the uninterrupted one would have.
#[derive(Clone, Debug, PartialEq)]
pub struct OptimizerState {
    /// Adam steps taken (its bias correction depends on it).
    pub adam_steps: u64,
    /// Adam's first moments, one per parameter.
    pub adam_m: Vec<f32>,
    /// Adam's second moments, one per parameter.
    pub adam_v: Vec<f32>,
    /// The minibatch-shuffling generator.
    pub rng: PolicyRng,
    /// Updates done.
    pub updates: u64,
}

impl PpoLearner {
    /// A learner for `policy`; `seed` fixes the minibatch order, so the same seed, policy and
    /// batches give bit-identical updates.
    pub fn new(policy: ActorCritic, cfg: PpoConfig, seed: u64) -> Result<Self, Error> {
        // The minibatch-versus-rollout check needs the rollout size; the update itself copes
        // with a batch smaller than a minibatch, so only the other rules apply here.
        cfg.validate(usize::MAX)?;
        let n = policy.num_params();
        Ok(Self {
            adam: Adam::new(n, ADAM_BETAS.0, ADAM_BETAS.1, cfg.adam_eps),
            policy,
            cfg,
            rng: rng_from_seed(seed, 0x5851),
            scratch: LossScratch::default(),
            grads: vec![0.0; n],
            indices: Vec::new(),
            updates: 0,
            threads: 1,
        })
    }

    /// A learner that continues from `state` (saved by [`optimizer_state`](Self::optimizer_state)
    /// together with `policy`).
    pub fn restore(
        policy: ActorCritic,
        cfg: PpoConfig,
        state: OptimizerState,
    ) -> Result<Self, Error> {
        cfg.validate(usize::MAX)?;
        let n = policy.num_params();
        if state.adam_m.len() != n {
            return Err(Error::StateMismatch(format!(
                "the optimiser state has {} moments, the policy {n} parameters",
                state.adam_m.len()
            )));
        }
        let adam = Adam::from_state(
            ADAM_BETAS.0,
            ADAM_BETAS.1,
            cfg.adam_eps,
            state.adam_steps,
            state.adam_m,
            state.adam_v,
        )?;
        Ok(Self {
            adam,
            policy,
            cfg,
            rng: state.rng,
            scratch: LossScratch::default(),
            grads: vec![0.0; n],
            indices: Vec::new(),
            updates: state.updates,
            threads: 1,
        })
    }

    /// The optimiser state a checkpoint needs to continue this learner.
    pub fn optimizer_state(&self) -> OptimizerState {
        let (m, v) = self.adam.moments();
        OptimizerState {
            adam_steps: self.adam.steps(),
            adam_m: m.to_vec(),
            adam_v: v.to_vec(),
            rng: self.rng.clone(),
            updates: self.updates,
        }
    }

    /// Runs updates on `threads` threads: 1 (the default) or 2, on which the actor and the
    /// critic are differentiated and stepped side by side (more than 2 use 2). The networks
    /// own disjoint parameters and every sum keeps its order, so the weights are the same
    /// bits whatever the count.
    pub fn set_threads(&mut self, threads: usize) {
        self.threads = threads.max(1);
    }

    /// The threads updates run on.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The current policy.
    pub fn policy(&self) -> &ActorCritic {
        &self.policy
    }

    /// The optimiser state.
    pub fn optimizer(&self) -> &Adam {
        &self.adam
    }

    /// The hyperparameters.
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }

    /// Updates done so far; the natural policy version number.
    pub fn num_updates(&self) -> u64 {
        self.updates
    }

    /// Runs one PPO update on `batch`. `progress_remaining` goes from 1 at the start of
    /// training to 0 at the end and scales the learning rate and clip range when annealing
    /// is on (ignored otherwise).
    pub fn update(&mut self, batch: &Batch, progress_remaining: f32) -> Result<UpdateStats, Error> {
        batch.validate()?;
        let spec = self.policy.spec();
        if (batch.obs_dim, batch.act_dim) != (spec.obs_dim, spec.act_dim) {
            return Err(Error::BadBatch(format!(
                "batch is {}x{}, the policy {}x{}",
                batch.obs_dim, batch.act_dim, spec.obs_dim, spec.act_dim
            )));
        }
        if batch.is_empty() {
            return Err(Error::BadBatch("no samples".into()));
        }
        let frac = progress_remaining.clamp(0.0, 1.0);
        let lr = self.cfg.learning_rate * if self.cfg.anneal_lr { frac } else { 1.0 };
        let clip_range = self.cfg.clip_range
            * if self.cfg.anneal_clip_range {
                frac
            } else {
                1.0
            };
        let coefs = LossCoefs {
            clip_range,
            clip_range_vf: self.cfg.clip_range_vf,
            ent_coef: self.cfg.ent_coef,
            vf_coef: self.cfg.vf_coef,
            normalize_advantage: self.cfg.normalize_advantage,
        };
        let mb = self.cfg.minibatch_size.min(batch.len());
        self.indices.clear();
        self.indices.extend(0..batch.len());
        let plan = Plan {
            batch,
            coefs,
            minibatch: mb,
            epochs: self.cfg.n_epochs,
            target_kl: self.cfg.target_kl,
            max_grad_norm: f64::from(self.cfg.max_grad_norm),
            adam: self.adam.schedule(lr),
        };
        let [(actor_net, _), (critic_net, critic_range)] = self.policy.parts();
        let log_std = self.policy.log_std_range();
        let split = critic_range.start;
        let (pa, pc) = self.policy.params_mut().split_at_mut(split);
        let (ga, gc) = self.grads.split_at_mut(split);
        let (m, v) = self.adam.moments_mut();
        let (ma, mc) = m.split_at_mut(split);
        let (va, vc) = v.split_at_mut(split);
        let actor = Side {
            net: actor_net,
            params: pa,
            grads: ga,
            m: ma,
            v: va,
        };
        let critic = Side {
            net: critic_net,
            params: pc,
            grads: gc,
            m: mc,
            v: vc,
        };
        let scratch = &mut self.scratch;
        let report = if self.threads >= 2 {
            let mut critic_indices = self.indices.clone();
            let mut critic_rng = self.rng.clone();
            let exchange = Exchange::default();
            let (indices, rng) = (&mut self.indices, &mut self.rng);
            std::thread::scope(|scope| {
                let critic_scratch = &mut scratch.critic;
                let exchange = &exchange;
                let plan = &plan;
                let worker = scope.spawn(move || {
                    let mut critic = critic;
                    let mut link = Link::new(exchange, 1);
                    run_side(
                        &mut HalfOf::Critic(critic_scratch),
                        &mut critic,
                        &mut critic_indices,
                        &mut critic_rng,
                        plan,
                        &mut link,
                    )
                });
                let mut actor = actor;
                let mut link = Link::new(exchange, 0);
                let a = run_side(
                    &mut HalfOf::Actor(&mut scratch.actor, log_std),
                    &mut actor,
                    indices,
                    rng,
                    plan,
                    &mut link,
                );
                let c = match worker.join() {
                    Ok(c) => c,
                    Err(panic) => std::panic::resume_unwind(panic),
                };
                // The actor's side counts the steps; the critic's holds the value loss.
                let (mut a, c) = (a?, c?);
                a.stats.value_loss = c.stats.value_loss;
                Ok::<_, Error>(a)
            })
        } else {
            let (mut actor, mut critic) = (actor, critic);
            run_both(
                &mut scratch.actor,
                log_std,
                &mut actor,
                &mut scratch.critic,
                &mut critic,
                &mut self.indices,
                &mut self.rng,
                &plan,
            )
        };
        let r = report?;
        self.adam.advance(u64::from(r.steps));
        let (sum, n_mb, steps, norm_sum, epochs, early_stopped, skipped) = (
            r.stats,
            r.minibatches,
            r.steps,
            r.norm_sum,
            r.epochs,
            r.early_stopped,
            r.skipped,
        );
        self.updates += 1;
        let k = n_mb.max(1) as f32;
        Ok(UpdateStats {
            policy_loss: sum.policy_loss / k,
            value_loss: sum.value_loss / k,
            entropy: sum.entropy / k,
            approx_kl: sum.approx_kl / k,
            clipfrac: sum.clipfrac / k,
            explained_variance: explained_variance(&batch.values, &batch.returns),
            learning_rate: lr,
            clip_range,
            grad_norm: (norm_sum / f64::from(steps.max(1))) as f32,
            gradient_steps: steps,
            epochs,
            early_stopped,
            // The assembler knows which samples are stale.
            stale_share: 0.0,
            behaviour_kl: 0.0,
            skipped_steps: skipped,
        })
    }
}

/// What both halves of an update share.
struct Plan<'a> {
    batch: &'a Batch,
    coefs: LossCoefs,
    minibatch: usize,
    epochs: usize,
    target_kl: Option<f32>,
    max_grad_norm: f64,
    adam: AdamSchedule,
}

/// One network's share of the policy during an update: its parameters, gradient and Adam
/// moments, all slices of the same range.
struct Side<'a> {
    net: Mlp,
    params: &'a mut [f32],
    grads: &'a mut [f32],
    m: &'a mut [f32],
    v: &'a mut [f32],
}

impl Side<'_> {
    /// Clips (by the shared scale) and steps this side's parameters.
    fn step(&mut self, scale: Option<f32>, adam: &AdamStep) {
        if let Some(s) = scale {
            scale_inplace(self.grads, s);
        }
        adam.apply(self.params, self.grads, self.m, self.v);
    }
}

/// Which half of the loss a side computes, with its buffers.
enum HalfOf<'a> {
    Actor(&'a mut ActorScratch, Range<usize>),
    Critic(&'a mut CriticScratch),
}

/// A side's report: its loss terms summed over minibatches, and the step counts.
#[derive(Default)]
struct SideReport {
    stats: MinibatchStats,
    minibatches: u32,
    steps: u32,
    /// Minibatches without a step, their gradient not being finite.
    skipped: u32,
    norm_sum: f64,
    epochs: u32,
    early_stopped: bool,
}

impl HalfOf<'_> {
    /// The side's half of the loss on `idx`, into its gradient; returns the gradient's sum
    /// of squares and the terms (the critic's in `value_loss`).
    fn compute(
        &mut self,
        side: &mut Side<'_>,
        plan: &Plan<'_>,
        idx: &[usize],
    ) -> Result<(f64, MinibatchStats), Error> {
        let mut terms = MinibatchStats::default();
        match self {
            HalfOf::Actor(scratch, log_std) => {
                let a = actor_loss_and_grad(
                    &side.net,
                    side.params,
                    log_std.clone(),
                    plan.batch,
                    idx,
                    &plan.coefs,
                    scratch,
                    side.grads,
                )?;
                terms.policy_loss = a.policy_loss;
                terms.entropy = a.entropy;
                terms.approx_kl = a.approx_kl;
                terms.clipfrac = a.clipfrac;
            }
            HalfOf::Critic(scratch) => {
                terms.value_loss = critic_loss_and_grad(
                    &side.net,
                    side.params,
                    plan.batch,
                    idx,
                    &plan.coefs,
                    scratch,
                    side.grads,
                )?;
            }
        }
        Ok((sum_squares(side.grads), terms))
    }
}

impl SideReport {
    fn add(&mut self, t: &MinibatchStats) {
        self.stats.policy_loss += t.policy_loss;
        self.stats.entropy += t.entropy;
        self.stats.approx_kl += t.approx_kl;
        self.stats.clipfrac += t.clipfrac;
        self.stats.value_loss += t.value_loss;
        self.minibatches += 1;
    }
}

/// Whether a minibatch's KL stops the update (before its step).
fn kl_stops(plan: &Plan<'_>, approx_kl: f32) -> bool {
    plan.target_kl
        .is_some_and(|target| approx_kl > 1.5 * target)
}

/// The gradient clipping of one minibatch from the two sides' sums of squares (the actor's
/// first, always in that order): the global norm and, above the limit, the scale.
fn clip(plan: &Plan<'_>, actor_ss: f64, critic_ss: f64) -> (f64, Option<f32>) {
    let norm = (actor_ss + critic_ss).sqrt();
    let scale = (norm > plan.max_grad_norm).then(|| (plan.max_grad_norm / (norm + 1e-6)) as f32);
    (norm, scale)
}

/// The epochs of an update: shuffles `indices` with `rng` before each epoch and hands each
/// minibatch to `minibatch`, which says whether the KL rule stops the update there.
fn for_each_minibatch(
    plan: &Plan<'_>,
    indices: &mut [usize],
    rng: &mut PolicyRng,
    report: &mut SideReport,
    mut minibatch: impl FnMut(&[usize], &mut SideReport) -> Result<bool, Error>,
) -> Result<(), Error> {
    for _ in 0..plan.epochs {
        report.epochs += 1;
        indices.shuffle(rng);
        for idx in indices.chunks(plan.minibatch) {
            if minibatch(idx, report)? {
                report.early_stopped = true;
                return Ok(());
            }
        }
    }
    Ok(())
}

/// The update on one thread: each minibatch's actor half, then its critic half, then the
/// clipped step of both.
#[allow(clippy::too_many_arguments)]
fn run_both(
    actor_scratch: &mut ActorScratch,
    log_std: Range<usize>,
    actor: &mut Side<'_>,
    critic_scratch: &mut CriticScratch,
    critic: &mut Side<'_>,
    indices: &mut [usize],
    rng: &mut PolicyRng,
    plan: &Plan<'_>,
) -> Result<SideReport, Error> {
    let mut actor_half = HalfOf::Actor(actor_scratch, log_std);
    let mut critic_half = HalfOf::Critic(critic_scratch);
    let mut report = SideReport::default();
    for_each_minibatch(plan, indices, rng, &mut report, |idx, report| {
        let (ss_a, a) = actor_half.compute(actor, plan, idx)?;
        let (ss_c, c) = critic_half.compute(critic, plan, idx)?;
        report.add(&MinibatchStats {
            value_loss: c.value_loss,
            ..a
        });
        if kl_stops(plan, a.approx_kl) {
            return Ok(true);
        }
        let (norm, scale) = clip(plan, ss_a, ss_c);
        if !norm.is_finite() {
            report.skipped += 1;
            return Ok(false);
        }
        report.norm_sum += norm;
        report.steps += 1;
        let adam = plan.adam.step(u64::from(report.steps));
        actor.step(scale, &adam);
        critic.step(scale, &adam);
        Ok(false)
    })?;
    Ok(report)
}

/// The update of one side on its own thread, in step with the other side through `link`:
/// per minibatch the two exchange their gradients' sums of squares (and the actor's KL
/// verdict), then each clips and steps its own parameters. Both sides shuffle identical
/// copies of the indices with identical copies of the generator.
fn run_side(
    half: &mut HalfOf<'_>,
    side: &mut Side<'_>,
    indices: &mut [usize],
    rng: &mut PolicyRng,
    plan: &Plan<'_>,
    link: &mut Link<'_>,
) -> Result<SideReport, Error> {
    let is_actor = matches!(half, HalfOf::Actor(..));
    let mut report = SideReport::default();
    let mut round = 0u64;
    let result = for_each_minibatch(plan, indices, rng, &mut report, |idx, report| {
        let (ss, terms) = half.compute(side, plan, idx)?;
        let stop = is_actor && kl_stops(plan, terms.approx_kl);
        let (other_ss, other_stop) = link.swap(round, ss, stop)?;
        round += 1;
        report.add(&terms);
        if stop || other_stop {
            return Ok(true);
        }
        let (norm, scale) = if is_actor {
            clip(plan, ss, other_ss)
        } else {
            clip(plan, other_ss, ss)
        };
        // Both sides see the same sums, so both skip the same minibatches.
        if !norm.is_finite() {
            report.skipped += 1;
            return Ok(false);
        }
        report.norm_sum += norm;
        report.steps += 1;
        side.step(scale, &plan.adam.step(u64::from(report.steps)));
        Ok(false)
    });
    match result {
        Ok(()) => {
            link.finish();
            Ok(report)
        }
        Err(e) => {
            // Now, not when the link is dropped: the actor's side joins the critic's thread
            // while its link is still alive.
            link.fail();
            Err(e)
        }
    }
}

/// Where the two sides of a threaded update meet once per minibatch. Each side writes its
/// value for round `r` into slot `r % 2` and then announces `r + 1`; a side can only come
/// back to a slot after the other has announced the round in between, that is after it has
/// read the slot, so two slots suffice. A side that has waited [`SPINS`] spins for the
/// other sleeps on the condition variable instead of spinning on (which on oversubscribed
/// cores would keep the very thread it waits for off its core); the announcing side wakes it.
#[derive(Default)]
struct Exchange {
    announced: [AtomicU64; 2],
    sums: [[AtomicU64; 2]; 2],
    stop: [AtomicBool; 2],
    failed: AtomicBool,
    /// Whether each side is asleep, or about to be.
    sleeping: [AtomicBool; 2],
    lock: Mutex<()>,
    wake: Condvar,
}

/// Spins before a waiting side sleeps: about as long as the two sides' usual mismatch in a
/// minibatch, so that on idle cores they rarely sleep.
const SPINS: u32 = 2048;

impl Exchange {
    /// Whether the other side of `me` has announced a round after `round`, or failed.
    fn ready(&self, me: usize, round: u64) -> bool {
        self.announced[1 - me].load(Ordering::SeqCst) > round || self.failed.load(Ordering::SeqCst)
    }

    /// Wakes side `side` if it sleeps.
    fn wake(&self, side: usize) {
        if self.sleeping[side].load(Ordering::SeqCst) {
            // Taking the lock orders this wake-up after the sleeper's last check.
            let _held = self.lock.lock().unwrap_or_else(|p| p.into_inner());
            self.wake.notify_all();
        }
    }
}

/// One side's end of the [`Exchange`]. Dropped without [`Link::finish`] (an error or a
/// panic on its side), it marks the exchange failed, so that the other side does not wait
/// for it forever.
struct Link<'a> {
    exchange: &'a Exchange,
    me: usize,
    finished: bool,
}

impl<'a> Link<'a> {
    fn new(exchange: &'a Exchange, me: usize) -> Self {
        Self {
            exchange,
            me,
            finished: false,
        }
    }

    /// Gives this side's sum of squares (and, from the actor, its KL verdict) for `round`
    /// and waits for the other side's.
    fn swap(&mut self, round: u64, sum: f64, stop: bool) -> Result<(f64, bool), Error> {
        let ex = self.exchange;
        let slot = (round % 2) as usize;
        ex.sums[self.me][slot].store(sum.to_bits(), Ordering::Relaxed);
        if self.me == 0 {
            ex.stop[slot].store(stop, Ordering::Relaxed);
        }
        ex.announced[self.me].store(round + 1, Ordering::SeqCst);
        let other = 1 - self.me;
        ex.wake(other);
        let mut spins = 0u32;
        while !ex.ready(self.me, round) {
            if spins < SPINS {
                std::hint::spin_loop();
                spins += 1;
                continue;
            }
            let mut held = ex.lock.lock().unwrap_or_else(|p| p.into_inner());
            ex.sleeping[self.me].store(true, Ordering::SeqCst);
            while !ex.ready(self.me, round) {
                // The timeout only bounds the cost of a wake-up this logic failed to send.
                held = ex
                    .wake
                    .wait_timeout(held, std::time::Duration::from_millis(5))
                    .unwrap_or_else(|p| p.into_inner())
                    .0;
            }
            ex.sleeping[self.me].store(false, Ordering::SeqCst);
        }
        if ex.failed.load(Ordering::SeqCst) && ex.announced[other].load(Ordering::SeqCst) <= round {
            return Err(Error::BadBatch(
                "the other half of the update failed".into(),
            ));
        }
        Ok((
            f64::from_bits(ex.sums[other][slot].load(Ordering::Relaxed)),
            ex.stop[slot].load(Ordering::Relaxed),
        ))
    }

    fn finish(&mut self) {
        self.finished = true;
    }

    /// Tells the other side that this one stopped with an error.
    fn fail(&mut self) {
        self.exchange.failed.store(true, Ordering::SeqCst);
        self.exchange.wake(1 - self.me);
    }
}

impl Drop for Link<'_> {
    fn drop(&mut self) {
        if !self.finished {
            self.fail();
        }
    }
}

/// `1 − Var(y − ŷ) / Var(y)`; NaN when `y` is constant.
pub fn explained_variance(pred: &[f32], target: &[f32]) -> f32 {
    let n = target.len().min(pred.len());
    if n == 0 {
        return f32::NAN;
    }
    let var = |it: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = it.collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64
    };
    let vy = var(&mut target[..n].iter().map(|&y| f64::from(y)));
    if vy == 0.0 {
        return f32::NAN;
    }
    let vr = var(&mut target[..n]
        .iter()
        .zip(&pred[..n])
        .map(|(&y, &p)| f64::from(y) - f64::from(p)));
    (1.0 - vr / vy) as f32
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::policy::rng::fill_standard_normal;
    use stride_common::policy::{PolicyCache, PolicySpec, gaussian};

    /// A synthetic batch whose log-probs and values come from `net` itself (as a real
    /// rollout's would), with advantages that favour actions above the mean.
    fn batch(net: &ActorCritic, n: usize, seed: u64) -> Batch {
        let spec = net.spec();
        let mut rng = rng_from_seed(seed, 1);
        let mut b = Batch::new(spec.obs_dim, spec.act_dim);
        b.obs = vec![0.0; n * spec.obs_dim];
        fill_standard_normal(&mut rng, &mut b.obs);
        let mut cache = PolicyCache::default();
        net.forward(&b.obs, &mut cache).expect("shapes");
        b.actions = vec![0.0; n * spec.act_dim];
        gaussian::sample(cache.means(), net.log_std(), &mut rng, &mut b.actions);
        b.log_probs = vec![0.0; n];
        gaussian::log_probs(cache.means(), net.log_std(), &b.actions, &mut b.log_probs);
        b.weights = vec![1.0; n];
        b.values = cache.values().to_vec();
        b.advantages = (0..n)
            .map(|i| b.actions[i * spec.act_dim] - cache.means()[i * spec.act_dim])
            .collect();
        b.returns = b
            .values
            .iter()
            .zip(&b.advantages)
            .map(|(v, a)| v + a)
            .collect();
        b
    }

    fn cfg() -> PpoConfig {
        PpoConfig {
            n_epochs: 4,
            minibatch_size: 32,
            ..PpoConfig::default()
        }
    }

    #[test]
    fn update_is_deterministic_given_the_seed() {
        let net = ActorCritic::new(PolicySpec::new(6, 2, vec![16, 16]), 3).expect("spec");
        let b = batch(&net, 200, 5);
        let run = |seed| {
            let mut l = PpoLearner::new(net.clone(), cfg(), seed).expect("config");
            let s = l.update(&b, 1.0).expect("update");
            (l.policy().params().to_vec(), s)
        };
        let (p1, s1) = run(7);
        let (p2, s2) = run(7);
        let (p3, _) = run(8);
        assert_eq!(p1, p2, "same seed, same parameters bit for bit");
        assert_eq!(s1, s2);
        assert_ne!(p1, p3, "the seed drives minibatch order");
        // 200 samples in minibatches of 32 is 7 steps (the last partial) per epoch.
        assert_eq!((s1.gradient_steps, s1.epochs), (28, 4));
    }

    /// Two threads (actor and critic side by side) update to the bits one thread gives:
    /// weights, Adam's moments and step count, the generator and every statistic, also when
    /// gradients are clipped, values clipped, or the KL rule stops the epochs part-way.
    #[test]
    fn two_threads_update_to_the_same_bits_as_one() {
        let net = ActorCritic::new(PolicySpec::new(6, 2, vec![16, 16]), 3).expect("spec");
        let b = batch(&net, 300, 4);
        let configs = [
            cfg(),
            PpoConfig {
                max_grad_norm: 0.05,
                clip_range_vf: Some(0.1),
                ..cfg()
            },
            PpoConfig {
                learning_rate: 1e-2,
                target_kl: Some(1e-3),
                ..cfg()
            },
        ];
        for (k, c) in configs.into_iter().enumerate() {
            let run = |threads| {
                let mut l = PpoLearner::new(net.clone(), c.clone(), 9).expect("config");
                l.set_threads(threads);
                let stats: Vec<UpdateStats> =
                    (0..3).map(|_| l.update(&b, 0.5).expect("update")).collect();
                (l.policy().params().to_vec(), l.optimizer_state(), stats)
            };
            let (one, two) = (run(1), run(2));
            let bits = |p: &[f32]| p.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&one.0), bits(&two.0), "config {k}: weights");
            assert_eq!(one.1, two.1, "config {k}: optimiser state");
            assert_eq!(one.2, two.2, "config {k}: statistics");
            if k == 2 {
                assert!(one.2.iter().any(|s| s.early_stopped), "{:?}", one.2);
            }
            if k == 1 {
                assert!(one.2.iter().all(|s| s.grad_norm > 0.05), "clipping ran");
            }
        }
    }

    /// Log-probs that cannot belong to the actions (a broken or hostile actor's) give some
    /// minibatches an infinite ratio: those take no step, the others do, the weights stay
    /// finite, and one and two threads agree.
    #[test]
    fn minibatches_with_a_gradient_that_is_not_finite_take_no_step() {
        let net = ActorCritic::new(PolicySpec::new(6, 2, vec![16, 16]), 3).expect("spec");
        let mut b = batch(&net, 256, 4);
        // A bad action (negative advantage) with a ratio of exp(1e30): PPO's clip does not
        // bound the pessimistic side.
        b.log_probs[17] = -1e30;
        b.advantages[17] = -1.0;
        let c = PpoConfig {
            n_epochs: 1,
            minibatch_size: 64,
            normalize_advantage: false,
            ..cfg()
        };
        let run = |threads| {
            let mut l = PpoLearner::new(net.clone(), c.clone(), 9).expect("config");
            l.set_threads(threads);
            let s = l.update(&b, 1.0).expect("update");
            (l.policy().params().to_vec(), l.optimizer_state(), s)
        };
        let (one, two) = (run(1), run(2));
        assert_eq!((one.2.skipped_steps, one.2.gradient_steps), (1, 3));
        assert!(
            one.0.iter().all(|p| p.is_finite()),
            "the weights stay finite"
        );
        assert_ne!(one.0, net.params(), "the other minibatches stepped");
        assert_eq!(one.1.adam_steps, 3);
        assert_eq!(one.0, two.0);
        assert_eq!(one.1, two.1);
    }

    #[test]
    fn update_improves_the_surrogate_and_moves_the_mean_towards_good_actions() {
        let net = ActorCritic::new(PolicySpec::new(6, 2, vec![16, 16]), 3).expect("spec");
        let b = batch(&net, 256, 9);
        let mut l = PpoLearner::new(
            net.clone(),
            PpoConfig {
                learning_rate: 1e-3,
                ..cfg()
            },
            1,
        )
        .expect("config");
        let first = l.update(&b, 1.0).expect("update");
        let second = l.update(&b, 1.0).expect("update");
        // Stats of the second pass start from the improved policy: the surrogate is lower.
        assert!(
            second.policy_loss < first.policy_loss,
            "{} !< {}",
            second.policy_loss,
            first.policy_loss
        );
        assert!(first.grad_norm > 0.0);
        // Advantages reward a large first action component relative to the mean, so the
        // policy's probability of the rollout's well-rewarded actions rises.
        let mut cache = PolicyCache::default();
        l.policy().forward(&b.obs, &mut cache).expect("shapes");
        let mut lp = vec![0.0; b.len()];
        gaussian::log_probs(cache.means(), l.policy().log_std(), &b.actions, &mut lp);
        let gain: f32 = lp
            .iter()
            .zip(&b.log_probs)
            .zip(&b.advantages)
            .map(|((n, o), a)| (n - o) * a)
            .sum();
        assert!(gain > 0.0, "advantage-weighted log-prob change {gain}");
    }

    /// Log-density of one action row under `N(mean, diag(exp(log_std)²))`, written out in
    /// f64 independently of the policy code.
    fn ref_log_prob(mean: &[f32], log_std: &[f32], action: &[f32]) -> f64 {
        let half_ln_tau = 0.5 * (2.0 * std::f64::consts::PI).ln();
        mean.iter()
            .zip(log_std)
            .zip(action)
            .map(|((&m, &ls), &a)| {
                let (m, ls, a) = (f64::from(m), f64::from(ls), f64::from(a));
                let z = (a - m) / ls.exp();
                -0.5 * z * z - ls - half_ln_tau
            })
            .sum()
    }

    /// What `policy` (before its gradient step) makes of the rollout `b`, recomputed in f64:
    /// the documented estimator `mean((r − 1) − ln r)` with `r = π(a|s) / π_old(a|s)`, the
    /// share of samples with `|r − 1| > clip`, and how many samples lie so close to the clip
    /// boundary (within 1e-4) that f32 rounding may put them on either side.
    fn ref_kl_and_clipfrac(policy: &ActorCritic, b: &Batch, clip: f64) -> (f64, f64, usize) {
        let ad = b.act_dim;
        let mut cache = PolicyCache::default();
        policy.forward(&b.obs, &mut cache).expect("shapes");
        let (mut kl, mut clipped, mut borderline) = (0.0, 0usize, 0usize);
        for i in 0..b.len() {
            let rows = i * ad..(i + 1) * ad;
            let logp = ref_log_prob(
                &cache.means()[rows.clone()],
                policy.log_std(),
                &b.actions[rows],
            );
            let r = (logp - f64::from(b.log_probs[i])).exp();
            kl += (r - 1.0) - r.ln();
            let off = (r - 1.0).abs() - clip;
            clipped += usize::from(off > 0.0);
            borderline += usize::from(off.abs() < 1e-4);
        }
        let n = b.len() as f64;
        (kl / n, clipped as f64 / n, borderline)
    }

    /// The reported `approx_kl` and `clipfrac` are the documented estimator and the clip
    /// share of the policy being updated against the rollout's log-probs, recomputed here in
    /// f64: zero for the rollout policy itself, the recomputed values for a policy several
    /// epochs of updates away from it, and their batch means when the update spans several
    /// epochs of minibatches (with a learning rate too small to move the policy).
    #[test]
    fn approx_kl_and_clipfrac_match_an_independent_computation() {
        let net = ActorCritic::new(PolicySpec::new(6, 2, vec![16, 16]), 3).expect("spec");
        let b = batch(&net, 256, 11);
        let clip = 0.2;
        let check = |s: &UpdateStats, policy: &ActorCritic| {
            let (kl, clipfrac, borderline) = ref_kl_and_clipfrac(policy, &b, clip);
            assert!(
                (f64::from(s.approx_kl) - kl).abs() <= 1e-3 * kl + 1e-6,
                "approx_kl {} against {kl}",
                s.approx_kl
            );
            let n = b.len() as f64;
            assert!(
                (f64::from(s.clipfrac) - clipfrac).abs() * n <= borderline as f64 + 1e-3,
                "clipfrac {} against {clipfrac} ({borderline} borderline)",
                s.clipfrac
            );
            (kl, clipfrac)
        };
        let one_step = PpoConfig {
            n_epochs: 1,
            minibatch_size: 256,
            clip_range: clip as f32,
            ..cfg()
        };
        // The rollout policy itself: every ratio is 1 (up to f32 rounding of the log-probs).
        let mut l = PpoLearner::new(net.clone(), one_step.clone(), 1).expect("config");
        let s = l.update(&b, 1.0).expect("update");
        let (kl, clipfrac) = check(&s, &net);
        assert!(
            kl < 1e-10 && clipfrac == 0.0,
            "kl {kl}, clipfrac {clipfrac}"
        );
        // A policy moved away from the rollout's by four epochs of large steps.
        let mut trained = PpoLearner::new(
            net.clone(),
            PpoConfig {
                learning_rate: 3e-3,
                n_epochs: 4,
                ..cfg()
            },
            2,
        )
        .expect("config");
        trained.update(&b, 1.0).expect("update");
        let moved = trained.policy().clone();
        let mut l = PpoLearner::new(moved.clone(), one_step, 1).expect("config");
        let s = l.update(&b, 1.0).expect("update");
        let (kl, clipfrac) = check(&s, &moved);
        assert!(
            kl > 1e-3 && clipfrac > 0.05 && clipfrac < 0.95,
            "kl {kl}, clipfrac {clipfrac}"
        );
        // Eight minibatches over two epochs average to the batch's values.
        let mut l = PpoLearner::new(
            moved.clone(),
            PpoConfig {
                learning_rate: 1e-12,
                n_epochs: 2,
                minibatch_size: 64,
                clip_range: clip as f32,
                ..cfg()
            },
            1,
        )
        .expect("config");
        let s = l.update(&b, 1.0).expect("update");
        assert_eq!(s.gradient_steps, 8);
        check(&s, &moved);
    }

    #[test]
    fn target_kl_stops_early_and_annealing_scales_lr_and_clip() {
        let net = ActorCritic::new(PolicySpec::new(6, 2, vec![16, 16]), 3).expect("spec");
        let b = batch(&net, 256, 2);
        let c = PpoConfig {
            learning_rate: 1e-2,
            target_kl: Some(1e-4),
            ..cfg()
        };
        let mut l = PpoLearner::new(net.clone(), c, 1).expect("config");
        let s = l.update(&b, 1.0).expect("update");
        assert!(s.early_stopped && s.gradient_steps < 32, "{s:?}");
        let c = PpoConfig {
            anneal_lr: true,
            anneal_clip_range: true,
            ..cfg()
        };
        let mut l = PpoLearner::new(net, c, 1).expect("config");
        let s = l.update(&b, 0.25).expect("update");
        assert!((s.learning_rate - 0.25 * 3e-4).abs() < 1e-9 && (s.clip_range - 0.05).abs() < 1e-7);
        assert!(!s.early_stopped && s.gradient_steps == 32);
        assert!(l.update(&Batch::new(6, 2), 1.0).is_err());
        assert!(l.update(&Batch::new(5, 2), 1.0).is_err());
    }

    #[test]
    fn grad_norm_clipping_bounds_the_step() {
        let net = ActorCritic::new(PolicySpec::new(6, 2, vec![16, 16]), 3).expect("spec");
        let mut b = batch(&net, 64, 4);
        // Huge value errors make the raw gradient norm far exceed the clip.
        for r in b.returns.iter_mut() {
            *r += 1e3;
        }
        let c = PpoConfig {
            n_epochs: 1,
            minibatch_size: 64,
            max_grad_norm: 0.5,
            ..cfg()
        };
        let mut l = PpoLearner::new(net.clone(), c, 1).expect("config");
        let s = l.update(&b, 1.0).expect("update");
        assert!(s.grad_norm > 100.0, "raw norm {}", s.grad_norm);
        // After one step Adam's first moment is (1 − β₁) times the gradient it was given, so
        // its norm shows the gradient was clipped to max_grad_norm.
        let m_norm = sum_squares(l.optimizer().moments().0).sqrt();
        assert!(
            (m_norm - 0.1 * 0.5).abs() < 1e-4,
            "first-moment norm {m_norm}"
        );
        assert_ne!(l.policy().params(), net.params());
    }

    #[test]
    fn explained_variance_matches_definition() {
        assert!((explained_variance(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]) - 1.0).abs() < 1e-6);
        assert!(explained_variance(&[0.0; 3], &[1.0, 2.0, 3.0]).abs() < 1e-6);
        assert!(explained_variance(&[1.0; 3], &[2.0; 3]).is_nan());
    }
}

#[cfg(test)]
#[path = "sb3_reference_tests.rs"]
mod sb3_reference_tests;
