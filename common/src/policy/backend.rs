//! The numeric backend: dense matrix products and the tanh activation over row-major f32 slices.
//!
//! This is the only module that knows how the arithmetic is done. Matrix products go through
//! nalgebra's `gemm`, which hands matrices with every dimension above 5 to `matrixmultiply`'s
//! runtime-dispatched (AVX2/FMA where present) sgemm; the workspace forbids `unsafe`, and
//! `matrixmultiply` itself only offers an `unsafe fn`, so nalgebra is the safe door to it.
//! Products with a small dimension (the 4-wide policy head, the 1-wide value head) and the
//! element-wise passes (tanh and its derivative) are plain loops written so the compiler can
//! vectorise them, run through [`simd`], which compiles them for the widest instruction set
//! the CPU has (SSE2, AVX2 or AVX-512). Rust never reassociates or fuses float operations, so
//! every instruction set gives bit-identical results. Swapping the backend means rewriting
//! this file only: every caller passes plain slices with explicit shapes.

use std::sync::LazyLock;

use nalgebra::{DMatrixView, DMatrixViewMut, Dyn};

/// The instruction-set level of this CPU, detected once.
static ARCH: LazyLock<pulp::Arch> = LazyLock::new(pulp::Arch::new);

/// Runs `f` compiled for the widest SIMD level this CPU supports. `f` should be plain loops
/// that LLVM can vectorise; it is inlined into one copy per level. Element-wise loops give
/// the same bits on every level; reductions should keep a fixed number of accumulators (as
/// [`dot`] does) so that they do too.
#[inline(always)]
pub fn simd<R>(f: impl FnOnce() -> R) -> R {
    ARCH.dispatch(f)
}

/// Largest dimension handled by the plain loops instead of gemm (nalgebra's own cut-off is 5).
const SMALL: usize = 8;

fn view(
    data: &[f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
) -> DMatrixView<'_, f32, Dyn, Dyn> {
    DMatrixView::from_slice_with_strides(data, rows, cols, rs, cs)
}

fn view_mut(
    data: &mut [f32],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
) -> DMatrixViewMut<'_, f32, Dyn, Dyn> {
    DMatrixViewMut::from_slice_with_strides_mut(data, rows, cols, rs, cs)
}

/// Dot product with eight independent accumulators, so it vectorises without reassociation.
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s = acc.iter().sum::<f32>();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `y += alpha * x`, elementwise.
#[inline(always)]
pub fn axpy(alpha: f32, x: &[f32], y: &mut [f32]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * xi;
    }
}

/// Affine layer forward: `y (m×n) = x (m×k) · wᵀ + b`, with `w` stored `n×k` (PyTorch's
/// `nn.Linear` layout: one row per output) and `b` of length `n`.
pub fn linear_forward(
    x: &[f32],
    w: &[f32],
    b: &[f32],
    y: &mut [f32],
    m: usize,
    k: usize,
    n: usize,
) {
    debug_assert!(x.len() >= m * k && w.len() >= n * k && b.len() >= n && y.len() >= m * n);
    if m == 0 {
        return;
    }
    if n <= SMALL || k <= SMALL || m <= SMALL {
        simd(|| {
            for (xi, yi) in x.chunks_exact(k).zip(y.chunks_exact_mut(n)).take(m) {
                for ((yij, wj), bj) in yi.iter_mut().zip(w.chunks_exact(k)).zip(b) {
                    *yij = bj + dot(xi, wj);
                }
            }
        });
        return;
    }
    for yi in y.chunks_exact_mut(n).take(m) {
        yi.copy_from_slice(&b[..n]);
    }
    let xv = view(x, m, k, k, 1);
    let wt = view(w, k, n, 1, k);
    view_mut(y, m, n, n, 1).gemm(1.0, &xv, &wt, 1.0);
}

/// Affine layer backward for the parameters: `dw (n×k) += dyᵀ · x` and `db += Σ_rows dy`.
pub fn linear_backward_params(
    x: &[f32],
    dy: &[f32],
    dw: &mut [f32],
    db: &mut [f32],
    m: usize,
    k: usize,
    n: usize,
) {
    debug_assert!(x.len() >= m * k && dy.len() >= m * n && dw.len() >= n * k && db.len() >= n);
    if m == 0 {
        return;
    }
    simd(|| {
        for dyi in dy.chunks_exact(n).take(m) {
            for (dbj, d) in db.iter_mut().zip(dyi) {
                *dbj += d;
            }
        }
    });
    if n <= SMALL || k <= SMALL || m <= SMALL {
        simd(|| {
            for (xi, dyi) in x.chunks_exact(k).zip(dy.chunks_exact(n)).take(m) {
                for (dwj, &d) in dw.chunks_exact_mut(k).zip(dyi) {
                    axpy(d, xi, dwj);
                }
            }
        });
        return;
    }
    let dyt = view(dy, n, m, 1, n);
    let xv = view(x, m, k, k, 1);
    view_mut(dw, n, k, k, 1).gemm(1.0, &dyt, &xv, 1.0);
}

