//! Evaluation of the rewritten operators: per-plane loops, the depthwise, stem, resize and
//! pooling kernels in plain Rust (the AVX2 / AVX-512 variants live in their own modules).

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;

use super::*;

/// [C, H, W] of an NCHW or CHW value.
pub(crate) fn chw(v: &TValue) -> [usize; 3] {
    let s = v.shape();
    let r = s.len();
    [s[r - 3], s[r - 2], s[r - 1]]
}

/// Outputs at or above which a kernel splits its planes over rayon's threads.
pub(crate) const PARALLEL_MIN_OUTPUTS: usize = 32 * 1024;

/// Parts per thread of a node split over the pool. In the two halves, the tail's thread
/// takes the head's parts only between its own nodes: with one part per thread, the head's
/// thread had mostly done both before the other was free; with eight, it finds some left
/// (a shorter pipeline period; 4 and 16 parts did no better: hmdkit's docs/benchmarks.md).
pub(crate) const PARTS_PER_THREAD: usize = 8;

/// Run `f(scratch, channel, input plane, output plane)` over every channel plane of `input`;
/// the output has the input's shape with the last two axes set to `out_hw`. Planes are
/// filled as [`fill_planes`] fills them.
pub(crate) fn per_plane<S>(
    input: &TValue,
    out_hw: [usize; 2],
    parallel: bool,
    scratch: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize, &[f32], &mut [f32]) + Sync,
) -> TractResult<TVec<TValue>> {
    let [c, h, w] = chw(input);
    let x = plain_f32(input)?;
    let mut shape: TVec<usize> = input.shape().into();
    let r = shape.len();
    shape[r - 2] = out_hw[0];
    shape[r - 1] = out_hw[1];
    fill_planes(&shape, parallel, scratch, |s, p, o| {
        f(s, p % c, &x[p * h * w..(p + 1) * h * w], o)
    })
}

/// A new f32 tensor of `shape` whose planes (the last two axes) are written by
/// `f(scratch, plane index, plane)`. With `parallel`, large outputs are cut into
/// [`PARTS_PER_THREAD`] groups of planes per rayon thread, each with its own `scratch()`;
/// every plane is computed the same way either way.
pub(crate) fn fill_planes<S>(
    shape: &[usize],
    parallel: bool,
    scratch: impl Fn() -> S + Sync,
    f: impl Fn(&mut S, usize, &mut [f32]) + Sync,
) -> TractResult<TVec<TValue>> {
    use rayon::prelude::*;
    let r = shape.len();
    let out_len = shape[r - 2] * shape[r - 1];
    // SAFETY: f32 has no invalid bit patterns, and every kernel writes every value of its
    // output plane before anything reads it (the unit tests fill planes with NaN first, or
    // check every output value against the formula).
    let mut out = unsafe { Tensor::uninitialized::<f32>(shape)? };
    {
        let mut view = out.try_as_plain_ram_mut()?;
        let o = view.as_slice_mut::<f32>()?;
        let planes = o.len() / out_len.max(1);
        let group = |first: usize, og: &mut [f32]| {
            let mut s = scratch();
            for (i, o) in og.chunks_exact_mut(out_len).enumerate() {
                f(&mut s, first + i, o);
            }
        };
        let threads = rayon::current_num_threads();
        if parallel && threads > 1 && planes > 1 && o.len() >= PARALLEL_MIN_OUTPUTS {
            let per = planes.div_ceil(threads * PARTS_PER_THREAD);
            o.par_chunks_mut(per * out_len)
                .enumerate()
                .for_each(|(g, og)| group(g * per, og));
        } else {
            group(0, o);
        }
    }
    Ok(tvec!(out.into_tvalue()))
}

impl DepthwiseConv {
    /// Its planes' geometry over inputs `in_hw`.
    pub(crate) fn geometry(&self, in_hw: [usize; 2]) -> Plane {
        Plane {
            in_hw,
            out_hw: self.output_hw,
            kernel: self.kernel,
            stride: self.stride,
            pad: self.pad_before,
        }
    }

