//! Shaded, z-buffered images of the body and its ground plane through any camera model, for
//! the egocentric simulator: no pinhole approximation, every sample's ray is the model's.
//!
//! The body is rasterised: its vertices are projected through the camera and each triangle
//! is filled in the image with barycentric interpolation of the camera-frame position (the
//! depth test uses the range along the ray). A body triangle is a few millimetres to
//! centimetres across, so the fisheye's curvature inside one is far below a pixel. The ground
//! is not rasterised (its triangles would be metres long): each sample's ray meets the plane
//! `z = 0` analytically. Both are lit by point lights (Lambert, inverse square) plus an
//! ambient term; outside the ground square the backdrop is a constant.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use crate::camera::CameraModel;
use crate::synth::board::RayCache;

/// A point light, world frame.
#[derive(Debug, Clone, Copy)]
pub struct Light {
    /// Position, metres.
    pub position: Vector3<f32>,
    /// Intensity: the radiance it adds to a white surface facing it at 1 m.
    pub intensity: f32,
}

/// The static part of a scene: lights, textures, the ground square.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The lights.
    pub lights: Vec<Light>,
    /// Radiance of a white surface lit by nothing.
    pub ambient: f32,
    /// Centre of the ground square (x, y), metres.
    pub ground_centre: [f32; 2],
    /// Half side of the ground square, metres.
    pub ground_half_m: f32,
    /// Seed of the ground's value noise.
    pub ground_seed: u32,
    /// Per body part (SMPL joint): albedo, stripe frequency (cycles per metre), stripe
    /// direction and phase.
    pub parts: Vec<PartTexture>,
    /// Radiance beyond the ground.
    pub backdrop: f32,
    /// An image stretched over the ground square instead of the procedural tiles.
    pub ground_image: Option<std::sync::Arc<Texture>>,
}

/// A grey texture image, albedo 0..1 per texel.
#[derive(Debug, Clone)]
pub struct Texture {
    width: usize,
    height: usize,
    albedo: Vec<f32>,
}

impl Texture {
    /// An image's grey levels as albedo, mapped to 0.05..0.9 (no surface is black or white).
    pub fn from_image(img: &crate::imageio::GrayImage) -> Self {
        Self {
            width: img.width as usize,
            height: img.height as usize,
            albedo: img
                .data
                .iter()
                .map(|v| 0.05 + 0.85 * *v as f32 / 255.0)
                .collect(),
        }
    }

    /// Bilinear sample at `(u, v)` in texture widths, wrapping (the image tiles the plane).
    pub fn sample(&self, u: f32, v: f32) -> f32 {
        let x = (u - u.floor()) * self.width as f32 - 0.5;
        let y = (v - v.floor()) * self.height as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let at = |i: f32, j: f32| {
            let i = (i as isize).rem_euclid(self.width as isize) as usize;
            let j = (j as isize).rem_euclid(self.height as isize) as usize;
            self.albedo[j * self.width + i]
        };
        let a = at(x0, y0) + fx * (at(x0 + 1.0, y0) - at(x0, y0));
        let b = at(x0, y0 + 1.0) + fx * (at(x0 + 1.0, y0 + 1.0) - at(x0, y0 + 1.0));
        a + fy * (b - a)
    }
}

/// The texture of one body part: stripes of an albedo along a direction, or an image tiled
/// over the plane across that direction (every 0.3 m of the rest pose).
#[derive(Debug, Clone)]
pub struct PartTexture {
    /// Mean albedo.
    pub albedo: f32,
    /// Stripe contrast (0: plain).
    pub contrast: f32,
    /// Stripe frequency, cycles per metre of the rest pose.
    pub frequency: f32,
    /// Stripe direction in the rest pose (unit).
    pub direction: Vector3<f32>,
    /// Stripe phase, radians.
    pub phase: f32,
    /// An image instead of the stripes.
    pub image: Option<std::sync::Arc<Texture>>,
}

