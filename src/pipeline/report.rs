//! `gtex bench report`: speed against error for the whole pipeline, measured in one run on real
//! captures and a mesh, for `docs/report/`.
//!
//! Every lossy step is measured against what it approximates, on the same fixed views each time:
//! - **texturize** (res × layers, per capture): the texture's renders against the capture's
//!   ([`texturize::evaluate`], top and three obliques); bytes are the `.gtex.exr` file.
//! - **synthesis** (every method, one output size): synthesis has no pixel reference, so its error
//!   is the weight-free measures of [`crate::synth::metrics`] (autocovariance distance,
//!   Wasserstein, repetition) against the exemplar; bytes are the output file.
//! - **bake** (texel sizes as multiples of the default, and levels of detail at the default):
//!   a level's renders from [`super::BUDGET_VIEWS`] against level 0's (another texel size is
//!   another scale of the texture on the surface, with no reference to measure against: those
//!   rows give the cost); bytes are the float GLB (base mesh and `GTEX_gaussian_texture`
//!   included), time the bake itself.
//! - **export** (float, quantized, SPZ and SPZ with all SH bits, at every SH degree; of the first
//!   capture and of the default bake): [`super::encoding::measure_encodings`], renders against the
//!   float export; time to encode, and to read back.
//!
//! Times are wall seconds of this process (so they depend on the machine and its threads, which the
//! report states); everything else is deterministic.

use super::encoding::EncodingTrial;
use crate::core::image::Frame;
use crate::core::plot::{self, Axis, Series};
use crate::core::texture::GaussianTexture;
use crate::error::{Error, Result};
use crate::formats;
use crate::synth::metrics::Metrics;
use crate::synth::{Method, SynthParams, Synthesizer};
use crate::texturize::{self, Size, TexturizeOptions};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the report runs.
#[derive(Clone, Debug)]
pub struct ReportOptions {
    /// Captures texturized; the first is also synthesized, baked and exported.
    pub captures: Vec<PathBuf>,
    /// The mesh baked onto (its UVs are unwrapped if it has none).
    pub mesh: PathBuf,
    /// Texturize resolutions and layer counts (every pair is run).
    pub res: Vec<Size>,
    pub layers: Vec<Size>,
    pub methods: Vec<Method>,
    /// Side of the synthesized textures, in texels.
    pub synth_size: usize,
    /// Bake texel sizes as multiples of the default (√area / 256; 1 is always baked).
    pub texel_factors: Vec<f64>,
    /// Levels of detail baked at the default texel size (level 0 is the texel-size row).
    pub lods: Vec<u32>,
    /// Side of the evaluation renders, in pixels.
    pub eval_size: u32,
    /// The memory budget a bake is refused beyond (bytes).
    pub max_bytes: u64,
}

impl ReportOptions {
    /// The report `docs/report/` holds: the lawn and a sunflower tile, spot.
    pub fn full(data: &Path, max_bytes: u64) -> ReportOptions {
        let s = data.join("splats");
        ReportOptions {
            captures: vec![s.join("lawn_patch_A_15cm.ply"), s.join("lod4_tile_0.ply")],
            mesh: data.join("meshes").join("spot.obj"),
            res: vec![Size::Fixed(32), Size::Fixed(64), Size::Fixed(128), Size::Auto],
            layers: vec![Size::Fixed(2), Size::Fixed(4), Size::Fixed(8), Size::Auto],
            methods: Method::all().to_vec(),
            synth_size: 512,
            texel_factors: vec![2.0, 1.5, 1.0, 0.75, 0.5],
            lods: vec![1, 2, 3],
            eval_size: 128,
            max_bytes,
        }
    }

    /// A small run of every stage (seconds, for tests): the tiny lawn, two settings each.
    pub fn quick(data: &Path, max_bytes: u64) -> ReportOptions {
        let s = data.join("splats");
        ReportOptions {
            captures: vec![s.join("lawn_patch_tiny_5cm.ply")],
            mesh: data.join("meshes").join("bunny_2k.ply"),
            res: vec![Size::Fixed(32), Size::Auto],
            layers: vec![Size::Fixed(2), Size::Auto],
            methods: vec![Method::Repeat, Method::Full],
            synth_size: 128,
            texel_factors: vec![2.0, 1.0],
            lods: vec![1],
            eval_size: 64,
            max_bytes,
        }
    }
}

