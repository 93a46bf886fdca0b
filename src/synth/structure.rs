//! The exemplar's periodic structure, found in its spectrum, and what synthesis does to keep it.
//!
//! **What counts as structure.** A pattern that repeats (rows of plants, a grid of tufts, courses
//! of bricks, the crossings of a weave) concentrates its energy in sharp peaks of the power
//! spectrum, at the frequencies of its lattice; a stochastic material (a lawn, moss) spreads its
//! energy over a broad, smooth spectrum. [`Structure::find`] computes the mean, per-map
//! normalised power spectrum `S(k)` of the exemplar's feature maps (opacity and display colour of
//! every layer, see [`super::metrics::feature_maps`]; mean removed, each map's spectrum divided by
//! its energy so every map counts alike) on the exemplar's own W × H grid and *without a window*:
//! synthesis reads the exemplar on its torus (offsets wrap), so the structure that matters is the
//! one that is periodic there, at whole bins k = (kx, ky), i.e. kx/W and ky/H cycles per texel,
//! and each such frequency is then exactly one bin. (A capture's non-periodic edges add smooth
//! energy along the axes, not peaks.) A *peak* is a bin of the half plane with
//! max(|kx|, |ky|) ≥ 2 (lower frequencies are gradients across the whole exemplar, not a
//! pattern) that is a local maximum of S,
//! - holds at least [`MIN_SHARE`] of the energy (on each side: the spectrum of a real map is
//!   symmetric), and
//! - is at least [`MIN_CONTRAST`] times the mean of its 8 neighbours: it is *sharp*. Measured:
//!   the peaks of the structured samples have contrasts 12–690 (the jittered ones lowest); the
//!   local maxima of every capture of `../shared/data` (lawn A, tiny, D–G, the sunflower tiles)
//!   stay at or below 2.0, and those of white noise (the procedural grass) below 10 only at
//!   shares under 0.2 %.
//!
//! On the project's structured samples the peaks are the patterns' fundamentals and first
//! harmonics (e.g. (0, 4) and (0, 8) for rows 16 texels apart at W = 64); on every capture of
//! `../shared/data` (the lawn patches, the sunflower tiles) there is none.
//!
//! **Keeping it: offsets in phase.** Two patches carry the structure in phase exactly when the
//! difference δ of their offsets satisfies f·δ ∈ ℤ for every peak frequency f: then each peak's
//! sinusoid reads the same value in both, and the rows, tufts or bricks run on across the border
//! instead of being cut into staggered pieces. In integers, for a peak k = (kx, ky) that is
//! `(kx·δx·H + ky·δy·W) mod (W·H) = 0`. The offsets allowed (those in phase with offset 0) form
//! a subgroup A of the exemplar's torus ℤ_W × ℤ_H: the lattice of the pattern (A = {(x, 16m)}
//! for the rows, whose offsets stay free along the rows, and {(16a, 16b)} for the grid). The
//! autocovariance methods *snap* each vertex's offset to the nearest element of A (Manhattan
//! distance on the torus; ties to the element first in row-major order), through a table of
//! W·H entries computed once by a breadth-first search from every element of A. All offsets are
//! then mutually in phase, so the three patches a texel blends agree on the structure, while
//! what varies between the elements of A (the stochastic part: the plants along a row, the shape
//! of each tuft) still comes from different places. A stochastic exemplar has no peak, A is the
//! whole torus, and nothing changes.
//!
//! The snap is a table lookup on integer offsets, so a port (the GPU's run-time path) applies
//! it bit for bit; the table itself is built on the CPU.
//!
//! **Measuring it** ([`structure_score`], `gtex metrics` key `"structure"`): for every feature
//! map and every exemplar peak, the share of the map's energy within ±1/W cycles per texel of
//! the peak (±1 bin in the exemplar, ±S/W bins in an output of side S) in the output, against
//! the same share in the exemplar; `Σ min(E_out, E_ex) / Σ E_ex` over maps and peaks. 1 means
//! the structure is as sharp and as strong as in the exemplar. A pattern whose pieces are shifted
//! against each other at patch borders keeps its local look but loses its phase coherence: its
//! peaks smear over ~1/patch-size and drop out of the ±1/W window, so the measure also
//! charges every discontinuity across a patch border. `None` when the exemplar has no peak
//! (nothing to keep).

use super::autocov::fft2;
use rustfft::num_complex::Complex;
use std::collections::VecDeque;

/// Share of the energy (one side of the spectrum) a peak's bin must hold.
pub const MIN_SHARE: f64 = 0.005;
/// How many times the mean of its 8 neighbours a peak's bin must be.
pub const MIN_CONTRAST: f64 = 8.0;

