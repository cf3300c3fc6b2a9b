//! Atmosphere models for signal delays:
//!
//! - Troposphere: Saastamoinen zenith hydrostatic and wet delays (Saastamoinen
//!   1972, in the form RTKLIB's `tropmodel` uses) under a standard atmosphere
//!   (1013.25 hPa at 0 m scaled by height, 15 °C at 0 m with −6.5 K/km, 70 %
//!   relative humidity), and the Niell (1996) mapping functions — hydrostatic
//!   with its height correction, and wet — which depend on latitude and day of
//!   year. The pieces are public so that the engine can remove the model at
//!   one station height and restore it at another.
//! - Ionosphere: the Klobuchar broadcast model for GPS L1 (IS-GPS-200
//!   20.3.3.5.2.5, figure 20-4), from the α/β parameters of the navigation
//!   message.
//!
//! Heights are ellipsoidal (the standard atmosphere does not need better);
//! as in RTKLIB, heights below 0 m use the values at 0 m, and outside
//! −100 m..10 km (troposphere) or for elevations ≤ 0 the delays are 0.

use crate::constants::SPEED_OF_LIGHT_M_S;
use crate::coord::Geodetic;
use crate::time::GpsTime;
use std::f64::consts::PI;

/// Standard-atmosphere pressure at sea level, hPa.
pub const STD_PRESSURE_HPA: f64 = 1013.25;
/// Standard-atmosphere temperature at sea level, °C.
pub const STD_TEMPERATURE_C: f64 = 15.0;
/// Relative humidity assumed, 0..1.
pub const STD_HUMIDITY: f64 = 0.7;

/// Lowest and highest receiver height the troposphere model is used for, m.
const TROPO_MIN_HEIGHT_M: f64 = -100.0;
const TROPO_MAX_HEIGHT_M: f64 = 10000.0;

/// Surface meteorology at a height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Meteo {
    /// Total pressure, hPa.
    pub pressure_hpa: f64,
    /// Temperature, K.
    pub temperature_k: f64,
    /// Partial pressure of water vapour, hPa.
    pub water_vapour_hpa: f64,
}

/// The standard atmosphere at ellipsoidal height `height_m` (values at 0 m
/// below 0 m): p = 1013.25 (1 − 2.2557e-5 h)^5.2568 hPa, T = 15 − 6.5e-3 h °C
/// (+273.16 K, as RTKLIB), and the water-vapour pressure of 70 % humidity,
/// e = 6.108 · 0.7 · exp((17.15 T − 4684) / (T − 38.45)).
pub fn standard_atmosphere(height_m: f64) -> Meteo {
    let h = height_m.max(0.0);
    let pressure_hpa = STD_PRESSURE_HPA * (1.0 - 2.2557e-5 * h).powf(5.2568);
    let temperature_k = STD_TEMPERATURE_C - 6.5e-3 * h + 273.16;
    let water_vapour_hpa =
        6.108 * STD_HUMIDITY * ((17.15 * temperature_k - 4684.0) / (temperature_k - 38.45)).exp();
    Meteo {
        pressure_hpa,
        temperature_k,
        water_vapour_hpa,
    }
}

/// Saastamoinen zenith hydrostatic delay, metres:
/// 0.0022768 p / (1 − 0.00266 cos 2φ − 0.00028 h_km).
pub fn zenith_hydrostatic_m(lat_rad: f64, height_m: f64, pressure_hpa: f64) -> f64 {
    let h = height_m.max(0.0);
    0.002_276_8 * pressure_hpa / (1.0 - 0.002_66 * (2.0 * lat_rad).cos() - 0.000_28 * h / 1e3)
}

/// Saastamoinen zenith wet delay, metres: 0.002277 (1255 / T + 0.05) e.
pub fn zenith_wet_m(temperature_k: f64, water_vapour_hpa: f64) -> f64 {
    0.002_277 * (1255.0 / temperature_k + 0.05) * water_vapour_hpa
}

/// Zenith delays of a troposphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZenithDelay {
    pub hydrostatic_m: f64,
    pub wet_m: f64,
}

