//! Binding: where each baked Gaussian sits on its mesh, so the bake can follow the mesh when it
//! moves or deforms (an armature, shape keys) without baking again.
//!
//! Every Gaussian of a bake comes from one triangle and one barycentric position on it (eq. 3),
//! so a bake with [`super::BakeOptions::bind`] records, per Gaussian, that triangle, its
//! barycentrics, its height along the triangle's normal and its rotation in the triangle's
//! surface frame `[ê, n × ê, n]` (ê the first world edge, n the unit normal,
//! [`crate::core::geometry::surface_frame`]). [`remap`] re-applies eq. 3 to the same mesh with
//! moved vertices: the mean at the same barycentrics plus the height along the new normal, the
//! rotation carried by the new frame, SH bands 1–3 rotated with it, and heights and scales times
//! the triangle's change of S^t (its world perimeter over its rest perimeter, since S^t is the
//! world perimeter over the fixed UV perimeter) — [`Scaling::Surface`], what a fresh bake of the
//! moved mesh does with the same texels, so following a pose and baking the posed mesh agree.
//! [`Scaling::World`] keeps heights and scales at their world size instead (grass that does not
//! grow where the skin under it stretches, and thins out between its Gaussians there; every mean
//! stays within the rest bake's largest height of the surface). Both move a bake exactly under a
//! rigid motion.
//!
//! **In files** the binding travels as extra float columns beside the splats (PLY):
//! `gtex_triangle` (the triangle's index, exact as a float below 2²⁴), `gtex_bary_1`,
//! `gtex_bary_2` (b₀ = 1 − b₁ − b₂), `gtex_height` (world units along the normal) and
//! `gtex_rot_0..3` (w, x, y, z: the rotation in the surface frame). Scales need no column (a
//! Gaussian's scale does not depend on the frame), and the colour needs none either: the surface
//! frame of a Gaussian's rest triangle is its world rotation times the inverse of its frame
//! rotation, which turns the file's world SH back into the frame ([`Binding::from_splats`]).
//! `gtex bake --bind` also writes `gtex_vertex_0..2` ([`corner_columns`]): the triangle's corners
//! as indices of the mesh file's own vertices, for tools that deform the file's mesh, and
//! `gtex_perimeter` ([`PERIMETER_COLUMN`]): the rest triangle's world perimeter, what
//! [`Scaling::Surface`] measures the stretch of a moved triangle against (a binding without it is
//! remapped as [`Scaling::World`]).

use crate::core::geometry::surface_frame;
use crate::core::mesh::Mesh;
use crate::core::sh::ShRotation;
use crate::core::splats::{Column, Sh, Splats};
use crate::error::BindError;
use glam::{DQuat, DVec3, Quat, Vec3};
use rayon::prelude::*;

/// The binding's column names, in the order a bake writes them.
pub const COLUMNS: [&str; 8] = [B[0], B[1], B[2], B[3], B[4], B[5], B[6], B[7]];
use crate::core::splats::BINDING_COLUMNS as B;

/// Largest triangle index a binding holds (its column is a float).
pub const MAX_TRIANGLES: usize = 1 << 24;

/// Name of the column holding each bound Gaussian's rest triangle's world perimeter.
pub const PERIMETER_COLUMN: &str = B[8];

/// How [`remap`] sizes a moved Gaussian.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Scaling {
    /// Eq. 3 on the moved triangle: heights and scales follow its S^t (stretch with the surface),
    /// as a fresh bake of the moved mesh lays the same texels out.
    #[default]
    Surface,
    /// Heights and scales keep their rest world size.
    World,
}

/// Per Gaussian of a bake, where it sits on the mesh and what it carries (struct of arrays,
/// indexed like the bake's splats).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Binding {
    /// The triangle whose eq. 3 placed it.
    pub triangles: Vec<u32>,
    /// Barycentrics b₁, b₂ on it (b₀ = 1 − b₁ − b₂), inside the triangle.
    pub barycentrics: Vec<[f32; 2]>,
    /// Height along the triangle's unit normal, world units.
    pub heights: Vec<f32>,
    /// Rotation in the triangle's surface frame.
    pub rotations: Vec<Quat>,
    /// Linear scales, world units (frame-independent).
    pub scales: Vec<DVec3>,
    pub opacities: Vec<f64>,
    /// Colour with bands 1–3 in the triangle's surface frame.
    pub sh: Sh,
    /// The triangle's corners as indices of the mesh file's own vertices ([`corner_columns`]),
    /// where the binding has them: what [`remap_source`] follows.
    pub corners: Option<Vec<[u32; 3]>>,
    /// The world perimeter of its rest triangle ([`PERIMETER_COLUMN`]), where the binding has it.
    pub perimeters: Option<Vec<f32>>,
}

