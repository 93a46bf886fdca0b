//! How a bake behaves across UV seams, measured on its output: the density, colour and
//! orientation of the Gaussians in a band along the seams against the rest of the surface.
//!
//! **Seams.** A mesh edge shared by two triangles whose UVs differ at either end: the two sides
//! come from different places of the virtual texture (different charts, or a cut through one).
//!
//! **Band.** A Gaussian is in the band when its footpoint (the nearest point of the surface: its
//! height above the surface, up to the texture's thickness, taken out) lies within `band` (the CLI
//! uses 2 texels) of a seam edge. The band's area is measured the same way on
//! an area-weighted, hash-placed sampling of the surface (64 samples per band-width², at least one
//! per triangle), each sample counting for its share of its triangle's *UV* area: densities are
//! Gaussians per texel, so a UV map's distortion (which sets how many texels a world area gets,
//! seam or not) does not count as a seam effect.
//!
//! - `density_ratio`: (Gaussians per unit UV area in the band) / (the same outside it); 1 = no
//!   gap and no pile-up at seams.
//! - `colour_ratio`: the band's mean display colour (0.5 + C0·DC, per channel) over the
//!   interior's; `colour_deviation` the largest |ratio − 1|.
//! - `direction_jump_deg`: for every seam edge with enough Gaussians on both sides, the angle
//!   between the two sides' mean directions of the Gaussians' longest axes, projected on the
//!   tangent plane and averaged as axes (doubled angles), weighted by the Gaussians counted; and
//!   `interior_jump_deg`, the same across ordinary (non-seam) edges: the value a continuous
//!   field has at this sample size. A seam whose jump stays near the interior's carries the
//!   orientation across.

use crate::core::convention::dc_to_color;
use crate::core::mesh::Mesh;
use crate::core::splats::Splats;
use glam::{DVec3, Vec3};
use serde::Serialize;
use std::collections::HashMap;

/// See the module docs.
#[derive(Clone, Debug, Default, Serialize)]
pub struct SeamReport {
    pub seam_edges: usize,
    /// Band half-width, world units.
    pub band: f64,
    /// UV areas (UV units²) of the band and of the rest.
    pub band_area: f64,
    pub interior_area: f64,
    pub band_gaussians: usize,
    pub interior_gaussians: usize,
    pub density_ratio: f64,
    pub colour_ratio: [f64; 3],
    pub colour_deviation: f64,
    /// Seam edges with at least [`MIN_SIDE`] Gaussians on each side, and their mean jump.
    pub jump_edges: usize,
    pub direction_jump_deg: f64,
    pub interior_jump_deg: f64,
    /// The texture frame's own jump: the mean over seam edges (and over other edges) of the angle
    /// between the two triangles' texture x axes on the surface (R^t · x̂, eq. 3), in the edge's
    /// tangent plane. Every direction a texture holds (a blade's lean, a row, a strand) turns by
    /// this much across the edge.
    pub frame_jump_deg: f64,
    pub interior_frame_jump_deg: f64,
    /// `frame_jump_deg` at the mesh's own atlas UVs, when the bake synthesized at chart-aligned
    /// coordinates instead (see [`frame_jumps`]): the turn the alignment took out.
    pub atlas_frame_jump_deg: Option<f64>,
    /// `density_ratio`, `colour_ratio` and `colour_deviation` at the Gaussians' base points, where
    /// the bake put them on the surface before lifting them to their height ([`at_base_points`]).
    /// A thick texture's Gaussians stand many texels above a curved surface, so their footpoints
    /// spread or gather with the curvature, seam or not; the base points measure the bake alone.
    pub base_density_ratio: Option<f64>,
    pub base_colour_ratio: Option<[f64; 3]>,
    pub base_colour_deviation: Option<f64>,
}

/// Gaussians a side of an edge needs before its mean direction counts.
pub const MIN_SIDE: usize = 8;

struct Edge {
    a: DVec3,
    b: DVec3,
    /// The angle between the two triangles' texture x axes on the surface, degrees.
    frame_jump: f64,
    /// Unit normals and in-plane inward perpendiculars of the two triangles.
    n: [DVec3; 2],
    m: [DVec3; 2],
}

