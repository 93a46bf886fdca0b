//! Reading and writing files: captures (3DGS PLY, compressed PLY, SPZ) and textures
//! (`.gtex.exr`), glTF, meshes (OBJ, PLY, glTF) and images, detected by content first and
//! extension second. This is the one home of every file format; it depends only on `core`.
//!
//! Parsers work on in-memory bytes and return path-less [`ParseError`]s; this module reads the
//! file, attaches the path, and writes every output through [`write_atomic`] so that a failed
//! run never leaves a partial file behind.

pub mod compressed_ply;
pub mod gltf;
pub mod gtex_exr;
pub mod image;
pub mod light;
pub mod npy;
pub mod obj;
pub mod ply;
pub mod reference;
pub mod spz;

use crate::core::convention as cv;
use crate::core::mesh::{CleanReport, Mesh};
use crate::core::splats::ShPolicy;
use crate::core::splats::Splats;
use crate::core::texture::GaussianTexture;
use crate::error::{Error, ParseError, Result, WithPath};
use std::io::Write;
use std::path::Path;

/// The file formats gtex recognises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Format {
    /// INRIA 3DGS PLY (also the reference code's texture-space PLY with latents).
    InriaPly,
    /// PlayCanvas / SuperSplat compressed PLY.
    CompressedPly,
    /// Niantic SPZ (versions 2–4).
    Spz,
    /// gtex's own `.gtex.exr` texture.
    GtexExr,
    /// glTF binary with `KHR_gaussian_splatting`.
    Glb,
}

impl Format {
    /// A short human name.
    pub fn name(self) -> &'static str {
        match self {
            Format::InriaPly => "3DGS PLY",
            Format::CompressedPly => "compressed PLY (PlayCanvas)",
            Format::Spz => "SPZ",
            Format::GtexExr => "gtex texture (OpenEXR)",
            Format::Glb => "glTF (KHR_gaussian_splatting)",
        }
    }
}

/// What a reader noticed and fixed on the way in; the CLI prints each warning once.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ReadReport {
    pub format: Option<Format>,
    /// Format version where the format has one (SPZ).
    pub version: Option<u32>,
    /// Opacity logits of ±inf clamped to ±[`cv::LOGIT_LIMIT`].
    pub clamped_opacity: usize,
    /// Quaternions that were not unit length and were normalised.
    pub normalized_rotations: usize,
    /// The file stores rotations as normalized integers (a quantized glTF), which are never exactly
    /// unit length: normalising them is expected, not a fix worth a warning.
    #[serde(skip)]
    pub quantized_rotations: bool,
    pub warnings: Vec<String>,
}

impl ReadReport {
    /// Logit → linear opacity, clamping (and counting) infinite logits.
    pub(crate) fn opacity_from_logit(&mut self, logit: f32) -> f64 {
        if logit.is_infinite() {
            self.clamped_opacity += 1;
            return cv::sigmoid(logit.clamp(-cv::LOGIT_LIMIT, cv::LOGIT_LIMIT));
        }
        cv::sigmoid(logit)
    }

