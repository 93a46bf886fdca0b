//! Material–light decomposition without training images (paper Sec. 3.5): from each Gaussian's
//! own SH radiance over the view directions a capture could have seen, a grey capture light and
//! per-Gaussian Phong materials whose shading ([`crate::core::shading`]) reproduces it.
//!
//! 1. **Normals**: each Gaussian's shortest axis, turned to the outer side (+z, the texture's up).
//! 2. **Samples**: the radiance max(0, 0.5 + SH) towards [`VIEW_DIRECTIONS`] directions of the
//!    upper hemisphere at least 17° above the surface (lower ones no capture camera saw reliably),
//!    cosine-distributed (a view weighs as much as the patch's projected area towards it).
//! 3. **Light** (the albedo–light ambiguity), modelled as a sun and a sky:
//!    - *direction* from the highlights: a specular lobe is linear in the light, so one
//!      least-squares fit of every Gaussian's view-dependent radiance c(ω) − c̄ by the light's
//!      bands 1–2 seen at the reflected direction r = 2(n·ω)n − ω gives a band-1 vector along the
//!      sun (`highlight_direction`); a capture without view-dependent colour gets a sun from
//!      above (+z);
//!    - *sun and sky irradiance* from the paper's prior that kd is smooth between neighbours:
//!      with kd = y / E(n), neighbouring occupied texels i, j (rows, columns, layers) should have
//!      y_i·E(n_j) − y_j·E(n_i) ≈ 0, linear in (sky, sun), solved as the generalized eigenvector
//!      of a 2 × 2 problem, y each Gaussian's darkest view sample (the diffuse term with the
//!      least highlight in it; `sun_and_sky`). Measured on synthetic ground truth: the same
//!      prior over all 9 SH coefficients, with the mean colour, absorbs the highlights into the
//!      light and points it 130–175° away; this form is 0.03° off;
//!    - *the split kept*: the prior's share of sun, or one of 0, 0.2, …, 1 where it lets the
//!      materials explain the capture clearly better on a subsample (`best_split`): where normals are
//!      noisy (grass blades' shortest axes) the prior leaves the split loose (lawn A: 28.1 dB top
//!      view with the chosen split, 26.2 with the prior's).
//!
//!    The light is grey, its scale puts the largest irradiance over all normals at 1 (see the
//!    convention in `core::shading`).
//! 4. **Materials**: per Gaussian, per shading normal (the geometric one, or one of
//!    [`NORMAL_CANDIDATES`] over the hemisphere when its residual is 20 % smaller: a capture's
//!    view-dependent colour is mostly a specular lobe whose direction the normal sets) and per
//!    glossiness of [`GLOSSES`], the least-squares kd (RGB) and ks (grey) of
//!    c(ω) = kd·max(0, E(n)) + ks·max(0, S_g(r)) on the samples, ks clamped to [0, 1] and kd to
//!    [0, [`KD_MAX`]]; the smallest residual wins.

use crate::core::sh;
use crate::core::shading::{self, Phong};
use crate::core::splats::Sh;
use crate::core::texture::{Appearance, GaussianTexture, Material, MaterialModel, LATENT_DIM};
use crate::error::TexturizeError;
use glam::Vec3;
use nalgebra::{SMatrix, SVector};
use rayon::prelude::*;

/// Samples per Gaussian (upper hemisphere, elevation ≥ 17°).
pub const VIEW_DIRECTIONS: usize = 32;
/// Glossiness candidates (the reference decoder's g = softplus + 1 ≥ 1).
pub const GLOSSES: [f32; 9] = [1.0, 1.6, 2.6, 4.2, 6.8, 11.0, 18.0, 47.0, 200.0];
/// Largest diffuse colour: a capture's exposure lives in kd (the light peaks at 1), and a
/// Gaussian the estimated light barely reaches would otherwise need an unbounded kd.
pub const KD_MAX: f32 = 2.0;
/// Shading normals tried besides the geometric one (the paper's decoder outputs its own normal,
/// initialised from the geometry): a Fibonacci hemisphere.
pub const NORMAL_CANDIDATES: usize = 48;
/// How much smaller a candidate normal's residual must be than the geometric normal's to win.
const NORMAL_PREFERENCE: f64 = 0.8;
/// Irradiance below which kd is solved as if it were this (see [`KD_MAX`]).
const E_FLOOR: f32 = 0.05;

