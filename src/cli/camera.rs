use std::path::PathBuf;

use anyhow::{Result, bail};
use nalgebra::Vector3;

use crate::camera::formats::{CameraFormat, read_camera, write_camera};
use crate::camera::views::{equirectangular, parse_point, perspective};
use crate::camera::{CameraModel, off_axis_angle};
use crate::imageio::{read_gray, remap, write_png};

#[derive(clap::Subcommand)]
pub enum Command {
    /// Convert a camera file between formats (chosen by the file names).
    #[command(
        after_help = "Examples:\n  hmdkit camera convert fixtures/cameras/eventego3d-intrinsics.json calib_results.txt\n  \
hmdkit camera convert cam.yaml matlab.json --to matlab\n\n\
Names: *.yaml/*.yml hmdkit, *.txt OCamCalib calib_results.txt, *.json MATLAB/ocam_python \
(on reading, JSON with MappingCoefficients is MATLAB fisheyeIntrinsics)."
    )]
    Convert {
        /// The camera file to read (.yaml, .txt calib_results, .json).
        input: PathBuf,
        /// The camera file to write; its extension picks the format unless --to is given.
        output: PathBuf,
        /// The input's format, when its extension does not tell.
        #[arg(long, value_enum)]
        from: Option<CameraFormat>,
        /// The output's format, when its extension does not tell.
        #[arg(long, value_enum)]
        to: Option<CameraFormat>,
    },
    /// Perspective or equirectangular view of a fisheye image through a calibration.
    #[command(
        after_help = "Examples:\n  hmdkit camera undistort --camera cam.yaml frame.png -o persp.png --fov 110\n  \
hmdkit camera undistort --camera cam.yaml frame.png -o pano.png --view equirect --fov 190 --vfov 150"
    )]
    Undistort {
        /// The fisheye camera (any format `camera convert` reads).
        #[arg(long)]
        camera: PathBuf,
        /// The fisheye image.
        image: PathBuf,
        /// The view to write (PNG).
        #[arg(short, long)]
        out: PathBuf,
        /// `perspective` (a pinhole view) or `equirect` (a panorama of the whole field).
        #[arg(long, value_enum, default_value = "perspective")]
        view: ViewKind,
        /// Horizontal field of view, degrees.
        #[arg(long, default_value_t = 110.0)]
        fov: f64,
        /// Vertical field of view of an equirectangular view, degrees.
        #[arg(long, default_value_t = 150.0)]
        vfov: f64,
        /// Output width (default: the input's).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=crate::camera::MAX_IMAGE_SIDE as i64))]
        width: Option<u32>,
        /// Output height (default: the input's).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=crate::camera::MAX_IMAGE_SIDE as i64))]
        height: Option<u32>,
        /// Look direction of a perspective view: yaw right, pitch down, degrees.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        yaw: f64,
        /// Pitch down of a perspective view, degrees.
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        pitch: f64,
    },
    /// Project camera-frame points (metres, x right, y down, z forward) to pixels.
    #[command(
        after_help = "Example:\n  hmdkit camera project --camera cam.yaml 0.1,0.2,1.0 1,0,-0.05"
    )]
    Project {
        /// The camera (any format `camera convert` reads).
        #[arg(long)]
        camera: PathBuf,
        /// Points as X,Y,Z.
        #[arg(required = true, allow_hyphen_values = true)]
        points: Vec<String>,
    },
    /// Unit rays of pixels (u = column, v = row, 0-based).
    #[command(
        after_help = "Example:\n  hmdkit camera unproject --camera cam.yaml 320,240 600.5,230"
    )]
    Unproject {
        /// The camera (any format `camera convert` reads).
        #[arg(long)]
        camera: PathBuf,
        /// Pixels as U,V.
        #[arg(required = true, allow_hyphen_values = true)]
        pixels: Vec<String>,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum ViewKind {
    Perspective,
    Equirect,
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Convert {
            input,
            output,
            from,
            to,
        } => {
            let (cam, meta) = read_camera(&input, from)?;
            write_camera(&output, &cam, &meta, to)?;
            println!("wrote {}", output.display());
        }
        Command::Undistort {
            camera,
            image,
            out,
            view,
            fov,
            vfov,
            width,
            height,
            yaw,
            pitch,
        } => {
            let (cam, _) = read_camera(&camera, None)?;
            let img = read_gray(&image)?;
            if (img.width, img.height) != cam.image_size() {
                bail!(
                    "{}: image is {}x{} but the camera {} is {}x{}",
                    image.display(),
                    img.width,
                    img.height,
                    camera.display(),
                    cam.image_size().0,
                    cam.image_size().1
                );
            }
            let (w, h) = (width.unwrap_or(img.width), height.unwrap_or(img.height));
            let map = match view {
                ViewKind::Perspective => {
                    if !(fov > 0.0 && fov < 179.0) {
                        bail!("--fov {fov}: a perspective view needs 0 < fov < 179 deg");
                    }
                    perspective(&cam, w, h, fov, yaw, pitch)
                }
                ViewKind::Equirect => equirectangular(&cam, w, h, fov, vfov),
            };
            write_png(&out, &remap(&img, &map)?)?;
            println!("wrote {}", out.display());
        }
        Command::Project { camera, points } => {
            let (cam, _) = read_camera(&camera, None)?;
            for s in points {
                let v: Vec<f64> = s
                    .split(',')
                    .map(|t| t.trim().parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| anyhow::anyhow!("'{s}' is not X,Y,Z"))?;
                if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
                    bail!("'{s}' is not X,Y,Z");
                }
                let p = Vector3::new(v[0], v[1], v[2]);
                match cam.project(&p) {
                    Some(px) => println!(
                        "{s} -> {:.6},{:.6}  ({:.3} deg off-axis{})",
                        px.x,
                        px.y,
                        off_axis_angle(&p).to_degrees(),
                        if cam.in_image(&px) {
                            ""
                        } else {
                            ", outside the image"
                        }
                    ),
                    None => println!("{s} -> not imaged"),
                }
            }
        }
        Command::Unproject { camera, pixels } => {
            let (cam, _) = read_camera(&camera, None)?;
            for s in pixels {
                let Some(px) = parse_point(&s) else {
                    bail!("'{s}' is not U,V")
                };
                match cam.unproject(&px) {
                    Some(r) => println!(
                        "{s} -> {:.9},{:.9},{:.9}  ({:.3} deg off-axis)",
                        r.x,
                        r.y,
                        r.z,
                        off_axis_angle(&r).to_degrees()
                    ),
                    None => println!("{s} -> outside the model's domain"),
                }
            }
        }
    }
    Ok(())
}
