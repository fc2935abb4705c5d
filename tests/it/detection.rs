//! Detection on rendered fisheye frames: accuracy against the truth and one corner order.

use crate::common;

use hmdkit::imageio::GrayImage;
use hmdkit::synth::board::{RayCache, render_board};
use hmdkit::synth::{RenderOptions, random_board_poses};
use hmdkit::target::detect::{canonical_order, detect_board};
use nalgebra::Point2;
use rand::SeedableRng;

#[test]
fn detected_corners_match_the_truth_in_canonical_order() {
    let cam = common::headset();
    let target = common::board6x8();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let poses = random_board_poses(&cam, &target, 8, 70.0, &mut rng);
    let rays = RayCache::new(&cam, 3);
    let mut errs = Vec::new();
    for pose in &poses {
        let (img, truth) = render_board(
            &cam,
            &rays,
            &target,
            pose,
            &RenderOptions::default(),
            &mut rng,
            String::new(),
        )
        .unwrap();
        let det = detect_board(&img, &target).unwrap().expect("board found");
        let truth: Vec<Point2<f64>> = truth
            .corners_px
            .iter()
            .map(|p| Point2::new(p.unwrap()[0], p.unwrap()[1]))
            .collect();
        // The truth in canonical order must be the same labelling (up to the board's half-turn symmetry).
        let canon = canonical_order(&truth, 6, 8);
        for (a, b) in det.corners.iter().zip(&canon) {
            errs.push((a - b).norm());
        }
    }
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let max = errs.iter().copied().fold(0.0, f64::max);
    eprintln!("corner error vs truth: mean {mean:.3} px, max {max:.3} px");
    assert!(mean < 0.15 && max < 0.8, "mean {mean}, max {max}");
}

#[test]
fn canonical_order_does_not_depend_on_the_starting_corner() {
    let grid: Vec<Point2<f64>> = (0..6)
        .flat_map(|r| {
            (0..8).map(move |c| {
                Point2::new(100.0 + 20.0 * c as f64 + r as f64, 50.0 + 18.0 * r as f64)
            })
        })
        .collect();
    let reversed: Vec<Point2<f64>> = grid.iter().rev().copied().collect();
    let mirrored: Vec<Point2<f64>> = (0..6)
        .flat_map(|r| (0..8).rev().map(move |c| (r, c)))
        .map(|(r, c)| grid[r * 8 + c])
        .collect();
    let a = canonical_order(&grid, 6, 8);
    assert_eq!(a, canonical_order(&reversed, 6, 8));
    assert_eq!(a, canonical_order(&mirrored, 6, 8));
    assert_eq!(a[0], grid[0]);
}

#[test]
fn blank_image_has_no_board() {
    let img = GrayImage {
        width: 640,
        height: 480,
        data: vec![90; 640 * 480],
    };
    assert!(detect_board(&img, &common::board6x8()).unwrap().is_none());
}