/// An index stored in a float column: exact below 2²⁴, so anything else is no index.
fn index(v: f32) -> Option<u32> {
    (v >= 0.0 && v < MAX_TRIANGLES as f32 && v.fract() == 0.0).then_some(v as u32)
}

/// The binding columns ([`COLUMNS`]) of per-Gaussian triangles, barycentrics, heights and frame
/// rotations: the one statement of their layout, for the bake and for [`Binding::columns`].
fn to_columns(
    triangles: &[u32],
    barycentrics: &[[f32; 2]],
    heights: Vec<f32>,
    rotations: &[Quat],
    perimeters: Option<Vec<f32>>,
) -> Vec<Column> {
    let column = |k: usize, values: Vec<f32>| Column { name: COLUMNS[k].to_string(), values };
    let mut out = vec![
        column(0, triangles.iter().map(|&t| t as f32).collect()),
        column(1, barycentrics.iter().map(|b| b[0]).collect()),
        column(2, barycentrics.iter().map(|b| b[1]).collect()),
        column(3, heights),
        column(4, rotations.iter().map(|q| q.w).collect()),
        column(5, rotations.iter().map(|q| q.x).collect()),
        column(6, rotations.iter().map(|q| q.y).collect()),
        column(7, rotations.iter().map(|q| q.z).collect()),
    ];
    out.extend(perimeters.map(|values| Column { name: PERIMETER_COLUMN.to_string(), values }));
    out
}

/// World perimeter of triangle `t` of `mesh`: S^t's numerator (`TriangleMap::st`).
fn perimeter(mesh: &Mesh, t: usize) -> f64 {
    let v = mesh.triangles[t].map(|i| mesh.positions[i as usize]);
    (v[1] - v[0]).length() + (v[2] - v[1]).length() + (v[0] - v[2]).length()
}

/// A triangle's surface frame as a unit quaternion, or `None` for a degenerate triangle.
fn frame_of(mesh: &Mesh, t: usize) -> Option<(DQuat, DVec3)> {
    let v = mesh.triangles[t].map(|i| mesh.positions[i as usize]);
    let f = surface_frame(v)?;
    Some((DQuat::from_mat3(&f).normalize(), f.z_axis))
}

