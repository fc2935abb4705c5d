//! LNES frames (EventEgo3D++'s input): for the events of a window, channel `p` (0 = OFF,
//! 1 = ON) at the resized pixel `(floor(x * W / width), floor(y * H / height))` holds
//! `1 - (t_newest - t) / T`, the newest write winning, with `t_newest` the newest event of the
//! window and `T` the window length. Frames are `2 x H x W`, channel first, `f32` in `[0, 1]`.

use std::ops::Range;

use anyhow::{Result, ensure};

use super::Event;

/// Sizes and window length of the LNES frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LnesSpec {
    /// Sensor size.
    pub sensor: (u32, u32),
    /// Frame size `(W, H)`: 256x192 for EventEgo3D++.
    pub frame: (u32, u32),
    /// Window length `T`, microseconds (33 ms).
    pub window_us: i64,
}

impl LnesSpec {
    /// EventEgo3D++'s: a 640x480 sensor to 256x192, T = 33 ms.
    pub fn eventego3d() -> Self {
        Self {
            sensor: (640, 480),
            frame: (256, 192),
            window_us: 33_000,
        }
    }

    /// Values per frame (`2 x H x W`).
    pub fn len(&self) -> usize {
        2 * (self.frame.0 * self.frame.1) as usize
    }

    /// Whether the frame has no cells.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Fill `out` (`2 x H x W`) with the LNES frame of `events` (time-ordered: the last one is the
/// newest); events outside the sensor are skipped. `false` for an empty window (the frame is
/// then all zeros). For many frames, [`LnesWriter`] builds the resize tables once.
pub fn lnes_frame(events: &[Event], spec: &LnesSpec, out: &mut [f32]) -> bool {
    LnesWriter::new(*spec).frame(events, out)
}

/// Writes LNES frames of one [`LnesSpec`], with its resize tables built once.
#[derive(Debug, Clone)]
pub struct LnesWriter {
    spec: LnesSpec,
    /// `floor(x * W / width)` per sensor column.
    cols: Vec<u32>,
    /// `floor(y * H / height) * W` per sensor row.
    rows: Vec<u32>,
}

impl LnesWriter {
    /// A writer of frames of `spec`.
    pub fn new(spec: LnesSpec) -> Self {
        let (w, h) = (spec.frame.0 as usize, spec.frame.1 as usize);
        let (sw, sh) = (spec.sensor.0 as usize, spec.sensor.1 as usize);
        Self {
            spec,
            cols: (0..sw).map(|x| (x * w / sw) as u32).collect(),
            rows: (0..sh).map(|y| (y * h / sh * w) as u32).collect(),
        }
    }

    /// As [`lnes_frame`].
    pub fn frame(&self, events: &[Event], out: &mut [f32]) -> bool {
        out.fill(0.0);
        self.frame_on_zeros(events, out)
    }

    /// [`lnes_frame`] into a frame that is all zeros already (for example a fresh
    /// `vec![0.0; spec.len()]`): only the cells of `events` are written.
    pub fn frame_on_zeros(&self, events: &[Event], out: &mut [f32]) -> bool {
        let Some(newest) = events.last().map(|e| e.t_us) else {
            return false;
        };
        let plane = [0, self.spec.frame.0 * self.spec.frame.1];
        let inv_t = 1.0 / self.spec.window_us as f64;
        for e in events {
            // Negative coordinates read as 32768 and above, outside any table.
            let (Some(&col), Some(&row)) = (
                self.cols.get(e.x as u16 as usize),
                self.rows.get(e.y as u16 as usize),
            ) else {
                continue;
            };
            let v = 1.0 - (newest - e.t_us) as f64 * inv_t;
            out[(plane[e.on as usize] + row + col) as usize] = v.clamp(0.0, 1.0) as f32;
        }
        true
    }
}

/// How windows are cut from a stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Stride {
    /// Non-overlapping windows `[t0 + kT, t0 + (k + 1)T)` from the first event `t0`.
    Window,
    /// A window of length `T` ending every `stride_us` (e.g. 7 ms for 140 Hz updates).
    Time(i64),
    /// A window of length `T` ending at every `n`-th event.
    Events(usize),
}

