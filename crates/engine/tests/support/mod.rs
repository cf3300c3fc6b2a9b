//! Synthetic input of the engine driver ([`cnrtk_engine::driver::Engine`]):
//! stations on a triangular grid, one network per triangle, a constellation
//! built from Keplerian elements, and per station and epoch GPS L1/L2
//! observations (`1C`, `2W`) consistent with that geometry, with the true
//! integer ambiguity of every arc known.
//!
//! Shared by the driver tests (`tests/driver.rs`), the network AR tests
//! (`tests/netar_*.rs`, its [`Rng`]) and the benchmark
//! (`benches/engine.rs`, through `#[path]`): one copy only.
//!
//! Observation model (IS-GPS-200 conventions, RINEX phase sign), per station
//! s, satellite i, band f, with ρ from [`cnrtk_gnss::travel::geometry`] at
//! the true reception time `t − dt_s`:
//!
//! - `P_f = ρ + c·dt_s − c·dt^i + T + I_f + e + ε_P`
//! - `λ_f·φ_f = ρ + c·dt_s − c·dt^i + T − I_f + e + λ_f·N_f + ε_φ`
//!
//! `c·dt^i` is the broadcast clock of the same ephemeris the engine gets
//! (group delays 0); `T` is the troposphere model the engine uses
//! (Saastamoinen + Niell, [`cnrtk_gnss::atmosphere::tropo_slant_m`]) plus a
//! residual zenith wet delay of the station (2–5 cm, drifting) times the
//! Niell wet mapping; `I_1` is a vertical delay of 2–4 m with a gradient of
//! ±1–3 mm/km per satellite, slowly varying in time, times a single-layer
//! mapping, and `I_2 = I_1·(f1/f2)²`; `e` a small satellite clock error
//! common to all stations (5 cm); `dt_s` a receiver clock (offset of
//! ±300 m, random walk 0.3 m per epoch); ε_P 0.3 m, ε_φ 2 mm/√sin(el).
//! `N_f` is drawn once per arc (±10⁶ cycles) and jumps on an injected slip,
//! which also sets the loss-of-lock flag.
//!
//! Constellation: real GPS leaves 8–12 satellites above the mask; to see
//! `n` satellites from the whole area (the benchmark of issue #5 wants 30)
//! the satellites are put on inclined geosynchronous orbits (radius
//! 42 164 km, circular), GPS PRNs 1..=n, whose sub-satellite points at the
//! start lie on a Fibonacci spiral within `cap_deg` of the area centre.
//! Seen from the ground they drift by a few degrees per hour, so that the
//! geometry changes (the troposphere becomes observable) and every
//! satellite stays high for the length of the runs (with a 45° cap, above
//! 20° everywhere for 2 h). Denser than any real constellation,
//! but each satellite is an ordinary GPS LNAV ephemeris to the engine.

#![allow(dead_code)]

use cnrtk_engine::netar::NetworkDef;
use cnrtk_gnss::atmosphere::{fractional_day_of_year, niell_mapping, tropo_slant_m};
use cnrtk_gnss::constants::{OMEGA_EARTH_RAD_S, SPEED_OF_LIGHT_M_S};
use cnrtk_gnss::coord::{ecef_to_geodetic, geodetic_to_ecef, Geodetic};
use cnrtk_gnss::ephemeris::{Ephemeris, KeplerEphemeris, KeplerKind};
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SatObs, SignalCode, SignalObs, System};
use std::collections::{BTreeMap, BTreeSet};

/// GPS L1 and L2 carrier frequencies, Hz.
pub const F1_HZ: f64 = 1575.42e6;
pub const F2_HZ: f64 = 1227.60e6;
pub const SIG1: SignalCode = SignalCode::new('1', 'C');
pub const SIG2: SignalCode = SignalCode::new('2', 'W');
/// Radius of the inclined geosynchronous orbits, metres.
const ORBIT_RADIUS_M: f64 = 42_164_000.0;

/// xorshift64* with Box–Muller normals; fixed seed, deterministic.
/// `Rng(state)` starts from a raw nonzero state, [`Rng::new`] from a seed.
#[derive(Debug, Clone)]
pub struct Rng(pub u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }
    pub fn int(&mut self, lo: i64, hi: i64) -> i64 {
        lo + (self.uniform() * (hi - lo + 1) as f64).floor() as i64
    }
}

