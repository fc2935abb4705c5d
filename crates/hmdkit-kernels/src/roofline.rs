//! What the machine's arithmetic allows a model: the multiply-adds of one step, counted on
//! tract's graph, and the measured peak rate of this CPU's fused multiply-add units.
//!
//! Together they bound the step rate of any engine that computes the graph as written: at
//! least `multiply-adds / (threads x peak)` seconds per step, with every cycle of every core
//! doing nothing but full-width fused multiply-adds. `hmdkit bench run` prints the bound and
//! the share of it tract reaches.

use std::collections::BTreeMap;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::internal::DimLike;
use tract_onnx::tract_core::ops::cnn::Conv;
use tract_onnx::tract_core::ops::einsum::EinSum;

/// Multiply-adds of one step by kind of node ([`MultiplyAdds::KINDS`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct MultiplyAdds {
    pub by_kind: BTreeMap<&'static str, u64>,
}

impl MultiplyAdds {
    /// The kinds, in the order they are printed.
    pub const KINDS: [&'static str; 4] = [
        "matrix products (1x1 convolutions, Gemm)",
        "dense convolutions",
        "depthwise convolutions",
        "grouped convolutions",
    ];

    /// Every counted multiply-add.
    pub fn total(&self) -> u64 {
        self.by_kind.values().sum()
    }

    /// Count the convolutions (tract's `Conv`) and matrix products (`EinSum`) of a typed,
    /// decluttered model with concrete shapes: a convolution does output size x kernel size
    /// x input channels per group, a product one multiply-add per combination of its axes.
    pub fn count(model: &TypedModel) -> TractResult<Self> {
        let mut by_kind = BTreeMap::new();
        for node in model.nodes() {
            let counted = if let Some(conv) = node.op_as::<Conv>() {
                let output = model.outlet_fact(OutletId::new(node.id, 0))?;
                let outputs = output.shape.volume().to_usize()?;
                let kernel: usize = conv.pool_spec.kernel_shape.iter().product();
                let per_group = conv.input_channels() / conv.group;
                let kind = if conv.group == 1 {
                    if kernel == 1 { 0 } else { 1 }
                } else if per_group == 1 {
                    2
                } else {
                    3
                };
                Some((kind, outputs * kernel * per_group))
            } else if let Some(einsum) = node.op_as::<EinSum>() {
                let mut product = 1usize;
                for axis in einsum.axes.iter_all_axes() {
                    // An axis only in the output (`NIHW,I->NOHW`) has its size there.
                    let input = axis
                        .inputs
                        .iter()
                        .enumerate()
                        .find_map(|(slot, p)| p.first().map(|&pos| (node.inputs[slot], pos)));
                    let output = axis.outputs[0]
                        .first()
                        .map(|&pos| (OutletId::new(node.id, 0), pos));
                    let (outlet, pos) = input
                        .or(output)
                        .ok_or_else(|| anyhow::anyhow!("{}: an axis in no tensor", node.name))?;
                    product *= model.outlet_fact(outlet)?.shape[pos].to_usize()?;
                }
                Some((0, product))
            } else {
                None
            };
            if let Some((kind, n)) = counted {
                *by_kind.entry(Self::KINDS[kind]).or_insert(0) += n as u64;
            }
        }
        Ok(Self { by_kind })
    }
}

/// Full-width fused multiply-adds in one timed run of each thread.
const PEAK_ITERATIONS: u64 = 20_000_000;

/// The vector width hmdkit's kernels run at here, in f32 lanes: 16 where they use AVX-512
/// ([`crate::cpu::avx512`]), else 8 (AVX2).
pub fn fma_lanes() -> usize {
    match crate::cpu::avx512() {
        true => 16,
        false => 8,
    }
}

/// The measured peak of this CPU's fused multiply-add units with `threads` threads busy at
/// once, at the width of [`fma_lanes`]: median over 3 runs of the mean per thread, in f32
/// multiply-adds per second. `None` without AVX2 and FMA.
pub fn fma_peak_per_thread(threads: usize) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        if !crate::cpu::avx2_fma() {
            return None;
        }
        let mut runs: Vec<f64> = (0..3)
            .map(|_| {
                let rates: Vec<f64> = std::thread::scope(|s| {
                    let handles: Vec<_> = (0..threads.max(1))
                        .map(|_| {
                            s.spawn(|| {
                                let t = std::time::Instant::now();
                                let lanes = fma_lanes();
                                // SAFETY: AVX2 and FMA were detected above, AVX-512F where
                                // there are 16 lanes.
                                std::hint::black_box(unsafe {
                                    match lanes {
                                        16 => fma_loop_512(PEAK_ITERATIONS),
                                        _ => fma_loop(PEAK_ITERATIONS),
                                    }
                                });
                                (PEAK_ITERATIONS * FMA_CHAINS as u64 * lanes as u64) as f64
                                    / t.elapsed().as_secs_f64()
                            })
                        })
                        .collect();
                    handles
                        .into_iter()
                        .map(|h| h.join().unwrap_or(0.0))
                        .collect()
                });
                rates.iter().sum::<f64>() / rates.len() as f64
            })
            .collect();
        runs.sort_by(f64::total_cmp);
        Some(runs[1])
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = threads;
        None
    }
}

