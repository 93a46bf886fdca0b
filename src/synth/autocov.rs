//! Autocovariance of texture feature maps by FFT, and the lag distribution that the
//! autocovariance-preserving patch selection draws from.
//!
//! For a map x of H × W texels, zero-padded to 2H × 2W so that lags do not wrap around,
//! `C(δ) = IFFT(|FFT(x − mean)|²)(δ) / n(δ)` where n(δ) is the number of texel pairs at lag δ
//! (the overlap), i.e. the unbiased sample autocovariance of a non-periodic map.

use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

/// A map's autocovariance for lags |δx| < W, |δy| < H, stored at `c[(dy mod 2H) * 2W + (dx mod 2W)]`.
pub struct Autocov {
    pub width: usize,
    pub height: usize,
    c: Vec<f64>,
}

impl Autocov {
    /// C(δ); lags outside the map give 0.
    pub fn at(&self, dx: i64, dy: i64) -> f64 {
        if dx.unsigned_abs() as usize >= self.width || dy.unsigned_abs() as usize >= self.height {
            return 0.0;
        }
        let (w2, h2) = (2 * self.width as i64, 2 * self.height as i64);
        self.c[(dy.rem_euclid(h2) * w2 + dx.rem_euclid(w2)) as usize]
    }
    /// The variance, C(0).
    pub fn var(&self) -> f64 {
        self.at(0, 0)
    }
}

/// In-place 2-D FFT of a row-major `h × w` array whose rows from `rows` on are zero (their row
/// transforms are zero too, so they are skipped).
pub(super) fn fft2(data: &mut [Complex<f64>], w: usize, h: usize, rows: usize, inverse: bool) {
    let mut planner = FftPlanner::new();
    let (fr, fc) = if inverse {
        (planner.plan_fft_inverse(w), planner.plan_fft_inverse(h))
    } else {
        (planner.plan_fft_forward(w), planner.plan_fft_forward(h))
    };
    for row in data.chunks_exact_mut(w).take(rows) {
        fr.process(row);
    }
    let mut col = vec![Complex::new(0.0, 0.0); h];
    for x in 0..w {
        for y in 0..h {
            col[y] = data[y * w + x];
        }
        fc.process(&mut col);
        for y in 0..h {
            data[y * w + x] = col[y];
        }
    }
}

/// Autocovariance of `map` (row-major `height × width`).
pub fn autocov(map: &[f32], width: usize, height: usize) -> Autocov {
    let (w2, h2) = (2 * width, 2 * height);
    let n = (width * height).max(1) as f64;
    let mean = map.iter().map(|&v| v as f64).sum::<f64>() / n;
    let mut a = vec![Complex::new(0.0, 0.0); w2 * h2];
    for y in 0..height {
        for x in 0..width {
            a[y * w2 + x] = Complex::new(map[y * width + x] as f64 - mean, 0.0);
        }
    }
    fft2(&mut a, w2, h2, height, false);
    for v in a.iter_mut() {
        *v = Complex::new(v.norm_sqr(), 0.0);
    }
    from_power_spectrum(a, width, height, 1.0)
}

/// The autocovariance from the (summed) power spectrum `a` of maps zero-padded to 2H × 2W,
/// divided by `count`: the inverse FFT, which is unnormalised (× 2W·2H), then divided at each lag
/// δ by the overlap (W − |δx|)(H − |δy|).
fn from_power_spectrum(mut a: Vec<Complex<f64>>, width: usize, height: usize, count: f64) -> Autocov {
    let (w2, h2) = (2 * width, 2 * height);
    fft2(&mut a, w2, h2, h2, true);
    let scale = (w2 * h2) as f64 * count;
    let c = (0..w2 * h2)
        .map(|k| {
            let (x, y) = ((k % w2) as i64, (k / w2) as i64);
            let dx = if x >= width as i64 { x - w2 as i64 } else { x };
            let dy = if y >= height as i64 { y - h2 as i64 } else { y };
            let overlap = (width as i64 - dx.abs()) * (height as i64 - dy.abs());
            if overlap > 0 {
                a[k].re / scale / overlap as f64
            } else {
                0.0
            }
        })
        .collect();
    Autocov { width, height, c }
}

