//! `bench track`, `bench capture`, and `bench intrinsics --raw-session` (a simulated raw
//! session calibrated end to end); `bench intrinsics` on images stays with the dispatch.

use super::*;

pub(super) fn bench_track(frames: usize, repeats: usize) -> Result<()> {
    use crate::camera::CameraModel;
    use crate::camera::diff::DiffCamera;
    use crate::extrinsics::track::{TrackOptions, solve_frame, solve_frame_lm};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    use std::sync::Arc;
    if repeats == 0 || frames == 0 {
        bail!("--frames and --repeats must be at least 1");
    }
    let studio = crate::synth::studio::Studio::reference();
    let rig = studio.rig(6);
    let cams: Vec<Arc<DiffCamera>> = rig
        .iter()
        .map(|r| Arc::new(DiffCamera::of(&Camera::Pinhole(r.camera.clone()))))
        .collect();
    let board = studio.head.corners_board();
    let noise = Normal::new(0.0, 0.3).expect("sigma");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let base = studio.t_world_from_event * studio.t_event_from_head;
    let obs: Vec<Vec<(usize, Vec<Point2<f64>>)>> = (0..frames)
        .map(|k| {
            let t = k as f64 * 0.01;
            let pose = Isometry3::from_parts(
                Translation3::new(0.1 * t.sin(), 0.05 * t.cos(), 0.0),
                UnitQuaternion::from_euler_angles(0.05 * t, 0.0, 0.1 * t.sin()),
            ) * base;
            rig.iter()
                .enumerate()
                .filter_map(|(ci, r)| {
                    let tc = r.t_camera_from_world * pose;
                    let c: Option<Vec<Point2<f64>>> = board
                        .iter()
                        .map(|p| {
                            r.camera
                                .project(&(tc * p).coords)
                                .filter(|q| r.camera.in_image(q))
                                .map(|q| {
                                    Point2::new(
                                        q.x + noise.sample(&mut rng),
                                        q.y + noise.sample(&mut rng),
                                    )
                                })
                        })
                        .collect();
                    c.map(|c| (ci, c))
                })
                .collect()
        })
        .collect();
    let opts = TrackOptions::default();
    let (mut multi, mut multi_lm, mut single) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..repeats {
        let t = std::time::Instant::now();
        let n = obs
            .par_iter()
            .filter(|o| solve_frame(&rig, &board, o, &opts).is_ok())
            .count();
        multi.push(frames as f64 / t.elapsed().as_secs_f64());
        if n != frames {
            bail!("{} of {frames} frames failed", frames - n);
        }
        let t = std::time::Instant::now();
        obs.par_iter().for_each(|o| {
            let _ = solve_frame_lm(&rig, &cams, &board, o, &opts);
        });
        multi_lm.push(frames as f64 / t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        obs.par_iter().for_each(|o| {
            let (ci, c) = &o[0];
            let _ = crate::geometry::pnp::board_pose(
                &Camera::Pinhole(rig[*ci].camera.clone()),
                &board,
                c,
            );
        });
        single.push(frames as f64 / t.elapsed().as_secs_f64());
    }
    let (m, l, s) = (median(&multi), median(&multi_lm), median(&single));
    say!(
        "track, {frames} frames x 6 cameras ({} corners per view), {repeats} repeats, medians, {} threads",
        board.len(),
        rayon::current_num_threads()
    );
    say!("| solve | frames/s | ratio to baseline |\n|---|---|---|");
    say!(
        "| multi-view PnP, 6 views, analytic Gauss-Newton (hmdkit track) | {m:.0} | {:.2} |",
        m / l
    );
    say!(
        "| baseline: multi-view PnP, 6 views, shared LM core (previous version) | {l:.0} | 1.00 |"
    );
    say!(
        "| single-view PnP, 1 view, shared LM core | {s:.0} | {:.2} |",
        s / l
    );
    Ok(())
}

pub(super) fn bench_capture(frames: usize, repeats: usize, quiet: bool) -> Result<()> {
    use crate::extrinsics::capture::{CaptureOptions, detect_capture};
    use crate::extrinsics::track::{TrackOptions, track_frames};
    if repeats == 0 || frames == 0 {
        bail!("--frames and --repeats must be at least 1");
    }
    let studio = crate::synth::studio::Studio::reference();
    let dir = tempfile::tempdir()?;
    let truth: Vec<_> = (0..frames).map(|k| studio.head_trajectory(k)).collect();
    let t = std::time::Instant::now();
    let rig = studio.write_capture(6, &truth, dir.path(), 1, false)?;
    if !quiet {
        eprintln!(
            "rendered {} images in {:.1} s",
            6 * frames,
            t.elapsed().as_secs_f64()
        );
    }
    let board = studio.head.corners_board();
    let mut rates = [Vec::new(), Vec::new()];
    let mut posed = [0, 0];
    for _ in 0..repeats {
        for (i, roi) in [true, false].into_iter().enumerate() {
            let t = std::time::Instant::now();
            let c = detect_capture(
                dir.path(),
                &rig,
                &studio.head,
                &CaptureOptions { roi, quiet: true },
            )?;
            let f = track_frames(&rig, &board, &c.observations, &TrackOptions::default());
            rates[i].push(frames as f64 / t.elapsed().as_secs_f64());
            posed[i] = f.iter().filter(|f| f.t_world_from_board.is_some()).count();
        }
    }
    let (a, b) = (median(&rates[0]), median(&rates[1]));
    say!(
        "capture, {frames} frames x 6 cameras (1920x1080 PNG), {repeats} repeats, medians, {} threads",
        rayon::current_num_threads()
    );
    say!(
        "| pipeline | frames/s | images/s | frames posed | ratio to baseline |\n|---|---|---|---|---|"
    );
    say!(
        "| hmdkit track (search near the previous board) | {a:.2} | {:.1} | {} | {:.2} |",
        6.0 * a,
        posed[0],
        a / b
    );
    say!(
        "| baseline: every frame searched whole | {b:.2} | {:.1} | {} | 1.00 |",
        6.0 * b,
        posed[1]
    );
    Ok(())
}

/// The calibration benches' camera (the authors' headset) and board, from the fixtures.
pub(super) fn headset_and_board(root: &std::path::Path) -> Result<(Camera, Target)> {
    let (camera, _) = read_camera(
        &root.join("fixtures/cameras/eventego3d-intrinsics.json"),
        None,
    )?;
    Ok((
        camera,
        Target::load(&root.join("calib_targets/fisheye2-6x8-117mm.yaml"))?,
    ))
}

/// `intrinsics --events` on a simulated session, stage by stage, against decoding alone.
pub(super) fn bench_raw_session(
    slides: usize,
    repeats: usize,
    root: &std::path::Path,
    quiet: bool,
) -> Result<()> {
    use crate::calib::event_frames::EventFrameOptions;
    use crate::calib::pipeline::{calibrate_moments, detect_in_recording};
    if repeats == 0 || slides < 3 {
        bail!("--repeats must be at least 1 and --frames (slides) at least 3");
    }
    let (camera, target) = headset_and_board(root)?;
    let dir = tempfile::tempdir()?;
    let rec = dir.path().join("session.aedat4");
    let opts = BoardSetOptions {
        count: slides,
        seed: 1,
        max_off_axis_deg: 80.0,
        render: RenderOptions::default(),
        from_events: None,
        poses: None,
        close_ups: 0,
    };
    let (_, n) = crate::synth::write_raw_session(
        &camera,
        &target,
        &opts,
        &crate::synth::raw::RawOptions::default(),
        &rec,
        dir.path(),
        quiet,
    )?;
    // As `intrinsics --events` runs by default: without the second look.
    let iopts = IntrinsicsOptions {
        second_look: false,
        ..IntrinsicsOptions::default()
    };
    let fo = EventFrameOptions::default();
    let (mut dec, mut wall, mut read, mut images, mut det, mut cal) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut last = None;
    for _ in 0..repeats {
        let t = std::time::Instant::now();
        let _ = crate::events::stats_of_file(&rec, 100_000)?;
        dec.push(t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        let (mut d, r) = detect_in_recording(&rec, None, &target, &fo, None, true)?;
        let c = calibrate_moments(&rec, &mut d, &r, &target, &iopts)?;
        wall.push(t.elapsed().as_secs_f64());
        read.push(d.timings.read_s);
        images.push(r.reconstruct_s);
        det.push(d.timings.detect_s);
        cal.push(d.timings.calibrate_s);
        last = Some((d.views.len(), r.moments.len(), c));
    }
    let (found, moments, c) = last.expect("at least one repeat");
    let Camera::Scaramuzza(truth) = &camera else {
        bail!("bench camera must be Scaramuzza")
    };
    let cmp = crate::calib::compare_models(truth, &c.camera, 90.0)?;
    say!(
        "intrinsics --events on a simulated session: {slides} slides, {n} events, {moments} moments, board found in {found}; {repeats} repeats, medians, {} threads",
        rayon::current_num_threads()
    );
    say!(
        "  read {:.2} s, moments and images {:.2} s, detect {:.2} s, calibrate (with the bootstrap) {:.2} s; end to end {:.2} s",
        median(&read),
        median(&images),
        median(&det),
        median(&cal),
        median(&wall)
    );
    say!(
        "  baseline: decoding the recording alone (events info) {:.2} s; calibration takes {:.1}x that",
        median(&dec),
        median(&wall) / median(&dec)
    );
    say!(
        "  vs truth, rays up to 90 deg: mean {:.4} px, max {:.4} px after the best rotation",
        cmp.mean_px,
        cmp.max_px
    );
    Ok(())
}
