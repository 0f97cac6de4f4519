//! One module per command; each returns what happened so `main` can choose the exit code.

pub mod adapt;
pub mod bench;
pub mod eval;
pub mod flow;
pub mod import;
pub mod inspect;
pub mod live;
pub mod process;
pub mod sample;
pub mod stage;
pub mod synth;
pub mod train;
pub mod view;

/// How a command finished when it did not fail.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Everything was read and written.
    Complete,
    /// The input was damaged; what could be read was processed (exit 3).
    DataLoss,
}

/// Inputs refused before any work (exit 2, like a bad argument); the message says why
/// and what to do.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Refused(pub String);

/// A progress bar on stderr (hidden when stderr is not a terminal).
pub fn progress_bar(total: u64, what: &str) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::with_draw_target(
        Some(total),
        indicatif::ProgressDrawTarget::stderr(),
    );
    let style = indicatif::ProgressStyle::with_template(&format!(
        "{{spinner}} {what} [{{bar:30}}] {{pos}}/{{len}} ({{per_sec}}, eta {{eta}})"
    ))
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .progress_chars("=> ");
    bar.set_style(style);
    bar
}

/// Reports the messages a scan skipped because they did not decode (at most five in
/// full, then a count); returns whether there were any, i.e. whether data was lost.
pub fn report_unreadable(scan: &crate::log::scan::LogScan) -> bool {
    for line in scan.unreadable.iter().take(5) {
        eprintln!("rigidflow: skipped a message that does not decode: {line}");
    }
    if scan.unreadable.len() > 5 {
        eprintln!(
            "rigidflow: … and {} more undecodable messages",
            scan.unreadable.len() - 5
        );
    }
    !scan.unreadable.is_empty()
}
