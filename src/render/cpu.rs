//! The CPU reference splat renderer: the standard 3DGS forward pass, tile-based, multithreaded,
//! deterministic whatever the thread count.
//!
//! Per splat (in f64): camera-space mean; cull `z ≤ near`; 3-D covariance Σ = R S Sᵀ Rᵀ;
//! EWA projection `cov2d = J W Σ Wᵀ Jᵀ` with the Jacobian's x/z, y/z clamped to ±1.3·tan(fov/2);
//! `+dilation` on the diagonal (0.3 px by default, 0 for verification); colour from SH at the
//! view direction (camera centre → mean), `max(0, 0.5 + Σ)`.
//!
//! Per pixel (centre at (i + 0.5, j + 0.5)), front to back by view depth (ties by splat index):
//! `α = min(0.99, o·exp(−½ dᵀ cov2d⁻¹ d))`, skipped when `α < 1/255`; the pixel stops before a
//! splat that would bring its transmittance `T·(1 − α)` below 1e-4; `out = Σ cᵢ αᵢ Tᵢ + T·background`.
//!
//! **Footprint.** A splat is binned to every 16×16 tile its *opacity-aware* footprint touches:
//! the ellipse where `α ≥ 1/255`, i.e. `dᵀ cov2d⁻¹ d ≤ 2 ln(255·o)` (3.33 σ for o = 1, less for
//! fainter splats; splats with `255·o ≤ 1` can never reach a pixel and are culled). The reference
//! rasterizer bins by a fixed 3 σ radius instead and then evaluates whole tiles, so near 3 σ its
//! result depends on where tile borders fall; ours is the exact sum over all contributions with
//! `α ≥ 1/255` and does not depend on tiling.
//!
//! **Numerics.** Non-finite inputs, splats on or behind the near plane, and 2-D covariances whose
//! determinant is not positive (a zero-area splat with no dilation) are culled; huge footprints
//! are clamped to the image. The output is NaN-free by construction.

use super::camera::Camera;
use crate::core::splats::Splats;
use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// Tile edge in pixels.
pub const TILE: usize = 16;

/// Renderer settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Added to the 2-D covariance diagonal, in px² (3DGS: 0.3).
    pub dilation: f32,
    pub background: [f32; 3],
    /// Near plane (camera-space z) below which splats are culled.
    pub near: f64,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { dilation: 0.3, background: [0.0; 3], near: 0.01 }
    }
}

pub use crate::core::image::Frame;

/// A splat after projection.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Projected {
    pub mean: [f32; 2],
    /// Inverse 2-D covariance (a, b, c) for `a dx² + 2 b dx dy + c dy²`.
    pub conic: [f32; 3],
    pub color: [f32; 3],
    pub opacity: f32,
    /// ln(1 / (255 o)): below this exponent α < 1/255.
    pub min_power: f32,
    pub depth: f32,
    /// Pixel box of the footprint, clamped to the image: x0, y0, x1, y1 (exclusive).
    pub rect: [u32; 4],
}

