//! Per-epoch work shared between the users of a snapshot (issue #7 load
//! target): the satellites' broadcast states and the networks' served
//! signals ([`NetworkEpoch`]) are computed once per epoch, each user's
//! range, elevation and interpolation then start from them.
//!
//! Satellite state: for each satellite and IODE of the snapshot the orbit
//! is evaluated once (IS-GPS-200 20.3.3.4.3 / the GLONASS ICD integration,
//! through [`Ephemeris::state`]) at `t − τ₀`, τ₀ the light time from a
//! reference position (the mean of the snapshot's stations), together with
//! its acceleration (central difference of the velocity over ±0.5 s). A
//! receiver at r then solves the light-time equation of
//! [`cnrtk_gnss::travel::geometry`] with the satellite position expanded
//! about `t − τ₀`: `pos(t − τ) ≈ pos₀ − v₀·(τ − τ₀) + ½·a₀·(τ − τ₀)²`,
//! rotated by `R3(ωe·τ)` (Sagnac, exactly as there), iterated until the
//! next step would change the range by less than 1 µm (each step changes
//! it by at most `|ρ̇|/c < 2·10⁻⁵` times the previous one: two steps from
//! τ₀ within some 30 km of the reference, three farther). For
//! receivers within a few hundred kilometres of the reference
//! `|τ − τ₀| < 1 ms`, and the neglected jerk term is far below a
//! micrometre; the clock is `b₀ − ḃ₀·(τ − τ₀)`. The Sagnac rotation
//! `R3(ωe·τ)` is expanded about the reference's `ωe·τ₀` (sine and cosine
//! computed once per satellite): `|ωe·(τ − τ₀)| < 10⁻⁶ rad`, and the
//! second-order expansion is exact to 10⁻¹⁹ there.
//!
//! A receiver's elevation is `asin(up · ρ̂)`, `up` its local vertical
//! ([`SatLook::sin_elevation`]; the same angle as `atan2(u, √(e² + n²))`
//! of the local east-north-up vector).

use crate::interp::{InterpOptions, NetworkEpoch};
use crate::snapshot::Snapshot;
use crate::EngineError;
use cnrtk_gnss::constants::{OMEGA_EARTH_RAD_S, SPEED_OF_LIGHT_M_S};
use cnrtk_gnss::coord::{dot, ecef_to_enu, norm, sub, Geodetic};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::ephemeris::Ephemeris;
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, Sat};
use std::collections::BTreeMap;

/// Range change below which the light-time iteration stops, metres (as in
/// [`cnrtk_gnss::travel`]).
const CONVERGED_M: f64 = 1e-6;
/// Bound of the light-time iteration's contraction: a step changes the
/// range by at most `|ρ̇|/c` (< 1.6·10⁻⁵ for any navigation satellite)
/// times the previous step.
const STEP_SHRINK: f64 = 2e-5;
/// Iteration limit.
const MAX_ITER: usize = 10;
/// Half step of the central difference giving the acceleration, seconds.
const DIFF_HALF_STEP_S: f64 = 0.5;

/// One satellite's broadcast state at the epoch, shared by every receiver.
#[derive(Debug, Clone, PartialEq)]
pub struct SatEpochState {
    pub sat: Sat,
    /// The IODE asked for.
    pub iode: u32,
    /// The ephemeris evaluated: the one of that IODE when `exact`, else the
    /// store's choice at the epoch (as [`crate::interp::interpolate`] takes
    /// for the elevation).
    pub eph: Ephemeris,
    pub exact: bool,
    /// Light time from the reference position, seconds.
    tau0_s: f64,
    /// Raw (transmit-frame) state at `t − τ₀`.
    pos0_m: [f64; 3],
    vel0_m_s: [f64; 3],
    acc0_m_s2: [f64; 3],
    clock_bias0_s: f64,
    clock_drift0: f64,
    /// sin and cos of `ωe·τ₀`.
    sin0: f64,
    cos0: f64,
}

/// The signal path from a satellite to one receiver at the epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SatLook {
    /// Geometric range, metres (light time and Sagnac included).
    pub range_m: f64,
    /// Unit vector receiver → satellite (ECEF of the reception instant).
    pub los_unit: [f64; 3],
    /// Satellite velocity rotated into the reception frame, m/s.
    pub vel_ecef_m_s: [f64; 3],
    /// Satellite clock bias at the transmit instant, seconds.
    pub clock_bias_s: f64,
    /// Satellite clock drift, s/s.
    pub clock_drift: f64,
    /// Receiver → satellite, ECEF metres.
    los_m: [f64; 3],
}

