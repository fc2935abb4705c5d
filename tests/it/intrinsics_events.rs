//! Calibrating straight from a raw event stream: the simulator of `hmdkit synth board --raw`
//! (per-pixel thresholds, refractory period, noise, carries between slides), the moments and
//! images of `hmdkit intrinsics --events`, against the true corners at each image's time.

use crate::common;

use hmdkit::calib::event_corners::detect_on_frame;
use hmdkit::calib::event_frames::{
    EventFrameOptions, carries, find_moments, first_flow, motion_score, polarity_balance,
    reconstruct,
};
use hmdkit::camera::CameraModel;
use hmdkit::events::Event;
use hmdkit::synth::RenderOptions;
use hmdkit::synth::board::random_board_poses;
use hmdkit::synth::raw::{RawOptions, SlideTruth, simulate_session_seeded, slide_pose_at};
use rand::SeedableRng;

struct Session {
    events: Vec<Event>,
    slides: Vec<SlideTruth>,
    poses: Vec<nalgebra::Isometry3<f64>>,
}

fn session(count: usize, seed: u64, raw: &RawOptions) -> Session {
    let cam = common::headset();
    let target = common::board6x8();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let poses = random_board_poses(&cam, &target, count, 80.0, &mut rng);
    let render = RenderOptions {
        supersample: 2,
        ..RenderOptions::default()
    };
    let (events, slides) =
        simulate_session_seeded(&cam, &target, &poses, raw, &render, seed).unwrap();
    Session {
        events,
        slides,
        poses,
    }
}

/// Per slide: the image's corner errors against the truth at its time and their mean vector
/// (`None`: no board found).
type Errors = Option<(Vec<f64>, nalgebra::Vector2<f64>)>;

fn corner_errors(s: &Session, raw: &RawOptions, opts: &EventFrameOptions) -> Vec<Errors> {
    let cam = common::headset();
    let target = common::board6x8();
    let balance = polarity_balance(&s.events, (640, 480));
    s.slides
        .iter()
        .zip(&s.poses)
        .map(|(sl, end)| {
            let f = reconstruct(
                &s.events,
                (640, 480),
                (sl.t_start_us, sl.t_end_us),
                opts,
                Some(&balance),
            )
            .unwrap()?;
            if let Ok(d) = std::env::var("HMDKIT_TEST_DUMP") {
                let p = std::path::Path::new(&d).join(format!("slide_{}.png", sl.t_start_us));
                hmdkit::imageio::write_png(&p, &f.image).unwrap();
                eprintln!("{}: {:?}", p.display(), f.moment);
            }
            let det = detect_on_frame(&f, &target, false, opts.refine_on_events)
                .ok()
                .flatten()?;
            let pose = slide_pose_at(sl, end, raw.slide_m, f.moment.t_ref_us);
            let truth: Vec<_> = target
                .corners_board()
                .iter()
                .map(|p| cam.project(&(pose * p).coords).unwrap())
                .collect();
            // The 7x9 board maps onto itself under a half turn: either order is right.
            let n = truth.len();
            let at = |rev: bool, i: usize| det.corners[if rev { n - 1 - i } else { i }];
            let total = |rev: bool| (0..n).map(|i| (at(rev, i) - truth[i]).norm()).sum::<f64>();
            let rev = total(true) < total(false);
            let errs = (0..n).map(|i| (at(rev, i) - truth[i]).norm()).collect();
            // Over the corners a calibration keeps (within 1 px).
            let kept: Vec<_> = (0..n)
                .map(|i| at(rev, i) - truth[i])
                .filter(|d| d.norm() <= 1.0)
                .collect();
            let bias = kept.iter().sum::<nalgebra::Vector2<f64>>() / kept.len().max(1) as f64;
            Some((errs, bias))
        })
        .collect()
}

/// Views found; the mean error of the corners within 1 px of the truth (those a calibration
/// keeps) and the fraction beyond; the median over views of the mean error vector's length.
fn summary(errs: &[Errors]) -> (usize, f64, f64, f64) {
    let found: Vec<_> = errs.iter().flatten().collect();
    let all: Vec<f64> = found.iter().flat_map(|(e, _)| e.iter().copied()).collect();
    let kept: Vec<f64> = all.iter().copied().filter(|e| *e <= 1.0).collect();
    let mean = kept.iter().sum::<f64>() / kept.len().max(1) as f64;
    let beyond = 1.0 - kept.len() as f64 / all.len().max(1) as f64;
    let mut biases: Vec<f64> = found.iter().map(|(_, b)| b.norm()).collect();
    biases.sort_by(f64::total_cmp);
    let bias = biases.get(biases.len() / 2).copied().unwrap_or(f64::NAN);
    for (k, e) in errs.iter().enumerate() {
        match e {
            Some((e, b)) => eprintln!(
                "slide {k}: mean {:.3} px, max {:.3} px, mean vector ({:.3}, {:.3})",
                e.iter().sum::<f64>() / e.len() as f64,
                e.iter().cloned().fold(0.0, f64::max),
                b.x,
                b.y
            ),
            None => eprintln!("slide {k}: not found"),
        }
    }
    (found.len(), mean, beyond, bias)
}

