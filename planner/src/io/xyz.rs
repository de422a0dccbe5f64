//! Whitespace (or comma) separated text clouds: one point per line, columns chosen by a
//! [`ColumnMap`]. Lines that are empty or start with `#` or `//` are skipped. A first data line
//! made only of names (e.g. `x y z r g b class_id instance_id`) is read as a header and sets the
//! column map when none is given.

use super::data::{to_color, to_instance, to_label, Builder, CloudData, ReadOptions, ScalarField};
use super::error::{text, CloudIoError};
use crate::cloud::{Channels, Cloud};
use std::io::{Read, Write};

const FMT: &str = "XYZ";

/// Which 0-based column holds what. Columns not named are ignored (or kept as extras `col<k>`
/// with [`ReadOptions::keep_extras`]).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ColumnMap {
    pub xyz: [usize; 3],
    /// Colour columns; values 0..255, or 0..1 when [`ColumnMap::color_unit_float`].
    pub rgb: Option<[usize; 3]>,
    pub color_unit_float: bool,
    /// Label column (integers; negative = [`super::LABEL_NONE`]).
    pub label: Option<usize>,
    /// Instance column (integers; negative = [`super::INSTANCE_NONE`]).
    pub instance: Option<usize>,
}

impl ColumnMap {
    /// `x y z`.
    pub const XYZ: ColumnMap = ColumnMap {
        xyz: [0, 1, 2],
        rgb: None,
        color_unit_float: false,
        label: None,
        instance: None,
    };
    /// `x y z r g b` (0..255).
    pub const XYZ_RGB: ColumnMap = ColumnMap {
        xyz: [0, 1, 2],
        rgb: Some([3, 4, 5]),
        color_unit_float: false,
        label: None,
        instance: None,
    };
    /// TomatoPGT annotated files: `x y z r g b class_id instance_id ann_r ann_g ann_b`.
    pub const TOMATO_PGT: ColumnMap = ColumnMap {
        xyz: [0, 1, 2],
        rgb: Some([3, 4, 5]),
        color_unit_float: false,
        label: Some(6),
        instance: Some(7),
    };

    fn channels(&self) -> Channels {
        Channels {
            color: self.rgb.is_some(),
            label: self.label.is_some(),
            instance: self.instance.is_some(),
        }
    }

    fn max_column(&self) -> usize {
        let mut m = self.xyz.iter().copied().max().unwrap_or(0);
        if let Some(c) = self.rgb {
            m = m.max(c[0]).max(c[1]).max(c[2]);
        }
        m.max(self.label.unwrap_or(0))
            .max(self.instance.unwrap_or(0))
    }

    /// From header names: `x y z`, `r|red g|green b|blue`, `label|class|class_id`,
    /// `instance|instance_id` (case-insensitive). `None` without `x y z`.
    pub fn from_names<S: AsRef<str>>(names: &[S]) -> Option<ColumnMap> {
        let find = |alts: &[&str]| {
            names
                .iter()
                .position(|n| alts.iter().any(|a| n.as_ref().eq_ignore_ascii_case(a)))
        };
        let xyz = [find(&["x"])?, find(&["y"])?, find(&["z"])?];
        let rgb = match (
            find(&["r", "red"]),
            find(&["g", "green"]),
            find(&["b", "blue"]),
        ) {
            (Some(r), Some(g), Some(b)) => Some([r, g, b]),
            _ => None,
        };
        Some(ColumnMap {
            xyz,
            rgb,
            color_unit_float: false,
            label: find(&["label", "class", "class_id"]),
            instance: find(&["instance", "instance_id"]),
        })
    }

    /// Guess from the first data line: 3-5 columns -> `x y z`; 6+ columns whose 4th-6th are
    /// integers in 0..=255 -> `x y z r g b`; plus, with 8+ columns whose 7th-8th are integers,
    /// label and instance (the TomatoPGT layout). Give an explicit map when this is not right.
    pub fn guess(first_line: &[&str]) -> ColumnMap {
        let is_int = |t: &str| t.parse::<i64>().is_ok();
        let is_byte = |t: &str| t.parse::<u8>().is_ok();
        if first_line.len() >= 6 && first_line[3..6].iter().all(|t| is_byte(t)) {
            if first_line.len() >= 8 && first_line[6..8].iter().all(|t| is_int(t)) {
                ColumnMap::TOMATO_PGT
            } else {
                ColumnMap::XYZ_RGB
            }
        } else {
            ColumnMap::XYZ
        }
    }
}

fn split(line: &str) -> Vec<&str> {
    line.split(|c: char| c.is_ascii_whitespace() || c == ',' || c == ';')
        .filter(|t| !t.is_empty())
        .collect()
}

/// Reads a text cloud from `r` with `opts.columns` (or a header line, or [`ColumnMap::guess`]).
pub fn read_xyz(mut r: impl Read, opts: &ReadOptions) -> Result<CloudData, CloudIoError> {
    let mut data = Vec::new();
    r.read_to_end(&mut data)?;
    read_xyz_bytes(&data, opts)
}

