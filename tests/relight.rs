//! Relightable Gaussian textures (issue 15, paper Sec. 3.5): decomposition into Phong materials
//! and a capture light, relit renders, relit bakes, and the light files' errors.

mod common;
use common::*;
use glam::{Quat, Vec3};
use gtex::core::shading::{self, Phong};
use gtex::core::texture::{Appearance, GaussianTexture, Material, MaterialModel};
use gtex::render::{self, compare::psnr, RenderOptions};
use gtex::texturize::{self, decompose};

/// A 48 × 48 × 2 texture of flat discs with known materials: normals tilted up to ~50° (a
/// hash per texel), kd a smooth field, ks 0.15, g 4.
fn ground_truth() -> GaussianTexture {
    let (res, layers) = (48, 2);
    let mut t = GaussianTexture::empty(layers, res, res, 0.1, 3);
    let mut rng = Rng(7);
    let mut values = vec![[0.0; 8]; t.texel_count()];
    for l in 0..layers {
        for i in 0..res {
            for j in 0..res {
                let idx = t.index(l, i, j);
                let (a, b) = ((rng.below(1000) as f32 / 1000.0) * std::f32::consts::TAU, (rng.below(1000) as f32 / 1000.0) * 0.85);
                let n = Vec3::new(b.sin() * a.cos(), b.sin() * a.sin(), b.cos());
                let (x, y) = (j as f32 / res as f32, i as f32 / res as f32);
                let kd = Vec3::new(
                    0.45 + 0.2 * (std::f32::consts::TAU * x).sin(),
                    0.4 + 0.2 * (std::f32::consts::TAU * y).cos(),
                    0.3 + 0.15 * (std::f32::consts::TAU * (x + y)).sin(),
                );
                t.rotations[idx] = Quat::from_rotation_arc(Vec3::Z, n);
                t.scales[idx] = Vec3::new(0.5 / res as f32, 0.5 / res as f32, 0.05 / res as f32);
                t.opacities[idx] = if l == 0 { 0.95 } else { 0.6 };
                values[idx] = Phong { kd, ks: 0.15, gloss: 4.0, normal: n }.to_values();
            }
        }
    }
    t.appearance = Appearance::Material(Material { values, model: MaterialModel::Phong, light: gtex::Sh::zeros(0, 1) });
    t
}

fn with_light(t: &GaussianTexture, light: &gtex::Sh) -> GaussianTexture {
    let mut t = t.clone();
    if let Appearance::Material(m) = &mut t.appearance {
        m.light = light.clone();
    }
    t
}

/// Renders of two material textures under their own lights on the four evaluation views.
fn relit_psnr(a: &GaussianTexture, b: &GaussianTexture) -> Vec<f64> {
    let opt = RenderOptions::default();
    let (sa, sb) = (a.to_splats(), b.to_splats());
    texturize::evaluation_cameras(a.thickness, 128)
        .into_iter()
        .map(|(_, cam)| {
            let fa = render::render(&render::shaded(&sa, a.appearance.light().unwrap(), &cam).unwrap(), &cam, &opt);
            let fb = render::render(&render::shaded(&sb, b.appearance.light().unwrap(), &cam).unwrap(), &cam, &opt);
            psnr(&fa.rgb, &fb.rgb)
        })
        .collect()
}

#[test]
fn synthetic_materials_are_recovered_and_relit() {
    let gt = ground_truth();
    // L1: a sun and a sky, scaled so its largest irradiance is 1 (the decomposition's convention).
    let d1 = Vec3::new(0.4, 0.2, 0.9).normalize();
    let l1 = shading::add(&shading::sun(d1, Vec3::splat(0.8)), &shading::ambient(Vec3::splat(0.25)));
    let peak = decompose::max_irradiance(&l1);
    let l1 = gtex::Sh { degree: 2, coeffs: l1.coeffs.iter().map(|c| c.map(|v| v / peak)).collect() };
    // The capture: the ground truth shaded under L1, as SH radiance.
    let mut capture = gt.clone();
    let values = match &gt.appearance {
        Appearance::Material(m) => m.values.clone(),
        _ => unreachable!(),
    };
    capture.appearance = Appearance::Sh(shading::relight(&values, &l1, 3));
    let (est, rep) = decompose::decompose(&capture).unwrap();
    let dir = Vec3::from(rep.light_direction.unwrap());
    let angle = dir.dot(d1).clamp(-1.0, 1.0).acos().to_degrees();
    assert!(angle <= 10.0, "light direction {dir} is {angle:.1}° from {d1}");
    // Relit under L2 (another sun, a blue sky) against the ground truth under L2.
    let l2 = shading::add(&shading::sun(Vec3::new(-0.6, 0.3, 0.75), Vec3::splat(0.9)), &shading::ambient(Vec3::new(0.15, 0.2, 0.3)));
    let p = relit_psnr(&with_light(&gt, &l2), &with_light(&est, &l2));
    eprintln!("synthetic: light {angle:.2}° off, relit PSNR {p:?}, residual {:.4}", rep.relative_residual);
    assert!(p.iter().all(|&v| v >= 30.0), "{p:?}");
    // Under its own estimated light it reproduces the capture.
    let own = relit_psnr(&with_light(&gt, &l1), &est);
    assert!(own.iter().all(|&v| v >= 30.0), "{own:?}");
}

