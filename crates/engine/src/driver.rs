//! The engine driver: one call per epoch takes every station's observations
//! through the whole method of DESIGN §2 and publishes a [`Snapshot`]:
//!
//! 1. compact corrections per station ([`StationCorrector`], §2.1, paper
//!    eq. 2), each on the station's own integer level N̂;
//! 2. network ambiguity resolution of every master–auxiliary baseline
//!    ([`NetworkAr`], §2.2): the fixed double differences move each
//!    auxiliary's N̂ onto its master's level (`∇N̂_k = ∇N̂_C + ∇Δ_{kC}N`);
//! 3. level adjustment between networks ([`Leveler`], §2.4, paper eqs.
//!    7–9), once for L1 and once for the wide lane (L2 = L1 − wide lane):
//!    the shift `x` of each network's master, applied to every station of
//!    the network;
//! 4. the snapshot: per station its own corrections with rates
//!    ([`StationSnapshot`]), per network and station the integer shift of
//!    each signal onto the network's level or the common level
//!    ([`SignalLevel`]), the withheld satellites and the level status.
//!
//! Continuity: the integers of steps 2 and 3 are between-satellite
//! quantities, defined up to one constant per station and band (the
//! reference satellite's own shift is 0). When a reference satellite
//! changes, or a master slips on it, every shift moves by the same
//! integer; the driver takes that constant out again (the most common
//! change over the satellites whose own arcs continue), so that the served
//! phase keeps its level and a rover sees no common jump. For the common
//! level the constant is kept per network: a change of the leveling
//! reference satellite g re-expresses each network's shifts by that
//! network's own shift of the new g, which differs between networks. A
//! network leveled for the first time takes the most common constant of the
//! others.
//!
//! Resolution is GPS (the `netar.system`); other systems' corrections are
//! carried at `Float` on the station's own N̂ (served only by products that
//! accept float levels). GLONASS is excluded from the corrections until
//! inter-frequency biases are handled (`correction.systems`).
//!
//! Deterministic: data time only, ordered maps only; the same input gives
//! bit-identical output.

use crate::correction::{Correction, CorrectionOptions, StationCorrector};
use crate::leveling::{
    AmbiguityKind, Leveler, LevelingEpoch, LevelingMode, LevelingOptions, LevelingOutput,
    NetworkInput, NetworkStatus,
};
use crate::netar::{NetArEpoch, NetArOptions, NetworkAr, NetworkDef};
use crate::snapshot::{LevelStatus, NetworkSnapshot, SignalLevel, Snapshot, StationSnapshot};
use crate::EngineError;
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::ephemeris::Ephemeris;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SignalCode};
use std::collections::{BTreeMap, BTreeSet};

/// Everything the engine is configured with.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct EngineOptions {
    pub correction: CorrectionOptions,
    pub netar: NetArOptions,
    pub leveling: LevelingOptions,
}

/// Per network, what the epoch achieved (for status pages and metrics).
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkSummary {
    /// Satellite pairs (over all baselines) above the AR mask with a fixed
    /// or held L1 integer.
    pub fixed_pairs: usize,
    /// Satellite pairs in the baselines' filters.
    pub pairs: usize,
    /// Wide lanes fixed.
    pub wide_lane_fixed: usize,
    /// L1 leveling status of the network.
    pub status: NetworkStatus,
    /// Satellites leveled (L1 and wide lane).
    pub leveled_sats: usize,
    pub withheld: BTreeSet<Sat>,
    /// Master and auxiliaries that delivered this epoch.
    pub stations_present: usize,
    pub stations: usize,
}

/// What one epoch produced.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineEpoch {
    pub snapshot: Snapshot,
    /// Each delivering station's corrections on its own N̂ (before step 2).
    pub corrections: BTreeMap<String, Vec<Correction>>,
    pub netar: NetArEpoch,
    pub leveling_l1: LevelingOutput,
    pub leveling_wide_lane: LevelingOutput,
    pub summaries: BTreeMap<String, NetworkSummary>,
}

