//! Every convention gtex uses, in one place.
//!
//! Nothing else in the crate converts between activation domains, quaternion orders or SH
//! layouts by hand: it calls the functions here. ARCHITECTURE.md names this module as the
//! single source of truth.
//!
//! | what | inside gtex | at the edges |
//! |---|---|---|
//! | quaternion | [`glam::Quat`] (x, y, z, w), unit length | INRIA PLY `rot_0..3` = w, x, y, z; glTF x, y, z, w |
//! | scale | linear (standard deviation of the Gaussian along its axes); f64 in [`crate::Splats`] | PLY: natural log |
//! | opacity | linear, in [0, 1]; f64 in [`crate::Splats`] | PLY: logit |
//! | SH | coefficient-major RGB triples, DC first, 3DGS signs and basis order | PLY `f_rest` channel-major |
//! | colour | display-referred: colour = 0.5 + Σ SH terms ([`SH_C0`] for the DC term) | |
//!
//! The activations are computed in f64 so that a value read from a PLY and written back lands
//! on the same f32 (see [`log_scale`] and [`opacity_logit`]). Linear opacity and scale are
//! *held* in f64 in [`crate::Splats`]: near 1 an f32 has only 2⁻²⁴ of absolute resolution, so
//! logits above ~1 and log scales within ±1 would lose their last bits in f32, and a PLY → PLY
//! conversion could not be exact. Stages that compute (render, bake) cast to f32 at the point
//! of use.

use glam::Quat;

/// The degree-0 real SH basis constant 1 / (2 √π).
pub const SH_C0: f32 = 0.282_094_8;

/// Largest finite opacity logit gtex keeps. `sigmoid(±LOGIT_LIMIT)` is `1 ∓ 4.5e-5`-ish in f32;
/// ±inf logits (seen in real captures, e.g. a packed alpha of exactly 1.0) clamp to it.
pub const LOGIT_LIMIT: f32 = 20.0;

/// Number of SH coefficients per colour channel for `degree` (0..=3): (degree + 1)².
pub const fn sh_coeffs(degree: u8) -> usize {
    (degree as usize + 1) * (degree as usize + 1)
}

/// SH degree for a given number of coefficients per channel, if it is a complete degree 0..=3.
pub fn sh_degree_for_coeffs(n: usize) -> Option<u8> {
    (0u8..=3).find(|&d| sh_coeffs(d) == n)
}

/// Logistic sigmoid: logit → linear opacity (f64, see the module docs).
pub fn sigmoid(logit: f32) -> f64 {
    1.0 / (1.0 + (-(logit as f64)).exp())
}

/// Inverse of [`sigmoid`]: linear opacity → logit, finite for every input (clamped to ±[`LOGIT_LIMIT`]).
pub fn opacity_logit(opacity: f64) -> f32 {
    let o = opacity;
    let l = (o / (1.0 - o)).ln();
    (l as f32).clamp(-LOGIT_LIMIT, LOGIT_LIMIT)
}

/// Log scale (PLY) → linear scale (f64, see the module docs).
pub fn exp_scale(log_scale: f32) -> f64 {
    (log_scale as f64).exp()
}

/// Log scales → linear scales, per axis.
pub fn exp_scales(log: [f32; 3]) -> glam::DVec3 {
    glam::DVec3::from_array(log.map(exp_scale))
}

/// Linear scale → log scale (PLY). Zero maps to the most negative finite f32 rather than −inf.
pub fn log_scale(scale: f64) -> f32 {
    if scale <= 0.0 {
        return f32::MIN;
    }
    scale.ln() as f32
}

/// Quaternion from INRIA PLY order (w, x, y, z), *not* normalised.
pub fn quat_from_wxyz(w: f32, x: f32, y: f32, z: f32) -> Quat {
    Quat::from_xyzw(x, y, z, w)
}

/// Quaternion to INRIA PLY order (w, x, y, z).
pub fn quat_to_wxyz(q: Quat) -> [f32; 4] {
    [q.w, q.x, q.y, q.z]
}

/// Normalise a quaternion read from a file. Returns `None` for a zero, tiny or non-finite one
/// (the caller reports it with its index). A quaternion already unit to within f32 rounding is
/// returned unchanged, so canonical files round-trip bit-exactly.
pub fn normalize_quat(q: Quat) -> Option<Quat> {
    let n2 = (q.x as f64).powi(2) + (q.y as f64).powi(2) + (q.z as f64).powi(2) + (q.w as f64).powi(2);
    if !n2.is_finite() || n2 < 1e-24 {
        return None;
    }
    if (n2 - 1.0).abs() <= 4.0 * f32::EPSILON as f64 {
        return Some(q);
    }
    let inv = 1.0 / n2.sqrt();
    Some(Quat::from_xyzw((q.x as f64 * inv) as f32, (q.y as f64 * inv) as f32, (q.z as f64 * inv) as f32, (q.w as f64 * inv) as f32))
}

