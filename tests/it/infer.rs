//! The model contract and the tract backend, checked against onnxruntime's outputs on the
//! committed fixture model (fixtures/model/, made by tools/export_onnx.py), and `hmdkit run`.

use crate::common::*;
use hmdkit::body::npz::Npz;
use hmdkit::infer::roofline::MultiplyAdds;
use hmdkit::infer::tract::LoadOptions;
use hmdkit::infer::tract::TractModel;
use hmdkit::infer::{Backend, Recurrence, StepInput};

pub(crate) fn fixture_model() -> std::path::PathBuf {
    root().join("fixtures/model/eventego3d_random.onnx")
}

pub(crate) fn max_diff(a: &[f32], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - y).abs())
        .fold(0.0, f64::max)
}

/// onnxruntime ran three recurrent steps on seeded LNES frames (tools/export_onnx.py
/// --reference); tract, fed the same way by hmdkit's recurrence, must agree to 1e-4.
/// Both with hmdkit's kernels in place of tract's (the default) and with tract's own.
#[test]
fn tract_agrees_with_onnxruntime_over_three_recurrent_steps() {
    let model = TractModel::load(&fixture_model()).unwrap();
    // The fixture's 46 depthwise convolutions, 9 Resize, 4 MaxPool, 3 PReLU, the stem
    // convolution and the three 1x1 convolutions to one channel (the ConfNet's last, and the
    // segmentation head's, which tract splits in two) all move, and so do the other 47 1x1
    // convolutions, as 50 nodes (tract cuts the heatmap head's into three sums over its
    // input channels, and the one before it in two), and the ConfNet's three dense 3x3
    // convolutions, each with the PReLU after it fused in. The last three need a CPU with
    // AVX2 and FMA. The six decoders' resizes are fused into the depthwise convolutions
    // that read them. With AVX2 and FMA, the stem and the lifting's first two 4x4
    // convolutions (stride 2) run on the tiles, each with the ReLU after it fused in, and the
    // stem kernel is left unused.
    let r = model.rewrites;
    let simd = |n: usize| match hmdkit_kernels::cpu::avx2_fma() {
        true => n,
        false => 0,
    };
    assert_eq!(
        (
            r.depthwise,
            r.resize,
            r.maxpool,
            r.prelu,
            r.stem,
            r.to_one_channel,
            r.pointwise,
            r.conv3x3,
            r.prelu_in_conv3x3,
            r.resize_in_depthwise,
            r.stride2,
            r.relu_in_stride2
        ),
        (
            46,
            9,
            4,
            3,
            1 - simd(1),
            3,
            simd(50),
            simd(3),
            simd(3),
            6,
            simd(3),
            simd(3)
        ),
        "{r:?}"
    );
    let with = agreement_with_onnxruntime(model);
    let without = agreement_with_onnxruntime(
        TractModel::load_with(
            &fixture_model(),
            LoadOptions {
                rewrite: false,
                ..LoadOptions::default()
            },
        )
        .unwrap(),
    );
    println!(
        "tract vs onnxruntime, 3 recurrent steps: max |diff| {with:.2e} with hmdkit's kernels, {without:.2e} with tract's"
    );
}

/// hmdkit's count of the fixture's multiply-adds per step equals the independent count of
/// tools/count_multiply_adds.py (shapes from onnxruntime): 294,688,768.
#[test]
fn multiply_adds_of_the_fixture_match_an_independent_count() {
    let model = TractModel::load(&fixture_model()).unwrap();
    let counted = model
        .multiply_adds
        .as_ref()
        .expect("the fixture's multiply-adds count");
    let kind = |k: usize| counted.by_kind.get(MultiplyAdds::KINDS[k]).copied();
    assert_eq!(kind(0), Some(175_562_752), "{counted:?}");
    assert_eq!(kind(1), Some(93_634_560), "{counted:?}");
    assert_eq!(kind(2), Some(25_491_456), "{counted:?}");
    assert_eq!(kind(3), None, "{counted:?}");
    assert_eq!(counted.total(), 294_688_768);
}

