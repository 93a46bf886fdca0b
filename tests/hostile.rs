//! The hostile inputs of the reliability review (issue 21's ten findings: capacity overflows, panics
//! inside the glTF reader, a segfault inside xatlas, unbounded bakes on wild UVs, node cycles,
//! trusted size attributes), made by `scripts/hostile-inputs` from the real files in ../shared/data
//! and replayed through the binary (one line, exit 1, no output, within 2 s and 500 MB) and the
//! library (an error, never a panic). The fuzzers' crash corpus (`fuzz/regressions/`) is replayed
//! the same way.

mod common;
use common::*;
use std::path::{Path, PathBuf};

const SECONDS: f64 = 2.0;
const PEAK_BYTES: u64 = 500 << 20;

struct Case {
    name: String,
    file: PathBuf,
    commands: Vec<Vec<String>>,
    refuse: bool,
}

fn cases(dir: &Path) -> Vec<Case> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/hostile-inputs");
    let st = std::process::Command::new("python3").arg(&script).arg(env!("CARGO_BIN_EXE_gtex")).arg(dir).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("cases.json")).unwrap()).unwrap();
    v.as_array()
        .unwrap()
        .iter()
        .map(|c| Case {
            name: c["name"].as_str().unwrap().to_string(),
            file: PathBuf::from(c["file"].as_str().unwrap()),
            commands: c["commands"]
                .as_array()
                .unwrap()
                .iter()
                .map(|a| a.as_array().unwrap().iter().map(|s| s.as_str().unwrap().to_string()).collect())
                .collect(),
            refuse: c["expect"] == "refuse",
        })
        .collect()
}

/// Runs the binary; returns (exit code, stderr, seconds, peak resident bytes of that child).
// The child is reaped by wait4(2), which std's `Child` does not know about.
#[allow(clippy::zombie_processes)]
fn run_measured(args: &[String]) -> (Option<i32>, String, f64, u64) {
    use std::os::unix::process::ExitStatusExt;
    let t0 = std::time::Instant::now();
    let child = gtex().args(args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::piped()).spawn().unwrap();
    let pid = child.id() as libc::pid_t;
    let mut stderr = child.stderr.unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr, &mut s).ok();
        s
    });
    let mut status = 0;
    // SAFETY: rusage is plain data; wait4 fills it for the child we spawned and have not waited for.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut ru) };
    assert_eq!(r, pid);
    let secs = t0.elapsed().as_secs_f64();
    let code = std::process::ExitStatus::from_raw(status).code();
    (code, reader.join().unwrap(), secs, ru.ru_maxrss as u64 * 1024)
}

#[test]
fn hostile_inputs_are_refused_quickly_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let sample = sample_texture();
    let all = cases(dir.path());
    assert!(all.len() >= 18, "{} cases", all.len());
    let mut report = Vec::new();
    for c in &all {
        for cmd in &c.commands {
            let out = dir.path().join(format!("out_{}", c.name));
            let args: Vec<String> = cmd
                .iter()
                .map(|a| {
                    a.replace("{file}", &c.file.display().to_string())
                        .replace("{out}", &out.display().to_string())
                        .replace("SAMPLE_TEXTURE", &sample.display().to_string())
                })
                .collect();
            let (code, err, secs, peak) = run_measured(&args);
            let label = format!("{} {}", c.name, cmd[0]);
            report.push(format!("{label}: exit {code:?}, {secs:.2} s, {} MB", peak >> 20));
            assert!(!err.contains("panicked") && code.is_some(), "{label}: crashed: {err}");
            assert!(peak <= PEAK_BYTES, "{label}: peak {} MB", peak >> 20);
            let produced: Vec<_> = std::fs::read_dir(dir.path())
                .unwrap()
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&format!("out_{}", c.name)) || n.starts_with(".gtex-"))
                .collect();
            if c.refuse {
                assert_eq!(code, Some(1), "{label}: {err}");
                assert_eq!(err.trim_end().lines().count(), 1, "{label}: {err}");
                assert!(err.contains(&c.file.display().to_string()), "{label}: the error names the file: {err}");
                assert!(secs <= SECONDS, "{label}: {secs:.2} s");
                assert!(produced.is_empty(), "{label}: left {produced:?}");
            } else {
                assert_eq!(code, Some(0), "{label}: {err}");
                assert!(secs <= 3.0 * SECONDS, "{label}: {secs:.2} s");
                for f in produced {
                    std::fs::remove_file(dir.path().join(f)).unwrap();
                }
            }
        }
    }
    eprintln!("{}", report.join("\n"));
}

#[test]
fn hostile_inputs_through_the_library() {
    let dir = tempfile::tempdir().unwrap();
    for c in cases(dir.path()) {
        let name = c.file.file_name().unwrap().to_string_lossy().to_ascii_lowercase();
        let mesh_like = name.ends_with(".obj") || c.commands.iter().any(|cmd| cmd[0] == "unwrap");
        let result = std::panic::catch_unwind(|| {
            if mesh_like {
                gtex::mesh::load(&c.file).and_then(|(mut m, _)| {
                    gtex::mesh::prepare_uvs(&mut m, &Default::default()).map_err(|e| gtex::Error::mesh(&c.file, e))?;
                    let tex = gtex::samples::grass_texture(1, 16);
                    gtex::pipeline::bake(&m, &c.file, &tex, &Default::default()).map(|_| ())
                })
            } else {
                gtex::formats::read(&c.file).map(|_| ())
            }
        });
        let r = result.unwrap_or_else(|_| panic!("{}: the library panicked", c.name));
        if c.refuse && !name.ends_with(".obj") {
            let e = r.expect_err(&c.name).to_string();
            assert!(!e.contains('\n') && e.contains(&c.file.display().to_string()), "{}: {e}", c.name);
        }
    }
}

