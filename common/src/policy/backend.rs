//! The numeric backend: dense matrix products and the tanh activation over row-major f32 slices.
//!
//! This is the only module that knows how the arithmetic is done. The three products of an
//! affine layer ([`linear_forward`], [`linear_backward_params`], [`linear_backward_input`])
//! share one register-blocked kernel written for the policy's sizes (minibatches of 64 rows,
//! widths of 24, 64, 4 and 1, everything in L1): `C = init + A·B` where B's rows are read as
//! contiguous vectors and A's elements are broadcast, so a tile of up to 6 rows × 4 vectors
//! (24 AVX-512 accumulators) stays in registers for the whole inner dimension. The forward
//! pass packs `wᵀ` (and the bias) into a padded scratch buffer once per call; the backward
//! passes read the weights and the layer inputs in place (padded copies only when a width
//! is not a whole number of vectors). The kernel runs on the CPU's widest level through
//! pulp (AVX-512, AVX2 with FMA, or one lane at a time), on native vector types so that the
//! accumulators stay in registers; the workspace forbids `unsafe` and pulp's intrinsics are
//! safe to call once it has checked the CPU.
//!
//! Bits: every element of a product is one chain of fused multiply-adds in a fixed order,
//! starting from its initial value (the bias, zero, or the gradient being accumulated), and
//! vectors only run such chains side by side in their lanes. Tiling, vector width and the
//! number of rows change nothing: every instruction set gives the same bits (without hardware
//! FMA the chain uses `f32::mul_add`, the C library's correctly rounded `fmaf`, which is slow
//! but exact), and each row of a batch gets the bits it would get alone. The element-wise
//! passes (tanh and its derivative) are plain loops written so the compiler can vectorise
//! them, run through [`simd`]; Rust never reassociates or fuses those float operations, so
//! they too give the same bits on every level. Both properties are tested below. Swapping
//! the backend means rewriting this file only: every caller passes plain slices with explicit
//! shapes.

use std::cell::RefCell;
use std::sync::LazyLock;

use pulp::{Simd, WithSimd};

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

