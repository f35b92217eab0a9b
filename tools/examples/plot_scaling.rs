//! The scaling model and its figures: predicts trained env steps per second (and the
//! asynchronous mode's mean policy lag) of one learner and N actor machines from measured
//! per-sample costs, checks the prediction against `bench_scaling`'s measured medians, and
//! draws both.
//!
//! ```sh
//! cargo run --release -p stride-tools --example plot_scaling -- \
//!     [--summary docs/results/scaling/summary.csv] [--raw docs/results/scaling/raw.csv] \
//!     [--out docs] \
//!     [--update-rate-sync 1176000] [--update-rate-async 1580000] [--ingest-rate 2300000] [--rate 20000] [--epochs 10] \
//!     [--num-envs 32] [--num-steps 512] [--fragment-steps 256] [--bandwidth 1e9] \
//!     [--projection-num-steps 1024] [--projection-rate 907200]
//! ```
//!
//! It also prints the model's projection for the full preset (`--projection-num-steps`) and
//! actor machines of `--projection-rate` env steps/s (default: 16 cores of the walker's
//! 56,700 steps/s per core from docs/env-fidelity.md).
//!
//! Writes `docs/results/scaling/model.csv` (the model for 1..64 machines),
//! `docs/results/scaling/check.csv` (measured medians against predicted, per cell, also
//! printed as a table), `docs/results/scaling/check-repeats.csv` (every measured window
//! against the model with that window's own update time), `docs/scaling-throughput.png` and `docs/scaling-lag.png`. The
//! constants' defaults are the measurements in `docs/results/scaling/constants.txt`; the
//! formulas are in docs/scaling.md and in [`Model`].

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use stride_tools::plot::chart::{Figure, HLine, Layer, Mark, Panel, alpha, render, rgb};

/// Bytes per transition on the wire: 24 observation, 4 action, 1 log-prob and 1 reward
/// floats, and the two episode-end flags.
const BYTES_PER_SAMPLE: f64 = 4.0 * (24.0 + 4.0 + 1.0 + 1.0) + 2.0;
/// Machine counts the model covers (model.csv).
const MAX_MACHINES: u32 = 64;
/// Machine counts the figures' model lines join: the measured ones' doubling, up to 64 (in
/// between, uneven shares of the env slots would make steps that no measured point has).
const PLOTTED: [u32; 7] = [1, 2, 4, 8, 16, 32, 64];

/// The measured constants and the run's shape.
#[derive(Clone, Debug)]
struct Model {
    /// PPO update throughput in samples × epochs per second with the learner's thread count
    /// in synchronous rounds (bench_update, 2 threads).
    update_rate_sync: f64,
    /// The same with the asynchronous learner's one thread.
    update_rate_async: f64,
    /// Batch assembly throughput in transitions per learner-CPU-second (bench_ingest).
    ingest_rate: f64,
    /// One actor machine's env steps per second.
    rate: f64,
    epochs: f64,
    num_envs: u32,
    num_steps: u32,
    /// Asynchronous mode's steps per env per fragment.
    fragment_steps: u32,
    /// Link bandwidth in bytes per second.
    bandwidth: f64,
}

/// One prediction.
#[derive(Clone, Copy, Debug)]
struct Predicted {
    steps_per_second: f64,
    /// Of the fragments the learner receives, the fraction one version old (trained on with
    /// importance weights; 0 in synchronous rounds).
    lag1: f64,
    /// The fraction older than the limit of 1, dropped.
    dropped: f64,
}

impl Model {
    fn batch(&self) -> f64 {
        f64::from(self.num_envs) * f64::from(self.num_steps)
    }

    /// Seconds of one PPO update on a whole batch in `mode`: t_u = B · epochs / U.
    fn update_time(&self, mode: &str) -> f64 {
        let rate = if mode == "sync" {
            self.update_rate_sync
        } else {
            self.update_rate_async
        };
        self.batch() * self.epochs / rate
    }

    /// Seconds of the update thread's batch assembly for a whole batch: t_i = B / I.
    fn ingest_time(&self) -> f64 {
        self.batch() / self.ingest_rate
    }

    /// Seconds to move a batch's transitions over one link: t_x = B · b / W (the machines'
    /// links run side by side, but the learner's end carries them all).
    fn transfer_time(&self) -> f64 {
        self.batch() * BYTES_PER_SAMPLE / self.bandwidth
    }

