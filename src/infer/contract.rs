//! hmdkit's model contract (docs/model.md): the tensor names and shapes a pose model must
//! have. A recurrent model takes `lnes`, `buffer` and `key` and returns `j3d`, `buffer_out`
//! and `key_out` (plus optional `heatmaps` and `seg`); a stateless model takes `lnes` alone and
//! returns `j3d`.

use anyhow::{Result, bail};

/// `lnes` and `buffer`: `[1, 2, 192, 256]`.
pub const LNES_SHAPE: [usize; 4] = [1, 2, 192, 256];
/// `key` and `key_out` (the previous step's segmentation): `[1, 1, 48, 64]`.
pub const KEY_SHAPE: [usize; 4] = [1, 1, 48, 64];
/// `j3d`: 16 joints, metres, in the frame the model declares ([`J3dFrame`]).
pub const J3D_SHAPE: [usize; 3] = [1, 16, 3];
/// `heatmaps`: `[1, 16, 48, 64]`.
pub const HEATMAPS_SHAPE: [usize; 4] = [1, 16, 48, 64];
/// `seg`: `[1, 1, 48, 64]`.
pub const SEG_SHAPE: [usize; 4] = [1, 1, 48, 64];

/// A tensor of a model's signature: name and shape (`None` for a symbolic dimension).
#[derive(Debug, Clone, PartialEq)]
pub struct TensorSig {
    /// The tensor's name.
    pub name: String,
    /// Dimensions; `None` where symbolic.
    pub shape: Vec<Option<usize>>,
}

impl std::fmt::Display for TensorSig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let dims: Vec<String> = self
            .shape
            .iter()
            .map(|d| d.map_or("?".to_string(), |d| d.to_string()))
            .collect();
        write!(f, "{} [{}]", self.name, dims.join(","))
    }
}

/// A model's inputs and outputs, in the model's order, and the value of its
/// [`J3D_FRAME_KEY`] metadata entry, if it has one.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Signature {
    /// The model's inputs, in order.
    pub inputs: Vec<TensorSig>,
    /// The model's outputs, in order.
    pub outputs: Vec<TensorSig>,
    /// The model's declared frame of `j3d`, if any.
    pub j3d_frame: Option<String>,
}

/// The ONNX `metadata_props` key that names the frame of a model's `j3d` output.
pub const J3D_FRAME_KEY: &str = "hmdkit.j3d_frame";

/// The frame of a model's `j3d` output. hmdkit converts every pose to [`J3dFrame::Camera`]
/// as it leaves the model, so that `run`, its 2D joints, overlays, MCAP and `eval` all see
/// one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum J3dFrame {
    /// hmdkit's camera frame: x right, y down, z forward (OpenCV-like; the frame of the
    /// authors' ground truth on disk). Metadata value `camera`.
    Camera,
    /// The EventEgo3D++ training frame: x right, y up, z backward. The authors' loaders
    /// rotate the ground truth 180 deg about x before training, so a network trained with
    /// their code predicts this frame. Metadata value `eventego3d_training`; also what a
    /// model without the metadata entry is taken to output.
    Eventego3dTraining,
}

impl std::str::FromStr for J3dFrame {
    type Err = anyhow::Error;

    /// `camera` or `eventego3d_training` (or `eventego3d-training`).
    fn from_str(s: &str) -> Result<Self> {
        J3dFrame::from_metadata(Some(&s.replace('-', "_")))
            .map_err(|_| anyhow::anyhow!("{s:?}: expected camera or eventego3d-training"))
    }
}

impl J3dFrame {
    /// The frame a metadata value names; `None` (no entry) is the training frame.
    pub fn from_metadata(value: Option<&str>) -> Result<Self> {
        match value.map(str::trim) {
            None | Some("eventego3d_training") => Ok(J3dFrame::Eventego3dTraining),
            Some("camera") => Ok(J3dFrame::Camera),
            Some(other) => bail!(
                "metadata {J3D_FRAME_KEY} = {other:?}: expected \"camera\" or \"eventego3d_training\""
            ),
        }
    }

