//! Run directories: what a training run keeps on disk, and the recorder that keeps it.
//!
//! ```text
//! runs/<name>/
//!   config.toml            the resolved training config
//!   updates.csv            one row per update (losses, KL, SPS, recent return); see metrics
//!   episodes.csv           one row per finished training episode
//!   events.out.tfevents.*  the same curves for TensorBoard (one file per session)
//!   eval-final.json        the closing evaluation of the last checkpoint (`stride train`,
//!   eval-best.json         `train-serial`), and of the best one where that is another version
//!   train-summary.json     each session's env steps, wall seconds, steps/s and actors, and
//!                          the policy a run started from (`--init-from`)
//!   checkpoints/
//!     last.ckpt            after every update
//!     best.ckpt            the update with the best mean return of the recent episodes
//!     v000010.ckpt ...     every `checkpoint_every` updates, kept
//! ```
//!
//! Layout:
//! - [`checkpoint`]: [`Checkpoint`], its checksummed format, atomic writes, [`load_policy`].
//! - [`metrics`]: the CSV files.
//!
//! Starting on a directory that holds a checkpoint resumes the run ([`RunDir::prepare`]):
//! the newest good checkpoint is restored (a truncated or corrupt one is reported and the
//! previous one used) and metric rows written after it are dropped.

use std::path::{Path, PathBuf};
use std::time::Instant;

use stride_common::config::TrainConfig;
use stride_common::rollout::EpisodeSummary;
use tracing::{info, warn};

pub mod checkpoint;
pub mod metrics;

pub use checkpoint::{Checkpoint, Progress, StartedFrom, load_init, load_policy};

use crate::error::Error;
use crate::tfevents::EventWriter;
use crate::training_state::AssemblerState;
use crate::training_state::Books;
use metrics::{CsvLog, EPISODES_HEADER, UPDATES_HEADER, UpdateRow, field_u64};

