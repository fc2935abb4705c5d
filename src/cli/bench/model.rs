//! `bench run`: the model per step, latency, the roofline and the operator profile.

use super::*;

/// `run --realtime` on a synthetic recording of `seconds`, in both loop modes, with windows of
/// 33 ms cut every 33 ms and every 7 ms (140 poses/s), then the same events live from a
/// loopback DV network stream (1 ms packets sent at their time, as `run --events tcp://..`
/// reads them, in the mode and model `run` picks): latency from a window's completion to
/// its pose written, as a distribution, beside the model's time per step.
pub(super) fn bench_latency(model: &std::path::Path, threads: usize, seconds: f64) -> Result<()> {
    use crate::events::lnes::Stride;
    use crate::infer::runner::{Mode, RunOptions, run_stream};
    let dir = tempfile::tempdir()?;
    let rec = dir.path().join("realtime.aedat4");
    let (windows, seed) = ((seconds * 1e6 / 33_000.0).ceil() as i64, 0x9e37_79b9u64);
    synthetic_recording(&rec, windows, &mut seed.clone())?;
    say!(
        "\nreal-time replay, then live loopback TCP, of {seconds} s (20 000 events per 33 ms), tract with {threads} threads:\n\
         | mode | model | stride | poses/s | dropped | step ms p50 | latency ms p50 | p90 | p99 | max | p50 / step |\n\
         |---|---|---|---|---|---|---|---|---|---|---|"
    );
    for (stride, what) in [(Stride::Window, "33 ms"), (Stride::Time(7_000), "7 ms")] {
        for (mode, pipelined, live) in [
            (Mode::Latency, false, false),
            (Mode::Latency, true, false),
            (Mode::Throughput, true, false),
            (Mode::Latency, false, true),
        ] {
            let opts = RunOptions {
                stride,
                realtime: !live,
                live,
                mode: Some(mode),
                ..RunOptions::default()
            };
            // Live rows run what `run` would load; replay rows the model named.
            let pipelined = if live { opts.pipelined() } else { pipelined };
            let mut m = crate::infer::load_backend("tract", model, threads, pipelined)?;
            let (source, sender) = if live {
                let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
                let addr = format!("tcp://{}", listener.local_addr()?);
                // The replayed recording's events: the same seed.
                let events = synthetic_events(windows, &mut seed.clone());
                let sender = std::thread::spawn(move || -> Result<()> {
                    let (stream, _) = listener.accept()?;
                    stream.set_nodelay(true)?;
                    crate::events::live::serve_dv_stream(stream, &events, (640, 480), 1000)
                });
                (crate::events::open_source(&addr, None)?.0, Some(sender))
            } else {
                (crate::events::open(&rec)?, None)
            };
            let st = run_stream(source, m.as_mut(), opts, &mut |_, _| Ok(()))?;
            if let Some(sender) = sender {
                sender
                    .join()
                    .map_err(|_| anyhow::anyhow!("the loopback sender panicked"))??;
            }
            let step = median(&st.step_ms);
            let l = |q: f64| crate::util::quantile(&st.latency_ms, q);
            say!(
                "| {}{mode:?} | {} | {what} | {:.1} | {} | {step:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
                if live { "live TCP, " } else { "" },
                if pipelined { "two halves" } else { "whole" },
                st.steps as f64 / st.wall_s,
                st.dropped,
                l(0.5),
                l(0.9),
                l(0.99),
                st.latency_ms.iter().copied().fold(0.0, f64::max),
                l(0.5) / step
            );
        }
    }
    Ok(())
}

