//! Export: glTF 2.0 binary (GLB) with the `KHR_gaussian_splatting` extension, and the reader for
//! what it writes (and for other writers' files that follow the same extension).
//!
//! The `gltf`/`gltf-json` crates cannot express attribute names with a colon
//! (`KHR_gaussian_splatting:ROTATION`): they reject them, merge them into one key or panic. So
//! this module builds the glTF JSON with `serde_json` and reads it back the same way — the one
//! place in gtex that knows the glTF layout.

pub mod glb;
pub mod gltf;
