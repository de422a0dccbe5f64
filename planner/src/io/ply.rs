//! PLY codec (Turk 1994 / `rply` semantics): `ascii`, `binary_little_endian`,
//! `binary_big_endian`; any scalar type for `x y z` (float and double in practice); colour from
//! `red green blue`, `r g b` or `diffuse_red diffuse_green diffuse_blue` (integer types as 0..255,
//! float types as 0..1); `label`/`class`/`class_id` and `instance`/`instance_id` into the cloud's
//! channels; other vertex scalars kept in [`CloudData::extras`] on request; list properties and
//! other elements (faces, ...) skipped.

use super::data::{to_color, to_instance, to_label, Builder, CloudData, ReadOptions, ScalarField};
use super::error::{binary, header, text, CloudIoError};
use crate::cloud::{Channels, Cloud};
use std::io::{Read, Write};

const FMT: &str = "PLY";

/// PLY body encodings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

/// PLY scalar types (`char uchar short ushort int uint float double` and their `int8 ...` aliases).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    pub(crate) fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
    /// Decodes one value from exactly `size()` bytes.
    #[inline]
    pub(crate) fn decode(self, b: &[u8], big: bool) -> f64 {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                if big {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            Scalar::I8 => b[0] as i8 as f64,
            Scalar::U8 => b[0] as f64,
            Scalar::I16 => get!(i16, 2),
            Scalar::U16 => get!(u16, 2),
            Scalar::I32 => get!(i32, 4),
            Scalar::U32 => get!(u32, 4),
            Scalar::F32 => get!(f32, 4),
            Scalar::F64 => get!(f64, 8),
        }
    }
}

#[derive(Clone, Debug)]
enum Property {
    Scalar(Scalar, String),
    List(Scalar, Scalar, String),
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

/// What a vertex property becomes.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    X,
    Y,
    Z,
    Color(usize),
    Label,
    Instance,
    Extra(usize),
    Skip,
}

struct Header {
    format: PlyFormat,
    elements: Vec<Element>,
    /// Byte offset of the body.
    body: usize,
    /// Number of header lines (for text line numbers).
    lines: usize,
}

/// Splits off the next line of `data` at `pos` (without `\n` / `\r\n`); `None` at the end.
fn next_line<'a>(data: &'a [u8], pos: &mut usize) -> Option<(usize, &'a [u8])> {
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
    Some((start, line))
}

fn parse_header(data: &[u8]) -> Result<Header, CloudIoError> {
    let mut pos = 0;
    let mut lineno = 0;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some((_, raw)) = next_line(data, &mut pos) else {
            return Err(header(FMT, lineno, "missing end_header"));
        };
        lineno += 1;
        let line = std::str::from_utf8(raw).map_err(|_| header(FMT, lineno, "not UTF-8"))?;
        let mut tok = line.split_ascii_whitespace();
        let Some(kw) = tok.next() else {
            continue;
        };
        if lineno == 1 {
            if kw != "ply" {
                return Err(header(FMT, 1, "first line is not 'ply'"));
            }
            continue;
        }
        match kw {
            "comment" | "obj_info" => {}
            "format" => {
                format = Some(match tok.next() {
                    Some("ascii") => PlyFormat::Ascii,
                    Some("binary_little_endian") => PlyFormat::BinaryLittleEndian,
                    Some("binary_big_endian") => PlyFormat::BinaryBigEndian,
                    other => {
                        return Err(header(FMT, lineno, format!("unknown format {other:?}")));
                    }
                });
            }
            "element" => {
                let name = tok
                    .next()
                    .ok_or_else(|| header(FMT, lineno, "element without name"))?;
                let count = tok
                    .next()
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| header(FMT, lineno, "element count is not a number"))?;
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    props: Vec::new(),
                });
            }
            "property" => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| header(FMT, lineno, "property before any element"))?;
                let ty = tok
                    .next()
                    .ok_or_else(|| header(FMT, lineno, "property without type"))?;
                let prop = if ty == "list" {
                    let ct = tok.next().and_then(Scalar::parse);
                    let it = tok.next().and_then(Scalar::parse);
                    let name = tok.next();
                    match (ct, it, name) {
                        (Some(ct), Some(it), Some(n)) if !ct.is_float() => {
                            Property::List(ct, it, n.to_string())
                        }
                        _ => return Err(header(FMT, lineno, "malformed list property")),
                    }
                } else {
                    let st = Scalar::parse(ty)
                        .ok_or_else(|| header(FMT, lineno, format!("unknown type {ty:?}")))?;
                    let name = tok
                        .next()
                        .ok_or_else(|| header(FMT, lineno, "property without name"))?;
                    Property::Scalar(st, name.to_string())
                };
                el.props.push(prop);
            }
            "end_header" => break,
            other => return Err(header(FMT, lineno, format!("unknown keyword {other:?}"))),
        }
    }
    let format = format.ok_or_else(|| header(FMT, lineno, "no format line"))?;
    Ok(Header {
        format,
        elements,
        body: pos,
        lines: lineno,
    })
}

