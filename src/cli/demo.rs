use std::path::PathBuf;

use anyhow::{Result, bail};

use crate::calib::pipeline::{calibrate_folder, camera_meta};
use crate::calib::{IntrinsicsOptions, compare_models, report::write_report};
use crate::camera::Camera;
use crate::camera::formats::{read_camera, write_camera};
use crate::synth::events::SlideOptions;
use crate::synth::{BoardSetOptions, RenderOptions, write_board_set};
use crate::target::Target;

/// Run the pipeline on the bundled fixtures and compare with the truth.
#[derive(clap::Args)]
#[command(after_help = "Example:\n  hmdkit demo --out out/demo\n\n\
Renders checkerboard views through the authors' headset model (fixtures/cameras), once as plain \
frames and once reconstructed from simulated event slides, calibrates both, and prints how far \
each result is from the truth; then renders a synthetic studio (floor board, head board, RGB \
cameras), runs the hand-eye calibration and compares M_CE with the truth, then tracks the head \
board in a 4-camera capture and compares M_WE = M_CE M_WC with the truth on every frame; last, \
ground truth (joints, 2D joints, visibility, masks) of a synthetic body seen through the tracked \
trajectory, in hmdkit's format and the authors' EE3D layout; and a synthetic event stream of \
that body run through the fixture model (seeded random weights, so its errors say nothing about \
accuracy) into poses in JSON lines and MCAP, scored with eval against the ground truth; \
finally a synthetic egocentric training and held-out sequence (synth egocentric), the fixture \
model scored on the held-out one beside the training sequence's mean-pose baseline.")]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Views per set.
    #[arg(long, default_value_t = 40)]
    views: usize,
    /// Folder holding `fixtures/` and `calib_targets/` (default: the working directory, then
    /// beside the executable, then the source tree it was built from).
    #[arg(long)]
    root: Option<PathBuf>,
}

pub fn run(mut a: Args, quiet: bool) -> Result<()> {
    let root = super::fixtures_root(a.root.take())?;
    run_in(a, &root, quiet)
}

