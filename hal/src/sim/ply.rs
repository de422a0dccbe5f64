//! Minimal PLY point-cloud I/O (vertex element only): writer for `sim-frame` / recording
//! (`x y z red green blue [label instance]`, ascii or binary little endian) and a reader for the
//! replay camera (ascii / binary_little_endian / binary_big_endian, any scalar property types;
//! picks `x y z` and optional `red green blue`). The reader never panics on bad input.

use nalgebra::Point3;
use std::io::{self, Write};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PlyError {
    #[error("not a PLY file")]
    NotPly,
    #[error("bad header: {0}")]
    Header(String),
    #[error("unsupported: {0}")]
    Unsupported(String),
    #[error("truncated data: {0}")]
    Truncated(String),
    #[error("bad ascii value on vertex {0}")]
    BadValue(usize),
}

/// A decoded cloud.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlyCloud {
    pub points: Vec<Point3<f32>>,
    /// Empty if the file has no colours.
    pub colors: Vec<[u8; 3]>,
}

/// Writes a cloud. `labels` = per-point (organ class, instance id) columns.
pub fn write_ply<W: Write>(
    w: &mut W,
    points: &[Point3<f32>],
    colors: &[[u8; 3]],
    labels: Option<(&[u8], &[u32])>,
    binary: bool,
) -> io::Result<()> {
    let n = points.len();
    let has_c = colors.len() == n && n > 0;
    let mut h = String::new();
    h.push_str("ply\n");
    h.push_str(if binary {
        "format binary_little_endian 1.0\n"
    } else {
        "format ascii 1.0\n"
    });
    h.push_str("comment phenobot hal::sim\n");
    h.push_str(&format!("element vertex {n}\n"));
    h.push_str("property float x\nproperty float y\nproperty float z\n");
    if has_c {
        h.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if labels.is_some() {
        h.push_str("property uchar label\nproperty uint instance\n");
    }
    h.push_str("end_header\n");
    w.write_all(h.as_bytes())?;
    for i in 0..n {
        let p = points[i];
        if binary {
            w.write_all(&p.x.to_le_bytes())?;
            w.write_all(&p.y.to_le_bytes())?;
            w.write_all(&p.z.to_le_bytes())?;
            if has_c {
                w.write_all(&colors[i])?;
            }
            if let Some((l, ins)) = labels {
                w.write_all(&[l[i]])?;
                w.write_all(&ins[i].to_le_bytes())?;
            }
        } else {
            write!(w, "{} {} {}", p.x, p.y, p.z)?;
            if has_c {
                let c = colors[i];
                write!(w, " {} {} {}", c[0], c[1], c[2])?;
            }
            if let Some((l, ins)) = labels {
                write!(w, " {} {}", l[i], ins[i])?;
            }
            w.write_all(b"\n")?;
        }
    }
    Ok(())
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Ty {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Ty {
    fn parse(s: &str) -> Option<Ty> {
        Some(match s {
            "char" | "int8" => Ty::I8,
            "uchar" | "uint8" => Ty::U8,
            "short" | "int16" => Ty::I16,
            "ushort" | "uint16" => Ty::U16,
            "int" | "int32" => Ty::I32,
            "uint" | "uint32" => Ty::U32,
            "float" | "float32" => Ty::F32,
            "double" | "float64" => Ty::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Ty::I8 | Ty::U8 => 1,
            Ty::I16 | Ty::U16 => 2,
            Ty::I32 | Ty::U32 | Ty::F32 => 4,
            Ty::F64 => 8,
        }
    }
    fn read(self, b: &[u8], le: bool) -> f64 {
        macro_rules! rd {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                (if le {
                    <$t>::from_le_bytes(a)
                } else {
                    <$t>::from_be_bytes(a)
                }) as f64
            }};
        }
        match self {
            Ty::I8 => b[0] as i8 as f64,
            Ty::U8 => b[0] as f64,
            Ty::I16 => rd!(i16, 2),
            Ty::U16 => rd!(u16, 2),
            Ty::I32 => rd!(i32, 4),
            Ty::U32 => rd!(u32, 4),
            Ty::F32 => rd!(f32, 4),
            Ty::F64 => rd!(f64, 8),
        }
    }
}

/// Decodes a PLY file's vertex element.
pub fn read_ply(bytes: &[u8]) -> Result<PlyCloud, PlyError> {
    if !bytes.starts_with(b"ply") {
        return Err(PlyError::NotPly);
    }
    let end = find(bytes, b"end_header").ok_or_else(|| PlyError::Header("no end_header".into()))?;
    let mut body = end + b"end_header".len();
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) != Some(&b'\n') {
        return Err(PlyError::Header(
            "end_header not followed by newline".into(),
        ));
    }
    body += 1;
    let header =
        std::str::from_utf8(&bytes[..end]).map_err(|_| PlyError::Header("not utf-8".into()))?;
    let mut format = None;
    let mut n_vertex: Option<usize> = None;
    let mut props: Vec<(String, Ty)> = Vec::new();
    let mut in_vertex = false;
    let mut seen_element = false;
    for line in header.lines().skip(1) {
        let t: Vec<&str> = line.split_whitespace().collect();
        match t.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => format = t.get(1).map(|s| s.to_string()),
            Some("element") => {
                if t.len() != 3 {
                    return Err(PlyError::Header(format!("bad element line '{line}'")));
                }
                if t[1] == "vertex" {
                    if seen_element {
                        return Err(PlyError::Unsupported(
                            "vertex must be the first element".into(),
                        ));
                    }
                    n_vertex = Some(
                        t[2].parse()
                            .map_err(|_| PlyError::Header("bad vertex count".into()))?,
                    );
                    in_vertex = true;
                } else {
                    in_vertex = false;
                }
                seen_element = true;
            }
            Some("property") if in_vertex => {
                if t.len() != 3 {
                    return Err(PlyError::Unsupported(format!("vertex property '{line}'")));
                }
                let ty = Ty::parse(t[1])
                    .ok_or_else(|| PlyError::Unsupported(format!("type {}", t[1])))?;
                props.push((t[2].to_string(), ty));
            }
            Some("property") => {}
            Some(other) => return Err(PlyError::Header(format!("unknown keyword '{other}'"))),
        }
    }
    let n = n_vertex.ok_or_else(|| PlyError::Header("no vertex element".into()))?;
    let idx = |names: &[&str]| props.iter().position(|(p, _)| names.contains(&p.as_str()));
    let (ix, iy, iz) = match (idx(&["x"]), idx(&["y"]), idx(&["z"])) {
        (Some(a), Some(b), Some(c)) => (a, b, c),
        _ => return Err(PlyError::Header("vertex lacks x, y or z".into())),
    };
    let rgb = match (
        idx(&["red", "r"]),
        idx(&["green", "g"]),
        idx(&["blue", "b"]),
    ) {
        (Some(a), Some(b), Some(c)) => Some((a, b, c)),
        _ => None,
    };
    let data = &bytes[body..];
    let mut vals = vec![0.0f64; props.len()];
    let mut out = PlyCloud::default();
    let push = |vals: &[f64], out: &mut PlyCloud| {
        out.points.push(Point3::new(
            vals[ix] as f32,
            vals[iy] as f32,
            vals[iz] as f32,
        ));
        if let Some((r, g, b)) = rgb {
            let c = |v: f64| v.clamp(0.0, 255.0) as u8;
            out.colors.push([c(vals[r]), c(vals[g]), c(vals[b])]);
        }
    };
    match format.as_deref() {
        Some("ascii") => {
            let text = std::str::from_utf8(data).map_err(|_| PlyError::BadValue(0))?;
            let mut lines = text.lines().filter(|l| !l.trim().is_empty());
            if n > text.len() {
                return Err(PlyError::Truncated(format!(
                    "{n} vertices in {} bytes",
                    text.len()
                )));
            }
            out.points.reserve(n);
            for k in 0..n {
                let l = lines
                    .next()
                    .ok_or_else(|| PlyError::Truncated(format!("vertex {k}")))?;
                let mut it = l.split_whitespace();
                for v in vals.iter_mut() {
                    *v = it
                        .next()
                        .and_then(|s| s.parse().ok())
                        .ok_or(PlyError::BadValue(k))?;
                }
                push(&vals, &mut out);
            }
        }
        Some(f @ ("binary_little_endian" | "binary_big_endian")) => {
            let le = f == "binary_little_endian";
            let stride: usize = props.iter().map(|p| p.1.size()).sum();
            if stride == 0 || data.len() / stride < n {
                return Err(PlyError::Truncated(format!(
                    "{n} vertices of {stride} bytes, {} bytes",
                    data.len()
                )));
            }
            out.points.reserve(n);
            for k in 0..n {
                let mut off = k * stride;
                for (v, (_, ty)) in vals.iter_mut().zip(props.iter()) {
                    *v = ty.read(&data[off..], le);
                    off += ty.size();
                }
                push(&vals, &mut out);
            }
        }
        other => return Err(PlyError::Unsupported(format!("format {other:?}"))),
    }
    Ok(out)
}

