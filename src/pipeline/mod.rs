//! Compositions of stages that every front end needs (the CLI, the Blender add-on through the
//! CLI, a Rust pipeline): the decisions that used to live in the command-line shell.
//!
//! Each function here only chains library calls and attaches the right file to a stage's error;
//! the stages stay testable alone.

use crate::core::mesh::Mesh;
use crate::core::splats::Splats;
use crate::core::texture::GaussianTexture;
use crate::error::{Error, Result};
use crate::formats::{self, gltf, Asset, ReadReport};
use crate::frame::Up;
use crate::render::Camera;
use crate::texturize::{self, TexturizeOptions};
use std::path::Path;

pub mod diff;
pub mod encoding;
pub mod report;
mod request;
pub mod viewer_safe;
pub use request::{
    bake_file, check_output, prepare_bake, prepare_uvs, write_requested, BakeRequest, Baked, BakedFile, Charts, PreparedBake,
};

/// What `render` and `view` show: a capture's splats, or a texture's flat patch.
pub struct Scene {
    pub splats: Splats,
    /// The up direction to frame cameras with: a texture's patch is +z up unless the caller
    /// said otherwise; a capture keeps the caller's choice (auto: fitted).
    pub up: Up,
    /// What the reader fixed (empty for textures).
    pub report: ReadReport,
    /// Whether the input was a texture.
    pub from_texture: bool,
    /// A relightable texture's own light (its splats carry their materials as
    /// `core::shading::PHONG` columns).
    pub light: Option<crate::core::splats::Sh>,
    /// A glTF input's triangle surface beside its splats (a bake's base mesh), when asked for
    /// ([`read_scene_with_base`]).
    pub base: Option<formats::BaseSurface>,
    /// A material texture's materials as stored (latents undecoded, with their decoder), one row
    /// per splat; splats read from a file carry theirs as Phong columns ([`Scene::materials`]).
    pub texture_materials: Option<crate::core::shading::Materials>,
}

impl Scene {
    /// What a renderer relights the splats from: a texture's stored materials, or the splats'
    /// Phong columns (made on demand); `None` without materials.
    pub fn materials(&self) -> Option<std::borrow::Cow<'_, crate::core::shading::Materials>> {
        match &self.texture_materials {
            Some(m) => Some(std::borrow::Cow::Borrowed(m)),
            None => crate::core::shading::Materials::of_splats(&self.splats).map(std::borrow::Cow::Owned),
        }
    }
}

/// Reads a capture or a texture as a scene to render.
pub fn read_scene(path: &Path, up: Up) -> Result<Scene> {
    read_scene_with_base(path, up, false)
}

/// [`read_scene`], and with `base` a glTF input's base mesh ([`Scene::base`]), read from the same
/// document.
pub fn read_scene_with_base(path: &Path, up: Up, base: bool) -> Result<Scene> {
    let (asset, surface) = formats::read_with_base(path, base)?;
    Ok(match asset {
        Asset::Splats(splats, report) => {
            Scene { splats, up, report, from_texture: false, light: None, base: surface, texture_materials: None }
        }
        Asset::Texture(t) => Scene {
            texture_materials: t.materials(),
            light: t.appearance.light().cloned(),
            splats: t.to_splats(),
            up: if up == Up::Auto { Up::Axis(glam::Vec3::Z) } else { up },
            report: ReadReport::default(),
            from_texture: true,
            base: None,
        },
    })
}

/// The light a render of `scene` shades its materials under: see [`light_for`].
pub fn scene_light(scene: &Scene, input: &Path, spec: Option<&crate::core::shading::LightSpec>) -> Result<Option<crate::core::splats::Sh>> {
    light_for(&scene.splats, scene.light.as_ref(), input, spec)
}

/// The light splats read from `input` are shaded under: `spec`'s (its files read, each error
/// naming its file), or `own` (a texture's own light) when they carry Phong columns; `None` for
/// splats without materials and no `spec`. A `spec` for splats without materials is an error
/// naming `input`.
pub fn light_for(
    splats: &crate::core::splats::Splats,
    own: Option<&crate::core::splats::Sh>,
    input: &Path,
    spec: Option<&crate::core::shading::LightSpec>,
) -> Result<Option<crate::core::splats::Sh>> {
    let has = crate::core::shading::has_phong_columns(splats);
    match spec {
        Some(_) if !has => Err(Error::unsupported(
            input,
            "no materials to relight (a phong or latent texture, or splats with kd_0…normal_2 columns; texturize --appearance phong makes one)",
        )),
        Some(spec) => Ok(Some(formats::light::resolve(spec)?)),
        None if has => Ok(own.cloned()),
        None => Ok(None),
    }
}

