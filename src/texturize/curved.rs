//! Curved captures: a capture of a material on a curved object, texturized in the UV space of a
//! mesh of that object (`gtex texturize CAPTURE --mesh MESH`), as the paper's reference code
//! trains its texture in the UV space of `SphereMidPoly.obj`.
//!
//! Each Gaussian goes through the inverse of eq. 3: its triangle t (of the nearest few, by an
//! R*-tree over the triangles' boxes, the first whose normal prism holds it; else the nearest),
//! the barycentrics b of its foot on t's plane (clamped onto t), its height
//! h along t's normal; then UV = Σ bₖ tₖ, texture z = h / S^t, rotation R^t⁻¹ q (un-mirrored on a
//! mirrored UV triangle, [`crate::core::geometry::unmirror`]), scale s / S^t and SH rotated by
//! R^t⁻¹ — every part the bake's mapping applies, undone. From there the texels are assigned
//! exactly as for a flat patch. The texture holds the atlas at R texels per UV unit (R from the
//! flat rule over the atlas's UV area), W = ⌈R · UV extent⌉ texels wide, wrapped as the bake's
//! `repeat` method reads it ([`MeshMapping::shift`]). The height z = 0 is the mesh's surface: what lies below it is pulled into the bottom
//! layer (counted in `outside_thickness`).
//!
//! **Using it.** The texture is laid out like the mesh's atlas, so it is baked back 1:1 — the
//! bake's `repeat` method at `texel_size = k · span / W` (k the mesh's UV scale), with the
//! atlas's own UVs (`--charts keep`): [`MeshMapping::bake_texel_size`]. Chart borders hold what
//! the capture has there: texels outside every chart stay empty, and a Gaussian whose closest
//! triangle lies across a seam lands in that triangle's chart, so each side of a seam keeps the
//! Gaussians nearest to it. As a synthesis exemplar the atlas is not one (its charts are cut and
//! turned apart); [`largest_chart_square`] finds the largest square of texels inside one chart,
//! which `gtex texturize --mesh … --exemplar OUT` writes as a flat exemplar.

use super::{build, structure_band, TexturizeOptions, TexturizeReport, Texturized};
use crate::core::geometry::{clamp_barycentrics, closest_on_triangle, frame_rotation, mirror_normal, raster, texture_frame, unmirror};
use crate::core::mesh::Mesh;
use crate::core::sh::ShRotation;
use crate::core::splats::Splats;
use crate::error::TexturizeError;
use crate::frame;
use glam::{DMat3, DQuat, DVec2, DVec3};
use rayon::prelude::*;
use rstar::{PointDistance, RTree, RTreeObject, AABB};
use serde::Serialize;

/// A Gaussian farther than this fraction of √(the mesh's surface area) from the surface is off
/// the mesh. Generous on purpose: a bake of a thick material (lawn A on spot) stands ~9 % of
/// √area above its mesh, and a capture of a mossy log may not hug its proxy mesh; a mesh that
/// does not belong to the capture leaves most Gaussians far beyond it.
pub const FAR: f64 = 0.25;

/// How a capture was mapped through a mesh.
#[derive(Clone, Debug, Serialize)]
pub struct MeshMapping {
    pub triangles: usize,
    /// Triangles left out (no world or UV area).
    pub degenerate_triangles: usize,
    /// Gaussians farther than `far_limit` from the surface (left out), and the limit.
    pub far: usize,
    pub far_limit: f64,
    /// Mean |height| of the mapped Gaussians above the surface (capture units).
    pub mean_height: f64,
    /// The texture's layout: UV u is texel ((u − shift) · W / span) mod W (W the texture's
    /// width), as the bake's `repeat` method reads it; `span` ≥ the atlas's UV extent.
    pub shift: [f64; 2],
    pub span: f64,
    /// UV area of the atlas, as a fraction of that square.
    pub uv_area: f64,
    /// The mesh's UV scale k (world units per UV unit; the area-weighted median of
    /// √(world area / UV area) over triangles, as the bake computes it).
    pub uv_scale: f64,
    /// The `--texel-size` that bakes this texture back 1:1 (with `--method repeat --charts keep`).
    pub bake_texel_size: f64,
}

struct Tri {
    id: usize,
    v: [[f64; 3]; 3],
}

