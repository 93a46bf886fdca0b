//! Plain geometry shared by several stages: the right-handed frame of a surface patch, a
//! triangle's texture-to-surface frame (eq. 3's R^t, mirrored UVs included) and the
//! rasterization of a triangle over texel centres.

use glam::{DMat3, DQuat, DVec2, DVec3, Vec3};

/// A right-handed frame: `local = rotation() · (p − origin)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchFrame {
    pub origin: DVec3,
    pub u: DVec3,
    pub v: DVec3,
    pub n: DVec3,
}

impl PatchFrame {
    /// World → local rotation (rows u, v, n).
    pub fn rotation(&self) -> DMat3 {
        DMat3::from_cols(self.u, self.v, self.n).transpose()
    }
    pub fn to_local(&self, p: Vec3) -> DVec3 {
        self.rotation() * (p.as_dvec3() - self.origin)
    }
    pub fn to_world(&self, l: DVec3) -> DVec3 {
        self.origin + self.u * l.x + self.v * l.y + self.n * l.z
    }
    /// The frame with `n = up` and u the first world axis of (x, y, z) that is not within
    /// ~25° of n, projected into the plane: a fixed priority keeps u stable when n wobbles
    /// between two fits (a nearest-axis rule would flip between x and z for a y-up lawn).
    pub fn from_normal(origin: DVec3, up: DVec3) -> PatchFrame {
        let n = up.normalize();
        let e = [DVec3::X, DVec3::Y, DVec3::Z].into_iter().find(|a| a.dot(n).abs() < 0.9).unwrap_or(DVec3::X);
        let u = (e - n * e.dot(n)).normalize();
        let v = n.cross(u);
        PatchFrame { origin, u, v, n }
    }
}

/// R^t of eq. 3 for a triangle with world corners `v`, UV corners `t` and unit normal `nw`: the
/// rotation taking the UV frame `[t̂, t̂ × z, z]` (t̂ the first UV edge) onto the surface frame
/// `[ê, ê × n, n]` (ê the first world edge).
pub fn frame_rotation(v: [DVec3; 3], t: [DVec2; 3], nw: DVec3) -> DMat3 {
    let fw = frame_from(v, nw);
    let tt = (t[1] - t[0]).normalize().extend(0.0);
    let ft = DMat3::from_cols(tt, tt.cross(DVec3::Z), DVec3::Z);
    fw * ft.transpose()
}

/// The frame `[ê, ê × n, n]` of a world triangle with unit normal `nw` (ê its first edge, unit).
fn frame_from(v: [DVec3; 3], nw: DVec3) -> DMat3 {
    let e = (v[1] - v[0]).normalize();
    DMat3::from_cols(e, e.cross(nw), nw)
}

/// The right-handed frame `[ê, n × ê, n]` of a world triangle (ê its first edge, n its unit
/// normal), a rotation; `None` for a degenerate triangle (an edge or the normal of zero length).
/// What a bake's binding holds rotations in. (R^t's `[ê, ê × n, n]` is left-handed, as is the UV
/// frame it pairs with; only their product is a rotation.)
pub fn surface_frame(v: [DVec3; 3]) -> Option<DMat3> {
    let (e1, e2) = (v[1] - v[0], v[2] - v[0]);
    let n = e1.cross(e2);
    let scale = e1.length_squared().max(e2.length_squared());
    if !(n.length_squared() > 1e-24 * scale * scale && e1.length_squared() > 0.0) {
        return None;
    }
    let (e, n) = (e1.normalize(), n.normalize());
    Some(DMat3::from_cols(e, n.cross(e), n))
}

/// Barycentrics clamped onto their triangle (negative weights dropped, the rest renormalised):
/// outside a thin triangle barycentrics extrapolate without bound. What the bake maps with and
/// what texturizing through a mesh inverts with.
pub fn clamp_barycentrics(b: DVec3) -> DVec3 {
    let b = b.max(DVec3::ZERO);
    b / b.element_sum()
}

/// The reflection across the plane of unit normal `m`, I − 2mmᵀ.
pub fn reflection(m: DVec3) -> DMat3 {
    DMat3::IDENTITY - 2.0 * DMat3::from_cols(m * m.x, m * m.y, m * m.z)
}

