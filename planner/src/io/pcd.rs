//! PCD v0.7 codec (PCL's point cloud data format): `DATA ascii`, `binary` and
//! `binary_compressed` (LZF, column-major); fields `x y z`, packed `rgb`/`rgba` (float or uint
//! bits `0xAARRGGBB`), `label` and `instance` into the cloud's channels; every other field
//! (`normal_x`, `curvature`, `intensity`, ...) kept in [`CloudData::extras`] on request (a field
//! with `COUNT n > 1` becomes `name_0 .. name_{n-1}`; `_` padding fields are skipped). Points with
//! a NaN coordinate (PCL's invalid points) are dropped unless [`ReadOptions::keep_non_finite`].

use super::data::{to_instance, to_label, Builder, CloudData, ReadOptions, ScalarField};
use super::error::{binary, header, text, CloudIoError};
use crate::cloud::{Channels, Cloud};
use std::io::{Read, Write};

const FMT: &str = "PCD";

/// PCD body encodings this codec writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PcdFormat {
    Ascii,
    Binary,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    I,
    U,
    F,
}

#[derive(Clone, Debug)]
struct Field {
    name: String,
    size: usize,
    kind: Kind,
    count: usize,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    X,
    Y,
    Z,
    Rgb,
    Label,
    Instance,
    Extra(usize),
    Skip,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Data {
    Ascii,
    Binary,
    Compressed,
}

struct Header {
    fields: Vec<Field>,
    points: usize,
    data: Data,
    body: usize,
    lines: usize,
}

fn next_line<'a>(data: &'a [u8], pos: &mut usize) -> Option<&'a [u8]> {
    if *pos >= data.len() {
        return None;
    }
    let start = *pos;
    let end = data[start..]
        .iter()
        .position(|&b| b == b'\n')
        .map_or(data.len(), |k| start + k);
    *pos = (end + 1).min(data.len());
    let mut line = &data[start..end];
    if line.last() == Some(&b'\r') {
        line = &line[..line.len() - 1];
    }
    Some(line)
}

