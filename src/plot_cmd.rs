//! `stride plot`: learning-curve PNGs of one run directory, or of several runs' mean ± std.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use stride_tools::plot::plot_runs;

/// Arguments of `stride plot`.
#[derive(Args, Debug)]
pub struct PlotArgs {
    /// Run directories (each holding updates.csv and episodes.csv, as the learner writes
    /// them). Several runs are drawn as faint lines plus their mean and ± one standard
    /// deviation over the env steps that all of them cover.
    #[arg(required = true, num_args = 1..)]
    pub runs: Vec<PathBuf>,
    /// Directory for the PNGs (created if missing) [default: <first run>/plots].
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Writes return.png, entropy.png, clipfrac.png, approx_kl.png and losses.png and prints
/// their paths.
pub fn run(args: &PlotArgs) -> anyhow::Result<()> {
    let out = match (&args.out, args.runs.first()) {
        (Some(out), _) => out.clone(),
        (None, Some(first)) => first.join("plots"),
        (None, None) => anyhow::bail!("no run directory given"),
    };
    let written =
        plot_runs(&args.runs, &out).with_context(|| format!("plotting into {}", out.display()))?;
    for path in written {
        println!("{}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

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
    }

    #[test]
    fn plots_go_to_the_first_runs_plots_folder_by_default() {
        let run_dir = std::env::temp_dir().join(format!("stride-plot-cmd-{}", std::process::id()));
        std::fs::create_dir_all(&run_dir).expect("dir");
        std::fs::write(
            run_dir.join("updates.csv"),
            "version,env_steps,wall_seconds,sps,policy_loss,value_loss,entropy,approx_kl,clipfrac,explained_variance,learning_rate,clip_range,grad_norm,episodes,mean_return,mean_length\n\
             1,2048,1,2048,-0.01,50,5.6,0.01,0.1,0.2,0.0003,0.2,1,1,-90,80\n\
             2,4096,2,2048,-0.02,40,5.5,0.02,0.2,0.3,0.0003,0.2,1,2,-85,80\n",
        )
        .expect("write");
        std::fs::write(
            run_dir.join("episodes.csv"),
            "env_steps,version,actor_id,seed,return,length,outcome\n2048,1,0,1,-90,80,fell\n4096,2,0,2,-80,80,fell\n",
        )
        .expect("write");
        let args = PlotArgs {
            runs: vec![run_dir.clone()],
            out: None,
        };
        run(&args).expect("plots");
        assert!(run_dir.join("plots").join("return.png").is_file());
        let missing = PlotArgs {
            runs: vec![run_dir.join("nope")],
            out: None,
        };
        let err = format!("{:#}", run(&missing).expect_err("missing run"));
        assert!(err.contains("nope") && err.contains("updates.csv"), "{err}");
        std::fs::remove_dir_all(&run_dir).ok();
    }
}
