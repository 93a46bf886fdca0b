use super::Ctx;
use gtex::formats;
use gtex::formats::image::{save, BitDepth};
use gtex::frame::Up;
use gtex::texturize::{self, TexturizeOptions};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct Args {
    /// Folder of the generated samples (created and filled if missing).
    #[arg(long, default_value = "samples")]
    samples: PathBuf,
    /// Folder for the demo's outputs.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
}

const PATCH: &str = "grass_patch.ply";
const TEXTURE: &str = "grass_texture.gtex.exr";

/// Writes the procedural samples (what `samples/` holds) into `dir`.
pub fn write_samples(dir: &Path) -> gtex::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| gtex::Error::io(dir, e))?;
    formats::write_splats(&dir.join(PATCH), &gtex::samples::grass_patch(1, 800, 0.1), &Default::default())?;
    formats::write_texture(&dir.join(TEXTURE), &gtex::samples::grass_texture(1, 64), Default::default())?;
    for (name, pattern, jitter) in structured() {
        formats::write_texture(&dir.join(name), &gtex::samples::structured_texture(pattern, jitter, 1, 2), Default::default())?;
    }
    Ok(())
}

/// The structured samples' file names, patterns and jitter.
pub fn structured() -> Vec<(String, gtex::samples::Pattern, bool)> {
    gtex::samples::Pattern::all()
        .into_iter()
        .flat_map(|p| [false, true].map(|j| (format!("{}{}.gtex.exr", p.name(), if j { "_jitter" } else { "" }), p, j)))
        .collect()
}

pub fn run(ctx: &Ctx, a: Args) -> gtex::Result<()> {
    let names = [PATCH.to_string(), TEXTURE.to_string()].into_iter().chain(structured().into_iter().map(|s| s.0));
    if names.into_iter().any(|n| !a.samples.join(n).exists()) {
        if !ctx.quiet {
            eprintln!("generating samples in {}", a.samples.display());
        }
        write_samples(&a.samples)?;
    }
    std::fs::create_dir_all(&a.out).map_err(|e| gtex::Error::io(&a.out, e))?;
    for name in [PATCH, TEXTURE] {
        let path = a.samples.join(name);
        let asset = formats::read(&path)?;
        outln!("── {name}");
        let v = super::info::describe(&path, &asset);
        outln!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
        let out = a.out.join(name.replace(".gtex.exr", "_patch.ply"));
        let splats = match asset {
            formats::Asset::Splats(s, _) => s,
            formats::Asset::Texture(t) => t.to_splats(),
        };
        formats::write_splats(&out, &splats, &Default::default())?;
        outln!("wrote {} ({} splats)", out.display(), splats.len());
    }
    // Texturize the sample patch (it is z-up by construction), with its error measured, and
    // render the capture and the texture from the top.
    let (patch, _) = formats::read_splats(&a.samples.join(PATCH))?;
    let opt = TexturizeOptions { up: Up::Axis(glam::Vec3::Z), ..Default::default() };
    let t = texturize::texturize(&patch, &opt)?;
    let (tex, rep) = (&t.texture, &t.report);
    let tex_path = a.out.join("grass_patch.gtex.exr");
    formats::write_texture(&tex_path, tex, Default::default())?;
    outln!("── texturize {PATCH}");
    outln!(
        "wrote {} ({}×{}×{} texels, {} occupied, {} relocated, {} merged)",
        tex_path.display(),
        rep.layers,
        rep.res,
        rep.res,
        rep.occupied_texels,
        rep.relocated,
        rep.merged
    );
    for v in texturize::evaluate(&t, 256) {
        outln!("  {:<12} PSNR {:.2} dB against the capture", v.name, v.psnr);
        if v.name == "top" {
            save(&v.reference, &a.out.join("grass_patch_top.png"), BitDepth::Eight, Default::default())?;
            save(&v.texture, &a.out.join("grass_texture_top.png"), BitDepth::Eight, Default::default())?;
        }
    }
    outln!("wrote {} and {}", a.out.join("grass_patch_top.png").display(), a.out.join("grass_texture_top.png").display());

    // Synthesize and bake the texture onto a generated torus, export glTF, render previews.
    let ring = gtex::samples::torus(0.35, 96, 48);
    let opt = gtex::bake::BakeOptions { texel_size: Some(0.01), ..Default::default() };
    let (splats, brep) = gtex::bake::bake(&ring, tex, &opt)?;
    let glb = a.out.join("grass_torus.glb");
    formats::write_glb(&glb, &splats, Some(&ring), &Default::default())?;
    outln!("── bake onto a torus");
    outln!(
        "wrote {} ({} Gaussians on {} triangles, {} texels × {} layers synthesized, {:.2} s)",
        glb.display(),
        brep.gaussians,
        brep.triangles,
        brep.texels_covered,
        brep.layers,
        brep.seconds
    );
    let (back, _) = formats::read_splats(&glb)?;
    let fr = gtex::frame::fit(&back, Up::Axis(glam::Vec3::Y));
    let b = gtex::render::camera::local_bounds(&fr, &back.positions);
    for (name, az, el) in [("grass_torus_side.png", 30.0, 20.0), ("grass_torus_top.png", 0.0, 70.0)] {
        let cam = gtex::render::camera::orbit(&fr, &b, az, el, None, 384, 384);
        let frame = gtex::render::render(&back, &cam, &Default::default());
        save(&frame, &a.out.join(name), BitDepth::Eight, Default::default())?;
        outln!("wrote {}", a.out.join(name).display());
    }
    Ok(())
}
