//! A bake of one texture file on one mesh file, described as data: [`BakeRequest`] holds the
//! options of `gtex bake` by the same names (snake_case), so that the CLI, a batch manifest's
//! `options` and the Python package's keyword arguments are one set of names with one set of
//! defaults and one validation, and the same request gives the same bytes through each.

use super::{bake, bake_to_budget, write_bake, BakeOutput, BudgetChoice};
use crate::bake::{BakeOptions, LodTarget};
use crate::core::mesh::Mesh;
use crate::core::params::{Method, SynthParams};
use crate::core::shading::{LightSpec, LightTerm};
use crate::core::splats::ShPolicy;
use crate::core::texture::{Appearance, GaussianTexture};
use crate::error::{Error, Result};
use crate::formats;
use crate::mesh::{unwrap, UvMode, UvOptions};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Where a bake reads the texture: at chart-aligned coordinates (`align`, the default: each UV
/// chart un-mirrored, scaled to one texel size and turned so the texture runs on across its
/// seams) or at the mesh's own UVs (`keep`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Charts {
    #[default]
    Align,
    Keep,
}

impl std::str::FromStr for Charts {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Charts, String> {
        match s {
            "align" => Ok(Charts::Align),
            "keep" => Ok(Charts::Keep),
            _ => Err(format!("'{s}' is not a chart mode (align or keep)")),
        }
    }
}

/// The options of one bake (`gtex bake`'s flags, snake_case). Deserialized with every field
/// optional and unknown fields refused, so a manifest or a keyword argument with a typo is an
/// error rather than a silently different bake. See `gtex bake --help` for each option.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BakeRequest {
    /// World size of one texel; `None`: √(surface area) / 256.
    pub texel_size: Option<f64>,
    pub method: Method,
    pub seed: u32,
    #[serde(with = "via_str")]
    pub uv: UvMode,
    pub min_opacity: f32,
    #[serde(with = "via_str")]
    pub sh_degree: ShPolicy,
    pub charts: Charts,
    pub bind: bool,
    /// At most one of `lod`, `max_gaussians`, `screen_size` and `budget_db`.
    pub lod: Option<u32>,
    pub max_gaussians: Option<f64>,
    pub screen_size: Option<f64>,
    pub budget_db: Option<f64>,
    pub budget_size: u32,
    /// A light spec (`sun:…`, `ambient:…`, `sh:FILE.json`, `env:FILE`, joined with `+`); files
    /// in it are relative to the directory [`BakeRequest::resolve_light`] is given.
    pub light: Option<String>,
    pub pack_attempts: i32,
    pub chart_triangles: usize,
    /// `spz`: a glTF output's splats as an SPZ payload (`KHR_gaussian_splatting_compression_spz_2`).
    #[serde(with = "via_str")]
    pub compress: crate::formats::gltf::Compression,
    /// Bits of the higher SH bands in SPZ (a `.spz` output, or `compress: "spz"`): `"B"` or
    /// `"B1,B2"` (degree 1, degrees 2–3), 1..=8; default `"5,4"`, the SPZ library's.
    pub spz_sh_bits: crate::formats::spz::ShBits,
    /// A glTF output in the most compact encoding (float, quantized, SPZ; SH degree) whose renders
    /// stay within this many dB of the float export's (instead of `sh_degree` and `compress`).
    pub max_loss_db: Option<f64>,
    /// Bring colours above 1 into [0, 1] for viewers that clamp, keeping their light
    /// ([`super::viewer_safe`]); measured. (Left out of the serialized request when false, so the
    /// content hashes of earlier batch outputs stay.)
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub viewer_safe: bool,
}

impl Default for BakeRequest {
    fn default() -> Self {
        BakeRequest {
            texel_size: None,
            method: Method::Full,
            seed: 1,
            uv: UvMode::Auto,
            min_opacity: 1.0 / 255.0,
            sh_degree: ShPolicy::Auto,
            charts: Charts::Align,
            bind: false,
            lod: None,
            max_gaussians: None,
            screen_size: None,
            budget_db: None,
            budget_size: 256,
            light: None,
            pack_attempts: 32,
            chart_triangles: unwrap::CHART_TRIANGLES,
            compress: crate::formats::gltf::Compression::None,
            spz_sh_bits: crate::formats::spz::ShBits::default(),
            max_loss_db: None,
            viewer_safe: false,
        }
    }
}