pub(crate) fn agreement_with_onnxruntime(mut model: TractModel) -> f64 {
    assert!(model.contract().is_recurrent());
    let diffs = diffs_to_reference(
        &mut model,
        &root().join("fixtures/model/eventego3d_random_reference.npz"),
        3,
        &["j3d", "heatmaps", "seg", "buffer_out"],
    );
    let mut worst = 0.0f64;
    for (k, name, d) in diffs {
        assert!(
            d <= 1e-4,
            "step {k} {name}: max |tract - onnxruntime| = {d}"
        );
        worst = worst.max(d);
    }
    worst
}

/// Run `steps` recurrent steps of `model` on the inputs of a reference file written by
/// `tools/export_onnx.py --reference`: `(step, output, max |model - reference|)` for each
/// named output (`j3d`, `heatmaps`, `seg` or `buffer_out`) of each step.
pub(crate) fn diffs_to_reference(
    model: &mut dyn Backend,
    npz: &std::path::Path,
    steps: usize,
    names: &[&'static str],
) -> Vec<(usize, &'static str, f64)> {
    let mut reference = Npz::open(npz).unwrap();
    let mut rec = Recurrence::new(i64::MAX);
    let mut diffs = Vec::new();
    for k in 0..steps {
        let lnes: Vec<f32> = reference
            .f64(&format!("lnes_{k}"))
            .unwrap()
            .data
            .iter()
            .map(|v| *v as f32)
            .collect();
        let t = 1000 * k as i64;
        let out = rec.step(model, &lnes, t, t + 10).unwrap();
        // The recurrence returns camera-frame joints; the reference holds the network's own
        // output, in the frame the fixture declares (the rotation is its own inverse).
        assert_eq!(
            rec.frame(model),
            hmdkit::infer::J3dFrame::Eventego3dTraining
        );
        let mut raw_j3d = out.j3d.clone();
        rec.frame(model).to_camera(&mut raw_j3d);
        for &name in names {
            let got = match name {
                "j3d" => &raw_j3d,
                "heatmaps" => out.heatmaps.as_ref().unwrap(),
                "seg" => out.seg.as_ref().unwrap(),
                "buffer_out" => &out.state.as_ref().unwrap().0,
                other => panic!("no output {other}"),
            };
            let want = reference.f64(&format!("{name}_{k}")).unwrap();
            diffs.push((k, name, max_diff(got, &want.data)));
        }
    }
    diffs
}

/// Split in two for two threads, the model gives the outputs it gives whole, through both
/// `step` and the pipelined `submit`/`receive`, over recurrent steps and a reset.
#[test]
fn the_split_model_matches_the_whole_model() {
    let mut whole = TractModel::load(&fixture_model()).unwrap();
    let mut split = TractModel::load_with(&fixture_model(), LoadOptions::for_threads(2)).unwrap();
    let mut piped_model =
        TractModel::load_with(&fixture_model(), LoadOptions::for_threads(2)).unwrap();
    assert!(split.is_split() && !whole.is_split());
    let frames: Vec<Vec<f32>> = (0..5).map(|k| sparse_lnes(0x9e37_79b9 + k)).collect();
    let times = [
        (0, 30_000),
        (33_000, 60_000),
        (66_000, 90_000),
        (500_000, 530_000),
        (533_000, 560_000),
    ];
    let (mut rw, mut rs, mut rp) = (
        Recurrence::new(100_000),
        Recurrence::new(100_000),
        Recurrence::new(100_000),
    );
    let mut piped = Vec::new();
    let mut worst = 0.0f64;
    for (f, &(a, b)) in frames.iter().zip(&times) {
        let w = rw.step(&mut whole, f, a, b).unwrap();
        let s = rs.step(&mut split, f, a, b).unwrap();
        assert!(
            rp.submit(&mut piped_model, f, a, b).unwrap().is_none(),
            "the split model pipelines"
        );
        if rp.pending() > 1 {
            piped.push(rp.receive(&mut piped_model).unwrap());
        }
        for (x, y) in [
            (&w.j3d, &s.j3d),
            (w.heatmaps.as_ref().unwrap(), s.heatmaps.as_ref().unwrap()),
            (&w.state.as_ref().unwrap().0, &s.state.as_ref().unwrap().0),
            (&w.state.as_ref().unwrap().1, &s.state.as_ref().unwrap().1),
        ] {
            worst = worst.max(
                x.iter()
                    .zip(y)
                    .map(|(a, b)| (a - b).abs() as f64)
                    .fold(0.0, f64::max),
            );
        }
    }
    while rp.pending() > 0 {
        piped.push(rp.receive(&mut piped_model).unwrap());
    }
    assert_eq!((rw.resets, rs.resets, rp.resets), (1, 1, 1));
    assert_eq!(piped.len(), 5);
    // The pipelined outputs, in order, are the outputs of the whole model's steps.
    let mut rw = Recurrence::new(100_000);
    let mut whole = TractModel::load(&fixture_model()).unwrap();
    for ((f, &(a, b)), p) in frames.iter().zip(&times).zip(&piped) {
        let w = rw.step(&mut whole, f, a, b).unwrap();
        worst = worst.max(
            w.j3d
                .iter()
                .zip(&p.j3d)
                .map(|(a, b)| (a - b).abs() as f64)
                .fold(0.0, f64::max),
        );
        assert!(w.seg == p.seg && w.heatmaps == p.heatmaps && w.state == p.state);
    }
    // Both halves run the same nodes as the whole model: bit-identical.
    assert!(worst == 0.0, "split vs whole: max |diff| {worst}");
    println!("split vs whole over 5 steps and a reset: max |diff| {worst:.2e}");
    // Whole on 2 threads (hmdkit's kernels split their planes over rayon): the same outputs.
    let mut two = TractModel::load_with(
        &fixture_model(),
        LoadOptions {
            pipeline: false,
            threads: 2,
            ..LoadOptions::default()
        },
    )
    .unwrap();
    assert!(!two.is_split());
    let (mut r1, mut r2) = (Recurrence::new(100_000), Recurrence::new(100_000));
    let mut whole = TractModel::load(&fixture_model()).unwrap();
    for (f, &(a, b)) in frames.iter().zip(&times).take(2) {
        let x = r1.step(&mut whole, f, a, b).unwrap();
        let y = r2.step(&mut two, f, a, b).unwrap();
        assert!(
            x.j3d == y.j3d && x.state == y.state,
            "2 threads changed the outputs"
        );
    }
    // A stateless model does not split and runs whole.
    let tiny = TractModel::load_with(
        &root().join("fixtures/model/stateless_tiny.onnx"),
        LoadOptions::for_threads(2),
    )
    .unwrap();
    assert!(!tiny.is_split());
}

/// Seeded sparse LNES frame: about 5 % of the cells set.
pub(crate) fn sparse_lnes(seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..2 * 192 * 256)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            if s.is_multiple_of(20) {
                (s >> 40) as f32 / (1u64 << 24) as f32
            } else {
                0.0
            }
        })
        .collect()
}

