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
        file: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Report gaps between events longer than this, milliseconds.
        #[arg(long, default_value_t = 100.0)]
        gap_ms: f64,
    },
}

pub fn run(c: Command) -> Result<()> {
    match c {
        Command::Info { file, json, gap_ms } => {
            let s = crate::events::stats_of_file(&file, (gap_ms * 1e3) as i64)?;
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
            println!("{}", file.display());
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
                "  dropped     {} outside the sensor, {} non-monotonic",
                s.out_of_bounds, s.non_monotonic
            );
            if let Some(why) = &s.stopped {
                eprintln!("warning: {}: decoding stopped early: {why}", file.display());
            }
            Ok(())
        }
    }
}
