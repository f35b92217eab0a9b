//! Comparison of groups of runs (e.g. training configurations × seeds): each group's mean
//! smoothed return ± one standard deviation across its runs on one plot, and a table of the
//! same numbers at checkpoint steps.
//!
//! The smoothed return is the one the single-group return plot draws: the
//! [`RETURN_WINDOW`](super::RETURN_WINDOW)-episode trailing moving average of a run's episode returns against the
//! env steps at which the episodes ended, linearly interpolated between episodes. A run
//! *covers* the env steps from its first to its last episode. When any compared run is a
//! kept copy (no `episodes.csv`), every run's smoothed return is instead `updates.csv`'s
//! mean return of the last 100 episodes at each (kept) update, and a run covers the steps
//! from its first update with a mean return to its last (see `super`'s documentation).
//! Standard deviations are
//! population ones (divided by the number of runs, not n − 1), as in [`band`] and the
//! several-run plots.

use std::collections::HashSet;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::chart::{Figure, Layer, Mark, Panel, alpha, rgb};
use super::series::{Band, Series, UpdateRow, band};
use super::{
    BAND_POINTS, PlotError, PlotOptions, ReturnBasis, Run, SIZE, colour, legend_name, load_run,
    return_series, solved_lines, write_file, write_png,
};

/// Checkpoint spacing of the comparison table when none is given: every million env steps.
pub const DEFAULT_EVERY: u64 = 1_000_000;

/// A labelled group of run directories (e.g. the seeds of one training configuration).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunGroup {
    /// The group's name in the legend and in the table's column names.
    pub label: String,
    /// Its run directories.
    pub runs: Vec<PathBuf>,
}

impl RunGroup {
    /// Parses `LABEL=DIR,DIR,...` (the command lines' form); empty directory names (a
    /// trailing comma) are skipped, so `LABEL=` is a group without runs, which plotting and
    /// tabulating refuse.
    pub fn parse(text: &str) -> Result<Self, String> {
        let Some((label, dirs)) = text.split_once('=') else {
            return Err(format!("{text:?} is not LABEL=DIR,DIR,..."));
        };
        let label = label.trim();
        if label.is_empty() {
            return Err(format!("{text:?} has an empty label (LABEL=DIR,DIR,...)"));
        }
        Ok(Self {
            label: label.to_string(),
            runs: dirs
                .split(',')
                .map(str::trim)
                .filter(|d| !d.is_empty())
                .map(PathBuf::from)
                .collect(),
        })
    }
}

/// One group's columns of the comparison table.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupColumn {
    /// The group's label.
    pub label: String,
    /// Mean smoothed return across the runs covering each step (NaN where none does).
    pub mean: Vec<f64>,
    /// Population standard deviation across those runs (0 for one run, NaN for none).
    pub std: Vec<f64>,
    /// How many of the group's runs cover each step.
    pub n: Vec<usize>,
}

/// The comparison table: the groups' smoothed return at checkpoint steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The checkpoint steps: the multiples of the spacing from the first one that every run
    /// of every group reaches up to the last one that any run reaches.
    pub steps: Vec<u64>,
    /// One entry per group, in the order given.
    pub groups: Vec<GroupColumn>,
}

impl Comparison {
    /// The header of [`Comparison::to_csv`]: `env_steps`, then `<label>_mean`,
    /// `<label>_std` and `<label>_n` for each group.
    pub fn header(&self) -> Vec<String> {
        let mut header = vec!["env_steps".to_string()];
        for g in &self.groups {
            header.extend(["mean", "std", "n"].map(|c| format!("{}_{c}", g.label)));
        }
        header
    }

    /// The table as CSV text, one row per step; a group no run of which covers a step has
    /// empty mean and std fields there. Numbers are written in full (shortest round trip).
    pub fn to_csv(&self) -> String {
        let mut text = self.header().join(",");
        text.push('\n');
        for (row, step) in self.steps.iter().enumerate() {
            text.push_str(&step.to_string());
            for g in &self.groups {
                let (mean, std) = if g.n[row] == 0 {
                    (String::new(), String::new())
                } else {
                    (g.mean[row].to_string(), g.std[row].to_string())
                };
                write!(text, ",{mean},{std},{}", g.n[row]).expect("writing to a String");
            }
            text.push('\n');
        }
        text
    }

