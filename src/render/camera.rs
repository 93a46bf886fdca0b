//! Pinhole cameras in OpenCV convention, and their conversions.
//!
//! **Convention.** Camera axes: x right, y down, z forward (OpenCV). A world point `p` maps to
//! camera space `c = world_to_camera · p` and to pixel coordinates `(fx·c.x/c.z + cx,
//! fy·c.y/c.z + cy)`, where pixel (i, j) covers [i, i+1) × [j, j+1) and its centre is
//! (i + 0.5, j + 0.5).
//!
//! The JSON form (`--camera-json`, `--print-camera`) is exactly
//! `{"width", "height", "fx", "fy", "cx", "cy", "world_to_camera": [16 numbers, row-major]}`.
//!
//! glTF and Blender cameras look down their local −Z with +Y up (OpenGL convention): the
//! conversion is the fixed flip diag(1, −1, −1) between the two camera frames.

use crate::error::RenderError;
use crate::frame::PatchFrame;
use glam::{DMat3, DMat4, DVec3, DVec4};
use serde::{Deserialize, Serialize};

/// OpenCV camera frame ↔ OpenGL camera frame (its own inverse).
pub const CV_TO_GL: DMat4 = DMat4::from_cols(
    DVec4::new(1.0, 0.0, 0.0, 0.0),
    DVec4::new(0.0, -1.0, 0.0, 0.0),
    DVec4::new(0.0, 0.0, -1.0, 0.0),
    DVec4::new(0.0, 0.0, 0.0, 1.0),
);

/// A pinhole camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// Row-major 4×4 world → camera (OpenCV axes).
    #[serde(with = "row_major")]
    pub world_to_camera: DMat4,
}

mod row_major {
    use glam::DMat4;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    pub fn serialize<S: Serializer>(m: &DMat4, s: S) -> Result<S::Ok, S::Error> {
        m.transpose().to_cols_array().to_vec().serialize(s)
    }
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<DMat4, D::Error> {
        let v: Vec<f64> = Vec::deserialize(d)?;
        let a: [f64; 16] = v.try_into().map_err(|v: Vec<f64>| serde::de::Error::invalid_length(v.len(), &"16 numbers"))?;
        Ok(DMat4::from_cols_array(&a).transpose())
    }
}

/// A camera as glTF describes it: a node transform and a perspective projection.
#[derive(Clone, Debug, PartialEq)]
pub struct GltfCamera {
    /// Camera node's world matrix (camera looks down its −Z, +Y up).
    pub camera_to_world: DMat4,
    pub yfov: f64,
    pub aspect_ratio: f64,
}

/// A camera as Blender describes it (sensor fit AUTO).
#[derive(Clone, Debug, PartialEq)]
pub struct BlenderCamera {
    /// `Object.matrix_world` of the camera (looks down its −Z, +Y up).
    pub matrix_world: DMat4,
    /// Focal length in mm.
    pub lens: f64,
    /// Sensor width in mm (the fitted, larger side with sensor fit AUTO).
    pub sensor_width: f64,
    pub resolution: (u32, u32),
}

impl Camera {
    /// Checks that the camera can be used: positive size and focal lengths, finite invertible
    /// pose.
    pub fn validate(&self) -> Result<(), RenderError> {
        Self::validate_inner(self).map_err(RenderError::Camera)
    }

    // (the checks themselves, with plain messages)
    fn validate_inner(&self) -> Result<(), String> {
        if self.width == 0 || self.height == 0 || self.width > 1 << 15 || self.height > 1 << 15 {
            return Err(format!("camera size {}×{} is not in 1..=32768", self.width, self.height));
        }
        if !(self.fx > 0.0 && self.fy > 0.0 && self.fx.is_finite() && self.fy.is_finite()) {
            return Err("camera fx and fy must be positive".into());
        }
        if !(self.cx.is_finite() && self.cy.is_finite()) {
            return Err("camera cx, cy must be finite".into());
        }
        let m = self.world_to_camera;
        if !m.is_finite() || m.determinant().abs() < 1e-12 {
            return Err("world_to_camera is not a finite invertible matrix".into());
        }
        Ok(())
    }

