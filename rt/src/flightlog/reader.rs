//! Flight-log reader: yields every complete record; a truncated tail or a damaged frame is
//! reported as an error item and the reader moves on (see [`super::frame`]).

use super::frame::{frame_at, resync, FrameAt, MAGIC};
use super::record::Record;
use super::LogError;
use std::path::Path;

/// Iterator over the records of a flight log (the whole file is read into memory at open).
///
/// Items: `Ok(record)` for every complete, CRC-valid frame in file order;
/// `Err(LogError::Corrupt { .. })` once per damaged stretch (then it resynchronises on the next
/// valid frame); `Err(LogError::Decode { .. })` for a valid frame whose payload is not a
/// [`Record`] (e.g. a newer format); `Err(LogError::Truncated { .. })` once at a cut-off tail,
/// after which it ends.
#[derive(Debug)]
pub struct FlightLogReader {
    buf: Vec<u8>,
    pos: usize,
    done: bool,
}

impl FlightLogReader {
    pub fn open(path: impl AsRef<Path>) -> Result<FlightLogReader, LogError> {
        let path = path.as_ref();
        let buf = std::fs::read(path).map_err(|e| LogError::io(path, e))?;
        Self::from_bytes(buf)
    }

    /// Reads from memory. Fails only when the bytes are not a flight log at all.
    pub fn from_bytes(buf: Vec<u8>) -> Result<FlightLogReader, LogError> {
        let n = buf.len().min(MAGIC.len());
        if buf[..n] != MAGIC[..n] {
            return Err(LogError::BadMagic);
        }
        Ok(FlightLogReader {
            pos: MAGIC.len(),
            done: false,
            buf,
        })
    }

    /// Reads every item; convenient for tools and tests.
    pub fn read_all(path: impl AsRef<Path>) -> Result<ReadAll, LogError> {
        let mut out = ReadAll::default();
        for item in Self::open(path)? {
            match item {
                Ok(r) => out.records.push(r),
                Err(e) => out.errors.push(e),
            }
        }
        Ok(out)
    }
}

/// Everything a log holds: the records and the problems met on the way.
#[derive(Debug, Default)]
pub struct ReadAll {
    pub records: Vec<Record>,
    pub errors: Vec<LogError>,
}

impl ReadAll {
    /// `true` when the file ended with an incomplete record (process killed / crashed).
    pub fn truncated(&self) -> bool {
        self.errors
            .iter()
            .any(|e| matches!(e, LogError::Truncated { .. }))
    }
}

impl Iterator for FlightLogReader {
    type Item = Result<Record, LogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        if self.buf.len() < MAGIC.len() {
            self.done = true;
            return (!self.buf.is_empty()).then_some(Err(LogError::Truncated {
                offset: 0,
                bytes: self.buf.len() as u64,
            }));
        }
        if self.pos >= self.buf.len() {
            self.done = true;
            return None;
        }
        let at = self.pos;
        match frame_at(&self.buf, at) {
            FrameAt::Valid { payload, next } => {
                self.pos = next;
                Some(
                    postcard::from_bytes::<Record>(payload).map_err(|e| LogError::Decode {
                        offset: at as u64,
                        message: e.to_string(),
                    }),
                )
            }
            FrameAt::Incomplete | FrameAt::Invalid => match resync(&self.buf, at) {
                Some(p) => {
                    self.pos = p;
                    Some(Err(LogError::Corrupt {
                        offset: at as u64,
                        skipped: (p - at) as u64,
                    }))
                }
                None => {
                    self.done = true;
                    Some(Err(LogError::Truncated {
                        offset: at as u64,
                        bytes: (self.buf.len() - at) as u64,
                    }))
                }
            },
        }
    }
}
