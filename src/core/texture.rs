//! [`GaussianTexture`]: the paper's multi-layer Gaussian texture T[N×H×W×D] (Sec. 3.1).
//!
//! N layers of H×W texels, exactly one Gaussian per texel. Texel (l, i, j) (layer, row,
//! column) lives at index `(l·H + i)·W + j`.
//!
//! **Texture units.** x runs along the columns (j) over [0, 1], y along the rows (i) over [0, 1],
//! so a texel is 1/W × 1/H; heights use the same unit, and layer l spans
//! [l·L/N, (l+1)·L/N) where L is the structure thickness. A texel's cube has its centre at
//! `((j+½)/W, (i+½)/H, (l+½)·L/N)` and size `1/W × 1/H × L/N` (the paper writes 1/H × 1/W with
//! its own axis naming; the cube is the same). Each Gaussian is stored as its *offset* from that
//! centre, which is what synthesis blends (Sec. 3.3).
//!
//! Invariants ([`GaussianTexture::validate`]):
//! - offset inside the texel cube, |dₓ| ≤ ½/W, |d_y| ≤ ½/H, |d_z| ≤ ½·L/N (eq. 4);
//! - every scale ≤ 3 / max(H, W, N) (eq. 5);
//! - finite values, unit quaternions, opacity in [0, 1].

use crate::core::splats::{Sh, Splats};
use crate::error::InvariantError;
use glam::{Quat, Vec3};

/// Dimension of the paper's material latent (Sec. 3.5).
pub const LATENT_DIM: usize = 8;

/// One dense layer of the material decoder: `out = W · in`, W row-major `rows × cols`.
#[derive(Clone, Debug, PartialEq)]
pub struct DenseLayer {
    pub rows: usize,
    pub cols: usize,
    pub weights: Vec<f32>,
}

/// The paper's tiny material decoder (8 → 32 → 32 → 8, ReLU between layers, no biases, no
/// output activation); `core::shading::decode` evaluates it.
#[derive(Clone, Debug, PartialEq)]
pub struct Decoder {
    pub layers: Vec<DenseLayer>,
}

/// What a material texel's 8 values mean.
#[derive(Clone, Debug, PartialEq)]
pub enum MaterialModel {
    /// Phong parameters themselves, in the order of [`crate::core::shading::PHONG`]: diffuse
    /// colour kd (3, linear, ≥ 0), specular intensity ks (1, in [0, 1]), glossiness g (1, ≥ 1) and
    /// the shading normal (3, texture frame; unit where written, renormalised where used).
    Phong,
    /// The paper's latent features, turned into Phong parameters by the decoder.
    Latent(Decoder),
}

/// A relightable appearance (paper Sec. 3.5): 8 values per texel — Phong parameters or latent
/// features, as `model` says — and the light of the whole texture as RGB SH (degree ≤ 2,
/// radiance; for a decomposed capture, the capture's estimated light, in the texture frame).
/// One layout for both kinds is what lets synthesis, storage and LOD carry either unchanged.
#[derive(Clone, Debug, PartialEq)]
pub struct Material {
    /// One row of 8 values per texel.
    pub values: Vec<[f32; LATENT_DIM]>,
    pub model: MaterialModel,
    /// Lighting as SH (one entry: the whole texture's light).
    pub light: Sh,
}

/// How a texel's Gaussian gets its colour.
#[derive(Clone, Debug, PartialEq)]
pub enum Appearance {
    /// 3DGS view-dependent colour, one entry per texel.
    Sh(Sh),
    /// Phong materials or material latents + decoder, and a light (paper Sec. 3.5).
    Material(Material),
}

impl Appearance {
    /// SH degree of the colour (the light's degree for materials).
    pub fn sh_degree(&self) -> u8 {
        match self {
            Appearance::Sh(sh) => sh.degree,
            Appearance::Material(m) => m.light.degree,
        }
    }

