//! The tile kernel of hmdkit's dense convolutions (1x1, 3x3, stride 2, Winograd's
//! products): up to 6 output channels by 16 pixels summed over input channels and kernel
//! taps in twelve 8-wide AVX2 registers, or up to 12 by 32 pixels in 24 16-wide AVX-512
//! registers ([`avx512`]), read straight from NCHW planes, with the bias, residual and ReLU
//! or PReLU applied as the tile is stored. x86-64 with AVX2 and FMA only ([`crate::cpu::avx2_fma`]).

use std::sync::Arc;

/// Output channels per tile (the last block of a layer may have fewer).
pub const TILE_O: usize = 6;
/// 8-wide registers per tile row.
pub const TILE_V: usize = 2;
/// Pixels per tile.
pub const TILE_P: usize = 8 * TILE_V;
/// Output channels per AVX-512 tile ([`avx512`]), the weights' block there.
pub const WIDE_ROWS: usize = 12;

/// Weights `[O, K]` (K: input channels times kernel taps, in OIHW order) in blocks of
/// `block` output channels (6, [`TILE_O`], for the AVX2 tiles; the last block holds the
/// rest), each block stored as `[K][its channels]`, so that a tile reads its channels'
/// weights for one input and tap together.
#[derive(Debug, Clone)]
pub struct TiledWeights {
    pub(super) values: Arc<Vec<f32>>,
    pub(super) outputs: usize,
    /// K: input channels times taps.
    pub(super) inputs: usize,
    /// Output channels per block.
    pub(super) block: usize,
}

impl TiledWeights {
    /// From row-major `[outputs, inputs]` weights, in blocks of 6 output channels.
    pub fn new(w: &[f32], outputs: usize, inputs: usize) -> Self {
        Self::with_block(w, outputs, inputs, TILE_O)
    }

    /// From row-major `[outputs, inputs]` weights, in blocks of `block` output channels.
    pub fn with_block(w: &[f32], outputs: usize, inputs: usize, block: usize) -> Self {
        assert!(
            w.len() == outputs * inputs && block > 0,
            "weights of [{outputs}, {inputs}] in blocks of {block}: {} values",
            w.len()
        );
        let mut values = vec![0.0; outputs * inputs];
        for (o, row) in w.chunks_exact(inputs).enumerate() {
            let (first, r) = (o - o % block, o % block);
            let height = (outputs - first).min(block);
            for (i, &v) in row.iter().enumerate() {
                values[first * inputs + i * height + r] = v;
            }
        }
        Self {
            values: Arc::new(values),
            outputs,
            inputs,
            block,
        }
    }

    /// In blocks of 12 where the AVX-512 tiles run ([`crate::cpu::avx512`]), else of 6.
    pub fn for_this_cpu(w: &[f32], outputs: usize, inputs: usize) -> Self {
        let block = match crate::cpu::avx512() {
            true => WIDE_ROWS,
            false => TILE_O,
        };
        Self::with_block(w, outputs, inputs, block)
    }

    /// Whether these weights run on the AVX-512 tiles (blocks of 12) rather than AVX2's.
    pub fn wide(&self) -> bool {
        self.block == WIDE_ROWS
    }

    /// Pixels per tile: 32 on the AVX-512 tiles, 16 on AVX2's.
    pub fn tile_pixels(&self) -> usize {
        match self.wide() {
            true => 32,
            false => TILE_P,
        }
    }

