//! Hostile input (issue 6): property tests of fragment decoding and admission, and a real
//! server on 127.0.0.1:0 under abuse (oversized floods, more streams than allowed on one
//! connection, an actor over its rate limit) while honest clients go on being served.
//!
//! The abuse tests print what they measured (`cargo test -p stride-learner hostile --
//! --nocapture`); their bounds are loose because the suite shares two cores with other tests.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use proptest::prelude::*;
use prost::Message;
use stride_common::config::TrainConfig;
use stride_common::policy::rng::{fill_standard_normal, rng_from_seed};
use stride_common::rollout::FragmentError;
use stride_proto::convert::fragment_from_pb;
use stride_proto::pb;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::task::JoinHandle;
use tokio::time::timeout;
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;
use tonic::{Code, Status};

use super::LearnerConfig;
use super::admission::{Admission, RateLimit};
use super::board::Board;
use super::reject::Rejection;
use super::rpc::decode_fragment;
use super::status::UpdateReport;
use super::tests::{self, Client, ENVS, STEPS, TOKEN, client, start};
use crate::ppo::UpdateStats;
use stride_common::env::{EnvConfig, EnvId};

const OBS: usize = 24;
const ACT: usize = 4;
/// The fragment_steps the decoding properties run with: at most 8 × 4096 env steps.
const FRAGMENT_STEPS: u32 = 8;

// ---------------------------------------------------------------------------------------
// Decoding: well-formed messages, each damaged in one documented way.
// ---------------------------------------------------------------------------------------

/// A valid message of `envs` × `steps` with random finite values, random episode ends, one
/// final observation per truncated-only step, episode summaries in valid columns, and slots
/// or none.
fn valid_message() -> impl Strategy<Value = pb::RolloutFragment> {
    (1usize..4, 1usize..=FRAGMENT_STEPS as usize).prop_flat_map(|(envs, steps)| {
        let n = envs * steps;
        let values = |len: usize| prop::collection::vec(-5.0f32..5.0, len);
        let ends = prop::collection::vec((any::<bool>(), any::<bool>()), n);
        let episodes = prop::collection::vec((0..envs as u32, -300.0f64..300.0, 1i32..=3), 0..3);
        let slots = prop_oneof![Just(Vec::new()), prop::collection::vec(any::<u32>(), envs)];
        let ids = (any::<u64>(), any::<u64>(), any::<u64>());
        (
            ids,
            (values(n * OBS), values(n * ACT), values(n), values(n)),
            ends,
            values(OBS),
            values(envs * OBS),
            episodes,
            slots,
        )
            .prop_map(
                move |(ids, arrays, ends, last_obs, bootstrap, episodes, slots)| {
                    let (terminated, truncated): (Vec<bool>, Vec<bool>) = ends.into_iter().unzip();
                    let final_observations = (0..n)
                        .filter(|&k| truncated[k] && !terminated[k])
                        .map(|k| pb::FinalObservation {
                            step: (k / envs) as u32,
                            env: (k % envs) as u32,
                            observation: last_obs.clone(),
                        })
                        .collect();
                    pb::RolloutFragment {
                        env_frames: 0,
                        actor_id: ids.0,
                        sequence: ids.1,
                        policy_version: ids.2,
                        num_envs: envs as u32,
                        num_steps: steps as u32,
                        observations: arrays.0,
                        actions: arrays.1,
                        log_probs: arrays.2,
                        rewards: arrays.3,
                        terminated,
                        truncated,
                        final_observations,
                        bootstrap_observations: bootstrap,
                        episodes: episodes
                            .into_iter()
                            .map(|(env, episode_return, outcome)| pb::EpisodeSummary {
                                env,
                                seed: 1,
                                episode_return,
                                length: 10,
                                outcome,
                                final_x: 2.0,
                            })
                            .collect(),
                        slots,
                    }
                },
            )
    })
}

/// One way of damaging a valid message; the numbers pick positions and values.
#[derive(Clone, Debug)]
enum Damage {
    None,
    /// One of the seven arrays one element longer or shorter.
    OffByOne {
        array: usize,
        longer: bool,
    },
    /// NaN, +inf or -inf at a position of one of the five float arrays.
    NonFinite {
        array: usize,
        at: usize,
        value: f32,
    },
    /// A NaN or infinity in a final observation (when there is one) or an episode summary.
    NonFiniteExtra {
        in_episode: bool,
        value: f32,
    },
    /// num_envs or num_steps set to 0.
    Zero {
        envs: bool,
    },
    /// num_envs or num_steps so large that the fragment exceeds the per-fragment limit.
    Huge {
        envs: bool,
        value: u32,
    },
    /// A final observation's step or env index out of range.
    FinalOutOfRange {
        step: bool,
        by: u32,
    },
    /// A final observation one value short or long.
    FinalWrongWidth {
        longer: bool,
    },
    /// A truncation without its final observation.
    FinalMissing,
    /// A final observation where no episode was truncated, or a second one for a step.
    FinalExtra {
        at: usize,
    },
    /// An episode summary in an env column that does not exist.
    EpisodeOutOfRange {
        by: u32,
    },
    /// An episode outcome outside FELL, FINISHED, TIME_LIMIT.
    BadOutcome {
        outcome: i32,
    },
    /// Slots given, but not one per env.
    WrongSlots {
        extra: bool,
    },
}