/// One measured setting.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// "texturize", "synthesis", "bake" or "export".
    pub stage: &'static str,
    /// The capture or mesh (file name).
    pub input: String,
    /// The setting, e.g. "res 64 × layers 4", "full", "texel 0.0042", "lod 2", "spz d2".
    pub setting: String,
    pub seconds: f64,
    /// Export rows: seconds to read the encoding back.
    pub read_seconds: Option<f64>,
    pub bytes: u64,
    pub gaussians: usize,
    /// Worst view's PSNR (dB) against `against` (None for synthesis).
    pub psnr_min: Option<f64>,
    pub against: &'static str,
    /// Synthesis rows: the measures against the exemplar.
    pub metrics: Option<Metrics>,
}

/// Everything measured.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub rows: Vec<Row>,
    pub threads: usize,
    pub eval_size: u32,
    pub seconds: f64,
}

fn file_name(p: &Path) -> String {
    p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| p.display().to_string())
}

fn occupied(t: &GaussianTexture) -> usize {
    t.opacities.iter().filter(|&&o| o > 0.0).count()
}

fn size_name(s: Size, chosen: usize) -> String {
    match s {
        Size::Auto => format!("{chosen} (auto)"),
        Size::Fixed(v) => v.to_string(),
    }
}

fn texture_bytes(t: &GaussianTexture, dir: &Path) -> Result<u64> {
    let path = dir.join("t.gtex.exr");
    formats::write_texture(&path, t, Default::default())?;
    let n = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?.len();
    let _ = std::fs::remove_file(&path);
    Ok(n)
}

/// Runs the report (see the module docs); `progress(step, done, total)` is told as each setting
/// starts (`done` settings finished of `total`).
pub fn run(opt: &ReportOptions, progress: &dyn Fn(&str, u64, u64)) -> Result<Report> {
    let t_all = Instant::now();
    let total =
        (opt.captures.len() * opt.res.len() * opt.layers.len() + opt.methods.len() + texel_factors(opt).len() + opt.lods.len() + 2) as u64;
    let done = std::cell::Cell::new(0u64);
    let progress = &|step: &str| {
        progress(step, done.get(), total);
        done.set((done.get() + 1).min(total));
    };
    let first = opt.captures.first().ok_or_else(|| Error::Usage("a report needs at least one capture".into()))?;
    let tmp = tempfile::tempdir().map_err(|e| Error::io(std::env::temp_dir(), e))?;
    let mut rows = Vec::new();
    let mut exemplar: Option<GaussianTexture> = None;
    let mut first_splats = None;
    for cap in &opt.captures {
        let (s, _) = formats::read_splats(cap)?;
        for &r in &opt.res {
            for &l in &opt.layers {
                let o = TexturizeOptions { res: r, layers: l, ..Default::default() };
                progress(&format!("texturize {} res {r:?} layers {l:?}", file_name(cap)));
                let t0 = Instant::now();
                let t = texturize::texturize(&s, &o).map_err(|m| Error::invalid(cap, m))?;
                let seconds = t0.elapsed().as_secs_f64();
                let ev = texturize::evaluate(&t, opt.eval_size);
                let psnr = ev.iter().map(|e| e.psnr).fold(f64::INFINITY, f64::min);
                rows.push(Row {
                    stage: "texturize",
                    input: file_name(cap),
                    setting: format!("res {} x layers {}", size_name(r, t.report.res), size_name(l, t.report.layers)),
                    seconds,
                    read_seconds: None,
                    bytes: texture_bytes(&t.texture, tmp.path())?,
                    gaussians: occupied(&t.texture),
                    psnr_min: Some(psnr),
                    against: "capture",
                    metrics: None,
                });
                if cap == first && r == Size::Auto && l == Size::Auto {
                    exemplar = Some(t.texture);
                }
            }
        }
        if cap == first {
            first_splats = Some(s);
        }
    }
    let ex = match exemplar {
        Some(t) => t,
        None => {
            progress("texturize the exemplar (defaults)");
            let s = first_splats.as_ref().ok_or_else(|| Error::Usage("no capture read".into()))?;
            texturize::texturize(s, &TexturizeOptions::default()).map_err(|m| Error::invalid(first, m))?.texture
        }
    };
    for &m in &opt.methods {
        progress(&format!("synthesis {m:?} {0}x{0}", opt.synth_size));
        let syn = Synthesizer::new(&ex, SynthParams { method: m, ..Default::default() }, opt.synth_size)?;
        // The best of two runs: the first pays the output's page faults.
        let t0 = Instant::now();
        drop(syn.synthesize());
        let once = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let out = syn.synthesize();
        let seconds = t0.elapsed().as_secs_f64().min(once);
        let metrics = crate::synth::metrics::measure(&ex, &out)?;
        rows.push(Row {
            stage: "synthesis",
            input: file_name(first),
            setting: format!("{m:?}").to_lowercase(),
            seconds,
            read_seconds: None,
            bytes: texture_bytes(&out, tmp.path())?,
            gaussians: occupied(&out),
            psnr_min: None,
            against: "exemplar (metrics)",
            metrics: Some(metrics),
        });
    }
    let default_bake = bake_rows(opt, &ex, first, tmp.path(), &mut rows, progress)?;
    let first_splats = match first_splats {
        Some(s) => s,
        None => formats::read_splats(first)?.0,
    };
    for (name, s) in [(file_name(first), &first_splats), (format!("{} bake", file_name(&opt.mesh)), &default_bake)] {
        progress(&format!("export {name}"));
        let (tried, _) = super::encoding::measure_encodings(s, opt.eval_size)?;
        for t in tried {
            rows.push(export_row(&name, &t, s.len()));
        }
    }
    Ok(Report { rows, threads: rayon::current_num_threads(), eval_size: opt.eval_size, seconds: t_all.elapsed().as_secs_f64() })
}

