//! Scatter-and-line plots as [`Frame`]s, for benchmark reports (`gtex bench report`, `gtex bench
//! scale`): a title, labelled axes (linear or logarithmic) with tick values, one colour per series
//! and a legend, drawn with the public-domain 8×8 bitmap font of the `font8x8` crate, so a report
//! is readable as a PNG alone.

use super::image::Frame;
use font8x8::UnicodeFonts;

/// One axis: its label and whether it is logarithmic (base 10; non-positive values are skipped).
#[derive(Clone, Debug)]
pub struct Axis {
    pub label: String,
    pub log: bool,
}

/// One plotted series: points in data units, drawn as dots, joined in order when `line`.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub colour: [f32; 3],
    pub line: bool,
}

/// Distinct colours for series, in order (display values).
pub const PALETTE: [[f32; 3]; 8] = [
    [0.84, 0.15, 0.16],
    [0.12, 0.47, 0.71],
    [0.17, 0.63, 0.17],
    [1.0, 0.5, 0.05],
    [0.58, 0.4, 0.74],
    [0.55, 0.34, 0.29],
    [0.89, 0.47, 0.76],
    [0.09, 0.75, 0.81],
];

const GLYPH: usize = 8;

struct Canvas {
    f: Frame,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [f32; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.f.width && (y as usize) < self.f.height {
            let w = self.f.width;
            self.f.rgb[y as usize * w + x as usize] = c;
        }
    }

    /// `s` with its top-left corner at (x, y); characters the font lacks are drawn as '?'.
    fn text(&mut self, x: i64, y: i64, s: &str, c: [f32; 3]) {
        for (along, row) in glyph_pixels(s) {
            self.put(x + along, y + row, c);
        }
    }

    /// `s` turned 90° anticlockwise (read bottom to top), its glyphs' tops facing left, with the
    /// bottom-left of the first glyph at (x, y).
    fn text_up(&mut self, x: i64, y: i64, s: &str, c: [f32; 3]) {
        for (along, row) in glyph_pixels(s) {
            self.put(x + row, y - along, c);
        }
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [f32; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()) as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.put((a.0 + (b.0 - a.0) * t).round() as i64, (a.1 + (b.1 - a.1) * t).round() as i64, c);
        }
    }
}

/// The set pixels of `s` in the 8×8 font as (offset along the text, row within the glyph);
/// characters the font lacks are drawn as '?'.
fn glyph_pixels(s: &str) -> impl Iterator<Item = (i64, i64)> + '_ {
    s.chars().enumerate().flat_map(|(k, ch)| {
        let g = font8x8::BASIC_FONTS.get(ch).or_else(|| font8x8::BASIC_FONTS.get('?')).unwrap_or([0; 8]);
        (0..GLYPH).flat_map(move |row| {
            (0..GLYPH).filter(move |&col| g[row] >> col & 1 == 1).map(move |col| ((k * GLYPH + col) as i64, row as i64))
        })
    })
}

/// A tick value as text: few characters, SI suffixes for large values.
pub fn tick_label(v: f64) -> String {
    let a = v.abs();
    let trim = |s: String| if s.contains('.') { s.trim_end_matches('0').trim_end_matches('.').to_string() } else { s };
    if a >= 1e9 {
        trim(format!("{:.1}", v / 1e9)) + "G"
    } else if a >= 1e6 {
        trim(format!("{:.1}", v / 1e6)) + "M"
    } else if a >= 1e4 {
        trim(format!("{:.1}", v / 1e3)) + "k"
    } else if a >= 1.0 || a == 0.0 {
        trim(format!("{v:.1}"))
    } else {
        trim(format!("{v:.3}"))
    }
}

