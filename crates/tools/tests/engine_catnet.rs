//! The network engine (issue #5 "Checked by", real-data part) driven
//! through the pipeline on the real CatNet stations of 2010-03-18
//! (`config/scenarios/catnet.toml`: N1 = GARR → CREU, EBRE; N2 = EBRE →
//! GARR, CREU; 06:00–12:00 GPST at 30 s). Nobody knows the true integers
//! of real data, so what is checked is what must hold if they are right:
//!
//! - determinism: two engines fed the same epochs give identical
//!   [`EngineEpoch`]s, epoch by epoch;
//! - consistency in time: after the first hour, a fixed double difference
//!   between a satellite and the reference that stays on the same carrier
//!   arcs at both stations (no slip, same own N̂) never takes two values;
//! - closures: the triangle GARR–EBRE–CREU formed by the two networks'
//!   baselines closes (L1 and wide lane, `GARR→CREU = GARR→EBRE +
//!   EBRE→CREU` on every satellite pair fixed on all three), the two
//!   solutions of the GARR–EBRE baseline (N1: GARR → EBRE, N2: EBRE → GARR)
//!   are opposite, and the leveling reports no closure failure;
//! - the wide-lane and L1 fix rates above 15° after the first hour are
//!   printed (and a floor asserted).
//!
//! The Table 2 discontinuity checks on the same data are in
//! `eval_boundary.rs`, the predicted accuracy in `eval_predicted.rs`.

use cnrtk_engine::driver::{EngineEpoch, EngineOptions};
use cnrtk_gnss::{GpsTime, Sat};
use cnrtk_tools::pipeline::Recorded;
use cnrtk_tools::scenario;
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

const CONVERGENCE_S: f64 = 3600.0;

/// When a station's satellite was last seen, with its own N̂ per signal.
type LastSeen = (GpsTime, Vec<Option<i64>>);

/// A fixed double difference on given carrier arcs: (network, auxiliary,
/// satellite, reference, arc counters of master/auxiliary × sat/reference).
type DdArc = (String, String, Sat, Sat, [u32; 4]);

/// Per (station, satellite): an arc counter that moves at every slip, new
/// own N̂ or missing epoch.
#[derive(Default)]
struct Arcs {
    counter: BTreeMap<(String, Sat), u32>,
    last: BTreeMap<(String, Sat), LastSeen>,
}

impl Arcs {
    fn update(&mut self, out: &EngineEpoch, interval_s: f64) {
        let t = out.snapshot.time;
        for (st, list) in &out.corrections {
            let mut per: BTreeMap<Sat, (bool, Vec<Option<i64>>)> = BTreeMap::new();
            for c in list {
                let e = per.entry(c.sat).or_default();
                e.0 |= c.slip;
                e.1.push(c.ambiguity_cycles);
            }
            for (sat, (slip, amb)) in per {
                let key = (st.clone(), sat);
                let continues = self
                    .last
                    .get(&key)
                    .is_some_and(|(t0, a0)| t.diff_s(*t0) <= 1.5 * interval_s && *a0 == amb);
                if slip || !continues {
                    *self.counter.entry(key.clone()).or_insert(0) += 1;
                }
                self.last.insert(key, (t, amb));
            }
        }
    }

    fn of(&self, st: &str, sat: Sat) -> u32 {
        self.counter
            .get(&(st.to_string(), sat))
            .copied()
            .unwrap_or(0)
    }
}

/// Fixed (wide lane, L1) per satellite of one baseline (reference at 0).
type Fixed = BTreeMap<Sat, (i64, i64)>;

fn fixed(out: &EngineEpoch, net: &str, aux: &str) -> Option<Fixed> {
    let ns = out.netar.networks.iter().find(|n| n.network == net)?;
    let b = ns.baselines.iter().find(|b| b.auxiliary == aux)?;
    let r = b.reference?;
    let mut m: Fixed = b
        .pairs
        .iter()
        .filter_map(|p| Some((p.sat, (p.wide_lane_cycles?, p.l1_cycles?))))
        .collect();
    if m.is_empty() {
        return None;
    }
    m.insert(r, (0, 0));
    Some(m)
}

