//! Property tests of [`Fragment::validate`], the one check every uploaded fragment passes
//! before the learner looks at it: on any input, including declared shapes far larger than
//! the arrays and limits near `usize::MAX`, it returns instead of panicking, and it accepts
//! exactly the fragments whose parts fit together.
//!
//! Both directions are exercised on purpose-built inputs: fragments generated consistent (of
//! every small shape, with terminations, truncations and their final observations, episode
//! summaries and slots) are all accepted, and each of them damaged in one field is refused
//! with the error that names that field. Independently drawn parts, which almost never fit
//! together, check the never-panics half and agree with an independent oracle.

use proptest::prelude::*;
use proptest::sample::Index;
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

/// Finite floats, the extremes of the type included.
fn finite() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => -10.0f32..10.0,
        1 => Just(-0.0f32),
        1 => Just(f32::MAX),
        1 => Just(f32::MIN),
        1 => Just(f32::MIN_POSITIVE),
    ]
}

fn finite_floats(len: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(finite(), len)
}

/// The values that are not finite.
fn non_finite() -> impl Strategy<Value = f32> {
    prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY)]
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
            env_frames: 0,
        },
    )
}

/// A fragment with the env dimensions and step limit it is checked against.
#[derive(Debug, Clone)]
struct Case {
    f: Fragment,
    obs: usize,
    act: usize,
    max_steps: usize,
}

impl Case {
    fn validate(&self) -> Result<(), FragmentError> {
        self.f.validate(self.obs, self.act, self.max_steps)
    }

    fn fits_together(&self) -> bool {
        fits_together(&self.f, self.obs, self.act, self.max_steps)
    }

    /// Flat indices (`step * num_envs + env`) of the steps whose episode was truncated and
    /// not terminated.
    fn truncated_only(&self) -> Vec<usize> {
        let f = &self.f;
        (0..f.steps())
            .filter(|&k| f.truncated[k] && !f.terminated[k])
            .collect()
    }
}

/// An episode summary in one of `envs` env columns, with finite values.
fn episode(envs: usize) -> impl Strategy<Value = EpisodeSummary> {
    (
        0..envs,
        any::<u64>(),
        -1e6f64..1e6,
        any::<u32>(),
        outcome(),
        finite(),
    )
        .prop_map(
            |(env, seed, episode_return, length, outcome, final_x)| EpisodeSummary {
                env,
                seed,
                episode_return,
                length,
                outcome,
                final_x,
            },
        )
}

/// How a step ends: (terminated, truncated). Both at once happens (the time limit on the
/// step the walker falls) and needs no final observation.
fn step_end() -> impl Strategy<Value = (bool, bool)> {
    prop_oneof![
        5 => Just((false, false)),
        1 => Just((true, false)),
        2 => Just((false, true)),
        1 => Just((true, true)),
    ]
}

