//! Triangle meshes in glTF: the base mesh a bake's GLB carries, `gtex unwrap -o x.glb`, and the
//! mesh reader (every triangle primitive of the default scene, or of all scenes when there is
//! none, with its node transforms), all through the checked [`Document`] reader.

use super::container::Builder;
use super::document::{Components, Document};
use crate::core::mesh::Mesh;
use crate::error::ParseError;
use glam::{DVec2, DVec3};
use serde_json::{json, Value};

/// Adds `m` as a triangle mesh (vertices split where a position carries several UVs), with
/// `uv1` (indexed like `m.uvs`) as its TEXCOORD_1.
pub(crate) fn base_mesh(m: &Mesh, uv1: Option<&[DVec2]>, b: &mut Builder) -> Value {
    let mut key: std::collections::HashMap<(u32, u32), u32> = Default::default();
    let (mut pos, mut uv, mut uv1s, mut idx) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (t, tri) in m.triangles.iter().enumerate() {
        for k in 0..3 {
            let uvi = m.uv_triangles.as_ref().map_or(u32::MAX, |u| u[t][k]);
            let v = *key.entry((tri[k], uvi)).or_insert_with(|| {
                pos.extend(m.positions[tri[k] as usize].as_vec3().to_array());
                if uvi != u32::MAX {
                    uv.extend(m.uvs[uvi as usize].as_vec2().to_array());
                    if let Some(u1) = uv1 {
                        uv1s.extend(u1[uvi as usize].as_vec2().to_array());
                    }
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
    if !uv1s.is_empty() && uv1s.len() == uv.len() {
        attrs.insert("TEXCOORD_1".into(), json!(b.floats(&uv1s, 2, "VEC2", false)));
    }
    let i = b.indices(&idx);
    json!({"name": "base mesh", "primitives": [{"attributes": attrs, "indices": i, "mode": 4}]})
}

/// Writes a triangle mesh alone as GLB.
pub fn write_mesh_glb(m: &Mesh, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    let mut b = Builder::default();
    let mesh = base_mesh(m, None, &mut b);
    let doc = json!({"asset": {"version": "2.0", "generator": "gtex"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}], "meshes": [mesh]});
    b.finish(doc, w)
}

/// Reads the triangle surface of a document. Points and lines (splat primitives among them) are
/// not surface and are skipped; texture coordinates are kept only when every primitive has them.
pub fn read(doc: &Document) -> Result<Mesh, ParseError> {
    read_with_uvs(doc, 0)
}

/// [`read`] with the UVs taken from the primitives' TEXCOORD_`set`.
pub fn read_with_uvs(doc: &Document, set: u32) -> Result<Mesh, ParseError> {
    read_surface(doc, Some(set)).map(|(m, _)| m)
}

/// One display colour per triangle.
pub type TriangleColors = Vec<[f32; 3]>;

/// The triangle surface of a document as renderers draw it: the mesh (UVs dropped) and each
/// triangle's base colour in display (sRGB-encoded) values, from its material's
/// `baseColorFactor` (glTF stores it linear); `None` when the document has no triangles.
/// Textures are not sampled: a textured material shows its factor.
pub fn read_base(doc: &Document) -> Result<Option<(Mesh, TriangleColors)>, ParseError> {
    let (mesh, materials) = read_surface(doc, None)?;
    if mesh.triangles.is_empty() {
        return Ok(None);
    }
    let colors = materials
        .iter()
        .map(|m| {
            let f = m.and_then(|i| doc.json["materials"].get(i)).map(|mat| &mat["pbrMetallicRoughness"]["baseColorFactor"]);
            match f.and_then(|f| f.as_array()).filter(|a| a.len() == 4) {
                Some(a) => [0, 1, 2].map(|k| crate::core::convention::linear_to_srgb(a[k].as_f64().unwrap_or(1.0).clamp(0.0, 1.0) as f32)),
                // glTF's default material is white; gtex draws a surface without one mid grey.
                None if m.is_none() => [0.5; 3],
                None => [1.0; 3],
            }
        })
        .collect();
    Ok(Some((mesh, colors)))
}

/// The triangles (with TEXCOORD_`set` when every primitive has it; none for `None`) and each
/// triangle's material.
fn read_surface(doc: &Document, set: Option<u32>) -> Result<(Mesh, Vec<Option<usize>>), ParseError> {
    let attr = set.map(|s| format!("TEXCOORD_{s}"));
    let mut mesh = Mesh { uv_triangles: Some(Vec::new()), ..Default::default() };
    let mut materials = Vec::new();
    let mut any_without_uv = false;
    for (mi, world) in doc.instances(true)? {
        let m = doc.json["meshes"].get(mi).ok_or(format!("mesh {mi} does not exist"))?;
        let name = m["name"].as_str().unwrap_or("?");
        for prim in m["primitives"].as_array().into_iter().flatten() {
            // glTF modes: 4 triangles (the default), 5 strip, 6 fan.
            let mode = prim["mode"].as_u64().unwrap_or(4);
            if !(4..=6).contains(&mode) {
                continue;
            }
            let a = &prim["attributes"];
            let Some(pacc) = a.get("POSITION") else { continue };
            let ctx = |e: String| ParseError(format!("glTF mesh '{name}': {e}"));
            let p = doc.read(pacc, 3, Components::Float).map_err(|e| ctx(format!("POSITION: {e}")))?;
            let base = mesh.positions.len() as u64;
            let count = p.len() / 3;
            if base + count as u64 > u32::MAX as u64 {
                return Err(ctx("more than 2^32 vertices".into()));
            }
            // Positions are f32 in the file; the transform is applied in f64.
            mesh.positions.extend(p.chunks_exact(3).map(|v| world.transform_point3(DVec3::new(v[0], v[1], v[2]))));
            let uvbase = mesh.uvs.len() as u32;
            match attr.as_ref().and_then(|at| a.get(at).map(|t| (at, t))) {
                Some((attr, t)) => {
                    let uv = doc.read(t, 2, Components::FloatOrUnsignedNormalized).map_err(|e| ctx(format!("{attr}: {e}")))?;
                    if uv.len() / 2 != count {
                        return Err(ctx(format!("{attr} has {} elements, POSITION {count}", uv.len() / 2)));
                    }
                    mesh.uvs.extend(uv.chunks_exact(2).map(|v| DVec2::new(v[0] as f32 as f64, v[1] as f32 as f64)));
                }
                None => any_without_uv = true,
            }
            let idx: Vec<u32> = match prim.get("indices") {
                Some(i) => doc
                    .read(i, 1, Components::UnsignedIndex)
                    .map_err(|e| ctx(format!("indices: {e}")))?
                    .into_iter()
                    .map(|v| v as u32)
                    .collect(),
                None => (0..count as u32).collect(),
            };
            if idx.iter().any(|&i| i as usize >= count) {
                return Err(ctx("index out of range".into()));
            }
            let tris: Vec<[u32; 3]> = match mode {
                4 => idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
                5 => (0..idx.len().saturating_sub(2))
                    .map(|k| if k % 2 == 0 { [idx[k], idx[k + 1], idx[k + 2]] } else { [idx[k + 1], idx[k], idx[k + 2]] })
                    .collect(),
                _ => (1..idx.len().saturating_sub(1)).map(|k| [idx[0], idx[k], idx[k + 1]]).collect(),
            };
            let b = base as u32;
            let material = prim["material"].as_u64().map(|m| m as usize);
            materials.extend(std::iter::repeat_n(material, tris.len()));
            for t in tris {
                mesh.triangles.push(t.map(|i| i + b));
                if let Some(u) = mesh.uv_triangles.as_mut() {
                    u.push(t.map(|i| i + uvbase));
                }
            }
        }
    }
    if any_without_uv {
        mesh.uv_triangles = None;
        mesh.uvs.clear();
    }
    Ok((mesh, materials))
}
