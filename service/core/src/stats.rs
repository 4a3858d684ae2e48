//! The statistics every stage shares: medians, the MAD's normal-consistency factor, and the
//! empirical-Bayes update of the outlier hyper-prior with its special functions (digamma,
//! trigamma, the 1-D Newton solve of `ln a - psi(a) = rhs`, the Gamma maximum-likelihood shape
//! equation, and the update itself). Written once here, used by the core, the baselines and the
//! benchmark.

/// Multiplies a median absolute deviation into a standard deviation for normal data
/// (1 / Phi^-1(3/4)).
pub const MAD_TO_SIGMA: f64 = 1.4826;

/// Multiplies a mean absolute deviation into a standard deviation for normal data
/// (sqrt(pi / 2)).
pub const MEAN_ABS_TO_SIGMA: f64 = 1.2533;

/// The standard normal's two-sided 95 % quantile: a 95 % interval is this many standard
/// deviations each side.
pub const Z95: f64 = 1.96;

/// The median of a chi-square variable of one degree of freedom: the median of squared normal
/// residuals over this is their variance.
pub const MEDIAN_CHI2_1: f64 = 0.454_936_423_119_572_8;

/// The median of `v`, the mean of the two middle values for an even length (reorders `v`);
/// 0 for an empty slice.
pub fn median_in_place(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    let odd = v.len() % 2 == 1;
    let (lo, m, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    let upper = *m;
    if odd {
        upper
    } else {
        let lower = lo.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        0.5 * (lower + upper)
    }
}

/// The element at the middle of `v` in order, the upper of the two middle ones for an even
/// length (reorders `v`); 0 for an empty slice. Cheaper than `median_in_place` and never
/// between two values, so a count or an index stays one of the data.
pub fn upper_median_in_place(v: &mut [f64]) -> f64 {
    nth_in_place(v, v.len() / 2)
}

/// The element at the middle of `v` in order, the lower of the two middle ones for an even
/// length (reorders `v`); 0 for an empty slice. A spread read from it holds while half of the
/// values are good, where the mean of the two middle ones is already half a bad one's.
pub fn lower_median_in_place(v: &mut [f64]) -> f64 {
    nth_in_place(v, v.len().saturating_sub(1) / 2)
}

/// The `k`-th smallest of `v` (reorders `v`); 0 for an empty slice.
fn nth_in_place(v: &mut [f64], k: usize) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    *v.select_nth_unstable_by(k, f64::total_cmp).1
}

/// The digamma function psi(x) for x > 0: recurrence up to x >= 12, then the asymptotic series.
pub fn digamma(mut x: f64) -> f64 {
    let mut acc = 0.0;
    while x < 12.0 {
        acc -= 1.0 / x;
        x += 1.0;
    }
    let inv = 1.0 / x;
    let inv2 = inv * inv;
    acc + x.ln()
        - 0.5 * inv
        - inv2 * (1.0 / 12.0 - inv2 * (1.0 / 120.0 - inv2 * (1.0 / 252.0 - inv2 / 240.0)))
}

/// The trigamma function psi'(x) for x > 0.
pub fn trigamma(mut x: f64) -> f64 {
    let mut acc = 0.0;
    while x < 12.0 {
        acc += 1.0 / (x * x);
        x += 1.0;
    }
    let inv = 1.0 / x;
    let inv2 = inv * inv;
    acc + inv
        + 0.5 * inv2
        + inv * inv2 * (1.0 / 6.0 - inv2 * (1.0 / 30.0 - inv2 * (1.0 / 42.0 - inv2 / 30.0)))
}

/// Solves `ln a - psi(a) = rhs` for a > 0 by Newton's method in `ln a` (monotone, so it
/// converges from the standard approximation `a ~ 1 / (2 rhs)`). Returns `None` if `rhs` is not
/// positive and finite (all precisions equal: no information about the shape).
pub fn gamma_shape_mle(rhs: f64) -> Option<f64> {
    if !(rhs.is_finite() && rhs > 0.0) {
        return None;
    }
    // Minka's closed-form starting point, accurate to a few per cent.
    let mut a = (3.0 - rhs + ((rhs - 3.0).powi(2) + 24.0 * rhs).sqrt()) / (12.0 * rhs);
    for _ in 0..50 {
        let f = a.ln() - digamma(a) - rhs;
        let df = 1.0 / a - trigamma(a);
        // Newton on ln a: d f / d ln a = a f'(a).
        let step = f / (a * df);
        let next = a * (-step).exp().clamp(0.1, 10.0);
        let done = (next - a).abs() <= 1e-12 * a;
        a = next;
        if done {
            break;
        }
    }
    (a.is_finite() && a > 0.0).then_some(a)
}

