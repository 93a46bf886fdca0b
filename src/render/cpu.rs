//! The CPU reference splat renderer: the standard 3DGS forward pass, tile-based, multithreaded,
//! deterministic whatever the thread count.
//!
//! Per splat (in f64): camera-space mean; cull `z ≤ near`; 3-D covariance Σ = R S Sᵀ Rᵀ;
//! EWA projection `cov2d = J W Σ Wᵀ Jᵀ` (evaluated as `(J W R S)(J W R S)ᵀ`) with the Jacobian's
//! x/z, y/z clamped to ±1.3·tan(fov/2); `+dilation` on the diagonal (0.3 px by default, 0 for
//! verification); colour from SH at the view direction (camera centre → mean), `max(0, 0.5 + Σ)`.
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
//! **Client matching.** [`Client::Three`] replaces these rules by three.js r187's (`gtex render
//! --match three`), so a render shows what a three.js page shows; see its docs.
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
    /// Whose splat rasterization to reproduce.
    pub client: Client,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { dilation: 0.3, background: [0.0; 3], near: 0.01, client: Client::Reference }
    }
}

/// Whose rasterization rules a render follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Client {
    /// The 3DGS reference (module docs).
    #[default]
    Reference,
    /// three.js r187's `GaussianSplat` (`examples/jsm/objects/GaussianSplat.js`), so `gtex render
    /// --match three` shows what a three.js page shows: base colour and opacity stored as bytes
    /// (`Uint8ClampedArray`: clamped, rounded half to even), higher SH bands as bytes `x·128 + 128`
    /// read back as `(v − 128)/128`; the view-dependent colour clamped to [0, 1]; no Jacobian clamp,
    /// centres beyond ±1.4 in NDC culled; the 0.3 px² dilation (`dilation` is ignored) with
    /// opacity scaled by `√(det Σ / det(Σ + 0.3 I))`; the kernel cut at 2 σ (`dᵀΣ⁻¹d > 4`), with no
    /// 0.99 cap and no 1/255 floor on α.
    Three,
    /// [`Client::Three`] without its colour clamp (and without the byte clamp of the base colour):
    /// what three.js would show if it kept colours above 1, the reference `--viewer-safe` is
    /// measured against.
    ThreeUnclamped,
}

/// three.js's dilation (`KERNEL_2D_SIZE`).
const THREE_DILATION: f64 = 0.3;

/// A value in [0, 1] as a `Uint8ClampedArray` stores it (×255, clamped, ties to even), read back.
fn three_byte(v: f32) -> f32 {
    (v * 255.0).clamp(0.0, 255.0).round_ties_even() / 255.0
}

/// An SH coefficient above degree 0 as three.js packs it (`x·128 + 128` into a clamped byte), read back.
fn three_sh_byte(v: f32) -> f32 {
    ((v * 128.0 + 128.0).clamp(0.0, 255.0).round_ties_even() - 128.0) / 128.0
}

/// The colour three.js r187 gives a splat seen along `d` (see [`Client::Three`]); `clamp: false`
/// for [`Client::ThreeUnclamped`].
fn three_color(coeffs: &[[f32; 3]], d: [f32; 3], clamp: bool) -> [f32; 3] {
    let mut b = [0.0f32; 16];
    crate::core::sh::basis_f32(d, &mut b);
    let c0 = crate::core::sh::C0 as f32;
    let byte = |v: f32| if clamp { three_byte(v) } else { (v * 255.0).round_ties_even() / 255.0 };
    let mut c = coeffs.first().map_or([0.5; 3], |dc| dc.map(|v| byte(0.5 + c0 * v)));
    for (k, co) in coeffs.iter().enumerate().skip(1) {
        for ch in 0..3 {
            c[ch] += b[k] * three_sh_byte(co[ch]);
        }
    }
    if clamp {
        c.map(|v| v.clamp(0.0, 1.0))
    } else {
        c.map(|v| v.max(0.0))
    }
}

