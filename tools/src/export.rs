//! Export of a trained policy for use outside stride: the actor network, its log-std and the
//! observation normalisation as f32 tensors in a [safetensors] file.
//!
//! Only what acting needs is written; the critic and the return statistics stay behind.
//!
//! # Tensors
//!
//! All tensors are little-endian `F32`, row-major. With `H` hidden layers (`H = 2` for the
//! default 64-64 network), in file order:
//!
//! | name | shape | meaning |
//! |---|---|---|
//! | `actor.{i}.weight`, `i = 0..H` | `[out, in]` | hidden layer `i` (`in = obs_dim` for `i = 0`) |
//! | `actor.{i}.bias` | `[out]` | its bias |
//! | `actor.out.weight` | `[act_dim, hidden_last]` | the policy head (the action mean) |
//! | `actor.out.bias` | `[act_dim]` | its bias |
//! | `log_std` | `[act_dim]` | log standard deviation of the Gaussian (state-independent) |
//! | `obs_norm.mean` | `[obs_dim]` | running mean of the raw observations |
//! | `obs_norm.var` | `[obs_dim]` | running population variance |
//! | `obs_norm.clip` | `[1]` | clip bound of the normalised observation |
//! | `obs_norm.epsilon` | `[1]` | ε under the square root |
//!
//! Weights follow PyTorch's `nn.Linear` convention, `[out, in]` with `y = W x + b`: that is
//! also how stride stores them (`Mlp` keeps each weight `[out, in]` row-major and the backend
//! computes output `j` as the dot product of the input with row `j`), so they are copied
//! without a transpose; a `torch.nn.Linear`'s `weight` can be loaded from them directly. The
//! statistics are kept in f64 by stride and rounded to f32 here. A policy trained without
//! observation normalisation exports the identity: mean 0, var 1, ε 0, clip +∞.
//!
//! # Metadata
//!
//! The safetensors `__metadata__` (strings only): `format` = [`EXPORT_FORMAT`], `env_id` (the
//! Gymnasium id of the env the policy acts on), `version` (the policy version), `activation` =
//! `tanh`, `obs_dim`, `act_dim`, `hidden` (comma
//! separated widths, e.g. `64,64`), `obs_norm` (`running` or `identity`), `obs_stack` and
//! `action_repeat` (both `1` unless the config's `[policy]` set them), and `forward`, the
//! formula in [`FORWARD_FORMULA`].
//!
//! With `obs_stack = k`, `obs_dim` is k times the env's width and `obs` below is the last k
//! observations the policy decided on, oldest first, concatenated; at an episode's start the
//! stack holds k copies of its first observation. With `action_repeat = r` each action is
//! applied for r env frames (fewer when the episode ends), and the next decision sees the
//! observation after the last of them (`tools/gym-reference/eval_policy.py` does both):
//!
//! ```text
//! x = clip((obs - mean) / sqrt(var + epsilon), -clip, clip)
//! h = tanh(W_i h + b_i) for each hidden layer i, starting from h = x
//! action = W_out h + b_out
//! ```
//!
//! `action` is the mean of the Gaussian, the deterministic action stride evaluates with; the
//! env clips each component to [-1, 1]. A stochastic action adds `exp(log_std) * N(0, 1)`.
//! The file's bytes are a pure function of the policy (header keys sorted, tensors in the
//! order above).
//!
//! # Using it from Python
//!
//! ```python
//! import numpy as np
//! from safetensors.numpy import load_file
//!
//! def load(path):
//!     t = load_file(path)
//!     layers, i = [], 0
//!     while f"actor.{i}.weight" in t:
//!         layers.append((t[f"actor.{i}.weight"], t[f"actor.{i}.bias"]))
//!         i += 1
//!     return t, layers
//!
//! def act(t, layers, obs):  # obs: float32 array of shape [obs_dim]
//!     x = (obs - t["obs_norm.mean"]) / np.sqrt(t["obs_norm.var"] + t["obs_norm.epsilon"])
//!     x = np.clip(x, -t["obs_norm.clip"], t["obs_norm.clip"])
//!     for w, b in layers:
//!         x = np.tanh(w @ x + b)
//!     return t["actor.out.weight"] @ x + t["actor.out.bias"]  # the mean action
//! ```
//!
//! The example `cargo run -p stride-learner --example export_check` prints stride's own
//! actions for a few observations, to compare such a consumer against.
//!
//! [safetensors]: https://huggingface.co/docs/safetensors

