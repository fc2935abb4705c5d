//! hmdkit's inference kernels, apart from the library so that all of hmdkit's `unsafe` code
//! lives in one crate: the load-time rewrites of the tract graph and their SIMD kernels,
//! the CPU probes that choose them, tract's matrix-product tier ([`mmm_tier`]), the FMA peak
//! probe of the roofline ([`roofline`]), and one libc call ([`platform`]). The `hmdkit`
//! library itself forbids `unsafe`.
//!
//! Load-time rewrites of the tract graph: operators that dominate the EventEgo3D++ network's
//! time in tract 0.23 are replaced by direct f32 kernels that compute the same function
//! (docs/model.md, "Speed").
//!
//! - depthwise convolutions (`Conv` with one input channel per group, NCHW, OIHW kernel),
//! - linear `Resize` of the two spatial axes of an NCHW tensor by integer factors,
//! - 2x2 max pooling with stride 2 and no padding,
//! - PReLU with one slope (tract-onnx's test, product and select, as one node),
//! - 1x1 convolutions to one output channel (tract's `EinSum` `NIHW,I->NOHW`), whose
//!   activations tract would otherwise pack for a matrix-vector product,
//! - every other 1x1 convolution (`EinSum` `NIHW,OI->NOHW`), with the residual sum and ReLU
//!   that follow it (`pointwise`),
//! - dense 3x3 convolutions with stride 1 and padding 1 (`conv3x3`),
//! - dense 3x3 and 4x4 convolutions with stride 2 (`stride2`),
//! - a resize and the depthwise convolution that alone reads it, as one node.
//!
//! Each rewrite checks the node's exact configuration and leaves every other node alone; the
//! results differ from tract's own kernels by float rounding only (summation order), which
//! `tests/infer.rs` bounds against onnxruntime.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::cnn::conv::KernelFormat;
use tract_onnx::tract_core::ops::cnn::{Conv, MaxPool, PaddingSpec};
use tract_onnx::tract_core::ops::nn::DataFormat;
use tract_onnx::tract_core::ops::nn::resize::{CoordTransformer, Interpolator, Resize};

/// How many nodes of each kind [`rewrite`] replaced.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Rewrites {
    pub depthwise: usize,
    pub resize: usize,
    pub maxpool: usize,
    /// PReLUs with one slope, from three nodes to one.
    pub prelu: usize,
    /// Dense 3x3 stride-2 convolutions of few input channels.
    pub stem: usize,
    /// 1x1 convolutions to one output channel.
    pub to_one_channel: usize,
    /// Other 1x1 convolutions, with the residual sums and ReLUs fused into them.
    pub pointwise: usize,
    /// Dense 3x3 convolutions with stride 1 and padding 1.
    pub conv3x3: usize,
    /// Of the PReLUs, those fused into the 3x3 convolution before them.
    pub prelu_in_conv3x3: usize,
    /// Of the resizes, those fused into the depthwise convolution after them.
    pub resize_in_depthwise: usize,
    /// Dense 3x3 and 4x4 convolutions with stride 2 on the tiles.
    pub stride2: usize,
    /// Of those, the ones with the ReLU after them fused in.
    pub relu_in_stride2: usize,
}

impl std::ops::AddAssign for Rewrites {
    fn add_assign(&mut self, r: Self) {
        self.depthwise += r.depthwise;
        self.resize += r.resize;
        self.maxpool += r.maxpool;
        self.prelu += r.prelu;
        self.stem += r.stem;
        self.to_one_channel += r.to_one_channel;
        self.pointwise += r.pointwise;
        self.conv3x3 += r.conv3x3;
        self.prelu_in_conv3x3 += r.prelu_in_conv3x3;
        self.resize_in_depthwise += r.resize_in_depthwise;
        self.stride2 += r.stride2;
        self.relu_in_stride2 += r.relu_in_stride2;
    }
}

/// Depthwise convolution of an NCHW f32 tensor; inputs: data, kernel [C, 1, kh, kw], bias
/// (one value or C).
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct DepthwiseConv {
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    /// Zero padding before the first row and column.
    pub pad_before: [usize; 2],
    pub output_hw: [usize; 2],
    /// Split large outputs over rayon's threads.
    pub parallel: bool,
}

/// Dense (one group) 3x3 convolution with stride 2 of a [1, C, H, W] f32 tensor with few
/// input channels (C <= 4, a network's stem); inputs: data, kernel [O, C, 3, 3], bias (one
/// value or O).
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct StemConv3x3S2 {
    /// Zero padding before the first row and column.
    pub pad_before: [usize; 2],
    pub output_hw: [usize; 2],
    /// Split the output channels over rayon's threads.
    pub parallel: bool,
}

/// Linear interpolation of the two spatial axes of an NCHW f32 tensor to `output_hw`.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct SpatialLinearResize {
    pub coord: CoordTransformer,
    pub output_hw: [usize; 2],
    /// Split large outputs over rayon's threads.
    pub parallel: bool,
}

/// A linear resize whose output only a depthwise convolution reads, as one node; inputs: the
/// resize's data, the convolution's kernel and bias. Each plane is resized into scratch and
/// convolved from there, so the resized tensor is never stored.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct ResizeDepthwiseConv {
    pub resize: SpatialLinearResize,
    pub conv: DepthwiseConv,
}

/// PReLU with one slope, `x < 0 ? x * slope : x`: tract-onnx's three nodes (a test against
/// zero, a product, a select) in one pass. The slope is kept as its bits.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct Prelu {
    pub slope_bits: u32,
}

/// A 1x1 convolution of an NCHW (or CHW) f32 tensor to one output channel, without bias:
/// `out[n, 0, y, x] = sum over c of w[c] * in[n, c, y, x]`; inputs: data, weights of shape `[C]`.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct ToOneChannel {
    /// [N, 1, H, W] of the output.
    pub output: [usize; 4],
}

/// 2x2 max pooling, stride 2, no padding, of an NCHW f32 tensor.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct MaxPool2x2 {
    /// Split large outputs over rayon's threads.
    pub parallel: bool,
}

/// `Op` for a kernel: its name in profiles, and whether results may differ from tract's by
/// rounding.
macro_rules! kernel_op {
    ($ty:ty, $name:literal, $validation:expr) => {
        impl Op for $ty {
            fn name(&self) -> StaticName {
                $name.into()
            }
            fn validation(&self) -> Validation {
                $validation
            }
            op_as_typed_op!();
        }
    };
}