/// One reference station of the grid.
#[derive(Debug, Clone)]
pub struct Station {
    pub id: String,
    pub east_km: f64,
    pub north_km: f64,
    pub pos_ecef_m: [f64; 3],
}

/// Stations and networks.
#[derive(Debug, Clone)]
pub struct Layout {
    pub center: Geodetic,
    pub stations: Vec<Station>,
    pub networks: Vec<NetworkDef>,
}

impl Layout {
    /// `rows × cols` stations on a triangular grid `spacing_km` apart
    /// (every other row shifted by half a spacing), centred on
    /// `(lat_deg, lon_deg)`; one network per grid triangle, at most
    /// `max_networks` (triangles dropped evenly, never one whose removal
    /// would leave a station in no network). The master of triangle t is its
    /// vertex `t mod 3`: neighbouring networks share two stations, some share
    /// their master, and a station is master in one network and auxiliary in
    /// others.
    pub fn triangle_grid(
        rows: usize,
        cols: usize,
        spacing_km: f64,
        lat_deg: f64,
        lon_deg: f64,
        max_networks: usize,
    ) -> Layout {
        let center = Geodetic::from_degrees(lat_deg, lon_deg, 100.0);
        let row_km = spacing_km * 3f64.sqrt() / 2.0;
        let (e0, n0) = (
            (cols as f64 - 0.5) * spacing_km / 2.0,
            (rows as f64 - 1.0) * row_km / 2.0,
        );
        let mut stations = Vec::new();
        for r in 0..rows {
            for c in 0..cols {
                let east_km = (c as f64 + 0.5 * (r % 2) as f64) * spacing_km - e0;
                let north_km = r as f64 * row_km - n0;
                let g = Geodetic::from_degrees(
                    lat_deg + north_km / 111.2,
                    lon_deg + east_km / (111.32 * lat_deg.to_radians().cos()),
                    100.0 + 10.0 * ((r * cols + c) % 7) as f64,
                );
                stations.push(Station {
                    id: format!("S{r}{c:02}"),
                    east_km,
                    north_km,
                    pos_ecef_m: geodetic_to_ecef(g),
                });
            }
        }
        let idx = |r: usize, c: usize| r * cols + c;
        let mut triangles: Vec<[usize; 3]> = Vec::new();
        for r in 0..rows.saturating_sub(1) {
            for c in 0..cols.saturating_sub(1) {
                if r % 2 == 0 {
                    triangles.push([idx(r, c), idx(r, c + 1), idx(r + 1, c)]);
                    triangles.push([idx(r, c + 1), idx(r + 1, c + 1), idx(r + 1, c)]);
                } else {
                    triangles.push([idx(r, c), idx(r + 1, c + 1), idx(r + 1, c)]);
                    triangles.push([idx(r, c), idx(r, c + 1), idx(r + 1, c + 1)]);
                }
            }
        }
        // Drop evenly spaced triangles down to `max_networks`.
        let mut keep = vec![true; triangles.len()];
        let excess = triangles.len().saturating_sub(max_networks);
        if excess > 0 {
            let step = triangles.len() as f64 / excess as f64;
            let mut dropped = 0;
            let mut t = step / 2.0;
            while dropped < excess && t < triangles.len() as f64 * 2.0 {
                let mut k = t as usize % triangles.len();
                // The next droppable triangle from k on.
                for _ in 0..triangles.len() {
                    let orphan = triangles[k].iter().any(|v| {
                        triangles
                            .iter()
                            .enumerate()
                            .filter(|(j, tri)| keep[*j] && *j != k && tri.contains(v))
                            .count()
                            == 0
                    });
                    if keep[k] && !orphan {
                        break;
                    }
                    k = (k + 1) % triangles.len();
                }
                if keep[k] {
                    keep[k] = false;
                    dropped += 1;
                }
                t += step;
            }
        }
        let networks = triangles
            .iter()
            .zip(&keep)
            .filter(|(_, k)| **k)
            .map(|(t, _)| *t)
            .enumerate()
            .map(|(n, tri)| {
                let m = n % 3;
                NetworkDef {
                    id: format!("N{n:03}"),
                    master: stations[tri[m]].id.clone(),
                    auxiliaries: (0..3)
                        .filter(|k| *k != m)
                        .map(|k| stations[tri[k]].id.clone())
                        .collect(),
                }
            })
            .collect();
        Layout {
            center,
            stations,
            networks,
        }
    }

