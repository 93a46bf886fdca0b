//! Texturize: a capture of a surface patch → a multi-layer Gaussian texture (paper Sec. 3.1).
//!
//! Steps, each reported in [`TexturizeReport`]:
//! 1. **Frame.** Fit the patch plane and its up direction ([`crate::frame::fit`]; `--up`
//!    overrides).
//! 2. **Region.** Keep the largest square that is densely covered: bin the splats' opacity mass
//!    on a grid sized so that an average cell holds ~16 splats (4–64 cells a side), call a cell
//!    covered when its mass is at least a quarter of the median non-empty cell's, and take the
//!    largest square whose cells are at least 90 % covered (summed-area table; the most covered
//!    position on ties, then the first in row-major order).
//! 3. **Texture space.** Map the region's square to [0, 1]² and heights to z, in the same unit:
//!    `t = R (p − o) / side`, with R the frame rotation. Rotations become `R·q`, scales
//!    `s / side`, and SH coefficients are rotated by R ([`crate::core::sh::ShRotation`]), not copied.
//! 4. **Floaters and haze.** Over the square, the structure's height band is where the sorted
//!    heights run without an empty gap wider than their interquartile range ([`structure_band`]).
//!    Splats above it are *floaters* (dropped by default, `--floaters keep` keeps them); splats
//!    below it are *haze* (kept, pulled into the bottom layer). Neither sets the thickness.
//! 5. **Thickness.** L spans the opacity-weighted 0.3rd to 99.5th height percentiles of the
//!    band's splats (or `--thickness`, in the capture's units); z = 0 is the 0.3rd percentile.
//!    The oblique views see the patch's underside at its edges: pulling the bottom 1 % up into
//!    the bottom layer, as earlier versions did, cost lawn E's 240° view 2.4 dB (29.2 against
//!    31.6), and D, F and G 0.3–1.5 dB.
//! 6. **Resolution and layers** (`auto`): res = 0.6·√n rounded to a
//!    multiple of 8, layers = 2·L·res.
//! 7. **Splitting.** A splat over the scale limit 3 / max(H, W, N) (eq. 5) by at most
//!    [`assign::SPLIT_REACH`]× is replaced by a grid of children at the limit that keeps its
//!    mean, covariance and optical depth ([`assign::split_large`]); larger ones are clamped
//!    (step 10). Measured at the default sizes against clamping everything: +3 dB on lod2's top
//!    view, +1–2 dB on D and G, within ±0.5 dB on lawn A. (Earlier versions split every
//!    over-limit splat into rows; a splat 10× over the limit then became a row of separate dots,
//!    which is why that scored below clamping.)
//! 8. **Assignment.** Each splat's own texel is that of its (x, y), in layer `⌊z / (L/N)⌋`
//!    (clamped to 0..N−1). Splats with opacity below 1/255 are dropped first. Splats claim
//!    texels in order of visibility (opacity × largest cross-section; split children after
//!    every other splat); one whose texel is taken moves to the free one of its 26 neighbours
//!    whose cube is nearest (within one texel diagonal), its mean clamped into that cube; a
//!    child that finds none is left out rather than merged into real structure. Measured on the
//!    15 cm lawn at 128²×4, relocation lifts the top view from 18 to ~25 dB against merging every
//!    collision.
//! 9. **Merging.** Splats that still share a texel become one Gaussian by moment matching: weights
//!    `wₖ = oₖ·Vₖ` (opacity × volume, V = sₓ s_y s_z), mean `μ = Σ wₖ μₖ / Σ wₖ`, covariance
//!    `Σ = Σ wₖ (Σₖ + (μₖ − μ)(μₖ − μ)ᵀ) / Σ wₖ`, colour the w-weighted mean of the SH
//!    coefficients, and opacity chosen to keep the opacity-weighted volume,
//!    `o = min(1, Σ oₖ Vₖ / V)`. Volume weights make the merged Gaussian cover the space its
//!    parts covered; opacity alone would let a faint large splat shrink to its opaque
//!    neighbour's size and leave holes.
//! 10. **Constraints.** Offsets are clamped into the texel cube (eq. 4) and each scale to
//!     3 / max(H, W, N) (eq. 5); empty texels get opacity 0.
//!
//! Accuracy is measured, not assumed: [`evaluate`] renders the texture and what it models (the
//! capture cropped to the same square, floaters dropped) with the same renderer and cameras,
//! and says per view how much of the error each step causes ([`Causes`]).

