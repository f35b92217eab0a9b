//! The `stride` command line: parses arguments, sets up logging and calls into the libraries.

mod actor_cmd;
mod bench;
mod closing_eval;
mod env_choice;
mod eval_cmd;
mod export_cmd;
mod launch;
mod learner_cmd;
mod plot_cmd;
mod render_cmd;
mod results_cmd;
mod serial_cmd;
mod service_cli;
mod status_cmd;

use std::path::PathBuf;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use stride_common::env::{WalkerConfig, play_random};
use stride_tools::render::render;

/// Distributed PPO that teaches a 2-D bipedal robot (Gymnasium's BipedalWalker) to walk.
#[derive(Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a PNG of the env after N steps of uniformly random actions.
    RenderEnv(RenderEnvArgs),
    /// Print performance figures (not a test).
    #[command(subcommand)]
    Bench(BenchCommand),
    /// The main job: a learner plus N local actor processes train BipedalWalker-v3 with the
    /// default preset; the final policy is evaluated at the end.
    Train(launch::TrainArgs),
    /// Serve the learner: receive rollouts, run PPO updates, broadcast weights.
    Learner(learner_cmd::LearnerArgs),
    /// Step env copies with the learner's current policy and stream rollouts to it.
    Actor(actor_cmd::ActorArgs),
    /// Show a learner's training status.
    Status(status_cmd::StatusArgs),
    /// Evaluate a checkpoint (or the random baseline) on test episodes of its env: mean
    /// action, frozen normalisation, the env's solved threshold (300 for the walker).
    Eval(eval_cmd::EvalArgs),
    /// Plot a run's learning curves (or several runs' mean ± std) as PNG files.
    Plot(plot_cmd::PlotArgs),
    /// Train in this one process (no service, no actor processes): the weights `stride
    /// train` gives with the same config and seed, in the same run directory; then evaluate.
    TrainSerial(serial_cmd::SerialArgs),
    /// Render episodes of a trained policy as animated GIFs.
    Render(render_cmd::RenderArgs),
    /// Export a trained policy's actor and normalisation as safetensors.
    Export(export_cmd::ExportArgs),
    /// Results a reader can check: keep a compact copy of a run in the repository, print
    /// the markdown table of kept runs, regenerate (or --check) the README's tables and plots.
    #[command(subcommand)]
    Results(results_cmd::ResultsCommand),
}

#[derive(Args)]
struct RenderEnvArgs {
    /// Seed of the episode (terrain, initial push and the random actions).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Random-action steps to take before drawing (fewer if the episode ends first).
    #[arg(long, default_value_t = 0)]
    steps: u32,
    /// Use BipedalWalkerHardcore-v3 terrain (stumps, stairs, pits).
    #[arg(long)]
    hardcore: bool,
    /// Where to write the 600x400 PNG.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Single-thread env steps per second with random actions and auto-reset.
    Env(bench::EnvBenchArgs),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // `stride train` prints its own progress lines; the services log at info by default.
    let default_filter = match cli.command {
        Command::Train(_) => "warn",
        _ => "info",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    match cli.command {
        Command::RenderEnv(args) => render_env(&args),
        Command::TrainSerial(args) => serial_cmd::run(&args),
        Command::Train(args) => {
            service(|shutdown| async move { launch::run(&args, shutdown).await })
        }
        Command::Learner(args) => {
            service(|shutdown| async move { learner_cmd::run(&args, shutdown).await })
        }
        Command::Actor(args) => {
            // Before the runtime starts: every thread it and the actor spawn inherits it.
            actor_cmd::lower_priority(args.nice)?;
            service(|shutdown| async move { actor_cmd::run(&args, shutdown).await })
        }
        Command::Status(args) => {
            service(|shutdown| async move { status_cmd::run(&args, shutdown).await })
        }
        Command::Render(args) => render_cmd::run(&args),
        Command::Export(args) => export_cmd::run(&args),
        Command::Plot(args) => plot_cmd::run(&args),
        Command::Eval(args) => eval_cmd::run(&args),
        Command::Results(command) => results_cmd::run(&command),
        Command::Bench(BenchCommand::Env(args)) => {
            bench::env(&args);
            Ok(())
        }
    }
}

/// Runs an async command on a multi-threaded runtime with a shutdown token that ctrl-c and
/// SIGTERM cancel.
fn service<F, Fut>(command: F) -> anyhow::Result<()>
where
    F: FnOnce(tokio_util::sync::CancellationToken) -> Fut,
    Fut: Future<Output = anyhow::Result<()>>,
{
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let shutdown = service_cli::shutdown_on_signals()?;
        command(shutdown).await
    })
}

fn render_env(args: &RenderEnvArgs) -> anyhow::Result<()> {
    let config = if args.hardcore {
        WalkerConfig::hardcore()
    } else {
        WalkerConfig::normal()
    };
    let env = play_random(config, args.seed, args.steps);
    render(&stride_tools::view::scene_view(&env, env.steps()))
        .write_png(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let ended = if env.is_done() {
        " (the episode ended there)"
    } else {
        ""
    };
    println!(
        "wrote {} after {} steps{ended}",
        args.out.display(),
        env.steps()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_env_writes_a_600_by_400_png() {
        let dir = std::env::temp_dir().join(format!("stride-render-env-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let out = dir.join("frame.png");
        let args = RenderEnvArgs {
            seed: 3,
            steps: 40,
            hardcore: true,
            out: out.clone(),
        };
        render_env(&args).expect("render");
        let bytes = std::fs::read(&out).expect("png written");
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        // IHDR: width and height as big-endian u32 at bytes 16..24.
        assert_eq!(&bytes[16..24], &[0, 0, 2, 88, 0, 0, 1, 144]);
        let missing_dir = RenderEnvArgs {
            out: dir.join("no-such-dir").join("frame.png"),
            ..args
        };
        let err = render_env(&missing_dir).expect_err("unwritable path");
        assert!(format!("{err:#}").contains("no-such-dir"), "{err:#}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
