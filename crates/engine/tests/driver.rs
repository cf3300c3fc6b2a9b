//! The engine driver ([`cnrtk_engine::driver::Engine`], DESIGN §2) on
//! synthetic observations with known integer ambiguities (`support`): 9
//! stations on a triangular grid 60 km apart, 8 triangular networks (some
//! sharing their master, some stations master in one network and auxiliary
//! in others), 12 GPS satellites, 30 s epochs.
//!
//! Every run checks, at every epoch, with the true ambiguity N of every arc
//! and `e = N − N̂_served` (N̂ as `NetworkSnapshot::signal` serves it):
//! - continuity: a served signal without `slip` has the same `e` as at the
//!   previous epoch (the served phase does not jump);
//! - the network level: inside a network, the between-satellite `e` of every
//!   fixed station signal is the same (network AR, §2.2);
//! - with leveling on, the common level: the between-satellite `e` of every
//!   leveled signal is the same at every station of every network (§2.4,
//!   paper eqs. 7–9).

mod support;

use cnrtk_engine::driver::{Engine, EngineEpoch, EngineOptions};
use cnrtk_engine::leveling::{LevelingMode, NetworkStatus};
use cnrtk_engine::snapshot::LevelStatus;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SignalCode};
use std::collections::{BTreeMap, BTreeSet};
use support::{constellation, Layout, Sim, SimOptions};

/// Epochs after which every network is fixed (the L1 search waits 60 epochs).
const WARM_UP: usize = 70;

fn layout() -> Layout {
    Layout::triangle_grid(3, 3, 60.0, 36.0, 127.5, 8)
}

fn t0() -> GpsTime {
    GpsTime::new(2300, 300_000.0)
}

/// One served signal: (network, station, sat, signal).
type Key = (String, String, Sat, SignalCode);
/// Signals of one group: (sat, signal, e).
type Signals = Vec<(Sat, SignalCode, i64)>;
/// Between-satellite values seen: (band, i, j) → (value, where).
type Seen = BTreeMap<(u8, Sat, Sat), (i64, String)>;
/// A station's fixed signals per network: network → (sat, signal) → N̂.
type PerNetwork<'a> = BTreeMap<&'a str, BTreeMap<(Sat, SignalCode), i64>>;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Served {
    /// N̂ as served.
    ambiguity: i64,
    /// True N minus served N̂.
    e: i64,
    level: LevelStatus,
    slip: bool,
}

/// Every signal a network serves from a station that delivered this epoch,
/// with a level (fixed or leveled).
fn served(out: &EngineEpoch, sim: &Sim) -> BTreeMap<Key, Served> {
    let mut m = BTreeMap::new();
    for (net_id, net) in &out.snapshot.networks {
        for (station, levels) in &net.levels {
            if !out.corrections.contains_key(station) {
                continue;
            }
            let Some(st) = out.snapshot.stations.get(station) else {
                continue;
            };
            for (key, lvl) in levels {
                let Some(sig) = st.signals.get(key) else {
                    continue;
                };
                let s = net.signal(station, *key, sig);
                let (Some(a), Some(n)) = (
                    s.ambiguity_cycles,
                    sim.truth(station, key.0, key.1.band_number()),
                ) else {
                    continue;
                };
                assert_eq!(s.level, lvl.level);
                m.insert(
                    (net_id.clone(), station.clone(), key.0, key.1),
                    Served {
                        ambiguity: a,
                        e: n - a,
                        level: lvl.level,
                        slip: lvl.slip,
                    },
                );
            }
        }
    }
    m
}

/// Violations of the invariants of the module doc, with a few examples.
#[derive(Debug, Default)]
struct Stats {
    continuity_checked: usize,
    network_pairs_checked: usize,
    common_pairs_checked: usize,
    violations: Vec<String>,
}

impl Stats {
    fn fail(&mut self, msg: String) {
        if self.violations.len() < 20 {
            eprintln!("violation: {msg}");
        }
        self.violations.push(msg);
    }
    fn assert_clean(&self) {
        assert!(
            self.violations.is_empty(),
            "{} violations, first: {:?}",
            self.violations.len(),
            self.violations.first()
        );
        assert!(self.continuity_checked > 0 && self.network_pairs_checked > 0);
    }
}

