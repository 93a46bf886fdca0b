//! Meshes, unwrapping and baking on every mesh in ../shared/data/meshes.

mod common;
use common::*;
use glam::DVec3;
use gtex::bake::{self, BakeOptions};
use gtex::mesh::{load, unwrap, Mesh};
use gtex::texturize::{self, TexturizeOptions};
use gtex::{formats, GaussianTexture};
use std::sync::OnceLock;

fn mesh_file(name: &str) -> std::path::PathBuf {
    data().join("meshes").join(name)
}

const MESHES: &[&str] = &[
    "spot.obj",
    "suzanne.obj",
    "bunny_2k.ply",
    "Duck.glb",
    "BoxTextured.glb",
    "fuze.obj",
    "capsule.obj",
    "joined_tetrahedra.obj",
    "negative_indices.obj",
    "polygonfaces.obj",
    "wallhole.obj",
    "tube.obj",
    "SphereMidPoly.obj",
];

/// A small grass texture (the 5 cm lawn), so that baking every mesh stays fast.
fn grass() -> &'static GaussianTexture {
    static T: OnceLock<GaussianTexture> = OnceLock::new();
    T.get_or_init(|| {
        let (s, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
        texturize::texturize(&s, &TexturizeOptions::default()).unwrap().texture
    })
}

fn prepared(name: &str) -> Mesh {
    let (mut m, _) = load(&mesh_file(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
    if gtex::mesh::uvs_usable(&m).is_err() {
        unwrap::unwrap(&mut m, Default::default(), Default::default()).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    m
}

fn point_triangle_distance(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
    // Closest point on a triangle (Ericson, Real-Time Collision Detection 5.1.5).
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (p - a).length();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (p - b).length();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return (p - (a + ab * (d1 / (d1 - d3)))).length();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (p - c).length();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return (p - (a + ac * (d2 / (d2 - d6)))).length();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return (p - (b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6))))).length();
    }
    let denom = 1.0 / (va + vb + vc);
    (p - (a + ab * (vb * denom) + ac * (vc * denom))).length()
}

#[test]
fn every_mesh_loads_unwraps_and_bakes_without_nan() {
    for name in MESHES {
        let m = prepared(name);
        assert!(m.uv_triangles.is_some(), "{name}");
        let opt = BakeOptions { texel_size: Some((m.area().sqrt() / 64.0).max(1e-9)), ..Default::default() };
        let (s, rep) = bake::bake(&m, grass(), &opt).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(rep.gaussians > 0, "{name}: nothing baked");
        s.check().unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(rep.max_anisotropy.is_finite());
    }
}

#[test]
fn baked_centres_lie_within_the_height_bound_of_the_surface() {
    for name in ["BoxTextured.glb", "tube.obj", "fuze.obj"] {
        let m = prepared(name);
        let opt = BakeOptions { texel_size: Some(m.area().sqrt() / 48.0), ..Default::default() };
        let (s, rep) = bake::bake(&m, grass(), &opt).unwrap();
        let tris: Vec<[DVec3; 3]> = m.triangles.iter().map(|t| t.map(|i| m.positions[i as usize])).collect();
        let mut worst: f64 = 0.0;
        for p in s.positions.iter().step_by(7) {
            let p = p.as_dvec3();
            let d = tris.iter().map(|t| point_triangle_distance(p, t[0], t[1], t[2])).fold(f64::INFINITY, f64::min);
            worst = worst.max(d);
        }
        let tol = 1e-5 * m.area().sqrt();
        assert!(worst <= rep.max_height + tol, "{name}: a centre is {worst} from the surface, bound {}", rep.max_height);
    }
}

