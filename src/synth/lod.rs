//! Level of detail: the prefiltered texels of a synthesized texture, like the levels of a mipmap.
//!
//! Level `k` merges level k − 1's Gaussians of each 2×2 block, in groups of up to 8 (rounds of
//! pairing, [`merged_block`] says which and why): each group becomes one Gaussian with the group's
//! mean and covariance (moment matching), its alpha mass and its colour (SH or latent) weighted by
//! the optical depth seen from above. Like a level of a 3D mipmap, a level-k Gaussian stands for a 2×2×2
//! cell: the merges of a block stay within it across the plane and pair within one level-k texel
//! in height. A bake merges each block chart by chart, only the texels the chart covers
//! ([`merged_block_of`]).
//!
//! **Why mass.** Where a level is used (its texels no wider than half a pixel) a Gaussian is
//! smaller than the screen's filter, and what it adds to a pixel is its alpha mass, opacity times
//! footprint (the screen's low-pass filter with opacity compensation, as three.js and
//! Mip-Splatting render, keeps exactly that): so a merge keeps the sum of its children's mass seen
//! from above (widened across the plane where one Gaussian would need an opacity above 0.99).
//!
//! **Why the side too, within a layer.** A merge of Gaussians side by side in one layer is as tall
//! as one of them and as wide as all, so from the side it shows less than they did: the sample
//! grass (two dense layers) lost 15–30 % of its coverage from 30° up and measured 28.1 dB at level
//! 3. Such merges are scaled in height until their mass seen over 40 directions (15°–75° up) is
//! their children's (`keep_side_mass`), which leaves the view from above as it is: the grass's
//! level 2 went from 32.4 to 41.9 dB and level 3 from 28.1 to 39.4. A merge across layers already
//! holds their spread in height; scaling those too lost up to 2.3 dB on lawns A, E and F (their
//! children hide one another from the side, so their side masses do not add up).
//!
//! **Why colour by the optical depth seen.** A pixel shows each Gaussian by what it adds times
//! what the ones in front leave through. Colour changes with height in a lawn (tips lit, the
//! bottom shaded), so weighting a merge's colours by mass alone gives the hidden lower parts too
//! much: lawn G's level 3 came out 11–17 % darker than the full bake (colour over alpha, top and
//! oblique views) and measured 28.6 dB. So each child's colour counts by what the block's
//! Gaussians over it leave visible from above (`visibility`), times its optical depth
//! −ln(1 − o)·footprint (its moment weight), not its alpha mass o·footprint: a merge's children
//! overlap, and overlapping Gaussians mix like media, each by its extinction, so an opaque child
//! counts for more than its mass. By mass, lawn A's level 1 came out 6 % brighter than the full
//! bake and the sunflower tile's level 3 at 17 px measured 29.8 dB; by optical depth, 2.4 % and
//! 31.4 dB, lawn A's level 3 went from 31.5 to 34.4 dB, and nothing measured fell below 30 (lawn
//! G's level 2 and the grass's level 3 lost 0.6 dB, the most).
//!
//! **Why a height window.** Merging Gaussians of different heights changes what hides what: a
//! blade's tip merged with the stem below it shows the stem's colour from above and a column from
//! the side. Restricting each pair to one level-k texel in height kept lawn A's level 1 at
//! 31.7–32.6 dB at 96 px where the same pairing across heights gave 27.4–28.3, at the price of more
//! Gaussians where the layers are sparse. A third round of pairing (while the block holds more than
//! a quarter of its children) brings the counts on spot to 1.15–1.43 × 4^-k at level 1, 1.21–1.54 ×
//! at level 2 and 1.36–1.73 × at level 3 on lawns A and D–G and the sunflower tile (the sample
//! grass: 1.53, 1.82, 2.18; blocks a chart covers in part merge fewer texels and pair less).
//!
//! **Why chart by chart.** A block on a chart's border, or across the gutter between two charts,
//! holds texels the full bake does not keep and texels of charts that lie apart on the mesh. Merged
//! whole, it put gutter texels and a neighbour chart's texels on the mesh (on two squares whose
//! charts touch in UV, 6.4 % of one square's mass moved onto the other at level 3) and measured
//! 27.7 dB at level 4 on the Duck (lawn G, 7 px). Merging only the texels each chart covers keeps
//! every texel the full bake keeps, where it keeps it: the Duck's level 4 went to 29.4 dB and its
//! level 2 (lawn F, 30 px) from 29.6 to 30.5, for 6–9 % more Gaussians on spot at level 3.
//!
//! **What it costs in accuracy** (spot at the default texel size, views top and three obliques
//! 30° up, each level rendered at the top of the range of screen sizes `--screen-size` picks it
//! for, where it is closest to the level below: level 1 at 69 px, level 2 at 34, level 3 at 17;
//! three.js's rasterization `--match three-unclamped`, against the full bake rendered the same
//! way; measured 2026-12-22):
//!
//! | texture | level 1 (× 4^-1) | dB | level 2 (× 4^-2) | dB | level 3 dB |
//! |---|---|---|---|---|---|
//! | lawn A | 1.15 | 33.3–34.3 | 1.26 | 33.2–34.6 | 33.6–36.1 |
//! | lawn D | 1.42 | 33.9–35.7 | 1.54 | 32.4–36.8 | 31.8–37.7 |
//! | lawn E | 1.17 | 31.4–33.2 | 1.27 | 31.4–32.8 | 32.3–34.6 |
//! | lawn F | 1.43 | 30.9–32.5 | 1.53 | **29.9**–31.5 | **29.7**–31.4 |
//! | lawn G | 1.34 | 31.7–32.8 | 1.44 | 31.4–33.1 | 31.6–33.9 |
//! | sunflower tile | 1.15 | 34.8–36.3 | 1.21 | 33.7–35.7 | 32.0–33.4 |
//! | sample grass | 1.53 | 42.9–46.1 | 1.82 | 42.2–44.3 | 39.3–41.6 |
//!
//! Lawn F's levels 2 and 3 fall short on one view each (29.86 and 29.72 dB), where whole blocks
//! measured 30.1 and 30.5: its merges come out about 5 % brighter than the full bake (colour over
//! alpha, at every screen size), which no weighting tried removes. On the Duck (level 1 at 61 px,
//! 2 at 30, 3 at 15, 4 at 7) every texture holds 30.4 dB or more but lawn G at levels 3 and 4
//! (29.7 and 29.4, from azimuth 0). On spot, level 4 at 8 px measures 30.0 dB or more but on the
//! sunflower tile (29.75), and level 5 at 4 px (the whole cow in 4 pixels) 28.2–33.0 dB, where
//! whole blocks gave 25.5–31.5. The 5 cm lawn holds 32.0 dB or more at levels 1–3, the sunflower
//! tile lod4 33.2 or more; lod5 holds 32.1 at levels 1–2 but measures 27.6 at level 3 (17 px),
//! 16 % darker than the full bake: its exemplar is 8 texels wide, one level-3 block. Weighting by
//! alpha mass gives 32.5 there but 27.7–28.3 at lod4's levels 2–3 and lod5's level 2, and 29.8 on
//! the lod2 tile's level 3, so optical depth stays.
//!
//! Near the bottom of each range (measured at 35, 17 and 8 px) every figure is higher. The reference
//! renderer's image at these sizes is dominated by its aliasing (the full bake's own render is
//! 14–20 dB from its 8× supersampled one), so per-pixel comparisons there measure the sampling,
//! not the merge.
//!
//! The texels are a pure function of (synthesizer, level, block, the block's texels merged), so a
//! bake can make only the blocks its triangles cover, in any order, in parallel: the level is made
//! on demand, never stored.

