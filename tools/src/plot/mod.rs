//! Learning-curve plots of run directories as PNG files, drawn with tiny-skia and
//! stride-common's bitmap text (no plotting crate, no system fonts).
//!
//! A run directory holds `updates.csv` (one row per PPO update) and `episodes.csv` (one row
//! per finished training episode); [`series`] reads them. [`plot_runs`] writes `return.png`
//! (episode returns and their 50-episode moving average, with a "solved" line at the env's
//! threshold from the run's `config.toml`, 300 for the walker and 200 for the lander, and at
//! [`PlotOptions::solved_line`] if given),
//! `entropy.png`, `clipfrac.png`, `approx_kl.png` and `losses.png` (policy and value loss in
//! two panels), all against env steps. With several runs each run is a faint line and the
//! mean ± one standard deviation across runs is drawn over the env steps that all runs cover.
//! [`compare_groups`] draws several groups of runs (e.g. configurations × seeds) as one mean
//! ± std band per group and tabulates them at checkpoint steps (`compare.csv`).
//!
//! **Kept copies.** A kept copy of a run (`crate::results::keep`: `updates.csv` with every
//! Nth row, `episodes-summary.csv` instead of `episodes.csv`) has no episode rows, so no
//! 50-episode moving average can be computed from it. Its return curve is the learner's own
//! `mean_return` column of `updates.csv`: the mean return of the last 100 episodes
//! (`EPISODE_WINDOW`) at each kept update. Whenever one run of a plot or comparison is a
//! kept copy, every run's return curve (and `compare.csv`) is that column, so that the curves
//! drawn together are the same statistic, and the subtitle says so; a run *covers* the steps
//! from its first update with a mean return to its last update then. The other plots are of
//! `updates.csv` columns either way (every Nth update for a kept copy).

pub mod chance;
pub mod chart;
mod compare;
pub mod series;

pub use compare::{
    BAND_HEADER, BandCheck, Compared, Comparison, DEFAULT_EVERY, GroupColumn, Placement, RunGroup,
    RunTable, band_csv, band_text, compare_groups, run_returns,
};

use std::error::Error as StdError;
use std::path::{Path, PathBuf};

use chart::{Figure, HLine, Layer, Mark, Panel, Rgb, alpha, rgb};
use series::{Band, EpisodeRow, Series, UpdateRow, band, moving_average};
use tiny_skia::Color;

use stride_common::config::TrainConfig;
use stride_learner::training_state::EPISODE_WINDOW;

/// Episodes in the moving average of the return plot.
pub const RETURN_WINDOW: usize = 50;
/// Grid points of the mean ± std band across runs.
const BAND_POINTS: usize = 200;
/// Image size of the single-panel plots.
const SIZE: (u32, u32) = (800, 500);
/// Image size of the two-panel loss plot.
const LOSSES_SIZE: (u32, u32) = (800, 600);

