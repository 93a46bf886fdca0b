//! A PLY reader for any element layout (ASCII, binary little- and big-endian), addressed by
//! property name, never by position, plus gtex's INRIA 3DGS PLY reader and writer.
//!
//! We parse PLY ourselves rather than through a crate because the crates on offer decode each
//! row into a map of boxed properties: ten times slower on 150k-splat captures, and they give no
//! clean way to bound memory on a lying header. The parser here checks every count against the
//! bytes that remain before it allocates, so a truncated or hostile file is an error, not an
//! out-of-memory abort or a panic. The same table reader serves meshes (face lists).

use crate::core::convention as cv;
use crate::core::mesh::{CleanReport, Mesh};
use crate::core::splats::{Column, Sh, Splats};
use crate::error::{bad, ParseError};
use crate::formats::ReadReport;
use glam::Vec3;
use glam::{DVec2, DVec3};

type PResult<T> = Result<T, ParseError>;

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Scalar {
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
    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    /// Whether every value of this type is exactly representable as f32.
    fn fits_f32(self) -> bool {
        matches!(self, Scalar::I8 | Scalar::U8 | Scalar::I16 | Scalar::U16 | Scalar::F32)
    }
}

/// One property of an element.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PropKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Property {
    pub name: String,
    pub kind: PropKind,
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Element {
    pub name: String,
    pub count: usize,
    pub props: Vec<Property>,
}

impl Element {
    pub fn prop(&self, name: &str) -> Option<&Property> {
        self.props.iter().find(|p| p.name == name)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Encoding {
    Ascii,
    BinaryLe,
    BinaryBe,
}

/// A parsed PLY header.
#[derive(Clone, Debug)]
pub struct Header {
    pub encoding: Encoding,
    pub elements: Vec<Element>,
    pub comments: Vec<String>,
    /// Byte offset of the body.
    pub body_offset: usize,
}

impl Header {
    pub fn element(&self, name: &str) -> Option<&Element> {
        self.elements.iter().find(|e| e.name == name)
    }
}

/// Largest header we accept; real headers are a few kB.
const MAX_HEADER: usize = 1 << 20;

/// Parses the header. `bytes` is the whole file.
pub fn parse_header(bytes: &[u8]) -> PResult<Header> {
    if !bytes.starts_with(b"ply\n") && !bytes.starts_with(b"ply\r\n") {
        return bad("not a PLY file (no 'ply' magic)");
    }
    let limit = bytes.len().min(MAX_HEADER);
    let marker = b"end_header";
    let end = bytes[..limit]
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or_else(|| ParseError("PLY header has no 'end_header' line (truncated?)".into()))?;
    let mut body_offset = end + marker.len();
    // The line ends with \n or \r\n.
    if bytes.get(body_offset) == Some(&b'\r') {
        body_offset += 1;
    }
    if bytes.get(body_offset) != Some(&b'\n') {
        return bad("PLY 'end_header' is not followed by a newline (truncated?)");
    }
    body_offset += 1;
    let text = std::str::from_utf8(&bytes[..end]).map_err(|_| ParseError("PLY header is not UTF-8 text".into()))?;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut comments = Vec::new();
    for (lineno, line) in text.lines().enumerate().skip(1) {
        let line = line.trim_end_matches('\r');
        let mut words = line.split_ascii_whitespace();
        let Some(keyword) = words.next() else { continue };
        let here = |msg: &str| ParseError(format!("PLY header line {}: {msg}: '{line}'", lineno + 1));
        match keyword {
            "format" => {
                encoding = Some(match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::BinaryLe,
                    Some("binary_big_endian") => Encoding::BinaryBe,
                    _ => return Err(here("unknown format")),
                });
            }
            "comment" | "obj_info" => comments.push(line[keyword.len()..].trim().to_string()),
            "element" => {
                let name = words.next().ok_or_else(|| here("element without a name"))?;
                let count = words
                    .next()
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| here("element count is not a non-negative integer"))?;
                elements.push(Element { name: name.to_string(), count, props: Vec::new() });
            }
            "property" => {
                let el = elements.last_mut().ok_or_else(|| here("property before any element"))?;
                let t = words.next().ok_or_else(|| here("property without a type"))?;
                let kind = if t == "list" {
                    let count = words.next().and_then(Scalar::parse).ok_or_else(|| here("bad list count type"))?;
                    let item = words.next().and_then(Scalar::parse).ok_or_else(|| here("bad list item type"))?;
                    if matches!(count, Scalar::F32 | Scalar::F64) {
                        return Err(here("list count type must be an integer"));
                    }
                    PropKind::List { count, item }
                } else {
                    PropKind::Scalar(Scalar::parse(t).ok_or_else(|| here("unknown property type"))?)
                };
                let name = words.next().ok_or_else(|| here("property without a name"))?;
                if el.props.iter().any(|p| p.name == name) {
                    return Err(here("duplicate property name"));
                }
                el.props.push(Property { name: name.to_string(), kind });
            }
            _ => return Err(here("unknown header keyword")),
        }
    }
    let encoding = encoding.ok_or_else(|| ParseError("PLY header has no 'format' line".into()))?;
    Ok(Header { encoding, elements, comments, body_offset })
}