pub use crate::core::image::Frame;

/// A splat after projection. Aligned to one 64-byte cache line: the tile loop reads the
/// projected array at random, so each read is a miss, and a splat straddling two lines would
/// cost two misses (the prefetch fetches one line).
#[derive(Clone, Copy, Debug)]
#[repr(C, align(64))]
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
    /// The cap on α: 0.99 for the reference (whose α < 1/255 are skipped), 1 for three.js (no floor).
    pub max_alpha: f32,
}

impl Projected {
    /// The stand-in for a splat that reaches no pixel (an empty rect).
    const CULLED: Projected = Projected {
        mean: [0.0; 2],
        conic: [0.0; 3],
        color: [0.0; 3],
        opacity: 0.0,
        min_power: 0.0,
        depth: 0.0,
        rect: [0; 4],
        max_alpha: 0.0,
    };

    fn is_culled(&self) -> bool {
        self.rect[2] <= self.rect[0]
    }
}

/// Projects one splat, or `None` if it cannot contribute to any pixel.
pub(crate) fn project(s: &Splats, i: usize, cam: &Camera, opt: &RenderOptions, centre: DVec3) -> Option<Projected> {
    if opt.client != Client::Reference {
        return project_three(s, i, cam, opt, centre);
    }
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
    let (fx, fy) = (cam.fx, cam.fy);
    let limx = 1.3 * 0.5 * cam.width as f64 / fx;
    let limy = 1.3 * 0.5 * cam.height as f64 / fy;
    let tx = (t.x / t.z).clamp(-limx, limx) * t.z;
    let ty = (t.y / t.z).clamp(-limy, limy) * t.z;
    let z = t.z;
    let (a0, b, c0) = cov2d(s, i, cam, z, tx, ty);
    let a = a0 + opt.dilation as f64;
    let c = c0 + opt.dilation as f64;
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
    let rect = pixel_box(mx, my, rx, ry, cam)?;
    let dir = (p - centre).normalize_or_zero().as_vec3();
    let color = crate::core::sh::eval(s.sh.of(i), dir.to_array());
    Some(Projected {
        mean: [mx as f32, my as f32],
        conic: conic.map(|v| v as f32),
        color,
        opacity: o,
        min_power: -(k as f32) / 2.0,
        depth: z as f32,
        rect,
        max_alpha: 0.99,
    })
}

/// The EWA 2-D covariance (a, b, c) of splat `i` at camera depth `z`, undilated, the Jacobian
/// taken at (`tx`, `ty`, z) (the clamped or the true camera-space x, y). Σ = R S Sᵀ Rᵀ, so
/// J W Σ Wᵀ Jᵀ = (J M)(J M)ᵀ with M = W R S: two dot-product rows instead of four 3×3 products, and
/// positive semi-definite by construction.
fn cov2d(s: &Splats, i: usize, cam: &Camera, z: f64, tx: f64, ty: f64) -> (f64, f64, f64) {
    let m = DMat3::from_mat4(cam.world_to_camera) * DMat3::from_quat(s.rotations[i].as_dquat()) * DMat3::from_diagonal(s.scales[i]);
    let mt = m.transpose();
    let (fx, fy, z2) = (cam.fx, cam.fy, z * z);
    // J (2×3): rows (fx/z, 0, -fx tx/z²), (0, fy/z, -fy ty/z²).
    let j0 = DVec3::new(fx / z, 0.0, -fx * tx / z2);
    let j1 = DVec3::new(0.0, fy / z, -fy * ty / z2);
    let (t0, t1) = (mt * j0, mt * j1);
    (t0.dot(t0), t0.dot(t1), t1.dot(t1))
}