pub mod assign;
pub mod curved;
pub mod decompose;

use crate::core::sh::ShRotation;
use crate::core::splats::Splats;
use crate::core::texture::GaussianTexture;
use crate::error::TexturizeError;
use crate::frame::{self, PatchFrame, Up};
use crate::render::{self, camera, Camera, RenderOptions};
use glam::{DQuat, DVec3, Vec3};
use serde::Serialize;

/// How thick the texture is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Thickness {
    /// From the height percentiles (step 5).
    Auto,
    /// In the capture's units.
    World(f64),
}

impl std::str::FromStr for Thickness {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "auto" {
            return Ok(Thickness::Auto);
        }
        match s.parse::<f64>() {
            Ok(v) if v > 0.0 && v.is_finite() => Ok(Thickness::World(v)),
            _ => Err(format!("'{s}' is not a thickness (auto or a positive number in the capture's units)")),
        }
    }
}

/// A size that is either given or chosen from the data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Size {
    Auto,
    Fixed(usize),
}

impl std::str::FromStr for Size {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "auto" {
            return Ok(Size::Auto);
        }
        s.parse::<usize>().ok().filter(|&v| v > 0).map(Size::Fixed).ok_or_else(|| format!("'{s}' is not auto or a positive integer"))
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct TexturizeOptions {
    /// Texels per side (H = W).
    pub res: Size,
    /// N.
    pub layers: Size,
    pub thickness: Thickness,
    pub up: Up,
    pub floaters: Floaters,
}

impl Default for TexturizeOptions {
    fn default() -> Self {
        TexturizeOptions { res: Size::Auto, layers: Size::Auto, thickness: Thickness::Auto, up: Up::Auto, floaters: Floaters::Drop }
    }
}

/// The default resolution: `round8(0.6 · √(n / a))` for the n splats the texture models over the
/// fraction `a` of the unit square they cover (1 for a flat patch, the UV area for a mesh's atlas), at most the
/// resolution at which 98 % of them can still be split within the scale limit
/// ([`assign::SPLIT_REACH`] × 3/res) and within 8..=1024. Why a count and not the scale limit
/// alone: the two errors a texel grid makes pull opposite ways — a coarse grid leaves several
/// splats to one texel (relocated or merged), a fine one clamps or splits more of them (eq. 5) —
/// and measured on seven captures (lawn A, D, E, F, G and the sunflower tiles lod2 and lod4,
/// from 489 to 36,000 splats) the best resolution lies at 0.5–0.8 √n on every one, where the
/// scale rule of earlier versions (98 % under 3/res) ranged from 0.7× to 1.0× of it.
/// **Layers**: round(2 · L · res), cells half as tall as wide (1..=64): splats crowd in the
/// canopy's few millimetres, and halving the cell height there halves the collisions at no cost
/// to the scale limit (3 / max(H, W, N) is unchanged while N ≤ res). Measured at the default
/// resolution, cubic cells score 1.5–4.5 dB lower on lod2, D and G.
fn auto_size(largest: &mut [f64], thickness: f64, area: f64, res: Size, layers: Size) -> (usize, usize) {
    let res = match res {
        Size::Fixed(r) => r,
        Size::Auto => {
            largest.sort_by(f64::total_cmp);
            let s98 = largest.get(((largest.len().max(1) - 1) as f64 * 0.98) as usize).copied().unwrap_or(1.0 / 64.0).max(1e-6);
            let by_scale = 3.0 * assign::SPLIT_REACH / s98;
            let by_count = 0.6 * (largest.len() as f64 / area.clamp(1e-6, 1.0)).sqrt();
            ((by_scale.min(by_count) / 8.0).round() as usize * 8).clamp(8, 1024)
        }
    };
    let layers = match layers {
        Size::Fixed(n) => n,
        Size::Auto => ((2.0 * thickness * res as f64).round() as usize).clamp(1, 64),
    };
    (res, layers)
}

/// The map from capture space to texture space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureFrame {
    pub frame: PatchFrame,
    /// Texture origin in frame coordinates (corner of the square, base height).
    pub origin: DVec3,
    /// Side of the square in capture units.
    pub side: f64,
    /// Top of the structure's height band in texture units ([`structure_band`]): splats above
    /// it are floaters. Infinite when nothing lies above the structure.
    pub ceiling: f64,
    /// Bottom of the band: splats below it are haze.
    pub floor: f64,
}

