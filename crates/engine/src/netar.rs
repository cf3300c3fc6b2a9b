//! Network ambiguity resolution inside each MAC network (DESIGN §2.2; Song,
//! Park & Kee 2013, §2): for every master C → auxiliary k baseline, the
//! integers of the double differences `∇Δ_{kC} δφ` of the compact
//! corrections (DESIGN §2.1, paper eq. 2), which equal the double-differenced
//! atmosphere and orbit errors plus λ times `∇Δ_{kC}(N − N̂)`.
//!
//! Conventions: Δ = auxiliary minus master, ∇ = satellite minus the
//! network's reference satellite. The integers reported are
//! `∇Δ_{kC} n` with `n = N − N̂` of each station's compact corrections, in
//! cycles of L1, and the wide-lane `∇Δ(n1 − n2)`; the L2 integer is their
//! difference. Adding the L1 (L2) integer of satellite i to the auxiliary's
//! N̂ of satellite i (relative to the reference) puts the auxiliary on the
//! master's level: then `∇Δ δφ` holds atmosphere and orbit error only.
//!
//! Method, per baseline:
//! 1. Wide lane: the Melbourne–Wübbena combination ([`crate::widelane`]) of
//!    the corrections, single-differenced between the stations and averaged
//!    over each continuous arc (reset at a slip at either station); the
//!    double difference of two arc means is rounded when its fraction is
//!    below `wl_max_frac_cycles` and its sigma below `wl_max_sigma_cycles`.
//!    A fixed wide lane whose average drifts beyond `wl_release_cycles` is
//!    released.
//! 2. Narrow lane: a Kalman filter on the ionosphere-free combination of the
//!    carrier corrections (troposphere model taken out), with the known
//!    coordinates already in the corrections. States: a residual zenith wet
//!    delay of each of the two stations (random walk, Niell wet mapping) and
//!    one between-station single-difference ambiguity per satellite (metres;
//!    double differences are formed in the observation model, as RTKLIB does,
//!    so that a change of reference satellite leaves the states alone). With
//!    the wide lane W fixed, the ionosphere-free ambiguity of a pair is
//!    `λ_NL·n1 + β·W` (`λ_NL = c/(f1+f2)`, `β = c·f2/(f1²−f2²)`), so the L1
//!    integer is searched by LAMBDA ([`crate::lambda::partial_fix`]) on the
//!    narrow-lane floats, validated by ratio and bootstrapped success rate,
//!    with partial fixing. Only pairs whose two ambiguity states are at
//!    least `nl_min_epochs` old (20 min by default; counted again after a
//!    release), whose float sigma is at most `nl_max_sigma_cycles`, whose
//!    float has moved less than `nl_max_drift_cycles` over the last
//!    `nl_stable_epochs` epochs and whose floats lie within
//!    `nl_max_frac_cycles` of the integers chosen are fixed: formal sigmas
//!    do not see the slowly varying troposphere, orbit and multipath errors
//!    of 100+ km baselines. (CatNet 2010-03-18, EBRE–GARR, 131 km: G27
//!    rising was fixed at 21° from a float 0.08 ± 0.12 cycles that was
//!    still drifting by 0.01 cycles per epoch towards the next integer,
//!    released 7 minutes later by the residual check and fixed one cycle
//!    apart at 34°, with no slip at either station.)
//! 3. Fix and hold: fixed pairs are fed back as tight pseudo-observations;
//!    a held pair whose prefit residual stays above `hold_residual_m` for
//!    `hold_release_epochs` epochs is released and its ambiguity restarted.
//!
//! The reference satellite is common to the network: the highest at the
//! master among satellites seen by all its stations, kept (hysteresis)
//! until it slips, sets or is `ref_hysteresis_rad` below the highest.
//! Changing it re-expresses the fixed integers through the new reference
//! when that one was fixed.
//!
//! GPS L1/L2 (or any two bands 1 and 2 of one CDMA system, see
//! [`NetArOptions::system`]); the two stations of a baseline must track the
//! same phase signals. Deterministic: ordered maps only, no clocks.

use crate::correction::Correction;
use crate::lambda::partial_fix;
use crate::widelane::{
    melbourne_wubbena_cycles, narrow_lane_wavelength_m, round_wide_lane, MwAverage,
};
use crate::EngineError;
use cnrtk_gnss::atmosphere::{fractional_day_of_year, niell_mapping};
use cnrtk_gnss::coord::{ecef_to_geodetic, norm, sub, Geodetic};
use cnrtk_gnss::{GpsTime, Sat, SignalCode, System};
use std::collections::{BTreeMap, BTreeSet};

/// One network: a master and its auxiliaries (station ids).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetworkDef {
    pub id: String,
    pub master: String,
    pub auxiliaries: Vec<String>,
}