/// The windows of a time-ordered event slice: `(end of the window in microseconds, the index
/// range of its events)`. Windows with no events are included (empty ranges).
pub fn windows(
    events: &[Event],
    spec: &LnesSpec,
    stride: Stride,
) -> Result<Vec<(i64, Range<usize>)>> {
    ensure!(spec.window_us > 0, "the LNES window must be positive");
    let Some(t0) = events.first().map(|e| e.t_us) else {
        return Ok(Vec::new());
    };
    let t_last = events.last().map(|e| e.t_us).unwrap_or(t0);
    // First index with t >= `t`.
    let lower = |t: i64| events.partition_point(|e| e.t_us < t);
    let mut out = Vec::new();
    match stride {
        Stride::Window => {
            let mut k = 0i64;
            loop {
                let (a, b) = (t0 + k * spec.window_us, t0 + (k + 1) * spec.window_us);
                if a > t_last {
                    break;
                }
                out.push((b, lower(a)..lower(b)));
                k += 1;
            }
        }
        Stride::Time(s) => {
            ensure!(s > 0, "the time stride must be positive");
            let mut end = t0 + s;
            while end <= t_last + s {
                out.push((end, lower(end - spec.window_us)..lower(end)));
                end += s;
            }
        }
        Stride::Events(n) => {
            ensure!(n > 0, "the event stride must be positive");
            let mut i = n;
            while i <= events.len() {
                let end = events[i - 1].t_us + 1;
                out.push((end, lower(end - spec.window_us)..i));
                i += n;
            }
        }
    }
    Ok(out)
}

/// Empty windows in a row beyond which [`WindowCutter`] counts them without emitting each.
const SKIP_EMPTY_AFTER: i64 = 1024;

/// Cuts windows from a stream of event batches, as [`windows`] does from a whole slice, with
/// memory bounded by one window of events and one batch. Events outside the spec's sensor and
/// events that go back in time are dropped and counted.
///
/// A decoder can append its batch straight into the cutter's buffer ([`WindowCutter::fill`]):
/// the events are then checked and cut where they lie, with no copy.
pub struct WindowCutter {
    spec: LnesSpec,
    stride: Stride,
    /// Kept events; the live ones (still in some future window) are `buf[start..]`.
    buf: Vec<Event>,
    start: usize,
    /// End of the next window (time strides), microseconds.
    next_end: Option<i64>,
    seen: usize,
    /// Time of the newest kept event, microseconds (`i64::MIN` before the first).
    last_t: i64,
    /// Events inside the sensor (the ones dropped for their time included).
    pub events: u64,
    /// Events dropped for lying outside the spec's sensor.
    pub out_of_sensor: u64,
    /// Events dropped because they were earlier than their predecessor.
    pub non_monotonic: u64,
    /// Empty windows (time strides) counted but not emitted: a pause of more than 1024 windows
    /// is stepped over in one go, so that a jump in time (a pause of hours, a corrupt
    /// timestamp) costs nothing.
    pub empty_skipped: u64,
}

/// The events of `live` with `t >= from` (`live` time-ordered).
fn since(live: &[Event], from: i64) -> &[Event] {
    &live[live.partition_point(|e| e.t_us < from)..]
}

impl WindowCutter {
    /// A cutter of windows of `spec` every `stride`; a window or stride of zero is an error.
    pub fn new(spec: LnesSpec, stride: Stride) -> Result<Self> {
        ensure!(spec.window_us > 0, "the LNES window must be positive");
        match stride {
            Stride::Time(s) => ensure!(s > 0, "the time stride must be positive"),
            Stride::Events(n) => ensure!(n > 0, "the event stride must be positive"),
            Stride::Window => {}
        }
        Ok(Self {
            spec,
            stride,
            buf: Vec::new(),
            start: 0,
            next_end: None,
            seen: 0,
            last_t: i64::MIN,
            events: 0,
            out_of_sensor: 0,
            non_monotonic: 0,
            empty_skipped: 0,
        })
    }