impl Binding {
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    /// The binding a bake wrote as columns of `s` ([`COLUMNS`]); the colour is turned back into
    /// each Gaussian's surface frame (the frame its world and frame rotations imply).
    pub fn from_splats(s: &Splats) -> Result<Binding, BindError> {
        let col = |name: &str| s.column(name).ok_or_else(|| BindError::MissingColumn(name.to_string()));
        let [tri, b1, b2, h, r0, r1, r2, r3] = COLUMNS.map(col);
        let (tri, b1, b2, h) = (tri?, b1?, b2?, h?);
        let r = [r0?, r1?, r2?, r3?];
        let n = s.len();
        let mut triangles = Vec::with_capacity(n);
        for (i, &t) in tri.iter().enumerate() {
            triangles.push(index(t).ok_or(BindError::BadValue { column: COLUMNS[0], index: i, value: t })?);
        }
        let mut barycentrics = Vec::with_capacity(n);
        for i in 0..n {
            let (x, y) = (b1[i], b2[i]);
            // Written clamped into the triangle; a little rounding is fine, anything else is not.
            let ok = |v: f32| (-1e-4..=1.0 + 1e-4).contains(&v);
            if !(ok(x) && ok(y) && ok(x + y)) {
                return Err(BindError::BadValue {
                    column: if ok(x) { COLUMNS[2] } else { COLUMNS[1] },
                    index: i,
                    value: if ok(x) { y } else { x },
                });
            }
            barycentrics.push([x, y]);
        }
        if let Some(i) = h.iter().position(|v| !v.is_finite()) {
            return Err(BindError::BadValue { column: COLUMNS[3], index: i, value: h[i] });
        }
        let mut rotations = Vec::with_capacity(n);
        for i in 0..n {
            let q = Quat::from_xyzw(r[1][i], r[2][i], r[3][i], r[0][i]);
            let len = q.length();
            if !(len.is_finite() && len > 1e-6) {
                return Err(BindError::BadValue { column: COLUMNS[4], index: i, value: len });
            }
            rotations.push(q / len);
        }
        // The rest frame F = q_world · q_frame⁻¹ is the same for every Gaussian of a triangle up
        // to rounding: taken from the triangle's first Gaussian.
        let mut first = vec![u32::MAX; triangles.iter().max().map_or(0, |&t| t as usize + 1)];
        for (i, &t) in triangles.iter().enumerate() {
            if first[t as usize] == u32::MAX {
                first[t as usize] = i as u32;
            }
        }
        let mut coeffs = s.sh.coeffs.clone();
        rotate_sh(&mut coeffs, s.sh.per_splat(), &triangles, &|t| {
            let i = first[t as usize] as usize;
            let f = s.rotations[i].as_dquat() * rotations[i].as_dquat().inverse();
            Some(glam::DMat3::from_quat(f.inverse().normalize()))
        });
        let corners = match CORNER_COLUMNS.map(|c| s.column(c)) {
            [Some(a), Some(b), Some(c)] => {
                let mut out = Vec::with_capacity(n);
                for i in 0..n {
                    let k = [a[i], b[i], c[i]];
                    if let Some(j) = (0..3).find(|&j| index(k[j]).is_none()) {
                        return Err(BindError::BadValue { column: CORNER_COLUMNS[j], index: i, value: k[j] });
                    }
                    out.push(k.map(|v| v as u32));
                }
                Some(out)
            }
            _ => None,
        };
        let perimeters = match s.column(PERIMETER_COLUMN) {
            Some(p) => {
                if let Some(i) = p.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
                    return Err(BindError::BadValue { column: PERIMETER_COLUMN, index: i, value: p[i] });
                }
                Some(p.to_vec())
            }
            None => None,
        };
        Ok(Binding {
            triangles,
            barycentrics,
            heights: h.to_vec(),
            rotations,
            scales: s.scales.clone(),
            opacities: s.opacities.clone(),
            sh: Sh { degree: s.sh.degree, coeffs },
            corners,
            perimeters,
        })
    }

    /// The binding's columns, to write beside the splats it was made with.
    pub fn columns(&self) -> Vec<Column> {
        to_columns(&self.triangles, &self.barycentrics, self.heights.clone(), &self.rotations, self.perimeters.clone())
    }
}

/// The binding columns ([`COLUMNS`]) of a bake's `splats` on `mesh` (its rest pose), from what
/// the bake recorded per Gaussian: the triangle that placed it and its barycentrics there.
pub(crate) fn columns(mesh: &Mesh, splats: &Splats, triangles: &[u32], barycentrics: &[[f32; 2]]) -> Vec<Column> {
    let frames: Vec<Option<(DQuat, DVec3)>> = (0..mesh.triangles.len()).into_par_iter().map(|t| frame_of(mesh, t)).collect();
    // Per Gaussian: height along the normal and rotation in the frame.
    let (heights, rotations): (Vec<f32>, Vec<Quat>) = (0..splats.len())
        .into_par_iter()
        .map(|i| {
            let t = triangles[i] as usize;
            let Some((fq, nrm)) = frames[t] else { return (0.0, splats.rotations[i]) };
            let v = mesh.triangles[t].map(|k| mesh.positions[k as usize]);
            let [b1, b2] = barycentrics[i].map(f64::from);
            let foot = v[0] * (1.0 - b1 - b2) + v[1] * b1 + v[2] * b2;
            let h = (splats.positions[i].as_dvec3() - foot).dot(nrm);
            (h as f32, (fq.inverse() * splats.rotations[i].as_dquat()).normalize().as_quat())
        })
        .unzip();
    let perimeters = triangles.par_iter().map(|&t| perimeter(mesh, t as usize) as f32).collect();
    to_columns(triangles, barycentrics, heights, &rotations, Some(perimeters))
}