    /// The table aligned in columns for a terminal, numbers to two decimals.
    pub fn to_text(&self) -> String {
        let header = self.header();
        let rows: Vec<Vec<String>> = self
            .steps
            .iter()
            .enumerate()
            .map(|(row, step)| {
                let mut cells = vec![step.to_string()];
                for g in &self.groups {
                    if g.n[row] == 0 {
                        cells.extend(["-".to_string(), "-".to_string()]);
                    } else {
                        cells.push(format!("{:.2}", g.mean[row]));
                        cells.push(format!("{:.2}", g.std[row]));
                    }
                    cells.push(g.n[row].to_string());
                }
                cells
            })
            .collect();
        let widths: Vec<usize> = (0..header.len())
            .map(|c| {
                rows.iter()
                    .map(|r| r[c].len())
                    .chain([header[c].len()])
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        let mut text = String::new();
        for cells in std::iter::once(&header).chain(&rows) {
            let line: Vec<String> = cells
                .iter()
                .zip(&widths)
                .map(|(cell, &w)| format!("{cell:>w$}"))
                .collect();
            text.push_str(line.join("  ").trim_end());
            text.push('\n');
        }
        text
    }
}

/// Where a group's mean lies against the baseline group's mean ± one (population) standard
/// deviation at one step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// Below the band.
    Below,
    /// Inside it, edges included.
    Within,
    /// Above it.
    Above,
}

impl Placement {
    /// Where `mean` lies against `band_mean` ± `band_std`.
    pub fn of(mean: f64, band_mean: f64, band_std: f64) -> Self {
        if mean < band_mean - band_std {
            Self::Below
        } else if mean > band_mean + band_std {
            Self::Above
        } else {
            Self::Within
        }
    }

    /// The word the tables write.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Below => "below",
            Self::Within => "within",
            Self::Above => "above",
        }
    }
}

/// One group at one step of the table, against the baseline group.
#[derive(Debug, Clone, PartialEq)]
pub struct BandCheck {
    /// The env step.
    pub step: u64,
    /// The group's label.
    pub label: String,
    /// Its mean smoothed return there.
    pub mean: f64,
    /// Its runs covering the step.
    pub n: usize,
    /// The group's mean minus the baseline's.
    pub difference: f64,
    /// Welch's standard error of that difference, `√(s²_a/n_a + s²_b/n_b)` with sample
    /// variances (n − 1); NaN where a group has fewer than two runs there.
    pub standard_error: f64,
    /// Against the baseline's mean ± std; `None` where either group has no run there.
    pub placement: Option<Placement>,
}

impl Comparison {
    /// Every other group at every step, against the group labelled `baseline`: where its
    /// mean lies against the baseline's mean ± one standard deviation, and the difference of
    /// the means with its standard error, which says how far that difference stands out of
    /// the seeds' noise (the band alone does not: it is one group's spread, not the error of
    /// a comparison). Rows by step, then group in the table's order.
    pub fn against(&self, baseline: &str) -> Result<Vec<BandCheck>, PlotError> {
        let base = self
            .groups
            .iter()
            .find(|g| g.label == baseline)
            .ok_or_else(|| PlotError::UnknownBaseline {
                label: baseline.to_string(),
            })?;
        // Sample variance over n: the population variance over n − 1.
        let var_of_mean = |std: f64, n: usize| {
            if n < 2 {
                f64::NAN
            } else {
                std * std / (n - 1) as f64
            }
        };
        let mut rows = Vec::new();
        for (i, &step) in self.steps.iter().enumerate() {
            for g in self.groups.iter().filter(|g| g.label != baseline) {
                let (mean, std, n) = (g.mean[i], g.std[i], g.n[i]);
                let (b_mean, b_std, b_n) = (base.mean[i], base.std[i], base.n[i]);
                let placement = (n > 0 && b_n > 0).then(|| Placement::of(mean, b_mean, b_std));
                rows.push(BandCheck {
                    step,
                    label: g.label.clone(),
                    mean,
                    n,
                    difference: mean - b_mean,
                    standard_error: (var_of_mean(std, n) + var_of_mean(b_std, b_n)).sqrt(),
                    placement,
                });
            }
        }
        Ok(rows)
    }
}

/// The header of [`band_csv`].
pub const BAND_HEADER: &str = "env_steps,group,mean,n,difference,standard_error,placement";

/// [`Comparison::against`]'s rows as CSV (numbers in full; empty fields where undefined).
pub fn band_csv(rows: &[BandCheck]) -> String {
    let num = |x: f64| {
        if x.is_finite() {
            x.to_string()
        } else {
            String::new()
        }
    };
    let mut text = format!("{BAND_HEADER}\n");
    for r in rows {
        writeln!(
            text,
            "{},{},{},{},{},{},{}",
            r.step,
            r.label,
            num(r.mean),
            r.n,
            num(r.difference),
            num(r.standard_error),
            r.placement.map_or("", Placement::as_str)
        )
        .expect("writing to a String");
    }
    text
}

