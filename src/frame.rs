//! The frame of a surface patch: where its plane lies and which way is up.
//!
//! Captures come in their trainer's frame (often y-down, the lawn plane x–z); a texture and the
//! `top` camera need the patch's own frame: an origin, two in-plane axes `u`, `v` and the
//! normal `n` pointing up, right-handed (u × v = n).

pub use crate::core::geometry::PatchFrame;
use crate::core::splats::Splats;
use glam::{DMat3, DVec3, Vec3};

/// How to decide which way is up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Up {
    /// Fit a plane and pick the side the structure grows towards (see [`fit`]).
    Auto,
    /// This world direction is up.
    Axis(Vec3),
}

impl std::str::FromStr for Up {
    type Err = String;
    fn from_str(s: &str) -> Result<Up, String> {
        let axis = match s.trim() {
            "auto" => return Ok(Up::Auto),
            "x" | "+x" => Vec3::X,
            "-x" => -Vec3::X,
            "y" | "+y" => Vec3::Y,
            "-y" => -Vec3::Y,
            "z" | "+z" => Vec3::Z,
            "-z" => -Vec3::Z,
            other => {
                let v: Vec<f32> = other
                    .split(',')
                    .map(|t| t.trim().parse::<f32>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| format!("'{other}' is not an up direction (auto, x, -x, y, -y, z, -z, or X,Y,Z)"))?;
                if v.len() != 3 || Vec3::from_slice(&v).length() < 1e-6 {
                    return Err(format!("'{other}' is not an up direction (auto, x, -x, y, -y, z, -z, or X,Y,Z)"));
                }
                Vec3::from_slice(&v)
            }
        };
        Ok(Up::Axis(axis.normalize()))
    }
}

fn weighted_mean_cov(p: &[DVec3], w: &[f64]) -> (DVec3, DMat3, f64) {
    let sw: f64 = w.iter().sum();
    let mean = p.iter().zip(w).fold(DVec3::ZERO, |a, (x, &wi)| a + *x * wi) / sw.max(1e-300);
    let mut c = [[0.0f64; 3]; 3];
    for (x, &wi) in p.iter().zip(w) {
        let d = *x - mean;
        let d = [d.x, d.y, d.z];
        for r in 0..3 {
            for k in 0..3 {
                c[r][k] += wi * d[r] * d[k];
            }
        }
    }
    let m = DMat3::from_cols_array_2d(&c) * (1.0 / sw.max(1e-300));
    (mean, m, sw)
}

/// Eigenvector of the smallest eigenvalue of a symmetric 3×3 matrix.
fn smallest_eigenvector(m: DMat3) -> DVec3 {
    let a = nalgebra::Matrix3::from_fn(|r, c| m.col(c)[r]);
    let e = nalgebra::SymmetricEigen::new(a);
    let k = (0..3).min_by(|&i, &j| e.eigenvalues[i].total_cmp(&e.eigenvalues[j])).unwrap_or(0);
    let v = e.eigenvectors.column(k);
    DVec3::new(v[0], v[1], v[2])
}

/// Weighted quantile `q` of `(value, weight)` pairs.
pub fn weighted_quantile(mut vw: Vec<(f64, f64)>, q: f64) -> f64 {
    vw.sort_by(|a, b| a.0.total_cmp(&b.0));
    weighted_quantile_sorted(&vw, q)
}

/// [`weighted_quantile`] of pairs already sorted by value (several quantiles of one set without
/// sorting it again).
pub fn weighted_quantile_sorted(vw: &[(f64, f64)], q: f64) -> f64 {
    let total: f64 = vw.iter().map(|x| x.1).sum();
    let mut acc = 0.0;
    for (v, w) in vw {
        acc += w;
        if acc >= q * total {
            return *v;
        }
    }
    vw.last().map(|x| x.0).unwrap_or(0.0)
}