/// Replaces the SH colour of splats with Phong columns by their shading under `light`, projected
/// onto SH of `degree` (`core::shading::relight`); splats without materials are left alone.
pub fn relight_splats(s: &mut crate::core::splats::Splats, light: &crate::core::splats::Sh, degree: u8) {
    if let Some(v) = crate::core::shading::phong_columns(s) {
        s.sh = crate::core::shading::relight(&v, light, degree);
    }
}

/// Reads `path` as a texture; a capture is texturized with `opt` first (errors name `path`).
pub fn read_or_texturize(path: &Path, opt: &TexturizeOptions) -> Result<GaussianTexture> {
    match formats::read(path)? {
        Asset::Texture(t) => Ok(t),
        Asset::Splats(s, _) => texturize_capture(&s, path, opt),
    }
}

/// Texturizes a capture read from `path` (errors name it).
pub fn texturize_capture(s: &Splats, path: &Path, opt: &TexturizeOptions) -> Result<GaussianTexture> {
    Ok(texturize::texturize(s, opt).map_err(|e| Error::texturize(path, e))?.texture)
}

/// Texturizes a capture (read from `capture`) in the UV space of the mesh at `mesh_path`
/// ([`texturize::curved`]): the mesh is loaded and cleaned as for a bake; errors that come
/// from the mesh (no UVs, no surface, a mesh that does not fit the capture) name it, the others
/// the capture.
pub fn texturize_on_mesh(s: &Splats, capture: &Path, mesh_path: &Path, opt: &TexturizeOptions) -> Result<(texturize::Texturized, Mesh)> {
    let (m, _) = crate::mesh::load(mesh_path)?;
    use crate::error::TexturizeError as E;
    match texturize::curved::texturize_on_mesh(s, &m, opt) {
        Ok(t) => Ok((t, m)),
        Err(e @ (E::NoUvs | E::NoSurface | E::Misfit { .. })) => Err(Error::texturize(mesh_path, e)),
        Err(e) => Err(Error::texturize(capture, e)),
    }
}

/// Reads a camera JSON file (`{"width","height","fx","fy","cx","cy","world_to_camera"}`) and
/// validates it.
pub fn read_camera_json(path: &Path) -> Result<Camera> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let cam: Camera = serde_json::from_str(&text).map_err(|e| Error::format(path, format!("camera JSON: {e}")))?;
    cam.validate().map_err(|m| Error::invalid(path, m))?;
    Ok(cam)
}

/// A finished bake, ready to write: the world-space splats, the stage's report, and the
/// `GTEX_gaussian_texture` data a GLB carries with it.
pub struct BakeOutput<'a> {
    pub splats: Splats,
    pub report: crate::bake::BakeReport,
    pub mesh: &'a Mesh,
    pub extension: gltf::TextureExtension<'a>,
    /// The coordinates the bake synthesized at when charts were aligned (indexed like
    /// `mesh.uvs`); a GLB carries them as the base mesh's TEXCOORD_1.
    pub synthesis_uvs: Option<Vec<glam::DVec2>>,
    /// A material bake's light (the one its SH radiance was shaded under).
    pub light: Option<crate::core::splats::Sh>,
    /// What a `viewer_safe` request changed and measured.
    pub viewer_safe: Option<viewer_safe::ViewerSafeReport>,
}

impl BakeOutput<'_> {
    /// The mesh as the bake saw it: the base mesh with the synthesis coordinates as its UVs.
    pub fn synthesis_mesh(&self) -> std::borrow::Cow<'_, Mesh> {
        match &self.synthesis_uvs {
            Some(uvs) => std::borrow::Cow::Owned(Mesh { uvs: uvs.clone(), ..self.mesh.clone() }),
            None => std::borrow::Cow::Borrowed(self.mesh),
        }
    }
}

