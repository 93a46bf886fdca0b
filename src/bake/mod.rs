//! Bake: a (synthesized-on-the-fly) Gaussian texture onto a UV-mapped mesh, with the paper's
//! deformation-aware mapping (Sec. 3.4, eqs. 2–3). Only the texels inside the UV charts are
//! synthesized, and only Gaussians that can be seen are kept.
//!
//! **Texel density.** The texture is virtual: `texel_size` (world units per texel; default
//! √(surface area) / 256, i.e. about 65k texels per layer over the whole surface) and the mesh's
//! UV scale k (the area-weighted median over triangles of √(world area / UV area)) give its
//! resolution R = k / texel_size texels per UV unit. UVs beyond [0, 1] simply read further texels of the (infinite, non-repeating)
//! synthesized texture.
//!
//! **Coverage.** Each UV triangle is rasterized over the texel grid (texel centres, top-left
//! fill rule, so a texel on a shared edge belongs to exactly one triangle): a texel → triangle
//! map built per triangle from its bounding box, never by testing all triangles.
//!
//! **Mapping** (eq. 3), per triangle t and texel Gaussian (offset d, scale s, rotation q, in UV
//! units): the mean's UV position μ_xy = texel centre + d_xy gives barycentrics b in the UV
//! triangle that holds μ_xy (the texel's own, or one reached by walking across the edges its
//! chart continues over, [`locate`]: an offset can leave the texel's triangle, and mapping it by
//! that triangle would make the bake no function of (UV, height)); with that triangle's frame the
//! world mean is `Σ b_k v_k + S^t μ_z n^w`; rotation `R^t q`; scale `S^t s`; SH
//! coefficients rotated by R^t. `S^t` = world perimeter / UV perimeter. `R^t` maps the UV frame
//! `[t̂, t̂ × n^t, n^t]` (n^t = +z, t̂ the first UV edge) onto the surface frame `[ê, ê × n^w, n^w]`
//! (ê the first world edge). Both frames are built from unit, orthogonal vectors, so R^t is a
//! rotation; the reference code's frame uses the raw second edge instead of `ê × n^w`, which is
//! not orthogonal to ê on non-right triangles and shears every Gaussian mapped through it.
//!
//! **Hard cases.** Triangles whose world or UV area is (relatively) zero, or whose perimeter
//! vanishes, are skipped and counted; a triangle whose S^t is more than 8× off the mesh's mean
//! UV scale (a collapsed UV triangle) has it clamped, and barycentrics are clamped onto the
//! triangle reached (past a chart's border, or after 8 steps), so no Gaussian is blown up or
//! flung off the surface; world positions are computed in f64 relative to nothing
//! but the mesh's own f64 vertices; every output value is checked finite.

pub mod bind;
pub mod charts;
pub mod seams;

pub use bind::{remap, remap_with, Binding, RemapReport, Scaling};

use crate::core::budget::MemoryBudget;
use crate::core::geometry::raster;
use crate::core::mesh::Mesh;
use crate::core::sh::ShRotation;
use crate::core::splats::{Sh, Splats};
use crate::core::texture::{Appearance, GaussianTexture};
use crate::error::BakeError;
use crate::synth::{Patch, SynthParams, Synthesizer};
use glam::{DMat3, DQuat, DVec2, DVec3, Quat, Vec3};
use rayon::prelude::*;
use serde::Serialize;

#[derive(Clone, Debug)]
pub struct BakeOptions {
    /// World size of one texel; `None` = √(surface area) / 256.
    pub texel_size: Option<f64>,
    pub synth: SynthParams,
    /// Gaussians below this opacity are dropped.
    pub min_opacity: f32,
    /// Refuse bakes whose estimated output (Gaussians × bytes each) exceeds this many bytes.
    pub max_bytes: u64,
    /// Synthesize in chart-aligned coordinates ([`charts`]), so the texture turns and runs on
    /// across seams; `false` reads it at the mesh's own UVs.
    pub align_charts: bool,
    /// Also record where each Gaussian sits on the mesh ([`bind`]): the output's extra columns
    /// ([`bind::COLUMNS`]), what [`remap`] re-applies to a moved or deformed pose.
    pub bind: bool,
    /// Level of detail: 0 bakes every texel; level k merges level k − 1's Gaussians of each 2×2
    /// block in groups of up to 8 within one level-k texel in height ([`crate::synth::lod`]),
    /// chart by chart over the texels each chart covers, so about 4^-k of the Gaussians
    /// (1.15–1.73 × 4^-k at levels 1–3 on the real captures, where the height window and the
    /// charts' borders leave some unpaired).
    pub lod: u32,
    /// The light a material (phong or latent) texture's bake is shaded under, world frame;
    /// `None`: the texture's own light, turned so that its up (+z) is the world's +y
    /// ([`texture_light_in_world`]). SH textures ignore it.
    pub light: Option<Sh>,
}

/// A texture's own light as a bake applies it without `BakeOptions::light`: turned by the
/// rotation taking the texture's +z (its up) to the world's +y, +x to +x (glTF's up axis).
pub fn texture_light_in_world(light: &Sh) -> Sh {
    let r = glam::DMat3::from_cols(DVec3::X, -DVec3::Z, DVec3::Y);
    crate::core::shading::rotate(light, r)
}

