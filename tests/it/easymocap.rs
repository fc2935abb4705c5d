//! EasyMocap intri.yml / extri.yml: written, read back, and read by OpenCV's own FileStorage.

use crate::common;

use hmdkit::camera::Pinhole;
use hmdkit::camera::easymocap::{RigCamera, format_extri, format_intri, read_rig, write_rig};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use opencv::core::{FileStorage, FileStorage_Mode, Mat};
use opencv::prelude::*;

fn rig() -> Vec<RigCamera> {
    (0..4)
        .map(|i| RigCamera {
            name: format!("{:02}", i + 1),
            camera: Pinhole::new(
                1920,
                1080,
                [1400.0 + i as f64, 1398.5],
                [955.25, 545.0 - i as f64],
                [-0.12, 0.05, 0.0005, -0.0003, 0.001 * i as f64],
            )
            .unwrap(),
            t_camera_from_world: Isometry3::from_parts(
                Translation3::new(0.1 * i as f64, -1.2, 3.5 + 0.3 * i as f64),
                UnitQuaternion::from_euler_angles(-1.4 + 0.1 * i as f64, 0.2, 0.7 * i as f64),
            ),
        })
        .collect()
}

#[test]
fn rig_files_read_back_identically() {
    let t = common::tmp();
    let (i, e) = (t.path().join("intri.yml"), t.path().join("extri.yml"));
    write_rig(&i, &e, &rig()).unwrap();
    let back = read_rig(&i, &e).unwrap();
    assert_eq!(back.len(), 4);
    for (a, b) in rig().iter().zip(&back) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.camera, b.camera);
        let d = a.t_camera_from_world.inverse() * b.t_camera_from_world;
        assert!(d.translation.vector.norm() < 1e-12 && d.rotation.angle() < 1e-12);
    }
    // Writing what was read gives the same text.
    assert_eq!(format_intri(&back), format_intri(&rig()));
    let (e1, e2) = (format_extri(&back), format_extri(&rig()));
    let nums = |s: &str| -> Vec<f64> {
        s.split(['[', ']', ','])
            .filter_map(|t| t.trim().parse().ok())
            .collect()
    };
    assert!(
        nums(&e1)
            .iter()
            .zip(nums(&e2).iter())
            .all(|(a, b)| (a - b).abs() < 1e-12)
    );
}

#[test]
fn opencv_filestorage_reads_our_files() {
    let t = common::tmp();
    let (i, e) = (t.path().join("intri.yml"), t.path().join("extri.yml"));
    write_rig(&i, &e, &rig()).unwrap();
    let fs = FileStorage::new_def(i.to_str().unwrap(), FileStorage_Mode::READ as i32).unwrap();
    assert!(fs.is_opened().unwrap());
    let names = fs.get("names").unwrap();
    assert_eq!(names.size().unwrap(), 4);
    assert_eq!(names.at(2).unwrap().to_string().unwrap(), "03");
    let k: Mat = fs.get("K_02").unwrap().mat().unwrap();
    assert_eq!(*k.at_2d::<f64>(0, 0).unwrap(), 1401.0);
    assert_eq!(*k.at_2d::<f64>(1, 2).unwrap(), 544.0);
    let fe = FileStorage::new_def(e.to_str().unwrap(), FileStorage_Mode::READ as i32).unwrap();
    let tm: Mat = fe.get("T_04").unwrap().mat().unwrap();
    let expect = rig()[3].t_camera_from_world.translation.vector;
    assert!((*tm.at_2d::<f64>(2, 0).unwrap() - expect.z).abs() < 1e-15);
    let rot: Mat = fe.get("Rot_04").unwrap().mat().unwrap();
    let r = rig()[3].t_camera_from_world.rotation.to_rotation_matrix();
    assert!((*rot.at_2d::<f64>(1, 2).unwrap() - r[(1, 2)]).abs() < 1e-15);
}

#[test]
fn names_that_differ_are_reported() {
    let t = common::tmp();
    let (i, e) = (t.path().join("intri.yml"), t.path().join("extri.yml"));
    let cams = rig();
    std::fs::write(&i, format_intri(&cams)).unwrap();
    std::fs::write(&e, format_extri(&cams[..3])).unwrap();
    let err = format!("{:#}", read_rig(&i, &e).unwrap_err());
    assert!(err.contains("differ") && err.contains("04"), "{err}");
}

#[test]
fn non_finite_matrices_are_rejected() {
    let t = common::tmp();
    let (i, e) = (t.path().join("intri.yml"), t.path().join("extri.yml"));
    write_rig(&i, &e, &rig()).unwrap();
    let text = std::fs::read_to_string(&e)
        .unwrap()
        .replacen("-1.2", ".nan", 1);
    std::fs::write(&e, text).unwrap();
    let err = format!("{:#}", read_rig(&i, &e).unwrap_err());
    assert!(
        err.contains("extri.yml") && err.contains("non-finite"),
        "{err}"
    );
}