    /// `"sh"`, `"phong"` or `"latent"` (what `gtex info --json` reports).
    pub fn name(&self) -> &'static str {
        match self {
            Appearance::Sh(_) => "sh",
            Appearance::Material(m) => m.model.name(),
        }
    }

    /// The texture's light, for materials.
    pub fn light(&self) -> Option<&Sh> {
        match self {
            Appearance::Sh(_) => None,
            Appearance::Material(m) => Some(&m.light),
        }
    }
}

impl MaterialModel {
    /// `"phong"` or `"latent"`.
    pub fn name(&self) -> &'static str {
        match self {
            MaterialModel::Phong => "phong",
            MaterialModel::Latent(_) => "latent",
        }
    }
}

/// The part of a texture's appearance that every texel shares (what a file's header holds): the
/// SH degree, or the material model (and decoder) and light of materials.
#[derive(Clone, Debug, PartialEq)]
pub enum AppearanceKind {
    Sh { degree: u8 },
    Material { model: MaterialModel, light: Sh },
}

impl AppearanceKind {
    /// Colour values per texel: SH coefficients (RGB triples) for SH, 0 for latents.
    pub fn coeffs_per_texel(&self) -> usize {
        match self {
            AppearanceKind::Sh { degree } => crate::core::convention::sh_coeffs(*degree),
            AppearanceKind::Material { .. } => 0,
        }
    }

    /// SH degree of the colour (the light's for latent materials).
    pub fn sh_degree(&self) -> u8 {
        match self {
            AppearanceKind::Sh { degree } => *degree,
            AppearanceKind::Material { light, .. } => light.degree,
        }
    }
}

/// Everything about a texture except its texels: what a streaming writer needs before the first
/// texel and what a streaming reader learns from the file's headers.
#[derive(Clone, Debug, PartialEq)]
pub struct TextureHead {
    pub grid: TextureGrid,
    pub appearance: AppearanceKind,
    pub source: String,
}

/// The stored (non-empty) texels of one layer, or of a run of its rows, in increasing texel order
/// `i·W + j`, as columns: how sparse storage and streaming carry texels without the empty ones
/// (85–90 % of a real texture's texel-layers).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TexelRun {
    /// Texel index within the layer, `i·W + j`.
    pub texel: Vec<u32>,
    pub offsets: Vec<Vec3>,
    pub scales: Vec<Vec3>,
    pub rotations: Vec<Quat>,
    pub opacities: Vec<f32>,
    /// SH appearance: `per` coefficients per texel (empty for latents).
    pub colour: Vec<[f32; 3]>,
    /// Latent appearance: one latent per texel (empty for SH).
    pub latent: Vec<[f32; LATENT_DIM]>,
}

impl TexelRun {
    pub fn len(&self) -> usize {
        self.texel.len()
    }

    pub fn is_empty(&self) -> bool {
        self.texel.is_empty()
    }

    /// Appends one texel; `colour` holds its SH coefficients (SH) and `latent` its features
    /// (latent appearance; `None` for SH).
    #[allow(clippy::too_many_arguments)]
    pub fn push(
        &mut self,
        texel: u32,
        offset: Vec3,
        scale: Vec3,
        rotation: Quat,
        opacity: f32,
        colour: &[[f32; 3]],
        latent: Option<&[f32; LATENT_DIM]>,
    ) {
        self.texel.push(texel);
        self.offsets.push(offset);
        self.scales.push(scale);
        self.rotations.push(rotation);
        self.opacities.push(opacity);
        self.colour.extend_from_slice(colour);
        if let Some(f) = latent {
            self.latent.push(*f);
        }
    }

    /// Moves `other`'s texels to the end of this run.
    pub fn append(&mut self, other: &mut TexelRun) {
        self.texel.append(&mut other.texel);
        self.offsets.append(&mut other.offsets);
        self.scales.append(&mut other.scales);
        self.rotations.append(&mut other.rotations);
        self.opacities.append(&mut other.opacities);
        self.colour.append(&mut other.colour);
        self.latent.append(&mut other.latent);
    }

