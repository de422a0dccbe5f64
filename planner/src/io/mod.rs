//! Cloud file codecs (issue 2 §2): PLY, PCD v0.7 and whitespace XYZ/TXT over `impl Read` /
//! `impl Write`, with the format chosen by file extension or by sniffing the first bytes.
//!
//! Readers decode into [`CloudData`] (the [`Cloud`] plus optional extra scalar fields). Malformed
//! input yields a [`CloudIoError`] carrying the line (text) or byte offset (binary); no input
//! makes a reader panic (property-tested in `tests/core_io.rs`). Header counts are untrusted:
//! allocation is bounded by the size of the data actually present.

mod data;
mod error;
pub mod pcd;
pub mod ply;
pub mod xyz;

pub use data::{CloudData, ReadOptions, ScalarField, INSTANCE_NONE, LABEL_NONE};
pub use error::CloudIoError;
pub use pcd::{read_pcd, write_pcd, PcdFormat};
pub use ply::{read_ply, write_ply, PlyFormat};
pub use xyz::{read_xyz, write_xyz, ColumnMap};

use crate::cloud::Cloud;
use std::io::Read;
use std::path::Path;

/// Cloud file formats.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CloudFormat {
    Ply,
    Pcd,
    /// Whitespace text, one point per line (`.xyz`, `.txt`, `.pts`, `.csv`).
    Xyz,
}

impl CloudFormat {
    /// From a file extension (case-insensitive); `None` if unknown.
    pub fn from_path(path: &Path) -> Option<CloudFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        Some(match ext.as_str() {
            "ply" => CloudFormat::Ply,
            "pcd" => CloudFormat::Pcd,
            "xyz" | "txt" | "pts" | "csv" | "asc" => CloudFormat::Xyz,
            _ => return None,
        })
    }

    /// From the first bytes: `ply` magic, a PCD header keyword (`# .PCD`, `VERSION`, `FIELDS`),
    /// else text that starts with a number or a name line is XYZ. `None` for binary junk.
    pub fn sniff(head: &[u8]) -> Option<CloudFormat> {
        if head.starts_with(b"ply\n") || head.starts_with(b"ply\r\n") {
            return Some(CloudFormat::Ply);
        }
        let s = String::from_utf8_lossy(&head[..head.len().min(256)]);
        let t = s.trim_start();
        if t.starts_with("# .PCD") || t.starts_with("VERSION") || t.starts_with("FIELDS") {
            return Some(CloudFormat::Pcd);
        }
        let printable = head
            .iter()
            .take(256)
            .all(|&b| b == b'\n' || b == b'\r' || b == b'\t' || (0x20..0x7f).contains(&b));
        printable.then_some(CloudFormat::Xyz)
    }
}

/// Reads a cloud of a known format from `r`.
pub fn read_cloud(
    r: impl Read,
    format: CloudFormat,
    opts: &ReadOptions,
) -> Result<CloudData, CloudIoError> {
    match format {
        CloudFormat::Ply => read_ply(r, opts),
        CloudFormat::Pcd => read_pcd(r, opts),
        CloudFormat::Xyz => read_xyz(r, opts),
    }
}

/// Reads a cloud, choosing the format by sniffing the content.
pub fn read_cloud_sniffed(mut r: impl Read, opts: &ReadOptions) -> Result<CloudData, CloudIoError> {
    let mut data = Vec::new();
    r.read_to_end(&mut data)?;
    let format = CloudFormat::sniff(&data)
        .ok_or_else(|| CloudIoError::UnknownFormat("stream (binary, no known magic)".into()))?;
    decode_bytes(&data, format, opts)
}

fn decode_bytes(
    data: &[u8],
    format: CloudFormat,
    opts: &ReadOptions,
) -> Result<CloudData, CloudIoError> {
    match format {
        CloudFormat::Ply => ply::read_ply_bytes(data, opts),
        CloudFormat::Pcd => pcd::read_pcd_bytes(data, opts),
        CloudFormat::Xyz => xyz::read_xyz_bytes(data, opts),
    }
}

/// Reads a cloud file with `opts`: the content's magic decides (PLY/PCD), then the extension.
pub fn read_cloud_file_with(
    path: impl AsRef<Path>,
    opts: &ReadOptions,
) -> Result<CloudData, CloudIoError> {
    let path = path.as_ref();
    let data = std::fs::read(path)?;
    let format = match CloudFormat::sniff(&data) {
        Some(CloudFormat::Xyz) | None => CloudFormat::from_path(path)
            .or(CloudFormat::sniff(&data))
            .ok_or_else(|| CloudIoError::UnknownFormat(path.display().to_string()))?,
        Some(f) => f,
    };
    decode_bytes(&data, format, opts)
}

/// Reads a cloud file with default options (non-finite points dropped, extras ignored).
pub fn read_cloud_file(path: impl AsRef<Path>) -> Result<Cloud, CloudIoError> {
    Ok(read_cloud_file_with(path, &ReadOptions::default())?.cloud)
}

/// Writes `cloud` to `path` in the format of its extension (PLY binary little-endian, PCD
/// binary, or XYZ text).
pub fn write_cloud_file(path: impl AsRef<Path>, cloud: &Cloud) -> Result<(), CloudIoError> {
    let path = path.as_ref();
    let format = CloudFormat::from_path(path)
        .ok_or_else(|| CloudIoError::UnknownFormat(path.display().to_string()))?;
    let f = std::fs::File::create(path)?;
    match format {
        CloudFormat::Ply => write_ply(f, cloud, PlyFormat::BinaryLittleEndian, &[]),
        CloudFormat::Pcd => write_pcd(f, cloud, PcdFormat::Binary, &[]),
        CloudFormat::Xyz => write_xyz(f, cloud, &[]),
    }
}

/// Writes `cloud` to a PLY file (binary little-endian).
pub fn write_ply_file(path: impl AsRef<Path>, cloud: &Cloud) -> Result<(), CloudIoError> {
    let f = std::fs::File::create(path.as_ref())?;
    write_ply(f, cloud, PlyFormat::BinaryLittleEndian, &[])
}
