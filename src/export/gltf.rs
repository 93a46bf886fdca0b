//! `KHR_gaussian_splatting` (glTF 2.0, release candidate): writer and reader.
//!
//! One mesh holds the splats as a single POINTS primitive with the extension object
//! `{"kernel": "ellipse", "colorSpace": "srgb_rec709_display"}` and the attributes `POSITION`,
//! `KHR_gaussian_splatting:ROTATION` (x, y, z, w unit quaternion), `:SCALE` (linear),
//! `:OPACITY` (linear, [0, 1]) and `:SH_DEGREE_l_COEF_n` (RGB of coefficient n of degree l,
//! n = 0..2l in the order m = −l..l, which is the 3DGS basis order), plus a `COLOR_0` fallback
//! (linear RGB of the DC colour, alpha = opacity) for viewers without the extension. A base mesh,
//! when given, is a separate mesh of triangles (three.js refuses meshes that mix the two).
//!
//! **Axes.** glTF is +Y up, right-handed. Captures in the common right-down-forward frame of 3DGS
//! trainers convert with a 180° turn about Z ([`Axes::RdfToGltf`]), applied to positions,
//! rotations and SH; bakes are already in their mesh's frame ([`Axes::AsIs`]).

use super::glb::{self, Builder};
use crate::convention::{dc_to_color, sh_coeffs};
use crate::mesh::Mesh;
use crate::sh::ShRotation;
use crate::splats::{Sh, Splats};
use glam::{DMat3, DMat4, DQuat, DVec3, Quat, Vec3};
use serde_json::{json, Value};

const EXT: &str = "KHR_gaussian_splatting";

/// The frame conversion applied on export.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
pub enum Axes {
    /// Write positions as they are.
    #[default]
    AsIs,
    /// Right-down-forward capture frame → glTF (180° about Z).
    RdfToGltf,
}

impl Axes {
    fn rotation(self) -> Option<DMat3> {
        match self {
            Axes::AsIs => None,
            Axes::RdfToGltf => Some(DMat3::from_diagonal(DVec3::new(-1.0, -1.0, 1.0))),
        }
    }
}

/// Export settings.
#[derive(Clone, Debug, Default)]
pub struct ExportOptions<'a> {
    pub axes: Axes,
    /// SH degree to write: `None` = automatic (drop bands with negligible energy).
    pub sh_degree: Option<u8>,
    /// The unbaked texture behind a bake, written as the `GTEX_gaussian_texture` extension.
    pub texture: Option<TextureExtension<'a>>,
    /// Rotation as normalized i16 and opacity as normalized u16 instead of f32.
    pub quantize: bool,
}

/// Name of gtex's own extension (see docs/GTEX_gaussian_texture.md).
pub const GTEX_EXT: &str = "GTEX_gaussian_texture";

/// What `GTEX_gaussian_texture` carries: the exemplar, how to synthesize from it, and at what
/// density the base mesh's UVs (its TEXCOORD_0, the atlas the bake used) read it.
#[derive(Clone, Debug)]
pub struct TextureExtension<'a> {
    pub texture: &'a crate::texture::GaussianTexture,
    pub synthesis: crate::synth::SynthParams,
    /// Texels per UV unit of the synthesized texture.
    pub resolution: usize,
    /// World size of one texel.
    pub texel_size: f64,
}

/// What the export wrote.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct ExportReport {
    pub splats: usize,
    pub sh_degree: u8,
    /// Share of the SH energy (sum of squared coefficients, DC included) in the dropped bands.
    pub dropped_sh_energy: f64,
    pub triangles: usize,
    pub bytes: usize,
}