    /// The tile of output channels `b .. b + block` (fewer in the last block) at `at`,
    /// over `self.inputs / T` input channels and the `taps`; on AVX2, `at.pixels` must be
    /// 16.
    ///
    /// # Safety
    /// The CPU has what the weights' tiles need (AVX2 and FMA; AVX-512F for blocks of 12),
    /// and `at`'s pointers hold what [`Tile`] reads and writes for the block's rows, the
    /// input channels, the taps and `at.pixels` pixels.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    pub unsafe fn run_tile<const T: usize>(&self, b: usize, at: Tile, taps: [usize; T]) {
        let height = (self.outputs - b).min(self.block);
        let inputs = self.inputs / T;
        let w = self.values[b * self.inputs..].as_ptr();
        // SAFETY: the caller's promises; the block's weights start at `b * self.inputs`
        // (blocks hold `self.inputs` values per channel).
        unsafe {
            match self.wide() {
                true => at.run_avx512(inputs, w, height, taps),
                false => {
                    assert_eq!(at.pixels, TILE_P, "AVX2 tiles are 16 pixels");
                    at.run_avx2(inputs, w, height, taps)
                }
            }
        }
    }

    /// The same weights in blocks of `block` output channels.
    pub fn reblocked(&self, block: usize) -> Self {
        let (o, k) = (self.outputs, self.inputs);
        let mut rows = vec![0.0; o * k];
        for (first, chunk) in (0..o)
            .step_by(self.block)
            .zip(self.values.chunks(self.block * k))
        {
            let height = (o - first).min(self.block);
            for (j, &v) in chunk.iter().enumerate() {
                rows[(first + j % height) * k + j / height] = v;
            }
        }
        Self::with_block(&rows, o, k, block)
    }
}

/// Where one tile of output channels by pixels reads and writes
/// ([`TiledWeights::run_tile`]). For input channel `c` and tap `t`, its input values start
/// at `x + c * ci_stride + taps[t]`; output row `r` starts at `out + r * out_stride`, its
/// residual at `res + r * out_stride`, its bias at `bias + r`. The tile covers its first
/// `pixels` pixels (16 on AVX2; 1-32 on AVX-512, the others neither read nor written).
pub struct Tile {
    pub x: *const f32,
    pub ci_stride: usize,
    pub bias: Option<*const f32>,
    pub res: Option<*const f32>,
    /// Applied last: values below zero multiplied by the slope (0: a ReLU).
    pub slope: Option<f32>,
    pub out: *mut f32,
    pub out_stride: usize,
    pub pixels: usize,
}

impl std::hash::Hash for TiledWeights {
    fn hash<H: std::hash::Hasher>(&self, state: &mut H) {
        (self.outputs, self.inputs, self.block).hash(state);
        for v in self.values.iter() {
            v.to_bits().hash(state);
        }
    }
}

impl PartialEq for TiledWeights {
    fn eq(&self, other: &Self) -> bool {
        (self.outputs, self.inputs, self.block) == (other.outputs, other.inputs, other.block)
            && self
                .values
                .iter()
                .zip(other.values.iter())
                .all(|(a, b)| a.to_bits() == b.to_bits())
    }
}

impl Eq for TiledWeights {}

/// Multiply-adds at or above which a convolution on the tiles splits its output (by pixels or
/// rows) over rayon's threads: as much work as the other kernels' 32 K outputs with 64 inputs each.
pub const PARALLEL_MIN_PRODUCTS: usize = super::PARALLEL_MIN_OUTPUTS * 64;

/// An output that threads write at disjoint places (for example each its own columns of
/// every plane): where it starts and how many values it holds.
#[derive(Debug, Clone, Copy)]
pub struct SharedOut {
    ptr: *mut f32,
    len: usize,
}

// SAFETY: the kernels that share one write disjoint values (their callers split the work
// so), and the borrow it was made from outlives the threads' work.
unsafe impl Send for SharedOut {}
// SAFETY: as above.
unsafe impl Sync for SharedOut {}

impl SharedOut {
    pub fn new(out: &mut [f32]) -> Self {
        Self {
            ptr: out.as_mut_ptr(),
            len: out.len(),
        }
    }

    /// Values `from .. to`, checked to lie inside.
    pub fn range(&self, from: usize, to: usize) -> *mut f32 {
        assert!(
            from <= to && to <= self.len,
            "values {from}..{to} of {}",
            self.len
        );
        self.ptr.wrapping_add(from)
    }
}

