//! `gtex view`: an interactive window on the GPU renderer (winit). It is for people with a
//! display; no test needs it.
//!
//! Each frame renders into the GPU-resident colour buffer (the same passes as [`Gpu::render`],
//! without the read-back) and a full-screen pass (`shaders/blit.wgsl`) copies it to the window
//! with the splat count and the last frame's time drawn in the corner. The frame time is
//! measured from the start of the render to the GPU's completion of the frame.
//!
//! Controls: drag with the left button to orbit, the wheel to zoom, R to reset, Esc or Q to quit.
//! A [`LiveScene`] source (`gtex view --live`) also takes keys that change what is synthesized
//! (seed, density); the scene is rebuilt on the GPU at once.

use super::layout::BlitUniform;
use super::shaders::Shader;
use super::{Gpu, GpuError, GpuMaterials, GpuScene};
use crate::core::shading::Materials;
use crate::core::splats::{Sh, Splats};
use crate::frame::{self, PatchFrame, Up};
use crate::render::camera::{self, Camera, LocalBounds};
use crate::render::cpu::RenderOptions;
use crate::render::mesh::BaseMesh;
use std::sync::Arc;
use std::time::Instant;
use wgpu::util::DeviceExt;
use winit::application::ApplicationHandler;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::window::{Window, WindowId};

/// A scene the viewer builds on the GPU itself and rebuilds when a key asks for it (the run-time
/// path's synthesis: `live::LiveView`).
pub trait LiveScene {
    /// Builds the scene on `gpu`, with a short status line for the window's title.
    fn build(&mut self, gpu: &mut Gpu) -> Result<(GpuScene, String), GpuError>;
    /// Handles a key (its text, e.g. "]"); true when the scene must be rebuilt.
    fn key(&mut self, key: &str) -> bool;
}

/// What the window shows.
enum Source<'a> {
    /// Splats, and materials to shade under a light for every frame (one row per splat).
    Splats(&'a Splats, Option<(&'a Materials, &'a Sh)>),
    Live(&'a mut dyn LiveScene),
}

/// Opens a window showing `splats` (oriented by `up`) until it is closed, over `base` (a bake's
/// base mesh, rasterized on the CPU for every frame) when given.
pub fn run(splats: &Splats, base: Option<&BaseMesh>, up: Up, title: &str, opt: RenderOptions) -> Result<(), GpuError> {
    run_source(Source::Splats(splats, None), base, splats, up, title, opt)
}

/// [`run`] of relightable splats: their materials `m` (one row per splat; latents are decoded on
/// the GPU) shaded under `light` at every splat's own view direction for every frame
/// ([`Gpu::shade`], `shaders/shade.wgsl`), as `gtex render --light` shades them for one camera.
pub fn run_lit(
    splats: &Splats,
    m: &Materials,
    light: &Sh,
    base: Option<&BaseMesh>,
    up: Up,
    title: &str,
    opt: RenderOptions,
) -> Result<(), GpuError> {
    run_source(Source::Splats(splats, Some((m, light))), base, splats, up, title, opt)
}

/// Opens a window on a scene the viewer builds with `live` (framed on `framing`, e.g. the base
/// mesh's vertices), rebuilt whenever [`LiveScene::key`] asks, over `base` when given.
pub fn run_live(
    live: &mut dyn LiveScene,
    base: Option<&BaseMesh>,
    framing: &Splats,
    up: Up,
    title: &str,
    opt: RenderOptions,
) -> Result<(), GpuError> {
    run_source(Source::Live(live), base, framing, up, title, opt)
}

fn run_source<'a>(
    source: Source<'a>,
    base: Option<&'a BaseMesh>,
    framing: &Splats,
    up: Up,
    title: &str,
    opt: RenderOptions,
) -> Result<(), GpuError> {
    let event_loop = EventLoop::new().map_err(|e| GpuError::Window(format!("cannot open a window: {}", os_message(&e.to_string()))))?;
    let fr = frame::fit(framing, up);
    let bounds = camera::local_bounds(&fr, &framing.positions);
    let mut app = App {
        source,
        base,
        title: title.to_string(),
        fr,
        bounds,
        opt,
        orbit: Orbit::default(),
        state: None,
        error: None,
        status: String::new(),
    };
    event_loop.run_app(&mut app).map_err(|e| GpuError::Window(e.to_string()))?;
    match app.error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

#[derive(Clone, Copy)]
struct Orbit {
    azimuth: f64,
    elevation: f64,
    /// Divides the focal length `camera::orbit` picks.
    zoom: f64,
    drag: Option<(f64, f64)>,
    cursor: (f64, f64),
}

impl Default for Orbit {
    fn default() -> Self {
        Orbit { azimuth: 30.0, elevation: 45.0, zoom: 1.0, drag: None, cursor: (0.0, 0.0) }
    }
}

impl Orbit {
    /// The orbit camera; zoom narrows the field of view (the eye stays outside the bounds).
    fn camera(&self, fr: &PatchFrame, bounds: &LocalBounds, width: u32, height: u32) -> Camera {
        let mut c = camera::orbit(fr, bounds, self.azimuth, self.elevation, None, width, height);
        c.fx /= self.zoom;
        c.fy /= self.zoom;
        c
    }
}

struct State {
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    gpu: Gpu,
    scene: GpuScene,
    /// Materials shaded into `scene`'s colour before each frame, with their light.
    lit: Option<(GpuMaterials, Sh)>,
    blit: wgpu::RenderPipeline,
    frame_ms: f64,
}

struct App<'a> {
    source: Source<'a>,
    /// A bake's base mesh, drawn under the splats.
    base: Option<&'a BaseMesh>,
    /// The live source's status line.
    status: String,
    title: String,
    fr: PatchFrame,
    bounds: LocalBounds,
    opt: RenderOptions,
    orbit: Orbit,
    state: Option<State>,
    error: Option<GpuError>,
}