fn run_in(a: Args, root: &std::path::Path, quiet: bool) -> Result<()> {
    let cam_path = root.join("fixtures/cameras/eventego3d-intrinsics.json");
    let target = Target::load(&root.join("calib_targets/fisheye2-6x8-117mm.yaml"))?;
    let Camera::Scaramuzza(truth) = read_camera(&cam_path, None)?.0 else {
        bail!("demo camera must be Scaramuzza")
    };
    let camera = Camera::Scaramuzza(truth.clone());
    let v_fov =
        truth.off_axis_of_rho(truth.centre[1].min(truth.height as f64 - 1.0 - truth.centre[1]));
    println!(
        "demo: camera {} ({}x{}, {:.0} deg field of view across the sensor height)",
        cam_path.display(),
        truth.width,
        truth.height,
        2.0 * v_fov.to_degrees()
    );
    for (label, events) in [("plain", false), ("events", true)] {
        let dir = a.out.join(format!("boards_{label}"));
        let opts = BoardSetOptions {
            count: a.views,
            seed: 7,
            max_off_axis_deg: 78.0,
            render: RenderOptions::default(),
            from_events: events.then(SlideOptions::default),
            poses: None,
            close_ups: 0,
        };
        let t = std::time::Instant::now();
        let set = write_board_set(&camera, &target, &opts, &dir, quiet)?;
        println!(
            "[{label}] rendered {} views in {:.1} s -> {}",
            set.views.len(),
            t.elapsed().as_secs_f64(),
            dir.display()
        );
        let iopts = IntrinsicsOptions::default();
        let (det, cal) = calibrate_folder(&dir, &target, &iopts, None, quiet)?;
        let out = a.out.join(format!("camera_{label}.yaml"));
        write_camera(
            &out,
            &Camera::Scaramuzza(cal.camera.clone()),
            &camera_meta(&det, &cal, &iopts, &dir.display().to_string())?,
            None,
        )?;
        write_report(
            &a.out.join(format!("camera_{label}_report.png")),
            &cal,
            &det.views,
        )?;
        let cmp = compare_models(&truth, &cal.camera, 90.0)?;
        println!(
            "[{label}] board in {}/{} frames; mean reprojection error {:.3} px, RMS {:.3} px; detect {:.2} s, calibrate {:.2} s",
            det.views.len(),
            set.views.len(),
            cal.mean_error_px,
            cal.rms_error_px,
            det.timings.detect_s,
            det.timings.calibrate_s
        );
        println!(
            "[{label}] vs truth (rays to {:.0} deg): mean {:.3} px, max {:.3} px after best rotation; raw mean {:.3} px, max {:.3} px",
            cmp.max_off_axis_deg, cmp.mean_px, cmp.max_px, cmp.raw_mean_px, cmp.raw_max_px
        );
    }
    // Hand-eye: the headset in a synthetic studio, head board to event camera.
    let dir = a.out.join("studio");
    let studio = crate::synth::studio::Studio::reference();
    let sopts = crate::synth::studio::StudioOptions {
        event_frames: 3,
        cameras: 4,
        frames: 8,
        video: false,
        event_recording: false,
        seed: 11,
    };
    let t = std::time::Instant::now();
    let truth = studio.write_all(&camera, &dir, &sopts)?;
    println!(
        "[studio] rendered {} event frames, {} RGB images and a {}-camera x {}-frame capture in {:.1} s -> {}",
        sopts.event_frames,
        studio.t_world_from_rgb.len(),
        sopts.cameras,
        sopts.frames,
        t.elapsed().as_secs_f64(),
        dir.display()
    );
    let he_dir = dir.join("handeye");
    let he = crate::extrinsics::handeye::handeye_from_images(
        &camera,
        &crate::extrinsics::handeye::images_of(&he_dir.join("ev"))?,
        &Camera::Pinhole(studio.rgb.clone()),
        &crate::extrinsics::handeye::images_of(&he_dir.join("rgb"))?,
        &studio.floor,
        &studio.head,
    )?;
    let hmd = dir.join("hmd.yaml");
    crate::util::write_atomic(
        &hmd,
        crate::extrinsics::handeye::hmd_yaml(&he, &he_dir.display().to_string())?.as_bytes(),
    )?;
    let (mm, deg) =
        crate::geometry::pose_difference(&studio.t_event_from_head, &he.t_event_from_head);
    println!(
        "[handeye] {} event frames, {} RGB images used; T_event_from_head vs truth: {mm:.2} mm, {deg:.3} deg -> {}",
        he.event_table.iter().filter(|c| c.used).count(),
        he.rgb_table.iter().filter(|c| c.used).count(),
        hmd.display()
    );
    // Tracking: the head board in the rig, then M_WE = M_CE M_WC with the calibrated M_CE.
    let cap = dir.join("capture");
    let rig = crate::camera::easymocap::read_rig(&cap.join("intri.yml"), &cap.join("extri.yml"))?;
    let corners = crate::extrinsics::capture::detect_capture(
        &cap,
        &rig,
        &studio.head,
        &crate::extrinsics::capture::CaptureOptions { roi: true, quiet },
    )?;
    let frames = crate::extrinsics::track::track_frames(
        &rig,
        &studio.head.corners_board(),
        &corners.observations,
        &crate::extrinsics::track::TrackOptions::default(),
    );
    let rows = crate::extrinsics::trajectory::rows_of(
        &frames,
        &corners.frames,
        30.0,
        &he.t_event_from_head,
    );
    let traj = dir.join("trajectory.csv");
    crate::extrinsics::trajectory::write_trajectory(&traj, &rows)?;
    crate::export::mcap::write_trajectory(&dir.join("trajectory.mcap"), &rows)?;
    let mut errs = Vec::new();
    for (r, t) in rows.iter().zip(&truth) {
        if let (Some(e), Some(te)) = (r.t_event_from_world, t.t_event_from_world) {
            errs.push(crate::geometry::pose_difference(&te, &e));
        }
    }
    let worst = errs
        .iter()
        .fold((0.0f64, 0.0f64), |w, e| (w.0.max(e.0), w.1.max(e.1)));
    println!(
        "[track] {} of {} frames posed ({} images, detection {:.2} s); M_WE vs truth: worst {:.2} mm, {:.3} deg -> {}",
        errs.len(),
        rows.len(),
        corners.images,
        corners.detect_s,
        worst.0,
        worst.1,
        traj.display()
    );
    let seq = ground_truth_step(&camera, &a.out.join("sequence"), &truth, &rows)?;
    run_step(root, &a.out.join("sequence"), &seq)?;
    egocentric_step(root, &camera, &a.out.join("EE3D-S"), quiet)?;
    println!("demo outputs in {}", a.out.display());
    Ok(())
}

