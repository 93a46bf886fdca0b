//! `gtex diff` and `gtex validate`: checks for other projects' CI (round trips and file rules).

use super::{print_json, print_line, Ctx};
use gtex::pipeline::diff::{self, DiffLimits, DiffOptions};
use gtex::{formats, Error};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DiffArgs {
    /// The reference: any splat file gtex reads (or a .gtex.exr's patch).
    a: PathBuf,
    /// The file compared against it.
    b: PathBuf,
    /// Match each splat of A to the nearest splat of B by position (for tools that reorder).
    #[arg(long)]
    unordered: bool,
    /// Fail below this render PSNR (dB) on any view.
    #[arg(long, value_name = "DB")]
    min_psnr: Option<f64>,
    /// Fail when a matched mean moved further than this (A's units).
    #[arg(long, value_name = "D")]
    max_position_error: Option<f64>,
    /// Fail when a covariance differs by more than this, relative (Frobenius).
    #[arg(long, value_name = "R")]
    max_covariance_error: Option<f64>,
    /// Fail when an opacity differs by more than this.
    #[arg(long, value_name = "E")]
    max_opacity_error: Option<f64>,
    /// Fail when a DC colour channel differs by more than this.
    #[arg(long, value_name = "E")]
    max_color_error: Option<f64>,
    /// Fail when a higher SH coefficient differs by more than this.
    #[arg(long, value_name = "E")]
    max_sh_error: Option<f64>,
    /// Do not fail when the counts differ (matching by order compares the common prefix).
    #[arg(long)]
    allow_count_mismatch: bool,
    /// Side of the renders compared, in pixels (0: no renders).
    #[arg(long, default_value_t = 256, value_name = "PIXELS")]
    render_size: u32,
    #[arg(long)]
    json: bool,
}

fn splats_of(path: &std::path::Path) -> gtex::Result<gtex::Splats> {
    Ok(match formats::read(path)? {
        formats::Asset::Splats(s, _) => s,
        formats::Asset::Texture(t) => t.to_splats(),
    })
}

pub fn diff_cmd(ctx: &Ctx, a: DiffArgs) -> gtex::Result<()> {
    let (sa, sb) = (splats_of(&a.a)?, splats_of(&a.b)?);
    let d = {
        let _p = ctx.progress("comparing");
        diff::diff(&sa, &sb, &DiffOptions { unordered: a.unordered, render_size: a.render_size })
    };
    let limits = DiffLimits {
        min_psnr: a.min_psnr,
        max_position_error: a.max_position_error,
        max_covariance_error: a.max_covariance_error,
        max_opacity_error: a.max_opacity_error,
        max_color_error: a.max_color_error,
        max_sh_error: a.max_sh_error,
        allow_count_mismatch: a.allow_count_mismatch,
    };
    let failures = d.failures(&limits);
    if a.json {
        let mut v = serde_json::to_value(&d).unwrap_or_default();
        if let Some(o) = v.as_object_mut() {
            o.insert("a".into(), a.a.display().to_string().into());
            o.insert("b".into(), a.b.display().to_string().into());
            o.insert("failures".into(), serde_json::json!(failures));
            o.insert("pass".into(), failures.is_empty().into());
        }
        print_json(&v);
    } else {
        let e = |x: diff::Errors| format!("max {:.3e} rms {:.3e}", x.max, x.rms);
        print_line(&format!("splats: {} against {} ({} matched by {})", d.count_b, d.count_a, d.matched, d.matching));
        print_line(&format!("position: {}", e(d.position)));
        print_line(&format!("covariance: {}", e(d.covariance)));
        print_line(&format!("opacity: {}", e(d.opacity)));
        print_line(&format!("color: {}", e(d.color)));
        if let Some(s) = d.sh {
            print_line(&format!("sh: {} (degrees {} and {})", e(s), d.sh_degree_a, d.sh_degree_b));
        }
        if !d.psnr.is_empty() {
            let views: Vec<String> = d.views.iter().zip(&d.psnr).map(|(v, p)| format!("{v} {p:.2}")).collect();
            print_line(&format!("render psnr (dB): {}", views.join(", ")));
        }
    }
    if !failures.is_empty() {
        return Err(Error::Usage(format!("{} differs from {}: {}", a.b.display(), a.a.display(), failures.join("; "))));
    }
    Ok(())
}

#[derive(clap::Args)]
pub struct ValidateArgs {
    /// A splat glTF (.glb or .gltf).
    file: PathBuf,
    #[arg(long)]
    json: bool,
}

pub fn validate_cmd(ctx: &Ctx, a: ValidateArgs) -> gtex::Result<()> {
    let (violations, summary) = formats::validate_gltf(&a.file)?;
    if a.json {
        print_json(&serde_json::json!({"file": a.file.display().to_string(), "valid": violations.is_empty(),
            "summary": summary, "violations": violations}));
    } else {
        for v in &violations {
            let at = v.primitive.map(|(m, p)| format!(" (mesh {m} primitive {p})")).unwrap_or_default();
            print_line(&format!("{}: {}{at}: {}", a.file.display(), v.rule, v.message));
        }
        if violations.is_empty() && !ctx.quiet {
            eprintln!(
                "{}: valid ({} splats in {} primitive{}, SH degree {})",
                a.file.display(),
                summary.splats,
                summary.primitives,
                if summary.primitives == 1 { "" } else { "s" },
                summary.sh_degree
            );
        }
    }
    if !violations.is_empty() {
        return Err(Error::invalid(
            &a.file,
            format!("{} KHR_gaussian_splatting rule{} broken", violations.len(), if violations.len() == 1 { "" } else { "s" }),
        ));
    }
    Ok(())
}
