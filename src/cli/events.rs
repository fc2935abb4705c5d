use std::path::PathBuf;

use anyhow::Result;

#[derive(clap::Subcommand)]
pub enum Command {
    /// What a recording holds: sensor size, events, ON events, time span, gaps, bad events.
    #[command(
        after_help = "Example:\n  hmdkit events info recording.aedat4 --json\n\n\
Decodes the whole file as a stream (bounded memory). Events outside the declared sensor size \
are dropped and counted; events earlier than their predecessor are counted as non-monotonic; \
gaps longer than --gap-ms are counted. A truncated or corrupt file ends at the last good \
packet with a message."
    )]
    Info {
        /// A recording, `tcp://host:port` (DV's network stream) or `-` (stdin).
        file: String,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Report gaps between events longer than this, milliseconds.
        #[arg(long, default_value_t = 100.0, value_parser = super::parse_ms)]
        gap_ms: f64,
    },
    /// Convert a recording to AEDAT 4 (.aedat4) or the authors' events.h5 (.h5).
    #[command(
        after_help = "Example:\n  hmdkit events convert recording.aedat4 seq01/events.h5 --gt gt/seq01/sequence.json\n  \
hmdkit events convert tcp://localhost:7777 live.aedat4   # record DV's network stream\n\n\
Reads any input hmdkit decodes (.aedat4, .raw EVT 3.0, .mcap ROS 2 bag, .h5) as a stream and \
writes .aedat4 (LZ4 packets of 8192 events) or events.h5 (dataset `event`, int64 rows x, y, t us, \
p, frame_index, plus the sensor size beside it: event_meta.json for an output named events.h5, \
NAME.event_meta.json for any other NAME.h5). frame_index is the ground-truth frame an event \
belongs to: the first frame of --gt (hmdkit's sequence.json) whose time is at or after the \
event, so frame k holds the events after frame k-1 up to frame k. Events after the last frame \
get the number of frames (one past the end: the authors' loader finds no pose for them and \
treats them as unannotated; -1 would mean their last frame); without --gt every event gets -1. Events outside the sensor and events earlier than their predecessor are dropped \
and counted. The output appears whole at the end, or not at all."
    )]
    Convert {
        /// A recording, `tcp://host:port` (DV's network stream: records it until it closes) or
        /// `-` (stdin).
        input: String,
        /// The file to write: `.aedat4`, or `.h5` (the authors' events.h5 layout).
        output: PathBuf,
        /// hmdkit sequence.json whose frame times give events.h5's frame_index.
        #[arg(long)]
        gt: Option<PathBuf>,
        /// Sensor size WxH when the input does not declare one.
        #[arg(long, default_value = "640x480")]
        sensor: String,
    },
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Convert {
            input,
            output,
            gt,
            sensor,
        } => {
            let frame_times_us = match &gt {
                Some(p) => Some(crate::gt::sequence::Sequence::read(p)?.frame_times_us()),
                None => None,
            };
            let fallback = super::run::parse_size(&sensor)?;
            let r = crate::events::convert::convert_source(
                crate::events::open_source(&input, None)?.0,
                &output,
                fallback,
                frame_times_us.as_deref(),
            )?;
            println!(
                "{} -> {}: {} events written; dropped {} outside the {}x{} sensor, {} non-monotonic, \
                 {} with a corrupt timestamp{}",
                input,
                output.display(),
                r.written,
                r.out_of_sensor,
                r.sensor.0,
                r.sensor.1,
                r.non_monotonic,
                r.implausible_time,
                if frame_times_us.is_some() {
                    format!(
                        "; {} after the last ground-truth frame (frame_index {})",
                        r.after_last_frame,
                        frame_times_us.as_ref().map_or(0, |f| f.len())
                    )
                } else {
                    String::new()
                }
            );
            if !r.sensor_declared {
                eprintln!(
                    "note: {input} declares no sensor size: events were kept inside {}x{} \
                     (--sensor)",
                    r.sensor.0, r.sensor.1
                );
            }
            if let Some(why) = r.stopped {
                log::warn!("{}: decoding stopped early: {why}", input);
            }
            Ok(())
        }
        Command::Info { file, json, gap_ms } => {
            let s = crate::events::stats_of_source(
                crate::events::open_source(&file, None)?.0,
                (gap_ms * 1e3) as i64,
            )?;
            if json {
                println!("{}", serde_json::to_string_pretty(&s)?);
                return Ok(());
            }
            let span = match (s.first, s.last) {
                (Some(a), Some(b)) => {
                    format!("{} .. {} us ({:.3} s)", a.0, b.0, (b.0 - a.0) as f64 * 1e-6)
                }
                _ => "no events".into(),
            };
            println!("{}", file);
            println!(
                "  sensor      {}",
                s.sensor
                    .map_or("not declared".into(), |(w, h)| format!("{w}x{h}"))
            );
            println!(
                "  events      {} ({} ON, {} OFF)",
                s.events,
                s.on,
                s.events - s.on
            );
            println!("  time        {span}");
            if let Some(f) = s.first {
                println!(
                    "  first       t {} us, x {}, y {}, {}",
                    f.0,
                    f.1,
                    f.2,
                    if f.3 { "ON" } else { "OFF" }
                );
            }
            if let Some(l) = s.last {
                println!(
                    "  last        t {} us, x {}, y {}, {}",
                    l.0,
                    l.1,
                    l.2,
                    if l.3 { "ON" } else { "OFF" }
                );
            }
            println!(
                "  gaps        {} longer than {gap_ms} ms (longest {:.3} ms)",
                s.gaps,
                s.longest_gap_us as f64 * 1e-3
            );
            println!(
                "  dropped     {} outside the sensor, {} non-monotonic, {} with a corrupt timestamp",
                s.out_of_bounds, s.non_monotonic, s.implausible_time
            );
            if let Some(why) = &s.stopped {
                log::warn!("{}: decoding stopped early: {why}", file);
            }
            Ok(())
        }
    }
}
