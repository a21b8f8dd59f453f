fn main() -> std::process::ExitCode {
    troupe_graph::cli::main()
}
