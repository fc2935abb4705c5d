use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail, ensure};

/// MPJPE and PA-MPJPE of predictions against ground truth.
#[derive(clap::Args)]
#[command(
    after_help = "Example:\n  hmdkit eval --pred poses.jsonl --gt gt/seq01/sequence.json --actions actions.csv\n\n\
--gt: hmdkit's sequence.json (`hmdkit gt run`), or an EE3D sequence folder (its \
synced_local_pose_gt.pickle, with valid_joints/) or pickle. --pred: any of these, or JSON lines with a \
\"j3d\" (16 x 3, metres) per frame, as `hmdkit run` writes. When the predictions carry times \
(\"t_us\") and the ground truth does too, each ground-truth frame is paired with the prediction \
nearest in time within --max-dt-ms (frames with none count as missing); otherwise frames pair \
by index. --actions: CSV name,start,end (frame ranges, end exclusive); \
the mean of the per-action means is printed as well (how EE3D-R/W are scored). \
--baseline-from GT...: the mean-pose baseline, scored the same way. Joints missing on \
either side are left out. MPJPE in mm without root alignment; PA-MPJPE after a per-frame \
similarity Procrustes."
)]
pub struct Args {
    /// Predictions: JSON lines from `hmdkit run` (t_us, j3d), a sequence.json, or an EE3D
    /// sequence folder or pickle.
    #[arg(long)]
    pred: PathBuf,
    /// Ground truth: hmdkit's sequence.json, or an EE3D sequence folder or pickle.
    #[arg(long)]
    gt: PathBuf,
    /// CSV name,start,end: frame ranges (end exclusive) scored as actions.
    #[arg(long)]
    actions: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
    /// Pair frames by time within this many milliseconds (when both sides carry times).
    #[arg(long, default_value_t = 20.0, value_parser = super::number_in(0.0, super::MAX_MS))]
    max_dt_ms: f64,
    /// Seconds added to the ground truth's times before pairing: the predictions' clock at
    /// the ground truth's time 0 (for example the Unix time of a recording's first frame, when
    /// `run` wrote Unix-microsecond times and sequence.json counts from 0).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    time_offset: f64,
    /// Also score the mean-pose baseline: the mean camera-frame pose of these ground truths
    /// (sequence.json files or EE3D sequence folders, typically the training set's), predicted
    /// for every frame. A network should beat it by far.
    #[arg(long, num_args = 1.., value_name = "GT")]
    baseline_from: Vec<PathBuf>,
}

type Frames = Vec<Vec<Option<[f64; 3]>>>;

/// Poses and, when every frame has one, their times (microseconds).
pub fn read_poses(path: &Path) -> Result<(Frames, Option<Vec<i64>>)> {
    let p = path.display();
    if path.is_dir()
        || path
            .extension()
            .is_some_and(|e| e == "pickle" || e == "pkl")
    {
        let frames = crate::gt::ee3d::read_poses(path)?;
        return Ok((frames, None));
    }
    let text = crate::error::read_text(path)?;
    let (frames, times): (Frames, Vec<Option<i64>>) =
        if path.extension().is_some_and(|e| e == "jsonl") {
            text.lines()
                .filter(|l| !l.trim().is_empty())
                .enumerate()
                .map(|(i, l)| {
                    let v: serde_json::Value = serde_json::from_str(l)
                        .with_context(|| format!("{p}: line {} is not JSON", i + 1))?;
                    let j = serde_json::from_value(v["j3d"].clone())
                        .with_context(|| format!("{p}: line {} has no j3d (16 x 3)", i + 1))?;
                    Ok((j, v["t_us"].as_i64()))
                })
                .collect::<Result<Vec<_>>>()?
                .into_iter()
                .unzip()
        } else {
            let s = crate::gt::sequence::Sequence::parse(&text, &p.to_string())?;
            let times = s.frame_times_us();
            s.frames
                .into_iter()
                .zip(times)
                .map(|(f, t)| (f.j3d, Some(t)))
                .unzip()
        };
    let times: Option<Vec<i64>> = times.into_iter().collect();
    for (i, f) in frames.iter().enumerate() {
        ensure!(
            f.len() == 16,
            "{p}: frame {i} has {} joints, expected 16",
            f.len()
        );
        ensure!(
            f.iter().flatten().flatten().all(|x| x.is_finite()),
            "{p}: frame {i} holds NaN or infinity (use null for a missing joint)"
        );
    }
    Ok((frames, times))
}