/// A board larger than its target file says is never taken for the target: either it is not
/// found, or the grid is seen to go on past an edge (an error naming the target).
#[test]
fn a_target_smaller_than_the_board_is_an_error_not_a_pose() {
    use hmdkit::camera::{Camera, CameraModel};
    use hmdkit::synth::RenderOptions;
    use hmdkit::synth::board::{RayCache, render_board};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::SeedableRng;
    let s = hmdkit::synth::studio::Studio::reference();
    let cam = Camera::Pinhole(s.rgb.clone());
    let rays = RayCache::new(&cam, 2);
    let board = s.floor.clone();
    let (rows, cols) = (board.inner_corners.rows, board.inner_corners.cols);
    let pose = Isometry3::from_parts(
        Translation3::new(-0.4, -0.3, 2.0),
        UnitQuaternion::from_euler_angles(0.15, -0.1, 0.05),
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (img, _) = render_board(
        &cam as &dyn CameraModel,
        &rays,
        &board,
        &pose,
        &RenderOptions::default(),
        &mut rng,
        "board.png".into(),
    )
    .unwrap();
    assert!(
        detect_board(&img, &board).unwrap().is_some(),
        "the true target"
    );
    let mut caught = 0;
    // Not covered: a 3x4 target, for which OpenCV's SB returns a grid spanning the whole board
    // whose points are not at checker corners (docs/extrinsics.md).
    for (r, c) in [(rows - 1, cols), (rows, cols - 1), (rows - 2, cols - 3)] {
        let mut t = board.clone();
        t.name = format!("small-{r}x{c}");
        t.inner_corners.rows = r;
        t.inner_corners.cols = c;
        match detect_board(&img, &t) {
            Ok(None) => {}
            Ok(Some(_)) => panic!("a {r}x{c} target was found on a {rows}x{cols} board"),
            Err(e) => {
                let e = format!("{e:#}");
                assert!(
                    e.contains("more inner corners") && e.contains(&t.name),
                    "{e}"
                );
                caught += 1;
            }
        }
    }
    eprintln!("{caught} of 3 smaller targets caught as sub-grids, the others not found");
}

/// How often the check for checker corners past a detected grid (the "more inner corners than
/// the target" error) is wrong, on boards through the authors' fisheye up to 85 deg off-axis
/// and on the real 190 deg images: a whole board detected with its own target must never be
/// refused (false positive), and a board detected with a target one row or one column smaller
/// must never be taken for it (false negative: a sub-grid accepted as the board).
#[test]
fn grid_continues_false_positives_and_negatives() {
    let cam = common::headset();
    let board = common::board6x8();
    let (rows, cols) = (board.inner_corners.rows, board.inner_corners.cols);
    let smaller: Vec<_> = [(rows - 1, cols), (rows, cols - 1)]
        .into_iter()
        .map(|(r, c)| {
            let mut t = board.clone();
            t.name = format!("small-{r}x{c}");
            t.inner_corners.rows = r;
            t.inner_corners.cols = c;
            t
        })
        .collect();
    let mismatch = |e: &anyhow::Error| format!("{e:#}").contains("more inner corners");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let poses = random_board_poses(&cam, &board, 16, 85.0, &mut rng);
    let rays = RayCache::new(&cam, 2);
    let mut images: Vec<(String, GrayImage)> = Vec::new();
    for (k, pose) in poses.iter().enumerate() {
        let opts = RenderOptions::default();
        let (img, _) =
            render_board(&cam, &rays, &board, pose, &opts, &mut rng, String::new()).unwrap();
        images.push((format!("render {k}"), img));
    }
    let real = common::fisheye2_images()
        .map(|(_, f)| f)
        .unwrap_or_default();
    for f in &real {
        images.push((
            f.display().to_string(),
            hmdkit::imageio::read_gray(f).unwrap(),
        ));
    }
    let (mut whole, mut false_pos, mut missed) = (0, Vec::new(), 0);
    let (mut caught, mut false_neg, mut not_found) = (0, Vec::new(), 0);
    for (name, img) in &images {
        match detect_board(img, &board) {
            Ok(Some(_)) => whole += 1,
            Ok(None) => missed += 1,
            Err(e) if mismatch(&e) => false_pos.push(name.clone()),
            Err(e) => panic!("{name}: {e:#}"),
        }
        for t in &smaller {
            match detect_board(img, t) {
                Ok(Some(_)) => false_neg.push(format!("{name} with {}", t.name)),
                Ok(None) => not_found += 1,
                Err(e) if mismatch(&e) => caught += 1,
                Err(e) => panic!("{name}: {e:#}"),
            }
        }
    }
    eprintln!(
        "{} images ({} real): own target found {whole}, refused {} (false positives), not \
         found {missed}; smaller targets refused {caught}, accepted {} (false negatives), not \
         found {not_found}; accepted: {false_neg:?}",
        images.len(),
        real.len(),
        false_pos.len(),
        false_neg.len()
    );
    assert!(false_pos.is_empty(), "refused whole boards: {false_pos:?}");
    // Measured: 6 of the 11 sub-grids found are accepted (docs/reliability.md): not yet none.
    // The count is held here so that it cannot grow unseen.
    assert!(
        false_neg.len() <= 6,
        "sub-grids taken for the board: {false_neg:?}"
    );
    assert!(whole >= images.len() * 3 / 4, "only {whole} boards found");
    assert!(caught > 0, "no smaller target was refused");
}