/// A spectral peak of the exemplar: bin (kx over columns, ky over rows; half plane), and the
/// share of the energy within ±1 bin of it (one side).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    pub bin: [i32; 2],
    pub share: f64,
}

/// The exemplar's peaks and, when there are any, the snap table of its allowed offsets.
#[derive(Clone, Debug)]
pub struct Structure {
    pub width: usize,
    pub height: usize,
    pub peaks: Vec<Peak>,
    /// `snap[y·W + x]`: the allowed offset nearest to (x, y); `None` when every offset is allowed.
    pub snap: Option<Vec<[i32; 2]>>,
}

/// Signed frequency of FFT index `x` of `n`.
fn signed(x: usize, n: usize) -> i64 {
    if x > n / 2 {
        x as i64 - n as i64
    } else {
        x as i64
    }
}

/// The mean over `maps` (row-major `h × w`) of their normalised power spectra (mean removed, with a
/// Hann window or none, each divided by its energy off DC), in FFT order; maps without variance are
/// skipped.
/// `None` when every map is constant.
pub fn spectrum(maps: &[&[f32]], w: usize, h: usize, hann_window: bool) -> Option<Vec<f64>> {
    let hann =
        |k: usize, n: usize| if !hann_window { 1.0 } else { 0.5 - 0.5 * (std::f64::consts::TAU * (k as f64 + 0.5) / n as f64).cos() };
    let (wx, wy): (Vec<f64>, Vec<f64>) = ((0..w).map(|k| hann(k, w)).collect(), (0..h).map(|k| hann(k, h)).collect());
    let mut acc = vec![0.0f64; w * h];
    let mut used = 0usize;
    let mut z = vec![Complex::new(0.0, 0.0); w * h];
    for m in maps {
        let mean = m.iter().map(|&v| v as f64).sum::<f64>() / (w * h).max(1) as f64;
        for y in 0..h {
            for x in 0..w {
                z[y * w + x] = Complex::new((m[y * w + x] as f64 - mean) * wx[x] * wy[y], 0.0);
            }
        }
        fft2(&mut z, w, h, h, false);
        let total: f64 = z.iter().skip(1).map(|c| c.norm_sqr()).sum();
        if !(total > 1e-18 * (w * h) as f64) {
            continue;
        }
        used += 1;
        for (a, c) in acc.iter_mut().zip(&z).skip(1) {
            *a += c.norm_sqr() / total;
        }
    }
    (used > 0).then(|| acc.into_iter().map(|v| v / used as f64).collect())
}

/// Energy of `s` (FFT order, `w × h`) within Chebyshev radius `r` bins of the (real-valued) bin
/// centre `(cx, cy)`, wrapping.
fn window(s: &[f64], w: usize, h: usize, cx: f64, cy: f64, r: f64) -> f64 {
    let (x0, x1) = ((cx - r).ceil() as i64, (cx + r).floor() as i64);
    let (y0, y1) = ((cy - r).ceil() as i64, (cy + r).floor() as i64);
    let mut e = 0.0;
    for y in y0..=y1 {
        for x in x0..=x1 {
            e += s[(y.rem_euclid(h as i64) as usize) * w + x.rem_euclid(w as i64) as usize];
        }
    }
    e
}

/// The peaks of a normalised spectrum (see the module docs), strongest first.
pub fn peaks(s: &[f64], w: usize, h: usize) -> Vec<Peak> {
    let at = |x: i64, y: i64| s[(y.rem_euclid(h as i64) as usize) * w + x.rem_euclid(w as i64) as usize];
    let mut out = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let (kx, ky) = (signed(x, w), signed(y, h));
            if !(ky > 0 || (ky == 0 && kx > 0)) || kx.abs().max(ky.abs()) < 2 {
                continue;
            }
            let v = s[y * w + x];
            // A local maximum (ties go to the first bin in FFT order).
            let local_max = (-1..=1i64).all(|dy| {
                (-1..=1i64).all(|dx| {
                    let u = at(kx + dx, ky + dy);
                    (dx, dy) == (0, 0) || u < v || (u == v && (dy, dx) > (0, 0))
                })
            });
            if !local_max {
                continue;
            }
            let share = v;
            if share < MIN_SHARE {
                continue;
            }
            // Sharpness: the bin against the mean of its 8 neighbours.
            let around = (window(s, w, h, kx as f64, ky as f64, 1.0) - v) / 8.0;
            if share >= MIN_CONTRAST * around {
                out.push(Peak { bin: [kx as i32, ky as i32], share });
            }
        }
    }
    out.sort_by(|a, b| b.share.total_cmp(&a.share).then(a.bin.cmp(&b.bin)));
    out
}

