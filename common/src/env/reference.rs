//! Gymnasium reference traces (recorded by `tools/gym-reference/record.py` into
//! `common/data/gym-reference/`) and their replay on stride's walker: the same seed, the same
//! actions, step by step, and the errors between the two (docs/env-fidelity.md).

use std::path::{Path, PathBuf};

use super::walker::{BipedalWalker, WalkerConfig};
use super::{ACT_DIM, Env, OBS_DIM, Step};
use crate::Error;

/// The folder of the recorded data inside this repository.
pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/gym-reference")
}

/// One body's state: origin `(x, y)`, angle, centre-of-mass velocity `(vx, vy)`, angular
/// velocity.
pub type BodyRow = [f32; 6];

/// The state after reset (row 0) or after a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    /// The action of this step (zeros for the reset row).
    pub action: [f32; ACT_DIM],
    /// Hull, upper(−1), lower(−1), upper(+1), lower(+1).
    pub bodies: [BodyRow; 5],
    /// Joint angle and speed, `[hip0, knee0, hip1, knee1]`, Box2D's convention.
    pub joints: [(f32, f32); 4],
    /// The observation.
    pub obs: [f32; OBS_DIM],
    /// The step's reward.
    pub reward: f32,
    /// The episode ended by itself.
    pub terminated: bool,
}

/// One recorded run: a fresh env reset with `seed`, then the recorded actions.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// Reset seed.
    pub seed: u64,
    /// Name of the action script (`zero`, `constant`, `sine`, `random`, `stand`, `gait`).
    pub script: String,
    /// Row 0 after reset, row k after step k.
    pub rows: Vec<TraceRow>,
}

/// The runs of a recording: `traces.json` (column names, and each run's seed, script, row
/// count and offset) with `traces.f32` (the rows, little-endian f32), as `record.py` and
/// `record_lander.py` write them.
pub(crate) struct RecordedRuns {
    /// Column names, in row order.
    pub columns: Vec<String>,
    /// `(seed, script, rows)` per run, each row `columns.len()` values.
    pub runs: Vec<(u64, String, Vec<Vec<f32>>)>,
}

impl RecordedRuns {
    /// Reads the recording in `dir`.
    pub fn read(dir: &Path) -> Result<RecordedRuns, Error> {
        let bad = |why: String| Error::BadReference(format!("traces in {}: {why}", dir.display()));
        let meta_text = std::fs::read_to_string(dir.join("traces.json"))
            .map_err(|e| bad(format!("traces.json: {e}")))?;
        let meta: serde_json::Value =
            serde_json::from_str(&meta_text).map_err(|e| bad(format!("traces.json: {e}")))?;
        let columns: Vec<String> = meta["columns"]
            .as_array()
            .ok_or_else(|| bad("no column list".into()))?
            .iter()
            .filter_map(|c| c.as_str().map(str::to_owned))
            .collect();
        let bytes =
            std::fs::read(dir.join("traces.f32")).map_err(|e| bad(format!("traces.f32: {e}")))?;
        let values: Vec<f32> = bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let width = columns.len();
        let runs = meta["runs"]
            .as_array()
            .ok_or_else(|| bad("no run list".into()))?
            .iter()
            .map(|run| {
                let field = |k: &str| {
                    run[k]
                        .as_u64()
                        .ok_or_else(|| bad(format!("run without {k}")))
                };
                let (offset, count) = (field("offset")? as usize, field("rows")? as usize);
                let end = (offset + count) * width;
                if end > values.len() {
                    return Err(bad("traces.f32 is shorter than traces.json says".into()));
                }
                let rows = values[offset * width..end]
                    .chunks_exact(width)
                    .map(<[f32]>::to_vec)
                    .collect();
                let script = run["script"].as_str().unwrap_or("?").to_owned();
                Ok((field("seed")?, script, rows))
            })
            .collect::<Result<_, Error>>()?;
        Ok(RecordedRuns { columns, runs })
    }

    /// The position of column `name`.
    pub fn column(&self, name: &str) -> Result<usize, Error> {
        self.columns
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| Error::BadReference(format!("traces have no column {name}")))
    }
}

