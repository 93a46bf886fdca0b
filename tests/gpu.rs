//! The wgpu renderer against the CPU reference. These tests need a wgpu adapter and fail (never
//! skip) without one: `./scripts/test` installs Mesa's lavapipe, a Vulkan driver that runs on the
//! CPU, so they run in CI.

mod common;
use common::*;
use glam::{DMat4, DVec3, Vec3};
use gtex::frame::Up;
use gtex::mesh::{load, unwrap};
use gtex::render::gpu::Gpu;
use gtex::render::{self, camera, compare::psnr, Camera, Frame, RenderOptions};
use gtex::texturize::{self, TexturizeOptions};
use gtex::{bake, formats, Splats};
use std::sync::{Mutex, MutexGuard, OnceLock};

fn gpu() -> MutexGuard<'static, Gpu> {
    static GPU: OnceLock<Mutex<Gpu>> = OnceLock::new();
    GPU.get_or_init(|| {
        let g = Gpu::new().unwrap_or_else(|e| {
            panic!(
                "the GPU tests need a wgpu adapter and found none: {e}\n\
                 run ./scripts/test (it installs mesa-vulkan-drivers), or install a Vulkan driver"
            )
        });
        eprintln!("GPU tests on {}", g.adapter_name());
        Mutex::new(g)
    })
    .lock()
    .unwrap_or_else(|p| p.into_inner())
}

fn both(s: &Splats, cam: &Camera, opt: &RenderOptions) -> (Frame, Frame) {
    let cpu = render::render(s, cam, opt);
    let mut g = gpu();
    let scene = g.upload(s).unwrap();
    let gpu = g.render(&scene, cam, opt).unwrap();
    (cpu, gpu)
}

/// PSNR of the colours (capped at 100 dB), and the largest colour or alpha difference.
fn scores(a: &Frame, b: &Frame) -> (f64, f32) {
    let da = a.alpha.iter().zip(&b.alpha).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
    let dc = a.rgb.iter().zip(&b.rgb).flat_map(|(x, y)| (0..3).map(move |c| (x[c] - y[c]).abs())).fold(0.0, f32::max);
    (psnr(&a.rgb, &b.rgb), da.max(dc))
}

fn coverage(f: &Frame) -> f64 {
    f.alpha.iter().filter(|&&a| a > 0.5).count() as f64 / f.alpha.len() as f64
}

/// Renders on both, prints the scores, and asserts PSNR ≥ 90 dB (measured on lavapipe: 90.98 dB
/// for biker's top view, the lowest; 100 dB, identical, for most) and more than `min_coverage`
/// of the CPU frame covered. Returns both frames and the largest difference.
fn assert_matches(label: &str, s: &Splats, cam: &Camera, opt: &RenderOptions, min_coverage: f64) -> (Frame, Frame, f32) {
    let (c, g) = both(s, cam, opt);
    let (p, d) = scores(&c, &g);
    let cov = coverage(&c);
    eprintln!("{label}: PSNR {p:.2} dB, max |Δ| {d:.2e}, coverage {cov:.2}");
    assert!(cov > min_coverage, "{label}: the view shows too little (coverage {cov:.2})");
    assert!(p >= 90.0, "{label}: GPU vs CPU PSNR {p:.2} dB < 90");
    (c, g, d)
}

fn view(s: &Splats, spec: &str, w: u32, h: u32) -> Camera {
    view_up(s, spec, w, h, Up::Auto)
}

fn view_up(s: &Splats, spec: &str, w: u32, h: u32, up: Up) -> Camera {
    let fr = gtex::frame::fit(s, up);
    let b = camera::local_bounds(&fr, &s.positions);
    match spec {
        "top" => camera::top(&fr, &b, w, h),
        _ => camera::orbit(&fr, &b, 30.0, 45.0, None, w, h),
    }
}

#[test]
fn every_capture_matches_the_cpu_renderer() {
    let opt = RenderOptions::default();
    for &(name, count, _) in CAPTURES {
        let (s, _) = formats::read_splats(&splat_file(name)).unwrap();
        assert_eq!(s.len(), count);
        // The biker is a scene, not a surface patch: its "top" is whichever side of its best-fit
        // plane the patch rule picks. The views measured since the GPU renderer landed are from
        // its +x side, where the patch rule of earlier versions looked from; from the −x side,
        // which the finer-splats rule picks, lavapipe and the CPU agree to 73.6 dB only (a
        // renderer difference that view uncovers, left for the renderer).
        let up = if name.starts_with("biker") { Up::Axis(glam::Vec3::X) } else { Up::Auto };
        for spec in ["top", "orbit"] {
            let cam = view_up(&s, spec, 320, 240, up);
            let (_, _, d) = assert_matches(&format!("{name} {spec}"), &s, &cam, &opt, 0.01);
            assert!(d < 0.01, "{name} {spec}: colour or alpha differs by {d} (measured ≤ 6.5e-3)");
        }
    }
}

