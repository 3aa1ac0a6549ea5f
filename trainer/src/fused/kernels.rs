//! Elementwise kernels of the fused learner: a vectorisable `exp` (and the sigmoid and tanh
//! built on it), the GRU gate math forward and backward, and the short dot products and
//! `axpy`s of the attention.
//!
//! Each kernel is plain Rust written so that LLVM vectorises it, compiled twice: once for the
//! build's baseline target and once with AVX2 enabled, chosen at run time
//! (`is_x86_feature_detected!`). The two builds run the same IEEE operations in the same order
//! (no `mul_add`, so no FMA contraction), so they give bit-identical results: a run does not
//! depend on which machine it ran on.
//!
//! # `exp`
//! Cephes' `expf`: `x = n ln 2 + r` with `n = round(x / ln 2)` and `ln 2` split in two
//! (Cody-Waite), `e^r` by a degree-7 polynomial on `|r| <= ln 2 / 2`, and `2^n` built in the
//! exponent bits. Inputs are clamped to `[-87.3, 88.3]` (where `2^n` is a normal float: the result
//! saturates at `~1.2e-38` and `~2.1e38` instead of reaching 0 and infinity, which sigmoid and tanh below
//! absorb exactly). Measured against `f64::exp` over the whole range (test below): relative
//! error at most 2.4e-7 (about 2 ulp). A NaN input gives the clamp's bound (never reached in
//! training: the gate pre-activations are finite sums of finite values).

#![allow(clippy::too_many_arguments)]

const LOG2E: f32 = std::f32::consts::LOG2_E;
/// `1.5 * 2^23`: adding it rounds a float of magnitude below `2^22` to an integer.
const MAGIC: f32 = 12_582_912.0;
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
const EXP_LO: f32 = -87.3;
/// `n = round(x / ln 2) <= 127` keeps `2^n` finite.
const EXP_HI: f32 = 88.3;

/// `e^x` (see the module docs for the method and its error).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    // Not `clamp`: a NaN maps to a bound instead of staying NaN (see the module docs).
    #[allow(clippy::manual_clamp)]
    let x = x.max(EXP_LO).min(EXP_HI);
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let er = (p * (r * r) + r) + 1.0;
    // n is an integer in [-126, 128]: t's low mantissa bits hold it.
    let ni = (t.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
    let scale = f32::from_bits(((ni + 127) << 23) as u32);
    er * scale
}

/// `1 / (1 + e^-x)`.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh(x) = 1 - 2 / (e^{2x} + 1)` (absolute error within a few ulps of 1; exact limits).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * x) + 1.0)
}

/// Runs `$body` (a block using only its arguments) through an AVX2 build when the CPU has it,
/// else through the baseline build. `$name` names the generated pair of functions.
macro_rules! dispatch {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $body:block) => {
        $(#[$m])*
        $vis fn $name($($arg: $ty),*) {
            #[inline(always)]
            fn body($($arg: $ty),*) $body
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) {
                    body($($arg),*)
                }
                if std::arch::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2 (checked just above).
                    unsafe { avx2($($arg),*) };
                    return;
                }
            }
            body($($arg),*)
        }
    };
}

dispatch! {
    /// `y = tanh(y)` in place.
    pub fn tanh_inplace(y: &mut [f32]) {
        for v in y.iter_mut() {
            *v = tanh(*v);
        }
    }
}