    /// Removes and returns the first `n` texels (`per` SH coefficients each).
    pub fn take_front(&mut self, n: usize, per: usize) -> TexelRun {
        let n = n.min(self.len());
        let nl = if self.latent.is_empty() { 0 } else { n };
        TexelRun {
            texel: self.texel.drain(..n).collect(),
            offsets: self.offsets.drain(..n).collect(),
            scales: self.scales.drain(..n).collect(),
            rotations: self.rotations.drain(..n).collect(),
            opacities: self.opacities.drain(..n).collect(),
            colour: self.colour.drain(..(n * per).min(self.colour.len())).collect(),
            latent: self.latent.drain(..nl).collect(),
        }
    }
}

/// The grid of a multi-layer texture: N layers × H rows × W columns of texel cubes over the unit
/// square, L (`thickness`) deep, in texture units. The one place texel geometry is computed: the
/// texture, the synthesizer (its output grid, [`TextureGrid::resized`]) and the bake (its f64 UV
/// centres, [`TextureGrid::uv_center`]) all ask it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TextureGrid {
    pub layers: usize,
    pub height: usize,
    pub width: usize,
    pub thickness: f32,
}

impl TextureGrid {
    /// Size of one texel cube: (1/W, 1/H, L/N).
    pub fn texel_extent(&self) -> Vec3 {
        Vec3::new(1.0 / self.width as f32, 1.0 / self.height as f32, self.thickness / self.layers as f32)
    }

    /// Half of [`texel_extent`](Self::texel_extent): how far a mean may sit from its texel
    /// centre (eq. 4).
    pub fn half_extent(&self) -> Vec3 {
        Vec3::new(0.5 / self.width as f32, 0.5 / self.height as f32, 0.5 * self.thickness / self.layers as f32)
    }

    /// Centre of texel (l, i, j)'s cube.
    pub fn texel_center(&self, l: usize, i: usize, j: usize) -> Vec3 {
        let t = self.texel_extent();
        Vec3::new((j as f32 + 0.5) * t.x, (i as f32 + 0.5) * t.y, (l as f32 + 0.5) * t.z)
    }

    /// Largest allowed scale, 3 / max(H, W, N) (eq. 5).
    pub fn scale_limit(&self) -> f32 {
        3.0 / self.layers.max(self.height).max(self.width) as f32
    }

    /// Factor from this grid's texture units to those of a `size`-texel-wide texture of the same
    /// texel size (what synthesis to `size` multiplies lengths by).
    pub fn unit_to(&self, size: usize) -> f32 {
        self.width as f32 / size as f32
    }

    /// The grid of a `size` × `size` texture synthesized from this one: the same layers and the
    /// same thickness measured in texels, in the output's texture units.
    pub fn resized(&self, size: usize) -> TextureGrid {
        TextureGrid { layers: self.layers, height: size, width: size, thickness: self.thickness * self.unit_to(size) }
    }

    /// In f64, for the bake: the centre of texel (l, i, j) of the `size`-texel-per-UV-unit texture
    /// synthesized from this one, in UV units (x = (j + ½)/size, y = (i + ½)/size) and height
    /// ((l + ½) · L' / N, with L' = L · W / size the thickness in UV units).
    pub fn uv_center(&self, l: usize, i: usize, j: usize, size: usize) -> glam::DVec3 {
        let rf = size as f64;
        glam::DVec3::new((j as f64 + 0.5) / rf, (i as f64 + 0.5) / rf, (l as f64 + 0.5) * self.uv_thickness(size) / self.layers as f64)
    }

    /// The thickness L' in UV units of a `size`-texel-per-UV-unit synthesis of this texture (f64).
    pub fn uv_thickness(&self, size: usize) -> f64 {
        self.thickness as f64 * self.width as f64 / size as f64
    }
}

/// A multi-layer Gaussian texture. See the module docs for units and invariants.
#[derive(Clone, Debug, PartialEq)]
pub struct GaussianTexture {
    /// N.
    pub layers: usize,
    /// H (rows).
    pub height: usize,
    /// W (columns).
    pub width: usize,
    /// L, the structure thickness, in texture units.
    pub thickness: f32,
    /// Offset of each Gaussian's mean from its texel centre, texture units.
    pub offsets: Vec<Vec3>,
    /// Linear scales, texture units.
    pub scales: Vec<Vec3>,
    /// Unit rotations, in the texture frame.
    pub rotations: Vec<Quat>,
    /// Linear opacities; empty texels have 0.
    pub opacities: Vec<f32>,
    pub appearance: Appearance,
    /// Free-text provenance (the capture it came from, the command that made it).
    pub source: String,
}

