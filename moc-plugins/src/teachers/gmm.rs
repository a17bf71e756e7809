//! Full-covariance Gaussian mixtures fitted by EM, with AIC/BIC model selection (for ALP-GMM).
//!
//! Written here rather than taken from `linfa-clustering`: that crate would bring linfa,
//! linfa-linalg, linfa-nn and a second ndarray major version into a build that already compiles
//! burn, while ALP-GMM only needs EM on a few hundred points of dimension < ~12, plus the total
//! log-likelihood for AIC/BIC. So this is a small, dependency-free f64 EM in the manner of
//! scikit-learn's `GaussianMixture(covariance_type="full")`: k-means++ seeding and Lloyd
//! iterations for the initial responsibilities, `reg_covar` (1e-6) added to every covariance
//! diagonal, Cholesky factors for the densities, stop when the mean log-likelihood gains less
//! than `tol` (1e-3) or after `max_iter` (100) iterations.

// Index loops over matrix rows/columns read closer to the maths here.
#![allow(clippy::needless_range_loop)]

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::std_normal;

/// EM settings (scikit-learn's defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmOptions {
    /// Maximum EM iterations (100).
    pub max_iter: usize,
    /// Convergence threshold on the gain in mean log-likelihood (1e-3).
    pub tol: f64,
    /// Added to each covariance diagonal (1e-6).
    pub reg_covar: f64,
}

impl Default for EmOptions {
    fn default() -> Self {
        Self {
            max_iter: 100,
            tol: 1e-3,
            reg_covar: 1e-6,
        }
    }
}

impl EmOptions {
    /// Range checks (`teacher` names the teacher in the error): at least one iteration, a
    /// positive tolerance, a non-negative regulariser.
    pub fn validate(&self, teacher: &str) -> moc_api::Result<()> {
        let bad = |field: &str, want: &str, got: String| {
            Err(moc_api::MocError::invalid(format!(
                "teacher `{teacher}`: em.{field} = {got} must be {want}"
            )))
        };
        if self.max_iter == 0 {
            return bad("max_iter", "at least 1", self.max_iter.to_string());
        }
        if !(self.tol.is_finite() && self.tol > 0.0) {
            return bad("tol", "positive", self.tol.to_string());
        }
        if !(self.reg_covar.is_finite() && self.reg_covar >= 0.0) {
            return bad("reg_covar", "non-negative", self.reg_covar.to_string());
        }
        Ok(())
    }
}

/// Model-selection criterion.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Criterion {
    /// Akaike: `-2 ln L + 2 p` (TeachMyAgent's default).
    #[default]
    Aic,
    /// Bayesian: `-2 ln L + p ln n`.
    Bic,
}

/// A fitted mixture: weights, means, covariances and their lower Cholesky factors (row-major).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Gmm {
    /// Dimension.
    pub dim: usize,
    /// Mixture weights (sum to 1).
    pub weights: Vec<f64>,
    /// Component means.
    pub means: Vec<Vec<f64>>,
    /// Component covariances, `dim x dim` row-major.
    pub covariances: Vec<Vec<f64>>,
    /// Lower Cholesky factors of the covariances, `dim x dim` row-major.
    pub cholesky: Vec<Vec<f64>>,
    /// Mean log-likelihood of the training data.
    pub mean_log_likelihood: f64,
    /// Number of training points.
    pub n: usize,
}

/// Lower Cholesky factor of a symmetric `d x d` matrix; `None` if not positive definite.
pub fn cholesky(a: &[f64], d: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..=i {
            let mut s = a[i * d + j];
            for k in 0..j {
                s -= l[i * d + k] * l[j * d + k];
            }
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i * d + i] = s.sqrt();
            } else {
                l[i * d + j] = s / l[j * d + j];
            }
        }
    }
    Some(l)
}

impl Gmm {
    /// Number of components.
    pub fn k(&self) -> usize {
        self.weights.len()
    }

    /// Free parameters: means, full covariances and weights.
    pub fn n_parameters(&self) -> usize {
        let (k, d) = (self.k(), self.dim);
        k * d + k * d * (d + 1) / 2 + k - 1
    }

    /// Akaike information criterion on the training data.
    pub fn aic(&self) -> f64 {
        -2.0 * self.mean_log_likelihood * self.n as f64 + 2.0 * self.n_parameters() as f64
    }

    /// Bayesian information criterion on the training data.
    pub fn bic(&self) -> f64 {
        -2.0 * self.mean_log_likelihood * self.n as f64
            + self.n_parameters() as f64 * (self.n as f64).ln()
    }

    /// The value of `criterion` (lower is better).
    pub fn score(&self, criterion: Criterion) -> f64 {
        match criterion {
            Criterion::Aic => self.aic(),
            Criterion::Bic => self.bic(),
        }
    }