fn roles(el: &Element) -> (Vec<Role>, Vec<String>, Channels) {
    let mut roles = Vec::with_capacity(el.props.len());
    let mut extras = Vec::new();
    let mut ch = Channels::XYZ;
    let mut color_bits = 0u8;
    for p in &el.props {
        let r = match p {
            Property::List(..) => Role::Skip,
            Property::Scalar(_, name) => match name.as_str() {
                "x" => Role::X,
                "y" => Role::Y,
                "z" => Role::Z,
                "red" | "r" | "diffuse_red" => Role::Color(0),
                "green" | "g" | "diffuse_green" => Role::Color(1),
                "blue" | "b" | "diffuse_blue" => Role::Color(2),
                "label" | "class" | "class_id" => Role::Label,
                "instance" | "instance_id" => Role::Instance,
                _ => {
                    extras.push(name.clone());
                    Role::Extra(extras.len() - 1)
                }
            },
        };
        match r {
            Role::Color(k) => color_bits |= 1 << k,
            Role::Label => ch.label = true,
            Role::Instance => ch.instance = true,
            _ => {}
        }
        roles.push(r);
    }
    ch.color = color_bits == 0b111;
    if !ch.color {
        // A partial colour triple is not colour: keep the components as extras.
        for (r, p) in roles.iter_mut().zip(&el.props) {
            if let (Role::Color(_), Property::Scalar(_, name)) = (*r, p) {
                extras.push(name.clone());
                *r = Role::Extra(extras.len() - 1);
            }
        }
    }
    (roles, extras, ch)
}

/// One decoded vertex, filled property by property.
struct Vertex {
    p: [f64; 3],
    rgb: [u8; 3],
    label: u8,
    instance: u32,
}

fn apply(
    v: &mut Vertex,
    role: Role,
    ty: Scalar,
    val: f64,
    extra: &mut [f64],
) -> Result<(), String> {
    match role {
        Role::X => v.p[0] = val,
        Role::Y => v.p[1] = val,
        Role::Z => v.p[2] = val,
        Role::Color(k) => v.rgb[k] = to_color(val, ty.is_float()),
        Role::Label => {
            v.label = to_label(val).ok_or_else(|| format!("label {val} out of 0..=255"))?
        }
        Role::Instance => {
            v.instance = to_instance(val).ok_or_else(|| format!("instance {val} out of range"))?
        }
        Role::Extra(k) => {
            if let Some(e) = extra.get_mut(k) {
                *e = val;
            }
        }
        Role::Skip => {}
    }
    Ok(())
}

/// Reads a PLY cloud (the `vertex` element) from `r`.
pub fn read_ply(mut r: impl Read, opts: &ReadOptions) -> Result<CloudData, CloudIoError> {
    let mut data = Vec::new();
    r.read_to_end(&mut data)?;
    read_ply_bytes(&data, opts)
}

