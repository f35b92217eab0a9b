//! Gymnasium's recorded LunarLanderContinuous-v3 data (by
//! `tools/gym-reference/record_lander.py`, in `common/data/gym-reference/lander/`) and its
//! replay on stride's lander: the same seed, the same actions, step by step.

use std::path::{Path, PathBuf};

use super::{LanderConfig, LunarLander};
use crate::Error;
use crate::env::Env;
use crate::env::reference::RecordedRuns;

/// The folder of the recorded lander data inside this repository.
pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/gym-reference/lander")
}

/// The state after reset (row 0) or after a step, in the recording's column order.
#[derive(Debug, Clone, PartialEq)]
pub struct LanderRow {
    /// The action of this step (zeros for the reset row).
    pub action: [f32; 2],
    /// Lander, leg(−1), leg(+1): origin x, y, angle, vx, vy, ω.
    pub bodies: [[f32; 6]; 3],
    /// The observation.
    pub obs: [f32; 8],
    /// The step's reward.
    pub reward: f32,
    /// The episode ended by itself.
    pub terminated: bool,
    /// Whether the lander was awake after the step.
    pub awake: bool,
}

/// One recorded run: a fresh env reset with `seed`, then the recorded actions.
#[derive(Debug, Clone, PartialEq)]
pub struct LanderTrace {
    /// Reset seed.
    pub seed: u64,
    /// Name of the action script.
    pub script: String,
    /// Row 0 after reset, row k after step k.
    pub rows: Vec<LanderRow>,
}

/// The column names of a row, in [`LanderRow`]'s order.
fn columns() -> Vec<String> {
    let mut c = vec!["a0".to_owned(), "a1".to_owned()];
    for body in ["lander", "leg0", "leg1"] {
        for q in ["x", "y", "angle", "vx", "vy", "w"] {
            c.push(format!("{body}_{q}"));
        }
    }
    c.extend((0..8).map(|k| format!("obs{k}")));
    c.extend(["reward", "terminated", "truncated", "awake"].map(String::from));
    c
}

fn row_of(v: &[f32]) -> LanderRow {
    LanderRow {
        action: [v[0], v[1]],
        bodies: std::array::from_fn(|b| std::array::from_fn(|q| v[2 + 6 * b + q])),
        obs: std::array::from_fn(|k| v[20 + k]),
        reward: v[28],
        terminated: v[29] != 0.0,
        awake: v[31] != 0.0,
    }
}

/// Reads `traces.json` and `traces.f32` from `dir`.
pub fn load_traces(dir: &Path) -> Result<Vec<LanderTrace>, Error> {
    let recorded = RecordedRuns::read(dir)?;
    if recorded.columns != columns() {
        return Err(Error::BadReference(format!(
            "lander traces in {}: columns {:?}, expected {:?}",
            dir.display(),
            recorded.columns,
            columns()
        )));
    }
    Ok(recorded
        .runs
        .into_iter()
        .map(|(seed, script, rows)| LanderTrace {
            seed,
            script,
            rows: rows.iter().map(|r| row_of(r)).collect(),
        })
        .collect())
}

/// The same row read off stride's lander.
pub fn observe_row(
    env: &LunarLander,
    action: [f32; 2],
    reward: f32,
    terminated: bool,
) -> LanderRow {
    let scene = env.scene();
    let mut bodies = [[0.0; 6]; 3];
    let states = std::iter::once(scene.lander()).chain(scene.legs());
    for (row, s) in bodies.iter_mut().zip(states) {
        *row = [
            s.position.0,
            s.position.1,
            s.angle,
            s.linvel.0,
            s.linvel.1,
            s.angvel,
        ];
    }
    LanderRow {
        action,
        bodies,
        obs: std::array::from_fn(|k| env.observation()[k]),
        reward,
        terminated,
        awake: scene.is_awake(),
    }
}

/// Replays a trace's actions on a fresh lander reset with its seed, until the trace or the
/// episode ends.
pub fn replay(trace: &LanderTrace) -> Vec<LanderRow> {
    let mut env = LunarLander::new(LanderConfig::continuous());
    env.reset(trace.seed);
    let mut rows = vec![observe_row(&env, [0.0; 2], 0.0, false)];
    for row in &trace.rows[1..] {
        let Ok(step) = env.step(&row.action) else {
            break;
        };
        rows.push(observe_row(&env, row.action, step.reward, step.terminated));
        if step.terminated || step.truncated {
            break;
        }
    }
    rows
}

/// Reads `random_policy.json`: `(seed, return, length, at rest)` per episode.
pub fn load_random_policy(dir: &Path) -> Result<Vec<(u64, f64, u32, bool)>, Error> {
    let bad = |why: String| Error::BadReference(format!("random_policy.json: {why}"));
    let text =
        std::fs::read_to_string(dir.join("random_policy.json")).map_err(|e| bad(e.to_string()))?;
    let meta: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    meta["episodes"]
        .as_array()
        .ok_or_else(|| bad("no episodes".into()))?
        .iter()
        .map(|e| {
            Ok((
                e["seed"].as_u64().ok_or_else(|| bad("seed".into()))?,
                e["return"].as_f64().ok_or_else(|| bad("return".into()))?,
                e["length"].as_u64().ok_or_else(|| bad("length".into()))? as u32,
                e["at_rest"]
                    .as_bool()
                    .ok_or_else(|| bad("at_rest".into()))?,
            ))
        })
        .collect()
}

/// Actions drawn per episode by the random-policy protocol (a block of 1000 × 2).
const RANDOM_BLOCK: usize = 1000;

/// The random-policy protocol of `record_lander.py` on stride's lander: one NumPy stream,
/// `default_rng(0)`; episode `k` (reset seed `k`) takes the `k`-th block of 1000 × 2
/// `uniform(-1, 1)` draws as f32. Returns `(return, length, at rest)` of episodes
/// `0..episodes`.
pub fn random_policy(episodes: u64) -> Vec<(f64, u32, bool)> {
    let mut rng = crate::env::np_random::NpRandom::from_seed(0);
    let mut env = LunarLander::new(LanderConfig::continuous());
    (0..episodes)
        .map(|seed| {
            let block: Vec<f32> = (0..RANDOM_BLOCK * 2)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            env.reset(seed);
            let mut total = 0.0;
            loop {
                let k = env.steps() as usize % RANDOM_BLOCK;
                let Ok(step) = env.step(&block[2 * k..2 * k + 2]) else {
                    unreachable!("a running episode accepts a finite action");
                };
                total += f64::from(step.reward);
                if step.terminated || step.truncated {
                    return (total, env.steps(), !env.scene().is_awake());
                }
            }
        })
        .collect()
}
