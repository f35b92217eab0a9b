//! How often `stride plot --baseline`'s band test passes by chance: given more runs of each
//! group than the test takes, every draw of `--runs` runs per group is tested
//! (`stride_tools::plot::chance`), the baseline against its own other runs as well as each
//! group against the baseline.
//!
//! ```sh
//! cargo run --release -p stride-tools --example band_chance -- \
//!     --group sync=DIR,DIR,... --group lag1=DIR,... [--group ...] --baseline sync \
//!     [--runs 3] [--from 2000000] [--every 1000000]
//! ```
//!
//! The groups' runs are read as `stride plot --group` reads them (run directories or kept
//! copies; the same smoothed return at the same multiples of `--every`), and the test covers
//! every table step from `--from` on. Prints the rates; a benchmark-like analysis, not a
//! test.

use anyhow::{Context, bail};
use stride_tools::plot::chance::band_chance;
use stride_tools::plot::{DEFAULT_EVERY, RunGroup, run_returns};

fn main() -> anyhow::Result<()> {
    let mut groups = Vec::new();
    let mut baseline = None;
    let mut runs = 3usize;
    let mut from = 0u64;
    let mut every = DEFAULT_EVERY;
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--group" => groups.push(RunGroup::parse(&value()?).map_err(anyhow::Error::msg)?),
            "--baseline" => baseline = Some(value()?),
            "--runs" => runs = value()?.parse().context("--runs")?,
            "--from" => from = value()?.parse().context("--from")?,
            "--every" => every = value()?.parse().context("--every")?,
            "-h" | "--help" => {
                println!(
                    "band_chance --group L=DIR,... [--group ...] --baseline L [--runs K] [--from STEPS] [--every STEPS]"
                );
                return Ok(());
            }
            other => bail!("unknown argument {other} (see --help)"),
        }
    }
    let baseline = baseline.context("--baseline LABEL is required")?;
    let Some(b) = groups.iter().position(|g| g.label == baseline) else {
        bail!("--baseline {baseline} is no group's label");
    };
    let table = run_returns(&groups, every)?;
    let first = table.steps.partition_point(|&s| s < from);
    let tested = first..table.steps.len();
    let others: Vec<(&str, &[Vec<f64>])> = groups
        .iter()
        .zip(&table.values)
        .enumerate()
        .filter(|&(g, _)| g != b)
        .map(|(_, (group, values))| (group.label.as_str(), values.as_slice()))
        .collect();
    let chance = band_chance(&table.values[b], &others, runs, tested.clone())?;
    let steps: Vec<String> = table.steps[tested].iter().map(u64::to_string).collect();
    println!(
        "band test at {runs} runs per group, at env steps {}: the share of draws that pass at every step",
        steps.join(", ")
    );
    println!(
        "  {baseline} against its own other runs ({} runs): {:.4}",
        table.values[b].len(),
        chance.null
    );
    for ((label, values), rate) in others.iter().zip(&chance.groups) {
        println!(
            "  {label} against {baseline} ({} runs): {rate:.4}",
            values.len()
        );
    }
    if others.len() > 1 {
        println!(
            "  all {} groups against one draw of {baseline}: {:.4}; with {baseline}'s other runs in place of each: {:.4}",
            others.len(),
            chance.joint,
            chance.joint_null
        );
    }
    Ok(())
}