/// Saastamoinen zenith delays under the standard atmosphere at `pos`
/// (zero outside −100 m..10 km).
pub fn zenith_delays_m(pos: Geodetic) -> ZenithDelay {
    if !(TROPO_MIN_HEIGHT_M..=TROPO_MAX_HEIGHT_M).contains(&pos.height_m) {
        return ZenithDelay {
            hydrostatic_m: 0.0,
            wet_m: 0.0,
        };
    }
    let m = standard_atmosphere(pos.height_m);
    ZenithDelay {
        hydrostatic_m: zenith_hydrostatic_m(pos.lat_rad, pos.height_m, m.pressure_hpa),
        wet_m: zenith_wet_m(m.temperature_k, m.water_vapour_hpa),
    }
}

/// Slant delay of RTKLIB's `tropmodel`: the Saastamoinen zenith delays under
/// the standard atmosphere mapped with 1 / cos z. Kept for comparison; use
/// [`tropo_slant_m`] (Niell mapping) for corrections.
pub fn saastamoinen_slant_m(pos: Geodetic, elevation_rad: f64) -> f64 {
    if elevation_rad <= 0.0 {
        return 0.0;
    }
    let z = zenith_delays_m(pos);
    (z.hydrostatic_m + z.wet_m) / elevation_rad.sin()
}

/// Mapping-function values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mapping {
    pub hydrostatic: f64,
    pub wet: f64,
}

/// Niell latitudes of the coefficient tables, degrees.
const NIELL_LAT_DEG: [f64; 5] = [15.0, 30.0, 45.0, 60.0, 75.0];
/// Hydrostatic a, b, c: averages (Niell 1996, table 3).
const NIELL_HYD_AVG: [[f64; 5]; 3] = [
    [
        1.2769934e-3,
        1.2683230e-3,
        1.2465397e-3,
        1.2196049e-3,
        1.2045996e-3,
    ],
    [
        2.9153695e-3,
        2.9152299e-3,
        2.9288445e-3,
        2.9022565e-3,
        2.9024912e-3,
    ],
    [
        62.610505e-3,
        62.837393e-3,
        63.721774e-3,
        63.824265e-3,
        64.258455e-3,
    ],
];
/// Hydrostatic a, b, c: seasonal amplitudes.
const NIELL_HYD_AMP: [[f64; 5]; 3] = [
    [0.0, 1.2709626e-5, 2.6523662e-5, 3.4000452e-5, 4.1202191e-5],
    [0.0, 2.1414979e-5, 3.0160779e-5, 7.2562722e-5, 11.723375e-5],
    [0.0, 9.0128400e-5, 4.3497037e-5, 84.795348e-5, 170.37206e-5],
];
/// Wet a, b, c.
const NIELL_WET: [[f64; 5]; 3] = [
    [
        5.8021897e-4,
        5.6794847e-4,
        5.8118019e-4,
        5.9727542e-4,
        6.1641693e-4,
    ],
    [
        1.4275268e-3,
        1.5138625e-3,
        1.4572752e-3,
        1.5007428e-3,
        1.7599082e-3,
    ],
    [
        4.3472961e-2,
        4.6729510e-2,
        4.3908931e-2,
        4.4626982e-2,
        5.4736038e-2,
    ],
];
/// Height-correction a, b, c.
const NIELL_HEIGHT: [f64; 3] = [2.53e-5, 5.49e-3, 1.14e-3];
/// Day of year of the hydrostatic seasonal minimum (northern hemisphere).
const NIELL_DOY_PHASE: f64 = 28.0;

/// Linear interpolation in a Niell table row, clamped at 15° and 75°.
fn niell_interp(row: &[f64; 5], abs_lat_deg: f64) -> f64 {
    if abs_lat_deg <= NIELL_LAT_DEG[0] {
        return row[0];
    }
    if abs_lat_deg >= NIELL_LAT_DEG[4] {
        return row[4];
    }
    let i = (((abs_lat_deg - NIELL_LAT_DEG[0]) / 15.0).floor() as usize).min(3);
    let f = (abs_lat_deg - NIELL_LAT_DEG[i]) / 15.0;
    row[i] * (1.0 - f) + row[i + 1] * f
}