    /// Camera centre in world space.
    pub fn center(&self) -> DVec3 {
        self.world_to_camera.inverse().transform_point3(DVec3::ZERO)
    }

    /// A camera at `eye` looking at `target`, with `up` (world) pointing up in the image.
    pub fn look_at(eye: DVec3, target: DVec3, up: DVec3, focal: f64, width: u32, height: u32) -> Camera {
        let z = (target - eye).normalize();
        let mut x = (-up).cross(z);
        if x.length() < 1e-9 {
            // Looking along `up`: any perpendicular will do; take the most perpendicular axis.
            x = PatchFrame::from_normal(DVec3::ZERO, z).u;
        }
        let x = x.normalize();
        let y = z.cross(x);
        let r = DMat3::from_cols(x, y, z).transpose();
        let t = -(r * eye);
        let w2c = DMat4::from_cols(r.x_axis.extend(0.0), r.y_axis.extend(0.0), r.z_axis.extend(0.0), t.extend(1.0));
        Camera { width, height, fx: focal, fy: focal, cx: width as f64 / 2.0, cy: height as f64 / 2.0, world_to_camera: w2c }
    }

    /// The glTF form. glTF cannot express an off-centre principal point or fx ≠ fy; those are
    /// reported as an error.
    pub fn to_gltf(&self) -> Result<GltfCamera, RenderError> {
        Self::to_gltf_inner(self).map_err(RenderError::Camera)
    }

    // (the checks themselves, with plain messages)
    fn to_gltf_inner(&self) -> Result<GltfCamera, String> {
        if (self.fx - self.fy).abs() > 1e-9 * self.fx
            || (self.cx - self.width as f64 / 2.0).abs() > 1e-6
            || (self.cy - self.height as f64 / 2.0).abs() > 1e-6
        {
            return Err("glTF cameras need fx = fy and a centred principal point".into());
        }
        Ok(GltfCamera {
            camera_to_world: (CV_TO_GL * self.world_to_camera).inverse(),
            yfov: 2.0 * (self.height as f64 / (2.0 * self.fy)).atan(),
            aspect_ratio: self.width as f64 / self.height as f64,
        })
    }

    pub fn from_gltf(g: &GltfCamera, width: u32, height: u32) -> Camera {
        let fy = height as f64 / (2.0 * (g.yfov / 2.0).tan());
        Camera {
            width,
            height,
            fx: fy,
            fy,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
            world_to_camera: CV_TO_GL * g.camera_to_world.inverse(),
        }
    }

    /// The Blender form (sensor fit AUTO, 36 mm sensor). Same restrictions as glTF.
    pub fn to_blender(&self) -> Result<BlenderCamera, RenderError> {
        Self::to_blender_inner(self).map_err(RenderError::Camera)
    }

    // (the checks themselves, with plain messages)
    fn to_blender_inner(&self) -> Result<BlenderCamera, String> {
        let g = self.to_gltf_inner()?;
        let sensor_width = 36.0;
        Ok(BlenderCamera {
            matrix_world: g.camera_to_world,
            lens: self.fx / self.width.max(self.height) as f64 * sensor_width,
            sensor_width,
            resolution: (self.width, self.height),
        })
    }

    pub fn from_blender(b: &BlenderCamera) -> Camera {
        let (w, h) = b.resolution;
        let f = b.lens / b.sensor_width * w.max(h) as f64;
        Camera {
            width: w,
            height: h,
            fx: f,
            fy: f,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
            world_to_camera: CV_TO_GL * b.matrix_world.inverse(),
        }
    }
}

/// An axis-aligned box in a patch frame's local coordinates.
#[derive(Clone, Copy, Debug)]
pub struct LocalBounds {
    pub min: DVec3,
    pub max: DVec3,
}