/// The mean over `maps` (row-major `height × width` each) of their autocorrelations C(δ)/C(0),
/// maps of variance C(0) ≤ 1e-12 left out; `None` when every map is.
///
/// **Why one inverse FFT.** Each C is `IFFT(|FFT(x − mean)|²) / n(δ)` and the inverse FFT is
/// linear, so the mean of the C/C(0) is the inverse FFT of the mean of the `|FFT|² / C(0)`: the
/// spectra are summed and transformed back once. And since the maps are real, two of them go
/// through one complex FFT (one as the real part, one as the imaginary part) and are separated
/// by conjugate symmetry: ⌈maps/2⌉ + 1 transforms instead of 2·maps.
pub fn mean_autocorrelation(maps: &[Vec<f32>], width: usize, height: usize) -> Option<Autocov> {
    let (w2, h2) = (2 * width, 2 * height);
    let n = (width * height).max(1) as f64;
    // Mean-free maps and their variances, computed directly (C(0) = Σ (x − mean)² / n).
    let centred: Vec<(Vec<f64>, f64)> = maps
        .par_iter()
        .filter_map(|m| {
            let mean = m.iter().map(|&v| v as f64).sum::<f64>() / n;
            let x: Vec<f64> = m.iter().map(|&v| v as f64 - mean).collect();
            let var = x.iter().map(|v| v * v).sum::<f64>() / n;
            (var > 1e-12).then_some((x, var))
        })
        .collect();
    if centred.is_empty() {
        return None;
    }
    // Each group of pairs accumulates its share of the spectrum Σ |FFT(x)|² / var, in
    // parallel; the groups are fixed (not per thread) and summed in order, so the result does
    // not depend on the thread count.
    let spectrum = |group: &[(Vec<f64>, f64)]| {
        let mut acc = vec![0.0f64; w2 * h2];
        let mut z = vec![Complex::new(0.0, 0.0); w2 * h2];
        for pair in group.chunks(2) {
            z.fill(Complex::new(0.0, 0.0));
            for y in 0..height {
                for x in 0..width {
                    let k = y * width + x;
                    z[y * w2 + x] = Complex::new(pair[0].0[k], pair.get(1).map_or(0.0, |b| b.0[k]));
                }
            }
            fft2(&mut z, w2, h2, height, false);
            let (va, vb) = (pair[0].1, pair.get(1).map_or(f64::INFINITY, |b| b.1));
            for y in 0..h2 {
                let my = if y == 0 { 0 } else { h2 - y };
                for x in 0..w2 {
                    let (k, mirror) = (y * w2 + x, z[my * w2 + if x == 0 { 0 } else { w2 - x }].conj());
                    // A = (Z_k + conj Z_−k) / 2 and B = (Z_k − conj Z_−k) / 2i are the two
                    // maps' spectra (a lone map has B = 0, weighted 1/∞).
                    let (a, b) = ((z[k] + mirror) * 0.5, (z[k] - mirror) * 0.5);
                    acc[k] += a.norm_sqr() / va + b.norm_sqr() / vb;
                }
            }
        }
        acc
    };
    const GROUP: usize = 8;
    let shares: Vec<Vec<f64>> = centred.par_chunks(GROUP).map(spectrum).collect();
    let mut a: Vec<Complex<f64>> = vec![Complex::new(0.0, 0.0); w2 * h2];
    for share in &shares {
        for (v, s) in a.iter_mut().zip(share) {
            v.re += s;
        }
    }
    Some(from_power_spectrum(a, width, height, centred.len() as f64))
}

/// A discrete distribution over lags, sampled by inverse CDF from a 32-bit uniform word.
#[derive(Clone, Debug)]
pub struct LagSampler {
    lags: Vec<[i32; 2]>,
    cdf: Vec<f64>,
    /// The draw as integers (see [`LagSampler::integer_table`]): `thresholds[k]` is the first
    /// word that draws beyond lag k, `max_index` what the last word draws, and `buckets[b]` the
    /// number of thresholds ≤ b·2²⁰, where a draw's search starts.
    thresholds: Vec<u32>,
    max_index: u32,
    buckets: Vec<u32>,
}

