//! `gtex._gtex`: the gtex library's stages for Python, on numpy arrays and files.
//!
//! A thin front end like the CLI: every decision is a library call (`gtex::pipeline`,
//! `gtex::batch`), options go through `pipeline::BakeRequest` (the names `gtex bake` and a batch
//! manifest use), errors become `gtex.GtexError` with the library's one-line message, and long
//! calls release the GIL. Arrays of splats, textures and meshes are read-only numpy views of the
//! Rust vectors (no copy), kept alive by the object that owns them; objects are immutable.

use numpy::ndarray::{ArrayViewD, IxDyn};
use numpy::{Element, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::{PyException, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::{Path, PathBuf};

pyo3::create_exception!(_gtex, GtexError, PyException, "A gtex failure: one line naming the file and what is wrong.");

fn err(e: gtex::Error) -> PyErr {
    match e {
        // Options are keyword arguments here.
        gtex::Error::BadOption { name, value, msg } => GtexError::new_err(format!("{name}={value}: {msg}")),
        e => GtexError::new_err(e.to_string()),
    }
}

fn to_py<T: serde::Serialize>(py: Python<'_>, v: &T) -> PyResult<Py<PyAny>> {
    Ok(pythonize::pythonize(py, v).map_err(|e| PyValueError::new_err(e.to_string()))?.unbind())
}

/// Keyword arguments as the JSON object of options `BakeRequest` reads.
fn options(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<serde_json::Value> {
    match kwargs {
        None => Ok(serde_json::Value::Object(Default::default())),
        Some(k) => pythonize::depythonize::<serde_json::Value>(k.as_any()).map_err(|e| PyTypeError::new_err(format!("options: {e}"))),
    }
}

// ---- zero-copy views -------------------------------------------------------------------------

/// A read-only numpy array over `data` with `shape`, whose base is `owner` (which owns `data`).
fn view<'py, T: Element>(owner: &Bound<'py, PyAny>, data: &[T], shape: &[usize]) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let v = ArrayViewD::from_shape(IxDyn(shape), data).map_err(|e| PyValueError::new_err(e.to_string()))?;
    // SAFETY: `data` lives in `owner`, a frozen pyclass whose vectors are never changed or
    // reallocated while it lives, and the array holds a reference to `owner`.
    let a = unsafe { PyArrayDyn::borrow_from_array(&v, owner.clone()) };
    a.readwrite().make_nonwriteable();
    Ok(a)
}

// glam's vector types are plain `#[repr(C)]` runs of their scalars (and `Quat` four f32 in
// x, y, z, w order on every target), so a slice of them is a slice of scalars.
const _: () = assert!(std::mem::size_of::<glam::Vec3>() == 12 && std::mem::size_of::<glam::DVec3>() == 24);
const _: () = assert!(std::mem::size_of::<glam::Quat>() == 16 && std::mem::size_of::<glam::DVec2>() == 16);

fn flat<V, T>(v: &[V], per: usize) -> &[T] {
    debug_assert_eq!(std::mem::size_of::<V>(), per * std::mem::size_of::<T>());
    // SAFETY: V is a #[repr(C)] (or SIMD) run of `per` T's (asserted above for each use).
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<T>(), v.len() * per) }
}

fn array_f64<'py>(a: &Bound<'py, PyAny>, name: &str, cols: usize) -> PyResult<Vec<f64>> {
    let arr: PyReadonlyArrayDyn<'py, f64> = a
        .call_method1("astype", ("float64",))
        .and_then(|x| x.extract())
        .map_err(|_| PyTypeError::new_err(format!("{name}: expected a numeric array")))?;
    let shape = arr.shape();
    if shape.len() != 2 || shape[1] != cols {
        return Err(PyValueError::new_err(format!("{name}: expected shape (n, {cols}), got {shape:?}")));
    }
    Ok(arr.as_array().iter().copied().collect())
}

// ---- Splats ----------------------------------------------------------------------------------

enum SplatSource {
    Own(gtex::Splats),
    Bake(Py<Bake>),
}

/// A set of 3D Gaussians. Arrays are read-only views: `positions` (n, 3) float32, `scales`
/// (n, 3) float64 (linear σ), `rotations` (n, 4) float32 unit quaternions in x, y, z, w order,
/// `opacities` (n,) float64 (linear), `sh` (n, (degree+1)², 3) float32 (3DGS basis).
#[pyclass(frozen, module = "gtex")]
struct Splats {
    src: SplatSource,
}