/// The light a bake of `tex` shades its materials under (world frame): `opt.light`, else the
/// texture's own ([`texture_light_in_world`]); `None` for SH textures.
pub fn bake_light(tex: &GaussianTexture, opt: &BakeOptions) -> Option<Sh> {
    match &tex.appearance {
        Appearance::Material(m) => Some(opt.light.clone().unwrap_or_else(|| texture_light_in_world(&m.light))),
        Appearance::Sh(_) => None,
    }
}

/// Highest level of detail a bake takes (blocks of 256 × 256 texels).
pub const MAX_LOD: u32 = 8;

/// Largest UV bounding box one triangle may span, in texels (4096²): far beyond any real chart at
/// any texel size the resolution limit allows, and a bound on the work a single triangle costs.
pub const MAX_UV_BOX_TEXELS: f64 = (1u64 << 24) as f64;

impl Default for BakeOptions {
    fn default() -> Self {
        BakeOptions {
            texel_size: None,
            synth: SynthParams::default(),
            min_opacity: 1.0 / 255.0,
            max_bytes: MemoryBudget::default().0,
            align_charts: true,
            bind: false,
            lod: 0,
            light: None,
        }
    }
}

/// Counts at each step.
#[derive(Clone, Debug, Default, Serialize)]
pub struct BakeReport {
    pub triangles: usize,
    /// Triangles skipped because their world or UV triangle is degenerate.
    pub degenerate_triangles: usize,
    /// Triangles whose UV scale was more than 8× off the mesh's mean and was clamped.
    pub stretched_triangles: usize,
    /// The world length per texel asked for (`BakeOptions::texel_size`, or its default).
    pub texel_size: f64,
    /// The world length per texel the bake used: the mesh's UV scale over the whole number of texels
    /// per UV unit it rounded to (differs from `texel_size` by the rounding).
    pub effective_texel_size: f64,
    /// Texels per UV unit of the virtual texture.
    pub resolution: usize,
    /// Level of detail (0 = every texel; k = about 4^-k of the Gaussians, see `BakeOptions::lod`).
    pub lod: u32,
    pub layers: usize,
    pub texels_covered: usize,
    /// Texel layers synthesized (covered texels × layers).
    pub texel_layers: usize,
    /// Texel layers that became no Gaussian of their own: transparent (below the opacity cut) or,
    /// at a level of detail above 0, merged with others.
    pub dropped_transparent: usize,
    pub gaussians: usize,
    /// Largest ratio of a baked Gaussian's largest to smallest scale (inherited from the
    /// texture: the mapping itself is a rotation and a uniform scale).
    pub max_anisotropy: f64,
    /// Bound on any Gaussian centre's distance from the surface: max over triangles of
    /// S^t × thickness.
    pub max_height: f64,
    /// What chart alignment did (`None` when it was off).
    pub charts: Option<charts::ChartReport>,
    pub seconds: f64,
}

/// What a bake of one texture on one mesh is laid out on: the virtual texture's resolution and
/// the mesh's UV scale, computed once and shared by the CPU bake and the GPU's run-time path
/// (`live`), so both place every Gaussian through the same numbers.
#[derive(Clone, Debug)]
pub struct Layout {
    /// The world length per texel asked for.
    pub texel_size: f64,
    /// The mesh's UV scale k (world units per UV unit): the area-weighted median over triangles of
    /// √(world area / UV area).
    pub uv_scale: f64,
    /// Texels per UV unit.
    pub resolution: usize,
    /// Whole UV units subtracted from every UV so texel coordinates are ≥ 0.
    pub shift: DVec2,
    /// Texture thickness in UV units (L' = L · W / resolution).
    pub thickness: f64,
    /// Total UV area of the triangles.
    pub uv_area: f64,
    /// The mesh's bounding-box diagonal (the scale of the degeneracy test).
    pub diag: f64,
}