/// A run directory's paths.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The run directory at `root` (nothing is created).
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The resolved training config.
    pub fn config_path(&self) -> PathBuf {
        self.root.join("config.toml")
    }

    /// The checkpoints folder.
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// The checkpoint written after every update.
    pub fn last_path(&self) -> PathBuf {
        self.checkpoints().join("last.ckpt")
    }

    /// The checkpoint of the best recent mean return.
    pub fn best_path(&self) -> PathBuf {
        self.checkpoints().join("best.ckpt")
    }

    /// The closing evaluation's JSON of the checkpoint labelled `label` (`final` or `best`):
    /// `eval-<label>.json`, written by `stride train` and `stride train-serial` (the learner
    /// itself never writes it).
    pub fn eval_path(&self, label: &str) -> PathBuf {
        self.root.join(format!("eval-{label}.json"))
    }

    /// `train-summary.json`: the env steps and wall time of each session of `stride train`
    /// and `stride train-serial` in this directory (the learner itself never writes it).
    pub fn train_summary_path(&self) -> PathBuf {
        self.root.join("train-summary.json")
    }

    /// The periodic checkpoint of `version`.
    pub fn periodic_path(&self, version: u64) -> PathBuf {
        self.checkpoints().join(format!("v{version:06}.ckpt"))
    }

    /// Reads the saved config.
    pub fn read_config(&self) -> Result<TrainConfig, Error> {
        let path = self.config_path();
        let text = std::fs::read_to_string(&path)
            .map_err(Error::io(format!("reading {}", path.display())))?;
        Ok(TrainConfig::from_toml_str(&text)?)
    }

    /// The run directory a checkpoint, policy bundle or run directory at `path` belongs to:
    /// `path` itself, its folder, or the folder above (`RUN/checkpoints/x.ckpt`), whichever
    /// first holds a `config.toml`.
    pub fn containing(path: &Path) -> Option<RunDir> {
        let start = if path.is_dir() {
            Some(path)
        } else {
            path.parent()
        };
        std::iter::successors(start, |p| p.parent())
            .take(3)
            .map(RunDir::new)
            .find(|run| run.config_path().is_file())
    }

    /// The newest checkpoint that reads back whole: `last`, else the periodic ones from the
    /// newest down. Each unreadable one is logged with its reason; `Ok(None)` if there are
    /// none at all, an error if there are some but none is good.
    pub fn latest_checkpoint(&self) -> Result<Option<(PathBuf, Checkpoint)>, Error> {
        let mut candidates = vec![self.last_path()];
        let mut periodic: Vec<(u64, PathBuf)> = match std::fs::read_dir(self.checkpoints()) {
            Ok(entries) => entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter_map(|p| {
                    let name = p.file_name()?.to_str()?;
                    let v = name
                        .strip_prefix('v')?
                        .strip_suffix(".ckpt")?
                        .parse()
                        .ok()?;
                    Some((v, p))
                })
                .collect(),
            Err(_) => Vec::new(),
        };
        periodic.sort();
        candidates.extend(periodic.into_iter().rev().map(|(_, p)| p));
        let mut failures = Vec::new();
        for path in candidates.into_iter().filter(|p| p.exists()) {
            match Checkpoint::read(&path) {
                Ok(c) => return Ok(Some((path, c))),
                Err(e) => {
                    warn!("skipping a bad checkpoint: {e}");
                    failures.push(e.to_string());
                }
            }
        }
        if failures.is_empty() {
            Ok(None)
        } else {
            Err(Error::BadCheckpoint {
                path: self.checkpoints(),
                reason: format!("no checkpoint reads back whole: {}", failures.join("; ")),
            })
        }
    }

    /// Gets the directory ready for a session of `cfg`: a fresh run (directories created,
    /// config written) or, if a checkpoint is there, the run to resume, whose saved config
    /// must equal `cfg` apart from `total_timesteps` (a run may be extended).
    pub fn prepare(&self, cfg: &TrainConfig) -> Result<Option<Checkpoint>, Error> {
        let ckpts = self.checkpoints();
        std::fs::create_dir_all(&ckpts)
            .map_err(Error::io(format!("creating {}", ckpts.display())))?;
        let resumed = self.latest_checkpoint()?;
        if let Some((path, checkpoint)) = resumed {
            let mut saved = self.read_config()?;
            saved.total_timesteps = cfg.total_timesteps;
            if &saved != cfg {
                return Err(Error::StateMismatch(format!(
                    "{} holds a run with another config ({}); resume it with that config, \
                     or start a new run in another directory",
                    self.root.display(),
                    self.config_path().display()
                )));
            }
            info!(
                path = %path.display(),
                version = checkpoint.version(),
                env_steps = checkpoint.state.env_steps,
                "resuming the run"
            );
            self.write_config(cfg)?;
            return Ok(Some(checkpoint));
        }
        self.write_config(cfg)?;
        Ok(None)
    }

    fn write_config(&self, cfg: &TrainConfig) -> Result<(), Error> {
        let text = toml::to_string(cfg)
            .map_err(|e| Error::StateMismatch(format!("cannot write the config: {e}")))?;
        checkpoint::write_atomically(&self.config_path(), text.as_bytes())
    }
}

/// What the update thread knows after an update, for the run directory.
#[derive(Clone, Debug)]
pub struct UpdateRecord {
    /// The training state after the update.
    pub state: AssemblerState,
    /// The status counters after it.
    pub books: Books,
    /// The update's statistics.
    pub stats: crate::ppo::UpdateStats,
    /// Env steps per second over the status window.
    pub sps: f64,
    /// Mean return and length of the recent episodes.
    pub recent: Option<(f64, f64)>,
    /// Connected actors.
    pub actors: usize,
}

/// Writes a run's metrics and checkpoints as training goes; owned by the update thread.
pub struct Recorder {
    dir: RunDir,
    updates: CsvLog,
    episodes: CsvLog,
    events: Option<EventWriter>,
    checkpoint_every: u64,
    progress: Progress,
    wall_before: f64,
    session_started: Instant,
}

