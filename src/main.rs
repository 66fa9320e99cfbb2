//! The `ensemble` binary: parse, run, map errors to the documented exit codes.

mod cli;

use clap::Parser;
use ensemble::error::{exit, Error};

fn main() {
    let parsed = match cli::Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let code = if e.use_stderr() {
                exit::USAGE
            } else {
                exit::OK
            };
            let _ = e.print();
            std::process::exit(code);
        }
    };
    let code = match cli::run(parsed) {
        Ok(code) => code,
        Err(e) => {
            let code = e
                .downcast_ref::<Error>()
                .map(|e| e.exit_code())
                .unwrap_or(exit::IO);
            eprintln!("error: {e:#}");
            code
        }
    };
    std::process::exit(code);
}
