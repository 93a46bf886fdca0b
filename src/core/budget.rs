//! The memory budget: every stage that allocates in proportion to what a file or an argument asks
//! for estimates that allocation first and refuses, in one line with the estimate, above the
//! limit, instead of exhausting the machine.

use crate::error::BudgetError;

/// Share of the machine's memory a run may plan to use when no limit is given.
pub const DEFAULT_SHARE: f64 = 0.5;

/// A limit on planned allocations, in bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryBudget(pub u64);

impl Default for MemoryBudget {
    /// [`DEFAULT_SHARE`] of the machine's memory (`MemTotal` of /proc/meminfo; 8 GB where that
    /// cannot be read).
    fn default() -> Self {
        let total = std::fs::read_to_string("/proc/meminfo")
            .ok()
            .and_then(|t| t.lines().find(|l| l.starts_with("MemTotal:")).and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok()))
            .map(|kb| kb * 1024)
            .unwrap_or(16 << 30);
        MemoryBudget((total as f64 * DEFAULT_SHARE) as u64)
    }
}

impl std::str::FromStr for MemoryBudget {
    type Err = String;
    /// `123456` (bytes), `500M`, `4G` (also `k`, `T`; powers of 1024; a trailing `B` is allowed).
    fn from_str(s: &str) -> Result<MemoryBudget, String> {
        let t = s.trim().trim_end_matches(['B', 'b']);
        let (num, mult) = match t.chars().last() {
            Some('k' | 'K') => (&t[..t.len() - 1], 1u64 << 10),
            Some('m' | 'M') => (&t[..t.len() - 1], 1 << 20),
            Some('g' | 'G') => (&t[..t.len() - 1], 1 << 30),
            Some('t' | 'T') => (&t[..t.len() - 1], 1 << 40),
            _ => (t, 1),
        };
        let v: f64 = num.trim().parse().map_err(|_| format!("'{s}' is not a memory size (e.g. 500M, 4G)"))?;
        if !(v > 0.0 && v.is_finite()) {
            return Err(format!("'{s}': a memory size must be positive"));
        }
        Ok(MemoryBudget((v * mult as f64).min(u64::MAX as f64) as u64))
    }
}

impl MemoryBudget {
    /// Refuses `estimate` bytes for `what` above the limit (the one budget check every stage uses).
    pub fn check(&self, what: &str, estimate: f64) -> Result<(), BudgetError> {
        if estimate.is_finite() && estimate <= self.0 as f64 {
            return Ok(());
        }
        Err(BudgetError { what: what.to_string(), estimate: estimate.min(u64::MAX as f64) as u64, limit: self.0 })
    }
}

/// Bytes one Gaussian of SH degree `degree` costs through a stage that collects and then writes
/// splats: the `Splats` columns (f32 position, f64 scale and opacity, quaternion, SH), counted
/// twice for the per-part collection and the concatenation, plus the output buffer.
pub fn splat_bytes(degree: u8) -> f64 {
    let per = crate::core::convention::sh_coeffs(degree) as f64;
    let columns = 12.0 + 24.0 + 16.0 + 8.0 + 12.0 * per;
    2.0 * columns + (44.0 + 12.0 * per)
}

/// Bytes one texel of a texture of SH degree `degree` costs (columns, plus the encoder's copy).
pub fn texel_bytes(degree: u8) -> f64 {
    let per = crate::core::convention::sh_coeffs(degree) as f64;
    2.0 * (12.0 + 12.0 + 16.0 + 4.0 + 12.0 * per)
}
