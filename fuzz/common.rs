//! Shared by every target: seeds read once, then `gtex::fuzzing::materialize` (raw bytes, or a
//! structure-aware edit of a real file that libFuzzer's coverage steers) and `run_target`.

use std::sync::OnceLock;

fn seeds(target: &str) -> &'static [Vec<u8>] {
    static SEEDS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let data = std::env::var("GTEX_FUZZ_DATA").unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/../../shared/data").into());
        let own = std::env::var("GTEX_FUZZ_SEEDS").unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/seeds").into());
        gtex::fuzzing::seed_files(target)
            .iter()
            .filter_map(|f| match f.strip_prefix("gtex:") {
                Some(n) => std::fs::read(format!("{own}/{n}")).ok(),
                None => std::fs::read(format!("{data}/{f}")).ok(),
            })
            .collect()
    })
}

pub fn one(target: &str, data: &[u8]) {
    let bytes = gtex::fuzzing::materialize(target, data, seeds(target));
    gtex::fuzzing::run_target(target, &bytes);
}
