//! `hmdkit._hmdkit`: the Rust side of the `hmdkit` Python package. Each function is a thin
//! call into the `hmdkit` library, so that Python sees the numbers the CLI prints; the
//! package's `hmdkit/__init__.py` turns the columns returned here into numpy structured
//! arrays and documents the API (`hmdkit/_hmdkit.pyi` has the types).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::Mutex;

use hmdkit::camera::Camera as AnyCamera;
use hmdkit::camera::formats::{CameraMeta, read_camera, write_camera};
use hmdkit::error::FileError;
use hmdkit::events::lnes::{LnesSpec, LnesWriter, Stride, WindowCutter};
use hmdkit::events::{Event, EventSource};
use hmdkit::infer::{Backend, Recurrence, contract};
use nalgebra::{Point2, Vector3};
use numpy::ndarray::{Array2, Array3, Array4};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyArray4, PyArrayMethods, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;

/// An hmdkit error as a Python exception with the CLI's one-line message: a file that cannot
/// be read is an `OSError` (`FileNotFoundError` when missing), anything else a `ValueError`.
fn py_err(e: anyhow::Error) -> PyErr {
    let text = format!("{e:#}");
    match e.downcast_ref::<FileError>() {
        Some(FileError::Unreadable { source, .. })
            if source.kind() == std::io::ErrorKind::NotFound =>
        {
            PyFileNotFoundError::new_err(text)
        }
        Some(FileError::Unreadable { .. }) => PyOSError::new_err(text),
        _ => PyValueError::new_err(text),
    }
}

fn file_err(e: FileError) -> PyErr {
    py_err(e.into())
}

/// A 2-d numpy array handed to Python.
type Array2Py<'py, T> = Bound<'py, PyArray2<T>>;
/// A 4-d float32 numpy array handed to Python (LNES frames).
type Array4Py<'py> = Bound<'py, PyArray4<f32>>;

/// The four columns of a batch of events: x, y (pixels), t_us (microseconds), p (1 = ON).
type Columns<'py> = (
    Bound<'py, PyArray1<i16>>,
    Bound<'py, PyArray1<i16>>,
    Bound<'py, PyArray1<i64>>,
    Bound<'py, PyArray1<u8>>,
);

fn columns<'py>(py: Python<'py>, events: &[Event]) -> Columns<'py> {
    let x: Vec<i16> = events.iter().map(|e| e.x).collect();
    let y: Vec<i16> = events.iter().map(|e| e.y).collect();
    let t: Vec<i64> = events.iter().map(|e| e.t_us).collect();
    let p: Vec<u8> = events.iter().map(|e| u8::from(e.on)).collect();
    (
        x.into_pyarray(py),
        y.into_pyarray(py),
        t.into_pyarray(py),
        p.into_pyarray(py),
    )
}

/// Every event of a recording (any format `hmdkit events info` reads) as columns, and the
/// sensor size it declares. A recording that ends early (truncated) gives what was read.
#[pyfunction]
fn read_event_columns<'py>(
    py: Python<'py>,
    path: PathBuf,
) -> PyResult<(Columns<'py>, Option<(u32, u32)>)> {
    let (events, sensor) = py
        .detach(|| -> anyhow::Result<_> {
            let mut src = hmdkit::events::open(&path)?;
            let mut all = Vec::new();
            while src.next_batch(&mut all)? {}
            Ok((all, src.sensor_size()))
        })
        .map_err(py_err)?;
    Ok((columns(py, &events), sensor))
}

/// A recording read in chunks of about `chunk` events: an iterator of columns.
#[pyclass(unsendable, module = "hmdkit._hmdkit")]
struct EventChunks {
    source: Box<dyn EventSource>,
    chunk: usize,
    buf: Vec<Event>,
    done: bool,
}

