//! Weight-free quality measures of a synthesized texture against its exemplar.
//!
//! Features, per layer: opacity, and the display colour of the SH DC term (0.5 + C0·dc, R, G, B)
//! — or the 8 latent channels for latent materials. Each measure is averaged over layers and
//! features:
//! - `autocov_distance`: ‖C_out − C_ex‖₂ over lags |δx|, |δy| ≤ L (L = min(16, size/4)),
//!   divided by C_ex(0)·√(number of lags): how far the output's spatial correlations are from
//!   the exemplar's, relative to its variance (0 = identical structure).
//! - `wasserstein`: 1-D Wasserstein-1 distance between the value distributions (256 quantiles):
//!   how far the output's colour and opacity statistics are from the exemplar's.
//! - `repetition`: the highest normalised autocorrelation of the output at lags of at least the
//!   exemplar's size along x or y (with at least a quarter of the output overlapping): 1 for
//!   plain tiling, near 0 for no visible repetition.
//!
//! - `structure`: how much of the exemplar's periodic structure (the sharp peaks of its
//!   spectrum) the output keeps, 1 = all of it, 0 = none; `None` when the exemplar has none
//!   (definition in [`super::structure`]).
//!
//! `gtex metrics` adds FLIP and SSIM of top-view renders when the two textures are aligned
//! (same size), e.g. a `repeat` or seed comparison at the exemplar's size.

use super::autocov::autocov;
use crate::core::convention::dc_to_color;
use crate::core::texture::{Appearance, AppearanceKind, GaussianTexture, TexelRun};
use rayon::prelude::*;
use serde::Serialize;

/// The three measures (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Metrics {
    pub autocov_distance: f64,
    pub wasserstein: f64,
    pub repetition: f64,
    pub structure: Option<f64>,
}

impl Metrics {
    /// The mean of each measure over `runs` (e.g. seeds); `structure` is `None` if it is in any.
    pub fn mean(runs: &[Metrics]) -> Metrics {
        let n = runs.len().max(1) as f64;
        let avg = |f: fn(&Metrics) -> f64| runs.iter().map(f).sum::<f64>() / n;
        Metrics {
            autocov_distance: avg(|m| m.autocov_distance),
            wasserstein: avg(|m| m.wasserstein),
            repetition: avg(|m| m.repetition),
            structure: runs.iter().map(|m| m.structure).sum::<Option<f64>>().map(|s| s / n),
        }
    }
}

/// Feature maps of every layer: `maps[l][f]` is row-major `height × width`.
pub fn feature_maps(t: &GaussianTexture) -> Vec<Vec<Vec<f32>>> {
    (0..t.layers).into_par_iter().map(|l| layer_maps(t, l)).collect()
}

/// The feature maps of layer `l` (opacity, then DC colour R, G, B or the latents).
pub fn layer_maps(t: &GaussianTexture, l: usize) -> Vec<Vec<f32>> {
    let per_layer = t.width * t.height;
    let r = l * per_layer..(l + 1) * per_layer;
    let mut maps = vec![t.opacities[r.clone()].to_vec()];
    match &t.appearance {
        Appearance::Sh(sh) => {
            let per = sh.per_splat();
            for c in 0..3 {
                maps.push(r.clone().map(|i| dc_to_color(sh.coeffs[i * per][c])).collect());
            }
        }
        Appearance::Material(m) => {
            for k in 0..crate::core::texture::LATENT_DIM {
                maps.push(r.clone().map(|i| m.values[i][k]).collect());
            }
        }
    }
    maps
}

/// Feature maps of one layer of a `width × height` texture of `appearance` that are all empty
/// texels (what [`add_run`] fills in).
pub fn empty_layer_maps(appearance: &AppearanceKind, width: usize, height: usize) -> Vec<Vec<f32>> {
    let n = width * height;
    let mut maps = vec![vec![0.0f32; n]];
    match appearance {
        AppearanceKind::Sh { .. } => maps.extend((0..3).map(|_| vec![dc_to_color(0.0); n])),
        AppearanceKind::Material { .. } => maps.extend((0..crate::core::texture::LATENT_DIM).map(|_| vec![0.0; n])),
    }
    maps
}

/// Writes the features of `run`'s texels (`per` SH coefficients each) into one layer's maps.
pub fn add_run(maps: &mut [Vec<f32>], run: &TexelRun, per: usize) {
    for (k, &t) in run.texel.iter().enumerate() {
        let t = t as usize;
        maps[0][t] = run.opacities[k];
        if run.latent.is_empty() {
            for c in 0..3 {
                maps[1 + c][t] = dc_to_color(run.colour[k * per][c]);
            }
        } else {
            for (f, v) in run.latent[k].iter().enumerate() {
                maps[1 + f][t] = *v;
            }
        }
    }
}

fn quantiles(v: &[f32], n: usize) -> Vec<f64> {
    let mut s: Vec<f32> = v.to_vec();
    s.sort_by(f32::total_cmp);
    (0..n).map(|k| s[(((k as f64 + 0.5) / n as f64) * s.len() as f64) as usize % s.len().max(1)] as f64).collect()
}

/// Side of the square window, from the output's top-left texel, on which the correlation
/// measures (autocovariance distance, repetition, structure) of an output `out` texels wide are
/// taken: the whole output up to 1024 texels (or twice the exemplar), since a lag map costs 4×
/// the window's texels in complex f64, and the measures are statistics of a stationary texture
/// that a window twice the exemplar's size already holds (repetition looks at lags of at least
/// the exemplar's size). The value distributions (`wasserstein`) use every texel.
pub fn window_side(exemplar: usize, out: usize) -> usize {
    out.min(1024.max(2 * exemplar))
}

