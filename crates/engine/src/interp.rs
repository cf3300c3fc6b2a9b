//! User corrections: the leveled corrections of a network's stations
//! interpolated at a user position u (DESIGN §2.3; Song, Park & Kee 2013,
//! eqs. 4–5):
//!
//! `δφ_u = δφ_C + Σ_k w_k (δφ_k − δφ_C)` (eq. 4), the same for δρ, with
//! weights over the network's stations (master C included) that sum to one:
//!
//! - inverse distance (eq. 5): `w_k = (1/d_k) / Σ_j (1/d_j)`, d the
//!   horizontal distance from u;
//! - linear: the least-squares plane through the stations in local
//!   east/north coordinates, evaluated at u — `w_k = 1/n + (p_k − p̄)ᵀ S⁻¹
//!   (u − p̄)`, S the scatter matrix of the station positions about their
//!   centroid p̄; for three stations these are the barycentric coordinates
//!   of u.
//!
//! A user within `at_station_m` (horizontally) of a station gets that
//! station's corrections exactly (with the troposphere moved to the user's
//! height when it differs). Ill-conditioned geometry is detected by the spread
//! ratio `√(λ_min/λ_max)` of S (0 for stations on a line, 1 for an even
//! spread; a triangle's ratio is small when it is a sliver): below
//! `min_spread_ratio` the plane gives way to piecewise-linear interpolation
//! along the major axis of S ("along-line" weights: the two stations whose
//! coordinates along the axis bracket the user's, beyond the ends linear
//! extrapolation from the two end stations), and any linear solution whose
//! largest |w| exceeds `max_abs_weight` (a user far outside the stations)
//! gives way to inverse distance, whose weights lie in 0..1.
//!
//! The weights are the same for every satellite of a signal, and a
//! satellite is served only when every contributing station has it, so
//! between-satellite differences keep their meaning (terms common to the
//! satellites of one station, such as its receiver clock, cancel).
//!
//! Troposphere: the model value each station's corrections contain
//! (`tropo_m`, Saastamoinen + Niell at the station's height and elevation)
//! is taken out before interpolating and the model at the user's own
//! position and elevation angle is put back, so that height differences
//! between stations and user do not become interpolation errors.
//!
//! A station whose corrections are older than the snapshot (late) is
//! extrapolated with its rates up to `max_age_s`; older, it is left out.
//!
//! Everything but the weights and the user's troposphere is the same for
//! every user of a network at one epoch: [`NetworkEpoch`] holds it (the
//! usable stations, each signal as the network serves it from all of
//! them), built once per (network, epoch) and shared
//! ([`crate::geometry::EpochGeometry`], [`interpolate_with_geometry`]).

use crate::geometry::EpochGeometry;
use crate::snapshot::{LevelStatus, SignalSnapshot, Snapshot, StationSnapshot};
use crate::EngineError;
use cnrtk_gnss::atmosphere::{fractional_day_of_year, TropoSite};
use cnrtk_gnss::coord::{ecef_to_geodetic, sub, Geodetic};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, Sat, SignalCode, System};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::sync::Arc;

/// Interpolation method (config `engine.interpolation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InterpolationMethod {
    /// Paper eq. 5.
    InverseDistance,
    /// Plane / barycentric, with the fallbacks of the module doc.
    Linear,
}

/// Options of the user interpolation.
#[derive(Debug, Clone, PartialEq)]
pub struct InterpOptions {
    pub method: InterpolationMethod,
    /// Spread ratio below which the plane is ill-conditioned.
    pub min_spread_ratio: f64,
    /// Largest |weight| a linear solution may have.
    pub max_abs_weight: f64,
    /// A user this close (horizontally) to a station takes its corrections, metres.
    pub at_station_m: f64,
    /// Late stations are extrapolated up to this age, seconds.
    pub max_age_s: f64,
    /// Take the troposphere model out before and put it back at the user.
    pub tropo_restore: bool,
}

impl Default for InterpOptions {
    fn default() -> Self {
        InterpOptions {
            method: InterpolationMethod::Linear,
            min_spread_ratio: 0.2,
            max_abs_weight: 2.0,
            at_station_m: 1.0,
            max_age_s: 10.0,
            tropo_restore: true,
        }
    }
}

/// Which rule produced the weights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightKind {
    /// The user is at a station: weight 1 there.
    AtStation,
    InverseDistance,
    /// Least-squares plane (barycentric for three stations).
    Plane,
    /// Piecewise linear along the stations' major axis.
    AlongLine,
}

