//! Element-wise functions of the native network, written with plain IEEE operations (no fused
//! multiply-add, no library calls) so that every CPU path the compiler vectorises them for gives
//! bit-identical results.

const MAGIC: f32 = 12_582_912.0; // 1.5 · 2^23: adding it rounds to an integer (ties to even)
const LOG2E: f32 = std::f32::consts::LOG2_E;
const C1: f32 = 0.693_359_4;
const C2: f32 = -2.121_944_4e-4;

/// `exp(x)` (Cephes' single-precision polynomial, about 1 ulp), clamped to the normal range.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(-87.3, 88.3);
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC;
    let ni = t.to_bits().wrapping_sub(0x4B40_0000);
    let r = x - n * C1;
    let r = r - n * C2;
    let mut y = 1.987_569_1e-4_f32;
    y = y * r + 1.398_199_9e-3;
    y = y * r + 8.333_452e-3;
    y = y * r + 4.166_579_6e-2;
    y = y * r + 0.166_666_65;
    y = y * r + 0.5;
    y = y * (r * r) + r + 1.0;
    y * f32::from_bits(ni.wrapping_add(127) << 23)
}

#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

#[inline(always)]
pub fn leaky(x: f32) -> f32 {
    if x < 0.0 {
        0.2 * x
    } else {
        x
    }
}

/// PyTorch's GRU cell from the input and hidden projections (gate blocks `[r | z | n]`):
/// `out = n + z · (h − n)`, where `gi = gi_base + gi_extra`.
#[inline(always)]
fn gru_impl(gi_base: &[f32], gi_extra: &[f32], gh: &[f32], h: &[f32], out: &mut [f32]) {
    let hd = h.len();
    let (gb_r, rest) = gi_base.split_at(hd);
    let (gb_z, gb_n) = rest.split_at(hd);
    let (ge_r, rest) = gi_extra.split_at(hd);
    let (ge_z, ge_n) = rest.split_at(hd);
    let (gh_r, rest) = gh.split_at(hd);
    let (gh_z, gh_n) = rest.split_at(hd);
    let out = &mut out[..hd];
    for j in 0..hd {
        let r = sigmoid((gb_r[j] + ge_r[j]) + gh_r[j]);
        let z = sigmoid((gb_z[j] + ge_z[j]) + gh_z[j]);
        let n = tanh((gb_n[j] + ge_n[j]) + r * gh_n[j]);
        out[j] = n + z * (h[j] - n);
    }
}

#[inline(always)]
fn leaky_impl(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = leaky(*v);
    }
}

#[inline(always)]
fn exp_impl(x: &mut [f32]) {
    for v in x.iter_mut() {
        *v = exp(*v);
    }
}

/// Layer 1 at the nine positions of a 5×5 input patch (`cells`: 6 channel bits per cell), written
/// as the level-2 input row `[(kh, kw)][c_out]` after LeakyReLU. The input is binary, so each
/// pre-activation is the bias plus the weights `w1[(kh, kw, c_in)][c_out]` of the set inputs,
/// added in product order: bit for bit the matrix product with 0/1 inputs.
#[inline(always)]
fn layer1_impl(cells: &[u8; 25], w1: &[f32], b1: &[f32], row: &mut [f32]) {
    let c1 = b1.len();
    let mut l1 = [0f32; 256];
    let l1 = &mut l1[..c1];
    for kh in 0..3 {
        for kw in 0..3 {
            l1.copy_from_slice(b1);
            for a in 0..3 {
                for b in 0..3 {
                    let v = cells[(kh + a) * 5 + kw + b];
                    if v == 0 {
                        continue;
                    }
                    for ch in 0..6 {
                        if v & (1 << ch) != 0 {
                            let w = &w1[((a * 3 + b) * 6 + ch) * c1..][..c1];
                            for (x, &y) in l1.iter_mut().zip(w) {
                                *x += y;
                            }
                        }
                    }
                }
            }
            let o = (kh * 3 + kw) * c1;
            for (x, &y) in row[o..o + c1].iter_mut().zip(l1.iter()) {
                *x = leaky(y);
            }
        }
    }
}

/// See `layer1_impl`; at most 256 output channels.
pub fn layer1_patch(cells: &[u8; 25], w1: &[f32], b1: &[f32], row: &mut [f32]) {
    assert!(b1.len() <= 256 && row.len() >= 9 * b1.len() && w1.len() >= 54 * b1.len());
    match level() {
        #[cfg(target_arch = "x86_64")]
        2 => unsafe { simd::layer1_512(cells, w1, b1, row) },
        #[cfg(target_arch = "x86_64")]
        1 => unsafe { simd::layer1_256(cells, w1, b1, row) },
        _ => layer1_impl(cells, w1, b1, row),
    }
}