use super::Synthesizer;
use crate::core::splats::{covariance, decompose_covariance};
use crate::core::texture::LATENT_DIM;
use glam::{DMat3, DVec3, Quat};

/// One level-k texel: absolute position in the output's texture units (x, y over the
/// full-detail output's [0, 1]; z the height, as [`crate::core::texture::TextureGrid::uv_center`]
/// gives them plus the offset), scale and rotation there, opacity and colour.
#[derive(Clone, Debug)]
pub struct MergedTexel {
    pub layer: usize,
    pub position: DVec3,
    pub scale: DVec3,
    pub rotation: Quat,
    pub opacity: f32,
    /// SH coefficients (the first `(degree + 1)²`), SH appearance.
    pub colour: [[f32; 3]; 16],
    /// Latent appearance.
    pub latent: [f32; LATENT_DIM],
}

/// Children below this opacity are left out of a merge (above 1e-5, so the synthesizer's
/// occupancy mask may skip empty layers exactly: see [`Synthesizer::sources`]).
const CHILD_MIN_OPACITY: f32 = 2e-5;

/// The area of a covariance's 1-σ ellipse seen from above (on the texture plane).
fn top_area(c: &DMat3) -> f64 {
    std::f64::consts::PI * (c.x_axis.x * c.y_axis.y - c.y_axis.x * c.y_axis.x).max(0.0).sqrt()
}

