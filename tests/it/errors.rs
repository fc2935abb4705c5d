//! The typed errors of the file boundaries (`hmdkit::error::FileError`): a caller matches on
//! the variant and reads the file it names, and the text the CLI prints through `anyhow` is
//! the one-line message of the bad-input table (tests/it/cli_errors.rs), word for word.

use std::path::Path;

use hmdkit::camera::formats::read_camera;
use hmdkit::error::FileError;
use hmdkit::infer::tract::TractModel;
use hmdkit::target::Target;

use crate::common;

/// The message as `main` prints it: the error and its causes on one line.
fn printed(e: FileError) -> String {
    format!("{:#}", anyhow::Error::from(e))
}

fn file(dir: &Path, name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

#[test]
fn event_recordings_fail_with_typed_errors_naming_the_file() {
    let dir = common::tmp();
    let d = dir.path();

    let missing = d.join("missing.aedat4");
    match hmdkit::events::open(&missing) {
        Err(FileError::Unreadable { path, source }) => {
            assert_eq!(path, missing);
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
        }
        other => panic!("{:?}", other.err()),
    }

    let notes = file(d, "notes.txt", b"hello");
    let e = hmdkit::events::open(&notes).err().unwrap();
    assert!(
        matches!(e, FileError::UnknownType { what: "event", .. }),
        "{e:?}"
    );
    assert_eq!(
        printed(e),
        format!(
            "{}: unknown event file type (expected .aedat4, .raw, .mcap or .h5)",
            notes.display()
        )
    );

    let garbage = file(d, "garbage.aedat4", b"#!AER-DAT4.0\r\n\x05\x00\x00\x00xx");
    let e = hmdkit::events::open(&garbage).err().unwrap();
    assert!(
        matches!(&e, FileError::Malformed { path, .. } if *path == garbage),
        "{e:?}"
    );
    // Formatted by itself, `{:#}` gives the same line as through anyhow; `{}` the first part.
    let alone = format!("{e:#}");
    assert_eq!(format!("{e}"), garbage.display().to_string());
    let text = printed(e);
    assert_eq!(alone, text);
    assert!(
        text.starts_with(&format!("{}: ", garbage.display())),
        "{text}"
    );
    assert_eq!(
        text.matches("garbage.aedat4").count(),
        1,
        "named once: {text}"
    );

    let huge = file(
        d,
        "huge.raw",
        b"% format EVT3;height=400000;width=400000\n% end\n\x00\x00\x00\x00",
    );
    let e = hmdkit::events::open(&huge).err().unwrap();
    assert!(
        matches!(
            e,
            FileError::SensorSize {
                width: 400000,
                height: 400000,
                max: hmdkit::camera::MAX_IMAGE_SIDE,
                ..
            }
        ),
        "{e:?}"
    );
    assert!(printed(e).contains("declares a 400000x400000 sensor"));

    let text_h5 = file(d, "text.h5", b"this is not an HDF5 file");
    let e = hmdkit::events::open(&text_h5).err().unwrap();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "not a readable HDF5 file"),
        "{e:?}"
    );
    assert_eq!(e.path(), text_h5);
}

#[test]
fn camera_target_and_model_files_fail_with_typed_errors_naming_the_file() {
    let dir = common::tmp();
    let d = dir.path();

    let xyz = file(d, "o.xyz", b"");
    let e = read_camera(&xyz, None).err().unwrap();
    assert!(
        matches!(e, FileError::UnknownType { what: "camera", .. }),
        "{e:?}"
    );

    let bad = file(
        d,
        "bad.json",
        br#"{"pol": [1.0], "invpol": [], "xc": 1, "yc": 1}"#,
    );
    let e = read_camera(&bad, None).err().unwrap();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "not a valid OcamJson camera file"),
        "{e:?}"
    );

    let e = read_camera(&d.join("none.yaml"), None).err().unwrap();
    assert!(matches!(e, FileError::Unreadable { .. }), "{e:?}");

    let circles = file(
        d,
        "circles.yaml",
        b"name: c\nkind: circles\ninner_corners: {rows: 4, cols: 5}\nsquare_size_m: 0.03\n",
    );
    let e = Target::load(&circles).err().unwrap();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "invalid target"),
        "{e:?}"
    );
    assert_eq!(
        printed(e),
        format!(
            "{}: invalid target: kind 'circles' is not supported (only checkerboard)",
            circles.display()
        )
    );
    let not_yaml = file(d, "t.yaml", b"rows: [");
    let e = Target::load(&not_yaml).err().unwrap();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "not a valid target file"),
        "{e:?}"
    );

    let junk = file(d, "model.onnx", b"\x3f\x3f\x3f\x3f not a protobuf");
    let e = TractModel::load(&junk).err().unwrap();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "not an ONNX model"),
        "{e:?}"
    );
    // A PyTorch checkpoint (a zip archive) is told apart, with the way to export it.
    let ckpt = file(d, "ckpt.onnx", b"PK\x03\x04 a zip archive");
    let e = TractModel::load(&ckpt).err().unwrap();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what.contains("tools/export_onnx.py")),
        "{e:?}"
    );
    // A real ONNX model outside the contract: the contract check says why, naming the file once.
    let wrong = common::root().join("fixtures/model/wrong_signature.onnx");
    let e = TractModel::load(&wrong).err().unwrap();
    assert!(
        matches!(&e, FileError::Malformed { path, .. } if *path == wrong),
        "{e:?}"
    );
    let text = printed(e);
    assert_eq!(text.matches("wrong_signature.onnx").count(), 1, "{text}");
    // And the fixture model loads.
    TractModel::load(&common::root().join("fixtures/model/stateless_tiny.onnx")).unwrap();
}

