//! `gtex bench report --quick`: every stage measured on real data, the files written, and the
//! numbers in them the ones each stage must give (times are not asserted).

use serde_json::Value;
use std::path::Path;
use std::process::Command;

fn png_size(p: &Path) -> (u32, u32) {
    let b = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert_eq!(&b[1..4], b"PNG", "{}", p.display());
    let be = |o: usize| u32::from_be_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
    (be(16), be(20))
}

fn rows<'a>(r: &'a Value, stage: &str) -> Vec<&'a Value> {
    r["rows"].as_array().unwrap().iter().filter(|x| x["stage"] == stage).collect()
}

fn f(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"))
}

#[test]
fn quick_report_measures_every_stage() {
    let out = tempfile::tempdir().unwrap();
    let o =
        Command::new(env!("CARGO_BIN_EXE_gtex")).args(["bench", "report", "--quick", "--json", "--out"]).arg(out.path()).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: Value = serde_json::from_slice(&o.stdout).unwrap();
    // The same rows as the file.
    let file: Value = serde_json::from_slice(&std::fs::read(out.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(file["rows"].as_array().unwrap().len(), r["rows"].as_array().unwrap().len());
    for name in ["psnr_bytes.png", "psnr_time.png", "synthesis.png"] {
        assert_eq!(png_size(&out.path().join(name)), (720, 480), "{name}");
    }

    // Texturize: res {32, auto} × layers {2, auto} of the tiny lawn, against the capture.
    let tex = rows(&r, "texturize");
    assert_eq!(tex.len(), 4);
    for t in &tex {
        let p = f(t, "psnr_min");
        assert!(p > 12.0 && p < 100.0, "{t}");
        assert!(t["bytes"].as_u64().unwrap() > 0 && t["gaussians"].as_u64().unwrap() > 0, "{t}");
    }
    let auto = tex
        .iter()
        .find(|t| t["setting"].as_str().unwrap().ends_with("(auto)") && t["setting"].as_str().unwrap().contains("(auto) x"))
        .unwrap();
    let two = tex.iter().find(|t| t["setting"] == "res 32 x layers 2").unwrap();
    // The defaults are the ≥ 30 dB setting; two layers lose the grass's depth.
    assert!(f(auto, "psnr_min") >= 30.0, "{auto}");
    assert!(f(auto, "psnr_min") > f(two, "psnr_min") + 5.0);

    // Synthesis: plain tiling repeats, the paper's method does not.
    let syn = rows(&r, "synthesis");
    assert_eq!(syn.len(), 2);
    let rep = |m: &str| f(&syn.iter().find(|s| s["setting"] == m).unwrap()["metrics"], "repetition");
    assert!(rep("repeat") > 0.99, "{}", rep("repeat"));
    assert!(rep("full") < 0.2, "{}", rep("full"));

    // Bake on bunny_2k: texel 2× and 1× the default (cost only: another texel size is another
    // scale of the texture), level 1 against level 0.
    let bake = rows(&r, "bake");
    assert_eq!(bake.len(), 3);
    let g = |k: usize| bake[k]["gaussians"].as_f64().unwrap();
    assert!(bake[1]["setting"].as_str().unwrap().contains("(1x default)"));
    assert!(bake[0]["psnr_min"].is_null() && bake[1]["psnr_min"].is_null());
    let lod = f(bake[2], "psnr_min");
    assert!(lod > 15.0 && lod < 60.0, "{}", bake[2]);
    for k in [0, 2] {
        assert!(bake[k]["bytes"].as_u64() < bake[1]["bytes"].as_u64());
    }
    // Twice the texel size, a quarter of the Gaussians; a level merges blocks of four.
    assert!((0.15..0.35).contains(&(g(0) / g(1))), "{} / {}", g(0), g(1));
    assert!((0.2..0.45).contains(&(g(2) / g(1))), "{} / {}", g(2), g(1));

    // Export of the capture and of the default bake: every encoding at SH degrees 0-2.
    let exp = rows(&r, "export");
    for input in ["lawn_patch_tiny_5cm.ply", "bunny_2k.ply bake"] {
        let e: Vec<&&Value> = exp.iter().filter(|x| x["input"] == input).collect();
        assert_eq!(e.len(), 11, "{input}: float, quantized, spz at d0-2 and spz_full_sh at d1-2");
        let by = |s: &str| *e.iter().find(|x| x["setting"] == s).unwrap_or_else(|| panic!("{input} {s}"));
        let float = by("float d2");
        assert_eq!(f(float, "psnr_min"), 100.0);
        assert!(e.iter().all(|x| x["bytes"].as_u64() <= float["bytes"].as_u64()), "float at full degree is the largest");
        assert!(f(by("quantized d2"), "psnr_min") > 50.0);
        assert!(f(by("spz d2"), "bytes") * 4.0 < f(float, "bytes"));
        assert!(f(by("spz d2"), "psnr_min") > 30.0);
        // Dropping bands costs more than SPZ's quantization on these inputs.
        assert!(f(by("float d0"), "psnr_min") < f(by("spz d2"), "psnr_min"));
    }

    // The Markdown holds every row, under its stage.
    let md = std::fs::read_to_string(out.path().join("report.md")).unwrap();
    for h in ["## Texturize", "## Synthesis", "## Bake", "## Export", "## Plots"] {
        assert!(md.contains(h), "{h}");
    }
    let table_rows = md.lines().filter(|l| l.starts_with("| ") && !l.starts_with("| capture") && !l.starts_with("| method")).count();
    let headers = md.lines().filter(|l| l.starts_with("| mesh |") || l.starts_with("| input |")).count();
    assert_eq!(table_rows - headers, r["rows"].as_array().unwrap().len());
}

#[test]
fn report_refuses_a_missing_capture_with_one_line() {
    let out = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_gtex"))
        .args(["bench", "report", "--quick", "--captures", "no/such.ply", "--out"])
        .arg(out.path().join("r"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(err.contains("no/such.ply"), "{err}");
    assert!(!out.path().join("r").join("report.md").exists());
}