impl Splats {
    fn get(&self) -> &gtex::Splats {
        match &self.src {
            SplatSource::Own(s) => s,
            SplatSource::Bake(b) => &b.get().baked.splats,
        }
    }
}

#[pymethods]
impl Splats {
    /// Splats from arrays (copied): positions (n, 3), scales (n, 3), rotations (n, 4) x, y, z, w,
    /// opacities (n,), sh (n, k, 3) with k = 1, 4, 9 or 16 (default: grey, degree 0).
    #[new]
    #[pyo3(signature = (positions, scales, rotations, opacities, sh=None))]
    fn new(
        positions: &Bound<'_, PyAny>,
        scales: &Bound<'_, PyAny>,
        rotations: &Bound<'_, PyAny>,
        opacities: &Bound<'_, PyAny>,
        sh: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Splats> {
        let p = array_f64(positions, "positions", 3)?;
        let n = p.len() / 3;
        let s = array_f64(scales, "scales", 3)?;
        let r = array_f64(rotations, "rotations", 4)?;
        let o: Vec<f64> = opacities.call_method1("astype", ("float64",))?.call_method0("ravel")?.call_method0("tolist")?.extract()?;
        if s.len() != 3 * n || r.len() != 4 * n || o.len() != n {
            return Err(PyValueError::new_err(format!(
                "positions, scales, rotations and opacities must have the same length ({n}, {}, {}, {})",
                s.len() / 3,
                r.len() / 4,
                o.len()
            )));
        }
        let sh = match sh {
            None => gtex::Sh { degree: 0, coeffs: vec![[0.0; 3]; n] },
            Some(a) => {
                let arr: PyReadonlyArrayDyn<'_, f32> = a.call_method1("astype", ("float32",))?.extract()?;
                let shape = arr.shape().to_vec();
                let degree = match shape.as_slice() {
                    [m, k, 3] if *m == n => [1usize, 4, 9, 16].iter().position(|c| c == k),
                    _ => None,
                };
                let Some(degree) = degree else {
                    return Err(PyValueError::new_err(format!("sh: expected shape ({n}, 1|4|9|16, 3), got {shape:?}")));
                };
                let v: Vec<f32> = arr.as_array().iter().copied().collect();
                gtex::Sh { degree: degree as u8, coeffs: v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() }
            }
        };
        let splats = gtex::Splats {
            positions: p.chunks_exact(3).map(|c| glam::Vec3::new(c[0] as f32, c[1] as f32, c[2] as f32)).collect(),
            scales: s.chunks_exact(3).map(|c| glam::DVec3::new(c[0], c[1], c[2])).collect(),
            rotations: r.chunks_exact(4).map(|c| glam::Quat::from_xyzw(c[0] as f32, c[1] as f32, c[2] as f32, c[3] as f32)).collect(),
            opacities: o,
            sh,
            normals: None,
            extra: Vec::new(),
        };
        splats.check().map_err(|e| err(gtex::Error::Usage(format!("splats: {e}"))))?;
        Ok(Splats { src: SplatSource::Own(splats) })
    }

    fn __len__(&self) -> usize {
        self.get().len()
    }
    fn __repr__(&self) -> String {
        format!("gtex.Splats({} Gaussians, SH degree {})", self.get().len(), self.get().sh.degree)
    }
    #[getter]
    fn sh_degree(&self) -> u8 {
        self.get().sh.degree
    }
    #[getter]
    fn positions<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let s = slf.get().get();
        view(slf.as_any(), flat::<_, f32>(&s.positions, 3), &[s.len(), 3])
    }
    #[getter]
    fn scales<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let s = slf.get().get();
        view(slf.as_any(), flat::<_, f64>(&s.scales, 3), &[s.len(), 3])
    }
    #[getter]
    fn rotations<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let s = slf.get().get();
        view(slf.as_any(), flat::<_, f32>(&s.rotations, 4), &[s.len(), 4])
    }
    #[getter]
    fn opacities<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let s = slf.get().get();
        view(slf.as_any(), &s.opacities, &[s.len()])
    }
    #[getter]
    fn sh<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let s = slf.get().get();
        view(slf.as_any(), s.sh.coeffs.as_flattened(), &[s.len(), s.sh.per_splat(), 3])
    }
    /// Further float columns (PLY extras, a bake's binding and materials) by name, (n,) views.
    #[getter]
    fn columns<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(slf.py());
        for c in &slf.get().get().extra {
            d.set_item(&c.name, view(slf.as_any(), &c.values, &[c.values.len()])?)?;
        }
        Ok(d)
    }
}

// ---- Texture ---------------------------------------------------------------------------------

