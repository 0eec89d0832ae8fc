//! Flicker (1/f) bias noise: the IEEE Std 952 "bias instability".
//!
//! A rate PSD `S(f) = B^2 / (2 pi f)` (two-sided, the convention in which
//! white rate noise `N^2` has Allan variance `N^2 / tau`) has a flat Allan
//! variance `(2 ln 2 / pi) B^2`, i.e. an Allan deviation of `0.664 B`. It is
//! realised as a sum of first-order Gauss-Markov processes with correlation
//! times spaced half a decade apart from 0.1 s to 1e5 s: a component of
//! variance `s^2` and correlation time `T` has PSD `2 s^2 T / (1 + (2 pi f T)^2)`,
//! and the log-spaced sum approaches `s^2 / (2 f ln r)` (`r` the spacing
//! ratio), so `s^2 = B^2 ln r / pi`. The Allan deviation is then within a
//! few per cent of `0.664 B` from about 1 s to 1e4 s (`flicker_allan_is_flat`).
//!
//! Each component is stepped exactly (`x <- phi x + s sqrt(1 - phi^2) n`) at a
//! twentieth of its correlation time and held between steps: cheap at 2 kHz,
//! and the hold adds nothing visible below the step rate. It draws from its
//! own generator, so turning it on changes no other random draw of the unit.

use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Correlation times of the components, s: 10^(i/2 - 1), i = 0..=12.
const COMPONENTS: usize = 13;
const STEPS_PER_CORRELATION_TIME: f64 = 20.0;

#[derive(Debug, Clone)]
struct Component {
    correlation_time_s: f64,
    sigma: f64,
    period_samples: u64,
    phi: f64,
    state: Vector3<f64>,
}

/// Three independent flicker processes (one per axis), in the unit `b` is given in.
#[derive(Debug, Clone)]
pub struct FlickerBias {
    components: Vec<Component>,
    rng: ChaCha8Rng,
    k: u64,
    sum: Vector3<f64>,
}

impl FlickerBias {
    /// `b`: the bias instability coefficient (Allan deviation floor / 0.664);
    /// `dt_s`: the sample interval; `stream`: tells the generators of two
    /// processes with the same seed apart.
    pub fn new(b: f64, dt_s: f64, seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xF11C_4E5B_1A5E_0000 ^ stream);
        let ratio_ln = 10f64.ln() / 2.0;
        let sigma = b * (ratio_ln / std::f64::consts::PI).sqrt();
        let components = (0..COMPONENTS)
            .map(|i| {
                let correlation_time_s = 10f64.powf(i as f64 / 2.0 - 1.0);
                let period_samples = ((correlation_time_s / STEPS_PER_CORRELATION_TIME / dt_s).round() as u64).max(1);
                let phi = (-(period_samples as f64) * dt_s / correlation_time_s).exp();
                let state = normal3(&mut rng) * sigma;
                Component { correlation_time_s, sigma, period_samples, phi, state }
            })
            .collect::<Vec<_>>();
        let sum = components.iter().map(|c| c.state).sum();
        Self { components, rng, k: 0, sum }
    }

    /// The bias for the next sample.
    pub fn next_bias(&mut self) -> Vector3<f64> {
        self.k += 1;
        let mut changed = false;
        for c in self.components.iter_mut() {
            if self.k.is_multiple_of(c.period_samples) {
                let q = c.sigma * (1.0 - c.phi * c.phi).sqrt();
                c.state = c.state * c.phi + normal3(&mut self.rng) * q;
                changed = true;
            }
        }
        if changed {
            self.sum = self.components.iter().map(|c| c.state).sum();
        }
        self.sum
    }

    /// The theoretical Allan variance of the realised process at `tau_s`
    /// (sum of the components' Gauss-Markov Allan variances).
    pub fn allan_variance(&self, tau_s: f64) -> f64 {
        self.components
            .iter()
            .map(|c| {
                let t = c.correlation_time_s;
                let x = tau_s / t;
                c.sigma * c.sigma / (x * x) * (2.0 * x - 3.0 + 4.0 * (-x).exp() - (-2.0 * x).exp())
            })
            .sum()
    }
}

fn normal3(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    Vector3::new(rng.sample(StandardNormal), rng.sample(StandardNormal), rng.sample(StandardNormal))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flicker_allan_is_flat() {
        let f = FlickerBias::new(1.0, 5e-4, 1, 0);
        for tau in [1.0, 3.0, 10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0, 10000.0] {
            let adev = f.allan_variance(tau).sqrt();
            assert!((adev / 0.664 - 1.0).abs() < 0.06, "tau {tau}: adev {adev} vs 0.664");
        }
    }

    #[test]
    fn flicker_is_deterministic_and_varies() {
        let mut a = FlickerBias::new(1.0, 5e-4, 7, 0);
        let mut b = FlickerBias::new(1.0, 5e-4, 7, 0);
        let mut c = FlickerBias::new(1.0, 5e-4, 7, 1);
        let (mut first, mut last) = (Vector3::zeros(), Vector3::zeros());
        for i in 0..200_000 {
            let x = a.next_bias();
            assert_eq!(x, b.next_bias());
            if i == 0 {
                first = x;
            }
            last = x;
            let _ = c.next_bias();
        }
        assert_ne!(first, last);
        assert_ne!(a.next_bias(), c.next_bias());
    }
}