#[pymethods]
impl EventChunks {
    #[new]
    #[pyo3(signature = (path, chunk = 1_000_000))]
    fn new(path: PathBuf, chunk: usize) -> PyResult<Self> {
        if chunk == 0 {
            return Err(PyValueError::new_err("chunk must be at least 1 event"));
        }
        Ok(Self {
            source: hmdkit::events::open(&path).map_err(file_err)?,
            chunk,
            buf: Vec::new(),
            done: false,
        })
    }

    /// The sensor size the recording declares, `(width, height)`, or `None`.
    #[getter]
    fn sensor_size(&self) -> Option<(u32, u32)> {
        self.source.sensor_size()
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    fn __next__<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Columns<'py>>> {
        while !self.done && self.buf.len() < self.chunk {
            self.done = !self.source.next_batch(&mut self.buf).map_err(py_err)?;
        }
        if self.buf.is_empty() {
            return Ok(None);
        }
        let n = self.buf.len().min(self.chunk);
        let out = columns(py, &self.buf[..n]);
        self.buf.drain(..n);
        Ok(Some(out))
    }
}

/// The LNES windows of a recording, cut as `hmdkit run` cuts them: an iterator of
/// `(t_end_us, first_event_us, last_event_us, frame)` with `frame` 2 x 192 x 256 float32.
/// Windows without events are skipped (`run` writes no pose for them).
#[pyclass(unsendable, module = "hmdkit._hmdkit")]
struct LnesWindows {
    source: Box<dyn EventSource>,
    cutter: WindowCutter,
    writer: LnesWriter,
    spec: LnesSpec,
    ready: VecDeque<(i64, i64, i64, Vec<f32>)>,
    done: bool,
}

#[pymethods]
impl LnesWindows {
    #[new]
    #[pyo3(signature = (path, window_ms = 33.0, stride_ms = None))]
    fn new(path: PathBuf, window_ms: f64, stride_ms: Option<f64>) -> PyResult<Self> {
        let ms_to_us = |ms: f64, what: &str| -> PyResult<i64> {
            if ms.is_finite() && (0.001..=3.6e6).contains(&ms) {
                Ok((ms * 1e3).round() as i64)
            } else {
                Err(PyValueError::new_err(format!(
                    "{what} must be from 0.001 ms to an hour, not {ms}"
                )))
            }
        };
        let source = hmdkit::events::open(&path).map_err(file_err)?;
        let mut spec = LnesSpec::eventego3d();
        spec.window_us = ms_to_us(window_ms, "window_ms")?;
        if let Some(sensor) = source.sensor_size() {
            spec.sensor = sensor;
        }
        let stride = match stride_ms {
            None => Stride::Window,
            Some(s) => Stride::Time(ms_to_us(s, "stride_ms")?),
        };
        Ok(Self {
            source,
            cutter: WindowCutter::new(spec, stride).map_err(py_err)?,
            writer: LnesWriter::new(spec),
            spec,
            ready: VecDeque::new(),
            done: false,
        })
    }

    fn __iter__(slf: PyRef<'_, Self>) -> PyRef<'_, Self> {
        slf
    }

    #[allow(clippy::type_complexity)]
    fn __next__<'py>(
        &mut self,
        py: Python<'py>,
    ) -> PyResult<Option<(i64, i64, i64, Bound<'py, PyArray3<f32>>)>> {
        while self.ready.is_empty() && !self.done {
            let (source, writer, ready, len) = (
                &mut self.source,
                &self.writer,
                &mut self.ready,
                self.spec.len(),
            );
            let mut emit = |t_end_us: i64, events: &[Event]| -> anyhow::Result<()> {
                if let (Some(first), Some(last)) = (events.first(), events.last()) {
                    let mut frame = vec![0.0f32; len];
                    writer.frame_on_zeros(events, &mut frame);
                    ready.push_back((t_end_us, first.t_us, last.t_us, frame));
                }
                Ok(())
            };
            let more = self
                .cutter
                .fill(|buf| source.next_batch(buf), &mut emit)
                .map_err(py_err)?;
            if !more {
                self.cutter.finish(&mut emit).map_err(py_err)?;
                self.done = true;
            }
        }
        let Some((t_end, first, last, frame)) = self.ready.pop_front() else {
            return Ok(None);
        };
        let (w, h) = self.spec.frame;
        let frame = Array3::from_shape_vec((2, h as usize, w as usize), frame)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(Some((t_end, first, last, frame.into_pyarray(py))))
    }
}

