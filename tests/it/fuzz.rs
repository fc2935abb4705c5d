//! Fuzzing every reader as the commands run it, on stable Rust (cargo-fuzz needs nightly): a
//! seeded mutation fuzzer per target, from the seed corpus in `fixtures/fuzz/<target>/`
//! (`tools/fuzz_seeds.py` writes it with the tools users' files come from). Each case stacks one
//! to three mutations (bit flips, an 8-byte field set to an extreme value, truncation, a span
//! copied elsewhere, bytes deleted, random bytes inserted, a span repeated), writes the file
//! under the seed's name and runs the reader and what the command does with its result. A
//! panic is a crash (the case is kept in `target/fuzz-crashes/<target>/`); errors are fine.
//!
//! `cargo test --test it fuzz::` runs each target for `HMDKIT_FUZZ_SECONDS` (default 2) seconds;
//! `tools/fuzz.sh MINUTES` runs them longer in both build profiles and collects the figures
//! (`HMDKIT_FUZZ_REPORT`: a JSON-lines file to append each target's cases and crashes to).

use crate::common;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use hmdkit::camera::CameraModel;
use rand::{Rng, SeedableRng};

/// One mutation of `b` (never empty afterwards).
fn mutate(b: &mut Vec<u8>, rng: &mut impl Rng) {
    if b.is_empty() {
        b.push(rng.random());
        return;
    }
    match rng.random_range(0..7) {
        0 => {
            for _ in 0..rng.random_range(1..16) {
                let i = rng.random_range(0..b.len());
                b[i] ^= 1 << rng.random_range(0..8);
            }
        }
        1 if b.len() > 8 => {
            // A size, a count or a timestamp set to an extreme value, at an 8-byte boundary
            // half the time (where int64 columns lie), 4 bytes wide a third of the time.
            let wide = rng.random_range(0..3) > 0;
            let n = if wide { 8 } else { 4 };
            let mut i = rng.random_range(0..b.len() - n);
            if rng.random_bool(0.5) {
                i -= i % n;
            }
            let v: u64 = [
                u64::MAX,
                1 << 62,
                i64::MIN as u64,
                0x7fff_ffff,
                0x8000_0000,
                0,
            ][rng.random_range(0..6)];
            b[i..i + n].copy_from_slice(&v.to_le_bytes()[..n]);
        }
        2 => b.truncate(rng.random_range(1..=b.len())),
        3 if b.len() > 2 => {
            let n = rng.random_range(1..4096.min(b.len() / 2).max(2));
            let from = rng.random_range(0..b.len() - n);
            let to = rng.random_range(0..b.len() - n);
            let span = b[from..from + n].to_vec();
            b[to..to + n].copy_from_slice(&span);
        }
        4 if b.len() > 1 => {
            let i = rng.random_range(0..b.len() - 1);
            let n = rng.random_range(1..64.min(b.len() - i));
            b.drain(i..i + n);
        }
        5 => {
            let i = rng.random_range(0..=b.len());
            let n = rng.random_range(1..32);
            let bytes: Vec<u8> = (0..n)
                .map(|_| {
                    // Text formats: digits, signs and separators as often as any byte.
                    if rng.random_bool(0.5) {
                        b"0123456789-.e+, \n[]{}:\"nNaI"[rng.random_range(0..27)]
                    } else {
                        rng.random()
                    }
                })
                .collect();
            b.splice(i..i, bytes);
        }
        _ => {
            // A span repeated: counts that no longer match what follows.
            let n = rng.random_range(1..=256.min(b.len()));
            let at = rng.random_range(0..=b.len() - n);
            let span = b[at..at + n].to_vec();
            let times = rng.random_range(1..8);
            for _ in 0..times {
                b.splice(at..at, span.iter().copied());
            }
        }
    }
}

thread_local! {
    /// Set while this thread runs fuzz cases: their panics are recorded, not printed.
    static FUZZING: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    static LAST_PANIC: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) };
}

