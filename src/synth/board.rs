//! Rendering a checkerboard through a camera model, with super-sampled anti-aliasing,
//! blur, noise and contrast.

use anyhow::Result;
use nalgebra::{Isometry3, Point2, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::camera::{CameraModel, off_axis_angle};
use crate::geometry::iso_to_rows;
use crate::imageio::{GrayImage, blur_f32};
use crate::target::Target;

/// How a board image is rendered.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RenderOptions {
    /// Samples per pixel along each axis (anti-aliasing).
    pub supersample: u32,
    /// Gaussian blur, pixels.
    pub blur_sigma_px: f64,
    /// Additive Gaussian noise, in units of full scale (0..1).
    pub noise_sigma: f64,
    /// Reflectance of black squares, white squares and the background (0..1).
    pub black: f64,
    /// Reflectance of white squares.
    pub white: f64,
    /// Reflectance of the background.
    pub background: f64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            supersample: 3,
            blur_sigma_px: 0.7,
            noise_sigma: 0.01,
            black: 0.12,
            white: 0.88,
            background: 0.45,
        }
    }
}

/// One rendered view's truth.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BoardView {
    /// Image file name (relative to the truth file).
    pub image: String,
    /// `T_camera_from_board` as a row-major 4x4 (metres).
    pub t_camera_from_board: [[f64; 4]; 4],
    /// Corner pixels, target order; `None` where not imaged.
    pub corners_px: Vec<Option<[f64; 2]>>,
    /// Whether each corner is visible (in front, inside the image and the field of view).
    pub visible: Vec<bool>,
}

/// Pixels of the target's corners at a pose, with visibility.
pub fn board_truth(
    cam: &dyn CameraModel,
    target: &Target,
    t_camera_from_board: &Isometry3<f64>,
    image: String,
) -> BoardView {
    let normal = t_camera_from_board.rotation * Vector3::z();
    let mut corners_px = Vec::new();
    let mut visible = Vec::new();
    for p in target.corners_board() {
        let pc = t_camera_from_board * p;
        // Printed side faces the camera when the board's +z points away from it.
        let facing = normal.dot(&pc.coords) > 0.0;
        let px = cam.project(&pc.coords).filter(|q| cam.in_image(q));
        visible.push(facing && px.is_some());
        corners_px.push(px.map(|q| [q.x, q.y]));
    }
    BoardView {
        image,
        t_camera_from_board: iso_to_rows(t_camera_from_board),
        corners_px,
        visible,
    }
}

/// Per-pixel sub-sample rays of a camera, computed once and reused for every frame.
pub struct RayCache {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Sub-samples per pixel side.
    pub supersample: u32,
    /// `width * height * supersample²` rays (zero where the camera has none).
    pub rays: Vec<[f32; 3]>,
}

impl RayCache {
    /// Rays through the sub-sample positions of every pixel.
    pub fn new(cam: &dyn CameraModel, supersample: u32) -> Self {
        let (w, h) = cam.image_size();
        let s = supersample.max(1);
        let rays = (0..(w * h) as usize)
            .into_par_iter()
            .flat_map_iter(|i| {
                let (u, v) = ((i % w as usize) as f64, (i / w as usize) as f64);
                (0..s * s).map(move |k| {
                    let du = ((k % s) as f64 + 0.5) / s as f64 - 0.5;
                    let dv = ((k / s) as f64 + 0.5) / s as f64 - 0.5;
                    match cam.unproject(&Point2::new(u + du, v + dv)) {
                        Some(r) => [r.x as f32, r.y as f32, r.z as f32],
                        None => [0.0; 3],
                    }
                })
            })
            .collect();
        Self {
            width: w,
            height: h,
            supersample: s,
            rays,
        }
    }
}

/// Noise-free reflectance image of the board at a pose (linear intensity, 0..1).
pub fn render_reflectance(
    rays: &RayCache,
    target: &Target,
    pose: &Isometry3<f64>,
    opts: &RenderOptions,
) -> Vec<f32> {
    render_scene(rays, &[(target, pose)], opts)
}