/// [`Comparison::against`]'s rows for a terminal: one line per group and step, then per
/// group how many of its steps lie within the band.
pub fn band_text(baseline: &str, rows: &[BandCheck]) -> String {
    let mut text = format!(
        "against {baseline}: mean minus {baseline}'s (± its standard error), and whether the \
         mean lies within {baseline}'s mean ± 1 std\n"
    );
    for r in rows {
        writeln!(
            text,
            "{:>10}  {:<12} {:>9.2} ({} runs)  {:>+8.2} ± {:<7.2}  {}",
            r.step,
            r.label,
            r.mean,
            r.n,
            r.difference,
            r.standard_error,
            r.placement.map_or("-", Placement::as_str)
        )
        .expect("writing to a String");
    }
    let mut labels: Vec<&str> = Vec::new();
    for r in rows {
        if !labels.contains(&r.label.as_str()) {
            labels.push(&r.label);
        }
    }
    for label in labels {
        let mine: Vec<&BandCheck> = rows.iter().filter(|r| r.label == label).collect();
        let within = mine
            .iter()
            .filter(|r| r.placement == Some(Placement::Within))
            .count();
        writeln!(
            text,
            "{label}: within the band at {within} of {} steps",
            mine.len()
        )
        .expect("writing to a String");
    }
    text
}

/// What [`compare_groups`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Compared {
    /// The table written to `compare.csv`.
    pub table: Comparison,
    /// With a baseline: the other groups against it, as written to `baseline.csv`.
    pub band: Option<Vec<BandCheck>>,
    /// The files written: the PNGs, then `compare.csv` (and `baseline.csv`).
    pub written: Vec<PathBuf>,
}