/// Marini's continued fraction normalised to 1 at zenith, for the sine of
/// the elevation.
fn marini(sin_elevation: f64, a: f64, b: f64, c: f64) -> f64 {
    let s = sin_elevation;
    (1.0 + a / (1.0 + b / (1.0 + c))) / (s + a / (s + b / (s + c)))
}

/// The Niell (1996) coefficients of one position, interpolated once by
/// latitude ([`niell_mapping`] without its per-call work): per day of
/// year [`Self::at_day`], then per elevation [`NiellDay::mapping`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NiellSite {
    southern: bool,
    height_m: f64,
    hyd_avg: [f64; 3],
    hyd_amp: [f64; 3],
    wet: [f64; 3],
}

/// The Niell coefficients of one position and day of year.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NiellDay {
    height_m: f64,
    hyd: [f64; 3],
    wet: [f64; 3],
}

impl NiellSite {
    pub fn new(pos: Geodetic) -> NiellSite {
        let lat_deg = pos.lat_rad.to_degrees();
        let abs_lat = lat_deg.abs();
        NiellSite {
            southern: lat_deg < 0.0,
            height_m: pos.height_m,
            hyd_avg: [0, 1, 2].map(|k| niell_interp(&NIELL_HYD_AVG[k], abs_lat)),
            hyd_amp: [0, 1, 2].map(|k| niell_interp(&NIELL_HYD_AMP[k], abs_lat)),
            wet: [0, 1, 2].map(|k| niell_interp(&NIELL_WET[k], abs_lat)),
        }
    }

    /// The coefficients at the fractional day of year `day_of_year` (see
    /// [`niell_mapping`]).
    pub fn at_day(&self, day_of_year: f64) -> NiellDay {
        let season =
            (day_of_year - NIELL_DOY_PHASE) / 365.25 + if self.southern { 0.5 } else { 0.0 };
        let cos_season = (2.0 * PI * season).cos();
        NiellDay {
            height_m: self.height_m,
            hyd: [0, 1, 2].map(|k| self.hyd_avg[k] - self.hyd_amp[k] * cos_season),
            wet: self.wet,
        }
    }
}

impl NiellDay {
    /// The mapping functions for an elevation given by its sine (zero for
    /// elevations ≤ 0).
    pub fn mapping(&self, sin_elevation: f64) -> Mapping {
        if sin_elevation <= 0.0 {
            return Mapping {
                hydrostatic: 0.0,
                wet: 0.0,
            };
        }
        let s = sin_elevation;
        let height_term = (1.0 / s - marini(s, NIELL_HEIGHT[0], NIELL_HEIGHT[1], NIELL_HEIGHT[2]))
            * self.height_m
            / 1e3;
        let [ha, hb, hc] = self.hyd;
        let [wa, wb, wc] = self.wet;
        Mapping {
            hydrostatic: marini(s, ha, hb, hc) + height_term,
            wet: marini(s, wa, wb, wc),
        }
    }
}

/// Niell hydrostatic (with height correction) and wet mapping functions at
/// `pos`, for `elevation_rad` and the fractional day of year `day_of_year`
/// (1.0 = 1 January 00:00; see [`fractional_day_of_year`]). The southern
/// hemisphere uses the season shifted by half a year. Zero for elevations ≤ 0.
pub fn niell_mapping(pos: Geodetic, elevation_rad: f64, day_of_year: f64) -> Mapping {
    if elevation_rad <= 0.0 {
        return Mapping {
            hydrostatic: 0.0,
            wet: 0.0,
        };
    }
    NiellSite::new(pos)
        .at_day(day_of_year)
        .mapping(elevation_rad.sin())
}

/// Slant tropospheric delay, metres: Saastamoinen zenith delays under the
/// standard atmosphere, mapped with Niell.
pub fn tropo_slant_m(pos: Geodetic, elevation_rad: f64, day_of_year: f64) -> f64 {
    let z = zenith_delays_m(pos);
    let m = niell_mapping(pos, elevation_rad, day_of_year);
    z.hydrostatic_m * m.hydrostatic + z.wet_m * m.wet
}

