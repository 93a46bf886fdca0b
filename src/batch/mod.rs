//! Manifest-driven batch bakes (`gtex batch`, the Python package's `batch`, `examples/ray_bake.py`).
//!
//! A manifest is JSON:
//!
//! ```json
//! {
//!   "version": 1,
//!   "output_dir": "baked",
//!   "defaults": {"texel_size": 0.02},
//!   "jobs": [
//!     {"name": "cow-lawn", "mesh": "spot.obj", "texture": "lawn.gtex.exr", "options": {"seed": 2}},
//!     {"mesh": "duck.glb", "texture": "bark.gtex.exr", "format": "ply"}
//!   ]
//! }
//! ```
//!
//! Paths are relative to the manifest's folder. A job's options are `defaults` overlaid by its own
//! `options`, by [`BakeRequest`]'s names. Each output is named `NAME.HASH.EXT`, HASH being a
//! SHA-256 ([`job_hash`]) of the gtex version, the format, the resolved options and the bytes of
//! every input file (mesh, texture, light files; a `.gltf` mesh's external buffers), so an output
//! that exists is the one the job would write, and a run skips it: the output folder is a cache a
//! pipeline keeps between runs. Outputs are written atomically (temporary file and rename), so an
//! interrupted run leaves finished outputs and no partial ones, and the next run resumes. Bakes
//! are deterministic for any thread count, so the same manifest gives byte-identical outputs in
//! any order and with any number of workers.
//!
//! Planning checks every job before any runs; a bad job (a missing file, an unknown option, a
//! name used twice) is reported by its name, and the others run.

use crate::error::{Error, Result};
use crate::pipeline::{self, BakeRequest};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use sha2::{Digest, Sha256};
use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// The manifest format version this gtex reads.
pub const MANIFEST_VERSION: u64 = 1;

/// Hex digits of the content hash kept in an output's name.
pub const HASH_DIGITS: usize = 16;

/// The output formats a job may ask for (`format`), by extension.
pub const FORMATS: [&str; 4] = ["glb", "gltf", "ply", "spz"];

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestFile {
    version: Option<u64>,
    output_dir: Option<PathBuf>,
    #[serde(default)]
    defaults: Map<String, Value>,
    jobs: Vec<Value>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JobFile {
    name: Option<String>,
    mesh: PathBuf,
    texture: PathBuf,
    format: Option<String>,
    #[serde(default)]
    options: Map<String, Value>,
}

/// One job, planned: inputs resolved, options checked, output named.
#[derive(Clone, Debug, Serialize)]
pub struct Job {
    /// Position in the manifest's `jobs`.
    pub index: usize,
    pub name: String,
    /// Whether the manifest named the job (else its name is made from its inputs and seed).
    pub explicit_name: bool,
    pub mesh: PathBuf,
    pub texture: PathBuf,
    pub request: BakeRequest,
    /// The content hash of inputs and options (hex, full length).
    pub hash: String,
    pub output: PathBuf,
}

/// A job that cannot run, and why (one line).
#[derive(Clone, Debug, Serialize)]
pub struct InvalidJob {
    pub index: usize,
    pub name: String,
    pub error: String,
}

/// A planned manifest: the jobs that can run and the ones that cannot.
#[derive(Clone, Debug, Serialize)]
pub struct Plan {
    pub manifest: PathBuf,
    /// The folder relative paths are taken from (the manifest's).
    pub base: PathBuf,
    pub output_dir: PathBuf,
    pub jobs: Vec<Job>,
    pub invalid: Vec<InvalidJob>,
}

/// How a job ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Baked by this run.
    Baked,
    /// Its output already existed.
    Cached,
    /// Invalid, or its bake failed.
    Failed,
}

/// The report of one job (also kept beside its output as `OUTPUT.json`, so a cached job reports
/// what the run that made it measured).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct JobReport {
    pub index: usize,
    pub name: String,
    pub status: Status,
    pub output: Option<PathBuf>,
    pub hash: Option<String>,
    pub error: Option<String>,
    pub gaussians: Option<usize>,
    pub triangles: Option<usize>,
    pub bytes: Option<u64>,
    pub sh_degree: Option<u8>,
    /// Wall time of the job in the run that baked it (reading, baking, writing).
    pub seconds: Option<f64>,
    /// The bake stage's own time.
    pub bake_seconds: Option<f64>,
    /// Render PSNR (dB) where the job measured one (a `budget_db` job: its choice's worst view
    /// against the full bake).
    pub psnr: Option<f64>,
}