    /// Final pass every reader runs: normalises quaternions (a zero one is an error naming its
    /// index), and rejects non-finite values, so that what leaves a reader satisfies
    /// [`Splats::check`].
    pub(crate) fn finish(&mut self, s: &mut Splats) -> std::result::Result<(), ParseError> {
        for (i, q) in s.rotations.iter_mut().enumerate() {
            let n = cv::normalize_quat(*q)
                .ok_or_else(|| ParseError(format!("splat {i}: rotation quaternion {:?} is zero or not finite", cv::quat_to_wxyz(*q))))?;
            if n != *q {
                self.normalized_rotations += 1;
            }
            *q = n;
        }
        for i in 0..s.len() {
            if !s.positions[i].is_finite() {
                return Err(ParseError(format!("splat {i}: position {} is not finite", s.positions[i])));
            }
            let sc = s.scales[i];
            if !sc.is_finite() || sc.min_element() < 0.0 {
                return Err(ParseError(format!("splat {i}: scale {sc} is not finite (log scale overflow?)")));
            }
            if !(0.0..=1.0).contains(&s.opacities[i]) {
                return Err(ParseError(format!("splat {i}: opacity is not a number")));
            }
        }
        let per = s.sh.per_splat();
        if let Some(k) = s.sh.coeffs.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            return Err(ParseError(format!("splat {}: SH coefficient {} is not finite", k / per, k % per)));
        }
        if let Some(nrm) = &s.normals {
            if let Some(i) = nrm.iter().position(|v| !v.is_finite()) {
                return Err(ParseError(format!("splat {i}: normal is not finite")));
            }
        }
        if self.clamped_opacity > 0 {
            self.warnings.push(format!(
                "{} opacity logits are ±inf (opacity exactly 0 or 1); read as logit ±{}",
                self.clamped_opacity,
                cv::LOGIT_LIMIT
            ));
        }
        if self.normalized_rotations > 0 && !self.quantized_rotations {
            self.warnings.push(format!("{} rotation quaternions were not unit length; normalised", self.normalized_rotations));
        }
        Ok(())
    }
}

/// Anything gtex can read.
#[derive(Clone, Debug)]
pub enum Asset {
    Splats(Splats, ReadReport),
    Texture(GaussianTexture),
}

fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::io(path, e))
}

/// Detects the format from the file's first bytes (and, for PLY, its header), falling back to
/// the extension only to word the error.
pub fn detect(path: &Path, bytes: &[u8]) -> Result<Format> {
    if gtex_exr::is_exr(bytes) {
        return Ok(Format::GtexExr);
    }
    if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
        let h = ply::parse_header(bytes).at(path)?;
        return Ok(if compressed_ply::is_compressed(&h) { Format::CompressedPly } else { Format::InriaPly });
    }
    if spz::looks_like_spz(bytes) {
        return Ok(Format::Spz);
    }
    if bytes.starts_with(b"glTF") {
        return Ok(Format::Glb);
    }
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let msg = match ext.as_str() {
        "ply" => "not a PLY file (no 'ply' magic)".to_string(),
        "spz" => "not an SPZ file (neither gzip nor 'NGSP' magic)".to_string(),
        "exr" => "not an OpenEXR file (bad magic number)".to_string(),
        "glb" => "not a GLB file (no 'glTF' magic)".to_string(),

        "" => "unknown file format (no extension, and the contents match no supported format)".to_string(),
        e => format!("unknown file format '.{e}' (supported: .ply, .compressed.ply, .spz, .glb, .gltf, .gtex.exr)"),
    };
    Err(Error::format(path, msg))
}

/// A glTF input's triangle surface and each triangle's display colour ([`gltf::mesh::read_base`]).
pub type BaseSurface = (Mesh, gltf::mesh::TriangleColors);

/// Reads any supported file.
pub fn read(path: &Path) -> Result<Asset> {
    read_with_base(path, false).map(|(a, _)| a)
}

/// [`read`], and with `base` also the triangle surface of a glTF input beside its splats, from
/// the same document (`None` for other inputs and for glTF without triangles).
pub fn read_with_base(path: &Path, base: bool) -> Result<(Asset, Option<BaseSurface>)> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let gltf_read = |doc: gltf::Document, mut report: ReadReport| -> Result<(Asset, Option<BaseSurface>)> {
        let s = read_gltf_splats(path, &doc, &mut report)?;
        let surface = if base { gltf::mesh::read_base(&doc).map_err(|m| Error::format(path, m))? } else { None };
        Ok((Asset::Splats(s, report), surface))
    };
    if name.ends_with(".gltf") {
        let doc = gltf_document(path, &read_bytes(path)?)?;
        return gltf_read(doc, ReadReport { format: Some(Format::Glb), ..Default::default() });
    }
    let bytes = read_bytes(path)?;
    let format = detect(path, &bytes)?;
    let mut report = ReadReport { format: Some(format), ..Default::default() };
    let splats = match format {
        Format::GtexExr => return Ok((Asset::Texture(gtex_exr::read(&bytes).at(path)?), None)),
        Format::InriaPly => {
            let h = ply::parse_header(&bytes).at(path)?;
            ply::read_inria(&bytes, &h, &mut report).at(path)?
        }
        Format::CompressedPly => {
            let h = ply::parse_header(&bytes).at(path)?;
            compressed_ply::read(&bytes, &h, &mut report).at(path)?
        }
        Format::Spz => spz::read(&bytes, &mut report).at(path)?,
        Format::Glb => return gltf_read(gltf_document(path, &bytes)?, report),
    };
    Ok((Asset::Splats(splats, report), None))
}

