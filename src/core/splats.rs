//! [`Splats`]: a set of 3D Gaussians as plain struct-of-arrays data.
//!
//! This is the type that flows between stages: readers produce it, the bake stage produces it
//! in world space, renderers and exporters consume it. Values are always in gtex's internal
//! conventions ([`crate::core::convention`]): linear scales, linear opacity, unit `glam::Quat`,
//! coefficient-major SH.

use crate::error::InvariantError;
use glam::{DVec3, Quat, Vec3};

/// Spherical-harmonic colour coefficients for a set of splats.
///
/// Layout: splat `i`, coefficient `k` (0 = DC, then degree 1 m = −1, 0, 1, degree 2 …, the 3DGS
/// basis order) is `coeffs[i * per_splat() + k]`, an RGB triple.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Sh {
    pub degree: u8,
    pub coeffs: Vec<[f32; 3]>,
}

impl Sh {
    /// Coefficients per splat (per colour channel): (degree + 1)².
    pub fn per_splat(&self) -> usize {
        crate::core::convention::sh_coeffs(self.degree)
    }
    /// Number of splats described.
    pub fn len(&self) -> usize {
        self.coeffs.len() / self.per_splat()
    }
    pub fn is_empty(&self) -> bool {
        self.coeffs.is_empty()
    }
    /// The coefficients of splat `i`.
    pub fn of(&self, i: usize) -> &[[f32; 3]] {
        let n = self.per_splat();
        &self.coeffs[i * n..(i + 1) * n]
    }
    /// Zero coefficients of `degree` for `count` splats.
    pub fn zeros(degree: u8, count: usize) -> Sh {
        Sh { degree, coeffs: vec![[0.0; 3]; count * crate::core::convention::sh_coeffs(degree)] }
    }
    /// Per band l = 0..=degree, the sum over all splats of the squared coefficients (RGB) of that
    /// band: what the SH policy and the dropped-energy reports are computed from.
    pub fn band_energies(&self) -> Vec<f64> {
        let per = self.per_splat();
        let mut band = vec![0.0f64; self.degree as usize + 1];
        for c in self.coeffs.chunks_exact(per.max(1)) {
            for (l, e) in crate::core::sh::band_energy(c).iter().enumerate() {
                band[l] += e;
            }
        }
        band
    }

    /// Share of the SH energy (DC included) in the bands above `degree`: what truncating to
    /// `degree` drops.
    pub fn dropped_energy(&self, degree: u8) -> f64 {
        if degree >= self.degree {
            return 0.0;
        }
        let band = self.band_energies();
        let total: f64 = band.iter().sum();
        let dropped: f64 = band.iter().skip(degree as usize + 1).sum();
        if total > 0.0 {
            dropped / total
        } else {
            0.0
        }
    }

    /// Drops the bands above `degree` (lower bands come first in the coefficient-major layout)
    /// and returns the share of the energy dropped; nothing happens when `degree` is not lower.
    pub fn truncate(&mut self, degree: u8) -> f64 {
        if degree >= self.degree {
            return 0.0;
        }
        let dropped = self.dropped_energy(degree);
        let (from, to) = (self.per_splat(), crate::core::convention::sh_coeffs(degree));
        let coeffs = self.coeffs.chunks(from).flat_map(|c| c[..to].iter().copied()).collect();
        *self = Sh { degree, coeffs };
        dropped
    }
}

/// Which SH bands an output keeps: the one policy every writer and stage applies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ShPolicy {
    /// Every band the data has.
    #[default]
    Keep,
    /// At most this degree (0..=3); lower data keeps its own degree.
    Exactly(u8),
    /// The highest band worth writing: every band above it holds less than
    /// [`ShPolicy::AUTO_THRESHOLD`] of the energy.
    Auto,
}

impl ShPolicy {
    /// Share of the SH energy below which `Auto` drops a band.
    pub const AUTO_THRESHOLD: f64 = 1e-4;

    /// The degree this policy writes for `sh`.
    pub fn degree_for(self, sh: &Sh) -> u8 {
        match self {
            ShPolicy::Keep => sh.degree,
            ShPolicy::Exactly(d) => d.min(sh.degree),
            ShPolicy::Auto => {
                let band = sh.band_energies();
                let total: f64 = band.iter().sum::<f64>().max(1e-300);
                let mut d = sh.degree;
                while d > 0 && band[d as usize] / total < Self::AUTO_THRESHOLD {
                    d -= 1;
                }
                d
            }
        }
    }
}

impl std::str::FromStr for ShPolicy {
    type Err = String;
    fn from_str(s: &str) -> Result<ShPolicy, String> {
        match s {
            "keep" => Ok(ShPolicy::Keep),
            "auto" => Ok(ShPolicy::Auto),
            d => d
                .parse::<u8>()
                .ok()
                .filter(|&d| d <= 3)
                .map(ShPolicy::Exactly)
                .ok_or_else(|| format!("'{d}' is not an SH degree (keep, auto or 0..3)")),
        }
    }
}