/// Between-satellite `e` per band of one group of signals must agree:
/// records `(band, i, j) → e_i − e_j` in `seen` and reports disagreements.
fn check_pairs(
    what: &str,
    group: &str,
    sigs: &[(Sat, SignalCode, i64)],
    seen: &mut Seen,
    checked: &mut usize,
    fails: &mut Vec<String>,
) {
    for (a, (si, gi, ei)) in sigs.iter().enumerate() {
        for (sj, gj, ej) in &sigs[a + 1..] {
            if gi.band_number() != gj.band_number() {
                continue;
            }
            let k = (gi.band_number(), *si, *sj);
            let d = ei - ej;
            *checked += 1;
            match seen.get(&k) {
                Some((v, other)) if *v != d => fails.push(format!(
                    "{what}: band {} {si}-{sj}: {group} has {d}, {other} has {v}",
                    k.0
                )),
                Some(_) => {}
                None => {
                    seen.insert(k, (d, group.to_string()));
                }
            }
        }
    }
}

/// Runs the engine on the generator, epoch by epoch, checking the invariants.
struct Harness {
    sim: Sim,
    engine: Engine,
    k: usize,
    leveling: LevelingMode,
    prev: BTreeMap<Key, Served>,
    stats: Stats,
}

impl Harness {
    fn new(leveling: LevelingMode, seed: u64) -> Harness {
        let l = layout();
        let mut opts = EngineOptions::default();
        opts.leveling.mode = leveling;
        Harness::with(l.positions(), opts, seed)
    }

    fn with(positions: BTreeMap<String, [f64; 3]>, opts: EngineOptions, seed: u64) -> Harness {
        let l = layout();
        let eph = constellation(12, t0(), l.center, 45.0, seed);
        let leveling = opts.leveling.mode;
        let mut engine = Engine::new(l.networks.clone(), positions, opts).expect("engine");
        for e in &eph {
            engine.add_ephemeris(e.clone());
        }
        Harness {
            sim: Sim::new(l, eph, SimOptions::new(t0(), 30.0, seed)),
            engine,
            k: 0,
            leveling,
            prev: BTreeMap::new(),
            stats: Stats::default(),
        }
    }

    /// One epoch; `edit` may change the observations (outages, hidden
    /// satellites) before the engine sees them.
    fn step_with(
        &mut self,
        edit: impl FnOnce(&mut BTreeMap<String, ObsEpoch>),
    ) -> (EngineEpoch, BTreeMap<Key, Served>) {
        let (t, mut obs) = self.sim.epoch(self.k);
        edit(&mut obs);
        let out = self.engine.process(t, &obs);
        let now = served(&out, &self.sim);
        self.check(&now);
        self.prev = now.clone();
        self.k += 1;
        (out, now)
    }

    fn step(&mut self) -> (EngineEpoch, BTreeMap<Key, Served>) {
        self.step_with(|_| {})
    }

    fn run_to(&mut self, k: usize) -> Option<(EngineEpoch, BTreeMap<Key, Served>)> {
        let mut last = None;
        while self.k < k {
            last = Some(self.step());
        }
        last
    }

