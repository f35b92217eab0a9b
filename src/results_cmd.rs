//! `stride results`: results a reader can check. `keep` writes the compact copy of a run
//! that the repository keeps under docs/results/<run>/, `table` prints the markdown table of
//! groups of runs from their kept files, and `readme` regenerates (or, with --check, checks)
//! the generated blocks of the README: its tables and plots (stride_tools::results).

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use stride_tools::plot::RunGroup;
use stride_tools::results::keep::{DEFAULT_BUCKET_STEPS, keep_run};
use stride_tools::results::readme::{BlockKind, find_blocks, replace_contents};
use stride_tools::results::table::results_table;

use crate::plot_cmd::{self, PlotArgs};

/// The subcommands of `stride results`.
#[derive(Subcommand, Debug)]
pub enum ResultsCommand {
    /// Write the compact copy of a run directory for docs/results/<run>/.
    ///
    /// The copy holds config.toml, updates.csv (rows 1, 1+N, 1+2N, ... and the last),
    /// episodes-summary.csv (per --bucket-steps env steps: episodes, mean, std, min and max
    /// return, mean length, finished/fell/time_limit counts), eval-final.json, eval-best.json,
    /// gymnasium-final.json, gymnasium-best.json (the checkpoints run in Gymnasium with
    /// tools/gym-reference/eval_policy.py --json) and train-summary.json where the run has
    /// them, and kept.json (how the copy was made).
    /// `stride plot` and `stride results table` read the copy as they read the run; its
    /// return curve is updates.csv's mean of the last 100 episodes per kept update.
    Keep(KeepArgs),
    /// Print the markdown table of groups of runs or kept copies.
    ///
    /// One row per run: its seed, the final and best test scores from eval-final.json and
    /// eval-best.json (mean ± std over the test episodes, the checkpoint's version, outcome
    /// counts, `as final` where the best checkpoint is the last), the same checkpoints'
    /// Gymnasium scores where a run of the table holds gymnasium-final.json or
    /// gymnasium-best.json, the run's env steps, and the wall time and env steps/s of
    /// train-summary.json; a group of two or more runs ends with a mean row (± the std across
    /// the runs' means, counts summed).
    Table(TableArgs),
    /// Regenerate (or --check) the generated table and plot blocks of markdown files.
    ///
    /// Each `<!-- results table: ARGS -->` block gets the output of `stride results table
    /// ARGS`, and each `<!-- results plot: ARGS -->` block's `stride plot ARGS` is rerun; with
    /// --check nothing is written and the command fails, naming each block, where a table
    /// differs from its data or a plot cannot be drawn or is not what its block embeds.
    Readme(ReadmeArgs),
}

/// Options of `stride results keep`.
#[derive(Args, Debug)]
pub struct KeepArgs {
    /// The run directory (config.toml, updates.csv, episodes.csv, as `stride train` leaves it).
    pub run: PathBuf,
    /// Directory of the copy (created if missing), e.g. docs/results/<run>; not a run
    /// directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Keep updates.csv's rows 1, 1+N, 1+2N, ... and the last [default: the smallest N that
    /// keeps at most 100 rows, so every row of a run with 100 or fewer].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub every: Option<u64>,
    /// Env steps per row of episodes-summary.csv.
    #[arg(long, default_value_t = DEFAULT_BUCKET_STEPS, value_parser = clap::value_parser!(u64).range(1..))]
    pub bucket_steps: u64,
}

/// Options of `stride results table`.
#[derive(Args, Debug)]
pub struct TableArgs {
    /// A labelled group of run directories or kept copies, LABEL=DIR,DIR,... (one or more
    /// groups; the label, in the first column, may not hold '|').
    #[arg(required = true, value_name = "LABEL=DIR,DIR,...", value_parser = plot_cmd::parse_group)]
    pub groups: Vec<RunGroup>,
}

/// Options of `stride results readme`.
#[derive(Args, Debug)]
#[command(
    after_help = "Blocks (each marker alone on its line, outside code fences):

  <!-- results table: sync=docs/results/a/s1,docs/results/a/s2 lag1=docs/results/a/l1 -->
  (the table and an empty line, written by this command)
  <!-- /results -->

  <!-- results plot: docs/results/a/s1 docs/results/a/s2 --out docs/results/a -->
  ![episodic return](docs/results/a/return.png)
  <!-- /results -->

ARGS are split at whitespace (no quoting); relative paths are taken from the markdown \
file's directory. A plot block's lines are left as written; --check draws its plot into a \
temporary directory (no image is compared) and requires every image the block embeds to be \
a file that the plot writes into its --out and that exists."
)]
pub struct ReadmeArgs {
    /// Check instead of writing: exit non-zero, naming each block, where a table differs
    /// from its command's output or a plot block's command fails.
    #[arg(long)]
    pub check: bool,
    /// The markdown files.
    #[arg(default_value = "README.md")]
    pub files: Vec<PathBuf>,
}

