//! Triangle meshes: the type, triangulation of n-gons, and cleaning.
//!
//! [`Mesh`] stores positions in f64 (meshes far from the origin keep their precision), triangles,
//! and optional UVs *per triangle corner* (`uv_triangles[t][k]` indexes `uvs`), so UV seams never
//! force position duplicates and welding positions cannot lose a seam.

use crate::error::InvariantError;
use glam::{DVec2, DVec3};
use serde::Serialize;
use std::collections::HashMap;

/// A triangle mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    pub positions: Vec<DVec3>,
    pub triangles: Vec<[u32; 3]>,
    pub uvs: Vec<DVec2>,
    /// Per triangle, the UV of each corner; `None` when the mesh has no UVs.
    pub uv_triangles: Option<Vec<[u32; 3]>>,
}

/// What loading and cleaning changed or found.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct CleanReport {
    pub input_vertices: usize,
    pub input_triangles: usize,
    /// Polygons with more than three corners, ear-clipped in their own plane.
    pub ngons_triangulated: usize,
    pub welded_vertices: usize,
    pub unreferenced_vertices_dropped: usize,
    pub zero_area_triangles_dropped: usize,
    pub duplicate_triangles_dropped: usize,
    /// Edges shared by more than two triangles (kept, flagged).
    pub non_manifold_edges: usize,
    /// Edges used by a single triangle (holes, open borders).
    pub boundary_edges: usize,
    pub vertices: usize,
    pub triangles: usize,
}

impl Mesh {
    /// Axis-aligned bounds.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        self.positions.iter().fold((DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)), |(a, b), p| (a.min(*p), b.max(*p)))
    }

    /// Twice the area of triangle `t`'s normal: (v1 − v0) × (v2 − v0).
    pub fn cross(&self, t: usize) -> DVec3 {
        let [a, b, c] = self.triangles[t].map(|i| self.positions[i as usize]);
        (b - a).cross(c - a)
    }

    /// Total surface area.
    pub fn area(&self) -> f64 {
        (0..self.triangles.len()).map(|t| self.cross(t).length() * 0.5).sum()
    }

    /// Appends polygon `corners` (position indices, optional UV indices) as triangles.
    pub fn push_polygon(&mut self, corners: &[u32], uv: Option<&[u32]>, report: &mut CleanReport) {
        if corners.len() > 3 {
            report.ngons_triangulated += 1;
        }
        let pos: Vec<DVec3> = corners.iter().map(|&i| self.positions[i as usize]).collect();
        for t in triangulate(&pos) {
            self.triangles.push(t.map(|k| corners[k]));
            if let (Some(uvt), Some(uv)) = (self.uv_triangles.as_mut(), uv) {
                uvt.push(t.map(|k| uv[k]));
            }
        }
    }

    /// Rejects non-finite positions or UVs, naming the first.
    pub fn check_finite(&self) -> Result<(), InvariantError> {
        Self::check_finite_inner(self).map_err(InvariantError)
    }

    // (the checks themselves, with plain messages)
    fn check_finite_inner(&self) -> Result<(), String> {
        if let Some(i) = self.positions.iter().position(|p| !p.is_finite()) {
            return Err(format!("vertex {i} has a non-finite position {}", self.positions[i]));
        }
        if let Some(i) = self.uvs.iter().position(|p| !p.is_finite()) {
            return Err(format!("texture coordinate {i} is not finite"));
        }
        Ok(())
    }

    /// Welds vertices at identical positions, drops zero-area and duplicate triangles and
    /// unreferenced vertices, and counts non-manifold and boundary edges.
    ///
    /// "Zero area" is relative: twice the area below 1e-12 × (bounding-box diagonal)², so huge and
    /// tiny meshes are judged alike.
    pub fn clean(&mut self, report: &mut CleanReport) {
        // Weld by exact position.
        let mut map: HashMap<[u64; 3], u32> = HashMap::with_capacity(self.positions.len());
        let mut remap = vec![0u32; self.positions.len()];
        let mut welded = Vec::with_capacity(self.positions.len());
        for (i, p) in self.positions.iter().enumerate() {
            let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
            let id = *map.entry(key).or_insert_with(|| {
                welded.push(*p);
                (welded.len() - 1) as u32
            });
            remap[i] = id;
        }
        report.welded_vertices += self.positions.len() - welded.len();
        self.positions = welded;
        for t in &mut self.triangles {
            *t = t.map(|i| remap[i as usize]);
        }
        // Zero-area and duplicate triangles.
        let (lo, hi) = self.bounds();
        let diag2 = (hi - lo).length_squared().max(1e-300);
        let mut seen: HashMap<[u32; 3], ()> = HashMap::new();
        let mut keep = Vec::with_capacity(self.triangles.len());
        for t in 0..self.triangles.len() {
            let tri = self.triangles[t];
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] || self.cross(t).length() <= 1e-12 * diag2 {
                report.zero_area_triangles_dropped += 1;
                continue;
            }
            let mut key = tri;
            key.sort_unstable();
            if seen.insert(key, ()).is_some() {
                report.duplicate_triangles_dropped += 1;
                continue;
            }
            keep.push(t);
        }
        self.triangles = keep.iter().map(|&t| self.triangles[t]).collect();
        if let Some(uvt) = &self.uv_triangles {
            self.uv_triangles = Some(keep.iter().map(|&t| uvt[t]).collect());
        }
        // Unreferenced vertices.
        let mut used = vec![u32::MAX; self.positions.len()];
        let mut positions = Vec::new();
        for t in &mut self.triangles {
            for v in t.iter_mut() {
                if used[*v as usize] == u32::MAX {
                    used[*v as usize] = positions.len() as u32;
                    positions.push(self.positions[*v as usize]);
                }
                *v = used[*v as usize];
            }
        }
        report.unreferenced_vertices_dropped += self.positions.len() - positions.len();
        self.positions = positions;
        // Edge manifoldness.
        let mut edges: HashMap<(u32, u32), u32> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
            }
        }
        report.non_manifold_edges = edges.values().filter(|&&c| c > 2).count();
        report.boundary_edges = edges.values().filter(|&&c| c == 1).count();
        report.vertices = self.positions.len();
        report.triangles = self.triangles.len();
    }
}

