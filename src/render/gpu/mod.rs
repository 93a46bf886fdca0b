//! The real-time splat renderer on wgpu: the CPU reference's forward pass, on the GPU.
//!
//! **Passes** (WGSL in `shaders/`, loaded through [`shaders`]; struct layouts in [`layout`]):
//! 1. `preprocess`: per splat, projection, EWA covariance, footprint box and SH colour — the
//!    formulas and constants of [`crate::render::cpu`], in f32 on positions shifted to the
//!    scene's bounding-box centre (so large world offsets cost no precision). Writes a depth key
//!    (the float's bits; culled splats get `u32::MAX`) and the number of tiles touched.
//! 2. A stable 4-bit LSD radix sort of (depth key, splat index), 8 passes (`radix`: blocks of
//!    4096, one workgroup scan of packed digit counters per block, digit histograms
//!    prefix-summed by `scan`). Stable and started from index order, so depth
//!    ties are broken by index, as on the CPU.
//! 3. Binning (`tiles`): tile counts gathered in depth order and prefix-summed; the host reads
//!    the total back (one small synchronisation per frame) to size the entry list; every visible
//!    splat writes (tile id, splat) for each tile of its footprint box that the ellipse itself
//!    reaches (an exact ellipse–rectangle test, so no pixel changes), in depth order.
//! 4. A stable radix sort of the entries on the tile id (only the bits the tile count needs),
//!    which keeps every tile's list in depth order; `ranges` finds each list.
//! 5. `raster`: a workgroup per 16×16 tile (64 threads of 4 pixels each) composites its list
//!    front to back exactly like the CPU tile loop, with the same early stop, into an RGBA + depth buffer read back as a
//!    [`Frame`].
//!
//! **Why this design.** Global depth sort then a stable sort on the tile id is the CPU's order
//! (sort by depth, counting-sort into tiles) reproduced with integer operations only, so the
//! output is deterministic (no atomics decide any order) and the CPU renderer remains the judge:
//! the remaining differences are f32 vs f64 projection (a few ulp in conics and depths, which can
//! swap splats of equal depth to ~1e-7 relative) and the GPU's `exp`. A tile-based compute
//! rasterizer (rather than blended quads) is what makes the early stop and the f32 accumulation
//! identical to the reference; blending into an 8- or 16-bit target would not be.
//!
//! **Errors.** No adapter, device loss and validation errors come back as [`GpuError`], never as
//! a panic: wgpu's default handler panics, so the device gets one that records errors, and each
//! frame runs inside error scopes.

pub mod layout;
pub mod shaders;
#[cfg(feature = "view")]
pub mod view;

use self::layout::{FrameUniform, PassUniform, ProjectedGpu, ShadeUniform};
use self::shaders::Shader;
use super::camera::Camera;
use super::cpu::{Frame, RenderOptions, TILE};
use crate::core::splats::Splats;
use glam::{DMat4, DVec3};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use wgpu::util::DeviceExt;

pub use crate::error::GpuError;

/// Threads per 1-D workgroup and elements per scan/sort block (`WG`, `BLOCK` in common.wgsl).
pub(crate) const WG: u32 = 256;
const BLOCK: u32 = 1024;
/// Elements per radix-sort block (`RADIX_BLOCK` in radix.wgsl).
const RADIX_BLOCK: u32 = 4096;
/// Workgroups per row of a folded 2-D dispatch (`GROUPS_X` in common.wgsl).
pub(crate) const GROUPS_X: u32 = 65535;

struct Pipelines {
    preprocess: wgpu::ComputePipeline,
    scan_blocks: wgpu::ComputePipeline,
    add_sums: wgpu::ComputePipeline,
    radix_count: wgpu::ComputePipeline,
    radix_scatter: wgpu::ComputePipeline,
    gather: wgpu::ComputePipeline,
    total: wgpu::ComputePipeline,
    emit: wgpu::ComputePipeline,
    ranges: wgpu::ComputePipeline,
    raster: wgpu::ComputePipeline,
}

/// A GPU device with the renderer's pipelines and its reusable scratch buffers.
pub struct Gpu {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    /// Held for as long as the device (and the viewer's surface) lives.
    #[allow(dead_code)]
    pub(crate) instance: wgpu::Instance,
    #[cfg_attr(not(feature = "view"), allow(dead_code))]
    pub(crate) adapter: wgpu::Adapter,
    info: wgpu::AdapterInfo,
    pipes: Pipelines,
    scratch: HashMap<&'static str, wgpu::Buffer>,
    /// Errors wgpu reported outside any error scope (it would otherwise panic).
    uncaptured: Arc<Mutex<Option<String>>>,
    /// With `GTEX_GPU_TIMINGS=1`: each stage is submitted and waited for on its own and its
    /// wall time printed on stderr (slower overall; for finding where a frame's time goes).
    timings: Option<std::time::Instant>,
    /// Pipelines compiled on first use (see [`Gpu::pipeline`]).
    lazy: HashMap<(&'static str, &'static str), wgpu::ComputePipeline>,
}

