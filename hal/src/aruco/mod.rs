//! ArUco board localisation on the colour stream for real hardware (ALGORITHMS.md §3.13; the
//! thesis ran OpenCV's detector in a Python node): [`Dictionary`] (OpenCV's predefined tables),
//! [`ArucoDetector`] (adaptive threshold, quads, sub-pixel corners, code reading) and
//! [`estimate_board_pose`] (`T_C_M` of a [`BoardLayout`] with the camera intrinsics and
//! distortion). [`render`] draws synthetic camera images of a board for tests and benchmarks.
//! The simulation does not use this: its boards are reported by `sim::marker`'s noise model.

pub mod detect;
pub mod dictionary;
pub mod gray;
pub mod pose;
pub mod render;
pub mod stream;

pub use detect::{ArucoDetector, DetectorParams, DetectorScratch, MarkerCorners};
pub use dictionary::{CodeMatch, Dictionary};
pub use gray::GrayImage;
pub use pose::{estimate_board_pose, BoardLayout, BoardPose};
pub use stream::{ArucoMarkerDetector, ArucoStats, ArucoStreamConfig, ColorSource, SourceError};

/// Errors of the ArUco path.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ArucoError {
    #[error("unknown ArUco dictionary {0:?} (known: DICT_4X4_50, DICT_5X5_100, DICT_6X6_250)")]
    UnknownDictionary(String),
    #[error("dictionary text line {line}: {why}")]
    BadDictionary { line: usize, why: String },
    #[error("image: {0}")]
    BadImage(&'static str),
    #[error("io: {0}")]
    Io(String),
    #[error("none of the board's markers was detected")]
    BoardNotSeen,
    #[error("the board's corners give no pose")]
    DegeneratePose,
}