impl SatLook {
    /// Elevation above the local horizon at the receiver whose geodetic
    /// position is `origin` (the same receiver the look was made for).
    pub fn elevation_rad(&self, origin: Geodetic) -> f64 {
        let [e, n, u] = ecef_to_enu(origin, self.los_m);
        u.atan2((e * e + n * n).sqrt())
    }

    /// Sine of the elevation at the receiver whose local vertical (unit
    /// vector, ECEF) is `up`.
    pub fn sin_elevation(&self, up: [f64; 3]) -> f64 {
        dot(up, self.los_m) / self.range_m
    }
}

/// Largest `|ωe·(τ − τ₀)|` for which the rotation is expanded about
/// `ωe·τ₀` rather than computed, radians.
const EXPAND_MAX_RAD: f64 = 1e-5;

/// Rotates an ECEF vector about the z axis (R3) by the angle whose sine
/// and cosine are `s`, `c`.
fn rotate_z_sc(v: [f64; 3], s: f64, c: f64) -> [f64; 3] {
    [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]
}

impl SatEpochState {
    /// The state of `eph`'s satellite about `t − τ₀`, τ₀ the light time
    /// from `reference_ecef_m`; `None` when the light time does not
    /// converge there.
    fn new(
        eph: &Ephemeris,
        iode: u32,
        exact: bool,
        reference_ecef_m: [f64; 3],
        t: GpsTime,
    ) -> Option<SatEpochState> {
        let tau0_s = geometry(eph, reference_ecef_m, t).ok()?.travel_time_s;
        let t0 = t.add_s(-tau0_s);
        let s0 = eph.state(t0);
        let before = eph.state(t0.add_s(-DIFF_HALF_STEP_S));
        let after = eph.state(t0.add_s(DIFF_HALF_STEP_S));
        let acc0_m_s2 = [0, 1, 2]
            .map(|k| (after.vel_ecef_m_s[k] - before.vel_ecef_m_s[k]) / (2.0 * DIFF_HALF_STEP_S));
        let (sin0, cos0) = (OMEGA_EARTH_RAD_S * tau0_s).sin_cos();
        Some(SatEpochState {
            sat: eph.sat(),
            iode,
            eph: eph.clone(),
            exact,
            tau0_s,
            pos0_m: s0.pos_ecef_m,
            vel0_m_s: s0.vel_ecef_m_s,
            acc0_m_s2,
            clock_bias0_s: s0.clock_bias_s,
            clock_drift0: s0.clock_drift,
            sin0,
            cos0,
        })
    }

    /// sin and cos of `ωe·τ`: expanded to second order about `ωe·τ₀`
    /// (module doc), computed when τ is far from τ₀.
    fn sagnac_sin_cos(&self, tau_s: f64) -> (f64, f64) {
        let d = OMEGA_EARTH_RAD_S * (tau_s - self.tau0_s);
        if d.abs() > EXPAND_MAX_RAD {
            return (OMEGA_EARTH_RAD_S * tau_s).sin_cos();
        }
        let (s0, c0) = (self.sin0, self.cos0);
        let h = 0.5 * d * d;
        (s0 + c0 * d - s0 * h, c0 - s0 * d - c0 * h)
    }

