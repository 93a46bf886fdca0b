//! Texturize on real captures: accuracy, the multi-layer benefit, invariants, SH rotation.

mod common;
use common::*;
use gtex::core::sh;
use gtex::formats;
use gtex::texturize::{self, Size, TexturizeOptions};

/// Texturizes `file` with the defaults and checks every view is ≥ 30 dB against what the texture
/// models, with the invariants holding and the report adding up.
fn holds_30_db(file: &str) -> texturize::Texturized {
    let (s, _) = formats::read_splats(&splat_file(file)).unwrap();
    let t = texturize::texturize(&s, &TexturizeOptions::default()).unwrap();
    let (tex, rep) = (&t.texture, &t.report);
    let v = tex.validate().unwrap();
    assert!(v.is_empty(), "{file}: texture breaks the paper's invariants: {v:?}");
    // Every splat over the square is accounted for: transparent, a dropped floater, or in the
    // reference; the reference's splats (after splitting) are in texels, merged or left out.
    assert_eq!(rep.in_region, rep.dropped_transparent + t.floaters.len() + t.reference.len(), "{file}");
    assert_eq!(
        t.reference.len() - rep.split + rep.split_children,
        rep.occupied_texels + rep.merged + rep.dropped_children,
        "{file}: {rep:?}"
    );
    let views = texturize::evaluate(&t, 256);
    assert_eq!(views.len(), 4);
    for v in &views {
        assert!(
            v.psnr >= 30.0,
            "{file} {}: {:.2} dB < 30 dB ({}×{}×{}; limits {:?})",
            v.name,
            v.psnr,
            rep.layers,
            rep.res,
            rep.res,
            v.causes
        );
        // Each cause is measured (a number of dB, not a placeholder).
        assert!(v.causes.placement > 20.0 && v.causes.scale_limit > 20.0, "{file} {}: {:?}", v.name, v.causes);
    }
    t
}

#[test]
fn lawn_a_with_defaults_is_at_least_30_db_from_all_four_views() {
    let t = holds_30_db("lawn_patch_A_15cm.ply");
    // The kept square is the 15 cm crop, not a corner of it.
    assert!(t.report.region_size > 0.13 && t.report.region_size < 0.16, "region {}", t.report.region_size);
    assert!(t.report.occupied_texels > 18_000, "{:?}", t.report);
}

#[test]
fn lawn_d_dense_and_faint_holds_30_db() {
    holds_30_db("lawn_patch_D_8cm.ply");
}

#[test]
fn lawn_e_reports_its_floaters_and_they_do_not_set_the_layers() {
    let t = holds_30_db("lawn_patch_E_10cm.ply");
    // Nine (by the data README; ten by the gap rule) transparent floaters 6–9 cm above the grass.
    assert!((9..=12).contains(&t.report.floaters), "{:?}", t.report);
    // The same capture without anything 4 cm above the grass's median height: the same cell
    // shape gives a layer count within ±25 %.
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_E_10cm.ply")).unwrap();
    let up = glam::DVec3::from_array(t.report.up);
    let mut h: Vec<f64> = s.positions.iter().map(|p| p.as_dvec3().dot(up)).collect();
    h.sort_by(f64::total_cmp);
    let med = h[h.len() / 2];
    let keep: Vec<usize> = (0..s.len()).filter(|&i| s.positions[i].as_dvec3().dot(up) < med + 0.04).collect();
    assert!(s.len() - keep.len() >= 9);
    let clean = texturize::texturize(&s.select(&keep), &TexturizeOptions::default()).unwrap();
    assert_eq!(clean.report.floaters, 0, "{:?}", clean.report);
    let (a, b) = (t.report.layers as f64, clean.report.layers as f64);
    assert!((a / b - 1.0).abs() <= 0.25, "{a} layers with the floaters, {b} without");
    assert_eq!(t.report.res, clean.report.res);
}

#[test]
fn lawn_f_tilted_and_bumpy_holds_30_db() {
    let t = holds_30_db("lawn_patch_F_12cm.ply");
    // The lawn is y-down and tilted by ~1 mm/cm: up is −y, a few degrees off.
    let up = glam::DVec3::from_array(t.report.up);
    assert!(up.y < -0.98 && up.y > -0.9999, "{up}");
}

#[test]
fn lawn_g_sparse_with_a_hollow_holds_30_db() {
    holds_30_db("lawn_patch_G_18cm.ply");
}

#[test]
fn sunflower_tiles_hold_30_db_at_both_levels_of_detail() {
    holds_30_db("lod4_tile_0.ply");
    let t = holds_30_db("lod2_tile_0.ply");
    // Splitting is what makes the finer tile hold: its splats are up to twice the scale limit.
    assert!(t.report.split > 100, "{:?}", t.report);
}

#[test]
fn every_capture_is_right_side_up() {
    // Lawn crops are y-down; the sunflower tiles are z-up.
    for (f, want) in [
        ("lawn_patch_tiny_5cm.ply", glam::DVec3::NEG_Y),
        ("lawn_patch_E_10cm.ply", glam::DVec3::NEG_Y),
        ("lod5_tile_0.ply", glam::DVec3::Z),
    ] {
        let (s, _) = formats::read_splats(&splat_file(f)).unwrap();
        let fr = gtex::frame::fit(&s, gtex::frame::Up::Auto);
        assert!(fr.n.dot(want) > 0.99, "{f}: up {}", fr.n);
    }
}

#[test]
fn four_layers_beat_one_on_the_multi_height_sunflower_tile() {
    let (s, _) = formats::read_splats(&splat_file("lod4_tile_0.ply")).unwrap();
    let score = |layers| {
        let opt = TexturizeOptions { layers: Size::Fixed(layers), ..Default::default() };
        let t = texturize::texturize(&s, &opt).unwrap();
        let views = texturize::evaluate(&t, 128);
        views.iter().map(|v| v.psnr).sum::<f64>() / views.len() as f64
    };
    let (one, four) = (score(1), score(4));
    assert!(four > one + 3.0, "4 layers {four:.2} dB vs 1 layer {one:.2} dB");
}

#[test]
fn explicit_sizes_are_honoured_and_constraints_hold() {
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    for (res, layers) in [(16, 1), (32, 4), (64, 2)] {
        let opt = TexturizeOptions { res: Size::Fixed(res), layers: Size::Fixed(layers), ..Default::default() };
        let t = texturize::texturize(&s, &opt).unwrap();
        let (tex, rep) = (&t.texture, &t.report);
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
        .args(["--json", "--eval-size", "96", "--renders"])
        .arg(dir.path().join("views"))
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    for k in ["capture", "texture", "difference"] {
        assert!(dir.path().join(format!("views/oblique_120_{k}.png")).exists(), "no {k} render");
    }
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    for k in ["top", "oblique_0", "oblique_120", "oblique_240"] {
        assert!(v["psnr"][k].as_f64().unwrap() > 20.0, "{k}: {}", v["psnr"][k]);
        for c in ["scale_limit", "placement"] {
            assert!(v["limits"][k][c].as_f64().unwrap() > 20.0, "{k} {c}: {}", v["limits"][k]);
        }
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
        "floaters",
        "haze",
        "split",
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