/// The pose network with its recurrence: `step(lnes)` runs one window and returns its 16
/// joints in hmdkit's camera frame (x right, y down, z forward), metres, as `hmdkit run`
/// writes them.
#[pyclass(module = "hmdkit._hmdkit")]
struct Runner {
    inner: Mutex<(Box<dyn Backend>, Recurrence)>,
}

#[pymethods]
impl Runner {
    #[new]
    #[pyo3(signature = (model_path, threads = 2, reset_gap_ms = 100.0))]
    fn new(
        py: Python<'_>,
        model_path: PathBuf,
        threads: usize,
        reset_gap_ms: f64,
    ) -> PyResult<Self> {
        if !(1..=1024).contains(&threads) {
            return Err(PyValueError::new_err("threads must be from 1 to 1024"));
        }
        if !(reset_gap_ms.is_finite() && reset_gap_ms > 0.0) {
            return Err(PyValueError::new_err("reset_gap_ms must be positive"));
        }
        let backend = py
            .detach(|| hmdkit::infer::load_backend("tract", &model_path, threads, false))
            .map_err(py_err)?;
        let recurrence = Recurrence::new((reset_gap_ms * 1e3).round() as i64);
        Ok(Self {
            inner: Mutex::new((backend, recurrence)),
        })
    }

    /// Run one window. `lnes`: float32 (2, 192, 256). `first_event_us` / `last_event_us`: the
    /// window's event times, for the reset after a pause (left out: no reset).
    #[pyo3(signature = (lnes, first_event_us = None, last_event_us = None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        lnes: PyReadonlyArray3<'py, f32>,
        first_event_us: Option<i64>,
        last_event_us: Option<i64>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let shape = lnes.shape().to_vec();
        let want = &contract::LNES_SHAPE[1..];
        if shape != want {
            return Err(PyValueError::new_err(format!(
                "lnes has shape {shape:?}, expected {want:?} (2 polarities x 192 x 256)"
            )));
        }
        let frame: Vec<f32> = lnes.as_array().iter().copied().collect();
        let (first, last) = match (first_event_us, last_event_us) {
            (Some(f), Some(l)) => (f, l),
            (Some(t), None) | (None, Some(t)) => (t, t),
            (None, None) => (0, 0),
        };
        let j3d = py
            .detach(|| {
                let mut guard = self.inner.lock().unwrap_or_else(|e| e.into_inner());
                let (backend, recurrence) = &mut *guard;
                recurrence
                    .step(backend.as_mut(), &frame, first, last)
                    .map(|o| o.j3d)
            })
            .map_err(py_err)?;
        let joints = Array2::from_shape_vec((j3d.len() / 3, 3), j3d)
            .map_err(|e| PyValueError::new_err(e.to_string()))?;
        Ok(joints.into_pyarray(py))
    }

    /// Back to the initial recurrent state (as after a pause in the events).
    fn reset(&self) {
        self.inner
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .1
            .reset();
    }
}

/// A camera model read from any file `hmdkit camera convert` reads.
#[pyclass(module = "hmdkit._hmdkit")]
struct Camera {
    camera: AnyCamera,
}

#[pymethods]
impl Camera {
    /// Read a camera file (.yaml hmdkit, .txt OCamCalib, .json MATLAB / ocam_python).
    #[staticmethod]
    fn load(path: PathBuf) -> PyResult<Self> {
        let (camera, _) = read_camera(&path, None).map_err(file_err)?;
        Ok(Self { camera })
    }

    /// Write the camera to `path`, in the format its extension names (atomically).
    fn save(&self, path: PathBuf) -> PyResult<()> {
        write_camera(&path, &self.camera, &CameraMeta::default(), None).map_err(py_err)
    }

