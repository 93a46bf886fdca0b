//! Niantic SPZ, versions 2 and 3 (one gzip stream) and 4 (plain `NGSP` header + ZSTD streams).
//!
//! Legacy (v1–v3) files are one gzip stream holding a 16-byte header — magic `NGSP`
//! (0x5053474e LE), version u32, point count u32, SH degree u8, fractional bits u8, flags u8
//! (0x1 antialiased, 0x2 extensions), reserved u8 — followed by attribute-major sections:
//! positions (3 × 24-bit signed fixed point), alphas, colours, scales, rotations (v2: 3 bytes
//! x,y,z with w ≥ 0 implied; v3: 4-byte "smallest three"), SH.
//!
//! Version 4 starts uncompressed: a 32-byte header (the 16 above with byte 15 = stream count,
//! then u32 table-of-contents offset, 12 reserved bytes), optional extension records up to the
//! TOC, a TOC of (u64 compressed, u64 uncompressed) sizes, then one ZSTD frame per non-empty
//! attribute in the legacy section order. Per-attribute encodings are those of v3.
//!
//! Decoding: position = int24 / 2^fractionalBits; opacity = byte / 255 (linear);
//! f_dc = (byte / 255 − 0.5) / 0.15; log scale = byte / 16 − 10; SH = (byte − 128) / 128,
//! coefficient-major with RGB interleaved (gtex's own layout). Smallest-three rotations index
//! the dropped component in (x, y, z, w) order (unlike compressed PLY, which counts from w), and
//! each kept component is sign + 9-bit magnitude scaled by 1/√2.
//!
//! Axes: the SPZ documentation says data is stored right-up-back, but the reference tools
//! write PLY-frame data unchanged by default, and PlayCanvas reads it as PLY-frame. gtex does
//! the same: values come back exactly as stored, no axis flip.

use crate::core::convention as cv;
use crate::core::splats::{Sh, Splats};
use crate::error::EncodeError;
use crate::error::{bad, ParseError};
use crate::formats::ReadReport;
use glam::{Quat, Vec3};
use std::io::Read;

const MAGIC: u32 = 0x5053_474e;
const COLOR_SCALE: f32 = 0.15;
const FLAG_EXTENSIONS: u8 = 0x2;

/// Whether the bytes look like an SPZ file (gzip, or the raw `NGSP` magic).
pub fn looks_like_spz(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0x1f, 0x8b]) || bytes.starts_with(b"NGSP")
}