impl Scene {
    /// A random scene: four point lights within 5 m of `hmd_start` (1.5 to 3.5 m above the
    /// floor), per-part striped textures, a ground square of `ground_m2` centred below the
    /// start.
    pub fn random<R: Rng>(rng: &mut R, hmd_start: &Vector3<f64>, ground_m2: f64) -> Self {
        let lights = (0..4)
            .map(|_| {
                loop {
                    let p = Vector3::new(
                        hmd_start.x + rng.random_range(-4.5..4.5),
                        hmd_start.y + rng.random_range(-4.5..4.5),
                        rng.random_range(1.5..3.5),
                    );
                    if (p - hmd_start).norm() <= 5.0 {
                        break Light {
                            position: p.cast(),
                            intensity: rng.random_range(2.0f32..5.0),
                        };
                    }
                }
            })
            .collect();
        let parts = (0..crate::body::smpl::NUM_JOINTS)
            .map(|_| {
                let d = Vector3::new(
                    rng.random_range(-1.0f32..1.0),
                    rng.random_range(-1.0f32..1.0),
                    rng.random_range(-1.0f32..1.0),
                );
                PartTexture {
                    albedo: rng.random_range(0.2..0.8),
                    contrast: rng.random_range(0.0..0.35),
                    frequency: rng.random_range(6.0..30.0),
                    direction: if d.norm() > 1e-3 {
                        d.normalize()
                    } else {
                        Vector3::y()
                    },
                    phase: rng.random_range(0.0..std::f32::consts::TAU),
                    image: None,
                }
            })
            .collect();
        Self {
            lights,
            ambient: 0.15,
            ground_centre: [hmd_start.x as f32, hmd_start.y as f32],
            ground_half_m: (ground_m2.sqrt() / 2.0) as f32,
            ground_seed: rng.random(),
            parts,
            backdrop: 0.05,
            ground_image: None,
        }
    }

    /// Radiance of a surface point `p` (world) with unit normal `n` and albedo `a`.
    fn shade(&self, p: &Vector3<f32>, n: &Vector3<f32>, a: f32) -> f32 {
        let mut e = self.ambient;
        for l in &self.lights {
            let d = l.position - p;
            let r2 = d.norm_squared().max(1e-4);
            let cos = n.dot(&d) / r2.sqrt();
            if cos > 0.0 {
                e += l.intensity * cos / r2;
            }
        }
        a * e
    }

    /// Albedo of the ground at `(x, y)`: 0.5 m tiles of two shades and value noise at 0.15 m
    /// and 0.04 m, so that a moving camera sees texture everywhere.
    pub fn ground_albedo(&self, x: f32, y: f32) -> f32 {
        if let Some(t) = &self.ground_image {
            let side = 2.0 * self.ground_half_m;
            let u = (x - self.ground_centre[0]) / side + 0.5;
            let v = 0.5 - (y - self.ground_centre[1]) / side;
            return t.sample(u.clamp(0.0, 0.9999), v.clamp(0.0, 0.9999));
        }
        let tile = ((x / 0.5).floor() as i64 + (y / 0.5).floor() as i64).rem_euclid(2) as f32;
        let n1 = value_noise(x / 0.15, y / 0.15, self.ground_seed);
        let n2 = value_noise(x / 0.04, y / 0.04, self.ground_seed ^ 0x9e37_79b9);
        0.25 + 0.15 * tile + 0.25 * n1 + 0.1 * n2
    }

    fn part_albedo(&self, part: usize, rest: &Vector3<f32>) -> f32 {
        let t = &self.parts[part.min(self.parts.len() - 1)];
        if let Some(img) = &t.image {
            // Two directions across the part's own, a tile every 0.3 m.
            let a = t.direction.cross(&Vector3::new(0.3, 0.5, 0.81)).normalize();
            let b = t.direction.cross(&a);
            return img.sample(rest.dot(&a) / 0.3, rest.dot(&b) / 0.3);
        }
        let s = (std::f32::consts::TAU * t.frequency * rest.dot(&t.direction) + t.phase).sin();
        t.albedo * (1.0 + t.contrast * s)
    }
}