impl App<'_> {
    fn open(&mut self, el: &ActiveEventLoop) -> Result<State, GpuError> {
        let attrs =
            Window::default_attributes().with_title(self.title.clone()).with_inner_size(winit::dpi::LogicalSize::new(1280.0, 720.0));
        let window = Arc::new(
            el.create_window(attrs).map_err(|e| GpuError::Window(format!("cannot open a window: {}", os_message(&e.to_string()))))?,
        );
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let surface = instance.create_surface(window.clone()).map_err(|e| GpuError::Window(format!("cannot draw in the window: {e}")))?;
        let gpu = Gpu::with_instance(instance, Some(&surface))?;
        let size = window.inner_size();
        let mut config = surface
            .get_default_config(&gpu.adapter, size.width.max(1), size.height.max(1))
            .ok_or_else(|| GpuError::Wgpu(format!("the surface is not supported by {}", gpu.adapter_name())))?;
        config.usage = wgpu::TextureUsages::RENDER_ATTACHMENT;
        surface.configure(&gpu.device, &config);
        let module = gpu.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("blit.wgsl"),
            source: wgpu::ShaderSource::Wgsl(Shader::Blit.source().into()),
        });
        let blit = gpu.device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("blit"),
            layout: None,
            vertex: wgpu::VertexState { module: &module, entry_point: Some("vs"), compilation_options: Default::default(), buffers: &[] },
            primitive: Default::default(),
            depth_stencil: None,
            multisample: Default::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs"),
                compilation_options: Default::default(),
                targets: &[Some(config.format.into())],
            }),
            multiview_mask: None,
            cache: None,
        });
        let mut gpu = gpu;
        let mut lit = None;
        let scene = match &mut self.source {
            Source::Splats(s, None) => gpu.upload(s)?,
            Source::Splats(s, Some((m, light))) => {
                let (scene, mats) = gpu.upload_lit(s, m)?;
                lit = Some((mats, (*light).clone()));
                scene
            }
            Source::Live(l) => {
                let (scene, status) = l.build(&mut gpu)?;
                self.status = status;
                scene
            }
        };
        Ok(State { window, surface, config, gpu, scene, lit, blit, frame_ms: 0.0 })
    }

    fn redraw(&mut self) -> Result<(), GpuError> {
        let Some(st) = self.state.as_mut() else { return Ok(()) };
        let cam = self.orbit.camera(&self.fr, &self.bounds, st.config.width, st.config.height);
        let frame = match st.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t) | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                st.surface.configure(&st.gpu.device, &st.config);
                return Ok(());
            }
            _ => return Ok(()),
        };
        let t0 = Instant::now();
        let layer = self.base.map(|b| crate::render::mesh::rasterize(b, &cam, self.opt.near));
        if let Some((m, light)) = &st.lit {
            st.gpu.shade(&st.scene, m, light, cam.center())?;
        }
        let img = st.gpu.render_to_gpu(&st.scene, &cam, &self.opt, layer.as_ref())?;
        st.gpu.wait()?;
        st.frame_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut u = BlitUniform {
            width: img.width,
            height: img.height,
            srgb_surface: st.config.format.is_srgb() as u32,
            text_len: 0,
            text: [[0; 4]; 8],
        };
        u.set_text(&format!("{} SPLATS  {:.1} MS", st.scene.len(), st.frame_ms));
        let ub = st.gpu.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("blit"),
            contents: bytemuck::bytes_of(&u),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let bg = st.gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &st.blit.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: ub.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: img.color.as_entire_binding() },
            ],
        });
        let view = frame.texture.create_view(&Default::default());
        let mut enc = st.gpu.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("blit"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations { load: wgpu::LoadOp::Clear(wgpu::Color::BLACK), store: wgpu::StoreOp::Store },
                })],
                ..Default::default()
            });
            pass.set_pipeline(&st.blit);
            pass.set_bind_group(0, &bg, &[]);
            pass.draw(0..3, 0..1);
        }
        st.gpu.queue.submit([enc.finish()]);
        st.window.pre_present_notify();
        st.gpu.queue.present(frame);
        st.window.set_title(&format!(
            "{} — {} splats — {:.1} ms/frame — {}{}",
            self.title,
            st.scene.len(),
            st.frame_ms,
            st.gpu.adapter_name(),
            if self.status.is_empty() { String::new() } else { format!(" — {}", self.status) }
        ));
        Ok(())
    }

    fn fail(&mut self, el: &ActiveEventLoop, e: GpuError) {
        self.error.get_or_insert(e);
        el.exit();
    }
}

