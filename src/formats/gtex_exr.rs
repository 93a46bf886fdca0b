//! The native file format `*.gtex.exr`: a multi-part OpenEXR file, one part per texture layer.
//!
//! Part `l` is named `layer_<l>` and is W × H pixels (pixel (x = j, y = i) is texel (l, i, j)).
//! Channels, one per parameter (all in texture units, see [`crate::core::texture`]):
//!
//! | channel | meaning |
//! |---|---|
//! | `offset.x`, `offset.y`, `offset.z` | mean minus texel centre |
//! | `scale.x`, `scale.y`, `scale.z` | linear scales |
//! | `rotation.w`, `rotation.x`, `rotation.y`, `rotation.z` | unit quaternion |
//! | `opacity` | linear opacity in [0, 1] (0 = empty texel) |
//! | `sh.KK.R`, `sh.KK.G`, `sh.KK.B` | SH coefficient KK (00 = DC, 3DGS basis order) — SH appearance |
//! | `latent.0` … `latent.7` | material latent — latent appearance |
//!
//! Every part's header carries the same metadata (so any one part is self-describing):
//! `gtex.format` (text), `gtex.format_version` (int), `gtex.layers`, `gtex.height`, `gtex.width`,
//! `gtex.layer` (this part's index), `gtex.thickness` (float), `gtex.sh_degree`,
//! `gtex.appearance` (`sh` | `latent`), `gtex.precision` (`f32` | `f16`), `gtex.units` (text),
//! `gtex.source` (UTF-8 text). Latent textures add `gtex.light.degree`, `gtex.light`
//! (floatvector of RGB triples), `gtex.decoder.layers`, and per decoder layer `K`
//! `gtex.decoder.K.rows`, `gtex.decoder.K.cols`, `gtex.decoder.K.weights` (floatvector,
//! row-major).
//!
//! Samples are f32 and ZIP-compressed (lossless) by default, so a write and read is
//! bit-identical; [`Precision::F16`] halves the size at ~1e-3 relative error.

use crate::core::convention::sh_coeffs;
use crate::core::splats::Sh;
use crate::core::texture::{Appearance, Decoder, DenseLayer, GaussianTexture, LatentMaterial, LATENT_DIM};
use crate::error::EncodeError;
use crate::error::{bad, ParseError};
use exr::prelude::{
    f16, AnyChannel, AnyChannels, AttributeValue, Encoding, FlatSamples, Image, ImageAttributes, IntegerBounds, Layer, LayerAttributes,
    ReadChannels, ReadLayers, Text, Vec2, WritableImage,
};
type Result<T, E> = std::result::Result<T, E>;
use glam::{Quat, Vec3};
use std::collections::HashMap;
use std::io::{Seek, Write};

/// Current version of the layout described above.
pub const FORMAT_VERSION: i32 = 1;
const FORMAT_NAME: &str = "gtex multi-layer Gaussian texture";
const UNITS: &str = "texture units: x spans [0,1] over the width (columns), y spans [0,1] over the height (rows), \
z uses the same unit; offset = mean - texel centre; scales linear (std. dev.); rotation unit quaternion; \
opacity linear [0,1]; sh.KK.C = 3DGS SH coefficient KK (00 = DC) of colour channel C";

/// Sample precision on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    #[default]
    F32,
    F16,
}

fn text(s: &str) -> Text {
    Text::from_slice_unchecked(&s.as_bytes().iter().copied().collect::<smallvec::SmallVec<[u8; 24]>>())
}

