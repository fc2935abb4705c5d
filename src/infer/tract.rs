//! The default backend: ONNX models through tract-onnx (pure Rust).

use std::path::Path;

use std::collections::VecDeque;
use std::sync::mpsc;

use anyhow::{Context, Result, anyhow, bail, ensure};
use tract_onnx::pb;
use tract_onnx::prelude::*;

use super::contract::{self, Contract, Signature, TensorSig};
use super::{Backend, StepInput, StepOutput, Submitted};
use crate::error::FileError;
use hmdkit_kernels::Rewrites;

/// A loaded, optimised model with its reusable run state.
pub struct TractModel {
    engine: Engine,
    contract: Contract,
    input_shapes: Vec<Vec<usize>>,
    /// The nodes hmdkit's own kernels replaced at load ([`hmdkit_kernels::rewrite`]).
    pub rewrites: Rewrites,
    /// The multiply-adds of one step, counted before the rewrites; `None` where they could
    /// not be counted (a diagnostic for `bench run`, never a reason to refuse a model).
    pub multiply_adds: Option<super::roofline::MultiplyAdds>,
}

/// How [`TractModel::load_with`] prepares a model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadOptions {
    /// Replace tract's nodes with hmdkit's kernels where they apply.
    pub rewrite: bool,
    /// Split a recurrent model in two and run the halves of consecutive steps on two threads
    /// (`Split`), one thread each; a model that does not split runs whole.
    pub pipeline: bool,
    /// Threads for the matrix products of a model that runs whole (tract-linalg's executor).
    pub threads: usize,
}

impl Default for LoadOptions {
    /// hmdkit's kernels, one thread.
    fn default() -> Self {
        Self {
            rewrite: true,
            pipeline: false,
            threads: 1,
        }
    }
}

impl LoadOptions {
    /// `hmdkit run --threads N`: one thread runs the model whole; two or more run the two
    /// halves of a recurrent model side by side (or, where it does not split, the matrix
    /// products on N threads).
    pub fn for_threads(threads: usize) -> Self {
        Self {
            pipeline: threads >= 2,
            threads: threads.max(1),
            ..Self::default()
        }
    }
}

enum Engine {
    /// The model run whole: on the calling thread, or with several threads inside their
    /// pool (each step is run there, so that the thread running the plan works on its
    /// nodes' parts too instead of waiting for the pool's threads).
    Whole(TypedSimpleState, Option<std::sync::Arc<rayon::ThreadPool>>),
    Split(Split),
}

/// A recurrent model cut in two at load time. The head computes the recurrent state (and
/// every output that needs nothing else: the segmentation); the tail computes the remaining
/// outputs (heatmaps, joints) from tensors the head hands over.
///
/// Both halves run on a two-thread rayon pool, one long-lived loop on each thread, so the
/// tail of step t overlaps the head of step t + 1, which needs only the state of step t.
/// The head is the recurrence's critical path: its large nodes split their work over the
/// pool, and the tail thread takes those pieces between its own nodes, while it waits for
/// the parts of its own split nodes, and whenever it has no tail to run.
struct Split {
    /// The model's output index of each head output; the handed-over tensors follow them.
    head_outputs: Vec<usize>,
    tail_outputs: Vec<usize>,
    head_jobs: Option<mpsc::Sender<Vec<Tensor>>>,
    head_results: mpsc::Receiver<Result<Vec<Vec<f32>>>>,
    tail_results: mpsc::Receiver<Result<Vec<Vec<f32>>>>,
    /// The head outputs of the steps whose tails are running or queued, oldest first.
    pending: VecDeque<Vec<Vec<f32>>>,
    outputs: usize,
    /// Where `buffer_out` and `key_out` are among the head's outputs.
    state_at: (usize, usize),
    /// The thread the tail's loop unparks after each tail ([`Backend::wake_when_done`]).
    waker: std::sync::Arc<std::sync::Mutex<Option<std::thread::Thread>>>,
}

/// What the head's thread sends the tail's thread.
enum TailJob {
    /// A head has started: help it until it ends.
    HeadStarted,
    /// Run the tail on these handed-over tensors.
    Run(Vec<Tensor>),
}

