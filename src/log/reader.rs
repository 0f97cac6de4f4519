//! Streaming MCAP reading, message by message, without loading the file whole.
//!
//! As the mcap CLI does: a file with a readable summary and chunk indexes is read through
//! the index in log-time order; a file without a summary, with a damaged one, or without
//! chunks is read by a linear scan. A file damaged part-way yields every message before
//! the damage and then one error, so callers can finish with "data loss" (exit 3).

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use mcap::sans_io::{
    IndexedReadEvent, IndexedReader, IndexedReaderOptions, LinearReaderOptions, SummaryReadEvent,
    SummaryReader, SummaryReaderOptions,
};
use mcap::{Message, Summary};

use super::LogError;

/// Default cap on one record (or decompressed chunk) that reading will allocate for.
pub const DEFAULT_MAX_RECORD_BYTES: usize = 1 << 30;

/// How a log is being read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadMode {
    /// Through the summary's chunk indexes, in log-time order.
    Indexed,
    /// By a linear scan from the start, in file order.
    Linear,
}

/// An MCAP file opened for streaming.
pub struct LogReader {
    path: PathBuf,
    file_len: u64,
    summary: Option<Summary>,
    summary_error: Option<String>,
    max_record_bytes: usize,
}

impl LogReader {
    /// Opens `path`, checks the MCAP magic and tries to read the summary.
    pub fn open(path: &Path) -> Result<Self, LogError> {
        Self::open_with_limit(path, DEFAULT_MAX_RECORD_BYTES)
    }

    /// Like [`LogReader::open`], refusing any record larger than `max_record_bytes`.
    pub fn open_with_limit(path: &Path, max_record_bytes: usize) -> Result<Self, LogError> {
        let io_err = |cause| LogError::Io {
            path: path.to_path_buf(),
            cause,
        };
        let mut file = File::open(path).map_err(io_err)?;
        let file_len = file.metadata().map_err(io_err)?.len();
        let mut magic = [0u8; 8];
        let got = read_up_to(&mut file, &mut magic).map_err(io_err)?;
        if got < 8 || magic != *mcap::MAGIC {
            return Err(LogError::NotMcap {
                path: path.to_path_buf(),
                detail: if got < 8 {
                    format!("the file is only {file_len} bytes long")
                } else {
                    "it does not start with the MCAP magic bytes".to_string()
                },
            });
        }
        let (summary, summary_error) = match read_summary(&mut file, file_len, max_record_bytes) {
            Ok(summary) => (summary, None),
            Err(e) => (None, Some(e.to_string())),
        };
        Ok(Self {
            path: path.to_path_buf(),
            file_len,
            summary,
            summary_error,
            max_record_bytes,
        })
    }

    /// The file this reader reads.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Size of the file in bytes.
    pub fn file_len(&self) -> u64 {
        self.file_len
    }

    /// The summary section, when the file has a readable one.
    pub fn summary(&self) -> Option<&Summary> {
        self.summary.as_ref()
    }

    /// Why the summary could not be read, when the file has a damaged one.
    pub fn summary_error(&self) -> Option<&str> {
        self.summary_error.as_deref()
    }

    /// How [`LogReader::messages`] will read the file.
    pub fn mode(&self) -> ReadMode {
        match &self.summary {
            Some(s) if !s.chunk_indexes.is_empty() => ReadMode::Indexed,
            _ => ReadMode::Linear,
        }
    }

    /// Total message count from the summary's statistics, when known (for progress).
    pub fn message_count_hint(&self) -> Option<u64> {
        self.summary
            .as_ref()
            .and_then(|s| s.stats.as_ref())
            .map(|s| s.message_count)
    }

    /// Streams every message. After an error the iterator ends.
    pub fn messages(&self) -> Result<MessageIter, LogError> {
        let file = File::open(&self.path).map_err(|cause| LogError::Io {
            path: self.path.clone(),
            cause,
        })?;
        let bytes_read = Arc::new(AtomicU64::new(0));
        let inner = match (&self.summary, self.mode()) {
            (Some(summary), ReadMode::Indexed) => {
                let options =
                    IndexedReaderOptions::new().with_record_length_limit(self.max_record_bytes);
                let reader = IndexedReader::new_with_options(summary, options).map_err(|e| {
                    LogError::Damaged {
                        path: self.path.clone(),
                        detail: e.to_string(),
                        messages_read: 0,
                    }
                })?;
                Inner::Indexed {
                    reader: Box::new(reader),
                    file,
                    channels: summary.channels.clone(),
                    buffer: Vec::new(),
                }
            }
            _ => {
                let options = LinearReaderOptions::default()
                    .with_record_length_limit(self.max_record_bytes)
                    .with_validate_chunk_crcs(true);
                let source = CountingReader {
                    inner: BufReader::with_capacity(1 << 20, file),
                    count: bytes_read.clone(),
                };
                Inner::Linear(Box::new(mcap::io::MessageReader::new_with_options(
                    source, options,
                )))
            }
        };
        Ok(MessageIter {
            path: self.path.clone(),
            inner,
            bytes_read,
            messages_read: 0,
            done: false,
        })
    }
}

fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        }
    }
    Ok(got)
}

fn read_summary(
    file: &mut File,
    file_len: u64,
    max_record_bytes: usize,
) -> Result<Option<Summary>, mcap::McapError> {
    let options = SummaryReaderOptions::default()
        .with_file_size(file_len)
        .with_record_length_limit(max_record_bytes);
    let mut reader = SummaryReader::new_with_options(options);
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(need) => {
                let n = read_up_to(file, reader.insert(need))?;
                reader.notify_read(n);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// A `Read` that counts the bytes it hands out, for progress reporting.
struct CountingReader<R> {
    inner: R,
    count: Arc<AtomicU64>,
}

impl<R: Read> Read for CountingReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

enum Inner {
    Indexed {
        reader: Box<IndexedReader>,
        file: File,
        channels: std::collections::HashMap<u16, Arc<mcap::Channel<'static>>>,
        buffer: Vec<u8>,
    },
    Linear(Box<mcap::io::MessageReader<CountingReader<BufReader<File>>>>),
}

/// Iterator over a log's messages; see [`LogReader::messages`].
pub struct MessageIter {
    path: PathBuf,
    inner: Inner,
    bytes_read: Arc<AtomicU64>,
    messages_read: u64,
    done: bool,
}

impl MessageIter {
    /// Bytes of the file consumed so far (for progress bars).
    pub fn bytes_read(&self) -> u64 {
        self.bytes_read.load(Ordering::Relaxed)
    }

    /// Messages yielded so far.
    pub fn messages_read(&self) -> u64 {
        self.messages_read
    }

    fn damaged(&mut self, detail: String) -> LogError {
        self.done = true;
        LogError::Damaged {
            path: self.path.clone(),
            detail,
            messages_read: self.messages_read,
        }
    }

    fn next_indexed(&mut self) -> Option<Result<Message<'static>, LogError>> {
        let Inner::Indexed {
            reader,
            file,
            channels,
            buffer,
        } = &mut self.inner
        else {
            return None;
        };
        loop {
            let event = match reader.next_event()? {
                Ok(e) => e,
                Err(e) => return Some(Err(self.damaged(e.to_string()))),
            };
            match event {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    buffer.resize(length, 0);
                    let res = file
                        .seek(SeekFrom::Start(offset))
                        .and_then(|_| file.read_exact(buffer));
                    if let Err(e) = res {
                        return Some(Err(self.damaged(format!(
                            "chunk at byte {offset} ({length} bytes) cannot be read: {e}"
                        ))));
                    }
                    self.bytes_read.fetch_add(length as u64, Ordering::Relaxed);
                    if let Err(e) = reader.insert_chunk_record_data(offset, buffer) {
                        return Some(Err(self.damaged(format!("chunk at byte {offset}: {e}"))));
                    }
                }
                IndexedReadEvent::Message { header, data } => {
                    let Some(channel) = channels.get(&header.channel_id).cloned() else {
                        let id = header.channel_id;
                        return Some(Err(self.damaged(format!(
                            "a message refers to channel {id}, which the summary does not define"
                        ))));
                    };
                    return Some(Ok(Message {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: Cow::Owned(data.to_vec()),
                    }));
                }
            }
        }
    }
}

impl Iterator for MessageIter {
    type Item = Result<Message<'static>, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let item = match &mut self.inner {
            Inner::Indexed { .. } => self.next_indexed(),
            Inner::Linear(reader) => match reader.next() {
                None => None,
                Some(Ok(m)) => Some(Ok(m)),
                Some(Err(e)) => Some(Err(self.damaged(e.to_string()))),
            },
        };
        match &item {
            Some(Ok(_)) => self.messages_read += 1,
            None => self.done = true,
            Some(Err(_)) => {}
        }
        item
    }
}