fn non_finite() -> impl Strategy<Value = f32> {
    prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY)]
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        Just(Damage::None),
        (0usize..7, any::<bool>()).prop_map(|(array, longer)| Damage::OffByOne { array, longer }),
        (0usize..5, any::<usize>(), non_finite())
            .prop_map(|(array, at, value)| Damage::NonFinite { array, at, value }),
        (any::<bool>(), non_finite())
            .prop_map(|(in_episode, value)| Damage::NonFiniteExtra { in_episode, value }),
        any::<bool>().prop_map(|envs| Damage::Zero { envs }),
        (any::<bool>(), 32_769u32..=u32::MAX)
            .prop_map(|(envs, value)| Damage::Huge { envs, value }),
        (any::<bool>(), 0u32..1000).prop_map(|(step, by)| Damage::FinalOutOfRange { step, by }),
        any::<bool>().prop_map(|longer| Damage::FinalWrongWidth { longer }),
        Just(Damage::FinalMissing),
        any::<usize>().prop_map(|at| Damage::FinalExtra { at }),
        (0u32..1000).prop_map(|by| Damage::EpisodeOutOfRange { by }),
        prop_oneof![i32::MIN..=0, 4..=i32::MAX].prop_map(|outcome| Damage::BadOutcome { outcome }),
        any::<bool>().prop_map(|extra| Damage::WrongSlots { extra }),
    ]
}

/// What the learner must answer: `Ok`, or the error kind (`true` for non-finite values,
/// `false` for bad shapes) with a phrase of its message.
type Expected = Result<(), (bool, String)>;

/// Applies `d` to `m` and says what validation must report. Damage that does not apply to
/// this message (no final observation to remove, ...) leaves it valid.
fn damage_message(m: &mut pb::RolloutFragment, d: &Damage) -> Expected {
    let shape = |s: String| Err((false, s));
    let (envs, steps) = (m.num_envs as usize, m.num_steps as usize);
    let n = envs * steps;
    match *d {
        Damage::None => Ok(()),
        Damage::OffByOne { array, longer } => {
            let (name, expected) = match array {
                0 => ("observations", n * OBS),
                1 => ("actions", n * ACT),
                2 => ("log_probs", n),
                3 => ("rewards", n),
                4 => ("terminated", n),
                5 => ("truncated", n),
                _ => ("bootstrap_observations", envs * OBS),
            };
            let grow = |v: &mut Vec<f32>| {
                if longer {
                    v.push(0.0);
                } else {
                    v.pop();
                }
            };
            let flip = |v: &mut Vec<bool>| {
                if longer {
                    v.push(false);
                } else {
                    v.pop();
                }
            };
            match array {
                0 => grow(&mut m.observations),
                1 => grow(&mut m.actions),
                2 => grow(&mut m.log_probs),
                3 => grow(&mut m.rewards),
                4 => flip(&mut m.terminated),
                5 => flip(&mut m.truncated),
                _ => grow(&mut m.bootstrap_observations),
            }
            let got = if longer { expected + 1 } else { expected - 1 };
            shape(format!("{name} has {got} values, expected {expected}"))
        }
        Damage::NonFinite { array, at, value } => {
            let (name, v) = match array {
                0 => ("observations", &mut m.observations),
                1 => ("actions", &mut m.actions),
                2 => ("log_probs", &mut m.log_probs),
                3 => ("rewards", &mut m.rewards),
                _ => ("bootstrap_observations", &mut m.bootstrap_observations),
            };
            let at = at % v.len();
            v[at] = value;
            Err((true, format!("{name}[{at}]")))
        }
        Damage::NonFiniteExtra { in_episode, value } => {
            if !in_episode && let Some(f) = m.final_observations.first_mut() {
                f.observation[0] = value;
                return Err((true, "final observation at step".into()));
            }
            match m.episodes.first_mut() {
                Some(e) => {
                    e.final_x = value;
                    Err((true, "episode summary in env".into()))
                }
                None => Ok(()),
            }
        }
        Damage::Zero { envs: true } => {
            m.num_envs = 0;
            shape("must both be positive".into())
        }
        Damage::Zero { envs: false } => {
            m.num_steps = 0;
            shape("must both be positive".into())
        }
        Damage::Huge { envs, value } => {
            if envs {
                m.num_envs = value;
            } else {
                m.num_steps = value;
            }
            shape("exceed the limit".into())
        }
        Damage::FinalOutOfRange { step, by } => match m.final_observations.last_mut() {
            Some(f) => {
                if step {
                    f.step = m.num_steps + by;
                } else {
                    f.env = m.num_envs + by;
                }
                shape("is out of range".into())
            }
            None => Ok(()),
        },
        Damage::FinalWrongWidth { longer } => match m.final_observations.last_mut() {
            Some(f) => {
                if longer {
                    f.observation.push(0.0);
                } else {
                    f.observation.pop();
                }
                shape("final observation has".into())
            }
            None => Ok(()),
        },
        Damage::FinalMissing => match m.final_observations.pop() {
            Some(_) => shape("no final observation for the truncation".into()),
            None => Ok(()),
        },
        Damage::FinalExtra { at } => {
            let k = at % n;
            m.final_observations.push(pb::FinalObservation {
                step: (k / envs) as u32,
                env: (k % envs) as u32,
                observation: vec![0.0; OBS],
            });
            // Either no truncation there, or it already has its final observation.
            shape("where no episode was truncated (or a duplicate)".into())
        }
        Damage::EpisodeOutOfRange { by } => {
            m.episodes.push(pb::EpisodeSummary {
                env: m.num_envs + by,
                outcome: pb::Outcome::Fell as i32,
                ..Default::default()
            });
            shape("episode in env column".into())
        }
        Damage::BadOutcome { outcome } => {
            m.episodes.push(pb::EpisodeSummary {
                env: 0,
                outcome,
                ..Default::default()
            });
            shape(format!("episode outcome {outcome} is not one of"))
        }
        Damage::WrongSlots { extra } => {
            m.slots = vec![0; envs + if extra { 1 } else { 0 }];
            if !extra && envs == 1 {
                // No slots at all: the ordinary mode.
                return Ok(());
            }
            if !extra {
                m.slots.pop();
            }
            shape("slots for".into())
        }
    }
}