/// Station weights for one user position.
#[derive(Debug, Clone, PartialEq)]
pub struct Weights {
    pub kind: WeightKind,
    /// Weight per station; they sum to one.
    pub by_station: BTreeMap<String, f64>,
    /// `√(λ_min/λ_max)` of the stations' horizontal scatter (0 for fewer
    /// than three stations).
    pub spread_ratio: f64,
    /// The configured method could not be used as is.
    pub fell_back: bool,
}

/// Horizontal scatter of points about their centroid: centroid, scatter
/// matrix `[sxx, sxy, syy]`.
fn scatter(points: &[[f64; 2]]) -> ([f64; 2], [f64; 3]) {
    let n = points.len() as f64;
    let c = [
        points.iter().map(|p| p[0]).sum::<f64>() / n,
        points.iter().map(|p| p[1]).sum::<f64>() / n,
    ];
    let mut s = [0.0; 3];
    for p in points {
        let (x, y) = (p[0] - c[0], p[1] - c[1]);
        s[0] += x * x;
        s[1] += x * y;
        s[2] += y * y;
    }
    (c, s)
}

/// Eigenvalues (max, min) and the unit eigenvector of the largest, of a
/// symmetric 2×2 `[a, b, d]`.
fn eigen2(s: [f64; 3]) -> (f64, f64, [f64; 2]) {
    let [a, b, d] = s;
    let mean = 0.5 * (a + d);
    let r = (0.25 * (a - d) * (a - d) + b * b).sqrt();
    let (hi, lo) = (mean + r, mean - r);
    let v = if b.abs() > 1e-12 * (a.abs() + d.abs()).max(f64::MIN_POSITIVE) {
        [hi - d, b]
    } else if a >= d {
        [1.0, 0.0]
    } else {
        [0.0, 1.0]
    };
    let nv = (v[0] * v[0] + v[1] * v[1]).sqrt();
    (hi, lo.max(0.0), [v[0] / nv, v[1] / nv])
}

/// Piecewise-linear weights along a line: stations at coordinates `s`,
/// the user at `su`, written to `w`. Between stations, the two that
/// bracket the user (the nearest on each side); beyond the ends, linear
/// extrapolation from the two end stations. `false` when all stations
/// share one coordinate.
fn along_line(s: &[f64], su: f64, order: &mut Vec<usize>, w: &mut Vec<f64>) -> bool {
    order.clear();
    order.extend(0..s.len());
    order.sort_by(|&a, &b| s[a].total_cmp(&s[b]));
    let (Some(&first), Some(&last)) = (order.first(), order.last()) else {
        return false;
    };
    if s[last] - s[first] <= 0.0 {
        return false;
    }
    // The pair (i, j), s[i] < s[j], whose segment holds (or, beyond the
    // ends, is nearest to) the user.
    let pair = if su <= s[first] {
        order
            .iter()
            .find(|&&k| s[k] > s[first])
            .map(|&j| (first, j))
    } else if su >= s[last] {
        order
            .iter()
            .rev()
            .find(|&&k| s[k] < s[last])
            .map(|&i| (i, last))
    } else {
        let i = order.iter().rev().find(|&&k| s[k] <= su);
        let j = order.iter().find(|&&k| s[k] > su);
        i.zip(j).map(|(&i, &j)| (i, j))
    };
    let Some((i, j)) = pair else {
        return false;
    };
    let wj = (su - s[i]) / (s[j] - s[i]);
    w.clear();
    w.resize(s.len(), 0.0);
    w[i] = 1.0 - wj;
    w[j] = wj;
    true
}

fn bounded(w: &[f64], max_abs: f64) -> bool {
    w.iter().all(|x| x.is_finite() && x.abs() <= max_abs)
}

/// A user position prepared for the interpolation: its geodetic
/// coordinates, local axes and troposphere model, computed once per
/// position (a session keeps it while its user stays put).
#[derive(Debug, Clone, PartialEq)]
pub struct UserSite {
    pub ecef_m: [f64; 3],
    pub geodetic: Geodetic,
    /// The local vertical, a unit vector (ECEF).
    pub up: [f64; 3],
    /// sin, cos of latitude and longitude.
    sin_lat: f64,
    cos_lat: f64,
    sin_lon: f64,
    cos_lon: f64,
    tropo: TropoSite,
}

