//! `gtex batch`: a manifest of bakes, cached by content hash (the library's `batch`).

use super::{print_json, print_line, Ctx};
use gtex::batch::{self, Status};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct BatchArgs {
    /// The manifest (JSON: "jobs" of mesh × texture × options; see `gtex::batch` and README).
    manifest: PathBuf,
    /// Jobs baked at once (each bake also uses every core).
    #[arg(short, long, default_value_t = 1)]
    workers: usize,
    /// Write outputs here instead of the manifest's "output_dir".
    #[arg(long)]
    output_dir: Option<PathBuf>,
    /// Only plan: print each job's name, output and whether it is cached, bake nothing.
    #[arg(long)]
    plan: bool,
    /// One JSON object: the whole run's report (or the plan with --plan).
    #[arg(long)]
    json: bool,
}

pub fn run(ctx: &Ctx, a: BatchArgs) -> gtex::Result<()> {
    if a.workers == 0 {
        return Err(gtex::Error::Usage("--workers 0: give at least 1".into()));
    }
    let plan = batch::plan(&a.manifest, a.output_dir.as_deref())?;
    if a.plan {
        if a.json {
            print_json(&serde_json::to_value(&plan).unwrap_or_default());
        } else {
            for j in &plan.jobs {
                let state = if j.output.is_file() { "cached" } else { "to bake" };
                print_line(&format!("{}\t{}\t{state}", j.name, j.output.display()));
            }
            for j in &plan.invalid {
                print_line(&format!("{}\t-\tinvalid: {}", j.name, j.error));
            }
        }
        return Ok(());
    }
    let bar = ctx.counter("jobs");
    let (quiet, progress_lines) = (ctx.quiet, ctx.progress_lines);
    let rep = batch::run(&plan, &batch::RunOptions { workers: a.workers, max_bytes: ctx.budget.0 }, &|done, total, r| {
        bar.update("baking", done as u64, total as u64);
        if r.status == Status::Failed {
            // One line per failed job, as it fails; the others go on.
            bar.suspend(|| super::print_error(progress_lines, r.error.as_deref().unwrap_or("failed")));
        } else if !quiet && !a.json && r.status == Status::Baked {
            bar.suspend(|| {
                eprintln!(
                    "baked {} ({} Gaussians, {:.2} s)",
                    r.output.as_ref().map(|p| p.display().to_string()).unwrap_or_default(),
                    r.gaussians.unwrap_or(0),
                    r.seconds.unwrap_or(0.0)
                )
            });
        }
    });
    drop(bar);
    if a.json {
        print_json(&serde_json::to_value(&rep).unwrap_or_default());
    } else if !ctx.quiet {
        eprintln!(
            "{} jobs: {} baked, {} cached, {} failed ({} workers, {:.2} s); outputs in {}",
            rep.jobs.len(),
            rep.baked,
            rep.cached,
            rep.failed,
            rep.workers,
            rep.seconds,
            rep.output_dir.display()
        );
    }
    if rep.failed > 0 {
        return Err(gtex::Error::Usage(format!("{} of {} jobs failed (each named above)", rep.failed, rep.jobs.len())));
    }
    Ok(())
}
