use super::Ctx;
use gtex::io;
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
    io::write_splats(&dir.join(PATCH), &gtex::samples::grass_patch(1, 800, 0.1))?;
    io::write_texture(&dir.join(TEXTURE), &gtex::samples::grass_texture(1, 64), Default::default())
}

pub fn run(ctx: &Ctx, a: Args) -> anyhow::Result<()> {
    if !a.samples.join(PATCH).exists() || !a.samples.join(TEXTURE).exists() {
        if !ctx.quiet {
            eprintln!("generating samples in {}", a.samples.display());
        }
        write_samples(&a.samples)?;
    }
    std::fs::create_dir_all(&a.out).map_err(|e| gtex::Error::io(&a.out, e))?;
    for name in [PATCH, TEXTURE] {
        let path = a.samples.join(name);
        let asset = io::read(&path)?;
        println!("── {name}");
        let v = super::info::describe(&path, &asset);
        println!("{}", serde_json::to_string_pretty(&v).unwrap_or_default());
        let out = a.out.join(name.replace(".gtex.exr", "_patch.ply"));
        let splats = match asset {
            io::Asset::Splats(s, _) => s,
            io::Asset::Texture(t) => t.to_splats(),
        };
        io::write_splats(&out, &splats)?;
        if !ctx.quiet {
            println!("wrote {} ({} splats)", out.display(), splats.len());
        }
    }
    Ok(())
}
