//! The streaming runner behind `hmdkit run`: a reader thread decodes events, cuts windows and
//! builds LNES frames into a bounded queue; the calling thread runs the model. With
//! `realtime`, the reader replays the recording at its recorded speed, and from a live source
//! it reads as the data comes; in both it never waits for inference: a window that finds the
//! queue full is dropped and counted.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow};

use super::{Backend, Recurrence, StepOutput};
use crate::events::lnes::{LnesSpec, LnesWriter, Stride, WindowCutter};
use crate::events::{Event, EventSource};

/// What the loop around a pipelined model optimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A pose leaves as soon as its step ends: the loop waits on the model and the next window
    /// at once (live input and real-time replay).
    Latency,
    /// A pose leaves when the next window has been submitted, so that the two halves of a
    /// split model always overlap (offline files: the most poses per second).
    Throughput,
}

impl std::str::FromStr for Mode {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "latency" => Ok(Mode::Latency),
            "throughput" => Ok(Mode::Throughput),
            other => anyhow::bail!("{other:?}: expected latency or throughput"),
        }
    }
}

/// The longest a loop in [`Mode::Latency`] parks between looks at its steps and the queue.
/// The reader and a pipelined backend unpark it when a window or a pose is ready, so this
/// only bounds the cost of a wake-up that never comes.
const PARK: Duration = Duration::from_millis(2);

/// How `hmdkit run` cuts and paces windows.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// The LNES frames to make.
    pub spec: LnesSpec,
    /// How often a window is cut.
    pub stride: Stride,
    /// Reset the recurrence after a pause in the events longer than this, microseconds.
    pub reset_gap_us: i64,
    /// Replay a file at its recorded speed (and drop windows when inference falls behind).
    pub realtime: bool,
    /// A live source: never pace, drop windows when inference falls behind.
    pub live: bool,
    /// Windows the queue between reader and model holds.
    pub queue: usize,
    /// The frame of the model's `j3d`, overriding its contract (`None`: the contract's).
    pub j3d_frame: Option<super::J3dFrame>,
    /// `None`: [`Mode::Latency`] for live input and real-time replay, else
    /// [`Mode::Throughput`].
    pub mode: Option<Mode>,
}

impl RunOptions {
    /// The mode the loop runs in.
    pub fn mode(&self) -> Mode {
        self.mode.unwrap_or(if self.realtime || self.live {
            Mode::Latency
        } else {
            Mode::Throughput
        })
    }

    /// Whether the model runs as two pipelined halves: always in [`Mode::Throughput`], and in
    /// [`Mode::Latency`] when windows may come faster than one per window length (a stride
    /// shorter than the window, or counted in events). Run whole, a step barely gains from a
    /// second thread, so only the halves keep up with overlapping windows (140 poses/s); with
    /// one window after the other, the whole model's step is the shorter wait.
    pub fn pipelined(&self) -> bool {
        match self.mode() {
            Mode::Throughput => true,
            Mode::Latency => match self.stride {
                Stride::Window => false,
                Stride::Time(us) => us < self.spec.window_us,
                Stride::Events(_) => true,
            },
        }
    }
}

impl Default for RunOptions {
    /// EventEgo3D++'s LNES, non-overlapping windows, a reset after 100 ms without events, an
    /// offline file read as fast as the model goes, a queue of two windows.
    fn default() -> Self {
        Self {
            spec: LnesSpec::eventego3d(),
            stride: Stride::Window,
            reset_gap_us: 100_000,
            realtime: false,
            live: false,
            queue: 2,
            j3d_frame: None,
            mode: None,
        }
    }
}