fn u32_at(b: &[u8], o: usize) -> Option<u32> {
    b.get(o..o + 4).map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

fn u64_at(b: &[u8], o: usize) -> Option<u64> {
    b.get(o..o + 8).map(|s| u64::from_le_bytes(s.try_into().unwrap_or([0; 8])))
}

struct SpzHeader {
    version: u32,
    count: usize,
    degree: u8,
    fractional_bits: u8,
    flags: u8,
}

/// Bytes per point of each section, in file order.
fn section_sizes(h: &SpzHeader) -> [usize; 6] {
    let rest = cv::sh_coeffs(h.degree) - 1;
    [9, 1, 3, 3, if h.version >= 3 { 4 } else { 3 }, 3 * rest].map(|b| b * h.count)
}

fn parse_common(b: &[u8], max_points: usize) -> Result<SpzHeader, ParseError> {
    if b.len() < 16 {
        return bad("SPZ header truncated");
    }
    if u32_at(b, 0) != Some(MAGIC) {
        return bad("SPZ: bad magic (expected 'NGSP')");
    }
    let version = u32_at(b, 4).unwrap_or(0);
    let count = u32_at(b, 8).unwrap_or(0) as usize;
    let degree = b[12];
    if degree > 3 {
        return bad(format!("SPZ: SH degree {degree} (gtex supports 0–3)"));
    }
    if count > max_points {
        return bad(format!("SPZ: header claims {count} points, more than the file can hold (truncated?)"));
    }
    Ok(SpzHeader { version, count, degree, fractional_bits: b[13], flags: b[14] })
}

/// Reads an SPZ file (any supported version).
pub fn read(bytes: &[u8], report: &mut ReadReport) -> Result<Splats, ParseError> {
    if bytes.starts_with(&[0x1f, 0x8b]) {
        return read_legacy(bytes, report);
    }
    if !bytes.starts_with(b"NGSP") {
        return bad("not an SPZ file (neither gzip nor 'NGSP' magic)");
    }
    let version = u32_at(bytes, 4).unwrap_or(0);
    if version != 4 {
        return bad(format!("SPZ: uncompressed 'NGSP' file of version {version}; only version 4 is stored uncompressed"));
    }
    if bytes.len() < 32 {
        return bad("SPZ v4 header truncated");
    }
    // Each point takes at least 20 bytes before compression; ZSTD cannot compress beyond
    // ~1/32000 of that. Bound the allocation by what the file could possibly hold.
    let h = parse_common(bytes, bytes.len().saturating_mul(1 << 15) / 20)?;
    report.version = Some(4);
    let streams = bytes[15] as usize;
    let toc = u32_at(bytes, 16).unwrap_or(0) as usize;
    if toc < 32 || toc > bytes.len() {
        return bad(format!("SPZ v4: table of contents offset {toc} is outside the file"));
    }
    let sizes = section_sizes(&h);
    let expected: Vec<usize> = sizes.iter().copied().filter(|&s| s > 0).collect();
    if streams != expected.len() {
        return bad(format!("SPZ v4: {streams} streams, expected {} for SH degree {}", expected.len(), h.degree));
    }
    let mut pos = toc + 16 * streams;
    if pos > bytes.len() {
        return bad("SPZ v4: table of contents truncated");
    }
    // Locate every frame first, then decompress them in parallel (they are independent).
    let mut frames: Vec<(usize, &[u8])> = Vec::with_capacity(streams);
    for (k, &want) in expected.iter().enumerate() {
        let comp = u64_at(bytes, toc + 16 * k).unwrap_or(u64::MAX) as usize;
        let raw = u64_at(bytes, toc + 16 * k + 8).unwrap_or(u64::MAX) as usize;
        if raw != want {
            return bad(format!("SPZ v4: stream {k} decompresses to {raw} bytes, expected {want}"));
        }
        let end = pos
            .checked_add(comp)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| ParseError(format!("SPZ v4: stream {k} runs past the end of the file (truncated?)")))?;
        frames.push((want, &bytes[pos..end]));
        pos = end;
    }
    if pos != bytes.len() {
        return bad(format!("SPZ v4: {} unexpected bytes after the last stream", bytes.len() - pos));
    }
    use rayon::prelude::*;
    let mut sections: Vec<Vec<u8>> = frames
        .par_iter()
        .enumerate()
        .map(|(k, &(want, frame))| {
            let mut out = vec![0u8; want];
            // ruzstd is pure Rust but not fuzz-hardened: a panic must become an error.
            let n = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                ruzstd::decoding::FrameDecoder::new().decode_all(frame, &mut out)
            }))
            .map_err(|_| ParseError(format!("SPZ v4: ZSTD decoder failed on stream {k}")))?
            .map_err(|e| ParseError(format!("SPZ v4: stream {k}: ZSTD: {e}")))?;
            if n != want {
                return bad(format!("SPZ v4: stream {k} decompressed to {n} bytes, expected {want}"));
            }
            Ok(out)
        })
        .collect::<Result<_, ParseError>>()?;
    while sections.len() < 6 {
        sections.push(Vec::new());
    }
    decode(&h, &sections, report)
}

fn read_legacy(bytes: &[u8], report: &mut ReadReport) -> Result<Splats, ParseError> {
    let mut gz = flate2::read::GzDecoder::new(bytes);
    let mut head = [0u8; 16];
    gz.read_exact(&mut head).map_err(|e| ParseError(format!("SPZ: gzip stream: {e}")))?;
    // gzip compresses at most ~1000:1; bound the point count by that before allocating.
    let h = parse_common(&head, bytes.len().saturating_mul(1032) / 20)?;
    if !(2..=3).contains(&h.version) {
        return bad(format!("SPZ version {} is not supported (gtex reads 2, 3 and 4)", h.version));
    }
    report.version = Some(h.version);
    let sizes = section_sizes(&h);
    let total: usize = sizes.iter().sum();
    let mut body = Vec::with_capacity(total);
    // Extensions (flag 0x2) may follow; read a bounded amount past the attributes.
    let limit = total as u64 + if h.flags & FLAG_EXTENSIONS != 0 { 1 << 20 } else { 1 };
    gz.take(limit).read_to_end(&mut body).map_err(|e| ParseError(format!("SPZ: gzip stream: {e} (truncated?)")))?;
    if body.len() < total {
        return bad(format!("SPZ: data truncated ({} of {} bytes after the header)", body.len(), total));
    }
    if body.len() > total && h.flags & FLAG_EXTENSIONS == 0 {
        return bad("SPZ: unexpected bytes after the attribute data");
    }
    // Current writers put extension records after the SH section, so the sections start
    // right after the header.
    let mut sections = Vec::with_capacity(6);
    let mut off = 0;
    for s in sizes {
        sections.push(body[off..off + s].to_vec());
        off += s;
    }
    decode(&h, &sections, report)
}