/// One child of a merge: weight, position, covariance, colour.
#[derive(Clone)]
struct Child {
    layer: usize,
    w: f64,
    /// Opacity, and the area its 1-σ ellipse covers seen from above (on the texture plane).
    o: f64,
    top: f64,
    /// How much of it the block's Gaussians above it leave visible from above (1 until a merge
    /// sets it): what its colour counts for in its merge.
    vis: f64,
    x: DVec3,
    cov: DMat3,
    colour: [[f32; 3]; 16],
    latent: [f32; LATENT_DIM],
}

/// Appends to `out` the level-`k` Gaussians of block (`bi`, `bj`) — rows `bi·2^k ..`, columns
/// `bj·2^k ..` of `syn`'s full-detail output, every layer — whose merged opacity is at least
/// `min_opacity`.
///
/// **How.** Level k merges level k − 1 (level 0 being the texels): the Gaussians of the block's
/// four sub-blocks are paired twice (`pairs`), and a third time while more than a quarter of them
/// remain, so each merge holds at most 8, stays within the block and pairs only groups within one
/// level-k texel in height; a Gaussian with no partner in its height window is kept as it is.
/// Each group is merged by `merge`.
pub fn merged_block(syn: &Synthesizer, k: u32, bi: usize, bj: usize, min_opacity: f32, out: &mut Vec<MergedTexel>) {
    merged_block_of(syn, k, bi, bj, None, min_opacity, out)
}

/// [`merged_block`] of only the block's texels in `covered` (rows and columns, sorted), all of
/// them where `None`: what a bake merges where one chart covers the block, so that a level
/// keeps the texels the full bake keeps there and never joins two charts' texels (which lie
/// apart on the mesh) into one Gaussian.
pub fn merged_block_of(
    syn: &Synthesizer,
    k: u32,
    bi: usize,
    bj: usize,
    covered: Option<&[(usize, usize)]>,
    min_opacity: f32,
    out: &mut Vec<MergedTexel>,
) {
    for c in merged_children(syn, k, bi, bj, covered) {
        if c.o >= min_opacity as f64 {
            let (rotation, scale) = decompose_covariance(c.cov);
            out.push(MergedTexel {
                layer: c.layer,
                position: c.x,
                scale,
                rotation,
                opacity: c.o as f32,
                colour: c.colour,
                latent: c.latent,
            });
        }
    }
}

/// Level `k`'s Gaussians of block (`bi`, `bj`) (of its texels in `covered`), every one (no
/// opacity cut), as merge inputs.
fn merged_children(syn: &Synthesizer, k: u32, bi: usize, bj: usize, covered: Option<&[(usize, usize)]>) -> Vec<Child> {
    let mut kids: Vec<Child> = Vec::new();
    if k == 0 {
        if covered.is_none_or(|c| c.binary_search(&(bi, bj)).is_ok()) {
            texel_children(syn, bi, bj, &mut kids);
        }
        return kids;
    }
    // Sub-block by sub-block in Morton order (the order only breaks ties, so the result is a
    // pure function of the block).
    for (a, b) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        kids.append(&mut merged_children(syn, k - 1, 2 * bi + a, 2 * bj + b, covered));
    }
    let per = syn.coeffs_per_texel();
    // One level-k texel, in the positions' units (UV, height included).
    let window = (1u64 << k) as f64 / syn.size() as f64;
    // The block's area is one level-k texel's, `window` on a side.
    visibility(&mut kids, window * window);
    let mut groups: Vec<Vec<Child>> = kids.into_iter().map(|c| vec![c]).collect();
    // A mipmap's quarter: the third round only runs while the block holds more.
    let quarter = groups.len().div_ceil(4);
    for round in 0..PAIRING_ROUNDS {
        if round >= 2 && groups.len() <= quarter {
            break;
        }
        let before = groups.len();
        groups = pairs(groups, window);
        if groups.len() == before {
            break;
        }
    }
    groups.iter().filter_map(|g| merge(g, per)).collect()
}

