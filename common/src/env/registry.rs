//! The environments stride trains on, by Gymnasium id: the one place an env id is matched.
//! Adding an env means its module under `env/`, a variant of [`EnvId`] and its row of
//! [`REGISTRY`].

use std::fmt;
use std::str::FromStr;

use super::lander::{self, LanderConfig, LunarLander};
use super::vec_env::{EnvCopies, MakeEnv};
use super::walker::{BipedalWalker, WalkerConfig};
use super::{Env, constants as walker};

/// A registered environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum EnvId {
    /// `BipedalWalker-v3`.
    BipedalWalker,
    /// `BipedalWalkerHardcore-v3`: the walker on terrain with stumps, stairs and pits.
    BipedalWalkerHardcore,
    /// `LunarLanderContinuous-v3`.
    LunarLanderContinuous,
}

/// What the registry knows of one env.
struct Entry {
    id: EnvId,
    name: &'static str,
    obs_dim: usize,
    act_dim: usize,
    time_limit: u32,
    reward_threshold: f32,
    /// The walker's settings, for walker envs.
    walker: Option<fn() -> WalkerConfig>,
    /// `n` copies with a time limit (`None`: the env's own).
    copies: fn(Option<u32>, usize) -> Box<dyn EnvCopies>,
    /// One env with a time limit.
    make: fn(Option<u32>) -> Box<dyn Env + Send>,
}

/// Every registered env, in [`EnvId`]'s order.
const REGISTRY: [Entry; 3] = [
    Entry {
        id: EnvId::BipedalWalker,
        name: "BipedalWalker-v3",
        obs_dim: walker::OBS_DIM,
        act_dim: walker::ACT_DIM,
        time_limit: walker::MAX_STEPS_NORMAL,
        reward_threshold: walker::REWARD_THRESHOLD,
        walker: Some(WalkerConfig::normal),
        copies: |limit, n| walker_with(WalkerConfig::normal(), limit).copies(n),
        make: |limit| {
            Box::new(BipedalWalker::new(walker_with(
                WalkerConfig::normal(),
                limit,
            )))
        },
    },
    Entry {
        id: EnvId::BipedalWalkerHardcore,
        name: "BipedalWalkerHardcore-v3",
        obs_dim: walker::OBS_DIM,
        act_dim: walker::ACT_DIM,
        time_limit: walker::MAX_STEPS_HARDCORE,
        reward_threshold: walker::REWARD_THRESHOLD,
        walker: Some(WalkerConfig::hardcore),
        copies: |limit, n| walker_with(WalkerConfig::hardcore(), limit).copies(n),
        make: |limit| {
            Box::new(BipedalWalker::new(walker_with(
                WalkerConfig::hardcore(),
                limit,
            )))
        },
    },
    Entry {
        id: EnvId::LunarLanderContinuous,
        name: "LunarLanderContinuous-v3",
        obs_dim: lander::constants::OBS_DIM,
        act_dim: lander::constants::ACT_DIM,
        time_limit: lander::constants::MAX_EPISODE_STEPS,
        reward_threshold: lander::constants::REWARD_THRESHOLD,
        walker: None,
        copies: |limit, n| lander_with(limit).copies(n),
        make: |limit| Box::new(LunarLander::new(lander_with(limit))),
    },
];

fn walker_with(config: WalkerConfig, max_episode_steps: Option<u32>) -> WalkerConfig {
    WalkerConfig {
        max_episode_steps,
        ..config
    }
}

fn lander_with(max_episode_steps: Option<u32>) -> LanderConfig {
    LanderConfig { max_episode_steps }
}

/// An env id that is not registered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown env {0:?}: stride has {known}", known = EnvId::known())]
pub struct UnknownEnv(pub String);

impl EnvId {
    /// Every registered env.
    pub const ALL: [EnvId; 3] = [
        EnvId::BipedalWalker,
        EnvId::BipedalWalkerHardcore,
        EnvId::LunarLanderContinuous,
    ];

    fn entry(self) -> &'static Entry {
        &REGISTRY[self as usize]
    }

    /// The Gymnasium id.
    pub fn name(self) -> &'static str {
        self.entry().name
    }

    /// Values per observation.
    pub fn obs_dim(self) -> usize {
        self.entry().obs_dim
    }

    /// Values per action.
    pub fn act_dim(self) -> usize {
        self.entry().act_dim
    }

    /// Gymnasium's episode length in steps.
    pub fn time_limit(self) -> u32 {
        self.entry().time_limit
    }

    /// Gymnasium's `reward_threshold`: the mean return at which the env counts as solved.
    pub fn reward_threshold(self) -> f32 {
        self.entry().reward_threshold
    }

    /// The walker's settings for a walker id, `None` for other envs (for what only the
    /// walker has: its terrain, lidar and renderer).
    pub fn walker(self) -> Option<WalkerConfig> {
        self.entry().walker.map(|config| config())
    }

    /// The walker id of a walker config (its terrain decides which).
    pub fn of_walker(config: &WalkerConfig) -> EnvId {
        if config.hardcore {
            EnvId::BipedalWalkerHardcore
        } else {
            EnvId::BipedalWalker
        }
    }

    fn known() -> String {
        EnvId::ALL.map(EnvId::name).join(", ")
    }
}