    /// Channel `c`'s plane `x` into `o`, with the node's kernel and bias inputs.
    pub(crate) fn channel(
        &self,
        g: &Plane,
        [kernel, bias]: [&[f32]; 2],
        c: usize,
        x: &[f32],
        o: &mut [f32],
        padded: &mut Vec<f32>,
    ) {
        let taps = self.kernel[0] * self.kernel[1];
        let b = if bias.len() == 1 { bias[0] } else { bias[c] };
        depthwise_plane(g, x, &kernel[c * taps..(c + 1) * taps], b, o, padded);
    }
}

impl EvalOp for DepthwiseConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let [_, h, w] = chw(&inputs[0]);
        let weights = [plain_f32(&inputs[1])?, plain_f32(&inputs[2])?];
        let g = self.geometry([h, w]);
        per_plane(
            &inputs[0],
            self.output_hw,
            self.parallel,
            Vec::new,
            |padded, c, x, o| self.channel(&g, weights, c, x, o, padded),
        )
    }
}

impl EvalOp for ResizeDepthwiseConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let [_, h, w] = chw(&inputs[0]);
        let [hr, wr] = self.resize.output_hw;
        let (xs, ys) = self.resize.taps([h, w]);
        let weights = [plain_f32(&inputs[1])?, plain_f32(&inputs[2])?];
        let g = self.conv.geometry([hr, wr]);
        // Per thread: the resize's rows and plane, the convolution's padded copy.
        let scratch = || (vec![0f32; h * wr], vec![0f32; hr * wr], Vec::new());
        per_plane(
            &inputs[0],
            self.conv.output_hw,
            self.conv.parallel,
            scratch,
            |(rows, resized, padded), c, x, o| {
                resize_plane(&xs, &ys, rows, x, resized);
                self.conv.channel(&g, weights, c, resized, o, padded);
            },
        )
    }
}

/// The geometry of one depthwise plane.
pub(crate) struct Plane {
    pub(crate) in_hw: [usize; 2],
    pub(crate) out_hw: [usize; 2],
    pub(crate) kernel: [usize; 2],
    pub(crate) stride: [usize; 2],
    pub(crate) pad: [usize; 2],
}

/// Output columns `x` with `0 <= x * stride + k - pad < len`.
pub(crate) fn valid_range(
    k: usize,
    pad: usize,
    stride: usize,
    len: usize,
    out_len: usize,
) -> (usize, usize) {
    let lo = pad.saturating_sub(k).div_ceil(stride);
    let hi = if len + pad > k {
        ((len + pad - k - 1) / stride + 1).min(out_len)
    } else {
        0
    };
    (lo, hi.max(lo))
}