/// What is remembered of one station signal in one network.
#[derive(Debug, Clone, Copy, PartialEq)]
struct LevelTrack {
    time: GpsTime,
    shift: i64,
    level: LevelStatus,
    lock_s: f64,
}

/// Keys of the remembered integer shifts.
type NarKey = (String, String, u8); // network, auxiliary, band 1|2
type ShiftKey = (String, String, Sat, u8); // network, station, sat, band
/// Per network, per station, per signal: its level in that network.
type NetworkLevels = BTreeMap<String, BTreeMap<String, BTreeMap<(Sat, SignalCode), SignalLevel>>>;

/// The network engine with its state across epochs.
#[derive(Debug, Clone)]
pub struct Engine {
    opts: EngineOptions,
    networks: Vec<NetworkDef>,
    positions: BTreeMap<String, [f64; 3]>,
    store: EphemerisStore,
    store_generation: u64,
    correctors: BTreeMap<String, StationCorrector>,
    netar: Option<NetworkAr>,
    lev_l1: Leveler,
    lev_wl: Leveler,
    stations: BTreeMap<String, StationSnapshot>,
    /// Applied NAR shifts of the previous epoch (after the continuity offset).
    nar_applied: BTreeMap<ShiftKey, i64>,
    nar_offsets: BTreeMap<NarKey, i64>,
    /// Applied leveling shifts of the previous epoch per (network, sat), per kind.
    lev_applied: [BTreeMap<(String, Sat), i64>; 2],
    /// Leveling continuity offsets per network, per kind.
    lev_offsets: [BTreeMap<String, i64>; 2],
    tracks: BTreeMap<(String, String, Sat, SignalCode), LevelTrack>,
    levels: NetworkLevels,
    last_time: Option<GpsTime>,
}

impl Engine {
    /// An engine for `networks`; station positions (ECEF metres) may be
    /// given now or later with [`Engine::set_position`] (e.g. from 1005).
    pub fn new(
        networks: Vec<NetworkDef>,
        positions: BTreeMap<String, [f64; 3]>,
        opts: EngineOptions,
    ) -> Result<Engine, EngineError> {
        for n in &networks {
            if n.auxiliaries.contains(&n.master) {
                return Err(EngineError::NetworkStationUnknown {
                    network: n.id.clone(),
                    station: n.master.clone(),
                });
            }
        }
        let mut e = Engine {
            lev_l1: Leveler::new(opts.leveling.clone()),
            lev_wl: Leveler::new(opts.leveling.clone()),
            opts,
            networks,
            positions,
            store: EphemerisStore::new(),
            store_generation: 0,
            correctors: BTreeMap::new(),
            netar: None,
            stations: BTreeMap::new(),
            nar_applied: BTreeMap::new(),
            nar_offsets: BTreeMap::new(),
            lev_applied: [BTreeMap::new(), BTreeMap::new()],
            lev_offsets: [BTreeMap::new(), BTreeMap::new()],
            tracks: BTreeMap::new(),
            levels: BTreeMap::new(),
            last_time: None,
        };
        e.rebuild_netar()?;
        Ok(e)
    }

    /// The options in use.
    pub fn options(&self) -> &EngineOptions {
        &self.opts
    }

    /// The configured networks.
    pub fn networks(&self) -> &[NetworkDef] {
        &self.networks
    }

    /// Known station positions.
    pub fn positions(&self) -> &BTreeMap<String, [f64; 3]> {
        &self.positions
    }

    /// Sets (or moves, by more than 1 mm) a station's antenna position. A
    /// moved station restarts its corrections; the network AR of all
    /// networks restarts when a network station's position changes.
    pub fn set_position(&mut self, station: &str, pos_ecef_m: [f64; 3]) {
        if let Some(old) = self.positions.get(station) {
            let d = cnrtk_gnss::coord::norm(cnrtk_gnss::coord::sub(*old, pos_ecef_m));
            if d <= 1e-3 {
                return;
            }
        }
        self.positions.insert(station.to_string(), pos_ecef_m);
        self.correctors.remove(station);
        self.stations.remove(station);
        let in_network = self
            .networks
            .iter()
            .any(|n| n.master == station || n.auxiliaries.iter().any(|a| a == station));
        if in_network {
            // Every network station now known? Then (re)build network AR.
            self.netar = None;
            let _ = self.rebuild_netar();
        }
    }

