//! Checkpoint files: the whole training state of a run at one policy version (weights,
//! optimiser, normalisation, generator, counters), checksummed and written atomically.
//!
//! Format (all little-endian):
//!
//! ```text
//! magic     8 bytes  "STRIDECK"
//! format    u32      CHECKPOINT_FORMAT (1)
//! length    u64      bytes of the body
//! crc32c    u32      CRC-32C of the body
//! body:
//!   meta    u32 length, then JSON: optimiser counters, generator, env steps, reward-scaling
//!           streams, the exact normalisation statistics, the status books and the run's
//!           progress
//!   bundle  u64 length, then the policy bundle (stride_common::policy::bundle's format)
//!   adam m  n_params × f32
//!   adam v  n_params × f32
//! ```
//!
//! The length and checksum make a truncated or damaged file an error that says so, never a
//! silently wrong state.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use stride_common::policy::{ObsNormalizer, PolicyBundle, PolicyRng, RunningMeanStd};

use crate::error::Error;
use crate::ppo::OptimizerState;
use crate::training_state::Books;
use crate::training_state::{AssemblerState, InitFrom};

/// The checkpoint's magic bytes.
pub const CHECKPOINT_MAGIC: &[u8; 8] = b"STRIDECK";
/// The format version this code writes and reads.
pub const CHECKPOINT_FORMAT: u32 = 1;
const HEADER_BYTES: usize = 8 + 4 + 8 + 4;

/// Where a run stands across sessions.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Times the run has been resumed; 0 for a fresh run. Reproducible rounds derive their
    /// slots' seeds from it, so a resumed run does not replay the first session's episodes.
    pub generation: u64,
    /// Seconds of training before this checkpoint, over all sessions.
    pub wall_seconds: f64,
    /// The best mean return of the recent episodes at any update so far (what `best` holds).
    pub best_mean_return: Option<f64>,
    /// The trained policy the run started from (`--init-from`), kept across resumes; `None`
    /// for a run started at random and in checkpoints written before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_from: Option<StartedFrom>,
}

/// The trained policy a run started from (`--init-from`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StartedFrom {
    /// The checkpoint, run directory or policy bundle, as given on the command line.
    pub path: String,
    /// Whether the run took over its Adam moments too (`--keep-optimizer`).
    pub keep_optimizer: bool,
}

impl StartedFrom {
    /// The record of `--init-from path [--keep-optimizer]`.
    pub fn new(path: &Path, keep_optimizer: bool) -> Self {
        Self {
            path: path.display().to_string(),
            keep_optimizer,
        }
    }
}

/// Everything needed to continue a run exactly where it stopped.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// Policy, optimiser, normalisation and reward-scaling state.
    pub state: AssemblerState,
    /// The status counters.
    pub books: Books,
    /// The run's progress over sessions.
    pub progress: Progress,
}

#[derive(Serialize, Deserialize)]
struct Meta {
    adam_steps: u64,
    rng: PolicyRng,
    updates: u64,
    env_steps: u64,
    return_streams: BTreeMap<u64, Vec<f64>>,
    /// The bundle holds the normalisation statistics as variances, from which the sums of
    /// squares come back only to within rounding; these make a resumed run continue bit for
    /// bit. Checkpoints written without them resume from the bundle's.
    #[serde(default)]
    exact_stats: ExactStats,
    books: Books,
    progress: Progress,
}

/// The exact running statistics of observation normalisation and reward scaling.
#[derive(Default, Serialize, Deserialize)]
struct ExactStats {
    obs: Option<Sums>,
    returns: Option<Sums>,
}

/// A [`RunningMeanStd`]'s exact state.
#[derive(Serialize, Deserialize)]
struct Sums {
    count: f64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl Sums {
    fn of(s: &RunningMeanStd) -> Self {
        Self {
            count: s.count(),
            mean: s.mean().to_vec(),
            m2: s.m2().to_vec(),
        }
    }

    /// The exact statistics, provided they are the ones `approx` (read from the bundle)
    /// approximates: the same count and means, bit for bit.
    fn restore(self, approx: &RunningMeanStd) -> Result<RunningMeanStd, String> {
        let same_mean = self.mean.len() == approx.mean().len()
            && self
                .mean
                .iter()
                .zip(approx.mean())
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if self.count.to_bits() != approx.count().to_bits() || !same_mean {
            return Err("the exact statistics are not those of the policy bundle".into());
        }
        RunningMeanStd::from_sums(self.count, self.mean, self.m2).map_err(|e| e.to_string())
    }
}

impl Checkpoint {
    /// The policy version it holds.
    pub fn version(&self) -> u64 {
        self.state.bundle.version
    }

