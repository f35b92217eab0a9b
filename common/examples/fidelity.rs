//! Prints how far stride's walker is from the recorded Gymnasium traces.
use stride_common::env::WalkerConfig;
use stride_common::env::reference::{Divergence, data_dir, divergence, load_traces, replay};

fn main() {
    let traces = load_traces(&data_dir()).expect("traces");
    let mut config = WalkerConfig::normal();
    let var = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f32>().ok());
    if let Some(v) = var("SUB") {
        config.physics.substeps = v as usize;
    }
    if let Some(v) = var("PGS") {
        config.physics.pgs_iterations = v as usize;
    }
    if let Some(v) = var("MOTOR") {
        config.physics.motor_factor = v;
    }
    if let Some(v) = var("SKIN") {
        config.physics.terrain_skin = v;
    }
    let scripts = ["zero", "constant", "sine", "random", "stand", "gait"];
    let verbose = std::env::args().any(|a| a == "-v");
    let mut all25 = Divergence::default();
    for script in scripts {
        let (mut d25, mut d100) = (Divergence::default(), Divergence::default());
        let mut falls = Vec::new();
        for t in traces.iter().filter(|t| t.script == script) {
            let ours = replay(t, config);
            let ours = if script == "zero" {
                let mut env = stride_common::env::BipedalWalker::new(config);
                use stride_common::env::Env;
                env.reset(t.seed);
                let mut n = 0;
                loop {
                    n += 1;
                    let s = env.step(&[0.0; 4]).unwrap();
                    if s.terminated || s.truncated {
                        break;
                    }
                }
                falls.push((t.rows.len() - 1, n));
                ours
            } else {
                ours
            };
            d25 = d25.merge(divergence(&t.rows, &ours, 1, 25));
            d100 = d100.merge(divergence(&t.rows, &ours, 1, 100));
            if verbose && t.seed == 0 && script == "zero" {
                for k in 0..3 {
                    println!("step {k}");
                    for b in 0..5 {
                        println!(
                            "  gym {:?}\n  our {:?}",
                            t.rows[k].bodies[b], ours[k].bodies[b]
                        );
                    }
                }
            }
            if verbose && t.seed == 0 {
                for k in 0..8.min(ours.len()) {
                    let (g, s) = (&t.rows[k], &ours[k]);
                    println!(
                        "{k:3} gym y {:.4} a {:.4} j {:.3} {:.3} {:.3} {:.3} c {}{} | ours y {:.4} a {:.4} j {:.3} {:.3} {:.3} {:.3} c {}{}",
                        g.bodies[0][1],
                        g.obs[0],
                        g.joints[0].0,
                        g.joints[1].0,
                        g.joints[2].0,
                        g.joints[3].0,
                        g.obs[8],
                        g.obs[13],
                        s.bodies[0][1],
                        s.obs[0],
                        s.joints[0].0,
                        s.joints[1].0,
                        s.joints[2].0,
                        s.joints[3].0,
                        s.obs[8],
                        s.obs[13]
                    );
                }
            }
        }
        all25 = all25.merge(d25);
        let mut worst = (0.0f32, 0u64, 0usize, 0usize);
        for t in traces.iter().filter(|t| t.script == script) {
            let ours = replay(t, config);
            for k in 1..=25.min(ours.len() - 1).min(t.rows.len() - 1) {
                for j in 0..4 {
                    let e = (t.rows[k].joints[j].0 - ours[k].joints[j].0).abs();
                    if e > worst.0 {
                        worst = (e, t.seed, k, j);
                    }
                }
            }
        }
        println!(
            "  worst joint error {:.3} seed {} step {} joint {}",
            worst.0, worst.1, worst.2, worst.3
        );
        println!(
            "{script:<9} 1-25: angle {:.4} joints {:.4} y {:.4} contacts {:.3} | 1-100: angle {:.4} joints {:.4} y {:.4} contacts {:.3}",
            d25.hull_angle,
            d25.joint_angle,
            d25.hull_y,
            d25.contact_agreement(),
            d100.hull_angle,
            d100.joint_angle,
            d100.hull_y,
            d100.contact_agreement()
        );
        if !falls.is_empty() {
            println!("  falls (gym, ours): {falls:?}");
        }
    }
    let gym = stride_common::env::reference::load_random_policy(&data_dir()).unwrap();
    let ours = stride_common::env::reference::random_policy(config, 100);
    let mg = gym.iter().map(|g| g.1).sum::<f64>() / 100.0;
    let sg = (gym.iter().map(|g| (g.1 - mg).powi(2)).sum::<f64>() / 99.0).sqrt();
    let mo = ours.iter().map(|g| g.0).sum::<f64>() / 100.0;
    let lg = gym.iter().map(|g| g.2 as f64).sum::<f64>() / 100.0;
    let lo = ours.iter().map(|g| g.1 as f64).sum::<f64>() / 100.0;
    let tg = gym.iter().filter(|g| g.2 == 1600).count();
    let to = ours.iter().filter(|g| g.1 == 1600).count();
    println!(
        "random policy: gym {mg:.2} (std {sg:.2}, se {:.2}) ours {mo:.2}; mean length gym {lg:.0} ours {lo:.0}; time-outs gym {tg} ours {to}",
        sg / 10.0
    );
    println!(
        "ALL 1-25: angle {:.4} joints {:.4} y {:.4} contacts {:.3}",
        all25.hull_angle,
        all25.joint_angle,
        all25.hull_y,
        all25.contact_agreement()
    );
}