use std::path::Path;

use serde_json::{Map, Value, json};
use stride_common::env::EnvId;
use stride_common::policy::PolicyBundle;

use crate::Error;
use stride_learner::runs::checkpoint::write_atomically;

/// The `format` metadata value of files written by this module.
pub const EXPORT_FORMAT: &str = "stride-policy-1";

/// The `forward` metadata value: what a consumer computes from the tensors.
pub const FORWARD_FORMULA: &str = "x = clip((obs - obs_norm.mean) / sqrt(obs_norm.var + \
obs_norm.epsilon), -obs_norm.clip, obs_norm.clip); h = tanh(actor.i.weight @ h + actor.i.bias) \
for i = 0..H-1 starting from h = x; action = actor.out.weight @ h + actor.out.bias (the mean \
action; the env clips it to [-1, 1])";

/// What [`export_safetensors`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ExportSummary {
    /// Tensor names in file order.
    pub tensors: Vec<String>,
    /// Size of the file in bytes.
    pub bytes: u64,
}

/// One tensor to write: its exported name, shape and values.
struct Tensor {
    name: String,
    shape: Vec<usize>,
    values: Vec<f32>,
}

/// The tensors of the module docs' table, in file order.
fn actor_tensors(bundle: &PolicyBundle) -> Result<Vec<Tensor>, Error> {
    let policy = &bundle.policy;
    let spec = policy.spec();
    let hidden = spec.hidden.len();
    let layout = policy.layout();
    let params = policy.params();
    let copy = |internal: &str, name: String| -> Result<Tensor, Error> {
        let entry = layout.get(internal).ok_or_else(|| {
            Error::StateMismatch(format!("the policy has no tensor named {internal}"))
        })?;
        Ok(Tensor {
            name,
            shape: entry.shape.clone(),
            values: params[entry.range()].to_vec(),
        })
    };
    let mut out = Vec::with_capacity(2 * hidden + 7);
    // The policy's own layer `hidden` is the head; its tensors are exported as `actor.out`.
    for l in 0..=hidden {
        let prefix = if l < hidden {
            format!("actor.{l}")
        } else {
            "actor.out".to_owned()
        };
        out.push(copy(
            &format!("actor.{l}.weight"),
            format!("{prefix}.weight"),
        )?);
        out.push(copy(&format!("actor.{l}.bias"), format!("{prefix}.bias"))?);
    }
    out.push(copy("actor.log_std", "log_std".to_owned())?);
    let d = spec.obs_dim;
    let (mean, var, clip, epsilon) = match &bundle.obs_norm {
        Some(norm) => (
            norm.stats().mean().iter().map(|&m| m as f32).collect(),
            norm.stats().var().iter().map(|&v| v as f32).collect(),
            norm.clip(),
            norm.epsilon(),
        ),
        None => (vec![0.0; d], vec![1.0; d], f32::INFINITY, 0.0),
    };
    let vector = |name: &str, values: Vec<f32>| Tensor {
        name: name.to_owned(),
        shape: vec![values.len()],
        values,
    };
    out.push(vector("obs_norm.mean", mean));
    out.push(vector("obs_norm.var", var));
    out.push(vector("obs_norm.clip", vec![clip]));
    out.push(vector("obs_norm.epsilon", vec![epsilon]));
    Ok(out)
}

