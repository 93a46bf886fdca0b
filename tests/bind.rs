//! A bake's binding (`bake --bind`, `gtex::bake::remap`): the bake follows its mesh when the
//! mesh moves (exactly, for a rigid motion) or deforms (every mean stays within the bake's
//! largest height of the surface).

mod common;
use common::*;
use glam::{DMat3, DQuat, DVec2, DVec3};
use gtex::bake::{self, BakeOptions, Binding};
use gtex::core::mesh::Mesh;
use gtex::core::sh::ShRotation;
use gtex::{formats, mesh};

fn grass() -> gtex::GaussianTexture {
    formats::read_texture(&sample_texture()).unwrap()
}

fn bound_bake(m: &Mesh, texel: f64) -> (gtex::Splats, bake::BakeReport) {
    bake::bake(m, &grass(), &BakeOptions { texel_size: Some(texel), bind: true, ..Default::default() }).unwrap()
}

/// Lawn A texturized with the defaults: SH degree 2, so the binding's SH rotation is exercised.
fn lawn() -> gtex::GaussianTexture {
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    gtex::texturize::texturize(&s, &Default::default()).unwrap().texture
}

fn posed(m: &Mesh, f: impl Fn(DVec3) -> DVec3) -> Mesh {
    Mesh { positions: m.positions.iter().map(|&p| f(p)).collect(), ..m.clone() }
}

/// Largest difference between two sets of SH coefficients.
fn sh_diff(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    a.iter().zip(b).flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs())).fold(0.0, f32::max)
}

#[test]
fn a_rigidly_moved_mesh_moves_the_bake_exactly() {
    let (m, _) = mesh::load(&data().join("meshes/spot.obj")).unwrap();
    let (s, rep) = bake::bake(&m, &lawn(), &BakeOptions { texel_size: Some(0.012), bind: true, ..Default::default() }).unwrap();
    assert!(s.len() > 50_000 && s.sh.degree >= 1, "{} Gaussians, degree {}", s.len(), s.sh.degree);
    let names: Vec<&str> = s.extra.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names[..8], bake::bind::COLUMNS);
    assert_eq!(names[8..], [bake::bind::PERIMETER_COLUMN]);
    // Through a PLY file, as a pipeline or the Blender add-on reads it.
    let dir = tempfile::tempdir().unwrap();
    let ply = dir.path().join("bound.ply");
    formats::write_splats(&ply, &s, &Default::default()).unwrap();
    let (back, _) = formats::read_splats(&ply).unwrap();
    let b = Binding::from_splats(&back).unwrap();
    assert_eq!(b.len(), s.len());
    // The rest pose gives the bake back.
    let (rest, r) = bake::remap(&b, &m).unwrap();
    assert_eq!(r.degenerate_triangles, 0);
    let dp = rest.positions.iter().zip(&s.positions).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max);
    assert!(dp < 1e-5, "rest pose: positions {dp:.2e}");
    assert!(sh_diff(&rest.sh.coeffs, &s.sh.coeffs) < 1e-4);
    // A rotation about a skew axis and a translation.
    let rot = DQuat::from_axis_angle(DVec3::new(1.0, 2.0, 3.0).normalize(), 0.7);
    let shift = DVec3::new(0.3, -1.0, 2.0);
    let moved = posed(&m, |p| rot * p + shift);
    let (out, _) = bake::remap(&b, &moved).unwrap();
    let dp =
        out.positions.iter().zip(&s.positions).map(|(a, p)| (a.as_dvec3() - (rot * p.as_dvec3() + shift)).length()).fold(0.0, f64::max);
    let dq = out.rotations.iter().zip(&s.rotations).map(|(a, q)| 1.0 - a.as_dquat().dot(rot * q.as_dquat()).abs()).fold(0.0, f64::max);
    let ds = out.scales.iter().zip(&back.scales).map(|(a, b)| ((*a - *b) / b.max_element()).abs().max_element()).fold(0.0, f64::max);
    let mut sh = s.sh.coeffs.clone();
    let per = s.sh.per_splat();
    let shr = ShRotation::new(DMat3::from_quat(rot));
    sh.chunks_mut(per).for_each(|c| shr.apply(c));
    let dsh = sh_diff(&out.sh.coeffs, &sh);
    eprintln!("rigid motion: {} Gaussians, max |Δ position| {dp:.2e}, rotation {dq:.2e}, SH {dsh:.2e}", out.len());
    assert!(dp < 1e-5 && dq < 1e-6 && ds < 1e-6 && dsh < 1e-4, "position {dp:.2e}, rotation {dq:.2e}, scale {ds:.2e}, SH {dsh:.2e}");
    assert!(out.opacities == back.opacities, "opacities differ");
    assert!(rep.max_height > 0.0);
}

