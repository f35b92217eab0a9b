//! [`Batch`]: the flat training samples the PPO update consumes, as the
//! [`BatchAssembler`](super::BatchAssembler) fills them.

use crate::error::Error;

/// Training samples with their advantages and returns, one row per env step. Row order does
/// not matter to the update (it shuffles).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Observations as the policy saw them (normalised), `len × obs_dim`.
    pub obs: Vec<f32>,
    /// Raw Gaussian samples that were taken (before the env's clipping), `len × act_dim`.
    pub actions: Vec<f32>,
    /// `log π_prox(action | obs)` of the raw sample: the proximal policy the update's ratio
    /// and clip are taken against, i.e. the policy at the start of the update. For a sample
    /// acted by that same version it is the actor's own log-prob.
    pub log_probs: Vec<f32>,
    /// The sample's importance weight in the loss, `min(ρ̄, π_prox / μ)` with μ the policy
    /// that acted: 1 for a sample acted by the proximal policy itself.
    pub weights: Vec<f32>,
    /// `V_old(obs)` at collection time.
    pub values: Vec<f32>,
    /// GAE advantages.
    pub advantages: Vec<f32>,
    /// Value targets (`advantage + value`).
    pub returns: Vec<f32>,
}

impl Batch {
    /// An empty batch for the given widths.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_dim,
            act_dim,
            ..Self::default()
        }
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.log_probs.len()
    }

    /// Whether the batch holds no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks that every column has one entry (or row) per sample.
    pub fn validate(&self) -> Result<(), Error> {
        let n = self.len();
        for (what, got, want) in [
            ("obs", self.obs.len(), n * self.obs_dim),
            ("actions", self.actions.len(), n * self.act_dim),
            ("weights", self.weights.len(), n),
            ("values", self.values.len(), n),
            ("advantages", self.advantages.len(), n),
            ("returns", self.returns.len(), n),
        ] {
            if got != want {
                return Err(Error::BadBatch(format!(
                    "{what} has {got} entries, {n} samples need {want}"
                )));
            }
        }
        Ok(())
    }
}
