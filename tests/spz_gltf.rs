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
        // A sixth of the float GLB or less where there are higher SH bands to shrink; an SH-0
        // capture's float splat is 72 bytes and SPZ's fixed 20 bytes gzip to about 15.
        let least = if s.sh.degree > 0 { 6.0 } else { 4.5 };
        assert!(fs as f64 >= least * cs as f64, "{name}: float {fs} B, spz {cs} B");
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

/// The lawn capture (texturized with the defaults) baked on spot, float and `--compress spz`: the
/// SPZ file, splats and exemplar both SPZ payloads, is a sixth of the float one or less.
#[test]
fn a_bake_keeps_its_mesh_and_texture_with_spz_splats() {
    let dir = tempfile::tempdir().unwrap();
    let (float, spz) = (dir.path().join("f.glb"), dir.path().join("s.glb"));
    let lawn = splat_file("lawn_patch_A_15cm.ply");
    assert!(bake_on_spot(&lawn, &float).args(["-q", "--seed", "2"]).status().unwrap().success());
    assert!(bake_on_spot(&lawn, &spz).args(["-q", "--seed", "2", "--compress", "spz"]).status().unwrap().success());
    assert!(gtex().arg("validate").arg(&spz).arg("-q").status().unwrap().success());
    let d = diff_json(&float, &spz);
    assert!(d["psnr_min"].as_f64().unwrap() >= 30.0 && d["count_a"] == d["count_b"], "{d}");
    let (doc, _) = chunks(&spz);
    assert!(doc["extensions"]["GTEX_gaussian_texture"].is_object());
    assert_eq!(doc["meshes"].as_array().unwrap().len(), 2, "the base mesh stays");
    let (fs, cs) = (std::fs::metadata(&float).unwrap().len(), std::fs::metadata(&spz).unwrap().len());
    assert!(cs * 6 < fs, "{cs} against {fs}");
    eprintln!("spot bake: float {fs} B, spz {cs} B ({:.2}×), worst view {:.1} dB", fs as f64 / cs as f64, d["psnr_min"]);
    // The exemplar travels as an SPZ payload: the same occupied texels, each within SPZ's steps
    // (offsets to 1/4096 texel, opacity to 1/255, log-scales to 1/16).
    let exemplar = |p: &Path| gtex::formats::gltf::read_texture_extension(&std::fs::read(p).unwrap()).unwrap().unwrap().texture;
    let (a, b) = (exemplar(&float), exemplar(&spz));
    assert_eq!((a.layers, a.height, a.width), (b.layers, b.height, b.width));
    let w = a.width as f32;
    for i in 0..a.texel_count() {
        assert!(
            if a.opacities[i] > 0.5 / 255.0 { b.opacities[i] > 0.0 } else { a.opacities[i] > 0.0 || b.opacities[i] == 0.0 },
            "texel {i}"
        );
        if a.opacities[i] > 0.0 {
            assert!((a.opacities[i] - b.opacities[i]).abs() <= 0.5 / 255.0 + 1e-6);
            assert!((a.offsets[i] - b.offsets[i]).abs().max_element() * w <= 0.5 / 4096.0 + 1e-6, "texel {i}");
            let ls = (a.scales[i] / b.scales[i]).to_array().map(|r| r.ln().abs());
            assert!(ls.iter().all(|&d| d <= 1.0 / 32.0 + 1e-4) || a.scales[i].min_element() * w < 5e-5, "texel {i}: {ls:?}");
        }
    }
    let (doc, _) = chunks(&spz);
    let x = &doc["extensions"]["GTEX_gaussian_texture"]["exemplar"];
    assert!(x["spz"].is_u64() && x.get("offsets").is_none() && x["occupied"].is_u64(), "{x}");
    // Re-synthesizing from the compressed exemplar (what a runtime does) makes the same number of
    // Gaussians and the same look within SPZ's loss, though close synthesis choices may fall the
    // other way.
    let live = gtex::pipeline::read_live(&spz).unwrap();
    let (again, _) = gtex::bake::bake(&live.mesh, &b, &live.bake_options()).unwrap();
    let (baked, _) = gtex::formats::read_splats(&float).unwrap();
    let n = baked.len() as f64;
    assert!((again.len() as f64 - n).abs() < 0.01 * n, "{} against {n}", again.len());
    let r = gtex::pipeline::diff::diff(&baked, &again, &gtex::pipeline::diff::DiffOptions { unordered: true, render_size: 256 });
    eprintln!("re-synthesized from the SPZ exemplar: {} Gaussians, worst view {:.1} dB", again.len(), r.psnr_min.unwrap());
    assert!(r.psnr_min.unwrap() >= 30.0, "{:?}", r.psnr_min);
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

/// gtex's SPZ files against PlayCanvas splat-transform's on every capture in `../shared/data`:
/// no larger than 1.15× (version 3, one gzip stream, what glTF's SPZ payload is) and 1.05×
/// (version 4, ZSTD streams, what splat-transform writes), at an equal or better worst-view PSNR
/// against the capture.
///
/// How the numbers were obtained: `npx @playcanvas/splat-transform@3.7.0 -w IN OUT.spz` (SPZ
/// version 4 through Niantic's SPZ library in WASM, its default 5 and 4 bits for SH degree 1 and
/// degrees 2–3), then the byte size of OUT.spz and `gtex diff IN OUT.spz --json`'s `psnr_min`.
#[test]
fn gtex_spz_is_as_small_as_splat_transforms_at_equal_psnr() {
    const SPLAT_TRANSFORM: &[(&str, u64, f64)] = &[
        ("biker.spz", 2_242_939, 100.0),
        ("flowers_scene_lod3_sog2ply.ply", 528_955, 40.93),
        ("guitar.compressed.ply", 1_411_225, 61.28),
        ("lawn_patch_A_15cm.ply", 465_998, 36.91),
        ("lawn_patch_D_8cm.ply", 241_692, 34.71),
        ("lawn_patch_E_10cm.ply", 255_692, 34.55),
        ("lawn_patch_F_12cm.ply", 409_238, 36.89),
        ("lawn_patch_G_18cm.ply", 753_468, 38.21),
        ("lawn_patch_tiny_5cm.ply", 49_580, 32.37),
        ("lod2_tile_0.ply", 112_461, 40.74),
        ("lod4_tile_0.ply", 8_415, 38.71),
        ("lod5_tile_0.ply", 2_181, 37.19),
    ];
    let dir = tempfile::tempdir().unwrap();
    let mut lines = Vec::new();
    for (name, st_bytes, st_psnr) in SPLAT_TRANSFORM {
        let input = splat_file(name);
        let mut sizes = Vec::new();
        for (version, limit) in [("3", 1.15), ("4", 1.05)] {
            let out = dir.path().join(format!("{name}.v{version}.spz"));
            convert(&input, &out, &["--spz-version", version]);
            let bytes = std::fs::metadata(&out).unwrap().len();
            assert!(bytes as f64 <= limit * *st_bytes as f64, "{name} v{version}: {bytes} B against splat-transform's {st_bytes} B");
            let psnr = diff_json(&input, &out)["psnr_min"].as_f64().unwrap();
            assert!(psnr >= st_psnr - 0.005, "{name} v{version}: {psnr} dB against splat-transform's {st_psnr} dB");
            sizes.push(format!("v{version} {:.3}× at {psnr:.2} dB", bytes as f64 / *st_bytes as f64));
        }
        lines.push(format!("{name}: {} (splat-transform {st_psnr} dB)", sizes.join(", ")));
    }
    eprintln!("{}", lines.join("\n"));
}

/// `--spz-sh-bits`: all 8 bits keep the SH to half a byte step and cost bytes; the option is
/// refused where no SPZ is written.
#[test]
fn spz_sh_bits_trade_size_for_accuracy() {
    let dir = tempfile::tempdir().unwrap();
    let cap = splat_file("lawn_patch_A_15cm.ply");
    let (coarse, full) = (dir.path().join("c.spz"), dir.path().join("f.spz"));
    convert(&cap, &coarse, &[]);
    convert(&cap, &full, &["--spz-sh-bits", "8"]);
    let (dc, df) = (diff_json(&cap, &coarse), diff_json(&cap, &full));
    assert!(df["sh"]["rms"].as_f64().unwrap() < dc["sh"]["rms"].as_f64().unwrap() / 4.0, "{dc} {df}");
    assert!(df["psnr_min"].as_f64().unwrap() > dc["psnr_min"].as_f64().unwrap());
    let (cs, fs) = (std::fs::metadata(&coarse).unwrap().len(), std::fs::metadata(&full).unwrap().len());
    assert!(cs * 5 < fs * 4, "5,4 bits: {cs} B, 8 bits: {fs} B");
    for (out, bits, part) in [("x.ply", "8", "--spz-sh-bits does not apply"), ("y.spz", "9", "1 to 8"), ("z.spz", "4,0", "1 to 8")] {
        let o = gtex().arg("convert").arg(&cap).arg(dir.path().join(out)).args(["--spz-sh-bits", bits]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.lines().count() == 1 && err.contains(part), "{err}");
        assert!(!dir.path().join(out).exists());
    }
}