/// Options of the network ambiguity resolution.
#[derive(Debug, Clone, PartialEq)]
pub struct NetArOptions {
    /// The satellite system resolved.
    pub system: System,
    /// Satellites below this elevation at either station stay out of the
    /// filter, radians.
    pub filter_mask_rad: f64,
    /// Integers are fixed only above this elevation at both stations, radians.
    pub ar_mask_rad: f64,
    /// Wide lane: largest fraction of a double-differenced average rounded, cycles.
    pub wl_max_frac_cycles: f64,
    /// Wide lane: largest sigma of a double-differenced average rounded, cycles.
    pub wl_max_sigma_cycles: f64,
    /// Wide lane: least number of epochs of both arcs before rounding.
    pub wl_min_epochs: u32,
    /// Wide lane: floor of the single-epoch MW sigma, cycles.
    pub wl_sigma_floor_cycles: f64,
    /// Wide lane: a fixed value is released when the average moves this far, cycles.
    pub wl_release_cycles: f64,
    /// Undifferenced carrier sigma `a` of `σ² = a² + b²/sin²(el)`, metres (L1).
    pub phase_sigma_a_m: f64,
    /// Undifferenced carrier sigma `b`, metres.
    pub phase_sigma_b_m: f64,
    /// Random walk of each residual zenith wet delay, m/√s.
    pub zwd_random_walk_m_sqrt_s: f64,
    /// Prior sigma of the residual zenith wet delays, metres.
    pub zwd_sigma_m: f64,
    /// Initial sigma of a new ambiguity state, metres.
    pub ambiguity_sigma_m: f64,
    /// L1 search: least epochs in the filter of a pair's two satellites
    /// (counted again from zero after a release: a state restarted from a
    /// residual that was too large must not be fixed from that residual).
    pub nl_min_epochs: u32,
    /// L1 search: floats farther than this from an integer are not
    /// candidates, and a LAMBDA solution that moves any float farther is
    /// refused, cycles.
    pub nl_max_frac_cycles: f64,
    /// L1 search: pairs whose formal float L1 sigma exceeds this are not
    /// candidates, cycles (a rising satellite's float carries the slowly
    /// varying errors of its low-elevation epochs; its formal sigma does
    /// not, so the ratio and success-rate tests alone pass too early).
    pub nl_max_sigma_cycles: f64,
    /// L1 search: the float L1 of a candidate must have stayed within
    /// `nl_max_drift_cycles` (largest minus smallest) over its last
    /// `nl_stable_epochs` epochs with the same reference and wide lane (a
    /// float still drifting is biased by an error that is changing: it is
    /// not fixed until it settles). 0 disables the test.
    pub nl_stable_epochs: u32,
    /// See `nl_stable_epochs`, cycles.
    pub nl_max_drift_cycles: f64,
    /// LAMBDA ratio threshold.
    pub min_ratio: f64,
    /// LAMBDA bootstrapped success-rate threshold.
    pub min_success: f64,
    /// Sigma of the hold pseudo-observations, metres.
    pub hold_sigma_m: f64,
    /// A held pair is suspect when its prefit residual exceeds this, metres.
    pub hold_residual_m: f64,
    /// Consecutive suspect epochs before a held pair is released.
    pub hold_release_epochs: u32,
    /// A float pair whose prefit residual exceeds this restarts, metres.
    pub outlier_m: f64,
    /// A satellite unseen for longer restarts, seconds.
    pub max_gap_s: f64,
    /// The reference satellite is kept until this far below the highest, radians.
    pub ref_hysteresis_rad: f64,
}

impl Default for NetArOptions {
    fn default() -> Self {
        NetArOptions {
            system: System::Gps,
            filter_mask_rad: 10f64.to_radians(),
            ar_mask_rad: 15f64.to_radians(),
            wl_max_frac_cycles: 0.25,
            wl_max_sigma_cycles: 0.1,
            wl_min_epochs: 10,
            wl_sigma_floor_cycles: 0.15,
            wl_release_cycles: 0.45,
            phase_sigma_a_m: 0.002,
            phase_sigma_b_m: 0.004,
            zwd_random_walk_m_sqrt_s: 1e-4,
            zwd_sigma_m: 0.1,
            ambiguity_sigma_m: 30.0,
            nl_min_epochs: 40,
            nl_max_frac_cycles: 0.2,
            nl_max_sigma_cycles: 0.1,
            nl_stable_epochs: 10,
            nl_max_drift_cycles: 0.05,
            min_ratio: 3.0,
            min_success: 0.999,
            hold_sigma_m: 0.001,
            hold_residual_m: 0.05,
            hold_release_epochs: 2,
            outlier_m: 1.0,
            max_gap_s: 150.0,
            ref_hysteresis_rad: 10f64.to_radians(),
        }
    }
}

/// How the L1 integer of a satellite pair stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum AmbiguityStatus {
    /// No validated L1 integer (the wide lane may be fixed).
    Float,
    /// Fixed by LAMBDA at this epoch.
    Fixed,
    /// Fixed earlier and held (still consistent with the residual checks).
    Held,
}

/// The double-differenced ambiguities of one satellite against the
/// reference on one baseline (Δ = auxiliary − master), cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct PairAmbiguity {
    pub sat: Sat,
    /// The lower elevation of the satellite at the two stations, radians.
    pub elevation_rad: f64,
    /// The double-differenced arc averages of Melbourne–Wübbena, wide-lane cycles.
    pub wide_lane_float_cycles: f64,
    /// Its sigma, cycles.
    pub wide_lane_sigma_cycles: f64,
    /// The fixed wide-lane integer `∇Δ(n1 − n2)`.
    pub wide_lane_cycles: Option<i64>,
    /// The float L1 ambiguity from the ionosphere-free filter given the
    /// fixed wide lane, L1 cycles (`None` without a fixed wide lane).
    pub l1_float_cycles: Option<f64>,
    /// Its sigma, L1 (= narrow-lane) cycles.
    pub l1_sigma_cycles: Option<f64>,
    /// The fixed L1 integer `∇Δ n1` (with [`AmbiguityStatus::Fixed`] or `Held`).
    pub l1_cycles: Option<i64>,
    pub status: AmbiguityStatus,
}

impl PairAmbiguity {
    /// The L2 integer `∇Δ n2 = ∇Δ n1 − wide lane`, when both are fixed.
    pub fn l2_cycles(&self) -> Option<i64> {
        Some(self.l1_cycles? - self.wide_lane_cycles?)
    }
}

/// The state of one master → auxiliary baseline at one epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselineAr {
    pub master: String,
    pub auxiliary: String,
    pub length_m: f64,
    /// The reference satellite of the pairs (the network's).
    pub reference: Option<Sat>,
    /// The phase signals used on bands 1 and 2.
    pub signals: Option<(SignalCode, SignalCode)>,
    /// One entry per satellite (other than the reference) seen by both
    /// stations above the filter mask, in satellite order.
    pub pairs: Vec<PairAmbiguity>,
    /// Estimated residual zenith wet delays of master and auxiliary after
    /// the model, metres.
    pub residual_zwd_m: [f64; 2],
}

/// One network at one epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkArState {
    pub network: String,
    pub reference: Option<Sat>,
    pub baselines: Vec<BaselineAr>,
}

/// Everything resolved at one epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct NetArEpoch {
    pub time: GpsTime,
    pub networks: Vec<NetworkArState>,
}

