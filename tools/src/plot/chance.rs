//! How often the band test of [`Comparison::against`](super::Comparison::against) passes by
//! chance, measured on more runs than the test uses.
//!
//! The test takes `k` runs of a baseline group and `k` of another group and asks, at each
//! of a range of steps, whether the other group's mean lies within the baseline's mean ±
//! one population standard deviation. With few runs that band is itself a noisy estimate (the
//! population standard deviation of 3 normal values is below half the true one about one
//! time in three: 1 − e^(−3/8)),
//! so a pass or a failure says little until one knows how often the test passes when the two
//! groups are the same method. Given more runs of each group than `k`, [`band_chance`]
//! answers that exactly, by enumerating every draw: every `k`-run subset of the baseline as
//! the reference, and for the baseline against itself every `k`-run subset of its *other*
//! runs as the group (the null case), for another group every `k`-run subset of that
//! group's runs.
//!
//! The joint rate for several groups (each tested against the same reference draw, as a
//! criterion over several configurations is) is the mean over reference draws of the
//! product of each group's pass rate given that draw: the groups' own draws are independent
//! of each other. Its null counterpart draws each stand-in group from the baseline's other
//! runs independently, so two stand-ins may share runs (which can only make passing more
//! alike across groups, and the null joint rate higher).

use std::ops::Range;

use super::Placement;
use super::compare::mean_std;

/// Pass rates of the band test at `k` runs per group.
#[derive(Debug, Clone, PartialEq)]
pub struct BandChance {
    /// Runs per group in each draw.
    pub k: usize,
    /// The baseline against itself: reference and group both drawn from the baseline's
    /// runs, disjoint.
    pub null: f64,
    /// Each other group against the baseline, in the order given.
    pub groups: Vec<f64>,
    /// Every other group at once against one reference draw.
    pub joint: f64,
    /// As `joint`, with each group replaced by a draw from the baseline's other runs.
    pub joint_null: f64,
}

/// Why [`band_chance`] could not run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ChanceError {
    /// `k` below 2: one run has no spread.
    #[error("the band test needs at least 2 runs per group, not {k}")]
    TooFewPerDraw {
        /// The runs per group asked for.
        k: usize,
    },
    /// The baseline needs `2k` runs for the null case; a group needs `k`.
    #[error("{what} has {have} runs; at {k} runs per draw it needs at least {need}")]
    TooFewRuns {
        /// Which group.
        what: String,
        /// Its runs.
        have: usize,
        /// Runs per draw.
        k: usize,
        /// The runs it needs.
        need: usize,
    },
    /// No step to test.
    #[error("no step to test in the range given")]
    NoSteps,
    /// A run has no value at a tested step.
    #[error("{what}'s run {run} does not cover every tested step")]
    Uncovered {
        /// Which group.
        what: String,
        /// The run's index in the group.
        run: usize,
    },
}