/// What the decomposition found.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct DecomposeReport {
    pub gaussians: usize,
    /// Neighbour pairs the light was fitted on.
    pub pairs: usize,
    /// The estimated light, RGB radiance SH (degree 2, texture frame).
    pub light: Vec<[f32; 3]>,
    /// Its main direction (towards the light; `None` for a sky alone).
    pub light_direction: Option<[f32; 3]>,
    /// Share of the capture's view-dependent radiance the highlights' light direction explains
    /// (0: the capture has none, and the sun was taken from above, +z).
    pub highlight_share: f64,
    /// Share of the luminance the fit leaves unexplained (RMS residual / RMS radiance).
    pub relative_residual: f64,
    /// Gaussians whose kd reached [`KD_MAX`].
    pub kd_clamped: usize,
    pub mean_ks: f64,
    pub seconds: f64,
}

/// One Gaussian as the decomposition sees it: its geometric normal, its radiance towards the view
/// samples and the darkest one's luminance.
struct G {
    normal: Vec3,
    samples: Vec<Vec3>,
    dark: f32,
}

/// `n` Fibonacci-spaced unit directions, the i-th at height `z(i)` (golden-angle azimuths).
fn fibonacci(n: usize, z: impl Fn(usize) -> f32) -> Vec<Vec3> {
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|i| {
            let z = z(i);
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f32;
            Vec3::new(r * a.cos(), r * a.sin(), z)
        })
        .collect()
}

/// The view samples: cosine-weighted over the hemisphere above 17° (a view's share of the fit is
/// the patch's projected area towards it).
fn directions() -> Vec<Vec3> {
    let zmin = 0.3f32;
    fibonacci(VIEW_DIRECTIONS, |i| (1.0 - (1.0 - zmin * zmin) * (i as f32 + 0.5) / VIEW_DIRECTIONS as f32).sqrt())
}

/// `n` unit directions over the upper hemisphere (z > 0), Fibonacci-spaced.
fn hemisphere(n: usize) -> Vec<Vec3> {
    fibonacci(n, |i| 1.0 - (i as f32 + 0.5) / n as f32)
}

/// The largest irradiance E(n) of `light` over all normals (luminance), on a fine sphere.
pub fn max_irradiance(light: &Sh) -> f32 {
    let n = 2048;
    fibonacci(n, |i| 1.0 - 2.0 * (i as f32 + 0.5) / n as f32)
        .into_iter()
        .map(|d| {
            let e = shading::irradiance(light, d);
            (e.x + e.y + e.z) / 3.0
        })
        .fold(f32::MIN, f32::max)
}