/// A cylinder of radius `r` and length `len` along x, with a rectangular UV grid (a seam along
/// its length, open ends).
fn cylinder(r: f64, len: f64, rings: u32, sides: u32) -> Mesh {
    let mut m = Mesh::default();
    for a in 0..=rings {
        for b in 0..sides {
            let th = b as f64 / sides as f64 * std::f64::consts::TAU;
            m.positions.push(DVec3::new(a as f64 / rings as f64 * len - len / 2.0, r * th.cos(), r * th.sin()));
        }
    }
    let circ = std::f64::consts::TAU * r;
    for a in 0..=rings {
        for b in 0..=sides {
            m.uvs.push(DVec2::new(a as f64 / rings as f64 * len, b as f64 / sides as f64 * circ));
        }
    }
    let (mut tris, mut uvt) = (Vec::new(), Vec::new());
    let p = |a: u32, b: u32| a * sides + b % sides;
    let t = |a: u32, b: u32| a * (sides + 1) + b;
    for a in 0..rings {
        for b in 0..sides {
            for c in [[(a, b), (a + 1, b), (a, b + 1)], [(a + 1, b), (a + 1, b + 1), (a, b + 1)]] {
                tris.push(c.map(|(x, y)| p(x, y)));
                uvt.push(c.map(|(x, y)| t(x, y)));
            }
        }
    }
    m.triangles = tris;
    m.uv_triangles = Some(uvt);
    m
}

/// Distance from `p` to triangle `v` (closest point by the usual region tests).
fn point_triangle(p: DVec3, v: [DVec3; 3]) -> f64 {
    let (a, b, c) = (v[0], v[1], v[2]);
    let n = (b - a).cross(c - a).normalize();
    let q = p - n * (p - a).dot(n);
    let inside = [(a, b), (b, c), (c, a)].iter().all(|&(x, y)| (y - x).cross(q - x).dot(n) >= 0.0);
    if inside {
        return (p - q).length();
    }
    let seg = |x: DVec3, y: DVec3| {
        let t = ((p - x).dot(y - x) / (y - x).length_squared()).clamp(0.0, 1.0);
        (p - (x + (y - x) * t)).length()
    };
    seg(a, b).min(seg(b, c)).min(seg(c, a))
}