/// Errors from reading run directories and writing plots.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No run directory was given.
    #[error("no run directories to plot")]
    NoRuns,
    /// A run directory lacks one of its CSV files.
    #[error(
        "{path} not found: a run directory holds updates.csv and episodes.csv (a kept copy \
         updates.csv and episodes-summary.csv)"
    )]
    Missing {
        /// The file looked for.
        path: PathBuf,
    },
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
    /// A CSV line that does not parse.
    #[error("{path}:{line}: {what}")]
    BadLine {
        /// The CSV file.
        path: PathBuf,
        /// Line number, from 1 (the header).
        line: usize,
        /// What is wrong with it.
        what: String,
    },
    /// A CSV file with a header but no rows.
    #[error("{path} has no rows: {what}")]
    NoData {
        /// The CSV file.
        path: PathBuf,
        /// Which data is missing.
        what: &'static str,
    },
    /// A comparison group without run directories.
    #[error("group {label:?} has no run directories")]
    EmptyGroup {
        /// The group's label.
        label: String,
    },
    /// Two comparison groups with the same label.
    #[error("group label {label:?} is given twice: labels name the groups' columns")]
    DuplicateLabel {
        /// The repeated label.
        label: String,
    },
    /// A comparison group label that cannot name CSV columns.
    #[error("group label {label:?} is empty or holds a comma or quote")]
    BadLabel {
        /// The label.
        label: String,
    },
    /// A baseline label that names none of the compared groups.
    #[error("the baseline {label:?} is not one of the groups' labels")]
    UnknownBaseline {
        /// The label given.
        label: String,
    },
    /// A comparison table spacing of 0 env steps.
    #[error("the comparison table's step spacing must be at least 1 env step")]
    ZeroEvery,
    /// No multiple of the table spacing lies between the latest first episode and the latest
    /// last episode of the compared runs.
    #[error(
        "no multiple of {every} env steps lies between {first} (every run has an episode by \
         then) and {last} (the longest run's last episode): give a smaller --every"
    )]
    NoCommonStep {
        /// The table spacing.
        every: u64,
        /// Env steps of the latest first episode among the runs.
        first: u64,
        /// Env steps of the latest last episode among the runs.
        last: u64,
    },
    /// An image could not be drawn or encoded.
    #[error("drawing {path}: {source}")]
    Draw {
        /// The PNG being written.
        path: PathBuf,
        /// The cause.
        #[source]
        source: Box<dyn StdError + Send + Sync>,
    },
}

/// Options of the plots beyond the runs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlotOptions {
    /// A "solved" line to draw on the return plot besides those of the runs' envs (for runs
    /// without a readable `config.toml`, or another threshold).
    pub solved_line: Option<f64>,
}

/// One run directory's data.
struct Run {
    name: String,
    updates: Vec<UpdateRow>,
    /// Its training episodes; `None` for a kept copy, which has only their summary.
    episodes: Option<Vec<EpisodeRow>>,
    /// The env's solved threshold, from the run's `config.toml` (none if it is unreadable).
    solved: Option<f64>,
}

/// What a return curve is computed from (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ReturnBasis {
    /// The [`RETURN_WINDOW`]-episode moving average of `episodes.csv`.
    Episodes,
    /// `updates.csv`'s `mean_return`: the mean of the last 100 episodes at each update.
    Updates,
}

impl ReturnBasis {
    /// The basis for runs plotted together: episodes unless one of them is a kept copy.
    fn of<'a>(runs: impl IntoIterator<Item = &'a Run>) -> Self {
        if runs.into_iter().all(|r| r.episodes.is_some()) {
            Self::Episodes
        } else {
            Self::Updates
        }
    }

    /// The subtitle's words for the curve.
    fn describe(self) -> String {
        match self {
            Self::Episodes => format!("{RETURN_WINDOW}-episode moving average"),
            Self::Updates => {
                format!("mean of the last {EPISODE_WINDOW} episodes per update (updates.csv)")
            }
        }
    }
}

fn load_run(dir: &Path) -> Result<Run, PlotError> {
    let updates_path = dir.join("updates.csv");
    let episodes_path = dir.join("episodes.csv");
    let summary_path = dir.join(crate::results::keep::EPISODES_SUMMARY);
    let updates = series::read_updates(&updates_path)?;
    if updates.is_empty() {
        return Err(PlotError::NoData {
            path: updates_path,
            what: "the run has not finished a PPO update yet",
        });
    }
    let episodes = if !episodes_path.exists() && summary_path.is_file() {
        // A kept copy: its return curve is updates.csv's mean return.
        if !updates.iter().any(|u| u.mean_return.is_finite()) {
            return Err(PlotError::NoData {
                path: updates_path,
                what: "no kept update records a mean return (no episode had ended)",
            });
        }
        None
    } else {
        let episodes = series::read_episodes(&episodes_path)?;
        if episodes.is_empty() {
            return Err(PlotError::NoData {
                path: episodes_path,
                what: "no training episode has ended yet",
            });
        }
        Some(episodes)
    };
    let name = dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| dir.display().to_string());
    let solved = std::fs::read_to_string(dir.join("config.toml"))
        .ok()
        .and_then(|text| TrainConfig::from_toml_str(&text).ok())
        .map(|cfg| f64::from(cfg.env_id.reward_threshold()));
    Ok(Run {
        name,
        updates,
        episodes,
        solved,
    })
}

