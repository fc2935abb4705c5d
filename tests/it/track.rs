//! Multi-view head-board tracking in a synthetic rig (0.3 px corner noise).

use crate::common;

use hmdkit::geometry::pose_difference;

use std::sync::Arc;

use hmdkit::camera::diff::DiffCamera;
use hmdkit::camera::easymocap::RigCamera;
use hmdkit::camera::{Camera, CameraModel};
use hmdkit::extrinsics::track::{
    TrackOptions, TrackedFrame, interpolate_gaps, solve_frame, solve_frame_lm,
};
use hmdkit::extrinsics::trajectory::read_trajectory;
use hmdkit::synth::studio::Studio;
use nalgebra::{Isometry3, Point2};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

/// The rig and the differentiable form of its cameras.
fn rig_and_cameras(n: usize) -> (Vec<RigCamera>, Vec<Arc<DiffCamera>>) {
    let rig = Studio::reference().rig(n);
    let cams = rig
        .iter()
        .map(|r| Arc::new(DiffCamera::of(&Camera::Pinhole(r.camera.clone()))))
        .collect();
    (rig, cams)
}

/// The head board moving over the floor: frame `k` of the studio's trajectory.
fn head_pose(k: usize) -> Isometry3<f64> {
    Studio::reference().head_trajectory(k)
}

#[test]
fn four_camera_poses_within_1_mm_and_0_1_deg_on_every_frame() {
    let (rig, cams) = rig_and_cameras(4);
    let head = Studio::reference().head;
    let board = head.corners_board();
    let noise = Normal::new(0.0, 0.3).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
    let (mut worst_mm, mut worst_deg, mut fast_vs_lm): (f64, f64, f64) = (0.0, 0.0, 0.0);
    for k in 0..20 {
        let truth = head_pose(k);
        let obs: Vec<(usize, Vec<Point2<f64>>)> = rig
            .iter()
            .enumerate()
            .map(|(ci, r)| {
                let t = r.t_camera_from_world * truth;
                let c = board
                    .iter()
                    .map(|p| {
                        let q = r.camera.project(&(t * p).coords).unwrap();
                        assert!(r.camera.in_image(&q));
                        Point2::new(q.x + noise.sample(&mut rng), q.y + noise.sample(&mut rng))
                    })
                    .collect();
                (ci, c)
            })
            .collect();
        let (est, used, rms) = solve_frame(&rig, &board, &obs, &TrackOptions::default()).unwrap();
        assert_eq!(used.len(), 4);
        assert!(rms < 0.6, "rms {rms}");
        let (mm, deg) = pose_difference(&est, &truth);
        worst_mm = worst_mm.max(mm);
        worst_deg = worst_deg.max(deg);
        // The fast path and the shared least-squares core reach the same minimum.
        let (lm, used_lm, rms_lm) =
            solve_frame_lm(&rig, &cams, &board, &obs, &TrackOptions::default()).unwrap();
        assert_eq!(used, used_lm);
        let (dmm, ddeg) = pose_difference(&est, &lm);
        fast_vs_lm = fast_vs_lm.max(dmm);
        assert!(dmm < 1e-4 && ddeg < 1e-5, "fast vs LM: {dmm} mm {ddeg} deg");
        assert!((rms - rms_lm).abs() < 1e-6, "{rms} vs {rms_lm}");
    }
    eprintln!(
        "4-camera tracking, worst over 20 frames: {worst_mm:.3} mm, {worst_deg:.4} deg; \
         fast vs LM core {fast_vs_lm:.2e} mm"
    );
    assert!(
        worst_mm <= 1.0 && worst_deg <= 0.1,
        "{worst_mm} mm {worst_deg} deg"
    );
}

