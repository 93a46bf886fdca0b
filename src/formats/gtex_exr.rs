//! The native file format `*.gtex.exr`: a multi-part OpenEXR file, one part per texture layer,
//! holding only the layer's occupied texels (format version 2).
//!
//! **Why packed.** 80–90 % of a real texture's texel-layers are empty (opacity 0), and a dense
//! layout stores them all: a 1024² × 16 synthesis of the lawn took 1.45 GB dense. Part `l`
//! (named `layer_<l>`) is a scan-line image `P` = min(W, 1024) pixels wide whose pixels, row by
//! row, are the layer's `gtex.count` stored texels in texel order (i·W + j increasing); the last
//! row is padded (`texel` = 0xFFFFFFFF, other channels 0). An empty texel holds no Gaussian and
//! reads back as [`GaussianTexture::empty`]'s. Channels (all in texture units, see
//! [`crate::core::texture`]):
//!
//! | channel | meaning |
//! |---|---|
//! | `texel` (uint) | the texel's index in its layer, i·W + j |
//! | `offset.x`, `offset.y`, `offset.z` | mean minus texel centre |
//! | `scale.x`, `scale.y`, `scale.z` | linear scales |
//! | `rotation.w`, `rotation.x`, `rotation.y`, `rotation.z` | unit quaternion |
//! | `opacity` | linear opacity in (0, 1] |
//! | `sh.KK.R`, `sh.KK.G`, `sh.KK.B` | SH coefficient KK (00 = DC, 3DGS basis order) — SH appearance |
//! | `latent.0` … `latent.7` | material latent — latent appearance |
//! | `kd.R`, `kd.G`, `kd.B`, `ks`, `gloss`, `normal.x`, `normal.y`, `normal.z` | Phong material (diffuse colour, specular intensity, glossiness ≥ 1, shading normal in the texture frame) — phong appearance |
//!
//! Every part's header carries the same metadata (so any one part is self-describing):
//! `gtex.format` (text), `gtex.format_version` (int, 2), `gtex.layout` (`packed`),
//! `gtex.layers`, `gtex.height`, `gtex.width`, `gtex.layer` (this part's index), `gtex.count`
//! (this part's stored texels), `gtex.thickness` (float), `gtex.sh_degree`, `gtex.appearance`
//! (`sh` | `phong` | `latent`), `gtex.precision` (`f32` | `f24` | `f16`), `gtex.units` (text),
//! `gtex.source` (UTF-8 text). Phong and latent textures add `gtex.light.degree`
//! (≤ 3; shading uses bands 0–2), `gtex.light` (floatvector of RGB triples: the light's radiance SH, 3DGS basis, texture
//! frame; finite, DC ≥ 0), and latent ones `gtex.decoder.layers`, and per decoder layer `K`
//! `gtex.decoder.K.rows`, `gtex.decoder.K.cols`, `gtex.decoder.K.weights` (floatvector,
//! row-major).
//!
//! **Precision and codecs** ([`Precision`]): f32 is lossless — ZIP, or PXR24 where every value
//! already fits 24 bits (PXR24 is exact there); f24 truncates f32 samples to 24 bits (relative
//! error < 3.1e-5) and PXR24-compresses them, ~2/3 of f32's size on synthesized textures, whose
//! blended mantissas ZIP hardly shrinks; f16 ~1e-3. Blocks of 16 scan lines are compressed in
//! parallel and written in order, so the bytes do not depend on the thread count, and
//! [`write_stream`] writes a texture that never exists in memory.
//!
//! Version 1 (one W × H part per layer, every texel a pixel, no `texel` channel) is still read.

use crate::core::convention::sh_coeffs;
use crate::core::splats::Sh;
use crate::core::texture::{
    Appearance, AppearanceKind, Decoder, DenseLayer, GaussianTexture, MaterialModel, TexelRun, TextureGrid, TextureHead, LATENT_DIM,
};
use crate::error::EncodeError;
use crate::error::{bad, ParseError};
use exr::prelude::{f16, AttributeValue, ImageAttributes, IntegerBounds, LayerAttributes, ReadChannels, ReadLayers, Text, Vec2};
type Result<T, E> = std::result::Result<T, E>;
use glam::{Quat, Vec3};
use std::collections::HashMap;
use std::io::{Read, Seek, Write};

/// Current version of the layout described above.
pub const FORMAT_VERSION: i32 = 2;
const FORMAT_NAME: &str = "gtex multi-layer Gaussian texture";
const UNITS: &str = "texture units: x spans [0,1] over the width (columns), y spans [0,1] over the height (rows), \
z uses the same unit; offset = mean - texel centre; scales linear (std. dev.); rotation unit quaternion; \
opacity linear [0,1]; sh.KK.C = 3DGS SH coefficient KK (00 = DC) of colour channel C";

