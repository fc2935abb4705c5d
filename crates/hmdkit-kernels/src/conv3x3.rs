//! Dense 3x3 convolutions with stride 1 and padding 1 (the ConfNet's three), on the tile
//! kernel of `tiles`: each input plane is copied once with a zero border, and a tile of 16
//! pixels of one output row by 6 output channels sums its input channels' nine taps straight
//! from the padded planes. tract runs these as an im2col matrix product. Convolutions of
//! many input channels run by Winograd's F(4x4, 3x3) or F(2x2, 3x3) instead (`winograd`).

use super::tiles::{PARALLEL_MIN_PRODUCTS, RowTiles, SharedOut, TILE_P, TiledWeights, split_range};
use super::winograd::{self, WinogradTile, WinogradWeights};
use super::{ConvNode, plain_f32};
use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::*;
use tract_onnx::tract_core::ops::cnn::Conv;

thread_local! {
    /// The transformed planes and products of the last Winograd convolution run on this
    /// thread, kept for the next: allocating and zeroing them (megabytes) every step costs a
    /// visible share of it.
    static SCRATCH: std::cell::Cell<Vec<f32>> = const { std::cell::Cell::new(Vec::new()) };
}

/// Transformed values per channel in a band of a Winograd convolution (at least one block
/// row): 1152 keep the 32 -> 64 ConfNet convolution's transformed planes and products
/// (0.45 MB by F(4x4): two block rows of 16 blocks) in the L2 cache.
const WINOGRAD_BAND_VALUES: usize = 1152;

/// Input channels from which a convolution runs by Winograd's F(m x m, 3x3): below 32 it
/// saved too little to trade the direct sum's accuracy for.
const WINOGRAD_MIN_INPUTS: usize = 32;

/// The Winograd form for a convolution of `i` input channels to `h x w` outputs, if one
/// gains: enough input channels for the products to run at the tile kernel's speed, and
/// whole m x m blocks, 16 at a time across a row; F(4x4) before F(2x2).
fn winograd_tile(i: usize, h: usize, w: usize) -> Option<&'static WinogradTile> {
    if i < WINOGRAD_MIN_INPUTS {
        return None;
    }
    [&WinogradTile::F4, &WinogradTile::F2]
        .into_iter()
        .find(|t| {
            h.is_multiple_of(t.m) && w.is_multiple_of(t.m) && (w / t.m).is_multiple_of(TILE_P)
        })
}

/// Dense 3x3 convolution, stride 1, zero padding 1, of one f32 image (`[1, I, H, W]` or
/// `[I, H, W]`, at least 16 wide) by constant weights `[O, I, 3, 3]`; inputs: the data, the
/// bias (one value or O).
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct Conv3x3 {
    pub weights: Conv3x3Weights,
    /// Input channels.
    pub inputs: usize,
    /// Output channels, height, width.
    pub ohw: [usize; 3],
    /// The output's shape: [1, O, H, W] or [O, H, W].
    pub output: TVec<usize>,
    /// A PReLU fused after it: the bits of its one slope.
    pub prelu_slope_bits: Option<u32>,
    /// Split large outputs over rayon's threads.
    pub parallel: bool,
}

/// The weights of a [`Conv3x3`], in the form of the way it is computed.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub enum Conv3x3Weights {
    /// The direct sum over taps: `[O, I * 9]` on the tiles.
    Direct(TiledWeights),
    /// Winograd's F(4x4, 3x3) or F(2x2, 3x3), as the weights' block size says.
    Winograd(WinogradWeights),
}

kernel_op!(Conv3x3, "HmdkitConv3x3", Validation::Rounding);

impl TypedOp for Conv3x3 {
    fn output_facts(&self, inputs: &[&TypedFact]) -> TractResult<TVec<TypedFact>> {
        ensure!(
            inputs.iter().all(|f| f.datum_type == f32::datum_type()),
            "3x3 convolution of f32 only"
        );
        Ok(tvec!(f32::fact(&*self.output)))
    }
    as_op!();
}

impl EvalOp for Conv3x3 {
    op_out_of_plan!();