impl Recorder {
    /// Opens the metric files of a [`RunDir::prepare`]d directory for a session that starts
    /// from `resumed` (or from scratch), keeping only rows up to the restored version. A
    /// fresh run's checkpoints record `started_from`, the trained policy it starts from if
    /// any; a resumed run's keep what its checkpoint says.
    pub fn open(
        dir: RunDir,
        resumed: Option<&Checkpoint>,
        checkpoint_every: u64,
        started_from: Option<StartedFrom>,
    ) -> Result<Self, Error> {
        let version = resumed.map_or(0, Checkpoint::version);
        let updates = CsvLog::open(&dir.root.join("updates.csv"), UPDATES_HEADER, |l| {
            field_u64(l, 0).is_some_and(|v| v <= version)
        })?;
        // An episode booked at version v was trained on by update v + 1.
        let episodes = CsvLog::open(&dir.root.join("episodes.csv"), EPISODES_HEADER, |l| {
            field_u64(l, 1).is_some_and(|v| v < version)
        })?;
        let events = match EventWriter::create(dir.root()) {
            Ok(w) => Some(w),
            Err(e) => {
                warn!("no TensorBoard events for this session: {e}");
                None
            }
        };
        let progress = match resumed {
            Some(c) => Progress {
                generation: c.progress.generation + 1,
                ..c.progress.clone()
            },
            None => Progress {
                started_from,
                ..Progress::default()
            },
        };
        Ok(Self {
            dir,
            updates,
            episodes,
            events,
            checkpoint_every: checkpoint_every.max(1),
            wall_before: progress.wall_seconds,
            progress,
            session_started: Instant::now(),
        })
    }

    /// The run's progress (its generation counts this session).
    pub fn progress(&self) -> &Progress {
        &self.progress
    }

    /// Books finished episodes.
    pub fn episodes(&mut self, env_steps: u64, version: u64, actor: u64, eps: &[EpisodeSummary]) {
        for e in eps {
            let line = metrics::episode_line(env_steps, version, actor, e);
            if let Err(e) = self.episodes.row(&line) {
                warn!("{e}");
            }
        }
    }

    /// Records an update: the metric rows, TensorBoard scalars, and the checkpoints (`last`
    /// always, `best` when the recent mean return improved, a periodic one every
    /// `checkpoint_every` updates). Checkpoint failures are returned; the caller decides.
    pub fn update(&mut self, r: UpdateRecord) -> Result<(), Error> {
        let version = r.state.bundle.version;
        self.progress.wall_seconds =
            self.wall_before + self.session_started.elapsed().as_secs_f64();
        let row = UpdateRow {
            version,
            env_steps: r.state.env_steps,
            wall_seconds: self.progress.wall_seconds,
            sps: r.sps,
            stats: r.stats,
            episodes: r.books.episodes_total,
            recent: r.recent,
        };
        let logged = self
            .updates
            .row(&metrics::update_line(&row))
            .and_then(|()| self.updates.flush())
            .and_then(|()| self.episodes.flush());
        if let Err(e) = logged {
            warn!("{e}");
        }
        self.scalars(&row, r.actors);

        let improved = match (r.recent, self.progress.best_mean_return) {
            (Some((mean, _)), Some(best)) => mean > best,
            (Some(_), None) => true,
            (None, _) => false,
        };
        if improved {
            self.progress.best_mean_return = r.recent.map(|(m, _)| m);
        }
        let checkpoint = Checkpoint {
            state: r.state,
            books: r.books,
            progress: self.progress.clone(),
        };
        let bytes = checkpoint.to_bytes()?;
        checkpoint::write_atomically(&self.dir.last_path(), &bytes)?;
        if improved {
            checkpoint::write_atomically(&self.dir.best_path(), &bytes)?;
        }
        if version.is_multiple_of(self.checkpoint_every) {
            checkpoint::write_atomically(&self.dir.periodic_path(version), &bytes)?;
        }
        Ok(())
    }