/// Two differently configured sensors (the default, and a coarser, noisier one with a longer
/// refractory period): the board is found on most slides, and its corners are where the board
/// was at the image's time, with no lag along the motion (the mean error vector).
#[test]
fn images_of_raw_slides_put_corners_where_the_board_was() {
    let noisy = RawOptions {
        threshold: 0.3,
        threshold_sigma: 0.05,
        refractory_us: 1000.0,
        noise_hz: 0.5,
        ..RawOptions::default()
    };
    // (sensor, views found at least, mean corner error below, mean error vector below)
    let cases = [
        ("default", RawOptions::default(), 5, 0.10, 0.07),
        ("coarse", noisy, 3, 0.16, 0.16),
    ];
    let mut default_session = None;
    for (name, raw, min_found, max_mean, max_bias) in cases {
        let s = session(6, 3, &raw);
        let (found, mean, beyond, bias) =
            summary(&corner_errors(&s, &raw, &EventFrameOptions::default()));
        eprintln!(
            "{name}: found {found} of 6, mean {mean:.3} px ({:.1} % beyond 1 px), median |bias| {bias:.3} px",
            100.0 * beyond
        );
        assert!(found >= min_found, "{name}: found {found} of 6");
        assert!(mean < max_mean, "{name}: mean corner error {mean:.3} px");
        assert!(
            beyond < 0.08,
            "{name}: {:.1} % of corners beyond 1 px",
            100.0 * beyond
        );
        assert!(
            bias < max_bias,
            "{name}: the image lags the board by {bias:.3} px"
        );
        default_session.get_or_insert(s);
    }
    // Without the corner fit on the events, the image alone places corners worse.
    let s = default_session.expect("the default case ran");
    let plain = EventFrameOptions {
        refine_on_events: false,
        ..EventFrameOptions::default()
    };
    let (_, mean, _, _) = summary(&corner_errors(&s, &RawOptions::default(), &plain));
    eprintln!("default, image corners only: mean {mean:.3} px");
    assert!(
        mean > 0.2,
        "the corner fit should matter: {mean:.3} px without it"
    );
}

/// The rate segmentation finds every slide (and the carries), each within a few bins of
/// where the board moved.
#[test]
fn moments_are_the_slides_and_carries() {
    let raw = RawOptions::default();
    let s = session(4, 5, &raw);
    let moments = find_moments(&s.events, &EventFrameOptions::default());
    eprintln!("{} moments for {} slides", moments.len(), s.slides.len());
    for sl in &s.slides {
        let m = moments
            .iter()
            .find(|m| m.0 < sl.t_end_us && m.1 > sl.t_start_us)
            .unwrap_or_else(|| panic!("slide {:?} not found in {moments:?}", sl.t_start_us));
        // The slide starts and stops smoothly: its first and last few per cent are slow.
        let dur = (sl.t_end_us - sl.t_start_us) as f64;
        assert!(
            ((m.0 - sl.t_start_us) as f64).abs() < 0.25 * dur
                && ((m.1 - sl.t_end_us) as f64).abs() < 0.25 * dur,
            "moment {m:?} vs slide {}..{}",
            sl.t_start_us,
            sl.t_end_us
        );
    }
    // Slides and carries, nothing in the holds.
    assert_eq!(moments.len(), 2 * s.slides.len() - 1, "{moments:?}");
    // Told apart by the board's speed times the event rate in each moment's first flow fit:
    // every moment over a slide is a slide, every other one a carry.
    let balance = polarity_balance(&s.events, (640, 480));
    let opts = EventFrameOptions::default();
    let scores: Vec<Option<[f64; 2]>> = moments
        .iter()
        .map(|m| {
            first_flow(&s.events, (640, 480), *m, &opts, Some(&balance))
                .unwrap()
                .map(|f| motion_score(&f))
        })
        .collect();
    let carry = carries(&scores);
    for ((m, c), v) in moments.iter().zip(&carry).zip(&scores) {
        let slide = s
            .slides
            .iter()
            .any(|sl| m.0 < sl.t_end_us && m.1 > sl.t_start_us);
        eprintln!("moment {m:?}: score {v:?}, slide {slide}, carry {c}");
        assert_eq!(*c, !slide, "moment {m:?} at score {v:?}");
    }
}

