//! The diagonal Gaussian action distribution with a state-independent log standard deviation:
//! sampling, log-density, entropy and the derivatives the PPO loss needs.

use super::rng::standard_normal;

/// `0.5 · ln(2π)`.
const HALF_LN_TAU: f32 = 0.918_938_5;

/// Samples `out = mean + exp(log_std) ⊙ ε` row by row, with `mean` holding `rows × act_dim`
/// values and `log_std` one per action dimension.
pub fn sample<R: rand::Rng + ?Sized>(mean: &[f32], log_std: &[f32], rng: &mut R, out: &mut [f32]) {
    let act_dim = log_std.len();
    for (m_row, o_row) in mean
        .chunks_exact(act_dim)
        .zip(out.chunks_exact_mut(act_dim))
    {
        for ((o, m), ls) in o_row.iter_mut().zip(m_row).zip(log_std) {
            *o = m + ls.exp() * standard_normal(rng) as f32;
        }
    }
}

/// Log-density of one action row under `N(mean, diag(exp(log_std)²))`.
pub fn log_prob(mean: &[f32], log_std: &[f32], action: &[f32]) -> f32 {
    let mut s = 0.0f32;
    for ((m, ls), a) in mean.iter().zip(log_std).zip(action) {
        let z = (a - m) * (-ls).exp();
        s += -0.5 * z * z - ls - HALF_LN_TAU;
    }
    s
}

/// Log-densities of many rows: `out[r] = log_prob(mean row r, log_std, action row r)`.
pub fn log_probs(mean: &[f32], log_std: &[f32], actions: &[f32], out: &mut [f32]) {
    let act_dim = log_std.len();
    for ((m, a), o) in mean
        .chunks_exact(act_dim)
        .zip(actions.chunks_exact(act_dim))
        .zip(out.iter_mut())
    {
        *o = log_prob(m, log_std, a);
    }
}

/// Differential entropy (nats) of the distribution; it does not depend on the mean.
pub fn entropy(log_std: &[f32]) -> f32 {
    log_std.iter().map(|ls| 0.5 + HALF_LN_TAU + ls).sum()
}

/// Adds `scale · ∂log_prob/∂mean` to `d_mean` and `scale · ∂log_prob/∂log_std` to
/// `d_log_std` for one row: `∂/∂μ = (a − μ)/σ²`, `∂/∂log σ = ((a − μ)/σ)² − 1`.
pub fn log_prob_backward(
    mean: &[f32],
    log_std: &[f32],
    action: &[f32],
    scale: f32,
    d_mean: &mut [f32],
    d_log_std: &mut [f32],
) {
    for ((((m, ls), a), dm), dls) in mean
        .iter()
        .zip(log_std)
        .zip(action)
        .zip(d_mean.iter_mut())
        .zip(d_log_std.iter_mut())
    {
        let inv_std = (-ls).exp();
        let z = (a - m) * inv_std;
        *dm += scale * z * inv_std;
        *dls += scale * (z * z - 1.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::rng::rng_from_seed;

    fn ref_log_prob(mean: &[f64], log_std: &[f64], a: &[f64]) -> f64 {
        mean.iter()
            .zip(log_std)
            .zip(a)
            .map(|((m, ls), a)| {
                let s = ls.exp();
                -(a - m) * (a - m) / (2.0 * s * s) - (s * (2.0 * std::f64::consts::PI).sqrt()).ln()
            })
            .sum()
    }

    #[test]
    fn log_prob_and_entropy_match_closed_forms() {
        let mean = [0.3f32, -1.2, 0.0];
        let log_std = [0.0f32, -0.7, 0.4];
        let a = [1.0f32, -1.0, -2.5];
        let to64 = |v: &[f32]| v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>();
        let want = ref_log_prob(&to64(&mean), &to64(&log_std), &to64(&a));
        assert!((f64::from(log_prob(&mean, &log_std, &a)) - want).abs() < 1e-5);
        // Entropy of N(0, σ²) per dimension: 0.5 · ln(2πe σ²).
        let want_h: f64 = log_std
            .iter()
            .map(|&ls| {
                0.5 * (2.0
                    * std::f64::consts::PI
                    * std::f64::consts::E
                    * (2.0 * f64::from(ls)).exp())
                .ln()
            })
            .sum();
        assert!((f64::from(entropy(&log_std)) - want_h).abs() < 1e-5);
    }

    #[test]
    fn log_prob_backward_matches_finite_differences() {
        let mean = [0.3f64, -1.2];
        let log_std = [0.1f64, -0.7];
        let a = [1.0f64, -1.0];
        let (mut dm, mut dls) = ([0.0f32; 2], [0.0f32; 2]);
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        log_prob_backward(
            &f32s(&mean),
            &f32s(&log_std),
            &f32s(&a),
            2.0,
            &mut dm,
            &mut dls,
        );
        let h = 1e-6;
        for i in 0..2 {
            let (mut mp, mut mm) = (mean, mean);
            mp[i] += h;
            mm[i] -= h;
            let fd = 2.0 * (ref_log_prob(&mp, &log_std, &a) - ref_log_prob(&mm, &log_std, &a))
                / (2.0 * h);
            assert!((f64::from(dm[i]) - fd).abs() < 1e-4, "mean {i}");
            let (mut lp, mut lm) = (log_std, log_std);
            lp[i] += h;
            lm[i] -= h;
            let fd =
                2.0 * (ref_log_prob(&mean, &lp, &a) - ref_log_prob(&mean, &lm, &a)) / (2.0 * h);
            assert!((f64::from(dls[i]) - fd).abs() < 1e-4, "log_std {i}");
        }
    }

    #[test]
    fn samples_have_the_requested_moments() {
        let mut rng = rng_from_seed(1, 0);
        let rows = 50_000;
        let mean: Vec<f32> = (0..rows).flat_map(|_| [2.0f32, -1.0]).collect();
        let log_std = [0.5f32.ln(), 0.0];
        let mut out = vec![0.0; rows * 2];
        sample(&mean, &log_std, &mut rng, &mut out);
        for d in 0..2 {
            let xs: Vec<f64> = out
                .iter()
                .skip(d)
                .step_by(2)
                .map(|&x| f64::from(x))
                .collect();
            let m = xs.iter().sum::<f64>() / rows as f64;
            let sd = (xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / rows as f64).sqrt();
            assert!((m - f64::from(mean[d])).abs() < 0.02, "mean {m}");
            assert!((sd - f64::from(log_std[d].exp())).abs() < 0.02, "sd {sd}");
        }
    }
}
