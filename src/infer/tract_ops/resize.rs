//! Linear interpolation of one plane: each input row interpolated across its columns once,
//! then the rows blended. Across the columns, on AVX2, eight outputs at a time pick their two
//! source values from eight consecutive inputs by lane permutes ([`ColumnTaps`]); elsewhere,
//! and for widths where the picks do not fit in eight inputs, one output at a time. Both
//! compute `p + f * (q - p)` in the same order, so their results are the same bits.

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

/// Eight consecutive outputs of a row, from `first`: lane `l` is
/// `x[base + a[l]] + f[l] * (x[base + b[l]] - x[base + a[l]])`, with `a` and `b` below 8.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Block {
    first: usize,
    base: usize,
    a: [i32; 8],
    b: [i32; 8],
    f: [f32; 8],
}

/// The column taps of a resize across rows `w` wide to `wo`, with their eight-output blocks
/// where every block's picks fit in eight consecutive inputs (the last block overlaps the one
/// before when `wo` is not a multiple of eight).
#[derive(Debug, Clone)]
pub struct ColumnTaps {
    taps: Vec<(usize, usize, f32)>,
    /// Empty where the blocks do not apply (`w` or `wo` below 8, or a block's picks span
    /// more than eight inputs, as they do for downscaling).
    blocks: Vec<Block>,
    w: usize,
}

impl ColumnTaps {
    pub fn new(taps: Vec<(usize, usize, f32)>, w: usize) -> Self {
        let wo = taps.len();
        let block = |first: usize| {
            let t = &taps[first..first + 8];
            let base = t[0].0.min(w - 8);
            let mut b = Block {
                first,
                base,
                a: [0; 8],
                b: [0; 8],
                f: [0.0; 8],
            };
            for (l, &(i0, i1, f)) in t.iter().enumerate() {
                let (a, c) = (i0.checked_sub(base)?, i1.checked_sub(base)?);
                if a >= 8 || c >= 8 {
                    return None;
                }
                (b.a[l], b.b[l], b.f[l]) = (a as i32, c as i32, f);
            }
            Some(b)
        };
        let blocks = if w >= 8 && wo >= 8 && super::tiles::available() {
            let mut firsts: Vec<usize> = (0..wo / 8).map(|i| 8 * i).collect();
            if !wo.is_multiple_of(8) {
                firsts.push(wo - 8);
            }
            firsts.into_iter().map(block).collect::<Option<Vec<_>>>()
        } else {
            None
        };
        Self {
            taps,
            blocks: blocks.unwrap_or_default(),
            w,
        }
    }

    /// Whether rows go through the eight-output blocks.
    pub fn by_blocks(&self) -> bool {
        !self.blocks.is_empty()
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
        if self.by_blocks() {
            // SAFETY: blocks exist only where the CPU has AVX2 (`tiles::available`); each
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
    pub unsafe fn rows(blocks: &[Block], w: usize, wo: usize, x: &[f32], rows: &mut [f32]) {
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
                if !super::super::tiles::available() {
                    eprintln!("no AVX2 here: the blocks are not tested");
                    return;
                }
                assert_eq!(xt.by_blocks(), blocked, "{coord:?} {w} -> {wo}");
                let h = 3;
                let x: Vec<f32> = (0..h * w).map(|_| rnd()).collect();
                let mut got = vec![f32::NAN; h * wo];
                xt.rows(&x, &mut got);
                let one_by_one = ColumnTaps {
                    blocks: Vec::new(),
                    ..xt.clone()
                };
                let mut want = vec![f32::NAN; h * wo];
                one_by_one.rows(&x, &mut want);
                let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&got), bits(&want), "{coord:?} {w} -> {wo}");
            }
        }
    }
}
