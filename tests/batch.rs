//! `gtex batch`: content-hashed outputs, cache hits, one rebake after a deletion, resume after an
//! interruption, byte-identical outputs for 1 and 2 workers and against `gtex bake`, and bad jobs
//! reported one line each while the others run.

mod common;
use common::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn manifest() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("examples/batch/manifest.json")
}

fn batch(out: &Path, args: &[&str]) -> (bool, serde_json::Value, String) {
    let o = gtex().arg("batch").arg(manifest()).arg("--output-dir").arg(out).arg("--json").args(args).output().unwrap();
    let v = serde_json::from_slice(&o.stdout).unwrap_or(serde_json::Value::Null);
    (o.status.success(), v, String::from_utf8_lossy(&o.stderr).into())
}

fn outputs(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "glb"))
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
        .collect()
}

fn counts(v: &serde_json::Value) -> (u64, u64, u64) {
    (v["baked"].as_u64().unwrap(), v["cached"].as_u64().unwrap(), v["failed"].as_u64().unwrap())
}

#[test]
fn cache_hits_rebakes_and_workers() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let (ok, v, err) = batch(&a, &["--workers", "2"]);
    assert!(ok, "{err}");
    assert_eq!(counts(&v), (12, 0, 0));
    let first = outputs(&a);
    assert_eq!(first.len(), 12);
    // Each name carries its content hash; every job has its report beside the output.
    for j in v["jobs"].as_array().unwrap() {
        let out = PathBuf::from(j["output"].as_str().unwrap());
        let hash = j["hash"].as_str().unwrap();
        assert!(out.file_name().unwrap().to_string_lossy().contains(&hash[..16]), "{out:?}");
        assert!(gtex::batch::report_path(&out).is_file());
        assert!(j["gaussians"].as_u64().unwrap() > 10_000, "{j}");
    }
    // A second run does no work.
    let mtimes: Vec<_> = std::fs::read_dir(&a).unwrap().map(|e| e.unwrap().metadata().unwrap().modified().unwrap()).collect();
    let (ok, v, _) = batch(&a, &[]);
    assert!(ok);
    assert_eq!(counts(&v), (0, 12, 0));
    let again: Vec<_> = std::fs::read_dir(&a).unwrap().map(|e| e.unwrap().metadata().unwrap().modified().unwrap()).collect();
    assert_eq!(mtimes, again, "a cached run touched files");
    // Deleting one output rebakes exactly that one, to the same bytes.
    let victim = first.keys().nth(5).unwrap().clone();
    std::fs::remove_file(a.join(&victim)).unwrap();
    let (ok, v, _) = batch(&a, &[]);
    assert!(ok);
    assert_eq!(counts(&v), (1, 11, 0));
    let baked: Vec<&str> =
        v["jobs"].as_array().unwrap().iter().filter(|j| j["status"] == "baked").map(|j| j["output"].as_str().unwrap()).collect();
    assert!(baked[0].ends_with(&victim), "{baked:?}");
    assert_eq!(outputs(&a), first);
    // One worker gives the same bytes as two.
    let (ok, _, err) = batch(&b, &["--workers", "1"]);
    assert!(ok, "{err}");
    assert_eq!(outputs(&b), first);
    // Jobs in the reverse order (from a manifest elsewhere, paths made absolute): the same names and bytes.
    let m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(manifest()).unwrap()).unwrap();
    let base = manifest().parent().unwrap().to_path_buf();
    let mut jobs: Vec<serde_json::Value> = m["jobs"].as_array().unwrap().clone();
    jobs.reverse();
    for j in &mut jobs {
        for k in ["mesh", "texture"] {
            j[k] = serde_json::json!(base.join(j[k].as_str().unwrap()));
        }
    }
    let reversed = dir.path().join("reversed.json");
    std::fs::write(&reversed, serde_json::to_string(&serde_json::json!({"defaults": m["defaults"], "jobs": jobs})).unwrap()).unwrap();
    let c = dir.path().join("c");
    let o = gtex().arg("batch").arg(&reversed).arg("--output-dir").arg(&c).args(["--workers", "2", "-q"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(outputs(&c), first);
    // And the same bytes as `gtex bake` with the job's options.
    let cli = dir.path().join("cli.glb");
    let o = gtex()
        .args(["bake", "--texture"])
        .arg(manifest().parent().unwrap().join("../../samples/bricks.gtex.exr"))
        .arg("--mesh")
        .arg(data().join("meshes/Duck.glb"))
        .args(["--seed", "2", "-q", "-o"])
        .arg(&cli)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let name = first.keys().find(|k| k.starts_with("Duck-bricks-s2.")).unwrap();
    assert!(std::fs::read(&cli).unwrap() == first[name], "gtex batch and gtex bake differ on {name}");
}

#[cfg(unix)]
#[test]
fn an_interrupted_run_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let (full, cut) = (dir.path().join("full"), dir.path().join("cut"));
    assert!(batch(&full, &["--workers", "2"]).0);
    let reference = outputs(&full);
    let mut child = gtex().arg("batch").arg(manifest()).arg("--output-dir").arg(&cut).arg("-q").spawn().unwrap();
    // Interrupted as soon as the first output lands.
    let t0 = std::time::Instant::now();
    while !(cut.is_dir() && !outputs(&cut).is_empty()) && t0.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    unsafe { libc::kill(child.id() as i32, libc::SIGINT) };
    let status = child.wait().unwrap();
    assert!(!status.success());
    let partial = outputs(&cut);
    assert!(!partial.is_empty() && partial.len() < 12, "{} outputs at the interruption", partial.len());
    // No partial output, no temporary left, and what is there is final.
    for e in std::fs::read_dir(&cut).unwrap() {
        let n = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!n.ends_with(".tmp"), "{n} left behind");
    }
    for (k, bytes) in &partial {
        assert!(reference[k] == *bytes, "{k} differs from the uninterrupted run");
    }
    let (ok, v, err) = batch(&cut, &[]);
    assert!(ok, "{err}");
    assert_eq!(counts(&v), (12 - partial.len() as u64, partial.len() as u64, 0));
    assert_eq!(outputs(&cut), reference);
}

