//! `stride actor`: steps env copies and streams rollouts to a learner until stopped.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use stride_actor::ActorConfig;
use tokio_util::sync::CancellationToken;

use crate::service_cli::TokenArgs;

/// Start of the summary line an actor prints on exit.
pub const SUMMARY_PREFIX: &str = "actor summary: ";

/// Options of `stride actor`.
#[derive(Args, Clone, Debug)]
pub struct ActorArgs {
    /// The learner's URL, e.g. http://10.0.0.5:50051 (https:// with TLS).
    #[arg(long)]
    pub learner: String,
    /// Env copies to step.
    #[arg(long, default_value_t = 8)]
    pub envs: usize,
    /// Name shown in the learner's status; default: host name and process id.
    #[arg(long)]
    pub name: Option<String>,
    #[command(flatten)]
    pub token: TokenArgs,
    /// PEM CA certificate that signed the learner's TLS certificate; use it with an https://
    /// URL, whose host (a name such as localhost, or an IP address) the certificate must be
    /// valid for.
    #[arg(long)]
    pub ca_cert: Option<PathBuf>,
    /// Give up after this many seconds without reaching the learner (default: retry forever).
    #[arg(long)]
    pub give_up_after: Option<u64>,
    /// Sleep this many milliseconds after every env step: a deliberately slow actor, for
    /// testing how the learner copes with one (its stale fragments are dropped and counted).
    #[arg(long, default_value_t = 0)]
    pub step_delay_ms: u64,
    /// Lower this process's CPU priority by this much (a Unix nice increment, 0 to 19), so
    /// that a learner sharing the machine's cores gets them first when it has work: `stride
    /// train` starts its local actors with 10 (docs/design-choices.md).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(i32).range(0..=19))]
    pub nice: i32,
    /// Message compression, both ways. zstd shrinks fragments little and costs the learner
    /// CPU: use it only on thin links (docs/design-choices.md).
    #[arg(long, value_enum, default_value_t = Compression::None)]
    pub compression: Compression,
}

/// `--compression` values.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compression {
    /// Send and accept uncompressed messages.
    None,
    /// zstd (level 3) both ways.
    Zstd,
}

/// Lowers the calling thread's CPU priority by the nice increment `nice` (0 leaves it).
/// Linux applies it to the calling thread only, and threads started later inherit it: call
/// it before any other thread starts.
pub fn lower_priority(nice: i32) -> anyhow::Result<()> {
    if nice > 0 {
        rustix::process::nice(nice).context("lowering the actor's CPU priority")?;
    }
    Ok(())
}

/// Runs the actor until ctrl-c or SIGTERM (exit status 0), or a fatal error.
pub async fn run(args: &ActorArgs, shutdown: CancellationToken) -> anyhow::Result<()> {
    let mut config = ActorConfig::new(args.learner.clone(), args.token.resolve()?);
    config.num_envs = args.envs;
    config.name = args.name.clone().unwrap_or_else(default_name);
    config.ca_cert = args.ca_cert.clone();
    config.give_up_after = args.give_up_after.map(Duration::from_secs);
    config.step_delay = Duration::from_millis(args.step_delay_ms);
    config.zstd = args.compression == Compression::Zstd;
    let exit = stride_actor::run(config, shutdown).await?;
    tracing::info!(
        registrations = exit.registrations,
        fragments_sent = exit.fragments_sent,
        deregistered = exit.deregistered,
        training_finished = exit.training_finished,
        "actor stopped"
    );
    // The command's output: what this actor did, read by `stride train` for its time split.
    println!(
        "{SUMMARY_PREFIX}env_steps={} env_seconds={:.3} inference_seconds={:.3} fragments_sent={}",
        exit.stepping.env_steps,
        exit.stepping.env_time.as_secs_f64(),
        exit.stepping.inference_time.as_secs_f64(),
        exit.fragments_sent
    );
    Ok(())
}

fn default_name() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|h| h.trim().to_owned())
        .unwrap_or_else(|_| "host".to_owned());
    format!("{host}/pid-{}", std::process::id())
}
