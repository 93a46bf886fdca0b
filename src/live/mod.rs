//! The run-time path (the paper's real-time claim): synthesis (Sec. 3.3) and mapping (eq. 3) of a
//! bake's Gaussians on the GPU, straight from the unbaked texture and the base mesh, feeding the
//! renderer's sort and raster passes with no CPU bake in between.
//!
//! **What stays on the CPU, once per mesh and density.** [`bake::layout`] (the resolution and UV
//! scale, with every check the CPU bake makes), each triangle's [`bake::TriangleMap`] (corners,
//! normal, S^t, R^t, its UV neighbours and, for SH degree ≥ 1, the SH rotation's band matrices),
//! and the texel list:
//! the covered texels of every triangle in the CPU bake's order (the same top-left rasterization).
//! The exemplar is uploaded as it is stored, with the synthesizer's tables
//! ([`Synthesizer::port_tables`](crate::synth::Synthesizer::port_tables): layer means, the lag sampler as integer thresholds).
//!
//! **What the GPU does** (`shaders/live.wgsl`): one thread per listed texel computes its patch
//! (the same PCG2D hash and triangle grid), blends each layer with the paper's rules and maps it;
//! a first dispatch counts the Gaussians each texel keeps (opacity ≥ the cut), an exclusive scan
//! gives their offsets, and a second dispatch writes them, so the splats come out in exactly the
//! CPU bake's order, transparent ones never written. Texel parameters equal the CPU's to f32
//! rounding (the CPU maps in f64), and every patch choice is identical (integer hash and
//! thresholds). The one place f32 can choose differently is [`bake::locate`]'s walk: a Gaussian
//! whose UV lies within rounding of a triangle edge may be mapped by the triangle across it,
//! where eq. 3 jumps by the two normals' offsets at its height (measured: 0–4 in 150 000). Changing the seed or the synthesis parameters re-runs only the two dispatches;
//! changing the density rebuilds the texel list.
//!
//! With `GTEX_GPU_TIMINGS=1` the stages (`live count`, `live scan`, `live emit`) print their
//! times like the renderer's.

use crate::bake::{self, BakeOptions, TriangleMap};
use crate::core::convention::sh_coeffs;
use crate::core::geometry::raster;
use crate::core::mesh::Mesh;
use crate::core::sh::ShRotation;
use crate::core::texture::{Appearance, GaussianTexture};
use crate::error::{Error, GpuError};
use crate::render::gpu::layout::LiveUniform;
use crate::render::gpu::shaders::Shader;
use crate::render::gpu::{grid, Gpu, GpuScene, WG};
use crate::synth::Synthesizer;
use glam::{DVec2, DVec3};
use serde::Serialize;
use wgpu::util::DeviceExt;

/// Floats per triangle in the SH rotation table (bands 1–3: 9 + 25 + 49).
const SH_ROT: usize = 83;

/// Counts and times of one run of the run-time path.
#[derive(Clone, Debug, Default, Serialize)]
pub struct LiveReport {
    pub triangles: usize,
    pub degenerate_triangles: usize,
    /// Texels per UV unit.
    pub resolution: usize,
    /// The world length per texel asked for (the layout's default when none was).
    pub texel_size: f64,
    pub layers: usize,
    /// Entries of the texel list (covered texels).
    pub texels: usize,
    /// Texel-layers synthesized (texels × layers).
    pub texel_layers: usize,
    /// Gaussians written (opacity ≥ the cut).
    pub gaussians: usize,
    /// Building the texel list and triangle tables on the CPU, and uploading them.
    pub prepare_ms: f64,
    /// Synthesis and mapping on the GPU (both dispatches, the scan and the count's read-back).
    pub synth_ms: f64,
}

