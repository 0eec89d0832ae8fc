//! Overlapping Allan variance of a "phase" series (cumulative angle or
//! velocity sampled every `tau0_s`), pooled over several stretches: each
//! cluster lies inside one stretch, so nothing bridges across motion.
//!
//! `AVAR(m tau0) = sum_j (x[j+2m] - 2 x[j+m] + x[j])^2 / (2 (m tau0)^2 n_terms)`
//! (IEEE Std 952 annex C, overlapping estimator). `independent_clusters`
//! counts the non-overlapping cluster differences the stretches hold; it
//! sets each point's weight in the fit (`Var(AVAR)/AVAR^2 ~ 2/that`).

/// One point of an Allan variance curve, in the series' rate unit squared.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AllanPoint {
    pub tau_s: f64,
    pub avar: f64,
    /// Non-overlapping cluster differences in the record (sum over stretches
    /// of floor(n / m) - 1).
    pub independent_clusters: f64,
}

/// Cluster sizes from 1 up to what the longest stretch allows, about 4 per
/// octave, each used only where at least `min_clusters` independent
/// differences exist.
pub fn cluster_sizes(stretch_lens: &[usize], min_clusters: f64) -> Vec<usize> {
    let longest = stretch_lens.iter().copied().max().unwrap_or(0);
    let mut out = Vec::new();
    let mut m_f = 1.0f64;
    loop {
        let m = m_f.round() as usize;
        if out.last() != Some(&m) {
            if 2 * m >= longest || independent_clusters(stretch_lens, m) < min_clusters {
                break;
            }
            out.push(m);
        }
        m_f *= 2f64.powf(0.25);
    }
    out
}

/// Non-overlapping differences of clusters of `m` samples: each stretch of
/// `n` points (n - 1 intervals) holds floor((n - 1) / m) clusters.
pub fn independent_clusters(stretch_lens: &[usize], m: usize) -> f64 {
    stretch_lens.iter().map(|&n| ((n.saturating_sub(1) / m) as f64 - 1.0).max(0.0)).sum()
}

/// The overlapping Allan variance at each cluster size `m` (in samples of
/// `tau0_s`), pooled over `stretches`.
pub fn overlapping_avar(stretches: &[&[f64]], tau0_s: f64, sizes: &[usize]) -> Vec<AllanPoint> {
    let lens: Vec<usize> = stretches.iter().map(|s| s.len()).collect();
    sizes
        .iter()
        .filter_map(|&m| {
            let mut sum = 0.0;
            let mut terms = 0usize;
            for x in stretches {
                if x.len() <= 2 * m {
                    continue;
                }
                for j in 0..x.len() - 2 * m {
                    let d = x[j + 2 * m] - 2.0 * x[j + m] + x[j];
                    sum += d * d;
                }
                terms += x.len() - 2 * m;
            }
            if terms == 0 {
                return None;
            }
            let tau_s = m as f64 * tau0_s;
            Some(AllanPoint {
                tau_s,
                avar: sum / (2.0 * tau_s * tau_s * terms as f64),
                independent_clusters: independent_clusters(&lens, m),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn gauss(rng: &mut ChaCha8Rng) -> f64 {
        // Box-Muller: no extra dependency in the library's dev tree.
        let (u1, u2): (f64, f64) = (rng.random_range(1e-300..1.0), rng.random());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    #[test]
    fn white_rate_noise_has_allan_variance_n2_over_tau() {
        // Phase = random walk with diffusion N^2: AVAR = N^2 / tau.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (tau0, n2): (f64, f64) = (0.1, 4.0);
        let mut x = vec![0.0];
        for _ in 0..200_000 {
            let last = *x.last().unwrap();
            x.push(last + (n2 * tau0).sqrt() * gauss(&mut rng));
        }
        let pts = overlapping_avar(&[&x], tau0, &[1, 10, 100]);
        for p in pts {
            let expect = n2 / p.tau_s;
            let rel = 3.0 * (2.0 / p.independent_clusters).sqrt();
            assert!((p.avar / expect - 1.0).abs() < rel, "tau {}: {} vs {}", p.tau_s, p.avar, expect);
        }
    }

    #[test]
    fn clusters_never_span_two_stretches() {
        // Two stretches with a large jump between them: joined, the jump would
        // dominate; pooled, it is never seen.
        let a: Vec<f64> = (0..100).map(|i| i as f64).collect();
        let b: Vec<f64> = (0..100).map(|i| 1e6 + 2.0 * i as f64).collect();
        let pts = overlapping_avar(&[&a, &b], 1.0, &[1, 5]);
        for p in &pts {
            assert_eq!(p.avar, 0.0, "a constant rate per stretch has no Allan variance");
        }
        assert_eq!(independent_clusters(&[100, 100], 5), 2.0 * (99 / 5 - 1) as f64);
    }

    #[test]
    fn cluster_sizes_stop_where_clusters_run_out() {
        let sizes = cluster_sizes(&[1801], 3.0);
        assert_eq!(sizes[0], 1);
        let last = *sizes.last().unwrap();
        assert!(independent_clusters(&[1801], last) >= 3.0);
        assert!(sizes.windows(2).all(|w| w[1] > w[0]));
        assert!((300..=450).contains(&last), "{last}");
    }
}