impl UserSite {
    pub fn new(ecef_m: [f64; 3]) -> UserSite {
        let geodetic = ecef_to_geodetic(ecef_m);
        let (sin_lat, cos_lat) = geodetic.lat_rad.sin_cos();
        let (sin_lon, cos_lon) = geodetic.lon_rad.sin_cos();
        UserSite {
            ecef_m,
            geodetic,
            up: [cos_lat * cos_lon, cos_lat * sin_lon, sin_lat],
            sin_lat,
            cos_lat,
            sin_lon,
            cos_lon,
            tropo: TropoSite::new(geodetic),
        }
    }

    /// East, north of the ECEF vector `d_ecef_m` here (as
    /// [`cnrtk_gnss::coord::ecef_to_enu`], same arithmetic).
    fn east_north(&self, d_ecef_m: [f64; 3]) -> [f64; 2] {
        let (sinp, cosp, sinl, cosl) = (self.sin_lat, self.cos_lat, self.sin_lon, self.cos_lon);
        let [dx, dy, dz] = d_ecef_m;
        [
            -sinl * dx + cosl * dy,
            -sinp * cosl * dx - sinp * sinl * dy + cosp * dz,
        ]
    }
}

/// Working memory of the weights.
#[derive(Debug, Clone, Default)]
struct WeightScratch {
    en: Vec<[f64; 2]>,
    dist: Vec<f64>,
    along: Vec<f64>,
    order: Vec<usize>,
}

/// The weights of stations at `positions` (ECEF) for the user at `site`,
/// written to `w` (one per station, same order): which rule, spread ratio,
/// whether the configured method fell back.
fn weights_into(
    site: &UserSite,
    positions: &[[f64; 3]],
    opts: &InterpOptions,
    sc: &mut WeightScratch,
    w: &mut Vec<f64>,
) -> (WeightKind, f64, bool) {
    w.clear();
    // East/north of each station relative to the user.
    let en = &mut sc.en;
    en.clear();
    en.extend(
        positions
            .iter()
            .map(|p| site.east_north(sub(*p, site.ecef_m))),
    );
    if en.is_empty() {
        return (WeightKind::InverseDistance, 0.0, false);
    }
    let dist = &mut sc.dist;
    dist.clear();
    dist.extend(en.iter().map(|p| p[0].hypot(p[1])));
    let (centroid, s) = scatter(en);
    let (hi, lo, axis) = eigen2(s);
    let spread_ratio = if en.len() >= 3 && hi > 0.0 {
        (lo / hi).sqrt()
    } else {
        0.0
    };
    // At a station (the nearest, first by name on a tie).
    let nearest = dist
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, d)| (i, *d));
    if let Some((i, d)) = nearest {
        if d <= opts.at_station_m {
            w.resize(en.len(), 0.0);
            w[i] = 1.0;
            return (WeightKind::AtStation, spread_ratio, false);
        }
    }
    let idw = |w: &mut Vec<f64>| {
        w.clear();
        w.extend(dist.iter().map(|d| 1.0 / d));
        let sum: f64 = w.iter().sum();
        for x in w.iter_mut() {
            *x /= sum;
        }
    };
    if opts.method == InterpolationMethod::InverseDistance {
        idw(w);
        return (WeightKind::InverseDistance, spread_ratio, false);
    }
    let n = en.len() as f64;
    // The user sits at the ENU origin: its offset from the centroid is −p̄.
    let u = [-centroid[0], -centroid[1]];
    if en.len() >= 3 && spread_ratio >= opts.min_spread_ratio {
        let det = s[0] * s[2] - s[1] * s[1];
        if det > 0.0 {
            // S⁻¹ (u − p̄).
            let z = [
                (s[2] * u[0] - s[1] * u[1]) / det,
                (-s[1] * u[0] + s[0] * u[1]) / det,
            ];
            w.extend(
                en.iter()
                    .map(|p| 1.0 / n + (p[0] - centroid[0]) * z[0] + (p[1] - centroid[1]) * z[1]),
            );
            if bounded(w, opts.max_abs_weight) {
                return (WeightKind::Plane, spread_ratio, false);
            }
        }
    }
    if en.len() >= 2 && hi > 0.0 {
        let along = |p: [f64; 2]| p[0] * axis[0] + p[1] * axis[1];
        let su = along(u);
        let sk = &mut sc.along;
        sk.clear();
        sk.extend(
            en.iter()
                .map(|p| along([p[0] - centroid[0], p[1] - centroid[1]])),
        );
        if along_line(sk, su, &mut sc.order, w) && bounded(w, opts.max_abs_weight) {
            return (WeightKind::AlongLine, spread_ratio, true);
        }
    }
    idw(w);
    (WeightKind::InverseDistance, spread_ratio, true)
}