impl Drop for Split {
    fn drop(&mut self) {
        // Ends the head's loop, which ends the tail's; the pool's threads then exit.
        self.head_jobs = None;
    }
}

/// The nodes `targets` depend on, as a mask over node ids.
fn ancestors(model: &TypedModel, targets: impl IntoIterator<Item = usize>) -> Vec<bool> {
    let mut seen = vec![false; model.nodes().len()];
    let mut stack: Vec<usize> = targets.into_iter().collect();
    while let Some(n) = stack.pop() {
        if !std::mem::replace(&mut seen[n], true) {
            stack.extend(model.node(n).inputs.iter().map(|i| i.node));
        }
    }
    seen
}

/// A model cut in two: each half with the model's output index of each of its outputs.
struct Halves {
    head: TypedModel,
    head_outputs: Vec<usize>,
    tail: TypedModel,
    tail_outputs: Vec<usize>,
}

/// Cut `model` into head and tail, or `None` where it does not cut: a stateless model, or no
/// output left for the tail, or a handed-over tensor that is not a node's only output.
fn split_model(model: &TypedModel, contract: &Contract) -> TractResult<Option<Halves>> {
    let Some((b, k)) = contract.state_outputs else {
        return Ok(None);
    };
    let outs = model.output_outlets()?.to_vec();
    let in_head = ancestors(model, [outs[b].node, outs[k].node]);
    let (head_outputs, tail_outputs): (Vec<usize>, Vec<usize>) =
        (0..outs.len()).partition(|&i| in_head[outs[i].node]);
    if tail_outputs.is_empty() {
        return Ok(None);
    }
    let in_tail = ancestors(model, tail_outputs.iter().map(|&i| outs[i].node));
    // Head tensors the tail reads, constants aside (the tail keeps its own copy of those).
    let mut cut = std::collections::BTreeSet::new();
    for (id, node) in model.nodes().iter().enumerate() {
        if in_tail[id] && !in_head[id] {
            for i in &node.inputs {
                if in_head[i.node] && model.outlet_fact(*i)?.konst.is_none() {
                    cut.insert(*i);
                }
            }
        }
    }
    let cut: Vec<OutletId> = cut.into_iter().collect();
    if cut
        .iter()
        .any(|o| o.slot != 0 || model.node(o.node).outputs.len() != 1)
    {
        return Ok(None);
    }
    let mut head = model.clone();
    let mut head_out: Vec<OutletId> = head_outputs.iter().map(|&i| outs[i]).collect();
    head_out.extend(&cut);
    head.select_output_outlets(&head_out)?;
    let head = head.into_compact()?;
    let mut tail = model.clone();
    // Compaction turns the nodes listed as inputs into sources.
    tail.set_input_outlets(&cut)?;
    tail.select_output_outlets(&tail_outputs.iter().map(|&i| outs[i]).collect::<Vec<_>>())?;
    let tail = tail.into_compact()?;
    Ok(Some(Halves {
        head,
        head_outputs,
        tail,
        tail_outputs,
    }))
}

/// Optimise and start `model` whole: with several `threads`, in a pool of that many (its
/// matrix products and hmdkit's kernels split over it).
fn spawn_whole(model: TypedModel, threads: usize) -> Result<Engine> {
    let pool = match threads > 1 {
        true => Some(std::sync::Arc::new(
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .thread_name(|i| format!("hmdkit-tract-{i}"))
                .build()
                .context("cannot start the model's threads")?,
        )),
        false => None,
    };
    let executor = pool
        .clone()
        .map(tract_linalg::multithread::Executor::MultiThread);
    let state = spawn_state_on(model, executor).map_err(|e| anyhow!("{e:#}"))?;
    Ok(Engine::Whole(state, pool))
}

/// Optimise and start `model`, its matrix products on `executor` (`None`: this thread).
fn spawn_state_on(
    model: TypedModel,
    executor: Option<tract_linalg::multithread::Executor>,
) -> TractResult<TypedSimpleState> {
    let options = tract_onnx::tract_core::runtime::RunOptions {
        executor,
        ..Default::default()
    };
    model
        .into_optimized()?
        .into_runnable_with_options(&options)?
        .spawn()
}

