//! Layer 0: the plain types every stage passes along, and the conventions they are stored in.
//!
//! Nothing here reads or writes a file or depends on any other gtex module (the layer rules are
//! in ARCHITECTURE.md and enforced by `tests/architecture.rs`).

pub mod budget;
pub mod convention;
pub mod geometry;
pub mod image;
pub mod memory;
pub mod mesh;
pub mod params;
pub mod plot;
pub mod sh;
pub mod shading;
pub mod splats;
pub mod texture;
pub mod timing;