/// Buckets of the integer draw: the top 12 bits of the word.
const BUCKET_SHIFT: u32 = 20;
const BUCKETS: u64 = 1 << (32 - BUCKET_SHIFT);

impl LagSampler {
    /// `p(δ) ∝ max(ρ(δ), 0)` over lags |δ| ≤ `radius`, with ρ the mean over `maps` of their
    /// autocorrelations C(δ)/C(0) (maps of zero variance are skipped).
    pub fn from_maps(maps: &[Vec<f32>], width: usize, height: usize, radius: usize) -> LagSampler {
        let rho = mean_autocorrelation(maps, width, height);
        let r = radius as i64;
        let mut lags = Vec::new();
        let mut cdf = Vec::new();
        let mut acc = 0.0;
        for dy in -r..=r {
            for dx in -r..=r {
                let rho = rho.as_ref().map_or(0.0, |a| a.at(dx, dy));
                if rho > 0.0 {
                    acc += rho;
                    lags.push([dx as i32, dy as i32]);
                    cdf.push(acc);
                }
            }
        }
        if lags.is_empty() {
            lags.push([0, 0]);
            cdf.push(1.0);
        }
        let mut s = LagSampler { lags, cdf, thresholds: Vec::new(), max_index: 0, buckets: Vec::new() };
        let (_, thresholds, max_index) = s.integer_table();
        s.buckets = (0..BUCKETS).map(|b| thresholds.partition_point(|&t| t <= (b << BUCKET_SHIFT) as u32) as u32).collect();
        s.thresholds = thresholds;
        s.max_index = max_index;
        s
    }

    /// The lags, and for each the first word `u` for which [`Self::sample`] draws beyond it
    /// (`u32::MAX` when none does below 2³² − 1), so a port without f64 draws identically:
    /// `sample(u) = lags[min(#{k : thresholds[k] ≤ u}, max_index)]`, where `max_index` (also
    /// returned) is the index `sample(u32::MAX)` gives.
    pub fn integer_table(&self) -> (Vec<[i32; 2]>, Vec<u32>, u32) {
        let index = |u: u32| {
            let total = *self.cdf.last().unwrap_or(&1.0);
            let t = (u as f64 + 0.5) / 4_294_967_296.0 * total;
            self.cdf.partition_point(|&c| c < t).min(self.lags.len() - 1)
        };
        // Predicate "u draws beyond k" = cdf[k] < t(u) is monotone in u: bisect for its first u.
        let thresholds = (0..self.lags.len())
            .map(|k| {
                let total = *self.cdf.last().unwrap_or(&1.0);
                let beyond = |u: u32| self.cdf[k] < (u as f64 + 0.5) / 4_294_967_296.0 * total;
                if !beyond(u32::MAX) {
                    return u32::MAX;
                }
                let (mut lo, mut hi) = (0u32, u32::MAX);
                while lo < hi {
                    let mid = lo + (hi - lo) / 2;
                    if beyond(mid) {
                        hi = mid;
                    } else {
                        lo = mid + 1;
                    }
                }
                lo
            })
            .collect();
        (self.lags.clone(), thresholds, index(u32::MAX) as u32)
    }

    /// The lag for uniform word `u`: the first lag whose cumulative weight reaches
    /// `(u + ½) / 2³² · total` (in f64). Drawn through the integer thresholds, which give exactly
    /// that lag (`integer_table_draws_like_the_sampler`), starting from `u`'s bucket: a step or two
    /// instead of a binary search over every lag.
    pub fn sample(&self, u: u32) -> [i32; 2] {
        let mut k = self.buckets[(u >> BUCKET_SHIFT) as usize] as usize;
        while k < self.thresholds.len() && self.thresholds[k] <= u {
            k += 1;
        }
        self.lags[k.min(self.max_index as usize).min(self.lags.len() - 1)]
    }