impl Edge {
    /// Closest point on the segment to p, and the tangent-plane distance.
    fn distance(&self, p: DVec3) -> (f64, DVec3) {
        let ab = self.b - self.a;
        let t = ((p - self.a).dot(ab) / ab.length_squared().max(1e-300)).clamp(0.0, 1.0);
        let q = self.a + ab * t;
        let n = (self.n[0] + self.n[1]).normalize_or_zero();
        let d = p - q;
        let h = n.dot(d);
        ((d.length_squared() - h * h).max(0.0).sqrt(), q)
    }
}

/// The seam (and, separately, ordinary interior) edges of a mesh with UVs.
/// The seams are `atlas`'s; the texture frame is taken at `frames`' UVs (the same mesh, at the
/// coordinates a bake synthesized at).
fn edges(atlas: &Mesh, frames: &Mesh) -> (Vec<Edge>, Vec<Edge>) {
    let mesh = atlas;
    let Some(uvt) = frames.uv_triangles.as_ref() else { return (Vec::new(), Vec::new()) };
    let (mut seams, mut inner) = (Vec::new(), Vec::new());
    for es in super::charts::edge_sides(mesh) {
        let [t0, t1] = es.tris;
        let (a, b) = (mesh.positions[es.a as usize], mesh.positions[es.b as usize]);
        let frame = |t: usize| {
            let n = mesh.cross(t).normalize_or_zero();
            let third = mesh.triangles[t].iter().map(|&i| mesh.positions[i as usize]).fold(DVec3::ZERO, |s, p| s + p) / 3.0;
            let e = (b - a).normalize_or_zero();
            let mut m = n.cross(e);
            if m.dot(third - a) < 0.0 {
                m = -m;
            }
            (n, m)
        };
        let ((n0, m0), (n1, m1)) = (frame(t0), frame(t1));
        let x_axis = |t: usize, n: DVec3| {
            let v = mesh.triangles[t].map(|i| mesh.positions[i as usize]);
            let uv = uvt[t].map(|i| frames.uvs[i as usize]);
            let ok = n.length_squared() > 0.0 && (uv[1] - uv[0]).length_squared() > 0.0 && (v[1] - v[0]).length_squared() > 0.0;
            ok.then(|| super::texture_frame(v, uv, n) * DVec3::X)
        };
        let frame_jump = match (x_axis(t0, n0), x_axis(t1, n1)) {
            (Some(x0), Some(x1)) => {
                let n = (n0 + n1).normalize_or_zero();
                let (p0, p1) = ((x0 - n * n.dot(x0)).normalize_or_zero(), (x1 - n * n.dot(x1)).normalize_or_zero());
                p0.dot(p1).clamp(-1.0, 1.0).acos().to_degrees()
            }
            _ => f64::NAN,
        };
        let edge = Edge { a, b, frame_jump, n: [n0, n1], m: [m0, m1] };
        if es.seam {
            seams.push(edge);
        } else {
            inner.push(edge);
        }
    }
    (seams, inner)
}

/// A uniform grid of cubic cells of side `cell`, each listing the items (edges, triangles) that can
/// lie within `cell` of a point in it.
struct Cells {
    cell: f64,
    cells: HashMap<(i64, i64, i64), Vec<u32>>,
}

impl Cells {
    fn new(cell: f64) -> Cells {
        Cells { cell, cells: HashMap::new() }
    }

    fn key(&self, p: DVec3) -> (i64, i64, i64) {
        let c = self.cell;
        ((p.x / c).floor() as i64, (p.y / c).floor() as i64, (p.z / c).floor() as i64)
    }

    /// How many cells [`Self::insert_box`] would list an item in.
    fn box_cells(&self, lo: DVec3, hi: DVec3) -> i64 {
        let (a, b) = (self.key(lo - DVec3::splat(self.cell)), self.key(hi + DVec3::splat(self.cell)));
        (b.0 - a.0 + 1) * (b.1 - a.1 + 1) * (b.2 - a.2 + 1)
    }

    /// Lists item `id` in every cell meeting the box [lo − cell, hi + cell] (once, when the boxes of
    /// one item are inserted one after another).
    fn insert_box(&mut self, id: u32, lo: DVec3, hi: DVec3) {
        let (a, b) = (self.key(lo - DVec3::splat(self.cell)), self.key(hi + DVec3::splat(self.cell)));
        for x in a.0..=b.0 {
            for y in a.1..=b.1 {
                for z in a.2..=b.2 {
                    let list = self.cells.entry((x, y, z)).or_default();
                    if list.last() != Some(&id) {
                        list.push(id);
                    }
                }
            }
        }
    }