    /// The metadata value naming this frame.
    pub fn metadata_value(self) -> &'static str {
        match self {
            J3dFrame::Camera => "camera",
            J3dFrame::Eventego3dTraining => "eventego3d_training",
        }
    }

    /// Rewrite `j3d` (x, y, z per joint) from this frame into hmdkit's camera frame. The
    /// training frame is the camera frame rotated 180 deg about x, its own inverse: y and z
    /// change sign.
    pub fn to_camera(self, j3d: &mut [f32]) {
        if self == J3dFrame::Eventego3dTraining {
            for j in j3d.chunks_exact_mut(3) {
                j[1] = -j[1];
                j[2] = -j[2];
            }
        }
    }
}

/// Which contract a model follows, with the position of each tensor in its signature.
#[derive(Debug, Clone, PartialEq)]
pub struct Contract {
    /// Input positions of `lnes`, and of `buffer` and `key` for a recurrent model.
    pub lnes: usize,
    /// Input positions of `buffer` and `key`, for a recurrent model.
    pub state_inputs: Option<(usize, usize)>,
    /// Output positions of `j3d`, `heatmaps` and `seg`.
    pub j3d: usize,
    /// Output position of `heatmaps`, if the model has them.
    pub heatmaps: Option<usize>,
    /// Output position of `seg`, if the model has it.
    pub seg: Option<usize>,
    /// Output positions of `buffer_out` and `key_out` for a recurrent model.
    pub state_outputs: Option<(usize, usize)>,
    /// The frame of `j3d`, and whether the model declared it ([`J3D_FRAME_KEY`]) or it was
    /// taken as the training frame for want of a declaration.
    pub j3d_frame: J3dFrame,
    /// Whether the model declared `j3d_frame` itself.
    pub j3d_frame_declared: bool,
}

impl Contract {
    /// Whether the model takes a recurrent state (`buffer`, `key`).
    pub fn is_recurrent(&self) -> bool {
        self.state_inputs.is_some()
    }
}

fn matches(sig: &TensorSig, shape: &[usize]) -> bool {
    sig.shape.len() == shape.len()
        && sig
            .shape
            .iter()
            .zip(shape)
            .all(|(a, b)| a.is_none_or(|a| a == *b))
}

fn list(sigs: &[TensorSig]) -> String {
    if sigs.is_empty() {
        return "(none)".into();
    }
    sigs.iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(", ")
}