/// Robust bounds of `points` in `frame`: the 0.5 and 99.5 percentiles per axis, so that a few
/// floaters do not shrink the subject to a dot.
pub fn local_bounds(frame: &PatchFrame, points: &[glam::Vec3]) -> LocalBounds {
    if points.is_empty() {
        return LocalBounds { min: DVec3::splat(-0.5), max: DVec3::splat(0.5) };
    }
    let local: Vec<DVec3> = points.iter().map(|p| frame.to_local(*p)).collect();
    let q = |axis: usize, f: f64| {
        let mut v: Vec<f64> = local.iter().map(|p| p[axis]).collect();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * f).round() as usize]
    };
    let min = DVec3::new(q(0, 0.005), q(1, 0.005), q(2, 0.005));
    let max = DVec3::new(q(0, 0.995), q(1, 0.995), q(2, 0.995));
    LocalBounds { min, max: max.max(min + DVec3::splat(1e-9)) }
}

/// Straight down the patch normal, framing the bounds with a 5 % margin. Image right is +u,
/// image up is +v. The camera stands above the top of the bounds at the distance where their
/// larger half-extent spans a 10° half-angle, which keeps the view close to orthographic; the
/// focal length frames the rectangle at the top of the bounds (nearest, hence largest).
pub fn top(frame: &PatchFrame, b: &LocalBounds, width: u32, height: u32) -> Camera {
    let centre = (b.min + b.max) * 0.5;
    let half = ((b.max - b.min) * 0.5 * 1.05).max(DVec3::splat(1e-9));
    let dist = half.x.max(half.y) / 10f64.to_radians().tan();
    let eye = frame.to_world(DVec3::new(centre.x, centre.y, b.max.z + dist));
    let target = frame.to_world(DVec3::new(centre.x, centre.y, b.min.z));
    let focal = ((width as f64 / 2.0) * dist / half.x).min((height as f64 / 2.0) * dist / half.y);
    Camera::look_at(eye, target, frame.v, focal, width, height)
}