pub(super) fn bench_run(
    steps: usize,
    threads: usize,
    model: &std::path::Path,
    root: &std::path::Path,
    profile: bool,
) -> Result<()> {
    use crate::infer::Recurrence;
    use crate::infer::tract::TractModel;
    if steps < 3 || threads == 0 {
        bail!("--steps must be at least 3 and --threads at least 1");
    }
    let spec = crate::events::lnes::LnesSpec::eventego3d();
    // Seeded sparse frames: about 5 % of the cells set, as in a busy 33 ms window.
    let mut s = 0x2545_f491u64;
    let frames: Vec<Vec<f32>> = (0..8)
        .map(|_| {
            (0..spec.len())
                .map(|_| {
                    let r = xorshift(&mut s);
                    if r.is_multiple_of(20) {
                        (r >> 32) as f32 / u32::MAX as f32
                    } else {
                        0.0
                    }
                })
                .collect()
        })
        .collect();
    let mut tract = TractModel::load(model)?;
    if profile {
        return print_profile(&mut tract, &frames[0], steps);
    }
    // Median milliseconds between consecutive poses, after 3 warm-up steps: a step's time
    // for a backend that runs whole, the pipeline's period for one that overlaps steps.
    let time_steps = |m: &mut dyn crate::infer::Backend| -> Result<f64> {
        let mut rec = Recurrence::new(i64::MAX);
        let (mut ms, mut done, mut last) = (Vec::new(), 0usize, std::time::Instant::now());
        let mut pose = |done: &mut usize, last: &mut std::time::Instant| {
            if *done >= 3 {
                ms.push(last.elapsed().as_secs_f64() * 1e3);
            }
            *done += 1;
            *last = std::time::Instant::now();
        };
        for k in 0..steps + 3 {
            if rec.submit(m, &frames[k % frames.len()], 0, 0)?.is_some() {
                pose(&mut done, &mut last);
            }
            if rec.pending() > 1 {
                rec.receive(m)?;
                pose(&mut done, &mut last);
            }
        }
        while rec.pending() > 0 {
            rec.receive(m)?;
            pose(&mut done, &mut last);
        }
        Ok(median(&ms))
    };
    let load = |rewrite: bool, pipeline: bool, threads: usize| {
        TractModel::load_with(
            model,
            crate::infer::tract::LoadOptions {
                rewrite,
                pipeline,
                threads,
            },
        )
    };
    let plain = time_steps(&mut load(false, false, 1)?)?;
    let one = time_steps(&mut tract)?;
    let many = time_steps(&mut load(true, false, threads)?)?;
    let mut split = load(true, true, threads)?;
    let piped = split
        .is_split()
        .then(|| time_steps(&mut split))
        .transpose()?;
    // The pipeline's ceiling with these kernels: two whole one-thread models, each stepping
    // its own recurrence on its own core at once, so that both cores do a step's full work
    // with no waiting between halves (but sharing the caches, memory and clock).
    let mut pair = [load(true, false, 1)?, load(true, false, 1)?];
    let side_by_side = std::thread::scope(|s| -> Result<f64> {
        let time_steps = &time_steps;
        let runs: Vec<_> = pair
            .iter_mut()
            .map(|m| s.spawn(move || time_steps(m)))
            .collect();
        let ms = runs
            .into_iter()
            .map(|r| {
                r.join()
                    .map_err(|_| anyhow::anyhow!("a benchmark thread panicked"))?
            })
            .collect::<Result<Vec<f64>>>()?;
        Ok(median(&ms) / ms.len() as f64)
    })?;
    drop(pair);
    let r = tract.rewrites;
    say!("| engine | ms per pose (median of {steps}) | poses/s |\n|---|---|---|");
    say!(
        "| tract without hmdkit's kernels, 1 thread | {plain:.2} | {:.1} |",
        1e3 / plain
    );
    say!(
        "| tract, 1 thread ({} depthwise, {} stem, {} resize ({} fused), {} max-pool, {} PReLU ({} fused), {} 1x1-to-one-channel, {} other 1x1, {} dense 3x3, {} dense stride-2 ({} with their ReLU) nodes on hmdkit's kernels) | {one:.2} | {:.1} |",
        r.depthwise,
        r.stem,
        r.resize,
        r.resize_in_depthwise,
        r.maxpool,
        r.prelu,
        r.prelu_in_conv3x3,
        r.to_one_channel,
        r.pointwise,
        r.conv3x3,
        r.stride2,
        r.relu_in_stride2,
        1e3 / one
    );
    say!(
        "| tract, {threads} thread{} for matrix products | {many:.2} | {:.1} |",
        if threads == 1 { "" } else { "s" },
        1e3 / many
    );
    match piped {
        Some(p) => say!(
            "| tract, 2 threads: the recurrent half of step t + 1 beside the pose half of step t | {p:.2} | {:.1} |",
            1e3 / p
        ),
        None => say!("(the model does not split into a recurrent and a pose half)"),
    }
    say!(
        "| tract, 2 one-thread models stepping at once, one per core (ceiling of any split of the step over 2 threads with these kernels): time per step / 2 | {side_by_side:.2} | {:.1} |",
        1e3 / side_by_side
    );
    let script = root.join("tools/ort_bench.py");
    let ort = std::process::Command::new("python3")
        .arg(&script)
        .arg(model)
        .arg(steps.to_string())
        .arg("1")
        .arg(threads.to_string())
        .output();
    let mut best_ort = None;
    match ort {
        Ok(o) if o.status.success() => {
            for line in String::from_utf8_lossy(&o.stdout).lines() {
                let v: serde_json::Value = serde_json::from_str(line)?;
                let (n, m) = (
                    v["threads"].as_u64().unwrap_or(0),
                    v["median_ms"].as_f64().unwrap_or(f64::NAN),
                );
                say!("| onnxruntime, {n} thread(s) | {m:.2} | {:.1} |", 1e3 / m);
                best_ort = Some(best_ort.map_or(m, |b: f64| b.min(m)));
            }
        }
        _ => say!(
            "(onnxruntime baseline skipped: python3 cannot run {} with onnxruntime; pip install onnxruntime)",
            script.display()
        ),
    }
    #[cfg(feature = "ort")]
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        for n in [1, threads] {
            let m = time_steps(&mut crate::infer::ort::OrtModel::load(model, n)?)?;
            say!(
                "| ort (Rust, hmdkit's backend), {n} thread(s) | {m:.2} | {:.1} |",
                1e3 / m
            );
        }
    }
    let best = one.min(many).min(piped.unwrap_or(f64::INFINITY));
    if let Some(b) = best_ort {
        say!(
            "tract's best is {:.2}x onnxruntime's best time per step (below 1 is faster)",
            best / b
        );
    }
    match &tract.multiply_adds {
        Some(counted) => print_roofline(counted, &[(1, one), (threads.max(2), best)]),
        None => say!("(roofline skipped: the model's multiply-adds could not be counted)"),
    }
    // End to end: a synthetic recording of 300 windows of 33 ms, 20 000 events each.
    let dir = tempfile::tempdir()?;
    let rec = dir.path().join("bench.aedat4");
    synthetic_recording(&rec, 300, &mut s)?;
    // `run` end to end on it, printing poses per second and the model's time per step.
    let poses = dir.path().join("poses.jsonl");
    let end_to_end = |m: &mut dyn crate::infer::Backend, what: &str| -> Result<()> {
        let mut out = crate::infer::output::PoseWriter::create(&poses, None, None)?;
        let stats = crate::infer::runner::run_stream(
            crate::events::open(&rec)?,
            m,
            crate::infer::runner::RunOptions::default(),
            &mut |w, o| out.write(w, o),
        )?;
        out.finish()?;
        say!(
            "end to end, {what} (decode, LNES, model, JSON lines; {} events in {} windows): {:.1} poses/s, model {:.2} ms median per step",
            stats.events,
            stats.steps,
            stats.steps as f64 / stats.wall_s,
            median(&stats.step_ms)
        );
        Ok(())
    };
    if piped == Some(best) {
        end_to_end(&mut split, "tract, 2 threads pipelined")?;
    } else if best == many {
        end_to_end(
            &mut load(true, false, threads)?,
            &format!("tract with {threads} threads"),
        )?;
    } else {
        end_to_end(&mut tract, "tract with 1 thread")?;
    }
    #[cfg(feature = "ort")]
    if std::env::var_os("ORT_DYLIB_PATH").is_some() {
        end_to_end(
            &mut crate::infer::ort::OrtModel::load(model, threads)?,
            &format!("ort with {threads} threads"),
        )?;
    }
    Ok(())
}