fn floatvector(v: &[f32]) -> AttributeValue {
    AttributeValue::Custom { kind: text("floatvector"), bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
}

/// Writes `tex` to `out`.
pub fn write(tex: &GaussianTexture, out: impl Write + Seek, precision: Precision) -> Result<(), EncodeError> {
    write_inner(tex, out, precision).map_err(EncodeError)
}

// (the checks themselves, with plain messages)
fn write_inner(tex: &GaussianTexture, out: impl Write + Seek, precision: Precision) -> Result<(), String> {
    let (w, h) = (tex.width, tex.height);
    let per_layer = w * h;
    let mut parts = Vec::with_capacity(tex.layers);
    for l in 0..tex.layers {
        let range = l * per_layer..(l + 1) * per_layer;
        let mut channels: Vec<AnyChannel<FlatSamples>> = Vec::new();
        let mut add = |name: &str, values: Vec<f32>| {
            let samples = match precision {
                Precision::F32 => FlatSamples::F32(values),
                Precision::F16 => FlatSamples::F16(values.into_iter().map(f16::from_f32).collect()),
            };
            channels.push(AnyChannel::new(text(name), samples));
        };
        let r = range.clone();
        for (axis, name) in ["x", "y", "z"].iter().enumerate() {
            add(&format!("offset.{name}"), tex.offsets[r.clone()].iter().map(|v| v[axis]).collect());
            add(&format!("scale.{name}"), tex.scales[r.clone()].iter().map(|v| v[axis]).collect());
        }
        add("rotation.w", tex.rotations[r.clone()].iter().map(|q| q.w).collect());
        add("rotation.x", tex.rotations[r.clone()].iter().map(|q| q.x).collect());
        add("rotation.y", tex.rotations[r.clone()].iter().map(|q| q.y).collect());
        add("rotation.z", tex.rotations[r.clone()].iter().map(|q| q.z).collect());
        add("opacity", tex.opacities[r.clone()].to_vec());
        match &tex.appearance {
            Appearance::Sh(sh) => {
                let per = sh.per_splat();
                for k in 0..per {
                    for (c, cname) in ["R", "G", "B"].iter().enumerate() {
                        add(&format!("sh.{k:02}.{cname}"), r.clone().map(|t| sh.coeffs[t * per + k][c]).collect());
                    }
                }
            }
            Appearance::Latent(m) => {
                for k in 0..LATENT_DIM {
                    add(&format!("latent.{k}"), m.features[r.clone()].iter().map(|f| f[k]).collect());
                }
            }
        }
        let mut attrs = LayerAttributes::named(text(&format!("layer_{l}")));
        let o = &mut attrs.other;
        o.insert(text("gtex.format"), AttributeValue::Text(text(FORMAT_NAME)));
        o.insert(text("gtex.format_version"), AttributeValue::I32(FORMAT_VERSION));
        o.insert(text("gtex.layers"), AttributeValue::I32(tex.layers as i32));
        o.insert(text("gtex.height"), AttributeValue::I32(h as i32));
        o.insert(text("gtex.width"), AttributeValue::I32(w as i32));
        o.insert(text("gtex.layer"), AttributeValue::I32(l as i32));
        o.insert(text("gtex.thickness"), AttributeValue::F32(tex.thickness));
        o.insert(text("gtex.sh_degree"), AttributeValue::I32(tex.appearance.sh_degree() as i32));
        o.insert(text("gtex.units"), AttributeValue::Text(text(UNITS)));
        o.insert(text("gtex.source"), AttributeValue::Text(text(&tex.source)));
        o.insert(text("gtex.precision"), AttributeValue::Text(text(if precision == Precision::F16 { "f16" } else { "f32" })));
        match &tex.appearance {
            Appearance::Sh(_) => {
                o.insert(text("gtex.appearance"), AttributeValue::Text(text("sh")));
            }
            Appearance::Latent(m) => {
                o.insert(text("gtex.appearance"), AttributeValue::Text(text("latent")));
                o.insert(text("gtex.light.degree"), AttributeValue::I32(m.light.degree as i32));
                o.insert(text("gtex.light"), floatvector(&m.light.coeffs.iter().flatten().copied().collect::<Vec<_>>()));
                o.insert(text("gtex.decoder.layers"), AttributeValue::I32(m.decoder.layers.len() as i32));
                for (k, d) in m.decoder.layers.iter().enumerate() {
                    o.insert(text(&format!("gtex.decoder.{k}.rows")), AttributeValue::I32(d.rows as i32));
                    o.insert(text(&format!("gtex.decoder.{k}.cols")), AttributeValue::I32(d.cols as i32));
                    o.insert(text(&format!("gtex.decoder.{k}.weights")), floatvector(&d.weights));
                }
            }
        }
        parts.push(Layer::new((w, h), attrs, Encoding::SMALL_LOSSLESS, AnyChannels::sort(channels.into())));
    }
    let image = Image::from_layers(ImageAttributes::new(IntegerBounds::from_dimensions((w, h))), parts);
    // The exr crate keeps custom attributes in a HashMap and writes them in its (randomly
    // seeded) iteration order: encode in memory, then put every header's attributes in name
    // order, so equal textures give equal bytes. Sequential compression keeps chunk order fixed.
    let mut buf = std::io::Cursor::new(Vec::new());
    image.write().non_parallel().to_buffered(&mut buf).map_err(|e| format!("EXR write failed: {e}"))?;
    let mut bytes = buf.into_inner();
    sort_header_attributes(&mut bytes)?;
    let mut out = out;
    out.write_all(&bytes).map_err(|e| format!("EXR write failed: {e}"))
}

/// Reorders the attributes of every header of an EXR file by name, in place. Each header keeps
/// its byte length, so the chunk offset tables stay valid.
fn sort_header_attributes(bytes: &mut [u8]) -> Result<(), String> {
    let err = || "EXR header layout not understood while canonicalising it".to_string();
    if bytes.len() < 8 {
        return Err(err());
    }
    let multipart = u32::from_le_bytes([bytes[4], bytes[5], bytes[6], bytes[7]]) & 0x1000 != 0;
    let cstr_end = |b: &[u8], at: usize| b[at..].iter().position(|&c| c == 0).map(|p| at + p);
    let mut pos = 8;
    loop {
        let start = pos;
        let mut attrs: Vec<(Vec<u8>, std::ops::Range<usize>)> = Vec::new();
        loop {
            let name_end = cstr_end(bytes, pos).ok_or_else(err)?;
            if name_end == pos {
                break; // end of this header
            }
            let type_end = cstr_end(bytes, name_end + 1).ok_or_else(err)?;
            let size_at = type_end + 1;
            let size = bytes.get(size_at..size_at + 4).map(|s| i32::from_le_bytes([s[0], s[1], s[2], s[3]])).ok_or_else(err)?;
            let end = size_at + 4 + usize::try_from(size).map_err(|_| err())?;
            if end > bytes.len() {
                return Err(err());
            }
            attrs.push((bytes[pos..name_end].to_vec(), pos..end));
            pos = end;
        }
        if attrs.is_empty() {
            break; // the empty header that ends a multi-part list
        }
        let mut sorted = attrs.clone();
        sorted.sort_by(|a, b| a.0.cmp(&b.0));
        let canonical: Vec<u8> = sorted.iter().flat_map(|(_, r)| bytes[r.clone()].to_vec()).collect();
        bytes[start..pos].copy_from_slice(&canonical);
        pos += 1;
        if !multipart {
            break;
        }
    }
    Ok(())
}

type Attrs = HashMap<Text, AttributeValue>;

fn attr_i32(a: &Attrs, key: &str) -> Result<i32, ParseError> {
    match a.get(&text(key)) {
        Some(AttributeValue::I32(v)) => Ok(*v),
        _ => bad(format!("gtex texture: header attribute '{key}' (int) is missing")),
    }
}

fn attr_usize(a: &Attrs, key: &str, max: usize) -> Result<usize, ParseError> {
    let v = attr_i32(a, key)?;
    if v < 0 || v as usize > max {
        return bad(format!("gtex texture: header attribute '{key}' = {v} is out of range"));
    }
    Ok(v as usize)
}

fn attr_text(a: &Attrs, key: &str) -> Option<String> {
    match a.get(&text(key)) {
        Some(AttributeValue::Text(t)) => Some(String::from_utf8_lossy(t.bytes()).into_owned()),
        _ => None,
    }
}

fn attr_floats(a: &Attrs, key: &str) -> Result<Vec<f32>, ParseError> {
    match a.get(&text(key)) {
        Some(AttributeValue::Custom { bytes, .. }) if bytes.len() % 4 == 0 => {
            Ok(bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
        }
        _ => bad(format!("gtex texture: header attribute '{key}' (floatvector) is missing")),
    }
}

/// Whether `bytes` start with the OpenEXR magic number.
pub fn is_exr(bytes: &[u8]) -> bool {
    bytes.starts_with(&[0x76, 0x2f, 0x31, 0x01])
}

/// Reads a texture from the bytes of a `.gtex.exr` file.
pub fn read(bytes: &[u8]) -> Result<GaussianTexture, ParseError> {
    if !is_exr(bytes) {
        return bad("not an OpenEXR file (bad magic number)");
    }
    // The exr crate allocates every part's pixels from the header's data window before it looks
    // at the data: a corrupt window would abort the process on allocation. Check the headers
    // first and refuse sizes the file could not hold (ZIP compresses at most ~1000:1).
    let meta =
        exr::meta::MetaData::read_from_buffered(std::io::Cursor::new(bytes), false).map_err(|e| ParseError(format!("EXR header: {e}")))?;
    let budget = bytes.len() as u128 * 1100 + (1 << 16);
    for h in meta.headers.iter() {
        let samples = h.layer_size.0 as u128 * h.layer_size.1 as u128 * h.channels.list.len() as u128;
        if samples * 4 > budget {
            return bad(format!(
                "EXR part of {}×{} pixels × {} channels is larger than the file could hold (corrupt header?)",
                h.layer_size.0,
                h.layer_size.1,
                h.channels.list.len()
            ));
        }
    }
    // The exr crate validates headers, but its decoders have not been hardened against every
    // hostile byte pattern; a panic inside it must still become a one-line error.
    let image = std::panic::catch_unwind(|| {
        exr::prelude::read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .all_layers()
            .all_attributes()
            .non_parallel()
            .from_buffered(std::io::Cursor::new(bytes))
    })
    .map_err(|_| ParseError("EXR decoder failed on corrupt data".into()))?
    .map_err(|e| ParseError(format!("EXR: {e}")))?;
    let first = image.layer_data.first().ok_or_else(|| ParseError("EXR file has no parts".into()))?;
    let a = &first.attributes.other;
    if attr_text(a, "gtex.format").as_deref() != Some(FORMAT_NAME) {
        return bad("an OpenEXR file, but not a gtex texture (no 'gtex.format' header attribute)");
    }
    let version = attr_i32(a, "gtex.format_version")?;
    if version != FORMAT_VERSION {
        return bad(format!("gtex texture format version {version}; this gtex reads version {FORMAT_VERSION}"));
    }
    let layers = attr_usize(a, "gtex.layers", 1 << 16)?;
    let height = attr_usize(a, "gtex.height", 1 << 20)?;
    let width = attr_usize(a, "gtex.width", 1 << 20)?;
    let sh_degree = attr_usize(a, "gtex.sh_degree", 3)? as u8;
    let thickness = match a.get(&text("gtex.thickness")) {
        Some(AttributeValue::F32(v)) => *v,
        _ => return bad("gtex texture: header attribute 'gtex.thickness' (float) is missing"),
    };
    let appearance_kind = attr_text(a, "gtex.appearance").unwrap_or_default();
    if image.layer_data.len() != layers {
        return bad(format!("gtex texture declares {layers} layers but has {} parts", image.layer_data.len()));
    }
    // The header's sizes are claims: check them against the data windows already decoded (which are
    // bounded by the file's length above) before allocating anything from them.
    for (k, part) in image.layer_data.iter().enumerate() {
        if part.size != Vec2(width, height) {
            return bad(format!("gtex texture: part {k} is {}×{}, but the header says {width}×{height}", part.size.0, part.size.1));
        }
    }
    let n = layers * height * width;
    let mut tex = GaussianTexture::empty(layers, height, width, thickness, sh_degree);
    tex.source = attr_text(a, "gtex.source").unwrap_or_default();
    let per = sh_coeffs(sh_degree);
    let latent = match appearance_kind.as_str() {
        "sh" => false,
        "latent" => true,
        other => return bad(format!("gtex texture: unknown appearance '{other}'")),
    };
    let mut sh = vec![[0.0f32; 3]; if latent { 0 } else { n * per }];
    let mut features = vec![[0.0f32; LATENT_DIM]; if latent { n } else { 0 }];
    let mut seen = vec![false; layers];
    for part in &image.layer_data {
        let l = attr_usize(&part.attributes.other, "gtex.layer", layers.saturating_sub(1))?;
        if std::mem::replace(&mut seen[l], true) {
            return bad(format!("gtex texture: layer {l} appears twice"));
        }
        if part.size != Vec2(width, height) {
            return bad(format!("gtex texture: part for layer {l} is {}×{}, expected {width}×{height}", part.size.0, part.size.1));
        }
        let base = l * width * height;
        let get = |name: &str| -> Result<Vec<f32>, ParseError> {
            let ch = part
                .channel_data
                .list
                .iter()
                .find(|c| c.name.bytes() == name.as_bytes())
                .ok_or_else(|| ParseError(format!("gtex texture: layer {l} has no channel '{name}'")))?;
            Ok(ch.sample_data.values_as_f32().collect())
        };
        let (ox, oy, oz) = (get("offset.x")?, get("offset.y")?, get("offset.z")?);
        let (sx, sy, sz) = (get("scale.x")?, get("scale.y")?, get("scale.z")?);
        let (qw, qx, qy, qz) = (get("rotation.w")?, get("rotation.x")?, get("rotation.y")?, get("rotation.z")?);
        let op = get("opacity")?;
        for t in 0..width * height {
            tex.offsets[base + t] = Vec3::new(ox[t], oy[t], oz[t]);
            tex.scales[base + t] = Vec3::new(sx[t], sy[t], sz[t]);
            tex.rotations[base + t] = Quat::from_xyzw(qx[t], qy[t], qz[t], qw[t]);
            tex.opacities[base + t] = op[t];
        }
        if latent {
            for k in 0..LATENT_DIM {
                let v = get(&format!("latent.{k}"))?;
                for t in 0..width * height {
                    features[base + t][k] = v[t];
                }
            }
        } else {
            for k in 0..per {
                for (c, cname) in ["R", "G", "B"].iter().enumerate() {
                    let v = get(&format!("sh.{k:02}.{cname}"))?;
                    for t in 0..width * height {
                        sh[(base + t) * per + k][c] = v[t];
                    }
                }
            }
        }
    }
    tex.appearance = if latent {
        let light_degree = attr_usize(a, "gtex.light.degree", 3)? as u8;
        let light = attr_floats(a, "gtex.light")?;
        if light.len() != 3 * sh_coeffs(light_degree) {
            return bad("gtex texture: 'gtex.light' length does not match 'gtex.light.degree'");
        }
        let nl = attr_usize(a, "gtex.decoder.layers", 64)?;
        let mut dec = Decoder { layers: Vec::with_capacity(nl) };
        for k in 0..nl {
            let rows = attr_usize(a, &format!("gtex.decoder.{k}.rows"), 1 << 12)?;
            let cols = attr_usize(a, &format!("gtex.decoder.{k}.cols"), 1 << 12)?;
            let weights = attr_floats(a, &format!("gtex.decoder.{k}.weights"))?;
            if weights.len() != rows * cols {
                return bad(format!("gtex texture: decoder layer {k} has {} weights, expected {rows}×{cols}", weights.len()));
            }
            dec.layers.push(DenseLayer { rows, cols, weights });
        }
        Appearance::Latent(LatentMaterial {
            features,
            decoder: dec,
            light: Sh { degree: light_degree, coeffs: light.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() },
        })
    } else {
        Appearance::Sh(Sh { degree: sh_degree, coeffs: sh })
    };
    Ok(tex)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(latent: bool) -> GaussianTexture {
        let mut t = GaussianTexture::empty(3, 5, 7, 0.3, 2);
        let n = t.texel_count();
        for i in 0..n {
            let f = i as f32;
            t.offsets[i] = Vec3::new((f * 0.37).sin(), (f * 0.11).cos(), (f * 0.7).sin()) * 0.01;
            t.scales[i] = Vec3::new(0.01 + f * 1e-4, 0.02, 1e-7 * f);
            t.rotations[i] = Quat::from_rotation_y(f).normalize();
            t.opacities[i] = (i % 5) as f32 / 4.0;
        }
        if let Appearance::Sh(sh) = &mut t.appearance {
            for (k, c) in sh.coeffs.iter_mut().enumerate() {
                *c = [k as f32 * 0.5, -(k as f32), 1.0 / (k as f32 + 1.0)];
            }
        }
        if latent {
            t.appearance = Appearance::Latent(LatentMaterial {
                features: (0..n).map(|i| std::array::from_fn(|k| (i * 8 + k) as f32 * 1e-3)).collect(),
                decoder: Decoder {
                    layers: vec![
                        DenseLayer { rows: 32, cols: 16, weights: (0..512).map(|v| v as f32 * 0.01).collect() },
                        DenseLayer { rows: 16, cols: 32, weights: (0..512).map(|v| -(v as f32)).collect() },
                    ],
                },
                light: Sh { degree: 3, coeffs: (0..16).map(|k| [k as f32; 3]).collect() },
            });
        }
        t.source = "unit test — ünïcode".into();
        t
    }

    #[test]
    fn f32_round_trip_is_bit_identical() {
        for latent in [false, true] {
            let t = sample(latent);
            let mut buf = std::io::Cursor::new(Vec::new());
            write(&t, &mut buf, Precision::F32).unwrap();
            let back = read(buf.get_ref()).unwrap();
            assert_eq!(back, t, "latent = {latent}");
        }
    }

    #[test]
    fn f16_round_trip_is_close() {
        let t = sample(false);
        let mut buf = std::io::Cursor::new(Vec::new());
        write(&t, &mut buf, Precision::F16).unwrap();
        let back = read(buf.get_ref()).unwrap();
        for i in 0..t.texel_count() {
            assert!((back.offsets[i] - t.offsets[i]).abs().max_element() <= 1e-3 * t.offsets[i].abs().max_element() + 1e-7);
            assert!((back.opacities[i] - t.opacities[i]).abs() < 1e-3);
        }
    }

    #[test]
    fn rejects_garbage() {
        assert!(read(b"not an exr").is_err());
        let t = sample(false);
        let mut buf = std::io::Cursor::new(Vec::new());
        write(&t, &mut buf, Precision::F32).unwrap();
        let bytes = buf.into_inner();
        for cut in [5, 100, bytes.len() / 2, bytes.len() - 1] {
            assert!(read(&bytes[..cut]).is_err(), "truncated at {cut}");
        }
    }
}