/// Reads a PLY cloud from a byte slice (see [`read_ply`]).
pub fn read_ply_bytes(data: &[u8], opts: &ReadOptions) -> Result<CloudData, CloudIoError> {
    let h = parse_header(data)?;
    let vi = h
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| header(FMT, h.lines, "no vertex element"))?;
    let vel = &h.elements[vi];
    for axis in ["x", "y", "z"] {
        if !vel
            .props
            .iter()
            .any(|p| matches!(p, Property::Scalar(_, n) if n == axis))
        {
            return Err(header(
                FMT,
                h.lines,
                format!("vertex has no '{axis}' property"),
            ));
        }
    }
    let (roles, extra_names, channels) = roles(vel);
    let n_extra = extra_names.len();
    let remaining = data.len() - h.body;
    match h.format {
        PlyFormat::Ascii => {
            let expected = vel.count.min(remaining / 2);
            let mut b = Builder::new(channels, extra_names, opts, expected);
            read_ascii(data, &h, vi, &roles, n_extra, &mut b)?;
            Ok(b.finish())
        }
        f => {
            let big = f == PlyFormat::BinaryBigEndian;
            let min_stride: usize = vel
                .props
                .iter()
                .map(|p| match p {
                    Property::Scalar(t, _) => t.size(),
                    Property::List(c, _, _) => c.size(),
                })
                .sum::<usize>()
                .max(1);
            let expected = vel.count.min(remaining / min_stride);
            let mut b = Builder::new(channels, extra_names, opts, expected);
            read_binary(data, &h, vi, &roles, n_extra, big, &mut b)?;
            Ok(b.finish())
        }
    }
}

fn read_ascii(
    data: &[u8],
    h: &Header,
    vi: usize,
    roles: &[Role],
    n_extra: usize,
    b: &mut Builder,
) -> Result<(), CloudIoError> {
    let mut pos = h.body;
    let mut lineno = h.lines;
    let mut extra = vec![0.0; n_extra];
    let next = |pos: &mut usize, lineno: &mut usize| -> Result<String, CloudIoError> {
        loop {
            let Some((_, raw)) = next_line(data, pos) else {
                return Err(text(FMT, *lineno + 1, "unexpected end of file"));
            };
            *lineno += 1;
            let line = std::str::from_utf8(raw).map_err(|_| text(FMT, *lineno, "not UTF-8"))?;
            if !line.trim().is_empty() {
                return Ok(line.to_string());
            }
        }
    };
    for el in &h.elements[..vi] {
        for _ in 0..el.count {
            next(&mut pos, &mut lineno)?;
        }
    }
    let vel = &h.elements[vi];
    for _ in 0..vel.count {
        let line = next(&mut pos, &mut lineno)?;
        let mut tok = line.split_ascii_whitespace();
        let mut v = Vertex {
            p: [0.0; 3],
            rgb: [0; 3],
            label: 0,
            instance: 0,
        };
        let mut take = |what: &str| -> Result<f64, CloudIoError> {
            let t = tok
                .next()
                .ok_or_else(|| text(FMT, lineno, format!("missing value for {what}")))?;
            t.parse::<f64>()
                .map_err(|_| text(FMT, lineno, format!("bad number {t:?} for {what}")))
        };
        for (p, &role) in vel.props.iter().zip(roles) {
            match p {
                Property::Scalar(ty, name) => {
                    let val = take(name)?;
                    apply(&mut v, role, *ty, val, &mut extra).map_err(|m| text(FMT, lineno, m))?;
                }
                Property::List(_, _, name) => {
                    let n = take(name)?;
                    if !(n >= 0.0 && n.fract() == 0.0 && n <= 1e6) {
                        return Err(text(FMT, lineno, format!("bad list length {n}")));
                    }
                    for _ in 0..n as usize {
                        take(name)?;
                    }
                }
            }
        }
        b.push(v.p, v.rgb, v.label, v.instance, &extra);
    }
    Ok(())
}

