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

use super::container::Builder;
use super::document::{Components, Document};
use super::extension::{self, TextureExtension};
use super::mesh::base_mesh;
use crate::core::convention::{dc_to_color, sh_coeffs};
use crate::core::mesh::Mesh;
use crate::core::sh::ShRotation;
use crate::core::splats::{Sh, ShPolicy, Splats};
use crate::error::ParseError;
use glam::{DMat3, DMat4, DQuat, DVec3, Quat, Vec3};
use serde_json::{json, Value};

/// The extension this module reads and writes.
pub const EXT: &str = "KHR_gaussian_splatting";

/// SPZ inside glTF (Khronos draft, PR KhronosGroup/glTF#2531): the primitive's
/// `KHR_gaussian_splatting` object carries `{"extensions": {SPZ_EXT: {"bufferView": N}}}`, view N
/// holding an SPZ file, and the attributes keep their accessors with `count` (and `POSITION`'s
/// min/max) but no `bufferView`: the data is the payload's. The payload is in SPZ's own RUB frame,
/// which is glTF's turned 180° about +Y (the spec asks writers to pack from glTF's LUF), so
/// positions, rotations and SH are turned on the way in and out ([`GLTF_TO_SPZ`]).
pub const SPZ_EXT: &str = "KHR_gaussian_splatting_compression_spz_2";

/// The SPZ version of payloads written: the extension builds on the SPZ library 2.0, whose
/// files are versions 2 and 3 (gzip); version 4 (ZSTD) is not allowed there.
pub const SPZ_PAYLOAD_VERSION: u32 = 3;

/// glTF (+X left… as the SPZ library names it, LUF) ↔ SPZ's RUB: 180° about +Y, its own inverse.
pub const GLTF_TO_SPZ: DMat3 = DMat3::from_cols(DVec3::NEG_X, DVec3::Y, DVec3::NEG_Z);

/// How a glTF's splat attributes are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// Accessors (float, or quantized with `quantize`).
    #[default]
    None,
    /// An SPZ payload ([`SPZ_EXT`]).
    Spz,
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Compression, String> {
        match s {
            "none" => Ok(Compression::None),
            "spz" => Ok(Compression::Spz),
            _ => Err(format!("'{s}' is not a compression (none or spz)")),
        }
    }
}

impl std::fmt::Display for Compression {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Compression::None => "none",
            Compression::Spz => "spz",
        })
    }
}

/// `s` turned by the proper rotation `m` (positions, rotations and SH).
fn turned(s: &Splats, m: DMat3) -> Splats {
    let q = DQuat::from_mat3(&m);
    let shr = ShRotation::new(m);
    let mut t = Splats {
        positions: s.positions.iter().map(|p| (m * p.as_dvec3()).as_vec3()).collect(),
        rotations: s.rotations.iter().map(|r| (q * r.as_dquat()).normalize().as_quat()).collect(),
        scales: s.scales.clone(),
        opacities: s.opacities.clone(),
        sh: s.sh.clone(),
        normals: None,
        extra: Vec::new(),
    };
    let per = t.sh.per_splat();
    for c in t.sh.coeffs.chunks_exact_mut(per) {
        shr.apply(c);
    }
    t
}

/// The frame conversion applied on export.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Axes {
    /// Write positions as they are.
    #[default]
    AsIs,
    /// Right-down-forward capture frame → glTF (180° about Z).
    RdfToGltf,
}

impl std::str::FromStr for Axes {
    type Err = String;
    fn from_str(s: &str) -> Result<Axes, String> {
        match s {
            "as-is" => Ok(Axes::AsIs),
            "rdf-to-gltf" => Ok(Axes::RdfToGltf),
            _ => Err(format!("'{s}' is not an axes conversion (as-is or rdf-to-gltf)")),
        }
    }
}