impl JobReport {
    fn failed(index: usize, name: &str, job: Option<&Job>, error: String) -> JobReport {
        JobReport {
            index,
            name: name.to_string(),
            status: Status::Failed,
            output: job.map(|j| j.output.clone()),
            hash: job.map(|j| j.hash.clone()),
            error: Some(error),
            gaussians: None,
            triangles: None,
            bytes: None,
            sh_degree: None,
            seconds: None,
            bake_seconds: None,
            psnr: None,
        }
    }
}

/// A whole run's report, jobs in manifest order.
#[derive(Clone, Debug, Serialize)]
pub struct BatchReport {
    pub manifest: PathBuf,
    pub output_dir: PathBuf,
    pub workers: usize,
    pub baked: usize,
    pub cached: usize,
    pub failed: usize,
    pub seconds: f64,
    pub jobs: Vec<JobReport>,
}

/// Reads and plans a manifest. `output_dir` overrides the manifest's (relative to the current
/// folder, as a command-line path is). A manifest that cannot be read or parsed is an error
/// naming it; a bad job is an [`InvalidJob`] of the plan.
pub fn plan(manifest: &Path, output_dir: Option<&Path>) -> Result<Plan> {
    let text = std::fs::read_to_string(manifest).map_err(|e| Error::io(manifest, e))?;
    let raw: Value = serde_json::from_str(&text).map_err(|e| Error::format(manifest, format!("manifest JSON: {e}")))?;
    let file: ManifestFile = serde_json::from_value(raw).map_err(|e| Error::format(manifest, format!("manifest: {e}")))?;
    if let Some(v) = file.version {
        if v != MANIFEST_VERSION {
            return Err(Error::unsupported(manifest, format!("manifest version {v} (this gtex reads version {MANIFEST_VERSION})")));
        }
    }
    let base = manifest.parent().map(Path::to_path_buf).unwrap_or_default();
    let output_dir = match output_dir {
        Some(d) => d.to_path_buf(),
        None => base.join(file.output_dir.unwrap_or_else(|| PathBuf::from("out"))),
    };
    let mut hashes = FileHashes::default();
    let mut jobs = Vec::new();
    let mut invalid = Vec::new();
    // A job is addressed by its name (reports, `run_job`, array-job indices), so names are unique.
    let mut names: HashMap<String, usize> = HashMap::new();
    for (index, v) in file.jobs.iter().enumerate() {
        let fallback = v.get("name").and_then(Value::as_str).map(str::to_string).unwrap_or_else(|| format!("#{index}"));
        match plan_job(index, v, &file.defaults, &base, &output_dir, &mut hashes) {
            Ok(job) => match names.get(&job.name) {
                Some(&first) => invalid.push(InvalidJob {
                    index,
                    error: format!(
                        "job {:?} (jobs[{index}]): the same name, so the same output, as jobs[{first}]; give each job its own name{}",
                        job.name,
                        if job.explicit_name { "" } else { " (a job without one is named MESH-TEXTURE-sSEED)" }
                    ),
                    name: job.name,
                }),
                None => {
                    names.insert(job.name.clone(), index);
                    jobs.push(job);
                }
            },
            Err(e) => invalid.push(InvalidJob { index, error: format!("job {fallback:?} (jobs[{index}]): {e}"), name: fallback }),
        }
    }
    Ok(Plan { manifest: manifest.to_path_buf(), base, output_dir, jobs, invalid })
}

/// Content hashes of input files, each file read once per plan.
#[derive(Default)]
struct FileHashes(BTreeMap<PathBuf, String>);

impl FileHashes {
    fn of(&mut self, path: &Path) -> Result<String> {
        if let Some(h) = self.0.get(path) {
            return Ok(h.clone());
        }
        let mut hasher = Sha256::new();
        let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        std::io::copy(&mut f, &mut hasher).map_err(|e| Error::io(path, e))?;
        // A .gltf's external buffers are part of its content.
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("gltf")) {
            for uri in gltf_buffer_uris(path)? {
                let p = path.parent().unwrap_or(Path::new(".")).join(&uri);
                let mut f = std::fs::File::open(&p).map_err(|e| Error::io(&p, e))?;
                hasher.update(uri.as_bytes());
                std::io::copy(&mut f, &mut hasher).map_err(|e| Error::io(&p, e))?;
            }
        }
        let h = hex(&hasher.finalize());
        self.0.insert(path.to_path_buf(), h.clone());
        Ok(h)
    }
}

