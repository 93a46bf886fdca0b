//! The GLB container: a JSON chunk and a BIN chunk, and a builder for buffer views and accessors.

use crate::error::ParseError;
use serde_json::{json, Value};

/// Collects binary data into one buffer, 4-byte aligned views, and the accessors that read them.
#[derive(Default)]
pub struct Builder {
    pub bin: Vec<u8>,
    pub views: Vec<Value>,
    pub accessors: Vec<Value>,
}

/// Per-component min and max of `n`-component elements.
fn min_max(values: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
    let mut lo = vec![f32::INFINITY; n];
    let mut hi = vec![f32::NEG_INFINITY; n];
    for e in values.chunks_exact(n) {
        for k in 0..n {
            lo[k] = lo[k].min(e[k]);
            hi[k] = hi[k].max(e[k]);
        }
    }
    (lo, hi)
}

/// Accessor component types.
pub const FLOAT: u32 = 5126;
pub const UNSIGNED_INT: u32 = 5125;
/// Buffer view targets.
pub const ARRAY_BUFFER: u32 = 34962;
pub const ELEMENT_ARRAY_BUFFER: u32 = 34963;

impl Builder {
    /// Adds a view of `bytes`; returns its index.
    pub fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut v = json!({"buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len()});
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    /// Adds a float accessor of `n`-component elements (`kind` = "SCALAR", "VEC3", …) over
    /// `values`; `bounds` adds min/max (required for POSITION).
    pub fn floats(&mut self, values: &[f32], n: usize, kind: &str, bounds: bool) -> usize {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        let count = values.len() / n;
        let mut a = json!({"bufferView": view, "componentType": FLOAT, "count": count, "type": kind});
        if bounds && count > 0 {
            let (lo, hi) = min_max(values, n);
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    /// Adds an accessor of `values`' count and type without a buffer view (its data comes from an
    /// extension, as SPZ compression's do); `bounds` adds min/max of `values` (POSITION's).
    pub fn placeholder(&mut self, values: &[f32], n: usize, kind: &str, bounds: bool) -> usize {
        let count = values.len() / n;
        let mut a = json!({"componentType": FLOAT, "count": count, "type": kind});
        if bounds && count > 0 {
            let (lo, hi) = min_max(values, n);
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }

    /// Adds a normalized integer accessor: `signed` → i16 (values in [−1, 1]), else u16 ([0, 1]).
    pub fn normalized(&mut self, values: &[f32], n: usize, kind: &str, signed: bool) -> usize {
        let bytes: Vec<u8> = if signed {
            values.iter().flat_map(|v| ((v.clamp(-1.0, 1.0) * 32767.0).round() as i16).to_le_bytes()).collect()
        } else {
            values.iter().flat_map(|v| ((v.clamp(0.0, 1.0) * 65535.0).round() as u16).to_le_bytes()).collect()
        };
        // Vertex attributes must be 4-byte aligned per element: VEC4 i16 and SCALAR u16 need a stride.
        let (elem, stride) = (2 * n, (2 * n).div_ceil(4) * 4);
        let bytes = if stride == elem {
            bytes
        } else {
            bytes.chunks_exact(elem).flat_map(|c| c.iter().copied().chain(std::iter::repeat_n(0, stride - elem))).collect()
        };
        let view = self.view(&bytes, Some(ARRAY_BUFFER));
        if stride != elem {
            self.views[view]["byteStride"] = json!(stride);
        }
        let ctype = if signed { 5122 } else { 5123 };
        self.accessors
            .push(json!({"bufferView": view, "componentType": ctype, "normalized": true, "count": values.len() / n, "type": kind}));
        self.accessors.len() - 1
    }

    /// [`Builder::normalized`] with the accessor's `min`/`max` (glTF requires them on `POSITION`):
    /// the stored integers' bounds, which the `normalized` flag does not change (glTF 2.0, 3.6.2.5).
    pub fn normalized_bounded(&mut self, values: &[f32], n: usize, kind: &str, signed: bool) -> usize {
        let a = self.normalized(values, n, kind, signed);
        let q = |v: f32| if signed { (v.clamp(-1.0, 1.0) * 32767.0).round() as f64 } else { (v.clamp(0.0, 1.0) * 65535.0).round() as f64 };
        let (mut lo, mut hi) = (vec![0.0f64; n], vec![0.0f64; n]);
        for (k, &v) in values.iter().enumerate() {
            let c = k % n;
            if k < n {
                (lo[c], hi[c]) = (q(v), q(v));
            }
            lo[c] = lo[c].min(q(v));
            hi[c] = hi[c].max(q(v));
        }
        self.accessors[a]["min"] = json!(lo);
        self.accessors[a]["max"] = json!(hi);
        a
    }

    /// Adds a u32 SCALAR accessor that is not a mesh's index buffer (no buffer-view target).
    pub fn uints(&mut self, values: &[u32]) -> usize {
        self.u32_accessor(values, None)
    }

    /// Adds a u32 index accessor.
    pub fn indices(&mut self, idx: &[u32]) -> usize {
        self.u32_accessor(idx, Some(ELEMENT_ARRAY_BUFFER))
    }

    fn u32_accessor(&mut self, values: &[u32], target: Option<u32>) -> usize {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = self.view(&bytes, target);
        self.accessors.push(json!({"bufferView": view, "componentType": UNSIGNED_INT, "count": values.len(), "type": "SCALAR"}));
        self.accessors.len() - 1
    }

    /// Writes the GLB: `doc` gets the accessors, views and the buffer.
    pub fn finish(mut self, mut doc: Value, w: &mut dyn std::io::Write) -> std::io::Result<()> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        doc["accessors"] = Value::Array(self.accessors);
        doc["bufferViews"] = Value::Array(self.views);
        doc["buffers"] = json!([{"byteLength": self.bin.len()}]);
        let mut js = serde_json::to_vec(&doc).map_err(std::io::Error::other)?;
        while js.len() % 4 != 0 {
            js.push(b' ');
        }
        let total = 12 + 8 + js.len() + 8 + self.bin.len();
        w.write_all(b"glTF")?;
        w.write_all(&2u32.to_le_bytes())?;
        w.write_all(&(total as u32).to_le_bytes())?;
        w.write_all(&(js.len() as u32).to_le_bytes())?;
        w.write_all(b"JSON")?;
        w.write_all(&js)?;
        w.write_all(&(self.bin.len() as u32).to_le_bytes())?;
        w.write_all(b"BIN\0")?;
        w.write_all(&self.bin)
    }
}

impl Builder {
    /// Writes JSON glTF to `json` with the buffer in a separate file named `bin_name` (written by
    /// the caller from the returned bytes, beside the JSON).
    pub fn finish_gltf(mut self, mut doc: Value, bin_name: &str, json: &mut dyn std::io::Write) -> std::io::Result<Vec<u8>> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        doc["accessors"] = Value::Array(self.accessors);
        doc["bufferViews"] = Value::Array(self.views);
        doc["buffers"] = json!([{"byteLength": self.bin.len(), "uri": bin_name}]);
        json.write_all(&serde_json::to_vec_pretty(&doc).map_err(std::io::Error::other)?)?;
        Ok(self.bin)
    }
}

/// Splits a GLB into its JSON document and BIN chunk.
pub fn parse(bytes: &[u8]) -> Result<(Value, Vec<u8>), ParseError> {
    let u32_at = |o: usize| bytes.get(o..o + 4).map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]));
    if bytes.get(0..4) != Some(b"glTF") {
        return Err("not a GLB file (no 'glTF' magic)".into());
    }
    if u32_at(4) != Some(2) {
        return Err("GLB version is not 2".into());
    }
    let mut pos = 12;
    let (mut doc, mut bin) = (None, Vec::new());
    while pos + 8 <= bytes.len() {
        let len = u32_at(pos).unwrap_or(0) as usize;
        let kind = &bytes[pos + 4..pos + 8];
        let data = bytes.get(pos + 8..pos + 8 + len).ok_or("GLB chunk runs past the end of the file (truncated?)")?;
        match kind {
            b"JSON" => doc = Some(serde_json::from_slice::<Value>(data).map_err(|e| format!("GLB JSON: {e}"))?),
            b"BIN\0" => bin = data.to_vec(),
            _ => {}
        }
        pos += 8 + len;
    }
    Ok((doc.ok_or("GLB has no JSON chunk")?, bin))
}