/// The weights of `stations` (name → ECEF antenna position) for a user at
/// `user_ecef_m`. Empty when there are no stations.
pub fn station_weights(
    user_ecef_m: [f64; 3],
    stations: &BTreeMap<String, [f64; 3]>,
    opts: &InterpOptions,
) -> Weights {
    let positions: Vec<[f64; 3]> = stations.values().copied().collect();
    let mut w = Vec::new();
    let (kind, spread_ratio, fell_back) = weights_into(
        &UserSite::new(user_ecef_m),
        &positions,
        opts,
        &mut WeightScratch::default(),
        &mut w,
    );
    Weights {
        kind,
        by_station: stations.keys().cloned().zip(w).collect(),
        spread_ratio,
        fell_back,
    }
}

/// The interpolated correction of one satellite signal at the user.
#[derive(Debug, Clone, PartialEq)]
pub struct UserCorrection {
    pub sat: Sat,
    pub signal: SignalCode,
    /// δρ_u with the troposphere model at the user, metres.
    pub code_m: Option<f64>,
    /// δφ_u with the troposphere model at the user, metres.
    pub phase_m: Option<f64>,
    pub code_rate_m_s: Option<f64>,
    pub phase_rate_m_s: Option<f64>,
    pub wavelength_m: Option<f64>,
    /// Elevation at the user, radians.
    pub elevation_rad: f64,
    /// Troposphere model at the user (contained in the corrections), metres.
    pub tropo_m: f64,
    pub iode: u32,
    /// Some contributing station's phase is not continuous with the previous epoch.
    pub slip: bool,
    /// Shortest lock time of the contributing stations, seconds.
    pub lock_s: f64,
    /// Worst level status of the contributing stations.
    pub level: LevelStatus,
    /// The contributing stations with their N̂ (cycles): what the phase
    /// level of this correction is made of.
    pub ambiguities: Vec<(String, Option<i64>)>,
}

/// The user corrections of one epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct UserCorrections {
    pub time: GpsTime,
    pub network: String,
    pub weights: Weights,
    /// Sorted by (satellite, signal).
    pub corrections: Vec<UserCorrection>,
}

/// The contributing stations of a served signal with their N̂ (cycles),
/// shared between the users of a network epoch.
pub type LevelMakeup = Arc<[(Arc<str>, Option<i64>)]>;

/// [`UserCorrection`] as the allocation-free interpolation gives it
/// ([`interpolate_into`]): the make-up of its level by index into the
/// network epoch's (`CorrectionsBuf::makeups`).
#[derive(Debug, Clone, PartialEq)]
pub struct SignalCorrection {
    pub sat: Sat,
    pub signal: SignalCode,
    pub code_m: Option<f64>,
    pub phase_m: Option<f64>,
    pub code_rate_m_s: Option<f64>,
    pub phase_rate_m_s: Option<f64>,
    pub wavelength_m: Option<f64>,
    /// Sine of the elevation at the user.
    pub sin_elevation: f64,
    pub tropo_m: f64,
    pub iode: u32,
    pub slip: bool,
    pub lock_s: f64,
    pub level: LevelStatus,
    /// Index of the contributing stations with their N̂ in the make-ups
    /// of the corrections' network epoch.
    pub makeup: usize,
}

impl SignalCorrection {
    /// Elevation at the user, radians.
    pub fn elevation_rad(&self) -> f64 {
        self.sin_elevation.clamp(-1.0, 1.0).asin()
    }

    /// The same correction with its own copy of the level's make-up
    /// (from `makeups`, those of its network epoch).
    pub fn to_user_correction(&self, makeups: &[LevelMakeup]) -> UserCorrection {
        UserCorrection {
            sat: self.sat,
            signal: self.signal,
            code_m: self.code_m,
            phase_m: self.phase_m,
            code_rate_m_s: self.code_rate_m_s,
            phase_rate_m_s: self.phase_rate_m_s,
            wavelength_m: self.wavelength_m,
            elevation_rad: self.elevation_rad(),
            tropo_m: self.tropo_m,
            iode: self.iode,
            slip: self.slip,
            lock_s: self.lock_s,
            level: self.level,
            ambiguities: makeups
                .get(self.makeup)
                .map(|m| m.iter().map(|(n, a)| (n.to_string(), *a)).collect())
                .unwrap_or_default(),
        }
    }

