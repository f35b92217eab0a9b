//! `train-summary.json`: what each session of `stride train` or `stride train-serial` in a
//! run directory trained and how long it took, the figures of its `time split:` line, so that
//! a kept run records its wall time.
//!
//! ```json
//! { "sessions": [ { "command": "train", "resumed_at_env_steps": 0, "env_steps": 5046272,
//!                   "wall_seconds": 48.0, "steps_per_second": 105127.0, "actors": 2 } ] }
//! ```
//!
//! A run started from a trained policy (`--init-from`) says so beside its sessions, as its
//! checkpoints do (so a resumed or crashed first session does not lose it):
//! `"started_from": { "path": "runs/v3/checkpoints/best.ckpt", "keep_optimizer": false }`.
//!
//! A fresh run has one session; a resumed run appends one per session. A session that
//! starts at or before where a recorded one started (a resume from an older checkpoint, whose
//! later work the run no longer holds) replaces those recorded sessions.

use std::path::Path;

use serde::{Deserialize, Serialize};
use stride_learner::runs::StartedFrom;
use stride_learner::runs::checkpoint::write_atomically;

use super::{ResultsError, read_text};

/// One session of training in a run directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainSession {
    /// The command that trained: `train` or `train-serial`.
    pub command: String,
    /// The run's env steps when the session started (0 for a fresh run).
    pub resumed_at_env_steps: u64,
    /// Env steps this session trained (what the learner's count grew by).
    pub env_steps: u64,
    /// Wall seconds of the session's training, as its time-split line gives them.
    pub wall_seconds: f64,
    /// `env_steps / wall_seconds`.
    pub steps_per_second: f64,
    /// Actor processes of a `stride train` session; `null` for `train-serial` (one process).
    pub actors: Option<usize>,
}

impl TrainSession {
    /// The run's env steps when the session ended.
    pub fn end_env_steps(&self) -> u64 {
        self.resumed_at_env_steps + self.env_steps
    }
}

/// The sessions of a run, oldest first.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainSummary {
    /// Every recorded session.
    pub sessions: Vec<TrainSession>,
    /// The trained policy the run started from (its checkpoints' record); absent for a run
    /// started at random and in files written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub started_from: Option<StartedFrom>,
}

impl TrainSummary {
    /// Reads `path`; `Ok(None)` when there is no such file.
    pub fn read(path: &Path) -> Result<Option<Self>, ResultsError> {
        if !path.exists() {
            return Ok(None);
        }
        let text = read_text(path)?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| ResultsError::Bad {
                path: path.to_path_buf(),
                what: format!("not a train summary: {e}"),
            })
    }

    /// Adds `session` to the summary at `path` (created if missing), dropping recorded
    /// sessions that started at or after it, sets the run's `started_from`, and writes it
    /// back atomically.
    pub fn record(
        path: &Path,
        session: TrainSession,
        started_from: Option<StartedFrom>,
    ) -> Result<Self, ResultsError> {
        let mut summary = Self::read(path)?.unwrap_or_default();
        summary.started_from = started_from;
        summary
            .sessions
            .retain(|s| s.resumed_at_env_steps < session.resumed_at_env_steps);
        summary.sessions.push(session);
        let mut text = serde_json::to_string_pretty(&summary).expect("a summary serialises");
        text.push('\n');
        write_atomically(path, text.as_bytes())?;
        Ok(summary)
    }

    /// The run's env steps at the end of the last session (`None` without sessions).
    pub fn run_env_steps(&self) -> Option<u64> {
        self.sessions.last().map(TrainSession::end_env_steps)
    }

    /// Env steps trained, summed over the sessions.
    pub fn env_steps(&self) -> u64 {
        self.sessions.iter().map(|s| s.env_steps).sum()
    }

    /// Wall seconds, summed over the sessions.
    pub fn wall_seconds(&self) -> f64 {
        self.sessions.iter().map(|s| s.wall_seconds).sum()
    }

    /// Env steps trained per wall second over all sessions (`None` without wall time).
    pub fn steps_per_second(&self) -> Option<f64> {
        let wall = self.wall_seconds();
        (wall > 0.0).then(|| self.env_steps() as f64 / wall)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(resumed_at: u64, steps: u64, wall: f64) -> TrainSession {
        TrainSession {
            command: "train".to_string(),
            resumed_at_env_steps: resumed_at,
            env_steps: steps,
            wall_seconds: wall,
            steps_per_second: steps as f64 / wall,
            actors: Some(2),
        }
    }

    #[test]
    fn sessions_accumulate_and_a_resume_from_an_older_point_replaces_later_ones() {
        let dir = std::env::temp_dir().join(format!("stride-summary-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("train-summary.json");
        std::fs::remove_file(&path).ok();
        assert_eq!(TrainSummary::read(&path).expect("absent"), None);
        TrainSummary::record(&path, session(0, 1000, 10.0), None).expect("first");
        let two = TrainSummary::record(&path, session(1000, 3000, 20.0), None).expect("second");
        assert_eq!(two.sessions.len(), 2);
        assert_eq!((two.env_steps(), two.run_env_steps()), (4000, Some(4000)));
        assert_eq!(two.wall_seconds(), 30.0);
        assert_eq!(two.steps_per_second(), Some(4000.0 / 30.0));
        // Resumed again from 1000 (the second session's checkpoints were lost).
        let again = TrainSummary::record(&path, session(1000, 500, 5.0), None).expect("third");
        assert_eq!(again.sessions.len(), 2);
        assert_eq!(again.run_env_steps(), Some(1500));
        assert_eq!(TrainSummary::read(&path).expect("reads"), Some(again));
        let text = std::fs::read_to_string(&path).expect("text");
        assert!(text.contains("\"wall_seconds\": 10.0"), "{text}");
        assert!(!text.contains("started_from"), "{text}");
        // A run started from a trained policy says so, and a file without it still reads.
        let from = StartedFrom::new(Path::new("runs/v3/checkpoints/best.ckpt"), true);
        let fine_tuned = TrainSummary::record(&path, session(1500, 500, 5.0), Some(from.clone()))
            .expect("fourth");
        assert_eq!(fine_tuned.started_from.as_ref(), Some(&from));
        let text = std::fs::read_to_string(&path).expect("text");
        assert!(
            text.contains("\"path\": \"runs/v3/checkpoints/best.ckpt\""),
            "{text}"
        );
        assert_eq!(TrainSummary::read(&path).expect("reads"), Some(fine_tuned));
        std::fs::write(&path, "{\"sessions\": 3}").expect("write");
        let err = TrainSummary::read(&path).expect_err("bad");
        assert!(err.to_string().contains("not a train summary"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
