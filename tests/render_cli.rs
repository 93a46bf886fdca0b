//! `gtex render` and `gtex compare` from the outside: cameras, formats, scores.

mod common;
use common::*;
use std::path::Path;

fn ok(cmd: &mut std::process::Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    out
}

fn compare_json(a: &Path, b: &Path) -> serde_json::Value {
    let out = ok(gtex().arg("compare").arg(a).arg(b).arg("--json"));
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn printed_camera_reproduces_the_render() {
    let dir = tempfile::tempdir().unwrap();
    let lawn = splat_file("lawn_patch_tiny_5cm.ply");
    let (a, b, cam) = (dir.path().join("a.png"), dir.path().join("b.png"), dir.path().join("cam.json"));
    let out = ok(gtex().arg("render").arg(&lawn).arg("-o").arg(&a).args([
        "--camera",
        "orbit:30,45",
        "--width",
        "96",
        "--height",
        "64",
        "--print-camera",
    ]));
    std::fs::write(&cam, &out.stdout).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for k in ["width", "height", "fx", "fy", "cx", "cy"] {
        assert!(v[k].is_number(), "camera JSON lacks {k}");
    }
    assert_eq!(v["world_to_camera"].as_array().unwrap().len(), 16);
    assert_eq!((v["width"].as_u64(), v["height"].as_u64()), (Some(96), Some(64)));
    ok(gtex().arg("render").arg(&lawn).arg("-o").arg(&b).arg("--camera-json").arg(&cam));
    let s = compare_json(&a, &b);
    assert_eq!(s["psnr"].as_f64(), Some(100.0), "same camera, same image");
    assert_eq!(s["ssim"].as_f64(), Some(1.0));
    assert_eq!(s["flip"].as_f64(), Some(0.0));
}

#[test]
fn compare_scores_a_real_difference_and_writes_a_heat_map() {
    let dir = tempfile::tempdir().unwrap();
    let lawn = splat_file("lawn_patch_tiny_5cm.ply");
    let (a, b, diff) = (dir.path().join("a.png"), dir.path().join("b.exr"), dir.path().join("diff.png"));
    ok(gtex().arg("render").arg(&lawn).arg("-o").arg(&a).args(["--width", "80"]));
    ok(gtex().arg("render").arg(&lawn).arg("-o").arg(&b).args(["--width", "80", "--dilation", "0.8"]));
    let out = ok(gtex().arg("compare").arg(&a).arg(&b).arg("--json").arg("--diff").arg(&diff));
    let s: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (p, ss, f) = (s["psnr"].as_f64().unwrap(), s["ssim"].as_f64().unwrap(), s["flip"].as_f64().unwrap());
    assert!(p > 10.0 && p < 60.0, "psnr {p}");
    assert!(ss > 0.2 && ss < 1.0, "ssim {ss}");
    assert!(f > 0.0 && f < 0.9, "flip {f}");
    let heat = gtex::formats::image::load(&diff).unwrap();
    assert_eq!((heat.width, heat.height), (80, 80));
    // Different sizes are an error naming the file.
    let c = dir.path().join("c.png");
    ok(gtex().arg("render").arg(&lawn).arg("-o").arg(&c).args(["--width", "40"]));
    let out = gtex().arg("compare").arg(&a).arg(&c).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("sizes differ"));
}

#[test]
fn output_formats_and_bit_depths() {
    let dir = tempfile::tempdir().unwrap();
    let tex = Path::new(env!("CARGO_MANIFEST_DIR")).join("samples/grass_texture.gtex.exr");
    let (p8, p16, exr) = (dir.path().join("a.png"), dir.path().join("b.png"), dir.path().join("c.exr"));
    ok(gtex().arg("render").arg(&tex).arg("-o").arg(&p8).args(["--width", "64", "--alpha"]));
    ok(gtex().arg("render").arg(&tex).arg("-o").arg(&p16).args(["--width", "64", "--bits", "16"]));
    ok(gtex().arg("render").arg(&tex).arg("-o").arg(&exr).args(["--width", "64", "--alpha", "--depth"]));
    let i8 = image::open(&p8).unwrap();
    assert_eq!(i8.color(), image::ColorType::Rgba8);
    let i16 = image::open(&p16).unwrap();
    assert_eq!(i16.color(), image::ColorType::Rgb16);
    let e = exr::prelude::read_all_flat_layers_from_file(&exr).unwrap();
    let names: Vec<String> = e.layer_data[0].channel_data.list.iter().map(|c| c.name.to_string()).collect();
    assert_eq!(names, ["A", "B", "G", "R", "Z"]);
    // 8- and 16-bit renders agree to 8-bit precision.
    let s = compare_json(&p8, &p16);
    assert!(s["psnr"].as_f64().unwrap() > 45.0, "{s}");
}

#[test]
fn bad_camera_arguments_fail_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let lawn = splat_file("lod5_tile_0.ply");
    let out_png = dir.path().join("x.png");
    for args in [vec!["--camera", "sideways"], vec!["--camera", "orbit:1"], vec!["--width", "0"]] {
        let out = gtex().arg("render").arg(&lawn).arg("-o").arg(&out_png).args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(1), "{args:?}");
        assert!(!out_png.exists());
    }
    let cam = dir.path().join("cam.json");
    std::fs::write(
        &cam,
        r#"{"width": 10, "height": 10, "fx": -1, "fy": 1, "cx": 5, "cy": 5, "world_to_camera": [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]}"#,
    )
    .unwrap();
    let out = gtex().arg("render").arg(&lawn).arg("-o").arg(&out_png).arg("--camera-json").arg(&cam).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cam.json"));
    std::fs::write(&cam, r#"{"width": 10}"#).unwrap();
    let out = gtex().arg("render").arg(&lawn).arg("-o").arg(&out_png).arg("--camera-json").arg(&cam).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(!out_png.exists());
}

/// Known answer: images that differ by exactly 0.1 in every channel score 10·log10(1/0.01) = 20 dB.
#[test]
fn compare_has_a_known_answer() {
    let dir = tempfile::tempdir().unwrap();
    let frame = |v: f32| gtex::render::Frame { width: 8, height: 6, rgb: vec![[v; 3]; 48], alpha: vec![1.0; 48], depth: vec![0.0; 48] };
    let (a, b) = (dir.path().join("a.exr"), dir.path().join("b.exr"));
    // 0.25 and 0.35 differ by 0.1 to within f32 rounding (0.35 is not exact in binary).
    gtex::formats::image::save(&frame(0.25), &a, Default::default(), Default::default()).unwrap();
    gtex::formats::image::save(&frame(0.35), &b, Default::default(), Default::default()).unwrap();
    let s = compare_json(&a, &b);
    let p = s["psnr"].as_f64().unwrap();
    assert!((p - 20.0).abs() < 1e-5, "{s}");
    assert_eq!(compare_json(&a, &a)["psnr"].as_f64(), Some(100.0));
}