/// A window ready for the model.
pub struct Window {
    /// End of the window, microseconds (source clock).
    pub t_end_us: i64,
    /// Events in the window.
    pub events: usize,
    /// The first event's time, microseconds.
    pub first_event_us: i64,
    /// The last event's time, microseconds.
    pub last_event_us: i64,
    /// `2 x 192 x 256` LNES frame.
    pub lnes: Vec<f32>,
    /// When the reader finished the window.
    pub ready: Instant,
    /// Windows dropped before this one because inference was behind (real time only).
    pub dropped_before: u64,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct RunStats {
    /// Windows the model ran on.
    pub steps: u64,
    /// Windows with no events (no pose is written).
    pub empty: u64,
    /// Windows dropped because inference was behind (real time only).
    pub dropped: u64,
    /// Recurrence resets after a gap.
    pub resets: u64,
    /// Events dropped for going back in time.
    pub non_monotonic: u64,
    /// Events outside the sensor (dropped).
    pub out_of_sensor: u64,
    /// Events with a corrupt timestamp (dropped).
    pub implausible_time: u64,
    /// Events read.
    pub events: u64,
    /// Why the source ended early, if it did.
    pub stopped: Option<String>,
    /// Model time per step and window-ready-to-pose latency, milliseconds.
    pub step_ms: Vec<f64>,
    /// Per pose, milliseconds from its window being ready to the pose being written.
    pub latency_ms: Vec<f64>,
    /// The whole run, seconds.
    pub wall_s: f64,
}

struct ReaderEnd {
    empty: u64,
    dropped: u64,
    non_monotonic: u64,
    out_of_sensor: u64,
    implausible_time: u64,
    events: u64,
    stopped: Option<String>,
}

fn read_windows(
    mut source: Box<dyn EventSource>,
    opts: RunOptions,
    tx: mpsc::SyncSender<Window>,
    model_loop: Option<std::thread::Thread>,
) -> Result<ReaderEnd> {
    // Only the loop in latency mode parks; an unpark would wake a channel's wait for nothing.
    let wake = || model_loop.as_ref().map(std::thread::Thread::unpark);
    let sensor = source.sensor_size().unwrap_or(opts.spec.sensor);
    let spec = LnesSpec {
        sensor,
        ..opts.spec
    };
    let mut cutter = WindowCutter::new(spec, opts.stride)?;
    let writer = LnesWriter::new(spec);
    let mut end = ReaderEnd {
        empty: 0,
        dropped: 0,
        non_monotonic: 0,
        out_of_sensor: 0,
        implausible_time: 0,
        events: 0,
        stopped: None,
    };
    let mut clock: Option<(Instant, i64)> = None;
    let mut closed = false;
    let mut emit = |t_end_us: i64, events: &[Event]| -> Result<()> {
        if closed {
            return Ok(());
        }
        if events.is_empty() {
            end.empty += 1;
            return Ok(());
        }
        if opts.realtime && !opts.live {
            let (t0, e0) = *clock.get_or_insert((Instant::now(), events[0].t_us));
            let due = t0 + Duration::from_micros((t_end_us - e0).max(0) as u64);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        let mut lnes = vec![0.0f32; spec.len()];
        writer.frame_on_zeros(events, &mut lnes);
        let w = Window {
            t_end_us,
            events: events.len(),
            first_event_us: events[0].t_us,
            last_event_us: events[events.len() - 1].t_us,
            lnes,
            ready: Instant::now(),
            dropped_before: end.dropped,
        };
        if opts.realtime || opts.live {
            match tx.try_send(w) {
                Ok(()) => {
                    wake();
                }
                Err(mpsc::TrySendError::Full(_)) => end.dropped += 1,
                Err(mpsc::TrySendError::Disconnected(_)) => closed = true,
            }
        } else if tx.send(w).is_ok() {
            wake();
        } else {
            closed = true;
        }
        Ok(())
    };
    // The decoder appends each batch straight into the cutter's buffer.
    while cutter.fill(|buf| source.next_batch(buf), &mut emit)? {}
    cutter.finish(&mut emit)?;
    end.events = cutter.events;
    end.empty += cutter.empty_skipped;
    end.non_monotonic = cutter.non_monotonic;
    end.out_of_sensor = cutter.out_of_sensor + source.out_of_sensor();
    end.implausible_time = source.implausible_time();
    end.stopped = source.stopped();
    Ok(end)
}

/// Run `backend` over `source`; `sink(window, output)` gets every pose in window order.
pub fn run_stream(
    source: Box<dyn EventSource>,
    backend: &mut dyn Backend,
    opts: RunOptions,
    sink: &mut dyn FnMut(&Window, &StepOutput) -> Result<()>,
) -> Result<RunStats> {
    let started = Instant::now();
    let (tx, rx) = mpsc::sync_channel::<Window>(opts.queue.max(1));
    let latency = opts.mode() == Mode::Latency;
    let model_loop = latency.then(std::thread::current);
    if let Some(t) = &model_loop {
        backend.wake_when_done(t.clone());
    }
    let reader = std::thread::Builder::new()
        .name("hmdkit-events".into())
        .spawn(move || read_windows(source, opts, tx, model_loop))
        .context("cannot start the event reader")?;
    let mut rec = Recurrence::new(opts.reset_gap_us);
    rec.j3d_frame = opts.j3d_frame;
    let mut stats = RunStats::default();
    // Windows submitted to a pipelined backend whose poses are not out yet, with the model
    // time spent on them so far; at most two are in flight.
    let mut waiting: std::collections::VecDeque<(Window, f64)> = Default::default();
    let mut finish = |w: &Window, out: &StepOutput, ms: f64, stats: &mut RunStats| {
        stats.step_ms.push(ms);
        sink(w, out)?;
        stats.latency_ms.push(w.ready.elapsed().as_secs_f64() * 1e3);
        stats.steps += 1;
        Ok::<(), anyhow::Error>(())
    };
    let mut run = || -> Result<()> {
        if latency {
            // Windows submitted and not yet out, with when their step started.
            let mut flight: std::collections::VecDeque<(Window, Instant)> = Default::default();
            // The oldest window's pose out, its model time counted from its submission.
            macro_rules! out_oldest {
                ($out:expr) => {{
                    let (w, started) = flight.pop_front().expect("a window in flight");
                    finish(&w, &$out, started.elapsed().as_secs_f64() * 1e3, &mut stats)?;
                }};
            }
            loop {
                // The oldest pose goes out the moment its step ends...
                if !flight.is_empty()
                    && let Some(out) = rec.receive_within(backend, Duration::ZERO)?
                {
                    out_oldest!(out);
                    continue;
                }
                // ...and a new window starts as soon as it is there.
                let next = if flight.is_empty() {
                    rx.recv().map_err(|_| ())
                } else {
                    match rx.try_recv() {
                        Ok(w) => Ok(w),
                        Err(mpsc::TryRecvError::Empty) => {
                            // Neither is ready: until the reader or the backend unparks us.
                            std::thread::park_timeout(PARK);
                            continue;
                        }
                        Err(mpsc::TryRecvError::Disconnected) => Err(()),
                    }
                };
                let Ok(w) = next else {
                    // The stream ended: what is in flight comes out in order.
                    while !flight.is_empty() {
                        let out = rec.receive(backend)?;
                        out_oldest!(out);
                    }
                    return Ok(());
                };
                // At most two steps in flight: the oldest must end before a third starts.
                while flight.len() >= 2 {
                    let out = rec.receive(backend)?;
                    out_oldest!(out);
                }
                let t = Instant::now();
                match rec.submit(backend, &w.lnes, w.first_event_us, w.last_event_us)? {
                    Some(out) => finish(&w, &out, t.elapsed().as_secs_f64() * 1e3, &mut stats)?,
                    None => flight.push_back((w, t)),
                }
            }
        }
        // Every window, then the end of the stream (None), which drains what is waiting.
        for w in rx.iter().map(Some).chain([None]) {
            let in_flight = if let Some(w) = w {
                let t = Instant::now();
                match rec.submit(backend, &w.lnes, w.first_event_us, w.last_event_us)? {
                    Some(out) => finish(&w, &out, t.elapsed().as_secs_f64() * 1e3, &mut stats)?,
                    None => waiting.push_back((w, t.elapsed().as_secs_f64() * 1e3)),
                }
                1
            } else {
                0
            };
            while waiting.len() > in_flight {
                let (w, ms) = waiting.pop_front().expect("a window is waiting");
                let t = Instant::now();
                let out = rec.receive(backend)?;
                finish(&w, &out, ms + t.elapsed().as_secs_f64() * 1e3, &mut stats)?;
            }
        }
        Ok(())
    };
    let failure = run().err();
    drop(rx);
    let end = reader
        .join()
        .map_err(|_| anyhow!("the event reader panicked"))?;
    if let Some(e) = failure {
        return Err(e);
    }
    let end = end?;
    stats.empty = end.empty;
    stats.dropped = end.dropped;
    stats.non_monotonic = end.non_monotonic;
    stats.out_of_sensor = end.out_of_sensor;
    stats.implausible_time = end.implausible_time;
    stats.events = end.events;
    stats.stopped = end.stopped;
    stats.resets = rec.resets;
    stats.wall_s = started.elapsed().as_secs_f64();
    Ok(stats)
}