fn parse_header(data: &[u8]) -> Result<Header, CloudIoError> {
    let mut pos = 0;
    let mut lineno = 0;
    let mut names: Option<Vec<String>> = None;
    let mut sizes: Option<Vec<usize>> = None;
    let mut kinds: Option<Vec<Kind>> = None;
    let mut counts: Option<Vec<usize>> = None;
    let mut width: Option<usize> = None;
    let mut height: Option<usize> = None;
    let mut points: Option<usize> = None;
    let data_kind;
    loop {
        let Some(raw) = next_line(data, &mut pos) else {
            return Err(header(FMT, lineno, "missing DATA line"));
        };
        lineno += 1;
        let line = std::str::from_utf8(raw).map_err(|_| header(FMT, lineno, "not UTF-8"))?;
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tok = line.split_ascii_whitespace();
        let kw = tok.next().unwrap_or("").to_ascii_uppercase();
        let rest: Vec<&str> = tok.collect();
        let nums = |what: &str| -> Result<Vec<usize>, CloudIoError> {
            rest.iter()
                .map(|t| t.parse::<usize>())
                .collect::<Result<Vec<_>, _>>()
                .map_err(|_| header(FMT, lineno, format!("{what}: not a list of integers")))
        };
        let one = |what: &str| -> Result<usize, CloudIoError> {
            match nums(what)?.as_slice() {
                [v] => Ok(*v),
                _ => Err(header(FMT, lineno, format!("{what}: expected one integer"))),
            }
        };
        match kw.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => names = Some(rest.iter().map(|s| s.to_string()).collect()),
            "SIZE" => sizes = Some(nums("SIZE")?),
            "COUNT" => counts = Some(nums("COUNT")?),
            "TYPE" => {
                kinds = Some(
                    rest.iter()
                        .map(|t| match *t {
                            "I" | "i" => Ok(Kind::I),
                            "U" | "u" => Ok(Kind::U),
                            "F" | "f" => Ok(Kind::F),
                            _ => Err(header(FMT, lineno, format!("unknown TYPE {t:?}"))),
                        })
                        .collect::<Result<Vec<_>, _>>()?,
                )
            }
            "WIDTH" => width = Some(one("WIDTH")?),
            "HEIGHT" => height = Some(one("HEIGHT")?),
            "POINTS" => points = Some(one("POINTS")?),
            "DATA" => {
                data_kind = match rest.first().map(|s| s.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => Data::Ascii,
                    Some("binary") => Data::Binary,
                    Some("binary_compressed") => Data::Compressed,
                    other => return Err(header(FMT, lineno, format!("unknown DATA {other:?}"))),
                };
                break;
            }
            other => return Err(header(FMT, lineno, format!("unknown keyword {other:?}"))),
        }
    }
    let names = names.ok_or_else(|| header(FMT, lineno, "no FIELDS line"))?;
    let n = names.len();
    let sizes = sizes.unwrap_or_else(|| vec![4; n]);
    let kinds = kinds.unwrap_or_else(|| vec![Kind::F; n]);
    let counts = counts.unwrap_or_else(|| vec![1; n]);
    if sizes.len() != n || kinds.len() != n || counts.len() != n {
        return Err(header(FMT, lineno, "FIELDS/SIZE/TYPE/COUNT lengths differ"));
    }
    let mut fields = Vec::with_capacity(n);
    for i in 0..n {
        let ok = match kinds[i] {
            Kind::F => matches!(sizes[i], 4 | 8),
            _ => matches!(sizes[i], 1 | 2 | 4 | 8),
        };
        if !ok || counts[i] == 0 || counts[i] > 1 << 16 {
            return Err(header(
                FMT,
                lineno,
                format!("field {:?}: bad SIZE/TYPE/COUNT", names[i]),
            ));
        }
        fields.push(Field {
            name: names[i].clone(),
            size: sizes[i],
            kind: kinds[i],
            count: counts[i],
        });
    }
    let points = match (points, width, height) {
        (Some(p), _, _) => p,
        (None, Some(w), Some(h)) => w
            .checked_mul(h)
            .ok_or_else(|| header(FMT, lineno, "WIDTH*HEIGHT overflows"))?,
        _ => return Err(header(FMT, lineno, "no POINTS (or WIDTH and HEIGHT)")),
    };
    Ok(Header {
        fields,
        points,
        data: data_kind,
        body: pos,
        lines: lineno,
    })
}

/// Roles of the flattened values (one per field component), extra names, channels.
fn roles(fields: &[Field]) -> Result<(Vec<Role>, Vec<String>, Channels), String> {
    let mut roles = Vec::new();
    let mut extras = Vec::new();
    let mut ch = Channels::XYZ;
    let mut xyz = [false; 3];
    for f in fields {
        for k in 0..f.count {
            let r = if f.count > 1 {
                if f.name == "_" {
                    Role::Skip
                } else {
                    extras.push(format!("{}_{k}", f.name));
                    Role::Extra(extras.len() - 1)
                }
            } else {
                match f.name.as_str() {
                    "x" => {
                        xyz[0] = true;
                        Role::X
                    }
                    "y" => {
                        xyz[1] = true;
                        Role::Y
                    }
                    "z" => {
                        xyz[2] = true;
                        Role::Z
                    }
                    "rgb" | "rgba" if f.size == 4 => {
                        ch.color = true;
                        Role::Rgb
                    }
                    "label" => {
                        ch.label = true;
                        Role::Label
                    }
                    "instance" => {
                        ch.instance = true;
                        Role::Instance
                    }
                    "_" => Role::Skip,
                    _ => {
                        extras.push(f.name.clone());
                        Role::Extra(extras.len() - 1)
                    }
                }
            };
            roles.push(r);
        }
    }
    if xyz != [true; 3] {
        return Err("FIELDS lack x, y or z".into());
    }
    Ok((roles, extras, ch))
}