fn write_session(dir: &std::path::Path, s: &Session, name: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    let bytes = hmdkit::events::aedat4::write_aedat4(
        &s.events,
        (640, 480),
        hmdkit::events::aedat4::Compression::Lz4,
        8192,
    )
    .unwrap();
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Bad recordings: each a clear message, exit status 1 and no camera file.
#[test]
fn bad_recordings_fail_cleanly_without_output() {
    let dir = common::tmp();
    let d = dir.path();
    let target = common::root().join("calib_targets/fisheye2-6x8-117mm.yaml");
    let target = target.to_str().unwrap();
    let fails = |rec: &str, extra: &[&str], want: &str| {
        let mut args = vec![
            "intrinsics",
            "--target",
            target,
            "--events",
            rec,
            "-o",
            "cam.yaml",
        ];
        args.extend_from_slice(extra);
        let se = common::hmdkit_fails_in(d, &args);
        assert!(se.contains(want), "{rec}: expected '{want}' in: {se}");
        assert!(!d.join("cam.yaml").exists(), "{rec}: wrote a camera");
    };
    // Background noise only: no moment of motion.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    use rand::Rng;
    let mut noise: Vec<Event> = (0..50_000)
        .map(|_| Event {
            t_us: rng.random_range(0..5_000_000),
            x: rng.random_range(0..640),
            y: rng.random_range(0..480),
            on: rng.random_bool(0.5),
        })
        .collect();
    noise.sort_by_key(|e| e.t_us);
    common::write_events(&d.join("noise.aedat4"), &noise, (640, 480));
    fails("noise.aedat4", &[], "no moment of motion");
    // Motion without a board: a bar sweeping over the sensor twice.
    let mut bar = noise.clone();
    for pass in 0..2i64 {
        for x in 0..600i64 {
            for y in (100..300).step_by(2) {
                bar.push(Event {
                    t_us: 1_000_000 + pass * 2_000_000 + x * 500,
                    x: x as i16,
                    y,
                    on: true,
                });
            }
        }
    }
    bar.sort_by_key(|e| e.t_us);
    common::write_events(&d.join("bar.aedat4"), &bar, (640, 480));
    fails("bar.aedat4", &[], "was not found in any");
    // A session of one slide: too few views.
    let s = session(1, 7, &RawOptions::default());
    write_session(d, &s, "two.aedat4");
    fails("two.aedat4", &[], "at least 3 views");
    // events.h5 without its sensor size beside it.
    hmdkit::events::convert::convert(&d.join("two.aedat4"), &d.join("two.h5"), (640, 480), None)
        .unwrap();
    std::fs::remove_file(d.join("two.event_meta.json")).unwrap();
    fails("two.h5", &[], "--sensor WxH");
    // Truncated: what was read is used, and said.
    let full = std::fs::read(d.join("two.aedat4")).unwrap();
    std::fs::write(d.join("cut.aedat4"), &full[..full.len() * 2 / 3]).unwrap();
    let se = common::hmdkit_fails_in(
        d,
        &[
            "intrinsics",
            "--target",
            target,
            "--events",
            "cut.aedat4",
            "-o",
            "cam.yaml",
        ],
    );
    assert!(se.contains("ends early"), "{se}");
    // Malformed --slides.
    fails("two.aedat4", &["--slides", "0.5"], "START-END");
    fails("two.aedat4", &["--slides", "2-1"], "0 <= START < END");
}

/// Odd streams through moments, images and detection: never a panic, and nothing found where
/// there is no board.
#[test]
fn odd_streams_never_panic() {
    use hmdkit::calib::pipeline::{Recording, detect_recording};
    use rand::Rng;
    let target = common::board6x8();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let ev = |t: i64, x: i16, y: i16, on: bool| Event { t_us: t, x, y, on };
    // (name, sensor, events, moments given by hand)
    type Case = (
        &'static str,
        (u32, u32),
        Vec<Event>,
        Option<Vec<(i64, i64)>>,
    );
    let mut cases: Vec<Case> = vec![
        ("one event", (640, 480), vec![ev(5, 1, 1, true)], None),
        (
            "one timestamp",
            (640, 480),
            (0..100_000)
                .map(|i| ev(7, (i % 640) as i16, (i / 640 % 480) as i16, i % 2 == 0))
                .collect(),
            None,
        ),
        (
            "tiny sensor",
            (8, 8),
            (0..50_000)
                .map(|i| ev(i * 3, (i % 8) as i16, (i / 8 % 8) as i16, true))
                .collect(),
            None,
        ),
        (
            "moment outside",
            (640, 480),
            (0..1000).map(|i| ev(i, 5, 5, true)).collect(),
            Some(vec![(1 << 40, (1 << 40) + 10), (-5, -1)]),
        ),
        (
            "moment of 1 us",
            (640, 480),
            (0..1000).map(|i| ev(i, 5, 5, true)).collect(),
            Some(vec![(10, 11)]),
        ),
        (
            "on only",
            (640, 480),
            (0..200_000)
                .map(|i| ev(i * 10, (i % 640) as i16, ((i / 640) % 480) as i16, true))
                .collect(),
            None,
        ),
    ];
    let mut bursts: Vec<Event> = Vec::new();
    for b in 0..6i64 {
        for _ in 0..40_000 {
            bursts.push(ev(
                b * 500_000 + rng.random_range(0..200_000),
                rng.random_range(0..640),
                rng.random_range(0..480),
                rng.random_bool(0.5),
            ));
        }
    }
    bursts.sort_by_key(|e| e.t_us);
    cases.push(("noise bursts", (640, 480), bursts, None));
    for (name, sensor, events, slides) in cases {
        let rec = Recording {
            events,
            sensor,
            stopped: None,
            read_s: 0.0,
        };
        let opts = EventFrameOptions {
            slides,
            ..EventFrameOptions::default()
        };
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            detect_recording(&rec, &target, &opts, None, true)
        }));
        let (det, _, _, _) = r
            .unwrap_or_else(|_| panic!("{name}: panicked"))
            .unwrap_or_else(|e| panic!("{name}: {e:#}"));
        assert!(det.views.is_empty(), "{name}: a board in no board");
    }
}