/// Bakes `tex` onto `mesh` (which has its UVs, see `mesh::prepare_uvs`) and returns everything a
/// writer needs; errors caused by the mesh name `mesh_path`, argument errors name no file.
pub fn bake<'a>(mesh: &'a Mesh, mesh_path: &Path, tex: &'a GaussianTexture, opt: &crate::bake::BakeOptions) -> Result<BakeOutput<'a>> {
    use crate::error::BakeError;
    // Aligned once here, so the GLB can carry the coordinates the bake used.
    let (syn_mesh, charts) = crate::bake::synthesis_mesh(mesh, opt);
    let inner = crate::bake::BakeOptions { align_charts: false, ..opt.clone() };
    let (splats, mut report) = crate::bake::bake(&syn_mesh, tex, &inner).map_err(|e| match e {
        BakeError::NoUvs | BakeError::NoSurface | BakeError::UvScale | BakeError::UvBox { .. } => Error::bake(mesh_path, e),
        other => Error::from(other),
    })?;
    report.charts = charts;
    let mut splats = splats;
    if opt.bind {
        // The corners as the file's own vertex indices, for tools that deform the file's mesh.
        let source = formats::read_mesh_vertices(mesh_path)?;
        let cols = crate::bake::bind::corner_columns(mesh, &source, &splats).map_err(|e| Error::bake(mesh_path, e.into()))?;
        splats.extra.extend(cols);
    }
    let synthesis_uvs = match syn_mesh {
        std::borrow::Cow::Owned(m) => Some(m.uvs),
        std::borrow::Cow::Borrowed(_) => None,
    };
    let extension = gltf::TextureExtension {
        texture: tex,
        synthesis: opt.synth.clone(),
        resolution: report.resolution,
        texel_size: report.texel_size,
        min_opacity: opt.min_opacity,
        synthesis_uvs: None,
        binding: None,
        materials: None,
    };
    let light = crate::bake::bake_light(tex, opt);
    Ok(BakeOutput { splats, report, mesh, extension, synthesis_uvs, light, viewer_safe: None })
}

/// Writes a bake: `.glb` (splats, the base mesh beside them and `GTEX_gaussian_texture`, SH bands
/// and encoding chosen by `enc`), or any other splat output through [`formats::write_splats`].
pub fn write_bake(path: &Path, out: &BakeOutput, enc: &Encoding) -> Result<formats::WriteReport> {
    write_bake_parts(path, &out.splats, out.mesh, &out.extension, out.synthesis_uvs.as_deref(), out.light.as_ref(), enc)
}

/// How a bake's splats are encoded: SH bands kept, quantized accessors, SPZ inside glTF.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Encoding {
    pub sh: crate::core::splats::ShPolicy,
    pub quantize: bool,
    pub compress: gltf::Compression,
    /// Bits of the higher SH bands in an SPZ output or payload.
    pub spz_sh_bits: formats::spz::ShBits,
}

/// [`write_bake`] from a bake's parts (shared with `Baked::write`).
fn write_bake_parts(
    path: &Path,
    splats: &Splats,
    mesh: &Mesh,
    extension: &gltf::TextureExtension,
    synthesis_uvs: Option<&[glam::DVec2]>,
    light: Option<&crate::core::splats::Sh>,
    enc: &Encoding,
) -> Result<formats::WriteReport> {
    let Encoding { sh, quantize, compress, spz_sh_bits } = *enc;
    let spz = formats::spz::SpzOptions { sh_bits: spz_sh_bits, ..Default::default() };
    if formats::SplatOutput::from_path(path)? == formats::SplatOutput::Glb {
        // The bake is in the mesh's own frame: written as is, with the base mesh beside the splats.
        // The unbaked texture travels along, so an engine can synthesize at run time; the base
        // mesh's TEXCOORD_0 is its atlas, and its TEXCOORD_1 the chart-aligned coordinates the bake
        // synthesized at (when it aligned them).
        let bind: Vec<crate::core::splats::Column> =
            splats.extra.iter().filter(|c| crate::core::splats::BINDING_COLUMNS.contains(&c.name.as_str())).cloned().collect();
        let mats: Vec<crate::core::splats::Column> =
            splats.extra.iter().filter(|c| crate::core::shading::PHONG.contains(&c.name.as_str())).cloned().collect();
        let ext = gltf::TextureExtension {
            synthesis_uvs,
            binding: (!bind.is_empty()).then_some(bind.as_slice()),
            materials: light.filter(|_| !mats.is_empty()).map(|l| (mats.as_slice(), l)),
            ..extension.clone()
        };
        let eo = gltf::ExportOptions { sh, texture: Some(ext), compress, quantize, spz_sh_bits, ..Default::default() };
        let r = formats::write_glb(path, splats, Some(mesh), &eo)?;
        return Ok(formats::WriteReport {
            splats: r.splats,
            sh_degree: r.sh_degree,
            dropped_sh_energy: r.dropped_sh_energy,
            clamped_scales: r.clamped_scales,
        });
    }
    if (quantize || compress != gltf::Compression::None) && !matches!(formats::SplatOutput::from_path(path)?, formats::SplatOutput::Gltf) {
        // A non-glTF output keeps its own encoding (what max_loss_db measured was glTF's).
        return formats::write_splats(path, splats, &formats::WriteOptions { sh, spz, ..Default::default() });
    }
    formats::write_splats(path, splats, &formats::WriteOptions { sh, compress, quantize, spz, ..Default::default() })
}

