//! The triangle grid of by-example blending (Heitz & Neyret 2018, in the GLSL form of Mikkelsen
//! 2022), and the integer hash that gives each grid vertex its patch offset.
//!
//! A point `q` (in units of the patch size) is skewed to `s = (x − y/√3, 2y/√3)`; the lattice
//! cell is `b = ⌊s⌋`, `f = s − b`, `z = 1 − fₓ − f_y`. If `z > 0` the point lies in the lower
//! triangle with weights `(z, f_y, fₓ)` at vertices `b, b + (0,1), b + (1,0)`; otherwise in the
//! upper one with weights `(−z, 1 − f_y, 1 − fₓ)` at `b + (1,1), b + (1,0), b + (0,1)`.
//! Triangle edges are one patch long.
//!
//! The hash is PCG2D (Jarzynski & Olano 2020): integer only, so a CPU and a GPU port agree bit
//! for bit (the common `fract(sin(x)·43758.5)` hash does not).

/// Barycentric weights and lattice vertices of the triangle containing `q`.
#[inline]
pub fn triangle(qx: f32, qy: f32) -> ([f32; 3], [[i32; 2]; 3]) {
    let sx = qx - qy * 0.577_350_27;
    let sy = qy * 1.154_700_5;
    let (bx, by) = (sx.floor(), sy.floor());
    let (fx, fy) = (sx - bx, sy - by);
    let z = 1.0 - fx - fy;
    let (bx, by) = (bx as i32, by as i32);
    if z > 0.0 {
        ([z, fy, fx], [[bx, by], [bx, by + 1], [bx + 1, by]])
    } else {
        ([-z, 1.0 - fy, 1.0 - fx], [[bx + 1, by + 1], [bx + 1, by], [bx, by + 1]])
    }
}

/// PCG2D: two well-mixed 32-bit words from two.
#[inline]
pub fn pcg2d(mut x: u32, mut y: u32) -> (u32, u32) {
    x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
    y = y.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
    x = x.wrapping_add(y.wrapping_mul(1_664_525));
    y = y.wrapping_add(x.wrapping_mul(1_664_525));
    x ^= x >> 16;
    y ^= y >> 16;
    x = x.wrapping_add(y.wrapping_mul(1_664_525));
    y = y.wrapping_add(x.wrapping_mul(1_664_525));
    x ^= x >> 16;
    y ^= y >> 16;
    (x, y)
}

/// Two hash words for lattice vertex `v`, stream `k` (different uses of one vertex), `seed`.
#[inline]
pub fn vertex_hash(v: [i32; 2], seed: u32, k: u32) -> (u32, u32) {
    pcg2d(v[0] as u32 ^ seed.wrapping_mul(0x9E37_79B9), (v[1] as u32).wrapping_add(k.wrapping_mul(0x85EB_CA6B)) ^ seed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_are_barycentric_and_vertices_are_the_triangle_corners() {
        for k in 0..500 {
            let (x, y) = ((k as f32 * 0.173).sin() * 7.3, (k as f32 * 0.311).cos() * 5.1);
            let (w, v) = triangle(x, y);
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5 && w.iter().all(|&a| a >= -1e-6));
            // The point is the weighted sum of its corners (lattice → plane: x = sx + sy/2, y = sy·√3/2).
            let corner = |c: [i32; 2]| (c[0] as f32 + c[1] as f32 * 0.5, c[1] as f32 * 0.866_025_4);
            let (px, py) = (0..3).fold((0.0, 0.0), |(a, b), i| (a + w[i] * corner(v[i]).0, b + w[i] * corner(v[i]).1));
            assert!((px - x).abs() < 1e-4 && (py - y).abs() < 1e-4, "({x}, {y}) vs ({px}, {py})");
        }
    }

    #[test]
    fn hash_is_stable() {
        // Pinned values: a GPU port must reproduce these. They were computed independently of this
        // code, in Python, from Jarzynski & Olano's published PCG2D (JCGT 2020: LCG step
        // 1664525·v + 1013904223, two rounds of cross-multiplication by 1664525 and v ^= v >> 16,
        // arithmetic mod 2³²) and the seeding of `vertex_hash` above.
        assert_eq!(pcg2d(0, 0), (417_608_103, 90_043_601));
        assert_eq!(pcg2d(1, 0), (2_647_388_618, 2_239_437_279));
        assert_eq!(pcg2d(0, 1), (2_313_183_303, 4_026_777_116));
        assert_eq!(pcg2d(u32::MAX, 12_345), (374_668_053, 1_624_196_566));
        assert_eq!(vertex_hash([3, -2], 7, 0), (59_485_902, 3_995_673_476));
        assert_eq!(vertex_hash([-100, 5], 1, 2), (3_258_697_048, 102_128_673));
    }
}