fn srgb_to_linear(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// The highest SH band worth writing: every band above it holds less than 1e-4 of the energy.
pub fn auto_sh_degree(sh: &Sh) -> u8 {
    let per = sh.per_splat();
    let mut band = vec![0.0f64; sh.degree as usize + 1];
    for c in sh.coeffs.chunks_exact(per) {
        for (l, e) in crate::sh::band_energy(c).iter().enumerate() {
            band[l] += e;
        }
    }
    let total: f64 = band.iter().sum::<f64>().max(1e-300);
    let mut d = sh.degree;
    while d > 0 && band[d as usize] / total < 1e-4 {
        d -= 1;
    }
    d
}

/// Writes `splats` (and an optional base mesh) as GLB.
pub fn write_glb(splats: &Splats, mesh: Option<&Mesh>, opt: &ExportOptions, w: &mut dyn std::io::Write) -> std::io::Result<ExportReport> {
    let (b, doc, mut rep) = build(splats, mesh, opt);
    let mut out = Vec::new();
    b.finish(doc, &mut out)?;
    w.write_all(&out)?;
    rep.bytes = out.len();
    Ok(rep)
}

/// Writes `splats` (and an optional base mesh) as JSON glTF to `json`, returning the bytes of the
/// external buffer `bin_name` that the caller writes beside it.
pub fn write_gltf(
    splats: &Splats,
    mesh: Option<&Mesh>,
    opt: &ExportOptions,
    bin_name: &str,
    json: &mut dyn std::io::Write,
) -> std::io::Result<(ExportReport, Vec<u8>)> {
    let (b, doc, mut rep) = build(splats, mesh, opt);
    let bin = b.finish_gltf(doc, bin_name, json)?;
    rep.bytes = bin.len();
    Ok((rep, bin))
}

fn build(splats: &Splats, mesh: Option<&Mesh>, opt: &ExportOptions) -> (Builder, Value, ExportReport) {
    let n = splats.len();
    let per_in = splats.sh.per_splat();
    let degree = opt.sh_degree.unwrap_or_else(|| auto_sh_degree(&splats.sh)).min(splats.sh.degree);
    let per = sh_coeffs(degree);
    let rot = opt.axes.rotation();
    let (rq, shr) = match rot {
        Some(r) => (Some(DQuat::from_mat3(&r)), Some(ShRotation::new(r))),
        None => (None, None),
    };
    let mut pos = Vec::with_capacity(3 * n);
    let mut quat = Vec::with_capacity(4 * n);
    let mut scale = Vec::with_capacity(3 * n);
    let mut opac = Vec::with_capacity(n);
    let mut colour = Vec::with_capacity(4 * n);
    let mut coeffs: Vec<Vec<f32>> = vec![Vec::with_capacity(3 * n); per];
    let (mut kept_e, mut all_e) = (0.0f64, 0.0f64);
    let mut c = vec![[0.0f32; 3]; per_in];
    for i in 0..n {
        let mut p = splats.positions[i];
        let mut q = splats.rotations[i];
        c.copy_from_slice(splats.sh.of(i));
        if let (Some(r), Some(rq), Some(shr)) = (rot, rq, &shr) {
            p = (r * p.as_dvec3()).as_vec3();
            q = (rq * q.as_dquat()).normalize().as_quat();
            shr.apply(&mut c);
        }
        pos.extend(p.to_array());
        quat.extend(q.to_array()); // glam order is x, y, z, w, as the extension wants
        scale.extend(splats.scales[i].as_vec3().to_array());
        opac.push(splats.opacities[i] as f32);
        colour.extend(c[0].map(|v| srgb_to_linear(dc_to_color(v))));
        colour.push(splats.opacities[i] as f32);
        for (k, col) in coeffs.iter_mut().enumerate() {
            col.extend(c[k]);
        }
        for (k, v) in c.iter().enumerate() {
            let e: f64 = v.iter().map(|x| (*x as f64).powi(2)).sum();
            all_e += e;
            if k < per {
                kept_e += e;
            }
        }
    }
    let mut b = Builder::default();
    let mut attrs = serde_json::Map::new();
    attrs.insert("POSITION".into(), json!(b.floats(&pos, 3, "VEC3", true)));
    if opt.quantize {
        attrs.insert(format!("{EXT}:ROTATION"), json!(b.normalized(&quat, 4, "VEC4", true)));
    } else {
        attrs.insert(format!("{EXT}:ROTATION"), json!(b.floats(&quat, 4, "VEC4", false)));
    }
    attrs.insert(format!("{EXT}:SCALE"), json!(b.floats(&scale, 3, "VEC3", false)));
    if opt.quantize {
        attrs.insert(format!("{EXT}:OPACITY"), json!(b.normalized(&opac, 1, "SCALAR", false)));
    } else {
        attrs.insert(format!("{EXT}:OPACITY"), json!(b.floats(&opac, 1, "SCALAR", false)));
    }
    for l in 0..=degree as usize {
        for m in 0..(2 * l + 1) {
            let k = l * l + m;
            attrs.insert(format!("{EXT}:SH_DEGREE_{l}_COEF_{m}"), json!(b.floats(&coeffs[k], 3, "VEC3", false)));
        }
    }
    attrs.insert("COLOR_0".into(), json!(b.floats(&colour, 4, "VEC4", false)));
    let splat_mesh = json!({"name": "gaussian splats", "primitives": [{
        "attributes": attrs, "mode": 0,
        "extensions": {EXT: {"kernel": "ellipse", "colorSpace": "srgb_rec709_display"}}
    }]});
    let mut meshes = vec![splat_mesh];
    let mut nodes = vec![json!({"name": "splats", "mesh": 0})];
    let mut triangles = 0;
    if let Some(m) = mesh {
        meshes.push(base_mesh(m, &mut b));
        nodes.push(json!({"name": "base mesh", "mesh": 1}));
        triangles = m.triangles.len();
    }
    let mut doc = json!({
        "asset": {"version": "2.0", "generator": concat!("gtex ", env!("CARGO_PKG_VERSION"))},
        "extensionsUsed": [EXT],
        "scene": 0,
        "scenes": [{"nodes": (0..nodes.len()).collect::<Vec<_>>()}],
        "nodes": nodes,
        "meshes": meshes,
    });
    if let (Some(t), true) = (&opt.texture, mesh.is_some()) {
        doc["extensions"] = json!({GTEX_EXT: texture_extension(t, &mut b)});
        doc["extensionsUsed"] = json!([EXT, GTEX_EXT]);
    }
    let rep = ExportReport {
        splats: n,
        sh_degree: degree,
        dropped_sh_energy: if all_e > 0.0 { 1.0 - kept_e / all_e } else { 0.0 },
        triangles,
        bytes: 0,
    };
    (b, doc, rep)
}

/// The `GTEX_gaussian_texture` object: exemplar texel data as accessors (layer-major, row-major
/// within a layer, texture units), synthesis parameters, density, and the base mesh (node 1,
/// TEXCOORD_0).
fn texture_extension(t: &TextureExtension, b: &mut Builder) -> Value {
    use crate::texture::Appearance;
    let tex = t.texture;
    let flat3 = |v: &[Vec3]| v.iter().flat_map(|x| x.to_array()).collect::<Vec<f32>>();
    let offsets = b.floats(&flat3(&tex.offsets), 3, "VEC3", false);
    let scales = b.floats(&flat3(&tex.scales), 3, "VEC3", false);
    let rot: Vec<f32> = tex.rotations.iter().flat_map(|q| q.to_array()).collect();
    let rotations = b.floats(&rot, 4, "VEC4", false);
    let opacities = b.floats(&tex.opacities, 1, "SCALAR", false);
    let appearance = match &tex.appearance {
        Appearance::Sh(sh) => {
            let per = sh.per_splat();
            let coeffs: Vec<usize> = (0..per)
                .map(|k| {
                    let v: Vec<f32> = (0..tex.texel_count()).flat_map(|i| sh.coeffs[i * per + k]).collect();
                    b.floats(&v, 3, "VEC3", false)
                })
                .collect();
            json!({"kind": "sh", "shDegree": sh.degree, "shCoefficients": coeffs})
        }
        Appearance::Latent(m) => {
            let f: Vec<f32> = m.features.iter().flatten().copied().collect();
            let feats = b.floats(&f, 1, "SCALAR", false);
            let dec: Vec<Value> = m.decoder.layers.iter().map(|d| json!({"rows": d.rows, "cols": d.cols, "weights": d.weights})).collect();
            json!({"kind": "latent", "latentDim": crate::texture::LATENT_DIM, "latents": feats, "decoder": dec,
                "lightShDegree": m.light.degree, "light": m.light.coeffs.iter().flatten().collect::<Vec<_>>()})
        }
    };
    let p = &t.synthesis;
    json!({
        "exemplar": {
            "layers": tex.layers, "height": tex.height, "width": tex.width, "thickness": tex.thickness,
            "offsets": offsets, "scales": scales, "rotations": rotations, "opacities": opacities,
            "appearance": appearance,
        },
        "synthesis": {
            "method": p.method, "seed": p.seed, "patchSize": p.patch_size, "sharpness": p.sharpness,
            "randomness": p.randomness, "opacityThreshold": p.opacity_threshold,
        },
        "resolution": t.resolution,
        "texelSize": t.texel_size,
        "node": 1,
        "texCoord": 0,
    })
}

/// Reads `GTEX_gaussian_texture` back: the exemplar and the synthesis parameters, if present.
pub fn read_texture_extension(
    bytes: &[u8],
) -> Result<Option<(crate::texture::GaussianTexture, crate::synth::SynthParams, usize, f64)>, String> {
    use crate::texture::{Appearance, GaussianTexture};
    let (doc, bin) = glb::parse(bytes)?;
    let Some(e) = doc["extensions"].get(GTEX_EXT) else { return Ok(None) };
    let x = &e["exemplar"];
    let dim = |k: &str| x[k].as_u64().map(|v| v as usize).filter(|&v| v > 0 && v <= 1 << 16).ok_or(format!("{GTEX_EXT}: bad '{k}'"));
    let (layers, height, width) = (dim("layers")?, dim("height")?, dim("width")?);
    let thickness = x["thickness"].as_f64().ok_or(format!("{GTEX_EXT}: bad 'thickness'"))? as f32;
    let n = layers * height * width;
    let get = |v: &Value, c: usize| -> Result<Vec<f32>, String> {
        let d = accessor_f32(&doc, &bin, v, c)?;
        if d.len() != n * c {
            return Err(format!("{GTEX_EXT}: accessor has {} values, expected {}", d.len(), n * c));
        }
        Ok(d)
    };
    let a = &x["appearance"];
    let degree = a["shDegree"].as_u64().unwrap_or(0).min(3) as u8;
    let mut tex = GaussianTexture::empty(layers, height, width, thickness, degree);
    let (o, s, r, op) = (get(&x["offsets"], 3)?, get(&x["scales"], 3)?, get(&x["rotations"], 4)?, get(&x["opacities"], 1)?);
    for i in 0..n {
        tex.offsets[i] = Vec3::new(o[3 * i], o[3 * i + 1], o[3 * i + 2]);
        tex.scales[i] = Vec3::new(s[3 * i], s[3 * i + 1], s[3 * i + 2]);
        tex.rotations[i] = Quat::from_xyzw(r[4 * i], r[4 * i + 1], r[4 * i + 2], r[4 * i + 3]);
        tex.opacities[i] = op[i];
    }
    if a["kind"] != "sh" {
        return Err(format!("{GTEX_EXT}: only SH appearance is read back so far"));
    }
    let per = sh_coeffs(degree);
    let acc = a["shCoefficients"].as_array().ok_or(format!("{GTEX_EXT}: no shCoefficients"))?;
    if acc.len() != per {
        return Err(format!("{GTEX_EXT}: {} SH coefficient accessors for degree {degree}", acc.len()));
    }
    let mut coeffs = vec![[0.0f32; 3]; n * per];
    for (k, v) in acc.iter().enumerate() {
        let d = get(v, 3)?;
        for i in 0..n {
            coeffs[i * per + k] = [d[3 * i], d[3 * i + 1], d[3 * i + 2]];
        }
    }
    tex.appearance = Appearance::Sh(Sh { degree, coeffs });
    let sp = &e["synthesis"];
    let method: crate::synth::Method = serde_json::from_value(sp["method"].clone()).map_err(|e| format!("{GTEX_EXT}: method: {e}"))?;
    let f = |k: &str| sp[k].as_f64().map(|v| v as f32).ok_or(format!("{GTEX_EXT}: synthesis '{k}' missing"));
    let params = crate::synth::SynthParams {
        method,
        seed: sp["seed"].as_u64().unwrap_or(0) as u32,
        patch_size: f("patchSize")?,
        sharpness: f("sharpness")?,
        randomness: f("randomness")?,
        opacity_threshold: f("opacityThreshold")?,
    };
    Ok(Some((tex, params, e["resolution"].as_u64().unwrap_or(0) as usize, e["texelSize"].as_f64().unwrap_or(0.0))))
}

/// Adds `m` as a triangle mesh (vertices split where a position carries several UVs).
fn base_mesh(m: &Mesh, b: &mut Builder) -> Value {
    let mut key: std::collections::HashMap<(u32, u32), u32> = Default::default();
    let (mut pos, mut uv, mut idx) = (Vec::new(), Vec::new(), Vec::new());
    for (t, tri) in m.triangles.iter().enumerate() {
        for k in 0..3 {
            let uvi = m.uv_triangles.as_ref().map_or(u32::MAX, |u| u[t][k]);
            let v = *key.entry((tri[k], uvi)).or_insert_with(|| {
                pos.extend(m.positions[tri[k] as usize].as_vec3().to_array());
                if uvi != u32::MAX {
                    uv.extend(m.uvs[uvi as usize].as_vec2().to_array());
                }
                (pos.len() / 3 - 1) as u32
            });
            idx.push(v);
        }
    }
    // Smooth normals: area-weighted face normals summed per position (so UV seams stay smooth).
    let mut acc = vec![DVec3::ZERO; m.positions.len()];
    for (t, tri) in m.triangles.iter().enumerate() {
        let c = m.cross(t);
        for &v in tri {
            acc[v as usize] += c;
        }
    }
    let mut normals = vec![0.0f32; pos.len()];
    for (&(p, _), &v) in &key {
        let n = acc[p as usize].normalize_or(DVec3::Y).as_vec3();
        normals[3 * v as usize..3 * v as usize + 3].copy_from_slice(&n.to_array());
    }
    let mut attrs = serde_json::Map::new();
    attrs.insert("POSITION".into(), json!(b.floats(&pos, 3, "VEC3", true)));
    attrs.insert("NORMAL".into(), json!(b.floats(&normals, 3, "VEC3", false)));
    if !uv.is_empty() {
        attrs.insert("TEXCOORD_0".into(), json!(b.floats(&uv, 2, "VEC2", false)));
    }
    let i = b.indices(&idx);
    json!({"name": "base mesh", "primitives": [{"attributes": attrs, "indices": i, "mode": 4}]})
}

/// Writes a triangle mesh alone as GLB.
pub fn write_mesh_glb(m: &Mesh, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let mut b = Builder::default();
    let mesh = base_mesh(m, &mut b);
    let doc = json!({"asset": {"version": "2.0", "generator": "gtex"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}], "meshes": [mesh]});
    b.finish(doc, w)
}

