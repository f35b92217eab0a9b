//! A tanh multilayer perceptron living in a slice of a flat parameter vector: forward with a
//! cache, manual backward pass, and orthogonal initialisation.

use super::backend;
use super::layout::ParamLayout;
use super::rng::standard_normal;

/// Shape of one MLP (`sizes = [in, hidden.., out]`, tanh after every hidden layer, linear
/// output) and where its parameters start in the flat vector. Per layer the vector holds the
/// weight `[out, in]` and then the bias `[out]`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mlp {
    sizes: Vec<usize>,
    offset: usize,
}

/// Activations of one forward pass, kept for the backward pass.
#[derive(Clone, Debug, Default)]
pub struct MlpCache {
    batch: usize,
    /// `outs[l]` is layer `l`'s output (after tanh for hidden layers), `batch × sizes[l + 1]`.
    outs: Vec<Vec<f32>>,
    /// Two ping-pong buffers for the backward deltas.
    delta: [Vec<f32>; 2],
}

impl MlpCache {
    /// Number of rows of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The network output of the last forward pass, `batch × out`.
    pub fn output(&self) -> &[f32] {
        self.outs.last().map_or(&[], |v| v.as_slice())
    }
}

impl Mlp {
    /// An MLP with layer widths `sizes` whose parameters start at `offset`. `sizes` needs at
    /// least an input and an output width; the caller validates that none is zero.
    pub(crate) fn new(sizes: Vec<usize>, offset: usize) -> Self {
        Self { sizes, offset }
    }

    /// The same network addressing a slice of the flat vector that starts at `base` (at most
    /// its own offset): its offsets move down by `base`.
    pub(crate) fn rebased(&self, base: usize) -> Self {
        Self {
            sizes: self.sizes.clone(),
            offset: self.offset - base,
        }
    }

    /// Appends this network's tensors, named `{prefix}.{layer}.weight|bias`, to `layout`.
    pub(crate) fn describe(&self, prefix: &str, layout: &mut ParamLayout) {
        for l in 0..self.num_layers() {
            let (i, o) = (self.sizes[l], self.sizes[l + 1]);
            layout.push(format!("{prefix}.{l}.weight"), vec![o, i]);
            layout.push(format!("{prefix}.{l}.bias"), vec![o]);
        }
    }

    /// Number of affine layers.
    pub fn num_layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }

    /// Number of parameters.
    pub fn num_params(&self) -> usize {
        self.sizes.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Offsets of layer `l`'s weight and bias in the flat vector.
    fn layer_offsets(&self, l: usize) -> (usize, usize) {
        let before: usize = self.sizes[..=l]
            .windows(2)
            .map(|w| w[0] * w[1] + w[1])
            .sum();
        let w = self.offset + before;
        (w, w + self.sizes[l] * self.sizes[l + 1])
    }

    /// Forward pass over `batch` rows of `x` (`batch × in`), keeping activations in `cache`.
    pub fn forward(&self, params: &[f32], x: &[f32], batch: usize, cache: &mut MlpCache) {
        let n_layers = self.num_layers();
        cache.batch = batch;
        cache.outs.resize_with(n_layers, Vec::new);
        for l in 0..n_layers {
            let (k, n) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = self.layer_offsets(l);
            let (done, rest) = cache.outs.split_at_mut(l);
            let input: &[f32] = if l == 0 { x } else { &done[l - 1] };
            let out = &mut rest[0];
            out.resize(batch * n, 0.0);
            backend::linear_forward(
                input,
                &params[wo..wo + n * k],
                &params[bo..bo + n],
                out,
                batch,
                k,
                n,
            );
            if l + 1 < n_layers {
                backend::tanh_inplace(out);
            }
        }
    }

    /// Backward pass: given `d_out = ∂L/∂output` (`batch × out`) for the forward pass in
    /// `cache` on input `x`, **adds** `∂L/∂params` into `grads` (the full flat gradient, same
    /// layout as `params`) and, when `d_input` is given, writes `∂L/∂x` there.
    pub fn backward(
        &self,
        params: &[f32],
        x: &[f32],
        cache: &mut MlpCache,
        d_out: &[f32],
        grads: &mut [f32],
        d_input: Option<&mut [f32]>,
    ) {
        let batch = cache.batch;
        let n_layers = self.num_layers();
        let [cur, next] = &mut cache.delta;
        cur.clear();
        cur.extend_from_slice(&d_out[..batch * self.output_dim()]);
        let mut d_input = d_input;
        for l in (0..n_layers).rev() {
            let (k, n) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = self.layer_offsets(l);
            let input: &[f32] = if l == 0 { x } else { &cache.outs[l - 1] };
            let (gw, gb) = grads[wo..bo + n].split_at_mut(n * k);
            backend::linear_backward_params(input, cur, gw, gb, batch, k, n);
            let w = &params[wo..wo + n * k];
            if l > 0 {
                next.resize(batch * k, 0.0);
                backend::linear_backward_input(cur, w, next, batch, k, n);
                backend::tanh_backward_inplace(next, &cache.outs[l - 1]);
                std::mem::swap(cur, next);
            } else if let Some(dx) = d_input.take() {
                backend::linear_backward_input(cur, w, dx, batch, k, n);
            }
        }
    }

    /// Orthogonal initialisation (as `torch.nn.init.orthogonal_`): every weight gets
    /// orthonormal rows or columns, whichever are fewer, scaled by `hidden_gain` for hidden
    /// layers and `output_gain` for the last; biases are zero.
    pub fn init_orthogonal<R: rand::Rng + ?Sized>(
        &self,
        params: &mut [f32],
        hidden_gain: f64,
        output_gain: f64,
        rng: &mut R,
    ) {
        let n_layers = self.num_layers();
        for l in 0..n_layers {
            let (k, n) = (self.sizes[l], self.sizes[l + 1]);
            let (wo, bo) = self.layer_offsets(l);
            let gain = if l + 1 == n_layers {
                output_gain
            } else {
                hidden_gain
            };
            let w = orthogonal(n, k, gain, rng);
            for (p, v) in params[wo..wo + n * k].iter_mut().zip(w) {
                *p = v as f32;
            }
            params[bo..bo + n].fill(0.0);
        }
    }
}