/// Affine layer backward for the input: `dx (m×k) = dy (m×n) · w (n×k)` (overwrites `dx`).
pub fn linear_backward_input(dy: &[f32], w: &[f32], dx: &mut [f32], m: usize, k: usize, n: usize) {
    debug_assert!(dy.len() >= m * n && w.len() >= n * k && dx.len() >= m * k);
    if m == 0 {
        return;
    }
    if n <= SMALL || k <= SMALL || m <= SMALL {
        simd(|| {
            for (dxi, dyi) in dx.chunks_exact_mut(k).zip(dy.chunks_exact(n)).take(m) {
                dxi.fill(0.0);
                for (wj, &d) in w.chunks_exact(k).zip(dyi) {
                    axpy(d, wj, dxi);
                }
            }
        });
        return;
    }
    let dyv = view(dy, m, n, n, 1);
    let wv = view(w, n, k, k, 1);
    view_mut(dx, m, k, k, 1).gemm(1.0, &dyv, &wv, 0.0);
}

/// Beyond this |x|, tanh(x) rounds to ±1 in f32.
const TANH_CLAMP: f32 = 7.905_311;

/// tanh by a [13/6] odd rational approximation (the well-known coefficients used by Eigen's
/// `ptanh` for float), branch-free so that a loop over a slice vectorises. The maximum absolute
/// error against f64 tanh is about 2e-7 (checked in the tests), far below what matters for
/// gradients computed in f32.
#[inline(always)]
pub fn tanh_approx(x: f32) -> f32 {
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = x.clamp(-TANH_CLAMP, TANH_CLAMP);
    let x2 = x * x;
    let mut p = A13;
    p = p * x2 + A11;
    p = p * x2 + A9;
    p = p * x2 + A7;
    p = p * x2 + A5;
    p = p * x2 + A3;
    p = p * x2 + A1;
    p *= x;
    let mut q = B6;
    q = q * x2 + B4;
    q = q * x2 + B2;
    q = q * x2 + B0;
    (p / q).clamp(-1.0, 1.0)
}

/// Applies [`tanh_approx`] to every element.
pub fn tanh_inplace(v: &mut [f32]) {
    simd(|| {
        for x in v.iter_mut() {
            *x = tanh_approx(*x);
        }
    });
}

/// Backward through tanh given its output `y`: `delta *= 1 - y²`.
pub fn tanh_backward_inplace(delta: &mut [f32], y: &[f32]) {
    simd(|| {
        for (d, yi) in delta.iter_mut().zip(y) {
            *d *= 1.0 - yi * yi;
        }
    });
}

/// Sum of squares, accumulated in f64 (used for gradient norms over ~10⁴ elements).
pub fn sum_squares(v: &[f32]) -> f64 {
    simd(|| {
        // Eight independent accumulators, so it vectorises without reassociation.
        let mut acc = [0.0f64; 8];
        let chunks = v.chunks_exact(8);
        let rest = chunks.remainder();
        for c in chunks {
            for l in 0..8 {
                acc[l] += f64::from(c[l]) * f64::from(c[l]);
            }
        }
        let mut s = acc.iter().sum::<f64>();
        for &x in rest {
            s += f64::from(x) * f64::from(x);
        }
        s
    })
}

