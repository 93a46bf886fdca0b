//! Mesh preparation (a pipeline stage): load and clean a mesh, check its own UVs, or give it an
//! atlas with xatlas ([`unwrap`]), choosing between them by policy ([`prepare_uvs`]).
//!
//! The [`Mesh`] type itself lives in `core::mesh`; the file formats in `formats`.

pub mod unwrap;

use crate::core::geometry::raster;
pub use crate::core::mesh::{CleanReport, Mesh};
use crate::error::{Error, MeshError, Result};
use std::path::Path;

/// Loads a mesh file ([`crate::formats::read_mesh`]) and cleans it ([`Mesh::clean`]); refuses
/// non-finite data and meshes left without a triangle, naming the file.
pub fn load(path: &Path) -> Result<(Mesh, CleanReport)> {
    let mut report = CleanReport::default();
    let mut mesh = crate::formats::read_mesh(path, &mut report)?;
    mesh.check_finite().map_err(|m| Error::invalid(path, m))?;
    report.input_vertices = mesh.positions.len();
    report.input_triangles = mesh.triangles.len();
    mesh.clean(&mut report);
    if mesh.triangles.is_empty() {
        return Err(Error::invalid(path, "the mesh has no triangles with area"));
    }
    Ok((mesh, report))
}

/// Where a bake's UVs come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum UvMode {
    /// The mesh's own UVs if usable ([`uvs_usable`]), else xatlas.
    #[default]
    Auto,
    /// The mesh's own UVs; an error unless they form a valid atlas ([`uvs_valid_atlas`]).
    Keep,
    /// A new atlas from xatlas.
    Xatlas,
}

impl std::str::FromStr for UvMode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<UvMode, String> {
        match s {
            "auto" => Ok(UvMode::Auto),
            "keep" => Ok(UvMode::Keep),
            "xatlas" => Ok(UvMode::Xatlas),
            _ => Err(format!("'{s}' is not a UV mode (auto, keep or xatlas)")),
        }
    }
}

impl std::fmt::Display for UvMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            UvMode::Auto => "auto",
            UvMode::Keep => "keep",
            UvMode::Xatlas => "xatlas",
        })
    }
}

/// How [`prepare_uvs`] unwraps when it does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UvOptions {
    pub mode: UvMode,
    /// xatlas packing attempts (xatlas's own default, 4096, is very slow on large meshes).
    pub pack_attempts: i32,
    /// Largest chart, in triangles' worth of area (xatlas slows down superlinearly with chart
    /// size); 0 = no cap.
    pub chart_triangles: usize,
}

impl Default for UvOptions {
    fn default() -> Self {
        UvOptions { mode: UvMode::Auto, pack_attempts: 32, chart_triangles: unwrap::CHART_TRIANGLES }
    }
}

/// Gives `m` the UVs a bake reads: its own (checked) or a new xatlas atlas, as `opt.mode` says.
/// Returns the unwrap's report when xatlas ran.
pub fn prepare_uvs(m: &mut Mesh, opt: &UvOptions) -> std::result::Result<Option<unwrap::UnwrapReport>, MeshError> {
    let use_xatlas = match opt.mode {
        UvMode::Xatlas => true,
        UvMode::Keep => {
            uvs_valid_atlas(m)?;
            false
        }
        UvMode::Auto => uvs_usable(m).is_err(),
    };
    if !use_xatlas {
        return Ok(None);
    }
    let pack = unwrap::PackOptions { attempts: opt.pack_attempts, ..Default::default() };
    let mut charts = unwrap::ChartOptions::default();
    if opt.chart_triangles > 0 && m.triangles.len() > 2 * opt.chart_triangles {
        charts.max_chart_area = (m.area() * opt.chart_triangles as f64 / m.triangles.len() as f64) as f32;
    }
    Ok(Some(unwrap::unwrap(m, charts, pack)?))
}

/// Whether the mesh's own UVs can be used: present, finite, with positive area on every
/// non-degenerate triangle's share of the total.
pub fn uvs_usable(mesh: &Mesh) -> std::result::Result<(), MeshError> {
    let uvt = mesh.uv_triangles.as_ref().ok_or(MeshError::NoUvs)?;
    if mesh.uvs.iter().any(|p| !p.is_finite()) {
        return Err(MeshError::Uvs("the mesh's UVs are not finite".into()));
    }
    let zero = uvt
        .iter()
        .filter(|t| {
            let [a, b, c] = t.map(|i| mesh.uvs[i as usize]);
            (b - a).perp_dot(c - a).abs() <= 1e-14
        })
        .count();
    if zero * 2 > uvt.len() {
        return Err(MeshError::Uvs(format!("{zero} of {} triangles have no UV area", uvt.len())));
    }
    Ok(())
}

/// Whether the mesh's own UVs qualify for `--uv keep`: usable ([`uvs_usable`]), inside [0, 1]²,
/// and not overlapping (rasterized at 512² texels, at most 1 % of covered texels claimed twice,
/// which leaves room for rounding along chart borders).
pub fn uvs_valid_atlas(mesh: &Mesh) -> std::result::Result<(), MeshError> {
    uvs_usable(mesh)?;
    let uvt = mesh.uv_triangles.as_ref().ok_or(MeshError::NoUvs)?;
    if mesh.uvs.iter().any(|p| p.x < -1e-6 || p.y < -1e-6 || p.x > 1.0 + 1e-6 || p.y > 1.0 + 1e-6) {
        return Err(MeshError::Uvs("the mesh's UVs leave [0, 1] (tiling)".into()));
    }
    let n = 512usize;
    let mut count = vec![0u8; n * n];
    let mut cells = Vec::new();
    for t in uvt {
        cells.clear();
        raster(t.map(|i| mesh.uvs[i as usize] * n as f64), &mut cells);
        for &(i, j) in &cells {
            if (0..n as i64).contains(&i) && (0..n as i64).contains(&j) {
                let c = &mut count[i as usize * n + j as usize];
                *c = c.saturating_add(1);
            }
        }
    }
    let covered = count.iter().filter(|&&c| c > 0).count();
    let twice = count.iter().filter(|&&c| c > 1).count();
    if covered > 0 && twice * 100 > covered {
        return Err(MeshError::Uvs(format!(
            "the mesh's UV charts overlap ({:.1} % of covered texels)",
            100.0 * twice as f64 / covered as f64
        )));
    }
    Ok(())
}