fn decode(b: &[u8], kind: Kind, size: usize) -> f64 {
    macro_rules! get {
        ($t:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            <$t>::from_le_bytes(a) as f64
        }};
    }
    match (kind, size) {
        (Kind::I, 1) => b[0] as i8 as f64,
        (Kind::U, 1) => b[0] as f64,
        (Kind::I, 2) => get!(i16, 2),
        (Kind::U, 2) => get!(u16, 2),
        (Kind::I, 4) => get!(i32, 4),
        (Kind::U, 4) => get!(u32, 4),
        (Kind::F, 4) => get!(f32, 4),
        (Kind::I, 8) => get!(i64, 8),
        (Kind::U, 8) => get!(u64, 8),
        (Kind::F, 8) => get!(f64, 8),
        _ => f64::NAN, // excluded by the header check
    }
}

fn unpack_rgb(bits: u32) -> [u8; 3] {
    [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]
}

struct Point {
    p: [f64; 3],
    rgb: [u8; 3],
    label: u8,
    instance: u32,
}

fn apply(pt: &mut Point, role: Role, val: f64, extra: &mut [f64]) -> Result<(), String> {
    match role {
        Role::X => pt.p[0] = val,
        Role::Y => pt.p[1] = val,
        Role::Z => pt.p[2] = val,
        Role::Label => {
            pt.label = to_label(val).ok_or_else(|| format!("label {val} out of 0..=255"))?
        }
        Role::Instance => {
            pt.instance = to_instance(val).ok_or_else(|| format!("instance {val} out of range"))?
        }
        Role::Extra(k) => {
            if let Some(e) = extra.get_mut(k) {
                *e = val;
            }
        }
        Role::Rgb | Role::Skip => {}
    }
    Ok(())
}

/// Reads a PCD v0.7 cloud from `r`.
pub fn read_pcd(mut r: impl Read, opts: &ReadOptions) -> Result<CloudData, CloudIoError> {
    let mut data = Vec::new();
    r.read_to_end(&mut data)?;
    read_pcd_bytes(&data, opts)
}

