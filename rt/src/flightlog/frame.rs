//! Flight-log framing: a file header, then one frame per record
//!
//! ```text
//! file   = MAGIC (8 bytes "PHNBLOG" + version 1) , frame*
//! frame  = SYNC (0xA5 0x5A) , len (u32 LE) , crc (u32 LE, CRC-32 of the 4 len bytes + payload) , payload
//! payload = postcard(Record)
//! ```
//!
//! A record is either complete (sync, length and CRC agree) or ignored: a file cut anywhere yields
//! exactly the complete prefix, and a damaged frame in the middle is detected by its CRC; the
//! reader then resynchronises on the next position where a whole valid frame starts.

/// File magic: `PHNBLOG` + format version.
pub const MAGIC: [u8; 8] = *b"PHNBLOG\x01";
/// Frame sync word.
pub const SYNC: [u8; 2] = [0xA5, 0x5A];
/// Bytes before the payload.
pub const FRAME_HEADER: usize = 10;
/// Largest accepted payload (a sanity bound: a corrupted length is not trusted beyond this).
pub const MAX_PAYLOAD: usize = 64 << 20;

fn crc_of(len: &[u8; 4], payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(len);
    h.update(payload);
    h.finalize()
}

/// Appends one frame holding `payload` to `out`.
pub fn encode_frame(payload: &[u8], out: &mut Vec<u8>) {
    let len = (payload.len() as u32).to_le_bytes();
    out.extend_from_slice(&SYNC);
    out.extend_from_slice(&len);
    out.extend_from_slice(&crc_of(&len, payload).to_le_bytes());
    out.extend_from_slice(payload);
}

/// What is at a byte position of the frame stream.
#[derive(Debug, PartialEq, Eq)]
pub enum FrameAt<'a> {
    /// A whole, CRC-valid frame; `next` is the position after it.
    Valid { payload: &'a [u8], next: usize },
    /// The bytes could still be the start of a frame but the file ends first.
    Incomplete,
    /// Not a valid frame start.
    Invalid,
}

/// Classifies the frame starting at `pos` of `buf`.
pub fn frame_at(buf: &[u8], pos: usize) -> FrameAt<'_> {
    let rest = &buf[pos.min(buf.len())..];
    let have = rest.len().min(2);
    if rest[..have] != SYNC[..have] {
        return FrameAt::Invalid;
    }
    if rest.len() < FRAME_HEADER {
        return FrameAt::Incomplete;
    }
    let len_bytes: [u8; 4] = [rest[2], rest[3], rest[4], rest[5]];
    let len = u32::from_le_bytes(len_bytes) as usize;
    if len > MAX_PAYLOAD {
        return FrameAt::Invalid;
    }
    if rest.len() < FRAME_HEADER + len {
        return FrameAt::Incomplete;
    }
    let crc = u32::from_le_bytes([rest[6], rest[7], rest[8], rest[9]]);
    let payload = &rest[FRAME_HEADER..FRAME_HEADER + len];
    if crc_of(&len_bytes, payload) != crc {
        return FrameAt::Invalid;
    }
    FrameAt::Valid {
        payload,
        next: pos + FRAME_HEADER + len,
    }
}

/// First position `> pos` where a whole valid frame starts.
pub fn resync(buf: &[u8], pos: usize) -> Option<usize> {
    let mut p = pos + 1;
    while p + FRAME_HEADER <= buf.len() {
        match buf[p..].windows(2).position(|w| w == SYNC) {
            None => return None,
            Some(off) => p += off,
        }
        if let FrameAt::Valid { .. } = frame_at(buf, p) {
            return Some(p);
        }
        p += 1;
    }
    None
}