impl ApplicationHandler for App<'_> {
    fn resumed(&mut self, el: &ActiveEventLoop) {
        if self.state.is_none() {
            match self.open(el) {
                Ok(s) => self.state = Some(s),
                Err(e) => self.fail(el, e),
            }
        }
    }

    fn window_event(&mut self, el: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        match event {
            WindowEvent::CloseRequested => el.exit(),
            WindowEvent::Resized(size) => {
                if let Some(st) = self.state.as_mut() {
                    st.config.width = size.width.max(1);
                    st.config.height = size.height.max(1);
                    st.surface.configure(&st.gpu.device, &st.config);
                }
            }
            WindowEvent::KeyboardInput { event, .. } if event.state == ElementState::Pressed => match event.logical_key {
                Key::Named(NamedKey::Escape) => el.exit(),
                Key::Character(c) if c.eq_ignore_ascii_case("q") => el.exit(),
                Key::Character(c) if c.eq_ignore_ascii_case("r") => self.orbit = Orbit::default(),
                Key::Character(c) => {
                    if let (Source::Live(l), Some(st)) = (&mut self.source, self.state.as_mut()) {
                        if l.key(c.as_str()) {
                            match l.build(&mut st.gpu) {
                                Ok((scene, status)) => {
                                    st.scene = scene;
                                    self.status = status;
                                }
                                Err(e) => self.fail(el, e),
                            }
                        }
                    }
                }
                _ => {}
            },
            WindowEvent::MouseInput { state, button: MouseButton::Left, .. } => {
                self.orbit.drag = (state == ElementState::Pressed).then_some(self.orbit.cursor);
            }
            WindowEvent::CursorMoved { position, .. } => {
                let p = (position.x, position.y);
                if let Some((x, y)) = self.orbit.drag {
                    self.orbit.azimuth -= (p.0 - x) * 0.3;
                    self.orbit.elevation = (self.orbit.elevation + (p.1 - y) * 0.3).clamp(-89.0, 89.0);
                    self.orbit.drag = Some(p);
                }
                self.orbit.cursor = p;
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let steps = match delta {
                    MouseScrollDelta::LineDelta(_, y) => y as f64,
                    MouseScrollDelta::PixelDelta(p) => p.y / 60.0,
                };
                self.orbit.zoom = (self.orbit.zoom * 0.9f64.powf(steps)).clamp(0.02, 50.0);
            }
            WindowEvent::RedrawRequested => {
                if let Err(e) = self.redraw() {
                    self.fail(el, e);
                }
            }
            _ => {}
        }
    }

    fn about_to_wait(&mut self, _el: &ActiveEventLoop) {
        if let Some(st) = &self.state {
            st.window.request_redraw();
        }
    }
}

/// winit's OS errors read "os error at <source path>:<line>: <message>": keep the message, which is
/// what the user can act on (e.g. "neither WAYLAND_DISPLAY nor WAYLAND_SOCKET nor DISPLAY is set").
fn os_message(s: &str) -> String {
    match (s.find("os error at "), s.find(".rs:")) {
        (Some(_), Some(k)) => match s[k..].find(": ") {
            Some(m) => s[k + m + 2..].to_string(),
            None => s.to_string(),
        },
        _ => s.to_string(),
    }
}