/// Reads a text cloud from a byte slice (see [`read_xyz`]).
pub fn read_xyz_bytes(data: &[u8], opts: &ReadOptions) -> Result<CloudData, CloudIoError> {
    let mut map = opts.columns.clone();
    let mut builder: Option<(Builder, usize)> = None;
    let mut extra = Vec::new();
    let mut extra_cols: Vec<usize> = Vec::new();
    for (k, raw) in data.split(|&b| b == b'\n').enumerate() {
        let lineno = k + 1;
        let line = std::str::from_utf8(raw).map_err(|_| text(FMT, lineno, "not UTF-8"))?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("//") {
            continue;
        }
        let tok = split(line);
        if builder.is_none() {
            if tok.iter().all(|t| t.parse::<f64>().is_err()) {
                // A header line of names.
                if map.is_none() {
                    map = Some(ColumnMap::from_names(&tok).ok_or_else(|| {
                        text(FMT, lineno, "header line without x, y and z columns")
                    })?);
                }
                continue;
            }
            let m = map.get_or_insert_with(|| ColumnMap::guess(&tok));
            let width = tok.len();
            if m.max_column() >= width {
                return Err(text(
                    FMT,
                    lineno,
                    format!(
                        "{width} columns, the column map needs {}",
                        m.max_column() + 1
                    ),
                ));
            }
            let mut used = vec![false; width];
            for c in m.xyz {
                used[c] = true;
            }
            for c in m.rgb.into_iter().flatten() {
                used[c] = true;
            }
            for c in m.label.into_iter().chain(m.instance) {
                used[c] = true;
            }
            extra_cols = (0..width).filter(|&c| !used[c]).collect();
            let names = extra_cols.iter().map(|c| format!("col{c}")).collect();
            let expected = (data.len() / (line.len() + 1).max(1)).saturating_add(1);
            let b = Builder::new(m.channels(), names, opts, expected);
            if !b.wants_extras() {
                extra_cols.clear();
            }
            extra = vec![0.0; extra_cols.len()];
            builder = Some((b, width));
        }
        let (Some((b, _width)), Some(m)) = (builder.as_mut(), map.as_ref()) else {
            continue;
        };
        let num = |c: usize| -> Result<f64, CloudIoError> {
            let t = tok
                .get(c)
                .ok_or_else(|| text(FMT, lineno, format!("missing column {}", c + 1)))?;
            t.parse::<f64>()
                .map_err(|_| text(FMT, lineno, format!("bad number {t:?} in column {}", c + 1)))
        };
        let p = [num(m.xyz[0])?, num(m.xyz[1])?, num(m.xyz[2])?];
        let mut rgb = [0u8; 3];
        if let Some(cs) = m.rgb {
            for ch in 0..3 {
                rgb[ch] = to_color(num(cs[ch])?, m.color_unit_float);
            }
        }
        let label = match m.label {
            Some(c) => {
                let v = num(c)?;
                to_label(v).ok_or_else(|| text(FMT, lineno, format!("label {v} out of range")))?
            }
            None => 0,
        };
        let instance = match m.instance {
            Some(c) => {
                let v = num(c)?;
                to_instance(v)
                    .ok_or_else(|| text(FMT, lineno, format!("instance {v} out of range")))?
            }
            None => 0,
        };
        for (e, &c) in extra.iter_mut().zip(&extra_cols) {
            *e = num(c)?;
        }
        b.push(p, rgb, label, instance, &extra);
    }
    match builder {
        Some((b, _)) => Ok(b.finish()),
        None => {
            // No data lines: an empty cloud with the mapped channels.
            let ch = map.map_or(Channels::XYZ, |m| m.channels());
            Ok(CloudData {
                cloud: Cloud::new(ch),
                ..CloudData::default()
            })
        }
    }
}

/// Writes `x y z [r g b] [label] [instance] [extras...]`, one point per line, after a line
/// naming the columns (read back as the column map). Labels/instances equal to the "none" values are written
/// as `-1`.
pub fn write_xyz(
    mut w: impl Write,
    cloud: &Cloud,
    extras: &[ScalarField],
) -> Result<(), CloudIoError> {
    let n = cloud.len();
    for e in extras {
        if e.values.len() != n {
            return Err(CloudIoError::Unwritable(format!(
                "extra field {:?}: needs {n} values",
                e.name
            )));
        }
    }
    let mut out = std::io::BufWriter::new(&mut w);
    let cols = cloud.colors();
    let labels = cloud.labels();
    let insts = cloud.instances();
    let mut hdr = String::from("x y z");
    if cols.is_some() {
        hdr.push_str(" r g b");
    }
    if labels.is_some() {
        hdr.push_str(" label");
    }
    if insts.is_some() {
        hdr.push_str(" instance");
    }
    for e in extras {
        hdr.push(' ');
        hdr.push_str(&e.name);
    }
    hdr.push('\n');
    out.write_all(hdr.as_bytes())?;
    for (i, p) in cloud.points().iter().enumerate() {
        let mut line = format!("{} {} {}", p.x, p.y, p.z);
        if let Some(c) = cols {
            line.push_str(&format!(" {} {} {}", c[i][0], c[i][1], c[i][2]));
        }
        if let Some(l) = labels {
            let v = if l[i] == super::LABEL_NONE {
                -1
            } else {
                l[i] as i64
            };
            line.push_str(&format!(" {v}"));
        }
        if let Some(k) = insts {
            let v = if k[i] == super::INSTANCE_NONE {
                -1
            } else {
                k[i] as i64
            };
            line.push_str(&format!(" {v}"));
        }
        for e in extras {
            line.push_str(&format!(" {}", e.values[i]));
        }
        line.push('\n');
        out.write_all(line.as_bytes())?;
    }
    out.flush()?;
    Ok(())
}