    fn check(&mut self, now: &BTreeMap<Key, Served>) {
        let k = self.k;
        let mut fails = Vec::new();
        // Continuity.
        for (key, s) in now {
            if let Some(p) = self.prev.get(key) {
                self.stats.continuity_checked += 1;
                if !s.slip && s.e != p.e {
                    fails.push(format!(
                        "epoch {k}: {key:?} jumps by {} cycles without a slip ({:?} → {:?})",
                        p.e - s.e,
                        p.level,
                        s.level
                    ));
                }
            }
        }
        // Network level, and the common level.
        let mut groups: BTreeMap<(&str, &str), Signals> = BTreeMap::new();
        for ((n, st, sat, sig), s) in now {
            groups
                .entry((n.as_str(), st.as_str()))
                .or_default()
                .push((*sat, *sig, s.e));
        }
        let mut per_network: BTreeMap<&str, Seen> = BTreeMap::new();
        for ((n, st), sigs) in &groups {
            let seen = per_network.entry(n).or_default();
            check_pairs(
                &format!("epoch {k} network level of {n}"),
                st,
                sigs,
                seen,
                &mut self.stats.network_pairs_checked,
                &mut fails,
            );
        }
        if self.leveling == LevelingMode::On {
            let mut seen = BTreeMap::new();
            for (n, st) in groups.keys() {
                let leveled: Signals = now
                    .iter()
                    .filter(|((nn, ss, _, _), s)| {
                        nn == n && ss == st && s.level == LevelStatus::Leveled
                    })
                    .map(|((_, _, sat, sig), s)| (*sat, *sig, s.e))
                    .collect();
                check_pairs(
                    &format!("epoch {k} common level"),
                    &format!("{n}/{st}"),
                    &leveled,
                    &mut seen,
                    &mut self.stats.common_pairs_checked,
                    &mut fails,
                );
            }
        }
        for f in fails {
            self.stats.fail(f);
        }
    }
}

fn network_stations(l: &Layout, net: &str) -> Vec<String> {
    l.networks
        .iter()
        .filter(|n| n.id == net)
        .flat_map(|n| std::iter::once(n.master.clone()).chain(n.auxiliaries.clone()))
        .collect()
}

/// Pairs (i, j) of fixed signals of one band at a station shared by two
/// networks: (compared, different between-satellite served N̂, different
/// where the two networks share their master).
fn shared_station_differences(l: &Layout, now: &BTreeMap<Key, Served>) -> (usize, usize, usize) {
    let master: BTreeMap<&str, &str> = l
        .networks
        .iter()
        .map(|n| (n.id.as_str(), n.master.as_str()))
        .collect();
    let mut by_station: BTreeMap<&str, PerNetwork> = BTreeMap::new();
    for ((n, st, sat, sig), s) in now {
        if s.level != LevelStatus::Float {
            by_station
                .entry(st.as_str())
                .or_default()
                .entry(n.as_str())
                .or_default()
                .insert((*sat, *sig), s.ambiguity);
        }
    }
    let (mut compared, mut differ, mut differ_same_master) = (0, 0, 0);
    for nets in by_station.values() {
        let list: Vec<_> = nets.iter().collect();
        for (a, (na, ma)) in list.iter().enumerate() {
            for (nb, mb) in &list[a + 1..] {
                let common: Vec<(&(Sat, SignalCode), i64, i64)> = ma
                    .iter()
                    .filter_map(|(k, va)| mb.get(k).map(|vb| (k, *va, *vb)))
                    .collect();
                for (x, (kx, ax, bx)) in common.iter().enumerate() {
                    for (ky, ay, by) in &common[x + 1..] {
                        if kx.1.band_number() != ky.1.band_number() {
                            continue;
                        }
                        compared += 1;
                        if ax - ay != bx - by {
                            differ += 1;
                            if master[**na] == master[**nb] {
                                differ_same_master += 1;
                            }
                        }
                    }
                }
            }
        }
    }
    (compared, differ, differ_same_master)
}

fn all_leveled(out: &EngineEpoch) -> bool {
    out.summaries
        .values()
        .all(|s| s.status != NetworkStatus::Unleveled && s.fixed_pairs == s.pairs && s.pairs > 0)
}

#[test]
fn synthetic_layout_has_shared_masters_and_mixed_roles() {
    let l = layout();
    assert_eq!((l.stations.len(), l.networks.len()), (9, 8));
    let masters: Vec<&str> = l.networks.iter().map(|n| n.master.as_str()).collect();
    let distinct: BTreeSet<&str> = masters.iter().copied().collect();
    assert!(
        distinct.len() < masters.len(),
        "some networks share a master"
    );
    let mixed = l
        .networks
        .iter()
        .any(|n| l.networks.iter().any(|o| o.auxiliaries.contains(&n.master)));
    assert!(
        mixed,
        "a station is master in one network, auxiliary in another"
    );
    for s in &l.stations {
        assert!(
            l.networks
                .iter()
                .any(|n| n.master == s.id || n.auxiliaries.contains(&s.id)),
            "{} in no network",
            s.id
        );
    }
}

