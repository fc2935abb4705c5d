//! Camera files: OCamCalib `calib_results.txt`, the MATLAB/ocam_python JSON, MATLAB
//! `fisheyeIntrinsics` fields (JSON), and hmdkit's own YAML. See `docs/formats.md`.

use std::path::Path;

use anyhow::{Context, Result, bail, ensure};

use super::MAX_IMAGE_SIDE;
use crate::error::FileError;
use serde::{Deserialize, Serialize};

use super::{Camera, Pinhole, Scaramuzza};

/// A camera file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CameraFormat {
    /// hmdkit's YAML (`*.yaml`, `*.yml`).
    Hmdkit,
    /// OCamCalib's `calib_results.txt` (`*.txt`).
    Ocamcalib,
    /// The MATLAB / ocam_python JSON of the EventEgo3D++ release (`*.json`; 1-based centre).
    OcamJson,
    /// MATLAB `fisheyeIntrinsics` properties as JSON (1-based `DistortionCenter`).
    Matlab,
}

impl CameraFormat {
    /// The format a file name implies (for JSON on reading, the keys decide between
    /// [`CameraFormat::OcamJson`] and [`CameraFormat::Matlab`]).
    pub fn from_path(path: &Path) -> Result<Self, FileError> {
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_ascii_lowercase();
        Ok(match ext.as_str() {
            "yaml" | "yml" => CameraFormat::Hmdkit,
            "txt" => CameraFormat::Ocamcalib,
            "json" => CameraFormat::OcamJson,
            _ => {
                return Err(FileError::UnknownType {
                    path: path.to_path_buf(),
                    what: "camera",
                    hint: "cannot tell the camera format from the name (use .yaml, .txt, .json, or --from/--to)",
                });
            }
        })
    }
}

/// Optional extras stored in an hmdkit camera file.
#[derive(Debug, Clone, Default)]
pub struct CameraMeta {
    /// Fit statistics of a calibration.
    pub fit: Option<serde_yaml_ng::Value>,
    /// Where the file came from.
    pub provenance: Option<Provenance>,
}

/// Where a camera file came from.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Provenance {
    /// Tool and version that wrote the file.
    pub tool: String,
    /// What it was made from (command, input folder, source file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

impl Provenance {
    /// This build of hmdkit, with a source description.
    pub fn hmdkit(source: impl Into<String>) -> Self {
        Self {
            tool: format!("hmdkit {}", env!("CARGO_PKG_VERSION")),
            source: Some(source.into()),
        }
    }
}

const CONVENTION: &str = "camera frame x right, y down, z forward (metres); pixel (u, v) = (column, row), 0-based; \
scaramuzza: s = inv([[c, d], [e, 1]]) * ((u, v) - centre), ray = (s, f(|s|)), f ascending with a1 = 0 and a0 > 0; \
inv_poly: rho(theta), theta = atan2(z, sqrt(x^2 + y^2))";

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct HmdkitFile {
    model: String,
    #[serde(default)]
    convention: Option<String>,
    image_size: ImageSize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    scaramuzza: Option<ScaramuzzaYaml>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pinhole: Option<PinholeYaml>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    fit: Option<serde_yaml_ng::Value>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    provenance: Option<Provenance>,
}

