//! Writing a large log without keeping it in the page cache (not from the paper: a
//! property of the kernel that costs `process` a fifth of its throughput on a VM).
//!
//! A 640×480 pair writes 11 MB. Left alone, the kernel keeps every written page cached,
//! so a run of 90 pairs takes a gigabyte of memory pages it has never touched, and on a
//! virtual machine each first touch is slow: measured on the 2-core box, `process` spent
//! 2.0-2.5 s in the kernel writing 90 pairs to a new file against 0.5-0.65 s when the
//! pages of a deleted output could be reused (15.2-17.1 vs 18.7-20.6 pairs/s). Here,
//! each finished 32 MiB window of the file is handed to writeback, and the window two
//! before it, written back by then, is dropped from the cache, so the cache holds about
//! 100 MB of the output and its pages are recycled. Nothing waits for the disk: pages
//! still dirty are simply kept. `process` and `live` write their outputs this way
//! (`LogWriter::create_dropping_cache`); `synth` and `import` keep their logs cached, as
//! they are usually read next.

use std::fs::File;
use std::io::{Seek, SeekFrom, Write};

/// Bytes between two page-cache hints.
const WINDOW: u64 = 32 << 20;

/// A [`File`] written front to back whose written pages leave the page cache behind the
/// writer (see the module comment). Reads and the file's content are unaffected.
pub struct DropBehind {
    file: File,
    /// Whether the hints are given at all (a log about to be read again keeps its pages).
    enabled: bool,
    /// Current write position.
    pos: u64,
    /// End of the last window handed to writeback.
    marked: u64,
}

impl DropBehind {
    /// Wraps a file opened for writing at its start; `enabled` false passes the writes
    /// through and leaves the page cache alone.
    pub fn new(file: File, enabled: bool) -> Self {
        Self {
            file,
            enabled,
            pos: 0,
            marked: 0,
        }
    }

    /// The file.
    pub fn get_ref(&self) -> &File {
        &self.file
    }

    fn advise(&mut self) {
        while self.enabled && self.pos >= self.marked + WINDOW {
            let window = self.marked;
            self.marked += WINDOW;
            // Start writing the window just finished back; drop the one two before it.
            self.dont_need(window);
            if let Some(old) = window.checked_sub(2 * WINDOW) {
                self.dont_need(old);
            }
        }
    }

    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn dont_need(&self, start: u64) {
        use std::os::fd::AsRawFd;
        let (Ok(offset), Ok(len)) = (i64::try_from(start), i64::try_from(WINDOW)) else {
            return;
        };
        // SAFETY: posix_fadvise only reads its integer arguments; on a valid descriptor
        // DONTNEED starts writeback of dirty pages and drops clean ones. It is advice: a
        // failure changes nothing but speed, so its result is not an error.
        unsafe {
            libc::posix_fadvise(
                self.file.as_raw_fd(),
                offset,
                len,
                libc::POSIX_FADV_DONTNEED,
            );
        }
    }

    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    fn dont_need(&self, _start: u64) {}
}

impl Write for DropBehind {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.file.write(buf)?;
        self.pos += n as u64;
        self.advise();
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.flush()
    }
}

impl Seek for DropBehind {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.file.seek(to)?;
        Ok(self.pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    #[test]
    fn the_content_is_what_was_written_across_windows_and_seeks() {
        // Proves the hints leave the bytes alone: 80 MiB written in odd-sized pieces
        // (three windows' hints), one seek back to patch the start, read back equal.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.bin");
        let mut w = DropBehind::new(File::create(&path).unwrap(), true);
        let piece: Vec<u8> = (0..1_000_003u32).map(|i| (i % 251) as u8).collect();
        let mut want = Vec::new();
        while want.len() < 80 << 20 {
            w.write_all(&piece).unwrap();
            want.extend_from_slice(&piece);
        }
        assert_eq!(w.marked, 2 * WINDOW);
        w.seek(SeekFrom::Start(5)).unwrap();
        w.write_all(b"patched").unwrap();
        want[5..12].copy_from_slice(b"patched");
        w.seek(SeekFrom::End(0)).unwrap();
        w.write_all(b"end").unwrap();
        want.extend_from_slice(b"end");
        w.flush().unwrap();
        drop(w);
        let mut got = Vec::new();
        File::open(&path).unwrap().read_to_end(&mut got).unwrap();
        assert!(got == want, "{} vs {} bytes", got.len(), want.len());
    }
}
