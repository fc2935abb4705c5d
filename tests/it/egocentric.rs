//! `hmdkit synth egocentric`: the ground truth against an independent recomputation from the
//! files it writes (numpy), the renderer's body against the ground truth's own mask, the
//! events of a static scene (noise only) and of a moving body, and bad input.

use std::path::Path;

use hmdkit::synth::egocentric::actions::{Action, Motion};
use hmdkit::synth::egocentric::{MotionSource, Wearer, nominal_head_from_camera, render};

use crate::common;

fn camera_arg() -> String {
    common::root()
        .join("fixtures/cameras/eventego3d-intrinsics.json")
        .display()
        .to_string()
}

/// Make a sequence in `dir/ee3d/NAME` with the CLI; returns its `--json` summary.
fn synth(dir: &Path, name: &str, extra: &[&str]) -> serde_json::Value {
    let cam = camera_arg();
    let mut args = vec![
        "synth",
        "egocentric",
        "--camera",
        &cam,
        "--out",
        "ee3d",
        "--name",
        name,
        "--json",
        "--supersample",
        "1",
    ];
    args.extend_from_slice(extra);
    let out = common::hmdkit_ok_in(dir, &args);
    serde_json::from_str(&out).unwrap()
}

/// `synth egocentric` through `camera` into `dir/ee3d/bad`, expected to fail cleanly; its
/// stderr.
fn synth_fails(dir: &Path, camera: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "synth",
        "egocentric",
        "--camera",
        camera,
        "--out",
        "ee3d",
        "--name",
        "bad",
    ];
    args.extend_from_slice(extra);
    common::hmdkit_fails_in(dir, &args)
}

fn events_of(seq: &Path) -> Vec<[i64; 5]> {
    use hmdkit::events::EventSource;
    let mut r = hmdkit::events::h5::EventsH5Reader::open(&seq.join("events.h5")).unwrap();
    let mut out = Vec::new();
    let mut batch = Vec::new();
    while r.next_batch(&mut batch).unwrap() {
        out.extend(
            batch
                .drain(..)
                .zip(&r.frame_index)
                .map(|(e, k)| [e.x as i64, e.y as i64, e.t_us, e.on as i64, *k]),
        );
    }
    assert!(r.stopped().is_none());
    out
}