/// A multi-layer Gaussian texture (layers × height × width texels). Arrays are read-only views
/// indexed [layer, row, column, …]: `offsets` and `scales` (…, 3) float32 in texture units,
/// `rotations` (…, 4) x, y, z, w, `opacities`, and `sh` (…, k, 3) for SH appearance or
/// `values` (…, 8) for materials.
#[pyclass(frozen, module = "gtex")]
struct Texture {
    tex: gtex::GaussianTexture,
    path: Option<PathBuf>,
}

impl Texture {
    fn path(&self) -> PathBuf {
        self.path.clone().unwrap_or_else(|| PathBuf::from("<texture>"))
    }
    fn dims(&self, tail: &[usize]) -> Vec<usize> {
        let t = &self.tex;
        [t.layers, t.height, t.width].iter().chain(tail).copied().collect()
    }
}

#[pymethods]
impl Texture {
    fn __repr__(&self) -> String {
        let t = &self.tex;
        format!("gtex.Texture({}×{} texels, {} layers, {})", t.width, t.height, t.layers, appearance_name(t))
    }
    #[getter]
    fn layers(&self) -> usize {
        self.tex.layers
    }
    #[getter]
    fn height(&self) -> usize {
        self.tex.height
    }
    #[getter]
    fn width(&self) -> usize {
        self.tex.width
    }
    #[getter]
    fn thickness(&self) -> f32 {
        self.tex.thickness
    }
    /// "sh", "phong" or "latent".
    #[getter]
    fn appearance(&self) -> &'static str {
        appearance_name(&self.tex)
    }
    #[getter]
    fn source(&self) -> &str {
        &self.tex.source
    }
    #[getter]
    fn offsets<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let t = slf.get();
        view(slf.as_any(), flat::<_, f32>(&t.tex.offsets, 3), &t.dims(&[3]))
    }
    #[getter]
    fn scales<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let t = slf.get();
        view(slf.as_any(), flat::<_, f32>(&t.tex.scales, 3), &t.dims(&[3]))
    }
    #[getter]
    fn rotations<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let t = slf.get();
        view(slf.as_any(), flat::<_, f32>(&t.tex.rotations, 4), &t.dims(&[4]))
    }
    #[getter]
    fn opacities<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let t = slf.get();
        view(slf.as_any(), &t.tex.opacities, &t.dims(&[]))
    }
    /// SH coefficients per texel (None for material textures).
    #[getter]
    fn sh<'py>(slf: &Bound<'py, Self>) -> PyResult<Option<Bound<'py, PyArrayDyn<f32>>>> {
        let t = slf.get();
        match &t.tex.appearance {
            gtex::core::texture::Appearance::Sh(sh) => {
                Ok(Some(view(slf.as_any(), sh.coeffs.as_flattened(), &t.dims(&[sh.per_splat(), 3]))?))
            }
            _ => Ok(None),
        }
    }
    /// The 8 material values per texel (kd, ks, gloss, normal; or latents), None for SH.
    #[getter]
    fn values<'py>(slf: &Bound<'py, Self>) -> PyResult<Option<Bound<'py, PyArrayDyn<f32>>>> {
        let t = slf.get();
        match &t.tex.appearance {
            gtex::core::texture::Appearance::Material(m) => Ok(Some(view(slf.as_any(), m.values.as_flattened(), &t.dims(&[8]))?)),
            _ => Ok(None),
        }
    }
    /// The texture's flat patch as splats (texture units, +z up).
    fn to_splats(&self, py: Python<'_>) -> Splats {
        let s = py.detach(|| self.tex.to_splats());
        Splats { src: SplatSource::Own(s) }
    }
    /// Writes the texture as .gtex.exr (precision "f32", lossless, or "f24").
    #[pyo3(signature = (path, precision="f32"))]
    fn write(&self, py: Python<'_>, path: PathBuf, precision: &str) -> PyResult<()> {
        let p = match precision {
            "f32" => gtex::formats::gtex_exr::Precision::F32,
            "f24" => gtex::formats::gtex_exr::Precision::F24,
            other => return Err(PyValueError::new_err(format!("precision {other:?}: give \"f32\" or \"f24\""))),
        };
        py.detach(|| gtex::formats::write_texture(&path, &self.tex, p)).map_err(err)
    }
}

fn appearance_name(t: &gtex::GaussianTexture) -> &'static str {
    use gtex::core::texture::{Appearance, MaterialModel};
    match &t.appearance {
        Appearance::Sh(_) => "sh",
        Appearance::Material(m) => match m.model {
            MaterialModel::Phong => "phong",
            _ => "latent",
        },
    }
}