/// Fits the patch frame of `s`.
///
/// The plane is an opacity-weighted least-squares fit (normal = eigenvector of the smallest
/// eigenvalue of the weighted covariance), refitted once without the splats farther than
/// 3 robust standard deviations (1.4826 · MAD) from it, so floaters do not tilt it.
///
/// With [`Up::Auto`] the normal's sign is chosen so that the splats near the top are the
/// *smaller* ones: the median largest scale of the highest fifth of the inliers (by height,
/// between their 2nd and 98th percentiles) is below the lowest fifth's. The cameras of a capture
/// saw the upper surface, which training resolves into fine Gaussians; what lies underneath is
/// seen rarely and ends up as fewer, larger ones. Measured on every capture in the test data
/// (lawn crops A, D, E, F, G and tiny; sunflower tiles lod2, lod4, lod5) the top fifth's median
/// is 0.34–0.82× the bottom's. (Earlier versions put the long, sparse tail of the heights
/// below; floaters above a flat lawn (E) reverse that tail, and turned it upside down.) `--up`
/// overrides. The origin is the weighted centroid of the inliers.
pub fn fit(s: &Splats, up: Up) -> PatchFrame {
    let p: Vec<DVec3> = s.positions.iter().map(|v| v.as_dvec3()).collect();
    let mut w: Vec<f64> = s.opacities.iter().map(|&o| o.max(1e-6)).collect();
    if p.is_empty() {
        return PatchFrame::from_normal(DVec3::ZERO, DVec3::Z);
    }
    let mut n = match up {
        Up::Axis(a) => a.as_dvec3().normalize(),
        Up::Auto => {
            let (mean, cov, _) = weighted_mean_cov(&p, &w);
            let n0 = smallest_eigenvector(cov);
            let h: Vec<(f64, f64)> = p.iter().zip(&w).map(|(x, &wi)| ((*x - mean).dot(n0), wi)).collect();
            let med = weighted_quantile(h.clone(), 0.5);
            let mad = weighted_quantile(h.iter().map(|(v, wi)| ((v - med).abs(), *wi)).collect(), 0.5);
            let lim = 3.0 * 1.4826 * mad.max(1e-12);
            for (wi, (hv, _)) in w.iter_mut().zip(&h) {
                if (hv - med).abs() > lim {
                    *wi = 0.0;
                }
            }
            let (_, cov, _) = weighted_mean_cov(&p, &w);
            smallest_eigenvector(cov)
        }
    };
    let (mean, _, _) = weighted_mean_cov(&p, &w);
    if up == Up::Auto {
        let mut h: Vec<(f64, f64)> = p
            .iter()
            .zip(&w)
            .zip(&s.scales)
            .filter(|((_, &wi), _)| wi > 0.0)
            .map(|((x, _), sc)| ((*x - mean).dot(n), sc.max_element()))
            .collect();
        h.sort_by(|a, b| a.0.total_cmp(&b.0));
        let k = h.len();
        let (lo, hi) = (k * 2 / 100, k * 98 / 100);
        if hi > lo + 5 {
            let band = &h[lo..hi];
            let fifth = (band.len() / 5).max(1);
            let median = |xs: &[(f64, f64)]| {
                let mut v: Vec<f64> = xs.iter().map(|x| x.1).collect();
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            };
            if median(&band[band.len() - fifth..]) > median(&band[..fifth]) {
                n = -n;
            }
        }
    }
    PatchFrame::from_normal(mean, n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_up_directions() {
        assert_eq!("auto".parse::<Up>().unwrap(), Up::Auto);
        assert_eq!("-y".parse::<Up>().unwrap(), Up::Axis(-Vec3::Y));
        assert_eq!("0,0,2".parse::<Up>().unwrap(), Up::Axis(Vec3::Z));
        assert!("sideways".parse::<Up>().is_err());
        assert!("0,0,0".parse::<Up>().is_err());
    }

    #[test]
    fn grass_sample_plane_is_xy() {
        let s = crate::samples::grass_patch(3, 400, 0.1);
        let f = fit(&s, Up::Auto);
        assert!(f.n.dot(DVec3::Z).abs() > 0.99, "{:?}", f.n);
        let f = fit(&s, Up::Axis(Vec3::Z));
        assert_eq!(f.n, DVec3::Z);
        assert!((f.u.cross(f.v) - f.n).length() < 1e-12);
    }
}
