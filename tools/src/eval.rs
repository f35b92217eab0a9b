//! Evaluation of a policy on a registered env's episodes, spread over threads: the mean action (or
//! a sample, or uniform random actions for the baseline) with frozen observation
//! normalisation, one env per episode. Episode `i` is reset with seed `seed + i` and, when
//! sampling, draws from its own stream, so the results do not depend on the thread count.

use std::thread;

use rand::RngExt;
use stride_common::env::{EnvConfig, EnvId, EpisodeSummary, ObsStack, Outcome};
use stride_common::policy::{ActOutput, PolicyBundle, PolicyCache, PolicyRng, rng_from_seed};

use crate::Error;

/// First seed of the standard test episodes (`stride eval`'s default, and the final
/// evaluation of `stride train`): one fixed set, so runs and seeds are compared on the same
/// episodes. Training seeds are `run_seed·2^40 + block·2^32 + i`; these meet them only for run
/// seed 0x5EED7E.
pub const TEST_SEED: u64 = 0x5EED_7E57_0000_0000;

/// What acts in the episodes.
#[derive(Clone, Copy, Debug)]
pub enum Actor<'a> {
    /// A trained policy: its mean action, or a sample from it when `stochastic`.
    Policy {
        /// The policy and its normalisation statistics.
        bundle: &'a PolicyBundle,
        /// Sample actions instead of taking the mean.
        stochastic: bool,
    },
    /// Uniform random actions in [-1, 1]: the baseline.
    Random,
}

/// The sampling stream of episode seeds: evaluation and replays of one seed sample alike.
const SAMPLING_STREAM: u64 = 0x4556_414c;

/// Chooses one env's actions, frame by frame, as evaluation does: the policy's observation
/// stack ([`ObsStack`]: the observations of its last decisions, oldest first, filled with the
/// episode's first at its start) with frozen observation normalisation, then the mean action,
/// a sample, or uniform random actions, each decision held for the policy's action repeat.
/// One chooser serves one episode.
pub struct Chooser<'a> {
    actor: Actor<'a>,
    rng: PolicyRng,
    stack: ObsStack,
    repeat: usize,
    frame: usize,
    obs: Vec<f32>,
    cache: PolicyCache,
    sampled: ActOutput,
    action: Vec<f32>,
    act_dim: usize,
}

impl<'a> Chooser<'a> {
    /// A chooser for `env`'s episode of `seed`; refuses a policy not shaped for `env`.
    pub fn new(actor: Actor<'a>, env: EnvId, seed: u64) -> Result<Self, Error> {
        let (obs_dim, act_dim) = (env.obs_dim(), env.act_dim());
        let (mut k, mut repeat) = (1, 1);
        if let Actor::Policy { bundle, .. } = actor {
            let spec = bundle.policy.spec();
            if (spec.env_obs_dim(), spec.act_dim) != (obs_dim, act_dim) {
                return Err(Error::EnvMismatch(format!(
                    "the policy is {}x{}, {env} {obs_dim}x{act_dim}",
                    spec.env_obs_dim(),
                    spec.act_dim
                )));
            }
            (k, repeat) = (spec.obs_stack, spec.action_repeat);
        }
        Ok(Self {
            actor,
            rng: rng_from_seed(seed, SAMPLING_STREAM),
            stack: ObsStack::new(1, k, obs_dim),
            repeat,
            frame: 0,
            obs: vec![0.0; k * obs_dim],
            cache: PolicyCache::default(),
            sampled: ActOutput::default(),
            action: Vec::with_capacity(act_dim),
            act_dim,
        })
    }

    /// The action for the episode's next frame, whose raw observation is `raw`: a new
    /// decision on the first frame and every `action_repeat` frames after it, else the last
    /// decision's action.
    pub fn action(&mut self, raw: &[f32]) -> Result<&[f32], Error> {
        let frame = self.frame;
        self.frame += 1;
        if !frame.is_multiple_of(self.repeat) {
            return Ok(&self.action);
        }
        match self.actor {
            Actor::Policy { bundle, stochastic } => {
                if frame == 0 {
                    self.stack.reset(0, raw);
                } else {
                    self.stack.push(0, raw);
                }
                let input = self.stack.get(0);
                match &bundle.obs_norm {
                    Some(norm) => norm.normalize(input, &mut self.obs)?,
                    None => self.obs.copy_from_slice(input),
                }
                if stochastic {
                    bundle.policy.act(
                        &self.obs,
                        &mut self.rng,
                        &mut self.cache,
                        &mut self.sampled,
                    )?;
                    self.action.clone_from(&self.sampled.actions);
                } else {
                    bundle.policy.act_deterministic(
                        &self.obs,
                        &mut self.cache,
                        &mut self.action,
                    )?;
                }
            }
            Actor::Random => {
                let rng = &mut self.rng;
                self.action.clear();
                self.action
                    .extend((0..self.act_dim).map(|_| rng.random_range(-1.0f32..=1.0)));
            }
        }
        Ok(&self.action)
    }
}

