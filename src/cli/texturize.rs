use super::{print_json, Ctx};
use gtex::frame::Up;
use gtex::texturize::{self, Floaters, Size, TexturizeOptions, Thickness};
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
    /// Texels per side (H = W): auto (0.6 × √splats, a multiple of 8) or a number.
    #[arg(long, default_value = "auto")]
    res: Size,
    /// Number of layers N: auto (cells half as tall as wide, round(2 × thickness × res)) or a number.
    #[arg(long, default_value = "auto")]
    layers: Size,
    /// Structure thickness L: auto (1st–99.5th height percentile of the structure, floaters and
    /// haze left out) or a value in the capture's units.
    #[arg(long, default_value = "auto")]
    thickness: Thickness,
    /// Which way is up: auto, x, -x, y, -y, z, -z or X,Y,Z.
    #[arg(long, default_value = "auto")]
    up: Up,
    /// Texturize a capture of a curved object in the UV space of this mesh of it (.obj, .ply,
    /// .glb, .gltf; in the capture's coordinates, with UVs): each Gaussian goes through the
    /// inverse of the bake's mapping. Bake the result back with `--method repeat --charts keep`
    /// and the `bake_texel_size` the report gives.
    #[arg(long)]
    mesh: Option<PathBuf>,
    /// With --mesh: also write the largest square of texels inside one UV chart as a flat
    /// exemplar for synthesis (.gtex.exr).
    #[arg(long, requires = "mesh")]
    exemplar: Option<PathBuf>,
    /// Floaters (splats above the structure, cut off from it by empty height): drop or keep.
    #[arg(long, default_value = "drop")]
    floaters: Floaters,
    /// Size of the evaluation renders (pixels per side).
    #[arg(long, default_value_t = 256)]
    eval_size: u32,
    /// Skip the accuracy evaluation (no PSNR in the report).
    #[arg(long)]
    no_eval: bool,
    /// Write the evaluation renders (capture, texture and their difference ×4, per view) as PNGs
    /// into this folder.
    #[arg(long)]
    renders: Option<PathBuf>,
    /// The texture's appearance: sh (the capture's view-dependent colour) or phong (a relightable
    /// material per Gaussian — diffuse colour, specular intensity, glossiness, shading normal — and
    /// the capture's light, estimated from the SH radiance itself; JSON key "decomposition").
    #[arg(long, default_value = "sh", value_name = "sh|phong")]
    appearance: AppearanceArg,
    /// Half-float samples (lossy, ~half the size).
    #[arg(long)]
    half: bool,
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AppearanceArg {
    Sh,
    Phong,
}