/// The few vector operations the products need, on one SIMD level's native vector type
/// (`__m512`, `__m256`, or a lone `f32`): native types, unlike pulp's portable arrays of
/// lanes, stay in registers when a tile holds two dozen of them.
trait Lanes: Copy {
    /// One vector.
    type V: Copy;
    /// `f32` lanes per vector (at most 16).
    const N: usize;
    /// Every lane `x`.
    fn splat(self, x: f32) -> Self::V;
    /// `a · b + c`, rounded once (a fused multiply-add on every level).
    fn fma(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// The first `N` elements of `src`.
    fn load(self, src: &[f32]) -> Self::V;
    /// Writes `v` to the first `N` elements of `dst`.
    fn store(self, dst: &mut [f32], v: Self::V);
    /// `src` (shorter than a vector) followed by zeros.
    fn load_partial(self, src: &[f32]) -> Self::V;
    /// The first `dst.len()` lanes of `v` (fewer than a vector) into `dst`.
    fn store_partial(self, dst: &mut [f32], v: Self::V);

    /// Writes `wᵀ` (`w` is `n × k`, row-major) into the first `n` columns of `wt` (`k` rows
    /// of stride `np`, a whole number of vectors; the columns from `n` on are left alone, or
    /// zeroed, as the implementation finds cheaper). Pure data movement: no rounding.
    #[inline(always)]
    fn transpose(self, w: &[f32], n: usize, k: usize, wt: &mut [f32], np: usize) {
        for (j, wj) in w.chunks_exact(k.max(1)).take(n).enumerate() {
            for (dst, &v) in wt[j..].iter_mut().step_by(np).zip(wj) {
                *dst = v;
            }
        }
    }
}

/// One lane at a time, for CPUs without AVX2 and FMA (`f32::mul_add` is then the C library's
/// correctly rounded `fmaf`: slow, but the same bits).
#[derive(Clone, Copy)]
struct OneLane;

impl Lanes for OneLane {
    type V = f32;
    const N: usize = 1;
    #[inline(always)]
    fn splat(self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    fn fma(self, a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
    #[inline(always)]
    fn load(self, src: &[f32]) -> f32 {
        src[0]
    }
    #[inline(always)]
    fn store(self, dst: &mut [f32], v: f32) {
        dst[0] = v;
    }
    #[inline(always)]
    fn load_partial(self, src: &[f32]) -> f32 {
        src.first().copied().unwrap_or(0.0)
    }
    #[inline(always)]
    fn store_partial(self, dst: &mut [f32], v: f32) {
        if let Some(d) = dst.first_mut() {
            *d = v;
        }
    }
}

#[cfg(target_arch = "x86_64")]
impl Lanes for pulp::x86::V3 {
    type V = core::arch::x86_64::__m256;
    const N: usize = 8;
    #[inline(always)]
    fn splat(self, x: f32) -> Self::V {
        self.avx._mm256_set1_ps(x)
    }
    #[inline(always)]
    fn fma(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        self.fma._mm256_fmadd_ps(a, b, c)
    }
    #[inline(always)]
    fn load(self, src: &[f32]) -> Self::V {
        match src.first_chunk::<8>() {
            Some(a) => pulp::cast(*a),
            None => panic!("load of {} < 8 elements", src.len()),
        }
    }
    #[inline(always)]
    fn store(self, dst: &mut [f32], v: Self::V) {
        match dst.first_chunk_mut::<8>() {
            Some(d) => *d = pulp::cast(v),
            None => panic!("store to {} < 8 elements", dst.len()),
        }
    }
    #[inline(always)]
    fn load_partial(self, src: &[f32]) -> Self::V {
        pulp::cast(self.partial_load_f32s(src))
    }
    #[inline(always)]
    fn store_partial(self, dst: &mut [f32], v: Self::V) {
        self.partial_store_f32s(dst, pulp::cast(v));
    }
}

#[cfg(target_arch = "x86_64")]
impl Lanes for pulp::x86::V4 {
    type V = core::arch::x86_64::__m512;
    const N: usize = 16;
    #[inline(always)]
    fn splat(self, x: f32) -> Self::V {
        self.avx512f._mm512_set1_ps(x)
    }
    #[inline(always)]
    fn fma(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        self.avx512f._mm512_fmadd_ps(a, b, c)
    }
    #[inline(always)]
    fn load(self, src: &[f32]) -> Self::V {
        match src.first_chunk::<16>() {
            Some(a) => pulp::cast(*a),
            None => panic!("load of {} < 16 elements", src.len()),
        }
    }
    #[inline(always)]
    fn store(self, dst: &mut [f32], v: Self::V) {
        match dst.first_chunk_mut::<16>() {
            Some(d) => *d = pulp::cast(v),
            None => panic!("store to {} < 16 elements", dst.len()),
        }
    }
    #[inline(always)]
    fn load_partial(self, src: &[f32]) -> Self::V {
        pulp::cast(self.partial_load_f32s(src))
    }
    #[inline(always)]
    fn store_partial(self, dst: &mut [f32], v: Self::V) {
        self.partial_store_f32s(dst, pulp::cast(v));
    }
    /// 16 × 16 blocks transposed in registers (three rounds of shuffles) instead of one
    /// element at a time.
    #[inline(always)]
    fn transpose(self, w: &[f32], n: usize, k: usize, wt: &mut [f32], np: usize) {
        let zero = self.splat(0.0);
        for jb in (0..n).step_by(16) {
            let rows = (n - jb).min(16);
            for pb in (0..k).step_by(16) {
                let mut r = [zero; 16];
                for (i, ri) in r.iter_mut().enumerate().take(rows) {
                    *ri = load_padded(self, &w[(jb + i) * k + pb..(jb + i + 1) * k]);
                }
                let t = transpose16(self, r);
                for (q, tq) in t.iter().enumerate().take((k - pb).min(16)) {
                    self.store(&mut wt[(pb + q) * np + jb..], *tq);
                }
            }
        }
    }
}

/// Transposes the 16 × 16 block whose rows are `r`.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn transpose16(
    v4: pulp::x86::V4,
    r: [core::arch::x86_64::__m512; 16],
) -> [core::arch::x86_64::__m512; 16] {
    use core::arch::x86_64::{__m512, __m512d};
    let f = v4.avx512f;
    let pd = |x: __m512| -> __m512d { pulp::cast(x) };
    let ps = |x: __m512d| -> __m512 { pulp::cast(x) };
    // Pairs of rows interleaved element by element, then pairs of pairs two by two: b[4i + q]
    // holds, in each 128-bit lane L, column 4L + q of rows 4i..4i + 4.
    let mut a = r;
    for i in 0..8 {
        a[2 * i] = f._mm512_unpacklo_ps(r[2 * i], r[2 * i + 1]);
        a[2 * i + 1] = f._mm512_unpackhi_ps(r[2 * i], r[2 * i + 1]);
    }
    let mut b = a;
    for i in 0..4 {
        let (a0, a1, a2, a3) = (
            pd(a[4 * i]),
            pd(a[4 * i + 1]),
            pd(a[4 * i + 2]),
            pd(a[4 * i + 3]),
        );
        b[4 * i] = ps(f._mm512_unpacklo_pd(a0, a2));
        b[4 * i + 1] = ps(f._mm512_unpackhi_pd(a0, a2));
        b[4 * i + 2] = ps(f._mm512_unpacklo_pd(a1, a3));
        b[4 * i + 3] = ps(f._mm512_unpackhi_pd(a1, a3));
    }
    // Then the 128-bit lanes: output row 4L + q gathers lane L of b[q], b[4 + q], b[8 + q],
    // b[12 + q].
    let mut out = b;
    for q in 0..4 {
        let c_lo = f._mm512_shuffle_f32x4::<0x88>(b[q], b[4 + q]);
        let c_hi = f._mm512_shuffle_f32x4::<0xdd>(b[q], b[4 + q]);
        let d_lo = f._mm512_shuffle_f32x4::<0x88>(b[8 + q], b[12 + q]);
        let d_hi = f._mm512_shuffle_f32x4::<0xdd>(b[8 + q], b[12 + q]);
        out[q] = f._mm512_shuffle_f32x4::<0x88>(c_lo, d_lo);
        out[4 + q] = f._mm512_shuffle_f32x4::<0x88>(c_hi, d_hi);
        out[8 + q] = f._mm512_shuffle_f32x4::<0xdd>(c_lo, d_lo);
        out[12 + q] = f._mm512_shuffle_f32x4::<0xdd>(c_hi, d_hi);
    }
    out
}

/// Runs `op` with the [`Lanes`] of the SIMD level pulp handed to [`WithSimd::with_simd`].
trait LanesOp: Sized {
    fn run<L: Lanes>(self, l: L);
}

/// Adapts a [`LanesOp`] to pulp's dispatch.
struct OnLanes<Op>(Op);

impl<Op: LanesOp> WithSimd for OnLanes<Op> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: Simd>(self, s: S) {
        #[cfg(target_arch = "x86_64")]
        {
            let any: &dyn std::any::Any = &s;
            if let Some(&v4) = any.downcast_ref::<pulp::x86::V4>() {
                return self.0.run(v4);
            }
            if let Some(&v3) = any.downcast_ref::<pulp::x86::V3>() {
                return self.0.run(v3);
            }
        }
        let _ = s;
        self.0.run(OneLane)
    }
}

thread_local! {
    /// Scratch for packed operands (a transposed or padded matrix), reused from
    /// call to call so that the products allocate nothing in the steady state.
    static PACK: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// `len` elements of `buf` starting on a 64-byte boundary (a whole AVX-512 vector never
/// straddles two cache lines). They hold whatever the last call left (or zeros): packing
/// overwrites every element the products read except the padding lanes past a matrix's
/// last column, and those only ever meet output lanes that are never stored, so their
/// contents cannot change a result.
fn aligned_scratch(buf: &mut Vec<f32>, len: usize) -> &mut [f32] {
    if buf.len() < len + 16 {
        buf.resize(len + 16, 0.0);
    }
    let skip = (buf.as_ptr().addr() / 4).wrapping_neg() % 16;
    &mut buf[skip..skip + len]
}

/// Where a tile's accumulators start.
#[derive(Clone, Copy)]
enum Init<'a> {
    /// Zero (`C = A·B`).
    Zero,
    /// The same row for every row of C, padded to whole vectors (the bias: `C = 1·bᵀ + A·B`).
    Row(&'a [f32]),
    /// C's current values (`C += A·B`).
    Load,
    /// Row `i` of C starts at `vals[i]` in every column (the bias of a transposed forward).
    Splat(&'a [f32]),
}

/// One product `C = init + A·B` as the tiles see it. `A` (rows × `depth`) is read one scalar
/// at a time, element `(i, p)` at `a[i * a_rs + p * a_cs]`, with `a_cs == 1` (row-major) or
/// `a_rs == 1` (a transposed view). `B` is `depth` rows of `b_rs` elements each, its columns
/// padded to whole vectors (padding lanes only reach output lanes that are not stored).
struct Product<'a> {
    a: &'a [f32],
    a_rs: usize,
    a_cs: usize,
    b: &'a [f32],
    b_rs: usize,
    depth: usize,
    init: Init<'a>,
}

/// Loads `src` (zero-padded when shorter than a vector).
#[inline(always)]
fn load_padded<L: Lanes>(l: L, src: &[f32]) -> L::V {
    if src.len() >= L::N {
        l.load(src)
    } else {
        l.load_partial(src)
    }
}

/// Stores the first `dst.len()` lanes of `v` (all of them when `dst` is a vector or longer).
#[inline(always)]
fn store_partial<L: Lanes>(l: L, dst: &mut [f32], v: L::V) {
    if dst.len() >= L::N {
        l.store(dst, v);
    } else {
        l.store_partial(dst, v);
    }
}

/// `acc[r][t] = x(r) · b[t] + acc[r][t]` over the tile, `b` holding `NV` vectors.
/// (Plain loops over constant bounds throughout the tile: `core::array::from_fn` is not
/// always inlined, and a call out of the SIMD context would leave the accumulators in
/// memory.)
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn rank1<L: Lanes, const MR: usize, const NV: usize>(
    l: L,
    acc: &mut [[L::V; NV]; MR],
    x: impl Fn(usize) -> f32,
    b: &[f32],
) {
    let mut bv = [l.splat(0.0); NV];
    for t in 0..NV {
        bv[t] = l.load(&b[t * L::N..]);
    }
    for r in 0..MR {
        let xr = l.splat(x(r));
        for t in 0..NV {
            acc[r][t] = l.fma(xr, bv[t], acc[r][t]);
        }
    }
}

/// One register tile: rows `i0..i0 + MR` of C and its vectors `v0..v0 + NV`, held in `MR × NV`
/// accumulators while `p` runs over the whole depth: for each `p`, `NV` vectors of B's row
/// `p` are loaded and every row's `A[i, p]` is broadcast against them. Each element of C is
/// therefore one chain of fused multiply-adds in the order `p = 0, 1, …` starting from its
/// initial value — the same chain whatever the tile sizes, the vector width or the number of
/// rows, which is what makes the bits independent of the instruction set and the batch.
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn tile<L: Lanes, const MR: usize, const NV: usize>(
    l: L,
    g: &Product<'_>,
    c: &mut [f32],
    c_rs: usize,
    cols: usize,
    i0: usize,
    v0: usize,
) {
    let col0 = v0 * L::N;
    let width = NV * L::N;
    let depth = g.depth;
    let mut acc = [[l.splat(0.0); NV]; MR];
    match g.init {
        Init::Zero => {}
        Init::Row(row) => {
            for r in 0..MR {
                for t in 0..NV {
                    acc[r][t] = l.load(&row[col0 + t * L::N..]);
                }
            }
        }
        Init::Load => {
            for r in 0..MR {
                let crow = &c[(i0 + r) * c_rs..(i0 + r) * c_rs + cols];
                for t in 0..NV {
                    acc[r][t] = load_padded(l, &crow[col0 + t * L::N..]);
                }
            }
        }
        Init::Splat(vals) => {
            let vals = &vals[i0..i0 + MR];
            for r in 0..MR {
                acc[r] = [l.splat(vals[r]); NV];
            }
        }
    }
    if g.a_cs == 1 {
        // A row-major: each row's `depth` scalars are contiguous.
        let mut rows: [&[f32]; MR] = [&[]; MR];
        for r in 0..MR {
            rows[r] = &g.a[(i0 + r) * g.a_rs..(i0 + r) * g.a_rs + depth];
        }
        for p in 0..depth {
            let b = &g.b[p * g.b_rs + col0..p * g.b_rs + col0 + width];
            rank1(l, &mut acc, |r| rows[r][p], b);
        }
    } else {
        // A column-major (`a_rs == 1`): column `p`'s rows are contiguous.
        debug_assert_eq!(g.a_rs, 1);
        for p in 0..depth {
            let col = &g.a[p * g.a_cs + i0..p * g.a_cs + i0 + MR];
            let b = &g.b[p * g.b_rs + col0..p * g.b_rs + col0 + width];
            rank1(l, &mut acc, |r| col[r], b);
        }
    }
    for r in 0..MR {
        let crow = &mut c[(i0 + r) * c_rs..(i0 + r) * c_rs + cols];
        for t in 0..NV {
            store_partial(l, &mut crow[col0 + t * L::N..], acc[r][t]);
        }
    }
}

/// Row counts of the tiles for a block of `nv` vectors, largest first: as many rows as the
/// registers hold (32 vector registers with AVX-512, 16 below), then halving for the rest.
fn tile_rows(wide: bool, nv: usize) -> &'static [usize] {
    match (wide, nv) {
        (true, 4) | (false, 2) => &[6, 4, 2, 1],
        (true, 3) => &[8, 4, 2, 1],
        (true, 2) => &[6, 4, 2, 1],
        (true, _) => &[16, 8, 4, 2, 1],
        (false, _) => &[8, 4, 2, 1],
    }
}

/// Computes `C (rows × cols, row stride c_rs) = init + A·B` tile by tile.
#[inline(always)]
fn product<L: Lanes>(l: L, g: &Product<'_>, c: &mut [f32], rows: usize, cols: usize, c_rs: usize) {
    let wide = L::N >= 16;
    let max_nv = if wide { 4 } else { 2 };
    let nv = cols.div_ceil(L::N);
    let mut v0 = 0;
    while v0 < nv {
        let nvb = (nv - v0).min(max_nv);
        let sizes = tile_rows(wide, nvb);
        let mut i0 = 0;
        while i0 < rows {
            let left = rows - i0;
            let mr = sizes.iter().copied().find(|&r| r <= left).unwrap_or(1);
            macro_rules! tiles {
                ($(($m:literal, $n:literal)),* $(,)?) => {
                    match (mr, nvb) {
                        $(($m, $n) => tile::<L, $m, $n>(l, g, c, c_rs, cols, i0, v0),)*
                        _ => unreachable!("no {mr}x{nvb} tile"),
                    }
                };
            }
            tiles!(
                (6, 4),
                (4, 4),
                (2, 4),
                (1, 4),
                (8, 3),
                (4, 3),
                (2, 3),
                (1, 3),
                (12, 2),
                (8, 2),
                (6, 2),
                (4, 2),
                (2, 2),
                (1, 2),
                (16, 1),
                (8, 1),
                (4, 1),
                (2, 1),
                (1, 1),
            );
            i0 += mr;
        }
        v0 += nvb;
    }
}

/// `src` (rows of `width` elements, row-major) with every row padded to whole vectors: `src` itself when the width is a whole number of vectors, else a padded copy in
/// `buf`. Returns the rows and their stride.
#[inline(always)]
fn padded_rows<'a, L: Lanes>(
    l: L,
    src: &'a [f32],
    width: usize,
    buf: &'a mut Vec<f32>,
) -> (&'a [f32], usize) {
    let stride = width.div_ceil(L::N) * L::N;
    if stride == width {
        return (src, width);
    }
    let padded = aligned_scratch(buf, src.len() / width * stride);
    for (dst, row) in padded.chunks_exact_mut(stride).zip(src.chunks_exact(width)) {
        // Vector by vector (a `copy_from_slice` of a few dozen bytes is a call to memmove).
        for (d, c) in dst.chunks_exact_mut(L::N).zip((0..width).step_by(L::N)) {
            l.store(d, load_padded(l, &row[c..]));
        }
    }
    (padded, stride)
}