impl TextureFrame {
    pub fn to_texture(&self, p: Vec3) -> DVec3 {
        (self.frame.to_local(p) - self.origin) / self.side
    }
}

/// What texturize did.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TexturizeReport {
    /// Chosen (or given) texels per side and layer count.
    pub res: usize,
    pub layers: usize,
    pub input_splats: usize,
    pub up: [f64; 3],
    /// Side of the kept square, in the capture's units.
    pub region_size: f64,
    pub region_fraction_of_bounds: f64,
    pub in_region: usize,
    pub dropped_outside_region: usize,
    pub dropped_transparent: usize,
    /// Splats over the square above the structure's height band (step 4), transparent ones
    /// included; dropped unless [`Floaters::Keep`] (transparent ones always are).
    pub floaters: usize,
    pub floaters_dropped: bool,
    /// Splats below the band: kept (pulled into the bottom layer), but they do not set the
    /// thickness.
    pub haze: usize,
    /// Thickness L in the capture's units and in texture units.
    pub thickness_world: f64,
    pub thickness: f32,
    pub occupied_texels: usize,
    /// Splats over the scale limit split into children (step 7), the children they became, and
    /// the children left out for want of a free texel.
    pub split: usize,
    pub split_children: usize,
    pub dropped_children: usize,
    /// Splats that were merged into another one's texel.
    pub merged: usize,
    /// Splats moved to a free neighbouring texel (their own was taken); each moves by at most
    /// one texel diagonal.
    pub relocated: usize,
    /// Texels whose offset was clamped into the texel cube (besides the relocated ones, which
    /// are clamped into their new cube by construction).
    pub clamped_offsets: usize,
    /// Texels with at least one scale clamped to the limit.
    pub clamped_scales: usize,
    /// Splats above or below the layer stack, pulled into the top or bottom layer.
    pub outside_thickness: usize,
}

/// What to do with floaters (splats over the square, above the structure's height band).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Floaters {
    /// Leave them out: a texture tiles, and a blob hovering over one spot of the capture would
    /// hover over every tile.
    #[default]
    Drop,
    /// Keep them, pulled into the top layer with their scales clamped.
    Keep,
}

impl std::str::FromStr for Floaters {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "drop" => Ok(Floaters::Drop),
            "keep" => Ok(Floaters::Keep),
            _ => Err(format!("'{s}' is not drop or keep")),
        }
    }
}

fn square_region(local: &[DVec3], weights: &[f64]) -> (f64, f64, f64, f64) {
    // Robust bounds in the plane.
    let q = |axis: usize, f: f64| {
        let mut v: Vec<f64> = local.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * f).round() as usize]
    };
    let (u0, u1, v0, v1) = (q(0, 0.005), q(0, 0.995), q(1, 0.005), q(1, 0.995));
    let extent = (u1 - u0).max(v1 - v0).max(1e-12);
    let g = ((local.len() as f64 / 16.0).sqrt().round() as usize).clamp(4, 64);
    let cell = extent / g as f64;
    let (gu, gv) = ((((u1 - u0) / cell).ceil() as usize).clamp(1, g), (((v1 - v0) / cell).ceil() as usize).clamp(1, g));
    let mut mass = vec![0.0f64; gu * gv];
    for (p, &w) in local.iter().zip(weights) {
        let (i, j) = (((p.y - v0) / cell).floor(), ((p.x - u0) / cell).floor());
        if i >= 0.0 && j >= 0.0 && (i as usize) < gv && (j as usize) < gu {
            mass[i as usize * gu + j as usize] += w;
        }
    }
    let mut nonempty: Vec<f64> = mass.iter().copied().filter(|&m| m > 0.0).collect();
    nonempty.sort_by(f64::total_cmp);
    let median = nonempty.get(nonempty.len() / 2).copied().unwrap_or(0.0);
    let covered: Vec<u32> = mass.iter().map(|&m| (m > 0.0 && m >= 0.25 * median) as u32).collect();
    // Summed-area table of covered cells; the largest square (scanning sides downwards) whose
    // cells are at least 90 % covered wins, the most covered position on ties.
    let mut sat = vec![0u32; (gu + 1) * (gv + 1)];
    for i in 0..gv {
        for j in 0..gu {
            sat[(i + 1) * (gu + 1) + j + 1] =
                covered[i * gu + j] + sat[i * (gu + 1) + j + 1] + sat[(i + 1) * (gu + 1) + j] - sat[i * (gu + 1) + j];
        }
    }
    let count = |i: usize, j: usize, k: usize| {
        sat[(i + k) * (gu + 1) + j + k] + sat[i * (gu + 1) + j] - sat[i * (gu + 1) + j + k] - sat[(i + k) * (gu + 1) + j]
    };
    let (mut best, mut at) = (1usize, (0usize, 0usize));
    'sides: for k in (1..=gu.min(gv)).rev() {
        let mut top: Option<(u32, usize, usize)> = None;
        for i in 0..=gv - k {
            for j in 0..=gu - k {
                let c = count(i, j, k);
                if c as f64 >= 0.9 * (k * k) as f64 && top.is_none_or(|t| c > t.0) {
                    top = Some((c, i, j));
                }
            }
        }
        if let Some((_, i, j)) = top {
            best = k;
            at = (i, j);
            break 'sides;
        }
    }
    let side = best as f64 * cell;
    (u0 + at.1 as f64 * cell, v0 + at.0 as f64 * cell, side, side / extent)
}

