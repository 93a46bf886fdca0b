//! `gtex synth`, `gtex metrics`, `gtex ablation`.

use super::{print_json, Ctx};
use gtex::formats::image as img;
use gtex::render;
use gtex::synth::{Method, SynthParams, Synthesizer};
use gtex::texturize::{Size, TexturizeOptions};
use gtex::{formats, Error};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

fn parse_size(s: &str) -> Result<usize, String> {
    let parts: Vec<&str> = s.split('x').collect();
    let nums: Vec<usize> = parts
        .iter()
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("'{s}' is not a size (e.g. 1024 or 1024x1024)"))?;
    if nums.contains(&0) {
        return Err(format!("'{s}': a texture needs at least 1 texel a side"));
    }
    match nums.as_slice() {
        [n] | [n, _] if nums.iter().all(|v| v == n) => Ok(*n),
        [_, _] => Err(format!("'{s}': synthesis makes square textures (square texels, square exemplar), e.g. 1024x1024")),
        _ => Err(format!("'{s}' is not a size (e.g. 1024 or 1024x1024)")),
    }
}

/// A synthesis error blames the exemplar file only when the exemplar caused it.
fn synth_error(exemplar: &Path, e: gtex::error::SynthError) -> Error {
    match e {
        gtex::error::SynthError::NotSquare { .. } => Error::synth(exemplar, e),
        e => Error::from(e),
    }
}

#[derive(clap::Args, Clone)]
pub struct Knobs {
    /// Synthesis method: repeat, random, variance, autocov or full (the paper's).
    #[arg(long, default_value_t = Method::Full)]
    method: Method,
    #[arg(long, default_value_t = 1)]
    seed: u32,
    /// Triangle edge of the blending grid, in texels (0 = a third of the exemplar).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    patch_size: f32,
    /// Weight sharpening exponent.
    #[arg(long, default_value_t = 4.0, allow_negative_numbers = true)]
    sharpness: f32,
    /// Share of grid vertices that draw a uniform offset instead of an autocovariance lag.
    #[arg(long, default_value_t = 0.2, allow_negative_numbers = true)]
    randomness: f32,
    /// o_m of the paper's opacity-aware weights (eq. 1); negative disables them.
    #[arg(long, default_value_t = 0.1, allow_negative_numbers = true)]
    opacity_threshold: f32,
}

impl Knobs {
    fn params(&self) -> SynthParams {
        SynthParams {
            method: self.method,
            seed: self.seed,
            patch_size: self.patch_size,
            sharpness: self.sharpness,
            randomness: self.randomness,
            opacity_threshold: self.opacity_threshold,
        }
    }
}

#[derive(clap::Args)]
pub struct SynthArgs {
    /// Exemplar texture (.gtex.exr).
    texture: PathBuf,
    #[arg(short, long)]
    output: PathBuf,
    /// Output size in texels: N or NxN.
    #[arg(long, value_parser = parse_size)]
    size: usize,
    #[command(flatten)]
    knobs: Knobs,
    /// Also print the metrics against the exemplar (measured from the file, one layer at a time).
    #[arg(long)]
    metrics: bool,
    /// Texels whose opacity is below this are left empty (not stored): the same cut a bake
    /// makes by default.
    #[arg(long, default_value_t = 1.0 / 255.0)]
    min_opacity: f32,
    /// Sample precision on disk: f24 (f32 samples truncated to 24 bits, relative error below
    /// 3.1e-5, about 2/3 of f32's bytes on synthesized textures), f32 (lossless) or f16.
    #[arg(long, default_value = "f24", conflicts_with = "half")]
    precision: gtex::formats::gtex_exr::Precision,
    /// Same as --precision f16 (half the size of f24 again, ~1e-3 relative error).
    #[arg(long)]
    half: bool,
    #[arg(long)]
    json: bool,
}