/// Splats resident on the GPU.
pub struct GpuScene {
    pub(crate) count: u32,
    pub(crate) sh_dim: u32,
    /// World position subtracted from every splat before the f32 upload.
    pub(crate) origin: DVec3,
    pub(crate) pos_opacity: wgpu::Buffer,
    pub(crate) rotation: wgpu::Buffer,
    pub(crate) scale: wgpu::Buffer,
    pub(crate) sh: wgpu::Buffer,
}

impl GpuScene {
    pub fn len(&self) -> usize {
        self.count as usize
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }
}

/// Relightable materials resident on the GPU ([`Gpu::upload_materials`]), shaded into a scene's
/// colour per frame by [`Gpu::shade`].
pub struct GpuMaterials {
    count: u32,
    latent: bool,
    dims: [[u32; 4]; 4],
    layers: u32,
    values: wgpu::Buffer,
    weights: wgpu::Buffer,
}

/// Widest decoder layer and most layers `shaders/shade.wgsl` takes (`MAX_WIDTH`, `dims`).
const SHADE_MAX_WIDTH: usize = 64;
const SHADE_MAX_LAYERS: usize = 4;

/// The rasterizer's output, still on the GPU (for the viewer's presentation pass).
pub(crate) struct GpuImage {
    /// RGB + coverage alpha per pixel (vec4<f32>), row-major.
    pub color: wgpu::Buffer,
    /// Alpha-weighted mean depth per pixel (f32).
    pub depth: wgpu::Buffer,
    pub width: u32,
    pub height: u32,
}

pub(crate) fn storage_usage() -> wgpu::BufferUsages {
    wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC
}

/// Workgroup grid for `groups` 1-D groups, folded into y past the per-dimension limit.
pub(crate) fn grid(groups: u32) -> (u32, u32) {
    if groups <= GROUPS_X {
        (groups, 1)
    } else {
        (GROUPS_X, groups.div_ceil(GROUPS_X))
    }
}