/// The height band `(floor, ceiling)` of the structure, from `(height, opacity)` pairs: walking
/// out from the opacity-weighted median through the sorted heights, the band ends where the next
/// splat lies more than one interquartile range (opacity-weighted, of all the heights) beyond
/// the last one. A floater is cut off from the structure by empty height: on lawn E its nine
/// floaters sit 6–9 cm above grass whose IQR is 4 mm. Grass tips and the haze under a canopy
/// thin out gradually, so the band keeps them. (A density threshold per height bin was the
/// alternative; it depends on the bin width, an empty gap does not.) Infinite bounds where
/// nothing lies beyond the gap.
pub fn structure_band(hw: &[(f64, f64)]) -> (f64, f64) {
    let mut v: Vec<(f64, f64)> = hw.iter().copied().filter(|p| p.0.is_finite()).collect();
    if v.len() < 2 {
        return (f64::NEG_INFINITY, f64::INFINITY);
    }
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    let q = |f| frame::weighted_quantile_sorted(&v, f);
    let iqr = q(0.75) - q(0.25);
    let gap = if iqr > 0.0 { iqr } else { return (f64::NEG_INFINITY, f64::INFINITY) };
    let med = q(0.5);
    let m = v.partition_point(|p| p.0 < med).min(v.len() - 1);
    let mut hi = m;
    while hi + 1 < v.len() && v[hi + 1].0 - v[hi].0 <= gap {
        hi += 1;
    }
    let mut lo = m;
    while lo > 0 && v[lo].0 - v[lo - 1].0 <= gap {
        lo -= 1;
    }
    let ceiling = if hi + 1 < v.len() { (v[hi].0 + v[hi + 1].0) * 0.5 } else { f64::INFINITY };
    let floor = if lo > 0 { (v[lo].0 + v[lo - 1].0) * 0.5 } else { f64::NEG_INFINITY };
    (floor, ceiling)
}

/// Fits the texture frame of a capture (steps 1–4 and the base of step 5); also returns the
/// thickness in capture units and the square's fraction of the capture's extent.
pub fn texture_frame(s: &Splats, opt: &TexturizeOptions) -> (TextureFrame, f64, f64) {
    let fr = frame::fit(s, opt.up);
    let local: Vec<DVec3> = s.positions.iter().map(|p| fr.to_local(*p)).collect();
    let w: Vec<f64> = s.opacities.clone();
    let (u0, v0, side, frac) = square_region(&local, &w);
    let inside: Vec<(f64, f64)> = local
        .iter()
        .zip(&w)
        .filter(|(p, _)| p.x >= u0 && p.x < u0 + side && p.y >= v0 && p.y < v0 + side)
        .map(|(p, &wi)| (p.z, wi.max(1e-9)))
        .collect();
    let (floor, ceiling) = structure_band(&inside);
    let mut band: Vec<(f64, f64)> = inside.iter().copied().filter(|p| p.0 >= floor && p.0 <= ceiling).collect();
    band.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (h0, h1) = (frame::weighted_quantile_sorted(&band, 0.003), frame::weighted_quantile_sorted(&band, 0.995));
    let thickness = match opt.thickness {
        Thickness::Auto => (h1 - h0).max(side * 1e-3),
        Thickness::World(t) => t,
    };
    let side = side.max(1e-300);
    let tf = TextureFrame { frame: fr, origin: DVec3::new(u0, v0, h0), side, ceiling: (ceiling - h0) / side, floor: (floor - h0) / side };
    (tf, thickness, frac)
}

