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
                        let tr = Tile::at(&tile.trans, src);
                        let a = 1.0 - tr;
                        let c = [&tile.r, &tile.g, &tile.b].map(|v| Tile::at(v, src));
                        rgb[dst] = [0, 1, 2].map(|k| c[k] + tr * opt.background[k]);
                        alpha[dst] = a;
                        depth[dst] = if a > 0.0 { Tile::at(&tile.depth, src) / a } else { 0.0 };
                    }
                }
            }
        },
    );
    f
}

/// Pixels per lane group: one half of a tile row.
const LANES: usize = 8;
/// How many list entries ahead the tile loop prefetches.
const PREFETCH: usize = 24;
/// Lane groups per tile.
const GROUPS: usize = TILE * TILE / LANES;

/// Per-tile accumulators, reused across the tiles of a strip: struct-of-arrays, one group of 8
/// lanes per half tile row (group `2·row + h` holds pixels `8h..8h + 8` of that row).
struct Tile {
    trans: [[f32; LANES]; GROUPS],
    r: [[f32; LANES]; GROUPS],
    g: [[f32; LANES]; GROUPS],
    b: [[f32; LANES]; GROUPS],
    depth: [[f32; LANES]; GROUPS],
    /// One bit per pixel, per tile row: the pixel has stopped (T would fall below 1e-4).
    done: [u16; TILE],
}

impl Tile {
    fn new() -> Tile {
        let z = [[0.0; LANES]; GROUPS];
        Tile { trans: [[1.0; LANES]; GROUPS], r: z, g: z, b: z, depth: z, done: [0; TILE] }
    }

    /// Pixel `li` (row-major within the tile) of a lane array.
    fn at(v: &[[f32; LANES]; GROUPS], li: usize) -> f32 {
        v[li / LANES][li % LANES]
    }

    /// Composites `list` (front to back) over tile (tx, ty).
    fn raster(&mut self, tx: usize, ty: usize, w: usize, h: usize, list: &[u32], proj: &[Projected]) {
        raster_tile(self, tx, ty, w, h, list, proj)
    }
}

/// A cache hint for `r`'s line (no effect on results).
#[inline(always)]
fn prefetch<T>(r: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is only a hint: it reads nothing, faults on no address, and SSE (which
    // provides it) is part of the x86-64 baseline.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>((r as *const T).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = r;
}

/// ⌊v⌋ without a libm call (the x86-64 baseline has no rounding instruction), for |v| < 2³¹.
#[inline(always)]
fn floor_i(v: f32) -> i32 {
    let t = v as i32;
    t - ((t as f32) > v) as i32
}

/// eˣ for x ≤ 0 (inputs below −80 are treated as −80), the Cephes single-precision polynomial
/// (≈ 1 ulp), written without branches or libm calls so a loop over 8 lanes vectorizes.
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    let x = x.max(-80.0);
    // Round to nearest through the 1.5·2²³ magic constant (exact for |v| < 2²²).
    let fx = (x * std::f32::consts::LOG2_E + 12_582_912.0) - 12_582_912.0;
    let r = x - fx * 0.693_359_4 - fx * -2.121_944_4e-4;
    let z = r * r;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 0.166_666_65) * r + 0.5;
    let y = p * z + r + 1.0;
    y * f32::from_bits(((fx as i32 + 127) as u32) << 23)
}