    fn step_us(&self) -> i64 {
        match self.stride {
            Stride::Time(s) => s,
            _ => self.spec.window_us,
        }
    }

    /// Feed a batch; `emit(window end in microseconds, the window's events)` is called for
    /// every window that is complete.
    pub fn push(
        &mut self,
        events: &[Event],
        emit: &mut dyn FnMut(i64, &[Event]) -> Result<()>,
    ) -> Result<()> {
        let from = self.buf.len();
        self.buf.extend_from_slice(events);
        self.cut(from, emit)
    }

    /// Let `read` append a batch to the cutter's buffer (as [`super::EventSource::next_batch`]
    /// does), then cut it as [`WindowCutter::push`] does; returns what `read` returned. The
    /// events `read` appended before an error are cut too.
    pub fn fill(
        &mut self,
        read: impl FnOnce(&mut Vec<Event>) -> Result<bool>,
        emit: &mut dyn FnMut(i64, &[Event]) -> Result<()>,
    ) -> Result<bool> {
        let from = self.buf.len();
        let more = read(&mut self.buf);
        // `read` may only append (a source that does otherwise is a bug, not bad input).
        ensure!(
            self.buf.len() >= from,
            "the event source removed buffered events"
        );
        self.cut(from, emit)?;
        more
    }

