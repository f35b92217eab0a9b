//! The compact copy of a run directory that the repository keeps under
//! `docs/results/<run>/` (`stride results keep RUN_DIR --out DIR [--every N]`).
//!
//! Contract. From a run directory (`config.toml`, `updates.csv`, `episodes.csv`, written by
//! the learner) the copy holds:
//!
//! - `config.toml`, byte for byte;
//! - `updates.csv`: the header and data rows 1, 1 + N, 1 + 2N, ... and always the last one,
//!   byte for byte. N is `--every`, or by default the smallest N that keeps at most
//!   [`MAX_KEPT_UPDATE_ROWS`] rows (so every row of a run with that many or fewer);
//! - `episodes-summary.csv` ([`EPISODES_SUMMARY_HEADER`]): one row per bucket of
//!   [`DEFAULT_BUCKET_STEPS`] env steps (by the env steps at which the learner booked each
//!   episode, bucket k holding `(k-1)·B < env_steps <= k·B`, the first also 0), from the
//!   first bucket to the last that holds an episode: the bucket's end (k·B; for the last
//!   bucket the env steps of the run's last episode), its episode count, the mean, population
//!   standard deviation, minimum and maximum return (3 decimals), the mean length (1 decimal)
//!   and the outcomes `finished`, `fell` and `time_limit` as episodes.csv names them; a bucket
//!   without episodes has a count of 0 and empty statistics;
//! - `eval-final.json`, `eval-best.json`, `gymnasium-final.json`, `gymnasium-best.json` (the
//!   same checkpoints run in Gymnasium by `tools/gym-reference/eval_policy.py --json`) and
//!   `train-summary.json` where the run has them
//!   (copied as they are; a stale one in the copy that the run no longer has is removed);
//! - `kept.json`: the run's name, N, the rows and episodes of the run and of the copy, and B.
//!
//! `stride plot` and `stride results table` read the copy as they read the run (see
//! `crate::plot` for the return curve of a kept copy, which has no episode rows).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::Serialize;
use stride_learner::runs::checkpoint::write_atomically;

use super::{ResultsError, read_text};
use crate::plot::series::{self, EpisodeRow, Outcome};

/// The most `updates.csv` rows the default spacing keeps.
pub const MAX_KEPT_UPDATE_ROWS: usize = 100;
/// Env steps per row of `episodes-summary.csv` by default.
pub const DEFAULT_BUCKET_STEPS: u64 = 1_000_000;
/// The summary of the episodes in a kept copy.
pub const EPISODES_SUMMARY: &str = "episodes-summary.csv";
/// Header of `episodes-summary.csv`.
pub const EPISODES_SUMMARY_HEADER: &str = "env_steps_end,episodes,mean_return,std_return,\
min_return,max_return,mean_length,finished,fell,time_limit";
/// The files copied unchanged when the run has them.
pub const COPIED_IF_PRESENT: [&str; 5] = [
    "eval-final.json",
    "eval-best.json",
    "gymnasium-final.json",
    "gymnasium-best.json",
    "train-summary.json",
];
/// The note on how the copy was made.
pub const KEPT_NOTE: &str = "kept.json";

/// The data rows (0-based) that a spacing of `every` keeps out of `rows`: 0, every,
/// 2·every, ... and the last.
pub fn kept_rows(rows: usize, every: usize) -> Vec<usize> {
    let every = every.max(1);
    let mut kept: Vec<usize> = (0..rows).step_by(every).collect();
    if rows > 0 && kept.last() != Some(&(rows - 1)) {
        kept.push(rows - 1);
    }
    kept
}

/// The smallest spacing that keeps at most [`MAX_KEPT_UPDATE_ROWS`] of `rows` rows.
pub fn default_every(rows: usize) -> usize {
    (1..=rows.max(1))
        .find(|&every| kept_rows(rows, every).len() <= MAX_KEPT_UPDATE_ROWS)
        .unwrap_or(1)
}

