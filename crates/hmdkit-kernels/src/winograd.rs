//! Winograd's minimal filtering for [`super::Conv3x3`], F(m x m, 3x3) with m = 2 or 4:
//! each (m + 2) x (m + 2) block of the zero-bordered input (every m x m block of output
//! pixels) is transformed into (m + 2)^2 values, the (m + 2)^2 transformed weight matrices
//! multiply them ((m + 2)^2 products of `[O, I]` by `[I, blocks]` on the tile kernel: 2.25
//! times fewer multiply-adds than the direct sum for m = 2, 4 times for m = 4), and each
//! product block is transformed back into m x m output pixels with the bias and PReLU.
//!
//! The transforms (Lavin and Gray, "Fast Algorithms for Convolutional Neural Networks",
//! 2016): input `B^T d B`, weights `G g G^T`, output `A^T y A`, the transforms of inputs
//! and outputs written out as sums (`G` is in [`WinogradTile`]). F(2x2):
//! `B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1]`, `A^T = [1 1 1 0; 0 1 -1 -1]`.
//! F(4x4), points 0, +-1, +-2 and infinity:
//! `B^T = [4 0 -5 0 1 0; 0 -4 -4 1 1 0; 0 4 -4 -1 1 0; 0 -2 -1 2 1 0; 0 2 -1 -2 1 0;
//! 0 4 0 -5 0 1]`, `A^T = [1 1 1 1 1 0; 0 1 -1 2 -2 0; 0 1 1 4 4 0; 0 1 -1 8 -8 1]`.

use super::tiles::{TILE_P, TiledWeights};

/// One of Winograd's F(m x m, 3x3): its block size and weight transform.
#[derive(Debug)]
pub struct WinogradTile {
    /// Output pixels per block side.
    pub m: usize,
    /// `G`, (m + 2) x 3, row-major.
    g: &'static [f64],
}

impl WinogradTile {
    /// F(2x2, 3x3).
    pub const F2: Self = Self {
        m: 2,
        g: &[
            1.0, 0.0, 0.0, //
            0.5, 0.5, 0.5, //
            0.5, -0.5, 0.5, //
            0.0, 0.0, 1.0,
        ],
    };

    /// F(4x4, 3x3).
    pub const F4: Self = Self {
        m: 4,
        g: &[
            1.0 / 4.0,
            0.0,
            0.0, //
            -1.0 / 6.0,
            -1.0 / 6.0,
            -1.0 / 6.0, //
            -1.0 / 6.0,
            1.0 / 6.0,
            -1.0 / 6.0, //
            1.0 / 24.0,
            1.0 / 12.0,
            1.0 / 6.0, //
            1.0 / 24.0,
            -1.0 / 12.0,
            1.0 / 6.0, //
            0.0,
            0.0,
            1.0,
        ],
    };

    /// Input values per block side, m + 2.
    pub const fn n(&self) -> usize {
        self.m + 2
    }

    /// Transformed values per block, (m + 2)^2.
    pub const fn values(&self) -> usize {
        self.n() * self.n()
    }
}

/// The (m + 2)^2 transformed weight matrices `[O, I]`, one per value of a transformed block.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct WinogradWeights {
    /// Output pixels per block side (2 or 4).
    pub m: usize,
    pub planes: Vec<TiledWeights>,
}

impl WinogradWeights {
    /// From OIHW 3x3 weights of `o` outputs and `i` inputs (transformed in f64).
    pub fn new(tile: &WinogradTile, k: &[f32], o: usize, i: usize) -> Self {
        assert_eq!(k.len(), o * i * 9, "3x3 weights of [{o}, {i}]");
        let (n, g) = (tile.n(), tile.g);
        let mut u = vec![vec![0.0f32; o * i]; n * n];
        for (oi, w) in k.chunks_exact(9).enumerate() {
            // G w: n x 3, then (G w) G^T: n x n.
            let mut gw = vec![[0.0f64; 3]; n];
            for (a, row) in gw.iter_mut().enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = (0..3).map(|r| g[a * 3 + r] * w[r * 3 + c] as f64).sum();
                }
            }
            for a in 0..n {
                for b in 0..n {
                    let v: f64 = (0..3).map(|c| gw[a][c] * g[b * 3 + c]).sum();
                    u[a * n + b][oi] = v as f32;
                }
            }
        }
        Self {
            m: tile.m,
            planes: u
                .iter()
                .map(|w| TiledWeights::for_this_cpu(w, o, i))
                .collect(),
        }
    }

    /// The same weights, each plane in blocks of `block` output channels.
    pub fn reblocked(&self, block: usize) -> Self {
        Self {
            m: self.m,
            planes: self.planes.iter().map(|u| u.reblocked(block)).collect(),
        }
    }

    /// The F(m x m, 3x3) these weights are for.
    pub fn tile(&self) -> &'static WinogradTile {
        match self.m {
            2 => &WinogradTile::F2,
            _ => &WinogradTile::F4,
        }
    }
}

/// `v` below zero multiplied by `slope`, as arithmetic: the `if` form vectorises into
/// masked stores, which are slow on AMD Zen CPUs (the F(4x4) output transform spent half
/// its time in them).
#[inline(always)]
fn prelu(v: f32, slope: f32) -> f32 {
    v.max(0.0) + slope * v.min(0.0)
}