/// Checks a splat glTF (`.glb` or `.gltf`) against the `KHR_gaussian_splatting` rules
/// ([`gltf::validate`]); a file that is not glTF, or not readable as glTF, is an error.
pub fn validate_gltf(path: &Path) -> Result<(Vec<gltf::validate::Violation>, gltf::validate::Summary)> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let bytes = read_bytes(path)?;
    if !name.ends_with(".gltf") && !bytes.starts_with(b"glTF") {
        return Err(Error::unsupported(path, "validate checks glTF files (.glb or .gltf)"));
    }
    Ok(gltf::validate::validate(&gltf_document(path, &bytes)?))
}

/// The glTF document in `bytes` read from `path`: JSON with its files beside it for a `.gltf`
/// name, else a GLB.
fn gltf_document(path: &Path, bytes: &[u8]) -> Result<gltf::Document> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let doc = if name.ends_with(".gltf") {
        gltf::Document::from_gltf(bytes, path.parent().unwrap_or(Path::new(".")))
    } else {
        gltf::Document::from_glb(bytes)
    };
    doc.map_err(|m| Error::format(path, m))
}

/// The splats of a glTF document (GLB or `.gltf`), through the same final pass as every reader.
fn read_gltf_splats(path: &Path, doc: &gltf::Document, report: &mut ReadReport) -> Result<Splats> {
    let mut s = gltf::splats::read(doc).map_err(|m| Error::format(path, m))?;
    s.extra = gltf::extension::read_binding(doc, s.len()).at(path)?;
    report.quantized_rotations = gltf::splats::rotations_quantized(doc);
    report.finish(&mut s).at(path)?;
    Ok(s)
}

/// Reads a file that must hold splats (a texture is turned into its flat-patch splats).
pub fn read_splats(path: &Path) -> Result<(Splats, ReadReport)> {
    match read(path)? {
        Asset::Splats(s, r) => Ok((s, r)),
        Asset::Texture(t) => Ok((t.to_splats(), ReadReport { format: Some(Format::GtexExr), ..Default::default() })),
    }
}

/// Reads a `.gtex.exr` texture.
pub fn read_texture(path: &Path) -> Result<GaussianTexture> {
    match read(path)? {
        Asset::Texture(t) => Ok(t),
        Asset::Splats(..) => Err(Error::format(path, "expected a gtex texture (.gtex.exr), found a splat capture")),
    }
}

/// Bytes free for an unprivileged writer on the file system that holds `path`'s folder (`None`
/// where that cannot be asked).
pub fn free_space(path: &Path) -> Option<u64> {
    #[cfg(unix)]
    {
        use std::os::unix::ffi::OsStrExt;
        let dir = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
        // SAFETY: statvfs is a plain C struct of integers, for which all-zero bytes are valid.
        let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
        // SAFETY: `c` is a NUL-terminated path and `st` a statvfs the call fills in.
        if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
            return None;
        }
        Some(st.f_bavail as u64 * st.f_frsize as u64)
    }
    #[cfg(not(unix))]
    {
        let _ = path;
        None
    }
}

/// Temporary files of writes in progress, so that a front end's signal handler can remove them
/// ([`remove_pending_temporaries`]) when the process is interrupted.
static PENDING: std::sync::Mutex<Vec<std::path::PathBuf>> = std::sync::Mutex::new(Vec::new());