impl Axes {
    pub(crate) fn rotation(self) -> Option<DMat3> {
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
    /// Which SH bands to write.
    pub sh: ShPolicy,
    /// The unbaked texture behind a bake, written as the `GTEX_gaussian_texture` extension.
    pub texture: Option<TextureExtension<'a>>,
    /// `KHR_mesh_quantization` where `KHR_gaussian_splatting` allows it: positions as normalized
    /// i16 over the splats' bounding cube (dequantized by the splat node's translation and uniform
    /// scale), scales as normalized u16 in that node's units (larger ones clamped: see
    /// [`ExportReport::clamped_scales`]), rotations as normalized i16, opacities and `COLOR_0` as
    /// normalized u16. SH coefficients stay float: the extension allows no other type for them.
    pub quantize: bool,
    /// The splats as an SPZ payload ([`SPZ_EXT`]) instead of accessors (`quantize` then does not apply).
    pub compress: Compression,
    /// Bits of the higher SH bands in an SPZ payload.
    pub spz_sh_bits: super::super::spz::ShBits,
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
    /// With `quantize`: scales beyond the quantization cube's half side (the largest a normalized
    /// scale holds), written at it.
    pub clamped_scales: usize,
}

use crate::core::convention::srgb_to_linear;

/// Writes `splats` (and an optional base mesh) as GLB.
pub fn write_glb(splats: &Splats, mesh: Option<&Mesh>, opt: &ExportOptions, w: &mut dyn std::io::Write) -> std::io::Result<ExportReport> {
    let (b, doc, mut rep) = build(splats, mesh, opt).map_err(std::io::Error::other)?;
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
    let (b, doc, mut rep) = build(splats, mesh, opt).map_err(std::io::Error::other)?;
    let bin = b.finish_gltf(doc, bin_name, json)?;
    rep.bytes = bin.len();
    Ok((rep, bin))
}

fn build(splats: &Splats, mesh: Option<&Mesh>, opt: &ExportOptions) -> Result<(Builder, Value, ExportReport), String> {
    let n = splats.len();
    let per_in = splats.sh.per_splat();
    let degree = opt.sh.degree_for(&splats.sh);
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
    }
    let mut b = Builder::default();
    let mut attrs = serde_json::Map::new();
    let mut prim_ext = json!({"kernel": "ellipse", "colorSpace": "srgb_rec709_display"});
    if opt.compress == Compression::Spz {
        // The payload: the splats as written here (SH cut to `degree`), turned by the axes
        // conversion and then into SPZ's frame in one rotation.
        let mut t = splats.clone();
        t.sh.truncate(degree);
        let m = GLTF_TO_SPZ * rot.unwrap_or(DMat3::IDENTITY);
        let payload = super::super::spz::encode(
            &turned(&t, m),
            &super::super::spz::SpzOptions { version: SPZ_PAYLOAD_VERSION, sh_bits: opt.spz_sh_bits },
        )
        .map_err(|e| e.0)?;
        let view = b.view(&payload, None);
        prim_ext["extensions"] = json!({SPZ_EXT: {"bufferView": view}});
        // Bounds of the positions as the payload decodes them (to 1/4096), so they hold every one.
        let stored: Vec<f32> = pos.iter().map(|&v| super::super::spz::stored_position(v)).collect();
        attrs.insert("POSITION".into(), json!(b.placeholder(&stored, 3, "VEC3", true)));
        attrs.insert(format!("{EXT}:ROTATION"), json!(b.placeholder(&quat, 4, "VEC4", false)));
        attrs.insert(format!("{EXT}:SCALE"), json!(b.placeholder(&scale, 3, "VEC3", false)));
        attrs.insert(format!("{EXT}:OPACITY"), json!(b.placeholder(&opac, 1, "SCALAR", false)));
        for l in 0..=degree as usize {
            for m in 0..(2 * l + 1) {
                let k = l * l + m;
                attrs.insert(format!("{EXT}:SH_DEGREE_{l}_COEF_{m}"), json!(b.placeholder(&coeffs[k], 3, "VEC3", false)));
            }
        }
        attrs.insert("COLOR_0".into(), json!(b.placeholder(&colour, 4, "VEC4", false)));
    }
    // KHR_mesh_quantization: positions over the bounding cube, centre `qc` and half side `qs`;
    // scales in that cube's units, at least one step (a flat axis stays a very thin one).
    let quantized = opt.compress == Compression::None && opt.quantize;
    let (mut qc, mut qs) = ([0.0f64; 3], 1.0f64);
    if quantized && n > 0 {
        let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
        for p in pos.chunks_exact(3) {
            for c in 0..3 {
                lo[c] = lo[c].min(p[c] as f64);
                hi[c] = hi[c].max(p[c] as f64);
            }
        }
        qc = [0, 1, 2].map(|c| 0.5 * (lo[c] + hi[c]));
        let half = (0..3).map(|c| 0.5 * (hi[c] - lo[c])).fold(0.0, f64::max);
        qs = if half > 0.0 && half.is_finite() { half } else { 1.0 };
    }
    let local_scale: Vec<f32> =
        if quantized { scale.iter().map(|&v| ((v as f64 / qs) as f32).max(1.0 / 65535.0)).collect() } else { Vec::new() };
    let clamped_scales = local_scale.chunks_exact(3).filter(|v| v.iter().any(|&x| x > 1.0)).count();
    if opt.compress == Compression::None {
        let position = if quantized {
            let q: Vec<f32> = pos.chunks_exact(3).flat_map(|p| [0, 1, 2].map(|c| ((p[c] as f64 - qc[c]) / qs) as f32)).collect();
            b.normalized_bounded(&q, 3, "VEC3", true)
        } else {
            b.floats(&pos, 3, "VEC3", true)
        };
        attrs.insert("POSITION".into(), json!(position));
        let rotation = if quantized { b.normalized(&quat, 4, "VEC4", true) } else { b.floats(&quat, 4, "VEC4", false) };
        attrs.insert(format!("{EXT}:ROTATION"), json!(rotation));
        let scales = if quantized { b.normalized(&local_scale, 3, "VEC3", false) } else { b.floats(&scale, 3, "VEC3", false) };
        attrs.insert(format!("{EXT}:SCALE"), json!(scales));
        let opacity = if quantized { b.normalized(&opac, 1, "SCALAR", false) } else { b.floats(&opac, 1, "SCALAR", false) };
        attrs.insert(format!("{EXT}:OPACITY"), json!(opacity));
        // SH stays float either way: the extension allows no other type.
        for l in 0..=degree as usize {
            for m in 0..(2 * l + 1) {
                let k = l * l + m;
                attrs.insert(format!("{EXT}:SH_DEGREE_{l}_COEF_{m}"), json!(b.floats(&coeffs[k], 3, "VEC3", false)));
            }
        }
        let fallback = if quantized { b.normalized(&colour, 4, "VEC4", false) } else { b.floats(&colour, 4, "VEC4", false) };
        attrs.insert("COLOR_0".into(), json!(fallback));
    }
    let splat_mesh = json!({"name": "gaussian splats", "primitives": [{
        "attributes": attrs, "mode": 0,
        "extensions": {EXT: prim_ext}
    }]});
    let mut meshes = vec![splat_mesh];
    let mut nodes = vec![if quantized {
        // The node dequantizes the positions (and holds the scales' unit).
        json!({"name": "splats", "mesh": 0, "translation": qc, "scale": [qs, qs, qs]})
    } else {
        json!({"name": "splats", "mesh": 0})
    }];
    let mut triangles = 0;
    if let Some(m) = mesh {
        meshes.push(base_mesh(m, opt.texture.as_ref().and_then(|t| t.synthesis_uvs), &mut b));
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
        doc["extensions"] =
            json!({extension::NAME: extension::write(t, &mut b, (opt.compress == Compression::Spz).then_some(opt.spz_sh_bits))});
        doc["extensionsUsed"] = json!([EXT, extension::NAME]);
    }
    if quantized {
        // Integer positions are not glTF 2.0 without it.
        if let Some(u) = doc["extensionsUsed"].as_array_mut() {
            u.push(json!("KHR_mesh_quantization"));
        }
        doc["extensionsRequired"] = json!(["KHR_mesh_quantization"]);
    }
    if opt.compress == Compression::Spz {
        // Without the extension a reader finds accessors without data: nothing to fall back to.
        if let Some(u) = doc["extensionsUsed"].as_array_mut() {
            u.push(json!(SPZ_EXT));
        }
        doc["extensionsRequired"] = json!([EXT, SPZ_EXT]);
    }
    let rep = ExportReport {
        splats: n,
        sh_degree: degree,
        dropped_sh_energy: splats.sh.dropped_energy(degree),
        triangles,
        bytes: 0,
        clamped_scales,
    };
    Ok((b, doc, rep))
}