/// All of `s` mapped into texture space (positions, rotations, scales, SH), unfiltered.
pub fn to_texture_space(s: &Splats, tf: &TextureFrame) -> Splats {
    let r = tf.frame.rotation();
    let rq = DQuat::from_mat3(&r);
    let shr = ShRotation::new(r);
    let mut out = s.clone();
    let per = s.sh.per_splat();
    for i in 0..s.len() {
        out.positions[i] = tf.to_texture(s.positions[i]).as_vec3();
        out.rotations[i] = (rq * s.rotations[i].as_dquat()).normalize().as_quat();
        out.scales[i] = s.scales[i] / tf.side;
        shr.apply(&mut out.sh.coeffs[i * per..(i + 1) * per]);
    }
    out.normals = s.normals.as_ref().map(|n| n.iter().map(|v| (r * v.as_dvec3()).as_vec3()).collect());
    out
}

fn over_square(p: Vec3) -> bool {
    (0.0..1.0).contains(&p.x) && (0.0..1.0).contains(&p.y)
}

/// A texturized capture: the texture, what was done, and the splats (in texture space) it was
/// measured against.
pub struct Texturized {
    pub texture: GaussianTexture,
    pub report: TexturizeReport,
    /// The flat patch's frame (`None` for a capture texturized through a mesh).
    pub frame: Option<TextureFrame>,
    /// How a capture was mapped through a mesh (`None` for a flat patch).
    pub mesh: Option<curved::MeshMapping>,
    /// What the texture models: the splats over the square that are neither transparent nor
    /// dropped floaters (texture space).
    pub reference: Splats,
    /// The dropped floaters over the square (texture space).
    pub floaters: Splats,
    /// Splats whose centre lies outside the square but whose footprint (3σ) reaches into it:
    /// what the crop cuts off (texture space).
    pub border: Splats,
    prepared: assign::Prepared,
}

/// Builds the texture (steps 1–10).
pub fn texturize(s: &Splats, opt: &TexturizeOptions) -> Result<Texturized, TexturizeError> {
    if s.is_empty() {
        return Err(TexturizeError::Empty);
    }
    let (tf, thickness_world, frac) = texture_frame(s, opt);
    let ts = to_texture_space(s, &tf);
    let l_tex = (thickness_world / tf.side) as f32;
    let rep = TexturizeReport {
        input_splats: s.len(),
        up: tf.frame.n.to_array(),
        region_size: tf.side,
        region_fraction_of_bounds: frac,
        thickness_world,
        thickness: l_tex,
        ..Default::default()
    };
    let over: Vec<bool> = ts.positions.iter().map(|p| over_square(*p)).collect();
    let mut t = build(&ts, &over, true, (tf.floor, tf.ceiling), 1.0, rep, opt)?;
    t.frame = Some(tf);
    Ok(t)
}