/// A level of detail merges each block chart by chart, only the texels the chart covers: two
/// squares 2 apart whose UV charts touch (a tight atlas, kept as it is) bake at levels 2 and 3
/// with every merge on its own square (none between them, where a merge of both charts' texels
/// would land) and every texel the full bake covers.
#[test]
fn level_of_detail_merges_stay_on_their_chart() {
    use glam::DVec2;
    let mut m = Mesh::default();
    for (x0, u0) in [(0.0, 0.06), (3.0, 0.505)] {
        let base = m.positions.len() as u32;
        for (a, b) in [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)] {
            m.positions.push(DVec3::new(x0 + a, b, 0.0));
            m.uvs.push(DVec2::new(u0 + a * 0.445, 0.06 + b * 0.445));
        }
        m.triangles.push([base, base + 1, base + 2]);
        m.triangles.push([base, base + 2, base + 3]);
    }
    m.uv_triangles = Some(m.triangles.clone());
    let opt = |lod| BakeOptions { texel_size: Some(1.0 / 60.0), align_charts: false, lod, ..Default::default() };
    // Each square's alpha mass seen from above (Σ opacity × 1-σ footprint).
    let masses = |s: &gtex::Splats| {
        let mut m = [0.0f64; 2];
        for i in 0..s.len() {
            let c = gtex::core::splats::covariance(s.rotations[i], s.scales[i]);
            let top = std::f64::consts::PI * (c.x_axis.x * c.y_axis.y - c.y_axis.x * c.y_axis.x).max(0.0).sqrt();
            m[usize::from(s.positions[i].x > 2.0)] += s.opacities[i] * top;
        }
        m
    };
    let (full, full_rep) = bake::bake(&m, grass(), &opt(0)).unwrap();
    let full_mass = masses(&full);
    for lod in [2, 3] {
        let (s, rep) = bake::bake(&m, grass(), &opt(lod)).unwrap();
        assert_eq!(rep.texels_covered, full_rep.texels_covered, "level {lod}: the texels the full bake covers");
        let mass = masses(&s);
        for q in 0..2 {
            let r = mass[q] / full_mass[q];
            assert!((r - 1.0).abs() < 0.01, "level {lod}: square {q} holds {r} of its full bake's mass");
        }
        let margin = rep.texel_size;
        for p in &s.positions {
            let x = p.x as f64;
            assert!(
                (-margin..=1.0 + margin).contains(&x) || (3.0 - margin..=4.0 + margin).contains(&x),
                "level {lod}: a merge at x = {x}, off both squares"
            );
        }
    }
}

#[test]
fn far_from_the_origin_bakes_the_same_shape() {
    let m = prepared("spot.obj");
    let mut far = m.clone();
    let offset = DVec3::new(1e5, -2e5, 3e5);
    far.positions.iter_mut().for_each(|p| *p += offset);
    let opt = BakeOptions { texel_size: Some(0.02), ..Default::default() };
    let (a, ra) = bake::bake(&m, grass(), &opt).unwrap();
    let (b, rb) = bake::bake(&far, grass(), &opt).unwrap();
    assert_eq!(ra.gaussians, rb.gaussians);
    // f32 positions at 3e5 have ~0.03 resolution; the shapes agree to that.
    let worst = a.positions.iter().zip(&b.positions).map(|(x, y)| (y.as_dvec3() - offset - x.as_dvec3()).length()).fold(0.0, f64::max);
    assert!(worst < 0.05, "{worst}");
    // Scales come from edge lengths computed in f64 over UV perimeters; the chart-aligned UVs are
    // rounded to f32 (as a GLB stores them), whose last bit on a UV edge a few hundredths long is
    // ~1e-5 of it: equal to that.
    let worst_scale = a.scales.iter().zip(&b.scales).map(|(x, y)| ((*x - *y) / *x).abs().max_element()).fold(0.0, f64::max);
    assert!(worst_scale < 3e-5, "{worst_scale}");
    let (c, _) = bake::bake(&m, grass(), &BakeOptions { align_charts: false, ..opt.clone() }).unwrap();
    let (d, _) = bake::bake(&far, grass(), &BakeOptions { align_charts: false, ..opt }).unwrap();
    let worst_scale = c.scales.iter().zip(&d.scales).map(|(x, y)| ((*x - *y) / *x).abs().max_element()).fold(0.0, f64::max);
    assert!(worst_scale < 1e-6, "at the atlas's own UVs: {worst_scale}");
}

#[test]
fn tiling_uvs_and_determinism() {
    // BoxTextured's UVs reach 6.0: they read further into the infinite synthesized texture.
    let m = prepared("BoxTextured.glb");
    assert!(m.uvs.iter().any(|u| u.x > 1.5 || u.y > 1.5));
    let opt = BakeOptions { texel_size: Some(0.05), ..Default::default() };
    // Explicit pools of 1 and 4 threads (the default pool has one thread on a one-core runner).
    let with = |n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap().install(|| bake::bake(&m, grass(), &opt).unwrap().0);
    let (a, b) = (with(1), with(4));
    assert!(!a.is_empty());
    assert!(a == b, "bake must not depend on the thread count");
}