/// Runs the episode of `seed`.
pub fn run_episode(actor: Actor<'_>, env: &EnvConfig, seed: u64) -> Result<EpisodeSummary, Error> {
    let mut chooser = Chooser::new(actor, env.id, seed)?;
    let mut env = env.make();
    let mut raw = env.reset(seed).to_vec();
    let mut total = 0.0f64;
    loop {
        let step = env.step(chooser.action(&raw)?)?;
        total += f64::from(step.reward);
        if step.terminated || step.truncated {
            return Ok(EpisodeSummary {
                env: 0,
                seed,
                episode_return: total,
                length: env.steps(),
                outcome: env.outcome(),
                final_x: env.body_x(),
            });
        }
        raw.copy_from_slice(&step.obs);
    }
}

/// Runs `episodes` episodes with seeds `seed, seed + 1, ...` on up to `threads` threads;
/// results in seed order.
pub fn evaluate_episodes(
    actor: Actor<'_>,
    env: &EnvConfig,
    episodes: usize,
    seed: u64,
    threads: usize,
) -> Result<Vec<EpisodeSummary>, Error> {
    let threads = threads.clamp(1, episodes.max(1));
    let seeds: Vec<u64> = (0..episodes as u64).map(|i| seed.wrapping_add(i)).collect();
    let chunk = episodes.div_ceil(threads).max(1);
    thread::scope(|s| {
        let handles: Vec<_> = seeds
            .chunks(chunk)
            .map(|part| {
                s.spawn(move || {
                    part.iter()
                        .map(|&sd| run_episode(actor, env, sd))
                        .collect::<Result<Vec<_>, Error>>()
                })
            })
            .collect();
        let mut out = Vec::with_capacity(episodes);
        for h in handles {
            match h.join() {
                Ok(part) => out.extend(part?),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
        Ok(out)
    })
}

/// Summary of an evaluation.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalReport {
    /// Episodes run.
    pub episodes: usize,
    /// Mean return.
    pub mean: f64,
    /// Population standard deviation of the returns.
    pub std: f64,
    /// Lowest return.
    pub min: f64,
    /// Highest return.
    pub max: f64,
    /// Mean episode length.
    pub mean_length: f64,
    /// Episodes that ended short of the goal (the walker fell, the lander crashed).
    pub fell: usize,
    /// Episodes that reached the goal (the walker's finish line, the lander at rest).
    pub finished: usize,
    /// Episodes cut by the time limit.
    pub time_limit: usize,
    /// The env's solved threshold ([`EnvId::reward_threshold`]).
    pub threshold: f64,
    /// Whether the mean reaches `threshold`.
    pub solved: bool,
}

impl EvalReport {
    /// Summarises `results` of episodes of `env`.
    pub fn of(results: &[EpisodeSummary], env: EnvId) -> Self {
        let threshold = f64::from(env.reward_threshold());
        let n = results.len().max(1) as f64;
        let returns = || results.iter().map(|r| r.episode_return);
        let mean = returns().sum::<f64>() / n;
        let var = returns().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
        let count = |o: Outcome| results.iter().filter(|r| r.outcome == o).count();
        Self {
            episodes: results.len(),
            mean,
            std: var.sqrt(),
            min: returns().fold(f64::INFINITY, f64::min),
            max: returns().fold(f64::NEG_INFINITY, f64::max),
            mean_length: results.iter().map(|r| f64::from(r.length)).sum::<f64>() / n,
            fell: count(Outcome::Fell),
            finished: count(Outcome::Finished),
            time_limit: count(Outcome::TimeLimit),
            threshold,
            solved: !results.is_empty() && mean >= threshold,
        }
    }
}

impl std::fmt::Display for EvalReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} episodes: mean {:.1} ± {:.1}, min {:.1}, max {:.1}, mean length {:.0}; \
             finished {}, fell {}, time limit {}; {}",
            self.episodes,
            self.mean,
            self.std,
            self.min,
            self.max,
            self.mean_length,
            self.finished,
            self.fell,
            self.time_limit,
            if self.solved {
                format!("solved (mean ≥ {})", self.threshold)
            } else {
                format!("not solved (mean < {})", self.threshold)
            }
        )
    }
}