#[test]
fn a_bent_cylinder_is_its_own_fresh_bake_and_keeps_every_mean_within_the_bakes_height() {
    let m = cylinder(0.2, 2.0, 40, 24);
    let (s, rep) = bound_bake(&m, 0.01);
    let b = Binding::from_splats(&s).unwrap();
    // Bend the axis into an arc of radius 1.5 about z (76° over the cylinder's length): the outer
    // side stretches by up to 13 %, the inner one shrinks as much.
    let rb = 1.5;
    let bent = posed(&m, |p| {
        let th = p.x / rb;
        DVec3::new((rb - p.y) * th.sin(), rb - (rb - p.y) * th.cos(), p.z)
    });
    // The distance of each mean to its own triangle bounds its distance to the surface.
    let worst = |out: &gtex::Splats| {
        (0..out.len())
            .map(|i| {
                let t = b.triangles[i] as usize;
                point_triangle(out.positions[i].as_dvec3(), bent.triangles[t].map(|k| bent.positions[k as usize]))
            })
            .fold(0.0, f64::max)
    };
    // Eq. 3 on the bent triangles: what a fresh bake of the bent mesh makes of the same texels.
    let (out, r) = bake::remap(&b, &bent).unwrap();
    assert_eq!((r.gaussians, r.degenerate_triangles), (s.len(), 0));
    // At the texel size that lays the bent mesh out on the rest bake's texels: the bend moves the
    // mesh's UV scale (an area-weighted median) by 2 %, which a texel size of 0.01 rounds to 102
    // texels per UV unit instead of 100.
    let k_bent = bake::layout(&bent, &grass(), Some(0.01)).unwrap().uv_scale;
    let (fresh, frep) = bound_bake(&bent, k_bent / rep.resolution as f64);
    assert_eq!((fresh.len(), frep.resolution), (out.len(), rep.resolution));
    let dp = out.positions.iter().zip(&fresh.positions).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max);
    let ds = out.scales.iter().zip(&fresh.scales).map(|(a, b)| ((*a - *b) / b.max_element()).abs().max_element()).fold(0.0, f64::max);
    let dq = out.rotations.iter().zip(&fresh.rotations).map(|(a, q)| 1.0 - a.dot(*q).abs()).fold(0.0, f32::max);
    let moved = out.positions.iter().zip(&s.positions).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max);
    let w = worst(&out);
    eprintln!(
        "bent cylinder: {} Gaussians moved up to {moved:.2}; against a fresh bake of the bent mesh: position {dp:.2e}, \
         scale {ds:.2e}, rotation {dq:.2e}; largest distance to the surface {w:.4} (the fresh bake's max_height {:.4}, \
         the rest bake's {:.4})",
        out.len(),
        frep.max_height,
        rep.max_height
    );
    assert!(dp < 1e-5 && ds < 1e-5 && dq < 1e-5, "position {dp:.2e}, scale {ds:.2e}, rotation {dq:.2e}");
    assert!(w <= frep.max_height * (1.0 + 1e-4), "{w} > {}", frep.max_height);
    assert!(moved > 0.3, "the bend moved the far end by {moved}");
    // Keeping the rest sizes keeps every mean within the rest bake's largest height.
    let (kept, _) = bake::remap_with(&b, &bent, bake::Scaling::World).unwrap();
    let w = worst(&kept);
    eprintln!("bent cylinder, sizes kept: largest distance to the surface {w:.4} (max_height {:.4})", rep.max_height);
    assert!(w <= rep.max_height * (1.0 + 1e-4), "{w} > {}", rep.max_height);
    assert!(kept.scales == b.scales);
}

#[test]
fn a_mesh_of_another_topology_or_unbound_splats_are_refused() {
    let m = cylinder(0.2, 2.0, 8, 8);
    let (s, _) = bound_bake(&m, 0.02);
    let b = Binding::from_splats(&s).unwrap();
    let fewer = Mesh { triangles: m.triangles[..10].to_vec(), uv_triangles: None, ..m.clone() };
    let e = bake::remap(&b, &fewer).unwrap_err().to_string();
    assert!(e.contains("topology") && e.contains("triangle"), "{e}");
    let plain = gtex::Splats { extra: Vec::new(), ..s.clone() };
    let e = Binding::from_splats(&plain).unwrap_err().to_string();
    assert!(e.contains("gtex_triangle") && e.contains("--bind"), "{e}");
}

