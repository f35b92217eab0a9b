//! stride's LunarLanderContinuous-v3 against Gymnasium's recordings
//! (common/data/gym-reference/lander/, by tools/gym-reference/record_lander.py): seed-exact
//! terrain and initial force, step-by-step traces of five action scripts over 20 seeds, and
//! random-policy returns. docs/lunar-lander.md §3 explains the windows.

use stride_common::env::lander::moon::Moon;
use stride_common::env::lander::reference::{
    LanderRow, LanderTrace, data_dir, load_random_policy, load_traces, random_policy, replay,
};
use stride_common::env::np_random::NpRandom;

const SCRIPTS: [&str; 5] = ["zero", "constant", "sine", "random", "heuristic"];

fn traces() -> Vec<LanderTrace> {
    load_traces(&data_dir()).expect("recorded lander traces")
}

fn seed_of(text: &str) -> u64 {
    text.parse().expect("a seed")
}

#[test]
fn every_terrain_and_initial_force_is_gymnasiums() {
    let text = std::fs::read_to_string(data_dir().join("moons.json")).expect("moons.json");
    let data: serde_json::Value = serde_json::from_str(&text).expect("json");
    let moons = data["moons"].as_array().expect("moons");
    assert!(moons.len() >= 50);
    for m in moons {
        let seed = seed_of(m["seed"].as_str().expect("seed"));
        let mut rng = NpRandom::from_seed(seed);
        let moon = Moon::generate(&mut rng);
        for (k, p) in m["points"].as_array().expect("points").iter().enumerate() {
            let (x, y) = (p[0].as_f64().expect("x"), p[1].as_f64().expect("y"));
            assert_eq!(moon.points[k], (x, y), "seed {seed} point {k}");
        }
        let pad = m["helipad"].as_array().expect("helipad");
        assert_eq!(moon.helipad_x.0, pad[0].as_f64().expect("x1"));
        assert_eq!(moon.helipad_y, pad[2].as_f64().expect("y"));
        // The initial force: the generator's next two draws.
        let force = m["force"].as_array().expect("force");
        for f in force {
            assert_eq!(
                rng.uniform(-1000.0, 1000.0),
                f.as_f64().expect("f"),
                "seed {seed}"
            );
        }
    }
}

/// The largest errors between recorded and replayed rows `1..=last` of one script's runs.
#[derive(Debug, Default)]
struct Errors {
    position: f32,
    angle: f32,
    velocity: f32,
    reward: f32,
    contact_mismatches: usize,
    contact_pairs: usize,
    compared: usize,
}

fn errors(script: &str, last: usize) -> Errors {
    let mut e = Errors::default();
    let runs: Vec<LanderTrace> = traces()
        .into_iter()
        .filter(|t| t.script == script)
        .collect();
    assert_eq!(runs.len(), 20, "{script}: 20 seeds recorded");
    for t in &runs {
        let ours = replay(t);
        for (g, s) in t.rows.iter().zip(&ours).skip(1).take(last) {
            compare(&mut e, g, s);
        }
    }
    e
}

fn compare(e: &mut Errors, g: &LanderRow, s: &LanderRow) {
    let (gb, sb) = (g.bodies[0], s.bodies[0]);
    e.position = e.position.max((gb[0] - sb[0]).hypot(gb[1] - sb[1]));
    e.angle = e.angle.max((gb[2] - sb[2]).abs());
    e.velocity = e.velocity.max((gb[3] - sb[3]).hypot(gb[4] - sb[4]));
    e.reward = e.reward.max((g.reward - s.reward).abs());
    for k in [6, 7] {
        e.contact_pairs += 1;
        e.contact_mismatches += usize::from(g.obs[k] != s.obs[k]);
    }
    e.compared += 1;
}

#[test]
fn every_reset_state_is_gymnasiums() {
    for t in traces().iter().filter(|t| t.script == "zero") {
        let ours = replay(&LanderTrace {
            rows: t.rows[..1].to_vec(),
            ..t.clone()
        });
        for (k, (g, s)) in t.rows[0].obs.iter().zip(&ours[0].obs).enumerate() {
            assert!((g - s).abs() < 1e-6, "seed {} obs[{k}]: {s} vs {g}", t.seed);
        }
    }
}

#[test]
fn every_script_follows_gymnasium_over_whole_episodes() {
    // stride's solver reproduces Box2D's arithmetic, so the runs agree to the last bits
    // through flight, touchdown and rest (today: exactly). Windows: lander position 10 µm,
    // angle 10 µrad, speed 10 µm/s, reward 1e-4, contact flags equal on every (step, leg).
    for script in SCRIPTS {
        let e = errors(script, 1000);
        assert!(e.compared > 1000, "{script}: {e:?}");
        assert!(e.position <= 1e-5, "{script}: {e:?}");
        assert!(e.angle <= 1e-5, "{script}: {e:?}");
        assert!(e.velocity <= 1e-5, "{script}: {e:?}");
        assert!(e.reward <= 1e-4, "{script}: {e:?}");
        assert_eq!(e.contact_mismatches, 0, "{script}: {e:?}");
    }
}

#[test]
fn every_episode_ends_on_the_same_step_and_the_same_way() {
    // Crash, flying off the screen, and coming to rest (Box2D's sleep) at the same step, with
    // the same reward, over all 100 recorded runs; the heuristic's landings end at rest.
    let mut at_rest = 0;
    for t in traces() {
        let ours = replay(&t);
        let (g, s) = (t.rows.last().expect("rows"), ours.last().expect("rows"));
        assert_eq!(
            (ours.len(), s.terminated, s.awake),
            (t.rows.len(), g.terminated, g.awake),
            "seed {} {}",
            t.seed,
            t.script
        );
        if g.terminated {
            assert_eq!(g.reward, s.reward, "seed {} {}", t.seed, t.script);
        }
        at_rest += usize::from(!g.awake);
    }
    assert!(at_rest >= 10, "{at_rest} runs end at rest");
}

#[test]
fn random_policy_returns_match_gymnasiums() {
    let theirs = load_random_policy(&data_dir()).expect("random policy");
    let ours = random_policy(theirs.len() as u64);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let g: Vec<f64> = theirs.iter().map(|e| e.1).collect();
    let s: Vec<f64> = ours.iter().map(|e| e.0).collect();
    let same_length = theirs
        .iter()
        .zip(&ours)
        .filter(|(g, s)| g.2 == s.1 && g.3 == s.2)
        .count();
    assert!(
        (mean(&g) - mean(&s)).abs() < 0.01,
        "mean {} vs {}",
        mean(&s),
        mean(&g)
    );
    assert_eq!(
        same_length, 100,
        "episodes that end on the same step, the same way"
    );
}
