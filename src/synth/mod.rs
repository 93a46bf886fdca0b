//! By-example synthesis of Gaussian textures (paper Sec. 3.3): a texture of any size from an
//! exemplar, one texel at a time.
//!
//! [`Synthesizer::texel`] is a pure function of (exemplar, parameters, seed, layer, row,
//! column): a later stage can synthesize only the texels a mesh needs, in any order, in
//! parallel, and a GPU port computes the same thing (integer hash, see [`grid`]).
//!
//! **Blending.** The output plane is covered by the triangle grid of [`grid::triangle`] with
//! edges `patch_size` texels long; each grid vertex picks an offset into the exemplar, and an
//! output texel blends the three exemplar texels that its triangle's vertices map it to (the same
//! offsets for every layer, as the paper requires). The barycentric weights are sharpened,
//! `wᵢ ∝ wᵢ^γ`. Then the paper's rules for Gaussians:
//! - **opacity-aware weights** (eq. 1): with `sum_w = Σ wᵢ [oᵢ ≥ o_m]`, only the opaque batch is
//!   blended if `sum_w ≥ 0.5`, else only the transparent one, renormalised;
//! - **offsets, not positions**: the blended quantity is the offset from the texel centre, so
//!   every output Gaussian stays in its own texel cube;
//! - rotations are blended as sign-aligned unit quaternions (normalised weighted sum), scales in
//!   log space, opacity and colour (SH coefficients or latents) linearly;
//! - **variance-preserving** (`variance`, `full`): `x* = Σ wᵢ (xᵢ − m) / √(Σ wᵢ²) + m` for colour,
//!   opacity and log-scale, with m the exemplar layer's mean over the same batch (opaque or
//!   transparent), so blending does not wash out the statistics. Offsets blend linearly.
//!
//! Every output texel is clamped into its cube and the scale limit, so `validate()` holds.
//!
//! **Autocovariance-preserving patch selection** (`autocov`, `full`). Where the patches of two
//! neighbouring grid vertices meet, the output mixes exemplar content displaced by the
//! *difference* δ of their offsets. If the exemplar is strongly correlated with itself at lag δ
//! (its autocovariance C(δ) is high), the two patches agree there and the exemplar's structure
//! runs on across the seam; if C(δ) is low or negative, structures collide (ghosting). So the
//! offset differences between neighbours are drawn from `p(δ) ∝ max(ρ(δ), 0)`, ρ = C/C(0) the
//! exemplar's autocorrelation (averaged over layers, opacity and colour), over lags within a
//! quarter of the exemplar. To keep each vertex a pure function of its id, vertices are grouped
//! in 2×2 blocks of the lattice: the block's anchor vertex takes a uniform random offset, and
//! each other vertex of the block takes the anchor's offset plus a lag δ ~ p. Neighbours within
//! a block are therefore displaced by structure-preserving lags (δ, or a difference of two),
//! while blocks stay independent, so nothing repeats. With probability `randomness` a vertex
//! draws a uniform offset instead, the knob between structure and variety.
//!
//! **Periodic structure** (`autocov`, `full`). The lags above keep what is correlated over short
//! distances; a pattern that repeats (rows, a grid, bricks, a weave) needs more: every pair of
//! patches in phase, or its elements are cut into staggered pieces at every patch border. So the
//! offset chosen above is finally *snapped* to the nearest offset that is in phase with the
//! exemplar's own lattice, found from the sharp peaks of its spectrum ([`structure`]: the maths,
//! the detection and the table). Without peaks (every stochastic capture we have) the snap is the
//! identity and is skipped.

pub mod autocov;
pub mod grid;
pub mod lod;
pub mod metrics;
pub mod structure;

use crate::core::convention::sh_coeffs;
use crate::core::splats::Sh;
use crate::core::texture::{Appearance, AppearanceKind, GaussianTexture, Material, TexelRun, TextureHead, LATENT_DIM};
use crate::error::SynthError;
use autocov::LagSampler;
use glam::{Quat, Vec3, Vec4};
use rayon::prelude::*;

pub use crate::core::params::{Method, SynthParams};

/// Per layer and batch (0 = transparent, 1 = opaque): mean opacity, log-scale and colour.
#[derive(Clone, Debug, Default)]
struct Means {
    opacity: f32,
    log_scale: Vec3,
    colour: Vec<[f32; 3]>,
    latent: [f32; LATENT_DIM],
}