    fn scalars(&mut self, row: &UpdateRow, actors: usize) {
        let Some(events) = self.events.as_mut() else {
            return;
        };
        let s = &row.stats;
        let mut values: Vec<(&str, f32)> = vec![
            ("charts/SPS", row.sps as f32),
            ("charts/learning_rate", s.learning_rate),
            ("losses/policy_loss", s.policy_loss),
            ("losses/value_loss", s.value_loss),
            ("losses/entropy", s.entropy),
            ("losses/approx_kl", s.approx_kl),
            ("losses/clipfrac", s.clipfrac),
            ("losses/explained_variance", s.explained_variance),
            ("losses/grad_norm", s.grad_norm),
            ("losses/stale_share", s.stale_share),
            ("losses/behaviour_kl", s.behaviour_kl),
            ("system/policy_version", row.version as f32),
            ("system/actors", actors as f32),
        ];
        if let Some((ret, len)) = row.recent {
            values.push(("charts/episodic_return", ret as f32));
            values.push(("charts/episodic_length", len as f32));
        }
        let step = i64::try_from(row.env_steps).unwrap_or(i64::MAX);
        let wall = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64());
        if let Err(e) = events
            .scalars(step, wall, &values)
            .and_then(|()| events.flush())
        {
            warn!("writing TensorBoard events: {e}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ppo::assembler::BatchAssembler;
    use crate::ppo::assembler::tests::{AD, OD, config as normalising_config};
    use checkpoint::tests::{feed, lossy_as_variances, sample};
    use stride_common::policy::{ObsNormalizer, RunningMeanStd};

    fn temp_run(name: &str) -> RunDir {
        let dir = std::env::temp_dir().join(format!("stride-run-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        RunDir::new(dir)
    }

    fn config() -> TrainConfig {
        TrainConfig::from_toml_str(
            "env_id = \"BipedalWalker-v3\"\nnum_envs = 2\nnum_steps = 8\ntotal_timesteps = 64\n\
             [policy]\nhidden_sizes = [8]\n[ppo]\nminibatch_size = 8\nn_epochs = 1\n",
        )
        .expect("config")
    }

    /// Each part of a learner's state that a resumed run must continue from, as bits.
    fn parts(s: &AssemblerState) -> Vec<(&'static str, Vec<u64>)> {
        let f32s = |v: &[f32]| {
            v.iter()
                .map(|x| u64::from(x.to_bits()))
                .collect::<Vec<u64>>()
        };
        let f64s = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<u64>>();
        let rms = |r: Option<&RunningMeanStd>| {
            r.map_or_else(Vec::new, |r| {
                let mut bits = vec![r.count().to_bits()];
                bits.extend(r.mean().iter().chain(r.m2()).map(|x| x.to_bits()));
                bits
            })
        };
        let mut rng = s.optimizer.rng.clone();
        let opt = &s.optimizer;
        vec![
            ("version", vec![s.bundle.version]),
            ("weights", f32s(s.bundle.policy.params())),
            ("Adam first moments", f32s(&opt.adam_m)),
            ("Adam second moments", f32s(&opt.adam_v)),
            ("Adam steps and updates", vec![opt.adam_steps, opt.updates]),
            (
                "minibatch generator (its next draws)",
                (0..4).map(|_| rand::Rng::next_u64(&mut rng)).collect(),
            ),
            (
                "observation statistics",
                rms(s.bundle.obs_norm.as_ref().map(ObsNormalizer::stats)),
            ),
            (
                "reward-scaling statistics",
                rms(s.bundle.return_stats.as_ref()),
            ),
            (
                "reward-scaling streams",
                s.return_streams
                    .iter()
                    .flat_map(|(&actor, r)| std::iter::once(actor).chain(f64s(r)))
                    .collect(),
            ),
            ("env steps", vec![s.env_steps]),
        ]
    }

    /// A run that stops after its second update and resumes from the checkpoint file the
    /// recorder wrote (through [`RunDir::prepare`], as the learner does) continues bit for
    /// bit like the run that never stopped, fed the same fragments: the same update
    /// statistics, weights, Adam moments, observation statistics, reward scaling (statistics
    /// and each actor's return streams) and minibatch generator after every further update.
    /// The saved statistics are ones the policy bundle's variance form does not hold exactly.
    #[test]
    fn a_run_resumed_from_its_checkpoint_file_continues_bit_identically() {
        let run = temp_run("continue");
        let cfg = normalising_config();
        let mut uninterrupted = BatchAssembler::new(&cfg, OD, AD, 0).expect("config");
        assert!(run.prepare(&cfg).expect("fresh").is_none());
        let mut recorder = Recorder::open(run.clone(), None, 1, None).expect("open");
        for version in 0..2 {
            let stats = feed(&mut uninterrupted, version);
            let record = UpdateRecord {
                state: uninterrupted.state(),
                books: Books::default(),
                stats,
                sps: 0.0,
                recent: None,
                actors: 2,
            };
            recorder.update(record).expect("checkpoint written");
        }
        drop(recorder);
        let saved = uninterrupted.state();
        let obs = saved.bundle.obs_norm.as_ref().expect("normaliser").stats();
        let returns = saved.bundle.return_stats.as_ref().expect("reward scaling");
        assert!(lossy_as_variances(obs) && lossy_as_variances(returns));

        let checkpoint = run.prepare(&cfg).expect("resume").expect("a checkpoint");
        assert_eq!(checkpoint.version(), 2);
        let mut resumed =
            BatchAssembler::resume(&cfg, OD, AD, 0, checkpoint.state).expect("restore");
        let same = |a: &BatchAssembler, b: &BatchAssembler, when: &str| {
            for ((name, x), (_, y)) in parts(&a.state()).into_iter().zip(parts(&b.state())) {
                assert!(x == y, "{name} differ {when}");
            }
        };
        same(&uninterrupted, &resumed, "on resuming");
        for version in 2..5 {
            let (a, b) = (
                feed(&mut uninterrupted, version),
                feed(&mut resumed, version),
            );
            assert_eq!(a, b, "update {version}'s statistics");
            same(
                &uninterrupted,
                &resumed,
                &format!("after update {}", version + 1),
            );
        }
        assert_eq!(uninterrupted.bundle(), resumed.bundle());
        assert_eq!(uninterrupted.state(), resumed.state());
        std::fs::remove_dir_all(run.root()).expect("cleanup");
    }

    #[test]
    fn a_corrupt_last_checkpoint_falls_back_to_the_newest_good_one() {
        let run = temp_run("fallback");
        assert_eq!(run.prepare(&config()).expect("fresh"), None);
        let mut c = sample();
        for v in [10, 20] {
            c.state.bundle.version = v;
            c.write(&run.periodic_path(v)).expect("write");
        }
        c.state.bundle.version = 23;
        c.write(&run.last_path()).expect("write");
        let (path, got) = run.latest_checkpoint().expect("read").expect("some");
        assert_eq!((path, got.version()), (run.last_path(), 23));

        // A crash that tore `last` (a file system without atomic rename) and a damaged v20.
        let bytes = std::fs::read(run.last_path()).expect("read");
        std::fs::write(run.last_path(), &bytes[..bytes.len() / 2]).expect("tear");
        let mut v20 = std::fs::read(run.periodic_path(20)).expect("read");
        let i = v20.len() - 3;
        v20[i] ^= 1;
        std::fs::write(run.periodic_path(20), v20).expect("damage");
        let (path, got) = run.latest_checkpoint().expect("read").expect("some");
        assert_eq!((path, got.version()), (run.periodic_path(10), 10));

        std::fs::write(run.periodic_path(10), b"STRIDECK").expect("damage");
        let err = run.latest_checkpoint().expect_err("none good");
        let text = err.to_string();
        assert!(
            text.contains("truncated") && text.contains("corrupt"),
            "{text}"
        );
        std::fs::remove_dir_all(run.root()).expect("cleanup");
    }

    #[test]
    fn a_run_resumes_only_with_its_own_config() {
        let run = temp_run("config");
        let cfg = config();
        assert!(run.prepare(&cfg).expect("fresh").is_none());
        sample().write(&run.last_path()).expect("write");
        let mut longer = cfg.clone();
        longer.total_timesteps *= 2;
        let resumed = run.prepare(&longer).expect("extend the run");
        assert_eq!(
            resumed.map(|c| c.state.env_steps),
            Some(sample().state.env_steps)
        );
        let mut other = cfg;
        other.seed += 1;
        let err = run.prepare(&other).expect_err("another config");
        assert!(err.to_string().contains("another config"), "{err}");
        std::fs::remove_dir_all(run.root()).expect("cleanup");
    }
}
