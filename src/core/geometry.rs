//! Plain geometry shared by several stages: the right-handed frame of a surface patch and the
//! rasterization of a triangle over texel centres.

use glam::{DMat3, DVec2, DVec3, Vec3};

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
