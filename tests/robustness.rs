//! Truncated and corrupted inputs: every run either fails with a one-line error and leaves no
//! output file, or succeeds with valid data. Never a panic.

mod common;
use common::*;
use gtex::formats;
use std::path::{Path, PathBuf};

/// Every supported kind of file: the real captures plus a texture written by gtex.
fn inputs(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = CAPTURES.iter().map(|(n, _, _)| splat_file(n)).collect();
    let tex = dir.join("sample.gtex.exr");
    formats::write_texture(&tex, &gtex::samples::grass_texture(3, 32), Default::default()).unwrap();
    v.push(tex);
    let glb = dir.join("sample.glb");
    formats::write_splats(&glb, &formats::read_splats(&splat_file("lod4_tile_0.ply")).unwrap().0, &Default::default()).unwrap();
    v.push(glb);
    v
}

/// Mutations per kind and file: 10, or `GTEX_FUZZ_ROUNDS` for a longer local run.
fn rounds() -> usize {
    std::env::var("GTEX_FUZZ_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(10)
}

fn mutations(bytes: &[u8], seed: u64) -> Vec<(String, Vec<u8>)> {
    let mut rng = Rng(seed);
    let mut out = Vec::new();
    for _ in 0..rounds() {
        let cut = rng.below(bytes.len());
        out.push((format!("truncated at {cut}"), bytes[..cut].to_vec()));
    }
    for _ in 0..rounds() {
        let mut b = bytes.to_vec();
        let flips = 1 + rng.below(16);
        // Half of the runs aim at the first 4 KiB, where headers and tables live.
        let span = if rng.below(2) == 0 { b.len().min(4096) } else { b.len() };
        for _ in 0..flips {
            let at = rng.below(span);
            b[at] ^= 1 << rng.below(8);
        }
        out.push((format!("{flips} flipped bits"), b));
    }
    out
}

#[test]
fn library_never_panics_on_corrupt_input() {
    let dir = tempfile::tempdir().unwrap();
    for input in inputs(dir.path()) {
        let bytes = std::fs::read(&input).unwrap();
        let ext = input.file_name().unwrap().to_string_lossy().into_owned();
        for (k, (what, data)) in mutations(&bytes, 11).into_iter().enumerate() {
            let p = dir.path().join(format!("m{k}-{ext}"));
            std::fs::write(&p, &data).unwrap();
            let r = std::panic::catch_unwind(|| formats::read(&p));
            match r {
                Err(_) => panic!("{ext}, {what}: reader panicked"),
                Ok(Ok(formats::Asset::Splats(s, _))) => s.check().unwrap_or_else(|e| panic!("{ext}, {what}: invalid data accepted: {e}")),
                Ok(Ok(formats::Asset::Texture(t))) => {
                    t.validate().unwrap_or_else(|e| panic!("{ext}, {what}: invalid texture accepted: {e}"));
                }
                Ok(Err(e)) => {
                    let msg = e.to_string();
                    assert!(msg.contains(&ext) && !msg.contains('\n'), "{ext}, {what}: error must be one line naming the file: {msg}");
                }
            }
            std::fs::remove_file(&p).unwrap();
        }
    }
}

#[test]
fn cli_fails_cleanly_and_leaves_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path().join("work");
    std::fs::create_dir(&work).unwrap();
    for input in inputs(dir.path()) {
        let bytes = std::fs::read(&input).unwrap();
        let name = input.file_name().unwrap().to_string_lossy().into_owned();
        let texture = name.ends_with(".exr");
        for (k, (what, data)) in mutations(&bytes, 29).into_iter().enumerate() {
            let bad = work.join(format!("bad{k}-{name}"));
            std::fs::write(&bad, &data).unwrap();
            let out = work.join(if texture { "out.gtex.exr" } else { "out.ply" });
            let res = gtex().arg("convert").arg(&bad).arg(&out).arg("-q").output().unwrap();
            let stderr = String::from_utf8_lossy(&res.stderr);
            assert!(!stderr.contains("panicked"), "{name}, {what}: panic: {stderr}");
            match res.status.code() {
                Some(0) => {
                    match formats::read(&out).unwrap_or_else(|e| panic!("{name}, {what}: output unreadable: {e}")) {
                        formats::Asset::Splats(s, _) => s.check().unwrap(),
                        formats::Asset::Texture(t) => assert!(t.validate().is_ok()),
                    }
                    std::fs::remove_file(&out).unwrap();
                }
                Some(1) => {
                    assert!(!out.exists(), "{name}, {what}: failed run left {}", out.display());
                    assert_eq!(stderr.trim_end().lines().count(), 1, "{name}, {what}: error is not one line: {stderr}");
                    assert!(stderr.starts_with("gtex: error: ") && stderr.contains(&format!("bad{k}-")), "{name}, {what}: {stderr}");
                }
                other => panic!("{name}, {what}: exit status {other:?}: {stderr}"),
            }
            std::fs::remove_file(&bad).unwrap();
            let left: Vec<_> = std::fs::read_dir(&work).unwrap().map(|e| e.unwrap().file_name()).collect();
            assert!(left.is_empty(), "{name}, {what}: files left behind: {left:?}");
        }
    }
}

#[test]
fn unknown_and_empty_files_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    for (name, content) in
        [("empty.ply", &b""[..]), ("garbage.spz", b"\x00\x01\x02garbage"), ("notes.txt", b"hello"), ("x.exr", b"v/1\x01")]
    {
        let p = dir.path().join(name);
        std::fs::write(&p, content).unwrap();
        let res = gtex().arg("info").arg(&p).output().unwrap();
        assert_eq!(res.status.code(), Some(1), "{name}");
        let stderr = String::from_utf8_lossy(&res.stderr);
        assert!(stderr.contains(name), "{name}: {stderr}");
    }
    let res = gtex().args(["info", "/nonexistent/file.ply"]).output().unwrap();
    assert_eq!(res.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&res.stderr).contains("/nonexistent/file.ply"));
}

#[test]
fn header_lies_do_not_allocate_unbounded_memory() {
    // A vertex count of 10^15 must be refused by the size check, not attempted.
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("huge.ply");
    std::fs::write(&p, b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000000\nproperty float x\nend_header\n\0\0\0\0")
        .unwrap();
    let e = formats::read(&p).unwrap_err().to_string();
    assert!(e.contains("truncated"), "{e}");
    let p = dir.path().join("huge_ascii.ply");
    std::fs::write(&p, b"ply\nformat ascii 1.0\nelement vertex 1000000000000000\nproperty float x\nend_header\n1 2 3\n").unwrap();
    assert!(formats::read(&p).is_err());
}

#[test]
fn mesh_loaders_never_panic_on_corrupt_input() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["spot.obj", "bunny_2k.ply", "Duck.glb", "BoxTextured.glb", "wallhole.obj"] {
        let src = data().join("meshes").join(name);
        let bytes = std::fs::read(&src).unwrap();
        for (k, (what, data)) in mutations(&bytes, 41).into_iter().enumerate() {
            let p = dir.path().join(format!("m{k}-{name}"));
            std::fs::write(&p, &data).unwrap();
            match std::panic::catch_unwind(|| gtex::mesh::load(&p)) {
                Err(_) => panic!("{name}, {what}: mesh loader panicked"),
                Ok(Ok((m, _))) => m.check_finite().unwrap_or_else(|e| panic!("{name}, {what}: {e}")),
                Ok(Err(e)) => assert!(e.to_string().contains(name) && !e.to_string().contains('\n'), "{name}, {what}: {e}"),
            }
        }
    }
}