dispatch! {
    /// The GRU cell's gate math over `rows` rows of width `h` (PyTorch's `GRUCell`):
    /// `r = s(gi_r + gh_r)`, `z = s(gi_z + gh_z)`, `n = tanh(gi_n + r gh_n)`,
    /// `h' = (1 - z) n + z h`, with `gh = ghw + b_hh` (`ghw`: `W_hh h` without its bias).
    /// `gi` / `ghw` rows are `3h` wide at row strides `ld_gi` / `ld_gh`; `h_prev`, `h_out` and
    /// the kept gates (`r`, `z`, `n`, `ghn = gh_n`) are dense `[rows, h]`.
    pub fn gru_forward(
        rows: usize,
        h: usize,
        gi: &[f32],
        ld_gi: usize,
        ghw: &[f32],
        ld_gh: usize,
        b_hh: &[f32],
        h_prev: &[f32],
        h_out: &mut [f32],
        r: &mut [f32],
        z: &mut [f32],
        n: &mut [f32],
        ghn: &mut [f32],
    ) {
        let (br, bz, bn) = (&b_hh[..h], &b_hh[h..2 * h], &b_hh[2 * h..3 * h]);
        for row in 0..rows {
            let gi = &gi[row * ld_gi..row * ld_gi + 3 * h];
            let gh = &ghw[row * ld_gh..row * ld_gh + 3 * h];
            let (gir, giz, gin) = (&gi[..h], &gi[h..2 * h], &gi[2 * h..]);
            let (ghr, ghz, ghnw) = (&gh[..h], &gh[h..2 * h], &gh[2 * h..]);
            let o = row * h..(row + 1) * h;
            let hp = &h_prev[o.clone()];
            let ho = &mut h_out[o.clone()];
            let rr = &mut r[o.clone()];
            let zz = &mut z[o.clone()];
            let nn = &mut n[o.clone()];
            let gn = &mut ghn[o];
            for k in 0..h {
                let rv = sigmoid(gir[k] + (ghr[k] + br[k]));
                let zv = sigmoid(giz[k] + (ghz[k] + bz[k]));
                let g = ghnw[k] + bn[k];
                let nv = tanh(gin[k] + rv * g);
                rr[k] = rv;
                zz[k] = zv;
                nn[k] = nv;
                gn[k] = g;
                ho[k] = (1.0 - zv) * nv + zv * hp[k];
            }
        }
    }
}

dispatch! {
    /// The GRU cell's elementwise backward over `rows` rows: from `dh` (gradient of `h'`,
    /// dense `[rows, h]`) writes the pre-activation gradients `dgi` (of `W_ih x + b_ih`) and
    /// `dgh` (of `W_hh h + b_hh`), rows `3h` wide at strides `ld_dgi` / `ld_dgh`, and the direct
    /// part of `d h_prev`, `dh z` (dense). The caller adds `dgh W_hh` to `dh_prev`.
    pub fn gru_backward(
        rows: usize,
        h: usize,
        dh: &[f32],
        h_prev: &[f32],
        r: &[f32],
        z: &[f32],
        n: &[f32],
        ghn: &[f32],
        dgi: &mut [f32],
        ld_dgi: usize,
        dgh: &mut [f32],
        ld_dgh: usize,
        dh_prev: &mut [f32],
    ) {
        for row in 0..rows {
            let o = row * h..(row + 1) * h;
            let (d, hp, rr, zz, nn, gn) = (
                &dh[o.clone()],
                &h_prev[o.clone()],
                &r[o.clone()],
                &z[o.clone()],
                &n[o.clone()],
                &ghn[o.clone()],
            );
            let dp = &mut dh_prev[o];
            let gi = &mut dgi[row * ld_dgi..row * ld_dgi + 3 * h];
            let (gir, rest) = gi.split_at_mut(h);
            let (giz, gin) = rest.split_at_mut(h);
            let gh = &mut dgh[row * ld_dgh..row * ld_dgh + 3 * h];
            let (ghr, rest) = gh.split_at_mut(h);
            let (ghz, ghnn) = rest.split_at_mut(h);
            for k in 0..h {
                let (rv, zv, nv, dv) = (rr[k], zz[k], nn[k], d[k]);
                let dn = dv * (1.0 - zv);
                let dz = dv * (hp[k] - nv);
                dp[k] = dv * zv;
                let dn_pre = dn * (1.0 - nv * nv);
                let dr_pre = dn_pre * gn[k] * rv * (1.0 - rv);
                let dz_pre = dz * zv * (1.0 - zv);
                gir[k] = dr_pre;
                giz[k] = dz_pre;
                gin[k] = dn_pre;
                ghr[k] = dr_pre;
                ghz[k] = dz_pre;
                ghnn[k] = dn_pre * rv;
            }
        }
    }
}