/// The state starts at buffer zeros / key ones, and starts again after a gap: the step after a
/// reset equals a first step.
#[test]
fn recurrence_resets_after_a_gap() {
    let mut model = TractModel::load(&fixture_model()).unwrap();
    let mut lnes = vec![0.0f32; 2 * 192 * 256];
    for (i, v) in lnes.iter_mut().enumerate() {
        if i % 37 == 0 {
            *v = (i % 101) as f32 / 101.0;
        }
    }
    let mut rec = Recurrence::new(100_000);
    let first = rec.step(&mut model, &lnes, 0, 30_000).unwrap();
    let second = rec.step(&mut model, &lnes, 33_000, 60_000).unwrap();
    assert_ne!(first.j3d, second.j3d, "the state must carry over");
    let after_gap = rec.step(&mut model, &lnes, 500_000, 530_000).unwrap();
    assert_eq!(rec.resets, 1);
    assert_eq!(first.j3d, after_gap.j3d);
    // An all-zero (constant) frame does not give NaN: the export guards the min-max.
    let mut fresh = Recurrence::new(100_000);
    let zeros = vec![0.0f32; lnes.len()];
    let out = fresh.step(&mut model, &zeros, 0, 1).unwrap();
    assert!(out.j3d.iter().all(|v| v.is_finite()));
    // A raw step with the wrong state length is refused, not a panic.
    assert!(
        model
            .step(StepInput {
                lnes: &lnes,
                state: Some((&lnes[..10], &lnes[..10])),
            })
            .is_err()
    );
}

