use super::{print_json, Ctx};
use gtex::formats::image as img;
use gtex::frame::Up;
use gtex::pipeline;
use gtex::render::{self, CameraSpec, GpuMode, RenderOptions};
use gtex::Error;
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Any capture (.ply, .compressed.ply, .spz, .glb, .gltf) or texture (.gtex.exr, rendered as its flat patch).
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
    camera: CameraSpec,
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
    #[arg(long, default_value_t = 0.3, allow_negative_numbers = true)]
    dilation: f32,
    /// Background colour R,G,B in [0, 1].
    #[arg(long, default_value = "0,0,0", value_parser = parse_rgb)]
    background: [f32; 3],
    /// Near plane: splats closer than this (camera z) are culled.
    #[arg(long, default_value_t = 0.01, allow_negative_numbers = true)]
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
    #[arg(long, num_args = 0..=1, default_missing_value = "on", default_value = "off", value_name = "on|auto|off")]
    gpu: GpuMode,
    /// The run-time path: synthesize and map the Gaussians on the GPU from a bake GLB's
    /// `GTEX_gaussian_texture` and base mesh (ignoring its baked splats), then render them.
    #[arg(long)]
    live: bool,
    /// With --live: synthesize with this seed instead of the bake's.
    #[arg(long, requires = "live")]
    seed: Option<u32>,
    /// With --live: synthesize at this texel size (world units) instead of the bake's.
    #[arg(long, requires = "live")]
    texel_size: Option<f64>,
    /// Relight the materials of a relightable texture (phong or latent) or of splats with
    /// Phong columns: `sun:DX,DY,DZ[,R,G,B]` (towards the light, world frame), `ambient:R,G,B`,
    /// `sh:FILE.json`, `env:FILE.exr|FILE.hdr` (+y up) or `world:FILE[,STRENGTH]` (a Blender world's
    /// map: +z up), joined with `+`. Without it a texture shows
    /// under its own light.
    #[arg(long)]
    light: Option<gtex::core::shading::LightSpec>,
    /// Reproduce a client's splat rasterization instead of the 3DGS reference: `three` (three.js
    /// r187's GaussianSplat: colours and opacities as bytes, view-dependent colour clamped to
    /// [0, 1], its 0.3 px² dilation with the opacity compensated, the kernel cut at 2 σ; --dilation
    /// is then ignored), so the image is what a three.js page shows; `three-unclamped`: the same
    /// without the colour clamp (what `--viewer-safe` exports are measured against). CPU renderer.
    #[arg(long = "match", value_name = "CLIENT", default_value = "reference", value_parser = parse_client)]
    client: render::Client,
    /// Draw only the splats of a glTF input that has a base mesh. By default the mesh is drawn as
    /// three.js, Babylon.js and Blender draw it: opaque and unlit in its material's base colour
    /// (mid grey without a material), each splat depth-tested against it at its centre (the CPU
    /// and the GPU renderer alike).
    #[arg(long)]
    no_mesh: bool,
    /// The base mesh's colour R,G,B in [0, 1] (display values), instead of its materials'.
    #[arg(long, value_parser = parse_rgb, conflicts_with = "no_mesh")]
    mesh_color: Option<[f32; 3]>,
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

fn parse_client(s: &str) -> Result<render::Client, String> {
    match s {
        "reference" | "3dgs" => Ok(render::Client::Reference),
        "three" | "threejs" => Ok(render::Client::Three),
        "three-unclamped" => Ok(render::Client::ThreeUnclamped),
        _ => Err(format!("'{s}': the clients gtex matches are three (three.js r187), three-unclamped and reference (3DGS)")),
    }
}

pub fn parse_rgb(s: &str) -> Result<[f32; 3], String> {
    let v: Vec<f32> = s.split(',').map(|t| t.trim().parse::<f32>()).collect::<Result<_, _>>().map_err(|_| format!("'{s}' is not R,G,B"))?;
    match v.as_slice() {
        [r, g, b] if v.iter().all(|x| x.is_finite()) => Ok([*r, *g, *b]),
        _ => Err(format!("'{s}' is not three numbers R,G,B")),
    }
}