/// One output row of a 3x3 kernel, `out[i] = bias + sum of k * tap[i]` over the nine taps
/// (three shifted windows of each of three rows), eight outputs at a time. A macro, not a
/// function: a helper taking the nine windows as an array measured 1.5-1.8 times slower (it
/// lost vectorisation). The eight-wide blocks are written out because the compiler's own
/// vector loop took 32 values per turn (four vectors), so rows shorter than 32 (EventEgo3D++'s
/// 6x8 to 24x32 planes, and the last values of a 64-wide row) ran one value at a time. A row
/// of 8 or more ends with a block that overlaps the one before (the same values written
/// again); a shorter row is summed one value at a time.
macro_rules! row_sum_3x3 {
    // The nine-tap sum of output `i` (slices), or of lane `i` of a block (arrays).
    (@sum $i:expr, [$($k:ident),+], [$($t:ident),+]) => {{
        let [k0, k1, k2, k3, k4, k5, k6, k7, k8] = [$($k),+];
        let [a0, a1, a2, b0, b1, b2, c0, c1, c2] = [$($t),+];
        let i = $i;
        (k0 * a0[i] + k1 * a1[i] + k2 * a2[i])
            + (k3 * b0[i] + k4 * b1[i] + k5 * b2[i])
            + (k6 * c0[i] + k7 * c1[i] + k8 * c2[i])
    }};
    // Every output of `out` one after another, through `store`.
    (@each $out:expr, [$($k:ident),+], [$($t:ident),+], |$d:ident, $sum:ident| $store:expr) => {{
        for (i, $d) in $out.iter_mut().enumerate() {
            let $sum = row_sum_3x3!(@sum i, [$($k),+], [$($t),+]);
            $store;
        }
    }};
    (@block $i:expr, $out:expr, [$($k:ident),+], [$($t:ident),+], |$d:ident, $sum:ident| $store:expr) => {{
        let i = $i;
        let o: &mut [f32; 8] = (&mut $out[i..i + 8]).try_into().unwrap();
        let w = |t: &[f32]| -> [f32; 8] { t[i..i + 8].try_into().unwrap() };
        let [a0, a1, a2, b0, b1, b2, c0, c1, c2] = [$(w($t)),+];
        for l in 0..8 {
            let $sum = row_sum_3x3!(@sum l, [$($k),+], [a0, a1, a2, b0, b1, b2, c0, c1, c2]);
            let $d = &mut o[l];
            $store;
        }
    }};
    ($out:expr, $bias:expr, [$($k:ident),+], [$($t:ident),+]) => {{
        let out = &mut $out[..];
        let n = out.len();
        let mut i = 0;
        while i + 8 <= n {
            row_sum_3x3!(@block i, out, [$($k),+], [$($t),+], |d, sum| *d = $bias + sum);
            i += 8;
        }
        if i < n {
            if n >= 8 {
                row_sum_3x3!(@block n - 8, out, [$($k),+], [$($t),+], |d, sum| *d = $bias + sum);
            } else {
                row_sum_3x3!(@each out, [$($k),+], [$($t),+], |d, sum| *d = $bias + sum);
            }
        }
    }};
    // The same sum added onto `out`, in the compiler's own vector loop (written as blocks of
    // eight it made the stem kernel, the one user, slower: 0.45 -> 0.57 ms per step).
    (+= $out:expr, [$($k:ident),+], [$($t:ident),+]) => {{
        row_sum_3x3!(@each $out, [$($k),+], [$($t),+], |d, sum| *d += sum);
    }};
}

/// 3x3, stride 1, padding 1 (output as large as the input, width >= 2): straight from the
/// input rows, a row of zeros above the first and below the last, the two edge columns apart.
#[inline(always)]
pub(crate) fn depthwise3x3_same_impl(
    g: &Plane,
    x: &[f32],
    k: &[f32],
    bias: f32,
    out: &mut [f32],
    zeros: &mut Vec<f32>,
) {
    let [h, w] = g.in_hw;
    zeros.clear();
    zeros.resize(w, 0.0);
    let [k0, k1, k2, k3, k4, k5, k6, k7, k8] =
        [k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8]];
    let row = |r: usize| &x[r * w..(r + 1) * w];
    for (y, o) in out.chunks_exact_mut(w).enumerate() {
        let r0 = if y > 0 { row(y - 1) } else { &zeros[..] };
        let r1 = row(y);
        let r2 = if y + 1 < h { row(y + 1) } else { &zeros[..] };
        let n = w - 2;
        let (a0, a1, a2) = (&r0[..n], &r0[1..n + 1], &r0[2..n + 2]);
        let (b0, b1, b2) = (&r1[..n], &r1[1..n + 1], &r1[2..n + 2]);
        let (c0, c1, c2) = (&r2[..n], &r2[1..n + 1], &r2[2..n + 2]);
        row_sum_3x3!(
            o[1..n + 1],
            bias,
            [k0, k1, k2, k3, k4, k5, k6, k7, k8],
            [a0, a1, a2, b0, b1, b2, c0, c1, c2]
        );
        o[0] = bias
            + (k1 * r0[0] + k2 * r0[1])
            + (k4 * r1[0] + k5 * r1[1])
            + (k7 * r2[0] + k8 * r2[1]);
        o[w - 1] = bias
            + (k0 * r0[w - 2] + k1 * r0[w - 1])
            + (k3 * r1[w - 2] + k4 * r1[w - 1])
            + (k6 * r2[w - 2] + k7 * r2[w - 1]);
    }
}