/// Smooth value noise in [0, 1] on the integer lattice.
fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (xi, yi) = (x.floor(), y.floor());
    let (fx, fy) = (x - xi, y - yi);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let h = |i: i64, j: i64| -> f32 {
        let mut v = (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ seed as u64;
        v ^= v >> 29;
        v = v.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        v ^= v >> 32;
        (v & 0xFFFF) as f32 / 65535.0
    };
    let (i, j) = (xi as i64, yi as i64);
    let a = h(i, j) + sx * (h(i + 1, j) - h(i, j));
    let b = h(i, j + 1) + sx * (h(i + 1, j + 1) - h(i, j + 1));
    a + sy * (b - a)
}

/// What stays the same of the body from frame to frame: its triangles, each vertex's part and
/// its place in the rest pose (where the textures are fixed).
pub struct BodySurface {
    /// Triangles.
    pub faces: Vec<[u32; 3]>,
    /// Each vertex's body part (SMPL joint).
    pub parts: Vec<usize>,
    /// Each vertex in the rest pose of the body's shape (texture coordinates), metres.
    pub rest: Vec<Vector3<f32>>,
}

impl BodySurface {
    /// The surface of `model` with shape `betas`.
    pub fn of(model: &crate::body::smpl::SmplModel, betas: &[f64]) -> Self {
        Self {
            faces: model.faces.clone(),
            parts: model.parts_by_weights(),
            rest: model.shaped(betas).iter().map(|v| v.cast()).collect(),
        }
    }
}

/// A camera, its rays, a scene and a body surface: renders the body at any pose.
pub struct Renderer<'a> {
    cam: &'a dyn CameraModel,
    rays: RayCache,
    /// The scene.
    pub scene: Scene,
    surface: BodySurface,
}

impl<'a> Renderer<'a> {
    /// A renderer of `supersample` samples per pixel side.
    pub fn new(
        cam: &'a dyn CameraModel,
        supersample: u32,
        scene: Scene,
        surface: BodySurface,
    ) -> Self {
        Self {
            cam,
            rays: RayCache::new(cam, supersample),
            scene,
            surface,
        }
    }

    /// The camera.
    pub fn camera(&self) -> &'a dyn CameraModel {
        self.cam
    }

    /// The per-sample rays of the camera.
    pub fn rays(&self) -> &RayCache {
        &self.rays
    }

    /// The body with world-frame `vertices` (the surface's) and the ground, seen by the camera
    /// at `t_world_from_camera`.
    pub fn render(
        &self,
        t_world_from_camera: &Isometry3<f64>,
        vertices: &[Point3<f64>],
    ) -> Rendered {
        render(
            self.cam,
            &self.rays,
            &self.scene,
            t_world_from_camera,
            &self.surface,
            vertices,
        )
    }
}

/// A rendered image: linear radiance per pixel (row-major) and which pixels see the body
/// (more than half their samples).
pub struct Rendered {
    /// Radiance, one value per pixel.
    pub radiance: Vec<f32>,
    /// Body coverage per pixel, 0..1.
    pub body: Vec<f32>,
}

/// Rows of samples per rasterisation band (bands are filled in parallel).
const BAND: usize = 16;
/// Triangles larger than this in the image, samples a side, are skipped: on a fisheye they
/// can only be ones that wrap around the image circle's edge.
const MAX_TRIANGLE_SAMPLES: f32 = 256.0;