/// A texture laid out on a mesh, resident on the GPU: what [`LiveSource::synthesize`] runs on.
pub struct LiveSource {
    uniform: LiveUniform,
    exemplar: [wgpu::Buffer; 2],
    tables: [wgpu::Buffer; 3],
    texels: wgpu::Buffer,
    tris: wgpu::Buffer,
    sh_rot: wgpu::Buffer,
    origin: DVec3,
    report: LiveReport,
}

/// Lays `tex` out on `mesh` (which must have UVs) as the CPU bake with `opt` would, and uploads
/// everything the GPU needs. `resolution` overrides the resolution the texel size gives (a bake
/// GLB stores the one its bake used).
pub fn prepare(
    gpu: &mut Gpu,
    mesh: &Mesh,
    tex: &GaussianTexture,
    opt: &BakeOptions,
    resolution: Option<usize>,
) -> Result<LiveSource, Error> {
    let t0 = std::time::Instant::now();
    let Appearance::Sh(sh) = &tex.appearance else {
        return Err(Error::Usage("the run-time path synthesizes SH textures only (this one has latent appearance)".into()));
    };
    // The coordinates the CPU bake with `opt` synthesizes at (chart-aligned or the mesh's own).
    let (mesh, _) = bake::synthesis_mesh(mesh, opt);
    let mesh = &*mesh;
    let mut lay = bake::layout(mesh, tex, opt.texel_size)?;
    let texel_size = lay.texel_size;
    if let Some(r) = resolution.filter(|&r| r != lay.resolution) {
        // Laid out again at the texel size that gives exactly `r`, so every check of the layout
        // (resolution range, UV box bound) applies to the stored resolution too.
        lay = bake::layout(mesh, tex, Some(lay.uv_scale / r.max(1) as f64))?;
        lay.resolution = r.max(1);
        lay.thickness = tex.grid().uv_thickness(lay.resolution);
    }
    let res = lay.resolution;
    let syn = Synthesizer::new(tex, opt.synth.clone(), res)?;
    let pt = syn.port_tables();
    let per = sh_coeffs(sh.degree);
    let (lo, hi) = mesh.bounds();
    let origin = (lo + hi) * 0.5;
    // Texel list and triangle tables, in the CPU bake's order.
    let rf = res as f64;
    let mut texels: Vec<[u32; 4]> = Vec::new();
    let mut tris: Vec<[f32; 4]> = Vec::new();
    let mut sh_rot: Vec<f32> = Vec::new();
    let mut cells = Vec::new();
    let mut report = LiveReport { triangles: mesh.triangles.len(), resolution: res, texel_size, layers: tex.layers, ..Default::default() };
    // Every non-degenerate triangle gets a table entry (a Gaussian can reach one whose own UV
    // covers no texel centre), numbered in mesh order.
    let maps: Vec<Option<TriangleMap>> = (0..mesh.triangles.len()).map(|ti| TriangleMap::new(mesh, &lay, ti)).collect();
    report.degenerate_triangles = maps.iter().filter(|m| m.is_none()).count();
    let mut table_id = vec![u32::MAX; maps.len()];
    let mut next = 0u32;
    for (ti, m) in maps.iter().enumerate() {
        if m.is_some() {
            table_id[ti] = next;
            next += 1;
        }
    }
    // Neighbour ids travel as exact f32 integers: at most 2^24 triangles.
    if next as usize > 1 << 24 {
        return Err(GpuError::TooLarge(format!("{next} triangles (the run-time path holds at most 2^24)")).into());
    }
    let neighbours = bake::charts::uv_neighbours(mesh);
    for (ti, m) in maps.iter().enumerate() {
        let Some(m) = m else { continue };
        let id = table_id[ti];
        cells.clear();
        raster(m.t.map(|p| p * rf), &mut cells);
        for &(i, j) in &cells {
            if i < 0 || j < 0 || i > u32::MAX as i64 || j > u32::MAX as i64 {
                continue;
            }
            texels.push([id, i as u32, j as u32, 0]);
        }
        // Corner k's w: the table id of the triangle across the edge opposite it that `locate`
        // walks to (−1: none).
        let nb = |k: usize| {
            let t = neighbours[ti][k];
            if t == u32::MAX || table_id[t as usize] == u32::MAX {
                -1.0
            } else {
                table_id[t as usize] as f32
            }
        };
        let v = |p: DVec3, k: usize| {
            let d = p - origin;
            [d.x as f32, d.y as f32, d.z as f32, nb(k)]
        };
        let n = m.normal;
        let q = m.rq;
        let t = |p: DVec2| [p.x as f32, p.y as f32];
        let [t0, t1, t2] = m.t.map(t);
        tris.extend([
            v(m.v[0], 0),
            v(m.v[1], 1),
            v(m.v[2], 2),
            [n.x as f32, n.y as f32, n.z as f32, m.st as f32],
            [q.x as f32, q.y as f32, q.z as f32, q.w as f32],
            [t0[0], t0[1], t1[0], t1[1]],
            [t2[0], t2[1], m.inv_cross as f32, 0.0],
            match m.mirror {
                Some(r) => [r.x as f32, r.y as f32, 1.0, 0.0],
                None => [0.0; 4],
            },
        ]);
        if per > 1 {
            let bands = ShRotation::new(m.rt).band_matrices();
            debug_assert_eq!(bands.len(), SH_ROT);
            sh_rot.extend(bands.iter().map(|&x| x as f32));
        }
    }
    report.texels = texels.len();
    report.texel_layers = texels.len() * tex.layers;
    let n_texels = u32::try_from(texels.len()).map_err(|_| GpuError::TooLarge(format!("{} texels", texels.len())))?;
    // Exemplar: per texel-layer [offset, opacity], [ln scale, 0], rotation; SH as stored.
    let geom: Vec<[f32; 4]> = (0..tex.texel_count())
        .flat_map(|k| {
            let (o, s, r) = (tex.offsets[k], pt.log_scales[k], tex.rotations[k]);
            [[o.x, o.y, o.z, tex.opacities[k]], [s.x, s.y, s.z, 0.0], r.to_array()]
        })
        .collect();
    let p = &opt.synth;
    let flags = pt.repeat as u32
        | (pt.autocov as u32) << 1
        | (pt.variance_preserving as u32) << 2
        | (pt.random_all as u32) << 3
        | (!pt.snap.is_empty() as u32) << 4;
    // The structure snap travels behind the lags in the same buffer (entry n_lags + y·W + x).
    let lags_and_snap: Vec<[i32; 2]> = pt.lags.iter().chain(&pt.snap).copied().collect();
    let uniform = LiveUniform {
        ex_w: tex.width as u32,
        ex_h: tex.height as u32,
        layers: tex.layers as u32,
        per: per as u32,
        flags,
        seed: p.seed,
        n_lags: pt.lags.len() as u32,
        texels: n_texels,
        lag_max: pt.lag_max,
        random_below: pt.random_below,
        groups_x: 0,
        _pad0: 0,
        patch_size: pt.patch,
        sharpness: p.sharpness,
        om: p.opacity_threshold,
        min_opacity: opt.min_opacity,
        unit: pt.unit,
        half_x: pt.half.x,
        half_y: pt.half.y,
        half_z: pt.half.z,
        limit: pt.limit,
        res: res as f32,
        layer_height: (lay.thickness / tex.layers as f64) as f32,
        _pad1: 0.0,
    };
    let make = |label: &str, bytes: &[u8]| gpu.storage_buffer(label, bytes);
    let source = LiveSource {
        uniform,
        exemplar: [make("live exemplar", bytemuck::cast_slice(&geom))?, make("live exemplar sh", bytemuck::cast_slice(&sh.coeffs))?],
        tables: [
            make("live means", bytemuck::cast_slice(&pt.means))?,
            make("live lags", bytemuck::cast_slice(&lags_and_snap))?,
            make("live lag thresholds", bytemuck::cast_slice(&pt.lag_thresholds))?,
        ],
        texels: make("live texels", bytemuck::cast_slice(&texels))?,
        tris: make("live triangles", bytemuck::cast_slice(&tris))?,
        sh_rot: make("live sh rotations", bytemuck::cast_slice(&sh_rot))?,
        origin,
        report: LiveReport { prepare_ms: t0.elapsed().as_secs_f64() * 1e3, ..report },
    };
    Ok(source)
}