/// Runs a `stride results` subcommand.
pub fn run(command: &ResultsCommand) -> anyhow::Result<()> {
    match command {
        ResultsCommand::Keep(args) => keep(args),
        ResultsCommand::Table(args) => {
            print!("{}", results_table(&args.groups)?);
            Ok(())
        }
        ResultsCommand::Readme(args) => readme(args),
    }
}

fn keep(args: &KeepArgs) -> anyhow::Result<()> {
    let every = args
        .every
        .map(usize::try_from)
        .transpose()
        .context("--every is too large")?;
    let kept = keep_run(&args.run, &args.out, every, args.bucket_steps)
        .with_context(|| format!("keeping {} in {}", args.run.display(), args.out.display()))?;
    println!(
        "kept {} of {} updates.csv rows (every {}), {} episodes in {} rows of episodes-summary.csv",
        kept.updates_kept, kept.updates_rows, kept.updates_every, kept.episodes, kept.buckets
    );
    for path in &kept.written {
        println!("{}", path.display());
    }
    Ok(())
}

/// `path` taken from `base` unless it is absolute.
fn rebase(base: &Path, path: &Path) -> PathBuf {
    if path.is_absolute() {
        path.to_path_buf()
    } else {
        base.join(path)
    }
}

/// `stride results table`'s arguments, parsed as a block's ARGS.
#[derive(Parser, Debug)]
#[command(no_binary_name = true)]
struct TableLine {
    #[command(flatten)]
    table: TableArgs,
}

/// Parses a table block's ARGS with its paths taken from `base`.
fn table_args(base: &Path, args: &str) -> anyhow::Result<TableArgs> {
    let mut parsed = TableLine::try_parse_from(args.split_whitespace())
        .map_err(|e| anyhow::anyhow!("{}", e.render().to_string().trim_end()))?
        .table;
    for group in &mut parsed.groups {
        for run in &mut group.runs {
            *run = rebase(base, run);
        }
    }
    Ok(parsed)
}

/// `stride plot`'s arguments, parsed as a block's ARGS.
#[derive(Parser, Debug)]
#[command(no_binary_name = true)]
struct PlotLine {
    #[command(flatten)]
    plot: PlotArgs,
}

/// Parses a plot block's ARGS with its paths taken from `base`.
fn plot_args(base: &Path, args: &str) -> anyhow::Result<PlotArgs> {
    let mut parsed = PlotLine::try_parse_from(args.split_whitespace())
        .map_err(|e| anyhow::anyhow!("{}", e.render().to_string().trim_end()))?
        .plot;
    for run in &mut parsed.runs {
        *run = rebase(base, run);
    }
    for group in &mut parsed.groups {
        for run in &mut group.runs {
            *run = rebase(base, run);
        }
    }
    parsed.out = parsed.out.as_deref().map(|o| rebase(base, o));
    Ok(parsed)
}

/// The image targets (`![alt](target)`) in markdown `text`.
fn images(text: &str) -> Vec<String> {
    text.split("![")
        .skip(1)
        .filter_map(|rest| rest.split_once("](")?.1.split(')').next())
        .map(|t| t.split_whitespace().next().unwrap_or("").to_string())
        .collect()
}

/// Checks a plot block: its plot draws (into a temporary directory) and every image it
/// embeds is a file the plot writes into its --out, and exists.
fn check_plot(base: &Path, args: &str, content: &str, scratch: &Path) -> anyhow::Result<()> {
    let mut parsed = plot_args(base, args)?;
    let out = match (&parsed.out, parsed.runs.first()) {
        (Some(out), _) => out.clone(),
        (None, Some(first)) => first.join("plots"),
        (None, None) => anyhow::bail!("no run directory given"),
    };
    parsed.out = Some(scratch.to_path_buf());
    let plotted = plot_cmd::plot(&parsed)?;
    let names: Vec<&std::ffi::OsStr> = plotted
        .written
        .iter()
        .filter_map(|p| p.file_name())
        .collect();
    let embedded = images(content);
    anyhow::ensure!(
        !embedded.is_empty(),
        "the block embeds no image (e.g. ![return]({}))",
        out.join("return.png").display()
    );
    for image in embedded {
        let path = rebase(base, Path::new(&image));
        let written = path.parent() == Some(out.as_path())
            && path.file_name().is_some_and(|n| names.contains(&n));
        anyhow::ensure!(
            written,
            "it embeds {image}, which `stride plot {args}` does not write (it writes {} into {})",
            names
                .iter()
                .map(|n| n.to_string_lossy())
                .collect::<Vec<_>>()
                .join(", "),
            out.display()
        );
        anyhow::ensure!(path.is_file(), "it embeds {image}, which does not exist");
    }
    Ok(())
}