/// Dual-frequency data of one satellite at one station and epoch, metres,
/// with the troposphere model taken out.
#[derive(Debug, Clone, Copy)]
struct SatData {
    elevation_rad: f64,
    phase1_m: f64,
    phase2_m: f64,
    code1_m: f64,
    code2_m: f64,
    lambda1_m: f64,
    lambda2_m: f64,
    signal1: SignalCode,
    signal2: SignalCode,
    slip: bool,
}

impl SatData {
    fn mw_cycles(&self) -> f64 {
        melbourne_wubbena_cycles(
            self.phase1_m,
            self.phase2_m,
            self.code1_m,
            self.code2_m,
            self.lambda1_m,
            self.lambda2_m,
        )
    }

    /// `γ = f1²/f2²`.
    fn gamma(&self) -> f64 {
        (self.lambda2_m / self.lambda1_m).powi(2)
    }

    /// Ionosphere-free carrier, metres.
    fn iono_free_m(&self) -> f64 {
        let g = self.gamma();
        (g * self.phase1_m - self.phase2_m) / (g - 1.0)
    }

    /// Noise amplification of the ionosphere-free combination.
    fn iono_free_factor(&self) -> f64 {
        let g = self.gamma();
        (g * g + 1.0).sqrt() / (g - 1.0)
    }
}

/// Picks the dual-frequency data of a satellite from its corrections.
fn sat_data(list: &[&Correction]) -> Option<SatData> {
    let phase_of = |band: u8| {
        list.iter()
            .filter(|c| c.signal.band_number() == band)
            .find(|c| c.phase_m.is_some() && c.wavelength_m.is_some())
    };
    let code_of = |band: u8, own: &Correction| {
        own.code_m.or_else(|| {
            list.iter()
                .filter(|c| c.signal.band_number() == band)
                .find_map(|c| c.code_m)
        })
    };
    let s1 = phase_of(1)?;
    let s2 = phase_of(2)?;
    let tropo = s1.tropo_m;
    Some(SatData {
        elevation_rad: s1.elevation_rad,
        phase1_m: s1.phase_m? - tropo,
        phase2_m: s2.phase_m? - tropo,
        code1_m: code_of(1, s1)? - tropo,
        code2_m: code_of(2, s2)? - tropo,
        lambda1_m: s1.wavelength_m?,
        lambda2_m: s2.wavelength_m?,
        signal1: s1.signal,
        signal2: s2.signal,
        slip: s1.slip || s2.slip,
    })
}

/// What the network remembers of a satellite at a station (slip detection
/// beyond the corrections' own flag: a changed N̂ or signal, a gap).
#[derive(Debug, Clone, Copy, PartialEq)]
struct StationTrack {
    ambiguities: (Option<i64>, Option<i64>),
    signals: (SignalCode, SignalCode),
    time: GpsTime,
}

/// A small dense Kalman filter: two zenith wet delays, then one ambiguity
/// per satellite in `sats` order. Row-major covariance.
#[derive(Debug, Clone)]
struct Filter {
    sats: Vec<Sat>,
    x: Vec<f64>,
    p: Vec<f64>,
}

const NZ: usize = 2;

impl Filter {
    fn new(zwd_sigma_m: f64) -> Filter {
        let v = zwd_sigma_m * zwd_sigma_m;
        Filter {
            sats: Vec::new(),
            x: vec![0.0; NZ],
            p: vec![v, 0.0, 0.0, v],
        }
    }

    fn n(&self) -> usize {
        self.x.len()
    }

    fn index(&self, sat: Sat) -> Option<usize> {
        self.sats.iter().position(|s| *s == sat).map(|i| i + NZ)
    }

    fn add(&mut self, sat: Sat, value: f64, variance: f64) {
        let n = self.n();
        let mut p = vec![0.0; (n + 1) * (n + 1)];
        for r in 0..n {
            for c in 0..n {
                p[r * (n + 1) + c] = self.p[r * n + c];
            }
        }
        p[n * (n + 1) + n] = variance;
        self.p = p;
        self.x.push(value);
        self.sats.push(sat);
    }

    fn remove(&mut self, sat: Sat) {
        let Some(k) = self.index(sat) else { return };
        let n = self.n();
        let keep: Vec<usize> = (0..n).filter(|&i| i != k).collect();
        let mut p = Vec::with_capacity((n - 1) * (n - 1));
        for &r in &keep {
            for &c in &keep {
                p.push(self.p[r * n + c]);
            }
        }
        self.p = p;
        self.x.remove(k);
        self.sats.remove(k - NZ);
    }

    fn predict(&mut self, dt_s: f64, q_m2_s: f64) {
        let n = self.n();
        for i in 0..NZ {
            self.p[i * n + i] += q_m2_s * dt_s.max(0.0);
        }
    }

    /// `h` (m × n) rows, innovations `v`, measurement covariance `r` (m × m).
    fn update(&mut self, h: &[f64], v: &[f64], r: &[f64]) -> Result<(), EngineError> {
        let n = self.n();
        let m = v.len();
        // PHt: n × m.
        let mut pht = vec![0.0; n * m];
        for i in 0..n {
            for j in 0..m {
                pht[i * m + j] = (0..n).map(|k| self.p[i * n + k] * h[j * n + k]).sum();
            }
        }
        let mut s = r.to_vec();
        for i in 0..m {
            for j in 0..m {
                s[i * m + j] += (0..n).map(|k| h[i * n + k] * pht[k * m + j]).sum::<f64>();
            }
        }
        let s_inv = spd_inverse(&s, m).ok_or(EngineError::Singular { unknowns: m })?;
        // K = PHt S⁻¹: n × m.
        let mut k = vec![0.0; n * m];
        for i in 0..n {
            for j in 0..m {
                k[i * m + j] = (0..m).map(|l| pht[i * m + l] * s_inv[l * m + j]).sum();
            }
        }
        for i in 0..n {
            self.x[i] += (0..m).map(|j| k[i * m + j] * v[j]).sum::<f64>();
        }
        // P −= K (PHt)ᵀ, symmetrised.
        let mut p = self.p.clone();
        for i in 0..n {
            for j in 0..n {
                p[i * n + j] -= (0..m).map(|l| k[i * m + l] * pht[j * m + l]).sum::<f64>();
            }
        }
        for i in 0..n {
            for j in 0..i {
                let a = 0.5 * (p[i * n + j] + p[j * n + i]);
                p[i * n + j] = a;
                p[j * n + i] = a;
            }
        }
        self.p = p;
        Ok(())
    }
}

