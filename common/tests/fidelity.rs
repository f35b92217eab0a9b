//! stride's walker against Gymnasium's recorded traces (common/data/gym-reference/, recorded
//! by tools/gym-reference/record.py): the same seeds and actions, compared step by step.
//! docs/env-fidelity.md explains the windows; where a window is the target it says
//! so, and the others hold today's agreement so that a change that worsens it fails.

use stride_common::env::reference::{
    Divergence, Trace, data_dir, divergence, load_random_policy, load_traces, random_policy,
    replay, zero_action_episode,
};
use stride_common::env::{BipedalWalker, WalkerConfig};

fn traces() -> Vec<Trace> {
    load_traces(&data_dir()).expect("recorded traces")
}

fn divergence_over(script: &str, last: usize) -> Divergence {
    let traces = traces();
    let runs: Vec<&Trace> = traces.iter().filter(|t| t.script == script).collect();
    assert_eq!(runs.len(), 20, "{script}: 20 seeds recorded");
    runs.iter().fold(Divergence::default(), |d, t| {
        d.merge(divergence(
            &t.rows,
            &replay(t, WalkerConfig::normal()),
            1,
            last,
        ))
    })
}

#[test]
fn every_reset_state_is_gymnasiums() {
    for t in traces() {
        let ours = replay(
            &Trace {
                rows: t.rows[..1].to_vec(),
                ..t.clone()
            },
            WalkerConfig::normal(),
        );
        for (i, (&g, &s)) in t.rows[0].obs.iter().zip(&ours[0].obs).enumerate() {
            assert!((g - s).abs() < 2e-3, "seed {} obs[{i}]: {s} vs {g}", t.seed);
        }
        assert_eq!((ours[0].obs[8], ours[0].obs[13]), (1.0, 1.0));
    }
}

#[test]
fn the_first_step_resolves_the_start_as_box2d_does() {
    // Box2D's first step closes the knees, 0.2 m apart after reset, by position projection:
    // the legs swing forward, the knees fold to about -0.88 and the feet lift off.
    for t in traces().iter().filter(|t| t.script == "zero") {
        let ours = replay(t, WalkerConfig::normal());
        for (b, (g, s)) in t.rows[1].bodies.iter().zip(&ours[1].bodies).enumerate() {
            let position = (g[0] - s[0]).hypot(g[1] - s[1]);
            assert!(position < 0.01, "seed {} body {b}: {position} m", t.seed);
            assert!((g[2] - s[2]).abs() < 0.02, "seed {} body {b} angle", t.seed);
        }
    }
}

#[test]
fn zero_action_steps_1_to_25_meet_the_trajectory_windows() {
    // The windows for hull angle, joint angles and hull height; contact flags agree
    // on 92 % of (step, leg) pairs against a target of 95 %.
    let d = divergence_over("zero", 25);
    assert!(d.hull_angle <= 0.05, "{d:?}");
    assert!(d.joint_angle <= 0.1, "{d:?}");
    assert!(d.hull_y <= 0.02, "{d:?}");
    assert!(d.contact_agreement() >= 0.9, "{d:?}");
}

#[test]
fn zero_action_falls_within_five_percent_of_gymnasium_on_every_seed() {
    let mut env = BipedalWalker::new(WalkerConfig::normal());
    for t in traces().iter().filter(|t| t.script == "zero") {
        let theirs = t.rows.len() - 1;
        assert!(t.rows[theirs].terminated);
        let (ours, last) = zero_action_episode(&mut env, t.seed);
        assert!(last.terminated && last.reward == -100.0, "a fall");
        let error = (ours as f64 - theirs as f64).abs() / theirs as f64;
        assert!(
            error <= 0.05,
            "seed {}: fell after {ours}, Gymnasium {theirs}",
            t.seed
        );
    }
}

#[test]
fn driven_scripts_stay_within_todays_agreement() {
    // Not yet the windows (0.05 rad, 0.1 rad, 0.02 m, 95 %): with the motors driven,
    // the traces part within a few steps (docs/env-fidelity.md). These bounds are today's
    // errors with a quarter of margin, so that a change that worsens them fails.
    for (script, angle, joints, y, contacts) in [
        ("constant", 0.78, 0.75, 0.16, 0.76),
        ("sine", 0.06, 0.61, 0.09, 0.75),
        ("random", 0.33, 2.1, 0.71, 0.73),
        ("stand", 0.21, 0.66, 0.27, 0.65),
        ("gait", 0.06, 0.31, 0.17, 0.55),
    ] {
        let d = divergence_over(script, 25);
        assert!(d.hull_angle <= angle, "{script}: {d:?}");
        assert!(d.joint_angle <= joints, "{script}: {d:?}");
        assert!(d.hull_y <= y, "{script}: {d:?}");
        assert!(d.contact_agreement() >= contacts, "{script}: {d:?}");
    }
}

#[test]
fn random_policy_returns_stay_within_todays_gap_to_gymnasium() {
    // The same NumPy action stream in both simulators. Target: within 3 standard errors of
    // Gymnasium's mean (about 4.3 points); today stride's mean is about 31 points lower
    // (stride's walker drifts backwards while it sits out the time limit, see
    // docs/env-fidelity.md), so this holds the gap to at most 38.
    let gym = load_random_policy(&data_dir()).expect("recorded returns");
    let ours = random_policy(WalkerConfig::normal(), gym.len() as u64);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let theirs: Vec<f64> = gym.iter().map(|e| e.1).collect();
    let ours: Vec<f64> = ours.iter().map(|e| e.0).collect();
    let gap = mean(&ours) - mean(&theirs);
    assert!(
        gap.abs() <= 38.0,
        "stride {} vs Gymnasium {}",
        mean(&ours),
        mean(&theirs)
    );
}