/// The pixels whose centre (px + 0.5) lies within the box of half-extents (`rx`, `ry`) around
/// (`mx`, `my`), clamped to the image: x0, y0, x1, y1 (exclusive); `None` when there are none.
fn pixel_box(mx: f64, my: f64, rx: f64, ry: f64, cam: &Camera) -> Option<[u32; 4]> {
    let (wf, hf) = (cam.width as f64, cam.height as f64);
    let x0 = (mx - rx - 0.5).ceil().clamp(0.0, wf);
    let x1 = (mx + rx - 0.5).floor().clamp(-1.0, wf - 1.0) + 1.0;
    let y0 = (my - ry - 0.5).ceil().clamp(0.0, hf);
    let y1 = (my + ry - 0.5).floor().clamp(-1.0, hf - 1.0) + 1.0;
    (x1 > x0 && y1 > y0).then_some([x0 as u32, y0 as u32, x1 as u32, y1 as u32])
}

/// [`project`] by three.js r187's rules ([`Client::Three`]).
fn project_three(s: &Splats, i: usize, cam: &Camera, opt: &RenderOptions, centre: DVec3) -> Option<Projected> {
    let o = three_byte(s.opacities[i] as f32);
    let p = s.positions[i].as_dvec3();
    let t = cam.world_to_camera.transform_point3(p);
    if !(t.z > opt.near) || !t.is_finite() {
        return None;
    }
    let (fx, fy) = (cam.fx, cam.fy);
    let mx = fx * t.x / t.z + cam.cx;
    let my = fy * t.y / t.z + cam.cy;
    // three.js culls a centre outside ±1.4 of clip space (NDC).
    let (wf, hf) = (cam.width as f64, cam.height as f64);
    if !((2.0 * mx / wf - 1.0).abs() <= 1.4 && (2.0 * my / hf - 1.0).abs() <= 1.4) {
        return None;
    }
    // No Jacobian clamp in three.js.
    let z = t.z;
    let (a0, b, c0) = cov2d(s, i, cam, z, t.x, t.y);
    let (a, c) = (a0 + THREE_DILATION, c0 + THREE_DILATION);
    let det = a * c - b * b;
    if !(det > 1e-30) || !det.is_finite() {
        return None;
    }
    let opacity = (o as f64 * ((a0 * c0 - b * b) / det).max(0.0).sqrt()) as f32;
    if !(opacity > 0.0) {
        return None;
    }
    // The quad reaches 2 σ along each principal axis: dᵀΣ⁻¹d ≤ 4, half-extents √(4 Σxx), √(4 Σyy).
    let (rx, ry) = ((4.0 * a).sqrt(), (4.0 * c).sqrt());
    if !(rx.is_finite() && ry.is_finite() && mx.is_finite() && my.is_finite()) {
        return None;
    }
    let rect = pixel_box(mx, my, rx, ry, cam)?;
    let dir = (p - centre).normalize_or_zero().as_vec3();
    Some(Projected {
        mean: [mx as f32, my as f32],
        conic: [c / det, -b / det, a / det].map(|v| v as f32),
        color: three_color(s.sh.of(i), dir.to_array(), opt.client == Client::Three),
        opacity,
        min_power: -2.0,
        depth: z as f32,
        rect,
        max_alpha: 1.0,
    })
}

/// Renders `s` through `cam`.
pub fn render(s: &Splats, cam: &Camera, opt: &RenderOptions) -> Frame {
    render_over(s, cam, opt, None)
}