/// Reads what `render` and `view` show (read warnings printed once).
fn read_scene(ctx: &Ctx, input: &Path, up: Up, base: bool) -> gtex::Result<pipeline::Scene> {
    let scene = pipeline::read_scene_with_base(input, up, base)?;
    for w in &scene.report.warnings {
        ctx.warn(&format!("{}: {w}", input.display()));
    }
    Ok(scene)
}

pub fn run(ctx: &Ctx, a: Args) -> gtex::Result<()> {
    if a.output.is_none() && !a.print_camera {
        return Err(Error::Usage("nothing to do: give -o OUT.png (or .exr), or --print-camera".into()));
    }
    if !(a.dilation >= 0.0 && a.dilation.is_finite()) {
        return Err(Error::Usage(format!("--dilation {}: give a number ≥ 0 (pixels²)", a.dilation)));
    }
    if !(a.near > 0.0 && a.near.is_finite()) {
        return Err(Error::Usage(format!("--near {}: give a positive distance", a.near)));
    }
    if a.client != render::Client::Reference && (a.live || a.gpu == GpuMode::On) {
        return Err(Error::Usage("--match is the CPU renderer's: leave out --gpu and --live".into()));
    }
    if a.live {
        return live(ctx, &a);
    }
    let mut scene = read_scene(ctx, &a.input, a.up, !a.no_mesh)?;
    let base = scene.base.take().map(|s| render::mesh::BaseMesh::from_surface(s, a.mesh_color));
    let light = pipeline::scene_light(&scene, &a.input, a.light.as_ref())?;
    let (splats, up) = (&scene.splats, scene.up);
    let height = a.height.unwrap_or(a.width);
    let Some((cam, out)) = camera_and_output(ctx, &a, || Ok(a.camera.build(splats, up, a.width, height)))? else { return Ok(()) };
    // Materials shaded under the light by the renderer that draws them (the GPU decodes latents itself).
    let materials = light.as_ref().and_then(|_| scene.materials());
    let lit = light.as_ref().zip(materials.as_deref()).map(|(l, m)| (m, l));
    let opt = RenderOptions { dilation: a.dilation, background: a.background, near: a.near, client: a.client };
    if a.mesh_color.is_some() && base.is_none() {
        return Err(Error::Usage(format!("--mesh-color: {} has no base mesh to draw", a.input.display())));
    }
    let t0 = std::time::Instant::now();
    let (frame, renderer) = {
        let _p = ctx.progress(&format!("rendering {} splats", splats.len()));
        let layer = base.as_ref().map(|b| render::mesh::rasterize(b, &cam, a.near));
        let (frame, name) = render::render_lit_over_with(a.gpu, splats, lit, &cam, &opt, layer.as_ref()).map_err(|e| match e {
            Error::Gpu(gtex::error::GpuError::NoAdapter(_)) => {
                Error::Usage(format!("{e}, or use --gpu auto to fall back to the CPU renderer"))
            }
            e => e,
        })?;
        (frame, if layer.is_some() { format!("{name}, with the base mesh") } else { name })
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    save(&a, &frame, out)?;
    if a.json {
        print_json(&render_json(&a, out, &cam, splats.len(), ms, &renderer, json!({})));
    } else if !ctx.quiet {
        eprintln!("wrote {} ({}×{}, {} splats, {ms:.0} ms, {renderer})", out.display(), cam.width, cam.height, splats.len());
    }
    Ok(())
}

/// The camera of a render (the `--camera-json` file, or `build`), printed with `--print-camera`,
/// and the output it goes to once the render's size passes the memory budget; `None` when only
/// the camera was asked for.
fn camera_and_output<'a>(
    ctx: &Ctx,
    a: &'a Args,
    build: impl FnOnce() -> gtex::Result<gtex::render::Camera>,
) -> gtex::Result<Option<(gtex::render::Camera, &'a PathBuf)>> {
    let cam = match &a.camera_json {
        Some(p) => pipeline::read_camera_json(p)?,
        None => build()?,
    };
    cam.validate()?;
    if a.print_camera {
        super::print_line(&serde_json::to_string_pretty(&cam).unwrap_or_default());
    }
    let Some(out) = &a.output else { return Ok(None) };
    // RGB, alpha and depth in f32, the tile buffers, and the encoded image.
    ctx.budget.check(&format!("a {}×{} render", cam.width, cam.height), cam.width as f64 * cam.height as f64 * 40.0)?;
    Ok(Some((cam, out)))
}

