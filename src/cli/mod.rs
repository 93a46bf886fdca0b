//! Command-line interface: argument parsing, progress, output. No pipeline logic lives here.

/// `println!` for the binary's stdout, through [`print_line`]: a closed pipe ends the process quietly.
macro_rules! outln {
    ($($t:tt)*) => {
        $crate::gtex_cli::print_line(&format!($($t)*))
    };
}

mod batch;
mod bench;
mod check;
mod compare;
mod convert;
mod demo;
mod info;
mod mesh;
mod render;
mod synth;
mod texturize;

/// SIGINT/SIGTERM: remove the temporary output files of this process before exiting (the
/// atomic writer registers them), so an interrupted run leaves nothing behind.
mod gtex_cli_signals {
    pub fn install() {
        let _ = ctrlc::set_handler(|| gtex::formats::remove_pending_temporaries_and_exit(130));
    }
}

use clap::{Parser, Subcommand};
use std::process::ExitCode;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "gtex",
    version,
    about = "Multi-layer 3D Gaussian textures: texturize splat captures, synthesize, bake onto meshes, render, export glTF",
    long_about = "gtex turns 3D Gaussian Splatting captures of surface materials into multi-layer Gaussian \
textures (Chen et al., \"3D Gaussian Texture for Real-time Mesoscale Appearance Synthesis and Rendering\").\n\n\
Reads: INRIA 3DGS PLY (binary/ASCII, any property order), PlayCanvas compressed PLY, Niantic SPZ v2-v4, \
glTF binary with KHR_gaussian_splatting, gtex textures (.gtex.exr); meshes from OBJ, PLY, glTF/GLB. \
Writes: INRIA PLY, SPZ, GLB (KHR_gaussian_splatting), .gtex.exr.",
    after_help = "Examples:\n  gtex info ../shared/data/splats/biker.spz\n  gtex info lawn.ply --json\n  \
gtex convert guitar.compressed.ply guitar.glb\n  gtex texturize lawn.ply -o lawn.gtex.exr\n  \
gtex synth lawn.gtex.exr -o big.gtex.exr --size 1024\n  gtex bake --texture lawn.gtex.exr --mesh spot.obj -o spot.glb\n  \
gtex render spot.glb -o spot.png --camera orbit:30,20 --up y\n  gtex demo"
)]
struct Cli {
    /// No progress or warnings on stderr (errors are still printed).
    #[arg(short, long, global = true)]
    quiet: bool,
    /// Machine-readable progress on stderr for front ends (the Blender add-on): one line
    /// `gtex-progress <fraction 0..1> <stage>` as each step of a long command starts, and a failure as the
    /// single line `gtex-error <message>` instead of `gtex: error: <message>`. Warnings keep their usual form.
    #[arg(long, global = true)]
    progress_lines: bool,
    /// Memory a command may plan to allocate (e.g. 500M, 4G): bakes, syntheses and renders whose
    /// estimated size exceeds it are refused with the estimate [default: half the machine's memory].
    #[arg(long, global = true, value_name = "SIZE")]
    max_memory: Option<gtex::core::budget::MemoryBudget>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Describe a capture or texture: kind, count, SH degree, bounds, opacity and scale ranges.
    #[command(after_help = "Examples:\n  gtex info capture.ply\n  gtex info texture.gtex.exr --json")]
    Info(info::Args),
    /// Convert between capture formats (by output extension: .ply, .spz, .glb, .gtex.exr).
    #[command(after_help = "Examples:\n  gtex convert biker.spz biker.ply\n  gtex convert guitar.compressed.ply guitar.ply --json\n  \
gtex convert tex.gtex.exr patch.ply   (a texture becomes its flat patch of splats)")]
    Convert(convert::Args),
    /// Read the reference implementation's outputs (texture-space PLY with latent_0..7, light.npy,
    /// decoder parameters as .npy) into a latent-material texture (.gtex.exr).
    ImportReference(convert::ImportArgs),
    /// Render a capture or texture with the CPU reference renderer, or on the GPU with --gpu.
    #[command(after_help = "Examples:\n  gtex render lawn.ply -o lawn.png --camera top\n  \
gtex render lawn.ply -o oblique.png --camera orbit:30,45 --width 800 --height 600\n  \
gtex render tex.gtex.exr -o tex.exr --alpha --depth\n  gtex render lawn.ply --print-camera > cam.json\n  \
gtex render lawn.ply -o same.png --camera-json cam.json --dilation 0\n  \
gtex render biker.spz -o biker.png --gpu      (wgpu; fails without an adapter)\n  \
gtex render biker.spz -o biker.png --gpu auto (wgpu when available, else the CPU)")]
    Render(render::Args),
    /// Interactive window on the GPU renderer: drag to orbit, wheel to zoom, R reset, Esc quit.
    #[command(after_help = "Examples:\n  gtex view ../shared/data/splats/biker.spz\n  gtex view spot_grass.glb --up y")]
    View(render::ViewArgs),
    /// Compare two images: PSNR, SSIM and FLIP.
    #[command(after_help = "Examples:\n  gtex compare reference.png test.png\n  gtex compare a.exr b.exr --json --diff diff.png")]
    Compare(compare::Args),
    /// Turn a capture of a surface patch into a multi-layer Gaussian texture, with its error measured.
    #[command(after_help = "Examples:\n  gtex texturize lawn.ply -o lawn.gtex.exr\n  \
gtex texturize tile.ply -o tile.gtex.exr --res 64 --layers 4 --up z --json\n  \
gtex texturize lawn.ply -o lawn.gtex.exr --renders out/views   (writes the evaluation renders)")]
    Texturize(texturize::Args),
    /// Synthesize a texture of any size from an exemplar texture (paper Sec. 3.3).
    #[command(after_help = "Examples:\n  gtex synth lawn.gtex.exr -o big.gtex.exr --size 1024x1024\n  \
gtex synth lawn.gtex.exr -o tiled.gtex.exr --size 512 --method repeat --metrics --json")]
    Synth(synth::SynthArgs),
    /// Weight-free quality measures of a synthesized texture against its exemplar.
    #[command(after_help = "Example:\n  gtex metrics lawn.gtex.exr big.gtex.exr --json")]
    Metrics(synth::MetricsArgs),
    /// Reproduce the paper's synthesis ablations (Fig. 7-8): contact sheet and metrics table.
    #[command(after_help = "Examples:\n  gtex ablation ../shared/data/splats/lawn_patch_A_15cm.ply -o out/ablation_lawn\n  \
gtex ablation lawn.gtex.exr --capture lawn.ply -o out/ablation")]
    Ablation(synth::AblationArgs),
    /// Give a mesh a UV atlas with xatlas (or check and keep its own UVs).
    #[command(
        after_help = "Examples:\n  gtex unwrap ../shared/data/meshes/bunny_2k.ply -o bunny.obj --json\n  gtex unwrap SphereMidPoly.obj -o sphere.glb --uv keep"
    )]
    Unwrap(mesh::UnwrapArgs),
    /// Bake a Gaussian texture onto a mesh (paper Sec. 3.4): world-space Gaussians.
    #[command(after_help = "Examples:\n  gtex bake --texture lawn.gtex.exr --mesh spot.obj -o spot_grass.ply --json\n  \