/// 3x3, stride 1: one pass per output row over three rows of the zero-padded plane.
#[inline(always)]
pub(crate) fn depthwise3x3_plane_impl(
    g: &Plane,
    x: &[f32],
    k: &[f32],
    bias: f32,
    out: &mut [f32],
    padded: &mut Vec<f32>,
) {
    let w = g.in_hw[1];
    let [ho, wo] = g.out_hw;
    let (ph, pw) = (ho + 2, wo + 2);
    padded.clear();
    padded.resize(ph * pw, 0.0);
    for (r, row) in x.chunks_exact(w).enumerate() {
        // Rows and columns beyond the output's reach are left out.
        let pr = r + g.pad[0];
        if pr < ph {
            let n = w.min(pw - g.pad[1]);
            padded[pr * pw + g.pad[1]..pr * pw + g.pad[1] + n].copy_from_slice(&row[..n]);
        }
    }
    let [k0, k1, k2, k3, k4, k5, k6, k7, k8] =
        [k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8]];
    for (y, o) in out.chunks_exact_mut(wo).enumerate() {
        let r0 = &padded[y * pw..(y + 1) * pw];
        let r1 = &padded[(y + 1) * pw..(y + 2) * pw];
        let r2 = &padded[(y + 2) * pw..(y + 3) * pw];
        let (a0, a1, a2) = (&r0[..wo], &r0[1..wo + 1], &r0[2..wo + 2]);
        let (b0, b1, b2) = (&r1[..wo], &r1[1..wo + 1], &r1[2..wo + 2]);
        let (c0, c1, c2) = (&r2[..wo], &r2[1..wo + 1], &r2[2..wo + 2]);
        row_sum_3x3!(
            o,
            bias,
            [k0, k1, k2, k3, k4, k5, k6, k7, k8],
            [a0, a1, a2, b0, b1, b2, c0, c1, c2]
        );
    }
}

#[inline(always)]
pub(crate) fn depthwise_plane_impl(g: &Plane, x: &[f32], k: &[f32], bias: f32, out: &mut [f32]) {
    let [h, w] = g.in_hw;
    let [ho, wo] = g.out_hw;
    let [kh, kw] = g.kernel;
    out.fill(bias);
    // Per kernel column: the output columns it reaches and the input column of the first.
    let mut cols = [(0usize, 0usize, 0usize); 16];
    for (kx, c) in cols.iter_mut().enumerate().take(kw) {
        let (lo, hi) = valid_range(kx, g.pad[1], g.stride[1], w, wo);
        *c = (lo, hi, (lo * g.stride[1] + kx).saturating_sub(g.pad[1]));
    }
    for y in 0..ho {
        let orow = &mut out[y * wo..(y + 1) * wo];
        for ky in 0..kh {
            let iy = y * g.stride[0] + ky;
            if iy < g.pad[0] || iy - g.pad[0] >= h {
                continue;
            }
            let irow = &x[(iy - g.pad[0]) * w..(iy - g.pad[0] + 1) * w];
            let taps = &k[ky * kw..(ky + 1) * kw];
            for (&wgt, &(lo, hi, first)) in taps.iter().zip(&cols[..kw]) {
                if lo >= hi {
                    continue;
                }
                if g.stride[1] == 1 {
                    for (o, i) in orow[lo..hi].iter_mut().zip(&irow[first..first + hi - lo]) {
                        *o += wgt * i;
                    }
                } else {
                    for (o, i) in orow[lo..hi]
                        .iter_mut()
                        .zip(irow[first..].iter().step_by(g.stride[1]))
                    {
                        *o += wgt * i;
                    }
                }
            }
        }
    }
}