/// Reads `traces.json` and `traces.f32` from `dir`.
pub fn load_traces(dir: &Path) -> Result<Vec<Trace>, Error> {
    let recorded = RecordedRuns::read(dir)?;
    let col = |name: &str| recorded.column(name);
    let action: Vec<usize> = (0..ACT_DIM)
        .map(|k| col(&format!("a{k}")))
        .collect::<Result<_, _>>()?;
    let mut body_cols = Vec::new();
    for body in ["hull", "upper0", "lower0", "upper1", "lower1"] {
        for q in ["x", "y", "angle", "vx", "vy", "w"] {
            body_cols.push(col(&format!("{body}_{q}"))?);
        }
    }
    let mut joint_cols = Vec::new();
    for k in 0..4 {
        joint_cols.push((
            col(&format!("joint{k}_angle"))?,
            col(&format!("joint{k}_speed"))?,
        ));
    }
    let obs_cols: Vec<usize> = (0..OBS_DIM)
        .map(|i| col(&format!("obs{i}")))
        .collect::<Result<_, _>>()?;
    let (reward, terminated) = (col("reward")?, col("terminated")?);
    Ok(recorded
        .runs
        .into_iter()
        .map(|(seed, script, rows)| Trace {
            seed,
            script,
            rows: rows
                .iter()
                .map(|r| TraceRow {
                    action: std::array::from_fn(|k| r[action[k]]),
                    bodies: std::array::from_fn(|b| {
                        std::array::from_fn(|q| r[body_cols[6 * b + q]])
                    }),
                    joints: std::array::from_fn(|k| (r[joint_cols[k].0], r[joint_cols[k].1])),
                    obs: std::array::from_fn(|i| r[obs_cols[i]]),
                    reward: r[reward],
                    terminated: r[terminated] != 0.0,
                })
                .collect(),
        })
        .collect())
}

/// The same row read off stride's walker.
pub fn observe_row(
    env: &BipedalWalker,
    action: [f32; ACT_DIM],
    reward: f32,
    terminated: bool,
) -> TraceRow {
    let scene = env.scene();
    let body = |s: super::scene::BodyState| -> BodyRow {
        [
            s.position.0,
            s.position.1,
            s.angle,
            s.linvel.0,
            s.linvel.1,
            s.angvel,
        ]
    };
    let legs = scene.legs();
    let mut bodies = [body(scene.hull()); 5];
    for (k, leg) in legs.into_iter().enumerate() {
        bodies[k + 1] = body(leg);
    }
    // The hull angle as the observation reports it (unwrapped).
    bodies[0][2] = env.observation()[0];
    TraceRow {
        action,
        bodies,
        joints: scene.joints(),
        obs: std::array::from_fn(|k| env.observation()[k]),
        reward,
        terminated,
    }
}

