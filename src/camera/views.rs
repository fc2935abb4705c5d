//! Virtual views of a fisheye image: perspective and equirectangular look-up maps.
//!
//! A map gives, for each output pixel, the source pixel `(u, v)` to sample (NaN where the
//! camera does not see that direction). `crate::imageio::remap` applies it.

use nalgebra::{Point2, Rotation3, Vector3};

use super::CameraModel;

/// Per-output-pixel source coordinates, row-major, `width * height` entries.
pub struct ViewMap {
    /// Output width, pixels.
    pub width: u32,
    /// Output height, pixels.
    pub height: u32,
    /// Source pixel `(x, y)` of each output pixel; NaN where nothing is imaged.
    pub src: Vec<[f32; 2]>,
}

fn build(
    width: u32,
    height: u32,
    cam: &dyn CameraModel,
    ray_of: impl Fn(f64, f64) -> Vector3<f64> + Sync,
) -> ViewMap {
    use rayon::prelude::*;
    let src = (0..width as usize * height as usize)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % width as usize) as f64, (i / width as usize) as f64);
            match cam.project(&ray_of(x, y)) {
                Some(p) if cam.in_image(&p) => [p.x as f32, p.y as f32],
                _ => [f32::NAN, f32::NAN],
            }
        })
        .collect();
    ViewMap { width, height, src }
}

/// A pinhole view with horizontal field of view `hfov_deg`, looking along the camera axis
/// turned by `yaw_deg` (about y, positive to the right) and `pitch_deg` (about x, positive down).
pub fn perspective(
    cam: &dyn CameraModel,
    width: u32,
    height: u32,
    hfov_deg: f64,
    yaw_deg: f64,
    pitch_deg: f64,
) -> ViewMap {
    let f = 0.5 * width as f64 / (0.5 * hfov_deg.to_radians()).tan();
    let (cx, cy) = (0.5 * (width as f64 - 1.0), 0.5 * (height as f64 - 1.0));
    let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw_deg.to_radians())
        * Rotation3::from_axis_angle(&Vector3::x_axis(), -pitch_deg.to_radians());
    build(width, height, cam, move |x, y| {
        rot * Vector3::new((x - cx) / f, (y - cy) / f, 1.0)
    })
}

/// A square pinhole view looking along a ray of the camera: the perspective view
/// [`perspective`] makes, placed by its direction instead of by angles, with the way back from
/// its pixels to the fisheye's.
#[derive(Debug, Clone, Copy)]
pub struct PinholeLook {
    /// Camera-from-view rotation: the view's z axis is the look ray.
    pub rot_camera_from_view: Rotation3<f64>,
    /// Focal length of the view, pixels.
    pub f_px: f64,
    /// Width and height of the view, pixels.
    pub size: u32,
}

impl PinholeLook {
    /// A `size x size` view along `ray` with the full field `fov_deg` across; no roll (the
    /// view's x axis stays in the camera's x-z plane), so the view is not mirrored and a grid's
    /// turning sense is the fisheye image's.
    pub fn along(ray: &Vector3<f64>, fov_deg: f64, size: u32) -> Self {
        let d = ray.normalize();
        let yaw = d.x.atan2(d.z);
        let pitch = d.y.clamp(-1.0, 1.0).asin();
        let rot_camera_from_view = Rotation3::from_axis_angle(&Vector3::y_axis(), yaw)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), -pitch);
        Self {
            rot_camera_from_view,
            f_px: 0.5 * size as f64 / (0.5 * fov_deg.to_radians()).tan(),
            size,
        }
    }

    /// The camera-frame ray through view pixel `p`.
    pub fn ray(&self, p: &Point2<f64>) -> Vector3<f64> {
        let c = 0.5 * (self.size as f64 - 1.0);
        self.rot_camera_from_view * Vector3::new((p.x - c) / self.f_px, (p.y - c) / self.f_px, 1.0)
    }

    /// The fisheye pixel that view pixel `p` shows, through `cam`.
    pub fn to_camera_px(&self, cam: &dyn CameraModel, p: &Point2<f64>) -> Option<Point2<f64>> {
        cam.project(&self.ray(p))
    }

    /// The look-up map of the view through `cam` ([`crate::imageio::remap`] applies it).
    pub fn map(&self, cam: &dyn CameraModel) -> ViewMap {
        let me = *self;
        build(self.size, self.size, cam, move |x, y| {
            me.ray(&Point2::new(x, y))
        })
    }
}

/// An equirectangular view: longitude (to the right) over `±hfov/2`, latitude (down) over
/// `±vfov/2`, centred on the optical axis.
pub fn equirectangular(
    cam: &dyn CameraModel,
    width: u32,
    height: u32,
    hfov_deg: f64,
    vfov_deg: f64,
) -> ViewMap {
    let (hl, vl) = (0.5 * hfov_deg.to_radians(), 0.5 * vfov_deg.to_radians());
    build(width, height, cam, move |x, y| {
        let lon = -hl + 2.0 * hl * (x + 0.5) / width as f64;
        let lat = -vl + 2.0 * vl * (y + 0.5) / height as f64;
        Vector3::new(lat.cos() * lon.sin(), lat.sin(), lat.cos() * lon.cos())
    })
}

/// Pixel positions of `(u, v)` points for the CLI's `project`/`unproject`.
pub fn parse_point(s: &str) -> Option<Point2<f64>> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse().ok())
        .collect::<Option<_>>()?;
    (v.len() == 2).then(|| Point2::new(v[0], v[1]))
}
