//! Texturize on real captures: accuracy, the multi-layer benefit, invariants, SH rotation.

mod common;
use common::*;
use gtex::core::sh;
use gtex::formats;
use gtex::texturize::{self, Size, TexturizeOptions};

#[test]
fn lawn_with_defaults_is_at_least_30_db_from_all_four_views() {
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_A_15cm.ply")).unwrap();
    let (tex, rep, tf) = texturize::texturize(&s, &TexturizeOptions::default()).unwrap();
    let v = tex.validate().unwrap();
    assert!(v.is_empty(), "texture breaks the paper's invariants: {v:?}");
    // The kept square is the 15 cm crop, not a corner of it.
    assert!(rep.region_size > 0.13 && rep.region_size < 0.16, "region {}", rep.region_size);
    assert!(rep.occupied_texels > 18_000, "{rep:?}");
    assert_eq!(rep.in_region, rep.dropped_transparent + rep.occupied_texels + rep.merged);
    let views = texturize::evaluate(&s, &tf, &tex, 256);
    assert_eq!(views.len(), 4);
    for (name, psnr, _, _) in &views {
        assert!(*psnr >= 30.0, "{name}: {psnr:.2} dB < 30 dB ({}×{}×{})", rep.layers, rep.res, rep.res);
    }
}

#[test]
fn four_layers_beat_one_on_the_multi_height_sunflower_tile() {
    let (s, _) = formats::read_splats(&splat_file("lod4_tile_0.ply")).unwrap();
    let score = |layers| {
        let opt = TexturizeOptions { layers: Size::Fixed(layers), ..Default::default() };
        let (tex, _, tf) = texturize::texturize(&s, &opt).unwrap();
        let views = texturize::evaluate(&s, &tf, &tex, 128);
        views.iter().map(|v| v.1).sum::<f64>() / views.len() as f64
    };
    let (one, four) = (score(1), score(4));
    assert!(four > one + 3.0, "4 layers {four:.2} dB vs 1 layer {one:.2} dB");
}

#[test]
fn explicit_sizes_are_honoured_and_constraints_hold() {
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    for (res, layers) in [(16, 1), (32, 4), (64, 2)] {
        let opt = TexturizeOptions { res: Size::Fixed(res), layers: Size::Fixed(layers), ..Default::default() };
        let (tex, rep, _) = texturize::texturize(&s, &opt).unwrap();
        assert_eq!((tex.width, tex.height, tex.layers), (res, res, layers));
        assert_eq!((rep.res, rep.layers), (res, layers));
        assert!(tex.validate().unwrap().is_empty());
        let limit = tex.scale_limit();
        assert!(tex.scales.iter().all(|s| s.max_element() <= limit * (1.0 + 1e-6)));
    }
}

#[test]
fn sh_is_rotated_into_texture_space_not_copied() {
    // The lawn is y-down: its texture frame is a real rotation, so view-dependent colour must
    // follow it. Colour seen along d in the capture equals colour along R·d in texture space.
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    let (tf, _, _) = texturize::texture_frame(&s, &TexturizeOptions::default());
    let ts = texturize::to_texture_space(&s, &tf);
    let r = tf.frame.rotation();
    assert!((r - glam::DMat3::IDENTITY).to_cols_array().iter().any(|v| v.abs() > 0.5), "frame is not a rotation");
    let d = glam::DVec3::new(0.3, -0.8, 0.5).normalize();
    for i in (0..s.len()).step_by(97) {
        let a = sh::eval(s.sh.of(i), d.as_vec3().to_array());
        let b = sh::eval(ts.sh.of(i), (r * d).as_vec3().to_array());
        for c in 0..3 {
            assert!((a[c] - b[c]).abs() < 1e-4, "splat {i}: {a:?} vs {b:?}");
        }
    }
}

#[test]
fn cli_reports_psnr_per_view_and_writes_a_valid_texture() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("tiny.gtex.exr");
    let res = gtex()
        .arg("texturize")
        .arg(splat_file("lawn_patch_tiny_5cm.ply"))
        .arg("-o")
        .arg(&out)
        .args(["--json", "--eval-size", "96"])
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    for k in ["top", "oblique_0", "oblique_120", "oblique_240"] {
        assert!(v["psnr"][k].as_f64().unwrap() > 20.0, "{k}: {}", v["psnr"][k]);
    }
    for k in [
        "region_size",
        "thickness_world",
        "merged",
        "relocated",
        "clamped_offsets",
        "clamped_scales",
        "dropped_outside_region",
        "res",
        "layers",
    ] {
        assert!(!v[k].is_null(), "missing {k}");
    }
    let tex = formats::read_texture(&out).unwrap();
    assert_eq!(tex.width as u64, v["res"].as_u64().unwrap());
    assert!(tex.validate().unwrap().is_empty());
    // An impossible size is refused with one line, and nothing is written.
    let bad = dir.path().join("bad.gtex.exr");
    let res = gtex().arg("texturize").arg(splat_file("lod5_tile_0.ply")).arg("-o").arg(&bad).args(["--layers", "100"]).output().unwrap();
    assert_eq!(res.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&res.stderr).contains("out of range"));
    assert!(!bad.exists());
}