gtex bake --texture lawn.ply --mesh Duck.glb -o duck.ply --texel-size 0.5 --seed 3")]
    Bake(mesh::BakeArgs),
    /// Move a bound bake (`bake --bind`) onto a moved or deformed pose of its mesh file (same vertices).
    #[command(after_help = "Example:\n  gtex bake --texture lawn.gtex.exr --mesh arm.obj -o arm.ply --bind\n  \
gtex remap arm.ply --mesh arm_posed.obj -o arm_posed.ply")]
    Remap(mesh::RemapArgs),
    /// Bake a manifest of jobs (mesh × texture × options), each output named by a content hash of its
    /// inputs and options and skipped when it exists; parallel across jobs, resumable, deterministic.
    #[command(after_help = "Example:\n  gtex batch jobs.json --workers 2 --json\n\n\
Manifest: {\"version\": 1, \"output_dir\": \"baked\", \"defaults\": {OPTIONS}, \"jobs\": [{\"name\": \"cow\", \"mesh\": \"spot.obj\", \
\"texture\": \"lawn.gtex.exr\", \"format\": \"glb\", \"options\": {OPTIONS}}, …]}. OPTIONS are bake's flags in snake_case \
(texel_size, method, seed, uv, min_opacity, sh_degree, charts, bind, lod, max_gaussians, screen_size, budget_db, budget_size, \
light, pack_attempts, chart_triangles, compress, spz_sh_bits, max_loss_db, viewer_safe). Paths are relative to the manifest; each output is OUTPUT_DIR/NAME.HASH.EXT with its \
report beside it (.json).")]
    Batch(batch::BatchArgs),
    /// Compare two splat files splat by splat (position, covariance, opacity, colour) and by renders; exit 1
    /// beyond the limits given (for round-trip checks in CI).
    #[command(
        after_help = "Examples:\n  gtex diff lawn.ply lawn.glb --json\n  gtex diff lawn.ply lawn.spz --min-psnr 40 --max-position-error 1e-3\n  \
gtex diff a.ply b.ply --unordered --max-position-error 1e-6"
    )]
    Diff(check::DiffArgs),
    /// Check a splat glTF against the KHR_gaussian_splatting rules: one line per rule broken, exit 1 if any.
    #[command(after_help = "Example:\n  gtex validate spot.glb")]
    Validate(check::ValidateArgs),
    /// Benchmarks: speed against error, measured in one run.
    #[command(subcommand)]
    Bench(bench::Bench),
    /// Run the demo on the project's own samples (no third-party data needed).
    #[command(after_help = "Example:\n  ./scripts/demo   (cargo run --profile test -- demo, sharing the tests' build)")]
    Demo(demo::Args),
}