fn export_row(input: &str, t: &EncodingTrial, n: usize) -> Row {
    Row {
        stage: "export",
        input: input.to_string(),
        setting: format!("{} d{}", t.encoding, t.sh_degree),
        seconds: t.encode_s,
        read_seconds: Some(t.decode_s),
        bytes: t.bytes as u64,
        gaussians: n,
        psnr_min: Some(t.psnr_min),
        against: "float export",
        metrics: None,
    }
}

/// The texel-size factors baked: the options' and 1 (the default), largest first, once each.
fn texel_factors(opt: &ReportOptions) -> Vec<f64> {
    let mut factors = opt.texel_factors.clone();
    factors.push(1.0);
    factors.sort_by(|a, b| b.total_cmp(a));
    factors.dedup();
    factors
}

/// The bake rows; returns the default bake's splats (for the export rows).
fn bake_rows(
    opt: &ReportOptions,
    ex: &GaussianTexture,
    texture_path: &Path,
    tmp: &Path,
    rows: &mut Vec<Row>,
    progress: &dyn Fn(&str),
) -> Result<crate::core::splats::Splats> {
    use crate::render::{self, RenderOptions};
    let (mesh, _) = crate::mesh::load(&opt.mesh)?;
    let mesh_name = file_name(&opt.mesh);
    let bake = |texel: Option<f64>, lod: u32| -> Result<(super::Baked, f64, u64)> {
        // Every SH band kept, so the bytes are those of the splats rendered (the export rows measure
        // the degrees).
        let req =
            super::BakeRequest { texel_size: texel, lod: Some(lod), sh_degree: crate::core::splats::ShPolicy::Keep, ..Default::default() };
        let prep = super::PreparedBake::from_loaded(ex.clone(), texture_path, mesh.clone(), &opt.mesh, &req, Path::new(""), opt.max_bytes)?;
        let t0 = Instant::now();
        let baked = prep.bake_owned(&opt.mesh, &|_, _| {})?;
        let seconds = t0.elapsed().as_secs_f64();
        let path = tmp.join("bake.glb");
        baked.write(&path)?;
        let bytes = std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?.len();
        let _ = std::fs::remove_file(&path);
        Ok((baked, seconds, bytes))
    };
    progress(&format!("bake {mesh_name} at the default texel size"));
    let (default, default_s, default_bytes) = bake(None, 0)?;
    let texel = default.report.texel_size;
    // Levels of detail are prefiltered from the same synthesis, so they are measured against the
    // level-0 bake at the same texel size. Another texel size is another scale of the texture on
    // the surface (other blades, not fewer samples of the same ones): its renders have no
    // reference, and its rows give the cost only.
    let cams = super::view_cameras(&default.splats, crate::frame::Up::Axis(glam::Vec3::Y), opt.eval_size);
    let ro = RenderOptions::default();
    let shots = |s: &crate::core::splats::Splats| -> Vec<render::Frame> { cams.iter().map(|c| render::render(s, c, &ro)).collect() };
    let ref_frames = shots(&default.splats);
    let psnr = |s: &crate::core::splats::Splats| -> f64 {
        shots(s).iter().zip(&ref_frames).map(|(a, b)| render::compare::psnr(&a.rgb, &b.rgb)).fold(f64::INFINITY, f64::min).min(100.0)
    };
    let row = |setting: String, s: &crate::core::splats::Splats, seconds: f64, bytes: u64, measured: bool| Row {
        stage: "bake",
        input: mesh_name.clone(),
        setting,
        seconds,
        read_seconds: None,
        bytes,
        gaussians: s.len(),
        psnr_min: measured.then(|| psnr(s)),
        against: if measured { "level 0 at the same texel size" } else { "" },
        metrics: None,
    };
    for f in texel_factors(opt) {
        let setting = format!("texel {:.4} ({f}x default)", texel * f);
        if f == 1.0 {
            rows.push(row(setting, &default.splats, default_s, default_bytes, false));
        } else {
            progress(&format!("bake {mesh_name} at {f} x the default texel size"));
            let (b, s, bytes) = bake(Some(texel * f), 0)?;
            rows.push(row(setting, &b.splats, s, bytes, false));
        }
    }
    for &lod in opt.lods.iter().filter(|&&l| l > 0) {
        progress(&format!("bake {mesh_name} level {lod}"));
        let (b, s, bytes) = bake(None, lod)?;
        rows.push(row(format!("lod {lod} (texel {texel:.4})"), &b.splats, s, bytes, true));
    }
    Ok(default.splats)
}