/// One row of `episodes-summary.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeBucket {
    /// The bucket's end: it holds episodes booked after `(k-1)·B` up to and including
    /// `k·B`, which this is, except for the last bucket, where it is the env steps of the
    /// last episode.
    pub env_steps_end: u64,
    /// Episodes in it.
    pub episodes: usize,
    /// Mean return (NaN without episodes).
    pub mean_return: f64,
    /// Population standard deviation of the returns (NaN without episodes).
    pub std_return: f64,
    /// Lowest return (NaN without episodes).
    pub min_return: f64,
    /// Highest return (NaN without episodes).
    pub max_return: f64,
    /// Mean length in steps (NaN without episodes).
    pub mean_length: f64,
    /// Episodes that reached the goal.
    pub finished: usize,
    /// Episodes that ended short of it.
    pub fell: usize,
    /// Episodes cut by the time limit.
    pub time_limit: usize,
}

/// Summarises `episodes` in buckets of `bucket_steps` env steps (at least 1), from the
/// first bucket (env steps up to `bucket_steps`, 0 included) to the last holding an episode.
pub fn summarise_episodes(episodes: &[EpisodeRow], bucket_steps: u64) -> Vec<EpisodeBucket> {
    let size = bucket_steps.max(1);
    let bucket_of = |steps: u64| steps.div_ceil(size).max(1);
    let Some(last_steps) = episodes.iter().map(|e| e.env_steps).max() else {
        return Vec::new();
    };
    let last = bucket_of(last_steps);
    (1..=last)
        .map(|k| {
            let inside: Vec<&EpisodeRow> = episodes
                .iter()
                .filter(|e| bucket_of(e.env_steps) == k)
                .collect();
            let n = inside.len();
            let returns = || inside.iter().map(|e| e.ret);
            let (mean, std, min, max, length) = if n == 0 {
                (f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN)
            } else {
                let mean = returns().sum::<f64>() / n as f64;
                let var = returns().map(|r| (r - mean).powi(2)).sum::<f64>() / n as f64;
                (
                    mean,
                    var.sqrt(),
                    returns().fold(f64::INFINITY, f64::min),
                    returns().fold(f64::NEG_INFINITY, f64::max),
                    inside.iter().map(|e| e.length as f64).sum::<f64>() / n as f64,
                )
            };
            let count = |o: Outcome| inside.iter().filter(|e| e.outcome == o).count();
            EpisodeBucket {
                env_steps_end: if k == last { last_steps } else { k * size },
                episodes: n,
                mean_return: mean,
                std_return: std,
                min_return: min,
                max_return: max,
                mean_length: length,
                finished: count(Outcome::Finished),
                fell: count(Outcome::Fell),
                time_limit: count(Outcome::TimeLimit),
            }
        })
        .collect()
}

/// `episodes-summary.csv`'s text: the header and one line per bucket.
pub fn summary_csv(buckets: &[EpisodeBucket]) -> String {
    let num = |v: f64, decimals: usize| {
        if v.is_finite() {
            format!("{v:.decimals$}")
        } else {
            String::new()
        }
    };
    let mut text = format!("{EPISODES_SUMMARY_HEADER}\n");
    for b in buckets {
        writeln!(
            text,
            "{},{},{},{},{},{},{},{},{},{}",
            b.env_steps_end,
            b.episodes,
            num(b.mean_return, 3),
            num(b.std_return, 3),
            num(b.min_return, 3),
            num(b.max_return, 3),
            num(b.mean_length, 1),
            b.finished,
            b.fell,
            b.time_limit
        )
        .expect("writing to a String");
    }
    text
}

/// `updates.csv` cut to the header and the data rows of [`kept_rows`] with `every`, each
/// line as it was. Returns the text and the number of data rows there were.
pub fn downsample_updates(text: &str, every: usize) -> (String, usize) {
    let mut lines = text
        .lines()
        .map(|l| l.trim_end_matches('\r'))
        .filter(|l| !l.trim().is_empty());
    let Some(header) = lines.next() else {
        return (String::new(), 0);
    };
    let rows: Vec<&str> = lines.collect();
    let mut out = format!("{header}\n");
    for i in kept_rows(rows.len(), every) {
        out.push_str(rows[i]);
        out.push('\n');
    }
    (out, rows.len())
}