/// Renders `s` through `cam` over an opaque base mesh ([`super::mesh::rasterize`], made with the
/// same camera), as splat clients composite it: a splat whose view depth is beyond the surface at
/// a pixel does not reach that pixel, and the surface's colour takes the place of the background
/// behind the splats that do (alpha 1, depth the surface's where the splats leave transmittance).
pub fn render_over(s: &Splats, cam: &Camera, opt: &RenderOptions, base: Option<&super::mesh::MeshLayer>) -> Frame {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let base = base.filter(|l| l.width == w && l.height == h);
    let centre = cam.center();
    let mut laps = crate::core::timing::Laps::new("cpu render");
    // Project in parallel into an array in splat order; culled splats keep an empty rect. The
    // tile loop reads this array at random, so it asks for huge pages (fewer TLB misses).
    let mut projected: Vec<Projected> = Vec::with_capacity(s.len());
    crate::core::memory::advise_huge_pages(&mut projected);
    (0..s.len()).into_par_iter().map(|i| project(s, i, cam, opt, centre).unwrap_or(Projected::CULLED)).collect_into_vec(&mut projected);
    laps.lap("project");
    // Sort keys: depth bits above, splat index below. Depths are positive floats, so their bit
    // patterns sort like the values; the index breaks ties: a total order, whatever the thread
    // count.
    let mut order: Vec<u64> = projected
        .par_iter()
        .enumerate()
        .filter(|(_, p)| !p.is_culled())
        .map(|(i, p)| (p.depth.to_bits() as u64) << 32 | i as u64)
        .collect();
    order.par_sort_unstable();
    laps.lap("sort");
    let (tx, ty) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let (counts, lists) = bin(&order, &projected, tx, ty);
    drop(order);
    laps.lap("bin");
    // Each strip of 16 rows is one task writing straight into its slice of the frame.
    let mut f = Frame { width: w, height: h, rgb: vec![[0.0; 3]; w * h], alpha: vec![0.0; w * h], depth: vec![0.0; w * h] };
    f.rgb.par_chunks_mut(w * TILE).zip(f.alpha.par_chunks_mut(w * TILE)).zip(f.depth.par_chunks_mut(w * TILE)).enumerate().for_each(
        |(row, ((rgb, alpha), depth))| {
            let mut tile = Tile::new();
            for col in 0..tx {
                let t = row * tx + col;
                let list = &lists[counts[t] as usize..counts[t + 1] as usize];
                tile.raster(col, row, w, h, list, &projected, base.map(|l| l.depth.as_slice()));
                let (bx, by) = (col * TILE, row * TILE);
                for ly in 0..TILE.min(h - by) {
                    for lx in 0..TILE.min(w - bx) {
                        let (src, dst) = (ly * TILE + lx, ly * w + bx + lx);
                        let tr = Tile::at(&tile.trans, src);
                        let a = 1.0 - tr;
                        let c = [&tile.r, &tile.g, &tile.b].map(|v| Tile::at(v, src));
                        let d = Tile::at(&tile.depth, src);
                        let pixel = (row * TILE + ly) * w + bx + lx;
                        match base.filter(|l| l.depth[pixel].is_finite()) {
                            Some(l) => {
                                rgb[dst] = [0, 1, 2].map(|k| c[k] + tr * l.rgb[pixel][k]);
                                alpha[dst] = 1.0;
                                depth[dst] = d + tr * l.depth[pixel];
                            }
                            None => {
                                rgb[dst] = [0, 1, 2].map(|k| c[k] + tr * opt.background[k]);
                                alpha[dst] = a;
                                depth[dst] = if a > 0.0 { d / a } else { 0.0 };
                            }
                        }
                    }
                }
            }
        },
    );
    laps.lap("raster");
    f
}