fn gltf_buffer_uris(path: &Path) -> Result<Vec<String>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| Error::format(path, format!("glTF JSON: {e}")))?;
    Ok(v.get("buffers")
        .and_then(Value::as_array)
        .map(|b| {
            b.iter()
                .filter_map(|b| b.get("uri").and_then(Value::as_str))
                // As the reader takes them: the URI as written, beside the .gltf.
                .filter(|u| !u.starts_with("data:"))
                .map(str::to_string)
                .collect()
        })
        .unwrap_or_default())
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The content hash of a job: SHA-256 over the gtex version, the output format, the resolved
/// options (every field, defaults included, so `{}` and `{"seed": 1}` are the same job) and the
/// hashes of the input files in a fixed order.
pub fn job_hash(format: &str, request: &BakeRequest, texture: &str, mesh: &str, light: &[String]) -> String {
    let mut h = Sha256::new();
    h.update(format!("gtex-batch {MANIFEST_VERSION}\ngtex {}\nformat {format}\n", env!("CARGO_PKG_VERSION")));
    h.update(format!("options {}\n", serde_json::to_string(request).unwrap_or_default()));
    h.update(format!("texture {texture}\nmesh {mesh}\n"));
    for l in light {
        h.update(format!("light {l}\n"));
    }
    hex(&h.finalize())
}

fn file_stem(p: &Path) -> String {
    let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("input");
    let lower = name.to_ascii_lowercase();
    let cut = [".gtex.exr", ".compressed.ply"]
        .iter()
        .find(|s| lower.ends_with(*s))
        .map(|s| s.len())
        .or_else(|| name.rfind('.').map(|k| name.len() - k));
    let stem = &name[..name.len() - cut.unwrap_or(0)];
    stem.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
}

fn plan_job(
    index: usize,
    v: &Value,
    defaults: &Map<String, Value>,
    base: &Path,
    output_dir: &Path,
    hashes: &mut FileHashes,
) -> Result<Job> {
    let _ = index;
    let j: JobFile = serde_json::from_value(v.clone()).map_err(|e| Error::Usage(e.to_string()))?;
    let mut opts = defaults.clone();
    opts.extend(j.options);
    let request = BakeRequest::from_json(&Value::Object(opts))?;
    let format = j.format.unwrap_or_else(|| "glb".into()).to_ascii_lowercase();
    if !FORMATS.contains(&format.as_str()) {
        return Err(Error::Usage(format!("format {format:?}: give one of {}", FORMATS.join(", "))));
    }
    let explicit_name = j.name.is_some();
    let name = match j.name {
        Some(n) => n,
        None => format!("{}-{}-s{}", file_stem(&j.mesh), file_stem(&j.texture), request.seed),
    };
    if name.is_empty() || name.starts_with('.') || !name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c)) {
        return Err(Error::Usage(format!("name {name:?}: use letters, digits, '-', '_' and '.' (not first)")));
    }
    let mesh = base.join(&j.mesh);
    let texture = base.join(&j.texture);
    let th = hashes.of(&texture)?;
    let mh = hashes.of(&mesh)?;
    let light: Vec<String> = request.light_files(base)?.iter().map(|p| hashes.of(p)).collect::<Result<_>>()?;
    let hash = job_hash(&format, &request, &th, &mh, &light);
    let output = output_dir.join(format!("{name}.{}.{format}", &hash[..HASH_DIGITS]));
    pipeline::check_output(&output, &request)?;
    Ok(Job { index, name, explicit_name, mesh, texture, request, hash, output })
}

