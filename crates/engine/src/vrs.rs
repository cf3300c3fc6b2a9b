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
//! differently (and two networks may carry their wide-lane levels one
//! integer apart). There the generator interpolates the previous network at
//! the same epoch and user position too, and takes the band's median of
//! (new − previous) into the virtual station's phase, when most satellites
//! (at least three) agree with it within 2 cm — an exact comparison, free
//! of the prediction's noise over the epoch interval. Only when the
//! previous network cannot be interpolated any more is the median jump
//! against the prediction taken instead. A constant common to every
//! satellite of a band is a
//! phase bias of the virtual receiver: double differences do not see it.

use crate::geometry::EpochGeometry;
use crate::interp::{
    interpolate, interpolate_with_geometry, InterpOptions, UserCorrection, UserCorrections,
};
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

/// A jump of most signals of a band (at least three), never one satellite's
/// own.
fn mostly(agree: usize, of: usize) -> bool {
    agree >= 3 && 3 * agree >= 2 * of
}

/// The median of per-signal jumps (metres) when most of them agree with it
/// within [`COMMON_JUMP_TOLERANCE_M`].
fn agreed_median_m(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let median = v[v.len() / 2];
    let agree = v
        .iter()
        .filter(|x| (*x - median).abs() <= COMMON_JUMP_TOLERANCE_M)
        .count();
    mostly(agree, v.len()).then_some(median)
}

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
        self.epoch_from(
            network,
            |net, opts| interpolate(snapshot, net, user_ecef_m, store, opts),
            store,
            None,
        )
    }

    /// As [`Self::epoch`], the per-epoch work shared between generators
    /// from `shared` ([`EpochGeometry::new`] of this `snapshot` and
    /// `store`): the same observations to numerical noise (well below
    /// 0.1 mm), at a fraction of the cost per rover. Falls back to the
    /// unshared computation where `shared` does not fit (another epoch,
    /// other options, a satellite it lacks).
    pub fn epoch_with(
        &mut self,
        snapshot: &Snapshot,
        network: &str,
        user_ecef_m: [f64; 3],
        store: &EphemerisStore,
        shared: &EpochGeometry,
    ) -> Result<ObsEpoch, EngineError> {
        self.epoch_from(
            network,
            |net, opts| interpolate_with_geometry(snapshot, net, user_ecef_m, store, shared, opts),
            store,
            Some(shared),
        )
    }

    /// The virtual observations from `interp`olated corrections of
    /// `network` and, at a change of network, of the previous network at
    /// the same epoch (for the common step between the two, module doc);
    /// with `shared` satellite states where they are of the epoch.
    fn epoch_from(
        &mut self,
        network: &str,
        interp: impl Fn(&str, &InterpOptions) -> Result<UserCorrections, EngineError>,
        store: &EphemerisStore,
        shared: Option<&EpochGeometry>,
    ) -> Result<ObsEpoch, EngineError> {
        let user = interp(network, &self.opts.interp)?;
        let previous = match self.last_network.as_deref() {
            Some(old) if old != network => interp(old, &self.opts.interp).ok(),
            _ => None,
        };
        let previous = previous.as_ref().map(|p| p.corrections.as_slice());
        let shared = shared.filter(|g| g.time() == user.time);
        Ok(self.synthesize_with(
            user.time,
            network,
            &user.corrections,
            previous,
            store,
            shared,
        ))
    }

    /// Per band, the median of (new − previous) over the signals on the
    /// common level in both networks at the same epoch, when most of them
    /// (at least three) agree with it within [`COMMON_JUMP_TOLERANCE_M`].
    fn same_epoch_steps(
        &self,
        corrections: &[UserCorrection],
        previous: &[UserCorrection],
    ) -> BTreeMap<(cnrtk_gnss::System, u8), f64> {
        let mut diffs: BTreeMap<(cnrtk_gnss::System, u8), Vec<f64>> = BTreeMap::new();
        for c in corrections {
            if !self.continues_on_common_level(c) {
                continue;
            }
            // Both slices are sorted by (satellite, signal).
            let Ok(i) = previous.binary_search_by(|p| (p.sat, p.signal).cmp(&(c.sat, c.signal)))
            else {
                continue;
            };
            let p = &previous[i];
            if p.level != LevelStatus::Leveled || p.slip {
                continue;
            }
            if let (Some(a), Some(b)) = (c.phase_m, p.phase_m) {
                diffs
                    .entry((c.sat.system, c.signal.band_number()))
                    .or_default()
                    .push(a - b);
            }
        }
        diffs
            .into_iter()
            .filter_map(|(band, v)| Some((band, agreed_median_m(v)?)))
            .collect()
    }

    /// A correction on the common level, no slip, served: its arc may go on.
    fn continues_on_common_level(&self, c: &UserCorrection) -> bool {
        c.level == LevelStatus::Leveled && !c.slip && c.level <= self.opts.max_level
    }

    /// Takes a jump common to the continuing common-level phases of a band
    /// into that band's offset (module doc): a whole number of cycles at any
    /// epoch; at a change of network first the same-epoch step between the
    /// two networks (`steps`), or, without the previous network, the median
    /// jump against the prediction.
    fn absorb_common_jumps(
        &mut self,
        time: GpsTime,
        network_changed: bool,
        steps: &BTreeMap<(cnrtk_gnss::System, u8), f64>,
        corrections: &[UserCorrection],
    ) {
        // Per band: (jump in metres, wavelength) of each continuing signal,
        // less the same-epoch step between networks.
        let mut diffs: BTreeMap<(cnrtk_gnss::System, u8), Vec<(f64, f64)>> = BTreeMap::new();
        for c in corrections {
            if !self.continues_on_common_level(c) {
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
            let band = (c.sat.system, c.signal.band_number());
            let predicted = a.last_phase_m
                + a.last_rate_m_s.unwrap_or(0.0) * dt
                + steps.get(&band).copied().unwrap_or(0.0);
            diffs.entry(band).or_default().push((d - predicted, lam));
        }
        for (band, v) in diffs {
            let mut cycles: Vec<f64> = v.iter().map(|(m, lam)| m / lam).collect();
            cycles.sort_by(f64::total_cmp);
            let jump = cycles[cycles.len() / 2].round();
            let agree = cycles
                .iter()
                .filter(|x| (*x - jump).abs() <= COMMON_JUMP_TOLERANCE_CYCLES)
                .count();
            let lam = v[0].1;
            let taken_m = if jump != 0.0 && mostly(agree, v.len()) {
                jump * lam
            } else if network_changed && !steps.contains_key(&band) {
                // The previous network is gone: the prediction is all
                // there is to compare with.
                agreed_median_m(v.iter().map(|x| x.0).collect()).unwrap_or(0.0)
            } else {
                0.0
            };
            if taken_m != 0.0 {
                *self.band_offsets_m.entry(band).or_insert(0.0) += taken_m;
            }
        }
        for (band, step) in steps {
            *self.band_offsets_m.entry(*band).or_insert(0.0) += step;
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
        self.synthesize_with(time, network, corrections, None, store, None)
    }

    /// [`Self::synthesize`], with the previous network's corrections of the
    /// same epoch at a change of network (module doc), and the satellites'
    /// states of the epoch from `shared` where it has them.
    fn synthesize_with(
        &mut self,
        time: GpsTime,
        network: &str,
        corrections: &[UserCorrection],
        previous: Option<&[UserCorrection]>,
        store: &EphemerisStore,
        shared: Option<&EpochGeometry>,
    ) -> ObsEpoch {
        let changed = self.last_network.as_deref().is_some_and(|n| n != network);
        self.last_network = Some(network.to_string());
        let steps = match previous {
            Some(p) if changed => self.same_epoch_steps(corrections, p),
            _ => BTreeMap::new(),
        };
        self.absorb_common_jumps(time, changed, &steps, corrections);
        let mut geo: Vec<SatGeo> = Vec::new();
        let mut sats: BTreeMap<Sat, SatObs> = BTreeMap::new();
        for c in corrections {
            if c.level > self.opts.max_level {
                continue;
            }
            let sat_state = shared
                .and_then(|g| g.sat(c.sat, c.iode))
                .filter(|s| s.exact);
            let Some(eph) = sat_state
                .map(|s| &s.eph)
                .or_else(|| store.find_iode(c.sat, c.iode))
            else {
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
                    // (range, line of sight, velocity, clock bias, drift)
                    let look = match sat_state {
                        Some(s) => s.look(self.pos_ecef_m).map(|l| {
                            (
                                l.range_m,
                                l.los_unit,
                                l.vel_ecef_m_s,
                                l.clock_bias_s,
                                l.clock_drift,
                            )
                        }),
                        None => geometry(eph, self.pos_ecef_m, time).ok().map(|g| {
                            let st = g.state;
                            (
                                g.range_m,
                                g.los_unit,
                                st.vel_ecef_m_s,
                                st.clock_bias_s,
                                st.clock_drift,
                            )
                        }),
                    };
                    let g = look.map(|(range_m, los, vel, bias_s, drift)| {
                        (
                            range_m - SPEED_OF_LIGHT_M_S * bias_s,
                            dot(los, vel) - SPEED_OF_LIGHT_M_S * drift,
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
