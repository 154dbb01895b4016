fn main() {
    std::process::exit(crosswalk_fleet_sim::cli::main());
}