/// Rotates every Gaussian's SH bands 1–3 by its triangle's `rotation` (per triangle, `None`:
/// left as is), with a few triangles' SH rotations cached per chunk: a bake's Gaussians come
/// triangle by triangle, with a few reaching into neighbours.
fn rotate_sh(coeffs: &mut [[f32; 3]], per: usize, triangles: &[u32], rotation: &(dyn Fn(u32) -> Option<glam::DMat3> + Sync)) {
    if per <= 1 {
        return;
    }
    const CHUNK: usize = 4096;
    coeffs.par_chunks_mut(per * CHUNK).enumerate().for_each(|(c, chunk)| {
        let mut cache: Vec<(u32, Option<ShRotation>)> = Vec::with_capacity(4);
        for (k, sh) in chunk.chunks_mut(per).enumerate() {
            let t = triangles[c * CHUNK + k];
            let at = match cache.iter().position(|e| e.0 == t) {
                Some(at) => at,
                None => {
                    if cache.len() == 4 {
                        cache.remove(0);
                    }
                    cache.push((t, rotation(t).map(ShRotation::new)));
                    cache.len() - 1
                }
            };
            if let Some(r) = &cache[at].1 {
                r.apply(sh);
            }
        }
    });
}

/// Names of the columns [`corner_columns`] adds: the corners of each Gaussian's triangle as indices
/// of the mesh file's own vertices.
pub const CORNER_COLUMNS: [&str; 3] = [B[9], B[10], B[11]];

/// The corners of each bound Gaussian's triangle (of `mesh`, the mesh the bake ran on) as indices
/// of `source` — the vertices of the file `mesh` was loaded from, before welding and cleaning —
/// each the first source vertex at exactly that corner's position. What a tool that deforms the
/// file's mesh (Blender's armature, shape keys) needs to follow it vertex by vertex, whatever
/// cleaning dropped or merged. Cleaning and unwrapping copy positions exactly, so every corner
/// has one; a corner without is an error.
pub fn corner_columns(mesh: &Mesh, source: &[DVec3], splats: &Splats) -> Result<Vec<Column>, BindError> {
    let tri = splats.column(COLUMNS[0]).ok_or_else(|| BindError::MissingColumn(COLUMNS[0].to_string()))?;
    if source.len() > MAX_TRIANGLES {
        return Err(BindError::Topology(format!("{} source vertices (a binding holds at most 2^24)", source.len())));
    }
    let mut first: std::collections::HashMap<[u64; 3], u32> = std::collections::HashMap::with_capacity(source.len());
    for (i, p) in source.iter().enumerate().rev() {
        first.insert(p.to_array().map(f64::to_bits), i as u32);
    }
    let to_source: Vec<u32> = mesh
        .positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            first
                .get(&p.to_array().map(f64::to_bits))
                .copied()
                .ok_or_else(|| BindError::Topology(format!("vertex {v} is at no source vertex")))
        })
        .collect::<Result<_, _>>()?;
    let mut cols: Vec<Column> =
        CORNER_COLUMNS.iter().map(|n| Column { name: n.to_string(), values: Vec::with_capacity(tri.len()) }).collect();
    for (i, &t) in tri.iter().enumerate() {
        let corners = mesh.triangles.get(t as usize).ok_or(BindError::BadValue { column: COLUMNS[0], index: i, value: t })?;
        for k in 0..3 {
            cols[k].values.push(to_source[corners[k] as usize] as f32);
        }
    }
    Ok(cols)
}

/// What [`remap`] met.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RemapReport {
    pub gaussians: usize,
    /// Triangles degenerate in the new pose (collapsed to a line or a point): their Gaussians sit
    /// at their barycentric point with their frame rotation as their world rotation.
    pub degenerate_triangles: usize,
}

/// Re-applies eq. 3 to `mesh` — the bake's mesh with the same triangles and moved vertices — for
/// every Gaussian of `binding`: the world splats of the new pose, in the binding's order
/// ([`Scaling::Surface`]; [`remap_with`] chooses).
pub fn remap(binding: &Binding, mesh: &Mesh) -> Result<(Splats, RemapReport), BindError> {
    remap_with(binding, mesh, Scaling::Surface)
}