/// Inverse of a symmetric positive-definite matrix by Cholesky.
fn spd_inverse(a: &[f64], m: usize) -> Option<Vec<f64>> {
    let mut l = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..=i {
            let s: f64 = a[i * m + j] - (0..j).map(|k| l[i * m + k] * l[j * m + k]).sum::<f64>();
            if i == j {
                if s.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || !s.is_finite() {
                    return None;
                }
                l[i * m + i] = s.sqrt();
            } else {
                l[i * m + j] = s / l[j * m + j];
            }
        }
    }
    // L⁻¹ (lower), then A⁻¹ = L⁻ᵀ L⁻¹.
    let mut li = vec![0.0; m * m];
    for i in 0..m {
        li[i * m + i] = 1.0 / l[i * m + i];
        for j in 0..i {
            let s: f64 = (j..i).map(|k| l[i * m + k] * li[k * m + j]).sum();
            li[i * m + j] = -s / l[i * m + i];
        }
    }
    let mut inv = vec![0.0; m * m];
    for i in 0..m {
        for j in 0..m {
            inv[i * m + j] = (i.max(j)..m).map(|k| li[k * m + i] * li[k * m + j]).sum();
        }
    }
    Some(inv)
}

/// One between-station arc of a satellite.
#[derive(Debug, Clone, Default)]
struct SdArc {
    mw: MwAverage,
    /// Epochs since the satellite's ambiguity state (re)started.
    filter_epochs: u32,
    last_time: Option<GpsTime>,
}

/// State of one master → auxiliary baseline.
#[derive(Debug, Clone)]
struct Baseline {
    master: String,
    auxiliary: String,
    master_pos: Geodetic,
    auxiliary_pos: Geodetic,
    length_m: f64,
    last_time: Option<GpsTime>,
    arcs: BTreeMap<Sat, SdArc>,
    filter: Filter,
    /// Fixed wide lanes, relative to `reference`.
    wide_lane: BTreeMap<Sat, i64>,
    /// Held L1 integers, relative to `reference`.
    held: BTreeMap<Sat, i64>,
    /// Consecutive suspect epochs of held pairs.
    suspect: BTreeMap<Sat, u32>,
    /// Recent float L1 values of pairs with a fixed wide lane (same
    /// reference), oldest first.
    l1_history: BTreeMap<Sat, std::collections::VecDeque<f64>>,
    reference: Option<Sat>,
}

/// Per-epoch inputs of a baseline: the data of both stations per satellite.
type Common = BTreeMap<Sat, (SatData, SatData)>;

impl Baseline {
    fn restart_sat(&mut self, sat: Sat) {
        self.filter.remove(sat);
        self.arcs.remove(&sat);
        self.wide_lane.remove(&sat);
        self.held.remove(&sat);
        self.suspect.remove(&sat);
        self.l1_history.remove(&sat);
        if self.reference == Some(sat) {
            self.wide_lane.clear();
            self.held.clear();
            self.reference = None;
        }
    }

    /// Re-expresses the fixed integers relative to `new_ref`.
    fn rebase(&mut self, new_ref: Option<Sat>) {
        if self.reference == new_ref {
            return;
        }
        let rebase_map = |map: &mut BTreeMap<Sat, i64>, old: Option<Sat>| match (
            old,
            new_ref.and_then(|r| map.get(&r).copied().map(|v| (r, v))),
        ) {
            (Some(old), Some((r, v))) => {
                let mut out: BTreeMap<Sat, i64> = map
                    .iter()
                    .filter(|(s, _)| **s != r)
                    .map(|(s, x)| (*s, x - v))
                    .collect();
                out.insert(old, -v);
                *map = out;
            }
            _ => map.clear(),
        };
        let old = self.reference;
        rebase_map(&mut self.wide_lane, old);
        rebase_map(&mut self.held, old);
        self.suspect.clear();
        self.l1_history.clear();
        self.reference = new_ref;
    }

    fn wet_mapping(pos: Geodetic, elevation_rad: f64, doy: f64) -> f64 {
        niell_mapping(pos, elevation_rad, doy).wet
    }

    /// Single difference of the ionosphere-free carrier minus the modelled
    /// residual troposphere (without the ambiguity state), metres, and the
    /// H coefficients of the two wet delays.
    fn sd_model(&self, d: &(SatData, SatData), doy: f64) -> (f64, [f64; 2]) {
        let (m, a) = d;
        let mm = Self::wet_mapping(self.master_pos, m.elevation_rad, doy);
        let ma = Self::wet_mapping(self.auxiliary_pos, a.elevation_rad, doy);
        (a.iono_free_m() - m.iono_free_m(), [-mm, ma])
    }

    fn sd_variance(&self, d: &(SatData, SatData), o: &NetArOptions) -> f64 {
        let var = |s: &SatData| {
            let sin = s.elevation_rad.sin().max(0.05);
            (o.phase_sigma_a_m.powi(2) + (o.phase_sigma_b_m / sin).powi(2))
                * s.iono_free_factor().powi(2)
        };
        var(&d.0) + var(&d.1)
    }

