//! stride's walker against Gymnasium's recorded traces (common/data/gym-reference/, recorded
//! by tools/gym-reference/record.py): the same seeds and actions, compared step by step.
//! docs/env-fidelity.md explains the windows; where a window is not one of the targets
//! the test says so, and holds today's agreement so that a change that worsens it fails.

use stride_common::env::reference::{
    Divergence, Trace, data_dir, divergence, load_random_policy, load_traces, random_policy,
    replay, zero_action_episode,
};
use stride_common::env::{BipedalWalker, WalkerConfig};

/// The recorded action scripts: open-loop, and two closed-loop controllers replayed open-loop.
const SCRIPTS: [&str; 6] = ["zero", "constant", "sine", "random", "stand", "gait"];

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
    // The reset step is simulated from Gymnasium's creation of the walker.
    for t in traces() {
        let ours = replay(
            &Trace {
                rows: t.rows[..1].to_vec(),
                ..t.clone()
            },
            WalkerConfig::normal(),
        );
        for (i, (&g, &s)) in t.rows[0].obs.iter().zip(&ours[0].obs).enumerate() {
            assert!((g - s).abs() < 1e-5, "seed {} obs[{i}]: {s} vs {g}", t.seed);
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
            assert!(position < 1e-4, "seed {} body {b}: {position} m", t.seed);
            assert!((g[2] - s[2]).abs() < 1e-4, "seed {} body {b} angle", t.seed);
        }
    }
}

#[test]
fn every_script_meets_the_trajectory_windows_over_steps_1_to_25() {
    // The windows: hull angle 0.05 rad, joint angles 0.1 rad, hull height 0.02 m,
    // contact flags equal on 95 % of (step, leg) pairs, over 20 seeds per script.
    for script in SCRIPTS {
        let d = divergence_over(script, 25);
        assert!(d.hull_angle <= 0.05, "{script}: {d:?}");
        assert!(d.joint_angle <= 0.1, "{script}: {d:?}");
        assert!(d.hull_y <= 0.02, "{script}: {d:?}");
        assert!(d.contact_agreement() >= 0.95, "{script}: {d:?}");
    }
}

#[test]
fn every_script_stays_close_over_steps_1_to_100() {
    // No target of the issue: today's largest errors over steps 1-100 (0.12 rad hull angle,
    // 0.16 rad joints, 0.023 m hull height, 99.7 % flags, all from a few chaotic runs) with
    // about half again as margin, so that a change that worsens the match fails.
    for script in SCRIPTS {
        let d = divergence_over(script, 100);
        assert!(d.hull_angle <= 0.2, "{script}: {d:?}");
        assert!(d.joint_angle <= 0.25, "{script}: {d:?}");
        assert!(d.hull_y <= 0.04, "{script}: {d:?}");
        assert!(d.contact_agreement() >= 0.99, "{script}: {d:?}");
    }
}

#[test]
fn zero_action_falls_when_gymnasium_s_walker_falls() {
    // The window is 5 %; the walker falls on the same step on every seed.
    let mut env = BipedalWalker::new(WalkerConfig::normal());
    for t in traces().iter().filter(|t| t.script == "zero") {
        let theirs = t.rows.len() - 1;
        assert!(t.rows[theirs].terminated);
        let (ours, last) = zero_action_episode(&mut env, t.seed);
        assert!(last.terminated && last.reward == -100.0, "a fall");
        assert_eq!(ours as usize, theirs, "seed {}", t.seed);
    }
}

#[test]
fn random_policy_returns_match_gymnasium_s_within_three_standard_errors() {
    // The same NumPy action stream in both simulators, 100 episodes.
    let gym = load_random_policy(&data_dir(), false).expect("recorded returns");
    let ours = random_policy(WalkerConfig::normal(), gym.len() as u64);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let theirs: Vec<f64> = gym.iter().map(|e| e.1).collect();
    let ours: Vec<f64> = ours.iter().map(|e| e.0).collect();
    let m = mean(&theirs);
    let variance = theirs.iter().map(|r| (r - m).powi(2)).sum::<f64>() / (theirs.len() - 1) as f64;
    let standard_error = (variance / theirs.len() as f64).sqrt();
    let gap = mean(&ours) - m;
    assert!(
        gap.abs() <= 3.0 * standard_error,
        "stride {} vs Gymnasium {m} (standard error {standard_error})",
        mean(&ours)
    );
}
