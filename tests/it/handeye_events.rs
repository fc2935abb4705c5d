//! The hand-eye chain's event side straight from a raw recording: the floor board slid
//! diagonally and left in place (`hmdkit handeye --event-recording`), against the true pose
//! where it rests, on two differently configured simulators (the default sensor and a coarse
//! one: higher and more uneven thresholds, a 1 ms refractory period, 5x the noise, a shorter
//! and faster slide).

use crate::common;

use hmdkit::calib::event_corners::detect_on_frame;
use hmdkit::calib::event_frames::{EventFrameOptions, find_moments, polarity_balance};
use hmdkit::calib::event_rest::{rest_corners, slide_frames};
use hmdkit::camera::{Camera, CameraModel};
use hmdkit::geometry::pnp::board_pose_estimate;
use hmdkit::geometry::pose_difference;
use hmdkit::synth::RenderOptions;
use hmdkit::synth::raw::{RawOptions, simulate_session_seeded, slide_pose_at};
use hmdkit::synth::studio::Studio;
use nalgebra::{Isometry3, Point2};

fn coarse() -> RawOptions {
    RawOptions {
        threshold: 0.3,
        threshold_sigma: 0.05,
        refractory_us: 1000.0,
        noise_hz: 0.5,
        slide_m: 0.06,
        slide_s: 0.35,
        ..RawOptions::default()
    }
}

/// Mean and max corner error, pixels.
fn errors(s: &Studio, pose: &Isometry3<f64>, corners: &[Point2<f64>]) -> (f64, f64) {
    let cam = common::headset();
    let e: Vec<f64> = s
        .floor
        .corners_board()
        .iter()
        .zip(corners)
        .map(|(p, c)| (c - cam.project(&(pose * p).coords).unwrap()).norm())
        .collect();
    (
        e.iter().sum::<f64>() / e.len() as f64,
        e.iter().fold(0.0, |a, b| a.max(*b)),
    )
}

#[test]
fn floor_board_at_rest_on_two_simulators() {
    let s = Studio::reference();
    let cam = common::headset();
    let end = s.t_world_from_event.inverse();
    for (label, raw) in [("default", RawOptions::default()), ("coarse", coarse())] {
        for seed in [3, 4] {
            let (events, slides) = simulate_session_seeded(
                &cam,
                &s.floor,
                &[end],
                &raw,
                &RenderOptions::default(),
                seed,
            )
            .unwrap();
            let opts = EventFrameOptions::default();
            let moments = find_moments(&events, &opts);
            assert_eq!(moments.len(), 1, "{label}: {moments:?}");
            let balance = polarity_balance(&events, (640, 480));
            let sf = slide_frames(&events, (640, 480), moments[0], &opts, Some(&balance))
                .unwrap()
                .expect("images along the slide");
            assert_eq!(sf.frames.len(), 3, "{label}");
            // Each image along the slide against the truth at its own time.
            for (at, f) in &sf.frames {
                let d = detect_on_frame(f, &s.floor, false, true)
                    .unwrap()
                    .expect("board");
                let at_t = slide_pose_at(&slides[0], &end, raw.slide_m, f.moment.t_ref_us);
                let (mean, max) = errors(&s, &at_t, &d.corners);
                eprintln!("{label} {seed} at {at:.2}: mean {mean:.3} max {max:.3} px");
                assert!(mean <= 0.1 && max <= 0.3, "{label} {seed} at {at}");
            }
            let (d, line_rms) = rest_corners(&sf.frames, &s.floor, true)
                .unwrap()
                .expect("the board at rest");
            let (mean, max) = errors(&s, &end, &d.corners);
            let pose = board_pose_estimate(
                &Camera::Scaramuzza(cam.clone()),
                &s.floor.corners_board(),
                &d.corners,
            )
            .unwrap();
            let (mm, deg) = pose_difference(&pose, &end);
            eprintln!(
                "{label} {seed} at rest: mean {mean:.3} max {max:.3} px, line rms {line_rms:.3} px; pose {mm:.2} mm {deg:.3} deg; rests at {} us, truth {}",
                sf.t_rest_us, slides[0].t_end_us
            );
            assert!(
                mean <= 0.15 && max <= 0.4,
                "{label} {seed}: corners at rest"
            );
            assert!(
                mm <= 1.5 && deg <= 0.15,
                "{label} {seed}: {mm} mm {deg} deg"
            );
            assert!(
                (sf.t_rest_us - slides[0].t_end_us).abs() <= 40_000,
                "{label} {seed}: rests at {} against {}",
                sf.t_rest_us,
                slides[0].t_end_us
            );
        }
    }
}