/// [`linear_forward`] on one SIMD level.
struct Forward<'a> {
    buf: &'a mut Vec<f32>,
    x: &'a [f32],
    w: &'a [f32],
    b: &'a [f32],
    y: &'a mut [f32],
    m: usize,
    k: usize,
    n: usize,
}

impl LanesOp for Forward<'_> {
    #[inline(always)]
    fn run<L: Lanes>(self, l: L) {
        let Self {
            buf,
            x,
            w,
            b,
            y,
            m,
            k,
            n,
        } = self;
        if 2 * n <= L::N {
            // A narrow head (4 or 1 outputs): rows of y would fill at most half a vector, so
            // compute yᵀ = w · xᵀ instead, with the m rows along the vectors, and transpose
            // the few outputs back.
            let mp = m.div_ceil(L::N) * L::N;
            let packed = aligned_scratch(buf, (k + n) * mp);
            let (xt, yt) = packed.split_at_mut(k * mp);
            l.transpose(x, m, k, xt, mp);
            let g = Product {
                a: w,
                a_rs: k,
                a_cs: 1,
                b: xt,
                b_rs: mp,
                depth: k,
                init: Init::Splat(b),
            };
            product(l, &g, yt, n, m, mp);
            for (j, ytj) in yt.chunks_exact(mp).enumerate() {
                for (dst, &v) in y[j..].iter_mut().step_by(n).zip(&ytj[..m]) {
                    *dst = v;
                }
            }
            return;
        }
        let np = n.div_ceil(L::N) * L::N;
        // wᵀ (k × n, rows padded to whole vectors) and the bias as one more row.
        let packed = aligned_scratch(buf, (k + 1) * np);
        let (wt, bias) = packed.split_at_mut(k * np);
        l.transpose(w, n, k, wt, np);
        bias[..n].copy_from_slice(b);
        let g = Product {
            a: x,
            a_rs: k,
            a_cs: 1,
            b: wt,
            b_rs: np,
            depth: k,
            init: Init::Row(bias),
        };
        product(l, &g, y, m, n, n);
    }
}