/// What the run-time path (`live`) renders from: a bake GLB's base mesh and its
/// `GTEX_gaussian_texture` (the unbaked texture, the synthesis and the density).
pub struct LiveInput {
    pub mesh: Mesh,
    pub extension: gltf::TextureExtensionData,
}

impl LiveInput {
    /// The bake options that reproduce the file's bake.
    pub fn bake_options(&self) -> crate::bake::BakeOptions {
        crate::bake::BakeOptions {
            texel_size: Some(self.extension.texel_size),
            synth: self.extension.synthesis.clone(),
            min_opacity: self.extension.min_opacity,
            // The base mesh's UVs as read are already the coordinates the bake synthesized at.
            align_charts: false,
            ..Default::default()
        }
    }
}

/// Reads a bake's `.glb` (or `.gltf`) for the run-time path: its base mesh and
/// `GTEX_gaussian_texture`, which it must have.
pub fn read_live(path: &Path) -> Result<LiveInput> {
    let doc = formats::read_gltf_document(path)?;
    let extension = gltf::extension::read(&doc).map_err(|m| Error::format(path, m))?.ok_or_else(|| {
        Error::invalid(
            path,
            format!("no {} extension (the run-time path needs a bake written with `gtex bake … -o FILE.glb`)", gltf::extension::NAME),
        )
    })?;
    if extension.resolution == 0 || !(extension.texel_size > 0.0) {
        return Err(Error::invalid(path, format!("{}: no resolution or texel size", gltf::extension::NAME)));
    }
    let set = extension.tex_coord;
    let mesh = gltf::mesh::read_with_uvs(&doc, set).map_err(|m| Error::format(path, m))?;
    if mesh.uv_triangles.is_none() {
        return Err(Error::invalid(path, format!("the base mesh has no TEXCOORD_{set}")));
    }
    Ok(LiveInput { mesh, extension })
}

/// One run of the synthesis ablation (the paper's Fig. 7–8 study).
pub struct AblationRow {
    /// `repeat`, `random`, `variance`, `autocov`, `full`, `full, no opacity-aware weights`, and
    /// `full, single layer` when a single-layer exemplar is given.
    pub name: String,
    /// N×H×W of the exemplar it ran on.
    pub exemplar: String,
    pub params: crate::synth::SynthParams,
    pub metrics: crate::synth::metrics::Metrics,
    /// Synthesis time (the only value that differs between runs of the study).
    pub ms: f64,
    pub texture: GaussianTexture,
    /// Top view of the synthesized texture (`render_size`²).
    pub top: crate::render::Frame,
}