/// Decomposes an SH texture into Phong materials and a capture light (see the module docs).
pub fn decompose(tex: &GaussianTexture) -> Result<(GaussianTexture, DecomposeReport), TexturizeError> {
    let t0 = std::time::Instant::now();
    let Appearance::Sh(shc) = &tex.appearance else {
        return Err(TexturizeError::Appearance("the texture already has a material appearance".into()));
    };
    let n = tex.texel_count();
    let occupied: Vec<usize> = (0..n).filter(|&i| tex.opacities[i] > 0.0).collect();
    if occupied.is_empty() {
        return Err(TexturizeError::Empty);
    }
    let dirs = directions();
    // Per occupied texel: normal, samples, darkest luminance.
    let gs: Vec<G> = occupied
        .par_iter()
        .map(|&idx| {
            let m = glam::Mat3::from_quat(tex.rotations[idx]);
            let s = tex.scales[idx];
            let axis = if s.x <= s.y && s.x <= s.z {
                m.x_axis
            } else if s.y <= s.z {
                m.y_axis
            } else {
                m.z_axis
            };
            let normal = if axis.z < 0.0 { -axis } else { axis }.normalize_or(Vec3::Z);
            let c = shc.of(idx);
            let samples: Vec<Vec3> = dirs.iter().map(|w| Vec3::from(sh::eval(c, (-*w).to_array()))).collect();
            let lum = |c: &Vec3| (c.x + c.y + c.z) / 3.0;
            let dark = samples.iter().map(lum).fold(f32::INFINITY, f32::min);
            G { normal, samples, dark }
        })
        .collect();
    // Neighbour pairs over the texel grid (rows, columns, layers), weighted by the lesser opacity.
    let mut slot = vec![u32::MAX; n];
    for (k, &idx) in occupied.iter().enumerate() {
        slot[idx] = k as u32;
    }
    let mut pairs: Vec<(usize, usize, f64)> = Vec::new();
    for (k, &idx) in occupied.iter().enumerate() {
        let (l, i, j) = tex.coords(idx);
        let nb = [
            (j + 1 < tex.width).then(|| tex.index(l, i, j + 1)),
            (i + 1 < tex.height).then(|| tex.index(l, i + 1, j)),
            (l + 1 < tex.layers).then(|| tex.index(l + 1, i, j)),
        ];
        for o in nb.into_iter().flatten() {
            if slot[o] != u32::MAX {
                pairs.push((k, slot[o] as usize, tex.opacities[idx].min(tex.opacities[o]) as f64));
            }
        }
    }
    let weights: Vec<f64> = occupied.iter().map(|&i| tex.opacities[i] as f64).collect();
    // The sun's direction from the highlights; without any, from above the surface (+z).
    let (d, highlight) = match highlight_direction(&gs, &dirs, &weights) {
        Some((d, explained)) if explained > MIN_HIGHLIGHT_SHARE => (d, explained),
        _ => (Vec3::Z, 0.0),
    };
    let (sky, sun) = sun_and_sky(&gs, &pairs, d);
    let pairs = pairs.len();
    let light = best_split(&gs, &dirs, d, sun / (sun + sky).max(1e-30));

    // Materials.
    let normals = hemisphere(NORMAL_CANDIDATES);
    let fits: Vec<Fit> = gs.par_iter().map(|g| fit_material(g, &light, &dirs, &normals)).collect();
    let mut values = vec![[0.0; LATENT_DIM]; n];
    for (k, &idx) in occupied.iter().enumerate() {
        values[idx] = fits[k].values;
    }
    let (res, en): (f64, f64) = fits.iter().fold((0.0, 0.0), |a, f| (a.0 + f.residual, a.1 + f.energy));
    let rep = DecomposeReport {
        gaussians: occupied.len(),
        pairs,
        light: light.coeffs.clone(),
        light_direction: shading::main_direction(&light).map(|d| d.to_array()),
        highlight_share: highlight,
        relative_residual: (res / en.max(1e-30)).sqrt(),
        kd_clamped: fits.iter().filter(|f| f.clamped).count(),
        mean_ks: fits.iter().map(|f| f.values[3] as f64).sum::<f64>() / fits.len() as f64,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let mut out = tex.clone();
    out.appearance = Appearance::Material(Material { values, model: MaterialModel::Phong, light });
    Ok((out, rep))
}

struct Fit {
    values: [f32; LATENT_DIM],
    residual: f64,
    energy: f64,
    clamped: bool,
}

/// One Gaussian's Phong material under `light`: per shading normal (the geometric one, or a
/// candidate of `normals` when its residual is [`NORMAL_PREFERENCE`] of it or less) and per
/// glossiness, the least-squares ks (grey, [0, 1]) and kd (RGB, [0, KD_MAX]); the smallest
/// residual wins.
fn fit_material(g: &G, light: &Sh, dirs: &[Vec3], normals: &[Vec3]) -> Fit {
    let kk = g.samples.len() as f32;
    let mean: Vec3 = g.samples.iter().copied().sum::<Vec3>() / kk;
    let energy: f64 = g.samples.iter().map(|c| c.length_squared() as f64).sum();
    let mut best: Option<(f64, Vec3, f32, f32, Vec3)> = None;
    for (ci, normal) in std::iter::once(g.normal).chain(normals.iter().copied()).enumerate() {
        let e = shading::irradiance(light, normal).x.max(0.0).max(E_FLOOR);
        // The (grey) light's band sums at each reflected direction, once for every glossiness.
        let bands: Vec<[Vec3; 3]> = dirs.iter().map(|w| shading::specular_bands(light, shading::reflect(*w, normal))).collect();
        for &gl in &GLOSSES {
            let a = shading::attenuation(gl);
            let s: Vec<f32> = bands.iter().map(|b| (b[0].x + a[1] * b[1].x + a[2] * b[2].x).max(0.0)).collect();
            let sm = s.iter().sum::<f32>() / kk;
            let (mut num, mut den) = (0.0f32, 0.0f32);
            for (c, sk) in g.samples.iter().zip(&s) {
                let ds = sk - sm;
                num += (*c - mean).element_sum() * ds;
                den += 3.0 * ds * ds;
            }
            let ks = if den > 1e-12 { (num / den).clamp(0.0, 1.0) } else { 0.0 };
            let kd = ((mean - Vec3::splat(ks * sm)) / e).clamp(Vec3::ZERO, Vec3::splat(KD_MAX));
            let mut res: f64 = g.samples.iter().zip(&s).map(|(c, sk)| (*c - (kd * e + Vec3::splat(ks * sk))).length_squared() as f64).sum();
            if ci > 0 {
                res /= NORMAL_PREFERENCE;
            }
            if best.as_ref().is_none_or(|b| res < b.0) {
                best = Some((res, kd, ks, gl, normal));
            }
        }
    }
    let (res, kd, ks, gl, normal) = best.unwrap_or((0.0, Vec3::ZERO, 0.0, 1.0, g.normal));
    Fit { values: Phong { kd, ks, gloss: gl, normal }.to_values(), residual: res, energy, clamped: kd.max_element() >= KD_MAX }
}

/// How much smaller another split's residual must be than the prior's to replace it.
const SPLIT_PREFERENCE: f64 = 0.9;

/// Gaussians the sun–sky split is chosen on (an even subsample).
const SPLIT_SAMPLE: usize = 3000;

/// The sun towards `d` and sky, normalised to a peak irradiance of 1, whose materials explain the
/// capture best: the prior's share of sun (`prior`), replaced by one of the shares 0, 0.2, …, 1
/// only when its residual is [`SPLIT_PREFERENCE`] of the prior's or less, each fitted on an even subsample of the Gaussians (with
/// 12 candidate normals); the smallest total residual wins. The smoothness prior alone leaves the split loose where normals are noisy (grass blades'
/// shortest axes), and the split sets how much view-dependent colour highlights can carry.
fn best_split(gs: &[G], dirs: &[Vec3], d: Vec3, prior: f32) -> Sh {
    let step = (gs.len() / SPLIT_SAMPLE).max(1);
    let sample: Vec<&G> = gs.iter().step_by(step).collect();
    let normals = hemisphere(12);
    let make = |f: f32| {
        let l = shading::add(&shading::sun(d, Vec3::splat(f)), &shading::ambient(Vec3::splat(1.0 - f)));
        let peak = max_irradiance(&l);
        Sh { degree: l.degree, coeffs: l.coeffs.iter().map(|c| c.map(|v| v / peak)).collect() }
    };
    let score = |f: f32| -> f64 {
        let l = make(f);
        // Collected, then summed in order: the same bits for any thread count.
        let res: Vec<f64> = sample.par_iter().map(|g| fit_material(g, &l, dirs, &normals).residual).collect();
        res.iter().sum()
    };
    // The prior's split stands unless another explains the capture clearly better.
    let prior = prior.clamp(0.0, 1.0);
    let mut best = (score(prior) * SPLIT_PREFERENCE, prior);
    for f in [0.0, 0.2, 0.4, 0.6, 0.8, 1.0] {
        let r = score(f);
        if r < best.0 {
            best = (r, f);
        }
    }
    make(best.1)
}

/// Share of the view-dependent radiance the highlights' direction must explain to be used (a
/// capture without view-dependent colour has none to read: its sun is then taken from above).
const MIN_HIGHLIGHT_SHARE: f64 = 1e-4;

/// The light direction the capture's highlights point at: one least-squares fit, over every
/// Gaussian and view sample, of the view-dependent radiance c(ω) − c̄ by the light's bands 1–2
/// seen at the reflected direction r = 2(n·ω)n − ω (Y_k(r) − mean over ω), weighted by opacity.
/// A specular lobe is linear in the light, so its band-1 vector is the light's direction (scaled
/// by ks and the glossiness' attenuation, which only a positive factor changes). Returns the
/// direction and the share of the view-dependent energy the fit explains.
fn highlight_direction(gs: &[G], dirs: &[Vec3], weights: &[f64]) -> Option<(Vec3, f64)> {
    let (ata, atb, tt) = gs
        .par_iter()
        .zip(weights.par_iter())
        .map(|(g, &wt)| {
            let rows: Vec<[f64; 16]> = dirs
                .iter()
                .map(|w| {
                    let r = shading::reflect(*w, g.normal);
                    sh::basis([r.x as f64, r.y as f64, r.z as f64])
                })
                .collect();
            let nd = rows.len() as f64;
            let mean_row: [f64; 9] = std::array::from_fn(|k| rows.iter().map(|r| r[k]).sum::<f64>() / nd);
            let lum: Vec<f64> = g.samples.iter().map(|c| ((c.x + c.y + c.z) / 3.0) as f64).collect();
            let ml = lum.iter().sum::<f64>() / nd;
            let mut ata = SMatrix::<f64, 8, 8>::zeros();
            let mut atb = SVector::<f64, 8>::zeros();
            let mut tt = 0.0;
            for (r, l) in rows.iter().zip(&lum) {
                let a = SVector::<f64, 8>::from_fn(|k, _| r[k + 1] - mean_row[k + 1]);
                let t = l - ml;
                ata += a * a.transpose() * wt;
                atb += a * (t * wt);
                tt += t * t * wt;
            }
            (ata, atb, tt)
        })
        .collect::<Vec<_>>()
        .into_iter()
        // Summed in order: the same bits for any thread count.
        .fold((SMatrix::zeros(), SVector::zeros(), 0.0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2));
    if tt <= 1e-12 {
        return None;
    }
    let v = ata.cholesky()?.solve(&atb);
    let explained = (v.dot(&atb) / tt).clamp(0.0, 1.0);
    // Band 1 of the 3DGS basis is (−C1·y, C1·z, −C1·x).
    let d = Vec3::new(-(v[2] as f32), -(v[0] as f32), v[1] as f32).try_normalize()?;
    Some((d, explained))
}

/// The sky (ambient irradiance) and sun (irradiance) of a light towards `d` that make kd = y / E
/// smoothest between neighbours (the 2 × 2 form of [`smooth_light`]'s problem), y each
/// Gaussian's darkest view sample (the diffuse term with the least highlight in it); each is
/// kept ≥ 0.
fn sun_and_sky(gs: &[G], pairs: &[(usize, usize, f64)], d: Vec3) -> (f32, f32) {
    let unit = shading::sun(d, Vec3::ONE);
    let f = |g: &G| nalgebra::Vector2::new(1.0, shading::irradiance(&unit, g.normal).x as f64);
    let mut m = nalgebra::Matrix2::<f64>::zeros();
    let mut q = nalgebra::Matrix2::<f64>::zeros();
    for &(i, j, wt) in pairs {
        let (a, b) = (&gs[i], &gs[j]);
        let (ya, yb) = (a.dark as f64, b.dark as f64);
        let (u, v) = (f(b) * ya, f(a) * yb);
        let dd = u - v;
        m += dd * dd.transpose() * wt;
        q += (u * u.transpose() + v * v.transpose()) * wt;
    }
    let tq = q.trace().max(1e-30);
    q += nalgebra::Matrix2::identity() * (1e-9 * tq);
    let Some(ch) = q.cholesky() else { return (1.0, 0.0) };
    let li = ch.l().try_inverse().unwrap_or_else(nalgebra::Matrix2::identity);
    let c = li * m * li.transpose();
    let eig = ((c + c.transpose()) * 0.5).symmetric_eigen();
    let e = li.transpose() * eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    let e = if e[0] + e[1] < 0.0 { -e } else { e };
    let (sky, sun) = (e[0].max(0.0) as f32, e[1].max(0.0) as f32);
    if sky + sun <= 0.0 {
        (1.0, 0.0)
    } else {
        (sky, sun)
    }
}
