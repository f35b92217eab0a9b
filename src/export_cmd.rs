//! `stride export`: a trained policy's actor and observation normalisation as a safetensors
//! file (format in `stride_tools::export`).

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use stride_learner::runs::load_policy;
use stride_tools::export::export_safetensors;

use crate::env_choice::EnvChoice;

/// Arguments of `stride export`.
#[derive(Args, Debug)]
pub struct ExportArgs {
    /// The policy: a checkpoint file (runs/<name>/checkpoints/last.ckpt, best.ckpt,
    /// v000010.ckpt), a bare policy bundle, or a run directory (its newest good checkpoint).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// The safetensors file to write: the actor's layers (`actor.<i>.weight|bias`,
    /// `actor.out.weight|bias`, PyTorch's [out, in] convention), `log_std` and `obs_norm.*`.
    #[arg(long, default_value = "policy.safetensors")]
    pub out: PathBuf,
    /// The env the policy acts on, written into the file's metadata (`env_id`).
    #[command(flatten)]
    pub env: EnvChoice,
}

/// Exports the policy and prints what was written.
pub fn run(args: &ExportArgs) -> anyhow::Result<()> {
    let bundle = load_policy(&args.checkpoint)
        .with_context(|| format!("loading the policy from {}", args.checkpoint.display()))?;
    let (env, _) = args.env.resolve(Some(&args.checkpoint))?;
    let summary = export_safetensors(&bundle, env, &args.out)
        .with_context(|| format!("exporting to {}", args.out.display()))?;
    let spec = bundle.policy.spec();
    println!(
        "wrote {}: {} tensors, {} bytes ({env} policy version {}, {} -> {:?} -> {}, tanh)",
        args.out.display(),
        summary.tensors.len(),
        summary.bytes,
        bundle.version,
        spec.obs_dim,
        spec.hidden,
        spec.act_dim
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::policy::{ActorCritic, PolicyBundle, PolicySpec};

    #[test]
    fn exports_a_bundle_file_and_names_a_missing_checkpoint() {
        let dir = std::env::temp_dir().join(format!("stride-export-cmd-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let bundle = PolicyBundle {
            version: 3,
            policy: ActorCritic::new(PolicySpec::new(24, 4, vec![8, 8]), 1).expect("spec"),
            obs_norm: None,
            return_stats: None,
        };
        let input = dir.join("final.bundle");
        std::fs::write(&input, bundle.to_bytes()).expect("write bundle");
        let args = ExportArgs {
            checkpoint: input,
            out: dir.join("policy.safetensors"),
            env: EnvChoice::default(),
        };
        run(&args).expect("export");
        let bytes = std::fs::read(&args.out).expect("written");
        let header_len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes"));
        assert!(header_len % 8 == 0 && header_len as usize + 8 < bytes.len());
        let missing = ExportArgs {
            checkpoint: dir.join("nothing-here.ckpt"),
            out: dir.join("x.safetensors"),
            env: EnvChoice::default(),
        };
        let err = run(&missing).expect_err("missing checkpoint");
        assert!(format!("{err:#}").contains("nothing-here.ckpt"), "{err:#}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
