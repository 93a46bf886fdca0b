//! `gtex bench`: measured speed against error, printed as tables of ratios from one run.

use super::{print_json, Ctx};
use glam::DMat4;
use gtex::formats::image as img;
use gtex::render::{self, Camera, RenderOptions};
use gtex::texturize::{self, Size, TexturizeOptions};
use gtex::{formats, Error};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Subcommand)]
pub enum Bench {
    /// CPU renderer frame time: 1M random splats at 1920×1080 and each real capture.
    #[command(after_help = "Example:\n  gtex bench render --splats 1000000 --captures ../shared/data/splats/*")]
    Render(RenderArgs),
    /// Synthesis speed: `full` against `repeat` on a 2048² × 4 texture, same run.
    #[command(after_help = "Example:\n  gtex bench synth ../shared/data/splats/lawn_patch_A_15cm.ply --size 2048")]
    Synth(SynthArgs),
    /// Unwrap time for UV spheres of 1k–100k triangles, and bake throughput on spot.obj.
    #[command(after_help = "Example:\n  gtex bench unwrap --triangles 1000,10000,100000")]
    Unwrap(UnwrapArgs),
    /// GLB export and import time for random splats (SH degree 3), bytes per splat.
    #[command(after_help = "Example:\n  gtex bench export --splats 1000000")]
    Export(ExportArgs),
    /// Texturize sweep: time, texture bytes and PSNR per --res × --layers, and a contact sheet.
    #[command(after_help = "Example:\n  gtex bench texturize --sheet out/sweep.png\n  \
gtex bench texturize ../shared/data/splats/lawn_patch_A_15cm.ply --res 64,128 --layers 4,16 --json")]
    Texturize(TexturizeArgs),
    /// Cost curve: time and peak memory of `synth` from 256² to 8192² and of `bake` on meshes of
    /// 1k–250k triangles (tori), each run as its own process; a Markdown table, JSON and a plot PNG.
    #[command(after_help = "Example:\n  gtex bench scale --sizes 256,1024,4096 --triangles 1000,16000,250000 --out out/scale")]
    Scale(ScaleArgs),
    /// Bake throughput: Gaussians/s as the bake reports it, and end to end with the PLY write.
    #[command(after_help = "Example:\n  gtex bench bake --texel-size 0.004")]
    Bake(BakeArgs),
    /// The run-time path on the GPU (synthesis + mapping from the unbaked texture) against the
    /// CPU bake, same run: times per stage, Gaussians/s, and the PSNR of their renders.
    #[command(after_help = "Example:\n  gtex bench live --texel-size 0.004 --width 1920 --height 1080")]
    Live(LiveArgs),
    /// The speed-against-error report of the whole pipeline on real captures and a mesh:
    /// texturize (res × layers), synthesis (every method), bake (texel sizes, levels of detail),
    /// export (float, quantized, SPZ; every SH degree). Writes report.md (the tables), report.json
    /// and PNG plots of error against bytes and against time into --out.
    #[command(after_help = "Examples:\n  gtex bench report                                  # regenerates docs/report/\n  \
gtex bench report --quick --out out/report         # every stage on the tiny lawn, in seconds")]
    Report(ReportArgs),
    /// GPU (wgpu) against CPU frame time on random splats, same run, with their PSNR.
    #[command(after_help = "Examples:\n  gtex bench gpu\n  gtex bench gpu --splats 1000000 --width 1920 --height 1080 --no-cpu")]
    Gpu(GpuArgs),
}

/// The bake the bake and live benchmarks time.
#[derive(clap::Args)]
pub struct BakeCase {
    /// The texture baked (a capture is texturized with the defaults).
    #[arg(long, default_value = "../shared/data/splats/lawn_patch_A_15cm.ply")]
    texture: PathBuf,
    #[arg(long, default_value = "../shared/data/meshes/spot.obj")]
    mesh: PathBuf,
    #[arg(long, default_value_t = 0.004)]
    texel_size: f64,
}