    /// The path to a receiver at `rcv_ecef_m` at the epoch; `None` when
    /// the light time does not converge.
    pub fn look(&self, rcv_ecef_m: [f64; 3]) -> Option<SatLook> {
        let mut tau_s = self.tau0_s;
        let mut range_m = f64::NAN;
        for _ in 0..MAX_ITER {
            // t − τ = (t − τ₀) + dt.
            let dt = self.tau0_s - tau_s;
            let raw = [0, 1, 2]
                .map(|k| self.pos0_m[k] + dt * (self.vel0_m_s[k] + 0.5 * dt * self.acc0_m_s2[k]));
            let (sin, cos) = self.sagnac_sin_cos(tau_s);
            let pos = rotate_z_sc(raw, sin, cos);
            let d = sub(pos, rcv_ecef_m);
            let new_range = norm(d);
            if !new_range.is_finite() {
                return None;
            }
            // The next step would change the range by the factor below
            // less than this one did.
            let done = (new_range - range_m).abs() * STEP_SHRINK < CONVERGED_M;
            range_m = new_range;
            if done {
                let vel = [0, 1, 2].map(|k| self.vel0_m_s[k] + dt * self.acc0_m_s2[k]);
                return Some(SatLook {
                    range_m,
                    los_unit: [d[0] / range_m, d[1] / range_m, d[2] / range_m],
                    vel_ecef_m_s: rotate_z_sc(vel, sin, cos),
                    clock_bias_s: self.clock_bias0_s + self.clock_drift0 * dt,
                    clock_drift: self.clock_drift0,
                    los_m: d,
                });
            }
            tau_s = range_m / SPEED_OF_LIGHT_M_S;
        }
        None
    }
}

/// What is shared between the users of one snapshot: the satellites'
/// states and, per network, the served signals ([`NetworkEpoch`]).
#[derive(Debug, Clone)]
pub struct EpochGeometry {
    time: GpsTime,
    /// Sorted by (satellite, IODE).
    sats: Vec<SatEpochState>,
    networks: BTreeMap<String, Result<NetworkEpoch, EngineError>>,
    /// The options the networks were prepared with (`max_age_s`,
    /// `tropo_restore`).
    max_age_s: f64,
    tropo_restore: bool,
}

impl EpochGeometry {
    /// The shared work of `snapshot`: every satellite and IODE any station
    /// has (ephemerides from `store`), every network's served signals with
    /// the options `opts`.
    pub fn new(snapshot: &Snapshot, store: &EphemerisStore, opts: &InterpOptions) -> EpochGeometry {
        let t = snapshot.time;
        let n = snapshot.stations.len();
        let mut sats = Vec::new();
        if n > 0 {
            let mut reference = [0.0; 3];
            for st in snapshot.stations.values() {
                for (r, p) in reference.iter_mut().zip(st.pos_ecef_m) {
                    *r += p / n as f64;
                }
            }
            let mut keys: Vec<(Sat, u32)> = snapshot
                .stations
                .values()
                .flat_map(|st| st.signals.iter().map(|(&(sat, _), s)| (sat, s.iode)))
                .collect();
            keys.sort();
            keys.dedup();
            for (sat, iode) in keys {
                let exact = store.find_iode(sat, iode);
                let Some(eph) = exact.or_else(|| store.select(sat, t)) else {
                    continue;
                };
                if let Some(s) = SatEpochState::new(eph, iode, exact.is_some(), reference, t) {
                    sats.push(s);
                }
            }
        }
        let networks = snapshot
            .networks
            .keys()
            .map(|id| (id.clone(), NetworkEpoch::new(snapshot, id, opts)))
            .collect();
        EpochGeometry {
            time: t,
            sats,
            networks,
            max_age_s: opts.max_age_s,
            tropo_restore: opts.tropo_restore,
        }
    }

    /// The epoch.
    pub fn time(&self) -> GpsTime {
        self.time
    }

    /// The shared state of a satellite for `iode` (`None`: no ephemeris, or
    /// no convergence at the reference position).
    pub fn sat(&self, sat: Sat, iode: u32) -> Option<&SatEpochState> {
        self.sats
            .binary_search_by(|s| (s.sat, s.iode).cmp(&(sat, iode)))
            .ok()
            .map(|i| &self.sats[i])
    }