/// Projects one splat, or `None` if it cannot contribute to any pixel.
pub(crate) fn project(
    s: &Splats,
    i: usize,
    cam: &Camera,
    opt: &RenderOptions,
    centre: DVec3,
    buf: &mut Vec<[f32; 3]>,
) -> Option<Projected> {
    let o = s.opacities[i] as f32;
    if !(o * 255.0 > 1.0) {
        return None;
    }
    let p = s.positions[i].as_dvec3();
    let w2c = cam.world_to_camera;
    let t = w2c.transform_point3(p);
    if !(t.z > opt.near) || !t.is_finite() {
        return None;
    }
    let sigma = crate::core::splats::covariance(s.rotations[i], s.scales[i]);
    let w = DMat3::from_mat4(w2c);
    let sc_cam = w * sigma * w.transpose();
    let (fx, fy) = (cam.fx, cam.fy);
    let limx = 1.3 * 0.5 * cam.width as f64 / fx;
    let limy = 1.3 * 0.5 * cam.height as f64 / fy;
    let tx = (t.x / t.z).clamp(-limx, limx) * t.z;
    let ty = (t.y / t.z).clamp(-limy, limy) * t.z;
    let (z, z2) = (t.z, t.z * t.z);
    // J (2×3): rows (fx/z, 0, -fx tx/z²), (0, fy/z, -fy ty/z²).
    let j0 = DVec3::new(fx / z, 0.0, -fx * tx / z2);
    let j1 = DVec3::new(0.0, fy / z, -fy * ty / z2);
    let a = j0.dot(sc_cam * j0) + opt.dilation as f64;
    let b = j0.dot(sc_cam * j1);
    let c = j1.dot(sc_cam * j1) + opt.dilation as f64;
    let det = a * c - b * b;
    if !(det > 1e-30) || !det.is_finite() {
        return None;
    }
    let conic = [c / det, -b / det, a / det];
    // Opacity-aware footprint: α ≥ 1/255 inside dᵀΣ⁻¹d ≤ k = 2 ln(255 o), an ellipse whose
    // half-extents are exactly √(k Σxx) and √(k Σyy) (tighter than a circle of the major axis).
    let k = 2.0 * ((255.0 * o) as f64).ln();
    let (rx, ry) = ((k * a).sqrt(), (k * c).sqrt());
    let mx = fx * t.x / z + cam.cx;
    let my = fy * t.y / z + cam.cy;
    if !(rx.is_finite() && ry.is_finite() && mx.is_finite() && my.is_finite()) {
        return None;
    }
    // Pixels whose centre (px + 0.5) lies within the ellipse's bounding box.
    let (wf, hf) = (cam.width as f64, cam.height as f64);
    let x0 = (mx - rx - 0.5).ceil().clamp(0.0, wf);
    let x1 = (mx + rx - 0.5).floor().clamp(-1.0, wf - 1.0) + 1.0;
    let y0 = (my - ry - 0.5).ceil().clamp(0.0, hf);
    let y1 = (my + ry - 0.5).floor().clamp(-1.0, hf - 1.0) + 1.0;
    if x1 <= x0 || y1 <= y0 {
        return None;
    }
    let dir = (p - centre).normalize_or_zero().as_vec3();
    buf.clear();
    buf.extend_from_slice(s.sh.of(i));
    let color = crate::core::sh::eval(buf, dir.to_array());
    Some(Projected {
        mean: [mx as f32, my as f32],
        conic: conic.map(|v| v as f32),
        color,
        opacity: o,
        min_power: -(k as f32) / 2.0,
        depth: z as f32,
        rect: [x0 as u32, y0 as u32, x1 as u32, y1 as u32],
    })
}

/// Renders `s` through `cam`.
pub fn render(s: &Splats, cam: &Camera, opt: &RenderOptions) -> Frame {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let centre = cam.center();
    // Project in parallel; an indexed collect keeps splat order, so the stable filter below and
    // the (depth, index) sort key give a total order independent of the thread count.
    let projected: Vec<Option<Projected>> =
        (0..s.len()).into_par_iter().map_init(Vec::new, |buf, i| project(s, i, cam, opt, centre, buf)).collect();
    let mut order: Vec<(u32, u32)> =
        projected.iter().enumerate().filter_map(|(i, p)| p.as_ref().map(|p| (p.depth.to_bits(), i as u32))).collect();
    // Depths are positive floats, so their bit patterns sort like the values; the index breaks ties.
    order.par_sort_unstable();
    // The visible splats in compositing order: binning and rasterization then read them mostly
    // sequentially.
    let vis: Vec<Projected> = order.par_iter().filter_map(|&(_, i)| projected[i as usize]).collect();
    drop(projected);
    let (tx, ty) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let tile_range = |p: &Projected| {
        let r = p.rect;
        (r[0] as usize / TILE, (r[2] as usize - 1) / TILE, r[1] as usize / TILE, (r[3] as usize - 1) / TILE)
    };
    // Counting sort into per-tile lists; scattering in depth order keeps each list sorted.
    let mut counts = vec![0u32; tx * ty + 1];
    for p in &vis {
        let (a, b, c, d) = tile_range(p);
        for yy in c..=d {
            for xx in a..=b {
                counts[yy * tx + xx + 1] += 1;
            }
        }
    }
    for k in 1..counts.len() {
        counts[k] += counts[k - 1];
    }
    let mut cursor = counts.clone();
    let mut lists = vec![0u32; counts[tx * ty] as usize];
    for (i, p) in vis.iter().enumerate() {
        let (a, b, c, d) = tile_range(p);
        for yy in c..=d {
            for xx in a..=b {
                let t = yy * tx + xx;
                lists[cursor[t] as usize] = i as u32;
                cursor[t] += 1;
            }
        }
    }
    // Each strip of 16 rows is one task writing straight into its slice of the frame.
    let mut f = Frame { width: w, height: h, rgb: vec![[0.0; 3]; w * h], alpha: vec![0.0; w * h], depth: vec![0.0; w * h] };
    f.rgb.par_chunks_mut(w * TILE).zip(f.alpha.par_chunks_mut(w * TILE)).zip(f.depth.par_chunks_mut(w * TILE)).enumerate().for_each(
        |(row, ((rgb, alpha), depth))| {
            let mut tile = Tile::new();
            for col in 0..tx {
                let t = row * tx + col;
                let list = &lists[counts[t] as usize..counts[t + 1] as usize];
                tile.raster(col, row, w, h, list, &vis);
                let (bx, by) = (col * TILE, row * TILE);
                for ly in 0..TILE.min(h - by) {
                    for lx in 0..TILE.min(w - bx) {
                        let (src, dst) = (ly * TILE + lx, ly * w + bx + lx);
                        let tr = tile.trans[src];
                        let a = 1.0 - tr;
                        rgb[dst] = [0, 1, 2].map(|c| tile.rgb[src][c] + tr * opt.background[c]);
                        alpha[dst] = a;
                        depth[dst] = if a > 0.0 { tile.depth[src] / a } else { 0.0 };
                    }
                }
            }
        },
    );
    f
}

