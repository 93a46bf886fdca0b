//! `GTEX_gaussian_texture`: gtex's own root-level extension on a bake's GLB (see
//! docs/GTEX_gaussian_texture.md): the unbaked exemplar, how to synthesize from it, and the density
//! at which the base mesh's TEXCOORD_0 reads it, so an engine can synthesize at run time.

use super::container::Builder;
use super::document::{Components, Document};
use crate::core::convention::sh_coeffs;
use crate::core::params::SynthParams;
use crate::core::splats::Sh;
use crate::core::texture::{Appearance, GaussianTexture};
use crate::error::ParseError;
use glam::{Quat, Vec3};
use serde_json::{json, Value};

/// Name of gtex's own extension (see docs/GTEX_gaussian_texture.md).
pub const NAME: &str = "GTEX_gaussian_texture";

/// What `GTEX_gaussian_texture` carries: the exemplar, how to synthesize from it, and at what
/// density the base mesh's UVs (its TEXCOORD_0, the atlas the bake used) read it.
#[derive(Clone, Debug)]
pub struct TextureExtension<'a> {
    pub texture: &'a crate::core::texture::GaussianTexture,
    pub synthesis: crate::core::params::SynthParams,
    /// Texels per UV unit of the synthesized texture.
    pub resolution: usize,
    /// World size of one texel.
    pub texel_size: f64,
    /// The opacity below which the bake dropped Gaussians.
    pub min_opacity: f32,
    /// The coordinates the bake synthesized at, when they are not the base mesh's UVs (chart
    /// alignment, `bake::charts`): one per UV of the mesh, written as its TEXCOORD_1.
    pub synthesis_uvs: Option<&'a [glam::DVec2]>,
    /// A bound bake's binding columns (`bake --bind`, `bake::bind`), one value per splat in the
    /// splats' order: written under `"binding"`, one float accessor per column.
    pub binding: Option<&'a [crate::core::splats::Column]>,
    /// A material bake's per-splat Phong columns (`core::shading::PHONG`, normals in the world
    /// frame) and the light its SH radiance was shaded under: written under `"materials"` (one
    /// float accessor per column) and `"light"`, so a runtime can relight.
    pub materials: Option<(&'a [crate::core::splats::Column], &'a crate::core::splats::Sh)>,
}

/// The binding columns a GLB carries under `"binding"`, in the order they are written.
pub fn binding_column_names() -> impl Iterator<Item = &'static str> {
    crate::core::splats::BINDING_COLUMNS.iter().copied()
}

/// The `GTEX_gaussian_texture` object: exemplar texel data as accessors (layer-major, row-major
/// within a layer, texture units), synthesis parameters, density, and the base mesh (node 1,
/// TEXCOORD_0).
/// The texels a sparse exemplar stores (ascending, layer-major): the occupied ones (opacity > 0),
/// when every other texel is exactly [`GaussianTexture::empty`]'s, so that reading fills them
/// back bit for bit; `None` (store every texel) otherwise, or when nothing is empty.
fn occupied_texels(tex: &GaussianTexture) -> Option<Vec<u32>> {
    let n = tex.texel_count();
    let blank = GaussianTexture::empty(1, 1, 1, 0.0, 0);
    // `empty`'s scale depends on the grid, its other values do not.
    let blank_scale = Vec3::splat(GaussianTexture::empty_scale(tex.layers, tex.height, tex.width));
    let zero_appearance = |i: usize| match &tex.appearance {
        Appearance::Sh(sh) => sh.of(i).iter().all(|c| c.iter().all(|v| v.to_bits() == 0)),
        Appearance::Material(m) => m.values[i].iter().all(|v| v.to_bits() == 0),
    };
    let mut occ = Vec::new();
    for i in 0..n {
        if tex.opacities[i] > 0.0 {
            occ.push(u32::try_from(i).ok()?);
        } else if tex.opacities[i].to_bits() != 0
            || tex.offsets[i].to_array().map(f32::to_bits) != blank.offsets[0].to_array().map(f32::to_bits)
            || tex.scales[i].to_array().map(f32::to_bits) != blank_scale.to_array().map(f32::to_bits)
            || tex.rotations[i].to_array().map(f32::to_bits) != blank.rotations[0].to_array().map(f32::to_bits)
            || !zero_appearance(i)
        {
            return None;
        }
    }
    (occ.len() < n).then_some(occ)
}

