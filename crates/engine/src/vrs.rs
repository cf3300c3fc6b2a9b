//! Virtual reference station observations (DESIGN §2.5): for a virtual
//! position v and user corrections interpolated at u ([`crate::interp`],
//! paper eqs. 4–5), per satellite and signal
//!
//! - `P_v = ρ_v − c·dt + δρ_u`
//! - `L_v = (ρ_v − c·dt + δφ_u) / λ`
//! - `D_v = −(ρ̇_v − c·ḋt + dδφ_u/dt) / λ` (RINEX sign: positive when approaching)
//!
//! with ρ_v the geometric range from v at the epoch time (light time,
//! Sagnac; [`cnrtk_gnss::travel::geometry`]), `c·dt` the broadcast clock of
//! the ephemeris the corrections were made with (same IODE) minus the
//! signal's group delay — the same model as [`crate::correction`], so that
//! a VRS at a station built from that station alone gives back its
//! observations less B̂ and λN̂. The virtual receiver clock and ambiguities
//! are zero. v stays put while u may follow the rover.
//!
//! Lock time (MSM DF402/DF407) runs continuously per satellite signal and
//! restarts (lock 0, loss-of-lock flag) whenever the phase level of the
//! correction may have changed: a contributing station's slip, a gap longer
//! than `max_gap_s`, or a change of what the level is made of — while every
//! contributor is on the common level ([`LevelStatus::Leveled`]) any
//! station set gives the same level, otherwise the network and each
//! contributor's N̂ must stay the same. A level change is thus always a new
//! lock for the rover, never a silent jump.
//!
//! Common jumps: the common level is defined between satellites only, so
//! two networks (or one network before and after its reference satellite
//! changed) may serve it with a different integer common to every
//! satellite of a band. Such a constant is invisible to a rover's double
//! differences but would show as a slip on every satellite of the virtual
//! station. Each epoch the generator compares the continuing common-level
//! phases with their prediction from the previous epoch (value + rate ×
//! dt); when the median difference of a band is a whole number of cycles
//! (≥ 1, within 0.2 cycle of it), that integer is taken into the virtual
//! station's own ambiguity of the band, so the served phase continues. At a
//! change of network the common part is not whole cycles in general: each
//! station's level carries its own integer common to its satellites, and
//! the interpolation weights of the new network's stations mix them
//! differently; there the median jump of a band is taken into the virtual
//! station's phase as it is, when most satellites (at least three) agree
//! with it within 2 cm. A constant common to every satellite of a band is a
//! phase bias of the virtual receiver: double differences do not see it.

use crate::interp::{interpolate, InterpOptions, UserCorrection};
use crate::snapshot::{LevelStatus, Snapshot};
use crate::spp::group_delay_m;
use crate::EngineError;
use cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
use cnrtk_gnss::coord::dot;
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SatObs, SignalCode, SignalObs};
use std::collections::BTreeMap;

/// Options of the VRS generator.
#[derive(Debug, Clone, PartialEq)]
pub struct VrsOptions {
    pub interp: InterpOptions,
    /// A satellite signal missing for longer restarts its lock, seconds.
    pub max_gap_s: f64,
    /// Signals whose level status is worse than this are not served.
    pub max_level: LevelStatus,
    /// C/N0 written into the virtual observations (nominal), dB-Hz.
    pub cnr_dbhz: Option<f64>,
    /// RTCM station ID (DF003) of the virtual station.
    pub station_id: u16,
}

impl Default for VrsOptions {
    fn default() -> Self {
        VrsOptions {
            interp: InterpOptions::default(),
            max_gap_s: 60.0,
            max_level: LevelStatus::Float,
            cnr_dbhz: Some(45.0),
            station_id: 0,
        }
    }
}

/// What the phase level of a virtual arc is made of.
#[derive(Debug, Clone, PartialEq)]
enum LevelKey {
    /// Every contributor on the common level.
    Common,
    /// Network and contributors with their N̂.
    Local(String, Vec<(String, Option<i64>)>),
}

#[derive(Debug, Clone)]
struct VrsArc {
    start: GpsTime,
    last: GpsTime,
    key: LevelKey,
    /// The correction δφ_u served last, metres, and its rate.
    last_phase_m: f64,
    last_rate_m_s: Option<f64>,
}

/// Per satellite and IODE: range minus clock and range rate minus clock
/// drift at the virtual position, metres and m/s (`None`: no geometry).
type SatGeo = (Sat, u32, Option<(f64, f64)>);

