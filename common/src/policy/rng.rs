//! Seeded random streams for the policy maths: a named portable PRNG and standard normals.
//!
//! Every random draw in initialisation, action sampling and minibatch shuffling comes from a
//! [`PolicyRng`] built by [`rng_from_seed`]; nothing reads OS entropy, so a seed fixes the
//! whole trajectory.

use rand::{RngExt, SeedableRng};

/// The PRNG used by the policy and PPO code: PCG64 (MCG variant), a named algorithm whose
/// output is a stability promise, unlike `StdRng`.
pub type PolicyRng = rand_pcg::Pcg64Mcg;

/// Builds the stream `stream` of seed `seed`. Different streams of one seed are independent
/// (the pair is mixed by SplitMix64 before seeding), so one user-facing seed can drive
/// initialisation, sampling and shuffling separately.
pub fn rng_from_seed(seed: u64, stream: u64) -> PolicyRng {
    let mut z = seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    PolicyRng::seed_from_u64(z)
}

/// One standard normal draw by the Box–Muller transform, in f64.
pub fn standard_normal<R: rand::Rng + ?Sized>(rng: &mut R) -> f64 {
    // `random::<f64>()` is in [0, 1); 1 - u is in (0, 1], so the logarithm is finite.
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Fills `out` with standard normal draws.
pub fn fill_standard_normal<R: rand::Rng + ?Sized>(rng: &mut R, out: &mut [f32]) {
    for x in out.iter_mut() {
        *x = standard_normal(rng) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_repeats_and_streams_differ() {
        let a: Vec<u64> = {
            let mut r = rng_from_seed(7, 1);
            (0..4).map(|_| r.random::<u64>()).collect()
        };
        let b: Vec<u64> = {
            let mut r = rng_from_seed(7, 1);
            (0..4).map(|_| r.random::<u64>()).collect()
        };
        let c: Vec<u64> = {
            let mut r = rng_from_seed(7, 2);
            (0..4).map(|_| r.random::<u64>()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn normals_have_unit_moments() {
        let mut r = rng_from_seed(3, 0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut r)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
        assert!(xs.iter().all(|x| x.is_finite()));
    }
}