/// One evaluated episode as the JSON of an evaluation lists it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRecord {
    /// The seed it was reset with.
    pub seed: u64,
    /// Undiscounted return.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Steps taken.
    pub length: u32,
    /// How it ended: `finished`, `fell` or `time_limit` ([`Outcome::name`]).
    pub outcome: String,
}

/// An evaluation as JSON: what `stride eval --json` prints and what the closing evaluation
/// of `stride train` and `stride train-serial` writes into the run directory
/// (`eval-final.json`, `eval-best.json`). One serialisation for both, so the files and the
/// command's output share one schema:
///
/// ```text
/// { "env": "BipedalWalker-v3", "episodes": [{"length", "outcome", "return", "seed"}, ...],
///   "first_seed": N, "label": "final" | "best" (closing evaluation only),
///   "policy": "policy version 77, mean action" | "random actions", "report": EvalReport,
///   "version": 77 (when a checkpoint was evaluated) }
/// ```
///
/// Keys are written in that (sorted) order; `label` and `version` are left out when absent.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EvalRecord {
    /// The env's registered id.
    pub env: String,
    /// Every episode, in seed order.
    pub episodes: Vec<EpisodeRecord>,
    /// Seed of the first episode (episode i used `first_seed + i`).
    pub first_seed: u64,
    /// Which checkpoint of a run the closing evaluation ran: `final` (the last) or `best`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<String>,
    /// What acted, in words.
    pub policy: String,
    /// The summary.
    pub report: EvalReport,
    /// The policy version of the evaluated checkpoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<u64>,
}

impl EvalRecord {
    /// The record of `results` (episodes of `env` from `first_seed` on), acted by `policy`.
    pub fn new(policy: String, env: EnvId, first_seed: u64, results: &[EpisodeSummary]) -> Self {
        Self {
            env: env.name().to_string(),
            episodes: results
                .iter()
                .map(|r| EpisodeRecord {
                    seed: r.seed,
                    episode_return: r.episode_return,
                    length: r.length,
                    outcome: r.outcome.name().to_string(),
                })
                .collect(),
            first_seed,
            label: None,
            policy,
            report: EvalReport::of(results, env),
            version: None,
        }
    }

    /// The record as pretty-printed JSON with every object's keys sorted (as `stride eval
    /// --json` has always printed them), ending in a newline.
    pub fn to_json(&self) -> String {
        // Through a `Value`, whose maps are sorted, so the report's keys are sorted too.
        let value = serde_json::to_value(self).expect("an evaluation record serialises");
        let mut text = serde_json::to_string_pretty(&value).expect("a JSON value prints");
        text.push('\n');
        text
    }

