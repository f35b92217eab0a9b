//! `stride bench env`: single-thread env throughput with random actions and auto-reset.

use std::time::Instant;

use clap::Args;
use rand::{RngExt, SeedableRng};
use rand_pcg::Pcg64;
use stride_common::env::{EnvConfig, EnvId, PhysicsSettings, VecEnv};

/// Options of `stride bench env`.
#[derive(Args)]
pub struct EnvBenchArgs {
    /// Env steps per timed run.
    #[arg(long, default_value_t = 200_000)]
    steps: u64,
    /// Timed runs per mode; the median is reported.
    #[arg(long, default_value_t = 5)]
    runs: usize,
    /// Env copies stepped in turn (all on one thread).
    #[arg(long, default_value_t = 16)]
    envs: usize,
}

/// Runs the benchmark for every registered env and prints steps per second.
pub fn env(args: &EnvBenchArgs) {
    let settings = PhysicsSettings::default();
    println!(
        "env steps/s, one thread, random actions, auto-reset; Box2D-method solver, dt 0.02 s, \
         {} velocity x {} position iterations, continuous collision {}",
        settings.velocity_iterations,
        settings.position_iterations,
        if settings.continuous { "on" } else { "off" }
    );
    for id in EnvId::ALL {
        let name = id.name();
        let mut rates: Vec<f64> = (0..args.runs.max(1))
            .map(|run| steps_per_second(id, args, run as u64))
            .collect();
        rates.sort_by(f64::total_cmp);
        let runs: Vec<String> = rates.iter().map(|r| format!("{r:.0}")).collect();
        println!(
            "{name:<26} median {:>8.0} steps/s  (runs: {})",
            rates[rates.len() / 2],
            runs.join(", ")
        );
    }
}

fn steps_per_second(id: EnvId, args: &EnvBenchArgs, seed: u64) -> f64 {
    let mut envs = VecEnv::new(EnvConfig::new(id), args.envs, seed * 1_000_000);
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut actions = vec![0.0f32; args.envs * id.act_dim()];
    let rounds = args.steps.div_ceil(args.envs as u64);
    let start = Instant::now();
    for _ in 0..rounds {
        for a in actions.iter_mut() {
            *a = rng.random_range(-1.0..1.0);
        }
        // Actions drawn from [-1, 1) are always valid.
        let _ = envs.step(&actions);
    }
    (rounds * args.envs as u64) as f64 / start.elapsed().as_secs_f64()
}