/// Serde through `FromStr`/`Display` (the command line's spelling: `auto`, `keep`, `2`, …).
mod via_str {
    pub fn serialize<T: std::fmt::Display, S: serde::Serializer>(v: &T, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(v)
    }
    pub fn deserialize<'de, T, D>(d: D) -> Result<T, D::Error>
    where
        T: std::str::FromStr<Err = String>,
        D: serde::Deserializer<'de>,
    {
        // Numbers too (an SH degree of 2), as their text.
        let v = serde_json::Value::deserialize(d)?;
        let text = match v {
            serde_json::Value::String(s) => s,
            serde_json::Value::Number(n) => n.to_string(),
            other => return Err(serde::de::Error::custom(format!("expected a string, found {other}"))),
        };
        text.parse().map_err(serde::de::Error::custom)
    }
    use serde::Deserialize;
}

fn bad(name: &'static str, value: impl std::fmt::Display, msg: &str) -> Error {
    Error::BadOption { name, value: value.to_string(), msg: msg.into() }
}

impl BakeRequest {
    /// The request from a JSON object of options (a manifest's `options`, Python keyword
    /// arguments); unknown names and wrong types are errors naming the option.
    pub fn from_json(v: &serde_json::Value) -> Result<BakeRequest> {
        let r: BakeRequest = serde_path_to_error::deserialize(v.clone()).map_err(|e| {
            let path = e.path().to_string();
            match path.as_str() {
                "." | "" => Error::Usage(format!("options: {}", e.inner())),
                p => Error::Usage(format!("options: {p}: {}", e.inner())),
            }
        })?;
        r.check()?;
        Ok(r)
    }

    /// Checks values that need no file: positive sizes, at most one level-of-detail choice.
    pub fn check(&self) -> Result<()> {
        if let Some(t) = self.texel_size {
            if !(t > 0.0 && t.is_finite()) {
                return Err(bad("texel_size", t, "give a positive world length"));
            }
        }
        if !(self.min_opacity < 1.0) {
            return Err(bad("min_opacity", self.min_opacity, "give an opacity below 1 (a negative one keeps every Gaussian)"));
        }
        if let Some(n) = self.max_gaussians {
            if !(n >= 1.0) {
                return Err(bad("max_gaussians", n, "give at least 1"));
            }
        }
        if let Some(p) = self.screen_size {
            if !(p >= 1.0 && p.is_finite()) {
                return Err(bad("screen_size", p, "give a size in pixels, at least 1"));
            }
        }
        if let Some(db) = self.budget_db {
            if !(db > 0.0 && db.is_finite()) {
                return Err(bad("budget_db", db, "give a positive number of dB"));
            }
        }
        if let Some(db) = self.max_loss_db {
            if !(db > 0.0 && db.is_finite()) {
                return Err(bad("max_loss_db", db, "give a positive number of dB"));
            }
            if self.compress != crate::formats::gltf::Compression::None || self.sh_degree != ShPolicy::Auto || self.budget_db.is_some() {
                return Err(bad(
                    "max_loss_db",
                    db,
                    "it chooses the SH degree and the compression: give neither sh_degree, compress nor budget_db with it",
                ));
            }
        }
        if let Some(db) = self.budget_db {
            if self.compress != crate::formats::gltf::Compression::None {
                return Err(bad(
                    "budget_db",
                    db,
                    "the budget is measured on float renders: give it without compress (max_loss_db measures compression)",
                ));
            }
        }
        if self.budget_size < 16 {
            return Err(bad("budget_size", self.budget_size, "give at least 16 pixels"));
        }
        let chosen: Vec<&str> = [
            ("lod", self.lod.is_some()),
            ("max_gaussians", self.max_gaussians.is_some()),
            ("screen_size", self.screen_size.is_some()),
            ("budget_db", self.budget_db.is_some()),
        ]
        .iter()
        .filter(|c| c.1)
        .map(|c| c.0)
        .collect();
        if chosen.len() > 1 {
            return Err(Error::Usage(format!("{} each choose the level of detail: give one", chosen.join(" and "))));
        }
        Ok(())
    }