/// Sets each child's `vis`: the transmittance from above through the block's children higher up
/// (and half its own), each covering the block's `area` by its integrated alpha (2·o·footprint
/// for a 1-σ footprint), at most its opacity. Children at the same height do not hide each other.
fn visibility(kids: &mut [Child], area: f64) {
    let alpha = |c: &Child| (2.0 * c.o * c.top / area).min(c.o).clamp(0.0, 0.999);
    let z: Vec<f64> = kids.iter().map(|c| c.x.z).collect();
    let mut order: Vec<usize> = (0..kids.len()).collect();
    order.sort_by(|&a, &b| z[b].total_cmp(&z[a]).then(a.cmp(&b)));
    let mut t = 1.0f64;
    for same in order.chunk_by(|&a, &b| z[a] == z[b]) {
        let mut through = t;
        for &i in same {
            let a = alpha(&kids[i]);
            kids[i].vis = t * (1.0 - 0.5 * a);
            through *= 1.0 - a;
        }
        t = through;
    }
}

/// A group's weight (Σ w) and centroid.
fn centroid(g: &[Child]) -> (f64, DVec3) {
    let w: f64 = g.iter().map(|c| c.w).sum();
    let x = if w > 0.0 { g.iter().fold(DVec3::ZERO, |m, c| m + c.x * c.w) / w } else { g[0].x };
    (w, x)
}

/// At most this many rounds of pairing per level, so a group holds at most 2³ Gaussians, a 2×2×2
/// cell of a 3D mipmap (2×2 across, two in height). A third round brought lawn A's level 1 from
/// 1.31 to 1.14 × 4^-k, and a fourth (up to 16) brought little more (lawn G: 1.32 to 1.30 ×) at
/// a loss (lawn G: 0.2–0.3 dB at levels 1 and 2).
const PAIRING_ROUNDS: usize = 3;

/// How much more a height difference counts than the same distance across the plane when
/// choosing partners (within the window, the nearest in height first; lawn A measured the same
/// from 3 to 30, worse at 1).
const HEIGHT_WEIGHT: f64 = 3.0;

/// One round of pairing: groups taken bottom to top, each joined with the unpaired group above it,
/// within `window` in height, that is closest by Ward's cost (`w_a·w_b/(w_a + w_b)·|Δx|²`, height
/// weighted by [`HEIGHT_WEIGHT`]), the first on ties. Taking the groups in height order pairs
/// nearly all that can be paired (for a pure height window it is the maximum matching).
fn pairs(groups: Vec<Vec<Child>>, window: f64) -> Vec<Vec<Child>> {
    let n = groups.len();
    let cent: Vec<(f64, DVec3)> = groups.iter().map(|g| centroid(g)).collect();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| cent[a].1.z.total_cmp(&cent[b].1.z).then(a.cmp(&b)));
    let mut partner = vec![usize::MAX; n];
    for (at, &i) in order.iter().enumerate() {
        if partner[i] != usize::MAX {
            continue;
        }
        let mut best: Option<(f64, usize)> = None;
        for &j in &order[at + 1..] {
            if cent[j].1.z - cent[i].1.z > window {
                break;
            }
            if partner[j] != usize::MAX {
                continue;
            }
            let (wi, wj) = (cent[i].0.max(1e-300), cent[j].0.max(1e-300));
            let d = (cent[i].1 - cent[j].1) * DVec3::new(1.0, 1.0, HEIGHT_WEIGHT);
            let cost = wi * wj / (wi + wj) * d.length_squared();
            if best.is_none_or(|b| cost < b.0) {
                best = Some((cost, j));
            }
        }
        if let Some((_, j)) = best {
            partner[i] = j;
            partner[j] = i;
        }
    }
    let mut slots: Vec<Option<Vec<Child>>> = groups.into_iter().map(Some).collect();
    let mut out = Vec::with_capacity(n.div_ceil(2));
    for i in 0..n {
        let Some(mut g) = slots[i].take() else { continue };
        if partner[i] != usize::MAX {
            if let Some(h) = slots[partner[i]].take() {
                g.extend(h);
            }
        }
        out.push(g);
    }
    out
}

/// A Gaussian's weight in the moments of the merges it joins (texels and merges alike): its
/// optical depth −ln(1 − o) times its footprint seen from above.
fn moment_weight(o: f64, top: f64) -> f64 {
    -(1.0 - o.min(0.999)).ln() * top.max(1e-300)
}

/// The most opacity a merge takes: beyond it, the merge widens across the plane instead.
const MAX_MERGED_OPACITY: f64 = 0.99;

