//! Small statistics: mean, standard deviation, Student-t 95% intervals and Welch's t-test
//! (the t distribution from `statrs`).

use statrs::distribution::{ContinuousCDF, StudentsT};

/// Mean (NaN for no values).
pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    x.iter().sum::<f64>() / x.len() as f64
}

/// Sample variance (n - 1; NaN below two values).
pub fn variance(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return f64::NAN;
    }
    let m = mean(x);
    x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64
}

/// Sample standard deviation.
pub fn std(x: &[f64]) -> f64 {
    variance(x).sqrt()
}

/// Student's t with `df > 0` degrees of freedom.
fn students_t(df: f64) -> Option<StudentsT> {
    StudentsT::new(0.0, 1.0, df).ok()
}

/// Quantile `p` of Student's t with `df` degrees of freedom (NaN for `df <= 0`).
pub fn t_quantile(p: f64, df: f64) -> f64 {
    students_t(df).map_or(f64::NAN, |t| t.inverse_cdf(p))
}

/// Half width of the 95% confidence interval of the mean (Student t; NaN below two values).
pub fn ci95_half(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return f64::NAN;
    }
    let n = x.len() as f64;
    t_quantile(0.975, n - 1.0) * std(x) / n.sqrt()
}

/// Result of Welch's two-sample t-test.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Welch {
    /// `mean(a) - mean(b)`.
    pub difference: f64,
    /// The t statistic.
    pub t: f64,
    /// Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value.
    pub p: f64,
}

/// Welch's t-test of `a` against `b`; why not, when either has fewer than two values or neither
/// varies (the statistic is then undefined: no p-value, not p = 0).
pub fn welch(a: &[f64], b: &[f64]) -> Result<Welch, &'static str> {
    if a.len() < 2 || b.len() < 2 {
        return Err("need 2+ finished seeds each");
    }
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let (va, vb) = (variance(a) / na, variance(b) / nb);
    if !(va.is_finite() && vb.is_finite()) {
        return Err("a value is not finite");
    }
    let se2 = va + vb;
    if se2 <= 0.0 {
        return Err("no variance in either group");
    }
    let difference = mean(a) - mean(b);
    let t = difference / se2.sqrt();
    let df = se2 * se2 / (va * va / (na - 1.0) + vb * vb / (nb - 1.0));
    let dist = students_t(df).ok_or("degenerate degrees of freedom")?;
    let p = (2.0 * dist.sf(t.abs())).clamp(0.0, 1.0);
    Ok(Welch {
        difference,
        t,
        df,
        p,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn t_quantiles_match_tables() {
        assert!((t_quantile(0.975, 1.0) - 12.706).abs() < 1e-3);
        assert!((t_quantile(0.975, 2.0) - 4.303).abs() < 1e-3);
        assert!((t_quantile(0.975, 10.0) - 2.228).abs() < 1e-3);
        assert!((t_quantile(0.975, 1e6) - 1.960).abs() < 1e-3);
        // scipy.stats.t.ppf(0.975, 4) and (0.975, 2.5)
        assert!((t_quantile(0.975, 4.0) - 2.776_445_105_197_793).abs() < 1e-9);
        assert!((t_quantile(0.975, 2.5) - 3.574_654_842_003_682).abs() < 1e-9);
        assert!(t_quantile(0.975, 0.0).is_nan());
    }

    #[test]
    fn welch_matches_scipy() {
        // scipy.stats.ttest_ind(a, b, equal_var=False) (scipy 1.x):
        // t = -3.810265188326016, p = 0.005240992888765055, df = 7.933901427501885
        let a = [19.1, 20.3, 18.8, 21.0, 19.5];
        let b = [21.4, 22.0, 20.9, 23.1, 21.7];
        let w = welch(&a, &b).unwrap();
        assert!((w.difference - (mean(&a) - mean(&b))).abs() < 1e-12);
        assert!((w.t - -3.810_265_188_326_016).abs() < 1e-9, "{w:?}");
        assert!((w.df - 7.933_901_427_501_885).abs() < 1e-9, "{w:?}");
        assert!((w.p - 0.005_240_992_888_765_055).abs() < 1e-9, "{w:?}");
        // The test is symmetric in the sign of the difference.
        let back = welch(&b, &a).unwrap();
        assert_eq!(back.p, w.p);
        assert_eq!(back.t, -w.t);
        // One constant group: scipy gives t = 1.7320508, p = 0.2254033, df = 2.
        let w = welch(&[1.0, 2.0, 3.0], &[1.0, 1.0, 1.0]).unwrap();
        assert!((w.t - 1.732_050_807_568_877_4).abs() < 1e-9, "{w:?}");
        assert!((w.p - 0.225_403_330_758_516_65).abs() < 1e-9, "{w:?}");
        assert!((w.df - 2.0).abs() < 1e-12);
    }

    #[test]
    fn welch_is_undefined_without_variance_or_seeds() {
        // Both constant: no p-value at all (the old code said p = 0 for different means).
        assert_eq!(
            welch(&[1.0, 1.0], &[0.0, 0.0]),
            Err("no variance in either group")
        );
        assert_eq!(
            welch(&[0.5, 0.5, 0.5], &[0.5, 0.5]),
            Err("no variance in either group")
        );
        assert!(welch(&[1.0], &[1.0, 2.0]).is_err());
        assert!(welch(&[1.0, f64::NAN], &[1.0, 2.0]).is_err());
    }
}
