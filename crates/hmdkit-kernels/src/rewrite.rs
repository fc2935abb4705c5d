//! The graph matcher: which tract nodes [`rewrite`] replaces, each checked for its exact
//! configuration, and the patch that swaps it for hmdkit's operator.

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::cnn::conv::KernelFormat;
use tract_onnx::tract_core::ops::cnn::{Conv, MaxPool, PaddingSpec};
use tract_onnx::tract_core::ops::nn::resize::{CoordTransformer, Interpolator, Resize};

use super::*;

/// Padding before and after each spatial axis, if the spec is explicit (or none).
pub(crate) fn explicit_padding(p: &PaddingSpec) -> Option<([usize; 2], [usize; 2])> {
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
pub(crate) struct ConvNode {
    pub(crate) rank: usize,
    /// [N, C, H, W] of the input and of the output.
    pub(crate) input: [usize; 4],
    pub(crate) output: [usize; 4],
    pub(crate) kernel: [usize; 2],
    pub(crate) stride: [usize; 2],
    pub(crate) pad_before: [usize; 2],
}

pub(crate) fn conv_node(model: &TypedModel, node: &TypedNode, conv: &Conv) -> Option<ConvNode> {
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

pub(crate) fn depthwise_for(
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
pub(crate) fn resize_before(
    model: &TypedModel,
    conv: &TypedNode,
) -> Option<(SpatialLinearResize, OutletId)> {
    let x = *conv.inputs.first()?;
    let prev = model.node(x.node);
    let resize = prev.op().downcast_ref::<SpatialLinearResize>()?;
    let only_conv = only_reader(model, x.node).is_some_and(|n| n.id == conv.id);
    (x.slot == 0 && only_conv).then(|| (resize.clone(), prev.inputs[0]))
}

pub(crate) fn stem_for(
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
pub(crate) fn only_reader(model: &TypedModel, n: usize) -> Option<&TypedNode> {
    let outlet = OutletId::new(n, 0);
    let succ = &model.node(n).outputs.first()?.successors;
    (succ.len() == 1 && !model.output_outlets().ok()?.contains(&outlet))
        .then(|| model.node(succ[0].node))
}

/// The ReLU (`Max` with a constant 0, of the same shape) that alone reads node `n`'s output.
pub(crate) fn relu_after(model: &TypedModel, n: usize) -> Option<usize> {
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
pub(crate) fn uniform_konst(model: &TypedModel, o: OutletId) -> Option<f32> {
    let k = model.outlet_fact(o).ok()?.konst.clone()?;
    let v = k.cast_to::<f32>().ok()?;
    let s = v.try_as_plain_ram().ok()?.as_slice::<f32>().ok()?.to_vec();
    let first = *s.first()?;
    s.iter()
        .all(|&x| x.to_bits() == first.to_bits())
        .then_some(first)
}

/// `Iff(0 > x, x * slope, x)` with one slope for every value: tract-onnx's PReLU.
pub(crate) fn prelu_for(model: &TypedModel, node: &TypedNode) -> Option<(OutletId, Prelu)> {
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

pub(crate) fn resize_for(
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

pub(crate) fn maxpool_for(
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
pub(crate) fn to_one_channel_for(model: &TypedModel, node: &TypedNode) -> Option<ToOneChannel> {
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