/// Every input the fuzzers ever crashed, hung or blew the budget on, kept in fuzz/regressions/<target>/
/// as the fuzzer saw it, materialized exactly as the target does (`gtex::fuzzing::materialize`, with the
/// same seeds) and read through the library (never a panic) and the binary (exit 0 or 1, one line, no
/// crash, within 10 s).
#[test]
fn fuzz_regressions_replay() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/regressions");
    let Ok(targets) = std::fs::read_dir(&root) else { return };
    let dir = tempfile::tempdir().unwrap();
    // gtex's own seeds, made the way scripts/fuzz makes them.
    let tiny = splat_file("lawn_patch_tiny_5cm.ply");
    assert!(gtex().arg("convert").arg(&tiny).arg(dir.path().join("lawn_tiny.glb")).arg("-q").status().unwrap().success());
    assert!(gtex()
        .arg("texturize")
        .arg(&tiny)
        .arg("-o")
        .arg(dir.path().join("tiny.gtex.exr"))
        .args(["--no-eval", "-q"])
        .status()
        .unwrap()
        .success());
    for v in ["2", "4"] {
        let out = dir.path().join(format!("tiny_v{v}.spz"));
        assert!(gtex().arg("convert").arg(&tiny).arg(&out).args(["--spz-version", v, "-q"]).status().unwrap().success());
    }
    let mut n = 0;
    for t in targets.filter_map(|e| e.ok()).filter(|e| e.path().is_dir()) {
        let target = t.file_name().to_string_lossy().into_owned();
        let seeds: Vec<Vec<u8>> = gtex::fuzzing::seed_files(&target)
            .iter()
            .map(|f| match f.strip_prefix("gtex:") {
                Some(own) => std::fs::read(dir.path().join(own)).unwrap(),
                None => std::fs::read(data().join(f)).unwrap(),
            })
            .collect();
        for f in std::fs::read_dir(t.path()).unwrap().filter_map(|e| e.ok()) {
            let p = f.path();
            if p.extension().is_some_and(|x| x == "md") {
                continue;
            }
            n += 1;
            let bytes = gtex::fuzzing::materialize(&target, &std::fs::read(&p).unwrap(), &seeds);
            let r = std::panic::catch_unwind(|| gtex::fuzzing::run_target(&target, &bytes));
            assert!(r.is_ok(), "{}: the library panicked", p.display());
            let (ext, verb) = gtex::fuzzing::command_for(&target);
            let input = dir.path().join(format!("case{ext}"));
            std::fs::write(&input, &bytes).unwrap();
            let mut args = vec![verb.to_string(), input.display().to_string()];
            if verb == "unwrap" {
                args.extend(["-o".to_string(), dir.path().join("out.obj").display().to_string()]);
            }
            let (code, err, secs, _) = run_measured(&args);
            assert!(matches!(code, Some(0 | 1)) && !err.contains("panicked"), "{}: {code:?} {err}", p.display());
            assert!(code == Some(0) || err.trim_end().lines().count() == 1, "{}: {err}", p.display());
            assert!(secs <= 10.0, "{}: {secs:.2} s", p.display());
        }
    }
    eprintln!("{n} fuzz regressions replayed");
}

#[test]
fn the_memory_budget_refuses_with_the_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let sample = sample_texture();
    let spot = data().join("meshes/spot.obj");
    let bake = |texel: &str, memory: &str| -> Vec<String> {
        let mut v: Vec<String> =
            vec!["bake".into(), "--texture".into(), sample.display().to_string(), "--mesh".into(), spot.display().to_string()];
        v.extend(["-o", &dir.path().join("b.ply").display().to_string(), "--texel-size", texel, "--max-memory", memory].map(String::from));
        v
    };
    let out = |name: &str| dir.path().join(name).display().to_string();
    let cases: Vec<Vec<String>> = vec![
        // A fine bake under a small budget.
        bake("0.001", "100M"),
        // A synthesis of 30000² texels under a small budget (it streams to disk, holding one band of
        // rows: 16 × 30000 texels of every layer).
        ["synth", &sample.display().to_string(), "-o", &out("s.gtex.exr"), "--size", "30000", "--max-memory", "64M"]
            .map(String::from)
            .to_vec(),
        // A render of 30000² pixels.
        ["render", &sample.display().to_string(), "-o", &out("r.png"), "--width", "30000"].map(String::from).to_vec(),
    ];
    for args in cases {
        let (code, err, secs, _) = run_measured(&args);
        assert_eq!(code, Some(1), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(err.contains("memory budget") && err.contains("about"), "{err}");
        assert!(secs <= SECONDS, "{args:?}: {secs:.2} s");
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    // The same bake within its budget works.
    let (code, err, _, _) = run_measured(&bake("0.01", "1G"));
    assert_eq!(code, Some(0), "{err}");
}
