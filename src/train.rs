//! `stride train`: PPO on BipedalWalker with the serial in-process trainer. Writes per-update
//! metrics and the final and best policy bundles, then evaluates both.

use std::collections::VecDeque;
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use clap::Args;
use stride_common::config::TrainConfig;
use stride_common::env::{EpisodeRecord, Outcome, WalkerConfig};
use stride_common::policy::PolicyBundle;
use stride_learner::ppo::UpdateStats;
use stride_learner::trainer::{EpisodeStats, SerialTrainer, evaluate};
use stride_learner::walker_env::WalkerVecEnv;
use tracing::{debug, info};

const WALKER_PRESET: &str = include_str!("../deploy/configs/bipedal-walker.toml");
const HARDCORE_PRESET: &str = include_str!("../deploy/configs/bipedal-walker-hardcore.toml");
const WALKER_ID: &str = "BipedalWalker-v3";
const HARDCORE_ID: &str = "BipedalWalkerHardcore-v3";
/// Gymnasium's "solved" bar for both variants: a mean return of 300 over 100 episodes.
const SOLVED_RETURN: f64 = 300.0;
/// Episodes in the window behind the "recent return" and the choice of the best bundle.
const RECENT_EPISODES: usize = 100;
/// Evaluation resets start from `seed + EVAL_SEED_OFFSET`. A training run resets with seeds
/// `seed, seed + 1, …` (one per episode), far below this, so evaluation terrains are fresh.
const EVAL_SEED_OFFSET: u64 = 1 << 40;

/// Options of `stride train`.
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// TOML training config; default: the embedded deploy/configs/bipedal-walker.toml
    /// (bipedal-walker-hardcore.toml with --hardcore).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Env steps to train for, all envs together (overrides the config's total_timesteps).
    #[arg(long)]
    total_steps: Option<u64>,
    /// Master seed (overrides the config's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Train on BipedalWalkerHardcore-v3 (overrides the config's env_id).
    #[arg(long)]
    hardcore: bool,
    /// Output folder for metrics.csv, best.bundle, final.bundle, config.toml and eval.csv;
    /// default runs/<env>-seed<S>-<unix time>.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Evaluation episodes for each of the best and final bundles (0 skips evaluation).
    #[arg(long, default_value_t = 100)]
    eval_episodes: usize,
    /// Env copies that share the evaluation episodes.
    #[arg(long, default_value_t = 10)]
    eval_envs: usize,
}