/// Per-tile lists of splat indices, each in compositing order: `lists[counts[t]..counts[t + 1]]`
/// for tile `t` (row-major). A counting sort of `order` (depth-sorted) into the tiles each
/// footprint touches, in parallel over chunks of `order`: each chunk writes its entries after
/// those of the chunks before it, so every list comes out in `order`'s order, whatever the
/// chunking.
fn bin(order: &[u64], proj: &[Projected], tx: usize, ty: usize) -> (Vec<u32>, Vec<u32>) {
    // Each splat's tile range, gathered once in order (one random read per splat) so both passes
    // below read sequentially.
    let ranges: Vec<[u32; 4]> = order
        .par_iter()
        .map(|&k| {
            let r = proj[k as u32 as usize].rect;
            [r[0] / TILE as u32, (r[2] - 1) / TILE as u32, r[1] / TILE as u32, (r[3] - 1) / TILE as u32]
        })
        .collect();
    let tiles = |r: &[u32; 4]| {
        let [a, b, c, d] = r.map(|v| v as usize);
        (c..=d).flat_map(move |yy| (a..=b).map(move |xx| yy * tx + xx))
    };
    let n = tx * ty;
    let chunk = order.len().div_ceil(rayon::current_num_threads() * 4).max(4096);
    let per_chunk: Vec<Vec<u32>> = ranges
        .par_chunks(chunk)
        .map(|c| {
            let mut k = vec![0u32; n];
            for r in c {
                tiles(r).for_each(|t| k[t] += 1);
            }
            k
        })
        .collect();
    // Cut the lists into one slice per (tile, chunk), in that order: chunk j fills its slice of
    // each tile after the slices of chunks 0..j.
    let mut counts = vec![0u32; n + 1];
    for t in 0..n {
        counts[t + 1] = counts[t] + per_chunk.iter().map(|k| k[t]).sum::<u32>();
    }
    let mut lists = vec![0u32; counts[n] as usize];
    let mut slices: Vec<Vec<&mut [u32]>> = per_chunk.iter().map(|_| Vec::with_capacity(n)).collect();
    let mut rest = lists.as_mut_slice();
    for t in 0..n {
        for (k, sl) in per_chunk.iter().zip(slices.iter_mut()) {
            let (head, tail) = rest.split_at_mut(k[t] as usize);
            sl.push(head);
            rest = tail;
        }
    }
    order.par_chunks(chunk).zip(ranges.par_chunks(chunk)).zip(slices.par_iter_mut()).for_each(|((c, rs), sl)| {
        for (&k, r) in c.iter().zip(rs) {
            tiles(r).for_each(|t| {
                let (first, tail) = std::mem::take(&mut sl[t]).split_first_mut().expect("counted above");
                *first = k as u32;
                sl[t] = tail;
            });
        }
    });
    drop(slices);
    (counts, lists)
}

/// How many list entries ahead the tile loop prefetches.
const PREFETCH: usize = 24;

/// One tile row of a per-pixel quantity.
type Row = [f32; TILE];

/// Per-tile accumulators, reused across the tiles of a strip: struct-of-arrays, one row of 16
/// lanes per tile row, so a row (or one half of it) is one vector.
struct Tile {
    trans: [Row; TILE],
    r: [Row; TILE],
    g: [Row; TILE],
    b: [Row; TILE],
    depth: [Row; TILE],
    /// One bit per pixel, per tile row: the pixel has stopped (T would fall below 1e-4).
    done: [u16; TILE],
}

impl Tile {
    fn new() -> Tile {
        let z = [[0.0; TILE]; TILE];
        Tile { trans: [[1.0; TILE]; TILE], r: z, g: z, b: z, depth: z, done: [0; TILE] }
    }

    /// Pixel `li` (row-major within the tile) of a lane array.
    fn at(v: &[Row; TILE], li: usize) -> f32 {
        v[li / TILE][li % TILE]
    }

    /// Composites `list` (front to back) over tile (tx, ty), each splat hidden where `occluder`
    /// (the frame's surface depth, row-major) is nearer than it.
    fn raster(&mut self, tx: usize, ty: usize, w: usize, h: usize, list: &[u32], proj: &[Projected], occluder: Option<&[f32]>) {
        raster_tile(self, tx, ty, w, h, list, proj, occluder)
    }
}

/// What the lane kernel needs of one splat on one row.
struct RowSplat {
    /// −a/2, the row's −c dy²/2 and b dy: the exponent is `na dx² + cdy2 − bdy dx`.
    na: f32,
    cdy2: f32,
    bdy: f32,
    min_power: f32,
    opacity: f32,
    color: [f32; 3],
    depth: f32,
    /// The cap on α and the α below which a splat is skipped at a pixel.
    max_alpha: f32,
    min_alpha: f32,
}

