//! What a cloud file decodes to: the [`Cloud`] plus the scalar properties the product has no
//! channel for (kept on request), and the shared point builder the readers use.

use crate::cloud::{Channels, Cloud};
use nalgebra::Point3;

/// Label value for "no label" (files' negative labels, e.g. TomatoPGT `class_id = -1`).
pub const LABEL_NONE: u8 = u8::MAX;
/// Instance value for "no instance" (files' negative instance ids).
pub const INSTANCE_NONE: u32 = u32::MAX;

/// One extra per-point scalar property of a file (e.g. PLY `scalar_intensity`, PCD `normal_x`),
/// aligned with the points of [`CloudData::cloud`].
#[derive(Clone, Debug, PartialEq)]
pub struct ScalarField {
    pub name: String,
    pub values: Vec<f64>,
}

/// A decoded cloud file.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CloudData {
    pub cloud: Cloud,
    /// Extra scalar properties (empty unless [`ReadOptions::keep_extras`]).
    pub extras: Vec<ScalarField>,
    /// Points dropped because a coordinate was NaN/infinite (0 with [`ReadOptions::keep_non_finite`]).
    pub dropped_non_finite: usize,
}

/// Reader options shared by all formats.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReadOptions {
    /// Keep scalar properties that are not position/colour/label/instance in [`CloudData::extras`].
    pub keep_extras: bool,
    /// Keep points with NaN/infinite coordinates (PCD "organised" clouds); default: drop them.
    pub keep_non_finite: bool,
    /// Column map for whitespace text files; `None`: from a header line or guessed (see
    /// [`crate::io::xyz::ColumnMap::guess`]).
    pub columns: Option<crate::io::xyz::ColumnMap>,
}

/// Converts a file's label value: integers 0..=255 map to themselves, negative to [`LABEL_NONE`].
pub(crate) fn to_label(v: f64) -> Option<u8> {
    if !v.is_finite() || v.fract() != 0.0 || v > 255.0 {
        None
    } else if v < 0.0 {
        Some(LABEL_NONE)
    } else {
        Some(v as u8)
    }
}

/// Converts a file's instance value: integers 0..=u32::MAX map to themselves, negative to
/// [`INSTANCE_NONE`].
pub(crate) fn to_instance(v: f64) -> Option<u32> {
    if !v.is_finite() || v.fract() != 0.0 || v > u32::MAX as f64 {
        None
    } else if v < 0.0 {
        Some(INSTANCE_NONE)
    } else {
        Some(v as u32)
    }
}

/// Converts a colour component: integer types as 0..255 (clamped), float types as 0..1 (scaled).
pub(crate) fn to_color(v: f64, is_float: bool) -> u8 {
    let x = if is_float { v * 255.0 } else { v };
    if x.is_nan() {
        0
    } else {
        x.round().clamp(0.0, 255.0) as u8
    }
}

/// Accumulates decoded points, dropping non-finite ones unless asked to keep them.
pub(crate) struct Builder {
    cloud: Cloud,
    extras: Vec<ScalarField>,
    keep_non_finite: bool,
    dropped: usize,
}

impl Builder {
    pub(crate) fn new(
        channels: Channels,
        extra_names: Vec<String>,
        opts: &ReadOptions,
        expected: usize,
    ) -> Self {
        let mut cloud = Cloud::new(channels);
        // The header's count is untrusted: callers pass a value bounded by the data size.
        cloud.reserve(expected);
        let extras = if opts.keep_extras {
            extra_names
                .into_iter()
                .map(|name| ScalarField {
                    name,
                    values: Vec::with_capacity(expected),
                })
                .collect()
        } else {
            Vec::new()
        };
        Builder {
            cloud,
            extras,
            keep_non_finite: opts.keep_non_finite,
            dropped: 0,
        }
    }

    /// Whether extra values are wanted at all (lets readers skip collecting them).
    pub(crate) fn wants_extras(&self) -> bool {
        !self.extras.is_empty()
    }

    pub(crate) fn push(
        &mut self,
        p: [f64; 3],
        rgb: [u8; 3],
        label: u8,
        instance: u32,
        extra: &[f64],
    ) {
        let q = Point3::new(p[0] as f32, p[1] as f32, p[2] as f32);
        let finite = q.x.is_finite() && q.y.is_finite() && q.z.is_finite();
        if !finite && !self.keep_non_finite {
            self.dropped += 1;
            return;
        }
        // Growable cloud: cannot be full.
        let _ = self.cloud.push_full(q, rgb, label, instance);
        for (f, &v) in self.extras.iter_mut().zip(extra) {
            f.values.push(v);
        }
    }

    pub(crate) fn finish(self) -> CloudData {
        CloudData {
            cloud: self.cloud,
            extras: self.extras,
            dropped_non_finite: self.dropped,
        }
    }
}