/// What [`GaussianTexture::validate`] found.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct Violations {
    /// Texels whose offset leaves the texel cube (eq. 4).
    pub offset_outside_cube: usize,
    /// Texels with a scale above 3 / max(H, W, N) (eq. 5).
    pub scale_over_limit: usize,
    /// Texels with a NaN or infinite value.
    pub non_finite: usize,
    /// Texels whose quaternion is not unit length.
    pub non_unit_rotation: usize,
    /// Texels whose opacity is outside [0, 1].
    pub opacity_out_of_range: usize,
    /// The first few violations, described with their texel.
    pub examples: Vec<String>,
}

impl Violations {
    pub fn is_empty(&self) -> bool {
        self.offset_outside_cube + self.scale_over_limit + self.non_finite + self.non_unit_rotation + self.opacity_out_of_range == 0
    }
    pub fn total(&self) -> usize {
        self.offset_outside_cube + self.scale_over_limit + self.non_finite + self.non_unit_rotation + self.opacity_out_of_range
    }
}

/// Relative slack on the cube and scale bounds, so values that sit exactly on a bound survive
/// f32 rounding.
const BOUND_SLACK: f32 = 1e-5;

impl GaussianTexture {
    /// A texture of empty (transparent, smallest allowed, identity-rotation) texels with SH
    /// colour of `sh_degree`.
    pub fn empty(layers: usize, height: usize, width: usize, thickness: f32, sh_degree: u8) -> GaussianTexture {
        let n = layers * height * width;
        let s = Self::empty_scale(layers, height, width);
        GaussianTexture {
            layers,
            height,
            width,
            thickness,
            offsets: vec![Vec3::ZERO; n],
            scales: vec![Vec3::splat(s); n],
            rotations: vec![Quat::IDENTITY; n],
            opacities: vec![0.0; n],
            appearance: Appearance::Sh(Sh::zeros(sh_degree, n)),
            source: String::new(),
        }
    }

    /// The scale of an empty texel of [`GaussianTexture::empty`] on this grid (all three axes).
    pub fn empty_scale(layers: usize, height: usize, width: usize) -> f32 {
        0.1 * (3.0 / layers.max(height).max(width).max(1) as f32)
    }

    /// The texture's header: grid, shared appearance and provenance.
    pub fn head(&self) -> TextureHead {
        let appearance = match &self.appearance {
            Appearance::Sh(sh) => AppearanceKind::Sh { degree: sh.degree },
            Appearance::Material(m) => AppearanceKind::Material { model: m.model.clone(), light: m.light.clone() },
        };
        TextureHead { grid: self.grid(), appearance, source: self.source.clone() }
    }

    /// A texture of empty texels (see [`Self::empty`]) with `head`'s grid, appearance and source:
    /// what a reader fills with the stored texels.
    pub fn from_head(head: &TextureHead) -> GaussianTexture {
        let g = head.grid;
        let mut t = GaussianTexture::empty(g.layers, g.height, g.width, g.thickness, head.appearance.sh_degree());
        if let AppearanceKind::Material { model, light } = &head.appearance {
            t.appearance = Appearance::Material(Material {
                values: vec![[0.0; LATENT_DIM]; t.texel_count()],
                model: model.clone(),
                light: light.clone(),
            });
        }
        t.source = head.source.clone();
        t
    }

    /// Layer `l`'s stored texels: those with a positive opacity (an empty texel holds no
    /// Gaussian; what its other fields hold is not kept).
    pub fn layer_run(&self, l: usize) -> TexelRun {
        let per_layer = self.width * self.height;
        let per = crate::core::convention::sh_coeffs(self.appearance.sh_degree());
        let mut run = TexelRun::default();
        for t in 0..per_layer {
            let idx = l * per_layer + t;
            if self.opacities[idx] > 0.0 {
                let (colour, latent) = match &self.appearance {
                    Appearance::Sh(sh) => (&sh.coeffs[idx * per..(idx + 1) * per], None),
                    Appearance::Material(m) => (&[][..], Some(&m.values[idx])),
                };
                run.push(t as u32, self.offsets[idx], self.scales[idx], self.rotations[idx], self.opacities[idx], colour, latent);
            }
        }
        run
    }

