//! Reproducible mode's synchronous round: [`Round`] collects one fragment column per env slot
//! for the current policy version, whatever actor sent it and in whatever order, and merges
//! the complete round into one fragment whose columns are the slots in order. The batch then
//! depends only on the slots' trajectories, never on how slots were spread over actors or on
//! arrival order. Plain data; the update thread drives it.

use std::collections::BTreeMap;

use stride_common::rollout::{EpisodeSummary, FinalObservation, Fragment};

use crate::seeds::ROUND_ACTOR;

/// One slot's column of a fragment.
#[derive(Clone, Debug)]
struct Column {
    observations: Vec<f32>,
    actions: Vec<f32>,
    log_probs: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    finals: Vec<(usize, Vec<f32>)>,
    bootstrap: Vec<f32>,
    episodes: Vec<EpisodeSummary>,
}

/// A sender's share of a round, booked once the round is trained on.
#[derive(Clone, Debug, PartialEq)]
pub struct Contribution {
    /// The actor.
    pub actor_id: u64,
    /// The lowest slot of its columns (the order [`Round::take`] returns shares in).
    pub first_slot: u32,
    /// Env frames it sent ([`Fragment::frames`]).
    pub steps: u64,
    /// Episodes that ended in its columns.
    pub episodes: Vec<EpisodeSummary>,
}

/// The fragments of one round, per slot.
#[derive(Debug)]
pub struct Round {
    num_slots: usize,
    num_steps: usize,
    obs_dim: usize,
    act_dim: usize,
    version: u64,
    columns: BTreeMap<u32, Column>,
    contributions: Vec<Contribution>,
}

impl Round {
    /// An empty round of `num_slots` slots and `num_steps` steps for policy version 0.
    pub fn new(num_slots: usize, num_steps: usize, obs_dim: usize, act_dim: usize) -> Self {
        Self {
            num_slots,
            num_steps,
            obs_dim,
            act_dim,
            version: 0,
            columns: BTreeMap::new(),
            contributions: Vec::new(),
        }
    }

    /// The round starts at `version` instead (a resumed run).
    pub fn starting_at(mut self, version: u64) -> Self {
        self.version = version;
        self
    }

    /// The version this round collects.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// Whether every slot has delivered.
    pub fn complete(&self) -> bool {
        self.columns.len() == self.num_slots
    }

    /// Adds a validated fragment's columns. Refused whole (nothing added) if it is of another
    /// version or length, has no slots, names a slot out of range or twice, or a slot that
    /// already delivered this round.
    pub fn insert(&mut self, f: &Fragment) -> Result<(), String> {
        if f.policy_version != self.version {
            return Err(format!(
                "fragment of version {} in the round of version {}",
                f.policy_version, self.version
            ));
        }
        if f.num_steps != self.num_steps {
            return Err(format!(
                "fragment of {} steps in a round of {}",
                f.num_steps, self.num_steps
            ));
        }
        if f.slots.len() != f.num_envs || f.slots.is_empty() {
            return Err(format!(
                "{} slots for {} env columns",
                f.slots.len(),
                f.num_envs
            ));
        }
        for (k, &s) in f.slots.iter().enumerate() {
            if s as usize >= self.num_slots
                || self.columns.contains_key(&s)
                || f.slots[..k].contains(&s)
            {
                return Err(format!(
                    "slot {s} is out of range or already delivered this round"
                ));
            }
        }
        let (n, od, ad) = (f.num_envs, self.obs_dim, self.act_dim);
        for (k, &s) in f.slots.iter().enumerate() {
            let rows = |v: &[f32], w: usize| -> Vec<f32> {
                (0..self.num_steps)
                    .flat_map(|t| v[(t * n + k) * w..(t * n + k + 1) * w].iter().copied())
                    .collect()
            };
            let flags =
                |v: &[bool]| -> Vec<bool> { (0..self.num_steps).map(|t| v[t * n + k]).collect() };
            let finals = f
                .final_observations
                .iter()
                .filter(|fo| fo.env == k)
                .map(|fo| (fo.step, fo.observation.clone()))
                .collect();
            let episodes = f
                .episodes
                .iter()
                .filter(|e| e.env == k)
                .map(|e| EpisodeSummary {
                    env: s as usize,
                    ..*e
                })
                .collect();
            self.columns.insert(
                s,
                Column {
                    observations: rows(&f.observations, od),
                    actions: rows(&f.actions, ad),
                    log_probs: rows(&f.log_probs, 1),
                    rewards: rows(&f.rewards, 1),
                    terminated: flags(&f.terminated),
                    truncated: flags(&f.truncated),
                    finals,
                    bootstrap: f.bootstrap_observations[k * od..(k + 1) * od].to_vec(),
                    episodes,
                },
            );
        }
        self.contributions.push(Contribution {
            actor_id: f.actor_id,
            first_slot: f.slots.iter().copied().min().unwrap_or(0),
            steps: f.frames(),
            episodes: f.episodes.clone(),
        });
        Ok(())
    }