/// Composites one splat over `N` consecutive pixels of a tile row (`x0` = the first pixel
/// centre's dx; `bits` = which of them are in the span and still running), with the per-pixel
/// loop's formulas, thresholds and early stop, lane masks instead of branches, so it compiles to
/// vector code. Returns the bits of the pixels that stopped.
#[inline(always)]
fn composite<const N: usize>(t: &mut [f32; N], acc: [&mut [f32; N]; 4], x0: f32, bits: u32, s: &RowSplat) -> u32 {
    let [r, g, b, dep] = acc;
    // Stops are rare (once per pixel): collected as lane flags, turned into bits only when
    // there is one.
    let mut stops = [0u32; N];
    for l in 0..N {
        let dx = x0 + l as f32;
        let power = s.na * dx * dx + s.cdy2 - s.bdy * dx;
        let alpha = (s.opacity * exp_neg(power)).min(s.max_alpha);
        let valid = (bits >> l) & 1 != 0 && power <= 0.0 && power >= s.min_power && alpha >= s.min_alpha;
        let tl = t[l];
        let next = tl * (1.0 - alpha);
        let stop = valid && next < 1e-4;
        let contrib = valid && !stop;
        let wgt = if contrib { alpha * tl } else { 0.0 };
        r[l] += s.color[0] * wgt;
        g[l] += s.color[1] * wgt;
        b[l] += s.color[2] * wgt;
        dep[l] += s.depth * wgt;
        t[l] = if contrib { next } else { tl };
        stops[l] = stop as u32;
    }
    if stops.iter().fold(0, |a, &s| a | s) == 0 {
        return 0;
    }
    (0..N).fold(0u32, |m, l| m | stops[l] << l)
}

