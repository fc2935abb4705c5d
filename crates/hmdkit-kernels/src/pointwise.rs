//! 1x1 convolutions (tract's `EinSum` `NIHW,OI->NOHW`) with the residual sum and ReLU that
//! follow them, computed straight from the NCHW activations.
//!
//! tract runs such a convolution as a matrix product whose activation operand it first
//! copies into panels (`OptMatMulPack`), then adds a residual and applies a ReLU in a second
//! pass (`OptBinChain(Add+Max)`). This kernel reads each input channel's row of pixels where
//! it lies: a tile of 16 pixels by 6 output channels is summed over the input channels in
//! twelve 8-wide AVX2 registers (with AVX-512, 32 pixels by 12 channels in 24 16-wide
//! ones), and the residual and ReLU are applied as the tile is stored. It runs on x86-64
//! CPUs with AVX2 and FMA only; elsewhere tract's path stays.

use super::tiles::{PARALLEL_MIN_PRODUCTS, SharedOut, TiledWeights, split_range};
use super::{only_reader, plain_f32, relu_after};
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::binary::TypedBinOp;
use tract_onnx::tract_core::ops::einsum::EinSum;

/// `out = [max(0,] W x [+ residual][)]` for an NCHW f32 tensor `x` of `I` channels and
/// constant weights `W` of `[O, I]`; inputs: `x`, then the residual (`[N, O, H, W]`) if
/// there is one.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct PointwiseConv {
    pub weights: TiledWeights,
    pub residual: bool,
    pub relu: bool,
    /// Images, output channels, and pixels per channel plane.
    pub noc: [usize; 3],
    /// The output's shape: [N, O, H, W], or [O, H, W] for one image.
    pub output: TVec<usize>,
    /// Split large outputs over rayon's threads.
    pub parallel: bool,
}

kernel_op!(PointwiseConv, "HmdkitPointwiseConv", Validation::Rounding);

impl TypedOp for PointwiseConv {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(
            inputs.iter().all(|f| f.datum_type == f32::datum_type()),
            "1x1 convolution of f32 only"
        );
        Ok(tvec!(f32::fact(&*self.output)))
    }
    as_op!();
}