/// The model's multiply-adds per step against this CPU's measured FMA peak: the fastest any
/// engine computing the graph as written could go, and the share of it tract reached
/// (`measured`: thread count and tract's milliseconds per pose with that many).
pub(super) fn print_roofline(
    counted: &crate::infer::roofline::MultiplyAdds,
    measured: &[(usize, f64)],
) {
    use crate::infer::roofline::{MultiplyAdds, fma_lanes, fma_peak_per_thread};
    let total = counted.total() as f64;
    let kinds: Vec<String> = MultiplyAdds::KINDS
        .iter()
        .filter_map(|k| {
            let n = *counted.by_kind.get(k)?;
            Some(format!("{:.1} M in {k}", n as f64 / 1e6))
        })
        .collect();
    say!(
        "roofline: {:.1} M multiply-adds per step ({})",
        total / 1e6,
        kinds.join(", ")
    );
    say!(
        "| threads | FMA peak measured ({}-lane), G multiply-adds/s per thread | bound: ms per pose | bound: poses/s | tract, ms per pose | tract's share of the bound |\n|---|---|---|---|---|---|",
        fma_lanes()
    );
    for &(n, ms) in measured {
        let Some(peak) = fma_peak_per_thread(n) else {
            say!("(no AVX2 and FMA on this CPU: the FMA peak is not measured)");
            return;
        };
        let bound_ms = total / (peak * n as f64) * 1e3;
        say!(
            "| {n} | {:.2} | {bound_ms:.2} | {:.1} | {ms:.2} | {:.0} % |",
            peak / 1e9,
            1e3 / bound_ms,
            100.0 * bound_ms / ms
        );
    }
}