#[test]
fn an_outlier_view_is_rejected() {
    let (rig, _) = rig_and_cameras(4);
    let board = Studio::reference().head.corners_board();
    let truth = head_pose(3);
    let obs: Vec<(usize, Vec<Point2<f64>>)> = rig
        .iter()
        .enumerate()
        .map(|(ci, r)| {
            let t = r.t_camera_from_world * truth;
            // Camera 2 is 15 px off (a bumped camera).
            let off = if ci == 2 { 15.0 } else { 0.0 };
            (
                ci,
                board
                    .iter()
                    .map(|p| {
                        let q = r.camera.project(&(t * p).coords).unwrap();
                        Point2::new(q.x + off, q.y)
                    })
                    .collect(),
            )
        })
        .collect();
    let (est, used, _) = solve_frame(&rig, &board, &obs, &TrackOptions::default()).unwrap();
    assert_eq!(used, vec![0, 1, 3]);
    let (mm, deg) = pose_difference(&est, &truth);
    assert!(mm < 0.01 && deg < 0.001, "{mm} {deg}");
}

#[test]
fn a_slipped_corner_leaves_the_fit_and_its_view_stays() {
    let (rig, _) = rig_and_cameras(4);
    let board = Studio::reference().head.corners_board();
    let truth = head_pose(5);
    let mut obs: Vec<(usize, Vec<Point2<f64>>)> = rig
        .iter()
        .enumerate()
        .map(|(ci, r)| {
            let t = r.t_camera_from_world * truth;
            let c = board
                .iter()
                .map(|p| r.camera.project(&(t * p).coords).unwrap())
                .collect();
            (ci, c)
        })
        .collect();
    // One corner of camera 1 slipped 9.5 px to the next edge (as seen on a JPEG frame).
    obs[1].1[23].y += 9.5;
    let (est, used, rms) = solve_frame(&rig, &board, &obs, &TrackOptions::default()).unwrap();
    assert_eq!(used, vec![0, 1, 2, 3]);
    assert!(rms < 1e-6, "rms over the kept corners {rms}");
    let (mm, deg) = pose_difference(&est, &truth);
    assert!(mm < 1e-6 && deg < 1e-6, "{mm} mm {deg} deg");
}

#[test]
fn too_few_views_and_gap_interpolation() {
    let (rig, _) = rig_and_cameras(4);
    let board = Studio::reference().head.corners_board();
    let one = vec![(
        0usize,
        board
            .iter()
            .map(|p| {
                let q = rig[0]
                    .camera
                    .project(&((rig[0].t_camera_from_world * head_pose(0)) * p).coords)
                    .unwrap();
                Point2::new(q.x, q.y)
            })
            .collect(),
    )];
    let err = solve_frame(&rig, &board, &one, &TrackOptions::default()).unwrap_err();
    assert!(format!("{err:#}").contains("needs 2"));
    let mut frames: Vec<TrackedFrame> = (0..6)
        .map(|k| TrackedFrame {
            frame: k,
            t_world_from_board: [0, 4, 5].contains(&k).then(|| head_pose(k)),
            views: vec![],
            residual_px: 0.0,
            status: if [0, 4, 5].contains(&k) {
                "solved".into()
            } else {
                "too_few_views".into()
            },
        })
        .collect();
    interpolate_gaps(&mut frames, 5);
    assert_eq!(frames[2].status, "interpolated");
    let (mm, deg) = pose_difference(&frames[2].t_world_from_board.unwrap(), &head_pose(2));
    // The trajectory is smooth: the interpolation is close to the truth.
    assert!(mm < 5.0 && deg < 1.0, "{mm} {deg}");
    let mut short = frames.clone();
    for f in short.iter_mut().skip(1).take(3) {
        f.t_world_from_board = None;
        f.status = "too_few_views".into();
    }
    interpolate_gaps(&mut short, 2);
    assert_eq!(
        short[2].status, "too_few_views",
        "a 3-frame gap is not filled with max_gap 2"
    );
}