#[test]
fn bad_jobs_fail_alone() {
    let dir = tempfile::tempdir().unwrap();
    let spot = data().join("meshes/spot.obj");
    let tex = sample_texture();
    let job = |name: &str, mesh: &Path, extra: serde_json::Value| {
        let mut j = serde_json::json!({"name": name, "mesh": mesh, "texture": tex});
        j.as_object_mut().unwrap().extend(extra.as_object().unwrap().clone());
        j
    };
    let m = serde_json::json!({"version": 1, "jobs": [
        job("good", &spot, serde_json::json!({})),
        job("missing", &data().join("meshes/no_such_mesh.obj"), serde_json::json!({})),
        job("typo", &spot, serde_json::json!({"options": {"sed": 2}})),
        job("good", &data().join("meshes/Duck.glb"), serde_json::json!({})),
        job("negative", &spot, serde_json::json!({"options": {"texel_size": -1.0}})),
        job("other", &data().join("meshes/Duck.glb"), serde_json::json!({"options": {"seed": 3}})),
    ]});
    let path = dir.path().join("m.json");
    std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
    let out = dir.path().join("out");
    let o = gtex().arg("batch").arg(&path).arg("--output-dir").arg(&out).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("gtex: error: job")).collect();
    assert_eq!(lines.len(), 4, "{err}");
    assert!(lines.iter().any(|l| l.contains("\"missing\" (jobs[1])") && l.contains("no_such_mesh.obj")), "{err}");
    assert!(lines.iter().any(|l| l.contains("\"typo\" (jobs[2])") && l.contains("unknown field `sed`")), "{err}");
    assert!(lines.iter().any(|l| l.contains("\"good\" (jobs[3])") && l.contains("same name")), "{err}");
    assert!(lines.iter().any(|l| l.contains("\"negative\" (jobs[4])") && l.contains("texel_size -1")), "{err}");
    // Only the good jobs wrote, and nothing else is in the folder but their reports.
    let mut names: Vec<String> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    assert_eq!(names.len(), 4, "{names:?}");
    assert!(names[0].starts_with("good.") && names[2].starts_with("other."), "{names:?}");
    // The good job's bytes are those of the same job run alone.
    let alone = dir.path().join("alone.json");
    std::fs::write(&alone, serde_json::to_string(&serde_json::json!({"jobs": [job("good", &spot, serde_json::json!({}))]})).unwrap())
        .unwrap();
    let o2 = gtex().arg("batch").arg(&alone).arg("--output-dir").arg(dir.path().join("alone")).arg("-q").output().unwrap();
    assert!(o2.status.success());
    assert_eq!(outputs(&out)[&names[0]], outputs(&dir.path().join("alone"))[&names[0]]);
    // A manifest that is not one: one line naming it, nothing written.
    let broken = dir.path().join("broken.json");
    std::fs::write(&broken, "{\"jobs\": [").unwrap();
    let o = gtex().arg("batch").arg(&broken).arg("--output-dir").arg(dir.path().join("none")).output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("broken.json") && err.contains("manifest"), "{err}");
    assert!(!dir.path().join("none").exists());
}

#[test]
fn planning_checks_outputs_and_names_the_option() {
    let dir = tempfile::tempdir().unwrap();
    let spot = data().join("meshes/spot.obj");
    let m = serde_json::json!({"jobs": [
        {"name": "spz-in-ply", "mesh": spot, "texture": sample_texture(), "format": "ply", "options": {"compress": "spz"}},
        {"name": "typed", "mesh": spot, "texture": sample_texture(), "options": {"seed": "2"}},
        {"name": "fine", "mesh": spot, "texture": sample_texture(), "format": "ply"},
    ]});
    let path = dir.path().join("m.json");
    std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
    let plan = gtex::batch::plan(&path, Some(&dir.path().join("out"))).unwrap();
    assert_eq!(plan.jobs.len(), 1);
    let errors: Vec<&str> = plan.invalid.iter().map(|j| j.error.as_str()).collect();
    assert!(errors[0].contains("\"spz-in-ply\"") && errors[0].contains("compress"), "{errors:?}");
    assert!(errors[1].contains("\"typed\"") && errors[1].contains("seed"), "{errors:?}");
}
