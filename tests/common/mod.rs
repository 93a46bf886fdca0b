//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// `../shared/data` relative to the crate root.
pub fn data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data")
}

pub fn splat_file(name: &str) -> PathBuf {
    data().join("splats").join(name)
}

/// The project's own procedural texture (`samples/`), for tests that need any valid texture.
pub fn sample_texture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("samples/grass_texture.gtex.exr")
}

/// The real captures with the counts and SH degrees stated in ../shared/data/README.md.
pub const CAPTURES: &[(&str, usize, u8)] = &[
    ("lawn_patch_tiny_5cm.ply", 2_285, 2),
    ("lawn_patch_A_15cm.ply", 22_633, 2),
    ("flowers_scene_lod3_sog2ply.ply", 26_895, 2),
    ("lod5_tile_0.ply", 111, 3),
    ("lod4_tile_0.ply", 489, 3),
    ("guitar.compressed.ply", 90_854, 0),
    ("biker.spz", 152_746, 0),
];

/// The gtex binary built for this test run.
pub fn gtex() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_gtex"))
}

/// `gtex bake --texture TEX --mesh spot.obj -o OUT`, for more arguments to follow.
pub fn bake_on_spot(tex: &std::path::Path, out: &std::path::Path) -> std::process::Command {
    let mut c = gtex();
    c.arg("bake").arg("--texture").arg(tex).arg("--mesh").arg(data().join("meshes/spot.obj")).arg("-o").arg(out);
    c
}

/// A small deterministic generator for test inputs (SplitMix64).
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Renders `a` with `args` (which choose the camera), renders `b` through the camera `a` used
/// (`--print-camera` → `--camera-json`), and returns `gtex compare --json` of the two images.
pub fn compare_renders(a: &std::path::Path, b: &std::path::Path, args: &[&str], dir: &std::path::Path) -> serde_json::Value {
    let (cam, ia, ib) = (dir.join("cam.json"), dir.join("a.png"), dir.join("b.png"));
    let out = gtex().arg("render").arg(a).arg("-o").arg(&ia).args(args).arg("--print-camera").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::write(&cam, &out.stdout).unwrap();
    // `--no-mesh` applies to both sides (the camera comes from the first).
    let both: Vec<&str> = args.iter().copied().filter(|a| *a == "--no-mesh").collect();
    assert!(gtex()
        .arg("render")
        .arg(b)
        .arg("-o")
        .arg(&ib)
        .arg("--camera-json")
        .arg(&cam)
        .args(&both)
        .arg("-q")
        .status()
        .unwrap()
        .success());
    serde_json::from_slice(&gtex().arg("compare").arg(&ia).arg(&ib).arg("--json").output().unwrap().stdout).unwrap()
}

/// Isotropic, unrotated splats of SH degree 0: (position, scale, opacity, colour).
pub fn splats(items: &[(glam::Vec3, f64, f64, [f32; 3])]) -> gtex::Splats {
    let mut s = gtex::Splats::with_capacity(items.len(), 0);
    s.sh = gtex::Sh { degree: 0, coeffs: Vec::new() };
    for &(p, scale, o, rgb) in items {
        s.positions.push(p);
        s.scales.push(glam::DVec3::splat(scale));
        s.rotations.push(glam::Quat::IDENTITY);
        s.opacities.push(o);
        s.sh.coeffs.push(rgb.map(gtex::core::convention::color_to_dc));
    }
    s
}

/// Identity pose (camera at the origin looking down +z), focal `f`, centred principal point.
pub fn identity_camera(w: u32, h: u32, f: f64) -> gtex::render::Camera {
    gtex::render::Camera {
        width: w,
        height: h,
        fx: f,
        fy: f,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        world_to_camera: glam::DMat4::IDENTITY,
    }
}
