//! Summary statistics for evaluation tables: the mean with a 95% confidence interval from
//! Student's t (the normal's 1.96 from 30 samples on).

use serde::Serialize;

/// Two-sided 97.5% quantiles of Student's t for 1..=30 degrees of freedom.
const T975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131, 2.120,
    2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042,
];

/// A sample mean and the half width of its 95% confidence interval (NaN for fewer than two
/// values; the mean is NaN for none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MeanCi {
    pub mean: f64,
    pub ci95: f64,
    pub n: usize,
}

impl MeanCi {
    pub fn of(values: &[f64]) -> Self {
        let n = values.len();
        if n == 0 {
            return Self { mean: f64::NAN, ci95: f64::NAN, n };
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        if n < 2 {
            return Self { mean, ci95: f64::NAN, n };
        }
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let t = T975.get(n - 2).copied().unwrap_or(1.96);
        Self { mean, ci95: t * (var / n as f64).sqrt(), n }
    }
}

impl std::fmt::Display for MeanCi {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = f.precision().unwrap_or(2);
        if self.mean.is_nan() {
            write!(f, "-")
        } else if self.ci95.is_nan() {
            write!(f, "{:.p$}", self.mean)
        } else {
            write!(f, "{:.p$} ± {:.p$}", self.mean, self.ci95)
        }
    }
}

/// The Jensen-Shannon divergence between two distributions over the same outcomes, in bits
/// (0 for equal distributions, 1 for disjoint ones). Each is normalised by its sum first.
pub fn js_divergence_bits(p: &[f64], q: &[f64]) -> f64 {
    assert_eq!(p.len(), q.len(), "distributions over different outcomes");
    let (sp, sq) = (p.iter().sum::<f64>(), q.iter().sum::<f64>());
    let kl_to_mid = |a: f64, m: f64| if a > 0.0 { a * (a / m).log2() } else { 0.0 };
    p.iter()
        .zip(q)
        .map(|(&x, &y)| {
            let (x, y) = (x / sp, y / sq);
            let m = 0.5 * (x + y);
            0.5 * (kl_to_mid(x, m) + kl_to_mid(y, m))
        })
        .sum()
}

/// The mutual information, in bits, between the row and the column of a table of counts
/// (`counts[r][c]`): 0 when the columns' mix is the same in every row.
pub fn mutual_information_bits(counts: &[Vec<f64>]) -> f64 {
    let total: f64 = counts.iter().flatten().sum();
    if total <= 0.0 {
        return 0.0;
    }
    let cols = counts.first().map_or(0, Vec::len);
    let col_p: Vec<f64> = (0..cols).map(|c| counts.iter().map(|r| r[c]).sum::<f64>() / total).collect();
    let mut mi = 0.0;
    for row in counts {
        let row_p = row.iter().sum::<f64>() / total;
        for (c, &n) in row.iter().enumerate() {
            if n > 0.0 {
                let p = n / total;
                mi += p * (p / (row_p * col_p[c])).log2();
            }
        }
    }
    // Rounding can leave an exactly independent table a hair below 0.
    mi.max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn divergence_and_information_by_hand() {
        assert_eq!(js_divergence_bits(&[0.2, 0.8], &[2.0, 8.0]), 0.0);
        assert!((js_divergence_bits(&[1.0, 0.0], &[0.0, 3.0]) - 1.0).abs() < 1e-12);
        // P = (1, 0), Q = (1/2, 1/2), M = (3/4, 1/4): (log2(4/3) + (log2(2/3) + 1) / 2) / 2.
        let by_hand = 0.5 * ((4.0f64 / 3.0).log2() + 0.5 * ((2.0f64 / 3.0).log2() + 1.0));
        assert!((js_divergence_bits(&[1.0, 0.0], &[0.5, 0.5]) - by_hand).abs() < 1e-12);
        assert!((js_divergence_bits(&[0.5, 0.5], &[1.0, 0.0]) - by_hand).abs() < 1e-12, "symmetric");
        // Independent rows and columns: 0; a diagonal of two equal rows: 1 bit.
        assert!(mutual_information_bits(&[vec![1.0, 3.0], vec![2.0, 6.0]]).abs() < 1e-12);
        assert!((mutual_information_bits(&[vec![5.0, 0.0], vec![0.0, 5.0]]) - 1.0).abs() < 1e-12);
        // [[1, 1], [0, 2]] of 4: p(row) = (1/2, 1/2), p(column) = (1/4, 3/4), the definition term by term.
        let mi =
            0.25 * (0.25f64 / 0.125).log2() * 1.0 + 0.25 * (0.25f64 / 0.375).log2() + 0.5 * (0.5f64 / 0.375).log2();
        assert!((mutual_information_bits(&[vec![1.0, 1.0], vec![0.0, 2.0]]) - mi).abs() < 1e-12);
    }

    #[test]
    fn mean_and_interval_by_hand() {
        // Mean 2, sample variance 1, n 3: half width t(2) * sqrt(1/3) = 4.303 * 0.57735.
        let m = MeanCi::of(&[1.0, 2.0, 3.0]);
        assert_eq!(m.mean, 2.0);
        assert!((m.ci95 - 4.303 * (1.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!(MeanCi::of(&[5.0]).ci95.is_nan());
        assert!(MeanCi::of(&[]).mean.is_nan());
        // Large samples use 1.96.
        let v: Vec<f64> = (0..100).map(|k| (k % 2) as f64).collect();
        let m = MeanCi::of(&v);
        assert!((m.ci95 - 1.96 * (0.25f64 * 100.0 / 99.0 / 100.0).sqrt()).abs() < 1e-12);
        assert_eq!(format!("{:.1}", MeanCi::of(&[1.0, 2.0, 3.0])), "2.0 ± 2.5");
        assert_eq!(format!("{:.1}", MeanCi::of(&[])), "-");
    }
}