/// Predictions paired with the ground-truth frames: by time within `max_dt_us` when both
/// carry times (unmatched frames get no joints), else by index. Also returns how many
/// ground-truth frames found a prediction; pairing by time with none found is an error that
/// gives both time ranges.
pub fn pair(
    pred: (Frames, Option<Vec<i64>>),
    truth: &(Frames, Option<Vec<i64>>),
    max_dt_us: i64,
) -> Result<(Frames, usize)> {
    match (&pred.1, &truth.1) {
        (Some(pt), Some(tt)) => {
            let m = crate::eval::match_by_time(pt, tt, max_dt_us);
            let n = m.iter().flatten().count();
            let range = |t: &[i64]| match (t.iter().min(), t.iter().max()) {
                (Some(a), Some(b)) => {
                    format!("{:.6} s to {:.6} s", *a as f64 * 1e-6, *b as f64 * 1e-6)
                }
                _ => "no frames".into(),
            };
            ensure!(
                n > 0 || tt.is_empty(),
                "no ground-truth frame has a prediction within {} ms: the predictions span {}, \
                 the ground truth {} (after --time-offset); give --time-offset S when the two \
                 clocks differ",
                max_dt_us as f64 * 1e-3,
                range(pt),
                range(tt)
            );
            let frames = m
                .iter()
                .map(|i| i.map_or_else(|| vec![None; 16], |i| pred.0[i].clone()))
                .collect();
            Ok((frames, n))
        }
        _ => {
            let n = pred.0.len().min(truth.0.len());
            Ok((pred.0, n))
        }
    }
}

fn read_actions(path: &Path) -> Result<Vec<(String, std::ops::Range<usize>)>> {
    let p = path.display();
    let mut out = Vec::new();
    for (i, row) in crate::util::csv::read_rows(path)?.iter().enumerate() {
        let (c, line) = (&row.cells, row.line);
        if i == 0 && c.get(1).is_some_and(|x| x.parse::<usize>().is_err()) {
            continue;
        }
        if c.len() != 3 {
            bail!("{p}: line {line}: expected name,start,end");
        }
        let n = |s: &str| {
            s.parse::<usize>()
                .with_context(|| format!("{p}: line {line}: {s:?} is not a frame"))
        };
        out.push((c[0].to_string(), n(&c[1])?..n(&c[2])?));
    }
    Ok(out)
}

pub fn run(a: Args) -> Result<()> {
    ensure!(
        a.time_offset.is_finite(),
        "--time-offset must be a number of seconds"
    );
    let mut truth = read_poses(&a.gt)?;
    if let Some(t) = &mut truth.1 {
        let offset_us = (a.time_offset * 1e6).round() as i64;
        for v in t.iter_mut() {
            *v = v.saturating_add(offset_us);
        }
    }
    let pred = read_poses(&a.pred)?;
    let how = match (&pred.1, &truth.1) {
        (Some(_), Some(_)) => format!("by time, nearest within {} ms", a.max_dt_ms),
        (None, _) => format!("by index: {} has no times", a.pred.display()),
        (_, None) => format!("by index: {} has no times", a.gt.display()),
    };
    let (pred, matched) = pair(pred, &truth, (a.max_dt_ms * 1e3) as i64)?;
    let truth = truth.0;
    if !a.json {
        println!(
            "{matched} of {} ground-truth frames have a prediction (paired {how})",
            truth.len()
        );
    }
    let actions = match &a.actions {
        Some(p) => read_actions(p)?,
        None => Vec::new(),
    };
    let r = crate::eval::evaluate(&pred, &truth, &actions)?;
    let baseline = if a.baseline_from.is_empty() {
        None
    } else {
        let mut frames = Vec::new();
        for p in &a.baseline_from {
            frames.extend(read_poses(p)?.0);
        }
        let b = crate::eval::evaluate_mean_pose(&frames, &truth, &actions)
            .context("--baseline-from")?;
        Some((frames.len(), b))
    };
    if a.json {
        let mut v = serde_json::to_value(&r)?;
        if let Some((n, b)) = &baseline {
            v["mean_pose_baseline"] = serde_json::json!({"from_frames": n, "report": b});
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    println!("| set | frames | MPJPE mm | PA-MPJPE mm |\n|---|---|---|---|");
    let mm = |v: f64| {
        if v.is_finite() {
            format!("{v:.2}")
        } else {
            "-".into()
        }
    };
    let row = |n: &str, s: &crate::eval::Scores| {
        println!(
            "| {n} | {} | {} | {} |",
            s.frames,
            mm(s.mpjpe_mm),
            mm(s.pa_mpjpe_mm)
        )
    };
    row("all", &r.all);
    for (n, s) in &r.per_action {
        row(n, s);
    }
    if let Some(m) = &r.mean_of_actions {
        row("mean of actions", m);
    }
    for (n, s) in &r.per_joint {
        row(n, s);
    }
    if let Some((n, b)) = &baseline {
        println!(
            "\nmean-pose baseline (the mean of {n} ground-truth frames, predicted for every frame):"
        );
        println!("| set | frames | MPJPE mm | PA-MPJPE mm |\n|---|---|---|---|");
        row("all", &b.all);
        if let Some(m) = &b.mean_of_actions {
            row("mean of actions", m);
        }
    }
    Ok(())
}
