//! The one glTF reader: a document, its buffers, checked accessor reads and the node walk, shared
//! by the splat reader ([`super::splats`]), the mesh reader ([`super::mesh`]) and the
//! `GTEX_gaussian_texture` reader ([`super::extension`]).
//!
//! Why not the `gltf` crate: it cannot express `KHR_gaussian_splatting`'s colon attribute names,
//! and its typed readers panic on documents that break the spec (a FLOAT index accessor, a BYTE
//! texture coordinate, an attribute naming a missing accessor). Here every index, count, offset
//! and stride read from the file is checked with overflow-free arithmetic before a byte is
//! touched, and every accessor's type and component type is checked against what its use
//! allows, so a hostile file gets a one-line error instead.

use super::container;
use crate::error::ParseError;
use glam::{DMat4, DQuat, DVec3};
use serde_json::Value;
use std::path::Path;

/// Deepest node hierarchy accepted (real scenes stay far below; a cycle hits it at once).
pub const MAX_NODE_DEPTH: usize = 64;

/// A parsed glTF document and its buffers (index = the glTF buffer index).
pub struct Document {
    pub json: Value,
    pub buffers: Vec<Vec<u8>>,
}

/// How an accessor's components may be stored for a given use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Components {
    /// FLOAT only (positions, scales, SH coefficients).
    Float,
    /// FLOAT, or normalized integers of any sign (rotations, opacities: the extension allows both).
    FloatOrNormalized,
    /// FLOAT, or normalized UNSIGNED_BYTE / UNSIGNED_SHORT (TEXCOORD_n, as the spec allows).
    FloatOrUnsignedNormalized,
    /// UNSIGNED_BYTE, UNSIGNED_SHORT or UNSIGNED_INT, not normalized (indices).
    UnsignedIndex,
}

fn type_components(t: &str) -> Option<usize> {
    Some(match t {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        "MAT2" => 4,
        "MAT3" => 9,
        "MAT4" => 16,
        _ => return None,
    })
}

impl Document {
    /// A GLB: JSON chunk and its own BIN chunk (buffer 0).
    pub fn from_glb(bytes: &[u8]) -> Result<Document, ParseError> {
        let (json, bin) = container::parse(bytes)?;
        // Buffer 0 is the BIN chunk; further buffers of a GLB would be external files, which are not
        // read: a buffer view that names one fails with "buffer N does not exist".
        let buffers = if json["buffers"].as_array().is_some_and(|b| !b.is_empty()) { vec![bin] } else { Vec::new() };
        Ok(Document { json, buffers })
    }

    /// A JSON `.gltf`: buffers are files beside it (no `..`, no absolute paths) or base64 `data:` URIs.
    pub fn from_gltf(text: &[u8], dir: &Path) -> Result<Document, ParseError> {
        let json: Value = serde_json::from_slice(text).map_err(|e| format!("glTF JSON: {e}"))?;
        let mut buffers = Vec::new();
        for (k, b) in json["buffers"].as_array().into_iter().flatten().enumerate() {
            let uri = b["uri"].as_str().ok_or(format!("buffer {k} has no uri (only a GLB has a buffer without one)"))?;
            let data = if let Some(rest) = uri.strip_prefix("data:") {
                let (_, payload) = rest.split_once(";base64,").ok_or(format!("buffer {k}: data URI is not base64"))?;
                use base64::Engine;
                base64::engine::general_purpose::STANDARD.decode(payload).map_err(|e| format!("buffer {k}: data URI: {e}"))?
            } else {
                let rel = Path::new(uri);
                if rel.is_absolute() || rel.components().any(|c| matches!(c, std::path::Component::ParentDir)) {
                    return Err(format!("buffer uri '{uri}' is not a file beside the .gltf").into());
                }
                let p = dir.join(rel);
                std::fs::read(&p).map_err(|e| format!("{}: {e}", p.display()))?
            };
            let declared = b["byteLength"].as_u64().ok_or(format!("buffer {k} has no byteLength"))?;
            if (data.len() as u64) < declared {
                return Err(format!("buffer {k} holds {} bytes, fewer than its byteLength {declared}", data.len()).into());
            }
            buffers.push(data);
        }
        Ok(Document { json, buffers })
    }

    /// Number of elements of accessor `idx` (checked to exist).
    pub fn accessor_count(&self, idx: &Value) -> Result<usize, ParseError> {
        let (i, a) = self.accessor(idx)?;
        let count = a["count"].as_u64().ok_or(format!("accessor {i} has no count"))?;
        usize::try_from(count).map_err(|_| format!("accessor {i}: count {count} is too large").into())
    }

    fn accessor(&self, idx: &Value) -> Result<(usize, &Value), String> {
        let i = idx.as_u64().ok_or("attribute is not an accessor index")?;
        let a = usize::try_from(i).ok().and_then(|i| self.json["accessors"].get(i)).ok_or(format!("accessor {i} does not exist"))?;
        Ok((i as usize, a))
    }