kernel_op!(DepthwiseConv, "HmdkitDepthwiseConv", Validation::Rounding);
kernel_op!(
    SpatialLinearResize,
    "HmdkitLinearResize",
    Validation::Rounding
);
kernel_op!(
    ResizeDepthwiseConv,
    "HmdkitResizeDepthwiseConv",
    Validation::Rounding
);
kernel_op!(MaxPool2x2, "HmdkitMaxPool2x2", Validation::Accurate);
kernel_op!(StemConv3x3S2, "HmdkitStemConv3x3S2", Validation::Rounding);
kernel_op!(Prelu, "HmdkitPrelu", Validation::Accurate);
kernel_op!(ToOneChannel, "HmdkitToOneChannel", Validation::Rounding);

/// The kernels this CPU runs, as `hmdkit --version` names them: AVX-512 tiles, AVX2 with
/// FMA, or tract's own portable ones.
pub fn kernel_path() -> &'static str {
    if tiles::avx512_available() {
        "AVX-512 (with AVX2+FMA)"
    } else if tiles::available() {
        "AVX2+FMA"
    } else {
        "portable (no AVX2+FMA: tract's own kernels)"
    }
}

mod conv3x3;
mod depthwise3x3;
pub mod mmm_tier;
pub mod platform;
mod pointwise;
mod resize;
pub mod roofline;
mod stride2;
mod tiles;
mod winograd;
pub use conv3x3::{Conv3x3, Conv3x3Weights};
pub use pointwise::PointwiseConv;
use resize::{ColumnTaps, linear_taps, resize_plane};
/// Whether this CPU runs the AVX2/FMA kernels of the 1x1 and dense 3x3 convolutions (where
/// it does not, those stay tract's).
pub use tiles::available as avx2_fma_kernels;
/// Whether this CPU runs hmdkit's AVX-512 tiles and strips (unless `HMDKIT_AVX512=0`).
pub use tiles::avx512_available as avx512_kernels;

impl TypedOp for ToOneChannel {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(
            inputs[0].datum_type == f32::datum_type(),
            "1x1 convolution of f32 only"
        );
        Ok(tvec!(f32::fact(self.output)))
    }
    as_op!();
}

impl EvalOp for ToOneChannel {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = plain_f32(&inputs[0])?;
        let w = plain_f32(&inputs[1])?;
        let plane = self.output[2] * self.output[3];
        ensure!(
            x.len() == self.output[0] * w.len() * plane,
            "1x1 convolution: {} input values for {} weights and output {:?}",
            x.len(),
            w.len(),
            self.output
        );
        fill_planes(
            &self.output,
            false,
            || (),
            |_, n, out| {
                weighted_plane_sum(&x[n * w.len() * plane..(n + 1) * w.len() * plane], w, out)
            },
        )
    }
}

/// `out = sum over c of w[c] * planes[c]`, the planes of `out`'s length one after another.
#[multiversion::multiversion(targets("x86_64+avx2"))]
fn weighted_plane_sum(planes: &[f32], w: &[f32], out: &mut [f32]) {
    let len = out.len();
    out.fill(0.0);
    for (&wc, p) in w.iter().zip(planes.chunks_exact(len)) {
        for (o, &v) in out.iter_mut().zip(p) {
            *o += wc * v;
        }
    }
}

impl TypedOp for Prelu {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(
            inputs[0].datum_type == f32::datum_type(),
            "PReLU of f32 only"
        );
        Ok(tvec!(inputs[0].without_value()))
    }
    as_op!();
}

impl EvalOp for Prelu {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, mut inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let slope = f32::from_bits(self.slope_bits);
        // Taking the value (not a clone) lets tract hand over its buffer when this node is
        // its only reader, so the PReLU works in place.
        let mut t = inputs.remove(0).into_tensor();
        {
            let mut view = t.try_as_plain_ram_mut()?;
            prelu_in_place(view.as_slice_mut::<f32>()?, slope);
        }
        Ok(tvec!(t.into_tvalue()))
    }
}

/// [N, C, H, W] of an f32 NCHW (rank 4) or CHW (rank 3, N = 1) fact of known shape.
fn nchw(fact: &TypedFact) -> Option<[usize; 4]> {
    let s = fact.shape.as_concrete()?;
    if fact.datum_type != f32::datum_type() {
        return None;
    }
    match s.len() {
        4 => Some([s[0], s[1], s[2], s[3]]),
        3 => Some([1, s[0], s[1], s[2]]),
        _ => None,
    }
}

/// The data layouts the kernels read: channels, then rows, then columns, innermost last.
fn channels_first(format: DataFormat, rank: usize) -> bool {
    matches!((format, rank), (DataFormat::NCHW, 4) | (DataFormat::CHW, 3))
}

/// The input's fact with its last two axes set to `hw`.
fn out_fact(input: &TypedFact, hw: [usize; 2]) -> TractResult<TVec<TypedFact>> {
    nchw(input).context("an f32 NCHW or CHW input of known shape")?;
    let mut shape: TVec<usize> = input.shape.as_concrete().context("known shape")?.into();
    let r = shape.len();
    shape[r - 2] = hw[0];
    shape[r - 1] = hw[1];
    Ok(tvec!(f32::fact(&*shape)))
}

fn plain_f32(v: &TValue) -> TractResult<&[f32]> {
    v.try_as_plain_ram()?.as_slice::<f32>()
}

impl TypedOp for DepthwiseConv {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        out_fact(inputs[0], self.output_hw)
    }
    as_op!();
}

impl TypedOp for ResizeDepthwiseConv {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        out_fact(inputs[0], self.conv.output_hw)
    }
    as_op!();
}

impl TypedOp for SpatialLinearResize {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        out_fact(inputs[0], self.output_hw)
    }
    as_op!();
}

impl TypedOp for StemConv3x3S2 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let o = inputs[1]
            .shape
            .as_concrete()
            .context("a known kernel shape")?[0];
        let mut shape: TVec<usize> = inputs[0].shape.as_concrete().context("known")?.into();
        shape[1] = o;
        shape[2] = self.output_hw[0];
        shape[3] = self.output_hw[1];
        Ok(tvec!(f32::fact(&shape)))
    }
    as_op!();
}

