//! `gtex unwrap` and `gtex bake`.

use super::{print_json, Ctx};
use gtex::bake::{self, BakeOptions};
use gtex::mesh::{self, load, unwrap};
use gtex::synth::{Method, SynthParams};
use gtex::texturize::{self, TexturizeOptions};
use gtex::{io, Error};
use serde_json::json;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum UvMode {
    /// The mesh's own UVs if usable, else xatlas.
    Auto,
    /// The mesh's own UVs (an error if they are missing or unusable).
    Keep,
    /// A new atlas from xatlas.
    Xatlas,
}

#[derive(clap::Args)]
pub struct UnwrapArgs {
    /// Mesh: .obj, .ply, .glb or .gltf.
    mesh: PathBuf,
    /// Output mesh with UVs (.obj or .glb).
    #[arg(short, long)]
    output: PathBuf,
    /// `keep` requires the mesh's own UVs to be a valid atlas (in [0, 1], not overlapping).
    #[arg(long, value_enum, default_value_t = UvMode::Xatlas)]
    uv: UvMode,
    #[command(flatten)]
    xatlas: XatlasArgs,
    #[arg(long)]
    json: bool,
}

/// xatlas settings shared by `unwrap` and `bake`.
#[derive(clap::Args)]
pub struct XatlasArgs {
    /// xatlas packing attempts (its own default, 4096, is very slow on large meshes).
    #[arg(long, default_value_t = 32)]
    pack_attempts: i32,
    /// Largest chart, in triangles' worth of area (xatlas slows down superlinearly with chart size).
    #[arg(long, default_value_t = unwrap::CHART_TRIANGLES)]
    chart_triangles: usize,
}

fn prepare_uvs(m: &mut mesh::Mesh, mode: UvMode, x: &XatlasArgs, path: &std::path::Path) -> anyhow::Result<Option<unwrap::UnwrapReport>> {
    let usable = mesh::uvs_usable(m);
    let use_xatlas = match mode {
        UvMode::Xatlas => true,
        UvMode::Keep => {
            mesh::uvs_valid_atlas(m).map_err(|e| Error::invalid(path, format!("{e}; use --uv xatlas")))?;
            false
        }
        UvMode::Auto => usable.is_err(),
    };
    if !use_xatlas {
        return Ok(None);
    }
    let pack = unwrap::PackOptions { attempts: x.pack_attempts, ..Default::default() };
    let mut charts = unwrap::ChartOptions::default();
    if x.chart_triangles > 0 && m.triangles.len() > 2 * x.chart_triangles {
        charts.max_chart_area = (m.area() * x.chart_triangles as f64 / m.triangles.len() as f64) as f32;
    }
    Ok(Some(unwrap::unwrap(m, charts, pack).map_err(|e| Error::invalid(path, e))?))
}