#[test]
fn cli_bake_reports_the_documented_keys() {
    let dir = tempfile::tempdir().unwrap();
    let tex = dir.path().join("grass.gtex.exr");
    formats::write_texture(&tex, grass(), Default::default()).unwrap();
    let out = dir.path().join("bunny.ply");
    let res = gtex()
        .arg("bake")
        .arg("--texture")
        .arg(&tex)
        .arg("--mesh")
        .arg(mesh_file("bunny_2k.ply"))
        .arg("-o")
        .arg(&out)
        .arg("--json")
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    for k in ["triangles", "texels_covered", "gaussians", "dropped_transparent", "max_anisotropy", "seconds"] {
        assert!(v[k].is_number(), "bake JSON lacks {k}: {v}");
    }
    assert!(!v["unwrap"].is_null(), "the bunny has no UVs: xatlas must have run");
    let c = &v["charts"];
    assert!(c["charts"].as_u64().unwrap() > 1 && c["islands"].as_u64().unwrap() >= 1, "{c}");
    assert!(c["continued_length"].as_f64().unwrap() <= c["seam_length"].as_f64().unwrap(), "{c}");
    let (s, _) = formats::read_splats(&out).unwrap();
    assert_eq!(s.len() as u64, v["gaussians"].as_u64().unwrap());
    // unwrap verb.
    let obj = dir.path().join("bunny.obj");
    let res = gtex().arg("unwrap").arg(mesh_file("bunny_2k.ply")).arg("-o").arg(&obj).arg("--json").output().unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert!(v["charts"].as_u64().unwrap() > 1);
    let (back, _) = load(&obj).unwrap();
    assert!(back.uv_triangles.is_some() && back.triangles.len() == 1999);
    // GLB output reads back (with the gltf crate, through gtex's loader) with its UVs.
    let glb = dir.path().join("bunny.glb");
    assert!(gtex().arg("unwrap").arg(mesh_file("bunny_2k.ply")).arg("-o").arg(&glb).arg("-q").status().unwrap().success());
    let (g, _) = load(&glb).unwrap();
    assert_eq!(g.triangles.len(), 1999);
    assert!(g.uv_triangles.is_some());
    // The reference code's sphere has a valid atlas and keeps it; BoxTextured's UVs tile beyond
    // [0, 1] and the Duck's mirrored halves overlap: both are refused for --uv keep.
    let sphere = dir.path().join("sphere.obj");
    assert!(gtex()
        .arg("unwrap")
        .arg(mesh_file("SphereMidPoly.obj"))
        .arg("-o")
        .arg(&sphere)
        .args(["--uv", "keep", "-q"])
        .status()
        .unwrap()
        .success());
    for (m, why) in [("BoxTextured.glb", "leave [0, 1]"), ("Duck.glb", "overlap")] {
        let res = gtex().arg("unwrap").arg(mesh_file(m)).arg("-o").arg(dir.path().join("x.obj")).args(["--uv", "keep"]).output().unwrap();
        assert_eq!(res.status.code(), Some(1), "{m}");
        assert!(String::from_utf8_lossy(&res.stderr).contains(why), "{m}");
    }
    // --uv keep on a mesh without UVs is a clear error.
    let res = gtex()
        .arg("unwrap")
        .arg(mesh_file("bunny_2k.ply"))
        .arg("-o")
        .arg(dir.path().join("x.obj"))
        .args(["--uv", "keep"])
        .output()
        .unwrap();
    assert_eq!(res.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&res.stderr).contains("no UVs"));
}

#[test]
fn non_finite_meshes_are_refused_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("nan.obj");
    std::fs::write(&p, "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n").unwrap();
    let e = load(&p).unwrap_err().to_string();
    assert!(e.contains("nan.obj") && (e.contains("not finite") || e.contains("non-finite")), "{e}");
    let out = dir.path().join("out.ply");
    let res =
        gtex().arg("bake").arg("--texture").arg(splat_file("lod5_tile_0.ply")).arg("--mesh").arg(&p).arg("-o").arg(&out).output().unwrap();
    assert_eq!(res.status.code(), Some(1));
    assert!(!out.exists());
}