/// A session from an event simulator written apart from hmdkit's (tools/esim_board.py, numpy
/// and h5py: rays cast per pixel, minimum-jerk slides in random directions with a twist and a
/// tremor, carries along curved paths, vignetting, a textured background, intensity-dependent
/// latency), read as an `events.h5` that h5py wrote: every carry is told from the slides, the
/// board is found on most slides (parts of it included) and the model is within P5's bounds of
/// the truth.
#[test]
fn calibrates_a_session_of_an_independent_simulator() {
    let Some(py) = common::python_with(&["numpy", "h5py"]) else {
        return;
    };
    let dir = common::tmp();
    let d = dir.path();
    let root = common::root();
    let camera = root.join("fixtures/cameras/eventego3d-intrinsics.json");
    let target = root.join("calib_targets/fisheye2-6x8-117mm.yaml");
    run_tool(
        &py,
        "esim_board.py",
        &[
            "--camera",
            camera.to_str().unwrap(),
            "--target",
            target.to_str().unwrap(),
            "--out",
            d.to_str().unwrap(),
            "--moments",
            "8",
            "--seed",
            "3",
        ],
    );
    let (so, se) = common::hmdkit_ok_both(
        d,
        &[
            "intrinsics",
            "--events",
            "session.h5",
            "--target",
            target.to_str().unwrap(),
            "--truth",
            camera.to_str().unwrap(),
            "--bootstrap",
            "0",
            "-o",
            "cam.yaml",
            "-v",
        ],
    );
    let text = format!("{so}\n{se}");
    eprintln!("{text}");
    // "board found in 7 (7 carries ...)" and "vs truth, rays up to 90 deg: mean X px, max Y px".
    let number_after = |from: &str, key: &str| -> f64 {
        let at = from
            .find(key)
            .unwrap_or_else(|| panic!("no '{key}' in:\n{text}"))
            + key.len();
        let rest = from[at..].trim_start();
        let end = rest
            .find(|c: char| !(c.is_ascii_digit() || c == '.'))
            .unwrap_or(rest.len());
        rest[..end].parse().unwrap()
    };
    let found = number_after(&text, "board found in");
    assert!(
        text.contains("(7 carries between slides left out"),
        "every carry left out:\n{text}"
    );
    assert!(found >= 6.0, "board found in {found} of 8 slides");
    let truth = &text[text.find("vs truth").expect("a comparison with the truth")..];
    let (mean, max) = (number_after(truth, "mean"), number_after(truth, "max"));
    assert!(
        mean <= 0.12 && max <= 0.3,
        "vs truth mean {mean} / max {max} px"
    );
    high_pass_frames_put_corners_where_the_board_was(d);
}