/// 3x3, stride 2 in both axes: the zero-padded rows split into even and odd columns, so
/// that each output row is one pass over contiguous slices.
#[inline(always)]
pub(crate) fn depthwise3x3_stride2_impl(
    g: &Plane,
    x: &[f32],
    k: &[f32],
    bias: f32,
    out: &mut [f32],
    padded: &mut Vec<f32>,
) {
    padded.clear();
    padded.resize(g.split_len(), 0.0);
    split_even_odd(g, x, padded);
    if depthwise3x3::applies(g.out_hw[1]) {
        depthwise3x3::plane_stride2(padded, g.out_hw, k, bias, out)
    } else {
        rows_stride2::<false>(g, padded, k, bias, out);
    }
}

impl Plane {
    /// For a stride-2 kernel: the zero-padded rows and columns the outputs read.
    pub(crate) fn padded_hw(&self) -> [usize; 2] {
        let [ho, wo] = self.out_hw;
        [2 * (ho - 1) + self.kernel[0], 2 * (wo - 1) + self.kernel[1]]
    }

    /// Values of a plane split by [`split_even_odd`].
    pub(crate) fn split_len(&self) -> usize {
        let [ph, pw] = self.padded_hw();
        ph * pw
    }
}

/// The zero-padded rows of plane `x` for a stride-2 kernel (`Plane::padded_hw`), each stored
/// as its even columns then its odd columns, into `padded` (zeros, `Plane::split_len`
/// values). A 3x3 kernel's rows hold wo + 1 even and wo odd columns, a 4x4 kernel's wo + 1
/// of each.
#[inline(always)]
pub(crate) fn split_even_odd(g: &Plane, x: &[f32], padded: &mut [f32]) {
    let [h, w] = g.in_hw;
    let [ph, pw] = g.padded_hw();
    let stride = pw;
    assert_eq!(padded.len(), ph * stride, "split plane of {:?}", g.out_hw);
    for r in 0..ph {
        let Some(ir) = r.checked_sub(g.pad[0]).filter(|&ir| ir < h) else {
            continue;
        };
        let src = &x[ir * w..(ir + 1) * w];
        let (even, odd) = padded[r * stride..(r + 1) * stride].split_at_mut(pw.div_ceil(2));
        // Input column i lands in padded column i + pad: even columns in `even`, odd in `odd`.
        let n = w.min(pw - g.pad[1]);
        let p = g.pad[1];
        let (first, second) = if p.is_multiple_of(2) {
            (&mut even[p / 2..], &mut odd[p / 2..])
        } else {
            (&mut odd[p / 2..], &mut even[p / 2 + 1..])
        };
        // The pairs first (a loop the compiler vectorises), then the last column of an odd
        // width; with an even padding `second` is one shorter than `first`.
        let pairs = n / 2;
        for ((pair, f), s) in src[..2 * pairs]
            .chunks_exact(2)
            .zip(&mut first[..pairs])
            .zip(&mut second[..pairs])
        {
            *f = pair[0];
            *s = pair[1];
        }
        if n % 2 == 1 {
            first[pairs] = src[n - 1];
        }
    }
}

