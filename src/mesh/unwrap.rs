//! UV unwrapping with xatlas.
//!
//! The `xatlas-rs` crate compiles the xatlas C++ library, but its pre-generated bindings carry
//! Windows (MSVC) symbol names and do not link on Linux, and they hide the atlas size. gtex keeps
//! the crate for its compiled library and declares the few entry points it needs itself, with
//! their Itanium-mangled names and the struct layouts of the `xatlas.h` shipped in that crate
//! (a 2019 version). Inputs are guarded before the call: xatlas crashes on NaN positions, so
//! [`Mesh::check_finite`] runs first, and positions are passed relative to the mesh's centre so
//! that meshes far from the origin keep their precision in xatlas's f32.
//!
//! Time is bounded with measured options: charts are capped at about [`CHART_TRIANGLES`]
//! triangles' worth of area (chart growing and LSCM are superlinear in chart size: without the
//! cap a 65k-triangle sphere took 127 s, 100k 291 s), one chart-growing iteration, and a bounded
//! number of packing attempts (`--pack-attempts`, default 32 instead of xatlas's 4096).

use super::Mesh;
use crate::error::MeshError;
use glam::DVec2;
use std::os::raw::{c_int, c_void};

#[repr(C)]
struct XChart {
    atlas_index: u32,
    index_array: *mut u32,
    index_count: u32,
}

#[repr(C)]
struct XVertex {
    atlas_index: i32,
    uv: [f32; 2],
    xref: u32,
}

#[repr(C)]
struct XMesh {
    chart_array: *mut XChart,
    chart_count: u32,
    index_array: *mut u32,
    index_count: u32,
    vertex_array: *mut XVertex,
    vertex_count: u32,
}

#[repr(C)]
struct XAtlas {
    width: u32,
    height: u32,
    atlas_count: u32,
    chart_count: u32,
    mesh_count: u32,
    meshes: *mut XMesh,
    utilization: *mut f32,
    texels_per_unit: f32,
}

#[repr(C)]
struct XMeshDecl {
    vertex_count: u32,
    vertex_position_data: *const c_void,
    vertex_position_stride: u32,
    vertex_normal_data: *const c_void,
    vertex_normal_stride: u32,
    vertex_uv_data: *const c_void,
    vertex_uv_stride: u32,
    index_count: u32,
    index_data: *const c_void,
    index_offset: i32,
    index_format: c_int,
    face_ignore_data: *const bool,
}

/// xatlas's chart options (field order and defaults of its 2019 header).
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct ChartOptions {
    pub max_chart_area: f32,
    pub max_boundary_length: f32,
    pub proxy_fit_metric_weight: f32,
    pub roundness_metric_weight: f32,
    pub straightness_metric_weight: f32,
    pub normal_seam_metric_weight: f32,
    pub texture_seam_metric_weight: f32,
    pub max_threshold: f32,
    pub grow_face_count: u32,
    pub max_iterations: u32,
}

impl Default for ChartOptions {
    fn default() -> Self {
        ChartOptions {
            max_chart_area: 0.0,
            max_boundary_length: 0.0,
            proxy_fit_metric_weight: 2.0,
            roundness_metric_weight: 0.01,
            straightness_metric_weight: 6.0,
            normal_seam_metric_weight: 4.0,
            texture_seam_metric_weight: 0.5,
            max_threshold: 2.0,
            grow_face_count: 32,
            max_iterations: 1,
        }
    }
}

/// xatlas's pack options.
#[repr(C)]
#[derive(Clone, Copy, Debug)]
pub struct PackOptions {
    pub attempts: c_int,
    pub texels_per_unit: f32,
    pub resolution: u32,
    pub max_chart_size: u32,
    pub block_align: bool,
    pub conservative: bool,
    pub padding: u32,
}

impl Default for PackOptions {
    fn default() -> Self {
        PackOptions {
            attempts: 32,
            texels_per_unit: 0.0,
            resolution: 1024,
            max_chart_size: 1024,
            block_align: false,
            conservative: false,
            padding: 2,
        }
    }
}

type ProgressFunc = Option<unsafe extern "C" fn(c_int, c_int, *mut c_void)>;
type ParameterizeFunc = Option<unsafe extern "C" fn(*const f32, *mut f32, u32, *const u32, u32, bool)>;

// The library itself comes from `xatlas-rs` (its build script compiles xatlas.cpp).
extern crate xatlas_rs;