fn read_binary(
    data: &[u8],
    h: &Header,
    vi: usize,
    roles: &[Role],
    n_extra: usize,
    big: bool,
    b: &mut Builder,
) -> Result<(), CloudIoError> {
    let mut pos = h.body;
    let take = |pos: &mut usize, ty: Scalar| -> Result<f64, CloudIoError> {
        let n = ty.size();
        if data.len() - *pos < n {
            return Err(binary(FMT, *pos, "unexpected end of file"));
        }
        let v = ty.decode(&data[*pos..*pos + n], big);
        *pos += n;
        Ok(v)
    };
    let skip_element = |pos: &mut usize, el: &Element| -> Result<(), CloudIoError> {
        for _ in 0..el.count {
            for p in &el.props {
                match p {
                    Property::Scalar(t, _) => {
                        take(pos, *t)?;
                    }
                    Property::List(c, it, _) => {
                        let at = *pos;
                        let n = take(pos, *c)?;
                        if n < 0.0 {
                            return Err(binary(FMT, at, "negative list length"));
                        }
                        let bytes = (n as usize).saturating_mul(it.size());
                        if data.len() - *pos < bytes {
                            return Err(binary(FMT, *pos, "unexpected end of file in list"));
                        }
                        *pos += bytes;
                    }
                }
            }
        }
        Ok(())
    };
    for el in &h.elements[..vi] {
        skip_element(&mut pos, el)?;
    }
    let vel = &h.elements[vi];
    let mut extra = vec![0.0; n_extra];
    for _ in 0..vel.count {
        let at = pos;
        let mut v = Vertex {
            p: [0.0; 3],
            rgb: [0; 3],
            label: 0,
            instance: 0,
        };
        for (p, &role) in vel.props.iter().zip(roles) {
            match p {
                Property::Scalar(ty, _) => {
                    let val = take(&mut pos, *ty)?;
                    apply(&mut v, role, *ty, val, &mut extra).map_err(|m| binary(FMT, at, m))?;
                }
                Property::List(..) => {
                    let one = Element {
                        name: String::new(),
                        count: 1,
                        props: vec![p.clone()],
                    };
                    skip_element(&mut pos, &one)?;
                }
            }
        }
        b.push(v.p, v.rgb, v.label, v.instance, &extra);
    }
    Ok(())
}

/// Writes `cloud` as PLY: `x y z` float, then `red green blue` uchar, `label` uchar, `instance`
/// uint for the channels it has, then `extras` as double (each must be as long as the cloud).
pub fn write_ply(
    mut w: impl Write,
    cloud: &Cloud,
    format: PlyFormat,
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
    let fmt = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
        PlyFormat::BinaryBigEndian => "binary_big_endian",
    };
    let mut hdr = format!("ply\nformat {fmt} 1.0\ncomment phenobot planner::io\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n");
    let cols = cloud.colors();
    let labels = cloud.labels();
    let insts = cloud.instances();
    if cols.is_some() {
        hdr.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    if labels.is_some() {
        hdr.push_str("property uchar label\n");
    }
    if insts.is_some() {
        hdr.push_str("property uint instance\n");
    }
    for e in extras {
        hdr.push_str(&format!("property double {}\n", e.name));
    }
    hdr.push_str("end_header\n");
    let mut out = std::io::BufWriter::new(&mut w);
    out.write_all(hdr.as_bytes())?;
    let pts = cloud.points();
    if format == PlyFormat::Ascii {
        for i in 0..n {
            let p = pts[i];
            let mut line = format!("{} {} {}", p.x, p.y, p.z);
            if let Some(c) = cols {
                line.push_str(&format!(" {} {} {}", c[i][0], c[i][1], c[i][2]));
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
    } else {
        let big = format == PlyFormat::BinaryBigEndian;
        let mut rec = Vec::with_capacity(32 + 8 * extras.len());
        macro_rules! put {
            ($v:expr) => {
                if big {
                    rec.extend_from_slice(&$v.to_be_bytes())
                } else {
                    rec.extend_from_slice(&$v.to_le_bytes())
                }
            };
        }
        for i in 0..n {
            rec.clear();
            let p = pts[i];
            put!(p.x);
            put!(p.y);
            put!(p.z);
            if let Some(c) = cols {
                rec.extend_from_slice(&c[i]);
            }
            if let Some(l) = labels {
                rec.push(l[i]);
            }
            if let Some(k) = insts {
                put!(k[i]);
            }
            for e in extras {
                put!(e.values[i]);
            }
            out.write_all(&rec)?;
        }
    }
    out.flush()?;
    Ok(())
}