/// Lays a bake out: the texel size (default √(surface area) / 256), the mesh's UV scale and the
/// resolution, with every check that refuses a bake before work starts (no UVs or surface, a
/// resolution outside 1..=65536 texels per UV unit, a triangle spanning more than
/// [`MAX_UV_BOX_TEXELS`]).
pub fn layout(mesh: &Mesh, tex: &GaussianTexture, texel_size: Option<f64>) -> Result<Layout, BakeError> {
    let uvt = mesh.uv_triangles.as_ref().ok_or(BakeError::NoUvs)?;
    let world_area = mesh.area();
    let uv_area: f64 = uvt
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| mesh.uvs[i as usize]);
            (b - a).perp_dot(c - a).abs() * 0.5
        })
        .sum();
    if !(world_area > 0.0 && uv_area > 0.0) {
        return Err(BakeError::NoSurface);
    }
    let texel_size = texel_size.unwrap_or(world_area.sqrt() / 256.0);
    if !(texel_size > 0.0 && texel_size.is_finite()) {
        return Err(BakeError::TexelSize(texel_size));
    }
    // The mesh's UV scale (world units per UV unit): the area-weighted median of the
    // per-triangle √(world area / UV area). A plain ratio of totals is dominated by a few
    // triangles with outsized UV area (overlapping or badly mapped charts; the Khronos Duck's
    // total is 5× off its median).
    let per_tri: Vec<(f64, f64)> = (0..mesh.triangles.len())
        .filter_map(|t| {
            let [a, b, c] = uvt[t].map(|i| mesh.uvs[i as usize]);
            let ua = (b - a).perp_dot(c - a).abs() * 0.5;
            let wa = mesh.cross(t).length() * 0.5;
            (ua > 0.0 && wa > 0.0).then(|| ((wa / ua).sqrt(), wa))
        })
        .collect();
    let k = crate::frame::weighted_quantile(per_tri, 0.5);
    if !(k > 0.0 && k.is_finite()) {
        return Err(BakeError::UvScale);
    }
    let res_f = k / texel_size;
    if !(1.0..=65536.0).contains(&res_f) {
        return Err(BakeError::Resolution { texel_size, resolution: res_f });
    }
    let res = (res_f.round() as usize).max(1);
    let rf = res as f64;
    // No triangle may span an unbounded UV box.
    for (ti, tri) in uvt.iter().enumerate() {
        let t = tri.map(|i| mesh.uvs[i as usize]);
        let (a, b) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
        let texels = ((b.x - a.x) * rf + 1.0) * ((b.y - a.y) * rf + 1.0);
        if !(texels <= MAX_UV_BOX_TEXELS) {
            return Err(BakeError::UvBox { triangle: ti, texels, resolution: res, limit: MAX_UV_BOX_TEXELS });
        }
    }
    // UVs may be negative (tiling): shift by whole UV units so texel coordinates are ≥ 0.
    let umin = mesh.uvs.iter().fold(DVec2::splat(f64::INFINITY), |m, p| m.min(*p));
    let shift = DVec2::new(umin.x.floor().min(0.0), umin.y.floor().min(0.0));
    let (lo, hi) = mesh.bounds();
    let diag = (hi - lo).length().max(1e-300);
    Ok(Layout { texel_size, uv_scale: k, resolution: res, shift, thickness: tex.grid().uv_thickness(res), uv_area, diag })
}

pub use crate::core::geometry::{frame_rotation, texture_frame};
use crate::core::geometry::{mirror_normal, reflection};

/// One triangle's part of the mapping (eq. 3): its world and (shifted) UV corners, normal, S^t
/// and R^t.
#[derive(Clone, Debug)]
pub struct TriangleMap {
    /// World corners.
    pub v: [DVec3; 3],
    /// UV corners, shifted by [`Layout::shift`] (UV units).
    pub t: [DVec2; 3],
    /// Unit world normal n^w.
    pub normal: DVec3,
    /// 1 / (UV cross product of the edges).
    pub inv_cross: f64,
    /// S^t, clamped to [k/8, 8k].
    pub st: f64,
    /// Whether S^t was clamped.
    pub stretched: bool,
    /// R^t as a matrix and as a unit quaternion.
    /// The linear part of the mapping's frame change: R^t, or R^t · F for a mirrored triangle (F
    /// the reflection of the texture plane across t̂); what SH coefficients are transformed by.
    pub rt: DMat3,
    /// R^t as a unit quaternion (always a rotation).
    pub rq: DQuat,
    /// For a mirrored triangle (its UV winding opposite to its world winding, as on every
    /// triangle of a UV map laid out clockwise): the unit normal m = t̂ × z of the texture-plane
    /// reflection, in texture space.
    pub mirror: Option<DVec3>,
}

impl TriangleMap {
    /// Triangle `ti`'s map, or `None` when its world or UV triangle is degenerate.
    pub fn new(mesh: &Mesh, lay: &Layout, ti: usize) -> Option<TriangleMap> {
        let uvt = mesh.uv_triangles.as_ref()?;
        let (diag, k) = (lay.diag, lay.uv_scale);
        let v = mesh.triangles[ti].map(|i| mesh.positions[i as usize]);
        let t = uvt[ti].map(|i| mesh.uvs[i as usize] - lay.shift);
        let nw = (v[1] - v[0]).cross(v[2] - v[0]);
        let uv_cross = (t[1] - t[0]).perp_dot(t[2] - t[0]);
        let wper = (v[1] - v[0]).length() + (v[2] - v[1]).length() + (v[0] - v[2]).length();
        let uper = (t[1] - t[0]).length() + (t[2] - t[1]).length() + (t[0] - t[2]).length();
        if nw.length() <= 1e-12 * diag * diag || uv_cross.abs() <= 1e-14 || uper <= 1e-12 || wper <= 0.0 {
            return None;
        }
        let nw = nw.normalize();
        // S^t far from the mesh's mean scale k means a (nearly) collapsed UV triangle: its
        // Gaussians would be blown up. Clamp to [k/8, 8k] and count it.
        let st_raw = wper / uper;
        let st = st_raw.clamp(k / 8.0, 8.0 * k);
        let rt = frame_rotation(v, t, nw);
        let rq = DQuat::from_mat3(&rt).normalize();
        // A mirrored UV triangle maps the texture through a reflection: positions follow it through
        // the barycentrics, so every direction a Gaussian holds must follow it too (else its
        // orientation jumps at every edge of a mirrored chart; see `place`).
        let mirror = mirror_normal(t);
        let rt = match mirror {
            Some(m) => rt * reflection(m),
            None => rt,
        };
        Some(TriangleMap { v, t, normal: nw, inv_cross: 1.0 / uv_cross, st, stretched: st != st_raw, rt, rq, mirror })
    }