/// Reads every `KHR_gaussian_splatting` primitive of a document (node transforms applied; a
/// node's scale must be uniform to be applied to the Gaussians' scales), in mesh order.
pub fn read(doc: &Document) -> Result<Splats, ParseError> {
    let mut parts = doc.instances(false)?;
    parts.sort_by_key(|p| p.0);
    let mut out: Option<Splats> = None;
    for (mi, world) in parts {
        let mesh = doc.json["meshes"].get(mi).ok_or(format!("mesh {mi} does not exist"))?;
        for prim in mesh["primitives"].as_array().into_iter().flatten() {
            if prim["extensions"].get(EXT).is_none() {
                continue;
            }
            if prim["mode"].as_u64() != Some(0) {
                return Err(format!("a {EXT} primitive must have mode POINTS (0)").into());
            }
            let a = &prim["attributes"];
            let (pos, rot, scl, opa, sh, degree) = match prim["extensions"][EXT]["extensions"].get(SPZ_EXT) {
                Some(spz) => spz_attributes(doc, spz, a)?,
                None => accessor_attributes(doc, a)?,
            };
            let n = pos.len() / 3;
            if rot.len() != 4 * n || scl.len() != 3 * n || opa.len() != n || sh.iter().any(|c| c.len() != 3 * n) {
                return Err(format!("{EXT} attributes have different counts").into());
            }
            let (sc, r, _) = world.to_scale_rotation_translation();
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
                }
                s.opacities.push(opa[i] as f64);
                s.sh.coeffs.extend(c);
            }
        }
    }
    out.ok_or(format!("the file has no {EXT} primitive").into())
}

