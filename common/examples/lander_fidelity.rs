//! Prints how closely stride's LunarLanderContinuous-v3 follows Gymnasium's recorded traces:
//! per script, the largest errors over steps 1-50 and 1-1000 and the episodes that end
//! differently. `--seed S --script NAME` prints that run's rows side by side instead.
//!
//! `cargo run --release -p stride-common --example lander_fidelity [-- --seed S --script NAME]`

use stride_common::env::lander::reference::{data_dir, load_traces, replay};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let traces = load_traces(&data_dir()).expect("recorded traces");
    if let (Some(seed), Some(script)) = (arg("--seed"), arg("--script")) {
        let seed: u64 = seed.parse().expect("seed");
        let t = traces
            .iter()
            .find(|t| t.seed == seed && t.script == script)
            .expect("no such run");
        let ours = replay(t);
        let full = std::env::var("LANDER_BODIES").is_ok();
        for (k, (g, s)) in t.rows.iter().zip(&ours).enumerate() {
            if full {
                println!("{k:4} gym {:?}\n     str {:?}", g.bodies, s.bodies);
                continue;
            }
            println!(
                "{k:4} gym x {:.6} y {:.6} a {:.6} vy {:.6} c {:?} r {:.5} t {} awake {} | stride x {:.6} y {:.6} a {:.6} vy {:.6} c {:?} r {:.5} t {} awake {}",
                g.bodies[0][0],
                g.bodies[0][1],
                g.bodies[0][2],
                g.bodies[0][4],
                [g.obs[6], g.obs[7]],
                g.reward,
                g.terminated,
                g.awake,
                s.bodies[0][0],
                s.bodies[0][1],
                s.bodies[0][2],
                s.bodies[0][4],
                [s.obs[6], s.obs[7]],
                s.reward,
                s.terminated,
                s.awake,
            );
        }
        return;
    }
    for script in ["zero", "constant", "sine", "random", "heuristic"] {
        for last in [50, 1000] {
            let (mut pos, mut angle, mut flags, mut pairs) = (0.0f32, 0.0f32, 0, 0);
            let mut ends = Vec::new();
            for t in traces.iter().filter(|t| t.script == script) {
                let ours = replay(t);
                for (g, s) in t.rows.iter().zip(&ours).skip(1).take(last) {
                    pos = pos.max(
                        (g.bodies[0][0] - s.bodies[0][0]).hypot(g.bodies[0][1] - s.bodies[0][1]),
                    );
                    angle = angle.max((g.bodies[0][2] - s.bodies[0][2]).abs());
                    for k in [6, 7] {
                        pairs += 1;
                        flags += usize::from(g.obs[k] == s.obs[k]);
                    }
                }
                let (g, s) = (t.rows.last().expect("rows"), ours.last().expect("rows"));
                if ours.len() != t.rows.len() || g.terminated != s.terminated || g.awake != s.awake
                {
                    ends.push(format!(
                        "seed {} ({} vs {} rows)",
                        t.seed,
                        ours.len(),
                        t.rows.len()
                    ));
                }
            }
            println!(
                "{script:9} steps 1-{last:4}: position {pos:.2e} m, angle {angle:.2e} rad, contact flags {:.1} % equal; ends differ: {}",
                100.0 * flags as f64 / pairs as f64,
                if ends.is_empty() {
                    "none".to_owned()
                } else {
                    ends.join(", ")
                }
            );
        }
    }
}
