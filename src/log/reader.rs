//! Streaming MCAP reading, message by message, without loading the file whole.
//!
//! As the mcap CLI does: a file with a readable summary and chunk indexes is read through
//! the index, chunk by chunk in order of their first log time (each chunk's CRC checked);
//! a file without a summary, with a damaged one, or without chunks is read by a linear
//! scan. A file damaged part-way yields every message before
//! the damage and then one error, so callers can finish with "data loss" (exit 3).

use std::borrow::Cow;
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::Arc;

use mcap::records::{ChunkIndex, Record};
use mcap::sans_io::{LinearReaderOptions, SummaryReadEvent, SummaryReader, SummaryReaderOptions};
use mcap::{Message, Summary};

use super::LogError;

/// Default cap on one record (or decompressed chunk) that reading will allocate for.
pub const DEFAULT_MAX_RECORD_BYTES: usize = 1 << 30;

/// The process-wide cap [`LogReader::open`] and image decoding use (the CLI's
/// `--max-message-mb`); [`DEFAULT_MAX_RECORD_BYTES`] until set.
static MAX_RECORD_BYTES: AtomicUsize = AtomicUsize::new(DEFAULT_MAX_RECORD_BYTES);

/// Sets the largest record, decompressed chunk or decoded image that reading a log may
/// allocate, bytes, for every reader opened afterwards: a file that declares more is
/// refused with an error instead of exhausting memory.
pub fn set_max_record_bytes(bytes: usize) {
    MAX_RECORD_BYTES.store(bytes.max(1), Ordering::Relaxed);
}