    fn eval(&self, _ctx: &EvalContext, inputs: TVec<TValue>) -> TractResult<TVec<TValue>> {
        let x = plain_f32(&inputs[0])?;
        let bias = plain_f32(&inputs[1])?;
        let [o, h, w] = self.ohw;
        let i = self.inputs;
        ensure!(
            x.len() == i * h * w && (bias.len() == 1 || bias.len() == o),
            "3x3 convolution: {} input values and {} biases for {i} -> {:?}",
            x.len(),
            bias.len(),
            self.ohw
        );
        let bias: Vec<f32> = match bias.len() {
            1 => vec![bias[0]; o],
            _ => bias.to_vec(),
        };
        // Every input plane with a zero border of one value.
        let (hp, wp) = (h + 2, w + 2);
        let mut padded = vec![0.0f32; i * hp * wp];
        for (plane, src) in padded.chunks_exact_mut(hp * wp).zip(x.chunks_exact(h * w)) {
            for (row, s) in plane[wp..].chunks_exact_mut(wp).zip(src.chunks_exact(w)) {
                row[1..=w].copy_from_slice(s);
            }
        }
        // SAFETY: f32 has no invalid bit patterns, and `rows` and `winograd` write every
        // output value (tested against the formula, planes of widths a multiple of 16 and
        // not).
        let mut out = unsafe { Tensor::uninitialized::<f32>(&self.output)? };
        {
            let mut view = out.try_as_plain_ram_mut()?;
            let out = view.as_slice_mut::<f32>()?;
            match &self.weights {
                Conv3x3Weights::Winograd(wg) => self.winograd(wg, &padded, &bias, out),
                Conv3x3Weights::Direct(wt) => {
                    let split = self.parallel && o * h * w * i * 9 >= PARALLEL_MIN_PRODUCTS;
                    // Split by output rows, each thread every channel of its rows (as in
                    // `pointwise`).
                    let shared = SharedOut::new(out);
                    split_range(h, 1, split, |ys| self.rows(wt, &padded, &bias, shared, ys));
                }
            }
        }
        Ok(tvec!(out.into_tvalue()))
    }
}

impl Conv3x3 {
    /// The whole output by Winograd's F(m x m, 3x3), from the zero-bordered input planes,
    /// in bands of block rows (m output rows each) whose transformed planes and products
    /// fit the L2 cache; with `parallel`, the bands split over rayon's threads.
    fn winograd(&self, wg: &WinogradWeights, padded: &[f32], bias: &[f32], out: &mut [f32]) {
        use rayon::prelude::*;
        let tile = wg.tile();
        let [o, h, w] = self.ohw;
        let (m, values) = (tile.m, tile.values());
        let (th, tw) = (h / m, w / m);
        let (wp, plane) = (w + 2, (h + 2) * (w + 2));
        assert!(
            padded.len() == self.inputs * plane
                && out.len() == o * h * w
                && bias.len() == o
                && h.is_multiple_of(m)
                && w.is_multiple_of(m)
                && tw.is_multiple_of(TILE_P),
            "Winograd convolution: buffers do not match {:?}",
            self.ohw
        );
        let band_rows = (WINOGRAD_BAND_VALUES / (values * tw)).max(1);
        let slope = self.prelu_slope_bits.map(f32::from_bits);
        let out = SharedOut::new(out);
        let scratch_in = winograd::input_scratch(tile, tw);
        let scratch_out = winograd::output_scratch(tile, tw);
        let band = |ty0: usize| {
            let nty = band_rows.min(th - ty0);
            let blocks = nty * tw;
            // Each channel's transformed planes, the next channel's a cache line further
            // than right after them: strides of whole pages would map every channel's values
            // for a tile to the same L1 cache set.
            let stride = values * blocks + 16;
            let mut scratch = SCRATCH.take();
            scratch.resize(
                (self.inputs + o) * stride + scratch_in.max(scratch_out),
                0.0,
            );
            let (v, rest) = scratch.split_at_mut(self.inputs * stride);
            let (y, rows) = rest.split_at_mut(o * stride);
            for (vc, pc) in v.chunks_exact_mut(stride).zip(padded.chunks_exact(plane)) {
                let rows_in = &pc[m * ty0 * wp..(m * (ty0 + nty) + 2) * wp];
                let vc = &mut vc[..values * blocks];
                winograd::input_transform(tile, rows_in, [nty, tw], vc, &mut rows[..scratch_in]);
            }
            winograd::products(wg, v, [blocks, stride], y);
            for (c, yc) in y.chunks_exact(stride).enumerate() {
                // SAFETY: output rows m ty0 .. m (ty0 + nty) of plane c lie inside `out`
                // (checked above), and no other band writes them.
                let (from, len) = (c * h * w + m * ty0 * w, m * nty * w);
                let oc =
                    unsafe { std::slice::from_raw_parts_mut(out.range(from, from + len), len) };
                winograd::output_transform(
                    tile,
                    &yc[..values * blocks],
                    [nty, tw],
                    bias[c],
                    slope,
                    oc,
                    &mut rows[..scratch_out],
                );
            }
            SCRATCH.set(scratch);
        };
        let starts = (0..th).step_by(band_rows);
        match self.parallel && rayon::current_num_threads() > 1 {
            true => starts.collect::<Vec<_>>().into_par_iter().for_each(band),
            false => starts.for_each(band),
        }
    }

