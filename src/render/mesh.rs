//! The base mesh as splat clients draw it: opaque, unlit triangles in their base colour, written
//! to a depth buffer that the splats are then tested against.
//!
//! three.js, Babylon.js and Blender draw a bake's base mesh opaque first and depth-test each splat
//! (at its centre's view depth, the depth its camera-facing quad is drawn at) against it, so a
//! splat behind the surface is hidden and the surface shows through where the splats leave
//! transmittance. [`rasterize`] makes that layer; [`super::cpu::render_over`] composites over it.
//!
//! Per pixel centre (i + 0.5, j + 0.5): the nearest triangle by camera z, interpolated
//! perspective-correctly (1/z is linear in screen space); triangles are clipped against the near
//! plane first, so one crossing it is drawn in part. Ties keep the earlier triangle, and the
//! triangles are drawn in order, so the layer does not depend on the thread count.

use super::camera::Camera;
use crate::core::mesh::Mesh;
use glam::{DVec2, DVec3};

/// What the renderers draw of a base mesh.
#[derive(Clone, Debug, Default)]
pub struct BaseMesh {
    pub mesh: Mesh,
    /// Per triangle, its colour as displayed (sRGB-encoded, like splat colours).
    pub colors: Vec<[f32; 3]>,
}

impl BaseMesh {
    /// A surface with a colour per triangle (a glTF's materials, `formats::read_with_base`), or
    /// every triangle in `color` when one is given.
    pub fn from_surface((mesh, colors): (Mesh, Vec<[f32; 3]>), color: Option<[f32; 3]>) -> BaseMesh {
        match color {
            Some(c) => BaseMesh::uniform(mesh, c),
            None => BaseMesh { mesh, colors },
        }
    }

    /// Every triangle in one colour.
    pub fn uniform(mesh: Mesh, color: [f32; 3]) -> BaseMesh {
        let colors = vec![color; mesh.triangles.len()];
        BaseMesh { mesh, colors }
    }
}

/// A rasterized base mesh: per pixel (row-major), the camera z of the nearest surface
/// (`f32::INFINITY` where there is none) and its colour.
#[derive(Clone, Debug)]
pub struct MeshLayer {
    pub width: usize,
    pub height: usize,
    pub depth: Vec<f32>,
    pub rgb: Vec<[f32; 3]>,
}

impl MeshLayer {
    /// Pixels the surface covers.
    pub fn covered(&self) -> usize {
        self.depth.iter().filter(|d| d.is_finite()).count()
    }
}

/// Draws `m` through `cam` (see the module docs); triangles nearer than `near` are clipped.
pub fn rasterize(m: &BaseMesh, cam: &Camera, near: f64) -> MeshLayer {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut layer = MeshLayer { width: w, height: h, depth: vec![f32::INFINITY; w * h], rgb: vec![[0.0; 3]; w * h] };
    let w2c = cam.world_to_camera;
    let view: Vec<DVec3> = m.mesh.positions.iter().map(|&p| w2c.transform_point3(p)).collect();
    let project = |p: DVec3| DVec2::new(cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy);
    for (t, tri) in m.mesh.triangles.iter().enumerate() {
        let color = m.colors.get(t).copied().unwrap_or([0.5; 3]);
        let corners = tri.map(|i| view[i as usize]);
        if !corners.iter().all(|c| c.is_finite()) {
            continue;
        }
        let poly = clip_near(&corners, near);
        // A convex polygon of up to four corners: a fan of triangles.
        for k in 1..poly.len().saturating_sub(1) {
            let c = [poly[0], poly[k], poly[k + 1]];
            fill(&mut layer, c.map(project), c.map(|p| p.z), color);
        }
    }
    layer
}

/// The part of a camera-space triangle at z ≥ `near` (Sutherland–Hodgman against one plane).
fn clip_near(c: &[DVec3; 3], near: f64) -> Vec<DVec3> {
    let mut out = Vec::with_capacity(4);
    for k in 0..3 {
        let (a, b) = (c[k], c[(k + 1) % 3]);
        let (ina, inb) = (a.z >= near, b.z >= near);
        if ina {
            out.push(a);
        }
        if ina != inb {
            let s = (near - a.z) / (b.z - a.z);
            out.push(a + (b - a) * s);
        }
    }
    out
}

