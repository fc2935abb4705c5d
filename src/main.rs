fn main() {
    // A reader that closes the pipe early (`hmdkit events info ... | head`) ends the process
    // quietly, as it ends other Unix tools, instead of a panic inside `println!`.
    #[cfg(unix)]
    // SAFETY: restoring the default action of one signal, before any other thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    std::process::exit(hmdkit::cli::main());
}