/// The stored texels of an SH exemplar as SPZ splats: position = offset and scale in texels
/// (texture units × width), so SPZ's fixed point keeps offsets to 1/4096 of a texel.
fn exemplar_splats(tex: &GaussianTexture, sh: &Sh, texels: &[usize]) -> crate::core::splats::Splats {
    let w = tex.width as f32;
    let mut s = crate::core::splats::Splats::with_capacity(texels.len(), sh.degree);
    for &i in texels {
        s.positions.push(tex.offsets[i] * w);
        s.scales.push((tex.scales[i] * w).as_dvec3());
        s.rotations.push(tex.rotations[i]);
        s.opacities.push(tex.opacities[i] as f64);
        s.sh.coeffs.extend_from_slice(sh.of(i));
    }
    s
}

/// Writes the object; `spz`: an SH exemplar's stored texels go in one SPZ payload (lossy, with
/// these SH bits) instead of float accessors.
pub(crate) fn write(t: &TextureExtension, b: &mut Builder, spz: Option<super::super::spz::ShBits>) -> Value {
    let tex = t.texture;
    // Real exemplars are 85–90 % empty texels: a sparse exemplar stores the occupied ones only.
    let occupied = occupied_texels(tex);
    let texels: Vec<usize> = match &occupied {
        Some(o) => o.iter().map(|&i| i as usize).collect(),
        None => (0..tex.texel_count()).collect(),
    };
    if let (Some(bits), Appearance::Sh(sh)) = (spz, &tex.appearance) {
        let splats = exemplar_splats(tex, sh, &texels);
        let opt = super::super::spz::SpzOptions { version: super::splats::SPZ_PAYLOAD_VERSION, sh_bits: bits };
        if let Ok(payload) = super::super::spz::encode(&splats, &opt) {
            let view = b.view(&payload, None);
            let idx: Vec<u32> = texels.iter().map(|&i| i as u32).collect();
            let exemplar = json!({
                "layers": tex.layers, "height": tex.height, "width": tex.width, "thickness": tex.thickness,
                "occupied": b.uints(&idx), "spz": view,
                "appearance": {"kind": "sh", "shDegree": sh.degree},
            });
            return finish(t, b, exemplar);
        }
        // (an exemplar SPZ cannot hold is written as float accessors)
    }
    let flat3 = |v: &[Vec3]| texels.iter().flat_map(|&i| v[i].to_array()).collect::<Vec<f32>>();
    let offsets = b.floats(&flat3(&tex.offsets), 3, "VEC3", false);
    let scales = b.floats(&flat3(&tex.scales), 3, "VEC3", false);
    let rot: Vec<f32> = texels.iter().flat_map(|&i| tex.rotations[i].to_array()).collect();
    let rotations = b.floats(&rot, 4, "VEC4", false);
    let op: Vec<f32> = texels.iter().map(|&i| tex.opacities[i]).collect();
    let opacities = b.floats(&op, 1, "SCALAR", false);
    let appearance = match &tex.appearance {
        Appearance::Sh(sh) => {
            let per = sh.per_splat();
            let coeffs: Vec<usize> = (0..per)
                .map(|k| {
                    let v: Vec<f32> = texels.iter().flat_map(|&i| sh.coeffs[i * per + k]).collect();
                    b.floats(&v, 3, "VEC3", false)
                })
                .collect();
            json!({"kind": "sh", "shDegree": sh.degree, "shCoefficients": coeffs})
        }
        Appearance::Material(m) => {
            let f: Vec<f32> = texels.iter().flat_map(|&i| m.values[i]).collect();
            let feats = b.floats(&f, 1, "SCALAR", false);
            let light = m.light.coeffs.iter().flatten().collect::<Vec<_>>();
            match &m.model {
                crate::core::texture::MaterialModel::Latent(d) => {
                    let dec: Vec<Value> = d.layers.iter().map(|d| json!({"rows": d.rows, "cols": d.cols, "weights": d.weights})).collect();
                    json!({"kind": "latent", "latentDim": crate::core::texture::LATENT_DIM, "latents": feats, "decoder": dec,
                        "lightShDegree": m.light.degree, "light": light})
                }
                crate::core::texture::MaterialModel::Phong => json!({"kind": "phong", "materials": feats,
                    "materialLayout": ["kd.r", "kd.g", "kd.b", "ks", "gloss", "normal.x", "normal.y", "normal.z"],
                    "lightShDegree": m.light.degree, "light": light}),
            }
        }
    };
    let mut exemplar = json!({
        "layers": tex.layers, "height": tex.height, "width": tex.width, "thickness": tex.thickness,
        "offsets": offsets, "scales": scales, "rotations": rotations, "opacities": opacities,
        "appearance": appearance,
    });
    if let Some(o) = &occupied {
        exemplar["occupied"] = json!(b.uints(o));
    }
    finish(t, b, exemplar)
}