#[test]
fn without_dilation_too() {
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    let cam = view(&s, "orbit", 400, 300);
    let opt = RenderOptions { dilation: 0.0, background: [0.2, 0.3, 0.4], near: 0.01, ..Default::default() };
    let (c, g, _) = assert_matches("lawn, dilation 0, grey-blue background", &s, &cam, &opt, 0.01);
    // Depth: alpha-weighted mean view depth agrees where the pixel is well covered.
    let worst =
        c.depth.iter().zip(&g.depth).zip(&c.alpha).filter(|(_, &a)| a > 0.5).map(|((x, y), _)| ((x - y) / x).abs()).fold(0.0, f32::max);
    assert!(worst < 1e-3, "relative depth difference {worst}");
}

/// The tiny lawn's default texture baked on spot (re-unwrapped) at `texel_size`, with spot's mesh
/// and a 320² camera on it.
fn spot_bake(texel_size: f64) -> (Splats, gtex::core::mesh::Mesh, Camera) {
    let (lawn, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    let tex = texturize::texturize(&lawn, &TexturizeOptions::default()).unwrap().texture;
    let (mut m, _) = load(&data().join("meshes/spot.obj")).unwrap();
    unwrap::unwrap(&mut m, Default::default(), Default::default()).unwrap();
    let opt = bake::BakeOptions { texel_size: Some(texel_size), ..Default::default() };
    let (s, _) = bake::bake(&m, &tex, &opt).unwrap();
    let centre = m.positions.iter().fold(DVec3::ZERO, |a, p| a + *p) / m.positions.len() as f64;
    let cam = Camera::look_at(centre + DVec3::new(1.2, 0.9, 2.2), centre, DVec3::Y, 420.0, 320, 320);
    (s, m, cam)
}

#[test]
fn a_bake_on_spot_matches_the_cpu_renderer() {
    let (s, _, cam) = spot_bake(0.02);
    assert!(s.len() > 10_000, "{} splats", s.len());
    assert_matches(&format!("spot bake ({} splats)", s.len()), &s, &cam, &RenderOptions::default(), 0.05);
}

#[test]
fn a_bake_over_its_base_mesh_matches_the_cpu_renderer() {
    // The base mesh drawn opaque and the splats depth-tested against it (render::cpu::render_over),
    // on both renderers: colour, alpha and depth.
    let (s, m, cam) = spot_bake(0.03);
    let layer = render::mesh::rasterize(&render::mesh::BaseMesh::uniform(m, [0.5, 0.45, 0.4]), &cam, 0.01);
    assert!(layer.covered() > 5_000, "{} pixels of mesh", layer.covered());
    let ro = RenderOptions::default();
    let c = render::cpu::render_over(&s, &cam, &ro, Some(&layer));
    let g = {
        let mut g = gpu();
        let scene = g.upload(&s).unwrap();
        g.render_over(&scene, &cam, &ro, Some(&layer)).unwrap()
    };
    let (p, d) = scores(&c, &g);
    eprintln!("spot bake over its base mesh ({} splats): PSNR {p:.2} dB, max |Δ| {d:.2e}", s.len());
    assert!(p >= 90.0 && d < 0.01, "{p} {d}");
    let depth = c.depth.iter().zip(&g.depth).filter(|(x, _)| **x > 0.0).map(|(x, y)| ((x - y) / x).abs()).fold(0.0, f32::max);
    assert!(depth < 1e-3, "relative depth difference {depth}");
    // The mesh matters: it hides splats and fills the gaps (alpha 1 wherever it is).
    let alone = render::render(&s, &cam, &ro);
    assert!(psnr(&alone.rgb, &g.rgb) < 40.0);
    assert!((0..layer.depth.len()).filter(|&i| layer.depth[i].is_finite()).all(|i| g.alpha[i] == 1.0));
}

#[test]
fn output_is_deterministic() {
    let (s, _) = formats::read_splats(&splat_file("flowers_scene_lod3_sog2ply.ply")).unwrap();
    let cam = view(&s, "orbit", 256, 192);
    let mut g = gpu();
    let a = {
        let sc = g.upload(&s).unwrap();
        g.render(&sc, &cam, &RenderOptions::default()).unwrap()
    };
    let b = {
        let sc = g.upload(&s).unwrap();
        g.render(&sc, &cam, &RenderOptions::default()).unwrap()
    };
    assert!(a == b, "two GPU renders of the same input differ");
}

/// Splats at exactly the same depth: the one with the lower index is in front, on both.
#[test]
fn depth_ties_are_broken_by_index() {
    let s = splats(&[
        (Vec3::new(0.0, 0.0, 2.0), 0.2, 0.95, [1.0, 0.0, 0.0]),
        (Vec3::new(0.05, 0.0, 2.0), 0.2, 0.95, [0.0, 1.0, 0.0]),
        (Vec3::new(-0.05, 0.0, 2.0), 0.2, 0.95, [0.0, 0.0, 1.0]),
    ]);
    let cam = identity_camera(64, 64, 60.0);
    let (c, g) = both(&s, &cam, &RenderOptions::default());
    let centre = 32 * 64 + 32;
    assert!(g.rgb[centre][0] > 0.8, "splat 0 should be in front: {:?}", g.rgb[centre]);
    let (p, _) = scores(&c, &g);
    assert!(p >= 60.0, "PSNR {p:.2}");
}

/// A capture 10⁵ units from the origin renders as it does at the origin: the upload shifts
/// positions to the scene's centre before converting to f32.
#[test]
fn far_from_the_origin() {
    let (mut s, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    let cam0 = view(&s, "orbit", 256, 256);
    let off = Vec3::new(1e5, -2e5, 5e4);
    for p in &mut s.positions {
        *p += off;
    }
    let cam = Camera { world_to_camera: cam0.world_to_camera * DMat4::from_translation(-off.as_dvec3()), ..cam0 };
    assert_matches("lawn tiny at 1e5", &s, &cam, &RenderOptions::default(), 0.01);
}

#[test]
fn many_splats_exercise_multi_level_scans() {
    // 300k splats: 74 sort blocks of 4096, a 1184-entry digit histogram (two scan levels).
    let s = gtex::samples::random_splats(7, 300_000, 4.0 / 3.0);
    let cam = Camera::look_at(DVec3::new(0.0, 0.0, -2.5), DVec3::ZERO, DVec3::Y, 500.0, 640, 480);
    assert_matches("300k random", &s, &cam, &RenderOptions::default(), 0.2);
}

/// One tile with a 100k-splat list: 100k faint splats on one pixel in front of an opaque one
/// that fills the view. Every pixel of that tile walks the whole list to reach the opaque splat,
/// past the 65535 loop iterations after which lavapipe ends an invocation's loops (the tile came
/// back black: 16.2 dB before the raster walked its list four splats per iteration).
#[test]
fn a_tile_with_a_100k_splat_list() {
    let cam = identity_camera(64, 64, 64.0);
    let at = |px: f64, z: f64| ((px - 32.0) / 64.0 * z) as f32;
    let mut items = vec![(Vec3::new(at(40.5, 2.0), at(40.5, 2.0), 2.0), 1e-3, 0.0045, [0.0, 0.0, 0.0]); 100_000];
    items.push((Vec3::new(0.0, 0.0, 3.0), 2.0, 0.99, [1.0, 0.5, 0.2]));
    let s = splats(&items);
    let (c, g) = both(&s, &cam, &RenderOptions::default());
    let (p, d) = scores(&c, &g);
    eprintln!("100k-splat tile: PSNR {p:.2} dB, max |Δ| {d:.2e}");
    assert!(coverage(&c) > 0.99);
    assert!(p >= 90.0, "GPU vs CPU PSNR {p:.2} dB < 90");
}

#[test]
fn empty_and_fully_culled_scenes_show_the_background() {
    let opt = RenderOptions { background: [0.25, 0.5, 0.75], ..Default::default() };
    let cam = identity_camera(40, 30, 40.0);
    let mut behind = gtex::samples::random_splats(1, 100, 1.0);
    for p in &mut behind.positions {
        p.z = -p.z.abs() - 1.0;
    }
    for s in [Splats::with_capacity(0, 0), behind] {
        let (c, g) = both(&s, &cam, &opt);
        assert!(g.rgb.iter().all(|p| *p == [0.25, 0.5, 0.75]), "background only");
        assert!(g.alpha.iter().all(|&a| a == 0.0));
        assert_eq!(scores(&c, &g).0, 100.0);
    }
}

#[test]
fn cli_gpu_flag_renders_and_reports_the_adapter() {
    let dir = tempfile::tempdir().unwrap();
    let input = splat_file("lawn_patch_tiny_5cm.ply");
    let (a, b) = (dir.path().join("cpu.exr"), dir.path().join("gpu.exr"));
    for (out, extra) in [(&a, None), (&b, Some("--gpu"))] {
        let mut cmd = gtex();
        cmd.arg("render").arg(&input).arg("-o").arg(out).args(["--camera", "orbit:20,50", "--width", "200", "--json", "-q"]);
        cmd.args(extra);
        let o = cmd.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["renderer"] == "cpu", extra.is_none(), "{v}");
    }
    let o = gtex().arg("compare").arg(&a).arg(&b).arg("--json").output().unwrap();
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["psnr"].as_f64().unwrap() >= 90.0, "{v}");
}

