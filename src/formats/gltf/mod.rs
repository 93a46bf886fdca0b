//! glTF 2.0: `KHR_gaussian_splatting` splats, triangle meshes and gtex's own
//! `GTEX_gaussian_texture` extension, written and read through one document model.
//!
//! The `gltf`/`gltf-json` crates cannot express attribute names with a colon
//! (`KHR_gaussian_splatting:ROTATION`): they reject them, merge them into one key or panic. So
//! the JSON is built with `serde_json` ([`container`]) and read back by one checked reader
//! ([`document`]) that the splat, mesh and extension readers share.

pub mod container;
pub mod document;
pub mod extension;
pub mod mesh;
pub mod splats;
pub mod validate;

pub use document::Document;
pub use extension::{TextureExtension, TextureExtensionData};
pub use mesh::write_mesh_glb;
pub use splats::{write_glb, write_gltf, Axes, Compression, ExportOptions, ExportReport};

use crate::error::ParseError;

/// Reads `GTEX_gaussian_texture` from a GLB's bytes, if it has one.
pub fn read_texture_extension(bytes: &[u8]) -> Result<Option<TextureExtensionData>, ParseError> {
    let doc = Document::from_glb(bytes)?;
    extension::read(&doc)
}
