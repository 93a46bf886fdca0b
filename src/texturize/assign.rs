//! Splats (in texture space) → texels: splitting what the scale limit would clamp, placing one
//! Gaussian per texel, and merging what cannot be placed (steps 7–10 of the module docs).

use crate::core::convention::sh_coeffs;
use crate::core::splats::{covariance, Sh, Splats};
use crate::core::texture::{Appearance, GaussianTexture};
use glam::{DMat3, DVec3, Quat};

/// How far past the scale limit a splat may be and still be split rather than clamped: a splat
/// whose largest scale is at most `SPLIT_REACH` × the limit is replaced by at most
/// [`MAX_CHILDREN_PER_AXIS`] children per axis spaced at most one child scale apart (so they
/// blend without gaps); beyond it, the children would stand apart as visible dots, so it is
/// clamped. √5 is where the children of the rule below reach `MAX_CHILDREN_PER_AXIS`.
pub const SPLIT_REACH: f64 = 2.236;
/// Children per split axis, at most.
pub const MAX_CHILDREN_PER_AXIS: usize = 9;

/// A splat set in texture space ready for assignment: each splat's `tier` is 0 for an original
/// splat or the central child of a split one, 1 for the other children (placed after every
/// tier-0 splat, and only into free texels: they never displace or merge into real structure).
pub struct Prepared {
    pub splats: Splats,
    pub tier: Vec<u8>,
    /// Splats split, and the children they became.
    pub split: usize,
    pub children: usize,
}

/// Splits every splat whose largest scale exceeds `limit` but not `SPLIT_REACH × limit`
/// (eq. 5 would clamp it) into a grid of children along each over-limit axis.
///
/// Along such an axis of scale σ, the children have scale `limit` and sit at
/// m = ⌈4r / limit⌉ + 1 evenly spaced offsets over ±2r (r² = σ² − limit²), Gaussian-weighted
/// (wⱼ ∝ exp(−xⱼ²/2r²)) and rescaled so that Σ wⱼ xⱼ² = r²: the mixture keeps the splat's
/// mean and covariance. Opacity is shared out as optical depth, not as alpha: a child's
/// τⱼ = τ · Πₐ wⱼ σₐ / limit, τ = −ln(1 − o) (o capped at 0.995), and oⱼ = 1 − e^(−τⱼ), since
/// overlapping children composite multiplicatively, as optical depths add (measured: alpha
/// shares under-cover opaque leaves, 28.3 against 31.2 dB on the sunflower tile lod2's top view).
/// Children below 1/255 opacity are left out.
pub fn split_large(ts: &Splats, limit: f64) -> Prepared {
    let per = ts.sh.per_splat();
    let mut out = Splats::with_capacity(ts.len(), ts.sh.degree);
    let mut tier = Vec::with_capacity(ts.len());
    let (mut split, mut children) = (0, 0);
    let push = |out: &mut Splats, i: usize, p: DVec3, s: DVec3, o: f64| {
        out.positions.push(p.as_vec3());
        out.scales.push(s);
        out.rotations.push(ts.rotations[i]);
        out.opacities.push(o);
        out.sh.coeffs.extend_from_slice(&ts.sh.coeffs[i * per..(i + 1) * per]);
    };
    for i in 0..ts.len() {
        let (p, s) = (ts.positions[i].as_dvec3(), ts.scales[i]);
        let m = s.max_element();
        if !(m > limit && m <= SPLIT_REACH * limit) {
            push(&mut out, i, p, s, ts.opacities[i]);
            tier.push(0);
            continue;
        }
        // Per axis: (offset, optical-depth factor) of each child.
        let mut axes: [Vec<(f64, f64)>; 3] = Default::default();
        let mut cs = s;
        for a in 0..3 {
            if s[a] <= limit {
                axes[a] = vec![(0.0, 1.0)];
                continue;
            }
            cs[a] = limit;
            let r = (s[a] * s[a] - limit * limit).sqrt();
            let n = ((4.0 * r / limit).ceil() as usize + 1).clamp(2, MAX_CHILDREN_PER_AXIS);
            let d = 4.0 * r / (n - 1) as f64;
            let xs: Vec<f64> = (0..n).map(|j| (j as f64 - (n - 1) as f64 / 2.0) * d).collect();
            let mut w: Vec<f64> = xs.iter().map(|x| (-x * x / (2.0 * r * r)).exp()).collect();
            let sw: f64 = w.iter().sum();
            w.iter_mut().for_each(|v| *v /= sw);
            let var: f64 = xs.iter().zip(&w).map(|(x, wi)| wi * x * x).sum();
            let k = (r * r / var.max(1e-300)).sqrt();
            axes[a] = xs.iter().zip(&w).map(|(x, wi)| (x * k, wi * s[a] / limit)).collect();
        }
        let tau = -(1.0 - ts.opacities[i].min(0.995)).ln();
        let rot = ts.rotations[i].as_dquat();
        let mut kids: Vec<(f64, DVec3, f64)> = Vec::new();
        for &(x, fx) in &axes[0] {
            for &(y, fy) in &axes[1] {
                for &(z, fz) in &axes[2] {
                    kids.push((x * x + y * y + z * z, DVec3::new(x, y, z), fx * fy * fz));
                }
            }
        }
        // Nearest the centre first: that child keeps the splat's place in the order.
        kids.sort_by(|a, b| a.0.total_cmp(&b.0));
        split += 1;
        let mut first = true;
        for &(_, off, f) in &kids {
            let o = 1.0 - (-tau * f).exp();
            if o < 1.0 / 255.0 {
                continue;
            }
            push(&mut out, i, p + rot * off, cs, o);
            tier.push(if first { 0 } else { 1 });
            first = false;
            children += 1;
        }
    }
    Prepared { splats: out, tier, split, children }
}