/// [`remap`] with heights and scales sized by `scaling` ([`Scaling::World`] for a binding without
/// rest perimeters, whatever is asked).
pub fn remap_with(binding: &Binding, mesh: &Mesh, scaling: Scaling) -> Result<(Splats, RemapReport), BindError> {
    let nt = mesh.triangles.len();
    if let Some(i) = binding.triangles.iter().position(|&t| t as usize >= nt) {
        return Err(BindError::Topology(format!("Gaussian {i} is bound to triangle {} of a mesh with {nt}", binding.triangles[i])));
    }
    let nv = mesh.positions.len();
    if mesh.triangles.iter().flatten().any(|&k| k as usize >= nv) {
        return Err(BindError::Topology(format!("a triangle indexes past the mesh's {nv} vertices")));
    }
    if let Some(p) = mesh.positions.iter().find(|p| !p.is_finite()) {
        return Err(BindError::Topology(format!("a vertex is not finite ({p})")));
    }
    let frames: Vec<Option<(DQuat, DVec3)>> = (0..nt).into_par_iter().map(|t| frame_of(mesh, t)).collect();
    let n = binding.len();
    let rest = binding.perimeters.as_deref().filter(|_| scaling == Scaling::Surface);
    // The moved triangles' perimeters, once per triangle (only when sizes follow them).
    let moved: Vec<f64> = match rest {
        Some(_) => (0..nt).into_par_iter().map(|t| perimeter(mesh, t)).collect(),
        None => Vec::new(),
    };
    // Per Gaussian, its triangle's change of S^t (1 when sizes stay, or its triangle collapsed).
    let stretch = |i: usize, t: usize| match (rest, frames[t]) {
        (Some(p), Some(_)) => moved[t] / p[i] as f64,
        _ => 1.0,
    };
    let (positions, (rotations, scales)): (Vec<Vec3>, (Vec<Quat>, Vec<DVec3>)) = (0..n)
        .into_par_iter()
        .map(|i| {
            let t = binding.triangles[i] as usize;
            let v = mesh.triangles[t].map(|k| mesh.positions[k as usize]);
            let [b1, b2] = binding.barycentrics[i].map(f64::from);
            let foot = v[0] * (1.0 - b1 - b2) + v[1] * b1 + v[2] * b2;
            let k = stretch(i, t);
            match frames[t] {
                Some((fq, nrm)) => (
                    (foot + nrm * (binding.heights[i] as f64 * k)).as_vec3(),
                    ((fq * binding.rotations[i].as_dquat()).normalize().as_quat(), binding.scales[i] * k),
                ),
                None => (foot.as_vec3(), (binding.rotations[i], binding.scales[i])),
            }
        })
        .unzip();
    let mut coeffs = binding.sh.coeffs.clone();
    rotate_sh(&mut coeffs, binding.sh.per_splat(), &binding.triangles, &|t| frames[t as usize].map(|(fq, _)| glam::DMat3::from_quat(fq)));
    let out = Splats {
        positions,
        scales,
        rotations,
        opacities: binding.opacities.clone(),
        sh: Sh { degree: binding.sh.degree, coeffs },
        normals: None,
        extra: Vec::new(),
    };
    let mut used = vec![false; nt];
    binding.triangles.iter().for_each(|&t| used[t as usize] = true);
    let degenerate_triangles = (0..nt).filter(|&t| used[t] && frames[t].is_none()).count();
    Ok((out, RemapReport { gaussians: n, degenerate_triangles }))
}

/// [`remap`] onto the vertices of the mesh *file* the bake was made from (`positions`, in the
/// file's order, before any cleaning), moved: through the binding's [`Binding::corners`]. What a
/// posed export of the same mesh (an armature's frame written from Blender) is remapped with,
/// whatever cleaning would drop from the posed mesh.
pub fn remap_source(binding: &Binding, positions: &[DVec3], scaling: Scaling) -> Result<(Splats, RemapReport), BindError> {
    let corners = binding.corners.as_ref().ok_or_else(|| BindError::MissingColumn(CORNER_COLUMNS[0].to_string()))?;
    let nt = binding.triangles.iter().max().map_or(0, |&t| t as usize + 1);
    let mut triangles = vec![[0u32; 3]; nt];
    for (i, &t) in binding.triangles.iter().enumerate() {
        triangles[t as usize] = corners[i];
    }
    let nv = positions.len();
    if let Some(i) = corners.iter().position(|c| c.iter().any(|&k| k as usize >= nv)) {
        return Err(BindError::Topology(format!(
            "Gaussian {i} is bound to vertex {} of a mesh with {nv}",
            corners[i].iter().max().unwrap_or(&0)
        )));
    }
    let mesh = Mesh { positions: positions.to_vec(), triangles, uvs: Vec::new(), uv_triangles: None };
    remap_with(binding, &mesh, scaling)
}
