//! `drone-agent`: replays a flight to a wildfix edge server over Zenoh, forwards the fixes
//! to a flight controller over MAVLink, flies live, and flies offboard missions. This file
//! only parses the command line, starts logging, runs the subcommand and turns its error into
//! the exit code; the subcommands live in [`cli`], one module each.

use std::process::ExitCode;

use clap::Parser;

mod cli;

fn main() -> ExitCode {
    let args = match cli::config::with_file(std::env::args_os().collect()) {
        Ok(args) => args,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let cli = cli::Cli::parse_from(args);
    wildfix_net::init_logging(cli.log_format);
    match cli.command.run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
