//! Light files for `--light`: `sh:FILE.json` (`{"coeffs": [[r, g, b], …]}`, 1, 4 or 9 RGB triples
//! of radiance SH in the 3DGS basis order), `env:FILE` (an equirectangular radiance map, `.exr`
//! or Radiance `.hdr`, projected onto SH of degree 2 by `core::shading::project_equirect`, whose
//! docs give the direction of each pixel) and `world:FILE[,STRENGTH]` (the same map as a Blender
//! world maps it, turned by `core::shading::BLENDER_WORLD_TURN` and scaled). Every value must be finite and the radiance (or the
//! SH's mean, its DC) non-negative.

use crate::core::shading::{self, LightSpec, LightTerm};
use crate::core::splats::Sh;
use crate::error::{Error, Result};
use std::path::Path;

/// Reads an SH light file.
pub fn read_sh_json(path: &Path) -> Result<Sh> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct File {
        coeffs: Vec<[f64; 3]>,
    }
    let f: File = serde_json::from_str(&text).map_err(|e| Error::format(path, format!("light SH JSON: {e}")))?;
    let coeffs = f.coeffs.iter().map(|c| c.map(|v| v as f32)).collect();
    shading::light_from_coeffs(coeffs).map_err(|e| Error::light(path, e))
}

/// Reads an equirectangular environment map and projects it onto SH.
pub fn read_env(path: &Path) -> Result<Sh> {
    let img = crate::formats::image::load(path)?;
    if img.width < 2 || img.height < 1 || img.width != 2 * img.height {
        return Err(Error::invalid(
            path,
            format!("an equirectangular map is twice as wide as tall; this one is {}×{}", img.width, img.height),
        ));
    }
    if let Some(k) = img.data.iter().position(|p| p.iter().any(|v| !v.is_finite() || *v < 0.0)) {
        return Err(Error::invalid(path, format!("pixel {} of the environment map is negative or not finite", k)));
    }
    let l = shading::project_equirect(img.width, img.height, &img.data);
    shading::check_light(&l).map_err(|e| Error::light(path, e))?;
    Ok(l)
}

/// The light of a specification, its files read.
pub fn resolve(spec: &LightSpec) -> Result<Sh> {
    shading::light_of(spec, |t| match t {
        LightTerm::ShFile(p) => read_sh_json(p),
        LightTerm::Env(p) => read_env(p),
        LightTerm::World { path, strength } => {
            let mut l = shading::rotate(&read_env(path)?, shading::BLENDER_WORLD_TURN);
            for c in &mut l.coeffs {
                *c = c.map(|v| v * strength);
            }
            Ok(l)
        }
        _ => Err(Error::Usage("a light term without a file".into())),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::image::Frame;

    /// A dark 64 × 32 map with a bright spot on the horizon at column fraction `u`.
    fn spot_map(path: &Path, u: f64) {
        let (w, h) = (64usize, 32usize);
        let mut f = Frame { width: w, height: h, rgb: vec![[0.01; 3]; w * h], alpha: vec![1.0; w * h], depth: vec![0.0; w * h] };
        let x = (u * w as f64) as usize;
        for y in h / 2 - 2..h / 2 + 2 {
            for dx in 0..3 {
                f.rgb[y * w + (x + dx + w - 1) % w] = [50.0, 40.0, 30.0];
            }
        }
        crate::formats::image::save(&f, path, crate::formats::image::BitDepth::Eight, Default::default()).unwrap();
    }

    fn direction(spec: &str) -> glam::Vec3 {
        let l = resolve(&spec.parse().unwrap()).unwrap();
        shading::main_direction(&l).unwrap().normalize()
    }

    #[test]
    fn a_blender_world_is_turned_into_blender_axes() {
        let dir = tempfile::tempdir().unwrap();
        let centre = dir.path().join("centre.exr");
        let quarter = dir.path().join("quarter.exr");
        spot_map(&centre, 0.5);
        spot_map(&quarter, 0.25);
        let near = |a: glam::Vec3, b: glam::Vec3| a.dot(b) > 0.98;
        // gtex's own frame: the centre column looks along +z.
        assert!(near(direction(&format!("env:{}", centre.display())), glam::Vec3::Z));
        // A Blender world: the centre column looks along +x, a quarter in along +y (Blender's
        // u = ½ − atan2(y, x)/2π), +z up.
        assert!(near(direction(&format!("world:{}", centre.display())), glam::Vec3::X));
        assert!(near(direction(&format!("world:{}", quarter.display())), glam::Vec3::Y));
        // The strength scales the light; a comma that is not a number belongs to the path.
        let one = resolve(&format!("world:{}", centre.display()).parse().unwrap()).unwrap();
        let two = resolve(&format!("world:{},2", centre.display()).parse().unwrap()).unwrap();
        for (a, b) in one.coeffs.iter().zip(&two.coeffs) {
            for c in 0..3 {
                assert!((b[c] - 2.0 * a[c]).abs() <= 1e-5 * a[c].abs().max(1.0));
            }
        }
        // The map's top row (row 0 of the file) is up: +y for gtex's frame, +z for a Blender world.
        let sky = dir.path().join("sky.exr");
        let (w, h) = (64usize, 32usize);
        let mut f = Frame { width: w, height: h, rgb: vec![[0.01; 3]; w * h], alpha: vec![1.0; w * h], depth: vec![0.0; w * h] };
        for p in &mut f.rgb[..3 * w] {
            *p = [5.0; 3];
        }
        crate::formats::image::save(&f, &sky, crate::formats::image::BitDepth::Eight, Default::default()).unwrap();
        assert!(near(direction(&format!("env:{}", sky.display())), glam::Vec3::Y));
        assert!(near(direction(&format!("world:{}", sky.display())), glam::Vec3::Z));
        let spec: LightSpec = "world:a,b.exr".parse().unwrap();
        assert_eq!(spec.0[0], LightTerm::World { path: "a,b.exr".into(), strength: 1.0 });
        assert!("world:x.exr,-1".parse::<LightSpec>().is_err());
    }
}