const PLOT_CAP_DB: f64 = 80.0;

impl Report {
    /// The rows' series for one plot: one per (stage, input), in order of first appearance.
    fn series(&self, x: impl Fn(&Row) -> f64) -> Vec<Series> {
        let mut out: Vec<Series> = Vec::new();
        for r in self.rows.iter().filter(|r| r.psnr_min.is_some()) {
            let name = format!("{} {}", r.stage, r.input);
            let p = (x(r), r.psnr_min.unwrap_or(0.0).min(PLOT_CAP_DB));
            match out.iter_mut().find(|s| s.name == name) {
                Some(s) => s.points.push(p),
                None => {
                    let colour = plot::PALETTE[out.len() % plot::PALETTE.len()];
                    out.push(Series { name, points: vec![p], colour, line: false });
                }
            }
        }
        for s in &mut out {
            s.points.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        out
    }

    /// The plots: (file name, image) — PSNR against bytes, PSNR against time, and synthesis's
    /// repetition against its autocovariance distance (its two errors; the methods take about the
    /// same time, which the table gives).
    pub fn plots(&self) -> Vec<(&'static str, Frame)> {
        let db = Axis { label: format!("worst-view PSNR, dB (capped at {PLOT_CAP_DB})"), log: false };
        let bytes =
            plot::plot("error against bytes", &Axis { label: "bytes".into(), log: true }, &db, &self.series(|r| r.bytes as f64), 720, 480);
        let time =
            plot::plot("error against time", &Axis { label: "seconds".into(), log: true }, &db, &self.series(|r| r.seconds), 720, 480);
        let synth: Vec<Series> = self
            .rows
            .iter()
            .filter(|r| r.stage == "synthesis")
            .enumerate()
            .map(|(k, r)| Series {
                name: r.setting.clone(),
                points: vec![r.metrics.map_or((f64::NAN, f64::NAN), |m| (m.autocov_distance, m.repetition))],
                colour: plot::PALETTE[k % plot::PALETTE.len()],
                line: false,
            })
            .collect();
        let synth = plot::plot(
            "synthesis: repetition against structure error",
            &Axis { label: "autocovariance distance to the exemplar".into(), log: false },
            &Axis { label: "repetition".into(), log: false },
            &synth,
            720,
            480,
        );
        vec![("psnr_bytes.png", bytes), ("psnr_time.png", time), ("synthesis.png", synth)]
    }

    /// The report as Markdown; `command` is how it was made.
    pub fn markdown(&self, command: &str) -> String {
        let mb = |b: u64| format!("{:.2}", b as f64 / 1e6);
        let db = |p: Option<f64>| p.map_or("—".to_string(), |p| if p >= 100.0 { "≥ 100".into() } else { format!("{p:.1}") });
        let mut md = format!(
            "# Speed against error\n\n`{command}`, {} threads, {:.0} s in all. Times are wall seconds of one run on this machine; \
             every PSNR is the worst of four views (top and three obliques 30° up) at {}² pixels, CPU renderer.\n",
            self.threads, self.seconds, self.eval_size
        );
        let of = |stage: &'static str| self.rows.iter().filter(move |r| r.stage == stage);
        md += "\n## Texturize\n\nRes × layers per capture: texturize time, the `.gtex.exr` file, occupied texel-layers (= Gaussians), \
               PSNR of the texture's renders against the capture's.\n\n\
               | capture | setting | s | MB | Gaussians | PSNR dB |\n|---|---|---|---|---|---|\n";
        for r in of("texturize") {
            md += &format!("| {} | {} | {:.2} | {} | {} | {} |\n", r.input, r.setting, r.seconds, mb(r.bytes), r.gaussians, db(r.psnr_min));
        }
        md += "\n## Synthesis\n\nEach method at the same output size from the first capture's default texture. Synthesis has no \
               pixel reference: its error is the weight-free measures against the exemplar (lower is closer; `repetition` 1 = plain \
               tiling).\n\n| method | s | MB | Gaussians | autocov distance | Wasserstein | repetition |\n|---|---|---|---|---|---|---|\n";
        for r in of("synthesis") {
            let m =
                r.metrics.unwrap_or(Metrics { autocov_distance: f64::NAN, wasserstein: f64::NAN, repetition: f64::NAN, structure: None });
            md += &format!(
                "| {} | {:.2} | {} | {} | {:.4} | {:.4} | {:.3} |\n",
                r.setting,
                r.seconds,
                mb(r.bytes),
                r.gaussians,
                m.autocov_distance,
                m.wasserstein,
                m.repetition
            );
        }
        md += "\n## Bake\n\nThe default texture on the mesh: texel sizes around the default (√area / 256) and levels of detail at it; \
               bake time (synthesis and mapping, not the write), the float GLB (base mesh and `GTEX_gaussian_texture` included). \
               A level of detail is prefiltered from the same synthesis, so its PSNR is against the level-0 bake at that texel size; \
               another texel size is another scale of the texture on the surface (other blades, not fewer samples of the same ones), \
               so those rows give the cost alone.\n\n| mesh | setting | s | GLB MB | Gaussians | PSNR dB |\n|---|---|---|---|---|---|\n";
        for r in of("bake") {
            md += &format!("| {} | {} | {:.2} | {} | {} | {} |\n", r.input, r.setting, r.seconds, mb(r.bytes), r.gaussians, db(r.psnr_min));
        }
        md += "\n## Export\n\nEvery glTF encoding at every SH degree, smallest first, encoded in memory, read back through gtex's reader \
               and rendered against the float export at full degree (the splats only, no base mesh).\n\n\
               | input | encoding | encode s | read s | MB | × smaller than float | PSNR dB |\n|---|---|---|---|---|---|---|\n";
        for r in of("export") {
            let float = of("export").filter(|f| f.input == r.input).map(|f| f.bytes).max().unwrap_or(r.bytes);
            md += &format!(
                "| {} | {} | {:.3} | {:.3} | {} | {:.2} | {} |\n",
                r.input,
                r.setting,
                r.seconds,
                r.read_seconds.unwrap_or(0.0),
                mb(r.bytes),
                float as f64 / r.bytes.max(1) as f64,
                db(r.psnr_min)
            );
        }
        md += &format!(
            "\n## Plots\n\n- `psnr_bytes.png`: worst-view PSNR against bytes (log), one colour per stage and input (legend in the plot); \
             PSNR above {PLOT_CAP_DB} dB (quantized and lossless encodings) drawn at {PLOT_CAP_DB}.\n\
             - `psnr_time.png`: the same against seconds (log): texturize, bake and encode time.\n\
             - `synthesis.png`: synthesis's two errors, repetition against autocovariance distance, one colour per method \
             (plain tiling copies the exemplar's structure but repeats; random offsets stop the repetition and lose the \
             structure; the paper's method should keep both low).\n\n\
             ![error against bytes](psnr_bytes.png)\n![error against time](psnr_time.png)\n![synthesis](synthesis.png)\n"
        );
        md
    }
}
