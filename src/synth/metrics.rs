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

use super::autocov::{autocov, Autocov};
use crate::core::convention::dc_to_color;
use crate::core::texture::{Appearance, GaussianTexture};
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
    let per_layer = t.width * t.height;
    (0..t.layers)
        .into_par_iter()
        .map(|l| {
            let r = l * per_layer..(l + 1) * per_layer;
            let mut maps = vec![t.opacities[r.clone()].to_vec()];
            match &t.appearance {
                Appearance::Sh(sh) => {
                    let per = sh.per_splat();
                    for c in 0..3 {
                        maps.push(r.clone().map(|i| dc_to_color(sh.coeffs[i * per][c])).collect());
                    }
                }
                Appearance::Latent(m) => {
                    for k in 0..crate::core::texture::LATENT_DIM {
                        maps.push(r.clone().map(|i| m.features[i][k]).collect());
                    }
                }
            }
            maps
        })
        .collect()
}

fn quantiles(v: &[f32], n: usize) -> Vec<f64> {
    let mut s: Vec<f32> = v.to_vec();
    s.sort_by(f32::total_cmp);
    (0..n).map(|k| s[(((k as f64 + 0.5) / n as f64) * s.len() as f64) as usize % s.len().max(1)] as f64).collect()
}

/// Measures `out` against exemplar `ex` (same layer count and appearance kind).
pub fn measure(ex: &GaussianTexture, out: &GaussianTexture) -> Result<Metrics, crate::error::SynthError> {
    if ex.layers != out.layers {
        return Err(crate::error::SynthError::Mismatch(format!("exemplar has {} layers, output {}", ex.layers, out.layers)));
    }
    let (fe, fo) = (feature_maps(ex), feature_maps(out));
    if fe[0].len() != fo[0].len() {
        return Err(crate::error::SynthError::Mismatch("they have different appearance kinds".into()));
    }
    let lag = 16.min(ex.width.min(ex.height) / 4).max(1) as i64;
    let (mut acd, mut wd, mut n) = (0.0, 0.0, 0usize);
    let mut rep_maps: Vec<Autocov> = Vec::new();
    for l in 0..ex.layers {
        for f in 0..fe[l].len() {
            let (a, b) = (autocov(&fe[l][f], ex.width, ex.height), autocov(&fo[l][f], out.width, out.height));
            let qa = quantiles(&fe[l][f], 256);
            let qb = quantiles(&fo[l][f], 256);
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
                rep_maps.push(b);
            }
        }
    }
    // Repetition: mean normalised autocorrelation over features, maximised over far lags.
    let (w, h) = (out.width as i64, out.height as i64);
    let (ew, eh) = (ex.width as i64, ex.height as i64);
    let mut repetition: f64 = 0.0;
    if !rep_maps.is_empty() {
        for dy in -(h * 3 / 4)..=(h * 3 / 4) {
            for dx in -(w * 3 / 4)..=(w * 3 / 4) {
                if dx.abs() < ew && dy.abs() < eh {
                    continue;
                }
                let overlap = (w - dx.abs()) * (h - dy.abs());
                if overlap * 4 < w * h {
                    continue;
                }
                let rho = rep_maps.iter().map(|a| a.at(dx, dy) / a.var()).sum::<f64>() / rep_maps.len() as f64;
                repetition = repetition.max(rho);
            }
        }
    }
    let (ex_maps, out_maps): (Vec<&[f32]>, Vec<&[f32]>) =
        fe.iter().flatten().zip(fo.iter().flatten()).map(|(a, b)| (&a[..], &b[..])).unzip();
    let found = super::structure::Structure::find(&ex_maps, ex.width, ex.height);
    let structure = super::structure::structure_score(&found.peaks, &ex_maps, ex.width, ex.height, &out_maps, out.width, out.height);
    Ok(Metrics { autocov_distance: acd / n.max(1) as f64, wasserstein: wd / n.max(1) as f64, repetition, structure })
}