/// Run `f(part)` over `0 .. n` cut into whole `unit`s: with `split` and several rayon
/// threads, `PARTS_PER_THREAD` parts per thread (as equal as the units allow); else all of
/// it at once.
pub fn split_range(n: usize, unit: usize, split: bool, f: impl Fn(std::ops::Range<usize>) + Sync) {
    use rayon::prelude::*;
    let threads = rayon::current_num_threads();
    let per = n
        .div_ceil(unit)
        .div_ceil((threads * super::PARTS_PER_THREAD).max(1))
        * unit;
    if split && threads > 1 && per < n {
        (0..n.div_ceil(per))
            .into_par_iter()
            .for_each(|t| f(t * per..((t + 1) * per).min(n)));
    } else {
        f(0..n);
    }
}

/// A convolution whose output rows are computed as tiles of 16 pixels by 6 output channels
/// (the dense 3x3 and stride-2 convolutions): output `[O, h, w]`, `w` at least 16, each
/// output pixel the sum over `inputs` input planes, `ci_stride` values apart, of the taps
/// (offsets from the pixel's input position) times `weights` (`[O, inputs * taps]`), plus
/// `bias` (O values), then optionally the PReLU or ReLU `slope`.
pub struct RowTiles<'a> {
    pub weights: &'a TiledWeights,
    pub inputs: usize,
    pub ci_stride: usize,
    pub bias: &'a [f32],
    pub slope: Option<f32>,
    pub out_hw: [usize; 2],
}