    /// The served signals of `network` at `time`, when this geometry is of
    /// that epoch and was prepared with `opts` (else `None`: build your own).
    pub fn network(
        &self,
        time: GpsTime,
        network: &str,
        opts: &InterpOptions,
    ) -> Option<&Result<NetworkEpoch, EngineError>> {
        let prepared = self.max_age_s == opts.max_age_s && self.tropo_restore == opts.tropo_restore;
        if time != self.time || !prepared {
            return None;
        }
        self.networks.get(network)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cnrtk_gnss::coord::{dot, enu_to_ecef, geodetic_to_ecef};
    use cnrtk_gnss::ephemeris::{KeplerEphemeris, KeplerKind};
    use cnrtk_gnss::System;

    fn gps(prn: u8, m0_rad: f64) -> Ephemeris {
        let toe = GpsTime::new(1575, 302_400.0);
        Ephemeris::Kepler(KeplerEphemeris {
            sat: Sat::new(System::Gps, prn),
            kind: KeplerKind::GpsLnav,
            toe,
            toc: toe,
            iode: 7,
            iodc: 7,
            sqrt_a_m05: 5153.7,
            e: 0.012,
            i0_rad: 55f64.to_radians(),
            omega0_rad: 0.4,
            omega_rad: 0.9,
            m0_rad,
            delta_n_rad_s: 4.5e-9,
            idot_rad_s: 1e-10,
            omega_dot_rad_s: -8.0e-9,
            cuc_rad: 1e-6,
            cus_rad: 5e-6,
            crc_m: 200.0,
            crs_m: 30.0,
            cic_rad: 1e-7,
            cis_rad: -1e-7,
            af0_s: 1.2e-4,
            af1: 3e-11,
            af2_s_1: 0.0,
            tgd_s: [-5e-9, 0.0],
            health: 0,
            accuracy_m: 2.0,
            fit_interval_h: 4.0,
        })
    }

    #[test]
    fn shared_state_gives_the_light_time_geometry_of_every_receiver() {
        let origin = Geodetic::from_degrees(41.5, 2.0, 100.0);
        let reference = geodetic_to_ecef(origin);
        let t = GpsTime::new(1575, 302_400.0 + 1800.0);
        let mut worst = [0.0f64; 4];
        let up_of = |r: [f64; 3]| {
            let g = cnrtk_gnss::coord::ecef_to_geodetic(r);
            let (sp, cp) = g.lat_rad.sin_cos();
            let (sl, cl) = g.lon_rad.sin_cos();
            [cp * cl, cp * sl, sp]
        };
        for (prn, m0) in [(1, 0.0), (2, 1.0), (3, 2.0), (4, 3.0), (5, 4.0), (6, 5.0)] {
            let eph = gps(prn, m0);
            let s = SatEpochState::new(&eph, 7, true, reference, t).expect("converges");
            // Receivers up to 300 km from the reference, and one 3000 km off
            // (|τ − τ₀| of several ms).
            for (e_km, n_km, h_m) in [
                (0.0, 0.0, 100.0),
                (5.0, -5.0, 300.0),
                (-80.0, 40.0, 1500.0),
                (300.0, 0.0, 0.0),
                (-2000.0, 2000.0, 0.0),
            ] {
                let d = enu_to_ecef(origin, [e_km * 1e3, n_km * 1e3, h_m - 100.0]);
                let rcv = [
                    reference[0] + d[0],
                    reference[1] + d[1],
                    reference[2] + d[2],
                ];
                let exact = geometry(&eph, rcv, t).expect("converges");
                let look = s.look(rcv).expect("converges");
                let rate = |los: [f64; 3], v: [f64; 3]| dot(los, v);
                let errs = [
                    (look.range_m - SPEED_OF_LIGHT_M_S * look.clock_bias_s)
                        - (exact.range_m - SPEED_OF_LIGHT_M_S * exact.state.clock_bias_s),
                    rate(look.los_unit, look.vel_ecef_m_s)
                        - rate(exact.los_unit, exact.state.vel_ecef_m_s),
                    look.elevation_rad(cnrtk_gnss::coord::ecef_to_geodetic(rcv))
                        - exact.elevation_rad,
                    look.sin_elevation(up_of(rcv)).asin() - exact.elevation_rad,
                ];
                for (w, e) in worst.iter_mut().zip(errs) {
                    *w = w.max(e.abs());
                }
                // The test can fail: away from the reference the range is
                // not the reference's.
                if e_km != 0.0 {
                    assert!((look.range_m - s.look(reference).expect("ref").range_m).abs() > 1.0);
                }
            }
        }
        println!("worst: {worst:?}");
        assert!(worst[0] < 1e-5, "range − clock differs by {} m", worst[0]);
        assert!(worst[1] < 1e-6, "range rate differs by {} m/s", worst[1]);
        assert!(worst[2] < 1e-9, "elevation differs by {} rad", worst[2]);
        assert!(worst[3] < 1e-9, "asin(up · ρ̂) differs by {} rad", worst[3]);
    }
}
