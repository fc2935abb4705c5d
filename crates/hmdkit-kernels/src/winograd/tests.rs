use super::*;

/// The AVX2 input transform gives the same bits as the scalar one, over one and several
/// block rows and widths of one, two and three eight-block groups.
#[test]
fn input_f4_by_eight_blocks_matches_the_scalar_one() {
    if !crate::cpu::avx2_fma() {
        eprintln!("no AVX2 and FMA here: the eight-block transform is not tested");
        return;
    }
    let mut rnd = super::super::tests::noise(17);
    for [th, tw] in [[2, 16], [1, 8], [3, 24]] {
        let padded: Vec<f32> = (0..(4 * th + 2) * (4 * tw + 2)).map(|_| rnd()).collect();
        let mut rows = vec![0.0; input_scratch(&WinogradTile::F4, tw)];
        let mut want = vec![f32::NAN; 36 * th * tw];
        input_f4(&padded, [th, tw], &mut want, &mut rows);
        let mut got = vec![f32::NAN; 36 * th * tw];
        input_transform(&WinogradTile::F4, &padded, [th, tw], &mut got, &mut rows);
        let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(bits(&got) == bits(&want), "{th}x{tw} blocks");
    }
}

/// Both vector transforms, called directly, give the scalar ones' bits for widths of
/// one and two sixteen-block groups (the AVX2 one only where there is no AVX-512).
#[test]
fn both_vector_transforms_match_the_scalar_ones() {
    if !crate::cpu::avx2_fma() {
        eprintln!("no AVX2 and FMA here: the vector transforms are not tested");
        return;
    }
    let wide = crate::cpu::avx512();
    if !wide {
        eprintln!("SKIPPED: no AVX-512 here: the sixteen-block transforms are not tested");
    }
    let mut rnd = super::super::tests::noise(23);
    let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
    for ([th, tw], slope) in [
        ([2, 16], Some(0.25)),
        ([3, 32], None),
        ([1, 16], Some(-0.5)),
    ] {
        let padded: Vec<f32> = (0..(4 * th + 2) * (4 * tw + 2)).map(|_| rnd()).collect();
        let mut rows = vec![0.0; input_scratch(&WinogradTile::F4, tw)];
        let mut want = vec![f32::NAN; 36 * th * tw];
        input_f4(&padded, [th, tw], &mut want, &mut rows);
        let y: Vec<f32> = (0..36 * th * tw).map(|_| rnd()).collect();
        let bias = rnd();
        let mut want_out = vec![f32::NAN; 16 * th * tw];
        let mut out_rows = vec![0.0; output_scratch(&WinogradTile::F4, tw)];
        output_f4(&y, [th, tw], bias, slope, &mut want_out, &mut out_rows);
        for sixteen in [false, true] {
            if sixteen && !wide {
                continue;
            }
            let mut got = vec![f32::NAN; 36 * th * tw];
            let mut got_out = vec![f32::NAN; 16 * th * tw];
            // SAFETY: AVX2 and FMA checked above, AVX-512F where `sixteen`; `tw` a
            // multiple of 16; the buffers sized as the transforms require.
            unsafe {
                match sixteen {
                    true => {
                        avx512::input_f4(&padded, [th, tw], &mut got, &mut rows);
                        avx512::output_f4(&y, [th, tw], bias, slope, &mut got_out);
                    }
                    false => {
                        avx2::input_f4(&padded, [th, tw], &mut got, &mut rows);
                        avx2::output_f4(&y, [th, tw], bias, slope, &mut got_out);
                    }
                }
            }
            assert!(
                bits(&got) == bits(&want),
                "input, {th}x{tw}, sixteen {sixteen}"
            );
            assert!(
                bits(&got_out) == bits(&want_out),
                "output, {th}x{tw}, sixteen {sixteen}"
            );
        }
    }
}

/// The eight-block AVX2 output transform gives the same bits as the scalar one, with
/// and without the PReLU, over one and two block rows.
#[test]
fn output_f4_by_eight_blocks_matches_the_scalar_one() {
    if !crate::cpu::avx2_fma() {
        eprintln!("no AVX2 and FMA here: the eight-block transform is not tested");
        return;
    }
    let mut rnd = super::super::tests::noise(13);
    for ([th, tw], slope) in [([2, 16], Some(0.25)), ([1, 8], None), ([3, 24], Some(-0.5))] {
        let y: Vec<f32> = (0..36 * th * tw).map(|_| rnd()).collect();
        let bias = rnd();
        let mut want = vec![f32::NAN; 16 * th * tw];
        let mut rows = vec![0.0; output_scratch(&WinogradTile::F4, tw)];
        output_f4(&y, [th, tw], bias, slope, &mut want, &mut rows);
        let mut got = vec![f32::NAN; 16 * th * tw];
        output_transform(
            &WinogradTile::F4,
            &y,
            [th, tw],
            bias,
            slope,
            &mut got,
            &mut rows,
        );
        let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(&got) == bits(&want),
            "{th}x{tw} blocks, slope {slope:?}"
        );
    }
}