impl RowTiles<'_> {
    /// Output rows `ys` of every output plane into `out` (the whole output; no other thread
    /// writes these rows). Output row y's pixel x reads `x[row_start(y) + x + c ci_stride +
    /// taps[t]]` for input channel c and tap t; every read is checked to lie in `x`. Tiles
    /// run along each row; on AVX2 (16 pixels) the last ends at the row's end (it may
    /// overlap the one before and writes the same values there), on AVX-512 (32) it is
    /// masked to the pixels left.
    pub fn rows<const T: usize>(
        &self,
        x: &[f32],
        row_start: impl Fn(usize) -> usize,
        taps: [usize; T],
        out: SharedOut,
        ys: std::ops::Range<usize>,
    ) {
        let [h, w] = self.out_hw;
        let wt = self.weights;
        let channels = wt.outputs;
        let last_tap = taps.iter().copied().max().unwrap_or(0);
        let px = wt.tile_pixels();
        assert!(
            crate::cpu::avx2_fma()
                && (wt.wide() || w >= TILE_P)
                && ys.end <= h
                && self.inputs > 0
                && wt.inputs == self.inputs * T
                && self.bias.len() >= channels,
            "tiled convolution: buffers do not match [{channels}, {h}, {w}]"
        );
        // Each tile's first pixel and its pixels.
        let starts: Vec<(usize, usize)> = match wt.wide() {
            true => (0..w).step_by(px).map(|x0| (x0, px.min(w - x0))).collect(),
            false => (0..w / px)
                .map(|t| t * px)
                .chain((w % px != 0).then_some(w - px))
                .map(|x0| (x0, px))
                .collect(),
        };
        for y in ys {
            let r = row_start(y);
            // The furthest value any tile of this row reads.
            let end = r + w + (self.inputs - 1) * self.ci_stride + last_tap;
            assert!(
                end <= x.len(),
                "tiled convolution: row {y} reads past its input"
            );
            for b in (0..channels).step_by(wt.block) {
                let height = (channels - b).min(wt.block);
                for &(x0, pixels) in &starts {
                    #[cfg(target_arch = "x86_64")]
                    {
                        let at = b * h * w + y * w + x0;
                        let tile = Tile {
                            x: x[r + x0..].as_ptr(),
                            ci_stride: self.ci_stride,
                            bias: Some(self.bias[b..].as_ptr()),
                            res: None,
                            slope: self.slope,
                            out: out.range(at, at + (height - 1) * h * w + pixels),
                            out_stride: h * w,
                            pixels,
                        };
                        // SAFETY: AVX2 and FMA (checked above; AVX-512F wherever weights
                        // are in blocks of 12, `for_this_cpu`); the tile reads `pixels`
                        // values at each tap of every input channel from `x[r + x0..]`, all
                        // before `end` (checked), `height` output channels' weights and
                        // biases (checked), and writes `pixels` values of `height` output
                        // planes in row y (`range` checks them), which is this caller's.
                        unsafe { wt.run_tile(b, tile, taps) };
                    }
                    #[cfg(not(target_arch = "x86_64"))]
                    {
                        let _ = (x0, pixels, height, taps, &out, r);
                        unreachable!("the tiles run on x86-64 only")
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub mod avx2 {
    use super::TILE_V;
    use std::arch::x86_64::*;

    // Loads and stores go through the masked forms with every lane set, which LLVM turns
    // into plain unaligned moves: `_mm256_loadu_ps` and `_mm256_storeu_ps` copy through a
    // stack slot whose overlap the debug profile's precondition checks test, which kept
    // the tile's sums from staying in registers.

    /// 8 values from `p`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn load(p: *const f32) -> __m256 {
        // SAFETY: the caller's `p` holds 8 values.
        unsafe { _mm256_maskload_ps(p, _mm256_set1_epi32(-1)) }
    }

    /// 8 values to `p`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn save(p: *mut f32, v: __m256) {
        // SAFETY: the caller's `p` holds 8 values.
        unsafe { _mm256_maskstore_ps(p, _mm256_set1_epi32(-1), v) }
    }

    impl super::Tile {
        /// Compute and store the tile's `height` (1-6) output rows of 16 pixels over
        /// `inputs` input channels, their weights at `w` (one per output row, taps within
        /// channels).
        ///
        /// # Safety
        /// The CPU has AVX2 and FMA, and every pointer holds what the tile reads or writes
        /// from it for `height` rows, `inputs` channels, the `taps` and 16 pixels.
        #[target_feature(enable = "avx2,fma")]
        pub(super) unsafe fn run_avx2<const T: usize>(
            &self,
            inputs: usize,
            w: *const f32,
            height: usize,
            taps: [usize; T],
        ) {
            // SAFETY: as the caller promises.
            unsafe {
                match height {
                    6 => self.rows_avx2::<6, T>(inputs, w, taps),
                    5 => self.rows_avx2::<5, T>(inputs, w, taps),
                    4 => self.rows_avx2::<4, T>(inputs, w, taps),
                    3 => self.rows_avx2::<3, T>(inputs, w, taps),
                    2 => self.rows_avx2::<2, T>(inputs, w, taps),
                    _ => self.rows_avx2::<1, T>(inputs, w, taps),
                }
            }
        }

        #[target_feature(enable = "avx2,fma")]
        unsafe fn rows_avx2<const R: usize, const T: usize>(
            &self,
            inputs: usize,
            w: *const f32,
            taps: [usize; T],
        ) {
            let mut c = [[_mm256_setzero_ps(); TILE_V]; R];
            if let Some(bias) = self.bias {
                for (r, cr) in c.iter_mut().enumerate() {
                    // SAFETY: `bias` holds R values.
                    *cr = [_mm256_set1_ps(unsafe { bias.add(r).read() }); TILE_V];
                }
            }
            let (mut xc, mut wk) = (self.x, w);
            for _ in 0..inputs {
                for &tap in &taps {
                    // SAFETY: the caller's planes hold 16 values from `xc + tap`, and `w`
                    // R per input channel and tap.
                    unsafe {
                        let xk = xc.add(tap);
                        let a: [__m256; TILE_V] = std::array::from_fn(|j| load(xk.add(8 * j)));
                        for (r, cr) in c.iter_mut().enumerate() {
                            let b = _mm256_set1_ps(wk.add(r).read());
                            for (cv, av) in cr.iter_mut().zip(a) {
                                *cv = _mm256_fmadd_ps(av, b, *cv);
                            }
                        }
                        wk = wk.add(R);
                    }
                }
                xc = xc.wrapping_add(self.ci_stride);
            }
            for (r, cr) in c.iter().enumerate() {
                for (j, &s) in cr.iter().enumerate() {
                    // SAFETY: the caller's output (and residual) rows hold 16 values.
                    unsafe {
                        let at = r * self.out_stride + 8 * j;
                        let mut v = s;
                        if let Some(res) = self.res {
                            v = _mm256_add_ps(v, load(res.add(at)));
                        }
                        match self.slope {
                            Some(0.0) => v = _mm256_max_ps(v, _mm256_setzero_ps()),
                            Some(s) => {
                                let zero = _mm256_setzero_ps();
                                let below = _mm256_min_ps(v, zero);
                                v = _mm256_fmadd_ps(
                                    below,
                                    _mm256_set1_ps(s),
                                    _mm256_max_ps(v, zero),
                                );
                            }
                            None => {}
                        }
                        save(self.out.add(at), v);
                    }
                }
            }
        }
    }
}

/// The tile kernel on AVX-512: 32 pixels (two 16-wide registers) by up to 12
/// output channels ([`WIDE_ROWS`]), in 24 of the 32 registers, over weights in blocks
/// of 12 ([`TiledWeights::with_block`]); a tile of fewer pixels reads and writes only those
/// (masked).
#[cfg(target_arch = "x86_64")]
pub mod avx512 {
    use std::arch::x86_64::*;

    /// Pixels per tile.
    pub const PIXELS: usize = 32;
    use super::WIDE_ROWS as ROWS;

    impl super::Tile {
        /// Compute and store the tile's `height` (1-12) output rows of its pixels over
        /// `inputs` input channels, their weights at `w`.
        ///
        /// # Safety
        /// The CPU has AVX-512F, and every pointer holds what the tile reads or writes from
        /// it for `height` rows, `inputs` channels, the `taps` and its pixels.
        #[target_feature(enable = "avx512f")]
        pub(super) unsafe fn run_avx512<const T: usize>(
            &self,
            inputs: usize,
            w: *const f32,
            height: usize,
            taps: [usize; T],
        ) {
            debug_assert!((1..=PIXELS).contains(&self.pixels) && height <= ROWS);
            // SAFETY: as the caller promises.
            unsafe {
                match height {
                    12 => self.rows_avx512::<6, 6, T>(inputs, w, taps),
                    11 => self.rows_avx512::<6, 5, T>(inputs, w, taps),
                    10 => self.rows_avx512::<6, 4, T>(inputs, w, taps),
                    9 => self.rows_avx512::<6, 3, T>(inputs, w, taps),
                    8 => self.rows_avx512::<6, 2, T>(inputs, w, taps),
                    7 => self.rows_avx512::<6, 1, T>(inputs, w, taps),
                    6 => self.rows_avx512::<6, 0, T>(inputs, w, taps),
                    5 => self.rows_avx512::<5, 0, T>(inputs, w, taps),
                    4 => self.rows_avx512::<4, 0, T>(inputs, w, taps),
                    3 => self.rows_avx512::<3, 0, T>(inputs, w, taps),
                    2 => self.rows_avx512::<2, 0, T>(inputs, w, taps),
                    _ => self.rows_avx512::<1, 0, T>(inputs, w, taps),
                }
            }
        }

        /// `A + B` rows, their sums in two arrays of at most six rows: LLVM kept one array
        /// of more than six rows' registers in memory, spilling the sums on every FMA.
        #[target_feature(enable = "avx512f")]
        unsafe fn rows_avx512<const A: usize, const B: usize, const T: usize>(
            &self,
            inputs: usize,
            w: *const f32,
            taps: [usize; T],
        ) {
            // Lanes of the two registers that hold pixels (masked loads touch no others).
            let lanes = |from: usize| -> __mmask16 {
                let n = self.pixels.saturating_sub(from).min(16);
                ((1u32 << n) - 1) as __mmask16
            };
            let m = [lanes(0), lanes(16)];
            let mut c = [[_mm512_setzero_ps(); 2]; A];
            let mut d = [[_mm512_setzero_ps(); 2]; B];
            if let Some(bias) = self.bias {
                // SAFETY: `bias` holds A + B values.
                let at = |r: usize| [_mm512_set1_ps(unsafe { bias.add(r).read() }); 2];
                for (r, cr) in c.iter_mut().enumerate() {
                    *cr = at(r);
                }
                for (r, dr) in d.iter_mut().enumerate() {
                    *dr = at(A + r);
                }
            }
            let (mut xc, mut wk) = (self.x, w);
            for _ in 0..inputs {
                for &tap in &taps {
                    // SAFETY: the caller's planes hold the tile's pixels from `xc + tap`,
                    // and `w` A + B values per input channel and tap.
                    unsafe {
                        let xk = xc.add(tap);
                        let a = [
                            _mm512_maskz_loadu_ps(m[0], xk),
                            _mm512_maskz_loadu_ps(m[1], xk.add(16)),
                        ];
                        for (r, cr) in c.iter_mut().enumerate() {
                            let b = _mm512_set1_ps(wk.add(r).read());
                            for (cv, av) in cr.iter_mut().zip(a) {
                                *cv = _mm512_fmadd_ps(av, b, *cv);
                            }
                        }
                        for (r, dr) in d.iter_mut().enumerate() {
                            let b = _mm512_set1_ps(wk.add(A + r).read());
                            for (dv, av) in dr.iter_mut().zip(a) {
                                *dv = _mm512_fmadd_ps(av, b, *dv);
                            }
                        }
                        wk = wk.add(A + B);
                    }
                }
                xc = xc.wrapping_add(self.ci_stride);
            }
            // Stores by value, each array on its own: iterating over references to both
            // (chained) kept every sum in memory, stored after each multiply-add.
            let store = |r: usize, cr: [__m512; 2]| {
                for (j, s) in cr.into_iter().enumerate() {
                    // SAFETY: the caller's output (and residual) rows hold the tile's pixels.
                    unsafe {
                        let at = r * self.out_stride + 16 * j;
                        let mut v = s;
                        if let Some(res) = self.res {
                            v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(m[j], res.add(at)));
                        }
                        match self.slope {
                            Some(0.0) => v = _mm512_max_ps(v, _mm512_setzero_ps()),
                            Some(s) => {
                                let zero = _mm512_setzero_ps();
                                let below = _mm512_min_ps(v, zero);
                                v = _mm512_fmadd_ps(
                                    below,
                                    _mm512_set1_ps(s),
                                    _mm512_max_ps(v, zero),
                                );
                            }
                            None => {}
                        }
                        _mm512_mask_storeu_ps(self.out.add(at), m[j], v);
                    }
                }
            };
            for (r, cr) in c.into_iter().enumerate() {
                store(r, cr);
            }
            for (r, dr) in d.into_iter().enumerate() {
                store(A + r, dr);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::TiledWeights;

    /// Blocks of 6 rearranged into blocks of 12 (and back) equal the weights laid out in
    /// those blocks directly, for output counts that end in a partial block or not.
    #[test]
    fn reblocked_weights_match_a_direct_layout() {
        for (o, k) in [(16, 3), (12, 5), (7, 2), (1, 4), (30, 9)] {
            let w: Vec<f32> = (0..o * k).map(|v| v as f32).collect();
            let six = TiledWeights::with_block(&w, o, k, 6);
            let twelve = TiledWeights::with_block(&w, o, k, 12);
            assert_eq!(six.reblocked(12), twelve, "{o}x{k}");
            assert_eq!(twelve.reblocked(6), six, "{o}x{k}");
            if o > 6 {
                assert_ne!(six.values, twelve.values, "{o}x{k}");
            }
        }
    }
}
