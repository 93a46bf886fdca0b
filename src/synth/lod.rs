//! Level of detail: the prefiltered texels of a synthesized texture, like the levels of a mipmap.
//!
//! Level `k` merges level k − 1's Gaussians of each 2×2 block, in runs of 4 ([`merged_block`]
//! says which and why runs, not layers): each run becomes its moment-matched merge, the
//! mixture's mean and covariance, with the colour (SH or latent) averaged with the same weights.
//! A level-k bake therefore has about 4^-k of the Gaussians, each standing for what its run showed.
//!
//! **Weights and opacity.** What a Gaussian contributes to an image is its optical depth τ =
//! −ln(1 − o) spread over its footprint a, here its 1-σ ellipse seen from above (on the texture
//! plane, how a surface texture is mostly seen). So each child weighs w = τ·a, and the merge gets
//! τ = Σ w / a' over its own footprint a': the run's alpha mass is kept, whether the children
//! overlap (τ adds) or sit side by side (it spreads). The colour is what the run shows from above:
//! each child's mass times the chance its higher neighbours leave it open.
//!
//! **What it costs in accuracy (measured, lawn A on spot, renders 4× supersampled at the screen
//! size `--screen-size` picks the level for):** level 1 (96 px) 25.2–27.1 dB against the full
//! bake, level 2 (48 px) 23.5–24.4 dB. Level 1's colour matches (mean within 2 %); level 2's
//! merges still cover less (alpha 0.80 against 0.93 on a flat patch seen from above). Tried and
//! measured worse: one merge per layer, runs by height across the block, runs in 3-D Morton
//! order, the footprint averaged over view directions, and opacity matched to the children's
//! coverage.
//!
//! The texels are a pure function of (synthesizer, level, block), so a bake can make only the
//! blocks its triangles cover, in any order, in parallel: the level is made on demand, never
//! stored.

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
struct Child {
    layer: usize,
    w: f64,
    /// Opacity, and the area its 1-σ ellipse covers seen from above (on the texture plane).
    o: f64,
    top: f64,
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
/// four sub-blocks, sub-block by sub-block (Morton order) and each bottom to top, in runs of 4.
/// So a merge stays within one sub-block or two neighbouring ones, and a block's merges spread
/// over it as their children did (children of different layers tile the plane between them;
/// merging across the block at one height would stack the merges near its centre and leave its
/// corners open), and the column's height profile (what side views see) is kept.
///
/// **Why runs rather than one merge per layer.** Real textures are sparse (10–20 % of
/// texel-layers hold a Gaussian, a grass blade crossing the layers at different texels), so a
/// 2×2 block of one layer mostly holds a single Gaussian, and merging per layer keeps 68 % of
/// them at level 1 (measured, lawn A on spot), not 25 %; runs of 4 give about 1/4 at any sparsity.
pub fn merged_block(syn: &Synthesizer, k: u32, bi: usize, bj: usize, min_opacity: f32, out: &mut Vec<MergedTexel>) {
    for c in merged_children(syn, k, bi, bj) {
        if c.o >= min_opacity as f64 {
            out.push(MergedTexel {
                layer: c.layer,
                position: c.x,
                scale: decompose_covariance(c.cov).1,
                rotation: decompose_covariance(c.cov).0,
                opacity: c.o as f32,
                colour: c.colour,
                latent: c.latent,
            });
        }
    }
}

/// Level `k`'s Gaussians of block (`bi`, `bj`), every one (no opacity cut), as merge inputs.
fn merged_children(syn: &Synthesizer, k: u32, bi: usize, bj: usize) -> Vec<Child> {
    let mut kids: Vec<Child> = Vec::new();
    if k == 0 {
        texel_children(syn, bi, bj, &mut kids);
        return kids;
    }
    // Sub-block by sub-block in Morton order, each bottom to top (a stable sort: ties keep the
    // enumeration order, so the result is a pure function of the block).
    for (a, b) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let mut sub = merged_children(syn, k - 1, 2 * bi + a, 2 * bj + b);
        sub.sort_by(|p, q| p.x.z.total_cmp(&q.x.z));
        kids.append(&mut sub);
    }
    let per = syn.coeffs_per_texel();
    let size = syn.size();
    let side = 1usize << k;
    let mut merged = Vec::with_capacity(kids.len().div_ceil(4));
    for run in kids.chunks(4) {
        let w: f64 = run.iter().map(|c| c.w).sum();
        if !(w > 0.0) {
            continue;
        }
        let mean = run.iter().fold(DVec3::ZERO, |m, c| m + c.x * c.w) / w;
        let cov = run.iter().fold(DMat3::ZERO, |m, c| {
            let d = c.x - mean;
            m + (c.cov + DMat3::from_cols(d * d.x, d * d.y, d * d.z)) * (c.w / w)
        });
        let top = top_area(&cov);
        let opacity = if top > 0.0 { 1.0 - (-w / top).exp() } else { 0.0 };
        let heaviest = run.iter().fold(&run[0], |h, c| if c.w > h.w { c } else { h });
        // The colour is what the run shows from above, not its mass average: each child weighs
        // its mass times the chance that the run's higher children leave it uncovered, each
        // covering the share of the block its footprint takes (placed independently).
        let block = (side as f64 / size as f64).powi(2);
        let mut open = 1.0;
        let mut cw = vec![0.0; run.len()];
        for (q, c) in run.iter().enumerate().rev() {
            cw[q] = c.w * open;
            open *= 1.0 - c.o * (c.top / block).min(1.0);
        }
        let wc: f64 = cw.iter().sum::<f64>().max(1e-300);
        // Its mass is what it was made of (τ·a = w): merged again, it weighs the same.
        let mut t = Child { layer: heaviest.layer, w, o: opacity, top, x: mean, cov, colour: [[0.0; 3]; 16], latent: [0.0; LATENT_DIM] };
        for q in 0..per {
            for ch in 0..3 {
                t.colour[q][ch] = (run.iter().zip(&cw).map(|(c, v)| c.colour[q][ch] as f64 * v).sum::<f64>() / wc) as f32;
            }
        }
        for f in 0..LATENT_DIM {
            t.latent[f] = (run.iter().zip(&cw).map(|(c, v)| c.latent[f] as f64 * v).sum::<f64>() / wc) as f32;
        }
        merged.push(t);
    }
    merged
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
        let tau = -(1.0 - (o as f64).min(0.999)).ln();
        let x = grid.uv_center(l, i, j, size) + off.as_dvec3();
        kids.push(Child { layer: l, w: tau * top.max(1e-300), o: o as f64, top, x, cov, colour, latent: lat });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::texture::GaussianTexture;
    use crate::synth::SynthParams;

    /// A level-1 merge of a run holding one Gaussian is that Gaussian; the mean of a block's
    /// children stays inside the block; runs are at most 4 Gaussians.
    #[test]
    fn merges_keep_a_lone_gaussian_and_stay_in_their_block() {
        let mut t = GaussianTexture::empty(2, 8, 8, 0.1, 0);
        for idx in 0..t.texel_count() {
            t.opacities[idx] = if idx % 3 == 0 { 0.6 } else { 0.0 };
            t.scales[idx] = glam::Vec3::new(0.02, 0.01, 0.005);
            t.rotations[idx] = Quat::from_rotation_z(0.3);
        }
        let p = SynthParams { method: crate::synth::Method::Repeat, ..Default::default() };
        let syn = Synthesizer::new(&t, p, 8).unwrap();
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
}