/// For a mirrored UV triangle `t` (wound clockwise), the unit normal m = t̂ × z of the
/// texture-plane reflection across its first edge t̂; `None` for one wound counter-clockwise.
pub fn mirror_normal(t: [DVec2; 3]) -> Option<DVec3> {
    let tt = (t[1] - t[0]).normalize();
    ((t[1] - t[0]).perp_dot(t[2] - t[0]) < 0.0).then(|| DVec3::new(tt.y, -tt.x, 0.0))
}

/// The linear part of the mapping of a triangle (world corners `v`, UV corners `t`, unit normal
/// `nw`) from texture directions to world directions: R^t ([`frame_rotation`]), times the
/// texture-plane reflection across t̂ when the UV triangle is mirrored (wound the other way).
pub fn texture_frame(v: [DVec3; 3], t: [DVec2; 3], nw: DVec3) -> DMat3 {
    let rt = frame_rotation(v, t, nw);
    match mirror_normal(t) {
        Some(m) => rt * reflection(m),
        None => rt,
    }
}

/// For a mirrored triangle (texture-plane reflection normal `mirror`), the texture-space
/// rotation that, followed by R^t, maps a Gaussian with rotation `q` as the triangle maps the
/// texture: F·q·D (F the reflection, D the flip of the Gaussian's own z axis, which leaves its
/// ellipsoid unchanged), a rotation since both reflect: (m ⊗ n)·q with n = q·ẑ. `q` itself when
/// `mirror` is `None`. It is its own inverse (F and D are involutions), which is how
/// texturizing through a mesh maps a Gaussian back.
pub fn unmirror(mirror: Option<DVec3>, q: DQuat) -> DQuat {
    match mirror {
        None => q,
        Some(m) => {
            let n = q * DVec3::Z;
            let c = m.cross(n);
            DQuat::from_xyzw(c.x, c.y, c.z, -m.dot(n)) * q
        }
    }
}

/// The point of triangle `v` nearest to `p` (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn closest_on_triangle(p: DVec3, v: [DVec3; 3]) -> DVec3 {
    let [a, b, c] = v;
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Texel centres (i = row along v, j = column along u) inside UV triangle `t` (in texel units).
pub fn raster(t: [DVec2; 3], out: &mut Vec<(i64, i64)>) {
    let [a, mut b, mut c] = t;
    if (b - a).perp_dot(c - a) < 0.0 {
        std::mem::swap(&mut b, &mut c);
    }
    let lo = a.min(b).min(c);
    let hi = a.max(b).max(c);
    // Top-left rule for a counter-clockwise triangle (y up): an edge owns its centres if it is a
    // "left" edge (going down) or a horizontal "top" edge (going left).
    let owns = |p: DVec2, q: DVec2| {
        let e = q - p;
        e.y < 0.0 || (e.y == 0.0 && e.x < 0.0)
    };
    let edges = [(a, b), (b, c), (c, a)];
    for i in (lo.y - 0.5).ceil() as i64..=(hi.y - 0.5).floor() as i64 {
        for j in (lo.x - 0.5).ceil() as i64..=(hi.x - 0.5).floor() as i64 {
            let p = DVec2::new(j as f64 + 0.5, i as f64 + 0.5);
            let inside = edges.iter().all(|&(s, e)| {
                let w = (e - s).perp_dot(p - s);
                w > 0.0 || (w == 0.0 && owns(s, e))
            });
            if inside {
                out.push((i, j));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closest_point_on_a_triangle() {
        let t = [DVec3::ZERO, DVec3::X, DVec3::Y];
        assert!((closest_on_triangle(DVec3::new(0.2, 0.2, 1.0), t) - DVec3::new(0.2, 0.2, 0.0)).length() < 1e-12);
        assert_eq!(closest_on_triangle(DVec3::new(-1.0, -1.0, 0.0), t), DVec3::ZERO);
        assert_eq!(closest_on_triangle(DVec3::new(2.0, 0.0, 0.5), t), DVec3::X);
        let e = closest_on_triangle(DVec3::new(1.0, 1.0, 0.0), t);
        assert!((e - DVec3::new(0.5, 0.5, 0.0)).length() < 1e-12);
    }
}
