//! How far stride's walker is from Gymnasium's recorded traces, and how fast it steps: the
//! report behind docs/env-fidelity.md.
//!
//! `cargo run --release -p stride-common --example fidelity -- [--velocity N] [--position N]
//! [--discrete] [--json FILE] [--overlay FILE]` replays every recorded run (20 seeds × 6
//! scripts) with the given solver settings (default: the env's, which are Gymnasium's:
//! `--velocity` and `--position` set the iteration counts, `--discrete` turns the
//! time-of-impact sub-steps off), prints the largest errors over steps 1-25 and 1-100 per
//! script, the zero-action fall steps, the random-policy returns (both modes) and the env's
//! single-thread speed; `--json` writes the figures, `--overlay` a CSV of both trajectories
//! for seeds 0-2 (plotted by tools/gym-reference/plot_overlay.py).

use std::fmt::Write as _;
use std::time::Instant;

use stride_common::env::reference::{
    Divergence, data_dir, divergence, load_random_policy, load_traces, random_policy, replay,
    zero_action_episode,
};
use stride_common::env::{BipedalWalker, Env, WalkerConfig};

const SCRIPTS: [&str; 6] = ["zero", "constant", "sine", "random", "stand", "gait"];

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let value = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|i| args.get(i + 1))
            .cloned()
    };
    let mut config = WalkerConfig::normal();
    if let Some(v) = value("--velocity") {
        config.physics.velocity_iterations = v.parse().expect("--velocity N");
    }
    if let Some(v) = value("--position") {
        config.physics.position_iterations = v.parse().expect("--position N");
    }
    if args.iter().any(|a| a == "--discrete") {
        config.physics.continuous = false;
    }
    let traces = load_traces(&data_dir()).expect("recorded traces");
    let p = config.physics;
    let mut json = format!(
        "{{\"velocity_iterations\":{},\"position_iterations\":{},\"continuous\":{},\"scripts\":{{",
        p.velocity_iterations, p.position_iterations, p.continuous
    );
    println!(
        "settings: {} velocity x {} position iterations, continuous collision {}",
        p.velocity_iterations,
        p.position_iterations,
        if p.continuous { "on" } else { "off" }
    );
    println!(
        "{:<9} | steps 1-25: hull angle, joints (rad), hull y (m), contacts equal | steps 1-100",
        "script"
    );
    let mut overlay = String::from(
        "script,seed,step,sim,hull_angle,hull_y,hip0,knee0,hip1,knee1,contact0,contact1\n",
    );
    for (n, script) in SCRIPTS.iter().enumerate() {
        let (mut d25, mut d100) = (Divergence::default(), Divergence::default());
        for t in traces.iter().filter(|t| t.script == *script) {
            let ours = replay(t, config);
            d25 = d25.merge(divergence(&t.rows, &ours, 1, 25));
            d100 = d100.merge(divergence(&t.rows, &ours, 1, 100));
            if t.seed < 3 {
                for (sim, rows) in [("gymnasium", &t.rows), ("stride", &ours)] {
                    for (k, r) in rows.iter().enumerate() {
                        let _ = writeln!(
                            overlay,
                            "{script},{},{k},{sim},{},{},{},{},{},{},{},{}",
                            t.seed,
                            r.obs[0],
                            r.bodies[0][1],
                            r.joints[0].0,
                            r.joints[1].0,
                            r.joints[2].0,
                            r.joints[3].0,
                            r.obs[8],
                            r.obs[13]
                        );
                    }
                }
            }
        }
        let row = |d: &Divergence| {
            format!(
                "{:.1e} {:.1e} {:.1e} {:.3}",
                d.hull_angle,
                d.joint_angle,
                d.hull_y,
                d.contact_agreement()
            )
        };
        println!("{script:<9} | {} | {}", row(&d25), row(&d100));
        let obj = |d: &Divergence| {
            format!(
                "{{\"hull_angle\":{},\"joint_angle\":{},\"hull_y\":{},\"contacts_equal\":{}}}",
                d.hull_angle,
                d.joint_angle,
                d.hull_y,
                d.contact_agreement()
            )
        };
        let sep = if n == 0 { "" } else { "," };
        let _ = write!(
            json,
            "{sep}\"{script}\":{{\"steps_1_25\":{},\"steps_1_100\":{}}}",
            obj(&d25),
            obj(&d100)
        );
    }
    json.push('}');

    let mut env = BipedalWalker::new(config);
    let mut falls = Vec::new();
    for t in traces.iter().filter(|t| t.script == "zero") {
        let (steps, _) = zero_action_episode(&mut env, t.seed);
        falls.push((t.seed, t.rows.len() - 1, steps));
    }
    let worst = falls
        .iter()
        .map(|&(_, g, s)| (s as f64 - g as f64).abs() / g as f64)
        .fold(0.0, f64::max);
    println!(
        "zero action, hull touch-down step (seed: Gymnasium, stride): {}; largest difference {:.1} %",
        falls
            .iter()
            .map(|(s, g, o)| format!("{s}: {g}, {o}"))
            .collect::<Vec<_>>()
            .join("; "),
        100.0 * worst
    );
    let _ = write!(
        json,
        ",\"zero_action_falls\":[{}],\"zero_action_fall_worst_relative_error\":{worst}",
        falls
            .iter()
            .map(|(s, g, o)| format!("[{s},{g},{o}]"))
            .collect::<Vec<_>>()
            .join(",")
    );

    let gym = load_random_policy(&data_dir(), false).expect("recorded returns");
    let ours = random_policy(config, gym.len() as u64);
    let stats = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt();
        (m, sd)
    };
    let (mg, sg) = stats(&gym.iter().map(|e| e.1).collect::<Vec<_>>());
    let (mo, so) = stats(&ours.iter().map(|e| e.0).collect::<Vec<_>>());
    let se = sg / (gym.len() as f64).sqrt();
    if args.iter().any(|a| a == "--episodes") {
        for (g, o) in gym.iter().zip(&ours).take(20) {
            println!(
                "  seed {}: Gymnasium {:.1} in {} steps, stride {:.1} in {}",
                g.0, g.1, g.2, o.0, o.1
            );
        }
    }
    let outs = |v: &[u32]| v.iter().filter(|&&l| l == 1600).count();
    let (tg, to) = (
        outs(&gym.iter().map(|e| e.2).collect::<Vec<_>>()),
        outs(&ours.iter().map(|e| e.1).collect::<Vec<_>>()),
    );
    println!(
        "random policy, {} episodes: Gymnasium {mg:.2} ± {sg:.2} (standard error {se:.2}, {tg} time-outs), stride {mo:.2} ± {so:.2} ({to} time-outs): {:.1} standard errors apart",
        gym.len(),
        (mo - mg).abs() / se
    );
    let _ = write!(
        json,
        ",\"random_policy\":{{\"gymnasium_mean\":{mg},\"gymnasium_std\":{sg},\"stride_mean\":{mo},\"stride_std\":{so},\"gymnasium_time_outs\":{tg},\"stride_time_outs\":{to}}}"
    );

    let gym_hc = load_random_policy(&data_dir(), true).expect("recorded hardcore returns");
    let hardcore = WalkerConfig {
        physics: config.physics,
        ..WalkerConfig::hardcore()
    };
    let ours_hc = random_policy(hardcore, gym_hc.len() as u64);
    let (mgh, sgh) = stats(&gym_hc.iter().map(|e| e.1).collect::<Vec<_>>());
    let (moh, soh) = stats(&ours_hc.iter().map(|e| e.0).collect::<Vec<_>>());
    let seh = sgh / (gym_hc.len() as f64).sqrt();
    println!(
        "hardcore random policy, {} episodes: Gymnasium {mgh:.2} ± {sgh:.2} (standard error {seh:.2}), stride {moh:.2} ± {soh:.2}: {:.1} standard errors apart",
        gym_hc.len(),
        (moh - mgh).abs() / seh
    );
    let _ = write!(
        json,
        ",\"hardcore_random_policy\":{{\"gymnasium_mean\":{mgh},\"gymnasium_std\":{sgh},\"stride_mean\":{moh},\"stride_std\":{soh}}}"
    );

    // Single-thread speed, random actions with auto-reset: the median of 3 runs.
    let mut rates: Vec<f64> = (0..3)
        .map(|run| {
            let mut env = BipedalWalker::new(config);
            let mut rng = stride_common::env::np_random::NpRandom::from_seed(run);
            env.reset(run);
            let steps = 50_000;
            let start = Instant::now();
            for _ in 0..steps {
                let a: [f32; 4] = std::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32);
                let s = env.step(&a).expect("valid action");
                if s.terminated || s.truncated {
                    env.reset(rng.integers(0, 1 << 40) as u64);
                }
            }
            steps as f64 / start.elapsed().as_secs_f64()
        })
        .collect();
    rates.sort_by(f64::total_cmp);
    println!(
        "speed: {:.0} steps/s on one thread (median of 3 runs of 50k random-action steps)",
        rates[1]
    );
    let _ = write!(json, ",\"steps_per_second\":{:.0}}}", rates[1]);

    if let Some(path) = value("--json") {
        std::fs::write(&path, json + "\n").expect("write --json");
    }
    if let Some(path) = value("--overlay") {
        std::fs::write(&path, overlay).expect("write --overlay");
    }
}
