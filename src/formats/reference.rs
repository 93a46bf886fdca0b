//! The reference implementation's outputs (REFERENCES §2): a texture-space PLY of a fixed
//! Gaussian grid with `latent_0..7`, `light.npy` (shape (1, 16), one grey channel of degree-3 SH,
//! the first 9 used) and the decoder's parameters as a `.npy`, a `.safetensors` or PyTorch's own
//! `decoder_params.pth` of the tiny-cuda-nn layout (2,048 values: W0 32 × 16, W1 32 × 32, W2 16 × 32,
//! each row-major, input and output padded to 16; the padded inputs are taken as 0 — REFERENCES marks
//! 1.0 against 0.0 unverified). A `.safetensors` or `.pth` file (what the reference code writes with
//! `torch.save`: a zip of a pickle and its storages, read by the `pytorch-reader` crate, which
//! parses the pickle without executing it) holds the flat parameter tensor (F32, F16, BF16 or F64):
//! its only tensor, or the one named `params` (or ending in `.params`, as a state dict names it).
//!
//! Grid: Gaussian g = (i·res + j)·layers + l at x = (j + ½)·2/res − 1, y = (i + ½)·2/res − 1,
//! z = (l + ½)·2/layers − 1; texture coordinates are 0.5·(x, y, z) + ½ (so the thickness is 1
//! texture unit) and scales × 0.5.

use crate::core::splats::{Sh, Splats};
use crate::core::texture::{Appearance, Decoder, DenseLayer, GaussianTexture, Material, MaterialModel, LATENT_DIM};
use crate::error::{bad, ParseError};
use glam::Vec3;

/// The decoder of a flat tiny-cuda-nn parameter tensor (see the module docs).
pub fn tcnn_decoder(params: &[f32]) -> Result<Decoder, ParseError> {
    let sizes = [(32, 16), (32, 32), (16, 32)];
    let need: usize = sizes.iter().map(|(r, c)| r * c).sum();
    if params.len() != need {
        return bad(format!("decoder parameters: {} values, the 8 → 32 → 32 → 8 network padded to 16 has {need}", params.len()));
    }
    if params.iter().any(|v| !v.is_finite()) {
        return bad("decoder parameters: a value is not finite");
    }
    let mut at = 0;
    let layers = sizes
        .iter()
        .map(|&(rows, cols)| {
            let weights = params[at..at + rows * cols].to_vec();
            at += rows * cols;
            DenseLayer { rows, cols, weights }
        })
        .collect();
    Ok(Decoder { layers })
}

/// Of a file's named tensors, the decoder's: the only one, or the one named `params` (or ending in
/// `.params`); `what` names the format in errors.
fn pick_params<T>(mut tensors: Vec<(String, T)>, what: &str) -> Result<T, ParseError> {
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    if tensors.len() == 1 {
        return Ok(tensors.remove(0).1);
    }
    match tensors.iter().position(|(n, _)| n == "params" || n.ends_with(".params")) {
        Some(i) => Ok(tensors.swap_remove(i).1),
        None => {
            let names: Vec<&str> = tensors.iter().map(|(n, _)| n.as_str()).collect();
            bad(format!("{what}: {} tensors ({}) and none named `params`", names.len(), names.join(", ")))
        }
    }
}

/// Element types a decoder's parameters may have.
#[derive(Clone, Copy)]
enum Float {
    F32,
    F64,
    F16,
    BF16,
}

/// Little-endian values of type `t` in `d`, as f32.
fn floats(t: Float, d: &[u8]) -> Vec<f32> {
    match t {
        Float::F32 => d.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
        Float::F64 => d.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32).collect(),
        Float::F16 => d.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
        Float::BF16 => d.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
    }
}

/// The decoder's flat parameters from the bytes of a `.npy` or `.safetensors` file (module docs;
/// a PyTorch file is [`decoder_params_pytorch`]'s).
pub fn decoder_params(bytes: &[u8]) -> Result<Vec<f32>, ParseError> {
    if bytes.starts_with(b"\x93NUMPY") {
        return Ok(super::npy::parse(bytes)?.values);
    }
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| ParseError(format!("neither a .npy, a .safetensors nor a PyTorch file ({e})")))?;
    let view = pick_params(st.tensors(), "safetensors")?;
    use safetensors::Dtype;
    let t = match view.dtype() {
        Dtype::F32 => Float::F32,
        Dtype::F64 => Float::F64,
        Dtype::F16 => Float::F16,
        Dtype::BF16 => Float::BF16,
        other => return bad(format!("safetensors: the parameters are {other:?}; expected F32, F16, BF16 or F64")),
    };
    Ok(floats(t, view.data()))
}

