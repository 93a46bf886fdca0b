use super::{print_json, Ctx};
use gtex::frame::Up;
use gtex::texturize::{self, Size, TexturizeOptions, Thickness};
use gtex::{formats, Error};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// A capture of a surface patch (.ply, .compressed.ply, .spz, .glb, .gltf).
    capture: PathBuf,
    /// The texture to write (.gtex.exr).
    #[arg(short, long)]
    output: PathBuf,
    /// Texels per side (H = W): auto (the largest at which 98 % of the splats fit the scale
    /// limit 3/res) or a number.
    #[arg(long, default_value = "auto")]
    res: Size,
    /// Number of layers N: auto (cubic texel cells, round(thickness × res)) or a number.
    #[arg(long, default_value = "auto")]
    layers: Size,
    /// Structure thickness L: auto (1st–99th height percentile) or a value in the capture's units.
    #[arg(long, default_value = "auto")]
    thickness: Thickness,
    /// Which way is up: auto, x, -x, y, -y, z, -z or X,Y,Z.
    #[arg(long, default_value = "auto")]
    up: Up,
    /// Size of the evaluation renders (pixels per side).
    #[arg(long, default_value_t = 256)]
    eval_size: u32,
    /// Skip the accuracy evaluation (no PSNR in the report).
    #[arg(long)]
    no_eval: bool,
    /// Write the evaluation renders (capture and texture, per view) as PNGs into this folder.
    #[arg(long)]
    renders: Option<PathBuf>,
    /// Half-float samples (lossy, ~half the size).
    #[arg(long)]
    half: bool,
    #[arg(long)]
    json: bool,
}

pub fn run(ctx: &Ctx, a: Args) -> gtex::Result<()> {
    let (capture, r) = formats::read_splats(&a.capture)?;
    for w in &r.warnings {
        ctx.warn(&format!("{}: {w}", a.capture.display()));
    }
    let opt = TexturizeOptions { res: a.res, layers: a.layers, thickness: a.thickness, up: a.up };
    let t0 = std::time::Instant::now();
    let (mut tex, rep, tf) = {
        let _p = ctx.progress("texturizing");
        texturize::texturize(&capture, &opt).map_err(|m| Error::invalid(&a.capture, m))?
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    tex.source = format!("gtex texturize {} --res {} --layers {}", a.capture.display(), rep.res, rep.layers);
    let precision = if a.half { gtex::formats::gtex_exr::Precision::F16 } else { Default::default() };
    formats::write_texture(&a.output, &tex, precision)?;
    let mut psnr = serde_json::Map::new();
    let mut min = f64::INFINITY;
    if !a.no_eval {
        let _p = ctx.progress("evaluating");
        for (name, p, reference, ours) in texturize::evaluate(&capture, &tf, &tex, a.eval_size) {
            if let Some(dir) = &a.renders {
                std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
                use gtex::formats::image::{save, BitDepth};
                save(&reference, &dir.join(format!("{name}_capture.png")), BitDepth::Eight, Default::default())?;
                save(&ours, &dir.join(format!("{name}_texture.png")), BitDepth::Eight, Default::default())?;
            }
            min = min.min(p);
            psnr.insert(name, json!(p));
        }
    }
    let bytes = std::fs::metadata(&a.output).map(|m| m.len()).unwrap_or(0);
    let mut v = serde_json::to_value(&rep).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert("output".into(), json!(a.output.display().to_string()));
        o.insert("bytes".into(), json!(bytes));
        o.insert("ms".into(), json!(ms));
        if !a.no_eval {
            o.insert("psnr".into(), serde_json::Value::Object(psnr.clone()));
            o.insert("psnr_min".into(), json!(min));
        }
    }
    if a.json {
        print_json(&v);
    } else if !ctx.quiet {
        eprintln!(
            "wrote {} ({}×{}×{} texels, {} occupied; region {:.4} wide, thickness {:.4}; merged {}, clamped offsets {}, clamped scales {}, dropped {})",
            a.output.display(),
            rep.layers,
            rep.res,
            rep.res,
            rep.occupied_texels,
            rep.region_size,
            rep.thickness_world,
            rep.merged,
            rep.clamped_offsets,
            rep.clamped_scales,
            rep.dropped_outside_region + rep.dropped_transparent
        );
        if !a.no_eval {
            let list: Vec<String> = psnr.iter().map(|(k, v)| format!("{k} {:.2}", v.as_f64().unwrap_or(0.0))).collect();
            eprintln!("PSNR against the capture (dB): {}", list.join(", "));
        }
    }
    Ok(())
}