    /// Parses a record written by [`EvalRecord::to_json`] (or printed by `stride eval
    /// --json`).
    pub fn from_json(text: &str) -> serde_json::Result<Self> {
        serde_json::from_str(text)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::policy::{ActorCritic, PolicySpec};

    /// Version 1 of a policy of `spec` initialised from `seed`, without statistics.
    fn bundle_of(spec: PolicySpec, seed: u64) -> PolicyBundle {
        PolicyBundle {
            version: 1,
            policy: ActorCritic::new(spec, seed).expect("policy"),
            obs_norm: None,
            return_stats: None,
        }
    }

    fn bundle() -> PolicyBundle {
        bundle_of(PolicySpec::new(24, 4, vec![8]), 3)
    }

    /// The mean action of `bundle`'s policy.
    fn greedy(bundle: &PolicyBundle) -> Actor<'_> {
        Actor::Policy {
            bundle,
            stochastic: false,
        }
    }

    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let b = bundle();
        let walker = EnvConfig::new(EnvId::BipedalWalker);
        for actor in [
            greedy(&b),
            Actor::Policy {
                bundle: &b,
                stochastic: true,
            },
            Actor::Random,
        ] {
            let one = evaluate_episodes(actor, &walker, 4, 10, 1).expect("eval");
            let three = evaluate_episodes(actor, &walker, 4, 10, 3).expect("eval");
            assert_eq!(one, three);
            let seeds: Vec<u64> = one.iter().map(|r| r.seed).collect();
            assert_eq!(seeds, [10, 11, 12, 13]);
        }
    }

    #[test]
    fn the_report_counts_outcomes_and_the_threshold() {
        let r = |ret: f64, outcome| EpisodeSummary {
            env: 0,
            seed: 0,
            episode_return: ret,
            length: 100,
            outcome,
            final_x: 0.0,
        };
        let walker = EnvId::BipedalWalker;
        let report = EvalReport::of(
            &[r(310.0, Outcome::Finished), r(290.0, Outcome::Fell)],
            walker,
        );
        assert_eq!((report.mean, report.std), (300.0, 10.0));
        assert_eq!((report.finished, report.fell, report.time_limit), (1, 1, 0));
        assert!(report.solved);
        assert!(report.to_string().contains("solved (mean ≥ 300)"));
        assert!(!EvalReport::of(&[r(299.9, Outcome::TimeLimit)], walker).solved);
        // Each env has its own threshold: the lander's is 200.
        let lander = EvalReport::of(&[r(210.0, Outcome::Finished)], EnvId::LunarLanderContinuous);
        assert!(lander.solved && lander.to_string().contains("solved (mean ≥ 200)"));
    }

    #[test]
    fn the_json_record_keeps_sorted_keys_and_reads_back() {
        let results = [EpisodeSummary {
            env: 0,
            seed: 9,
            episode_return: 12.5,
            length: 40,
            outcome: Outcome::Fell,
            final_x: 0.0,
        }];
        let mut record = EvalRecord::new(
            "random actions".to_string(),
            EnvId::BipedalWalker,
            9,
            &results,
        );
        let text = record.to_json();
        let keys: Vec<&str> = text
            .lines()
            .filter(|l| l.starts_with("  \""))
            .map(|l| l.trim().split('"').nth(1).expect("key"))
            .collect();
        assert_eq!(keys, ["env", "episodes", "first_seed", "policy", "report"]);
        assert!(text.contains("\"return\": 12.5") && text.contains("\"outcome\": \"fell\""));
        assert!(text.contains("\"fell\": 1") && text.contains("\"threshold\": 300.0"));
        assert_eq!(EvalRecord::from_json(&text).expect("reads back"), record);
        record.label = Some("final".to_string());
        record.version = Some(7);
        let text = record.to_json();
        assert!(text.contains("\"label\": \"final\"") && text.contains("\"version\": 7"));
        assert_eq!(EvalRecord::from_json(&text).expect("reads back"), record);
    }

    /// A policy that stacks 2 observations and repeats actions twice, evaluated, against the
    /// env stepped by hand with the same rule: decide on [previous decision's observation,
    /// this one] every second frame, hold the action in between.
    #[test]
    fn evaluation_feeds_the_stack_and_repeats_actions() {
        let b = bundle_of(PolicySpec::stacked(24, 4, vec![8], 2, 2), 5);
        let walker = EnvConfig::new(EnvId::BipedalWalker);
        let got = run_episode(greedy(&b), &walker, 3).expect("eval");
        let mut env = walker.make();
        let first = env.reset(3).to_vec();
        let (mut prev, mut obs) = (first.clone(), first);
        let (mut cache, mut action, mut total) = (PolicyCache::default(), Vec::new(), 0.0f64);
        let mut inputs = 0;
        for frame in 0.. {
            if frame % 2 == 0 {
                let input = [prev.clone(), obs.clone()].concat();
                b.policy
                    .act_deterministic(&input, &mut cache, &mut action)
                    .expect("act");
                prev.clone_from(&obs);
                inputs += 1;
            }
            let step = env.step(&action).expect("valid");
            total += f64::from(step.reward);
            if step.terminated || step.truncated {
                break;
            }
            obs = step.obs.to_vec();
        }
        assert_eq!(got.length, env.steps(), "lengths count frames");
        assert_eq!(got.episode_return, total);
        assert_eq!(inputs, env.steps().div_ceil(2) as usize);
        // A plain policy of the same weights sees one observation and differs.
        let plain = bundle_of(PolicySpec::new(24, 4, vec![8]), 5);
        let other = run_episode(greedy(&plain), &walker, 3).expect("eval");
        assert_ne!(other.episode_return, got.episode_return);
    }

    #[test]
    fn a_policy_of_the_wrong_width_is_refused() {
        let b = bundle_of(PolicySpec::new(3, 4, vec![8]), 3);
        let walker = EnvConfig::new(EnvId::BipedalWalker);
        let err = run_episode(greedy(&b), &walker, 0).expect_err("3 != 24");
        assert!(matches!(err, Error::EnvMismatch(_)), "{err}");
        // A walker-shaped policy does not run on the lander.
        let b = bundle();
        let lander = EnvConfig::new(EnvId::LunarLanderContinuous);
        let err = run_episode(greedy(&b), &lander, 0).expect_err("24 != 8");
        assert!(
            err.to_string().contains("LunarLanderContinuous-v3 8x2"),
            "{err}"
        );
    }
}