#[test]
fn same_input_gives_identical_epoch_sequences() {
    let run = || {
        let mut h = Harness::new(LevelingMode::On, 3);
        let mut v = Vec::new();
        for _ in 0..WARM_UP + 5 {
            v.push(h.step().0);
        }
        h.stats.assert_clean();
        v
    };
    let (a, b) = (run(), run());
    assert!(
        all_leveled(&a[a.len() - 1]),
        "the runs reach fixed networks"
    );
    assert!(a == b, "two runs on the same input differ");
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
}

#[test]
fn leveling_gives_one_level_at_shared_stations_equal_to_truth() {
    let l = layout();
    let mut h = Harness::new(LevelingMode::On, 4);
    let mut compared = 0;
    for k in 0..WARM_UP + 30 {
        let (out, now) = h.step();
        if k >= WARM_UP {
            assert!(all_leveled(&out), "epoch {k}: {:?}", out.summaries);
            assert!(out.leveling_l1.closure_failures.is_empty());
            assert!(out.leveling_l1.links_checked > 0);
            let leveled = now
                .values()
                .filter(|s| s.level == LevelStatus::Leveled)
                .count();
            assert_eq!(leveled, now.len(), "epoch {k}: every fixed signal leveled");
            let (c, d, _) = shared_station_differences(&l, &now);
            assert_eq!(
                d, 0,
                "epoch {k}: {d} of {c} pairs differ at shared stations"
            );
            compared += c;
        }
    }
    h.stats.assert_clean();
    eprintln!(
        "leveled: {compared} between-satellite pairs compared at shared stations, all identical; \
         {} common-level pairs checked against truth",
        h.stats.common_pairs_checked
    );
    assert!(compared > 1000 && h.stats.common_pairs_checked > 1000);
}

#[test]
fn leveling_off_keeps_each_network_on_its_masters_level() {
    let l = layout();
    let mut h = Harness::new(LevelingMode::Off, 4);
    let (out, now) = h.run_to(WARM_UP + 10).expect("epochs");
    h.stats.assert_clean();
    assert!(out
        .summaries
        .values()
        .all(|s| s.fixed_pairs == s.pairs && s.pairs > 0));
    assert!(now.values().all(|s| s.level == LevelStatus::NetworkFixed));
    // Each network's level is its master's own: e equals the master's own δN = N − N̂_own.
    let own = |st: &str, key: &(Sat, SignalCode)| -> i64 {
        let n = h.sim.truth(st, key.0, key.1.band_number()).expect("truth");
        n - out.snapshot.stations[st].signals[key]
            .ambiguity_cycles
            .expect("own N̂")
    };
    let mut masters_differ = 0;
    for net in &l.networks {
        let m: BTreeMap<(Sat, SignalCode), i64> = now
            .iter()
            .filter(|((n, st, _, _), _)| *n == net.id && *st == net.master)
            .map(|((_, _, sat, sig), s)| ((*sat, *sig), s.e))
            .collect();
        assert!(!m.is_empty());
        for (key, e) in &m {
            assert_eq!(*e, own(&net.master, key), "{} master level", net.id);
        }
        for other in &l.networks {
            if other.master == net.master {
                continue;
            }
            let keys: Vec<&(Sat, SignalCode)> = m.keys().collect();
            for (a, ka) in keys.iter().enumerate() {
                for kb in &keys[a + 1..] {
                    if ka.1 == kb.1 {
                        let d_net = own(&net.master, ka) - own(&net.master, kb);
                        let d_other = own(&other.master, ka) - own(&other.master, kb);
                        masters_differ += usize::from(d_net != d_other);
                    }
                }
            }
        }
    }
    assert!(masters_differ > 0, "the masters' own N̂ differ");
    let (c, d, same_master) = shared_station_differences(&l, &now);
    eprintln!(
        "leveling off: {d} of {c} between-satellite pairs differ at shared stations \
         ({masters_differ} master pairs differ)"
    );
    assert!(d > 0, "different masters give different levels");
    assert_eq!(
        same_master, 0,
        "networks sharing a master share its level (eq. 9)"
    );
}