#[test]
fn real_captures_decompose() {
    // Rendered under their own estimated light against the capture, ≥ 28 dB on all four views.
    for (name, oblique_min, top_min) in [("lod2_tile_0.ply", 28.0, 28.0), ("lawn_patch_A_15cm.ply", 28.0, 28.0)] {
        let (s, _) = gtex::formats::read_splats(&splat_file(name)).unwrap();
        let mut t = texturize::texturize(&s, &Default::default()).unwrap();
        let sh_scores: Vec<f64> = texturize::evaluate(&t, 256).iter().map(|v| v.psnr).collect();
        let (phong, rep) = decompose::decompose(&t.texture).unwrap();
        assert!(phong.validate().unwrap().is_empty());
        let sh = std::mem::replace(&mut t.texture, phong);
        let scores = texturize::evaluate(&t, 256);
        let against_sh = texturize::against_sh(&sh, &scores);
        eprintln!(
            "{name}: relit {:?} (SH texture {sh_scores:?}), against SH {against_sh:?}, light {:?}, {:.0} Gaussians/s",
            scores.iter().map(|v| (v.name.clone(), v.psnr)).collect::<Vec<_>>(),
            rep.light_direction,
            rep.gaussians as f64 / rep.seconds
        );
        for v in &scores {
            let min = if v.name == "top" { top_min } else { oblique_min };
            assert!(v.psnr >= min, "{name} {}: {:.2} dB", v.name, v.psnr);
        }
    }
}