/// Sample precision on disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Precision {
    /// f32, lossless: PXR24-compressed where every value already fits 24 bits (PXR24 is exact
    /// there), ZIP otherwise.
    #[default]
    F32,
    /// f32 samples truncated to 24 bits (15-bit mantissa: relative error below 2⁻¹⁵ = 3.1e-5,
    /// never away from zero, so every bound a texel keeps still holds), PXR24-compressed: about
    /// 2/3 of [`Precision::F32`]'s bytes on synthesized textures (311 against 468 MB for the
    /// 1024² lawn), whose blended mantissas ZIP cannot shrink. The written values round-trip
    /// bit-exactly.
    F24,
    /// f16 (~1e-3 relative error), PXR24-compressed (lossless for f16).
    F16,
}

impl Precision {
    /// The name in `gtex.precision` and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::F24 => "f24",
            Precision::F16 => "f16",
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Precision, String> {
        match s {
            "f32" => Ok(Precision::F32),
            "f24" => Ok(Precision::F24),
            "f16" => Ok(Precision::F16),
            _ => Err(format!("'{s}' is not a precision (f32, f24 or f16)")),
        }
    }
}

/// `x` with the low 8 bits of its f32 pattern cleared: 24 significant bits, truncated toward zero
/// (what [`Precision::F24`] stores; PXR24 keeps such values exactly).
pub fn truncate_to_f24(x: f32) -> f32 {
    f32::from_bits(x.to_bits() & 0xFFFF_FF00)
}

fn text(s: &str) -> Text {
    Text::from_slice_unchecked(&s.as_bytes().iter().copied().collect::<smallvec::SmallVec<[u8; 24]>>())
}

fn floatvector(v: &[f32]) -> AttributeValue {
    AttributeValue::Custom { kind: text("floatvector"), bytes: v.iter().flat_map(|x| x.to_le_bytes()).collect() }
}

fn exr_invalid(m: impl Into<String>) -> exr::error::Error {
    exr::error::Error::Invalid(m.into().into())
}

/// Width in pixels of a layer's packed image (the last row is padded).
const PACK_WIDTH: usize = 1024;
/// Scan lines per ZIP block (`Compression::ZIP16`).
const BLOCK_LINES: usize = 16;
/// `texel` value of a padding pixel.
const PADDING: u32 = u32::MAX;

/// What one channel of a packed part holds.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Role {
    Texel,
    Offset(usize),
    Scale(usize),
    /// 0 = w, 1..3 = x, y, z.
    Rotation(usize),
    Opacity,
    /// Coefficient, colour channel.
    Sh(usize, usize),
    Latent(usize),
}

/// Channel names of a Phong texture's 8 material values (`core::shading::PHONG` order).
const PHONG_CHANNELS: [&str; LATENT_DIM] = ["kd.R", "kd.G", "kd.B", "ks", "gloss", "normal.x", "normal.y", "normal.z"];