// ---- Mesh ------------------------------------------------------------------------------------

/// A triangle mesh as gtex loads and cleans it: `positions` (v, 3) float64, `triangles` (t, 3)
/// uint32, `uvs` (u, 2) float64 and `uv_triangles` (t, 3) uint32 (None without UVs).
#[pyclass(frozen, module = "gtex")]
struct Mesh {
    mesh: gtex::core::mesh::Mesh,
    path: PathBuf,
    clean: Py<PyAny>,
}

#[pymethods]
impl Mesh {
    fn __repr__(&self) -> String {
        format!(
            "gtex.Mesh({} vertices, {} triangles, {} UVs, from {})",
            self.mesh.positions.len(),
            self.mesh.triangles.len(),
            self.mesh.uvs.len(),
            self.path.display()
        )
    }
    /// The file it was loaded from (errors of a bake blame it).
    #[getter]
    fn path(&self) -> PathBuf {
        self.path.clone()
    }
    /// What loading and cleaning changed (welded vertices, triangulated polygons, …).
    #[getter]
    fn clean(&self, py: Python<'_>) -> Py<PyAny> {
        self.clean.clone_ref(py)
    }
    #[getter]
    fn positions<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let m = &slf.get().mesh;
        view(slf.as_any(), flat::<_, f64>(&m.positions, 3), &[m.positions.len(), 3])
    }
    #[getter]
    fn triangles<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArrayDyn<u32>>> {
        let m = &slf.get().mesh;
        view(slf.as_any(), m.triangles.as_flattened(), &[m.triangles.len(), 3])
    }
    #[getter]
    fn uvs<'py>(slf: &Bound<'py, Self>) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        let m = &slf.get().mesh;
        if m.uv_triangles.is_none() {
            return Ok(None);
        }
        Ok(Some(view(slf.as_any(), flat::<_, f64>(&m.uvs, 2), &[m.uvs.len(), 2])?))
    }
    #[getter]
    fn uv_triangles<'py>(slf: &Bound<'py, Self>) -> PyResult<Option<Bound<'py, PyArrayDyn<u32>>>> {
        let m = &slf.get().mesh;
        match &m.uv_triangles {
            Some(t) => Ok(Some(view(slf.as_any(), t.as_flattened(), &[t.len(), 3])?)),
            None => Ok(None),
        }
    }
}

// ---- Bake ------------------------------------------------------------------------------------

/// A finished bake: world-space `splats`, the stage's `report`, and the texture and mesh it was
/// made from (so `write` can put the base mesh and `GTEX_gaussian_texture` in a GLB).
#[pyclass(frozen, module = "gtex")]
struct Bake {
    baked: gtex::pipeline::Baked,
}

#[pymethods]
impl Bake {
    fn __repr__(&self) -> String {
        format!("gtex.Bake({} Gaussians on {} triangles)", self.baked.splats.len(), self.baked.report.triangles)
    }
    fn __len__(&self) -> usize {
        self.baked.splats.len()
    }
    /// The baked Gaussians (views into this bake).
    #[getter]
    fn splats(slf: &Bound<'_, Self>) -> Splats {
        Splats { src: SplatSource::Bake(slf.clone().unbind()) }
    }
    /// The bake stage's report (Gaussians, texels, resolution, seconds, charts, …).
    #[getter]
    fn report(&self, py: Python<'_>) -> PyResult<Py<PyAny>> {
        let mut v = serde_json::to_value(&self.baked.report).unwrap_or_default();
        if let (Some(o), Some(b)) = (v.as_object_mut(), &self.baked.budget) {
            o.insert("budget".into(), serde_json::to_value(b).unwrap_or_default());
        }
        to_py(py, &v)
    }
    /// Writes the bake: .glb (with the base mesh and GTEX_gaussian_texture), .gltf, .ply or .spz,
    /// with the bake's SH degree option. Returns {"splats", "sh_degree", "dropped_sh_energy"}.
    fn write(&self, py: Python<'_>, path: PathBuf) -> PyResult<Py<PyAny>> {
        let (r, choice) = py.detach(|| self.baked.write(&path)).map_err(err)?;
        to_py(
            py,
            &serde_json::json!({"splats": r.splats, "sh_degree": r.sh_degree, "dropped_sh_energy": r.dropped_sh_energy, "encoding": choice}),
        )
    }
}

fn write_report(py: Python<'_>, r: &gtex::formats::WriteReport) -> PyResult<Py<PyAny>> {
    to_py(py, &serde_json::json!({"splats": r.splats, "sh_degree": r.sh_degree, "dropped_sh_energy": r.dropped_sh_energy}))
}

