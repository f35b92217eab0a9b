//! Benchmark of PPO update throughput (prints figures; not a test).
//!
//! Runs `PpoLearner::update` on a synthetic BipedalWalker-shaped batch (24-wide observations,
//! 4-wide actions) with the `bipedal-walker.toml` preset's update settings (64-64 tanh nets,
//! minibatch 64, 10 epochs) on 1 or 2 threads, and reports samples × epochs per second and
//! the achieved FLOP rate of the layers' multiply-adds.
//!
//! `cargo run --release -p stride-learner --example bench_update [samples] [repeats] [threads]`
//! (defaults: 16384 samples, i.e. 16 envs × 1024 steps, 3 timed updates after a warm-up, 1
//! thread). With one thread on Linux it also reports the rate per second of the thread's own
//! CPU time, which a machine shared with other jobs does not dilute.

use std::time::Instant;

use stride_common::config::TrainConfig;
use stride_common::policy::rng::{fill_standard_normal, rng_from_seed};
use stride_common::policy::{ActorCritic, PolicyCache, gaussian};
use stride_learner::ppo::{Batch, PpoLearner};

const PRESET: &str = include_str!("../../deploy/configs/bipedal-walker.toml");
const OBS_DIM: usize = 24;
const ACT_DIM: usize = 4;

fn synthetic_batch(net: &ActorCritic, n: usize) -> Result<Batch, stride_common::Error> {
    let mut rng = rng_from_seed(1, 0);
    let mut b = Batch::new(OBS_DIM, ACT_DIM);
    b.obs = vec![0.0; n * OBS_DIM];
    fill_standard_normal(&mut rng, &mut b.obs);
    let mut cache = PolicyCache::default();
    net.forward(&b.obs, &mut cache)?;
    b.actions = vec![0.0; n * ACT_DIM];
    gaussian::sample(cache.means(), net.log_std(), &mut rng, &mut b.actions);
    b.log_probs = vec![0.0; n];
    gaussian::log_probs(cache.means(), net.log_std(), &b.actions, &mut b.log_probs);
    b.weights = vec![1.0; n];
    b.values = cache.values().to_vec();
    b.advantages = vec![0.0; n];
    fill_standard_normal(&mut rng, &mut b.advantages);
    b.returns = b
        .values
        .iter()
        .zip(&b.advantages)
        .map(|(v, a)| v + a)
        .collect();
    Ok(b)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let samples: usize = args
        .next()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(16_384);
    let repeats: usize = args
        .next()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(3)
        .max(1);
    let threads: usize = args
        .next()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(1)
        .max(1);
    let cfg = TrainConfig::from_toml_str(PRESET)?;
    let net = ActorCritic::new(cfg.policy_spec(OBS_DIM, ACT_DIM), cfg.seed)?;
    let batch = synthetic_batch(&net, samples)?;
    let epochs = cfg.ppo.n_epochs;
    let mb = cfg.ppo.minibatch_size;
    println!(
        "PPO update: {samples} samples, {epochs} epochs, minibatch {mb}, hidden {:?}, {} parameters, {threads} thread(s)",
        cfg.policy.hidden_sizes,
        net.num_params()
    );
    let mut learner = PpoLearner::new(net, cfg.ppo.clone(), cfg.seed)?;
    learner.set_threads(threads);
    learner.update(&batch, 1.0)?; // warm-up: page in buffers, settle clocks
    let mut rates = Vec::with_capacity(repeats);
    let mut cpu_rates = Vec::with_capacity(repeats);
    for i in 0..repeats {
        let cpu0 = thread_cpu_seconds();
        let t = Instant::now();
        let stats = learner.update(&batch, 1.0)?;
        let secs = t.elapsed().as_secs_f64();
        let cpu = thread_cpu_seconds().zip(cpu0).map(|(b, a)| b - a);
        let rate = (samples * epochs) as f64 / secs;
        let per_step = secs * 1e6 / f64::from(stats.gradient_steps);
        let on_cpu = match cpu {
            Some(c) if threads == 1 && c > 0.0 => {
                cpu_rates.push((samples * epochs) as f64 / c);
                format!(" ({c:.3} s on the CPU)")
            }
            _ => String::new(),
        };
        println!(
            "run {}: {secs:.3} s{on_cpu}, {rate:.0} samples x epochs / s, {per_step:.1} us per minibatch step",
            i + 1
        );
        rates.push(rate);
    }
    rates.sort_by(f64::total_cmp);
    let median = rates[rates.len() / 2];
    let flops = flops_per_sample(&cfg.policy.hidden_sizes);
    println!(
        "median: {median:.0} samples x epochs / s ({:.1} us per minibatch of {mb}); \
         a {} x {} rollout (bipedal-walker.toml) would take {:.1} s per update; \
         {:.1} GFLOP/s ({flops} flops per sample)",
        1e6 * mb as f64 / median,
        cfg.num_envs,
        cfg.num_steps,
        (cfg.batch_size() * epochs) as f64 / median,
        median * flops as f64 / 1e9
    );
    if !cpu_rates.is_empty() {
        // On a shared machine the wall clock also counts time spent descheduled; the time
        // this thread actually ran is the kernel's own speed.
        cpu_rates.sort_by(f64::total_cmp);
        let m = cpu_rates[cpu_rates.len() / 2];
        println!(
            "median on-CPU: {m:.0} samples x epochs / s; {:.1} GFLOP/s per second of this thread's CPU time",
            m * flops as f64 / 1e9
        );
    }
    Ok(())
}

/// Seconds this thread has run on a CPU (Linux's `/proc/thread-self/schedstat`, in ns), or
/// `None` where that is not available. With one learner thread the update runs on this one.
fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns / 1e9)
}

/// Multiply-adds of one sample's training step, counted as 2 flops each: every layer's
/// forward, its weight gradient and (except the first layer's, which is not computed) its
/// input gradient, for the actor (`ACT_DIM` outputs) and the critic (one). Activations,
/// the loss and Adam are left out: they are linear in the widths, not in their products.
fn flops_per_sample(hidden: &[usize]) -> u64 {
    let net = |out: usize| {
        let sizes: Vec<usize> = std::iter::once(OBS_DIM)
            .chain(hidden.iter().copied())
            .chain(std::iter::once(out))
            .collect();
        sizes
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                let products = (w[0] * w[1]) as u64;
                let passes = if l == 0 { 2 } else { 3 };
                2 * passes * products
            })
            .sum::<u64>()
    };
    net(ACT_DIM) + net(1)
}