fn decode(h: &SpzHeader, sec: &[Vec<u8>], report: &mut ReadReport) -> Result<Splats, ParseError> {
    let n = h.count;
    let per = cv::sh_coeffs(h.degree);
    let mut s = Splats::with_capacity(n, h.degree);
    s.sh = Sh::zeros(h.degree, n);
    let fixed = 1.0 / (1u64 << h.fractional_bits.min(31)) as f32;
    let [pos, alpha, color, scale, rot, sh] = [&sec[0], &sec[1], &sec[2], &sec[3], &sec[4], &sec[5]];
    for i in 0..n {
        let p = &pos[9 * i..9 * i + 9];
        let c = |k: usize| {
            let raw = p[3 * k] as i32 | (p[3 * k + 1] as i32) << 8 | (p[3 * k + 2] as i32) << 16;
            ((raw << 8) >> 8) as f32 * fixed // sign-extend 24 → 32 bits
        };
        s.positions.push(Vec3::new(c(0), c(1), c(2)));
        let a = alpha[i];
        if a == 0 || a == 255 {
            report.clamped_opacity += 1;
        }
        s.opacities.push(a as f64 / 255.0);
        let sc = &scale[3 * i..3 * i + 3];
        s.scales.push(cv::exp_scales([0, 1, 2].map(|k| sc[k] as f32 / 16.0 - 10.0)));
        s.rotations.push(if h.version >= 3 {
            let r = &rot[4 * i..4 * i + 4];
            unpack_smallest_three(u32::from_le_bytes([r[0], r[1], r[2], r[3]]))
        } else {
            let r = &rot[3 * i..3 * i + 3];
            let [x, y, z] = [0, 1, 2].map(|k| r[k] as f32 / 127.5 - 1.0);
            Quat::from_xyzw(x, y, z, (1.0 - (x * x + y * y + z * z)).max(0.0).sqrt())
        });
        let col = &color[3 * i..3 * i + 3];
        let out = &mut s.sh.coeffs[i * per..(i + 1) * per];
        out[0] = [0, 1, 2].map(|k| (col[k] as f32 / 255.0 - 0.5) / COLOR_SCALE);
        let shb = &sh[3 * (per - 1) * i..3 * (per - 1) * (i + 1)];
        for k in 1..per {
            out[k] = [0, 1, 2].map(|ch| (shb[3 * (k - 1) + ch] as f32 - 128.0) / 128.0);
        }
    }
    report.finish(&mut s)?;
    Ok(s)
}

fn unpack_smallest_three(mut comp: u32) -> Quat {
    let largest = (comp >> 30) as usize;
    let mut q = [0.0f32; 4]; // x, y, z, w
    let mut sum = 0.0;
    for i in (0..4).rev() {
        if i == largest {
            continue;
        }
        let mag = (comp & 0x1ff) as f32 / 511.0 * std::f32::consts::FRAC_1_SQRT_2;
        let neg = comp & 0x200 != 0;
        comp >>= 10;
        q[i] = if neg { -mag } else { mag };
        sum += q[i] * q[i];
    }
    q[largest] = (1.0 - sum).max(0.0).sqrt();
    Quat::from_array(q)
}

fn pack_smallest_three(q: Quat) -> u32 {
    let q = q.normalize().to_array();
    let largest = (0..4).fold(0, |best, i| if q[i].abs() > q[best].abs() { i } else { best });
    let flip = q[largest] < 0.0;
    let mut comp = largest as u32;
    for (i, &v) in q.iter().enumerate() {
        if i == largest {
            continue;
        }
        let neg = (v < 0.0) != flip;
        let m = ((v.abs() / std::f32::consts::FRAC_1_SQRT_2) * 511.0 + 0.5).floor().min(511.0) as u32;
        comp = (comp << 10) | (neg as u32) << 9 | m;
    }
    comp
}

fn q8(v: f32) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

/// Fixed-point steps per unit of the positions [`encode`] writes (12 fractional bits).
pub const POSITION_SCALE: f32 = 4096.0;

/// A coordinate as [`encode`] stores it and a reader decodes it (exactly, in f32).
pub fn stored_position(v: f32) -> f32 {
    (v * POSITION_SCALE).round() / POSITION_SCALE
}