/// Marks the head as running while alive; cleared on drop, also when a panic unwinds, so
/// that the tail's thread never waits on a head that is gone.
struct Busy<'a>(&'a std::sync::atomic::AtomicBool);

impl<'a> Busy<'a> {
    fn set(flag: &'a std::sync::atomic::AtomicBool) -> Self {
        flag.store(true, std::sync::atomic::Ordering::Release);
        Self(flag)
    }
}

impl Drop for Busy<'_> {
    fn drop(&mut self) {
        self.0.store(false, std::sync::atomic::Ordering::Release);
    }
}

/// Run every piece of work the pool's other thread has left to take, then return.
fn help_pool() {
    while rayon::yield_now() == Some(rayon::Yield::Executed) {}
}

impl Split {
    /// Start the halves of a model whose state outputs (`buffer_out`, `key_out`) have the
    /// model indices `state`.
    fn start(halves: Halves, state: (usize, usize)) -> Result<Self> {
        use std::sync::Arc;
        use std::sync::atomic::{AtomicBool, Ordering};
        let Halves {
            head,
            head_outputs,
            tail,
            tail_outputs,
        } = halves;
        let outputs = head_outputs.len() + tail_outputs.len();
        let at = |i: usize| {
            head_outputs
                .iter()
                .position(|&h| h == i)
                .context("the state outputs are not in the model's first half")
        };
        let state_at = (at(state.0)?, at(state.1)?);
        // A panic on a pool thread ends its loop; the caller then sees the channel close.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .thread_name(|i| format!("hmdkit-tract-{i}"))
            .panic_handler(|_| {})
            .build()
            .context("cannot start the model's threads")?;
        let pool = Arc::new(pool);
        let executor = tract_linalg::multithread::Executor::MultiThread(pool.clone());
        let mut head = spawn_state_on(head, Some(executor)).map_err(|e| anyhow!("{e:#}"))?;
        let mut tail = spawn_state_on(tail, None).map_err(|e| anyhow!("{e:#}"))?;
        let (head_jobs, head_rx) = mpsc::channel::<Vec<Tensor>>();
        let (head_tx, head_results) = mpsc::channel();
        let (tail_jobs, tail_rx) = mpsc::channel::<TailJob>();
        let (tail_tx, tail_results) = mpsc::channel();
        let (started_tx, started) = mpsc::channel();
        let head_busy = Arc::new(AtomicBool::new(false));
        let waker: Arc<std::sync::Mutex<Option<std::thread::Thread>>> = Default::default();
        let n = head_outputs.len();
        {
            let (started_tx, head_busy) = (started_tx.clone(), head_busy.clone());
            pool.spawn(move || {
                let _ = started_tx.send(());
                for inputs in head_rx {
                    let busy = Busy::set(&head_busy);
                    let _ = tail_jobs.send(TailJob::HeadStarted);
                    let out = head.run(inputs.into_iter().map(|t| t.into_tvalue()).collect());
                    drop(busy);
                    let r = out.map_err(|e| anyhow!("{e:#}")).and_then(|out| {
                        let values: Vec<Vec<f32>> =
                            out[..n].iter().map(to_vec).collect::<Result<_>>()?;
                        let handed = out.into_iter().skip(n).map(|v| v.into_tensor()).collect();
                        tail_jobs
                            .send(TailJob::Run(handed))
                            .map_err(|_| anyhow!("the model's threads have stopped"))?;
                        Ok(values)
                    });
                    if head_tx.send(r).is_err() {
                        break;
                    }
                }
            });
        }
        let tail_waker = waker.clone();
        pool.spawn(move || {
            let _ = started_tx.send(());
            for job in tail_rx {
                let handed = match job {
                    TailJob::HeadStarted => {
                        while head_busy.load(Ordering::Acquire) {
                            if rayon::yield_now() != Some(rayon::Yield::Executed) {
                                std::thread::yield_now();
                            }
                        }
                        continue;
                    }
                    TailJob::Run(handed) => handed,
                };
                let inputs = handed.into_iter().map(|t| t.into_tvalue()).collect();
                // Between its own nodes the tail first runs what the head has left for it.
                let r = tail
                    .run_plan_with_eval(inputs, |ctx, st, node, input| {
                        help_pool();
                        tract_onnx::tract_core::plan::eval(ctx, st, node, input)
                    })
                    .map_err(|e| anyhow!("{e:#}"))
                    .and_then(|out| out.iter().map(to_vec).collect());
                if tail_tx.send(r).is_err() {
                    break;
                }
                if let Some(t) = tail_waker.lock().ok().as_deref().and_then(Option::as_ref) {
                    t.unpark();
                }
            }
        });
        // Both loops must hold their threads before a head splits work: a loop still queued
        // could otherwise be taken up inside the head's wait.
        for _ in 0..2 {
            started
                .recv()
                .map_err(|_| anyhow!("cannot start the model's threads"))?;
        }
        Ok(Self {
            head_outputs,
            tail_outputs,
            head_jobs: Some(head_jobs),
            head_results,
            tail_results,
            pending: VecDeque::new(),
            outputs,
            state_at,
            waker,
        })
    }

