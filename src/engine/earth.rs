//! The Earth model: WGS-84 normal gravity (docs/icd.md section 4), Earth rate, radii.

use nalgebra::Vector3;

use super::config::SiteConfig;

/// WGS-84 Earth rotation rate, rad/s.
pub const EARTH_RATE_RAD_S: f64 = 7.292_115_146_7e-5;
/// WGS-84 semi-major axis, m.
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS-84 flattening.
pub const WGS84_F: f64 = 1.0 / 298.257_223_563;
/// First eccentricity squared.
pub const WGS84_E2: f64 = 0.006_694_379_990_13;
/// Normal gravity at the equator, m/s^2.
pub const WGS84_GE_M_S2: f64 = 9.780_325_335_9;
/// Somigliana's constant k.
pub const WGS84_K: f64 = 0.001_931_852_652_41;
/// m = w^2 a^2 b / GM.
pub const WGS84_M: f64 = 0.003_449_786_506_84;

/// WGS-84 normal gravity: Somigliana's formula with the second-order height
/// correction, exactly as docs/icd.md section 4 writes it.
pub fn normal_gravity_m_s2(latitude_rad: f64, height_m: f64) -> f64 {
    let s2 = latitude_rad.sin().powi(2);
    let g0 = WGS84_GE_M_S2 * (1.0 + WGS84_K * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    let h = height_m;
    let a = WGS84_A_M;
    g0 * (1.0 - 2.0 * h / a * (1.0 + WGS84_F + WGS84_M - 2.0 * WGS84_F * s2) + 3.0 * h * h / (a * a))
}

/// Meridian (north-south) and prime-vertical (east-west) radii of curvature, m.
pub fn radii_m(latitude_rad: f64) -> (f64, f64) {
    let s2 = latitude_rad.sin().powi(2);
    let w = (1.0 - WGS84_E2 * s2).sqrt();
    let rn = WGS84_A_M / w;
    let rm = WGS84_A_M * (1.0 - WGS84_E2) / (w * w * w);
    (rm, rn)
}

/// The station's fixed place on the Earth, in the ENU navigation frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Earth {
    pub latitude_rad: f64,
    pub gravity_m_s2: f64,
    /// Earth rate in n: `[0, W cos L, W sin L]`.
    pub wie_n: Vector3<f64>,
    /// Gravity in n: `[0, 0, -g]`.
    pub g_n: Vector3<f64>,
}

impl Earth {
    pub fn new(site: &SiteConfig) -> Self {
        let lat = site.latitude_deg.to_radians();
        let g = site.gravity_m_s2.unwrap_or_else(|| normal_gravity_m_s2(lat, site.height_m));
        Self {
            latitude_rad: lat,
            gravity_m_s2: g,
            wie_n: Vector3::new(0.0, EARTH_RATE_RAD_S * lat.cos(), EARTH_RATE_RAD_S * lat.sin()),
            g_n: Vector3::new(0.0, 0.0, -g),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_gravity_matches_published_values() {
        // WGS-84 normal gravity on the ellipsoid: equator and pole (NIMA TR8350.2).
        assert!((normal_gravity_m_s2(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-9);
        assert!((normal_gravity_m_s2(std::f64::consts::FRAC_PI_2, 0.0) - 9.832_184_937_8).abs() < 1e-7);
        // Free-air gradient about -3.086e-6 m/s^2 per metre.
        let lat = 28.22f64.to_radians();
        let d = normal_gravity_m_s2(lat, 100.0) - normal_gravity_m_s2(lat, 0.0);
        assert!((d / 100.0 + 3.086e-6).abs() < 0.01e-6, "{d}");
    }

    #[test]
    fn measured_gravity_overrides_the_model() {
        let site = SiteConfig { gravity_m_s2: Some(9.7913), ..SiteConfig::default() };
        assert_eq!(Earth::new(&site).gravity_m_s2, 9.7913);
        let (rm, rn) = radii_m(0.0);
        assert!((rn - WGS84_A_M).abs() < 1e-6 && rm < rn);
    }
}
