//! The `rigidflow` command line: parses arguments (src/cli.rs), runs one command, and
//! maps the result to an exit code (0 ok, 1 error, 2 bad arguments, 3 data loss).

#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

use std::process::ExitCode;

use rigidflow::cli::{Cli, Command};
use rigidflow::commands::{self, Outcome};

fn main() -> ExitCode {
    rigidflow::allocator::keep_freed_memory();
    // A file-size limit (`ulimit -f`) would kill the process with SIGXFSZ mid-write;
    // caught, the write fails with EFBIG instead and is reported like a full disk.
    // SAFETY: the handler does nothing, which is async-signal-safe.
    let _ = unsafe { signal_hook::low_level::register(signal_hook::consts::SIGXFSZ, || {}) };
    let cli = Cli::from_env();
    let pipeline = match &cli.command {
        Some(Command::Process(a)) => Some(&a.pipeline),
        Some(Command::Live(a)) => Some(&a.pipeline),
        Some(Command::Stage(a)) => Some(&a.pipeline),
        _ => None,
    };
    let check = match &cli.command {
        Some(Command::Eval(a)) => a.check(),
        _ => pipeline.map_or(Ok(()), |p| p.check()),
    };
    if let Err(why) = check {
        // A bad combination of arguments: clap's message and exit code (2).
        Cli::refuse(why);
    }
    rigidflow::log::set_max_record_bytes((cli.max_message_mb << 20) as usize);
    // iceoryx2 reports a missing config file as a warning on every start; its defaults
    // are what rigidflow wants, so keep only real errors on stderr.
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let result = match &cli.command {
        Some(Command::Inspect(args)) => commands::inspect::run(args),
        Some(Command::Import(args)) => commands::import::run(args),
        Some(Command::Synth(args)) => commands::synth::run(args),
        Some(Command::Process(args)) => commands::process::run(args),
        Some(Command::Live(args)) => commands::live::run(args),
        Some(Command::Stage(args)) => commands::stage::run(args),
        Some(Command::Eval(args)) => commands::eval::run(args),
        Some(Command::Flow(args)) => commands::flow::run(args),
        Some(Command::Train(args)) => commands::train::run(args),
        Some(Command::Adapt(args)) => commands::adapt::run(args),
        Some(Command::View(args)) => commands::view::run(args),
        Some(Command::Bench(args)) => commands::bench::run(args),
        None => commands::sample::run(),
    };
    match result {
        Ok(Outcome::Complete) => ExitCode::SUCCESS,
        Ok(Outcome::DataLoss) => ExitCode::from(3),
        Err(e) => {
            // One write: stage processes of one run share stderr, and a message written
            // piece by piece (stderr is unbuffered) interleaves with theirs.
            let line = format!("rigidflow: error: {e:#}\n");
            let _ = std::io::Write::write_all(&mut std::io::stderr().lock(), line.as_bytes());
            if e.chain().any(|c| c.is::<commands::Refused>()) {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}
