//! `stride train-serial`: the service's training pipeline in this one process, with no
//! learner service and no actor processes. A sampler holds every env slot of a synchronous
//! round and the learner's batch assembler trains on it, so a serial run gives the weights of
//! `stride train` with the same config and seed, bit for bit. It writes the same run
//! directory (config, metrics, TensorBoard events, checkpoints, and `train-summary.json`),
//! resumes the same way, and ends with the same evaluation.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use stride_learner::runs::RunDir;
use stride_learner::trainer::{UpdateProgress, train_run};
use stride_tools::results::summary::TrainSession;

use crate::closing_eval;
use crate::learner_cmd::{LearnerThreads, RunArgs};

/// Options of `stride train-serial`.
#[derive(Args, Clone, Debug)]
pub struct SerialArgs {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub threads: LearnerThreads,
    /// Name of the run: it is kept in runs/<NAME> (default: <env>-seed<S>-<unix time>).
    /// A run of that name that has a checkpoint is resumed.
    #[arg(long, conflicts_with_all = ["run_dir", "resume"])]
    pub name: Option<String>,
    /// Episodes of the final evaluation of the last and the best checkpoint (mean action,
    /// frozen normalisation, the standard test seeds); 0 skips it.
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
}

/// Trains (or resumes) the run, prints progress and the time split, then evaluates.
pub fn run(args: &SerialArgs) -> anyhow::Result<()> {
    let train = args.run.train_config()?;
    let out: PathBuf = args.run.run_dir_or_named(args.name.as_deref(), &train)?;
    let dir = RunDir::new(&out);
    eprintln!(
        "stride train-serial: {} on {} envs in this process, {} steps, output {}",
        train.env_id,
        train.num_envs,
        train.total_timesteps,
        out.display()
    );
    let mut shown = Instant::now();
    let mut progress = |p: &UpdateProgress| {
        let last = p.report.env_steps >= p.total_timesteps;
        if last || shown.elapsed() >= Duration::from_secs(2) {
            shown = Instant::now();
            eprintln!("{}", progress_line(p));
        }
    };
    let session = train_run(
        &train,
        &dir,
        args.run.checkpoint_every,
        args.threads.count(true),
        args.run.init_from(),
        &mut progress,
    )
    .with_context(|| format!("training in {}", out.display()))?;
    let wall = session.seconds.max(1e-9);
    println!(
        "time split: {} env steps trained in {:.1} s = {:.0} steps/s in one process; \
         learner updates {:.1} s ({:.0}%), the rest is stepping, inference and batching",
        session.env_steps,
        wall,
        session.env_steps as f64 / wall,
        session.update_seconds,
        100.0 * session.update_seconds / wall
    );
    if session.resumed {
        println!(
            "run totals: {} env steps, policy version {} (this session resumed at {} env steps)",
            session.run_env_steps,
            session.version,
            session.run_env_steps - session.env_steps
        );
    }
    closing_eval::record_session(
        &dir,
        TrainSession {
            command: "train-serial".to_string(),
            resumed_at_env_steps: session.run_env_steps.saturating_sub(session.env_steps),
            env_steps: session.env_steps,
            wall_seconds: wall,
            steps_per_second: session.env_steps as f64 / wall,
            actors: None,
        },
    );
    println!("run directory: {}", out.display());
    closing_eval::print(&dir, train.env_id, args.eval_episodes)
}

fn progress_line(p: &UpdateProgress) -> String {
    let ret = p.recent.map_or(f64::NAN, |(r, _)| r);
    format!(
        "steps {}/{}  version {}  {:.0} SPS  return(100) {ret:.1}  {:.0}s",
        p.report.env_steps,
        p.total_timesteps,
        p.report.version,
        p.report.env_steps as f64 / p.elapsed.max(1e-9),
        p.elapsed
    )
}
