//! `stride render`: episodes of a trained policy as animated GIFs, one per seed, recorded on
//! several threads.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use stride_common::env::WalkerConfig;
use stride_common::policy::PolicyBundle;

use crate::env_choice::EnvChoice;
use stride_learner::runs::load_policy;
use stride_tools::recording::{RecordingOptions, record_episode, write_gif};

/// Arguments of `stride render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// The policy: a checkpoint file (runs/<name>/checkpoints/last.ckpt, best.ckpt,
    /// v000010.ckpt), a bare policy bundle, or a run directory (its newest good checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Episode seeds (the terrain and the initial push); one GIF each.
    #[arg(long, num_args = 1.., default_values_t = [0])]
    pub seeds: Vec<u64>,
    /// Directory for the GIFs, episode-seed<S>.gif (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// The env to draw (the walker's, on normal or Hardcore terrain).
    #[command(flatten)]
    pub env: EnvChoice,
    /// Draw every N-th env step: 2 gives 25 frames per second, 1 all 50; the GIF plays in
    /// real time either way.
    #[arg(long, default_value_t = 2)]
    pub frame_skip: u32,
    /// Sample actions from the policy's Gaussian; without it the policy takes its mean
    /// action, as evaluation does.
    #[arg(long)]
    pub stochastic: bool,
    /// Stop each episode after N steps (the env's time limit, 1600 or 2000, applies anyway).
    #[arg(long)]
    pub max_steps: Option<u32>,
}

/// One written GIF.
struct Written {
    seed: u64,
    path: PathBuf,
    line: String,
}

/// Records and writes one GIF per seed and prints each path with its episode's return,
/// length and outcome.
pub fn run(args: &RenderArgs) -> anyhow::Result<()> {
    let (env, from) = args.env.resolve(Some(&args.checkpoint))?;
    let Some(walker) = env.walker() else {
        anyhow::bail!(
            "stride render draws the walker's envs only; {env} (from {from}) has no renderer yet"
        );
    };
    let bundle = load_policy(&args.checkpoint)
        .with_context(|| format!("loading the policy from {}", args.checkpoint.display()))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    // A seed given twice would have two threads write the same file.
    let mut seeds = Vec::with_capacity(args.seeds.len());
    for &s in &args.seeds {
        if !seeds.contains(&s) {
            seeds.push(s);
        }
    }
    let opts = RecordingOptions {
        frame_skip: args.frame_skip,
        stochastic: args.stochastic,
        max_steps: args.max_steps,
        render_threads: 1,
    };
    let written = render_all(&bundle, walker, &seeds, &opts, &args.out)?;
    for w in &written {
        println!("{}  seed {}  {}", w.path.display(), w.seed, w.line);
    }
    Ok(())
}

/// Records the episodes on up to `available_parallelism` threads, each taking the next seed
/// in turn, and returns what was written in seed order; the first failure is the error.
/// Cores left over when there are fewer seeds than cores draw frames for the episodes
/// (`opts.render_threads` is replaced).
fn render_all(
    bundle: &PolicyBundle,
    walker: WalkerConfig,
    seeds: &[u64],
    opts: &RecordingOptions,
    out: &Path,
) -> anyhow::Result<Vec<Written>> {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let threads = cores.min(seeds.len()).max(1);
    let opts = &RecordingOptions {
        render_threads: (cores / threads).max(1),
        ..opts.clone()
    };
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<(usize, anyhow::Result<Written>)>> = Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(&seed) = seeds.get(i) else { break };
                    let result = render_one(bundle, walker, seed, opts, out);
                    // A poisoned lock only means another worker panicked; keep its results.
                    results
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push((i, result));
                }
            });
        }
    });
    let mut results = results.into_inner().unwrap_or_else(|e| e.into_inner());
    results.sort_by_key(|(i, _)| *i);
    results.into_iter().map(|(_, r)| r).collect()
}

fn render_one(
    bundle: &PolicyBundle,
    walker: WalkerConfig,
    seed: u64,
    opts: &RecordingOptions,
    out: &Path,
) -> anyhow::Result<Written> {
    let start = Instant::now();
    let replay = record_episode(bundle, walker, seed, opts)
        .with_context(|| format!("recording the episode of seed {seed}"))?;
    let path = out.join(format!("episode-seed{seed}.gif"));
    write_gif(&replay, &path).with_context(|| format!("writing {}", path.display()))?;
    tracing::debug!(seed, seconds = start.elapsed().as_secs_f64(), "rendered");
    let line = format!(
        "return {:.1}  length {}  {}",
        replay.episode_return,
        replay.length,
        replay.outcome_label()
    );
    Ok(Written { seed, path, line })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use stride_common::policy::{ActorCritic, PolicySpec};

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        render: RenderArgs,
    }

    #[test]
    fn flags_parse_with_their_defaults() {
        let cli = Cli::try_parse_from(["render", "--checkpoint", "c", "--out", "o"]).expect("ok");
        assert_eq!(cli.render.seeds, [0]);
        assert_eq!(cli.render.frame_skip, 2);
        assert!(!cli.render.env.hardcore && !cli.render.stochastic);
        let cli = Cli::try_parse_from([
            "render",
            "--checkpoint",
            "c",
            "--seeds",
            "0",
            "1",
            "2",
            "--out",
            "o",
            "--hardcore",
            "--max-steps",
            "9",
        ])
        .expect("ok");
        assert_eq!(cli.render.seeds, [0, 1, 2]);
        assert_eq!(cli.render.max_steps, Some(9));
        assert!(cli.render.env.hardcore);
        assert!(
            Cli::try_parse_from(["render", "--out", "o"]).is_err(),
            "--checkpoint"
        );
    }

    #[test]
    fn one_gif_per_seed_in_seed_order() {
        let dir = std::env::temp_dir().join(format!("stride-render-cmd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let spec = PolicySpec::new(24, 4, vec![8]);
        let bundle = PolicyBundle {
            version: 0,
            policy: ActorCritic::new(spec, 1).expect("spec"),
            obs_norm: None,
            return_stats: None,
        };
        let opts = RecordingOptions {
            max_steps: Some(6),
            ..RecordingOptions::default()
        };
        let written =
            render_all(&bundle, WalkerConfig::normal(), &[5, 1, 3], &opts, &dir).expect("render");
        let seeds: Vec<u64> = written.iter().map(|w| w.seed).collect();
        assert_eq!(seeds, [5, 1, 3]);
        for w in &written {
            assert_eq!(w.path, dir.join(format!("episode-seed{}.gif", w.seed)));
            let bytes = std::fs::read(&w.path).expect("written");
            assert_eq!(&bytes[..6], b"GIF89a");
            assert!(w.line.contains("length 6"), "{}", w.line);
        }
        let missing = RenderArgs {
            checkpoint: dir.join("no-such.ckpt"),
            seeds: vec![0],
            out: dir.clone(),
            env: EnvChoice::default(),
            frame_skip: 2,
            stochastic: false,
            max_steps: Some(1),
        };
        let err = run(&missing).expect_err("no checkpoint");
        assert!(format!("{err:#}").contains("no-such.ckpt"), "{err:#}");
        let lander = RenderArgs {
            env: EnvChoice {
                env: Some(stride_common::env::EnvId::LunarLanderContinuous),
                hardcore: false,
            },
            ..missing
        };
        let err = run(&lander).expect_err("no lander renderer");
        assert!(format!("{err:#}").contains("walker's envs only"), "{err:#}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
