//! Linear interpolation of one plane: each input row interpolated across its columns once,
//! then the rows blended. Across the columns, on AVX2, eight outputs at a time pick their two
//! source values from eight consecutive inputs by lane permutes ([`ColumnTaps`]); on
//! AVX-512, sixteen from sixteen; elsewhere, and for widths where the picks do not fit, one
//! output at a time. All compute `p + f * (q - p)` in the same order, so their results are
//! the same bits.

use tract_onnx::tract_core::ops::nn::resize::CoordTransformer;

/// For each output index: the two source indices and the weight of the second.
pub fn linear_taps(
    coord: &CoordTransformer,
    len_in: usize,
    len_out: usize,
) -> Vec<(usize, usize, f32)> {
    let scale = len_out as f32 / len_in as f32;
    (0..len_out)
        .map(|o| {
            let r = coord
                .transform(o, scale, len_in, len_out)
                .clamp(0.0, (len_in - 1) as f32);
            let i0 = (r.floor() as usize).min(len_in - 1);
            let i1 = (i0 + 1).min(len_in - 1);
            (i0, i1, r - i0 as f32)
        })
        .collect()
}

/// `N` consecutive outputs of a row, from `first`: lane `l` is
/// `x[base + a[l]] + f[l] * (x[base + b[l]] - x[base + a[l]])`, with `a` and `b` below `N`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Block<const N: usize> {
    first: usize,
    base: usize,
    a: [i32; N],
    b: [i32; N],
    f: [f32; N],
}

/// The `N`-output blocks of a row `w` wide resized by `taps`, where every block's picks fit
/// in `N` consecutive inputs (the last block overlaps the one before when the output width
/// is not a multiple of `N`); `None` where they do not, or a width is below `N`.
fn blocks<const N: usize>(taps: &[(usize, usize, f32)], w: usize) -> Option<Vec<Block<N>>> {
    let wo = taps.len();
    if w < N || wo < N {
        return None;
    }
    let block = |first: usize| {
        let t = &taps[first..first + N];
        let base = t[0].0.min(w - N);
        let mut b = Block {
            first,
            base,
            a: [0; N],
            b: [0; N],
            f: [0.0; N],
        };
        for (l, &(i0, i1, f)) in t.iter().enumerate() {
            let (a, c) = (i0.checked_sub(base)?, i1.checked_sub(base)?);
            if a >= N || c >= N {
                return None;
            }
            (b.a[l], b.b[l], b.f[l]) = (a as i32, c as i32, f);
        }
        Some(b)
    };
    let mut firsts: Vec<usize> = (0..wo / N).map(|i| N * i).collect();
    if !wo.is_multiple_of(N) {
        firsts.push(wo - N);
    }
    firsts.into_iter().map(block).collect()
}

/// The column taps of a resize across rows `w` wide to `wo`, with their blocks of sixteen
/// outputs (AVX-512) or eight (AVX2) where the CPU has them and the picks fit.
#[derive(Debug, Clone)]
pub struct ColumnTaps {
    taps: Vec<(usize, usize, f32)>,
    /// Empty where the blocks do not apply (`w` or `wo` below 8, or a block's picks span
    /// more than eight inputs, as they do for downscaling), or the sixteen-output ones do.
    blocks: Vec<Block<8>>,
    /// Empty without AVX-512, or where the blocks do not apply.
    wide: Vec<Block<16>>,
    w: usize,
}

impl ColumnTaps {
    pub fn new(taps: Vec<(usize, usize, f32)>, w: usize) -> Self {
        let wide = match crate::cpu::avx512() {
            true => blocks::<16>(&taps, w),
            false => None,
        };
        let blocks = match wide.is_none() && crate::cpu::avx2_fma() {
            true => blocks::<8>(&taps, w),
            false => None,
        };
        Self {
            blocks: blocks.unwrap_or_default(),
            wide: wide.unwrap_or_default(),
            taps,
            w,
        }
    }