/// Steps 4 and 6–10 for splats already in texture space: `over[i]` says whether splat i is
/// texturized (over the square, or mapped onto the mesh), `band` is the structure's height band
/// and `area` the fraction of the unit square the splats cover.
fn build(
    ts: &Splats,
    over: &[bool],
    measure_border: bool,
    band: (f64, f64),
    area: f64,
    mut rep: TexturizeReport,
    opt: &TexturizeOptions,
) -> Result<Texturized, TexturizeError> {
    rep.floaters_dropped = opt.floaters == Floaters::Drop;
    let (floor, ceiling) = band;
    let (mut keep, mut floaters, mut border) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..ts.len() {
        let p = ts.positions[i];
        if !over[i] {
            rep.dropped_outside_region += 1;
            let reach = 3.0 * ts.scales[i].max_element() as f32;
            if measure_border && p.x > -reach && p.x < 1.0 + reach && p.y > -reach && p.y < 1.0 + reach && ts.opacities[i] >= 1.0 / 255.0 {
                border.push(i);
            }
            continue;
        }
        rep.in_region += 1;
        let z = p.z as f64;
        let floater = z > ceiling;
        rep.floaters += floater as usize;
        rep.haze += (z < floor) as usize;
        if ts.opacities[i] < 1.0 / 255.0 {
            rep.dropped_transparent += 1;
        } else if floater && opt.floaters == Floaters::Drop {
            floaters.push(i);
        } else {
            keep.push(i);
        }
    }
    let reference = ts.select(&keep);
    let mut largest: Vec<f64> = reference.scales.iter().map(|s| s.max_element()).collect();
    let (res, n) = auto_size(&mut largest, rep.thickness as f64, area, opt.res, opt.layers);
    if res == 0 || res > 4096 || n == 0 || n > 64 {
        return Err(TexturizeError::Size { layers: n, res });
    }
    (rep.res, rep.layers) = (res, n);
    let mut tex = GaussianTexture::empty(n, res, res, rep.thickness, ts.sh.degree);
    let prepared = assign::split_large(&reference, tex.scale_limit() as f64);
    let st = assign::assign(&prepared, &mut tex, true);
    rep.split = prepared.split;
    rep.split_children = prepared.children;
    rep.dropped_children = st.dropped_children;
    rep.occupied_texels = st.occupied;
    rep.merged = st.merged;
    rep.relocated = st.relocated;
    rep.clamped_offsets = st.clamped_offsets;
    rep.clamped_scales = st.clamped_scales;
    rep.outside_thickness = st.outside_thickness;
    Ok(Texturized {
        texture: tex,
        report: rep,
        frame: None,
        mesh: None,
        reference,
        floaters: ts.select(&floaters),
        border: ts.select(&border),
        prepared,
    })
}

/// The four views accuracy is measured from, in texture space: straight down, and three
/// oblique views at 45° elevation (azimuths 0°, 120°, 240°).
pub fn evaluation_cameras(thickness: f32, size: u32) -> Vec<(String, Camera)> {
    let fr = PatchFrame { origin: DVec3::ZERO, u: DVec3::X, v: DVec3::Y, n: DVec3::Z };
    let b = camera::LocalBounds { min: DVec3::ZERO, max: DVec3::new(1.0, 1.0, thickness as f64) };
    let mut v = vec![("top".to_string(), camera::top(&fr, &b, size, size))];
    for az in [0.0, 120.0, 240.0] {
        v.push((format!("oblique_{az:.0}"), camera::orbit(&fr, &b, az, 45.0, None, size, size)));
    }
    v
}

/// What limits one view's accuracy: each figure is the PSNR (dB) of the view with *only* that
/// step's change against without it, so the lowest names the option to change. They are not
/// additive: the final clamp can hide a placement error (a huge splat moved is worse than a
/// clamped one moved), so the total may lie above `placement`.
#[derive(Clone, Debug, Serialize)]
pub struct Causes {
    /// The scale limit (eq. 5) as applied: the reference with over-limit splats split (or,
    /// beyond [`assign::SPLIT_REACH`], clamped), before any texel assignment. Low: a lower
    /// `--res` clamps less.
    pub scale_limit: f64,
    /// One Gaussian per texel: the texture (without the final clamp) against that split
    /// reference — relocations, merges, offset clamps, children left out, the layer stack.
    /// Low: a higher `--res` or `--layers` gives splats more texels.
    pub placement: f64,
    /// The dropped floaters: the capture with them against without (`None` when there are none).
    /// Low: `--floaters keep`, if they belong to the material.
    pub floaters: Option<f64>,
    /// What the crop cuts off at the square's edge: the reference with the outside splats that
    /// reach into the square against without (`None` when there are none).
    pub crop: Option<f64>,
}

/// One evaluation view.
pub struct ViewScore {
    pub name: String,
    /// The texture against the reference ([`Texturized::reference`]).
    pub psnr: f64,
    pub reference: render::Frame,
    pub texture: render::Frame,
    pub causes: Causes,
}

impl ViewScore {
    /// |reference − texture| per channel, ×4 (a 25 % error is white), for seeing where the error is.
    pub fn difference(&self) -> render::Frame {
        let mut d = self.texture.clone();
        for (o, r) in d.rgb.iter_mut().zip(&self.reference.rgb) {
            *o = [0, 1, 2].map(|c| ((o[c].clamp(0.0, 1.0) - r[c].clamp(0.0, 1.0)).abs() * 4.0).min(1.0));
        }
        d.alpha.iter_mut().for_each(|a| *a = 1.0);
        d
    }
}

