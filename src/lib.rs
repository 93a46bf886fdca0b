//! # gtex — multi-layer 3D Gaussian textures
//!
//! gtex implements "3D Gaussian Texture for Real-time Mesoscale Appearance Synthesis and
//! Rendering" (Chen, Li, Wang, Wang): it turns real 3D Gaussian Splatting captures of surface
//! materials into multi-layer Gaussian textures, synthesizes them to any size, bakes them onto
//! UV-unwrapped meshes, renders them, and exports glTF with `KHR_gaussian_splatting`.
//!
//! Data flows one way, through plain struct-of-arrays types, in layers (ARCHITECTURE.md states
//! the rules; `tests/architecture.rs` enforces them):
//!
//! ```text
//! core     Splats, Sh, GaussianTexture (+ TextureGrid), Mesh, Frame, conventions, geometry
//! formats  every file format: PLY, compressed PLY, SPZ, .gtex.exr, OBJ, images, glTF
//! stages   frame::fit → texturize → synth → mesh (load, UVs) → bake;  render (cpu, gpu)
//! pipeline compositions a front end needs (read a scene, texturize-or-read, bake to a file)
//! batch    manifests of bakes, cached by content hash (gtex batch, the Python package, Ray)
//! ```
//!
//! A library user who does not want the GPU renderer, the viewer or the CLI builds with
//! `default-features = false` (features `gpu`, `view`, `cli`).
//!
//! ```no_run
//! use gtex::{formats, pipeline, synth, mesh, bake};
//! # fn main() -> gtex::Result<()> {
//! let texture = pipeline::read_or_texturize(std::path::Path::new("lawn.ply"), &Default::default())?;
//! let (mut spot, _clean) = mesh::load(std::path::Path::new("spot.obj"))?;
//! mesh::prepare_uvs(&mut spot, &Default::default())?;
//! let (splats, report) = bake::bake(&spot, &texture, &bake::BakeOptions::default())?;
//! formats::write_splats(std::path::Path::new("spot.ply"), &splats, &Default::default())?;
//! # let _ = (report, synth::Method::Full); Ok(()) }
//! ```

pub mod core;
pub mod error;
pub mod formats;

pub mod bake;
pub mod batch;
pub mod frame;
/// The run-time path: synthesis and mapping on the GPU (feature `gpu`).
#[cfg(feature = "gpu")]
pub mod live;
pub mod mesh;
pub mod render;
pub mod synth;
pub mod texturize;

pub mod fuzzing;
pub mod pipeline;
pub mod samples;

pub use crate::core::splats::{Sh, ShPolicy, Splats};
pub use crate::core::texture::{GaussianTexture, TextureGrid};
pub use error::{Error, Result};
