//! stride's BipedalWalkerHardcore against Gymnasium's recorded random-policy episodes, and the
//! episode-by-episode agreement in both modes (`random_policy.json`, recorded by
//! tools/gym-reference/record.py): 100 reset seeds, the same NumPy action stream in both
//! simulators.

use stride_common::env::WalkerConfig;
use stride_common::env::reference::{data_dir, load_random_policy, random_policy};

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// The mean's standard error, from the sample standard deviation.
fn standard_error(v: &[f64]) -> f64 {
    let m = mean(v);
    let variance = v.iter().map(|r| (r - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64;
    (variance / v.len() as f64).sqrt()
}

/// The episodes (of `ours` against Gymnasium's `(seed, return, length)`) whose return is
/// Gymnasium's within `1e-3`, and those whose length is Gymnasium's.
fn agreement(gym: &[(u64, f64, u32)], ours: &[(f64, u32)]) -> (usize, usize) {
    let returns = gym
        .iter()
        .zip(ours)
        .filter(|(g, o)| (g.1 - o.0).abs() <= 1e-3)
        .count();
    let lengths = gym.iter().zip(ours).filter(|(g, o)| g.2 == o.1).count();
    (returns, lengths)
}

/// Of the episodes Gymnasium ends before the time limit (mostly falls, within a few hundred
/// steps), how many stride ends with the same return (within 1e-3), and how many there are.
/// Episodes that run to the limit take thousands of steps, in which a difference in the last
/// bits of the policy-free dynamics grows, so they are compared by the mean only.
fn early_endings_matched(
    gym: &[(u64, f64, u32)],
    ours: &[(f64, u32)],
    limit: u32,
) -> (usize, usize) {
    let early: Vec<_> = gym.iter().zip(ours).filter(|(g, _)| g.2 < limit).collect();
    let matched = early
        .iter()
        .filter(|(g, o)| (g.1 - o.0).abs() <= 1e-3)
        .count();
    (matched, early.len())
}

#[test]
fn hardcore_random_policy_returns_match_gymnasium_s_within_three_standard_errors() {
    let gym = load_random_policy(&data_dir(), true).expect("recorded hardcore returns");
    assert_eq!(gym.len(), 100, "100 recorded episodes");
    for (k, g) in gym.iter().enumerate() {
        assert_eq!(g.0, k as u64, "episode k has reset seed k");
    }
    let ours = random_policy(WalkerConfig::hardcore(), gym.len() as u64);
    let theirs: Vec<f64> = gym.iter().map(|e| e.1).collect();
    let returns: Vec<f64> = ours.iter().map(|e| e.0).collect();
    let (m, se) = (mean(&theirs), standard_error(&theirs));
    println!(
        "hardcore random policy: Gymnasium mean {m:.3} (standard error {se:.3}), stride mean {:.3}",
        mean(&returns)
    );
    let (returns_equal, lengths_equal) = agreement(&gym, &ours);
    println!("hardcore: {returns_equal} of 100 returns within 1e-3, {lengths_equal} lengths equal");
    assert!(
        (mean(&returns) - m).abs() <= 3.0 * se,
        "stride {} vs Gymnasium {m} (standard error {se})",
        mean(&returns)
    );
}

#[test]
fn episodes_that_end_early_end_as_in_gymnasium_in_both_modes() {
    // Today 50 of 59 (normal) and 53 of 62 (Hardcore) end with Gymnasium's return.
    for (hardcore, config, limit) in [
        (false, WalkerConfig::normal(), 1600),
        (true, WalkerConfig::hardcore(), 2000),
    ] {
        let gym = load_random_policy(&data_dir(), hardcore).expect("recorded returns");
        let ours = random_policy(config, gym.len() as u64);
        let (matched, early) = early_endings_matched(&gym, &ours, limit);
        println!("hardcore {hardcore}: {matched} of {early} early endings matched");
        assert!(early >= 40, "hardcore {hardcore}: {early} early endings");
        assert!(
            matched as f64 >= 0.75 * early as f64,
            "hardcore {hardcore}: {matched} of {early} early endings matched"
        );
    }
}