    /// Run the head now and queue the tail; returns the step's state (`buffer_out`,
    /// `key_out`).
    fn submit(&mut self, inputs: TVec<TValue>) -> Result<(Vec<f32>, Vec<f32>)> {
        let stopped = || anyhow!("the model's threads have stopped");
        self.head_jobs
            .as_ref()
            .ok_or_else(stopped)?
            .send(inputs.into_iter().map(|v| v.into_tensor()).collect())
            .map_err(|_| stopped())?;
        let values = self.head_results.recv().map_err(|_| stopped())??;
        let state = (
            values[self.state_at.0].clone(),
            values[self.state_at.1].clone(),
        );
        self.pending.push_back(values);
        Ok(state)
    }

    /// The outputs of the oldest submitted step, by model index, waiting for its tail (at
    /// most `timeout`, when given: `None` if the tail is still running then).
    fn receive_within(
        &mut self,
        timeout: Option<std::time::Duration>,
    ) -> Result<Option<Vec<Vec<f32>>>> {
        ensure!(!self.pending.is_empty(), "no step is pending");
        let stopped = || anyhow!("the model's threads have stopped");
        let tail = match timeout {
            None => self.tail_results.recv().map_err(|_| stopped())??,
            Some(t) => match self.tail_results.recv_timeout(t) {
                Ok(r) => r?,
                Err(mpsc::RecvTimeoutError::Timeout) => return Ok(None),
                Err(mpsc::RecvTimeoutError::Disconnected) => return Err(stopped()),
            },
        };
        let head = self.pending.pop_front().context("no step is pending")?;
        let mut by_index = vec![Vec::new(); self.outputs];
        for (&i, v) in self.head_outputs.iter().zip(head) {
            by_index[i] = v;
        }
        for (&i, v) in self.tail_outputs.iter().zip(tail) {
            by_index[i] = v;
        }
        Ok(Some(by_index))
    }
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
        j3d_frame: proto
            .metadata_props
            .iter()
            .find(|p| p.key == contract::J3D_FRAME_KEY)
            .map(|p| p.value.clone()),
    })
}

/// Parse an ONNX file. A file that is not ONNX gets an error saying what it looks like: a
/// PyTorch checkpoint (a zip archive or a pickle) points to `tools/export_onnx.py`.
pub fn read_onnx(path: &Path) -> Result<pb::ModelProto, FileError> {
    let head = {
        use std::io::Read as _;
        let mut b = [0u8; 4];
        let mut f = std::fs::File::open(path).map_err(|e| FileError::unreadable(path, e))?;
        let n = f.read(&mut b).map_err(|e| FileError::unreadable(path, e))?;
        b[..n].to_vec()
    };
    tract_onnx::onnx().proto_model_for_path(path).map_err(|e| {
        let looks = if head.starts_with(b"PK\x03\x04") || head.first() == Some(&0x80) {
            " (it looks like a PyTorch checkpoint: export it first with \
                 `python3 tools/export_onnx.py model.onnx --checkpoint CKPT.pth`, docs/model.md)"
        } else {
            ""
        };
        FileError::invalid(path, format!("not an ONNX model{looks}"), format!("{e:#}"))
    })
}