impl LiveSource {
    /// The counts of the layout (no Gaussians yet).
    pub fn report(&self) -> &LiveReport {
        &self.report
    }

    /// Changes the synthesis seed (the next [`Self::synthesize`] uses it).
    pub fn set_seed(&mut self, seed: u32) {
        self.uniform.seed = seed;
    }

    pub fn seed(&self) -> u32 {
        self.uniform.seed
    }

    /// Synthesizes and maps every Gaussian on the GPU: a scene ready for [`Gpu::render`].
    pub fn synthesize(&self, gpu: &mut Gpu) -> Result<(GpuScene, LiveReport), GpuError> {
        let t0 = std::time::Instant::now();
        let validation = gpu.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let oom = gpu.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let result = self.run(gpu);
        let oom = pollster::block_on(oom.pop());
        let validation = pollster::block_on(validation.pop());
        if let Some(e) = oom {
            return Err(GpuError::Wgpu(format!("out of GPU memory in the run-time path: {e}")));
        }
        if let Some(e) = validation {
            return Err(GpuError::Wgpu(format!("the run-time path: {e}")));
        }
        let scene = result?;
        let report = LiveReport { gaussians: scene.len(), synth_ms: t0.elapsed().as_secs_f64() * 1e3, ..self.report.clone() };
        Ok((scene, report))
    }

