//! `stride plot`: learning-curve PNGs of one run directory, or of several runs' mean ± std,
//! or a comparison of groups of runs (`--group`).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use stride_tools::plot::{
    DEFAULT_EVERY, PlotOptions, RunGroup, band_text, compare_groups, plot_runs,
};

/// Arguments of `stride plot`.
#[derive(Args, Debug)]
#[command(after_help = "Comparing groups of runs (e.g. configurations x seeds):

  stride plot --group sync=runs/m-sync-s1,runs/m-sync-s2,runs/m-sync-s3 \\
              --group lag1=runs/m-async1-s1,runs/m-async1-s2,runs/m-async1-s3 \\
              --out docs/results/sync-vs-lag1 [--every 1000000]

draws each group's mean 50-episode moving-average return +/- one population standard \
deviation (divided by n, as the several-run plots) in its own colour, and prints and writes \
compare.csv: one row per multiple of --every env steps from the first that every run reaches \
to the last that any run reaches, with env_steps then <label>_mean,<label>_std,<label>_n per \
group (n: the group's runs covering that step, i.e. between their first and last episode).

With --baseline sync it also prints, for every other group at each of those steps, its mean \
minus sync's with the standard error of that difference, and whether the mean lies within \
sync's mean +/- 1 std, and writes them to baseline.csv.")]
pub struct PlotArgs {
    /// Run directories (each holding updates.csv and episodes.csv, as the learner writes
    /// them), or kept copies of runs (`stride results keep`: updates.csv and
    /// episodes-summary.csv, whose return curve is updates.csv's mean of the last 100
    /// episodes at each kept update, as then is every run's drawn beside one). Several runs
    /// are drawn as faint lines plus their mean and ± one standard deviation over the env
    /// steps that all of them cover. Not with --group.
    #[arg(required_unless_present = "groups", num_args = 1..)]
    pub runs: Vec<PathBuf>,
    /// A labelled group of run directories to compare, LABEL=DIR,DIR,... (repeat for each
    /// group; the label names the legend entry and the CSV columns, and may not hold a comma
    /// or quote). Needs --out; not with positional RUNS.
    #[arg(
        long = "group",
        value_name = "LABEL=DIR,DIR,...",
        value_parser = parse_group,
        conflicts_with = "runs",
        requires = "out"
    )]
    pub groups: Vec<RunGroup>,
    /// With --group: the comparison table's step spacing in env steps (at least 1)
    /// [default: 1000000].
    #[arg(long, requires = "groups", value_parser = clap::value_parser!(u64).range(1..))]
    pub every: Option<u64>,
    /// With --group: compare every other group with this one (e.g. the default mode): at
    /// each table step, whether the group's mean lies within this group's mean ± 1 std, and
    /// the difference of the means with its standard error (Welch); printed and written to
    /// baseline.csv.
    #[arg(long, requires = "groups", value_name = "LABEL")]
    pub baseline: Option<String>,
    /// Directory for the PNGs (created if missing) [default: <first run>/plots; required with
    /// --group].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Draw a "solved" line at this return on the return plot too (the env's own threshold,
    /// from each run's config.toml, is always drawn: 300 for the walker, 200 for the lander).
    #[arg(long, value_name = "RETURN", allow_hyphen_values = true)]
    pub solved_line: Option<f64>,
}

/// What a plot command wrote.
#[derive(Debug)]
pub struct Plotted {
    /// The files, in the order written.
    pub written: Vec<PathBuf>,
    /// With --group: the comparison table as printed.
    pub table: Option<String>,
}

/// Parses `LABEL=DIR,DIR,...` ([`RunGroup::parse`]).
pub fn parse_group(text: &str) -> Result<RunGroup, String> {
    RunGroup::parse(text)
}

/// Writes return.png, entropy.png, clipfrac.png, approx_kl.png and losses.png and prints
/// their paths; with groups also compare.csv, after printing its table.
pub fn run(args: &PlotArgs) -> anyhow::Result<()> {
    let plotted = plot(args)?;
    if let Some(table) = &plotted.table {
        print!("{table}");
    }
    for path in plotted.written {
        println!("{}", path.display());
    }
    Ok(())
}

