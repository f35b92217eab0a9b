//! Conversions between the generated messages and stride-common's domain types. The only
//! place where `pb` types meet domain types; nothing generated leaks past this crate's API
//! except through these functions.

use stride_common::env::{EnvConfig, EnvId, Outcome, Randomization, UnknownEnv, Variation};
use stride_common::rollout::{EpisodeSummary, FinalObservation, Fragment, FragmentError};

use crate::pb;

impl From<&EnvConfig> for pb::EnvSpec {
    fn from(env: &EnvConfig) -> Self {
        pb::EnvSpec {
            env_id: env.id.name().to_owned(),
            max_episode_steps: env.time_limit(),
            obs_dim: env.id.obs_dim() as u32,
            act_dim: env.id.act_dim() as u32,
        }
    }
}

/// Why an `EnvSpec` names no env this crate can run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EnvSpecError {
    /// The id is not registered here.
    #[error(transparent)]
    Unknown(#[from] UnknownEnv),
    /// The widths contradict the id.
    #[error("env {id} has {obs} observations and {act} actions, the spec says {got_obs} and {got_act}", obs = id.obs_dim(), act = id.act_dim())]
    Widths {
        /// The env.
        id: EnvId,
        /// The spec's observation width.
        got_obs: u32,
        /// The spec's action width.
        got_act: u32,
    },
}

impl TryFrom<&pb::EnvSpec> for EnvConfig {
    type Error = EnvSpecError;
    /// The env of a spec; a time limit of 0 means the env's own.
    fn try_from(spec: &pb::EnvSpec) -> Result<EnvConfig, EnvSpecError> {
        let id: EnvId = spec.env_id.parse()?;
        if (spec.obs_dim as usize, spec.act_dim as usize) != (id.obs_dim(), id.act_dim()) {
            return Err(EnvSpecError::Widths {
                id,
                got_obs: spec.obs_dim,
                got_act: spec.act_dim,
            });
        }
        Ok(EnvConfig {
            id,
            max_episode_steps: (spec.max_episode_steps > 0).then_some(spec.max_episode_steps),
        })
    }
}

impl From<Outcome> for pb::Outcome {
    fn from(o: Outcome) -> Self {
        match o {
            Outcome::Fell => pb::Outcome::Fell,
            Outcome::Finished => pb::Outcome::Finished,
            Outcome::TimeLimit => pb::Outcome::TimeLimit,
        }
    }
}

/// Turns a domain fragment into its wire form.
pub fn fragment_to_pb(f: &Fragment) -> pb::RolloutFragment {
    pb::RolloutFragment {
        actor_id: f.actor_id,
        sequence: f.sequence,
        policy_version: f.policy_version,
        num_envs: f.num_envs as u32,
        num_steps: f.num_steps as u32,
        observations: f.observations.clone(),
        actions: f.actions.clone(),
        log_probs: f.log_probs.clone(),
        rewards: f.rewards.clone(),
        terminated: f.terminated.clone(),
        truncated: f.truncated.clone(),
        final_observations: f
            .final_observations
            .iter()
            .map(|o| pb::FinalObservation {
                step: o.step as u32,
                env: o.env as u32,
                observation: o.observation.clone(),
            })
            .collect(),
        bootstrap_observations: f.bootstrap_observations.clone(),
        episodes: f
            .episodes
            .iter()
            .map(|e| pb::EpisodeSummary {
                env: e.env as u32,
                seed: e.seed,
                episode_return: e.episode_return,
                length: e.length,
                outcome: pb::Outcome::from(e.outcome) as i32,
                final_x: e.final_x,
            })
            .collect(),
        slots: f.slots.clone(),
        env_frames: f.env_frames,
    }
}