/// Scratch values [`input_transform`] needs for blocks `tw` wide.
pub fn input_scratch(tile: &WinogradTile, tw: usize) -> usize {
    match tile.m {
        2 => 16 * (tw + 1),
        _ => 6 * (4 * tw + 2) + 24 * (tw + 1),
    }
}

/// The transformed blocks of one zero-bordered input plane (`(m th + 2) x (m tw + 2)`):
/// `v[xi * th * tw + block]`, blocks row by row. `rows` is scratch of [`input_scratch`]
/// values.
pub fn input_transform(
    tile: &WinogradTile,
    padded: &[f32],
    [th, tw]: [usize; 2],
    v: &mut [f32],
    rows: &mut [f32],
) {
    assert!(rows.len() >= input_scratch(tile, tw));
    match tile.m {
        2 => input_f2(padded, [th, tw], v, rows),
        #[cfg(target_arch = "x86_64")]
        _ if tw.is_multiple_of(16) && crate::cpu::avx512() => {
            let wp = 4 * tw + 2;
            assert!(padded.len() == (4 * th + 2) * wp && v.len() == 36 * th * tw);
            // SAFETY: AVX-512F (checked), `tw` a multiple of 16, the sizes checked.
            unsafe { avx512::input_f4(padded, [th, tw], v, rows) }
        }
        #[cfg(target_arch = "x86_64")]
        _ if tw.is_multiple_of(8) && crate::cpu::avx2_fma() => {
            let wp = 4 * tw + 2;
            assert!(padded.len() == (4 * th + 2) * wp && v.len() == 36 * th * tw);
            // SAFETY: AVX2 and FMA (checked), `tw` a multiple of 8, the sizes checked.
            unsafe { avx2::input_f4(padded, [th, tw], v, rows) }
        }
        _ => input_f4(padded, [th, tw], v, rows),
    }
}

/// Scratch values [`output_transform`] needs for blocks `tw` wide.
pub fn output_scratch(tile: &WinogradTile, tw: usize) -> usize {
    match tile.m {
        2 => 12 * tw,
        _ => 40 * tw,
    }
}