/// The object around its `exemplar`.
fn finish(t: &TextureExtension, b: &mut Builder, exemplar: Value) -> Value {
    let p = &t.synthesis;
    let binding: Option<Value> = t.binding.map(|cols| {
        let m: serde_json::Map<String, Value> =
            cols.iter().map(|c| (c.name.clone(), json!(b.floats(&c.values, 1, "SCALAR", false)))).collect();
        Value::Object(m)
    });
    let mut out = json!({
        "exemplar": exemplar,
        "synthesis": {
            "method": p.method, "seed": p.seed, "patchSize": p.patch_size, "sharpness": p.sharpness,
            "randomness": p.randomness, "opacityThreshold": p.opacity_threshold,
        },
        "resolution": t.resolution,
        "texelSize": t.texel_size,
        "minOpacity": t.min_opacity,
        "node": 1,
        "texCoord": if t.synthesis_uvs.is_some() { 1 } else { 0 },
    });
    if let Some(v) = binding {
        out["binding"] = v;
    }
    if let Some((cols, light)) = t.materials {
        let m: serde_json::Map<String, Value> =
            cols.iter().map(|c| (c.name.clone(), json!(b.floats(&c.values, 1, "SCALAR", false)))).collect();
        out["materials"] = Value::Object(m);
        out["light"] = json!({"shDegree": light.degree, "coeffs": light.coeffs.iter().flatten().collect::<Vec<_>>()});
    }
    out
}

/// A bound bake's binding columns from `GTEX_gaussian_texture` (`"binding"`), each checked to
/// hold `n` values; empty when the file has none.
pub fn read_binding(doc: &Document, n: usize) -> Result<Vec<crate::core::splats::Column>, ParseError> {
    let Some(b) = doc.json["extensions"].get(NAME).and_then(|e| e.get("binding")).and_then(|b| b.as_object()) else {
        return Ok(Vec::new());
    };
    let mut out = Vec::new();
    for name in binding_column_names() {
        let Some(acc) = b.get(name) else { continue };
        let values = doc.read_f32(acc, 1, Components::Float).map_err(|e| ParseError(format!("{NAME} binding {name}: {}", e.0)))?;
        if values.len() != n {
            return Err(ParseError(format!("{NAME} binding {name}: {} values for {n} splats", values.len())));
        }
        out.push(crate::core::splats::Column { name: name.to_string(), values });
    }
    Ok(out)
}

/// Reads `GTEX_gaussian_texture` back: the exemplar and the synthesis parameters, if present.
pub fn read(doc: &Document) -> Result<Option<TextureExtensionData>, ParseError> {
    read_inner(doc).map_err(ParseError)
}