/// The output rows of a 3x3 stride-2 kernel `k` over `padded` from [`split_even_odd`]:
/// `bias + taps` into `out`, or with `ADD` onto what `out` holds.
#[inline(always)]
pub(crate) fn rows_stride2<const ADD: bool>(
    g: &Plane,
    padded: &[f32],
    k: &[f32],
    bias: f32,
    out: &mut [f32],
) {
    let wo = g.out_hw[1];
    let stride = 2 * wo + 1;
    let [k0, k1, k2, k3, k4, k5, k6, k7, k8] =
        [k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7], k[8]];
    let row = |r: usize| {
        let (e, o) = padded[r * stride..(r + 1) * stride].split_at(wo + 1);
        (&e[..wo], &o[..wo], &e[1..wo + 1])
    };
    for (y, o) in out.chunks_exact_mut(wo).enumerate() {
        let (a0, a1, a2) = row(2 * y);
        let (b0, b1, b2) = row(2 * y + 1);
        let (c0, c1, c2) = row(2 * y + 2);
        if ADD {
            row_sum_3x3!(
                += o,
                [k0, k1, k2, k3, k4, k5, k6, k7, k8],
                [a0, a1, a2, b0, b1, b2, c0, c1, c2]
            );
        } else {
            row_sum_3x3!(
                o,
                bias,
                [k0, k1, k2, k3, k4, k5, k6, k7, k8],
                [a0, a1, a2, b0, b1, b2, c0, c1, c2]
            );
        }
    }
}

#[inline(always)]
pub(crate) fn depthwise_any(
    g: &Plane,
    x: &[f32],
    k: &[f32],
    bias: f32,
    out: &mut [f32],
    padded: &mut Vec<f32>,
) {
    // Rows of 8 to 9 values go through the padded copy, where they are one block of eight
    // (straight from the input, their 6 or 7 inner values would be summed one at a time).
    let same = g.out_hw == g.in_hw && g.pad == [1, 1] && g.in_hw[1] >= 10;
    let strips = g.out_hw == g.in_hw && g.pad == [1, 1] && depthwise3x3::applies(g.in_hw[1]);
    if g.kernel == [3, 3] && g.stride == [1, 1] && strips {
        depthwise3x3::plane(x, g.in_hw, k, bias, out)
    } else if g.kernel == [3, 3] && g.stride == [1, 1] && same {
        depthwise3x3_same_impl(g, x, k, bias, out, padded)
    } else if g.kernel == [3, 3] && g.stride == [1, 1] && g.pad[0] <= 2 && g.pad[1] <= 2 {
        depthwise3x3_plane_impl(g, x, k, bias, out, padded)
    } else if g.kernel == [3, 3] && g.stride == [2, 2] && g.pad[0] <= 2 && g.pad[1] <= 2 {
        depthwise3x3_stride2_impl(g, x, k, bias, out, padded)
    } else {
        depthwise_plane_impl(g, x, k, bias, out)
    }
}

/// One depthwise plane; `padded` is scratch reused between calls.
///
/// This and the other per-plane kernels are compiled twice, for baseline x86-64 and for
/// AVX2, and pick at run time: AVX2's vectors hold eight lanes, baseline's four.
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub(crate) fn depthwise_plane(
    g: &Plane,
    x: &[f32],
    k: &[f32],
    bias: f32,
    out: &mut [f32],
    padded: &mut Vec<f32>,
) {
    depthwise_any(g, x, k, bias, out, padded)
}

/// `x = x * slope where 0 > x`: the select of tract-onnx's expansion (NaN and -0 stay).
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub(crate) fn prelu_in_place(values: &mut [f32], slope: f32) {
    for v in values {
        let scaled = *v * slope;
        *v = if 0.0 > *v { scaled } else { *v };
    }
}

impl EvalOp for StemConv3x3S2 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let [c, h, w] = chw(&inputs[0]);
        let x = plain_f32(&inputs[0])?;
        let kernel = plain_f32(&inputs[1])?;
        let bias = plain_f32(&inputs[2])?;
        let o = inputs[1].shape()[0];
        let g = Plane {
            in_hw: [h, w],
            out_hw: self.output_hw,
            kernel: [3, 3],
            stride: [2, 2],
            pad: self.pad_before,
        };
        let [ho, wo] = self.output_hw;
        // Each input plane padded and split into even and odd columns once, for every
        // output channel.
        let plane = g.split_len();
        let mut split = vec![0f32; c * plane];
        for (p, x) in split.chunks_exact_mut(plane).zip(x.chunks_exact(h * w)) {
            split_even_odd(&g, x, p);
        }
        let shape = [1, o, ho, wo];
        // The first input channel's pass writes the whole plane, the others add to it.
        fill_planes(
            &shape,
            self.parallel,
            || (),
            |_, co, op| {
                let b = if bias.len() == 1 { bias[0] } else { bias[co] };
                let k = &kernel[co * c * 9..(co + 1) * c * 9];
                stem_plane(&g, &split, plane, k, b, op);
            },
        )
    }
}