    /// Synchronous rounds: every machine steps its share of the env slots (the largest share,
    /// ⌈num_envs / N⌉ envs × num_steps, sets the pace; beyond num_envs machines the rest have
    /// no slot), its fragment crosses the link (D), the learner assembles and trains on the
    /// batch while every actor waits, and the new weights cross back (D):
    /// T = ⌈num_envs/N⌉ · num_steps / R + 2D + t_x + t_i + t_u; throughput = B / T.
    fn synchronous(&self, machines: u32, one_way: f64, update_time: f64) -> Predicted {
        let share = self.num_envs.div_ceil(machines.max(1));
        let stepping = f64::from(share) * f64::from(self.num_steps) / self.rate;
        let round =
            stepping + 2.0 * one_way + self.transfer_time() + self.ingest_time() + update_time;
        Predicted {
            steps_per_second: self.batch() / round,
            lag1: 0.0,
            dropped: 0.0,
        }
    }

    /// The asynchronous learner's ceiling: its update thread assembles and trains on every
    /// sample in turn, C = 1 / (epochs / U + 1 / I).
    fn ceiling(&self, update_time: f64) -> f64 {
        self.batch() / (update_time + self.ingest_time())
    }

    /// Asynchronous: actors never wait for weights (and the learner never holds them back:
    /// what it cannot train in time goes stale), so throughput = min(N · R, C) whatever the
    /// delay. Lag: each machine steps k = B / (num_envs · fragment_steps) fragments of
    /// t_f = (num_envs / N) · fragment_steps / R seconds per batch, in step with the other
    /// machines, and the batch closes when the last fragment arrives. The machines' next
    /// fragments began D before that, and the version trained on the batch reaches them
    /// t_i + t_u + D after it, so fragment j (from 0) of the next batch is acted by the new
    /// version only if j · t_f ≥ t_i + t_u + 2D: the others arrive with lag 1, and those
    /// that began more than a whole batch (k · t_f) before the version came are two versions
    /// behind and dropped. Once the machines supply more than C, the learner trains C and
    /// drops the excess, a fraction 1 − C / (N · R), and what it trains is one version old.
    fn asynchronous(&self, machines: u32, one_way: f64, update_time: f64) -> Predicted {
        let ceiling = self.ceiling(update_time);
        let supply = f64::from(machines) * self.rate;
        let steps_per_second = supply.min(ceiling);
        if supply >= ceiling {
            let dropped = 1.0 - ceiling / supply;
            return Predicted {
                steps_per_second,
                lag1: 1.0 - dropped,
                dropped,
            };
        }
        let per_batch = (self.batch() / (f64::from(self.num_envs) * f64::from(self.fragment_steps)))
            .round()
            .max(1.0) as u32;
        let envs = f64::from(self.num_envs) / f64::from(machines);
        let fragment = envs * f64::from(self.fragment_steps) / self.rate;
        let wait = self.ingest_time() + update_time + 2.0 * one_way;
        let (mut lag1, mut dropped) = (0u32, 0u32);
        for j in 0..per_batch {
            let began = f64::from(j) * fragment;
            if began + f64::from(per_batch) * fragment < wait {
                dropped += 1;
            } else if began < wait {
                lag1 += 1;
            }
        }
        Predicted {
            steps_per_second,
            lag1: f64::from(lag1) / f64::from(per_batch),
            dropped: f64::from(dropped) / f64::from(per_batch),
        }
    }

    fn predict(&self, mode: &str, machines: u32, one_way: f64, update_time: f64) -> Predicted {
        if mode == "sync" {
            self.synchronous(machines, one_way, update_time)
        } else {
            self.asynchronous(machines, one_way, update_time)
        }
    }
}

/// `--key value` pairs.
struct Flags(Vec<(String, String)>);

impl Flags {
    fn parse() -> anyhow::Result<Flags> {
        let mut pairs = Vec::new();
        let mut it = std::env::args().skip(1);
        while let Some(key) = it.next() {
            let Some(key) = key.strip_prefix("--") else {
                bail!("unexpected argument {key:?}");
            };
            let value = it
                .next()
                .with_context(|| format!("--{key} needs a value"))?;
            pairs.push((key.to_owned(), value));
        }
        Ok(Flags(pairs))
    }