/// `GTEX_gaussian_texture` as read back.
#[derive(Clone, Debug)]
pub struct TextureExtensionData {
    pub texture: GaussianTexture,
    pub synthesis: SynthParams,
    /// Texels per UV unit of the synthesized texture.
    pub resolution: usize,
    /// World size of one texel.
    pub texel_size: f64,
    /// The opacity below which the bake dropped Gaussians (1/255 when the file does not say).
    pub min_opacity: f32,
    /// The base mesh's TEXCOORD set the texture is read at (0, or 1 for chart-aligned bakes).
    pub tex_coord: u32,
}

fn read_inner(doc: &Document) -> Result<Option<TextureExtensionData>, String> {
    let Some(e) = doc.json["extensions"].get(NAME) else { return Ok(None) };
    let x = &e["exemplar"];
    let dim = |k: &str| x[k].as_u64().map(|v| v as usize).filter(|&v| v > 0 && v <= 1 << 16).ok_or(format!("{NAME}: bad '{k}'"));
    let (layers, height, width) = (dim("layers")?, dim("height")?, dim("width")?);
    let thickness = x["thickness"].as_f64().ok_or(format!("{NAME}: bad 'thickness'"))? as f32;
    // A sparse exemplar's size is not bounded by its accessors: by this instead (a 1024² × 16
    // texture; bakes carry exemplars of about 100² × 30).
    const MAX_TEXELS: usize = 1 << 24;
    let n = layers
        .checked_mul(height)
        .and_then(|v| v.checked_mul(width))
        .filter(|&v| v <= MAX_TEXELS)
        .ok_or(format!("{NAME}: an exemplar of {layers} × {height} × {width} texels is more than gtex reads (2^24)"))?;
    // A sparse exemplar names the texels it stores (ascending); the others are empty.
    let texels: Vec<usize> = match x.get("occupied") {
        Some(acc) => {
            let idx = doc.read(acc, 1, Components::UnsignedIndex).map_err(|e| format!("{NAME}: occupied: {}", e.0))?;
            let mut out = Vec::with_capacity(idx.len());
            for v in idx {
                let i = v as usize;
                if i >= n || out.last().is_some_and(|&p| p >= i) {
                    return Err(format!("{NAME}: occupied: texel {i} is out of order or outside the {n} texels"));
                }
                out.push(i);
            }
            out
        }
        None => (0..n).collect(),
    };
    let m = texels.len();
    let a = &x["appearance"];
    if let Some(view) = x.get("spz") {
        if x.get("occupied").is_none() {
            return Err(format!("{NAME}: an SPZ exemplar needs 'occupied'"));
        }
        return read_spz_exemplar(doc, e, view, (layers, height, width, thickness), &texels, a).map(Some);
    }
    let get = |v: &Value, c: usize| -> Result<Vec<f32>, String> {
        let d = doc.read_f32(v, c, Components::Float).map_err(|e| e.0)?;
        if d.len() != m * c {
            return Err(format!("{NAME}: accessor has {} values, expected {}", d.len(), m * c));
        }
        Ok(d)
    };
    let degree = a["shDegree"].as_u64().unwrap_or(0).min(3) as u8;
    let mut tex = GaussianTexture::empty(layers, height, width, thickness, degree);
    let (o, s, r, op) = (get(&x["offsets"], 3)?, get(&x["scales"], 3)?, get(&x["rotations"], 4)?, get(&x["opacities"], 1)?);
    for (j, &i) in texels.iter().enumerate() {
        tex.offsets[i] = Vec3::new(o[3 * j], o[3 * j + 1], o[3 * j + 2]);
        tex.scales[i] = Vec3::new(s[3 * j], s[3 * j + 1], s[3 * j + 2]);
        tex.rotations[i] = Quat::from_xyzw(r[4 * j], r[4 * j + 1], r[4 * j + 2], r[4 * j + 3]);
        tex.opacities[i] = op[j];
    }
    if a["kind"] != "sh" {
        return Err(format!("{NAME}: only SH appearance is read back so far"));
    }
    let per = sh_coeffs(degree);
    let acc = a["shCoefficients"].as_array().ok_or(format!("{NAME}: no shCoefficients"))?;
    if acc.len() != per {
        return Err(format!("{NAME}: {} SH coefficient accessors for degree {degree}", acc.len()));
    }
    let mut coeffs = vec![[0.0f32; 3]; n * per];
    for (k, v) in acc.iter().enumerate() {
        let d = get(v, 3)?;
        for (j, &i) in texels.iter().enumerate() {
            coeffs[i * per + k] = [d[3 * j], d[3 * j + 1], d[3 * j + 2]];
        }
    }
    tex.appearance = Appearance::Sh(Sh { degree, coeffs });
    read_rest(e, tex).map(Some)
}

