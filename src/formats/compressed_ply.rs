//! PlayCanvas / SuperSplat compressed PLY.
//!
//! Layout (as written by SuperSplat and splat-transform): `element chunk C` of float bounds,
//! `element vertex N` of four packed `uint`s, optionally `element sh N` of `uchar f_rest_*`.
//! Vertex `i` belongs to chunk `i / 256`. Chunk properties are read by name and may come in
//! any order; the colour bounds (`min_r` … `max_b`) are optional.
//!
//! Decoding, per vertex:
//! - `packed_position`, `packed_scale`: 11-10-11 bit unorms (x in bits 31..21, y 20..11,
//!   z 10..0), each lerped between the chunk's min and max; scale bounds are *log* scales.
//! - `packed_color`: 8-8-8-8 (r high byte … opacity low byte). Colour is lerped between the
//!   chunk's colour bounds (display space 0.5 + C0·f_dc) or taken as is without them; the low
//!   byte is the linear opacity itself (not chunk-scaled). A byte of 255 is opacity 1.0, logit
//!   +inf in the original; it is kept as opacity 1.0 and counted as clamped.
//! - `packed_rotation`: index of the dropped largest component in bits 31..30, counted in PLY
//!   order (0 = w, 1 = x, 2 = y, 3 = z), then the other three in ascending order as 10-bit
//!   unorms mapped to [−1/√2, 1/√2]; the dropped one is √(1 − Σ²).
//! - `sh` bytes: `((b + 0.5) / 256 − 0.5) · 8` (0 and 255 map to the ends, ±4), the exact
//!   inverse of the writers' truncation; `f_rest` channel-major as in float PLY.

use crate::core::convention as cv;
use crate::core::splats::{Sh, Splats};
use crate::error::{bad, ParseError};
use crate::formats::ply::{self, ColumnData, Header};
use crate::formats::ReadReport;
use glam::{Quat, Vec3};

/// Vertices per chunk.
pub const CHUNK: usize = 256;

/// Whether a PLY header describes a compressed PLY.
pub fn is_compressed(h: &Header) -> bool {
    h.element("chunk").is_some() && h.element("vertex").is_some_and(|v| v.prop("packed_position").is_some())
}

fn unorm(v: u32, bits: u32) -> f32 {
    (v & ((1 << bits) - 1)) as f32 / ((1u32 << bits) - 1) as f32
}

fn unpack_111011(v: u32) -> Vec3 {
    Vec3::new(unorm(v >> 21, 11), unorm(v >> 11, 10), unorm(v, 11))
}

fn lerp(a: Vec3, b: Vec3, t: Vec3) -> Vec3 {
    a * (Vec3::ONE - t) + b * t
}

/// Decodes a packed rotation into (w, x, y, z) PLY order, then into a unit [`Quat`].
fn unpack_rotation(v: u32) -> Quat {
    let f = |shift: u32| (unorm(v >> shift, 10) - 0.5) * std::f32::consts::SQRT_2;
    let (a, b, c) = (f(20), f(10), f(0));
    let m = (1.0 - (a * a + b * b + c * c)).max(0.0).sqrt();
    let wxyz = match v >> 30 {
        0 => [m, a, b, c],
        1 => [a, m, b, c],
        2 => [a, b, m, c],
        _ => [a, b, c, m],
    };
    cv::quat_from_wxyz(wxyz[0], wxyz[1], wxyz[2], wxyz[3])
}