#[test]
fn huge_and_tiny_meshes_bake_alike() {
    let m = prepared("fuze.obj");
    let base_texel = m.area().sqrt() / 40.0;
    let (a, _) = bake::bake(&m, grass(), &BakeOptions { texel_size: Some(base_texel), ..Default::default() }).unwrap();
    for scale in [1e-4, 1e4] {
        let mut s = m.clone();
        s.positions.iter_mut().for_each(|p| *p *= scale);
        let (b, rb) = bake::bake(&s, grass(), &BakeOptions { texel_size: Some(base_texel * scale), ..Default::default() }).unwrap();
        assert_eq!(a.len(), b.len(), "scale {scale}");
        b.check().unwrap();
        let worst = a.positions.iter().zip(&b.positions).map(|(x, y)| (y.as_dvec3() / scale - x.as_dvec3()).length()).fold(0.0, f64::max);
        assert!(worst < 1e-4 * m.area().sqrt(), "scale {scale}: {worst}");
        assert!(rb.max_height > 0.0 && rb.max_height.is_finite());
    }
}

#[test]
fn seams_keep_density_colour_and_a_consistent_texture_frame() {
    // The procedural grass (a stochastic texture without thickness to speak of) on the three
    // meshes of the issue: the band within 2 texels of a UV seam holds as many Gaussians per texel
    // as the rest, of the same colour; and the texture frame (R^t, with the reflection of mirrored
    // UV triangles) is continuous across every ordinary edge, so a direction held by the texture
    // turns only where the chart does.
    let tex = formats::read_texture(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/grass_texture.gtex.exr")).unwrap();
    let torus = gtex::samples::torus(0.35, 96, 48);
    for (name, mesh) in [("spot", prepared("spot.obj")), ("bunny_2k", prepared("bunny_2k.ply")), ("torus", torus)] {
        let opt = BakeOptions::default();
        let (out, rep) = bake::bake(&mesh, &tex, &opt).unwrap();
        let (syn, _) = bake::synthesis_mesh(&mesh, &opt);
        let mut s = bake::seams::measure_aligned(&mesh, &syn, &out, 2.0 * rep.effective_texel_size, rep.max_height);
        bake::seams::at_base_points(&mut s, &mesh, &syn, &tex, &opt).unwrap();
        eprintln!("{name}: {s:?}");
        assert!((0.9..=1.1).contains(&s.base_density_ratio.unwrap()), "{name}: at base points {s:?}");
        assert!(s.base_colour_deviation.unwrap() <= 0.02, "{name}: at base points {s:?}");
        assert!(s.seam_edges > 0 && s.band_gaussians > 1000, "{name}: {s:?}");
        assert!((0.9..=1.1).contains(&s.density_ratio), "{name}: density {}", s.density_ratio);
        assert!(s.colour_deviation <= 0.02, "{name}: colour {:?}", s.colour_ratio);
        assert!(s.interior_frame_jump_deg < 10.0, "{name}: the texture frame turns {}° across ordinary edges", s.interior_frame_jump_deg);
    }
}

/// A flat unit square of 32×32 quads cut down the middle into two UV charts, the right one turned
/// by `turn` radians and moved in the atlas (and mirrored when `mirror`).
fn two_chart_square(turn: f64, mirror: bool) -> Mesh {
    use glam::DVec2;
    let n = 32;
    let mut m = Mesh::default();
    for j in 0..=n {
        for i in 0..=n {
            m.positions.push(DVec3::new(i as f64 / n as f64, j as f64 / n as f64, 0.0));
        }
    }
    let mut index = std::collections::HashMap::new();
    let mut uv = |m: &mut Mesh, i: usize, j: usize, chart: usize| {
        *index.entry((i, j, chart)).or_insert_with(|| {
            let mut p = DVec2::new(i as f64, j as f64) * (0.45 / n as f64);
            if chart == 1 {
                p.x -= 0.225;
                if mirror {
                    p.x = -p.x;
                }
                p = DVec2::from_angle(turn).rotate(p) + DVec2::new(0.52, 0.3);
            }
            m.uvs.push(p + 0.02);
            (m.uvs.len() - 1) as u32
        })
    };
    let mut uvt = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let c = usize::from(i >= n / 2);
            let v = |a: usize, b: usize| (b * (n + 1) + a) as u32;
            m.triangles.push([v(i, j), v(i + 1, j), v(i + 1, j + 1)]);
            m.triangles.push([v(i, j), v(i + 1, j + 1), v(i, j + 1)]);
            let t = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)].map(|(a, b)| uv(&mut m, a, b, c));
            uvt.push([t[0], t[1], t[2]]);
            uvt.push([t[0], t[2], t[3]]);
        }
    }
    m.uv_triangles = Some(uvt);
    m
}