/// The `__metadata__` entries (see the module docs).
fn metadata(bundle: &PolicyBundle, env: EnvId) -> Map<String, Value> {
    let spec = bundle.policy.spec();
    let hidden: Vec<String> = spec.hidden.iter().map(ToString::to_string).collect();
    let mut m = Map::new();
    let mut put = |k: &str, v: String| {
        m.insert(k.to_owned(), Value::String(v));
    };
    put("format", EXPORT_FORMAT.to_owned());
    put("env_id", env.name().to_owned());
    put("version", bundle.version.to_string());
    put("activation", "tanh".to_owned());
    put("obs_dim", spec.obs_dim.to_string());
    put("act_dim", spec.act_dim.to_string());
    put("hidden", hidden.join(","));
    // The input is `obs_stack` observations of the env (the last decisions', oldest first,
    // the episode's first repeated at its start); each action is applied `action_repeat`
    // env frames.
    put("obs_stack", spec.obs_stack.to_string());
    put("action_repeat", spec.action_repeat.to_string());
    let norm = if bundle.obs_norm.is_some() {
        "running"
    } else {
        "identity"
    };
    put("obs_norm", norm.to_owned());
    put("forward", FORWARD_FORMULA.to_owned());
    m
}

/// The safetensors bytes of the bundle's actor and normalisation for `env`, and the tensor
/// names in file order; a policy not shaped for `env` is refused. The file is an 8-byte
/// little-endian header length, the JSON header padded with spaces to a multiple of 8 bytes,
/// then the tensors' data back to back.
pub fn to_safetensors(bundle: &PolicyBundle, env: EnvId) -> Result<(Vec<u8>, Vec<String>), Error> {
    let spec = bundle.policy.spec();
    if (spec.env_obs_dim(), spec.act_dim) != (env.obs_dim(), env.act_dim()) {
        return Err(Error::EnvMismatch(format!(
            "the policy is {}x{}, {env} {}x{}",
            spec.env_obs_dim(),
            spec.act_dim,
            env.obs_dim(),
            env.act_dim()
        )));
    }
    let tensors = actor_tensors(bundle)?;
    let mut header = Map::new();
    header.insert(
        "__metadata__".to_owned(),
        Value::Object(metadata(bundle, env)),
    );
    let mut offset = 0usize;
    for t in &tensors {
        let end = offset + 4 * t.values.len();
        header.insert(
            t.name.clone(),
            json!({"dtype": "F32", "shape": t.shape, "data_offsets": [offset, end]}),
        );
        offset = end;
    }
    let mut header = Value::Object(header).to_string().into_bytes();
    header.resize(header.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + header.len() + offset);
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(&header);
    for t in &tensors {
        for v in &t.values {
            out.extend_from_slice(&v.to_le_bytes());
        }
    }
    Ok((out, tensors.into_iter().map(|t| t.name).collect()))
}

