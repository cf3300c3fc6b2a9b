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

use crate::geometry::{EpochGeometry, SatEpochState};
use crate::interp::{
    interpolate_into, makeup_of, CorrectionsBuf, InterpOptions, LevelMakeup, SignalCorrection,
    UserCorrection, UserSite,
};
use crate::snapshot::{LevelStatus, Snapshot};
use crate::spp::group_delay_m;
use crate::EngineError;
use cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
use cnrtk_gnss::coord::dot;
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::ephemeris::Ephemeris;
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SatObs, SignalCode, SignalObs};
use std::collections::BTreeMap;
use std::sync::Arc;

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
    Local(Arc<str>, LevelMakeup),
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

/// A satellite signal as one integer (system, PRN, band, attribute), the
/// key of the generator's arcs.
fn arc_key(sat: Sat, signal: SignalCode) -> u32 {
    (u32::from(sat.system as u8) << 24)
        | (u32::from(sat.prn) << 16)
        | (u32::from(signal.band) << 8)
        | u32::from(signal.attr)
}

/// Per satellite and IODE: range minus clock and range rate minus clock
/// drift at the virtual position, metres and m/s (`None`: no geometry).
type SatGeo = (Sat, u32, Option<(f64, f64)>);

/// A system and band (the band digit as a number).
type Band = (cnrtk_gnss::System, u8);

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
/// within [`COMMON_JUMP_TOLERANCE_M`] (`v` is sorted in place).
fn agreed_median_m(v: &mut [f64]) -> Option<f64> {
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

/// Working memory of the synthesis.
#[derive(Debug, Clone, Default)]
struct SynthScratch {
    geo: Vec<SatGeo>,
    /// (band, index of the correction, jump in metres, wavelength).
    jumps: Vec<(Band, usize, f64, f64)>,
    values: Vec<f64>,
}

/// Buffers of [`VrsGenerator::epoch_into`], reused from epoch to epoch and
/// between generators (one per thread will do): with them a virtual epoch
/// allocates nothing in the steady state.
#[derive(Debug, Clone)]
pub struct VrsBuffers {
    /// The virtual observations of the last [`VrsGenerator::epoch_into`].
    pub epoch: ObsEpoch,
    user: CorrectionsBuf,
    previous: CorrectionsBuf,
    synth: SynthScratch,
}

impl Default for VrsBuffers {
    fn default() -> Self {
        VrsBuffers {
            epoch: ObsEpoch {
                time: GpsTime::new(0, 0.0),
                station_id: 0,
                sats: Vec::new(),
            },
            user: CorrectionsBuf::default(),
            previous: CorrectionsBuf::default(),
            synth: SynthScratch::default(),
        }
    }
}

impl VrsBuffers {
    pub fn new() -> VrsBuffers {
        VrsBuffers::default()
    }
}

/// What one synthesis is made from.
struct SynthInput<'a> {
    time: GpsTime,
    network: &'a str,
    corrections: &'a [SignalCorrection],
    /// The level make-ups the corrections index.
    makeups: &'a [LevelMakeup],
    /// The previous network's corrections of the same epoch (at a change).
    previous: Option<&'a [SignalCorrection]>,
    store: &'a EphemerisStore,
    /// Satellite states of this epoch.
    shared: Option<&'a EpochGeometry>,
}

/// The VRS of one virtual position: lock-time state across epochs (one call
/// per epoch, in time order).
#[derive(Debug, Clone)]
pub struct VrsGenerator {
    pos_ecef_m: [f64; 3],
    opts: VrsOptions,
    /// Sorted by [`arc_key`].
    arcs: Vec<(u32, VrsArc)>,
    /// Per system and band, what was taken into the virtual station's own
    /// phase (common jumps), metres.
    band_offsets_m: BTreeMap<Band, f64>,
    /// The network of the previous epoch.
    last_network: Option<Arc<str>>,
    /// The user position of the last interpolation, prepared.
    site: Option<UserSite>,
}

impl VrsGenerator {
    /// A VRS at the virtual position `pos_ecef_m` (ECEF metres).
    pub fn new(pos_ecef_m: [f64; 3], opts: VrsOptions) -> VrsGenerator {
        VrsGenerator {
            pos_ecef_m,
            opts,
            arcs: Vec::new(),
            band_offsets_m: BTreeMap::new(),
            last_network: None,
            site: None,
        }
    }