/// The empirical-Bayes update of a Gamma prior `Ga(a, b)` on `n` precisions from their
/// posteriors `Ga(a_n, b_k)`, all of shape `a_n`: the `(a, b)` that maximise the expected
/// log-likelihood, `b = a / mean(γ)` and `ln a - ψ(a) = ln(mean γ) - mean(E ln γ)`, where
/// `γ_k = a_n / b_k` is a posterior mean, `E ln γ_k = ψ(a_n) - ln b_k`; `sum_gamma` is the sum
/// of the `γ_k`, `sum_ln_rate` that of the `ln b_k`. `None` (keep the prior) for no precision,
/// for a shape equation whose right-hand side is not positive and finite (`gamma_shape_mle`),
/// or for a pair not finite and positive.
pub fn gamma_prior_update(
    a_n: f64,
    n: usize,
    sum_gamma: f64,
    sum_ln_rate: f64,
) -> Option<(f64, f64)> {
    if n == 0 {
        return None;
    }
    let mean_g = sum_gamma / n as f64;
    let mean_ln_g = digamma(a_n) - sum_ln_rate / n as f64;
    let a = gamma_shape_mle(mean_g.ln() - mean_ln_g)?;
    let b = a / mean_g;
    (a.is_finite() && b.is_finite() && b > 0.0).then_some((a, b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};
    use rand_distr::{Distribution, Gamma};

    #[test]
    fn the_gamma_prior_update_recovers_the_shape_and_rate_of_its_precisions() {
        // Precisions drawn from Ga(3, rate 2) and known almost exactly (a posterior shape so
        // large that E ln γ = ln γ to 1e-9): the update finds the prior they came from.
        let (shape, rate, a_n) = (3.0, 2.0, 1e9);
        let draws = Gamma::new(shape, 1.0 / rate).unwrap();
        let mut rng = StdRng::seed_from_u64(26);
        let gammas: Vec<f64> = (0..20_000).map(|_| draws.sample(&mut rng)).collect();
        let sum_gamma: f64 = gammas.iter().sum();
        let sum_ln_rate: f64 = gammas.iter().map(|g| f64::ln(a_n) - g.ln()).sum();
        let (a, b) = gamma_prior_update(a_n, gammas.len(), sum_gamma, sum_ln_rate).unwrap();
        assert!((a - shape).abs() < 0.1, "shape {a}");
        assert!((b - rate).abs() < 0.1, "rate {b}");
        // The rate makes the prior's mean that of the precisions.
        assert!((a / b - sum_gamma / gammas.len() as f64).abs() < 1e-12);
        // No precision, precisions all zero or not finite: the prior is kept.
        let ln_rates = 4.0 * (f64::ln(a_n) - f64::ln(2.0));
        assert_eq!(gamma_prior_update(a_n, 0, 0.0, 0.0), None);
        assert_eq!(gamma_prior_update(a_n, 4, 0.0, ln_rates), None);
        assert_eq!(gamma_prior_update(a_n, 4, f64::NAN, ln_rates), None);
        // Four equal precisions of 2 leave only the posteriors' own spread: a shape near a_n.
        let (a, b) = gamma_prior_update(a_n, 4, 8.0, ln_rates).unwrap();
        assert!(a > 1e8 && (a / b - 2.0).abs() < 1e-9, "{a} {b}");
    }

    #[test]
    fn medians_of_odd_even_and_empty() {
        assert_eq!(median_in_place(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median_in_place(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median_in_place(&mut []), 0.0);
        assert_eq!(upper_median_in_place(&mut [4.0, 1.0, 3.0, 2.0]), 3.0);
        assert_eq!(upper_median_in_place(&mut [5.0]), 5.0);
        assert_eq!(upper_median_in_place(&mut []), 0.0);
        assert_eq!(lower_median_in_place(&mut [4.0, 1.0, 3.0, 2.0]), 2.0);
        assert_eq!(lower_median_in_place(&mut [5.0, 9.0, 1.0]), 5.0);
        assert_eq!(lower_median_in_place(&mut []), 0.0);
    }

    #[test]
    fn digamma_known_values() {
        let euler = 0.577_215_664_901_532_9;
        assert!((digamma(1.0) + euler).abs() < 1e-12);
        assert!((digamma(0.5) + euler + 2.0 * 2f64.ln()).abs() < 1e-12);
        assert!((digamma(10.0) - 2.251_752_589_066_721).abs() < 1e-12);
        let pi2_6 = std::f64::consts::PI.powi(2) / 6.0;
        assert!((trigamma(1.0) - pi2_6).abs() < 1e-12);
    }

    #[test]
    fn shape_mle_inverts_the_equation() {
        for a in [1e-3, 0.1, 0.7, 1.0, 3.0, 50.0, 1e4] {
            let rhs = f64::ln(a) - digamma(a);
            let got = gamma_shape_mle(rhs).unwrap();
            assert!((got - a).abs() < 1e-8 * a, "a = {a}, got {got}");
        }
        assert_eq!(gamma_shape_mle(0.0), None);
        assert_eq!(gamma_shape_mle(f64::NAN), None);
    }
}
