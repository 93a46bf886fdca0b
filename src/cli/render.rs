use super::{print_json, Ctx};
use anyhow::Context;
use gtex::frame::{self, Up};
use gtex::render::gpu::{self, GpuMode};
use gtex::render::{camera, image as img, Camera, RenderOptions};
use gtex::{io, Error};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Any capture (.ply, .compressed.ply, .spz) or texture (.gtex.exr, rendered as its flat patch).
    input: PathBuf,
    /// Output image: .png (8- or 16-bit) or .exr (float). Optional with --print-camera.
    #[arg(short, long)]
    output: Option<PathBuf>,
    #[arg(long, default_value_t = 512)]
    width: u32,
    /// Defaults to the width.
    #[arg(long)]
    height: Option<u32>,
    /// `top` (straight down the patch normal, framing the bounding box) or
    /// `orbit:AZIMUTH,ELEVATION[,DISTANCE]` (degrees, around the bounding-box centre).
    #[arg(long, default_value = "top")]
    camera: String,
    /// Explicit camera: {"width","height","fx","fy","cx","cy","world_to_camera":[16, row-major, OpenCV]}.
    #[arg(long, conflicts_with = "camera")]
    camera_json: Option<PathBuf>,
    /// Print the camera used, as JSON (the --camera-json schema), on stdout.
    #[arg(long)]
    print_camera: bool,
    /// Which way is up for `top`/`orbit`: auto, x, -x, y, -y, z, -z or X,Y,Z (textures are +z).
    #[arg(long, default_value = "auto")]
    up: Up,
    /// Low-pass dilation added to the 2-D covariance, px² (3DGS: 0.3; 0 for verification).
    #[arg(long, default_value_t = 0.3)]
    dilation: f32,
    /// Background colour R,G,B in [0, 1].
    #[arg(long, default_value = "0,0,0", value_parser = parse_rgb)]
    background: [f32; 3],
    /// Near plane: splats closer than this (camera z) are culled.
    #[arg(long, default_value_t = 0.01)]
    near: f64,
    /// PNG bits per sample (8 or 16).
    #[arg(long, default_value_t = 8, value_parser = parse_bits)]
    bits: u8,
    /// Write an alpha channel (PNG: RGBA; EXR: A).
    #[arg(long)]
    alpha: bool,
    /// Write the alpha-weighted view depth (EXR only, channel Z).
    #[arg(long)]
    depth: bool,
    /// Render on the GPU (wgpu: Vulkan, Metal or DX12). `--gpu` alone requires an adapter and
    /// fails without one; `--gpu auto` falls back to the CPU reference renderer.
    #[arg(long, value_enum, num_args = 0..=1, default_missing_value = "on", default_value = "off")]
    gpu: GpuMode,
    #[arg(long)]
    json: bool,
}

fn parse_bits(s: &str) -> Result<u8, String> {
    match s {
        "8" => Ok(8),
        "16" => Ok(16),
        _ => Err(format!("'{s}': PNG bits are 8 or 16")),
    }
}

pub fn parse_rgb(s: &str) -> Result<[f32; 3], String> {
    let v: Vec<f32> = s.split(',').map(|t| t.trim().parse::<f32>()).collect::<Result<_, _>>().map_err(|_| format!("'{s}' is not R,G,B"))?;
    match v.as_slice() {
        [r, g, b] if v.iter().all(|x| x.is_finite()) => Ok([*r, *g, *b]),
        _ => Err(format!("'{s}' is not three numbers R,G,B")),
    }
}

/// Builds the camera named by `spec` for `splats`.
pub fn camera_for(splats: &gtex::Splats, spec: &str, up: Up, width: u32, height: u32) -> Result<Camera, String> {
    let fr = frame::fit(splats, up);
    let b = camera::local_bounds(&fr, &splats.positions);
    if spec == "top" {
        return Ok(camera::top(&fr, &b, width, height));
    }
    if let Some(rest) = spec.strip_prefix("orbit:") {
        let v: Vec<f64> =
            rest.split(',').map(|t| t.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|_| format!("bad orbit camera '{spec}'"))?;
        return match v.as_slice() {
            [az, el] => Ok(camera::orbit(&fr, &b, *az, *el, None, width, height)),
            [az, el, d] if *d > 0.0 => Ok(camera::orbit(&fr, &b, *az, *el, Some(*d), width, height)),
            _ => Err(format!("bad orbit camera '{spec}': use orbit:AZIMUTH,ELEVATION[,DISTANCE]")),
        };
    }
    Err(format!("unknown camera '{spec}': use top or orbit:AZIMUTH,ELEVATION[,DISTANCE]"))
}