/// Splits a polygon (corner indices into `pos`) into triangles by ear clipping in the plane of
/// its Newell normal, so non-convex faces do not become zero-area fans. Returns corner-index
/// triples (indices into `corners`). Falls back to a fan if clipping stalls (self-intersecting
/// input).
pub fn triangulate(pos: &[DVec3]) -> Vec<[usize; 3]> {
    let n = pos.len();
    if n < 3 {
        return Vec::new();
    }
    if n == 3 {
        return vec![[0, 1, 2]];
    }
    let mut normal = DVec3::ZERO;
    for i in 0..n {
        let (a, b) = (pos[i], pos[(i + 1) % n]);
        normal += DVec3::new((a.y - b.y) * (a.z + b.z), (a.z - b.z) * (a.x + b.x), (a.x - b.x) * (a.y + b.y));
    }
    let normal = normal.normalize_or_zero();
    if normal == DVec3::ZERO {
        return (1..n - 1).map(|k| [0, k, k + 1]).collect();
    }
    let u = crate::core::geometry::PatchFrame::from_normal(DVec3::ZERO, normal);
    let p2: Vec<DVec2> = pos.iter().map(|p| DVec2::new(p.dot(u.u), p.dot(u.v))).collect();
    let cross2 = |a: DVec2, b: DVec2, c: DVec2| (b - a).perp_dot(c - a);
    let mut idx: Vec<usize> = (0..n).collect();
    let mut out = Vec::with_capacity(n - 2);
    let mut guard = 0;
    while idx.len() > 3 && guard < 4 * n * n {
        guard += 1;
        let m = idx.len();
        let mut clipped = false;
        for k in 0..m {
            let (ia, ib, ic) = (idx[(k + m - 1) % m], idx[k], idx[(k + 1) % m]);
            let (a, b, c) = (p2[ia], p2[ib], p2[ic]);
            if cross2(a, b, c) <= 1e-15 * (b - a).length() * (c - b).length() {
                continue; // reflex or degenerate corner
            }
            let inside = idx.iter().any(|&j| {
                if j == ia || j == ib || j == ic {
                    return false;
                }
                let p = p2[j];
                cross2(a, b, p) >= 0.0 && cross2(b, c, p) >= 0.0 && cross2(c, a, p) >= 0.0
            });
            if inside {
                continue;
            }
            out.push([ia, ib, ic]);
            idx.remove(k);
            clipped = true;
            break;
        }
        if !clipped {
            break;
        }
    }
    if idx.len() == 3 {
        out.push([idx[0], idx[1], idx[2]]);
        return out;
    }
    // Stalled: fan over what is left.
    for k in 1..idx.len() - 1 {
        out.push([idx[0], idx[k], idx[k + 1]]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ear_clipping_handles_a_non_convex_polygon() {
        // An L shape: a fan from corner 0 would cross outside the polygon.
        let l = [(0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0)];
        let pos: Vec<DVec3> = l.iter().map(|&(x, y)| DVec3::new(x, y, 0.0)).collect();
        let tris = triangulate(&pos);
        assert_eq!(tris.len(), 4);
        let area: f64 = tris.iter().map(|t| (pos[t[1]] - pos[t[0]]).cross(pos[t[2]] - pos[t[0]]).length() * 0.5).sum();
        assert!((area - 3.0).abs() < 1e-12, "area {area}");
        assert!(tris.iter().all(|t| (pos[t[1]] - pos[t[0]]).cross(pos[t[2]] - pos[t[0]]).z > 0.0), "all triangles keep the orientation");
    }
}