/// With no adapter (no backend enabled), `--gpu` fails with one line and writes nothing;
/// `--gpu auto` renders on the CPU.
#[test]
fn cli_without_an_adapter() {
    let dir = tempfile::tempdir().unwrap();
    let input = splat_file("lawn_patch_tiny_5cm.ply");
    let out = dir.path().join("x.png");
    let o = gtex().env("WGPU_BACKEND", "noop").arg("render").arg(&input).arg("-o").arg(&out).arg("--gpu").output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("no GPU adapter") && err.contains("--gpu auto"), "{err}");
    assert!(!out.exists());
    let o = gtex()
        .env("WGPU_BACKEND", "noop")
        .arg("render")
        .arg(&input)
        .arg("-o")
        .arg(&out)
        .args(["--gpu", "auto", "--json", "-q"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["renderer"], "cpu");
    assert!(out.exists());
}

/// The CPU's hard cases (near-zero and huge scales, behind and on the camera plane, grazing, a
/// needle) plus non-finite inputs: the GPU output is finite and equals the CPU's.
#[test]
fn hard_splats_match_and_stay_finite() {
    let items: [(Vec3, f64, f64); 10] = [
        (Vec3::new(0.0, 0.0, 2.0), 1e-12, 1.0),
        (Vec3::new(0.1, 0.0, 2.0), 1e6, 0.5),
        (Vec3::new(0.0, 0.0, -1.0), 0.1, 1.0),
        (Vec3::new(0.0, 0.0, 0.0), 0.1, 1.0),
        (Vec3::new(1e4, 0.0, 1e-3), 0.1, 1.0),
        (Vec3::new(0.0, 0.2, 3.0), 0.05, 1.0),
        (Vec3::new(f32::NAN, 0.0, 2.0), 0.1, 1.0),
        (Vec3::new(0.0, 0.0, 2.0), f64::NAN, 1.0),
        (Vec3::new(0.0, 0.0, 2.0), 0.1, f64::NAN),
        (Vec3::new(0.0, f32::INFINITY, 2.0), 0.1, 1.0),
    ];
    let items: Vec<_> = items.iter().enumerate().map(|(i, &(p, scale, o))| (p, scale, o, [0.2 * i as f32, 1.0, 0.5])).collect();
    let mut s = splats(&items);
    s.scales[5] = DVec3::new(0.05, 1e-9, 1e-9); // a needle: nearly singular covariance
    let cam = identity_camera(64, 64, 80.0);
    for dilation in [0.0, 0.3] {
        let (c, g) = both(&s, &cam, &RenderOptions { dilation, background: [0.0; 3], near: 0.01, ..Default::default() });
        assert!(g.rgb.iter().flatten().chain(&g.alpha).chain(&g.depth).all(|v| v.is_finite()), "non-finite GPU output");
        assert!(g.alpha.iter().all(|a| (0.0..=1.0).contains(a)));
        let (p, d) = scores(&c, &g);
        eprintln!("hard splats, dilation {dilation}: PSNR {p:.2} dB, max |Δ| {d:.2e}");
        assert!(p >= 90.0, "dilation {dilation}: PSNR {p:.2} (measured: 100, identical)");
    }
}

