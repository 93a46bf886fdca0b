//! Fuzzing entry points: every parser gtex exposes to files, callable on bytes, plus
//! structure-aware mutators that edit a real file where its format has structure (a GLB's JSON
//! fields, a PLY header's counts and types, a `.gtex.exr`'s attributes, an OBJ's tokens).
//!
//! The libFuzzer targets in `fuzz/` are one line each over [`run_target`] and [`mutate`]; the
//! regression test replays `fuzz/regressions/` through the same function, so a crash found by a
//! fuzzer is a test from then on. Nothing here may panic on any input: that is what is being
//! tested.

use crate::core::mesh::CleanReport;
use crate::formats::{self, compressed_ply, gltf, gtex_exr, obj, ply, spz, ReadReport};

/// The fuzz targets, one per parser.
pub const TARGETS: [&str; 8] = ["ply", "compressed_ply", "spz", "glb_splats", "glb_mesh", "obj", "mesh_ply", "gtex_exr"];

/// Real files each target's structure-aware mode edits: paths under ../shared/data, or (prefixed
/// `gtex:`) files gtex makes from them (`gtex:lawn_tiny.glb` = `gtex convert lawn_patch_tiny_5cm.ply`,
/// `gtex:tiny.gtex.exr` = `gtex texturize lawn_patch_tiny_5cm.ply --no-eval`, `gtex:tiny_vN.spz` =
/// `gtex convert lawn_patch_tiny_5cm.ply tiny_vN.spz --spz-version N`).
pub fn seed_files(target: &str) -> &'static [&'static str] {
    match target {
        "ply" => &["splats/lawn_patch_tiny_5cm.ply", "splats/lod5_tile_0.ply"],
        "compressed_ply" => &["splats/guitar.compressed.ply"],
        "spz" => &["gtex:tiny_v4.spz", "gtex:tiny_v2.spz", "splats/biker.spz"],
        "glb_splats" => &["gtex:lawn_tiny.glb"],
        "glb_mesh" => &["meshes/Duck.glb", "meshes/BoxTextured.glb"],
        "obj" => &["meshes/polygonfaces.obj", "meshes/wallhole.obj", "meshes/joined_tetrahedra.obj"],
        "mesh_ply" => &["meshes/bunny_2k.ply"],
        "gtex_exr" => &["gtex:tiny.gtex.exr"],
        _ => &[],
    }
}

/// The bytes a fuzz input stands for: its first byte chooses between the raw rest (odd) and a
/// structure-aware edit ([`mutate`]) of seed number `byte / 2` (even). Both the libFuzzer targets and
/// the regression replay go through this, so a stored finding reproduces exactly.
pub fn materialize(target: &str, data: &[u8], seeds: &[Vec<u8>]) -> Vec<u8> {
    let Some((&mode, rest)) = data.split_first() else { return Vec::new() };
    if mode & 1 == 1 || seeds.is_empty() {
        rest.to_vec()
    } else {
        mutate(target, &seeds[(mode as usize >> 1) % seeds.len()], rest)
    }
}

/// File extension and gtex command that read a target's input from a file (for replaying
/// findings through the binary).
pub fn command_for(target: &str) -> (&'static str, &'static str) {
    match target {
        "ply" => (".ply", "info"),
        "compressed_ply" => (".compressed.ply", "info"),
        "spz" => (".spz", "info"),
        "glb_splats" => (".glb", "info"),
        "glb_mesh" => (".glb", "unwrap"),
        "obj" => (".obj", "unwrap"),
        "mesh_ply" => (".ply", "unwrap"),
        _ => (".gtex.exr", "info"),
    }
}

/// Parses `bytes` as `target` would read them from a file, with the checks the readers run after
/// parsing (splat invariants, mesh finiteness and cleaning). Errors are the expected outcome for
/// most inputs; only a panic, a hang or an unbounded allocation is a finding.
pub fn run_target(target: &str, bytes: &[u8]) -> bool {
    let mut report = ReadReport::default();
    let splats = |r: Result<crate::core::splats::Splats, crate::error::ParseError>, report: &mut ReadReport| -> bool {
        match r {
            Ok(mut s) => report.finish(&mut s).is_ok() && s.check().is_ok(),
            Err(_) => false,
        }
    };
    let mesh = |m: Result<crate::core::mesh::Mesh, crate::error::ParseError>| -> bool {
        match m {
            Ok(mut m) => {
                if m.check_finite().is_err() {
                    return false;
                }
                let mut r = CleanReport::default();
                m.clean(&mut r);
                let _ = crate::mesh::uvs_usable(&m);
                true
            }
            Err(_) => false,
        }
    };
    match target {
        "ply" => match ply::parse_header(bytes) {
            Ok(h) => splats(ply::read_inria(bytes, &h, &mut report), &mut report),
            Err(_) => false,
        },
        "compressed_ply" => match ply::parse_header(bytes) {
            Ok(h) => splats(compressed_ply::read(bytes, &h, &mut report), &mut report),
            Err(_) => false,
        },
        "spz" => splats(spz::read(bytes, &mut report), &mut report),
        "glb_splats" => match gltf::Document::from_glb(bytes) {
            Ok(doc) => splats(gltf::splats::read(&doc), &mut report) | gltf::extension::read(&doc).is_ok(),
            Err(_) => false,
        },
        "glb_mesh" => match gltf::Document::from_glb(bytes) {
            Ok(doc) => mesh(gltf::mesh::read(&doc)),
            Err(_) => false,
        },
        "obj" => mesh(obj::read(bytes, &mut CleanReport::default())),
        "mesh_ply" => match ply::parse_header(bytes) {
            Ok(h) => mesh(ply::read_mesh(bytes, &h, &mut CleanReport::default())),
            Err(_) => false,
        },
        "gtex_exr" => gtex_exr::read(bytes).map(|t| t.validate().is_ok()).unwrap_or(false),
        // Anything else: content detection, as `formats::read` does it.
        _ => formats::detect(std::path::Path::new("fuzz"), bytes).is_ok(),
    }
}