/// The `N` lanes of `row` from `at`.
#[inline(always)]
fn lanes<const N: usize>(row: &mut Row, at: usize) -> &mut [f32; N] {
    (&mut row[at..at + N]).try_into().expect("within the row")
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

/// eˣ for x ≤ 0 (inputs below −80 are treated as −80), the Cephes single-precision polynomial
/// (≈ 1 ulp), written without branches or libm calls so a loop over lanes vectorizes.
#[inline(always)]
fn exp_neg(x: f32) -> f32 {
    const MAGIC: f32 = 12_582_912.0;
    let x = x.max(-80.0);
    // Round to nearest through the 1.5·2²³ magic constant (exact for |v| < 2²²): the sum's low
    // mantissa bits then hold the integer itself, read with integer ops that vectorize (an
    // `as i32` conversion saturates and is emitted lane by lane).
    let t = x * std::f32::consts::LOG2_E + MAGIC;
    let n = t.to_bits() as i32 - MAGIC.to_bits() as i32;
    let fx = t - MAGIC;
    let r = x - fx * 0.693_359_4 - fx * -2.121_944_4e-4;
    let z = r * r;
    let p = ((((1.987_569_1e-4 * r + 1.398_199_9e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 0.166_666_65) * r + 0.5;
    let y = p * z + r + 1.0;
    y * f32::from_bits(((n + 127) as u32) << 23)
}

/// The tile loop. Each row of a splat's footprint is solved for its exact span of pixels (a bit
/// mask, all 16 rows at once); the span's pixels are evaluated as one 16-lane row, or 8 lanes
/// when it lies in one half, with the same formulas, thresholds and early stop as a per-pixel
/// loop, lane masks instead of branches, so the compiler emits vector code. Compiled for
/// AVX-512, AVX2+FMA and SSE4.1 besides the baseline and picked at run time; no multiply-add is
/// ever fused (Rust does not contract), so every version gives the same bits.
/// Each tile is composited by one thread in list order: the result does not depend on the thread
/// count.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma", "x86_64+sse4.1"))]
#[allow(clippy::too_many_arguments)]
fn raster_tile(tile: &mut Tile, tx: usize, ty: usize, w: usize, h: usize, list: &[u32], proj: &[Projected], occluder: Option<&[f32]>) {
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
        // A tile's list jumps around the projected array (splat order, thousands of entries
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
        // The exact span of every tile row at once (lanes = rows, so it vectorizes): pixel
        // centres (px + 0.5) within [xc − half, xc + half], as tile-local bits; 0 for rows
        // outside the footprint.
        let mut spans = [0u32; TILE];
        let (xa_f, xb_f) = (xa as f32, xb as f32);
        for (ly, span) in spans.iter_mut().enumerate() {
            let py = y_lo + ly;
            let dy = py as f32 + 0.5 - g.mean[1];
            let disc = (cb * dy) * (cb * dy) - ca * (cc * dy * dy - kk);
            let (xc, half) = (g.mean[0] - cb * dy * inv_a, disc.max(0.0).sqrt() * inv_a + 0.01);
            let lo = (xc - half - 0.5).clamp(-1e9, 1e9).ceil().max(xa_f);
            let hi = ((xc + half - 0.5).clamp(-1e9, 1e9).floor() + 1.0).min(xb_f);
            // Tile-local and within 0..=TILE (NaN-free after max/min), so the casts are exact.
            let edge = TILE as f32;
            let (lo, hi) = ((lo - xl as f32).clamp(0.0, edge), (hi - xl as f32).clamp(0.0, edge));
            // SAFETY: both values are integers in [0, TILE].
            let (lo, hi) = unsafe { (lo.to_int_unchecked::<u32>(), hi.to_int_unchecked::<u32>()) };
            let bits = ((1u32 << hi) - 1) & !((1u32 << lo) - 1);
            *span = if disc >= 0.0 && py >= ya && py < yb { bits } else { 0 };
        }
        for ly in ya - y_lo..yb - y_lo {
            let mut active = spans[ly] & !(tile.done[ly] as u32);
            if active == 0 {
                continue;
            }
            if let Some(occ) = occluder {
                // Lists are in depth order: a pixel whose surface is nearer than this splat is
                // nearer than every later one too, so it is done.
                let row = &occ[(y_lo + ly) * w + x_lo..(y_lo + ly) * w + x_hi];
                let hidden = row.iter().enumerate().fold(0u32, |m, (lx, &z)| m | ((z <= d) as u32) << lx) & active;
                if hidden != 0 {
                    tile.done[ly] |= hidden as u16;
                    remaining -= hidden.count_ones() as usize;
                    active &= !hidden;
                    if active == 0 {
                        continue;
                    }
                }
            }
            let dy = (y_lo + ly) as f32 + 0.5 - g.mean[1];
            let min_alpha = if g.max_alpha < 1.0 { 1.0 / 255.0 } else { 0.0 };
            let rs = RowSplat {
                na,
                cdy2: nc * dy * dy,
                bdy: cb * dy,
                min_power,
                opacity: o,
                color: [cr, cg, cbl],
                depth: d,
                max_alpha: g.max_alpha,
                min_alpha,
            };
            let x0 = xl as f32 + 0.5 - g.mean[0];
            let stopped = if active & 0xFF != 0 && active >> 8 != 0 {
                // Both halves: the whole row as one 16-lane vector (two 8-lane ones without AVX-512).
                let acc = [&mut tile.r[ly], &mut tile.g[ly], &mut tile.b[ly], &mut tile.depth[ly]];
                composite::<TILE>(&mut tile.trans[ly], acc, x0, active, &rs)
            } else {
                let at = if active & 0xFF != 0 { 0 } else { 8 };
                let acc = [
                    lanes::<8>(&mut tile.r[ly], at),
                    lanes(&mut tile.g[ly], at),
                    lanes(&mut tile.b[ly], at),
                    lanes(&mut tile.depth[ly], at),
                ];
                composite::<8>(lanes(&mut tile.trans[ly], at), acc, x0 + at as f32, active >> at, &rs) << at
            };
            if stopped != 0 {
                tile.done[ly] |= stopped as u16;
                remaining -= stopped.count_ones() as usize;
            }
        }
    }
}