/// What [`keep_run`] wrote.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Kept {
    /// The run directory's name.
    pub run: String,
    /// The spacing of the kept `updates.csv` rows.
    pub updates_every: usize,
    /// Data rows of the run's `updates.csv`.
    pub updates_rows: usize,
    /// Data rows kept.
    pub updates_kept: usize,
    /// Episodes in the run's `episodes.csv`.
    pub episodes: usize,
    /// Env steps per row of `episodes-summary.csv`.
    pub bucket_steps: u64,
    /// Rows of `episodes-summary.csv`.
    pub buckets: usize,
    /// The files of the copy, `kept.json` last.
    #[serde(skip)]
    pub written: Vec<PathBuf>,
}

/// Writes the compact copy of the run directory `run` into `out` (created if needed), as
/// the module documentation describes. `every` of `None` takes [`default_every`].
///
/// Refused before anything is written: a `run` that is not a directory or lacks
/// `config.toml`, `updates.csv` or `episodes.csv`, CSV files that do not parse, a run without
/// updates or episodes, an `every` or `bucket_steps` of 0, and an `out` that is the run
/// itself or holds an `episodes.csv`.
pub fn keep_run(
    run: &Path,
    out: &Path,
    every: Option<usize>,
    bucket_steps: u64,
) -> Result<Kept, ResultsError> {
    if every == Some(0) {
        return Err(ResultsError::Zero { what: "--every" });
    }
    if bucket_steps == 0 {
        return Err(ResultsError::Zero {
            what: "the bucket size",
        });
    }
    if !run.is_dir() {
        return Err(ResultsError::NoDir {
            path: run.to_path_buf(),
        });
    }
    for missing in ["config.toml", "updates.csv", "episodes.csv"] {
        if !run.join(missing).is_file() {
            return Err(ResultsError::NotARun {
                path: run.to_path_buf(),
                missing,
            });
        }
    }
    let same = match (run.canonicalize(), out.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same || out.join("episodes.csv").exists() {
        return Err(ResultsError::OutIsARun {
            path: out.to_path_buf(),
        });
    }
    let config = std::fs::read(run.join("config.toml")).map_err(|source| ResultsError::Io {
        path: run.join("config.toml"),
        source,
    })?;
    let updates_path = run.join("updates.csv");
    // Parsed to refuse a broken file; the copy keeps the lines as they are.
    let updates = series::read_updates(&updates_path)?;
    if updates.is_empty() {
        return Err(crate::plot::PlotError::NoData {
            path: updates_path,
            what: "the run has not finished a PPO update yet",
        }
        .into());
    }
    let episodes_path = run.join("episodes.csv");
    let episodes = series::read_episodes(&episodes_path)?;
    if episodes.is_empty() {
        return Err(crate::plot::PlotError::NoData {
            path: episodes_path,
            what: "no training episode has ended yet",
        }
        .into());
    }
    let every = every.unwrap_or_else(|| default_every(updates.len()));
    let (kept_updates, rows) = downsample_updates(&read_text(&updates_path)?, every);
    let buckets = summarise_episodes(&episodes, bucket_steps);

    std::fs::create_dir_all(out).map_err(|source| ResultsError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let mut written = Vec::new();
    let mut write = |name: &str, bytes: &[u8]| -> Result<(), ResultsError> {
        let path = out.join(name);
        write_atomically(&path, bytes)?;
        written.push(path);
        Ok(())
    };
    write("config.toml", &config)?;
    write("updates.csv", kept_updates.as_bytes())?;
    write(EPISODES_SUMMARY, summary_csv(&buckets).as_bytes())?;
    for name in COPIED_IF_PRESENT {
        let from = run.join(name);
        if from.is_file() {
            let bytes = std::fs::read(&from).map_err(|source| ResultsError::Io {
                path: from.clone(),
                source,
            })?;
            write(name, &bytes)?;
        } else {
            let stale = out.join(name);
            if stale.exists() {
                std::fs::remove_file(&stale).map_err(|source| ResultsError::Io {
                    path: stale.clone(),
                    source,
                })?;
            }
        }
    }
    let mut kept = Kept {
        run: run
            .canonicalize()
            .ok()
            .as_deref()
            .unwrap_or(run)
            .file_name()
            .map_or_else(
                || run.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
        updates_every: every,
        updates_rows: rows,
        updates_kept: kept_rows(rows, every).len(),
        episodes: episodes.len(),
        bucket_steps,
        buckets: buckets.len(),
        written: Vec::new(),
    };
    let mut note = serde_json::to_string_pretty(&kept).expect("the note serialises");
    note.push('\n');
    write(KEPT_NOTE, note.as_bytes())?;
    kept.written = written;
    Ok(kept)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_learner::runs::metrics::{EPISODES_HEADER, UPDATES_HEADER};

    fn episode(env_steps: u64, ret: f64, length: u64, outcome: Outcome) -> EpisodeRow {
        EpisodeRow {
            env_steps,
            version: 0,
            actor_id: "0".to_string(),
            seed: 0,
            ret,
            length,
            outcome,
        }
    }

    #[test]
    fn the_default_spacing_keeps_at_most_a_hundred_rows_the_first_and_the_last() {
        assert_eq!(kept_rows(5, 2), [0, 2, 4]);
        assert_eq!(kept_rows(6, 2), [0, 2, 4, 5]);
        assert_eq!(kept_rows(3, 10), [0, 2]);
        assert_eq!(kept_rows(1, 10), [0]);
        assert!(kept_rows(0, 3).is_empty());
        for rows in [0, 1, 77, 100] {
            assert_eq!(default_every(rows), 1, "{rows}: all rows");
        }
        for rows in [101, 199, 200, 1000, 4321, 10_000] {
            let every = default_every(rows);
            let kept = kept_rows(rows, every);
            assert!(kept.len() <= MAX_KEPT_UPDATE_ROWS, "{rows}: {}", kept.len());
            assert!(
                kept_rows(rows, every - 1).len() > MAX_KEPT_UPDATE_ROWS,
                "{rows}: {every} is the smallest"
            );
            assert_eq!((kept[0], kept[kept.len() - 1]), (0, rows - 1));
        }
        let text = "h\n1\n2\n\n3\n4\r\n5\n";
        assert_eq!(downsample_updates(text, 2), ("h\n1\n3\n5\n".to_string(), 5));
        assert_eq!(downsample_updates(text, 3), ("h\n1\n4\n5\n".to_string(), 5));
    }

    #[test]
    fn episodes_are_summarised_per_bucket_with_their_outcomes() {
        let episodes = [
            episode(0, -100.0, 40, Outcome::Fell),
            episode(1000, -80.0, 60, Outcome::Fell),
            episode(1001, 10.0, 1600, Outcome::TimeLimit),
            episode(2500, 300.0, 900, Outcome::Finished),
            episode(3000, 280.0, 1100, Outcome::Fell),
            episode(4500, 310.0, 1000, Outcome::Finished),
        ];
        let buckets = summarise_episodes(&episodes, 1000);
        let ends: Vec<u64> = buckets.iter().map(|b| b.env_steps_end).collect();
        assert_eq!(ends, [1000, 2000, 3000, 4000, 4500]);
        let first = &buckets[0];
        assert_eq!((first.episodes, first.mean_return), (2, -90.0));
        assert_eq!(
            (first.std_return, first.min_return, first.max_return),
            (10.0, -100.0, -80.0)
        );
        assert_eq!(
            (first.mean_length, first.fell, first.finished),
            (50.0, 2, 0)
        );
        assert_eq!((buckets[1].episodes, buckets[1].time_limit), (1, 1));
        assert_eq!((buckets[2].finished, buckets[2].fell), (1, 1));
        assert_eq!(buckets[3].episodes, 0);
        assert!(buckets[3].mean_return.is_nan());
        let csv = summary_csv(&buckets);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], EPISODES_SUMMARY_HEADER);
        assert_eq!(
            lines[1],
            "1000,2,-90.000,10.000,-100.000,-80.000,50.0,0,2,0"
        );
        assert_eq!(
            lines[3],
            "3000,2,290.000,10.000,280.000,300.000,1000.0,1,1,0"
        );
        assert_eq!(lines[4], "4000,0,,,,,,0,0,0");
        assert_eq!(lines.len(), 6);
        assert!(summarise_episodes(&[], 1000).is_empty());
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stride-keep-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        dir
    }

    /// A run of `updates` updates of 1000 env steps, one episode per update.
    fn fake_run(dir: &Path, updates: u64) {
        std::fs::create_dir_all(dir).expect("dir");
        let mut u = format!("{UPDATES_HEADER}\n");
        let mut e = format!("{EPISODES_HEADER}\n");
        for v in 1..=updates {
            let steps = v * 1000;
            writeln!(
                u,
                "{v},{steps},{v},1000,-0.01,1,5,0.01,0.1,0.5,0.0003,0.2,1,{v},{},100",
                v as f64
            )
            .expect("fmt");
            writeln!(e, "{steps},{v},0,{v},{},100,fell", v as f64).expect("fmt");
        }
        std::fs::write(dir.join("updates.csv"), u).expect("write");
        std::fs::write(dir.join("episodes.csv"), e).expect("write");
        std::fs::write(dir.join("config.toml"), "env_id = \"BipedalWalker-v3\"\n").expect("write");
    }

    #[test]
    fn a_kept_copy_holds_the_documented_files() {
        let root = temp_dir("copy");
        let run = root.join("seed1");
        fake_run(&run, 250);
        std::fs::write(run.join("eval-final.json"), "{}").expect("write");
        let out = root.join("kept");
        std::fs::create_dir_all(&out).expect("dir");
        std::fs::write(out.join("eval-best.json"), "stale").expect("write");
        let kept = keep_run(&run, &out, None, 100_000).expect("kept");
        assert_eq!((kept.updates_rows, kept.updates_every), (250, 3));
        assert_eq!(
            (kept.updates_kept, kept.episodes, kept.buckets),
            (84, 250, 3)
        );
        let names: Vec<String> = kept
            .written
            .iter()
            .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "config.toml",
                "updates.csv",
                "episodes-summary.csv",
                "eval-final.json",
                "kept.json"
            ]
        );
        assert!(
            !out.join("eval-best.json").exists(),
            "the stale copy is removed"
        );
        let updates = std::fs::read_to_string(out.join("updates.csv")).expect("updates");
        assert_eq!(updates.lines().count(), 1 + 84);
        assert!(updates.lines().nth(1).expect("row").starts_with("1,1000,"));
        assert!(
            updates
                .lines()
                .last()
                .expect("row")
                .starts_with("250,250000,")
        );
        let note = std::fs::read_to_string(out.join("kept.json")).expect("note");
        assert!(note.contains("\"run\": \"seed1\"") && note.contains("\"updates_every\": 3"));
        // Every row with --every 1; a kept copy cannot be kept again (it has no episodes).
        let all = keep_run(&run, &root.join("all"), Some(1), 1_000_000).expect("kept");
        assert_eq!((all.updates_kept, all.buckets), (250, 1));
        let err = keep_run(&out, &root.join("again"), None, 1_000_000).expect_err("kept copy");
        assert!(err.to_string().contains("it has no episodes.csv"), "{err}");
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn missing_and_wrong_directories_are_refused_clearly() {
        let root = temp_dir("refused");
        let err = keep_run(&root.join("nope"), &root.join("o"), None, 1).expect_err("missing");
        assert!(matches!(err, ResultsError::NoDir { .. }), "{err}");
        assert!(err.to_string().contains("nope: no such directory"), "{err}");
        let plain = root.join("plain");
        std::fs::create_dir_all(&plain).expect("dir");
        let err = keep_run(&plain, &root.join("o"), None, 1).expect_err("not a run");
        assert!(
            err.to_string()
                .contains("is not a run directory: it has no config.toml"),
            "{err}"
        );
        let run = root.join("run");
        fake_run(&run, 3);
        let err = keep_run(&run, &run, None, 1).expect_err("itself");
        assert!(matches!(err, ResultsError::OutIsARun { .. }), "{err}");
        let other = root.join("other");
        fake_run(&other, 3);
        assert!(matches!(
            keep_run(&run, &other, None, 1),
            Err(ResultsError::OutIsARun { .. })
        ));
        assert!(matches!(
            keep_run(&run, &root.join("o"), Some(0), 1),
            Err(ResultsError::Zero { .. })
        ));
        std::fs::write(run.join("episodes.csv"), format!("{EPISODES_HEADER}\n")).expect("write");
        let err = keep_run(&run, &root.join("o"), None, 1).expect_err("no episodes");
        assert!(err.to_string().contains("no training episode"), "{err}");
        assert!(!root.join("o").exists(), "nothing is written when refused");
        std::fs::remove_dir_all(&root).ok();
    }
}
