//! Chart alignment: the coordinates the bake synthesizes in, chosen so that the texture turns and
//! runs on across UV seams instead of restarting at every chart border.
//!
//! **Why.** The virtual texture is read at each triangle's UVs. A UV atlas lays its charts out in
//! whatever rotation, mirroring and place packs best, so across a seam the two sides read unrelated
//! parts of the texture and, worse, read it turned: every direction the texture holds (a blade's
//! lean, a row, a strand) turns with the chart, by 68° on average across spot's own seams and
//! 88° across xatlas's on bunny_2k. But the texture is synthesized, not stored: the bake may read
//! it at any coordinates. So each chart gets a similarity of its UVs (a possible mirror, a scale, a
//! rotation and a translation, which keep its shape), chosen so that neighbouring charts agree
//! along their seams. The mesh and its atlas are untouched: these are only where the texture is read.
//!
//! **Charts** are the connected pieces of the UV map: triangles that share a UV index, or an edge
//! whose two ends have the same UVs on both sides. A chart whose signed UV area is negative is laid
//! out mirrored (clockwise), and is reflected (u → −u) first, so every chart reads the texture the
//! same way round; and each chart is scaled to the mesh's world units per UV unit (√ of total world
//! over total UV area), so a texel has one world size on every chart, whatever UV space the atlas
//! gave it.
//!
//! **Rotations.** Across a seam edge the two sides hold the same world edge as UV vectors e_a and
//! e_b; the rotation φ taking e_b onto e_a is what chart b must turn by to agree with chart a
//! there. Per pair of charts, φ is the *mode* over their seam (the value agreed on within
//! [`AGREE_DEG`] by the most seam length): where one chart is the other unfolded, φ is constant along
//! the part of the seam that can be joined and sweeps through other values elsewhere, so a mean
//! would fit nowhere. The charts are joined along a maximum spanning tree of the seam graph
//! (weights: the agreeing seam length), and each chart is turned to agree with its parent. A closed
//! surface cannot be agreed on along every seam (a tangent field on a sphere has singularities; a
//! torus's own wrap seams join a chart to itself), so the seams off the tree keep a residual turn:
//! the tree leaves it on the shorter seams.
//!
//! **Translations.** Charts are then placed greedily, heaviest seam first: a chart is moved to meet
//! a placed neighbour it agrees with, at the best of a few candidate translations (the
//! least-squares fit of their agreeing seam vertices, and fits pinned at single seam edges, scored
//! by the seam length whose two sides then meet within [`JOINED`]). Across that seam the
//! synthesized pattern continues, up to the two charts' distortion. A placement covering more than
//! [`MAX_OVERLAP`] of what its island already holds (the unrolled surface folding back onto itself)
//! would repeat that texture and is refused; a chart no neighbour can take starts an island of its
//! own, keeping its turn, and islands are packed side by side, clear of each other. The coordinates
//! are rounded to f32, as a GLB stores them (TEXCOORD_1).
//!
//! **What it does not do.** Seams off the tree, seams whose charts cannot meet without overlapping,
//! and a chart's seams with itself still restart the pattern (spot joins 3 % of its seam length,
//! xatlas's bunny_2k 30 %, the demo torus none); a seamless parameterisation or a blend across the
//! seam band would be needed for those.

use crate::core::geometry::raster;
use crate::core::mesh::Mesh;
use glam::{DMat2, DVec2};
use serde::Serialize;
use std::collections::{HashMap, HashSet};

/// Share of a chart's area that may fall on charts already laid out before it starts an island.
pub const MAX_OVERLAP: f64 = 0.02;

/// A seam edge is joined when both its ends meet in the synthesis coordinates within this share of
/// its UV length.
pub const JOINED: f64 = 0.25;

/// Two seam edges agree on a chart's turn within this many degrees.
pub const AGREE_DEG: f64 = 10.0;

/// Two UVs this close (UV units) are the same point.
pub const SAME_UV: f64 = 1e-9;

