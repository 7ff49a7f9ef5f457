//! A small deterministic matrix product for the native network: `C = A · B + bias`, with `B`
//! (the weights) packed once into 32-column panels.
//!
//! Every output element is `bias[j]` followed by fused multiply-adds over `k = 0, 1, …, K−1` in
//! that order, whatever the CPU path (AVX-512, AVX2+FMA or the scalar `mul_add` fallback), the
//! row blocking and the number of rows: a row's result depends only on that row. That is what
//! makes caching and sharing results across passes, members and steps exact.

use rayon::prelude::*;

/// Columns per packed panel.
pub const NR: usize = 32;

/// A `K × N` matrix packed for [`gemm`], with its bias.
#[derive(Clone, Debug)]
pub struct Packed {
    pub k: usize,
    pub n: usize,
    /// `panels × K × NR`, zero-padded columns.
    data: Vec<f32>,
    /// Padded to a whole panel.
    bias: Vec<f32>,
}

impl Packed {
    /// From a row-major `N × K` matrix (PyTorch's `Linear.weight` layout) and a bias of `N`.
    pub fn from_nk(w: &[f32], n: usize, k: usize, bias: Option<&[f32]>) -> Packed {
        assert_eq!(w.len(), n * k);
        Packed::from_fn(k, n, |kk, j| w[j * k + kk], bias)
    }

    /// From `b(k, j)` for `k < K`, `j < N`.
    pub fn from_fn(
        k: usize,
        n: usize,
        b: impl Fn(usize, usize) -> f32,
        bias: Option<&[f32]>,
    ) -> Packed {
        let panels = n.div_ceil(NR);
        let mut data = vec![0f32; panels * k * NR];
        for p in 0..panels {
            for kk in 0..k {
                for c in 0..NR {
                    let j = p * NR + c;
                    if j < n {
                        data[(p * k + kk) * NR + c] = b(kk, j);
                    }
                }
            }
        }
        let mut bv = vec![0f32; panels * NR];
        if let Some(bias) = bias {
            assert_eq!(bias.len(), n);
            bv[..n].copy_from_slice(bias);
        }
        Packed {
            k,
            n,
            data,
            bias: bv,
        }
    }

    fn panels(&self) -> usize {
        self.n.div_ceil(NR)
    }

    /// Element `(k, j)` of the matrix.
    pub fn get(&self, kk: usize, j: usize) -> f32 {
        assert!(kk < self.k && j < self.n);
        self.data[((j / NR) * self.k + kk) * NR + j % NR]
    }

    /// The bias of column `j`.
    pub fn bias_of(&self, j: usize) -> f32 {
        assert!(j < self.n);
        self.bias[j]
    }

    /// Same shape and the same bits in every weight and bias.
    pub fn same_bits(&self, other: &Packed) -> bool {
        self.k == other.k
            && self.n == other.n
            && same_bits(&self.data, &other.data)
            && same_bits(&self.bias, &other.bias)
    }
}

/// Bit-for-bit equality (unlike `==` on floats: NaN equals itself, -0 differs from +0).
pub fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum Isa {
    Avx512,
    Avx2,
    Scalar,
}

fn isa() -> Isa {
    use std::sync::OnceLock;
    static ISA: OnceLock<Isa> = OnceLock::new();
    *ISA.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::env::var_os("EPH_NATIVE_SCALAR").is_some() {
                return Isa::Scalar;
            }
            if is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Scalar
    })
}

/// `c[m × n] = a[m × k] · b + bias` (row-major, `c` exactly `m × n`).
pub fn gemm(a: &[f32], m: usize, b: &Packed, c: &mut [f32]) {
    let k = b.k;
    assert!(a.len() >= m * k && c.len() >= m * b.n);
    if m == 0 {
        return;
    }
    match isa() {
        #[cfg(target_arch = "x86_64")]
        Isa::Avx512 => unsafe { x86::gemm_avx512(a, m, b, c) },
        #[cfg(target_arch = "x86_64")]
        Isa::Avx2 => unsafe { x86::gemm_avx2(a, m, b, c) },
        _ => gemm_scalar(a, m, b, c),
    }
}

/// [`gemm`] with the rows split over the current rayon pool (same results).
pub fn gemm_par(a: &[f32], m: usize, b: &Packed, c: &mut [f32]) {
    let threads = rayon::current_num_threads();
    const CHUNK: usize = 48;
    if threads <= 1 || m < 2 * CHUNK {
        return gemm(a, m, b, c);
    }
    let (k, n) = (b.k, b.n);
    c[..m * n]
        .par_chunks_mut(CHUNK * n)
        .zip(a[..m * k].par_chunks(CHUNK * k))
        .for_each(|(cc, aa)| gemm(aa, aa.len() / k, b, cc));
}