    pub fn positions(&self) -> BTreeMap<String, [f64; 3]> {
        self.stations
            .iter()
            .map(|s| (s.id.clone(), s.pos_ecef_m))
            .collect()
    }

    pub fn station_index(&self, id: &str) -> Option<usize> {
        self.stations.iter().position(|s| s.id == id)
    }
}

/// `n` GPS LNAV ephemerides (PRN 1..=n, toe = `t0`) of circular inclined
/// geosynchronous orbits whose sub-satellite points at `t0` lie on a
/// Fibonacci spiral within `cap_deg` of `center` (see the module doc).
pub fn constellation(
    n: u8,
    t0: GpsTime,
    center: Geodetic,
    cap_deg: f64,
    seed: u64,
) -> Vec<Ephemeris> {
    let mut rng = Rng::new(seed);
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let (sin_c, cos_c) = center.lat_rad.sin_cos();
    let cap = cap_deg.to_radians();
    let mut out = Vec::new();
    for k in 0..n {
        // Point on the cap around the pole, then rotated to the centre.
        let frac = (f64::from(k) + 0.5) / f64::from(n);
        let theta = (1.0 - frac * (1.0 - cap.cos())).acos();
        let az = golden * f64::from(k);
        let (st, ct) = theta.sin_cos();
        // Local (north, east, up) at the centre → latitude, longitude.
        let (north, east, up) = (st * az.cos(), st * az.sin(), ct);
        let z = up * sin_c + north * cos_c;
        let x_local = up * cos_c - north * sin_c;
        let lat = z.clamp(-1.0, 1.0).asin();
        let lon = center.lon_rad + east.atan2(x_local);
        // Inclination: at least 50°, above the point's latitude.
        let inc = (lat.abs() + 5f64.to_radians()).max(50f64.to_radians());
        let sin_u = (lat.sin() / inc.sin()).clamp(-1.0, 1.0);
        let u = if k % 2 == 0 {
            sin_u.asin()
        } else {
            std::f64::consts::PI - sin_u.asin()
        };
        // ECEF longitude of the point = Ω_k + atan2(sin u cos i, cos u);
        // Ω_k(toe) = Ω0 − ωe·toe (IS-GPS-200 table 20-IV).
        let node_k = lon - (u.sin() * inc.cos()).atan2(u.cos());
        let omega0 = node_k + OMEGA_EARTH_RAD_S * t0.tow_s();
        let sat = Sat::new(System::Gps, k + 1);
        out.push(Ephemeris::Kepler(KeplerEphemeris {
            sat,
            kind: KeplerKind::GpsLnav,
            toe: t0,
            toc: t0,
            iode: u32::from(k) + 1,
            iodc: u32::from(k) + 1,
            sqrt_a_m05: ORBIT_RADIUS_M.sqrt(),
            e: 0.0,
            i0_rad: inc,
            omega0_rad: omega0,
            omega_rad: 0.0,
            m0_rad: u,
            delta_n_rad_s: 0.0,
            idot_rad_s: 0.0,
            omega_dot_rad_s: 0.0,
            cuc_rad: 0.0,
            cus_rad: 0.0,
            crc_m: 0.0,
            crs_m: 0.0,
            cic_rad: 0.0,
            cis_rad: 0.0,
            af0_s: 2e-4 * (rng.uniform() - 0.5),
            af1: 1e-11 * (rng.uniform() - 0.5),
            af2_s_1: 0.0,
            tgd_s: [0.0, 0.0],
            health: 0,
            accuracy_m: 2.0,
            fit_interval_h: 24.0,
        }));
    }
    out
}

/// Options of the observation generator.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Time of epoch 0.
    pub t0: GpsTime,
    pub dt_s: f64,
    pub seed: u64,
    pub code_sigma_m: f64,
    pub phase_sigma_m: f64,
}