// ---- functions -------------------------------------------------------------------------------

/// Reads a splat file (.ply, .compressed.ply, .spz, .glb, .gltf) as Splats, or a .gtex.exr as a
/// Texture; the format is detected by content.
#[pyfunction]
fn read(py: Python<'_>, path: PathBuf) -> PyResult<Py<PyAny>> {
    let asset = py.detach(|| gtex::formats::read(&path)).map_err(err)?;
    Ok(match asset {
        gtex::formats::Asset::Splats(s, _) => Py::new(py, Splats { src: SplatSource::Own(s) })?.into_any(),
        gtex::formats::Asset::Texture(t) => Py::new(py, Texture { tex: t, path: Some(path) })?.into_any(),
    })
}

/// The SH degree policy of a write: "auto", "keep" or 0..3.
fn sh_policy(v: &Bound<'_, PyAny>) -> PyResult<gtex::ShPolicy> {
    let text = if let Ok(d) = v.extract::<u8>() { d.to_string() } else { v.extract::<String>()? };
    text.parse().map_err(|e: String| PyValueError::new_err(format!("sh_degree: {e}")))
}

/// Writes splats (or a Bake) to .ply, .spz, .gltf or .glb, atomically. `sh_degree`: "auto"
/// (drop bands with < 1e-4 of the energy), "keep" or 0..3 (a Bake keeps its own option).
#[pyfunction]
#[pyo3(signature = (splats, path, sh_degree=None))]
fn write(py: Python<'_>, splats: &Bound<'_, PyAny>, path: PathBuf, sh_degree: Option<&Bound<'_, PyAny>>) -> PyResult<Py<PyAny>> {
    if let Ok(b) = splats.cast::<Bake>() {
        return b.get().write(py, path);
    }
    let s = splats.cast::<Splats>().map_err(|_| PyTypeError::new_err("expected gtex.Splats or gtex.Bake"))?;
    let sh = sh_degree.map(sh_policy).transpose()?.unwrap_or_default();
    let inner = s.get().get();
    let r =
        py.detach(|| gtex::formats::write_splats(&path, inner, &gtex::formats::WriteOptions { sh, ..Default::default() })).map_err(err)?;
    write_report(py, &r)
}

/// Writes a GLB (KHR_gaussian_splatting): a Bake with its base mesh and GTEX_gaussian_texture
/// (its own options), or plain splats (`quantize`: rotations and opacities as normalized
/// integers; `compress="spz"`: the splats as an SPZ payload, KHR_gaussian_splatting_compression_spz_2,
/// its higher SH bands to `spz_sh_bits`, "B" or "B1,B2").
#[pyfunction]
#[pyo3(signature = (splats, path, sh_degree=None, quantize=false, compress="none", spz_sh_bits="5,4"))]
fn write_glb(
    py: Python<'_>,
    splats: &Bound<'_, PyAny>,
    path: PathBuf,
    sh_degree: Option<&Bound<'_, PyAny>>,
    quantize: bool,
    compress: &str,
    spz_sh_bits: &str,
) -> PyResult<Py<PyAny>> {
    let compress: gtex::formats::gltf::Compression =
        compress.parse().map_err(|e: String| PyValueError::new_err(format!("compress: {e}")))?;
    let sh_bits: gtex::formats::spz::ShBits =
        spz_sh_bits.parse().map_err(|e: String| PyValueError::new_err(format!("spz_sh_bits={spz_sh_bits}: {e}")))?;
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    if !name.ends_with(".glb") {
        return Err(err(gtex::Error::unsupported(&path, "write_glb writes .glb files (write() takes any splat format)")));
    }
    if let Ok(b) = splats.cast::<Bake>() {
        return b.get().write(py, path);
    }
    let s = splats.cast::<Splats>().map_err(|_| PyTypeError::new_err("expected gtex.Splats or gtex.Bake"))?;
    let sh = sh_policy_or_default(sh_degree)?;
    let inner = s.get().get();
    let opt = gtex::formats::WriteOptions {
        sh,
        quantize,
        compress,
        spz: gtex::formats::spz::SpzOptions { sh_bits, ..Default::default() },
        ..Default::default()
    };
    let r = py.detach(|| gtex::formats::write_splats(&path, inner, &opt)).map_err(err)?;
    write_report(py, &r)
}

fn sh_policy_or_default(v: Option<&Bound<'_, PyAny>>) -> PyResult<gtex::ShPolicy> {
    Ok(v.map(sh_policy).transpose()?.unwrap_or_default())
}

