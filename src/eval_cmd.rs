//! `stride eval`: runs episodes of a checkpoint's policy (or of random actions) and reports
//! the return against the solved threshold.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, ValueEnum};
use stride_common::env::EnvConfig;
use stride_tools::eval::{Actor, EvalRecord, EvalReport, TEST_SEED, evaluate_episodes};

use crate::env_choice::EnvChoice;
use stride_learner::runs::load_policy;

/// A policy that needs no checkpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Baseline {
    /// Uniform random actions in [-1, 1].
    Random,
}

/// Options of `stride eval`.
#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Checkpoint file (e.g. runs/NAME/checkpoints/best.ckpt), policy bundle, or run
    /// directory (its newest good checkpoint).
    #[arg(long, required_unless_present = "policy")]
    pub checkpoint: Option<PathBuf>,
    /// Evaluate a baseline instead of a checkpoint.
    #[arg(long, value_enum, conflicts_with = "checkpoint")]
    pub policy: Option<Baseline>,
    /// Episodes to run.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    pub episodes: u64,
    /// The env to run.
    #[command(flatten)]
    pub env: EnvChoice,
    /// Seed of the first episode (episode i uses seed + i); default: the standard test
    /// episodes, which training never uses.
    #[arg(long, default_value_t = TEST_SEED)]
    pub seed: u64,
    /// Sample actions from the policy instead of taking its mean.
    #[arg(long)]
    pub stochastic: bool,
    /// Threads to spread the episodes over (default: the number of CPU cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Print the report and every episode as JSON (the schema of stride_tools::eval::EvalRecord,
    /// which the closing evaluation of `stride train` also writes as eval-final.json).
    #[arg(long)]
    pub json: bool,
}

/// Runs the evaluation and prints the report.
pub fn run(args: &EvalArgs) -> anyhow::Result<()> {
    let bundle = match &args.checkpoint {
        Some(path) => Some(
            load_policy(path)
                .with_context(|| format!("loading a policy from {}", path.display()))?,
        ),
        None => None,
    };
    let actor = match &bundle {
        Some(bundle) => Actor::Policy {
            bundle,
            stochastic: args.stochastic,
        },
        None => Actor::Random,
    };
    let (env, _) = args.env.resolve(args.checkpoint.as_deref())?;
    let threads = args
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let episodes = usize::try_from(args.episodes).context("--episodes is too large")?;
    let results = evaluate_episodes(actor, &EnvConfig::new(env), episodes, args.seed, threads)
        .context("running the episodes")?;
    let what = match &bundle {
        Some(b) => format!(
            "policy version {}{}",
            b.version,
            if args.stochastic {
                ", sampled actions"
            } else {
                ", mean action"
            }
        ),
        None => "random actions".to_owned(),
    };
    if args.json {
        let mut record = EvalRecord::new(what, env, args.seed, &results);
        record.version = bundle.as_ref().map(|b| b.version);
        print!("{}", record.to_json());
    } else {
        println!("{env} ({what}): {}", EvalReport::of(&results, env));
    }
    Ok(())
}
