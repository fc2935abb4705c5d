//! Dense convolutions with stride 2 and a 3x3 or 4x4 kernel (EventEgo3D++'s stem, 2 -> 16 at
//! 96x128, and the lifting's first two 4x4 convolutions), on the tile kernel of `tiles`.
//! Each input plane is zero-padded and split into its even and odd columns once
//! (`split_even_odd`): output column x reads padded columns 2x, 2x + 1, 2x + 2 (, 2x + 3),
//! which are even column x, odd column x, even column x + 1 (, odd column x + 1), so every
//! tap of 16 consecutive outputs is 16 consecutive values of a split row. tract runs these as
//! an explicit pad, im2col and a matrix product (the stem on its direct kernel).

use super::tiles::{PARALLEL_MIN_PRODUCTS, RowTiles, SharedOut, TILE_P, TiledWeights, split_range};
use super::{ConvNode, Plane, plain_f32, split_even_odd};
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::cnn::Conv;

/// A dense convolution with stride 2 of one image (`[1, I, H, W]` or `[I, H, W]`) by constant
/// weights `[O, I, k, k]`, k 3 or 4, to outputs at least 16 wide, optionally with a ReLU
/// after it; inputs: the data, the bias (one value or O).
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct ConvStride2 {
    /// `[O, I k k]` on the tiles.
    pub weights: TiledWeights,
    /// The kernel's side, 3 or 4.
    pub kernel: usize,
    /// Zero padding before the first row and column.
    pub pad_before: [usize; 2],
    /// Input channels, height, width.
    pub input: [usize; 3],
    /// The output's shape: [1, O, H, W] or [O, H, W].
    pub output: TVec<usize>,
    /// A ReLU fused after it.
    pub relu: bool,
    /// Split large outputs over rayon's threads.
    pub parallel: bool,
}

kernel_op!(ConvStride2, "HmdkitConvStride2", Validation::Rounding);

impl TypedOp for ConvStride2 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(
            inputs.iter().all(|f| f.datum_type == f32::datum_type()),
            "stride-2 convolution of f32 only"
        );
        Ok(tvec!(f32::fact(&*self.output)))
    }
    as_op!();
}

impl ConvStride2 {
    /// The geometry of its input planes.
    fn plane(&self) -> Plane {
        let r = self.output.len();
        Plane {
            in_hw: [self.input[1], self.input[2]],
            out_hw: [self.output[r - 2], self.output[r - 1]],
            kernel: [self.kernel; 2],
            stride: [2, 2],
            pad: self.pad_before,
        }
    }
}