/// Texturizes a capture (Splats or a path; a .gtex.exr path is read as it is) into a multi-layer
/// Gaussian texture. `res` and `layers`: "auto" or a number.
#[pyfunction]
#[pyo3(signature = (capture, res=None, layers=None))]
fn texturize(
    py: Python<'_>,
    capture: &Bound<'_, PyAny>,
    res: Option<&Bound<'_, PyAny>>,
    layers: Option<&Bound<'_, PyAny>>,
) -> PyResult<Texture> {
    let size = |v: Option<&Bound<'_, PyAny>>, name: &str| -> PyResult<gtex::texturize::Size> {
        match v {
            None => Ok(gtex::texturize::Size::Auto),
            Some(v) => {
                let text = if let Ok(n) = v.extract::<usize>() { n.to_string() } else { v.extract::<String>()? };
                text.parse().map_err(|e: String| PyValueError::new_err(format!("{name}: {e}")))
            }
        }
    };
    let opt = gtex::texturize::TexturizeOptions { res: size(res, "res")?, layers: size(layers, "layers")?, ..Default::default() };
    if let Ok(s) = capture.cast::<Splats>() {
        let inner = s.get().get();
        let path = PathBuf::from("<splats>");
        let t = py.detach(|| gtex::pipeline::texturize_capture(inner, &path, &opt)).map_err(err)?;
        return Ok(Texture { tex: t, path: None });
    }
    let path: PathBuf = capture.extract().map_err(|_| PyTypeError::new_err("capture: expected gtex.Splats or a path"))?;
    let t = py.detach(|| gtex::pipeline::read_or_texturize(&path, &opt)).map_err(err)?;
    Ok(Texture { tex: t, path: Some(path) })
}

/// Synthesizes a `size`² texture from an exemplar (paper Sec. 3.3): method "repeat", "random",
/// "variance", "autocov" or "full" (the paper's), deterministic for a seed.
#[pyfunction]
#[pyo3(signature = (texture, size, method="full", seed=1))]
fn synth(py: Python<'_>, texture: &Texture, size: usize, method: &str, seed: u32) -> PyResult<Texture> {
    let method: gtex::synth::Method = method.parse().map_err(|e: String| PyValueError::new_err(format!("method: {e}")))?;
    let params = gtex::synth::SynthParams { method, seed, ..Default::default() };
    let t = py
        .detach(|| gtex::synth::Synthesizer::new(&texture.tex, params, size).map(|s| s.synthesize()))
        .map_err(|e| err(gtex::Error::from(e)))?;
    Ok(Texture { tex: t, path: None })
}

/// Loads and cleans a mesh (.obj, .ply, .glb, .gltf).
#[pyfunction]
fn load_mesh(py: Python<'_>, path: PathBuf) -> PyResult<Mesh> {
    let (m, clean) = py.detach(|| gtex::mesh::load(&path)).map_err(err)?;
    Ok(Mesh { mesh: m, clean: to_py(py, &clean)?, path })
}

/// A copy of the mesh with UVs: `uv` "xatlas" (a new atlas), "keep" (its own, which must be a
/// valid atlas) or "auto" (its own if usable, else xatlas).
#[pyfunction]
#[pyo3(signature = (mesh, uv="xatlas", pack_attempts=32, chart_triangles=300))]
fn unwrap(py: Python<'_>, mesh: &Mesh, uv: &str, pack_attempts: i32, chart_triangles: usize) -> PyResult<Mesh> {
    let mode: gtex::mesh::UvMode = uv.parse().map_err(|e: String| PyValueError::new_err(format!("uv: {e}")))?;
    let opt = gtex::mesh::UvOptions { mode, pack_attempts, chart_triangles };
    let mut m = mesh.mesh.clone();
    py.detach(|| gtex::pipeline::prepare_uvs(&mut m, &opt, &mesh.path)).map_err(err)?;
    Ok(Mesh { mesh: m, path: mesh.path.clone(), clean: mesh.clean.clone_ref(py) })
}

