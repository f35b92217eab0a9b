//! The run's metric files: `updates.csv` (one row per PPO update) and `episodes.csv` (one row
//! per finished training episode), appended and flushed as training goes so a running job can
//! be watched or plotted. On resume, rows written after the restored checkpoint are dropped,
//! so every row describes training the run still contains.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use stride_common::rollout::EpisodeSummary;

use super::checkpoint::write_atomically;
use crate::error::Error;
use crate::ppo::UpdateStats;

/// Header of `updates.csv`. `mean_return` and `mean_length` are over the last 100 episodes
/// (empty until one has finished).
pub const UPDATES_HEADER: &str = "version,env_steps,wall_seconds,sps,policy_loss,value_loss,\
entropy,approx_kl,clipfrac,explained_variance,learning_rate,clip_range,grad_norm,episodes,\
mean_return,mean_length";

/// Header of `episodes.csv`. `env_steps` and `version` are the learner's when the episode was
/// booked.
pub const EPISODES_HEADER: &str = "env_steps,version,actor_id,seed,return,length,outcome";

/// One update's row of `updates.csv`.
#[derive(Clone, Copy, Debug)]
pub struct UpdateRow {
    /// The version the update produced.
    pub version: u64,
    /// Env steps trained on.
    pub env_steps: u64,
    /// Seconds of training so far, over all sessions.
    pub wall_seconds: f64,
    /// Env steps per second over the status window.
    pub sps: f64,
    /// The update's statistics.
    pub stats: UpdateStats,
    /// Episodes finished in the whole run.
    pub episodes: u64,
    /// Mean return and length of the recent episodes.
    pub recent: Option<(f64, f64)>,
}

/// An append-only CSV file with a fixed header.
#[derive(Debug)]
pub struct CsvLog {
    path: PathBuf,
    out: BufWriter<File>,
}

impl CsvLog {
    /// Opens `path` for appending. An existing file keeps its header and the rows for which
    /// `keep` is true (rewritten atomically first); a missing one is created with `header`.
    /// A file with another header is refused rather than mixed with ours.
    pub fn open(path: &Path, header: &str, keep: impl Fn(&str) -> bool) -> Result<Self, Error> {
        let what = || format!("opening {}", path.display());
        if path.exists() {
            let text = std::fs::read_to_string(path).map_err(Error::io(what()))?;
            let mut lines = text.lines();
            if lines.next() != Some(header) {
                return Err(Error::BadCheckpoint {
                    path: path.to_owned(),
                    reason: format!("its header is not `{header}`"),
                });
            }
            let mut kept = String::with_capacity(text.len());
            kept.push_str(header);
            kept.push('\n');
            // A crash can leave a last line without its newline: it is dropped.
            let complete = if text.ends_with('\n') {
                text.lines().count()
            } else {
                text.lines().count() - 1
            };
            for line in text.lines().take(complete).skip(1).filter(|l| keep(l)) {
                kept.push_str(line);
                kept.push('\n');
            }
            if kept != text {
                write_atomically(path, kept.as_bytes())?;
            }
        } else {
            write_atomically(path, format!("{header}\n").as_bytes())?;
        }
        let file = OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(Error::io(what()))?;
        Ok(Self {
            path: path.to_owned(),
            out: BufWriter::new(file),
        })
    }

    /// Appends one row (without its newline).
    pub fn row(&mut self, line: &str) -> Result<(), Error> {
        writeln!(self.out, "{line}").map_err(Error::io(format!("writing {}", self.path.display())))
    }

    /// Pushes buffered rows to the file.
    pub fn flush(&mut self) -> Result<(), Error> {
        self.out
            .flush()
            .map_err(Error::io(format!("writing {}", self.path.display())))
    }
}

/// The `index`-th comma-separated field of `line` as a u64.
pub fn field_u64(line: &str, index: usize) -> Option<u64> {
    line.split(',').nth(index)?.parse().ok()
}

/// The CSV row of an update.
pub fn update_line(r: &UpdateRow) -> String {
    let s = &r.stats;
    let (ret, len) = r.recent.map_or((String::new(), String::new()), |(a, b)| {
        (format!("{a:.3}"), format!("{b:.1}"))
    });
    format!(
        "{},{},{:.3},{:.1},{},{},{},{},{},{},{},{},{},{},{ret},{len}",
        r.version,
        r.env_steps,
        r.wall_seconds,
        r.sps,
        s.policy_loss,
        s.value_loss,
        s.entropy,
        s.approx_kl,
        s.clipfrac,
        s.explained_variance,
        s.learning_rate,
        s.clip_range,
        s.grad_norm,
        r.episodes,
    )
}

/// The CSV row of an episode.
pub fn episode_line(env_steps: u64, version: u64, actor: u64, e: &EpisodeSummary) -> String {
    let outcome = e.outcome.name();
    format!(
        "{env_steps},{version},{actor},{},{:.3},{},{outcome}",
        e.seed, e.episode_return, e.length
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::env::Outcome;

    #[test]
    fn reopening_keeps_the_rows_asked_for_and_drops_a_torn_last_line() {
        let dir = std::env::temp_dir().join(format!("stride-csv-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("updates.csv");
        let mut log = CsvLog::open(&path, "version,x", |_| true).expect("create");
        for v in 1..=4 {
            log.row(&format!("{v},0.5")).expect("row");
        }
        log.flush().expect("flush");
        drop(log);
        // A crash mid-row.
        OpenOptions::new()
            .append(true)
            .open(&path)
            .and_then(|mut f| f.write_all(b"5,0."))
            .expect("torn row");
        let mut log =
            CsvLog::open(&path, "version,x", |l| field_u64(l, 0) <= Some(2)).expect("reopen");
        log.row("3,0.25").expect("row");
        log.flush().expect("flush");
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(text, "version,x\n1,0.5\n2,0.5\n3,0.25\n");
        assert!(CsvLog::open(&path, "other,header", |_| true).is_err());
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn rows_have_as_many_fields_as_their_headers() {
        let row = UpdateRow {
            version: 3,
            env_steps: 300,
            wall_seconds: 1.0,
            sps: 2.0,
            stats: UpdateStats::default(),
            episodes: 0,
            recent: None,
        };
        let count = |s: &str| s.split(',').count();
        assert_eq!(count(&update_line(&row)), count(UPDATES_HEADER));
        let e = EpisodeSummary {
            env: 0,
            seed: 9,
            episode_return: -100.0,
            length: 50,
            outcome: Outcome::Fell,
            final_x: 1.0,
        };
        let line = episode_line(10, 1, 2, &e);
        assert_eq!(count(&line), count(EPISODES_HEADER));
        assert!(line.ends_with(",50,fell"), "{line}");
    }
}