#[test]
fn chart_alignment_turns_and_joins_charts_across_their_seams() {
    use bake::charts;
    use bake::seams::frame_jumps;
    // Two charts of a flat square, the second turned by 1 rad (and mirrored): aligned, they meet
    // exactly along their seam, so the texture runs on across it unturned.
    for mirror in [false, true] {
        let m = two_chart_square(1.0, mirror);
        let a = charts::align(&m).unwrap();
        let r = &a.report;
        assert_eq!((r.charts, r.islands, r.mirrored), (2, 1, mirror as usize), "{r:?}");
        assert!((r.seam_length - 1.0).abs() < 1e-9 && (r.continued_length - 1.0).abs() < 1e-9, "{r:?}");
        let aligned = Mesh { uvs: a.uvs.clone(), ..m.clone() };
        for es in charts::edge_sides(&m).iter().filter(|e| e.seam) {
            for end in 0..2 {
                let at = |side: usize| a.uvs[es.uv[side][end] as usize];
                assert!((at(0) - at(1)).length() < 1e-9);
            }
        }
        let (before, after) = (frame_jumps(&m).0, frame_jumps(&aligned).0);
        // Turned by 1 rad = 57.3°; mirrored, the frame's x axis comes out 180° − 57.3° off.
        let want = if mirror { 180.0 - 57.2958 } else { 57.2958 };
        assert!((before - want).abs() < 0.01 && after < 1e-6, "mirror {mirror}: {before}° → {after}°");
        assert_eq!(charts::align(&m).unwrap().uvs, a.uvs, "deterministic");
    }
    // Real atlases: spot's own and xatlas's on bunny_2k. The frame turns far less across seams,
    // and still not across ordinary edges; every chart reads the texture the same way round and
    // at one texel size (a rigid motion and a scale per chart keep each chart's shape).
    for (name, before_min, after_max) in [("spot.obj", 65.0, 50.0), ("bunny_2k.ply", 85.0, 42.0)] {
        let m = prepared(name);
        let a = charts::align(&m).unwrap();
        let aligned = Mesh { uvs: a.uvs.clone(), ..m.clone() };
        let ((before, _), (after, inner)) = (frame_jumps(&m), frame_jumps(&aligned));
        eprintln!("{name}: {:?}; frame turn across seams {before:.1}° → {after:.1}°, other edges {inner:.1}°", a.report);
        assert!(before > before_min && after < after_max && inner < 10.0, "{name}: {before}° → {after}°, inner {inner}°");
        assert!(a.report.continued_length > 0.0 && a.report.islands < a.report.charts, "{name}: {:?}", a.report);
        let uvt = m.uv_triangles.as_ref().unwrap();
        let (mut neg, mut tot) = (0.0, 0.0);
        for t in uvt {
            let [p, q, r] = t.map(|i| a.uvs[i as usize]);
            let c = (q - p).perp_dot(r - p);
            tot += c.abs();
            if c < 0.0 {
                neg += c.abs();
            }
        }
        assert!(neg < 0.01 * tot, "{name}: {:.2} % of the UV area still mirrored", 100.0 * neg / tot);
    }
}