    /// The light spec with its files taken relative to `dir` (absolute paths kept).
    pub fn resolve_light(&self, dir: &Path) -> Result<Option<LightSpec>> {
        let Some(text) = &self.light else { return Ok(None) };
        let spec: LightSpec = text.parse().map_err(|e: crate::error::LightError| Error::Usage(format!("light: {e}")))?;
        let terms = spec
            .0
            .into_iter()
            .map(|t| match t {
                LightTerm::ShFile(p) => LightTerm::ShFile(dir.join(p)),
                LightTerm::Env(p) => LightTerm::Env(dir.join(p)),
                LightTerm::World { path, strength } => LightTerm::World { path: dir.join(path), strength },
                t => t,
            })
            .collect();
        Ok(Some(LightSpec(terms)))
    }

    /// The files the light spec reads, relative to `dir` (for a content hash of the inputs).
    pub fn light_files(&self, dir: &Path) -> Result<Vec<PathBuf>> {
        Ok(self
            .resolve_light(dir)?
            .map(|s| {
                s.0.into_iter()
                    .filter_map(|t| match t {
                        LightTerm::ShFile(p) | LightTerm::Env(p) | LightTerm::World { path: p, .. } => Some(p),
                        _ => None,
                    })
                    .collect()
            })
            .unwrap_or_default())
    }

    /// The UV options of this request.
    pub fn uv_options(&self) -> UvOptions {
        UvOptions { mode: self.uv, pack_attempts: self.pack_attempts, chart_triangles: self.chart_triangles }
    }

    fn lod_target(&self) -> Option<LodTarget> {
        match (self.lod, self.max_gaussians, self.screen_size) {
            (Some(k), _, _) => Some(LodTarget::Level(k)),
            (_, Some(n), _) => Some(LodTarget::MaxGaussians(n)),
            (_, _, Some(p)) => Some(LodTarget::ScreenSize(p)),
            _ => None,
        }
    }
}

/// A texture, a mesh with its UVs and the bake options resolved from a request: what
/// [`PreparedBake::bake`] (and the CLI's `--estimate` and `--seams`) work from.
pub struct PreparedBake {
    pub texture: GaussianTexture,
    pub mesh: Mesh,
    pub clean: crate::core::mesh::CleanReport,
    /// What unwrapping did (`None`: the mesh's own UVs).
    pub unwrap: Option<unwrap::UnwrapReport>,
    /// The options, the light read and the level of detail chosen.
    pub options: BakeOptions,
    pub budget_db: Option<f64>,
    pub budget_size: u32,
    /// The SH degree policy the output is written with (a budget's choice overrides it).
    pub sh_degree: ShPolicy,
    pub bind: bool,
    pub compress: crate::formats::gltf::Compression,
    pub spz_sh_bits: crate::formats::spz::ShBits,
    pub max_loss_db: Option<f64>,
    pub viewer_safe: bool,
}

/// `mesh::prepare_uvs` with errors naming the mesh (for `keep`, with the way out).
pub fn prepare_uvs(m: &mut Mesh, opt: &UvOptions, path: &Path) -> Result<Option<unwrap::UnwrapReport>> {
    crate::mesh::prepare_uvs(m, opt).map_err(|e| match (opt.mode, e) {
        (UvMode::Keep, e) => Error::invalid(path, format!("{e}; use the xatlas UV mode")),
        (_, e) => Error::mesh(path, e),
    })
}

/// Refuses an output that cannot hold what the request makes (a binding in SPZ).
pub fn check_output(output: &Path, req: &BakeRequest) -> Result<()> {
    check_bind_output(output, req.bind)?;
    check_compress_output(output, req.compress)?;
    check_loss_output(output, req.max_loss_db)
}

/// `max_loss_db` measures glTF encodings, so it applies to glTF outputs only.
fn check_loss_output(output: &Path, max_loss_db: Option<f64>) -> Result<()> {
    if let Some(db) = max_loss_db {
        if !matches!(formats::SplatOutput::from_path(output)?, formats::SplatOutput::Glb | formats::SplatOutput::Gltf) {
            return Err(bad("max_loss_db", db, &format!("it chooses among glTF encodings (.glb, .gltf); {} is not", output.display())));
        }
    }
    Ok(())
}