/// The synthesis ablation: every method on `multi`, the paper's method without its opacity-aware
/// weights, and (given `single`, the same capture texturized with one layer) the paper's method on
/// a single-layer exemplar; each at `size`², measured against its exemplar, with the metrics
/// averaged over `seeds` seeds from `base.seed` on (a row's texture, top view and time are those of
/// the first seed). Returns the exemplar's top view and the rows, in that order.
pub fn ablation(
    multi: &GaussianTexture,
    single: Option<&GaussianTexture>,
    size: usize,
    base: &crate::synth::SynthParams,
    render_size: u32,
    seeds: u32,
) -> Result<(crate::render::Frame, Vec<AblationRow>)> {
    use crate::synth::{metrics, Method, SynthParams, Synthesizer};
    let mut runs: Vec<(String, &GaussianTexture, SynthParams)> =
        Method::all().into_iter().map(|m| (m.name().to_string(), multi, SynthParams { method: m, ..base.clone() })).collect();
    runs.push(("full, no opacity-aware weights".into(), multi, SynthParams { opacity_threshold: -1.0, ..base.clone() }));
    if let Some(s) = single {
        runs.push(("full, single layer".into(), s, base.clone()));
    }
    let mut rows = Vec::new();
    for (name, ex, p) in runs {
        let syn = Synthesizer::new(ex, p.clone(), size)?;
        let t0 = std::time::Instant::now();
        let out = syn.synthesize();
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut m = metrics::measure(ex, &out)?;
        if seeds > 1 {
            let mut all = vec![m];
            for k in 1..seeds {
                let q = SynthParams { seed: p.seed.wrapping_add(k), ..p.clone() };
                all.push(metrics::measure(ex, &Synthesizer::new(ex, q, size)?.synthesize())?);
            }
            m = metrics::Metrics::mean(&all);
        }
        let top = top_view(&out, render_size);
        rows.push(AblationRow {
            name,
            exemplar: format!("{}×{}×{}", ex.layers, ex.height, ex.width),
            params: p,
            metrics: m,
            ms,
            texture: out,
            top,
        });
    }
    Ok((top_view(multi, render_size), rows))
}

/// A texture's top view, as texturize's evaluation frames it.
pub fn top_view(t: &GaussianTexture, size: u32) -> crate::render::Frame {
    let cams = texturize::evaluation_cameras(t.thickness, size);
    crate::render::render(&t.to_splats(), &cams[0].1, &crate::render::RenderOptions::default())
}

/// What [`synthesize_to_file`] wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct StreamedSynthesis {
    /// Stored (non-empty) texels per layer.
    pub stored: Vec<usize>,
    /// Bytes of the file written.
    pub bytes: u64,
    /// Seconds spent counting the stored texels, and synthesizing and writing them.
    pub count_s: f64,
    pub write_s: f64,
    /// Stored texels that break an invariant of [`GaussianTexture::validate`] (0 unless the
    /// exemplar was corrupt: synthesis clamps every texel into its cube and the scale limit).
    pub violations: usize,
}

/// Bytes a streamed synthesis by `syn` holds at most: one band of texels, every one stored, with
/// the per-row runs it is joined from, plus one ZIP block per layer and the blocks in compression.
pub fn synthesis_memory(syn: &crate::synth::Synthesizer) -> f64 {
    let head = syn.head();
    let g = head.grid;
    let texel = formats::gtex_exr::stored_texel_bytes(&head.appearance, formats::gtex_exr::Precision::F32) as f64;
    let band = band_rows(g.width, g.layers) as f64 * g.width as f64 * g.layers as f64;
    let blocks = (g.layers + 2 * rayon::current_num_threads() + 2) as f64 * formats::gtex_exr::block_texels(g.width) as f64;
    3.0 * band * texel + 2.0 * blocks * texel
}

/// The head and stored counts of the texture file at `path`: from the headers alone for a
/// packed (version 2) file, by reading a version-1 (dense) file whole.
pub fn read_texture_head(path: &Path) -> Result<(crate::core::texture::TextureHead, Vec<usize>)> {
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    if let Ok(h) = formats::gtex_exr::read_head(f) {
        return Ok(h);
    }
    let t = formats::read_texture(path)?;
    let counts = (0..t.layers).map(|l| t.layer_run(l).len()).collect();
    Ok((t.head(), counts))
}

/// Rows synthesized together before they are handed to the writer: enough texel-layers (about
/// 2²⁰) to keep every thread busy, few enough that a band of any width stays small.
fn band_rows(size: usize, layers: usize) -> usize {
    ((1usize << 20) / (size * layers).max(1)).clamp(16, size.max(16))
}

