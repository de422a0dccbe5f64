//! Replay camera (issue 5 "Also"): plays a recorded folder of PLY frames through
//! [`DepthCamera`], with the joint state each frame was taken at.
//!
//! Folder layout:
//! ```text
//! <dir>/frames.csv      header `file,stamp_s,q1,q2,q3,q4,q5,q6`, one row per frame, in order;
//!                       `file` relative to <dir>, stamp_s = recorded capture time (s),
//!                       q1..q6 = joint angles at the capture (rad)
//! <dir>/<file>.ply      cloud in the camera optical frame {C} (ascii or binary PLY, x y z
//!                       + optional red green blue; extra properties are ignored)
//! ```
//! All frames are loaded at `open` (typed errors for a bad folder); `capture` only copies.
//! [`write_frame`] + [`FramesCsv`] produce the same layout (used for recording and tests).

use crate::sim::ply::{read_ply, write_ply, PlyCloud, PlyError};
use crate::traits::{DepthCamera, DeviceError};
use crate::types::{FrameMeta, Intrinsics, Joints};
use nalgebra::Point3;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("reading {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("frames.csv line {line}: {msg}")]
    Csv { line: usize, msg: String },
    #[error("{path}: {source}")]
    Ply { path: PathBuf, source: PlyError },
    #[error("no frames in {0}")]
    Empty(PathBuf),
}

/// One recorded frame.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayFrame {
    pub file: String,
    pub stamp_s: f64,
    pub q_rad: Joints,
    pub cloud: PlyCloud,
}

/// Parses `frames.csv` text: `(file, stamp_s, q)` rows.
pub fn parse_frames_csv(text: &str) -> Result<Vec<(String, f64, Joints)>, ReplayError> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || (i == 0 && line.starts_with("file")) || line.starts_with('#') {
            continue;
        }
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        if f.len() != 8 {
            return Err(ReplayError::Csv {
                line: i + 1,
                msg: format!("expected 8 fields, got {}", f.len()),
            });
        }
        let num = |s: &str| -> Result<f64, ReplayError> {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| ReplayError::Csv {
                    line: i + 1,
                    msg: format!("bad number '{s}'"),
                })
        };
        let mut q = [0.0; 6];
        for k in 0..6 {
            q[k] = num(f[2 + k])?;
        }
        if f[0].is_empty() || f[0].contains("..") {
            return Err(ReplayError::Csv {
                line: i + 1,
                msg: "bad file name".into(),
            });
        }
        rows.push((f[0].to_string(), num(f[1])?, q));
    }
    Ok(rows)
}

/// Replays recorded frames in order; `looping` restarts at the end, otherwise capture returns
/// `DeviceError::NoData` after the last frame.
pub struct ReplayCamera {
    intr: Intrinsics,
    frames: Vec<ReplayFrame>,
    next: usize,
    seq: u64,
    looping: bool,
    last: Option<usize>,
}

impl ReplayCamera {
    pub fn open(dir: &Path, intrinsics: Intrinsics, looping: bool) -> Result<Self, ReplayError> {
        let csv_path = dir.join("frames.csv");
        let text = std::fs::read_to_string(&csv_path).map_err(|e| ReplayError::Io {
            path: csv_path.clone(),
            source: e,
        })?;
        let mut frames = Vec::new();
        for (file, stamp_s, q_rad) in parse_frames_csv(&text)? {
            let path = dir.join(&file);
            let bytes = std::fs::read(&path).map_err(|e| ReplayError::Io {
                path: path.clone(),
                source: e,
            })?;
            let cloud = read_ply(&bytes).map_err(|e| ReplayError::Ply { path, source: e })?;
            frames.push(ReplayFrame {
                file,
                stamp_s,
                q_rad,
                cloud,
            });
        }
        if frames.is_empty() {
            return Err(ReplayError::Empty(dir.to_path_buf()));
        }
        Ok(ReplayCamera {
            intr: intrinsics,
            frames,
            next: 0,
            seq: 0,
            looping,
            last: None,
        })
    }

    pub fn len(&self) -> usize {
        self.frames.len()
    }
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }
    /// Largest frame (size the caller's pool with this).
    pub fn max_points(&self) -> usize {
        self.frames
            .iter()
            .map(|f| f.cloud.points.len())
            .max()
            .unwrap_or(0)
    }
    /// The frame the last capture returned (joint state, recorded stamp, file).
    pub fn last_frame(&self) -> Option<&ReplayFrame> {
        self.last.map(|i| &self.frames[i])
    }
    /// Joint state of the last captured frame.
    pub fn last_joints(&self) -> Option<Joints> {
        self.last_frame().map(|f| f.q_rad)
    }
}

impl DepthCamera for ReplayCamera {
    fn intrinsics(&self) -> Intrinsics {
        self.intr
    }

    fn capture(
        &mut self,
        now: Duration,
        points: &mut [Point3<f32>],
        colors: &mut [[u8; 3]],
    ) -> Result<FrameMeta, DeviceError> {
        if !colors.is_empty() && colors.len() != points.len() {
            return Err(DeviceError::Capture(
                "colour buffer length differs from point buffer",
            ));
        }
        if self.next >= self.frames.len() {
            if !self.looping {
                return Err(DeviceError::NoData);
            }
            self.next = 0;
        }
        let f = &self.frames[self.next];
        let n = f.cloud.points.len().min(points.len());
        points[..n].copy_from_slice(&f.cloud.points[..n]);
        if !colors.is_empty() {
            if f.cloud.colors.len() == f.cloud.points.len() {
                colors[..n].copy_from_slice(&f.cloud.colors[..n]);
            } else {
                colors[..n].fill([0, 0, 0]);
            }
        }
        self.last = Some(self.next);
        self.next += 1;
        self.seq += 1;
        Ok(FrameMeta {
            stamp: now,
            n_points: n,
            seq: self.seq,
        })
    }
}

/// Builds `frames.csv` for a recording.
#[derive(Clone, Debug, Default)]
pub struct FramesCsv {
    text: String,
}

impl FramesCsv {
    pub fn new() -> Self {
        FramesCsv {
            text: "file,stamp_s,q1,q2,q3,q4,q5,q6\n".into(),
        }
    }
    pub fn push(&mut self, file: &str, stamp_s: f64, q: &Joints) {
        self.text.push_str(&format!(
            "{file},{stamp_s},{},{},{},{},{},{}\n",
            q[0], q[1], q[2], q[3], q[4], q[5]
        ));
    }
    pub fn write(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::write(dir.join("frames.csv"), &self.text)
    }
}

/// Writes one frame as binary PLY into `dir/file`.
pub fn write_frame(
    dir: &Path,
    file: &str,
    points: &[Point3<f32>],
    colors: &[[u8; 3]],
) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(32 + points.len() * 15);
    write_ply(&mut buf, points, colors, None, true)?;
    std::fs::write(dir.join(file), buf)
}