/// One output plane of [`StemConv3x3S2`]: the first input channel's taps with the bias,
/// then each other channel's added.
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub(crate) fn stem_plane(
    g: &Plane,
    split: &[f32],
    plane: usize,
    k: &[f32],
    bias: f32,
    out: &mut [f32],
) {
    for (ci, p) in split.chunks_exact(plane).enumerate() {
        let k = &k[ci * 9..(ci + 1) * 9];
        match ci {
            0 => rows_stride2::<false>(g, p, k, bias, out),
            _ => rows_stride2::<true>(g, p, k, 0.0, out),
        }
    }
}

impl SpatialLinearResize {
    /// The column and row taps from planes `[h, w]`.
    pub(crate) fn taps(&self, [h, w]: [usize; 2]) -> (ColumnTaps, Vec<(usize, usize, f32)>) {
        let [ho, wo] = self.output_hw;
        let xs = ColumnTaps::new(linear_taps(&self.coord, w, wo), w);
        (xs, linear_taps(&self.coord, h, ho))
    }
}

impl EvalOp for SpatialLinearResize {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let [_, h, w] = chw(&inputs[0]);
        let (xs, ys) = self.taps([h, w]);
        // Each plane: every input row interpolated horizontally once, then rows blended.
        let wo = self.output_hw[1];
        let scratch = || vec![0f32; h * wo];
        per_plane(
            &inputs[0],
            self.output_hw,
            self.parallel,
            scratch,
            |rows, _, x, o| resize_plane(&xs, &ys, rows, x, o),
        )
    }
}

impl EvalOp for MaxPool2x2 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let [_, h, w] = chw(&inputs[0]);
        let (ho, wo) = (h / 2, w / 2);
        per_plane(
            &inputs[0],
            [ho, wo],
            self.parallel,
            || (),
            |_, _, x, o| maxpool_plane(x, w, [ho, wo], o),
        )
    }
}

/// The 2x2 maxima of plane `x` (width `w`) into `o` (`ho` x `wo`).
#[multiversion::multiversion(targets("x86_64+avx2"))]
pub(crate) fn maxpool_plane(x: &[f32], w: usize, [ho, wo]: [usize; 2], o: &mut [f32]) {
    let pair = |a: &[f32], b: &[f32], xo: usize| {
        a[2 * xo]
            .max(a[2 * xo + 1])
            .max(b[2 * xo].max(b[2 * xo + 1]))
    };
    for y in 0..ho {
        let (a, b) = (&x[2 * y * w..], &x[(2 * y + 1) * w..]);
        let row = &mut o[y * wo..(y + 1) * wo];
        // Blocks of eight outputs from sixteen inputs of each row, as fixed-size arrays so
        // that the compiler turns the even/odd picks into vector shuffles (a loop over the
        // row ran one value at a time); the rest one by one.
        let blocks = wo / 8;
        for (i, d) in row[..blocks * 8].chunks_exact_mut(8).enumerate() {
            let a16: &[f32; 16] = a[16 * i..16 * i + 16].try_into().unwrap();
            let b16: &[f32; 16] = b[16 * i..16 * i + 16].try_into().unwrap();
            let d: &mut [f32; 8] = d.try_into().unwrap();
            for (l, d) in d.iter_mut().enumerate() {
                *d = pair(a16, b16, l);
            }
        }
        for (xo, d) in row.iter_mut().enumerate().skip(blocks * 8) {
            *d = pair(a, b, xo);
        }
    }
}