/// Tick positions for `[lo, hi]` (in data units): decades (with 2 and 5 when there are few) on a
/// log axis, steps of 1, 2 or 5 × 10^k on a linear one.
fn ticks(lo: f64, hi: f64, log: bool) -> Vec<f64> {
    if log {
        let (d0, d1) = (lo.log10().floor() as i32, hi.log10().ceil() as i32);
        let mults: &[f64] = if d1 - d0 <= 2 { &[1.0, 2.0, 5.0] } else { &[1.0] };
        let mut t = Vec::new();
        for d in d0..=d1 {
            for m in mults {
                let v = m * 10f64.powi(d);
                if v >= lo * (1.0 - 1e-9) && v <= hi * (1.0 + 1e-9) {
                    t.push(v);
                }
            }
        }
        t
    } else {
        let raw = (hi - lo) / 5.0;
        let mag = 10f64.powf(raw.log10().floor());
        let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| *s >= raw).unwrap_or(10.0 * mag);
        let mut t = Vec::new();
        let mut v = (lo / step).ceil() * step;
        while v <= hi + 1e-9 * step {
            t.push(if v.abs() < 1e-12 * step { 0.0 } else { v });
            v += step;
        }
        t
    }
}

/// A `w` × `h` plot of `series` (see the module docs); white background, the legend inside the
/// plot area at its top right.
pub fn plot(title: &str, x: &Axis, y: &Axis, series: &[Series], w: usize, h: usize) -> Frame {
    let mut cv = Canvas { f: Frame { width: w, height: h, rgb: vec![[1.0; 3]; w * h], alpha: vec![1.0; w * h], depth: vec![0.0; w * h] } };
    let ink = [0.1; 3];
    let (left, right, top, bottom) = (72.0, 16.0, 28.0, 44.0);
    let (pw, ph) = (w as f64 - left - right, h as f64 - top - bottom);
    cv.text(((w as f64 - (title.chars().count() * GLYPH) as f64) / 2.0).max(0.0) as i64, 8, title, ink);
    let ok = |v: f64, log: bool| v.is_finite() && (!log || v > 0.0);
    let pts: Vec<(f64, f64)> = series.iter().flat_map(|s| s.points.iter().copied()).filter(|p| ok(p.0, x.log) && ok(p.1, y.log)).collect();
    let range = |vals: &mut dyn Iterator<Item = f64>, log: bool| -> (f64, f64) {
        let (mut lo, mut hi) = vals.fold((f64::MAX, f64::MIN), |a, v| (a.0.min(v), a.1.max(v)));
        if lo > hi {
            return if log { (1.0, 10.0) } else { (0.0, 1.0) };
        }
        if log {
            // A little room beyond the data, at least a factor of 2 overall.
            let (l, hgh) = (lo.log10(), hi.log10());
            let pad = ((hgh - l) * 0.05).max(0.15);
            (lo, hi) = (10f64.powf(l - pad), 10f64.powf(hgh + pad));
        } else {
            let pad = ((hi - lo) * 0.08).max(0.05 * lo.abs().max(hi.abs())).max(1e-9);
            (lo, hi) = (lo - pad, hi + pad);
        }
        (lo, hi)
    };
    let (x0, x1) = range(&mut pts.iter().map(|p| p.0), x.log);
    let (y0, y1) = range(&mut pts.iter().map(|p| p.1), y.log);
    let map =
        |v: f64, lo: f64, hi: f64, log: bool| if log { (v.log10() - lo.log10()) / (hi.log10() - lo.log10()) } else { (v - lo) / (hi - lo) };
    let to = |p: (f64, f64)| (left + map(p.0, x0, x1, x.log) * pw, top + ph - map(p.1, y0, y1, y.log) * ph);
    // Grid, ticks and their values.
    for t in ticks(x0, x1, x.log) {
        let (px, _) = to((t, y0));
        cv.line((px, top), (px, top + ph), [0.88; 3]);
        let s = tick_label(t);
        cv.text((px - (s.len() * GLYPH) as f64 / 2.0) as i64, (top + ph + 6.0) as i64, &s, ink);
    }
    for t in ticks(y0, y1, y.log) {
        let (_, py) = to((x0, t));
        cv.line((left, py), (left + pw, py), [0.88; 3]);
        let s = tick_label(t);
        cv.text((left - 6.0 - (s.len() * GLYPH) as f64) as i64, (py - 4.0) as i64, &s, ink);
    }
    cv.line((left, top), (left, top + ph), ink);
    cv.line((left, top + ph), (left + pw, top + ph), ink);
    cv.line((left + pw, top), (left + pw, top + ph), ink);
    cv.line((left, top), (left + pw, top), ink);
    let xl = format!("{}{}", x.label, if x.log { " (log)" } else { "" });
    cv.text((left + (pw - (xl.chars().count() * GLYPH) as f64) / 2.0) as i64, (h as f64 - 14.0) as i64, &xl, ink);
    let yl = format!("{}{}", y.label, if y.log { " (log)" } else { "" });
    cv.text_up(6, (top + (ph + (yl.chars().count() * GLYPH) as f64) / 2.0) as i64, &yl, ink);
    for s in series {
        let p: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| ok(p.0, x.log) && ok(p.1, y.log)).map(to).collect();
        if s.line {
            for seg in p.windows(2) {
                cv.line(seg[0], seg[1], s.colour);
            }
        }
        for q in &p {
            for dy in -2..=2 {
                for dx in -2..=2 {
                    cv.put(q.0.round() as i64 + dx, q.1.round() as i64 + dy, s.colour);
                }
            }
        }
    }
    // Legend.
    let lw = series.iter().map(|s| s.name.chars().count()).max().unwrap_or(0) * GLYPH + 20;
    let (lx, mut ly) = ((left + pw) as i64 - lw as i64 - 6, top as i64 + 6);
    for s in series {
        for dy in 0..8 {
            for dx in 0..8 {
                cv.put(lx + dx, ly + dy, s.colour);
            }
        }
        cv.text(lx + 14, ly, &s.name, ink);
        ly += 12;
    }
    cv.f
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        assert_eq!(ticks(12.0, 48.0, false), vec![20.0, 30.0, 40.0]);
        assert_eq!(ticks(0.3, 3000.0, true), vec![1.0, 10.0, 100.0, 1000.0]);
        assert_eq!(ticks(3.0, 60.0, true), vec![5.0, 10.0, 20.0, 50.0]);
        assert_eq!(tick_label(250_000.0), "250k");
        assert_eq!(tick_label(1.5e6), "1.5M");
        assert_eq!(tick_label(0.25), "0.25");
        assert_eq!(tick_label(40.0), "40");
    }

    #[test]
    fn draws_series_text_and_legend() {
        let s = vec![
            Series { name: "a".into(), points: vec![(1.0, 10.0), (100.0, 30.0)], colour: PALETTE[0], line: true },
            Series { name: "b".into(), points: vec![(10.0, 20.0)], colour: PALETTE[1], line: false },
        ];
        let f = plot("t", &Axis { label: "bytes".into(), log: true }, &Axis { label: "dB".into(), log: false }, &s, 320, 240);
        assert_eq!((f.width, f.height), (320, 240));
        let count = |c: [f32; 3]| f.rgb.iter().filter(|&&p| p == c).count();
        // Dots, the joining line and the legend swatch for "a"; dot and swatch for "b".
        assert!(count(PALETTE[0]) > 2 * 25 + 64, "{}", count(PALETTE[0]));
        assert!(count(PALETTE[1]) >= 25 + 64);
        assert!(count([0.1; 3]) > 500, "axes and text");
        // Non-positive values on a log axis are skipped, not drawn at -inf.
        let bad = vec![Series { name: "z".into(), points: vec![(0.0, 1.0), (f64::NAN, 2.0)], colour: PALETTE[2], line: true }];
        let f = plot("", &Axis { label: "x".into(), log: true }, &Axis { label: "y".into(), log: false }, &bad, 200, 150);
        assert_eq!(f.rgb.iter().filter(|&&p| p == PALETTE[2]).count(), 64, "legend swatch only");
    }
}