/// Multiplies every element by `s`.
pub fn scale_inplace(v: &mut [f32], s: f32) {
    for x in v.iter_mut() {
        *x *= s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fill(n: usize, seed: u32) -> Vec<f32> {
        // A tiny LCG keeps these tests independent of the RNG module.
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect()
    }

    fn naive_forward(x: &[f32], w: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut y = vec![0.0f64; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = f64::from(b[j]);
                for p in 0..k {
                    s += f64::from(x[i * k + p]) * f64::from(w[j * k + p]);
                }
                y[i * n + j] = s;
            }
        }
        y
    }

    /// Both the gemm path and the small-dimension loops agree with a naive f64 product.
    #[test]
    fn linear_ops_match_naive_products() {
        for &(m, k, n) in &[
            (1, 3, 2),
            (7, 24, 4),
            (64, 24, 64),
            (33, 64, 64),
            (64, 64, 1),
            (9, 10, 12),
        ] {
            let x = fill(m * k, 1);
            let w = fill(n * k, 2);
            let b = fill(n, 3);
            let dy = fill(m * n, 4);
            let mut y = vec![0.0; m * n];
            linear_forward(&x, &w, &b, &mut y, m, k, n);
            let want = naive_forward(&x, &w, &b, m, k, n);
            for (a, e) in y.iter().zip(&want) {
                assert!((f64::from(*a) - e).abs() < 1e-5, "forward {m}x{k}x{n}");
            }
            let mut dw = vec![0.5; n * k];
            let mut db = vec![0.25; n];
            linear_backward_params(&x, &dy, &mut dw, &mut db, m, k, n);
            for j in 0..n {
                let mut sb = 0.25f64;
                for i in 0..m {
                    sb += f64::from(dy[i * n + j]);
                }
                assert!((f64::from(db[j]) - sb).abs() < 1e-5);
                for p in 0..k {
                    let mut s = 0.5f64;
                    for i in 0..m {
                        s += f64::from(dy[i * n + j]) * f64::from(x[i * k + p]);
                    }
                    assert!(
                        (f64::from(dw[j * k + p]) - s).abs() < 1e-5,
                        "dw {m}x{k}x{n}"
                    );
                }
            }
            let mut dx = vec![9.0; m * k];
            linear_backward_input(&dy, &w, &mut dx, m, k, n);
            for i in 0..m {
                for p in 0..k {
                    let mut s = 0.0f64;
                    for j in 0..n {
                        s += f64::from(dy[i * n + j]) * f64::from(w[j * k + p]);
                    }
                    assert!(
                        (f64::from(dx[i * k + p]) - s).abs() < 1e-5,
                        "dx {m}x{k}x{n}"
                    );
                }
            }
        }
    }

    #[test]
    fn tanh_approx_is_accurate_and_bounded() {
        let mut worst = 0.0f64;
        let mut x = -12.0f32;
        while x <= 12.0 {
            let e = (f64::from(tanh_approx(x)) - f64::from(x).tanh()).abs();
            worst = worst.max(e);
            assert!(tanh_approx(x).abs() <= 1.0);
            x += 1e-3;
        }
        assert!(worst < 5e-7, "max abs error {worst}");
        assert_eq!(tanh_approx(0.0), 0.0);
        assert_eq!(tanh_approx(f32::INFINITY), 1.0);
        assert_eq!(tanh_approx(-50.0), -1.0);
        // Odd symmetry holds exactly, so the net has no bias towards either sign.
        assert_eq!(tanh_approx(0.3), -tanh_approx(-0.3));
    }

    /// The passes compiled for this CPU's SIMD level give exactly what the scalar code
    /// gives, element by element (so results never depend on the machine's instruction set).
    #[test]
    fn simd_passes_match_scalar_code_bit_for_bit() {
        let x: Vec<f32> = fill(1001, 9).iter().map(|v| v * 20.0).collect();
        let mut y = x.clone();
        tanh_inplace(&mut y);
        for (a, b) in x.iter().zip(&y) {
            assert_eq!(tanh_approx(*a).to_bits(), b.to_bits());
        }
        let mut d = fill(1001, 10);
        let want: Vec<f32> = d.iter().zip(&y).map(|(d, y)| d * (1.0 - y * y)).collect();
        tanh_backward_inplace(&mut d, &y);
        assert!(d.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    #[test]
    fn sum_squares_matches_a_plain_sum_at_every_length() {
        for n in (0..20).chain([1001]) {
            let v: Vec<f32> = fill(n, n as u32).iter().map(|x| x * 3.0).collect();
            let want: f64 = v.iter().map(|&x| f64::from(x) * f64::from(x)).sum();
            let got = sum_squares(&v);
            assert!(
                (got - want).abs() <= 1e-12 * want.max(1.0),
                "n={n}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn dot_handles_remainders() {
        let a = fill(19, 5);
        let b = fill(19, 6);
        let want: f64 = a
            .iter()
            .zip(&b)
            .map(|(x, y)| f64::from(*x) * f64::from(*y))
            .sum();
        assert!((f64::from(dot(&a, &b)) - want).abs() < 1e-6);
    }
}
