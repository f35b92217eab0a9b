//! `stride train-serial`: PPO on BipedalWalker with the serial in-process trainer. Writes the
//! run directory's metric files (`updates.csv` and `episodes.csv`, as the learner writes them,
//! so `stride plot` reads both kinds of run), `validation.csv`, and the final and best policy
//! bundles, then evaluates both on test seeds.
//!
//! The best bundle is chosen as rl-baselines3-zoo chooses it (SB3's `EvalCallback`): every
//! `--eval-every` updates a short deterministic evaluation runs on validation seeds, and the
//! bundle with the best validation mean is kept. Training, validation and test episodes draw
//! their seeds from three disjoint ranges (see [`SeedPlan`]), so the final test figures are
//! not biased by the choice of the bundle.

use std::collections::VecDeque;
use std::fs::{self, File};
use std::io::Write;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Context, bail};
use clap::Args;
use stride_common::config::TrainConfig;
use stride_common::env::{EnvConfig, EnvId, EpisodeRecord, Outcome};
use stride_common::policy::PolicyBundle;
use stride_common::rollout::EpisodeSummary;
use stride_learner::ppo::UpdateStats;
use stride_learner::runs::metrics::{
    CsvLog, EPISODES_HEADER, UPDATES_HEADER, UpdateRow, episode_line, update_line,
};
use stride_learner::trainer::{EpisodeStats, SerialTrainer, evaluate};
use stride_learner::trainer_env::TrainerVecEnv;
use tracing::{debug, info};

const WALKER_PRESET: &str = include_str!("../deploy/configs/bipedal-walker.toml");
const HARDCORE_PRESET: &str = include_str!("../deploy/configs/bipedal-walker-hardcore.toml");
/// Episodes in the window behind the recent mean return and length of updates.csv.
const RECENT_EPISODES: usize = 100;
/// The final test evaluation resets from base seed `seed + TEST_SEED_OFFSET` (wrapping).
const TEST_SEED_OFFSET: u64 = 1 << 40;
/// Every validation evaluation resets from base seed `seed + VALIDATION_SEED_OFFSET`
/// (wrapping): the same episodes each time, so that eval points differ by the policy alone
/// and not by the luck of the terrain. (SB3's `EvalCallback` instead lets its eval env run
/// on; fixed seeds are the validation set of supervised learning.)
const VALIDATION_SEED_OFFSET: u64 = 1 << 41;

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
    /// Output folder for updates.csv, episodes.csv, validation.csv, best.bundle,
    /// final.bundle, config.toml and eval.csv; default runs/<env>-seed<S>-<unix time>.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Evaluation episodes for each of the best and final bundles (0 skips evaluation).
    #[arg(long, default_value_t = 100)]
    eval_episodes: usize,
    /// Env copies that share the evaluation episodes (test and validation).
    #[arg(long, default_value_t = 10)]
    eval_envs: usize,
    /// Updates between validation evaluations, which choose best.bundle; the last update is
    /// always evaluated. 0 turns validation off, and then no best.bundle is written.
    #[arg(long, default_value_t = 5)]
    eval_every: u64,
    /// Episodes in each validation evaluation: mean action, frozen normalisation, on
    /// validation seeds disjoint from the training and test seeds (0 turns validation off).
    #[arg(long, default_value_t = 20)]
    eval_during_episodes: usize,
}

impl TrainArgs {
    /// Whether update `update` (counted from 1) gets a validation evaluation.
    fn validates(&self, update: u64, last: bool) -> bool {
        self.eval_every > 0
            && self.eval_during_episodes > 0
            && (last || update.is_multiple_of(self.eval_every))
    }
}