/// The truth of a generated sequence equals a recomputation from what it wrote (SMPL
/// parameters, model, trajectory) and the authors' intrinsics, by tools/smpl_reference.py's
/// numpy forward pass and an exact solve of the forward polynomial: joints to 1e-6 m, pixels
/// to 0.01 px; the camera is rigid with the head. The sequence is in the EE3D layout the
/// readers take (hmdkit's and the authors' training code, re-stated), in the split list, with
/// no temporary folder left.
#[test]
fn ground_truth_matches_an_independent_recomputation() {
    let Some(py) = common::python_with(&["numpy"]) else {
        return;
    };
    let t = common::tmp();
    let s = synth(
        t.path(),
        "wave",
        &["--motion", "procedural:wave,kick", "--seconds", "0.6"],
    );
    assert_eq!(s["summary"]["frames"], 16);
    let seq = t.path().join("ee3d/wave");
    let r = truth_check(&py, &seq);
    assert_eq!(r["frames"], 16);
    assert!(r["j2d_compared"].as_u64().unwrap() >= 16 * 8, "{r}");
    assert!(
        r["head_motion_in_camera_m"].as_f64().unwrap() <= 1e-9,
        "{r}"
    );
    // The layout: hmdkit's own EE3D reader takes it; the split list names it once.
    let poses = hmdkit::gt::ee3d::read_poses(&seq).unwrap();
    assert_eq!(poses.len(), 16);
    assert_eq!(
        std::fs::read_to_string(t.path().join("ee3d/train.txt")).unwrap(),
        "wave\n"
    );
    let left: Vec<_> = std::fs::read_dir(t.path().join("ee3d"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("partial"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // Every event carries the frame it belongs to: the first frame at or after it.
    let ev = events_of(&seq);
    assert_eq!(ev.len() as u64, s["summary"]["events"].as_u64().unwrap());
    // The authors' training code, re-stated (tools/ee3d_authors_check.py), takes the stored
    // 2D joints and finds a pose for every event.
    if let Some(py) = common::python_with(&["numpy", "h5py"]) {
        crate::gt::authors_code_agrees_with_the_stored_layout(&py, &seq, ev.len(), 0);
    }
    for e in ev.iter().step_by(97) {
        let k = e[4];
        assert!((0..=16).contains(&k), "{e:?}");
        assert!(
            e[2] <= k * 40_000 && (k == 0 || e[2] > (k - 1) * 40_000),
            "{e:?}"
        );
    }
}

/// `tools/egocentric_truth_check.py` on `seq`: its figures, checked against the bounds.
fn truth_check(py: &str, seq: &Path) -> serde_json::Value {
    let out = seq.with_extension("truth.json");
    let st = std::process::Command::new(py)
        .arg(common::root().join("tools/egocentric_truth_check.py"))
        .arg(seq)
        .arg(camera_arg())
        .arg(&out)
        .status()
        .unwrap();
    assert!(st.success());
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert!(r["max_j3d_diff_m"].as_f64().unwrap() <= 1e-6, "{r}");
    assert!(r["max_j2d_diff_px"].as_f64().unwrap() <= 0.01, "{r}");
    r
}

/// An EasyMocap motion (`synth sequence`'s walking body, 30 fps, in a z-up world) drives the
/// body: the truth is recomputed from the written files as for procedural actions, and its
/// joints follow the motion's own frames where both have one (every 30 fps frame at a
/// 10 fps ground-truth rate).
#[test]
fn an_easymocap_motion_drives_the_body() {
    let Some(py) = common::python_with(&["numpy"]) else {
        return;
    };
    let t = common::tmp();
    hmdkit::synth::sequence::write_sequence(&t.path().join("mocap"), 10, &[]).unwrap();
    synth(
        t.path(),
        "mocap",
        &[
            "--motion",
            "mocap/smpl",
            "--motion-fps",
            "30",
            "--seconds",
            "0.3",
            "--fps",
            "10",
        ],
    );
    let seq = t.path().join("ee3d/mocap");
    let r = truth_check(&py, &seq);
    assert_eq!(r["frames"], 4);
    // Frame k of the sequence is motion frame 3k: the same body (Rh, Th, poses).
    for k in 0..4 {
        let ours =
            hmdkit::body::easymocap::read_smpl(&seq.join(format!("hmdkit/smpl/{k:06}.json")), None)
                .unwrap();
        let theirs = hmdkit::body::easymocap::read_smpl(
            &t.path().join(format!("mocap/smpl/{:06}.json", 3 * k)),
            None,
        )
        .unwrap();
        let d = |a: &[Vec<f64>], b: &[Vec<f64>]| -> f64 {
            a[0].iter()
                .zip(&b[0])
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        assert!(d(&ours.th, &theirs.th) < 1e-9, "frame {k}");
        assert!(d(&ours.poses, &theirs.poses) < 1e-9, "frame {k}");
        assert!(d(&ours.rh, &theirs.rh) < 1e-9, "frame {k}");
    }
}

/// Standing still in a static scene, the sensor fires its background noise only: as many
/// events as 0.1 Hz per pixel gives (within 5 sigma of the Poisson count), spread over the
/// sensor like the noise rather than gathered on the body. A moving body fires several times
/// the noise per pose, denser on the body's image than elsewhere.
#[test]
fn a_static_scene_fires_noise_only_and_a_moving_body_fires_on_the_body() {
    let t = common::tmp();
    let s = synth(
        t.path(),
        "still",
        &["--motion", "procedural:stand", "--seconds", "0.5"],
    );
    let ev = events_of(&t.path().join("ee3d/still"));
    let expected = 0.1 * 640.0 * 480.0 * 0.5;
    let n = ev.len() as f64;
    assert!(
        (n - expected).abs() < 5.0 * expected.sqrt(),
        "{n} events, expected {expected}"
    );
    assert_eq!(s["summary"]["events"].as_f64().unwrap(), n);
    let on = ev.iter().filter(|e| e[3] == 1).count() as f64;
    assert!((on / n - 0.5).abs() < 0.03, "ON fraction {}", on / n);
    let mask = image::open(
        t.path()
            .join("ee3d/still/Blender_Segmentation/10/Segmentation/Image0003.jpg"),
    )
    .unwrap()
    .to_luma8();
    let area = mask.pixels().filter(|p| p[0] > 127).count() as f64 / (640.0 * 480.0);
    let on_body = ev
        .iter()
        .filter(|e| mask.get_pixel(e[0] as u32, e[1] as u32)[0] > 127)
        .count() as f64
        / n;
    assert!(area > 0.05, "the body covers {area} of the image");
    assert!(
        (on_body - area).abs() < 0.02,
        "{on_body} of the events on {area} of the image"
    );

    let s = synth(
        t.path(),
        "kick",
        &["--motion", "procedural:kick", "--seconds", "0.8"],
    );
    let per_pose = s["summary"]["events_per_pose"].as_f64().unwrap();
    // Several times the noise's 1,229 events per pose.
    assert!(
        per_pose > 4.0 * 0.1 * 640.0 * 480.0 / 25.0,
        "{per_pose} events per pose"
    );
    // The moving body fires more densely than the background (the ground moves too, since
    // the head does): events per pixel on the frame's mask against elsewhere in the circle.
    let seq = t.path().join("ee3d/kick");
    let ev = events_of(&seq);
    let mask = image::open(seq.join("Blender_Segmentation/15/Segmentation/Image0003.jpg"))
        .unwrap()
        .to_luma8();
    let body_px = mask.pixels().filter(|p| p[0] > 127).count() as f64;
    assert!(
        body_px > 10_000.0,
        "the mask of frame 15 covers {body_px} pixels"
    );
    let frame: Vec<_> = ev.iter().filter(|e| e[4] == 15).collect();
    let on_body = frame
        .iter()
        .filter(|e| mask.get_pixel(e[0] as u32, e[1] as u32)[0] > 127)
        .count() as f64;
    let (body_density, rest_density) = (
        on_body / body_px,
        (frame.len() as f64 - on_body) / (640.0 * 480.0 - body_px),
    );
    assert!(
        body_density > 1.5 * rest_density,
        "{body_density} events per body pixel, {rest_density} elsewhere"
    );
}

/// Event augmentation: a background recording (uniform events over 0.25 s, replayed twice in
/// a 0.5 s sequence) is mixed in outside the body. With the same seed the synthetic events are
/// unchanged, so the extra events are the background's: about its count times two times the
/// part of the image the body leaves free, and almost none on the body's masks.
#[test]
fn background_events_are_mixed_in_outside_the_body() {
    let t = common::tmp();
    let d = t.path();
    let mut s = 7u64;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let n_bg = 30_000usize;
    let bg: Vec<hmdkit::events::Event> = (0..n_bg)
        .map(|k| {
            let r = next();
            hmdkit::events::Event {
                t_us: 5_000_000 + (k as i64 * 250_000) / n_bg as i64,
                x: (r % 640) as i16,
                y: ((r >> 20) % 480) as i16,
                on: (r >> 40) & 1 == 1,
            }
        })
        .collect();
    common::write_events(&d.join("bg.aedat4"), &bg, (640, 480));
    let motion = ["--motion", "procedural:wave", "--seconds", "0.5"];
    synth(d, "plain", &motion);
    let mut with = motion.to_vec();
    with.extend_from_slice(&["--background-events", "bg.aedat4"]);
    let s = synth(d, "mixed", &with);
    let mixed = s["summary"]["background_events"].as_u64().unwrap() as usize;
    let key = |e: &[i64; 5]| (e[2], e[0], e[1], e[3]);
    let plain = events_of(&d.join("ee3d/plain"));
    let all = events_of(&d.join("ee3d/mixed"));
    assert_eq!(all.len(), plain.len() + mixed);
    // The extra events: the multiset difference.
    let mut count = std::collections::HashMap::new();
    for e in &all {
        *count.entry(key(e)).or_insert(0i64) += 1;
    }
    for e in &plain {
        *count
            .get_mut(&key(e))
            .expect("every synthetic event is still there") -= 1;
    }
    let extra: Vec<_> = all
        .iter()
        .filter(|e| {
            let c = count.get_mut(&key(e)).unwrap();
            *c -= 1;
            *c >= 0
        })
        .collect();
    assert_eq!(extra.len(), mixed);
    let mut on_mask = 0usize;
    let mut free = 0.0;
    for k in 0..=12i64 {
        let m = image::open(d.join(format!(
            "ee3d/mixed/Blender_Segmentation/{k}/Segmentation/Image0003.jpg"
        )))
        .unwrap()
        .to_luma8();
        free += m.pixels().filter(|p| p[0] <= 127).count() as f64 / (640.0 * 480.0) / 13.0;
        on_mask += extra
            .iter()
            .filter(|e| e[4] == k && m.get_pixel(e[0] as u32, e[1] as u32)[0] > 127)
            .count();
    }
    let expected = 2.0 * n_bg as f64 * free;
    assert!(
        (mixed as f64 - expected).abs() < 0.03 * expected,
        "{mixed} mixed in, {expected:.0} expected"
    );
    assert!(
        on_mask * 100 < mixed,
        "{on_mask} of {mixed} on the body's masks"
    );
    // Their times: the recording's, shifted to the start, then again after its length.
    assert!(extra.iter().all(|e| e[2] >= 0 && e[2] < 500_000));
    assert!(extra.iter().any(|e| e[2] >= 250_000));

    // A background of another sensor size is refused, naming the file.
    common::write_events(&d.join("small.aedat4"), &bg[..10], (320, 240));
    let e = synth_fails(
        d,
        &camera_arg(),
        &["--seconds", "0.2", "--background-events", "small.aedat4"],
    );
    assert!(
        e.contains("small.aedat4: cannot be the background of this camera: its sensor is 320x240"),
        "{e}"
    );
}

/// Texture and background folders: an image stretched over the ground and images tiled over
/// the parts change what is rendered (the previews differ from the procedural scene's, the
/// ground's quadrants show the background image's); made again under its name, a sequence
/// replaces the earlier one; a folder without images is an error before anything is written.
#[test]
fn texture_and_background_folders_replace_the_procedural_ones() {
    let t = common::tmp();
    let d = t.path();
    std::fs::create_dir_all(d.join("tex")).unwrap();
    std::fs::create_dir_all(d.join("bg")).unwrap();
    std::fs::create_dir_all(d.join("empty")).unwrap();
    std::fs::write(d.join("empty/notes.txt"), "no images here").unwrap();
    // Stripes for the body; a background black on its left half, white on its right.
    let stripes = image::GrayImage::from_fn(64, 64, |x, _| {
        image::Luma([if (x / 8) % 2 == 0 { 30 } else { 220 }])
    });
    stripes.save(d.join("tex/stripes.png")).unwrap();
    let halves = image::GrayImage::from_fn(200, 200, |x, _| {
        image::Luma([if x < 100 { 0 } else { 255 }])
    });
    halves.save(d.join("bg/halves.png")).unwrap();
    let base = [
        "--motion",
        "procedural:stand",
        "--seconds",
        "0.04",
        "--preview",
    ];
    synth(d, "plain", &base);
    let mut args = base.to_vec();
    args.extend_from_slice(&["--textures", "tex", "--backgrounds", "bg"]);
    synth(d, "textured", &args);
    let preview = |name: &str| {
        image::open(d.join(format!("ee3d/{name}/hmdkit/preview/000000.png")))
            .unwrap()
            .to_luma8()
    };
    let (a, b) = (preview("plain"), preview("textured"));
    let differ = a
        .pixels()
        .zip(b.pixels())
        .filter(|(p, q)| p[0].abs_diff(q[0]) > 4)
        .count();
    assert!(differ > 10_000, "{differ} pixels differ");
    // Made again under the same name, the sequence replaces the earlier one whole.
    synth(d, "textured", &base);
    assert_eq!(preview("textured"), a);
    let hidden: Vec<_> = std::fs::read_dir(d.join("ee3d"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.') && n != ".split.lock")
        .collect();
    assert!(hidden.is_empty(), "{hidden:?}");
    // The ground: the image's black half and white half, as the camera sees the square.
    let scene = {
        let mut s = render::seeded_scene(1, &nalgebra::Vector3::zeros());
        let img = hmdkit::imageio::read_gray(&d.join("bg/halves.png")).unwrap();
        s.ground_image = Some(std::sync::Arc::new(render::Texture::from_image(&img)));
        s
    };
    assert!(scene.ground_albedo(-1.0, 0.3) < 0.1 && scene.ground_albedo(1.0, 0.3) > 0.85);

    for opt in ["--textures", "--backgrounds"] {
        let e = synth_fails(d, &camera_arg(), &["--seconds", "0.04", opt, "empty"]);
        assert!(
            e.contains("empty: no images (png, jpg, bmp, tif) in this folder"),
            "{e}"
        );
        assert!(!d.join("ee3d/bad").exists());
    }
}

/// The renderer's body (its z-buffer) covers the pixels the ground truth's own mask
/// rasteriser (`gt::mask::rasterize_mask`) marks, through the same camera: two independent
/// fillings of the same projected mesh.
#[test]
fn the_rendered_body_matches_the_ground_truth_mask() {
    let (camera, _) = hmdkit::camera::formats::read_camera(Path::new(&camera_arg()), None).unwrap();
    let model = hmdkit::synth::body::procedural_body(&Default::default());
    let betas = hmdkit::synth::sequence::SHAPE;
    let motion = MotionSource::Procedural(Motion::new(&[Action::Reach], 2.0).unwrap());
    let wearer = Wearer {
        model: &model,
        betas: &betas,
        motion: &motion,
        head_from_camera: nominal_head_from_camera(),
    };
    let renderer = render::Renderer::new(
        camera.model(),
        1,
        render::seeded_scene(3, &nalgebra::Vector3::zeros()),
        render::BodySurface::of(&model, &betas),
    );
    for t_s in [0.3, 1.0] {
        let i = wearer.at(t_s).unwrap();
        let img = renderer.render(&i.t_world_from_camera, &i.vertices);
        let inv = i.t_world_from_camera.inverse();
        let cam_vertices: Vec<_> = i.vertices.iter().map(|p| inv * p).collect();
        let mask = hmdkit::gt::mask::rasterize_mask(&camera, &cam_vertices, &model.faces);
        let (mut both, mut either) = (0usize, 0usize);
        for (c, m) in img.body.iter().zip(&mask.data) {
            let (a, b) = (*c > 0.5, *m > 127);
            both += (a && b) as usize;
            either += (a || b) as usize;
        }
        let iou = both as f64 / either as f64;
        assert!(either > 5000, "t {t_s}: the body covers {either} pixels");
        assert!(iou > 0.97, "t {t_s}: IoU {iou}");
    }
}

/// Bad input: a motion shorter than --seconds, a camera that does not see the body, an
/// unknown action: clear one-line errors, and no sequence folder, partial or whole.
#[test]
fn bad_input_fails_cleanly_without_a_partial_sequence() {
    let t = common::tmp();
    let d = t.path();
    hmdkit::synth::sequence::write_sequence(&d.join("mocap"), 10, &[]).unwrap();
    let cam = camera_arg();
    let run = |extra: &[&str]| synth_fails(d, &cam, extra);
    let e = run(&[
        "--motion",
        "mocap/smpl",
        "--motion-fps",
        "30",
        "--seconds",
        "2",
    ]);
    assert!(
        e.contains("the motion lasts 0.300 s but --seconds asks for 2 s"),
        "{e}"
    );
    for v in ["0", "-1", "nan", "1e300"] {
        let e = run(&[&format!("--seconds={v}")]);
        assert!(e.contains("--seconds must be positive"), "{v}: {e}");
    }
    let e = run(&["--motion", "procedural:jump"]);
    assert!(e.contains("unknown action \"jump\""), "{e}");
    let pinhole = d.join("narrow.yaml");
    let narrow = hmdkit::camera::Camera::Pinhole(
        hmdkit::camera::Pinhole::new(640, 480, [2000.0; 2], [320.0, 240.0], [0.0; 5]).unwrap(),
    );
    std::fs::write(
        &pinhole,
        hmdkit::camera::formats::format_camera(
            &narrow,
            &Default::default(),
            hmdkit::camera::formats::CameraFormat::Hmdkit,
        )
        .unwrap(),
    )
    .unwrap();
    let e = synth_fails(d, &pinhole.display().to_string(), &["--seconds", "0.2"]);
    assert!(e.contains("it does not look at the body"), "{e}");
    let ee3d = d.join("ee3d");
    assert!(!ee3d.join("bad").exists());
    if ee3d.exists() {
        let left: Vec<_> = std::fs::read_dir(&ee3d).unwrap().collect();
        assert!(left.is_empty(), "{left:?}");
    }
}

/// Sequences written at once by several jobs (a SLURM array task per sequence) all reach the
/// split lists: 24 threads adding their own names to one root, each list read and rewritten
/// under the root's lock.
#[test]
fn concurrent_jobs_all_reach_the_split_lists() {
    let t = common::tmp();
    let root = t.path().to_path_buf();
    std::thread::scope(|s| {
        for k in 0..24 {
            let root = &root;
            s.spawn(move || {
                let split = ["train", "val", "test"][k % 3];
                hmdkit::gt::ee3d::add_to_split(root, split, &format!("seq{k:02}")).unwrap();
            });
        }
    });
    for (i, split) in ["train", "val", "test"].iter().enumerate() {
        let text = std::fs::read_to_string(root.join(format!("{split}.txt"))).unwrap();
        let want: Vec<String> = (0..24)
            .filter(|k| k % 3 == i)
            .map(|k| format!("seq{k:02}"))
            .collect();
        assert_eq!(text.lines().collect::<Vec<_>>(), want, "{split}");
    }
}

/// `--hmd` places the headset where an earlier sequence had it: with no jitter, the second
/// sequence's `T_event_from_head` is the first one's, and the head joint sits at the same
/// camera-frame point in both.
#[test]
fn hmd_places_the_headset_as_an_earlier_sequence_had_it() {
    let t = common::tmp();
    let d = t.path();
    synth(
        d,
        "first",
        &[
            "--motion",
            "procedural:wave",
            "--seconds",
            "0.04",
            "--seed",
            "5",
        ],
    );
    let hmd = "ee3d/first/hmdkit/hmd.yaml";
    synth(
        d,
        "second",
        &[
            "--motion",
            "procedural:squat",
            "--seconds",
            "0.04",
            "--seed",
            "9",
            "--hmd",
            hmd,
            "--jitter-mm",
            "0",
            "--jitter-deg",
            "0",
        ],
    );
    let read = |n: &str| {
        hmdkit::extrinsics::handeye::read_hmd(&d.join(format!("ee3d/{n}/hmdkit/hmd.yaml"))).unwrap()
    };
    let (a, b) = (read("first"), read("second"));
    assert!((a.to_homogeneous() - b.to_homogeneous()).norm() < 1e-12);
    let head = |n: &str| {
        hmdkit::gt::ee3d::read_poses(&d.join(format!("ee3d/{n}"))).unwrap()[0][0].unwrap()
    };
    let (p, q) = (head("first"), head("second"));
    assert!((0..3).all(|i| (p[i] - q[i]).abs() < 1e-9), "{p:?} {q:?}");
    // The default place differs from the perturbed one by the jitter.
    let nominal = hmdkit::synth::egocentric::nominal_head_from_camera().inverse();
    let moved = (nominal.translation.vector - a.translation.vector).norm();
    assert!(moved > 1e-4 && moved < 0.06, "{moved} m");
}

/// An AMASS-style `.npz` motion (60 fps, SMPL-H's 156 values per pose, the root rotation in
/// the pose and the translation in `trans`) holding the procedural wave gives the same ground
/// truth as the wave itself (the procedural body's pelvis is its origin, so AMASS's rotation
/// about the pelvis is EasyMocap's about the origin); BVH is refused with the reason.
#[test]
fn an_amass_motion_equals_the_same_procedural_motion() {
    let t = common::tmp();
    let d = t.path();
    let m = Motion::new(&[Action::Wave], 1.0).unwrap();
    let n = 31;
    let (mut poses, mut trans) = (Vec::new(), Vec::new());
    for i in 0..n {
        let p = m.pose_at(i as f64 / 60.0);
        let mut row = vec![0.0; 156];
        for (j, w) in p.pose.iter().enumerate().take(22) {
            row[3 * j..3 * j + 3].copy_from_slice(w.as_slice());
        }
        row[..3].copy_from_slice(p.rh.as_slice());
        poses.extend(row);
        trans.extend(p.th.iter().copied());
    }
    let mut npz = hmdkit::body::npz::NpzOut::default();
    npz.f64("poses", &[n, 156], poses)
        .f64("trans", &[n, 3], trans)
        .f64("mocap_framerate", &[], vec![60.0])
        .f64("betas", &[10], hmdkit::synth::sequence::SHAPE.to_vec());
    npz.write(&d.join("wave.npz")).unwrap();
    let args = |motion: &'static str| -> Vec<&'static str> {
        vec![
            "--motion",
            motion,
            "--seconds",
            "0.5",
            "--fps",
            "10",
            "--seed",
            "4",
        ]
    };
    synth(d, "amass", &args("wave.npz"));
    synth(d, "procedural", &args("procedural:wave"));
    let read = |n: &str| hmdkit::gt::ee3d::read_poses(&d.join(format!("ee3d/{n}"))).unwrap();
    let (a, b) = (read("amass"), read("procedural"));
    assert_eq!(a.len(), 6);
    for (fa, fb) in a.iter().zip(&b) {
        for (ja, jb) in fa.iter().zip(fb) {
            let (p, q) = (ja.unwrap(), jb.unwrap());
            assert!((0..3).all(|i| (p[i] - q[i]).abs() < 1e-9), "{p:?} {q:?}");
        }
    }
    std::fs::write(d.join("walk.bvh"), "HIERARCHY\n").unwrap();
    let e = synth_fails(d, &camera_arg(), &["--motion", "walk.bvh"]);
    assert!(
        e.contains("walk.bvh: BVH motions give joint positions"),
        "{e}"
    );
}

/// A generated sequence feeds the rest of the tool: `run` reads its events.h5, `eval` pairs
/// the poses with its sequence.json by time, its EE3D folder scores 0 against its
/// sequence.json, and `--baseline-from` scores the mean pose, which against its own frames is
/// the mean distance of each joint from its mean (computed here from the pickle).
#[test]
fn a_sequence_feeds_run_and_eval_with_the_mean_pose_baseline() {
    let t = common::tmp();
    let d = t.path();
    synth(d, "w", &["--motion", "procedural:wave", "--seconds", "0.6"]);
    let model = common::root().join("fixtures/model/stateless_tiny.onnx");
    common::hmdkit_ok_in(
        d,
        &[
            "run",
            "--model",
            &model.display().to_string(),
            "--events",
            "ee3d/w/events.h5",
            "--out",
            "p.jsonl",
            "--quiet",
        ],
    );
    let gt = "ee3d/w/hmdkit/gt/sequence.json";
    let out = common::hmdkit_ok_in(
        d,
        &[
            "eval",
            "--pred",
            "p.jsonl",
            "--gt",
            gt,
            "--baseline-from",
            "ee3d/w",
        ],
    );
    assert!(
        out.starts_with("15 of 16 ground-truth frames have a prediction (paired by time"),
        "{out}"
    );
    let v: serde_json::Value = serde_json::from_str(&common::hmdkit_ok_in(
        d,
        &[
            "eval",
            "--pred",
            "ee3d/w",
            "--gt",
            gt,
            "--json",
            "--baseline-from",
            "ee3d/w",
        ],
    ))
    .unwrap();
    assert_eq!(v["all"]["mpjpe_mm"].as_f64().unwrap(), 0.0);
    let poses = hmdkit::gt::ee3d::read_poses(&d.join("ee3d/w")).unwrap();
    let mut errs = Vec::new();
    for j in 0..16 {
        let pts: Vec<[f64; 3]> = poses.iter().filter_map(|f| f[j]).collect();
        let m: Vec<f64> = (0..3)
            .map(|c| pts.iter().map(|p| p[c]).sum::<f64>() / pts.len() as f64)
            .collect();
        errs.extend(pts.iter().map(|p| {
            ((p[0] - m[0]).powi(2) + (p[1] - m[1]).powi(2) + (p[2] - m[2]).powi(2)).sqrt() * 1e3
        }));
    }
    let want = errs.iter().sum::<f64>() / errs.len() as f64;
    let got = v["mean_pose_baseline"]["report"]["all"]["mpjpe_mm"]
        .as_f64()
        .unwrap();
    assert!((got - want).abs() < 1e-9, "{got} vs {want}");
    assert_eq!(v["mean_pose_baseline"]["from_frames"], 16);
}
