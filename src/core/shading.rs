//! Materials and light (paper Sec. 3.5): the one home of the shading model, the decoder's
//! evaluation, light specifications and the conversion of shaded materials into per-Gaussian SH
//! radiance (what every renderer and every client that knows only SH colour draws).
//!
//! **Shading** (REFERENCES §2, the reference code's model with its intended specular term):
//! colour(ω) = kd · max(0, E(n)) + ks · max(0, S(r)), where ω is the unit direction from the
//! Gaussian towards the viewer, n the unit shading normal, r = 2(n·ω)n − ω the reflected view
//! direction, E(n) = Σ_{l ≤ 2} Â_l/π · Σ_m L_lm Y_lm(n) with Â = (π, 2π/3, π/4) (so a light of
//! irradiance I gives E = I on a surface facing it), and S(r) = Σ_{l ≤ 2} exp(−l²/2g) Σ_m L_lm
//! Y_lm(r) (band attenuation by the glossiness g). L is the light's radiance as RGB SH in the 3DGS
//! basis (degree ≤ 2), Y the basis of [`crate::core::sh`]. Values are display-referred, no gamma.
//!
//! **Light conventions.** `sun:DX,DY,DZ[,R,G,B]`: a distant light towards (DX, DY, DZ) (need not be
//! unit) of irradiance (R, G, B) (default 1), L_lm = π·I·Y_lm(d̂), so E(n) ≈ I·max(0, n·d̂);
//! `ambient:R,G,B`: constant radiance with E = (R, G, B) for every normal; `sh:FILE.json`,
//! `env:FILE` and `world:FILE[,STRENGTH]` (a Blender world's equirectangular map: +z up) are read
//! by `formats::light`. Terms joined with `+` add. A decomposed capture's light
//! is grey and scaled so that its largest irradiance over all normals is 1: the capture's exposure
//! lives in kd, and a unit sun facing a surface gives it the brightness it had in the capture.
//!
//! **Materials on splats.** A relightable set of splats carries its Phong parameters as the extra
//! columns named in [`PHONG`] (normals in the splats' own frame); [`relight`] turns them into SH
//! radiance under a light, fitted by least squares on [`fit_directions`].

use crate::core::sh;
use crate::core::splats::{Column, Sh, Splats};
use crate::core::texture::{Decoder, MaterialModel, LATENT_DIM};
pub use crate::error::LightError;
use glam::Vec3;
use std::sync::OnceLock;

/// Names of the 8 Phong columns, in the order of a material texel's values: kd (RGB), ks, g,
/// shading normal (x, y, z).
pub const PHONG: [&str; LATENT_DIM] = ["kd_0", "kd_1", "kd_2", "ks", "gloss", "normal_0", "normal_1", "normal_2"];

/// Â_l / π for bands 0, 1, 2 (Ramamoorthi–Hanrahan's clamped-cosine convolution).
const IRRADIANCE_BAND: [f32; 3] = [1.0, 2.0 / 3.0, 0.25];

/// Largest light degree the model uses (the reference code uses the first 9 coefficients).
pub const LIGHT_DEGREE: u8 = 2;

/// One Gaussian's Phong parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Phong {
    pub kd: Vec3,
    pub ks: f32,
    pub gloss: f32,
    /// Unit shading normal.
    pub normal: Vec3,
}

impl Phong {
    /// From a material texel's 8 values (the normal renormalised; a zero normal becomes +z).
    pub fn from_values(v: &[f32; LATENT_DIM]) -> Phong {
        let n = Vec3::new(v[5], v[6], v[7]);
        Phong { kd: Vec3::new(v[0], v[1], v[2]), ks: v[3], gloss: v[4].max(1.0), normal: n.try_normalize().unwrap_or(Vec3::Z) }
    }

