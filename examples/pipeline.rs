//! The whole pipeline through the library alone (no CLI): a real capture → a multi-layer
//! Gaussian texture → a synthesized texture → a bake onto a mesh → a GLB with
//! `KHR_gaussian_splatting` and the base mesh, read back to check it.
//!
//! ```text
//! cargo run --example pipeline -- [CAPTURE.ply] [MESH.obj] [OUT_DIR]
//! ```
//! Defaults: the project's own procedural grass patch (`samples/grass_patch.ply`) on a UV sphere
//! written by `gtex::samples`, so it runs anywhere; CI runs it on `../shared/data`'s lawn and
//! Spot.

use gtex::bake::BakeOptions;
use gtex::formats::{self, gtex_exr::Precision};
use gtex::synth::{SynthParams, Synthesizer};
use gtex::texturize::{self, TexturizeOptions};
use gtex::{mesh, pipeline};
use std::path::PathBuf;

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pipeline: error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> gtex::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let capture = args.first().map(PathBuf::from).unwrap_or_else(|| root.join("samples/grass_patch.ply"));
    let out = args.get(2).map(PathBuf::from).unwrap_or_else(|| std::env::temp_dir().join("gtex-pipeline-example"));
    std::fs::create_dir_all(&out).map_err(|e| gtex::Error::io(&out, e))?;

    // 1. Capture → texture (paper Sec. 3.2), with its error measured.
    let (splats, report) = formats::read_splats(&capture)?;
    for w in &report.warnings {
        eprintln!("{}: {w}", capture.display());
    }
    let t = texturize::texturize(&splats, &TexturizeOptions::default()).map_err(|e| gtex::Error::texturize(&capture, e))?;
    let psnr = texturize::evaluate(&t, 128).into_iter().map(|v| v.psnr).fold(f64::INFINITY, f64::min);
    let (texture, trep) = (t.texture, t.report);
    println!("texture: {}×{}×{} texels from {} splats, min PSNR {psnr:.2} dB", trep.layers, trep.res, trep.res, splats.len());
    formats::write_texture(&out.join("texture.gtex.exr"), &texture, Precision::F32)?;

    // 2. Synthesis to a larger texture (Sec. 3.3).
    let size = 2 * texture.width;
    let big = Synthesizer::new(&texture, SynthParams::default(), size)?.synthesize();
    let v = big.validate().map_err(|e| gtex::Error::invalid(&out, e))?;
    println!("synthesis: {size}×{size} texels, {} violations", v.total());
    formats::write_texture(&out.join("synth.gtex.exr"), &big, Precision::F32)?;

    // 3. Bake onto a mesh (Sec. 3.4): its own UVs if usable, else xatlas.
    let mesh_path = match args.get(1) {
        Some(m) => PathBuf::from(m),
        None => {
            let p = out.join("sphere.obj");
            formats::write_mesh(&p, &gtex::samples::torus(0.35, 48, 24))?;
            p
        }
    };
    let (mut m, clean) = mesh::load(&mesh_path)?;
    mesh::prepare_uvs(&mut m, &Default::default()).map_err(|e| gtex::Error::mesh(&mesh_path, e))?;
    let baked = pipeline::bake(&m, &mesh_path, &texture, &BakeOptions::default())?;
    println!("bake: {} Gaussians on {} triangles ({} input)", baked.report.gaussians, baked.report.triangles, clean.input_triangles);

    // 4. GLB out, read back.
    let glb = out.join("baked.glb");
    let w = pipeline::write_bake(&glb, &baked, &pipeline::Encoding { sh: gtex::ShPolicy::Auto, ..Default::default() })?;
    let (back, _) = formats::read_splats(&glb)?;
    assert_eq!(back.len(), baked.splats.len());
    println!(
        "wrote {} ({} splats, SH degree {}, {} bytes)",
        glb.display(),
        w.splats,
        w.sh_degree,
        std::fs::metadata(&glb).map(|m| m.len()).unwrap_or(0)
    );
    Ok(())
}