fn accessor_f32(doc: &Value, bin: &[u8], idx: &Value, comps: usize) -> Result<Vec<f32>, String> {
    let i = idx.as_u64().ok_or("attribute is not an accessor index")? as usize;
    let a = doc["accessors"].get(i).ok_or(format!("accessor {i} does not exist"))?;
    let count = a["count"].as_u64().ok_or(format!("accessor {i} has no count"))? as usize;
    let ctype = a["componentType"].as_u64().unwrap_or(0);
    let normalized = a["normalized"].as_bool().unwrap_or(false);
    let size = match ctype {
        5126 => 4,
        5120 | 5121 => 1,
        5122 | 5123 => 2,
        _ => return Err(format!("accessor {i}: component type {ctype} is not supported")),
    };
    if ctype != 5126 && !normalized {
        return Err(format!("accessor {i}: integer components must be normalized"));
    }
    let v = a["bufferView"].as_u64().ok_or(format!("accessor {i} has no buffer view (sparse accessors are not supported)"))? as usize;
    let view = doc["bufferViews"].get(v).ok_or(format!("buffer view {v} does not exist"))?;
    if view["buffer"].as_u64().unwrap_or(0) != 0 {
        return Err("only the GLB's own buffer is supported".into());
    }
    let base = view["byteOffset"].as_u64().unwrap_or(0) as usize + a["byteOffset"].as_u64().unwrap_or(0) as usize;
    let stride = view["byteStride"].as_u64().map(|s| s as usize).unwrap_or(size * comps);
    let need = if count == 0 { 0 } else { base + stride * (count - 1) + size * comps };
    if need > bin.len() || need > base + view["byteLength"].as_u64().unwrap_or(0) as usize + a["byteOffset"].as_u64().unwrap_or(0) as usize
    {
        return Err(format!("accessor {i} reads past its buffer"));
    }
    let mut out = Vec::with_capacity(count * comps);
    for e in 0..count {
        for c in 0..comps {
            let o = base + e * stride + c * size;
            let s = &bin[o..o + size];
            out.push(match ctype {
                5126 => f32::from_le_bytes([s[0], s[1], s[2], s[3]]),
                5120 => (s[0] as i8 as f32 / 127.0).max(-1.0),
                5121 => s[0] as f32 / 255.0,
                5122 => (i16::from_le_bytes([s[0], s[1]]) as f32 / 32767.0).max(-1.0),
                _ => u16::from_le_bytes([s[0], s[1]]) as f32 / 65535.0,
            });
        }
    }
    Ok(out)
}

