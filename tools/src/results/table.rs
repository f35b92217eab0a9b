//! The markdown table of groups of runs (`stride results table LABEL=DIR,DIR,... ...`).
//!
//! Contract. Each directory is a run directory or a kept copy of one
//! ([`super::keep`]); the table reads its `config.toml` (the seed), `eval-final.json` and
//! `eval-best.json` (the closing evaluation), `train-summary.json` (env steps and wall time)
//! and, for the env steps and the last version where the summary is missing, `updates.csv`.
//! Where any run of the table also holds `gymnasium-final.json` or `gymnasium-best.json`
//! (the same checkpoints run in Gymnasium by `tools/gym-reference/eval_policy.py --json`,
//! the transfer check), two columns follow the best score: `final in Gymnasium` and `best in
//! Gymnasium`, formatted as the scores (`-` where a run lacks the file; `as final` where the
//! best checkpoint is the last). One row per run, in the order given:
//!
//! ```text
//! | group | run | seed | final test score | best test score | env steps | wall time | env steps/s |
//! | sync | m2-sync-s1 | 1 | 296.8 ± 1.6 (v77; 100 finished) | 295.2 ± 21.7 (v57; 99 finished, 1 fell) | 5,046,272 | 48 s | 105,127 |
//! ```
//!
//! - a score is the evaluation's mean ± population std over its episodes (one decimal), the
//!   checkpoint's version and the non-zero outcome counts (finished, fell, time limit), and
//!   `; solved` when the mean reaches the env's threshold; `not evaluated` without
//!   `eval-final.json`. An evaluation of another version than the run's last update says
//!   so (`; evaluated v70, the run ends at v77`);
//! - the best score is `as final (vN)` without `eval-best.json` (the closing evaluation
//!   writes it only when the best checkpoint is another version);
//! - env steps are the run's at the end of its last session (else the last `updates.csv`
//!   row's); wall time (to 0.1 s below 10 s) and env steps/s are over all the sessions of
//!   `train-summary.json` (`-` without one; `(N sessions)` after a resume).
//!
//! A group of two or more runs ends with a mean row, `mean of N`: the mean of the runs'
//! scores `± std across runs` (the population std of the runs' means, not of episodes), the
//! outcome counts summed, and the means of the other columns over the runs that have them
//! (the best column takes a run's final score where it has no best one).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use stride_common::config::TrainConfig;

use super::summary::TrainSummary;
use super::{ResultsError, read_text};
use crate::eval::{EvalRecord, EvalReport};
use crate::plot::RunGroup;
use crate::plot::series;

/// What the table shows of one run.
#[derive(Clone, Debug, PartialEq)]
pub struct RunResult {
    /// The directory's name.
    pub name: String,
    /// The config's seed.
    pub seed: u64,
    /// The closing evaluation of the last checkpoint.
    pub final_eval: Option<EvalRecord>,
    /// The closing evaluation of the best checkpoint, where it is another version.
    pub best_eval: Option<EvalRecord>,
    /// The last checkpoint run in Gymnasium (`gymnasium-final.json`).
    pub gym_final: Option<EvalRecord>,
    /// The best checkpoint run in Gymnasium (`gymnasium-best.json`).
    pub gym_best: Option<EvalRecord>,
    /// The sessions that trained the run.
    pub summary: Option<TrainSummary>,
    /// The last `updates.csv` row's version and env steps.
    pub last_update: Option<(u64, u64)>,
}

impl RunResult {
    /// The run's env steps: at the end of its last session, else at its last update.
    pub fn env_steps(&self) -> Option<u64> {
        self.summary
            .as_ref()
            .and_then(TrainSummary::run_env_steps)
            .or(self.last_update.map(|(_, steps)| steps))
    }
}

fn read_eval(path: &Path) -> Result<Option<EvalRecord>, ResultsError> {
    if !path.exists() {
        return Ok(None);
    }
    EvalRecord::from_json(&read_text(path)?)
        .map(Some)
        .map_err(|e| ResultsError::Bad {
            path: path.to_path_buf(),
            what: format!("not an evaluation's JSON: {e}"),
        })
}