/// Bakes a texture onto a mesh (paper Sec. 3.4). Keyword options are `gtex bake`'s, in
/// snake_case (texel_size, method, seed, uv, min_opacity, sh_degree, charts, bind, lod,
/// max_gaussians, screen_size, budget_db, budget_size, light, pack_attempts, chart_triangles,
/// compress, spz_sh_bits, max_loss_db, viewer_safe);
/// the same options give the same bytes as `gtex bake` once written.
#[pyfunction]
#[pyo3(signature = (texture, mesh, **options))]
fn bake(py: Python<'_>, texture: &Texture, mesh: &Mesh, options: Option<&Bound<'_, PyDict>>) -> PyResult<Bake> {
    let req = gtex::pipeline::BakeRequest::from_json(&self::options(options)?).map_err(err)?;
    let (tex, m, tpath) = (texture.tex.clone(), mesh.mesh.clone(), texture.path());
    let baked = py
        .detach(|| {
            let prep = gtex::pipeline::PreparedBake::from_loaded(tex, &tpath, m, &mesh.path, &req, Path::new(""), budget())?;
            prep.bake_owned(&mesh.path, &|_, _| {})
        })
        .map_err(err)?;
    Ok(Bake { baked })
}

fn budget() -> u64 {
    gtex::core::budget::MemoryBudget::default().0
}

/// `gtex bake` on files: reads the texture (a capture is texturized) and the mesh, bakes with
/// the keyword options and writes `output` atomically. Returns the report.
#[pyfunction]
#[pyo3(signature = (texture, mesh, output, **options))]
fn bake_file(py: Python<'_>, texture: PathBuf, mesh: PathBuf, output: PathBuf, options: Option<&Bound<'_, PyDict>>) -> PyResult<Py<PyAny>> {
    let req = gtex::pipeline::BakeRequest::from_json(&self::options(options)?).map_err(err)?;
    let r = py.detach(|| gtex::pipeline::bake_file(&texture, &mesh, &output, &req, Path::new(""), budget(), &|_, _| {})).map_err(err)?;
    to_py(py, &r)
}

/// Renders splats, a texture's patch or a bake on the CPU: `camera` "top" or
/// "orbit:AZIMUTH,ELEVATION[,DISTANCE]" around the bounding box, `up` "auto" (fitted; a texture's
/// +z) or "x", "y", "z". Returns an (height, width, 3) float32 array (4 channels with `alpha`).
#[pyfunction]
#[pyo3(signature = (scene, camera="top", width=512, height=None, up="auto", background=(0.0, 0.0, 0.0), alpha=false))]
fn render<'py>(
    py: Python<'py>,
    scene: &Bound<'py, PyAny>,
    camera: &str,
    width: u32,
    height: Option<u32>,
    up: &str,
    background: (f32, f32, f32),
    alpha: bool,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let spec: gtex::render::CameraSpec = camera.parse().map_err(|e: gtex::error::RenderError| PyValueError::new_err(e.to_string()))?;
    let mut up: gtex::frame::Up = up.parse().map_err(|e: String| PyValueError::new_err(format!("up: {e}")))?;
    let owned;
    let splats: &gtex::Splats = if let Ok(s) = scene.cast::<Splats>() {
        s.get().get()
    } else if let Ok(b) = scene.cast::<Bake>() {
        &b.get().baked.splats
    } else if let Ok(t) = scene.cast::<Texture>() {
        if up == gtex::frame::Up::Auto {
            up = gtex::frame::Up::Axis(glam::Vec3::Z);
        }
        owned = t.get().tex.to_splats();
        &owned
    } else {
        return Err(PyTypeError::new_err("scene: expected gtex.Splats, gtex.Texture or gtex.Bake"));
    };
    let (w, h) = (width.max(1), height.unwrap_or(width).max(1));
    let opt = gtex::render::RenderOptions { background: [background.0, background.1, background.2], ..Default::default() };
    let frame = py.detach(|| {
        let cam = spec.build(splats, up, w, h);
        gtex::render::cpu::render(splats, &cam, &opt)
    });
    let ch = if alpha { 4 } else { 3 };
    let mut data = Vec::with_capacity(frame.rgb.len() * ch);
    for (c, a) in frame.rgb.iter().zip(&frame.alpha) {
        data.extend_from_slice(c);
        if alpha {
            data.push(*a);
        }
    }
    let arr = numpy::PyArray1::from_vec(py, data);
    arr.reshape(vec![frame.height, frame.width, ch])
}

fn rgb_image(a: &Bound<'_, PyAny>, name: &str) -> PyResult<gtex::core::image::RgbImage> {
    let arr: PyReadonlyArrayDyn<'_, f32> = a
        .call_method1("astype", ("float32",))
        .and_then(|x| x.extract())
        .map_err(|_| PyTypeError::new_err(format!("{name}: expected an image array")))?;
    let shape = arr.shape().to_vec();
    let [h, w, c] = shape[..] else {
        return Err(PyValueError::new_err(format!("{name}: expected shape (height, width, 3 or 4), got {shape:?}")));
    };
    if c != 3 && c != 4 {
        return Err(PyValueError::new_err(format!("{name}: expected 3 or 4 channels, got {c}")));
    }
    let v: Vec<f32> = arr.as_array().iter().copied().collect();
    Ok(gtex::core::image::RgbImage { width: w, height: h, data: v.chunks_exact(c).map(|p| [p[0], p[1], p[2]]).collect() })
}