/// The layer-independent part of a texel: patch offsets (exemplar texels) and blend weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Patch {
    pub offsets: [[i32; 2]; 3],
    pub weights: [f32; 3],
    /// How many of the three are used (1 for `repeat`).
    pub n: usize,
}

/// A synthesizer's precomputed tables in plain arrays (see [`Synthesizer::port_tables`]).
#[derive(Clone, Debug)]
pub struct PortTables {
    pub repeat: bool,
    pub autocov: bool,
    pub variance_preserving: bool,
    /// Every non-anchor vertex draws a uniform offset (randomness = 1).
    pub random_all: bool,
    /// Otherwise, those whose hash word is below this do.
    pub random_below: u32,
    /// The lag sampler as integer thresholds (see `autocov::LagSampler::integer_table`).
    pub lags: Vec<[i32; 2]>,
    pub lag_thresholds: Vec<u32>,
    pub lag_max: u32,
    /// The structure snap, `snap[y·W + x]` for the offset (x, y) wrapped onto the exemplar; empty
    /// when offsets are not snapped.
    pub snap: Vec<[i32; 2]>,
    /// Per layer, per batch (transparent, opaque): opacity, ln scale xyz, then `per` RGB means.
    pub means: Vec<f32>,
    /// ln of every exemplar scale.
    pub log_scales: Vec<Vec3>,
    pub patch: f32,
    pub unit: f32,
    pub half: Vec3,
    pub limit: f32,
    /// SH coefficients per texel.
    pub per: usize,
}

/// The exemplar columns a texel reads (see [`Synthesizer::sources`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sources {
    /// Texel index within a layer of each of the patch's (first `n`) sources.
    pub cols: [usize; 3],
    /// Bit l: layer l may be non-empty.
    pub mask: u64,
}

/// One synthesized texel.
#[derive(Clone, Debug, PartialEq)]
pub struct Texel {
    pub offset: Vec3,
    pub scale: Vec3,
    pub rotation: Quat,
    pub opacity: f32,
    /// SH coefficients (SH appearance): the first `(degree + 1)²` entries are used.
    pub colour: [[f32; 3]; 16],
    /// Latent features (latent appearance).
    pub latent: [f32; LATENT_DIM],
}

/// Answers texel queries for one exemplar, parameters and output size.
pub struct Synthesizer<'a> {
    ex: &'a GaussianTexture,
    params: SynthParams,
    patch: f32,
    lags: Option<LagSampler>,
    /// The structure-keeping snap of every offset (see [`structure`]); `None` when the exemplar
    /// has no periodic structure or the method does not keep it.
    snap: Option<Vec<[i32; 2]>>,
    means: Vec<[Means; 2]>,
    /// Output side in texels, and the factor from exemplar to output texture units.
    out_size: usize,
    unit: f32,
    /// The output texture's grid (half extents and scale limit of every synthesized texel).
    out_grid: crate::core::texture::TextureGrid,
    per: usize,
    /// ln of the exemplar's scales, computed once.
    log_scales: Vec<Vec3>,
    /// Per exemplar column (row-major texel of a layer), bit l set when layer l's texel there has
    /// a positive opacity; all bits when the exemplar has more than 64 layers.
    occupancy: Vec<u64>,
}

impl Patch {
    /// A placeholder for cells that carry no patch (a level-of-detail bake's blocks).
    pub const EMPTY: Patch = Patch { offsets: [[0, 0]; 3], weights: [0.0; 3], n: 0 };
}

