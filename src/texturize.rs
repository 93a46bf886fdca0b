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
//! 4. **Thickness.** L spans the opacity-weighted 1st to 99.5th height percentiles of the
//!    region's splats (or `--thickness`, in the capture's units); z = 0 is the 1st percentile.
//!    The top is trimmed less than the bottom because the canopy is what the cameras saw; the
//!    haze below it matters less (measured: top view +0.3 dB over 1 %/99 % on the lawn).
//!
//! 4b. **Resolution** (`--res auto`): the largest multiple of 8 at which 98 % of the splats fit
//!    the scale limit 3/res (eq. 5), at most 2·√(splats) and within 8..=1024; the scale limit,
//!    not the splat count, is what bounds accuracy on real captures (the lawn peaks near 128, the
//!    sparse sunflower tile near 16–24). **Layers** (`--layers auto`): round(L · res), so that
//!    texel cells are roughly cubes, within 1..=32.
//! 5. **Assignment.** Each splat's own texel is that of its (x, y), in layer `⌊z / (L/N)⌋`
//!    (clamped to 0..N−1). Splats with opacity below 1/255 are dropped first. Splats claim
//!    texels in order of visibility (opacity × largest cross-section); one whose texel is taken
//!    moves to the free one of its 26 neighbours whose cube is nearest (within one texel
//!    diagonal), its mean clamped into that cube. Measured on the 15 cm lawn at 128²×4, this
//!    lifts the top view from 18 to ~25 dB against merging every collision.
//! 6. **Merging.** Splats that still share a texel become one Gaussian by moment matching: weights
//!    `wₖ = oₖ·Vₖ` (opacity × volume, V = sₓ s_y s_z), mean `μ = Σ wₖ μₖ / Σ wₖ`, covariance
//!    `Σ = Σ wₖ (Σₖ + (μₖ − μ)(μₖ − μ)ᵀ) / Σ wₖ`, colour the w-weighted mean of the SH
//!    coefficients, and opacity chosen to keep the opacity-weighted volume,
//!    `o = min(1, Σ oₖ Vₖ / V)`. Volume weights make the merged Gaussian cover the space its
//!    parts covered; opacity alone would let a faint large splat shrink to its opaque
//!    neighbour's size and leave holes.
//! 7. **Constraints.** Offsets are clamped into the texel cube (eq. 4) and each scale to
//!    3 / max(H, W, N) (eq. 5); empty texels get opacity 0. (Splitting over-large splats into
//!    rows of smaller ones instead of clamping them was tried and measured: on the 15 cm lawn
//!    it scored 0.3 dB *below* clamping at 128² × 8 and 128² × 12, so gtex clamps.)
//!
//! Accuracy is measured, not assumed: [`evaluate`] renders the texture and the capture
//! (cropped to the same square) with the same renderer and cameras.

use crate::core::convention::sh_coeffs;
use crate::core::sh::ShRotation;
use crate::core::splats::{covariance, Sh, Splats};
use crate::core::texture::{Appearance, GaussianTexture};
use crate::error::TexturizeError;
use crate::frame::{self, PatchFrame, Up};
use crate::render::{self, camera, Camera, RenderOptions};
use glam::{DMat3, DQuat, DVec3, Quat, Vec3};
use serde::Serialize;

/// How thick the texture is.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Thickness {
    /// From the height percentiles (step 4).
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
}

impl Default for TexturizeOptions {
    fn default() -> Self {
        TexturizeOptions { res: Size::Auto, layers: Size::Auto, thickness: Thickness::Auto, up: Up::Auto }
    }
}

