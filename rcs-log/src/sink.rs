//! The recorder's file writer: a large write-back buffer that knows its position.
//!
//! The `mcap` writer asks its output for `stream_position()` several times per chunk
//! (once per channel's message index) and seeks back to rewrite each chunk header. On a
//! `std::io::BufWriter<File>` every one of those calls flushes the buffer and makes an
//! `lseek`: measured, about 22 small `write`s and 23 `lseek`s per 4 MB chunk with 21
//! channels. [`FileSink`] answers positions from memory and applies a seek back into
//! data it still holds by overwriting the buffer, so a chunk (header rewrite included)
//! reaches the file in one positioned write of up to the buffer's capacity.
//!
//! Data is handed to the kernel when the buffer is full and on every
//! [`flush`](std::io::Write::flush) (the recorder flushes on its time bound, which keeps
//! the crash-safety promise: a killed process loses at most the flush interval). A
//! failed write keeps the unwritten bytes in the buffer, so a later flush can retry.

use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};

/// One positioned write (`pwrite` on Unix); returns how many bytes were written.
#[cfg(unix)]
fn write_at(file: &mut File, data: &[u8], offset: u64) -> io::Result<usize> {
    std::os::unix::fs::FileExt::write_at(file, data, offset)
}

/// One positioned write (a seek and a write elsewhere).
#[cfg(not(unix))]
fn write_at(file: &mut File, data: &[u8], offset: u64) -> io::Result<usize> {
    file.seek(SeekFrom::Start(offset))?;
    file.write(data)
}