/// The structure of a texture (its feature maps, see [`super::metrics::feature_maps`]).
pub fn of_texture(t: &crate::core::texture::GaussianTexture) -> Structure {
    let maps: Vec<Vec<f32>> = super::metrics::feature_maps(t).into_iter().flatten().collect();
    let refs: Vec<&[f32]> = maps.iter().map(|m| &m[..]).collect();
    Structure::find(&refs, t.width, t.height)
}

impl Structure {
    /// The structure of an exemplar given its feature maps (row-major `height × width` each).
    pub fn find(maps: &[&[f32]], width: usize, height: usize) -> Structure {
        let peaks = spectrum(maps, width, height, false).map(|s| peaks(&s, width, height)).unwrap_or_default();
        let snap = (!peaks.is_empty()).then(|| snap_table(&peaks, width, height));
        Structure { width, height, peaks, snap }
    }

    /// Whether offset δ = (dx, dy) is in phase with offset 0 for every peak.
    pub fn allowed(&self, dx: i64, dy: i64) -> bool {
        in_phase(&self.peaks, self.width, self.height, dx, dy)
    }

    /// How many offsets are allowed (W·H when there is no structure).
    pub fn allowed_count(&self) -> usize {
        (0..self.height as i64).map(|y| (0..self.width as i64).filter(|&x| self.allowed(x, y)).count()).sum()
    }
}

fn in_phase(peaks: &[Peak], w: usize, h: usize, dx: i64, dy: i64) -> bool {
    let (w, h) = (w as i64, h as i64);
    peaks.iter().all(|p| (p.bin[0] as i64 * dx * h + p.bin[1] as i64 * dy * w).rem_euclid(w * h) == 0)
}

/// For every offset on the torus, the nearest allowed one (multi-source breadth-first search).
fn snap_table(peaks: &[Peak], w: usize, h: usize) -> Vec<[i32; 2]> {
    let mut snap = vec![[-1i32, -1]; w * h];
    let mut queue = VecDeque::new();
    for y in 0..h {
        for x in 0..w {
            if in_phase(peaks, w, h, x as i64, y as i64) {
                snap[y * w + x] = [x as i32, y as i32];
                queue.push_back((x, y));
            }
        }
    }
    while let Some((x, y)) = queue.pop_front() {
        let s = snap[y * w + x];
        for (nx, ny) in [((x + w - 1) % w, y), ((x + 1) % w, y), (x, (y + h - 1) % h), (x, (y + 1) % h)] {
            if snap[ny * w + nx][0] < 0 {
                snap[ny * w + nx] = s;
                queue.push_back((nx, ny));
            }
        }
    }
    snap
}

/// The `"structure"` measure (module docs): how much of the exemplar's peak energy the output
/// keeps, over the maps both have (`ex_maps[m]` is `ew × eh`, `out_maps[m]` is `ow × oh`, the same
/// feature of the same layer). `None` without peaks.
pub fn structure_score(peaks: &[Peak], ex_maps: &[&[f32]], ew: usize, eh: usize, out_maps: &[&[f32]], ow: usize, oh: usize) -> Option<f64> {
    if peaks.is_empty() {
        return None;
    }
    let (mut kept, mut want) = (0.0, 0.0);
    for (e, o) in ex_maps.iter().zip(out_maps) {
        let (k, w) = structure_pair(peaks, e, ew, eh, o, ow, oh);
        kept += k;
        want += w;
    }
    Some(if want > 0.0 { (kept / want).clamp(0.0, 1.0) } else { 1.0 })
}

/// One map pair's share of [`structure_score`]: (peak energy the output keeps, peak energy the
/// exemplar has), summed over `peaks`; (0, 0) without peaks or for a constant exemplar map.
pub fn structure_pair(peaks: &[Peak], e: &[f32], ew: usize, eh: usize, o: &[f32], ow: usize, oh: usize) -> (f64, f64) {
    if peaks.is_empty() {
        return (0.0, 0.0);
    }
    let (fx, fy) = (ow as f64 / ew as f64, oh as f64 / eh as f64);
    // A constant exemplar map holds no structure; a constant output map lost all of its.
    let Some(se) = spectrum(&[e], ew, eh, true) else { return (0.0, 0.0) };
    let so = spectrum(&[o], ow, oh, true);
    let (mut kept, mut want) = (0.0, 0.0);
    for p in peaks {
        let a = window(&se, ew, eh, p.bin[0] as f64, p.bin[1] as f64, 1.0);
        let b = so.as_ref().map_or(0.0, |so| window(so, ow, oh, p.bin[0] as f64 * fx, p.bin[1] as f64 * fy, fx.max(1.0)));
        kept += a.min(b);
        want += a;
    }
    (kept, want)
}