/// One Gaussian for `run`: its moment-matched mean and covariance (weights `w`), its alpha mass
/// seen from above (Σ o·a, a the footprint) and, for a run within one layer, from the side
/// ([`keep_side_mass`]), its colour weighted by each child's optical depth (`w`) times what it
/// shows from above (`vis`).
/// `None` for a run of no weight.
fn merge(run: &[Child], per: usize) -> Option<Child> {
    if run.len() == 1 {
        return Some(run[0].clone());
    }
    let (w, mean) = centroid(run);
    if !(w > 0.0) {
        return None;
    }
    let mut cov = run.iter().fold(DMat3::ZERO, |m, c| {
        let d = c.x - mean;
        m + (c.cov + DMat3::from_cols(d * d.x, d * d.y, d * d.z)) * (c.w / w)
    });
    let total: f64 = run.iter().map(|c| c.o * c.top).sum();
    // Colour by what each child puts into a pixel: its optical depth (its moment weight) times
    // what the Gaussians above it leave visible.
    let seen: Vec<f64> = run.iter().map(|c| c.w * c.vis).collect();
    let seen_total: f64 = seen.iter().sum();
    let mut top = top_area(&cov);
    let mut o = if top > 0.0 { total / top } else { 0.0 };
    if o > MAX_MERGED_OPACITY {
        // Widened across the plane (texture x, y) until the mass fits under the cap.
        let s = (o / MAX_MERGED_OPACITY).sqrt();
        let m = DMat3::from_diagonal(DVec3::new(s, s, 1.0));
        cov = m * cov * m;
        top *= s * s;
        o = MAX_MERGED_OPACITY;
    }
    if run.iter().all(|c| c.layer == run[0].layer) {
        // Side by side in one layer: as tall as one of them, as wide as all.
        cov = keep_side_mass(run, o, cov);
    }
    let heaviest = run.iter().fold(&run[0], |h, c| if c.w > h.w { c } else { h });
    let (weights, wc) = if seen_total > 1e-12 * w { (seen, seen_total) } else { (run.iter().map(|c| c.w).collect(), w) };
    let mut t = Child {
        layer: heaviest.layer,
        w: moment_weight(o, top),
        o,
        top,
        vis: 1.0,
        x: mean,
        cov,
        colour: [[0.0; 3]; 16],
        latent: [0.0; LATENT_DIM],
    };
    for q in 0..per {
        for ch in 0..3 {
            t.colour[q][ch] = (run.iter().zip(&weights).map(|(c, v)| c.colour[q][ch] as f64 * v).sum::<f64>() / wc) as f32;
        }
    }
    for f in 0..LATENT_DIM {
        t.latent[f] = (run.iter().zip(&weights).map(|(c, v)| c.latent[f] as f64 * v).sum::<f64>() / wc) as f32;
    }
    Some(t)
}

