//! `bench synth`: the egocentric simulator, end to end and per rendered image.

use super::*;

pub(super) fn bench_synth(seconds: f64, repeats: usize, root: &std::path::Path) -> Result<()> {
    use crate::synth::egocentric::actions::{Action, Motion};
    use crate::synth::egocentric::{
        EgocentricOptions, MotionSource, Wearer, generate, nominal_head_from_camera, render,
    };
    if repeats == 0 || seconds.is_nan() || seconds <= 0.0 {
        bail!("--seconds and --repeats must be positive");
    }
    let camera = read_camera(
        &root.join("fixtures/cameras/eventego3d-intrinsics.json"),
        None,
    )?
    .0;
    let model = std::sync::Arc::new(crate::synth::body::procedural_body(&Default::default()));
    let betas = crate::synth::sequence::SHAPE;
    let actions = [Action::Walk, Action::Wave, Action::Squat, Action::Kick];
    let motion = MotionSource::Procedural(Motion::new(&actions, seconds)?);
    let dir = tempfile::tempdir()?;
    // End to end: data seconds per wall second, and events per pose.
    let mut ends: [Vec<(f64, f64)>; 2] = [Vec::new(), Vec::new()];
    for r in 0..repeats {
        for (k, ss) in [2u32, 1].into_iter().enumerate() {
            let opts = EgocentricOptions {
                seconds,
                supersample: ss,
                seed: 1,
                ..EgocentricOptions::default()
            };
            let t = std::time::Instant::now();
            let s = generate(
                &camera,
                model.clone(),
                &betas,
                &motion,
                &opts,
                dir.path(),
                &format!("r{r}s{ss}"),
                true,
            )?;
            ends[k].push((seconds / t.elapsed().as_secs_f64(), s.events_per_pose));
        }
    }
    // One image: the rasteriser against the ground truth's per-pixel ray cast of the same
    // mesh (the mask's reference), at the same instants.
    let wearer = Wearer {
        model: &model,
        betas: &betas,
        motion: &motion,
        head_from_camera: nominal_head_from_camera(),
    };
    let instants: Vec<_> = (0..20)
        .map(|k| wearer.at(k as f64 * seconds / 20.0))
        .collect::<Result<_>>()?;
    let scene = render::seeded_scene(1, &instants[0].t_world_from_camera.translation.vector);
    let per_image = |f: &dyn Fn(&crate::synth::egocentric::Instant) -> usize| -> f64 {
        let t = std::time::Instant::now();
        let n: usize = instants.iter().map(f).sum();
        std::hint::black_box(n);
        t.elapsed().as_secs_f64() * 1e3 / instants.len() as f64
    };
    let mut img: [Vec<f64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..repeats {
        for (k, ss) in [2u32, 1].into_iter().enumerate() {
            let surface = render::BodySurface::of(&model, &betas);
            let r = render::Renderer::new(camera.model(), ss, scene.clone(), surface);
            img[k].push(per_image(&|i| {
                let out = r.render(&i.t_world_from_camera, &i.vertices);
                out.body.iter().filter(|c| **c > 0.5).count()
            }));
        }
        img[2].push(per_image(&|i| {
            let inv = i.t_world_from_camera.inverse();
            let v: Vec<_> = i.vertices.iter().map(|p| inv * p).collect();
            let mesh = crate::gt::visibility::BodyMesh::new(&v, &model.faces).expect("mesh");
            crate::gt::mask::mask_by_ray_casting(&camera, &mesh).count()
        }));
    }
    let med = |v: &[(f64, f64)], k: usize| {
        median(
            &v.iter()
                .map(|x| if k == 0 { x.0 } else { x.1 })
                .collect::<Vec<_>>(),
        )
    };
    let m: Vec<f64> = img.iter().map(|v| median(v)).collect();
    say!(
        "synth egocentric, {seconds} s of walk, wave, squat, kick, procedural body of {} vertices / {} faces, 640x480 headset model, {repeats} repeats, medians, {} threads",
        model.vertex_count(),
        model.faces.len(),
        rayon::current_num_threads()
    );
    say!(
        "| end to end (render, sensor, ground truth, EE3D files) | data s per wall s | wall s per data s | events per pose |\n|---|---|---|---|"
    );
    for (k, name) in ["supersample 2 (default)", "supersample 1"]
        .iter()
        .enumerate()
    {
        say!(
            "| {name} | {:.3} | {:.1} | {:.0} |",
            med(&ends[k], 0),
            1.0 / med(&ends[k], 0),
            med(&ends[k], 1)
        );
    }
    say!("| one image | ms | ratio to baseline |\n|---|---|---|");
    say!(
        "| body + ground, shaded, supersample 2 | {:.1} | {:.2} |",
        m[0],
        m[2] / m[0]
    );
    say!(
        "| body + ground, shaded, supersample 1 | {:.1} | {:.2} |",
        m[1],
        m[2] / m[1]
    );
    say!(
        "| baseline: body mask by per-pixel ray casting (BVH built per image) | {:.1} | 1.00 |",
        m[2]
    );
    Ok(())
}