    /// The texture-space rotation that, followed by R^t, maps a Gaussian with rotation `q` as the
    /// triangle maps the texture: `q` itself, or for a mirrored triangle F·q·D (F the texture-plane
    /// reflection, D the flip of the Gaussian's own z axis, which leaves its ellipsoid unchanged),
    /// a rotation since both reflect: F·q·D = F·Refl(n)·q = (m ⊗ n)·q with n = q·ẑ, the two
    /// reflections composed as the product of the pure quaternions of their normals.
    pub fn unmirror(&self, q: DQuat) -> DQuat {
        crate::core::geometry::unmirror(self.mirror, q)
    }

    /// Barycentrics of the UV point `uv` (shifted UV units) in this triangle, unclamped.
    pub fn barycentrics(&self, uv: DVec2) -> DVec3 {
        let t = &self.t;
        let b1 = (uv - t[0]).perp_dot(t[2] - t[0]) * self.inv_cross;
        let b2 = (t[1] - t[0]).perp_dot(uv - t[0]) * self.inv_cross;
        DVec3::new(1.0 - b1 - b2, b1, b2)
    }

    /// Maps a texel Gaussian (its texel centre `c` in UV units and height, offset, scale and
    /// rotation in texture units) onto the surface through this triangle alone: world mean, scale
    /// and rotation, or `None` if any is not finite. A UV outside the triangle is clamped onto it
    /// (the bake itself first walks to the triangle that holds it, [`locate`]).
    pub fn place(&self, c: DVec3, off: Vec3, sc: Vec3, rot: Quat) -> Option<(DVec3, DVec3, DQuat)> {
        let uv = DVec2::new(c.x + off.x as f64, c.y + off.y as f64);
        self.place_at(self.barycentrics(uv), c.z + off.z as f64, sc, rot)
    }

    /// [`TriangleMap::place`] at barycentrics `b` (clamped onto the triangle,
    /// [`crate::core::geometry::clamp_barycentrics`]) and texture height `mz`.
    pub fn place_at(&self, b: DVec3, mz: f64, sc: Vec3, rot: Quat) -> Option<(DVec3, DVec3, DQuat)> {
        let b = crate::core::geometry::clamp_barycentrics(b);
        let p = self.v[0] * b.x + self.v[1] * b.y + self.v[2] * b.z + self.normal * (self.st * mz);
        let scale = sc.as_dvec3() * self.st;
        let q = (self.rq * self.unmirror(rot.as_dquat())).normalize();
        (p.is_finite() && scale.is_finite() && q.is_finite()).then_some((p, scale, q))
    }
}

/// Steps [`locate`] takes across edges before it settles for clamping.
pub const LOCATE_STEPS: usize = 8;

/// The triangle whose UV triangle holds `uv`, found by walking from triangle `ti` across edges
/// its chart continues over (`neighbours`, from [`charts::uv_neighbours`]), and `uv`'s
/// barycentrics in it. Eq. 3 maps a Gaussian by the triangle that holds *its* UV, not its texel
/// centre's: a texel near an edge holds Gaussians whose offsets reach into the neighbour, and
/// mapping them by the centre's triangle (clamped onto it) bends a tall column along that
/// triangle's normal and squeezes what crosses onto the edge — a mapping that is not a function
/// of (UV, height), so no texture resampled on another grid (`texturize --mesh`) bakes back the
/// same. At a chart's border, or after [`LOCATE_STEPS`] steps, the last triangle (clamped).
pub fn locate<'m>(
    maps: &impl Fn(usize) -> Option<&'m TriangleMap>,
    neighbours: &[[u32; 3]],
    ti: usize,
    uv: DVec2,
) -> Option<(usize, DVec3)> {
    let mut cur = ti;
    let mut b = maps(cur)?.barycentrics(uv);
    for _ in 0..LOCATE_STEPS {
        let k = if b.x <= b.y && b.x <= b.z {
            0
        } else if b.y <= b.z {
            1
        } else {
            2
        };
        if b[k] >= 0.0 {
            break;
        }
        let next = neighbours[cur][k];
        let Some(m) = (next != u32::MAX).then(|| maps(next as usize)).flatten() else { break };
        cur = next as usize;
        b = m.barycentrics(uv);
    }
    Some((cur, b))
}

/// The mesh a bake with `opt` synthesizes on: `mesh` itself, or with its UVs replaced by the
/// chart-aligned synthesis coordinates ([`charts::align`]) when `opt.align_charts` is set.
pub fn synthesis_mesh<'m>(mesh: &'m Mesh, opt: &BakeOptions) -> (std::borrow::Cow<'m, Mesh>, Option<charts::ChartReport>) {
    if opt.align_charts && mesh.uv_triangles.is_some() {
        let (m, r) = charts::aligned_mesh(mesh);
        (std::borrow::Cow::Owned(m), r)
    } else {
        (std::borrow::Cow::Borrowed(mesh), None)
    }
}