/// Shared output settings.
pub struct Ctx {
    pub quiet: bool,
    /// `--max-memory`, or half the machine's memory.
    pub budget: gtex::core::budget::MemoryBudget,
    /// `--progress-lines`: see [`Ctx::stage`].
    pub progress_lines: bool,
}

impl Ctx {
    /// Prints a warning once on stderr unless quiet.
    pub fn warn(&self, msg: &str) {
        if !self.quiet {
            eprintln!("gtex: warning: {msg}");
        }
    }

    /// With `--progress-lines`, prints `gtex-progress <fraction> <stage>` on stderr (and flushes it): the
    /// line protocol a front end turns into a progress bar. `fraction` is the share of the command done when
    /// `stage` starts. Silent otherwise.
    pub fn stage(&self, fraction: f64, stage: &str) {
        if self.progress_lines {
            use std::io::Write;
            let mut e = std::io::stderr().lock();
            let _ = writeln!(e, "gtex-progress {:.3} {}", fraction.clamp(0.0, 1.0), stage.replace('\n', " "));
            let _ = e.flush();
        }
    }

    /// A spinner on stderr that appears only if the work takes longer than a second and stderr
    /// is a terminal.
    pub fn progress(&self, msg: &str) -> Progress {
        Progress::start(msg, self.quiet)
    }

    /// A bar on stderr with a label, a count of `unit`s and their rate, shown like
    /// [`Ctx::progress`] only after a second and only on a terminal.
    pub fn counter(&self, unit: &str) -> Counter {
        let bar = indicatif::ProgressBar::hidden();
        let style = indicatif::ProgressStyle::with_template(&format!("{{msg}} {{pos}}/{{len}} {unit} ({{per_sec}}, {{eta}} left)"))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style);
        show_after_a_second(&bar, self.quiet, 200);
        Counter { bar }
    }
}

/// Draws `bar` on stderr (ticking every `tick_ms`) once it has run a second unfinished, unless
/// `quiet`; indicatif draws nothing where stderr is not a terminal.
fn show_after_a_second(bar: &indicatif::ProgressBar, quiet: bool, tick_ms: u64) {
    if quiet {
        return;
    }
    let b = bar.clone();
    std::thread::spawn(move || {
        std::thread::sleep(Duration::from_secs(1));
        if !b.is_finished() {
            b.set_draw_target(indicatif::ProgressDrawTarget::stderr());
            b.enable_steady_tick(Duration::from_millis(tick_ms));
        }
    });
}

/// See [`Ctx::counter`].
pub struct Counter {
    bar: indicatif::ProgressBar,
}

impl Counter {
    /// Shows `label`, `done` of `total` and the rate (callable from any thread).
    pub fn update(&self, label: &str, done: u64, total: u64) {
        if self.bar.length() != Some(total) {
            self.bar.set_length(total);
        }
        if self.bar.message() != label {
            self.bar.set_message(label.to_string());
            self.bar.reset_elapsed();
        }
        self.bar.set_position(done);
    }
    /// Runs `f` (which prints) with the bar hidden, so lines and bar do not mix.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        self.bar.suspend(f)
    }
}