impl TractModel {
    /// Load `path`, check it against the contract and optimise it for the contract's shapes,
    /// with hmdkit's kernels in place of tract's where they apply.
    pub fn load(path: &Path) -> Result<Self, FileError> {
        Self::load_with(path, LoadOptions::default())
    }

    /// [`Self::load`] with the choices of [`LoadOptions`].
    /// Errors are typed ([`FileError`]): a file that cannot be read or is not ONNX, a model
    /// outside the contract, one tract cannot load or optimise.
    pub fn load_with(path: &Path, opts: LoadOptions) -> Result<Self, FileError> {
        hmdkit_kernels::mmm_tier::linked();
        let onnx = tract_onnx::onnx();
        let proto = read_onnx(path)?;
        let sig = onnx_signature(&proto).map_err(|e| FileError::malformed(path, e))?;
        let contract = contract::check(&sig).map_err(|e| FileError::malformed(path, e))?;
        let cannot_load = |e: TractError| {
            FileError::invalid(path, "tract cannot load the model", format!("{e:#}"))
        };
        let dir = path.parent().and_then(|p| p.to_str());
        let parsed = onnx.parse(&proto, dir).map_err(cannot_load)?;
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
                .map_err(cannot_load)?;
        }
        let mut typed = model
            .into_typed()
            .and_then(|m| m.into_decluttered())
            .map_err(cannot_load)?;
        let multiply_adds = super::roofline::MultiplyAdds::count(&typed).ok();
        let cannot_optimise =
            |e: anyhow::Error| FileError::invalid(path, "tract cannot optimise the model", e);
        let split = if opts.pipeline {
            split_model(&typed, &contract).map_err(|e| cannot_optimise(anyhow!("{e:#}")))?
        } else {
            None
        };
        // hmdkit's kernels split over rayon's threads in a whole model given several, and in
        // both halves of a split model (on the halves' shared pool): the tail's thread then
        // also takes the head's parts while it waits for the parts of its own nodes.
        let mut rewrites = Rewrites::default();
        let mut rewrite = |m: &mut TypedModel, parallel: bool| -> Result<()> {
            if opts.rewrite {
                rewrites += hmdkit_kernels::rewrite(m, parallel).map_err(|e| anyhow!("{e:#}"))?;
            }
            Ok(())
        };
        let engine = (|| match split {
            Some(mut halves) => {
                rewrite(&mut halves.head, true)?;
                rewrite(&mut halves.tail, true)?;
                let state = contract
                    .state_outputs
                    .context("only a recurrent model splits")?;
                Split::start(halves, state).map(Engine::Split)
            }
            None => {
                rewrite(&mut typed, opts.threads > 1)?;
                spawn_whole(typed, opts.threads)
            }
        })()
        .map_err(cannot_optimise)?;
        Ok(Self {
            engine,
            contract,
            input_shapes,
            rewrites,
            multiply_adds,
        })
    }

    /// Whether the model runs as two pipelined halves ([`LoadOptions::pipeline`]).
    pub fn is_split(&self) -> bool {
        matches!(self.engine, Engine::Split(_))
    }
}

impl TractModel {
    /// Time every node of the optimised plan over `steps` runs on `input`; returns
    /// (operator name, node name, total seconds) per node, in plan order.
    pub fn profile_nodes(
        &mut self,
        input: StepInput,
        steps: usize,
    ) -> Result<Vec<(String, String, f64)>> {
        let tensors = self.inputs(input)?;
        let mut times: std::collections::BTreeMap<usize, (String, String, f64)> =
            Default::default();
        let Engine::Whole(state, _) = &mut self.engine else {
            bail!("profiling needs the model loaded whole, not split");
        };
        for _ in 0..steps {
            state
                .run_plan_with_eval(tensors.clone(), |ctx, st, node, input| {
                    let t = std::time::Instant::now();
                    let r = tract_onnx::tract_core::plan::eval(ctx, st, node, input);
                    let e = times
                        .entry(node.id)
                        .or_insert_with(|| (node.op().name().to_string(), node.name.clone(), 0.0));
                    e.2 += t.elapsed().as_secs_f64();
                    r
                })
                .map_err(|e| anyhow!("{e:#}"))?;
        }
        Ok(times.into_values().collect())
    }
}