/// Writes the bundle's actor, log-std and observation normalisation for `env` to `path` as
/// safetensors (format in the module docs), atomically, and says what was written.
pub fn export_safetensors(
    bundle: &PolicyBundle,
    env: EnvId,
    path: &Path,
) -> Result<ExportSummary, Error> {
    let (bytes, tensors) = to_safetensors(bundle, env)?;
    write_atomically(path, &bytes)?;
    Ok(ExportSummary {
        tensors,
        bytes: bytes.len() as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::{Dtype, SafeTensors};
    use stride_common::policy::{
        ActorCritic, ObsNormalizer, PolicyCache, PolicySpec, RunningMeanStd,
        rng::fill_standard_normal, rng_from_seed,
    };

    /// A policy whose actions are far from zero (random weights instead of the small-gain
    /// head) with non-trivial normalisation statistics, so that a wrong term shows.
    fn bundle(hidden: Vec<usize>, with_norm: bool) -> PolicyBundle {
        let spec = PolicySpec::new(24, 4, hidden);
        let mut policy = ActorCritic::new(spec, 5).expect("spec");
        let mut rng = rng_from_seed(17, 0);
        fill_standard_normal(&mut rng, policy.params_mut());
        for p in policy.params_mut() {
            *p *= 0.3;
        }
        let obs_norm = with_norm.then(|| {
            let mean = (0..24).map(|i| 0.1 * i as f64 - 1.0).collect();
            let var = (0..24).map(|i| 0.05 + 0.2 * i as f64).collect();
            let rms = RunningMeanStd::from_parts(1000.0, mean, var).expect("stats");
            ObsNormalizer::from_stats(rms, 5.0, 1e-8)
        });
        PolicyBundle {
            version: 42,
            policy,
            obs_norm,
            return_stats: None,
        }
    }

    fn f32s(st: &SafeTensors<'_>, name: &str) -> (Vec<usize>, Vec<f64>) {
        let t = st.tensor(name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(t.dtype(), Dtype::F32, "{name}");
        let values = t
            .data()
            .chunks_exact(4)
            .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])))
            .collect();
        (t.shape().to_vec(), values)
    }

    /// The module docs' formula, in f64 plain loops, from the file's tensors alone.
    fn act_from_file(st: &SafeTensors<'_>, obs: &[f32]) -> Vec<f64> {
        let (_, mean) = f32s(st, "obs_norm.mean");
        let (_, var) = f32s(st, "obs_norm.var");
        let clip = f32s(st, "obs_norm.clip").1[0];
        let eps = f32s(st, "obs_norm.epsilon").1[0];
        let mut h: Vec<f64> = obs
            .iter()
            .enumerate()
            .map(|(i, &o)| ((f64::from(o) - mean[i]) / (var[i] + eps).sqrt()).clamp(-clip, clip))
            .collect();
        let affine = |prefix: &str, h: &[f64]| -> Vec<f64> {
            let (shape, w) = f32s(st, &format!("{prefix}.weight"));
            let (_, b) = f32s(st, &format!("{prefix}.bias"));
            let (rows, cols) = (shape[0], shape[1]);
            assert_eq!(cols, h.len(), "{prefix}: [out, in]");
            (0..rows)
                .map(|j| b[j] + (0..cols).map(|i| w[j * cols + i] * h[i]).sum::<f64>())
                .collect()
        };
        let mut i = 0;
        while st.tensor(&format!("actor.{i}.weight")).is_ok() {
            h = affine(&format!("actor.{i}"), &h)
                .into_iter()
                .map(f64::tanh)
                .collect();
            i += 1;
        }
        affine("actor.out", &h)
    }

    fn check_reproduces_actions(bundle: &PolicyBundle) {
        let (bytes, _) = to_safetensors(bundle, EnvId::BipedalWalker).expect("export");
        let st = SafeTensors::deserialize(&bytes).expect("valid safetensors");
        let mut rng = rng_from_seed(3, 1);
        let mut raw = vec![0.0f32; 24];
        let (mut obs, mut cache, mut actions) = (vec![0.0; 24], PolicyCache::default(), vec![]);
        let mut max_diff = 0.0f64;
        for _ in 0..20 {
            fill_standard_normal(&mut rng, &mut raw);
            // Some observations beyond the clip bound, as a fall or a spike produces.
            for r in raw.iter_mut() {
                *r *= 4.0;
            }
            match &bundle.obs_norm {
                Some(n) => n.normalize(&raw, &mut obs).expect("shape"),
                None => obs.copy_from_slice(&raw),
            }
            bundle
                .policy
                .act_deterministic(&obs, &mut cache, &mut actions)
                .expect("shape");
            let want = act_from_file(&st, &raw);
            assert_eq!(want.len(), 4);
            for (a, w) in actions.iter().zip(&want) {
                max_diff = max_diff.max((f64::from(*a) - w).abs());
            }
            assert!(actions.iter().any(|a| a.abs() > 0.1), "{actions:?}");
        }
        assert!(max_diff < 1e-5, "max difference {max_diff}");
    }

    #[test]
    fn the_file_alone_reproduces_the_deterministic_actions() {
        check_reproduces_actions(&bundle(vec![64, 64], true));
        check_reproduces_actions(&bundle(vec![32, 16, 8], true));
        check_reproduces_actions(&bundle(vec![64, 64], false));
    }

    #[test]
    fn tensor_names_shapes_and_metadata_are_as_documented() {
        let b = bundle(vec![64, 32], true);
        let (bytes, names) = to_safetensors(&b, EnvId::BipedalWalker).expect("export");
        let expected = [
            ("actor.0.weight", vec![64, 24]),
            ("actor.0.bias", vec![64]),
            ("actor.1.weight", vec![32, 64]),
            ("actor.1.bias", vec![32]),
            ("actor.out.weight", vec![4, 32]),
            ("actor.out.bias", vec![4]),
            ("log_std", vec![4]),
            ("obs_norm.mean", vec![24]),
            ("obs_norm.var", vec![24]),
            ("obs_norm.clip", vec![1]),
            ("obs_norm.epsilon", vec![1]),
        ];
        let want: Vec<&str> = expected.iter().map(|(n, _)| *n).collect();
        assert_eq!(names, want);
        let st = SafeTensors::deserialize(&bytes).expect("valid safetensors");
        assert_eq!(st.len(), expected.len(), "no critic, no return statistics");
        for (name, shape) in &expected {
            assert_eq!(&f32s(&st, name).0, shape, "{name}");
        }
        let log_std = b
            .policy
            .log_std()
            .iter()
            .map(|&v| f64::from(v))
            .collect::<Vec<_>>();
        assert_eq!(f32s(&st, "log_std").1, log_std);
        assert_eq!(f32s(&st, "obs_norm.clip").1, [5.0]);
        let (_, meta) = SafeTensors::read_metadata(&bytes).expect("header");
        let meta = meta.metadata().clone().expect("__metadata__");
        assert_eq!(meta["format"], EXPORT_FORMAT);
        assert_eq!(meta["env_id"], "BipedalWalker-v3");
        assert_eq!(meta["version"], "42");
        assert_eq!(meta["activation"], "tanh");
        assert_eq!(meta["obs_dim"], "24");
        assert_eq!(meta["act_dim"], "4");
        assert_eq!(meta["hidden"], "64,32");
        assert_eq!(meta["obs_norm"], "running");
        assert!(meta["forward"].contains("sqrt(obs_norm.var + obs_norm.epsilon)"));
        // The same policy gives the same bytes.
        assert_eq!(
            to_safetensors(&b, EnvId::BipedalWalker).expect("export").0,
            bytes
        );
        // Without normalisation the statistics are the identity.
        let (bytes, _) =
            to_safetensors(&bundle(vec![8], false), EnvId::BipedalWalker).expect("export");
        let st = SafeTensors::deserialize(&bytes).expect("valid safetensors");
        assert_eq!(f32s(&st, "obs_norm.var").1, vec![1.0; 24]);
        assert_eq!(f32s(&st, "obs_norm.clip").1, [f64::INFINITY]);
    }

    #[test]
    fn export_writes_the_file_and_names_a_bad_path() {
        let dir = std::env::temp_dir().join(format!("stride-export-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("policy.safetensors");
        let b = bundle(vec![64, 64], true);
        let summary = export_safetensors(&b, EnvId::BipedalWalker, &path).expect("export");
        let bytes = std::fs::read(&path).expect("written");
        assert_eq!(summary.bytes, bytes.len() as u64);
        assert_eq!(summary.tensors.len(), 11);
        assert_eq!(
            bytes,
            to_safetensors(&b, EnvId::BipedalWalker).expect("export").0
        );
        let bad = dir.join("no-such-dir").join("policy.safetensors");
        let err =
            export_safetensors(&b, EnvId::BipedalWalker, &bad).expect_err("missing directory");
        // A walker policy is no lander policy.
        let err_env = to_safetensors(&b, EnvId::LunarLanderContinuous).expect_err("24x4 on 8x2");
        assert!(
            err_env.to_string().contains("LunarLanderContinuous-v3 8x2"),
            "{err_env}"
        );
        assert!(err.to_string().contains("no-such-dir"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