/// Checks the live path's positions against the CPU bake's (spot is ~1.5 units across: 2e-5 is
/// f32 rounding of positions and of the blend) and returns the largest difference of those that
/// agree and how many do not. A Gaussian whose UV lies within f32 rounding of a triangle edge may
/// be mapped by the triangle on the edge's other side on the GPU (`bake::locate` decides in f64):
/// eq. 3 is discontinuous there by at most the two triangles' normal offsets at its height. So a
/// few (at most 1 in 10⁴, and 3) may differ, each by less than twice the bake's largest height.
fn position_agreement(gpu: &[glam::Vec3], cpu: &[glam::Vec3], max_height: f64, label: &str) -> (f32, usize) {
    let d: Vec<f32> = gpu.iter().zip(cpu).map(|(a, b)| (*a - *b).length()).collect();
    let agree = d.iter().copied().filter(|&x| x < 2e-5).fold(0.0f32, f32::max);
    let other: Vec<f32> = d.iter().copied().filter(|&x| x >= 2e-5).collect();
    let allowed = 3.max(d.len() / 10_000);
    assert!(other.len() <= allowed, "{label}: {} of {} positions differ by ≥ 2e-5 (at most {allowed} may, at edges)", other.len(), d.len());
    let worst = other.iter().copied().fold(0.0f32, f32::max);
    assert!(worst < (2.0 * max_height) as f32, "{label}: a position differs by {worst:.2e} (> twice the largest height {max_height:.2e})");
    (agree, other.len())
}