/// Significant bits kept of each higher-order SH coefficient: `first` for degree 1, `rest` for
/// degrees 2 and 3 (1..=8 each). The byte still decodes as (byte − 128) / 128; fewer bits put it
/// on a coarser grid (multiples of 2^(8 − bits)), which costs little accuracy, because
/// higher bands carry little energy, and shrinks the compressed file, because the entropy coder
/// then sees fewer distinct bytes. The default, 5 and 4, is the SPZ library's own (and what
/// PlayCanvas splat-transform writes); `ShBits::FULL` keeps all 8.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ShBits {
    pub first: u8,
    pub rest: u8,
}

impl ShBits {
    /// Every bit of the byte.
    pub const FULL: ShBits = ShBits { first: 8, rest: 8 };
    /// The SPZ library's defaults.
    pub const SPZ_DEFAULT: ShBits = ShBits { first: 5, rest: 4 };

    /// Bits for the coefficients of degree `l` (≥ 1).
    fn for_degree(self, l: usize) -> u8 {
        if l <= 1 {
            self.first
        } else {
            self.rest
        }
    }
}

impl Default for ShBits {
    fn default() -> Self {
        ShBits::SPZ_DEFAULT
    }
}

impl std::str::FromStr for ShBits {
    type Err = String;
    /// `B` (every band) or `B1,B2` (degree 1, degrees 2–3), each 1..=8.
    fn from_str(s: &str) -> Result<ShBits, String> {
        let parse = |t: &str| match t.trim().parse::<u8>() {
            Ok(b @ 1..=8) => Ok(b),
            _ => Err(format!("'{t}' is not a bit count (1 to 8)")),
        };
        match s.split_once(',') {
            Some((a, b)) => Ok(ShBits { first: parse(a)?, rest: parse(b)? }),
            None => parse(s).map(|b| ShBits { first: b, rest: b }),
        }
    }
}

impl std::fmt::Display for ShBits {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{},{}", self.first, self.rest)
    }
}

impl serde::Serialize for ShBits {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> serde::Deserialize<'de> for ShBits {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<ShBits, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

/// How [`encode`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SpzOptions {
    /// 2, 3 (one gzip stream) or 4 (ZSTD streams).
    pub version: u32,
    pub sh_bits: ShBits,
}

impl Default for SpzOptions {
    fn default() -> Self {
        SpzOptions { version: 3, sh_bits: ShBits::default() }
    }
}

/// One SH coefficient as a byte on the grid `bits` allows: the nearest multiple of
/// 2^(8 − bits) to 128 + 128·v, clamped to a byte (the SPZ library rounds twice, to the byte and
/// then to the grid; rounding once is never farther from `v`).
fn sh_byte(v: f32, bits: u8) -> u8 {
    let step = (1u32 << (8 - bits.clamp(1, 8))) as f32;
    (((v * 128.0 + 128.0) / step).round() * step).clamp(0.0, 255.0) as u8
}

/// ZSTD level of version-4 streams: 9 is within 1 % of level 12's size on baked lawns at under
/// half its time (levels ≥ 15 take 20× longer for 3 % less).
const ZSTD_LEVEL: i32 = 9;

/// Encodes `s` as SPZ (see [`SpzOptions`]) with 12 fractional bits. Lossy: positions to 1/4096
/// units, higher SH bands to `sh_bits`, everything else to 8 bits.
pub fn encode(s: &Splats, opt: &SpzOptions) -> Result<Vec<u8>, EncodeError> {
    encode_inner(s, opt).map_err(EncodeError)
}