pub fn read_camera_json(path: &Path) -> anyhow::Result<Camera> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let cam: Camera = serde_json::from_str(&text).map_err(|e| Error::format(path, format!("camera JSON: {e}")))?;
    cam.validate().map_err(|m| Error::invalid(path, m))?;
    Ok(cam)
}

/// Reads what `render` and `view` show: a capture's splats (its read warnings printed), or a
/// texture's flat patch, which is +z up unless `up` says otherwise.
fn read_scene(ctx: &Ctx, input: &Path, up: Up) -> anyhow::Result<(gtex::Splats, Up)> {
    Ok(match io::read(input)? {
        io::Asset::Splats(s, r) => {
            for w in &r.warnings {
                ctx.warn(&format!("{}: {w}", input.display()));
            }
            (s, up)
        }
        io::Asset::Texture(t) => (t.to_splats(), if up == Up::Auto { Up::Axis(glam::Vec3::Z) } else { up }),
    })
}

pub fn run(ctx: &Ctx, a: Args) -> anyhow::Result<()> {
    if a.output.is_none() && !a.print_camera {
        anyhow::bail!("nothing to do: give -o OUT.png (or .exr), or --print-camera");
    }
    let (splats, up) = read_scene(ctx, &a.input, a.up)?;
    let height = a.height.unwrap_or(a.width);
    let cam = match &a.camera_json {
        Some(p) => read_camera_json(p)?,
        None => camera_for(&splats, &a.camera, up, a.width, height).map_err(Error::Usage)?,
    };
    cam.validate().map_err(Error::Usage)?;
    if a.print_camera {
        println!("{}", serde_json::to_string_pretty(&cam)?);
    }
    let Some(out) = &a.output else { return Ok(()) };
    let opt = RenderOptions { dilation: a.dilation, background: a.background, near: a.near };
    let t0 = std::time::Instant::now();
    let (frame, renderer) = {
        let _p = ctx.progress(&format!("rendering {} splats", splats.len()));
        gpu::render_with(a.gpu, &splats, &cam, &opt)?
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let bits = if a.bits == 16 { img::BitDepth::Sixteen } else { img::BitDepth::Eight };
    img::save(&frame, out, bits, img::Extras { alpha: a.alpha, depth: a.depth }).with_context(|| "writing the image")?;
    if a.json {
        print_json(&json!({
            "input": a.input.display().to_string(),
            "output": out.display().to_string(),
            "width": cam.width,
            "height": cam.height,
            "splats": splats.len(),
            "ms": ms,
            "renderer": renderer,
            "camera": cam,
        }));
    } else if !ctx.quiet {
        eprintln!("wrote {} ({}×{}, {} splats, {ms:.0} ms, {renderer})", out.display(), cam.width, cam.height, splats.len());
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct ViewArgs {
    /// Any capture or texture (as for `gtex render`).
    input: PathBuf,
    /// Which way is up for the orbit: auto, x, -x, y, -y, z, -z or X,Y,Z.
    #[arg(long, default_value = "auto")]
    up: Up,
    /// Low-pass dilation added to the 2-D covariance, px².
    #[arg(long, default_value_t = 0.3)]
    dilation: f32,
    /// Background colour R,G,B in [0, 1].
    #[arg(long, default_value = "0,0,0", value_parser = parse_rgb)]
    background: [f32; 3],
}

pub fn view(ctx: &Ctx, a: ViewArgs) -> anyhow::Result<()> {
    let (splats, up) = read_scene(ctx, &a.input, a.up)?;
    let title = a.input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let opt = RenderOptions { dilation: a.dilation, background: a.background, near: 0.01 };
    gpu::view::run(&splats, up, &format!("gtex view {title}"), opt)
}
