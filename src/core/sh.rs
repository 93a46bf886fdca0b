//! Real spherical harmonics as 3DGS uses them (degree ≤ 3): basis evaluation and rotation.
//!
//! Basis order and signs are those of the reference 3DGS rasterizer (and therefore of every
//! INRIA PLY): coefficient 0 is the DC term, then for degree 1 the terms −C1·y, C1·z, −C1·x,
//! and so on. Colour for a view direction `d` (unit, from the camera towards the splat) is
//! `max(0, 0.5 + Σₖ cₖ·Yₖ(d))`.

use nalgebra::DMatrix;
use std::sync::OnceLock;

pub const C0: f64 = 0.282_094_791_773_878_14;
pub const C1: f64 = 0.488_602_511_902_919_9;
pub(crate) const C2: [f64; 5] =
    [1.092_548_430_592_079_2, -1.092_548_430_592_079_2, 0.315_391_565_252_520_05, -1.092_548_430_592_079_2, 0.546_274_215_296_039_6];
pub(crate) const C3: [f64; 7] = [
    -0.590_043_589_926_643_5,
    2.890_611_442_640_554,
    -0.457_045_799_464_465_8,
    0.373_176_332_590_115_4,
    -0.457_045_799_464_465_8,
    1.445_305_721_320_277,
    -0.590_043_589_926_643_5,
];

/// The 16 basis values at unit direction `d` (degree 3; lower degrees use a prefix).
pub fn basis(d: [f64; 3]) -> [f64; 16] {
    let [x, y, z] = d;
    let (xx, yy, zz, xy, yz, xz) = (x * x, y * y, z * z, x * y, y * z, x * z);
    [
        C0,
        -C1 * y,
        C1 * z,
        -C1 * x,
        C2[0] * xy,
        C2[1] * yz,
        C2[2] * (2.0 * zz - xx - yy),
        C2[3] * xz,
        C2[4] * (xx - yy),
        C3[0] * y * (3.0 * xx - yy),
        C3[1] * xy * z,
        C3[2] * y * (4.0 * zz - xx - yy),
        C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
        C3[4] * x * (4.0 * zz - xx - yy),
        C3[5] * z * (xx - yy),
        C3[6] * x * (xx - 3.0 * yy),
    ]
}

/// f32 basis values for the renderer's hot loop (same formulas as [`basis`]).
#[inline]
pub fn basis_f32(d: [f32; 3], out: &mut [f32; 16]) {
    let [x, y, z] = d;
    let (xx, yy, zz, xy, yz, xz) = (x * x, y * y, z * z, x * y, y * z, x * z);
    *out = [
        C0 as f32,
        -(C1 as f32) * y,
        C1 as f32 * z,
        -(C1 as f32) * x,
        C2[0] as f32 * xy,
        C2[1] as f32 * yz,
        C2[2] as f32 * (2.0 * zz - xx - yy),
        C2[3] as f32 * xz,
        C2[4] as f32 * (xx - yy),
        C3[0] as f32 * y * (3.0 * xx - yy),
        C3[1] as f32 * xy * z,
        C3[2] as f32 * y * (4.0 * zz - xx - yy),
        C3[3] as f32 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
        C3[4] as f32 * x * (4.0 * zz - xx - yy),
        C3[5] as f32 * z * (xx - yy),
        C3[6] as f32 * x * (xx - 3.0 * yy),
    ];
}

/// Colour of one splat's coefficients seen along unit direction `d` (3DGS: 0.5 offset, clamped
/// at zero).
pub fn eval(coeffs: &[[f32; 3]], d: [f32; 3]) -> [f32; 3] {
    let mut b = [0.0f32; 16];
    basis_f32(d, &mut b);
    let mut c = [0.5f32; 3];
    for (k, co) in coeffs.iter().enumerate() {
        for ch in 0..3 {
            c[ch] += b[k] * co[ch];
        }
    }
    c.map(|v| v.max(0.0))
}