pub fn run(ctx: &Ctx, a: Args) -> gtex::Result<()> {
    let (capture, r) = formats::read_splats(&a.capture)?;
    for w in &r.warnings {
        ctx.warn(&format!("{}: {w}", a.capture.display()));
    }
    let opt = TexturizeOptions { res: a.res, layers: a.layers, thickness: a.thickness, up: a.up, floaters: a.floaters };
    let t0 = std::time::Instant::now();
    let (mut t, mesh) = {
        let _p = ctx.progress("texturizing");
        match &a.mesh {
            Some(m) => {
                let (t, mesh) = gtex::pipeline::texturize_on_mesh(&capture, &a.capture, m, &opt)?;
                (t, Some(mesh))
            }
            None => (texturize::texturize(&capture, &opt).map_err(|m| Error::invalid(&a.capture, m))?, None),
        }
    };
    let ms = t0.elapsed().as_secs_f64() * 1e3;
    let decomposition = match a.appearance {
        AppearanceArg::Sh => None,
        AppearanceArg::Phong => {
            let _p = ctx.progress("decomposing into materials and light");
            let (phong, d) = texturize::decompose::decompose(&t.texture).map_err(|e| Error::texturize(&a.capture, e))?;
            let sh = std::mem::replace(&mut t.texture, phong);
            Some((sh, d))
        }
    };
    let rep = t.report.clone();
    let tex = &mut t.texture;
    tex.source = format!("gtex texturize {} --res {} --layers {}", a.capture.display(), rep.res, rep.layers);
    let precision = if a.half { gtex::formats::gtex_exr::Precision::F16 } else { Default::default() };
    // The exemplar is cut before anything is written, so a failure leaves no output.
    let exemplar = match (&a.exemplar, &mesh, &t.mesh) {
        (Some(path), Some(m), Some(map)) => {
            let (side, row, col) = texturize::curved::largest_chart_square(m, map, tex.width)
                .ok_or_else(|| Error::Usage(format!("{}: no UV chart covers a texel", a.mesh.as_deref().unwrap_or(path).display())))?;
            let ex = tex.crop(row, col, side).ok_or_else(|| Error::Usage("the chart square does not fit the texture".into()))?;
            Some((path.clone(), ex, [side, row, col]))
        }
        _ => None,
    };
    formats::write_texture(&a.output, tex, precision)?;
    if let Some((path, ex, _)) = &exemplar {
        formats::write_texture(path, ex, precision)?;
    }
    let mut psnr = serde_json::Map::new();
    let mut causes = serde_json::Map::new();
    let mut min = f64::INFINITY;
    let t1 = std::time::Instant::now();
    let scores = if a.no_eval {
        Vec::new()
    } else {
        let _p = ctx.progress("evaluating");
        texturize::evaluate(&t, a.eval_size)
    };
    for v in &scores {
        if let Some(dir) = &a.renders {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
            use gtex::formats::image::{save, BitDepth};
            save(&v.reference, &dir.join(format!("{}_capture.png", v.name)), BitDepth::Eight, Default::default())?;
            save(&v.texture, &dir.join(format!("{}_texture.png", v.name)), BitDepth::Eight, Default::default())?;
            save(&v.difference(), &dir.join(format!("{}_difference.png", v.name)), BitDepth::Eight, Default::default())?;
        }
        min = min.min(v.psnr);
        psnr.insert(v.name.clone(), json!(v.psnr));
        causes.insert(v.name.clone(), json!(v.causes));
    }
    let against_sh = match (&decomposition, a.no_eval) {
        (Some((sh, _)), false) => {
            let _p = ctx.progress("measuring the decomposition");
            Some(texturize::against_sh(sh, &scores))
        }
        _ => None,
    };
    let eval_ms = t1.elapsed().as_secs_f64() * 1e3;
    let bytes = std::fs::metadata(&a.output).map(|m| m.len()).unwrap_or(0);
    let mut v = serde_json::to_value(&rep).unwrap_or_default();
    if let Some(o) = v.as_object_mut() {
        o.insert("output".into(), json!(a.output.display().to_string()));
        o.insert("bytes".into(), json!(bytes));
        o.insert("ms".into(), json!(ms));
        if let Some(map) = &t.mesh {
            o.insert("mesh".into(), json!(map));
        }
        if let Some((_, d)) = &decomposition {
            let mut dj = json!(d);
            dj["gaussians_per_s"] = json!(d.gaussians as f64 / d.seconds.max(1e-9));
            if let Some(v) = &against_sh {
                dj["psnr_against_sh"] = json!(v.iter().map(|(k, p)| (k.clone(), json!(p))).collect::<serde_json::Map<_, _>>());
            }
            o.insert("decomposition".into(), dj);
        }
        o.insert("appearance".into(), json!(t.texture.appearance.name()));
        if let Some((path, _, [side, row, col])) = &exemplar {
            o.insert("exemplar".into(), json!({"output": path.display().to_string(), "side": side, "row": row, "column": col}));
        }
        if !a.no_eval {
            o.insert("psnr".into(), serde_json::Value::Object(psnr.clone()));
            o.insert("psnr_min".into(), json!(min));
            o.insert("limits".into(), serde_json::Value::Object(causes.clone()));
            o.insert("eval_ms".into(), json!(eval_ms));
        }
    }
    if a.json {
        print_json(&v);
    } else if !ctx.quiet {
        eprintln!(
            "wrote {} ({}×{}×{} texels, {} occupied; region {:.4} wide, thickness {:.4}; split {}, merged {}, clamped offsets {}, clamped scales {}, dropped {}; floaters {} {}, haze {})",
            a.output.display(),
            rep.layers,
            rep.res,
            rep.res,
            rep.occupied_texels,
            rep.region_size,
            rep.thickness_world,
            rep.split,
            rep.merged,
            rep.clamped_offsets,
            rep.clamped_scales,
            rep.dropped_outside_region + rep.dropped_transparent,
            rep.floaters,
            if rep.floaters_dropped { "dropped" } else { "kept" },
            rep.haze
        );
        if let Some(map) = &t.mesh {
            eprintln!(
                "mapped through the mesh: {} Gaussians off it (farther than {:.4}), mean height {:.4}; bake back 1:1 with --method repeat --charts keep --texel-size {:.6}",
                map.far, map.far_limit, map.mean_height, map.bake_texel_size
            );
        }
        if let Some((_, d)) = &decomposition {
            let dir = d
                .light_direction
                .map(|v| format!("towards ({:.2}, {:.2}, {:.2})", v[0], v[1], v[2]))
                .unwrap_or_else(|| "without a direction".into());
            eprintln!(
                "decomposed {} Gaussians into Phong materials in {:.2} s: capture light {dir}, residual {:.1} % of the radiance, {} diffuse colours at the cap, mean ks {:.3}",
                d.gaussians,
                d.seconds,
                100.0 * d.relative_residual,
                d.kd_clamped,
                d.mean_ks
            );
            if let Some(v) = &against_sh {
                let list: Vec<String> = v.iter().map(|(k, p)| format!("{k} {p:.2}")).collect();
                eprintln!("PSNR of the relit texture against the SH texture (dB): {}", list.join(", "));
            }
        }
        if !a.no_eval {
            let list: Vec<String> = psnr.iter().map(|(k, v)| format!("{k} {:.2}", v.as_f64().unwrap_or(0.0))).collect();
            eprintln!("PSNR against the capture (dB): {}", list.join(", "));
            // The cause that costs most, per view: the lowest of its PSNRs.
            for (view, c) in &causes {
                let worst = ["scale_limit", "placement", "floaters", "crop"]
                    .iter()
                    .filter_map(|k| c[*k].as_f64().map(|v| (*k, v)))
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((k, v)) = worst {
                    eprintln!("  {view}: limited most by {k} ({v:.1} dB on its own)");
                }
            }
        }
    }
    Ok(())
}