#[test]
fn track_command_on_a_rendered_capture() {
    let s = Studio::reference();
    let t = common::tmp();
    let root = t.path();
    let truth: Vec<Isometry3<f64>> = (0..3).map(|k| head_pose(4 * k)).collect();
    s.write_capture(3, &truth, root, 2, false).unwrap();
    // Camera 03 lost frame 1: two views remain.
    std::fs::remove_file(root.join("images/03/000001.png")).unwrap();
    write_truth_inputs(&s, root);
    common::hmdkit_ok_in(
        root,
        &track_here("traj.json", &["--quiet", "--mcap", "traj.mcap"]),
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("traj.json")).unwrap()).unwrap();
    // `--json`: the summary as one object on stdout, the same trajectory written.
    let summary: serde_json::Value = serde_json::from_str(&common::hmdkit_ok_in(
        root,
        &track_here("traj_j.json", &["--quiet", "--json"]),
    ))
    .unwrap();
    assert_eq!(
        (
            &summary["frames"],
            &summary["solved"],
            &summary["interpolated"],
            &summary["without_pose"]
        ),
        (&3.into(), &2.into(), &1.into(), &0.into()),
        "{summary}"
    );
    assert!(summary["detect_s"].as_f64().unwrap() > 0.0, "{summary}");
    assert_eq!(
        std::fs::read_to_string(root.join("traj_j.json")).unwrap(),
        std::fs::read_to_string(root.join("traj.json")).unwrap()
    );
    // The MCAP holds two transforms per frame, readable by the mcap crate's reader.
    let bytes = std::fs::read(root.join("traj.mcap")).unwrap();
    let msgs: Vec<mcap::Message> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(msgs.len(), 6);
    assert_eq!(msgs[0].channel.topic, "/tf");
    assert_eq!(
        msgs[0].channel.schema.as_ref().unwrap().name,
        "foxglove.FrameTransform"
    );
    assert_eq!(msgs[0].channel.message_encoding, "protobuf");
    use foxglove::Decode as _;
    let m0 = foxglove::messages::FrameTransform::decode(&msgs[1].data[..]).unwrap();
    assert_eq!(m0.child_frame_id, "event_camera");
    let te = (s.t_event_from_head * truth[0].inverse())
        .inverse()
        .translation
        .vector;
    let x = m0.translation.as_ref().unwrap().x;
    assert!((x - te.x).abs() < 1e-3, "{m0:?}");
    // Camera 03 lost frame 1 and camera 01 does not find the board in it: one view left, so
    // the frame is flagged and interpolated between its neighbours.
    assert_eq!(v[1]["status"], "interpolated", "{}", v[1]);
    assert_eq!(v[1]["views"], serde_json::json!(["02"]));
    for (k, th) in truth.iter().enumerate() {
        let f = &v[k];
        let m: [[f64; 4]; 4] = serde_json::from_value(f["M_WE"].clone()).unwrap();
        let we = hmdkit::geometry::rows_to_iso(&m);
        let truth_we = s.t_event_from_head * th.inverse();
        let (mm, deg) = pose_difference(&we, &truth_we);
        eprintln!(
            "frame {k} ({}): M_WE off by {mm:.3} mm, {deg:.4} deg",
            f["status"]
        );
        if k != 1 {
            assert_eq!(f["status"], "solved", "{f}");
            assert!(f["views"].as_array().unwrap().len() >= 2);
            assert!(mm <= 1.0 && deg <= 0.1, "frame {k}: {mm} mm {deg} deg");
        } else {
            assert!(
                mm <= 20.0 && deg <= 2.0,
                "interpolated frame {k}: {mm} mm {deg} deg"
            );
        }
    }
    // EasyMocap's own intri.yml has no H_/W_ entries: the sizes come from the images and the
    // trajectory is the same. A size that is given must still match the images.
    let intri = std::fs::read_to_string(root.join("intri.yml")).unwrap();
    assert!(intri.contains("\nH_01: "), "{intri}");
    let bare: String = intri
        .lines()
        .filter(|l| !l.starts_with("H_") && !l.starts_with("W_"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(root.join("intri.yml"), &bare).unwrap();
    let args = track_here("bare.json", &[]);
    let (_, stderr) = common::hmdkit_ok_both(root, &args);
    assert!(
        stderr.contains("no H_/W_ for camera(s) 01, 02, 03"),
        "{stderr}"
    );
    assert_eq!(
        std::fs::read_to_string(root.join("bare.json")).unwrap(),
        std::fs::read_to_string(root.join("traj.json")).unwrap()
    );
    std::fs::write(
        root.join("intri.yml"),
        bare.replace("names:", "H_02: 100\nW_02: 100\nnames:"),
    )
    .unwrap();
    let e = common::hmdkit_fails_in(root, &args);
    assert!(e.contains("but camera 02 in intri.yml is 100x100"), "{e}");
}

/// `hmd.yaml` with the true `T_event_from_head` and the head target, in `root`.
/// `hmdkit track` on the capture in the working folder (its `head.yaml` and `hmd.yaml`),
/// writing `out`, with `extra` arguments.
fn track_here<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "track",
        "--rig",
        ".",
        "--target",
        "head.yaml",
        "--hmd",
        "hmd.yaml",
        "-o",
        out,
    ];
    args.extend_from_slice(extra);
    args
}