/// Chooses the resolution and layer count (step 4b) for splats already in texture space.
fn auto_size(ts: &Splats, thickness: f64, res: Size, layers: Size) -> (usize, usize) {
    let mut largest: Vec<f64> = (0..ts.len())
        .filter(|&i| (0.0..1.0).contains(&ts.positions[i].x) && (0.0..1.0).contains(&ts.positions[i].y) && ts.opacities[i] >= 1.0 / 255.0)
        .map(|i| ts.scales[i].max_element())
        .collect();
    let res = match res {
        Size::Fixed(r) => r,
        Size::Auto => {
            largest.sort_by(f64::total_cmp);
            let s98 = largest.get(((largest.len().max(1) - 1) as f64 * 0.98) as usize).copied().unwrap_or(1.0 / 64.0).max(1e-6);
            let by_scale = 3.0 / s98;
            let by_count = 2.0 * (largest.len() as f64).sqrt();
            (((by_scale.min(by_count) / 8.0).floor() as usize) * 8).clamp(8, 1024)
        }
    };
    let layers = match layers {
        Size::Fixed(n) => n,
        Size::Auto => ((thickness * res as f64).round() as usize).clamp(1, 32),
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
    /// Thickness L in the capture's units and in texture units.
    pub thickness_world: f64,
    pub thickness: f32,
    pub occupied_texels: usize,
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

/// Fits the texture frame of a capture (steps 1–2 and the base of step 4).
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
    let h0 = frame::weighted_quantile(inside.clone(), 0.01);
    let h1 = frame::weighted_quantile(inside, 0.995);
    let thickness = match opt.thickness {
        Thickness::Auto => (h1 - h0).max(side * 1e-3),
        Thickness::World(t) => t,
    };
    (TextureFrame { frame: fr, origin: DVec3::new(u0, v0, h0), side }, thickness, frac)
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

/// Only the splats whose centre lies over the unit square (texture space).
pub fn crop_unit_square(s: &Splats) -> Splats {
    let keep: Vec<usize> =
        (0..s.len()).filter(|&i| (0.0..1.0).contains(&s.positions[i].x) && (0.0..1.0).contains(&s.positions[i].y)).collect();
    s.select(&keep)
}

/// Rotation and scales of a covariance (scales = √eigenvalues, a proper rotation).
fn decompose(c: DMat3) -> (Quat, DVec3) {
    let a = nalgebra::Matrix3::from_fn(|r, k| c.col(k)[r]);
    let e = nalgebra::SymmetricEigen::new(a);
    let col = |k: usize| DVec3::new(e.eigenvectors[(0, k)], e.eigenvectors[(1, k)], e.eigenvectors[(2, k)]);
    let (x, y) = (col(0), col(1));
    let z = x.cross(y);
    let r = DMat3::from_cols(x, y, z);
    let s = DVec3::new(e.eigenvalues[0].max(0.0).sqrt(), e.eigenvalues[1].max(0.0).sqrt(), e.eigenvalues[2].max(0.0).sqrt());
    (DQuat::from_mat3(&r).normalize().as_quat(), s)
}

/// Builds the texture (steps 1–7).
pub fn texturize(s: &Splats, opt: &TexturizeOptions) -> Result<(GaussianTexture, TexturizeReport, TextureFrame), TexturizeError> {
    if s.is_empty() {
        return Err(TexturizeError::Empty);
    }
    let (tf, thickness_world, frac) = texture_frame(s, opt);
    let ts = to_texture_space(s, &tf);
    let l_tex = (thickness_world / tf.side) as f32;
    let (res, n) = auto_size(&ts, l_tex as f64, opt.res, opt.layers);
    if res == 0 || res > 4096 || n == 0 || n > 64 {
        return Err(TexturizeError::Size { layers: n, res });
    }
    let mut tex = GaussianTexture::empty(n, res, res, l_tex, s.sh.degree);
    let mut rep = TexturizeReport {
        res,
        layers: n,
        input_splats: s.len(),
        up: tf.frame.n.to_array(),
        region_size: tf.side,
        region_fraction_of_bounds: frac,
        thickness_world,
        thickness: l_tex,
        ..Default::default()
    };
    // Assign splats to texels, most visible first (opacity × largest cross-section, ties by
    // index). A splat whose own texel is taken moves to the free neighbouring texel (of the 26)
    // whose cube it is nearest to, if it is within one texel diagonal of it; only when none is
    // free does it merge into its own texel.
    let layer_h = l_tex as f64 / n as f64;
    let size = DVec3::new(1.0 / res as f64, 1.0 / res as f64, layer_h);
    let mut order: Vec<(f64, u32)> = Vec::with_capacity(ts.len());
    let mut home: Vec<[usize; 3]> = vec![[0; 3]; ts.len()];
    for i in 0..ts.len() {
        let p = ts.positions[i].as_dvec3();
        if !(p.x >= 0.0 && p.x < 1.0 && p.y >= 0.0 && p.y < 1.0) {
            rep.dropped_outside_region += 1;
            continue;
        }
        rep.in_region += 1;
        if ts.opacities[i] < 1.0 / 255.0 {
            rep.dropped_transparent += 1;
            continue;
        }
        let lf = (p.z / layer_h).floor();
        if lf < 0.0 || lf >= n as f64 {
            rep.outside_thickness += 1;
        }
        let l = (lf.max(0.0) as usize).min(n - 1);
        home[i] = [l, ((p.y * res as f64) as usize).min(res - 1), ((p.x * res as f64) as usize).min(res - 1)];
        let sc = ts.scales[i];
        let cross = (sc.x * sc.y).max(sc.y * sc.z).max(sc.x * sc.z);
        order.push((ts.opacities[i] * cross, i as u32));
    }
    order.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); tex.texel_count()];
    let max_shift = size.length();
    for &(_, i) in &order {
        let [l, r, c] = home[i as usize];
        let own = tex.index(l, r, c);
        if cells[own].is_empty() {
            cells[own].push(i);
            continue;
        }
        let p = ts.positions[i as usize].as_dvec3();
        let mut best: Option<(f64, usize)> = None;
        for dl in -1i64..=1 {
            for dr in -1i64..=1 {
                for dc in -1i64..=1 {
                    let (nl, nr, nc) = (l as i64 + dl, r as i64 + dr, c as i64 + dc);
                    if (dl, dr, dc) == (0, 0, 0) || nl < 0 || nr < 0 || nc < 0 || nl >= n as i64 || nr >= res as i64 || nc >= res as i64 {
                        continue;
                    }
                    let t = tex.index(nl as usize, nr as usize, nc as usize);
                    if !cells[t].is_empty() {
                        continue;
                    }
                    let centre = tex.texel_center(nl as usize, nr as usize, nc as usize).as_dvec3();
                    let shift = ((p - centre).abs() - size * 0.5).max(DVec3::ZERO).length();
                    if shift <= max_shift && best.is_none_or(|b| shift < b.0) {
                        best = Some((shift, t));
                    }
                }
            }
        }
        match best {
            Some((_, t)) => {
                cells[t].push(i);
                rep.relocated += 1;
            }
            None => cells[own].push(i),
        }
    }
    let per = sh_coeffs(s.sh.degree);
    let half = tex.texel_extent().as_dvec3() * 0.5;
    let smax = tex.scale_limit() as f64;
    let mut coeffs = vec![[0.0f32; 3]; tex.texel_count() * per];
    for (idx, members) in cells.iter().enumerate() {
        if members.is_empty() {
            continue;
        }
        rep.occupied_texels += 1;
        rep.merged += members.len() - 1;
        let (mean, rot, scale, opacity, colour): (DVec3, Quat, DVec3, f64, Vec<[f32; 3]>) = if members.len() == 1 {
            let i = members[0] as usize;
            (ts.positions[i].as_dvec3(), ts.rotations[i], ts.scales[i], ts.opacities[i], ts.sh.of(i).to_vec())
        } else {
            let w: Vec<f64> =
                members.iter().map(|&i| ts.opacities[i as usize] * ts.scales[i as usize].element_product().max(1e-300)).collect();
            let sw: f64 = w.iter().sum();
            let mean = members.iter().zip(&w).fold(DVec3::ZERO, |a, (&i, &wi)| a + ts.positions[i as usize].as_dvec3() * wi) / sw;
            let mut cov = DMat3::ZERO;
            let mut mass = 0.0;
            let mut colour = vec![[0.0f64; 3]; per];
            for (&i, &wi) in members.iter().zip(&w) {
                let i = i as usize;
                let d = ts.positions[i].as_dvec3() - mean;
                let outer = DMat3::from_cols(d * d.x, d * d.y, d * d.z);
                cov += (covariance(ts.rotations[i], ts.scales[i]) + outer) * (wi / sw);
                mass += ts.opacities[i] * ts.scales[i].element_product();
                for (k, c) in ts.sh.of(i).iter().enumerate() {
                    for ch in 0..3 {
                        colour[k][ch] += c[ch] as f64 * wi / sw;
                    }
                }
            }
            let (rot, scale) = decompose(cov);
            let vol = scale.element_product().max(1e-300);
            (mean, rot, scale, (mass / vol).min(1.0), colour.iter().map(|c| c.map(|v| v as f32)).collect())
        };
        let (l, i, j) = tex.coords(idx);
        let centre = tex.texel_center(l, i, j).as_dvec3();
        let d = mean - centre;
        let dc = d.clamp(-half, half);
        if dc != d && members.len() == 1 && home[members[0] as usize] == [l, i, j] {
            rep.clamped_offsets += 1;
        }
        let sc = scale.min(DVec3::splat(smax));
        if sc != scale {
            rep.clamped_scales += 1;
        }
        tex.offsets[idx] = dc.as_vec3();
        tex.scales[idx] = sc.as_vec3();
        tex.rotations[idx] = rot.normalize();
        tex.opacities[idx] = opacity as f32;
        coeffs[idx * per..(idx + 1) * per].copy_from_slice(&colour);
    }
    tex.appearance = Appearance::Sh(Sh { degree: s.sh.degree, coeffs });
    Ok((tex, rep, tf))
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

/// PSNR of the texture's renders against the capture's (cropped to the same square), per view.
pub fn evaluate(capture: &Splats, tf: &TextureFrame, tex: &GaussianTexture, size: u32) -> Vec<(String, f64, render::Frame, render::Frame)> {
    let reference = crop_unit_square(&to_texture_space(capture, tf));
    let ours = tex.to_splats();
    let opt = RenderOptions::default();
    evaluation_cameras(tex.thickness, size)
        .into_iter()
        .map(|(name, cam)| {
            let a = render::render(&reference, &cam, &opt);
            let b = render::render(&ours, &cam, &opt);
            let p = render::compare::psnr(&a.rgb, &b.rgb);
            (name, p, a, b)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moment_matching_keeps_a_single_gaussian() {
        let q = Quat::from_rotation_z(0.4) * Quat::from_rotation_x(0.2);
        let s = DVec3::new(0.3, 0.1, 0.02);
        let (q2, s2) = decompose(covariance(q, s));
        let (c1, c2) = (covariance(q, s), covariance(q2, s2));
        assert!((c1 - c2).to_cols_array().iter().all(|v| v.abs() < 1e-9));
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