/// Without the progress clock's line, the last image alone (5/6 of the way) is the board
/// before it stops: several pixels short of where it rests (the method is needed).
#[test]
fn the_last_image_alone_is_short_of_the_rest() {
    let s = Studio::reference();
    let cam = common::headset();
    let end = s.t_world_from_event.inverse();
    let raw = RawOptions::default();
    let (events, _) =
        simulate_session_seeded(&cam, &s.floor, &[end], &raw, &RenderOptions::default(), 5)
            .unwrap();
    let opts = EventFrameOptions::default();
    let m = find_moments(&events, &opts)[0];
    let sf = slide_frames(&events, (640, 480), m, &opts, None)
        .unwrap()
        .unwrap();
    let last = detect_on_frame(&sf.frames[2].1, &s.floor, false, true)
        .unwrap()
        .unwrap();
    let (mean, _) = errors(&s, &end, &last.corners);
    assert!(mean > 1.0, "the last image is {mean} px from the rest");
    let (d, _) = rest_corners(&sf.frames, &s.floor, true).unwrap().unwrap();
    let (rest_mean, _) = errors(&s, &end, &d.corners);
    assert!(rest_mean < 0.2 * mean, "{rest_mean} against {mean}");
}

fn handeye_args<'a>(recording: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "handeye",
        "--event-camera",
        "event.yaml",
        "--event-recording",
        recording,
        "--rgb-camera",
        "rgb.yaml",
        "--rgb-images",
        "rgb",
        "--floor-target",
        "floor.yaml",
        "--head-target",
        "head.yaml",
        "-o",
        out,
    ]
}

#[test]
fn handeye_command_on_a_raw_recording() {
    let s = Studio::reference();
    let t = common::tmp();
    let root = t.path();
    let cam = Camera::Scaramuzza(common::headset());
    s.write(&cam, 1, root, 3).unwrap();
    s.write_event_recording(&cam, &coarse(), &root.join("slide.aedat4"), 7)
        .unwrap();
    std::fs::create_dir_all(root.join("dbg")).unwrap();
    let mut args = handeye_args("slide.aedat4", "hmd.yaml");
    args.extend(["--debug-dir", "dbg"]);
    let so = common::hmdkit_ok_in(root, &args);
    let v: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&std::fs::read_to_string(root.join("hmd.yaml")).unwrap()).unwrap();
    let est = hmdkit::extrinsics::handeye::read_hmd(&root.join("hmd.yaml")).unwrap();
    let (mm, deg) = pose_difference(&est, &s.t_event_from_head);
    eprintln!("{so}\nhandeye from a raw recording: {mm:.3} mm, {deg:.4} deg");
    assert!(mm <= 2.0 && deg <= 0.2, "{mm} mm {deg} deg");
    assert!(so.contains("end of moment_000"), "{so}");
    assert!(
        v["provenance"].as_mapping().is_some()
            && serde_yaml_ng::to_string(&v["provenance"])
                .unwrap()
                .contains("--event-recording"),
        "{v:?}"
    );
    for f in [
        "moment_000.png",
        "moment_000_corners.png",
        "moment_000_at_17.png",
    ] {
        assert!(root.join("dbg").join(f).is_file(), "{f}");
    }
}

#[test]
fn handeye_recording_errors_name_the_problem() {
    let s = Studio::reference();
    let t = common::tmp();
    let root = t.path();
    let cam = Camera::Scaramuzza(common::headset());
    s.write(&cam, 1, root, 3).unwrap();
    // Only background events: no motion at all.
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(1);
    let mut quiet: Vec<hmdkit::events::Event> = (0..20_000)
        .map(|i| hmdkit::events::Event {
            t_us: i * 50,
            x: rand::Rng::random_range(&mut rng, 0..640),
            y: rand::Rng::random_range(&mut rng, 0..480),
            on: i % 2 == 0,
        })
        .collect();
    common::write_events(&root.join("quiet.aedat4"), &quiet, (640, 480));
    let err = common::hmdkit_fails_in(root, &handeye_args("quiet.aedat4", "hmd.yaml"));
    assert!(
        err.contains("quiet.aedat4") && err.contains("no moment of motion"),
        "{err}"
    );
    // A moment of motion without the board: a burst of events in one region.
    quiet.extend((0..300_000).map(|i| hmdkit::events::Event {
        t_us: 300_000 + i,
        x: 100 + (i % 50) as i16,
        y: 100 + ((i / 50) % 50) as i16,
        on: i % 3 == 0,
    }));
    quiet.sort_by_key(|e| e.t_us);
    common::write_events(&root.join("burst.aedat4"), &quiet, (640, 480));
    let err = common::hmdkit_fails_in(root, &handeye_args("burst.aedat4", "hmd.yaml"));
    assert!(
        err.contains("burst.aedat4") && err.contains("not found"),
        "{err}"
    );
    // A sensor of another size than the camera.
    common::write_events(&root.join("small.aedat4"), &quiet[..1000], (320, 240));
    let err = common::hmdkit_fails_in(root, &handeye_args("small.aedat4", "hmd.yaml"));
    assert!(err.contains("320x240") && err.contains("640x480"), "{err}");
    // --event-images and --event-recording together: a usage error.
    let mut both = handeye_args("quiet.aedat4", "hmd.yaml");
    both.extend(["--event-images", "ev"]);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(&both)
        .current_dir(root)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot be used with"));
    assert!(!root.join("hmd.yaml").exists());
}
