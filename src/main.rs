//! The `ensemble` binary: parse, run, map errors to the documented exit codes.

mod cli;

use clap::Parser;
use ensemble::error::{exit, Error};
use std::io::Write;

/// The error's chain as one line, each cause once: a cause whose text the
/// message before it already ends with (an I/O error shown by its wrapper)
/// is not repeated.
fn chain_text(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if text.ends_with(&c) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&c);
    }
    text
}

fn main() {
    // A failed write to standard error (`2> /dev/full`) cannot be reported;
    // exit with the I/O code instead of a panic's 101.
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stderr") {
            std::process::exit(exit::IO);
        }
        if msg.starts_with("failed printing to stdout") {
            // A `println!` outside `outln!` (which goes on past a closed
            // pipe): the command stopped early, so its verdict is lost.
            std::process::exit(exit::IO);
        }
        default_hook(info);
    }));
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
    let result = cli::run(parsed).and_then(|code| {
        cli::written(std::io::stdout().flush())?;
        Ok(code)
    });
    let code = match result {
        Ok(code) => code,
        Err(e) => {
            let code = e
                .downcast_ref::<Error>()
                .map(|e| e.exit_code())
                .unwrap_or(exit::IO);
            eprintln!("error: {}", chain_text(&e));
            code
        }
    };
    std::process::exit(code);
}