/// What a bake will make, known before it runs ([`estimate`]).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Estimate {
    /// Expected Gaussians: covered texels (UV area × resolution²) × layers × the exemplar's share of
    /// texel-layers opaque enough to keep.
    pub gaussians: f64,
    /// Expected memory of the result and the bake's working lists.
    pub bytes: f64,
    /// Texels per UV unit.
    pub resolution: usize,
    /// The world length per texel asked for (the default when none was).
    pub texel_size: f64,
    /// The level of detail (the Gaussians times the share the level keeps on the exemplar,
    /// [`crate::synth::lod::level_share`]).
    pub lod: u32,
}

fn estimate_on(lay: &Layout, tex: &GaussianTexture, opt: &BakeOptions) -> Estimate {
    let rf = lay.resolution as f64;
    let kept = tex.opacities.iter().filter(|&&o| o >= opt.min_opacity).count() as f64 / tex.texel_count().max(1) as f64;
    let gaussians =
        lay.uv_area * rf * rf * kept * tex.layers as f64 * crate::synth::lod::level_share(tex, opt.lod.min(MAX_LOD), opt.min_opacity);
    // The output, and the first pass's list of covered texels (24 bytes each).
    let bytes = gaussians * crate::core::budget::splat_bytes(tex.appearance.sh_degree()) + lay.uv_area * rf * rf * 24.0;
    Estimate { gaussians, bytes, resolution: lay.resolution, texel_size: lay.texel_size, lod: opt.lod }
}

/// What baking `tex` onto `mesh` with `opt` will make (Gaussians, memory), from the layout alone: no
/// synthesis. Within a few per cent of the bake's count where the exemplar's opacity is even
/// across it (measured: spot, the lawn texture).
pub fn estimate(mesh: &Mesh, tex: &GaussianTexture, opt: &BakeOptions) -> Result<Estimate, BakeError> {
    let (mesh, _) = synthesis_mesh(mesh, opt);
    Ok(estimate_on(&layout(&mesh, tex, opt.texel_size)?, tex, opt))
}

/// The widest a level's texel may be on screen, in pixels, for `--screen-size` to choose that
/// level. Half a pixel, not one: at one pixel the merges still show (at the top of the ranges a
/// one-pixel rule gives, lawn G's level 1 at 128 px measured 29.2 dB and its level 2 at 64 px 28.0
/// against the full bake, where half a pixel keeps every level 1 and 2 of the real captures at
/// 30.2 dB or more; the figures are in `synth::lod`).
pub const LOD_TEXEL_PIXELS: f64 = 0.5;

/// What a bake's level of detail is chosen for ([`choose_lod`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LodTarget {
    /// This level.
    Level(u32),
    /// The lowest level whose expected Gaussians are at most this many.
    MaxGaussians(f64),
    /// The object's size on screen, in pixels along its bounding box's diagonal: the highest
    /// level whose texel is no wider than [`LOD_TEXEL_PIXELS`] of a pixel there.
    ScreenSize(f64),
}

/// The level of detail `target` asks for, baking `tex` onto `mesh` with `opt` (its `lod` is
/// ignored), from the layout alone.
pub fn choose_lod(mesh: &Mesh, tex: &GaussianTexture, opt: &BakeOptions, target: LodTarget) -> Result<u32, BakeError> {
    let (smesh, _) = synthesis_mesh(mesh, opt);
    let lay = layout(&smesh, tex, opt.texel_size)?;
    Ok(match target {
        LodTarget::Level(k) => k,
        LodTarget::MaxGaussians(n) => {
            (0..=MAX_LOD).find(|&k| estimate_on(&lay, tex, &BakeOptions { lod: k, ..opt.clone() }).gaussians <= n).unwrap_or(MAX_LOD)
        }
        LodTarget::ScreenSize(pixels) => {
            let (lo, hi) = mesh.bounds();
            let pixel = (hi - lo).length() / pixels.max(1.0);
            let texel = lay.uv_scale / lay.resolution as f64;
            let k = (pixel * LOD_TEXEL_PIXELS / texel).log2().floor();
            if k.is_finite() {
                k.clamp(0.0, MAX_LOD as f64) as u32
            } else {
                0
            }
        }
    })
}