    /// `ln N(x | mean_j, cov_j)` for every component into `out`.
    fn log_gaussians(&self, x: &[f64], out: &mut [f64], buf: &mut [f64]) {
        let d = self.dim;
        let c = d as f64 * (std::f64::consts::TAU).ln();
        for j in 0..self.k() {
            let (m, l) = (&self.means[j], &self.cholesky[j]);
            // Solve L y = x - m by forward substitution.
            let mut q = 0.0;
            let mut log_det = 0.0;
            for i in 0..d {
                let mut s = x[i] - m[i];
                for k in 0..i {
                    s -= l[i * d + k] * buf[k];
                }
                let y = s / l[i * d + i];
                buf[i] = y;
                q += y * y;
                log_det += l[i * d + i].ln();
            }
            out[j] = -0.5 * (c + q) - log_det;
        }
    }

    /// Draws one point from component `j`.
    pub fn sample_component(&self, j: usize, rng: &mut impl Rng) -> Vec<f64> {
        let d = self.dim;
        let z: Vec<f64> = (0..d).map(|_| std_normal(rng)).collect();
        let l = &self.cholesky[j];
        (0..d)
            .map(|i| self.means[j][i] + (0..=i).map(|k| l[i * d + k] * z[k]).sum::<f64>())
            .collect()
    }

    /// The M-step: weights, means and covariances from responsibilities `resp` (`n x k`).
    /// `None` when a covariance is not positive definite even after regularisation.
    fn from_responsibilities(data: &[Vec<f64>], resp: &[f64], k: usize, reg: f64) -> Option<Gmm> {
        let (n, d) = (data.len(), data[0].len());
        let mut weights = vec![0.0; k];
        let mut means = vec![vec![0.0; d]; k];
        let mut covariances = vec![vec![0.0; d * d]; k];
        let mut cholesky = Vec::with_capacity(k);
        for j in 0..k {
            let nk: f64 = (0..n).map(|i| resp[i * k + j]).sum::<f64>() + 10.0 * f64::EPSILON;
            weights[j] = nk / n as f64;
            for (i, x) in data.iter().enumerate() {
                let r = resp[i * k + j];
                for (m, v) in means[j].iter_mut().zip(x) {
                    *m += r * v;
                }
            }
            means[j].iter_mut().for_each(|m| *m /= nk);
            let cov = &mut covariances[j];
            let mut diff = vec![0.0; d];
            for (i, x) in data.iter().enumerate() {
                let r = resp[i * k + j];
                if r == 0.0 {
                    continue;
                }
                for a in 0..d {
                    diff[a] = x[a] - means[j][a];
                }
                for a in 0..d {
                    let ra = r * diff[a];
                    for b in 0..=a {
                        cov[a * d + b] += ra * diff[b];
                    }
                }
            }
            for a in 0..d {
                for b in 0..=a {
                    let v = cov[a * d + b] / nk;
                    cov[a * d + b] = v;
                    cov[b * d + a] = v;
                }
                cov[a * d + a] += reg;
            }
            cholesky.push(cholesky_factor(cov, d)?);
        }
        Some(Gmm {
            dim: d,
            weights,
            means,
            covariances,
            cholesky,
            mean_log_likelihood: f64::NEG_INFINITY,
            n,
        })
    }

    /// The E-step: responsibilities into `resp`, returns the mean log-likelihood.
    fn e_step(&self, data: &[Vec<f64>], resp: &mut [f64]) -> f64 {
        let k = self.k();
        let mut lg = vec![0.0; k];
        let mut buf = vec![0.0; self.dim];
        let log_w: Vec<f64> = self.weights.iter().map(|w| w.ln()).collect();
        let mut total = 0.0;
        for (i, x) in data.iter().enumerate() {
            self.log_gaussians(x, &mut lg, &mut buf);
            let mut mx = f64::NEG_INFINITY;
            for j in 0..k {
                lg[j] += log_w[j];
                mx = mx.max(lg[j]);
            }
            let s: f64 = lg.iter().map(|v| (v - mx).exp()).sum();
            let lse = mx + s.ln();
            total += lse;
            for j in 0..k {
                resp[i * k + j] = (lg[j] - lse).exp();
            }
        }
        total / data.len() as f64
    }
}

/// Cholesky of a covariance; a stiffer ridge is tried if rounding made it indefinite.
fn cholesky_factor(cov: &mut [f64], d: usize) -> Option<Vec<f64>> {
    let mut extra = 0.0;
    for _ in 0..6 {
        if let Some(l) = cholesky(cov, d) {
            return Some(l);
        }
        let add = if extra == 0.0 { 1e-9 } else { extra * 9.0 };
        for a in 0..d {
            cov[a * d + a] += add;
        }
        extra += add;
    }
    None
}