/// One panic hook for the whole test binary (tests run in parallel): a fuzzing thread's panic
/// message is kept for its report; every other panic (a failed assertion) prints as usual.
/// Panics on rayon's worker threads inside a case print (they are re-raised in the case).
fn quiet_panics_while_fuzzing() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if FUZZING.with(|f| f.get()) {
                LAST_PANIC.with(|m| *m.borrow_mut() = info.to_string());
            } else {
                default(info);
            }
        }));
    });
}

/// The seeds of a target: every file of `fixtures/fuzz/<target>/`.
fn seeds(target: &str) -> Vec<(String, Vec<u8>)> {
    let dir = common::root().join("fixtures/fuzz").join(target);
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e} (tools/fuzz_seeds.py writes it)", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    out.sort();
    assert!(!out.is_empty(), "{}: no seeds", dir.display());
    out
}

fn budget() -> Duration {
    let s: f64 = std::env::var("HMDKIT_FUZZ_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2.0);
    Duration::from_secs_f64(s)
}

/// Fuzz a target for the time budget and assert that nothing crashed.
fn fuzz(target: &str, companions: &[&str], run: &dyn Fn(&Path)) {
    let crashes = fuzz_target(target, companions, budget(), true, run);
    assert!(
        crashes.is_empty(),
        "fuzz {target}: {} crashes:\n{}",
        crashes.len(),
        crashes.join("\n")
    );
}

/// Run `run` on mutants of the target's seeds for `budget`; returns the crashes (the kept
/// case and its panic message). `companions`: seeds that are written unmutated beside each
/// case (the other file of a pair, a sensor-size sidecar); one of them is mutated instead of
/// the main seed in a quarter of the cases.
fn fuzz_target(
    target: &str,
    companions: &[&str],
    budget: Duration,
    keep: bool,
    run: &dyn Fn(&Path),
) -> Vec<String> {
    let all = seeds(target);
    let (side, main): (Vec<_>, Vec<_>) = all
        .into_iter()
        .partition(|(n, _)| companions.contains(&n.as_str()));
    let dir = common::tmp();
    let seed: u64 = std::env::var("HMDKIT_FUZZ_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ target.len() as u64);
    let crashes_dir = common::root().join("target/fuzz-crashes").join(target);
    let t0 = Instant::now();
    let (mut cases, mut crashes) = (0u64, Vec::new());
    quiet_panics_while_fuzzing();
    FUZZING.with(|f| f.set(true));
    while t0.elapsed() < budget || cases == 0 {
        let case_dir = dir.path().join(format!("c{}", cases % 2));
        let _ = std::fs::remove_dir_all(&case_dir);
        std::fs::create_dir_all(&case_dir).unwrap();
        let (name, original) = &main[rng.random_range(0..main.len())];
        let mutate_side = !side.is_empty() && rng.random_bool(0.25);
        let which_side = rng.random_range(0..side.len().max(1));
        let mut b = original.clone();
        for (k, (n, s)) in side.iter().enumerate() {
            let mut s = s.clone();
            if mutate_side && k == which_side {
                for _ in 0..rng.random_range(1..=3) {
                    mutate(&mut s, &mut rng);
                }
            }
            std::fs::write(case_dir.join(n), &s).unwrap();
        }
        if !mutate_side {
            for _ in 0..rng.random_range(1..=3) {
                mutate(&mut b, &mut rng);
            }
        }
        let path = case_dir.join(name);
        std::fs::write(&path, &b).unwrap();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| run(&path)));
        if r.is_err() {
            let kept = crashes_dir.join(format!("case_{cases}"));
            if keep {
                std::fs::create_dir_all(&kept).unwrap();
                for e in std::fs::read_dir(&case_dir).unwrap() {
                    let e = e.unwrap();
                    std::fs::copy(e.path(), kept.join(e.file_name())).unwrap();
                }
            }
            let msg = LAST_PANIC.with(|m| m.take());
            crashes.push(format!("{}: {msg}", kept.display()));
        }
        cases += 1;
    }
    FUZZING.with(|f| f.set(false));
    let secs = t0.elapsed().as_secs_f64();
    let profile = if cfg!(debug_assertions) {
        "dev"
    } else {
        "release"
    };
    eprintln!(
        "fuzz {target}: {cases} cases in {secs:.0} s ({profile}), {} crashes",
        crashes.len()
    );
    if let Ok(report) = std::env::var("HMDKIT_FUZZ_REPORT") {
        use std::io::Write;
        let line = serde_json::json!({
            "target": target, "cases": cases, "seconds": secs, "crashes": crashes.len(),
            "profile": profile, "overflow_checks": cfg!(debug_assertions),
        });
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(report)
            .unwrap();
        writeln!(f, "{line}").unwrap();
    }
    crashes
}