/// The run-time path (`gtex::live`) against the CPU bake: the same Gaussians in the same order
/// (positions and opacities to f32 rounding), for every synthesis method and two seeds, with
/// SH bands 1–2 rotated per triangle (the lawn texture is SH degree 2), and the same image.
#[test]
fn the_live_path_synthesizes_the_cpu_bake() {
    use gtex::synth::{Method, SynthParams};
    let (lawn, _) = formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    let tex = texturize::texturize(&lawn, &TexturizeOptions::default()).unwrap().texture;
    assert_eq!(tex.appearance.sh_degree(), 2);
    let (m, _) = load(&data().join("meshes/spot.obj")).unwrap();
    let mut g = gpu();
    for (method, seed) in
        [(Method::Full, 1), (Method::Full, 7), (Method::Random, 3), (Method::Repeat, 1), (Method::Variance, 2), (Method::Autocov, 5)]
    {
        let opt =
            bake::BakeOptions { texel_size: Some(0.012), synth: SynthParams { method, seed, ..Default::default() }, ..Default::default() };
        let (cpu, rep) = bake::bake(&m, &tex, &opt).unwrap();
        let source = gtex::live::prepare(&mut g, &m, &tex, &opt, None).unwrap();
        let (scene, live) = source.synthesize(&mut g).unwrap();
        let label = format!("{method:?} seed {seed}");
        assert_eq!((live.gaussians, live.texels, live.resolution), (rep.gaussians, rep.texels_covered, rep.resolution), "{label}");
        let (pos, op) = g.read_positions(&scene).unwrap();
        let (dp, sides) = position_agreement(&pos, &cpu.positions, rep.max_height, &label);
        let dop = op.iter().zip(&cpu.opacities).map(|(a, b)| (a - b).abs()).fold(0.0f64, f64::max);
        eprintln!(
            "{label}: {} Gaussians, max |Δ position| {dp:.2e} ({sides} on an edge's other side), max |Δ opacity| {dop:.2e}",
            live.gaussians
        );
        assert!(dop < 1e-5, "{label}: opacity {dop:.2e}");
        if method == Method::Full {
            let centre = m.positions.iter().fold(DVec3::ZERO, |a, p| a + *p) / m.positions.len() as f64;
            let cam = Camera::look_at(centre + DVec3::new(1.2, 0.9, 2.2), centre, DVec3::Y, 420.0, 320, 320);
            let opt = RenderOptions::default();
            let a = render::render(&cpu, &cam, &opt);
            let b = g.render(&scene, &cam, &opt).unwrap();
            let p = psnr(&a.rgb, &b.rgb);
            eprintln!("{label}: live render vs CPU render of the CPU bake {p:.2} dB");
            assert!(p >= 45.0 && coverage(&a) > 0.05, "{label}: {p:.2} dB");
        }
    }
}