extern "C" {
    #[link_name = "_ZN6xatlas8SetPrintEPFiPKczEb"]
    fn xatlas_set_print(print: Option<unsafe extern "C" fn()>, verbose: bool);
    #[link_name = "_ZN6xatlas6CreateEv"]
    fn xatlas_create() -> *mut XAtlas;
    #[link_name = "_ZN6xatlas7DestroyEPNS_5AtlasE"]
    fn xatlas_destroy(atlas: *mut XAtlas);
    #[link_name = "_ZN6xatlas7AddMeshEPNS_5AtlasERKNS_8MeshDeclE"]
    fn xatlas_add_mesh(atlas: *mut XAtlas, decl: *const XMeshDecl) -> c_int;
    #[link_name = "_ZN6xatlas13ComputeChartsEPNS_5AtlasENS_12ChartOptionsEPFvNS_16ProgressCategory4EnumEiPvES5_"]
    fn xatlas_compute_charts(atlas: *mut XAtlas, options: ChartOptions, progress: ProgressFunc, user: *mut c_void);
    #[link_name = "_ZN6xatlas18ParameterizeChartsEPNS_5AtlasEPFvPKfPfjPKjjbEPFvNS_16ProgressCategory4EnumEiPvESB_"]
    fn xatlas_parameterize_charts(atlas: *mut XAtlas, func: ParameterizeFunc, progress: ProgressFunc, user: *mut c_void);
    #[link_name = "_ZN6xatlas10PackChartsEPNS_5AtlasENS_11PackOptionsEPFvNS_16ProgressCategory4EnumEiPvES5_"]
    fn xatlas_pack_charts(atlas: *mut XAtlas, options: PackOptions, progress: ProgressFunc, user: *mut c_void);
}

/// What unwrapping produced.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct UnwrapReport {
    pub charts: u32,
    pub atlas_width: u32,
    pub atlas_height: u32,
    /// Share of the atlas covered by charts.
    pub utilization: f32,
    /// Triangles xatlas could not place (degenerate), left without UVs area.
    pub unplaced_triangles: usize,
    /// Area distortion: the area-weighted mean of |ln(UV area share / surface area share)|.
    pub area_distortion: f64,
    pub seconds: f64,
    /// Time in xatlas's chart computation, parameterization and packing.
    pub phase_seconds: [f64; 3],
}

/// Triangles per chart (by area) that [`unwrap`] aims at when no chart limit is given.
pub const CHART_TRIANGLES: usize = 300;

/// Owns an xatlas atlas and destroys it on every exit path.
struct Atlas(*mut XAtlas);

impl Drop for Atlas {
    fn drop(&mut self) {
        // SAFETY: the pointer came from xatlas_create and is destroyed once.
        unsafe { xatlas_destroy(self.0) }
    }
}