/// Removes the temporary files of every write still in progress (for SIGINT/SIGTERM handlers;
/// the process is about to exit, so the writes will not finish).
pub fn remove_pending_temporaries() {
    if let Ok(mut p) = PENDING.lock() {
        for f in p.drain(..) {
            let _ = std::fs::remove_file(f);
        }
    }
}

/// [`remove_pending_temporaries`], then ends the process with `code` while still holding the
/// list, so that no other thread (a batch's workers) can start a write in between.
pub fn remove_pending_temporaries_and_exit(code: i32) -> ! {
    let guard = PENDING.lock();
    if let Ok(mut p) = guard {
        for f in p.drain(..) {
            let _ = std::fs::remove_file(f);
        }
        std::process::exit(code)
    }
    std::process::exit(code)
}

fn unlist(path: &Path) {
    if let Ok(mut p) = PENDING.lock() {
        p.retain(|q| q != path);
    }
}

/// Writes `path` through a temporary file in the same folder, renamed into place only when
/// `f` succeeded: a failure leaves no file (and an existing file untouched). A missing output
/// folder is reported under the output's own name.
pub fn write_atomic(path: &Path, f: impl FnOnce(&mut std::fs::File) -> Result<()>) -> Result<()> {
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        return Err(Error::io(
            path,
            std::io::Error::new(std::io::ErrorKind::NotFound, format!("the folder {} does not exist", dir.display())),
        ));
    }
    // Created and listed under the list's lock: an interrupt's handler sees every temporary.
    let mut tmp = {
        let mut listed = PENDING.lock().unwrap_or_else(|e| e.into_inner());
        let t = tempfile::Builder::new().prefix(".gtex-").suffix(".tmp").tempfile_in(dir).map_err(|e| Error::io(path, e))?;
        listed.push(t.path().to_path_buf());
        t
    };
    let tmp_path = tmp.path().to_path_buf();
    let result = (|| {
        f(tmp.as_file_mut())?;
        tmp.as_file_mut().flush().map_err(|e| Error::io(path, e))?;
        // Temporary files are created private (0600); the result is an ordinary file.
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644)).map_err(|e| Error::io(path, e))?;
        }
        tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
        Ok(())
    })();
    unlist(&tmp_path);
    result
}

/// The splat outputs gtex writes, chosen by the output file's extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplatOutput {
    /// INRIA 3DGS PLY.
    Ply,
    /// Niantic SPZ (lossy: 24-bit positions, 8-bit everything else).
    Spz,
    /// glTF binary with `KHR_gaussian_splatting`.
    Glb,
    /// JSON glTF with an external `.bin` beside it.
    Gltf,
}

impl SplatOutput {
    /// The output kind named by `path`'s extension.
    pub fn from_path(path: &Path) -> Result<SplatOutput> {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
        if name.ends_with(".compressed.ply") {
            return Err(Error::unsupported(path, "compressed PLY is read-only (write .ply, .spz, .glb or .gltf)"));
        }
        Ok(if name.ends_with(".ply") {
            SplatOutput::Ply
        } else if name.ends_with(".spz") {
            SplatOutput::Spz
        } else if name.ends_with(".glb") {
            SplatOutput::Glb
        } else if name.ends_with(".gltf") {
            SplatOutput::Gltf
        } else {
            return Err(Error::unsupported(path, "unknown output extension for splats (use .ply, .spz, .glb or .gltf)"));
        })
    }

    fn is_gltf(self) -> bool {
        matches!(self, SplatOutput::Glb | SplatOutput::Gltf)
    }
}