/// [`tropo_slant_m`] prepared for one position: the zenith delays and the
/// Niell coefficients computed once ([`Self::at_day`], then
/// [`TropoDay::slant_m`] per elevation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TropoSite {
    pub zenith: ZenithDelay,
    pub niell: NiellSite,
}

/// [`TropoSite`] at one day of year.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TropoDay {
    pub zenith: ZenithDelay,
    pub niell: NiellDay,
}

impl TropoSite {
    pub fn new(pos: Geodetic) -> TropoSite {
        TropoSite {
            zenith: zenith_delays_m(pos),
            niell: NiellSite::new(pos),
        }
    }

    pub fn at_day(&self, day_of_year: f64) -> TropoDay {
        TropoDay {
            zenith: self.zenith,
            niell: self.niell.at_day(day_of_year),
        }
    }
}

impl TropoDay {
    /// [`tropo_slant_m`] for an elevation given by its sine, metres.
    pub fn slant_m(&self, sin_elevation: f64) -> f64 {
        let m = self.niell.mapping(sin_elevation);
        self.zenith.hydrostatic_m * m.hydrostatic + self.zenith.wet_m * m.wet
    }
}

/// Fractional day of year of a GPST instant (1.0 = 1 January 00:00 GPST),
/// as the Niell mapping functions take it.
pub fn fractional_day_of_year(t: GpsTime) -> f64 {
    let c = t.to_calendar();
    f64::from(t.day_of_year())
        + (f64::from(c.hour) * 3600.0 + f64::from(c.minute) * 60.0 + c.second) / 86400.0
}

/// Klobuchar parameters as broadcast: α in s, s/semicircle, s/semicircle²,
/// s/semicircle³; β in s, s/semicircle, ... .
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KlobucharParams {
    pub alpha: [f64; 4],
    pub beta: [f64; 4],
}