/// Fixed, well-spread sample directions (a Fibonacci sphere) used to fit rotation matrices.
fn sample_dirs() -> &'static Vec<[f64; 3]> {
    static DIRS: OnceLock<Vec<[f64; 3]>> = OnceLock::new();
    DIRS.get_or_init(|| {
        let n = 32;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        (0..n)
            .map(|i| {
                let y = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - y * y).sqrt();
                let t = golden * i as f64;
                [r * t.cos(), y, r * t.sin()]
            })
            .collect()
    })
}

/// Pseudo-inverses of the per-band sample matrices, `pinv(A_l)` with `A_l[k][m] = Y_{l,m}(d_k)`.
fn band_pinvs() -> &'static [DMatrix<f64>; 3] {
    static P: OnceLock<[DMatrix<f64>; 3]> = OnceLock::new();
    P.get_or_init(|| {
        let dirs = sample_dirs();
        std::array::from_fn(|b| {
            let l = b + 1;
            let (lo, n) = (l * l, 2 * l + 1);
            let a = DMatrix::from_fn(dirs.len(), n, |k, m| basis(dirs[k])[lo + m]);
            // A has full column rank for these directions; the SVD cannot fail to invert it.
            a.pseudo_inverse(1e-12).unwrap_or_else(|_| DMatrix::zeros(n, dirs.len()))
        })
    })
}

/// Rotation of SH coefficients: block-diagonal per band (DC is invariant).
#[derive(Clone, Debug)]
pub struct ShRotation {
    /// `bands[l-1]` is the (2l+1)² matrix of band l, row-major.
    bands: [Vec<f64>; 3],
}

impl ShRotation {
    /// The coefficient transform that goes with rotating the scene by `r` (a proper rotation
    /// matrix, applied as p' = r·p): the rotated coefficients c' give the same colour along r·d as
    /// the original ones along d.
    ///
    /// Band-limited functions of one band stay in that band under rotation, so sampling the
    /// rotated basis at a few directions and solving in least squares is exact:
    /// `M_l = pinv(A_l) · B_l` with `B_l[k][m] = Y_{l,m}(rᵀ d_k)`.
    pub fn new(r: glam::DMat3) -> ShRotation {
        let dirs = sample_dirs();
        let rt = r.transpose();
        let pinvs = band_pinvs();
        let bands = std::array::from_fn(|b| {
            let l = b + 1;
            let (lo, n) = (l * l, 2 * l + 1);
            let bm = DMatrix::from_fn(dirs.len(), n, |k, m| {
                let d = rt * glam::DVec3::from_array(dirs[k]);
                basis(d.to_array())[lo + m]
            });
            let m = &pinvs[b] * bm;
            (0..n * n).map(|i| m[(i / n, i % n)]).collect()
        });
        ShRotation { bands }
    }

    /// The band matrices of bands 1, 2 and 3 (3², 5² and 7² entries, row-major), concatenated.
    pub fn band_matrices(&self) -> Vec<f64> {
        self.bands.iter().flatten().copied().collect()
    }

    /// Rotates one splat's coefficients in place (any degree ≤ 3).
    pub fn apply(&self, coeffs: &mut [[f32; 3]]) {
        rotate(&self.bands, coeffs)
    }
}

