//! Image files: rendered frames out (PNG 8/16-bit, float EXR), and images in for comparison.
//!
//! PNG values are the renderer's display-referred values clamped to [0, 1] and quantised
//! (round to nearest); no transfer function is applied, as 3DGS blends display values.

use crate::core::image::{Frame, RgbImage};
use crate::error::{Error, Result};
use std::path::Path;

/// What to write besides RGB.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Extras {
    pub alpha: bool,
    /// Depth goes only into EXR files (channel `Z`).
    pub depth: bool,
}

/// PNG sample depth.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BitDepth {
    #[default]
    Eight,
    Sixteen,
}

fn q8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn q16(v: f32) -> u16 {
    (v.clamp(0.0, 1.0) * 65535.0).round() as u16
}

/// The frame as 8-bit RGB, row-major.
pub fn to_rgb8(f: &Frame) -> Vec<u8> {
    f.rgb.iter().flat_map(|c| c.map(q8)).collect()
}

/// Writes `f` to `path`: `.png` (8 or 16 bits, RGB or RGBA) or `.exr` (f32 R, G, B, optional A
/// and Z). Atomic: nothing is left behind on failure.
pub fn save(f: &Frame, path: &Path, bits: BitDepth, extras: Extras) -> Result<()> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let (w, h) = (f.width as u32, f.height as u32);
    match ext.as_str() {
        "png" => {
            let img: image::DynamicImage = match (bits, extras.alpha) {
                (BitDepth::Eight, false) => image::RgbImage::from_raw(w, h, to_rgb8(f)).map(Into::into),
                (BitDepth::Eight, true) => image::RgbaImage::from_raw(
                    w,
                    h,
                    f.rgb.iter().zip(&f.alpha).flat_map(|(c, a)| [q8(c[0]), q8(c[1]), q8(c[2]), q8(*a)]).collect(),
                )
                .map(Into::into),
                (BitDepth::Sixteen, false) => {
                    image::ImageBuffer::<image::Rgb<u16>, _>::from_raw(w, h, f.rgb.iter().flat_map(|c| c.map(q16)).collect())
                        .map(Into::into)
                }
                (BitDepth::Sixteen, true) => image::ImageBuffer::<image::Rgba<u16>, _>::from_raw(
                    w,
                    h,
                    f.rgb.iter().zip(&f.alpha).flat_map(|(c, a)| [q16(c[0]), q16(c[1]), q16(c[2]), q16(*a)]).collect(),
                )
                .map(Into::into),
            }
            .ok_or_else(|| Error::invalid(path, "frame buffer size does not match its dimensions"))?;
            crate::formats::write_atomic(path, |file| {
                let mut wr = std::io::BufWriter::new(file);
                img.write_to(&mut wr, image::ImageFormat::Png).map_err(|e| Error::invalid(path, format!("PNG encoding failed: {e}")))
            })
        }
        "exr" => {
            use exr::prelude::{AnyChannel, AnyChannels, Encoding, FlatSamples, Image, Layer, LayerAttributes, WritableImage};
            let mut channels = vec![
                AnyChannel::new("R", FlatSamples::F32(f.rgb.iter().map(|c| c[0]).collect())),
                AnyChannel::new("G", FlatSamples::F32(f.rgb.iter().map(|c| c[1]).collect())),
                AnyChannel::new("B", FlatSamples::F32(f.rgb.iter().map(|c| c[2]).collect())),
            ];
            if extras.alpha {
                channels.push(AnyChannel::new("A", FlatSamples::F32(f.alpha.clone())));
            }
            if extras.depth {
                channels.push(AnyChannel::new("Z", FlatSamples::F32(f.depth.clone())));
            }
            let layer = Layer::new(
                (f.width, f.height),
                LayerAttributes::named("render"),
                Encoding::SMALL_LOSSLESS,
                AnyChannels::sort(channels.into()),
            );
            let img = Image::from_layer(layer);
            crate::formats::write_atomic(path, |file| {
                img.write()
                    .non_parallel()
                    .to_buffered(std::io::BufWriter::new(file))
                    .map_err(|e| Error::invalid(path, format!("EXR encoding failed: {e}")))
            })
        }
        _ => Err(Error::unsupported(path, "images are written as .png or .exr")),
    }
}

/// Reads a PNG (any bit depth; alpha ignored) or the R, G, B channels of an EXR's first part.
pub fn load(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if crate::formats::gtex_exr::is_exr(&bytes) {
        use exr::prelude::{read, ReadChannels, ReadLayers};
        let img = read()
            .no_deep_data()
            .largest_resolution_level()
            .all_channels()
            .first_valid_layer()
            .all_attributes()
            .from_buffered(std::io::Cursor::new(&bytes))
            .map_err(|e| Error::format(path, format!("EXR: {e}")))?;
        let layer = &img.layer_data;
        let (w, h) = (layer.size.0, layer.size.1);
        let get = |name: &str| {
            layer
                .channel_data
                .list
                .iter()
                .find(|c| c.name.to_string() == name)
                .map(|c| c.sample_data.values_as_f32().collect::<Vec<f32>>())
                .ok_or_else(|| Error::format(path, format!("EXR has no '{name}' channel")))
        };
        let (r, g, b) = (get("R")?, get("G")?, get("B")?);
        return Ok(RgbImage { width: w, height: h, data: (0..w * h).map(|i| [r[i], g[i], b[i]]).collect() });
    }
    let img = image::load_from_memory(&bytes).map_err(|e| Error::format(path, format!("not a readable PNG or EXR image: {e}")))?;
    let rgb = img.to_rgb32f();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    Ok(RgbImage { width: w, height: h, data: rgb.pixels().map(|p| p.0).collect() })
}