/// What [`align`] did.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct ChartReport {
    pub charts: usize,
    /// Charts laid out clockwise in the atlas, reflected.
    pub mirrored: usize,
    /// Groups of charts laid out continuously; islands are placed apart.
    pub islands: usize,
    /// World length of the seam edges (between charts, or a chart's cut through itself).
    pub seam_length: f64,
    /// World length of seam edges whose two sides meet in the synthesis coordinates (both ends
    /// within [`JOINED`] of the edge's UV length): the texture continues across them.
    pub continued_length: f64,
}

/// The synthesis coordinates: one per UV index of the mesh (same indexing as `Mesh::uvs`).
#[derive(Clone, Debug)]
pub struct Alignment {
    pub uvs: Vec<DVec2>,
    /// Chart of each triangle.
    pub chart: Vec<u32>,
    pub report: ChartReport,
}

/// A manifold edge (exactly two triangles): its vertices, the two sides' triangles and UV indices
/// (at `a`, then at `b`), and whether it is a seam (the UVs differ at either end).
pub struct EdgeSides {
    pub a: u32,
    pub b: u32,
    pub tris: [usize; 2],
    pub uv: [[u32; 2]; 2],
    pub seam: bool,
}

impl EdgeSides {
    /// The edge's world length.
    pub fn length(&self, mesh: &Mesh) -> f64 {
        (mesh.positions[self.a as usize] - mesh.positions[self.b as usize]).length()
    }
}

/// Whether an edge's two sides, with ends `pa` and `pb`, meet: both ends within [`JOINED`] of the
/// edge's length on side a.
fn meets(pa: [DVec2; 2], pb: [DVec2; 2]) -> bool {
    let len = (pa[1] - pa[0]).length();
    (pa[0] - pb[0]).length() <= JOINED * len && (pa[1] - pb[1]).length() <= JOINED * len
}

/// Every manifold edge of a mesh with UVs, in a fixed order (by vertex pair).
pub fn edge_sides(mesh: &Mesh) -> Vec<EdgeSides> {
    let Some(uvt) = mesh.uv_triangles.as_ref() else { return Vec::new() };
    let mut by_edge: HashMap<(u32, u32), Vec<(usize, usize)>> = HashMap::new();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            by_edge.entry((a.min(b), a.max(b))).or_default().push((t, k));
        }
    }
    let mut keys: Vec<_> = by_edge.keys().copied().collect();
    keys.sort_unstable();
    keys.into_iter()
        .filter_map(|(a, b)| {
            let s = &by_edge[&(a, b)];
            if s.len() != 2 || a == b {
                return None;
            }
            // Corner k of the triangle runs from vertex k to k + 1: whichever of them is `a`.
            let side = |(t, k): (usize, usize)| {
                let (i, j) = (uvt[t][k], uvt[t][(k + 1) % 3]);
                if mesh.triangles[t][k] == a {
                    [i, j]
                } else {
                    [j, i]
                }
            };
            let uv = [side(s[0]), side(s[1])];
            let same = |end: usize| (mesh.uvs[uv[0][end] as usize] - mesh.uvs[uv[1][end] as usize]).length() <= SAME_UV;
            Some(EdgeSides { a, b, tris: [s[0].0, s[1].0], uv, seam: !(same(0) && same(1)) })
        })
        .collect()
}

