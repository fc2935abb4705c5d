//! The optional onnxruntime backend (`--features ort`): the `ort` crate with `load-dynamic`,
//! loading the shared library named by `ORT_DYLIB_PATH` (PyPI's onnxruntime ships one as
//! `onnxruntime/capi/libonnxruntime.so.*`).

use std::borrow::Cow;
use std::path::Path;

use anyhow::{Result, anyhow};
use ort::session::{Session, SessionInputValue, builder::GraphOptimizationLevel};
use ort::value::Tensor;

use super::contract::{self, Contract, Signature, TensorSig};
use super::{Backend, StepInput, StepOutput};
use crate::error::FileError;

/// A model loaded into an onnxruntime session.
pub struct OrtModel {
    session: Session,
    contract: Contract,
    input_names: Vec<String>,
    output_names: Vec<String>,
}

/// The process's one onnxruntime environment (onnxruntime allows one per process), loaded
/// from `ORT_DYLIB_PATH` on first use.
fn environment() -> Result<&'static ort::environment::Environment> {
    static ENV: std::sync::OnceLock<std::result::Result<ort::environment::Environment, String>> =
        std::sync::OnceLock::new();
    ENV.get_or_init(|| {
        let lib = std::env::var_os("ORT_DYLIB_PATH").ok_or_else(|| {
            "the ort backend needs ORT_DYLIB_PATH: the path of libonnxruntime.so \
             (pip install onnxruntime ships it as onnxruntime/capi/libonnxruntime.so.*)"
                .to_string()
        })?;
        ort::init_from(&lib)
            .map_err(|e| format!("{}: cannot load onnxruntime: {e}", lib.to_string_lossy()))?
            .build()
            .map_err(|e| format!("onnxruntime: {e}"))
    })
    .as_ref()
    .map_err(|e| anyhow!("{e}"))
}

fn sig_of(outlets: &[ort::value::Outlet]) -> Vec<TensorSig> {
    outlets
        .iter()
        .map(|o| TensorSig {
            name: o.name().to_string(),
            shape: o
                .dtype()
                .tensor_shape()
                .map(|s| s.iter().map(|d| (*d > 0).then_some(*d as usize)).collect())
                .unwrap_or_default(),
        })
        .collect()
}

fn runtime(e: impl std::fmt::Display) -> OrtLoadError {
    OrtLoadError::Runtime(format!("onnxruntime: {e}"))
}

/// Why [`OrtModel::load`] failed: onnxruntime itself is missing (no file is at fault), or
/// the model file is.
#[derive(Debug, thiserror::Error)]
pub enum OrtLoadError {
    /// `ORT_DYLIB_PATH` is unset, or the library it names cannot be loaded.
    #[error("{0}")]
    Runtime(String),
    /// The model file cannot be read, is not ONNX, is outside the contract, or onnxruntime
    /// rejects it.
    #[error(transparent)]
    File(#[from] FileError),
}

impl OrtModel {
    /// Load `path` with `threads` intra-op threads and check it against the contract.
    pub fn load(path: &Path, threads: usize) -> std::result::Result<Self, OrtLoadError> {
        // The metadata is read from the file itself, as the tract backend reads it, so that
        // both engines take a model's output frame the same way.
        let proto = super::tract::read_onnx(path)?;
        let env = environment().map_err(|e| OrtLoadError::Runtime(format!("{e:#}")))?;
        let session = Session::builder(env)
            .map_err(runtime)?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(runtime)?
            .with_intra_threads(threads)
            .map_err(runtime)?
            .commit_from_file(path)
            .map_err(|e| {
                FileError::invalid(path, "onnxruntime cannot load the model", e.to_string())
            })?;
        let malformed = |e| FileError::malformed(path, e);
        let sig = Signature {
            inputs: sig_of(session.inputs()),
            outputs: sig_of(session.outputs()),
            j3d_frame: super::tract::onnx_signature(&proto)
                .map_err(malformed)?
                .j3d_frame,
        };
        let contract = contract::check(&sig).map_err(malformed)?;
        Ok(Self {
            input_names: sig.inputs.iter().map(|s| s.name.clone()).collect(),
            output_names: sig.outputs.iter().map(|s| s.name.clone()).collect(),
            session,
            contract,
        })
    }
}

impl Backend for OrtModel {
    fn contract(&self) -> &Contract {
        &self.contract
    }

    fn name(&self) -> &'static str {
        "onnxruntime"
    }

    fn step(&mut self, input: StepInput) -> Result<StepOutput> {
        let c = self.contract.clone();
        let tensor = |shape: &[usize], data: &[f32]| -> Result<SessionInputValue<'static>> {
            anyhow::ensure!(
                data.len() == shape.iter().product::<usize>(),
                "an input of {} values for shape {shape:?}",
                data.len()
            );
            let t = Tensor::from_array((shape.to_vec(), data.to_vec()))
                .map_err(|e| anyhow!("onnxruntime: {e}"))?;
            Ok(t.into())
        };
        let mut inputs: Vec<(Cow<'static, str>, SessionInputValue<'static>)> = Vec::new();
        inputs.push((
            self.input_names[c.lnes].clone().into(),
            tensor(&contract::LNES_SHAPE, input.lnes)?,
        ));
        if let (Some((b, k)), Some((buffer, key))) = (c.state_inputs, input.state) {
            inputs.push((
                self.input_names[b].clone().into(),
                tensor(&contract::LNES_SHAPE, buffer)?,
            ));
            inputs.push((
                self.input_names[k].clone().into(),
                tensor(&contract::KEY_SHAPE, key)?,
            ));
        }
        let names = self.output_names.clone();
        let out = self
            .session
            .run(inputs)
            .map_err(|e| anyhow!("onnxruntime: {e}"))?;
        let get = |i: usize| -> Result<Vec<f32>> {
            let (_, d) = out[names[i].as_str()]
                .try_extract_tensor::<f32>()
                .map_err(|e| anyhow!("onnxruntime: {e}"))?;
            Ok(d.to_vec())
        };
        StepOutput::from_outputs(&c, get)
    }
}