/// One output plane (`m th x m tw`) from its (m + 2)^2 product planes
/// `y[xi * blocks + block]`, with `bias` added and, with `slope`, values below zero
/// multiplied by it. `rows` is scratch of [`output_scratch`] values.
#[allow(clippy::too_many_arguments)]
pub fn output_transform(
    tile: &WinogradTile,
    y: &[f32],
    [th, tw]: [usize; 2],
    bias: f32,
    slope: Option<f32>,
    out: &mut [f32],
    rows: &mut [f32],
) {
    assert!(rows.len() >= output_scratch(tile, tw));
    match tile.m {
        2 => output_f2(y, [th, tw], bias, slope, out, rows),
        #[cfg(target_arch = "x86_64")]
        _ if tw.is_multiple_of(16) && crate::cpu::avx512() => {
            assert!(y.len() == 36 * th * tw && out.len() == 16 * th * tw);
            // SAFETY: AVX-512F (checked), `tw` a multiple of 16, the sizes checked.
            unsafe { avx512::output_f4(y, [th, tw], bias, slope, out) }
        }
        #[cfg(target_arch = "x86_64")]
        _ if tw.is_multiple_of(8) && crate::cpu::avx2_fma() => {
            assert!(y.len() == 36 * th * tw && out.len() == 16 * th * tw);
            // SAFETY: AVX2 and FMA (checked), `tw` a multiple of 8, the sizes checked.
            unsafe { avx2::output_f4(y, [th, tw], bias, slope, out) }
        }
        _ => output_f4(y, [th, tw], bias, slope, out, rows),
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// [`super::bt4`] on eight lanes, the same operations in the same order (so the same
    /// bits).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn bt4([d0, d1, d2, d3, d4, d5]: [__m256; 6]) -> [__m256; 6] {
        let (two, four, five) = (
            _mm256_set1_ps(2.0),
            _mm256_set1_ps(4.0),
            _mm256_set1_ps(5.0),
        );
        let (a, b) = (
            _mm256_sub_ps(d4, _mm256_mul_ps(four, d2)),
            _mm256_sub_ps(d3, _mm256_mul_ps(four, d1)),
        );
        let (c, e) = (
            _mm256_sub_ps(d4, d2),
            _mm256_mul_ps(two, _mm256_sub_ps(d3, d1)),
        );
        [
            _mm256_add_ps(
                _mm256_sub_ps(_mm256_mul_ps(four, d0), _mm256_mul_ps(five, d2)),
                d4,
            ),
            _mm256_add_ps(a, b),
            _mm256_sub_ps(a, b),
            _mm256_add_ps(c, e),
            _mm256_sub_ps(c, e),
            _mm256_add_ps(
                _mm256_sub_ps(_mm256_mul_ps(four, d1), _mm256_mul_ps(five, d3)),
                d5,
            ),
        ]
    }

    /// `super::input_f4` with its split by column modulo 4 as 4x8 transposes and `B` across
    /// eight blocks at a time in registers. Same bits.
    ///
    /// # Safety
    /// AVX2 and FMA; `tw` a multiple of 8; `padded` holds `(4 th + 2)(4 tw + 2)` values, `v`
    /// `36 th tw`, `rows` at least `super::input_scratch`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn input_f4(padded: &[f32], [th, tw]: [usize; 2], v: &mut [f32], rows: &mut [f32]) {
        let all = _mm256_set1_epi32(-1);
        let (wp, n, blocks) = (4 * tw + 2, tw + 1, th * tw);
        let (t, phases) = rows[..6 * wp + 4 * n].split_at_mut(6 * wp);
        for ty in 0..th {
            super::bt_down(padded, ty, wp, t);
            for (a, ta) in t.chunks_exact(wp).enumerate() {
                let (tp, pp) = (ta.as_ptr(), phases.as_mut_ptr());
                // SAFETY: row `ta` holds 4 tw + 2 values, `phases` 4 (tw + 1): phase k of
                // block tx (column 4 tx + k) goes to phases[k n + tx]; the loads of
                // `phases` read blocks tx .. tx + 9 <= tw + 1 of phases 0 and 1 and tx .. tx
                // + 8 of phases 2 and 3; the stores write blocks of `v`'s planes a 6 + b at
                // ty tw + tx .. + 8 <= blocks.
                unsafe {
                    for tx in (0..tw).step_by(8) {
                        let x: [__m256; 4] = std::array::from_fn(|i| {
                            _mm256_maskload_ps(tp.add(4 * tx + 8 * i), all)
                        });
                        // Blocks (tx + i, tx + 4 + i) in lane halves, then 4x4 transposes.
                        let y0 = _mm256_permute2f128_ps::<0x20>(x[0], x[2]);
                        let y1 = _mm256_permute2f128_ps::<0x31>(x[0], x[2]);
                        let y2 = _mm256_permute2f128_ps::<0x20>(x[1], x[3]);
                        let y3 = _mm256_permute2f128_ps::<0x31>(x[1], x[3]);
                        let (l01, h01) = (_mm256_unpacklo_ps(y0, y1), _mm256_unpackhi_ps(y0, y1));
                        let (l23, h23) = (_mm256_unpacklo_ps(y2, y3), _mm256_unpackhi_ps(y2, y3));
                        let ph = [
                            _mm256_shuffle_ps::<0x44>(l01, l23),
                            _mm256_shuffle_ps::<0xEE>(l01, l23),
                            _mm256_shuffle_ps::<0x44>(h01, h23),
                            _mm256_shuffle_ps::<0xEE>(h01, h23),
                        ];
                        for (k, p) in ph.iter().enumerate() {
                            _mm256_maskstore_ps(pp.add(k * n + tx), all, *p);
                        }
                    }
                    *pp.add(tw) = ta[4 * tw];
                    *pp.add(n + tw) = ta[4 * tw + 1];
                    for tx in (0..tw).step_by(8) {
                        let p = |k: usize, off: usize| {
                            _mm256_maskload_ps(pp.add(k * n + tx + off), all)
                        };
                        let d = [p(0, 0), p(1, 0), p(2, 0), p(3, 0), p(0, 1), p(1, 1)];
                        for (b, vb) in bt4(d).iter().enumerate() {
                            let at = (a * 6 + b) * blocks + ty * tw + tx;
                            _mm256_maskstore_ps(v.as_mut_ptr().add(at), all, *vb);
                        }
                    }
                }
            }
        }
    }

    /// [`super::at4`] on eight lanes, the same operations in the same order (so the same
    /// bits).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn at4([y0, y1, y2, y3, y4, y5]: [__m256; 6]) -> [__m256; 4] {
        let (two, four, eight) = (
            _mm256_set1_ps(2.0),
            _mm256_set1_ps(4.0),
            _mm256_set1_ps(8.0),
        );
        let (p, q) = (_mm256_add_ps(y1, y2), _mm256_sub_ps(y1, y2));
        let (r, t) = (_mm256_add_ps(y3, y4), _mm256_sub_ps(y3, y4));
        [
            _mm256_add_ps(_mm256_add_ps(y0, p), r),
            _mm256_add_ps(q, _mm256_mul_ps(two, t)),
            _mm256_add_ps(p, _mm256_mul_ps(four, r)),
            _mm256_add_ps(_mm256_add_ps(q, _mm256_mul_ps(eight, t)), y5),
        ]
    }

    /// `super::output_f4` eight blocks at a time: their 36 product values as eight-lane
    /// vectors, `A^T` down and `A` across in registers, then each output row's four pixel
    /// vectors transposed into 32 consecutive pixels (the scalar version spent its time
    /// setting up loops of two vectors and interleaving pixels one by one). Same bits.
    ///
    /// # Safety
    /// AVX2 and FMA; `tw` a multiple of 8; `y` holds `36 th tw` values, `out` `16 th tw`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn output_f4(
        y: &[f32],
        [th, tw]: [usize; 2],
        bias: f32,
        slope: Option<f32>,
        out: &mut [f32],
    ) {
        let all = _mm256_set1_epi32(-1);
        let blocks = th * tw;
        let w = 4 * tw;
        let b = _mm256_set1_ps(bias);
        let zero = _mm256_setzero_ps();
        let k = _mm256_set1_ps(slope.unwrap_or(0.0));
        for ty in 0..th {
            for tx in (0..tw).step_by(8) {
                // SAFETY: block ty tw + tx + 8 <= blocks of every product plane xi < 36; the
                // stores write pixels 4 tx .. 4 tx + 32 <= w of output rows 4 ty .. 4 ty + 4.
                unsafe {
                    let at = |xi: usize| {
                        _mm256_maskload_ps(y.as_ptr().add(xi * blocks + ty * tw + tx), all)
                    };
                    // s[i][c]: row i of A^T y, column c.
                    let mut s = [[zero; 6]; 4];
                    // Indexed: as `s.iter_mut().zip(t)` the sums left the registers and the
                    // node ran markedly slower.
                    #[allow(clippy::needless_range_loop)]
                    for c in 0..6 {
                        let t = at4(std::array::from_fn(|a| at(a * 6 + c)));
                        for i in 0..4 {
                            s[i][c] = t[i];
                        }
                    }
                    for (i, si) in s.iter().enumerate() {
                        let mut r = at4(*si);
                        for v in &mut r {
                            *v = _mm256_add_ps(b, *v);
                            if slope.is_some() {
                                let neg = _mm256_mul_ps(k, _mm256_min_ps(*v, zero));
                                *v = _mm256_add_ps(_mm256_max_ps(*v, zero), neg);
                            }
                        }
                        // r[j] holds pixel j of row i of blocks tx .. tx + 8; the row's 32
                        // pixels are those four vectors transposed.
                        let (lo01, hi01) = (
                            _mm256_unpacklo_ps(r[0], r[1]),
                            _mm256_unpackhi_ps(r[0], r[1]),
                        );
                        let (lo23, hi23) = (
                            _mm256_unpacklo_ps(r[2], r[3]),
                            _mm256_unpackhi_ps(r[2], r[3]),
                        );
                        let q0 = _mm256_shuffle_ps::<0x44>(lo01, lo23);
                        let q1 = _mm256_shuffle_ps::<0xEE>(lo01, lo23);
                        let q2 = _mm256_shuffle_ps::<0x44>(hi01, hi23);
                        let q3 = _mm256_shuffle_ps::<0xEE>(hi01, hi23);
                        let row = out.as_mut_ptr().add((4 * ty + i) * w + 4 * tx);
                        _mm256_maskstore_ps(row, all, _mm256_permute2f128_ps::<0x20>(q0, q1));
                        _mm256_maskstore_ps(
                            row.add(8),
                            all,
                            _mm256_permute2f128_ps::<0x20>(q2, q3),
                        );
                        _mm256_maskstore_ps(
                            row.add(16),
                            all,
                            _mm256_permute2f128_ps::<0x31>(q0, q1),
                        );
                        _mm256_maskstore_ps(
                            row.add(24),
                            all,
                            _mm256_permute2f128_ps::<0x31>(q2, q3),
                        );
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// 16 values from `p`.
    ///
    /// # Safety
    /// AVX-512F; `p` holds 16 values.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn load(p: *const f32) -> __m512 {
        // SAFETY: the caller's.
        unsafe { _mm512_maskz_loadu_ps(0xffff, p) }
    }

    /// 16 values to `p`.
    ///
    /// # Safety
    /// AVX-512F; `p` holds 16 values.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn store(p: *mut f32, v: __m512) {
        // SAFETY: the caller's.
        unsafe { _mm512_mask_storeu_ps(p, 0xffff, v) }
    }

    /// Sixteen permute indices, lane `l` holding `f(l)`.
    #[target_feature(enable = "avx512f")]
    fn lanes(f: impl Fn(i32) -> i32) -> __m512i {
        let v: [i32; 16] = std::array::from_fn(|l| f(l as i32));
        // SAFETY: `v` holds 16 values.
        unsafe { _mm512_maskz_loadu_epi32(0xffff, v.as_ptr()) }
    }

    /// [`super::bt4`] on sixteen lanes, the same operations in the same order.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn bt4([d0, d1, d2, d3, d4, d5]: [__m512; 6]) -> [__m512; 6] {
        let (two, four, five) = (
            _mm512_set1_ps(2.0),
            _mm512_set1_ps(4.0),
            _mm512_set1_ps(5.0),
        );
        let (a, b) = (
            _mm512_sub_ps(d4, _mm512_mul_ps(four, d2)),
            _mm512_sub_ps(d3, _mm512_mul_ps(four, d1)),
        );
        let (c, e) = (
            _mm512_sub_ps(d4, d2),
            _mm512_mul_ps(two, _mm512_sub_ps(d3, d1)),
        );
        [
            _mm512_add_ps(
                _mm512_sub_ps(_mm512_mul_ps(four, d0), _mm512_mul_ps(five, d2)),
                d4,
            ),
            _mm512_add_ps(a, b),
            _mm512_sub_ps(a, b),
            _mm512_add_ps(c, e),
            _mm512_sub_ps(c, e),
            _mm512_add_ps(
                _mm512_sub_ps(_mm512_mul_ps(four, d1), _mm512_mul_ps(five, d3)),
                d5,
            ),
        ]
    }

    /// [`super::at4`] on sixteen lanes, the same operations in the same order.
    #[target_feature(enable = "avx512f")]
    #[inline]
    fn at4([y0, y1, y2, y3, y4, y5]: [__m512; 6]) -> [__m512; 4] {
        let (two, four, eight) = (
            _mm512_set1_ps(2.0),
            _mm512_set1_ps(4.0),
            _mm512_set1_ps(8.0),
        );
        let (p, q) = (_mm512_add_ps(y1, y2), _mm512_sub_ps(y1, y2));
        let (r, t) = (_mm512_add_ps(y3, y4), _mm512_sub_ps(y3, y4));
        [
            _mm512_add_ps(_mm512_add_ps(y0, p), r),
            _mm512_add_ps(q, _mm512_mul_ps(two, t)),
            _mm512_add_ps(p, _mm512_mul_ps(four, r)),
            _mm512_add_ps(_mm512_add_ps(q, _mm512_mul_ps(eight, t)), y5),
        ]
    }

    /// `avx2::input_f4` sixteen blocks at a time: the split by column modulo 4 by two-source
    /// permutes (lanes 0-7 from the first 32 values, 8-15 from the next 32). Same bits.
    ///
    /// # Safety
    /// AVX-512F; `tw` a multiple of 16; `padded` holds `(4 th + 2)(4 tw + 2)` values, `v`
    /// `36 th tw`, `rows` at least `super::input_scratch`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn input_f4(padded: &[f32], [th, tw]: [usize; 2], v: &mut [f32], rows: &mut [f32]) {
        let (wp, n, blocks) = (4 * tw + 2, tw + 1, th * tw);
        let (t, phases) = rows[..6 * wp + 4 * n].split_at_mut(6 * wp);
        // Phase k, lane j: value 4 j + k of the 32 its half (j < 8 or not) starts at.
        let idx: [__m512i; 4] = std::array::from_fn(|k| lanes(|j| 4 * (j % 8) + k as i32));
        for ty in 0..th {
            super::bt_down(padded, ty, wp, t);
            for (a, ta) in t.chunks_exact(wp).enumerate() {
                let (tp, pp) = (ta.as_ptr(), phases.as_mut_ptr());
                // SAFETY: row `ta` holds 4 tw + 2 values, `phases` 4 (tw + 1): phase k of
                // block tx (column 4 tx + k) goes to phases[k n + tx]; the loads of
                // `phases` read blocks tx .. tx + 17 <= tw + 1 of phases 0 and 1 and tx ..
                // tx + 16 of phases 2 and 3; the stores write blocks of `v`'s planes a 6 + b
                // at ty tw + tx .. + 16 <= blocks.
                unsafe {
                    for tx in (0..tw).step_by(16) {
                        let x: [__m512; 4] = std::array::from_fn(|i| load(tp.add(4 * tx + 16 * i)));
                        for (k, ik) in idx.iter().enumerate() {
                            let lo = _mm512_permutex2var_ps(x[0], *ik, x[1]);
                            let hi = _mm512_permutex2var_ps(x[2], *ik, x[3]);
                            store(pp.add(k * n + tx), _mm512_mask_blend_ps(0xff00, lo, hi));
                        }
                    }
                    *pp.add(tw) = ta[4 * tw];
                    *pp.add(n + tw) = ta[4 * tw + 1];
                    for tx in (0..tw).step_by(16) {
                        let p = |k: usize, off: usize| load(pp.add(k * n + tx + off));
                        let d = [p(0, 0), p(1, 0), p(2, 0), p(3, 0), p(0, 1), p(1, 1)];
                        for (b, vb) in bt4(d).iter().enumerate() {
                            let at = (a * 6 + b) * blocks + ty * tw + tx;
                            store(v.as_mut_ptr().add(at), *vb);
                        }
                    }
                }
            }
        }
    }

    /// `avx2::output_f4` sixteen blocks at a time, each output row's four pixel vectors
    /// interleaved into 64 consecutive pixels by two-source permutes. Same bits.
    ///
    /// # Safety
    /// AVX-512F; `tw` a multiple of 16; `y` holds `36 th tw` values, `out` `16 th tw`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn output_f4(
        y: &[f32],
        [th, tw]: [usize; 2],
        bias: f32,
        slope: Option<f32>,
        out: &mut [f32],
    ) {
        let blocks = th * tw;
        let w = 4 * tw;
        let b = _mm512_set1_ps(bias);
        let zero = _mm512_setzero_ps();
        let k = _mm512_set1_ps(slope.unwrap_or(0.0));
        // Output vector m, lane l: pixel j = l % 4 of block 4 m + l / 4, from r[j]; the
        // pairs (r0, r1) and (r2, r3) give the lanes with j < 2 and j >= 2.
        let idx: [__m512i; 4] =
            std::array::from_fn(|m| lanes(|l| (l % 2) * 16 + 4 * m as i32 + l / 4));
        for ty in 0..th {
            for tx in (0..tw).step_by(16) {
                // SAFETY: block ty tw + tx + 16 <= blocks of every product plane xi < 36;
                // the stores write pixels 4 tx .. 4 tx + 64 <= w of output rows 4 ty .. 4 ty
                // + 4.
                unsafe {
                    let at = |xi: usize| load(y.as_ptr().add(xi * blocks + ty * tw + tx));
                    // s[i][c]: row i of A^T y, column c.
                    let mut s = [[zero; 6]; 4];
                    // Indexed, as in `avx2::output_f4` (there the iterator form moved the
                    // sums out of the registers).
                    #[allow(clippy::needless_range_loop)]
                    for c in 0..6 {
                        let t = at4(std::array::from_fn(|a| at(a * 6 + c)));
                        for i in 0..4 {
                            s[i][c] = t[i];
                        }
                    }
                    for (i, si) in s.iter().enumerate() {
                        let mut r = at4(*si);
                        for v in &mut r {
                            *v = _mm512_add_ps(b, *v);
                            if slope.is_some() {
                                let neg = _mm512_mul_ps(k, _mm512_min_ps(*v, zero));
                                *v = _mm512_add_ps(_mm512_max_ps(*v, zero), neg);
                            }
                        }
                        let row = out.as_mut_ptr().add((4 * ty + i) * w + 4 * tx);
                        for (m, im) in idx.iter().enumerate() {
                            let lo = _mm512_permutex2var_ps(r[0], *im, r[1]);
                            let hi = _mm512_permutex2var_ps(r[2], *im, r[3]);
                            store(row.add(16 * m), _mm512_mask_blend_ps(0xcccc, lo, hi));
                        }
                    }
                }
            }
        }
    }
}