/// Largest distance of a band's median jump from its integer, cycles.
const COMMON_JUMP_TOLERANCE_CYCLES: f64 = 0.2;

/// At a network change: largest distance of a satellite's jump from the
/// band's median for the jump to count as common, metres.
const COMMON_JUMP_TOLERANCE_M: f64 = 0.02;

/// The VRS of one virtual position: lock-time state across epochs (one call
/// per epoch, in time order).
#[derive(Debug, Clone)]
pub struct VrsGenerator {
    pos_ecef_m: [f64; 3],
    opts: VrsOptions,
    arcs: BTreeMap<(Sat, SignalCode), VrsArc>,
    /// Per system and band, what was taken into the virtual station's own
    /// phase (common jumps), metres.
    band_offsets_m: BTreeMap<(cnrtk_gnss::System, u8), f64>,
    /// The network of the previous epoch.
    last_network: Option<String>,
}

impl VrsGenerator {
    /// A VRS at the virtual position `pos_ecef_m` (ECEF metres).
    pub fn new(pos_ecef_m: [f64; 3], opts: VrsOptions) -> VrsGenerator {
        VrsGenerator {
            pos_ecef_m,
            opts,
            arcs: BTreeMap::new(),
            band_offsets_m: BTreeMap::new(),
            last_network: None,
        }
    }

    /// The virtual position, ECEF metres.
    pub fn pos_ecef_m(&self) -> [f64; 3] {
        self.pos_ecef_m
    }

    /// The virtual observations of the snapshot's epoch from `network`, its
    /// corrections interpolated at `user_ecef_m`.
    pub fn epoch(
        &mut self,
        snapshot: &Snapshot,
        network: &str,
        user_ecef_m: [f64; 3],
        store: &EphemerisStore,
    ) -> Result<ObsEpoch, EngineError> {
        let user = interpolate(snapshot, network, user_ecef_m, store, &self.opts.interp)?;
        Ok(self.synthesize(user.time, network, &user.corrections, store))
    }

    /// Takes a jump common to the continuing common-level phases of a band
    /// into that band's offset (module doc): a whole number of cycles at any
    /// epoch, any amount at a change of network.
    fn absorb_common_jumps(
        &mut self,
        time: GpsTime,
        network_changed: bool,
        corrections: &[UserCorrection],
    ) {
        // Per band: (jump in metres, wavelength) of each continuing signal.
        let mut diffs: BTreeMap<(cnrtk_gnss::System, u8), Vec<(f64, f64)>> = BTreeMap::new();
        for c in corrections {
            if c.level != LevelStatus::Leveled || c.slip || c.level > self.opts.max_level {
                continue;
            }
            let (Some(d), Some(lam)) = (c.phase_m, c.wavelength_m) else {
                continue;
            };
            let Some(a) = self.arcs.get(&(c.sat, c.signal)) else {
                continue;
            };
            let dt = time - a.last;
            if a.key != LevelKey::Common || dt <= 0.0 || dt > self.opts.max_gap_s {
                continue;
            }
            let predicted = a.last_phase_m + a.last_rate_m_s.unwrap_or(0.0) * dt;
            diffs
                .entry((c.sat.system, c.signal.band_number()))
                .or_default()
                .push((d - predicted, lam));
        }
        for (band, v) in diffs {
            // A jump of most satellites of the band (at least three), never
            // one satellite's own.
            let mostly = |agree: usize| agree >= 3 && 3 * agree >= 2 * v.len();
            let mut cycles: Vec<f64> = v.iter().map(|(m, lam)| m / lam).collect();
            cycles.sort_by(f64::total_cmp);
            let median = cycles[cycles.len() / 2];
            let jump = median.round();
            let agree = cycles
                .iter()
                .filter(|x| (*x - jump).abs() <= COMMON_JUMP_TOLERANCE_CYCLES)
                .count();
            let lam = v[0].1;
            let taken_m = if jump != 0.0 && mostly(agree) {
                jump * lam
            } else if network_changed {
                // Another network's stations: the common part of their
                // levels (per-station integers weighted by the new
                // interpolation weights) is not whole cycles.
                let mut m: Vec<f64> = v.iter().map(|x| x.0).collect();
                m.sort_by(f64::total_cmp);
                let median_m = m[m.len() / 2];
                let agree = m
                    .iter()
                    .filter(|x| (*x - median_m).abs() <= COMMON_JUMP_TOLERANCE_M)
                    .count();
                if mostly(agree) {
                    median_m
                } else {
                    0.0
                }
            } else {
                0.0
            };
            if taken_m != 0.0 {
                *self.band_offsets_m.entry(band).or_insert(0.0) += taken_m;
            }
        }
    }

