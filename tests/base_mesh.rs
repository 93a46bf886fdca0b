//! Renders draw a glTF's base mesh as splat clients do (opaque, unlit, its base colour; each splat
//! depth-tested at its centre): a splat behind the surface is hidden, one in front composites
//! over the surface's colour, and `--no-mesh` / `--mesh-color` do what they say.

mod common;
use common::*;
use glam::{DMat4, DVec3, Quat, Vec3};
use gtex::core::mesh::Mesh;
use gtex::core::splats::Splats;
use gtex::render::mesh::{rasterize, BaseMesh};
use gtex::render::{cpu, Camera, RenderOptions};

/// A unit square facing the camera at z = 2 (half of a 64-pixel image), one splat in front of it
/// at z = 1.5 and one behind at z = 3, both on the axis, red and blue.
fn scene() -> (Splats, Mesh, Camera) {
    let mut s = Splats::with_capacity(2, 0);
    for (z, dc) in [(1.5f32, [3.0f32, -1.7, -1.7]), (3.0, [-1.7, -1.7, 3.0])] {
        s.positions.push(Vec3::new(0.0, 0.0, z));
        s.scales.push(DVec3::splat(0.05 * z as f64));
        s.rotations.push(Quat::IDENTITY);
        s.opacities.push(0.8);
        s.sh.coeffs.push(dc);
    }
    let mesh = Mesh {
        positions: vec![DVec3::new(-0.5, -0.5, 2.0), DVec3::new(0.5, -0.5, 2.0), DVec3::new(0.5, 0.5, 2.0), DVec3::new(-0.5, 0.5, 2.0)],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        ..Default::default()
    };
    let cam = Camera { width: 64, height: 64, fx: 64.0, fy: 64.0, cx: 32.0, cy: 32.0, world_to_camera: DMat4::IDENTITY };
    (s, mesh, cam)
}

#[test]
fn splats_behind_the_surface_are_hidden_and_the_surface_shows_through() {
    let (s, mesh, cam) = scene();
    let opt = RenderOptions { dilation: 0.0, ..Default::default() };
    let grey = [0.5f32; 3];
    let layer = rasterize(&BaseMesh::uniform(mesh, grey), &cam, opt.near);
    let with = cpu::render_over(&s, &cam, &opt, Some(&layer));
    // The front splat alone, composited over the surface: c·α + (1 − α)·grey at every pixel the
    // surface covers; outside it, over the background, as without a mesh.
    let mut front = s.clone();
    front.positions.truncate(1);
    front.scales.truncate(1);
    front.rotations.truncate(1);
    front.opacities.truncate(1);
    front.sh.coeffs.truncate(1);
    let alone = cpu::render(&front, &cam, &opt);
    let both = cpu::render(&s, &cam, &opt);
    let centre = 32 * 64 + 32;
    for i in 0..64 * 64 {
        let covered = layer.depth[i].is_finite();
        let a = alone.alpha[i];
        for k in 0..3 {
            let want = if covered { alone.rgb[i][k] + (1.0 - a) * grey[k] } else { both.rgb[i][k] };
            assert!((with.rgb[i][k] - want).abs() < 1e-6, "pixel {i}: {:?} against {want}", with.rgb[i]);
        }
        assert_eq!(with.alpha[i], if covered { 1.0 } else { both.alpha[i] });
    }
    // The blue splat behind shows without the mesh and not with it.
    assert!(both.rgb[centre][2] > alone.rgb[centre][2] + 0.05);
    assert!(with.rgb[centre][2] < alone.rgb[centre][2] + (1.0 - alone.alpha[centre]) * 0.5 + 1e-6);
}

#[test]
fn render_draws_a_bake_glbs_base_mesh_unless_told_not_to() {
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("spot.glb");
    assert!(bake_on_spot(&sample_texture(), &glb).args(["-q", "--texel-size", "0.03"]).status().unwrap().success());
    let render = |name: &str, extra: &[&str]| -> (std::path::PathBuf, bool) {
        let out = dir.path().join(name);
        let o = gtex()
            .arg("render")
            .arg(&glb)
            .arg("-o")
            .arg(&out)
            .args(["--camera", "orbit:30,20", "--up", "y", "--width", "128", "--alpha", "-q"])
            .args(extra)
            .output()
            .unwrap();
        (out, o.status.success())
    };
    let (mesh, ok1) = render("mesh.png", &[]);
    let (plain, ok2) = render("plain.png", &["--no-mesh"]);
    let (red, ok3) = render("red.png", &["--mesh-color", "1,0,0"]);
    assert!(ok1 && ok2 && ok3);
    let load = |p: &std::path::Path| image::open(p).unwrap().to_rgba8();
    let (m, p, r) = (load(&mesh), load(&plain), load(&red));
    // Where the splats leave the surface visible, the mesh render is opaque and the plain one is
    // not; the red surface is redder than the grey one there, and nowhere else differs.
    let mut shows = 0;
    for ((a, b), c) in m.pixels().zip(p.pixels()).zip(r.pixels()) {
        if a[3] == 255 && b[3] < 250 {
            shows += 1;
            assert!(c[0] as i32 - c[1] as i32 > a[0] as i32 - a[1] as i32, "{a:?} {c:?}");
        }
        if a[3] != 255 {
            assert_eq!(a, b, "off the surface the two renders agree");
        }
    }
    assert!(shows > 50, "{shows} pixels show the surface");
    // Mesh options are refused where they cannot apply.
    let o = gtex()
        .arg("render")
        .arg(splat_file("lawn_patch_tiny_5cm.ply"))
        .arg("-o")
        .arg(dir.path().join("x.png"))
        .args(["--mesh-color", "1,0,0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.lines().count() == 1 && err.contains("no base mesh"), "{err}");
    assert!(!dir.path().join("x.png").exists());
    // The GPU renderer draws the base mesh as well (`--gpu auto`: wgpu where there is an adapter, as
    // `scripts/test` provides with lavapipe; tests/gpu.rs compares the two in float).
    let (gpu, ok) = render("gpu.png", &["--gpu", "auto"]);
    assert!(ok);
    let g = load(&gpu);
    let worst = g.pixels().zip(m.pixels()).flat_map(|(a, b)| (0..4).map(move |c| (a[c] as i32 - b[c] as i32).abs())).max();
    assert!(worst <= Some(1), "the GPU render differs from the CPU's by {worst:?} levels");
}
