//! Running observation normalisation and reward scaling, with statistics that merge exactly
//! across actors (the parallel form of Welford's algorithm).

use crate::error::{Error, check_len};

/// Running per-dimension mean and (population) variance of a stream of vectors, in f64.
/// Two instances fed disjoint parts of a stream [`merge`](RunningMeanStd::merge) into the
/// statistics of the whole stream (Chan et al.'s pairwise update).
#[derive(Clone, Debug, PartialEq)]
pub struct RunningMeanStd {
    count: f64,
    mean: Vec<f64>,
    /// Sum of squared deviations from the mean (`var · count`).
    m2: Vec<f64>,
}

impl RunningMeanStd {
    /// Empty statistics over `dim`-wide vectors (mean 0, variance reported as 1 until data
    /// arrives, so normalising before the first update is the identity).
    pub fn new(dim: usize) -> Self {
        Self {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }

    /// Statistics with the given count, means and population variances. The sums of squared
    /// deviations come back as `var · count`, which may differ from the original sums in the
    /// last bit; [`from_sums`](Self::from_sums) restores them exactly.
    pub fn from_parts(count: f64, mean: Vec<f64>, var: Vec<f64>) -> Result<Self, Error> {
        check_len("running variance", mean.len(), var.len())?;
        let m2 = var.iter().map(|v| v * count).collect();
        Self::from_sums(count, mean, m2)
    }

    /// Statistics with the given count, means and sums of squared deviations from the mean
    /// (as [`m2`](Self::m2) reports them): the exact state, bit for bit.
    pub fn from_sums(count: f64, mean: Vec<f64>, m2: Vec<f64>) -> Result<Self, Error> {
        check_len("running sums of squares", mean.len(), m2.len())?;
        if !(count >= 0.0 && count.is_finite()) {
            return Err(Error::BadBundle(format!(
                "running statistics count {count} is not a finite non-negative number"
            )));
        }
        Ok(Self { count, mean, m2 })
    }

    /// Per-dimension sums of squared deviations from the mean (`var · count`).
    pub fn m2(&self) -> &[f64] {
        &self.m2
    }

    /// Vector width.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Number of vectors seen (f64 so it never overflows and merges stay exact in practice).
    pub fn count(&self) -> f64 {
        self.count
    }

    /// Per-dimension means.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// Per-dimension population variances (1 while empty).
    pub fn var(&self) -> Vec<f64> {
        if self.count > 0.0 {
            self.m2.iter().map(|m| m / self.count).collect()
        } else {
            vec![1.0; self.dim()]
        }
    }

    /// Adds a batch of rows (`rows × dim`, row-major).
    pub fn update(&mut self, batch: &[f32]) -> Result<(), Error> {
        let d = self.dim();
        check_len(
            "statistics batch (multiple of dim)",
            batch.len().div_ceil(d.max(1)) * d,
            batch.len(),
        )?;
        let rows = batch.len() / d.max(1);
        if rows == 0 {
            return Ok(());
        }
        // Batch moments first, then one pairwise merge: cheaper and as exact as row-by-row.
        let mut other = Self::new(d);
        other.count = rows as f64;
        for row in batch.chunks_exact(d) {
            for (m, &x) in other.mean.iter_mut().zip(row) {
                *m += f64::from(x);
            }
        }
        for m in other.mean.iter_mut() {
            *m /= rows as f64;
        }
        for row in batch.chunks_exact(d) {
            for ((s, m), &x) in other.m2.iter_mut().zip(&other.mean).zip(row) {
                let dx = f64::from(x) - m;
                *s += dx * dx;
            }
        }
        self.merge(&other)
    }

    /// Folds another instance's statistics into these: the result equals the statistics of
    /// the concatenated streams.
    pub fn merge(&mut self, other: &Self) -> Result<(), Error> {
        check_len("merged statistics", self.dim(), other.dim())?;
        if other.count == 0.0 {
            return Ok(());
        }
        let n = self.count + other.count;
        for ((ma, sa), (mb, sb)) in self
            .mean
            .iter_mut()
            .zip(self.m2.iter_mut())
            .zip(other.mean.iter().zip(&other.m2))
        {
            let delta = mb - *ma;
            *ma += delta * other.count / n;
            *sa += sb + delta * delta * self.count * other.count / n;
        }
        self.count = n;
        Ok(())
    }
}

/// Observation normalisation: `clip((x − mean) / √(var + ε), ±clip)` with running statistics.
#[derive(Clone, Debug, PartialEq)]
pub struct ObsNormalizer {
    rms: RunningMeanStd,
    clip: f32,
    epsilon: f32,
    /// f32 copies of `mean` and `1/√(var + ε)`, refreshed whenever the statistics change.
    shift: Vec<f32>,
    scale: Vec<f32>,
}

impl ObsNormalizer {
    /// A normaliser with empty statistics (SB3's `VecNormalize` uses clip 10, ε 1e-8).
    pub fn new(dim: usize, clip: f32, epsilon: f32) -> Self {
        Self::from_stats(RunningMeanStd::new(dim), clip, epsilon)
    }