    /// The items listed in `p`'s cell.
    fn at(&self, p: DVec3) -> &[u32] {
        self.cells.get(&self.key(p)).map_or(&[], |v| &v[..])
    }
}

/// The edges in a grid, for "nearest edge within the cell size" queries.
struct EdgeGrid<'e> {
    edges: &'e [Edge],
    cells: Cells,
}

impl<'e> EdgeGrid<'e> {
    fn new(edges: &'e [Edge], cell: f64) -> EdgeGrid<'e> {
        let mut cells = Cells::new(cell);
        for (i, e) in edges.iter().enumerate() {
            let (lo, hi) = (e.a.min(e.b), e.a.max(e.b));
            if cells.box_cells(lo, hi) <= 4096 {
                cells.insert_box(i as u32, lo, hi);
                continue;
            }
            // A long edge (a coarse mesh, a fine band): boxes around points of it a half cell apart.
            // A point within a cell of the edge is within 1.25 cells of one of them.
            let steps = ((e.b - e.a).length() / (0.5 * cell)).ceil().max(1.0) as usize;
            for k in 0..=steps {
                let q = e.a.lerp(e.b, k as f64 / steps as f64);
                cells.insert_box(i as u32, q - DVec3::splat(0.25 * cell), q + DVec3::splat(0.25 * cell));
            }
        }
        EdgeGrid { edges, cells }
    }

    /// The nearest edge within the grid's cell size (tangent-plane distance), if any.
    fn nearest(&self, p: DVec3) -> Option<(usize, f64, DVec3)> {
        let mut best: Option<(usize, f64, DVec3)> = None;
        for &i in self.cells.at(p) {
            let (d, q) = self.edges[i as usize].distance(p);
            if d < self.cells.cell && best.is_none_or(|b| d < b.1) {
                best = Some((i as usize, d, q));
            }
        }
        best
    }
}

/// The mesh's triangles in a grid, for the footpoint of a Gaussian (its nearest surface point):
/// cells at least as large as the largest height above the surface a Gaussian can have, so a
/// point's own cell holds every triangle that can be nearest.
struct TriangleGrid<'m> {
    mesh: &'m Mesh,
    cells: Cells,
}