fn to_vec(v: &TValue) -> Result<Vec<f32>> {
    let view = v
        .to_plain_array_view::<f32>()
        .map_err(|e| anyhow!("{e:#}"))?;
    // A copy of the contiguous memory: ndarray's element iterator over a 4-d view walks
    // every index, several times slower (docs/benchmarks.md, "Why the kernels are as they are").
    Ok(match view.as_slice() {
        Some(values) => values.to_vec(),
        None => view.iter().copied().collect(),
    })
}

impl Backend for TractModel {
    fn contract(&self) -> &Contract {
        &self.contract
    }

    fn name(&self) -> &'static str {
        "tract"
    }

    fn step(&mut self, input: StepInput) -> Result<StepOutput> {
        if let Engine::Split(split) = &self.engine {
            ensure!(
                split.pending.is_empty(),
                "step called with submitted steps pending"
            );
        }
        match self.submit(input)? {
            Submitted::Done(out) => Ok(out),
            Submitted::Pending { .. } => self.receive(),
        }
    }

    fn submit(&mut self, input: StepInput) -> Result<Submitted> {
        let inputs = self.inputs(input)?;
        match &mut self.engine {
            Engine::Whole(state, pool) => {
                let out = match pool {
                    Some(pool) => pool.install(|| state.run(inputs)),
                    None => state.run(inputs),
                }
                .map_err(|e| anyhow!("{e:#}"))?;
                StepOutput::from_outputs(&self.contract, |i| to_vec(&out[i])).map(Submitted::Done)
            }
            Engine::Split(split) => Ok(Submitted::Pending {
                state: Some(split.submit(inputs)?),
            }),
        }
    }

    fn receive(&mut self) -> Result<StepOutput> {
        self.receive_within_opt(None)?
            .context("a blocking receive returned nothing")
    }

    fn receive_within(&mut self, timeout: std::time::Duration) -> Result<Option<StepOutput>> {
        self.receive_within_opt(Some(timeout))
    }

    fn pipelined(&self) -> bool {
        self.is_split()
    }

    fn wake_when_done(&mut self, thread: std::thread::Thread) {
        if let Engine::Split(split) = &self.engine
            && let Ok(mut w) = split.waker.lock()
        {
            *w = Some(thread);
        }
    }
}

impl TractModel {
    fn receive_within_opt(
        &mut self,
        timeout: Option<std::time::Duration>,
    ) -> Result<Option<StepOutput>> {
        let Engine::Split(split) = &mut self.engine else {
            bail!("no step is pending");
        };
        let Some(mut out) = split.receive_within(timeout)? else {
            return Ok(None);
        };
        StepOutput::from_outputs(&self.contract, |i| Ok(std::mem::take(&mut out[i]))).map(Some)
    }
}

impl TractModel {
    /// The step's input tensors in the model's input order.
    fn inputs(&self, input: StepInput) -> Result<TVec<TValue>> {
        let c = &self.contract;
        let mut tensors: Vec<Option<Tensor>> = vec![None; self.input_shapes.len()];
        let mk = |i: usize, data: &[f32]| {
            Tensor::from_shape(&self.input_shapes[i], data).map_err(|e| anyhow!("{e:#}"))
        };
        tensors[c.lnes] = Some(mk(c.lnes, input.lnes)?);
        if let (Some((b, k)), Some((buffer, key))) = (c.state_inputs, input.state) {
            tensors[b] = Some(mk(b, buffer)?);
            tensors[k] = Some(mk(k, key)?);
        }
        tensors
            .into_iter()
            .map(|t| {
                t.map(|t| t.into())
                    .context("a recurrent model needs its state")
            })
            .collect()
    }
}
