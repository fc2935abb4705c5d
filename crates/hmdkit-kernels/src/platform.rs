//! Process set-up that needs libc.

/// Give SIGPIPE its default action back, so that a reader closing the pipe early
/// (`hmdkit events info ... | head`) ends the process quietly, as it ends other Unix tools,
/// instead of a panic inside `println!` (Rust ignores SIGPIPE by default). Call it first in
/// `main`, before any other thread starts. Does nothing off Unix.
pub fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: restoring the default action of one signal; called before other threads exist,
    // so no handler is being changed under a running thread.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// The largest peak resident memory of any child process this process has waited for,
/// kibibytes (`getrusage(RUSAGE_CHILDREN)`; `None` off Unix or when the call fails). The
/// live-input tests bound `hmdkit run`'s memory with it.
pub fn children_peak_rss_kib() -> Option<u64> {
    #[cfg(unix)]
    {
        // SAFETY: an all-zero `rusage` is a valid value of the plain C struct, and
        // getrusage only writes the struct it is given.
        let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
        let ok = unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut usage) } == 0;
        ok.then(|| u64::try_from(usage.ru_maxrss).unwrap_or(0))
    }
    #[cfg(not(unix))]
    None
}
