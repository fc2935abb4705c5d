//! 3x3 depthwise convolution with stride 1 and padding 1 of a plane whose width is a multiple
//! of eight, on AVX2 and FMA: each eight-column strip is walked down the plane once. Every
//! input row is loaded as three windows (one column left, in place, one right; beyond the
//! plane's edge columns, zeros shifted in) and multiply-added into the three output
//! rows it reaches, so a strip costs three loads and nine multiply-adds per eight outputs
//! (the row-by-row kernel loads all nine windows of each output row). With stride 2
//! ([`plane_stride2`]), the strips walk a plane split into even and odd columns, down the
//! output rows. Where the CPU has AVX-512F ([`crate::cpu::avx512`]) and the
//! width is a multiple of 16, the strips are 16 columns wide, the windows at the plane's
//! edges loaded masked (the lane outside reads as zero and touches no memory).

/// Whether [`plane`] takes planes `w` wide on this CPU.
pub fn applies(w: usize) -> bool {
    w >= 8 && w.is_multiple_of(8) && crate::cpu::avx2_fma()
}

/// Whether the 16-column AVX-512 strips take planes (or outputs) `w` wide on this CPU.
fn wide(w: usize) -> bool {
    w.is_multiple_of(16) && crate::cpu::avx512()
}

/// `out = bias + k * x` for the 3x3 kernel `k` (row-major), zero padding of one on every
/// side, over an `h x w` plane; [`applies`] must hold for `w`.
pub fn plane(x: &[f32], hw: [usize; 2], k: &[f32], bias: f32, out: &mut [f32]) {
    plane_with(x, hw, k, bias, out, wide(hw[1]))
}

/// [`plane`], on the 16-column AVX-512 strips when `wide` (which must hold for `w`).
fn plane_with(x: &[f32], [h, w]: [usize; 2], k: &[f32], bias: f32, out: &mut [f32], wide: bool) {
    assert!(
        !wide || self::wide(w),
        "depthwise 3x3: no 16-column strips for width {w}"
    );
    assert!(
        applies(w) && h > 0 && x.len() == h * w && out.len() == h * w && k.len() == 9,
        "depthwise 3x3: a {h}x{w} plane of {} values into {}, {} weights",
        x.len(),
        out.len(),
        k.len()
    );
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `applies` checked AVX2 and FMA and that the width is a multiple of 8, `wide`
    // AVX-512F and a multiple of 16; the sizes are checked above.
    unsafe {
        match wide {
            true => avx512::plane(x, [h, w], k, bias, out),
            false => avx2::plane(x, [h, w], k, bias, out),
        }
    }
}

/// `out = bias + k * x` for the 3x3 kernel `k` with stride 2 over a plane split by
/// `split_even_odd` (`2 ho + 1` rows, each `wo + 1` even columns then `wo` odd ones) into
/// the `ho x wo` output; [`applies`] must hold for `wo`. Each 8-column strip is walked down
/// the output rows, the split row shared by two output rows loaded once: six loads per
/// eight outputs.
pub fn plane_stride2(split: &[f32], hw: [usize; 2], k: &[f32], bias: f32, out: &mut [f32]) {
    plane_stride2_with(split, hw, k, bias, out, wide(hw[1]))
}

