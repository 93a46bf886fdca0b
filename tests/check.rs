//! `gtex diff` and `gtex validate`, the checks for other projects' CI: a capture against its own
//! float GLB is 0 errors and exit 0, against its SPZ export errors and exit 1 under --min-psnr 60;
//! reordered splats match by position; every GLB gtex writes validates, and a GLB with a
//! non-unit rotation and a negative scale gets one line for each.

mod common;
use common::*;
use std::path::Path;

fn run(args: &[&std::ffi::OsStr]) -> (Option<i32>, String, String) {
    let o = gtex().args(args).output().unwrap();
    (o.status.code(), String::from_utf8_lossy(&o.stdout).into(), String::from_utf8_lossy(&o.stderr).into())
}

fn os<P: AsRef<std::ffi::OsStr> + ?Sized>(p: &P) -> &std::ffi::OsStr {
    p.as_ref()
}

#[test]
fn diff_of_a_capture_against_its_exports() {
    let dir = tempfile::tempdir().unwrap();
    let cap = splat_file("lawn_patch_A_15cm.ply");
    let (glb, spz) = (dir.path().join("a.glb"), dir.path().join("a.spz"));
    for out in [&glb, &spz] {
        assert!(gtex().arg("convert").arg(&cap).arg(out).arg("-q").status().unwrap().success());
    }
    let (code, out, err) =
        run(&[os("diff"), os(&cap), os(&glb), os("--json"), os("--min-psnr"), os("60"), os("--max-position-error"), os("0")]);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    for k in ["position", "covariance", "opacity", "color", "sh"] {
        assert_eq!(v[k]["max"], 0.0, "{k}: {v}");
    }
    assert_eq!(v["matched"], 22_633);
    assert!(v["psnr"].as_array().unwrap().iter().all(|p| p == 100.0), "{v}");
    assert_eq!(v["pass"], true);
    // The SPZ export is lossy: errors reported, and a 60 dB floor fails with one line.
    let (code, out, err) = run(&[os("diff"), os(&cap), os(&spz), os("--json"), os("--min-psnr"), os("60")]);
    assert_eq!(code, Some(1));
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("a.spz") && err.contains("psnr"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["position"]["max"].as_f64().unwrap() > 0.0 && v["pass"] == false, "{v}");
    let worst = v["psnr_min"].as_f64().unwrap();
    assert!((30.0..60.0).contains(&worst), "{worst}");
}

#[test]
fn unordered_diff_matches_by_position() {
    let dir = tempfile::tempdir().unwrap();
    let cap = splat_file("lawn_patch_tiny_5cm.ply");
    let (s, _) = gtex::formats::read_splats(&cap).unwrap();
    let rev: Vec<usize> = (0..s.len()).rev().collect();
    let out = dir.path().join("rev.ply");
    gtex::formats::write_splats(&out, &s.select(&rev), &Default::default()).unwrap();
    let (code, _, _) = run(&[os("diff"), os(&cap), os(&out), os("--max-position-error"), os("1e-3")]);
    assert_eq!(code, Some(1), "by order the reversed file differs");
    let (code, out, err) = run(&[os("diff"), os(&cap), os(&out), os("--unordered"), os("--json"), os("--max-position-error"), os("0")]);
    assert_eq!(code, Some(0), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["matching"], "nearest");
    assert_eq!(v["color"]["max"], 0.0);
}