/// `render --json`'s object: what was rendered where, how, and in how long, plus `extra` keys.
fn render_json(
    a: &Args,
    out: &Path,
    cam: &gtex::render::Camera,
    splats: usize,
    ms: f64,
    renderer: &str,
    extra: serde_json::Value,
) -> serde_json::Value {
    let mut j = json!({
        "input": a.input.display().to_string(),
        "output": out.display().to_string(),
        "width": cam.width,
        "height": cam.height,
        "splats": splats,
        "ms": ms,
        "renderer": renderer,
        "camera": cam,
    });
    if let (Some(o), serde_json::Value::Object(e)) = (j.as_object_mut(), extra) {
        o.extend(e);
    }
    j
}

/// Writes a render as `--bits`, `--alpha` and `--depth` ask.
fn save(a: &Args, frame: &gtex::render::Frame, out: &Path) -> gtex::Result<()> {
    let bits = if a.bits == 16 { img::BitDepth::Sixteen } else { img::BitDepth::Eight };
    img::save(frame, out, bits, img::Extras { alpha: a.alpha, depth: a.depth })
}

/// `render --live`: the GPU's run-time path from a bake GLB.
#[cfg(feature = "gpu")]
fn live(ctx: &Ctx, a: &Args) -> gtex::Result<()> {
    use gtex::render::gpu::Gpu;
    let input = pipeline::read_live(&a.input)?;
    let mut opt = input.bake_options();
    let mut resolution = Some(input.extension.resolution);
    if let Some(s) = a.seed {
        opt.synth.seed = s;
    }
    if let Some(t) = a.texel_size {
        opt.texel_size = Some(t);
        resolution = None;
    }
    let mut gpu = Gpu::new().map_err(|e| match e {
        gtex::error::GpuError::NoAdapter(_) => Error::Usage(format!("{e}: --live runs on the GPU")),
        e => e.into(),
    })?;
    let t0 = std::time::Instant::now();
    let source = gtex::live::prepare(&mut gpu, &input.mesh, &input.extension.texture, &opt, resolution).map_err(|e| match e {
        Error::Bake { path: None, source } => Error::bake(&a.input, source),
        e => e,
    })?;
    let (scene, report) = {
        let _p = ctx.progress(&format!("synthesizing {} texel-layers on the GPU", source.report().texel_layers));
        source.synthesize(&mut gpu)?
    };
    let height = a.height.unwrap_or(a.width);
    // Framed on the Gaussians made on the GPU, as `render` frames the baked ones.
    let framed = || -> gtex::Result<gtex::render::Camera> {
        let (positions, opacities) = gpu.read_positions(&scene)?;
        let mut framing = gtex::Splats::with_capacity(0, 0);
        framing.positions = positions;
        framing.opacities = opacities;
        Ok(a.camera.build(&framing, a.up, a.width, height))
    };
    let Some((cam, out)) = camera_and_output(ctx, a, framed)? else { return Ok(()) };
    let ropt = RenderOptions { dilation: a.dilation, background: a.background, near: a.near, ..Default::default() };
    // The bake's base mesh, drawn as `render` draws it (gtex's bakes carry no material: mid grey).
    let layer = (!a.no_mesh).then(|| {
        render::mesh::rasterize(&render::mesh::BaseMesh::uniform(input.mesh.clone(), a.mesh_color.unwrap_or([0.5; 3])), &cam, a.near)
    });
    let t1 = std::time::Instant::now();
    let frame = gpu.render_over(&scene, &cam, &ropt, layer.as_ref())?;
    let render_ms = t1.elapsed().as_secs_f64() * 1e3;
    save(a, &frame, out)?;
    let total_ms = t0.elapsed().as_secs_f64() * 1e3;
    if a.json {
        let renderer = format!("live: {}", gpu.adapter_name());
        print_json(&render_json(a, out, &cam, scene.len(), total_ms, &renderer, json!({"live": report, "render_ms": render_ms})));
    } else if !ctx.quiet {
        eprintln!(
            "wrote {} ({}×{}, {} Gaussians synthesized and mapped on the GPU in {:.0} ms, rendered in {render_ms:.0} ms, {})",
            out.display(),
            cam.width,
            cam.height,
            scene.len(),
            report.synth_ms,
            gpu.adapter_name()
        );
    }
    Ok(())
}