/// The body and trajectory readers of `gt run`: meshes, joint files and their mappings,
/// EasyMocap frames, SMPL models, trajectories, the headset file, and the EE3D poses, sync files and
/// `sequence.json` of `gt` and `eval`. Each names its file once.
#[test]
fn body_and_trajectory_readers_fail_with_typed_errors_naming_the_file() {
    use hmdkit::body::joints::{Units, load_mapping, read_joints};
    let dir = common::tmp();
    let d = dir.path();

    let mesh = file(d, "frame.xyz", b"1 2 3");
    let e = hmdkit::body::mesh_io::read_mesh_vertices(&mesh).unwrap_err();
    assert!(
        matches!(e, FileError::UnknownType { what: "mesh", .. }),
        "{e:?}"
    );
    once(&e, &mesh);
    let missing = d.join("missing.ply");
    let e = hmdkit::body::mesh_io::read_mesh_vertices(&missing).unwrap_err();
    assert!(matches!(e, FileError::Unreadable { .. }), "{e:?}");
    let ply = file(
        d,
        "bad.ply",
        b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nend_header\n1\n2\n",
    );
    let e = hmdkit::body::mesh_io::read_mesh_vertices(&ply).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &ply).contains("no vertex property y"));

    let units = Units {
        scale: 1.0,
        y_up: false,
    };
    let txt = file(d, "joints.txt", b"");
    let e = read_joints(&txt, units).unwrap_err();
    assert!(
        matches!(e, FileError::UnknownType { what: "joints", .. }),
        "{e:?}"
    );
    let bvh = file(d, "walk.bvh", b"MOTION\n");
    let e = read_joints(&bvh, units).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &bvh).contains("not a BVH file"));
    let csv = file(d, "joints.csv", b"frame,a_x,a_y,a_z\n0,1,2\n");
    let e = read_joints(&csv, units).unwrap_err();
    assert!(once(&e, &csv).contains("line 2 has 3 cells"));
    let quoted = file(d, "quoted.csv", b"frame,\"a_x\n");
    let e = read_joints(&quoted, units).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    once(&e, &quoted);
    let names = vec!["Hips".to_string()];
    let mapping = file(d, "map.json", b"[1, 2]");
    let e = load_mapping(&mapping, &names).unwrap_err();
    assert!(once(&e, &mapping).contains("not a JSON object"));

    let smpl = file(d, "000000.json", b"{\"not\": \"a list\"}");
    let e = hmdkit::body::easymocap::read_smpl(&smpl, None).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &smpl).contains("not an EasyMocap"));
    let empty = file(d, "000001.json", b"[]");
    let e = hmdkit::body::easymocap::read_keypoints3d(&empty, Some(3)).unwrap_err();
    assert!(once(&e, &empty).contains("no person with id 3"));

    let model = d.join("model.npz");
    hmdkit::body::npz::NpzOut::default()
        .f64("x", &[1], vec![1.0])
        .write(&model)
        .unwrap();
    let e = hmdkit::body::smpl::SmplModel::load(&model).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &model).contains("no array 'v_template'"));
    let not_npz = file(d, "model2.npz", b"not a zip archive");
    let e = hmdkit::body::smpl::SmplModel::load(&not_npz).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &not_npz).contains("not a readable .npz archive"));
    let e = hmdkit::body::smpl::SmplModel::load(&d.join("none.npz")).unwrap_err();
    assert!(matches!(e, FileError::Unreadable { .. }), "{e:?}");

    let pickle = file(d, "poses.pickle", b"not a pickle");
    let e = hmdkit::gt::ee3d::read_poses(&pickle).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &pickle).contains("not a readable pickle"));
    let sync = file(d, "sync.csv", b"trajectory_frame,mocap_frame\n1,2,3\n");
    let e = hmdkit::gt::sequence::Alignment::read_sync(&sync).unwrap_err();
    assert!(once(&e, &sync).contains("line 2: expected trajectory_frame,mocap_frame"));
    let seq = file(d, "sequence.json", b"{}");
    let e = hmdkit::gt::sequence::Sequence::read(&seq).err().unwrap();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "not an hmdkit sequence.json"),
        "{e:?}"
    );
    once(&e, &seq);

    let hmd = file(d, "hmd.yaml", b"T_event_from_head: [1, 2]\n");
    let e = hmdkit::extrinsics::handeye::read_hmd(&hmd).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &hmd).contains("no 4x4 T_event_from_head"));

    let traj = file(d, "trajectory.csv", b"frame,x\n1,2\n");
    let e = hmdkit::extrinsics::trajectory::read_trajectory(&traj).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &traj).contains("not a trajectory CSV"));
}