/// Texturizes lawn A with Phong appearance into `dir` through the binary.
fn phong_lawn(dir: &std::path::Path) -> std::path::PathBuf {
    let p = dir.join("lawn.gtex.exr");
    let o = gtex()
        .arg("texturize")
        .arg(splat_file("lawn_patch_A_15cm.ply"))
        .arg("-o")
        .arg(&p)
        .args(["--appearance", "phong", "--no-eval", "-q"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    p
}

#[test]
fn a_sun_from_above_darkens_the_belly() {
    let dir = tempfile::tempdir().unwrap();
    let tex = phong_lawn(dir.path());
    let glb = dir.path().join("spot.glb");
    let o = bake_on_spot(&tex, &glb).args(["--light", "sun:0,1,0", "-q"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The SH DC as a client reads it, and each Gaussian's surface normal: its nearest triangle's.
    let (s, _) = gtex::formats::read_splats(&glb).unwrap();
    let (m, _) = gtex::mesh::load(&data().join("meshes/spot.obj")).unwrap();
    let tris: Vec<rstar::primitives::GeomWithData<[f64; 3], glam::DVec3>> = m
        .triangles
        .iter()
        .map(|t| {
            let v = t.map(|i| m.positions[i as usize]);
            let c = (v[0] + v[1] + v[2]) / 3.0;
            rstar::primitives::GeomWithData::new(c.to_array(), (v[1] - v[0]).cross(v[2] - v[0]).normalize())
        })
        .collect();
    let tree = rstar::RTree::bulk_load(tris);
    let (mut up, mut down) = ((0.0, 0usize), (0.0, 0usize));
    for (i, p) in s.positions.iter().enumerate() {
        let n = tree.nearest_neighbor(p.as_dvec3().to_array()).unwrap().data;
        let c = s.sh.coeffs[i * s.sh.per_splat()];
        let lum = (0..3).map(|k| (0.5 + 0.282_094_8 * c[k]).max(0.0)).sum::<f32>() as f64 / 3.0;
        if n.y > 0.5 {
            up = (up.0 + lum, up.1 + 1);
        } else if n.y < -0.5 {
            down = (down.0 + lum, down.1 + 1);
        }
    }
    let (lu, ld) = (up.0 / up.1 as f64, down.0 / down.1 as f64);
    eprintln!("spot under sun:0,1,0: mean luminance up {lu:.4} ({}), down {ld:.4} ({}), ratio {:.3}", up.1, down.1, ld / lu);
    assert!(up.1 > 1000 && down.1 > 1000);
    assert!(ld <= 0.5 * lu, "down {ld} against up {lu}");
}

#[test]
fn convert_with_a_light_matches_render_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let tex = phong_lawn(dir.path());
    let ply = dir.path().join("relit.ply");
    let light = ["--light", "sun:0.3,0.2,1,1,0.9,0.8+ambient:0.1,0.1,0.15"];
    let o = gtex().arg("convert").arg(&tex).arg(&ply).args(light).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for cam in ["top", "orbit:30,40"] {
        // `render --light` of the texture (shaded per splat towards the camera) against a plain
        // render of the PLY (its SH radiance, what any client draws).
        let (cj, a, b) = (dir.path().join("c.json"), dir.path().join("a.png"), dir.path().join("b.png"));
        let o = gtex()
            .arg("render")
            .arg(&tex)
            .arg("-o")
            .arg(&a)
            .args(["--width", "256", "--camera", cam])
            .args(light)
            .arg("--print-camera")
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::write(&cj, &o.stdout).unwrap();
        assert!(gtex().arg("render").arg(&ply).arg("-o").arg(&b).arg("--camera-json").arg(&cj).arg("-q").status().unwrap().success());
        let v: serde_json::Value =
            serde_json::from_slice(&gtex().arg("compare").arg(&a).arg(&b).arg("--json").output().unwrap().stdout).unwrap();
        let p = v["psnr"].as_f64().unwrap();
        eprintln!("convert --light against render --light, {cam}: {p:.2} dB");
        // Not exact: the specular term's clamp max(0, S) is not a degree-3 function of the view
        // direction (measured 49.2 dB top, 53.9 dB oblique).
        assert!(p >= 45.0, "{cam}: {p}");
    }
    // The materials travel in the PLY.
    let (s, _) = gtex::formats::read_splats(&ply).unwrap();
    assert!(shading::phong_columns(&s).is_some());
}

#[test]
fn bad_lights_fail_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let tex = phong_lawn(dir.path());
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let five = write("five.json", r#"{"coeffs": [[1,1,1],[0,0,0],[0,0,0],[0,0,0],[0,0,0]]}"#);
    let nan = write("nan.json", r#"{"coeffs": [[1,1,1],[0,0,0],[0,0,0],[0,0,0]], "x": 1}"#);
    let negative = write("negative.json", r#"{"coeffs": [[-1,1,1]]}"#);
    let env = write("env.hdr", "not an image");
    let cases: Vec<(String, &str)> = vec![
        (format!("sh:{}", five.display()), "5 SH coefficients"),
        (format!("sh:{}", nan.display()), "nan.json"),
        (format!("sh:{}", negative.display()), "negative"),
        (format!("env:{}", env.display()), "env.hdr"),
        (format!("env:{}", dir.path().join("missing.exr").display()), "missing.exr"),
        ("sun:0,0,0".into(), "direction is zero"),
        ("sun:1,1,1,nan,1,1".into(), "finite"),
        ("spot:1,2,3".into(), "unknown light kind"),
    ];
    for (spec, expect) in cases {
        for verb in ["render", "convert", "bake"] {
            let mut c = match verb {
                "render" => {
                    let mut c = gtex();
                    c.arg("render").arg(&tex).arg("-o").arg(out.join("r.png"));
                    c
                }
                "convert" => {
                    let mut c = gtex();
                    c.arg("convert").arg(&tex).arg(out.join("c.ply"));
                    c
                }
                _ => bake_on_spot(&tex, &out.join("b.glb")),
            };
            let o = c.arg("--light").arg(&spec).output().unwrap();
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(1), "{verb} {spec}: {err}");
            assert_eq!(err.trim_end().lines().count(), 1, "{verb} {spec}: not one line: {err}");
            assert!(err.contains(expect) && !err.contains("panicked"), "{verb} {spec}: {err}");
        }
    }
    // A NaN coefficient in a file (JSON has no NaN; a huge exponent overflows to infinity).
    let inf = write("inf.json", r#"{"coeffs": [[1e999,1,1]]}"#);
    let o = gtex()
        .arg("render")
        .arg(&tex)
        .arg("-o")
        .arg(out.join("r.png"))
        .arg("--light")
        .arg(format!("sh:{}", inf.display()))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("inf.json"), "{err}");
    // An SH texture cannot be relit.
    let o = gtex().arg("render").arg(sample_texture()).arg("-o").arg(out.join("r.png")).args(["--light", "sun:0,0,1"]).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0, "no output");
}

#[test]
fn info_reports_appearance_and_light() {
    let dir = tempfile::tempdir().unwrap();
    let tex = phong_lawn(dir.path());
    let v: serde_json::Value = serde_json::from_slice(&gtex().arg("info").arg(&tex).arg("--json").output().unwrap().stdout).unwrap();
    assert_eq!(v["appearance"], "phong");
    assert_eq!(v["light"]["coeffs"].as_array().unwrap().len(), 9);
    let v: serde_json::Value =
        serde_json::from_slice(&gtex().arg("info").arg(sample_texture()).arg("--json").output().unwrap().stdout).unwrap();
    assert_eq!(v["appearance"], "sh");
    assert!(v["light"].is_null());
    // The f32 round trip keeps materials and light bit-exact.
    let t = gtex::formats::read_texture(&tex).unwrap();
    let back = dir.path().join("back.gtex.exr");
    gtex::formats::write_texture(&back, &t, gtex::formats::gtex_exr::Precision::F32).unwrap();
    assert_eq!(gtex::formats::read_texture(&back).unwrap(), t);
}