fn check_compress_output(output: &Path, compress: crate::formats::gltf::Compression) -> Result<()> {
    let kind = formats::SplatOutput::from_path(output)?;
    if compress != crate::formats::gltf::Compression::None && !matches!(kind, formats::SplatOutput::Glb | formats::SplatOutput::Gltf) {
        return Err(bad("compress", compress, &format!("SPZ compression goes inside glTF (.glb, .gltf); {} is not", output.display())));
    }
    Ok(())
}

fn check_bind_output(output: &Path, bind: bool) -> Result<()> {
    if bind && formats::SplatOutput::from_path(output)? == formats::SplatOutput::Spz {
        return Err(bad("bind", output.display(), "a binding's columns go to PLY or glTF (GTEX_gaussian_texture), not SPZ"));
    }
    Ok(())
}

/// Reads the texture (a capture is texturized with the defaults) and the mesh, checks the
/// request against them, unwraps and resolves the light (its files relative to `light_dir`) and
/// the level of detail. `stage(fraction, name)` is told as each step starts (the
/// `--progress-lines` stages). `max_bytes` is the memory budget a bake is refused beyond.
pub fn prepare_bake(
    texture: &Path,
    mesh_path: &Path,
    output: &Path,
    req: &BakeRequest,
    light_dir: &Path,
    max_bytes: u64,
    stage: &dyn Fn(f64, &str),
) -> Result<PreparedBake> {
    req.check()?;
    check_output(output, req)?;
    // The light's files are read before the long steps, so a bad one fails fast.
    let spec = req.resolve_light(light_dir)?.map(|s| formats::light::resolve(&s)).transpose()?;
    stage(0.0, "reading texture");
    let tex = match formats::read(texture)? {
        formats::Asset::Texture(t) => t,
        formats::Asset::Splats(s, _) => {
            stage(0.05, "texturizing");
            super::texturize_capture(&s, texture, &Default::default())?
        }
    };
    check_light(&tex, texture, spec.is_some())?;
    stage(0.2, "loading mesh");
    let (m, clean) = crate::mesh::load(mesh_path)?;
    stage(0.25, "unwrapping");
    PreparedBake::new(tex, m, clean, mesh_path, req, spec, max_bytes)
}

fn check_light(tex: &GaussianTexture, texture: &Path, lit: bool) -> Result<()> {
    if lit && !matches!(tex.appearance, Appearance::Material(_)) {
        return Err(Error::unsupported(
            texture,
            "a light relights materials, and this texture has SH appearance (texturizing with the phong appearance makes a relightable one)",
        ));
    }
    Ok(())
}

impl PreparedBake {
    /// A texture and a loaded mesh (errors blame `mesh_path`), prepared as `req` asks: UVs
    /// unwrapped by `req.uv`, the light given (already read) and the level of detail chosen.
    pub fn from_loaded(
        tex: GaussianTexture,
        texture_path: &Path,
        mesh: Mesh,
        mesh_path: &Path,
        req: &BakeRequest,
        light_dir: &Path,
        max_bytes: u64,
    ) -> Result<PreparedBake> {
        req.check()?;
        let light = req.resolve_light(light_dir)?.map(|s| formats::light::resolve(&s)).transpose()?;
        check_light(&tex, texture_path, light.is_some())?;
        let clean = crate::core::mesh::CleanReport::default();
        PreparedBake::new(tex, mesh, clean, mesh_path, req, light, max_bytes)
    }

    fn new(
        tex: GaussianTexture,
        mut m: Mesh,
        clean: crate::core::mesh::CleanReport,
        mesh_path: &Path,
        req: &BakeRequest,
        light: Option<crate::core::splats::Sh>,
        max_bytes: u64,
    ) -> Result<PreparedBake> {
        let unwrap = prepare_uvs(&mut m, &req.uv_options(), mesh_path)?;
        let mut opt = BakeOptions {
            texel_size: req.texel_size,
            synth: SynthParams { method: req.method, seed: req.seed, ..Default::default() },
            min_opacity: req.min_opacity,
            max_bytes,
            align_charts: req.charts == Charts::Align,
            bind: req.bind,
            lod: 0,
            light,
        };
        if let Some(t) = req.lod_target() {
            opt.lod = crate::bake::choose_lod(&m, &tex, &opt, t).map_err(|e| Error::bake(mesh_path, e))?;
        }
        Ok(PreparedBake {
            texture: tex,
            mesh: m,
            clean,
            unwrap,
            options: opt,
            budget_db: req.budget_db,
            budget_size: req.budget_size,
            sh_degree: req.sh_degree,
            bind: req.bind,
            compress: req.compress,
            spz_sh_bits: req.spz_sh_bits,
            max_loss_db: req.max_loss_db,
            viewer_safe: req.viewer_safe,
        })
    }