/// [`plane_stride2`], on 16-column AVX-512 strips when `wide` (which must hold for `wo`).
fn plane_stride2_with(
    split: &[f32],
    [ho, wo]: [usize; 2],
    k: &[f32],
    bias: f32,
    out: &mut [f32],
    wide: bool,
) {
    assert!(
        !wide || self::wide(wo),
        "depthwise 3x3: no 16-column strips for width {wo}"
    );
    assert!(
        applies(wo)
            && ho > 0
            && split.len() == (2 * ho + 1) * (2 * wo + 1)
            && out.len() == ho * wo
            && k.len() == 9,
        "depthwise 3x3 stride 2: a split plane of {} values into {ho}x{wo} ({} values), {} weights",
        split.len(),
        out.len(),
        k.len()
    );
    #[cfg(target_arch = "x86_64")]
    // SAFETY: `applies` checked AVX2 and FMA and that the width is a multiple of 8, `wide`
    // AVX-512F and a multiple of 16; the sizes are checked above.
    unsafe {
        match wide {
            true => avx512::plane_stride2(split, [ho, wo], k, bias, out),
            false => avx2::plane_stride2(split, [ho, wo], k, bias, out),
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    /// 16 values from `p`, the lanes outside `mask` zero and not read.
    ///
    /// # Safety
    /// AVX-512F; the lanes in `mask` are readable.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn load(mask: __mmask16, p: *const f32) -> __m512 {
        // SAFETY: the caller's.
        unsafe { _mm512_maskz_loadu_ps(mask, p) }
    }

    /// A broadcast 3x3 kernel.
    struct Kernel([__m512; 9]);

    impl Kernel {
        #[target_feature(enable = "avx512f")]
        fn new(k: &[f32]) -> Self {
            Self(std::array::from_fn(|i| _mm512_set1_ps(k[i])))
        }

        /// `acc` plus kernel row `ky` times the three windows.
        #[target_feature(enable = "avx512f")]
        #[inline]
        fn taps(&self, acc: __m512, ky: usize, [l, m, r]: [__m512; 3]) -> __m512 {
            let k = &self.0[3 * ky..3 * ky + 3];
            _mm512_fmadd_ps(
                k[2],
                r,
                _mm512_fmadd_ps(k[1], m, _mm512_fmadd_ps(k[0], l, acc)),
            )
        }
    }

    /// The stride-1 plane in 16-column strips, as `avx2::plane`.
    ///
    /// # Safety
    /// AVX-512F; `w` a multiple of 16; `x` and `out` hold `h * w` values, `k` nine.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn plane(x: &[f32], [h, w]: [usize; 2], k: &[f32], bias: f32, out: &mut [f32]) {
        let (kv, b) = (Kernel::new(k), _mm512_set1_ps(bias));
        let taps = |acc, ky, v| kv.taps(acc, ky, v);
        let (xp, op) = (x.as_ptr(), out.as_mut_ptr());
        for c in (0..w).step_by(16) {
            // The windows one column left and right: at the plane's edges the lane outside
            // is masked off (zero, and not read).
            let left: __mmask16 = if c == 0 { 0xfffe } else { 0xffff };
            let right: __mmask16 = if c + 16 == w { 0x7fff } else { 0xffff };
            // SAFETY: row r's columns c - 1 .. c + 17 less the masked lanes are in `x`; the
            // stores write columns c .. c + 16 of rows below h.
            unsafe {
                let windows = |r: usize| {
                    let p = xp.wrapping_add(r * w + c);
                    [
                        load(left, p.wrapping_sub(1)),
                        load(0xffff, p),
                        load(right, p.wrapping_add(1)),
                    ]
                };
                let store =
                    |r: usize, v: __m512| _mm512_mask_storeu_ps(op.add(r * w + c), 0xffff, v);
                // Before input row r: output row r - 1 without its bottom taps, and output
                // row r with its top taps only.
                let (mut before, mut at) = (b, b);
                for r in 0..h {
                    let v = windows(r);
                    if r > 0 {
                        store(r - 1, taps(before, 2, v));
                    }
                    before = taps(at, 1, v);
                    at = taps(b, 0, v);
                }
                store(h - 1, before);
            }
        }
    }

    /// The stride-2 plane in 16-column strips, as `avx2::plane_stride2`.
    ///
    /// # Safety
    /// AVX-512F; `wo` a multiple of 16; `split` holds `(2 ho + 1) (2 wo + 1)` values, `out`
    /// `ho wo`, `k` nine.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn plane_stride2(
        split: &[f32],
        [ho, wo]: [usize; 2],
        k: &[f32],
        bias: f32,
        out: &mut [f32],
    ) {
        let (kv, b) = (Kernel::new(k), _mm512_set1_ps(bias));
        let taps = |acc, ky, v| kv.taps(acc, ky, v);
        let s = 2 * wo + 1;
        let (xp, op) = (split.as_ptr(), out.as_mut_ptr());
        for c in (0..wo).step_by(16) {
            // SAFETY: split row r < 2 ho + 1 holds even columns c .. c + 17 <= wo + 1 and odd
            // columns c .. c + 16 <= wo; the stores write columns c .. c + 16 of rows below ho.
            unsafe {
                let windows = |r: usize| {
                    let p = xp.add(r * s + c);
                    [
                        load(0xffff, p),
                        load(0xffff, p.add(wo + 1)),
                        load(0xffff, p.add(1)),
                    ]
                };
                let mut top = windows(0);
                for y in 0..ho {
                    let (middle, bottom) = (windows(2 * y + 1), windows(2 * y + 2));
                    let v = taps(taps(taps(b, 0, top), 1, middle), 2, bottom);
                    _mm512_mask_storeu_ps(op.add(y * wo + c), 0xffff, v);
                    top = bottom;
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// # Safety
    /// AVX2 and FMA; `w` a multiple of 8; `x` and `out` hold `h * w` values, `k` nine.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn plane(x: &[f32], [h, w]: [usize; 2], k: &[f32], bias: f32, out: &mut [f32]) {
        let s = Strips {
            x: x.as_ptr(),
            out: out.as_mut_ptr(),
            h,
            w,
            k: std::array::from_fn(|i| _mm256_set1_ps(k[i])),
            bias: _mm256_set1_ps(bias),
        };
        // SAFETY (each strip): columns `c .. c + 8 <= w`.
        unsafe {
            if w == 8 {
                s.strip::<true, true>(0);
                return;
            }
            s.strip::<true, false>(0);
            for c in (8..w - 8).step_by(8) {
                s.strip::<false, false>(c);
            }
            s.strip::<false, true>(w - 8);
        }
    }

    /// # Safety
    /// AVX2 and FMA; `wo` a multiple of 8; `split` holds `(2 ho + 1) (2 wo + 1)` values,
    /// `out` `ho wo`, `k` nine.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn plane_stride2(
        split: &[f32],
        [ho, wo]: [usize; 2],
        k: &[f32],
        bias: f32,
        out: &mut [f32],
    ) {
        let all = _mm256_set1_epi32(-1);
        let kv: [__m256; 9] = std::array::from_fn(|i| _mm256_set1_ps(k[i]));
        let b = _mm256_set1_ps(bias);
        let s = 2 * wo + 1;
        let (xp, op) = (split.as_ptr(), out.as_mut_ptr());
        for c in (0..wo).step_by(8) {
            // SAFETY: split row r < 2 ho + 1 holds even columns c .. c + 9 <= wo + 1 and odd
            // columns c .. c + 8 <= wo; the stores write columns c .. c + 8 of rows below ho.
            unsafe {
                // Split row r's windows for kernel columns 0, 1, 2: even column x, odd
                // column x, even column x + 1 of the outputs x = c .. c + 8.
                let windows = |r: usize| {
                    let p = xp.add(r * s + c);
                    [
                        _mm256_maskload_ps(p, all),
                        _mm256_maskload_ps(p.add(wo + 1), all),
                        _mm256_maskload_ps(p.add(1), all),
                    ]
                };
                let taps = |acc: __m256, ky: usize, [l, m, r]: [__m256; 3]| {
                    let k = &kv[3 * ky..3 * ky + 3];
                    _mm256_fmadd_ps(
                        k[2],
                        r,
                        _mm256_fmadd_ps(k[1], m, _mm256_fmadd_ps(k[0], l, acc)),
                    )
                };
                let mut top = windows(0);
                for y in 0..ho {
                    let (middle, bottom) = (windows(2 * y + 1), windows(2 * y + 2));
                    let v = taps(taps(taps(b, 0, top), 1, middle), 2, bottom);
                    _mm256_maskstore_ps(op.add(y * wo + c), all, v);
                    top = bottom;
                }
            }
        }
    }

    /// One plane's pointers, sizes and broadcast kernel.
    struct Strips {
        x: *const f32,
        out: *mut f32,
        h: usize,
        w: usize,
        k: [__m256; 9],
        bias: __m256,
    }

    impl Strips {
        /// Eight values of `x` from row `r`, column `c` (plain loads: the masked load with
        /// a mask in a register, which the first and last strips would need, made the
        /// kernel twice as slow as the row-by-row one on AMD Zen 1).
        ///
        /// # Safety
        /// Columns `c .. c + 8` of row `r` are in `x`.
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        unsafe fn load(&self, r: usize, c: usize) -> __m256 {
            // SAFETY: the caller's bounds; the all-set mask becomes a plain load.
            unsafe { _mm256_maskload_ps(self.x.add(r * self.w + c), _mm256_set1_epi32(-1)) }
        }

        /// Row `r`'s windows one column left, in place and one column right of the strip
        /// at `c`; at the plane's edges (`LEFT`: `c` is 0, `RIGHT`: `c + 8` is `w`) the
        /// column outside reads as zero, the window shifted from the one in place.
        ///
        /// # Safety
        /// As [`Self::load`] for columns `c - 1 .. c + 9` less the edges.
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        unsafe fn windows<const LEFT: bool, const RIGHT: bool>(
            &self,
            r: usize,
            c: usize,
        ) -> [__m256; 3] {
            // SAFETY: the caller's bounds.
            unsafe {
                let m = self.load(r, c);
                let l = if LEFT {
                    let shifted =
                        _mm256_permutevar8x32_ps(m, _mm256_setr_epi32(0, 0, 1, 2, 3, 4, 5, 6));
                    _mm256_blend_ps::<0b0000_0001>(shifted, _mm256_setzero_ps())
                } else {
                    self.load(r, c - 1)
                };
                let rt = if RIGHT {
                    let shifted =
                        _mm256_permutevar8x32_ps(m, _mm256_setr_epi32(1, 2, 3, 4, 5, 6, 7, 7));
                    _mm256_blend_ps::<0b1000_0000>(shifted, _mm256_setzero_ps())
                } else {
                    self.load(r, c + 1)
                };
                [l, m, rt]
            }
        }

        /// `acc` plus kernel row `ky` times the three windows.
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        fn taps(&self, acc: __m256, ky: usize, [l, m, r]: [__m256; 3]) -> __m256 {
            let k = &self.k[3 * ky..3 * ky + 3];
            _mm256_fmadd_ps(
                k[2],
                r,
                _mm256_fmadd_ps(k[1], m, _mm256_fmadd_ps(k[0], l, acc)),
            )
        }

        /// The strip at column `c`, down every row: each input row added into the output
        /// rows it reaches.
        ///
        /// # Safety
        /// `h > 0`, `c + 8 <= w`, `c` a multiple of 8; `LEFT` exactly when `c` is 0, `RIGHT`
        /// exactly when `c + 8` is `w`.
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        unsafe fn strip<const LEFT: bool, const RIGHT: bool>(&self, c: usize) {
            let b = self.bias;
            // SAFETY: the loads and stores are of columns `c .. c + 8` of rows below `h`.
            unsafe {
                let store = |r: usize, v: __m256| {
                    _mm256_maskstore_ps(self.out.add(r * self.w + c), _mm256_set1_epi32(-1), v)
                };
                // Before input row r: output row r - 1 without its bottom taps, and output
                // row r with its top taps only.
                let (mut before, mut at) = (b, b);
                for r in 0..self.h {
                    let v = self.windows::<LEFT, RIGHT>(r, c);
                    if r > 0 {
                        store(r - 1, self.taps(before, 2, v));
                    }
                    before = self.taps(at, 1, v);
                    at = self.taps(b, 0, v);
                }
                // The last row has no row below it.
                store(self.h - 1, before);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The strip widths to test for planes `w` wide: 8 columns, and 16 where the AVX-512
    /// strips take them (saying so where the CPU has no AVX-512).
    fn strips(w: usize) -> Vec<bool> {
        if wide(w) {
            vec![false, true]
        } else {
            if w.is_multiple_of(16) {
                eprintln!("SKIPPED: no AVX-512 here: the 16-column strips are not tested");
            }
            vec![false]
        }
    }

    /// The stride-2 strips against the formula in f64 over planes split by `split_even_odd`:
    /// the network's four stride-2 shapes and one and two output rows, paddings 1 and 0.
    #[test]
    fn stride2_plane_matches_the_formula() {
        if !applies(8) {
            eprintln!("no AVX2 and FMA here: the strip kernel is not tested");
            return;
        }
        let mut rnd = super::super::tests::noise(5);
        for ([h, w], pad) in [
            ([96, 128], 1),
            ([48, 64], 1),
            ([24, 32], 1),
            ([12, 16], 1),
            ([2, 16], 1),
            ([4, 17], 1),
            ([5, 18], 0),
        ] {
            let out_hw: [usize; 2] = std::array::from_fn(|a| ([h, w][a] + 2 * pad - 3) / 2 + 1);
            let [ho, wo] = out_hw;
            if !applies(wo) {
                continue;
            }
            let g = super::super::Plane {
                in_hw: [h, w],
                out_hw,
                kernel: [3, 3],
                stride: [2, 2],
                pad: [pad, pad],
            };
            let x: Vec<f32> = (0..h * w).map(|_| rnd()).collect();
            let k: Vec<f32> = (0..9).map(|_| rnd()).collect();
            let bias = rnd();
            let mut split = vec![0.0; g.split_len()];
            super::super::split_even_odd(&g, &x, &mut split);
            for wide in strips(wo) {
                let mut out = vec![f32::NAN; ho * wo];
                plane_stride2_with(&split, out_hw, &k, bias, &mut out, wide);
                for y in 0..ho {
                    for c in 0..wo {
                        let mut want = bias as f64;
                        for (t, &kt) in k.iter().enumerate() {
                            let iy = (2 * y + t / 3) as isize - pad as isize;
                            let ix = (2 * c + t % 3) as isize - pad as isize;
                            if (0..h as isize).contains(&iy) && (0..w as isize).contains(&ix) {
                                want += kt as f64 * x[iy as usize * w + ix as usize] as f64;
                            }
                        }
                        let got = out[y * wo + c] as f64;
                        assert!(
                            (got - want).abs() < 1e-5,
                            "{h}x{w} pad {pad}, wide {wide}, at ({y}, {c}): {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    /// Every output against the zero-padded formula in f64, for the network's plane sizes
    /// and for one and two rows.
    #[test]
    fn plane_matches_the_formula() {
        if !applies(8) {
            eprintln!("no AVX2 and FMA here: the strip kernel is not tested");
            return;
        }
        let mut rnd = super::super::tests::noise(3);
        for [h, w] in [
            [48, 64],
            [24, 32],
            [12, 16],
            [6, 8],
            [1, 8],
            [2, 16],
            [5, 24],
        ] {
            let x: Vec<f32> = (0..h * w).map(|_| rnd()).collect();
            let k: Vec<f32> = (0..9).map(|_| rnd()).collect();
            let bias = rnd();
            for wide in strips(w) {
                let mut out = vec![f32::NAN; h * w];
                plane_with(&x, [h, w], &k, bias, &mut out, wide);
                let at = |y: isize, c: isize| {
                    let inside = (0..h as isize).contains(&y) && (0..w as isize).contains(&c);
                    if inside {
                        x[y as usize * w + c as usize] as f64
                    } else {
                        0.0
                    }
                };
                for y in 0..h {
                    for c in 0..w {
                        let mut want = bias as f64;
                        for (t, &kt) in k.iter().enumerate() {
                            let (dy, dx) = ((t / 3) as isize - 1, (t % 3) as isize - 1);
                            want += kt as f64 * at(y as isize + dy, c as isize + dx);
                        }
                        let got = out[y * w + c] as f64;
                        assert!(
                            (got - want).abs() < 1e-5,
                            "{h}x{w}, wide {wide}, at ({y}, {c}): {got} vs {want}"
                        );
                    }
                }
            }
        }
    }
}