    /// A normaliser with the given statistics.
    pub fn from_stats(rms: RunningMeanStd, clip: f32, epsilon: f32) -> Self {
        let mut n = Self {
            rms,
            clip,
            epsilon,
            shift: Vec::new(),
            scale: Vec::new(),
        };
        n.refresh();
        n
    }

    fn refresh(&mut self) {
        let eps = f64::from(self.epsilon);
        self.shift = self.rms.mean().iter().map(|&m| m as f32).collect();
        self.scale = self
            .rms
            .var()
            .iter()
            .map(|&v| (1.0 / (v + eps).sqrt()) as f32)
            .collect();
    }

    /// The running statistics.
    pub fn stats(&self) -> &RunningMeanStd {
        &self.rms
    }

    /// The clip bound.
    pub fn clip(&self) -> f32 {
        self.clip
    }

    /// The ε under the square root.
    pub fn epsilon(&self) -> f32 {
        self.epsilon
    }

    /// Adds a batch of raw observations (`rows × dim`) to the statistics.
    pub fn update(&mut self, raw: &[f32]) -> Result<(), Error> {
        self.rms.update(raw)?;
        self.refresh();
        Ok(())
    }

    /// Folds statistics gathered elsewhere (another actor) into these.
    pub fn merge(&mut self, other: &RunningMeanStd) -> Result<(), Error> {
        self.rms.merge(other)?;
        self.refresh();
        Ok(())
    }

    /// Normalises `raw` (`rows × dim`) into `out` without touching the statistics.
    pub fn normalize(&self, raw: &[f32], out: &mut [f32]) -> Result<(), Error> {
        check_len("normalised observations", raw.len(), out.len())?;
        let d = self.rms.dim();
        check_len(
            "observation batch (multiple of dim)",
            raw.len().div_ceil(d.max(1)) * d,
            raw.len(),
        )?;
        for (r, o) in raw.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
            for (((x, y), m), s) in r.iter().zip(o.iter_mut()).zip(&self.shift).zip(&self.scale) {
                *y = ((x - m) * s).clamp(-self.clip, self.clip);
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::rng::{fill_standard_normal, rng_from_seed};

    fn data(rows: usize, dim: usize, seed: u64) -> Vec<f32> {
        let mut v = vec![0.0; rows * dim];
        fill_standard_normal(&mut rng_from_seed(seed, 0), &mut v);
        // Offset and stretch so the moments are far from 0 and 1.
        v.iter()
            .enumerate()
            .map(|(i, x)| 3.0 * x + (i % dim) as f32 * 10.0 - 7.0)
            .collect()
    }

    fn naive(batch: &[f32], dim: usize) -> (Vec<f64>, Vec<f64>) {
        let rows = batch.len() / dim;
        let mut mean = vec![0.0; dim];
        let mut var = vec![0.0; dim];
        for j in 0..dim {
            mean[j] = (0..rows)
                .map(|r| f64::from(batch[r * dim + j]))
                .sum::<f64>()
                / rows as f64;
            var[j] = (0..rows)
                .map(|r| (f64::from(batch[r * dim + j]) - mean[j]).powi(2))
                .sum::<f64>()
                / rows as f64;
        }
        (mean, var)
    }

    #[test]
    fn merge_of_two_halves_equals_the_whole() {
        let dim = 5;
        let all = data(1001, dim, 3);
        let (first, second) = all.split_at(377 * dim);
        let mut a = RunningMeanStd::new(dim);
        a.update(first).expect("shape");
        let mut b = RunningMeanStd::new(dim);
        // The second half arrives in several batches, as an actor would send it.
        for chunk in second.chunks(100 * dim) {
            b.update(chunk).expect("shape");
        }
        a.merge(&b).expect("dims");
        let mut whole = RunningMeanStd::new(dim);
        whole.update(&all).expect("shape");
        let (mean, var) = naive(&all, dim);
        assert_eq!(a.count(), 1001.0);
        for j in 0..dim {
            assert!((a.mean()[j] - whole.mean()[j]).abs() < 1e-10);
            assert!((a.var()[j] - whole.var()[j]).abs() < 1e-9);
            assert!((a.mean()[j] - mean[j]).abs() < 1e-10);
            assert!((a.var()[j] - var[j]).abs() < 1e-9);
        }
        assert!(a.merge(&RunningMeanStd::new(3)).is_err());
    }

    #[test]
    fn normalizer_centres_scales_and_clips() {
        let dim = 3;
        let raw = data(500, dim, 4);
        let mut n = ObsNormalizer::new(dim, 10.0, 1e-8);
        let mut out = vec![0.0; raw.len()];
        n.normalize(&raw, &mut out).expect("shape");
        assert_eq!(
            out,
            raw.iter().map(|x| x.clamp(-10.0, 10.0)).collect::<Vec<_>>(),
            "identity while empty"
        );
        n.update(&raw).expect("shape");
        n.normalize(&raw, &mut out).expect("shape");
        let (mean, var) = naive(&out, dim);
        for j in 0..dim {
            assert!(mean[j].abs() < 1e-4 && (var[j] - 1.0).abs() < 1e-3);
        }
        let mut far = vec![0.0; dim];
        n.normalize(&[1e6, -1e6, 0.0], &mut far).expect("shape");
        assert_eq!(&far[..2], &[10.0, -10.0]);
    }
}