#[cfg(target_arch = "x86_64")]
mod simd {
    #[target_feature(enable = "avx512f")]
    pub unsafe fn layer1_512(c: &[u8; 25], w: &[f32], b: &[f32], row: &mut [f32]) {
        super::layer1_impl(c, w, b, row)
    }
    #[target_feature(enable = "avx2")]
    pub unsafe fn layer1_256(c: &[u8; 25], w: &[f32], b: &[f32], row: &mut [f32]) {
        super::layer1_impl(c, w, b, row)
    }
    #[target_feature(enable = "avx512f")]
    pub unsafe fn gru512(a: &[f32], e: &[f32], gh: &[f32], h: &[f32], out: &mut [f32]) {
        super::gru_impl(a, e, gh, h, out)
    }
    #[target_feature(enable = "avx2")]
    pub unsafe fn gru256(a: &[f32], e: &[f32], gh: &[f32], h: &[f32], out: &mut [f32]) {
        super::gru_impl(a, e, gh, h, out)
    }
    #[target_feature(enable = "avx512f")]
    pub unsafe fn leaky512(x: &mut [f32]) {
        super::leaky_impl(x)
    }
    #[target_feature(enable = "avx2")]
    pub unsafe fn leaky256(x: &mut [f32]) {
        super::leaky_impl(x)
    }
}

fn level() -> u8 {
    use std::sync::OnceLock;
    static L: OnceLock<u8> = OnceLock::new();
    *L.get_or_init(|| {
        #[cfg(target_arch = "x86_64")]
        {
            if std::env::var_os("EPH_NATIVE_SCALAR").is_some() {
                return 0;
            }
            if is_x86_feature_detected!("avx512f") {
                return 2;
            }
            if is_x86_feature_detected!("avx2") {
                return 1;
            }
        }
        0
    })
}

/// GRU cell (see `gru_impl`); `gi_extra` is added to `gi_base` first (the last-action column).
pub fn gru(gi_base: &[f32], gi_extra: &[f32], gh: &[f32], h: &[f32], out: &mut [f32]) {
    let hd = h.len();
    assert!(gi_base.len() >= 3 * hd && gi_extra.len() >= 3 * hd && gh.len() >= 3 * hd);
    match level() {
        #[cfg(target_arch = "x86_64")]
        2 => unsafe { simd::gru512(gi_base, gi_extra, gh, h, out) },
        #[cfg(target_arch = "x86_64")]
        1 => unsafe { simd::gru256(gi_base, gi_extra, gh, h, out) },
        _ => gru_impl(gi_base, gi_extra, gh, h, out),
    }
}

/// In-place LeakyReLU(0.2).
pub fn leaky_slice(x: &mut [f32]) {
    match level() {
        #[cfg(target_arch = "x86_64")]
        2 => unsafe { simd::leaky512(x) },
        #[cfg(target_arch = "x86_64")]
        1 => unsafe { simd::leaky256(x) },
        _ => leaky_impl(x),
    }
}

/// In-place exp.
pub fn exp_slice(x: &mut [f32]) {
    exp_impl(x)
}

/// LayerNormalization over one row (epsilon 1e-5, affine).
pub fn layer_norm(x: &[f32], w: &[f32], b: &[f32], out: &mut [f32]) {
    let n = x.len() as f32;
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inv = 1.0 / (var + 1e-5).sqrt();
    for j in 0..x.len() {
        out[j] = (x[j] - mean) * inv * w[j] + b[j];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_accurate() {
        let mut worst = 0f64;
        let mut x = -87.0f32;
        while x < 88.0 {
            let got = exp(x) as f64;
            let want = (x as f64).exp();
            worst = worst.max(((got - want) / want).abs());
            x += 0.0137;
        }
        assert!(worst < 3e-7, "relative error {worst}");
        assert!((tanh(0.5) - 0.5f32.tanh()).abs() < 2e-7);
        assert!((sigmoid(-3.0) - 1.0 / (1.0 + 3f32.exp())).abs() < 2e-7);
        assert_eq!(tanh(100.0), 1.0);
        assert_eq!(tanh(-100.0), -1.0);
    }

    #[test]
    fn vector_paths_match_scalar() {
        let hd = 37;
        let v = |s: usize| -> Vec<f32> {
            (0..3 * hd)
                .map(|i| ((i * s % 101) as f32 - 50.0) * 0.11)
                .collect()
        };
        let (a, e, g) = (v(7), v(13), v(17));
        let h: Vec<f32> = (0..hd).map(|i| (i as f32 - 18.0) * 0.05).collect();
        let mut o1 = vec![0f32; hd];
        let mut o2 = vec![0f32; hd];
        gru(&a, &e, &g, &h, &mut o1);
        gru_impl(&a, &e, &g, &h, &mut o2);
        assert_eq!(o1, o2);
    }
}