/// The values of one scalar property, widened only as far as needed to stay exact.
#[derive(Clone, Debug, PartialEq)]
pub enum ColumnData {
    F32(Vec<f32>),
    F64(Vec<f64>),
}

impl ColumnData {
    pub fn get(&self, i: usize) -> f64 {
        match self {
            ColumnData::F32(v) => v[i] as f64,
            ColumnData::F64(v) => v[i],
        }
    }
    /// The values as f32 (exact for float32 properties).
    pub fn to_f32(&self) -> Vec<f32> {
        match self {
            ColumnData::F32(v) => v.clone(),
            ColumnData::F64(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }
}

/// A list property: row `r` holds `values[offsets[r]..offsets[r + 1]]`.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct ListData {
    pub offsets: Vec<usize>,
    pub values: Vec<f64>,
}

impl ListData {
    pub fn row(&self, r: usize) -> &[f64] {
        &self.values[self.offsets[r]..self.offsets[r + 1]]
    }
}

/// One element's data, by property name.
#[derive(Clone, Debug, Default)]
pub struct Table {
    pub count: usize,
    pub scalars: Vec<(String, ColumnData)>,
    pub lists: Vec<(String, ListData)>,
}

impl Table {
    pub fn scalar(&self, name: &str) -> Option<&ColumnData> {
        self.scalars.iter().find(|(n, _)| n == name).map(|(_, c)| c)
    }
    pub fn list(&self, name: &str) -> Option<&ListData> {
        self.lists.iter().find(|(n, _)| n == name).map(|(_, c)| c)
    }
}

/// Reads every element of the body in header order. `wanted(element)` selects which elements
/// to keep; the others are skipped (cheaply when their rows have a fixed size).
pub fn read_tables(bytes: &[u8], header: &Header, wanted: &dyn Fn(&str) -> bool) -> PResult<Vec<(String, Table)>> {
    let mut out = Vec::new();
    match header.encoding {
        Encoding::Ascii => {
            let body = &bytes[header.body_offset..];
            let mut tokens = AsciiTokens { text: body, pos: 0 };
            for el in &header.elements {
                let t = read_ascii_element(el, &mut tokens)?;
                if wanted(&el.name) {
                    out.push((el.name.clone(), t));
                }
            }
        }
        Encoding::BinaryLe | Encoding::BinaryBe => {
            let le = header.encoding == Encoding::BinaryLe;
            let mut pos = header.body_offset;
            for el in &header.elements {
                let keep = wanted(&el.name);
                let (t, next) = read_binary_element(bytes, pos, el, le, keep)?;
                if keep {
                    out.push((el.name.clone(), t));
                }
                pos = next;
            }
        }
    }
    Ok(out)
}

fn new_column(s: Scalar, n: usize) -> ColumnData {
    if s.fits_f32() {
        ColumnData::F32(Vec::with_capacity(n))
    } else {
        ColumnData::F64(Vec::with_capacity(n))
    }
}

fn push(col: &mut ColumnData, v: f64) {
    match col {
        ColumnData::F32(c) => c.push(v as f32),
        ColumnData::F64(c) => c.push(v),
    }
}

#[inline]
fn decode(b: &[u8], s: Scalar, le: bool) -> f64 {
    macro_rules! get {
        ($t:ty, $n:expr) => {{
            let a: [u8; $n] = b[..$n].try_into().unwrap_or([0; $n]); // ok: caller checked length
            (if le { <$t>::from_le_bytes(a) } else { <$t>::from_be_bytes(a) }) as f64
        }};
    }
    match s {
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

#[inline]
fn decode_f32(b: &[u8], le: bool) -> f32 {
    let a = [b[0], b[1], b[2], b[3]];
    if le {
        f32::from_le_bytes(a)
    } else {
        f32::from_be_bytes(a)
    }
}

fn read_binary_element(bytes: &[u8], start: usize, el: &Element, le: bool, keep: bool) -> PResult<(Table, usize)> {
    let fixed: Option<usize> = el
        .props
        .iter()
        .map(|p| match p.kind {
            PropKind::Scalar(s) => Some(s.size()),
            PropKind::List { .. } => None,
        })
        .sum();
    let remaining = bytes.len() - start.min(bytes.len());
    let truncated = || ParseError(format!("PLY body truncated in element '{}' ({} rows declared)", el.name, el.count));
    if let Some(row) = fixed {
        let need = row.checked_mul(el.count).ok_or_else(truncated)?;
        if need > remaining {
            return Err(truncated());
        }
        if !keep {
            return Ok((Table::default(), start + need));
        }
        let body = &bytes[start..start + need];
        let mut columns: Vec<(usize, Scalar, &str)> = Vec::with_capacity(el.props.len());
        let mut offset = 0;
        for p in &el.props {
            if let PropKind::Scalar(s) = p.kind {
                columns.push((offset, s, &p.name));
                offset += s.size();
            }
        }
        // Column-wise strided decode, one column per task: each is a tight loop, and columns
        // are independent. The order of the output does not depend on the thread count.
        use rayon::prelude::*;
        let scalars = columns
            .par_iter()
            .map(|&(offset, s, name)| {
                let col = if s == Scalar::F32 {
                    ColumnData::F32((0..el.count).map(|r| decode_f32(&body[r * row + offset..], le)).collect())
                } else {
                    let mut c = new_column(s, el.count);
                    for r in 0..el.count {
                        push(&mut c, decode(&body[r * row + offset..], s, le));
                    }
                    c
                };
                (name.to_string(), col)
            })
            .collect();
        return Ok((Table { count: el.count, scalars, lists: Vec::new() }, start + need));
    }
    // Rows of varying size (lists): sequential decode, growing buffers only as bytes allow.
    let mut table = Table { count: el.count, ..Default::default() };
    let mut scalars: Vec<ColumnData> = Vec::new();
    let mut lists: Vec<ListData> = Vec::new();
    let cap = el.count.min(remaining);
    for p in &el.props {
        match p.kind {
            PropKind::Scalar(s) => scalars.push(new_column(s, cap)),
            PropKind::List { .. } => {
                let mut l = ListData::default();
                l.offsets.reserve(cap + 1);
                l.offsets.push(0);
                lists.push(l)
            }
        }
    }
    let mut pos = start;
    for _ in 0..el.count {
        let (mut si, mut li) = (0, 0);
        for p in &el.props {
            match p.kind {
                PropKind::Scalar(s) => {
                    let b = bytes.get(pos..pos + s.size()).ok_or_else(truncated)?;
                    push(&mut scalars[si], decode(b, s, le));
                    si += 1;
                    pos += s.size();
                }
                PropKind::List { count, item } => {
                    let b = bytes.get(pos..pos + count.size()).ok_or_else(truncated)?;
                    let n = decode(b, count, le);
                    if !(0.0..=1e9).contains(&n) {
                        return bad(format!("PLY element '{}': list '{}' has an invalid length {n}", el.name, p.name));
                    }
                    let n = n as usize;
                    pos += count.size();
                    let len = n * item.size();
                    let b = bytes.get(pos..pos + len).ok_or_else(truncated)?;
                    let l = &mut lists[li];
                    for k in 0..n {
                        l.values.push(decode(&b[k * item.size()..], item, le));
                    }
                    l.offsets.push(l.values.len());
                    li += 1;
                    pos += len;
                }
            }
        }
    }
    if keep {
        let mut si = scalars.into_iter();
        let mut li = lists.into_iter();
        for p in &el.props {
            match p.kind {
                PropKind::Scalar(_) => table.scalars.push((p.name.clone(), si.next().unwrap_or(ColumnData::F32(vec![])))),
                PropKind::List { .. } => table.lists.push((p.name.clone(), li.next().unwrap_or_default())),
            }
        }
    }
    Ok((table, pos))
}

struct AsciiTokens<'a> {
    text: &'a [u8],
    pos: usize,
}

impl AsciiTokens<'_> {
    fn next_number(&mut self, what: &str) -> PResult<f64> {
        let t = self.text;
        while self.pos < t.len() && t[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        let start = self.pos;
        while self.pos < t.len() && !t[self.pos].is_ascii_whitespace() {
            self.pos += 1;
        }
        if start == self.pos {
            return bad(format!("ASCII PLY body ends early in {what} (truncated?)"));
        }
        let s = std::str::from_utf8(&t[start..self.pos]).map_err(|_| ParseError(format!("ASCII PLY: non-text bytes in {what}")))?;
        let v: f64 = s.parse().map_err(|_| ParseError(format!("ASCII PLY: '{s}' is not a number in {what}")))?;
        Ok(v)
    }
}

fn read_ascii_element(el: &Element, tok: &mut AsciiTokens) -> PResult<Table> {
    // Each value needs at least two bytes ("0 "): bound the allocation by what is left.
    let cap = el.count.min((tok.text.len() - tok.pos) / 2 + 1);
    let mut table = Table { count: el.count, ..Default::default() };
    let mut scalars: Vec<ColumnData> = Vec::new();
    let mut lists: Vec<ListData> = Vec::new();
    for p in &el.props {
        match p.kind {
            PropKind::Scalar(s) => scalars.push(new_column(s, cap)),
            PropKind::List { .. } => lists.push(ListData { offsets: vec![0], values: Vec::new() }),
        }
    }
    let what = format!("element '{}'", el.name);
    for _ in 0..el.count {
        let (mut si, mut li) = (0, 0);
        for p in &el.props {
            match p.kind {
                PropKind::Scalar(_) => {
                    let v = tok.next_number(&what)?;
                    push(&mut scalars[si], v);
                    si += 1;
                }
                PropKind::List { .. } => {
                    let n = tok.next_number(&what)?;
                    if !(0.0..=1e9).contains(&n) || n.fract() != 0.0 {
                        return bad(format!("ASCII PLY: list '{}' has an invalid length {n}", p.name));
                    }
                    let l = &mut lists[li];
                    for _ in 0..n as usize {
                        l.values.push(tok.next_number(&what)?);
                    }
                    l.offsets.push(l.values.len());
                    li += 1;
                }
            }
        }
    }
    let mut si = scalars.into_iter();
    let mut li = lists.into_iter();
    for p in &el.props {
        match p.kind {
            PropKind::Scalar(_) => table.scalars.push((p.name.clone(), si.next().unwrap_or(ColumnData::F32(vec![])))),
            PropKind::List { .. } => table.lists.push((p.name.clone(), li.next().unwrap_or_default())),
        }
    }
    Ok(table)
}

/// One element's scalar properties as a row-major f32 matrix (`rows × names.len()`), the
/// fast path for splat files: a binary body is decoded in one sequential pass.
pub struct Matrix {
    pub rows: usize,
    pub names: Vec<String>,
    pub data: Vec<f32>,
}

impl Matrix {
    pub fn col(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
}

/// Reads element `name` as a [`Matrix`] (list properties are skipped).
pub fn read_matrix(bytes: &[u8], header: &Header, name: &str) -> PResult<Matrix> {
    let el = header.element(name).ok_or_else(|| ParseError(format!("PLY has no '{name}' element")))?;
    let scalar_names: Vec<String> = el.props.iter().filter(|p| matches!(p.kind, PropKind::Scalar(_))).map(|p| p.name.clone()).collect();
    let fixed = el.props.iter().all(|p| matches!(p.kind, PropKind::Scalar(_)));
    if header.encoding == Encoding::Ascii || !fixed {
        let tables = read_tables(bytes, header, &|n| n == name)?;
        let t = tables.into_iter().find(|(n, _)| n == name).map(|(_, t)| t).unwrap_or_default();
        let cols = scalar_names.len();
        let mut data = vec![0.0f32; el.count * cols];
        for (c, (_, col)) in t.scalars.iter().enumerate() {
            for r in 0..el.count {
                data[r * cols + c] = col.get(r) as f32;
            }
        }
        return Ok(Matrix { rows: el.count, names: scalar_names, data });
    }
    // Skip the elements before this one (fixed-size rows are skipped by arithmetic).
    let mut pos = header.body_offset;
    let le = header.encoding == Encoding::BinaryLe;
    for e in &header.elements {
        if e.name == name {
            break;
        }
        pos = read_binary_element(bytes, pos, e, le, false)?.1;
    }
    let types: Vec<Scalar> = el.props.iter().filter_map(|p| if let PropKind::Scalar(s) = p.kind { Some(s) } else { None }).collect();
    let row: usize = types.iter().map(|s| s.size()).sum();
    let need = row.checked_mul(el.count).filter(|&n| n <= bytes.len().saturating_sub(pos));
    let need = need.ok_or_else(|| ParseError(format!("PLY body truncated in element '{name}' ({} rows declared)", el.count)))?;
    let body = &bytes[pos..pos + need];
    let data: Vec<f32> = if le && types.iter().all(|&t| t == Scalar::F32) {
        body.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
    } else {
        let mut out = Vec::with_capacity(el.count * types.len());
        for r in body.chunks_exact(row.max(1)).take(el.count) {
            let mut o = 0;
            for &t in &types {
                out.push(decode(&r[o..], t, le) as f32);
                o += t.size();
            }
        }
        out
    };
    Ok(Matrix { rows: el.count, names: scalar_names, data })
}

/// Reads the `vertex` element of a 3DGS PLY (INRIA layout, any property order).
pub fn read_inria(bytes: &[u8], header: &Header, report: &mut ReadReport) -> PResult<Splats> {
    let el = header.element("vertex").ok_or_else(|| ParseError("PLY has no 'vertex' element".into()))?;
    let m = read_matrix(bytes, header, "vertex")?;
    let n = m.rows;
    let cols = m.names.len();
    let col = |name: &str| -> PResult<usize> {
        m.col(name).ok_or_else(|| ParseError(format!("not a 3DGS PLY: vertex property '{name}' is missing")))
    };
    let pos = [col("x")?, col("y")?, col("z")?];
    let scale = [col("scale_0")?, col("scale_1")?, col("scale_2")?];
    let rot = [col("rot_0")?, col("rot_1")?, col("rot_2")?, col("rot_3")?];
    let opacity = col("opacity")?;
    let dc = [col("f_dc_0")?, col("f_dc_1")?, col("f_dc_2")?];
    let n_rest = (0..).take_while(|k| m.col(&format!("f_rest_{k}")).is_some()).count();
    let rest_names = m.names.iter().filter(|nm| nm.starts_with("f_rest_")).count();
    if rest_names != n_rest {
        return bad(format!("f_rest properties are not numbered 0..{} without gaps", rest_names));
    }
    if n_rest % 3 != 0 {
        return bad(format!("{n_rest} f_rest properties: not a multiple of 3 (R, G, B)"));
    }
    let degree = cv::sh_degree_for_coeffs(n_rest / 3 + 1)
        .ok_or_else(|| ParseError(format!("{n_rest} f_rest properties do not make a complete SH degree 1..3")))?;
    let rest: Vec<usize> = (0..n_rest).map(|k| col(&format!("f_rest_{k}"))).collect::<PResult<_>>()?;
    let normals = match (m.col("nx"), m.col("ny"), m.col("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    // Float extras travel along; integer extras (e.g. uchar red/green/blue previews) are
    // dropped, as INRIA readers do.
    let extras: Vec<(usize, &String)> = m
        .names
        .iter()
        .enumerate()
        .filter(|(_, nm)| !is_inria_property(nm) && el.prop(nm).is_some_and(|p| p.kind == PropKind::Scalar(Scalar::F32)))
        .collect();

    let mut s = Splats::with_capacity(n, degree);
    let per = cv::sh_coeffs(degree);
    s.sh = Sh::zeros(degree, n);
    let mut rest_row = vec![0.0f32; n_rest];
    let mut nrm = Vec::with_capacity(if normals.is_some() { n } else { 0 });
    let mut extra: Vec<Vec<f32>> = extras.iter().map(|_| Vec::with_capacity(n)).collect();
    for i in 0..n {
        let r = &m.data[i * cols..(i + 1) * cols];
        s.positions.push(Vec3::new(r[pos[0]], r[pos[1]], r[pos[2]]));
        s.scales.push(cv::exp_scales(scale.map(|c| r[c])));
        s.rotations.push(cv::quat_from_wxyz(r[rot[0]], r[rot[1]], r[rot[2]], r[rot[3]]));
        s.opacities.push(report.opacity_from_logit(r[opacity]));
        for (k, &c) in rest.iter().enumerate() {
            rest_row[k] = r[c];
        }
        cv::sh_from_ply(dc.map(|c| r[c]), &rest_row, &mut s.sh.coeffs[i * per..(i + 1) * per]);
        if let Some(nc) = normals {
            nrm.push(Vec3::new(r[nc[0]], r[nc[1]], r[nc[2]]));
        }
        for (k, &(c, _)) in extras.iter().enumerate() {
            extra[k].push(r[c]);
        }
    }
    if normals.is_some() {
        s.normals = Some(nrm);
    }
    s.extra = extras.iter().zip(extra).map(|((_, name), values)| Column { name: (*name).clone(), values }).collect();
    report.finish(&mut s)?;
    Ok(s)
}

fn is_inria_property(name: &str) -> bool {
    matches!(
        name,
        "x" | "y" | "z" | "nx" | "ny" | "nz" | "opacity" | "scale_0" | "scale_1" | "scale_2" | "rot_0" | "rot_1" | "rot_2" | "rot_3"
    ) || name.starts_with("f_dc_")
        || name.starts_with("f_rest_")
}

/// Writes `splats` as a binary little-endian INRIA 3DGS PLY: `x y z nx ny nz f_dc_0..2
/// f_rest_* opacity scale_0..2 rot_0..3`, then the extra float columns.
pub fn write_inria(splats: &Splats, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let n = splats.len();
    let per = splats.sh.per_splat();
    let n_rest = 3 * (per - 1);
    let mut h = String::new();
    h.push_str("ply\nformat binary_little_endian 1.0\ncomment written by gtex\n");
    h.push_str(&format!("element vertex {n}\n"));
    let mut names: Vec<String> = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].iter().map(|s| s.to_string()).collect();
    names.extend((0..n_rest).map(|k| format!("f_rest_{k}")));
    names.extend(["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"].iter().map(|s| s.to_string()));
    names.extend(splats.extra.iter().map(|c| c.name.clone()));
    for nm in &names {
        h.push_str(&format!("property float {nm}\n"));
    }
    h.push_str("end_header\n");
    w.write_all(h.as_bytes())?;
    let mut row: Vec<f32> = Vec::with_capacity(names.len());
    let mut rest = vec![0.0f32; n_rest];
    let mut buf: Vec<u8> = Vec::with_capacity(names.len() * 4 * 4096);
    for i in 0..n {
        row.clear();
        row.extend(splats.positions[i].to_array());
        row.extend(splats.normals.as_ref().map_or([0.0; 3], |v| v[i].to_array()));
        let dc = cv::sh_to_ply(splats.sh.of(i), &mut rest);
        row.extend(dc);
        row.extend(&rest);
        row.push(cv::opacity_logit(splats.opacities[i]));
        row.extend(splats.scales[i].to_array().map(cv::log_scale));
        row.extend(cv::quat_to_wxyz(splats.rotations[i]));
        row.extend(splats.extra.iter().map(|c| c.values[i]));
        for v in &row {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if buf.len() >= names.len() * 4 * 4096 {
            w.write_all(&buf)?;
            buf.clear();
        }
    }
    w.write_all(&buf)?;
    Ok(())
}

/// Reads a PLY triangle mesh (vertex x, y, z and optional u, v / s, t; faces as index lists).
pub fn read_mesh(bytes: &[u8], h: &Header, report: &mut CleanReport) -> Result<Mesh, ParseError> {
    let tables = read_tables(bytes, h, &|n| n == "vertex" || n == "face")?;
    let get = |n: &str| tables.iter().find(|(name, _)| name == n).map(|(_, t)| t);
    let v = get("vertex").ok_or_else(|| ParseError("PLY mesh has no 'vertex' element".into()))?;
    let f = get("face").ok_or_else(|| ParseError("PLY mesh has no 'face' element (a splat file?)".into()))?;
    let col = |n: &str| v.scalar(n).ok_or_else(|| ParseError(format!("PLY vertex property '{n}' is missing")));
    let (x, y, z) = (col("x")?, col("y")?, col("z")?);
    let mut mesh = Mesh { positions: (0..v.count).map(|i| DVec3::new(x.get(i), y.get(i), z.get(i))).collect(), ..Default::default() };
    let uv = [("u", "v"), ("s", "t"), ("texture_u", "texture_v")].into_iter().find_map(|(a, b)| Some((v.scalar(a)?, v.scalar(b)?)));
    if let Some((u, w)) = uv {
        mesh.uvs = (0..v.count).map(|i| DVec2::new(u.get(i), w.get(i))).collect();
        mesh.uv_triangles = Some(Vec::new());
    }
    let list = f
        .list("vertex_indices")
        .or_else(|| f.list("vertex_index"))
        .ok_or_else(|| ParseError("PLY face has no 'vertex_indices' list".into()))?;
    for r in 0..f.count {
        let corners: Vec<u32> = list.row(r).iter().map(|&i| i as u32).collect();
        if corners.iter().any(|&i| i as usize >= mesh.positions.len()) || list.row(r).iter().any(|&i| i < 0.0) {
            return Err(ParseError(format!("PLY face {r} refers to a vertex that does not exist")));
        }
        let uvc = mesh.uv_triangles.is_some().then(|| corners.clone());
        mesh.push_polygon(&corners, uvc.as_deref(), report);
    }
    Ok(mesh)
}