    /// One epoch of the baseline; `slipped` = satellites with a new arc at
    /// either station.
    fn process(
        &mut self,
        time: GpsTime,
        common: &Common,
        slipped: &BTreeSet<Sat>,
        network_ref: Option<Sat>,
        o: &NetArOptions,
    ) -> BaselineAr {
        let doy = fractional_day_of_year(time);
        // 1. Reference change first (fixed values of continuing satellites
        //    are still valid), then restarts.
        self.rebase(network_ref);
        for sat in slipped {
            self.restart_sat(*sat);
        }
        let stale: Vec<Sat> = self
            .arcs
            .iter()
            .filter(|(s, a)| {
                !common.contains_key(s) && a.last_time.is_none_or(|t| time.diff_s(t) > o.max_gap_s)
            })
            .map(|(s, _)| *s)
            .collect();
        for sat in stale {
            self.restart_sat(sat);
        }
        // 2. Time update.
        if let Some(t) = self.last_time {
            self.filter
                .predict(time.diff_s(t), o.zwd_random_walk_m_sqrt_s.powi(2));
        }
        self.last_time = Some(time);
        // 3. New satellites, MW averages.
        for (sat, d) in common {
            let arc = self.arcs.entry(*sat).or_default();
            arc.mw.push(d.1.mw_cycles() - d.0.mw_cycles());
            arc.filter_epochs += 1;
            arc.last_time = Some(time);
            if self.filter.index(*sat).is_none() {
                let (y, hz) = self.sd_model(d, doy);
                let pred = hz[0] * self.filter.x[0] + hz[1] * self.filter.x[1];
                self.filter.add(*sat, y - pred, o.ambiguity_sigma_m.powi(2));
            }
        }
        let reference = self.reference.filter(|r| common.contains_key(r));
        let mut out = BaselineAr {
            master: self.master.clone(),
            auxiliary: self.auxiliary.clone(),
            length_m: self.length_m,
            reference,
            signals: common.values().next().map(|d| (d.0.signal1, d.0.signal2)),
            pairs: Vec::new(),
            residual_zwd_m: [self.filter.x[0], self.filter.x[1]],
        };
        let Some(r) = reference else {
            return out;
        };
        let dr = &common[&r];
        let lam1 = dr.0.lambda1_m;
        let lam2 = dr.0.lambda2_m;
        let lam_nl = narrow_lane_wavelength_m(lam1, lam2);
        let beta = lam1 * lam1 * lam2 / (lam2 * lam2 - lam1 * lam1);
        // 4. Measurement update with the double differences.
        let others: Vec<Sat> = common.keys().filter(|s| **s != r).copied().collect();
        if !others.is_empty() {
            self.measurement_update(common, r, &others, doy, o);
        }
        // 5. Wide lanes.
        let ra = &self.arcs[&r];
        let (ref_mean, ref_sig, ref_n) = (
            ra.mw.mean_cycles(),
            ra.mw.sigma_of_mean_cycles(o.wl_sigma_floor_cycles),
            ra.mw.count(),
        );
        let mut wl_float = BTreeMap::new();
        for sat in &others {
            let a = &self.arcs[sat];
            let mean = a.mw.mean_cycles() - ref_mean;
            let sigma =
                a.mw.sigma_of_mean_cycles(o.wl_sigma_floor_cycles)
                    .hypot(ref_sig);
            wl_float.insert(*sat, (mean, sigma));
            let enough = a.mw.count() >= o.wl_min_epochs && ref_n >= o.wl_min_epochs;
            match self.wide_lane.get(sat).copied() {
                Some(w) if enough && (mean - w as f64).abs() > o.wl_release_cycles => {
                    self.release(*sat, o);
                }
                Some(_) => {}
                None if enough => {
                    if let Some(w) =
                        round_wide_lane(mean, sigma, o.wl_max_frac_cycles, o.wl_max_sigma_cycles)
                    {
                        self.wide_lane.insert(*sat, w);
                    }
                }
                None => {}
            }
        }
        // 6. L1 search on the pairs with a fixed wide lane, not yet held.
        let mut newly = BTreeSet::new();
        let rr = self.filter.index(r);
        if let Some(rr) = rr {
            let with_wl: Vec<Sat> = others
                .iter()
                .filter(|s| self.wide_lane.contains_key(*s) && self.filter.index(**s).is_some())
                .copied()
                .collect();
            let (float, _) = self.nl_float(&with_wl, rr, lam_nl, beta);
            let keep = o.nl_stable_epochs as usize + 1;
            for (sat, f) in with_wl.iter().zip(float) {
                let h = self.l1_history.entry(*sat).or_default();
                h.push_back(f);
                while h.len() > keep {
                    h.pop_front();
                }
            }
            self.l1_history.retain(|s, _| with_wl.contains(s));
        }
        let stable = |s: &Sat| {
            o.nl_stable_epochs == 0
                || self.l1_history.get(s).is_some_and(|h| {
                    let (lo, hi) = h
                        .iter()
                        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                            (a.min(*x), b.max(*x))
                        });
                    h.len() > o.nl_stable_epochs as usize && hi - lo <= o.nl_max_drift_cycles
                })
        };
        let ref_epochs = self.arcs[&r].filter_epochs;
        let mut cand: Vec<Sat> = others
            .iter()
            .filter(|s| {
                let (dm, da) = &common[*s];
                self.wide_lane.contains_key(*s)
                    && !self.held.contains_key(*s)
                    && dm.elevation_rad >= o.ar_mask_rad
                    && da.elevation_rad >= o.ar_mask_rad
                    && self.arcs[*s].filter_epochs >= o.nl_min_epochs
                    && ref_epochs >= o.nl_min_epochs
                    && stable(s)
            })
            .copied()
            .collect();
        if let Some(rr) = rr {
            // Floats far from any integer are biased (troposphere, orbit,
            // multipath of a low satellite) whatever their formal sigma says.
            let (float, cov) = self.nl_float(&cand, rr, lam_nl, beta);
            let m = cand.len();
            let keep: Vec<bool> = float
                .iter()
                .enumerate()
                .map(|(k, f)| {
                    (f - f.round()).abs() <= o.nl_max_frac_cycles
                        && cov[k * m + k].max(0.0).sqrt() <= o.nl_max_sigma_cycles
                })
                .collect();
            let mut k = keep.iter();
            cand.retain(|_| k.next().copied().unwrap_or(false));
        }
        if let (Some(rr), false) = (rr, cand.is_empty()) {
            let (float, cov) = self.nl_float(&cand, rr, lam_nl, beta);
            let fix = partial_fix(&float, &cov, cand.len(), o.min_ratio, o.min_success);
            // The integers chosen must also each be near their float.
            let fix = fix.ok().flatten().filter(|fix| {
                fix.indices
                    .iter()
                    .zip(&fix.fixed)
                    .all(|(&i, &n)| (float[i] - n as f64).abs() <= o.nl_max_frac_cycles)
            });
            if let Some(fix) = fix {
                let mut rows = Vec::new();
                for (k, &i) in fix.indices.iter().enumerate() {
                    let sat = cand[i];
                    self.held.insert(sat, fix.fixed[k]);
                    newly.insert(sat);
                    rows.push(sat);
                }
                self.hold(&rows, rr, lam_nl, beta, o);
            }
        }
        // 7. Report.
        let n = self.filter.n();
        for sat in &others {
            let (dm, da) = &common[sat];
            let (wl_mean, wl_sigma) = wl_float[sat];
            let wl = self.wide_lane.get(sat).copied();
            let (mut l1_float, mut l1_sigma) = (None, None);
            if let (Some(w), Some(i), Some(rr)) = (wl, self.filter.index(*sat), rr) {
                let x = &self.filter.x;
                let p = &self.filter.p;
                l1_float = Some((x[i] - x[rr] - beta * w as f64) / lam_nl);
                let var = p[i * n + i] + p[rr * n + rr] - 2.0 * p[i * n + rr];
                l1_sigma = Some(var.max(0.0).sqrt() / lam_nl);
            }
            let l1 = self.held.get(sat).copied();
            let status = match l1 {
                Some(_) if newly.contains(sat) => AmbiguityStatus::Fixed,
                Some(_) => AmbiguityStatus::Held,
                None => AmbiguityStatus::Float,
            };
            out.pairs.push(PairAmbiguity {
                sat: *sat,
                elevation_rad: dm.elevation_rad.min(da.elevation_rad),
                wide_lane_float_cycles: wl_mean,
                wide_lane_sigma_cycles: wl_sigma,
                wide_lane_cycles: wl,
                l1_float_cycles: l1_float,
                l1_sigma_cycles: l1_sigma,
                l1_cycles: l1,
                status,
            });
        }
        out.residual_zwd_m = [self.filter.x[0], self.filter.x[1]];
        out
    }

    /// Releases the fixes of a satellite and restarts its ambiguity state
    /// (its MW arc continues).
    fn release(&mut self, sat: Sat, o: &NetArOptions) {
        self.wide_lane.remove(&sat);
        self.held.remove(&sat);
        self.suspect.remove(&sat);
        self.l1_history.remove(&sat);
        if let Some(a) = self.arcs.get_mut(&sat) {
            a.filter_epochs = 0;
        }
        if let Some(i) = self.filter.index(sat) {
            let x = self.filter.x[i];
            self.filter.remove(sat);
            self.filter.add(sat, x, o.ambiguity_sigma_m.powi(2));
        }
    }

    fn measurement_update(
        &mut self,
        common: &Common,
        r: Sat,
        others: &[Sat],
        doy: f64,
        o: &NetArOptions,
    ) {
        let Some((_, v, _)) = self.dd_system(common, r, others, doy, o) else {
            return;
        };
        // Residual checks: held pairs beyond the bound; float gross outliers.
        let mut release = Vec::new();
        let mut restart = Vec::new();
        for (j, sat) in others.iter().enumerate() {
            if self.held.contains_key(sat) {
                if v[j].abs() > o.hold_residual_m {
                    let c = self.suspect.entry(*sat).or_insert(0);
                    *c += 1;
                    if *c >= o.hold_release_epochs {
                        release.push(*sat);
                    }
                } else {
                    self.suspect.remove(sat);
                }
            } else if v[j].abs() > o.outlier_m && self.arcs[sat].filter_epochs > 1 {
                restart.push(*sat);
            }
        }
        let held_n = self.held.len();
        if held_n >= 2 && 2 * release.len() >= held_n {
            // Most held pairs disagree: the reference or the troposphere is off.
            let all: Vec<Sat> = self.held.keys().copied().collect();
            for sat in all {
                self.release(sat, o);
            }
        } else {
            for sat in release {
                self.release(sat, o);
            }
        }
        for sat in restart {
            self.release(sat, o);
            if let Some(i) = self.filter.index(sat) {
                let (y, hz) = self.sd_model(&common[&sat], doy);
                self.filter.x[i] = y - hz[0] * self.filter.x[0] - hz[1] * self.filter.x[1];
            }
        }
        let Some((h, v, rm)) = self.dd_system(common, r, others, doy, o) else {
            return;
        };
        // A failed update (not positive definite) leaves the state as it was.
        let _ = self.filter.update(&h, &v, &rm);
    }

    /// The double-difference observation model of `sats` against `r`:
    /// H (m × n), prefit innovations, covariance (m × m).
    fn dd_system(
        &self,
        common: &Common,
        r: Sat,
        sats: &[Sat],
        doy: f64,
        o: &NetArOptions,
    ) -> Option<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let f = &self.filter;
        let rr = f.index(r)?;
        let (yr, hr) = self.sd_model(&common[&r], doy);
        let var_r = self.sd_variance(&common[&r], o);
        let n = f.n();
        let m = sats.len();
        let mut h = vec![0.0; m * n];
        let mut v = vec![0.0; m];
        let mut rm = vec![var_r; m * m];
        for (j, sat) in sats.iter().enumerate() {
            let d = &common[sat];
            let (y, hz) = self.sd_model(d, doy);
            let i = f.index(*sat)?;
            h[j * n] = hz[0] - hr[0];
            h[j * n + 1] = hz[1] - hr[1];
            h[j * n + i] = 1.0;
            h[j * n + rr] = -1.0;
            let pred: f64 = (0..n).map(|k| h[j * n + k] * f.x[k]).sum();
            v[j] = (y - yr) - pred;
            rm[j * m + j] += self.sd_variance(d, o);
        }
        Some((h, v, rm))
    }

    /// Float narrow-lane (L1) ambiguities of `cand` against the reference
    /// state `rr`, cycles, and their covariance.
    fn nl_float(&self, cand: &[Sat], rr: usize, lam_nl: f64, beta: f64) -> (Vec<f64>, Vec<f64>) {
        let n = self.filter.n();
        let m = cand.len();
        let idx: Vec<usize> = cand
            .iter()
            .map(|s| self.filter.index(*s).expect("candidates are filter states"))
            .collect();
        let x = &self.filter.x;
        let p = &self.filter.p;
        let float = cand
            .iter()
            .zip(&idx)
            .map(|(s, &i)| (x[i] - x[rr] - beta * self.wide_lane[s] as f64) / lam_nl)
            .collect();
        let mut cov = vec![0.0; m * m];
        for (a, &i) in idx.iter().enumerate() {
            for (b, &j) in idx.iter().enumerate() {
                cov[a * m + b] = (p[i * n + j] - p[i * n + rr] - p[rr * n + j] + p[rr * n + rr])
                    / (lam_nl * lam_nl);
            }
        }
        (float, cov)
    }

    /// Fix and hold: tight pseudo-observations of the fixed pairs.
    fn hold(&mut self, sats: &[Sat], rr: usize, lam_nl: f64, beta: f64, o: &NetArOptions) {
        let n = self.filter.n();
        let m = sats.len();
        let mut h = vec![0.0; m * n];
        let mut v = vec![0.0; m];
        let mut rm = vec![0.0; m * m];
        for (j, sat) in sats.iter().enumerate() {
            let Some(i) = self.filter.index(*sat) else {
                continue;
            };
            let target = lam_nl * self.held[sat] as f64 + beta * self.wide_lane[sat] as f64;
            h[j * n + i] = 1.0;
            h[j * n + rr] = -1.0;
            v[j] = target - (self.filter.x[i] - self.filter.x[rr]);
            rm[j * m + j] = o.hold_sigma_m.powi(2);
        }
        let _ = self.filter.update(&h, &v, &rm);
    }
}