/// Fragments whose parts fit together: every small shape, every array of its declared
/// length, finite values throughout, exactly one final observation (in any order) per
/// truncated-only step, episodes in existing env columns, slots absent or one per env, and
/// a step limit at or above the fragment's steps.
fn consistent() -> impl Strategy<Value = Case> {
    (1usize..4, 1usize..3, 1usize..5, 1usize..5)
        .prop_flat_map(|(obs, act, envs, steps)| {
            let n = envs * steps;
            let arrays = (
                finite_floats(n * obs),
                finite_floats(n * act),
                finite_floats(n),
                finite_floats(n),
                finite_floats(envs * obs),
            );
            let ends = prop::collection::vec(step_end(), n);
            let finals = prop::collection::vec(finite_floats(obs), n);
            let extras = (
                prop::collection::vec(episode(envs), 0..4),
                prop_oneof![Just(Vec::new()), prop::collection::vec(any::<u32>(), envs)],
                any::<u64>(),
                any::<u64>(),
                prop_oneof![Just(usize::MAX), (0usize..3).prop_map(move |k| n + k)],
            );
            (Just((obs, act, envs, steps)), arrays, ends, finals, extras)
        })
        .prop_flat_map(
            |((obs, act, envs, steps), arrays, ends, candidates, extras)| {
                let (episodes, slots, sequence, policy_version, max_steps) = extras;
                let (terminated, truncated): (Vec<bool>, Vec<bool>) = ends.into_iter().unzip();
                let final_observations: Vec<FinalObservation> = candidates
                    .into_iter()
                    .enumerate()
                    .filter(|&(k, _)| truncated[k] && !terminated[k])
                    .map(|(k, observation)| FinalObservation {
                        step: k / envs,
                        env: k % envs,
                        observation,
                    })
                    .collect();
                let case = Case {
                    f: Fragment {
                        actor_id: 1,
                        sequence,
                        policy_version,
                        num_envs: envs,
                        num_steps: steps,
                        observations: arrays.0,
                        actions: arrays.1,
                        log_probs: arrays.2,
                        rewards: arrays.3,
                        terminated,
                        truncated,
                        final_observations: Vec::new(),
                        bootstrap_observations: arrays.4,
                        episodes,
                        slots,
                        env_frames: 0,
                    },
                    obs,
                    act,
                    max_steps,
                };
                (Just(case), Just(final_observations).prop_shuffle()).prop_map(
                    |(mut case, finals)| {
                        case.f.final_observations = finals;
                        case
                    },
                )
            },
        )
}

/// The arrays whose length the declared shape fixes, in the order `validate` checks them.
#[derive(Debug, Clone, Copy)]
enum Array {
    Observations,
    Actions,
    LogProbs,
    Rewards,
    Terminated,
    Truncated,
    Bootstrap,
}

impl Array {
    const ALL: [Array; 7] = [
        Array::Observations,
        Array::Actions,
        Array::LogProbs,
        Array::Rewards,
        Array::Terminated,
        Array::Truncated,
        Array::Bootstrap,
    ];

    fn name(self) -> &'static str {
        match self {
            Array::Observations => "observations",
            Array::Actions => "actions",
            Array::LogProbs => "log_probs",
            Array::Rewards => "rewards",
            Array::Terminated => "terminated",
            Array::Truncated => "truncated",
            Array::Bootstrap => "bootstrap_observations",
        }
    }

    fn is_float(self) -> bool {
        !matches!(self, Array::Terminated | Array::Truncated)
    }

    fn floats(self, f: &mut Fragment) -> &mut Vec<f32> {
        match self {
            Array::Observations => &mut f.observations,
            Array::Actions => &mut f.actions,
            Array::LogProbs => &mut f.log_probs,
            Array::Rewards => &mut f.rewards,
            Array::Bootstrap => &mut f.bootstrap_observations,
            Array::Terminated | Array::Truncated => unreachable!("not a float array"),
        }
    }

    fn len(self, f: &Fragment) -> usize {
        match self {
            Array::Observations => f.observations.len(),
            Array::Actions => f.actions.len(),
            Array::LogProbs => f.log_probs.len(),
            Array::Rewards => f.rewards.len(),
            Array::Terminated => f.terminated.len(),
            Array::Truncated => f.truncated.len(),
            Array::Bootstrap => f.bootstrap_observations.len(),
        }
    }

    /// Makes the array one element longer or shorter.
    fn resize(self, f: &mut Fragment, longer: bool) {
        fn change<T: Clone>(v: &mut Vec<T>, longer: bool) {
            if longer {
                v.push(v[0].clone());
            } else {
                v.pop();
            }
        }
        match self {
            Array::Terminated => change(&mut f.terminated, longer),
            Array::Truncated => change(&mut f.truncated, longer),
            _ => change(self.floats(f), longer),
        }
    }
}