    fn or<T: std::str::FromStr>(&self, key: &str, default: T) -> anyhow::Result<T> {
        match self.0.iter().rev().find(|(k, _)| k == key) {
            None => Ok(default),
            Some((_, v)) => v
                .parse()
                .map_err(|_| anyhow::anyhow!("--{key}: bad value {v:?}")),
        }
    }
}

/// One line of summary.csv.
#[derive(Clone, Debug)]
struct Measured {
    mode: String,
    delay_ms: u64,
    machines: u32,
    steps_per_second: f64,
    min: f64,
    max: f64,
    update_s: f64,
    lag1: f64,
    dropped: f64,
}

fn read_summary(path: &Path) -> anyhow::Result<Vec<Measured>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty summary")?.split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .with_context(|| format!("no column {name}"))
    };
    let (mode, delay, machines) = (col("mode")?, col("delay_ms")?, col("machines")?);
    let (rate, lo, hi, update) = (
        col("trained_steps_per_s")?,
        col("min")?,
        col("max")?,
        col("update_s_mean")?,
    );
    let (lag1, lag2) = (col("lag1_frac")?, col("lag2plus_frac")?);
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let num = |i: usize| -> anyhow::Result<f64> {
                f.get(i)
                    .context("short line")?
                    .parse()
                    .with_context(|| format!("in {l:?}"))
            };
            Ok(Measured {
                mode: f[mode].to_owned(),
                delay_ms: num(delay)? as u64,
                machines: num(machines)? as u32,
                steps_per_second: num(rate)?,
                min: num(lo)?,
                max: num(hi)?,
                update_s: num(update)?,
                lag1: num(lag1)?,
                // The benchmark's limit is 1: lags of 2 and more are the dropped fragments.
                dropped: num(lag2)?,
            })
        })
        .collect()
}

/// A CSV file with a header line as one map per line, column name to text.
fn read_table(path: &Path) -> anyhow::Result<Vec<BTreeMap<String, String>>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<String> = lines
        .next()
        .context("empty table")?
        .split(',')
        .map(str::to_owned)
        .collect();
    Ok(lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(str::to_owned))
                .collect()
        })
        .collect())
}

/// Median of the in-run mean update times of a mode's cells.
fn median_update(measured: &[Measured], mode: &str) -> Option<f64> {
    let mut v: Vec<f64> = measured
        .iter()
        .filter(|m| m.mode == mode && m.update_s > 0.0)
        .map(|m| m.update_s)
        .collect();
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied()
}

const COLOURS: [[u8; 3]; 4] = [[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40]];