/// Independent accumulators: enough to cover the FMA latency on both FMA pipes (4-5 cycles
/// by 2 pipes on current x86 cores), within the 16 vector registers.
#[cfg(target_arch = "x86_64")]
const FMA_CHAINS: usize = 12;

/// `iterations` x [`FMA_CHAINS`] dependent-per-chain 8-lane fused multiply-adds.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn fma_loop(iterations: u64) -> f32 {
    use std::arch::x86_64::*;
    let m = _mm256_set1_ps(std::hint::black_box(0.999_9));
    let c = _mm256_set1_ps(std::hint::black_box(1e-4));
    let mut acc = [_mm256_setzero_ps(); FMA_CHAINS];
    for _ in 0..iterations {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, m, c);
        }
    }
    let mut sum = _mm256_setzero_ps();
    for a in acc {
        sum = _mm256_add_ps(sum, a);
    }
    _mm256_cvtss_f32(sum)
}

/// [`fma_loop`] with 16-lane AVX-512 fused multiply-adds.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn fma_loop_512(iterations: u64) -> f32 {
    use std::arch::x86_64::*;
    let m = _mm512_set1_ps(std::hint::black_box(0.999_9));
    let c = _mm512_set1_ps(std::hint::black_box(1e-4));
    let mut acc = [_mm512_setzero_ps(); FMA_CHAINS];
    for _ in 0..iterations {
        for a in acc.iter_mut() {
            *a = _mm512_fmadd_ps(*a, m, c);
        }
    }
    let mut sum = _mm512_setzero_ps();
    for a in acc {
        sum = _mm512_add_ps(sum, a);
    }
    _mm512_reduce_add_ps(sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3x3 convolution, a depthwise one and a product, counted by hand.
    #[test]
    fn counts_convolutions_and_products_by_hand() {
        use tract_onnx::tract_core::ops::cnn::conv::KernelFormat;
        use tract_onnx::tract_core::ops::cnn::{PaddingSpec, PoolSpec};
        use tract_onnx::tract_core::ops::nn::DataFormat;
        let mut model = TypedModel::default();
        let x = model.add_source("x", f32::fact([1, 4, 10, 12])).unwrap();
        let conv = |input: usize, output: usize, group: usize| Conv {
            pool_spec: PoolSpec {
                data_format: DataFormat::NCHW,
                kernel_shape: tvec!(3, 3),
                padding: PaddingSpec::SameUpper,
                dilations: None,
                strides: None,
                input_channels: input,
                output_channels: output,
            },
            kernel_fmt: KernelFormat::OIHW,
            group,
            q_params: None,
        };
        let w = model
            .add_const("w", Tensor::zero::<f32>(&[6, 4, 3, 3]).unwrap())
            .unwrap();
        let b = model
            .add_const("b", Tensor::zero::<f32>(&[6]).unwrap())
            .unwrap();
        let y = model.wire_node("dense", conv(4, 6, 1), &[x, w, b]).unwrap()[0];
        let wd = model
            .add_const("wd", Tensor::zero::<f32>(&[6, 1, 3, 3]).unwrap())
            .unwrap();
        let y = model.wire_node("dw", conv(6, 6, 6), &[y, wd, b]).unwrap()[0];
        let wm = model
            .add_const("wm", Tensor::zero::<f32>(&[5, 6]).unwrap())
            .unwrap();
        let mapping = "NIHW,OI->NOHW".parse().unwrap();
        model
            .wire_node("pw", EinSum::new(mapping, f32::datum_type()), &[y, wm])
            .unwrap();
        let counted = MultiplyAdds::count(&model).unwrap();
        let px = 10u64 * 12;
        let expect = |k: usize| counted.by_kind.get(MultiplyAdds::KINDS[k]).copied();
        assert_eq!(expect(1), Some(px * 6 * 9 * 4));
        assert_eq!(expect(2), Some(px * 6 * 9));
        assert_eq!(expect(0), Some(px * 5 * 6));
        assert_eq!(expect(3), None);
        assert_eq!(counted.total(), px * (6 * 9 * 4 + 6 * 9 + 5 * 6));
    }
}