    /// From a [`UserCorrection`], with its make-up at `makeup`.
    pub fn from_user_correction(c: &UserCorrection, makeup: usize) -> SignalCorrection {
        SignalCorrection {
            sat: c.sat,
            signal: c.signal,
            code_m: c.code_m,
            phase_m: c.phase_m,
            code_rate_m_s: c.code_rate_m_s,
            phase_rate_m_s: c.phase_rate_m_s,
            wavelength_m: c.wavelength_m,
            sin_elevation: c.elevation_rad.sin(),
            tropo_m: c.tropo_m,
            iode: c.iode,
            slip: c.slip,
            lock_s: c.lock_s,
            level: c.level,
            makeup,
        }
    }
}

/// The make-up of a [`UserCorrection`]'s level, shared.
pub fn makeup_of(c: &UserCorrection) -> LevelMakeup {
    c.ambiguities
        .iter()
        .map(|(n, a)| (Arc::from(n.as_str()), *a))
        .collect()
}

/// Per satellite and IODE: sine of the elevation and the troposphere at
/// the user (`None`: no geometry).
type SatAtUser = (Sat, u32, Option<(f64, f64)>);

/// The user corrections of one epoch, as a buffer reused from epoch to
/// epoch (and between users: one per thread will do) so that the
/// interpolation allocates nothing in the steady state
/// ([`interpolate_into`]).
#[derive(Debug, Clone, Default)]
pub struct CorrectionsBuf {
    /// The epoch of the last interpolation.
    pub time: Option<GpsTime>,
    pub kind: Option<WeightKind>,
    pub spread_ratio: f64,
    pub fell_back: bool,
    /// The usable stations, by name, and their weights (same order).
    pub stations: Vec<Arc<str>>,
    pub weights: Vec<f64>,
    /// Sorted by (satellite, signal).
    pub corrections: Vec<SignalCorrection>,
    /// The level make-ups of the network epoch (`SignalCorrection::makeup`).
    pub makeups: Arc<[LevelMakeup]>,
    scratch: WeightScratch,
    sats: Vec<SatAtUser>,
}

impl CorrectionsBuf {
    /// The corrections as [`UserCorrections`] of `network` (copies).
    pub fn to_user_corrections(&self, network: &str) -> UserCorrections {
        UserCorrections {
            time: self.time.unwrap_or(GpsTime::new(0, 0.0)),
            network: network.to_string(),
            weights: Weights {
                kind: self.kind.unwrap_or(WeightKind::InverseDistance),
                by_station: self
                    .stations
                    .iter()
                    .map(|n| n.to_string())
                    .zip(self.weights.iter().copied())
                    .collect(),
                spread_ratio: self.spread_ratio,
                fell_back: self.fell_back,
            },
            corrections: self
                .corrections
                .iter()
                .map(|c| c.to_user_correction(&self.makeups))
                .collect(),
        }
    }
}

/// A station's signal brought to the snapshot time (extrapolated when the
/// station is late); `None` where it cannot be.
fn at_time(st: &StationSnapshot, s: &SignalSnapshot, t: GpsTime) -> (Option<f64>, Option<f64>) {
    let age = t - st.time;
    if age == 0.0 {
        return (s.code_m, s.phase_m);
    }
    let ex = |v: Option<f64>, r: Option<f64>| Some(v? + r? * age);
    (
        ex(s.code_m, s.code_rate_m_s),
        ex(s.phase_m, s.phase_rate_m_s),
    )
}

/// Weighted sum of per-station values, `None` if any is missing.
fn weighted(values: &[Option<f64>], w: &[f64]) -> Option<f64> {
    let mut sum = 0.0;
    for (v, w) in values.iter().zip(w) {
        sum += (*v)? * w;
    }
    Some(sum)
}

/// The user's elevation of a satellite from its broadcast ephemeris (the
/// IODE the corrections were made with, else the store's choice), with
/// light time: the sine of the elevation.
fn exact_elevation(
    store: &EphemerisStore,
    user_ecef_m: [f64; 3],
    t: GpsTime,
    sat: Sat,
    iode: u32,
) -> Option<f64> {
    let eph = store
        .find_iode(sat, iode)
        .or_else(|| store.select(sat, t))?;
    geometry(eph, user_ecef_m, t)
        .ok()
        .map(|g| g.elevation_rad.sin())
}