/// The extra columns a bound bake carries (`bake::bind`), in the order a bake writes them: what a
/// GLB keeps in `GTEX_gaussian_texture` so the binding survives every format that can hold it.
pub const BINDING_COLUMNS: [&str; 12] = [
    "gtex_triangle",
    "gtex_bary_1",
    "gtex_bary_2",
    "gtex_height",
    "gtex_rot_0",
    "gtex_rot_1",
    "gtex_rot_2",
    "gtex_rot_3",
    "gtex_perimeter",
    "gtex_vertex_0",
    "gtex_vertex_1",
    "gtex_vertex_2",
];

/// A named per-splat scalar column that gtex carries through but does not interpret
/// (e.g. the reference code's `latent_0..7`).
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    pub name: String,
    pub values: Vec<f32>,
}

/// A set of 3D Gaussians.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Splats {
    /// Means, in the file's own frame and units.
    pub positions: Vec<Vec3>,
    /// Linear scales (standard deviations along the rotated axes); non-negative. f64 for the
    /// same reason as `opacities`.
    pub scales: Vec<DVec3>,
    /// Unit rotations.
    pub rotations: Vec<Quat>,
    /// Linear opacities in [0, 1]. f64 so that file logits survive a round trip to the bit
    /// (see [`crate::core::convention`]); cast to f32 where it is used.
    pub opacities: Vec<f64>,
    /// Colour.
    pub sh: Sh,
    /// Per-splat normals where the file has them (INRIA PLY `nx, ny, nz`, usually zero).
    pub normals: Option<Vec<Vec3>>,
    /// Further float columns from the file, kept in file order.
    pub extra: Vec<Column>,
}

/// A Gaussian's 3-D covariance Σ = R S Sᵀ Rᵀ (R from the unit rotation, S = diag(scale)), in f64.
pub fn covariance(rotation: Quat, scale: DVec3) -> glam::DMat3 {
    let m = glam::DMat3::from_quat(rotation.as_dquat()) * glam::DMat3::from_diagonal(scale);
    m * m.transpose()
}

/// Rotation and scales of a covariance (scales = √eigenvalues, a proper rotation): the inverse of
/// [`covariance`].
pub fn decompose_covariance(c: glam::DMat3) -> (Quat, DVec3) {
    let a = nalgebra::Matrix3::from_fn(|r, k| c.col(k)[r]);
    let e = nalgebra::SymmetricEigen::new(a);
    let col = |k: usize| DVec3::new(e.eigenvectors[(0, k)], e.eigenvectors[(1, k)], e.eigenvectors[(2, k)]);
    let (x, y) = (col(0), col(1));
    let z = x.cross(y);
    let r = glam::DMat3::from_cols(x, y, z);
    let s = DVec3::new(e.eigenvalues[0].max(0.0).sqrt(), e.eigenvalues[1].max(0.0).sqrt(), e.eigenvalues[2].max(0.0).sqrt());
    (glam::DQuat::from_mat3(&r).normalize().as_quat(), s)
}

/// Summary statistics, as printed by `gtex info`.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SplatStats {
    pub count: usize,
    pub sh_degree: u8,
    pub bbox_min: [f32; 3],
    pub bbox_max: [f32; 3],
    pub opacity_min: f32,
    pub opacity_max: f32,
    pub opacity_mean: f32,
    /// Smallest and largest linear scale over all three axes.
    pub scale_min: f32,
    pub scale_max: f32,
    /// Median of each splat's largest scale.
    pub scale_median: f32,
    pub extra_columns: Vec<String>,
}

impl Splats {
    /// Number of splats.
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Empty set with room for `n` splats of SH `degree`.
    pub fn with_capacity(n: usize, degree: u8) -> Splats {
        Splats {
            positions: Vec::with_capacity(n),
            scales: Vec::with_capacity(n),
            rotations: Vec::with_capacity(n),
            opacities: Vec::with_capacity(n),
            sh: Sh { degree, coeffs: Vec::with_capacity(n * crate::core::convention::sh_coeffs(degree)) },
            normals: None,
            extra: Vec::new(),
        }
    }

    /// The extra column called `name`, if present.
    pub fn column(&self, name: &str) -> Option<&[f32]> {
        self.extra.iter().find(|c| c.name == name).map(|c| c.values.as_slice())
    }

    /// The splats at `idx`, in that order (every column, extras included).
    pub fn select(&self, idx: &[usize]) -> Splats {
        let per = self.sh.per_splat();
        let mut o = Splats::with_capacity(idx.len(), self.sh.degree);
        for &i in idx {
            o.positions.push(self.positions[i]);
            o.scales.push(self.scales[i]);
            o.rotations.push(self.rotations[i]);
            o.opacities.push(self.opacities[i]);
            o.sh.coeffs.extend_from_slice(&self.sh.coeffs[i * per..(i + 1) * per]);
        }
        o.normals = self.normals.as_ref().map(|n| idx.iter().map(|&i| n[i]).collect());
        o.extra = self.extra.iter().map(|c| Column { name: c.name.clone(), values: idx.iter().map(|&i| c.values[i]).collect() }).collect();
        o
    }