/// All of `data` at `offset`.
fn write_all_at(file: &mut File, mut data: &[u8], mut offset: u64) -> io::Result<()> {
    while !data.is_empty() {
        match write_at(file, data, offset) {
            Ok(0) => {
                return Err(io::Error::new(
                    io::ErrorKind::WriteZero,
                    "the file accepted no more bytes",
                ));
            }
            Ok(n) => {
                data = &data[n..];
                offset += n as u64;
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// A buffered, seekable file writer with in-memory positions (see the module docs).
pub struct FileSink {
    file: File,
    /// Bytes not yet written, for the file range `[buf_start, buf_start + buf.len())`.
    buf: Vec<u8>,
    /// File offset of `buf[0]`.
    buf_start: u64,
    /// The logical position of the next write.
    pos: u64,
    /// Length of the file as written so far (excluding `buf`).
    file_len: u64,
    capacity: usize,
}

impl FileSink {
    /// A sink writing `file` from offset 0, buffering up to `capacity` bytes.
    pub fn new(file: File, capacity: usize) -> Self {
        let capacity = capacity.max(4096);
        FileSink {
            file,
            buf: Vec::with_capacity(capacity),
            buf_start: 0,
            pos: 0,
            file_len: 0,
            capacity,
        }
    }

    /// Logical end of the stream (file plus buffer).
    fn end(&self) -> u64 {
        self.file_len.max(self.buf_start + self.buf.len() as u64)
    }

    /// Writes the buffer to the file at its offset. On error the buffer keeps what was
    /// not written.
    fn write_buf(&mut self) -> io::Result<()> {
        let mut done = 0;
        while done < self.buf.len() {
            match write_at(
                &mut self.file,
                &self.buf[done..],
                self.buf_start + done as u64,
            ) {
                Ok(0) => {
                    self.keep_unwritten(done);
                    return Err(io::Error::new(
                        io::ErrorKind::WriteZero,
                        "the file accepted no more bytes",
                    ));
                }
                Ok(n) => done += n,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    self.keep_unwritten(done);
                    return Err(e);
                }
            }
        }
        let end = self.buf_start + self.buf.len() as u64;
        self.file_len = self.file_len.max(end);
        self.buf_start = end;
        self.buf.clear();
        Ok(())
    }

    /// After a partial write of `done` bytes: drop them from the buffer.
    fn keep_unwritten(&mut self, done: usize) {
        if done > 0 {
            let written_end = self.buf_start + done as u64;
            self.file_len = self.file_len.max(written_end);
            self.buf.drain(..done);
            self.buf_start = written_end;
        }
    }

    /// Gives back the file after writing out the buffer.
    ///
    /// # Errors
    /// When the final write fails (the sink is returned with the error).
    pub fn into_file(mut self) -> Result<File, (Self, io::Error)> {
        match self.write_buf() {
            Ok(()) => Ok(self.file),
            Err(e) => Err((self, e)),
        }
    }
}

impl Write for FileSink {
    fn write(&mut self, data: &[u8]) -> io::Result<usize> {
        let buf_end = self.buf_start + self.buf.len() as u64;
        if self.pos < self.buf_start || self.pos > buf_end {
            // Outside the buffered range (a seek back past data already written, rare):
            // write the buffer out, then write this in place.
            self.write_buf()?;
            write_all_at(&mut self.file, data, self.pos)?;
            self.pos += data.len() as u64;
            self.file_len = self.file_len.max(self.pos);
            self.buf_start = self.end();
            return Ok(data.len());
        }
        let at = (self.pos - self.buf_start) as usize;
        if at == self.buf.len() && self.buf.len() + data.len() > self.capacity {
            // Appending past the capacity: write out what is held first; a large write
            // then goes straight to the file (no copy).
            self.write_buf()?;
            if data.len() >= self.capacity {
                write_all_at(&mut self.file, data, self.pos)?;
                self.pos += data.len() as u64;
                self.file_len = self.file_len.max(self.pos);
                self.buf_start = self.pos;
                return Ok(data.len());
            }
        }
        let at = (self.pos - self.buf_start) as usize;
        let overlap = (self.buf.len() - at).min(data.len());
        self.buf[at..at + overlap].copy_from_slice(&data[..overlap]);
        self.buf.extend_from_slice(&data[overlap..]);
        self.pos += data.len() as u64;
        Ok(data.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        self.write_buf()
    }
}

impl Seek for FileSink {
    fn seek(&mut self, to: SeekFrom) -> io::Result<u64> {
        let target = match to {
            SeekFrom::Start(p) => Some(p),
            SeekFrom::End(d) => self.end().checked_add_signed(d),
            SeekFrom::Current(d) => self.pos.checked_add_signed(d),
        };
        match target {
            Some(p) => {
                self.pos = p;
                Ok(p)
            }
            None => Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "seek to a negative or overflowing position",
            )),
        }
    }

    fn stream_position(&mut self) -> io::Result<u64> {
        Ok(self.pos)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Read;

    /// The same operations on a sink and on a plain in-memory cursor give the same bytes.
    fn check(ops: &[(u8, usize)], capacity: usize) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("sink.bin");
        let mut sink = FileSink::new(File::create(&path).unwrap(), capacity);
        let mut model = io::Cursor::new(Vec::new());
        let mut byte = 0u8;
        for &(op, n) in ops {
            match op % 4 {
                0 | 1 => {
                    let data: Vec<u8> = (0..n)
                        .map(|_| {
                            byte = byte.wrapping_add(1);
                            byte
                        })
                        .collect();
                    sink.write_all(&data).unwrap();
                    model.write_all(&data).unwrap();
                }
                2 => {
                    let len = model.get_ref().len() as u64;
                    let to = if len == 0 { 0 } else { n as u64 % len };
                    assert_eq!(sink.seek(SeekFrom::Start(to)).unwrap(), to);
                    model.seek(SeekFrom::Start(to)).unwrap();
                }
                _ => {
                    assert_eq!(
                        sink.seek(SeekFrom::End(0)).unwrap(),
                        model.seek(SeekFrom::End(0)).unwrap()
                    );
                    if n % 3 == 0 {
                        sink.flush().unwrap();
                    }
                }
            }
            assert_eq!(
                sink.stream_position().unwrap(),
                model.stream_position().unwrap()
            );
        }
        let mut f = sink.into_file().map_err(|(_, e)| e).unwrap();
        drop(f.flush());
        let mut got = Vec::new();
        File::open(&path).unwrap().read_to_end(&mut got).unwrap();
        assert_eq!(got, *model.get_ref());
    }

    #[test]
    fn writes_seeks_and_rewrites_match_a_cursor() {
        check(&[(0, 10), (2, 3), (0, 4), (3, 0), (0, 5)], 4096);
        // Appends past the capacity, a direct large write, a rewrite of flushed data.
        check(
            &[
                (0, 3000),
                (0, 3000),
                (0, 9000),
                (2, 10),
                (0, 100),
                (3, 1),
                (0, 7),
            ],
            4096,
        );
        check(&[(0, 5000), (2, 4999), (0, 2), (3, 3), (0, 1)], 4096);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 64, ..Default::default() })]
        #[test]
        fn any_ops_match_a_cursor(ops in proptest::collection::vec((0u8..4, 0usize..6000), 0..40)) {
            check(&ops, 4096);
        }
    }
}
