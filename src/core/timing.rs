//! Stage timings for profiling, printed to stderr when `GTEX_CPU_TIMINGS=1` (the CPU stages:
//! the renderer's project/sort/bin/raster, the bake's synthesizer/plan/fill). Off by default;
//! they never change a result.

use std::time::Instant;

/// A stopwatch that prints the time of each stage as it ends (when enabled).
pub struct Laps {
    label: &'static str,
    t0: Option<Instant>,
}

impl Laps {
    /// Enabled when the environment variable `GTEX_CPU_TIMINGS` is set and not `0`.
    pub fn new(label: &'static str) -> Laps {
        Laps { label, t0: std::env::var_os("GTEX_CPU_TIMINGS").filter(|v| v != "0").map(|_| Instant::now()) }
    }

    /// Prints the time since the previous stage ended, and starts the next.
    pub fn lap(&mut self, stage: &str) {
        if let Some(t0) = self.t0 {
            eprintln!("{} stage {stage:<12} {:8.2} ms", self.label, t0.elapsed().as_secs_f64() * 1e3);
            self.t0 = Some(Instant::now());
        }
    }
}
