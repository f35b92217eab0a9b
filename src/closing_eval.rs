//! The closing evaluation of `stride train` and `stride train-serial`: the run's last
//! checkpoint, and its best one where that is another version, on the standard test episodes
//! (mean action, frozen normalisation, seeds from `TEST_SEED`).

use anyhow::Context;
use stride_common::env::{EnvConfig, EnvId};
use stride_learner::runs::{RunDir, load_policy};
use stride_tools::eval::{Actor, EvalReport, TEST_SEED, evaluate_episodes};

/// Evaluates the run's checkpoints on `episodes` test episodes of `env` and prints one line
/// for each; nothing when `episodes` is 0 or the run has no checkpoint.
pub fn print(dir: &RunDir, env: EnvId, episodes: usize) -> anyhow::Result<()> {
    if episodes == 0 || !dir.last_path().exists() {
        return Ok(());
    }
    let config = EnvConfig::new(env);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let last = load_policy(&dir.last_path()).context("reading the last checkpoint")?;
    let best = load_policy(&dir.best_path()).ok();
    let best = best.filter(|b| b.version != last.version);
    for (label, bundle) in std::iter::once(("final", &last)).chain(best.iter().map(|b| ("best", b)))
    {
        let actor = Actor::Policy {
            bundle,
            stochastic: false,
        };
        let results = evaluate_episodes(actor, &config, episodes, TEST_SEED, threads)
            .with_context(|| format!("evaluating the {label} checkpoint"))?;
        println!(
            "eval {label} (version {}): {}",
            bundle.version,
            EvalReport::of(&results, env)
        );
    }
    Ok(())
}