    fn rebuild_netar(&mut self) -> Result<(), EngineError> {
        let known = self.networks.iter().all(|n| {
            self.positions.contains_key(&n.master)
                && n.auxiliaries.iter().all(|a| self.positions.contains_key(a))
        });
        if known && !self.networks.is_empty() {
            self.netar = Some(NetworkAr::new(
                &self.networks,
                &self.positions,
                self.opts.netar.clone(),
            )?);
        }
        Ok(())
    }

    /// Network AR runs (every network station's position is known).
    pub fn resolving(&self) -> bool {
        self.netar.is_some()
    }

    /// Adds a broadcast ephemeris; `true` if it is new.
    pub fn add_ephemeris(&mut self, eph: Ephemeris) -> bool {
        let new = self.store.insert(eph);
        if new {
            self.store_generation += 1;
        }
        new
    }

    /// The broadcast ephemerides the corrections are made with.
    pub fn ephemerides(&self) -> &EphemerisStore {
        &self.store
    }

    /// Counts the ephemerides added: a consumer holding a copy of the store
    /// refreshes it when this changes.
    pub fn ephemeris_generation(&self) -> u64 {
        self.store_generation
    }

    /// One epoch: the observations of the stations that delivered `time`
    /// (by station id; a station's epoch of another time is ignored).
    /// Stations without a position are skipped. Epochs not after the
    /// previous one change nothing and return the previous snapshot's
    /// stations with empty results.
    pub fn process(&mut self, time: GpsTime, epochs: &BTreeMap<String, ObsEpoch>) -> EngineEpoch {
        self.process_with(time, epochs, &mut |_| {})
    }

    /// [`Engine::process`] with a hook that sees (and may change) the
    /// epoch's network AR result before the leveling and the level update
    /// use it — for tests that inject a wrong fix on one baseline.
    pub fn process_with(
        &mut self,
        time: GpsTime,
        epochs: &BTreeMap<String, ObsEpoch>,
        netar_hook: &mut dyn FnMut(&mut NetArEpoch),
    ) -> EngineEpoch {
        let stale = self.last_time.is_some_and(|t| time.diff_s(t) <= 0.0);
        let mut corrections: BTreeMap<String, Vec<Correction>> = BTreeMap::new();
        if !stale {
            self.last_time = Some(time);
            for (id, e) in epochs {
                if e.time != time {
                    continue;
                }
                let Some(&pos) = self.positions.get(id) else {
                    continue;
                };
                let opts = &self.opts.correction;
                let c = self
                    .correctors
                    .entry(id.clone())
                    .or_insert_with(|| StationCorrector::new(pos, opts.clone()))
                    .process(e, &self.store);
                corrections.insert(id.clone(), c);
            }
        }
        // Station snapshots on their own N̂ (absent stations keep their last).
        for (id, list) in &corrections {
            let pos = self.positions[id];
            let snap = StationSnapshot::from_corrections(
                time,
                pos,
                list,
                self.stations.get(id),
                LevelStatus::Float,
            );
            self.stations.insert(id.clone(), snap);
        }
        let mut netar = match (&mut self.netar, stale) {
            (Some(ar), false) => ar.process(time, &corrections),
            _ => NetArEpoch {
                time,
                networks: Vec::new(),
            },
        };
        netar_hook(&mut netar);
        let (lev_l1, lev_wl) = if stale {
            (LevelingOutput::default(), LevelingOutput::default())
        } else {
            self.level(&corrections, &netar)
        };
        if !stale {
            self.update_levels(time, &corrections, &netar, &lev_l1, &lev_wl);
        }
        let summaries = self.summaries(&corrections, &netar, &lev_l1, &lev_wl);
        let networks = self
            .networks
            .iter()
            .map(|n| {
                let l1 = lev_l1.networks.get(&n.id);
                let wl = lev_wl.networks.get(&n.id);
                let mut withheld: BTreeSet<Sat> = BTreeSet::new();
                for l in [l1, wl].into_iter().flatten() {
                    withheld.extend(l.withheld.iter().copied());
                }
                let leveled = self.opts.leveling.mode == LevelingMode::On
                    && l1.is_some_and(|l| l.status != NetworkStatus::Unleveled);
                (
                    n.id.clone(),
                    NetworkSnapshot {
                        master: n.master.clone(),
                        auxiliaries: n.auxiliaries.clone(),
                        leveled,
                        withheld,
                        levels: self.levels.get(&n.id).cloned().unwrap_or_default(),
                    },
                )
            })
            .collect();
        EngineEpoch {
            snapshot: Snapshot {
                time,
                stations: self.stations.clone(),
                networks,
            },
            corrections,
            netar,
            leveling_l1: lev_l1,
            leveling_wide_lane: lev_wl,
            summaries,
        }
    }