/// Writes what [`run`] writes, printing nothing.
pub fn plot(args: &PlotArgs) -> anyhow::Result<Plotted> {
    let options = PlotOptions {
        solved_line: args.solved_line,
    };
    if !args.groups.is_empty() {
        anyhow::ensure!(
            args.runs.is_empty(),
            "give either run directories or --group, not both"
        );
        let out = args
            .out
            .as_ref()
            .context("--group needs --out, the directory for the comparison")?;
        let every = args.every.unwrap_or(DEFAULT_EVERY);
        let baseline = args.baseline.as_deref();
        let compared = compare_groups(&args.groups, out, every, baseline, &options)
            .with_context(|| format!("comparing groups into {}", out.display()))?;
        let mut table = compared.table.to_text();
        if let (Some(label), Some(rows)) = (baseline, &compared.band) {
            table.push('\n');
            table.push_str(&band_text(label, rows));
        }
        return Ok(Plotted {
            written: compared.written,
            table: Some(table),
        });
    }
    anyhow::ensure!(args.every.is_none(), "--every needs --group");
    let out = match (&args.out, args.runs.first()) {
        (Some(out), _) => out.clone(),
        (None, Some(first)) => first.join("plots"),
        (None, None) => anyhow::bail!("no run directory given"),
    };
    let written = plot_runs(&args.runs, &out, &options)
        .with_context(|| format!("plotting into {}", out.display()))?;
    Ok(Plotted {
        written,
        table: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use stride_learner::runs::metrics::{EPISODES_HEADER, UPDATES_HEADER};

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        plot: PlotArgs,
    }

    #[test]
    fn at_least_one_run_is_required() {
        assert!(Cli::try_parse_from(["plot"]).is_err());
        let cli = Cli::try_parse_from(["plot", "a", "b", "--out", "o"]).expect("parses");
        assert_eq!(cli.plot.runs, [PathBuf::from("a"), PathBuf::from("b")]);
        assert_eq!(cli.plot.out, Some(PathBuf::from("o")));
        assert_eq!(cli.plot.solved_line, None);
        let line = Cli::try_parse_from(["plot", "a", "--solved-line", "-50"]).expect("parses");
        assert_eq!(line.plot.solved_line, Some(-50.0));
    }

    #[test]
    fn groups_parse_and_exclude_positional_runs() {
        let cli = Cli::try_parse_from([
            "plot", "--group", "sync=a,b", "--group", "lag1=c,", "--out", "o", "--every", "5",
        ])
        .expect("parses");
        let labels: Vec<&str> = cli.plot.groups.iter().map(|g| g.label.as_str()).collect();
        assert_eq!(labels, ["sync", "lag1"]);
        assert_eq!(
            cli.plot.groups[0].runs,
            [PathBuf::from("a"), PathBuf::from("b")]
        );
        assert_eq!(cli.plot.groups[1].runs, [PathBuf::from("c")]);
        assert_eq!(cli.plot.every, Some(5));
        assert_eq!(cli.plot.baseline, None);
        assert!(cli.plot.runs.is_empty());
        let against = Cli::try_parse_from([
            "plot",
            "--group",
            "sync=a",
            "--group",
            "lag1=b",
            "--out",
            "o",
            "--baseline",
            "sync",
        ])
        .expect("parses");
        assert_eq!(against.plot.baseline.as_deref(), Some("sync"));
        let empty =
            Cli::try_parse_from(["plot", "--group", "sync=", "--out", "o"]).expect("parses");
        assert!(empty.plot.groups[0].runs.is_empty());
        for refused in [
            // Positional runs and groups together.
            vec!["plot", "r", "--group", "a=x", "--out", "o"],
            // No --out with groups.
            vec!["plot", "--group", "a=x"],
            // A spacing of 0.
            vec!["plot", "--group", "a=x", "--out", "o", "--every", "0"],
            // --every or --baseline without groups.
            vec!["plot", "r", "--every", "5"],
            vec!["plot", "r", "--baseline", "sync"],
            // Not LABEL=DIRS, or an empty label.
            vec!["plot", "--group", "x", "--out", "o"],
            vec!["plot", "--group", "=x", "--out", "o"],
        ] {
            assert!(Cli::try_parse_from(&refused).is_err(), "{refused:?}");
        }
    }

    #[test]
    fn a_group_without_runs_is_refused() {
        let args = PlotArgs {
            runs: Vec::new(),
            groups: vec![RunGroup {
                label: "empty".to_string(),
                runs: Vec::new(),
            }],
            every: None,
            baseline: None,
            out: Some(std::env::temp_dir().join("stride-plot-cmd-unused")),
            solved_line: None,
        };
        let err = format!("{:#}", run(&args).expect_err("refused"));
        assert!(err.contains("\"empty\" has no run directories"), "{err}");
    }

    #[test]
    fn plots_go_to_the_first_runs_plots_folder_by_default() {
        let run_dir = std::env::temp_dir().join(format!("stride-plot-cmd-{}", std::process::id()));
        std::fs::create_dir_all(&run_dir).expect("dir");
        std::fs::write(
            run_dir.join("updates.csv"),
            format!(
                "{UPDATES_HEADER}\n\
                 1,2048,1,2048,-0.01,50,5.6,0.01,0.1,0.2,0.0003,0.2,1,1,-90,80\n\
                 2,4096,2,2048,-0.02,40,5.5,0.02,0.2,0.3,0.0003,0.2,1,2,-85,80\n"
            ),
        )
        .expect("write");
        std::fs::write(
            run_dir.join("episodes.csv"),
            format!("{EPISODES_HEADER}\n2048,1,0,1,-90,80,fell\n4096,2,0,2,-80,80,fell\n"),
        )
        .expect("write");
        let args = PlotArgs {
            runs: vec![run_dir.clone()],
            groups: Vec::new(),
            every: None,
            baseline: None,
            out: None,
            solved_line: None,
        };
        run(&args).expect("plots");
        assert!(run_dir.join("plots").join("return.png").is_file());
        let missing = PlotArgs {
            runs: vec![run_dir.join("nope")],
            groups: Vec::new(),
            every: None,
            baseline: None,
            out: None,
            solved_line: None,
        };
        let err = format!("{:#}", run(&missing).expect_err("missing run"));
        assert!(err.contains("nope") && err.contains("updates.csv"), "{err}");
        std::fs::remove_dir_all(&run_dir).ok();
    }

    #[test]
    fn a_baseline_adds_the_band_check_to_the_printed_table_and_baseline_csv() {
        let root =
            std::env::temp_dir().join(format!("stride-plot-baseline-{}", std::process::id()));
        // Two runs per group, one episode every 1000 steps up to 3000, returns by group.
        let mut dirs = Vec::new();
        for (name, ret) in [("a1", -10), ("a2", 10), ("b1", 90), ("b2", 110)] {
            let dir = root.join(name);
            std::fs::create_dir_all(&dir).expect("dir");
            let mut u = format!("{UPDATES_HEADER}\n");
            let mut e = format!("{EPISODES_HEADER}\n");
            for v in 1..=3 {
                let steps = v * 1000;
                u.push_str(&format!(
                    "{v},{steps},{v},1000,-0.01,50,5.6,0.01,0.1,0.2,0.0003,0.2,1,{v},{ret},80\n"
                ));
                e.push_str(&format!("{steps},{v},0,{v},{ret},80,fell\n"));
            }
            std::fs::write(dir.join("updates.csv"), u).expect("write");
            std::fs::write(dir.join("episodes.csv"), e).expect("write");
            dirs.push(dir);
        }
        let group = |label: &str, runs: &[PathBuf]| RunGroup {
            label: label.to_string(),
            runs: runs.to_vec(),
        };
        let out = root.join("out");
        let mut args = PlotArgs {
            runs: Vec::new(),
            groups: vec![group("a", &dirs[..2]), group("b", &dirs[2..])],
            every: Some(1000),
            baseline: Some("a".to_string()),
            out: Some(out.clone()),
            solved_line: None,
        };
        let plotted = plot(&args).expect("compares");
        let table = plotted.table.expect("a table");
        // b's mean 100 lies above a's 0 ± 10; the difference 100 has standard error √200.
        assert!(table.contains("against a:"), "{table}");
        assert!(table.contains("+100.00 ± 14.14"), "{table}");
        assert!(
            table.contains("b: within the band at 0 of 3 steps"),
            "{table}"
        );
        assert!(plotted.written.contains(&out.join("baseline.csv")));
        let csv = std::fs::read_to_string(out.join("baseline.csv")).expect("baseline.csv");
        assert_eq!(
            csv.lines().filter(|l| l.ends_with(",above")).count(),
            3,
            "{csv}"
        );
        args.baseline = Some("c".to_string());
        let err = format!("{:#}", plot(&args).expect_err("unknown baseline"));
        assert!(err.contains("\"c\" is not one of the groups"), "{err}");
        std::fs::remove_dir_all(&root).ok();
    }
}