/// The band test's pass rates at `k` runs per group over the steps `steps` (indices into
/// each run's values): `baseline[r][i]` is baseline run `r` at step `i`, `groups[g]` another
/// group's name (for errors) and runs alike. Every `k`-subset is drawn (see the module
/// documentation); a draw passes when at every step its mean is [`Placement::Within`] the
/// reference's mean ± population std, as the comparison table places it.
pub fn band_chance(
    baseline: &[Vec<f64>],
    groups: &[(&str, &[Vec<f64>])],
    k: usize,
    steps: Range<usize>,
) -> Result<BandChance, ChanceError> {
    if k < 2 {
        return Err(ChanceError::TooFewPerDraw { k });
    }
    if steps.is_empty() {
        return Err(ChanceError::NoSteps);
    }
    let check = |what: &str, runs: &[Vec<f64>], need: usize| {
        if runs.len() < need {
            return Err(ChanceError::TooFewRuns {
                what: what.to_string(),
                have: runs.len(),
                k,
                need,
            });
        }
        match runs.iter().position(|r| {
            r.get(steps.clone())
                .is_none_or(|v| v.iter().any(|y| y.is_nan()))
        }) {
            Some(run) => Err(ChanceError::Uncovered {
                what: what.to_string(),
                run,
            }),
            None => Ok(()),
        }
    };
    check("the baseline", baseline, 2 * k)?;
    for (name, runs) in groups {
        check(name, runs, k)?;
    }
    let references = Draws::of(baseline, k, steps.clone());
    let others: Vec<Draws> = groups
        .iter()
        .map(|(_, runs)| Draws::of(runs, k, steps.clone()))
        .collect();
    let mut null = 0.0;
    let mut joint = 0.0;
    let mut joint_null = 0.0;
    let mut group_sums = vec![0.0; groups.len()];
    for (reference, band) in references.members.iter().zip(&references.bands) {
        let passes = |means: &mut dyn Iterator<Item = f64>| {
            means
                .zip(band)
                .all(|(m, &(mean, std))| Placement::of(m, mean, std) == Placement::Within)
        };
        // The null case: every draw of the baseline's runs outside the reference, averaged
        // here (as `mean_std` averages): cheaper than finding the draw among the references.
        let rest: Vec<usize> = (0..baseline.len())
            .filter(|r| !reference.contains(r))
            .collect();
        let own_draws = subsets(rest.len(), k);
        let own = own_draws
            .iter()
            .filter(|d| {
                passes(
                    &mut steps
                        .clone()
                        .map(|i| d.iter().map(|&j| baseline[rest[j]][i]).sum::<f64>() / k as f64),
                )
            })
            .count() as f64
            / own_draws.len() as f64;
        null += own;
        joint_null += own.powi(groups.len() as i32);
        let mut product = 1.0;
        for (draws, sum) in others.iter().zip(&mut group_sums) {
            let rate = draws
                .bands
                .iter()
                .filter(|b| passes(&mut b.iter().map(|&(mean, _)| mean)))
                .count() as f64
                / draws.bands.len() as f64;
            *sum += rate;
            product *= rate;
        }
        joint += product;
    }
    let n = references.members.len() as f64;
    Ok(BandChance {
        k,
        null: null / n,
        groups: group_sums.into_iter().map(|s| s / n).collect(),
        joint: joint / n,
        joint_null: joint_null / n,
    })
}

/// Every `k`-run draw of one group, with its mean and population std at each tested step,
/// computed once for all the references it is tested against (or serves as).
struct Draws {
    /// The runs of each draw.
    members: Vec<Vec<usize>>,
    /// `bands[d][j]`: draw `d`'s mean and population std at the `j`-th tested step.
    bands: Vec<Vec<(f64, f64)>>,
}

impl Draws {
    fn of(runs: &[Vec<f64>], k: usize, steps: Range<usize>) -> Self {
        let members = subsets(runs.len(), k);
        let bands = members
            .iter()
            .map(|draw| {
                steps
                    .clone()
                    .map(|i| mean_std(&draw.iter().map(|&r| runs[r][i]).collect::<Vec<_>>()))
                    .collect()
            })
            .collect();
        Self { members, bands }
    }
}