/// The tile loop. Each row of a splat's footprint is solved for its exact span of pixels (a bit
/// mask); the pixels of a half row are evaluated as 8 lanes with the same formulas, thresholds
/// and early stop as a per-pixel loop, lane masks instead of branches, so the compiler emits
/// vector code. Compiled for AVX2+FMA and SSE4.1 besides the baseline and picked at run time;
/// no multiply-add is ever fused (Rust does not contract), so every version gives the same bits.
/// Each tile is composited by one thread in list order: the result does not depend on the thread
/// count.
#[multiversion::multiversion(targets("x86_64+avx2+fma", "x86_64+sse4.1"))]
fn raster_tile(tile: &mut Tile, tx: usize, ty: usize, w: usize, h: usize, list: &[u32], proj: &[Projected]) {
    *tile = Tile::new();
    let (x_lo, y_lo) = (tx * TILE, ty * TILE);
    let (x_hi, y_hi) = ((x_lo + TILE).min(w), (y_lo + TILE).min(h));
    let mut remaining = (x_hi - x_lo) * (y_hi - y_lo);
    // Columns past the image edge count as done, so a row's mask fills up.
    let outside = if x_hi - x_lo == TILE { 0 } else { !((1u16 << (x_hi - x_lo)) - 1) };
    tile.done = [outside; TILE];
    let xl = x_lo as i32;
    for (n, &k) in list.iter().enumerate() {
        if remaining == 0 {
            break;
        }
        // A tile's list is a sparse, increasing walk through the depth-sorted splats (thousands
        // apart), which the hardware prefetcher cannot follow: ask for a splat a few entries
        // ahead so its cache line is there when it is reached.
        if let Some(&ahead) = list.get(n + PREFETCH) {
            prefetch(&proj[ahead as usize]);
        }
        let g = &proj[k as usize];
        let min_power = g.min_power;
        // Inside the footprint q = a dx² + 2 b dx dy + c dy² ≤ k; per row, the span of dx where
        // that holds is solved exactly, so no pixel outside the ellipse is evaluated.
        let [ca, cb, cc] = g.conic;
        let kk = -2.0 * min_power;
        let (xa, xb) = (g.rect[0].max(x_lo as u32) as i32, g.rect[2].min(x_hi as u32) as i32);
        let (ya, yb) = (g.rect[1].max(y_lo as u32) as usize, g.rect[3].min(y_hi as u32) as usize);
        let (na, nc) = (-0.5 * ca, -0.5 * cc);
        let inv_a = 1.0 / ca;
        let (o, [cr, cg, cbl], d) = (g.opacity, g.color, g.depth);
        for py in ya..yb {
            let ly = py - y_lo;
            if tile.done[ly] == u16::MAX {
                continue;
            }
            let dy = py as f32 + 0.5 - g.mean[1];
            let disc = (cb * dy) * (cb * dy) - ca * (cc * dy * dy - kk);
            if !(disc >= 0.0) {
                continue;
            }
            let (xc, half) = (g.mean[0] - cb * dy * inv_a, disc.sqrt() * inv_a + 0.01);
            // Pixel centres (px + 0.5) within [xc − half, xc + half].
            let lo = (-floor_i((-(xc - half - 0.5)).clamp(-1e9, 1e9))).max(xa);
            let hi = (floor_i((xc + half - 0.5).clamp(-1e9, 1e9)) + 1).min(xb);
            if hi <= lo {
                continue;
            }
            // The span and the pixels still running, as tile-local bits.
            let span = ((1u32 << (hi - xl)) - 1) & !((1u32 << (lo - xl)) - 1);
            let active = span & !(tile.done[ly] as u32);
            if active == 0 {
                continue;
            }
            let cdy2 = nc * dy * dy;
            let bdy = cb * dy;
            for half8 in 0..2 {
                let bits = (active >> (LANES * half8)) & 0xFF;
                if bits == 0 {
                    continue;
                }
                let gi = 2 * ly + half8;
                let x0 = (xl + (LANES * half8) as i32) as f32 + 0.5 - g.mean[0];
                let (t, r, gg, b, dep) = (&mut tile.trans[gi], &mut tile.r[gi], &mut tile.g[gi], &mut tile.b[gi], &mut tile.depth[gi]);
                // Stops are rare (once per pixel): collected as lane flags, turned into bits
                // only when there is one.
                let mut stops = [0u32; LANES];
                for l in 0..LANES {
                    let dx = x0 + l as f32;
                    let power = na * dx * dx + cdy2 - bdy * dx;
                    let alpha = (o * exp_neg(power)).min(0.99);
                    let valid = (bits >> l) & 1 != 0 && power <= 0.0 && power >= min_power && alpha >= 1.0 / 255.0;
                    let tl = t[l];
                    let next = tl * (1.0 - alpha);
                    let stop = valid && next < 1e-4;
                    let contrib = valid && !stop;
                    let wgt = if contrib { alpha * tl } else { 0.0 };
                    r[l] += cr * wgt;
                    gg[l] += cg * wgt;
                    b[l] += cbl * wgt;
                    dep[l] += d * wgt;
                    t[l] = if contrib { next } else { tl };
                    stops[l] = stop as u32;
                }
                if stops.iter().fold(0, |a, &s| a | s) != 0 {
                    let stopped = (0..LANES).fold(0u32, |m, l| m | stops[l] << l);
                    tile.done[ly] |= (stopped << (LANES * half8)) as u16;
                    remaining -= stopped.count_ones() as usize;
                }
            }
        }
    }
}