#[cfg(not(feature = "gpu"))]
fn live(_ctx: &Ctx, _a: &Args) -> gtex::Result<()> {
    Err(Error::Usage("this gtex was built without the GPU renderer (feature `gpu`), which --live needs".into()))
}

#[derive(clap::Args)]
pub struct ViewArgs {
    /// Any capture or texture (as for `gtex render`).
    input: PathBuf,
    /// Which way is up for the orbit: auto, x, -x, y, -y, z, -z or X,Y,Z.
    #[arg(long, default_value = "auto")]
    up: Up,
    /// Low-pass dilation added to the 2-D covariance, px².
    #[arg(long, default_value_t = 0.3, allow_negative_numbers = true)]
    dilation: f32,
    /// Background colour R,G,B in [0, 1].
    #[arg(long, default_value = "0,0,0", value_parser = parse_rgb)]
    background: [f32; 3],
    /// The run-time path: synthesize a bake GLB's Gaussians on the GPU from its
    /// `GTEX_gaussian_texture` and base mesh; `[` `]` change the seed, `-` `+` the density.
    #[arg(long)]
    live: bool,
    /// Relight a relightable texture's materials (as for `gtex render --light`); the viewer
    /// shades them on the GPU for every frame, at each splat's own view direction (latents decoded
    /// there).
    #[arg(long)]
    light: Option<gtex::core::shading::LightSpec>,
    /// Draw only the splats of a glTF input that has a base mesh (by default the mesh is drawn under
    /// them, opaque and unlit, as in `gtex render`).
    #[arg(long)]
    no_mesh: bool,
}

pub fn view(ctx: &Ctx, a: ViewArgs) -> gtex::Result<()> {
    let title = a.input.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let opt = RenderOptions { dilation: a.dilation, background: a.background, near: 0.01, ..Default::default() };
    if a.live {
        #[cfg(feature = "view")]
        {
            let input = pipeline::read_live(&a.input)?;
            let mut framing = gtex::Splats::with_capacity(0, 0);
            framing.positions = input.mesh.positions.iter().map(|p| p.as_vec3()).collect();
            framing.opacities = vec![1.0; framing.positions.len()];
            let mut live =
                gtex::live::LiveView::new(&input.mesh, &input.extension.texture, input.bake_options(), Some(input.extension.resolution));
            let base = (!a.no_mesh).then(|| render::mesh::BaseMesh::uniform(input.mesh.clone(), [0.5; 3]));
            return Ok(gtex::render::gpu::view::run_live(
                &mut live,
                base.as_ref(),
                &framing,
                a.up,
                &format!("gtex view --live {title}"),
                opt,
            )?);
        }
    }
    let mut scene = read_scene(ctx, &a.input, a.up, !a.no_mesh)?;
    let light = pipeline::scene_light(&scene, &a.input, a.light.as_ref())?;
    let base = scene.base.take().map(|s| render::mesh::BaseMesh::from_surface(s, None));
    #[cfg(feature = "view")]
    {
        let title = format!("gtex view {title}");
        match (light.as_ref(), light.as_ref().and_then(|_| scene.materials())) {
            (Some(l), Some(m)) => gtex::render::gpu::view::run_lit(&scene.splats, &m, l, base.as_ref(), scene.up, &title, opt)?,
            _ => gtex::render::gpu::view::run(&scene.splats, base.as_ref(), scene.up, &title, opt)?,
        }
        Ok(())
    }
    #[cfg(not(feature = "view"))]
    {
        let _ = (scene, base, title, opt, light);
        Err(Error::Usage("this gtex was built without the viewer (feature `view`)".into()))
    }
}