    /// Step 3: the leveling of L1 and wide lane.
    fn level(
        &mut self,
        corrections: &BTreeMap<String, Vec<Correction>>,
        netar: &NetArEpoch,
    ) -> (LevelingOutput, LevelingOutput) {
        let mut e1 = LevelingEpoch::default();
        let mut ew = LevelingEpoch::default();
        for n in &self.networks {
            let Some(ar) = netar.networks.iter().find(|s| s.network == n.id) else {
                continue;
            };
            let stations: Vec<&String> = std::iter::once(&n.master).chain(&n.auxiliaries).collect();
            let mut own1: BTreeMap<String, BTreeMap<Sat, i64>> = BTreeMap::new();
            let mut ownw: BTreeMap<String, BTreeMap<Sat, i64>> = BTreeMap::new();
            let mut slips = BTreeSet::new();
            for station in stations {
                let Some(list) = corrections.get(station) else {
                    continue;
                };
                let is_master = *station == n.master;
                let (m1, mw) = (
                    own1.entry(station.clone()).or_default(),
                    ownw.entry(station.clone()).or_default(),
                );
                for (sat, (s1, s2)) in dual_signals(list) {
                    let get = |sig: SignalCode| {
                        list.iter()
                            .find(|c| c.sat == sat && c.signal == sig)
                            .and_then(|c| c.ambiguity_cycles.map(|a| (a, c.slip)))
                    };
                    let (Some((a1, slip1)), Some((a2, slip2))) = (get(s1), get(s2)) else {
                        continue;
                    };
                    m1.insert(sat, a1);
                    mw.insert(sat, a1 - a2);
                    if is_master {
                        let continues = |sig: SignalCode| {
                            self.stations
                                .get(station)
                                .and_then(|st| st.signals.get(&(sat, sig)))
                                .is_some_and(|s| !s.slip)
                        };
                        if slip1 || slip2 || !continues(s1) || !continues(s2) {
                            slips.insert(sat);
                        }
                    }
                }
            }
            e1.networks.insert(
                n.id.clone(),
                NetworkInput::from_network_ar(
                    ar,
                    &n.master,
                    &own1,
                    slips.clone(),
                    AmbiguityKind::L1,
                ),
            );
            ew.networks.insert(
                n.id.clone(),
                NetworkInput::from_network_ar(ar, &n.master, &ownw, slips, AmbiguityKind::WideLane),
            );
        }
        (self.lev_l1.update(&e1), self.lev_wl.update(&ew))
    }

