//! The `rigidflow` command line: parses arguments (src/cli.rs), runs one command, and
//! maps the result to an exit code (0 ok, 1 error, 2 bad arguments, 3 data loss).

use std::process::ExitCode;

use clap::Parser;
use rigidflow::cli::{Cli, Command};
use rigidflow::commands::{self, Outcome};

/// Makes glibc's malloc keep the memory of freed buffers instead of handing it back to
/// the kernel. By default every buffer above 128 KiB — each image plane a pair allocates
/// — is its own mapping that `free` unmaps, so the next one faults in zeroed pages
/// again: 4 300 page faults a 640×480 pair, a fifth of `process`'s CPU time. With
/// buffers up to 32 MiB served from the heap and its free top kept up to 1 GiB, the
/// faults fall six-fold and the peak RSS does not grow (measured in the commit).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
fn keep_freed_memory() {
    // SAFETY: mallopt only changes two allocator parameters; it is called before any
    // other thread exists. A refusal (return value 0) leaves glibc's defaults, which
    // are only slower, so it is not an error.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
fn keep_freed_memory() {}

fn main() -> ExitCode {
    keep_freed_memory();
    let cli = Cli::parse();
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
        Some(Command::View(args)) => commands::view::run(args),
        None => commands::sample::run(),
    };
    match result {
        Ok(Outcome::Complete) => ExitCode::SUCCESS,
        Ok(Outcome::DataLoss) => ExitCode::from(3),
        Err(e) => {
            eprintln!("rigidflow: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