/// Bakes `tex` onto `mesh` (which must have UVs).
pub fn bake(mesh: &Mesh, tex: &GaussianTexture, opt: &BakeOptions) -> Result<(Splats, BakeReport), BakeError> {
    let t0 = std::time::Instant::now();
    let mut laps = crate::core::timing::Laps::new("bake");
    let (mesh, chart_report) = synthesis_mesh(mesh, opt);
    let mesh = &*mesh;
    laps.lap("charts");
    let lay = layout(mesh, tex, opt.texel_size)?;
    let res = lay.resolution;
    laps.lap("layout");
    let syn = Synthesizer::new(tex, opt.synth.clone(), res)?;
    laps.lap("synthesizer");
    let rf = res as f64;
    let layers = tex.layers;
    let per = crate::core::convention::sh_coeffs(tex.appearance.sh_degree());
    let grid = tex.grid();
    // Bound the work before doing it: the expected output must fit the memory budget.
    let est = estimate_on(&lay, tex, opt);
    MemoryBudget(opt.max_bytes).check(&format!("the bake's {:.3e} Gaussians", est.gaussians), est.bytes)?;
    let lod = opt.lod;
    if lod > MAX_LOD {
        return Err(BakeError::Lod(lod));
    }
    // Layers outside a texel's occupancy mask are skipped unsynthesized (exact for a positive
    // cut, see `Synthesizer::sources`).
    let skip_empty = opt.min_opacity > 1e-5;
    let material = match &tex.appearance {
        Appearance::Material(m) => Some(&m.model),
        Appearance::Sh(_) => None,
    };
    let has_material = material.is_some();

    // Two passes over the triangles, both parallel. The first maps each triangle, lists the
    // texels it covers and counts the Gaussians it will keep (opacity only); the output is then
    // allocated once, exactly, and cut into one disjoint slice per triangle, which the second
    // pass fills in place: no per-Gaussian allocation, no copy of the result.
    struct Plan {
        index: usize,
        map: Option<TriangleMap>,
        /// Covered texels (row, column), the layers kept there (bit l; layers past 64 are
        /// decided again in the second pass) and their patch (computed once).
        cells: Vec<(usize, usize, u64, Patch)>,
        /// At a level of detail above 0: the merges this triangle places (those of the blocks
        /// where it is its chart's lowest-numbered covering triangle).
        merged: Vec<crate::synth::lod::MergedTexel>,
        kept: usize,
    }
    let mut plans: Vec<Plan> = (0..mesh.triangles.len())
        .into_par_iter()
        .map(|ti| {
            let Some(map) = TriangleMap::new(mesh, &lay, ti) else {
                return Plan { index: ti, map: None, cells: Vec::new(), merged: Vec::new(), kept: 0 };
            };
            let mut raw = Vec::new();
            raster(map.t.map(|p| p * rf), &mut raw);
            if lod > 0 {
                // The texels it covers; the merges are made below, block by block.
                let cells =
                    raw.iter().filter(|&&(i, j)| i >= 0 && j >= 0).map(|&(i, j)| (i as usize, j as usize, 0, Patch::EMPTY)).collect();
                return Plan { index: ti, map: Some(map), cells, merged: Vec::new(), kept: 0 };
            }
            let mut cells: Vec<(usize, usize, u64, Patch)> = raw
                .into_iter()
                .filter(|&(i, j)| i >= 0 && j >= 0)
                .map(|(i, j)| (i as usize, j as usize, 0, syn.patch(i as usize, j as usize)))
                .collect();
            let mut kept = 0;
            for (i, j, keep, patch) in &mut cells {
                let (patch, src) = (*patch, syn.sources(patch, *i, *j));
                let mask = if skip_empty { src.mask } else { u64::MAX };
                for l in 0..layers {
                    // The same predicate as `texel_with_sources`' cut (`!(o < cut)` would keep NaN).
                    if (l >= 64 || mask & (1 << l) != 0) && syn.opacity_with_sources(&patch, &src, l) >= opt.min_opacity {
                        kept += 1;
                        *keep |= 1u64.checked_shl(l as u32).unwrap_or(0);
                    }
                }
            }
            Plan { index: ti, map: Some(map), cells, merged: Vec::new(), kept }
        })
        .collect();
    let neighbours = charts::uv_neighbours(mesh);
    if lod > 0 {
        // Each block merges, chart by chart, the texels that chart's triangles cover there (what
        // the full bake keeps): a block across a chart's border or two charts' gutter keeps only
        // its covered texels and never joins two charts (nor the two halves of a mirrored one).
        // The lowest-numbered covering triangle of the chart places the merges.
        let chart = charts::uv_charts(&neighbours);
        // (block row, block column, chart, row, column, triangle), sorted: groups and their
        // order do not depend on the thread count.
        type Key = (usize, usize, u64, usize, usize, usize);
        let mut keys: Vec<Key> = plans
            .iter()
            .flat_map(|p| {
                // Mirrored halves share their UVs: each UV winding is its own sheet.
                let c = 2 * chart[p.index] as u64 + p.map.as_ref().is_some_and(|m| m.inv_cross < 0.0) as u64;
                p.cells.iter().map(move |&(i, j, _, _)| (i >> lod, j >> lod, c, i, j, p.index))
            })
            .collect();
        keys.par_sort_unstable();
        let groups: Vec<&[Key]> = keys.chunk_by(|a, b| (a.0, a.1, a.2) == (b.0, b.1, b.2)).collect();
        let merged: Vec<(usize, Vec<crate::synth::lod::MergedTexel>)> = groups
            .par_iter()
            .map(|g| {
                let owner = g.iter().map(|t| t.5).min().unwrap_or(g[0].5);
                let mut texels: Vec<(usize, usize)> = g.iter().map(|t| (t.3, t.4)).collect();
                texels.dedup();
                let mut out = Vec::new();
                crate::synth::lod::merged_block_of(&syn, lod, g[0].0, g[0].1, Some(&texels), opt.min_opacity, &mut out);
                (owner, out)
            })
            .collect();
        for (owner, m) in merged {
            // `plans` is in triangle order.
            plans[owner].merged.extend(m);
        }
        for p in &mut plans {
            p.kept = p.merged.len();
        }
    }
    let total: usize = plans.iter().map(|p| p.kept).sum();
    let maps = |t: usize| plans[t].map.as_ref();
    laps.lap("plan");
    let degree = tex.appearance.sh_degree();
    use crate::core::memory::filled;
    let mut out = Splats {
        positions: filled(total, glam::Vec3::ZERO),
        scales: filled(total, DVec3::ZERO),
        rotations: filled(total, Quat::IDENTITY),
        opacities: filled(total, 0.0),
        sh: Sh { degree, coeffs: filled(total * per, [0.0; 3]) },
        ..Splats::with_capacity(0, degree)
    };
    struct Slot<'s> {
        pos: &'s mut [glam::Vec3],
        scale: &'s mut [DVec3],
        rot: &'s mut [Quat],
        op: &'s mut [f64],
        sh: &'s mut [[f32; 3]],
        /// With `opt.bind`: the triangle that placed each Gaussian and its barycentrics there.
        tri: &'s mut [u32],
        bary: &'s mut [[f32; 2]],
        /// Material textures: each Gaussian's Phong values, normal in the world frame.
        mat: &'s mut [[f32; crate::core::texture::LATENT_DIM]],
    }
    if opt.bind && mesh.triangles.len() > bind::MAX_TRIANGLES {
        return Err(crate::error::BindError::TooManyTriangles(mesh.triangles.len()).into());
    }
    let bound = if opt.bind { total } else { 0 };
    let (mut bind_tri, mut bind_bary) = (filled(bound, 0u32), filled(bound, [0.0f32; 2]));
    let mut mat_out = filled(if has_material { total } else { 0 }, [0.0f32; crate::core::texture::LATENT_DIM]);
    let mut slots = Vec::with_capacity(plans.len());
    {
        let (mut pos, mut scale, mut rot) = (&mut out.positions[..], &mut out.scales[..], &mut out.rotations[..]);
        let (mut op, mut sh) = (&mut out.opacities[..], &mut out.sh.coeffs[..]);
        let (mut tri, mut bary) = (&mut bind_tri[..], &mut bind_bary[..]);
        let mut mat = &mut mat_out[..];
        for p in &plans {
            let n = p.kept;
            let (a, r) = std::mem::take(&mut pos).split_at_mut(n);
            pos = r;
            let (b, r) = std::mem::take(&mut scale).split_at_mut(n);
            scale = r;
            let (c, r) = std::mem::take(&mut rot).split_at_mut(n);
            rot = r;
            let (d, r) = std::mem::take(&mut op).split_at_mut(n);
            op = r;
            let (e, r) = std::mem::take(&mut sh).split_at_mut(n * per);
            sh = r;
            let nb = if opt.bind { n } else { 0 };
            let (f, r) = std::mem::take(&mut tri).split_at_mut(nb);
            tri = r;
            let (g, r) = std::mem::take(&mut bary).split_at_mut(nb);
            bary = r;
            let (h, r) = std::mem::take(&mut mat).split_at_mut(if has_material { n } else { 0 });
            mat = r;
            slots.push(Slot { pos: a, scale: b, rot: c, op: d, sh: e, tri: f, bary: g, mat: h });
        }
    }
    struct Stats {
        dropped: usize,
        aniso: f64,
    }
    let stats: Vec<Stats> = plans
        .par_iter()
        .zip(slots.into_par_iter())
        .map(|(plan, slot)| {
            let mut st = Stats { dropped: 0, aniso: 1.0 };
            let Some(map) = &plan.map else { return st };
            let shr = (per > 1).then(|| ShRotation::new(map.rt));
            // The neighbours' SH rotations this triangle's Gaussians reach into (a few at most).
            let mut reached: Vec<(usize, ShRotation)> = Vec::new();
            let mut colour = [[0.0f32; 3]; 16];
            let mut lat = [0.0f32; crate::core::texture::LATENT_DIM];
            let mut k = 0;
            // Places one texel of the virtual texture, given at its UV point and height: the
            // triangle whose UV holds the point maps it (eq. 3).
            let mut emit = |uv: DVec2, h: f64, sc: Vec3, rot: Quat, o: f32, colour: &[[f32; 3]], lat: &[f32; 8], st: &mut Stats| {
                if k == plan.kept {
                    // Cannot happen (both passes apply one predicate); never write past the slice.
                    return;
                }
                // Counted as kept in the first pass; a non-finite mapping (which finite inputs
                // do not produce) is marked with opacity −1 and removed after this pass.
                let (tj, b) = locate(&maps, &neighbours, plan.index, uv).unwrap_or((plan.index, map.barycentrics(uv)));
                let on = maps(tj).unwrap_or(map);
                let (p, scale, q, o) = match on.place_at(b, h, sc, rot) {
                    Some((p, scale, q)) => (p, scale, q, o as f64),
                    None => {
                        st.dropped += 1;
                        (map.v[0], DVec3::ONE, DQuat::IDENTITY, -1.0)
                    }
                };
                st.aniso = st.aniso.max(scale.max_element() / scale.min_element().max(scale.max_element() * 1e-12));
                slot.pos[k] = p.as_vec3();
                slot.scale[k] = scale;
                slot.rot[k] = q.as_quat();
                slot.op[k] = o;
                if opt.bind {
                    // As `place_at` uses them: clamped into the triangle.
                    let b = crate::core::geometry::clamp_barycentrics(b);
                    slot.tri[k] = tj as u32;
                    slot.bary[k] = [b.y as f32, b.z as f32];
                }
                if let Some(model) = material {
                    // Phong values (decoded latents); the normal turned into the world frame by
                    // the map's linear part (R^t, or R^t·F where mirrored), like the SH.
                    let mut v = crate::core::shading::phong_values(model, lat);
                    let n = (on.rt * DVec3::new(v[5] as f64, v[6] as f64, v[7] as f64)).normalize_or(on.normal);
                    (v[5], v[6], v[7]) = (n.x as f32, n.y as f32, n.z as f32);
                    slot.mat[k] = v;
                }
                let c = &mut slot.sh[k * per..(k + 1) * per];
                if !has_material {
                    c.copy_from_slice(&colour[..per]);
                    if tj == plan.index {
                        if let Some(r) = &shr {
                            r.apply(c);
                        }
                    } else if per > 1 {
                        let at = match reached.iter().position(|r| r.0 == tj) {
                            Some(k) => k,
                            None => {
                                reached.push((tj, ShRotation::new(on.rt)));
                                reached.len() - 1
                            }
                        };
                        reached[at].1.apply(c);
                    }
                }
                k += 1;
            };
            for m in &plan.merged {
                let (uv, h) = (DVec2::new(m.position.x, m.position.y), m.position.z);
                emit(uv, h, m.scale.as_vec3(), m.rotation, m.opacity, &m.colour[..per], &m.latent, &mut st);
            }
            for &(i, j, keep, patch) in &plan.cells {
                if lod > 0 {
                    break;
                }
                let src = syn.sources(&patch, i, j);
                for l in 0..layers {
                    if l < 64 && keep & (1 << l) == 0 {
                        continue;
                    }
                    let Some((off, sc, rot, o)) = syn.texel_with_sources(&patch, &src, l, opt.min_opacity, &mut colour[..per], &mut lat)
                    else {
                        continue;
                    };
                    let c = grid.uv_center(l, i, j, res);
                    let uv = DVec2::new(c.x + off.x as f64, c.y + off.y as f64);
                    emit(uv, c.z + off.z as f64, sc, rot, o, &colour[..per], &lat, &mut st);
                }
            }
            debug_assert_eq!(k, plan.kept);
            st
        })
        .collect();
    laps.lap("fill");
    let mut rep = BakeReport {
        triangles: mesh.triangles.len(),
        texel_size: lay.texel_size,
        effective_texel_size: lay.uv_scale / res as f64,
        resolution: res,
        lod,
        layers,
        charts: chart_report,
        ..Default::default()
    };
    for (p, st) in plans.iter().zip(&stats) {
        let texels = p.cells.len();
        rep.texels_covered += texels;
        rep.dropped_transparent += (texels * layers).saturating_sub(p.kept) + st.dropped;
        match &p.map {
            None => rep.degenerate_triangles += 1,
            Some(m) => {
                rep.stretched_triangles += m.stretched as usize;
                rep.max_height = rep.max_height.max(m.st * lay.thickness);
            }
        }
        rep.max_anisotropy = rep.max_anisotropy.max(st.aniso);
    }
    if stats.iter().any(|s| s.dropped > 0) {
        let keep: Vec<usize> = (0..out.len()).filter(|&i| out.opacities[i] >= 0.0).collect();
        out = out.select(&keep);
        if has_material {
            mat_out = keep.iter().map(|&i| mat_out[i]).collect();
        }
        if opt.bind {
            bind_tri = keep.iter().map(|&i| bind_tri[i]).collect();
            bind_bary = keep.iter().map(|&i| bind_bary[i]).collect();
        }
    }
    if opt.bind {
        out.extra = bind::columns(mesh, &out, &bind_tri, &bind_bary);
        laps.lap("bind");
    }
    if let Some(light) = bake_light(tex, opt) {
        // Shaded under the scene's light (or the texture's own) into SH radiance, so clients
        // that know only SH colour show the relit asset; the materials travel as columns.
        out.sh = crate::core::shading::relight(&mat_out, &light, 3);
        out.extra.extend(crate::core::shading::phong_to_columns(&mat_out));
        laps.lap("relight");
    }
    rep.texel_layers = rep.texels_covered * layers;
    rep.gaussians = out.len();
    rep.seconds = t0.elapsed().as_secs_f64();
    Ok((out, rep))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_edges_cover_each_texel_once() {
        // Two triangles splitting a 8×8 square: 64 texels, none twice.
        let (a, b, c, d) = (DVec2::ZERO, DVec2::new(8.0, 0.0), DVec2::new(8.0, 8.0), DVec2::new(0.0, 8.0));
        let mut cells = Vec::new();
        raster([a, b, c], &mut cells);
        raster([a, c, d], &mut cells);
        cells.sort();
        let n = cells.len();
        cells.dedup();
        assert_eq!((n, cells.len()), (64, 64));
        // Clockwise input is handled too.
        let mut cw = Vec::new();
        raster([a, c, b], &mut cw);
        assert_eq!(cw.len(), 36);
    }
}