/// Interpolates the corrections of `network` in `snapshot` at `user_ecef_m`,
/// the user's elevation angles from the broadcast ephemeris of each
/// satellite (the IODE the corrections were made with).
pub fn interpolate(
    snapshot: &Snapshot,
    network: &str,
    user_ecef_m: [f64; 3],
    store: &EphemerisStore,
    opts: &InterpOptions,
) -> Result<UserCorrections, EngineError> {
    let mut out = CorrectionsBuf::default();
    interpolate_into(
        snapshot,
        network,
        &UserSite::new(user_ecef_m),
        store,
        None,
        opts,
        &mut out,
    )?;
    Ok(out.to_user_corrections(network))
}

/// As [`interpolate`], the user's elevation of a satellite (given its IODE)
/// from `elevation_at_user`; satellites it gives `None` for are left out.
pub fn interpolate_with(
    snapshot: &Snapshot,
    network: &str,
    user_ecef_m: [f64; 3],
    elevation_at_user: &dyn Fn(Sat, u32) -> Option<f64>,
    opts: &InterpOptions,
) -> Result<UserCorrections, EngineError> {
    Ok(NetworkEpoch::new(snapshot, network, opts)?.interpolate(
        user_ecef_m,
        elevation_at_user,
        opts,
    ))
}

/// As [`interpolate`], with the per-epoch work shared between users from
/// `shared` (built from this `snapshot` and `store`): the network's served
/// signals and the satellites' states at the epoch, from which each user's
/// range and elevation are a cheap correction ([`crate::geometry`]). Falls
/// back to [`interpolate`] when `shared` is of another epoch or was built
/// with other `max_age_s`/`tropo_restore` options.
pub fn interpolate_with_geometry(
    snapshot: &Snapshot,
    network: &str,
    user_ecef_m: [f64; 3],
    store: &EphemerisStore,
    shared: &EpochGeometry,
    opts: &InterpOptions,
) -> Result<UserCorrections, EngineError> {
    let mut out = CorrectionsBuf::default();
    interpolate_into(
        snapshot,
        network,
        &UserSite::new(user_ecef_m),
        store,
        Some(shared),
        opts,
        &mut out,
    )?;
    Ok(out.to_user_corrections(network))
}

/// The interpolation behind [`interpolate`] (`shared` `None`) and
/// [`interpolate_with_geometry`], into `out`, allocating nothing in the
/// steady state when `shared` fits (else the network epoch is built here).
/// The user's elevations come from `shared`'s satellite states where it
/// has the satellite (`up · ρ̂` for their sine,
/// [`crate::geometry::SatLook::sin_elevation`]), else from the broadcast
/// ephemeris.
pub fn interpolate_into(
    snapshot: &Snapshot,
    network: &str,
    site: &UserSite,
    store: &EphemerisStore,
    shared: Option<&EpochGeometry>,
    opts: &InterpOptions,
    out: &mut CorrectionsBuf,
) -> Result<(), EngineError> {
    let t = snapshot.time;
    let user = site.ecef_m;
    let (Some(shared), Some(net)) = (
        shared,
        shared.and_then(|g| g.network(snapshot.time, network, opts)),
    ) else {
        let net = NetworkEpoch::new(snapshot, network, opts)?;
        net.interpolate_into(
            site,
            &mut |sat, iode| exact_elevation(store, user, t, sat, iode),
            opts,
            out,
        );
        return Ok(());
    };
    let net = net.as_ref().map_err(Clone::clone)?;
    let mut at_user = |sat: Sat, iode: u32| match shared.sat(sat, iode) {
        Some(s) => s.look(user).map(|l| l.sin_elevation(site.up)),
        None => exact_elevation(store, user, t, sat, iode),
    };
    net.interpolate_into(site, &mut at_user, opts, out);
    Ok(())
}

/// One satellite signal as a network serves it at the epoch, from every
/// usable station (in the order of [`NetworkEpoch`]'s stations): what the
/// interpolation needs that does not depend on the user.
#[derive(Debug, Clone, PartialEq)]
struct ServedSignal {
    sat: Sat,
    signal: SignalCode,
    iode: u32,
    wavelength_m: Option<f64>,
    /// At the snapshot time, the troposphere model taken out (when restored).
    codes_m: Vec<Option<f64>>,
    phases_m: Vec<Option<f64>>,
    code_rates_m_s: Vec<Option<f64>>,
    phase_rates_m_s: Vec<Option<f64>>,
    slip: bool,
    lock_s: f64,
    level: LevelStatus,
}

