//! The per-epoch engine snapshot (DESIGN §3, §7 "scale beyond one machine"):
//! per station and satellite signal the leveled Compact RTK corrections
//! (DESIGN §2.1, paper eq. 2, after the network fix of §2.2 and the level
//! adjustment of §2.4, paper eqs. 7–9), their rates, the troposphere model
//! value they contain, and the lock and level state; per network its master,
//! auxiliaries, level status and withheld satellites. It is what the user
//! interpolation (paper eqs. 4–5, [`crate::interp`]) and the VRS synthesis
//! ([`crate::vrs`]) consume.
//!
//! A plain value: no references, ordered maps only (deterministic iteration),
//! so that it can be serialised and published as is.

use crate::correction::Correction;
use cnrtk_gnss::{GpsTime, Sat, SignalCode};
use std::borrow::Cow;
use std::collections::{BTreeMap, BTreeSet};

/// How a station's N̂ of a satellite signal stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum LevelStatus {
    /// On the common level of the leveled networks (network fix and level
    /// adjustment done).
    Leveled,
    /// Fixed to its network master's level (network AR, §2.2); the network
    /// itself is not (yet) leveled against its neighbours.
    NetworkFixed,
    /// N̂ of the station alone (§2.1): its integer error δN is unknown.
    Float,
}

/// The leveled corrections of one satellite signal at one station.
#[derive(Debug, Clone, PartialEq)]
pub struct SignalSnapshot {
    /// δρ, metres.
    pub code_m: Option<f64>,
    /// δφ with the leveled N̂, metres.
    pub phase_m: Option<f64>,
    /// dδρ/dt, m/s (`None` at the start of an arc).
    pub code_rate_m_s: Option<f64>,
    /// dδφ/dt, m/s (`None` at the start of an arc).
    pub phase_rate_m_s: Option<f64>,
    /// Carrier wavelength, metres.
    pub wavelength_m: Option<f64>,
    pub azimuth_rad: f64,
    pub elevation_rad: f64,
    /// The troposphere model value contained in both corrections, metres.
    pub tropo_m: f64,
    /// The (leveled) N̂ behind `phase_m`, cycles.
    pub ambiguity_cycles: Option<i64>,
    /// `phase_m` is not continuous with the previous epoch: a new arc whose
    /// N̂ could not be tied to the previous level, or a level change. A
    /// receiver slip that the leveling repaired (N̂ re-set from a fixed link
    /// onto the same level) is not a slip here.
    pub slip: bool,
    /// Time since the current arc (and level) began, seconds.
    pub lock_s: f64,
    pub level: LevelStatus,
    /// Issue of data of the broadcast ephemeris behind the corrections.
    pub iode: u32,
}

/// One station of a snapshot.
#[derive(Debug, Clone, PartialEq)]
pub struct StationSnapshot {
    /// Time of the station's corrections (earlier than the snapshot's own
    /// time when the station is late: extrapolate with the rates).
    pub time: GpsTime,
    /// Antenna position the corrections refer to, ECEF metres.
    pub pos_ecef_m: [f64; 3],
    pub signals: BTreeMap<(Sat, SignalCode), SignalSnapshot>,
}

/// How one station's signal sits in one network: the integer that moves
/// the station's own N̂ (§2.1) onto the network's level (network fix, §2.2)
/// and, when leveled, onto the common level (§2.4). A station shared by
/// several networks has one entry per network: without leveling its N̂
/// differs between them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalLevel {
    /// Added to the station's own N̂ (cycles); the phase correction moves by
    /// `−λ·shift_cycles`.
    pub shift_cycles: i64,
    pub level: LevelStatus,
    /// The phase on this level is not continuous with the previous epoch
    /// (replaces the station's own slip flag: a receiver slip that the
    /// leveling repaired is no slip here).
    pub slip: bool,
    /// Time since the phase on this level became continuous, seconds.
    pub lock_s: f64,
}

/// One network of a snapshot.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkSnapshot {
    pub master: String,
    pub auxiliaries: Vec<String>,
    /// The network sits on the common level.
    pub leveled: bool,
    /// Satellites not to be served from this network (failed closure, §2.4).
    pub withheld: BTreeSet<Sat>,
    /// Per station of the network, per signal, its level in this network.
    /// A station without an entry is served as its [`StationSnapshot`]
    /// stands; a station with an entry but without a signal in it serves
    /// that signal as `Float` on its own N̂.
    pub levels: BTreeMap<String, BTreeMap<(Sat, SignalCode), SignalLevel>>,
}

impl NetworkSnapshot {
    /// Master first, then the auxiliaries in their order.
    pub fn stations(&self) -> impl Iterator<Item = &str> + '_ {
        std::iter::once(self.master.as_str()).chain(self.auxiliaries.iter().map(String::as_str))
    }

    /// A station's signal as this network serves it: shifted onto the
    /// network's (or the common) level, with that level's status, slip flag
    /// and lock time.
    pub fn signal<'a>(
        &self,
        station: &str,
        key: (Sat, SignalCode),
        s: &'a SignalSnapshot,
    ) -> Cow<'a, SignalSnapshot> {
        let Some(levels) = self.levels.get(station) else {
            return Cow::Borrowed(s);
        };
        let mut out = s.clone();
        match levels.get(&key) {
            Some(l) => {
                if l.shift_cycles != 0 {
                    out.phase_m = match (s.phase_m, s.wavelength_m) {
                        (Some(p), Some(lam)) => Some(p - lam * l.shift_cycles as f64),
                        _ => None,
                    };
                    out.ambiguity_cycles = s.ambiguity_cycles.map(|a| a + l.shift_cycles);
                }
                out.level = l.level;
                out.slip = l.slip;
                out.lock_s = l.lock_s;
            }
            None => out.level = LevelStatus::Float,
        }
        Cow::Owned(out)
    }
}