/// The channels of a packed part in name order (the order EXR stores them).
fn channel_roles(appearance: &AppearanceKind) -> Vec<(String, Role)> {
    let xyz = ["x", "y", "z"];
    let mut v = vec![("texel".to_string(), Role::Texel), ("opacity".to_string(), Role::Opacity)];
    for (a, n) in xyz.iter().enumerate() {
        v.push((format!("offset.{n}"), Role::Offset(a)));
        v.push((format!("scale.{n}"), Role::Scale(a)));
    }
    for (a, n) in ["w", "x", "y", "z"].iter().enumerate() {
        v.push((format!("rotation.{n}"), Role::Rotation(a)));
    }
    match appearance {
        AppearanceKind::Sh { degree } => {
            for k in 0..sh_coeffs(*degree) {
                for (c, n) in ["R", "G", "B"].iter().enumerate() {
                    v.push((format!("sh.{k:02}.{n}"), Role::Sh(k, c)));
                }
            }
        }
        AppearanceKind::Material { model: MaterialModel::Latent(_), .. } => {
            v.extend((0..LATENT_DIM).map(|k| (format!("latent.{k}"), Role::Latent(k))))
        }
        AppearanceKind::Material { model: MaterialModel::Phong, .. } => {
            v.extend(PHONG_CHANNELS.iter().enumerate().map(|(k, n)| (n.to_string(), Role::Latent(k))))
        }
    }
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Most texels one layer of the format holds (its per-layer count is an EXR int).
pub const MAX_LAYER_TEXELS: u64 = i32::MAX as u64;

/// Refuses layers of more than [`MAX_LAYER_TEXELS`] (46 340² texels).
pub fn check_layer_size(width: usize, height: usize) -> Result<(), EncodeError> {
    if width as u64 * height as u64 > MAX_LAYER_TEXELS {
        return Err(EncodeError(format!(
            "a layer of {width}×{height} texels is more than a .gtex.exr stores (at most 2³¹ texels a layer)"
        )));
    }
    Ok(())
}

/// Texels of one ZIP block of a packed part of a `width`-texel-wide texture.
pub fn block_texels(width: usize) -> usize {
    PACK_WIDTH.min(width).max(1) * BLOCK_LINES
}

/// Bytes one stored texel takes in a packed part before compression.
pub fn stored_texel_bytes(appearance: &AppearanceKind, precision: Precision) -> usize {
    let float = match precision {
        Precision::F32 => 4,
        Precision::F24 => 3,
        Precision::F16 => 2,
    };
    channel_roles(appearance).iter().map(|(_, r)| if *r == Role::Texel { 4 } else { float }).sum()
}

/// One sample of texel `k` of `run` (`per` SH coefficients per texel).
fn sample(run: &TexelRun, k: usize, role: Role, per: usize) -> f32 {
    match role {
        Role::Texel => f32::from_bits(run.texel[k]),
        Role::Offset(a) => run.offsets[k][a],
        Role::Scale(a) => run.scales[k][a],
        Role::Rotation(0) => run.rotations[k].w,
        Role::Rotation(a) => run.rotations[k].to_array()[a - 1],
        Role::Opacity => run.opacities[k],
        Role::Sh(c, ch) => run.colour[k * per + c][ch],
        Role::Latent(f) => run.latent[k][f],
    }
}

/// Writes `tex` to `out` (only its occupied texels: see the module docs). [`Precision::F32`]
/// stores with PXR24 when every value already fits 24 bits (a texture read from an f24 file),
/// which is as exact and smaller.
pub fn write<F: Read + Write + Seek>(tex: &GaussianTexture, out: &mut F, precision: Precision) -> Result<(), EncodeError> {
    let counts: Vec<usize> = (0..tex.layers).map(|l| tex.layer_run(l).len()).collect();
    let fits = |x: &f32| x.to_bits() & 0xFF == 0;
    let precision = if precision == Precision::F32
        && (0..tex.layers).all(|l| {
            let r = tex.layer_run(l);
            r.offsets.iter().chain(&r.scales).all(|v| v.to_array().iter().all(fits))
                && r.rotations.iter().all(|q| q.to_array().iter().all(fits))
                && r.opacities.iter().all(fits)
                && r.colour.iter().flatten().all(fits)
                && r.latent.iter().flatten().all(fits)
        }) {
        Precision::F24
    } else {
        precision
    };
    write_stream(out, &tex.head(), &counts, precision, &mut |sink| {
        for l in 0..tex.layers {
            sink(l, tex.layer_run(l))?;
        }
        Ok(())
    })
}

/// The sink a [`write_stream`] producer hands its texels to: `sink(layer, run)`, runs of a layer
/// in increasing texel order.
pub type Sink<'a> = dyn FnMut(usize, TexelRun) -> Result<(), EncodeError> + 'a;

/// Writes a texture given as a stream of runs: `counts[l]` texels of layer `l`, handed by
/// `produce` to its sink in increasing texel order per layer (the layers may interleave). Holds
/// at most one ZIP block per layer plus the blocks being compressed, so the texture never needs
/// to exist in memory. Blocks are compressed in parallel and written in the order they were
/// produced, so the bytes do not depend on the thread count.
pub fn write_stream<F: Read + Write + Seek>(
    out: &mut F,
    head: &TextureHead,
    counts: &[usize],
    precision: Precision,
    produce: &mut dyn FnMut(&mut Sink) -> Result<(), EncodeError>,
) -> Result<(), EncodeError> {
    write_stream_inner(out, head, counts, precision, produce).map_err(EncodeError)?;
    canonicalise_headers(out).map_err(EncodeError)
}

fn write_stream_inner<F: Read + Write + Seek>(
    out: &mut F,
    head: &TextureHead,
    counts: &[usize],
    precision: Precision,
    produce: &mut dyn FnMut(&mut Sink) -> Result<(), EncodeError>,
) -> Result<(), String> {
    use exr::block::writer::ChunksWriter;
    use exr::block::{BlockIndex, UncompressedBlock};
    use exr::meta::attribute::{ChannelDescription, LineOrder, SampleType};
    use exr::meta::header::Header;
    use exr::meta::BlockDescription;
    let g = head.grid;
    if counts.len() != g.layers {
        return Err(format!("{} layer counts for {} layers", counts.len(), g.layers));
    }
    let per_layer = g.width as u64 * g.height as u64;
    check_layer_size(g.width, g.height).map_err(|e| e.0)?;
    if let Some(l) = counts.iter().position(|&c| c as u64 > per_layer) {
        return Err(format!("layer {l} claims {} texels, more than its {per_layer}", counts[l]));
    }
    let pack = PACK_WIDTH.min(g.width).max(1);
    let rows: Vec<usize> = counts.iter().map(|&c| c.div_ceil(pack).max(1)).collect();
    let roles = channel_roles(&head.appearance);
    let per = head.appearance.coeffs_per_texel();
    let float_type = if precision == Precision::F16 { SampleType::F16 } else { SampleType::F32 };
    let descriptions: smallvec::SmallVec<[ChannelDescription; 5]> = roles
        .iter()
        .map(|(n, r)| ChannelDescription::new(text(n), if *r == Role::Texel { SampleType::U32 } else { float_type }, true))
        .collect();
    // PXR24 is exact for f16 and u32 samples and for f32 ones that fit 24 bits, and predicts
    // each channel from the previous pixel on separate byte planes, which ZIP does not.
    let compression = if precision == Precision::F32 { exr::compression::Compression::ZIP16 } else { exr::compression::Compression::PXR24 };
    let display = IntegerBounds::from_dimensions((pack, *rows.iter().max().unwrap_or(&1)));
    let mut headers = smallvec::SmallVec::<[Header; 3]>::new();
    for l in 0..g.layers {
        let mut attrs = LayerAttributes::named(text(&format!("layer_{l}")));
        let o = &mut attrs.other;
        o.insert(text("gtex.format"), AttributeValue::Text(text(FORMAT_NAME)));
        o.insert(text("gtex.format_version"), AttributeValue::I32(FORMAT_VERSION));
        o.insert(text("gtex.layout"), AttributeValue::Text(text("packed")));
        o.insert(text("gtex.layers"), AttributeValue::I32(g.layers as i32));
        o.insert(text("gtex.height"), AttributeValue::I32(g.height as i32));
        o.insert(text("gtex.width"), AttributeValue::I32(g.width as i32));
        o.insert(text("gtex.layer"), AttributeValue::I32(l as i32));
        o.insert(text("gtex.count"), AttributeValue::I32(counts[l] as i32));
        o.insert(text("gtex.thickness"), AttributeValue::F32(g.thickness));
        o.insert(text("gtex.sh_degree"), AttributeValue::I32(head.appearance.sh_degree() as i32));
        o.insert(text("gtex.units"), AttributeValue::Text(text(UNITS)));
        o.insert(text("gtex.source"), AttributeValue::Text(text(&head.source)));
        o.insert(text("gtex.precision"), AttributeValue::Text(text(precision.name())));
        match &head.appearance {
            AppearanceKind::Sh { .. } => {
                o.insert(text("gtex.appearance"), AttributeValue::Text(text("sh")));
            }
            AppearanceKind::Material { model, light } => {
                o.insert(text("gtex.appearance"), AttributeValue::Text(text(model.name())));
                o.insert(text("gtex.light.degree"), AttributeValue::I32(light.degree as i32));
                o.insert(text("gtex.light"), floatvector(&light.coeffs.iter().flatten().copied().collect::<Vec<_>>()));
                if let MaterialModel::Latent(decoder) = model {
                    o.insert(text("gtex.decoder.layers"), AttributeValue::I32(decoder.layers.len() as i32));
                    for (k, d) in decoder.layers.iter().enumerate() {
                        o.insert(text(&format!("gtex.decoder.{k}.rows")), AttributeValue::I32(d.rows as i32));
                        o.insert(text(&format!("gtex.decoder.{k}.cols")), AttributeValue::I32(d.cols as i32));
                        o.insert(text(&format!("gtex.decoder.{k}.weights")), floatvector(&d.weights));
                    }
                }
            }
        }
        headers.push(
            Header::new(text(&format!("layer_{l}")), (pack, rows[l]), descriptions.clone())
                .with_encoding(compression, BlockDescription::ScanLines, LineOrder::Increasing)
                .with_shared_attributes(ImageAttributes::new(display))
                .with_attributes(attrs),
        );
    }
    let bytes_per_sample = |r: Role| if r == Role::Texel || precision != Precision::F16 { 4 } else { 2 };
    // Encodes texels `run` as block `k` of layer `l` (padding the pixels past the run).
    let encode = |l: usize, k: usize, run: &TexelRun| -> (usize, UncompressedBlock) {
        let y0 = k * BLOCK_LINES;
        let lines = BLOCK_LINES.min(rows[l] - y0);
        let mut data = Vec::with_capacity(lines * pack * roles.iter().map(|r| bytes_per_sample(r.1)).sum::<usize>());
        for y in 0..lines {
            for &(_, role) in &roles {
                for x in 0..pack {
                    let t = y * pack + x;
                    let v = if t < run.len() {
                        sample(run, t, role, per)
                    } else if role == Role::Texel {
                        f32::from_bits(PADDING)
                    } else {
                        0.0
                    };
                    if role == Role::Texel || precision == Precision::F32 {
                        data.extend_from_slice(&v.to_bits().to_ne_bytes());
                    } else if precision == Precision::F24 {
                        data.extend_from_slice(&truncate_to_f24(v).to_bits().to_ne_bytes());
                    } else {
                        data.extend_from_slice(&f16::from_f32(v).to_bits().to_ne_bytes());
                    }
                }
            }
        }
        let index = BlockIndex { layer: l, pixel_position: Vec2(0, y0), pixel_size: Vec2(pack, lines), level: Vec2(0, 0) };
        (k, UncompressedBlock { index, data })
    };
    let mut buffered = std::io::BufWriter::with_capacity(1 << 20, &mut *out);
    exr::block::write(&mut buffered, headers, true, |meta, chunks| {
        // Compression in parallel on a pool of the caller's thread count; blocks still reach the
        // file in the order they are queued (LineOrder::Increasing makes the writer sort them).
        enum Compressor<'w, W: exr::block::writer::ChunksWriter> {
            Parallel(exr::block::writer::ParallelBlocksCompressor<'w, W>),
            Sequential(exr::block::writer::SequentialBlocksCompressor<'w, W>),
        }
        let mut compressor = match rayon::ThreadPoolBuilder::new().num_threads(rayon::current_num_threads()).build() {
            Ok(pool) => Compressor::Parallel(
                exr::block::writer::ParallelBlocksCompressor::new_with_thread_pool(&meta, chunks, || Ok(pool))
                    .ok_or_else(|| exr_invalid("no block compressor"))?,
            ),
            Err(_) => Compressor::Sequential(chunks.sequential_blocks_compressor(&meta)),
        };
        let mut queue = |k: usize, b: UncompressedBlock| -> exr::error::UnitResult {
            match &mut compressor {
                Compressor::Parallel(p) => p.add_block_to_compression_queue(k, b),
                Compressor::Sequential(s) => s.compress_block(k, b),
            }
        };
        let block_texels = pack * BLOCK_LINES;
        let mut pending: Vec<TexelRun> = vec![TexelRun::default(); g.layers];
        let mut written = vec![0usize; g.layers];
        let mut seen = vec![0usize; g.layers];
        let mut last = vec![None::<u32>; g.layers];
        let mut failure: Option<String> = None;
        {
            let mut sink = |l: usize, mut run: TexelRun| -> Result<(), EncodeError> {
                if l >= g.layers {
                    return Err(EncodeError(format!("layer {l} of a {}-layer texture", g.layers)));
                }
                if let Some(bad) = run.texel.iter().enumerate().find(|&(k, &t)| {
                    let prev = if k == 0 { last[l] } else { Some(run.texel[k - 1]) };
                    t as u64 >= per_layer || prev.is_some_and(|p| t <= p)
                }) {
                    return Err(EncodeError(format!("layer {l}: texel {} out of order or range", bad.1)));
                }
                last[l] = run.texel.last().copied().or(last[l]);
                seen[l] += run.len();
                if seen[l] > counts[l] {
                    return Err(EncodeError(format!("layer {l}: more than the {} texels announced", counts[l])));
                }
                pending[l].append(&mut run);
                while pending[l].len() >= block_texels {
                    let front = pending[l].take_front(block_texels, per);
                    let (k, b) = encode(l, written[l], &front);
                    written[l] += 1;
                    queue(k, b).map_err(|e| EncodeError(e.to_string()))?;
                }
                Ok(())
            };
            if let Err(e) = produce(&mut sink) {
                failure = Some(e.0);
            }
        }
        if let Some(e) = failure {
            return Err(exr_invalid(e));
        }
        for l in 0..g.layers {
            if seen[l] != counts[l] {
                return Err(exr_invalid(format!("layer {l}: {} texels given, {} announced", seen[l], counts[l])));
            }
            while written[l] < rows[l].div_ceil(BLOCK_LINES) {
                let front = pending[l].take_front(block_texels, per);
                let (k, b) = encode(l, written[l], &front);
                written[l] += 1;
                queue(k, b)?;
            }
        }
        Ok(())
    })
    .map_err(|e| format!("EXR write failed: {e}"))?;
    buffered.flush().map_err(|e| format!("EXR write failed: {e}"))?;
    Ok(())
}

/// Puts the attributes of every header of the file in `f` in name order (the exr crate writes
/// custom attributes in its randomly seeded HashMap order), so equal textures give equal bytes.
fn canonicalise_headers<F: Read + Write + Seek>(f: &mut F) -> Result<(), String> {
    let io = |e: std::io::Error| format!("EXR write failed: {e}");
    let len = f.seek(std::io::SeekFrom::End(0)).map_err(io)?;
    let mut want = 1u64 << 16;
    loop {
        let n = want.min(len) as usize;
        let mut prefix = vec![0u8; n];
        f.seek(std::io::SeekFrom::Start(0)).map_err(io)?;
        f.read_exact(&mut prefix).map_err(io)?;
        match sort_header_attributes(&mut prefix) {
            Ok(end) => {
                f.seek(std::io::SeekFrom::Start(0)).map_err(io)?;
                f.write_all(&prefix[..end]).map_err(io)?;
                f.seek(std::io::SeekFrom::End(0)).map_err(io)?;
                return f.flush().map_err(io);
            }
            Err(e) if n as u64 >= len => return Err(e),
            Err(_) => want *= 4,
        }
    }
}

/// Reorders the attributes of every header of an EXR file by name, in place. Each header keeps
/// its byte length, so the chunk offset tables stay valid.
fn sort_header_attributes(bytes: &mut [u8]) -> Result<usize, String> {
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
            pos += 1;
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
    Ok(pos)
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

/// The texture described by one part's header attributes (every part carries them all).
fn head_from_attrs(a: &Attrs) -> Result<(TextureHead, i32), ParseError> {
    if attr_text(a, "gtex.format").as_deref() != Some(FORMAT_NAME) {
        return bad("an OpenEXR file, but not a gtex texture (no 'gtex.format' header attribute)");
    }
    let version = attr_i32(a, "gtex.format_version")?;
    if !(1..=FORMAT_VERSION).contains(&version) {
        return bad(format!("gtex texture format version {version}; this gtex reads versions 1 to {FORMAT_VERSION}"));
    }
    let layers = attr_usize(a, "gtex.layers", 1 << 16)?;
    let height = attr_usize(a, "gtex.height", 1 << 20)?;
    let width = attr_usize(a, "gtex.width", 1 << 20)?;
    if layers == 0 || height == 0 || width == 0 {
        return bad("gtex texture: a dimension is 0");
    }
    let sh_degree = attr_usize(a, "gtex.sh_degree", 3)? as u8;
    let thickness = match a.get(&text("gtex.thickness")) {
        Some(AttributeValue::F32(v)) if v.is_finite() && *v > 0.0 => *v,
        _ => return bad("gtex texture: header attribute 'gtex.thickness' (positive float) is missing"),
    };
    let appearance = match attr_text(a, "gtex.appearance").unwrap_or_default().as_str() {
        "sh" => AppearanceKind::Sh { degree: sh_degree },
        kind @ ("latent" | "phong") => {
            let light_degree = attr_usize(a, "gtex.light.degree", 3)? as u8;
            let light = attr_floats(a, "gtex.light")?;
            if light.len() != 3 * sh_coeffs(light_degree) {
                return bad("gtex texture: 'gtex.light' length does not match 'gtex.light.degree'");
            }
            let light = Sh { degree: light_degree, coeffs: light.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() };
            crate::core::shading::check_light(&light).map_err(|e| ParseError(format!("gtex texture: 'gtex.light': {e}")))?;
            let model = if kind == "phong" {
                MaterialModel::Phong
            } else {
                let nl = attr_usize(a, "gtex.decoder.layers", 64)?;
                let mut decoder = Decoder { layers: Vec::with_capacity(nl) };
                for k in 0..nl {
                    let rows = attr_usize(a, &format!("gtex.decoder.{k}.rows"), 1 << 12)?;
                    let cols = attr_usize(a, &format!("gtex.decoder.{k}.cols"), 1 << 12)?;
                    let weights = attr_floats(a, &format!("gtex.decoder.{k}.weights"))?;
                    if weights.len() != rows * cols {
                        return bad(format!("gtex texture: decoder layer {k} has {} weights, expected {rows}×{cols}", weights.len()));
                    }
                    decoder.layers.push(DenseLayer { rows, cols, weights });
                }
                MaterialModel::Latent(decoder)
            };
            AppearanceKind::Material { model, light }
        }
        other => return bad(format!("gtex texture: unknown appearance '{other}'")),
    };
    let source = attr_text(a, "gtex.source").unwrap_or_default();
    Ok((TextureHead { grid: TextureGrid { layers, height, width, thickness }, appearance, source }, version))
}

/// Reads the headers of a `.gtex.exr` file: the texture's head, and per layer the number of
/// stored texels.
pub fn read_head(r: impl Read + Seek) -> Result<(TextureHead, Vec<usize>), ParseError> {
    let meta =
        exr::meta::MetaData::read_from_buffered(std::io::BufReader::new(r), false).map_err(|e| ParseError(format!("EXR header: {e}")))?;
    let (head, version, counts) = check_headers(&meta)?;
    if version == 1 {
        return bad("gtex texture format version 1 (dense) cannot be streamed; read it whole, or rewrite it with this gtex");
    }
    Ok((head, counts))
}

/// The head, format version and (version 2) stored count per layer, after checking that every
/// part is the one the first header says it is.
fn check_headers(meta: &exr::meta::MetaData) -> Result<(TextureHead, i32, Vec<usize>), ParseError> {
    let first = meta.headers.first().ok_or_else(|| ParseError("EXR file has no parts".into()))?;
    let (head, version) = head_from_attrs(&first.own_attributes.other)?;
    let g = head.grid;
    if meta.headers.len() != g.layers {
        return bad(format!("gtex texture declares {} layers but has {} parts", g.layers, meta.headers.len()));
    }
    let mut counts = vec![0usize; g.layers];
    if version == 1 {
        return Ok((head, version, counts));
    }
    let roles = channel_roles(&head.appearance);
    for (k, h) in meta.headers.iter().enumerate() {
        let a = &h.own_attributes.other;
        if attr_usize(a, "gtex.layer", g.layers - 1)? != k {
            return bad(format!("gtex texture: part {k} is not layer {k}"));
        }
        let capacity = h.layer_size.0 * h.layer_size.1;
        counts[k] = attr_usize(a, "gtex.count", capacity.min(g.width * g.height))?;
        let names: Vec<&[u8]> = h.channels.list.iter().map(|c| c.name.bytes()).collect();
        for (n, role) in &roles {
            let Some(c) = h.channels.list.iter().find(|c| c.name.bytes() == n.as_bytes()) else {
                return bad(format!("gtex texture: layer {k} has no channel '{n}'"));
            };
            let ok = match role {
                Role::Texel => c.sample_type == exr::meta::attribute::SampleType::U32,
                _ => c.sample_type != exr::meta::attribute::SampleType::U32,
            };
            if !ok {
                return bad(format!("gtex texture: layer {k}'s channel '{n}' has the wrong sample type"));
            }
        }
        if names.len() != roles.len() {
            return bad(format!("gtex texture: layer {k} has {} channels, expected {}", names.len(), roles.len()));
        }
    }
    Ok((head, version, counts))
}

/// Visits the stored texels of the layers `want` accepts, one decoded block at a time (blocks in
/// file order; texels within a block in texel order), checking every index. Memory: one block.
pub fn read_runs(
    r: impl Read + Seek,
    want: &dyn Fn(usize) -> bool,
    visit: &mut dyn FnMut(usize, TexelRun) -> Result<(), ParseError>,
) -> Result<TextureHead, ParseError> {
    use exr::block::reader::ChunksReader;
    let reader = exr::block::read(std::io::BufReader::with_capacity(1 << 20, r), false).map_err(|e| ParseError(format!("EXR: {e}")))?;
    let (head, version, counts) = check_headers(reader.meta_data())?;
    if version == 1 {
        return bad("gtex texture format version 1 (dense) cannot be streamed; read it whole, or rewrite it with this gtex");
    }
    let g = head.grid;
    let per_layer = (g.width * g.height) as u64;
    let roles = channel_roles(&head.appearance);
    let per = head.appearance.coeffs_per_texel();
    let latent = matches!(head.appearance, AppearanceKind::Material { .. });
    let chunks = reader.filter_chunks(false, |_, _, b| want(b.layer)).map_err(|e| ParseError(format!("EXR: {e}")))?;
    let mut failure: Option<ParseError> = None;
    // The exr crate's decoders have not been hardened against every hostile byte pattern; a
    // panic inside one must still become a one-line error.
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        chunks.decompress_parallel(false, |meta, block| {
            let l = block.index.layer;
            let h = &meta.headers[l];
            let types: Vec<exr::meta::attribute::SampleType> = h.channels.list.iter().map(|c| c.sample_type).collect();
            let (pack, lines, y0) = (block.index.pixel_size.0, block.index.pixel_size.1, block.index.pixel_position.1);
            let first = y0 * h.layer_size.0;
            let stored = counts[l].saturating_sub(first).min(pack * lines);
            let mut run = TexelRun::default();
            let mut offsets = vec![Vec3::ZERO; stored];
            let mut scales = vec![Vec3::ZERO; stored];
            let mut rot = vec![[0.0f32; 4]; stored];
            let mut opac = vec![0.0f32; stored];
            let mut texel = vec![0u32; stored];
            let mut colour = vec![[0.0f32; 3]; stored * per];
            let mut lat = vec![[0.0f32; LATENT_DIM]; if latent { stored } else { 0 }];
            let mut at = 0usize;
            let data = &block.data;
            for y in 0..lines {
                for (c, &(_, role)) in roles.iter().enumerate() {
                    let size = if types[c] == exr::meta::attribute::SampleType::F16 { 2 } else { 4 };
                    for x in 0..pack {
                        let b = data.get(at..at + size).ok_or_else(|| exr_invalid("short block"))?;
                        at += size;
                        let t = y * pack + x;
                        if t >= stored {
                            continue;
                        }
                        let bits =
                            if size == 2 { u16::from_ne_bytes([b[0], b[1]]) as u32 } else { u32::from_ne_bytes([b[0], b[1], b[2], b[3]]) };
                        let v = if size == 2 { f16::from_bits(bits as u16).to_f32() } else { f32::from_bits(bits) };
                        match role {
                            Role::Texel => texel[t] = bits,
                            Role::Offset(a) => offsets[t][a] = v,
                            Role::Scale(a) => scales[t][a] = v,
                            Role::Rotation(a) => rot[t][a] = v,
                            Role::Opacity => opac[t] = v,
                            Role::Sh(k, ch) => colour[t * per + k][ch] = v,
                            Role::Latent(k) => lat[t][k] = v,
                        }
                    }
                }
            }
            if let Some(k) = (0..stored).find(|&k| texel[k] as u64 >= per_layer || (k > 0 && texel[k] <= texel[k - 1])) {
                failure =
                    Some(ParseError(format!("gtex texture: layer {l} stores texel {} out of order or outside the texture", texel[k])));
                return Err(exr_invalid("bad texel index"));
            }
            run.texel = texel;
            run.offsets = offsets;
            run.scales = scales;
            run.rotations = rot.iter().map(|q| Quat::from_xyzw(q[1], q[2], q[3], q[0])).collect();
            run.opacities = opac;
            run.colour = colour;
            run.latent = lat;
            if let Err(e) = visit(l, run) {
                failure = Some(e);
                return Err(exr_invalid("visit failed"));
            }
            Ok(())
        })
    }));
    if let Some(e) = failure {
        return Err(e);
    }
    match result {
        Err(_) => bad("EXR decoder failed on corrupt data"),
        Ok(Err(e)) => bad(format!("EXR: {e}")),
        Ok(Ok(())) => Ok(head),
    }
}