/// A `rows × cols` row-major matrix with orthonormal rows (if `rows ≤ cols`) or columns,
/// times `gain`: Gaussian entries, then modified Gram–Schmidt, applied twice for stability, on
/// the columns of the tall orientation. Gram–Schmidt yields the Q of a QR decomposition whose
/// R has a positive diagonal, which is the sign convention PyTorch applies.
fn orthogonal<R: rand::Rng + ?Sized>(rows: usize, cols: usize, gain: f64, rng: &mut R) -> Vec<f64> {
    let (tall_r, tall_c) = if rows >= cols {
        (rows, cols)
    } else {
        (cols, rows)
    };
    // Column-major tall matrix: column j is a[j * tall_r .. (j + 1) * tall_r].
    let mut a: Vec<f64> = (0..tall_r * tall_c).map(|_| standard_normal(rng)).collect();
    for j in 0..tall_c {
        for _ in 0..2 {
            for i in 0..j {
                let (prev, cur) = a.split_at_mut(j * tall_r);
                let qi = &prev[i * tall_r..(i + 1) * tall_r];
                let cj = &mut cur[..tall_r];
                let proj: f64 = qi.iter().zip(cj.iter()).map(|(x, y)| x * y).sum();
                for (c, q) in cj.iter_mut().zip(qi) {
                    *c -= proj * q;
                }
            }
        }
        let cj = &mut a[j * tall_r..(j + 1) * tall_r];
        let norm = cj
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt()
            .max(f64::MIN_POSITIVE);
        for c in cj.iter_mut() {
            *c /= norm;
        }
    }
    let mut out = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            // Tall element (i, j) sits at a[j * tall_r + i]; transpose back if we flipped.
            let v = if rows >= cols {
                a[c * tall_r + r]
            } else {
                a[r * tall_r + c]
            };
            out[r * cols + c] = gain * v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::rng::{fill_standard_normal, rng_from_seed};

    /// Naive f64 forward of the same network with exact tanh: the reference for the checks.
    fn reference_forward(mlp: &Mlp, p: &[f64], x: &[f64], batch: usize) -> Vec<f64> {
        let mut h = x.to_vec();
        for l in 0..mlp.num_layers() {
            let (k, n) = (mlp.sizes[l], mlp.sizes[l + 1]);
            let (wo, bo) = mlp.layer_offsets(l);
            let mut out = vec![0.0; batch * n];
            for b in 0..batch {
                for j in 0..n {
                    let mut s = p[bo + j];
                    for i in 0..k {
                        s += h[b * k + i] * p[wo + j * k + i];
                    }
                    out[b * n + j] = if l + 1 < mlp.num_layers() {
                        s.tanh()
                    } else {
                        s
                    };
                }
            }
            h = out;
        }
        h
    }

    fn setup(sizes: Vec<usize>, batch: usize, seed: u64) -> (Mlp, Vec<f32>, Vec<f32>, Vec<f32>) {
        let mlp = Mlp::new(sizes, 3); // a non-zero offset checks the offset arithmetic
        let mut rng = rng_from_seed(seed, 0);
        let mut params = vec![0.0; 3 + mlp.num_params() + 2];
        fill_standard_normal(&mut rng, &mut params);
        for v in params.iter_mut() {
            *v *= 0.5;
        }
        let mut x = vec![0.0; batch * mlp.input_dim()];
        fill_standard_normal(&mut rng, &mut x);
        let mut c = vec![0.0; batch * mlp.output_dim()];
        fill_standard_normal(&mut rng, &mut c);
        (mlp, params, x, c)
    }

    /// Checks ∂(Σ c ⊙ output)/∂params and ∂/∂x of the f32 backward against central finite
    /// differences of the f64 reference. The f32 analytic gradient carries rounding error of a
    /// few 1e-7 relative per operation plus the ~2e-7 tanh approximation, while f64 central
    /// differences with h = 1e-6 are accurate to ~1e-9, so 1e-4 absolute + 1e-3 relative
    /// leaves a wide margin yet catches any wrong term (those are O(1) errors).
    fn check_grads(sizes: Vec<usize>, batch: usize) {
        let (mlp, params, x, c) = setup(sizes, batch, 11);
        let mut cache = MlpCache::default();
        mlp.forward(&params, &x, batch, &mut cache);
        let p64: Vec<f64> = params.iter().map(|&v| f64::from(v)).collect();
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let want = reference_forward(&mlp, &p64, &x64, batch);
        for (a, e) in cache.output().iter().zip(&want) {
            assert!((f64::from(*a) - e).abs() < 1e-5, "forward {a} vs {e}");
        }
        let mut grads = vec![0.0; params.len()];
        let mut dx = vec![0.0; x.len()];
        mlp.backward(&params, &x, &mut cache, &c, &mut grads, Some(&mut dx));
        let loss = |p: &[f64], x: &[f64]| -> f64 {
            let y = reference_forward(&mlp, p, x, batch);
            y.iter().zip(&c).map(|(a, b)| a * f64::from(*b)).sum()
        };
        let h = 1e-6;
        let close = |a: f32, e: f64| (f64::from(a) - e).abs() <= 1e-4 + 1e-3 * e.abs();
        for i in 0..params.len() {
            let (mut pp, mut pm) = (p64.clone(), p64.clone());
            pp[i] += h;
            pm[i] -= h;
            let fd = (loss(&pp, &x64) - loss(&pm, &x64)) / (2.0 * h);
            let inside = (3..3 + mlp.num_params()).contains(&i);
            assert!(
                close(grads[i], fd),
                "param {i}: analytic {} vs fd {fd}",
                grads[i]
            );
            if !inside {
                assert_eq!(grads[i], 0.0, "backward wrote outside its slice at {i}");
            }
        }
        for i in 0..x.len() {
            let (mut xp, mut xm) = (x64.clone(), x64.clone());
            xp[i] += h;
            xm[i] -= h;
            let fd = (loss(&p64, &xp) - loss(&p64, &xm)) / (2.0 * h);
            assert!(close(dx[i], fd), "input {i}: analytic {} vs fd {fd}", dx[i]);
        }
    }

    #[test]
    fn gradients_match_finite_differences_small_dims() {
        // Every dimension ≤ 8: the plain-loop path of the backend.
        check_grads(vec![3, 5, 4, 2], 4);
    }

    #[test]
    fn gradients_match_finite_differences_gemm_dims() {
        // Hidden layers wide enough to go through gemm, with 4- and 1-wide heads.
        check_grads(vec![10, 16, 12, 4], 11);
        check_grads(vec![10, 16, 12, 1], 11);
    }

    #[test]
    fn backward_accumulates_into_grads() {
        let (mlp, params, x, c) = setup(vec![4, 9, 3], 5, 2);
        let mut cache = MlpCache::default();
        mlp.forward(&params, &x, 5, &mut cache);
        let mut once = vec![0.0; params.len()];
        mlp.backward(&params, &x, &mut cache, &c, &mut once, None);
        let mut twice = vec![0.0; params.len()];
        mlp.backward(&params, &x, &mut cache, &c, &mut twice, None);
        mlp.backward(&params, &x, &mut cache, &c, &mut twice, None);
        for (a, b) in once.iter().zip(&twice) {
            assert!((2.0 * a - b).abs() <= 1e-6 * (1.0 + a.abs()));
        }
    }

    #[test]
    fn orthogonal_init_is_orthogonal_with_gain() {
        let mut rng = rng_from_seed(5, 0);
        for &(rows, cols, gain) in &[
            (64usize, 24usize, 2f64.sqrt()),
            (4, 64, 0.01),
            (1, 64, 1.0),
            (64, 64, 2f64.sqrt()),
        ] {
            let w = orthogonal(rows, cols, gain, &mut rng);
            // The Gram matrix of the smaller side must be gain² · I.
            let (small, along_rows) = if rows <= cols {
                (rows, true)
            } else {
                (cols, false)
            };
            for a in 0..small {
                for b in 0..small {
                    let g: f64 = if along_rows {
                        (0..cols).map(|c| w[a * cols + c] * w[b * cols + c]).sum()
                    } else {
                        (0..rows).map(|r| w[r * cols + a] * w[r * cols + b]).sum()
                    };
                    let want = if a == b { gain * gain } else { 0.0 };
                    assert!((g - want).abs() < 1e-9, "{rows}x{cols} gram[{a},{b}] = {g}");
                }
            }
        }
    }
}