/// Re-emits a GLB with its JSON transformed by `f` (the BIN chunk is kept byte for byte).
pub fn rewrite_json(bytes: &[u8], f: impl FnOnce(&mut Value)) -> Result<Vec<u8>, ParseError> {
    let (mut doc, bin) = parse(bytes)?;
    f(&mut doc);
    let mut js = serde_json::to_vec(&doc).map_err(|e| e.to_string())?;
    while js.len() % 4 != 0 {
        js.push(b' ');
    }
    let mut out = Vec::with_capacity(bytes.len());
    let total = 12 + 8 + js.len() + if bin.is_empty() { 0 } else { 8 + bin.len() };
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(js.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&js);
    if !bin.is_empty() {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(b"BIN\0");
        out.extend_from_slice(&bin);
    }
    Ok(out)
}

/// Replaces the attributes of every `KHR_gaussian_splatting` primitive by its POSITION alone, so
/// that readers which reject colon attribute names (the `gltf` crate) still read the rest.
pub fn strip_splat_attributes(doc: &mut Value) {
    for m in doc["meshes"].as_array_mut().into_iter().flatten() {
        for p in m["primitives"].as_array_mut().into_iter().flatten() {
            if p["extensions"].get("KHR_gaussian_splatting").is_some() {
                let pos = p["attributes"]["POSITION"].clone();
                p["attributes"] = serde_json::json!({"POSITION": pos});
            }
        }
    }
}
