fn main() {
    std::process::exit(hmdkit::cli::main());
}