/// Synthesizes `syn`'s output straight into a `.gtex.exr` at `path`, band by band, so the texture
/// never exists in memory: a first pass counts each layer's stored texels (opacity ≥
/// `min_opacity`), a second synthesizes the bands and streams them to
/// [`formats::gtex_exr::write_stream`]. Memory: the exemplar, one band and the blocks being
/// compressed. `progress(label, done, total)` reports rows. The file is written atomically.
pub fn synthesize_to_file(
    path: &Path,
    syn: &crate::synth::Synthesizer,
    min_opacity: f32,
    precision: formats::gtex_exr::Precision,
    progress: &(dyn Fn(&str, u64, u64) + Sync),
) -> Result<StreamedSynthesis> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    if !name.ends_with(".exr") {
        return Err(Error::unsupported(path, "textures are written as .gtex.exr"));
    }
    if !(min_opacity > 0.0 && min_opacity <= 1.0) {
        return Err(Error::invalid(path, format!("the smallest stored opacity must be in (0, 1], not {min_opacity}")));
    }
    let head = syn.head();
    let g = head.grid;
    formats::gtex_exr::check_layer_size(g.width, g.height).map_err(|m| Error::invalid(path, m))?;
    let t0 = std::time::Instant::now();
    let rows = g.height as u64;
    let stored = syn.count_stored(min_opacity, &|done| progress("counting", done, rows));
    let count_s = t0.elapsed().as_secs_f64();
    // Refuse a file the disk cannot take before writing any of it (ZIP rarely saves more than a
    // fifth of these columns' bytes, so 0.75 of the raw size is a floor).
    let raw = stored.iter().sum::<usize>() as f64 * formats::gtex_exr::stored_texel_bytes(&head.appearance, precision) as f64;
    if let Some(free) = formats::free_space(path) {
        if raw * 0.75 > free as f64 {
            return Err(Error::invalid(
                path,
                format!("the texture needs about {:.1} GB and the disk has {:.1} GB free", raw * 0.75 / 1e9, free as f64 / 1e9),
            ));
        }
    }
    let t1 = std::time::Instant::now();
    let band = band_rows(g.width, g.layers);
    let violations = std::cell::Cell::new(0usize);
    let (half, limit) = (g.half_extent() * (1.0 + 1e-5), g.scale_limit() * (1.0 + 1e-5));
    formats::write_atomic(path, |f| {
        formats::gtex_exr::write_stream(f, &head, &stored, precision, &mut |sink| {
            for i0 in (0..g.height).step_by(band) {
                let runs = syn.rows_stored(i0..(i0 + band).min(g.height), min_opacity);
                for (l, run) in runs.into_iter().enumerate() {
                    let finite = run.offsets.iter().chain(&run.scales).all(|v| v.is_finite())
                        && run.colour.iter().flatten().chain(run.latent.iter().flatten()).all(|c| c.is_finite());
                    if !finite {
                        return Err(crate::error::EncodeError(format!(
                            "layer {l} near row {i0} synthesizes non-finite values (is the exemplar corrupt?)"
                        )));
                    }
                    let bad = (0..run.len())
                        .filter(|&k| {
                            run.offsets[k].abs().cmpgt(half).any()
                                || run.scales[k].max_element() > limit
                                || (run.rotations[k].length() - 1.0).abs() > 1e-3
                                || !(0.0..=1.0).contains(&run.opacities[k])
                        })
                        .count();
                    violations.set(violations.get() + bad);
                    sink(l, run)?;
                }
                progress("synthesizing and writing", ((i0 + band).min(g.height)) as u64, rows);
            }
            Ok(())
        })
        .map_err(|m| Error::invalid(path, m))
    })?;
    let bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    let violations = violations.into_inner();
    Ok(StreamedSynthesis { stored, bytes, count_s, write_s: t1.elapsed().as_secs_f64(), violations })
}

/// Measures the synthesized texture in the `.gtex.exr` at `path` against exemplar `ex`
/// ([`crate::synth::metrics`]), reading one layer at a time, so the output never exists in
/// memory whole (memory: one layer's feature maps and the measures' window). A version-1 (dense)
/// file is read whole.
pub fn measure_file(ex: &GaussianTexture, path: &Path) -> Result<crate::synth::metrics::Metrics> {
    use crate::error::WithPath;
    use crate::formats::gtex_exr;
    use crate::synth::metrics;
    let open = || std::fs::File::open(path).map_err(|e| Error::io(path, e));
    let head = match gtex_exr::read_head(open()?) {
        Ok((head, _)) => head,
        Err(_) => {
            let out = formats::read_texture(path)?;
            return metrics::measure(ex, &out).map_err(|e| Error::invalid(path, e));
        }
    };
    let g = head.grid;
    if g.layers != ex.layers {
        return Err(Error::invalid(path, format!("the exemplar has {} layers, this texture {}", ex.layers, g.layers)));
    }
    let per = head.appearance.coeffs_per_texel();
    metrics::measure_layers(ex, g.width, g.height, &mut |l| {
        let mut maps = metrics::empty_layer_maps(&head.appearance, g.width, g.height);
        gtex_exr::read_runs(open()?, &|k| k == l, &mut |_, run| {
            metrics::add_run(&mut maps, &run, per);
            Ok(())
        })
        .at(path)?;
        Ok(maps)
    })
    .map_err(|e| match e {
        Error::Synth { path: None, source } => Error::invalid(path, source),
        e => e,
    })
}