#[derive(clap::Args)]
pub struct BakeArgs {
    #[command(flatten)]
    case: BakeCase,
    /// Runs (the best is reported).
    #[arg(long, default_value_t = 3)]
    runs: usize,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct LiveArgs {
    #[command(flatten)]
    case: BakeCase,
    #[arg(long, default_value_t = 1920)]
    width: u32,
    #[arg(long, default_value_t = 1080)]
    height: u32,
    /// Runs per measurement (the best is reported; a first run compiles and allocates).
    #[arg(long, default_value_t = 3)]
    runs: usize,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct GpuArgs {
    /// Random splat counts, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "100000,1000000")]
    splats: Vec<usize>,
    #[arg(long, default_value_t = 1280)]
    width: u32,
    #[arg(long, default_value_t = 720)]
    height: u32,
    /// Frames per measurement (the best is reported; the first GPU frame, which allocates, is
    /// not counted).
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// Skip the CPU renderer (and the PSNR).
    #[arg(long)]
    no_cpu: bool,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// Number of random splats.
    #[arg(long, default_value_t = 1_000_000)]
    splats: usize,
    #[arg(long, default_value_t = 1920)]
    width: u32,
    #[arg(long, default_value_t = 1080)]
    height: u32,
    /// Frames per measurement (the best and the median are reported).
    #[arg(long, default_value_t = 5)]
    frames: usize,
    /// Real captures to time too (top camera at the same size).
    #[arg(long, num_args = 0..)]
    captures: Vec<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct SynthArgs {
    /// A capture (texturized with the default resolution and --layers) or a texture.
    #[arg(default_value = "../shared/data/splats/lawn_patch_A_15cm.ply")]
    input: PathBuf,
    /// Output side in texels.
    #[arg(long, default_value_t = 2048)]
    size: usize,
    /// Layers of the exemplar made from a capture.
    #[arg(long, default_value_t = 4)]
    layers: usize,
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
pub struct ExportArgs {
    #[arg(long, default_value_t = 1_000_000)]
    splats: usize,
    #[arg(long)]
    json: bool,
}

fn export_bench(_ctx: &Ctx, a: ExportArgs) -> gtex::Result<()> {
    let mut s = gtex::samples::random_splats(3, a.splats, 1.0);
    // Degree 3, as real captures have.
    let mut sh = gtex::Sh::zeros(3, s.len());
    for i in 0..s.len() {
        sh.coeffs[i * 16] = s.sh.coeffs[i];
        for k in 1..16 {
            sh.coeffs[i * 16 + k] = [0.01 * k as f32; 3];
        }
    }
    s.sh = sh;
    let mut buf = Vec::new();
    let opt = gtex::formats::gltf::ExportOptions { sh: gtex::ShPolicy::Exactly(3), ..Default::default() };
    let t0 = Instant::now();
    gtex::formats::gltf::write_glb(&s, None, &opt, &mut buf).map_err(|e| Error::io("(memory)", e))?;
    let w = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let back =
        gtex::formats::gltf::splats::read(&gtex::formats::gltf::Document::from_glb(&buf).map_err(|e| Error::format("(memory GLB)", e))?)
            .map_err(|e| Error::format("(memory GLB)", e))?;
    let r = t1.elapsed().as_secs_f64();
    let per = buf.len() as f64 / s.len() as f64;
    let mut qbuf = Vec::new();
    let qopt = gtex::formats::gltf::ExportOptions { quantize: true, ..opt.clone() };
    gtex::formats::gltf::write_glb(&s, None, &qopt, &mut qbuf).map_err(|e| Error::io("(memory)", e))?;
    let qper = qbuf.len() as f64 / s.len() as f64;
    if a.json {
        print_json(
            &json!({"splats": s.len(), "export_s": w, "import_s": r, "bytes": buf.len(), "bytes_per_splat": per, "quantized_bytes_per_splat": qper}),
        );
    } else {
        outln!("--quantize (rotation i16, opacity u16): {qper:.0} bytes/splat");
        outln!(
            "GLB (float, SH degree 3), {} splats: export {:.2} s, import {:.2} s, {:.0} bytes/splat ({} read back)",
            s.len(),
            w,
            r,
            per,
            back.len()
        );
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct UnwrapArgs {
    /// Approximate triangle counts of the spheres to unwrap.
    #[arg(long, default_value = "1000,4000,16000,65000,100000", value_delimiter = ',')]
    triangles: Vec<usize>,
    /// The texture baked for the throughput figure (a capture is texturized with the defaults).
    #[arg(long, default_value = "../shared/data/splats/lawn_patch_A_15cm.ply")]
    texture: PathBuf,
    #[arg(long, default_value = "../shared/data/meshes/spot.obj")]
    mesh: PathBuf,
    #[arg(long)]
    json: bool,
}

fn unwrap_bench(_ctx: &Ctx, a: UnwrapArgs) -> gtex::Result<()> {
    let mut rows = Vec::new();
    for &n in &a.triangles {
        let mut m = gtex::samples::sphere(n);
        let t = m.triangles.len();
        let r = gtex::mesh::unwrap::unwrap(&mut m, Default::default(), Default::default())?;
        rows.push(json!({"triangles": t, "seconds": r.seconds, "charts": r.charts, "area_distortion": r.area_distortion, "phase_seconds": r.phase_seconds}));
    }
    let tex = gtex::pipeline::read_or_texturize(&a.texture, &TexturizeOptions::default())?;
    let (m, _) = gtex::mesh::load(&a.mesh)?;
    let (_, rep) = gtex::bake::bake(&m, &tex, &Default::default())?;
    let rate = rep.gaussians as f64 / rep.seconds;
    if a.json {
        print_json(
            &json!({"unwrap": rows, "bake": {"mesh": a.mesh.display().to_string(), "gaussians": rep.gaussians, "texel_layers": rep.texel_layers, "seconds": rep.seconds, "gaussians_per_s": rate}}),
        );
    } else {
        outln!("xatlas unwrap (UV spheres, 1 chart iteration, 32 pack attempts), {} threads", rayon::current_num_threads());
        for r in &rows {
            outln!(
                "{:>8} triangles {:>8.2} s {:>6} charts  area distortion {:.3}  (charts/parameterize/pack s: {})",
                r["triangles"],
                r["seconds"].as_f64().unwrap_or(0.0),
                r["charts"],
                r["area_distortion"].as_f64().unwrap_or(0.0),
                r["phase_seconds"]
            );
        }
        outln!(
            "bake {}: {} Gaussians ({} texel-layers synthesized) in {:.2} s = {:.2} M Gaussians/s",
            a.mesh.display(),
            rep.gaussians,
            rep.texel_layers,
            rep.seconds,
            rate / 1e6
        );
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct TexturizeArgs {
    /// Captures to sweep (default: the lawn and the sunflower tile in ../shared/data/splats).
    captures: Vec<PathBuf>,
    /// Comma-separated resolutions; `auto` is always added.
    #[arg(long, default_value = "32,64,128,256", value_delimiter = ',')]
    res: Vec<usize>,
    /// Comma-separated layer counts; `auto` is always added.
    #[arg(long, default_value = "1,2,4,8", value_delimiter = ',')]
    layers: Vec<usize>,
    /// Size of the evaluation renders.
    #[arg(long, default_value_t = 128)]
    eval_size: u32,
    /// Contact sheet of the top-view renders (PNG).
    #[arg(long, default_value = "out/texturize_sweep.png")]
    sheet: PathBuf,
    #[arg(long)]
    json: bool,
}

pub fn run(ctx: &Ctx, b: Bench) -> gtex::Result<()> {
    match b {
        Bench::Render(a) => render_bench(ctx, a),
        Bench::Texturize(a) => texturize_bench(ctx, a),
        Bench::Synth(a) => synth_bench(ctx, a),
        Bench::Unwrap(a) => unwrap_bench(ctx, a),
        Bench::Export(a) => export_bench(ctx, a),
        Bench::Gpu(a) => gpu_bench(ctx, a),
        Bench::Bake(a) => bake_bench(ctx, a),
        Bench::Scale(a) => scale_bench(ctx, a),
        Bench::Live(a) => live_bench(ctx, a),
        Bench::Report(a) => report_bench(ctx, a),
    }
}

/// The texture a bake benchmark uses (a capture texturized with the defaults) and the mesh.
fn bench_inputs(c: &BakeCase) -> gtex::Result<(gtex::core::texture::GaussianTexture, gtex::core::mesh::Mesh, gtex::bake::BakeOptions)> {
    let tex = gtex::pipeline::read_or_texturize(&c.texture, &TexturizeOptions::default())?;
    let (mut m, _) = gtex::mesh::load(&c.mesh)?;
    gtex::mesh::prepare_uvs(&mut m, &Default::default()).map_err(|e| Error::mesh(&c.mesh, e))?;
    Ok((tex, m, gtex::bake::BakeOptions { texel_size: Some(c.texel_size), ..Default::default() }))
}

fn bake_bench(_ctx: &Ctx, a: BakeArgs) -> gtex::Result<()> {
    let (tex, m, opt) = bench_inputs(&a.case)?;
    let dir = tempfile::tempdir().map_err(|e| Error::io(Path::new("(temporary folder)"), e))?;
    let out = dir.path().join("bake.ply");
    let (mut best_bake, mut best_total, mut gaussians, mut bytes) = (f64::INFINITY, f64::INFINITY, 0, 0);
    for _ in 0..a.runs.max(1) {
        let t0 = Instant::now();
        let (s, rep) = gtex::bake::bake(&m, &tex, &opt)?;
        formats::write_splats(&out, &s, &Default::default())?;
        best_total = best_total.min(t0.elapsed().as_secs_f64());
        best_bake = best_bake.min(rep.seconds);
        gaussians = rep.gaussians;
        bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
    }
    let (rate, total_rate) = (gaussians as f64 / best_bake, gaussians as f64 / best_total);
    if a.json {
        print_json(&json!({"mesh": a.case.mesh.display().to_string(), "texel_size": a.case.texel_size, "gaussians": gaussians,
            "bake_seconds": best_bake, "gaussians_per_s": rate, "with_ply_write_seconds": best_total,
            "end_to_end_gaussians_per_s": total_rate, "ply_bytes": bytes, "threads": rayon::current_num_threads()}));
        return Ok(());
    }
    outln!(
        "bake {} at texel size {}, {} threads, best of {}",
        a.case.mesh.display(),
        a.case.texel_size,
        rayon::current_num_threads(),
        a.runs.max(1)
    );
    outln!("  bake:          {gaussians} Gaussians in {best_bake:.3} s = {:.2} M Gaussians/s", rate / 1e6);
    outln!("  + PLY write:   {:.3} s ({:.0} MB) = {:.2} M Gaussians/s end to end", best_total, bytes as f64 / 1e6, total_rate / 1e6);
    Ok(())
}

#[cfg(feature = "gpu")]
fn live_bench(_ctx: &Ctx, a: LiveArgs) -> gtex::Result<()> {
    use gtex::render::gpu::Gpu;
    let (tex, m, opt) = bench_inputs(&a.case)?;
    let runs = a.runs.max(1);
    let mut gpu = Gpu::new()?;
    let (mut prepare_ms, mut synth_ms, mut frame_ms) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    let mut last = None;
    for _ in 0..runs {
        let t0 = Instant::now();
        let src = gtex::live::prepare(&mut gpu, &m, &tex, &opt, None)?;
        prepare_ms = prepare_ms.min(t0.elapsed().as_secs_f64() * 1e3);
        let (scene, rep) = src.synthesize(&mut gpu)?;
        synth_ms = synth_ms.min(rep.synth_ms);
        last = Some((scene, rep));
    }
    let Some((scene, rep)) = last else { unreachable!("runs ≥ 1") };
    let (mut cpu_ms, mut cpu) = (f64::INFINITY, None);
    for _ in 0..runs {
        let (s, r) = gtex::bake::bake(&m, &tex, &opt)?;
        cpu_ms = cpu_ms.min(r.seconds * 1e3);
        cpu = Some(s);
    }
    let Some(cpu) = cpu else { unreachable!("runs ≥ 1") };
    let cam = gtex::render::CameraSpec::Orbit { azimuth: 30.0, elevation: 30.0, distance: None }.build(
        &cpu,
        gtex::frame::Up::Auto,
        a.width,
        a.height,
    );
    let ropt = RenderOptions::default();
    let live_frame = gpu.render(&scene, &cam, &ropt)?;
    for _ in 0..runs {
        let t = Instant::now();
        gpu.draw(&scene, &cam, &ropt)?;
        frame_ms = frame_ms.min(t.elapsed().as_secs_f64() * 1e3);
    }
    let uploaded = gpu.upload(&cpu)?;
    let cpu_frame = gpu.render(&uploaded, &cam, &ropt)?;
    let psnr = render::compare::psnr(&live_frame.rgb, &cpu_frame.rgb);
    let adapter = gpu.adapter_name();
    if a.json {
        print_json(&json!({"adapter": adapter, "gaussians": rep.gaussians, "texel_layers": rep.texel_layers,
            "prepare_ms": prepare_ms, "synth_ms": synth_ms, "gaussians_per_s": rep.gaussians as f64 / synth_ms * 1e3,
            "cpu_bake_ms": cpu_ms, "frame_ms": frame_ms, "width": a.width, "height": a.height, "psnr_vs_cpu_bake": psnr}));
        return Ok(());
    }
    outln!(
        "run-time path on {adapter}: {} on {}, texel size {}, best of {runs}",
        a.case.texture.display(),
        a.case.mesh.display(),
        a.case.texel_size
    );
    outln!("  CPU: texel list and triangle tables {prepare_ms:.1} ms (once per mesh and density)");
    outln!(
        "  GPU: synthesis + mapping of {} texel-layers → {} Gaussians in {synth_ms:.1} ms = {:.2} M Gaussians/s",
        rep.texel_layers,
        rep.gaussians,
        rep.gaussians as f64 / synth_ms * 1e3 / 1e6
    );
    outln!("  CPU bake of the same: {cpu_ms:.1} ms ({:.2}× the GPU synthesis)", cpu_ms / synth_ms);
    outln!("  frame {}×{}: {frame_ms:.1} ms; live render vs render of the CPU bake: {psnr:.2} dB", a.width, a.height);
    Ok(())
}

#[cfg(not(feature = "gpu"))]
fn live_bench(_ctx: &Ctx, _a: LiveArgs) -> gtex::Result<()> {
    Err(Error::Usage("this gtex was built without the GPU renderer (feature `gpu`)".into()))
}

#[cfg(feature = "gpu")]
fn best_ms(frames: usize, f: impl FnMut()) -> f64 {
    frame_ms(frames, f).0
}

/// Times `frames` calls of `f`: (best, median) in ms.
fn frame_ms(frames: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut t: Vec<f64> = (0..frames.max(1))
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    let n = t.len();
    (t[0], if n % 2 == 1 { t[n / 2] } else { 0.5 * (t[n / 2 - 1] + t[n / 2]) })
}

/// The render benchmark's scene: random splats filling the view of an identity camera.
fn random_scene(n: usize, width: u32, height: u32) -> (gtex::Splats, Camera) {
    let aspect = width as f32 / height as f32;
    let s = gtex::samples::random_splats(7, n, aspect);
    let f = width as f64 / aspect as f64;
    let cam = Camera { width, height, fx: f, fy: f, cx: width as f64 / 2.0, cy: height as f64 / 2.0, world_to_camera: DMat4::IDENTITY };
    (s, cam)
}

#[cfg(feature = "gpu")]
fn gpu_bench(_ctx: &Ctx, a: GpuArgs) -> gtex::Result<()> {
    let opt = RenderOptions::default();
    let mut gpu = render::gpu::Gpu::new()?;
    let mut rows = Vec::new();
    for &n in &a.splats {
        let (s, cam) = random_scene(n, a.width, a.height);
        let scene = gpu.upload(&s)?;
        let reference = gpu.render(&scene, &cam, &opt)?; // warm-up: allocates the scratch buffers
        let mut err = None;
        let gpu_ms = best_ms(a.frames, || {
            if let Err(e) = gpu.draw(&scene, &cam, &opt) {
                err.get_or_insert(e);
            }
        });
        let readback_ms = best_ms(a.frames, || {
            if let Err(e) = gpu.render(&scene, &cam, &opt) {
                err.get_or_insert(e);
            }
        });
        if let Some(e) = err {
            return Err(e.into());
        }
        let (cpu_ms, psnr) = if a.no_cpu {
            (None, None)
        } else {
            let mut frame = None;
            let ms = best_ms(a.frames.min(3), || frame = Some(render::render(&s, &cam, &opt)));
            (Some(ms), frame.map(|f| render::compare::psnr(&f.rgb, &reference.rgb)))
        };
        rows.push(json!({
            "splats": n, "gpu_ms": gpu_ms, "gpu_fps": 1e3 / gpu_ms, "gpu_with_readback_ms": readback_ms,
            "cpu_ms": cpu_ms, "cpu_over_gpu": cpu_ms.map(|c| c / gpu_ms), "psnr_gpu_vs_cpu": psnr,
        }));
    }
    let adapter = gpu.adapter_name();
    if a.json {
        print_json(
            &json!({"adapter": adapter, "width": a.width, "height": a.height, "threads": rayon::current_num_threads(), "rows": rows}),
        );
        return Ok(());
    }
    outln!("GPU: {adapter}; CPU: {} threads; {}×{}, best of {} frames", rayon::current_num_threads(), a.width, a.height, a.frames);
    outln!("{:>9} {:>10} {:>8} {:>14} {:>10} {:>9} {:>9}", "splats", "gpu ms", "gpu fps", "+readback ms", "cpu ms", "cpu/gpu", "PSNR dB");
    for r in &rows {
        let opt = |k: &str| r[k].as_f64().map(|v| format!("{v:.2}")).unwrap_or_else(|| "-".into());
        outln!(
            "{:>9} {:>10.2} {:>8.1} {:>14.2} {:>10} {:>9} {:>9}",
            r["splats"],
            r["gpu_ms"].as_f64().unwrap_or(0.0),
            r["gpu_fps"].as_f64().unwrap_or(0.0),
            r["gpu_with_readback_ms"].as_f64().unwrap_or(0.0),
            opt("cpu_ms"),
            opt("cpu_over_gpu"),
            opt("psnr_gpu_vs_cpu"),
        );
    }
    Ok(())
}

#[cfg(not(feature = "gpu"))]
fn gpu_bench(_ctx: &Ctx, _a: GpuArgs) -> gtex::Result<()> {
    Err(Error::Usage("this gtex was built without the GPU renderer (feature `gpu`)".into()))
}

fn render_bench(_ctx: &Ctx, a: RenderArgs) -> gtex::Result<()> {
    let opt = RenderOptions::default();
    let mut rows = Vec::new();
    let (s, cam) = random_scene(a.splats, a.width, a.height);
    let row = |scene: String, n: usize, (ms, median): (f64, f64)| json!({"scene": scene, "splats": n, "ms": ms, "median_ms": median, "splats_per_s": n as f64 / ms * 1e3});
    let times = frame_ms(a.frames, || {
        render::render(&s, &cam, &opt);
    });
    rows.push(row(format!("{} random splats", a.splats), a.splats, times));
    for p in &a.captures {
        let (s, _) = formats::read_splats(p)?;
        let cam = gtex::render::CameraSpec::Top.build(&s, gtex::frame::Up::Auto, a.width, a.height);
        let times = frame_ms(a.frames, || {
            render::render(&s, &cam, &opt);
        });
        rows.push(row(p.display().to_string(), s.len(), times));
    }
    let threads = rayon::current_num_threads();
    if a.json {
        print_json(&json!({"width": a.width, "height": a.height, "threads": threads, "rows": rows}));
    } else {
        outln!("CPU renderer, {}×{}, {threads} threads, {} frames", a.width, a.height, a.frames);
        outln!("{:<60} {:>9} {:>10} {:>10} {:>12}", "scene", "splats", "best ms", "median ms", "Msplats/s");
        for r in &rows {
            outln!(
                "{:<60} {:>9} {:>10.1} {:>10.1} {:>12.2}",
                r["scene"].as_str().unwrap_or(""),
                r["splats"],
                r["ms"].as_f64().unwrap_or(0.0),
                r["median_ms"].as_f64().unwrap_or(0.0),
                r["splats_per_s"].as_f64().unwrap_or(0.0) / 1e6
            );
        }
    }
    Ok(())
}

fn synth_bench(_ctx: &Ctx, a: SynthArgs) -> gtex::Result<()> {
    use gtex::synth::{Method, SynthParams, Synthesizer};
    let ex = match formats::read(&a.input)? {
        formats::Asset::Texture(t) => t,
        formats::Asset::Splats(s, _) => {
            let opt = TexturizeOptions { layers: Size::Fixed(a.layers), ..Default::default() };
            texturize::texturize(&s, &opt).map_err(|m| Error::invalid(&a.input, m))?.texture
        }
    };
    // Best of two interleaved runs each: the first touch of a multi-GB output pays page faults
    // that would otherwise land on whichever method runs first.
    let mut rows: Vec<(Method, f64, f64)> = vec![(Method::Repeat, f64::INFINITY, 0.0), (Method::Full, f64::INFINITY, 0.0)];
    for _ in 0..2 {
        for row in rows.iter_mut() {
            let syn = Synthesizer::new(&ex, SynthParams { method: row.0, ..Default::default() }, a.size)?;
            let t0 = Instant::now();
            let out = syn.synthesize();
            let s = t0.elapsed().as_secs_f64();
            if s < row.1 {
                *row = (row.0, s, out.texel_count() as f64 / s);
            }
        }
    }
    let ratio = rows[1].1 / rows[0].1;
    let threads = rayon::current_num_threads();
    if a.json {
        print_json(&json!({"size": a.size, "layers": ex.layers, "sh_degree": ex.appearance.sh_degree(), "threads": threads,
            "repeat_s": rows[0].1, "full_s": rows[1].1, "full_over_repeat": ratio, "full_texel_layers_per_s": rows[1].2}));
    } else {
        outln!(
            "synthesis of {0}×{0}×{1} from a {2}×{2} exemplar (SH degree {3}), {threads} threads",
            a.size,
            ex.layers,
            ex.width,
            ex.appearance.sh_degree()
        );
        for (m, s, r) in &rows {
            outln!("{:<8} {:>8.2} s {:>10.1} M texel-layers/s", format!("{m:?}"), s, r / 1e6);
        }
        outln!("full / repeat = {ratio:.2}×");
    }
    Ok(())
}

fn texturize_bench(ctx: &Ctx, a: TexturizeArgs) -> gtex::Result<()> {
    let captures = if a.captures.is_empty() {
        let d = Path::new("../shared/data/splats");
        vec![d.join("lawn_patch_A_15cm.ply"), d.join("lod4_tile_0.ply")]
    } else {
        a.captures.clone()
    };
    let mut res: Vec<Size> = a.res.iter().map(|&r| Size::Fixed(r)).collect();
    res.push(Size::Auto);
    let mut layers: Vec<Size> = a.layers.iter().map(|&n| Size::Fixed(n)).collect();
    layers.push(Size::Auto);
    let tmp = tempfile::tempdir().map_err(|e| Error::io(std::env::temp_dir(), e))?;
    let mut rows = Vec::new();
    let mut tiles: Vec<Option<render::Frame>> = Vec::new();
    let cols = layers.len() + 1;
    let name = |s: Size| match s {
        Size::Auto => "auto".to_string(),
        Size::Fixed(v) => v.to_string(),
    };
    if !a.json {
        outln!(
            "{:<28} {:>5} {:>6} {:>9} {:>11} {:>7} {:>7} {:>7} {:>7} {:>7}",
            "capture",
            "res",
            "layers",
            "ms",
            "bytes",
            "top",
            "obl0",
            "obl120",
            "obl240",
            "min"
        );
    }
    for cap in &captures {
        let (s, _) = formats::read_splats(cap)?;
        let short = cap.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        for &r in &res {
            let mut reference_tile = None;
            let mut row_tiles = Vec::new();
            for &l in &layers {
                let opt = TexturizeOptions { res: r, layers: l, ..Default::default() };
                let t0 = Instant::now();
                let t = texturize::texturize(&s, &opt).map_err(|m| Error::invalid(cap, m))?;
                let (tex, rep) = (&t.texture, &t.report);
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                let path = tmp.path().join("t.gtex.exr");
                formats::write_texture(&path, tex, Default::default())?;
                let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
                let ev = texturize::evaluate(&t, a.eval_size);
                let psnr: Vec<f64> = ev.iter().map(|e| e.psnr).collect();
                let min = psnr.iter().copied().fold(f64::INFINITY, f64::min);
                if reference_tile.is_none() {
                    reference_tile = Some(ev[0].reference.clone());
                }
                row_tiles.push(Some(ev[0].texture.clone()));
                if !a.json {
                    outln!(
                        "{:<28} {:>5} {:>6} {:>9.1} {:>11} {:>7.2} {:>7.2} {:>7.2} {:>7.2} {:>7.2}",
                        short,
                        format!("{}{}", rep.res, if r == Size::Auto { "*" } else { "" }),
                        format!("{}{}", rep.layers, if l == Size::Auto { "*" } else { "" }),
                        ms,
                        bytes,
                        psnr[0],
                        psnr[1],
                        psnr[2],
                        psnr[3],
                        min
                    );
                }
                rows.push(json!({
                    "capture": cap.display().to_string(), "res": rep.res, "layers": rep.layers,
                    "res_setting": name(r), "layers_setting": name(l), "ms": ms, "bytes": bytes,
                    "psnr": ev.iter().map(|e| (e.name.clone(), json!(e.psnr))).collect::<serde_json::Map<_, _>>(), "psnr_min": min,
                }));
            }
            tiles.push(reference_tile);
            tiles.extend(row_tiles);
        }
    }
    if let Some(dir) = a.sheet.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let sheet = gtex::core::image::contact_sheet(&tiles, cols, a.eval_size as usize);
    img::save(&sheet, &a.sheet, img::BitDepth::Eight, Default::default())?;
    if a.json {
        print_json(&json!({"rows": rows, "sheet": a.sheet.display().to_string()}));
    } else if !ctx.quiet {
        outln!("(* = chosen by auto; PSNR in dB against the capture, {}² renders)", a.eval_size);
        outln!(
            "contact sheet {}: per capture, one row per res ({}), first column the capture, then layers {}; top views",
            a.sheet.display(),
            res.iter().map(|&r| name(r)).collect::<Vec<_>>().join(", "),
            layers.iter().map(|&l| name(l)).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct ScaleArgs {
    /// The exemplar: a texture, or a capture texturized at 16 layers.
    #[arg(long, default_value = "../shared/data/splats/lawn_patch_A_15cm.ply")]
    texture: PathBuf,
    /// Synthesis sizes (texels a side), `--method full`.
    #[arg(long, default_value = "256,512,1024,2048,4096,8192", value_delimiter = ',')]
    sizes: Vec<usize>,
    /// Approximate triangle counts of the tori baked (`samples::torus`, major radius 1, minor 0.35,
    /// their own UV grid).
    #[arg(long, default_value = "1000,4000,16000,64000,250000", value_delimiter = ',')]
    triangles: Vec<usize>,
    /// World texel size of the bakes (the same surface, so the same Gaussians, at every count).
    #[arg(long, default_value_t = 0.01)]
    texel_size: f64,
    /// Folder for scale.md, scale.json and scale.png.
    #[arg(long, default_value = "out/scale")]
    out: PathBuf,
}

/// Runs this binary with `args`, returning (wall seconds, peak RSS bytes of that process).
fn measured_run(args: &[std::ffi::OsString]) -> gtex::Result<(f64, u64)> {
    let exe = std::env::current_exe().map_err(|e| Error::io(Path::new("(this gtex)"), e))?;
    let t0 = Instant::now();
    let child = std::process::Command::new(&exe)
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| Error::io(&exe, e))?;
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: an all-zero rusage is valid, and wait4 fills it for our own child `pid`.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `pid` is a child of this process that nothing else waits for.
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    let secs = t0.elapsed().as_secs_f64();
    let mut err = String::new();
    if let Some(mut e) = child.stderr {
        use std::io::Read;
        let _ = e.read_to_string(&mut err);
    }
    if r != pid || !libc::WIFEXITED(status) || libc::WEXITSTATUS(status) != 0 {
        return Err(Error::Usage(format!(
            "bench scale: `gtex {}` failed: {}",
            args.iter().map(|a| a.to_string_lossy()).collect::<Vec<_>>().join(" "),
            err.trim()
        )));
    }
    Ok((secs, usage.ru_maxrss as u64 * 1024))
}

fn scale_bench(ctx: &Ctx, a: ScaleArgs) -> gtex::Result<()> {
    use std::ffi::OsString;
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let dir = tempfile::tempdir_in(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let ex = dir.path().join("exemplar.gtex.exr");
    let from_capture = match formats::read(&a.texture)? {
        formats::Asset::Texture(t) => {
            formats::write_texture(&ex, &t, Default::default())?;
            false
        }
        formats::Asset::Splats(s, _) => {
            let opt = TexturizeOptions { layers: gtex::texturize::Size::Fixed(16), ..Default::default() };
            formats::write_texture(&ex, &gtex::pipeline::texturize_capture(&s, &a.texture, &opt)?, Default::default())?;
            true
        }
    };
    let os = |v: &[&str]| v.iter().map(OsString::from).collect::<Vec<_>>();
    let mut synth_rows = Vec::new();
    for &n in &a.sizes {
        let _p = ctx.progress(&format!("synth {n}²"));
        let out = dir.path().join("synth.gtex.exr");
        let mut args = os(&["synth"]);
        args.extend([ex.clone().into_os_string(), "-o".into(), out.clone().into_os_string()]);
        args.extend(os(&["--size", &n.to_string(), "--method", "full", "-q"]));
        let (secs, rss) = measured_run(&args)?;
        let bytes = std::fs::metadata(&out).map(|m| m.len()).unwrap_or(0);
        let _ = std::fs::remove_file(&out);
        synth_rows.push(json!({"size": n, "seconds": secs, "peak_bytes": rss, "file_bytes": bytes}));
    }
    let mut bake_rows = Vec::new();
    for &t in &a.triangles {
        let _p = ctx.progress(&format!("bake {t} triangles"));
        // A torus with its own UV grid (one chart), `t` triangles: rings × sides × 2.
        let sides = ((t as f64 / 8.0).sqrt().round() as usize).max(3);
        let rings = (t / (2 * sides)).max(3);
        let m = gtex::samples::torus(0.35, rings, sides);
        let tris = m.triangles.len();
        let mesh = dir.path().join("torus.obj");
        formats::write_mesh(&mesh, &m)?;
        let out = dir.path().join("bake.ply");
        let mut args = os(&["bake", "--texture"]);
        args.extend([ex.clone().into_os_string(), "--mesh".into(), mesh.into_os_string(), "-o".into(), out.clone().into_os_string()]);
        args.extend(os(&["--uv", "auto", "--texel-size", &a.texel_size.to_string(), "-q"]));
        let (secs, rss) = measured_run(&args)?;
        let gaussians = formats::read_splats(&out).map(|(s, _)| s.len()).unwrap_or(0);
        let _ = std::fs::remove_file(&out);
        bake_rows.push(json!({"triangles": tris, "seconds": secs, "peak_bytes": rss, "gaussians": gaussians}));
    }
    let mut md = format!(
        "# Cost curve\n\n`gtex bench scale --sizes {} --triangles {} --out {}` on {}{} ({} threads). Each run is its own process: \
         wall time and peak RSS.\n\n\
         | synth size | wall s | s per M texels a layer | peak MB | file MB |\n|---|---|---|---|---|\n",
        a.sizes.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","),
        a.triangles.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","),
        a.out.display(),
        a.texture.display(),
        if from_capture { " texturized at 16 layers" } else { "" },
        rayon::current_num_threads()
    );
    for r in &synth_rows {
        let n = r["size"].as_u64().unwrap_or(0) as f64;
        let s = r["seconds"].as_f64().unwrap_or(0.0);
        md += &format!(
            "| {n}² | {s:.2} | {:.2} | {:.0} | {:.1} |\n",
            s / (n * n / 1e6),
            r["peak_bytes"].as_f64().unwrap_or(0.0) / 1e6,
            r["file_bytes"].as_f64().unwrap_or(0.0) / 1e6
        );
    }
    md += "\n| bake triangles | Gaussians | wall s | peak MB |\n|---|---|---|---|\n";
    for r in &bake_rows {
        md += &format!(
            "| {} | {} | {:.2} | {:.0} |\n",
            r["triangles"],
            r["gaussians"],
            r["seconds"].as_f64().unwrap_or(0.0),
            r["peak_bytes"].as_f64().unwrap_or(0.0) / 1e6
        );
    }
    let pts = |rows: &[serde_json::Value], x: &str, y: &str| -> Vec<(f64, f64)> {
        rows.iter().map(|r| (r[x].as_f64().unwrap_or(0.0), r[y].as_f64().unwrap_or(0.0))).collect()
    };
    let synth_t: Vec<(f64, f64)> = pts(&synth_rows, "size", "seconds").into_iter().map(|(n, s)| (n * n, s)).collect();
    let synth_m: Vec<(f64, f64)> = pts(&synth_rows, "size", "peak_bytes").into_iter().map(|(n, b)| (n * n, b / 1e6)).collect();
    let bake_t = pts(&bake_rows, "triangles", "seconds");
    let bake_m: Vec<(f64, f64)> = pts(&bake_rows, "triangles", "peak_bytes").into_iter().map(|(n, b)| (n, b / 1e6)).collect();
    use gtex::core::plot::{plot, Axis, Series, PALETTE};
    let two = |t: &[(f64, f64)], m: &[(f64, f64)]| {
        vec![
            Series { name: "wall s".into(), points: t.to_vec(), colour: PALETTE[0], line: true },
            Series { name: "peak MB".into(), points: m.to_vec(), colour: PALETTE[1], line: true },
        ]
    };
    let y = Axis { label: "seconds, MB".into(), log: true };
    let (left, right) = (
        plot("synth --method full", &Axis { label: "texels per layer".into(), log: true }, &y, &two(&synth_t, &synth_m), 480, 360),
        plot("bake (tori)", &Axis { label: "triangles".into(), log: true }, &y, &two(&bake_t, &bake_m), 480, 360),
    );
    let mut sheet = gtex::core::image::Frame {
        width: 960,
        height: 360,
        rgb: vec![[1.0; 3]; 960 * 360],
        alpha: vec![1.0; 960 * 360],
        depth: vec![0.0; 960 * 360],
    };
    for y in 0..360 {
        for x in 0..480 {
            sheet.rgb[y * 960 + x] = left.rgb[y * 480 + x];
            sheet.rgb[y * 960 + 480 + x] = right.rgb[y * 480 + x];
        }
    }
    let png = a.out.join("scale.png");
    formats::image::save(&sheet, &png, formats::image::BitDepth::Eight, Default::default())?;
    md += "\n`scale.png`, log-log: left, synthesis against texels per layer (N²); right, bake against triangles; red wall \
           seconds, blue peak MB, one point per row above.\n";
    formats::write_atomic(&a.out.join("scale.md"), |f| std::io::Write::write_all(f, md.as_bytes()).map_err(|e| Error::io(&a.out, e)))?;
    let js = serde_json::to_string_pretty(&json!({"synth": synth_rows, "bake": bake_rows})).unwrap_or_default();
    formats::write_atomic(&a.out.join("scale.json"), |f| std::io::Write::write_all(f, js.as_bytes()).map_err(|e| Error::io(&a.out, e)))?;
    outln!("{md}");
    Ok(())
}

#[derive(clap::Args)]
pub struct ReportArgs {
    /// Folder for report.md, report.json and the plots.
    #[arg(long, default_value = "docs/report")]
    out: PathBuf,
    /// The shared data folder (captures in splats/, meshes in meshes/).
    #[arg(long, default_value = "../shared/data")]
    data: PathBuf,
    /// Every stage with two settings each on the tiny lawn and bunny_2k (seconds, not minutes).
    #[arg(long)]
    quick: bool,
    /// Captures to use instead (the first is also synthesized, baked and exported).
    #[arg(long, num_args = 1..)]
    captures: Vec<PathBuf>,
    /// Mesh to bake onto instead.
    #[arg(long)]
    mesh: Option<PathBuf>,
    /// Print the rows as JSON too.
    #[arg(long)]
    json: bool,
}

fn report_bench(ctx: &Ctx, a: ReportArgs) -> gtex::Result<()> {
    use gtex::pipeline::report::{self, ReportOptions};
    let mut opt = if a.quick { ReportOptions::quick(&a.data, ctx.budget.0) } else { ReportOptions::full(&a.data, ctx.budget.0) };
    if !a.captures.is_empty() {
        opt.captures = a.captures.clone();
    }
    if let Some(m) = &a.mesh {
        opt.mesh = m.clone();
    }
    let bar = ctx.counter("settings");
    let rep = report::run(&opt, &|step, done, total| bar.update(step, done, total))?;
    drop(bar);
    // Made only now, so a failed run leaves nothing behind.
    std::fs::create_dir_all(&a.out).map_err(|e| Error::io(&a.out, e))?;
    let mut command = "gtex bench report".to_string();
    for (flag, on) in [("--quick", a.quick)] {
        if on {
            command += &format!(" {flag}");
        }
    }
    if a.out != Path::new("docs/report") {
        command += &format!(" --out {}", a.out.display());
    }
    let md = rep.markdown(&command);
    let write = |name: &str, bytes: &[u8]| {
        let p = a.out.join(name);
        formats::write_atomic(&p, |f| std::io::Write::write_all(f, bytes).map_err(|e| Error::io(&p, e)))
    };
    for (name, frame) in rep.plots() {
        formats::image::save(&frame, &a.out.join(name), formats::image::BitDepth::Eight, Default::default())?;
    }
    write("report.md", md.as_bytes())?;
    let js = serde_json::to_string_pretty(&rep).map_err(|e| Error::Usage(format!("report JSON: {e}")))?;
    write("report.json", js.as_bytes())?;
    if a.json {
        print_json(&serde_json::to_value(&rep).unwrap_or_default());
    } else {
        outln!("{md}");
        outln!("wrote {}", a.out.display());
    }
    Ok(())
}
