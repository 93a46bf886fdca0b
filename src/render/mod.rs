//! Rendering and image comparison (a pipeline stage): every other stage is judged by renders.
//!
//! - [`camera`]: OpenCV pinhole cameras, their JSON form, glTF/Blender conversions, and the
//!   `top` / `orbit` camera builders ([`camera::CameraSpec`] parses them).
//! - [`cpu`]: the reference splat renderer.
//! - `gpu` (feature `gpu`): the same forward pass on wgpu (WGSL in `shaders/`), judged against
//!   [`cpu`]; `gpu::view` (feature `view`) is the interactive viewer.
//! - [`compare`]: PSNR, SSIM, FLIP between two images.
//!
//! Images are written and read by `formats::image`; the frame type is `core::image::Frame`.

pub mod camera;
pub mod compare;
pub mod cpu;
#[cfg(feature = "gpu")]
pub mod gpu;
pub mod mesh;

pub use camera::{Camera, CameraSpec};
pub use cpu::{render, Client, Frame, RenderOptions};

use crate::core::shading::Materials;
use crate::core::splats::{Sh, Splats};
use crate::error::Result;

/// `s` as camera `cam` sees it under `light`: every splat's Phong columns
/// (`core::shading::PHONG`) shaded towards the camera's centre, exactly, as degree-0 SH — how
/// both renderers draw relightable splats (one shading pass per view, then the usual forward
/// pass). `None` when the splats carry no materials.
pub fn shaded(s: &Splats, light: &Sh, cam: &Camera) -> Option<Splats> {
    Materials::of_splats(s).map(|m| shaded_with(s, &m, light, cam))
}

/// `s` with materials `m` (one row per splat; latents decoded on the CPU) shaded under `light`
/// towards `cam`'s centre, exactly, as degree-0 SH: the CPU's half of [`render_lit_over_with`].
pub fn shaded_with(s: &Splats, m: &Materials, light: &Sh, cam: &Camera) -> Splats {
    let eye = cam.center().as_vec3();
    let mut out = s.clone();
    out.sh = crate::core::shading::relight_towards(&s.positions, &m.phong(), light, eye);
    out
}

/// [`shaded`] under `light` when there is one and the splats carry materials, else `s` as it is:
/// what a render of possibly relightable splats draws.
pub fn shaded_or<'a>(s: &'a Splats, light: Option<&Sh>, cam: &Camera) -> std::borrow::Cow<'a, Splats> {
    match light.and_then(|l| shaded(s, l, cam)) {
        Some(lit) => std::borrow::Cow::Owned(lit),
        None => std::borrow::Cow::Borrowed(s),
    }
}

/// Which renderer [`render_with`] uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum GpuMode {
    /// The GPU renderer; an error when no adapter is found (or gtex was built without `gpu`).
    On,
    /// The GPU renderer when an adapter is found, otherwise the CPU reference.
    Auto,
    /// The CPU reference renderer.
    #[default]
    Off,
}

impl std::str::FromStr for GpuMode {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<GpuMode, String> {
        match s {
            "on" => Ok(GpuMode::On),
            "auto" => Ok(GpuMode::Auto),
            "off" => Ok(GpuMode::Off),
            _ => Err(format!("'{s}' is not a GPU mode (on, auto or off)")),
        }
    }
}

/// Renders with the renderer `mode` selects. Returns the frame and the name of the renderer
/// used ("cpu", or the adapter's name).
pub fn render_with(mode: GpuMode, s: &Splats, cam: &Camera, opt: &RenderOptions) -> Result<(Frame, String)> {
    render_over_with(mode, s, cam, opt, None)
}

/// [`render_with`] over an opaque base mesh rasterized with the same camera
/// ([`mesh::rasterize`]): both renderers composite it alike ([`cpu::render_over`]).
pub fn render_over_with(
    mode: GpuMode,
    s: &Splats,
    cam: &Camera,
    opt: &RenderOptions,
    base: Option<&mesh::MeshLayer>,
) -> Result<(Frame, String)> {
    render_lit_over_with(mode, s, None, cam, opt, base)
}

/// [`render_over_with`] of splats whose colour is their materials shaded under a light (`lit`:
/// one material row per splat, and the light): on the CPU through [`shaded_with`], on the GPU by
/// its shading pass (`shaders/shade.wgsl`: latents decoded there) before the same forward pass.
pub fn render_lit_over_with(
    mode: GpuMode,
    s: &Splats,
    lit: Option<(&Materials, &Sh)>,
    cam: &Camera,
    opt: &RenderOptions,
    base: Option<&mesh::MeshLayer>,
) -> Result<(Frame, String)> {
    if let Some((m, _)) = lit {
        if m.values.len() != s.len() {
            return Err(crate::error::Error::Usage(format!("{} materials for {} splats", m.values.len(), s.len())));
        }
    }
    let on_cpu = || {
        let frame = match lit {
            Some((m, light)) => cpu::render_over(&shaded_with(s, m, light, cam), cam, opt, base),
            None => cpu::render_over(s, cam, opt, base),
        };
        (frame, "cpu".to_string())
    };
    // The GPU renderer follows the reference rules only: a client match is the CPU's.
    if mode == GpuMode::Off || (mode == GpuMode::Auto && opt.client != Client::Reference) {
        return Ok(on_cpu());
    }
    if opt.client != Client::Reference {
        return Err(crate::error::Error::Usage(format!("matching {:?} is the CPU renderer's; leave out --gpu", opt.client).to_lowercase()));
    }
    #[cfg(feature = "gpu")]
    {
        let mut g = match gpu::Gpu::new() {
            Ok(g) => g,
            Err(gpu::GpuError::NoAdapter(_)) if mode == GpuMode::Auto => return Ok(on_cpu()),
            Err(e) => return Err(e.into()),
        };
        let scene = match lit {
            Some((m, light)) => {
                let (scene, mats) = g.upload_lit(s, m)?;
                g.shade(&scene, &mats, light, cam.center())?;
                scene
            }
            None => g.upload(s)?,
        };
        let frame = g.render_over(&scene, cam, opt, base)?;
        Ok((frame, g.adapter_name()))
    }
    #[cfg(not(feature = "gpu"))]
    {
        if mode == GpuMode::Auto {
            return Ok(on_cpu());
        }
        Err(crate::error::Error::Usage("this gtex was built without the GPU renderer (feature `gpu`)".into()))
    }
}