#[test]
fn a_thick_capture_keeps_density_and_colour_at_the_seams_base_points() {
    // The 5 cm lawn stands ~16 texels tall, on a 2-texel band: on spot its footpoints thin out by
    // 20 % along the seams, as they would along any line over that curvature. At the base points
    // (where the bake put each Gaussian on the surface) the band holds as many Gaussians per texel
    // as the rest on every seed, and the same colour on average over seeds (one seed's band on the
    // torus holds ~3,700 Gaussians of a patchy lawn: ±4 % a channel).
    let torus = gtex::samples::torus(0.35, 96, 48);
    for (name, mesh) in [("spot", prepared("spot.obj")), ("bunny_2k", prepared("bunny_2k.ply")), ("torus", torus)] {
        let mut colour = [0.0; 3];
        for seed in 1..=3 {
            let opt = BakeOptions { synth: gtex::synth::SynthParams { seed, ..Default::default() }, ..Default::default() };
            let (syn, _) = bake::synthesis_mesh(&mesh, &opt);
            let lay = bake::layout(&syn, grass(), None).unwrap();
            let mut s = bake::seams::SeamReport { band: 2.0 * lay.uv_scale / lay.resolution as f64, ..Default::default() };
            bake::seams::at_base_points(&mut s, &mesh, &syn, grass(), &opt).unwrap();
            let d = s.base_density_ratio.unwrap();
            assert!((0.9..=1.1).contains(&d), "{name} seed {seed}: density {d} at base points");
            (0..3).for_each(|k| colour[k] += s.base_colour_ratio.unwrap()[k] / 3.0);
        }
        eprintln!("{name}: mean colour ratio at base points {colour:?}");
        assert!(colour.iter().all(|c| (c - 1.0).abs() <= 0.03), "{name}: {colour:?}");
    }
}

#[test]
fn a_mirrored_uv_triangle_maps_every_gaussian_through_the_reflection() {
    // The same flat triangle with its UVs wound both ways: a Gaussian's world covariance must be
    // M Σ Mᵀ with M the triangle's linear map (a reflection of the texture plane for the
    // mirrored one), and for the mirrored one R^t alone would give a different, wrong one.
    use glam::{DMat3, DVec2, Quat, Vec3};
    let mut m = Mesh { positions: vec![DVec3::ZERO, DVec3::X, DVec3::Y], triangles: vec![[0, 1, 2]], ..Default::default() };
    for flip in [1.0, -1.0] {
        m.uvs = vec![DVec2::ZERO, DVec2::new(1.0, 0.0), DVec2::new(0.0, flip)];
        m.uv_triangles = Some(vec![[0, 1, 2]]);
        let lay = bake::layout(&m, grass(), Some(0.01)).unwrap();
        let map = bake::TriangleMap::new(&m, &lay, 0).unwrap();
        assert_eq!(map.mirror.is_some(), flip < 0.0);
        // UV (u, v) lands at world (u, flip·v): the linear map is diag(1, flip, 1).
        let lin = DMat3::from_diagonal(DVec3::new(1.0, flip, 1.0));
        let rot = Quat::from_euler(glam::EulerRot::XYZ, 0.3, -0.7, 1.1);
        let sc = Vec3::new(0.004, 0.001, 0.002);
        let (_, scale, q) = map.place(DVec3::new(0.3, 0.2, 0.0), Vec3::ZERO, sc, rot).unwrap();
        let cov = |r: DMat3, s: DVec3| r * DMat3::from_diagonal(s * s) * r.transpose();
        let want = lin * cov(DMat3::from_quat(rot.as_dquat()), sc.as_dvec3() * map.st) * lin.transpose();
        let got = cov(DMat3::from_quat(q), scale);
        let err = (0..3).map(|c| (got.col(c) - want.col(c)).abs().max_element()).fold(0.0, f64::max);
        assert!(err < 1e-12, "flip {flip}: covariance off by {err:e}");
        // What SH coefficients are transformed by: a rotation, or a reflection for the mirrored one.
        assert!((map.rt.determinant() - flip).abs() < 1e-9, "flip {flip}: det {}", map.rt.determinant());
        assert!((map.rq.length() - 1.0).abs() < 1e-12);
    }
}

#[test]
fn cli_bake_estimate_predicts_the_count_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("spot.ply");
    let spot = data().join("meshes/spot.obj");
    let run = |extra: &[&str]| {
        let r = gtex()
            .args(["bake", "--texture"])
            .arg(sample_texture())
            .arg("--mesh")
            .arg(&spot)
            .arg("-o")
            .arg(&out)
            .args(extra)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        serde_json::from_slice::<serde_json::Value>(&r.stdout).unwrap()
    };
    let e = run(&["--estimate", "--json", "--texel-size", "0.01"]);
    assert!(!out.exists(), "--estimate wrote {}", out.display());
    let b = run(&["--json", "--texel-size", "0.01"]);
    let (est, n) = (e["gaussians"].as_f64().unwrap(), b["gaussians"].as_f64().unwrap());
    assert_eq!(e["resolution"], b["resolution"]);
    assert!((est / n - 1.0).abs() < 0.05 && e["bytes"].as_f64().unwrap() > 0.0, "estimate {est}, bake {n}");
}
