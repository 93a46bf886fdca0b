//! The binary's own surface: the demo, help, and the committed samples.

mod common;
use common::*;
use gtex::formats;

#[test]
fn demo_runs_on_a_fresh_folder() {
    let dir = tempfile::tempdir().unwrap();
    let samples = dir.path().join("samples");
    let out = dir.path().join("out");
    let res = gtex().args(["demo", "--samples"]).arg(&samples).arg("--out").arg(&out).output().unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let stdout = String::from_utf8_lossy(&res.stdout);
    assert!(stdout.contains("\"count\": 4000") && stdout.contains("\"kind\": \"texture\""), "{stdout}");
    let (patch, _) = formats::read_splats(&out.join("grass_patch.ply")).unwrap();
    assert_eq!(patch.len(), 4000);
    let (tex_patch, _) = formats::read_splats(&out.join("grass_texture_patch.ply")).unwrap();
    let tex = formats::read_texture(&samples.join("grass_texture.gtex.exr")).unwrap();
    assert_eq!(tex_patch.len(), tex.opacities.iter().filter(|&&o| o > 0.0).count());
}

#[test]
fn committed_samples_are_what_gtex_generates() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples");
    let (patch, _) = formats::read_splats(&root.join("grass_patch.ply")).unwrap();
    let fresh = gtex::samples::grass_patch(1, 800, 0.1);
    assert_eq!(patch.positions, fresh.positions);
    assert_eq!(patch.sh, fresh.sh);
    let tex = formats::read_texture(&root.join("grass_texture.gtex.exr")).unwrap();
    assert!(tex == gtex::samples::grass_texture(1, 64), "samples/grass_texture.gtex.exr is stale: rerun `gtex demo` after deleting it");
}

#[test]
fn help_lists_every_verb_with_examples() {
    let res = gtex().arg("--help").output().unwrap();
    let text = String::from_utf8_lossy(&res.stdout);
    for verb in ["info", "convert", "demo", "Examples"] {
        assert!(text.contains(verb), "--help lacks {verb}: {text}");
    }
    for verb in ["info", "convert", "demo"] {
        let res = gtex().args([verb, "--help"]).output().unwrap();
        assert!(res.status.success());
        assert!(String::from_utf8_lossy(&res.stdout).contains("Example"), "{verb} --help has no example");
    }
}

#[test]
fn texture_info_reports_dimensions_and_invariants() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples");
    let res = gtex().args(["info", "--json"]).arg(root.join("grass_texture.gtex.exr")).output().unwrap();
    assert!(res.status.success());
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    assert_eq!(v["kind"], "texture");
    assert_eq!((v["layers"].as_u64(), v["height"].as_u64(), v["width"].as_u64()), (Some(2), Some(64), Some(64)));
    assert_eq!(v["count"], 2 * 64 * 64);
    assert_eq!(v["sh_degree"], 0);
    assert_eq!(v["violations"]["offset_outside_cube"], 0);
    assert_eq!(v["violations"]["scale_over_limit"], 0);
}

#[test]
fn texture_converts_to_texture_losslessly_and_to_half() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples");
    let src = root.join("grass_texture.gtex.exr");
    let dir = tempfile::tempdir().unwrap();
    let (full, half) = (dir.path().join("a.gtex.exr"), dir.path().join("h.gtex.exr"));
    assert!(gtex().arg("convert").arg(&src).arg(&full).status().unwrap().success());
    assert!(gtex().arg("convert").arg(&src).arg(&half).arg("--half").status().unwrap().success());
    let (a, b, h) = (formats::read_texture(&src).unwrap(), formats::read_texture(&full).unwrap(), formats::read_texture(&half).unwrap());
    assert!(a == b, "f32 texture → texture must be bit-identical");
    let max_err = a.offsets.iter().zip(&h.offsets).map(|(x, y)| (*x - *y).abs().max_element()).fold(0.0f32, f32::max);
    assert!(max_err < 1e-5, "{max_err}");
    assert!(std::fs::metadata(&half).unwrap().len() < std::fs::metadata(&full).unwrap().len());
    // A capture cannot become a texture by conversion.
    let res = gtex().arg("convert").arg(splat_file("lod5_tile_0.ply")).arg(dir.path().join("x.gtex.exr")).output().unwrap();
    assert_eq!(res.status.code(), Some(1));
    assert!(!dir.path().join("x.gtex.exr").exists());
}

#[test]
fn convert_subsamples_and_drops_sh_bands_for_any_output() {
    let dir = tempfile::tempdir().unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples");
    let (full, _) = formats::read_splats(&root.join("grass_patch.ply")).unwrap();
    let out = dir.path().join("sub.ply");
    let res = gtex()
        .arg("convert")
        .arg(root.join("grass_patch.ply"))
        .arg(&out)
        .args(["--max-splats", "100", "--sh-degree", "0", "-q"])
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let (sub, _) = formats::read_splats(&out).unwrap();
    assert_eq!(sub.len(), 100);
    assert_eq!(sub.sh.degree, 0);
    for k in 0..100 {
        let i = k * full.len() / 100;
        assert_eq!(sub.positions[k], full.positions[i]);
        assert_eq!(sub.sh.of(k)[0], full.sh.of(i)[0]);
    }
    // More than there are: all of them, unchanged.
    let res = gtex().arg("convert").arg(root.join("grass_patch.ply")).arg(&out).args(["--max-splats", "1000000", "-q"]).output().unwrap();
    assert!(res.status.success());
    assert_eq!(formats::read_splats(&out).unwrap().0, full);
}

#[test]
fn progress_lines_protocol() {
    let dir = tempfile::tempdir().unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("samples");
    let mesh = dir.path().join("quad.obj");
    std::fs::write(&mesh, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nf 1/1 2/2 3/3 4/4\n").unwrap();
    let out = dir.path().join("bake.ply");
    let res = gtex()
        .args(["--progress-lines", "bake", "--texture"])
        .arg(root.join("grass_texture.gtex.exr"))
        .arg("--mesh")
        .arg(&mesh)
        .arg("-o")
        .arg(&out)
        .args(["--texel-size", "0.05", "-q"])
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let err = String::from_utf8_lossy(&res.stderr);
    let lines: Vec<(f64, String)> = err
        .lines()
        .filter_map(|l| l.strip_prefix("gtex-progress "))
        .map(|l| {
            let (f, s) = l.split_once(' ').unwrap();
            (f.parse().unwrap(), s.to_string())
        })
        .collect();
    let stages: Vec<&str> = lines.iter().map(|(_, s)| s.as_str()).collect();
    assert_eq!(stages, ["reading texture", "loading mesh", "unwrapping", "baking", "writing", "done"], "{err}");
    assert!(lines.windows(2).all(|w| w[0].0 <= w[1].0) && lines.last().unwrap().0 == 1.0);
    // A failure is one `gtex-error` line and nothing else on stderr.
    let res = gtex().args(["--progress-lines", "info"]).arg(dir.path().join("missing.ply")).output().unwrap();
    assert!(!res.status.success());
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.starts_with("gtex-error ") && err.contains("missing.ply"), "{err}");
}