impl SimOptions {
    pub fn new(t0: GpsTime, dt_s: f64, seed: u64) -> SimOptions {
        SimOptions {
            t0,
            dt_s,
            seed,
            code_sigma_m: 0.3,
            phase_sigma_m: 0.002,
        }
    }
}

/// Per satellite: the ionosphere.
#[derive(Debug, Clone)]
struct SatAtmos {
    iono_vertical_m: f64,
    iono_gradient_m_per_km: [f64; 2],
}

/// Per station: the receiver clock and residual zenith wet delay.
#[derive(Debug, Clone)]
struct StationState {
    clock_m: f64,
    zwd_m: f64,
    geodetic: Geodetic,
}

/// The observation generator; [`Sim::epoch`] in order k = 0, 1, 2, ...
#[derive(Debug, Clone)]
pub struct Sim {
    pub layout: Layout,
    pub ephemerides: Vec<Ephemeris>,
    opts: SimOptions,
    rng: Rng,
    atmos: Vec<SatAtmos>,
    stations: Vec<StationState>,
    /// (station index, sat) → true (N1, N2) of the current arc.
    truth: BTreeMap<(usize, Sat), [i64; 2]>,
    /// Slips to apply at the next epoch: (station index, sat) → (ΔN1, ΔN2).
    pending_slips: BTreeMap<(usize, Sat), [i64; 2]>,
    /// Elevation of every observation of the last epoch.
    pub last_elevations: BTreeMap<(usize, Sat), f64>,
}

impl Sim {
    pub fn new(layout: Layout, ephemerides: Vec<Ephemeris>, opts: SimOptions) -> Sim {
        let mut rng = Rng::new(opts.seed);
        let atmos = ephemerides
            .iter()
            .map(|_| {
                let mut g = || {
                    (1.0 + 2.0 * rng.uniform())
                        * 1e-3
                        * if rng.uniform() < 0.5 { -1.0 } else { 1.0 }
                };
                let gradient = [g(), g()];
                SatAtmos {
                    iono_vertical_m: 2.0 + 2.0 * rng.uniform(),
                    iono_gradient_m_per_km: gradient,
                }
            })
            .collect();
        let stations = layout
            .stations
            .iter()
            .map(|s| StationState {
                clock_m: 600.0 * (rng.uniform() - 0.5),
                zwd_m: 0.02 + 0.03 * rng.uniform(),
                geodetic: ecef_to_geodetic(s.pos_ecef_m),
            })
            .collect();
        Sim {
            layout,
            ephemerides,
            opts,
            rng,
            atmos,
            stations,
            truth: BTreeMap::new(),
            pending_slips: BTreeMap::new(),
            last_elevations: BTreeMap::new(),
        }
    }

    pub fn time(&self, k: usize) -> GpsTime {
        self.opts.t0.add_s(k as f64 * self.opts.dt_s)
    }

    /// A cycle slip of `(ΔN1, ΔN2)` at `station` on `sat` at the next epoch
    /// generated (with the loss-of-lock flag on both signals).
    pub fn slip(&mut self, station: &str, sat: Sat, delta: [i64; 2]) {
        if let Some(s) = self.layout.station_index(station) {
            self.pending_slips.insert((s, sat), delta);
        }
    }

    /// The true integer ambiguity (cycles) of `station`'s current arc of
    /// `sat` on band 1 or 2.
    pub fn truth(&self, station: &str, sat: Sat, band: u8) -> Option<i64> {
        let s = self.layout.station_index(station)?;
        let n = self.truth.get(&(s, sat))?;
        match band {
            1 => Some(n[0]),
            2 => Some(n[1]),
            _ => None,
        }
    }