    /// The bytes of accessor `idx`: validated (exists, `type` has `comps` components, component type
    /// allowed by `kind`, every element inside its buffer view and buffer), then decoded element by
    /// element into f64 (normalized integers mapped as the glTF spec says).
    pub fn read(&self, idx: &Value, comps: usize, kind: Components) -> Result<Vec<f64>, ParseError> {
        let (i, a) = self.accessor(idx)?;
        let count = self.accessor_count(idx)?;
        let ty = a["type"].as_str().unwrap_or("");
        if type_components(ty) != Some(comps) {
            return Err(format!("accessor {i}: type '{ty}' where {comps} components are needed").into());
        }
        let ctype = a["componentType"].as_u64().unwrap_or(0);
        let normalized = a["normalized"].as_bool().unwrap_or(false);
        let size: usize = match ctype {
            5126 | 5125 => 4,
            5120 | 5121 => 1,
            5122 | 5123 => 2,
            _ => return Err(format!("accessor {i}: component type {ctype} is not a glTF component type").into()),
        };
        let ok = match kind {
            Components::Float => ctype == 5126,
            Components::FloatOrNormalized => ctype == 5126 || (normalized && matches!(ctype, 5120..=5123)),
            Components::FloatOrUnsignedNormalized => ctype == 5126 || (normalized && matches!(ctype, 5121 | 5123)),
            Components::UnsignedIndex => !normalized && matches!(ctype, 5121 | 5123 | 5125),
        };
        if !ok {
            let what = match kind {
                Components::Float => "FLOAT components",
                Components::FloatOrNormalized => "FLOAT or normalized integer components",
                Components::FloatOrUnsignedNormalized => "FLOAT or normalized unsigned byte/short components",
                Components::UnsignedIndex => "unsigned byte, short or int indices",
            };
            return Err(format!(
                "accessor {i}: component type {ctype}{} where {what} are required",
                if normalized { " (normalized)" } else { "" }
            )
            .into());
        }
        if a.get("sparse").is_some() {
            return Err(format!("accessor {i} is sparse; sparse accessors are not supported").into());
        }
        let v = a["bufferView"].as_u64().ok_or(format!("accessor {i} has no buffer view"))?;
        let view =
            usize::try_from(v).ok().and_then(|v| self.json["bufferViews"].get(v)).ok_or(format!("buffer view {v} does not exist"))?;
        let b = view["buffer"].as_u64().unwrap_or(0);
        let buf = usize::try_from(b).ok().and_then(|b| self.buffers.get(b)).ok_or(format!("buffer view {v}: buffer {b} does not exist"))?;
        let too_big = || format!("accessor {i} reads past its buffer");
        let get = |v: &Value, k: &str| -> Result<usize, String> { usize::try_from(v[k].as_u64().unwrap_or(0)).map_err(|_| too_big()) };
        let view_off = get(view, "byteOffset")?;
        let view_len = get(view, "byteLength")?;
        let acc_off = get(a, "byteOffset")?;
        let elem = size * comps;
        let stride = match view["byteStride"].as_u64() {
            Some(s) => usize::try_from(s)
                .ok()
                .filter(|&s| (elem..=252).contains(&s))
                .ok_or(format!("buffer view {v}: byteStride {s} is out of range"))?,
            None => elem,
        };
        let view_end = view_off.checked_add(view_len).ok_or_else(too_big)?;
        if view_end > buf.len() {
            return Err(format!("buffer view {v} reaches past its buffer").into());
        }
        if count > 0 {
            let last =
                stride.checked_mul(count - 1).and_then(|x| x.checked_add(acc_off)).and_then(|x| x.checked_add(elem)).ok_or_else(too_big)?;
            if last > view_len {
                return Err(too_big().into());
            }
        }
        let base = view_off + acc_off;
        let mut out = Vec::with_capacity(count * comps);
        for e in 0..count {
            for c in 0..comps {
                let o = base + e * stride + c * size;
                let s = &buf[o..o + size];
                out.push(match (ctype, normalized) {
                    (5126, _) => f32::from_le_bytes([s[0], s[1], s[2], s[3]]) as f64,
                    (5125, _) => u32::from_le_bytes([s[0], s[1], s[2], s[3]]) as f64,
                    (5120, _) => (s[0] as i8 as f32 / 127.0).max(-1.0) as f64,
                    (5121, true) => (s[0] as f32 / 255.0) as f64,
                    (5121, false) => s[0] as f64,
                    (5122, _) => (i16::from_le_bytes([s[0], s[1]]) as f32 / 32767.0).max(-1.0) as f64,
                    (_, true) => (u16::from_le_bytes([s[0], s[1]]) as f32 / 65535.0) as f64,
                    _ => u16::from_le_bytes([s[0], s[1]]) as f64,
                });
            }
        }
        Ok(out)
    }