/// Positions, rotations, scales, opacities, SH coefficient columns (flat) and the SH degree.
pub(crate) type Attributes = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<Vec<f32>>, u8);

/// A primitive's splat attributes read from its accessors.
fn accessor_attributes(doc: &Document, a: &Value) -> Result<Attributes, ParseError> {
    let get = |name: &str, comps: usize, kind: Components| doc.read_f32(&a[name], comps, kind).map_err(|e| format!("{name}: {e}"));
    // KHR_mesh_quantization lets positions be normalized integers (dequantized by the node);
    // KHR_gaussian_splatting lets scales be normalized unsigned bytes or shorts.
    let quantization = doc.json["extensionsUsed"].as_array().is_some_and(|u| u.iter().any(|e| e == "KHR_mesh_quantization"));
    let pos = get("POSITION", 3, if quantization { Components::FloatOrNormalized } else { Components::Float })?;
    let rot = get(&format!("{EXT}:ROTATION"), 4, Components::FloatOrNormalized)?;
    let scl = get(&format!("{EXT}:SCALE"), 3, Components::FloatOrUnsignedNormalized)?;
    let opa = get(&format!("{EXT}:OPACITY"), 1, Components::FloatOrNormalized)?;
    let mut degree = 0u8;
    while degree < 3 && a.get(format!("{EXT}:SH_DEGREE_{}_COEF_0", degree + 1)).is_some() {
        degree += 1;
    }
    let mut sh: Vec<Vec<f32>> = Vec::with_capacity(sh_coeffs(degree));
    for l in 0..=degree as usize {
        for m in 0..(2 * l + 1) {
            sh.push(get(&format!("{EXT}:SH_DEGREE_{l}_COEF_{m}"), 3, Components::Float)?);
        }
    }
    Ok((pos, rot, scl, opa, sh, degree))
}

/// A primitive's splat attributes decoded from its SPZ payload ([`SPZ_EXT`]), turned from SPZ's
/// frame to glTF's; the accessors' count must be the payload's.
pub(crate) fn spz_attributes(doc: &Document, spz: &Value, a: &Value) -> Result<Attributes, ParseError> {
    let bytes = doc.view_bytes(&spz["bufferView"]).map_err(|e| format!("{SPZ_EXT}: {e}"))?;
    let s = super::super::spz::read(bytes, &mut crate::formats::ReadReport::default()).map_err(|e| format!("{SPZ_EXT} payload: {e}"))?;
    let count = doc.accessor_count(&a["POSITION"]).map_err(|e| format!("POSITION: {e}"))?;
    if count != s.len() {
        return Err(format!("{SPZ_EXT}: POSITION's count is {count} but the SPZ payload holds {} splats", s.len()).into());
    }
    let s = turned(&s, GLTF_TO_SPZ);
    let n = s.len();
    let per = s.sh.per_splat();
    let pos = s.positions.iter().flat_map(|p| p.to_array()).collect();
    let rot = s.rotations.iter().flat_map(|q| q.to_array()).collect();
    let scl = s.scales.iter().flat_map(|v| v.as_vec3().to_array()).collect();
    let opa = s.opacities.iter().map(|&o| o as f32).collect();
    let sh = (0..per).map(|k| (0..n).flat_map(|i| s.sh.coeffs[i * per + k]).collect()).collect();
    Ok((pos, rot, scl, opa, sh, s.sh.degree))
}

/// Whether any `KHR_gaussian_splatting` primitive stores its rotations as normalized integers
/// (what `quantize` writes): such quaternions are unit length only to within the quantization.
pub fn rotations_quantized(doc: &Document) -> bool {
    let rot = format!("{EXT}:ROTATION");
    doc.json["meshes"].as_array().into_iter().flatten().flat_map(|m| m["primitives"].as_array().into_iter().flatten()).any(|p| {
        let a = &p["attributes"][&rot];
        a.as_u64().and_then(|i| doc.json["accessors"].get(i as usize)).is_some_and(|acc| acc["componentType"].as_u64() != Some(5126))
    })
}
