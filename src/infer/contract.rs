//! hmdkit's model contract (docs/model.md): the tensor names and shapes a pose model must
//! have. A recurrent model takes `lnes`, `buffer` and `key` and returns `j3d`, `buffer_out`
//! and `key_out` (plus optional `heatmaps` and `seg`); a stateless model takes `lnes` alone and
//! returns `j3d`.

use anyhow::{Result, bail};

/// `lnes` and `buffer`: `[1, 2, 192, 256]`.
pub const LNES_SHAPE: [usize; 4] = [1, 2, 192, 256];
/// `key` and `key_out` (the previous step's segmentation): `[1, 1, 48, 64]`.
pub const KEY_SHAPE: [usize; 4] = [1, 1, 48, 64];
/// `j3d`: 16 joints, metres, camera frame.
pub const J3D_SHAPE: [usize; 3] = [1, 16, 3];
/// `heatmaps`: `[1, 16, 48, 64]`.
pub const HEATMAPS_SHAPE: [usize; 4] = [1, 16, 48, 64];
/// `seg`: `[1, 1, 48, 64]`.
pub const SEG_SHAPE: [usize; 4] = [1, 1, 48, 64];

/// A tensor of a model's signature: name and shape (`None` for a symbolic dimension).
#[derive(Debug, Clone, PartialEq)]
pub struct TensorSig {
    pub name: String,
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

/// A model's inputs and outputs, in the model's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Signature {
    pub inputs: Vec<TensorSig>,
    pub outputs: Vec<TensorSig>,
}

/// Which contract a model follows, with the position of each tensor in its signature.
#[derive(Debug, Clone, PartialEq)]
pub struct Contract {
    /// Input positions of `lnes`, and of `buffer` and `key` for a recurrent model.
    pub lnes: usize,
    pub state_inputs: Option<(usize, usize)>,
    /// Output positions of `j3d`, `heatmaps` and `seg`.
    pub j3d: usize,
    pub heatmaps: Option<usize>,
    pub seg: Option<usize>,
    /// Output positions of `buffer_out` and `key_out` for a recurrent model.
    pub state_outputs: Option<(usize, usize)>,
}

impl Contract {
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
        }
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