/// Noise-free reflectance image of several boards (`T_camera_from_board` each); the nearest
/// board along each ray is seen.
pub fn render_scene(
    rays: &RayCache,
    boards: &[(&Target, &Isometry3<f64>)],
    opts: &RenderOptions,
) -> Vec<f32> {
    // Per board: the camera centre and the rotation to the board frame.
    let frames: Vec<(nalgebra::Matrix3<f64>, Vector3<f64>, &Target)> = boards
        .iter()
        .map(|(t, pose)| {
            let inv = pose.inverse();
            (
                *inv.rotation.to_rotation_matrix().matrix(),
                inv.translation.vector,
                *t,
            )
        })
        .collect();
    let n = (rays.supersample * rays.supersample) as usize;
    (0..(rays.width * rays.height) as usize)
        .into_par_iter()
        .map(|i| {
            let mut acc = 0.0f64;
            for ray in &rays.rays[i * n..(i + 1) * n] {
                let d = Vector3::new(ray[0] as f64, ray[1] as f64, ray[2] as f64);
                let mut best = (f64::INFINITY, opts.background);
                if d.norm_squared() > 0.0 {
                    for (r, o, target) in &frames {
                        let db = r * d;
                        if db.z.abs() < 1e-12 {
                            continue;
                        }
                        let lambda = -o.z / db.z;
                        if lambda <= 0.0 || lambda >= best.0 {
                            continue;
                        }
                        if let Some(white) =
                            target.is_white(o.x + lambda * db.x, o.y + lambda * db.y)
                        {
                            best = (lambda, if white { opts.white } else { opts.black });
                        }
                    }
                }
                acc += best.1;
            }
            (acc / n as f64) as f32
        })
        .collect()
}

/// Apply blur, then noise (seeded), and quantise to 8 bits.
pub fn finish_image<R: Rng>(
    width: u32,
    height: u32,
    mut v: Vec<f32>,
    opts: &RenderOptions,
    rng: &mut R,
) -> Result<GrayImage> {
    blur_f32(width, height, &mut v, opts.blur_sigma_px)?;
    if opts.noise_sigma > 0.0 {
        let normal = rand_distr::Normal::new(0.0, opts.noise_sigma as f32).expect("finite sigma");
        for x in v.iter_mut() {
            *x += rng.sample(normal);
        }
    }
    Ok(GrayImage::from_unit_f32(width, height, &v))
}

/// Render one board view (image and truth).
pub fn render_board<R: Rng>(
    cam: &dyn CameraModel,
    rays: &RayCache,
    target: &Target,
    pose: &Isometry3<f64>,
    opts: &RenderOptions,
    rng: &mut R,
    image_name: String,
) -> Result<(GrayImage, BoardView)> {
    let refl = render_reflectance(rays, target, pose, opts);
    let img = finish_image(rays.width, rays.height, refl, opts, rng)?;
    Ok((img, board_truth(cam, target, pose, image_name)))
}

/// The board's centre in its own frame (metres) and the diagonal of its squares including the
/// outer ones, the size that sets how far away it is placed.
fn centre_and_diagonal(target: &Target) -> (Vector3<f64>, f64) {
    let s = target.square_size_m;
    let (rows, cols) = (target.inner_corners.rows, target.inner_corners.cols);
    let centre = Vector3::new(
        0.5 * (cols - 1) as f64 * s,
        0.5 * (rows - 1) as f64 * s,
        0.0,
    );
    (centre, ((cols + 1) as f64).hypot((rows + 1) as f64) * s)
}

/// The unit direction `alpha` radians off the optical axis at azimuth `phi`.
fn direction(alpha: f64, phi: f64) -> Vector3<f64> {
    Vector3::new(
        alpha.sin() * phi.cos(),
        alpha.sin() * phi.sin(),
        alpha.cos(),
    )
}

/// A board orientation as people hold one: facing the camera along `dir`, then tilted by
/// 0.15-0.85 rad about a random in-plane axis and spun about its normal.
fn facing_tilted_spun<R: Rng>(dir: Vector3<f64>, rng: &mut R) -> UnitQuaternion<f64> {
    let face = UnitQuaternion::rotation_between(&Vector3::z(), &dir)
        .unwrap_or_else(UnitQuaternion::identity);
    let axis = Vector3::new(rng.random::<f64>() - 0.5, rng.random::<f64>() - 0.5, 0.0);
    let tilt = if axis.norm() > 1e-6 {
        UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(axis),
            rng.random_range(0.15..0.85),
        )
    } else {
        UnitQuaternion::identity()
    };
    let spin = UnitQuaternion::from_axis_angle(
        &Vector3::z_axis(),
        rng.random::<f64>() * std::f64::consts::TAU,
    );
    face * tilt * spin
}