/// One bake setting [`bake_to_budget`] measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BudgetTrial {
    pub lod: u32,
    pub min_opacity: f32,
    pub sh_degree: u8,
    pub gaussians: usize,
    /// The lowest PSNR over the views, against the full-detail bake (dB).
    pub psnr_min: f64,
}

/// What [`bake_to_budget`] chose, and how it measured.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BudgetChoice {
    pub budget_db: f64,
    pub lod: u32,
    pub min_opacity: f32,
    pub sh_degree: u8,
    pub gaussians: usize,
    /// The full-detail bake's Gaussians (the default settings).
    pub full_gaussians: usize,
    /// PSNR per view against the full-detail bake, in `views` order.
    pub psnr: Vec<f64>,
    pub views: Vec<&'static str>,
    pub render_size: u32,
    /// Every setting measured, in the order tried.
    pub tried: Vec<BudgetTrial>,
}

/// The views a budget is measured on: straight down and three obliques 30° up, around the bake's
/// bounding box, `up` being the mesh's up axis.
pub const BUDGET_VIEWS: [(&str, f64, f64); 4] =
    [("top", 0.0, 89.0), ("oblique_0", 0.0, 30.0), ("oblique_120", 120.0, 30.0), ("oblique_240", 240.0, 30.0)];

/// The cameras of [`BUDGET_VIEWS`] around `framing`'s bounding box (`up` its up axis) at `size`²
/// pixels: the fixed views every measured comparison renders (budgets, `diff`, encodings, reports,
/// `--viewer-safe`).
pub fn view_cameras(framing: &Splats, up: Up, size: u32) -> Vec<Camera> {
    BUDGET_VIEWS
        .iter()
        .map(|&(_, az, el)| crate::render::CameraSpec::Orbit { azimuth: az, elevation: el, distance: None }.build(framing, up, size, size))
        .collect()
}

/// Opacity cuts a budget tries (with the bake's own, the lowest).
const BUDGET_CUTS: [f32; 7] = [0.02, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5];

