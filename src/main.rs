//! The `gtex` binary: a thin shell over the library (see `gtex --help`).

fn main() -> std::process::ExitCode {
    gtex_cli::run()
}

#[path = "cli/mod.rs"]
mod gtex_cli;
