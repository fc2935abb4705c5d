//! Messages from the library (the `log` facade) on stderr: warnings always, `-v` adds what
//! each stage does, `-vv` (or `HMDKIT_DEBUG=1`) debugging detail. `error:` and `warning:` are
//! coloured on a terminal only (anstream: not when stderr is a pipe or a file, nor with
//! `NO_COLOR` set), as clap colours its own messages.

use log::{Level, LevelFilter, Log, Metadata, Record};

struct Stderr;

impl Log for Stderr {
    fn enabled(&self, metadata: &Metadata) -> bool {
        metadata.level() <= log::max_level()
    }

    fn log(&self, record: &Record) {
        if !self.enabled(record.metadata()) {
            return;
        }
        match record.level() {
            Level::Error => error(record.args()),
            Level::Warn => {
                let s = anstyle::AnsiColor::Yellow.on_default().bold();
                anstream::eprintln!("{s}warning:{s:#} {}", record.args())
            }
            Level::Info => eprintln!("{}", record.args()),
            Level::Debug | Level::Trace => eprintln!("debug: {}", record.args()),
        }
    }

    fn flush(&self) {}
}

/// Print `error: <message>` on stderr, the label in red on a terminal.
pub fn error(message: impl std::fmt::Display) {
    let s = anstyle::AnsiColor::Red.on_default().bold();
    anstream::eprintln!("{s}error:{s:#} {message}");
}

/// Install the logger: warnings, plus `verbose` levels of detail.
pub fn init(verbose: u8) {
    let debug_env = std::env::var_os("HMDKIT_DEBUG").is_some();
    let level = match (verbose, debug_env) {
        (_, true) | (2.., _) => LevelFilter::Debug,
        (1, _) => LevelFilter::Info,
        _ => LevelFilter::Warn,
    };
    // A second call (none in the binary) keeps the first logger.
    if log::set_logger(&Stderr).is_ok() {
        log::set_max_level(level);
    }
}