/// Reads every group's run directories (or kept copies) and writes into `out` (created if
/// needed):
/// `return.png` (each group's mean smoothed return ± one population standard deviation over
/// the env steps all its runs cover, one colour per group), `entropy.png`, `clipfrac.png`,
/// `approx_kl.png` and `losses.png` (the same for those `updates.csv` columns), and
/// `compare.csv` (the [`Comparison`] at every multiple of `every` env steps), and with a
/// `baseline` label `baseline.csv` (every other group against it, [`Comparison::against`]).
///
/// Refused before anything is written: no groups, a group without runs, an empty label or
/// one with a comma or quote, a label given twice, a baseline that is no group's label,
/// `every` = 0, an unreadable run, and runs that reach no common multiple of `every`.
pub fn compare_groups(
    groups: &[RunGroup],
    out: &Path,
    every: u64,
    baseline: Option<&str>,
    options: &PlotOptions,
) -> Result<Compared, PlotError> {
    check_groups(groups, every)?;
    if let Some(label) = baseline.filter(|b| groups.iter().all(|g| g.label != *b)) {
        return Err(PlotError::UnknownBaseline {
            label: label.to_string(),
        });
    }
    let Loaded {
        runs: loaded,
        basis,
        returns,
    } = load_groups(groups)?;
    let table = comparison_table(groups, &returns, every)?;
    std::fs::create_dir_all(out).map_err(|source| PlotError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let labels: Vec<&str> = groups.iter().map(|g| g.label.as_str()).collect();
    let figures = [
        (
            "return.png",
            return_figure(&labels, &loaded, &returns, basis, options),
        ),
        (
            "entropy.png",
            metric_figure(&labels, &loaded, "Policy entropy", "entropy", |u| u.entropy),
        ),
        (
            "clipfrac.png",
            metric_figure(&labels, &loaded, "Clip fraction", "clip fraction", |u| {
                u.clipfrac
            }),
        ),
        (
            "approx_kl.png",
            metric_figure(
                &labels,
                &loaded,
                "Approximate KL divergence",
                "approx KL",
                |u| u.approx_kl,
            ),
        ),
        ("losses.png", losses_figure(&labels, &loaded)),
    ];
    let mut written = Vec::with_capacity(figures.len() + 1);
    for (name, figure) in figures {
        let path = out.join(name);
        write_png(&figure, &path)?;
        written.push(path);
    }
    let csv = out.join("compare.csv");
    write_file(&csv, table.to_csv())?;
    written.push(csv);
    let band = baseline.map(|b| table.against(b)).transpose()?;
    if let Some(rows) = &band {
        let path = out.join("baseline.csv");
        write_file(&path, band_csv(rows))?;
        written.push(path);
    }
    Ok(Compared {
        table,
        band,
        written,
    })
}

/// Every run's smoothed return at the comparison table's steps, before the groups'
/// statistics are taken: what [`Comparison`] summarises, for analyses that need the runs
/// themselves (such as [`super::chance`]).
#[derive(Debug, Clone, PartialEq)]
pub struct RunTable {
    /// The table's steps ([`Comparison::steps`]).
    pub steps: Vec<u64>,
    /// `values[g][r][i]`: run `r` of group `g` at `steps[i]`, NaN where the run does not
    /// cover that step.
    pub values: Vec<Vec<Vec<f64>>>,
}

/// Reads every group's runs (or kept copies) and returns their smoothed returns at the
/// multiples of `every` that [`compare_groups`] tabulates; writes nothing. Refused as
/// [`compare_groups`] refuses: no groups, `every` = 0, a bad or duplicate label, a group
/// without runs, an unreadable run, and runs that reach no common multiple of `every`.
pub fn run_returns(groups: &[RunGroup], every: u64) -> Result<RunTable, PlotError> {
    check_groups(groups, every)?;
    run_table(&load_groups(groups)?.returns, every)
}

/// Refuses what no comparison can be made of: no groups, `every` = 0, an empty, duplicate or
/// unquotable label (a comma or quote would break the CSV columns), a group without runs.
fn check_groups(groups: &[RunGroup], every: u64) -> Result<(), PlotError> {
    if groups.is_empty() {
        return Err(PlotError::NoRuns);
    }
    if every == 0 {
        return Err(PlotError::ZeroEvery);
    }
    let mut seen = HashSet::new();
    for group in groups {
        if group.label.is_empty() || group.label.contains([',', '"']) {
            return Err(PlotError::BadLabel {
                label: group.label.clone(),
            });
        }
        if !seen.insert(group.label.as_str()) {
            return Err(PlotError::DuplicateLabel {
                label: group.label.clone(),
            });
        }
        if group.runs.is_empty() {
            return Err(PlotError::EmptyGroup {
                label: group.label.clone(),
            });
        }
    }
    Ok(())
}

/// Every group's runs as read (`runs[g][r]`: run r of group g), the return basis they share
/// and their smoothed returns on it (`returns[g][r]`).
struct Loaded {
    runs: Vec<Vec<Run>>,
    basis: ReturnBasis,
    returns: Vec<Vec<Series>>,
}

/// Reads every group's runs.
fn load_groups(groups: &[RunGroup]) -> Result<Loaded, PlotError> {
    let runs: Vec<Vec<Run>> = groups
        .iter()
        .map(|g| g.runs.iter().map(|r| load_run(r)).collect())
        .collect::<Result<_, _>>()?;
    let basis = ReturnBasis::of(runs.iter().flatten());
    let returns = runs
        .iter()
        .map(|group| group.iter().map(|r| return_series(r, basis)).collect())
        .collect();
    Ok(Loaded {
        runs,
        basis,
        returns,
    })
}

/// The runs' smoothed returns (`returns[g][r]`: run r of group g) at the multiples of
/// `every` from the first that every run reaches to the last that any run reaches.
fn run_table(returns: &[Vec<Series>], every: u64) -> Result<RunTable, PlotError> {
    // Every run has an episode, so every series has a point.
    let all = returns.iter().flatten().filter(|s| !s.is_empty());
    let (first, last) = all.fold((f64::MIN, f64::MIN), |(lo, hi), s| {
        (lo.max(s.x[0]), hi.max(s.x[s.x.len() - 1]))
    });
    let every_f = every as f64;
    let from = (first / every_f).ceil().max(0.0) as u64;
    let to = (last / every_f).floor().max(0.0) as u64;
    if from > to || first == f64::MIN {
        return Err(PlotError::NoCommonStep {
            every,
            first: first.max(0.0) as u64,
            last: last.max(0.0) as u64,
        });
    }
    let steps: Vec<u64> = (from..=to).map(|k| k * every).collect();
    let covered = |s: &Series, at: f64| {
        (!s.is_empty() && s.x[0] <= at && at <= s.x[s.x.len() - 1])
            .then(|| s.interpolate(at))
            .flatten()
            .unwrap_or(f64::NAN)
    };
    let values = returns
        .iter()
        .map(|runs| {
            runs.iter()
                .map(|s| steps.iter().map(|&step| covered(s, step as f64)).collect())
                .collect()
        })
        .collect();
    Ok(RunTable { steps, values })
}

/// The table of the groups' smoothed returns (`returns[g][r]`: run r of group g) at the
/// multiples of `every`.
fn comparison_table(
    groups: &[RunGroup],
    returns: &[Vec<Series>],
    every: u64,
) -> Result<Comparison, PlotError> {
    let RunTable { steps, values } = run_table(returns, every)?;
    let columns = groups
        .iter()
        .zip(&values)
        .map(|(group, runs)| {
            let mut column = GroupColumn {
                label: group.label.clone(),
                mean: Vec::with_capacity(steps.len()),
                std: Vec::with_capacity(steps.len()),
                n: Vec::with_capacity(steps.len()),
            };
            for i in 0..steps.len() {
                let ys: Vec<f64> = runs.iter().map(|r| r[i]).filter(|y| !y.is_nan()).collect();
                let (mean, std) = mean_std(&ys);
                column.mean.push(mean);
                column.std.push(std);
                column.n.push(ys.len());
            }
            column
        })
        .collect();
    Ok(Comparison {
        steps,
        groups: columns,
    })
}

/// Mean and population standard deviation (NaN, NaN for no values).
pub(super) fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// One group's mean line and ± std band per group, in the group's palette colour, and the
/// legend: one line per group, then the band's patch.
fn group_layers(labels: &[&str], series: &[Vec<Series>]) -> (Vec<Layer>, Vec<(String, Mark)>) {
    let mut layers = Vec::new();
    let mut legend = Vec::new();
    for (i, (label, runs)) in labels.iter().zip(series).enumerate() {
        let color = colour(i);
        let refs: Vec<&Series> = runs.iter().filter(|s| !s.is_empty()).collect();
        let runs_word = if refs.len() == 1 { "run" } else { "runs" };
        match band(&refs, BAND_POINTS) {
            Some(Band { x, mean, std }) => {
                layers.push(Layer::Band {
                    x: x.clone(),
                    lo: mean.iter().zip(&std).map(|(m, s)| m - s).collect(),
                    hi: mean.iter().zip(&std).map(|(m, s)| m + s).collect(),
                    color: alpha(color, 0.2),
                });
                layers.push(Layer::Line {
                    x,
                    y: mean,
                    color,
                    width: 2.5,
                });
                legend.push((
                    format!("{} ({} {runs_word})", legend_name(label), refs.len()),
                    Mark::Line { color, width: 2.5 },
                ));
            }
            _ => legend.push((
                format!("{}: no shared steps", legend_name(label)),
                Mark::Line {
                    color: alpha(color, 0.4),
                    width: 2.5,
                },
            )),
        }
    }
    legend.push((
        "+/- 1 std".to_string(),
        Mark::Patch(alpha(rgb([60, 60, 90]), 0.2)),
    ));
    (layers, legend)
}

fn subtitle(labels: &[&str], what: &str) -> String {
    format!(
        "{} groups: {what}, mean +/- std across each group's runs",
        labels.len()
    )
}

fn return_figure(
    labels: &[&str],
    runs: &[Vec<Run>],
    returns: &[Vec<Series>],
    basis: ReturnBasis,
    options: &PlotOptions,
) -> Figure {
    let (layers, legend) = group_layers(labels, returns);
    Figure {
        width: SIZE.0,
        height: SIZE.1,
        title: "Episodic return".to_string(),
        subtitle: subtitle(labels, &basis.describe()),
        x_label: "env steps".to_string(),
        panels: vec![Panel {
            y_label: "episodic return".to_string(),
            layers,
            hlines: solved_lines(runs.iter().flatten(), options.solved_line),
        }],
        legend,
    }
}

/// One series per run of each group of an `updates.csv` column against env steps.
fn update_series(runs: &[Vec<Run>], value: fn(&UpdateRow) -> f64) -> Vec<Vec<Series>> {
    runs.iter()
        .map(|group| super::update_series(group, value))
        .collect()
}

fn metric_figure(
    labels: &[&str],
    runs: &[Vec<Run>],
    title: &str,
    y_label: &str,
    value: fn(&UpdateRow) -> f64,
) -> Figure {
    let (layers, legend) = group_layers(labels, &update_series(runs, value));
    Figure {
        width: SIZE.0,
        height: SIZE.1,
        title: title.to_string(),
        subtitle: subtitle(labels, "one value per PPO update"),
        x_label: "env steps".to_string(),
        panels: vec![Panel {
            y_label: y_label.to_string(),
            layers,
            hlines: Vec::new(),
        }],
        legend,
    }
}

fn losses_figure(labels: &[&str], runs: &[Vec<Run>]) -> Figure {
    let (policy, legend) = group_layers(labels, &update_series(runs, |u| u.policy_loss));
    let (value, _) = group_layers(labels, &update_series(runs, |u| u.value_loss));
    super::losses_of(
        subtitle(labels, "one value per PPO update"),
        policy,
        value,
        legend,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_learner::runs::metrics::{EPISODES_HEADER, UPDATES_HEADER};

    /// A synthetic run directory: one episode every `spacing` env steps from `from` to `to`
    /// (inclusive), the k-th (from 0) with return `ret(k)`, and one PPO update per episode.
    fn write_run(dir: &Path, from: u64, to: u64, spacing: u64, ret: impl Fn(u64) -> f64) {
        std::fs::create_dir_all(dir).expect("dir");
        let mut u = format!("{UPDATES_HEADER}\n");
        let mut e = format!("{EPISODES_HEADER}\n");
        for (k, steps) in (from..=to).step_by(spacing as usize).enumerate() {
            let k = k as u64;
            let v = k + 1;
            writeln!(
                u,
                "{v},{steps},{v},1000,-0.01,{},{},0.01,0.1,0.5,0.0003,0.2,1,{v},,",
                50.0 - k as f64,
                5.0 - 0.01 * k as f64
            )
            .expect("fmt");
            writeln!(e, "{steps},{v},0,{k},{},100,fell", ret(k)).expect("fmt");
        }
        std::fs::write(dir.join("updates.csv"), u).expect("write");
        std::fs::write(dir.join("episodes.csv"), e).expect("write");
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("stride-compare-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        dir
    }

    fn group(label: &str, runs: &[&PathBuf]) -> RunGroup {
        RunGroup {
            label: label.to_string(),
            runs: runs.iter().map(|r| r.to_path_buf()).collect(),
        }
    }

    /// Group a: two runs of constant return 10 (1000..=5000 steps) and 20 (1000..=4000);
    /// group b: three of -30 (1500..=6000), -50 and -10 (1000..=6000).
    fn two_groups(root: &Path) -> Vec<RunGroup> {
        let dirs: Vec<PathBuf> = ["a1", "a2", "b1", "b2", "b3"]
            .iter()
            .map(|n| root.join(n))
            .collect();
        write_run(&dirs[0], 1000, 5000, 500, |_| 10.0);
        write_run(&dirs[1], 1000, 4000, 500, |_| 20.0);
        write_run(&dirs[2], 1500, 6000, 500, |_| -30.0);
        write_run(&dirs[3], 1000, 6000, 250, |_| -50.0);
        write_run(&dirs[4], 1000, 6000, 500, |_| -10.0);
        std::fs::write(
            dirs[0].join("config.toml"),
            "env_id = \"BipedalWalker-v3\"\n",
        )
        .expect("config");
        vec![
            group("a", &[&dirs[0], &dirs[1]]),
            group("b", &[&dirs[2], &dirs[3], &dirs[4]]),
        ]
    }

    fn close(got: f64, want: f64) -> bool {
        (got - want).abs() < 1e-9
    }

    #[test]
    fn the_table_holds_each_groups_mean_population_std_and_count() {
        let root = temp_dir("table");
        let groups = two_groups(&root);
        let out = root.join("out");
        let compared =
            compare_groups(&groups, &out, 1000, None, &PlotOptions::default()).expect("compares");
        // The latest first episode is b1's at 1500, the latest last one 6000.
        let csv = std::fs::read_to_string(out.join("compare.csv")).expect("compare.csv");
        assert_eq!(csv, compared.table.to_csv());
        let mut lines = csv.lines();
        assert_eq!(
            lines.next(),
            Some("env_steps,a_mean,a_std,a_n,b_mean,b_std,b_n")
        );
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        let steps: Vec<&str> = rows.iter().map(|r| r[0]).collect();
        assert_eq!(steps, ["2000", "3000", "4000", "5000", "6000"]);
        let b_std = b_std();
        let num = |s: &str| s.parse::<f64>().expect("number");
        for row in &rows {
            let step: u64 = row[0].parse().expect("steps");
            let (a_mean, a_std, a_n) = match step {
                ..=4000 => (Some(15.0), Some(5.0), "2"),
                5000 => (Some(10.0), Some(0.0), "1"),
                _ => (None, None, "0"),
            };
            match (a_mean, a_std) {
                (Some(m), Some(s)) => {
                    assert!(close(num(row[1]), m) && close(num(row[2]), s), "{row:?}");
                }
                _ => assert_eq!((row[1], row[2]), ("", ""), "{row:?}"),
            }
            assert_eq!(row[3], a_n, "{row:?}");
            assert!(close(num(row[4]), -30.0), "{row:?}");
            assert!(close(num(row[5]), b_std), "{row:?}");
            assert_eq!(row[6], "3", "{row:?}");
        }
        // The printed table has the same columns.
        let text = compared.table.to_text();
        let header: Vec<&str> = text
            .lines()
            .next()
            .expect("header")
            .split_whitespace()
            .collect();
        assert_eq!(header, compared.table.header());
        assert!(text.contains("-30.00") && text.contains("16.33"), "{text}");
        // The PNGs and the table are written.
        let names: Vec<String> = compared
            .written
            .iter()
            .map(|p| p.file_name().expect("name").to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "return.png",
                "entropy.png",
                "clipfrac.png",
                "approx_kl.png",
                "losses.png",
                "compare.csv"
            ]
        );
        let png = tiny_skia::Pixmap::load_png(out.join("return.png")).expect("decodes");
        assert_eq!((png.width(), png.height()), SIZE);
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn a_baseline_places_each_group_against_its_band_with_the_error_of_the_difference() {
        let root = temp_dir("baseline");
        let mut groups = two_groups(&root);
        let c = root.join("c1");
        write_run(&c, 1000, 6000, 500, |_| -25.0);
        groups.push(group("c", &[&c]));
        let out = root.join("out");
        let compared = compare_groups(&groups, &out, 1000, Some("b"), &PlotOptions::default())
            .expect("compares");
        let rows = compared.band.expect("a baseline gives rows");
        // Steps 2000..=6000, groups a and c (not the baseline b itself).
        assert_eq!(rows.len(), 10);
        assert!(rows.iter().all(|r| r.label != "b"));
        let b_std = b_std();
        for r in &rows {
            match (r.label.as_str(), r.step) {
                // a: 15 ± 5 over two runs; b: -30 ± 16.33 over three.
                ("a", ..=4000) => {
                    assert_eq!(r.placement, Some(Placement::Above), "{r:?}");
                    assert!(close(r.difference, 45.0), "{r:?}");
                    let se = (25.0 / 1.0 + b_std * b_std / 2.0).sqrt();
                    assert!(close(r.standard_error, se), "{r:?}");
                }
                // One run of a left: no sample variance, so no standard error.
                ("a", 5000) => {
                    assert_eq!((r.placement, r.n), (Some(Placement::Above), 1), "{r:?}");
                    assert!(r.standard_error.is_nan(), "{r:?}");
                }
                ("a", _) => assert_eq!((r.placement, r.n), (None, 0), "{r:?}"),
                // c at -25 lies inside -30 ± 16.33.
                ("c", _) => {
                    assert_eq!(r.placement, Some(Placement::Within), "{r:?}");
                    assert!(close(r.difference, 5.0), "{r:?}");
                }
                _ => panic!("unexpected row {r:?}"),
            }
        }
        // Against c (one run, std 0), b's -30 lies below the band of width 0.
        let against_c = compared.table.against("c").expect("c is a group");
        assert!(
            against_c
                .iter()
                .filter(|r| r.label == "b")
                .all(|r| r.placement == Some(Placement::Below))
        );
        let csv = std::fs::read_to_string(out.join("baseline.csv")).expect("baseline.csv");
        assert_eq!(csv, band_csv(&rows));
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some(BAND_HEADER));
        assert_eq!(
            lines.next(),
            Some(format!("2000,a,15,2,45,{},above", rows[0].standard_error).as_str())
        );
        assert!(csv.contains("\n6000,a,,0,,,\n"), "{csv}");
        assert_eq!(compared.written.last(), Some(&out.join("baseline.csv")));
        let text = band_text("b", &rows);
        assert!(
            text.contains("a: within the band at 0 of 5 steps"),
            "{text}"
        );
        assert!(
            text.contains("c: within the band at 5 of 5 steps"),
            "{text}"
        );
        // A baseline that is no group's label is refused before anything is written.
        let elsewhere = root.join("out2");
        let err = compare_groups(
            &groups,
            &elsewhere,
            1000,
            Some("d"),
            &PlotOptions::default(),
        )
        .expect_err("refused");
        assert!(matches!(err, PlotError::UnknownBaseline { .. }), "{err}");
        assert!(err.to_string().contains("\"d\""), "{err}");
        assert!(!elsewhere.exists());
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn the_table_tabulates_the_smoothed_return_not_the_raw_one() {
        let root = temp_dir("smooth");
        let run = root.join("zigzag");
        // Returns 100, 0, 100, 0, ... every 100 steps: the moving average after an even
        // number of episodes is 50; the raw return at a multiple of 1000 is 0.
        write_run(
            &run,
            100,
            10_000,
            100,
            |k| if k % 2 == 0 { 100.0 } else { 0.0 },
        );
        let compared = compare_groups(
            &[group("z", &[&run])],
            &root.join("out"),
            1000,
            None,
            &PlotOptions::default(),
        )
        .expect("compares");
        let table = &compared.table;
        assert_eq!(table.steps, (1..=10).map(|k| k * 1000).collect::<Vec<_>>());
        let z = &table.groups[0];
        assert!(z.mean.iter().all(|&m| close(m, 50.0)), "{:?}", z.mean);
        assert!(z.std.iter().all(|&s| s == 0.0) && z.n.iter().all(|&n| n == 1));
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn the_return_plot_draws_one_band_and_mean_per_group_in_its_colour() {
        let root = temp_dir("figure");
        let groups = two_groups(&root);
        let runs: Vec<Vec<Run>> = groups
            .iter()
            .map(|g| g.runs.iter().map(|r| load_run(r).expect("run")).collect())
            .collect();
        let returns: Vec<Vec<Series>> = runs
            .iter()
            .map(|g| {
                g.iter()
                    .map(|r| return_series(r, ReturnBasis::Episodes))
                    .collect()
            })
            .collect();
        let options = PlotOptions::default();
        let figure = return_figure(
            &["a", "b"],
            &runs,
            &returns,
            ReturnBasis::Episodes,
            &options,
        );
        let layers = &figure.panels[0].layers;
        assert_eq!(layers.len(), 4);
        let expect = [
            (0, 15.0, 5.0, 1000.0, 4000.0),
            (1, -30.0, b_std(), 1500.0, 6000.0),
        ];
        for (layer_pair, (i, mean, std, lo_x, hi_x)) in layers.chunks(2).zip(expect) {
            let Layer::Band { x, lo, hi, .. } = &layer_pair[0] else {
                panic!("band first");
            };
            assert!(close(x[0], lo_x) && close(x[x.len() - 1], hi_x), "{i}");
            assert!(lo.iter().all(|&v| close(v, mean - std)), "{i}: {lo:?}");
            assert!(hi.iter().all(|&v| close(v, mean + std)), "{i}: {hi:?}");
            let Layer::Line { y, color, .. } = &layer_pair[1] else {
                panic!("line second");
            };
            assert!(y.iter().all(|&v| close(v, mean)), "{i}: {y:?}");
            assert_eq!(*color, colour(i));
        }
        let labels: Vec<&str> = figure.legend.iter().map(|(l, _)| l.as_str()).collect();
        assert_eq!(labels, ["a (2 runs)", "b (3 runs)", "+/- 1 std"]);
        let lines: Vec<&str> = figure.panels[0]
            .hlines
            .iter()
            .map(|h| h.label.as_str())
            .collect();
        assert_eq!(lines, ["solved 300"]);
        std::fs::remove_dir_all(&root).ok();
    }

    /// Group b's population standard deviation: deviations 0, 20 and 20 over 3 runs (the
    /// sample one would be 20).
    fn b_std() -> f64 {
        (800.0f64 / 3.0).sqrt()
    }

    #[test]
    fn bad_groups_are_refused_before_anything_is_written() {
        let root = temp_dir("refusals");
        let groups = two_groups(&root);
        let out = root.join("out");
        let refused = |groups: &[RunGroup], every: u64| {
            compare_groups(groups, &out, every, None, &PlotOptions::default()).expect_err("refused")
        };
        assert!(matches!(refused(&[], 1000), PlotError::NoRuns));
        let err = refused(&groups, 0);
        assert!(matches!(err, PlotError::ZeroEvery), "{err}");
        let mut empty = groups.clone();
        empty[1].runs.clear();
        let err = refused(&empty, 1000);
        assert!(
            matches!(&err, PlotError::EmptyGroup { label } if label == "b"),
            "{err}"
        );
        let mut twice = groups.clone();
        twice[1].label = "a".to_string();
        let err = refused(&twice, 1000);
        assert!(
            matches!(&err, PlotError::DuplicateLabel { label } if label == "a"),
            "{err}"
        );
        for label in ["", "x,y", "say\"hi"] {
            let mut bad = groups.clone();
            bad[0].label = label.to_string();
            let err = refused(&bad, 1000);
            assert!(matches!(err, PlotError::BadLabel { .. }), "{err}");
        }
        let mut missing = groups.clone();
        missing[0].runs.push(root.join("nope"));
        let err = refused(&missing, 1000);
        assert!(matches!(err, PlotError::Missing { .. }), "{err}");
        assert!(err.to_string().contains("nope"), "{err}");
        let quiet = root.join("quiet");
        write_run(&quiet, 1000, 2000, 500, |_| 0.0);
        std::fs::write(quiet.join("episodes.csv"), format!("{EPISODES_HEADER}\n")).expect("write");
        let mut no_episodes = groups.clone();
        no_episodes[1].runs.push(quiet);
        let err = refused(&no_episodes, 1000);
        assert!(
            matches!(err, PlotError::NoData { .. }) && err.to_string().contains("episodes.csv"),
            "{err}"
        );
        // 1500..=6000 holds no multiple of 10,000.
        let err = refused(&groups, 10_000);
        assert!(matches!(err, PlotError::NoCommonStep { .. }), "{err}");
        assert!(err.to_string().contains("--every"), "{err}");
        assert!(!out.exists(), "nothing is written when a group is refused");
        std::fs::remove_dir_all(&root).ok();
    }
}
