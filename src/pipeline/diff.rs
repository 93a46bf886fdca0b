//! `gtex diff`: two splat files compared splat by splat and by renders, for round-trip checks in
//! other projects' CI (a converter's output against its input, an export against the float one).
//!
//! Splats are matched by order (the default: a format conversion keeps it), or each splat of A
//! to the nearest splat of B by position (`unordered`: for tools that reorder). Values are
//! compared at f32, the precision every splat format stores, so a lossless round trip measures
//! exactly 0: positions by distance, covariances by the Frobenius norm of the difference relative
//! to A's, opacities and colours (the SH DC term as an RGB colour, `0.5 + C0·dc`) and the higher
//! SH coefficients by absolute difference. Renders: [`DIFF_VIEWS`] around A's bounding box, the
//! same cameras for B, CPU renderer, PSNR per view.

use crate::core::splats::Splats;
use crate::render::{self, RenderOptions};
use serde::Serialize;

/// The views renders are compared from: a budget's ([`super::BUDGET_VIEWS`]), straight down and
/// three obliques 30° up.
pub const DIFF_VIEWS: [(&str, f64, f64); 4] = super::BUDGET_VIEWS;

/// How [`diff`] matches and renders.
#[derive(Clone, Debug)]
pub struct DiffOptions {
    /// Match each splat of A to the nearest of B by position instead of by order.
    pub unordered: bool,
    /// Side of the square renders, in pixels (0: no renders).
    pub render_size: u32,
}

impl Default for DiffOptions {
    fn default() -> Self {
        DiffOptions { unordered: false, render_size: 256 }
    }
}

/// The largest and the root-mean-square error of one quantity over the matched splats.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Errors {
    pub max: f64,
    pub rms: f64,
}

#[derive(Default)]
struct Acc {
    max: f64,
    sq: f64,
    n: usize,
}

impl Acc {
    fn add(&mut self, e: f64) {
        self.max = self.max.max(e);
        self.sq += e * e;
        self.n += 1;
    }
    fn done(&self) -> Errors {
        Errors { max: self.max, rms: if self.n == 0 { 0.0 } else { (self.sq / self.n as f64).sqrt() } }
    }
}

/// What [`diff`] measured.
#[derive(Clone, Debug, Serialize)]
pub struct Diff {
    pub count_a: usize,
    pub count_b: usize,
    /// Splats compared: min of the counts by order, every splat of A unordered.
    pub matched: usize,
    /// "order" or "nearest".
    pub matching: &'static str,
    pub sh_degree_a: u8,
    pub sh_degree_b: u8,
    /// Distance between matched means (A's units).
    pub position: Errors,
    /// ‖Σa − Σb‖_F / ‖Σa‖_F.
    pub covariance: Errors,
    pub opacity: Errors,
    /// Per channel, of the DC colour.
    pub color: Errors,
    /// The SH coefficients above degree 0, up to the larger degree (one a file lacks counts as
    /// 0); None when neither has any.
    pub sh: Option<Errors>,
    pub views: Vec<&'static str>,
    /// PSNR (dB) of B's render against A's, per view (100 for identical renders).
    pub psnr: Vec<f64>,
    pub psnr_min: Option<f64>,
}

fn covariance32(s: &Splats, i: usize) -> glam::DMat3 {
    // At f32, as stored.
    let q = s.rotations[i].normalize();
    let sc = s.scales[i].as_vec3().as_dvec3();
    crate::core::splats::covariance(q, sc)
}