/// Reads a compressed PLY.
pub fn read(bytes: &[u8], header: &Header, report: &mut ReadReport) -> Result<Splats, ParseError> {
    let tables = ply::read_tables(bytes, header, &|n| matches!(n, "chunk" | "vertex" | "sh"))?;
    let find = |name: &str| tables.iter().find(|(n, _)| n == name).map(|(_, t)| t);
    let chunk = find("chunk").ok_or_else(|| ParseError("compressed PLY has no 'chunk' element".into()))?;
    let vertex = find("vertex").ok_or_else(|| ParseError("compressed PLY has no 'vertex' element".into()))?;
    let n = vertex.count;
    if chunk.count != n.div_ceil(CHUNK) {
        return bad(format!("compressed PLY: {} chunks for {n} vertices (expected {})", chunk.count, n.div_ceil(CHUNK)));
    }
    let cf = |name: &str| -> Result<Vec<f32>, ParseError> {
        chunk.scalar(name).map(ColumnData::to_f32).ok_or_else(|| ParseError(format!("compressed PLY: chunk property '{name}' is missing")))
    };
    let v3 = |prefix: &str, suffix: [&str; 3]| -> Result<Vec<Vec3>, ParseError> {
        let [a, b, c] = suffix.map(|s| cf(&format!("{prefix}{s}")));
        let (a, b, c) = (a?, b?, c?);
        Ok((0..chunk.count).map(|k| Vec3::new(a[k], b[k], c[k])).collect())
    };
    let pmin = v3("min_", ["x", "y", "z"])?;
    let pmax = v3("max_", ["x", "y", "z"])?;
    let smin = v3("min_scale_", ["x", "y", "z"])?;
    let smax = v3("max_scale_", ["x", "y", "z"])?;
    let colour_bounds =
        if chunk.scalar("min_r").is_some() { Some((v3("min_", ["r", "g", "b"])?, v3("max_", ["r", "g", "b"])?)) } else { None };
    let packed = |name: &str| -> Result<Vec<u32>, ParseError> {
        let c = vertex.scalar(name).ok_or_else(|| ParseError(format!("compressed PLY: vertex property '{name}' is missing")))?;
        Ok((0..n).map(|i| c.get(i) as u32).collect())
    };
    let (pp, pr, ps, pc) = (packed("packed_position")?, packed("packed_rotation")?, packed("packed_scale")?, packed("packed_color")?);

    let (degree, rest) = match find("sh") {
        None => (0u8, Vec::new()),
        Some(sh) => {
            if sh.count != n {
                return bad(format!("compressed PLY: 'sh' element has {} rows for {n} vertices", sh.count));
            }
            let k = sh.scalars.len();
            let degree = cv::sh_degree_for_coeffs(k / 3 + 1)
                .filter(|_| k % 3 == 0 && k > 0)
                .ok_or_else(|| ParseError(format!("compressed PLY: {k} SH bytes per vertex is not 9, 24 or 45")))?;
            let cols: Vec<&ColumnData> = (0..k)
                .map(|j| {
                    sh.scalar(&format!("f_rest_{j}")).ok_or_else(|| ParseError(format!("compressed PLY: sh property 'f_rest_{j}' missing")))
                })
                .collect::<Result<_, _>>()?;
            (degree, cols)
        }
    };
    let per = cv::sh_coeffs(degree);
    let mut s = Splats::with_capacity(n, degree);
    s.sh = Sh::zeros(degree, n);
    let mut rest_row = vec![0.0f32; 3 * (per - 1)];
    for i in 0..n {
        let c = i / CHUNK;
        s.positions.push(lerp(pmin[c], pmax[c], unpack_111011(pp[i])));
        let log_s = lerp(smin[c], smax[c], unpack_111011(ps[i]));
        s.scales.push(cv::exp_scales(log_s.to_array()));
        s.rotations.push(unpack_rotation(pr[i]));
        let col = pc[i];
        let t = Vec3::new(unorm(col >> 24, 8), unorm(col >> 16, 8), unorm(col >> 8, 8));
        let rgb = match &colour_bounds {
            Some((lo, hi)) => lerp(lo[c], hi[c], t),
            None => t,
        };
        let alpha = unorm(col, 8);
        if alpha >= 1.0 || alpha <= 0.0 {
            // The original logit is ±inf: keep the linear value, count it as clamped.
            report.clamped_opacity += 1;
        }
        s.opacities.push(alpha as f64);
        for (j, colm) in rest.iter().enumerate() {
            let b = colm.get(i);
            rest_row[j] = match b as u32 {
                0 => -4.0,
                255 => 4.0,
                b => ((b as f32 + 0.5) / 256.0 - 0.5) * 8.0,
            };
        }
        let dc = [cv::color_to_dc(rgb.x), cv::color_to_dc(rgb.y), cv::color_to_dc(rgb.z)];
        cv::sh_from_ply(dc, &rest_row, &mut s.sh.coeffs[i * per..(i + 1) * per]);
    }
    report.finish(&mut s)?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotation_index_counts_in_ply_order() {
        // idx 0 (w dropped), a = b = c = 0 → identity.
        let mid = 511u32; // (511/1023 - 0.5)·√2 ≈ -0.0007
        let v = (mid << 20) | (mid << 10) | mid;
        let q = unpack_rotation(v);
        assert!((q.w - 1.0).abs() < 1e-5, "{q:?}");
        // idx 3 (z dropped) with the others ~0 → z ≈ 1.
        let q = unpack_rotation((3 << 30) | v);
        assert!((q.z - 1.0).abs() < 1e-5, "{q:?}");
    }

    #[test]
    fn unorm_11_10_11() {
        let v = unpack_111011(0xFFFF_FFFF);
        assert_eq!(v, Vec3::ONE);
        let v = unpack_111011(0x7FF << 21);
        assert_eq!(v, Vec3::new(1.0, 0.0, 0.0));
    }
}
