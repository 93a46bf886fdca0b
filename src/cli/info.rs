use super::{print_json, Ctx};
use gtex::formats::{self, Asset};
use serde_json::json;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// A capture (.ply, .compressed.ply, .spz, .glb, .gltf) or texture (.gtex.exr).
    file: PathBuf,
    /// Print one JSON object on stdout instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(ctx: &Ctx, a: Args) -> gtex::Result<()> {
    let asset = {
        let _p = ctx.progress(&format!("reading {}", a.file.display()));
        formats::read(&a.file)?
    };
    let v = describe(&a.file, &asset);
    if let Asset::Splats(_, r) = &asset {
        for w in &r.warnings {
            ctx.warn(&format!("{}: {w}", a.file.display()));
        }
    }
    if a.json {
        print_json(&v);
    } else {
        print_text(&v);
    }
    Ok(())
}

/// The `gtex info --json` object. Keys: `kind` (`splats` | `texture`), `format`, `count`,
/// `sh_degree`, `bbox_min`, `bbox_max`, opacity and scale ranges; textures add `layers`,
/// `height`, `width`, `thickness`, `occupied`, `violations`.
pub fn describe(path: &std::path::Path, asset: &Asset) -> serde_json::Value {
    match asset {
        Asset::Splats(s, r) => {
            let st = s.stats();
            json!({
                "file": path.display().to_string(),
                "kind": "splats",
                "format": r.format,
                "version": r.version,
                "count": st.count,
                "sh_degree": st.sh_degree,
                "bbox_min": st.bbox_min,
                "bbox_max": st.bbox_max,
                "opacity_min": st.opacity_min,
                "opacity_max": st.opacity_max,
                "opacity_mean": st.opacity_mean,
                "scale_min": st.scale_min,
                "scale_max": st.scale_max,
                "scale_median": st.scale_median,
                "has_normals": s.normals.is_some(),
                "extra_columns": st.extra_columns,
                "first_splat": first_splat(s),
                "clamped_opacity": r.clamped_opacity,
                "normalized_rotations": r.normalized_rotations,
                "warnings": r.warnings,
            })
        }
        Asset::Texture(t) => {
            let splats = t.to_splats();
            let st = splats.stats();
            let found = gtex::synth::structure::of_texture(t);
            let structure = json!({
                "peaks": found.peaks.iter().map(|p| json!({"bin": p.bin, "share": p.share})).collect::<Vec<_>>(),
                "in_phase_offsets": found.allowed_count(),
            });
            let (violations, error) = match t.validate() {
                Ok(v) => (serde_json::to_value(v).unwrap_or_default(), None),
                Err(e) => (serde_json::Value::Null, Some(e.to_string())),
            };
            json!({
                "file": path.display().to_string(),
                "kind": "texture",
                "format": "gtex_exr",
                "count": t.texel_count(),
                "occupied": splats.len(),
                "layers": t.layers,
                "height": t.height,
                "width": t.width,
                "thickness": t.thickness,
                "sh_degree": t.appearance.sh_degree(),
                "appearance": t.appearance.name(),
                "light": t.appearance.light().map(|l| json!({
                    "sh_degree": l.degree,
                    "coeffs": l.coeffs,
                    "direction": gtex::core::shading::main_direction(l).map(|d| d.to_array()),
                })),
                "bbox_min": st.bbox_min,
                "bbox_max": st.bbox_max,
                "opacity_min": st.opacity_min,
                "opacity_max": st.opacity_max,
                "scale_min": st.scale_min,
                "scale_max": st.scale_max,
                "scale_limit": t.scale_limit(),
                "structure": structure,
                "violations": violations,
                "invalid": error,
                "source": t.source,
            })
        }
    }
}

/// The first splat, for cross-checks by other readers: its parameters, its 3-D covariance
/// (upper triangle xx, xy, xz, yy, yz, zz: R·diag(s²)·Rᵀ) and its DC colour as RGBA bytes.
fn first_splat(s: &gtex::Splats) -> serde_json::Value {
    if s.is_empty() {
        return serde_json::Value::Null;
    }
    let c = gtex::core::splats::covariance(s.rotations[0], s.scales[0]);
    let dc = s.sh.of(0)[0];
    let byte = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round();
    json!({
        "position": s.positions[0].to_array(),
        "scale": s.scales[0].to_array(),
        "rotation_xyzw": s.rotations[0].to_array(),
        "opacity": s.opacities[0],
        "covariance": [c.x_axis.x, c.y_axis.x, c.z_axis.x, c.y_axis.y, c.z_axis.y, c.z_axis.z],
        "color_rgba8": [byte(gtex::core::convention::dc_to_color(dc[0])), byte(gtex::core::convention::dc_to_color(dc[1])), byte(gtex::core::convention::dc_to_color(dc[2])), byte(s.opacities[0] as f32)],
    })
}

fn print_text(v: &serde_json::Value) {
    let f = |k: &str| v.get(k).cloned().unwrap_or_default();
    let arr = |k: &str| -> String {
        f(k).as_array()
            .map(|a| a.iter().map(|x| format!("{:.6}", x.as_f64().unwrap_or(0.0))).collect::<Vec<_>>().join(", "))
            .unwrap_or_default()
    };
    outln!("{}", f("file").as_str().unwrap_or(""));
    if f("kind") == "texture" {
        outln!("  kind       texture, {} layers × {} × {} texels, thickness {}", f("layers"), f("height"), f("width"), f("thickness"));
        outln!("  texels     {} ({} occupied)", f("count"), f("occupied"));
        outln!("  appearance {} (SH degree {})", f("appearance").as_str().unwrap_or(""), f("sh_degree"));
        match v.get("violations") {
            Some(viol) if !viol.is_null() => outln!(
                "  invariants offset outside cube {}, scale over {} {}, non-finite {}, non-unit rotation {}, opacity out of range {}",
                viol["offset_outside_cube"],
                f("scale_limit"),
                viol["scale_over_limit"],
                viol["non_finite"],
                viol["non_unit_rotation"],
                viol["opacity_out_of_range"]
            ),
            _ => outln!("  invariants not checkable: {}", f("invalid")),
        }
        let st = f("structure");
        match st["peaks"].as_array().filter(|p| !p.is_empty()) {
            Some(peaks) => outln!(
                "  structure  periodic: {} spectral peaks (strongest at bin {}), {} offsets in phase",
                peaks.len(),
                peaks[0]["bin"],
                st["in_phase_offsets"]
            ),
            None => outln!("  structure  none periodic (stochastic)"),
        }
    } else {
        let version = f("version");
        let vs = if version.is_null() { String::new() } else { format!(" v{version}") };
        outln!("  kind       splats ({}{vs})", f("format").as_str().unwrap_or(""));
        outln!("  count      {}", f("count"));
        outln!("  SH degree  {}", f("sh_degree"));
    }
    outln!("  bbox min   {}", arr("bbox_min"));
    outln!("  bbox max   {}", arr("bbox_max"));
    outln!("  opacity    {:.4} … {:.4}", f("opacity_min").as_f64().unwrap_or(0.0), f("opacity_max").as_f64().unwrap_or(0.0));
    outln!("  scale      {:.3e} … {:.3e}", f("scale_min").as_f64().unwrap_or(0.0), f("scale_max").as_f64().unwrap_or(0.0));
    if let Some(ex) = v.get("extra_columns").and_then(|e| e.as_array()).filter(|e| !e.is_empty()) {
        outln!("  extra      {}", ex.iter().filter_map(|x| x.as_str()).collect::<Vec<_>>().join(" "));
    }
}