    fn run(&self, gpu: &mut Gpu) -> Result<GpuScene, GpuError> {
        let n = self.uniform.texels;
        let per = self.uniform.per as u64;
        let count_pipe = gpu.pipeline(Shader::Live, "count")?;
        let emit_pipe = gpu.pipeline(Shader::Live, "emit")?;
        let u = gpu.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("live uniform"),
            contents: bytemuck::bytes_of(&self.uniform),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        // One more count than texels, left 0: after the exclusive scan it holds the total.
        let counts = gpu.storage_buffer_sized("live counts", (n as u64 + 1) * 4)?;
        let groups = grid(n.div_ceil(WG));
        let bind = |counts: &wgpu::Buffer, out: [&wgpu::Buffer; 4]| -> Vec<(u32, wgpu::Buffer)> {
            vec![
                (0, u.clone()),
                (1, self.exemplar[0].clone()),
                (2, self.exemplar[1].clone()),
                (3, self.tables[0].clone()),
                (4, self.tables[1].clone()),
                (5, self.tables[2].clone()),
                (6, self.texels.clone()),
                (7, self.tris.clone()),
                (8, self.sh_rot.clone()),
                (9, counts.clone()),
                (10, out[0].clone()),
                (11, out[1].clone()),
                (12, out[2].clone()),
                (13, out[3].clone()),
            ]
        };
        let mut enc = gpu.device.create_command_encoder(&Default::default());
        let b = bind(&counts, [&counts, &counts, &counts, &counts]);
        // `count` reads neither the colours nor the SH rotations and writes no splat: its
        // (derived) layout has only the bindings it uses.
        const COUNT_BINDINGS: [u32; 8] = [0, 1, 3, 4, 5, 6, 7, 9];
        let refs: Vec<(u32, &wgpu::Buffer)> = b.iter().filter(|(k, _)| COUNT_BINDINGS.contains(k)).map(|(k, v)| (*k, v)).collect();
        gpu.dispatch(&mut enc, &count_pipe, &refs, groups);
        gpu.checkpoint(&mut enc, "live count");
        gpu.scan(&mut enc, &counts, n + 1, 0);
        gpu.checkpoint(&mut enc, "live scan");
        gpu.queue.submit([enc.finish()]);
        // One small synchronisation: the total sizes the output.
        let back = gpu.read_back(&[(&counts, n as u64 * 4, 4)])?;
        let total = u32::from_le_bytes([back[0][0], back[0][1], back[0][2], back[0][3]]);
        let t = total as u64;
        let pos = gpu.storage_buffer_sized("positions", t * 16)?;
        let rot = gpu.storage_buffer_sized("rotations", t * 16)?;
        let scale = gpu.storage_buffer_sized("scales", t * 16)?;
        let sh = gpu.storage_buffer_sized("sh", t * per * 12)?;
        let mut enc = gpu.device.create_command_encoder(&Default::default());
        let b = bind(&counts, [&pos, &rot, &scale, &sh]);
        let refs: Vec<(u32, &wgpu::Buffer)> = b.iter().map(|(k, v)| (*k, v)).collect();
        gpu.dispatch(&mut enc, &emit_pipe, &refs, groups);
        gpu.checkpoint(&mut enc, "live emit");
        gpu.queue.submit([enc.finish()]);
        gpu.wait()?;
        Ok(GpuScene { count: total, sh_dim: per as u32, origin: self.origin, pos_opacity: pos, rotation: rot, scale, sh })
    }
}