impl Drop for Counter {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// See [`Ctx::progress`].
pub struct Progress {
    bar: indicatif::ProgressBar,
}

impl Progress {
    fn start(msg: &str, quiet: bool) -> Progress {
        let bar = indicatif::ProgressBar::hidden();
        bar.set_message(msg.to_string());
        show_after_a_second(&bar, quiet, 120);
        Progress { bar }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}

/// Prints `value` as one JSON object on stdout.
pub fn print_json(value: &serde_json::Value) {
    print_line(&serde_json::to_string(value).unwrap_or_else(|_| "{}".into()));
}

/// Prints one line on stdout. A closed pipe (`gtex info x | head -1`) ends the process quietly
/// with success, as ripgrep does: the reader has all it wanted.
pub fn print_line(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    if let Err(e) = writeln!(out, "{line}").and_then(|_| out.flush()) {
        drop(out);
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        eprintln!("gtex: error: stdout: {e}");
        std::process::exit(1);
    }
}

/// Vulkan loaders and Mesa print "XDG_RUNTIME_DIR is invalid or not set" (twice) when a shell has
/// none; give the process a private one so a successful `render --gpu` prints nothing alarming.
/// Returns the folder it made, for `run` to remove.
fn runtime_dir() -> Option<std::path::PathBuf> {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some_and(|d| std::path::Path::new(&d).is_dir()) {
        return None;
    }
    let dir = std::env::temp_dir().join(format!("gtex-runtime-{}", std::process::id()));
    std::fs::create_dir_all(&dir).ok()?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700));
    }
    // `run` calls this before starting any thread, so no other thread reads the environment.
    std::env::set_var("XDG_RUNTIME_DIR", &dir);
    Some(dir)
}

/// The one failure line: `gtex-error <msg>` under `--progress-lines`, else `gtex: error: <msg>`.
fn print_error(progress_lines: bool, msg: &str) {
    let msg = msg.replace('\n', " ");
    if progress_lines {
        eprintln!("gtex-error {msg}");
    } else {
        eprintln!("gtex: error: {msg}");
    }
}

/// Exit codes: 0 success, 1 any failure (a bad argument, a bad file, a failed stage), as the README
/// says; clap's own usage errors are mapped to 1 too, `--help` and `--version` are 0.
pub fn run() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) if !e.use_stderr() => {
            // --help, --version: clap's own output, success.
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            // A usage error: one line, exit 1, like every other failure.
            let text = e.render().to_string();
            let first = text.lines().next().unwrap_or("bad arguments").trim_start_matches("error: ");
            let progress_lines = std::env::args().any(|a| a == "--progress-lines");
            print_error(progress_lines, &if progress_lines { first.to_string() } else { format!("{first} (see gtex --help)") });
            return ExitCode::FAILURE;
        }
    };
    // Before the signal handler's thread: nothing else reads the environment yet.
    let runtime = runtime_dir();
    gtex_cli_signals::install();
    let ctx = Ctx { quiet: cli.quiet, progress_lines: cli.progress_lines, budget: cli.max_memory.unwrap_or_default() };
    let result = match cli.command {
        Command::Info(a) => info::run(&ctx, a),
        Command::Convert(a) => convert::run(&ctx, a),
        Command::ImportReference(a) => convert::import_reference(&ctx, a),
        Command::Demo(a) => demo::run(&ctx, a),
        Command::Render(a) => render::run(&ctx, a),
        Command::View(a) => render::view(&ctx, a),
        Command::Compare(a) => compare::run(&ctx, a),
        Command::Texturize(a) => texturize::run(&ctx, a),
        Command::Bench(b) => bench::run(&ctx, b),
        Command::Synth(a) => synth::synth(&ctx, a),
        Command::Unwrap(a) => mesh::unwrap_cmd(&ctx, a),
        Command::Bake(a) => mesh::bake_cmd(&ctx, a),
        Command::Batch(a) => batch::run(&ctx, a),
        Command::Diff(a) => check::diff_cmd(&ctx, a),
        Command::Validate(a) => check::validate_cmd(&ctx, a),
        Command::Remap(a) => mesh::remap_cmd(&ctx, a),
        Command::Metrics(a) => synth::metrics_cmd(&ctx, a),
        Command::Ablation(a) => synth::ablation(&ctx, a),
    };
    // The private runtime folder made by `runtime_dir` goes with the process.
    if let Some(d) = runtime {
        let _ = std::fs::remove_dir_all(d);
    }
    match result {
        Ok(()) => {
            ctx.stage(1.0, "done");
            ExitCode::SUCCESS
        }
        Err(e) => {
            // One line: the library's errors already name the file and the cause; an option
            // is named as its flag.
            let msg = match &e {
                gtex::Error::BadOption { name, value, msg } => format!("--{} {value}: {msg}", name.replace('_', "-")),
                e => e.to_string(),
            };
            print_error(ctx.progress_lines, &msg);
            ExitCode::FAILURE
        }
    }
}