fn frob(m: glam::DMat3) -> f64 {
    m.to_cols_array().iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// Compares B against A (see the module docs).
pub fn diff(a: &Splats, b: &Splats, opt: &DiffOptions) -> Diff {
    let pairs: Vec<(usize, usize)> = if opt.unordered && !b.is_empty() {
        let tree = rstar::RTree::bulk_load(
            b.positions.iter().enumerate().map(|(i, p)| rstar::primitives::GeomWithData::new(p.to_array(), i)).collect(),
        );
        a.positions.iter().enumerate().filter_map(|(i, p)| tree.nearest_neighbor(p.to_array()).map(|n| (i, n.data))).collect()
    } else {
        (0..a.len().min(b.len())).map(|i| (i, i)).collect()
    };
    let (mut pos, mut cov, mut opa, mut col, mut sh) = (Acc::default(), Acc::default(), Acc::default(), Acc::default(), Acc::default());
    // Up to the larger degree: a coefficient one side lacks counts as 0 (a dropped band is an error).
    let per = a.sh.per_splat().max(b.sh.per_splat());
    const C0: f64 = 0.282_094_791_773_878_14;
    for &(i, j) in &pairs {
        pos.add((a.positions[i].as_dvec3() - b.positions[j].as_dvec3()).length());
        let (ca, cb) = (covariance32(a, i), covariance32(b, j));
        cov.add(frob(ca - cb) / frob(ca).max(1e-300));
        opa.add((a.opacities[i] as f32 as f64 - b.opacities[j] as f32 as f64).abs());
        let (sa, sb) = (a.sh.of(i), b.sh.of(j));
        for c in 0..3 {
            col.add(C0 * (sa[0][c] as f64 - sb[0][c] as f64).abs());
        }
        for k in 1..per {
            let (ka, kb) = (sa.get(k).copied().unwrap_or([0.0; 3]), sb.get(k).copied().unwrap_or([0.0; 3]));
            for c in 0..3 {
                sh.add((ka[c] as f64 - kb[c] as f64).abs());
            }
        }
    }
    let (views, psnr) = if opt.render_size > 0 && !a.is_empty() {
        let ro = RenderOptions::default();
        let ps: Vec<f64> = super::view_cameras(a, crate::frame::Up::Auto, opt.render_size)
            .iter()
            .map(|cam| {
                let (fa, fb) = (render::render(a, cam, &ro), render::render(b, cam, &ro));
                render::compare::psnr(&fa.rgb, &fb.rgb)
            })
            .collect();
        (DIFF_VIEWS.iter().map(|v| v.0).collect(), ps)
    } else {
        (Vec::new(), Vec::new())
    };
    let psnr_min = psnr.iter().copied().reduce(f64::min);
    Diff {
        count_a: a.len(),
        count_b: b.len(),
        matched: pairs.len(),
        matching: if opt.unordered { "nearest" } else { "order" },
        sh_degree_a: a.sh.degree,
        sh_degree_b: b.sh.degree,
        position: pos.done(),
        covariance: cov.done(),
        opacity: opa.done(),
        color: col.done(),
        sh: (per > 1).then(|| sh.done()),
        views,
        psnr,
        psnr_min,
    }
}

/// Limits a [`Diff`] must stay within (`None`: not checked).
#[derive(Clone, Debug, Default)]
pub struct DiffLimits {
    pub min_psnr: Option<f64>,
    pub max_position_error: Option<f64>,
    pub max_covariance_error: Option<f64>,
    pub max_opacity_error: Option<f64>,
    pub max_color_error: Option<f64>,
    pub max_sh_error: Option<f64>,
    /// Counts may differ (always allowed when matching by position).
    pub allow_count_mismatch: bool,
}

impl Diff {
    /// The limits broken, one line each (empty: within every limit).
    pub fn failures(&self, l: &DiffLimits) -> Vec<String> {
        let mut f = Vec::new();
        if self.count_a != self.count_b && self.matching == "order" && !l.allow_count_mismatch {
            f.push(format!("count: {} splats against {}", self.count_b, self.count_a));
        }
        if let (Some(min), Some(p)) = (l.min_psnr, self.psnr_min) {
            if p < min {
                f.push(format!("psnr: {p:.2} dB on the worst view, below {min} dB"));
            }
        }
        let mut over = |name: &str, limit: Option<f64>, e: Option<Errors>| {
            if let (Some(limit), Some(e)) = (limit, e) {
                if e.max > limit {
                    f.push(format!("{name} error: max {:.3e} (rms {:.3e}) above {limit:e}", e.max, e.rms));
                }
            }
        };
        over("position", l.max_position_error, Some(self.position));
        over("covariance", l.max_covariance_error, Some(self.covariance));
        over("opacity", l.max_opacity_error, Some(self.opacity));
        over("color", l.max_color_error, Some(self.color));
        over("sh", l.max_sh_error, self.sh);
        f
    }
}