/// Reads every run directory (or kept copy) in `runs` and writes the learning-curve PNGs
/// into `out` (created if needed), returning their paths: `return.png`, `entropy.png`,
/// `clipfrac.png`, `approx_kl.png` and `losses.png`.
pub fn plot_runs(
    runs: &[PathBuf],
    out: &Path,
    options: &PlotOptions,
) -> Result<Vec<PathBuf>, PlotError> {
    if runs.is_empty() {
        return Err(PlotError::NoRuns);
    }
    let runs: Vec<Run> = runs.iter().map(|r| load_run(r)).collect::<Result<_, _>>()?;
    std::fs::create_dir_all(out).map_err(|source| PlotError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let figures = [
        ("return.png", return_figure(&runs, options)),
        (
            "entropy.png",
            metric_figure(&runs, "Policy entropy", "entropy", |u| u.entropy),
        ),
        (
            "clipfrac.png",
            metric_figure(&runs, "Clip fraction", "clip fraction", |u| u.clipfrac),
        ),
        (
            "approx_kl.png",
            metric_figure(&runs, "Approximate KL divergence", "approx KL", |u| {
                u.approx_kl
            }),
        ),
        ("losses.png", losses_figure(&runs)),
    ];
    let mut written = Vec::with_capacity(figures.len());
    for (name, figure) in figures {
        let path = out.join(name);
        write_png(&figure, &path)?;
        written.push(path);
    }
    Ok(written)
}

fn write_png(figure: &Figure, path: &Path) -> Result<(), PlotError> {
    let draw = |source: Box<dyn StdError + Send + Sync>| PlotError::Draw {
        path: path.to_path_buf(),
        source,
    };
    let pixmap = chart::render(figure).ok_or_else(|| draw("the image is too small".into()))?;
    let png = pixmap.encode_png().map_err(|e| draw(Box::new(e)))?;
    write_file(path, png)
}

/// Writes `contents` to `path`, an error naming the file.
fn write_file(path: &Path, contents: impl AsRef<[u8]>) -> Result<(), PlotError> {
    std::fs::write(path, contents).map_err(|source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Colours of the runs (matplotlib's tab10).
const PALETTE: [Rgb; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];
const MEAN: Rgb = [25, 25, 25];
const SOLVED: Rgb = [200, 30, 30];

fn colour(i: usize) -> Color {
    rgb(PALETTE[i % PALETTE.len()])
}

/// The subtitle naming what is drawn.
fn subtitle(runs: &[Run], what: &str) -> String {
    match runs {
        [run] => format!("run {} ({what})", run.name),
        _ => format!("{} runs: {what}, mean +/- std across runs", runs.len()),
    }
}

/// Layers and legend entries for one series per run: a bold line for a single run; faint
/// per-run lines, the mean and the ± std band for several.
fn run_layers(runs: &[Run], series: &[Series], single: Color) -> (Vec<Layer>, Vec<(String, Mark)>) {
    let mut layers = Vec::new();
    let mut legend = Vec::new();
    if let ([run], [s]) = (runs, series) {
        layers.push(Layer::Line {
            x: s.x.clone(),
            y: s.y.clone(),
            color: single,
            width: 2.0,
        });
        legend.push((
            run.name.clone(),
            Mark::Line {
                color: single,
                width: 2.0,
            },
        ));
        return (layers, legend);
    }
    for (i, (run, s)) in runs.iter().zip(series).enumerate() {
        let color = alpha(colour(i), 0.55);
        layers.push(Layer::Line {
            x: s.x.clone(),
            y: s.y.clone(),
            color,
            width: 1.2,
        });
        legend.push((legend_name(&run.name), Mark::Line { color, width: 1.5 }));
    }
    let refs: Vec<&Series> = series.iter().filter(|s| !s.is_empty()).collect();
    if let Some(Band { x, mean, std }) = band(&refs, BAND_POINTS) {
        let band_colour = alpha(rgb([60, 60, 90]), 0.2);
        layers.push(Layer::Band {
            x: x.clone(),
            lo: mean.iter().zip(&std).map(|(m, s)| m - s).collect(),
            hi: mean.iter().zip(&std).map(|(m, s)| m + s).collect(),
            color: band_colour,
        });
        layers.push(Layer::Line {
            x,
            y: mean,
            color: rgb(MEAN),
            width: 2.5,
        });
        legend.push((
            format!("mean of {} runs", refs.len()),
            Mark::Line {
                color: rgb(MEAN),
                width: 2.5,
            },
        ));
        legend.push(("+/- 1 std".to_string(), Mark::Patch(band_colour)));
    }
    (layers, legend)
}

/// Run names in the legend are cut to 24 characters.
fn legend_name(name: &str) -> String {
    if name.chars().count() <= 24 {
        name.to_string()
    } else {
        let head: String = name.chars().take(22).collect();
        format!("{head}..")
    }
}

/// A run's return curve on `basis`: the [`RETURN_WINDOW`]-episode moving average of its
/// episode returns against the env steps at which the episodes ended, or `updates.csv`'s
/// mean return against the updates' env steps (also for a run that has episodes, when it is
/// drawn beside a kept copy).
fn return_series(run: &Run, basis: ReturnBasis) -> Series {
    match (&run.episodes, basis) {
        (Some(episodes), ReturnBasis::Episodes) => {
            let returns: Vec<f64> = episodes.iter().map(|e| e.ret).collect();
            let ma = moving_average(&returns, RETURN_WINDOW);
            Series::from_points(
                episodes
                    .iter()
                    .zip(ma)
                    .map(|(e, m)| (e.env_steps as f64, m)),
            )
        }
        _ => Series::from_points(
            run.updates
                .iter()
                .map(|u| (u.env_steps as f64, u.mean_return)),
        ),
    }
}

fn return_figure(runs: &[Run], options: &PlotOptions) -> Figure {
    let basis = ReturnBasis::of(runs);
    let averaged: Vec<Series> = runs.iter().map(|r| return_series(r, basis)).collect();
    let lone_episodes = match runs {
        [run] => run.episodes.as_ref(),
        _ => None,
    };
    let (layers, legend) = if let Some(episodes) = lone_episodes {
        let raw = Series::from_points(episodes.iter().map(|e| (e.env_steps as f64, e.ret)));
        let dot = alpha(colour(0), 0.3);
        let bold = rgb([15, 60, 130]);
        let layers = vec![
            Layer::Points {
                x: raw.x,
                y: raw.y,
                color: dot,
                radius: 1.6,
            },
            Layer::Line {
                x: averaged[0].x.clone(),
                y: averaged[0].y.clone(),
                color: bold,
                width: 2.5,
            },
        ];
        let legend = vec![
            (
                "episode return".to_string(),
                Mark::Point(alpha(colour(0), 0.6)),
            ),
            (
                format!("mean of last {RETURN_WINDOW}"),
                Mark::Line {
                    color: bold,
                    width: 2.5,
                },
            ),
        ];
        (layers, legend)
    } else {
        run_layers(runs, &averaged, colour(0))
    };
    Figure {
        width: SIZE.0,
        height: SIZE.1,
        title: "Episodic return".to_string(),
        subtitle: subtitle(runs, &basis.describe()),
        x_label: "env steps".to_string(),
        panels: vec![Panel {
            y_label: "episodic return".to_string(),
            layers,
            hlines: solved_lines(runs, options.solved_line),
        }],
        legend,
    }
}

/// A "solved" line at each distinct threshold of the runs' envs and at `extra`.
fn solved_lines<'a>(runs: impl IntoIterator<Item = &'a Run>, extra: Option<f64>) -> Vec<HLine> {
    let mut thresholds: Vec<f64> = runs
        .into_iter()
        .filter_map(|r| r.solved)
        .chain(extra.filter(|y| y.is_finite()))
        .collect();
    thresholds.sort_by(f64::total_cmp);
    thresholds.dedup();
    thresholds
        .into_iter()
        .map(|y| HLine {
            y,
            color: rgb(SOLVED),
            label: format!("solved {y}"),
        })
        .collect()
}

/// One series per run of an `updates.csv` column against env steps.
fn update_series(runs: &[Run], value: fn(&UpdateRow) -> f64) -> Vec<Series> {
    runs.iter()
        .map(|run| Series::from_points(run.updates.iter().map(|u| (u.env_steps as f64, value(u)))))
        .collect()
}

fn metric_figure(runs: &[Run], title: &str, y_label: &str, value: fn(&UpdateRow) -> f64) -> Figure {
    let (layers, legend) = run_layers(runs, &update_series(runs, value), colour(0));
    Figure {
        width: SIZE.0,
        height: SIZE.1,
        title: title.to_string(),
        subtitle: subtitle(runs, "one value per PPO update"),
        x_label: "env steps".to_string(),
        panels: vec![Panel {
            y_label: y_label.to_string(),
            layers,
            hlines: Vec::new(),
        }],
        legend,
    }
}

fn losses_figure(runs: &[Run]) -> Figure {
    let (policy, legend) = run_layers(runs, &update_series(runs, |u| u.policy_loss), colour(0));
    let (value, _) = run_layers(runs, &update_series(runs, |u| u.value_loss), colour(0));
    losses_of(
        subtitle(runs, "one value per PPO update"),
        policy,
        value,
        legend,
    )
}

/// The losses figure: a policy-loss panel and a value-loss panel over env steps.
fn losses_of(
    subtitle: String,
    policy: Vec<Layer>,
    value: Vec<Layer>,
    legend: Vec<(String, Mark)>,
) -> Figure {
    Figure {
        width: LOSSES_SIZE.0,
        height: LOSSES_SIZE.1,
        title: "Losses".to_string(),
        subtitle,
        x_label: "env steps".to_string(),
        panels: vec![
            Panel {
                y_label: "policy loss".to_string(),
                layers: policy,
                hlines: Vec::new(),
            },
            Panel {
                y_label: "value loss".to_string(),
                layers: value,
                hlines: Vec::new(),
            },
        ],
        legend,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fmt::Write as _;

    use stride_learner::runs::metrics::{EPISODES_HEADER, UPDATES_HEADER};

    /// A fake run: `updates` PPO updates of 4096 steps and 3 episodes per update whose
    /// returns climb from −100 towards 300; `shift` makes runs differ.
    fn fake_run(dir: &Path, updates: u64, shift: f64) {
        std::fs::create_dir_all(dir).expect("dir");
        let mut u = format!("{UPDATES_HEADER}\n");
        let mut e = format!("{EPISODES_HEADER}\n");
        for v in 1..=updates {
            let steps = v * 4096;
            let t = v as f64 / updates as f64;
            let mean = if v == 1 {
                String::new()
            } else {
                format!("{}", -100.0 + 300.0 * t)
            };
            let kl = if v == 3 {
                "NaN".to_string()
            } else {
                format!("{}", 0.01 * (1.0 + shift) * (1.0 - t))
            };
            writeln!(
                u,
                "{v},{steps},{},{},{},{},{},{kl},{},0.5,0.0003,0.2,0.9,{},{mean},{}",
                v as f64 * 0.3,
                13000.0,
                -0.01 + 0.005 * shift * t,
                100.0 * (1.0 - t) + shift,
                5.7 - 2.0 * t - shift,
                0.2 * (1.0 - t),
                v * 3,
                500.0 * t,
            )
            .expect("fmt");
            for k in 0..3u64 {
                let ret = -100.0 + 400.0 * t * t + shift * 20.0 + (k as f64 - 1.0) * 15.0;
                let outcome = ["fell", "time_limit", "finished"][k as usize];
                writeln!(
                    e,
                    "{steps},{v},{k},{},{ret},{},{outcome}",
                    v * 3 + k,
                    100 + v
                )
                .expect("fmt");
            }
        }
        std::fs::write(dir.join("updates.csv"), u).expect("write");
        std::fs::write(dir.join("episodes.csv"), e).expect("write");
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stride-plot-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        dir
    }

    /// Decodes a PNG and checks its size and that it has real content: many non-white pixels
    /// in several colours.
    fn check_png(path: &Path, size: (u32, u32)) {
        let pixmap = tiny_skia::Pixmap::load_png(path).expect("decodes");
        assert_eq!(
            (pixmap.width(), pixmap.height()),
            size,
            "{}",
            path.display()
        );
        let inked = pixmap
            .pixels()
            .iter()
            .filter(|p| (p.red(), p.green(), p.blue()) != (255, 255, 255))
            .count();
        assert!(
            inked > 3000,
            "{}: only {inked} non-white pixels",
            path.display()
        );
        let mut colours: Vec<[u8; 3]> = pixmap
            .pixels()
            .iter()
            .map(|p| [p.red(), p.green(), p.blue()])
            .collect();
        colours.sort_unstable();
        colours.dedup();
        assert!(
            colours.len() > 20,
            "{}: {} colours",
            path.display(),
            colours.len()
        );
    }

    #[test]
    fn one_and_two_runs_give_five_decodable_pngs() {
        let root = temp_dir("e2e");
        let (a, b) = (root.join("seed1"), root.join("seed2"));
        fake_run(&a, 40, 0.0);
        fake_run(&b, 30, 0.5);
        for (runs, out) in [
            (vec![a.clone()], root.join("one")),
            (vec![a, b], root.join("two")),
        ] {
            let written = plot_runs(&runs, &out, &PlotOptions::default()).expect("plots");
            let names: Vec<String> = written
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
                    "losses.png"
                ]
            );
            for path in &written {
                assert!(path.starts_with(&out));
                let size = if path.ends_with("losses.png") {
                    LOSSES_SIZE
                } else {
                    SIZE
                };
                check_png(path, size);
            }
        }
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn the_two_run_return_plot_shows_the_band() {
        let root = temp_dir("band");
        let (a, b) = (root.join("a"), root.join("b"));
        fake_run(&a, 20, 0.0);
        fake_run(&b, 20, 3.0);
        std::fs::write(a.join("config.toml"), "env_id = \"BipedalWalker-v3\"\n").expect("config");
        let runs = [load_run(&a).expect("a"), load_run(&b).expect("b")];
        let figure = return_figure(&runs, &PlotOptions::default());
        let layers = &figure.panels[0].layers;
        assert!(layers.iter().any(|l| matches!(l, Layer::Band { .. })));
        // Two faint run lines, the band and the mean line.
        assert_eq!(layers.len(), 4);
        let labels: Vec<&str> = figure.legend.iter().map(|(l, _)| l.as_str()).collect();
        assert_eq!(labels, ["a", "b", "mean of 2 runs", "+/- 1 std"]);
        // Run b has no config.toml: only a's env draws its threshold.
        let lines: Vec<&str> = figure.panels[0]
            .hlines
            .iter()
            .map(|h| h.label.as_str())
            .collect();
        assert_eq!(lines, ["solved 300"]);
        // Runs of two envs draw both thresholds.
        std::fs::write(
            b.join("config.toml"),
            "env_id = \"LunarLanderContinuous-v3\"\n",
        )
        .expect("config");
        let runs = [load_run(&a).expect("a"), load_run(&b).expect("b")];
        let figure = return_figure(&runs, &PlotOptions::default());
        let lines: Vec<&str> = figure.panels[0]
            .hlines
            .iter()
            .map(|h| h.label.as_str())
            .collect();
        assert_eq!(lines, ["solved 200", "solved 300"]);
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn a_kept_copy_plots_from_the_updates_mean_return_and_so_do_runs_beside_it() {
        let root = temp_dir("kept");
        let (full, kept) = (root.join("full"), root.join("kept"));
        fake_run(&full, 30, 0.0);
        std::fs::write(full.join("config.toml"), "env_id = \"BipedalWalker-v3\"\n")
            .expect("config");
        crate::results::keep::keep_run(&full, &kept, Some(4), 1_000_000).expect("kept");
        let k = load_run(&kept).expect("the kept copy loads");
        assert!(k.episodes.is_none());
        let f = load_run(&full).expect("the run loads");
        // Alone, a run's curve is the 50-episode moving average of its episodes.
        assert_eq!(ReturnBasis::of([&f]), ReturnBasis::Episodes);
        let runs = [f, k];
        assert_eq!(ReturnBasis::of(&runs), ReturnBasis::Updates);
        // Beside a kept copy both curves are updates.csv's mean return: every update of the
        // run (the first has none), and the kept rows 1, 5, ..., 29 and 30 of the copy.
        let full_curve = return_series(&runs[0], ReturnBasis::Updates);
        let kept_curve = return_series(&runs[1], ReturnBasis::Updates);
        assert_eq!((full_curve.x.len(), kept_curve.x.len()), (29, 8));
        for (x, y) in kept_curve.x.iter().zip(&kept_curve.y) {
            assert_eq!(full_curve.interpolate(*x), Some(*y), "at {x}");
        }
        let figure = return_figure(
            &runs,
            &PlotOptions {
                solved_line: Some(250.0),
            },
        );
        assert!(
            figure.subtitle.contains("updates.csv"),
            "{}",
            figure.subtitle
        );
        let lines: Vec<&str> = figure.panels[0]
            .hlines
            .iter()
            .map(|h| h.label.as_str())
            .collect();
        assert_eq!(lines, ["solved 250", "solved 300"]);
        let written =
            plot_runs(&[kept], &root.join("out"), &PlotOptions::default()).expect("plots");
        assert_eq!(written.len(), 5);
        check_png(&written[0], SIZE);
        // A directory with neither episodes.csv nor episodes-summary.csv is refused.
        std::fs::remove_file(full.join("episodes.csv")).expect("remove");
        let err = load_run(&full).err().expect("refused");
        assert!(err.to_string().contains("episodes-summary.csv"), "{err}");
        std::fs::remove_dir_all(&root).ok();
    }

    #[test]
    fn missing_and_empty_runs_are_explained() {
        let root = temp_dir("errors");
        let none = PlotOptions::default();
        let err = plot_runs(&[root.join("nope")], &root.join("out"), &none).expect_err("missing");
        assert!(matches!(err, PlotError::Missing { .. }), "{err}");
        assert!(err.to_string().contains("updates.csv"), "{err}");
        let empty = root.join("empty");
        fake_run(&empty, 2, 0.0);
        std::fs::write(empty.join("episodes.csv"), format!("{EPISODES_HEADER}\n")).expect("write");
        let err = plot_runs(std::slice::from_ref(&empty), &root.join("out"), &none)
            .expect_err("no episodes");
        assert!(matches!(err, PlotError::NoData { .. }), "{err}");
        assert!(
            err.to_string().contains("episodes.csv")
                && err.to_string().contains("no training episode"),
            "{err}"
        );
        std::fs::write(empty.join("updates.csv"), format!("{UPDATES_HEADER}\n")).expect("write");
        let err = plot_runs(&[empty], &root.join("out"), &none).expect_err("no updates");
        assert!(err.to_string().contains("updates.csv has no rows"), "{err}");
        assert!(matches!(
            plot_runs(&[], &root, &none),
            Err(PlotError::NoRuns)
        ));
        assert!(
            !root.join("out").exists(),
            "nothing is written when a run is unreadable"
        );
        std::fs::remove_dir_all(&root).ok();
    }
}