/// Reads a texture from the bytes of a `.gtex.exr` file (format version 2, packed, or 1, dense).
pub fn read(bytes: &[u8]) -> Result<GaussianTexture, ParseError> {
    if !is_exr(bytes) {
        return bad("not an OpenEXR file (bad magic number)");
    }
    // The exr crate allocates a part's pixels (version 1) or a block (version 2) from the
    // header's data window before it looks at the data: a corrupt window would abort the process
    // on allocation. Check the headers first and refuse sizes the file could not hold (ZIP
    // compresses at most ~1000:1).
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
    let (head, version, _) = check_headers(&meta)?;
    // A packed file holds only occupied texels, so a small file may describe a large texture:
    // the texture in memory is what must fit.
    let g = head.grid;
    crate::core::budget::MemoryBudget::default()
        .check(
            &format!("a {}×{}×{} texture in memory", g.layers, g.height, g.width),
            (g.layers * g.height * g.width) as f64 * crate::core::budget::texel_bytes(head.appearance.sh_degree()) / 2.0,
        )
        .map_err(|e| ParseError(e.to_string()))?;
    let mut tex = GaussianTexture::from_head(&head);
    if version == 1 {
        read_dense_parts(bytes, &mut tex)?;
    } else {
        read_runs(std::io::Cursor::new(bytes), &|_| true, &mut |l, run| {
            tex.place_run(l, &run);
            Ok(())
        })?;
    }
    Ok(tex)
}