/// Per-tile accumulators, reused across the tiles of a strip.
struct Tile {
    trans: [f32; TILE * TILE],
    rgb: [[f32; 3]; TILE * TILE],
    depth: [f32; TILE * TILE],
    /// One bit per pixel, per tile row: the pixel has stopped (T would fall below 1e-4).
    done: [u16; TILE],
}

impl Tile {
    fn new() -> Tile {
        Tile { trans: [1.0; TILE * TILE], rgb: [[0.0; 3]; TILE * TILE], depth: [0.0; TILE * TILE], done: [0; TILE] }
    }

    /// Composites `list` (front to back) over tile (tx, ty).
    fn raster(&mut self, tx: usize, ty: usize, w: usize, h: usize, list: &[u32], proj: &[Projected]) {
        self.trans = [1.0; TILE * TILE];
        self.rgb = [[0.0; 3]; TILE * TILE];
        self.depth = [0.0; TILE * TILE];
        self.done = [0; TILE];
        let (trans, rgb, dep, done) = (&mut self.trans, &mut self.rgb, &mut self.depth, &mut self.done);
        let (x_lo, y_lo) = (tx * TILE, ty * TILE);
        let (x_hi, y_hi) = ((x_lo + TILE).min(w), (y_lo + TILE).min(h));
        let mut remaining = (x_hi - x_lo) * (y_hi - y_lo);
        // Columns past the image edge count as done, so a row's mask fills up.
        let outside = if x_hi - x_lo == TILE { 0 } else { !((1u16 << (x_hi - x_lo)) - 1) };
        *done = [outside; TILE];
        for &k in list {
            if remaining == 0 {
                break;
            }
            let g = &proj[k as usize];
            let min_power = g.min_power;
            // Inside the footprint q = a dx² + 2 b dx dy + c dy² ≤ k; per row, the span of dx where
            // that holds is solved exactly, so no pixel outside the ellipse is evaluated.
            let [ca, cb, cc] = g.conic;
            let k = -2.0 * min_power;
            let (xa, xb) = (g.rect[0].max(x_lo as u32) as usize, g.rect[2].min(x_hi as u32) as usize);
            let (ya, yb) = (g.rect[1].max(y_lo as u32) as usize, g.rect[3].min(y_hi as u32) as usize);
            for py in ya..yb {
                let dy = py as f32 + 0.5 - g.mean[1];
                let disc = (cb * dy) * (cb * dy) - ca * (cc * dy * dy - k);
                if disc < 0.0 {
                    continue;
                }
                let inv_a = 1.0 / ca;
                let (xc, half) = (g.mean[0] - cb * dy * inv_a, disc.sqrt() * inv_a + 0.01);
                let lo = ((xc - half - 0.5).ceil().max(xa as f32)) as usize;
                let hi = ((xc + half - 0.5).floor() + 1.0).min(xb as f32).max(0.0) as usize;
                let ly = py - y_lo;
                if done[ly] == u16::MAX {
                    continue;
                }
                let row = ly * TILE;
                for px in lo..hi {
                    let bit = 1u16 << (px - x_lo);
                    if done[ly] & bit != 0 {
                        continue;
                    }
                    let li = row + px - x_lo;
                    let dx = px as f32 + 0.5 - g.mean[0];
                    let power = -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy;
                    if power > 0.0 || power < min_power {
                        continue;
                    }
                    let alpha = (g.opacity * power.exp()).min(0.99);
                    if alpha < 1.0 / 255.0 {
                        continue;
                    }
                    let t = trans[li];
                    let next = t * (1.0 - alpha);
                    if next < 1e-4 {
                        done[ly] |= bit;
                        remaining -= 1;
                        continue;
                    }
                    let wgt = alpha * t;
                    for c in 0..3 {
                        rgb[li][c] += g.color[c] * wgt;
                    }
                    dep[li] += g.depth * wgt;
                    trans[li] = next;
                }
            }
        }
    }
}