#[test]
fn engine_on_catnet_is_deterministic_consistent_in_time_and_closes() {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/catnet.toml");
    let scn = scenario::load(&file).expect("catnet scenario");
    let rec = Recorded::load(&scn).expect("stations");
    let mut a = rec.engine(None, EngineOptions::default()).expect("engine");
    let mut b = rec.engine(None, EngineOptions::default()).expect("engine");
    let start = scn.start.expect("window start");
    let mut arcs = Arcs::default();
    // (network, aux, sat, reference, arcs) → values seen.
    let mut dd: BTreeMap<DdArc, BTreeSet<(i64, i64)>> = BTreeMap::new();
    let (mut epochs, mut identical) = (0usize, 0usize);
    let (mut closures, mut closure_errors, mut opposite, mut opposite_errors) = (0, 0, 0, 0);
    let (mut links, mut failures) = (0usize, 0usize);
    let (mut pairs, mut wl_fixed, mut l1_fixed) = (0usize, 0usize, 0usize);
    for (t, ep) in rec.epochs(None) {
        let out = a.process(t, &ep);
        let again = b.process(t, &ep);
        epochs += 1;
        identical += usize::from(out == again);
        assert!(out == again, "engines differ at TOW {}", t.tow_s());
        arcs.update(&out, 30.0);
        if t.diff_s(start) < CONVERGENCE_S {
            continue;
        }
        links += out.leveling_l1.links_checked;
        failures +=
            out.leveling_l1.closure_failures.len() + out.leveling_wide_lane.closure_failures.len();
        for s in out.summaries.values() {
            pairs += s.pairs;
            wl_fixed += s.wide_lane_fixed;
            l1_fixed += s.fixed_pairs;
        }
        for ns in &out.netar.networks {
            for bl in &ns.baselines {
                let Some(r) = bl.reference else { continue };
                for p in &bl.pairs {
                    let (Some(wl), Some(l1)) = (p.wide_lane_cycles, p.l1_cycles) else {
                        continue;
                    };
                    let key = [
                        arcs.of(&bl.master, p.sat),
                        arcs.of(&bl.master, r),
                        arcs.of(&bl.auxiliary, p.sat),
                        arcs.of(&bl.auxiliary, r),
                    ];
                    dd.entry((ns.network.clone(), bl.auxiliary.clone(), p.sat, r, key))
                        .or_default()
                        .insert((wl, l1));
                }
            }
        }
        // Triangle GARR–EBRE–CREU and the two GARR–EBRE solutions, on
        // satellite pairs (i, j): v(i) − v(j) does not depend on the reference.
        let (gc, ge, ec, eg) = (
            fixed(&out, "N1", "CREU"),
            fixed(&out, "N1", "EBRE"),
            fixed(&out, "N2", "CREU"),
            fixed(&out, "N2", "GARR"),
        );
        let diff = |m: &Fixed, i: Sat, j: Sat| -> Option<(i64, i64)> {
            let (a, b) = (m.get(&i)?, m.get(&j)?);
            Some((a.0 - b.0, a.1 - b.1))
        };
        if let (Some(ge), Some(eg)) = (&ge, &eg) {
            let sats: Vec<Sat> = ge.keys().copied().collect();
            for (k, &i) in sats.iter().enumerate() {
                for &j in &sats[k + 1..] {
                    if let (Some(x), Some(y)) = (diff(ge, i, j), diff(eg, i, j)) {
                        opposite += 1;
                        opposite_errors += usize::from(x.0 != -y.0 || x.1 != -y.1);
                    }
                    if let (Some(gc), Some(ec)) = (&gc, &ec) {
                        if let (Some(x), Some(y), Some(z)) =
                            (diff(gc, i, j), diff(ge, i, j), diff(ec, i, j))
                        {
                            closures += 1;
                            closure_errors += usize::from(x.0 != y.0 + z.0 || x.1 != y.1 + z.1);
                        }
                    }
                }
            }
        }
    }
    let flips = dd.values().filter(|v| v.len() > 1).count();
    let wl_rate = wl_fixed as f64 / pairs.max(1) as f64;
    let l1_rate = l1_fixed as f64 / pairs.max(1) as f64;
    println!(
        "catnet engine: {epochs} epochs ({identical} identical twice); after 1 h: {} fixed DD arcs, {flips} flips; \
         triangle closures {closures} ({closure_errors} wrong), GARR–EBRE both ways {opposite} ({opposite_errors} wrong); \
         leveling links {links}, closure failures {failures}; fix rate above 15°: wide lane {wl_rate:.3}, L1 {l1_rate:.3}",
        dd.len()
    );
    assert_eq!(identical, epochs);
    assert!(dd.len() >= 20, "too few fixed double differences");
    assert_eq!(flips, 0, "a fixed DD changed without a slip");
    assert!(closures >= 100 && opposite >= 100, "too few closures");
    assert_eq!(closure_errors, 0);
    assert_eq!(opposite_errors, 0);
    assert!(links > 0);
    assert_eq!(failures, 0, "leveling closure failures on real data");
    // Floors below what this data gave when written (0.952 and 0.817).
    assert!(wl_rate >= 0.9, "wide-lane fix rate {wl_rate}");
    assert!(l1_rate >= 0.7, "L1 fix rate {l1_rate}");
}