/// Reads what the table shows of the run (or kept copy) in `dir`.
pub fn read_run(dir: &Path) -> Result<RunResult, ResultsError> {
    if !dir.is_dir() {
        return Err(ResultsError::NoDir {
            path: dir.to_path_buf(),
        });
    }
    let config_path = dir.join("config.toml");
    if !config_path.is_file() {
        return Err(ResultsError::NotARun {
            path: dir.to_path_buf(),
            missing: "config.toml",
        });
    }
    let config =
        TrainConfig::from_toml_str(&read_text(&config_path)?).map_err(|e| ResultsError::Bad {
            path: config_path.clone(),
            what: e.to_string(),
        })?;
    let updates_path = dir.join("updates.csv");
    let last_update = if updates_path.is_file() {
        series::read_updates(&updates_path)?
            .last()
            .map(|u| (u.version, u.env_steps))
    } else {
        None
    };
    let name = dir
        .canonicalize()
        .ok()
        .as_deref()
        .unwrap_or(dir)
        .file_name()
        .map_or_else(
            || dir.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
    Ok(RunResult {
        name,
        seed: config.seed,
        final_eval: read_eval(&dir.join("eval-final.json"))?,
        best_eval: read_eval(&dir.join("eval-best.json"))?,
        gym_final: read_eval(&dir.join("gymnasium-final.json"))?,
        gym_best: read_eval(&dir.join("gymnasium-best.json"))?,
        summary: TrainSummary::read(&dir.join("train-summary.json"))?,
        last_update,
    })
}

/// A labelled group of read runs.
#[derive(Clone, Debug, PartialEq)]
pub struct ResultGroup {
    /// The label, in the first column.
    pub label: String,
    /// Its runs.
    pub runs: Vec<RunResult>,
}

/// Reads every group's runs and formats the table (see the module documentation).
/// Refused: no groups, a group without runs, a label that is empty or holds `|`, and any
/// directory [`read_run`] refuses.
pub fn results_table(groups: &[RunGroup]) -> Result<String, ResultsError> {
    if groups.is_empty() {
        return Err(ResultsError::BadGroup {
            label: String::new(),
            what: "no groups given (LABEL=DIR,DIR,...)",
        });
    }
    let mut read = Vec::with_capacity(groups.len());
    for group in groups {
        if group.label.is_empty() || group.label.contains(['|', '\n']) {
            return Err(ResultsError::BadGroup {
                label: group.label.clone(),
                what: "a label must be non-empty and hold no '|'",
            });
        }
        if group.runs.is_empty() {
            return Err(ResultsError::BadGroup {
                label: group.label.clone(),
                what: "no run directories",
            });
        }
        let runs = group
            .runs
            .iter()
            .map(|d: &PathBuf| read_run(d))
            .collect::<Result<_, _>>()?;
        read.push(ResultGroup {
            label: group.label.clone(),
            runs,
        });
    }
    Ok(markdown_table(&read))
}

/// The table's header and separator lines.
pub const TABLE_HEADER: &str = "| group | run | seed | final test score | best test score | \
env steps | wall time | env steps/s |\n|---|---|---|---|---|---|---|---|\n";

/// The header and separator lines of a table with the Gymnasium columns.
pub const TABLE_HEADER_WITH_GYMNASIUM: &str = "| group | run | seed | final test score | \
best test score | final in Gymnasium | best in Gymnasium | env steps | wall time | env steps/s \
|\n|---|---|---|---|---|---|---|---|---|---|\n";

/// The best checkpoint's cell: its evaluation, else `as final` when the final one exists.
fn best_cell(best: Option<&EvalRecord>, last: Option<&EvalRecord>) -> String {
    match (best, last) {
        (Some(best), _) => score(best, None),
        (None, Some(last)) => match last.version {
            Some(v) => format!("as final (v{v})"),
            None => "as final".to_string(),
        },
        (None, None) => "not evaluated".to_string(),
    }
}

/// Formats the table of `groups` (see the module documentation), ending in a newline.
pub fn markdown_table(groups: &[ResultGroup]) -> String {
    let with_gym = groups
        .iter()
        .flat_map(|g| &g.runs)
        .any(|r| r.gym_final.is_some() || r.gym_best.is_some());
    let mut text = if with_gym {
        TABLE_HEADER_WITH_GYMNASIUM
    } else {
        TABLE_HEADER
    }
    .to_string();
    for group in groups {
        let label = cell(&group.label);
        for run in &group.runs {
            let last_version = run.last_update.map(|(v, _)| v);
            let final_cell = match &run.final_eval {
                Some(e) => score(e, last_version),
                None => "not evaluated".to_string(),
            };
            let mut best_cells = best_cell(run.best_eval.as_ref(), run.final_eval.as_ref());
            if with_gym {
                let gym_final = run.gym_final.as_ref().map(|e| score(e, None));
                let gym_best = match (&run.gym_best, &run.gym_final) {
                    (None, None) => "-".to_string(),
                    (best, last) => best_cell(best.as_ref(), last.as_ref()),
                };
                write!(best_cells, " | {} | {gym_best}", or_dash(gym_final))
                    .expect("writing to a String");
            }
            let summary = run.summary.as_ref();
            writeln!(
                text,
                "| {label} | {} | {} | {final_cell} | {best_cells} | {} | {} | {} |",
                cell(&run.name),
                run.seed,
                or_dash(run.env_steps().map(thousands)),
                or_dash(summary.map(|s| wall(s.wall_seconds(), s.sessions.len()))),
                or_dash(summary.and_then(TrainSummary::steps_per_second).map(rate)),
            )
            .expect("writing to a String");
        }
        if group.runs.len() >= 2 {
            let finals: Vec<&EvalReport> = group
                .runs
                .iter()
                .filter_map(|r| r.final_eval.as_ref().map(|e| &e.report))
                .collect();
            let bests: Vec<&EvalReport> = group
                .runs
                .iter()
                .filter_map(|r| r.best_eval.as_ref().or(r.final_eval.as_ref()))
                .map(|e| &e.report)
                .collect();
            let steps: Vec<f64> = group
                .runs
                .iter()
                .filter_map(|r| r.env_steps().map(|s| s as f64))
                .collect();
            let summaries: Vec<&TrainSummary> = group
                .runs
                .iter()
                .filter_map(|r| r.summary.as_ref())
                .collect();
            let walls: Vec<f64> = summaries.iter().map(|s| s.wall_seconds()).collect();
            let rates: Vec<f64> = summaries
                .iter()
                .filter_map(|s| s.steps_per_second())
                .collect();
            let mut best_mean = mean_score(&bests);
            if with_gym {
                let gym_finals: Vec<&EvalReport> = group
                    .runs
                    .iter()
                    .filter_map(|r| r.gym_final.as_ref().map(|e| &e.report))
                    .collect();
                let gym_bests: Vec<&EvalReport> = group
                    .runs
                    .iter()
                    .filter_map(|r| r.gym_best.as_ref().or(r.gym_final.as_ref()))
                    .map(|e| &e.report)
                    .collect();
                write!(
                    best_mean,
                    " | {} | {}",
                    mean_score(&gym_finals),
                    mean_score(&gym_bests)
                )
                .expect("writing to a String");
            }
            writeln!(
                text,
                "| {label} | mean of {} | | {} | {best_mean} | {} | {} | {} |",
                group.runs.len(),
                mean_score(&finals),
                or_dash(mean(&steps).map(|m| thousands(m.round() as u64))),
                or_dash(mean(&walls).map(|m| wall(m, 1))),
                or_dash(mean(&rates).map(rate)),
            )
            .expect("writing to a String");
        }
    }
    text
}

/// A table cell's text with its `|` escaped.
fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

fn or_dash(value: Option<String>) -> String {
    value.unwrap_or_else(|| "-".to_string())
}

/// `n` with a comma every three digits: 5,046,272.
pub fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn rate(steps_per_second: f64) -> String {
    thousands(steps_per_second.round().max(0.0) as u64)
}

/// Wall seconds: to 0.1 s below 10 s, else to the second.
fn wall(seconds: f64, sessions: usize) -> String {
    let s = if seconds < 9.95 {
        format!("{:.1}", seconds.max(0.0))
    } else {
        thousands(seconds.round() as u64)
    };
    if sessions > 1 {
        format!("{s} s ({sessions} sessions)")
    } else {
        format!("{s} s")
    }
}

/// The non-zero outcome counts: `100 finished`, `99 finished, 1 fell`.
fn counts(finished: usize, fell: usize, time_limit: usize) -> String {
    let parts: Vec<String> = [
        (finished, "finished"),
        (fell, "fell"),
        (time_limit, "time limit"),
    ]
    .into_iter()
    .filter(|(n, _)| *n > 0)
    .map(|(n, what)| format!("{n} {what}"))
    .collect();
    if parts.is_empty() {
        "0 episodes".to_string()
    } else {
        parts.join(", ")
    }
}

/// One evaluation's cell; `last_version` is the run's last update, to flag a stale one.
fn score(e: &EvalRecord, last_version: Option<u64>) -> String {
    let r = &e.report;
    let mut inside = String::new();
    if let Some(v) = e.version {
        write!(inside, "v{v}; ").expect("writing to a String");
    }
    inside.push_str(&counts(r.finished, r.fell, r.time_limit));
    if r.solved {
        inside.push_str("; solved");
    }
    if let (Some(v), Some(last)) = (e.version, last_version)
        && v != last
    {
        write!(inside, "; evaluated v{v}, the run ends at v{last}").expect("writing to a String");
    }
    format!("{:.1} ± {:.1} ({inside})", r.mean, r.std)
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// The mean row's score cell: the runs' mean ± the std of their means, and summed counts.
fn mean_score(reports: &[&EvalReport]) -> String {
    let means: Vec<f64> = reports.iter().map(|r| r.mean).collect();
    let Some(m) = mean(&means) else {
        return "not evaluated".to_string();
    };
    let std = (means.iter().map(|x| (x - m).powi(2)).sum::<f64>() / means.len() as f64).sqrt();
    let sum = |f: fn(&EvalReport) -> usize| reports.iter().map(|r| f(r)).sum::<usize>();
    format!(
        "{m:.1} ± {std:.1} across runs ({})",
        counts(sum(|r| r.finished), sum(|r| r.fell), sum(|r| r.time_limit))
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::results::summary::TrainSession;

    fn report(mean: f64, std: f64, finished: usize, fell: usize) -> EvalReport {
        EvalReport {
            episodes: finished + fell,
            mean,
            std,
            min: mean - 10.0,
            max: mean + 1.0,
            mean_length: 1000.0,
            fell,
            finished,
            time_limit: 0,
            threshold: 300.0,
            solved: mean >= 300.0,
        }
    }

    fn record(label: &str, version: u64, report: EvalReport) -> EvalRecord {
        EvalRecord {
            env: "BipedalWalker-v3".to_string(),
            episodes: Vec::new(),
            first_seed: 0,
            label: Some(label.to_string()),
            policy: format!("policy version {version}, mean action"),
            report,
            version: Some(version),
        }
    }

    fn summary(steps: u64, wall: f64) -> TrainSummary {
        TrainSummary {
            sessions: vec![TrainSession {
                command: "train".to_string(),
                resumed_at_env_steps: 0,
                env_steps: steps,
                wall_seconds: wall,
                steps_per_second: steps as f64 / wall,
                actors: Some(2),
            }],
            started_from: None,
        }
    }

    #[test]
    fn rows_show_scores_counts_versions_steps_and_wall_time_and_groups_a_mean() {
        let a = RunResult {
            name: "m-sync-s1".to_string(),
            seed: 1,
            final_eval: Some(record("final", 77, report(296.84, 1.62, 100, 0))),
            best_eval: Some(record("best", 57, report(295.2, 21.7, 99, 1))),
            gym_final: None,
            gym_best: None,
            summary: Some(summary(5_046_272, 48.0)),
            last_update: Some((77, 5_046_272)),
        };
        let b = RunResult {
            name: "m-sync-s2".to_string(),
            seed: 2,
            final_eval: Some(record("final", 77, report(300.6, 1.0, 100, 0))),
            best_eval: None,
            gym_final: None,
            gym_best: None,
            summary: None,
            last_update: Some((77, 5_046_272)),
        };
        let lone = RunResult {
            name: "x|y".to_string(),
            seed: 3,
            final_eval: Some(record("final", 70, report(10.0, 2.0, 0, 3))),
            best_eval: None,
            gym_final: None,
            gym_best: None,
            summary: Some(TrainSummary {
                sessions: vec![summary(100, 2.0).sessions[0].clone(), {
                    let mut s = summary(300, 2.0).sessions[0].clone();
                    s.resumed_at_env_steps = 100;
                    s
                }],
                started_from: None,
            }),
            last_update: Some((77, 400)),
        };
        let table = markdown_table(&[
            ResultGroup {
                label: "sync".to_string(),
                runs: vec![a, b],
            },
            ResultGroup {
                label: "other".to_string(),
                runs: vec![lone],
            },
        ]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 2 + 3 + 1, "{table}");
        assert_eq!(format!("{}\n{}\n", lines[0], lines[1]), TABLE_HEADER);
        assert_eq!(
            lines[2],
            "| sync | m-sync-s1 | 1 | 296.8 ± 1.6 (v77; 100 finished) | \
             295.2 ± 21.7 (v57; 99 finished, 1 fell) | 5,046,272 | 48 s | 105,131 |"
        );
        assert_eq!(
            lines[3],
            "| sync | m-sync-s2 | 2 | 300.6 ± 1.0 (v77; 100 finished; solved) | as final (v77) | \
             5,046,272 | - | - |"
        );
        // Final means 296.84 and 300.6: mean 298.72, std 1.88; bests 295.2 and 300.6.
        assert_eq!(
            lines[4],
            "| sync | mean of 2 | | 298.7 ± 1.9 across runs (200 finished) | \
             297.9 ± 2.7 across runs (199 finished, 1 fell) | 5,046,272 | 48 s | 105,131 |"
        );
        assert_eq!(
            lines[5],
            "| other | x\\|y | 3 | 10.0 ± 2.0 (v70; 3 fell; evaluated v70, the run ends at v77) | \
             as final (v70) | 400 | 4.0 s (2 sessions) | 100 |"
        );
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(12_345_678), "12,345,678");
    }

    #[test]
    fn gymnasium_scores_add_two_columns_beside_the_test_scores() {
        let with = RunResult {
            name: "v3-s1".to_string(),
            seed: 1,
            final_eval: Some(record("final", 77, report(323.7, 1.3, 100, 0))),
            best_eval: Some(record("best", 70, report(321.3, 1.5, 100, 0))),
            gym_final: Some(record("final", 77, report(323.6, 1.3, 100, 0))),
            gym_best: Some(record("best", 70, report(301.2, 40.0, 99, 1))),
            summary: None,
            last_update: Some((77, 5_046_272)),
        };
        let only_final = RunResult {
            name: "v3-s2".to_string(),
            seed: 2,
            final_eval: Some(record("final", 77, report(312.0, 2.0, 100, 0))),
            best_eval: None,
            gym_final: Some(record("final", 77, report(310.0, 3.0, 100, 0))),
            gym_best: None,
            summary: None,
            last_update: Some((77, 5_046_272)),
        };
        let table = markdown_table(&[ResultGroup {
            label: "v3".to_string(),
            runs: vec![with, only_final],
        }]);
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(
            format!("{}\n{}\n", lines[0], lines[1]),
            TABLE_HEADER_WITH_GYMNASIUM
        );
        assert_eq!(
            lines[2],
            "| v3 | v3-s1 | 1 | 323.7 ± 1.3 (v77; 100 finished; solved) | \
             321.3 ± 1.5 (v70; 100 finished; solved) | 323.6 ± 1.3 (v77; 100 finished; solved) | \
             301.2 ± 40.0 (v70; 99 finished, 1 fell; solved) | 5,046,272 | - | - |"
        );
        assert_eq!(
            lines[3],
            "| v3 | v3-s2 | 2 | 312.0 ± 2.0 (v77; 100 finished; solved) | as final (v77) | \
             310.0 ± 3.0 (v77; 100 finished; solved) | as final (v77) | 5,046,272 | - | - |"
        );
        // Gymnasium bests: 301.2 and (as final) 310.0, mean 305.6, std 4.4.
        assert!(
            lines[4].contains(
                "| 316.8 ± 6.8 across runs (200 finished) | 305.6 ± 4.4 across runs (199 finished, 1 fell) |"
            ),
            "{}",
            lines[4]
        );
        assert_eq!(lines[4].matches('|').count(), 11, "{}", lines[4]);
    }

    #[test]
    fn unreadable_runs_and_bad_groups_are_refused() {
        let root = std::env::temp_dir().join(format!("stride-table-{}", std::process::id()));
        std::fs::remove_dir_all(&root).ok();
        let group = |label: &str, runs: Vec<PathBuf>| RunGroup {
            label: label.to_string(),
            runs,
        };
        let err = results_table(&[group("a", vec![root.join("nope")])]).expect_err("missing");
        assert!(err.to_string().contains("nope: no such directory"), "{err}");
        std::fs::create_dir_all(&root).expect("dir");
        let err = results_table(&[group("a", vec![root.clone()])]).expect_err("not a run");
        assert!(err.to_string().contains("it has no config.toml"), "{err}");
        assert!(results_table(&[group("a", vec![])]).is_err());
        assert!(results_table(&[group("a|b", vec![root.clone()])]).is_err());
        assert!(results_table(&[]).is_err());
        // A run without evaluations or summary still tabulates.
        std::fs::write(root.join("config.toml"), "seed = 4\n").expect("config");
        let table = results_table(&[group("a", vec![root.clone()])]).expect("table");
        assert!(
            table.ends_with("| 4 | not evaluated | not evaluated | - | - | - |\n"),
            "{table}"
        );
        std::fs::write(root.join("eval-final.json"), "{\"env\": 1}").expect("write");
        let err = results_table(&[group("a", vec![root.clone()])]).expect_err("bad json");
        assert!(
            err.to_string().contains("not an evaluation's JSON"),
            "{err}"
        );
        std::fs::remove_dir_all(&root).ok();
    }
}
