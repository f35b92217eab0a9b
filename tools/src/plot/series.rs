//! The data behind the plots: the two CSV files of a run directory parsed into rows, and the
//! series maths (moving average, interpolation onto a common grid, mean ± std across runs).
//!
//! Columns are found by their header names, so extra or reordered columns are tolerated; a
//! missing column, a row with the wrong field count or an unparsable field is an error that
//! names the file and line. Float fields may be `NaN` (any case) or empty, which reads as NaN
//! (`mean_return` and `mean_length` are empty until an episode has ended).

use std::path::Path;

use super::PlotError;

/// One row of `updates.csv`: one PPO update.
#[derive(Debug, Clone, PartialEq)]
pub struct UpdateRow {
    /// Policy version after the update.
    pub version: u64,
    /// Env steps trained on so far.
    pub env_steps: u64,
    /// Seconds since the run started.
    pub wall_seconds: f64,
    /// Env steps per second.
    pub sps: f64,
    /// Clipped surrogate loss.
    pub policy_loss: f64,
    /// Value-function loss.
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Approximate KL divergence between the old and new policy.
    pub approx_kl: f64,
    /// Fraction of samples whose ratio was clipped.
    pub clipfrac: f64,
    /// Explained variance of the value predictions.
    pub explained_variance: f64,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Clip range used.
    pub clip_range: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Mean return of the last 100 episodes (NaN before the first).
    pub mean_return: f64,
    /// Mean length of the last 100 episodes (NaN before the first).
    pub mean_length: f64,
}

/// How a training episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// The hull touched the ground (or the walker left the terrain).
    Fell,
    /// The walker reached the end of the terrain.
    Finished,
    /// The episode hit the time limit.
    TimeLimit,
}

/// One row of `episodes.csv`: one finished training episode.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRow {
    /// The learner's env step count when the episode was booked.
    pub env_steps: u64,
    /// Policy version that the episode's last steps were taken with.
    pub version: u64,
    /// The actor that stepped it.
    pub actor_id: String,
    /// The episode's seed.
    pub seed: u64,
    /// Undiscounted return.
    pub ret: f64,
    /// Steps taken.
    pub length: u64,
    /// How it ended.
    pub outcome: Outcome,
}

const UPDATE_COLUMNS: [&str; 16] = [
    "version",
    "env_steps",
    "wall_seconds",
    "sps",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clipfrac",
    "explained_variance",
    "learning_rate",
    "clip_range",
    "grad_norm",
    "episodes",
    "mean_return",
    "mean_length",
];

const EPISODE_COLUMNS: [&str; 7] = [
    "env_steps",
    "version",
    "actor_id",
    "seed",
    "return",
    "length",
    "outcome",
];

/// Reads `updates.csv`.
pub fn read_updates(path: &Path) -> Result<Vec<UpdateRow>, PlotError> {
    read_table(path, &UPDATE_COLUMNS, |f| {
        Ok(UpdateRow {
            version: int(f[0], "version")?,
            env_steps: int(f[1], "env_steps")?,
            wall_seconds: float(f[2], "wall_seconds")?,
            sps: float(f[3], "sps")?,
            policy_loss: float(f[4], "policy_loss")?,
            value_loss: float(f[5], "value_loss")?,
            entropy: float(f[6], "entropy")?,
            approx_kl: float(f[7], "approx_kl")?,
            clipfrac: float(f[8], "clipfrac")?,
            explained_variance: float(f[9], "explained_variance")?,
            learning_rate: float(f[10], "learning_rate")?,
            clip_range: float(f[11], "clip_range")?,
            grad_norm: float(f[12], "grad_norm")?,
            episodes: int(f[13], "episodes")?,
            mean_return: float(f[14], "mean_return")?,
            mean_length: float(f[15], "mean_length")?,
        })
    })
}