#[test]
fn master_slip_keeps_the_served_level_continuous() {
    let l = layout();
    let mut h = Harness::new(LevelingMode::On, 5);
    let (out, before) = h.run_to(WARM_UP).expect("epochs");
    assert!(all_leveled(&out));
    // A master of two networks, a satellite that is no reference.
    let master = "S101";
    let nets: Vec<&str> = l
        .networks
        .iter()
        .filter(|n| n.master == master)
        .map(|n| n.id.as_str())
        .collect();
    assert!(nets.len() >= 2);
    let involved: BTreeSet<&str> = l
        .networks
        .iter()
        .filter(|n| network_stations(&l, &n.id).iter().any(|s| s == master))
        .map(|n| n.id.as_str())
        .collect();
    let refs: BTreeSet<Sat> = out
        .netar
        .networks
        .iter()
        .filter_map(|n| n.reference)
        .chain(out.leveling_l1.reference)
        .collect();
    let sat = out.snapshot.stations[master]
        .signals
        .keys()
        .map(|k| k.0)
        .find(|s| !refs.contains(s))
        .expect("a satellite that is no reference");
    h.sim.slip(master, sat, [7, 5]);
    let (out, after) = h.step();
    assert!(out.corrections[master]
        .iter()
        .any(|c| c.sat == sat && c.slip));
    // Every other leveled signal goes on: same level, no slip flag.
    let mut continued = 0;
    for (key, p) in &before {
        let affected = key.2 == sat && involved.contains(key.0.as_str());
        if affected || p.level != LevelStatus::Leveled {
            continue;
        }
        let s = after.get(key).unwrap_or_else(|| panic!("{key:?} served"));
        assert_eq!(s.level, LevelStatus::Leveled, "{key:?}");
        assert!(!s.slip, "{key:?} flagged");
        assert_eq!(s.ambiguity, p.ambiguity, "{key:?}");
        continued += 1;
    }
    assert!(continued > 100, "{continued}");
    // The slipped satellite is not served as leveled from the new arc
    // without a fixed link; it is leveled again after the re-fix, on the
    // same common level (checked by the harness against truth at every
    // epoch, through the networks that kept it).
    let releveled = (0..100).find_map(|i| {
        let (_, now) = h.step();
        let back = nets.iter().all(|n| {
            [SignalCode::new('1', 'C'), SignalCode::new('2', 'W')]
                .iter()
                .all(|sig| {
                    now.get(&(n.to_string(), master.to_string(), sat, *sig))
                        .is_some_and(|s| s.level == LevelStatus::Leveled)
                })
        });
        back.then_some(i + 1)
    });
    eprintln!("master slip of {sat} at {master}: leveled again after {releveled:?} epochs");
    assert!(releveled.is_some(), "re-leveled within 100 epochs");
    h.stats.assert_clean();
}