/// [`input_transform`] for F(2x2, 3x3); `rows` holds `16 (tw + 1)` values.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn input_f2(padded: &[f32], [th, tw]: [usize; 2], v: &mut [f32], rows: &mut [f32]) {
    let (wp, n, blocks) = (2 * tw + 2, tw + 1, th * tw);
    assert!(padded.len() == (2 * th + 2) * wp && v.len() == 16 * blocks && rows.len() == 16 * n);
    // Per block row: the four input rows split into even and odd columns ([e | o], 2n
    // values each), then combined down the rows (B^T d) into four more.
    let (split, t) = rows.split_at_mut(4 * 2 * n);
    for ty in 0..th {
        for (k, eo) in split.chunks_exact_mut(2 * n).enumerate() {
            let src = &padded[(2 * ty + k) * wp..][..wp];
            let (e, o) = eo.split_at_mut(n);
            for ((pair, e), o) in src.chunks_exact(2).zip(e).zip(o) {
                *e = pair[0];
                *o = pair[1];
            }
        }
        let (r0, rest) = split.split_at(2 * n);
        let (r1, rest) = rest.split_at(2 * n);
        let (r2, r3) = rest.split_at(2 * n);
        let (t0, rest) = t.split_at_mut(2 * n);
        let (t1, rest) = rest.split_at_mut(2 * n);
        let (t2, t3) = rest.split_at_mut(2 * n);
        for j in 0..2 * n {
            t0[j] = r0[j] - r2[j];
            t1[j] = r1[j] + r2[j];
            t2[j] = r2[j] - r1[j];
            t3[j] = r1[j] - r3[j];
        }
        // Across the columns ((B^T d) B): columns 2 tx .. 2 tx + 3 are e[tx], o[tx],
        // e[tx + 1], o[tx + 1].
        for (a, ta) in t.chunks_exact(2 * n).enumerate() {
            let (e, o) = ta.split_at(n);
            let at = |b: usize| (a * 4 + b) * blocks + ty * tw;
            let (e0, e1, o0, o1) = (&e[..tw], &e[1..=tw], &o[..tw], &o[1..=tw]);
            for (x, (e0, e1)) in v[at(0)..][..tw].iter_mut().zip(e0.iter().zip(e1)) {
                *x = e0 - e1;
            }
            for (x, (o0, e1)) in v[at(1)..][..tw].iter_mut().zip(o0.iter().zip(e1)) {
                *x = o0 + e1;
            }
            for (x, (o0, e1)) in v[at(2)..][..tw].iter_mut().zip(o0.iter().zip(e1)) {
                *x = e1 - o0;
            }
            for (x, (o0, o1)) in v[at(3)..][..tw].iter_mut().zip(o0.iter().zip(o1)) {
                *x = o0 - o1;
            }
        }
    }
}