#[derive(Debug, Serialize, Deserialize)]
struct ImageSize {
    width: u32,
    height: u32,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ScaramuzzaYaml {
    centre: [f64; 2],
    stretch: Stretch,
    poly: Vec<f64>,
    #[serde(default)]
    inv_poly: Vec<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
struct Stretch {
    c: f64,
    d: f64,
    e: f64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct PinholeYaml {
    focal: [f64; 2],
    principal: [f64; 2],
    dist: [f64; 5],
}

#[derive(Debug, Serialize, Deserialize)]
struct OcamJson {
    #[serde(rename = "_about", default, skip_serializing_if = "Option::is_none")]
    about: Option<String>,
    width: u32,
    height: u32,
    pol: Vec<f64>,
    xc: f64,
    yc: f64,
    c: f64,
    d: f64,
    e: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shift_cx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shift_cy: Option<f64>,
    #[serde(default)]
    invpol: Vec<f64>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(rename_all = "PascalCase")]
struct MatlabJson {
    mapping_coefficients: Vec<f64>,
    distortion_center: [f64; 2],
    stretch_matrix: [[f64; 2]; 2],
    /// `[rows, columns]`.
    image_size: [u32; 2],
}

/// Read a camera file; `format` overrides what the file name implies.
pub fn read_camera(
    path: &Path,
    format: Option<CameraFormat>,
) -> Result<(Camera, CameraMeta), FileError> {
    let text = crate::error::read_text(path)?;
    let format = match format {
        Some(f) => f,
        None => CameraFormat::from_path(path)?,
    };
    parse_camera(&text, format)
        .map_err(|e| FileError::invalid(path, format!("not a valid {format:?} camera file"), e))
}

/// Parse camera text in a given format.
pub fn parse_camera(text: &str, format: CameraFormat) -> Result<(Camera, CameraMeta)> {
    match format {
        CameraFormat::Hmdkit => parse_hmdkit(text),
        CameraFormat::Ocamcalib => Ok((
            Camera::Scaramuzza(parse_ocamcalib(text)?),
            CameraMeta::default(),
        )),
        CameraFormat::OcamJson | CameraFormat::Matlab => {
            let value: serde_json::Value = serde_json::from_str(text).context("invalid JSON")?;
            let cam = if value.get("MappingCoefficients").is_some() {
                from_matlab(serde_json::from_value(value)?)?
            } else {
                from_ocam_json(serde_json::from_value(value)?)?
            };
            Ok((Camera::Scaramuzza(cam), CameraMeta::default()))
        }
    }
}

/// Write a camera file atomically; `format` overrides what the file name implies.
pub fn write_camera(
    path: &Path,
    camera: &Camera,
    meta: &CameraMeta,
    format: Option<CameraFormat>,
) -> Result<()> {
    let format = match format {
        Some(f) => f,
        None => CameraFormat::from_path(path)?,
    };
    let text = format_camera(camera, meta, format)?;
    crate::util::write_atomic(path, text.as_bytes())
}

/// Camera text in a given format.
pub fn format_camera(camera: &Camera, meta: &CameraMeta, format: CameraFormat) -> Result<String> {
    match (format, camera) {
        (CameraFormat::Hmdkit, _) => to_hmdkit(camera, meta),
        (CameraFormat::Ocamcalib, Camera::Scaramuzza(c)) => Ok(to_ocamcalib(c)),
        (CameraFormat::OcamJson, Camera::Scaramuzza(c)) => {
            Ok(serde_json::to_string_pretty(&to_ocam_json(c))? + "\n")
        }
        (CameraFormat::Matlab, Camera::Scaramuzza(c)) => {
            Ok(serde_json::to_string_pretty(&to_matlab(c)?)? + "\n")
        }
        (f, Camera::Pinhole(_)) => {
            bail!("a pinhole camera cannot be written as {f:?}; use hmdkit YAML")
        }
    }
}

fn parse_hmdkit(text: &str) -> Result<(Camera, CameraMeta)> {
    let f: HmdkitFile = serde_yaml_ng::from_str(text).context("invalid hmdkit camera YAML")?;
    let (w, h) = (f.image_size.width, f.image_size.height);
    let cam = match (f.model.as_str(), f.scaramuzza, f.pinhole) {
        ("scaramuzza", Some(s), _) => Camera::Scaramuzza(if s.inv_poly.is_empty() {
            Scaramuzza::new(
                w,
                h,
                s.centre,
                [s.stretch.c, s.stretch.d, s.stretch.e],
                s.poly,
            )?
        } else {
            Scaramuzza::with_inverse(
                w,
                h,
                s.centre,
                [s.stretch.c, s.stretch.d, s.stretch.e],
                s.poly,
                s.inv_poly,
            )?
        }),
        ("pinhole", _, Some(p)) => {
            Camera::Pinhole(Pinhole::new(w, h, p.focal, p.principal, p.dist)?)
        }
        (m, _, _) => bail!("model '{m}' needs a matching 'scaramuzza:' or 'pinhole:' section"),
    };
    Ok((
        cam,
        CameraMeta {
            fit: f.fit,
            provenance: f.provenance,
        },
    ))
}

fn to_hmdkit(camera: &Camera, meta: &CameraMeta) -> Result<String> {
    let (width, height) = crate::camera::CameraModel::image_size(camera);
    let mut f = HmdkitFile {
        model: String::new(),
        convention: Some(CONVENTION.to_string()),
        image_size: ImageSize { width, height },
        scaramuzza: None,
        pinhole: None,
        fit: meta.fit.clone(),
        provenance: meta.provenance.clone(),
    };
    match camera {
        Camera::Scaramuzza(c) => {
            f.model = "scaramuzza".into();
            f.scaramuzza = Some(ScaramuzzaYaml {
                centre: c.centre,
                stretch: Stretch {
                    c: c.stretch[0],
                    d: c.stretch[1],
                    e: c.stretch[2],
                },
                poly: c.poly.clone(),
                inv_poly: c.inv_poly.clone(),
            });
        }
        Camera::Pinhole(p) => {
            f.model = "pinhole".into();
            f.pinhole = Some(PinholeYaml {
                focal: p.focal,
                principal: p.principal,
                dist: p.dist,
            });
        }
    }
    Ok(serde_yaml_ng::to_string(&f)?)
}

/// The JSON's `xc`/`yc` are MATLAB's 1-based `DistortionCenter`: ocam_python's
/// `convert_matlab_to_intrincis` copies them from `fisheyeIntrinsics` unchanged. hmdkit's
/// centre is 0-based, so reading subtracts 1 and writing adds it back.
fn from_ocam_json(j: OcamJson) -> Result<Scaramuzza> {
    ensure!(j.pol.len() >= 2, "'pol' needs at least two coefficients");
    Scaramuzza::with_inverse(
        j.width,
        j.height,
        [j.xc - 1.0, j.yc - 1.0],
        [j.c, j.d, j.e],
        j.pol,
        j.invpol,
    )
}

fn to_ocam_json(c: &Scaramuzza) -> OcamJson {
    OcamJson {
        about: Some(
            "Scaramuzza intrinsics written by hmdkit (xc = column, yc = row, 1-based as MATLAB's DistortionCenter; \
             pol ascending with a1 = 0; invpol ascending in theta = atan(z / sqrt(x^2 + y^2)))"
                .into(),
        ),
        width: c.width,
        height: c.height,
        pol: c.poly.clone(),
        xc: c.centre[0] + 1.0,
        yc: c.centre[1] + 1.0,
        c: c.stretch[0],
        d: c.stretch[1],
        e: c.stretch[2],
        // As in the authors' file: the 1-based centre minus half the size.
        shift_cx: Some(c.centre[0] + 1.0 - c.width as f64 / 2.0),
        shift_cy: Some(c.centre[1] + 1.0 - c.height as f64 / 2.0),
        invpol: c.inv_poly.clone(),
    }
}

fn from_matlab(m: MatlabJson) -> Result<Scaramuzza> {
    ensure!(
        !m.mapping_coefficients.is_empty(),
        "MappingCoefficients is empty"
    );
    ensure!(
        (m.stretch_matrix[1][1] - 1.0).abs() < 1e-12,
        "StretchMatrix must be [c d; e 1], got bottom-right {}",
        m.stretch_matrix[1][1]
    );
    let mut poly = vec![m.mapping_coefficients[0], 0.0];
    poly.extend_from_slice(&m.mapping_coefficients[1..]);
    let [rows, cols] = m.image_size;
    let s = m.stretch_matrix;
    Scaramuzza::new(
        cols,
        rows,
        [m.distortion_center[0] - 1.0, m.distortion_center[1] - 1.0],
        [s[0][0], s[0][1], s[1][0]],
        poly,
    )
}

fn to_matlab(c: &Scaramuzza) -> Result<MatlabJson> {
    let mut coeffs = vec![c.poly[0]];
    coeffs.extend_from_slice(&c.poly[2..]);
    Ok(MatlabJson {
        mapping_coefficients: coeffs,
        distortion_center: [c.centre[0] + 1.0, c.centre[1] + 1.0],
        stretch_matrix: [[c.stretch[0], c.stretch[1]], [c.stretch[2], 1.0]],
        image_size: [c.height, c.width],
    })
}

/// OCamCalib's frame is rows first with the scene at −z; its stretch `(c, d, e)` acts on
/// `(row, column)`. Rescaling the sensor plane by `c` keeps the conversion exact for any stretch.
fn to_ocamcalib(cam: &Scaramuzza) -> String {
    let [c, d, e] = cam.stretch;
    let (ct, dt, et) = (1.0 / c, e / c, d / c);
    let ss: Vec<f64> = cam
        .poly
        .iter()
        .enumerate()
        .map(|(k, a)| -a * c.powi(1 - k as i32) + 0.0)
        .collect();
    let inv: Vec<f64> = cam
        .inv_poly
        .iter()
        .enumerate()
        .map(|(k, a)| a * c * if k % 2 == 0 { 1.0 } else { -1.0 })
        .collect();
    let join = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:e}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world\n\n\
         {} {}\n\n\
         #polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam\n\n\
         {} {}\n\n\
         #center: \"row\" and \"column\", starting from 0 (C convention)\n\n\
         {:e} {:e}\n\n\
         #affine parameters \"c\", \"d\", \"e\"\n\n\
         {:e} {:e} {:e}\n\n\
         #image size: \"height\" and \"width\"\n\n\
         {} {}\n\n",
        ss.len(),
        join(&ss),
        inv.len(),
        join(&inv),
        cam.centre[1],
        cam.centre[0],
        ct,
        dt,
        et,
        cam.height,
        cam.width
    )
}

fn parse_ocamcalib(text: &str) -> Result<Scaramuzza> {
    let rows: Vec<Vec<&str>> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| l.split_whitespace().collect())
        .collect();
    const NAMES: [&str; 5] = [
        "the direct polynomial",
        "the inverse polynomial",
        "the centre (row, column)",
        "the affine parameters (c, d, e)",
        "the image size (height, width)",
    ];
    if rows.len() < NAMES.len() {
        bail!("truncated: missing {}", NAMES[rows.len()..].join(", "));
    }
    let nums = |i: usize| -> Result<Vec<f64>> {
        rows[i]
            .iter()
            .map(|t| {
                t.parse::<f64>()
                    .with_context(|| format!("{}: '{t}' is not a number", NAMES[i]))
            })
            .collect()
    };
    let counted = |i: usize| -> Result<Vec<f64>> {
        let v = nums(i)?;
        let n = v.first().copied().unwrap_or(0.0);
        ensure!(
            n >= 1.0 && n.fract() == 0.0,
            "{}: first value must be the coefficient count",
            NAMES[i]
        );
        // `n` may be any huge whole number: compare without adding to it.
        let n = n as usize;
        ensure!(
            v.len() - 1 == n,
            "truncated: {} announces {n} coefficients but has {}",
            NAMES[i],
            v.len() - 1
        );
        Ok(v[1..].to_vec())
    };
    let ss = counted(0)?;
    let inv_t = counted(1)?;
    let centre = nums(2)?;
    let aff = nums(3)?;
    let size = nums(4)?;
    ensure!(centre.len() == 2, "{} needs 2 values", NAMES[2]);
    ensure!(aff.len() == 3, "{} needs 3 values", NAMES[3]);
    ensure!(
        size.len() == 2
            && size
                .iter()
                .all(|s| (1.0..=MAX_IMAGE_SIDE as f64).contains(s) && s.fract() == 0.0),
        "{} needs 2 integers from 1 to {MAX_IMAGE_SIDE}",
        NAMES[4]
    );
    ensure!(
        ss.first().is_some_and(|a| *a < 0.0),
        "a0 must be negative in OCamCalib's convention (scene at -z)"
    );
    let (ct, dt, et) = (aff[0], aff[1], aff[2]);
    ensure!(ct != 0.0, "affine parameter c must not be 0");
    let poly: Vec<f64> = ss
        .iter()
        .enumerate()
        .map(|(k, s)| -s * ct.powi(1 - k as i32))
        .collect();
    let inv: Vec<f64> = inv_t
        .iter()
        .enumerate()
        .map(|(k, a)| a / ct * if k % 2 == 0 { 1.0 } else { -1.0 })
        .collect();
    Scaramuzza::with_inverse(
        size[1] as u32,
        size[0] as u32,
        [centre[1], centre[0]],
        [1.0 / ct, et / ct, dt / ct],
        poly,
        inv,
    )
}
