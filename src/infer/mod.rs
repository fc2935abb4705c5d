//! Pose inference: the model contract ([`contract`]), backends behind [`Backend`] (tract by
//! default), the recurrence of EventEgo3D++ ([`Recurrence`]) and the streaming runner
//! ([`runner`]) behind `hmdkit run`.

pub mod contract;
#[cfg(feature = "ort")]
pub mod ort;
pub mod output;
pub mod runner;
pub mod tract;

/// The multiply-add count and FMA peak of `bench run`'s roofline ([`hmdkit_kernels::roofline`]).
pub use hmdkit_kernels::roofline;

/// Load `path` with the named backend (`tract`, or `ort` when built with the `ort` feature).
/// With `pipelined` and two or more threads, tract runs a recurrent model's two halves side
/// by side (the tail of one window beside the head of the next: the most steps per second,
/// each pose two half-steps after its window); otherwise each step runs whole, split across
/// the threads (a pose one step after its window). [`runner::RunOptions::pipelined`] chooses.
pub fn load_backend(
    name: &str,
    path: &std::path::Path,
    threads: usize,
    pipelined: bool,
) -> Result<Box<dyn Backend>> {
    match name {
        "tract" => Ok(Box::new(tract::TractModel::load_with(
            path,
            tract::LoadOptions {
                pipeline: threads >= 2 && pipelined,
                ..tract::LoadOptions::for_threads(threads)
            },
        )?)),
        #[cfg(feature = "ort")]
        "ort" => Ok(Box::new(ort::OrtModel::load(path, threads)?)),
        #[cfg(not(feature = "ort"))]
        "ort" => {
            anyhow::bail!("this hmdkit was built without onnxruntime: cargo build --features ort")
        }
        other => anyhow::bail!("unknown backend {other:?} (tract or ort)"),
    }
}

use anyhow::{Context, Result, ensure};

pub use contract::{Contract, J3dFrame};

/// One step's inputs: the LNES frame and, for a recurrent model, `(buffer, key)`.
pub struct StepInput<'a> {
    /// The LNES frame, 2 x 192 x 256, row-major.
    pub lnes: &'a [f32],
    /// The recurrent state `(buffer, key)`, for a recurrent model.
    pub state: Option<(&'a [f32], &'a [f32])>,
}

/// One step's outputs, flattened row-major in the contract's shapes.
#[derive(Debug, Clone)]
pub struct StepOutput {
    /// 16 x 3, metres: as the model returns them from a [`Backend`] (the frame the contract
    /// names), in hmdkit's camera frame from [`Recurrence`].
    pub j3d: Vec<f32>,
    /// The heatmaps, if the model has them.
    pub heatmaps: Option<Vec<f32>>,
    /// The segmentation, if the model has it.
    pub seg: Option<Vec<f32>>,
    /// `(buffer_out, key_out)` of a recurrent model.
    pub state: Option<(Vec<f32>, Vec<f32>)>,
}

impl StepOutput {
    /// Gather a step's outputs by their positions in the contract; `output(i)` reads the
    /// model's `i`-th output as a flat `f32` vector.
    pub fn from_outputs(
        c: &Contract,
        mut output: impl FnMut(usize) -> Result<Vec<f32>>,
    ) -> Result<Self> {
        Ok(Self {
            j3d: output(c.j3d)?,
            heatmaps: c.heatmaps.map(&mut output).transpose()?,
            seg: c.seg.map(&mut output).transpose()?,
            state: match c.state_outputs {
                Some((b, k)) => Some((output(b)?, output(k)?)),
                None => None,
            },
        })
    }
}

/// What [`Backend::submit`] did with a step.
pub enum Submitted {
    /// The whole step ran.
    Done(StepOutput),
    /// The part of the step that the next step needs ran: here is its recurrent state. The
    /// whole output follows from [`Backend::receive`], in the order of submission.
    /// The recurrent state the next step takes.
    Pending {
        /// `(buffer, key)`, for a recurrent model.
        state: Option<(Vec<f32>, Vec<f32>)>,
    },
}