pub fn synth(ctx: &Ctx, a: SynthArgs) -> gtex::Result<()> {
    let ex = formats::read_texture(&a.texture)?;
    let syn = Synthesizer::new(&ex, a.knobs.params(), a.size).map_err(|e| synth_error(&a.texture, e))?;
    ctx.budget.check(&format!("a {}×{}×{} synthesis", ex.layers, a.size, a.size), gtex::pipeline::synthesis_memory(&syn))?;
    let precision = if a.half { gtex::formats::gtex_exr::Precision::F16 } else { a.precision };
    let t0 = Instant::now();
    let r = {
        let bar = ctx.counter("rows");
        gtex::pipeline::synthesize_to_file(&a.output, &syn, a.min_opacity, precision, &|label, done, total| bar.update(label, done, total))?
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let m = if a.metrics {
        let _p = ctx.progress("measuring");
        Some(gtex::pipeline::measure_file(&ex, &a.output)?)
    } else {
        None
    };
    let texel_layers = (a.size as f64).powi(2) * ex.layers as f64;
    let stored: usize = r.stored.iter().sum();
    let report = json!({
        "output": a.output.display().to_string(), "size": a.size, "layers": ex.layers, "method": a.knobs.method,
        "seed": a.knobs.seed, "patch_size": syn.patch_size(), "ms": ms,
        "texel_layers_per_s": texel_layers / (ms / 1e3), "violations": r.violations, "metrics": m,
        "stored": stored, "bytes": r.bytes, "count_ms": r.count_s * 1e3, "write_ms": r.write_s * 1e3,
        "min_opacity": a.min_opacity, "precision": precision.name(),
    });
    if a.json {
        print_json(&report);
    } else if !ctx.quiet {
        eprintln!(
            "wrote {} ({}×{}×{} texels, {stored} stored, {:.1} MB, {:?}, {ms:.0} ms)",
            a.output.display(),
            ex.layers,
            a.size,
            a.size,
            r.bytes as f64 / 1e6,
            a.knobs.method
        );
        if let Some(m) = m {
            eprintln!(
                "autocov_distance {:.4}  wasserstein {:.4}  repetition {:.4}  structure {}",
                m.autocov_distance,
                m.wasserstein,
                m.repetition,
                structure_text(m.structure)
            );
        }
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct MetricsArgs {
    /// The exemplar (.gtex.exr).
    exemplar: PathBuf,
    /// The synthesized texture (.gtex.exr), same layer count.
    synth: PathBuf,
    /// Size of the top-view renders compared with FLIP/SSIM when the textures are aligned.
    #[arg(long, default_value_t = 256)]
    render_size: u32,
    #[arg(long)]
    json: bool,
}

pub fn metrics_cmd(_ctx: &Ctx, a: MetricsArgs) -> gtex::Result<()> {
    let ex = formats::read_texture(&a.exemplar)?;
    let m = gtex::pipeline::measure_file(&ex, &a.synth)?;
    // Image scores only make sense where the two textures are aligned texel for texel (then the
    // output is the exemplar's size, and small enough to read whole).
    let (head, _) = gtex::pipeline::read_texture_head(&a.synth)?;
    let images = if (ex.width, ex.height, ex.layers) == (head.grid.width, head.grid.height, head.grid.layers) {
        let out = formats::read_texture(&a.synth)?;
        let (x, y) = (gtex::pipeline::top_view(&ex, a.render_size), gtex::pipeline::top_view(&out, a.render_size));
        let to = |f: &render::Frame| gtex::core::image::RgbImage { width: f.width, height: f.height, data: f.rgb.clone() };
        Some(render::compare::compare(&to(&x), &to(&y))?.0)
    } else {
        None
    };
    if a.json {
        print_json(&json!({
            "autocov_distance": m.autocov_distance, "wasserstein": m.wasserstein, "repetition": m.repetition,
            "structure": m.structure,
            "flip": images.map(|s| s.flip), "ssim": images.map(|s| s.ssim), "psnr": images.map(|s| s.psnr),
        }));
    } else {
        outln!(
            "autocov_distance {:.4}  wasserstein {:.4}  repetition {:.4}  structure {}",
            m.autocov_distance,
            m.wasserstein,
            m.repetition,
            structure_text(m.structure)
        );
        match images {
            Some(s) => outln!("top views: FLIP {:.4}  SSIM {:.4}  PSNR {:.2} dB", s.flip, s.ssim, s.psnr),
            None => outln!("top views: not compared (the textures are not aligned: different sizes)"),
        }
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct AblationArgs {
    /// An exemplar texture (.gtex.exr) or a capture to texturize with the defaults.
    input: PathBuf,
    /// Output folder: contact sheet, Markdown table, JSON, textures.
    #[arg(short, long)]
    output: PathBuf,
    /// The capture, for the single- vs multi-layer comparison when INPUT is a texture.
    #[arg(long)]
    capture: Option<PathBuf>,
    /// Output size (default: 3 × the exemplar, within 64..=384).
    #[arg(long)]
    size: Option<usize>,
    /// Size of the top-view renders.
    #[arg(long, default_value_t = 256)]
    render_size: u32,
    /// Average the metrics over this many seeds (from --seed on).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    seeds: u32,
    #[command(flatten)]
    knobs: Knobs,
}

pub fn ablation(ctx: &Ctx, a: AblationArgs) -> gtex::Result<()> {
    std::fs::create_dir_all(&a.output).map_err(|e| Error::io(&a.output, e))?;
    let (multi, capture) = match formats::read(&a.input)? {
        formats::Asset::Texture(t) => (
            t,
            match &a.capture {
                Some(c) => Some(formats::read_splats(c)?.0),
                None => None,
            },
        ),
        formats::Asset::Splats(s, _) => (gtex::pipeline::texturize_capture(&s, &a.input, &TexturizeOptions::default())?, Some(s)),
    };
    let single = match &capture {
        Some(s) => {
            let opt = TexturizeOptions { res: Size::Fixed(multi.width), layers: Size::Fixed(1), ..Default::default() };
            Some(gtex::pipeline::texturize_capture(s, &a.input, &opt)?)
        }
        None => None,
    };
    let size = a.size.unwrap_or((3 * multi.width).clamp(64, 384));
    let base = a.knobs.params();
    let (exemplar_top, study) = {
        let _pr = ctx.progress("ablation");
        gtex::pipeline::ablation(&multi, single.as_ref(), size, &base, a.render_size, a.seeds).map_err(|e| match e {
            Error::Synth { path: None, source: e @ gtex::error::SynthError::NotSquare { .. } } => Error::synth(&a.input, e),
            e => e,
        })?
    };
    let mut tiles = vec![Some(exemplar_top)];
    let mut table =
        String::from("| run | exemplar | structure | autocov_distance | wasserstein | repetition | ms |\n|---|---|---|---|---|---|---|\n");
    let mut rows = Vec::new();
    for r in study {
        let (name, exdesc, m, ms) = (&r.name, &r.exemplar, &r.metrics, r.ms);
        let st = m.structure.map_or("–".to_string(), |v| format!("{v:.3}"));
        table +=
            &format!("| {name} | {exdesc} | {st} | {:.4} | {:.4} | {:.4} | {ms:.0} |\n", m.autocov_distance, m.wasserstein, m.repetition);
        rows.push(json!({"run": name, "exemplar": exdesc, "structure": m.structure, "autocov_distance": m.autocov_distance,
            "wasserstein": m.wasserstein, "repetition": m.repetition, "ms": ms}));
        let file = a.output.join(format!("{}.gtex.exr", name.replace([',', ' '], "_").replace("__", "_")));
        formats::write_texture(&file, &r.texture, Default::default())?;
        tiles.push(Some(r.top));
    }
    let sheet = gtex::core::image::contact_sheet(&tiles, tiles.len(), a.render_size as usize);
    img::save(&sheet, &a.output.join("ablation.png"), img::BitDepth::Eight, Default::default())?;
    let names: Vec<String> =
        std::iter::once("exemplar".to_string()).chain(rows.iter().filter_map(|r| r["run"].as_str().map(String::from))).collect();
    let md = format!(
        "# Synthesis ablation: {}\n\nExemplar {}×{}×{}, output {size}², {}, patch size {} texels.\n\n{table}\n\
Contact sheet `ablation.png`, top views left to right: {}.\n",
        a.input.display(),
        multi.layers,
        multi.height,
        multi.width,
        if a.seeds > 1 {
            format!("metrics the mean of seeds {}–{}", base.seed, base.seed + a.seeds - 1)
        } else {
            format!("seed {}", base.seed)
        },
        if base.patch_size > 0.0 { base.patch_size } else { (multi.width as f32 / 3.0).max(2.0) },
        names.join(", ")
    );
    write_text(&a.output.join("ablation.md"), &md)?;
    write_text(
        &a.output.join("ablation.json"),
        &serde_json::to_string_pretty(&json!({"size": size, "seeds": a.seeds, "rows": rows})).unwrap_or_default(),
    )?;
    if !ctx.quiet {
        outln!("{md}");
    }
    Ok(())
}

/// `structure` for people: the value, or why there is none.
fn structure_text(s: Option<f64>) -> String {
    s.map_or("- (the exemplar has no periodic structure)".into(), |v| format!("{v:.4}"))
}

fn write_text(path: &Path, text: &str) -> gtex::Result<()> {
    formats::write_atomic(path, |f| std::io::Write::write_all(f, text.as_bytes()).map_err(|e| Error::io(path, e)))
}