/// Where `new` first differs from `old`, as a line of the block.
fn first_difference(old: &str, new: &str) -> String {
    let (old_lines, new_lines): (Vec<&str>, Vec<&str>) =
        (old.lines().collect(), new.lines().collect());
    let at = (0..old_lines.len().max(new_lines.len()))
        .find(|&i| old_lines.get(i) != new_lines.get(i))
        .unwrap_or(0);
    let show = |l: Option<&&str>| l.map_or("(no line)".to_string(), |l| format!("{l:?}"));
    format!(
        "line {} of the block is {}, the command gives {}",
        at + 1,
        show(old_lines.get(at)),
        show(new_lines.get(at))
    )
}

fn readme(args: &ReadmeArgs) -> anyhow::Result<()> {
    let mut problems = Vec::new();
    let mut scratch_id = 0;
    for file in &args.files {
        let text =
            std::fs::read_to_string(file).with_context(|| format!("reading {}", file.display()))?;
        let blocks = find_blocks(file, &text)?;
        let base = file.parent().unwrap_or(Path::new(""));
        let mut contents = Vec::with_capacity(blocks.len());
        let (mut tables, mut plots) = (0, 0);
        for block in &blocks {
            let place = format!(
                "{}:{}: results {} block",
                file.display(),
                block.line,
                block.kind.word()
            );
            match block.kind {
                BlockKind::Table => {
                    tables += 1;
                    // An empty line after the table ends it before the closing comment in
                    // every markdown renderer.
                    let table = table_args(base, &block.args)
                        .and_then(|a| Ok(format!("{}\n", results_table(&a.groups)?)));
                    match table {
                        Ok(table) => {
                            if args.check && table != block.content {
                                problems.push(format!(
                                    "{place} differs from `stride results table {}`: {}",
                                    block.args,
                                    first_difference(&block.content, &table)
                                ));
                            }
                            contents.push(table);
                        }
                        Err(e) => {
                            problems.push(format!("{place}: {e:#}"));
                            contents.push(block.content.clone());
                        }
                    }
                }
                BlockKind::Plot => {
                    plots += 1;
                    let result = if args.check {
                        scratch_id += 1;
                        let scratch = std::env::temp_dir().join(format!(
                            "stride-results-check-{}-{scratch_id}",
                            std::process::id()
                        ));
                        let checked = check_plot(base, &block.args, &block.content, &scratch);
                        std::fs::remove_dir_all(&scratch).ok();
                        checked
                    } else {
                        plot_args(base, &block.args)
                            .and_then(|a| plot_cmd::plot(&a))
                            .map(|_| ())
                    };
                    if let Err(e) = result {
                        problems.push(format!("{place} (`stride plot {}`): {e:#}", block.args));
                    }
                    contents.push(block.content.clone());
                }
            }
        }
        if args.check {
            println!(
                "{}: checked {tables} table and {plots} plot blocks",
                file.display()
            );
        } else {
            let new = replace_contents(&text, &blocks, &contents);
            if new != text {
                std::fs::write(file, &new)
                    .with_context(|| format!("writing {}", file.display()))?;
            }
            println!(
                "{}: regenerated {tables} table and {plots} plot blocks{}",
                file.display(),
                if new != text {
                    ""
                } else {
                    " (no table changed)"
                }
            );
        }
    }
    if problems.is_empty() {
        return Ok(());
    }
    for problem in &problems {
        eprintln!("{problem}");
    }
    anyhow::bail!(
        "{} results block(s) {}; `stride results readme` regenerates the tables",
        problems.len(),
        if args.check {
            "do not match their kept data or cannot be drawn"
        } else {
            "failed"
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_arguments_parse_with_paths_from_the_files_directory() {
        let base = Path::new("repo");
        let table = table_args(base, "sync=a,b  lag1=/abs/c").expect("parses");
        assert_eq!(
            table.groups[0].runs,
            [PathBuf::from("repo/a"), PathBuf::from("repo/b")]
        );
        assert_eq!(table.groups[1].runs, [PathBuf::from("/abs/c")]);
        assert!(table_args(base, "nolabel").is_err());
        let plot = plot_args(base, "x y --out o --solved-line 250").expect("parses");
        assert_eq!(
            plot.runs,
            [PathBuf::from("repo/x"), PathBuf::from("repo/y")]
        );
        assert_eq!(plot.out, Some(PathBuf::from("repo/o")));
        assert_eq!(plot.solved_line, Some(250.0));
        let groups = plot_args(base, "--group a=x,y --out o").expect("parses");
        assert_eq!(groups.groups[0].runs[1], PathBuf::from("repo/y"));
        let err = plot_args(base, "--bogus").expect_err("refused").to_string();
        assert!(err.contains("--bogus"), "{err}");
    }

    #[test]
    fn images_and_differences_are_found() {
        assert_eq!(
            images("![a](d/return.png)\ntext ![b](e/x.png \"title\") [link](f)\n"),
            ["d/return.png", "e/x.png"]
        );
        assert_eq!(
            first_difference("| a |\n| b |\n", "| a |\n| c |\n"),
            "line 2 of the block is \"| b |\", the command gives \"| c |\""
        );
        assert_eq!(
            first_difference("", "| a |\n"),
            "line 1 of the block is (no line), the command gives \"| a |\""
        );
    }
}