    /// The observations of every station at epoch `k` (epochs in order).
    pub fn epoch(&mut self, k: usize) -> (GpsTime, BTreeMap<String, ObsEpoch>) {
        let time = self.time(k);
        let t_rel = k as f64 * self.opts.dt_s;
        let doy = fractional_day_of_year(time);
        let (lam1, lam2) = (SPEED_OF_LIGHT_M_S / F1_HZ, SPEED_OF_LIGHT_M_S / F2_HZ);
        let iono_ratio = (F1_HZ / F2_HZ).powi(2);
        let sat_err: Vec<f64> = self
            .ephemerides
            .iter()
            .map(|_| 0.05 * self.rng.normal())
            .collect();
        let mut out = BTreeMap::new();
        self.last_elevations.clear();
        for si in 0..self.layout.stations.len() {
            let st = &mut self.stations[si];
            if k > 0 {
                st.clock_m += 0.3 * self.rng.normal();
            }
            let (clock_m, geodetic) = (st.clock_m, st.geodetic);
            let zwd_m = st.zwd_m + 0.01 * (t_rel / 9000.0 + si as f64).sin();
            let station = &self.layout.stations[si];
            let pos = station.pos_ecef_m;
            let t_rx = time.add_s(-clock_m / SPEED_OF_LIGHT_M_S);
            let mut sats = Vec::new();
            for (ei, eph) in self.ephemerides.iter().enumerate() {
                let Ok(g) = geometry(eph, pos, t_rx) else {
                    continue;
                };
                let el = g.elevation_rad;
                let sat = eph.sat();
                if el < 2f64.to_radians() {
                    self.truth.remove(&(si, sat));
                    continue;
                }
                self.last_elevations.insert((si, sat), el);
                let a = &self.atmos[ei];
                let drift = 1.0 + 0.2 * (t_rel / 7000.0 + f64::from(sat.prn)).sin();
                let iono_v = a.iono_vertical_m * drift
                    + a.iono_gradient_m_per_km[0] * station.east_km
                    + a.iono_gradient_m_per_km[1] * station.north_km;
                let map_iono = 1.0 / (1.0 - (0.94 * el.cos()).powi(2)).sqrt();
                let i1 = iono_v * map_iono;
                let i2 = i1 * iono_ratio;
                let tropo =
                    tropo_slant_m(geodetic, el, doy) + zwd_m * niell_mapping(geodetic, el, doy).wet;
                let common = g.range_m + clock_m - SPEED_OF_LIGHT_M_S * g.state.clock_bias_s
                    + tropo
                    + sat_err[ei];
                let rng = &mut self.rng;
                let mut lli = false;
                let n = self.truth.entry((si, sat)).or_insert_with(|| {
                    [
                        rng.int(-1_000_000, 1_000_000),
                        rng.int(-1_000_000, 1_000_000),
                    ]
                });
                if let Some(d) = self.pending_slips.remove(&(si, sat)) {
                    n[0] += d[0];
                    n[1] += d[1];
                    lli = true;
                }
                let sigma_phase = self.opts.phase_sigma_m / el.sin().sqrt();
                let phase1 = (common - i1 + sigma_phase * rng.normal()) / lam1 + n[0] as f64;
                let phase2 = (common - i2 + sigma_phase * rng.normal()) / lam2 + n[1] as f64;
                let code1 = common + i1 + self.opts.code_sigma_m * rng.normal();
                let code2 = common + i2 + self.opts.code_sigma_m * rng.normal();
                let signal = |code, p: f64, phi: f64| SignalObs {
                    code,
                    pseudorange_m: Some(p),
                    phase_cycles: Some(phi),
                    doppler_hz: None,
                    cnr_dbhz: Some(45.0),
                    lock_s: None,
                    half_cycle: false,
                    loss_of_lock: lli,
                };
                sats.push(SatObs {
                    sat,
                    glo_channel: None,
                    signals: vec![signal(SIG1, code1, phase1), signal(SIG2, code2, phase2)],
                });
            }
            sats.sort_by_key(|s| s.sat);
            out.insert(
                station.id.clone(),
                ObsEpoch {
                    time,
                    station_id: si as u16,
                    sats,
                },
            );
        }
        (time, out)
    }

    /// Smallest elevation of any satellite at any station at the last epoch,
    /// radians, and the number of satellites seen by every station.
    pub fn visibility(&self) -> (f64, usize) {
        let min = self
            .last_elevations
            .values()
            .copied()
            .fold(f64::INFINITY, f64::min);
        let n_st = self.layout.stations.len();
        let mut count: BTreeMap<Sat, usize> = BTreeMap::new();
        for (_, sat) in self.last_elevations.keys() {
            *count.entry(*sat).or_insert(0) += 1;
        }
        let everywhere: BTreeSet<Sat> = count
            .into_iter()
            .filter(|(_, c)| *c == n_st)
            .map(|(s, _)| s)
            .collect();
        (min, everywhere.len())
    }
}
