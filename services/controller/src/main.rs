fn main() {
    std::process::exit(crosswalk_controller::cli::main());
}