fn find(h: &[u8], n: &[u8]) -> Option<usize> {
    h.windows(n.len()).position(|w| w == n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn round_trip_ascii_and_binary() {
        let pts = vec![
            Point3::new(0.1f32, -2.5, 3.25),
            Point3::new(1e-3, 0.0, -7.0),
        ];
        let cols = vec![[1u8, 2, 3], [250, 128, 0]];
        for bin in [false, true] {
            let mut buf = Vec::new();
            write_ply(&mut buf, &pts, &cols, Some((&[3, 1], &[1003, 1000])), bin).unwrap();
            let c = read_ply(&buf).unwrap();
            assert_eq!(c.points, pts);
            assert_eq!(c.colors, cols);
        }
    }

    #[test]
    fn truncated_and_garbage_are_errors() {
        let pts = vec![Point3::new(0.1f32, -2.5, 3.25); 10];
        let mut buf = Vec::new();
        write_ply(&mut buf, &pts, &[], None, true).unwrap();
        assert!(matches!(
            read_ply(&buf[..buf.len() - 3]),
            Err(PlyError::Truncated(_))
        ));
        assert_eq!(read_ply(b"hello"), Err(PlyError::NotPly));
        assert!(read_ply(b"ply\nformat ascii 1.0\nelement vertex 99999999999\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n").is_err());
    }

    proptest! {
        #[test]
        fn reader_never_panics(data in proptest::collection::vec(any::<u8>(), 0..400), cut in 0usize..400) {
            let mut buf = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty double z\nproperty uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n".to_vec();
            buf.extend_from_slice(&data);
            let _ = read_ply(&buf);
            let c = cut.min(buf.len());
            let _ = read_ply(&buf[..c]);
            let _ = read_ply(&data);
        }
    }
}