    /// Takes a complete round as one fragment of `num_slots` columns in slot order (episode
    /// records name their slot as `env`), plus who sent what in the order of each share's
    /// lowest slot, and opens the round of the next version. `None` (and nothing changes)
    /// while slots are missing. The shares' order does not depend on arrival, so neither does
    /// what is booked from them in that order: the episodes behind the logged recent return,
    /// and with it the choice of the best checkpoint.
    pub fn take(&mut self) -> Option<(Fragment, Vec<Contribution>)> {
        if !self.complete() {
            return None;
        }
        let (s, t, od, ad) = (self.num_slots, self.num_steps, self.obs_dim, self.act_dim);
        let columns: Vec<Column> = std::mem::take(&mut self.columns).into_values().collect();
        let mut f = Fragment {
            actor_id: ROUND_ACTOR,
            sequence: self.version,
            policy_version: self.version,
            num_envs: s,
            num_steps: t,
            slots: (0..s as u32).collect(),
            ..Fragment::default()
        };
        for step in 0..t {
            for c in &columns {
                f.observations
                    .extend_from_slice(&c.observations[step * od..(step + 1) * od]);
                f.actions
                    .extend_from_slice(&c.actions[step * ad..(step + 1) * ad]);
                f.log_probs.push(c.log_probs[step]);
                f.rewards.push(c.rewards[step]);
                f.terminated.push(c.terminated[step]);
                f.truncated.push(c.truncated[step]);
            }
        }
        for (slot, c) in columns.into_iter().enumerate() {
            f.bootstrap_observations.extend_from_slice(&c.bootstrap);
            f.final_observations
                .extend(
                    c.finals
                        .into_iter()
                        .map(|(step, observation)| FinalObservation {
                            step,
                            env: slot,
                            observation,
                        }),
                );
            f.episodes.extend(c.episodes);
        }
        f.final_observations.sort_by_key(|fo| (fo.step, fo.env));
        f.env_frames = self.contributions.iter().map(|c| c.steps).sum();
        self.contributions.sort_by_key(|c| c.first_slot);
        self.version += 1;
        Some((f, std::mem::take(&mut self.contributions)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::env::Outcome;

    const OD: usize = 2;
    const AD: usize = 1;

    /// The fragment an actor holding `slots` sends: slot s's value at step t is `100 s + t`
    /// everywhere, slot 2 truncates at the last step and ends an episode there.
    fn fragment(actor: u64, slots: &[u32], steps: usize) -> Fragment {
        let n = slots.len();
        let value = |t: usize, k: usize| (100 * slots[k] as usize + t) as f32;
        let per_step = |w: usize| -> Vec<f32> {
            (0..steps)
                .flat_map(|t| (0..n).flat_map(move |k| std::iter::repeat_n(value(t, k), w)))
                .collect()
        };
        let mut truncated = vec![false; steps * n];
        let mut final_observations = vec![];
        let mut episodes = vec![];
        if let Some(k) = slots.iter().position(|&s| s == 2) {
            truncated[(steps - 1) * n + k] = true;
            final_observations.push(FinalObservation {
                step: steps - 1,
                env: k,
                observation: vec![-2.0; OD],
            });
            episodes.push(EpisodeSummary {
                env: k,
                seed: 42,
                episode_return: 1.0,
                length: 3,
                outcome: Outcome::TimeLimit,
                final_x: 0.0,
            });
        }
        Fragment {
            actor_id: actor,
            num_envs: n,
            num_steps: steps,
            observations: per_step(OD),
            actions: per_step(AD),
            log_probs: per_step(1),
            rewards: per_step(1),
            terminated: vec![false; steps * n],
            truncated,
            final_observations,
            bootstrap_observations: slots
                .iter()
                .flat_map(|&s| vec![1000.0 + s as f32; OD])
                .collect(),
            episodes,
            slots: slots.to_vec(),
            ..Fragment::default()
        }
    }

    #[test]
    fn a_round_merges_to_the_same_fragment_however_slots_were_spread() {
        let spreads: [&[&[u32]]; 3] = [
            &[&[0, 1, 2, 3]],
            &[&[3, 1], &[2, 0]],
            &[&[2], &[0], &[3], &[1]],
        ];
        let mut merged = Vec::new();
        for spread in spreads {
            let mut r = Round::new(4, 3, OD, AD);
            for (i, slots) in spread.iter().enumerate() {
                assert!(r.take().is_none(), "incomplete");
                r.insert(&fragment(i as u64 + 1, slots, 3)).expect("fits");
            }
            let (f, who) = r.take().expect("complete");
            assert_eq!(who.len(), spread.len());
            assert_eq!(who.iter().map(|c| c.steps).sum::<u64>(), 12);
            assert_eq!(r.version(), 1);
            merged.push(f);
        }
        let f = &merged[0];
        assert_eq!(f.validate(OD, AD, 100), Ok(()));
        // Columns are slots in order: step 1 of slot 3 sits at column 3 of row 1.
        assert_eq!(f.rewards[4 + 3], 301.0);
        assert_eq!(&f.observations[(4 + 3) * OD..(4 + 4) * OD], &[301.0, 301.0]);
        assert_eq!(f.bootstrap_observations[2 * OD], 1002.0);
        assert_eq!((f.final_observations[0].env, f.episodes[0].env), (2, 2));
        assert!(f.truncated[2 * 4 + 2]);
        assert!(merged.iter().all(|m| m == f), "independent of the spread");
    }

    #[test]
    fn the_shares_come_in_slot_order_whatever_the_arrival_order() {
        let mut orders = Vec::new();
        for arrival in [
            [(7, &[2u32, 3][..]), (9, &[1, 0][..])],
            [(9, &[1, 0]), (7, &[2, 3])],
        ] {
            let mut r = Round::new(4, 3, OD, AD);
            for (actor, slots) in arrival {
                r.insert(&fragment(actor, slots, 3)).expect("fits");
            }
            let (_, who) = r.take().expect("complete");
            orders.push(who);
        }
        assert_eq!(orders[0], orders[1]);
        let firsts: Vec<(u64, u32)> = orders[0]
            .iter()
            .map(|c| (c.actor_id, c.first_slot))
            .collect();
        assert_eq!(firsts, vec![(9, 0), (7, 2)]);
    }

    #[test]
    fn wrong_versions_lengths_and_repeated_slots_are_refused_whole() {
        let mut r = Round::new(3, 2, OD, AD);
        r.insert(&fragment(1, &[1], 2)).expect("fits");
        assert!(r.insert(&fragment(2, &[0, 1], 2)).is_err(), "slot 1 again");
        assert!(r.insert(&fragment(2, &[0, 0], 2)).is_err(), "slot 0 twice");
        assert!(r.insert(&fragment(2, &[3], 2)).is_err(), "out of range");
        assert!(r.insert(&fragment(2, &[0], 3)).is_err(), "wrong length");
        let mut late = fragment(2, &[0], 2);
        late.policy_version = 1;
        assert!(r.insert(&late).is_err(), "future version");
        let mut none = fragment(2, &[0], 2);
        none.slots.clear();
        assert!(r.insert(&none).is_err(), "no slots");
        assert!(!r.complete(), "nothing of the refused fragments was kept");
        r.insert(&fragment(2, &[2, 0], 2)).expect("fits");
        assert!(r.complete());
    }
}
