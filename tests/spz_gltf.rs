//! SPZ inside glTF (`KHR_gaussian_splatting_compression_spz_2`, `--compress spz`): every capture
//! and a bake round-trip through gtex's reader within SPZ's steps, render within 30 dB of the
//! float GLB, validate, and carry the payload in SPZ's RUB frame (glTF turned 180° about +Y).

mod common;
use common::*;
use std::path::Path;

fn convert(input: &Path, out: &Path, extra: &[&str]) {
    let o = gtex().arg("convert").arg(input).arg(out).arg("-q").args(extra).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

fn diff_json(a: &Path, b: &Path) -> serde_json::Value {
    let o = gtex().arg("diff").arg(a).arg(b).arg("--json").output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

/// The JSON and BIN chunks of a GLB.
fn chunks(path: &Path) -> (serde_json::Value, Vec<u8>) {
    let bytes = std::fs::read(path).unwrap();
    let jl = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    (serde_json::from_slice(&bytes[20..20 + jl]).unwrap(), bytes[20 + jl + 8..].to_vec())
}

#[test]
fn every_capture_round_trips_as_spz_in_gltf() {
    let dir = tempfile::tempdir().unwrap();
    let mut lines = Vec::new();
    for (name, count, _) in CAPTURES {
        let (float, spz) = (dir.path().join(format!("{name}.glb")), dir.path().join(format!("{name}.spz.glb")));
        convert(&splat_file(name), &float, &[]);
        convert(&splat_file(name), &spz, &["--compress", "spz"]);
        let (s, _) = gtex::formats::read_splats(&spz).unwrap();
        assert_eq!(s.len(), *count, "{name}");
        assert!(gtex().arg("validate").arg(&spz).arg("-q").status().unwrap().success(), "{name}");
        let d = diff_json(&float, &spz);
        let worst = d["psnr_min"].as_f64().unwrap();
        assert!(worst >= 30.0, "{name}: {worst} dB");
        // Positions to SPZ's 1/4096 step (half a step per axis).
        assert!(d["position"]["max"].as_f64().unwrap() <= 0.5 / 4096.0 * 3f64.sqrt() + 1e-7, "{name}: {}", d["position"]);
        let (fs, cs) = (std::fs::metadata(&float).unwrap().len(), std::fs::metadata(&spz).unwrap().len());
        lines.push(format!("{name}: float {fs} B, spz {cs} B ({:.2}×), worst view {worst:.1} dB", fs as f64 / cs as f64));
        // The document: both extensions used and required, data-less accessors with the payload's count.
        let (doc, bin) = chunks(&spz);
        let ext = "KHR_gaussian_splatting_compression_spz_2";
        for key in ["extensionsUsed", "extensionsRequired"] {
            assert!(doc[key].as_array().unwrap().iter().any(|e| e == ext), "{key}");
        }
        let prim = &doc["meshes"][0]["primitives"][0];
        let pos = &doc["accessors"][prim["attributes"]["POSITION"].as_u64().unwrap() as usize];
        assert!(pos.get("bufferView").is_none() && pos["count"] == *count && pos["min"].is_array());
        // The payload is an SPZ file (gzip, version 3) in SPZ's frame: x and z turned.
        let view =
            &doc["bufferViews"][prim["extensions"]["KHR_gaussian_splatting"]["extensions"][ext]["bufferView"].as_u64().unwrap() as usize];
        let off = view["byteOffset"].as_u64().unwrap() as usize;
        let payload = &bin[off..off + view["byteLength"].as_u64().unwrap() as usize];
        assert_eq!(&payload[..2], &[0x1f, 0x8b]);
        let raw = dir.path().join(format!("{name}.payload.spz"));
        std::fs::write(&raw, payload).unwrap();
        let (p, _) = gtex::formats::read_splats(&raw).unwrap();
        for i in (0..s.len()).step_by(997) {
            let (a, b) = (s.positions[i], p.positions[i]);
            assert_eq!((a.x, a.y, a.z), (-b.x, b.y, -b.z), "{name} splat {i}");
        }
    }
    eprintln!("{}", lines.join("\n"));
}

#[test]
fn a_bake_keeps_its_mesh_and_texture_with_spz_splats() {
    let dir = tempfile::tempdir().unwrap();
    let (float, spz) = (dir.path().join("f.glb"), dir.path().join("s.glb"));
    assert!(bake_on_spot(&sample_texture(), &float).args(["-q", "--seed", "2"]).status().unwrap().success());
    assert!(bake_on_spot(&sample_texture(), &spz).args(["-q", "--seed", "2", "--compress", "spz"]).status().unwrap().success());
    assert!(gtex().arg("validate").arg(&spz).arg("-q").status().unwrap().success());
    let d = diff_json(&float, &spz);
    assert!(d["psnr_min"].as_f64().unwrap() >= 30.0 && d["count_a"] == d["count_b"], "{d}");
    let (doc, _) = chunks(&spz);
    assert!(doc["extensions"]["GTEX_gaussian_texture"].is_object());
    assert_eq!(doc["meshes"].as_array().unwrap().len(), 2, "the base mesh stays");
    let (fs, cs) = (std::fs::metadata(&float).unwrap().len(), std::fs::metadata(&spz).unwrap().len());
    assert!(cs * 4 < fs, "{cs} against {fs}");
    eprintln!("spot bake: float {fs} B, spz {cs} B ({:.2}×), worst view {:.1} dB", fs as f64 / cs as f64, d["psnr_min"]);
    // SPZ is for glTF outputs here; and quantization is the other encoding.
    for (out, extra, part) in [("x.ply", vec![], "non-glTF"), ("x.glb", vec!["--quantize"], "two encodings")] {
        let mut c = gtex();
        c.arg("convert").arg(splat_file("lawn_patch_tiny_5cm.ply")).arg(dir.path().join(out)).args(["--compress", "spz"]).args(&extra);
        let o = c.output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.lines().count() == 1 && err.contains(part), "{err}");
        assert!(!dir.path().join(out).exists());
    }
}