fn main() -> anyhow::Result<()> {
    let flags = Flags::parse()?;
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let summary = flags.or("summary", repo.join("docs/results/scaling/summary.csv"))?;
    let out: PathBuf = flags.or("out", repo.join("docs"))?;
    let model = Model {
        update_rate_sync: flags.or("update-rate-sync", 1_176_000.0)?,
        update_rate_async: flags.or("update-rate-async", 1_580_000.0)?,
        ingest_rate: flags.or("ingest-rate", 2_300_000.0)?,
        rate: flags.or("rate", 20_000.0)?,
        epochs: flags.or("epochs", 10.0)?,
        num_envs: flags.or("num-envs", 32)?,
        num_steps: flags.or("num-steps", 512)?,
        fragment_steps: flags.or("fragment-steps", 256)?,
        bandwidth: flags.or("bandwidth", 1e9)?,
    };
    let measured = read_summary(&summary)?;
    let mut delays: Vec<u64> = measured.iter().map(|m| m.delay_ms).collect();
    delays.sort_unstable();
    delays.dedup();
    let modes = ["sync", "async"];
    let (t_sync, t_async) = (model.update_time("sync"), model.update_time("async"));
    println!(
        "constants: B = {} samples; t_u = {:.1} ms synchronous (U = {:.0} samples x epochs/s, 2 threads), \
         {:.1} ms asynchronous (U = {:.0}, 1 thread); t_i = {:.1} ms (I = {:.0} transitions/s); \
         t_x = {:.1} ms (W = {:.0} MB/s); R = {:.0} steps/s per machine; asynchronous ceiling \
         C = {:.0} steps/s",
        model.batch(),
        t_sync * 1e3,
        model.update_rate_sync,
        t_async * 1e3,
        model.update_rate_async,
        model.ingest_time() * 1e3,
        model.ingest_rate,
        model.transfer_time() * 1e3,
        model.bandwidth / 1e6,
        model.rate,
        model.ceiling(t_async)
    );

    // The model's lines.
    let scaling = out.join("results/scaling");
    std::fs::create_dir_all(&scaling)?;
    let mut lines = String::from(
        "mode,delay_ms,machines,predicted_steps_per_s,predicted_lag1_frac,predicted_dropped_frac\n",
    );
    for mode in modes {
        for &d in &delays {
            for n in 1..=MAX_MACHINES {
                let p = model.predict(mode, n, d as f64 / 1e3, model.update_time(mode));
                writeln!(
                    lines,
                    "{mode},{d},{n},{:.0},{:.3},{:.3}",
                    p.steps_per_second, p.lag1, p.dropped
                )?;
            }
        }
    }
    std::fs::write(scaling.join("model.csv"), lines)?;

    // Measured against predicted: with the isolated benchmarks' update time, and with each
    // cell's own in-run update time, which separates the model's structure from the update
    // cost the shared machine happened to give that cell.
    let mut check = String::from(
        "mode,delay_ms,machines,measured,predicted,rel_error,predicted_inrun_update,rel_error_inrun_update,measured_lag1_frac,predicted_lag1_frac,measured_dropped_frac,predicted_dropped_frac\n",
    );
    println!(
        "\n| mode | D (ms) | N | measured steps/s (range) | model | error | model, in-run t_u | error | lag 1 measured / model | dropped measured / model |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut errors: BTreeMap<(&str, bool), Vec<f64>> = BTreeMap::new();
    for m in &measured {
        let mode = if m.mode == "sync" { "sync" } else { "async" };
        let d = m.delay_ms as f64 / 1e3;
        let t_u = model.update_time(mode);
        let p = model.predict(mode, m.machines, d, t_u);
        // The cell's own mean update time, as the learner measured it during the window.
        let in_run = if m.update_s > 0.0 { m.update_s } else { t_u };
        let q = model.predict(mode, m.machines, d, in_run);
        let e = p.steps_per_second / m.steps_per_second - 1.0;
        let eq = q.steps_per_second / m.steps_per_second - 1.0;
        errors.entry((mode, false)).or_default().push(e.abs());
        errors.entry((mode, true)).or_default().push(eq.abs());
        writeln!(
            check,
            "{mode},{},{},{:.0},{:.0},{e:.3},{:.0},{eq:.3},{:.3},{:.3},{:.3},{:.3}",
            m.delay_ms,
            m.machines,
            m.steps_per_second,
            p.steps_per_second,
            q.steps_per_second,
            m.lag1,
            p.lag1,
            m.dropped,
            p.dropped
        )?;
        println!(
            "| {mode} | {} | {} | {:.0} ({:.0}-{:.0}) | {:.0} | {:+.0}% | {:.0} | {:+.0}% | {} |",
            m.delay_ms,
            m.machines,
            m.steps_per_second,
            m.min,
            m.max,
            p.steps_per_second,
            e * 100.0,
            q.steps_per_second,
            eq * 100.0,
            if mode == "async" {
                format!(
                    "{:.0}% / {:.0}% | {:.0}% / {:.0}%",
                    m.lag1 * 100.0,
                    p.lag1 * 100.0,
                    m.dropped * 100.0,
                    p.dropped * 100.0
                )
            } else {
                "- | -".to_owned()
            }
        );
    }
    std::fs::write(scaling.join("check.csv"), check)?;
    for mode in modes {
        for in_run in [false, true] {
            if let Some(v) = errors.get(&(mode, in_run)) {
                let mean = v.iter().sum::<f64>() / v.len() as f64;
                let max = v.iter().copied().fold(0.0, f64::max);
                println!(
                    "{mode}, {} update time: mean |error| {:.0}%, max {:.0}% over {} cells",
                    if in_run { "in-run" } else { "benchmarked" },
                    mean * 100.0,
                    max * 100.0,
                    v.len()
                );
            }
        }
    }
    for mode in modes {
        if let Some(t) = median_update(&measured, mode) {
            println!("{mode}: median in-run update time {:.1} ms", t * 1e3);
        }
    }

    // Per repeat: each measured window against the model with that window's own update time.
    let raw = flags.or("raw", repo.join("docs/results/scaling/raw.csv"))?;
    let mut per_repeat = String::from(
        "mode,delay_ms,machines,repeat,measured,update_s,predicted_inrun_update,rel_error\n",
    );
    let mut repeat_errors: BTreeMap<&str, Vec<f64>> = BTreeMap::new();
    for r in read_table(&raw)? {
        let mode = if r["mode"] == "sync" { "sync" } else { "async" };
        let num = |k: &str| {
            r[k].parse::<f64>()
                .with_context(|| format!("{k} in {raw:?}"))
        };
        let (measured, update) = (num("trained_steps_per_s")?, num("update_s_mean")?);
        let p = model.predict(
            mode,
            num("machines")? as u32,
            num("delay_ms")? / 1e3,
            update,
        );
        let e = p.steps_per_second / measured - 1.0;
        repeat_errors.entry(mode).or_default().push(e.abs());
        writeln!(
            per_repeat,
            "{mode},{},{},{},{measured:.0},{update:.4},{:.0},{e:.3}",
            r["delay_ms"], r["machines"], r["repeat"], p.steps_per_second
        )?;
    }
    std::fs::write(scaling.join("check-repeats.csv"), per_repeat)?;
    for (mode, mut v) in repeat_errors {
        v.sort_by(f64::total_cmp);
        println!(
            "{mode}, each repeat with its own in-run update time: median |error| {:.0}%, 90th percentile {:.0}%, max {:.0}% over {} windows",
            v[v.len() / 2] * 100.0,
            v[(v.len() * 9 / 10).min(v.len() - 1)] * 100.0,
            v[v.len() - 1] * 100.0,
            v.len()
        );
    }

    // The same model for the full preset (32 x 1024 per update) and real actor machines.
    let projected = Model {
        num_steps: flags.or("projection-num-steps", 1024)?,
        rate: flags.or("projection-rate", 16.0 * 56_700.0)?,
        ..model.clone()
    };
    println!(
        "\nprojection: {} x {} per update, machines of {:.0} env steps/s (benchmarked update and ingest rates)",
        projected.num_envs, projected.num_steps, projected.rate
    );
    println!("| N | sync D=0 | sync D=25 ms | sync D=50 ms | async (any D) |");
    println!("|---|---|---|---|---|");
    for n in [1, 2, 4, 8, 16, 32, 64] {
        let sync = |d: f64| {
            projected
                .synchronous(n, d, projected.update_time("sync"))
                .steps_per_second
        };
        let asynchronous = projected
            .asynchronous(n, 0.0, projected.update_time("async"))
            .steps_per_second;
        println!(
            "| {n} | {:.0} | {:.0} | {:.0} | {asynchronous:.0} |",
            sync(0.0),
            sync(0.025),
            sync(0.05)
        );
    }

    let log2 = |n: u32| f64::from(n).log2();
    let throughput_panel = |mode: &str, y_label: &str| {
        let mut layers = Vec::new();
        for (i, &d) in delays.iter().enumerate() {
            let colour = rgb(COLOURS[i % COLOURS.len()]);
            let (x, y): (Vec<f64>, Vec<f64>) = PLOTTED
                .into_iter()
                .map(|n| {
                    let p = model.predict(mode, n, d as f64 / 1e3, model.update_time(mode));
                    (log2(n), p.steps_per_second)
                })
                .unzip();
            layers.push(Layer::Line {
                x,
                y,
                color: alpha(colour, 0.8),
                width: 2.0,
            });
            if let Some(in_run) = median_update(&measured, mode) {
                let (x, y): (Vec<f64>, Vec<f64>) = PLOTTED
                    .into_iter()
                    .map(|n| {
                        let p = model.predict(mode, n, d as f64 / 1e3, in_run);
                        (log2(n), p.steps_per_second)
                    })
                    .unzip();
                layers.push(Layer::Line {
                    x,
                    y,
                    color: alpha(colour, 0.45),
                    width: 1.0,
                });
            }
            let cells: Vec<&Measured> = measured
                .iter()
                .filter(|m| m.mode == mode && m.delay_ms == d)
                .collect();
            layers.push(Layer::Band {
                x: cells.iter().map(|m| log2(m.machines)).collect(),
                lo: cells.iter().map(|m| m.min).collect(),
                hi: cells.iter().map(|m| m.max).collect(),
                color: alpha(colour, 0.15),
            });
            layers.push(Layer::Points {
                x: cells.iter().map(|m| log2(m.machines)).collect(),
                y: cells.iter().map(|m| m.steps_per_second).collect(),
                color: colour,
                radius: 4.0,
            });
        }
        // Start the axis at 0.
        layers.push(Layer::Points {
            x: vec![0.0],
            y: vec![0.0],
            color: alpha(rgb([255, 255, 255]), 0.0),
            radius: 0.0,
        });
        let hlines = if mode == "async" {
            vec![HLine {
                y: model.ceiling(t_async),
                color: rgb([120, 120, 120]),
                label: "learner ceiling C".into(),
            }]
        } else {
            Vec::new()
        };
        Panel {
            y_label: y_label.into(),
            layers,
            hlines,
        }
    };
    let legend = |with_range: bool| {
        let mut entries = Vec::new();
        for (i, &d) in delays.iter().enumerate() {
            let colour = rgb(COLOURS[i % COLOURS.len()]);
            entries.push((
                format!("D = {d} ms: model"),
                Mark::Line {
                    color: colour,
                    width: 2.0,
                },
            ));
            entries.push((format!("D = {d} ms: measured"), Mark::Point(colour)));
        }
        if with_range {
            entries.push((
                "thin: model, median in-run update time".into(),
                Mark::Line {
                    color: alpha(rgb([90, 90, 90]), 0.6),
                    width: 1.0,
                },
            ));
            entries.push((
                "range over repeats".into(),
                Mark::Patch(alpha(rgb([120, 120, 120]), 0.3)),
            ));
        }
        entries
    };
    let x_label = "actor machines, log2 (0 = 1, 2 = 4, 4 = 16, 6 = 64)";
    let subtitle = format!(
        "1 learner (2 shared cores), N machines of {:.0} env steps/s, one-way delay D; batch {} x {}, 10 epochs",
        model.rate, model.num_envs, model.num_steps
    );
    let throughput = Figure {
        width: 1000,
        height: 760,
        title: "Trained env steps/s against actor machines".into(),
        subtitle: subtitle.clone(),
        x_label: x_label.into(),
        panels: vec![
            throughput_panel("sync", "synchronous rounds: steps/s"),
            throughput_panel("async", "asynchronous, lag <= 1: steps/s"),
        ],
        legend: legend(true),
    };
    save(&throughput, &out.join("scaling-throughput.png"))?;

    let lag_panel =
        |pick: fn(&Predicted) -> f64, measured_pick: fn(&Measured) -> f64, label: &str| {
            let mut layers = Vec::new();
            for (i, &d) in delays.iter().enumerate() {
                let colour = rgb(COLOURS[i % COLOURS.len()]);
                let (x, y): (Vec<f64>, Vec<f64>) = PLOTTED
                    .into_iter()
                    .map(|n| {
                        (
                            log2(n),
                            100.0 * pick(&model.asynchronous(n, d as f64 / 1e3, t_async)),
                        )
                    })
                    .unzip();
                layers.push(Layer::Line {
                    x,
                    y,
                    color: alpha(colour, 0.8),
                    width: 2.0,
                });
                let cells: Vec<&Measured> = measured
                    .iter()
                    .filter(|m| m.mode == "async" && m.delay_ms == d)
                    .collect();
                layers.push(Layer::Points {
                    x: cells.iter().map(|m| log2(m.machines)).collect(),
                    y: cells.iter().map(|m| 100.0 * measured_pick(m)).collect(),
                    color: colour,
                    radius: 4.0,
                });
            }
            layers.push(Layer::Points {
                x: vec![0.0, 0.0],
                y: vec![0.0, 100.0],
                color: alpha(rgb([255, 255, 255]), 0.0),
                radius: 0.0,
            });
            Panel {
                y_label: label.into(),
                layers,
                hlines: Vec::new(),
            }
        };
    let lag = Figure {
        width: 1000,
        height: 700,
        title: "Asynchronous mode (lag limit 1): how stale the received fragments are".into(),
        subtitle,
        x_label: x_label.into(),
        panels: vec![
            lag_panel(|p| p.lag1, |m| m.lag1, "% one version old (trained)"),
            lag_panel(|p| p.dropped, |m| m.dropped, "% older, dropped"),
        ],
        legend: legend(false),
    };
    save(&lag, &out.join("scaling-lag.png"))?;
    Ok(())
}

fn save(figure: &Figure, path: &Path) -> anyhow::Result<()> {
    let pixmap = render(figure).context("the figure is too small to draw")?;
    let png = pixmap.encode_png().context("encoding the PNG")?;
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}