/// Replays a trace's actions open-loop on a fresh stride walker with the same seed; stops
/// where the trace stops or where stride's episode ends.
pub fn replay(trace: &Trace, config: WalkerConfig) -> Vec<TraceRow> {
    let mut env = BipedalWalker::new(config);
    env.reset(trace.seed);
    let mut rows = vec![observe_row(&env, [0.0; ACT_DIM], 0.0, false)];
    for row in &trace.rows[1..] {
        // Recorded actions are finite.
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

/// Resets `env` with `seed` and steps it with zero action until the episode ends; returns
/// the number of steps and the last step (a zero-action walker collapses: the hull touches
/// down and the episode ends with the fall reward).
pub fn zero_action_episode(env: &mut BipedalWalker, seed: u64) -> (u32, Step) {
    env.reset(seed);
    let mut steps = 0;
    loop {
        steps += 1;
        // A zero action is always valid, and the loop stops at the episode's end.
        let Ok(step) = env.step(&[0.0; ACT_DIM]) else {
            unreachable!("a zero action on a running episode is accepted")
        };
        if step.terminated || step.truncated {
            return (steps, step);
        }
    }
}

/// Largest absolute errors over a range of steps, and the share of equal contact flags.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Divergence {
    /// Steps compared (both runs still going).
    pub steps: usize,
    /// Hull angle, rad.
    pub hull_angle: f32,
    /// Any of the four joint angles, rad.
    pub joint_angle: f32,
    /// Hull origin height, m.
    pub hull_y: f32,
    /// Contact-flag pairs `(equal, compared)` over (step, leg).
    pub contacts: (usize, usize),
}

impl Divergence {
    /// Share of equal contact flags.
    pub fn contact_agreement(&self) -> f64 {
        if self.contacts.1 == 0 {
            1.0
        } else {
            self.contacts.0 as f64 / self.contacts.1 as f64
        }
    }

    /// The worst of both (maxima, summed flag counts).
    pub fn merge(self, other: Divergence) -> Divergence {
        Divergence {
            steps: self.steps + other.steps,
            hull_angle: self.hull_angle.max(other.hull_angle),
            joint_angle: self.joint_angle.max(other.joint_angle),
            hull_y: self.hull_y.max(other.hull_y),
            contacts: (
                self.contacts.0 + other.contacts.0,
                self.contacts.1 + other.contacts.1,
            ),
        }
    }
}

/// The divergence of `ours` from `theirs` over steps `1..=last` (row 0, the reset, is
/// included as step 0 when `first` is 0).
pub fn divergence(theirs: &[TraceRow], ours: &[TraceRow], first: usize, last: usize) -> Divergence {
    let mut d = Divergence::default();
    for k in first..=last.min(theirs.len() - 1).min(ours.len() - 1) {
        let (g, s) = (&theirs[k], &ours[k]);
        d.steps += 1;
        d.hull_angle = d.hull_angle.max((g.obs[0] - s.obs[0]).abs());
        for j in 0..4 {
            d.joint_angle = d.joint_angle.max((g.joints[j].0 - s.joints[j].0).abs());
        }
        d.hull_y = d.hull_y.max((g.bodies[0][1] - s.bodies[0][1]).abs());
        for i in [8, 13] {
            d.contacts.0 += usize::from(g.obs[i] == s.obs[i]);
            d.contacts.1 += 1;
        }
    }
    d
}

/// Gymnasium's random-policy episodes (`random_policy.json`) of BipedalWalker-v3, or with
/// `hardcore` of BipedalWalkerHardcore-v3: per reset seed, the return and the length.
pub fn load_random_policy(dir: &Path, hardcore: bool) -> Result<Vec<(u64, f64, u32)>, Error> {
    let bad = |why: String| Error::BadReference(format!("random_policy.json: {why}"));
    let text =
        std::fs::read_to_string(dir.join("random_policy.json")).map_err(|e| bad(e.to_string()))?;
    let data: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    data[if hardcore { "hardcore" } else { "normal" }]
        .as_array()
        .ok_or_else(|| bad("no episodes".into()))?
        .iter()
        .map(|e| {
            Ok((
                e["seed"].as_u64().ok_or_else(|| bad("seed".into()))?,
                e["return"].as_f64().ok_or_else(|| bad("return".into()))?,
                e["length"].as_u64().ok_or_else(|| bad("length".into()))? as u32,
            ))
        })
        .collect()
}

/// Actions drawn per episode by the random-policy protocol (a block of 1600 × 4, used or not).
const RANDOM_BLOCK: usize = 1600;

/// The random-policy protocol of `record.py` on stride's walker: one NumPy stream,
/// `default_rng(0)`; episode `k` (reset seed `k`) takes the `k`-th block of 1600 × 4
/// `uniform(-1, 1)` draws as f32, so both simulators see the same actions. Returns the
/// return and length of episodes `0..episodes`.
pub fn random_policy(config: WalkerConfig, episodes: u64) -> Vec<(f64, u32)> {
    let mut rng = super::np_random::NpRandom::from_seed(0);
    let mut env = BipedalWalker::new(config);
    (0..episodes)
        .map(|seed| {
            let block: Vec<f32> = (0..RANDOM_BLOCK * ACT_DIM)
                .map(|_| rng.uniform(-1.0, 1.0) as f32)
                .collect();
            env.reset(seed);
            let (mut total, mut length) = (0.0f64, 0u32);
            loop {
                let t = length as usize % RANDOM_BLOCK;
                // Draws from [-1, 1) are valid actions.
                let Ok(step) = env.step(&block[t * ACT_DIM..(t + 1) * ACT_DIM]) else {
                    break;
                };
                total += f64::from(step.reward);
                length += 1;
                if step.terminated || step.truncated {
                    break;
                }
            }
            (total, length)
        })
        .collect()
}