    /// Appends `other`'s splats (positions, scales, rotations, opacities, SH; both must have
    /// the same SH degree). Normals and extra columns are kept only where both sets have them.
    pub fn append(&mut self, other: &Splats) {
        debug_assert_eq!(self.sh.degree, other.sh.degree);
        self.positions.extend_from_slice(&other.positions);
        self.scales.extend_from_slice(&other.scales);
        self.rotations.extend_from_slice(&other.rotations);
        self.opacities.extend_from_slice(&other.opacities);
        self.sh.coeffs.extend_from_slice(&other.sh.coeffs);
        self.normals = match (self.normals.take(), &other.normals) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(b);
                Some(a)
            }
            _ => None,
        };
        let extra = std::mem::take(&mut self.extra);
        self.extra = extra
            .into_iter()
            .filter_map(|mut c| {
                let b = other.extra.iter().find(|o| o.name == c.name)?;
                c.values.extend_from_slice(&b.values);
                Some(c)
            })
            .collect();
    }

    /// At most `max` splats: a deterministic, evenly spaced subset (splat ⌊k·n/max⌋ for
    /// k = 0..max), in order; all of them when there are no more than `max`.
    pub fn subsample(self, max: usize) -> Splats {
        let n = self.len();
        if max >= n {
            return self;
        }
        let idx: Vec<usize> = (0..max).map(|k| ((k as u128 * n as u128) / max as u128) as usize).collect();
        self.select(&idx)
    }

    /// Checks the invariants every stage relies on; returns a description of the first
    /// violation (with the splat index) if any.
    pub fn check(&self) -> Result<(), InvariantError> {
        Self::check_inner(self).map_err(InvariantError)
    }

    // (the checks themselves, with plain messages)
    fn check_inner(&self) -> Result<(), String> {
        let n = self.len();
        if self.scales.len() != n || self.rotations.len() != n || self.opacities.len() != n {
            return Err("column lengths differ".into());
        }
        if self.sh.coeffs.len() != n * self.sh.per_splat() {
            return Err("SH coefficient count does not match the splat count".into());
        }
        if self.normals.as_ref().is_some_and(|v| v.len() != n) || self.extra.iter().any(|c| c.values.len() != n) {
            return Err("extra column length differs".into());
        }
        for i in 0..n {
            if !self.positions[i].is_finite() {
                return Err(format!("splat {i}: non-finite position"));
            }
            let s = self.scales[i];
            if !s.is_finite() || s.min_element() < 0.0 {
                return Err(format!("splat {i}: scale {s} is not finite and non-negative"));
            }
            let q = self.rotations[i];
            if !q.is_finite() || (q.length_squared() - 1.0).abs() > 1e-4 {
                return Err(format!("splat {i}: rotation {q} is not a unit quaternion"));
            }
            let o = self.opacities[i];
            if !(0.0..=1.0).contains(&o) {
                return Err(format!("splat {i}: opacity {o} outside [0, 1]"));
            }
        }
        if let Some(k) = self.sh.coeffs.iter().position(|c| !c.iter().all(|v| v.is_finite())) {
            return Err(format!("splat {}: non-finite SH coefficient", k / self.sh.per_splat()));
        }
        Ok(())
    }

    /// Summary statistics for `gtex info`.
    pub fn stats(&self) -> SplatStats {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for p in &self.positions {
            lo = lo.min(*p);
            hi = hi.max(*p);
        }
        let (mut omin, mut omax, mut osum) = (f32::INFINITY, f32::NEG_INFINITY, 0.0f64);
        for &o in &self.opacities {
            omin = omin.min(o as f32);
            omax = omax.max(o as f32);
            osum += o;
        }
        let (mut smin, mut smax) = (f32::INFINITY, f32::NEG_INFINITY);
        let mut largest: Vec<f32> = Vec::with_capacity(self.len());
        for s in self.scales.iter().map(|s| s.as_vec3()) {
            smin = smin.min(s.min_element());
            smax = smax.max(s.max_element());
            largest.push(s.max_element());
        }
        largest.sort_by(f32::total_cmp);
        let n = self.len();
        let finite_or_zero = |v: f32| if v.is_finite() { v } else { 0.0 };
        SplatStats {
            count: n,
            sh_degree: self.sh.degree,
            bbox_min: lo.to_array().map(finite_or_zero),
            bbox_max: hi.to_array().map(finite_or_zero),
            opacity_min: finite_or_zero(omin),
            opacity_max: finite_or_zero(omax),
            opacity_mean: if n > 0 { (osum / n as f64) as f32 } else { 0.0 },
            scale_min: finite_or_zero(smin),
            scale_max: finite_or_zero(smax),
            scale_median: largest.get(n / 2).copied().unwrap_or(0.0),
            extra_columns: self.extra.iter().map(|c| c.name.clone()).collect(),
        }
    }
}

impl std::fmt::Display for ShPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ShPolicy::Keep => f.write_str("keep"),
            ShPolicy::Auto => f.write_str("auto"),
            ShPolicy::Exactly(d) => write!(f, "{d}"),
        }
    }
}