impl Gpu {
    /// Opens the first high-performance adapter (honouring `WGPU_BACKEND` / `WGPU_ADAPTER_NAME`)
    /// and compiles the pipelines.
    pub fn new() -> Result<Gpu, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        Self::with_instance(instance, None)
    }

    pub(crate) fn with_instance(instance: wgpu::Instance, surface: Option<&wgpu::Surface<'_>>) -> Result<Gpu, GpuError> {
        let adapter = match pollster::block_on(wgpu::util::initialize_adapter_from_env(&instance, surface)) {
            Ok(a) => a,
            Err(_) => pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: surface,
                ..Default::default()
            }))
            .map_err(|e| GpuError::NoAdapter(e.to_string()))?,
        };
        let info = adapter.get_info();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("gtex"),
            required_features: wgpu::Features::empty(),
            // Large captures need the adapter's real buffer limits, not WebGPU's defaults.
            required_limits: adapter.limits(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device { adapter: info.name.clone(), msg: e.to_string() })?;
        let uncaptured = Arc::new(Mutex::new(None::<String>));
        let sink = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let mut slot = sink.lock().unwrap_or_else(|p| p.into_inner());
            slot.get_or_insert_with(|| e.to_string());
        }));
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let modules: HashMap<&str, wgpu::ShaderModule> = Shader::ALL
            .iter()
            // The viewer's presentation shader is compiled by the viewer, the run-time path's on
            // first use.
            .filter(|s| !matches!(**s, Shader::Blit | Shader::Live))
            .map(|s| {
                let m = device.create_shader_module(wgpu::ShaderModuleDescriptor {
                    label: Some(s.name()),
                    source: wgpu::ShaderSource::Wgsl(s.source().into()),
                });
                (s.name(), m)
            })
            .collect();
        let pipe = |shader: Shader, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: &modules[shader.name()],
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let pipes = Pipelines {
            preprocess: pipe(Shader::Preprocess, "main"),
            scan_blocks: pipe(Shader::Scan, "scan_blocks"),
            add_sums: pipe(Shader::Scan, "add_sums"),
            radix_count: pipe(Shader::Radix, "count"),
            radix_scatter: pipe(Shader::Radix, "scatter"),
            gather: pipe(Shader::Tiles, "gather"),
            total: pipe(Shader::Tiles, "total"),
            emit: pipe(Shader::Tiles, "emit"),
            ranges: pipe(Shader::Ranges, "main"),
            raster: pipe(Shader::Raster, "main"),
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Wgpu(format!("shader compilation on '{}': {e}", info.name)));
        }
        let timings = std::env::var_os("GTEX_GPU_TIMINGS").filter(|v| v != "0").map(|_| std::time::Instant::now());
        Ok(Gpu { device, queue, instance, adapter, info, pipes, scratch: HashMap::new(), uncaptured, timings, lazy: HashMap::new() })
    }

    /// The compute pipeline of `entry` in `shader`, compiled on first use (shaders the renderer
    /// itself does not need, such as the run-time path's).
    pub(crate) fn pipeline(&mut self, shader: Shader, entry: &'static str) -> Result<wgpu::ComputePipeline, GpuError> {
        if let Some(p) = self.lazy.get(&(shader.name(), entry)) {
            return Ok(p.clone());
        }
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(shader.name()),
            source: wgpu::ShaderSource::Wgsl(shader.source().into()),
        });
        let p = self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(entry),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Wgpu(format!("shader compilation on '{}': {e}", self.info.name)));
        }
        self.lazy.insert((shader.name(), entry), p.clone());
        Ok(p)
    }

    /// "name (backend, device type)" of the adapter in use.
    pub fn adapter_name(&self) -> String {
        format!("{} ({:?}, {:?})", self.info.name, self.info.backend, self.info.device_type)
    }

    /// Uploads `s`. Positions are shifted to their bounding-box centre (in f64) before the f32
    /// upload; rotations are uploaded as stored (unit, x y z w), scales and opacities linear.
    pub fn upload(&self, s: &Splats) -> Result<GpuScene, GpuError> {
        let n = s.len();
        let count = u32::try_from(n).map_err(|_| GpuError::TooLarge(format!("{n} splats")))?;
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for p in &s.positions {
            let p = p.as_dvec3();
            if p.is_finite() {
                lo = lo.min(p);
                hi = hi.max(p);
            }
        }
        let origin = if lo.x <= hi.x { (lo + hi) * 0.5 } else { DVec3::ZERO };
        let pos: Vec<[f32; 4]> = s
            .positions
            .iter()
            .zip(&s.opacities)
            .map(|(p, &o)| {
                let d = p.as_dvec3() - origin;
                [d.x as f32, d.y as f32, d.z as f32, o as f32]
            })
            .collect();
        let rot: Vec<[f32; 4]> = s.rotations.iter().map(|q| q.to_array()).collect();
        let scale: Vec<[f32; 4]> = s.scales.iter().map(|v| [v.x as f32, v.y as f32, v.z as f32, 0.0]).collect();
        let sh_dim = s.sh.per_splat() as u32;
        let sh: &[f32] = bytemuck::cast_slice(&s.sh.coeffs);
        Ok(GpuScene {
            count,
            sh_dim,
            origin,
            pos_opacity: self.storage_buffer("positions", bytemuck::cast_slice(&pos))?,
            rotation: self.storage_buffer("rotations", bytemuck::cast_slice(&rot))?,
            scale: self.storage_buffer("scales", bytemuck::cast_slice(&scale))?,
            sh: self.storage_buffer("sh", bytemuck::cast_slice(sh))?,
        })
    }

    /// Uploads per-splat materials (Phong values, or latents with their decoder's weights) for
    /// [`Gpu::shade`]. A decoder wider than 64 or deeper than 4 layers is refused.
    pub fn upload_materials(&self, m: &crate::core::shading::Materials) -> Result<GpuMaterials, GpuError> {
        use crate::core::texture::MaterialModel;
        let count = u32::try_from(m.values.len()).map_err(|_| GpuError::TooLarge(format!("{} materials", m.values.len())))?;
        let mut dims = [[0u32; 4]; 4];
        let mut weights: Vec<f32> = Vec::new();
        let layers = match &m.model {
            MaterialModel::Phong => 0,
            MaterialModel::Latent(d) => {
                if d.layers.len() > SHADE_MAX_LAYERS || d.layers.iter().any(|l| l.rows > SHADE_MAX_WIDTH) {
                    return Err(GpuError::TooLarge(format!(
                        "a decoder of {} layers up to {} wide (the GPU's shading takes {SHADE_MAX_LAYERS} layers of {SHADE_MAX_WIDTH})",
                        d.layers.len(),
                        d.layers.iter().map(|l| l.rows).max().unwrap_or(0)
                    )));
                }
                for (k, l) in d.layers.iter().enumerate() {
                    dims[k] = [l.rows as u32, l.cols as u32, weights.len() as u32, 0];
                    weights.extend_from_slice(&l.weights);
                }
                d.layers.len() as u32
            }
        };
        Ok(GpuMaterials {
            count,
            latent: matches!(m.model, MaterialModel::Latent(_)),
            dims,
            layers,
            values: self.storage_buffer("materials", bytemuck::cast_slice(&m.values))?,
            weights: self.storage_buffer("decoder weights", bytemuck::cast_slice(&weights))?,
        })
    }

    /// Uploads relightable splats for [`Gpu::shade`]: `s` with degree-0 colour (the shading pass writes
    /// it) and its materials `m`, one row per splat.
    pub fn upload_lit(&self, s: &Splats, m: &crate::core::shading::Materials) -> Result<(GpuScene, GpuMaterials), GpuError> {
        if m.values.len() != s.len() {
            return Err(GpuError::Camera(format!("{} materials for {} splats", m.values.len(), s.len())));
        }
        let flat = Splats {
            positions: s.positions.clone(),
            scales: s.scales.clone(),
            rotations: s.rotations.clone(),
            opacities: s.opacities.clone(),
            sh: crate::core::splats::Sh { degree: 0, coeffs: vec![[0.0; 3]; s.len()] },
            normals: None,
            extra: Vec::new(),
        };
        Ok((self.upload(&flat)?, self.upload_materials(m)?))
    }

    /// The shading pass's uniform for `m`: the light's coefficients and the eye `eye_shifted` (in the
    /// scene's shifted frame), writing `sh_dim` coefficients per splat.
    fn shade_uniform(m: &GpuMaterials, light: &[[f32; 3]], eye_shifted: DVec3, sh_dim: u32) -> ShadeUniform {
        let mut l = [[0.0f32; 4]; 9];
        for (k, c) in light.iter().take(9).enumerate() {
            l[k] = [c[0], c[1], c[2], 0.0];
        }
        let e = eye_shifted;
        ShadeUniform {
            eye: [e.x as f32, e.y as f32, e.z as f32, 0.0],
            count: m.count,
            latent: m.latent as u32,
            sh_dim,
            layers: m.layers,
            dims: m.dims,
            light: l,
        }
    }

    /// Shades `m` under `light` (RGB SH, degree ≤ 2) towards the camera centre `eye` (world) into
    /// `scene`'s colour, as degree-0 SH per splat (its higher coefficients zeroed): the decoder for
    /// latents, then `core::shading::shade` at each splat's own view direction — what
    /// [`crate::render::shaded`] does on the CPU. Run it whenever the camera or the light moves.
    pub fn shade(&mut self, scene: &GpuScene, m: &GpuMaterials, light: &crate::core::splats::Sh, eye: DVec3) -> Result<(), GpuError> {
        if m.count != scene.count {
            return Err(GpuError::Camera(format!("{} materials for {} splats", m.count, scene.count)));
        }
        let pipe = self.pipeline(Shader::Shade, "main")?;
        let u = self.uniform(&Self::shade_uniform(m, &light.coeffs, eye - scene.origin, scene.sh_dim));
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut enc = self.device.create_command_encoder(&Default::default());
        let groups = grid(m.count.div_ceil(WG));
        self.dispatch(&mut enc, &pipe, &[(0, &u), (1, &scene.pos_opacity), (2, &m.values), (3, &m.weights), (4, &scene.sh)], groups);
        self.queue.submit([enc.finish()]);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Wgpu(e.to_string()));
        }
        Ok(())
    }

    /// Each material's Phong values as the shading pass sees them (latents decoded on the GPU).
    pub fn decode(&mut self, m: &GpuMaterials) -> Result<Vec<[f32; crate::core::texture::LATENT_DIM]>, GpuError> {
        use crate::core::texture::LATENT_DIM;
        if m.count == 0 {
            return Ok(Vec::new());
        }
        let pipe = self.pipeline(Shader::Shade, "decode")?;
        // Decoding reads neither positions nor the light.
        let u = self.uniform(&Self::shade_uniform(m, &[], DVec3::ZERO, 1));
        let bytes = m.count as u64 * (LATENT_DIM * 4) as u64;
        let out = self.storage_buffer_sized("decoded", bytes)?;
        let mut enc = self.device.create_command_encoder(&Default::default());
        self.dispatch(&mut enc, &pipe, &[(0, &u), (2, &m.values), (3, &m.weights), (5, &out)], grid(m.count.div_ceil(WG)));
        self.queue.submit([enc.finish()]);
        let back = self.read_back(&[(&out, 0, bytes)])?;
        let v: Vec<f32> = bytemuck::pod_collect_to_vec(&back[0]);
        Ok(v.chunks_exact(LATENT_DIM).map(|c| std::array::from_fn(|k| c[k])).collect())
    }

    /// A storage buffer holding `bytes` (one unused element when empty: zero-sized bindings are
    /// invalid), refused beyond the adapter's binding limit.
    pub(crate) fn storage_buffer(&self, label: &str, bytes: &[u8]) -> Result<wgpu::Buffer, GpuError> {
        self.check_binding(label, bytes.len() as u64)?;
        let padded = [0u8; 16];
        let contents = if bytes.is_empty() { &padded[..] } else { bytes };
        Ok(self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage: storage_usage() }))
    }

    /// An uninitialised storage buffer of `bytes` bytes (at least 16), refused beyond the
    /// adapter's binding limit.
    pub(crate) fn storage_buffer_sized(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer, GpuError> {
        self.check_binding(label, bytes)?;
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16).next_multiple_of(16),
            usage: storage_usage(),
            mapped_at_creation: false,
        }))
    }

    fn check_binding(&self, label: &str, bytes: u64) -> Result<(), GpuError> {
        let limit = self.device.limits().max_storage_buffer_binding_size;
        if bytes > limit {
            return Err(GpuError::TooLarge(format!("{label}: {bytes} bytes exceeds the adapter's storage binding limit of {limit} bytes")));
        }
        Ok(())
    }

    /// A scratch buffer of at least `bytes` bytes, reused across frames (grown, never shrunk).
    pub(crate) fn scratch(&mut self, name: &'static str, bytes: u64, usage: wgpu::BufferUsages) -> wgpu::Buffer {
        let bytes = bytes.max(16).next_multiple_of(16);
        if let Some(b) = self.scratch.get(name) {
            if b.size() >= bytes {
                return b.clone();
            }
        }
        let b = self.device.create_buffer(&wgpu::BufferDescriptor { label: Some(name), size: bytes, usage, mapped_at_creation: false });
        self.scratch.insert(name, b.clone());
        b
    }

    pub(crate) fn uniform<T: bytemuck::Pod>(&self, v: &T) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: None,
            contents: bytemuck::bytes_of(v),
            usage: wgpu::BufferUsages::UNIFORM,
        })
    }

    /// Records one dispatch of `pipe` with `(binding, buffer)` bound in group 0. Each dispatch
    /// gets its own pass, so every read sees the previous dispatch's writes.
    pub(crate) fn dispatch(
        &self,
        enc: &mut wgpu::CommandEncoder,
        pipe: &wgpu::ComputePipeline,
        bind: &[(u32, &wgpu::Buffer)],
        groups: (u32, u32),
    ) {
        if groups.0 == 0 || groups.1 == 0 {
            return;
        }
        let entries: Vec<wgpu::BindGroupEntry> =
            bind.iter().map(|(b, buf)| wgpu::BindGroupEntry { binding: *b, resource: buf.as_entire_binding() }).collect();
        let bg = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipe.get_bind_group_layout(0),
            entries: &entries,
        });
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
        pass.set_pipeline(pipe);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(groups.0, groups.1, 1);
    }

    /// Exclusive prefix sum of `data[..n]` in place (one level per factor of BLOCK).
    pub(crate) fn scan(&mut self, enc: &mut wgpu::CommandEncoder, data: &wgpu::Buffer, n: u32, level: usize) {
        const LEVELS: [&str; 4] = ["scan sums 0", "scan sums 1", "scan sums 2", "scan sums 3"];
        if n == 0 {
            return;
        }
        let blocks = n.div_ceil(BLOCK);
        let sums = self.scratch(LEVELS[level], blocks as u64 * 4, storage_usage());
        let p = self.uniform(&PassUniform { n, shift: 0, blocks, _pad: 0 });
        self.dispatch(enc, &self.pipes.scan_blocks, &[(0, &p), (1, data), (2, &sums)], grid(blocks));
        if blocks > 1 {
            self.scan(enc, &sums, blocks, level + 1);
            self.dispatch(enc, &self.pipes.add_sums, &[(0, &p), (1, data), (2, &sums)], grid(blocks));
        }
    }

    /// Stable LSD radix sort of `keys[0]`/`values[0]` (first `n`) on the low `bits` bits of the
    /// key; returns which of the two buffer pairs holds the result.
    fn sort(&mut self, enc: &mut wgpu::CommandEncoder, keys: [&wgpu::Buffer; 2], values: [&wgpu::Buffer; 2], n: u32, bits: u32) -> usize {
        let passes = bits.div_ceil(4);
        if n <= 1 {
            return 0;
        }
        let blocks = n.div_ceil(RADIX_BLOCK);
        let hist = self.scratch("radix histogram", 16 * blocks as u64 * 4, storage_usage());
        for pass in 0..passes {
            let (src, dst) = ((pass % 2) as usize, 1 - (pass % 2) as usize);
            let p = self.uniform(&PassUniform { n, shift: 4 * pass, blocks, _pad: 0 });
            self.dispatch(enc, &self.pipes.radix_count, &[(0, &p), (1, keys[src]), (3, &hist)], grid(blocks));
            self.scan(enc, &hist, 16 * blocks, 0);
            self.dispatch(
                enc,
                &self.pipes.radix_scatter,
                &[(0, &p), (1, keys[src]), (2, values[src]), (3, &hist), (4, keys[dst]), (5, values[dst])],
                grid(blocks),
            );
        }
        (passes % 2) as usize
    }

    /// Profiling only (see `timings`): runs what `enc` holds and prints how long it took.
    pub(crate) fn checkpoint(&mut self, enc: &mut wgpu::CommandEncoder, stage: &str) {
        if self.timings.is_none() {
            return;
        }
        let done = std::mem::replace(enc, self.device.create_command_encoder(&Default::default()));
        self.queue.submit([done.finish()]);
        let _ = self.device.poll(wgpu::PollType::wait_indefinitely());
        self.lap(stage, "");
    }

    /// Profiling only: prints the time since the last stage ended, and starts the next.
    pub(crate) fn lap(&mut self, stage: &str, detail: &str) {
        if let Some(t0) = self.timings {
            eprintln!("gpu stage {stage:<12} {:8.2} ms{detail}", t0.elapsed().as_secs_f64() * 1e3);
            self.timings = Some(std::time::Instant::now());
        }
    }

    /// Blocks until the queue is idle; reports errors wgpu raised outside a scope.
    pub(crate) fn wait(&self) -> Result<(), GpuError> {
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Wgpu(e.to_string()))?;
        if let Some(e) = self.uncaptured.lock().unwrap_or_else(|p| p.into_inner()).take() {
            return Err(GpuError::Wgpu(e));
        }
        Ok(())
    }

    /// Reads a scene's positions (in world units, the origin added back) and opacities back, e.g.
    /// to frame a camera on splats made on the GPU.
    pub fn read_positions(&mut self, scene: &GpuScene) -> Result<(Vec<glam::Vec3>, Vec<f64>), GpuError> {
        if scene.count == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        let back = self.read_back(&[(&scene.pos_opacity, 0, scene.count as u64 * 16)])?;
        let v: Vec<f32> = bytemuck::pod_collect_to_vec(&back[0]);
        let o = scene.origin;
        Ok(v.chunks_exact(4)
            .map(|c| (glam::DVec3::new(c[0] as f64 + o.x, c[1] as f64 + o.y, c[2] as f64 + o.z).as_vec3(), c[3] as f64))
            .unzip())
    }

    /// Reads `bytes` bytes of each buffer from `offset` (both multiples of 4) back to the host,
    /// in one submission.
    pub(crate) fn read_back(&mut self, srcs: &[(&wgpu::Buffer, u64, u64)]) -> Result<Vec<Vec<u8>>, GpuError> {
        const STAGING: [&str; 2] = ["readback 0", "readback 1"];
        let mut enc = self.device.create_command_encoder(&Default::default());
        let mut staged = Vec::with_capacity(srcs.len());
        for (k, &(src, offset, bytes)) in srcs.iter().enumerate() {
            let bytes = bytes.next_multiple_of(4).max(4);
            let staging = self.scratch(STAGING[k], bytes, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
            enc.copy_buffer_to_buffer(src, offset, &staging, 0, bytes);
            staged.push((staging, bytes));
        }
        self.queue.submit([enc.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        for (staging, bytes) in &staged {
            let tx = tx.clone();
            staging.map_async(wgpu::MapMode::Read, 0..*bytes, move |r| {
                let _ = tx.send(r);
            });
        }
        self.wait()?;
        for _ in &staged {
            rx.recv().map_err(|e| GpuError::Wgpu(e.to_string()))?.map_err(|e| GpuError::Wgpu(e.to_string()))?;
        }
        staged
            .iter()
            .map(|(staging, bytes)| {
                let out = staging.get_mapped_range(0..*bytes).map_err(|e| GpuError::Wgpu(e.to_string()))?.to_vec();
                staging.unmap();
                Ok(out)
            })
            .collect()
    }

    /// Renders `scene` through `cam` and reads the frame back.
    pub fn render(&mut self, scene: &GpuScene, cam: &Camera, opt: &RenderOptions) -> Result<Frame, GpuError> {
        self.render_over(scene, cam, opt, None)
    }

    /// [`Gpu::render`] over an opaque base mesh rasterized with the same camera
    /// ([`crate::render::mesh::rasterize`]), as [`crate::render::cpu::render_over`] composites it.
    pub fn render_over(
        &mut self,
        scene: &GpuScene,
        cam: &Camera,
        opt: &RenderOptions,
        base: Option<&crate::render::mesh::MeshLayer>,
    ) -> Result<Frame, GpuError> {
        let img = self.render_to_gpu(scene, cam, opt, base)?;
        let (w, h) = (img.width as usize, img.height as usize);
        let back = self.read_back(&[(&img.color, 0, (w * h * 16) as u64), (&img.depth, 0, (w * h * 4) as u64)])?;
        // Copied into f32 vectors: the byte vectors carry no alignment guarantee for a cast.
        let color: Vec<f32> = bytemuck::pod_collect_to_vec(&back[0][..w * h * 16]);
        let depth: Vec<f32> = bytemuck::pod_collect_to_vec(&back[1][..w * h * 4]);
        Ok(Frame {
            width: w,
            height: h,
            rgb: color.chunks_exact(4).map(|c| [c[0], c[1], c[2]]).collect(),
            alpha: color.chunks_exact(4).map(|c| c[3]).collect(),
            depth,
        })
    }

    /// Renders and waits for the GPU to finish, leaving the frame on the GPU (what an
    /// interactive frame costs; [`Gpu::render`] adds the read-back).
    pub fn draw(&mut self, scene: &GpuScene, cam: &Camera, opt: &RenderOptions) -> Result<(), GpuError> {
        self.render_to_gpu(scene, cam, opt, None)?;
        self.wait()
    }

    /// Renders into the scratch colour and depth buffers without reading them back.
    pub(crate) fn render_to_gpu(
        &mut self,
        scene: &GpuScene,
        cam: &Camera,
        opt: &RenderOptions,
        base: Option<&crate::render::mesh::MeshLayer>,
    ) -> Result<GpuImage, GpuError> {
        cam.validate().map_err(|e| GpuError::Camera(e.to_string()))?;
        if let Some(l) = base.filter(|l| (l.width, l.height) != (cam.width as usize, cam.height as usize)) {
            return Err(GpuError::Camera(format!(
                "the base mesh layer is {}×{} and the camera {}×{}",
                l.width, l.height, cam.width, cam.height
            )));
        }
        // The surface's colour and depth per pixel (+inf where there is none), or one unused entry.
        let surface: Vec<[f32; 4]> = match base {
            Some(l) => l.rgb.iter().zip(&l.depth).map(|(c, &d)| [c[0], c[1], c[2], d]).collect(),
            None => vec![[0.0; 4]],
        };
        let surface = self.storage_buffer("base mesh surface", bytemuck::cast_slice(&surface))?;
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let result = self.record_frame(scene, cam, opt, &surface, base.is_some());
        let oom = pollster::block_on(oom.pop());
        let validation = pollster::block_on(validation.pop());
        if let Some(e) = oom {
            return Err(GpuError::TooLarge(e.to_string()));
        }
        if let Some(e) = validation {
            return Err(GpuError::Wgpu(e.to_string()));
        }
        result
    }

    fn record_frame(
        &mut self,
        scene: &GpuScene,
        cam: &Camera,
        opt: &RenderOptions,
        surface: &wgpu::Buffer,
        has_surface: bool,
    ) -> Result<GpuImage, GpuError> {
        let (w, h) = (cam.width, cam.height);
        if w > 65535 || h > 65535 {
            // raster.wgsl packs footprint bounds into 16 bits.
            return Err(GpuError::TooLarge(format!("{w}×{h} pixels: the GPU renderer takes images up to 65535 on a side")));
        }
        let t = TILE as u32;
        let (tiles_x, tiles_y) = (w.div_ceil(t), h.div_ceil(t));
        let n_tiles = tiles_x * tiles_y;
        let n = scene.count;
        // World → camera with the scene's origin shift folded in, composed in f64.
        let view = cam.world_to_camera * DMat4::from_translation(scene.origin);
        let centre = cam.center() - scene.origin;
        let frame = FrameUniform {
            view: view.to_cols_array_2d().map(|c| c.map(|v| v as f32)),
            centre: [centre.x as f32, centre.y as f32, centre.z as f32, 0.0],
            focal: [cam.fx as f32, cam.fy as f32, cam.cx as f32, cam.cy as f32],
            width: w,
            height: h,
            tiles_x,
            tiles_y,
            count: n,
            sh_dim: scene.sh_dim,
            _pad0: 0,
            _pad1: 0,
            lim_x: (1.3 * 0.5 * w as f64 / cam.fx) as f32,
            lim_y: (1.3 * 0.5 * h as f64 / cam.fy) as f32,
            near: opt.near as f32,
            dilation: opt.dilation,
            // w = 1: a base mesh's surface is bound (raster.wgsl).
            background: [opt.background[0], opt.background[1], opt.background[2], if has_surface { 1.0 } else { 0.0 }],
        };
        let fu = self.uniform(&frame);
        let nn = n.max(1) as u64;
        let projected = self.scratch("projected", nn * std::mem::size_of::<ProjectedGpu>() as u64, storage_usage());
        let keys = [self.scratch("depth keys a", nn * 4, storage_usage()), self.scratch("depth keys b", nn * 4, storage_usage())];
        let vals = [self.scratch("depth values a", nn * 4, storage_usage()), self.scratch("depth values b", nn * 4, storage_usage())];
        let touched = self.scratch("tiles touched", nn * 4, storage_usage());
        let offsets = self.scratch("tile offsets", nn * 4, storage_usage());
        let total = self.scratch("entry total", 16, storage_usage());
        let ranges = self.scratch("tile ranges", n_tiles as u64 * 8, storage_usage());
        let color = self.scratch("color", w as u64 * h as u64 * 16, storage_usage());
        let depth = self.scratch("depth", w as u64 * h as u64 * 4, storage_usage());

        let mut entries = 0u32;
        let mut sorted = 0usize;
        if n > 0 {
            let mut enc = self.device.create_command_encoder(&Default::default());
            self.dispatch(
                &mut enc,
                &self.pipes.preprocess,
                &[
                    (0, &fu),
                    (1, &scene.pos_opacity),
                    (2, &scene.rotation),
                    (3, &scene.scale),
                    (4, &scene.sh),
                    (5, &projected),
                    (6, &keys[0]),
                    (7, &vals[0]),
                    (8, &touched),
                ],
                grid(n.div_ceil(WG)),
            );
            self.checkpoint(&mut enc, "preprocess");
            sorted = self.sort(&mut enc, [&keys[0], &keys[1]], [&vals[0], &vals[1]], n, 32);
            self.checkpoint(&mut enc, "depth sort");
            let p = self.uniform(&PassUniform::over(n));
            let sv = &vals[sorted];
            self.dispatch(&mut enc, &self.pipes.gather, &[(1, &p), (3, sv), (4, &touched), (5, &offsets)], grid(n.div_ceil(WG)));
            self.scan(&mut enc, &offsets, n, 0);
            self.dispatch(&mut enc, &self.pipes.total, &[(1, &p), (3, sv), (4, &touched), (5, &offsets), (8, &total)], (1, 1));
            self.queue.submit([enc.finish()]);
            let back = self.read_back(&[(&total, 0, 4)])?;
            entries = u32::from_le_bytes([back[0][0], back[0][1], back[0][2], back[0][3]]);
            if self.timings.is_some() {
                self.lap("count tiles", &format!(" ({entries} entries)"));
            }
        }
        let limit = self.device.limits().max_storage_buffer_binding_size;
        if entries as u64 * 4 > limit {
            return Err(GpuError::TooLarge(format!(
                "{entries} tile entries exceed the adapter's storage binding limit of {limit} bytes (render smaller, or from farther)"
            )));
        }
        let em = entries.max(1) as u64;
        let tkeys = [self.scratch("tile keys a", em * 4, storage_usage()), self.scratch("tile keys b", em * 4, storage_usage())];
        let tvals = [self.scratch("tile values a", em * 4, storage_usage()), self.scratch("tile values b", em * 4, storage_usage())];
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.clear_buffer(&ranges, 0, None);
        let mut tile_sorted = 0;
        if entries > 0 {
            let p = self.uniform(&PassUniform::over(n));
            let sv = &vals[sorted];
            self.dispatch(
                &mut enc,
                &self.pipes.emit,
                &[(0, &fu), (1, &p), (2, &projected), (3, sv), (4, &touched), (5, &offsets), (6, &tkeys[0]), (7, &tvals[0])],
                grid(n.div_ceil(WG)),
            );
            self.checkpoint(&mut enc, "emit");
            // Tile ids 0..n_tiles, plus the sentinel n_tiles (see tiles.wgsl).
            let bits = 32 - n_tiles.leading_zeros();
            tile_sorted = self.sort(&mut enc, [&tkeys[0], &tkeys[1]], [&tvals[0], &tvals[1]], entries, bits);
            self.checkpoint(&mut enc, "tile sort");
            let pe = self.uniform(&PassUniform::over(entries));
            self.dispatch(
                &mut enc,
                &self.pipes.ranges,
                &[(0, &pe), (1, &tkeys[tile_sorted]), (2, &ranges), (3, &fu)],
                grid(entries.div_ceil(WG)),
            );
        }
        self.dispatch(
            &mut enc,
            &self.pipes.raster,
            &[(0, &fu), (1, &projected), (2, &tvals[tile_sorted]), (3, &ranges), (4, &color), (5, &depth), (6, surface)],
            (tiles_x, tiles_y),
        );
        self.checkpoint(&mut enc, "raster");
        self.queue.submit([enc.finish()]);
        Ok(GpuImage { color, depth, width: w, height: h })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wgpu::naga;

    /// Every struct the host uploads has the same member offsets and size in Rust and in WGSL.
    #[test]
    fn wgsl_layouts_match() {
        let mut found = std::collections::HashSet::new();
        for shader in [Shader::Preprocess, Shader::Blit, Shader::Live, Shader::Shade] {
            let module = naga::front::wgsl::parse_str(&shader.source()).expect("WGSL parses");
            let mut layouter = naga::proc::Layouter::default();
            layouter.update(module.to_ctx()).expect("layout");
            for (name, size, members) in layout::described() {
                let Some((handle, ty)) = module.types.iter().find(|(_, t)| t.name.as_deref() == Some(name)) else {
                    continue;
                };
                found.insert(name);
                let naga::TypeInner::Struct { members: wm, span } = &ty.inner else { panic!("{name} is not a struct") };
                assert_eq!(*span as usize, size, "{name}: WGSL size {span} vs Rust {size}");
                assert_eq!(layouter[handle].size as usize, size);
                assert_eq!(wm.len(), members.len(), "{name}: member count");
                for (w, (rname, off)) in wm.iter().zip(&members) {
                    assert_eq!(w.name.as_deref(), Some(*rname), "{name}: member order");
                    assert_eq!(w.offset as usize, *off, "{name}.{rname}: WGSL offset {} vs Rust {off}", w.offset);
                }
            }
        }
        for (name, _, _) in layout::described() {
            assert!(found.contains(name), "{name} is in no shader");
        }
    }

    /// Every shader is valid WGSL for naga (what wgpu compiles on every backend).
    #[test]
    fn shaders_validate() {
        for shader in Shader::ALL {
            let module = naga::front::wgsl::parse_str(&shader.source())
                .unwrap_or_else(|e| panic!("{}: {}", shader.name(), e.emit_to_string(&shader.source())));
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
                .validate(&module)
                .unwrap_or_else(|e| panic!("{}: {}", shader.name(), e.emit_to_string(&shader.source())));
        }
    }
}