/// An inference engine holding one loaded model.
pub trait Backend: Send {
    /// The contract the model was checked against.
    fn contract(&self) -> &Contract;
    /// The backend's name (`tract`, `ort`).
    fn name(&self) -> &'static str;
    /// Run one whole step.
    fn step(&mut self, input: StepInput) -> Result<StepOutput>;
    /// Start a step; a pipelined backend returns once the next step could start. By default
    /// the whole step runs.
    fn submit(&mut self, input: StepInput) -> Result<Submitted> {
        self.step(input).map(Submitted::Done)
    }
    /// The output of the oldest step that [`Backend::submit`] left pending.
    fn receive(&mut self) -> Result<StepOutput> {
        anyhow::bail!("no step is pending")
    }
    /// [`Backend::receive`], waiting at most `timeout`: `None` while the step still runs. By
    /// default it waits until the step is done.
    fn receive_within(&mut self, _timeout: std::time::Duration) -> Result<Option<StepOutput>> {
        self.receive().map(Some)
    }
    /// A pipelined backend unparks `thread` whenever one of its pending steps ends, so that
    /// a loop waiting on both its steps and new input can park instead of polling. By
    /// default nothing: the whole step ends inside [`Backend::submit`].
    fn wake_when_done(&mut self, _thread: std::thread::Thread) {}
    /// Whether steps run as two pipelined halves (their poses then come from
    /// [`Backend::receive`]).
    fn pipelined(&self) -> bool {
        false
    }
}

/// The frame-buffer/confidence recurrence around a model: feeds the previous step's
/// `buffer_out`/`key_out` back, starting from buffer zeros and key ones, and starts again
/// after a pause in the events longer than `reset_gap_us`. Every `j3d` it returns is in
/// hmdkit's camera frame: this is the one place where the model's output frame is converted.
///
/// ```
/// use hmdkit::events::{Event, lnes::{LnesSpec, lnes_frame}};
/// use hmdkit::infer::{Recurrence, load_backend};
///
/// // The bundled EventEgo3D++ export (random weights), one thread, on one 33 ms window.
/// let model = std::path::Path::new("fixtures/model/eventego3d_random.onnx");
/// let mut backend = load_backend("tract", model, 1, false)?;
/// let events: Vec<Event> = (0..5000)
///     .map(|i| Event { t_us: 6 * i, x: (i % 640) as i16, y: (i % 480) as i16, on: i % 3 == 0 })
///     .collect();
/// let spec = LnesSpec::eventego3d();
/// let mut lnes = vec![0.0f32; spec.len()];
/// assert!(lnes_frame(&events, &spec, &mut lnes));
/// let mut recurrence = Recurrence::new(100_000);
/// let out = recurrence.step(backend.as_mut(), &lnes, 0, events[4999].t_us)?;
/// assert_eq!(out.j3d.len(), 16 * 3); // 16 joints, metres, camera frame
/// # Ok::<(), anyhow::Error>(())
/// ```
pub struct Recurrence {
    buffer: Vec<f32>,
    key: Vec<f32>,
    last_event_us: Option<i64>,
    /// A gap without events this long resets the state, microseconds.
    pub reset_gap_us: i64,
    /// The frame of the model's `j3d`, overriding what its contract says (`None`: the
    /// contract's).
    pub j3d_frame: Option<J3dFrame>,
    /// Times the state was reset after a gap.
    pub resets: u64,
    /// The last event time of each submitted step not yet received.
    pending: std::collections::VecDeque<i64>,
}

impl Recurrence {
    /// A recurrence resetting after `reset_gap_us` without events.
    pub fn new(reset_gap_us: i64) -> Self {
        let mut r = Self {
            buffer: Vec::new(),
            key: Vec::new(),
            last_event_us: None,
            reset_gap_us,
            j3d_frame: None,
            resets: 0,
            pending: Default::default(),
        };
        r.reset();
        r
    }

    /// Back to the initial state: buffer zeros, key ones.
    pub fn reset(&mut self) {
        self.buffer = vec![0.0; contract::LNES_SHAPE.iter().product()];
        self.key = vec![1.0; contract::KEY_SHAPE.iter().product()];
    }

