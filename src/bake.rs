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
//! triangle; the world mean is `Σ b_k v_k + S^t μ_z n^w`; rotation `R^t q`; scale `S^t s`; SH
//! coefficients rotated by R^t. `S^t` = world perimeter / UV perimeter. `R^t` maps the UV frame
//! `[t̂, t̂ × n^t, n^t]` (n^t = +z, t̂ the first UV edge) onto the surface frame `[ê, ê × n^w, n^w]`
//! (ê the first world edge). Both frames are built from unit, orthogonal vectors, so R^t is a
//! rotation; the reference code's frame uses the raw second edge instead of `ê × n^w`, which is
//! not orthogonal to ê on non-right triangles and shears every Gaussian mapped through it.
//!
//! **Hard cases.** Triangles whose world or UV area is (relatively) zero, or whose perimeter
//! vanishes, are skipped and counted; a triangle whose S^t is more than 8× off the mesh's mean
//! UV scale (a collapsed UV triangle) has it clamped, and barycentrics are clamped onto the
//! triangle, so no Gaussian is blown up or flung off the surface; world positions are computed in f64 relative to nothing
//! but the mesh's own f64 vertices; every output value is checked finite.

use crate::core::budget::MemoryBudget;
use crate::core::geometry::raster;
use crate::core::mesh::Mesh;
use crate::core::sh::ShRotation;
use crate::core::splats::{Sh, Splats};
use crate::core::texture::{Appearance, GaussianTexture};
use crate::error::BakeError;
use crate::synth::{SynthParams, Synthesizer};
use glam::{DMat3, DQuat, DVec2, DVec3};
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
}

/// Largest UV bounding box one triangle may span, in texels (4096²): far beyond any real chart at
/// any texel size the resolution limit allows, and a bound on the work a single triangle costs.
pub const MAX_UV_BOX_TEXELS: f64 = (1u64 << 24) as f64;