/// Values a structure-aware mutation writes into a numeric field: the edges where size
/// arithmetic overflows, signs flip or floats stop being finite.
const INTERESTING: [f64; 20] = [
    0.0,
    1.0,
    -1.0,
    2.0,
    3.0,
    255.0,
    256.0,
    65535.0,
    65536.0,
    2147483647.0,
    2147483648.0,
    4294967295.0,
    4294967296.0,
    9.223372036854776e18,
    1.8446744073709552e19,
    1e20,
    1e39,
    -1e39,
    5126.0,
    5120.0,
];

/// A little-endian cursor over the fuzzer's bytes (exhausted → zeros).
struct Draw<'a>(&'a [u8]);

impl Draw<'_> {
    fn u32(&mut self) -> u32 {
        let mut b = [0u8; 4];
        for x in b.iter_mut() {
            if let Some((&first, rest)) = self.0.split_first() {
                *x = first;
                self.0 = rest;
            }
        }
        u32::from_le_bytes(b)
    }
    fn value(&mut self) -> f64 {
        let k = self.u32();
        if k & 1 == 0 {
            INTERESTING[(k as usize >> 1) % INTERESTING.len()]
        } else {
            (k >> 1) as i32 as f64
        }
    }
}

/// Applies up to 8 edits chosen by `data` to `seed`, a real file of the target's format, keeping
/// its structure: a GLB's JSON numbers (counts, offsets, strides, indices, component types), the
/// numbers of a PLY header (element counts) and its property types, the int and float attributes
/// of an EXR header, or an OBJ's numeric tokens. Falls back to `seed` for anything else.
pub fn mutate(target: &str, seed: &[u8], data: &[u8]) -> Vec<u8> {
    let mut d = Draw(data);
    let edits = 1 + (d.u32() % 8) as usize;
    match target {
        "glb_splats" | "glb_mesh" => mutate_glb(seed, &mut d, edits).unwrap_or_else(|| seed.to_vec()),
        "ply" | "compressed_ply" | "mesh_ply" => mutate_ply_header(seed, &mut d, edits),
        "gtex_exr" => mutate_exr_attributes(seed, &mut d, edits),
        "obj" => mutate_tokens(seed, &mut d, edits),
        "spz" => mutate_header_words(seed, &mut d, edits),
        _ => seed.to_vec(),
    }
}

fn mutate_glb(seed: &[u8], d: &mut Draw, edits: usize) -> Option<Vec<u8>> {
    fn count(v: &serde_json::Value) -> usize {
        match v {
            serde_json::Value::Object(m) => m.values().map(count).sum(),
            serde_json::Value::Array(a) => a.iter().map(count).sum(),
            serde_json::Value::Number(_) => 1,
            _ => 0,
        }
    }
    /// The `k`-th number leaf, depth first.
    fn nth<'a>(v: &'a mut serde_json::Value, k: &mut usize) -> Option<&'a mut serde_json::Value> {
        match v {
            serde_json::Value::Number(_) => {
                if *k == 0 {
                    return Some(v);
                }
                *k -= 1;
                None
            }
            serde_json::Value::Object(m) => m.values_mut().find_map(|x| nth(x, k)),
            serde_json::Value::Array(a) => a.iter_mut().find_map(|x| nth(x, k)),
            _ => None,
        }
    }
    let mut picks = Vec::with_capacity(edits);
    for _ in 0..edits {
        picks.push((d.u32() as usize, d.value()));
    }
    gltf::container::rewrite_json(seed, |doc| {
        for (pick, v) in picks {
            let n = count(doc);
            if n == 0 {
                return;
            }
            let num = if v.fract() == 0.0 && v.abs() < 1.8e19 {
                if v >= 0.0 {
                    serde_json::Number::from(v as u64)
                } else {
                    serde_json::Number::from(v as i64)
                }
            } else {
                match serde_json::Number::from_f64(v) {
                    Some(x) => x,
                    None => continue,
                }
            };
            if let Some(leaf) = nth(doc, &mut (pick % n)) {
                *leaf = serde_json::Value::Number(num);
            }
        }
    })
    .ok()
}