/// Check `sig` against the contract; the error lists what was expected and what was found.
pub fn check(sig: &Signature) -> Result<Contract> {
    let j3d_frame = J3dFrame::from_metadata(sig.j3d_frame.as_deref())?;
    let find = |sigs: &[TensorSig], name: &str, shape: &[usize]| -> Option<Option<usize>> {
        match sigs.iter().position(|s| s.name == name) {
            None => Some(None),
            Some(i) if matches(&sigs[i], shape) => Some(Some(i)),
            Some(_) => None, // present with the wrong shape
        }
    };
    let attempt = || -> Option<Contract> {
        let lnes = find(&sig.inputs, "lnes", &LNES_SHAPE)??;
        let buffer = find(&sig.inputs, "buffer", &LNES_SHAPE)?;
        let key = find(&sig.inputs, "key", &KEY_SHAPE)?;
        let state_inputs = match (buffer, key) {
            (Some(b), Some(k)) if sig.inputs.len() == 3 => Some((b, k)),
            (None, None) if sig.inputs.len() == 1 => None,
            _ => return None,
        };
        let j3d = find(&sig.outputs, "j3d", &J3D_SHAPE)??;
        let heatmaps = find(&sig.outputs, "heatmaps", &HEATMAPS_SHAPE)?;
        let seg = find(&sig.outputs, "seg", &SEG_SHAPE)?;
        let state_outputs = if state_inputs.is_some() {
            let b = find(&sig.outputs, "buffer_out", &LNES_SHAPE)??;
            let k = find(&sig.outputs, "key_out", &KEY_SHAPE)??;
            Some((b, k))
        } else {
            None
        };
        Some(Contract {
            lnes,
            state_inputs,
            j3d,
            heatmaps,
            seg,
            state_outputs,
            j3d_frame,
            j3d_frame_declared: sig.j3d_frame.is_some(),
        })
    };
    match attempt() {
        Some(c) => Ok(c),
        None => bail!(
            "the model does not follow hmdkit's model contract (docs/model.md)\n  \
             expected inputs:  lnes [1,2,192,256], buffer [1,2,192,256], key [1,1,48,64] \
             (recurrent), or lnes [1,2,192,256] alone (stateless)\n  \
             found inputs:     {}\n  \
             expected outputs: j3d [1,16,3], and buffer_out [1,2,192,256], key_out [1,1,48,64] \
             when recurrent; optional heatmaps [1,16,48,64], seg [1,1,48,64]\n  \
             found outputs:    {}",
            list(&sig.inputs),
            list(&sig.outputs)
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(name: &str, shape: &[usize]) -> TensorSig {
        TensorSig {
            name: name.into(),
            shape: shape.iter().map(|d| Some(*d)).collect(),
        }
    }

    fn recurrent() -> Signature {
        Signature {
            inputs: vec![
                t("lnes", &LNES_SHAPE),
                t("buffer", &LNES_SHAPE),
                t("key", &KEY_SHAPE),
            ],
            outputs: vec![
                t("j3d", &J3D_SHAPE),
                t("heatmaps", &HEATMAPS_SHAPE),
                t("seg", &SEG_SHAPE),
                t("buffer_out", &LNES_SHAPE),
                t("key_out", &KEY_SHAPE),
            ],
            j3d_frame: None,
        }
    }

    #[test]
    fn the_output_frame_comes_from_the_metadata_and_defaults_to_training() {
        let mut s = recurrent();
        let c = check(&s).unwrap();
        assert_eq!(c.j3d_frame, J3dFrame::Eventego3dTraining);
        assert!(!c.j3d_frame_declared);
        s.j3d_frame = Some("camera".into());
        let c = check(&s).unwrap();
        assert_eq!(
            (c.j3d_frame, c.j3d_frame_declared),
            (J3dFrame::Camera, true)
        );
        s.j3d_frame = Some("opengl".into());
        let e = check(&s).unwrap_err().to_string();
        assert!(
            e.contains("hmdkit.j3d_frame") && e.contains("opengl"),
            "{e}"
        );
        // A point 1 m in front of the camera, 0.2 m below the axis, as the training frame
        // has it (y up, z backward), comes back in front and below.
        let mut j = [0.1f32, -0.2, -1.0];
        J3dFrame::Eventego3dTraining.to_camera(&mut j);
        assert_eq!(j, [0.1, 0.2, 1.0]);
        J3dFrame::Camera.to_camera(&mut j);
        assert_eq!(j, [0.1, 0.2, 1.0]);
    }

    #[test]
    fn recurrent_and_stateless_models() {
        let c = check(&recurrent()).unwrap();
        assert_eq!(c.state_inputs, Some((1, 2)));
        assert_eq!(c.state_outputs, Some((3, 4)));
        assert_eq!((c.j3d, c.heatmaps, c.seg), (0, Some(1), Some(2)));
        let mut s = Signature {
            inputs: vec![t("lnes", &LNES_SHAPE)],
            outputs: vec![t("j3d", &J3D_SHAPE)],
            j3d_frame: None,
        };
        s.inputs[0].shape[0] = None; // a symbolic batch is fixed to 1
        let c = check(&s).unwrap();
        assert!(!c.is_recurrent());
        assert_eq!((c.heatmaps, c.seg), (None, None));
    }

    #[test]
    fn mismatches_list_expected_and_found() {
        let mut s = recurrent();
        s.inputs[0] = t("input", &[1, 2, 256, 256]);
        let e = check(&s).unwrap_err().to_string();
        assert!(e.contains("found inputs:     input [1,2,256,256]"), "{e}");
        assert!(e.contains("expected inputs:  lnes [1,2,192,256]"), "{e}");
        let mut s = recurrent();
        s.outputs[1].shape = vec![Some(1), Some(16), Some(64), Some(64)];
        assert!(check(&s).is_err());
        let mut s = recurrent();
        s.outputs.remove(4); // no key_out
        assert!(check(&s).is_err());
        let mut s = recurrent();
        s.inputs.remove(2); // buffer without key
        assert!(check(&s).is_err());
    }
}