/// Trains, writes the outputs and prints the evaluation of the best and final bundles.
pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let (cfg, walker) = resolve_config(args)?;
    let out = args.out.clone().unwrap_or_else(|| default_out_dir(&cfg));
    fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let cfg_text = toml::to_string(&cfg).context("serialising the config")?;
    write_atomic(&out.join("config.toml"), cfg_text.as_bytes())?;
    let mut metrics = MetricsCsv::create(&out.join("metrics.csv"))?;

    let env = WalkerVecEnv::new(walker, cfg.num_envs);
    let mut trainer = SerialTrainer::new(env, cfg.clone()).context("setting up the trainer")?;
    let updates = cfg.total_timesteps.div_ceil(cfg.batch_size() as u64);
    info!(
        env_id = %cfg.env_id,
        seed = cfg.seed,
        total_timesteps = cfg.total_timesteps,
        num_envs = cfg.num_envs,
        num_steps = cfg.num_steps,
        updates,
        out = %out.display(),
        "training"
    );

    let (final_path, best_path) = (out.join("final.bundle"), out.join("best.bundle"));
    let mut recent = RecentEpisodes::new(RECENT_EPISODES);
    let mut best: Option<(f64, PolicyBundle)> = None;
    let start = Instant::now();
    while !trainer.is_done() {
        let report = trainer.train_iteration().context("training iteration")?;
        recent.extend(trainer.env_mut().take_episodes());
        let elapsed = start.elapsed().as_secs_f64();
        let row = Row {
            global_step: report.global_step,
            update: trainer.learner().num_updates(),
            episodes: recent.total,
            recent_return: recent.mean_return(),
            recent_length: recent.mean_length(),
            recent_finished: recent.finished_fraction(),
            stats: report.update,
            sps: report.global_step as f64 / elapsed.max(1e-9),
        };
        metrics.write(&row)?;
        debug!(
            global_step = row.global_step,
            charts_episodic_return = row.recent_return,
            losses_policy_loss = row.stats.policy_loss,
            losses_value_loss = row.stats.value_loss,
            losses_approx_kl = row.stats.approx_kl,
            charts_sps = row.sps,
            "update"
        );
        eprintln!(
            "{}",
            progress_line(&row, updates, cfg.total_timesteps, elapsed)
        );

        let bundle = trainer.bundle();
        write_atomic(&final_path, &bundle.to_bytes())?;
        if let Some(mean) = row
            .recent_return
            .filter(|m| best.as_ref().is_none_or(|b| *m > b.0))
        {
            write_atomic(&best_path, &bundle.to_bytes())?;
            debug!(update = row.update, recent_return = mean, "new best bundle");
            best = Some((mean, bundle));
        }
    }
    let wall = start.elapsed().as_secs_f64();
    println!(
        "trained {} env steps in {} updates, {:.0} s wall ({:.0} steps/s); outputs in {}",
        trainer.global_step(),
        trainer.learner().num_updates(),
        wall,
        trainer.global_step() as f64 / wall.max(1e-9),
        out.display()
    );

    if args.eval_episodes == 0 {
        return Ok(());
    }
    let final_bundle = trainer.bundle();
    let mut eval_csv = String::from("bundle,episode,return,length\n");
    let eval_seed = cfg.seed.wrapping_add(EVAL_SEED_OFFSET);
    let mut candidates = vec![("final", &final_bundle, None)];
    if let Some((mean, bundle)) = &best {
        candidates.insert(0, ("best", bundle, Some(*mean)));
    }
    for (name, bundle, train_mean) in candidates {
        let mut env = WalkerVecEnv::new(walker, args.eval_envs.max(1));
        let episodes = evaluate(bundle, &mut env, args.eval_episodes, eval_seed)
            .with_context(|| format!("evaluating the {name} bundle"))?;
        for (i, e) in episodes.iter().enumerate() {
            eval_csv.push_str(&format!(
                "{name},{i},{},{}\n",
                e.episodic_return, e.episodic_length
            ));
        }
        let s = EvalSummary::of(&episodes);
        let when = match train_mean {
            Some(m) => format!(" (update {}, training return(100) {m:.1})", bundle.version),
            None => format!(" (update {})", bundle.version),
        };
        println!(
            "eval {name}{when}: {} episodes, mean {:.1} ± {:.1}, min {:.1}, max {:.1}, mean length {:.0}: {}",
            s.episodes,
            s.mean,
            s.std,
            s.min,
            s.max,
            s.mean_length,
            if s.mean >= SOLVED_RETURN {
                format!("solved (≥ {SOLVED_RETURN})")
            } else {
                format!("below the {SOLVED_RETURN} threshold")
            }
        );
    }
    write_atomic(&out.join("eval.csv"), eval_csv.as_bytes())?;
    Ok(())
}

/// The config from `--config` (or the embedded preset) with the flags applied and checked,
/// and the walker it describes.
fn resolve_config(args: &TrainArgs) -> anyhow::Result<(TrainConfig, WalkerConfig)> {
    let mut cfg = match &args.config {
        Some(path) => {
            let text = fs::read_to_string(path)
                .with_context(|| format!("reading config {}", path.display()))?;
            TrainConfig::from_toml_str(&text)
                .with_context(|| format!("invalid config {}", path.display()))?
        }
        None => {
            let preset = if args.hardcore {
                HARDCORE_PRESET
            } else {
                WALKER_PRESET
            };
            TrainConfig::from_toml_str(preset).context("invalid embedded preset")?
        }
    };
    if let Some(steps) = args.total_steps {
        cfg.total_timesteps = steps;
    }
    if let Some(seed) = args.seed {
        cfg.seed = seed;
    }
    if args.hardcore {
        cfg.env_id = HARDCORE_ID.into();
    }
    cfg.validate()
        .context("invalid config after the command-line overrides")?;
    let walker = match cfg.env_id.as_str() {
        WALKER_ID => WalkerConfig::normal(),
        HARDCORE_ID => WalkerConfig::hardcore(),
        other => bail!("env_id {other:?} is not supported: use {WALKER_ID:?} or {HARDCORE_ID:?}"),
    };
    Ok((cfg, walker))
}

fn default_out_dir(cfg: &TrainConfig) -> PathBuf {
    let env = if cfg.env_id == HARDCORE_ID {
        "hardcore"
    } else {
        "walker"
    };
    // A clock before 1970 only makes the name less unique.
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    PathBuf::from("runs").join(format!("{env}-seed{}-{now}", cfg.seed))
}

/// Writes `bytes` to a temporary file beside `path`, syncs it and renames it over `path`, so
/// readers never see a half-written file.
fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let mut file = File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    file.write_all(bytes)
        .and_then(|()| file.sync_all())
        .with_context(|| format!("writing {}", tmp.display()))?;
    fs::rename(&tmp, path)
        .with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

/// The last `cap` finished training episodes, plus a count of all of them.
struct RecentEpisodes {
    cap: usize,
    window: VecDeque<EpisodeRecord>,
    total: u64,
}

