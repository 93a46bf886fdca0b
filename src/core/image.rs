//! A rendered image as the renderers produce it and the image formats store it.

/// A rendered frame: linear-as-stored (display-referred) RGB, coverage alpha (1 − T) and the
/// alpha-weighted mean view depth (0 where nothing was hit).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<[f32; 3]>,
    pub alpha: Vec<f32>,
    pub depth: Vec<f32>,
}

/// An RGB image with values in [0, 1] (PNG) or as stored (EXR).
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[f32; 3]>,
}

/// Places `tiles` (all `tile`×`tile` RGB frames) into a grid of `cols` columns.
pub fn contact_sheet(tiles: &[Option<Frame>], cols: usize, tile: usize) -> Frame {
    let rows = tiles.len().div_ceil(cols);
    let gap = 4;
    let (w, h) = (cols * (tile + gap) + gap, rows * (tile + gap) + gap);
    let mut out = Frame { width: w, height: h, rgb: vec![[0.25; 3]; w * h], alpha: vec![1.0; w * h], depth: vec![0.0; w * h] };
    for (k, t) in tiles.iter().enumerate() {
        let Some(t) = t else { continue };
        let (ox, oy) = (gap + (k % cols) * (tile + gap), gap + (k / cols) * (tile + gap));
        for y in 0..tile.min(t.height) {
            for x in 0..tile.min(t.width) {
                out.rgb[(oy + y) * w + ox + x] = t.rgb[y * t.width + x];
            }
        }
    }
    out
}