/// The top-left `side` × `side` texels of a row-major `width`-wide map.
fn window(map: &[f32], width: usize, side: usize) -> std::borrow::Cow<'_, [f32]> {
    if side == width && map.len() == side * side {
        return std::borrow::Cow::Borrowed(map);
    }
    std::borrow::Cow::Owned((0..side).flat_map(|i| map[i * width..i * width + side].iter().copied()).collect())
}

/// Measures `out` against exemplar `ex` (same layer count and appearance kind).
pub fn measure(ex: &GaussianTexture, out: &GaussianTexture) -> Result<Metrics, crate::error::SynthError> {
    if ex.layers != out.layers {
        return Err(crate::error::SynthError::Mismatch(format!("exemplar has {} layers, output {}", ex.layers, out.layers)));
    }
    measure_layers(ex, out.width, out.height, &mut |l| Ok(layer_maps(out, l)))
}

/// [`measure`] with the output given one layer at a time: `out_layer(l)` returns layer `l`'s
/// feature maps (see [`layer_maps`]) of a `width × height` output with the exemplar's layer count.
/// Memory: one layer's maps and the window's lag maps, whatever the output's size.
pub fn measure_layers<E: From<crate::error::SynthError>>(
    ex: &GaussianTexture,
    width: usize,
    height: usize,
    out_layer: &mut dyn FnMut(usize) -> Result<Vec<Vec<f32>>, E>,
) -> Result<Metrics, E> {
    let mismatch = |m: String| E::from(crate::error::SynthError::Mismatch(m));
    let side = window_side(ex.width.max(ex.height), width.min(height));
    let (w, h) = (side as i64, side as i64);
    let lag = 16.min(ex.width.min(ex.height) / 4).max(1) as i64;
    let (mut acd, mut wd, mut n) = (0.0, 0.0, 0usize);
    // Σ over features of the output's normalised autocorrelation, per lag (repetition).
    let mut rho_sum: Vec<f64> = Vec::new();
    let mut rho_count = 0usize;
    let ex_all = feature_maps(ex);
    let found = {
        let ex_maps: Vec<&[f32]> = ex_all.iter().flatten().map(|m| &m[..]).collect();
        super::structure::Structure::find(&ex_maps, ex.width, ex.height)
    };
    let (mut kept, mut want) = (0.0, 0.0);
    for (l, fe) in ex_all.iter().enumerate() {
        let fo = out_layer(l)?;
        if fo.len() != fe.len() {
            return Err(mismatch("they have different appearance kinds".into()));
        }
        if fo.iter().any(|m| m.len() != width * height) {
            return Err(mismatch(format!("layer {l}'s maps are not {width}×{height}")));
        }
        for f in 0..fe.len() {
            let ow = window(&fo[f], width, side);
            let (a, b) = (autocov(&fe[f], ex.width, ex.height), autocov(&ow, side, side));
            let qa = quantiles(&fe[f], 256);
            let qb = quantiles(&fo[f], 256);
            wd += qa.iter().zip(&qb).map(|(x, y)| (x - y).abs()).sum::<f64>() / 256.0;
            if a.var() > 1e-12 {
                let mut sq = 0.0;
                let mut count = 0.0;
                for dy in -lag..=lag {
                    for dx in -lag..=lag {
                        sq += (b.at(dx, dy) - a.at(dx, dy)).powi(2);
                        count += 1.0;
                    }
                }
                acd += sq.sqrt() / (a.var() * f64::sqrt(count));
            }
            n += 1;
            if b.var() > 1e-12 {
                let (w2, h2) = (2 * w, 2 * h);
                if rho_sum.is_empty() {
                    rho_sum = vec![0.0; (w2 * h2) as usize];
                }
                for dy in -(h * 3 / 4)..=(h * 3 / 4) {
                    for dx in -(w * 3 / 4)..=(w * 3 / 4) {
                        rho_sum[(dy.rem_euclid(h2) * w2 + dx.rem_euclid(w2)) as usize] += b.at(dx, dy) / b.var();
                    }
                }
                rho_count += 1;
            }
            let (k, wt) = super::structure::structure_pair(&found.peaks, &fe[f], ex.width, ex.height, &ow, side, side);
            kept += k;
            want += wt;
        }
    }
    // Repetition: mean normalised autocorrelation over features, maximised over far lags.
    let (ew, eh) = (ex.width as i64, ex.height as i64);
    let mut repetition: f64 = 0.0;
    if rho_count > 0 {
        let (w2, h2) = (2 * w, 2 * h);
        for dy in -(h * 3 / 4)..=(h * 3 / 4) {
            for dx in -(w * 3 / 4)..=(w * 3 / 4) {
                if dx.abs() < ew && dy.abs() < eh {
                    continue;
                }
                let overlap = (w - dx.abs()) * (h - dy.abs());
                if overlap * 4 < w * h {
                    continue;
                }
                repetition = repetition.max(rho_sum[(dy.rem_euclid(h2) * w2 + dx.rem_euclid(w2)) as usize] / rho_count as f64);
            }
        }
    }
    let structure = (!found.peaks.is_empty()).then(|| if want > 0.0 { (kept / want).clamp(0.0, 1.0) } else { 1.0 });
    Ok(Metrics { autocov_distance: acd / n.max(1) as f64, wasserstein: wd / n.max(1) as f64, repetition, structure })
}
