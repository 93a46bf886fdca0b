//! `gtex unwrap` and `gtex bake`.

use super::{print_json, Ctx};
use gtex::mesh::{self, unwrap, UvMode, UvOptions};
use gtex::synth::Method;
use gtex::{formats, pipeline, Error, ShPolicy};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct UnwrapArgs {
    /// Mesh: .obj, .ply, .glb or .gltf.
    mesh: PathBuf,
    /// Output mesh with UVs (.obj or .glb).
    #[arg(short, long)]
    output: PathBuf,
    /// xatlas (a new atlas), or keep (the mesh's own UVs, which must be a valid atlas: in [0, 1], not
    /// overlapping), or auto (own UVs if usable, else xatlas).
    #[arg(long, default_value = "xatlas", value_name = "auto|keep|xatlas")]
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

impl XatlasArgs {
    fn options(&self, mode: UvMode) -> UvOptions {
        UvOptions { mode, pack_attempts: self.pack_attempts, chart_triangles: self.chart_triangles }
    }
}

fn prepare_uvs(m: &mut mesh::Mesh, opt: &UvOptions, path: &std::path::Path) -> gtex::Result<Option<unwrap::UnwrapReport>> {
    pipeline::prepare_uvs(m, opt, path)
}

#[derive(clap::Args)]
pub struct RemapArgs {
    /// A bake written with --bind (.ply).
    bake: PathBuf,
    /// The mesh file the bake was made from, its vertices moved (the same vertices in the same order;
    /// read as it is, not cleaned).
    #[arg(long)]
    mesh: PathBuf,
    /// The moved bake: .ply, .spz, .gltf or .glb.
    #[arg(short, long)]
    output: PathBuf,
    /// Keep every Gaussian's height and scale at its rest world size, instead of following its
    /// triangle's stretch as a fresh bake of the moved mesh would (eq. 3).
    #[arg(long)]
    keep_size: bool,
    #[arg(long)]
    json: bool,
}

pub fn remap_cmd(ctx: &Ctx, a: RemapArgs) -> gtex::Result<()> {
    formats::SplatOutput::from_path(&a.output)?;
    let t0 = std::time::Instant::now();
    let (s, _) = formats::read_splats(&a.bake)?;
    let binding = gtex::bake::Binding::from_splats(&s).map_err(|e| Error::bake(&a.bake, e.into()))?;
    let posed = formats::read_mesh_vertices(&a.mesh)?;
    if let Some(p) = posed.iter().find(|p| !p.is_finite()) {
        return Err(Error::invalid(&a.mesh, format!("a vertex is not finite ({p})")));
    }
    let scaling = if a.keep_size { gtex::bake::Scaling::World } else { gtex::bake::Scaling::Surface };
    let (out, rep) = gtex::bake::bind::remap_source(&binding, &posed, scaling).map_err(|e| Error::bake(&a.mesh, e.into()))?;
    formats::write_splats(&a.output, &out, &Default::default())?;
    let v = json!({"output": a.output.display().to_string(), "gaussians": rep.gaussians,
        "degenerate_triangles": rep.degenerate_triangles, "seconds": t0.elapsed().as_secs_f64()});
    if a.json {
        print_json(&v);
    } else if !ctx.quiet {
        eprintln!("wrote {} ({} Gaussians remapped)", a.output.display(), rep.gaussians);
    }
    Ok(())
}

pub fn unwrap_cmd(ctx: &Ctx, a: UnwrapArgs) -> gtex::Result<()> {
    let name = a.output.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    if !name.ends_with(".glb") && !name.ends_with(".obj") {
        return Err(Error::unsupported(&a.output, "unwrapped meshes are written as .obj or .glb"));
    }
    let (mut m, clean) = mesh::load(&a.mesh)?;
    let rep = prepare_uvs(&mut m, &a.xatlas.options(a.uv), &a.mesh)?;
    formats::write_mesh(&a.output, &m)?;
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
    /// World-space Gaussians: .ply, .spz, .gltf, or .glb (KHR_gaussian_splatting, with the base mesh and the
    /// unbaked texture).
    #[arg(short, long)]
    output: PathBuf,
    /// World size of one texel (default √(surface area) / 256).
    #[arg(long, allow_negative_numbers = true)]
    texel_size: Option<f64>,
    /// Synthesis method: repeat, random, variance, autocov or full (the paper's).
    #[arg(long, default_value_t = Method::Full)]
    method: Method,
    #[arg(long, default_value_t = 1)]
    seed: u32,
    /// auto (own UVs if usable, else xatlas), keep (own UVs, which must be a valid atlas) or xatlas.
    #[arg(long, default_value = "auto", value_name = "auto|keep|xatlas")]
    uv: UvMode,
    /// Drop Gaussians below this opacity.
    #[arg(long, default_value_t = 1.0 / 255.0, allow_negative_numbers = true)]
    min_opacity: f32,
    /// SH degree to write: auto (drop bands holding < 1e-4 of the energy), keep, or 0..3.
    #[arg(long, default_value = "auto")]
    sh_degree: ShPolicy,
    #[command(flatten)]
    xatlas: XatlasArgs,
    /// align (synthesize at chart-aligned coordinates: each UV chart un-mirrored, scaled to one texel
    /// size, turned and moved so the texture turns and runs on across its seams) or keep (read it at
    /// the mesh's own UVs).
    #[arg(long, default_value = "align", value_name = "align|keep")]
    charts: pipeline::Charts,
    /// Also measure the bake across the mesh's UV seams: density, colour and orientation of the
    /// Gaussians within 2 texels of a seam against the rest, at their footpoints and at their base
    /// points on the surface (JSON key "seams").
    #[arg(long)]
    seams: bool,
    /// Also write where each Gaussian sits on the mesh — its triangle, barycentrics, height along the
    /// normal and rotation in the triangle's frame — as extra PLY columns (gtex_triangle, gtex_bary_1,
    /// gtex_bary_2, gtex_height, gtex_rot_0..3), so the bake can follow the mesh when it moves or deforms
    /// (gtex::bake::remap, gtex remap). PLY columns, or in a .glb/.gltf's GTEX_gaussian_texture; not SPZ.
    #[arg(long)]
    bind: bool,
    /// Level of detail: about 4^-K of the Gaussians, level k merging level k−1's Gaussians of each 2×2
    /// block of texels in groups of up to 8 within one level-k texel in height, keeping their alpha
    /// mass (0 = every texel; --estimate gives the count).
    #[arg(long, conflicts_with_all = ["max_gaussians", "screen_size"])]
    lod: Option<u32>,
    /// Choose the lowest level of detail whose expected Gaussians are at most N.
    #[arg(long, value_name = "N", conflicts_with = "screen_size")]
    max_gaussians: Option<f64>,
    /// Choose the level of detail for the object's size on screen: PIXELS along its bounding box's
    /// diagonal (the highest level whose texel is no wider than half a pixel there).
    #[arg(long, value_name = "PIXELS")]
    screen_size: Option<f64>,
    /// Choose the level of detail, opacity cut and SH degree with the fewest Gaussians whose CPU renders
    /// stay at least this many dB PSNR from the full-detail bake's, on four views (top and three 30°
    /// obliques, --budget-size pixels square); reports the choice and every setting measured (JSON key
    /// "budget").
    #[arg(long, value_name = "DB", conflicts_with_all = ["lod", "max_gaussians", "screen_size", "estimate"])]
    budget_db: Option<f64>,
    /// Size of the renders a --budget-db choice is measured on.
    #[arg(long, default_value_t = 256, value_name = "PIXELS")]
    budget_size: u32,
    /// Shade a relightable texture's materials (phong or latent) under this light, in the mesh's
    /// world frame: `sun:DX,DY,DZ[,R,G,B]` (towards the light), `ambient:R,G,B`, `sh:FILE.json`,
    /// `env:FILE.exr|FILE.hdr` (equirectangular, +y up) or `world:FILE[,STRENGTH]` (an equirectangular
    /// map as a Blender world maps it: +z up, the centre towards +x), joined with `+`. The output's SH radiance (degree by --sh-degree)
    /// shows the relit asset in any splat client; the materials travel as PLY columns and in the
    /// GLB's GTEX_gaussian_texture. Without it a material texture is lit by its own light, its up
    /// (+z) turned to the world's +y.
    #[arg(long, value_parser = parse_light)]
    light: Option<String>,
    /// spz: a .glb/.gltf output's splats as an SPZ payload (KHR_gaussian_splatting_compression_spz_2); the base
    /// mesh and GTEX_gaussian_texture stay as they are.
    #[arg(long, default_value = "none", value_name = "none|spz")]
    compress: gtex::formats::gltf::Compression,
    /// Bits kept of each higher SH coefficient in SPZ (a .spz output or --compress spz): B, or B1,B2 for degree 1 and
    /// degrees 2–3 (1 to 8; fewer bits, smaller files). The default is the SPZ library's.
    #[arg(long, default_value = "5,4", value_name = "B1,B2")]
    spz_sh_bits: gtex::formats::spz::ShBits,
    /// A .glb/.gltf output in the most compact encoding (float, quantized or SPZ, at any SH degree) whose renders
    /// stay at least DB dB PSNR from the float export's on four views (instead of --sh-degree and --compress;
    /// JSON key "encoding").
    #[arg(long, value_name = "DB")]
    max_loss_db: Option<f64>,
    /// For viewers that clamp each splat's colour to [0, 1] (three.js, Babylon.js): splats brighter than 1 get
    /// their radiance scaled into [0, 1] and their opacity raised to keep their light; reports how many and
    /// three.js's render against the reference before and after (JSON key "viewer_safe").
    #[arg(long)]
    viewer_safe: bool,
    /// Only estimate what the bake would make (Gaussians, memory, resolution, level of detail) and write
    /// nothing (JSON keys "gaussians", "bytes", "resolution", "texel_size", "lod").
    #[arg(long)]
    estimate: bool,
    #[arg(long)]
    json: bool,
}

/// A `--light` spec checked at parse time (the request keeps its text).
fn parse_light(s: &str) -> Result<String, gtex::error::LightError> {
    s.parse::<gtex::core::shading::LightSpec>().map(|_| s.to_string())
}

impl BakeArgs {
    fn request(&self) -> pipeline::BakeRequest {
        pipeline::BakeRequest {
            texel_size: self.texel_size,
            method: self.method,
            seed: self.seed,
            uv: self.uv,
            min_opacity: self.min_opacity,
            sh_degree: self.sh_degree,
            charts: self.charts,
            bind: self.bind,
            lod: self.lod,
            max_gaussians: self.max_gaussians,
            screen_size: self.screen_size,
            budget_db: self.budget_db,
            budget_size: self.budget_size,
            light: self.light.clone(),
            pack_attempts: self.xatlas.pack_attempts,
            chart_triangles: self.xatlas.chart_triangles,
            compress: self.compress,
            spz_sh_bits: self.spz_sh_bits,
            max_loss_db: self.max_loss_db,
            viewer_safe: self.viewer_safe,
        }
    }
}

pub fn bake_cmd(ctx: &Ctx, a: BakeArgs) -> gtex::Result<()> {
    let req = a.request();
    let prep =
        pipeline::prepare_bake(&a.texture, &a.mesh, &a.output, &req, std::path::Path::new(""), ctx.budget.0, &|f, s| ctx.stage(f, s))?;
    let (m, tex, opt, unwrap_rep) = (&prep.mesh, &prep.texture, &prep.options, &prep.unwrap);
    ctx.stage(0.35, "baking");
    if a.estimate {
        let e = gtex::bake::estimate(m, tex, opt).map_err(|e| Error::bake(&a.mesh, e))?;
        if a.json {
            print_json(&json!(e));
        } else if !ctx.quiet {
            eprintln!(
                "about {:.0} Gaussians ({}), {} texels per UV unit",
                e.gaussians,
                gtex::error::human_bytes(e.bytes as u64),
                e.resolution
            );
        }
        return Ok(());
    }
    let (out, budget) = if a.budget_db.is_some() {
        let bar = ctx.counter("settings");
        prep.bake(&a.mesh, &|d, t| bar.update("measuring bake settings", d, t))?
    } else {
        let _p = ctx.progress("baking");
        prep.bake(&a.mesh, &|_, _| {})?
    };
    ctx.stage(0.9, "writing");
    // A budget's SH degree is part of its choice: written as chosen.
    let (written, encoding) = pipeline::write_requested(&a.output, &out, budget.as_ref(), &prep)?;
    let degree_in = tex.appearance.sh_degree();
    if encoding.is_none() && written.sh_degree < degree_in && written.dropped_sh_energy > 0.0 {
        ctx.warn(&format!("SH degree {degree_in} → {} dropped {:.2e} of the SH energy", written.sh_degree, written.dropped_sh_energy));
    }
    let rep = out.report.clone();
    let seams = a.seams.then(|| {
        let _p = ctx.progress("measuring seams");
        let syn = out.synthesis_mesh();
        let mut s = gtex::bake::seams::measure_aligned(m, &syn, &out.splats, 2.0 * rep.effective_texel_size, rep.max_height);
        if out.synthesis_uvs.is_some() {
            s.atlas_frame_jump_deg = Some(gtex::bake::seams::frame_jumps(m).0);
        }
        gtex::bake::seams::at_base_points(&mut s, m, &syn, tex, opt).map(|_| s)
    });
    let seams = seams.transpose()?;
    let mut v = serde_json::to_value(&rep).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert("output".into(), json!(a.output.display().to_string()));
        o.insert("unwrap".into(), json!(unwrap_rep));
        o.insert("sh_degree".into(), json!(written.sh_degree));
        o.insert("dropped_sh_energy".into(), json!(written.dropped_sh_energy));
        o.insert("gaussians_per_s".into(), json!(rep.gaussians as f64 / rep.seconds.max(1e-9)));
        if let Some(s) = &seams {
            o.insert("seams".into(), json!(s));
        }
        if let Some(b) = &budget {
            o.insert("budget".into(), json!(b));
        }
        if let Some(e) = &encoding {
            o.insert("encoding".into(), json!(e));
        }
        if let Some(r) = &out.viewer_safe {
            o.insert("viewer_safe".into(), json!(r));
        }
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
        if let Some(s) = &seams {
            eprintln!(
                "seams: {} edges; band/interior density {:.3}, colour {:.3} {:.3} {:.3}; texture frame turns {:.1}° across seams, {:.1}° across other edges; \
                 mean Gaussian axis jumps {:.1}° across seams ({} edges), {:.1}° across other edges",
                s.seam_edges,
                s.density_ratio,
                s.colour_ratio[0],
                s.colour_ratio[1],
                s.colour_ratio[2],
                s.frame_jump_deg,
                s.interior_frame_jump_deg,
                s.direction_jump_deg,
                s.jump_edges,
                s.interior_jump_deg
            );
            if let (Some(d), Some(c)) = (s.base_density_ratio, s.base_colour_ratio) {
                eprintln!("seams at the Gaussians' base points: density {d:.3}, colour {:.3} {:.3} {:.3}", c[0], c[1], c[2]);
            }
        }
        if let Some(b) = &budget {
            let worst = b.psnr.iter().copied().fold(f64::INFINITY, f64::min);
            eprintln!(
                "budget {} dB: level {}, opacity cut {:.3}, SH degree {}: {} Gaussians against the full bake's {} ({:.1} %), worst view {worst:.1} dB ({} settings measured at {}²)",
                b.budget_db,
                b.lod,
                b.min_opacity,
                b.sh_degree,
                b.gaussians,
                b.full_gaussians,
                100.0 * b.gaussians as f64 / b.full_gaussians.max(1) as f64,
                b.tried.len(),
                b.render_size
            );
        }
        if let Some(e) = &encoding {
            eprintln!("{}", e.summary());
        }
        if let Some(r) = &out.viewer_safe {
            eprintln!("{}", r.summary());
        }
        if let Some(c) = &rep.charts {
            eprintln!(
                "charts: {} ({} mirrored), {} islands; the texture runs on across {:.0} % of the seam length",
                c.charts,
                c.mirrored,
                c.islands,
                100.0 * c.continued_length / c.seam_length.max(1e-300)
            );
        }
    }
    Ok(())
}
