//! The rough edges a new user hits (issue 12, items 1–10, 20, 21): each one tried the way a user
//! would, through the binary.

mod common;
use common::*;
use std::process::{Command, Output, Stdio};

fn run(cmd: &mut Command) -> (Output, String) {
    let o = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    (o, err)
}

/// One line on stderr, exit 1, no panic.
fn assert_one_line_failure(o: &Output, err: &str) {
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.starts_with("gtex: error: "), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

fn tiny() -> std::path::PathBuf {
    splat_file("lawn_patch_tiny_5cm.ply")
}

/// Runs `args` with stdout a pipe whose reading end is already closed.
fn closed_stdout(args: &[&std::ffi::OsStr]) -> Output {
    let mut child = gtex().args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    drop(child.stdout.take());
    child.wait_with_output().unwrap()
}

#[test]
fn closed_stdout_ends_quietly() {
    // 1. `gtex info FILE | head -1`, `render --print-camera | head`, `--json` outputs.
    let t = tiny();
    for args in [
        vec![std::ffi::OsStr::new("info"), t.as_os_str()],
        vec!["info".as_ref(), t.as_os_str(), "--json".as_ref()],
        vec!["render".as_ref(), t.as_os_str(), "--print-camera".as_ref()],
    ] {
        let o = closed_stdout(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(0), "{args:?}: {err}");
        assert!(err.is_empty(), "{args:?}: {err}");
    }
}

#[test]
fn os_errors_are_printed_once_and_name_the_output() {
    // 2.
    let (o, err) = run(gtex().args(["info", "no_such_lawn.ply"]));
    assert_one_line_failure(&o, &err);
    assert_eq!(err.trim_end(), "gtex: error: no_such_lawn.ply: No such file or directory");
    let (o, err) = run(gtex().arg("convert").arg(tiny()).arg("/no/such/folder/x.ply"));
    assert_one_line_failure(&o, &err);
    assert!(err.contains("/no/such/folder/x.ply") && err.contains("does not exist"), "{err}");
    assert!(!err.contains(".gtex-") && !err.contains(".tmp"), "{err}");
}

#[test]
fn argument_errors_are_one_line_with_exit_1() {
    // 3. and 4.
    let dir = tempfile::tempdir().unwrap();
    let tex = sample_texture();
    let out = dir.path().join("o.gtex.exr");
    let (o, err) = run(gtex().arg("synth").arg(&tex).arg("-o").arg(&out).args(["--size", "0x0"]));
    assert_one_line_failure(&o, &err);
    assert!(err.contains("at least 1 texel") && !err.contains("square"), "{err}");
    let (o, err) = run(gtex().args(["render", "--no-such-flag"]));
    assert_one_line_failure(&o, &err);
    let (o, err) = run(bake_on_spot(&tex, &dir.path().join("b.ply")).args(["--texel-size", "-0.01"]));
    assert_one_line_failure(&o, &err);
    assert!(err.contains("--texel-size -0.01") && !err.contains("unexpected argument"), "{err}");
    // 5. An argument error blames no file.
    assert!(!err.contains("spot.obj") && !err.contains("grass_texture"), "{err}");
    let (o, err) = run(gtex().arg("synth").arg(&tex).arg("-o").arg(&out).args(["--size", "100000x100000"]));
    assert_one_line_failure(&o, &err);
    assert!(err.contains("100000") && !err.contains("grass_texture"), "{err}");
    let (o, err) = run(gtex().arg("render").arg(tiny()).arg("-o").arg(dir.path().join("r.png")).args(["--dilation", "-1"]));
    assert_one_line_failure(&o, &err);
    assert!(err.contains("--dilation -1"), "{err}");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "nothing written");
}

#[test]
fn format_lists_are_complete() {
    // 6.
    let dir = tempfile::tempdir().unwrap();
    let (o, err) = run(gtex().arg("convert").arg(tiny()).arg(dir.path().join("x.abc")));
    assert_one_line_failure(&o, &err);
    assert!(err.contains(".spz") && err.contains(".glb"), "{err}");
    for verb in ["info", "convert", "render"] {
        let o = gtex().args([verb, "--help"]).output().unwrap();
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(help.contains(".glb"), "{verb} --help: {help}");
    }
}