/// How [`write_splats`] writes: the one set of output settings every splat format takes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WriteOptions {
    /// Which SH bands to keep (every format).
    pub sh: ShPolicy,
    /// SPZ version and SH bits (`.spz` outputs; the SH bits also of an SPZ payload in glTF).
    pub spz: spz::SpzOptions,
    /// Frame conversion (glTF only).
    pub axes: gltf::Axes,
    /// Rotation and opacity as normalized 16-bit integers (glTF only, lossy).
    pub quantize: bool,
    /// The splats as an SPZ payload inside the glTF (`KHR_gaussian_splatting_compression_spz_2`;
    /// glTF only, lossy as SPZ is).
    pub compress: gltf::Compression,
}

impl Default for WriteOptions {
    fn default() -> Self {
        WriteOptions {
            sh: ShPolicy::Keep,
            spz: spz::SpzOptions::default(),
            axes: gltf::Axes::AsIs,
            quantize: false,
            compress: gltf::Compression::None,
        }
    }
}

/// What [`write_splats`] wrote.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct WriteReport {
    pub splats: usize,
    /// SH degree written.
    pub sh_degree: u8,
    /// Share of the SH energy (DC included) in the bands the policy dropped.
    pub dropped_sh_energy: f64,
    /// Quantized glTF: scales clamped to the largest the quantization holds
    /// ([`gltf::ExportReport::clamped_scales`]).
    pub clamped_scales: usize,
}

/// Writes `splats` to `path` in the format its extension names (see [`SplatOutput`]),
/// atomically, after checking their invariants; options that do not apply to the format are
/// refused rather than ignored.
pub fn write_splats(path: &Path, splats: &Splats, opt: &WriteOptions) -> Result<WriteReport> {
    let kind = SplatOutput::from_path(path)?;
    if !kind.is_gltf() && (opt.axes != gltf::Axes::AsIs || opt.quantize || opt.compress != gltf::Compression::None) {
        return Err(Error::Usage(format!("{}: axes conversion, quantization and compression apply to glTF outputs only", path.display())));
    }
    if opt.quantize && opt.compress != gltf::Compression::None {
        return Err(Error::Usage(format!("{}: quantization and SPZ compression are two encodings; choose one", path.display())));
    }
    splats.check().map_err(|m| Error::invalid(path, m))?;
    let degree = opt.sh.degree_for(&splats.sh);
    let mut dropped = 0.0;
    let truncated;
    let splats = if degree < splats.sh.degree {
        let mut t = splats.clone();
        dropped = t.sh.truncate(degree);
        truncated = t;
        &truncated
    } else {
        splats
    };
    let gopt = gltf::ExportOptions {
        axes: opt.axes,
        sh: ShPolicy::Keep,
        texture: None,
        quantize: opt.quantize,
        compress: opt.compress,
        spz_sh_bits: opt.spz.sh_bits,
    };
    let mut clamped = 0;
    match kind {
        SplatOutput::Gltf => {
            // JSON + a .bin beside it: the buffer is written first, then the JSON that names it.
            let stem = path.file_stem().and_then(|n| n.to_str()).unwrap_or("splats");
            let bin_name = format!("{stem}.bin");
            let mut json = Vec::new();
            let (rep, bin) = gltf::write_gltf(splats, None, &gopt, &bin_name, &mut json).map_err(|e| Error::io(path, e))?;
            clamped = rep.clamped_scales;
            let bin_path = path.with_file_name(&bin_name);
            write_atomic(&bin_path, |f| f.write_all(&bin).map_err(|e| Error::io(&bin_path, e)))?;
            write_atomic(path, |f| f.write_all(&json).map_err(|e| Error::io(path, e)))?;
        }
        SplatOutput::Glb => {
            clamped = write_glb(path, splats, None, &gopt)?.clamped_scales;
        }
        SplatOutput::Spz => {
            let bytes = spz::encode(splats, &opt.spz).map_err(|m| Error::invalid(path, m.0))?;
            write_atomic(path, |f| f.write_all(&bytes).map_err(|e| Error::io(path, e)))?;
        }
        SplatOutput::Ply => write_atomic(path, |f| {
            let mut w = std::io::BufWriter::new(f);
            ply::write_inria(splats, &mut w).and_then(|_| w.flush()).map_err(|e| Error::io(path, e))
        })?,
    }
    Ok(WriteReport { splats: splats.len(), sh_degree: degree, dropped_sh_energy: dropped, clamped_scales: clamped })
}