    /// Writes `run`'s texels into layer `l` (indices must be below W·H).
    pub fn place_run(&mut self, l: usize, run: &TexelRun) {
        let base = l * self.width * self.height;
        let per = crate::core::convention::sh_coeffs(self.appearance.sh_degree());
        for (k, &t) in run.texel.iter().enumerate() {
            let idx = base + t as usize;
            self.offsets[idx] = run.offsets[k];
            self.scales[idx] = run.scales[k];
            self.rotations[idx] = run.rotations[k];
            self.opacities[idx] = run.opacities[k];
            match &mut self.appearance {
                Appearance::Sh(sh) => sh.coeffs[idx * per..(idx + 1) * per].copy_from_slice(&run.colour[k * per..(k + 1) * per]),
                Appearance::Material(m) => m.values[idx] = run.latent[k],
            }
        }
    }

    /// This texture with every empty texel (opacity 0) replaced by the canonical empty one of
    /// [`Self::empty`]: what a write and read gives back, since storage keeps only occupied texels.
    pub fn with_empty_cleared(&self) -> GaussianTexture {
        let mut out = GaussianTexture::from_head(&self.head());
        for l in 0..self.layers {
            out.place_run(l, &self.layer_run(l));
        }
        out
    }

    /// The square of `side` × `side` texels (all layers) at row `row`, column `col`, as a texture
    /// of its own: texture units are relative to the texture's side, so offsets, scales and the
    /// thickness grow by W / side (every texel keeps its cube); a scale the smaller texture's limit
    /// 3 / max(side, side, N) no longer admits is clamped to it. `None` if the square does not fit.
    pub fn crop(&self, row: usize, col: usize, side: usize) -> Option<GaussianTexture> {
        if side == 0 || row + side > self.height || col + side > self.width || self.width != self.height {
            return None;
        }
        let k = self.width as f32 / side as f32;
        let (n, per) = (self.layers, crate::core::convention::sh_coeffs(self.appearance.sh_degree()));
        let mut out = GaussianTexture::empty(n, side, side, self.thickness * k, self.appearance.sh_degree());
        let limit = out.scale_limit();
        let mut feats = Vec::new();
        for l in 0..n {
            for i in 0..side {
                for j in 0..side {
                    let (a, b) = (self.index(l, row + i, col + j), out.index(l, i, j));
                    out.offsets[b] = self.offsets[a] * k;
                    out.scales[b] = (self.scales[a] * k).min(Vec3::splat(limit));
                    out.rotations[b] = self.rotations[a];
                    out.opacities[b] = self.opacities[a];
                    match (&self.appearance, &mut out.appearance) {
                        (Appearance::Sh(src), Appearance::Sh(dst)) => {
                            dst.coeffs[b * per..(b + 1) * per].copy_from_slice(&src.coeffs[a * per..(a + 1) * per])
                        }
                        (Appearance::Material(m), _) => feats.push((b, m.values[a])),
                        _ => {}
                    }
                }
            }
        }
        if let Appearance::Material(m) = &self.appearance {
            let mut f = vec![[0.0; LATENT_DIM]; out.texel_count()];
            for (b, v) in feats {
                f[b] = v;
            }
            out.appearance = Appearance::Material(Material { values: f, model: m.model.clone(), light: m.light.clone() });
        }
        out.source = format!("{} (texels {row}..{}, {col}..{})", self.source, row + side, col + side);
        Some(out)
    }

    /// Number of texels N·H·W.
    pub fn texel_count(&self) -> usize {
        self.layers * self.height * self.width
    }

    /// Index of texel (layer, row, column).
    #[inline]
    pub fn index(&self, l: usize, i: usize, j: usize) -> usize {
        (l * self.height + i) * self.width + j
    }