    /// Output rows `ys` of every output plane, from the zero-bordered input planes by the
    /// direct sum with weights `wt`, into `out` (the whole output; no other thread writes
    /// these rows).
    fn rows(
        &self,
        wt: &TiledWeights,
        padded: &[f32],
        bias: &[f32],
        out: SharedOut,
        ys: std::ops::Range<usize>,
    ) {
        let [_, h, w] = self.ohw;
        let wp = w + 2;
        assert!(
            padded.len() == self.inputs * (h + 2) * wp,
            "3x3 convolution: buffers do not match {:?}",
            self.ohw
        );
        let taps = [0, 1, 2, wp, wp + 1, wp + 2, 2 * wp, 2 * wp + 1, 2 * wp + 2];
        let tiles = RowTiles {
            weights: wt,
            inputs: self.inputs,
            ci_stride: (h + 2) * wp,
            bias,
            slope: self.prelu_slope_bits.map(f32::from_bits),
            out_hw: [h, w],
        };
        // Output row y reads padded rows y .. y + 2.
        tiles.rows(padded, |y| y * wp, taps, out, ys);
    }
}

/// A convolution that [`Conv3x3`] computes: one group, 3x3, stride 1, padding 1 on each
/// side, one image of at least 16 columns, constant weights.
pub(super) fn conv3x3_for(
    model: &TypedModel,
    node: &TypedNode,
    conv: &Conv,
    n: &ConvNode,
    parallel: bool,
) -> Option<Conv3x3> {
    let ok = crate::cpu::avx2_fma()
        && conv.group == 1
        && n.kernel == [3, 3]
        && n.stride == [1, 1]
        && n.pad_before == [1, 1]
        && n.output[2..] == n.input[2..]
        && n.input[0] == 1
        && n.input[3] >= TILE_P;
    if !ok {
        return None;
    }
    let k = model.outlet_fact(node.inputs[1]).ok()?.konst.clone()?;
    let k = k.cast_to::<f32>().ok()?;
    let [i, o] = [n.input[1], n.output[1]];
    let k = k.try_as_plain_ram().ok()?.as_slice::<f32>().ok()?.to_vec();
    let [h, w] = [n.output[2], n.output[3]];
    let weights = match winograd_tile(i, h, w) {
        Some(tile) => Conv3x3Weights::Winograd(WinogradWeights::new(tile, &k, o, i)),
        None => Conv3x3Weights::Direct(TiledWeights::for_this_cpu(&k, o, i * 9)),
    };
    let output = model
        .outlet_fact(OutletId::new(node.id, 0))
        .ok()?
        .shape
        .as_concrete()?
        .into();
    Some(Conv3x3 {
        weights,
        inputs: i,
        ohw: [o, n.output[2], n.output[3]],
        output,
        prelu_slope_bits: None,
        parallel,
    })
}

/// The [`Conv3x3`] node at `x` with the PReLU of slope `slope` that reads it fused in, if
/// that PReLU's three nodes (the test, the product, the select `iff`) alone read it: the
/// fused node and its inputs.
pub(super) fn with_prelu(
    model: &TypedModel,
    iff: &TypedNode,
    x: OutletId,
    slope: f32,
) -> Option<(Conv3x3, TVec<OutletId>)> {
    let conv = model.node(x.node);
    let op = conv.op().downcast_ref::<Conv3x3>()?;
    let prelu = [iff.id, iff.inputs.first()?.node, iff.inputs.get(1)?.node];
    let outputs = model.output_outlets().ok()?;
    let only_prelu = |n: usize, readers: &[usize]| {
        !outputs.contains(&OutletId::new(n, 0))
            && model.node(n).outputs[0]
                .successors
                .iter()
                .all(|s| readers.contains(&s.node))
    };
    let ok = op.prelu_slope_bits.is_none()
        && x.slot == 0
        && only_prelu(x.node, &prelu)
        && only_prelu(prelu[1], &[iff.id])
        && only_prelu(prelu[2], &[iff.id]);
    ok.then(|| {
        let fused = Conv3x3 {
            prelu_slope_bits: Some(slope.to_bits()),
            ..op.clone()
        };
        (fused, conv.inputs.iter().copied().collect())
    })
}

#[cfg(test)]
mod tests {
    use super::super::tests::{noise, tile_blocks, values};
    use super::*;

