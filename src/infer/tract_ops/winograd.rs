//! Winograd's F(2x2, 3x3) for [`super::Conv3x3`]: each 4x4 block of the zero-bordered input
//! (every 2x2 block of output pixels) is transformed into 16 values, the 16 transformed
//! weight matrices multiply them (16 products of `[O, I]` by `[I, blocks]` on the tile
//! kernel: 2.25 times fewer multiply-adds than the direct sum), and each product block is
//! transformed back into 2x2 output pixels with the bias and PReLU.
//!
//! The transforms (Lavin and Gray, "Fast Algorithms for Convolutional Neural Networks",
//! 2016): input `B^T d B`, weights `G g G^T`, output `A^T m A`, with
//! `B^T = [1 0 -1 0; 0 1 1 0; 0 -1 1 0; 0 1 0 -1]`,
//! `G = [1 0 0; 1/2 1/2 1/2; 1/2 -1/2 1/2; 0 0 1]`, `A^T = [1 1 1 0; 0 1 -1 -1]`.

use super::tiles::{TILE_O, TILE_P, TiledWeights};

/// The 16 transformed weight matrices `[O, I]`, one per value of a transformed block.
#[derive(Debug, Clone, Hash, PartialEq, Eq)]
pub struct WinogradWeights(pub Vec<TiledWeights>);

impl WinogradWeights {
    /// From OIHW 3x3 weights of `o` outputs and `i` inputs (transformed in f64).
    pub fn new(k: &[f32], o: usize, i: usize) -> Self {
        assert_eq!(k.len(), o * i * 9, "3x3 weights of [{o}, {i}]");
        const G: [[f64; 3]; 4] = [
            [1.0, 0.0, 0.0],
            [0.5, 0.5, 0.5],
            [0.5, -0.5, 0.5],
            [0.0, 0.0, 1.0],
        ];
        let mut u = vec![vec![0.0f32; o * i]; 16];
        for (oi, g) in k.chunks_exact(9).enumerate() {
            // G g: 4x3, then (G g) G^T: 4x4.
            let mut gg = [[0.0f64; 3]; 4];
            for (a, row) in gg.iter_mut().enumerate() {
                for (c, v) in row.iter_mut().enumerate() {
                    *v = (0..3).map(|r| G[a][r] * g[r * 3 + c] as f64).sum();
                }
            }
            for a in 0..4 {
                for b in 0..4 {
                    let v: f64 = (0..3).map(|c| gg[a][c] * G[b][c]).sum();
                    u[a * 4 + b][oi] = v as f32;
                }
            }
        }
        Self(u.iter().map(|w| TiledWeights::new(w, o, i)).collect())
    }
}

/// The transformed blocks of one zero-bordered input plane (`(2 th + 2) x (2 tw + 2)`):
/// `v[xi * th * tw + block]`, blocks row by row. `rows` is scratch of `16 (tw + 1)` values.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn input_transform(padded: &[f32], [th, tw]: [usize; 2], v: &mut [f32], rows: &mut [f32]) {
    let (wp, n, blocks) = (2 * tw + 2, tw + 1, th * tw);
    assert!(padded.len() == (2 * th + 2) * wp && v.len() == 16 * blocks && rows.len() == 16 * n);
    // Per block row: the four input rows split into even and odd columns ([e | o], 2n
    // values each), then combined down the rows (B^T d) into four more.
    let (split, t) = rows.split_at_mut(4 * 2 * n);
    for ty in 0..th {
        for (k, eo) in split.chunks_exact_mut(2 * n).enumerate() {
            let src = &padded[(2 * ty + k) * wp..][..wp];
            let (e, o) = eo.split_at_mut(n);
            for ((pair, e), o) in src.chunks_exact(2).zip(e).zip(o) {
                *e = pair[0];
                *o = pair[1];
            }
        }
        let (r0, rest) = split.split_at(2 * n);
        let (r1, rest) = rest.split_at(2 * n);
        let (r2, r3) = rest.split_at(2 * n);
        let (t0, rest) = t.split_at_mut(2 * n);
        let (t1, rest) = rest.split_at_mut(2 * n);
        let (t2, t3) = rest.split_at_mut(2 * n);
        for j in 0..2 * n {
            t0[j] = r0[j] - r2[j];
            t1[j] = r1[j] + r2[j];
            t2[j] = r2[j] - r1[j];
            t3[j] = r1[j] - r3[j];
        }
        // Across the columns ((B^T d) B): columns 2 tx .. 2 tx + 3 are e[tx], o[tx],
        // e[tx + 1], o[tx + 1].
        for (a, ta) in t.chunks_exact(2 * n).enumerate() {
            let (e, o) = ta.split_at(n);
            let at = |b: usize| (a * 4 + b) * blocks + ty * tw;
            let (e0, e1, o0, o1) = (&e[..tw], &e[1..=tw], &o[..tw], &o[1..=tw]);
            for (x, (e0, e1)) in v[at(0)..][..tw].iter_mut().zip(e0.iter().zip(e1)) {
                *x = e0 - e1;
            }
            for (x, (o0, e1)) in v[at(1)..][..tw].iter_mut().zip(o0.iter().zip(e1)) {
                *x = o0 + e1;
            }
            for (x, (o0, e1)) in v[at(2)..][..tw].iter_mut().zip(o0.iter().zip(e1)) {
                *x = e1 - o0;
            }
            for (x, (o0, o1)) in v[at(3)..][..tw].iter_mut().zip(o0.iter().zip(o1)) {
                *x = o0 - o1;
            }
        }
    }
}

