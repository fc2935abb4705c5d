//! The default backend: ONNX models through tract-onnx (pure Rust).

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use tract_onnx::pb;
use tract_onnx::prelude::*;

use super::contract::{self, Contract, Signature, TensorSig};
use super::{Backend, StepInput, StepOutput};

/// A loaded, optimised model with its reusable run state.
pub struct TractModel {
    state: TypedSimpleState,
    contract: Contract,
    input_shapes: Vec<Vec<usize>>,
}

fn tensor_sigs(values: &[pb::ValueInfoProto], skip: &[&str]) -> Vec<TensorSig> {
    use pb::tensor_shape_proto::dimension::Value;
    values
        .iter()
        .filter(|v| !skip.contains(&v.name.as_str()))
        .map(|v| {
            let shape = match v.r#type.as_ref().and_then(|t| t.value.as_ref()) {
                Some(pb::type_proto::Value::TensorType(t)) => t
                    .shape
                    .as_ref()
                    .map(|s| {
                        s.dim
                            .iter()
                            .map(|d| match d.value {
                                Some(Value::DimValue(n)) if n > 0 => Some(n as usize),
                                _ => None,
                            })
                            .collect()
                    })
                    .unwrap_or_default(),
                None => Vec::new(),
            };
            TensorSig {
                name: v.name.clone(),
                shape,
            }
        })
        .collect()
}

/// The signature an ONNX file declares (initialisers listed as inputs are left out).
pub fn onnx_signature(proto: &pb::ModelProto) -> Result<Signature> {
    let graph = proto
        .graph
        .as_ref()
        .context("the ONNX file holds no graph")?;
    let inits: Vec<&str> = graph.initializer.iter().map(|t| t.name.as_str()).collect();
    Ok(Signature {
        inputs: tensor_sigs(&graph.input, &inits),
        outputs: tensor_sigs(&graph.output, &[]),
    })
}

impl TractModel {
    /// Load `path`, check it against the contract and optimise it for the contract's shapes.
    pub fn load(path: &Path) -> Result<Self> {
        let what = || format!("{}", path.display());
        let onnx = tract_onnx::onnx();
        let proto = onnx
            .proto_model_for_path(path)
            .map_err(|e| anyhow!("{e:?}"))
            .with_context(|| format!("{}: not a readable ONNX model", what()))?;
        let sig = onnx_signature(&proto).with_context(what)?;
        let contract = contract::check(&sig).with_context(what)?;
        let dir = path.parent().and_then(|p| p.to_str());
        let parsed = onnx
            .parse(&proto, dir)
            .map_err(|e| anyhow!("{e:?}"))
            .with_context(|| format!("{}: tract cannot load the model", what()))?;
        let mut model = parsed.model;
        let mut input_shapes = vec![Vec::new(); sig.inputs.len()];
        input_shapes[contract.lnes] = contract::LNES_SHAPE.to_vec();
        if let Some((b, k)) = contract.state_inputs {
            input_shapes[b] = contract::LNES_SHAPE.to_vec();
            input_shapes[k] = contract::KEY_SHAPE.to_vec();
        }
        for (i, shape) in input_shapes.iter().enumerate() {
            model = model
                .with_input_fact(i, f32::fact(shape).into())
                .map_err(|e| anyhow!("{e:?}"))?;
        }
        let plan = model
            .into_optimized()
            .and_then(|m| m.into_runnable())
            .map_err(|e| anyhow!("{e:?}"))
            .with_context(|| format!("{}: tract cannot optimise the model", what()))?;
        let state = plan.spawn().map_err(|e| anyhow!("{e:?}"))?;
        Ok(Self {
            state,
            contract,
            input_shapes,
        })
    }
}

fn to_vec(v: &TValue) -> Result<Vec<f32>> {
    let view = v
        .to_plain_array_view::<f32>()
        .map_err(|e| anyhow!("{e:?}"))?;
    Ok(view.iter().copied().collect())
}

impl Backend for TractModel {
    fn contract(&self) -> &Contract {
        &self.contract
    }

    fn name(&self) -> &'static str {
        "tract"
    }

    fn step(&mut self, input: StepInput) -> Result<StepOutput> {
        let c = &self.contract;
        let mut tensors: Vec<Option<Tensor>> = vec![None; self.input_shapes.len()];
        let mk = |i: usize, data: &[f32]| {
            Tensor::from_shape(&self.input_shapes[i], data).map_err(|e| anyhow!("{e:?}"))
        };
        tensors[c.lnes] = Some(mk(c.lnes, input.lnes)?);
        if let (Some((b, k)), Some((buffer, key))) = (c.state_inputs, input.state) {
            tensors[b] = Some(mk(b, buffer)?);
            tensors[k] = Some(mk(k, key)?);
        }
        let inputs: TVec<TValue> = tensors
            .into_iter()
            .map(|t| {
                t.map(|t| t.into())
                    .context("a recurrent model needs its state")
            })
            .collect::<Result<_>>()?;
        let out = self.state.run(inputs).map_err(|e| anyhow!("{e:?}"))?;
        let c = &self.contract;
        StepOutput::from_outputs(c, |i| to_vec(&out[i]))
    }
}