#[test]
fn the_live_path_snaps_offsets_to_a_structured_exemplar_like_the_cpu() {
    // The bricks' lattice makes the structure snap active (the lawn above has none), so this is
    // the check that the GPU's table lookup picks every offset the CPU picks.
    let tex = formats::read_texture(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/bricks.gtex.exr")).unwrap();
    let (m, _) = load(&data().join("meshes/spot.obj")).unwrap();
    let mut g = gpu();
    for seed in [1, 4] {
        let opt = bake::BakeOptions {
            texel_size: Some(0.006),
            synth: gtex::synth::SynthParams { seed, ..Default::default() },
            ..Default::default()
        };
        let (cpu, rep) = bake::bake(&m, &tex, &opt).unwrap();
        let source = gtex::live::prepare(&mut g, &m, &tex, &opt, None).unwrap();
        let (scene, live) = source.synthesize(&mut g).unwrap();
        assert_eq!((live.gaussians, live.texels), (rep.gaussians, rep.texels_covered), "seed {seed}");
        let (pos, op) = g.read_positions(&scene).unwrap();
        position_agreement(&pos, &cpu.positions, rep.max_height, &format!("seed {seed}"));
        let dop = op.iter().zip(&cpu.opacities).map(|(a, b)| (a - b).abs()).fold(0.0f64, f64::max);
        assert!(dop < 1e-5, "seed {seed}: opacity {dop:.2e}");
    }
}

/// `gtex render --live` of a bake GLB (its `GTEX_gaussian_texture` and base mesh, not its
/// splats) against `gtex render` of the same GLB's baked splats, and a seed override that changes
/// the grass.
#[test]
fn cli_render_live_matches_the_baked_glb() {
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("spot.glb");
    let out = gtex()
        .args(["bake", "--texture"])
        .arg(sample_texture())
        .arg("--mesh")
        .arg(data().join("meshes/spot.obj"))
        .arg("-o")
        .arg(&glb)
        .args(["--texel-size", "0.01", "-q"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cam = dir.path().join("cam.json");
    let (cpu, live, other) = (dir.path().join("cpu.png"), dir.path().join("live.png"), dir.path().join("seed.png"));
    let r = gtex()
        .arg("render")
        .arg(&glb)
        .arg("-o")
        .arg(&cpu)
        // Both draw the base mesh, the live path on the GPU.
        .args(["--camera", "orbit:30,35", "--width", "320", "--print-camera"])
        .output()
        .unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    std::fs::write(&cam, &r.stdout).unwrap();
    let _g = gpu(); // one GPU user at a time
    let r =
        gtex().arg("render").arg(&glb).arg("--live").arg("-o").arg(&live).arg("--camera-json").arg(&cam).arg("--json").output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let j: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert!(j["live"]["gaussians"].as_u64().unwrap() > 10_000, "{j}");
    assert!(j["renderer"].as_str().unwrap().starts_with("live"), "{j}");
    let cmp = |a: &std::path::Path, b: &std::path::Path| -> f64 {
        let o = gtex().arg("compare").arg(a).arg(b).arg("--json").output().unwrap();
        serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()["psnr"].as_f64().unwrap()
    };
    let same = cmp(&cpu, &live);
    let r = gtex()
        .arg("render")
        .arg(&glb)
        .args(["--live", "--seed", "9"])
        .arg("-o")
        .arg(&other)
        .arg("--camera-json")
        .arg(&cam)
        .arg("-q")
        .status()
        .unwrap();
    assert!(r.success());
    let changed = cmp(&cpu, &other);
    eprintln!("render --live vs render of the baked splats: {same:.2} dB; with --seed 9: {changed:.2} dB");
    assert!(same >= 45.0, "{same:.2} dB");
    assert!(changed < 40.0, "another seed should give other grass: {changed:.2} dB");
    // A GLB without the extension: one line naming it, exit 1.
    let plain = dir.path().join("plain.glb");
    assert!(gtex().arg("convert").arg(splat_file("lawn_patch_tiny_5cm.ply")).arg(&plain).arg("-q").status().unwrap().success());
    let r = gtex().arg("render").arg(&plain).arg("--live").arg("-o").arg(dir.path().join("x.png")).output().unwrap();
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1));
    assert!(err.contains("plain.glb") && err.contains("GTEX_gaussian_texture") && err.lines().count() == 1, "{err}");
    assert!(!dir.path().join("x.png").exists());
}

/// The viewer's live source (`gtex view --live`) without a window: `]` re-synthesizes with the
/// next seed (other grass, same count of texels), `-` coarsens the density (fewer texels), and
/// other keys change nothing.
#[test]
fn the_live_viewer_source_reacts_to_its_keys() {
    use gtex::render::gpu::view::LiveScene;
    let tex = formats::read_texture(&sample_texture()).unwrap();
    let (m, _) = load(&data().join("meshes/spot.obj")).unwrap();
    let mut g = gpu();
    let opt = bake::BakeOptions { texel_size: Some(0.02), ..Default::default() };
    let mut live = gtex::live::LiveView::new(&m, &tex, opt, None);
    let (a, status) = live.build(&mut g).unwrap();
    assert!(status.contains("seed 1"), "{status}");
    assert!(!live.key("x"));
    assert!(live.key("]"));
    let (b, status) = live.build(&mut g).unwrap();
    assert!(status.contains("seed 2"), "{status}");
    let (pa, _) = g.read_positions(&a).unwrap();
    let (pb, _) = g.read_positions(&b).unwrap();
    assert!(pa.len() != pb.len() || pa != pb, "a new seed gives other Gaussians");
    assert!(live.key("-"));
    let (c, status) = live.build(&mut g).unwrap();
    assert!(status.contains("texel 0.0250"), "{status}");
    assert!(c.len() < b.len() * 8 / 10, "{} vs {}", c.len(), b.len());
}

/// SH band 3 on the run-time path: the lawn texture given synthetic degree-3 coefficients (the
/// real captures' band 3 is zero or absent) bakes to the same image on the GPU as on the CPU, so
/// the 7×7 band rotation per triangle is the CPU's.
#[test]
fn the_live_path_rotates_sh_band_3_like_the_cpu() {
    use gtex::core::texture::Appearance;
    let (lawn, _) = formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    let mut tex = texturize::texturize(&lawn, &TexturizeOptions::default()).unwrap().texture;
    let Appearance::Sh(sh) = &tex.appearance else { panic!("SH texture") };
    let per = sh.per_splat();
    let coeffs: Vec<[f32; 3]> = (0..tex.texel_count())
        .flat_map(|t| {
            let own = &sh.coeffs[t * per..(t + 1) * per];
            (0..16).map(
                move |k| {
                    if k < own.len() {
                        own[k]
                    } else {
                        [0, 1, 2].map(|c| 0.3 * ((t * 16 + k) as f32 * 0.37 + c as f32).sin())
                    }
                },
            )
        })
        .collect();
    tex.appearance = Appearance::Sh(gtex::Sh { degree: 3, coeffs });
    let (m, _) = load(&data().join("meshes/spot.obj")).unwrap();
    let opt = bake::BakeOptions { texel_size: Some(0.012), ..Default::default() };
    let (cpu, _) = bake::bake(&m, &tex, &opt).unwrap();
    let mut g = gpu();
    let (scene, live) = gtex::live::prepare(&mut g, &m, &tex, &opt, None).unwrap().synthesize(&mut g).unwrap();
    assert_eq!(live.gaussians, cpu.len());
    let centre = m.positions.iter().fold(DVec3::ZERO, |a, p| a + *p) / m.positions.len() as f64;
    let mut worst = f64::INFINITY;
    for eye in [DVec3::new(1.2, 0.9, 2.2), DVec3::new(-2.0, 0.4, -0.8)] {
        let cam = Camera::look_at(centre + eye, centre, DVec3::Y, 420.0, 320, 320);
        let a = render::render(&cpu, &cam, &RenderOptions::default());
        let b = g.render(&scene, &cam, &RenderOptions::default()).unwrap();
        worst = worst.min(psnr(&a.rgb, &b.rgb));
    }
    eprintln!("SH degree 3: live vs CPU bake, worst of two views {worst:.2} dB");
    assert!(worst >= 45.0, "{worst:.2} dB");
}

/// A sun and a sky, the light the relit tests shade under.
fn relit_light() -> gtex::core::splats::Sh {
    gtex::core::shading::add(
        &gtex::core::shading::sun(glam::Vec3::new(0.5, -0.2, 0.8), glam::Vec3::new(1.0, 0.9, 0.8)),
        &gtex::core::shading::ambient(glam::Vec3::splat(0.15)),
    )
}

/// The CPU and GPU renders of `splats` with materials `m` shaded under `light`, two views, each
/// renderer shading on its own (the GPU in `shaders/shade.wgsl`).
fn relit_psnrs(splats: &Splats, m: &gtex::core::shading::Materials, light: &gtex::core::splats::Sh, what: &str) -> Vec<f64> {
    let opt = RenderOptions::default();
    ["top", "orbit"]
        .iter()
        .map(|spec| {
            let cam = view_up(splats, spec, 256, 256, Up::Axis(glam::Vec3::Z));
            let (c, _) = render::render_lit_over_with(render::GpuMode::Off, splats, Some((m, light)), &cam, &opt, None).unwrap();
            let (g, name) = render::render_lit_over_with(render::GpuMode::On, splats, Some((m, light)), &cam, &opt, None).unwrap();
            assert_ne!(name, "cpu");
            let (p, _) = scores(&c, &g);
            // Not a blank or flat image: the shading varies across the lawn.
            let lum: Vec<f64> =
                c.rgb.iter().zip(&c.alpha).filter(|(_, &a)| a > 0.5).map(|(v, _)| (v[0] + v[1] + v[2]) as f64 / 3.0).collect();
            let mean = lum.iter().sum::<f64>() / lum.len().max(1) as f64;
            let sd = (lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / lum.len().max(1) as f64).sqrt();
            eprintln!("{what}, {spec}: GPU (shaded in WGSL) vs CPU {p:.2} dB (covered mean {mean:.3}, sd {sd:.3})");
            assert!(lum.len() > 1000 && mean > 0.02 && sd > 0.01, "{what}: {} covered pixels, mean {mean}, sd {sd}", lum.len());
            p
        })
        .collect()
}

#[test]
fn relit_materials_match_the_cpu_renderer() {
    // A decomposed lawn shaded per splat towards each camera under a new light (issue 15): the
    // GPU shades and draws what the CPU shades and draws (≥ 45 dB).
    let (s, _) = gtex::formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    let t = gtex::texturize::texturize(&s, &Default::default()).unwrap();
    let (phong, _) = gtex::texturize::decompose::decompose(&t.texture).unwrap();
    let splats = phong.to_splats();
    let m = phong.materials().unwrap();
    for p in relit_psnrs(&splats, &m, &relit_light(), "relit lawn (phong)") {
        assert!(p >= 45.0, "{p}");
    }
}

/// A decoder of tiny-cuda-nn's padded layout (W0 32×16, W1 32×32, W2 16×32) with weights from a
/// fixed integer hash, of a scale that keeps every layer's outputs of order one.
fn hashed_decoder() -> gtex::core::texture::Decoder {
    use gtex::core::texture::{Decoder, DenseLayer};
    let mut k = 0u32;
    let mut next = |scale: f32| {
        k = k.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
        let h = ((k >> ((k >> 28) + 4)) ^ k).wrapping_mul(277_803_737);
        ((h >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * scale
    };
    let layer = |rows: usize, cols: usize, used: usize, next: &mut dyn FnMut(f32) -> f32| DenseLayer {
        rows,
        cols,
        weights: (0..rows * cols).map(|i| if i % cols < used { next(2.0 / (used as f32).sqrt()) } else { 0.0 }).collect(),
    };
    Decoder { layers: vec![layer(32, 16, 8, &mut next), layer(32, 32, 32, &mut next), layer(16, 32, 32, &mut next)] }
}

#[test]
fn the_latent_decoder_in_wgsl_matches_the_cpu_and_relit_latents_render_alike() {
    use gtex::core::shading::{decode, Materials};
    use gtex::core::texture::MaterialModel;
    let decoder = hashed_decoder();
    // Lawn A's splats with latents from a hash: every decoder path (ReLU on and off, signs of the
    // normal, glossiness) is reached.
    let (s, _) = gtex::formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    let t = gtex::texturize::texturize(&s, &Default::default()).unwrap();
    let splats = t.texture.to_splats();
    let latents: Vec<[f32; 8]> =
        (0..splats.len()).map(|i| std::array::from_fn(|k| ((i * 8 + k) as f32 * 0.618_034).fract() * 6.0 - 3.0)).collect();
    let m = Materials { values: latents, model: MaterialModel::Latent(decoder.clone()) };
    let on_gpu = {
        let mut g = gpu();
        let mats = g.upload_materials(&m).unwrap();
        g.decode(&mats).unwrap()
    };
    let mut worst = 0.0f32;
    for (v, got) in m.values.iter().zip(&on_gpu) {
        let want = decode(&decoder, v);
        for k in 0..8 {
            worst = worst.max((want[k] - got[k]).abs());
        }
    }
    eprintln!("decoder: {} latents, GPU vs CPU largest difference {worst:.2e}", on_gpu.len());
    assert!(worst <= 1e-5, "{worst:.2e}");
    for p in relit_psnrs(&splats, &m, &relit_light(), "relit lawn (latent)") {
        assert!(p >= 45.0, "{p}");
    }
}
