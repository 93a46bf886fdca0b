//! Curved captures: a bake texturized back through its mesh (`texturize --mesh`) bakes again to
//! the same appearance; a mesh that does not fit the capture is refused.

mod common;
use common::*;
use gtex::bake::{self, BakeOptions};
use gtex::render::{self, camera, RenderOptions};
use gtex::synth::{Method, SynthParams};
use gtex::texturize::{self, curved, TexturizeOptions};
use gtex::{formats, mesh};

/// Lawn A baked on `mesh_file` (texel size √area / `per_side`, the bake's default at 256),
/// texturized back through the mesh and baked again 1:1: PSNR of the second bake's renders
/// against the first's from four views.
fn round_trip(mesh_file: &str, per_side: f64) -> Vec<f64> {
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    let tex = texturize::texturize(&s, &TexturizeOptions::default()).unwrap().texture;
    let (m, _) = mesh::load(&data().join("meshes").join(mesh_file)).unwrap();
    let (first, _) = bake::bake(&m, &tex, &BakeOptions { texel_size: Some(m.area().sqrt() / per_side), ..Default::default() }).unwrap();
    let t = curved::texturize_on_mesh(&first, &m, &TexturizeOptions::default()).unwrap();
    assert!(t.texture.validate().unwrap().is_empty());
    let map = t.mesh.clone().unwrap();
    assert_eq!(map.far, 0, "{mesh_file}: {map:?}");
    let opt = BakeOptions {
        texel_size: Some(map.bake_texel_size),
        synth: SynthParams { method: Method::Repeat, ..Default::default() },
        align_charts: false,
        ..Default::default()
    };
    let (second, rep) = bake::bake(&m, &t.texture, &opt).unwrap();
    assert_eq!(rep.resolution as f64, (t.texture.width as f64 / map.span).round(), "{mesh_file}: 1:1 layout");
    let fr = gtex::frame::fit(&first, gtex::frame::Up::Axis(glam::Vec3::Y));
    let b = camera::local_bounds(&fr, &first.positions);
    [(0.0, 20.0), (90.0, 20.0), (180.0, 20.0), (270.0, 60.0)]
        .iter()
        .map(|&(az, el)| {
            let cam = camera::orbit(&fr, &b, az, el, None, 256, 256);
            let (a, c) =
                (render::render(&first, &cam, &RenderOptions::default()), render::render(&second, &cam, &RenderOptions::default()));
            render::compare::psnr(&a.rgb, &c.rgb)
        })
        .collect()
}

#[test]
fn a_bake_on_spot_texturized_back_through_spot_bakes_again() {
    // At the bake's default texel size the lawn stands ~16 texels (9 % of √area) tall, thicker
    // than Spot's ears, horns and legs are wide. The round trip holds because the bake maps each
    // Gaussian by the triangle that holds its own UV (`bake::locate`): mapping by its texel
    // centre's triangle made the bake no function of (UV, height), and this test measured
    // 25.3–26.6 dB; at half the texel size it measured 30.2–32.1 dB.
    for per_side in [256.0, 512.0] {
        let p = round_trip("spot.obj", per_side);
        eprintln!("spot round trip at √area/{per_side}: {p:?}");
        assert!(p.iter().all(|&v| v >= 30.0), "spot at √area/{per_side}: {p:?}");
    }
}

#[test]
fn a_bake_on_the_reference_codes_sphere_round_trips_within_30_db() {
    let p = round_trip("SphereMidPoly.obj", 256.0);
    eprintln!("SphereMidPoly round trip: {p:?}");
    assert!(p.iter().all(|&v| v >= 30.0), "SphereMidPoly: {p:?}");
}

#[test]
fn a_mesh_that_does_not_fit_the_capture_is_refused_with_one_line_and_no_output() {
    // The 4 m sunflower tile against spot (about 2 units across): every Gaussian is far from its
    // surface.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t.gtex.exr");
    let mesh = data().join("meshes/spot.obj");
    let capture = data().join("splats/lod4_tile_0.ply");
    let res = gtex().arg("texturize").arg(&capture).arg("--mesh").arg(&mesh).arg("-o").arg(&out).output().unwrap();
    assert_eq!(res.status.code(), Some(1));
    let err = String::from_utf8_lossy(&res.stderr);
    // One error line (the reader's warning about the tile's unnormalised quaternions aside).
    assert_eq!(err.lines().filter(|l| l.contains("error")).count(), 1, "{err}");
    assert!(err.contains("spot.obj") && err.contains("does not fit") && err.contains('%'), "{err}");
    assert!(!out.exists());
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none(), "partial output left behind");
}

#[test]
fn cli_texturizes_through_a_mesh_and_cuts_an_exemplar_from_one_chart() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = data().join("meshes/SphereMidPoly.obj");
    // A small bake on the sphere, as the capture.
    let first = dir.path().join("first.ply");
    let res = gtex()
        .args(["bake", "--texture"])
        .arg(sample_texture())
        .arg("--mesh")
        .arg(&mesh)
        .arg("-o")
        .arg(&first)
        .args(["--texel-size", "0.04"])
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let (out, ex) = (dir.path().join("atlas.gtex.exr"), dir.path().join("exemplar.gtex.exr"));
    let res = gtex()
        .arg("texturize")
        .arg(&first)
        .arg("--mesh")
        .arg(&mesh)
        .arg("-o")
        .arg(&out)
        .arg("--exemplar")
        .arg(&ex)
        .args(["--json", "--eval-size", "64"])
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert_eq!(v["mesh"]["far"].as_u64(), Some(0), "{}", v["mesh"]);
    assert!(v["mesh"]["bake_texel_size"].as_f64().unwrap() > 0.0);
    let (atlas, exemplar) = (formats::read_texture(&out).unwrap(), formats::read_texture(&ex).unwrap());
    assert!(atlas.validate().unwrap().is_empty() && exemplar.validate().unwrap().is_empty());
    let side = v["exemplar"]["side"].as_u64().unwrap() as usize;
    assert_eq!((exemplar.width, exemplar.height, exemplar.layers), (side, side, atlas.layers));
    assert!(side >= 8 && side < atlas.width, "side {side} of {}", atlas.width);
    // Every texel of the exemplar lies inside one chart: most hold a Gaussian.
    let occupied = (0..side * side).filter(|&k| (0..exemplar.layers).any(|l| exemplar.opacities[l * side * side + k] > 0.0)).count();
    assert!(occupied as f64 > 0.8 * (side * side) as f64, "{occupied} of {}", side * side);
}