/// Converts one splat's SH from PLY layout (`f_dc_0..2`, then `f_rest` channel-major: all R
/// coefficients 1.., then all G, then all B) into gtex's coefficient-major RGB triples.
/// `rest.len()` must be `3 * (n - 1)` and `out.len()` must be `n`.
pub fn sh_from_ply(dc: [f32; 3], rest: &[f32], out: &mut [[f32; 3]]) {
    let n = out.len();
    debug_assert_eq!(rest.len(), 3 * (n - 1));
    out[0] = dc;
    let per = n - 1;
    for k in 1..n {
        out[k] = [rest[k - 1], rest[per + k - 1], rest[2 * per + k - 1]];
    }
}

/// Inverse of [`sh_from_ply`]: returns `dc` and fills `rest` channel-major.
pub fn sh_to_ply(coeffs: &[[f32; 3]], rest: &mut [f32]) -> [f32; 3] {
    let n = coeffs.len();
    let per = n - 1;
    for k in 1..n {
        for c in 0..3 {
            rest[c * per + k - 1] = coeffs[k][c];
        }
    }
    coeffs[0]
}

/// Display colour of the DC term alone: 0.5 + C0 · dc.
pub fn dc_to_color(dc: f32) -> f32 {
    0.5 + SH_C0 * dc
}

/// sRGB-encoded display value → linear (IEC 61966-2-1), input clamped to [0, 1]: glTF's
/// `COLOR_0` and `baseColorFactor` are linear, splat colours display values.
pub fn srgb_to_linear(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Inverse of [`srgb_to_linear`].
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Inverse of [`dc_to_color`].
pub fn color_to_dc(color: f32) -> f32 {
    (color - 0.5) / SH_C0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn activations_round_trip_on_f32_in_the_common_range() {
        // Log scales seen in captures lie in [-23.5, 2]; logits in [-13.8, 16.7].
        let mut worst_scale = 0u32;
        let mut worst_logit = 0u32;
        for i in 0..20_000 {
            let x = -23.5 + 25.5 * (i as f32 / 20_000.0);
            let back = log_scale(exp_scale(x));
            {
                worst_scale = worst_scale.max((back.to_bits() as i64 - x.to_bits() as i64).unsigned_abs() as u32);
            }
            let l = -13.8 + 30.5 * (i as f32 / 20_000.0);
            let back = opacity_logit(sigmoid(l));
            {
                worst_logit = worst_logit.max((back.to_bits() as i64 - l.to_bits() as i64).unsigned_abs() as u32);
            }
        }
        assert_eq!(worst_scale, 0, "log/exp scale round trip must be exact");
        assert_eq!(worst_logit, 0, "logit round trip off by {worst_logit} ulp");
    }

    #[test]
    fn infinite_logits_clamp() {
        assert_eq!(sigmoid(f32::INFINITY), 1.0);
        assert_eq!(sigmoid(f32::NEG_INFINITY), 0.0);
        assert_eq!(opacity_logit(1.0), LOGIT_LIMIT);
        assert_eq!(opacity_logit(0.0), -LOGIT_LIMIT);
    }

    #[test]
    fn sh_layout_round_trip() {
        let rest: Vec<f32> = (0..45).map(|v| v as f32).collect();
        let mut c = vec![[0.0; 3]; 16];
        sh_from_ply([100.0, 101.0, 102.0], &rest, &mut c);
        assert_eq!(c[0], [100.0, 101.0, 102.0]);
        assert_eq!(c[1], [0.0, 15.0, 30.0]);
        assert_eq!(c[15], [14.0, 29.0, 44.0]);
        let mut back = vec![0.0; 45];
        let dc = sh_to_ply(&c, &mut back);
        assert_eq!(dc, [100.0, 101.0, 102.0]);
        assert_eq!(back, rest);
    }

    #[test]
    fn quaternion_normalisation() {
        assert!(normalize_quat(Quat::from_xyzw(0.0, 0.0, 0.0, 0.0)).is_none());
        assert!(normalize_quat(Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0)).is_none());
        let q = normalize_quat(quat_from_wxyz(3.0, 0.0, 4.0, 0.0)).unwrap();
        assert!((q.length() - 1.0).abs() < 1e-6);
        assert_eq!(quat_to_wxyz(q), [0.6, 0.0, 0.8, 0.0]);
        let unit = Quat::from_xyzw(0.0, 0.6, 0.0, 0.8);
        assert_eq!(normalize_quat(unit).unwrap(), unit);
    }
}