/// Whether `bytes` begin like a PyTorch checkpoint: `torch.save`'s zip archive, or a bare pickle
/// (its legacy format).
pub fn is_pytorch(bytes: &[u8]) -> bool {
    bytes.starts_with(b"PK\x03\x04") || bytes.first() == Some(&0x80)
}

/// The decoder's flat parameters from the PyTorch checkpoint at `path` (`decoder_params.pth`;
/// module docs).
pub fn decoder_params_pytorch(path: &std::path::Path) -> Result<Vec<f32>, ParseError> {
    use pytorch_reader::{DType, PytorchReader};
    let r = PytorchReader::new(path).map_err(|e| ParseError(format!("PyTorch file: {e}")))?;
    let tensor = pick_params(r.tensors().iter().map(|(n, t)| (n.clone(), t)).collect(), "PyTorch file")?;
    let t = match tensor.dtype() {
        DType::F32 => Float::F32,
        DType::F64 => Float::F64,
        DType::F16 => Float::F16,
        DType::BF16 => Float::BF16,
        other => return bad(format!("PyTorch file: the parameters are {other:?}; expected float32, float64, float16 or bfloat16")),
    };
    let bytes = tensor.read().map_err(|e| ParseError(format!("PyTorch file: {e}")))?;
    Ok(floats(t, &bytes))
}

/// The light of a `light.npy` (1 × 16 or 16 grey coefficients; the first 9 used), as RGB.
pub fn grey_light(values: &[f32]) -> Result<Sh, ParseError> {
    if values.len() < 9 {
        return bad(format!("light: {} coefficients, expected 16 (or at least 9)", values.len()));
    }
    let l = Sh { degree: 2, coeffs: values[..9].iter().map(|&v| [v; 3]).collect() };
    crate::core::shading::check_light(&l).map_err(|e| ParseError(format!("light: {e}")))?;
    Ok(l)
}

/// The texture of the reference code's texture-space splats (read by the PLY reader), with its
/// latent features, `decoder` and `light`. The grid's layer count is the run of leading
/// Gaussians that share the first one's (x, y); offsets and scales are clamped into the texel
/// cube and the scale limit (counted in the second value).
pub fn texture(s: &Splats, decoder: Decoder, light: Sh) -> Result<(GaussianTexture, usize), ParseError> {
    let n = s.len();
    let cols: Option<Vec<&[f32]>> = (0..LATENT_DIM).map(|k| s.column(&format!("latent_{k}"))).collect();
    let cols = cols.ok_or_else(|| ParseError("not the reference code's texture-space PLY: no latent_0..7 properties".into()))?;
    let p0 = s.positions.first().copied().unwrap_or_default();
    let layers = s.positions.iter().take_while(|p| (p.x - p0.x).abs() < 1e-6 && (p.y - p0.y).abs() < 1e-6).count().max(1);
    let res = ((n / layers) as f64).sqrt().round() as usize;
    if res == 0 || res * res * layers != n {
        return bad(format!("{n} Gaussians are not a res × res × {layers} grid"));
    }
    let mut t = GaussianTexture::empty(layers, res, res, 1.0, 0);
    let (half, limit) = (t.grid().half_extent(), t.scale_limit());
    let mut clamped = 0;
    let mut values = vec![[0.0f32; LATENT_DIM]; t.texel_count()];
    for g in 0..n {
        let (l, j, i) = (g % layers, (g / layers) % res, g / (layers * res));
        let idx = t.index(l, i, j);
        let uv = s.positions[g] * 0.5 + Vec3::splat(0.5);
        let off = uv - t.texel_center(l, i, j);
        let sc = (s.scales[g].as_vec3() * 0.5).min(Vec3::splat(limit));
        let offc = off.clamp(-half, half);
        clamped += (offc != off || sc != s.scales[g].as_vec3() * 0.5) as usize;
        t.offsets[idx] = offc;
        t.scales[idx] = sc;
        t.rotations[idx] = s.rotations[g];
        t.opacities[idx] = s.opacities[g] as f32;
        values[idx] = std::array::from_fn(|k| cols[k][g]);
    }
    t.appearance = Appearance::Material(Material { values, model: MaterialModel::Latent(decoder), light });
    Ok((t, clamped))
}