/// [`output_transform`] for F(2x2, 3x3); `rows` holds `12 tw` values.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn output_f2(
    m: &[f32],
    [th, tw]: [usize; 2],
    bias: f32,
    slope: Option<f32>,
    out: &mut [f32],
    rows: &mut [f32],
) {
    let (w, blocks) = (2 * tw, th * tw);
    assert!(m.len() == 16 * blocks && out.len() == 4 * blocks);
    // Per block row: A^T m down the rows (two rows of four), then across the columns into
    // the four pixels of each block, then the pixels interleaved into the two output rows.
    let (s, y) = rows[..12 * tw].split_at_mut(8 * tw);
    for ty in 0..th {
        let mm = |xi: usize| &m[xi * blocks + ty * tw..][..tw];
        for b in 0..4 {
            let (m0, m1, m2, m3) = (mm(b), mm(4 + b), mm(8 + b), mm(12 + b));
            let (s0, s1) = s[2 * b * tw..(2 * b + 2) * tw].split_at_mut(tw);
            for j in 0..tw {
                s0[j] = m0[j] + m1[j] + m2[j];
                s1[j] = m1[j] - m2[j] - m3[j];
            }
        }
        // s[(2 b + r) * tw..]: row r of A^T m, column b.
        let sr = |b: usize, r: usize| &s[(2 * b + r) * tw..][..tw];
        for r in 0..2 {
            let (c0, c1, c2, c3) = (sr(0, r), sr(1, r), sr(2, r), sr(3, r));
            let (left, right) = y[..2 * tw].split_at_mut(tw);
            for j in 0..tw {
                left[j] = bias + c0[j] + c1[j] + c2[j];
                right[j] = bias + c1[j] - c2[j] - c3[j];
            }
            if let Some(a) = slope {
                for v in left.iter_mut().chain(right.iter_mut()) {
                    *v = prelu(*v, a);
                }
            }
            let row = &mut out[(2 * ty + r) * w..][..w];
            for (p, (l, r)) in row.chunks_exact_mut(2).zip(left.iter().zip(right.iter())) {
                p[0] = *l;
                p[1] = *r;
            }
        }
    }
}