    /// (layer, row, column) of an index.
    #[inline]
    pub fn coords(&self, idx: usize) -> (usize, usize, usize) {
        let j = idx % self.width;
        let i = (idx / self.width) % self.height;
        (idx / (self.width * self.height), i, j)
    }

    /// The texture's grid (dimensions and thickness): where texel geometry is computed.
    pub fn grid(&self) -> TextureGrid {
        TextureGrid { layers: self.layers, height: self.height, width: self.width, thickness: self.thickness }
    }

    /// Size of one texel cube in texture units: (1/W, 1/H, L/N). (A world length per texel is
    /// the bake's `texel_world_size`, a different quantity.)
    pub fn texel_extent(&self) -> Vec3 {
        self.grid().texel_extent()
    }

    /// Centre of texel (l, i, j)'s cube.
    pub fn texel_center(&self, l: usize, i: usize, j: usize) -> Vec3 {
        self.grid().texel_center(l, i, j)
    }

    /// Largest allowed scale, 3 / max(H, W, N) (eq. 5).
    pub fn scale_limit(&self) -> f32 {
        self.grid().scale_limit()
    }

    /// Absolute mean of texel `idx`: its centre plus its offset.
    pub fn position(&self, idx: usize) -> Vec3 {
        let (l, i, j) = self.coords(idx);
        self.texel_center(l, i, j) + self.offsets[idx]
    }

    /// Checks the invariants (see module docs). Lengths that do not match the dimensions are
    /// reported as an `Err` since nothing else can be checked then.
    pub fn validate(&self) -> Result<Violations, InvariantError> {
        Self::validate_inner(self).map_err(InvariantError)
    }

    // (the checks themselves, with plain messages)
    fn validate_inner(&self) -> Result<Violations, String> {
        let n = self.texel_count();
        if self.layers == 0 || self.height == 0 || self.width == 0 {
            return Err("texture has a zero dimension".into());
        }
        if !(self.thickness.is_finite() && self.thickness > 0.0) {
            return Err(format!("thickness {} is not a positive number", self.thickness));
        }
        if self.offsets.len() != n || self.scales.len() != n || self.rotations.len() != n || self.opacities.len() != n {
            return Err(format!("texture has {n} texels but its columns have other lengths"));
        }
        match &self.appearance {
            Appearance::Sh(sh) if sh.coeffs.len() != n * sh.per_splat() => return Err("SH column length does not match".into()),
            Appearance::Material(m) if m.values.len() != n => return Err("latent column length does not match".into()),
            _ => {}
        }
        let half = self.texel_extent() * 0.5 * (1.0 + BOUND_SLACK);
        let smax = self.scale_limit() * (1.0 + BOUND_SLACK);
        let mut v = Violations::default();
        let note = |v: &mut Violations, idx: usize, what: String| {
            if v.examples.len() < 8 {
                let (l, i, j) = self.coords(idx);
                v.examples.push(format!("texel (layer {l}, row {i}, col {j}): {what}"));
            }
        };
        for idx in 0..n {
            let (d, s, q, o) = (self.offsets[idx], self.scales[idx], self.rotations[idx], self.opacities[idx]);
            let colour_finite = match &self.appearance {
                Appearance::Sh(sh) => sh.of(idx).iter().flatten().all(|c| c.is_finite()),
                Appearance::Material(m) => m.values[idx].iter().all(|c| c.is_finite()),
            };
            if !(d.is_finite() && s.is_finite() && q.is_finite() && o.is_finite() && colour_finite) {
                v.non_finite += 1;
                note(&mut v, idx, "non-finite value".into());
                continue;
            }
            if d.abs().cmpgt(half).any() {
                v.offset_outside_cube += 1;
                note(&mut v, idx, format!("offset {d} outside the texel cube ±{half}"));
            }
            if s.max_element() > smax || s.min_element() < 0.0 {
                v.scale_over_limit += 1;
                note(&mut v, idx, format!("scale {s} outside [0, {}]", self.scale_limit()));
            }
            if (q.length_squared() - 1.0).abs() > 1e-4 {
                v.non_unit_rotation += 1;
                note(&mut v, idx, format!("rotation {q} is not unit"));
            }
            if !(0.0..=1.0).contains(&o) {
                v.opacity_out_of_range += 1;
                note(&mut v, idx, format!("opacity {o} outside [0, 1]"));
            }
        }
        Ok(v)
    }