/// The report file kept beside an output.
pub fn report_path(output: &Path) -> PathBuf {
    let mut s = output.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// Runs one planned job: skipped (its kept report, status `cached`) when its output exists,
/// else baked and written with its report. A failure is a `failed` report, not an error, so a
/// batch goes on. `max_bytes` is the memory budget of the bake.
pub fn run_job(plan: &Plan, job: &Job, max_bytes: u64) -> JobReport {
    if job.output.is_file() {
        let kept = std::fs::read_to_string(report_path(&job.output)).ok().and_then(|t| serde_json::from_str::<JobReport>(&t).ok());
        let bytes = std::fs::metadata(&job.output).map(|m| m.len()).ok();
        return match kept {
            Some(r) => JobReport {
                index: job.index,
                name: job.name.clone(),
                status: Status::Cached,
                output: Some(job.output.clone()),
                hash: Some(job.hash.clone()),
                bytes,
                ..r
            },
            None => JobReport {
                status: Status::Cached,
                error: None,
                bytes,
                ..JobReport::failed(job.index, &job.name, Some(job), String::new())
            },
        };
    }
    let t0 = std::time::Instant::now();
    let done = std::fs::create_dir_all(&plan.output_dir)
        .map_err(|e| Error::io(&plan.output_dir, e))
        .and_then(|_| pipeline::bake_file(&job.texture, &job.mesh, &job.output, &job.request, &plan.base, max_bytes, &|_, _| {}));
    match done {
        Ok(b) => {
            let r = JobReport {
                index: job.index,
                name: job.name.clone(),
                status: Status::Baked,
                output: Some(job.output.clone()),
                hash: Some(job.hash.clone()),
                error: None,
                gaussians: Some(b.gaussians),
                triangles: Some(b.triangles),
                bytes: Some(b.bytes),
                sh_degree: Some(b.sh_degree),
                seconds: Some(t0.elapsed().as_secs_f64()),
                bake_seconds: Some(b.bake_seconds),
                psnr: b.psnr,
            };
            // The report after the output: an output without its report is still a cache hit.
            let text = serde_json::to_string_pretty(&r).unwrap_or_default();
            let rp = report_path(&job.output);
            if let Err(e) = crate::formats::write_atomic(&rp, |f| {
                use std::io::Write;
                f.write_all(text.as_bytes()).map_err(|e| Error::io(&rp, e))
            }) {
                return JobReport::failed(job.index, &job.name, Some(job), format!("job {:?}: {e}", job.name));
            }
            r
        }
        Err(e) => JobReport::failed(job.index, &job.name, Some(job), format!("job {:?} (jobs[{}]): {e}", job.name, job.index)),
    }
}

/// How a batch runs.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Jobs baked at once (each bake is itself parallel over the machine's cores).
    pub workers: usize,
    /// The memory budget of each bake.
    pub max_bytes: u64,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions { workers: 1, max_bytes: crate::core::budget::MemoryBudget::default().0 }
    }
}

/// Runs every valid job of a plan with `opt.workers` jobs at a time (in manifest order as
/// workers free up); `progress(done, total, report)` is told as each job ends. The invalid jobs
/// are `failed` reports; the report lists every job in manifest order.
pub fn run(plan: &Plan, opt: &RunOptions, progress: &(dyn Fn(usize, usize, &JobReport) + Sync)) -> BatchReport {
    let t0 = std::time::Instant::now();
    let total = plan.jobs.len() + plan.invalid.len();
    let reports: Mutex<Vec<JobReport>> = Mutex::new(Vec::with_capacity(total));
    let finished = AtomicUsize::new(0);
    let report = |r: JobReport| {
        let k = finished.fetch_add(1, Ordering::SeqCst) + 1;
        progress(k, total, &r);
        if let Ok(mut v) = reports.lock() {
            v.push(r);
        }
    };
    for bad in &plan.invalid {
        report(JobReport::failed(bad.index, &bad.name, None, bad.error.clone()));
    }
    let next = AtomicUsize::new(0);
    let workers = opt.workers.clamp(1, plan.jobs.len().max(1));
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::SeqCst);
                let Some(job) = plan.jobs.get(k) else { break };
                // The memory budget is shared by the bakes running at once.
                report(run_job(plan, job, opt.max_bytes / workers as u64));
            });
        }
    });
    let mut jobs = reports.into_inner().unwrap_or_default();
    jobs.sort_by_key(|r| r.index);
    let count = |s: Status| jobs.iter().filter(|r| r.status == s).count();
    BatchReport {
        manifest: plan.manifest.clone(),
        output_dir: plan.output_dir.clone(),
        workers,
        baked: count(Status::Baked),
        cached: count(Status::Cached),
        failed: count(Status::Failed),
        seconds: t0.elapsed().as_secs_f64(),
        jobs,
    }
}

/// Plans and runs a manifest (see [`plan`] and [`run`]).
pub fn run_manifest(
    manifest: &Path,
    output_dir: Option<&Path>,
    opt: &RunOptions,
    progress: &(dyn Fn(usize, usize, &JobReport) + Sync),
) -> Result<BatchReport> {
    Ok(run(&plan(manifest, output_dir)?, opt, progress))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stems_and_hashes() {
        assert_eq!(file_stem(Path::new("a/lawn.gtex.exr")), "lawn");
        assert_eq!(file_stem(Path::new("fuze uv.obj")), "fuze_uv");
        assert_eq!(file_stem(Path::new("g.compressed.ply")), "g");
        let r = BakeRequest::default();
        let a = job_hash("glb", &r, "t", "m", &[]);
        assert_eq!(a, job_hash("glb", &BakeRequest::from_json(&serde_json::json!({"seed": 1})).unwrap(), "t", "m", &[]));
        assert_ne!(a, job_hash("glb", &BakeRequest { seed: 2, ..r.clone() }, "t", "m", &[]));
        assert_ne!(a, job_hash("ply", &r, "t", "m", &[]));
        assert_ne!(a, job_hash("glb", &r, "t", "m2", &[]));
        assert_eq!(a.len(), 64);
    }
}