/// Computes a new UV atlas for `mesh` (replacing its UVs), UVs normalised to [0, 1].
pub fn unwrap(mesh: &mut Mesh, charts: ChartOptions, pack: PackOptions) -> Result<UnwrapReport, MeshError> {
    mesh.check_finite().map_err(|e| MeshError::Xatlas(e.to_string()))?;
    if mesh.triangles.is_empty() {
        return Err(MeshError::NoTriangles);
    }
    if mesh.positions.len() > u32::MAX as usize / 4 {
        return Err(MeshError::TooLarge);
    }
    let t0 = std::time::Instant::now();
    // xatlas's chart growing and LSCM parameterization are superlinear in the chart size, and
    // with no limit a smooth mesh becomes a few huge charts (a 65k-triangle sphere took over two
    // minutes). Unless the caller set a limit, cap a chart at about `CHART_TRIANGLES` triangles'
    // worth of area.
    let mut charts = charts;
    if charts.max_chart_area == 0.0 && mesh.triangles.len() > 2 * CHART_TRIANGLES {
        charts.max_chart_area = (mesh.area() * CHART_TRIANGLES as f64 / mesh.triangles.len() as f64) as f32;
    }
    // xatlas works in f32 and overflows inside chart merging on finite but huge coordinates (an OBJ
    // scaled by 1e20 crashed it): hand it the mesh normalised into a unit box around its centre, and
    // scale the chart limits (an area and a length) with it. Its output UVs are normalised anyway.
    let (lo, hi) = mesh.bounds();
    let centre = (lo + hi) * 0.5;
    let extent = (hi - lo).max_element();
    if !(extent.is_finite() && extent > 0.0) {
        return Err(MeshError::Xatlas(format!("the mesh's extent {extent} cannot be unwrapped")));
    }
    let inv = 1.0 / extent;
    charts.max_chart_area = (charts.max_chart_area as f64 * inv * inv) as f32;
    charts.max_boundary_length = (charts.max_boundary_length as f64 * inv) as f32;
    let positions: Vec<[f32; 3]> = mesh.positions.iter().map(|p| ((*p - centre) * inv).as_vec3().to_array()).collect();
    let indices: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
    let decl = XMeshDecl {
        vertex_count: positions.len() as u32,
        vertex_position_data: positions.as_ptr() as *const c_void,
        vertex_position_stride: 12,
        vertex_normal_data: std::ptr::null(),
        vertex_normal_stride: 0,
        vertex_uv_data: std::ptr::null(),
        vertex_uv_stride: 0,
        index_count: indices.len() as u32,
        index_data: indices.as_ptr() as *const c_void,
        index_offset: 0,
        index_format: 1, // UInt32
        face_ignore_data: std::ptr::null(),
    };
    // SAFETY: the declaration points at live, correctly strided buffers for the whole call; the
    // atlas is only read after Generate's three steps and freed by `Atlas`'s Drop.
    unsafe {
        // xatlas prints diagnostics to stdout by default; a null printer silences it.
        xatlas_set_print(None, false);
        let atlas = Atlas(xatlas_create());
        if atlas.0.is_null() {
            return Err(MeshError::Xatlas("xatlas could not allocate an atlas".into()));
        }
        let err = xatlas_add_mesh(atlas.0, &decl);
        if err != 0 {
            return Err(MeshError::Xatlas(format!("xatlas refused the mesh (error {err})")));
        }
        let tc = std::time::Instant::now();
        xatlas_compute_charts(atlas.0, charts, None, std::ptr::null_mut());
        let tp = std::time::Instant::now();
        xatlas_parameterize_charts(atlas.0, None, None, std::ptr::null_mut());
        let tk = std::time::Instant::now();
        xatlas_pack_charts(atlas.0, pack, None, std::ptr::null_mut());
        let phases = [(tp - tc).as_secs_f64(), (tk - tp).as_secs_f64(), tk.elapsed().as_secs_f64()];
        let a = &*atlas.0;
        if a.mesh_count != 1 || a.meshes.is_null() || a.width == 0 || a.height == 0 {
            return Err(MeshError::Xatlas("xatlas produced no atlas".into()));
        }
        let m = &*a.meshes;
        if m.index_count as usize != indices.len() {
            return Err(MeshError::Xatlas(format!("xatlas returned {} indices for {}", m.index_count, indices.len())));
        }
        let verts = std::slice::from_raw_parts(m.vertex_array, m.vertex_count as usize);
        let idx = std::slice::from_raw_parts(m.index_array, m.index_count as usize);
        let (w, h) = (a.width as f64, a.height as f64);
        mesh.uvs = verts.iter().map(|v| DVec2::new(v.uv[0] as f64 / w, v.uv[1] as f64 / h)).collect();
        let mut unplaced = 0;
        let uvt: Vec<[u32; 3]> = idx
            .chunks_exact(3)
            .map(|c| {
                if c.iter().any(|&k| verts[k as usize].atlas_index < 0) {
                    unplaced += 1;
                }
                [c[0], c[1], c[2]]
            })
            .collect();
        mesh.uv_triangles = Some(uvt);
        let utilization = if a.atlas_count > 0 && !a.utilization.is_null() { *a.utilization } else { 0.0 };
        let mut rep = UnwrapReport {
            charts: a.chart_count,
            atlas_width: a.width,
            atlas_height: a.height,
            utilization,
            unplaced_triangles: unplaced,
            area_distortion: 0.0,
            seconds: 0.0,
            phase_seconds: phases,
        };
        rep.area_distortion = area_distortion(mesh);
        rep.seconds = t0.elapsed().as_secs_f64();
        Ok(rep)
    }
}

/// Area-weighted mean of |ln((UV area / total UV) / (surface area / total surface))|: 0 when every
/// triangle gets UV space in proportion to its surface.
pub fn area_distortion(mesh: &Mesh) -> f64 {
    let Some(uvt) = &mesh.uv_triangles else { return 0.0 };
    let uv_area = |t: &[u32; 3]| {
        let [a, b, c] = t.map(|i| mesh.uvs[i as usize]);
        (b - a).perp_dot(c - a).abs() * 0.5
    };
    let (ta, tu): (f64, f64) =
        (0..mesh.triangles.len()).fold((0.0, 0.0), |(a, u), k| (a + mesh.cross(k).length() * 0.5, u + uv_area(&uvt[k])));
    if ta <= 0.0 || tu <= 0.0 {
        return 0.0;
    }
    (0..mesh.triangles.len())
        .map(|k| {
            let a = mesh.cross(k).length() * 0.5;
            let u = uv_area(&uvt[k]);
            if u <= 0.0 || a <= 0.0 {
                return 0.0;
            }
            (a / ta) * ((u / tu) / (a / ta)).ln().abs()
        })
        .sum()
}