    /// A material texture's materials as stored (latents undecoded), one row per splat of
    /// [`GaussianTexture::to_splats`] in its order; `None` for SH textures.
    pub fn materials(&self) -> Option<crate::core::shading::Materials> {
        let Appearance::Material(m) = &self.appearance else { return None };
        let values = self.splat_texels().map(|i| m.values[i]).collect();
        Some(crate::core::shading::Materials { values, model: m.model.clone() })
    }

    /// The texels that become splats ([`GaussianTexture::to_splats`]): all but those of opacity
    /// ≤ 0, in texel order.
    fn splat_texels(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.texel_count()).filter(|&i| !(self.opacities[i] <= 0.0))
    }

    /// The texture as splats on the flat patch \[0, 1\]² × \[0, L\] (texture units, z up), one splat
    /// per texel with non-zero opacity. A material texture's splats carry their Phong parameters
    /// (decoded, for latents) as the [`crate::core::shading::PHONG`] columns and, as SH colour,
    /// their shading under the texture's own light (degree 3, [`crate::core::shading::relight`]).
    pub fn to_splats(&self) -> Splats {
        let degree = match &self.appearance {
            Appearance::Sh(sh) => sh.degree,
            Appearance::Material(_) => 3,
        };
        let mut s = Splats::with_capacity(self.texel_count(), degree);
        let mut values = Vec::new();
        for idx in self.splat_texels() {
            s.positions.push(self.position(idx));
            s.scales.push(self.scales[idx].as_dvec3());
            s.rotations.push(self.rotations[idx]);
            s.opacities.push(self.opacities[idx] as f64);
            match &self.appearance {
                Appearance::Sh(sh) => s.sh.coeffs.extend_from_slice(sh.of(idx)),
                Appearance::Material(m) => values.push(crate::core::shading::phong_values(&m.model, &m.values[idx])),
            }
        }
        if let Appearance::Material(m) = &self.appearance {
            s.sh = crate::core::shading::relight(&values, &m.light, degree);
            s.extra = crate::core::shading::phong_to_columns(&values);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_and_centres() {
        let t = GaussianTexture::empty(4, 3, 5, 0.2, 0);
        assert_eq!(t.index(1, 2, 3), (3 + 2) * 5 + 3);
        assert_eq!(t.coords(t.index(3, 1, 4)), (3, 1, 4));
        let c = t.texel_center(0, 0, 0);
        assert!((c - Vec3::new(0.1, 1.0 / 6.0, 0.025)).abs().max_element() < 1e-7);
        assert_eq!(t.scale_limit(), 3.0 / 5.0);
    }

    #[test]
    fn validate_reports_each_kind() {
        let mut t = GaussianTexture::empty(2, 4, 4, 0.5, 1);
        assert!(t.validate().unwrap().is_empty());
        t.offsets[0] = Vec3::new(0.2, 0.0, 0.0); // half texel is 0.125
        t.scales[1] = Vec3::splat(1.0); // limit 0.75
        t.rotations[2] = Quat::from_xyzw(0.0, 0.0, 0.0, 2.0);
        t.opacities[3] = 1.5;
        t.offsets[4] = Vec3::NAN;
        let v = t.validate().unwrap();
        assert_eq!((v.offset_outside_cube, v.scale_over_limit, v.non_unit_rotation, v.opacity_out_of_range, v.non_finite), (1, 1, 1, 1, 1));
        assert_eq!(v.total(), 5);
        // Exactly on the bound is inside.
        let mut t = GaussianTexture::empty(2, 4, 4, 0.5, 0);
        t.offsets[0] = t.texel_extent() * 0.5;
        t.scales[0] = Vec3::splat(t.scale_limit());
        assert!(t.validate().unwrap().is_empty());
    }
}