/// Tract's time per operator type and its 12 slowest nodes, milliseconds per step.
pub(super) fn print_profile(
    tract: &mut crate::infer::tract::TractModel,
    lnes: &[f32],
    steps: usize,
) -> Result<()> {
    // The frame as input and as buffer, and a key of ones.
    let key = vec![1.0; crate::infer::contract::KEY_SHAPE.iter().product()];
    let recurrent = crate::infer::Backend::contract(tract).is_recurrent();
    let input = || crate::infer::StepInput {
        lnes,
        state: recurrent.then_some((lnes, &key[..])),
    };
    tract.profile_nodes(input(), 3)?;
    let nodes = tract.profile_nodes(input(), steps)?;
    let per = |s: f64| s * 1e3 / steps as f64;
    let total: f64 = nodes.iter().map(|n| n.2).sum();
    let mut by_op: std::collections::BTreeMap<&str, (f64, usize)> = Default::default();
    for (op, _, s) in &nodes {
        let e = by_op.entry(op.as_str()).or_default();
        e.0 += s;
        e.1 += 1;
    }
    let mut ops: Vec<_> = by_op.into_iter().collect();
    ops.sort_by(|a, b| b.1.0.total_cmp(&a.1.0));
    say!(
        "tract profile, 1 thread, mean of {steps} steps: {:.2} ms per step",
        per(total)
    );
    say!("| operator | nodes | ms per step | share |\n|---|---|---|---|");
    for (op, (s, n)) in ops {
        say!(
            "| {op} | {n} | {:.2} | {:.1} % |",
            per(s),
            100.0 * s / total
        );
    }
    if log::log_enabled!(log::Level::Debug) {
        for (op, name, s) in &nodes {
            log::debug!("{name}\t{op}\t{:.3}", per(*s));
        }
    }
    let mut slow = nodes.clone();
    slow.sort_by(|a, b| b.2.total_cmp(&a.2));
    say!("| slowest nodes | operator | ms per step |\n|---|---|---|");
    for (op, name, s) in slow.iter().take(12) {
        say!("| {name} | {op} | {:.2} |", per(*s));
    }
    Ok(())
}