fn node_matrix(n: &Value) -> DMat4 {
    if let Some(m) = n["matrix"].as_array() {
        let v: Vec<f64> = m.iter().filter_map(|x| x.as_f64()).collect();
        if let Ok(a) = <[f64; 16]>::try_from(v) {
            return DMat4::from_cols_array(&a);
        }
    }
    let arr =
        |k: &str, d: &[f64]| -> Vec<f64> { n[k].as_array().map(|a| a.iter().filter_map(|x| x.as_f64()).collect()).unwrap_or(d.to_vec()) };
    let t = arr("translation", &[0.0, 0.0, 0.0]);
    let r = arr("rotation", &[0.0, 0.0, 0.0, 1.0]);
    let s = arr("scale", &[1.0, 1.0, 1.0]);
    if t.len() != 3 || r.len() != 4 || s.len() != 3 {
        return DMat4::IDENTITY;
    }
    DMat4::from_scale_rotation_translation(
        DVec3::new(s[0], s[1], s[2]),
        DQuat::from_xyzw(r[0], r[1], r[2], r[3]).normalize(),
        DVec3::new(t[0], t[1], t[2]),
    )
}

/// Reads every `KHR_gaussian_splatting` primitive of a GLB (node transforms applied; a node's
/// scale must be uniform to be applied to the Gaussians' scales).
pub fn read_glb(bytes: &[u8]) -> Result<Splats, String> {
    let (doc, bin) = glb::parse(bytes)?;
    read_doc(&doc, &bin)
}

