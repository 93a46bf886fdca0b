//! `--viewer-safe`: splats that viewers which clamp colour would darken, brought into [0, 1] with
//! as much of their look kept as measures best.
//!
//! three.js r187 stores each splat's base colour in a byte and clamps its view-dependent colour to
//! [0, 1] (so does Babylon.js's byte texture); 3DGS colours are unbounded, and bright grass has
//! splats well above 1 (a third of a baked lawn's have a channel above 1), which such viewers show
//! darker and with shifted hue. A splat whose base colour's largest channel `m` exceeds 1 can move
//! its excess light into opacity: radiance (DC and higher bands) divided by `s` and opacity
//! multiplied by `s` (capped at 1) leaves `colour × opacity` — its light over a dark background —
//! unchanged, at the cost of hiding more of what lies behind it; the rest above 1 is clamped (as
//! the viewer would). `s = m^t` for a strength `t` in [0, 1]: 0 is a plain clamp, 1 moves all the
//! light. [`viewer_safe`] tries [`STRENGTHS`] and keeps the one whose renders are closest where the
//! clamp is the only difference: three.js's renders (gtex's `--match three` rules) of each
//! candidate against three.js's rules without the clamp on the original
//! ([`Client::ThreeUnclamped`], the asset's intended look in that viewer), worst of four views.
//! three.js's other departures from 3DGS (its 2 σ cut, its dilation's opacity compensation) are the
//! viewer's and stay.

use crate::core::convention::{color_to_dc, dc_to_color};
use crate::core::splats::Splats;
use crate::render::{self, Client, RenderOptions};
use serde::Serialize;

/// The side of the renders [`viewer_safe`] compares, in pixels.
pub const MEASURE_SIZE: u32 = 256;

/// What [`viewer_safe`] chose and measured.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ViewerSafeReport {
    pub splats: usize,
    /// Splats whose base colour had a channel above 1.
    pub changed: usize,
    /// The largest base-colour channel before.
    pub max_color: f32,
    /// The strength chosen (0: plain clamp, 1: all excess light into opacity).
    pub strength: f64,
    /// Of the light above 1 (Σ (m − 1)·opacity over changed splats), the share kept by raised
    /// opacities at the chosen strength.
    pub light_kept: f64,
    /// Worst view's PSNR (dB) against three.js's unclamped render of the original: of three.js's
    /// render of the original, and of the chosen splats.
    pub psnr_three_before: f64,
    pub psnr_three_after: f64,
    /// Every strength tried, with its PSNR.
    pub tried: Vec<(f64, f64)>,
}

/// The strengths [`viewer_safe`] tries.
pub const STRENGTHS: [f64; 5] = [0.0, 0.25, 0.5, 0.75, 1.0];

/// What [`make_viewer_safe`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Changed {
    /// Splats whose base colour had a channel above 1.
    pub splats: usize,
    /// The largest base-colour channel before.
    pub max_color: f32,
    /// The share of the light above 1 kept by raised opacities.
    pub light_kept: f64,
}

/// Brings every splat's base colour into [0, 1] at `strength` (module docs), in place.
pub fn make_viewer_safe(s: &mut Splats, strength: f64) -> Changed {
    let per = s.sh.per_splat();
    let (mut changed, mut max_color) = (0, f32::MIN);
    let (mut excess, mut kept) = (0.0f64, 0.0f64);
    for i in 0..s.len() {
        let c = &mut s.sh.coeffs[i * per..(i + 1) * per];
        let colour = c[0].map(dc_to_color);
        let m = colour.iter().copied().fold(f32::MIN, f32::max);
        max_color = max_color.max(m);
        if !(m > 1.0) || !m.is_finite() {
            continue;
        }
        changed += 1;
        let o = s.opacities[i];
        // Never past what opacity can take (o·s ≤ 1), so the radiance is not dimmed for nothing.
        let scale = (m as f64).powf(strength).min(1.0 / o.max(1e-12)).max(1.0);
        c[0] = colour.map(|v| color_to_dc((v / scale as f32).min(1.0)));
        for k in c.iter_mut().skip(1) {
            *k = k.map(|v| v / scale as f32);
        }
        let raised = (o * scale).min(1.0);
        excess += o * (m as f64 - 1.0);
        kept += raised - o;
        s.opacities[i] = raised;
    }
    Changed { splats: changed, max_color: max_color.max(0.0), light_kept: if excess > 0.0 { kept / excess } else { 1.0 } }
}