/// Fills one screen triangle (corners `p`, camera depths `z`) into the layer's depth test.
fn fill(layer: &mut MeshLayer, p: [DVec2; 3], z: [f64; 3], color: [f32; 3]) {
    let area = (p[1] - p[0]).perp_dot(p[2] - p[0]);
    if !(area.abs() > 1e-12) || !area.is_finite() {
        return;
    }
    let (w, h) = (layer.width as f64, layer.height as f64);
    let lo = p[0].min(p[1]).min(p[2]);
    let hi = p[0].max(p[1]).max(p[2]);
    // Pixel centres (i + 0.5) inside the box, clamped to the image.
    let x0 = (lo.x - 0.5).ceil().clamp(0.0, w) as usize;
    let x1 = ((hi.x - 0.5).floor() + 1.0).clamp(0.0, w) as usize;
    let y0 = (lo.y - 0.5).ceil().clamp(0.0, h) as usize;
    let y1 = ((hi.y - 0.5).floor() + 1.0).clamp(0.0, h) as usize;
    let inv_z = z.map(|v| 1.0 / v);
    for y in y0..y1 {
        for x in x0..x1 {
            let q = DVec2::new(x as f64 + 0.5, y as f64 + 0.5);
            // Barycentrics from signed sub-areas; the pixel is inside when all share the sign.
            let b0 = (p[1] - q).perp_dot(p[2] - q) / area;
            let b1 = (p[2] - q).perp_dot(p[0] - q) / area;
            let b2 = 1.0 - b0 - b1;
            if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                continue;
            }
            let depth = (1.0 / (b0 * inv_z[0] + b1 * inv_z[1] + b2 * inv_z[2])) as f32;
            let i = y * layer.width + x;
            if depth < layer.depth[i] {
                layer.depth[i] = depth;
                layer.rgb[i] = color;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat4;

    fn camera(width: u32) -> Camera {
        let f = width as f64;
        Camera { width, height: width, fx: f, fy: f, cx: f / 2.0, cy: f / 2.0, world_to_camera: DMat4::IDENTITY }
    }

    #[test]
    fn a_square_at_depth_two_covers_its_projection() {
        // A square of side 1 at z = 2, in front of a focal length of one image width: half the
        // image wide, centred.
        let mesh = Mesh {
            positions: vec![DVec3::new(-0.5, -0.5, 2.0), DVec3::new(0.5, -0.5, 2.0), DVec3::new(0.5, 0.5, 2.0), DVec3::new(-0.5, 0.5, 2.0)],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            ..Default::default()
        };
        let l = rasterize(&BaseMesh::uniform(mesh, [0.25, 0.5, 0.75]), &camera(64), 0.01);
        assert_eq!(l.covered(), 32 * 32);
        let centre = 32 * 64 + 32;
        assert_eq!(l.depth[centre], 2.0);
        assert_eq!(l.rgb[centre], [0.25, 0.5, 0.75]);
        assert!(l.depth[0].is_infinite());
    }

    #[test]
    fn depth_is_perspective_correct_and_the_near_plane_clips() {
        // A floor-like triangle from z = 1 to z = 3: the pixel row through the projection of
        // z = 2 reads 2 (screen-linear interpolation would not).
        let mesh = Mesh {
            positions: vec![DVec3::new(-2.0, 1.0, 1.0), DVec3::new(2.0, 1.0, 1.0), DVec3::new(0.0, 1.0, 3.0)],
            triangles: vec![[0, 1, 2]],
            ..Default::default()
        };
        let cam = camera(128);
        let l = rasterize(&BaseMesh::uniform(mesh.clone(), [1.0; 3]), &cam, 0.01);
        // The plane y = 1 seen from the origin: the row with centre yc reads z = fy / (yc − cy).
        let row = 120; // centre 120.5: z = 128 / 56.5 ≈ 2.27, inside the triangle (z ≤ 3)
        let want = 128.0 / (row as f64 + 0.5 - 64.0);
        let got = l.depth[row * 128 + 64] as f64;
        assert!((got - want).abs() < 1e-4 * want, "{got} against {want}");
        // Moving the near plane to z = 2 keeps only the far half.
        let clipped = rasterize(&BaseMesh::uniform(mesh, [1.0; 3]), &cam, 2.0);
        assert!(clipped.covered() < l.covered() && clipped.covered() > 0);
        assert!(clipped.depth.iter().filter(|d| d.is_finite()).all(|&d| d >= 2.0 - 1e-4));
    }
}