    /// `(width, height)`, pixels.
    #[getter]
    fn image_size(&self) -> (u32, u32) {
        self.camera.model().image_size()
    }

    /// `scaramuzza` or `pinhole`.
    #[getter]
    fn model(&self) -> &'static str {
        match self.camera {
            AnyCamera::Scaramuzza(_) => "scaramuzza",
            AnyCamera::Pinhole(_) => "pinhole",
        }
    }

    /// Pixels `(u, v)` (0-based, column and row) of camera-frame points (N, 3); NaN where the
    /// model does not image a point.
    fn project<'py>(
        &self,
        py: Python<'py>,
        points: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = points.as_array();
        if p.ncols() != 3 {
            return Err(PyValueError::new_err("points must be an (N, 3) array"));
        }
        let model = self.camera.model();
        let mut out = Array2::from_elem((p.nrows(), 2), f64::NAN);
        for (i, row) in p.rows().into_iter().enumerate() {
            if let Some(px) = model.project(&Vector3::new(row[0], row[1], row[2])) {
                out[[i, 0]] = px.x;
                out[[i, 1]] = px.y;
            }
        }
        Ok(out.into_pyarray(py))
    }

    /// Unit rays (N, 3) in the camera frame of pixels (N, 2); NaN where a pixel has no ray.
    fn unproject<'py>(
        &self,
        py: Python<'py>,
        pixels: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let p = pixels.as_array();
        if p.ncols() != 2 {
            return Err(PyValueError::new_err("pixels must be an (N, 2) array"));
        }
        let model = self.camera.model();
        let mut out = Array2::from_elem((p.nrows(), 3), f64::NAN);
        for (i, row) in p.rows().into_iter().enumerate() {
            if let Some(ray) = model.unproject(&Point2::new(row[0], row[1])) {
                let ray = ray.normalize();
                for k in 0..3 {
                    out[[i, k]] = ray[k];
                }
            }
        }
        Ok(out.into_pyarray(py))
    }
}

/// `(N, J, 3)` as frames of optional joints (NaN marks a missing joint).
fn frames_of(a: &PyReadonlyArray3<'_, f64>) -> Vec<Vec<Option<[f64; 3]>>> {
    let a = a.as_array();
    a.outer_iter()
        .map(|f| {
            f.rows()
                .into_iter()
                .map(|r| {
                    let p = [r[0], r[1], r[2]];
                    p.iter().all(|v| v.is_finite()).then_some(p)
                })
                .collect()
        })
        .collect()
}

/// Per-joint errors of `pred` against `truth` (both (N, J, 3) metres, NaN where missing),
/// millimetres, as `hmdkit eval` computes them: `(mpjpe, pa_mpjpe)`, each the mean over every
/// scored joint of every frame (PA: after a per-frame similarity Procrustes alignment).
#[pyfunction]
fn joint_errors_mm(
    pred: PyReadonlyArray3<'_, f64>,
    truth: PyReadonlyArray3<'_, f64>,
) -> PyResult<(f64, f64)> {
    if pred.shape() != truth.shape() || pred.shape()[2] != 3 {
        return Err(PyValueError::new_err(format!(
            "pred {:?} and truth {:?} must both be (N, J, 3)",
            pred.shape(),
            truth.shape()
        )));
    }
    let (mut abs, mut pa) = (Vec::new(), Vec::new());
    for (p, t) in frames_of(&pred).iter().zip(&frames_of(&truth)) {
        let (a, b) = hmdkit::eval::frame_errors(p, t);
        abs.extend(a.into_iter().flatten());
        pa.extend(b.into_iter().flatten());
    }
    let mean = |v: &[f64]| hmdkit::util::mean(v).unwrap_or(f64::NAN);
    Ok((mean(&abs), mean(&pa)))
}