/// The directions over the upper hemisphere (elevations 15°–75°, 8 azimuths each) whose seen
/// mass, summed, [`keep_side_mass`] keeps.
fn side_directions() -> impl Iterator<Item = DVec3> {
    (1..=5).flat_map(|e| {
        let el = (15.0 * e as f64).to_radians();
        (0..8).map(move |a| {
            let az = (45.0 * a as f64).to_radians();
            DVec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
        })
    })
}
/// The adjugate of a symmetric matrix (its rows the cross products of its columns):
/// dᵀ·adj(Σ)·d = det Σ · dᵀΣ⁻¹d, the squared area (over π) of Σ's 1-σ ellipse seen along a unit
/// d, defined for flat Gaussians too.
fn adjugate(c: &DMat3) -> DMat3 {
    DMat3::from_cols(c.y_axis.cross(c.z_axis), c.z_axis.cross(c.x_axis), c.x_axis.cross(c.y_axis)).transpose()
}
/// The area (over π) seen along unit `d` of the 1-σ ellipse of the covariance whose adjugate is
/// `adj` ([`adjugate`], computed once for every direction).
fn seen_area(adj: &DMat3, d: DVec3) -> f64 {
    d.dot(*adj * d).max(0.0).sqrt()
}
/// `cov`, the merge of `run` at opacity `o` (its mass from above already `run`'s), scaled in
/// height (by 1/4 to 4) until its mass seen over [`side_directions`], summed, is `run`'s. The view
/// from above stays as it is.
fn keep_side_mass(run: &[Child], o: f64, cov: DMat3) -> DMat3 {
    let dirs: Vec<DVec3> = side_directions().collect();
    let children: Vec<(f64, DMat3)> = run.iter().map(|c| (c.o, adjugate(&c.cov))).collect();
    let target: f64 = dirs.iter().map(|&d| children.iter().map(|(o, adj)| o * seen_area(adj, d)).sum::<f64>()).sum();
    if !(target > 0.0) {
        return cov;
    }
    // With S = diag(1, 1, s), adj(S·Σ·S) = D·adj(Σ)·D for D = diag(s, s, 1): each direction's
    // squared area is a quadratic in s.
    let adj = adjugate(&cov);
    let quads: Vec<(f64, f64, f64)> = dirs
        .iter()
        .map(|d| {
            let xy = DVec3::new(d.x, d.y, 0.0);
            let z = DVec3::new(0.0, 0.0, d.z);
            (xy.dot(adj * xy), xy.dot(adj * z), z.dot(adj * z))
        })
        .collect();
    let seen = |s: f64| o * quads.iter().map(|&(a, b, c)| (s * s * a + 2.0 * s * b + c).max(0.0).sqrt()).sum::<f64>();
    let (mut lo, mut hi) = (0.25f64, 4.0f64);
    let s = if seen(lo) >= target {
        lo
    } else if seen(hi) <= target {
        hi
    } else {
        for _ in 0..30 {
            let mid = (lo * hi).sqrt();
            if seen(mid) < target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        (lo * hi).sqrt()
    };
    let m = DMat3::from_diagonal(DVec3::new(1.0, 1.0, s));
    m * cov * m
}

/// The side of the exemplar window [`level_share`] merges (texels).
const LEVEL_SHARE_WINDOW: usize = 256;

/// The share of the full-detail Gaussians (opacity at least `min_opacity`) that level `k` keeps,
/// measured on the exemplar itself (every block of its top-left window of up to
/// 256² texels merged): what estimates of a level's
/// count use instead of 4^-k, since merges stay within a height window and leave Gaussians
/// unpaired where the layers are sparse. 4^-k where it cannot be measured.
pub fn level_share(tex: &crate::core::texture::GaussianTexture, k: u32, min_opacity: f32) -> f64 {
    let fallback = 0.25f64.powi(k as i32);
    if k == 0 {
        return 1.0;
    }
    let params = super::SynthParams { method: super::Method::Repeat, ..Default::default() };
    let side = 1usize << k;
    // A window of the exemplar bounds the cost on large exemplars.
    let size = tex.width.min(LEVEL_SHARE_WINDOW);
    let size = size - size % side;
    let Ok(syn) = super::Synthesizer::new(tex, params, size) else { return fallback };
    let full = (0..tex.layers)
        .map(|l| (0..size).map(|i| (0..size).filter(|&j| tex.opacities[tex.index(l, i, j)] >= min_opacity).count()).sum::<usize>())
        .sum::<usize>() as f64;
    let mut out = Vec::new();
    let mut kept = 0usize;
    for bi in 0..size / side {
        for bj in 0..size / side {
            out.clear();
            merged_block(&syn, k, bi, bj, min_opacity, &mut out);
            kept += out.len();
        }
    }
    if full > 0.0 {
        kept as f64 / full
    } else {
        fallback
    }
}

/// The full-detail texels of block (`bi`, `bj`) at level 0 — one texel, every layer — as merge
/// inputs.
fn texel_children(syn: &Synthesizer, i: usize, j: usize, kids: &mut Vec<Child>) {
    let n = syn.layers();
    let per = syn.coeffs_per_texel();
    let grid = syn.exemplar_grid();
    let size = syn.size();
    let mut colour = [[0.0f32; 3]; 16];
    let mut lat = [0.0f32; LATENT_DIM];
    let p = syn.patch(i, j);
    let src = syn.sources(&p, i, j);
    for l in 0..n {
        if l < 64 && src.mask & (1 << l) == 0 {
            continue;
        }
        let Some((off, sc, rot, o)) = syn.texel_with_sources(&p, &src, l, CHILD_MIN_OPACITY, &mut colour[..per], &mut lat) else {
            continue;
        };
        let cov = covariance(rot, sc.as_dvec3());
        let top = top_area(&cov);
        let x = grid.uv_center(l, i, j, size) + off.as_dvec3();
        kids.push(Child { layer: l, w: moment_weight(o as f64, top), o: o as f64, top, vis: 1.0, x, cov, colour, latent: lat });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::texture::{Appearance, GaussianTexture};
    use crate::synth::SynthParams;

    /// `t` tiled (no synthesis) at `size` texels: the merges see its texels as they are.
    fn tiled(t: &GaussianTexture, size: usize) -> Synthesizer<'_> {
        Synthesizer::new(t, SynthParams { method: crate::synth::Method::Repeat, ..Default::default() }, size).unwrap()
    }

    /// A level-1 merge of a run holding one Gaussian is that Gaussian; the mean of a block's
    /// children stays inside the block; a block of up to 8 Gaussians at one height
    /// merges to a quarter of them.
    #[test]
    fn merges_keep_a_lone_gaussian_and_stay_in_their_block() {
        let mut t = GaussianTexture::empty(2, 8, 8, 0.1, 0);
        for idx in 0..t.texel_count() {
            t.opacities[idx] = if idx % 3 == 0 { 0.6 } else { 0.0 };
            t.scales[idx] = glam::Vec3::new(0.02, 0.01, 0.005);
            t.rotations[idx] = Quat::from_rotation_z(0.3);
        }
        let syn = tiled(&t, 8);
        let mut out = Vec::new();
        for bi in 0..4 {
            for bj in 0..4 {
                out.clear();
                merged_block(&syn, 1, bi, bj, 1e-3, &mut out);
                for m in &out {
                    let (x, y) = (m.position.x * 8.0, m.position.y * 8.0);
                    assert!(x >= 2.0 * bj as f64 && x <= 2.0 * bj as f64 + 2.0 && y >= 2.0 * bi as f64 && y <= 2.0 * bi as f64 + 2.0);
                }
                let kids: usize = (0..8).filter(|&c| t.opacities[t.index(c / 4, 2 * bi + (c % 4) / 2, 2 * bj + c % 2)] > 0.0).count();
                assert_eq!(out.len(), kids.div_ceil(4));
                for m in &out {
                    if kids % 4 == 1 && std::ptr::eq(m, out.last().unwrap()) {
                        assert!((m.opacity - 0.6).abs() < 1e-4, "{}", m.opacity);
                        let s = m.scale;
                        let mut v = [s.x, s.y, s.z];
                        v.sort_by(f64::total_cmp);
                        assert!((v[2] - 0.02).abs() < 1e-6 && (v[1] - 0.01).abs() < 1e-6 && (v[0] - 0.005).abs() < 1e-6, "{s}");
                    }
                }
            }
        }
    }
    /// Merges keep the alpha mass seen from above, and never join Gaussians further apart in
    /// height than one level-k texel: with only the bottom and the top layer filled, every merge
    /// sits at one of the two heights.
    #[test]
    fn merges_keep_the_mass_and_stay_within_their_height_window() {
        let (layers, side) = (8, 4);
        let mut t = GaussianTexture::empty(layers, side, side, 2.0, 0);
        let mut mass_in = 0.0;
        for l in [0, layers - 1] {
            for i in 0..side {
                for j in 0..side {
                    let idx = t.index(l, i, j);
                    t.opacities[idx] = 0.3 + 0.1 * ((i + j) % 3) as f32;
                    t.scales[idx] = glam::Vec3::new(0.05, 0.03, 0.02);
                    t.rotations[idx] = Quat::IDENTITY;
                    mass_in += t.opacities[idx] as f64 * std::f64::consts::PI * 0.05 * 0.03;
                }
            }
        }
        let syn = tiled(&t, side);
        let grid = t.grid();
        let (low, high) = (grid.uv_center(0, 0, 0, side).z, grid.uv_center(layers - 1, 0, 0, side).z);
        assert!(high - low > 2.0 / side as f64, "the layers must be further apart than level 1's window");
        let mut out = Vec::new();
        for bi in 0..side / 2 {
            for bj in 0..side / 2 {
                merged_block(&syn, 1, bi, bj, 1e-3, &mut out);
            }
        }
        // 4 Gaussians per layer in a block, paired twice within their layer: one per layer.
        assert_eq!(out.len(), 4 * 2);
        let mut mass_out = 0.0;
        for m in &out {
            let near = (m.position.z - low).abs().min((m.position.z - high).abs());
            assert!(near < 1e-9, "a merge at height {} between the layers", m.position.z);
            mass_out += m.opacity as f64 * top_area(&covariance(m.rotation, m.scale));
        }
        assert!((mass_out / mass_in - 1.0).abs() < 1e-5, "mass {mass_out} against {mass_in}");
    }

    /// A merge's colour counts each child by what it shows from above: an opaque bright layer over
    /// a dark one (both within level 1's height window) merges to nearly the bright colour, where
    /// mass alone would give the mean.
    #[test]
    fn merged_colour_counts_what_shows_from_above() {
        let side = 2;
        let mut t = GaussianTexture::empty(2, side, side, 0.1, 0);
        for l in 0..2 {
            for i in 0..side {
                for j in 0..side {
                    let idx = t.index(l, i, j);
                    t.opacities[idx] = 0.95;
                    t.scales[idx] = glam::Vec3::new(0.4, 0.4, 0.01);
                    let Appearance::Sh(sh) = &mut t.appearance else { unreachable!() };
                    sh.coeffs[idx] = if l == 1 { [1.0; 3] } else { [-1.0; 3] };
                }
            }
        }
        let syn = tiled(&t, side);
        let grid = t.grid();
        assert!(grid.uv_center(1, 0, 0, side).z > grid.uv_center(0, 0, 0, side).z, "layer 1 must be the top");
        let mut out = Vec::new();
        merged_block(&syn, 1, 0, 0, 1e-3, &mut out);
        // 8 Gaussians at two heights within the window: a quarter of them, each holding both.
        assert_eq!(out.len(), 2);
        for m in &out {
            assert!(m.colour[0][0] > 0.8, "colour {:?}: the hidden dark layer counts too much", m.colour[0]);
        }
    }

    /// Side by side at one height, an opaque bright child and a faint dark one count by their
    /// optical depth −ln(1 − o) times what shows of them (each half-hidden by its own alpha over
    /// the block): 0.68 bright, where their alpha masses would give 0.32.
    #[test]
    fn merged_colour_counts_optical_depth() {
        let side = 2;
        let mut t = GaussianTexture::empty(1, side, side, 0.1, 0);
        for i in 0..side {
            for j in 0..side {
                let idx = t.index(0, i, j);
                let bright = i == j;
                t.opacities[idx] = if bright { 0.95 } else { 0.3 };
                t.scales[idx] = glam::Vec3::new(0.4, 0.4, 0.01);
                let Appearance::Sh(sh) = &mut t.appearance else { unreachable!() };
                sh.coeffs[idx] = if bright { [1.0; 3] } else { [-1.0; 3] };
            }
        }
        let syn = tiled(&t, side);
        let mut out = Vec::new();
        merged_block(&syn, 1, 0, 0, 1e-3, &mut out);
        assert_eq!(out.len(), 1);
        // Visible shares 1 − a/2, a = min(2·o·π·0.4², o): 0.525 and 0.85.
        let (b, d) = (-(0.05f64).ln() * 0.525, -(0.7f64).ln() * 0.85);
        let want = (b - d) / (b + d);
        assert!((out[0].colour[0][0] as f64 - want).abs() < 1e-3, "colour {} against {want}", out[0].colour[0][0]);
    }

    /// A merge of Gaussians side by side in one layer keeps their mass seen from the side (summed
    /// over the side directions) as well as from above; tall, thin children make it taller.
    #[test]
    fn a_merge_within_a_layer_keeps_its_side_mass() {
        let side = 2;
        let mut t = GaussianTexture::empty(1, side, side, 0.1, 0);
        let child = glam::Vec3::new(0.3, 0.2, 0.4);
        for idx in 0..t.texel_count() {
            t.opacities[idx] = 0.3;
            t.scales[idx] = child;
        }
        let syn = tiled(&t, side);
        let mut out = Vec::new();
        merged_block(&syn, 1, 0, 0, 1e-3, &mut out);
        assert_eq!(out.len(), 1);
        let mut kids = Vec::new();
        for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
            merged_block(&syn, 0, i, j, 1e-3, &mut kids);
        }
        let cov = |m: &MergedTexel| covariance(m.rotation, m.scale);
        let seen = |m: &MergedTexel| side_directions().map(|d| m.opacity as f64 * seen_area(&adjugate(&cov(m)), d)).sum::<f64>();
        let from_above = |m: &MergedTexel| m.opacity as f64 * top_area(&cov(m));
        let (merged, children) = (seen(&out[0]), kids.iter().map(seen).sum::<f64>());
        assert!((merged / children - 1.0).abs() < 1e-3, "side mass {merged} against {children}");
        let top = from_above(&out[0]) / kids.iter().map(from_above).sum::<f64>();
        assert!((top - 1.0).abs() < 1e-4, "mass from above {top}");
        let height = |m: &MergedTexel| cov(m).z_axis.z;
        assert!(height(&out[0]) > height(&kids[0]), "the merge of tall children grows taller");
    }
}
