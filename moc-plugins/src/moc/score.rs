//! The score-function term (`score_function = true`, issue 27 item 4): what generated starts
//! and goals do in the env is not differentiable, but each episode's point is a draw
//! (`exploration_noise`), so `d E[J]/d mu` has a REINFORCE estimate (Williams 1992):
//!
//! ```text
//! u_k       = clamp(mu + sigma z_k, -1, 1),  z_k ~ N(0, 1)   per coordinate, box coordinates
//!                                                            (mu = the generated point)
//! d log p(u_k)/d mu = z_k / sigma                            inside the box
//!                   = -pdf(a) / (sigma Phi(a)),  a = (-1 - mu) / sigma    clamped at -1
//!                   =  pdf(b) / (sigma (1 - Phi(b))),  b = (1 - mu) / sigma   clamped at +1
//!                                                            (the clamp's point masses:
//!                                                            E[z | clamped] / sigma, so
//!                                                            z / sigma Rao-Blackwellised;
//!                                                            both unbiased, this one with
//!                                                            less variance at the edges)
//! dJ/dmu    ~ sum_k (J_k - b) d log p(u_k)/d mu              J_k: episode k's influence on
//!                                                            J_outer (unrolled.rs), b: the
//!                                                            copy's baseline
//! ```
//! The score is computed when the point is drawn and kept with the generation ([`Draw`]) in
//! the context's coordinates (`d/dc = d/du / half_width`), so the outer step adds
//! `(J_k - b) score_k` to `dJ/dc` of the generation and the usual chain carries it to
//! `theta_h`.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::exact::f32_bits;

/// How fast a copy's baseline `b` follows its episodes' mean `J_k`:
/// `b <- b + BASELINE_RATE (mean_k J_k - b)` after each outer step (an exponential moving
/// average over about 1 / BASELINE_RATE outer episodes).
pub const BASELINE_RATE: f32 = 0.2;

/// One planned episode's draw: the context the agent got (the noisy point) and
/// `d log p / d c` of the draw in every context column (zeros outside the generated goal and
/// initial state).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Draw {
    /// The plan's context, which every row of its episode carries: how the outer step finds
    /// an episode's draw (a plan that never ran, e.g. rejected, matches no rows).
    #[serde(with = "f32_bits")]
    pub context: Vec<f32>,
    /// `d log p(u) / d c`, `context_dim` values.
    #[serde(with = "f32_bits")]
    pub score: Vec<f32>,
}

/// The standard normal density.
fn pdf(x: f64) -> f64 {
    (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// `erfc(x)` (Numerical Recipes' `erfcc`, fractional error below 1.2e-7 everywhere).
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98
                                + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

/// The standard normal CDF `Phi(x)`.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

/// A standard normal draw (Box-Muller from `rng`, as the exploration noise always drew).
pub fn standard_normal(rng: &mut impl Rng) -> f32 {
    let (a, b): (f32, f32) = (rng.random(), rng.random());
    (-2.0 * (1.0 - a).ln()).sqrt() * (std::f32::consts::TAU * b).cos()
}

/// `u = clamp(mu + sigma z, -1, 1)` for one box coordinate and `d log p(u) / d mu` (module
/// docs), `sigma > 0`.
pub fn draw(rng: &mut impl Rng, mu: f32, sigma: f32) -> (f32, f32) {
    let z = standard_normal(rng);
    let raw = mu + sigma * z;
    let u = raw.clamp(-1.0, 1.0);
    (u, score(mu, sigma, z, raw))
}

/// `d log p(u) / d mu` of a draw `raw = mu + sigma z` clamped to `[-1, 1]`.
fn score(mu: f32, sigma: f32, z: f32, raw: f32) -> f32 {
    let (mu, sigma) = (mu as f64, sigma as f64);
    let s = if raw <= -1.0 {
        // P(u = -1) = Phi(a): d log Phi(a) / d mu = -pdf(a) / (sigma Phi(a)).
        let a = (-1.0 - mu) / sigma;
        -pdf(a) / (sigma * normal_cdf(a).max(f64::MIN_POSITIVE))
    } else if raw >= 1.0 {
        // P(u = 1) = 1 - Phi(b): d log (1 - Phi(b)) / d mu = pdf(b) / (sigma (1 - Phi(b))).
        let b = (1.0 - mu) / sigma;
        pdf(b) / (sigma * normal_cdf(-b).max(f64::MIN_POSITIVE))
    } else {
        z as f64 / sigma
    };
    s as f32
}

/// The REINFORCE estimate `sum_k (J_k - baseline) score_k` of `dE[J]/d mu` (one value per
/// coordinate of the scores).
pub fn reinforce(returns: &[f32], scores: &[&[f32]], baseline: f32) -> Vec<f32> {
    let width = scores.first().map_or(0, |s| s.len());
    let mut out = vec![0.0f32; width];
    for (j, s) in returns.iter().zip(scores) {
        for (o, s) in out.iter_mut().zip(s.iter()) {
            *o += (j - baseline) * s;
        }
    }
    out
}