/// The viewer's live source (`gtex view --live`): a texture on a mesh, synthesized on the GPU,
/// with keys for the seed (`[` and `]`) and the density (`-` coarser, `=` or `+` finer, by 1.25×
/// in texel size). A seed change re-runs the two dispatches; a density change also rebuilds the
/// texel list on the CPU.
#[cfg(feature = "view")]
pub struct LiveView<'a> {
    pub mesh: &'a Mesh,
    pub texture: &'a GaussianTexture,
    pub options: BakeOptions,
    /// The resolution to use until the density is changed (a bake GLB's own).
    pub resolution: Option<usize>,
    source: Option<LiveSource>,
}

#[cfg(feature = "view")]
impl<'a> LiveView<'a> {
    pub fn new(mesh: &'a Mesh, texture: &'a GaussianTexture, options: BakeOptions, resolution: Option<usize>) -> LiveView<'a> {
        LiveView { mesh, texture, options, resolution, source: None }
    }

    /// The texel size in use: the prepared layout's.
    fn texel_size(&self) -> f64 {
        self.source.as_ref().map_or(self.options.texel_size.unwrap_or(0.0), |s| s.report.texel_size)
    }
}

#[cfg(feature = "view")]
impl crate::render::gpu::view::LiveScene for LiveView<'_> {
    fn build(&mut self, gpu: &mut Gpu) -> Result<(GpuScene, String), GpuError> {
        if self.source.is_none() {
            let s = prepare(gpu, self.mesh, self.texture, &self.options, self.resolution).map_err(|e| GpuError::Wgpu(e.to_string()))?;
            self.source = Some(s);
        }
        let Some(src) = self.source.as_mut() else { unreachable!("prepared above") };
        src.set_seed(self.options.synth.seed);
        let (scene, rep) = src.synthesize(gpu)?;
        let status = format!(
            "seed {} ([ ]), texel {:.4} (- +), {} texels × {} layers, synthesis {:.1} ms",
            self.options.synth.seed,
            self.texel_size(),
            rep.texels,
            rep.layers,
            rep.synth_ms
        );
        Ok((scene, status))
    }

    fn key(&mut self, key: &str) -> bool {
        match key {
            "[" => self.options.synth.seed = self.options.synth.seed.wrapping_sub(1),
            "]" => self.options.synth.seed = self.options.synth.seed.wrapping_add(1),
            "-" | "=" | "+" => {
                let t = self.texel_size() * if key == "-" { 1.25 } else { 0.8 };
                self.options.texel_size = Some(t);
                self.resolution = None;
                self.source = None;
            }
            _ => return false,
        }
        true
    }
}