#[test]
fn cli_bake_bind_writes_the_columns_to_ply_and_glb_not_spz() {
    let dir = tempfile::tempdir().unwrap();
    let spot = data().join("meshes/spot.obj");
    let bake_to = |out: &std::path::Path, args: &[&str]| {
        gtex().args(["bake", "--texture"]).arg(sample_texture()).arg("--mesh").arg(&spot).arg("-o").arg(out).args(args).output().unwrap()
    };
    let out = dir.path().join("b.spz");
    let r = bake_to(&out, &["--bind", "-q"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.lines().count() == 1 && err.contains("--bind") && err.contains("b.spz"), "{err}");
    assert!(!out.exists());
    // A GLB keeps the binding in GTEX_gaussian_texture ("binding"): read back as the same columns.
    let glb = dir.path().join("b.glb");
    let r = bake_to(&glb, &["--bind", "-q", "--texel-size", "0.02"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let ply = dir.path().join("b.ply");
    let r = bake_to(&ply, &["--bind", "-q", "--texel-size", "0.02"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let (s, _) = formats::read_splats(&ply).unwrap();
    let b = Binding::from_splats(&s).unwrap();
    assert_eq!(b.len(), s.len());
    let (g, _) = formats::read_splats(&glb).unwrap();
    let names: Vec<&str> = g.extra.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, gtex::core::splats::BINDING_COLUMNS);
    assert!(g.extra == s.extra, "the GLB's binding differs from the PLY's");
    // The triangles are the cleaned mesh's, as `mesh::load` gives it.
    let (m, _) = mesh::load(&spot).unwrap();
    let (again, _) = bake::remap(&b, &m).unwrap();
    let dp = again.positions.iter().zip(&s.positions).map(|(a, b)| (*a - *b).length()).fold(0.0, f32::max);
    assert!(dp < 1e-5, "{dp:.2e}");
    // `gtex remap` onto the OBJ with every vertex moved (a turn and a shift): through the corners as
    // the file's own vertex indices.
    assert!(b.corners.is_some());
    let rot = DQuat::from_axis_angle(DVec3::Y, 1.1);
    let shift = DVec3::new(0.5, 0.25, -2.0);
    let obj: String = std::fs::read_to_string(&spot)
        .unwrap()
        .lines()
        .map(|l| match l.strip_prefix("v ") {
            Some(rest) => {
                let v: Vec<f64> = rest.split_whitespace().map(|x| x.parse().unwrap()).collect();
                let p = rot * DVec3::new(v[0], v[1], v[2]) + shift;
                format!("v {:.17e} {:.17e} {:.17e}\n", p.x, p.y, p.z)
            }
            None => format!("{l}\n"),
        })
        .collect();
    let posed = dir.path().join("posed.obj");
    std::fs::write(&posed, obj).unwrap();
    let moved = dir.path().join("moved.ply");
    let r = gtex().arg("remap").arg(&glb).arg("--mesh").arg(&posed).arg("-o").arg(dir.path().join("moved_glb.ply")).output().unwrap();
    assert!(r.status.success(), "remap of the GLB: {}", String::from_utf8_lossy(&r.stderr));
    let r = gtex().arg("remap").arg(&ply).arg("--mesh").arg(&posed).arg("-o").arg(&moved).arg("--json").output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(v["gaussians"].as_u64().unwrap() as usize, s.len());
    let (out, _) = formats::read_splats(&moved).unwrap();
    let dp =
        out.positions.iter().zip(&s.positions).map(|(a, p)| (a.as_dvec3() - (rot * p.as_dvec3() + shift)).length()).fold(0.0, f64::max);
    assert!(dp < 1e-5, "gtex remap: {dp:.2e}");
    // A bake without --bind is refused with one line naming it.
    let plain = dir.path().join("plain.ply");
    formats::write_splats(&plain, &gtex::Splats { extra: Vec::new(), ..s.clone() }, &Default::default()).unwrap();
    let r = gtex().arg("remap").arg(&plain).arg("--mesh").arg(&posed).arg("-o").arg(dir.path().join("x.ply")).output().unwrap();
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success() && err.lines().count() == 1 && err.contains("plain.ply") && err.contains("--bind"), "{err}");
    assert!(!dir.path().join("x.ply").exists());
}