/// One network: its definition and baselines.
#[derive(Debug, Clone)]
struct Network {
    def: NetworkDef,
    reference: Option<Sat>,
    baselines: Vec<Baseline>,
}

/// Network ambiguity resolution of several networks, with state across
/// epochs. Feed every epoch, in time order, the corrections of all stations
/// (after [`crate::correction::StationCorrector::process`] for each).
#[derive(Debug, Clone)]
pub struct NetworkAr {
    opts: NetArOptions,
    networks: Vec<Network>,
    tracks: BTreeMap<(String, Sat), StationTrack>,
    last_time: Option<GpsTime>,
}

impl NetworkAr {
    /// Networks over stations with known antenna positions (ECEF, metres),
    /// needed for the mapping functions and baseline lengths.
    pub fn new(
        networks: &[NetworkDef],
        positions_ecef_m: &BTreeMap<String, [f64; 3]>,
        opts: NetArOptions,
    ) -> Result<NetworkAr, EngineError> {
        let mut out = Vec::new();
        for def in networks {
            let pos = |s: &String| {
                positions_ecef_m
                    .get(s)
                    .copied()
                    .ok_or_else(|| EngineError::NetworkStationUnknown {
                        network: def.id.clone(),
                        station: s.clone(),
                    })
            };
            let master = pos(&def.master)?;
            let mut baselines = Vec::new();
            for aux in &def.auxiliaries {
                let a = pos(aux)?;
                baselines.push(Baseline {
                    master: def.master.clone(),
                    auxiliary: aux.clone(),
                    master_pos: ecef_to_geodetic(master),
                    auxiliary_pos: ecef_to_geodetic(a),
                    length_m: norm(sub(a, master)),
                    last_time: None,
                    arcs: BTreeMap::new(),
                    filter: Filter::new(opts.zwd_sigma_m),
                    wide_lane: BTreeMap::new(),
                    held: BTreeMap::new(),
                    suspect: BTreeMap::new(),
                    l1_history: BTreeMap::new(),
                    reference: None,
                });
            }
            out.push(Network {
                def: def.clone(),
                reference: None,
                baselines,
            });
        }
        Ok(NetworkAr {
            opts,
            networks: out,
            tracks: BTreeMap::new(),
            last_time: None,
        })
    }