/// Reads a PCD v0.7 cloud from a byte slice (see [`read_pcd`]).
pub fn read_pcd_bytes(data: &[u8], opts: &ReadOptions) -> Result<CloudData, CloudIoError> {
    let h = parse_header(data)?;
    let (roles, extra_names, channels) = roles(&h.fields).map_err(|m| header(FMT, h.lines, m))?;
    let n_extra = extra_names.len();
    // Flattened value layout: (kind, size) per component.
    let comps: Vec<(Kind, usize)> = h
        .fields
        .iter()
        .flat_map(|f| std::iter::repeat_n((f.kind, f.size), f.count))
        .collect();
    let stride: usize = comps.iter().map(|c| c.1).sum();
    let remaining = data.len() - h.body;
    let mut extra = vec![0.0; n_extra];
    let blank = || Point {
        p: [0.0; 3],
        rgb: [0; 3],
        label: 0,
        instance: 0,
    };
    match h.data {
        Data::Ascii => {
            let mut b = Builder::new(channels, extra_names, opts, h.points.min(remaining / 2));
            let mut pos = h.body;
            let mut lineno = h.lines;
            let mut got = 0;
            while got < h.points {
                let Some(raw) = next_line(data, &mut pos) else {
                    return Err(text(
                        FMT,
                        lineno + 1,
                        format!("end of file after {got} of {} points", h.points),
                    ));
                };
                lineno += 1;
                let line = std::str::from_utf8(raw).map_err(|_| text(FMT, lineno, "not UTF-8"))?;
                if line.trim().is_empty() {
                    continue;
                }
                let mut pt = blank();
                let mut tok = line.split_ascii_whitespace();
                for (&role, &(kind, size)) in roles.iter().zip(&comps) {
                    let t = tok
                        .next()
                        .ok_or_else(|| text(FMT, lineno, "too few values"))?;
                    if role == Role::Rgb {
                        // Packed colour: PCL writes float-typed rgb as the float's value, uint rgb
                        // as the integer.
                        let bits = if kind == Kind::F {
                            t.parse::<f32>().map(f32::to_bits).ok()
                        } else {
                            t.parse::<u32>().ok()
                        }
                        .ok_or_else(|| text(FMT, lineno, format!("bad rgb {t:?}")))?;
                        pt.rgb = unpack_rgb(bits);
                        continue;
                    }
                    let _ = size;
                    let val = t
                        .parse::<f64>()
                        .map_err(|_| text(FMT, lineno, format!("bad number {t:?}")))?;
                    apply(&mut pt, role, val, &mut extra).map_err(|m| text(FMT, lineno, m))?;
                }
                b.push(pt.p, pt.rgb, pt.label, pt.instance, &extra);
                got += 1;
            }
            Ok(b.finish())
        }
        Data::Binary => {
            let need = h.points.checked_mul(stride);
            if need.is_none_or(|need| need > remaining) {
                let whole = remaining / stride.max(1);
                return Err(binary(
                    FMT,
                    h.body + whole * stride,
                    format!("data holds {whole} of {} points", h.points),
                ));
            }
            let mut b = Builder::new(channels, extra_names, opts, h.points);
            for i in 0..h.points {
                let rec = &data[h.body + i * stride..h.body + (i + 1) * stride];
                let mut pt = blank();
                let mut off = 0;
                for (&role, &(kind, size)) in roles.iter().zip(&comps) {
                    let v = &rec[off..off + size];
                    if role == Role::Rgb {
                        pt.rgb = [v[2], v[1], v[0]];
                    } else if role != Role::Skip {
                        apply(&mut pt, role, decode(v, kind, size), &mut extra)
                            .map_err(|m| binary(FMT, h.body + i * stride + off, m))?;
                    }
                    off += size;
                }
                b.push(pt.p, pt.rgb, pt.label, pt.instance, &extra);
            }
            Ok(b.finish())
        }
        Data::Compressed => {
            let at = h.body;
            if remaining < 8 {
                return Err(binary(FMT, at, "missing compressed sizes"));
            }
            let csize =
                u32::from_le_bytes([data[at], data[at + 1], data[at + 2], data[at + 3]]) as usize;
            let usize_ =
                u32::from_le_bytes([data[at + 4], data[at + 5], data[at + 6], data[at + 7]])
                    as usize;
            if csize > remaining - 8 {
                return Err(binary(FMT, at, "compressed size exceeds the file"));
            }
            if h.points.checked_mul(stride) != Some(usize_) {
                return Err(binary(
                    FMT,
                    at + 4,
                    "uncompressed size does not match POINTS x record size",
                ));
            }
            let raw = lzf_decompress(&data[at + 8..at + 8 + csize], usize_)
                .map_err(|(off, m)| binary(FMT, at + 8 + off, m))?;
            let mut b = Builder::new(channels, extra_names, opts, h.points);
            // Column-major: all values of component 0, then component 1, ...
            let mut col_start = Vec::with_capacity(comps.len());
            let mut acc = 0;
            for &(_, size) in &comps {
                col_start.push(acc);
                acc += size * h.points;
            }
            for i in 0..h.points {
                let mut pt = blank();
                for (c, (&role, &(kind, size))) in roles.iter().zip(&comps).enumerate() {
                    let off = col_start[c] + i * size;
                    let v = &raw[off..off + size];
                    if role == Role::Rgb {
                        pt.rgb = [v[2], v[1], v[0]];
                    } else if role != Role::Skip {
                        apply(&mut pt, role, decode(v, kind, size), &mut extra)
                            .map_err(|m| binary(FMT, at + 8, format!("point {i}: {m}")))?;
                    }
                }
                b.push(pt.p, pt.rgb, pt.label, pt.instance, &extra);
            }
            Ok(b.finish())
        }
    }
}

/// LZF decompression (liblzf format, as used by PCL's `binary_compressed`). Errors carry the
/// offset inside `input`.
fn lzf_decompress(input: &[u8], out_len: usize) -> Result<Vec<u8>, (usize, &'static str)> {
    let mut out = Vec::with_capacity(out_len);
    let mut ip = 0;
    while ip < input.len() {
        let ctrl = input[ip] as usize;
        let at = ip;
        ip += 1;
        if ctrl < 32 {
            let len = ctrl + 1;
            if ip + len > input.len() {
                return Err((at, "LZF literal run past the end"));
            }
            if out.len() + len > out_len {
                return Err((at, "LZF output overflows the declared size"));
            }
            out.extend_from_slice(&input[ip..ip + len]);
            ip += len;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                let Some(&e) = input.get(ip) else {
                    return Err((at, "LZF truncated back-reference"));
                };
                len += e as usize;
                ip += 1;
            }
            let Some(&lo) = input.get(ip) else {
                return Err((at, "LZF truncated back-reference"));
            };
            ip += 1;
            let dist = ((ctrl & 0x1f) << 8) + lo as usize + 1;
            len += 2;
            if dist > out.len() {
                return Err((at, "LZF back-reference before the start"));
            }
            if out.len() + len > out_len {
                return Err((at, "LZF output overflows the declared size"));
            }
            let start = out.len() - dist;
            for k in 0..len {
                let byte = out[start + k];
                out.push(byte);
            }
        }
    }
    if out.len() != out_len {
        return Err((input.len(), "LZF output shorter than declared"));
    }
    Ok(out)
}

