//! Light files for `--light`: `sh:FILE.json` (`{"coeffs": [[r, g, b], …]}`, 1, 4 or 9 RGB triples
//! of radiance SH in the 3DGS basis order) and `env:FILE` (an equirectangular radiance map, `.exr`
//! or Radiance `.hdr`, projected onto SH of degree 2 by `core::shading::project_equirect`, whose
//! docs give the direction of each pixel). Every value must be finite and the radiance (or the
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
        _ => Err(Error::Usage("a light term without a file".into())),
    })
}