fn gemm_scalar(a: &[f32], m: usize, b: &Packed, c: &mut [f32]) {
    let (k, n) = (b.k, b.n);
    for p in 0..b.panels() {
        let panel = &b.data[p * k * NR..(p + 1) * k * NR];
        let cols = NR.min(n - p * NR);
        for i in 0..m {
            let row = &a[i * k..(i + 1) * k];
            let mut acc = [0f32; NR];
            acc.copy_from_slice(&b.bias[p * NR..(p + 1) * NR]);
            for (kk, &x) in row.iter().enumerate() {
                let bk = &panel[kk * NR..(kk + 1) * NR];
                for c2 in 0..NR {
                    acc[c2] = x.mul_add(bk[c2], acc[c2]);
                }
            }
            c[i * n + p * NR..i * n + p * NR + cols].copy_from_slice(&acc[..cols]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Packed, NR};
    use std::arch::x86_64::*;

    /// `$block::<R>(args)` for the block height `R == $r`: a const generic needs one literal per
    /// height (the listed ones, else 1).
    macro_rules! by_rows {
        ($r:expr, $block:ident $args:tt, [$($n:literal)*]) => {
            match $r {
                $($n => $block::<$n> $args,)*
                _ => $block::<1> $args,
            }
        };
    }

    /// Rows of A kept in L2 while all panels are swept (a multiple of both block heights, the
    /// AVX-512 path's 12 and the AVX2 path's `MR2`, so only the last block of A can be short).
    const MC: usize = 96;

    /// Depth of one pass over K: a panel's slice (`KC × NR` floats, 32 KiB) stays in L1 while
    /// the row blocks sweep it. Splitting K only spills and reloads the accumulators, so every
    /// element still sees its multiply-adds in order `k = 0, 1, …` (same bits).
    const KC: usize = 256;

    /// Rows `a[r · lda + kk]` for `kk < k` against a panel slice; the accumulators start from
    /// `bias` (first slice of K) or from what `out` holds (later slices).
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn block512<const R: usize>(
        a: *const f32,
        lda: usize,
        k: usize,
        panel: *const f32,
        bias: *const f32,
        out: *mut f32,
        ldc: usize,
        cols: usize,
        resume: bool,
    ) {
        let b0 = _mm512_loadu_ps(bias);
        let b1 = _mm512_loadu_ps(bias.add(16));
        let mut acc = [[b0, b1]; R];
        if resume {
            for (r, accr) in acc.iter_mut().enumerate() {
                let o = out.add(r * ldc);
                if cols == NR {
                    accr[0] = _mm512_loadu_ps(o);
                    accr[1] = _mm512_loadu_ps(o.add(16));
                } else {
                    let mut tmp = [0f32; NR];
                    std::ptr::copy_nonoverlapping(o, tmp.as_mut_ptr(), cols);
                    accr[0] = _mm512_loadu_ps(tmp.as_ptr());
                    accr[1] = _mm512_loadu_ps(tmp.as_ptr().add(16));
                }
            }
        }
        for kk in 0..k {
            let p0 = _mm512_loadu_ps(panel.add(kk * NR));
            let p1 = _mm512_loadu_ps(panel.add(kk * NR + 16));
            for (r, accr) in acc.iter_mut().enumerate() {
                let x = _mm512_set1_ps(*a.add(r * lda + kk));
                accr[0] = _mm512_fmadd_ps(x, p0, accr[0]);
                accr[1] = _mm512_fmadd_ps(x, p1, accr[1]);
            }
        }
        for (r, accr) in acc.iter().enumerate() {
            let o = out.add(r * ldc);
            if cols == NR {
                _mm512_storeu_ps(o, accr[0]);
                _mm512_storeu_ps(o.add(16), accr[1]);
            } else {
                let mut tmp = [0f32; NR];
                _mm512_storeu_ps(tmp.as_mut_ptr(), accr[0]);
                _mm512_storeu_ps(tmp.as_mut_ptr().add(16), accr[1]);
                std::ptr::copy_nonoverlapping(tmp.as_ptr(), o, cols);
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn gemm_avx512(a: &[f32], m: usize, b: &Packed, c: &mut [f32]) {
        let (k, n) = (b.k, b.n);
        let (ap, cp) = (a.as_ptr(), c.as_mut_ptr());
        for i0 in (0..m).step_by(MC) {
            let i1 = (i0 + MC).min(m);
            for k0 in (0..k.max(1)).step_by(KC) {
                let kl = KC.min(k - k0);
                let resume = k0 > 0;
                for p in 0..b.panels() {
                    let panel = b.data.as_ptr().add(p * k * NR + k0 * NR);
                    let bias = b.bias.as_ptr().add(p * NR);
                    let cols = NR.min(n - p * NR);
                    let mut i = i0;
                    while i < i1 {
                        let r = (i1 - i).min(12);
                        let (aa, oo) = (ap.add(i * k + k0), cp.add(i * n + p * NR));
                        by_rows!(
                            r,
                            block512(aa, k, kl, panel, bias, oo, n, cols, resume),
                            [12 11 10 9 8 7 6 5 4 3 2]
                        );
                        i += r;
                    }
                }
            }
        }
    }

    /// Rows per AVX2 block. AVX2 has 16 vector registers: 6 rows × 2 vectors of accumulators,
    /// the panel's two vectors and the broadcast take 15. A block of 3 rows × 32 columns needed
    /// 17 and spilled an accumulator to the stack on every multiply-add (2026-12-25: 38% of the
    /// matrix product's samples on the spill's store and reload, Zen 3).
    const MR2: usize = 6;

    /// Columns per AVX2 block: half a panel.
    const NR2: usize = NR / 2;

    /// `R` rows `a[r · k + kk]` against one half of a panel (`cols` ≤ 16 of its columns are
    /// real); the accumulators start from `bias`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn block256<const R: usize>(
        a: *const f32,
        k: usize,
        half: *const f32,
        bias: *const f32,
        out: *mut f32,
        ldc: usize,
        cols: usize,
    ) {
        let bb = [_mm256_loadu_ps(bias), _mm256_loadu_ps(bias.add(8))];
        let mut acc = [bb; R];
        for kk in 0..k {
            let pp = half.add(kk * NR);
            let (p0, p1) = (_mm256_loadu_ps(pp), _mm256_loadu_ps(pp.add(8)));
            for (r, accr) in acc.iter_mut().enumerate() {
                let x = _mm256_set1_ps(*a.add(r * k + kk));
                accr[0] = _mm256_fmadd_ps(x, p0, accr[0]);
                accr[1] = _mm256_fmadd_ps(x, p1, accr[1]);
            }
        }
        // Through a buffer: `cols` may be short of the half (once per row and block, not per k).
        let mut tmp = [0f32; NR2];
        for (r, accr) in acc.iter().enumerate() {
            _mm256_storeu_ps(tmp.as_mut_ptr(), accr[0]);
            _mm256_storeu_ps(tmp.as_mut_ptr().add(8), accr[1]);
            std::ptr::copy_nonoverlapping(tmp.as_ptr(), out.add(r * ldc), cols);
        }
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn gemm_avx2(a: &[f32], m: usize, b: &Packed, c: &mut [f32]) {
        let (k, n) = (b.k, b.n);
        let (ap, cp) = (a.as_ptr(), c.as_mut_ptr());
        for i0 in (0..m).step_by(MC) {
            let i1 = (i0 + MC).min(m);
            for p in 0..b.panels() {
                // The second half of a panel that only padding fills is skipped.
                for h in 0..2 {
                    let j0 = p * NR + h * NR2;
                    if j0 >= n {
                        break;
                    }
                    let half = b.data.as_ptr().add(p * k * NR + h * NR2);
                    let bias = b.bias.as_ptr().add(j0);
                    let cols = NR2.min(n - j0);
                    let mut i = i0;
                    while i < i1 {
                        let r = (i1 - i).min(MR2);
                        let (aa, oo) = (ap.add(i * k), cp.add(i * n + j0));
                        by_rows!(r, block256(aa, k, half, bias, oo, n, cols), [6 5 4 3 2]);
                        i += r;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_agree_bitwise_and_rows_are_independent() {
        // The second shape is deeper than one K slice of the AVX-512 path (accumulators resumed);
        // the last panel is filled up to its first half (45, 40, 5), into its second half (57),
        // or whole (64): each way the AVX2 path's half blocks can end.
        for (m, k, n) in [
            (13, 37, 45),
            (14, 600, 40),
            (7, 20, 5),
            (9, 50, 57),
            (101, 33, 64),
        ] {
            check_shape(m, k, n);
        }
    }

    fn check_shape(m: usize, k: usize, n: usize) {
        let w: Vec<f32> = (0..n * k)
            .map(|i| ((i * 7919 % 1000) as f32 - 500.0) * 1e-3)
            .collect();
        let bias: Vec<f32> = (0..n).map(|i| i as f32 * 0.01).collect();
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i * 104729 % 997) as f32 - 498.0) * 1e-2)
            .collect();
        let b = Packed::from_nk(&w, n, k, Some(&bias));
        let mut c = vec![0f32; m * n];
        gemm(&a, m, &b, &mut c);
        let mut s = vec![0f32; m * n];
        gemm_scalar(&a, m, &b, &mut s);
        assert_eq!(c, s);
        // Every vector path this CPU has, not only the one `gemm` picks.
        #[cfg(target_arch = "x86_64")]
        {
            let mut v = vec![0f32; m * n];
            if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
                unsafe { x86::gemm_avx2(&a, m, &b, &mut v) };
                assert_eq!(v, s, "AVX2 path, {m}×{k}×{n}");
            }
            if is_x86_feature_detected!("avx512f") {
                v.fill(0.0);
                unsafe { x86::gemm_avx512(&a, m, &b, &mut v) };
                assert_eq!(v, s, "AVX-512 path, {m}×{k}×{n}");
            }
        }
        for i in 0..m {
            let mut one = vec![0f32; n];
            gemm(&a[i * k..(i + 1) * k], 1, &b, &mut one);
            assert_eq!(&one[..], &c[i * n..(i + 1) * n]);
            let mut want = bias[..].to_vec();
            for (j, wj) in want.iter_mut().enumerate() {
                for kk in 0..k {
                    *wj = a[i * k + kk].mul_add(w[j * k + kk], *wj);
                }
            }
            assert_eq!(want, one);
        }
    }
}