impl Default for BakeOptions {
    fn default() -> Self {
        BakeOptions { texel_size: None, synth: SynthParams::default(), min_opacity: 1.0 / 255.0, max_bytes: MemoryBudget::default().0 }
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
    pub layers: usize,
    pub texels_covered: usize,
    /// Texel layers synthesized (covered texels × layers).
    pub texel_layers: usize,
    pub dropped_transparent: usize,
    pub gaussians: usize,
    /// Largest ratio of a baked Gaussian's largest to smallest scale (inherited from the
    /// texture: the mapping itself is a rotation and a uniform scale).
    pub max_anisotropy: f64,
    /// Bound on any Gaussian centre's distance from the surface: max over triangles of
    /// S^t × thickness.
    pub max_height: f64,
    pub seconds: f64,
}

/// Bakes `tex` onto `mesh` (which must have UVs).
pub fn bake(mesh: &Mesh, tex: &GaussianTexture, opt: &BakeOptions) -> Result<(Splats, BakeReport), BakeError> {
    let t0 = std::time::Instant::now();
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
    let texel_size = opt.texel_size.unwrap_or(world_area.sqrt() / 256.0);
    if !(texel_size > 0.0 && texel_size.is_finite()) {
        return Err(BakeError::TexelSize(texel_size));
    }
    // The mesh's UV scale (world units per UV unit): the area-weighted median of the
    // per-triangle √(world area / UV area). A plain ratio of totals is dominated by a few
    // triangles with outsized UV area (overlapping or badly mapped charts; the Khronos Duck's
    // total is 5× off its median).
    let mut per_tri: Vec<(f64, f64)> = (0..mesh.triangles.len())
        .filter_map(|t| {
            let [a, b, c] = uvt[t].map(|i| mesh.uvs[i as usize]);
            let ua = (b - a).perp_dot(c - a).abs() * 0.5;
            let wa = mesh.cross(t).length() * 0.5;
            (ua > 0.0 && wa > 0.0).then(|| ((wa / ua).sqrt(), wa))
        })
        .collect();
    let k = crate::frame::weighted_quantile(std::mem::take(&mut per_tri), 0.5);
    if !(k > 0.0 && k.is_finite()) {
        return Err(BakeError::UvScale);
    }
    let res_f = k / texel_size;
    if !(1.0..=65536.0).contains(&res_f) {
        return Err(BakeError::Resolution { texel_size, resolution: res_f });
    }
    let res = (res_f.round() as usize).max(1);
    let syn = Synthesizer::new(tex, opt.synth.clone(), res)?;
    // UVs may be negative (tiling): shift by whole UV units so texel coordinates are ≥ 0.
    let umin = mesh.uvs.iter().fold(DVec2::splat(f64::INFINITY), |m, p| m.min(*p));
    let shift = DVec2::new(umin.x.floor().min(0.0), umin.y.floor().min(0.0));
    let rf = res as f64;
    let layers = tex.layers;
    let per = crate::core::convention::sh_coeffs(tex.appearance.sh_degree());
    let grid = tex.grid();
    let thickness = grid.uv_thickness(res);
    let (lo, hi) = mesh.bounds();
    let diag = (hi - lo).length().max(1e-300);
    // Bound the work before doing it: no triangle may span an unbounded UV box, and the expected
    // output (covered texels × layers × the exemplar's share of texels opaque enough to keep) must
    // fit the memory budget.
    for (ti, tri) in uvt.iter().enumerate() {
        let t = tri.map(|i| mesh.uvs[i as usize]);
        let (a, b) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
        let texels = ((b.x - a.x) * rf + 1.0) * ((b.y - a.y) * rf + 1.0);
        if !(texels <= MAX_UV_BOX_TEXELS) {
            return Err(BakeError::UvBox { triangle: ti, texels, resolution: res, limit: MAX_UV_BOX_TEXELS });
        }
    }
    let kept = tex.opacities.iter().filter(|&&o| o >= opt.min_opacity).count() as f64 / tex.texel_count().max(1) as f64;
    let gaussians = uv_area * rf * rf * kept * layers as f64;
    let bytes = gaussians * crate::core::budget::splat_bytes(tex.appearance.sh_degree());
    MemoryBudget(opt.max_bytes).check(&format!("the bake's {gaussians:.3e} Gaussians"), bytes)?;

    struct Part {
        splats: Splats,
        covered: usize,
        dropped: usize,
        degenerate: bool,
        stretched: bool,
        aniso: f64,
        height: f64,
    }
    let parts: Vec<Part> = (0..mesh.triangles.len())
        .into_par_iter()
        .map(|ti| {
            let mut part = Part {
                splats: Splats::with_capacity(0, tex.appearance.sh_degree()),
                covered: 0,
                dropped: 0,
                degenerate: false,
                stretched: false,
                aniso: 1.0,
                height: 0.0,
            };
            let v = mesh.triangles[ti].map(|i| mesh.positions[i as usize]);
            let t = uvt[ti].map(|i| mesh.uvs[i as usize] - shift);
            let nw = (v[1] - v[0]).cross(v[2] - v[0]);
            let uv_cross = (t[1] - t[0]).perp_dot(t[2] - t[0]);
            let wper = (v[1] - v[0]).length() + (v[2] - v[1]).length() + (v[0] - v[2]).length();
            let uper = (t[1] - t[0]).length() + (t[2] - t[1]).length() + (t[0] - t[2]).length();
            if nw.length() <= 1e-12 * diag * diag || uv_cross.abs() <= 1e-14 || uper <= 1e-12 || wper <= 0.0 {
                part.degenerate = true;
                return part;
            }
            let nw = nw.normalize();
            // S^t far from the mesh's mean scale k means a (nearly) collapsed UV triangle: its
            // Gaussians would be blown up. Clamp to [k/8, 8k] and count it.
            let st_raw = wper / uper;
            let st = st_raw.clamp(k / 8.0, 8.0 * k);
            part.stretched = st != st_raw;
            part.height = st * thickness;
            let e = (v[1] - v[0]).normalize();
            let fw = DMat3::from_cols(e, e.cross(nw), nw);
            let tt = (t[1] - t[0]).normalize().extend(0.0);
            let ft = DMat3::from_cols(tt, tt.cross(DVec3::Z), DVec3::Z);
            let rt = fw * ft.transpose();
            let rq = DQuat::from_mat3(&rt).normalize();
            let shr = ShRotation::new(rt);
            let mut cells = Vec::new();
            raster(t.map(|p| p * rf), &mut cells);
            part.covered = cells.len();
            let inv = 1.0 / uv_cross;
            let mut colour = [[0.0f32; 3]; 16];
            let mut latent = [0.0f32; crate::core::texture::LATENT_DIM];
            for &(i, j) in &cells {
                if i < 0 || j < 0 {
                    continue;
                }
                let patch = syn.patch(i as usize, j as usize);
                for l in 0..layers {
                    let Some((off, sc, rot, op)) =
                        syn.texel_with_patch(&patch, l, i as usize, j as usize, opt.min_opacity, &mut colour[..per], &mut latent)
                    else {
                        part.dropped += 1;
                        continue;
                    };
                    let c = grid.uv_center(l, i as usize, j as usize, res);
                    let uv = DVec2::new(c.x + off.x as f64, c.y + off.y as f64);
                    // Barycentrics of uv in the UV triangle.
                    let b1 = (uv - t[0]).perp_dot(t[2] - t[0]) * inv;
                    let b2 = (t[1] - t[0]).perp_dot(uv - t[0]) * inv;
                    // A texel's offset can leave a thin UV triangle, where barycentrics
                    // extrapolate without bound: clamp them onto the triangle.
                    let b = DVec3::new(1.0 - b1 - b2, b1, b2).max(DVec3::ZERO);
                    let (b0, b1, b2) = (b.x / b.element_sum(), b.y / b.element_sum(), b.z / b.element_sum());
                    let mz = c.z + off.z as f64;
                    let p = v[0] * b0 + v[1] * b1 + v[2] * b2 + nw * (st * mz);
                    let scale = sc.as_dvec3() * st;
                    let q = (rq * rot.as_dquat()).normalize();
                    if !(p.is_finite() && scale.is_finite() && q.is_finite()) {
                        part.dropped += 1;
                        continue;
                    }
                    part.aniso = part.aniso.max(scale.max_element() / scale.min_element().max(scale.max_element() * 1e-12));
                    part.splats.positions.push(p.as_vec3());
                    part.splats.scales.push(scale);
                    part.splats.rotations.push(q.as_quat());
                    part.splats.opacities.push(op as f64);
                    let start = part.splats.sh.coeffs.len();
                    match &tex.appearance {
                        Appearance::Sh(_) => part.splats.sh.coeffs.extend_from_slice(&colour[..per]),
                        Appearance::Latent(_) => part.splats.sh.coeffs.extend(std::iter::repeat_n([0.0; 3], per)),
                    }
                    shr.apply(&mut part.splats.sh.coeffs[start..]);
                }
            }
            part
        })
        .collect();
    let total: usize = parts.iter().map(|p| p.splats.len()).sum();
    let mut out = Splats::with_capacity(total, tex.appearance.sh_degree());
    out.sh = Sh { degree: tex.appearance.sh_degree(), coeffs: Vec::with_capacity(total * per) };
    let mut rep = BakeReport {
        triangles: mesh.triangles.len(),
        texel_size,
        effective_texel_size: k / res as f64,
        resolution: res,
        layers,
        ..Default::default()
    };
    for p in parts {
        rep.texels_covered += p.covered;
        rep.dropped_transparent += p.dropped;
        rep.degenerate_triangles += p.degenerate as usize;
        rep.stretched_triangles += p.stretched as usize;
        rep.max_anisotropy = rep.max_anisotropy.max(p.aniso);
        rep.max_height = rep.max_height.max(p.height);
        out.positions.extend(p.splats.positions);
        out.scales.extend(p.splats.scales);
        out.rotations.extend(p.splats.rotations);
        out.opacities.extend(p.splats.opacities);
        out.sh.coeffs.extend(p.splats.sh.coeffs);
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