    /// Run one step on the LNES frame of a window whose events span
    /// `first_event_us..=last_event_us`.
    pub fn step(
        &mut self,
        backend: &mut dyn Backend,
        lnes: &[f32],
        first_event_us: i64,
        last_event_us: i64,
    ) -> Result<StepOutput> {
        ensure!(
            self.pending.is_empty(),
            "step called with submitted steps pending"
        );
        match self.submit(backend, lnes, first_event_us, last_event_us)? {
            Some(out) => Ok(out),
            None => self.receive(backend),
        }
    }

    /// [`Self::step`] through [`Backend::submit`]: a pipelined backend returns as soon as the
    /// next step can start; the output then comes from [`Self::receive`], in order.
    pub fn submit(
        &mut self,
        backend: &mut dyn Backend,
        lnes: &[f32],
        first_event_us: i64,
        last_event_us: i64,
    ) -> Result<Option<StepOutput>> {
        let recurrent = self.prepare(backend, lnes, first_event_us, last_event_us)?;
        match backend.submit(StepInput {
            lnes,
            state: recurrent.then_some((&self.buffer[..], &self.key[..])),
        })? {
            Submitted::Done(out) => {
                self.take_state(out.state.as_ref(), last_event_us)?;
                self.received(backend, out, last_event_us).map(Some)
            }
            Submitted::Pending { state } => {
                self.take_state(state.as_ref(), last_event_us)?;
                self.pending.push_back(last_event_us);
                Ok(None)
            }
        }
    }

    /// The output of the oldest step [`Self::submit`] left pending.
    pub fn receive(&mut self, backend: &mut dyn Backend) -> Result<StepOutput> {
        let last_event_us = self.pending.pop_front().context("no step is pending")?;
        let out = backend.receive()?;
        self.received(backend, out, last_event_us)
    }

    /// [`Self::receive`], waiting at most `timeout` for the step to end (`None`: not yet;
    /// a zero `timeout` only looks).
    pub fn receive_within(
        &mut self,
        backend: &mut dyn Backend,
        timeout: std::time::Duration,
    ) -> Result<Option<StepOutput>> {
        let last_event_us = *self.pending.front().context("no step is pending")?;
        let Some(out) = backend.receive_within(timeout)? else {
            return Ok(None);
        };
        self.pending.pop_front();
        self.received(backend, out, last_event_us).map(Some)
    }

    fn received(
        &self,
        backend: &dyn Backend,
        mut out: StepOutput,
        last_event_us: i64,
    ) -> Result<StepOutput> {
        check_joints(&out, last_event_us)?;
        self.frame(backend).to_camera(&mut out.j3d);
        Ok(out)
    }

    /// The frame the model's `j3d` is in: the override, or the contract's.
    pub fn frame(&self, backend: &dyn Backend) -> J3dFrame {
        self.j3d_frame.unwrap_or(backend.contract().j3d_frame)
    }

    /// Steps submitted and not yet received.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    /// Check the frame, reset the state after a gap; returns whether the model is recurrent.
    fn prepare(
        &mut self,
        backend: &dyn Backend,
        lnes: &[f32],
        first_event_us: i64,
        last_event_us: i64,
    ) -> Result<bool> {
        ensure!(
            lnes.len() == self.buffer.len(),
            "an LNES frame of {} values, the model takes {}",
            lnes.len(),
            self.buffer.len()
        );
        if let Some(prev) = self.last_event_us
            && first_event_us - prev > self.reset_gap_us
        {
            self.reset();
            self.resets += 1;
        }
        self.last_event_us = Some(last_event_us);
        Ok(backend.contract().is_recurrent())
    }

    fn take_state(
        &mut self,
        state: Option<&(Vec<f32>, Vec<f32>)>,
        last_event_us: i64,
    ) -> Result<()> {
        if let Some((b, k)) = state {
            ensure!(
                b.iter().chain(k).all(|v| v.is_finite()),
                "the model returned a non-finite state (window ending after {last_event_us} us)"
            );
            self.buffer.copy_from_slice(b);
            self.key.copy_from_slice(k);
        }
        Ok(())
    }
}

fn check_joints(out: &StepOutput, last_event_us: i64) -> Result<()> {
    ensure!(
        out.j3d.len() == 48 && out.j3d.iter().all(|v| v.is_finite()),
        "the model returned non-finite or misshaped joints (window ending after {last_event_us} us)"
    );
    Ok(())
}
