//! hmdkit's inference kernels, apart from the library so that all of hmdkit's `unsafe` code
//! lives in one crate: the load-time rewrites of the tract graph and their SIMD kernels,
//! the one CPU probe that chooses them ([`cpu`]), tract's matrix-product tier
//! ([`mmm_tier`]), the FMA peak probe of the roofline ([`roofline`]), and one libc call
//! ([`platform`]). The `hmdkit` library itself forbids `unsafe`.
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
//! `tests/it/infer.rs` bounds against onnxruntime.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::nn::DataFormat;
use tract_onnx::tract_core::ops::nn::resize::CoordTransformer;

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

pub use cpu::kernel_path;

mod conv3x3;
pub mod cpu;
mod depthwise3x3;
pub mod mmm_tier;
mod ops;
pub mod platform;
mod pointwise;
mod resize;
mod rewrite;
pub mod roofline;
mod stride2;
mod tiles;
mod winograd;
pub use conv3x3::{Conv3x3, Conv3x3Weights};
use ops::*;
pub use pointwise::PointwiseConv;
use resize::{ColumnTaps, linear_taps, resize_plane};
pub use rewrite::rewrite;
use rewrite::*;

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
        if crate::cpu::avx512() {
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