/// [`printed`] of a borrowed error.
fn printed_ref(e: &FileError) -> String {
    format!("{e:#}")
}

/// The printed message of `e`, which must name `p` exactly once and be about `p`.
fn once(e: &FileError, p: &Path) -> String {
    let text = printed_ref(e);
    assert_eq!(
        text.matches(&p.display().to_string()).count(),
        1,
        "the file named once: {text}"
    );
    assert_eq!(e.path(), p);
    text
}

/// The rig files, a part segmentation, a video and input folders: each error names the file
/// or folder at fault, both files where an `intri.yml` and its `extri.yml` disagree.
#[test]
fn rig_segmentation_and_video_readers_fail_with_typed_errors_naming_the_file() {
    use hmdkit::camera::easymocap::{RigCamera, format_extri, format_intri, read_rig};
    let dir = common::tmp();
    let d = dir.path();
    let cam = RigCamera {
        name: "01".into(),
        camera: hmdkit::camera::Pinhole::new(640, 480, [500.0; 2], [320.0, 240.0], [0.0; 5])
            .unwrap(),
        t_camera_from_world: nalgebra::Isometry3::identity(),
    };
    let mut other = cam.clone();
    other.name = "02".into();
    let one = std::slice::from_ref(&cam);
    let intri = file(d, "intri.yml", format_intri(one).as_bytes());
    let extri = file(
        d,
        "extri.yml",
        format_extri(&[cam.clone(), other]).as_bytes(),
    );
    let e = read_rig(&intri, &extri).unwrap_err();
    match &e {
        FileError::Inconsistent { path, other, what } => {
            assert_eq!((path, other), (&intri, &extri));
            assert!(what.contains("only in extri [\"02\"]"), "{what}");
        }
        e => panic!("{e:?}"),
    }
    let text = printed_ref(&e);
    assert!(
        text.contains("intri.yml and ") && text.contains("extri.yml: camera names differ"),
        "{text}"
    );

    let extri = file(d, "extri.yml", format_extri(one).as_bytes());
    let intri = file(
        d,
        "intri.yml",
        format_intri(one).replace("K_01", "Q_01").as_bytes(),
    );
    let e = read_rig(&intri, &extri).unwrap_err();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "camera '01'"),
        "{e:?}"
    );
    assert!(once(&e, &intri).contains("missing 'K_01'"));
    let broken = file(d, "x.yml", b"[unclosed");
    let e = read_rig(&extri, &broken).unwrap_err();
    assert!(
        matches!(&e, FileError::Invalid { what, .. } if what == "not an OpenCV FileStorage YAML file"),
        "{e:?}"
    );
    once(&e, &broken);

    let seg = file(d, "seg.json", br#"{"head": [0, 1], "leftHand": [7]}"#);
    let e = hmdkit::gt::visibility::BodyParts::from_segmentation(&seg, 3).unwrap_err();
    assert!(matches!(e, FileError::Malformed { .. }), "{e:?}");
    assert!(once(&e, &seg).contains("part 'leftHand' lists 7, not a vertex index below 3"));
    let seg = file(d, "seg.json", b"[1, 2]");
    let e = hmdkit::gt::visibility::BodyParts::from_segmentation(&seg, 3).unwrap_err();
    assert!(matches!(e, FileError::Invalid { .. }), "{e:?}");

    let video = file(d, "clip.mp4", b"not a video at all");
    let e = hmdkit::imageio::VideoReader::open(&video).err().unwrap();
    assert!(matches!(e, FileError::Invalid { .. }), "{e:?}");
    once(&e, &video);
    let e = hmdkit::imageio::VideoReader::open(&d.join("none.mp4"))
        .err()
        .unwrap();
    assert!(matches!(e, FileError::Unreadable { .. }), "{e:?}");

    // Folders: missing, without what they should hold, or a file given for one.
    let list = hmdkit::calib::pipeline::list_images;
    assert!(matches!(
        list(&d.join("nowhere")),
        Err(FileError::Unreadable { .. })
    ));
    let e = list(d).unwrap_err();
    assert!(matches!(e, FileError::Unsuitable { .. }), "{e:?}");
    assert_eq!(
        once(&e, d),
        format!(
            "{}: no images (png, jpg, bmp, tif) in this folder",
            d.display()
        )
    );
    let e = list(&video).unwrap_err();
    assert!(once(&e, &video).contains("a single image where a folder of several is needed"));
    let smpl = d.join("smpl");
    std::fs::create_dir(&smpl).unwrap();
    let e = hmdkit::body::easymocap::frame_files(&smpl).unwrap_err();
    assert!(matches!(e, FileError::Unsuitable { .. }), "{e:?}");
    assert!(once(&e, &smpl).ends_with("no frame files (json)"));
}
