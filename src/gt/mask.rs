//! Body masks at sensor resolution: the camera-frame mesh projected through the camera model
//! (Scaramuzza through its fitted inverse polynomial, <= 0.01 px) and its triangles filled at
//! pixel centres. The reference is a ray cast per pixel ([`mask_by_ray_casting`]).

use nalgebra::{Point2, Point3};

use super::visibility::BodyMesh;
use crate::camera::{Camera, CameraModel};

/// A binary image, row-major, 255 where the body is.
#[derive(Debug, Clone, PartialEq)]
pub struct Mask {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// 0 or 255 per pixel, row-major.
    pub data: Vec<u8>,
}

impl Mask {
    /// An empty (all 0) mask.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            data: vec![0; (width * height) as usize],
        }
    }

    /// Pixels set.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|v| **v != 0).count()
    }

    /// The mask as a grey image (for PNG output).
    pub fn to_image(&self) -> crate::imageio::GrayImage {
        crate::imageio::GrayImage {
            width: self.width,
            height: self.height,
            data: self.data.clone(),
        }
    }
}

fn project(camera: &Camera, p: &Point3<f64>) -> Option<Point2<f64>> {
    match camera {
        Camera::Scaramuzza(s) => s.project_fast(&p.coords),
        c => c.project(&p.coords),
    }
}

/// Rasterise the camera-frame mesh `vertices`/`faces` into a mask of the sensor's size.
/// Triangles with a vertex the model does not image are skipped.
pub fn rasterize_mask(camera: &Camera, vertices: &[Point3<f64>], faces: &[[u32; 3]]) -> Mask {
    let (w, h) = camera.image_size();
    let mut mask = Mask::new(w, h);
    let px: Vec<Option<Point2<f64>>> = vertices.iter().map(|v| project(camera, v)).collect();
    for f in faces {
        let (Some(a), Some(b), Some(c)) = (px[f[0] as usize], px[f[1] as usize], px[f[2] as usize])
        else {
            continue;
        };
        fill_triangle(&mut mask, a, b, c);
    }
    mask
}

/// Set the pixels whose centres lie inside (or on the edge of) triangle `abc`.
fn fill_triangle(mask: &mut Mask, a: Point2<f64>, b: Point2<f64>, c: Point2<f64>) {
    let area = (b - a).perp(&(c - a));
    if area.abs() < 1e-12 {
        return;
    }
    let (w, h) = (mask.width as f64, mask.height as f64);
    let x0 = a.x.min(b.x).min(c.x).ceil().max(0.0);
    let x1 = a.x.max(b.x).max(c.x).floor().min(w - 1.0);
    let y0 = a.y.min(b.y).min(c.y).ceil().max(0.0);
    let y1 = a.y.max(b.y).max(c.y).floor().min(h - 1.0);
    if x0 > x1 || y0 > y1 {
        return;
    }
    let s = area.signum();
    let edge = |p: Point2<f64>, q: Point2<f64>, r: Point2<f64>| (q - p).perp(&(r - p)) * s;
    for y in y0 as usize..=y1 as usize {
        for x in x0 as usize..=x1 as usize {
            let p = Point2::new(x as f64, y as f64);
            if edge(a, b, p) >= 0.0 && edge(b, c, p) >= 0.0 && edge(c, a, p) >= 0.0 {
                mask.data[y * mask.width as usize + x] = 255;
            }
        }
    }
}

/// The reference: one ray per pixel centre through the camera model against the mesh.
pub fn mask_by_ray_casting(camera: &Camera, mesh: &BodyMesh) -> Mask {
    let (w, h) = camera.image_size();
    let mut mask = Mask::new(w, h);
    for y in 0..h {
        for x in 0..w {
            if let Some(ray) = camera.unproject(&Point2::new(x as f64, y as f64))
                && mesh.hit_along(&ray)
            {
                mask.data[(y * w + x) as usize] = 255;
            }
        }
    }
    mask
}

/// Fraction of pixels on which two masks agree, and their intersection over union.
pub fn agreement(a: &Mask, b: &Mask) -> (f64, f64) {
    let same = a
        .data
        .iter()
        .zip(&b.data)
        .filter(|(x, y)| (**x != 0) == (**y != 0))
        .count();
    let inter = a
        .data
        .iter()
        .zip(&b.data)
        .filter(|(x, y)| **x != 0 && **y != 0)
        .count();
    let union = a
        .data
        .iter()
        .zip(&b.data)
        .filter(|(x, y)| **x != 0 || **y != 0)
        .count();
    (
        same as f64 / a.data.len() as f64,
        if union == 0 {
            1.0
        } else {
            inter as f64 / union as f64
        },
    )
}