    /// [`Self::sample`] by the f64 definition (a binary search over the cumulative weights).
    pub fn sample_f64(&self, u: u32) -> [i32; 2] {
        let total = *self.cdf.last().unwrap_or(&1.0);
        let t = (u as f64 + 0.5) / 4_294_967_296.0 * total;
        let k = self.cdf.partition_point(|&c| c < t).min(self.lags.len() - 1);
        self.lags[k]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn autocovariance_of_a_periodic_stripe_peaks_at_its_period() {
        let (w, h) = (32, 16);
        let map: Vec<f32> = (0..w * h).map(|i| if (i % w) % 8 < 4 { 1.0 } else { 0.0 }).collect();
        let a = autocov(&map, w, h);
        assert!((a.var() - 0.25).abs() < 1e-9);
        assert!((a.at(8, 0) - 0.25).abs() < 1e-9, "period 8: {}", a.at(8, 0));
        assert!((a.at(4, 0) + 0.25).abs() < 1e-9, "half period anti-correlated: {}", a.at(4, 0));
        assert!((a.at(0, 5) - 0.25).abs() < 1e-9, "constant along y");
    }

    #[test]
    fn mean_autocorrelation_is_the_mean_of_the_maps_autocorrelations() {
        let (w, h) = (20, 12);
        let maps: Vec<Vec<f32>> = (0..5)
            .map(|m| {
                (0..w * h).map(|i| ((i % w) as f32 * (0.3 + 0.2 * m as f32)).sin() + ((i / w) as f32 * 0.5 * m as f32).cos()).collect()
            })
            .chain([vec![0.25; w * h]])
            .collect();
        let one: Vec<Autocov> = maps.iter().map(|m| autocov(m, w, h)).filter(|a| a.var() > 1e-12).collect();
        assert_eq!(one.len(), 5, "the constant map has no variance");
        let mean = mean_autocorrelation(&maps, w, h).expect("five maps vary");
        for dy in -(h as i64) + 1..h as i64 {
            for dx in -(w as i64) + 1..w as i64 {
                let want = one.iter().map(|a| a.at(dx, dy) / a.var()).sum::<f64>() / 5.0;
                assert!((mean.at(dx, dy) - want).abs() < 1e-12, "lag ({dx}, {dy}): {} vs {want}", mean.at(dx, dy));
            }
        }
        assert!((mean.at(0, 0) - 1.0).abs() < 1e-12);
        assert!(mean_autocorrelation(&[vec![1.0; w * h]], w, h).is_none());
    }

    #[test]
    fn integer_table_draws_like_the_sampler() {
        let (w, h) = (24, 20);
        let map: Vec<f32> = (0..w * h).map(|i| ((i % w) as f32 * 0.7).sin() + ((i / w) as f32 * 0.4).cos()).collect();
        let s = LagSampler::from_maps(&[map], w, h, 5);
        let (lags, thr, max_index) = s.integer_table();
        let port = |u: u32| lags[(thr.partition_point(|&t| t <= u)).min(max_index as usize).min(lags.len() - 1)];
        let mut words: Vec<u32> = (0..20_000u32).map(|k| k.wrapping_mul(2_654_435_761)).collect();
        // Every threshold and its neighbours, where rounding would show first.
        for &t in &thr {
            words.extend([t.saturating_sub(1), t, t.saturating_add(1)]);
        }
        words.extend([0, 1, u32::MAX - 1, u32::MAX]);
        for u in words {
            assert_eq!(port(u), s.sample_f64(u), "word {u}");
            assert_eq!(s.sample(u), s.sample_f64(u), "word {u}");
        }
    }

    #[test]
    fn sampler_draws_only_positively_correlated_lags() {
        let (w, h) = (32, 16);
        let map: Vec<f32> = (0..w * h).map(|i| if (i % w) % 8 < 4 { 1.0 } else { 0.0 }).collect();
        let s = LagSampler::from_maps(&[map], w, h, 6);
        for k in 0..1000u32 {
            let [dx, _] = s.sample(k.wrapping_mul(2_654_435_761));
            // The stripe's autocorrelation is a triangle wave: negative at lags ≡ 3, 4, 5 (mod 8),
            // about zero at ±2 (finite-sample noise), positive at 0 and ±1.
            let m = dx.rem_euclid(8);
            assert!(!matches!(m, 3..=5), "lag {dx} is anti-correlated");
        }
    }
}