/// Writes `splats` (and an optional base mesh) as GLB, atomically, after checking their invariants.
pub fn write_glb(path: &Path, splats: &Splats, mesh: Option<&Mesh>, opt: &gltf::ExportOptions) -> Result<gltf::ExportReport> {
    splats.check().map_err(|m| Error::invalid(path, m))?;
    let mut rep = None;
    write_atomic(path, |f| {
        let mut w = std::io::BufWriter::new(f);
        rep = Some(gltf::write_glb(splats, mesh, opt, &mut w).map_err(|e| Error::io(path, e))?);
        w.flush().map_err(|e| Error::io(path, e))
    })?;
    rep.ok_or_else(|| Error::invalid(path, "GLB export produced no report"))
}

/// Opens a glTF document: `.gltf` (with the files beside it) by extension, else a GLB.
pub fn read_gltf_document(path: &Path) -> Result<gltf::Document> {
    gltf_document(path, &read_bytes(path)?)
}

/// Reads a triangle mesh: `.obj`, `.ply` (faces as lists) or `.gltf`/`.glb`, by extension. The
/// mesh is as the file has it (n-gons triangulated, counted in the report); cleaning is the mesh
/// stage's (`mesh::load`).
pub fn read_mesh(path: &Path, report: &mut CleanReport) -> Result<Mesh> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    if name.ends_with(".obj") {
        obj::read(&read_bytes(path)?, report).at(path)
    } else if name.ends_with(".ply") {
        let bytes = read_bytes(path)?;
        let h = ply::parse_header(&bytes).at(path)?;
        ply::read_mesh(&bytes, &h, report).at(path)
    } else if name.ends_with(".glb") || name.ends_with(".gltf") {
        gltf::mesh::read(&read_gltf_document(path)?).map_err(|m| Error::format(path, m))
    } else {
        Err(Error::unsupported(path, "unknown mesh format (use .obj, .ply, .glb or .gltf)"))
    }
}

/// A mesh file's vertices in the file's own order — what a tool that edits the file's mesh
/// (Blender writing a posed OBJ) indexes: an OBJ's `v` statements in order (the reader's `tobj`
/// renumbers them by first use), any other format's vertices as [`read_mesh`] gives them.
pub fn read_mesh_vertices(path: &Path) -> Result<Vec<glam::DVec3>> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    if name.ends_with(".obj") {
        obj::vertices(&read_bytes(path)?).at(path)
    } else {
        Ok(read_mesh(path, &mut CleanReport::default())?.positions)
    }
}

/// Writes a mesh with its UVs as `.obj` or `.glb`, atomically.
pub fn write_mesh(path: &Path, mesh: &Mesh) -> Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let glb = name.ends_with(".glb");
    if !glb && !name.ends_with(".obj") {
        return Err(Error::unsupported(path, "meshes are written as .obj or .glb"));
    }
    write_atomic(path, |f| {
        let mut w = std::io::BufWriter::new(f);
        let r = if glb { gltf::write_mesh_glb(mesh, &mut w) } else { obj::write(mesh, &mut w) };
        r.and_then(|_| w.flush()).map_err(|e| Error::io(path, e))
    })
}

/// Writes a texture to `.gtex.exr`.
pub fn write_texture(path: &Path, tex: &GaussianTexture, precision: gtex_exr::Precision) -> Result<()> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    if !name.ends_with(".exr") {
        return Err(Error::unsupported(path, "textures are written as .gtex.exr"));
    }
    let v = tex.validate().map_err(|m| Error::invalid(path, m))?;
    if v.non_finite > 0 {
        return Err(Error::invalid(path, format!("{} texels hold non-finite values", v.non_finite)));
    }
    write_atomic(path, |f| gtex_exr::write(tex, f, precision).map_err(|m| Error::invalid(path, m)))
}