fn write_truth_inputs(s: &Studio, root: &std::path::Path) {
    let hmd = format!(
        "T_event_from_head: {:?}\n",
        hmdkit::geometry::iso_to_rows(&s.t_event_from_head)
    );
    std::fs::write(root.join("hmd.yaml"), hmd).unwrap();
    std::fs::write(
        root.join("head.yaml"),
        serde_yaml_ng::to_string(&s.head).unwrap(),
    )
    .unwrap();
}

/// `root/capture` with the intri.yml/extri.yml of the studio's first `cameras` cameras and no
/// recordings yet, plus the truth inputs in `root`; returns the capture folder.
fn rig_without_recordings(root: &std::path::Path, cameras: usize) -> std::path::PathBuf {
    let s = Studio::reference();
    let cap = root.join("capture");
    hmdkit::camera::easymocap::write_rig(
        &cap.join("intri.yml"),
        &cap.join("extri.yml"),
        &s.rig(cameras),
    )
    .unwrap();
    write_truth_inputs(&s, root);
    cap
}

const TRACK: [&str; 8] = [
    "track",
    "--quiet",
    "--rig",
    "capture",
    "--target",
    "head.yaml",
    "--hmd",
    "hmd.yaml",
];

#[test]
fn track_command_on_a_video_capture_written_by_synth_studio() {
    let t = common::tmp();
    let root = t.path();
    let cam = common::root().join("fixtures/cameras/eventego3d-intrinsics.json");
    common::hmdkit_ok_in(
        root,
        &[
            "synth",
            "studio",
            "--camera",
            cam.to_str().unwrap(),
            "--out",
            ".",
            "--cameras",
            "3",
            "--frames",
            "4",
            "--event-frames",
            "1",
            "--video",
        ],
    );
    assert!(root.join("capture/videos/01.avi").is_file());
    assert!(!root.join("capture/images").exists());
    write_truth_inputs(&Studio::reference(), root);
    let mut args = TRACK.to_vec();
    args.extend(["-o", "traj.csv"]);
    common::hmdkit_ok_in(root, &args);
    let got = read_trajectory(&root.join("traj.csv")).unwrap();
    let truth = read_trajectory(&root.join("capture/truth.csv")).unwrap();
    assert_eq!(got.len(), 4);
    for (g, t) in got.iter().zip(&truth) {
        assert_eq!(g.name, t.name);
        assert_eq!(g.status, "solved", "{g:?}");
        let (mm, deg) = pose_difference(
            &g.t_event_from_world.unwrap(),
            &t.t_event_from_world.unwrap(),
        );
        eprintln!(
            "video frame {}: M_WE off by {mm:.3} mm, {deg:.4} deg, views {:?}, {:?} px",
            g.name, g.views, g.residual_px
        );
        assert!(
            mm <= 1.0 && deg <= 0.1,
            "frame {}: {mm} mm {deg} deg",
            g.name
        );
    }
}

