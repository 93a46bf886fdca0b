//! Image comparison: PSNR, SSIM and FLIP.
//!
//! - PSNR over R, G, B with peak 1.0 (values clamped to [0, 1]); identical images report
//!   [`PSNR_IDENTICAL`] rather than infinity, so the value stays a JSON number.
//! - SSIM: `image-compare`'s 8×8-window MSSIM on 8-bit images, the minimum over R, G, B.
//! - FLIP: NVIDIA's LDR FLIP (crate `nv-flip`) on 8-bit images at its default 67 pixels per
//!   degree; the mean of the error map (0 = identical).

use crate::core::image::RgbImage;
use crate::error::RenderError;
use serde::Serialize;

/// PSNR reported for identical images.
pub const PSNR_IDENTICAL: f64 = 100.0;

/// The three scores.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Scores {
    pub psnr: f64,
    pub ssim: f64,
    pub flip: f64,
}

/// PSNR in dB of two equally sized RGB buffers (values clamped to [0, 1]).
pub fn psnr(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let n = a.len().min(b.len()).max(1);
    let mse: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (0..3).map(|c| ((x[c].clamp(0.0, 1.0) - y[c].clamp(0.0, 1.0)) as f64).powi(2)).sum::<f64>())
        .sum::<f64>()
        / (3 * n) as f64;
    if mse <= 1e-10 {
        PSNR_IDENTICAL
    } else {
        (10.0 * (1.0 / mse).log10()).min(PSNR_IDENTICAL)
    }
}

fn to_rgb8(img: &RgbImage) -> Vec<u8> {
    img.data.iter().flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)).collect()
}

/// All three scores plus the FLIP error map (for `--diff`). Errors if sizes differ.
pub fn compare(a: &RgbImage, b: &RgbImage) -> Result<(Scores, nv_flip::FlipImageFloat), RenderError> {
    compare_inner(a, b).map_err(RenderError::Compare)
}

// (the checks themselves, with plain messages)
fn compare_inner(a: &RgbImage, b: &RgbImage) -> Result<(Scores, nv_flip::FlipImageFloat), String> {
    if (a.width, a.height) != (b.width, b.height) {
        return Err(format!("image sizes differ: {}×{} vs {}×{}", a.width, a.height, b.width, b.height));
    }
    if a.width == 0 || a.height == 0 {
        return Err("images are empty".into());
    }
    let (w, h) = (a.width as u32, a.height as u32);
    let (a8, b8) = (to_rgb8(a), to_rgb8(b));
    let ssim = match (image::RgbImage::from_raw(w, h, a8.clone()), image::RgbImage::from_raw(w, h, b8.clone())) {
        (Some(x), Some(y)) => image_compare::rgb_similarity_structure(&image_compare::Algorithm::MSSIMSimple, &x, &y)
            .map(|s| s.score)
            .map_err(|e| e.to_string())?,
        _ => return Err("image buffers do not match their dimensions".into()),
    };
    let map = nv_flip::flip(
        nv_flip::FlipImageRgb8::with_data(w, h, &a8),
        nv_flip::FlipImageRgb8::with_data(w, h, &b8),
        nv_flip::DEFAULT_PIXELS_PER_DEGREE,
    );
    let flip = nv_flip::FlipPool::from_image(&map).mean() as f64;
    Ok((Scores { psnr: psnr(&a.data, &b.data), ssim, flip }, map))
}

/// The FLIP error map as a magma heat map, 8-bit RGB row-major.
pub fn heat_map(map: &nv_flip::FlipImageFloat) -> Vec<u8> {
    map.apply_color_lut(&nv_flip::magma_lut()).to_vec()
}