/// Turns a wire fragment into the domain type. Only what cannot be represented is refused here
/// (an unknown outcome value); shapes and values are checked by [`Fragment::validate`].
pub fn fragment_from_pb(m: pb::RolloutFragment) -> Result<Fragment, FragmentError> {
    let episodes = m
        .episodes
        .iter()
        .map(|e| {
            let outcome = match pb::Outcome::try_from(e.outcome) {
                Ok(pb::Outcome::Fell) => Outcome::Fell,
                Ok(pb::Outcome::Finished) => Outcome::Finished,
                Ok(pb::Outcome::TimeLimit) => Outcome::TimeLimit,
                _ => {
                    return Err(FragmentError::BadShape(format!(
                        "episode outcome {} is not one of FELL, FINISHED, TIME_LIMIT",
                        e.outcome
                    )));
                }
            };
            Ok(EpisodeSummary {
                env: e.env as usize,
                seed: e.seed,
                episode_return: e.episode_return,
                length: e.length,
                outcome,
                final_x: e.final_x,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Fragment {
        actor_id: m.actor_id,
        sequence: m.sequence,
        policy_version: m.policy_version,
        num_envs: m.num_envs as usize,
        num_steps: m.num_steps as usize,
        observations: m.observations,
        actions: m.actions,
        log_probs: m.log_probs,
        rewards: m.rewards,
        terminated: m.terminated,
        truncated: m.truncated,
        final_observations: m
            .final_observations
            .into_iter()
            .map(|o| FinalObservation {
                step: o.step as usize,
                env: o.env as usize,
                observation: o.observation,
            })
            .collect(),
        bootstrap_observations: m.bootstrap_observations,
        episodes,
        slots: m.slots,
        env_frames: m.env_frames,
    })
}

impl From<&Variation> for pb::EnvVariation {
    fn from(v: &Variation) -> Self {
        pb::EnvVariation {
            difficulty: v.difficulty,
            mass: v.randomize.mass,
            friction: v.randomize.friction,
            torque: v.randomize.torque,
        }
    }
}

impl From<&pb::EnvVariation> for Variation {
    fn from(m: &pb::EnvVariation) -> Self {
        Variation {
            difficulty: m.difficulty,
            randomize: Randomization {
                mass: m.mass,
                friction: m.friction,
                torque: m.torque,
            },
        }
    }
}

/// Splits a policy bundle's bytes into weight chunks of at most `chunk_size` bytes, each
/// carrying the training `variation` the version is acted with.
pub fn weights_to_chunks(
    version: u64,
    bundle: &[u8],
    chunk_size: usize,
    variation: &Variation,
) -> Vec<pb::WeightsChunk> {
    let chunk_size = chunk_size.max(1);
    let count = bundle.len().div_ceil(chunk_size).max(1);
    (0..count)
        .map(|i| pb::WeightsChunk {
            version,
            chunk_index: i as u32,
            chunk_count: count as u32,
            total_bytes: bundle.len() as u64,
            data: bundle
                [(i * chunk_size).min(bundle.len())..((i + 1) * chunk_size).min(bundle.len())]
                .to_vec(),
            variation: Some(variation.into()),
        })
        .collect()
}

/// A whole version reassembled from its chunks.
#[derive(Debug, Clone, PartialEq)]
pub struct AssembledWeights {
    /// Policy version.
    pub version: u64,
    /// The bundle's bytes.
    pub bytes: Vec<u8>,
    /// The training variation its first chunk named (the env as registered when absent).
    pub variation: Variation,
}

/// Reassembles weight chunks into a bundle's bytes, one version at a time.
#[derive(Debug, Default)]
pub struct WeightsAssembler {
    version: u64,
    expected_chunks: u32,
    total: u64,
    bytes: Vec<u8>,
    next: u32,
    variation: Variation,
}

/// Why a chunk does not fit the version being assembled.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("weights chunk out of order: {0}")]
pub struct ChunkError(pub String);

impl WeightsAssembler {
    /// Adds a chunk; returns the version when the chunk completes it. A chunk 0 of any
    /// version starts over (a newer version replaces an unfinished older one).
    pub fn push(
        &mut self,
        chunk: pb::WeightsChunk,
    ) -> Result<Option<AssembledWeights>, ChunkError> {
        if chunk.chunk_index == 0 {
            *self = WeightsAssembler {
                version: chunk.version,
                expected_chunks: chunk.chunk_count,
                total: chunk.total_bytes,
                bytes: Vec::with_capacity(chunk.total_bytes.min(1 << 30) as usize),
                next: 0,
                variation: chunk
                    .variation
                    .as_ref()
                    .map(Variation::from)
                    .unwrap_or_default(),
            };
        }
        if chunk.version != self.version
            || chunk.chunk_index != self.next
            || chunk.chunk_count != self.expected_chunks
        {
            return Err(ChunkError(format!(
                "got chunk {}/{} of version {}, expected chunk {} of version {}",
                chunk.chunk_index, chunk.chunk_count, chunk.version, self.next, self.version
            )));
        }
        self.bytes.extend_from_slice(&chunk.data);
        self.next += 1;
        if self.bytes.len() as u64 > self.total {
            return Err(ChunkError(format!(
                "version {} exceeds its {} bytes",
                self.version, self.total
            )));
        }
        if self.next == self.expected_chunks {
            if self.bytes.len() as u64 != self.total {
                return Err(ChunkError(format!(
                    "version {} has {} bytes, announced {}",
                    self.version,
                    self.bytes.len(),
                    self.total
                )));
            }
            return Ok(Some(AssembledWeights {
                version: self.version,
                bytes: std::mem::take(&mut self.bytes),
                variation: self.variation,
            }));
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn env_specs_round_trip_and_contradictions_are_refused() {
        for id in EnvId::ALL {
            let env = EnvConfig::new(id);
            let spec = pb::EnvSpec::from(&env);
            assert_eq!(spec.max_episode_steps, id.time_limit());
            assert_eq!(EnvConfig::try_from(&spec).map(|e| e.id), Ok(id));
        }
        let mut spec = pb::EnvSpec::from(&EnvConfig::new(EnvId::LunarLanderContinuous));
        spec.obs_dim = 24;
        let err = EnvConfig::try_from(&spec).expect_err("widths").to_string();
        assert!(
            err.contains("8 observations") && err.contains("24"),
            "{err}"
        );
        spec.env_id = "Pendulum-v1".into();
        let err = EnvConfig::try_from(&spec).expect_err("unknown").to_string();
        assert!(err.contains("Pendulum-v1"), "{err}");
    }

    #[test]
    fn fragments_round_trip() {
        let f = Fragment {
            actor_id: 3,
            sequence: 9,
            policy_version: 4,
            num_envs: 1,
            num_steps: 2,
            observations: vec![1.0; 48],
            actions: vec![0.5; 8],
            log_probs: vec![-2.0; 2],
            rewards: vec![0.1, -100.0],
            terminated: vec![false, true],
            truncated: vec![false, false],
            final_observations: vec![],
            bootstrap_observations: vec![0.0; 24],
            episodes: vec![EpisodeSummary {
                env: 0,
                seed: 17,
                episode_return: -99.9,
                length: 2,
                outcome: Outcome::Fell,
                final_x: 4.0,
            }],
            slots: vec![],
            env_frames: 12,
        };
        assert_eq!(fragment_from_pb(fragment_to_pb(&f)), Ok(f));
    }

    #[test]
    fn unknown_outcomes_are_refused() {
        let mut m = pb::RolloutFragment::default();
        m.episodes.push(pb::EpisodeSummary {
            outcome: 7,
            ..Default::default()
        });
        assert!(fragment_from_pb(m).is_err());
    }

    #[test]
    fn weights_survive_chunking_and_order_is_checked() {
        let bundle: Vec<u8> = (0..1000u32).map(|i| i as u8).collect();
        let easier = Variation {
            difficulty: 0.25,
            randomize: Randomization {
                mass: 0.1,
                friction: 0.2,
                torque: 0.3,
            },
        };
        let chunks = weights_to_chunks(5, &bundle, 300, &easier);
        assert_eq!(chunks.len(), 4);
        let mut a = WeightsAssembler::default();
        let mut done = None;
        for c in chunks.clone() {
            done = a.push(c).expect("in order");
        }
        let whole = |version, bytes: &[u8], variation| AssembledWeights {
            version,
            bytes: bytes.to_vec(),
            variation,
        };
        assert_eq!(done, Some(whole(5, &bundle, easier)));
        let mut b = WeightsAssembler::default();
        b.push(chunks[0].clone()).expect("first");
        assert!(b.push(chunks[2].clone()).is_err());
        // A newer version's first chunk replaces an unfinished older version.
        let mut newer = weights_to_chunks(6, &bundle[..10], 300, &easier);
        // A learner that names no variation means the env as registered.
        newer[0].variation = None;
        assert_eq!(
            b.push(newer[0].clone()),
            Ok(Some(whole(6, &bundle[..10], Variation::default())))
        );
    }
}