fn sq_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Hard k-means responsibilities: k-means++ seeding, then up to 100 Lloyd iterations.
fn kmeans_responsibilities(data: &[Vec<f64>], k: usize, rng: &mut impl Rng) -> Vec<f64> {
    let n = data.len();
    let mut centres: Vec<Vec<f64>> = vec![data[rng.random_range(0..n)].clone()];
    let mut d2: Vec<f64> = data.iter().map(|x| sq_dist(x, &centres[0])).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        let idx = if total > 0.0 {
            let mut u = rng.random::<f64>() * total;
            let mut pick = n - 1;
            for (i, v) in d2.iter().enumerate() {
                if u < *v {
                    pick = i;
                    break;
                }
                u -= v;
            }
            pick
        } else {
            rng.random_range(0..n)
        };
        centres.push(data[idx].clone());
        let c = centres.last().expect("just pushed");
        for (v, x) in d2.iter_mut().zip(data) {
            *v = v.min(sq_dist(x, c));
        }
    }
    let mut labels = vec![usize::MAX; n];
    for _ in 0..100 {
        let mut changed = false;
        for (i, x) in data.iter().enumerate() {
            let best = (0..k)
                .min_by(|a, b| sq_dist(x, &centres[*a]).total_cmp(&sq_dist(x, &centres[*b])))
                .expect("k > 0");
            if labels[i] != best {
                labels[i] = best;
                changed = true;
            }
        }
        if !changed {
            break;
        }
        let d = data[0].len();
        let mut sums = vec![vec![0.0; d]; k];
        let mut counts = vec![0usize; k];
        for (x, l) in data.iter().zip(&labels) {
            counts[*l] += 1;
            for (s, v) in sums[*l].iter_mut().zip(x) {
                *s += v;
            }
        }
        for j in 0..k {
            if counts[j] > 0 {
                centres[j] = sums[j].iter().map(|s| s / counts[j] as f64).collect();
            }
        }
    }
    let mut resp = vec![0.0; n * k];
    for (i, l) in labels.iter().enumerate() {
        resp[i * k + l] = 1.0;
    }
    resp
}

/// Fits a `k`-component full-covariance mixture to `data` (rows of equal length) by EM.
/// `None` when `data` has fewer than `k` points or a covariance cannot be factorised.
pub fn fit(data: &[Vec<f64>], k: usize, options: &EmOptions, rng: &mut impl Rng) -> Option<Gmm> {
    if k == 0 || data.len() < k || data[0].is_empty() {
        return None;
    }
    let mut resp = kmeans_responsibilities(data, k, rng);
    let mut gmm = Gmm::from_responsibilities(data, &resp, k, options.reg_covar)?;
    let mut prev = f64::NEG_INFINITY;
    for _ in 0..options.max_iter.max(1) {
        let ll = gmm.e_step(data, &mut resp);
        gmm.mean_log_likelihood = ll;
        if (ll - prev).abs() < options.tol {
            break;
        }
        prev = ll;
        gmm = Gmm::from_responsibilities(data, &resp, k, options.reg_covar)?;
    }
    // The score of the final parameters.
    let mut scratch = vec![0.0; data.len() * k];
    gmm.mean_log_likelihood = gmm.e_step(data, &mut scratch);
    gmm.mean_log_likelihood.is_finite().then_some(gmm)
}

/// Fits every `k` in `ks` and keeps the lowest `criterion`; also returns `(k, score)` of each
/// successful fit. `None` when no fit succeeded.
pub fn fit_best(
    data: &[Vec<f64>],
    ks: std::ops::RangeInclusive<usize>,
    criterion: Criterion,
    options: &EmOptions,
    rng: &mut impl Rng,
) -> Option<(Gmm, Vec<(usize, f64)>)> {
    let mut best: Option<(Gmm, f64)> = None;
    let mut scores = vec![];
    for k in ks {
        let Some(g) = fit(data, k, options, rng) else {
            continue;
        };
        let s = g.score(criterion);
        scores.push((k, s));
        if best.as_ref().is_none_or(|(_, b)| s < *b) {
            best = Some((g, s));
        }
    }
    best.map(|(g, _)| (g, scores))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn cholesky_reconstructs() {
        let a = [4.0, 2.0, 2.0, 3.0];
        let l = cholesky(&a, 2).unwrap();
        assert!((l[0] * l[0] - 4.0).abs() < 1e-12);
        assert!((l[2] * l[0] - 2.0).abs() < 1e-12);
        assert!((l[2] * l[2] + l[3] * l[3] - 3.0).abs() < 1e-12);
        assert!(cholesky(&[1.0, 2.0, 2.0, 1.0], 2).is_none());
    }

    #[test]
    fn single_gaussian_recovers_moments() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let data: Vec<Vec<f64>> = (0..2000)
            .map(|_| {
                vec![
                    1.0 + 0.5 * std_normal(&mut rng),
                    -2.0 + 0.1 * std_normal(&mut rng),
                ]
            })
            .collect();
        let g = fit(&data, 1, &EmOptions::default(), &mut rng).unwrap();
        assert!((g.means[0][0] - 1.0).abs() < 0.05, "{:?}", g.means);
        assert!(
            (g.covariances[0][0] - 0.25).abs() < 0.03,
            "{:?}",
            g.covariances
        );
        assert!(
            (g.covariances[0][3] - 0.01).abs() < 0.002,
            "{:?}",
            g.covariances
        );
    }
}