#[test]
fn models_that_break_the_contract_are_refused_with_expected_and_found() {
    let dir = tmp();
    let bad = dir.path().join("not-onnx.onnx");
    std::fs::write(&bad, b"not a model").unwrap();
    let e = format!("{:#}", TractModel::load(&bad).err().unwrap());
    assert!(e.contains("not-onnx.onnx"), "{e}");
    let wrong = root().join("fixtures/model/wrong_signature.onnx");
    let e = format!("{:#}", TractModel::load(&wrong).err().unwrap());
    assert!(e.contains("wrong_signature.onnx"), "{e}");
    assert!(e.contains("expected inputs:  lnes [1,2,192,256]"), "{e}");
    assert!(e.contains("found inputs:     input [1,2,256,256]"), "{e}");
}

#[test]
fn stateless_models_run_without_state() {
    let mut model = TractModel::load(&root().join("fixtures/model/stateless_tiny.onnx")).unwrap();
    assert!(!model.contract().is_recurrent());
    let mut lnes = vec![0.0f32; 2 * 192 * 256];
    lnes[5] = 1.0;
    let mut rec = Recurrence::new(100_000);
    let a = rec.step(&mut model, &lnes, 0, 1).unwrap();
    let b = rec.step(&mut model, &lnes, 2, 3).unwrap();
    assert_eq!(a.j3d, b.j3d, "a stateless model has no memory");
    // tiny model: j3d[i] = mean over channel (i % 2) of lnes times (i + 1).
    let mean0 = 1.0 / (192.0 * 256.0);
    assert!((a.j3d[0] - mean0).abs() < 1e-9);
    assert!((a.j3d[2] - 3.0 * mean0).abs() < 1e-9);
    assert_eq!(a.j3d[1], 0.0);
}

/// A recording of a bar sweeping across the sensor: `windows` windows of 33 ms, with a pause
/// of `gap_ms` after the first half.
pub(crate) fn sweep_recording(
    dir: &std::path::Path,
    windows: i64,
    gap_ms: i64,
) -> std::path::PathBuf {
    sweep_recording_from(dir, windows, gap_ms, 0, "sweep.aedat4")
}

pub(crate) fn sweep_recording_from(
    dir: &std::path::Path,
    windows: i64,
    gap_ms: i64,
    start_us: i64,
    name: &str,
) -> std::path::PathBuf {
    use hmdkit::events::Event;
    let mut ev = Vec::new();
    for k in 0..windows {
        let t0 = start_us + k * 33_000 + if k >= windows / 2 { gap_ms * 1000 } else { 0 };
        for i in 0..600i64 {
            ev.push(Event {
                t_us: t0 + i * 50,
                x: ((k * 20 + i % 20) % 640) as i16,
                y: (i % 480) as i16,
                on: i % 2 == 0,
            });
        }
    }
    let bytes = hmdkit::events::aedat4::write_aedat4(
        &ev,
        (640, 480),
        hmdkit::events::aedat4::Compression::Lz4,
        500,
    )
    .unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// `hmdkit run --model MODEL --events EVENTS --out OUT` followed by `extra`.
pub(crate) fn run_args<'a>(
    model: &'a str,
    events: &'a str,
    out: &'a str,
    extra: &[&'a str],
) -> Vec<&'a str> {
    let mut a = vec!["run", "--model", model, "--events", events, "--out", out];
    a.extend_from_slice(extra);
    a
}