/// One output plane (`2 th x 2 tw`) from its 16 product planes `m[xi * blocks + block]`,
/// with `bias` added and, with `slope`, values below zero multiplied by it.
#[multiversion::multiversion(targets("x86_64+avx2+fma"))]
pub fn output_transform(
    m: &[f32],
    [th, tw]: [usize; 2],
    bias: f32,
    slope: Option<f32>,
    out: &mut [f32],
) {
    let (w, blocks) = (2 * tw, th * tw);
    assert!(m.len() == 16 * blocks && out.len() == 4 * blocks);
    // Per block row: A^T m down the rows (two rows of four), then across the columns into
    // the four pixels of each block, then the pixels interleaved into the two output rows.
    let mut y = vec![0.0f32; 12 * tw];
    let (s, y) = y.split_at_mut(8 * tw);
    for ty in 0..th {
        let mm = |xi: usize| &m[xi * blocks + ty * tw..][..tw];
        for b in 0..4 {
            let (m0, m1, m2, m3) = (mm(b), mm(4 + b), mm(8 + b), mm(12 + b));
            let (s0, s1) = s[2 * b * tw..(2 * b + 2) * tw].split_at_mut(tw);
            for j in 0..tw {
                s0[j] = m0[j] + m1[j] + m2[j];
                s1[j] = m1[j] - m2[j] - m3[j];
            }
        }
        // s[(2 b + r) * tw..]: row r of A^T m, column b.
        let sr = |b: usize, r: usize| &s[(2 * b + r) * tw..][..tw];
        for r in 0..2 {
            let (c0, c1, c2, c3) = (sr(0, r), sr(1, r), sr(2, r), sr(3, r));
            let (left, right) = y[..2 * tw].split_at_mut(tw);
            for j in 0..tw {
                left[j] = bias + c0[j] + c1[j] + c2[j];
                right[j] = bias + c1[j] - c2[j] - c3[j];
            }
            if let Some(a) = slope {
                for v in left.iter_mut().chain(right.iter_mut()) {
                    *v = if *v < 0.0 { *v * a } else { *v };
                }
            }
            let row = &mut out[(2 * ty + r) * w..][..w];
            for (p, (l, r)) in row.chunks_exact_mut(2).zip(left.iter().zip(right.iter())) {
                p[0] = *l;
                p[1] = *r;
            }
        }
    }
}

/// The product planes of output channels `first..` (a multiple of 6; as many as `m`
/// holds): `m[c * stride + xi * blocks + block]` from `v[ci * stride + xi * blocks +
/// block]`. `blocks` is a multiple of 16, `stride` at least `16 * blocks`.
pub fn products(
    w: &WinogradWeights,
    v: &[f32],
    [blocks, stride]: [usize; 2],
    first: usize,
    m: &mut [f32],
) {
    let inputs = w.0[0].inputs;
    let channels = m.len() / stride;
    assert!(
        blocks.is_multiple_of(TILE_P)
            && first.is_multiple_of(TILE_O)
            && stride >= 16 * blocks
            && v.len() == inputs * stride
            && m.len() == channels * stride
            && w.0
                .iter()
                .all(|u| u.values.len() >= (first + channels) * inputs),
        "Winograd products: buffers do not match"
    );
    for (xi, u) in w.0.iter().enumerate() {
        for p0 in (0..blocks).step_by(TILE_P) {
            for b in (0..channels).step_by(TILE_O) {
                let height = (channels - b).min(TILE_O);
                #[cfg(target_arch = "x86_64")]
                {
                    use super::tiles::avx2::Tile;
                    let t = Tile {
                        x: v[xi * blocks + p0..].as_ptr(),
                        ci_stride: stride,
                        inputs,
                        w: u.values[(first + b) * inputs..].as_ptr(),
                        bias: None,
                        res: None,
                        slope: None,
                        out: m[b * stride + xi * blocks + p0..].as_mut_ptr(),
                        out_stride: stride,
                    };
                    // SAFETY: the op exists only where the CPU has AVX2 and FMA; the tile
                    // reads 16 values of every input channel's plane `xi` from `p0` and
                    // writes 16 of `height` output channels' (sizes checked above).
                    unsafe { t.run(height, [0]) };
                }
                #[cfg(not(target_arch = "x86_64"))]
                {
                    let _ = (u, height, p0);
                    unreachable!("the rewrite is made on x86-64 only")
                }
            }
        }
    }
}