/// `B^T d` of F(4x4, 3x3) for one column (or row) of six values.
#[inline(always)]
fn bt4([d0, d1, d2, d3, d4, d5]: [f32; 6]) -> [f32; 6] {
    let (a, b) = (d4 - 4.0 * d2, d3 - 4.0 * d1);
    let (c, e) = (d4 - d2, 2.0 * (d3 - d1));
    [
        4.0 * d0 - 5.0 * d2 + d4,
        a + b,
        a - b,
        c + e,
        c - e,
        4.0 * d1 - 5.0 * d3 + d5,
    ]
}

/// `A^T y` of F(4x4, 3x3) for one column (or row) of six values.
#[inline(always)]
fn at4([y0, y1, y2, y3, y4, y5]: [f32; 6]) -> [f32; 4] {
    let (p, q) = (y1 + y2, y1 - y2);
    let (r, t) = (y3 + y4, y3 - y4);
    [y0 + p + r, q + 2.0 * t, p + 4.0 * r, q + 8.0 * t + y5]
}

/// `B^T` down the six input rows of block row `ty` (rows `wp` wide) over their whole width,
/// into the six rows of `t`. Inlined into each caller, so compiled for its CPU features.
#[inline(always)]
fn bt_down(padded: &[f32], ty: usize, wp: usize, t: &mut [f32]) {
    let r = |k: usize| &padded[(4 * ty + k) * wp..][..wp];
    let (r0, r1, r2, r3, r4, r5) = (r(0), r(1), r(2), r(3), r(4), r(5));
    let (t0, rest) = t[..6 * wp].split_at_mut(wp);
    let (t1, rest) = rest.split_at_mut(wp);
    let (t2, rest) = rest.split_at_mut(wp);
    let (t3, rest) = rest.split_at_mut(wp);
    let (t4, t5) = rest.split_at_mut(wp);
    for j in 0..wp {
        [t0[j], t1[j], t2[j], t3[j], t4[j], t5[j]] =
            bt4([r0[j], r1[j], r2[j], r3[j], r4[j], r5[j]]);
    }
}

