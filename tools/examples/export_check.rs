//! Reference actions for checking a consumer of `stride export` files.
//!
//! ```sh
//! cargo run --release -p stride-tools --example export_check -- POLICY OUT.safetensors
//! ```
//!
//! Exports `POLICY` (anything `stride export --checkpoint` takes) to `OUT.safetensors`, then
//! prints one JSON line per observation, `{"obs": [...], "action": [...]}`, with stride's own
//! deterministic action: raw observations from an episode of the policy on the normal
//! walker (seed 0, every 25th step) and some far outside the usual range, where the
//! normalisation clip matters. A consumer that applies the documented formula to `obs`
//! should reproduce `action` to f32 rounding.

use std::path::PathBuf;

use anyhow::Context;
use serde_json::json;
use stride_common::env::{BipedalWalker, Env, EnvId, WalkerConfig};
use stride_common::policy::{PolicyBundle, PolicyCache, rng::fill_standard_normal, rng_from_seed};
use stride_learner::runs::load_policy;
use stride_tools::export::export_safetensors;

/// Stride's mean action for one raw observation.
fn act(bundle: &PolicyBundle, raw: &[f32], cache: &mut PolicyCache) -> anyhow::Result<Vec<f32>> {
    let mut obs = raw.to_vec();
    if let Some(norm) = &bundle.obs_norm {
        norm.normalize(raw, &mut obs)?;
    }
    let mut actions = Vec::new();
    bundle.policy.act_deterministic(&obs, cache, &mut actions)?;
    Ok(actions)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: export_check POLICY OUT.safetensors";
    let policy = PathBuf::from(args.first().context(usage)?);
    let out = PathBuf::from(args.get(1).context(usage)?);
    let bundle = load_policy(&policy).with_context(|| format!("loading {}", policy.display()))?;
    let summary = export_safetensors(&bundle, EnvId::BipedalWalker, &out)?;
    eprintln!(
        "exported {} tensors, {} bytes to {}",
        summary.tensors.len(),
        summary.bytes,
        out.display()
    );
    let mut cache = PolicyCache::default();
    let mut observations = Vec::new();
    let mut env = BipedalWalker::new(WalkerConfig::normal());
    let mut raw = env.reset(0).to_vec();
    while !env.is_done() && env.steps() < 500 {
        if env.steps().is_multiple_of(25) {
            observations.push(raw.clone());
        }
        let action = act(&bundle, &raw, &mut cache)?;
        raw = env.step(&action)?.obs.to_vec();
    }
    let mut rng = rng_from_seed(11, 0);
    for scale in [3.0f32, 30.0] {
        let mut o = vec![0.0f32; raw.len()];
        fill_standard_normal(&mut rng, &mut o);
        observations.push(o.iter().map(|v| v * scale).collect());
    }
    for obs in observations {
        let action = act(&bundle, &obs, &mut cache)?;
        println!("{}", json!({"obs": obs, "action": action}));
    }
    Ok(())
}