/// Reads a JSON `.gltf` whose one buffer is an external file next to it (`uri`).
pub fn read_gltf(path: &std::path::Path) -> Result<Splats, String> {
    let text = std::fs::read(path).map_err(|e| e.to_string())?;
    let doc: Value = serde_json::from_slice(&text).map_err(|e| format!("glTF JSON: {e}"))?;
    let uri = doc["buffers"][0]["uri"].as_str().ok_or("the glTF has no external buffer (embedded data: URIs are not read)")?;
    if uri.starts_with("data:") || uri.contains("..") || uri.contains('/') && uri.starts_with('/') {
        return Err(format!("buffer uri '{uri}' is not a file beside the .gltf"));
    }
    let bin_path = path.parent().unwrap_or(std::path::Path::new(".")).join(uri);
    let bin = std::fs::read(&bin_path).map_err(|e| format!("{}: {e}", bin_path.display()))?;
    read_doc(&doc, &bin)
}

fn read_doc(doc: &Value, bin: &[u8]) -> Result<Splats, String> {
    let mut parts: Vec<(usize, DMat4)> = Vec::new();
    let nodes = doc["nodes"].as_array().cloned().unwrap_or_default();
    let scene = doc["scene"].as_u64().unwrap_or(0) as usize;
    let roots: Vec<usize> = doc["scenes"][scene]["nodes"]
        .as_array()
        .map(|a| a.iter().filter_map(|x| x.as_u64().map(|v| v as usize)).collect())
        .unwrap_or_else(|| (0..nodes.len()).collect());
    let mut stack: Vec<(usize, DMat4, usize)> = roots.into_iter().map(|n| (n, DMat4::IDENTITY, 0)).collect();
    while let Some((ni, parent, depth)) = stack.pop() {
        let n = nodes.get(ni).ok_or(format!("node {ni} does not exist"))?;
        if depth > 64 {
            return Err("node hierarchy is too deep (a cycle?)".into());
        }
        let world = parent * node_matrix(n);
        if let Some(m) = n["mesh"].as_u64() {
            parts.push((m as usize, world));
        }
        for c in n["children"].as_array().into_iter().flatten() {
            if let Some(c) = c.as_u64() {
                stack.push((c as usize, world, depth + 1));
            }
        }
    }
    parts.sort_by_key(|p| p.0);
    let mut out: Option<Splats> = None;
    for (mi, world) in parts {
        let mesh = doc["meshes"].get(mi).ok_or(format!("mesh {mi} does not exist"))?;
        for prim in mesh["primitives"].as_array().into_iter().flatten() {
            if prim["extensions"].get(EXT).is_none() {
                continue;
            }
            if prim["mode"].as_u64() != Some(0) {
                return Err(format!("a {EXT} primitive must have mode POINTS (0)"));
            }
            let a = &prim["attributes"];
            let get = |name: &str, comps: usize| accessor_f32(&doc, &bin, &a[name], comps).map_err(|e| format!("{name}: {e}"));
            let pos = get("POSITION", 3)?;
            let n = pos.len() / 3;
            let rot = get(&format!("{EXT}:ROTATION"), 4)?;
            let scl = get(&format!("{EXT}:SCALE"), 3)?;
            let opa = get(&format!("{EXT}:OPACITY"), 1)?;
            let mut degree = 0u8;
            while degree < 3 && a.get(format!("{EXT}:SH_DEGREE_{}_COEF_0", degree + 1)).is_some() {
                degree += 1;
            }
            let per = sh_coeffs(degree);
            let mut sh: Vec<Vec<f32>> = Vec::with_capacity(per);
            for l in 0..=degree as usize {
                for m in 0..(2 * l + 1) {
                    sh.push(get(&format!("{EXT}:SH_DEGREE_{l}_COEF_{m}"), 3)?);
                }
            }
            if rot.len() != 4 * n || scl.len() != 3 * n || opa.len() != n || sh.iter().any(|c| c.len() != 3 * n) {
                return Err(format!("{EXT} attributes have different counts"));
            }
            let (sc, r, t) = world.to_scale_rotation_translation();
            let uniform = (sc.x - sc.y).abs() <= 1e-9 * sc.x.abs() && (sc.x - sc.z).abs() <= 1e-9 * sc.x.abs();
            if !uniform {
                return Err("a node with non-uniform scale carries splats; that cannot be applied to Gaussians".into());
            }
            let identity = world == DMat4::IDENTITY;
            let shr = (!identity).then(|| ShRotation::new(DMat3::from_quat(r)));
            let s = out.get_or_insert_with(|| Splats { sh: Sh { degree, coeffs: Vec::new() }, ..Default::default() });
            if s.sh.degree != degree {
                return Err("splat primitives with different SH degrees".into());
            }
            for i in 0..n {
                let p = Vec3::new(pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]);
                let q = Quat::from_xyzw(rot[4 * i], rot[4 * i + 1], rot[4 * i + 2], rot[4 * i + 3]);
                let scale = glam::DVec3::new(scl[3 * i] as f64, scl[3 * i + 1] as f64, scl[3 * i + 2] as f64);
                let mut c: Vec<[f32; 3]> = sh.iter().map(|col| [col[3 * i], col[3 * i + 1], col[3 * i + 2]]).collect();
                if identity {
                    s.positions.push(p);
                    s.rotations.push(q);
                    s.scales.push(scale);
                } else {
                    s.positions.push(world.transform_point3(p.as_dvec3()).as_vec3());
                    s.rotations.push((r * q.as_dquat()).normalize().as_quat());
                    s.scales.push(scale * sc.x.abs());
                    if let Some(shr) = &shr {
                        shr.apply(&mut c);
                    }
                    let _ = t;
                }
                s.opacities.push(opa[i] as f64);
                s.sh.coeffs.extend(c);
            }
        }
    }
    out.ok_or(format!("the file has no {EXT} primitive"))
}