    /// Encodes the checkpoint in the format of the module docs.
    pub fn to_bytes(&self) -> Result<Vec<u8>, Error> {
        let opt = &self.state.optimizer;
        let meta = Meta {
            adam_steps: opt.adam_steps,
            rng: opt.rng.clone(),
            updates: opt.updates,
            env_steps: self.state.env_steps,
            return_streams: self.state.return_streams.clone(),
            exact_stats: ExactStats {
                obs: self
                    .state
                    .bundle
                    .obs_norm
                    .as_ref()
                    .map(|n| Sums::of(n.stats())),
                returns: self.state.bundle.return_stats.as_ref().map(Sums::of),
            },
            books: self.books.clone(),
            progress: self.progress.clone(),
        };
        let meta = serde_json::to_vec(&meta)
            .map_err(|e| Error::StateMismatch(format!("cannot encode the counters: {e}")))?;
        let bundle = self.state.bundle.to_bytes();
        let mut body = Vec::with_capacity(12 + meta.len() + bundle.len() + opt.adam_m.len() * 8);
        body.extend_from_slice(&len_u32(meta.len())?.to_le_bytes());
        body.extend_from_slice(&meta);
        body.extend_from_slice(&(bundle.len() as u64).to_le_bytes());
        body.extend_from_slice(&bundle);
        for x in opt.adam_m.iter().chain(&opt.adam_v) {
            body.extend_from_slice(&x.to_le_bytes());
        }
        let mut out = Vec::with_capacity(HEADER_BYTES + body.len());
        out.extend_from_slice(CHECKPOINT_MAGIC);
        out.extend_from_slice(&CHECKPOINT_FORMAT.to_le_bytes());
        out.extend_from_slice(&(body.len() as u64).to_le_bytes());
        out.extend_from_slice(&crc32c::crc32c(&body).to_le_bytes());
        out.extend_from_slice(&body);
        Ok(out)
    }