    /// The convolution formula in f64, zero outside the plane.
    fn direct(
        x: &[f32],
        k: &[f32],
        b: &[f32],
        [i, o, h, w]: [usize; 4],
        slope: Option<f32>,
    ) -> Vec<f64> {
        let mut out = vec![0.0; o * h * w];
        for oc in 0..o {
            for y in 0..h {
                for xx in 0..w {
                    let mut s = b[if b.len() == 1 { 0 } else { oc }] as f64;
                    for c in 0..i {
                        for dy in 0..3 {
                            for dx in 0..3 {
                                let (yy, xs) = (y + dy, xx + dx);
                                if (1..=h).contains(&yy) && (1..=w).contains(&xs) {
                                    s += k[((oc * i + c) * 3 + dy) * 3 + dx] as f64
                                        * x[(c * h + yy - 1) * w + xs - 1] as f64;
                                }
                            }
                        }
                    }
                    out[(oc * h + y) * w + xx] = match slope {
                        Some(a) if s < 0.0 => s * a as f64,
                        _ => s,
                    };
                }
            }
        }
        out
    }

    #[test]
    fn conv3x3_matches_the_formula() {
        if !crate::cpu::avx2_fma() {
            eprintln!("SKIPPED: this CPU has no AVX2 and FMA; the kernel is not used here");
            return;
        }
        let mut rnd = noise(7);
        // [I, O, H, W], one bias or per channel, a PReLU after or not, split over threads
        // or not: the ConfNet's three, widths a multiple of 16 and not, every height of the
        // last channel block.
        // Winograd's F(4x4) and F(2x2) (where the sizes allow them) and the direct sum.
        let (f4, f2) = (Some(&WinogradTile::F4), Some(&WinogradTile::F2));
        for (dims, one_bias, slope, parallel, by_winograd) in [
            ([32, 64, 48, 64], false, Some(0.25), true, f4),
            ([32, 64, 48, 64], false, Some(0.25), true, f2),
            ([32, 64, 48, 64], false, Some(0.25), true, None),
            ([16, 32, 48, 64], false, None, false, f4),
            ([16, 32, 48, 64], false, None, false, f2),
            ([16, 32, 48, 64], false, None, false, None),
            ([5, 8, 12, 128], true, Some(-0.5), true, f4),
            ([4, 6, 12, 64], false, None, false, f4),
            ([8, 7, 8, 32], true, Some(0.0), false, f2),
            ([9, 13, 10, 32], false, None, true, f2),
            ([1, 16, 48, 64], true, Some(-0.5), false, None),
            ([3, 7, 5, 17], false, Some(0.0), false, None),
            ([2, 11, 1, 16], true, None, true, None),
            ([4, 9, 3, 40], false, None, false, None),
        ] {
            let [i, o, h, w] = dims;
            let x: Vec<f32> = (0..i * h * w).map(|_| rnd()).collect();
            let k: Vec<f32> = (0..o * i * 9).map(|_| rnd()).collect();
            let b: Vec<f32> = (0..if one_bias { 1 } else { o }).map(|_| rnd()).collect();
            // The AVX2 tiles, and the AVX-512 ones where the CPU has them.
            for block in tile_blocks() {
                let op = Conv3x3 {
                    weights: match by_winograd {
                        Some(t) => Conv3x3Weights::Winograd(
                            WinogradWeights::new(t, &k, o, i).reblocked(block),
                        ),
                        None => {
                            Conv3x3Weights::Direct(TiledWeights::with_block(&k, o, i * 9, block))
                        }
                    },
                    inputs: i,
                    ohw: [o, h, w],
                    output: tvec![1, o, h, w],
                    prelu_slope_bits: slope.map(f32::to_bits),
                    parallel,
                };
                let out = op
                    .eval_out_of_plan(tvec![
                        Tensor::from_shape(&[1, i, h, w], &x).unwrap().into_tvalue(),
                        Tensor::from_shape(&[b.len()], &b).unwrap().into_tvalue(),
                    ])
                    .unwrap()
                    .unwrap();
                assert_eq!(out[0].shape(), &[1, o, h, w]);
                let got = values(&out[0]);
                for (n, (g, want)) in got.iter().zip(direct(&x, &k, &b, dims, slope)).enumerate() {
                    assert!(
                        (*g as f64 - want).abs() < 1e-4,
                        "{dims:?}, Winograd {:?}, blocks of {block}, value {n}: {g} vs {want}",
                        by_winograd.map(|t| t.m)
                    );
                }
            }
        }
    }
}