/// Scales the rotation of splat `ri` by 2 and negates the first scale of splat `si`, in place.
fn break_glb(path: &Path, ri: usize, si: usize) {
    let mut bytes = std::fs::read(path).unwrap();
    let json_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let doc: serde_json::Value = serde_json::from_slice(&bytes[20..20 + json_len]).unwrap();
    let bin = 20 + json_len + 8;
    let attrs = &doc["meshes"][0]["primitives"][0]["attributes"];
    let offset = |name: &str| {
        let acc = &doc["accessors"][attrs[name].as_u64().unwrap() as usize];
        assert_eq!(acc["componentType"], 5126);
        let view = &doc["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
        bin + view["byteOffset"].as_u64().unwrap_or(0) as usize + acc["byteOffset"].as_u64().unwrap_or(0) as usize
    };
    let f = |b: &[u8]| f32::from_le_bytes(b.try_into().unwrap());
    let r = offset("KHR_gaussian_splatting:ROTATION") + 16 * ri;
    for k in 0..4 {
        let v = f(&bytes[r + 4 * k..r + 4 * k + 4]) * 2.0;
        bytes[r + 4 * k..r + 4 * k + 4].copy_from_slice(&v.to_le_bytes());
    }
    let s = offset("KHR_gaussian_splatting:SCALE") + 12 * si;
    let v = -f(&bytes[s..s + 4]);
    bytes[s..s + 4].copy_from_slice(&v.to_le_bytes());
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn validate_passes_what_gtex_writes_and_flags_broken_values() {
    let dir = tempfile::tempdir().unwrap();
    let mut written = Vec::new();
    for (name, _, _) in CAPTURES {
        for (tag, extra) in [("float", None), ("quantized", Some("--quantize"))] {
            let out = dir.path().join(format!("{name}.{tag}.glb"));
            let mut c = gtex();
            c.arg("convert").arg(splat_file(name)).arg(&out).arg("-q").args(extra);
            assert!(c.status().unwrap().success());
            written.push(out);
        }
    }
    let gltf = dir.path().join("tiny.gltf");
    assert!(gtex().arg("convert").arg(splat_file("lawn_patch_tiny_5cm.ply")).arg(&gltf).arg("-q").status().unwrap().success());
    written.push(gltf);
    for (tag, extra) in [("bake", vec![]), ("bound", vec!["--bind"])] {
        let out = dir.path().join(format!("{tag}.glb"));
        let mut c = bake_on_spot(&sample_texture(), &out);
        c.args(["--texel-size", "0.03", "-q"]).args(extra);
        assert!(c.status().unwrap().success());
        written.push(out);
    }
    for f in &written {
        let (code, out, err) = run(&[os("validate"), os(f)]);
        assert_eq!(code, Some(0), "{}: {out}{err}", f.display());
        assert!(out.is_empty() && err.contains("valid ("), "{out}{err}");
    }
    let broken = dir.path().join("broken.glb");
    std::fs::copy(dir.path().join("lawn_patch_tiny_5cm.ply.float.glb"), &broken).unwrap();
    break_glb(&broken, 3, 5);
    let (code, out, err) = run(&[os("validate"), os(&broken)]);
    assert_eq!(code, Some(1));
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert!(lines.iter().any(|l| l.contains("rotation-unit") && l.contains("1 of 2285 splats") && l.contains("splat 3")), "{out}");
    assert!(lines.iter().any(|l| l.contains("scale-positive") && l.contains("1 of 2285 splats") && l.contains("splat 5")), "{out}");
    assert!(lines.iter().all(|l| l.starts_with(&broken.display().to_string())), "{out}");
    assert_eq!(err.lines().count(), 1, "{err}");
    // JSON for tools; and a file that is not glTF is one error line.
    let (_, out, _) = run(&[os("validate"), os(&broken), os("--json")]);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["valid"], false);
    assert_eq!(v["violations"].as_array().unwrap().len(), 2);
    let (code, _, err) = run(&[os("validate"), os(&splat_file("lawn_patch_tiny_5cm.ply"))]);
    assert_eq!(code, Some(1));
    assert!(err.lines().count() == 1 && err.contains("validate checks glTF"), "{err}");
}

#[test]
fn max_loss_db_picks_the_smallest_encoding_that_holds() {
    let dir = tempfile::tempdir().unwrap();
    let cap = splat_file("lawn_patch_A_15cm.ply");
    let float = dir.path().join("float.glb");
    assert!(gtex().arg("convert").arg(&cap).arg(&float).arg("-q").status().unwrap().success());
    for (db, expect) in [(30.0, "spz"), (99.0, "float")] {
        let out = dir.path().join(format!("{db}.glb"));
        let (code, stdout, err) = run(&[os("convert"), os(&cap), os(&out), os("--json"), os("--max-loss-db"), os(&db.to_string())]);
        assert_eq!(code, Some(0), "{err}");
        let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
        let e = &v["encoding"];
        assert_eq!(e["chosen"]["encoding"], expect, "{e}");
        // Every smaller encoding measured below the floor; the written file is the one measured.
        let chosen = e["chosen"]["bytes"].as_u64().unwrap();
        assert_eq!(std::fs::metadata(&out).unwrap().len(), chosen);
        let tried = e["tried"].as_array().unwrap();
        assert_eq!(tried.len(), 11, "4 encodings × SH degrees 0–2, less SPZ with all SH bits at degree 0 (no higher bands)");
        assert!(tried.iter().filter(|t| t["bytes"].as_u64().unwrap() < chosen).all(|t| t["psnr_min"].as_f64().unwrap() < db), "{e}");
        let (code, d, _) = run(&[os("diff"), os(&float), os(&out), os("--json"), os("--min-psnr"), os(&db.to_string())]);
        assert_eq!(code, Some(0), "{d}");
    }
    let (code, _, err) = run(&[os("convert"), os(&cap), os(&dir.path().join("x.ply")), os("--max-loss-db"), os("30")]);
    assert!(code == Some(1) && err.contains("--max-loss-db"), "{err}");
}

#[test]
fn a_bake_with_max_loss_db_holds_its_floor() {
    let dir = tempfile::tempdir().unwrap();
    let (float, chosen) = (dir.path().join("f.glb"), dir.path().join("c.glb"));
    assert!(bake_on_spot(&sample_texture(), &float).args(["-q", "--texel-size", "0.02"]).status().unwrap().success());
    let o = bake_on_spot(&sample_texture(), &chosen).args(["--json", "--texel-size", "0.02", "--max-loss-db", "40"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let e = &v["encoding"]["chosen"];
    assert!(e["psnr_min"].as_f64().unwrap() >= 40.0, "{e}");
    assert!(std::fs::metadata(&chosen).unwrap().len() < std::fs::metadata(&float).unwrap().len());
    let (code, d, err) = run(&[os("diff"), os(&float), os(&chosen), os("--min-psnr"), os("40")]);
    assert_eq!(code, Some(0), "{d}{err}");
    let (code, _, err) = run(&[
        os("bake"),
        os("--texture"),
        os(&sample_texture()),
        os("--mesh"),
        os(&data().join("meshes/spot.obj")),
        os("-o"),
        os(&dir.path().join("x.glb")),
        os("--max-loss-db"),
        os("40"),
        os("--compress"),
        os("spz"),
    ]);
    assert!(code == Some(1) && err.contains("--max-loss-db 40") && err.lines().count() == 1, "{err}");
}

#[test]
fn diff_counts_a_dropped_sh_band() {
    let dir = tempfile::tempdir().unwrap();
    let cap = splat_file("lawn_patch_tiny_5cm.ply");
    let cut = dir.path().join("cut.glb");
    assert!(gtex().arg("convert").arg(&cap).arg(&cut).args(["--sh-degree", "0", "-q"]).status().unwrap().success());
    let (code, out, _) = run(&[os("diff"), os(&cap), os(&cut), os("--json"), os("--max-sh-error"), os("1e-3")]);
    assert_eq!(code, Some(1));
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert!(v["sh"]["max"].as_f64().unwrap() > 1e-3 && v["sh_degree_b"] == 0, "{v}");
}

#[test]
fn viewer_safe_exports_keep_their_light_in_viewers_that_clamp() {
    let dir = tempfile::tempdir().unwrap();
    for cap in ["lawn_patch_A_15cm.ply", "lod4_tile_0.ply"] {
        let out = dir.path().join(format!("{cap}.glb"));
        let o = gtex().arg("convert").arg(splat_file(cap)).arg(&out).args(["--viewer-safe", "--json"]).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let r = &v["viewer_safe"];
        let (before, after) = (r["psnr_three_before"].as_f64().unwrap(), r["psnr_three_after"].as_f64().unwrap());
        // Measured: lawn A 32.7 → 35.2 dB (7,869 of 22,633 splats above 1), lod4 32.4 → 39.3 dB.
        assert!(r["changed"].as_u64().unwrap() > 100, "{r}");
        assert!(after >= before + 2.0, "{cap}: {r}");
        assert_eq!(r["tried"].as_array().unwrap().len(), 5);
        // What it wrote: every base colour within [0, 1], and a valid file.
        let (s, _) = gtex::formats::read_splats(&out).unwrap();
        let per = s.sh.per_splat();
        let top = (0..s.len()).flat_map(|i| s.sh.coeffs[i * per]).map(gtex::core::convention::dc_to_color).fold(f32::MIN, f32::max);
        assert!(top <= 1.0 + 1e-5, "{cap}: {top}");
        assert!(gtex().arg("validate").arg(&out).arg("-q").status().unwrap().success());
    }
    // A bake: the option is the request's, reported under the same key.
    let glb = dir.path().join("bake.glb");
    let o = bake_on_spot(&sample_texture(), &glb).args(["--json", "--texel-size", "0.05", "--viewer-safe"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["viewer_safe"]["psnr_three_after"].as_f64() >= v["viewer_safe"]["psnr_three_before"].as_f64(), "{v}");
    // Refused where it cannot apply.
    let (code, _, err) = run(&[os("convert"), os(&sample_texture()), os(&dir.path().join("t.gtex.exr")), os("--viewer-safe")]);
    assert!(code == Some(1) && err.contains("--viewer-safe"), "{err}");
}