impl RTreeObject for Tri {
    type Envelope = AABB<[f64; 3]>;
    fn envelope(&self) -> Self::Envelope {
        let [a, b, c] = self.v.map(DVec3::from_array);
        AABB::from_corners(a.min(b).min(c).to_array(), a.max(b).max(c).to_array())
    }
}

impl PointDistance for Tri {
    fn distance_2(&self, p: &[f64; 3]) -> f64 {
        let p = DVec3::from_array(*p);
        (closest_on_triangle(p, self.v.map(DVec3::from_array)) - p).length_squared()
    }
}

/// One Gaussian in texture space: position, rotation, scale, SH coefficients, |height| (world).
type Mapped = (DVec3, DQuat, DVec3, Vec<[f32; 3]>, f64);

/// Triangles tried, nearest first, for one whose normal prism holds the Gaussian.
const PRISM_CANDIDATES: usize = 12;

/// Barycentrics of the foot of `p` on triangle `m`'s plane (unclamped).
fn foot_barycentrics(m: &Inverse, p: DVec3) -> DVec3 {
    let (e1, e2, d) = (m.v[1] - m.v[0], m.v[2] - m.v[0], p - m.v[0]);
    let (a11, a12, a22, b1, b2) = (e1.dot(e1), e1.dot(e2), e2.dot(e2), e1.dot(d), e2.dot(d));
    let det = a11 * a22 - a12 * a12;
    let (u, w) = ((a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det);
    DVec3::new(1.0 - u - w, u, w)
}

/// One triangle's inverse map.
struct Inverse {
    v: [DVec3; 3],
    t: [DVec2; 3],
    n: DVec3,
    st: f64,
    /// (R^t)⁻¹ for directions and SH (reflection included on a mirrored triangle).
    rt_inv: DMat3,
    rq_inv: DQuat,
    mirror: Option<DVec3>,
}

/// Texturizes `s` in the UV space of `mesh` (which must have UVs and lie where the capture lies).
pub fn texturize_on_mesh(s: &Splats, mesh: &Mesh, opt: &TexturizeOptions) -> Result<Texturized, TexturizeError> {
    if s.is_empty() {
        return Err(TexturizeError::Empty);
    }
    let uvt = mesh.uv_triangles.as_ref().ok_or(TexturizeError::NoUvs)?;
    let (lo, hi) = mesh.bounds();
    let diag = (hi - lo).length().max(1e-300);
    let mut inv = Vec::with_capacity(mesh.triangles.len());
    let mut per_tri = Vec::new();
    let mut uv_area = 0.0;
    for (ti, tri) in mesh.triangles.iter().enumerate() {
        let v = tri.map(|i| mesh.positions[i as usize]);
        let t = uvt[ti].map(|i| mesh.uvs[i as usize]);
        let cross = (v[1] - v[0]).cross(v[2] - v[0]);
        let uc = (t[1] - t[0]).perp_dot(t[2] - t[0]);
        let wper = (v[1] - v[0]).length() + (v[2] - v[1]).length() + (v[0] - v[2]).length();
        let uper = (t[1] - t[0]).length() + (t[2] - t[1]).length() + (t[0] - t[2]).length();
        if cross.length() <= 1e-12 * diag * diag || uc.abs() <= 1e-14 || uper <= 1e-12 {
            inv.push(None);
            continue;
        }
        let n = cross.normalize();
        let rt = texture_frame(v, t, n);
        let rq = DQuat::from_mat3(&frame_rotation(v, t, n)).normalize();
        uv_area += uc.abs() * 0.5;
        per_tri.push(((cross.length() / uc.abs()).sqrt(), cross.length() * 0.5));
        inv.push(Some(Inverse { v, t, n, st: wper / uper, rt_inv: rt.inverse(), rq_inv: rq.inverse(), mirror: mirror_normal(t) }));
    }
    let degenerate = inv.iter().filter(|i| i.is_none()).count();
    if per_tri.is_empty() {
        return Err(TexturizeError::NoSurface);
    }
    let uv_scale = frame::weighted_quantile(per_tri, 0.5);
    // The texture's layout. The bake reads a `repeat` texture at texel ((u − shift)·R) mod W,
    // with `shift` its whole-unit UV offset and R texels per UV unit; choosing R (an integer) and
    // W = ⌈R · extent⌉ makes that read exactly this texture's texel for every UV of the atlas,
    // each UV square of side s = W / R holding the atlas once (wrapped at the square's edge).
    let umin = mesh.uvs.iter().fold(DVec2::splat(f64::INFINITY), |m, p| m.min(*p));
    let umax = mesh.uvs.iter().fold(DVec2::splat(f64::NEG_INFINITY), |m, p| m.max(*p));
    let shift = DVec2::new(umin.x.floor().min(0.0), umin.y.floor().min(0.0));
    let extent = (umax - umin).max_element().max(1e-12);
    let visible = s.opacities.iter().filter(|&&o| o >= 1.0 / 255.0).count().max(1) as f64;
    let (per_unit, width) = match opt.res {
        super::Size::Fixed(w) => ((w as f64 / extent).floor().max(1.0), w),
        // The flat rule (0.6·√n texels per side of the area the splats cover), per UV unit.
        super::Size::Auto => {
            let r = (0.6 * (visible / uv_area.max(1e-300)).sqrt()).round().clamp(1.0, 65536.0);
            (r, ((r * extent).ceil() as usize).clamp(8, 4096))
        }
    };
    let span = width as f64 / per_unit;
    let tree = RTree::bulk_load(
        inv.iter().enumerate().filter_map(|(id, m)| m.as_ref().map(|m| Tri { id, v: m.v.map(|x| x.to_array()) })).collect(),
    );
    let far_limit = FAR * mesh.area().sqrt();
    let per = s.sh.per_splat();
    // Map every Gaussian (in parallel; each result depends on its own Gaussian only).
    let mapped: Vec<Option<Mapped>> = (0..s.len())
        .into_par_iter()
        .map(|i| {
            let p = s.positions[i].as_dvec3();
            // The triangle whose normal prism holds p (its foot on the plane inside it), among
            // the nearest few: above a convex bend the nearest triangle's prism may miss p, and
            // clamping its foot onto it would move the Gaussian. The nearest one otherwise.
            let nearest = tree.nearest_neighbor(p.to_array())?;
            let m0 = inv[nearest.id].as_ref()?;
            if (closest_on_triangle(p, m0.v) - p).length() > far_limit {
                return None;
            }
            let mut pick = None;
            for tri in tree.nearest_neighbor_iter(p.to_array()).take(PRISM_CANDIDATES) {
                let Some(m) = inv[tri.id].as_ref() else { continue };
                let b = foot_barycentrics(m, p);
                if b.min_element() >= -1e-9 {
                    pick = Some((m, b));
                    break;
                }
            }
            let (m, b) = pick.unwrap_or_else(|| (m0, foot_barycentrics(m0, p)));
            let h = (p - m.v[0]).dot(m.n);
            let b = clamp_barycentrics(b);
            let uv = m.t[0] * b.x + m.t[1] * b.y + m.t[2] * b.z;
            let w = ((uv - shift) / span).map(|x| x.rem_euclid(1.0));
            let pos = w.extend(h / m.st / span);
            let rot = unmirror(m.mirror, m.rq_inv * s.rotations[i].as_dquat()).normalize();
            let scale = s.scales[i] / (m.st * span);
            let mut sh = s.sh.coeffs[i * per..(i + 1) * per].to_vec();
            if per > 1 {
                ShRotation::new(m.rt_inv).apply(&mut sh);
            }
            (pos.is_finite() && rot.is_finite() && scale.is_finite()).then_some((pos, rot, scale, sh, h.abs()))
        })
        .collect();
    let far = mapped.iter().filter(|m| m.is_none()).count();
    let fraction = far as f64 / s.len() as f64;
    if fraction > 0.5 {
        return Err(TexturizeError::Misfit { fraction, limit: far_limit });
    }
    let mut ts = s.clone();
    ts.normals = None;
    let mut over = vec![false; s.len()];
    let mut heights = Vec::new();
    let mut mean_height = 0.0;
    for (i, m) in mapped.into_iter().enumerate() {
        let Some((pos, rot, scale, sh, h)) = m else { continue };
        ts.positions[i] = pos.as_vec3();
        ts.rotations[i] = rot.as_quat();
        ts.scales[i] = scale;
        ts.sh.coeffs[i * per..(i + 1) * per].copy_from_slice(&sh);
        over[i] = (0.0..1.0).contains(&pos.x) && (0.0..1.0).contains(&pos.y);
        if over[i] {
            heights.push((pos.z, s.opacities[i].max(1e-9)));
            mean_height += h;
        }
    }
    mean_height /= heights.len().max(1) as f64;
    let (floor, ceiling) = structure_band(&heights);
    let band: Vec<(f64, f64)> = heights.iter().copied().filter(|p| p.0 >= floor && p.0 <= ceiling).collect();
    let thickness = match opt.thickness {
        super::Thickness::Auto => frame::weighted_quantile(band, 0.995).max(1e-3),
        super::Thickness::World(t) => t / (uv_scale * span),
    };
    let rep = TexturizeReport {
        input_splats: s.len(),
        region_size: uv_scale * span,
        region_fraction_of_bounds: 1.0,
        thickness_world: thickness * uv_scale * span,
        thickness: thickness as f32,
        ..Default::default()
    };
    let area = uv_area / (span * span);
    let opt = TexturizeOptions { res: super::Size::Fixed(width), ..opt.clone() };
    let mut t = build(&ts, &over, false, (floor, ceiling), area, rep, &opt)?;
    let bake_texel_size = uv_scale * span / t.texture.width as f64;
    t.mesh = Some(MeshMapping {
        triangles: mesh.triangles.len(),
        degenerate_triangles: degenerate,
        far,
        far_limit,
        mean_height,
        shift: shift.to_array(),
        span,
        uv_area: area,
        uv_scale,
        bake_texel_size,
    });
    Ok(t)
}

/// The largest square of texels (side, row, column) whose every texel centre lies inside one UV
/// chart of `mesh`, in the texel grid of a texture of `res` texels over the mapping's UV square:
/// a flat exemplar for synthesis cut from an atlas texture. Texels are marked covered by
/// rasterizing each UV triangle ([`raster`]); the square is the largest all-covered one
/// (dynamic programming over the grid), so it never spans a seam's gap.
pub fn largest_chart_square(mesh: &Mesh, map: &MeshMapping, res: usize) -> Option<(usize, usize, usize)> {
    let uvt = mesh.uv_triangles.as_ref()?;
    let (shift, scale) = (DVec2::from_array(map.shift), res as f64 / map.span);
    // Chart of each texel: connected components of UV triangles sharing UV vertices.
    let mut parent: Vec<usize> = (0..mesh.uvs.len()).collect();
    fn find(p: &mut [usize], mut x: usize) -> usize {
        while p[x] != x {
            p[x] = p[p[x]];
            x = p[x];
        }
        x
    }
    for t in uvt {
        let r0 = find(&mut parent, t[0] as usize);
        for &k in &t[1..] {
            let r = find(&mut parent, k as usize);
            parent[r] = r0;
        }
    }
    let mut chart = vec![usize::MAX; res * res];
    let mut cells = Vec::new();
    for t in uvt {
        let c = find(&mut parent, t[0] as usize);
        cells.clear();
        raster(t.map(|i| (mesh.uvs[i as usize] - shift) * scale), &mut cells);
        for &(i, j) in &cells {
            if i >= 0 && j >= 0 && (i as usize) < res && (j as usize) < res {
                chart[i as usize * res + j as usize] = c;
            }
        }
    }
    // side[i][j]: the largest one-chart square with its bottom-right corner at (i, j).
    let mut side = vec![0usize; res * res];
    let mut best = (0, 0, 0);
    for i in 0..res {
        for j in 0..res {
            let c = chart[i * res + j];
            if c == usize::MAX {
                continue;
            }
            let same = |ii: usize, jj: usize| chart[ii * res + jj] == c;
            let k = if i > 0 && j > 0 && same(i - 1, j) && same(i, j - 1) && same(i - 1, j - 1) {
                1 + side[(i - 1) * res + j].min(side[i * res + j - 1]).min(side[(i - 1) * res + j - 1])
            } else {
                1
            };
            side[i * res + j] = k;
            if k > best.0 {
                best = (k, i + 1 - k, j + 1 - k);
            }
        }
    }
    (best.0 > 0).then_some(best)
}