/// The part of a network's interpolation at one epoch that is the same for
/// every user: the usable stations (fresh, master required) and each
/// satellite signal as the network serves it from all of them
/// (`NetworkSnapshot::signal`, extrapolated to the epoch, the troposphere
/// model taken out). Built once per (network, epoch), it is shared by all
/// users of the network.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkEpoch {
    time: GpsTime,
    /// Fractional day of year of the epoch (Niell).
    day_of_year: f64,
    network: String,
    /// Usable stations' names and positions, by name.
    names: Vec<Arc<str>>,
    positions: Vec<[f64; 3]>,
    signals: Vec<ServedSignal>,
    /// Per served signal, the contributing stations with their N̂.
    makeups: Arc<[LevelMakeup]>,
    /// The options the signals were prepared with.
    max_age_s: f64,
    tropo_restore: bool,
}

impl NetworkEpoch {
    /// The served signals of `network` in `snapshot`; an error when the
    /// network is unknown or its master's corrections are missing or older
    /// than `opts.max_age_s`.
    pub fn new(
        snapshot: &Snapshot,
        network: &str,
        opts: &InterpOptions,
    ) -> Result<NetworkEpoch, EngineError> {
        let t = snapshot.time;
        let net = snapshot
            .networks
            .get(network)
            .ok_or_else(|| EngineError::UnknownNetwork {
                network: network.to_string(),
            })?;
        // The stations usable at t (master required).
        let mut usable: BTreeMap<&str, &StationSnapshot> = BTreeMap::new();
        for name in net.stations() {
            let fresh = snapshot.stations.get(name).filter(|st| {
                let age = t - st.time;
                (0.0..=opts.max_age_s).contains(&age)
            });
            match fresh {
                Some(st) => {
                    usable.insert(name, st);
                }
                None if name == net.master => {
                    return Err(EngineError::StationMissing {
                        network: network.to_string(),
                        station: name.to_string(),
                    })
                }
                None => {}
            }
        }
        let names: Vec<Arc<str>> = usable.keys().map(|n| Arc::from(*n)).collect();
        let positions: Vec<[f64; 3]> = usable.values().map(|st| st.pos_ecef_m).collect();
        let master = usable
            .get(net.master.as_str())
            .expect("the master is in the usable set (checked above)");
        let mut signals = Vec::new();
        let mut makeups: Vec<LevelMakeup> = Vec::new();
        for (&(sat, signal), ms) in &master.signals {
            if net.withheld.contains(&sat) {
                continue;
            }
            // Every contributing station must have the signal, on the same
            // orbit. Each as the network serves it (on the network's or the
            // common level).
            let per: Option<Vec<Cow<'_, SignalSnapshot>>> = usable
                .iter()
                .map(|(name, st)| {
                    st.signals
                        .get(&(sat, signal))
                        .filter(|s| s.iode == ms.iode)
                        .map(|s| net.signal(name, (sat, signal), s))
                })
                .collect();
            let Some(per) = per else { continue };
            let mut codes_m = Vec::with_capacity(per.len());
            let mut phases_m = Vec::with_capacity(per.len());
            for (st, s) in usable.values().zip(&per) {
                let (c, p) = at_time(st, s, t);
                let tropo = if opts.tropo_restore { s.tropo_m } else { 0.0 };
                codes_m.push(c.map(|c| c - tropo));
                phases_m.push(p.map(|p| p - tropo));
            }
            // A weighted sum is missing when any of its values is.
            if codes_m.iter().any(Option::is_none) && phases_m.iter().any(Option::is_none) {
                continue;
            }
            signals.push(ServedSignal {
                sat,
                signal,
                iode: ms.iode,
                wavelength_m: ms.wavelength_m,
                codes_m,
                phases_m,
                code_rates_m_s: per.iter().map(|s| s.code_rate_m_s).collect(),
                phase_rates_m_s: per.iter().map(|s| s.phase_rate_m_s).collect(),
                slip: per.iter().any(|s| s.slip),
                lock_s: per.iter().map(|s| s.lock_s).fold(f64::INFINITY, f64::min),
                level: per
                    .iter()
                    .map(|s| s.level)
                    .max()
                    .unwrap_or(LevelStatus::Float),
            });
            makeups.push(
                names
                    .iter()
                    .zip(&per)
                    .map(|(n, s)| (n.clone(), s.ambiguity_cycles))
                    .collect(),
            );
        }
        Ok(NetworkEpoch {
            time: t,
            day_of_year: fractional_day_of_year(t),
            network: network.to_string(),
            names,
            positions,
            signals,
            makeups: makeups.into(),
            max_age_s: opts.max_age_s,
            tropo_restore: opts.tropo_restore,
        })
    }

    /// The epoch.
    pub fn time(&self) -> GpsTime {
        self.time
    }