/// Trains, writes the outputs and prints the evaluation of the best and final bundles.
pub fn run(args: &TrainArgs) -> anyhow::Result<()> {
    let (cfg, env_config) = resolve_config(args)?;
    SeedPlan::new(&cfg, env_config.time_limit(), args)?.check()?;
    let out = args.out.clone().unwrap_or_else(|| default_out_dir(&cfg));
    fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let cfg_text = toml::to_string(&cfg).context("serialising the config")?;
    write_atomic(&out.join("config.toml"), cfg_text.as_bytes())?;
    let mut logs = Logs::create(&out)?;

    let env = TrainerVecEnv::new(env_config, cfg.num_envs);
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
    let validation_seed = cfg.seed.wrapping_add(VALIDATION_SEED_OFFSET);
    let mut validation_env = TrainerVecEnv::new(env_config, args.eval_envs.max(1));
    let mut best = BestBundle::default();
    let start = Instant::now();
    while !trainer.is_done() {
        let report = trainer.train_iteration().context("training iteration")?;
        let update = trainer.learner().num_updates();
        let finished = trainer.env_mut().take_episodes();
        // Collected by the policy before this update, which trained on them.
        logs.episodes(report.global_step, update - 1, &finished)?;
        recent.extend(finished);
        let bundle = trainer.bundle();
        let validation = if args.validates(update, trainer.is_done()) {
            let episodes = evaluate(
                &bundle,
                &mut validation_env,
                args.eval_during_episodes,
                validation_seed,
            )
            .with_context(|| format!("validating update {update}"))?;
            Some(EvalSummary::of(&episodes))
        } else {
            None
        };
        let elapsed = start.elapsed().as_secs_f64();
        let row = Row {
            global_step: report.global_step,
            update,
            recent_return: recent.mean_return(),
            recent_length: recent.mean_length(),
            recent_finished: recent.finished_fraction(),
            stats: report.update,
            sps: report.global_step as f64 / elapsed.max(1e-9),
            validation,
        };
        logs.update(&row, recent.total, elapsed)?;
        debug!(
            global_step = row.global_step,
            charts_episodic_return = row.recent_return,
            eval_mean_return = row.validation.as_ref().map(|v| v.mean),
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

        write_atomic(&final_path, &bundle.to_bytes())?;
        if let Some(mean) = row.validation.as_ref().map(|v| v.mean)
            && let Some(kept) = best.offer(mean, bundle)
        {
            write_atomic(&best_path, &kept.to_bytes())?;
            info!(update, eval_mean_return = mean, "new best bundle");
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
    let solved = f64::from(cfg.env_id.reward_threshold());
    let mut eval_csv = String::from("bundle,episode,return,length\n");
    let eval_seed = cfg.seed.wrapping_add(TEST_SEED_OFFSET);
    let mut candidates = vec![("final", &final_bundle, None)];
    if let Some((mean, bundle)) = &best.0 {
        candidates.insert(0, ("best", bundle, Some(*mean)));
    }
    for (name, bundle, validation_mean) in candidates {
        let mut env = TrainerVecEnv::new(env_config, args.eval_envs.max(1));
        let episodes = evaluate(bundle, &mut env, args.eval_episodes, eval_seed)
            .with_context(|| format!("evaluating the {name} bundle"))?;
        for (i, e) in episodes.iter().enumerate() {
            eval_csv.push_str(&format!(
                "{name},{i},{},{}\n",
                e.episodic_return, e.episodic_length
            ));
        }
        let s = EvalSummary::of(&episodes);
        let when = match validation_mean {
            Some(m) => format!(
                " (update {}, validation return({}) {m:.1})",
                bundle.version, args.eval_during_episodes
            ),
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
            if s.mean >= solved {
                format!("solved (≥ {solved})")
            } else {
                format!("below the {solved} threshold")
            }
        );
    }
    write_atomic(&out.join("eval.csv"), eval_csv.as_bytes())?;
    Ok(())
}

/// The config from `--config` (or the embedded preset) with the flags applied and checked,
/// and the env it describes.
fn resolve_config(args: &TrainArgs) -> anyhow::Result<(TrainConfig, EnvConfig)> {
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
        cfg.env_id = EnvId::BipedalWalkerHardcore;
    }
    cfg.validate()
        .context("invalid config after the command-line overrides")?;
    Ok((cfg.clone(), EnvConfig::new(cfg.env_id)))
}

fn default_out_dir(cfg: &TrainConfig) -> PathBuf {
    let env = cfg.env_id.name();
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

/// The validated bundle with the best validation mean so far, and that mean.
#[derive(Default)]
struct BestBundle(Option<(f64, PolicyBundle)>);

impl BestBundle {
    /// Keeps `bundle` if its validation `mean` beats every earlier one (an equal mean keeps
    /// the earlier bundle, a NaN never wins) and returns it; `None` if it was not kept.
    fn offer(&mut self, mean: f64, bundle: PolicyBundle) -> Option<&PolicyBundle> {
        let better = !mean.is_nan() && self.0.as_ref().is_none_or(|(m, _)| mean > *m);
        if !better {
            return None;
        }
        self.0 = Some((mean, bundle));
        self.0.as_ref().map(|(_, b)| b)
    }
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

/// What is known after one update, for the metric files and the progress line.
struct Row {
    global_step: u64,
    update: u64,
    recent_return: Option<f64>,
    recent_length: Option<f64>,
    recent_finished: Option<f64>,
    stats: UpdateStats,
    sps: f64,
    /// The validation evaluation of this update's bundle, on updates that have one.
    validation: Option<EvalSummary>,
}

/// Header of validation.csv: one row per validation evaluation (SB3's `EvalCallback` logs
/// the same as `eval/mean_reward` and `eval/mean_ep_length`). The mean is written in full, as
/// best.bundle was chosen by it.
const VALIDATION_HEADER: &str = "version,env_steps,episodes,mean_return,std_return,mean_length";

/// The run's metric files, flushed after every update so a running job can be watched or
/// plotted: updates.csv and episodes.csv in the learner's formats (actor id 0), and
/// validation.csv. Files left by an earlier run in the same folder are started over.
struct Logs {
    updates: CsvLog,
    episodes: CsvLog,
    validation: CsvLog,
}

impl Logs {
    fn create(out: &Path) -> anyhow::Result<Self> {
        let open = |name: &str, header: &str| CsvLog::open(&out.join(name), header, |_| false);
        Ok(Self {
            updates: open("updates.csv", UPDATES_HEADER)?,
            episodes: open("episodes.csv", EPISODES_HEADER)?,
            validation: open("validation.csv", VALIDATION_HEADER)?,
        })
    }

    /// Books episodes that finished by `env_steps` under policy version `version`.
    fn episodes(
        &mut self,
        env_steps: u64,
        version: u64,
        finished: &[EpisodeRecord],
    ) -> anyhow::Result<()> {
        for e in finished {
            let line = episode_line(env_steps, version, 0, &EpisodeSummary::from(e));
            self.episodes.row(&line)?;
        }
        Ok(())
    }

    /// Writes the update's row (and its validation row) and flushes every file.
    fn update(&mut self, r: &Row, episodes: u64, wall_seconds: f64) -> anyhow::Result<()> {
        self.updates.row(&update_line(&UpdateRow {
            version: r.update,
            env_steps: r.global_step,
            wall_seconds,
            sps: r.sps,
            stats: r.stats,
            episodes,
            recent: r.recent_return.zip(r.recent_length),
        }))?;
        if let Some(v) = &r.validation {
            self.validation.row(&format!(
                "{},{},{},{},{:.3},{:.1}",
                r.update, r.global_step, v.episodes, v.mean, v.std, v.mean_length
            ))?;
        }
        self.updates.flush()?;
        self.episodes.flush()?;
        self.validation.flush()?;
        Ok(())
    }
}

fn progress_line(r: &Row, updates: u64, total: u64, elapsed: f64) -> String {
    let fmt = |v: Option<f64>, prec: usize| v.map_or("-".into(), |v| format!("{v:.prec$}"));
    let eta = (total.saturating_sub(r.global_step)) as f64 / r.sps.max(1e-9);
    let validation = r.validation.as_ref().map_or(String::new(), |v| {
        format!("  validation({}) {:.1}", v.episodes, v.mean)
    });
    format!(
        "update {}/{updates}  step {}/{total}  {:.0} SPS  return(100) {}  length {}  \
         finished {}%  ev {:.2}  kl {:.4}  clip {:.3}  elapsed {:.0}s  eta {:.0}s{validation}",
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

/// Where every episode's seed comes from, as offsets from the master seed `cfg.seed`: the
/// seed itself is `cfg.seed + offset`, wrapping like [`stride_common::env::VecEnv`]'s, which
/// gives episode `j` of copy `k` of an `N`-copy env with base seed `b` the seed `b + j·N + k`.
///
/// - training: base offset 0, so offsets `[0, (S + 1)·N)` for `S` steps per copy (each step
///   ends at most one episode, and each copy starts one more than it ends);
/// - test (the final evaluation of best and final): base [`TEST_SEED_OFFSET`] = 2^40;
/// - validation (choosing best.bundle): base [`VALIDATION_SEED_OFFSET`] = 2^41.
///
/// An evaluation of `E` episodes on `N` copies ends within `⌈E/N⌉·L` steps for a time limit
/// `L`, so it stays below `(⌈E/N⌉·L + 1)·N` past its base. The ranges are disjoint unless a
/// run asks for about 2^40 steps, which [`SeedPlan::check`] refuses.
#[derive(Clone, Debug, PartialEq)]
struct SeedPlan {
    training: Range<u64>,
    validation: Range<u64>,
    test: Range<u64>,
}

impl SeedPlan {
    fn new(cfg: &TrainConfig, time_limit: u32, args: &TrainArgs) -> anyhow::Result<Self> {
        let lane = |base: u64, span: Option<u64>| {
            span.and_then(|s| base.checked_add(s).map(|end| base..end))
                .context("seed range overflows u64: too many steps or episodes")
        };
        let envs = args.eval_envs.max(1);
        Ok(Self {
            training: lane(0, training_seed_span(cfg))?,
            validation: lane(
                VALIDATION_SEED_OFFSET,
                eval_seed_span(args.eval_during_episodes, envs, time_limit),
            )?,
            test: lane(
                TEST_SEED_OFFSET,
                eval_seed_span(args.eval_episodes, envs, time_limit),
            )?,
        })
    }

    /// Fails if any two of the ranges share a seed.
    fn check(&self) -> anyhow::Result<()> {
        let meet = |a: &Range<u64>, b: &Range<u64>| a.start < b.end && b.start < a.end;
        for (name, a, b) in [
            ("training and validation", &self.training, &self.validation),
            ("training and test", &self.training, &self.test),
            ("validation and test", &self.validation, &self.test),
        ] {
            if meet(a, b) {
                bail!(
                    "the {name} seeds overlap ({a:?} and {b:?} past the seed): run fewer steps or episodes"
                );
            }
        }
        Ok(())
    }
}

/// Seeds (counted from the base) a training run may reset with: see [`SeedPlan`].
fn training_seed_span(cfg: &TrainConfig) -> Option<u64> {
    let updates = cfg.total_timesteps.div_ceil(cfg.batch_size() as u64);
    let steps_per_copy = updates.checked_mul(cfg.num_steps as u64)?;
    steps_per_copy
        .checked_add(1)?
        .checked_mul(cfg.num_envs as u64)
}

/// Seeds (counted from the base) an evaluation of `episodes` episodes on `envs` copies may
/// reset with, under a time limit of `time_limit` steps: see [`SeedPlan`].
fn eval_seed_span(episodes: usize, envs: usize, time_limit: u32) -> Option<u64> {
    let per_copy = (episodes.div_ceil(envs) as u64).checked_mul(u64::from(time_limit))?;
    per_copy.checked_add(1)?.checked_mul(envs as u64)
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
    use stride_learner::trainer::SerialTrainer;

    fn args() -> TrainArgs {
        TrainArgs {
            config: None,
            total_steps: None,
            seed: None,
            hardcore: false,
            out: None,
            eval_episodes: 100,
            eval_envs: 10,
            eval_every: 5,
            eval_during_episodes: 20,
        }
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stride-train-{name}-{}", std::process::id()));
        fs::create_dir_all(&dir).expect("temp dir");
        dir
    }

    #[test]
    fn flags_override_the_embedded_presets() {
        let (cfg, env) = resolve_config(&args()).expect("preset");
        assert_eq!((cfg.env_id, cfg.num_envs), (EnvId::BipedalWalker, 32));
        assert_eq!(env.id, EnvId::BipedalWalker);
        let (cfg, env) = resolve_config(&TrainArgs {
            total_steps: Some(1234),
            seed: Some(9),
            hardcore: true,
            ..args()
        })
        .expect("hardcore preset");
        assert_eq!(
            (cfg.env_id, cfg.total_timesteps, cfg.seed),
            (EnvId::BipedalWalkerHardcore, 1234, 9)
        );
        assert_eq!(cfg.num_envs, 16, "the hardcore preset");
        assert_eq!(env.id, EnvId::BipedalWalkerHardcore);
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

    /// The seed formulas of [`SeedPlan`]: validation seeds never meet training or test seeds,
    /// for both presets, default and large evaluation settings, and a master seed near
    /// `u64::MAX` (where the seeds wrap).
    #[test]
    fn validation_seeds_never_meet_training_or_test_seeds() {
        let meet = |a: &Range<u64>, b: &Range<u64>| a.start < b.end && b.start < a.end;
        for hardcore in [false, true] {
            for seed in [0, 1, 2, 3, u64::MAX - 5] {
                for (eval_episodes, eval_during_episodes, eval_envs) in
                    [(100, 20, 10), (10_000, 10_000, 1), (0, 0, 0)]
                {
                    let a = TrainArgs {
                        seed: Some(seed),
                        hardcore,
                        total_steps: Some(100_000_000),
                        eval_episodes,
                        eval_during_episodes,
                        eval_envs,
                        ..args()
                    };
                    let (cfg, walker) = resolve_config(&a).expect("preset");
                    let plan = SeedPlan::new(&cfg, walker.time_limit(), &a).expect("plan");
                    plan.check().expect("disjoint");
                    assert!(!meet(&plan.validation, &plan.training), "{plan:?}");
                    assert!(!meet(&plan.validation, &plan.test), "{plan:?}");
                    assert!(!meet(&plan.training, &plan.test), "{plan:?}");
                    // The test seeds are those the final evaluation has always used.
                    assert_eq!(plan.test.start, 1 << 40);
                }
            }
        }
        // 2^40 training steps would run into the test seeds, and are refused.
        let a = TrainArgs {
            total_steps: Some(1 << 40),
            ..args()
        };
        let (cfg, walker) = resolve_config(&a).expect("preset");
        let err = SeedPlan::new(&cfg, walker.time_limit(), &a)
            .and_then(|p| p.check())
            .expect_err("overlap");
        assert!(format!("{err:#}").contains("training and test"), "{err:#}");
    }

    /// The spans of [`SeedPlan`] cover the seeds the trainer and `evaluate` really use: every
    /// finished episode's seed lies in its range (with a 30-step limit, so that episodes end).
    #[test]
    fn the_seed_spans_cover_the_seeds_actually_used() {
        let env_config = EnvConfig {
            id: EnvId::BipedalWalker,
            max_episode_steps: Some(30),
        };
        let cfg = TrainConfig::from_toml_str(
            "seed = 11\ntotal_timesteps = 256\nnum_envs = 2\nnum_steps = 64\n\
             [ppo]\nn_epochs = 1\nminibatch_size = 64\n",
        )
        .expect("config");
        let mut trainer =
            SerialTrainer::new(TrainerVecEnv::new(env_config, 2), cfg.clone()).expect("trainer");
        let mut records = Vec::new();
        while !trainer.is_done() {
            trainer.train_iteration().expect("iteration");
            records.extend(trainer.env_mut().take_episodes());
        }
        let span = training_seed_span(&cfg).expect("span");
        assert!(records.len() >= 4, "{records:?}");
        assert!(
            records.iter().all(|r| r.seed.wrapping_sub(cfg.seed) < span),
            "{records:?}"
        );

        let base = cfg.seed.wrapping_add(VALIDATION_SEED_OFFSET);
        let mut env = TrainerVecEnv::new(env_config, 3);
        let episodes = evaluate(&trainer.bundle(), &mut env, 7, base).expect("eval");
        assert_eq!(episodes.len(), 7);
        let records = env.take_episodes();
        let span = eval_seed_span(7, 3, 30).expect("span");
        assert!(records.len() >= 7, "{records:?}");
        assert!(
            records.iter().all(|r| r.seed.wrapping_sub(base) < span),
            "{records:?}"
        );
    }

    #[test]
    fn the_best_bundle_is_the_one_with_the_best_validation_mean() {
        let trainer = SerialTrainer::new(
            TrainerVecEnv::new(EnvId::BipedalWalker.into(), 2),
            TrainConfig::from_toml_str("num_envs = 2\nnum_steps = 64\n").expect("config"),
        )
        .expect("trainer");
        let version = |v| PolicyBundle {
            version: v,
            ..trainer.bundle()
        };
        let mut best = BestBundle::default();
        let kept: Vec<Option<u64>> = [(1, -5.0), (2, 7.0), (3, 3.0), (4, 7.0), (5, f64::NAN)]
            .into_iter()
            .map(|(v, mean)| best.offer(mean, version(v)).map(|b| b.version))
            .collect();
        assert_eq!(kept, [Some(1), Some(2), None, None, None]);
        assert_eq!(best.0.map(|(m, b)| (m, b.version)), Some((7.0, 2)));
    }

    /// A whole tiny run: metric files `stride plot` reads, loadable bundles, evaluation output.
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
        // Three updates, validated at update 2 (the --eval-every multiple) and 3 (the last).
        run(&TrainArgs {
            config: Some(config),
            total_steps: Some(384),
            seed: Some(3),
            out: Some(out.clone()),
            eval_episodes: 2,
            eval_envs: 2,
            eval_every: 2,
            eval_during_episodes: 2,
            ..args()
        })
        .expect("run");
        let read = |name: &str| fs::read_to_string(out.join(name)).expect(name);
        let updates = read("updates.csv");
        let lines: Vec<&str> = updates.lines().collect();
        assert_eq!(lines[0], UPDATES_HEADER);
        assert_eq!(lines.len(), 4, "header and one row per update: {updates}");
        assert!(lines[3].starts_with("3,384,"), "{updates}");
        let episodes = read("episodes.csv");
        assert_eq!(episodes.lines().next(), Some(EPISODES_HEADER));
        assert!(
            episodes.lines().count() > 1,
            "some episodes ended: {episodes}"
        );
        // Each episode is booked under the version that collected it: 0, 1 or 2.
        for line in episodes.lines().skip(1) {
            let version: u64 = line
                .split(',')
                .nth(1)
                .expect("version")
                .parse()
                .expect("int");
            assert!(version < 3, "{line}");
        }
        // The validated updates, 2 and 3, in validation.csv.
        let validation = read("validation.csv");
        let rows: Vec<Vec<&str>> = validation
            .lines()
            .skip(1)
            .map(|l| l.split(',').collect())
            .collect();
        assert_eq!(validation.lines().next(), Some(VALIDATION_HEADER));
        assert_eq!(rows.iter().map(|r| r[0]).collect::<Vec<_>>(), ["2", "3"]);
        let mean = |r: &Vec<&str>| -> f64 { r[3].parse().expect("mean_return") };
        let (v2, v3) = (mean(&rows[0]), mean(&rows[1]));
        // `stride plot` reads the run like a learner's.
        let plots = stride_tools::plot::plot_runs(std::slice::from_ref(&out), &dir.join("plots"))
            .expect("the run plots");
        assert!(!plots.is_empty());
        let fin = PolicyBundle::from_bytes(&fs::read(out.join("final.bundle")).expect("final"))
            .expect("final bundle parses");
        assert_eq!(fin.version, 3);
        assert!(fin.obs_norm.is_some());
        // best.bundle is the validated bundle with the best validation mean (the earlier on
        // a tie), written on its eval update.
        let best = PolicyBundle::from_bytes(&fs::read(out.join("best.bundle")).expect("best"))
            .expect("best bundle parses");
        assert_eq!(best.version, if v3 > v2 { 3 } else { 2 }, "{validation}");
        let eval = fs::read_to_string(out.join("eval.csv")).expect("eval");
        assert_eq!(eval.lines().filter(|l| l.starts_with("final,")).count(), 2);
        assert_eq!(eval.lines().filter(|l| l.starts_with("best,")).count(), 2);
        let cfg = fs::read_to_string(out.join("config.toml")).expect("config");
        assert!(cfg.contains("total_timesteps = 384"), "{cfg}");
        fs::remove_dir_all(&dir).ok();
    }
}