/// One damage to one field of a consistent fragment.
#[derive(Debug, Clone)]
enum Damage {
    /// `num_envs` (or `num_steps`) declared zero.
    NoEnvs,
    NoSteps,
    /// The step limit one below the fragment's steps.
    OverLimit,
    /// One array one element longer or shorter than its shape.
    Length(Array, bool),
    /// Slots present but not one per env.
    Slots,
    /// An extra final observation (inserted at this position) past the last step or env.
    FinalOutOfRange(Index, bool),
    /// An extra final observation of the wrong length (one value more or less).
    FinalLength(Index, Index, bool),
    /// An extra final observation at this step: a duplicate if the step needs one, else a
    /// final observation where no episode was truncated.
    FinalWithoutTruncation(Index, Index),
    /// A truncated-only step loses its final observation (or, where there is none, a step
    /// becomes truncated-only without one).
    MissingFinal(Index),
    /// The episode behind a final observation is marked terminated as well.
    TerminatedWithFinal(Index),
    /// An extra episode summary in an env column that does not exist.
    EpisodeEnv(Index, usize),
    /// An extra episode summary with a non-finite return (or final x).
    EpisodeNonFinite(Index, bool, f32),
    /// One value of a float array not finite.
    NonFinite(Array, Index, f32),
    /// One value of a final observation not finite.
    FinalNonFinite(Index, Index, f32),
}

/// The error a damaged fragment must be refused with: its kind, and how its message starts.
#[derive(Debug, Clone, PartialEq)]
enum Expected {
    BadShape(String),
    NonFinite(String),
}

/// The damages that apply to `c` (those that need a final observation only where it has one).
fn damage(c: &Case) -> prop::strategy::Union<BoxedStrategy<Damage>> {
    let mut arms: Vec<BoxedStrategy<Damage>> = vec![
        Just(Damage::NoEnvs).boxed(),
        Just(Damage::NoSteps).boxed(),
        Just(Damage::OverLimit).boxed(),
        (prop::sample::select(Array::ALL.to_vec()), any::<bool>())
            .prop_map(|(a, longer)| Damage::Length(a, longer))
            .boxed(),
        Just(Damage::Slots).boxed(),
        (any::<Index>(), any::<bool>())
            .prop_map(|(at, step)| Damage::FinalOutOfRange(at, step))
            .boxed(),
        (any::<Index>(), any::<Index>(), any::<bool>())
            .prop_map(|(at, k, longer)| Damage::FinalLength(at, k, longer))
            .boxed(),
        (any::<Index>(), any::<Index>())
            .prop_map(|(at, k)| Damage::FinalWithoutTruncation(at, k))
            .boxed(),
        any::<Index>().prop_map(Damage::MissingFinal).boxed(),
        (any::<Index>(), 0usize..3)
            .prop_map(|(at, past)| Damage::EpisodeEnv(at, past))
            .boxed(),
        (any::<Index>(), any::<bool>(), non_finite())
            .prop_map(|(at, ret, v)| Damage::EpisodeNonFinite(at, ret, v))
            .boxed(),
        (
            prop::sample::select(
                Array::ALL
                    .into_iter()
                    .filter(|a| a.is_float())
                    .collect::<Vec<_>>(),
            ),
            any::<Index>(),
            non_finite(),
        )
            .prop_map(|(a, i, v)| Damage::NonFinite(a, i, v))
            .boxed(),
    ];
    if !c.f.final_observations.is_empty() {
        arms.push(any::<Index>().prop_map(Damage::TerminatedWithFinal).boxed());
        arms.push(
            (any::<Index>(), any::<Index>(), non_finite())
                .prop_map(|(i, j, v)| Damage::FinalNonFinite(i, j, v))
                .boxed(),
        );
    }
    prop::strategy::Union::new(arms)
}