    /// Whether this was prepared with the options of `opts` that matter
    /// before the user is known.
    pub fn prepared_for(&self, opts: &InterpOptions) -> bool {
        self.max_age_s == opts.max_age_s && self.tropo_restore == opts.tropo_restore
    }

    /// The user corrections at `user_ecef_m`, the user's elevation of a
    /// satellite (given its IODE) from `elevation_at_user` (satellites it
    /// gives `None` for are left out). `opts` should be those the network
    /// epoch was built with ([`Self::prepared_for`]); its weighting options
    /// are taken from here.
    pub fn interpolate(
        &self,
        user_ecef_m: [f64; 3],
        elevation_at_user: &dyn Fn(Sat, u32) -> Option<f64>,
        opts: &InterpOptions,
    ) -> UserCorrections {
        let mut out = CorrectionsBuf::default();
        self.interpolate_into(
            &UserSite::new(user_ecef_m),
            &mut |sat, iode| elevation_at_user(sat, iode).map(f64::sin),
            opts,
            &mut out,
        );
        out.to_user_corrections(&self.network)
    }

    /// As [`Self::interpolate`], into `out` (no allocation in the steady
    /// state); `at_user` gives the sine of a satellite's elevation at the
    /// user (asked once per satellite and IODE).
    pub fn interpolate_into(
        &self,
        site: &UserSite,
        at_user: &mut dyn FnMut(Sat, u32) -> Option<f64>,
        opts: &InterpOptions,
        out: &mut CorrectionsBuf,
    ) {
        let (kind, spread_ratio, fell_back) = weights_into(
            site,
            &self.positions,
            opts,
            &mut out.scratch,
            &mut out.weights,
        );
        out.time = Some(self.time);
        out.kind = Some(kind);
        out.spread_ratio = spread_ratio;
        out.fell_back = fell_back;
        out.stations.clone_from(&self.names);
        if !Arc::ptr_eq(&out.makeups, &self.makeups) {
            out.makeups = self.makeups.clone();
        }
        out.corrections.clear();
        out.sats.clear();
        let w = &out.weights;
        let tropo = self
            .tropo_restore
            .then(|| site.tropo.at_day(self.day_of_year));
        for (makeup, s) in self.signals.iter().enumerate() {
            // One orbit evaluation and troposphere per satellite, not per
            // signal.
            let at = match out.sats.iter().find(|e| e.0 == s.sat && e.1 == s.iode) {
                Some(e) => e.2,
                None => {
                    let at = at_user(s.sat, s.iode)
                        .map(|sin_el| (sin_el, tropo.as_ref().map_or(0.0, |d| d.slant_m(sin_el))));
                    out.sats.push((s.sat, s.iode, at));
                    at
                }
            };
            let Some((sin_el_u, tropo_u)) = at else {
                continue;
            };
            out.corrections.push(SignalCorrection {
                sat: s.sat,
                signal: s.signal,
                code_m: weighted(&s.codes_m, w).map(|v| v + tropo_u),
                phase_m: weighted(&s.phases_m, w).map(|v| v + tropo_u),
                code_rate_m_s: weighted(&s.code_rates_m_s, w),
                phase_rate_m_s: weighted(&s.phase_rates_m_s, w),
                wavelength_m: s.wavelength_m,
                sin_elevation: sin_el_u,
                tropo_m: tropo_u,
                iode: s.iode,
                slip: s.slip,
                lock_s: s.lock_s,
                level: s.level,
                makeup,
            });
        }
    }
}

/// The systems present in a set of user corrections, in order.
pub fn systems(corrections: &[UserCorrection]) -> Vec<System> {
    let mut v: Vec<System> = corrections.iter().map(|c| c.sat.system).collect();
    v.sort();
    v.dedup();
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigen_of_a_diagonal_and_a_rotated_line() {
        let (hi, lo, v) = eigen2([4.0, 0.0, 1.0]);
        assert_eq!((hi, lo), (4.0, 1.0));
        assert_eq!(v, [1.0, 0.0]);
        // Points on the line y = x: one eigenvalue zero, axis (1,1)/√2.
        let (_, s) = scatter(&[[0.0, 0.0], [1.0, 1.0], [3.0, 3.0]]);
        let (hi, lo, v) = eigen2(s);
        assert!(hi > 0.0 && lo.abs() < 1e-12);
        assert!((v[0] - v[1]).abs() < 1e-12 && (v[0] - 0.5f64.sqrt()).abs() < 1e-12);
    }
}