/// [`ShRotation::apply`]: per band, `c'ᵢ = Σⱼ Mᵢⱼ cⱼ` in f64, the three channels (padded to four)
/// as one vector. Compiled for AVX2 besides the baseline and picked at run time; every version
/// does the same operations in the same order (no fused multiply-add), so gives the same bits.
#[multiversion::multiversion(targets("x86_64+avx2+fma", "x86_64+sse4.1"))]
fn rotate(bands: &[Vec<f64>; 3], coeffs: &mut [[f32; 3]]) {
    /// One band of `N` coefficients (a fixed size, so the loops unroll).
    #[inline(always)]
    fn band<const N: usize>(m: &[f64], c: &mut [[f32; 3]]) {
        let (m, c) = (&m[..N * N], &mut c[..N]);
        let src: [[f64; 4]; N] = std::array::from_fn(|j| [c[j][0] as f64, c[j][1] as f64, c[j][2] as f64, 0.0]);
        for i in 0..N {
            let mut acc = [0.0f64; 4];
            for j in 0..N {
                for k in 0..4 {
                    acc[k] += m[i * N + j] * src[j][k];
                }
            }
            c[i] = [acc[0] as f32, acc[1] as f32, acc[2] as f32];
        }
    }
    let per = coeffs.len();
    if per >= 4 {
        band::<3>(&bands[0], &mut coeffs[1..4]);
    }
    if per >= 9 {
        band::<5>(&bands[1], &mut coeffs[4..9]);
    }
    if per >= 16 {
        band::<7>(&bands[2], &mut coeffs[9..16]);
    }
}

/// Energy (sum of squares over RGB) of each band 0..=degree of one splat's coefficients.
pub fn band_energy(coeffs: &[[f32; 3]]) -> Vec<f64> {
    let mut e = Vec::new();
    let mut l = 0;
    while (l + 1) * (l + 1) <= coeffs.len() {
        e.push(coeffs[l * l..(l + 1) * (l + 1)].iter().flatten().map(|v| (*v as f64).powi(2)).sum());
        l += 1;
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DMat3, DVec3};

    fn dot(c: &[[f32; 3]], d: [f64; 3]) -> [f64; 3] {
        let b = basis(d);
        let mut o = [0.0; 3];
        for (k, co) in c.iter().enumerate() {
            for ch in 0..3 {
                o[ch] += b[k] * co[ch] as f64;
            }
        }
        o
    }

    #[test]
    fn rotated_coefficients_evaluate_like_rotated_directions() {
        let coeffs: Vec<[f32; 3]> = (0..16).map(|k| [(k as f32 * 0.37).sin(), (k as f32 * 0.11).cos(), 0.1 * k as f32]).collect();
        for (axis, angle) in [(DVec3::X, 0.7), (DVec3::new(1.0, 2.0, -0.5).normalize(), 2.1), (DVec3::Z, std::f64::consts::PI)] {
            let r = DMat3::from_axis_angle(axis, angle);
            let mut rot = coeffs.clone();
            ShRotation::new(r).apply(&mut rot);
            assert_eq!(rot[0], coeffs[0], "DC is invariant");
            for k in 0..50 {
                let d = DVec3::new((k as f64 * 1.3).sin(), (k as f64 * 0.7).cos(), (k as f64 * 0.3).sin() - 0.2).normalize();
                let before = dot(&coeffs, d.to_array());
                let after = dot(&rot, (r * d).to_array());
                for c in 0..3 {
                    assert!((before[c] - after[c]).abs() < 1e-5, "{axis} {angle}: {before:?} vs {after:?}");
                }
            }
        }
    }

    #[test]
    fn identity_rotation_keeps_coefficients() {
        let coeffs: Vec<[f32; 3]> = (0..9).map(|k| [k as f32, -(k as f32), 0.5]).collect();
        let mut c = coeffs.clone();
        ShRotation::new(DMat3::IDENTITY).apply(&mut c);
        for (a, b) in c.iter().zip(&coeffs) {
            for ch in 0..3 {
                assert!((a[ch] - b[ch]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn eval_matches_the_dc_convention() {
        let c = [[crate::core::convention::color_to_dc(0.8), 0.0, crate::core::convention::color_to_dc(-0.2)]];
        let col = eval(&c, [0.0, 0.0, 1.0]);
        assert!((col[0] - 0.8).abs() < 1e-6 && col[1] == 0.5 && col[2] == 0.0);
    }
}