// (the checks themselves, with plain messages)
fn encode_inner(s: &Splats, opt: &SpzOptions) -> Result<Vec<u8>, String> {
    let version = opt.version;
    if !(2..=4).contains(&version) {
        return Err(format!("SPZ version {version} cannot be written (2, 3 or 4)"));
    }
    let bits: Vec<u8> = (1..s.sh.per_splat()).map(|k| opt.sh_bits.for_degree((k as f64).sqrt() as usize)).collect();
    let n = s.len();
    let h = SpzHeader { version, count: n, degree: s.sh.degree, fractional_bits: 12, flags: 0 };
    let per = s.sh.per_splat();
    let mut sec: [Vec<u8>; 6] = section_sizes(&h).map(Vec::with_capacity);
    let limit = (1 << 23) - 1;
    for i in 0..n {
        for v in s.positions[i].to_array() {
            let f = (v * POSITION_SCALE).round();
            if !(f.abs() <= limit as f32) {
                return Err(format!("splat {i}: position {v} does not fit SPZ's 24-bit fixed point"));
            }
            sec[0].extend_from_slice(&(f as i32).to_le_bytes()[..3]);
        }
        sec[1].push(q8(s.opacities[i] as f32 * 255.0));
        let c = s.sh.of(i);
        sec[2].extend(c[0].map(|d| q8((d * COLOR_SCALE + 0.5) * 255.0)));
        sec[3].extend(s.scales[i].to_array().map(|v| q8((cv::log_scale(v).max(-11.0) + 10.0) * 16.0)));
        if version >= 3 {
            sec[4].extend_from_slice(&pack_smallest_three(s.rotations[i]).to_le_bytes());
        } else {
            let q = s.rotations[i].normalize();
            let q = if q.w < 0.0 { -q } else { q };
            sec[4].extend([q.x, q.y, q.z].map(|v| q8(v * 127.5 + 127.5)));
        }
        for k in 1..per {
            sec[5].extend(c[k].map(|v| sh_byte(v, bits[k - 1])));
        }
    }
    let mut header = Vec::with_capacity(32);
    header.extend_from_slice(&MAGIC.to_le_bytes());
    header.extend_from_slice(&version.to_le_bytes());
    header.extend_from_slice(&(n as u32).to_le_bytes());
    header.extend_from_slice(&[s.sh.degree, 12, 0]);
    if version < 4 {
        header.push(0);
        let mut raw = header;
        for part in &sec {
            raw.extend_from_slice(part);
        }
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        std::io::Write::write_all(&mut gz, &raw).map_err(|e| e.to_string())?;
        return gz.finish().map_err(|e| e.to_string());
    }
    let parts: Vec<&Vec<u8>> = sec.iter().filter(|p| !p.is_empty()).collect();
    header.push(parts.len() as u8);
    header.extend_from_slice(&32u32.to_le_bytes());
    header.extend_from_slice(&[0u8; 12]);
    let frames: Vec<Vec<u8>> = {
        use rayon::prelude::*;
        // One frame per section, each compressed alone: the same bytes whatever the thread count.
        parts.par_iter().map(|p| zstd::bulk::compress(p, ZSTD_LEVEL).map_err(|e| format!("ZSTD: {e}"))).collect::<Result<_, _>>()?
    };
    let mut out = header;
    for (p, f) in parts.iter().zip(&frames) {
        out.extend_from_slice(&(f.len() as u64).to_le_bytes());
        out.extend_from_slice(&(p.len() as u64).to_le_bytes());
    }
    for f in &frames {
        out.extend_from_slice(f);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sh_bits_parse_and_put_bytes_on_their_grid() {
        assert_eq!("5,4".parse::<ShBits>(), Ok(ShBits::SPZ_DEFAULT));
        assert_eq!("8".parse::<ShBits>(), Ok(ShBits::FULL));
        for bad in ["0", "9", "4,", "a,4", ""] {
            assert!(bad.parse::<ShBits>().is_err(), "{bad}");
        }
        assert_eq!(serde_json::from_str::<ShBits>("\"6,5\"").unwrap(), ShBits { first: 6, rest: 5 });
        assert_eq!(serde_json::to_string(&ShBits::SPZ_DEFAULT).unwrap(), "\"5,4\"");
        // 8 bits: the byte nearest 128 + 128 v; fewer: the nearest multiple of the step.
        assert_eq!(sh_byte(0.0, 4), 128);
        assert_eq!(sh_byte(0.06, 4), 128); // 135.7 → 128 on the 16-step grid
        assert_eq!(sh_byte(0.07, 4), 144);
        assert_eq!(sh_byte(0.03, 8), 132);
        assert_eq!(sh_byte(1.5, 5), 255);
        assert_eq!(sh_byte(-1.5, 5), 0);
        for bits in 1..=8u8 {
            let step = 1u32 << (8 - bits);
            for k in -100..=100 {
                let b = sh_byte(k as f32 / 100.0, bits) as u32;
                assert!(b.is_multiple_of(step) || b == 255, "{bits} bits: {b}");
            }
        }
    }

    #[test]
    fn smallest_three_round_trip() {
        for k in 0..200 {
            let q = Quat::from_euler(glam::EulerRot::XYZ, k as f32 * 0.3, k as f32 * 0.17, k as f32 * -0.41);
            let back = unpack_smallest_three(pack_smallest_three(q));
            assert!(back.dot(q).abs() > 0.9999, "{q:?} → {back:?}");
        }
        // Dropped index counts in (x, y, z, w) order: 3 is w.
        assert_eq!(unpack_smallest_three(3 << 30), Quat::IDENTITY);
    }
}