/// Writes `cloud` as PCD v0.7: `x y z` (F 4), packed `rgb` (F 4, PCL convention) for colour,
/// `label` (U 4), `instance` (U 4), then `extras` (F 8); `WIDTH = POINTS`, `HEIGHT 1`.
pub fn write_pcd(
    mut w: impl Write,
    cloud: &Cloud,
    format: PcdFormat,
    extras: &[ScalarField],
) -> Result<(), CloudIoError> {
    let n = cloud.len();
    for e in extras {
        if e.values.len() != n || e.name.split_ascii_whitespace().count() != 1 {
            return Err(CloudIoError::Unwritable(format!(
                "extra field {:?}: needs {n} values and a one-word name",
                e.name
            )));
        }
    }
    let cols = cloud.colors();
    let labels = cloud.labels();
    let insts = cloud.instances();
    let mut names = vec!["x", "y", "z"];
    let mut sizes = vec!["4", "4", "4"];
    let mut types = vec!["F", "F", "F"];
    if cols.is_some() {
        names.push("rgb");
        sizes.push("4");
        types.push("F");
    }
    if labels.is_some() {
        names.push("label");
        sizes.push("4");
        types.push("U");
    }
    if insts.is_some() {
        names.push("instance");
        sizes.push("4");
        types.push("U");
    }
    for e in extras {
        names.push(&e.name);
        sizes.push("8");
        types.push("F");
    }
    let counts = vec!["1"; names.len()];
    let data = match format {
        PcdFormat::Ascii => "ascii",
        PcdFormat::Binary => "binary",
    };
    let hdr = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\nTYPE {}\nCOUNT {}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n",
        names.join(" "),
        sizes.join(" "),
        types.join(" "),
        counts.join(" ")
    );
    let mut out = std::io::BufWriter::new(&mut w);
    out.write_all(hdr.as_bytes())?;
    let pts = cloud.points();
    let packed = |c: [u8; 3]| ((c[0] as u32) << 16) | ((c[1] as u32) << 8) | c[2] as u32;
    for i in 0..n {
        let p = pts[i];
        match format {
            PcdFormat::Ascii => {
                let mut line = format!("{} {} {}", p.x, p.y, p.z);
                if let Some(c) = cols {
                    line.push_str(&format!(" {:e}", f32::from_bits(packed(c[i]))));
                }
                if let Some(l) = labels {
                    line.push_str(&format!(" {}", l[i]));
                }
                if let Some(k) = insts {
                    line.push_str(&format!(" {}", k[i]));
                }
                for e in extras {
                    line.push_str(&format!(" {}", e.values[i]));
                }
                line.push('\n');
                out.write_all(line.as_bytes())?;
            }
            PcdFormat::Binary => {
                out.write_all(&p.x.to_le_bytes())?;
                out.write_all(&p.y.to_le_bytes())?;
                out.write_all(&p.z.to_le_bytes())?;
                if let Some(c) = cols {
                    out.write_all(&packed(c[i]).to_le_bytes())?;
                }
                if let Some(l) = labels {
                    out.write_all(&(l[i] as u32).to_le_bytes())?;
                }
                if let Some(k) = insts {
                    out.write_all(&k[i].to_le_bytes())?;
                }
                for e in extras {
                    out.write_all(&e.values[i].to_le_bytes())?;
                }
            }
        }
    }
    out.flush()?;
    Ok(())
}