pub fn unwrap_cmd(ctx: &Ctx, a: UnwrapArgs) -> anyhow::Result<()> {
    let (mut m, clean) = load::load(&a.mesh)?;
    let rep = prepare_uvs(&mut m, a.uv, &a.xatlas, &a.mesh)?;
    let name = a.output.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let glb = name.ends_with(".glb");
    if !glb && !name.ends_with(".obj") {
        return Err(Error::unsupported(&a.output, "unwrapped meshes are written as .obj or .glb").into());
    }
    io::write_atomic(&a.output, |f| {
        let mut w = std::io::BufWriter::new(f);
        let r = if glb { gtex::export::gltf::write_mesh_glb(&m, &mut w) } else { mesh::write_obj(&m, &mut w) };
        r.and_then(|_| std::io::Write::flush(&mut w)).map_err(|e| Error::io(&a.output, e))
    })?;
    let distortion = unwrap::area_distortion(&m);
    let v = json!({"output": a.output.display().to_string(), "clean": clean, "unwrap": rep, "area_distortion": distortion,
        "triangles": m.triangles.len(), "charts": rep.as_ref().map(|r| r.charts), "seconds": rep.as_ref().map(|r| r.seconds)});
    if a.json {
        print_json(&v);
    } else if !ctx.quiet {
        match &rep {
            Some(r) => eprintln!(
                "wrote {} ({} triangles, {} charts, atlas {}×{}, area distortion {:.3}, {:.2} s)",
                a.output.display(),
                m.triangles.len(),
                r.charts,
                r.atlas_width,
                r.atlas_height,
                r.area_distortion,
                r.seconds
            ),
            None => {
                eprintln!("wrote {} ({} triangles, own UVs kept, area distortion {distortion:.3})", a.output.display(), m.triangles.len())
            }
        }
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct BakeArgs {
    /// The texture (.gtex.exr), or a capture to texturize with the defaults.
    #[arg(long)]
    texture: PathBuf,
    /// The mesh: .obj, .ply, .glb or .gltf.
    #[arg(long)]
    mesh: PathBuf,
    /// World-space Gaussians: .ply, or .glb (KHR_gaussian_splatting, with the base mesh).
    #[arg(short, long)]
    output: PathBuf,
    /// World size of one texel (default √(surface area) / 256).
    #[arg(long)]
    texel_size: Option<f64>,
    #[arg(long, value_enum, default_value_t = Method::Full)]
    method: Method,
    #[arg(long, default_value_t = 1)]
    seed: u32,
    #[arg(long, value_enum, default_value_t = UvMode::Auto)]
    uv: UvMode,
    /// Drop Gaussians below this opacity.
    #[arg(long, default_value_t = 1.0 / 255.0)]
    min_opacity: f32,
    #[command(flatten)]
    xatlas: XatlasArgs,
    #[arg(long)]
    json: bool,
}

pub fn bake_cmd(ctx: &Ctx, a: BakeArgs) -> anyhow::Result<()> {
    ctx.stage(0.0, "reading texture");
    let tex = match io::read(&a.texture)? {
        io::Asset::Texture(t) => t,
        io::Asset::Splats(s, _) => {
            ctx.stage(0.05, "texturizing");
            texturize::texturize(&s, &TexturizeOptions::default()).map_err(|m| Error::invalid(&a.texture, m))?.0
        }
    };
    ctx.stage(0.2, "loading mesh");
    let (mut m, _clean) = load::load(&a.mesh)?;
    ctx.stage(0.25, "unwrapping");
    let unwrap_rep = prepare_uvs(&mut m, a.uv, &a.xatlas, &a.mesh)?;
    ctx.stage(0.35, "baking");
    let opt = BakeOptions {
        texel_size: a.texel_size,
        synth: SynthParams { method: a.method, seed: a.seed, ..Default::default() },
        min_opacity: a.min_opacity,
    };
    let (splats, rep) = {
        let _p = ctx.progress("baking");
        bake::bake(&m, &tex, &opt).map_err(|e| Error::invalid(&a.mesh, e))?
    };
    ctx.stage(0.9, "writing");
    let name = a.output.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    if name.ends_with(".glb") {
        // The bake is in the mesh's own frame: written as is, with the base mesh beside the splats.
        // The unbaked texture travels along (GTEX_gaussian_texture), so an engine can synthesize at
        // run time; the base mesh's TEXCOORD_0 is the atlas the bake used.
        let ext = gtex::export::gltf::TextureExtension {
            texture: &tex,
            synthesis: opt.synth.clone(),
            resolution: rep.resolution,
            texel_size: rep.texel_size,
        };
        let eo = gtex::export::gltf::ExportOptions { texture: Some(ext), ..Default::default() };
        io::write_glb(&a.output, &splats, Some(&m), &eo)?;
    } else {
        io::write_splats(&a.output, &splats)?;
    }
    let mut v = serde_json::to_value(&rep)?;
    if let Some(o) = v.as_object_mut() {
        o.insert("output".into(), json!(a.output.display().to_string()));
        o.insert("unwrap".into(), json!(unwrap_rep));
        o.insert("gaussians_per_s".into(), json!(rep.gaussians as f64 / rep.seconds.max(1e-9)));
    }
    if a.json {
        print_json(&v);
    } else if !ctx.quiet {
        eprintln!(
            "wrote {} ({} Gaussians on {} triangles; {} texels × {} layers covered, {} transparent dropped, max anisotropy {:.1}, {:.2} s)",
            a.output.display(),
            rep.gaussians,
            rep.triangles,
            rep.texels_covered,
            rep.layers,
            rep.dropped_transparent,
            rep.max_anisotropy,
            rep.seconds
        );
    }
    Ok(())
}