/// [`linear_backward_params`]' weight gradient on one SIMD level.
struct BackwardParams<'a> {
    buf: &'a mut Vec<f32>,
    x: &'a [f32],
    dy: &'a [f32],
    dw: &'a mut [f32],
    m: usize,
    k: usize,
    n: usize,
}

impl LanesOp for BackwardParams<'_> {
    #[inline(always)]
    fn run<L: Lanes>(self, l: L) {
        let Self {
            buf,
            x,
            dy,
            dw,
            m,
            k,
            n,
        } = self;
        let (xp, stride) = padded_rows(l, x, k, buf);
        // dw (n × k) += dyᵀ · x, with A = dyᵀ read down dy's columns.
        let g = Product {
            a: dy,
            a_rs: 1,
            a_cs: n,
            b: xp,
            b_rs: stride,
            depth: m,
            init: Init::Load,
        };
        product(l, &g, dw, n, k, k);
    }
}

/// [`linear_backward_input`] on one SIMD level.
struct BackwardInput<'a> {
    buf: &'a mut Vec<f32>,
    dy: &'a [f32],
    w: &'a [f32],
    dx: &'a mut [f32],
    m: usize,
    k: usize,
    n: usize,
}

impl LanesOp for BackwardInput<'_> {
    #[inline(always)]
    fn run<L: Lanes>(self, l: L) {
        let Self {
            buf,
            dy,
            w,
            dx,
            m,
            k,
            n,
        } = self;
        let (wp, stride) = padded_rows(l, w, k, buf);
        let g = Product {
            a: dy,
            a_rs: n,
            a_cs: 1,
            b: wp,
            b_rs: stride,
            depth: n,
            init: Init::Zero,
        };
        product(l, &g, dx, m, k, k);
    }
}