    /// Step 4: per network, station and signal, the applied integer shift,
    /// level status, slip and lock.
    fn update_levels(
        &mut self,
        time: GpsTime,
        corrections: &BTreeMap<String, Vec<Correction>>,
        netar: &NetArEpoch,
        lev_l1: &LevelingOutput,
        lev_wl: &LevelingOutput,
    ) {
        let own_continues = |stations: &BTreeMap<String, StationSnapshot>,
                             station: &str,
                             sat: Sat,
                             sig: SignalCode| {
            stations
                .get(station)
                .filter(|s| s.time == time)
                .and_then(|st| st.signals.get(&(sat, sig)))
                .is_some_and(|s| !s.slip)
        };
        let signals_of: BTreeMap<&str, BTreeMap<Sat, (SignalCode, SignalCode)>> = corrections
            .iter()
            .map(|(id, list)| (id.as_str(), dual_signals(list)))
            .collect();

        // --- Network AR shifts (auxiliary onto master), with continuity.
        let mut nar_raw: BTreeMap<ShiftKey, i64> = BTreeMap::new();
        for n in &self.networks {
            let Some(ar) = netar.networks.iter().find(|s| s.network == n.id) else {
                continue;
            };
            for b in ar.baselines.iter().filter(|b| b.master == n.master) {
                let Some(r) = b.reference else { continue };
                let mut any = false;
                for p in &b.pairs {
                    if let Some(l1) = p.l1_cycles {
                        any = true;
                        nar_raw.insert((n.id.clone(), b.auxiliary.clone(), p.sat, 1), l1);
                        if let Some(l2) = p.l2_cycles() {
                            nar_raw.insert((n.id.clone(), b.auxiliary.clone(), p.sat, 2), l2);
                        }
                    }
                }
                if any {
                    for band in [1, 2] {
                        nar_raw.insert((n.id.clone(), b.auxiliary.clone(), r, band), 0);
                    }
                }
            }
        }
        // Continuity offsets per (network, auxiliary, band).
        let mut groups: BTreeMap<NarKey, Vec<i64>> = BTreeMap::new();
        for ((net, aux, sat, band), raw) in &nar_raw {
            let Some(prev) = self
                .nar_applied
                .get(&(net.clone(), aux.clone(), *sat, *band))
            else {
                continue;
            };
            let master = &self
                .networks
                .iter()
                .find(|n| &n.id == net)
                .expect("raw shifts come from configured networks")
                .master;
            let cont = [master.as_str(), aux.as_str()].iter().all(|st| {
                signals_of
                    .get(st)
                    .and_then(|m| m.get(sat))
                    .is_some_and(|&(s1, s2)| {
                        let sig = if *band == 1 { s1 } else { s2 };
                        own_continues(&self.stations, st, *sat, sig)
                    })
            });
            if cont {
                groups
                    .entry((net.clone(), aux.clone(), *band))
                    .or_default()
                    .push(prev - raw);
            }
        }
        for (k, diffs) in groups {
            self.nar_offsets.insert(k, mode(&diffs));
        }
        let mut nar_applied = BTreeMap::new();
        for ((net, aux, sat, band), raw) in nar_raw {
            let off = self
                .nar_offsets
                .get(&(net.clone(), aux.clone(), band))
                .copied()
                .unwrap_or(0);
            nar_applied.insert((net, aux, sat, band), raw + off);
        }
        self.nar_applied = nar_applied;

        // --- Leveling shifts, one continuity offset per kind and network.
        let leveling_on = self.opts.leveling.mode == LevelingMode::On;
        let mut lev_now: [BTreeMap<(String, Sat), i64>; 2] = [BTreeMap::new(), BTreeMap::new()];
        if leveling_on {
            for (k, out) in [lev_l1, lev_wl].into_iter().enumerate() {
                for (net, l) in &out.networks {
                    let mut diffs = Vec::new();
                    if l.status == NetworkStatus::Unleveled {
                        continue;
                    }
                    let Some(n) = self.networks.iter().find(|n| &n.id == net) else {
                        continue;
                    };
                    for (sat, x) in &l.shifts {
                        if let Some(prev) = self.lev_applied[k].get(&(net.clone(), *sat)) {
                            let cont = signals_of
                                .get(n.master.as_str())
                                .and_then(|m| m.get(sat))
                                .is_some_and(|&(s1, s2)| {
                                    own_continues(&self.stations, &n.master, *sat, s1)
                                        && own_continues(&self.stations, &n.master, *sat, s2)
                                });
                            if cont {
                                diffs.push(prev - x);
                            }
                        }
                    }
                    if !diffs.is_empty() {
                        self.lev_offsets[k].insert(net.clone(), mode(&diffs));
                    }
                }
                let others: Vec<i64> = self.lev_offsets[k].values().copied().collect();
                let fallback = mode(&others);
                for (net, l) in &out.networks {
                    if l.status == NetworkStatus::Unleveled {
                        continue;
                    }
                    let off = *self.lev_offsets[k].entry(net.clone()).or_insert(fallback);
                    for (sat, x) in &l.shifts {
                        lev_now[k].insert((net.clone(), *sat), x + off);
                    }
                }
            }
        }

        // --- Per network, station and signal: shift, level, slip, lock.
        let mut levels: NetworkLevels = BTreeMap::new();
        let mut tracks = BTreeMap::new();
        for n in &self.networks {
            let mut per_station = BTreeMap::new();
            for station in std::iter::once(&n.master).chain(&n.auxiliaries) {
                let Some(sigs) = signals_of.get(station.as_str()) else {
                    // Not delivered this epoch: keep what it had (late
                    // stations are extrapolated by the interpolation).
                    if let Some(prev) = self.levels.get(&n.id).and_then(|l| l.get(station)) {
                        per_station.insert(station.clone(), prev.clone());
                        for key in prev.keys() {
                            let k = (n.id.clone(), station.clone(), key.0, key.1);
                            if let Some(t) = self.tracks.get(&k) {
                                tracks.insert(k, *t);
                            }
                        }
                    }
                    continue;
                };
                let is_master = *station == n.master;
                let mut map = BTreeMap::new();
                for (&sat, &(s1, s2)) in sigs {
                    for (band, sig) in [(1u8, s1), (2u8, s2)] {
                        let nar = if is_master {
                            Some(0)
                        } else {
                            self.nar_applied
                                .get(&(n.id.clone(), station.clone(), sat, band))
                                .copied()
                        };
                        let Some(nar) = nar else { continue };
                        let l1 = lev_now[0].get(&(n.id.clone(), sat));
                        let wl = lev_now[1].get(&(n.id.clone(), sat));
                        let lev = match (band, l1, wl) {
                            (1, Some(x1), _) => Some(*x1),
                            (2, Some(x1), Some(xw)) => Some(x1 - xw),
                            _ => None,
                        };
                        let (shift, level) = match lev {
                            Some(x) => (nar + x, LevelStatus::Leveled),
                            None => (nar, LevelStatus::NetworkFixed),
                        };
                        let key = (n.id.clone(), station.clone(), sat, sig);
                        let own_ok = own_continues(&self.stations, station, sat, sig);
                        let prev = self.tracks.get(&key).filter(|t| {
                            time.diff_s(t.time) > 0.0
                                && time.diff_s(t.time) <= self.opts.correction.max_gap_s
                        });
                        let continues = match prev {
                            None => false,
                            Some(p) if p.level != level => false,
                            // The leveling ties a new own arc to the same common level.
                            Some(p) if level == LevelStatus::Leveled => !own_ok || p.shift == shift,
                            Some(p) => own_ok && p.shift == shift,
                        };
                        let lock_s = match prev {
                            Some(p) if continues => p.lock_s + time.diff_s(p.time),
                            _ => 0.0,
                        };
                        tracks.insert(
                            key,
                            LevelTrack {
                                time,
                                shift,
                                level,
                                lock_s,
                            },
                        );
                        map.insert(
                            (sat, sig),
                            SignalLevel {
                                shift_cycles: shift,
                                level,
                                slip: !continues,
                                lock_s,
                            },
                        );
                    }
                }
                per_station.insert(station.clone(), map);
            }
            levels.insert(n.id.clone(), per_station);
        }
        self.lev_applied = lev_now;
        self.levels = levels;
        self.tracks = tracks;
    }