/// `c` with damage `d`, and the error it must now be refused with.
fn apply(c: &Case, d: &Damage) -> (Case, Expected) {
    let mut c = c.clone();
    let (envs, steps, obs) = (c.f.num_envs, c.f.num_steps, c.obs);
    let n = envs * steps;
    let shape = |m: String| Expected::BadShape(m);
    let position = |k: usize| (k / envs, k % envs);
    let expected = match d {
        Damage::NoEnvs => {
            c.f.num_envs = 0;
            shape(format!(
                "num_envs 0 and num_steps {steps} must both be positive"
            ))
        }
        Damage::NoSteps => {
            c.f.num_steps = 0;
            shape(format!(
                "num_envs {envs} and num_steps 0 must both be positive"
            ))
        }
        Damage::OverLimit => {
            c.max_steps = n - 1;
            shape(format!(
                "{n} env steps exceed the limit of {} per fragment",
                n - 1
            ))
        }
        Damage::Length(a, longer) => {
            let expected = a.len(&c.f);
            a.resize(&mut c.f, *longer);
            shape(format!(
                "{} has {} values, expected {expected}",
                a.name(),
                a.len(&c.f)
            ))
        }
        Damage::Slots => {
            c.f.slots = vec![0; envs + 1];
            shape(format!("{} slots for {envs} envs", envs + 1))
        }
        Damage::FinalOutOfRange(at, past_steps) => {
            let (step, env) = if *past_steps { (steps, 0) } else { (0, envs) };
            let at = at.index(c.f.final_observations.len() + 1);
            c.f.final_observations.insert(
                at,
                FinalObservation {
                    step,
                    env,
                    observation: vec![0.0; obs],
                },
            );
            shape(format!(
                "final observation at step {step} env {env} is out of range"
            ))
        }
        Damage::FinalLength(at, k, longer) => {
            let (step, env) = position(k.index(n));
            let len = if *longer { obs + 1 } else { obs - 1 };
            let at = at.index(c.f.final_observations.len() + 1);
            c.f.final_observations.insert(
                at,
                FinalObservation {
                    step,
                    env,
                    observation: vec![0.0; len],
                },
            );
            shape(format!(
                "final observation has {len} values, expected {obs}"
            ))
        }
        Damage::FinalWithoutTruncation(at, k) => {
            let k = k.index(n);
            let (step, env) = position(k);
            let extra = FinalObservation {
                step,
                env,
                observation: vec![0.0; obs],
            };
            if c.truncated_only().contains(&k) {
                // After the one already there, so that it is the duplicate.
                c.f.final_observations.push(extra);
            } else {
                let at = at.index(c.f.final_observations.len() + 1);
                c.f.final_observations.insert(at, extra);
            }
            shape(format!(
                "final observation at step {step} env {env} where no episode was truncated (or a duplicate)"
            ))
        }
        Damage::MissingFinal(i) => {
            let k = if c.f.final_observations.is_empty() {
                let k = i.index(n);
                c.f.terminated[k] = false;
                c.f.truncated[k] = true;
                k
            } else {
                let o =
                    c.f.final_observations
                        .remove(i.index(c.f.final_observations.len()));
                o.step * envs + o.env
            };
            let (step, env) = position(k);
            shape(format!(
                "no final observation for the truncation at step {step} env {env}"
            ))
        }
        Damage::TerminatedWithFinal(i) => {
            let o = &c.f.final_observations[i.index(c.f.final_observations.len())];
            let (step, env) = (o.step, o.env);
            c.f.terminated[step * envs + env] = true;
            shape(format!(
                "final observation at step {step} env {env} where no episode was truncated (or a duplicate)"
            ))
        }
        Damage::EpisodeEnv(at, past) => {
            let env = envs + past;
            let at = at.index(c.f.episodes.len() + 1);
            c.f.episodes.insert(
                at,
                EpisodeSummary {
                    env,
                    seed: 0,
                    episode_return: 1.0,
                    length: 1,
                    outcome: Outcome::Fell,
                    final_x: 1.0,
                },
            );
            shape(format!("episode in env column {env} of {envs}"))
        }
        Damage::EpisodeNonFinite(at, in_return, v) => {
            let env = envs - 1;
            let at = at.index(c.f.episodes.len() + 1);
            c.f.episodes.insert(
                at,
                EpisodeSummary {
                    env,
                    seed: 0,
                    episode_return: if *in_return { f64::from(*v) } else { 1.0 },
                    length: 1,
                    outcome: Outcome::Finished,
                    final_x: if *in_return { 1.0 } else { *v },
                },
            );
            Expected::NonFinite(format!("episode summary in env {env}"))
        }
        Damage::NonFinite(a, i, v) => {
            let values = a.floats(&mut c.f);
            let i = i.index(values.len());
            values[i] = *v;
            Expected::NonFinite(format!("{}[{i}] = {v}", a.name()))
        }
        Damage::FinalNonFinite(i, j, v) => {
            let i = i.index(c.f.final_observations.len());
            let o = &mut c.f.final_observations[i];
            o.observation[j.index(obs)] = *v;
            Expected::NonFinite(format!(
                "final observation at step {} env {}",
                o.step, o.env
            ))
        }
    };
    (c, expected)
}