impl RecentEpisodes {
    fn new(cap: usize) -> Self {
        Self {
            cap,
            window: VecDeque::with_capacity(cap),
            total: 0,
        }
    }

    fn extend(&mut self, records: impl IntoIterator<Item = EpisodeRecord>) {
        for r in records {
            if self.window.len() == self.cap {
                self.window.pop_front();
            }
            self.window.push_back(r);
            self.total += 1;
        }
    }

    fn mean_of(&self, f: impl Fn(&EpisodeRecord) -> f64) -> Option<f64> {
        let n = self.window.len();
        (n > 0).then(|| self.window.iter().map(f).sum::<f64>() / n as f64)
    }

    fn mean_return(&self) -> Option<f64> {
        self.mean_of(|r| r.episode_return)
    }

    fn mean_length(&self) -> Option<f64> {
        self.mean_of(|r| f64::from(r.length))
    }

    fn finished_fraction(&self) -> Option<f64> {
        self.mean_of(|r| f64::from(u8::from(r.outcome == Outcome::Finished)))
    }
}

/// One update's line of metrics.csv.
struct Row {
    global_step: u64,
    update: u64,
    episodes: u64,
    recent_return: Option<f64>,
    recent_length: Option<f64>,
    recent_finished: Option<f64>,
    stats: UpdateStats,
    sps: f64,
}

/// metrics.csv, one row per update, flushed as it goes so a running job can be watched.
struct MetricsCsv {
    path: PathBuf,
    out: BufWriter<File>,
}

/// Column names follow CleanRL's TensorBoard tags; the `charts/episodic_*` columns are means
/// over the last 100 finished training episodes (empty before the first one).
const CSV_HEADER: &str = "global_step,update,episodes,charts/episodic_return,\
charts/episodic_length,charts/finished_fraction,losses/policy_loss,losses/value_loss,\
losses/entropy,losses/approx_kl,losses/clipfrac,losses/explained_variance,losses/grad_norm,\
charts/learning_rate,charts/SPS";

impl MetricsCsv {
    fn create(path: &Path) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut csv = Self {
            path: path.to_owned(),
            out: BufWriter::new(file),
        };
        csv.line(CSV_HEADER)?;
        Ok(csv)
    }

    fn write(&mut self, r: &Row) -> anyhow::Result<()> {
        let opt = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
        let s = &r.stats;
        let line = format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{:.1}",
            r.global_step,
            r.update,
            r.episodes,
            opt(r.recent_return),
            opt(r.recent_length),
            opt(r.recent_finished),
            s.policy_loss,
            s.value_loss,
            s.entropy,
            s.approx_kl,
            s.clipfrac,
            s.explained_variance,
            s.grad_norm,
            s.learning_rate,
            r.sps
        );
        self.line(&line)
    }

    fn line(&mut self, line: &str) -> anyhow::Result<()> {
        writeln!(self.out, "{line}")
            .and_then(|()| self.out.flush())
            .with_context(|| format!("writing {}", self.path.display()))
    }
}

fn progress_line(r: &Row, updates: u64, total: u64, elapsed: f64) -> String {
    let fmt = |v: Option<f64>, prec: usize| v.map_or("-".into(), |v| format!("{v:.prec$}"));
    let eta = (total.saturating_sub(r.global_step)) as f64 / r.sps.max(1e-9);
    format!(
        "update {}/{updates}  step {}/{total}  {:.0} SPS  return(100) {}  length {}  \
         finished {}%  ev {:.2}  kl {:.4}  clip {:.3}  elapsed {:.0}s  eta {:.0}s",
        r.update,
        r.global_step,
        r.sps,
        fmt(r.recent_return, 1),
        fmt(r.recent_length, 0),
        fmt(r.recent_finished.map(|f| 100.0 * f), 0),
        r.stats.explained_variance,
        r.stats.approx_kl,
        r.stats.clipfrac,
        elapsed,
        eta
    )
}

/// Mean, population standard deviation, min and max of evaluation returns.
struct EvalSummary {
    episodes: usize,
    mean: f64,
    std: f64,
    min: f64,
    max: f64,
    mean_length: f64,
}