/// Ground truth of a synthetic body rigid with the headset: the body placed by the true
/// trajectory, the ground truth computed through the tracked one, in both formats.
fn ground_truth_step(
    camera: &Camera,
    dir: &std::path::Path,
    truth: &[crate::extrinsics::trajectory::TrajectoryRow],
    tracked: &[crate::extrinsics::trajectory::TrajectoryRow],
) -> Result<crate::gt::sequence::Sequence> {
    use crate::gt::sequence::{GtJob, merge, run_frames};
    let true_we: Vec<_> = truth.iter().filter_map(|r| r.t_event_from_world).collect();
    crate::synth::sequence::write_smpl_files(dir, &true_we)?;
    let model = std::sync::Arc::new(crate::body::smpl::SmplModel::load(&dir.join("model.npz"))?);
    let mut job = GtJob {
        camera: camera.clone(),
        trajectory: tracked.to_vec(),
        smpl: Some((
            model.clone(),
            crate::body::easymocap::frame_files(&dir.join("smpl"))?,
        )),
        vertices: false,
        keypoints: None,
        table: None,
        parts: Some(crate::gt::visibility::BodyParts::from_weights(&model)),
        align: crate::gt::sequence::Alignment::Offset(0),
        mocap_frames: 0,
        max_off_axis_deg: 95.0,
        masks: true,
        person: None,
    };
    job.check()?;
    let gt_dir = dir.join("gt");
    let n = tracked.len();
    let t = std::time::Instant::now();
    run_frames(
        &job,
        0..n,
        &gt_dir,
        false,
        &indicatif::ProgressBar::hidden(),
    )?;
    merge(std::slice::from_ref(&gt_dir), &gt_dir)?;
    let secs = t.elapsed().as_secs_f64();
    let seq = crate::gt::sequence::Sequence::read(&gt_dir.join("sequence.json"))?;
    let ee3d = dir.join("EE3D");
    crate::gt::ee3d::write_sequence(
        &crate::gt::ee3d::Ee3dSequence {
            seq: &seq,
            gt_dir: &gt_dir,
            trajectory: tracked,
            // The calibrated M_CE, as the tracked rows hold it: M_WE M_WC^-1.
            t_event_from_head: tracked
                .iter()
                .find_map(|r| Some(r.t_event_from_world? * r.t_head_from_world?.inverse()))
                .ok_or_else(|| anyhow::anyhow!("no tracked frame has a pose"))?,
            width: 640,
            height: 480,
            frame_start_index: 0,
            j2d: crate::gt::ee3d::J2dConvention::Authors,
            camera: Some(camera),
        },
        &ee3d.join("seq01"),
    )?;
    crate::gt::ee3d::add_to_split(&ee3d, "test", "seq01")?;
    // The truth in the camera frame does not depend on any trajectory: the body seen from
    // the headset view.
    let map = crate::body::skeleton::smpl24();
    let mut worst: f64 = 0.0;
    for (k, f) in seq.frames.iter().enumerate() {
        let (pose, _, _) = crate::synth::sequence::body_at(k);
        let posed = model.forward(&pose, &crate::synth::sequence::SHAPE)?;
        for (j, src) in map.sources.iter().enumerate() {
            if let (crate::body::skeleton::Source::Joint(s), Some(g)) = (src, f.j3d[j]) {
                let want = crate::synth::body::headset_view() * posed.joints[*s];
                worst = worst.max((want.coords - nalgebra::Vector3::from(g)).norm());
            }
        }
    }
    let valid: usize = seq
        .frames
        .iter()
        .flat_map(|f| &f.valid)
        .filter(|v| **v)
        .count();
    println!(
        "[gt] {n} frames of a procedural SMPL-layout body through the tracked M_WE in {secs:.2} s: {valid} of {} joints valid; joints vs truth worst {:.2} mm -> {} and {}",
        16 * n,
        worst * 1e3,
        gt_dir.display(),
        ee3d.display()
    );
    Ok(seq)
}

/// Events of the ground-truth body's silhouette, run through the fixture model with the
/// recurrence, written as JSON lines and MCAP, and scored against the ground truth.
fn run_step(
    root: &std::path::Path,
    dir: &std::path::Path,
    seq: &crate::gt::sequence::Sequence,
) -> Result<()> {
    let gt_dir = dir.join("gt");
    let times = seq.frame_times_us();
    let mut masks = Vec::new();
    for (f, t) in seq.frames.iter().zip(&times) {
        let img = crate::imageio::read_gray(&gt_dir.join(format!("masks/{:06}.png", f.frame)))?;
        masks.push((*t, img));
    }
    let events = crate::synth::stream::events_from_masks(&masks, 20_000.0, 5);
    let ev_path = dir.join("events.aedat4");
    crate::util::write_atomic(
        &ev_path,
        &crate::events::aedat4::write_aedat4(
            &events,
            (640, 480),
            crate::events::aedat4::Compression::Lz4,
            2048,
        )?,
    )?;
    // The EE3D copy gets events.h5 with each event's ground-truth frame.
    let h5 = crate::events::convert::convert(
        &ev_path,
        &dir.join("EE3D/seq01/events.h5"),
        (640, 480),
        Some(&times),
    )?;
    let (poses, mcap) = (dir.join("poses.jsonl"), dir.join("poses.mcap"));
    let (stats, truth, matched, r) = run_and_score(
        root,
        &ev_path,
        &poses,
        Some(&mcap),
        &gt_dir.join("sequence.json"),
    )?;
    println!(
        "[run] {} events ({} in EE3D/seq01/events.h5) -> {} poses ({:.2} ms median per step, tract); eval on {matched} of {} frames: MPJPE {:.1} mm, PA-MPJPE {:.1} mm (random weights: not an accuracy figure) -> {} and {}",
        stats.events,
        h5.written,
        stats.steps,
        crate::util::median(&stats.step_ms),
        truth.len(),
        r.all.mpjpe_mm,
        r.all.pa_mpjpe_mm,
        poses.display(),
        mcap.display()
    );
    Ok(())
}