#[test]
fn run_writes_a_pose_per_window_in_every_format() {
    let dir = tmp();
    let rec = sweep_recording(dir.path(), 6, 495);
    let model = fixture_model();
    let cam = root().join("fixtures/cameras/eventego3d-intrinsics.json");
    let (_, stderr) = hmdkit_ok_both(
        dir.path(),
        &run_args(
            model.to_str().unwrap(),
            rec.to_str().unwrap(),
            "poses.jsonl",
            &[
                "--mcap",
                "poses.mcap",
                "--calib",
                cam.to_str().unwrap(),
                "--overlay",
                "overlay",
            ],
        ),
    );
    // One overlay PNG per pose, at the sensor size.
    let mut pngs: Vec<_> = std::fs::read_dir(dir.path().join("overlay"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    pngs.sort();
    assert_eq!(pngs.len(), 6);
    let img = hmdkit::imageio::read_gray(&pngs[0]).unwrap();
    assert_eq!((img.width, img.height), (640, 480));
    let text = std::fs::read_to_string(dir.path().join("poses.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // 6 windows with events; the 495 ms pause gives 15 empty windows and one state reset.
    assert_eq!(lines.len(), 6, "{stderr}");
    assert!(stderr.contains("1 state resets"), "{stderr}");
    assert!(stderr.contains("15 empty"), "{stderr}");
    for l in &lines {
        assert_eq!(l["j3d"].as_array().unwrap().len(), 16);
        assert_eq!(l["j2d"].as_array().unwrap().len(), 16);
        assert_eq!(l["events"], 600);
    }
    assert!(lines[0]["t_us"].as_i64().unwrap() == 33_000);
    // The joints are the model's: the first window equals a direct step of the model.
    let mut model_direct = TractModel::load(&model).unwrap();
    let mut ev = Vec::new();
    let mut r = hmdkit::events::aedat4::Aedat4Reader::open(&rec).unwrap();
    while r.next_packet(&mut ev).unwrap() {}
    let spec = hmdkit::events::lnes::LnesSpec::eventego3d();
    let mut lnes = vec![0.0; spec.len()];
    hmdkit::events::lnes::lnes_frame(&ev[..600], &spec, &mut lnes);
    let want = Recurrence::new(100_000)
        .step(&mut model_direct, &lnes, 0, 0)
        .unwrap();
    let got: Vec<f64> = lines[0]["j3d"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|j| j.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()))
        .collect();
    for (g, w) in got.iter().zip(&want.j3d) {
        assert!((g - *w as f64).abs() < 1e-6);
    }
    // MCAP: 3 topics, one message each per pose.
    let mcap = std::fs::read(dir.path().join("poses.mcap")).unwrap();
    let mut topics = std::collections::BTreeMap::new();
    for m in mcap::MessageStream::new(&mcap).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/pose/skeleton" {
            // The pose as protobuf: the JSON line's first joint.
            use foxglove::Decode as _;
            let scene = foxglove::messages::SceneUpdate::decode(&m.data[..]).unwrap();
            assert_eq!(scene.entities[0].spheres.len(), 16);
        }
        if m.channel.topic == "/pose/lnes" {
            use foxglove::Decode as _;
            let img = foxglove::messages::RawImage::decode(&m.data[..]).unwrap();
            assert_eq!(
                (img.width, img.height, img.data.len()),
                (256, 192, 256 * 192 * 3)
            );
        }
        *topics.entry(m.channel.topic.clone()).or_insert(0) += 1;
    }
    assert_eq!(topics.get("/pose/skeleton"), Some(&6));
    assert_eq!(topics.get("/pose/lnes"), Some(&6));
    assert_eq!(topics.get("/tf"), Some(&6));
    // CSV, and a time stride: a window ending every 11 ms.
    hmdkit_ok_in(
        dir.path(),
        &run_args(
            model.to_str().unwrap(),
            rec.to_str().unwrap(),
            "poses.csv",
            &["--stride-ms", "11"],
        ),
    );
    let csv = std::fs::read_to_string(dir.path().join("poses.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert!(
        rows[0].starts_with("t_us,events,head_x,head_y,head_z,neck_x"),
        "{}",
        rows[0]
    );
    assert_eq!(rows[1].split(',').count(), 2 + 48);
    assert!(rows.len() > 6 * 3, "{} rows", rows.len());
    // Poses score against a sequence through eval (here: the poses against themselves).
    let out = hmdkit_ok_in(
        dir.path(),
        &["eval", "--pred", "poses.jsonl", "--gt", "poses.jsonl"],
    );
    assert!(out.contains("| all | 6 | 0.00 | 0.00 |"), "{out}");
}

#[test]
fn realtime_replay_drops_windows_when_behind() {
    let dir = tmp();
    // 2 s of 1 ms windows: the model (tens of ms per step) cannot keep up in real time.
    let rec = sweep_recording(dir.path(), 60, 0);
    let (_, stderr) = hmdkit_ok_both(
        dir.path(),
        &run_args(
            fixture_model().to_str().unwrap(),
            rec.to_str().unwrap(),
            "poses.jsonl",
            &["--window-ms", "1", "--realtime"],
        ),
    );
    let dropped: u64 = stderr
        .split("windows: ")
        .nth(1)
        .and_then(|s| s.split(' ').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{stderr}"));
    let written = std::fs::read_to_string(dir.path().join("poses.jsonl"))
        .unwrap()
        .lines()
        .count();
    assert!(dropped > 0, "{stderr}");
    // Every window with events is either written or dropped.
    let windows_with_events = 60 * 30; // 30 ms of events per 33 ms, 1 ms windows
    assert_eq!(written as u64 + dropped, windows_with_events, "{stderr}");
    assert!(stderr.contains("latency"), "{stderr}");
}

#[test]
fn run_refuses_bad_input_cleanly() {
    let dir = tmp();
    let rec = sweep_recording(dir.path(), 2, 0);
    let model = fixture_model();
    let wrong = root().join("fixtures/model/wrong_signature.onnx");
    let e = hmdkit_fails_in(
        dir.path(),
        &run_args(
            wrong.to_str().unwrap(),
            rec.to_str().unwrap(),
            "p.jsonl",
            &[],
        ),
    );
    assert!(e.contains("found inputs:     input [1,2,256,256]"), "{e}");
    // An empty recording: nothing is written.
    let empty = dir.path().join("empty.aedat4");
    std::fs::write(
        &empty,
        hmdkit::events::aedat4::write_aedat4(
            &[],
            (640, 480),
            hmdkit::events::aedat4::Compression::None,
            10,
        )
        .unwrap(),
    )
    .unwrap();
    let e = hmdkit_fails_in(
        dir.path(),
        &run_args(
            model.to_str().unwrap(),
            empty.to_str().unwrap(),
            "p.jsonl",
            &[],
        ),
    );
    assert!(e.contains("no window held events"), "{e}");
    assert!(!dir.path().join("p.jsonl").exists());
    let e = hmdkit_fails_in(
        dir.path(),
        &run_args(
            model.to_str().unwrap(),
            rec.to_str().unwrap(),
            "p.jsonl",
            &["--overlay", "ov"],
        ),
    );
    assert!(e.contains("--calib"), "{e}");
    let e = hmdkit_fails_in(
        dir.path(),
        &run_args(model.to_str().unwrap(), rec.to_str().unwrap(), "p.txt", &[]),
    );
    assert!(e.contains(".jsonl or .csv"), "{e}");
    let e = hmdkit_fails_in(
        dir.path(),
        &run_args(model.to_str().unwrap(), "missing.aedat4", "p.jsonl", &[]),
    );
    assert!(e.contains("missing.aedat4"), "{e}");
    assert!(!dir.path().join("p.jsonl").exists());
    // A PyTorch checkpoint (a zip archive) is not ONNX: say so and point to the export, with
    // no stack trace even where RUST_BACKTRACE is set.
    let pth = dir.path().join("EgoHPE_best.pth");
    std::fs::write(&pth, b"PK\x03\x04\x00\x00archive/data.pkl").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_hmdkit"))
        .args(run_args(
            pth.to_str().unwrap(),
            rec.to_str().unwrap(),
            "p.jsonl",
            &[],
        ))
        .env("RUST_BACKTRACE", "1")
        .current_dir(dir.path())
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{e}");
    assert!(
        e.contains("not an ONNX model") && e.contains("tools/export_onnx.py"),
        "{e}"
    );
    assert!(
        !e.contains("Stack backtrace") && !e.contains("backtrace"),
        "{e}"
    );
    assert_eq!(e.lines().count(), 1, "{e}");
    // A 640x480 calibration for a 320x240 recording: refused, nothing written.
    let small = dir.path().join("small.aedat4");
    let ev: Vec<hmdkit::events::Event> = (0..100)
        .map(|i| hmdkit::events::Event {
            t_us: i * 100,
            x: (i % 320) as i16,
            y: 5,
            on: true,
        })
        .collect();
    write_events(&small, &ev, (320, 240));
    let cam = root().join("fixtures/cameras/eventego3d-intrinsics.json");
    let e = hmdkit_fails_in(
        dir.path(),
        &run_args(
            model.to_str().unwrap(),
            small.to_str().unwrap(),
            "p.jsonl",
            &["--calib", cam.to_str().unwrap()],
        ),
    );
    assert!(
        e.contains("the camera is 640x480 but the events come from a 320x240 sensor"),
        "{e}"
    );
    assert!(!dir.path().join("p.jsonl").exists());
}

/// tools/export_onnx.py (needs torch, onnx and onnxruntime; SKIPPED without them): the key
/// list and parameter count of the authors' checkpoints, strict checkpoint loading, and tract
/// against onnxruntime on a fresh export with other weights.
#[test]
fn export_script_reproduces_the_checkpoint_layout_and_agrees_with_tract() {
    let Some(py) = python_with(&["torch", "onnx", "onnxruntime"]) else {
        return;
    };
    let dir = tmp();
    let script = root().join("tools/export_onnx.py");
    let keys = root().join("fixtures/model/eventego3d-checkpoint-keys.tsv");
    let run = |args: &[&str]| {
        std::process::Command::new(&py)
            .arg(&script)
            .args(args)
            .current_dir(dir.path())
            .output()
            .unwrap()
    };
    let out = run(&["--check-keys", keys.to_str().unwrap()]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("143 keys (expected 143), 1245779 trainable parameters"),
        "{text}"
    );
    // A checkpoint wrapped under best_state_dict loads; one with a key missing does not.
    let mk = format!(
        "import sys, torch; sys.path.insert(0, {:?}); import export_onnx as e\n\
         m = e.seeded_model(7); torch.save({{'best_state_dict': m.state_dict()}}, 'good.pth')\n\
         s = m.state_dict(); s.pop('EROS.confidence_network.network.6.weight'); torch.save(s, 'bad.pth')",
        root().join("tools").to_str().unwrap()
    );
    let o = std::process::Command::new(&py)
        .args(["-c", &mk])
        .current_dir(dir.path())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = run(&["bad.onnx", "--checkpoint", "bad.pth"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("EROS.confidence_network.network.6.weight"),
        "{err}"
    );
    assert!(!dir.path().join("bad.onnx").exists());
    let out = run(&[
        "good.onnx",
        "--checkpoint",
        "good.pth",
        "--reference",
        "ref.npz",
        "--steps",
        "2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut model = TractModel::load(&dir.path().join("good.onnx")).unwrap();
    // The export declares the authors' training frame, which `run` turns into the camera frame.
    assert!(model.contract().j3d_frame_declared);
    let npz = dir.path().join("ref.npz");
    for (k, name, d) in diffs_to_reference(&mut model, &npz, 2, &["heatmaps", "j3d"]) {
        assert!(d <= 1e-4, "step {k} {name}: {d}");
    }
}

/// The optional onnxruntime backend (built with `--features ort`; needs ORT_DYLIB_PATH) agrees
/// with onnxruntime's reference outputs, as tract does.
#[cfg(feature = "ort")]
#[test]
fn ort_backend_agrees_with_the_reference() {
    if std::env::var_os("ORT_DYLIB_PATH").is_none() {
        eprintln!(
            "\n*** SKIPPED: ORT_DYLIB_PATH is not set; the ort backend test needs libonnxruntime ***\n"
        );
        return;
    }
    let mut model = hmdkit::infer::ort::OrtModel::load(&fixture_model(), 1).unwrap();
    let npz = root().join("fixtures/model/eventego3d_random_reference.npz");
    for (k, name, d) in diffs_to_reference(&mut model, &npz, 3, &["heatmaps", "j3d"]) {
        assert!(d <= 1e-5, "step {k} {name}: {d}");
    }
    let e = format!(
        "{:#}",
        hmdkit::infer::ort::OrtModel::load(&root().join("fixtures/model/wrong_signature.onnx"), 1)
            .err()
            .unwrap()
    );
    assert!(e.contains("found inputs:     input [1,2,256,256]"), "{e}");
}

/// A model's `hmdkit.j3d_frame` metadata decides how `run` reads its joints: the same tiny
/// network declared `camera` and undeclared (taken as the authors' training frame, with a
/// note) gives poses that differ by the 180 deg rotation about x; `--j3d-frame camera`
/// overrides the default.
#[test]
fn run_converts_the_training_frame_named_by_the_model() {
    let dir = tmp();
    let rec = sweep_recording(dir.path(), 3, 0);
    let poses = |model: &str, out: &str, extra: &[&str]| -> (Vec<Vec<f64>>, String) {
        let m = root().join("fixtures/model").join(model);
        let (_, stderr) = hmdkit_ok_both(
            dir.path(),
            &run_args(m.to_str().unwrap(), rec.to_str().unwrap(), out, extra),
        );
        let text = std::fs::read_to_string(dir.path().join(out)).unwrap();
        let lines = text
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).unwrap();
                v["j3d"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .flat_map(|j| j.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()))
                    .collect()
            })
            .collect();
        (lines, stderr)
    };
    let (camera, note) = poses("stateless_tiny.onnx", "a.jsonl", &[]);
    assert!(!note.contains("declares no"), "{note}");
    let (training, note) = poses("stateless_tiny_undeclared.onnx", "b.jsonl", &[]);
    assert!(note.contains("declares no hmdkit.j3d_frame"), "{note}");
    let (overridden, _) = poses(
        "stateless_tiny_undeclared.onnx",
        "c.jsonl",
        &["--j3d-frame", "camera"],
    );
    assert_eq!(camera.len(), 3);
    assert_eq!(overridden, camera);
    for (c, t) in camera.iter().zip(&training) {
        for (i, (a, b)) in c.iter().zip(t).enumerate() {
            let sign = if i % 3 == 0 { 1.0 } else { -1.0 };
            assert!(
                *a != 0.0 && (a - sign * b).abs() < 1e-9,
                "value {i}: {a} vs {b}"
            );
        }
    }
}