    /// The virtual observations at `time` from user corrections of `network`.
    /// Signals whose ephemeris (by IODE) is missing are left out.
    pub fn synthesize(
        &mut self,
        time: GpsTime,
        network: &str,
        corrections: &[UserCorrection],
        store: &EphemerisStore,
    ) -> ObsEpoch {
        let changed = self.last_network.as_deref().is_some_and(|n| n != network);
        self.last_network = Some(network.to_string());
        self.absorb_common_jumps(time, changed, corrections);
        let mut geo: Vec<SatGeo> = Vec::new();
        let mut sats: BTreeMap<Sat, SatObs> = BTreeMap::new();
        for c in corrections {
            if c.level > self.opts.max_level {
                continue;
            }
            let Some(eph) = store.find_iode(c.sat, c.iode) else {
                continue;
            };
            // One orbit evaluation per satellite, not per signal: range
            // minus clock, and range rate minus clock drift.
            let cached = geo
                .iter()
                .find(|x| x.0 == c.sat && x.1 == c.iode)
                .map(|x| x.2);
            let g = match cached {
                Some(g) => g,
                None => {
                    let g = geometry(eph, self.pos_ecef_m, time).ok().map(|g| {
                        (
                            g.range_m - SPEED_OF_LIGHT_M_S * g.state.clock_bias_s,
                            dot(g.los_unit, g.state.vel_ecef_m_s)
                                - SPEED_OF_LIGHT_M_S * g.state.clock_drift,
                        )
                    });
                    geo.push((c.sat, c.iode, g));
                    g
                }
            };
            let Some((range_clock_m, range_rate_m_s)) = g else {
                continue;
            };
            let base_m = range_clock_m + group_delay_m(eph, c.signal);
            let mut o = SignalObs::empty(c.signal);
            o.pseudorange_m = c.code_m.map(|d| base_m + d);
            o.cnr_dbhz = self.opts.cnr_dbhz;
            let key = (c.sat, c.signal);
            match (c.phase_m, c.wavelength_m) {
                (Some(d), Some(lam)) => {
                    let offset_m = self
                        .band_offsets_m
                        .get(&(c.sat.system, c.signal.band_number()))
                        .copied()
                        .unwrap_or(0.0);
                    o.phase_cycles = Some((base_m + d - offset_m) / lam);
                    let rate = range_rate_m_s + c.phase_rate_m_s.unwrap_or(0.0);
                    o.doppler_hz = Some(-rate / lam);
                    let level = if c.level == LevelStatus::Leveled {
                        LevelKey::Common
                    } else {
                        LevelKey::Local(network.to_string(), c.ambiguities.clone())
                    };
                    let prev = self.arcs.get(&key);
                    let continues = prev.is_some_and(|a| {
                        !c.slip
                            && a.key == level
                            && time - a.last > 0.0
                            && time - a.last <= self.opts.max_gap_s
                    });
                    let start = match prev {
                        Some(a) if continues => a.start,
                        _ => time,
                    };
                    o.loss_of_lock = prev.is_some() && !continues;
                    o.lock_s = Some(time - start);
                    self.arcs.insert(
                        key,
                        VrsArc {
                            start,
                            last: time,
                            key: level,
                            last_phase_m: d,
                            last_rate_m_s: c.phase_rate_m_s,
                        },
                    );
                }
                _ => {
                    self.arcs.remove(&key);
                    o.doppler_hz = c.wavelength_m.map(|lam| -range_rate_m_s / lam);
                }
            }
            sats.entry(c.sat)
                .or_insert_with(|| SatObs {
                    sat: c.sat,
                    glo_channel: None,
                    signals: Vec::new(),
                })
                .signals
                .push(o);
        }
        // Arcs not seen for longer than the gap limit are forgotten.
        let max_gap = self.opts.max_gap_s;
        self.arcs.retain(|_, a| time - a.last <= max_gap);
        ObsEpoch {
            time,
            station_id: self.opts.station_id,
            sats: sats.into_values().collect(),
        }
    }
}