/// The viewer-safe splats of `s` at the strength that measures best (module docs), with the
/// report; renders are `size`² from [`super::view_cameras`].
pub fn viewer_safe(s: &Splats, size: u32) -> (Splats, ViewerSafeReport) {
    let three = RenderOptions { client: Client::Three, ..Default::default() };
    let unclamped = RenderOptions { client: Client::ThreeUnclamped, ..Default::default() };
    let cams = super::view_cameras(s, crate::frame::Up::Auto, size);
    let want: Vec<render::Frame> = cams.iter().map(|c| render::render(s, c, &unclamped)).collect();
    let psnr = |x: &Splats| -> f64 {
        cams.iter()
            .zip(&want)
            .map(|(c, w)| render::compare::psnr(&render::render(x, c, &three).rgb, &w.rgb).min(100.0))
            .fold(f64::INFINITY, f64::min)
    };
    let before = psnr(s);
    let mut rep =
        ViewerSafeReport { splats: s.len(), light_kept: 1.0, psnr_three_before: before, psnr_three_after: before, ..Default::default() };
    let mut out = s.clone();
    for (k, &t) in STRENGTHS.iter().enumerate() {
        let mut x = s.clone();
        let c = make_viewer_safe(&mut x, t);
        let p = if c.splats == 0 { before } else { psnr(&x) };
        rep.tried.push((t, p));
        if k == 0 || p > rep.psnr_three_after {
            (rep.changed, rep.max_color, rep.light_kept, rep.strength, rep.psnr_three_after) = (c.splats, c.max_color, c.light_kept, t, p);
            out = x;
        }
        if c.splats == 0 {
            break; // nothing above 1: every strength is the same
        }
    }
    (out, rep)
}

impl ViewerSafeReport {
    /// The report in one line, for front ends.
    pub fn summary(&self) -> String {
        format!(
            "viewer-safe: {} of {} splats had a colour above 1 (up to {:.2}); strength {} kept {:.0} % of their light above 1 in opacity; \
             three.js's render against its unclamped one {:.1} dB → {:.1} dB (worst of 4 views; strengths {})",
            self.changed,
            self.splats,
            self.max_color,
            self.strength,
            100.0 * self.light_kept,
            self.psnr_three_before,
            self.psnr_three_after,
            self.tried.iter().map(|(t, p)| format!("{t}: {p:.1} dB")).collect::<Vec<_>>().join(", ")
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bright_splat_keeps_its_light_and_hue() {
        let mut s = crate::samples::random_splats(1, 3, 1.0);
        s.sh = crate::core::splats::Sh::zeros(1, 3);
        let bright = [1.5f32, 0.75, 0.3];
        for i in 0..3 {
            s.sh.coeffs[i * 4] = bright.map(color_to_dc);
            s.sh.coeffs[i * 4 + 1] = [0.2, -0.1, 0.05];
        }
        s.sh.coeffs[8] = [0.2f32, 0.4, 0.6].map(color_to_dc); // splat 2 already within [0, 1]
        s.opacities = vec![0.4, 0.9, 0.4];
        let before = s.clone();
        let mut full = s.clone();
        let Changed { splats: changed, max_color, light_kept: kept } = make_viewer_safe(&mut full, 1.0);
        assert_eq!(changed, 2);
        assert!((max_color - 1.5).abs() < 1e-5);
        // Splat 0: colour / 1.5, opacity × 1.5: colour × opacity unchanged, hue kept.
        let c = full.sh.coeffs[0].map(dc_to_color);
        for k in 0..3 {
            assert!((c[k] - bright[k] / 1.5).abs() < 1e-5);
            assert!((c[k] as f64 * full.opacities[0] - bright[k] as f64 * 0.4).abs() < 1e-5);
            assert!((full.sh.coeffs[1][k] - before.sh.coeffs[1][k] / 1.5).abs() < 1e-6);
        }
        // Splat 1: opacity can only reach 1 (scale 1/0.9), the rest is clamped.
        assert_eq!(full.opacities[1], 1.0);
        let c1 = full.sh.coeffs[4].map(dc_to_color);
        assert!((c1[0] - 1.0).abs() < 1e-5 && (c1[1] - 0.75 * 0.9).abs() < 1e-5, "{c1:?}");
        assert!((kept - (0.2 + 0.1) / (0.2 + 0.45)).abs() < 1e-6, "{kept}");
        // Splat 2 untouched.
        assert_eq!(&full.sh.coeffs[8..12], &before.sh.coeffs[8..12]);
        assert_eq!(full.opacities[2], 0.4);
        full.check().unwrap();
        // Strength 0: a plain clamp of the base colour, opacity as it was.
        let mut clamp = s.clone();
        make_viewer_safe(&mut clamp, 0.0);
        assert_eq!(clamp.opacities, before.opacities);
        let c = clamp.sh.coeffs[0].map(dc_to_color);
        assert!((c[0] - 1.0).abs() < 1e-5 && (c[1] - 0.75).abs() < 1e-5);
    }
}