#[test]
fn station_outage_keeps_the_others_and_relevels_without_a_jump() {
    let l = layout();
    let mut h = Harness::new(LevelingMode::On, 6);
    let (out, before) = h.run_to(WARM_UP).expect("epochs");
    assert!(all_leveled(&out));
    // A master of networks, also auxiliary of others; out for 3 epochs
    // (the gap of 2 min keeps its arcs: `max_gap_s` is 150 s).
    let station = "S101";
    let involved: BTreeSet<String> = l
        .networks
        .iter()
        .filter(|n| network_stations(&l, &n.id).iter().any(|s| s == station))
        .map(|n| n.id.clone())
        .collect();
    let untouched: Vec<String> = l
        .networks
        .iter()
        .filter(|n| !involved.contains(&n.id))
        .map(|n| n.id.clone())
        .collect();
    assert!(!untouched.is_empty());
    for _ in 0..3 {
        let (out, now) = h.step_with(|obs| {
            obs.remove(station);
        });
        for n in &untouched {
            let s = &out.summaries[n];
            assert!(
                s.status != NetworkStatus::Unleveled && s.fixed_pairs == s.pairs,
                "{n}"
            );
        }
        // Untouched networks keep serving every signal, continuously.
        for (key, p) in before.iter().filter(|(k, _)| untouched.contains(&k.0)) {
            let s = now.get(key).unwrap_or_else(|| panic!("{key:?}"));
            assert!(!s.slip && s.ambiguity == p.ambiguity, "{key:?}");
        }
        // The station's networks do not serve it meanwhile.
        assert!(!now.keys().any(|k| k.1 == station));
    }
    // Back: its networks re-level within a few epochs, on the same level.
    let mut back_after = None;
    for i in 0..10 {
        let (out, now) = h.step();
        if involved
            .iter()
            .all(|n| out.summaries[n].status != NetworkStatus::Unleveled)
            && before
                .iter()
                .filter(|(k, _)| involved.contains(&k.0))
                .all(|(k, _)| now.get(k).is_some_and(|s| s.level == LevelStatus::Leveled))
        {
            for (key, p) in &before {
                let s = &now[key];
                assert_eq!(
                    s.e, p.e,
                    "{key:?}: the level after the outage differs from before"
                );
                assert_eq!(s.ambiguity, p.ambiguity, "{key:?}");
            }
            back_after = Some(i + 1);
            break;
        }
    }
    eprintln!("outage of {station}: networks re-leveled {back_after:?} epochs after its return");
    assert!(back_after.is_some(), "re-leveled within 10 epochs");
    h.stats.assert_clean();
}

/// Hides `hidden(out)` (satellites chosen from the warmed-up epoch) from
/// every station for 2 epochs (their arcs continue afterwards) and checks
/// that every other leveled signal keeps its served N̂, without a slip flag.
fn hide_and_check(
    opts: EngineOptions,
    seed: u64,
    hidden: impl Fn(&EngineEpoch) -> BTreeSet<Sat>,
) -> (Harness, EngineEpoch, EngineEpoch) {
    let mut h = Harness::with(layout().positions(), opts, seed);
    let (warm, before) = h.run_to(WARM_UP).expect("epochs");
    assert!(all_leveled(&warm));
    let hidden = hidden(&warm);
    let mut prev = before;
    let mut first = None;
    let mut checked = 0;
    for i in 0..4 {
        let hide = i < 2;
        let (out, now) = h.step_with(|obs| {
            if hide {
                for e in obs.values_mut() {
                    e.sats.retain(|s| !hidden.contains(&s.sat));
                }
            }
        });
        for (key, p) in prev.iter().filter(|(k, _)| !hidden.contains(&k.2)) {
            let s = now
                .get(key)
                .unwrap_or_else(|| panic!("{key:?} served at {i}"));
            assert_eq!(s.level, LevelStatus::Leveled, "{key:?}");
            assert!(!s.slip, "{key:?} flagged at {i}");
            assert_eq!(s.ambiguity, p.ambiguity, "{key:?}: common jump at {i}");
            checked += 1;
        }
        prev = now;
        first.get_or_insert(out);
    }
    assert!(checked > 1000, "{checked}");
    h.stats.assert_clean();
    (h, warm, first.expect("epochs"))
}

