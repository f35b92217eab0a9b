//! Property tests of [`Fragment::validate`], the one check every uploaded fragment passes
//! before the learner looks at it: on any input, including declared shapes far larger than
//! the arrays and limits near `usize::MAX`, it returns instead of panicking, and it accepts
//! exactly the fragments whose parts fit together.

use proptest::prelude::*;
use stride_common::env::Outcome;
use stride_common::rollout::{EpisodeSummary, FinalObservation, Fragment, FragmentError};

/// Floats as an actor might send them, NaN and the infinities included.
fn float() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => -10.0f32..10.0,
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
    ]
}

fn floats(max: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(float(), 0..max)
}

/// A declared count: mostly small, sometimes huge (up to `usize::MAX`).
fn count() -> impl Strategy<Value = usize> {
    prop_oneof![
        6 => 0usize..5,
        1 => Just(u32::MAX as usize),
        1 => Just(usize::MAX),
        1 => any::<usize>(),
    ]
}

fn outcome() -> impl Strategy<Value = Outcome> {
    prop_oneof![
        Just(Outcome::Fell),
        Just(Outcome::Finished),
        Just(Outcome::TimeLimit)
    ]
}

/// Fragments whose parts are drawn independently of each other and of the declared shape.
fn arbitrary_fragment() -> impl Strategy<Value = Fragment> {
    let head = (count(), count(), any::<u64>(), any::<u64>());
    let arrays = (
        floats(48),
        floats(12),
        floats(6),
        floats(6),
        prop::collection::vec(any::<bool>(), 0..6),
        prop::collection::vec(any::<bool>(), 0..6),
        floats(12),
    );
    let finals = prop::collection::vec(
        (count(), count(), floats(6)).prop_map(|(step, env, observation)| FinalObservation {
            step,
            env,
            observation,
        }),
        0..3,
    );
    let episodes = prop::collection::vec(
        (
            count(),
            any::<u64>(),
            any::<f64>(),
            any::<u32>(),
            outcome(),
            float(),
        )
            .prop_map(|(env, seed, episode_return, length, outcome, final_x)| {
                EpisodeSummary {
                    env,
                    seed,
                    episode_return,
                    length,
                    outcome,
                    final_x,
                }
            }),
        0..3,
    );
    let slots = prop::collection::vec(any::<u32>(), 0..3);
    (head, arrays, finals, episodes, slots).prop_map(
        |((num_envs, num_steps, sequence, policy_version), a, finals, episodes, slots)| Fragment {
            actor_id: 1,
            sequence,
            policy_version,
            num_envs,
            num_steps,
            observations: a.0,
            actions: a.1,
            log_probs: a.2,
            rewards: a.3,
            terminated: a.4,
            truncated: a.5,
            final_observations: finals,
            bootstrap_observations: a.6,
            episodes,
            slots,
        },
    )
}

/// What `validate` promises about a fragment it accepts, checked independently.
fn fits_together(f: &Fragment, obs: usize, act: usize, max_steps: usize) -> bool {
    let (Some(n), Some(env_obs)) = (
        f.num_envs.checked_mul(f.num_steps),
        f.num_envs.checked_mul(obs),
    ) else {
        return false;
    };
    let (Some(n_obs), Some(n_act)) = (n.checked_mul(obs), n.checked_mul(act)) else {
        return false;
    };
    let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    let truncated_only = (0..n)
        .filter(|&k| f.truncated[k] && !f.terminated[k])
        .count();
    f.num_envs > 0
        && f.num_steps > 0
        && n <= max_steps
        && f.observations.len() == n_obs
        && f.actions.len() == n_act
        && f.log_probs.len() == n
        && f.rewards.len() == n
        && f.terminated.len() == n
        && f.truncated.len() == n
        && f.bootstrap_observations.len() == env_obs
        && (f.slots.is_empty() || f.slots.len() == f.num_envs)
        && f.final_observations.len() == truncated_only
        && f.final_observations.iter().all(|o| {
            o.step < f.num_steps
                && o.env < f.num_envs
                && o.observation.len() == obs
                && finite(&o.observation)
                && f.truncated[o.step * f.num_envs + o.env]
                && !f.terminated[o.step * f.num_envs + o.env]
        })
        && f.episodes
            .iter()
            .all(|e| e.env < f.num_envs && e.episode_return.is_finite() && e.final_x.is_finite())
        && [
            &f.observations,
            &f.actions,
            &f.log_probs,
            &f.rewards,
            &f.bootstrap_observations,
        ]
        .iter()
        .all(|v| finite(v))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Arbitrary fragments, declared shapes and limits (up to `usize::MAX`, where a product
    /// of two counts overflows) never make `validate` panic, and it accepts only fragments
    /// whose arrays, indices and values fit the declared shape.
    #[test]
    fn validate_never_panics_and_accepts_only_consistent_fragments(
        f in arbitrary_fragment(),
        obs in prop_oneof![Just(2usize), 0usize..4, Just(usize::MAX)],
        act in prop_oneof![Just(1usize), 0usize..3, Just(usize::MAX)],
        max_steps in prop_oneof![Just(1000usize), 0usize..10, Just(usize::MAX)],
    ) {
        match f.validate(obs, act, max_steps) {
            Ok(()) => prop_assert!(fits_together(&f, obs, act, max_steps), "accepted {f:?}"),
            Err(FragmentError::BadShape(m) | FragmentError::NonFinite(m)) => {
                prop_assert!(!m.is_empty());
            }
        }
    }
}

/// Shapes whose element counts do not fit in a `usize` are refused as bad shapes rather than
/// overflowing (a panic in debug builds, a wrapped length in release builds).
#[test]
fn overflowing_shapes_are_bad_shapes() {
    let f = Fragment {
        num_envs: usize::MAX,
        num_steps: 2,
        ..Fragment::default()
    };
    assert!(matches!(
        f.validate(24, 4, usize::MAX),
        Err(FragmentError::BadShape(_))
    ));
    let f = Fragment {
        num_envs: 1 << 40,
        num_steps: 1 << 30,
        ..Fragment::default()
    };
    assert!(matches!(
        f.validate(24, 4, usize::MAX),
        Err(FragmentError::BadShape(_))
    ));
    let f = Fragment {
        num_envs: 1,
        num_steps: 1,
        ..Fragment::default()
    };
    assert!(matches!(
        f.validate(usize::MAX, 4, usize::MAX),
        Err(FragmentError::BadShape(m)) if m.contains("observations")
    ));
    assert_eq!(
        Fragment {
            num_envs: usize::MAX,
            num_steps: usize::MAX,
            ..Fragment::default()
        }
        .steps(),
        usize::MAX,
        "steps() saturates"
    );
}