    /// Decodes a checkpoint; `path` only names the file in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, Error> {
        let bad = |reason: String| Error::BadCheckpoint {
            path: path.to_owned(),
            reason,
        };
        if bytes.len() < HEADER_BYTES || &bytes[..8] != CHECKPOINT_MAGIC {
            return Err(bad("not a stride checkpoint (no STRIDECK header)".into()));
        }
        let format = u32::from_le_bytes(array(&bytes[8..12]));
        if format != CHECKPOINT_FORMAT {
            return Err(bad(format!(
                "format {format}, this build reads format {CHECKPOINT_FORMAT}"
            )));
        }
        let length = u64::from_le_bytes(array(&bytes[12..20]));
        let crc = u32::from_le_bytes(array(&bytes[20..24]));
        let body = &bytes[HEADER_BYTES..];
        if body.len() as u64 != length {
            return Err(bad(format!(
                "truncated or padded: the header promises {length} body bytes, the file has {}",
                body.len()
            )));
        }
        let actual = crc32c::crc32c(body);
        if actual != crc {
            return Err(bad(format!(
                "corrupt: checksum {actual:08x}, the header says {crc:08x}"
            )));
        }
        // The checksum matched, so what follows was written by `to_bytes`; the bounds checks
        // below guard against a file from a buggy or hostile writer.
        let mut pos = 0usize;
        let mut take = |n: usize, what: &str| -> Result<&[u8], Error> {
            let end = pos
                .checked_add(n)
                .filter(|&e| e <= body.len())
                .ok_or_else(|| bad(format!("{what} runs past the end of the body")))?;
            let s = &body[pos..end];
            pos = end;
            Ok(s)
        };
        let meta_len = u32::from_le_bytes(array(take(4, "meta length")?)) as usize;
        let meta: Meta = serde_json::from_slice(take(meta_len, "meta")?)
            .map_err(|e| bad(format!("unreadable counters: {e}")))?;
        let bundle_len = u64::from_le_bytes(array(take(8, "bundle length")?));
        let bundle_len = usize::try_from(bundle_len).map_err(|_| bad("bundle too long".into()))?;
        let mut bundle = PolicyBundle::from_bytes(take(bundle_len, "bundle")?)
            .map_err(|e| bad(format!("policy bundle: {e}")))?;
        let ExactStats { obs, returns } = meta.exact_stats;
        match (bundle.obs_norm.as_mut(), obs) {
            (Some(n), Some(exact)) => {
                let rms = exact
                    .restore(n.stats())
                    .map_err(|e| bad(format!("observations: {e}")))?;
                *n = ObsNormalizer::from_stats(rms, n.clip(), n.epsilon());
            }
            (None, Some(_)) => {
                return Err(bad(
                    "observation statistics without an observation normaliser".into(),
                ));
            }
            (_, None) => {}
        }
        match (bundle.return_stats.as_mut(), returns) {
            (Some(r), Some(exact)) => {
                *r = exact.restore(r).map_err(|e| bad(format!("returns: {e}")))?;
            }
            (None, Some(_)) => {
                return Err(bad("return statistics without reward scaling".into()));
            }
            (_, None) => {}
        }
        let n = bundle.policy.num_params();
        let mut floats = |what: &str| -> Result<Vec<f32>, Error> {
            Ok(take(n * 4, what)?
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(array(c)))
                .collect())
        };
        let adam_m = floats("Adam first moments")?;
        let adam_v = floats("Adam second moments")?;
        if pos != body.len() {
            return Err(bad(format!(
                "{} unexpected bytes at the end",
                body.len() - pos
            )));
        }
        Ok(Self {
            state: AssemblerState {
                bundle,
                optimizer: OptimizerState {
                    adam_steps: meta.adam_steps,
                    adam_m,
                    adam_v,
                    rng: meta.rng,
                    updates: meta.updates,
                },
                env_steps: meta.env_steps,
                return_streams: meta.return_streams,
            },
            books: meta.books,
            progress: meta.progress,
        })
    }

    /// Reads and decodes the checkpoint at `path`.
    pub fn read(path: &Path) -> Result<Self, Error> {
        let bytes =
            std::fs::read(path).map_err(Error::io(format!("reading {}", path.display())))?;
        Self::from_bytes(&bytes, path)
    }

    /// Writes the checkpoint to `path` atomically (see [`write_atomically`]).
    pub fn write(&self, path: &Path) -> Result<(), Error> {
        write_atomically(path, &self.to_bytes()?)
    }
}

/// Reads the policy at `path`: a checkpoint file, a bare policy bundle file, or a run
/// directory (its newest good checkpoint).
pub fn load_policy(path: &Path) -> Result<PolicyBundle, Error> {
    if path.is_dir() {
        let run = super::RunDir::new(path);
        return match run.latest_checkpoint()? {
            Some((_, c)) => Ok(c.state.bundle),
            None => Err(Error::BadCheckpoint {
                path: path.to_owned(),
                reason: "the run directory holds no checkpoint yet".into(),
            }),
        };
    }
    let bytes = std::fs::read(path).map_err(Error::io(format!("reading {}", path.display())))?;
    if bytes.starts_with(CHECKPOINT_MAGIC) {
        Ok(Checkpoint::from_bytes(&bytes, path)?.state.bundle)
    } else {
        PolicyBundle::from_bytes(&bytes).map_err(|e| Error::BadCheckpoint {
            path: path.to_owned(),
            reason: format!("neither a checkpoint nor a policy bundle: {e}"),
        })
    }
}

/// Reads what a fresh run takes over with `--init-from` ([`InitFrom`]): from a checkpoint
/// file, a run directory (its newest good checkpoint, as [`load_policy`] reads it) or a bare
/// policy bundle file, which holds no optimiser state, so `keep_optimizer` is refused for one.
pub fn load_init(path: &Path, keep_optimizer: bool) -> Result<InitFrom, Error> {
    let checkpoint = if path.is_dir() {
        match super::RunDir::new(path).latest_checkpoint()? {
            Some((_, c)) => Some(c),
            None => {
                return Err(Error::BadCheckpoint {
                    path: path.to_owned(),
                    reason: "the run directory holds no checkpoint yet".into(),
                });
            }
        }
    } else {
        let bytes =
            std::fs::read(path).map_err(Error::io(format!("reading {}", path.display())))?;
        if bytes.starts_with(CHECKPOINT_MAGIC) {
            Some(Checkpoint::from_bytes(&bytes, path)?)
        } else {
            None
        }
    };
    match checkpoint {
        Some(c) => Ok(InitFrom {
            bundle: c.state.bundle,
            optimizer: keep_optimizer.then_some(c.state.optimizer),
        }),
        None if keep_optimizer => Err(Error::BadCheckpoint {
            path: path.to_owned(),
            reason: "a policy bundle holds no optimiser state to keep; give a checkpoint".into(),
        }),
        None => Ok(InitFrom {
            bundle: load_policy(path)?,
            optimizer: None,
        }),
    }
}

