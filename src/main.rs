#![forbid(unsafe_code)]

fn main() {
    hmdkit_kernels::platform::restore_default_sigpipe();
    std::process::exit(hmdkit::cli::main());
}