/// Run `tools/<script>` with `args` through `py`; its failure fails the test with its stderr.
fn run_tool(py: &str, script: &str, args: &[&str]) {
    let out = std::process::Command::new(py)
        .arg(common::root().join("tools").join(script))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{script} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Frames of the same session from the events' high-pass filter (tools/events_to_frames.py),
/// whose trail is a negative ghost: the trail fit with its mix puts the corners where the
/// board ended its slide (truth.json), closer than the detector's corners, and finds a
/// high-pass mix (below 0), not a lag.
fn high_pass_frames_put_corners_where_the_board_was(d: &std::path::Path) {
    // The frames are written as PNG by PIL.
    let Some(py) = common::python_with(&["numpy", "h5py", "PIL"]) else {
        return;
    };
    run_tool(
        &py,
        "events_to_frames.py",
        &[d.to_str().unwrap(), "--tau-s", "0.3"],
    );
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("truth.json")).unwrap()).unwrap();
    let target = common::board6x8();
    let (mut fitted, mut detected, mut mixes) = (Vec::new(), Vec::new(), Vec::new());
    for (i, m) in truth["moments"].as_array().unwrap().iter().enumerate() {
        let img = hmdkit::imageio::read_gray(&d.join(format!("frames/slide_{i:02}.png"))).unwrap();
        let Some(det) = hmdkit::target::part::detect_board_or_part(&img, &target).unwrap() else {
            continue;
        };
        let (rows, cols) = det.grid;
        let (corners, trail) = hmdkit::target::board_frame::refine_with_trail(
            &img,
            &det.corners,
            rows,
            cols,
            !det.is_part(),
            None,
        )
        .unwrap();
        let truth_px: Vec<[f64; 2]> = m["corners_px"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
            .collect();
        // Against the nearest true corner (a board is symmetric under a half turn, so the
        // grid's order may differ from the truth's): the mean distance, and the mean distance
        // once the frame's mean offset is taken out (the view's pose absorbs a shift common to
        // its corners, not their spread).
        let error = |pts: &[nalgebra::Point2<f64>]| -> (f64, f64) {
            let d: Vec<nalgebra::Vector2<f64>> = pts
                .iter()
                .map(|p| {
                    let t = truth_px
                        .iter()
                        .min_by(|a, b| {
                            (p.x - a[0])
                                .hypot(p.y - a[1])
                                .total_cmp(&(p.x - b[0]).hypot(p.y - b[1]))
                        })
                        .unwrap();
                    nalgebra::Vector2::new(p.x - t[0], p.y - t[1])
                })
                .collect();
            let shift = d.iter().sum::<nalgebra::Vector2<f64>>() / d.len() as f64;
            let spread = d.iter().map(|v| (v - shift).norm()).sum::<f64>() / d.len() as f64;
            (
                d.iter().map(|v| v.norm()).sum::<f64>() / d.len() as f64,
                spread,
            )
        };
        let Some(trail) = trail else {
            continue;
        };
        let ((e_fit, s_fit), (e_det, s_det)) = (error(&corners), error(&det.corners));
        eprintln!(
            "high-pass slide {i}: corners {e_fit:.3} px from the truth ({s_fit:.3} about their \
             mean offset) with the trail fit, {e_det:.3} ({s_det:.3}) as detected; {trail:?}"
        );
        fitted.push([e_fit, s_fit]);
        detected.push([e_det, s_det]);
        mixes.push(trail.mix);
    }
    assert!(
        fitted.len() >= 3,
        "a trail fitted on {} high-pass frames",
        fitted.len()
    );
    let mean = |v: &[[f64; 2]], k: usize| v.iter().map(|e| e[k]).sum::<f64>() / v.len() as f64;
    let (e_fit, e_det) = (mean(&fitted, 0), mean(&detected, 0));
    let (s_fit, s_det) = (mean(&fitted, 1), mean(&detected, 1));
    // Measured: 0.23 px against 0.64, spread 0.19 against 0.28.
    assert!(
        e_fit <= 0.3 && e_fit < 0.6 * e_det && s_fit <= 0.25 && s_fit <= s_det,
        "high-pass frames: {e_fit:.3} ({s_fit:.3}) px with the trail fit, {e_det:.3} ({s_det:.3}) as detected"
    );
    let below = mixes.iter().filter(|&&m| m < 0.0).count();
    assert!(
        2 * below > mixes.len(),
        "a high-pass mix in most frames: {mixes:?}"
    );
}