/// Reads `episodes.csv`.
pub fn read_episodes(path: &Path) -> Result<Vec<EpisodeRow>, PlotError> {
    read_table(path, &EPISODE_COLUMNS, |f| {
        Ok(EpisodeRow {
            env_steps: int(f[0], "env_steps")?,
            version: int(f[1], "version")?,
            actor_id: f[2].to_string(),
            seed: int(f[3], "seed")?,
            ret: float(f[4], "return")?,
            length: int(f[5], "length")?,
            outcome: match f[6] {
                "fell" => Outcome::Fell,
                "finished" => Outcome::Finished,
                "time_limit" => Outcome::TimeLimit,
                other => {
                    return Err(format!(
                        "outcome {other:?} is not fell, finished or time_limit"
                    ));
                }
            },
        })
    })
}

/// Reads a CSV file with a header naming at least `columns`, and turns each data row into a
/// `T` with `row`, which gets the fields in the order of `columns`. Blank lines are skipped.
fn read_table<T>(
    path: &Path,
    columns: &[&str],
    row: impl Fn(&[&str]) -> Result<T, String>,
) -> Result<Vec<T>, PlotError> {
    let text = std::fs::read_to_string(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            PlotError::Missing {
                path: path.to_path_buf(),
            }
        } else {
            PlotError::Io {
                path: path.to_path_buf(),
                source,
            }
        }
    })?;
    let bad = |line: usize, what: String| PlotError::BadLine {
        path: path.to_path_buf(),
        line,
        what,
    };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')));
    let Some((header_no, header)) = lines.find(|(_, l)| !l.trim().is_empty()) else {
        return Err(bad(1, "empty file, expected a header line".to_string()));
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut index = Vec::with_capacity(columns.len());
    for column in columns {
        match names.iter().position(|n| n == column) {
            Some(i) => index.push(i),
            None => return Err(bad(header_no, format!("header has no column {column:?}"))),
        }
    }
    let mut rows = Vec::new();
    let mut picked = Vec::with_capacity(columns.len());
    for (line, text) in lines {
        if text.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(bad(
                line,
                format!("{} fields, the header has {}", fields.len(), names.len()),
            ));
        }
        picked.clear();
        picked.extend(index.iter().map(|&i| fields[i]));
        rows.push(row(&picked).map_err(|what| bad(line, what))?);
    }
    Ok(rows)
}

fn int(field: &str, name: &str) -> Result<u64, String> {
    field
        .parse()
        .map_err(|_| format!("{name} {field:?} is not a non-negative integer"))
}

fn float(field: &str, name: &str) -> Result<f64, String> {
    if field.is_empty() {
        return Ok(f64::NAN);
    }
    field
        .parse()
        .map_err(|_| format!("{name} {field:?} is not a number"))
}

/// A curve: y against x, x non-decreasing, every value finite.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Abscissae (env steps), non-decreasing.
    pub x: Vec<f64>,
    /// Values.
    pub y: Vec<f64>,
}

impl Series {
    /// The finite (x, y) points of `points`, sorted by x (stably, so equal x keep their order).
    pub fn from_points(points: impl IntoIterator<Item = (f64, f64)>) -> Self {
        let mut pts: Vec<(f64, f64)> = points
            .into_iter()
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (x, y) = pts.into_iter().unzip();
        Self { x, y }
    }

    /// Whether the series has no points.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// Linear interpolation at `at`, clamped to the end values outside the series; among
    /// points with equal x the last one counts. `None` for an empty series.
    pub fn interpolate(&self, at: f64) -> Option<f64> {
        let n = self.x.len();
        let after = self.x.partition_point(|&v| v <= at);
        match after {
            _ if n == 0 => None,
            0 => Some(self.y[0]),
            a if a == n => Some(self.y[n - 1]),
            a => {
                let (x0, x1) = (self.x[a - 1], self.x[a]);
                let t = (at - x0) / (x1 - x0);
                Some(self.y[a - 1] + t * (self.y[a] - self.y[a - 1]))
            }
        }
    }
}

/// Trailing moving average: element i is the mean of values `i + 1 - window ..= i` (of all
/// values so far while fewer than `window` exist). A window of 0 is treated as 1.
pub fn moving_average(values: &[f64], window: usize) -> Vec<f64> {
    let window = window.max(1);
    let mut sum = 0.0;
    let mut out = Vec::with_capacity(values.len());
    for (i, &v) in values.iter().enumerate() {
        sum += v;
        if i >= window {
            sum -= values[i - window];
        }
        out.push(sum / (i + 1).min(window) as f64);
    }
    out
}

