//! MCAP logs in and out (ARCHITECTURE.md "Data contract"): streaming reading, ROS 2 CDR
//! message bodies, image decoding, RGB-D stream discovery and colour-depth association,
//! and deterministic writing.

pub mod auxiliary;
pub mod discovery;
pub mod drop_behind;
pub mod image;
pub mod reader;
pub mod rgbd;
pub mod ros;
pub mod scan;
pub mod schema;
pub mod topics;
pub mod writer;

use std::path::PathBuf;

pub use discovery::{RgbdOptions, RgbdStreams};
pub use reader::{max_record_bytes, set_max_record_bytes, LogReader, MessageIter, ReadMode};
pub use rgbd::RgbdReader;
pub use writer::{LogWriter, OutputCompression};

/// Everything that can go wrong reading or writing a log; each names the file, and
/// where it applies the topic and message.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The OS refused a read or write.
    #[error("{}: {cause}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        cause: std::io::Error,
    },
    /// The file is not an MCAP file at all.
    #[error("{}: not an MCAP file: {detail}", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        detail: String,
    },
    /// The file is damaged (truncated, bad CRC, lying lengths) after `messages_read`
    /// good messages.
    #[error("{}: damaged after {messages_read} messages: {detail}", path.display())]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What the MCAP reader said.
        detail: String,
        /// Messages read before the damage.
        messages_read: u64,
    },
    /// One message could not be decoded.
    #[error("{}: topic {topic}, message {index}: {detail}", path.display())]
    Message {
        /// The file.
        path: PathBuf,
        /// The message's topic.
        topic: String,
        /// The message's index on its topic, from 0.
        index: u64,
        /// What is wrong with it.
        detail: String,
    },
    /// The log does not hold what the command needs (no RGB-D stream, no camera info...).
    #[error("{}: {detail}", path.display())]
    Content {
        /// The file.
        path: PathBuf,
        /// What is missing or contradictory.
        detail: String,
    },
    /// Writing the output failed.
    #[error("{}: cannot write: {detail}", path.display())]
    Write {
        /// The output file.
        path: PathBuf,
        /// What went wrong.
        detail: String,
    },
}

impl LogError {
    /// True when this error came after some data was read successfully, so a command
    /// can finish with what it had and exit with "data loss" (3).
    pub fn is_data_loss(&self) -> bool {
        matches!(self, LogError::Damaged { messages_read, .. } if *messages_read > 0)
    }
}
