//! # gtex — multi-layer 3D Gaussian textures
//!
//! gtex implements "3D Gaussian Texture for Real-time Mesoscale Appearance Synthesis and
//! Rendering" (Chen, Li, Wang, Wang): it turns real 3D Gaussian Splatting captures of surface
//! materials into multi-layer Gaussian textures, and (in later stages) synthesizes them to any
//! size, bakes them onto UV-unwrapped meshes, renders them, and exports glTF.
//!
//! Data flows one way, through plain struct-of-arrays types:
//!
//! ```text
//! capture file ──io::read──► Splats ──(texturize)──► GaussianTexture ──io::write_texture──► .gtex.exr
//!                               └──io::write_splats──► .ply / .spz
//! ```
//!
//! - [`convention`]: the single home of every convention (quaternion order, activations,
//!   SH layout).
//! - [`splats`]: [`Splats`], a set of Gaussians.
//! - [`texture`]: [`GaussianTexture`] and its `.gtex.exr` file format.
//! - [`io`]: capture readers and writers (3DGS PLY, compressed PLY, SPZ), format detection,
//!   atomic writes.
//! - [`samples`]: procedural assets the demo runs on.
//! - [`error`]: the one error type.

pub mod bake;
pub mod convention;
pub mod error;
pub mod export;
pub mod frame;
pub mod io;
pub mod mesh;
pub mod render;
pub mod samples;
pub mod sh;
pub mod splats;
pub mod synth;
pub mod texture;
pub mod texturize;

pub use error::{Error, Result};
pub use splats::{Sh, Splats};
pub use texture::GaussianTexture;