/// Mean and standard deviation across runs on a common grid of x.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// The grid, evenly spaced over the x range that every run covers.
    pub x: Vec<f64>,
    /// Mean across runs at each grid point.
    pub mean: Vec<f64>,
    /// Population standard deviation (divided by the number of runs) at each grid point.
    pub std: Vec<f64>,
}

/// Interpolates every run onto `points` evenly spaced x over the overlap of the runs' x
/// ranges and takes the mean and standard deviation there. `None` when there are no runs,
/// one is empty, the overlap is a single point or less, or `points` < 2.
pub fn band(runs: &[&Series], points: usize) -> Option<Band> {
    if runs.is_empty() || points < 2 || runs.iter().any(|r| r.is_empty()) {
        return None;
    }
    let lo = runs.iter().map(|r| r.x[0]).fold(f64::MIN, f64::max);
    let hi = runs
        .iter()
        .map(|r| r.x[r.x.len() - 1])
        .fold(f64::MAX, f64::min);
    if hi <= lo {
        return None;
    }
    let n = runs.len() as f64;
    let mut out = Band {
        x: Vec::with_capacity(points),
        mean: Vec::with_capacity(points),
        std: Vec::with_capacity(points),
    };
    for i in 0..points {
        let x = lo + (hi - lo) * i as f64 / (points - 1) as f64;
        let ys: Vec<f64> = runs.iter().filter_map(|r| r.interpolate(x)).collect();
        let mean = ys.iter().sum::<f64>() / n;
        let var = ys.iter().map(|y| (y - mean).powi(2)).sum::<f64>() / n;
        out.x.push(x);
        out.mean.push(mean);
        out.std.push(var.sqrt());
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_learner::runs::metrics::UPDATES_HEADER;

    fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("stride-plot-series-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join(name);
        std::fs::write(&path, text).expect("write");
        path
    }

    #[test]
    fn updates_csv_parses_with_empty_and_nan_fields() {
        let text = format!(
            "{UPDATES_HEADER}\n1,65536,3.5,18724.5,-0.01,120.5,5.67,0.004,0.05,NaN,0.0003,0.2,0.8,0,,\n\
             2,131072,7.0,18000,0.002,80,5.6,nan,0.1,0.3,0.0003,0.2,0.7,12,-101.25,88.5\n\n"
        );
        let path = temp_file("updates-ok.csv", &text);
        let rows = read_updates(&path).expect("parse");
        assert_eq!(rows.len(), 2);
        assert_eq!((rows[0].version, rows[0].env_steps), (1, 65536));
        assert_eq!(rows[0].value_loss, 120.5);
        assert!(rows[0].explained_variance.is_nan());
        assert!(rows[0].mean_return.is_nan() && rows[0].mean_length.is_nan());
        assert!(rows[1].approx_kl.is_nan());
        assert_eq!((rows[1].episodes, rows[1].mean_return), (12, -101.25));
    }

    #[test]
    fn episodes_csv_parses_and_reordered_columns_are_found_by_name() {
        let text = "outcome,return,env_steps,version,actor_id,seed,length\n\
                    fell,-98.5,2048,0,actor-1,17,73\ntime_limit,12.25,4096,1,2,18,1600\nfinished,301,8192,2,2,19,900\n";
        let path = temp_file("episodes-ok.csv", text);
        let rows = read_episodes(&path).expect("parse");
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[0].outcome, Outcome::Fell);
        assert_eq!(rows[0].actor_id, "actor-1");
        assert_eq!(
            (rows[1].env_steps, rows[1].ret, rows[1].length),
            (4096, 12.25, 1600)
        );
        assert_eq!(rows[2].outcome, Outcome::Finished);
    }

    #[test]
    fn bad_lines_name_the_file_and_line() {
        let header = "env_steps,version,actor_id,seed,return,length,outcome";
        for (body, line, needle) in [
            ("1,0,a,1,-5,10,fell\n2,0,a,1,x,10,fell\n", 3, "return \"x\""),
            ("1,0,a,1,-5,10,fell\n\n2,0,a,1,-5,10\n", 4, "6 fields"),
            ("1,0,a,1,-5,10,flew\n", 2, "flew"),
            ("-1,0,a,1,-5,10,fell\n", 2, "env_steps"),
        ] {
            let path = temp_file("episodes-bad.csv", &format!("{header}\n{body}"));
            let err = read_episodes(&path).expect_err(body);
            let message = err.to_string();
            assert!(
                matches!(err, PlotError::BadLine { line: l, .. } if l == line),
                "{message}"
            );
            assert!(message.contains("episodes-bad.csv"), "{message}");
            assert!(message.contains(&format!(":{line}:")), "{message}");
            assert!(message.contains(needle), "{message}");
        }
        let path = temp_file("updates-bad.csv", "version,env_steps\n1,2\n");
        let message = read_updates(&path).expect_err("columns").to_string();
        assert!(
            message.contains("wall_seconds") && message.contains(":1:"),
            "{message}"
        );
        let missing = read_updates(&path.with_file_name("nope.csv")).expect_err("missing");
        assert!(matches!(missing, PlotError::Missing { .. }), "{missing}");
    }

    #[test]
    fn moving_average_uses_what_exists_at_the_start() {
        let ma = moving_average(&[1.0, 3.0, 5.0, 7.0, 9.0], 3);
        assert_eq!(ma, vec![1.0, 2.0, 3.0, 5.0, 7.0]);
        assert_eq!(moving_average(&[4.0, 6.0], 0), vec![4.0, 6.0]);
        assert!(moving_average(&[], 50).is_empty());
        // Against the naive definition on a longer sequence.
        let values: Vec<f64> = (0..200).map(|i| ((i * 37) % 101) as f64 - 50.0).collect();
        let fast = moving_average(&values, 50);
        for (i, got) in fast.iter().enumerate() {
            let from = (i + 1).saturating_sub(50);
            let window = &values[from..=i];
            let naive = window.iter().sum::<f64>() / window.len() as f64;
            assert!((got - naive).abs() < 1e-9, "{i}: {got} vs {naive}");
        }
    }

    #[test]
    fn series_drops_non_finite_points_and_interpolates() {
        let s = Series::from_points([(2.0, 20.0), (0.0, 0.0), (1.0, f64::NAN), (4.0, 0.0)]);
        assert_eq!(s.x, vec![0.0, 2.0, 4.0]);
        assert_eq!(s.interpolate(1.0), Some(10.0));
        assert_eq!(s.interpolate(3.0), Some(10.0));
        assert_eq!(s.interpolate(-5.0), Some(0.0));
        assert_eq!(s.interpolate(9.0), Some(0.0));
        assert_eq!(Series::default().interpolate(1.0), None);
        // Equal x: the last value at that x counts.
        let dup = Series::from_points([(0.0, 0.0), (1.0, 5.0), (1.0, 7.0), (2.0, 7.0)]);
        assert_eq!(dup.interpolate(1.0), Some(7.0));
    }

    #[test]
    fn band_of_two_runs_is_their_mean_and_half_difference_over_the_overlap() {
        let a = Series::from_points([(0.0, 0.0), (10.0, 10.0)]);
        let b = Series::from_points([(2.0, 4.0), (12.0, 4.0)]);
        let band = band(&[&a, &b], 5).expect("overlap");
        assert_eq!(band.x, vec![2.0, 4.0, 6.0, 8.0, 10.0]);
        assert_eq!(band.mean, vec![3.0, 4.0, 5.0, 6.0, 7.0]);
        assert_eq!(band.std, vec![1.0, 0.0, 1.0, 2.0, 3.0]);
        let apart = Series::from_points([(20.0, 1.0), (30.0, 1.0)]);
        assert!(super::band(&[&a, &apart], 5).is_none());
        assert!(super::band(&[&a, &Series::default()], 5).is_none());
        let single = super::band(&[&a], 3).expect("one run");
        assert_eq!(single.std, vec![0.0; 3]);
    }
}