    pub fn to_values(&self) -> [f32; LATENT_DIM] {
        let (k, n) = (self.kd, self.normal);
        [k.x, k.y, k.z, self.ks, self.gloss, n.x, n.y, n.z]
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn softplus(x: f32) -> f32 {
    // ln(1 + eˣ) without overflow.
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// The decoder's forward pass on one latent (REFERENCES §2): the input is sigmoid(latent), ReLU
/// after every layer but the last, no biases; outputs kd = sigmoid(o0..2), ks = sigmoid(o3),
/// g = softplus(o4) + 1, normal = o5..7 / (|o5..7| + 1e-4). A layer whose column count exceeds the
/// values it gets (tiny-cuda-nn pads to 16) sees zeros there; extra rows are ignored.
pub fn decode(decoder: &Decoder, latent: &[f32; LATENT_DIM]) -> [f32; LATENT_DIM] {
    let mut x: Vec<f32> = latent.iter().map(|&v| sigmoid(v)).collect();
    let last = decoder.layers.len().saturating_sub(1);
    for (k, layer) in decoder.layers.iter().enumerate() {
        let mut y = vec![0.0f32; layer.rows];
        for (r, out) in y.iter_mut().enumerate() {
            let row = &layer.weights[r * layer.cols..(r + 1) * layer.cols];
            *out = row.iter().zip(&x).map(|(w, v)| w * v).sum();
            if k < last {
                *out = out.max(0.0);
            }
        }
        x = y;
    }
    x.resize(LATENT_DIM, 0.0);
    let n = Vec3::new(x[5], x[6], x[7]);
    let n = n / (n.length() + 1e-4);
    [sigmoid(x[0]), sigmoid(x[1]), sigmoid(x[2]), sigmoid(x[3]), softplus(x[4]) + 1.0, n.x, n.y, n.z]
}

/// Per-splat materials as a renderer shades them: Phong values, or latents with the decoder that
/// turns them into Phong values (what the GPU's shading pass decodes itself, `render::gpu`).
#[derive(Clone, Debug, PartialEq)]
pub struct Materials {
    /// One row of 8 values per splat, in the splats' order.
    pub values: Vec<[f32; LATENT_DIM]>,
    pub model: MaterialModel,
}

impl Materials {
    /// Each splat's Phong values (decoded on the CPU for latents).
    pub fn phong(&self) -> Vec<[f32; LATENT_DIM]> {
        use rayon::prelude::*;
        match &self.model {
            MaterialModel::Phong => self.values.clone(),
            MaterialModel::Latent(d) => self.values.par_iter().map(|v| decode(d, v)).collect(),
        }
    }

    /// The Phong columns of splats that carry them ([`PHONG`]).
    pub fn of_splats(s: &Splats) -> Option<Materials> {
        phong_columns(s).map(|values| Materials { values, model: MaterialModel::Phong })
    }
}

/// A material texel's Phong values: itself for Phong, decoded for latents.
pub fn phong_values(model: &MaterialModel, v: &[f32; LATENT_DIM]) -> [f32; LATENT_DIM] {
    match model {
        MaterialModel::Phong => *v,
        MaterialModel::Latent(d) => decode(d, v),
    }
}

/// The basis to degree 2 at `d`, f32.
fn basis9(d: Vec3) -> [f32; 9] {
    let b = sh::basis([d.x as f64, d.y as f64, d.z as f64]);
    std::array::from_fn(|k| b[k] as f32)
}

/// Band of coefficient k.
pub fn band(k: usize) -> usize {
    match k {
        0 => 0,
        1..=3 => 1,
        _ => 2,
    }
}

/// E(n): the irradiance term, per channel (may be negative: SH ringing; shading clamps it).
pub fn irradiance(light: &Sh, n: Vec3) -> Vec3 {
    let b = basis9(n);
    let mut e = Vec3::ZERO;
    for (k, c) in light.coeffs.iter().take(9).enumerate() {
        e += Vec3::from(*c) * (IRRADIANCE_BAND[band(k)] * b[k]);
    }
    e
}

/// Per band l ≤ 2, Σ_m L_lm Y_lm(r) per channel: the specular term before attenuation,
/// S_g(r) = Σ_l a_l(g) · bands_l with a = [`attenuation`] (what a fit over many glossinesses reuses).
pub fn specular_bands(light: &Sh, r: Vec3) -> [Vec3; 3] {
    let b = basis9(r);
    let mut o = [Vec3::ZERO; 3];
    for (k, c) in light.coeffs.iter().take(9).enumerate() {
        o[band(k)] += Vec3::from(*c) * b[k];
    }
    o
}

/// The band attenuation exp(−l²/2g) of glossiness g, for l = 0, 1, 2.
pub fn attenuation(gloss: f32) -> [f32; 3] {
    [1.0, (-1.0 / (2.0 * gloss)).exp(), (-4.0 / (2.0 * gloss)).exp()]
}

/// S(r): the light's radiance at `r` with band attenuation exp(−l²/2g), per channel (unclamped).
pub fn specular(light: &Sh, r: Vec3, gloss: f32) -> Vec3 {
    let (b, a) = (specular_bands(light, r), attenuation(gloss));
    b[0] + b[1] * a[1] + b[2] * a[2]
}

/// The view direction `towards_viewer` mirrored about the unit normal `n`: 2(n·ω)n − ω.
pub fn reflect(towards_viewer: Vec3, n: Vec3) -> Vec3 {
    2.0 * n.dot(towards_viewer) * n - towards_viewer
}

/// The shaded colour of `m` seen from unit direction `towards_viewer`.
pub fn shade(light: &Sh, m: &Phong, towards_viewer: Vec3) -> Vec3 {
    let r = reflect(towards_viewer, m.normal);
    m.kd * irradiance(light, m.normal).max(Vec3::ZERO) + m.ks * specular(light, r, m.gloss).max(Vec3::ZERO)
}

/// The light of a unit-irradiance sun towards `d` (any length) of colour `rgb`.
pub fn sun(d: Vec3, rgb: Vec3) -> Sh {
    let b = basis9(d.normalize());
    Sh { degree: LIGHT_DEGREE, coeffs: (0..9).map(|k| (rgb * (std::f32::consts::PI * b[k])).to_array()).collect() }
}

/// Constant radiance with irradiance `rgb` for every normal.
pub fn ambient(rgb: Vec3) -> Sh {
    let mut c = vec![[0.0; 3]; 9];
    c[0] = (rgb / sh::C0 as f32).to_array();
    Sh { degree: LIGHT_DEGREE, coeffs: c }
}

/// `a + b`, both lights (any degree ≤ 2), as a degree-2 light.
pub fn add(a: &Sh, b: &Sh) -> Sh {
    let mut c = vec![[0.0f32; 3]; 9];
    for s in [a, b] {
        for (k, v) in s.coeffs.iter().take(9).enumerate() {
            for ch in 0..3 {
                c[k][ch] += v[ch];
            }
        }
    }
    Sh { degree: LIGHT_DEGREE, coeffs: c }
}

/// A light turned by rotation `r` (what `ShRotation` does for splats).
pub fn rotate(light: &Sh, r: glam::DMat3) -> Sh {
    let mut l = light.clone();
    if l.degree > 0 {
        sh::ShRotation::new(r).apply(&mut l.coeffs);
    }
    l
}

/// A light's SH as given (1, 4 or 9 RGB triples), checked: finite, non-negative DC.
pub fn light_from_coeffs(coeffs: Vec<[f32; 3]>) -> Result<Sh, LightError> {
    let degree = match coeffs.len() {
        1 => 0,
        4 => 1,
        9 => 2,
        n => return Err(LightError::Count(n)),
    };
    let sh = Sh { degree, coeffs };
    check_light(&sh)?;
    Ok(sh)
}

/// A light is finite and its DC (mean radiance) non-negative per channel.
pub fn check_light(l: &Sh) -> Result<(), LightError> {
    if let Some(k) = l.coeffs.iter().position(|c| c.iter().any(|v| !v.is_finite())) {
        return Err(LightError::NonFinite(k));
    }
    if let Some(ch) = (0..3).find(|&ch| l.coeffs.first().is_some_and(|c| c[ch] < 0.0)) {
        return Err(LightError::Negative(ch, l.coeffs[0][ch]));
    }
    Ok(())
}

/// One term of a light specification.
#[derive(Clone, Debug, PartialEq)]
pub enum LightTerm {
    Sun {
        direction: Vec3,
        rgb: Vec3,
    },
    Ambient(Vec3),
    /// `sh:FILE.json`: `{"coeffs": [[r, g, b], …]}` (read by `formats::light`).
    ShFile(std::path::PathBuf),
    /// `env:FILE.exr|FILE.hdr`: an equirectangular map projected to SH (`formats::light`).
    Env(std::path::PathBuf),
    /// `world:FILE[,STRENGTH]`: an equirectangular map as a Blender world maps it (+z up, the
    /// centre column towards +x, what the add-on's bakes use: the mesh comes in Blender's axes),
    /// times STRENGTH (the Background node's; default 1) (`formats::light`).
    World {
        path: std::path::PathBuf,
        strength: f32,
    },
}

/// `--light SPEC`: terms joined with `+` (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct LightSpec(pub Vec<LightTerm>);

fn numbers(spec: &str, body: &str, counts: &[usize]) -> Result<Vec<f32>, LightError> {
    let v: Result<Vec<f32>, _> = body.split(',').map(|t| t.trim().parse::<f32>()).collect();
    let v = v.map_err(|_| LightError::Spec(spec.into(), "expected comma-separated numbers".into()))?;
    if !counts.contains(&v.len()) {
        return Err(LightError::Spec(
            spec.into(),
            format!("expected {} numbers, got {}", counts.iter().map(|c| c.to_string()).collect::<Vec<_>>().join(" or "), v.len()),
        ));
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(LightError::Spec(spec.into(), "numbers must be finite".into()));
    }
    Ok(v)
}

impl std::str::FromStr for LightSpec {
    type Err = LightError;
    fn from_str(s: &str) -> Result<LightSpec, LightError> {
        let mut terms = Vec::new();
        for t in s.split('+') {
            let t = t.trim();
            let (kind, body) = t
                .split_once(':')
                .ok_or_else(|| LightError::Spec(t.into(), "expected sun:…, ambient:…, sh:FILE.json, env:FILE or world:FILE".into()))?;
            terms.push(match kind {
                "sun" => {
                    let v = numbers(t, body, &[3, 6])?;
                    let d = Vec3::new(v[0], v[1], v[2]);
                    if d.length() < 1e-6 {
                        return Err(LightError::Spec(t.into(), "the direction is zero".into()));
                    }
                    let rgb = if v.len() == 6 { Vec3::new(v[3], v[4], v[5]) } else { Vec3::ONE };
                    if rgb.min_element() < 0.0 {
                        return Err(LightError::Spec(t.into(), "intensities must be non-negative".into()));
                    }
                    LightTerm::Sun { direction: d, rgb }
                }
                "ambient" => {
                    let v = numbers(t, body, &[3])?;
                    if v.iter().any(|&x| x < 0.0) {
                        return Err(LightError::Spec(t.into(), "intensities must be non-negative".into()));
                    }
                    LightTerm::Ambient(Vec3::new(v[0], v[1], v[2]))
                }
                "sh" => LightTerm::ShFile(body.into()),
                "env" => LightTerm::Env(body.into()),
                "world" => {
                    // A trailing ",NUMBER" is the strength; anything else is part of the path.
                    let (path, strength) = match body.rsplit_once(',').map(|(p, v)| (p, v.trim().parse::<f32>())) {
                        Some((p, Ok(v))) => (p, v),
                        _ => (body, 1.0),
                    };
                    if !(strength.is_finite() && strength >= 0.0) {
                        return Err(LightError::Spec(t.into(), "the strength must be a finite number ≥ 0".into()));
                    }
                    LightTerm::World { path: path.into(), strength }
                }
                _ => return Err(LightError::Spec(t.into(), format!("unknown light kind '{kind}' (sun, ambient, sh, env, world)"))),
            });
        }
        Ok(LightSpec(terms))
    }
}

/// The light of `spec`, with the SH of its file terms given by `file` (which reads them).
pub fn light_of<E>(spec: &LightSpec, mut file: impl FnMut(&LightTerm) -> Result<Sh, E>) -> Result<Sh, E> {
    let mut l = Sh { degree: LIGHT_DEGREE, coeffs: vec![[0.0; 3]; 9] };
    for t in &spec.0 {
        let term = match t {
            LightTerm::Sun { direction, rgb } => sun(*direction, *rgb),
            LightTerm::Ambient(rgb) => ambient(*rgb),
            _ => file(t)?,
        };
        l = add(&l, &term);
    }
    Ok(l)
}

/// Projects an equirectangular radiance map (`width` × `height` RGB, row 0 at the top) onto SH of
/// degree 2. Pixel (x, y) looks towards θ = π(y + ½)/H from +y (up), φ = 2π(x + ½)/W, direction
/// (sin θ sin φ, cos θ, −sin θ cos φ): the left edge looks along −z, the centre column along +z.
/// [`BLENDER_WORLD_TURN`] turns this frame into a Blender world's.
pub fn project_equirect(width: usize, height: usize, rgb: &[[f32; 3]]) -> Sh {
    let mut c = [[0.0f64; 3]; 9];
    let (w, h) = (width as f64, height as f64);
    for y in 0..height {
        let th = std::f64::consts::PI * (y as f64 + 0.5) / h;
        let dw = (2.0 * std::f64::consts::PI / w) * (std::f64::consts::PI / h) * th.sin();
        for x in 0..width {
            let ph = 2.0 * std::f64::consts::PI * (x as f64 + 0.5) / w;
            let d = [th.sin() * ph.sin(), th.cos(), -th.sin() * ph.cos()];
            let b = sh::basis(d);
            let p = rgb[y * width + x];
            for k in 0..9 {
                for ch in 0..3 {
                    c[k][ch] += p[ch] as f64 * b[k] * dw;
                }
            }
        }
    }
    Sh { degree: LIGHT_DEGREE, coeffs: c.iter().map(|v| v.map(|x| x as f32)).collect() }
}

/// The rotation taking [`project_equirect`]'s directions to those a Blender world gives the same
/// pixel: Blender maps direction d to u = ½ − atan2(d.y, d.x)/2π, v = ½ + asin(d.z)/π (+z up, the
/// centre column towards +x), so its (x, y, z) is this frame's (z, x, y). A light projected from a map
/// and turned by it ([`rotate`]) is in Blender's world axes.
pub const BLENDER_WORLD_TURN: glam::DMat3 = glam::DMat3::from_cols(glam::DVec3::Y, glam::DVec3::Z, glam::DVec3::X);

/// The main direction of a light (towards it): the direction of its band-1 vector, which is a
/// sun's own direction; `None` without band 1.
pub fn main_direction(light: &Sh) -> Option<Vec3> {
    if light.coeffs.len() < 4 {
        return None;
    }
    let lum = |c: [f32; 3]| (c[0] + c[1] + c[2]) / 3.0;
    // Y1 = (−C1·y, C1·z, −C1·x).
    let d = Vec3::new(-lum(light.coeffs[3]), -lum(light.coeffs[1]), lum(light.coeffs[2]));
    d.try_normalize()
}

/// The fit directions, their degree-3 basis values and the basis' pseudo-inverse (16 × n).
pub type FitDirections = (Vec<Vec3>, Vec<[f32; 16]>, nalgebra::DMatrix<f64>);

/// The unit directions SH radiance is fitted on: a Fibonacci sphere of 96 (enough for degree 3's
/// 16 coefficients to be overdetermined six times), with the degree-3 pseudo-inverse.
pub fn fit_directions() -> &'static FitDirections {
    static FIT: OnceLock<FitDirections> = OnceLock::new();
    FIT.get_or_init(|| {
        let n = 96;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        let dirs: Vec<Vec3> = (0..n)
            .map(|i| {
                let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
                let r = (1.0 - z * z).sqrt();
                let a = golden * i as f64;
                Vec3::new((r * a.cos()) as f32, (r * a.sin()) as f32, z as f32)
            })
            .collect();
        let basis: Vec<[f32; 16]> = dirs.iter().map(|d| sh::basis([d.x as f64, d.y as f64, d.z as f64]).map(|v| v as f32)).collect();
        let a = nalgebra::DMatrix::from_fn(n, 16, |r, c| basis[r][c] as f64);
        let pinv = a.pseudo_inverse(1e-10).expect("the Fibonacci basis has full rank");
        (dirs, basis, pinv)
    })
}

/// Whether the splats carry every [`PHONG`] column (a check, not a copy: see [`phong_columns`]).
pub fn has_phong_columns(s: &Splats) -> bool {
    PHONG.iter().all(|n| s.column(n).is_some())
}

/// The Phong values of splat columns, if the splats carry them ([`PHONG`]).
pub fn phong_columns(s: &Splats) -> Option<Vec<[f32; LATENT_DIM]>> {
    let cols: Option<Vec<&[f32]>> = PHONG.iter().map(|n| s.column(n)).collect();
    let cols = cols?;
    Some((0..s.len()).map(|i| std::array::from_fn(|k| cols[k][i])).collect())
}

/// Columns [`PHONG`] holding `values` (one row per splat).
pub fn phong_to_columns(values: &[[f32; LATENT_DIM]]) -> Vec<Column> {
    PHONG.iter().enumerate().map(|(k, n)| Column { name: (*n).into(), values: values.iter().map(|v| v[k]).collect() }).collect()
}

/// Each material's SH radiance (degree `degree` ≤ 3) under `light`: the shading at the fit
/// directions, least-squares projected. SH colour is evaluated at the direction from the camera
/// towards the splat, the opposite of the shading's towards-viewer direction. The diffuse term is
/// view-independent, so degree 0 holds it exactly; the specular lobe's sharpness beyond degree 3
/// (g above ~10) is what a fit cannot hold.
pub fn relight(values: &[[f32; LATENT_DIM]], light: &Sh, degree: u8) -> Sh {
    use rayon::prelude::*;
    let (dirs, _, pinv) = fit_directions();
    let per = crate::core::convention::sh_coeffs(degree);
    let p: Vec<f32> = (0..per).flat_map(|r| (0..dirs.len()).map(move |c| (r, c))).map(|(r, c)| pinv[(r, c)] as f32).collect();
    let coeffs: Vec<[f32; 3]> = values
        .par_iter()
        .flat_map_iter(|v| {
            let m = Phong::from_values(v);
            let cols: Vec<Vec3> = dirs.iter().map(|d| shade(light, &m, -*d) - Vec3::splat(0.5)).collect();
            let mut out = vec![[0.0f32; 3]; per];
            for (r, o) in out.iter_mut().enumerate() {
                let mut acc = Vec3::ZERO;
                for (c, col) in cols.iter().enumerate() {
                    acc += *col * p[r * dirs.len() + c];
                }
                *o = acc.to_array();
            }
            out
        })
        .collect();
    Sh { degree, coeffs }
}

/// Each material's colour seen from `eye` (exact per splat at its view direction), as degree-0 SH:
/// what a renderer draws for one camera.
pub fn relight_towards(positions: &[Vec3], values: &[[f32; LATENT_DIM]], light: &Sh, eye: Vec3) -> Sh {
    use rayon::prelude::*;
    let coeffs = positions
        .par_iter()
        .zip(values.par_iter())
        .map(|(p, v)| {
            let w = (eye - *p).try_normalize().unwrap_or(Vec3::Z);
            ((shade(light, &Phong::from_values(v), w) - Vec3::splat(0.5)) / sh::C0 as f32).to_array()
        })
        .collect();
    Sh { degree: 0, coeffs }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sun_irradiance_is_its_intensity_facing_it() {
        let l = sun(Vec3::new(0.0, 2.0, 0.0), Vec3::new(1.0, 0.5, 0.25));
        let e = irradiance(&l, Vec3::Y);
        // Degree 2 of the clamped cosine overshoots at the peak by 1/16.
        assert!((e.x - 17.0 / 16.0).abs() < 1e-4 && (e.y - 17.0 / 32.0).abs() < 1e-4, "{e}");
        assert!(irradiance(&l, -Vec3::Y).x.abs() < 0.1);
        let a = ambient(Vec3::splat(0.3));
        for n in [Vec3::X, Vec3::Y, -Vec3::Z] {
            assert!((irradiance(&a, n) - Vec3::splat(0.3)).abs().max_element() < 1e-6);
        }
        assert!((main_direction(&l).unwrap() - Vec3::Y).length() < 1e-5);
        let d = Vec3::new(0.3, -0.5, 0.8).normalize();
        assert!((main_direction(&sun(d, Vec3::ONE)).unwrap() - d).length() < 1e-5);
    }

    #[test]
    fn relight_holds_diffuse_exactly_and_rotation_turns_lights() {
        let m = Phong { kd: Vec3::new(0.6, 0.4, 0.2), ks: 0.3, gloss: 3.0, normal: Vec3::new(0.2, 0.1, 1.0).normalize() };
        let l = add(&sun(Vec3::new(1.0, 0.0, 1.0), Vec3::ONE), &ambient(Vec3::splat(0.2)));
        let sh3 = relight(&[m.to_values()], &l, 3);
        let mut err: f32 = 0.0;
        for d in &fit_directions().0 {
            let c = Vec3::from(sh::eval(&sh3.coeffs, d.to_array()));
            err = err.max((c - shade(&l, &m, -*d).max(Vec3::ZERO)).abs().max_element());
        }
        assert!(err < 0.08, "{err}");
        let rot = glam::DMat3::from_rotation_z(0.7);
        let lr = rotate(&l, rot);
        let n = Vec3::new(0.3, 0.2, 0.9).normalize();
        let e1 = irradiance(&l, n);
        let e2 = irradiance(&lr, (rot.as_mat3()) * n);
        assert!((e1 - e2).abs().max_element() < 1e-4, "{e1} {e2}");
    }

    #[test]
    fn specs_parse_and_refuse() {
        let s: LightSpec = "sun:0,1,0+ambient:0.2,0.2,0.25".parse().unwrap();
        assert_eq!(s.0.len(), 2);
        for bad in ["sun:0,0,0", "sun:1,2", "moon:1,2,3", "ambient:-1,0,0", "sun:1,0,0,1,nan,1", "sun"] {
            assert!(bad.parse::<LightSpec>().is_err(), "{bad}");
        }
        assert!(matches!(light_from_coeffs(vec![[0.0; 3]; 5]), Err(LightError::Count(5))));
        assert!(matches!(light_from_coeffs(vec![[-1.0, 0.0, 0.0]]), Err(LightError::Negative(0, _))));
        assert!(matches!(light_from_coeffs(vec![[f32::NAN, 0.0, 0.0]; 4]), Err(LightError::NonFinite(0))));
    }

    #[test]
    fn equirect_of_a_constant_is_ambient() {
        let (w, h) = (64, 32);
        let l = project_equirect(w, h, &vec![[0.5, 0.5, 0.5]; w * h]);
        let e = irradiance(&l, Vec3::new(0.3, 0.9, 0.1).normalize());
        assert!((e.x - 0.5).abs() < 0.005, "{e}");
        assert!(l.coeffs[1..].iter().all(|c| c[0].abs() < 1e-2));
    }
}