/// Synthetic egocentric data through the headset model: a training and a held-out sequence
/// (other seed and actions), the fixture model run on the held-out one and scored beside the
/// mean-pose baseline of the training one.
fn egocentric_step(
    root: &std::path::Path,
    camera: &Camera,
    out: &std::path::Path,
    quiet: bool,
) -> Result<()> {
    use crate::synth::egocentric::{EgocentricOptions, MotionSource, actions, generate};
    use actions::{Action, Motion};
    let model = std::sync::Arc::new(crate::synth::body::procedural_body(&Default::default()));
    let betas = crate::synth::sequence::SHAPE;
    let mut made = Vec::new();
    for (name, split, seed, acts, seconds) in [
        ("train01", "train", 1, [Action::Walk, Action::Wave], 1.0),
        ("test01", "test", 2, [Action::Squat, Action::Reach], 0.6),
    ] {
        let opts = EgocentricOptions {
            seconds,
            seed,
            supersample: 1,
            split: split.into(),
            ..EgocentricOptions::default()
        };
        let motion = MotionSource::Procedural(Motion::new(&acts, seconds)?);
        made.push(generate(
            camera,
            model.clone(),
            &betas,
            &motion,
            &opts,
            out,
            name,
            quiet,
        )?);
    }
    let test = &made[1].sequence;
    let (_, truth, matched, r) = run_and_score(
        root,
        &test.join("events.h5"),
        &out.join("test01_poses.jsonl"),
        None,
        &test.join("hmdkit/gt/sequence.json"),
    )?;
    let train = super::eval::read_poses(&made[0].sequence)?.0;
    let b = crate::eval::evaluate_mean_pose(&train, &truth, &[])?;
    println!(
        "[egocentric] {} ({:.0} events per pose) and {} ({:.0}), rendered through the headset model; \
         the fixture model on {} ({matched} frames): MPJPE {:.1} mm (random weights), mean-pose \
         baseline of the training sequence: MPJPE {:.1} mm, PA-MPJPE {:.1} mm -> {}",
        made[0].sequence.display(),
        made[0].events_per_pose,
        made[1].sequence.display(),
        made[1].events_per_pose,
        test.display(),
        r.all.mpjpe_mm,
        b.all.mpjpe_mm,
        b.all.pa_mpjpe_mm,
        out.display()
    );
    Ok(())
}

/// What [`run_and_score`] gives: the run's statistics, the ground truth's frames, how many
/// of them found a pose, and the scores.
type Scored = (
    crate::infer::runner::RunStats,
    Vec<Vec<Option<[f64; 3]>>>,
    usize,
    crate::eval::Report,
);

/// The fixture model (seeded random weights) run on `events` into `poses` (and `mcap`), and
/// scored against the ground truth `sequence_json`, pairing by time.
fn run_and_score(
    root: &std::path::Path,
    events: &std::path::Path,
    poses: &std::path::Path,
    mcap: Option<&std::path::Path>,
    sequence_json: &std::path::Path,
) -> Result<Scored> {
    use crate::infer::runner::{RunOptions, run_stream};
    let mut model =
        crate::infer::tract::TractModel::load(&root.join("fixtures/model/eventego3d_random.onnx"))?;
    let mut out = crate::infer::output::PoseWriter::create(poses, mcap, None)?;
    let stats = run_stream(
        crate::events::open(events)?,
        &mut model,
        RunOptions::default(),
        &mut |w, o| out.write(w, o),
    )?;
    out.finish()?;
    let truth = super::eval::read_poses(sequence_json)?;
    let (pred, matched) = super::eval::pair(super::eval::read_poses(poses)?, &truth, 20_000)?;
    let r = crate::eval::evaluate(&pred, &truth.0, &[])?;
    Ok((stats, truth.0, matched, r))
}