/// Every `k`-subset of `0..n`, each in increasing order, in lexicographic order.
fn subsets(n: usize, k: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    if k > n {
        return out;
    }
    let mut current: Vec<usize> = (0..k).collect();
    loop {
        out.push(current.clone());
        // The rightmost index that can still move right.
        let Some(i) = (0..k).rev().find(|&i| current[i] < n - k + i) else {
            return out;
        };
        current[i] += 1;
        for j in i + 1..k {
            current[j] = current[j - 1] + 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn runs(values: &[f64]) -> Vec<Vec<f64>> {
        values.iter().map(|&v| vec![v]).collect()
    }

    #[test]
    fn subsets_are_every_combination_once() {
        let s = subsets(5, 3);
        assert_eq!(s.len(), 10);
        assert_eq!(s[0], vec![0, 1, 2]);
        assert_eq!(s[9], vec![2, 3, 4]);
        let mut sorted = s.clone();
        sorted.dedup();
        assert_eq!(sorted.len(), 10);
        assert!(s.iter().all(|c| c.windows(2).all(|w| w[0] < w[1])));
        assert_eq!(subsets(4, 4), vec![vec![0, 1, 2, 3]]);
        assert!(subsets(2, 3).is_empty());
    }

    #[test]
    fn identical_runs_always_pass_and_a_distant_group_never_does() {
        let same = runs(&[5.0; 6]);
        let far = runs(&[50.0, 51.0, 52.0]);
        let c =
            band_chance(&same, &[("same", &same), ("far", &far)], 2, 0..1).expect("valid input");
        assert_eq!(c.null, 1.0);
        assert_eq!(c.groups, vec![1.0, 0.0]);
        assert_eq!(c.joint, 0.0);
        assert_eq!(c.joint_null, 1.0);
    }

    #[test]
    fn the_null_rate_is_counted_over_disjoint_draws() {
        // Baseline 0, 0, 2, 2 at k = 2: the reference {0, 2} (mean 1, std 1) passes its
        // complement {0, 2}; {0, 0} and {2, 2} (std 0) fail theirs ({2, 2} and {0, 0}). Four of
        // the six references are mixed, so the null rate is 4/6.
        let base = runs(&[0.0, 0.0, 2.0, 2.0]);
        let c = band_chance(&base, &[], 2, 0..1).expect("valid input");
        assert!((c.null - 4.0 / 6.0).abs() < 1e-12, "{}", c.null);
        // A group of 1, 1, 1 passes every mixed reference (|1 − 1| ≤ 1) and no pure one.
        let group = runs(&[1.0, 1.0, 1.0]);
        let c = band_chance(&base, &[("g", &group)], 2, 0..1).expect("valid input");
        assert!((c.groups[0] - 4.0 / 6.0).abs() < 1e-12);
        // Two such groups pass together exactly where each does: the same 4/6.
        let c = band_chance(&base, &[("g", &group), ("h", &group)], 2, 0..1).expect("valid input");
        assert!((c.joint - 4.0 / 6.0).abs() < 1e-12);
        // The joint null rate is the mean over references of the null rate squared, here
        // the same 4/6 (every reference's rate is 0 or 1).
        assert!((c.joint_null - 4.0 / 6.0).abs() < 1e-12);
    }

    #[test]
    fn every_tested_step_must_pass() {
        // Step 0 agrees everywhere, step 1 puts the group far off: it fails only when
        // step 1 is tested.
        let base: Vec<Vec<f64>> = (0..4).map(|r| vec![r as f64, r as f64]).collect();
        let group = vec![vec![1.5, 100.0], vec![1.5, 100.0]];
        let first = band_chance(&base, &[("g", &group)], 2, 0..1).expect("valid input");
        let both = band_chance(&base, &[("g", &group)], 2, 0..2).expect("valid input");
        assert!(first.groups[0] > 0.0);
        assert_eq!(both.groups[0], 0.0);
        let second = band_chance(&base, &[("g", &group)], 2, 1..2).expect("valid input");
        assert_eq!(second.groups[0], 0.0);
    }

    #[test]
    fn bad_input_is_refused() {
        let base = runs(&[0.0, 1.0, 2.0, 3.0]);
        assert_eq!(
            band_chance(&base, &[], 1, 0..1),
            Err(ChanceError::TooFewPerDraw { k: 1 })
        );
        assert_eq!(
            band_chance(&base, &[], 3, 0..1),
            Err(ChanceError::TooFewRuns {
                what: "the baseline".into(),
                have: 4,
                k: 3,
                need: 6
            })
        );
        let short = runs(&[1.0]);
        assert!(matches!(
            band_chance(&base, &[("g", &short)], 2, 0..1),
            Err(ChanceError::TooFewRuns { need: 2, .. })
        ));
        assert_eq!(band_chance(&base, &[], 2, 1..1), Err(ChanceError::NoSteps));
        let gap = vec![vec![1.0], vec![f64::NAN]];
        assert_eq!(
            band_chance(&base, &[("g", &gap)], 2, 0..1),
            Err(ChanceError::Uncovered {
                what: "g".into(),
                run: 1
            })
        );
        assert!(matches!(
            band_chance(&base, &[], 2, 0..2),
            Err(ChanceError::Uncovered { run: 0, .. })
        ));
    }
}