/// PSNR (dB, values clamped to [0, 1]), SSIM and FLIP of two equally sized images
/// ((height, width, 3 or 4) arrays; alpha is ignored).
#[pyfunction]
fn compare(py: Python<'_>, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<Py<PyAny>> {
    let (a, b) = (rgb_image(a, "a")?, rgb_image(b, "b")?);
    let (scores, _) = py.detach(|| gtex::render::compare::compare(&a, &b)).map_err(|e| err(gtex::Error::from(e)))?;
    to_py(py, &scores)
}

/// Plans a batch manifest: every job with its resolved inputs, content hash and output path,
/// and the jobs that cannot run (each with its one-line error).
#[pyfunction]
#[pyo3(signature = (manifest, output_dir=None))]
fn plan(py: Python<'_>, manifest: PathBuf, output_dir: Option<PathBuf>) -> PyResult<Py<PyAny>> {
    let p = py.detach(|| gtex::batch::plan(&manifest, output_dir.as_deref())).map_err(err)?;
    to_py(py, &p)
}

/// Runs a batch manifest like `gtex batch`: cached outputs skipped, `workers` jobs at once.
/// Returns the run's report (per job: status baked|cached|failed, output, Gaussians, seconds).
#[pyfunction]
#[pyo3(signature = (manifest, workers=1, output_dir=None))]
fn batch(py: Python<'_>, manifest: PathBuf, workers: usize, output_dir: Option<PathBuf>) -> PyResult<Py<PyAny>> {
    if workers == 0 {
        return Err(PyValueError::new_err("workers: give at least 1"));
    }
    let opt = gtex::batch::RunOptions { workers, max_bytes: budget() };
    let r = py.detach(|| gtex::batch::run_manifest(&manifest, output_dir.as_deref(), &opt, &|_, _, _| {})).map_err(err)?;
    to_py(py, &r)
}

/// Runs one job of a manifest, by name (what a distributed engine's task does): plans the
/// manifest, then bakes that job unless its output exists. Returns the job's report; a job that
/// fails raises GtexError with its one-line message.
#[pyfunction]
#[pyo3(signature = (manifest, name, output_dir=None))]
fn run_job(py: Python<'_>, manifest: PathBuf, name: &str, output_dir: Option<PathBuf>) -> PyResult<Py<PyAny>> {
    let r = py
        .detach(|| -> gtex::Result<gtex::batch::JobReport> {
            let plan = gtex::batch::plan(&manifest, output_dir.as_deref())?;
            let Some(job) = plan.jobs.iter().find(|j| j.name == name) else {
                return Err(match plan.invalid.iter().find(|j| j.name == name) {
                    Some(bad) => gtex::Error::Usage(bad.error.clone()),
                    None => gtex::Error::invalid(&manifest, format!("no job named {name:?}")),
                });
            };
            let r = gtex::batch::run_job(&plan, job, budget());
            match (&r.status, &r.error) {
                (gtex::batch::Status::Failed, Some(e)) => Err(gtex::Error::Usage(e.clone())),
                _ => Ok(r),
            }
        })
        .map_err(err)?;
    to_py(py, &r)
}

#[pymodule]
fn _gtex(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("GtexError", m.py().get_type::<GtexError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<Splats>()?;
    m.add_class::<Texture>()?;
    m.add_class::<Mesh>()?;
    m.add_class::<Bake>()?;
    for f in [
        wrap_pyfunction!(read, m)?,
        wrap_pyfunction!(write, m)?,
        wrap_pyfunction!(write_glb, m)?,
        wrap_pyfunction!(texturize, m)?,
        wrap_pyfunction!(synth, m)?,
        wrap_pyfunction!(load_mesh, m)?,
        wrap_pyfunction!(unwrap, m)?,
        wrap_pyfunction!(bake, m)?,
        wrap_pyfunction!(bake_file, m)?,
        wrap_pyfunction!(render, m)?,
        wrap_pyfunction!(compare, m)?,
        wrap_pyfunction!(plan, m)?,
        wrap_pyfunction!(batch, m)?,
        wrap_pyfunction!(run_job, m)?,
    ] {
        m.add_function(f)?;
    }
    Ok(())
}
