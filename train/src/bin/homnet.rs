//! `homnet`: the command-line program. Every subcommand is one call into
//! [`homnet_train::cli`]; this file parses the arguments and reports the typed error.

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    match homnet_train::cli::run(homnet_train::cli::Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("homnet: error: {e}");
            ExitCode::FAILURE
        }
    }
}