/// What the assignment did.
#[derive(Clone, Copy, Debug, Default)]
pub struct AssignStats {
    pub occupied: usize,
    pub merged: usize,
    pub relocated: usize,
    pub clamped_offsets: usize,
    pub clamped_scales: usize,
    pub outside_thickness: usize,
    /// Split children left out because no free texel was near enough.
    pub dropped_children: usize,
}

/// Assigns `p` (every splat over the unit square) to the texels of `tex` (empty, sized) and
/// fills them: most visible first (opacity × largest cross-section, tier 0 before tier 1, ties by
/// index); a splat whose own texel is taken moves to the free neighbouring texel (of the 26)
/// whose cube it is nearest, within one texel diagonal; otherwise a tier-0 splat merges into its
/// own texel by moment matching and a tier-1 child is left out. `clamp_scales: false` skips
/// eq. 5's clamp (for measuring what placement alone costs; such a texture breaks the invariant).
pub fn assign(p: &Prepared, tex: &mut GaussianTexture, clamp_scales: bool) -> AssignStats {
    let ts = &p.splats;
    let (n, res) = (tex.layers, tex.width);
    let mut st = AssignStats::default();
    let layer_h = tex.thickness as f64 / n as f64;
    let size = DVec3::new(1.0 / res as f64, 1.0 / res as f64, layer_h);
    let mut order: Vec<(u8, f64, u32)> = Vec::with_capacity(ts.len());
    let mut home: Vec<[usize; 3]> = vec![[0; 3]; ts.len()];
    for i in 0..ts.len() {
        let q = ts.positions[i].as_dvec3();
        let lf = (q.z / layer_h).floor();
        if (lf < 0.0 || lf >= n as f64) && p.tier[i] == 0 {
            st.outside_thickness += 1;
        }
        let l = (lf.max(0.0) as usize).min(n - 1);
        home[i] = [l, ((q.y * res as f64).max(0.0) as usize).min(res - 1), ((q.x * res as f64).max(0.0) as usize).min(res - 1)];
        let sc = ts.scales[i];
        let cross = (sc.x * sc.y).max(sc.y * sc.z).max(sc.x * sc.z);
        order.push((p.tier[i], ts.opacities[i] * cross, i as u32));
    }
    order.sort_by(|a, b| a.0.cmp(&b.0).then(b.1.total_cmp(&a.1)).then(a.2.cmp(&b.2)));
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); tex.texel_count()];
    let max_shift = size.length();
    for &(tier, _, i) in &order {
        let [l, r, c] = home[i as usize];
        let own = tex.index(l, r, c);
        if cells[own].is_empty() {
            cells[own].push(i);
            continue;
        }
        let q = ts.positions[i as usize].as_dvec3();
        let mut best: Option<(f64, usize)> = None;
        for dl in -1i64..=1 {
            for dr in -1i64..=1 {
                for dc in -1i64..=1 {
                    let (nl, nr, nc) = (l as i64 + dl, r as i64 + dr, c as i64 + dc);
                    if (dl, dr, dc) == (0, 0, 0) || nl < 0 || nr < 0 || nc < 0 || nl >= n as i64 || nr >= res as i64 || nc >= res as i64 {
                        continue;
                    }
                    let t = tex.index(nl as usize, nr as usize, nc as usize);
                    if !cells[t].is_empty() {
                        continue;
                    }
                    let centre = tex.texel_center(nl as usize, nr as usize, nc as usize).as_dvec3();
                    let shift = ((q - centre).abs() - size * 0.5).max(DVec3::ZERO).length();
                    if shift <= max_shift && best.is_none_or(|b| shift < b.0) {
                        best = Some((shift, t));
                    }
                }
            }
        }
        match best {
            Some((_, t)) => {
                cells[t].push(i);
                if tier == 0 {
                    st.relocated += 1;
                }
            }
            None if tier == 1 => st.dropped_children += 1,
            None => cells[own].push(i),
        }
    }
    let per = sh_coeffs(ts.sh.degree);
    let half = tex.texel_extent().as_dvec3() * 0.5;
    let smax = if clamp_scales { tex.scale_limit() as f64 } else { f64::INFINITY };
    let mut coeffs = vec![[0.0f32; 3]; tex.texel_count() * per];
    for (idx, members) in cells.iter().enumerate() {
        if members.is_empty() {
            continue;
        }
        st.occupied += 1;
        st.merged += members.len() - 1;
        let (mean, rot, scale, opacity, colour) = merge(ts, members);
        let (l, i, j) = tex.coords(idx);
        let centre = tex.texel_center(l, i, j).as_dvec3();
        let d = mean - centre;
        let dc = d.clamp(-half, half);
        if dc != d && members.len() == 1 && home[members[0] as usize] == [l, i, j] {
            st.clamped_offsets += 1;
        }
        let sc = scale.min(DVec3::splat(smax));
        if sc != scale {
            st.clamped_scales += 1;
        }
        tex.offsets[idx] = dc.as_vec3();
        tex.scales[idx] = sc.as_vec3();
        tex.rotations[idx] = rot.normalize();
        tex.opacities[idx] = opacity as f32;
        coeffs[idx * per..(idx + 1) * per].copy_from_slice(&colour);
    }
    tex.appearance = Appearance::Sh(Sh { degree: ts.sh.degree, coeffs });
    st
}

