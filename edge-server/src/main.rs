//! `edge-server`: the command-line front end of the wildfix localization engine. This file
//! only parses the command line, starts logging, runs the subcommand and turns its error into
//! the exit code; the subcommands live in [`cli`], one module per role.

use std::process::ExitCode;

use clap::Parser;

mod cli;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    wildfix_net::init_logging(cli.log_format);
    match cli.command.run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