#[test]
fn undecodable_video_is_named_and_nothing_is_written() {
    let t = common::tmp();
    let root = t.path();
    let cap = rig_without_recordings(root, 2);
    std::fs::create_dir_all(cap.join("videos")).unwrap();
    std::fs::write(cap.join("videos/01.mp4"), b"this is not a video at all").unwrap();
    std::fs::write(cap.join("videos/02.mp4"), b"").unwrap();
    let mut args = TRACK.to_vec();
    args.extend(["-o", "traj.csv"]);
    let err = common::hmdkit_fails_in(root, &args);
    assert!(
        err.contains("videos/0") && err.contains("cannot decode"),
        "{err}"
    );
    assert!(!root.join("traj.csv").exists());
}

#[test]
fn a_rig_with_fewer_cameras_than_views_needed() {
    let t = common::tmp();
    let root = t.path();
    rig_without_recordings(root, 1);
    let mut args = TRACK.to_vec();
    args.extend(["-o", "traj.csv"]);
    let err = common::hmdkit_fails_in(root, &args);
    assert!(
        err.contains("intri.yml") && err.contains("1 camera"),
        "{err}"
    );
}

/// `track` killed with SIGKILL while it tracks leaves neither the trajectory nor the MCAP file,
/// nor a temporary file that could pass for one.
#[test]
fn killed_track_leaves_no_output() {
    let s = Studio::reference();
    let t = common::tmp();
    let root = t.path();
    let truth: Vec<Isometry3<f64>> = (0..24).map(head_pose).collect();
    s.write_capture(2, &truth, root, 5, false).unwrap();
    write_truth_inputs(&s, root);
    let before: Vec<_> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(track_here("traj.csv", &["--quiet", "--mcap", "traj.mcap"]))
        .current_dir(root)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    assert!(
        child.try_wait().unwrap().is_none(),
        "track ended within 1.5 s: give it more frames so that the kill lands mid-work"
    );
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let after: Vec<String> = std::fs::read_dir(root)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| !before.contains(n))
        .map(|n| n.to_string_lossy().into_owned())
        .collect();
    assert!(after.is_empty(), "left behind: {after:?}");
}

/// A view whose grid runs past the target's corners (here: a larger board in camera 03's
/// frame 0) is skipped and named, and the frame is solved from the other views; a target that
/// no view agrees with is still the error, naming the target.
#[test]
fn a_view_with_a_larger_board_is_skipped_not_fatal() {
    let s = Studio::reference();
    let t = common::tmp();
    let root = t.path();
    let truth: Vec<Isometry3<f64>> = (0..3).map(|k| head_pose(4 * k)).collect();
    s.write_capture(3, &truth, root, 2, false).unwrap();
    write_truth_inputs(&s, root);
    // The same capture with a board of 7x8 inner corners in place of the 5x6 head board.
    let big = Studio {
        head: hmdkit::target::Target::checkerboard("big-7x8-50mm", 7, 8, 0.05),
        ..Studio::reference()
    };
    let other = common::tmp();
    big.write_capture(3, &truth, other.path(), 2, false)
        .unwrap();
    std::fs::copy(
        other.path().join("images/03/000000.png"),
        root.join("images/03/000000.png"),
    )
    .unwrap();
    let args = track_here("traj.json", &[]);
    let (so, se) = common::hmdkit_ok_both(root, &args);
    assert_eq!(se.matches("; skipped").count(), 1, "{se}");
    assert!(se.contains("images/03/000000.png"), "{se}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root.join("traj.json")).unwrap()).unwrap();
    assert_eq!(v[0]["status"], "solved", "{so}\n{v}");
    assert_eq!(v[0]["views"], serde_json::json!(["01", "02"]), "{v}");
    // Every view shows the larger board: no frame gets a pose, and the error names the
    // target instead of writing a trajectory without poses.
    write_truth_inputs(&s, other.path());
    let err = common::hmdkit_fails_in(other.path(), &args);
    assert!(
        err.contains("no frame has a pose")
            && err.contains("of 9 view(s)")
            && err.contains("check the target file"),
        "{err}"
    );
    assert!(!other.path().join("traj.json").exists());
}
