//! Rendering and image comparison: every later stage is judged by renders.
//!
//! - [`camera`]: OpenCV pinhole cameras, their JSON form, glTF/Blender conversions, and the
//!   `top` / `orbit` camera builders.
//! - [`cpu`]: the reference splat renderer.
//! - [`gpu`]: the same forward pass on wgpu (WGSL in `shaders/`), judged against [`cpu`].
//! - [`image`]: PNG (8/16-bit) and EXR output, PNG/EXR input.
//! - [`compare`]: PSNR, SSIM, FLIP between two images.

pub mod camera;
pub mod compare;
pub mod cpu;
pub mod gpu;
pub mod image;

pub use camera::Camera;
pub use cpu::{render, Frame, RenderOptions};