/// [`input_transform`] for F(4x4, 3x3). Per block row: `B^T` down the six input rows over
/// their whole width, each result split by column modulo 4, then `B` across the columns,
/// eight blocks at a time.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn input_f4(padded: &[f32], [th, tw]: [usize; 2], v: &mut [f32], rows: &mut [f32]) {
    let (wp, n, blocks) = (4 * tw + 2, tw + 1, th * tw);
    assert!(padded.len() == (4 * th + 2) * wp && v.len() == 36 * blocks);
    let (t, phases) = rows[..6 * wp + 24 * n].split_at_mut(6 * wp);
    for ty in 0..th {
        bt_down(padded, ty, wp, t);
        for (a, ta) in t.chunks_exact(wp).enumerate() {
            // Column 4 tx + k of this row is phase k % 4 at tx + k / 4.
            let ph = &mut phases[..4 * n];
            for (tx, q) in ta.chunks(4).enumerate() {
                for (k, x) in q.iter().enumerate() {
                    ph[k * n + tx] = *x;
                }
            }
            let p = |k: usize, off: usize| &phases[k * n + off..][..tw];
            let (d0, d1, d2, d3, d4, d5) = (p(0, 0), p(1, 0), p(2, 0), p(3, 0), p(0, 1), p(1, 1));
            let at = |b: usize| (a * 6 + b) * blocks + ty * tw;
            let (v0, rest) = v[at(0)..].split_at_mut(blocks);
            let (v1, rest) = rest.split_at_mut(blocks);
            let (v2, rest) = rest.split_at_mut(blocks);
            let (v3, rest) = rest.split_at_mut(blocks);
            let (v4, rest) = rest.split_at_mut(blocks);
            // Each exactly `tw` long, so that the loop below needs no bounds checks.
            let (v0, v1, v2, v3, v4) = (
                &mut v0[..tw],
                &mut v1[..tw],
                &mut v2[..tw],
                &mut v3[..tw],
                &mut v4[..tw],
            );
            let v5 = &mut rest[..tw];
            for j in 0..tw {
                [v0[j], v1[j], v2[j], v3[j], v4[j], v5[j]] =
                    bt4([d0[j], d1[j], d2[j], d3[j], d4[j], d5[j]]);
            }
        }
    }
}