/// An SPZ exemplar (see [`exemplar_splats`]): one SPZ splat per texel `occupied` names.
fn read_spz_exemplar(
    doc: &Document,
    e: &Value,
    view: &Value,
    (layers, height, width, thickness): (usize, usize, usize, f32),
    texels: &[usize],
    a: &Value,
) -> Result<TextureExtensionData, String> {
    if a["kind"] != "sh" {
        return Err(format!("{NAME}: an SPZ exemplar holds SH appearance only"));
    }
    let bytes = doc.view_bytes(view).map_err(|e| format!("{NAME}: spz: {}", e.0))?;
    let s = super::super::spz::read(bytes, &mut crate::formats::ReadReport::default()).map_err(|e| format!("{NAME}: spz: {e}"))?;
    if s.len() != texels.len() {
        return Err(format!("{NAME}: spz: {} splats for {} occupied texels", s.len(), texels.len()));
    }
    let degree = s.sh.degree;
    if a["shDegree"].as_u64() != Some(degree as u64) {
        return Err(format!("{NAME}: spz: SH degree {degree} where the exemplar says {}", a["shDegree"]));
    }
    let mut tex = GaussianTexture::empty(layers, height, width, thickness, degree);
    let w = width as f32;
    let mut sh = Sh::zeros(degree, tex.texel_count());
    let per = sh.per_splat();
    for (j, &i) in texels.iter().enumerate() {
        tex.offsets[i] = s.positions[j] / w;
        tex.scales[i] = s.scales[j].as_vec3() / w;
        tex.rotations[i] = s.rotations[j];
        tex.opacities[i] = s.opacities[j] as f32;
        sh.coeffs[i * per..(i + 1) * per].copy_from_slice(s.sh.of(j));
    }
    tex.appearance = Appearance::Sh(sh);
    read_rest(e, tex)
}

/// The synthesis parameters and density around an exemplar read.
fn read_rest(e: &Value, tex: GaussianTexture) -> Result<TextureExtensionData, String> {
    let sp = &e["synthesis"];
    let method: crate::core::params::Method = serde_json::from_value(sp["method"].clone()).map_err(|e| format!("{NAME}: method: {e}"))?;
    let f = |k: &str| sp[k].as_f64().map(|v| v as f32).ok_or(format!("{NAME}: synthesis '{k}' missing"));
    let params = SynthParams {
        method,
        seed: sp["seed"].as_u64().unwrap_or(0) as u32,
        patch_size: f("patchSize")?,
        sharpness: f("sharpness")?,
        randomness: f("randomness")?,
        opacity_threshold: f("opacityThreshold")?,
    };
    Ok(TextureExtensionData {
        texture: tex,
        synthesis: params,
        resolution: e["resolution"].as_u64().unwrap_or(0) as usize,
        texel_size: e["texelSize"].as_f64().unwrap_or(0.0),
        min_opacity: e["minOpacity"].as_f64().map(|v| v as f32).filter(|v| v.is_finite()).unwrap_or(1.0 / 255.0),
        tex_coord: match e.get("texCoord").map(|v| v.as_u64()) {
            None => 0,
            Some(Some(k @ 0..=1)) => k as u32,
            Some(_) => return Err(format!("{NAME}: 'texCoord' must be 0 or 1")),
        },
    })
}