    /// Bakes (through [`bake_to_budget`] when the request has a `budget_db`; `progress(done,
    /// total)` counts its settings).
    pub fn bake(&self, mesh_path: &Path, progress: &dyn Fn(u64, u64)) -> Result<(BakeOutput<'_>, Option<BudgetChoice>)> {
        let (mut out, choice) = match self.budget_db {
            Some(db) => {
                let (out, choice) =
                    bake_to_budget(&self.mesh, mesh_path, &self.texture, &self.options, db, self.budget_size, glam::Vec3::Y, progress)?;
                (out, Some(choice))
            }
            None => (bake(&self.mesh, mesh_path, &self.texture, &self.options)?, None),
        };
        if self.viewer_safe {
            let (safe, rep) = super::viewer_safe::viewer_safe(&out.splats, super::viewer_safe::MEASURE_SIZE);
            out.splats = safe;
            out.viewer_safe = Some(rep);
        }
        Ok((out, choice))
    }
}

/// Writes a bake encoded as prepared ([`PreparedBake::encoding`]); returns the encoding choice
/// when the request asked for one.
pub fn write_requested(
    output: &Path,
    out: &BakeOutput,
    budget: Option<&BudgetChoice>,
    prep: &PreparedBake,
) -> Result<(formats::WriteReport, Option<super::encoding::EncodingChoice>)> {
    let (enc, choice) = prep.encoding(&out.splats, budget)?;
    Ok((write_bake(output, out, &enc)?, choice))
}

impl PreparedBake {
    /// How the bake's splats are written: a budget's SH degree as chosen; with `max_loss_db`,
    /// the most compact encoding within it ([`super::encoding::choose_encoding`], measured on
    /// `splats`); else the request's SH degree policy and compression.
    pub fn encoding(
        &self,
        splats: &crate::core::splats::Splats,
        budget: Option<&BudgetChoice>,
    ) -> Result<(super::Encoding, Option<super::encoding::EncodingChoice>)> {
        if budget.is_some() {
            return Ok((
                super::Encoding { sh: ShPolicy::Keep, compress: self.compress, quantize: false, spz_sh_bits: self.spz_sh_bits },
                None,
            ));
        }
        match self.max_loss_db {
            Some(db) => {
                let c = super::encoding::choose_encoding(splats, db, 256)?;
                Ok((c.options(), Some(c)))
            }
            None => {
                Ok((super::Encoding { sh: self.sh_degree, compress: self.compress, quantize: false, spz_sh_bits: self.spz_sh_bits }, None))
            }
        }
    }
}

/// A finished bake that owns its inputs (what [`PreparedBake::bake_owned`] returns, and what the
/// Python package keeps): [`Baked::write`] writes it as [`write_bake`] writes a [`BakeOutput`].
pub struct Baked {
    pub prepared: PreparedBake,
    pub splats: crate::core::splats::Splats,
    pub report: crate::bake::BakeReport,
    pub synthesis_uvs: Option<Vec<glam::DVec2>>,
    pub light: Option<crate::core::splats::Sh>,
    pub budget: Option<BudgetChoice>,
    pub viewer_safe: Option<super::viewer_safe::ViewerSafeReport>,
    resolution: usize,
    texel_size: f64,
    min_opacity: f32,
}