/// Per triangle, the triangle across the edge opposite each of its corners where the UV map
/// continues over that edge (a manifold edge whose two sides have the same UVs), `u32::MAX` where
/// it does not: what [`super::locate`] walks over. Corners are joined by their positions' values,
/// not their indices, so a mesh read from glTF (vertices split wherever any attribute differs)
/// walks exactly like the mesh it was written from.
pub fn uv_neighbours(mesh: &Mesh) -> Vec<[u32; 3]> {
    let mut nb = vec![[u32::MAX; 3]; mesh.triangles.len()];
    let Some(uvt) = mesh.uv_triangles.as_ref() else { return nb };
    let mut ids: HashMap<[u64; 3], u32> = HashMap::new();
    let welded: Vec<u32> = mesh
        .positions
        .iter()
        .map(|p| {
            let next = ids.len() as u32;
            *ids.entry(p.to_array().map(f64::to_bits)).or_insert(next)
        })
        .collect();
    // The edge opposite corner k runs from corner k + 1 to k + 2.
    let mut by_edge: HashMap<(u32, u32), Vec<(usize, usize)>> = HashMap::new();
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (welded[tri[(k + 1) % 3] as usize], welded[tri[(k + 2) % 3] as usize]);
            if a != b {
                by_edge.entry((a.min(b), a.max(b))).or_default().push((t, k));
            }
        }
    }
    // The UV of the corner of triangle t at welded vertex w.
    let uv_at = |t: usize, w: u32| (0..3).find(|&c| welded[mesh.triangles[t][c] as usize] == w).map(|c| mesh.uvs[uvt[t][c] as usize]);
    for (&(a, b), sides) in &by_edge {
        let &[(t0, k0), (t1, k1)] = sides.as_slice() else { continue };
        if t0 == t1 {
            continue;
        }
        let same = |w: u32| matches!((uv_at(t0, w), uv_at(t1, w)), (Some(p), Some(q)) if (p - q).length() <= SAME_UV);
        if same(a) && same(b) {
            nb[t0][k0] = t1 as u32;
            nb[t1][k1] = t0 as u32;
        }
    }
    nb
}

/// Each triangle's UV chart: the connected parts of `neighbours` ([`uv_neighbours`]), each named
/// by its lowest-numbered triangle (the root the union-find keeps).
pub fn uv_charts(neighbours: &[[u32; 3]]) -> Vec<u32> {
    let n = neighbours.len();
    let mut uf = UnionFind((0..n as u32).collect());
    for (t, nb) in neighbours.iter().enumerate() {
        for &o in nb.iter().filter(|&&o| (o as usize) < n) {
            uf.union(t as u32, o);
        }
    }
    (0..n as u32).map(|t| uf.find(t)).collect()
}

struct UnionFind(Vec<u32>);

impl UnionFind {
    fn find(&mut self, mut x: u32) -> u32 {
        while self.0[x as usize] != x {
            let p = self.0[self.0[x as usize] as usize];
            self.0[x as usize] = p;
            x = p;
        }
        x
    }
    fn union(&mut self, a: u32, b: u32) {
        let (a, b) = (self.find(a), self.find(b));
        if a != b {
            self.0[a.max(b) as usize] = a.min(b);
        }
    }
}

/// Rotation by angle θ.
fn rot(theta: f64) -> DMat2 {
    DMat2::from_angle(theta)
}

/// A chart's rigid motion: `p ↦ r · m(p) + o`, m the optional mirror u → −u.
#[derive(Clone, Copy, Debug)]
struct Motion {
    mirror: bool,
    /// Uniform scale: brings the chart to the mesh's texel density.
    scale: f64,
    theta: f64,
    o: DVec2,
}

impl Motion {
    /// Mirrored and scaled, not yet turned or moved.
    fn local(&self, p: DVec2) -> DVec2 {
        self.scale * if self.mirror { DVec2::new(-p.x, p.y) } else { p }
    }
    fn apply(&self, p: DVec2) -> DVec2 {
        rot(self.theta) * self.local(p) + self.o
    }
}