/// Render the body (`surface` at `vertices`) and the ground seen by a camera at
/// `t_world_from_camera`.
fn render(
    cam: &dyn CameraModel,
    rays: &RayCache,
    scene: &Scene,
    t_world_from_camera: &Isometry3<f64>,
    surface: &BodySurface,
    vertices: &[Point3<f64>],
) -> Rendered {
    let s = rays.supersample as usize;
    let (w, h) = (rays.width as usize, rays.height as usize);
    let (sw, sh) = (w * s, h * s);
    let t_cw = t_world_from_camera.inverse();
    // Vertices in the camera frame and their sample coordinates.
    let cam_pts: Vec<Vector3<f64>> = vertices.iter().map(|p| (t_cw * p).coords).collect();
    let proj: Vec<Option<[f32; 2]>> = cam_pts
        .par_iter()
        .map(|p| {
            if p.norm() < 0.02 {
                return None;
            }
            cam.project(p).map(|q| {
                [
                    ((q.x + 0.5) * s as f64 - 0.5) as f32,
                    ((q.y + 0.5) * s as f64 - 0.5) as f32,
                ]
            })
        })
        .collect();
    // Bin the triangles by band.
    let bands = sh.div_ceil(BAND);
    let mut binned: Vec<Vec<u32>> = vec![Vec::new(); bands];
    for (k, f) in surface.faces.iter().enumerate() {
        let [Some(a), Some(b), Some(c)] = f.map(|i| proj[i as usize]) else {
            continue;
        };
        let (y0, y1) = (a[1].min(b[1]).min(c[1]), a[1].max(b[1]).max(c[1]));
        let (x0, x1) = (a[0].min(b[0]).min(c[0]), a[0].max(b[0]).max(c[0]));
        if x1 - x0 > MAX_TRIANGLE_SAMPLES || y1 - y0 > MAX_TRIANGLE_SAMPLES {
            continue;
        }
        if y1 < 0.0 || y0 > (sh - 1) as f32 || x1 < 0.0 || x0 > (sw - 1) as f32 {
            continue;
        }
        let b0 = (y0.max(0.0) as usize) / BAND;
        let b1 = ((y1.min((sh - 1) as f32)) as usize) / BAND;
        for band in &mut binned[b0..=b1] {
            band.push(k as u32);
        }
    }
    // Depth (range, metres) and the triangle and barycentrics seen at each sample.
    let mut depth = vec![f32::INFINITY; sw * sh];
    let mut hit = vec![(u32::MAX, [0.0f32; 2]); sw * sh];
    depth
        .par_chunks_mut(BAND * sw)
        .zip(hit.par_chunks_mut(BAND * sw))
        .enumerate()
        .for_each(|(band, (depth, hit))| {
            let row0 = band * BAND;
            let rows = depth.len() / sw;
            for &k in &binned[band] {
                let f = surface.faces[k as usize];
                let [a, b, c] = f.map(|i| proj[i as usize].expect("binned"));
                let [pa, pb, pc] = f.map(|i| cam_pts[i as usize].cast::<f32>());
                let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
                if area.abs() < 1e-9 {
                    continue;
                }
                let ys = (a[1].min(b[1]).min(c[1]).ceil().max(row0 as f32)) as usize;
                let ye =
                    (a[1].max(b[1]).max(c[1]).floor() as isize).min((row0 + rows) as isize - 1);
                let xs = a[0].min(b[0]).min(c[0]).ceil().max(0.0) as usize;
                let xe = (a[0].max(b[0]).max(c[0]).floor() as isize).min(sw as isize - 1);
                if ye < ys as isize || xe < xs as isize {
                    continue;
                }
                for y in ys..=ye as usize {
                    let py = y as f32;
                    for x in xs..=xe as usize {
                        let px = x as f32;
                        let w1 = ((px - a[0]) * (c[1] - a[1]) - (py - a[1]) * (c[0] - a[0])) / area;
                        let w2 = ((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])) / area;
                        let w0 = 1.0 - w1 - w2;
                        if w0 < -1e-5 || w1 < -1e-5 || w2 < -1e-5 {
                            continue;
                        }
                        let r = (pa * w0 + pb * w1 + pc * w2).norm();
                        let i = (y - row0) * sw + x;
                        if r < depth[i] {
                            depth[i] = r;
                            hit[i] = (k, [w1, w2]);
                        }
                    }
                }
            }
        });
    // Vertex normals (area-weighted), world frame.
    let mut normals = vec![Vector3::<f64>::zeros(); vertices.len()];
    for f in &surface.faces {
        let [a, b, c] = f.map(|i| vertices[i as usize]);
        let n = (b - a).cross(&(c - a));
        for i in f {
            normals[*i as usize] += n;
        }
    }
    let normals: Vec<Vector3<f32>> = normals
        .iter()
        .map(|n| n.try_normalize(1e-12).unwrap_or(Vector3::z()).cast())
        .collect();
    let world: Vec<Vector3<f32>> = vertices.iter().map(|p| p.coords.cast()).collect();
    let rot: nalgebra::Matrix3<f32> = t_world_from_camera
        .rotation
        .to_rotation_matrix()
        .into_inner()
        .cast();
    let centre: Vector3<f32> = t_world_from_camera.translation.vector.cast();
    let n = s * s;
    let mut radiance = vec![0.0f32; w * h];
    let mut cover = vec![0.0f32; w * h];
    radiance
        .par_chunks_mut(w)
        .zip(cover.par_chunks_mut(w))
        .enumerate()
        .for_each(|(v, (rad_row, cov_row))| {
            for u in 0..w {
                let (mut acc, mut on_body) = (0.0f32, 0usize);
                for k in 0..n {
                    let (dx, dy) = (k % s, k / s);
                    let i = (v * s + dy) * sw + u * s + dx;
                    let ray = rays.rays[(v * w + u) * n + k];
                    let d = rot * Vector3::new(ray[0], ray[1], ray[2]);
                    // The ground, where it is nearer than the body.
                    let ground_t = if d.z < -1e-6 {
                        -centre.z / d.z
                    } else {
                        f32::INFINITY
                    };
                    let (tri, [w1, w2]) = hit[i];
                    if tri != u32::MAX && depth[i] <= ground_t {
                        on_body += 1;
                        let f = surface.faces[tri as usize];
                        let w0 = 1.0 - w1 - w2;
                        let [a, b, c] = f.map(|j| j as usize);
                        let p = world[a] * w0 + world[b] * w1 + world[c] * w2;
                        let mut nrm = (normals[a] * w0 + normals[b] * w1 + normals[c] * w2)
                            .try_normalize(1e-9)
                            .unwrap_or(-d);
                        if nrm.dot(&d) > 0.0 {
                            nrm = -nrm;
                        }
                        let part = surface.parts[[a, b, c]
                            [(w1 > w0 && w1 >= w2) as usize + 2 * (w2 > w0 && w2 > w1) as usize]];
                        let rest =
                            surface.rest[a] * w0 + surface.rest[b] * w1 + surface.rest[c] * w2;
                        acc += scene.shade(&p, &nrm, scene.part_albedo(part, &rest));
                    } else if ground_t.is_finite() && ray != [0.0; 3] {
                        let p = centre + d * ground_t;
                        let inside = (p.x - scene.ground_centre[0]).abs() <= scene.ground_half_m
                            && (p.y - scene.ground_centre[1]).abs() <= scene.ground_half_m;
                        acc += if inside {
                            scene.shade(&p, &Vector3::z(), scene.ground_albedo(p.x, p.y))
                        } else {
                            scene.backdrop
                        };
                    } else {
                        acc += scene.backdrop;
                    }
                }
                rad_row[u] = acc / n as f32;
                cov_row[u] = on_body as f32 / n as f32;
            }
        });
    Rendered {
        radiance,
        body: cover,
    }
}

/// A seeded scene, for tests.
pub fn seeded_scene(seed: u64, hmd_start: &Vector3<f64>) -> Scene {
    Scene::random(
        &mut rand_chacha::ChaCha8Rng::seed_from_u64(seed),
        hmd_start,
        26.0,
    )
}