impl PreparedBake {
    /// [`PreparedBake::bake`], keeping the inputs with the result.
    pub fn bake_owned(self, mesh_path: &Path, progress: &dyn Fn(u64, u64)) -> Result<Baked> {
        let (splats, report, synthesis_uvs, light, budget, viewer_safe, resolution, texel_size, min_opacity) = {
            let (o, budget) = self.bake(mesh_path, progress)?;
            let (res, texel, cut) = (o.extension.resolution, o.extension.texel_size, o.extension.min_opacity);
            (o.splats, o.report, o.synthesis_uvs, o.light, budget, o.viewer_safe, res, texel, cut)
        };
        Ok(Baked { prepared: self, splats, report, synthesis_uvs, light, budget, viewer_safe, resolution, texel_size, min_opacity })
    }
}

impl Baked {
    /// The `GTEX_gaussian_texture` data and the base mesh, borrowed.
    fn parts(&self) -> (super::gltf::TextureExtension<'_>, &Mesh) {
        let ext = super::gltf::TextureExtension {
            texture: &self.prepared.texture,
            synthesis: self.prepared.options.synth.clone(),
            resolution: self.resolution,
            texel_size: self.texel_size,
            min_opacity: self.min_opacity,
            synthesis_uvs: None,
            binding: None,
            materials: None,
        };
        (ext, &self.prepared.mesh)
    }

    /// Writes the bake (`.glb` with its base mesh and `GTEX_gaussian_texture`, or any splat
    /// format), encoded as prepared ([`PreparedBake::encoding`]); returns the encoding choice
    /// when the request asked for one (`max_loss_db`).
    pub fn write(&self, output: &Path) -> Result<(formats::WriteReport, Option<super::encoding::EncodingChoice>)> {
        check_bind_output(output, self.prepared.bind)?;
        check_compress_output(output, self.prepared.compress)?;
        check_loss_output(output, self.prepared.max_loss_db)?;
        let (enc, choice) = self.prepared.encoding(&self.splats, self.budget.as_ref())?;
        let (extension, mesh) = self.parts();
        let r = super::write_bake_parts(output, &self.splats, mesh, &extension, self.synthesis_uvs.as_deref(), self.light.as_ref(), &enc)?;
        Ok((r, choice))
    }
}

/// What [`bake_file`] made.
#[derive(Clone, Debug, Serialize)]
pub struct BakedFile {
    pub output: PathBuf,
    pub gaussians: usize,
    pub triangles: usize,
    pub sh_degree: u8,
    pub bytes: u64,
    /// Bake time (the stage's own, without reading and writing).
    pub bake_seconds: f64,
    /// The lowest render PSNR of a budget's choice against the full bake (`budget_db` only).
    pub psnr: Option<f64>,
    pub report: crate::bake::BakeReport,
    pub budget: Option<BudgetChoice>,
    /// The encoding a `max_loss_db` request chose.
    pub encoding: Option<super::encoding::EncodingChoice>,
    /// What `viewer_safe` changed and measured.
    pub viewer_safe: Option<super::viewer_safe::ViewerSafeReport>,
}

/// Bakes the texture file on the mesh file as `req` asks and writes `output` (atomically): what
/// `gtex bake` does without its printing, one job of a batch, and the Python package's
/// `bake_file`.
pub fn bake_file(
    texture: &Path,
    mesh_path: &Path,
    output: &Path,
    req: &BakeRequest,
    light_dir: &Path,
    max_bytes: u64,
    stage: &dyn Fn(f64, &str),
) -> Result<BakedFile> {
    let prep = prepare_bake(texture, mesh_path, output, req, light_dir, max_bytes, stage)?;
    stage(0.35, "baking");
    let baked = prep.bake_owned(mesh_path, &|_, _| {})?;
    stage(0.9, "writing");
    let (written, encoding) = baked.write(output)?;
    let bytes = std::fs::metadata(output).map_err(|e| Error::io(output, e))?.len();
    Ok(BakedFile {
        output: output.to_path_buf(),
        gaussians: baked.report.gaussians,
        triangles: baked.report.triangles,
        sh_degree: written.sh_degree,
        bytes,
        bake_seconds: baked.report.seconds,
        psnr: baked.budget.as_ref().map(|b| b.psnr.iter().copied().fold(f64::INFINITY, f64::min)),
        report: baked.report.clone(),
        budget: baked.budget.clone(),
        encoding,
        viewer_safe: baked.viewer_safe.clone(),
    })
}