    fn summaries(
        &self,
        corrections: &BTreeMap<String, Vec<Correction>>,
        netar: &NetArEpoch,
        lev_l1: &LevelingOutput,
        lev_wl: &LevelingOutput,
    ) -> BTreeMap<String, NetworkSummary> {
        let ar_mask = self.opts.netar.ar_mask_rad;
        self.networks
            .iter()
            .map(|n| {
                let mut s = NetworkSummary {
                    fixed_pairs: 0,
                    pairs: 0,
                    wide_lane_fixed: 0,
                    status: lev_l1
                        .networks
                        .get(&n.id)
                        .map(|l| l.status)
                        .unwrap_or(NetworkStatus::Unleveled),
                    leveled_sats: 0,
                    withheld: BTreeSet::new(),
                    stations_present: std::iter::once(&n.master)
                        .chain(&n.auxiliaries)
                        .filter(|s| corrections.contains_key(*s))
                        .count(),
                    stations: 1 + n.auxiliaries.len(),
                };
                if let Some(ar) = netar.networks.iter().find(|a| a.network == n.id) {
                    for p in ar.baselines.iter().flat_map(|b| &b.pairs) {
                        if p.elevation_rad < ar_mask {
                            continue;
                        }
                        s.pairs += 1;
                        s.fixed_pairs += usize::from(p.l1_cycles.is_some());
                        s.wide_lane_fixed += usize::from(p.wide_lane_cycles.is_some());
                    }
                }
                if let (Some(a), Some(b)) = (lev_l1.networks.get(&n.id), lev_wl.networks.get(&n.id))
                {
                    if self.opts.leveling.mode == LevelingMode::On {
                        s.leveled_sats =
                            a.shifts.keys().filter(|k| b.shifts.contains_key(k)).count();
                    }
                    s.withheld.extend(a.withheld.iter().copied());
                    s.withheld.extend(b.withheld.iter().copied());
                }
                (n.id.clone(), s)
            })
            .collect()
    }
}