/// GPS L1 ionospheric delay of the Klobuchar model, metres (IS-GPS-200
/// 20.3.3.5.2.5), for a receiver at `pos` seeing a satellite at
/// `azimuth_rad`, `elevation_rad` at the GPST instant `t`. Zero for
/// elevations ≤ 0. Scale by (f_L1/f)² for another frequency.
pub fn klobuchar_l1_delay_m(
    p: &KlobucharParams,
    pos: Geodetic,
    azimuth_rad: f64,
    elevation_rad: f64,
    t: GpsTime,
) -> f64 {
    if elevation_rad <= 0.0 {
        return 0.0;
    }
    // Angles in semicircles.
    let el = elevation_rad / PI;
    let psi = 0.0137 / (el + 0.11) - 0.022;
    let lat_i = (pos.lat_rad / PI + psi * azimuth_rad.cos()).clamp(-0.416, 0.416);
    let lon_i = pos.lon_rad / PI + psi * azimuth_rad.sin() / (lat_i * PI).cos();
    let lat_m = lat_i + 0.064 * ((lon_i - 1.617) * PI).cos();
    let local_s = (4.32e4 * lon_i + t.tow_s()).rem_euclid(86400.0);
    let slant = 1.0 + 16.0 * (0.53 - el).powi(3);
    let poly = |c: &[f64; 4]| c[0] + lat_m * (c[1] + lat_m * (c[2] + lat_m * c[3]));
    let amp = poly(&p.alpha).max(0.0);
    let per = poly(&p.beta).max(72000.0);
    let x = 2.0 * PI * (local_s - 50400.0) / per;
    let delay_s = if x.abs() < 1.57 {
        slant * (5e-9 + amp * (1.0 - x * x / 2.0 + x.powi(4) / 24.0))
    } else {
        slant * 5e-9
    };
    SPEED_OF_LIGHT_M_S * delay_s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_zenith_delay_is_about_2_4_m_at_sea_level() {
        let z = zenith_delays_m(Geodetic::from_degrees(45.0, 0.0, 0.0));
        // Hydrostatic ≈ 2.31 m at 1013 hPa; wet ≈ 0.1–0.2 m for 70 % at 15 °C.
        assert!((z.hydrostatic_m - 2.31).abs() < 0.01, "{}", z.hydrostatic_m);
        assert!(z.wet_m > 0.05 && z.wet_m < 0.25, "{}", z.wet_m);
        // 635 m higher (GARR vs sea level) removes ~7 % of the hydrostatic delay.
        let garr = zenith_delays_m(Geodetic::from_degrees(41.29, 1.91, 634.6));
        let ratio = garr.hydrostatic_m / z.hydrostatic_m;
        assert!(ratio > 0.91 && ratio < 0.94, "{ratio}");
    }

    #[test]
    fn niell_mapping_is_one_at_zenith_and_about_ten_at_5_degrees() {
        let pos = Geodetic::from_degrees(41.3, 1.9, 100.0);
        let zen = niell_mapping(pos, PI / 2.0, 77.0);
        assert!((zen.hydrostatic - 1.0).abs() < 1e-9 && (zen.wet - 1.0).abs() < 1e-9);
        let low = niell_mapping(pos, 5f64.to_radians(), 77.0);
        assert!(low.hydrostatic > 9.5 && low.hydrostatic < 10.5, "{:?}", low);
        assert!(low.wet > 10.0 && low.wet < 11.5, "{:?}", low);
        // Monotonic in elevation.
        let mut last = f64::INFINITY;
        for el_deg in [3.0, 10.0, 20.0, 45.0, 90.0] {
            let m = niell_mapping(pos, f64::to_radians(el_deg), 77.0).hydrostatic;
            assert!(m < last);
            last = m;
        }
        assert_eq!(tropo_slant_m(pos, -0.1, 77.0), 0.0);
    }

    #[test]
    fn prepared_site_gives_the_slant_delay_of_each_call() {
        for (lat, h) in [(41.3, 634.6), (-33.9, 20.0), (10.0, 3000.0), (80.0, 0.0)] {
            let pos = Geodetic::from_degrees(lat, 1.9, h);
            let site = TropoSite::new(pos);
            for doy in [1.0, 77.3, 200.9, 365.5] {
                let day = site.at_day(doy);
                for el_deg in [-1.0f64, 0.0, 3.0, 10.0, 45.0, 90.0] {
                    let el = el_deg.to_radians();
                    let want = tropo_slant_m(pos, el, doy);
                    let got = day.slant_m(el.sin());
                    assert!(
                        (got - want).abs() <= 1e-12,
                        "{lat} {doy} {el_deg}: {got} {want}"
                    );
                }
            }
        }
        // It can fail: another day gives another delay at 5°.
        let site = TropoSite::new(Geodetic::from_degrees(60.0, 0.0, 0.0));
        let s5 = 5f64.to_radians().sin();
        assert!((site.at_day(28.0).slant_m(s5) - site.at_day(210.0).slant_m(s5)).abs() > 1e-3);
    }

    #[test]
    fn klobuchar_is_5_ns_at_night_and_larger_by_day() {
        let p = KlobucharParams {
            alpha: [1.118e-8, -7.451e-9, -5.960e-8, 1.192e-7],
            beta: [1.167e5, -2.294e5, -1.311e5, 1.049e6],
        };
        let pos = Geodetic::from_degrees(41.3, 1.9, 600.0);
        // 02:00 local: the night-time constant 5 ns · obliquity (1 + 16 (0.53 − 0.5)³) at zenith.
        let night = GpsTime::new(1575, 4.0 * 86400.0 + 2.0 * 3600.0);
        let d = klobuchar_l1_delay_m(&p, pos, 0.0, PI / 2.0, night);
        let f = 1.0 + 16.0 * (0.53f64 - 0.5).powi(3);
        assert!((d - SPEED_OF_LIGHT_M_S * 5e-9 * f).abs() < 1e-9, "{d}");
        let noon = GpsTime::new(1575, 4.0 * 86400.0 + 14.0 * 3600.0);
        assert!(klobuchar_l1_delay_m(&p, pos, 0.0, PI / 2.0, noon) > d + 1.0);
        // Lower elevation, longer path.
        assert!(
            klobuchar_l1_delay_m(&p, pos, 1.0, 0.2, noon)
                > klobuchar_l1_delay_m(&p, pos, 1.0, 1.2, noon)
        );
    }
}