/// Everything the engine publishes for one epoch.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    pub time: GpsTime,
    pub stations: BTreeMap<String, StationSnapshot>,
    pub networks: BTreeMap<String, NetworkSnapshot>,
}

impl StationSnapshot {
    /// The snapshot of a station from its corrections of one epoch
    /// ([`crate::correction::StationCorrector::process`]), with rates and
    /// lock times continued from `prev` (the station's previous snapshot)
    /// where the arc continues (no slip, same N̂; rates also need the same
    /// IODE). `level` is the
    /// status given to every signal (`Float` for corrections of the station
    /// alone); the network fix and leveling shift N̂ afterwards.
    pub fn from_corrections(
        time: GpsTime,
        pos_ecef_m: [f64; 3],
        corrections: &[Correction],
        prev: Option<&StationSnapshot>,
        level: LevelStatus,
    ) -> StationSnapshot {
        let mut signals = BTreeMap::new();
        for c in corrections {
            let key = (c.sat, c.signal);
            let before = prev.and_then(|p| p.signals.get(&key).map(|s| (p.time, s)));
            // An IODE change steps the corrections (orbit and clock of the
            // new broadcast set) but not the level: the lock continues, the
            // rates restart.
            let (code_rate, phase_rate, lock_s, new_arc) = match before {
                Some((t0, s)) if time - t0 > 0.0 => {
                    let dt = time - t0;
                    let same_orbit = s.iode == c.iode;
                    let code_rate = match (c.code_m, s.code_m) {
                        (Some(a), Some(b)) if same_orbit => Some((a - b) / dt),
                        _ => None,
                    };
                    let continues = !c.slip
                        && c.ambiguity_cycles.is_some()
                        && c.ambiguity_cycles == s.ambiguity_cycles;
                    let phase_rate = match (c.phase_m, s.phase_m) {
                        (Some(a), Some(b)) if continues && same_orbit => Some((a - b) / dt),
                        _ => None,
                    };
                    let lock_s = if continues { s.lock_s + dt } else { 0.0 };
                    (code_rate, phase_rate, lock_s, !continues)
                }
                _ => (None, None, 0.0, true),
            };
            signals.insert(
                key,
                SignalSnapshot {
                    code_m: c.code_m,
                    phase_m: c.phase_m,
                    code_rate_m_s: code_rate,
                    phase_rate_m_s: phase_rate,
                    wavelength_m: c.wavelength_m,
                    azimuth_rad: c.azimuth_rad,
                    elevation_rad: c.elevation_rad,
                    tropo_m: c.tropo_m,
                    ambiguity_cycles: c.ambiguity_cycles,
                    slip: c.slip || new_arc,
                    lock_s,
                    level,
                    iode: c.iode,
                },
            );
        }
        StationSnapshot {
            time,
            pos_ecef_m,
            signals,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cnrtk_gnss::System;

    fn corr(t: GpsTime, phase_m: f64, n: i64, slip: bool) -> Correction {
        Correction {
            time: t,
            sat: Sat::new(System::Gps, 5),
            signal: SignalCode::new('1', 'C'),
            azimuth_rad: 0.0,
            elevation_rad: 0.5,
            code_m: Some(1.0),
            phase_m: Some(phase_m),
            ambiguity_cycles: Some(n),
            slip,
            wavelength_m: Some(0.19),
            tropo_m: 3.0,
            iode: 7,
        }
    }

    #[test]
    fn rates_and_lock_continue_within_an_arc_and_restart_at_a_slip() {
        let t0 = GpsTime::new(1575, 0.0);
        let t1 = t0.add_s(30.0);
        let t2 = t1.add_s(30.0);
        let a = StationSnapshot::from_corrections(
            t0,
            [0.0; 3],
            &[corr(t0, 0.30, 10, true)],
            None,
            LevelStatus::Float,
        );
        let key = (Sat::new(System::Gps, 5), SignalCode::new('1', 'C'));
        assert!(a.signals[&key].slip);
        assert_eq!(a.signals[&key].phase_rate_m_s, None);
        let b = StationSnapshot::from_corrections(
            t1,
            [0.0; 3],
            &[corr(t1, 0.33, 10, false)],
            Some(&a),
            LevelStatus::Float,
        );
        let s = &b.signals[&key];
        assert!(!s.slip);
        assert!((s.phase_rate_m_s.expect("rate") - 0.001).abs() < 1e-12);
        assert_eq!(s.lock_s, 30.0);
        // Same flag-free epoch but another N̂ (a level change): a new arc.
        let c = StationSnapshot::from_corrections(
            t2,
            [0.0; 3],
            &[corr(t2, 0.36, 11, false)],
            Some(&b),
            LevelStatus::Float,
        );
        let s = &c.signals[&key];
        assert!(s.slip);
        assert_eq!(s.phase_rate_m_s, None);
        assert_eq!(s.lock_s, 0.0);
        // A new ephemeris (IODE): same level, the lock runs on, no rates.
        let t3 = t2.add_s(30.0);
        let mut d = corr(t3, 0.39, 11, false);
        d.iode = 8;
        let d = StationSnapshot::from_corrections(t3, [0.0; 3], &[d], Some(&c), LevelStatus::Float);
        let s = &d.signals[&key];
        assert!(!s.slip);
        assert_eq!(s.lock_s, 30.0);
        assert_eq!((s.phase_rate_m_s, s.code_rate_m_s), (None, None));
    }
}