    /// The bytes of buffer view `idx` (checked to lie inside its buffer): an extension's payload.
    pub fn view_bytes(&self, idx: &Value) -> Result<&[u8], ParseError> {
        let v = idx.as_u64().ok_or("a buffer view index is not a number")?;
        let view =
            usize::try_from(v).ok().and_then(|v| self.json["bufferViews"].get(v)).ok_or(format!("buffer view {v} does not exist"))?;
        let b = view["buffer"].as_u64().unwrap_or(0);
        let buf = usize::try_from(b).ok().and_then(|b| self.buffers.get(b)).ok_or(format!("buffer view {v}: buffer {b} does not exist"))?;
        let off = usize::try_from(view["byteOffset"].as_u64().unwrap_or(0)).unwrap_or(usize::MAX);
        let len = usize::try_from(view["byteLength"].as_u64().unwrap_or(0)).unwrap_or(usize::MAX);
        let end = off.checked_add(len).filter(|&e| e <= buf.len()).ok_or(format!("buffer view {v} reaches past its buffer"))?;
        Ok(&buf[off..end])
    }

    /// As [`read`](Self::read), in f32 (the splat attributes' own precision).
    pub fn read_f32(&self, idx: &Value, comps: usize, kind: Components) -> Result<Vec<f32>, ParseError> {
        Ok(self.read(idx, comps, kind)?.into_iter().map(|v| v as f32).collect())
    }

    /// Every (mesh index, world matrix) instance of the scene to read: the default scene, or all
    /// scenes' roots when there is none, walked depth first (last child first). A node reached twice
    /// on one path (a cycle) or a hierarchy deeper than [`MAX_NODE_DEPTH`] is an error.
    pub fn instances(&self, all_scenes_without_default: bool) -> Result<Vec<(usize, DMat4)>, ParseError> {
        let nodes = self.json["nodes"].as_array().map(|a| a.as_slice()).unwrap_or(&[]);
        let as_index = |x: &Value, what: &str| -> Result<usize, String> {
            x.as_u64().and_then(|v| usize::try_from(v).ok()).ok_or(format!("{what} is not an index"))
        };
        let scene_roots = |s: &Value| -> Result<Vec<usize>, String> {
            s["nodes"].as_array().into_iter().flatten().map(|x| as_index(x, "a scene's node")).collect()
        };
        let scenes = self.json["scenes"].as_array().map(|a| a.as_slice()).unwrap_or(&[]);
        let roots: Vec<usize> = match self.json.get("scene") {
            Some(s) => {
                let k = as_index(s, "'scene'")?;
                scene_roots(scenes.get(k).ok_or(format!("scene {k} does not exist"))?)?
            }
            None if scenes.is_empty() => (0..nodes.len()).collect(),
            None if all_scenes_without_default => {
                let mut r = Vec::new();
                for s in scenes {
                    r.extend(scene_roots(s)?);
                }
                r
            }
            None => scene_roots(&scenes[0])?,
        };
        // Depth-first with an explicit path so a cycle is seen, not followed.
        let mut out = Vec::new();
        let mut stack: Vec<(usize, DMat4, Vec<usize>)> = roots.into_iter().map(|n| (n, DMat4::IDENTITY, Vec::new())).collect();
        while let Some((ni, parent, mut path)) = stack.pop() {
            let n = nodes.get(ni).ok_or(format!("node {ni} does not exist"))?;
            if path.contains(&ni) {
                return Err(format!("node {ni} is its own ancestor (a cycle in the node hierarchy)").into());
            }
            if path.len() >= MAX_NODE_DEPTH {
                return Err(format!("the node hierarchy is deeper than {MAX_NODE_DEPTH}").into());
            }
            let world = parent * node_matrix(n)?;
            if let Some(m) = n.get("mesh") {
                out.push((as_index(m, "a node's mesh")?, world));
            }
            path.push(ni);
            for c in n["children"].as_array().into_iter().flatten() {
                stack.push((as_index(c, "a node's child")?, world, path.clone()));
            }
        }
        Ok(out)
    }
}

/// A node's local matrix: `matrix` (column-major) or translation · rotation · scale.
fn node_matrix(n: &Value) -> Result<DMat4, String> {
    let nums = |k: &str, len: usize| -> Result<Option<Vec<f64>>, String> {
        match n.get(k) {
            None => Ok(None),
            Some(v) => {
                let a: Vec<f64> = v.as_array().into_iter().flatten().filter_map(|x| x.as_f64()).collect();
                if a.len() != len || a.iter().any(|x| !x.is_finite()) {
                    return Err(format!("a node's '{k}' is not {len} finite numbers"));
                }
                Ok(Some(a))
            }
        }
    };
    if let Some(m) = nums("matrix", 16)? {
        let mut a = [0.0; 16];
        a.copy_from_slice(&m);
        return Ok(DMat4::from_cols_array(&a));
    }
    let t = nums("translation", 3)?.unwrap_or(vec![0.0; 3]);
    let r = nums("rotation", 4)?.unwrap_or(vec![0.0, 0.0, 0.0, 1.0]);
    let s = nums("scale", 3)?.unwrap_or(vec![1.0; 3]);
    let q = DQuat::from_xyzw(r[0], r[1], r[2], r[3]);
    let q = if q.length_squared() > 0.0 { q.normalize() } else { DQuat::IDENTITY };
    Ok(DMat4::from_scale_rotation_translation(DVec3::new(s[0], s[1], s[2]), q, DVec3::new(t[0], t[1], t[2])))
}
