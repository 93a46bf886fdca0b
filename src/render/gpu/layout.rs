//! Rust twins of the structs in `shaders/common.wgsl`, `shaders/blit.wgsl`, `shaders/live.wgsl` and `shaders/shade.wgsl`: the one
//! description of what the host uploads. `#[repr(C)]` with only 4-byte scalars and 16-byte
//! aligned groups, so the C layout equals WGSL's uniform/storage layout; the test
//! `wgsl_layouts_match` parses the shaders with naga and compares every member offset and size.

use bytemuck::{Pod, Zeroable};

/// Per-frame camera and image settings (`Frame` in WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct FrameUniform {
    /// World (shifted by the scene origin) → OpenCV camera, column-major.
    pub view: [[f32; 4]; 4],
    pub centre: [f32; 4],
    /// fx, fy, cx, cy.
    pub focal: [f32; 4],
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
    pub count: u32,
    pub sh_dim: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub lim_x: f32,
    pub lim_y: f32,
    pub near: f32,
    pub dilation: f32,
    pub background: [f32; 4],
}

/// Parameters of the run-time path's synthesis and mapping (`Live` in `shaders/live.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct LiveUniform {
    pub ex_w: u32,
    pub ex_h: u32,
    pub layers: u32,
    pub per: u32,
    /// 1: repeat; 2: autocovariance lags; 4: variance-preserving; 8: every non-anchor vertex
    /// draws a uniform offset.
    pub flags: u32,
    pub seed: u32,
    pub n_lags: u32,
    pub texels: u32,
    pub lag_max: u32,
    pub random_below: u32,
    pub groups_x: u32,
    pub _pad0: u32,
    pub patch_size: f32,
    pub sharpness: f32,
    pub om: f32,
    pub min_opacity: f32,
    pub unit: f32,
    pub half_x: f32,
    pub half_y: f32,
    pub half_z: f32,
    pub limit: f32,
    pub res: f32,
    pub layer_height: f32,
    pub _pad1: f32,
}

/// A projected splat (`Projected` in WGSL; the GPU twin of `render::cpu::Projected`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ProjectedGpu {
    pub mean: [f32; 2],
    pub opacity: f32,
    pub min_power: f32,
    pub conic_depth: [f32; 4],
    pub color: [f32; 4],
    pub rect: [u32; 4],
}

/// Parameters of one scan or sort dispatch (`Pass` in WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct PassUniform {
    pub n: u32,
    pub shift: u32,
    pub blocks: u32,
    pub _pad: u32,
}

impl PassUniform {
    /// A plain pass over `n` elements (no digit shift, no block count).
    pub fn over(n: u32) -> PassUniform {
        PassUniform { n, shift: 0, blocks: 0, _pad: 0 }
    }
}

/// The viewer's presentation settings (`Blit` in WGSL).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct BlitUniform {
    pub width: u32,
    pub height: u32,
    pub srgb_surface: u32,
    pub text_len: u32,
    /// Glyph codes of the overlay text, four per element (see `GLYPHS` in blit.wgsl).
    pub text: [[u32; 4]; 8],
}

impl BlitUniform {
    /// Longest overlay text.
    pub const MAX_TEXT: usize = 32;

    /// Encodes `s` for the overlay font: digits, '.', ' ', '/' and the letters S P L A T M F
    /// (case-insensitive); anything else becomes a space.
    pub fn set_text(&mut self, s: &str) {
        self.text = [[11; 4]; 8];
        let mut n = 0;
        for ch in s.chars().take(Self::MAX_TEXT) {
            let code = match ch.to_ascii_uppercase() {
                d @ '0'..='9' => d as u32 - '0' as u32,
                '.' => 10,
                'S' => 12,
                'P' => 13,
                'L' => 14,
                'A' => 15,
                'T' => 16,
                'M' => 17,
                'F' => 18,
                '/' => 19,
                _ => 11,
            };
            self.text[n / 4][n % 4] = code;
            n += 1;
        }
        self.text_len = n as u32;
    }
}

/// The shading pass's settings (`Shade` in `shaders/shade.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct ShadeUniform {
    /// Camera centre in the scene's shifted frame (w unused).
    pub eye: [f32; 4],
    pub count: u32,
    /// 1: the values are latents to decode.
    pub latent: u32,
    pub sh_dim: u32,
    pub layers: u32,
    /// Per decoder layer: rows, columns, first weight's offset, unused.
    pub dims: [[u32; 4]; 4],
    /// The light's 9 RGB coefficients (w unused).
    pub light: [[f32; 4]; 9],
}

/// A struct's WGSL name, size in bytes, and (member name, offset) in order.
pub type StructLayout = (&'static str, usize, Vec<(&'static str, usize)>);

/// The layout of every shared struct, for the layout test.
pub fn described() -> Vec<StructLayout> {
    use std::mem::{offset_of, size_of};
    macro_rules! members {
        ($t:ty; $($f:ident),*) => { vec![$((stringify!($f), offset_of!($t, $f))),*] };
    }
    vec![
        (
            "Frame",
            size_of::<FrameUniform>(),
            members!(FrameUniform; view, centre, focal, width, height, tiles_x, tiles_y, count, sh_dim, _pad0, _pad1,
                lim_x, lim_y, near, dilation, background),
        ),
        ("Projected", size_of::<ProjectedGpu>(), members!(ProjectedGpu; mean, opacity, min_power, conic_depth, color, rect)),
        ("Pass", size_of::<PassUniform>(), members!(PassUniform; n, shift, blocks, _pad)),
        ("Shade", size_of::<ShadeUniform>(), members!(ShadeUniform; eye, count, latent, sh_dim, layers, dims, light)),
        ("Blit", size_of::<BlitUniform>(), members!(BlitUniform; width, height, srgb_surface, text_len, text)),
        (
            "Live",
            size_of::<LiveUniform>(),
            members!(LiveUniform; ex_w, ex_h, layers, per, flags, seed, n_lags, texels, lag_max, random_below, groups_x, _pad0,
                patch_size, sharpness, om, min_opacity, unit, half_x, half_y, half_z, limit, res, layer_height, _pad1),
        ),
    ]
}