/// [`output_transform`] for F(4x4, 3x3). Per block row: `A^T` down the six rows of product
/// planes, then `A` across the columns into each block's 4x4 pixels, then the pixels into
/// the four output rows.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
fn output_f4(
    y: &[f32],
    [th, tw]: [usize; 2],
    bias: f32,
    slope: Option<f32>,
    out: &mut [f32],
    rows: &mut [f32],
) {
    let (w, blocks) = (4 * tw, th * tw);
    assert!(y.len() == 36 * blocks && out.len() == 16 * blocks);
    let (s, o) = rows[..40 * tw].split_at_mut(24 * tw);
    for ty in 0..th {
        let yy = |xi: usize| &y[xi * blocks + ty * tw..][..tw];
        // s[(a * 6 + b) * tw..]: row a of A^T y, column b.
        for b in 0..6 {
            let (y0, y1, y2, y3, y4, y5) = (
                yy(b),
                yy(6 + b),
                yy(12 + b),
                yy(18 + b),
                yy(24 + b),
                yy(30 + b),
            );
            let (s0, rest) = s[b * tw..].split_at_mut(6 * tw);
            let (s1, rest) = rest.split_at_mut(6 * tw);
            let (s2, rest) = rest.split_at_mut(6 * tw);
            let (s0, s1, s2, s3) = (&mut s0[..tw], &mut s1[..tw], &mut s2[..tw], &mut rest[..tw]);
            for j in 0..tw {
                [s0[j], s1[j], s2[j], s3[j]] = at4([y0[j], y1[j], y2[j], y3[j], y4[j], y5[j]]);
            }
        }
        for a in 0..4 {
            let sa = |b: usize| &s[(a * 6 + b) * tw..][..tw];
            let (y0, y1, y2, y3, y4, y5) = (sa(0), sa(1), sa(2), sa(3), sa(4), sa(5));
            let (o0, rest) = o.split_at_mut(tw);
            let (o1, rest) = rest.split_at_mut(tw);
            let (o2, o3) = rest.split_at_mut(tw);
            for j in 0..tw {
                let [a0, a1, a2, a3] = at4([y0[j], y1[j], y2[j], y3[j], y4[j], y5[j]]);
                [o0[j], o1[j], o2[j], o3[j]] = [bias + a0, bias + a1, bias + a2, bias + a3];
            }
            if let Some(k) = slope {
                for v in o.iter_mut() {
                    *v = prelu(*v, k);
                }
            }
            let row = &mut out[(4 * ty + a) * w..][..w];
            for (tx, px) in row.chunks_exact_mut(4).enumerate() {
                px[0] = o[tx];
                px[1] = o[tw + tx];
                px[2] = o[2 * tw + tx];
                px[3] = o[3 * tw + tx];
            }
        }
    }
}

/// The product planes of every output channel: `y[c * stride + xi * blocks + block]` from
/// `v[ci * stride + xi * blocks + block]`. `blocks` is a multiple of 16, `stride` at least
/// (m + 2)^2 `blocks`.
pub fn products(w: &WinogradWeights, v: &[f32], [blocks, stride]: [usize; 2], y: &mut [f32]) {
    let inputs = w.planes[0].inputs;
    let channels = w.planes[0].outputs;
    assert!(
        blocks.is_multiple_of(TILE_P)
            && stride >= w.planes.len() * blocks
            && v.len() == inputs * stride
            && y.len() == channels * stride
            && w.planes.iter().all(|u| u.values.len() == channels * inputs),
        "Winograd products: buffers do not match"
    );
    for (xi, u) in w.planes.iter().enumerate() {
        let px = u.tile_pixels();
        for p0 in (0..blocks).step_by(px) {
            for b in (0..channels).step_by(u.block) {
                #[cfg(target_arch = "x86_64")]
                {
                    let t = super::tiles::Tile {
                        x: v[xi * blocks + p0..].as_ptr(),
                        ci_stride: stride,
                        bias: None,
                        res: None,
                        slope: None,
                        out: y[b * stride + xi * blocks + p0..].as_mut_ptr(),
                        out_stride: stride,
                        pixels: px.min(blocks - p0),
                    };
                    // SAFETY: the op exists only where the CPU has AVX2 and FMA (and
                    // AVX-512F for blocks of 12, `for_this_cpu`); the tile reads its pixels
                    // of every input channel's plane `xi` from `p0` and writes as many of
                    // the block's output channels' (sizes checked above).
                    unsafe { u.run_tile(b, t, [0]) };
                }
                #[cfg(not(target_arch = "x86_64"))]
                {
                    let _ = (u, b, p0);
                    unreachable!("the rewrite is made on x86-64 only")
                }
            }
        }
    }
}

#[cfg(test)]
mod tests;
