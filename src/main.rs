//! The `gazegrasp` command line: flags become a validated plan, then it runs.

use std::process::ExitCode;

fn main() -> ExitCode {
    match gazegrasp::cli::run(std::env::args_os()) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}