/// Scores `t`'s texture against the capture it came from, per view, with what limits each.
pub fn evaluate(t: &Texturized, size: u32) -> Vec<ViewScore> {
    let opt = RenderOptions::default();
    let ours = t.texture.to_splats();
    let split = &t.prepared.splats;
    let mut unclamped =
        GaussianTexture::empty(t.texture.layers, t.texture.height, t.texture.width, t.texture.thickness, t.prepared.splats.sh.degree);
    assign::assign(&t.prepared, &mut unclamped, false);
    let unclamped = unclamped.to_splats();
    let with = |extra: &Splats| {
        let mut all = t.reference.clone();
        all.append(extra);
        all
    };
    let floaters = (!t.floaters.is_empty()).then(|| with(&t.floaters));
    let border = (!t.border.is_empty()).then(|| with(&t.border));
    let psnr = |a: &render::Frame, b: &render::Frame| render::compare::psnr(&a.rgb, &b.rgb);
    evaluation_cameras(t.texture.thickness, size)
        .into_iter()
        .map(|(name, cam)| {
            let reference = render::render(&t.reference, &cam, &opt);
            // A relightable texture shows under its own light, shaded towards this camera.
            let texture = render::render(&render::shaded_or(&ours, t.texture.appearance.light(), &cam), &cam, &opt);
            let split_view = render::render(split, &cam, &opt);
            let causes = Causes {
                scale_limit: psnr(&reference, &split_view),
                placement: psnr(&split_view, &render::render(&unclamped, &cam, &opt)),
                floaters: floaters.as_ref().map(|f| psnr(&render::render(f, &cam, &opt), &reference)),
                crop: border.as_ref().map(|b| psnr(&render::render(b, &cam, &opt), &reference)),
            };
            ViewScore { name, psnr: psnr(&reference, &texture), reference, texture, causes }
        })
        .collect()
}

/// PSNR per evaluation view of a relit texture's renders (`relit`, from [`evaluate`]: under its own
/// light, shaded towards each camera) against `sh`, the SH texture it was decomposed from, on the
/// same cameras: what the decomposition costs on its own.
pub fn against_sh(sh: &GaussianTexture, relit: &[ViewScore]) -> Vec<(String, f64)> {
    let opt = RenderOptions::default();
    let a = sh.to_splats();
    let size = relit.first().map_or(0, |v| v.texture.width) as u32;
    evaluation_cameras(sh.thickness, size)
        .into_iter()
        .zip(relit)
        .map(|((name, cam), v)| (name, render::compare::psnr(&render::render(&a, &cam, &opt).rgb, &v.texture.rgb)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_band_ends_at_an_empty_gap() {
        // A dense layer 0..1 (IQR 0.5) with a thin tail below and three floaters at 5..6.
        let mut hw: Vec<(f64, f64)> = (0..1000).map(|k| (k as f64 / 1000.0, 1.0)).collect();
        hw.extend((0..20).map(|k| (-0.1 * k as f64, 0.2)));
        hw.extend([(5.0, 1.0), (5.5, 1.0), (6.0, 1.0)]);
        let (lo, hi) = structure_band(&hw);
        assert_eq!(lo, f64::NEG_INFINITY);
        assert!(hi > 1.0 && hi < 5.0, "{hi}");
        assert_eq!(structure_band(&[(0.0, 1.0)]), (f64::NEG_INFINITY, f64::INFINITY));
    }

    #[test]
    fn square_region_finds_the_dense_block() {
        // A dense 10×10 block with a sparse tail to the right.
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                pts.push(DVec3::new(j as f64 * 0.25, i as f64 * 0.25, 0.0));
            }
        }
        for k in 0..40 {
            pts.push(DVec3::new(10.0 + k as f64, 5.0, 0.0));
        }
        let w = vec![1.0; pts.len()];
        let (u0, _, side, frac) = square_region(&pts, &w);
        // The block is 10 wide; the grid's cells are ~4 wide, so the square is 2–3 cells.
        assert!(side > 8.0 && side < 12.5, "side {side}");
        assert!(u0 < 1.0 && u0 + side < 13.0 && frac < 0.5, "u0 {u0}, fraction {frac}");
    }
}