/// The synthesis coordinates of `mesh` (see the module docs), or `None` when it has no UVs or no
/// UV area (then the atlas is read as it is).
pub fn align(mesh: &Mesh) -> Option<Alignment> {
    let uvt = mesh.uv_triangles.as_ref()?;
    let nt = mesh.triangles.len();
    let edges = edge_sides(mesh);
    // Charts: union over shared UV indices and UV-continuous edges.
    let mut uf = UnionFind((0..nt as u32).collect());
    let mut owner: Vec<u32> = vec![u32::MAX; mesh.uvs.len()];
    for (t, tri) in uvt.iter().enumerate() {
        for &k in tri {
            let o = &mut owner[k as usize];
            if *o == u32::MAX {
                *o = t as u32;
            } else {
                uf.union(*o, t as u32);
            }
        }
    }
    for e in edges.iter().filter(|e| !e.seam) {
        uf.union(e.tris[0] as u32, e.tris[1] as u32);
    }
    let mut id: HashMap<u32, u32> = HashMap::new();
    let chart: Vec<u32> = (0..nt as u32)
        .map(|t| {
            let r = uf.find(t);
            let n = id.len() as u32;
            *id.entry(r).or_insert(n)
        })
        .collect();
    let nc = id.len();
    let tri_uv = |t: usize| uvt[t].map(|i| mesh.uvs[i as usize]);
    // Per chart: signed UV area (its orientation), UV area and world area.
    let (mut signed, mut area, mut world) = (vec![0.0f64; nc], vec![0.0f64; nc], vec![0.0f64; nc]);
    for t in 0..nt {
        let [a, b, c] = tri_uv(t);
        let s = (b - a).perp_dot(c - a) * 0.5;
        let ch = chart[t] as usize;
        signed[ch] += s;
        area[ch] += s.abs();
        world[ch] += mesh.cross(t).length() * 0.5;
    }
    // Scale: each chart's world units per UV unit (√ of its world over its UV area) brought to the
    // mesh's (√ of the totals), so a texel has one world size on every chart.
    let (tw, tu) = (world.iter().sum::<f64>(), area.iter().sum::<f64>());
    let k = (tw / tu.max(1e-300)).sqrt();
    let scale = |c: usize| {
        let s = (world[c] / area[c].max(1e-300)).sqrt() / k;
        if s.is_finite() && s > 0.0 {
            s.clamp(1.0 / 8.0, 8.0)
        } else {
            1.0
        }
    };
    let mut motion: Vec<Motion> =
        (0..nc).map(|c| Motion { mirror: signed[c] < 0.0, scale: scale(c), theta: 0.0, o: DVec2::ZERO }).collect();
    // Seam edges between two charts, per chart pair: Σ w·(cos φ, sin φ), Σ w, and the edges.
    struct Pair {
        /// Σ w·(cos φ, sin φ) over the consistent edges, and their length.
        sum: DVec2,
        weight: f64,
        /// The consistent seam edges, and every edge's (φ, w) until then.
        edges: Vec<usize>,
        phis: Vec<(f64, f64)>,
    }
    let mut pairs: HashMap<(u32, u32), Pair> = HashMap::new();
    // An edge's ends on side `s`, through `f`.
    let ends = |e: &EdgeSides, s: usize, uvs: &[DVec2], f: &dyn Fn(DVec2) -> DVec2| e.uv[s].map(|i| f(uvs[i as usize]));
    let mut seam_length = 0.0;
    for (ei, e) in edges.iter().enumerate() {
        if !e.seam {
            continue;
        }
        let w = e.length(mesh);
        seam_length += w;
        let (c0, c1) = (chart[e.tris[0]], chart[e.tris[1]]);
        if c0 == c1 || !(w > 0.0) {
            continue;
        }
        // Orient the pair (lower chart first): φ turns the higher chart's edge onto the lower's.
        let (sa, sb, ca, cb) = if c0 < c1 { (0, 1, c0, c1) } else { (1, 0, c1, c0) };
        let pa = ends(e, sa, &mesh.uvs, &|p| motion[ca as usize].local(p));
        let pb = ends(e, sb, &mesh.uvs, &|p| motion[cb as usize].local(p));
        let (ea, eb) = (pa[1] - pa[0], pb[1] - pb[0]);
        if ea.length_squared() == 0.0 || eb.length_squared() == 0.0 {
            continue;
        }
        let phi = eb.perp_dot(ea).atan2(eb.dot(ea));
        let p = pairs.entry((ca, cb)).or_insert(Pair { sum: DVec2::ZERO, weight: 0.0, edges: Vec::new(), phis: Vec::new() });
        p.phis.push((phi, w));
        p.edges.push(ei);
    }
    // Each pair's turn is the mode of φ over its seam, not the mean: where one chart is the other
    // unfolded (two halves of a body), φ is constant along the part of the seam that can be joined
    // and differs elsewhere (by twice the angle between the seam and the fold), so the mean would
    // fit nowhere. The mode is the φ agreed on (within [`AGREE_DEG`]) by the most seam length, at
    // up to 256 sampled edges; the pair keeps the agreeing edges and their circular mean.
    let tol = AGREE_DEG.to_radians();
    let close = |x: f64, y: f64| {
        let d = x - y;
        d.sin().atan2(d.cos()).abs() <= tol
    };
    for p in pairs.values_mut() {
        let stride = p.phis.len().div_ceil(256).max(1);
        let best = p
            .phis
            .iter()
            .step_by(stride)
            .map(|&(c, _)| (p.phis.iter().filter(|(f, _)| close(*f, c)).map(|x| x.1).sum::<f64>(), c))
            .fold((f64::NEG_INFINITY, 0.0), |b, x| if x.0 > b.0 { x } else { b })
            .1;
        let keep: Vec<usize> = (0..p.phis.len()).filter(|&k| close(p.phis[k].0, best)).collect();
        p.sum = keep.iter().map(|&k| DVec2::new(p.phis[k].0.cos(), p.phis[k].0.sin()) * p.phis[k].1).sum();
        p.weight = keep.iter().map(|&k| p.phis[k].1).sum();
        p.edges = keep.iter().map(|&k| p.edges[k]).collect();
    }
    let total_area: f64 = (0..nc).map(|c| area[c] * motion[c].scale * motion[c].scale).sum();
    if !(total_area > 0.0 && total_area.is_finite()) {
        // No UV area to lay out (every UV triangle degenerate): the atlas as it is.
        return None;
    }
    let cell = total_area.sqrt() / 128.0;
    // The triangles of each chart, and its coarse cells (for the overlap test) under a motion.
    let mut tris_of: Vec<Vec<usize>> = vec![Vec::new(); nc];
    for t in 0..nt {
        tris_of[chart[t] as usize].push(t);
    }
    let cells_of = |c: usize, m: &Motion| {
        let mut out = Vec::new();
        for &t in &tris_of[c] {
            let q = tri_uv(t).map(|p| m.apply(p) / cell);
            let (lo, hi) = (q[0].min(q[1]).min(q[2]), q[0].max(q[1]).max(q[2]));
            // A sliver spanning more cells than the whole layout has area for covers next to
            // nothing: skipped, so no triangle's box bounds the work.
            if (hi - lo + 1.0).element_product() <= (1 << 20) as f64 {
                raster(q, &mut out);
            }
        }
        out.sort_unstable();
        out.dedup();
        out
    };
    let mut keys: Vec<(u32, u32)> = pairs.keys().copied().collect();
    keys.sort_unstable();
    let mut nbrs: Vec<Vec<(u32, u32)>> = vec![Vec::new(); nc];
    for &k in &keys {
        nbrs[k.0 as usize].push(k);
        nbrs[k.1 as usize].push(k);
    }
    // Rotations: along a maximum spanning tree of the seam graph (Kruskal, ties by chart ids),
    // breadth-first from the largest chart of each tree, each chart turned by its pair's φ.
    let phi = |k: (u32, u32)| pairs[&k].sum.y.atan2(pairs[&k].sum.x);
    let mut order = keys.clone();
    order.sort_by(|x, y| pairs[y].weight.total_cmp(&pairs[x].weight).then(x.cmp(y)));
    let mut forest = UnionFind((0..nc as u32).collect());
    let mut tree: Vec<Vec<(u32, (u32, u32))>> = vec![Vec::new(); nc];
    for &(a, b) in &order {
        if forest.find(a) != forest.find(b) {
            forest.union(a, b);
            tree[a as usize].push((b, (a, b)));
            tree[b as usize].push((a, (a, b)));
        }
    }
    let mut by_area: Vec<u32> = (0..nc as u32).collect();
    by_area.sort_by(|&x, &y| area[y as usize].total_cmp(&area[x as usize]).then(x.cmp(&y)));
    let mut turned = vec![false; nc];
    for &root in &by_area {
        if turned[root as usize] {
            continue;
        }
        turned[root as usize] = true;
        let mut queue = std::collections::VecDeque::from([root]);
        while let Some(a) = queue.pop_front() {
            for &(b, key) in &tree[a as usize] {
                if !turned[b as usize] {
                    let ta = motion[a as usize].theta;
                    motion[b as usize].theta = if a == key.0 { ta + phi(key) } else { ta - phi(key) };
                    turned[b as usize] = true;
                    queue.push_back(b);
                }
            }
        }
    }
    // Whether a pair's charts agree across their seam as turned (within [`AGREE_DEG`]): the tree's pairs do,
    // others where the surface lets them.
    let agree = |key: (u32, u32), motion: &[Motion]| {
        let d = motion[key.0 as usize].theta + phi(key) - motion[key.1 as usize].theta;
        d.sin().atan2(d.cos()).abs() <= tol
    };
    // Candidate translations of chart b next to placed chart a, each with the seam length it
    // joins (both ends of an edge within [`JOINED`] of its length): the least-squares fit of all
    // their seam vertices, and fits that pin one seam edge's midpoint, at up to 24 edges spread over
    // the seam. A seam that runs around a whole chart (a body cut into halves) cannot be joined
    // everywhere at once; pinned at one edge, the half of it near that edge can.
    let candidates = |a: u32, b: u32, key: (u32, u32), motion: &[Motion]| {
        let p = &pairs[&key];
        let (ma, mb) = (motion[a as usize], motion[b as usize]);
        let r = rot(mb.theta);
        // Per seam edge: world length, and both ends on each side (a's placed, b's turned).
        let sides: Vec<(f64, [DVec2; 2], [DVec2; 2])> = p
            .edges
            .iter()
            .map(|&ei| {
                let e = &edges[ei];
                let (sa, sb) = if chart[e.tris[0]] == a { (0, 1) } else { (1, 0) };
                let pa = ends(e, sa, &mesh.uvs, &|p| ma.apply(p));
                let pb = ends(e, sb, &mesh.uvs, &|p| r * mb.local(p));
                (e.length(mesh), pa, pb)
            })
            .collect();
        let joined = |o: DVec2| -> f64 { sides.iter().filter(|(_, pa, pb)| meets(*pa, pb.map(|p| p + o))).map(|e| e.0).sum() };
        let (mut acc, mut wsum) = (DVec2::ZERO, 0.0);
        for (w, pa, pb) in &sides {
            acc += (pa[0] - pb[0] + pa[1] - pb[1]) * *w;
            wsum += 2.0 * w;
        }
        let mut out = vec![if wsum > 0.0 { acc / wsum } else { DVec2::ZERO }];
        let stride = sides.len().div_ceil(24).max(1);
        out.extend(sides.iter().step_by(stride).map(|(_, pa, pb)| (pa[0] + pa[1] - pb[0] - pb[1]) * 0.5));
        let mut scored: Vec<(f64, usize, Motion)> = out.into_iter().enumerate().map(|(k, o)| (joined(o), k, Motion { o, ..mb })).collect();
        scored.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        scored
    };
    // Translations: greedy growth, heaviest seam first (Prim's order on the seam graph). A chart
    // joins the island of the placed neighbour it shares the most seam with, among those it agrees
    // with as turned and whose placement does not overlap the island; when none is left, the
    // largest unplaced chart starts an island.
    use std::collections::BinaryHeap;
    // (seam length's bits, pair, placed chart): the heaviest seam first, ties by the lower pair.
    type Candidate = (u64, std::cmp::Reverse<(u32, u32)>, u32);
    let mut heap: BinaryHeap<Candidate> = BinaryHeap::new();
    let mut placed = vec![false; nc];
    let mut island_of = vec![0usize; nc];
    let mut islands: Vec<HashSet<(i64, i64)>> = Vec::new();
    let push = |heap: &mut BinaryHeap<_>, a: u32, nbrs: &[Vec<(u32, u32)>], placed: &[bool]| {
        for &k in &nbrs[a as usize] {
            let b = if k.0 == a { k.1 } else { k.0 };
            if !placed[b as usize] {
                heap.push((pairs[&k].weight.to_bits(), std::cmp::Reverse(k), a));
            }
        }
    };
    loop {
        while let Some((_, std::cmp::Reverse(key), a)) = heap.pop() {
            let b = if key.0 == a { key.1 } else { key.0 };
            if placed[b as usize] || !agree(key, &motion) {
                continue;
            }
            let isl = island_of[a as usize];
            for (joins, _, mb) in candidates(a, b, key, &motion) {
                if !(joins > 0.0) {
                    break;
                }
                let cells = cells_of(b as usize, &mb);
                let overlap = cells.iter().filter(|c| islands[isl].contains(c)).count();
                if (overlap as f64) <= MAX_OVERLAP * cells.len() as f64 {
                    islands[isl].extend(cells);
                    island_of[b as usize] = isl;
                    motion[b as usize] = mb;
                    placed[b as usize] = true;
                    push(&mut heap, b, &nbrs, &placed);
                    break;
                }
            }
        }
        let Some(&c) = by_area.iter().find(|&&c| !placed[c as usize]) else { break };
        let c = c as usize;
        islands.push(cells_of(c, &motion[c]).into_iter().collect());
        island_of[c] = islands.len() - 1;
        placed[c] = true;
        push(&mut heap, c as u32, &nbrs, &placed);
    }
    // Pack the islands: the first stays where it is; the others on shelves above it, each moved by
    // a whole translation, with a gap between boxes.
    let ni = islands.len();
    let mut lo = vec![DVec2::splat(f64::INFINITY); ni];
    let mut hi = vec![DVec2::splat(f64::NEG_INFINITY); ni];
    for t in 0..nt {
        let c = chart[t] as usize;
        for p in tri_uv(t) {
            let q = motion[c].apply(p);
            lo[island_of[c]] = lo[island_of[c]].min(q);
            hi[island_of[c]] = hi[island_of[c]].max(q);
        }
    }
    let mut shift = vec![DVec2::ZERO; ni];
    if ni > 1 && lo[0].is_finite() {
        let gap = total_area.sqrt() * 0.02;
        let total_box: f64 = (0..ni).filter(|&i| lo[i].is_finite()).map(|i| ((hi[i] - lo[i]) + gap).element_product()).sum();
        let width = (hi[0].x - lo[0].x).max(total_box.sqrt());
        let mut rest: Vec<usize> = (1..ni).filter(|&i| lo[i].is_finite()).collect();
        rest.sort_by(|&x, &y| (hi[y].y - lo[y].y).total_cmp(&(hi[x].y - lo[x].y)).then(x.cmp(&y)));
        let (mut x, mut y, mut row) = (lo[0].x, hi[0].y + gap, 0.0f64);
        for i in rest {
            let size = hi[i] - lo[i];
            if x > lo[0].x && x + size.x > lo[0].x + width {
                x = lo[0].x;
                y += row + gap;
                row = 0.0;
            }
            shift[i] = DVec2::new(x, y) - lo[i];
            x += size.x + gap;
            row = row.max(size.y);
        }
    }
    let mut uvs = mesh.uvs.clone();
    for (k, &t) in owner.iter().enumerate() {
        if t != u32::MAX {
            let c = chart[t as usize] as usize;
            // Rounded to f32, as a GLB stores them (TEXCOORD_1), so a bake from the file's
            // coordinates is the same bake.
            uvs[k] = (motion[c].apply(mesh.uvs[k]) + shift[island_of[c]]).as_vec2().as_dvec2();
        }
    }
    // Which seams now meet (a fold from +0: `sum` of nothing is −0, which JSON shows as `-0.0`).
    let continued_length: f64 = edges
        .iter()
        .filter(|e| e.seam && meets(ends(e, 0, &uvs, &|p| p), ends(e, 1, &uvs, &|p| p)))
        .map(|e| e.length(mesh))
        .fold(0.0, |a, b| a + b);
    let report =
        ChartReport { charts: nc, mirrored: motion.iter().filter(|m| m.mirror).count(), islands: ni, seam_length, continued_length };
    Some(Alignment { uvs, chart, report })
}

/// `mesh` with its UVs replaced by the synthesis coordinates (unchanged where [`align`] gives none), and what the
/// alignment did.
pub fn aligned_mesh(mesh: &Mesh) -> (Mesh, Option<ChartReport>) {
    match align(mesh) {
        Some(a) => (Mesh { uvs: a.uvs, ..mesh.clone() }, Some(a.report)),
        None => (mesh.clone(), None),
    }
}
