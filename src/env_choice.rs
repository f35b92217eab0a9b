//! Which env `stride eval`, `render` and `export` run: `--env`, the `--hardcore` shorthand,
//! or else the env of the run the checkpoint belongs to (its `config.toml`), or else
//! BipedalWalker-v3.

use std::path::Path;

use clap::Args;
use stride_common::env::EnvId;
use stride_learner::runs::RunDir;

/// The env options of a command that runs a checkpoint.
#[derive(Args, Clone, Debug, Default, PartialEq, Eq)]
pub struct EnvChoice {
    /// The env by Gymnasium id (BipedalWalker-v3, BipedalWalkerHardcore-v3,
    /// LunarLanderContinuous-v3); default: the checkpoint's run's env, else BipedalWalker-v3.
    #[arg(long, value_name = "ID", conflicts_with = "hardcore")]
    pub env: Option<EnvId>,
    /// Shorthand for --env BipedalWalkerHardcore-v3.
    #[arg(long)]
    pub hardcore: bool,
}

impl EnvChoice {
    /// The env to run for a checkpoint at `checkpoint` (if any), and where the choice came
    /// from, for the report.
    pub fn resolve(&self, checkpoint: Option<&Path>) -> anyhow::Result<(EnvId, &'static str)> {
        if let Some(id) = self.env {
            return Ok((id, "--env"));
        }
        if self.hardcore {
            return Ok((EnvId::BipedalWalkerHardcore, "--hardcore"));
        }
        if let Some(run) = checkpoint.and_then(RunDir::containing) {
            let cfg = run.read_config()?;
            return Ok((cfg.env_id, "the run's config.toml"));
        }
        Ok((EnvId::BipedalWalker, "the default"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_then_the_run_then_the_walker() {
        let dir = std::env::temp_dir().join(format!("stride-env-choice-{}", std::process::id()));
        let run = dir.join("lander-run");
        std::fs::create_dir_all(run.join("checkpoints")).expect("mkdir");
        std::fs::write(
            run.join("config.toml"),
            "env_id = \"LunarLanderContinuous-v3\"\n",
        )
        .expect("write");
        let ckpt = run.join("checkpoints").join("best.ckpt");
        let none = EnvChoice::default();
        assert_eq!(
            none.resolve(Some(&ckpt)).expect("ok").0,
            EnvId::LunarLanderContinuous
        );
        assert_eq!(
            none.resolve(Some(&run)).expect("ok").0,
            EnvId::LunarLanderContinuous
        );
        assert_eq!(none.resolve(None).expect("ok").0, EnvId::BipedalWalker);
        let alone = dir.join("policy.bundle");
        assert_eq!(
            none.resolve(Some(&alone)).expect("ok").0,
            EnvId::BipedalWalker
        );
        let hardcore = EnvChoice {
            hardcore: true,
            ..EnvChoice::default()
        };
        assert_eq!(
            hardcore.resolve(Some(&ckpt)).expect("ok").0,
            EnvId::BipedalWalkerHardcore
        );
        let explicit = EnvChoice {
            env: Some(EnvId::BipedalWalker),
            hardcore: false,
        };
        assert_eq!(
            explicit.resolve(Some(&ckpt)).expect("ok").0,
            EnvId::BipedalWalker
        );
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