impl TypedOp for MaxPool2x2 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        let s = nchw(inputs[0]).context("an f32 NCHW or CHW input of known shape")?;
        out_fact(inputs[0], [s[2] / 2, s[3] / 2])
    }
    as_op!();
}

/// [C, H, W] of an NCHW or CHW value.
fn chw(v: &TValue) -> [usize; 3] {
    let s = v.shape();
    let r = s.len();
    [s[r - 3], s[r - 2], s[r - 1]]
}

/// Outputs at or above which a kernel splits its planes over rayon's threads.
const PARALLEL_MIN_OUTPUTS: usize = 32 * 1024;

/// Parts per thread of a node split over the pool. In the two halves, the tail's thread
/// takes the head's parts only between its own nodes: with one part per thread, the head's
/// thread had mostly done both before the other was free; with eight, it finds some left
/// (the pipeline's period 4.36-4.85 -> 3.93-4.31 ms, five alternated runs; 4 and 16 parts
/// did no better).
const PARTS_PER_THREAD: usize = 8;

/// Run `f(scratch, channel, input plane, output plane)` over every channel plane of `input`;
/// the output has the input's shape with the last two axes set to `out_hw`. Planes are
/// filled as [`fill_planes`] fills them.
fn per_plane<S>(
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
fn fill_planes<S>(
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
    fn geometry(&self, in_hw: [usize; 2]) -> Plane {
        Plane {
            in_hw,
            out_hw: self.output_hw,
            kernel: self.kernel,
            stride: self.stride,
            pad: self.pad_before,
        }
    }

    /// Channel `c`'s plane `x` into `o`, with the node's kernel and bias inputs.
    fn channel(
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
struct Plane {
    in_hw: [usize; 2],
    out_hw: [usize; 2],
    kernel: [usize; 2],
    stride: [usize; 2],
    pad: [usize; 2],
}

/// Output columns `x` with `0 <= x * stride + k - pad < len`.
fn valid_range(k: usize, pad: usize, stride: usize, len: usize, out_len: usize) -> (usize, usize) {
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
fn depthwise3x3_same_impl(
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
fn depthwise3x3_plane_impl(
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
fn depthwise_plane_impl(g: &Plane, x: &[f32], k: &[f32], bias: f32, out: &mut [f32]) {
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
fn depthwise3x3_stride2_impl(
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
    fn padded_hw(&self) -> [usize; 2] {
        let [ho, wo] = self.out_hw;
        [2 * (ho - 1) + self.kernel[0], 2 * (wo - 1) + self.kernel[1]]
    }

    /// Values of a plane split by [`split_even_odd`].
    fn split_len(&self) -> usize {
        let [ph, pw] = self.padded_hw();
        ph * pw
    }
}

/// The zero-padded rows of plane `x` for a stride-2 kernel (`Plane::padded_hw`), each stored
/// as its even columns then its odd columns, into `padded` (zeros, `Plane::split_len`
/// values). A 3x3 kernel's rows hold wo + 1 even and wo odd columns, a 4x4 kernel's wo + 1
/// of each.
#[inline(always)]
fn split_even_odd(g: &Plane, x: &[f32], padded: &mut [f32]) {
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
fn rows_stride2<const ADD: bool>(g: &Plane, padded: &[f32], k: &[f32], bias: f32, out: &mut [f32]) {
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
fn depthwise_any(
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
fn depthwise_plane(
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
fn prelu_in_place(values: &mut [f32], slope: f32) {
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
fn stem_plane(g: &Plane, split: &[f32], plane: usize, k: &[f32], bias: f32, out: &mut [f32]) {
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
    fn taps(&self, [h, w]: [usize; 2]) -> (ColumnTaps, Vec<(usize, usize, f32)>) {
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
fn maxpool_plane(x: &[f32], w: usize, [ho, wo]: [usize; 2], o: &mut [f32]) {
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

/// Padding before and after each spatial axis, if the spec is explicit (or none).
fn explicit_padding(p: &PaddingSpec) -> Option<([usize; 2], [usize; 2])> {
    match p {
        PaddingSpec::Valid => Some(([0, 0], [0, 0])),
        PaddingSpec::Explicit(b, a) | PaddingSpec::ExplicitOnnxPool(b, a, false)
            if b.len() == 2 && a.len() == 2 =>
        {
            Some(([b[0], b[1]], [a[0], a[1]]))
        }
        _ => None,
    }
}

/// A convolution node of the shape hmdkit's kernels take: f32 NCHW (or CHW) data, an f32
/// OIHW kernel, no dilation, explicit (or no) padding, and a bias of one value or one per
/// output channel.
struct ConvNode {
    rank: usize,
    /// [N, C, H, W] of the input and of the output.
    input: [usize; 4],
    output: [usize; 4],
    kernel: [usize; 2],
    stride: [usize; 2],
    pad_before: [usize; 2],
}

fn conv_node(model: &TypedModel, node: &TypedNode, conv: &Conv) -> Option<ConvNode> {
    let spec = &conv.pool_spec;
    let fact = model.outlet_fact(node.inputs[0]).ok()?;
    let (rank, input) = (fact.rank(), nchw(fact)?);
    let output = nchw(model.outlet_fact(OutletId::new(node.id, 0)).ok()?)?;
    let kernel = model.outlet_fact(node.inputs.get(1).copied()?).ok()?;
    let bias = model.outlet_fact(node.inputs.get(2).copied()?).ok()?;
    let (c, o) = (input[1], output[1]);
    let ok = conv.q_params.is_none()
        && node.inputs.len() == 3
        && channels_first(spec.data_format, rank)
        && matches!(conv.kernel_fmt, KernelFormat::OIHW)
        && conv.group > 0
        && spec.input_channels == c
        && spec.output_channels == o
        && spec.kernel_shape.len() == 2
        && spec
            .dilations
            .as_ref()
            .is_none_or(|d| d.iter().all(|&d| d == 1))
        && kernel.datum_type == f32::datum_type()
        && kernel.shape.as_concrete()
            == Some(
                &[
                    o,
                    c / conv.group,
                    spec.kernel_shape[0],
                    spec.kernel_shape[1],
                ][..],
            )
        && bias.datum_type == f32::datum_type()
        && matches!(bias.shape.volume().to_usize(), Ok(n) if n == 1 || n == o);
    if !ok {
        return None;
    }
    let (before, after) = explicit_padding(&spec.padding)?;
    let stride = spec.strides.as_ref().map_or([1, 1], |s| {
        [
            s.first().copied().unwrap_or(1),
            s.get(1).copied().unwrap_or(1),
        ]
    });
    let kernel = [spec.kernel_shape[0], spec.kernel_shape[1]];
    let out = |a: usize| {
        let padded = input[2 + a] + before[a] + after[a];
        (padded >= kernel[a]).then(|| (padded - kernel[a]) / stride[a] + 1)
    };
    ([out(0)?, out(1)?] == [output[2], output[3]]).then_some(ConvNode {
        rank,
        input,
        output,
        kernel,
        stride,
        pad_before: before,
    })
}

fn depthwise_for(
    model: &TypedModel,
    node: &TypedNode,
    conv: &Conv,
    parallel: bool,
) -> Option<DepthwiseConv> {
    let n = conv_node(model, node, conv)?;
    let c = n.input[1];
    (conv.group == c && n.output[..2] == n.input[..2] && n.kernel[1] <= 16).then_some(
        DepthwiseConv {
            kernel: n.kernel,
            stride: n.stride,
            pad_before: n.pad_before,
            output_hw: [n.output[2], n.output[3]],
            parallel,
        },
    )
}

/// The resize (already hmdkit's) whose output only `conv` reads, and the resize's input.
fn resize_before(model: &TypedModel, conv: &TypedNode) -> Option<(SpatialLinearResize, OutletId)> {
    let x = *conv.inputs.first()?;
    let prev = model.node(x.node);
    let resize = prev.op().downcast_ref::<SpatialLinearResize>()?;
    let only_conv = only_reader(model, x.node).is_some_and(|n| n.id == conv.id);
    (x.slot == 0 && only_conv).then(|| (resize.clone(), prev.inputs[0]))
}

fn stem_for(
    model: &TypedModel,
    node: &TypedNode,
    conv: &Conv,
    parallel: bool,
) -> Option<StemConv3x3S2> {
    let n = conv_node(model, node, conv)?;
    let ok = conv.group == 1
        && n.rank == 4
        && n.input[0] == 1
        && (1..=4).contains(&n.input[1])
        && n.kernel == [3, 3]
        && n.stride == [2, 2]
        && n.pad_before.iter().all(|&p| p <= 2);
    ok.then_some(StemConv3x3S2 {
        pad_before: n.pad_before,
        output_hw: [n.output[2], n.output[3]],
        parallel,
    })
}

/// The node that alone reads node `n`'s output 0, where that output is not a model output.
fn only_reader(model: &TypedModel, n: usize) -> Option<&TypedNode> {
    let outlet = OutletId::new(n, 0);
    let succ = &model.node(n).outputs.first()?.successors;
    (succ.len() == 1 && !model.output_outlets().ok()?.contains(&outlet))
        .then(|| model.node(succ[0].node))
}

/// The ReLU (`Max` with a constant 0, of the same shape) that alone reads node `n`'s output.
fn relu_after(model: &TypedModel, n: usize) -> Option<usize> {
    use tract_onnx::tract_core::ops::binary::TypedBinOp;
    let max = only_reader(model, n)?;
    let is_max = max
        .op()
        .downcast_ref::<TypedBinOp>()
        .is_some_and(|b| b.0.name() == "Max" && max.inputs.len() == 2);
    let me = OutletId::new(n, 0);
    let other = match max.inputs[..] {
        [a, b] if a == me && b != me => b,
        [a, b] if b == me && a != me => a,
        _ => return None,
    };
    let same = model.outlet_fact(me).ok()?.shape
        == model.outlet_fact(OutletId::new(max.id, 0)).ok()?.shape;
    (is_max && same && uniform_konst(model, other) == Some(0.0)).then_some(max.id)
}

/// The single value of a constant outlet whose values are all equal, if it is one.
fn uniform_konst(model: &TypedModel, o: OutletId) -> Option<f32> {
    let k = model.outlet_fact(o).ok()?.konst.clone()?;
    let v = k.cast_to::<f32>().ok()?;
    let s = v.try_as_plain_ram().ok()?.as_slice::<f32>().ok()?.to_vec();
    let first = *s.first()?;
    s.iter()
        .all(|&x| x.to_bits() == first.to_bits())
        .then_some(first)
}

/// `Iff(0 > x, x * slope, x)` with one slope for every value: tract-onnx's PReLU.
fn prelu_for(model: &TypedModel, node: &TypedNode) -> Option<(OutletId, Prelu)> {
    use tract_onnx::tract_core::ops::binary::TypedBinOp;
    use tract_onnx::tract_core::ops::logic::Iff;
    node.op().downcast_ref::<Iff>()?;
    let [test, product, x] = [
        node.inputs.first()?,
        node.inputs.get(1)?,
        node.inputs.get(2)?,
    ];
    if model.outlet_fact(*x).ok()?.datum_type != f32::datum_type() {
        return None;
    }
    let t = model.node(test.node);
    let t_op = t.op().downcast_ref::<TypedBinOp>()?;
    let is_test = t_op.0.name() == "GT"
        && t.inputs.len() == 2
        && t.inputs[1] == *x
        && uniform_konst(model, t.inputs[0]) == Some(0.0);
    let m = model.node(product.node);
    let m_op = m.op().downcast_ref::<TypedBinOp>()?;
    let slope = match m.inputs[..] {
        [a, b] if m_op.0.name() == "Mul" && a == *x => uniform_konst(model, b)?,
        [a, b] if m_op.0.name() == "Mul" && b == *x => uniform_konst(model, a)?,
        _ => return None,
    };
    let same_shape = model.outlet_fact(*product).ok()?.shape == model.outlet_fact(*x).ok()?.shape;
    (is_test && same_shape).then_some((
        *x,
        Prelu {
            slope_bits: slope.to_bits(),
        },
    ))
}

fn resize_for(
    model: &TypedModel,
    node: &TypedNode,
    op: &Resize,
    parallel: bool,
) -> Option<SpatialLinearResize> {
    let input = nchw(model.outlet_fact(node.inputs[0]).ok()?)?;
    let output = nchw(model.outlet_fact(OutletId::new(node.id, 0)).ok()?)?;
    let integer_upscale =
        (2..4).all(|a| output[a] >= input[a] && input[a] > 0 && output[a] % input[a] == 0);
    let ok = matches!(op.interpolator, Interpolator::Linear)
        && matches!(
            op.coord_transformer,
            CoordTransformer::AlignCorners
                | CoordTransformer::HalfPixel
                | CoordTransformer::PytorchHalfPixel
                | CoordTransformer::Asymmetric
        )
        && output[..2] == input[..2]
        && integer_upscale;
    ok.then(|| SpatialLinearResize {
        coord: op.coord_transformer.clone(),
        output_hw: [output[2], output[3]],
        parallel,
    })
}

fn maxpool_for(
    model: &TypedModel,
    node: &TypedNode,
    op: &MaxPool,
    parallel: bool,
) -> Option<MaxPool2x2> {
    let spec = &op.pool_spec;
    let fact = model.outlet_fact(node.inputs[0]).ok()?;
    let (rank, input) = (fact.rank(), nchw(fact)?);
    let ok = op.with_index_outputs.is_none()
        && channels_first(spec.data_format, rank)
        && spec.kernel_shape[..] == [2, 2]
        && spec.strides.as_ref().is_some_and(|s| s[..] == [2, 2])
        && spec
            .dilations
            .as_ref()
            .is_none_or(|d| d.iter().all(|&d| d == 1))
        && explicit_padding(&spec.padding) == Some(([0, 0], [0, 0]))
        && input[2] % 2 == 0
        && input[3] % 2 == 0;
    ok.then_some(MaxPool2x2 { parallel })
}

/// tract's `EinSum` `NIHW,I->NOHW` (or `IHW,I->NOHW`, one image) of f32 data and constant
/// weights: a 1x1 convolution to one output channel.
fn to_one_channel_for(model: &TypedModel, node: &TypedNode) -> Option<ToOneChannel> {
    use tract_onnx::tract_core::ops::einsum::EinSum;
    let op = node.op().downcast_ref::<EinSum>()?;
    let axes = op.axes.to_string();
    let [x, w] = [node.inputs.first()?, node.inputs.get(1)?];
    let xf = model.outlet_fact(*x).ok()?;
    let wf = model.outlet_fact(*w).ok()?;
    let out = model.outlet_fact(OutletId::new(node.id, 0)).ok()?;
    let input = xf.shape.as_concrete()?;
    let output: [usize; 4] = out.shape.as_concrete()?.try_into().ok()?;
    let c = input.get(input.len().checked_sub(3)?)?;
    let same_planes = match (axes.as_str(), input.len()) {
        ("NIHW,I->NOHW", 4) => input[0] == output[0] && input[2..] == output[2..],
        ("IHW,I->NOHW", 3) => output[0] == 1 && input[1..] == output[2..],
        _ => false,
    };
    let ok = same_planes
        && node.inputs.len() == 2
        && op.q_params.is_none()
        && op.operating_dt == f32::datum_type()
        && xf.datum_type == f32::datum_type()
        && wf.datum_type == f32::datum_type()
        && wf.konst.is_some()
        && wf.shape.as_concrete() == Some(&[*c][..])
        && output[1] == 1;
    ok.then_some(ToOneChannel { output })
}

/// Replace the nodes of a decluttered model that the kernels above compute; with `parallel`
/// they split large outputs over rayon's threads.
pub fn rewrite(model: &mut TypedModel, parallel: bool) -> TractResult<Rewrites> {
    let mut done = Rewrites::default();
    for id in model.eval_order()? {
        let node = model.node(id);
        let op = node.op();
        let patch = if let Some(new) = op.downcast_ref::<Conv>().and_then(|c| {
            let n = conv_node(model, node, c)?;
            conv3x3::conv3x3_for(model, node, c, &n, parallel)
        }) {
            done.conv3x3 += 1;
            let inputs = [node.inputs[0], node.inputs[2]];
            TypedModelPatch::replace_single_op(model, node, &inputs, new)?
        } else if let Some(mut new) = op.downcast_ref::<Conv>().and_then(|c| {
            let n = conv_node(model, node, c)?;
            stride2::conv_stride2_for(model, node, c, &n, parallel)
        }) {
            done.stride2 += 1;
            let inputs = [node.inputs[0], node.inputs[2]];
            let last = relu_after(model, node.id).inspect(|_| {
                new.relu = true;
                done.relu_in_stride2 += 1;
            });
            let last = model.node(last.unwrap_or(node.id));
            TypedModelPatch::replace_single_op(model, last, &inputs, new)?
        } else if let Some(new) = op
            .downcast_ref::<Conv>()
            .and_then(|c| depthwise_for(model, node, c, parallel))
        {
            done.depthwise += 1;
            match resize_before(model, node) {
                Some((resize, x)) => {
                    done.resize_in_depthwise += 1;
                    let inputs = [x, node.inputs[1], node.inputs[2]];
                    let fused = ResizeDepthwiseConv { resize, conv: new };
                    TypedModelPatch::replace_single_op(model, node, &inputs, fused)?
                }
                None => TypedModelPatch::replace_single_op(model, node, &node.inputs, new)?,
            }
        } else if let Some(new) = op
            .downcast_ref::<Conv>()
            .and_then(|c| stem_for(model, node, c, parallel))
        {
            done.stem += 1;
            TypedModelPatch::replace_single_op(model, node, &node.inputs, new)?
        } else if let Some((new, last, inputs)) = pointwise::pointwise_for(model, node, parallel) {
            done.pointwise += 1;
            TypedModelPatch::replace_single_op(model, model.node(last), &inputs, new)?
        } else if let Some(new) = to_one_channel_for(model, node) {
            done.to_one_channel += 1;
            TypedModelPatch::replace_single_op(model, node, &node.inputs, new)?
        } else if let Some((x, new)) = prelu_for(model, node) {
            done.prelu += 1;
            let slope = f32::from_bits(new.slope_bits);
            match conv3x3::with_prelu(model, node, x, slope) {
                Some((fused, inputs)) => {
                    done.prelu_in_conv3x3 += 1;
                    TypedModelPatch::replace_single_op(model, node, &inputs, fused)?
                }
                None => TypedModelPatch::replace_single_op(model, node, &[x], new)?,
            }
        } else if let Some(new) = op
            .downcast_ref::<Resize>()
            .and_then(|r| resize_for(model, node, r, parallel))
        {
            done.resize += 1;
            TypedModelPatch::replace_single_op(model, node, &node.inputs[..1], new)?
        } else if let Some(new) = op
            .downcast_ref::<MaxPool>()
            .and_then(|m| maxpool_for(model, node, m, parallel))
        {
            done.maxpool += 1;
            TypedModelPatch::replace_single_op(model, node, &node.inputs, new)?
        } else {
            continue;
        };
        patch.apply(model)?;
    }
    Ok(done)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Seeded xorshift noise in [-0.5, 0.5].
    pub(super) fn noise(seed: u32) -> impl FnMut() -> f32 {
        let mut s = seed;
        move || {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            s as f32 / u32::MAX as f32 - 0.5
        }
    }

    /// The tiles' weight blocks to test: 6 (AVX2), and 12 where the CPU runs the AVX-512
    /// tiles (saying so loudly where it does not).
    pub(super) fn tile_blocks() -> Vec<usize> {
        if tiles::avx512_available() {
            vec![6, tiles::WIDE_ROWS]
        } else {
            eprintln!("SKIPPED: no AVX-512 here (or HMDKIT_AVX512=0): only the AVX2 tiles tested");
            vec![6]
        }
    }

    /// The values of an op's f32 output.
    pub(super) fn values(v: &TValue) -> Vec<f32> {
        plain_f32(v).unwrap().to_vec()
    }

    /// The convolution formula written out point by point, zero outside the plane.
    fn direct_depthwise(g: &Plane, x: &[f32], k: &[f32], bias: f32) -> Vec<f32> {
        let mut out = vec![0f32; g.out_hw[0] * g.out_hw[1]];
        for y in 0..g.out_hw[0] {
            for xo in 0..g.out_hw[1] {
                let mut acc = bias as f64;
                for ky in 0..g.kernel[0] {
                    for kx in 0..g.kernel[1] {
                        let iy = (y * g.stride[0] + ky) as isize - g.pad[0] as isize;
                        let ix = (xo * g.stride[1] + kx) as isize - g.pad[1] as isize;
                        if iy >= 0
                            && ix >= 0
                            && (iy as usize) < g.in_hw[0]
                            && (ix as usize) < g.in_hw[1]
                        {
                            acc += k[ky * g.kernel[1] + kx] as f64
                                * x[iy as usize * g.in_hw[1] + ix as usize] as f64;
                        }
                    }
                }
                out[y * g.out_hw[1] + xo] = acc as f32;
            }
        }
        out
    }

    #[test]
    fn depthwise_plane_matches_the_formula_for_strides_paddings_and_kernels() {
        let mut rnd = noise(12345);
        for (in_hw, kernel, stride, pad, after) in [
            ([6, 8], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([1, 5], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([48, 64], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([7, 9], [3, 3], [2, 2], [0, 0], [2, 2]),
            ([7, 9], [3, 3], [2, 2], [1, 1], [1, 1]),
            ([96, 128], [3, 3], [2, 2], [0, 0], [2, 2]),
            ([8, 10], [3, 3], [2, 2], [2, 1], [0, 1]),
            ([7, 9], [3, 3], [2, 2], [0, 2], [1, 0]),
            ([6, 8], [3, 3], [2, 2], [1, 1], [0, 0]),
            ([5, 11], [5, 3], [1, 2], [2, 0], [2, 1]),
            ([2, 2], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([3, 2], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([12, 16], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([5, 3], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([3, 1], [3, 3], [1, 1], [1, 1], [1, 1]),
            ([4, 5], [3, 3], [1, 1], [0, 0], [0, 0]),
            ([4, 6], [3, 3], [1, 1], [2, 0], [0, 2]),
            ([1, 1], [1, 1], [1, 1], [0, 0], [0, 0]),
        ] {
            let out_hw = [0, 1].map(|a| (in_hw[a] + pad[a] + after[a] - kernel[a]) / stride[a] + 1);
            let g = Plane {
                in_hw,
                out_hw,
                kernel,
                stride,
                pad,
            };
            let x: Vec<f32> = (0..in_hw[0] * in_hw[1]).map(|_| rnd()).collect();
            let k: Vec<f32> = (0..kernel[0] * kernel[1]).map(|_| rnd()).collect();
            let mut out = vec![f32::NAN; out_hw[0] * out_hw[1]];
            depthwise_plane(&g, &x, &k, 0.25, &mut out, &mut Vec::new());
            let want = direct_depthwise(&g, &x, &k, 0.25);
            for (a, b) in out.iter().zip(&want) {
                assert!(
                    (a - b).abs() < 1e-5,
                    "{in_hw:?} {kernel:?} {stride:?} {pad:?}: {a} vs {b}"
                );
            }
        }
    }

    /// The node as tract runs it, plane by plane: two images, one bias per channel or one for
    /// all, on one thread or split over rayon's.
    #[test]
    fn depthwise_node_matches_the_formula_per_channel() {
        let mut rnd = noise(2024);
        for (n, c, in_hw, one_bias, parallel) in [
            (1, 16, [6, 8], false, false),
            (2, 8, [12, 16], true, false),
            (1, 384, [12, 16], false, true),
            (1, 8, [1, 5], false, false),
            (1, 8, [3, 2], true, false),
            (1, 12, [6, 8], false, false),
            (1, 8, [5, 17], false, false),
        ] {
            let [h, w] = in_hw;
            let x: Vec<f32> = (0..n * c * h * w).map(|_| rnd()).collect();
            let k: Vec<f32> = (0..c * 9).map(|_| rnd()).collect();
            let b: Vec<f32> = (0..if one_bias { 1 } else { c }).map(|_| rnd()).collect();
            let inputs = tvec![
                Tensor::from_shape(&[n, c, h, w], &x).unwrap().into_tvalue(),
                Tensor::from_shape(&[c, 1, 3, 3], &k).unwrap().into_tvalue(),
                Tensor::from_shape(&[b.len()], &b).unwrap().into_tvalue(),
            ];
            let out = DepthwiseConv {
                kernel: [3, 3],
                stride: [1, 1],
                pad_before: [1, 1],
                output_hw: in_hw,
                parallel,
            }
            .eval_out_of_plan(inputs)
            .unwrap()
            .unwrap();
            assert_eq!(out[0].shape(), &[n, c, h, w]);
            let got = values(&out[0]);
            let g = Plane {
                in_hw,
                out_hw: in_hw,
                kernel: [3, 3],
                stride: [1, 1],
                pad: [1, 1],
            };
            for p in 0..n * c {
                let ch = p % c;
                let bias = b[if one_bias { 0 } else { ch }];
                let want = direct_depthwise(&g, &x[p * h * w..][..h * w], &k[ch * 9..][..9], bias);
                for (i, (a, want)) in got[p * h * w..][..h * w].iter().zip(&want).enumerate() {
                    assert!(
                        (a - want).abs() < 1e-5,
                        "{n}x{c}x{in_hw:?} plane {p} value {i}: {a} vs {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn maxpool_takes_the_largest_of_each_2x2_block() {
        let mut rnd = noise(99);
        // Widths with whole blocks of eight outputs, blocks and a rest, and a rest only.
        for (c, h, w) in [(3, 4, 32), (2, 6, 36), (1, 2, 2), (4, 8, 14)] {
            let x: Vec<f32> = (0..c * h * w).map(|_| rnd()).collect();
            let input = Tensor::from_shape(&[1, c, h, w], &x).unwrap().into_tvalue();
            let out = MaxPool2x2 { parallel: false }
                .eval_out_of_plan(tvec![input])
                .unwrap()
                .unwrap();
            let (ho, wo) = (h / 2, w / 2);
            assert_eq!(out[0].shape(), &[1, c, ho, wo]);
            let got = values(&out[0]);
            for p in 0..c {
                for y in 0..ho {
                    for xo in 0..wo {
                        let at = |r: usize, q: usize| x[p * h * w + r * w + q];
                        let want = [
                            at(2 * y, 2 * xo),
                            at(2 * y, 2 * xo + 1),
                            at(2 * y + 1, 2 * xo),
                            at(2 * y + 1, 2 * xo + 1),
                        ]
                        .into_iter()
                        .fold(f32::NEG_INFINITY, f32::max);
                        assert_eq!(
                            got[(p * ho + y) * wo + xo],
                            want,
                            "{c}x{h}x{w} at {p} {y} {xo}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn prelu_scales_negatives_only_as_the_select_does() {
        let op = Prelu {
            slope_bits: 0.25f32.to_bits(),
        };
        let x = tensor1(&[-2.0f32, -0.0, 0.0, 3.0, f32::NAN, f32::NEG_INFINITY]);
        let out = op
            .eval_out_of_plan(tvec![x.into_tvalue()])
            .unwrap()
            .unwrap();
        let v = values(&out[0]);
        assert_eq!(v[0], -0.5);
        assert!(v[1] == 0.0 && v[1].is_sign_negative(), "-0 stays -0");
        assert_eq!((v[2], v[3]), (0.0, 3.0));
        assert!(v[4].is_nan());
        assert_eq!(v[5], f32::NEG_INFINITY);
    }

    /// tract's own `EinSum` is the reference: a model holding one is run before and after
    /// [`rewrite`] swaps it for [`ToOneChannel`].
    #[test]
    fn one_channel_einsums_move_and_match_tracts_einsum() {
        use tract_onnx::tract_core::axes::AxesMapping;
        use tract_onnx::tract_core::ops::einsum::EinSum;
        let mut rnd = noise(777);
        for (axes, shape) in [
            ("NIHW,I->NOHW", vec![1, 5, 3, 7]),
            ("NIHW,I->NOHW", vec![2, 64, 6, 8]),
            ("IHW,I->NOHW", vec![3, 4, 5]),
        ] {
            let c = shape[shape.len() - 3];
            let mut model = TypedModel::default();
            let x = model.add_source("x", f32::fact(&shape)).unwrap();
            let w: Vec<f32> = (0..c).map(|_| rnd()).collect();
            let w = model
                .add_const("w", Tensor::from_shape(&[c], &w).unwrap())
                .unwrap();
            let mapping: AxesMapping = axes.parse().unwrap();
            let y = model
                .wire_node("einsum", EinSum::new(mapping, f32::datum_type()), &[x, w])
                .unwrap();
            model.select_output_outlets(&y).unwrap();
            let input: Vec<f32> = (0..shape.iter().product::<usize>())
                .map(|_| rnd())
                .collect();
            let input = Tensor::from_shape(&shape, &input).unwrap();
            let run = |m: TypedModel| {
                let out = m
                    .into_runnable()
                    .unwrap()
                    .run(tvec![input.clone().into_tvalue()])
                    .unwrap();
                (out[0].shape().to_vec(), values(&out[0]))
            };
            let want = run(model.clone());
            let done = rewrite(&mut model, false).unwrap();
            assert_eq!(done.to_one_channel, 1, "{axes} {shape:?}");
            let got = run(model);
            assert_eq!(got.0, want.0, "{axes} {shape:?}");
            for (g, w) in got.1.iter().zip(&want.1) {
                assert!((g - w).abs() < 1e-5, "{axes} {shape:?}: {g} vs {w}");
            }
        }
    }

    #[test]
    fn stem_conv_matches_the_formula() {
        let mut rnd = noise(4242);
        // Even and odd sizes and paddings, outputs narrower than eight, eight wide and wider
        // (the rows' blocks of eight and their overlapping last block), the network's stem
        // (which `stride2` takes where the CPU has AVX2 and FMA); one bias or one per output
        // channel.
        for (c, o, in_hw, pad, after, one_bias, parallel) in [
            (2, 16, [192, 256], [1, 1], [1, 1], false, true),
            (3, 7, [33, 40], [1, 1], [1, 1], true, false),
            (1, 13, [20, 64], [0, 1], [1, 0], false, false),
            (2, 16, [12, 16], [1, 1], [1, 1], false, false),
            (1, 3, [7, 9], [0, 2], [1, 0], true, false),
            (3, 5, [5, 6], [2, 1], [0, 2], false, true),
            (2, 4, [9, 22], [1, 1], [1, 1], false, false),
            (4, 3, [10, 33], [0, 1], [1, 1], true, true),
        ] {
            let out_hw: [usize; 2] =
                std::array::from_fn(|a| (in_hw[a] + pad[a] + after[a] - 3) / 2 + 1);
            let [h, w] = in_hw;
            let x: Vec<f32> = (0..c * h * w).map(|_| rnd()).collect();
            let k: Vec<f32> = (0..o * c * 9).map(|_| rnd()).collect();
            let b: Vec<f32> = (0..if one_bias { 1 } else { o }).map(|_| rnd()).collect();
            let inputs = tvec![
                Tensor::from_shape(&[1, c, h, w], &x).unwrap().into_tvalue(),
                Tensor::from_shape(&[o, c, 3, 3], &k).unwrap().into_tvalue(),
                Tensor::from_shape(&[b.len()], &b).unwrap().into_tvalue(),
            ];
            let out = StemConv3x3S2 {
                pad_before: pad,
                output_hw: out_hw,
                parallel,
            }
            .eval_out_of_plan(inputs)
            .unwrap()
            .unwrap();
            assert_eq!(out[0].shape(), &[1, o, out_hw[0], out_hw[1]]);
            let got = values(&out[0]);
            let g = Plane {
                in_hw,
                out_hw,
                kernel: [3, 3],
                stride: [2, 2],
                pad,
            };
            let n = out_hw[0] * out_hw[1];
            for co in 0..o {
                let mut want = vec![b[if one_bias { 0 } else { co }] as f64; n];
                for ci in 0..c {
                    let kk = &k[(co * c + ci) * 9..][..9];
                    let plane = direct_depthwise(&g, &x[ci * h * w..][..h * w], kk, 0.0);
                    for (wv, p) in want.iter_mut().zip(plane) {
                        *wv += p as f64;
                    }
                }
                for (i, wv) in want.iter().enumerate() {
                    let g = got[co * n + i] as f64;
                    assert!((g - wv).abs() < 1e-5, "{c} {o} {in_hw:?}: {g} vs {wv}");
                }
            }
        }
    }

    /// The fused resize and depthwise convolution give the same bits as the two nodes one
    /// after the other, with the network's shapes, several images, a stride and one bias.
    #[test]
    fn resize_then_depthwise_in_one_node_matches_the_two_nodes() {
        let mut rnd = noise(77);
        for (n, c, [h, w], stride, one_bias, parallel) in [
            (1, 128, [24, 32], 1, false, true),
            (1, 384, [6, 8], 1, false, false),
            (2, 8, [3, 5], 1, true, false),
            (1, 8, [6, 8], 2, false, false),
        ] {
            let resize = SpatialLinearResize {
                coord: CoordTransformer::AlignCorners,
                output_hw: [2 * h, 2 * w],
                parallel,
            };
            let conv = DepthwiseConv {
                kernel: [3, 3],
                stride: [stride, stride],
                pad_before: [1, 1],
                output_hw: [(2 * h - 1) / stride + 1, (2 * w - 1) / stride + 1],
                parallel,
            };
            let tensor = |shape: &[usize], len: usize, rnd: &mut dyn FnMut() -> f32| {
                let v: Vec<f32> = (0..len).map(|_| rnd()).collect();
                Tensor::from_shape(shape, &v).unwrap().into_tvalue()
            };
            let x = tensor(&[n, c, h, w], n * c * h * w, &mut rnd);
            let k = tensor(&[c, 1, 3, 3], c * 9, &mut rnd);
            let nb = if one_bias { 1 } else { c };
            let b = tensor(&[nb], nb, &mut rnd);
            let resized = resize.eval_out_of_plan(tvec![x.clone()]).unwrap().unwrap();
            let two = conv
                .eval_out_of_plan(tvec![resized[0].clone(), k.clone(), b.clone()])
                .unwrap()
                .unwrap();
            let fused = ResizeDepthwiseConv { resize, conv };
            let one = fused.eval_out_of_plan(tvec![x, k, b]).unwrap().unwrap();
            assert_eq!(one[0].shape(), two[0].shape());
            let bits = |v: &TValue| values(v).iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert!(
                bits(&one[0]) == bits(&two[0]),
                "{n} x {c} x {h} x {w}, stride {stride}"
            );
        }
    }

    /// A resized plane against the taps' formula in f64, for both coordinate modes, up- and
    /// downscaling.
    #[test]
    fn resize_plane_matches_the_taps_formula() {
        let mut rnd = noise(11);
        for coord in [CoordTransformer::AlignCorners, CoordTransformer::HalfPixel] {
            for ([h, w], [ho, wo]) in [
                ([24, 32], [48, 64]),
                ([6, 8], [12, 16]),
                ([3, 5], [7, 13]),
                ([48, 64], [192, 256]),
                ([10, 40], [5, 17]),
                ([1, 1], [2, 9]),
            ] {
                let x: Vec<f32> = (0..h * w).map(|_| rnd()).collect();
                let (xt, yt) = (linear_taps(&coord, w, wo), linear_taps(&coord, h, ho));
                let columns = ColumnTaps::new(xt.clone(), w);
                let mut rows = vec![0.0; h * wo];
                let mut o = vec![f32::NAN; ho * wo];
                resize_plane(&columns, &yt, &mut rows, &x, &mut o);
                let lerp = |p: f64, q: f64, f: f32| p + f as f64 * (q - p);
                for (yo, &(ya, yb, fy)) in yt.iter().enumerate() {
                    for (xo, &(xa, xb, fx)) in xt.iter().enumerate() {
                        let at = |y: usize, x0: usize| x[y * w + x0] as f64;
                        let want = lerp(
                            lerp(at(ya, xa), at(ya, xb), fx),
                            lerp(at(yb, xa), at(yb, xb), fx),
                            fy,
                        );
                        let got = o[yo * wo + xo] as f64;
                        assert!(
                            (got - want).abs() < 1e-6,
                            "{coord:?} {:?} -> {:?} at ({yo}, {xo}): {got} vs {want}",
                            [h, w],
                            [ho, wo]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn align_corners_taps_hit_both_ends_and_halfway_points() {
        let t = linear_taps(&CoordTransformer::AlignCorners, 3, 6);
        assert_eq!(t[0], (0, 1, 0.0));
        assert_eq!((t[5].0, t[5].1), (2, 2));
        // Output 1 of 6 over 3 inputs sits at 2/5 = 0.4.
        assert!((t[1].2 - 0.4).abs() < 1e-6 && t[1].0 == 0);
        let h = linear_taps(&CoordTransformer::HalfPixel, 4, 8);
        // (0 + 0.5) / 2 - 0.5 = -0.25, clamped to the first sample.
        assert_eq!(h[0], (0, 1, 0.0));
        assert!((h[1].2 - 0.25).abs() < 1e-6 && h[1].0 == 0);
    }
}