impl EvalSummary {
    fn of(episodes: &[EpisodeStats]) -> Self {
        let n = episodes.len().max(1) as f64;
        let returns = episodes.iter().map(|e| e.episodic_return);
        let mean = returns.clone().sum::<f64>() / n;
        let var = returns.clone().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
        Self {
            episodes: episodes.len(),
            mean,
            std: var.sqrt(),
            min: returns.clone().fold(f64::INFINITY, f64::min),
            max: returns.fold(f64::NEG_INFINITY, f64::max),
            mean_length: episodes
                .iter()
                .map(|e| e.episodic_length as f64)
                .sum::<f64>()
                / n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> TrainArgs {
        TrainArgs {
            config: None,
            total_steps: None,
            seed: None,
            hardcore: false,
            out: None,
            eval_episodes: 100,
            eval_envs: 10,
        }
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stride-train-{name}-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("temp dir");
        dir
    }

    #[test]
    fn flags_override_the_embedded_presets() {
        let (cfg, walker) = resolve_config(&args()).expect("preset");
        assert_eq!((cfg.env_id.as_str(), cfg.num_envs), (WALKER_ID, 32));
        assert!(!walker.hardcore);
        let (cfg, walker) = resolve_config(&TrainArgs {
            total_steps: Some(1234),
            seed: Some(9),
            hardcore: true,
            ..args()
        })
        .expect("hardcore preset");
        assert_eq!(
            (cfg.env_id.as_str(), cfg.total_timesteps, cfg.seed),
            (HARDCORE_ID, 1234, 9)
        );
        assert_eq!(cfg.num_envs, 16, "the hardcore preset");
        assert!(walker.hardcore);
    }

    #[test]
    fn bad_configs_fail_with_a_message_naming_the_problem() {
        let dir = temp_dir("bad-config");
        let message = |a: TrainArgs| format!("{:#}", resolve_config(&a).expect_err("must fail"));
        let missing = dir.join("missing.toml");
        let m = message(TrainArgs {
            config: Some(missing.clone()),
            ..args()
        });
        assert!(m.contains("missing.toml"), "{m}");
        let bad = dir.join("bad.toml");
        fs::write(&bad, "[ppo]\nlearning_rate = -1.0\n").expect("write");
        let m = message(TrainArgs {
            config: Some(bad),
            ..args()
        });
        assert!(
            m.contains("bad.toml") && m.contains("ppo.learning_rate"),
            "{m}"
        );
        let m = message(TrainArgs {
            total_steps: Some(0),
            ..args()
        });
        assert!(m.contains("total_timesteps"), "{m}");
        let other = dir.join("other.toml");
        fs::write(&other, "env_id = \"CartPole-v1\"\n").expect("write");
        let m = message(TrainArgs {
            config: Some(other),
            ..args()
        });
        assert!(m.contains("CartPole-v1"), "{m}");
        fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn the_recent_window_keeps_the_last_episodes() {
        let record = |ret: f64, outcome| EpisodeRecord {
            env_index: 0,
            seed: 0,
            episode_return: ret,
            length: 10,
            outcome,
            final_x: 0.0,
        };
        let mut recent = RecentEpisodes::new(2);
        assert_eq!(recent.mean_return(), None);
        recent.extend([
            record(100.0, Outcome::Fell),
            record(1.0, Outcome::Finished),
            record(3.0, Outcome::TimeLimit),
        ]);
        assert_eq!(recent.total, 3);
        assert_eq!(recent.mean_return(), Some(2.0));
        assert_eq!(recent.finished_fraction(), Some(0.5));
    }

    /// A whole tiny run: metrics rows, loadable bundles, evaluation output.
    #[test]
    fn a_tiny_run_writes_metrics_bundles_and_evaluation() {
        let dir = temp_dir("tiny-run");
        let config = dir.join("tiny.toml");
        fs::write(
            &config,
            "num_envs = 2\nnum_steps = 64\n[ppo]\nn_epochs = 1\n[normalize]\nobs = true\n",
        )
        .expect("write");
        let out = dir.join("run");
        run(&TrainArgs {
            config: Some(config),
            total_steps: Some(256),
            seed: Some(3),
            out: Some(out.clone()),
            eval_episodes: 2,
            eval_envs: 2,
            ..args()
        })
        .expect("run");
        let csv = fs::read_to_string(out.join("metrics.csv")).expect("metrics");
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], CSV_HEADER);
        assert_eq!(lines.len(), 3, "header and one row per update: {csv}");
        assert!(lines[2].starts_with("256,2,"), "{csv}");
        let columns = CSV_HEADER.split(',').count();
        assert!(lines[1..].iter().all(|l| l.split(',').count() == columns));
        let fin = PolicyBundle::from_bytes(&fs::read(out.join("final.bundle")).expect("final"))
            .expect("final bundle parses");
        assert_eq!(fin.version, 2);
        assert!(fin.obs_norm.is_some());
        let eval = fs::read_to_string(out.join("eval.csv")).expect("eval");
        assert_eq!(eval.lines().filter(|l| l.starts_with("final,")).count(), 2);
        let cfg = fs::read_to_string(out.join("config.toml")).expect("config");
        assert!(cfg.contains("total_timesteps = 256"), "{cfg}");
        fs::remove_dir_all(&dir).ok();
    }
}