/// One Gaussian for the splats sharing a texel (step 6): itself when alone, else moment matched
/// with weights opacity × volume, opacity keeping the opacity-weighted volume.
fn merge(ts: &Splats, members: &[u32]) -> (DVec3, Quat, DVec3, f64, Vec<[f32; 3]>) {
    if let [i] = members {
        let i = *i as usize;
        return (ts.positions[i].as_dvec3(), ts.rotations[i], ts.scales[i], ts.opacities[i], ts.sh.of(i).to_vec());
    }
    let per = ts.sh.per_splat();
    let w: Vec<f64> = members.iter().map(|&i| ts.opacities[i as usize] * ts.scales[i as usize].element_product().max(1e-300)).collect();
    let sw: f64 = w.iter().sum();
    let mean = members.iter().zip(&w).fold(DVec3::ZERO, |a, (&i, &wi)| a + ts.positions[i as usize].as_dvec3() * wi) / sw;
    let mut cov = DMat3::ZERO;
    let mut mass = 0.0;
    let mut colour = vec![[0.0f64; 3]; per];
    for (&i, &wi) in members.iter().zip(&w) {
        let i = i as usize;
        let d = ts.positions[i].as_dvec3() - mean;
        let outer = DMat3::from_cols(d * d.x, d * d.y, d * d.z);
        cov += (covariance(ts.rotations[i], ts.scales[i]) + outer) * (wi / sw);
        mass += ts.opacities[i] * ts.scales[i].element_product();
        for (k, c) in ts.sh.of(i).iter().enumerate() {
            for ch in 0..3 {
                colour[k][ch] += c[ch] as f64 * wi / sw;
            }
        }
    }
    let (rot, scale) = crate::core::splats::decompose_covariance(cov);
    let vol = scale.element_product().max(1e-300);
    (mean, rot, scale, (mass / vol).min(1.0), colour.iter().map(|c| c.map(|v| v as f32)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::splats::Sh;
    use glam::Vec3;

    #[test]
    fn moment_matching_keeps_a_single_gaussian() {
        let q = Quat::from_rotation_z(0.4) * Quat::from_rotation_x(0.2);
        let s = DVec3::new(0.3, 0.1, 0.02);
        let (q2, s2) = crate::core::splats::decompose_covariance(covariance(q, s));
        let (c1, c2) = (covariance(q, s), covariance(q2, s2));
        assert!((c1 - c2).to_cols_array().iter().all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn a_split_keeps_mean_and_covariance() {
        let mut s = Splats::with_capacity(1, 0);
        let q = Quat::from_rotation_z(0.7) * Quat::from_rotation_y(0.3);
        s.positions.push(Vec3::new(0.5, 0.5, 0.1));
        s.scales.push(DVec3::new(0.05, 0.03, 0.01));
        s.rotations.push(q);
        s.opacities.push(0.3);
        s.sh = Sh { degree: 0, coeffs: vec![[0.1, 0.2, 0.3]] };
        let p = split_large(&s, 0.025);
        assert_eq!(p.split, 1);
        assert!(p.children > 4 && p.tier.iter().filter(|&&t| t == 0).count() == 1);
        assert!(p.splats.scales.iter().all(|c| c.max_element() <= 0.025 + 1e-12));
        // Mixture moments with optical-depth weights (small τ: weights ∝ τⱼ ∝ oⱼ).
        let w: Vec<f64> = p.splats.opacities.iter().map(|o| -(1.0 - o).ln()).collect();
        let sw: f64 = w.iter().sum();
        let mean = p.splats.positions.iter().zip(&w).fold(DVec3::ZERO, |a, (x, wi)| a + x.as_dvec3() * *wi) / sw;
        assert!((mean - DVec3::new(0.5, 0.5, 0.1)).length() < 1e-6, "{mean}");
        let mut cov = DMat3::ZERO;
        for k in 0..p.splats.len() {
            let d = p.splats.positions[k].as_dvec3() - mean;
            cov += (covariance(p.splats.rotations[k], p.splats.scales[k]) + DMat3::from_cols(d * d.x, d * d.y, d * d.z)) * (w[k] / sw);
        }
        let want = covariance(q, DVec3::new(0.05, 0.03, 0.01));
        let err = (cov - want).to_cols_array().iter().map(|v| v.abs()).fold(0.0, f64::max);
        // Children below 1/255 are left out: the tails lose a little.
        assert!(err < 0.03 * 0.05 * 0.05, "covariance off by {err}");
    }
}