#[test]
fn reference_satellite_change_gives_no_common_jump() {
    // The satellite that is every network's reference and the leveling
    // reference disappears: both change.
    let (_, warm, out) = hide_and_check(EngineOptions::default(), 7, |w| {
        w.netar
            .networks
            .iter()
            .filter_map(|n| n.reference)
            .chain(w.leveling_l1.reference)
            .collect()
    });
    let refs = |e: &EngineEpoch| -> Vec<Option<Sat>> {
        e.netar.networks.iter().map(|n| n.reference).collect()
    };
    assert!(refs(&warm)
        .iter()
        .zip(refs(&out))
        .all(|(a, b)| a.is_some() && b.is_some() && *a != b));
    assert_ne!(warm.leveling_l1.reference, out.leveling_l1.reference);
    // Only the networks' reference changes; the leveling reference is fixed
    // by configuration to another satellite.
    let mut opts = EngineOptions::default();
    let lev_ref = Sat::new(cnrtk_gnss::System::Gps, 12);
    opts.leveling.reference = Some(lev_ref);
    let (_, warm, out) = hide_and_check(opts, 7, |w| {
        w.netar
            .networks
            .iter()
            .filter_map(|n| n.reference)
            .filter(|r| *r != lev_ref)
            .collect()
    });
    assert!(refs(&warm).iter().all(|r| *r != Some(lev_ref)));
    assert!(refs(&warm).iter().zip(refs(&out)).all(|(a, b)| *a != b));
    assert_eq!(warm.leveling_l1.reference, Some(lev_ref));
    assert_eq!(out.leveling_l1.reference, Some(lev_ref));
}

#[test]
fn late_position_starts_resolution() {
    let l = layout();
    let late = "S202";
    let mut positions = l.positions();
    let pos = positions.remove(late).expect("station");
    let mut h = Harness::with(positions, EngineOptions::default(), 8);
    assert!(!h.engine.resolving());
    for _ in 0..10 {
        let (out, now) = h.step();
        assert!(out.netar.networks.is_empty());
        // Only masters serve, on their own N̂ (their own level).
        assert!(now.iter().all(|(k, s)| {
            s.level == LevelStatus::NetworkFixed
                && s.ambiguity
                    == out.snapshot.stations[&k.1].signals[&(k.2, k.3)]
                        .ambiguity_cycles
                        .expect("own N̂")
                && l.networks.iter().any(|n| n.id == k.0 && n.master == k.1)
        }));
        assert!(!out.corrections.contains_key(late));
        assert_eq!(out.corrections.len(), l.stations.len() - 1);
        assert!(out.summaries.values().all(|s| s.fixed_pairs == 0));
    }
    h.engine.set_position(late, pos);
    assert!(h.engine.resolving());
    let start = h.k;
    let (out, now) = h.run_to(start + WARM_UP).expect("epochs");
    assert!(out.corrections.contains_key(late));
    assert!(all_leveled(&out), "{:?}", out.summaries);
    assert!(now.keys().any(|k| k.1 == late));
    h.stats.assert_clean();
}

#[test]
fn an_auxiliary_outage_leaves_its_networks_fixed_and_leveled_on_the_other_stations() {
    let l = layout();
    let mut h = Harness::new(LevelingMode::On, 6);
    let (out, before) = h.run_to(WARM_UP).expect("epochs");
    assert!(all_leveled(&out));
    let masters: BTreeSet<&str> = l.networks.iter().map(|n| n.master.as_str()).collect();
    let station = l
        .networks
        .iter()
        .flat_map(|n| n.auxiliaries.iter())
        .find(|a| !masters.contains(a.as_str()))
        .expect("a station that is an auxiliary only")
        .clone();
    let involved: Vec<String> = l
        .networks
        .iter()
        .filter(|n| n.auxiliaries.contains(&station))
        .map(|n| n.id.clone())
        .collect();
    assert!(!involved.is_empty());
    for _ in 0..3 {
        let (out, now) = h.step_with(|obs| {
            obs.remove(&station);
        });
        for n in &involved {
            let s = &out.summaries[n];
            assert!(
                s.status != NetworkStatus::Unleveled && s.fixed_pairs > 0,
                "{n} without {station}: {s:?}"
            );
            // Master and the other auxiliary go on serving, continuously.
            for (key, p) in before.iter().filter(|(k, _)| &k.0 == n && k.1 != station) {
                let v = now.get(key).unwrap_or_else(|| panic!("{key:?} not served"));
                assert!(
                    v.level == LevelStatus::Leveled && !v.slip && v.ambiguity == p.ambiguity,
                    "{key:?}"
                );
            }
        }
    }
}