/// Per satellite, the phase signals of bands 1 and 2 that network AR uses
/// (the first signal of each band with a phase and a wavelength).
fn dual_signals(list: &[Correction]) -> BTreeMap<Sat, (SignalCode, SignalCode)> {
    let mut out: BTreeMap<Sat, (Option<SignalCode>, Option<SignalCode>)> = BTreeMap::new();
    for c in list {
        if c.phase_m.is_none() || c.wavelength_m.is_none() {
            continue;
        }
        let e = out.entry(c.sat).or_default();
        match c.signal.band_number() {
            1 if e.0.is_none() => e.0 = Some(c.signal),
            2 if e.1.is_none() => e.1 = Some(c.signal),
            _ => {}
        }
    }
    out.into_iter()
        .filter_map(|(s, (a, b))| Some((s, (a?, b?))))
        .collect()
}

/// The most common value (ties: the smallest magnitude, then the smallest).
fn mode(values: &[i64]) -> i64 {
    let mut count: BTreeMap<i64, usize> = BTreeMap::new();
    for v in values {
        *count.entry(*v).or_insert(0) += 1;
    }
    count
        .into_iter()
        .max_by(|a, b| {
            a.1.cmp(&b.1)
                .then_with(|| b.0.abs().cmp(&a.0.abs()))
                .then_with(|| b.0.cmp(&a.0))
        })
        .map(|(v, _)| v)
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mode_prefers_the_most_common_then_the_smallest_magnitude() {
        assert_eq!(mode(&[]), 0);
        assert_eq!(mode(&[3, 3, -1]), 3);
        assert_eq!(mode(&[2, -1]), -1);
        assert_eq!(mode(&[1, -1]), -1);
        assert_eq!(mode(&[0, 5, 5, 0]), 0);
    }
}