/// Joints of the world (N, 3, metres; NaN where missing) in the event camera's frame and
/// their pixels, through `T_event_from_world` (4 x 4): `(p_camera (N, 3), pixels (N, 2))`,
/// NaN where a joint is missing or not imaged, as `hmdkit gt run` computes them.
#[pyfunction]
fn world_to_camera<'py>(
    py: Python<'py>,
    camera: &Camera,
    t_event_from_world: PyReadonlyArray2<'py, f64>,
    joints_world: PyReadonlyArray2<'py, f64>,
) -> PyResult<(Array2Py<'py, f64>, Array2Py<'py, f64>)> {
    let m = t_event_from_world.as_array();
    if m.shape() != [4, 4] {
        return Err(PyValueError::new_err("T_event_from_world must be 4 x 4"));
    }
    let mut rows = [[0.0; 4]; 4];
    for (r, row) in rows.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = m[[r, c]];
        }
    }
    let iso = hmdkit::geometry::rows_to_iso(&rows);
    let w = joints_world.as_array();
    if w.ncols() != 3 {
        return Err(PyValueError::new_err(
            "joints_world must be an (N, 3) array",
        ));
    }
    let world: Vec<Option<nalgebra::Point3<f64>>> = w
        .rows()
        .into_iter()
        .map(|r| {
            let p = nalgebra::Point3::new(r[0], r[1], r[2]);
            p.iter().all(|v| v.is_finite()).then_some(p)
        })
        .collect();
    let ego = hmdkit::gt::transform::ego_joints(camera.camera.model(), &iso, &world, 180.0);
    let mut p_cam = Array2::from_elem((ego.len(), 3), f64::NAN);
    let mut px = Array2::from_elem((ego.len(), 2), f64::NAN);
    for (i, j) in ego.iter().enumerate() {
        if let Some(p) = j.p_camera {
            for k in 0..3 {
                p_cam[[i, k]] = p[k];
            }
        }
        if let Some(q) = j.pixel {
            px[[i, 0]] = q.x;
            px[[i, 1]] = q.y;
        }
    }
    Ok((p_cam.into_pyarray(py), px.into_pyarray(py)))
}

/// Every LNES frame of a recording at once, `(t_end_us (N,), frames (N, 2, 192, 256))`: for
/// short recordings; [`LnesWindows`] streams long ones.
#[pyfunction]
#[pyo3(signature = (path, window_ms = 33.0))]
fn lnes_frames<'py>(
    py: Python<'py>,
    path: PathBuf,
    window_ms: f64,
) -> PyResult<(Bound<'py, PyArray1<i64>>, Array4Py<'py>)> {
    let mut windows = LnesWindows::new(path, window_ms, None)?;
    let (w, h) = windows.spec.frame;
    let (mut t, mut data) = (Vec::new(), Vec::new());
    while let Some((t_end, _, _, frame)) = windows.__next__(py)? {
        t.push(t_end);
        data.extend(frame.readonly().as_array().iter().copied());
    }
    let n = t.len();
    let frames = Array4::from_shape_vec((n, 2, h as usize, w as usize), data)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok((t.into_pyarray(py), frames.into_pyarray(py)))
}

/// hmdkit's version and the kernels this CPU runs, as `hmdkit --version` names them.
#[pyfunction]
fn build_info() -> (String, String) {
    (
        env!("CARGO_PKG_VERSION").to_string(),
        hmdkit_kernels::kernel_path().to_string(),
    )
}

#[pymodule]
fn _hmdkit(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(read_event_columns, m)?)?;
    m.add_function(wrap_pyfunction!(joint_errors_mm, m)?)?;
    m.add_function(wrap_pyfunction!(world_to_camera, m)?)?;
    m.add_function(wrap_pyfunction!(lnes_frames, m)?)?;
    m.add_function(wrap_pyfunction!(build_info, m)?)?;
    m.add_class::<EventChunks>()?;
    m.add_class::<LnesWindows>()?;
    m.add_class::<Runner>()?;
    m.add_class::<Camera>()?;
    Ok(())
}
