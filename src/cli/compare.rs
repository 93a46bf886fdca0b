use super::{print_json, Ctx};
use gtex::formats::image as img;
use gtex::render::compare;
use gtex::Error;
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Reference image (.png or .exr).
    a: PathBuf,
    /// Test image (.png or .exr), same size.
    b: PathBuf,
    /// Write the FLIP error map as a heat map PNG.
    #[arg(long)]
    diff: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub fn run(_ctx: &Ctx, a: Args) -> gtex::Result<()> {
    let (x, y) = (img::load(&a.a)?, img::load(&a.b)?);
    let (scores, map) = compare::compare(&x, &y).map_err(|m| Error::invalid(&a.b, m))?;
    if let Some(d) = &a.diff {
        let heat = compare::heat_map(&map);
        let frame = gtex::render::Frame {
            width: x.width,
            height: x.height,
            rgb: heat.chunks_exact(3).map(|c| [c[0], c[1], c[2]].map(|v| v as f32 / 255.0)).collect(),
            alpha: vec![1.0; x.width * x.height],
            depth: vec![0.0; x.width * x.height],
        };
        img::save(&frame, d, img::BitDepth::Eight, Default::default())?;
    }
    if a.json {
        print_json(&json!({ "psnr": scores.psnr, "ssim": scores.ssim, "flip": scores.flip }));
    } else {
        outln!("PSNR {:.2} dB   SSIM {:.4}   FLIP {:.4}", scores.psnr, scores.ssim, scores.flip);
    }
    Ok(())
}