    /// Check the events `buf[from..]` in place (compacting over the dropped ones) and emit the
    /// windows they complete.
    fn cut(
        &mut self,
        from: usize,
        emit: &mut dyn FnMut(i64, &[Event]) -> Result<()>,
    ) -> Result<()> {
        let mut kept = from;
        let res = self.scan(from, &mut kept, emit);
        // After an error from `emit`, the events not scanned yet are dropped.
        self.buf.truncate(kept);
        if self.start > 4096 && self.start * 2 > self.buf.len() {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        res
    }

    fn scan(
        &mut self,
        from: usize,
        kept: &mut usize,
        emit: &mut dyn FnMut(i64, &[Event]) -> Result<()>,
    ) -> Result<()> {
        let t_win = self.spec.window_us;
        let step = self.step_us();
        if !matches!(self.stride, Stride::Events(_)) && self.clean(from) {
            return self.cut_clean(from, kept, emit);
        }
        let (mut k, mut last_t) = (*kept, self.last_t);
        let (mut inside, mut outside, mut late) = (0u64, 0u64, 0u64);
        let mut res = Ok(());
        for i in from..self.buf.len() {
            let e = self.buf[i];
            if !e.in_sensor(self.spec.sensor) {
                outside += 1;
                continue;
            }
            inside += 1;
            if e.t_us < last_t {
                late += 1;
                continue;
            }
            last_t = e.t_us;
            if let Stride::Events(n) = self.stride {
                self.buf[k] = e;
                k += 1;
                self.seen += 1;
                let live = &self.buf[self.start..k];
                let end = e.t_us + 1;
                if self.seen.is_multiple_of(n)
                    && let Err(err) = emit(end, since(live, end - t_win))
                {
                    res = Err(err);
                    break;
                }
                self.start += live.partition_point(|e| e.t_us < end - t_win);
                continue;
            }
            let end = *self.next_end.get_or_insert(e.t_us + step);
            if e.t_us >= end
                && let Err(err) = self.emit_ended(e.t_us, k, emit)
            {
                res = Err(err);
                break;
            }
            if k != i {
                self.buf[k] = e;
            }
            k += 1;
        }
        self.out_of_sensor += outside;
        *kept = k;
        self.last_t = last_t;
        self.events += inside;
        self.non_monotonic += late;
        res
    }

    /// Whether every event of `buf[from..]` lies inside the sensor and none goes back in time
    /// (the usual batch): one pass with no branch per event.
    fn clean(&self, from: usize) -> bool {
        let (w, h) = self.spec.sensor;
        // `Event::in_sensor` with negative coordinates read as 32768 and above, which is the
        // same test for any sensor up to 32768 wide and vectorises where the signed one did
        // not (decode + LNES 54 -> 49 M events/s with it). Larger sensors take the scan.
        if w > 1 << 15 || h > 1 << 15 {
            return false;
        }
        let new = &self.buf[from..];
        let inside = new.iter().fold(true, |ok, e| {
            ok & ((e.x as u16 as u32) < w) & ((e.y as u16 as u32) < h)
        });
        let mut prev = self.last_t;
        let ordered = new.iter().fold(true, |ok, e| {
            let in_order = e.t_us >= prev;
            prev = e.t_us;
            ok & in_order
        });
        inside && ordered
    }

    /// [`WindowCutter::scan`] of a clean batch (time strides): every event is kept, and the
    /// windows it completes are cut by binary searches for their ends.
    fn cut_clean(
        &mut self,
        from: usize,
        kept: &mut usize,
        emit: &mut dyn FnMut(i64, &[Event]) -> Result<()>,
    ) -> Result<()> {
        let len = self.buf.len();
        *kept = len;
        let Some(last) = self.buf[from..].last().map(|e| e.t_us) else {
            return Ok(());
        };
        self.events += (len - from) as u64;
        self.last_t = last;
        let step = self.step_us();
        self.next_end.get_or_insert(self.buf[from].t_us + step);
        self.emit_ended(last, len, emit)
    }

    /// Emit every window (time strides) that ends at or before `t`, each of the kept events
    /// `buf[start..upto]` (time-ordered) before its end, and move `start` past the events no
    /// later window holds.
    fn emit_ended(
        &mut self,
        t: i64,
        upto: usize,
        emit: &mut dyn FnMut(i64, &[Event]) -> Result<()>,
    ) -> Result<()> {
        let (t_win, step) = (self.spec.window_us, self.step_us());
        let Some(mut end) = self.next_end else {
            return Ok(());
        };
        while t >= end {
            let pending = &self.buf[self.start..upto];
            // Every window that ends at or before the next kept event (or `t`, with none kept)
            // is empty: a long run of them is counted and stepped over in one go.
            let next_t = pending.first().map_or(t, |e| e.t_us);
            if next_t >= end {
                let n = (next_t - end) / step + 1;
                if n > SKIP_EMPTY_AFTER {
                    self.empty_skipped += n as u64;
                    end += n * step;
                    self.next_end = Some(end);
                    continue;
                }
            }
            let live = &pending[..pending.partition_point(|e| e.t_us < end)];
            let res = emit(end, since(live, end - t_win));
            end += step;
            self.next_end = Some(end);
            self.start += live.partition_point(|e| e.t_us < end - t_win);
            res?;
        }
        Ok(())
    }

    /// Emit the last, partly filled window (time strides) at the end of the stream.
    pub fn finish(&mut self, emit: &mut dyn FnMut(i64, &[Event]) -> Result<()>) -> Result<()> {
        if let Some(end) = self.next_end.take()
            && !matches!(self.stride, Stride::Events(_))
        {
            emit(
                end,
                since(&self.buf[self.start..], end - self.spec.window_us),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ev(t_us: i64, x: i16, y: i16, on: bool) -> Event {
        Event { t_us, x, y, on }
    }

    #[test]
    fn hand_computed_frame() {
        let spec = LnesSpec::eventego3d();
        let mut f = vec![0.0; spec.len()];
        // Cells: (3, 3) -> (1, 1); (639, 479) -> (255, 191); (2, 2) -> (0, 0); (3, 2) -> (1, 0);
        // (4, 4) -> (1, 1) again, overwriting the event at t = 1000.
        let events = [
            ev(1_000, 3, 3, true),
            ev(12_000, 639, 479, false),
            ev(23_500, 2, 2, true),
            ev(34_000, 3, 2, true),
            ev(34_000, 4, 4, true),
        ];
        assert!(lnes_frame(&events, &spec, &mut f));
        let at = |c: usize, x: usize, y: usize| f[(c * 192 + y) * 256 + x];
        assert_eq!(at(1, 1, 1), 1.0);
        assert!((at(0, 255, 191) - (1.0 - 22_000.0 / 33_000.0) as f32).abs() < 1e-7);
        assert!((at(1, 0, 0) - (1.0 - 10_500.0 / 33_000.0) as f32).abs() < 1e-7);
        assert_eq!(at(1, 1, 0), 1.0);
        assert_eq!(f.iter().filter(|v| **v != 0.0).count(), 4);
        assert!(!lnes_frame(&[], &spec, &mut f));
        assert!(f.iter().all(|v| *v == 0.0));
    }

    /// The windows a cutter emits for `events` fed in batches of 313 by `feed`, and the cutter.
    fn cut_in_batches(
        spec: LnesSpec,
        stride: Stride,
        events: &[Event],
        feed: impl Fn(&mut WindowCutter, &[Event], &mut dyn FnMut(i64, &[Event]) -> Result<()>),
    ) -> (Vec<(i64, Vec<Event>)>, WindowCutter) {
        let mut got = Vec::new();
        let mut cutter = WindowCutter::new(spec, stride).unwrap();
        let mut emit = |end: i64, w: &[Event]| {
            got.push((end, w.to_vec()));
            Ok(())
        };
        for batch in events.chunks(313) {
            feed(&mut cutter, batch, &mut emit);
        }
        cutter.finish(&mut emit).unwrap();
        (got, cutter)
    }

    #[test]
    fn streaming_cutter_equals_windows() {
        let spec = LnesSpec {
            window_us: 1_000,
            ..LnesSpec::eventego3d()
        };
        // A stream with a long gap and repeated timestamps.
        let mut t = 5_000i64;
        let mut events = Vec::new();
        for i in 0..5_000u32 {
            t += [0, 1, 3, 17, 250][(i % 5) as usize] + if i == 2_500 { 7_777 } else { 0 };
            events.push(ev(t, (i % 640) as i16, (i % 480) as i16, i % 3 == 0));
        }
        for stride in [
            Stride::Window,
            Stride::Time(333),
            Stride::Time(2_500),
            Stride::Events(97),
        ] {
            let want: Vec<(i64, Vec<Event>)> = windows(&events, &spec, stride)
                .unwrap()
                .into_iter()
                .map(|(end, r)| (end, events[r].to_vec()))
                .collect();
            let (got, _) = cut_in_batches(spec, stride, &events, |cutter, batch, emit| {
                cutter.push(batch, emit).unwrap()
            });
            assert_eq!(got.len(), want.len(), "{stride:?}");
            assert!(got == want, "{stride:?}");
            // The same through `fill`, with events outside the sensor and events that go back
            // in time mixed in: they are dropped where they lie, counted, and change nothing.
            // Only some stretches are dirty, so that batches take both the clean path and
            // the scan, in turn.
            let (mut dirty, mut outside, mut late) = (Vec::new(), 0, 0);
            for (i, e) in events.iter().enumerate() {
                dirty.push(*e);
                if (i / 700) % 3 == 1 {
                    continue;
                }
                match i % 7 {
                    0 => dirty.push(ev(e.t_us, 640, 5, true)),
                    3 => dirty.push(ev(e.t_us, 5, -1, false)),
                    5 => dirty.push(ev(e.t_us - 1, 1, 1, true)),
                    _ => continue,
                }
                if i % 7 == 5 {
                    late += 1;
                } else {
                    outside += 1;
                }
            }
            let (got, cutter) = cut_in_batches(spec, stride, &dirty, |cutter, batch, emit| {
                let read = |buf: &mut Vec<Event>| {
                    buf.extend_from_slice(batch);
                    Ok(true)
                };
                assert!(cutter.fill(read, emit).unwrap());
            });
            assert!(got == want, "fill {stride:?}");
            assert_eq!(cutter.out_of_sensor, outside, "{stride:?}");
            assert_eq!(cutter.non_monotonic, late, "{stride:?}");
            assert_eq!(cutter.events as usize, events.len() + late as usize);
        }
        // Events that go back in time are dropped and counted.
        let mut cutter = WindowCutter::new(spec, Stride::Window).unwrap();
        let back = [ev(10, 0, 0, true), ev(5, 0, 0, true), ev(11, 0, 0, true)];
        cutter.push(&back, &mut |_, _| Ok(())).unwrap();
        assert_eq!(cutter.non_monotonic, 1);
    }

    /// A jump of 2^50 us (a corrupt timestamp, or a pause of decades) inside one batch and
    /// between batches: the empty windows are counted, not emitted one by one, and the
    /// windows with events are the ones `windows` gives around the jump.
    #[test]
    fn a_jump_in_time_is_stepped_over() {
        let spec = LnesSpec {
            window_us: 1_000,
            ..LnesSpec::eventego3d()
        };
        let far = 1i64 << 50;
        let mut events: Vec<Event> = (0..50).map(|i| ev(100 * i, 1, 1, true)).collect();
        events.extend((0..50).map(|i| ev(far + 100 * i, 2, 2, false)));
        for stride in [Stride::Window, Stride::Time(333)] {
            for batch in [7, 1000] {
                let mut cutter = WindowCutter::new(spec, stride).unwrap();
                let mut got = Vec::new();
                let mut emit = |end: i64, w: &[Event]| {
                    if !w.is_empty() {
                        got.push((end, w.to_vec()));
                    }
                    Ok(())
                };
                for b in events.chunks(batch) {
                    cutter.push(b, &mut emit).unwrap();
                }
                cutter.finish(&mut emit).unwrap();
                // No window mixes the two sides of the jump, each side's events all arrive,
                // and only windows near events were emitted.
                assert!(got.len() < 1_000, "{stride:?}: {} windows", got.len());
                let mut seen = std::collections::BTreeSet::new();
                for (end, w) in &got {
                    let far_side = w[0].t_us >= far;
                    assert!(w.iter().all(|e| (e.t_us >= far) == far_side), "{stride:?}");
                    assert!(w.iter().all(|e| e.t_us < *end && e.t_us >= end - 1_000));
                    seen.extend(w.iter().map(|e| e.t_us));
                }
                assert_eq!(seen.len(), events.len(), "{stride:?}");
                let step = match stride {
                    Stride::Time(s) => s,
                    _ => spec.window_us,
                };
                assert!(
                    cutter.empty_skipped as i64 >= far / step - 100,
                    "{stride:?} {batch}: {} vs {}",
                    cutter.empty_skipped,
                    far / step
                );
            }
        }
    }

    #[test]
    fn windows_by_time_and_count() {
        let spec = LnesSpec {
            window_us: 10,
            ..LnesSpec::eventego3d()
        };
        let events: Vec<Event> = [0, 3, 9, 10, 25, 26]
            .iter()
            .map(|t| ev(*t, 0, 0, true))
            .collect();
        let w = windows(&events, &spec, Stride::Window).unwrap();
        assert_eq!(w, vec![(10, 0..3), (20, 3..4), (30, 4..6)]);
        let w = windows(&events, &spec, Stride::Time(7)).unwrap();
        assert_eq!(w[0], (7, 0..2));
        assert_eq!(w[1], (14, 2..4)); // [4, 14)
        let w = windows(&events, &spec, Stride::Events(2)).unwrap();
        assert_eq!(w, vec![(4, 0..2), (11, 1..4), (27, 4..6)]);
    }
}