/// [`common::whole_event_commands`] with one model for every case (loading it costs more
/// than a case).
fn whole_event_commands(path: &Path) {
    static MODEL: std::sync::OnceLock<std::sync::Mutex<hmdkit::infer::tract::TractModel>> =
        std::sync::OnceLock::new();
    let model = MODEL.get_or_init(|| {
        std::sync::Mutex::new(
            hmdkit::infer::tract::TractModel::load(
                &common::root().join("fixtures/model/stateless_tiny.onnx"),
            )
            .unwrap(),
        )
    });
    // A panic in an earlier case may have poisoned the lock; the model is still whole.
    let mut m = model.lock().unwrap_or_else(|e| e.into_inner());
    common::whole_event_commands(path, &mut *m);
}

/// What the commands do with a camera: project and unproject across the image.
fn use_camera(path: &Path) {
    if let Ok((cam, _)) = hmdkit::camera::formats::read_camera(path, None) {
        let (w, h) = cam.image_size();
        for k in 0..25 {
            let px = nalgebra::Point2::new(
                (k % 5) as f64 * w as f64 / 4.0,
                (k / 5) as f64 * h as f64 / 4.0,
            );
            if let Some(ray) = cam.unproject(&px) {
                let _ = cam.project(&ray);
            }
        }
        let _ = cam.project(&nalgebra::Vector3::new(0.0, 0.0, -1.0));
        let _ = cam.project(&nalgebra::Vector3::new(1e300, -1e300, f64::MIN_POSITIVE));
    }
}

fn other(path: &Path, name: &str) -> PathBuf {
    path.with_file_name(name)
}

/// The fuzzer finds a bug planted in a reader (a panic on a number of five digits or more in
/// a CSV cell): the harness itself can fail.
#[test]
fn the_fuzzer_finds_a_planted_bug() {
    let crashes = fuzz_target(
        "joints_csv",
        &[],
        Duration::from_secs(3),
        false,
        &|p: &Path| {
            let text = std::fs::read_to_string(p).unwrap_or_default();
            for cell in text.split([',', '\n']) {
                if let Ok(v) = cell.trim().parse::<f64>() {
                    assert!(v.abs() < 10_000.0, "planted: a large number");
                }
            }
        },
    );
    assert!(!crashes.is_empty(), "the planted bug was not found");
    assert!(crashes[0].contains("planted"), "{}", crashes[0]);
}

/// What a target runs on each case.
type Runner = dyn Fn(&Path);

/// Every case the fuzzer once crashed on (`fixtures/fuzz/regressions/<target>/case_N/`, the
/// files as the case wrote them) runs cleanly now.
#[test]
fn crashes_found_by_fuzzing_stay_fixed() {
    let dir = common::root().join("fixtures/fuzz/regressions");
    let rig = |p: &Path| {
        let _ = hmdkit::camera::easymocap::read_rig(p, &other(p, "extri.yml"));
    };
    let targets: [(&str, &str, &Runner); 2] = [
        ("camera_ocam", "calib_results.txt", &use_camera),
        ("easymocap_rig", "intri.yml", &rig),
    ];
    let mut ran = 0;
    for (target, main, run) in targets {
        for case in std::fs::read_dir(dir.join(target)).unwrap() {
            let case = case.unwrap().path();
            run(&case.join(main));
            ran += 1;
        }
    }
    assert!(ran >= 3, "{ran} cases");
}