impl<'a> Synthesizer<'a> {
    /// Prepares synthesis of a `size`² texture from `ex` (precomputes the exemplar's means and,
    /// for the autocovariance methods, its lag distribution).
    pub fn new(ex: &'a GaussianTexture, params: SynthParams, size: usize) -> Result<Synthesizer<'a>, SynthError> {
        if ex.width != ex.height {
            return Err(SynthError::NotSquare { width: ex.width, height: ex.height });
        }
        if size == 0 || size > 1 << 15 {
            return Err(SynthError::Size(size));
        }
        if !(params.sharpness > 0.0 && params.sharpness.is_finite()) || !(0.0..=1.0).contains(&params.randomness) {
            return Err(SynthError::Params);
        }
        let patch = if params.patch_size > 0.0 { params.patch_size } else { (ex.width as f32 / 3.0).max(2.0) };
        let per = sh_coeffs(ex.appearance.sh_degree());
        let (lags, snap) = if params.method.autocov() {
            let maps: Vec<Vec<f32>> = metrics::feature_maps(ex).into_iter().flatten().collect();
            let refs: Vec<&[f32]> = maps.iter().map(|m| &m[..]).collect();
            let (lags, structure) = rayon::join(
                || LagSampler::from_maps(&maps, ex.width, ex.height, (ex.width / 4).max(1)),
                || structure::Structure::find(&refs, ex.width, ex.height),
            );
            (Some(lags), structure.snap)
        } else {
            (None, None)
        };
        let om = params.opacity_threshold;
        let per_layer = ex.width * ex.height;
        let log_scales: Vec<Vec3> = ex.scales.par_iter().map(|&v| log3(v)).collect();
        let means = (0..ex.layers)
            .into_par_iter()
            .map(|l| {
                let mut m: [Means; 2] = [
                    Means { colour: vec![[0.0; 3]; per], ..Default::default() },
                    Means { colour: vec![[0.0; 3]; per], ..Default::default() },
                ];
                let mut n = [0usize; 2];
                for t in l * per_layer..(l + 1) * per_layer {
                    let b = (ex.opacities[t] >= om) as usize;
                    n[b] += 1;
                    m[b].opacity += ex.opacities[t];
                    m[b].log_scale += log_scales[t];
                    match &ex.appearance {
                        Appearance::Sh(sh) => {
                            for (k, c) in sh.of(t).iter().enumerate() {
                                for ch in 0..3 {
                                    m[b].colour[k][ch] += c[ch];
                                }
                            }
                        }
                        Appearance::Material(lm) => {
                            for k in 0..LATENT_DIM {
                                m[b].latent[k] += lm.values[t][k];
                            }
                        }
                    }
                }
                for b in 0..2 {
                    let inv = 1.0 / n[b].max(1) as f32;
                    m[b].opacity *= inv;
                    m[b].log_scale *= inv;
                    m[b].colour.iter_mut().flatten().for_each(|v| *v *= inv);
                    m[b].latent.iter_mut().for_each(|v| *v *= inv);
                }
                m
            })
            .collect();
        let unit = ex.grid().unit_to(size);
        let occupancy = (0..per_layer)
            .map(|c| {
                if ex.layers > 64 {
                    return u64::MAX;
                }
                (0..ex.layers).fold(0u64, |m, l| m | (((ex.opacities[l * per_layer + c] > 0.0) as u64) << l))
            })
            .collect();
        Ok(Synthesizer {
            ex,
            params,
            patch,
            lags,
            snap,
            means,
            out_size: size,
            unit,
            out_grid: ex.grid().resized(size),
            per,
            log_scales,
            occupancy,
        })
    }

    /// Everything a port of [`Self::texel_with_patch`] to another processor needs besides the
    /// exemplar itself (the GPU's run-time path uploads it as is).
    pub fn port_tables(&self) -> PortTables {
        let (lags, lag_thresholds, lag_max) = match &self.lags {
            Some(l) => l.integer_table(),
            None => (vec![[0, 0]], vec![u32::MAX], 0),
        };
        // A non-anchor vertex draws uniformly when its word a satisfies a / 2³² < randomness, i.e.
        // a < ⌈randomness · 2³²⌉ (both sides exact in f64).
        let r = (self.params.randomness as f64 * 4_294_967_296.0).ceil();
        let (random_all, random_below) = if r >= 4_294_967_296.0 { (true, 0) } else { (false, r as u32) };
        let means = self
            .means
            .iter()
            .flat_map(|b| {
                b.iter().flat_map(|m| {
                    [m.opacity, m.log_scale.x, m.log_scale.y, m.log_scale.z]
                        .into_iter()
                        .chain(m.colour.iter().flatten().copied())
                        .collect::<Vec<f32>>()
                })
            })
            .collect();
        PortTables {
            repeat: self.params.method == Method::Repeat,
            autocov: self.lags.is_some(),
            variance_preserving: self.params.method.variance_preserving(),
            random_all,
            random_below,
            lags,
            lag_thresholds,
            lag_max,
            snap: self.snap.clone().unwrap_or_default(),
            means,
            log_scales: self.log_scales.clone(),
            patch: self.patch,
            unit: self.unit,
            half: self.out_grid.half_extent(),
            limit: self.out_grid.scale_limit(),
            per: self.per,
        }
    }

    /// The effective patch size in texels.
    pub fn patch_size(&self) -> f32 {
        self.patch
    }

    /// Patch offset (in exemplar texels) of lattice vertex `v`.
    fn vertex_offset(&self, v: [i32; 2]) -> [i32; 2] {
        let (w, h) = (self.ex.width as u32, self.ex.height as u32);
        let uniform = |vv: [i32; 2], k: u32| {
            let (a, b) = grid::vertex_hash(vv, self.params.seed, k);
            [(a % w) as i32, (b % h) as i32]
        };
        match &self.lags {
            None => uniform(v, 0),
            Some(lags) => {
                let anchor = [v[0] - v[0].rem_euclid(2), v[1] - v[1].rem_euclid(2)];
                let base = uniform(anchor, 0);
                let o = if anchor == v {
                    base
                } else {
                    let (a, b) = grid::vertex_hash(v, self.params.seed, 1);
                    if (a as f64 / 4_294_967_296.0) < self.params.randomness as f64 {
                        uniform(v, 2)
                    } else {
                        let d = lags.sample(b);
                        [base[0] + d[0], base[1] + d[1]]
                    }
                };
                match &self.snap {
                    None => o,
                    Some(t) => t[o[1].rem_euclid(h as i32) as usize * w as usize + o[0].rem_euclid(w as i32) as usize],
                }
            }
        }
    }

    /// The output texel (layer, row, column), with its offset and scale in *output* texture
    /// units.
    pub fn texel(&self, l: usize, i: usize, j: usize) -> Texel {
        let mut colour = [[0.0f32; 3]; 16];
        let mut latent = [0.0f32; LATENT_DIM];
        let (offset, scale, rotation, opacity) = self.texel_into(l, i, j, &mut colour[..self.per], &mut latent);
        Texel { offset, scale, rotation, opacity, colour, latent }
    }

    /// [`Self::texel`], writing colour (`per` SH coefficients, SH appearance) or the latent
    /// (latent appearance) in place and returning the geometry.
    pub fn texel_into(
        &self,
        l: usize,
        i: usize,
        j: usize,
        colour: &mut [[f32; 3]],
        latent: &mut [f32; LATENT_DIM],
    ) -> (Vec3, Vec3, Quat, f32) {
        let t = self.texel_if_visible(l, i, j, f32::NEG_INFINITY, colour, latent);
        t.unwrap_or((Vec3::ZERO, Vec3::ZERO, Quat::IDENTITY, 0.0))
    }

    /// [`Self::texel_into`], but `None` as soon as the texel's opacity is known to be below
    /// `min_opacity`, before its geometry and colour are blended: what a bake skips costs only its
    /// weights.
    pub fn texel_if_visible(
        &self,
        l: usize,
        i: usize,
        j: usize,
        min_opacity: f32,
        colour: &mut [[f32; 3]],
        latent: &mut [f32; LATENT_DIM],
    ) -> Option<(Vec3, Vec3, Quat, f32)> {
        self.texel_with_patch(&self.patch(i, j), l, i, j, min_opacity, colour, latent)
    }

    /// The layer-independent part of texel (·, i, j): the three patch offsets and the sharpened
    /// weights. Every layer uses the same ones (paper Sec. 3.3), so a caller that visits all the
    /// layers of a texel computes this once.
    pub fn patch(&self, i: usize, j: usize) -> Patch {
        if self.params.method == Method::Repeat {
            return Patch { offsets: [[0, 0]; 3], weights: [1.0, 0.0, 0.0], n: 1 };
        }
        let (bw, verts) = grid::triangle((j as f32 + 0.5) / self.patch, (i as f32 + 0.5) / self.patch);
        let offsets = verts.map(|v| self.vertex_offset(v));
        let mut w = bw.map(|x| x.max(0.0).powf(self.params.sharpness));
        let s: f32 = w.iter().sum();
        if s > 0.0 {
            w.iter_mut().for_each(|x| *x /= s);
        } else {
            w = [1.0, 0.0, 0.0];
        }
        Patch { offsets, weights: w, n: 3 }
    }

    /// The exemplar columns (texel index within a layer) that output texel (·, i, j) reads through
    /// its patch, and which layers can be non-empty there.
    ///
    /// **Why the mask is exact.** A layer whose three source texels all have opacity 0 blends to
    /// opacity ≤ 0: plainly Σ wᵢ·0 = 0, and variance-preserving `m (1 − Σwᵢ / √Σwᵢ²) ≤ 0` because
    /// Σwᵢ = 1 ≥ √Σwᵢ² (up to rounding, ~1e-7·m). So a caller that drops opacities below some
    /// `min_opacity > 1e-5` may skip every layer outside the mask without synthesizing it, which
    /// is what makes a bake's cost follow the Gaussians it keeps rather than the texel-layers it
    /// covers (85–90 % of real textures' texel-layers are empty).
    pub fn sources(&self, p: &Patch, i: usize, j: usize) -> Sources {
        let (w, h) = (self.ex.width as i64, self.ex.height as i64);
        let mut cols = [0usize; 3];
        let mut mask = 0u64;
        for k in 0..p.n {
            let o = p.offsets[k];
            let si = (i as i64 + o[1] as i64).rem_euclid(h) as usize;
            let sj = (j as i64 + o[0] as i64).rem_euclid(w) as usize;
            cols[k] = si * self.ex.width + sj;
            mask |= self.occupancy[cols[k]];
        }
        Sources { cols, mask }
    }

    /// [`Self::texel_with_patch`] with the source columns already found by [`Self::sources`].
    #[allow(clippy::too_many_arguments)]
    pub fn texel_with_sources(
        &self,
        p: &Patch,
        s: &Sources,
        l: usize,
        min_opacity: f32,
        colour: &mut [[f32; 3]],
        latent: &mut [f32; LATENT_DIM],
    ) -> Option<(Vec3, Vec3, Quat, f32)> {
        self.blend_sources(p, self.layer_sources(p, s, l), l, min_opacity, colour, latent)
    }

    /// The exemplar texel-layers of layer `l` that a texel with sources `s` reads (0 past `p.n`).
    fn layer_sources(&self, p: &Patch, s: &Sources, l: usize) -> [usize; 3] {
        let base = l * self.ex.width * self.ex.height;
        std::array::from_fn(|k| if k < p.n { base + s.cols[k] } else { 0 })
    }

    /// The blended opacity of layer `l` of a texel whose sources are `s` (what a caller that
    /// counts the Gaussians it will keep needs, without blending the rest).
    pub fn opacity_with_sources(&self, p: &Patch, s: &Sources, l: usize) -> f32 {
        self.weights(p, self.layer_sources(p, s, l), l).opacity
    }

    /// The opacity-aware (eq. 1) weights of sources `src` of layer `l`, and the blended opacity.
    fn weights(&self, p: &Patch, src: [usize; 3], l: usize) -> Weights {
        let ex = self.ex;
        let n = p.n;
        let mut w = p.weights;
        let om = self.params.opacity_threshold;
        let mut batch = 1usize;
        if om >= 0.0 && n > 1 {
            let sum_w: f32 = (0..n).filter(|&k| ex.opacities[src[k]] >= om).map(|k| w[k]).sum();
            let keep_opaque = sum_w >= 0.5;
            batch = keep_opaque as usize;
            let norm = if keep_opaque { sum_w } else { 1.0 - sum_w };
            for k in 0..n {
                let opaque = ex.opacities[src[k]] >= om;
                w[k] = if opaque == keep_opaque && norm > 0.0 { w[k] / norm } else { 0.0 };
            }
        } else if n == 1 {
            batch = (ex.opacities[src[0]] >= om.max(0.0)) as usize;
        }
        let vp = self.params.method.variance_preserving() && n > 1;
        let norm2: f32 = (0..n).map(|k| w[k] * w[k]).sum::<f32>().sqrt().max(1e-6);
        let m = &self.means[l][batch];
        let x = [ex.opacities[src[0]], ex.opacities[src[1]], ex.opacities[src[2]]];
        let opacity = blend(vp, &w, n, norm2, x, m.opacity).clamp(0.0, 1.0);
        Weights { w, n, vp, norm2, batch, opacity }
    }

    /// [`Self::texel_if_visible`] with the texel's [`Patch`] already computed.
    #[allow(clippy::too_many_arguments)]
    pub fn texel_with_patch(
        &self,
        p: &Patch,
        l: usize,
        i: usize,
        j: usize,
        min_opacity: f32,
        colour: &mut [[f32; 3]],
        latent: &mut [f32; LATENT_DIM],
    ) -> Option<(Vec3, Vec3, Quat, f32)> {
        self.texel_with_sources(p, &self.sources(p, i, j), l, min_opacity, colour, latent)
    }

    /// Blends the exemplar texel-layers `src` (the first `p.n`) of layer `l` with the patch's
    /// weights: the paper's rules listed in the module docs.
    fn blend_sources(
        &self,
        p: &Patch,
        src: [usize; 3],
        l: usize,
        min_opacity: f32,
        colour: &mut [[f32; 3]],
        latent: &mut [f32; LATENT_DIM],
    ) -> Option<(Vec3, Vec3, Quat, f32)> {
        let ex = self.ex;
        let Weights { w, n, vp, norm2, batch, opacity } = self.weights(p, src, l);
        let m = &self.means[l][batch];
        let blend = |w: &[f32; 3], x: [f32; 3], mean: f32| blend(vp, w, n, norm2, x, mean);
        // `!(≥)` so a NaN opacity (from a corrupt exemplar) is dropped, as the bake's count has it.
        if !(opacity >= min_opacity) {
            return None;
        }
        let offset = (0..n).fold(Vec3::ZERO, |a, k| a + ex.offsets[src[k]] * w[k]) * self.unit;
        let lsv = [self.log_scales[src[0]], self.log_scales[src[1]], self.log_scales[src[2]]];
        let ls = Vec3::new(
            blend(&w, lsv.map(|v| v.x), m.log_scale.x),
            blend(&w, lsv.map(|v| v.y), m.log_scale.y),
            blend(&w, lsv.map(|v| v.z), m.log_scale.z),
        );
        let q0 = Vec4::from(ex.rotations[src[0]]);
        let qsum = (0..n).fold(Vec4::ZERO, |a, k| {
            let q = Vec4::from(ex.rotations[src[k]]);
            a + if q.dot(q0) < 0.0 { -q } else { q } * w[k]
        });
        let heaviest = (0..n).fold(0, |b, k| if w[k] > w[b] { k } else { b });
        let rotation = if qsum.length() > 1e-6 { Quat::from_vec4(qsum.normalize()) } else { ex.rotations[src[heaviest]] };
        match &ex.appearance {
            Appearance::Sh(sh) => {
                let per = self.per;
                let c3 = [
                    &sh.coeffs[src[0] * per..src[0] * per + per],
                    &sh.coeffs[src[1] * per..src[1] * per + per],
                    &sh.coeffs[src[2] * per..src[2] * per + per],
                ];
                if vp && n == 3 {
                    // The common case, written out flat over the coefficients so it vectorizes;
                    // the same operations in the same order as `blend`.
                    let (x0, x1, x2) = (c3[0].as_flattened(), c3[1].as_flattened(), c3[2].as_flattened());
                    let mc = m.colour[..per].as_flattened();
                    for (o, (((a, b), c), mm)) in colour[..per].as_flattened_mut().iter_mut().zip(x0.iter().zip(x1).zip(x2).zip(mc)) {
                        *o = (w[0] * (a - mm) + w[1] * (b - mm) + w[2] * (c - mm)) / norm2 + mm;
                    }
                } else {
                    for (k, c) in colour.iter_mut().enumerate().take(per) {
                        for ch in 0..3 {
                            c[ch] = blend(&w, [c3[0][k][ch], c3[1][k][ch], c3[2][k][ch]], m.colour[k][ch]);
                        }
                    }
                }
            }
            Appearance::Material(lm) => {
                let f3 = [&lm.values[src[0]], &lm.values[src[1]], &lm.values[src[2]]];
                for (k, v) in latent.iter_mut().enumerate() {
                    *v = blend(&w, [f3[0][k], f3[1][k], f3[2][k]], m.latent[k]);
                }
            }
        }
        // Keep the texel valid in the output texture.
        let half = self.out_grid.half_extent();
        let limit = self.out_grid.scale_limit();
        let scale = (Vec3::new(ls.x.exp(), ls.y.exp(), ls.z.exp()) * self.unit).clamp(Vec3::splat(0.0), Vec3::splat(limit));
        Some((offset.clamp(-half, half), scale, rotation, opacity))
    }

    /// Output side in texels.
    pub fn size(&self) -> usize {
        self.out_size
    }

    /// Layers of the exemplar (and the output).
    pub fn layers(&self) -> usize {
        self.ex.layers
    }

    /// SH coefficients per texel (0 for latent materials).
    pub fn coeffs_per_texel(&self) -> usize {
        if matches!(self.ex.appearance, Appearance::Material(_)) {
            0
        } else {
            self.per
        }
    }

    /// The exemplar's grid (what [`crate::core::texture::TextureGrid::uv_center`] of output
    /// texels is computed from).
    pub fn exemplar_grid(&self) -> crate::core::texture::TextureGrid {
        self.ex.grid()
    }

    /// The output texture's head (grid, shared appearance, provenance).
    pub fn head(&self) -> TextureHead {
        let appearance = match &self.ex.appearance {
            Appearance::Sh(sh) => AppearanceKind::Sh { degree: sh.degree },
            Appearance::Material(lm) => AppearanceKind::Material { model: lm.model.clone(), light: lm.light.clone() },
        };
        let source = format!(
            "gtex synth {:?} seed {} from {}×{}×{} ({})",
            self.params.method, self.params.seed, self.ex.layers, self.ex.height, self.ex.width, self.ex.source
        );
        TextureHead { grid: self.out_grid, appearance, source }
    }

    /// Calls `f(l, i, j, patch, sources)` for every texel-layer of rows `rows` that can be
    /// non-empty (the [`Sources`] mask; exact for `min_opacity > 1e-5`, see [`Self::sources`]).
    fn visit_layers(&self, i: usize, min_opacity: f32, mut f: impl FnMut(usize, usize, &Patch, &Sources)) {
        let n = self.ex.layers;
        for j in 0..self.out_size {
            let p = self.patch(i, j);
            let src = self.sources(&p, i, j);
            for l in 0..n {
                if min_opacity > 1e-5 && l < 64 && src.mask & (1 << l) == 0 {
                    continue;
                }
                f(l, j, &p, &src);
            }
        }
    }

    /// Per layer, how many texels of the output have an opacity of at least `min_opacity` (and
    /// above 0): what a streaming writer announces before the first texel. Rows in parallel; the
    /// sums do not depend on the thread count.
    pub fn count_stored(&self, min_opacity: f32, progress: &(dyn Fn(u64) + Sync)) -> Vec<usize> {
        let n = self.ex.layers;
        let done = std::sync::atomic::AtomicU64::new(0);
        (0..self.out_size)
            .into_par_iter()
            .map(|i| {
                let mut c = vec![0usize; n];
                self.visit_layers(i, min_opacity, |l, _, p, src| {
                    let o = self.opacity_with_sources(p, src, l);
                    c[l] += (o >= min_opacity && o > 0.0) as usize;
                });
                progress(done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1);
                c
            })
            .reduce(|| vec![0usize; n], |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect())
    }

    /// The texels of rows `rows` with an opacity of at least `min_opacity` (and above 0), per
    /// layer in texel order: the same values [`Self::synthesize`] gives those texels. Rows in
    /// parallel, joined in row order.
    pub fn rows_stored(&self, rows: std::ops::Range<usize>, min_opacity: f32) -> Vec<TexelRun> {
        let (n, s, per) = (self.ex.layers, self.out_size, self.per);
        let latent = matches!(self.ex.appearance, Appearance::Material(_));
        let per_row: Vec<Vec<TexelRun>> = rows
            .into_par_iter()
            .map(|i| {
                let mut runs = vec![TexelRun::default(); n];
                let mut colour = [[0.0f32; 3]; 16];
                let mut lat = [0.0f32; LATENT_DIM];
                self.visit_layers(i, min_opacity, |l, j, p, src| {
                    if let Some((off, sc, rot, o)) = self.texel_with_sources(p, src, l, min_opacity, &mut colour[..per], &mut lat) {
                        if o > 0.0 {
                            runs[l].push((i * s + j) as u32, off, sc, rot, o, &colour[..per], latent.then_some(&lat));
                        }
                    }
                });
                runs
            })
            .collect();
        let mut out = vec![TexelRun::default(); n];
        for mut row in per_row {
            for (o, r) in out.iter_mut().zip(row.iter_mut()) {
                o.append(r);
            }
        }
        out
    }

    /// The whole `size`² output texture, rows in parallel, written in place (deterministic:
    /// each texel is a pure function of its coordinates).
    pub fn synthesize(&self) -> GaussianTexture {
        let (n, s, per) = (self.ex.layers, self.out_size, self.per);
        let total = n * s * s;
        let latent = matches!(self.ex.appearance, Appearance::Material(_));
        let (mut offsets, mut scales) = (vec![Vec3::ZERO; total], vec![Vec3::ZERO; total]);
        let (mut rotations, mut opacities) = (vec![Quat::IDENTITY; total], vec![0.0f32; total]);
        let mut coeffs = vec![[0.0f32; 3]; if latent { 0 } else { total * per }];
        let mut feats = vec![[0.0f32; LATENT_DIM]; if latent { total } else { 0 }];
        // The patch (offsets and weights) of a texel is the same in every layer: compute the s²
        // patches once, not once per layer.
        let patches: Vec<Patch> = (0..s * s).into_par_iter().map(|t| self.patch(t / s, t % s)).collect();
        let rows =
            offsets.par_chunks_mut(s).zip(scales.par_chunks_mut(s)).zip(rotations.par_chunks_mut(s)).zip(opacities.par_chunks_mut(s));
        let fill = |r: usize,
                    off: &mut [Vec3],
                    sc: &mut [Vec3],
                    rot: &mut [Quat],
                    op: &mut [f32],
                    colour: &mut [[f32; 3]],
                    lat: &mut [[f32; LATENT_DIM]]| {
            let mut spare = [0.0f32; LATENT_DIM];
            for j in 0..s {
                let c = if colour.is_empty() { &mut [][..] } else { &mut colour[j * per..(j + 1) * per] };
                let f = if lat.is_empty() { &mut spare } else { &mut lat[j] };
                let (l, i) = (r / s, r % s);
                let t = self.texel_with_patch(&patches[i * s + j], l, i, j, f32::NEG_INFINITY, c, f);
                (off[j], sc[j], rot[j], op[j]) = t.unwrap_or((Vec3::ZERO, Vec3::ZERO, Quat::IDENTITY, 0.0));
            }
        };
        if latent {
            rows.zip(feats.par_chunks_mut(s))
                .enumerate()
                .for_each(|(r, ((((off, sc), rot), op), f))| fill(r, off, sc, rot, op, &mut [], f));
        } else {
            rows.zip(coeffs.par_chunks_mut(s * per))
                .enumerate()
                .for_each(|(r, ((((off, sc), rot), op), c))| fill(r, off, sc, rot, op, c, &mut []));
        }
        let appearance = match &self.ex.appearance {
            Appearance::Sh(sh) => Appearance::Sh(Sh { degree: sh.degree, coeffs }),
            Appearance::Material(lm) => Appearance::Material(Material { values: feats, model: lm.model.clone(), light: lm.light.clone() }),
        };
        GaussianTexture {
            layers: n,
            height: s,
            width: s,
            thickness: self.out_grid.thickness,
            offsets,
            scales,
            rotations,
            opacities,
            appearance,
            source: self.head().source,
        }
    }
}

/// A texel-layer's blend weights after the opacity-aware rule, and its opacity.
struct Weights {
    w: [f32; 3],
    n: usize,
    vp: bool,
    norm2: f32,
    /// 0 = the transparent batch was blended, 1 = the opaque one.
    batch: usize,
    opacity: f32,
}

/// x* = Σ wᵢ (xᵢ − m) / √(Σ wᵢ²) + m (variance-preserving), or Σ wᵢ xᵢ.
#[inline(always)]
fn blend(vp: bool, w: &[f32; 3], n: usize, norm2: f32, x: [f32; 3], mean: f32) -> f32 {
    if vp {
        (0..n).map(|k| w[k] * (x[k] - mean)).sum::<f32>() / norm2 + mean
    } else {
        (0..n).map(|k| w[k] * x[k]).sum::<f32>()
    }
}

fn log3(v: Vec3) -> Vec3 {
    Vec3::new(v.x.max(1e-30).ln(), v.y.max(1e-30).ln(), v.z.max(1e-30).ln())
}