/// Affine layer forward: `y (m×n) = x (m×k) · wᵀ + b`, with `w` stored `n×k` (PyTorch's
/// `nn.Linear` layout: one row per output) and `b` of length `n`. Element `y[i, j]` is
/// `b[j]` followed by `k` fused multiply-adds `+= x[i, p] · w[j, p]` in the order `p = 0..k`.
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
    if m == 0 || n == 0 {
        return;
    }
    PACK.with_borrow_mut(|buf| {
        ARCH.dispatch(OnLanes(Forward {
            buf,
            x: &x[..m * k],
            w: &w[..n * k],
            b: &b[..n],
            y: &mut y[..m * n],
            m,
            k,
            n,
        }))
    });
}

/// Affine layer backward for the parameters: `dw (n×k) += dyᵀ · x` and `db += Σ_rows dy`.
/// Element `dw[j, p]` gets `m` fused multiply-adds `+= dy[i, j] · x[i, p]` in the order
/// `i = 0..m`, starting from its current value.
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
    if m == 0 || n == 0 {
        return;
    }
    simd(|| {
        for dyi in dy.chunks_exact(n).take(m) {
            for (dbj, d) in db.iter_mut().zip(dyi) {
                *dbj += d;
            }
        }
    });
    if k == 0 {
        return;
    }
    PACK.with_borrow_mut(|buf| {
        ARCH.dispatch(OnLanes(BackwardParams {
            buf,
            x: &x[..m * k],
            dy: &dy[..m * n],
            dw: &mut dw[..n * k],
            m,
            k,
            n,
        }))
    });
}

