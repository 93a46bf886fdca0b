//! Read throughput of the capture readers against `cat FILE > /dev/null`, measured in the same
//! run on the same (page-cached) files. Run with `cargo bench --bench read`.

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn best_of(runs: usize, mut f: impl FnMut()) -> Duration {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .min()
        .unwrap_or_default()
}

fn main() {
    if !std::env::args().any(|a| a == "--bench") {
        println!("read benchmark: run it with `cargo bench --bench read`");
        return;
    }
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/splats");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir).expect("../shared/data/splats").map(|e| e.unwrap().path()).collect();
    files.sort();
    println!("{:<34} {:>9} {:>9} {:>11} {:>11} {:>8} {:>10}", "file", "MB", "splats", "gtex MB/s", "cat MB/s", "ratio", "Msplats/s");
    for f in files {
        let bytes = std::fs::metadata(&f).unwrap().len() as f64 / 1e6;
        let runs = 15;
        let mut count = 0;
        let ours = best_of(runs, || {
            let (s, _) = gtex::formats::read_splats(&f).expect("read");
            count = s.len();
        });
        let cat = best_of(runs, || {
            let st = Command::new("cat").arg(&f).stdout(Stdio::null()).status().expect("cat");
            assert!(st.success());
        });
        let (a, b) = (bytes / ours.as_secs_f64(), bytes / cat.as_secs_f64());
        println!(
            "{:<34} {:>9.2} {:>9} {:>11.1} {:>11.1} {:>8.2} {:>10.1}",
            f.file_name().unwrap().to_string_lossy(),
            bytes,
            count,
            a,
            b,
            a / b,
            count as f64 / ours.as_secs_f64() / 1e6
        );
    }
    println!("(best of 15 runs each; cat includes its process start, ~1 ms, which dominates small files)");
}