/// What `validate` promises about a fragment it accepts, checked independently: every
/// condition is evaluated only once those it depends on hold, so that it answers (rather than
/// panics) on any fragment.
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
    let all_finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
    let shapes = f.num_envs > 0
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
        && f.final_observations
            .iter()
            .all(|o| o.step < f.num_steps && o.env < f.num_envs && o.observation.len() == obs);
    if !shapes {
        return false;
    }
    // The final observations' positions, as a sorted list, are exactly the truncated-only
    // steps: one each, none elsewhere.
    let mut finals: Vec<usize> = f
        .final_observations
        .iter()
        .map(|o| o.step * f.num_envs + o.env)
        .collect();
    finals.sort_unstable();
    let truncated_only: Vec<usize> = (0..n)
        .filter(|&k| f.truncated[k] && !f.terminated[k])
        .collect();
    finals == truncated_only
        && f.final_observations
            .iter()
            .all(|o| all_finite(&o.observation))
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
        .all(|v| all_finite(v))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    /// Arbitrary fragments, declared shapes and limits (up to `usize::MAX`, where a product
    /// of two counts overflows) never make `validate` panic, and it accepts exactly the
    /// fragments whose arrays, indices and values fit the declared shape; what it refuses it
    /// refuses with a message.
    #[test]
    fn validate_never_panics_and_accepts_only_consistent_fragments(
        f in arbitrary_fragment(),
        obs in prop_oneof![Just(2usize), 0usize..4, Just(usize::MAX)],
        act in prop_oneof![Just(1usize), 0usize..3, Just(usize::MAX)],
        max_steps in prop_oneof![Just(1000usize), 0usize..10, Just(usize::MAX)],
    ) {
        let fits = fits_together(&f, obs, act, max_steps);
        match f.validate(obs, act, max_steps) {
            Ok(()) => prop_assert!(fits, "accepted {f:?}"),
            Err(FragmentError::BadShape(m) | FragmentError::NonFinite(m)) => {
                prop_assert!(!fits, "refused ({m}) {f:?}");
                prop_assert!(!m.is_empty());
            }
        }
    }

    /// Every consistent fragment (any small shape, truncations with their final observations
    /// in any order, episodes, slots, extreme finite values, a limit at or above its steps) is
    /// accepted.
    #[test]
    fn consistent_fragments_are_accepted(c in consistent()) {
        prop_assert!(c.fits_together(), "the generator made an inconsistent {c:?}");
        prop_assert_eq!(c.validate(), Ok(()), "{:?}", c);
    }

    /// A consistent fragment damaged in one field (a count, the limit, an array's length, the
    /// slots, a final observation's position, length, presence or values, an episode's column
    /// or values, a float) is refused, with the error of that kind naming that field.
    #[test]
    fn damaged_fragments_are_refused_with_the_right_error(
        (c, d) in consistent().prop_flat_map(|c| {
            let d = damage(&c);
            (Just(c), d)
        })
    ) {
        let (damaged, expected) = apply(&c, &d);
        prop_assert!(!damaged.fits_together(), "{d:?} left {damaged:?} consistent");
        let got = damaged.validate();
        let matches = match (&got, &expected) {
            (Err(FragmentError::BadShape(m)), Expected::BadShape(e))
            | (Err(FragmentError::NonFinite(m)), Expected::NonFinite(e)) => m.starts_with(e.as_str()),
            _ => false,
        };
        prop_assert!(matches, "{:?}: expected {:?}, got {:?} for {:?}", d, expected, got, damaged);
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
