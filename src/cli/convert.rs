use super::{print_json, Ctx};
use gtex::formats::gtex_exr::Precision;
use gtex::formats::{self, gltf::Axes, Asset, SplatOutput, WriteOptions};
use gtex::{Error, ShPolicy};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Input: .ply, .compressed.ply, .spz, .glb, .gltf or .gtex.exr.
    input: PathBuf,
    /// Output, by extension: .ply (INRIA 3DGS PLY), .spz (SPZ, lossy: 8 bits, higher SH bands fewer), .glb or .gltf (KHR_gaussian_splatting,
    /// float), .gtex.exr (textures only).
    output: PathBuf,
    /// SPZ version to write (2, 3 or 4; .spz only): 2 and 3 are one gzip stream, 4 ZSTD streams (smaller; newer
    /// readers only) [default: 3].
    #[arg(long)]
    spz_version: Option<u32>,
    /// Bits kept of each higher SH coefficient in SPZ (.spz outputs or --compress spz): B, or B1,B2 for degree 1 and
    /// degrees 2–3 (1 to 8; fewer bits, smaller files) [default: 5,4, the SPZ library's].
    #[arg(long, value_name = "B1,B2")]
    spz_sh_bits: Option<gtex::formats::spz::ShBits>,
    /// SH degree to write: 0..3 (higher bands dropped), keep (every band), or auto (drop bands holding < 1e-4 of the
    /// energy); splat outputs only [default: 3].
    #[arg(long)]
    sh_degree: Option<ShPolicy>,
    /// Keep at most N splats (N ≥ 1): a deterministic, evenly spaced subset (splat ⌊k·n/N⌋ for k = 0..N), in file
    /// order; splat outputs only.
    #[arg(long)]
    max_splats: Option<usize>,
    /// glTF outputs: frame conversion (as-is, or rdf-to-gltf for right-down-forward captures → glTF's +Y up).
    #[arg(long)]
    axes: Option<Axes>,
    /// glTF outputs: KHR_mesh_quantization where KHR_gaussian_splatting allows it (lossy): positions as normalized
    /// 16-bit integers over the bounding cube (dequantized by the splat node's transform), scales, rotations,
    /// opacities and COLOR_0 as normalized 16-bit integers; SH coefficients stay float (the extension allows no
    /// other type). 0.67× the float GLB at SH degree 0, 0.86× at 2, 0.91× at 3.
    #[arg(long)]
    quantize: bool,
    /// spz: the splats as an SPZ payload inside the glTF (KHR_gaussian_splatting_compression_spz_2, listed in
    /// extensionsRequired; lossy as SPZ is: positions to 1/4096, the rest to 8 bits); none: accessors.
    #[arg(long, value_name = "none|spz")]
    compress: Option<gtex::formats::gltf::Compression>,
    /// glTF outputs: the most compact encoding (float, quantized or SPZ, at any SH degree up to the input's) whose
    /// renders stay at least DB dB PSNR from the float export's on four views (top and three 30° obliques, 256²);
    /// reports the choice and every encoding measured (JSON key "encoding").
    #[arg(long, value_name = "DB", conflicts_with_all = ["quantize", "compress", "sh_degree", "spz_sh_bits"])]
    max_loss_db: Option<f64>,
    /// Splat outputs, for viewers that clamp each splat's colour to [0, 1] (three.js, Babylon.js): splats brighter
    /// than 1 get their radiance scaled into [0, 1] and their opacity raised to keep their light; reports how many
    /// and three.js's render against the reference before and after (JSON key "viewer_safe").
    #[arg(long)]
    viewer_safe: bool,
    /// .gtex.exr outputs: half-float samples (lossy, ~half the size).
    #[arg(long)]
    half: bool,
    /// Splat outputs of a relightable texture (or of splats with Phong columns): write their
    /// shading under this light (as for `gtex render --light`) as SH radiance, fitted to degree 3
    /// (then `--sh-degree`); the Phong columns travel along in a PLY. Without it a texture's
    /// splats carry its own light's shading.
    #[arg(long)]
    light: Option<gtex::core::shading::LightSpec>,
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(ctx: &Ctx, a: Args) -> gtex::Result<()> {
    let out_name = a.output.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let texture_out = out_name.ends_with(".exr");
    // Options that do not apply to the output are refused, not ignored.
    let refuse = |flags: &[(&str, bool)], kind: &str| -> gtex::Result<()> {
        match flags.iter().find(|(_, given)| *given) {
            Some((flag, _)) => Err(Error::Usage(format!("{flag} does not apply to {kind} outputs ({})", a.output.display()))),
            None => Ok(()),
        }
    };
    let kind = if texture_out {
        refuse(
            &[
                ("--spz-version", a.spz_version.is_some()),
                ("--spz-sh-bits", a.spz_sh_bits.is_some()),
                ("--sh-degree", a.sh_degree.is_some()),
                ("--max-splats", a.max_splats.is_some()),
                ("--axes", a.axes.is_some()),
                ("--quantize", a.quantize),
                ("--compress", a.compress.is_some()),
                ("--max-loss-db", a.max_loss_db.is_some()),
                ("--light", a.light.is_some()),
                ("--viewer-safe", a.viewer_safe),
            ],
            ".gtex.exr",
        )?;
        None
    } else {
        let kind = SplatOutput::from_path(&a.output)?;
        let gltf = matches!(kind, SplatOutput::Glb | SplatOutput::Gltf);
        refuse(&[("--half", a.half)], "splat")?;
        if !gltf {
            refuse(
                &[
                    ("--axes", a.axes.is_some()),
                    ("--quantize", a.quantize),
                    ("--compress", a.compress.is_some()),
                    ("--max-loss-db", a.max_loss_db.is_some()),
                ],
                "non-glTF",
            )?;
        }
        if kind != SplatOutput::Spz {
            refuse(&[("--spz-version", a.spz_version.is_some())], "non-SPZ")?;
            if a.compress != Some(gtex::formats::gltf::Compression::Spz) {
                refuse(&[("--spz-sh-bits", a.spz_sh_bits.is_some())], "non-SPZ (without --compress spz)")?;
            }
        }
        if a.max_splats == Some(0) {
            return Err(Error::Usage("--max-splats must be at least 1".into()));
        }
        Some(kind)
    };
    let _p = ctx.progress(&format!("converting {}", a.input.display()));
    let asset = formats::read(&a.input)?;
    let format_in = match &asset {
        Asset::Splats(_, r) => serde_json::to_value(r.format).unwrap_or_default(),
        Asset::Texture(_) => json!("gtex_exr"),
    };
    let mut encoding = None;
    let mut viewer_safe = None;
    let count = match kind {
        None => {
            let Asset::Texture(t) = &asset else {
                return Err(Error::unsupported(&a.output, "only a texture can be written as .gtex.exr (texturize a capture instead)"));
            };
            formats::write_texture(&a.output, t, if a.half { Precision::F16 } else { Precision::F32 })?;
            t.texel_count()
        }
        Some(_) => {
            let (mut splats, own) = match asset {
                Asset::Splats(s, r) => {
                    for w in &r.warnings {
                        ctx.warn(&format!("{}: {w}", a.input.display()));
                    }
                    (s, None)
                }
                Asset::Texture(t) => (t.to_splats(), t.appearance.light().cloned()),
            };
            if a.light.is_some() {
                if let Some(light) = gtex::pipeline::light_for(&splats, own.as_ref(), &a.input, a.light.as_ref())? {
                    gtex::pipeline::relight_splats(&mut splats, &light, 3);
                }
            }
            let mut splats = match a.max_splats {
                Some(m) => splats.subsample(m),
                None => splats,
            };
            if a.viewer_safe {
                let _p = ctx.progress("making colours viewer-safe");
                let (safe, r) = gtex::pipeline::viewer_safe::viewer_safe(&splats, gtex::pipeline::viewer_safe::MEASURE_SIZE);
                splats = safe;
                if !a.json && !ctx.quiet {
                    eprintln!("{}", r.summary());
                }
                viewer_safe = Some(r);
            }
            let mut opt = WriteOptions {
                sh: a.sh_degree.unwrap_or(ShPolicy::Exactly(3)),
                spz: formats::spz::SpzOptions { version: a.spz_version.unwrap_or(3), sh_bits: a.spz_sh_bits.unwrap_or_default() },
                axes: a.axes.unwrap_or_default(),
                quantize: a.quantize,
                compress: a.compress.unwrap_or_default(),
            };
            if let Some(db) = a.max_loss_db {
                let _p = ctx.progress("measuring encodings");
                let c = gtex::pipeline::encoding::choose_encoding(&splats, db, 256)?;
                let e = c.options();
                (opt.sh, opt.quantize, opt.compress, opt.spz.sh_bits) = (e.sh, e.quantize, e.compress, e.spz_sh_bits);
                if !a.json && !ctx.quiet {
                    eprintln!("{}", c.summary());
                }
                encoding = Some(c);
            }
            let r = formats::write_splats(&a.output, &splats, &opt)?;
            if r.clamped_scales > 0 {
                ctx.warn(&format!(
                    "--quantize: {} splats larger than half the scene's bounding cube were written at that size",
                    r.clamped_scales
                ));
            }
            if r.sh_degree < splats.sh.degree && r.dropped_sh_energy > 0.0 {
                ctx.warn(&format!("SH degree {} → {} dropped {:.2e} of the SH energy", splats.sh.degree, r.sh_degree, r.dropped_sh_energy));
            }
            splats.len()
        }
    };
    if a.json {
        print_json(&json!({
            "input": a.input.display().to_string(),
            "output": a.output.display().to_string(),
            "format_in": format_in,
            "count": count,
            "bytes": std::fs::metadata(&a.output).map(|m| m.len()).unwrap_or(0),
            "encoding": encoding,
            "viewer_safe": viewer_safe,
        }));
    } else if !ctx.quiet {
        eprintln!("wrote {} ({count} {})", a.output.display(), if texture_out { "texels" } else { "splats" });
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct ImportArgs {
    /// The texture-space PLY (point_cloud/iteration_N/point_cloud.ply of stages 2–3).
    ply: PathBuf,
    /// Its light.npy ((1, 16) grey SH; the first 9 coefficients are used).
    #[arg(long)]
    light: PathBuf,
    /// The decoder's parameters, 2,048 values (tiny-cuda-nn layout: W0 32×16, W1 32×32, W2 16×32, row-major): the
    /// reference code's decoder_params.pth itself (read without PyTorch; its pickle is parsed, never run), a
    /// .safetensors (for either: its only tensor, or the one named `params`; F32, F16, BF16 or F64) or a .npy.
    #[arg(long)]
    decoder: PathBuf,
    /// The texture to write (.gtex.exr).
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long)]
    json: bool,
}

pub fn import_reference(ctx: &Ctx, a: ImportArgs) -> gtex::Result<()> {
    let (mut t, clamped) = gtex::pipeline::read_reference(&a.ply, &a.light, &a.decoder)?;
    t.source = format!("gtex import-reference {}", a.ply.display());
    formats::write_texture(&a.output, &t, Precision::F32)?;
    let occupied = t.opacities.iter().filter(|&&o| o > 0.0).count();
    if a.json {
        print_json(&json!({
            "output": a.output.display().to_string(),
            "layers": t.layers,
            "res": t.width,
            "occupied_texels": occupied,
            "clamped": clamped,
            "appearance": t.appearance.name(),
        }));
    } else if !ctx.quiet {
        eprintln!(
            "wrote {} ({}×{}×{} texels, {occupied} occupied, {clamped} clamped into their texel; latent appearance)",
            a.output.display(),
            t.layers,
            t.width,
            t.width
        );
    }
    Ok(())
}