/// Orbit camera: azimuth (degrees, from +u towards +v) and elevation (degrees above the plane)
/// around the bounds' centre, at `distance` (default: 2.5 × the bounds' radius), framing the
/// bounding sphere.
pub fn orbit(frame: &PatchFrame, b: &LocalBounds, azimuth: f64, elevation: f64, distance: Option<f64>, width: u32, height: u32) -> Camera {
    let centre = (b.min + b.max) * 0.5;
    let radius = ((b.max - b.min) * 0.5).length().max(1e-9);
    let dist = distance.unwrap_or(2.5 * radius).max(1e-9);
    let (az, el) = (azimuth.to_radians(), elevation.to_radians());
    let dir = DVec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
    let eye = frame.to_world(centre + dir * dist);
    let target = frame.to_world(centre);
    let half_angle = (radius / dist).clamp(1e-6, 0.999).asin() * 1.05;
    let focal = (width.min(height) as f64 / 2.0) / half_angle.tan();
    Camera::look_at(eye, target, frame.n, focal, width, height)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn project(c: &Camera, p: DVec3) -> (f64, f64, f64) {
        let q = c.world_to_camera.transform_point3(p);
        (c.fx * q.x / q.z + c.cx, c.fy * q.y / q.z + c.cy, q.z)
    }

    #[test]
    fn look_at_puts_the_target_in_the_centre_and_up_on_top() {
        let c = Camera::look_at(DVec3::new(0.0, -5.0, 0.0), DVec3::ZERO, DVec3::Z, 100.0, 64, 48);
        let (x, y, z) = project(&c, DVec3::ZERO);
        assert!((x - 32.0).abs() < 1e-9 && (y - 24.0).abs() < 1e-9 && (z - 5.0).abs() < 1e-9);
        let (_, y_up, _) = project(&c, DVec3::new(0.0, 0.0, 1.0));
        assert!(y_up < 24.0, "world up must be image up");
        let (x_r, _, _) = project(&c, DVec3::new(1.0, 0.0, 0.0));
        assert!(x_r > 32.0, "looking along +y with z up, +x is to the right");
    }

    #[test]
    fn json_schema_is_row_major() {
        let c = Camera::look_at(DVec3::new(1.0, 2.0, 3.0), DVec3::ZERO, DVec3::Z, 50.0, 10, 20);
        let v = serde_json::to_value(&c).unwrap();
        let m = v["world_to_camera"].as_array().unwrap();
        assert_eq!(m.len(), 16);
        // Row-major: the translation is in elements 3, 7, 11.
        assert!((m[3].as_f64().unwrap() - c.world_to_camera.w_axis.x).abs() < 1e-12);
        assert_eq!(m[15].as_f64().unwrap(), 1.0);
        let back: Camera = serde_json::from_value(v).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn gltf_and_blender_round_trip() {
        let c = Camera::look_at(DVec3::new(0.3, -2.0, 1.0), DVec3::new(0.0, 0.1, 0.0), DVec3::Z, 300.0, 320, 200);
        let g = c.to_gltf().unwrap();
        // The glTF camera looks down its −Z.
        let fwd = g.camera_to_world.transform_vector3(-DVec3::Z);
        let cv_fwd = c.world_to_camera.inverse().transform_vector3(DVec3::Z);
        assert!((fwd - cv_fwd).length() < 1e-9);
        let back = Camera::from_gltf(&g, 320, 200);
        assert!((back.world_to_camera - c.world_to_camera).abs_diff_eq(DMat4::ZERO, 1e-9));
        assert!((back.fx - c.fx).abs() < 1e-9);
        let b = c.to_blender().unwrap();
        assert!((b.lens - 300.0 / 320.0 * 36.0).abs() < 1e-9);
        let back = Camera::from_blender(&b);
        assert!((back.world_to_camera - c.world_to_camera).abs_diff_eq(DMat4::ZERO, 1e-9));
    }
}

/// A camera named in words: `top` (straight down the patch normal, framing the bounding box) or
/// `orbit:AZIMUTH,ELEVATION[,DISTANCE]` (degrees, around the bounding-box centre). Built for a
/// scene by [`CameraSpec::build`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CameraSpec {
    Top,
    Orbit { azimuth: f64, elevation: f64, distance: Option<f64> },
}

impl std::str::FromStr for CameraSpec {
    type Err = RenderError;
    fn from_str(spec: &str) -> Result<CameraSpec, RenderError> {
        if spec == "top" {
            return Ok(CameraSpec::Top);
        }
        let usage = "use top or orbit:AZIMUTH,ELEVATION[,DISTANCE]";
        let Some(rest) = spec.strip_prefix("orbit:") else {
            return Err(RenderError::CameraSpec(format!("unknown camera '{spec}': {usage}")));
        };
        let v: Vec<f64> = rest
            .split(',')
            .map(|t| t.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| RenderError::CameraSpec(format!("bad orbit camera '{spec}': {usage}")))?;
        match v.as_slice() {
            [az, el] if az.is_finite() && el.is_finite() => Ok(CameraSpec::Orbit { azimuth: *az, elevation: *el, distance: None }),
            [az, el, d] if az.is_finite() && el.is_finite() && *d > 0.0 && d.is_finite() => {
                Ok(CameraSpec::Orbit { azimuth: *az, elevation: *el, distance: Some(*d) })
            }
            _ => Err(RenderError::CameraSpec(format!("bad orbit camera '{spec}': {usage}"))),
        }
    }
}

impl CameraSpec {
    /// The camera for `splats`, in the patch frame [`crate::frame::fit`] finds with `up`.
    pub fn build(&self, splats: &crate::core::splats::Splats, up: crate::frame::Up, width: u32, height: u32) -> Camera {
        let fr = crate::frame::fit(splats, up);
        let b = local_bounds(&fr, &splats.positions);
        match *self {
            CameraSpec::Top => top(&fr, &b, width, height),
            CameraSpec::Orbit { azimuth, elevation, distance } => orbit(&fr, &b, azimuth, elevation, distance, width, height),
        }
    }
}
