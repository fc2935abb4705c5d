//! `bench gt`: ground truth per frame.

use super::*;

/// World vertices, the 16 world joints and `M_WE` of one frame.
type PosedFrame = (
    Vec<nalgebra::Point3<f64>>,
    Vec<Option<nalgebra::Point3<f64>>>,
    nalgebra::Isometry3<f64>,
);

pub(super) fn bench_gt(
    frames: usize,
    repeats: usize,
    root: &std::path::Path,
    smpl_model: Option<&std::path::Path>,
) -> Result<()> {
    use crate::body::skeleton::{Source, smpl24};
    use crate::gt::mask::{mask_by_ray_casting, rasterize_mask};
    use crate::gt::transform::ego_joints;
    use crate::gt::visibility::{BodyMesh, BodyParts, serving_parts_of_joints};
    use crate::synth::body::{headset_view, smpl_sized_body};
    use nalgebra::Point3;
    if repeats == 0 || frames == 0 {
        bail!("--frames and --repeats must be at least 1");
    }
    let camera = read_camera(
        &root.join("fixtures/cameras/eventego3d-intrinsics.json"),
        None,
    )?
    .0;
    let model = match smpl_model {
        Some(p) => crate::body::smpl::SmplModel::load(p)?,
        None => smpl_sized_body(),
    };
    let parts = BodyParts::from_weights(&model);
    let view = headset_view();
    // World-frame bodies (the walking sequence), posed once.
    let bodies: Vec<PosedFrame> = (0..frames)
        .into_par_iter()
        .map(|k| {
            let (pose, _, _) = crate::synth::sequence::body_at(k);
            let world = crate::synth::sequence::t_world_from_body(k);
            let p = model.forward(&pose, &[]).expect("valid pose");
            let verts = p.vertices.iter().map(|v| world * v).collect();
            let joints = smpl24()
                .sources
                .iter()
                .map(|s| match s {
                    Source::Joint(j) => Some(world * p.joints[*j]),
                    Source::Mean(_) => None,
                })
                .collect();
            (verts, joints, view * world.inverse())
        })
        .collect();
    let serving = serving_parts_of_joints();
    // One frame's work; `mesh` is refitted when given, else rebuilt.
    let work = |k: usize, mesh: &mut Option<BodyMesh>, refit: bool, mask: u8| -> usize {
        let (verts, joints, m_we) = &bodies[k];
        let cam_verts: Vec<Point3<f64>> = verts.iter().map(|v| m_we * v).collect();
        let ego = ego_joints(&camera, m_we, joints, 95.0);
        match (refit, mesh.as_mut()) {
            (true, Some(m)) => m.set_vertices(&cam_verts).expect("same count"),
            _ => *mesh = Some(BodyMesh::new(&cam_verts, &model.faces).expect("mesh")),
        }
        let m = mesh.as_ref().expect("built");
        let js: Vec<(Option<Point3<f64>>, u32)> = ego
            .iter()
            .zip(&serving)
            .map(|(e, s)| (e.p_camera, *s))
            .collect();
        let vis = m.joint_visibility(&cam_verts, &parts, &js);
        let px = match mask {
            1 => rasterize_mask(&camera, &cam_verts, &model.faces).count(),
            2 => mask_by_ray_casting(&camera, m).count(),
            _ => 0,
        };
        vis.iter().filter(|v| **v == Some(true)).count() + px
    };
    let rate = |refit: bool, mask: u8, n: usize| -> f64 {
        let t = std::time::Instant::now();
        let s: usize = (0..n)
            .into_par_iter()
            .map_init(|| None, |mesh, k| work(k, mesh, refit, mask))
            .sum();
        std::hint::black_box(s);
        n as f64 / t.elapsed().as_secs_f64()
    };
    // The per-pixel ray cast is slow: it runs on a tenth of the frames.
    let ref_frames = (frames / 10).max(2);
    let mut r = [Vec::new(), Vec::new(), Vec::new(), Vec::new()];
    for _ in 0..repeats {
        r[0].push(rate(true, 0, frames));
        r[1].push(rate(false, 0, frames));
        r[2].push(rate(true, 1, frames));
        r[3].push(rate(true, 2, ref_frames));
    }
    let m: Vec<f64> = r.iter().map(|v| median(v)).collect();
    say!(
        "gt, {frames} frames, body of {} vertices / {} faces, 640x480 headset model, {repeats} repeats, medians, {} threads",
        model.vertex_count(),
        model.faces.len(),
        rayon::current_num_threads()
    );
    say!("| stage | frames/s | ratio to baseline |\n|---|---|---|");
    say!(
        "| transform + 2D + 16-ray visibility, BVH refitted (hmdkit gt) | {:.0} | {:.2} |",
        m[0],
        m[0] / m[1]
    );
    say!(
        "| baseline: the same, mesh rebuilt every frame | {:.0} | 1.00 |",
        m[1]
    );
    say!(
        "| + 640x480 mask by rasterisation (hmdkit gt) | {:.0} | {:.1} |",
        m[2],
        m[2] / m[3]
    );
    say!(
        "| baseline: + mask by per-pixel ray casting ({ref_frames} frames) | {:.1} | 1.00 |",
        m[3]
    );
    Ok(())
}