impl<'m> TriangleGrid<'m> {
    fn new(mesh: &'m Mesh, cell: f64) -> TriangleGrid<'m> {
        let (lo, hi) = mesh.bounds();
        // No triangle in more than ~34³ cells whatever its size.
        let mut cells = Cells::new(cell.max(((hi - lo).max_element() / 32.0).max(1e-12)));
        for (t, tri) in mesh.triangles.iter().enumerate() {
            let v = tri.map(|i| mesh.positions[i as usize]);
            cells.insert_box(t as u32, v[0].min(v[1]).min(v[2]), v[0].max(v[1]).max(v[2]));
        }
        TriangleGrid { mesh, cells }
    }

    /// The nearest point of the surface to `p` and its triangle.
    fn footpoint(&self, p: DVec3) -> Option<(DVec3, usize)> {
        let mut best: Option<(f64, DVec3, usize)> = None;
        for &t in self.cells.at(p) {
            let v = self.mesh.triangles[t as usize].map(|i| self.mesh.positions[i as usize]);
            let q = crate::core::geometry::closest_on_triangle(p, v);
            let d = (q - p).length_squared();
            if best.is_none_or(|b| d < b.0) {
                best = Some((d, q, t as usize));
            }
        }
        best.map(|b| (b.1, b.2))
    }
}

/// Uniform in [0, 1) from an index (synthesis' integer hash).
fn unit(k: u64) -> f64 {
    crate::synth::grid::pcg2d(k as u32, (k >> 32) as u32).0 as f64 / 4_294_967_296.0
}

/// Measures `splats` (a bake of `mesh` whose Gaussians sit at most `max_height` above the
/// surface, `BakeReport::max_height`) against the mesh's UV seams with a band of half-width `band`
/// (world units). Every Gaussian is measured at its footpoint, the nearest point of the surface.
pub fn measure(mesh: &Mesh, splats: &Splats, band: f64, max_height: f64) -> SeamReport {
    measure_aligned(mesh, mesh, splats, band, max_height)
}

/// [`measure`] for a bake that synthesized at other coordinates than the atlas (chart alignment):
/// the seams are `atlas`'s, the texture frame is `synthesis`'s (the same mesh with the synthesis
/// coordinates as its UVs, `pipeline::BakeOutput::synthesis_mesh`).
pub fn measure_aligned(atlas: &Mesh, synthesis: &Mesh, splats: &Splats, band: f64, max_height: f64) -> SeamReport {
    let mesh = atlas;
    let (seams, inner) = edges(atlas, synthesis);
    let mut rep = SeamReport {
        seam_edges: seams.len(),
        band,
        frame_jump_deg: mean_jump(&seams),
        interior_frame_jump_deg: mean_jump(&inner),
        ..Default::default()
    };
    if seams.is_empty() || !(band > 0.0) {
        return rep;
    }
    let grid = EdgeGrid::new(&seams, band);
    // Areas, from a hash-placed area-weighted sampling of the surface.
    let per_area = 64.0 / (band * band);
    // Texels are counted at the coordinates the bake synthesized at.
    let uvt = synthesis.uv_triangles.as_ref();
    for t in 0..mesh.triangles.len() {
        let area = mesh.cross(t).length() * 0.5;
        let uv_area = uvt.map_or(0.0, |u| {
            let [a, b, c] = u[t].map(|i| synthesis.uvs[i as usize]);
            (b - a).perp_dot(c - a).abs() * 0.5
        });
        if !(area > 0.0) {
            continue;
        }
        let n = ((area * per_area).ceil() as usize).clamp(1, 1 << 16);
        let [a, b, c] = mesh.triangles[t].map(|i| mesh.positions[i as usize]);
        for s in 0..n {
            let key = ((t as u64) << 20) ^ s as u64;
            let (r1, r2) = (unit(2 * key).sqrt(), unit(2 * key + 1));
            let p = a * (1.0 - r1) + b * (r1 * (1.0 - r2)) + c * (r1 * r2);
            // Each sample stands for its share of the triangle's UV area.
            let w = uv_area / n as f64;
            if grid.nearest(p).is_some_and(|(_, d, _)| d < band) {
                rep.band_area += w;
            } else {
                rep.interior_area += w;
            }
        }
    }
    // Footpoints, in parallel.
    use rayon::prelude::*;
    let tris = TriangleGrid::new(mesh, 1.05 * max_height.max(band));
    let feet: Vec<DVec3> = (0..splats.len())
        .into_par_iter()
        .map(|i| {
            let p = splats.positions[i].as_dvec3();
            tris.footpoint(p).map_or(p, |f| f.0)
        })
        .collect();
    // Gaussians: band or interior, colour, and each band Gaussian's side and axis.
    let per = splats.sh.per_splat();
    let (mut cb, mut ci) = ([0.0f64; 3], [0.0f64; 3]);
    let mut sides: HashMap<usize, [[f64; 3]; 2]> = HashMap::new();
    let axis = |i: usize| {
        let s = splats.scales[i];
        let k = if s.x >= s.y && s.x >= s.z {
            Vec3::X
        } else if s.y >= s.z {
            Vec3::Y
        } else {
            Vec3::Z
        };
        (splats.rotations[i] * k).as_dvec3()
    };
    for i in 0..splats.len() {
        let p = feet[i];
        let c = splats.sh.coeffs[i * per].map(|v| dc_to_color(v) as f64);
        match grid.nearest(p) {
            Some((e, d, q)) if d < band => {
                rep.band_gaussians += 1;
                (0..3).for_each(|k| cb[k] += c[k]);
                add_axis(&mut sides, e, &seams[e], p, q, axis(i));
            }
            _ => {
                rep.interior_gaussians += 1;
                (0..3).for_each(|k| ci[k] += c[k]);
            }
        }
    }
    let db = rep.band_gaussians as f64 / rep.band_area.max(1e-300);
    let di = rep.interior_gaussians as f64 / rep.interior_area.max(1e-300);
    rep.density_ratio = if di > 0.0 { db / di } else { 0.0 };
    for k in 0..3 {
        let (b, i) = (cb[k] / rep.band_gaussians.max(1) as f64, ci[k] / rep.interior_gaussians.max(1) as f64);
        rep.colour_ratio[k] = if i > 0.0 { b / i } else { 0.0 };
    }
    rep.colour_deviation = rep.colour_ratio.iter().map(|r| (r - 1.0).abs()).fold(0.0, f64::max);
    let (jump, n) = jumps(&sides);
    rep.jump_edges = n;
    rep.direction_jump_deg = jump;
    // The same statistic across ordinary edges, for the baseline.
    let igrid = EdgeGrid::new(&inner, band);
    let mut isides: HashMap<usize, [[f64; 3]; 2]> = HashMap::new();
    for (i, &p) in feet.iter().enumerate() {
        if let Some((e, d, q)) = igrid.nearest(p) {
            if d >= band {
                continue;
            }
            add_axis(&mut isides, e, &inner[e], p, q, axis(i));
        }
    }
    rep.interior_jump_deg = jumps(&isides).0;
    rep
}

/// [`measure_aligned`]'s density and colour at the base points of a bake of `tex` with `opt` on
/// `atlas` read at `synthesis` (the mesh with the coordinates the bake synthesized at,
/// [`super::synthesis_mesh`]): the same bake with the texture's heights taken out (its thickness
/// and every offset's height scaled by 10⁻⁶), which keeps every Gaussian, its colour and its place
/// on the surface. Fills the `base_*` fields of `rep`.
pub fn at_base_points(
    rep: &mut SeamReport,
    atlas: &Mesh,
    synthesis: &Mesh,
    tex: &crate::core::texture::GaussianTexture,
    opt: &super::BakeOptions,
) -> Result<(), crate::error::BakeError> {
    let mut flat = tex.clone();
    flat.thickness *= 1e-6;
    flat.offsets.iter_mut().for_each(|o| o.z *= 1e-6);
    let (splats, r) = super::bake(synthesis, &flat, &super::BakeOptions { align_charts: false, ..opt.clone() })?;
    let b = measure_aligned(atlas, synthesis, &splats, rep.band, r.max_height);
    rep.base_density_ratio = Some(b.density_ratio);
    rep.base_colour_ratio = Some(b.colour_ratio);
    rep.base_colour_deviation = Some(b.colour_deviation);
    Ok(())
}

fn mean_jump(e: &[Edge]) -> f64 {
    let v: Vec<f64> = e.iter().map(|e| e.frame_jump).filter(|j| j.is_finite()).collect();
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The texture frame's mean turn across the seam edges and across the other edges of `mesh` at its
/// UVs, degrees (`frame_jump_deg` and `interior_frame_jump_deg` of [`measure`], without a bake).
pub fn frame_jumps(mesh: &Mesh) -> (f64, f64) {
    let (seams, inner) = edges(mesh, mesh);
    (mean_jump(&seams), mean_jump(&inner))
}

/// Adds a Gaussian's axis `ax` (footpoint `p`, nearest point `q` of edge `e`) to its side of
/// the edge: projected on that side's tangent plane, in the edge's frame (along it, across it), as
/// a doubled angle weighted by its length (axes have no sign).
fn add_axis(sides: &mut HashMap<usize, [[f64; 3]; 2]>, e: usize, edge: &Edge, p: DVec3, q: DVec3, ax: DVec3) {
    let side = ((p - q).dot(edge.m[0]) < 0.0) as usize;
    let n = edge.n[side];
    let ax = ax - n * n.dot(ax);
    let (x, y) = (ax.dot((edge.b - edge.a).normalize_or_zero()), ax.dot(edge.m[0]));
    let (r, ang) = ((x * x + y * y).sqrt(), 2.0 * y.atan2(x));
    let acc = sides.entry(e).or_default();
    acc[side][0] += r * ang.cos();
    acc[side][1] += r * ang.sin();
    acc[side][2] += 1.0;
}

/// The count-weighted mean over edges (with [`MIN_SIDE`] Gaussians a side) of the angle between
/// the two sides' mean axes, in degrees, and how many edges counted.
fn jumps(sides: &HashMap<usize, [[f64; 3]; 2]>) -> (f64, usize) {
    let mut keys: Vec<usize> = sides.keys().copied().collect();
    keys.sort_unstable();
    let (mut sum, mut weight, mut n) = (0.0, 0.0, 0);
    for k in keys {
        let s = sides[&k];
        if s[0][2] < MIN_SIDE as f64 || s[1][2] < MIN_SIDE as f64 {
            continue;
        }
        let (a0, a1) = (s[0][1].atan2(s[0][0]), s[1][1].atan2(s[1][0]));
        let mut d = (a0 - a1).abs() % std::f64::consts::TAU;
        if d > std::f64::consts::PI {
            d = std::f64::consts::TAU - d;
        }
        let w = s[0][2].min(s[1][2]);
        sum += w * d.to_degrees() / 2.0;
        weight += w;
        n += 1;
    }
    (if weight > 0.0 { sum / weight } else { 0.0 }, n)
}
