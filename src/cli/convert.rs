use super::{print_json, Ctx};
use gtex::io::{self, Asset};
use gtex::texture::exr::Precision;
use gtex::Error;
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Input: .ply, .compressed.ply, .spz or .gtex.exr.
    input: PathBuf,
    /// Output, by extension: .ply (INRIA 3DGS PLY), .spz (SPZ v3, lossy 8-bit), .glb (KHR_gaussian_splatting, float), .gtex.exr (textures only).
    output: PathBuf,
    /// SPZ version to write (2, 3 or 4).
    #[arg(long, default_value_t = 3)]
    spz_version: u32,
    /// SH degree to write: 0..3 (higher bands dropped, for every splat output), or for GLB also auto (drop
    /// bands holding < 1e-4 of the energy).
    #[arg(long, default_value = "3")]
    sh_degree: String,
    /// Keep at most N splats: a deterministic, evenly spaced subset (splat ⌊k·n/N⌋ for k = 0..N), in file order.
    #[arg(long)]
    max_splats: Option<usize>,
    /// GLB: frame conversion (as-is, or rdf-to-gltf for right-down-forward captures → glTF's +Y up).
    #[arg(long, value_enum, default_value_t = gtex::export::gltf::Axes::AsIs)]
    axes: gtex::export::gltf::Axes,
    /// GLB: rotation as normalized 16-bit integers and opacity as normalized 16-bit (lossy).
    #[arg(long)]
    quantize: bool,
    /// Write textures with half-float samples (lossy, ~half the size).
    #[arg(long)]
    half: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(ctx: &Ctx, a: Args) -> anyhow::Result<()> {
    let _p = ctx.progress(&format!("converting {}", a.input.display()));
    let asset = io::read(&a.input)?;
    let out_name = a.output.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let format_in = match &asset {
        Asset::Splats(_, r) => serde_json::to_value(r.format).unwrap_or_default(),
        Asset::Texture(_) => json!("gtex_exr"),
    };
    let count = if out_name.ends_with(".exr") {
        let Asset::Texture(t) = &asset else {
            return Err(Error::unsupported(&a.output, "only a texture can be written as .gtex.exr (texturize a capture instead)").into());
        };
        io::write_texture(&a.output, t, if a.half { Precision::F16 } else { Precision::F32 })?;
        t.texel_count()
    } else {
        let splats = match asset {
            Asset::Splats(s, r) => {
                for w in &r.warnings {
                    ctx.warn(&format!("{}: {w}", a.input.display()));
                }
                s
            }
            Asset::Texture(t) => t.to_splats(),
        };
        let splats = match a.max_splats {
            Some(m) if m < splats.len() => {
                let n = splats.len();
                let idx: Vec<usize> = (0..m).map(|k| k * n / m).collect();
                gtex::texturize::select(&splats, &idx)
            }
            _ => splats,
        };
        let sh_degree = match a.sh_degree.as_str() {
            "auto" => None,
            d => {
                Some(d.parse::<u8>().ok().filter(|&d| d <= 3).ok_or_else(|| Error::Usage(format!("--sh-degree '{d}': use auto or 0..3")))?)
            }
        };
        let is_glb = out_name.ends_with(".glb");
        // The GLB exporter drops bands itself (and reports the energy it dropped); other outputs
        // take an explicit degree here ("auto" applies to GLB only).
        let mut splats = splats;
        if let (Some(d), false) = (sh_degree, is_glb) {
            splats.sh.truncate(d);
        }
        if out_name.ends_with(".spz") {
            let bytes = io::spz::encode(&splats, a.spz_version).map_err(|m| Error::invalid(&a.output, m))?;
            io::write_atomic(&a.output, |f| std::io::Write::write_all(f, &bytes).map_err(|e| Error::io(&a.output, e)))?;
        } else if is_glb {
            let opt = gtex::export::gltf::ExportOptions { axes: a.axes, sh_degree, texture: None, quantize: a.quantize };
            let r = io::write_glb(&a.output, &splats, None, &opt)?;
            if r.sh_degree < splats.sh.degree {
                ctx.warn(&format!("SH degree {} → {} dropped {:.2e} of the SH energy", splats.sh.degree, r.sh_degree, r.dropped_sh_energy));
            }
        } else {
            io::write_splats(&a.output, &splats)?;
        }
        splats.len()
    };
    if a.json {
        print_json(&json!({
            "input": a.input.display().to_string(),
            "output": a.output.display().to_string(),
            "format_in": format_in,
            "count": count,
            "bytes": std::fs::metadata(&a.output).map(|m| m.len()).unwrap_or(0),
        }));
    } else if !ctx.quiet {
        eprintln!("wrote {} ({count} {})", a.output.display(), if out_name.ends_with(".exr") { "texels" } else { "splats" });
    }
    Ok(())
}