    /// The virtual position, ECEF metres.
    pub fn pos_ecef_m(&self) -> [f64; 3] {
        self.pos_ecef_m
    }

    /// The arc of a satellite signal.
    fn arc(&self, sat: Sat, signal: SignalCode) -> Option<&VrsArc> {
        let key = arc_key(sat, signal);
        let i = self.arcs.binary_search_by_key(&key, |a| a.0).ok()?;
        Some(&self.arcs[i].1)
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
        let mut bufs = VrsBuffers::default();
        self.epoch_from(snapshot, network, user_ecef_m, store, None, &mut bufs)?;
        Ok(bufs.epoch)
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
        let mut bufs = VrsBuffers::default();
        self.epoch_from(
            snapshot,
            network,
            user_ecef_m,
            store,
            Some(shared),
            &mut bufs,
        )?;
        Ok(bufs.epoch)
    }

    /// As [`Self::epoch_with`], into `bufs` (its `epoch`, also returned):
    /// no allocation in the steady state. The user position is prepared
    /// once while it stays the same ([`UserSite`]). On error the
    /// generator's state is unchanged and `bufs.epoch` holds nothing of
    /// this call.
    pub fn epoch_into<'b>(
        &mut self,
        snapshot: &Snapshot,
        network: &str,
        user_ecef_m: [f64; 3],
        store: &EphemerisStore,
        shared: &EpochGeometry,
        bufs: &'b mut VrsBuffers,
    ) -> Result<&'b ObsEpoch, EngineError> {
        self.epoch_from(snapshot, network, user_ecef_m, store, Some(shared), bufs)?;
        Ok(&bufs.epoch)
    }

    /// The virtual observations from the corrections of `network`
    /// interpolated at the user and, at a change of network, of the
    /// previous network at the same epoch (for the common step between the
    /// two, module doc); with `shared` satellite states where they are of
    /// the epoch.
    fn epoch_from(
        &mut self,
        snapshot: &Snapshot,
        network: &str,
        user_ecef_m: [f64; 3],
        store: &EphemerisStore,
        shared: Option<&EpochGeometry>,
        bufs: &mut VrsBuffers,
    ) -> Result<(), EngineError> {
        if self.site.as_ref().is_none_or(|s| s.ecef_m != user_ecef_m) {
            self.site = Some(UserSite::new(user_ecef_m));
        }
        let site = self.site.as_ref().expect("set above");
        let opts = &self.opts.interp;
        interpolate_into(snapshot, network, site, store, shared, opts, &mut bufs.user)?;
        let previous = match self.last_network.as_deref() {
            Some(old) if old != network => {
                interpolate_into(snapshot, old, site, store, shared, opts, &mut bufs.previous)
                    .ok()
                    .map(|()| bufs.previous.corrections.as_slice())
            }
            _ => None,
        };
        let time = bufs.user.time.unwrap_or(snapshot.time);
        let input = SynthInput {
            time,
            network,
            corrections: &bufs.user.corrections,
            makeups: &bufs.user.makeups,
            previous,
            store,
            shared: shared.filter(|g| g.time() == time),
        };
        self.synthesize_into(&input, &mut bufs.synth, &mut bufs.epoch);
        Ok(())
    }

    /// Per band, the median of (new − previous) over the signals on the
    /// common level in both networks at the same epoch, when most of them
    /// (at least three) agree with it within [`COMMON_JUMP_TOLERANCE_M`].
    fn same_epoch_steps(
        &self,
        corrections: &[SignalCorrection],
        previous: &[SignalCorrection],
    ) -> BTreeMap<Band, f64> {
        let mut diffs: BTreeMap<Band, Vec<f64>> = BTreeMap::new();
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
            .filter_map(|(band, mut v)| Some((band, agreed_median_m(&mut v)?)))
            .collect()
    }

    /// A correction on the common level, no slip, served: its arc may go on.
    fn continues_on_common_level(&self, c: &SignalCorrection) -> bool {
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
        steps: &BTreeMap<Band, f64>,
        corrections: &[SignalCorrection],
        sc: &mut SynthScratch,
    ) {
        // Per band: (jump in metres, wavelength) of each continuing signal,
        // less the same-epoch step between networks.
        sc.jumps.clear();
        for (i, c) in corrections.iter().enumerate() {
            if !self.continues_on_common_level(c) {
                continue;
            }
            let (Some(d), Some(lam)) = (c.phase_m, c.wavelength_m) else {
                continue;
            };
            let Some(a) = self.arc(c.sat, c.signal) else {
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
            sc.jumps.push((band, i, d - predicted, lam));
        }
        // By band, each band's signals in the order of the corrections.
        sc.jumps.sort_unstable_by_key(|j| (j.0, j.1));
        let mut from = 0;
        while from < sc.jumps.len() {
            let band = sc.jumps[from].0;
            let to = from + sc.jumps[from..].iter().take_while(|j| j.0 == band).count();
            let v = &sc.jumps[from..to];
            let cycles = &mut sc.values;
            cycles.clear();
            cycles.extend(v.iter().map(|j| j.2 / j.3));
            cycles.sort_by(f64::total_cmp);
            let jump = cycles[cycles.len() / 2].round();
            let agree = cycles
                .iter()
                .filter(|x| (*x - jump).abs() <= COMMON_JUMP_TOLERANCE_CYCLES)
                .count();
            let lam = v[0].3;
            let taken_m = if jump != 0.0 && mostly(agree, v.len()) {
                jump * lam
            } else if network_changed && !steps.contains_key(&band) {
                // The previous network is gone: the prediction is all
                // there is to compare with.
                let m = &mut sc.values;
                m.clear();
                m.extend(v.iter().map(|j| j.2));
                agreed_median_m(m).unwrap_or(0.0)
            } else {
                0.0
            };
            if taken_m != 0.0 {
                *self.band_offsets_m.entry(band).or_insert(0.0) += taken_m;
            }
            from = to;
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
        let makeups: Vec<LevelMakeup> = corrections.iter().map(makeup_of).collect();
        let corrections: Vec<SignalCorrection> = corrections
            .iter()
            .enumerate()
            .map(|(i, c)| SignalCorrection::from_user_correction(c, i))
            .collect();
        let input = SynthInput {
            time,
            network,
            corrections: &corrections,
            makeups: &makeups,
            previous: None,
            store,
            shared: None,
        };
        let mut bufs = VrsBuffers::default();
        self.synthesize_into(&input, &mut bufs.synth, &mut bufs.epoch);
        bufs.epoch
    }

    /// Range minus clock and range rate minus clock drift at the virtual
    /// position from the satellite's shared state when there is one, else
    /// from its ephemeris.
    fn range_and_rate(
        &self,
        sat_state: Option<&SatEpochState>,
        eph: &Ephemeris,
        time: GpsTime,
    ) -> Option<(f64, f64)> {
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
        look.map(|(range_m, los, vel, bias_s, drift)| {
            (
                range_m - SPEED_OF_LIGHT_M_S * bias_s,
                dot(los, vel) - SPEED_OF_LIGHT_M_S * drift,
            )
        })
    }

    /// [`Self::synthesize`] into `out`, with the previous network's
    /// corrections of the same epoch at a change of network (module doc),
    /// and the satellites' states of the epoch from `shared` where it has
    /// them.
    fn synthesize_into(
        &mut self,
        input: &SynthInput<'_>,
        sc: &mut SynthScratch,
        out: &mut ObsEpoch,
    ) {
        let SynthInput {
            time,
            network,
            corrections,
            makeups,
            previous,
            store,
            shared,
        } = *input;
        let changed = self.last_network.as_deref().is_some_and(|n| n != network);
        if self.last_network.as_deref() != Some(network) {
            self.last_network = Some(Arc::from(network));
        }
        let network_key = self.last_network.clone().expect("set above");
        let steps = match previous {
            Some(p) if changed => self.same_epoch_steps(corrections, p),
            _ => BTreeMap::new(),
        };
        self.absorb_common_jumps(time, changed, &steps, corrections, sc);
        sc.geo.clear();
        out.time = time;
        out.station_id = self.opts.station_id;
        // Satellites filled so far (the first `n` of `out.sats`, their
        // signal lists reused).
        let mut n = 0usize;
        let mut sorted = true;
        // The ephemeris and geometry of the previous correction's satellite
        // and IODE (the corrections come by satellite).
        type Found<'e> = Option<(&'e Ephemeris, Option<(f64, f64)>)>;
        let mut last: Option<(Sat, u32, Found<'_>)> = None;
        for c in corrections {
            if c.level > self.opts.max_level {
                continue;
            }
            let found = match last {
                Some((sat, iode, f)) if sat == c.sat && iode == c.iode => f,
                _ => {
                    let sat_state = shared
                        .and_then(|g| g.sat(c.sat, c.iode))
                        .filter(|s| s.exact);
                    let eph = sat_state
                        .map(|s| &s.eph)
                        .or_else(|| store.find_iode(c.sat, c.iode));
                    let f = eph.map(|eph| {
                        // One orbit evaluation per satellite, not per
                        // signal: range minus clock, and range rate minus
                        // clock drift.
                        let cached = sc
                            .geo
                            .iter()
                            .find(|x| x.0 == c.sat && x.1 == c.iode)
                            .map(|x| x.2);
                        let g = match cached {
                            Some(g) => g,
                            None => {
                                let g = self.range_and_rate(sat_state, eph, time);
                                sc.geo.push((c.sat, c.iode, g));
                                g
                            }
                        };
                        (eph, g)
                    });
                    last = Some((c.sat, c.iode, f));
                    f
                }
            };
            let Some((eph, g)) = found else {
                continue;
            };
            let Some((range_clock_m, range_rate_m_s)) = g else {
                continue;
            };
            let base_m = range_clock_m + group_delay_m(eph, c.signal);
            let mut o = SignalObs::empty(c.signal);
            o.pseudorange_m = c.code_m.map(|d| base_m + d);
            o.cnr_dbhz = self.opts.cnr_dbhz;
            let key = arc_key(c.sat, c.signal);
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
                        LevelKey::Local(
                            network_key.clone(),
                            makeups.get(c.makeup).cloned().unwrap_or_default(),
                        )
                    };
                    let max_gap_s = self.opts.max_gap_s;
                    match self.arcs.binary_search_by_key(&key, |a| a.0) {
                        Ok(i) => {
                            let a = &mut self.arcs[i].1;
                            let goes_on = !c.slip
                                && a.key == level
                                && time - a.last > 0.0
                                && time - a.last <= max_gap_s;
                            let start = if goes_on { a.start } else { time };
                            o.loss_of_lock = !goes_on;
                            o.lock_s = Some(time - start);
                            *a = VrsArc {
                                start,
                                last: time,
                                key: level,
                                last_phase_m: d,
                                last_rate_m_s: c.phase_rate_m_s,
                            };
                        }
                        Err(i) => {
                            o.loss_of_lock = false;
                            o.lock_s = Some(0.0);
                            self.arcs.insert(
                                i,
                                (
                                    key,
                                    VrsArc {
                                        start: time,
                                        last: time,
                                        key: level,
                                        last_phase_m: d,
                                        last_rate_m_s: c.phase_rate_m_s,
                                    },
                                ),
                            );
                        }
                    }
                }
                _ => {
                    if let Ok(i) = self.arcs.binary_search_by_key(&key, |a| a.0) {
                        self.arcs.remove(i);
                    }
                    o.doppler_hz = c.wavelength_m.map(|lam| -range_rate_m_s / lam);
                }
            }
            // The satellite's entry: the last one, else an earlier one (the
            // corrections are sorted by satellite, but need not be), else
            // a new one.
            let at = match out.sats[..n].iter().rposition(|s| s.sat == c.sat) {
                Some(i) => i,
                None => {
                    if n > 0 && out.sats[n - 1].sat > c.sat {
                        sorted = false;
                    }
                    if n < out.sats.len() {
                        let s = &mut out.sats[n];
                        s.sat = c.sat;
                        s.glo_channel = None;
                        s.signals.clear();
                    } else {
                        out.sats.push(SatObs {
                            sat: c.sat,
                            glo_channel: None,
                            signals: Vec::new(),
                        });
                    }
                    n += 1;
                    n - 1
                }
            };
            out.sats[at].signals.push(o);
        }
        out.sats.truncate(n);
        if !sorted {
            // Satellites are distinct.
            out.sats.sort_unstable_by_key(|s| s.sat);
        }
        // Arcs not seen for longer than the gap limit are forgotten.
        let max_gap = self.opts.max_gap_s;
        self.arcs.retain(|(_, a)| time - a.last <= max_gap);
    }
}