fn env_spec() -> EnvConfig {
    EnvConfig::new(EnvId::BipedalWalker)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Well-formed messages (random shapes and values), each damaged in at most one way
    /// (an array off by one, NaN/inf at a random position, zero or huge num_envs/num_steps,
    /// final-observation indices or widths wrong, a missing or extra final observation, an
    /// episode in a column that does not exist, an unknown outcome, slots not one per env),
    /// sent through the wire encoding: valid ones decode to the same fragment, and every
    /// damaged one is refused with the documented FragmentError, the matching Rejection
    /// (same message) and INVALID_ARGUMENT. Nothing panics.
    #[test]
    fn damaged_fragments_get_the_documented_error(mut m in valid_message(), d in damage()) {
        let expected = damage_message(&mut m, &d);
        // Through the wire, as the server receives it.
        let m = pb::RolloutFragment::decode(m.encode_to_vec().as_slice()).expect("well-formed");
        let domain = fragment_from_pb(m.clone())
            .and_then(|f| f.validate(OBS, ACT, FRAGMENT_STEPS as usize * 4096).map(|()| f));
        let served = decode_fragment(m.clone(), &env_spec(), FRAGMENT_STEPS, 1);
        match (&expected, domain, served) {
            (Ok(()), Ok(f), Ok(g)) => {
                prop_assert_eq!(&f, &g);
                prop_assert_eq!(f.steps(), (m.num_envs * m.num_steps) as usize);
            }
            (Err((non_finite, phrase)), Err(e), Err(r)) => {
                let (kind_ok, message) = match (&e, *non_finite) {
                    (FragmentError::NonFinite(msg), true) => (true, msg),
                    (FragmentError::BadShape(msg), false) => (true, msg),
                    (FragmentError::NonFinite(msg) | FragmentError::BadShape(msg), _) => {
                        (false, msg)
                    }
                };
                prop_assert!(kind_ok, "{d:?}: wrong kind {e:?}");
                prop_assert!(message.contains(phrase.as_str()), "{d:?}: {message:?} lacks {phrase:?}");
                let same = match &r {
                    Rejection::NonFinite(msg) => *non_finite && msg == message,
                    Rejection::BadShape(msg) => !*non_finite && msg == message,
                    _ => false,
                };
                prop_assert!(same, "{d:?}: rejection {r:?} does not match {e:?}");
                prop_assert_eq!(Status::from(r).code(), Code::InvalidArgument);
            }
            (expected, domain, served) => {
                prop_assert!(false, "{d:?}: expected {expected:?}, got {domain:?} / {served:?}");
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Admission: arbitrary actor ids, versions and sequence numbers against a model.
// ---------------------------------------------------------------------------------------

/// One step of a client (or several) talking to the books.
#[derive(Clone, Debug)]
enum Op {
    Register {
        envs: u32,
    },
    Deregister {
        pick: u64,
    },
    /// An update raises the learner's version by one.
    Update,
    /// A fragment from actor `pick` (an id near the registered ones, or any u64) with a
    /// version and sequence near the expected ones, or any u64.
    Admit {
        pick: u64,
        version: Offset,
        sequence: Offset,
        envs_off: bool,
        steps: u32,
    },
}

/// A value relative to the one the books expect: that one, one off either way, or any.
#[derive(Clone, Copy, Debug)]
enum Offset {
    Near(i8),
    Any(u64),
}

impl Offset {
    fn resolve(self, around: u64) -> u64 {
        match self {
            Offset::Near(d) => around.saturating_add_signed(i64::from(d)),
            Offset::Any(v) => v,
        }
    }
}

fn offset() -> impl Strategy<Value = Offset> {
    prop_oneof![
        6 => (-2i8..=1).prop_map(Offset::Near),
        1 => any::<u64>().prop_map(Offset::Any),
    ]
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        2 => (1u32..4).prop_map(|envs| Op::Register { envs }),
        1 => any::<u64>().prop_map(|pick| Op::Deregister { pick }),
        2 => Just(Op::Update),
        12 => (
            prop_oneof![4 => 0u64..8, 1 => any::<u64>()],
            offset(),
            offset(),
            prop::bool::weighted(0.1),
            prop_oneof![9 => 1u32..=16, 1 => 17u32..64],
        )
            .prop_map(|(pick, version, sequence, envs_off, steps)| Op::Admit {
                pick,
                version,
                sequence,
                envs_off,
                steps,
            }),
    ]
}

/// What the books should know: registered actors' env counts and next sequences, the version.
#[derive(Default)]
struct Model {
    actors: std::collections::BTreeMap<u64, (u32, u64)>,
    next_id: u64,
    version: u64,
}

const MAX_LAG: u64 = 1;
const MODEL_FRAGMENT_STEPS: u32 = 16;

impl Model {
    /// The documented order: unknown actor, shape against the registration, steps over
    /// fragment_steps, future version, sequence; then lag decides queue or stale, and the
    /// sequence is consumed.
    fn admit(&mut self, actor: u64, envs: u32, steps: u32, version: u64, seq: u64) -> Expected2 {
        let Some((registered, next)) = self.actors.get_mut(&actor) else {
            return Err(Rejection::UnknownActor(actor));
        };
        if envs != *registered || steps > MODEL_FRAGMENT_STEPS {
            return Err(Rejection::BadShape(String::new()));
        }
        if version > self.version {
            return Err(Rejection::FutureVersion {
                actor,
                version,
                current: self.version,
            });
        }
        if seq != *next {
            return Err(Rejection::BadSequence {
                actor,
                got: seq,
                expected: *next,
            });
        }
        *next += 1;
        let lag = self.version - version;
        Ok(if lag > MAX_LAG {
            Admission::Stale { lag }
        } else {
            Admission::Queue { lag }
        })
    }
}

type Expected2 = Result<Admission, Rejection>;

fn shell(
    actor: u64,
    seq: u64,
    version: u64,
    envs: u32,
    steps: u32,
) -> stride_common::rollout::Fragment {
    stride_common::rollout::Fragment {
        actor_id: actor,
        sequence: seq,
        policy_version: version,
        num_envs: envs as usize,
        num_steps: steps as usize,
        ..Default::default()
    }
}

fn update_report() -> UpdateReport {
    UpdateReport {
        stats: UpdateStats::default(),
        seconds: 0.0,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Any sequence of registrations, deregistrations, updates and fragments with arbitrary
    /// actor ids, versions and sequence numbers: admission never panics and decides exactly
    /// as the documented checks say: an unknown actor is UnknownActor, a version above the
    /// learner's is FutureVersion, a repeated or skipped sequence is BadSequence (all
    /// FAILED_PRECONDITION, counted), a wrong shape is BadShape; the rest are queued or
    /// dropped as stale by their lag, and only those consume a sequence number.
    #[test]
    fn admission_follows_the_documented_checks(ops in prop::collection::vec(op(), 1..80)) {
        let t = Instant::now();
        let mut board = Board::new(
            "BipedalWalker-v3",
            u64::MAX,
            MAX_LAG,
            MODEL_FRAGMENT_STEPS,
            Duration::from_secs(10),
            t,
        );
        let mut model = Model { next_id: 1, ..Model::default() };
        let mut refused = 0u64;
        for op in ops {
            match op {
                Op::Register { envs } => {
                    let id = board.register("a".into(), "p".into(), envs, t);
                    prop_assert_eq!(id, model.next_id);
                    model.actors.insert(id, (envs, 0));
                    model.next_id += 1;
                }
                Op::Deregister { pick } => {
                    let known = model.actors.remove(&pick).is_some();
                    prop_assert_eq!(board.deregister(pick).is_ok(), known);
                }
                Op::Update => {
                    model.version += 1;
                    board.record_update(model.version, update_report(), t);
                }
                Op::Admit { pick, version, sequence, envs_off, steps } => {
                    let (envs, next) = model.actors.get(&pick).copied().unwrap_or((1, 0));
                    let envs = if envs_off { envs + 1 } else { envs };
                    let version = version.resolve(model.version);
                    let seq = sequence.resolve(next);
                    let f = shell(pick, seq, version, envs, steps);
                    let got = board.admit(&f, t);
                    let want = model.admit(pick, envs, steps, version, seq);
                    match (&got, &want) {
                        (Err(Rejection::BadShape(_)), Err(Rejection::BadShape(_))) => {}
                        _ => prop_assert_eq!(&got, &want),
                    }
                    if let Err(r) = got {
                        let code = Status::from(r.clone()).code();
                        let expected_code = match r {
                            Rejection::BadShape(_) => Code::InvalidArgument,
                            _ => Code::FailedPrecondition,
                        };
                        prop_assert_eq!(code, expected_code);
                        board.count(&r);
                        refused += 1;
                    }
                }
            }
        }
        let r = board.rejections();
        prop_assert_eq!(
            r.unknown_actor + r.bad_shape + r.future_version + r.bad_sequence,
            refused
        );
    }
}

// ---------------------------------------------------------------------------------------
// The per-actor rate limit, on the books with simulated time.
// ---------------------------------------------------------------------------------------

fn limited_board(t: Instant, limit: RateLimit, fragment_steps: u32) -> Board {
    Board::new(
        "BipedalWalker-v3",
        u64::MAX,
        u64::MAX,
        fragment_steps,
        Duration::from_secs(10),
        t,
    )
    .with_rate_limit(limit)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Whatever the timing of an actor's fragments, the env steps admitted from it never
    /// exceed its bucket (burst) plus the rate times the time since it registered; refused
    /// fragments are RateLimited with RESOURCE_EXHAUSTED and do not use up their sequence
    /// number.
    #[test]
    fn the_rate_limit_bounds_what_one_actor_gets_in(
        rate in 1u64..10_000,
        burst in 1u32..4,
        sends in prop::collection::vec((0u64..200, 1u32..=8), 1..60),
    ) {
        let t0 = Instant::now();
        let limit = RateLimit { steps_per_second: rate, burst_fragments: burst };
        let mut b = limited_board(t0, limit, 8);
        let id = b.register("greedy".into(), "p".into(), 2, t0);
        let (mut now, mut seq, mut admitted) = (t0, 0u64, 0u64);
        for (gap_ms, steps) in sends {
            now += Duration::from_millis(gap_ms);
            match b.admit(&shell(id, seq, 0, 2, steps), now) {
                Ok(_) => {
                    seq += 1;
                    admitted += u64::from(steps) * 2;
                }
                Err(r) => {
                    let limited = matches!(r, Rejection::RateLimited { actor, .. } if actor == id);
                    prop_assert!(limited, "{r:?}");
                    prop_assert_eq!(Status::from(r).code(), Code::ResourceExhausted);
                }
            }
            let allowance = limit.burst_steps(2, 8) as f64
                + rate as f64 * now.duration_since(t0).as_secs_f64();
            prop_assert!(admitted as f64 <= allowance + 1e-6, "{admitted} > {allowance}");
        }
    }

    /// An actor that sends no faster than the rate, whatever its pauses and bursts up to the
    /// burst size, is never refused.
    #[test]
    fn an_actor_within_the_rate_is_never_refused(
        burst in 1u32..8,
        pauses in prop::collection::vec((0u32..8, 0u64..3), 1..40),
    ) {
        let (rate, steps) = (1000u64, 100u32);
        let t0 = Instant::now();
        let limit = RateLimit { steps_per_second: rate, burst_fragments: burst };
        let mut b = limited_board(t0, limit, 50);
        let id = b.register("honest".into(), "p".into(), 2, t0);
        let (mut now, mut seq) = (t0, 0u64);
        for (count, extra_ms) in pauses {
            // `count` fragments at once (at most the burst), then a pause long enough to
            // earn them back at the rate.
            for _ in 0..count.min(burst) {
                prop_assert!(b.admit(&shell(id, seq, 0, 2, steps / 2), now).is_ok());
                seq += 1;
            }
            let earn = u64::from(count.min(burst)) * u64::from(steps) * 1000 / rate;
            now += Duration::from_millis(earn + extra_ms);
        }
    }
}

/// The default limit never touches an honest actor: with the defaults (1M env steps per
/// second, bursts of 64 fragments, 256-step fragments), an 8-env actor sending a full
/// fragment every 2 ms (1M steps per second, 25 times what one stepping thread manages on
/// the development machine) for a simulated minute, then all 64 fragments a stalled
/// actor could have buffered at once after a 10 s pause, is never refused.
#[test]
fn the_default_rate_limit_never_slows_an_honest_actor() {
    let config = LearnerConfig::new(
        "127.0.0.1:0".parse().expect("address"),
        TrainConfig::default(),
        "t",
    );
    let t0 = Instant::now();
    let mut b = limited_board(t0, config.rate_limit(), config.fragment_steps);
    let id = b.register("honest".into(), "p".into(), 8, t0);
    let (mut now, mut seq) = (t0, 0u64);
    let fragment = |seq| shell(id, seq, 0, 8, config.fragment_steps);
    let per_fragment = Duration::from_micros(2048);
    while now < t0 + Duration::from_secs(60) {
        assert!(b.admit(&fragment(seq), now).is_ok(), "refused at {seq}");
        seq += 1;
        now += per_fragment;
    }
    now += Duration::from_secs(10);
    for _ in 0..config.actor_burst_fragments {
        assert!(
            b.admit(&fragment(seq), now).is_ok(),
            "burst refused at {seq}"
        );
        seq += 1;
    }
    // One more at the same instant is over the burst.
    assert!(matches!(
        b.admit(&fragment(seq), now),
        Err(Rejection::RateLimited {
            steps_per_second: 1_000_000,
            burst_steps: 131_072,
            ..
        })
    ));
}

// ---------------------------------------------------------------------------------------
// A real server under abuse.
// ---------------------------------------------------------------------------------------

/// Every wait of the abuse tests: generous, since floods load the machine.
const DEADLINE: Duration = Duration::from_secs(20);

/// The service tests' server config (tiny net, 2 × 16 fragments, 64 KiB messages) with a
/// budget that is never reached.
fn learner_config() -> LearnerConfig {
    let mut c = tests::learner_config(u64::MAX / 2);
    // The honest actors here tag fragments with version 0 throughout.
    c.max_policy_lag = 1_000_000;
    c
}

async fn register(c: &mut Client, name: &str) -> u64 {
    tests::register(c, name).await.actor_id
}

/// A valid 2 × 16 fragment of random values (no episode ends).
fn fragment(actor: u64, sequence: u64, seed: u64) -> pb::RolloutFragment {
    let n = (ENVS * STEPS) as usize;
    let mut rng = rng_from_seed(seed, 91);
    let mut draw = |len: usize| {
        let mut v = vec![0.0; len];
        fill_standard_normal(&mut rng, &mut v);
        v
    };
    pb::RolloutFragment {
        env_frames: 0,
        actor_id: actor,
        sequence,
        policy_version: 0,
        num_envs: ENVS,
        num_steps: STEPS,
        observations: draw(n * OBS),
        actions: draw(n * ACT),
        log_probs: vec![-4.0; n],
        rewards: draw(n),
        terminated: vec![false; n],
        truncated: vec![false; n],
        final_observations: vec![],
        bootstrap_observations: draw(ENVS as usize * OBS),
        episodes: vec![],
        slots: vec![],
    }
}

async fn push(
    c: &mut Client,
    fragments: Vec<pb::RolloutFragment>,
) -> Result<pb::PushRolloutsReply, Status> {
    tests::push_within(DEADLINE, c, fragments).await
}

async fn status(c: &mut Client) -> pb::TrainingStatus {
    timeout(DEADLINE, c.get_status(pb::StatusRequest {}))
        .await
        .expect("status in time")
        .expect("status")
        .into_inner()
}

async fn wait_for(
    c: &mut Client,
    what: &str,
    ready: impl Fn(&pb::TrainingStatus) -> bool,
) -> pb::TrainingStatus {
    let deadline = Instant::now() + DEADLINE;
    loop {
        let s = status(c).await;
        if ready(&s) {
            return s;
        }
        assert!(Instant::now() < deadline, "never reached {what}: {s:?}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn rejections(s: &pb::TrainingStatus) -> pb::RejectionCounts {
    s.rejections.expect("rejection counts")
}

/// Median, 99th percentile and maximum, in milliseconds.
fn percentiles(samples: &mut [Duration]) -> (f64, f64, f64) {
    assert!(!samples.is_empty(), "no samples");
    samples.sort_unstable();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let at = |q: usize| samples[(samples.len() * q / 100).min(samples.len() - 1)];
    (ms(at(50)), ms(at(99)), ms(samples[samples.len() - 1]))
}

/// Polls GetStatus on its own connection every 5 ms until `stop` is cancelled; returns the
/// latency of each call.
fn poll_status(addr: SocketAddr, stop: CancellationToken) -> JoinHandle<Vec<Duration>> {
    tokio::spawn(async move {
        let mut c = client(addr).await;
        let mut samples = Vec::new();
        while !stop.is_cancelled() {
            let t = Instant::now();
            status(&mut c).await;
            samples.push(t.elapsed());
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        samples
    })
}

/// An oversized fragment: 80 KB of random floats on the wire (over the 64 KiB limit before
/// decompression), or 80 KB of zeros that compress to almost nothing and exceed the limit
/// only once decompressed.
fn oversized(actor: u64, random: bool, seed: u64) -> pb::RolloutFragment {
    let mut f = fragment(actor, 0, seed);
    let mut big = vec![0.0; 20_000];
    if random {
        fill_standard_normal(&mut rng_from_seed(seed, 3), &mut big);
    }
    f.observations = big;
    f
}

/// GetStatus p99 during the flood. Runs of the dev build on the shared 2-core development
/// machine (load average 2-5 from other work) measured 3.7-9.1 ms alone, 11.5-19.9 ms with
/// the rest of the learner's tests running beside it, and up to 35 ms with two more cores'
/// worth of busy loops on top; the figures quoted for this test are 6-15 ms. 60 ms is over
/// half again the worst of those, and a status path ten times slower than quoted reaches it.
const FLOOD_STATUS_P99_MS: f64 = 60.0;
/// The honest actor's push (of two fragments) p99 during the flood: the same runs measured
/// 7.1-8.6 ms alone, 12.9-22.9 ms beside the other tests and up to 41 ms with the busy loops;
/// quoted 7-17 ms. 100 ms is over twice the worst, and an honest actor slowed ten times from
/// the quoted figures crosses it (or comes close, from the fastest).
const FLOOD_PUSH_P99_MS: f64 = 100.0;
/// Fewest oversized messages refused in the flood's 1.5 s: the same runs refused 352-2,126
/// (600-1,500 quoted); below 100 the refusal path is several times slower than the slowest.
const FLOOD_MIN_REFUSED: u64 = 100;

/// (a) A flood of oversized messages from two clients on their own connections, each
/// message refused with RESOURCE_EXHAUSTED and counted as oversized, while an honest actor
/// on another connection goes on streaming fragments that are all accepted and trained on,
/// and GetStatus on a third connection keeps answering (latency measured before and during
/// the flood; the bounds above leave room for the suite sharing two cores).
#[tokio::test]
async fn an_oversized_flood_is_refused_while_an_honest_actor_trains() {
    let server = start(learner_config()).await;
    let addr = server.addr;
    let mut honest = client(addr).await;
    let good = register(&mut honest, "honest").await;

    // Status latency on a quiet learner, for comparison.
    let stop = CancellationToken::new();
    let quiet = poll_status(addr, stop.clone());
    tokio::time::sleep(Duration::from_millis(500)).await;
    stop.cancel();
    let mut quiet = quiet.await.expect("poller");

    let flood_stop = CancellationToken::new();
    let mut flooders = Vec::new();
    for k in 0..2u64 {
        let stop = flood_stop.clone();
        flooders.push(tokio::spawn(async move {
            let mut c = client(addr).await;
            let id = register(&mut c, "flood").await;
            let mut sent = 0u64;
            while !stop.is_cancelled() && sent < 5000 {
                let random = sent.is_multiple_of(2);
                let err = push(&mut c, vec![oversized(id, random, k * 1000 + sent)])
                    .await
                    .expect_err("oversized is refused");
                assert_eq!(err.code(), Code::ResourceExhausted, "{}", err.message());
                let phrase = if random { "too large" } else { "size limit" };
                assert!(err.message().contains(phrase), "{}", err.message());
                sent += 1;
            }
            sent
        }));
    }
    let poll_stop = CancellationToken::new();
    let during = poll_status(addr, poll_stop.clone());
    // Let the flood get going, then stream honest fragments through it.
    tokio::time::sleep(Duration::from_millis(200)).await;
    // The honest actor streams through 1.5 s of flood, 2 fragments (one batch) at a time.
    let flood_end = Instant::now() + Duration::from_millis(1500);
    let mut honest_fragments = 0u64;
    let mut honest_calls = Vec::new();
    while Instant::now() < flood_end {
        let t = Instant::now();
        let batch = (0..2).map(|k| fragment(good, honest_fragments + k, honest_fragments + k));
        let reply = push(&mut honest, batch.collect())
            .await
            .expect("the honest actor is unaffected");
        honest_calls.push(t.elapsed());
        assert_eq!(reply.accepted, 2);
        honest_fragments += 2;
    }
    wait_for(&mut honest, "the honest steps trained on", |s| {
        s.env_steps == honest_fragments * u64::from(ENVS * STEPS)
    })
    .await;
    flood_stop.cancel();
    let mut flood_calls = 0;
    for f in flooders {
        flood_calls += f.await.expect("flooder");
    }
    poll_stop.cancel();
    let mut during = during.await.expect("poller");

    let s = wait_for(&mut honest, "every oversized message counted", |s| {
        rejections(s).oversized == flood_calls
    })
    .await;
    assert_eq!(
        s.policy_version,
        honest_fragments * u64::from(ENVS * STEPS) / 64,
        "every batch trained"
    );
    let r = rejections(&s);
    assert_eq!(r.bad_shape + r.non_finite + r.other + r.rate_limited, 0);
    let (q50, q99, qmax) = percentiles(&mut quiet);
    let (d50, d99, dmax) = percentiles(&mut during);
    let (h50, h99, hmax) = percentiles(&mut honest_calls);
    eprintln!(
        "oversized flood: {flood_calls} refused messages; GetStatus quiet p50 {q50:.2} ms p99 \
         {q99:.2} ms max {qmax:.2} ms ({} calls); during the flood p50 {d50:.2} ms p99 {d99:.2} \
         ms max {dmax:.2} ms ({} calls); {honest_fragments} honest fragments accepted, push \
         of 2 p50 {h50:.2} ms p99 {h99:.2} ms max {hmax:.2} ms",
        quiet.len(),
        during.len()
    );
    assert!(
        flood_calls >= FLOOD_MIN_REFUSED,
        "the flood ran ({flood_calls} messages, at least {FLOOD_MIN_REFUSED} expected)"
    );
    assert!(
        d99 < FLOOD_STATUS_P99_MS,
        "GetStatus p99 {d99:.1} ms during the flood, over {FLOOD_STATUS_P99_MS} ms"
    );
    assert!(
        h99 < FLOOD_PUSH_P99_MS,
        "the honest actor's push p99 {h99:.1} ms during the flood, over {FLOOD_PUSH_P99_MS} ms"
    );
    server.stop().await;
}

/// (b) More streams than `max_concurrent_streams` on one connection, from a conforming
/// HTTP/2 client (tonic): the extra streams wait in the client until a stream ends (the
/// server never sees them), and a call on the crowded connection waits too, while a
/// GetStatus on another connection is answered at once. Every stream gets its turn.
#[tokio::test]
async fn extra_streams_on_one_connection_wait_and_other_connections_are_served() {
    let mut config = learner_config();
    config.max_concurrent_streams = 4;
    let server = start(config).await;
    let mut crowded = client(server.addr).await;
    let mut other = client(server.addr).await;
    let mut ids = Vec::new();
    for i in 0..6 {
        ids.push(register(&mut crowded, &format!("stream-{i}")).await);
    }
    // Six upload streams on one connection, each sending one fragment and staying open.
    let mut senders = Vec::new();
    let mut calls = Vec::new();
    for (i, &id) in ids.iter().enumerate() {
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        tx.send(fragment(id, 0, i as u64)).await.expect("queued");
        senders.push(tx);
        let mut c = crowded.clone();
        calls.push(tokio::spawn(async move {
            c.push_rollouts(ReceiverStream::new(rx)).await
        }));
        // In order, so that the first four are the ones that open.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let connected = |s: &pb::TrainingStatus| {
        s.actors
            .iter()
            .filter(|a| a.connected)
            .map(|a| a.actor_id)
            .collect::<Vec<_>>()
    };
    wait_for(&mut other, "four open streams", |s| connected(s).len() == 4).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let t = Instant::now();
    let s = status(&mut other).await;
    let other_ms = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(connected(&s), ids[..4], "only four streams are open");
    // A call on the crowded connection waits for a free stream.
    let waited = timeout(
        Duration::from_millis(300),
        crowded.get_status(pb::StatusRequest {}),
    )
    .await;
    assert!(waited.is_err(), "the crowded connection has no free stream");
    // Ending one stream lets a waiting one open.
    drop(senders.remove(0));
    let s = wait_for(&mut other, "the fifth stream open", |s| {
        connected(s).contains(&ids[4])
    })
    .await;
    assert_eq!(connected(&s).len(), 4);
    senders.clear();
    for call in calls {
        let reply = timeout(DEADLINE, call)
            .await
            .expect("every stream ends")
            .expect("no panic")
            .expect("accepted")
            .into_inner();
        assert_eq!(reply.accepted, 1);
    }
    wait_for(&mut other, "every stream's fragment booked", |s| {
        s.actors.iter().all(|a| a.fragments_accepted == 1)
    })
    .await;
    eprintln!(
        "stream limit 4: 6 streams on one connection, 4 open and 2 waiting in the client; \
         GetStatus on another connection meanwhile took {other_ms:.2} ms"
    );
    server.stop().await;
}

/// An HTTP/2 frame: 24-bit length, type, flags, stream id, payload.
fn h2_frame(kind: u8, flags: u8, stream: u32, payload: &[u8]) -> Vec<u8> {
    let len = payload.len() as u32;
    let mut f = vec![(len >> 16) as u8, (len >> 8) as u8, len as u8, kind, flags];
    f.extend(stream.to_be_bytes());
    f.extend(payload);
    f
}

/// HPACK "literal header field without indexing, new name", no Huffman coding.
fn hpack(name: &str, value: &str) -> Vec<u8> {
    assert!(name.len() < 127 && value.len() < 127);
    let mut b = vec![0x00, name.len() as u8];
    b.extend(name.as_bytes());
    b.push(value.len() as u8);
    b.extend(value.as_bytes());
    b
}

/// (b, continued) A client that ignores the advertised SETTINGS_MAX_CONCURRENT_STREAMS
/// (raw HTTP/2 frames on a TCP socket) and opens 7 PushRollouts streams with a limit of 4:
/// the server (h2) resets the 3 extra streams with REFUSED_STREAM, keeps the connection,
/// and a GetStatus on another connection is answered meanwhile.
#[tokio::test]
async fn streams_beyond_the_limit_are_refused_to_a_client_that_ignores_it() {
    const HEADERS: u8 = 0x1;
    const RST_STREAM: u8 = 0x3;
    const SETTINGS: u8 = 0x4;
    const GOAWAY: u8 = 0x7;
    const END_HEADERS: u8 = 0x4;
    const ACK: u8 = 0x1;
    const REFUSED_STREAM: u32 = 0x7;
    let mut config = learner_config();
    config.max_concurrent_streams = 4;
    let server = start(config).await;
    let mut sock = TcpStream::connect(server.addr).await.expect("connect");
    let mut out = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n".to_vec();
    out.extend(h2_frame(SETTINGS, 0, 0, &[]));
    let mut block = Vec::new();
    for (name, value) in [
        (":method", "POST"),
        (":scheme", "http"),
        (":path", "/stride.v1.Learner/PushRollouts"),
        (":authority", "127.0.0.1"),
        ("content-type", "application/grpc"),
        ("te", "trailers"),
        ("authorization", &format!("Bearer {TOKEN}")),
    ] {
        block.extend(hpack(name, value));
    }
    let ids: Vec<u32> = (0..7).map(|i| 2 * i + 1).collect();
    for &id in &ids {
        // Headers only, no END_STREAM: each call stays open, waiting for fragments.
        out.extend(h2_frame(HEADERS, END_HEADERS, id, &block));
    }
    sock.write_all(&out).await.expect("send");

    let mut refused = Vec::new();
    let read = timeout(Duration::from_secs(5), async {
        while refused.len() < 3 {
            let mut head = [0u8; 9];
            sock.read_exact(&mut head).await.expect("a frame");
            let len =
                (usize::from(head[0]) << 16) | (usize::from(head[1]) << 8) | usize::from(head[2]);
            let (kind, flags) = (head[3], head[4]);
            let stream = u32::from_be_bytes([head[5], head[6], head[7], head[8]]) & 0x7fff_ffff;
            let mut payload = vec![0u8; len];
            sock.read_exact(&mut payload).await.expect("the payload");
            match kind {
                SETTINGS if flags & ACK == 0 => {
                    sock.write_all(&h2_frame(SETTINGS, ACK, 0, &[]))
                        .await
                        .expect("ack");
                }
                RST_STREAM => {
                    let code = u32::from_be_bytes([payload[0], payload[1], payload[2], payload[3]]);
                    assert_eq!(code, REFUSED_STREAM, "stream {stream} reset with {code}");
                    refused.push(stream);
                }
                GOAWAY => panic!("the server closed the connection: {payload:?}"),
                _ => {}
            }
        }
    })
    .await;
    assert!(read.is_ok(), "refusals in time; got {refused:?}");
    assert_eq!(refused, ids[4..], "the streams past the limit are refused");
    let mut other = client(server.addr).await;
    let t = Instant::now();
    status(&mut other).await;
    eprintln!(
        "stream limit 4, raw client opening 7: streams {refused:?} reset with REFUSED_STREAM; \
         GetStatus on another connection took {:.2} ms",
        t.elapsed().as_secs_f64() * 1e3
    );
    drop(sock);
    server.stop().await;
}

/// (c) The per-actor rate limit on a real server: a greedy actor that pushes fragments
/// back to back gets its burst in and is then refused with RESOURCE_EXHAUSTED (counted as
/// rate_limited), keeps its sequence number and is let in again once its bucket refills,
/// while an honest actor pacing itself under the rate is never refused.
#[tokio::test]
async fn an_actor_over_its_rate_limit_is_refused_and_others_are_not() {
    let mut config = learner_config();
    // 200 env steps per second: a 32-step fragment every 160 ms; bursts of two fragments.
    config.actor_steps_per_second = 200;
    config.actor_burst_fragments = 2;
    let server = start(config).await;
    let mut greedy = client(server.addr).await;
    let mut honest = client(server.addr).await;
    let g = register(&mut greedy, "greedy").await;
    let h = register(&mut honest, "honest").await;

    let pacer = tokio::spawn(async move {
        // 32 steps every 250 ms: 128 steps per second, under the rate.
        for seq in 0..6 {
            let reply = push(&mut honest, vec![fragment(h, seq, 500 + seq)])
                .await
                .expect("the honest actor is never refused");
            assert_eq!(reply.accepted, 1);
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    });
    // One fragment per call, as fast as the learner answers, until refused.
    let mut got_in = 0u64;
    let err = loop {
        match push(&mut greedy, vec![fragment(g, got_in, got_in)]).await {
            Ok(reply) => {
                assert_eq!(reply.accepted, 1);
                got_in += 1;
                assert!(got_in < 20, "never refused");
            }
            Err(err) => break err,
        }
    };
    assert_eq!(err.code(), Code::ResourceExhausted);
    assert!(err.message().contains("rate limit"), "{}", err.message());
    assert!(got_in >= 2, "the burst of two fragments got in: {got_in}");
    let mut other = client(server.addr).await;
    assert_eq!(rejections(&status(&mut other).await).rate_limited, 1);
    // The refused fragment kept its sequence number; once the bucket refills it goes in.
    tokio::time::sleep(Duration::from_millis(400)).await;
    let reply = push(&mut greedy, vec![fragment(g, got_in, 99)])
        .await
        .expect("the bucket refilled");
    assert_eq!(reply.accepted, 1);
    pacer.await.expect("the honest actor");
    let s = wait_for(&mut other, "every accepted fragment booked", |s| {
        s.env_steps == (got_in + 1 + 6) * u64::from(ENVS * STEPS)
    })
    .await;
    assert_eq!(
        rejections(&s).rate_limited,
        1,
        "only the greedy actor was refused"
    );
    let row = |id| s.actors.iter().find(|a| a.actor_id == id).expect("listed");
    assert_eq!(row(h).fragments_accepted, 6);
    assert_eq!(row(g).fragments_accepted, got_in + 1);
    eprintln!(
        "rate limit 200 steps/s, burst 2 fragments: the greedy actor got {got_in} \
         back-to-back fragments in before the refusal, the honest one 6 of 6"
    );
    server.stop().await;
}