fn mutate_ply_header(seed: &[u8], d: &mut Draw, edits: usize) -> Vec<u8> {
    let Some(end) = seed.windows(11).position(|w| w == b"end_header\n").map(|p| p + 11) else { return seed.to_vec() };
    let head = String::from_utf8_lossy(&seed[..end]).into_owned();
    let mut lines: Vec<String> = head.lines().map(String::from).collect();
    const TYPES: [&str; 9] = ["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "list uchar int"];
    for _ in 0..edits {
        let k = d.u32() as usize % lines.len().max(1);
        let t: Vec<String> = lines[k].split_whitespace().map(String::from).collect();
        let new = match t.first().map(String::as_str) {
            Some("element") if t.len() == 3 => format!("element {} {}", t[1], d.value() as i64),
            Some("property") if t.len() >= 3 => format!("property {} {}", TYPES[d.u32() as usize % TYPES.len()], t[t.len() - 1]),
            Some("format") => {
                ["format ascii 1.0", "format binary_little_endian 1.0", "format binary_big_endian 1.0"][d.u32() as usize % 3].to_string()
            }
            _ => continue,
        };
        lines[k] = new;
    }
    let mut out = lines.join("\n").into_bytes();
    out.push(b'\n');
    out.extend_from_slice(&seed[end..]);
    out
}

fn mutate_exr_attributes(seed: &[u8], d: &mut Draw, edits: usize) -> Vec<u8> {
    // Every `name\0int\0` or `name\0float\0` or `name\0box2i\0` attribute value in the headers.
    let mut spots = Vec::new();
    for ty in [&b"\0int\0"[..], b"\0float\0", b"\0box2i\0"] {
        let mut at = 0;
        while let Some(p) = seed[at..].windows(ty.len()).position(|w| w == ty) {
            let v = at + p + ty.len() + 4; // past the type name and the size field
            if v + 4 <= seed.len() {
                spots.push((v, ty == b"\0float\0"));
            }
            at += p + ty.len();
        }
    }
    let mut out = seed.to_vec();
    if spots.is_empty() {
        return out;
    }
    for _ in 0..edits {
        let (v, float) = spots[d.u32() as usize % spots.len()];
        let x = d.value();
        let bytes = if float { (x as f32).to_le_bytes() } else { (x as i64 as i32).to_le_bytes() };
        out[v..v + 4].copy_from_slice(&bytes);
    }
    out
}

/// SPZ v4 keeps its header and table of contents uncompressed at the front (magic, version, point
/// count, SH degree, fractional bits, flags, stream count, TOC offset, stream sizes): overwrite bytes
/// and 32-bit words there. (A v2/v3 file is gzip throughout; edits there exercise the inflater.)
fn mutate_header_words(seed: &[u8], d: &mut Draw, edits: usize) -> Vec<u8> {
    let mut out = seed.to_vec();
    let span = out.len().min(128);
    if span < 4 {
        return out;
    }
    for _ in 0..edits {
        let at = d.u32() as usize % (span - 3);
        let v = d.value();
        if d.u32() & 1 == 0 {
            out[at] = v as i64 as u8;
        } else {
            out[at..at + 4].copy_from_slice(&(v as i64 as u32).to_le_bytes());
        }
    }
    out
}

fn mutate_tokens(seed: &[u8], d: &mut Draw, edits: usize) -> Vec<u8> {
    let text = String::from_utf8_lossy(seed);
    let mut tokens: Vec<String> = text.split(' ').map(String::from).collect();
    let numeric: Vec<usize> = (0..tokens.len()).filter(|&i| tokens[i].trim().parse::<f64>().is_ok()).collect();
    if numeric.is_empty() {
        return seed.to_vec();
    }
    for _ in 0..edits {
        let i = numeric[d.u32() as usize % numeric.len()];
        let v = d.value();
        let keep_nl = if tokens[i].ends_with('\n') { "\n" } else { "" };
        tokens[i] = format!("{v}{keep_nl}");
    }
    tokens.join(" ").into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_target_takes_garbage_without_panicking() {
        for t in TARGETS {
            for input in [&b""[..], b"ply\n", b"glTF\x02\0\0\0", b"\x76\x2f\x31\x01", b"v 1 2 3\nf 1 2 3\n"] {
                let _ = run_target(t, input);
            }
        }
    }

    #[test]
    fn mutators_keep_the_structure() {
        let glb = {
            let s = crate::samples::grass_patch(1, 20, 0.1);
            let mut v = Vec::new();
            gltf::write_glb(&s, None, &Default::default(), &mut v).unwrap();
            v
        };
        let m = mutate("glb_splats", &glb, &[3, 0, 0, 0, 7, 0, 0, 0, 8, 0, 0, 0]);
        assert!(gltf::container::parse(&m).is_ok(), "still a GLB whose JSON parses");
        let ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nend_header\n\0\0\0\0\0\0\0\0";
        let m = mutate("ply", ply, &[1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0]);
        assert!(m.starts_with(b"ply\n") && m.ends_with(&[0u8; 8]));
        let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
        assert!(String::from_utf8(mutate("obj", obj, &[0, 0, 0, 0, 5, 0, 0, 0, 34, 0, 0, 0])).unwrap().contains('f'));
    }
}