/// Affine layer backward for the input: `dx (m×k) = dy (m×n) · w (n×k)` (overwrites `dx`).
/// Element `dx[i, p]` is `n` fused multiply-adds `+= dy[i, j] · w[j, p]` in the order
/// `j = 0..n`, starting from zero.
pub fn linear_backward_input(dy: &[f32], w: &[f32], dx: &mut [f32], m: usize, k: usize, n: usize) {
    debug_assert!(dy.len() >= m * n && w.len() >= n * k && dx.len() >= m * k);
    if m == 0 || k == 0 {
        return;
    }
    PACK.with_borrow_mut(|buf| {
        ARCH.dispatch(OnLanes(BackwardInput {
            buf,
            dy: &dy[..m * n],
            w: &w[..n * k],
            dx: &mut dx[..m * k],
            m,
            k,
            n,
        }))
    });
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

    /// The products' specification, in plain scalar code: every element is one chain of
    /// fused multiply-adds in a fixed order (see each function's doc comment).
    fn fma_forward(x: &[f32], w: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut y = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                y[i * n + j] = (0..k).fold(b[j], |s, p| x[i * k + p].mul_add(w[j * k + p], s));
            }
        }
        y
    }

    fn fma_backward_params(x: &[f32], dy: &[f32], dw: &mut [f32], m: usize, k: usize, n: usize) {
        for j in 0..n {
            for p in 0..k {
                let d = &mut dw[j * k + p];
                *d = (0..m).fold(*d, |s, i| dy[i * n + j].mul_add(x[i * k + p], s));
            }
        }
    }

    fn fma_backward_input(dy: &[f32], w: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut dx = vec![0.0; m * k];
        for i in 0..m {
            for p in 0..k {
                dx[i * k + p] = (0..n).fold(0.0, |s, j| dy[i * n + j].mul_add(w[j * k + p], s));
            }
        }
        dx
    }

    /// Runs `op` on SIMD level `level` (0: one lane, 1: AVX2 + FMA, 2: AVX-512); false when
    /// this CPU lacks it.
    fn run_on(level: usize, op: impl LanesOp) -> bool {
        match level {
            0 => {
                op.run(OneLane);
                true
            }
            #[cfg(target_arch = "x86_64")]
            1 => pulp::x86::V3::try_new()
                .map(|s| Simd::vectorize(s, OnLanes(op)))
                .is_some(),
            #[cfg(target_arch = "x86_64")]
            2 => pulp::x86::V4::try_new()
                .map(|s| Simd::vectorize(s, OnLanes(op)))
                .is_some(),
            _ => false,
        }
    }

    fn same_bits(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// Shapes that exercise every tile: remainder rows and columns, widths that are not
    /// whole vectors, one row, the 4- and 1-wide heads, several column blocks, empty sides.
    const SHAPES: &[(usize, usize, usize)] = &[
        (1, 3, 2),
        (7, 24, 4),
        (64, 24, 64),
        (33, 64, 64),
        (64, 64, 4),
        (64, 64, 1),
        (64, 4, 64),
        (64, 1, 64),
        (1, 64, 64),
        (1, 24, 1),
        (9, 10, 12),
        (5, 17, 33),
        (16, 16, 16),
        (17, 31, 47),
        (100, 7, 130),
        (13, 0, 5),
        (3, 5, 0),
    ];

    /// On every SIMD level this CPU has, the products give exactly the bits of the scalar
    /// fused-multiply-add chains above: the results depend neither on the instruction set
    /// nor on how the kernel tiles the matrices.
    #[test]
    fn products_match_fma_chains_bit_for_bit_on_every_level() {
        let mut levels_run = 0;
        for level in 0..3 {
            let mut ran = false;
            for &(m, k, n) in SHAPES {
                let x = fill(m * k, 1);
                let w = fill(n * k, 2);
                let b = fill(n, 3);
                let dy = fill(m * n, 4);
                let mut buf = Vec::new();
                let mut y = vec![f32::NAN; m * n];
                ran = run_on(
                    level,
                    Forward {
                        buf: &mut buf,
                        x: &x,
                        w: &w,
                        b: &b,
                        y: &mut y,
                        m,
                        k,
                        n,
                    },
                );
                if !ran {
                    break;
                }
                let want = fma_forward(&x, &w, &b, m, k, n);
                assert!(same_bits(&y, &want), "forward {m}x{k}x{n} on level {level}");
                let mut dw = fill(n * k, 5);
                let mut want = dw.clone();
                run_on(
                    level,
                    BackwardParams {
                        buf: &mut buf,
                        x: &x,
                        dy: &dy,
                        dw: &mut dw,
                        m,
                        k,
                        n,
                    },
                );
                fma_backward_params(&x, &dy, &mut want, m, k, n);
                assert!(same_bits(&dw, &want), "dw {m}x{k}x{n} on level {level}");
                let mut dx = vec![f32::NAN; m * k];
                run_on(
                    level,
                    BackwardInput {
                        buf: &mut buf,
                        dy: &dy,
                        w: &w,
                        dx: &mut dx,
                        m,
                        k,
                        n,
                    },
                );
                let want = fma_backward_input(&dy, &w, m, k, n);
                assert!(same_bits(&dx, &want), "dx {m}x{k}x{n} on level {level}");
            }
            levels_run += usize::from(ran);
        }
        assert!(levels_run >= 1);
    }

    /// The public entry points (this CPU's widest level, slices longer than the shapes)
    /// agree with the chains too, and a row's output does not depend on the other rows.
    #[test]
    fn public_products_match_and_rows_do_not_depend_on_the_batch() {
        for &(m, k, n) in SHAPES {
            let x = fill(m * k + 3, 1);
            let w = fill(n * k + 3, 2);
            let b = fill(n + 3, 3);
            let dy = fill(m * n + 3, 4);
            let mut y = vec![7.0; m * n + 3];
            linear_forward(&x, &w, &b, &mut y, m, k, n);
            assert!(same_bits(&y[..m * n], &fma_forward(&x, &w, &b, m, k, n)));
            assert!(y[m * n..].iter().all(|&v| v == 7.0), "forward wrote past y");
            for i in 0..m {
                let mut row = vec![0.0; n];
                linear_forward(&x[i * k..(i + 1) * k], &w, &b, &mut row, 1, k, n);
                assert!(
                    same_bits(&row, &y[i * n..(i + 1) * n]),
                    "row {i} of {m}x{k}x{n}"
                );
            }
            let mut dw = vec![0.5; n * k + 3];
            let mut db = vec![0.25; n + 3];
            let mut want = dw.clone();
            linear_backward_params(&x, &dy, &mut dw, &mut db, m, k, n);
            fma_backward_params(&x, &dy, &mut want, m, k, n);
            assert!(same_bits(&dw, &want), "dw {m}x{k}x{n}");
            assert!(db[n..].iter().all(|&v| v == 0.25), "db written past n");
            let mut dx = vec![9.0; m * k + 3];
            linear_backward_input(&dy, &w, &mut dx, m, k, n);
            assert!(same_bits(
                &dx[..m * k],
                &fma_backward_input(&dy, &w, m, k, n)
            ));
            assert!(
                dx[m * k..].iter().all(|&v| v == 9.0),
                "dx written past m x k"
            );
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
