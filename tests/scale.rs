//! Textures of any size in bounded memory (issue 16): the packed `.gtex.exr`, synthesis streamed
//! to it, metrics streamed from it, and the level-of-detail bake.

mod common;
use common::*;
use gtex::formats::gtex_exr::{self, Precision};
use gtex::synth::{metrics, SynthParams, Synthesizer};
use gtex::{formats, pipeline, GaussianTexture};

/// `gtex bake` of the sample texture on spot to `out` with `extra` flags: its JSON report.
fn bake_spot(out: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    bake_json(&sample_texture(), out, extra)
}

/// `gtex bake` of `texture` on spot to `out` with `extra` flags ([`bake_on_spot`]): its JSON report.
fn bake_json(texture: &std::path::Path, out: &std::path::Path, extra: &[&str]) -> serde_json::Value {
    let o = bake_on_spot(texture, out).args(["--json", "-q"]).args(extra).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn lawn() -> GaussianTexture {
    formats::read_texture(&sample_texture()).unwrap()
}

/// The streamed file holds exactly what in-memory synthesis gives the texels it keeps (f32: bit
/// for bit; f24: truncated, ≤ 2⁻¹⁵ relative), the empty and cut ones left out.
#[test]
fn streamed_synthesis_is_the_in_memory_synthesis() {
    let ex = lawn();
    let dir = tempfile::tempdir().unwrap();
    let syn = Synthesizer::new(&ex, SynthParams::default(), 150).unwrap();
    let cut = 1.0 / 255.0;
    let mut want = syn.synthesize();
    for o in want.opacities.iter_mut() {
        if *o < cut {
            *o = 0.0;
        }
    }
    let want = want.with_empty_cleared();
    for precision in [Precision::F32, Precision::F24] {
        let path = dir.path().join(format!("s_{}.gtex.exr", precision.name()));
        let r = pipeline::synthesize_to_file(&path, &syn, cut, precision, &|_, _, _| {}).unwrap();
        assert_eq!(r.violations, 0);
        let got = formats::read_texture(&path).unwrap();
        assert_eq!(r.stored.iter().sum::<usize>(), got.opacities.iter().filter(|&&o| o > 0.0).count());
        match precision {
            Precision::F32 => assert!(got == want, "f32 file differs from the synthesis"),
            _ => {
                let rel = |a: f32, b: f32| (a - b).abs() / b.abs().max(1e-30);
                for k in 0..want.texel_count() {
                    assert_eq!(got.opacities[k] > 0.0, want.opacities[k] > 0.0);
                    assert!(rel(got.opacities[k], want.opacities[k]) <= 3.1e-5 || want.opacities[k] == 0.0);
                    for a in 0..3 {
                        assert!(rel(got.offsets[k][a], want.offsets[k][a]) <= 3.1e-5 || want.offsets[k][a] == 0.0);
                    }
                }
                assert!(got.validate().unwrap().is_empty());
                // Rewriting what was read gives the same bytes (f24 values are stored exactly).
                let again = dir.path().join("again.gtex.exr");
                let mut g2 = got.clone();
                g2.source = got.source.clone();
                formats::write_texture(&again, &g2, Precision::F32).unwrap();
                assert_eq!(std::fs::read(&again).unwrap(), std::fs::read(&path).unwrap());
            }
        }
    }
}

/// Packed storage: a version-1 (dense) texture reads the same and rewrites smaller; its
/// occupied texels round-trip bit-exactly.
#[test]
fn packed_files_keep_only_what_is_there() {
    let ex = lawn();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("re.gtex.exr");
    formats::write_texture(&path, &ex, Precision::F32).unwrap();
    let back = formats::read_texture(&path).unwrap();
    assert!(back == ex.with_empty_cleared());
    let (old, new) = (std::fs::metadata(sample_texture()).unwrap().len(), std::fs::metadata(&path).unwrap().len());
    let occupied = ex.opacities.iter().filter(|&&o| o > 0.0).count() as f64 / ex.texel_count() as f64;
    eprintln!("sample texture: version 1 {old} bytes, packed {new} bytes ({:.0} % of texel-layers occupied)", 100.0 * occupied);
    assert!((new as f64) < old as f64 * 0.9);
    let (head, counts) = gtex_exr::read_head(std::fs::File::open(&path).unwrap()).unwrap();
    assert_eq!(head, ex.head());
    assert_eq!(counts.iter().sum::<usize>(), ex.opacities.iter().filter(|&&o| o > 0.0).count());
}

/// The same seed gives the same bytes whatever the thread count.
#[test]
fn synth_files_do_not_depend_on_the_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let mut files = Vec::new();
    for threads in ["1", "2"] {
        let out = dir.path().join(format!("t{threads}.gtex.exr"));
        let o = gtex()
            .env("RAYON_NUM_THREADS", threads)
            .arg("synth")
            .arg(sample_texture())
            .arg("-o")
            .arg(&out)
            .args(["--size", "300", "-q"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        files.push(std::fs::read(&out).unwrap());
    }
    assert!(files[0] == files[1], "1 and 2 threads wrote different bytes");
}

/// `metrics` from the file, one layer at a time, equals the in-memory measure.
#[test]
fn streamed_metrics_equal_the_in_memory_ones() {
    let ex = lawn();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.gtex.exr");
    let syn = Synthesizer::new(&ex, SynthParams::default(), 192).unwrap();
    pipeline::synthesize_to_file(&path, &syn, 1.0 / 255.0, Precision::F32, &|_, _, _| {}).unwrap();
    let streamed = pipeline::measure_file(&ex, &path).unwrap();
    let whole = metrics::measure(&ex, &formats::read_texture(&path).unwrap()).unwrap();
    assert_eq!(streamed, whole);
    assert!(streamed.repetition < 0.5 && streamed.wasserstein < 0.05, "{streamed:?}");
}

/// Sizes memory or the format cannot take are refused before any work, in one line, with no file.
#[test]
fn sizes_beyond_the_limits_are_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("huge.gtex.exr");
    let t0 = std::time::Instant::now();
    let o =
        gtex().arg("synth").arg(sample_texture()).arg("-o").arg(&out).args(["--size", "30000", "--max-memory", "64M"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("synthesis") && err.contains("memory budget") && err.contains("about"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "{err}");
    assert!(t0.elapsed().as_secs() < 5);
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
    let o = gtex().arg("synth").arg(sample_texture()).arg("-o").arg(&out).args(["--size", "40000"]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("32768"), "{err}");
    assert!(std::fs::read_dir(dir.path()).unwrap().next().is_none());
}

/// A level-k bake has about 4^-k of the Gaussians (more where the height window leaves some
/// unpaired, and `--estimate` says how many); the screen size picks the level whose texel is no
/// wider than half a pixel.
#[test]
fn level_of_detail_bakes_have_about_a_quarter_per_level() {
    let dir = tempfile::tempdir().unwrap();
    let mut counts = Vec::new();
    for k in 0..3 {
        let v = bake_spot(&dir.path().join(format!("l{k}.ply")), &["--lod", &k.to_string()]);
        assert_eq!(v["lod"], k);
        counts.push(v["gaussians"].as_f64().unwrap());
        let e = bake_spot(&dir.path().join("e.ply"), &["--lod", &k.to_string(), "--estimate"]);
        let est = e["gaussians"].as_f64().unwrap();
        eprintln!("level {k}: {} Gaussians, estimated {est:.0}", counts[k]);
        assert!((est / counts[k] - 1.0).abs() < 0.15, "level {k}: estimated {est}, baked {}", counts[k]);
    }
    for k in 1..3 {
        let ratio = counts[k] / counts[0] * 4f64.powi(k as i32);
        let step = counts[k] / counts[k - 1];
        eprintln!("level {k}: {ratio:.2} × 4^-{k} of level 0's {}; {step:.3} of level {}", counts[0], k - 1);
        assert!((0.8..=2.0).contains(&ratio), "level {k}: {ratio}");
        assert!(step < 0.4, "level {k}: {step} of the level below");
    }
    let level = |args: &[&str]| {
        let mut a = vec!["--estimate"];
        a.extend_from_slice(args);
        bake_spot(&dir.path().join("x.ply"), &a)["lod"].as_u64().unwrap()
    };
    assert_eq!(level(&["--screen-size", "100000"]), 0);
    let (big, small) = (level(&["--screen-size", "200"]), level(&["--screen-size", "25"]));
    assert!(small > big, "{small} ≤ {big}");
    // The lowest level expected to fit: level 1's own count fits, a little less does not.
    assert_eq!(level(&["--max-gaussians", &format!("{}", counts[1] * 1.1)]), 1);
    assert_eq!(level(&["--max-gaussians", &format!("{}", counts[1] * 0.9)]), 2);
    assert_eq!(level(&["--max-gaussians", &format!("{}", counts[0] * 1.1)]), 0);
}

/// Each level, rendered at the screen sizes `--screen-size` picks it for (the top and the bottom of
/// its range), stays within 30 dB of the full bake rendered the same way, with about 4^-k of its
/// Gaussians: lawn A's texture (real capture) on spot, the four budget views, three.js's
/// rasterization (the screen's low-pass filter with opacity compensation, which keeps a sub-pixel
/// Gaussian's alpha mass: what the merges keep).
#[test]
fn level_of_detail_renders_hold_30_db_at_their_screen_size() {
    // Spot at the default texel size: level 1 from 35 to 69 px, level 2 from 18 to 34, level 3
    // from 9 to 17.
    levels_hold_30_db("lawn_patch_A_15cm.ply", &[(69, 35, 1), (34, 18, 2), (17, 9, 3)]);
}

/// The same at level 3 for the sunflower tile, whose tall, sparse plants once measured 29.8 dB
/// there (colour weighted by alpha mass, not optical depth).
#[test]
fn level_three_holds_30_db_on_the_sunflower_tile() {
    levels_hold_30_db("lod2_tile_0.ply", &[(17, 9, 3)]);
}

/// Texturizes `capture`, bakes it on spot and checks each (top px, bottom px, level) of `levels`.
fn levels_hold_30_db(capture: &str, levels: &[(u32, u32, u64)]) {
    use gtex::render::{self, Client, RenderOptions};
    let dir = tempfile::tempdir().unwrap();
    let tex = dir.path().join("t.gtex.exr");
    let o = gtex().arg("texturize").arg(splat_file(capture)).arg("-o").arg(&tex).args(["--no-eval", "-q"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bake = |out: &std::path::Path, extra: &[&str]| bake_json(&tex, out, extra);
    let full_path = dir.path().join("full.ply");
    let full_count = bake(&full_path, &[])["gaussians"].as_f64().unwrap();
    let full = formats::read_splats(&full_path).unwrap().0;
    let ro = RenderOptions { client: Client::ThreeUnclamped, ..Default::default() };
    for &(top, bottom, level) in levels {
        let path = dir.path().join(format!("s{top}.ply"));
        let v = bake(&path, &["--screen-size", &top.to_string()]);
        assert_eq!(v["lod"], level);
        // The real captures keep closer to a mipmap's 4^-k than the sample grass's two dense layers.
        let ratio = v["gaussians"].as_f64().unwrap() / full_count * 4f64.powi(level as i32);
        eprintln!("{capture} level {level}: {ratio:.2} × 4^-{level}");
        assert!((0.8..=1.5).contains(&ratio), "{capture} level {level}: {ratio} × 4^-{level}");
        assert_eq!(bake(&dir.path().join("e.ply"), &["--screen-size", &bottom.to_string(), "--estimate"])["lod"], level);
        assert_eq!(bake(&dir.path().join("e.ply"), &["--screen-size", &(top + 1).to_string(), "--estimate"])["lod"], level - 1);
        let lod = formats::read_splats(&path).unwrap().0;
        for pixels in [top, bottom] {
            let cams = pipeline::view_cameras(&full, gtex::frame::Up::Axis(glam::Vec3::Y), pixels);
            for (cam, view) in cams.iter().zip(pipeline::BUDGET_VIEWS) {
                let p = gtex::render::compare::psnr(&render::render(&lod, cam, &ro).rgb, &render::render(&full, cam, &ro).rgb);
                eprintln!("{capture} level {level} at {pixels} px, {}: {p:.2} dB", view.0);
                assert!(p >= 30.0, "{capture} level {level} at {pixels} px, {}: {p:.2} dB", view.0);
            }
        }
    }
}

/// `--budget-db 35` on spot: the chosen bake has no more Gaussians than the full one and renders,
/// measured again from the written files, within 35 dB of it.
#[test]
fn an_error_budget_holds_on_the_written_bake() {
    let dir = tempfile::tempdir().unwrap();
    let bake = bake_spot;
    let (full, chosen) = (dir.path().join("full.ply"), dir.path().join("b35.ply"));
    let f = bake(&full, &[]);
    let v = bake(&chosen, &["--budget-db", "35"]);
    let b = &v["budget"];
    eprintln!("budget 35 dB: {b}");
    assert_eq!(b["full_gaussians"], f["gaussians"]);
    assert!(b["gaussians"].as_u64().unwrap() <= f["gaussians"].as_u64().unwrap());
    assert_eq!(v["gaussians"], b["gaussians"]);
    assert!(b["psnr"].as_array().unwrap().iter().all(|p| p.as_f64().unwrap() >= 35.0), "{b}");
    for (az, el) in [(0, 89), (120, 30)] {
        let (cam, a, c) = (dir.path().join("cam.json"), dir.path().join("a.png"), dir.path().join("c.png"));
        let o = gtex()
            .arg("render")
            .arg(&full)
            .arg("-o")
            .arg(&a)
            .args(["--width", "256", "--up", "y", "--camera", &format!("orbit:{az},{el}"), "--print-camera", "-q"])
            .output()
            .unwrap();
        std::fs::write(&cam, &o.stdout).unwrap();
        assert!(gtex().arg("render").arg(&chosen).arg("-o").arg(&c).arg("--camera-json").arg(&cam).arg("-q").status().unwrap().success());
        let o = gtex().arg("compare").arg(&a).arg(&c).arg("--json").output().unwrap();
        let psnr = serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()["psnr"].as_f64().unwrap();
        eprintln!("view {az},{el}: {psnr:.2} dB");
        assert!(psnr >= 35.0 - 0.5, "view {az},{el}: {psnr}");
    }
}