    /// Whether rows go through blocks of outputs (of either width).
    #[cfg(test)]
    fn by_blocks(&self) -> bool {
        !self.blocks.is_empty() || !self.wide.is_empty()
    }

    /// Every row of `x` (rows `w` wide) interpolated into the rows of `rows`.
    fn rows(&self, x: &[f32], rows: &mut [f32]) {
        let wo = self.taps.len();
        assert!(
            x.len().is_multiple_of(self.w) && rows.len() == x.len() / self.w * wo,
            "resize: {} input values for rows of {}, {} for rows of {wo}",
            x.len(),
            self.w,
            rows.len()
        );
        #[cfg(target_arch = "x86_64")]
        if !self.wide.is_empty() {
            // SAFETY: sixteen-output blocks exist only where the CPU has AVX-512F
            // (`cpu::avx512`); each reads inputs `base .. base + 16 <= w` and
            // writes outputs `first .. first + 16 <= wo` of one row (both checked when the
            // blocks were made, the row sizes above).
            unsafe { avx512::rows(&self.wide, self.w, wo, x, rows) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if !self.blocks.is_empty() {
            // SAFETY: blocks exist only where the CPU has AVX2 (`cpu::avx2_fma`); each
            // reads inputs `base .. base + 8 <= w` and writes outputs `first .. first + 8 <=
            // wo` of one row (both checked when the blocks were made, the row sizes above).
            unsafe { avx2::rows(&self.blocks, self.w, wo, x, rows) };
            return;
        }
        for (src, dst) in x.chunks_exact(self.w).zip(rows.chunks_exact_mut(wo)) {
            for (d, &(a, b, f)) in dst.iter_mut().zip(&self.taps) {
                *d = src[a] + f * (src[b] - src[a]);
            }
        }
    }
}

/// Interpolate one plane `x` into `o` (`ys.len()` rows of `xs`' output width), through
/// `rows` (scratch of the input's rows times the output width).
pub fn resize_plane(
    xs: &ColumnTaps,
    ys: &[(usize, usize, f32)],
    rows: &mut [f32],
    x: &[f32],
    o: &mut [f32],
) {
    xs.rows(x, rows);
    blend_rows(ys, xs.taps.len(), rows, o);
}

/// The rows of `o` (`wo` wide), each blended from two rows of `rows`.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn blend_rows(ys: &[(usize, usize, f32)], wo: usize, rows: &[f32], o: &mut [f32]) {
    for (dst, &(a, b, f)) in o.chunks_exact_mut(wo).zip(ys) {
        let (p, q) = (&rows[a * wo..(a + 1) * wo], &rows[b * wo..(b + 1) * wo]);
        for ((d, p), q) in dst.iter_mut().zip(p).zip(q) {
            *d = p + f * (q - p);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Block;
    use std::arch::x86_64::*;

    /// Every row through every block, block by block (its picks and weights stay in
    /// registers down the rows). Loads and stores are the masked forms, as in `tiles`.
    ///
    /// # Safety
    /// AVX2; `x` holds whole rows of `w` values and `rows` as many rows of `wo`; every
    /// block's `base + 8 <= w` and `first + 8 <= wo`.
    #[target_feature(enable = "avx2")]
    pub unsafe fn rows(blocks: &[Block<8>], w: usize, wo: usize, x: &[f32], rows: &mut [f32]) {
        let all = _mm256_set1_epi32(-1);
        let n = x.len() / w;
        for b in blocks {
            // SAFETY (all loads and stores): the caller's bounds above.
            unsafe {
                let ia = _mm256_maskload_epi32(b.a.as_ptr(), all);
                let ib = _mm256_maskload_epi32(b.b.as_ptr(), all);
                let f = _mm256_maskload_ps(b.f.as_ptr(), all);
                for r in 0..n {
                    let s = _mm256_maskload_ps(x.as_ptr().add(r * w + b.base), all);
                    let p = _mm256_permutevar8x32_ps(s, ia);
                    let q = _mm256_permutevar8x32_ps(s, ib);
                    let d = _mm256_add_ps(p, _mm256_mul_ps(f, _mm256_sub_ps(q, p)));
                    _mm256_maskstore_ps(rows.as_mut_ptr().add(r * wo + b.first), all, d);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::Block;
    use std::arch::x86_64::*;

    /// As `avx2::rows`, sixteen outputs at a time.
    ///
    /// # Safety
    /// AVX-512F; `x` holds whole rows of `w` values and `rows` as many rows of `wo`; every
    /// block's `base + 16 <= w` and `first + 16 <= wo`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn rows(blocks: &[Block<16>], w: usize, wo: usize, x: &[f32], rows: &mut [f32]) {
        let n = x.len() / w;
        for b in blocks {
            // SAFETY (all loads and stores): the caller's bounds above.
            unsafe {
                let ia = _mm512_maskz_loadu_epi32(0xffff, b.a.as_ptr());
                let ib = _mm512_maskz_loadu_epi32(0xffff, b.b.as_ptr());
                let f = _mm512_maskz_loadu_ps(0xffff, b.f.as_ptr());
                for r in 0..n {
                    let s = _mm512_maskz_loadu_ps(0xffff, x.as_ptr().add(r * w + b.base));
                    let p = _mm512_permutexvar_ps(ia, s);
                    let q = _mm512_permutexvar_ps(ib, s);
                    let d = _mm512_add_ps(p, _mm512_mul_ps(f, _mm512_sub_ps(q, p)));
                    _mm512_mask_storeu_ps(rows.as_mut_ptr().add(r * wo + b.first), 0xffff, d);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blocks give the same bits as one output at a time, for the network's upscales and
    /// for widths whose last block overlaps; downscaling has no blocks.
    #[test]
    fn blocks_match_the_one_at_a_time_rows() {
        let mut rnd = super::super::tests::noise(7);
        for coord in [CoordTransformer::AlignCorners, CoordTransformer::HalfPixel] {
            for (w, wo, blocked) in [
                (8, 16, true),
                (16, 32, true),
                (32, 64, true),
                (64, 256, true),
                (9, 27, true),
                (13, 26, true),
                (40, 17, false),
                (5, 20, false),
            ] {
                let xt = ColumnTaps::new(linear_taps(&coord, w, wo), w);
                if !crate::cpu::avx2_fma() {
                    eprintln!("no AVX2 here: the blocks are not tested");
                    return;
                }
                assert_eq!(xt.by_blocks(), blocked, "{coord:?} {w} -> {wo}");
                let h = 3;
                let x: Vec<f32> = (0..h * w).map(|_| rnd()).collect();
                let one_by_one = ColumnTaps {
                    blocks: Vec::new(),
                    wide: Vec::new(),
                    ..xt.clone()
                };
                let mut want = vec![f32::NAN; h * wo];
                one_by_one.rows(&x, &mut want);
                let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                // Both block widths where the CPU has them: the eight-output blocks with the
                // sixteen-output ones set aside.
                let eight = ColumnTaps {
                    blocks: blocks::<8>(&xt.taps, w).unwrap_or_default(),
                    wide: Vec::new(),
                    ..xt.clone()
                };
                for (what, taps) in [("as made", &xt), ("eight-output blocks", &eight)] {
                    let mut got = vec![f32::NAN; h * wo];
                    taps.rows(&x, &mut got);
                    assert_eq!(bits(&got), bits(&want), "{coord:?} {w} -> {wo}, {what}");
                }
                if crate::cpu::avx512() {
                    let sixteen = w >= 16 && wo >= 16;
                    assert_eq!(
                        !xt.wide.is_empty(),
                        sixteen && blocked,
                        "{coord:?} {w} -> {wo}"
                    );
                }
            }
        }
    }
}