/// Bakes `tex` onto `mesh` with the fewest Gaussians whose renders stay within `budget_db` of the
/// full-detail bake (`opt` as given): the level of detail (0–3), the opacity cut and then the SH
/// degree are searched, settings in increasing Gaussian count, each rendered on the CPU from
/// [`BUDGET_VIEWS`] at `size`² pixels (the mesh's `up` axis up) and compared by PSNR; the first
/// that holds on every view wins, with the lowest SH degree that still holds. The full bake always
/// holds, so a choice always exists. `progress(done, total)` counts the settings measured.
#[allow(clippy::too_many_arguments)]
pub fn bake_to_budget<'a>(
    mesh: &'a Mesh,
    mesh_path: &Path,
    tex: &'a GaussianTexture,
    opt: &crate::bake::BakeOptions,
    budget_db: f64,
    size: u32,
    up: glam::Vec3,
    progress: &dyn Fn(u64, u64),
) -> Result<(BakeOutput<'a>, BudgetChoice)> {
    use crate::render::{self, RenderOptions};
    if !(budget_db.is_finite() && budget_db > 0.0) {
        return Err(Error::Usage(format!("an error budget must be a positive number of dB, not {budget_db}")));
    }
    let full = bake(mesh, mesh_path, tex, &crate::bake::BakeOptions { lod: 0, ..opt.clone() })?;
    let cams = view_cameras(&full.splats, Up::Axis(up), size);
    let ro = RenderOptions::default();
    let shoot = |s: &Splats| -> Vec<render::Frame> { cams.iter().map(|c| render::render(s, c, &ro)).collect() };
    let reference = shoot(&full.splats);
    let measure =
        |s: &Splats| -> Vec<f64> { shoot(s).iter().zip(&reference).map(|(a, b)| crate::render::compare::psnr(&a.rgb, &b.rgb)).collect() };
    let mut cuts: Vec<f32> = std::iter::once(opt.min_opacity).chain(BUDGET_CUTS.iter().copied().filter(|&c| c > opt.min_opacity)).collect();
    cuts.dedup();
    let degree = full.splats.sh.degree;
    // Every (level, cut), by the Gaussians they keep.
    let mut bakes: Vec<(u32, BakeOutput<'a>)> = vec![(0, full)];
    for lod in 1..=3u32 {
        bakes.push((lod, bake(mesh, mesh_path, tex, &crate::bake::BakeOptions { lod, ..opt.clone() })?));
    }
    let keep = |s: &Splats, cut: f32| -> Vec<usize> { (0..s.len()).filter(|&i| s.opacities[i] >= cut as f64).collect() };
    let mut settings: Vec<(usize, usize, f32)> = Vec::new();
    for (b, (_, out)) in bakes.iter().enumerate() {
        for &c in &cuts {
            settings.push((keep(&out.splats, c).len(), b, c));
        }
    }
    settings.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.cmp(&b.1)));
    let total = settings.len() as u64;
    let mut tried = Vec::new();
    let mut chosen: Option<(usize, f32, u8, Vec<f64>)> = None;
    for (k, &(_, b, cut)) in settings.iter().enumerate() {
        let (lod, out) = (&bakes[b].0, &bakes[b].1);
        let sel = out.splats.select(&keep(&out.splats, cut));
        let p = measure(&sel);
        let pmin = p.iter().copied().fold(f64::INFINITY, f64::min);
        tried.push(BudgetTrial { lod: *lod, min_opacity: cut, sh_degree: degree, gaussians: sel.len(), psnr_min: pmin });
        progress(k as u64 + 1, total);
        if pmin < budget_db {
            continue;
        }
        // The lowest SH degree that still holds.
        let mut best = (degree, p);
        for d in (0..degree).rev() {
            let mut s = sel.clone();
            s.sh.truncate(d);
            let p = measure(&s);
            let pmin = p.iter().copied().fold(f64::INFINITY, f64::min);
            tried.push(BudgetTrial { lod: *lod, min_opacity: cut, sh_degree: d, gaussians: s.len(), psnr_min: pmin });
            if pmin < budget_db {
                break;
            }
            best = (d, p);
        }
        chosen = Some((b, cut, best.0, best.1));
        break;
    }
    let full_gaussians = bakes[0].1.splats.len();
    // The full bake measures infinite PSNR against itself, so a setting always holds.
    let (b, cut, d, psnr) = chosen.unwrap_or((0, opt.min_opacity, degree, vec![f64::INFINITY; cams.len()]));
    let (lod, mut out) = bakes.swap_remove(b);
    out.splats = out.splats.select(&keep(&out.splats, cut));
    out.splats.sh.truncate(d);
    out.report.gaussians = out.splats.len();
    out.extension.min_opacity = cut;
    let choice = BudgetChoice {
        budget_db,
        lod,
        min_opacity: cut,
        sh_degree: d,
        gaussians: out.splats.len(),
        full_gaussians,
        psnr,
        views: BUDGET_VIEWS.iter().map(|v| v.0).collect(),
        render_size: size,
        tried,
    };
    Ok((out, choice))
}

/// Reads the reference implementation's outputs (`formats::reference`): its texture-space PLY,
/// `light.npy` and decoder parameters (`.npy`, `.safetensors` or `decoder_params.pth`), each error
/// naming its file. Returns the texture
/// and how many Gaussians were clamped into their texel.
pub fn read_reference(ply: &Path, light: &Path, decoder: &Path) -> Result<(GaussianTexture, usize)> {
    let npy = |p: &Path| -> Result<formats::npy::Array> {
        let bytes = std::fs::read(p).map_err(|e| Error::io(p, e))?;
        formats::npy::parse(&bytes).map_err(|e| Error::format(p, e.0))
    };
    let dec_bytes = std::fs::read(decoder).map_err(|e| Error::io(decoder, e))?;
    let params = if formats::reference::is_pytorch(&dec_bytes) {
        formats::reference::decoder_params_pytorch(decoder)
    } else {
        formats::reference::decoder_params(&dec_bytes)
    }
    .map_err(|e| Error::format(decoder, e.0))?;
    let dec = formats::reference::tcnn_decoder(&params).map_err(|e| Error::format(decoder, e.0))?;
    let l = formats::reference::grey_light(&npy(light)?.values).map_err(|e| Error::format(light, e.0))?;
    let (s, _) = formats::read_splats(ply)?;
    formats::reference::texture(&s, dec, l).map_err(|e| Error::format(ply, e.0))
}