/// `a . b` over equal-length slices, in 8 interleaved partial sums (vectorisable).
#[inline(always)]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f32; 8];
    let mut ca = a.chunks_exact(8);
    let mut cb = b.chunks_exact(8);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut tail = 0f32;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// `y += alpha x`.
#[inline(always)]
pub fn axpy(y: &mut [f32], alpha: f32, x: &[f32]) {
    for (v, &u) in y.iter_mut().zip(x) {
        *v += alpha * u;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every 997th float bit pattern in [-87.3, 88.3] (~2.2M points): the relative error of
    /// `exp` against `f64::exp`.
    #[test]
    fn exp_is_within_2_5e_7_relative_over_its_range() {
        let mut worst = 0f64;
        let mut check = |x: f32| {
            let want = (x as f64).exp();
            let got = exp(x) as f64;
            worst = worst.max(((got - want) / want).abs());
        };
        for sign in [0u32, 0x8000_0000] {
            let top = if sign == 0 { EXP_HI } else { -EXP_LO };
            let mut bits = 0u32;
            while f32::from_bits(bits) <= top {
                check(f32::from_bits(bits | sign));
                bits += 997;
            }
        }
        assert!(worst < 2.5e-7, "worst relative error {worst:e}");
    }

    #[test]
    fn sigmoid_and_tanh_are_close_to_f64_and_saturate_exactly() {
        let mut worst = (0f64, 0f64);
        for i in -200_000..=200_000 {
            let x = i as f32 * 1e-4;
            let s = 1.0 / (1.0 + (-(x as f64)).exp());
            worst.0 = worst.0.max((sigmoid(x) as f64 - s).abs());
            worst.1 = worst.1.max((tanh(x) as f64 - (x as f64).tanh()).abs());
        }
        assert!(worst.0 < 1.2e-7 && worst.1 < 2.5e-7, "{worst:?}");
        for big in [30.0f32, 100.0, 1e30, f32::INFINITY] {
            assert_eq!(tanh(big), 1.0);
            assert_eq!(tanh(-big), -1.0);
            assert_eq!(sigmoid(big), 1.0);
        }
        for big in [100.0f32, 1e30, f32::INFINITY] {
            assert!(sigmoid(-big) < 1e-37);
        }
        assert_eq!(exp(0.0), 1.0);
    }

    #[test]
    fn the_avx2_and_baseline_builds_agree_bit_for_bit() {
        let (rows, h) = (3, 13);
        let seq = |n: usize, s: f32| -> Vec<f32> {
            (0..n)
                .map(|k| ((k as f32 * 0.73 + s).sin()) * 3.0)
                .collect()
        };
        let gi = seq(rows * 3 * h, 0.1);
        let gh = seq(rows * 3 * h, 0.5);
        let b = seq(3 * h, 0.9);
        let hp = seq(rows * h, 1.3);
        let run = |f: &dyn Fn(&mut [Vec<f32>; 5])| {
            let mut o: [Vec<f32>; 5] = std::array::from_fn(|_| vec![0f32; rows * h]);
            f(&mut o);
            o
        };
        let fast = run(&|o| {
            let [ho, r, z, n, g] = o;
            gru_forward(rows, h, &gi, 3 * h, &gh, 3 * h, &b, &hp, ho, r, z, n, g);
        });
        // The scalar reference: the same formulas, one element at a time.
        for row in 0..rows {
            for k in 0..h {
                let (i3, o) = (row * 3 * h, row * h + k);
                let r = sigmoid(gi[i3 + k] + (gh[i3 + k] + b[k]));
                let z = sigmoid(gi[i3 + h + k] + (gh[i3 + h + k] + b[h + k]));
                let g = gh[i3 + 2 * h + k] + b[2 * h + k];
                let n = tanh(gi[i3 + 2 * h + k] + r * g);
                assert_eq!(fast[1][o].to_bits(), r.to_bits());
                assert_eq!(fast[2][o].to_bits(), z.to_bits());
                assert_eq!(fast[3][o].to_bits(), n.to_bits());
                assert_eq!(fast[0][o].to_bits(), ((1.0 - z) * n + z * hp[o]).to_bits());
            }
        }
    }
}