/// The cap set by [`set_max_record_bytes`], bytes.
pub fn max_record_bytes() -> usize {
    MAX_RECORD_BYTES.load(Ordering::Relaxed)
}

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
    /// Opens `path`, checks the MCAP magic and tries to read the summary; records are
    /// capped at [`max_record_bytes`].
    pub fn open(path: &Path) -> Result<Self, LogError> {
        Self::open_with_limit(path, max_record_bytes())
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

    /// The key-value pairs of the metadata record `name`, from the summary's index
    /// (`None` when the file has no such record or no readable summary).
    pub fn metadata(
        &self,
        name: &str,
    ) -> Result<Option<std::collections::BTreeMap<String, String>>, LogError> {
        let Some(index) = self
            .summary
            .as_ref()
            .and_then(|s| s.metadata_indexes.iter().find(|m| m.name == name))
        else {
            return Ok(None);
        };
        let damaged = |detail: String| LogError::Damaged {
            path: self.path.clone(),
            detail: format!("metadata record {name:?}: {detail}"),
            messages_read: 0,
        };
        let length = usize::try_from(index.length)
            .ok()
            .filter(|&n| n <= self.max_record_bytes && index.offset + index.length <= self.file_len)
            .ok_or_else(|| damaged(format!("{} bytes at offset {}", index.length, index.offset)))?;
        let io_err = |cause| LogError::Io {
            path: self.path.clone(),
            cause,
        };
        let mut file = File::open(&self.path).map_err(io_err)?;
        file.seek(std::io::SeekFrom::Start(index.offset))
            .map_err(io_err)?;
        let mut record = vec![0u8; length];
        file.read_exact(&mut record).map_err(io_err)?;
        let at_start = mcap::records::MetadataIndex {
            offset: 0,
            ..index.clone()
        };
        let m = mcap::read::metadata(&record, &at_start).map_err(|e| damaged(e.to_string()))?;
        Ok(Some(m.metadata))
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
        self.open_messages(false)
    }

    /// [`Self::messages`], decompressing the chunks of an indexed log several at a time on
    /// the rayon pool: for a pass that has the cores to itself (the scan before a run),
    /// not for a reader that feeds stages busy on the same pool.
    pub fn messages_read_ahead(&self) -> Result<MessageIter, LogError> {
        self.open_messages(true)
    }

    /// [`Self::messages`] for the messages of `topics`; messages of other topics may come
    /// with empty data or not at all. Through the index, a chunk whose message index
    /// shows none of `topics` is skipped unread (a synth log keeps its ground truth in
    /// chunks of its own, so the RGB-D pass never decompresses it), and the other
    /// topics' messages in the chunks read come without data, never copied out. A log
    /// read linearly decodes every record; its other messages lose their data after the
    /// read. Callers count places per topic, which is the same either way.
    pub fn messages_of(&self, topics: &[&str]) -> Result<MessageIter, LogError> {
        let mut iter = self.open_messages(false)?;
        match &mut iter.inner {
            Inner::Indexed { channels, keep, .. } => {
                *keep = Some(channel_ids(channels, topics));
            }
            Inner::Linear(_) => {
                iter.keep_topics = Some(topics.iter().map(|t| t.to_string()).collect());
            }
        }
        Ok(iter)
    }

    /// [`Self::messages_read_ahead`] for a pass that needs only the number and log times
    /// of the `count_only` topics' messages (the scan before a run, for the ground truth
    /// and other topics it does not decode). Through the index, a chunk whose message
    /// indexes name only such topics is not decompressed: its messages come from its
    /// message index records, without data, with sequence 0 and publish time = log time.
    /// A chunk whose message indexes do not agree with its chunk index is read whole.
    pub fn messages_counting(&self, count_only: &[&str]) -> Result<MessageIter, LogError> {
        let mut iter = self.open_messages(true)?;
        if let Inner::Indexed {
            channels,
            count_only: set,
            ..
        } = &mut iter.inner
        {
            *set = Some(channel_ids(channels, count_only));
        }
        Ok(iter)
    }

    fn open_messages(&self, read_ahead: bool) -> Result<MessageIter, LogError> {
        let file = File::open(&self.path).map_err(|cause| LogError::Io {
            path: self.path.clone(),
            cause,
        })?;
        let bytes_read = Arc::new(AtomicU64::new(0));
        let inner = match (&self.summary, self.mode()) {
            (Some(summary), ReadMode::Indexed) => {
                let mut chunks = summary.chunk_indexes.clone();
                chunks.sort_by_key(|c| (c.message_start_time, c.chunk_start_offset));
                chunks.reverse(); // popped from the back
                Inner::Indexed {
                    chunks,
                    file,
                    channels: summary.channels.clone(),
                    current: Vec::new().into_iter(),
                    ahead: std::collections::VecDeque::new(),
                    read_ahead,
                    max_record_bytes: self.max_record_bytes,
                    keep: None,
                    count_only: None,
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
            keep_topics: None,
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

// One per iterator, never in a collection: the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
enum Inner {
    Indexed {
        /// Chunks still to read, the next one last.
        chunks: Vec<ChunkIndex>,
        file: File,
        channels: std::collections::HashMap<u16, Arc<mcap::Channel<'static>>>,
        /// Messages of the chunk being read.
        current: std::vec::IntoIter<Message<'static>>,
        /// Chunks read ahead (in parallel), in reading order, with their outcome.
        ahead: std::collections::VecDeque<(ChunkIndex, ChunkRead)>,
        /// Read several chunks at once (see [`LogReader::messages_read_ahead`]).
        read_ahead: bool,
        max_record_bytes: usize,
        /// Channels whose messages keep their data (see [`LogReader::messages_of`]).
        keep: Option<std::collections::HashSet<u16>>,
        /// Channels whose messages may be read from the message index alone (see
        /// [`LogReader::messages_counting`]).
        count_only: Option<std::collections::HashSet<u16>>,
    },
    Linear(Box<mcap::io::MessageReader<CountingReader<BufReader<File>>>>),
}

/// Iterator over a log's messages; see [`LogReader::messages`].
pub struct MessageIter {
    path: PathBuf,
    inner: Inner,
    /// Linear reads of [`LogReader::messages_of`]: the topics whose messages keep data.
    keep_topics: Option<std::collections::HashSet<String>>,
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
        loop {
            let Inner::Indexed {
                chunks,
                file,
                channels,
                current,
                ahead,
                read_ahead,
                max_record_bytes,
                keep,
                count_only,
            } = &mut self.inner
            else {
                return None;
            };
            if let Some(m) = current.next() {
                return Some(Ok(m));
            }
            if ahead.is_empty() {
                // With read-ahead, read and decompress as many chunks at once as there are
                // worker threads (positional reads on one file); they are served in order,
                // so the messages and the damage reported are what a one-by-one read gives.
                let batch = if *read_ahead {
                    rayon::current_num_threads().clamp(1, 8)
                } else {
                    1
                };
                let (file, channels, max, keep) =
                    (&*file, &*channels, *max_record_bytes, keep.as_ref());
                // In reading order: the chunks to decompress (`None`) and those whose
                // messages the message index gave (bounded, as a log of nothing but such
                // chunks would otherwise be gathered whole here).
                let mut next: Vec<(ChunkIndex, Option<ChunkRead>)> = Vec::with_capacity(batch);
                let mut to_read = 0;
                while to_read < batch && next.len() < 64 {
                    let Some(index) = chunks.pop() else { break };
                    if keep.is_some_and(|k| holds_none_of(&index, k)) {
                        // Nothing in it is wanted: it is not even read (its messages would
                        // all come without data).
                        self.bytes_read
                            .fetch_add(index.chunk_length, Ordering::Relaxed);
                        continue;
                    }
                    let from_index = count_only
                        .as_ref()
                        .filter(|c| holds_only(&index, c))
                        .and_then(|_| messages_from_index(file, &index, channels, max));
                    if let Some(messages) = from_index {
                        let read = Ok((messages, index.chunk_length));
                        next.push((index, Some(read)));
                    } else {
                        next.push((index, None));
                        to_read += 1;
                    }
                }
                let read_one = |index: &ChunkIndex| read_chunk(file, index, channels, keep, max);
                let mut read: Vec<ChunkRead> = if to_read > 1 {
                    use rayon::prelude::*;
                    next.par_iter()
                        .filter(|(_, done)| done.is_none())
                        .map(|(index, _)| read_one(index))
                        .collect::<Vec<_>>()
                } else {
                    // One chunk is read on this thread: the pipeline's reader must not
                    // queue behind the stages' work on the pool.
                    next.iter()
                        .filter(|(_, done)| done.is_none())
                        .map(|(index, _)| read_one(index))
                        .collect::<Vec<_>>()
                }
                .into_iter()
                .rev()
                .collect();
                for (index, done) in next {
                    let Some(outcome) = done.or_else(|| read.pop()) else {
                        break;
                    };
                    ahead.push_back((index, outcome));
                }
            }
            let (index, read) = ahead.pop_front()?;
            match read {
                Ok((messages, bytes)) => {
                    self.bytes_read.fetch_add(bytes, Ordering::Relaxed);
                    *current = messages.into_iter();
                }
                Err(detail) => {
                    // The summary's chunk index locates the chunks after this one, so
                    // reading goes on with them: the error is reported, the rest is kept.
                    let at = index.chunk_start_offset;
                    return Some(Err(LogError::Damaged {
                        path: self.path.clone(),
                        detail: format!("chunk at byte {at}: {detail}"),
                        messages_read: self.messages_read,
                    }));
                }
            }
        }
    }
}

/// The ids of the channels on `topics`.
fn channel_ids(
    channels: &std::collections::HashMap<u16, Arc<mcap::Channel<'static>>>,
    topics: &[&str],
) -> std::collections::HashSet<u16> {
    channels
        .iter()
        .filter(|(_, c)| topics.contains(&c.topic.as_str()))
        .map(|(&id, _)| id)
        .collect()
}

/// Whether the chunk's message index shows that it holds no message of the `keep`
/// channels. A chunk without message indexes might hold anything, so it is read.
fn holds_none_of(index: &ChunkIndex, keep: &std::collections::HashSet<u16>) -> bool {
    !index.message_index_offsets.is_empty()
        && !index
            .message_index_offsets
            .keys()
            .any(|id| keep.contains(id))
}

/// Whether the chunk's message index shows only `count_only` channels (and shows some).
fn holds_only(index: &ChunkIndex, count_only: &std::collections::HashSet<u16>) -> bool {
    !index.message_index_offsets.is_empty()
        && index
            .message_index_offsets
            .keys()
            .all(|id| count_only.contains(id))
}

/// A chunk's messages, in file order and without data, from its message index records;
/// `None` when they cannot be read or do not agree with the chunk index (each record at
/// the offset the chunk index gives for its channel, every listed channel there): the
/// chunk is then read whole, which reports what is wrong with it.
fn messages_from_index(
    file: &File,
    index: &ChunkIndex,
    channels: &std::collections::HashMap<u16, Arc<mcap::Channel<'static>>>,
    max_record_bytes: usize,
) -> Option<Vec<Message<'static>>> {
    let start = *index.message_index_offsets.values().min()?;
    let length = usize::try_from(index.message_index_length)
        .ok()
        .filter(|&l| l <= max_record_bytes)?;
    let mut bytes = vec![0u8; length];
    file.read_exact_at(&mut bytes, start).ok()?;
    let mut entries: Vec<(u64, u64, u16)> = Vec::new();
    let mut found = 0usize;
    let mut at = 0usize;
    while at < bytes.len() {
        let header = bytes.get(at..at + 9)?;
        let len = usize::try_from(u64::from_le_bytes(header[1..9].try_into().ok()?)).ok()?;
        let body = bytes.get(at + 9..(at + 9).checked_add(len)?)?;
        if header[0] == mcap::records::op::MESSAGE_INDEX {
            let Ok(Record::MessageIndex(mi)) = mcap::parse_record(header[0], body) else {
                return None;
            };
            if index.message_index_offsets.get(&mi.channel_id) != Some(&(start + at as u64)) {
                return None;
            }
            found += 1;
            entries.extend(
                mi.records
                    .iter()
                    .map(|e| (e.offset, e.log_time, mi.channel_id)),
            );
        }
        at += 9 + len;
    }
    if found != index.message_index_offsets.len() {
        return None;
    }
    entries.sort_unstable();
    entries
        .into_iter()
        .map(|(_, log_time, id)| {
            Some(Message {
                channel: channels.get(&id).cloned()?,
                sequence: 0,
                log_time,
                publish_time: log_time,
                data: Cow::Borrowed(&[]),
            })
        })
        .collect()
}

/// A chunk's messages and the bytes read, or why it could not be read.
type ChunkRead = Result<(Vec<Message<'static>>, u64), String>;

/// Reads one chunk record through its index entry, checks its CRC and returns its
/// messages in file order and the bytes read; messages of channels outside `keep` (when
/// given) come without their data.
fn read_chunk(
    file: &File,
    index: &ChunkIndex,
    channels: &std::collections::HashMap<u16, Arc<mcap::Channel<'static>>>,
    keep: Option<&std::collections::HashSet<u16>>,
    max_record_bytes: usize,
) -> ChunkRead {
    let too_big = |n: u64| n > max_record_bytes as u64;
    if index.chunk_length < 9 || too_big(index.chunk_length) || too_big(index.uncompressed_size) {
        return Err(format!(
            "index declares a chunk of {} bytes ({} uncompressed), outside 9..={max_record_bytes} (the limit is set with --max-message-mb)",
            index.chunk_length, index.uncompressed_size
        ));
    }
    let mut record = vec![0u8; index.chunk_length as usize];
    file.read_exact_at(&mut record, index.chunk_start_offset)
        .map_err(|e| format!("cannot read {} bytes: {e}", index.chunk_length))?;
    if record[0] != mcap::records::op::CHUNK {
        return Err(format!(
            "the index points at a record of opcode {:#04x}, not a chunk",
            record[0]
        ));
    }
    let (header, data) = match mcap::parse_record(mcap::records::op::CHUNK, &record[9..]) {
        Ok(Record::Chunk { header, data }) => (header, data),
        Ok(_) => return Err("the index does not point at a chunk".to_string()),
        Err(e) => return Err(e.to_string()),
    };
    let mut messages = Vec::new();
    let channel_of = |id: u16| {
        channels.get(&id).cloned().ok_or_else(|| {
            format!("a message refers to channel {id}, which the summary does not define")
        })
    };
    // The records, decompressed here with the output bounded by the declared size (which
    // is checked against the limit first): mcap's chunk reader reserves whatever length a
    // record inside the chunk declares.
    if header.uncompressed_size > max_record_bytes as u64 {
        return Err(format!(
            "chunk declares {} bytes decompressed, above the limit of {max_record_bytes} (set with --max-message-mb)",
            header.uncompressed_size
        ));
    }
    let records: Cow<[u8]> = if header.compression.is_empty() {
        data
    } else {
        Cow::Owned(decompress_chunk(
            &header.compression,
            &data,
            header.uncompressed_size as usize,
        )?)
    };
    if header.uncompressed_size != records.len() as u64 {
        return Err(format!(
            "chunk declares {} record bytes but holds {}",
            header.uncompressed_size,
            records.len()
        ));
    }
    if header.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&records);
        if crc != header.uncompressed_crc {
            return Err(format!(
                "chunk CRC mismatch (expected {:08X}, got {crc:08X})",
                header.uncompressed_crc
            ));
        }
    }
    // Take the messages straight out of the record bytes (one copy per message).
    let mut rest: &[u8] = &records;
    while !rest.is_empty() {
        let (op, len) = match rest {
            [op, l @ ..] if l.len() >= 8 => {
                let mut b = [0u8; 8];
                b.copy_from_slice(&l[..8]);
                (*op, u64::from_le_bytes(b))
            }
            _ => return Err("the chunk ends inside a record header".to_string()),
        };
        let Some(len) = usize::try_from(len).ok().filter(|&l| l <= rest.len() - 9) else {
            return Err(format!(
                "a record declares {len} bytes, more than the chunk has left"
            ));
        };
        let body = &rest[9..9 + len];
        rest = &rest[9 + len..];
        if op != mcap::records::op::MESSAGE {
            continue;
        }
        if let Record::Message { header, data } =
            mcap::parse_record(op, body).map_err(|e| e.to_string())?
        {
            let kept = keep.is_none_or(|k| k.contains(&header.channel_id));
            messages.push(Message {
                channel: channel_of(header.channel_id)?,
                sequence: header.sequence,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data: if kept {
                    Cow::Owned(data.into_owned())
                } else {
                    Cow::Borrowed(&[])
                },
            });
        }
    }
    Ok((messages, index.chunk_length))
}

/// A compressed chunk's records, at most `size` bytes (the chunk's declared uncompressed
/// size, already checked against the limit): more or less is an error of the caller's.
fn decompress_chunk(compression: &str, data: &[u8], size: usize) -> Result<Vec<u8>, String> {
    use std::io::Read;
    let mut out = Vec::with_capacity(size);
    let bound = size as u64 + 1;
    let result = match compression {
        // In one call, straight into the spare capacity (no zero-filling, no staging
        // buffer); output beyond `size` is an error of zstd's ("destination too small").
        "zstd" => zstd::bulk::Decompressor::new()
            .and_then(|mut d| d.decompress_to_buffer(data, &mut out))
            .map(drop),
        "lz4" => lz4::Decoder::new(data)
            .and_then(|d| d.take(bound).read_to_end(&mut out))
            .map(drop),
        other => return Err(format!("unsupported chunk compression {other:?}")),
    };
    result.map_err(|e| format!("cannot decompress the {compression} chunk: {e}"))?;
    if out.len() != size {
        let found = if out.len() > size {
            format!("more than {size}")
        } else {
            out.len().to_string()
        };
        return Err(format!(
            "the {compression} chunk decompresses to {found} bytes, not the {size} it declares"
        ));
    }
    Ok(out)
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
                Some(Ok(mut m)) => {
                    if self
                        .keep_topics
                        .as_ref()
                        .is_some_and(|k| !k.contains(&m.channel.topic))
                    {
                        m.data = Cow::Borrowed(&[]);
                    }
                    Some(Ok(m))
                }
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