#[test]
fn fuzz_aedat4() {
    fuzz("aedat4", &[], &whole_event_commands);
}

#[test]
fn fuzz_evt3() {
    fuzz("evt3", &[], &whole_event_commands);
}

#[test]
fn fuzz_ros2_mcap() {
    fuzz("mcap", &[], &whole_event_commands);
}

#[test]
fn fuzz_events_h5() {
    fuzz("events_h5", &["event_meta.json"], &whole_event_commands);
}

#[test]
fn fuzz_camera_ocamcalib_txt() {
    fuzz("camera_ocam", &[], &use_camera);
}

#[test]
fn fuzz_camera_json() {
    fuzz("camera_json", &[], &use_camera);
}

#[test]
fn fuzz_camera_yaml() {
    fuzz("camera_yaml", &[], &use_camera);
}

#[test]
fn fuzz_easymocap_rig() {
    // The pair: intri.yml is mutated, extri.yml beside it (or the other way round).
    fuzz("easymocap_rig", &["extri.yml"], &|p: &Path| {
        if let Ok(rig) = hmdkit::camera::easymocap::read_rig(p, &other(p, "extri.yml")) {
            for c in &rig {
                let cam = hmdkit::camera::Camera::Pinhole(c.camera.clone());
                let _ = cam.project(
                    &(c.t_camera_from_world * nalgebra::Point3::new(0.1, 0.2, 3.0)).coords,
                );
                let _ = cam.unproject(&nalgebra::Point2::new(10.0, 20.0));
            }
        }
    });
}

#[test]
fn fuzz_easymocap_smpl_json() {
    fuzz("smpl_json", &[], &|p: &Path| {
        let _ = hmdkit::body::easymocap::read_smpl(p, None);
        let _ = hmdkit::body::easymocap::read_smpl(p, Some(3));
    });
}

#[test]
fn fuzz_easymocap_keypoints_json() {
    fuzz("keypoints_json", &[], &|p: &Path| {
        let _ = hmdkit::body::easymocap::read_keypoints3d(p, None);
    });
}

#[test]
fn fuzz_bvh() {
    fuzz("bvh", &[], &|p: &Path| {
        let _ = hmdkit::body::joints::read_bvh(p);
    });
}

#[test]
fn fuzz_joints_csv() {
    fuzz("joints_csv", &[], &|p: &Path| {
        let _ = hmdkit::body::joints::read_csv(p);
    });
}

#[test]
fn fuzz_npy() {
    fuzz("npy", &[], &|p: &Path| {
        let _ = hmdkit::body::joints::read_npy(p);
    });
}

#[test]
fn fuzz_npz() {
    fuzz("npz", &[], &|p: &Path| {
        if let Ok(mut z) = hmdkit::body::npz::Npz::open(p) {
            for n in z.names() {
                let _ = z.f64(&n);
                let _ = z.i64(&n);
            }
        }
        let _ = hmdkit::body::smpl::SmplModel::load(p);
    });
}

#[test]
fn fuzz_ply_obj() {
    fuzz("mesh", &[], &|p: &Path| {
        let _ = hmdkit::body::mesh_io::read_mesh_vertices(p);
    });
}

#[test]
fn fuzz_pickle() {
    fuzz("pickle", &[], &|p: &Path| {
        let _ = hmdkit::util::pickle::unpickle(&std::fs::read(p).unwrap());
        let _ = hmdkit::gt::ee3d::read_poses(p);
    });
}

#[test]
fn fuzz_trajectory_csv_json() {
    fuzz("trajectory", &[], &|p: &Path| {
        let _ = hmdkit::extrinsics::trajectory::read_trajectory(p);
    });
}

#[test]
fn fuzz_hmd_yaml() {
    fuzz("hmd_yaml", &[], &|p: &Path| {
        let _ = hmdkit::extrinsics::handeye::read_hmd(p);
    });
}