    /// The options in use.
    pub fn options(&self) -> &NetArOptions {
        &self.opts
    }

    /// One epoch: `corrections` maps station id → that station's
    /// corrections of epoch `time` (a station may be missing). Epochs not
    /// after the previous one give an empty result and change nothing.
    pub fn process(
        &mut self,
        time: GpsTime,
        corrections: &BTreeMap<String, Vec<Correction>>,
    ) -> NetArEpoch {
        let mut result = NetArEpoch {
            time,
            networks: Vec::new(),
        };
        if self.last_time.is_some_and(|t| time.diff_s(t) <= 0.0) {
            return result;
        }
        self.last_time = Some(time);
        // Per station: dual-frequency data and new arcs.
        let mut data: BTreeMap<&str, BTreeMap<Sat, SatData>> = BTreeMap::new();
        let mut new_arc: BTreeSet<(&str, Sat)> = BTreeSet::new();
        for (station, list) in corrections {
            let mut by_sat: BTreeMap<Sat, Vec<&Correction>> = BTreeMap::new();
            for c in list {
                if c.sat.system == self.opts.system && c.time == time {
                    by_sat.entry(c.sat).or_default().push(c);
                }
            }
            let mut sats = BTreeMap::new();
            for (sat, list) in by_sat {
                let Some(d) = sat_data(&list) else { continue };
                let amb = |band: u8, sig: SignalCode| {
                    list.iter()
                        .find(|c| c.signal == sig && c.signal.band_number() == band)
                        .and_then(|c| c.ambiguity_cycles)
                };
                let track = StationTrack {
                    ambiguities: (amb(1, d.signal1), amb(2, d.signal2)),
                    signals: (d.signal1, d.signal2),
                    time,
                };
                let key = (station.clone(), sat);
                let fresh = match self.tracks.get(&key) {
                    None => true,
                    Some(t) => {
                        d.slip
                            || t.ambiguities != track.ambiguities
                            || t.signals != track.signals
                            || time.diff_s(t.time) > self.opts.max_gap_s
                    }
                };
                if fresh {
                    new_arc.insert((station.as_str(), sat));
                }
                self.tracks.insert(key, track);
                sats.insert(sat, d);
            }
            data.insert(station.as_str(), sats);
        }
        let max_gap = self.opts.max_gap_s;
        self.tracks.retain(|_, t| time.diff_s(t.time) <= max_gap);
        let o = self.opts.clone();
        for net in &mut self.networks {
            let stations: Vec<&str> = std::iter::once(net.def.master.as_str())
                .chain(net.def.auxiliaries.iter().map(String::as_str))
                .collect();
            let slipped_at = |sat: Sat| stations.iter().any(|s| new_arc.contains(&(*s, sat)));
            // Reference: seen by all stations above the filter mask, highest
            // at the master above the AR mask, with hysteresis.
            let empty = BTreeMap::new();
            let master_data = data.get(net.def.master.as_str()).unwrap_or(&empty);
            let mut best: Option<(f64, Sat)> = None;
            let mut current_ok = None;
            for (sat, d) in master_data {
                // Over the stations that delivered this epoch: a station
                // that is down must not leave its network without a
                // reference (and so without any fix).
                let everywhere = stations.iter().filter_map(|s| data.get(s)).all(|m| {
                    m.get(sat).is_some_and(|x| {
                        x.elevation_rad >= o.filter_mask_rad
                            && x.signal1 == d.signal1
                            && x.signal2 == d.signal2
                    })
                });
                if !everywhere || slipped_at(*sat) || d.elevation_rad < o.ar_mask_rad {
                    continue;
                }
                if net.reference == Some(*sat) {
                    current_ok = Some(d.elevation_rad);
                }
                if best.is_none_or(|(e, _)| d.elevation_rad > e) {
                    best = Some((d.elevation_rad, *sat));
                }
            }
            net.reference = match (current_ok, best) {
                (Some(e), Some((b, _))) if e >= b - o.ref_hysteresis_rad => net.reference,
                (_, b) => b.map(|(_, s)| s),
            };
            let mut state = NetworkArState {
                network: net.def.id.clone(),
                reference: net.reference,
                baselines: Vec::new(),
            };
            for b in &mut net.baselines {
                let (Some(dm), Some(da)) =
                    (data.get(b.master.as_str()), data.get(b.auxiliary.as_str()))
                else {
                    // A station is missing this epoch: keep the state, but
                    // forget the arcs that ended at the station present (a
                    // slip seen now is not seen again next epoch).
                    for (st, sat) in &new_arc {
                        if *st == b.master || *st == b.auxiliary {
                            b.restart_sat(*sat);
                        }
                    }
                    state.baselines.push(BaselineAr {
                        master: b.master.clone(),
                        auxiliary: b.auxiliary.clone(),
                        length_m: b.length_m,
                        reference: None,
                        signals: None,
                        pairs: Vec::new(),
                        residual_zwd_m: [b.filter.x[0], b.filter.x[1]],
                    });
                    continue;
                };
                let mut common = Common::new();
                let mut slipped = BTreeSet::new();
                for (sat, m) in dm {
                    let Some(a) = da.get(sat) else { continue };
                    if new_arc.contains(&(b.master.as_str(), *sat))
                        || new_arc.contains(&(b.auxiliary.as_str(), *sat))
                    {
                        slipped.insert(*sat);
                    }
                    if m.signal1 != a.signal1
                        || m.signal2 != a.signal2
                        || m.elevation_rad < o.filter_mask_rad
                        || a.elevation_rad < o.filter_mask_rad
                    {
                        continue;
                    }
                    common.insert(*sat, (*m, *a));
                }
                state
                    .baselines
                    .push(b.process(time, &common, &slipped, net.reference, &o));
            }
            result.networks.push(state);
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spd_inverse_inverts() {
        let a = [4.0, 1.0, 0.5, 1.0, 3.0, 0.2, 0.5, 0.2, 2.0];
        let inv = spd_inverse(&a, 3).expect("SPD");
        for i in 0..3 {
            for j in 0..3 {
                let v: f64 = (0..3).map(|k| a[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!((v - f64::from(u8::from(i == j))).abs() < 1e-12);
            }
        }
        assert!(spd_inverse(&[1.0, 2.0, 2.0, 1.0], 2).is_none());
    }

    #[test]
    fn filter_add_remove_keeps_other_states() {
        let mut f = Filter::new(0.1);
        f.add(Sat::new(System::Gps, 1), 1.0, 4.0);
        f.add(Sat::new(System::Gps, 2), 2.0, 9.0);
        f.remove(Sat::new(System::Gps, 1));
        assert_eq!(f.n(), 3);
        assert_eq!(f.x[2], 2.0);
        assert_eq!(f.p[2 * 3 + 2], 9.0);
        assert_eq!(f.index(Sat::new(System::Gps, 2)), Some(2));
    }

    #[test]
    fn rebase_expresses_integers_through_the_new_reference() {
        let g = |p| Sat::new(System::Gps, p);
        let mut b = Baseline {
            master: "A".into(),
            auxiliary: "B".into(),
            master_pos: Geodetic::from_degrees(41.0, 2.0, 100.0),
            auxiliary_pos: Geodetic::from_degrees(41.5, 2.0, 100.0),
            length_m: 55e3,
            last_time: None,
            arcs: BTreeMap::new(),
            filter: Filter::new(0.1),
            wide_lane: BTreeMap::from([(g(2), 3), (g(3), -1)]),
            held: BTreeMap::from([(g(2), 10)]),
            suspect: BTreeMap::new(),
            l1_history: BTreeMap::new(),
            reference: Some(g(1)),
        };
        b.rebase(Some(g(2)));
        assert_eq!(b.wide_lane, BTreeMap::from([(g(1), -3), (g(3), -4)]));
        assert_eq!(b.held, BTreeMap::from([(g(1), -10)]));
        b.rebase(Some(g(4)));
        assert!(b.wide_lane.is_empty() && b.held.is_empty());
    }
}