/// Writes `bytes` to `path` so that a crash leaves either the old file or the new one,
/// whole: a temporary file in the same directory, fsync, rename over `path`, fsync of the
/// directory.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    let what = || format!("writing {}", path.display());
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    let mut file = File::create(&tmp).map_err(Error::io(what()))?;
    file.write_all(bytes).map_err(Error::io(what()))?;
    file.sync_all().map_err(Error::io(what()))?;
    drop(file);
    std::fs::rename(&tmp, path).map_err(Error::io(what()))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(Error::io(format!("syncing {}", dir.display())))?;
    }
    Ok(())
}

fn len_u32(n: usize) -> Result<u32, Error> {
    u32::try_from(n).map_err(|_| Error::StateMismatch(format!("{n} bytes of counters")))
}

fn array<const N: usize>(s: &[u8]) -> [u8; N] {
    let mut a = [0u8; N];
    a.copy_from_slice(&s[..N]);
    a
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::ppo::assembler::BatchAssembler;
    use crate::ppo::assembler::tests::{AD, OD, config, fragment};

    /// The fragments' seeds start here: chosen so that after two updates both the
    /// observation and the return statistics are among those the variance form of a policy
    /// bundle does not hold exactly ([`lossy_as_variances`]; about one in ten values is).
    const SEED_BASE: u64 = 106;

    /// Feeds `asm` the fragments of the update to `version + 1` and runs it: one fragment of
    /// 2 envs x 3 steps from each of three actors (18 samples, counts that are no powers of
    /// two), whose episodes run on across fragments, so that the reward-scaling streams carry
    /// state from one to the next. Returns the update's statistics.
    pub(crate) fn feed(asm: &mut BatchAssembler, version: u64) -> crate::ppo::UpdateStats {
        for actor in [1, 2, 3] {
            let f = fragment(actor, version, 2, 3, SEED_BASE + 10 * version + actor);
            let verdict = asm.add(&f).expect("valid");
            assert!(
                matches!(verdict, crate::ppo::assembler::Verdict::Accepted { .. }),
                "{verdict:?}"
            );
        }
        assert!(asm.ready());
        asm.update().expect("update")
    }

    /// Whether `s` is lost in the variance form a policy bundle stores: `var · count` does not
    /// give back its sums of squares exactly in some dimension.
    pub(crate) fn lossy_as_variances(s: &RunningMeanStd) -> bool {
        s.var().iter().zip(s.m2()).any(|(v, m)| v * s.count() != *m)
    }

    /// A checkpoint of a learner two updates into a tiny run with observation and reward
    /// normalisation on (see [`feed`]): observation statistics, reward-scaling statistics
    /// and the actors' return streams, Adam's moments and step count, and the generator are
    /// all past their initial values.
    pub(crate) fn sample() -> Checkpoint {
        let mut asm = BatchAssembler::new(&config(), OD, AD, 0).expect("asm");
        for version in 0..2 {
            feed(&mut asm, version);
        }
        let state = asm.state();
        let fresh = BatchAssembler::new(&config(), OD, AD, 0)
            .expect("asm")
            .state();
        let obs = state
            .bundle
            .obs_norm
            .as_ref()
            .expect("observation statistics");
        assert_eq!(obs.stats().count(), 36.0);
        assert!(obs.stats().mean().iter().all(|&m| m != 0.0));
        let returns = state
            .bundle
            .return_stats
            .as_ref()
            .expect("return statistics");
        assert!(returns.count() == 36.0 && returns.var()[0] > 0.0);
        assert_eq!(
            state.return_streams.keys().collect::<Vec<_>>(),
            [&1, &2, &3]
        );
        assert!(state.return_streams[&1].iter().any(|&r| r != 0.0));
        assert_eq!(state.optimizer.adam_steps, 6);
        assert!(state.optimizer.adam_v.iter().any(|&v| v > 0.0));
        assert_ne!(state.optimizer.rng, fresh.optimizer.rng);
        Checkpoint {
            books: Books {
                env_steps: state.env_steps,
                updates: 2,
                episodes_total: 7,
                recent_episodes: vec![(-100.5, 60), (12.0, 1600)],
                update_seconds_total: 1.5,
                next_actor_id: 4,
            },
            state,
            progress: Progress {
                generation: 1,
                wall_seconds: 12.5,
                best_mean_return: Some(-44.25),
                started_from: Some(StartedFrom::new(
                    Path::new("runs/v3/checkpoints/best.ckpt"),
                    true,
                )),
            },
        }
    }

    /// A run started at random writes the progress it wrote before `started_from` existed,
    /// and such progress (any checkpoint written before) reads back without it.
    #[test]
    fn progress_without_a_starting_policy_is_written_and_read_as_before() {
        let older = r#"{"generation":1,"wall_seconds":12.5,"best_mean_return":-44.25}"#;
        let progress: Progress = serde_json::from_str(older).expect("reads");
        assert_eq!(progress.started_from, None);
        assert_eq!(serde_json::to_string(&progress).expect("writes"), older);
    }

    /// A checkpoint of real training state (normalisation statistics, reward-scaling streams,
    /// Adam's moments, an advanced generator) decodes to exactly that state, and encodes
    /// again to the same bytes; the running statistics too, although the policy bundle
    /// holds them as variances that do not give back their sums of squares exactly.
    #[test]
    fn a_checkpoint_round_trips_exactly() {
        let c = sample();
        let obs = c
            .state
            .bundle
            .obs_norm
            .as_ref()
            .expect("normaliser")
            .stats();
        let returns = c
            .state
            .bundle
            .return_stats
            .as_ref()
            .expect("reward scaling");
        assert!(lossy_as_variances(obs) && lossy_as_variances(returns));
        let bytes = c.to_bytes().expect("encode");
        let back = Checkpoint::from_bytes(&bytes, Path::new("x")).expect("decode");
        assert_eq!(back, c);
        assert!(
            back.to_bytes().expect("encode") == bytes,
            "re-encodes bit for bit"
        );
        // Including the generator: both continue with the same draws.
        let (mut a, mut b) = (c.state.optimizer.rng, back.state.optimizer.rng);
        assert_eq!(rand::Rng::next_u64(&mut a), rand::Rng::next_u64(&mut b));
    }

    #[test]
    fn truncated_and_corrupt_files_are_reported_as_such() {
        let bytes = sample().to_bytes().expect("encode");
        let p = Path::new("last.ckpt");
        let err = Checkpoint::from_bytes(&bytes[..bytes.len() - 10], p).expect_err("truncated");
        assert!(err.to_string().contains("truncated"), "{err}");
        let mut flipped = bytes.clone();
        let i = flipped.len() / 2;
        flipped[i] ^= 0x20;
        let err = Checkpoint::from_bytes(&flipped, p).expect_err("corrupt");
        assert!(err.to_string().contains("corrupt: checksum"), "{err}");
        let err = Checkpoint::from_bytes(b"hello", p).expect_err("not ours");
        assert!(err.to_string().contains("not a stride checkpoint"), "{err}");
    }

    #[test]
    fn policies_load_from_checkpoints_and_bare_bundles() {
        let dir = std::env::temp_dir().join(format!("stride-load-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let c = sample();
        c.write(&dir.join("a.ckpt")).expect("write");
        write_atomically(&dir.join("b.bundle"), &c.state.bundle.to_bytes()).expect("write");
        assert_eq!(
            load_policy(&dir.join("a.ckpt")).expect("ckpt"),
            c.state.bundle
        );
        // A bare bundle holds the statistics as variances: it loads as what it encodes.
        assert_eq!(
            load_policy(&dir.join("b.bundle"))
                .expect("bundle")
                .to_bytes(),
            c.state.bundle.to_bytes()
        );
        assert!(!dir.join("a.ckpt.tmp").exists());
        std::fs::write(dir.join("c.bin"), b"junk").expect("write");
        let err = load_policy(&dir.join("c.bin")).expect_err("junk");
        assert!(err.to_string().contains("neither a checkpoint"), "{err}");
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