impl EvalOp for PointwiseConv {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = plain_f32(&inputs[0])?;
        let residual = match self.residual {
            true => Some(plain_f32(&inputs[1])?),
            false => None,
        };
        let [n, o, hw] = self.noc;
        let i = self.weights.inputs;
        ensure!(
            x.len() == n * i * hw && o == self.weights.outputs,
            "1x1 convolution: {} input values for weights [{o}, {i}] and output {:?}",
            x.len(),
            self.output
        );
        ensure!(
            residual.is_none_or(|r| r.len() == n * o * hw),
            "1x1 convolution: residual of the wrong size"
        );
        // SAFETY: f32 has no invalid bit patterns, and `rows` writes every value of the
        // output (tested against tract's own nodes on outputs of every size class).
        let mut out = unsafe { Tensor::uninitialized::<f32>(&self.output)? };
        {
            let mut view = out.try_as_plain_ram_mut()?;
            let out = view.as_slice_mut::<f32>()?;
            let split = self.parallel && o * hw * i >= PARALLEL_MIN_PRODUCTS;
            for img in 0..n {
                let x = &x[img * i * hw..(img + 1) * i * hw];
                let r = residual.map(|r| &r[img * o * hw..(img + 1) * o * hw]);
                let out = &mut out[img * o * hw..(img + 1) * o * hw];
                // Split by pixels, each thread all output channels of its own columns: it
                // reads only its columns of the input (split by output channels, both threads
                // read all of it, and 6-channel blocks halve unequally).
                let shared = SharedOut::new(out);
                split_range(hw, self.weights.tile_pixels(), split, |px| {
                    self.rows(x, hw, r, shared, px)
                });
            }
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

impl PointwiseConv {
    /// Pixels `px` (from a multiple of [`TiledWeights::tile_pixels`]) of every output row of one
    /// image into `out` (the image's rows); `residual` holds the same rows.
    fn rows(
        &self,
        x: &[f32],
        hw: usize,
        residual: Option<&[f32]>,
        out: SharedOut,
        px: std::ops::Range<usize>,
    ) {
        debug_assert_eq!(px.start % self.weights.tile_pixels(), 0);
        #[cfg(target_arch = "x86_64")]
        {
            let w = &self.weights;
            // SAFETY: the rewrite builds this op only where the CPU has AVX2 and FMA
            // (`cpu::avx2_fma`), with weights in blocks of 12 only where it has AVX-512F
            // (`for_this_cpu`); the slices' sizes are checked by `eval`, and each thread
            // writes only the pixels of its own range.
            unsafe {
                match w.wide() {
                    true => avx512::rows(w, x, hw, residual, self.relu, out, px),
                    false => avx2::rows(w, x, hw, residual, self.relu, out, px),
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (x, hw, residual, out, px);
            unreachable!("the rewrite is made on x86-64 only")
        }
    }
}

/// Whether a tile's input columns are copied together before it is summed: planes a whole
/// number of 4 KB pages apart put every input channel's values of a tile in the same L1
/// cache set, so where there are 64 or more input channels the copy pays; with 16 or 32 it
/// cost more than it saved on the AVX2 tiles.
fn gathers(hw: usize, inputs: usize) -> bool {
    (hw * 4).is_multiple_of(4096) && inputs >= 64
}

/// Each input channel's `tile.len() / inputs` pixels from `p0` of planes `hw` apart,
/// side by side in `tile`.
fn gather_columns(x: &[f32], hw: usize, p0: usize, tile: &mut [f32]) {
    let width = tile.len() / (x.len() / hw);
    for (k, row) in tile.chunks_exact_mut(width).enumerate() {
        row.copy_from_slice(&x[k * hw + p0..][..width]);
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::super::tiles::{SharedOut, TILE_O, TILE_P, Tile, TiledWeights};

    /// [`super::PointwiseConv::rows`] on AVX2.
    ///
    /// # Safety
    /// The CPU has AVX2 and FMA; `x` holds `I * hw` values, `out` (and `residual`) `O * hw`;
    /// `px` starts at a multiple of 16 and ends at most at `hw`, and no other thread writes
    /// those pixels of `out`.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn rows(
        w: &TiledWeights,
        x: &[f32],
        hw: usize,
        residual: Option<&[f32]>,
        relu: bool,
        out: SharedOut,
        px: std::ops::Range<usize>,
    ) {
        let inputs = w.inputs;
        let rows = w.outputs;
        assert_eq!(w.block, TILE_O, "1x1 convolution: weights in blocks of 6");
        let full = hw / TILE_P * TILE_P;
        // The last partial tile of pixels: its input columns, residual and output rows as
        // 16-wide rows, zero past the end.
        let tail = hw - full;
        let has_tail = tail > 0 && px.end > full;
        let mut x_tail = vec![0.0f32; if has_tail { inputs * TILE_P } else { 0 }];
        for (k, row) in x_tail.chunks_exact_mut(TILE_P).enumerate() {
            row[..tail].copy_from_slice(&x[k * hw + full..(k + 1) * hw]);
        }
        let mut res_tail = [0.0f32; TILE_O * TILE_P];
        let mut out_tail = [0.0f32; TILE_O * TILE_P];
        let gather = super::gathers(hw, inputs);
        let mut x_tile = vec![0.0f32; if gather { inputs * TILE_P } else { 0 }];
        for p0 in px.step_by(TILE_P) {
            if gather && p0 < full {
                super::gather_columns(x, hw, p0, &mut x_tile);
            }
            for b in (0..rows).step_by(TILE_O) {
                let height = (rows - b).min(TILE_O);
                let run = |(x, ci_stride), res, (out, out_stride)| {
                    let t = Tile {
                        x,
                        ci_stride,
                        bias: None,
                        res,
                        slope: relu.then_some(0.0),
                        out,
                        out_stride,
                        pixels: TILE_P,
                    };
                    // SAFETY: AVX2 and FMA (the caller's), weights in blocks of 6; `x`,
                    // `res` and `out` are checked by the two callers below.
                    unsafe { w.run_tile(b, t, [0]) }
                };
                let at = b * hw + p0;
                if p0 < full {
                    // Rows b.. hold 16 values from p0, in `x`, the residual and `out`.
                    let end = at + (height - 1) * hw + TILE_P;
                    let res = residual.map(|v| v[at..end].as_ptr());
                    let x = match gather {
                        true => (x_tile.as_ptr(), TILE_P),
                        false => (x[p0..].as_ptr(), hw),
                    };
                    run(x, res, (out.range(at, end), hw));
                } else {
                    let res = residual.map(|v| {
                        for r in 0..height {
                            let from = at + r * hw;
                            res_tail[r * TILE_P..r * TILE_P + tail]
                                .copy_from_slice(&v[from..from + tail]);
                        }
                        res_tail.as_ptr()
                    });
                    run(
                        (x_tail.as_ptr(), TILE_P),
                        res,
                        (out_tail.as_mut_ptr(), TILE_P),
                    );
                    for r in 0..height {
                        let to = at + r * hw;
                        let src = &out_tail[r * TILE_P..][..tail];
                        // SAFETY: `range` checks the destination; the two do not overlap.
                        unsafe {
                            std::ptr::copy_nonoverlapping(
                                src.as_ptr(),
                                out.range(to, to + tail),
                                tail,
                            )
                        };
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::super::tiles::{SharedOut, Tile, TiledWeights, avx512::PIXELS};

    /// [`super::PointwiseConv::rows`] on AVX-512: tiles of 32 pixels by 12 output channels
    /// (`w` in blocks of 12), the last tile of a plane (or of `px`) masked to the pixels
    /// there.
    ///
    /// # Safety
    /// The CPU has AVX-512F; `x` holds `I * hw` values, `out` (and `residual`) `O * hw`;
    /// `px` starts at a multiple of 32 and ends at most at `hw`, and no other thread writes
    /// those pixels of `out`.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn rows(
        w: &TiledWeights,
        x: &[f32],
        hw: usize,
        residual: Option<&[f32]>,
        relu: bool,
        out: SharedOut,
        px: std::ops::Range<usize>,
    ) {
        let inputs = w.inputs;
        let rows = w.outputs;
        assert!(
            x.len() == inputs * hw && px.end <= hw && w.block <= super::super::tiles::WIDE_ROWS,
            "1x1 convolution: pixels {px:?} of {hw}, blocks of {}",
            w.block
        );
        let gather = super::gathers(hw, inputs);
        let mut x_tile = vec![0.0f32; if gather { inputs * PIXELS } else { 0 }];
        for p0 in px.clone().step_by(PIXELS) {
            let pixels = (px.end - p0).min(PIXELS);
            let (xp, ci_stride) = if gather && pixels == PIXELS {
                super::gather_columns(x, hw, p0, &mut x_tile);
                (x_tile.as_ptr(), PIXELS)
            } else {
                (x[p0..].as_ptr(), hw)
            };
            for b in (0..rows).step_by(w.block) {
                let height = (rows - b).min(w.block);
                let at = b * hw + p0;
                // Rows b.. hold the tile's pixels from p0, in the residual and `out`.
                let end = at + (height - 1) * hw + pixels;
                let t = Tile {
                    x: xp,
                    ci_stride,
                    bias: None,
                    res: residual.map(|v| v[at..end].as_ptr()),
                    slope: relu.then_some(0.0),
                    out: out.range(at, end),
                    out_stride: hw,
                    pixels,
                };
                // SAFETY: AVX-512F (the caller's), weights in blocks of 12; every input
                // channel's plane holds the tile's pixels from `p0` (`x` holds `inputs * hw`
                // values, checked), or the gathered copy does; `res` and `out` are checked
                // by the slicing and `range` above.
                unsafe { w.run_tile(b, t, [0]) };
            }
        }
    }
}

/// `EinSum` `NIHW,OI->NOHW` of f32 data and constant weights, then optionally `Add` of a
/// tensor of the output's shape (the residual), then optionally `Max` with 0 (ReLU): the
/// replacement node, the last node it replaces, and its inputs.
pub(super) fn pointwise_for(
    model: &TypedModel,
    node: &TypedNode,
    parallel: bool,
) -> Option<(PointwiseConv, usize, TVec<OutletId>)> {
    if !crate::cpu::avx2_fma() {
        return None;
    }
    let op = node.op().downcast_ref::<EinSum>()?;
    let [x, w] = [*node.inputs.first()?, *node.inputs.get(1)?];
    let xf = model.outlet_fact(x).ok()?;
    let wf = model.outlet_fact(w).ok()?;
    let input = xf.shape.as_concrete()?;
    let out_fact = model.outlet_fact(OutletId::new(node.id, 0)).ok()?;
    let output: TVec<usize> = out_fact.shape.as_concrete()?.into();
    // Images in, images out: with N, or one image without (tract drops a unit N in parts of
    // a graph).
    let images = |axes: &str, shape: &[usize]| match (axes, shape.len()) {
        ("NIHW" | "NOHW", 4) => Some(shape[0]),
        ("IHW" | "OHW", 3) => Some(1),
        _ => None,
    };
    let axes = op.axes.to_string();
    let (from, to) = axes.split_once("->")?;
    let (x_axes, w_axes) = from.split_once(',')?;
    let n = images(x_axes, input)?;
    let ok = w_axes == "OI"
        && images(to, &output)? == n
        && node.inputs.len() == 2
        && op.q_params.is_none()
        && op.operating_dt == f32::datum_type()
        && xf.datum_type == f32::datum_type()
        && input[input.len() - 2..] == output[output.len() - 2..]
        && output[output.len() - 3] > 1
        && wf.shape.as_concrete() == Some(&[output[output.len() - 3], input[input.len() - 3]][..]);
    if !ok {
        return None;
    }
    let [i, o] = [input[input.len() - 3], output[output.len() - 3]];
    let hw = output[output.len() - 2..].iter().product();
    let k = wf.konst.as_ref()?.cast_to::<f32>().ok()?;
    let weights =
        TiledWeights::for_this_cpu(k.try_as_plain_ram().ok()?.as_slice::<f32>().ok()?, o, i);
    let mut inputs = tvec![x];
    let mut last = node.id;
    let bin = |n: &TypedNode, name: &str| {
        n.op()
            .downcast_ref::<TypedBinOp>()
            .is_some_and(|b| b.0.name() == name && n.inputs.len() == 2)
    };
    let same_shape = |o: OutletId| {
        model
            .outlet_fact(o)
            .is_ok_and(|f| f.shape == out_fact.shape)
    };
    // The input of a two-input node `n` other than `last`'s output, if it is another.
    let other_input = |n: &TypedNode, last: usize| {
        let me = OutletId::new(last, 0);
        let other = if n.inputs[0] == me {
            n.inputs[1]
        } else {
            n.inputs[0]
        };
        (other != me).then_some(other)
    };
    let mut residual = false;
    if let Some(add) = only_reader(model, last).filter(|n| bin(n, "Add")) {
        let other = other_input(add, last)?;
        let f = model.outlet_fact(other).ok()?;
        if same_shape(other)
            && same_shape(OutletId::new(add.id, 0))
            && f.datum_type == f32::datum_type()
        {
            inputs.push(other);
            residual = true;
            last = add.id;
        }
    }
    let max = relu_after(model, last);
    let relu = max.is_some();
    last = max.unwrap_or(last);
    let new = PointwiseConv {
        weights,
        residual,
        relu,
        noc: [n, o, hw],
        output,
        parallel,
    };
    Some((new, last, inputs))
}

#[cfg(test)]
mod tests {
    use super::super::rewrite;
    use super::super::tests::{noise, tile_blocks, values};
    use super::*;
    use tract_onnx::tract_core::axes::AxesMapping;
    use tract_onnx::tract_core::ops::math::{add, max};

    /// tract's own nodes are the reference: a model of `EinSum` [-> `Add`] [-> `Max` 0] is
    /// run before and after [`rewrite`] fuses it into one [`PointwiseConv`].
    #[test]
    fn pointwise_convolutions_match_tracts_nodes() {
        if !crate::cpu::avx2_fma() {
            eprintln!("SKIPPED: this CPU has no AVX2 and FMA; the kernel is not used here");
            return;
        }
        let mut rnd = noise(99);
        // Axes, [N, I, H, W], O: pixels per image a multiple of 16 or not, every height of
        // the last block of output channels (1-6), one and several threads' worth of
        // outputs (split by pixels, the last part ending in a partial tile), and the forms
        // without N that tract makes of one image.
        let nchw = "NIHW,OI->NOHW";
        let cases = [
            (nchw, [1, 64, 24, 32], 64, true, true, true),
            (nchw, [1, 256, 24, 32], 64, false, true, true),
            (nchw, [1, 256, 12, 13], 64, true, true, true),
            (nchw, [1, 192, 6, 8], 192, true, true, false),
            (nchw, [2, 7, 5, 7], 6, true, false, false),
            (nchw, [1, 3, 1, 30], 5, false, false, true),
            (nchw, [1, 16, 48, 64], 32, false, true, true),
            (nchw, [1, 9, 2, 2], 2, true, true, false),
            (nchw, [1, 5, 4, 4], 9, true, true, false),
            (nchw, [1, 4, 3, 11], 7, false, true, false),
            (nchw, [1, 70, 4, 12], 13, true, true, true),
            (nchw, [1, 64, 3, 17], 12, false, false, true),
            ("IHW,OI->OHW", [1, 32, 48, 64], 32, true, true, true),
            ("NIHW,OI->OHW", [1, 13, 3, 5], 3, false, true, false),
            ("IHW,OI->NOHW", [1, 6, 2, 9], 8, true, false, false),
        ];
        for (axes, [n, i, h, w], o, residual, relu, parallel) in cases {
            let what = format!(
                "{axes} {:?} -> {o}, residual {residual}, relu {relu}",
                [n, i, h, w]
            );
            let shape = |with_n: bool, c: usize| match with_n {
                true => tvec![n, c, h, w],
                false => tvec![c, h, w],
            };
            let (x_shape, y_shape) = (
                shape(axes.starts_with('N'), i),
                shape(axes.contains(">N"), o),
            );
            let mut model = TypedModel::default();
            let x = model.add_source("x", f32::fact(&*x_shape)).unwrap();
            let r = model.add_source("r", f32::fact(&*y_shape)).unwrap();
            let wv: Vec<f32> = (0..o * i).map(|_| rnd()).collect();
            let wt = model
                .add_const("w", Tensor::from_shape(&[o, i], &wv).unwrap())
                .unwrap();
            let mapping: AxesMapping = axes.parse().unwrap();
            let mut y = model
                .wire_node("einsum", EinSum::new(mapping, f32::datum_type()), &[x, wt])
                .unwrap();
            if residual {
                y = model.wire_node("add", add(), &[r, y[0]]).unwrap();
            }
            if relu {
                let zero = Tensor::zero::<f32>(&vec![1; y_shape.len()]).unwrap();
                let zero = model.add_const("zero", zero).unwrap();
                y = model.wire_node("relu", max(), &[y[0], zero]).unwrap();
            }
            model.select_output_outlets(&y).unwrap();
            let data = |len: usize, rnd: &mut dyn FnMut() -> f32| {
                (0..len).map(|_| rnd()).collect::<Vec<f32>>()
            };
            let xs = Tensor::from_shape(&x_shape, &data(n * i * h * w, &mut rnd)).unwrap();
            let rs = Tensor::from_shape(&y_shape, &data(n * o * h * w, &mut rnd)).unwrap();
            let run = |m: TypedModel| {
                let out = m
                    .into_runnable()
                    .unwrap()
                    .run(tvec![xs.clone().into_tvalue(), rs.clone().into_tvalue()])
                    .unwrap();
                (out[0].shape().to_vec(), values(&out[0]))
            };
            let want = run(model.clone());
            let done = rewrite(&mut model, parallel).unwrap();
            assert_eq!(done.pointwise, 1, "{what}");
            let (id, node) = model
                .nodes()
                .iter()
                .find_map(|n| Some((n.id, n.op().downcast_ref::<PointwiseConv>()?.clone())))
                .expect("a fused node");
            assert_eq!((node.residual, node.relu), (residual, relu), "{what}");
            assert_eq!(node.weights.wide(), crate::cpu::avx512(), "{what}");
            // Both tile kernels where the CPU has both.
            for block in tile_blocks() {
                let mut m = model.clone();
                m.node_mut(id).op = Box::new(PointwiseConv {
                    weights: node.weights.reblocked(block),
                    ..node.clone()
                });
                let got = run(m);
                assert_eq!(got.0, want.0, "{what}");
                for (g, w) in got.1.iter().zip(&want.1) {
                    assert!(
                        (g - w).abs() < 1e-5,
                        "{what}, blocks of {block}: {g} vs {w}"
                    );
                }
            }
        }
    }
}