impl FromStr for EnvId {
    type Err = UnknownEnv;
    fn from_str(s: &str) -> Result<EnvId, UnknownEnv> {
        REGISTRY
            .iter()
            .find(|e| e.name == s)
            .map(|e| e.id)
            .ok_or_else(|| UnknownEnv(s.to_owned()))
    }
}

impl TryFrom<String> for EnvId {
    type Error = UnknownEnv;
    fn try_from(s: String) -> Result<EnvId, UnknownEnv> {
        s.parse()
    }
}

impl From<EnvId> for String {
    fn from(id: EnvId) -> String {
        id.name().to_owned()
    }
}

impl fmt::Display for EnvId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// An env and its time limit: what a learner tells its actors to step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvConfig {
    /// Which env.
    pub id: EnvId,
    /// Steps after which an episode is truncated; `None`: the env's own limit.
    pub max_episode_steps: Option<u32>,
}

impl EnvConfig {
    /// `id` with its own time limit.
    pub fn new(id: EnvId) -> EnvConfig {
        EnvConfig {
            id,
            max_episode_steps: None,
        }
    }

    /// The episode length in steps.
    pub fn time_limit(&self) -> u32 {
        self.max_episode_steps.unwrap_or(self.id.time_limit())
    }

    /// A fresh env, reset with seed 0.
    pub fn make(&self) -> Box<dyn Env + Send> {
        (self.id.entry().make)(self.max_episode_steps)
    }
}

impl From<EnvId> for EnvConfig {
    fn from(id: EnvId) -> EnvConfig {
        EnvConfig::new(id)
    }
}

impl MakeEnv for EnvConfig {
    fn copies(&self, n: usize) -> Box<dyn EnvCopies> {
        (self.id.entry().copies)(self.max_episode_steps, n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_registry_lists_every_id_in_order() {
        for (k, id) in EnvId::ALL.into_iter().enumerate() {
            assert_eq!((REGISTRY[k].id, id as usize), (id, k));
        }
    }

    #[test]
    fn ids_round_trip_and_unknown_ids_name_the_known_ones() {
        for id in EnvId::ALL {
            assert_eq!(id.name().parse::<EnvId>(), Ok(id));
            assert_eq!(id.to_string(), id.name());
        }
        let err = "CartPole-v1".parse::<EnvId>().expect_err("unknown");
        let text = err.to_string();
        assert!(
            text.contains("CartPole-v1") && text.contains("LunarLanderContinuous-v3"),
            "{text}"
        );
    }

    #[test]
    fn every_env_is_made_with_its_sizes_and_time_limit() {
        for id in EnvId::ALL {
            let config = EnvConfig::new(id);
            let mut env = config.make();
            assert_eq!((env.obs_dim(), env.act_dim()), (id.obs_dim(), id.act_dim()));
            assert_eq!(env.reset(1).len(), id.obs_dim());
            let short = EnvConfig {
                max_episode_steps: Some(3),
                ..config
            };
            let mut env = short.make();
            env.reset(1);
            let zero = vec![0.0; id.act_dim()];
            let ends: Vec<bool> = (0..3)
                .map(|_| env.step(&zero).expect("valid").truncated)
                .collect();
            assert_eq!(ends, [false, false, true], "{id}");
            assert_eq!(short.time_limit(), 3);
        }
        assert_eq!(
            EnvConfig::new(EnvId::BipedalWalkerHardcore).time_limit(),
            2000
        );
        assert_eq!(
            EnvConfig::new(EnvId::LunarLanderContinuous).time_limit(),
            1000
        );
    }

    #[test]
    fn the_hardcore_id_makes_hardcore_terrain() {
        let vec = super::super::VecEnv::new(EnvConfig::new(EnvId::BipedalWalkerHardcore), 1, 4);
        let walker = BipedalWalker::new(WalkerConfig::hardcore());
        let mut walker = walker;
        assert_eq!(vec.observations(), &walker.reset(4)[..]);
        let normal = BipedalWalker::new(WalkerConfig::normal()).reset(4);
        assert_ne!(vec.observations(), &normal[..], "seed 4's terrains differ");
    }
}