/// Version 1's dense parts (one pixel per texel) into `tex`, whose head came from the headers.
fn read_dense_parts(bytes: &[u8], tex: &mut GaussianTexture) -> Result<(), ParseError> {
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
    let (layers, width, height) = (tex.layers, tex.width, tex.height);
    let per = sh_coeffs(tex.appearance.sh_degree());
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
        match &mut tex.appearance {
            Appearance::Material(m) => {
                for k in 0..LATENT_DIM {
                    let v = get(&format!("latent.{k}"))?;
                    for t in 0..width * height {
                        m.values[base + t][k] = v[t];
                    }
                }
            }
            Appearance::Sh(sh) => {
                for k in 0..per {
                    for (c, cname) in ["R", "G", "B"].iter().enumerate() {
                        let v = get(&format!("sh.{k:02}.{cname}"))?;
                        for t in 0..width * height {
                            sh.coeffs[(base + t) * per + k][c] = v[t];
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::texture::Material;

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
            t.appearance = Appearance::Material(Material {
                values: (0..n).map(|i| std::array::from_fn(|k| (i * 8 + k) as f32 * 1e-3)).collect(),
                model: MaterialModel::Latent(Decoder {
                    layers: vec![
                        DenseLayer { rows: 32, cols: 16, weights: (0..512).map(|v| v as f32 * 0.01).collect() },
                        DenseLayer { rows: 16, cols: 32, weights: (0..512).map(|v| -(v as f32)).collect() },
                    ],
                }),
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
            assert_eq!(back, t.with_empty_cleared(), "latent = {latent}");
            // Equal textures give equal bytes.
            let mut again = std::io::Cursor::new(Vec::new());
            write(&back, &mut again, Precision::F32).unwrap();
            assert_eq!(again.get_ref(), buf.get_ref());
        }
    }

    #[test]
    fn f16_round_trip_is_close() {
        let t = sample(false).with_empty_cleared();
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
