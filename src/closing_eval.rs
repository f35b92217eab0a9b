//! The closing evaluation of `stride train` and `stride train-serial`: the run's last
//! checkpoint, and its best one where that is another version, on the standard test episodes
//! (mean action, frozen normalisation, seeds from `TEST_SEED`). Besides the printed lines it
//! writes each evaluation into the run directory as `eval-final.json` and `eval-best.json`
//! (`stride eval --json`'s schema with the checkpoint's `label` and `version`,
//! `stride_tools::eval::EvalRecord`), and the session's figures as `train-summary.json`.

use anyhow::Context;
use stride_common::env::{EnvConfig, EnvId};
use stride_learner::runs::checkpoint::write_atomically;
use stride_learner::runs::{RunDir, load_policy};
use stride_tools::eval::{Actor, EvalRecord, EvalReport, TEST_SEED, evaluate_episodes};
use stride_tools::results::summary::{TrainSession, TrainSummary};

/// Evaluates the run's checkpoints on `episodes` test episodes of `env`, prints one line
/// for each and writes `eval-final.json` and, where the best checkpoint is another version,
/// `eval-best.json` (an `eval-best.json` of an earlier session is removed otherwise).
/// Nothing when `episodes` is 0 or the run has no checkpoint: files of an earlier session
/// are then left as they are (they name the version they evaluated).
pub fn print(dir: &RunDir, env: EnvId, episodes: usize) -> anyhow::Result<()> {
    if episodes == 0 || !dir.last_path().exists() {
        return Ok(());
    }
    let config = EnvConfig::new(env);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let last = load_policy(&dir.last_path()).context("reading the last checkpoint")?;
    let best = load_policy(&dir.best_path()).ok();
    let best = best.filter(|b| b.version != last.version);
    if best.is_none() {
        let stale = dir.eval_path("best");
        if stale.exists() {
            std::fs::remove_file(&stale)
                .with_context(|| format!("removing the earlier {}", stale.display()))?;
        }
    }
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
        let mut record = EvalRecord::new(
            format!("policy version {}, mean action", bundle.version),
            env,
            TEST_SEED,
            &results,
        );
        record.label = Some(label.to_string());
        record.version = Some(bundle.version);
        let path = dir.eval_path(label);
        write_atomically(&path, record.to_json().as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

/// Appends this session to the run's `train-summary.json`, with the policy the run started
/// from as its newest checkpoint records it. A failure is reported on stderr and does not
/// fail the command: the training it describes is done and kept.
pub fn record_session(dir: &RunDir, session: TrainSession) {
    let path = dir.train_summary_path();
    let started_from = match dir.latest_checkpoint() {
        Ok(newest) => newest.and_then(|(_, c)| c.progress.started_from),
        Err(e) => {
            eprintln!("warning: {e}");
            None
        }
    };
    if let Err(e) = TrainSummary::record(&path, session, started_from) {
        eprintln!("warning: could not write {}: {e}", path.display());
    }
}