#[cfg(unix)]
#[test]
fn interrupted_synthesis_leaves_nothing() {
    // 7. SIGTERM and SIGINT while the output is being encoded: the temporary file goes too.
    let tex = sample_texture();
    for signal in ["-TERM", "-INT"] {
        let dir = tempfile::tempdir().unwrap();
        let mut child =
            gtex().arg("synth").arg(&tex).arg("-o").arg(dir.path().join("big.gtex.exr")).args(["--size", "3000", "-q"]).spawn().unwrap();
        // Wait for the temporary output to appear (the encode takes seconds at this size).
        let t0 = std::time::Instant::now();
        let mut seen = false;
        while t0.elapsed().as_secs() < 120 {
            if std::fs::read_dir(dir.path()).unwrap().any(|e| e.unwrap().file_name().to_string_lossy().ends_with(".tmp")) {
                seen = true;
                break;
            }
            if child.try_wait().unwrap().is_some() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        assert!(seen, "no temporary file was seen while synthesizing");
        Command::new("kill").arg(signal).arg(child.id().to_string()).status().unwrap();
        let status = child.wait().unwrap();
        assert!(!status.success());
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert!(left.is_empty(), "{signal}: left {left:?}");
    }
}

#[test]
fn successful_runs_print_nothing_alarming() {
    // 8. No XDG_RUNTIME_DIR complaints from the Vulkan loader on a successful GPU render.
    let dir = tempfile::tempdir().unwrap();
    let (o, err) = run(gtex()
        .env_remove("XDG_RUNTIME_DIR")
        .arg("render")
        .arg(tiny())
        .arg("-o")
        .arg(dir.path().join("g.png"))
        .args(["--gpu", "auto", "--width", "64", "-q"]));
    assert!(o.status.success(), "{err}");
    assert!(err.is_empty(), "{err}");
    // `view` without a display: one line that says what is missing, no source paths.
    let (o, err) = run(gtex().env_remove("DISPLAY").env_remove("WAYLAND_DISPLAY").env_remove("WAYLAND_SOCKET").arg("view").arg(tiny()));
    assert_one_line_failure(&o, &err);
    assert!(err.contains("DISPLAY") && !err.contains(".cargo") && !err.contains(".rs:"), "{err}");
}

#[test]
fn no_empty_outputs_and_no_misleading_warnings() {
    // 9.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.ply");
    let (o, err) = run(gtex().arg("convert").arg(tiny()).arg(&out).args(["--max-splats", "0"]));
    assert_one_line_failure(&o, &err);
    assert!(!out.exists());
    // guitar.compressed.ply has 667 opacities of exactly 1: info says how they are read, not written.
    let (o, err) = run(gtex().arg("info").arg(splat_file("guitar.compressed.ply")));
    assert!(o.status.success());
    assert!(err.contains("667 opacity logits are ±inf") && err.contains("read as logit ±20") && !err.contains("written"), "{err}");
    // gtex's own quantized GLB: no warning about its (quantized) quaternions.
    let q = dir.path().join("q.glb");
    assert!(gtex().arg("convert").arg(tiny()).arg(&q).arg("--quantize").arg("-q").status().unwrap().success());
    let (o, err) = run(gtex().arg("info").arg(&q));
    assert!(o.status.success());
    assert!(!err.contains("unit length"), "{err}");
}

#[cfg(unix)]
#[test]
fn the_addon_zip_is_world_readable() {
    // 10.
    use std::os::unix::fs::PermissionsExt;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(root.join("scripts/build-addon")).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let zip = root.join(String::from_utf8_lossy(&o.stdout).trim());
    assert_eq!(std::fs::metadata(&zip).unwrap().permissions().mode() & 0o777, 0o644, "{}", zip.display());
}

#[test]
fn convert_refuses_options_that_do_not_apply() {
    // 20.
    let dir = tempfile::tempdir().unwrap();
    let tex = sample_texture();
    let cases: Vec<(std::path::PathBuf, &str, Vec<&str>)> = vec![
        (tiny(), "x.ply", vec!["--axes", "rdf-to-gltf"]),
        (tiny(), "x.ply", vec!["--quantize"]),
        (tiny(), "x.spz", vec!["--half"]),
        (tiny(), "x.glb", vec!["--spz-version", "4"]),
        (tex.clone(), "x.gtex.exr", vec!["--max-splats", "10"]),
        (tex.clone(), "x.gtex.exr", vec!["--sh-degree", "0"]),
        (tex.clone(), "x.gtex.exr", vec!["--spz-version", "2"]),
    ];
    for (input, out, flags) in cases {
        let (o, err) = run(gtex().arg("convert").arg(&input).arg(dir.path().join(out)).args(&flags));
        assert_one_line_failure(&o, &err);
        assert!(err.contains(flags[0]) && err.contains("does not apply"), "{flags:?}: {err}");
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}

#[test]
fn latent_textures_render_through_their_decoder() {
    // 20. A texture with the paper's latent appearance renders and converts through its decoder
    // under its own light (it rendered grey before the decoder was evaluated).
    use gtex::core::texture::{Appearance, Decoder, DenseLayer, Material, MaterialModel, LATENT_DIM};
    let dir = tempfile::tempdir().unwrap();
    let mut t = gtex::samples::grass_texture(1, 16);
    let n = t.texel_count();
    // A decoder whose kd output is +3 (sigmoid 0.95) and the rest 0: layer sizes 8 → 32 → 32 → 8.
    let mut w0 = vec![0.0; 32 * 8];
    w0[0] = 1.0;
    let mut w1 = vec![0.0; 32 * 32];
    w1[0] = 1.0;
    let mut w2 = vec![0.0; 8 * 32];
    for r in 0..3 {
        w2[r * 32] = 3.0 / (1.0 / (1.0 + (-0.5f32).exp()));
    }
    let decoder = Decoder {
        layers: vec![
            DenseLayer { rows: 32, cols: 8, weights: w0 },
            DenseLayer { rows: 32, cols: 32, weights: w1 },
            DenseLayer { rows: 8, cols: 32, weights: w2 },
        ],
    };
    t.appearance = Appearance::Material(Material {
        values: vec![[0.5; LATENT_DIM]; n],
        model: MaterialModel::Latent(decoder),
        light: gtex::Sh { degree: 0, coeffs: vec![[0.5 / 0.282_094_8; 3]] },
    });
    let p = dir.path().join("latent.gtex.exr");
    gtex::formats::write_texture(&p, &t, Default::default()).unwrap();
    let (o, err) = run(gtex().arg("render").arg(&p).arg("-o").arg(dir.path().join("l.png")).args(["--width", "32"]));
    assert!(o.status.success(), "{err}");
    let (o, err) = run(gtex().arg("convert").arg(&p).arg(dir.path().join("l.ply")));
    assert!(o.status.success(), "{err}");
    // Ambient radiance 0.5: diffuse kd·E = 0.9526·0.5, specular ks·S = sigmoid(0)·0.5.
    let (s, _) = gtex::formats::read_splats(&dir.path().join("l.ply")).unwrap();
    let dc = s.sh.coeffs[0][0] * 0.282_094_8 + 0.5;
    assert!((dc - (0.9526 * 0.5 + 0.25)).abs() < 2e-3, "{dc}");
    assert!((s.column("kd_0").unwrap()[0] - 0.9526).abs() < 1e-3);
}

#[test]
fn ablation_and_bench_smoke() {
    // 21. Each verb once on tiny inputs (`view` is covered headless above).
    let dir = tempfile::tempdir().unwrap();
    let tex = sample_texture();
    let abl = dir.path().join("ablation");
    let (o, err) = run(gtex().arg("ablation").arg(&tex).arg("-o").arg(&abl).args(["--size", "32", "--render-size", "32", "-q"]));
    assert!(o.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(abl.join("ablation.json")).unwrap()).unwrap();
    let runs: Vec<&str> = v["rows"].as_array().unwrap().iter().filter_map(|r| r["run"].as_str()).collect();
    assert_eq!(runs, ["repeat", "random", "variance", "autocov", "full", "full, no opacity-aware weights"], "{v}");
    assert!(abl.join("ablation.md").exists());
    let small_frame = ["--splats", "2000", "--width", "64", "--height", "48", "--frames", "1"];
    let tex_s = tex.display().to_string();
    let benches: Vec<Vec<&str>> = vec![
        [&["render"][..], &small_frame].concat(),
        vec!["synth", "--size", "64"],
        vec!["export", "--splats", "2000"],
        vec!["unwrap", "--triangles", "200", "--texture", &tex_s],
        [&["gpu"][..], &small_frame].concat(),
    ];
    for b in benches {
        let (o, err) = run(gtex().arg("bench").args(&b).arg("--json"));
        assert!(o.status.success(), "bench {b:?}: {err}");
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(out.trim_start().starts_with('{') || out.trim_start().starts_with('['), "bench {b:?}: {out}");
    }
}

#[test]
fn bake_reports_the_texel_size_it_used() {
    // The world length per texel asked for and the one used after rounding to whole texels per UV unit.
    let dir = tempfile::tempdir().unwrap();
    let tex = sample_texture();
    let o = bake_on_spot(&tex, &dir.path().join("s.ply")).args(["--texel-size", "0.037", "--json"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let (asked, used, res) =
        (v["texel_size"].as_f64().unwrap(), v["effective_texel_size"].as_f64().unwrap(), v["resolution"].as_f64().unwrap());
    assert_eq!(asked, 0.037);
    assert!(used != asked && (used - asked).abs() <= asked / res, "{v}");
}