/// Random board poses that keep every corner inside the image with a margin, spread over
/// the field of view up to `max_off_axis_deg` for the board centre.
pub fn random_board_poses<R: Rng>(
    cam: &dyn CameraModel,
    target: &Target,
    count: usize,
    max_off_axis_deg: f64,
    rng: &mut R,
) -> Vec<Isometry3<f64>> {
    let corners = target.corners_board();
    let (centre_b, diag) = centre_and_diagonal(target);
    let mut out = Vec::with_capacity(count);
    let mut tries = 0;
    while out.len() < count && tries < count * 2000 {
        tries += 1;
        // Stratify the off-axis angle so every view count covers the whole field.
        let k = out.len() as f64;
        let frac = ((k * 0.618_033_988_75) % 1.0 + rng.random::<f64>() * 0.1) % 1.0;
        let alpha = max_off_axis_deg.to_radians() * frac.sqrt();
        let dir = direction(alpha, rng.random::<f64>() * std::f64::consts::TAU);
        let dist = diag * rng.random_range(0.9..2.2);
        let rot = facing_tilted_spun(dir, rng);
        let t = dir * dist - rot * centre_b;
        let pose = Isometry3::from_parts(Translation3::from(t), rot);
        let normal = rot * Vector3::z();
        let mut ok = true;
        let mut pix = Vec::with_capacity(corners.len());
        for p in &corners {
            let pc = pose * p;
            if normal.dot(&pc.coords) <= 0.0 || off_axis_angle(&pc.coords) > 1.62 {
                ok = false;
                break;
            }
            match cam.project(&pc.coords) {
                Some(q)
                    if q.x > 10.0
                        && q.y > 10.0
                        && q.x < cam.image_size().0 as f64 - 11.0
                        && q.y < cam.image_size().1 as f64 - 11.0 =>
                {
                    pix.push(q)
                }
                _ => {
                    ok = false;
                    break;
                }
            }
        }
        if !ok {
            continue;
        }
        // Squares at least 7 px on a side, so detectors have something to find.
        let cols = target.inner_corners.cols;
        let min_step = (0..corners.len())
            .filter(|i| (i + 1) % cols != 0)
            .map(|i| (pix[i + 1] - pix[i]).norm())
            .fold(f64::INFINITY, f64::min);
        if min_step < 7.0 {
            continue;
        }
        out.push(pose);
    }
    out
}

/// Random close-ups that a person holds near the lens: the board 0.3 to 0.6 of its diagonal
/// away, its centre up to 63 deg off-axis, tilted and spun, and partly outside the image or
/// the lens's field: between `min_visible` corners and all but one show, the way close-ups
/// reach the edge of the field of view that whole boards leave out.
pub fn random_close_up_poses<R: Rng>(
    cam: &dyn CameraModel,
    target: &Target,
    count: usize,
    min_visible: usize,
    rng: &mut R,
) -> Vec<Isometry3<f64>> {
    let (centre_b, diag) = centre_and_diagonal(target);
    let mut out = Vec::with_capacity(count);
    let mut tries = 0;
    while out.len() < count && tries < count * 2000 {
        tries += 1;
        let alpha: f64 = rng.random_range(0.0..1.1);
        let dir = direction(alpha, rng.random::<f64>() * std::f64::consts::TAU);
        let rot = facing_tilted_spun(dir, rng);
        let dist = diag * rng.random_range(0.3..0.6);
        let pose = Isometry3::from_parts(Translation3::from(dir * dist - rot * centre_b), rot);
        let truth = board_truth(cam, target, &pose, String::new());
        let shown = truth.visible.iter().filter(|v| **v).count();
        if (min_visible..truth.visible.len()).contains(&shown) {
            out.push(pose);
        }
    }
    out
}