impl EvalOp for ConvStride2 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = plain_f32(&inputs[0])?;
        let bias = plain_f32(&inputs[1])?;
        let [c, h, w] = self.input;
        let o = self.weights.outputs;
        ensure!(
            x.len() == c * h * w && (bias.len() == 1 || bias.len() == o),
            "stride-2 convolution: {} input values and {} biases for {:?} -> {:?}",
            x.len(),
            bias.len(),
            self.input,
            self.output
        );
        let bias: Vec<f32> = (0..o).map(|i| bias[i % bias.len()]).collect();
        let g = self.plane();
        let plane = g.split_len();
        let mut split = vec![0f32; c * plane];
        for (p, x) in split.chunks_exact_mut(plane).zip(x.chunks_exact(h * w)) {
            split_even_odd(&g, x, p);
        }
        // SAFETY: f32 has no invalid bit patterns, and the tiles write every output value
        // (tested against the formula, widths a multiple of 16 and not).
        let mut out = unsafe { Tensor::uninitialized::<f32>(&self.output)? };
        {
            let mut view = out.try_as_plain_ram_mut()?;
            let out = view.as_slice_mut::<f32>()?;
            match self.kernel {
                3 => self.tiles::<9>(&g, &split, &bias, out),
                4 => self.tiles::<16>(&g, &split, &bias, out),
                k => bail!("stride-2 convolution: no {k}x{k} kernel"),
            }
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

impl ConvStride2 {
    /// The output planes from the split input planes; `T` is the kernel's taps.
    fn tiles<const T: usize>(&self, g: &Plane, split: &[f32], bias: &[f32], out: &mut [f32]) {
        let [ho, wo] = g.out_hw;
        let [_, s] = g.padded_hw();
        let plane = g.split_len();
        let k = self.kernel;
        let wt = &self.weights;
        let inputs = self.input[0];
        assert!(
            crate::cpu::avx2_fma()
                && k * k == T
                && wo >= TILE_P
                && wt.inputs == inputs * T
                && split.len() == inputs * plane
                && bias.len() == wt.outputs
                && out.len() == wt.outputs * ho * wo,
            "stride-2 convolution: buffers do not match {:?}",
            self.output
        );
        // Tap (ky, kx): split row 2y + ky, even column x + kx / 2 or odd column x + kx / 2.
        let even = s.div_ceil(2);
        let taps: [usize; T] = std::array::from_fn(|t| {
            let (ky, kx) = (t / k, t % k);
            ky * s + kx / 2 + if kx % 2 == 1 { even } else { 0 }
        });
        let split_blocks = self.parallel && out.len() * wt.inputs >= PARALLEL_MIN_PRODUCTS;
        let tiles = RowTiles {
            weights: wt,
            inputs,
            ci_stride: plane,
            bias,
            slope: self.relu.then_some(0.0),
            out_hw: [ho, wo],
        };
        // Split by output rows, each thread every channel of its rows (as in `pointwise`);
        // output row y reads split rows 2y .. 2y + k - 1.
        let shared = SharedOut::new(out);
        split_range(ho, 1, split_blocks, |ys| {
            tiles.rows(split, |y| 2 * y * s, taps, shared, ys)
        });
    }
}

/// A convolution that [`ConvStride2`] computes: one group, a 3x3 or 4x4 kernel, stride 2,
/// padding before each axis below the kernel's side, one image, an output at least 16 wide,
/// constant weights, a CPU with AVX2 and FMA.
pub(super) fn conv_stride2_for(
    model: &TypedModel,
    node: &TypedNode,
    conv: &Conv,
    n: &ConvNode,
    parallel: bool,
) -> Option<ConvStride2> {
    let k = n.kernel[0];
    let ok = crate::cpu::avx2_fma()
        && conv.group == 1
        && (k == 3 || k == 4)
        && n.kernel == [k, k]
        && n.stride == [2, 2]
        && n.pad_before.iter().all(|&p| p < k)
        && n.input[0] == 1
        && n.output[3] >= TILE_P;
    if !ok {
        return None;
    }
    let w = model.outlet_fact(node.inputs[1]).ok()?.konst.clone()?;
    let w = w.cast_to::<f32>().ok()?;
    let w = w.try_as_plain_ram().ok()?.as_slice::<f32>().ok()?.to_vec();
    let (i, o) = (n.input[1], n.output[1]);
    let output: TVec<usize> = match n.rank {
        4 => n.output.into(),
        _ => n.output[1..].into(),
    };
    // Rows narrower than the AVX-512 tile's 32 pixels stay on the AVX2 tiles (16 pixels).
    let weights = match n.output[3] >= 32 {
        true => TiledWeights::for_this_cpu(&w, o, i * k * k),
        false => TiledWeights::new(&w, o, i * k * k),
    };
    Some(ConvStride2 {
        weights,
        kernel: k,
        pad_before: n.pad_before,
        input: [i, n.input[2], n.input[3]],
        output,
        relu: false,
        parallel,
    })
}

#[cfg(test)]
mod tests {
    use super::super::tests::{noise, tile_blocks, values};
    use super::*;

    /// Every output against the convolution formula in f64: both kernels, the network's
    /// shapes, widths a multiple of 16 and not (the overlapping last tile), output blocks of
    /// six channels and fewer, paddings 0 to 2, one bias or one per channel, with and
    /// without the ReLU.
    #[test]
    fn stride2_conv_matches_the_formula() {
        if !crate::cpu::avx2_fma() {
            eprintln!("no AVX2 and FMA here: the stride-2 tiles are not tested");
            return;
        }
        let mut rnd = noise(99);
        for (k, i, o, [h, w], pad, after, one_bias, relu) in [
            (3, 2, 16, [192, 256], [1, 1], [1, 1], false, true),
            (4, 16, 32, [48, 64], [1, 1], [1, 1], false, false),
            (4, 32, 64, [24, 32], [1, 1], [1, 1], true, true),
            (3, 3, 7, [33, 40], [0, 2], [1, 0], false, false),
            (4, 5, 13, [20, 41], [2, 1], [0, 2], false, true),
        ] {
            let out_hw: [usize; 2] =
                std::array::from_fn(|a| ([h, w][a] + pad[a] + after[a] - k) / 2 + 1);
            let [ho, wo] = out_hw;
            let x: Vec<f32> = (0..i * h * w).map(|_| rnd()).collect();
            let kw: Vec<f32> = (0..o * i * k * k).map(|_| rnd()).collect();
            let b: Vec<f32> = (0..if one_bias { 1 } else { o }).map(|_| rnd()).collect();
            // The AVX2 tiles, and the AVX-512 ones where the CPU has them.
            for block in tile_blocks() {
                let op = ConvStride2 {
                    weights: TiledWeights::with_block(&kw, o, i * k * k, block),
                    kernel: k,
                    pad_before: pad,
                    input: [i, h, w],
                    output: tvec![1, o, ho, wo],
                    relu,
                    parallel: true,
                };
                let inputs = tvec![
                    Tensor::from_shape(&[1, i, h, w], &x).unwrap().into_tvalue(),
                    Tensor::from_shape(&[b.len()], &b).unwrap().into_tvalue(),
                ];
                let got = values(&op.eval_out_of_plan(inputs).unwrap().unwrap()[0]);
                for co in 0..o {
                    for y in 0..ho {
                        for xo in 0..wo {
                            let mut want = b[if one_bias { 0 } else { co }] as f64;
                            for ci in 0..i {
                                for t in 0..k * k {
                                    let iy = (2 * y + t / k) as isize - pad[0] as isize;
                                    let ix = (2 * xo + t % k) as isize - pad[1] as isize;
                                    if (0..h as isize).contains(&iy)
                                        && (0..w as isize).contains(&ix)
                                    {
                                        let v = x[ci * h * w + iy as usize * w + ix as usize];
                                        want += kw[(co * i + ci) * k * k + t] as f64 * v as f64;
                                    }
                                }
                            }
                            if relu {
                                want = want.max(0.0);
                            }
                            let g = got[(co * ho + y) * wo + xo] as f64;
                            assert!(
                                (g - want).abs() < 1e-4,
                                "{k}x{k} {i} -> {o} {:?}, blocks of {block}, at ({co}, {y}, {xo}): {g} vs {want}",
                                [h, w]
                            );
                        }
                    }
                }
            }
        }
    }
}
