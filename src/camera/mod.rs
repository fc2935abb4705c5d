//! Camera models behind one trait, and the file formats they are stored in.
//!
//! Conventions (see `docs/conventions.md`): the camera frame is x right, y down,
//! z forward, in metres; a pixel is `(u, v) = (column, row)`, 0-based, with the
//! centre of the top-left pixel at `(0, 0)`.

pub mod diff;
pub mod easymocap;
pub mod formats;
pub mod pinhole;
pub mod scaramuzza;
pub mod views;

use nalgebra::{Point2, Vector3};

pub use pinhole::Pinhole;
pub use scaramuzza::Scaramuzza;

/// The longest image side hmdkit accepts, pixels, for cameras and event sensors alike: over
/// twice the width of an 8K video frame (7,680), so that every real camera fits, while a
/// corrupt or mistyped size (read from a file) is refused before a buffer of `width x height`
/// is allocated.
pub const MAX_IMAGE_SIDE: u32 = 16_384;

/// An error unless both sides of `(width, height)` are from 1 to [`MAX_IMAGE_SIDE`].
pub fn check_image_size((width, height): (u32, u32)) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=MAX_IMAGE_SIDE).contains(&width) && (1..=MAX_IMAGE_SIDE).contains(&height),
        "image size {width}x{height}: each side must be from 1 to {MAX_IMAGE_SIDE} pixels"
    );
    Ok(())
}

/// A central camera: maps camera-frame directions to pixels and back.
///
/// ```
/// use hmdkit::camera::CameraModel;
/// use nalgebra::Point2;
///
/// // The authors' headset camera (MATLAB / ocam_python JSON), 190 deg across.
/// let path = std::path::Path::new("fixtures/cameras/eventego3d-intrinsics.json");
/// let (cam, _) = hmdkit::camera::formats::read_camera(path, None)?;
/// assert_eq!(cam.image_size(), (640, 480));
/// // A pixel near the rim sees a ray beyond 90 deg off-axis (z < 0), and projects back.
/// let ray = cam.unproject(&Point2::new(5.0, 240.0)).expect("inside the image circle");
/// assert!(ray.z < 0.0);
/// let px = cam.project(&ray).expect("in the field of view");
/// assert!((px - Point2::new(5.0, 240.0)).norm() < 1e-3);
/// # Ok::<(), anyhow::Error>(())
/// ```
pub trait CameraModel: Send + Sync {
    /// Sensor size in pixels, `(width, height)`.
    fn image_size(&self) -> (u32, u32);

    /// Pixel `(u, v)` of a camera-frame point, or `None` when the model does not image it
    /// (behind a pinhole camera, or outside a fisheye's field of view).
    fn project(&self, p_cam: &Vector3<f64>) -> Option<Point2<f64>>;

    /// Unit ray in the camera frame through pixel `(u, v)`, or `None` outside the model's domain.
    fn unproject(&self, px: &Point2<f64>) -> Option<Vector3<f64>>;

    /// Whether a pixel lies inside the sensor.
    fn in_image(&self, px: &Point2<f64>) -> bool {
        let (w, h) = self.image_size();
        px.x >= -0.5 && px.y >= -0.5 && px.x <= w as f64 - 0.5 && px.y <= h as f64 - 0.5
    }
}

/// Any camera hmdkit can load from a file.
#[derive(Debug, Clone, PartialEq)]
pub enum Camera {
    /// A Scaramuzza omnidirectional model (fisheye).
    Scaramuzza(Scaramuzza),
    /// A pinhole model with OpenCV distortion.
    Pinhole(Pinhole),
}

impl Camera {
    /// The model as a trait object.
    pub fn model(&self) -> &dyn CameraModel {
        match self {
            Camera::Scaramuzza(c) => c,
            Camera::Pinhole(c) => c,
        }
    }
}

impl CameraModel for Camera {
    fn image_size(&self) -> (u32, u32) {
        self.model().image_size()
    }
    fn project(&self, p_cam: &Vector3<f64>) -> Option<Point2<f64>> {
        self.model().project(p_cam)
    }
    fn unproject(&self, px: &Point2<f64>) -> Option<Vector3<f64>> {
        self.model().unproject(px)
    }
}

/// Angle between a ray and the optical axis (+z), in radians.
pub fn off_axis_angle(ray: &Vector3<f64>) -> f64 {
    let r = (ray.x * ray.x + ray.y * ray.y).sqrt();
    r.atan2(ray.z)
}
