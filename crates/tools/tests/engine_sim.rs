//! The network engine (issue #5 "Checked by", simulation part) on the
//! simulator's 70-network national grid (`korea70`: 48 stations, 51–69 km
//! sides, 90 minutes at 30 s, seed 5, slips and gaps at the simulator's
//! default rates), where the true integers are known (`truth.csv`):
//!
//! - paper Table 1: after leveling, the between-satellite master ambiguity
//!   errors `∇δN` ([`cnrtk_tools::eval::table1`]) are identical in every
//!   network serving a satellite at the common level, at every epoch; with
//!   leveling off they differ;
//! - a wrong fix injected on one baseline (one pair's L1 integer off by one
//!   cycle, through [`Engine::process_with`]) is caught by the closure
//!   check: reported as a closure failure on that satellite and withheld;
//! - resolution: at least 99 % of the resolved double-difference integers
//!   (L1 and wide lane, `∇Δ(N − N̂)` of the stations' own N̂) equal the
//!   truth; the fix rate over the last 20 minutes (above 15°) is printed.
//!
//! One engine run serves the first three checks (the faulty engine is a
//! clone of the clean one at the injection epoch), shared through a
//! `OnceLock`.

use cnrtk_engine::driver::{Engine, EngineEpoch, EngineOptions};
use cnrtk_engine::leveling::LevelingMode;
use cnrtk_engine::netar::NetArEpoch;
use cnrtk_engine::snapshot::LevelStatus;
use cnrtk_gnss::{GpsTime, Sat};
use cnrtk_tools::eval::table1::{compare_epoch, evaluate, Table1Options, Truth};
use cnrtk_tools::pipeline::Recorded;
use cnrtk_tools::scenario;
use cnrtk_tools::sim::{layout, simulate, SimOptions};
use std::path::PathBuf;
use std::sync::OnceLock;

const DURATION_S: f64 = 5400.0;
const INTERVAL_S: f64 = 30.0;
/// The wrong fix is injected this long after the start (network AR fixes
/// after 30 minutes), seconds.
const INJECT_AFTER_S: f64 = 2400.0;
/// Epochs of the faulty engine after the injection.
const FAULTY_EPOCHS: usize = 8;

struct Sim {
    rec: Recorded,
    truth: Truth,
    start: GpsTime,
}

fn sim() -> &'static Sim {
    static SIM: OnceLock<Sim> = OnceLock::new();
    SIM.get_or_init(|| {
        let dir: PathBuf =
            std::env::temp_dir().join(format!("cnrtk-engine-sim-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut o = SimOptions::new(layout::korea70(), 5, dir.clone());
        o.duration_s = DURATION_S;
        o.interval_s = INTERVAL_S;
        o.scenario_out = Some(dir.join("scenario.toml"));
        let start = o.start;
        simulate(&o).expect("simulation runs");
        let scn = scenario::load(&dir.join("scenario.toml")).expect("scenario");
        let rec = Recorded::load(&scn).expect("stations load");
        let truth = Truth::read(&dir.join("truth.csv"), None).expect("truth");
        // Everything is in memory now.
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(rec.networks.len(), 70);
        Sim { rec, truth, start }
    })
}

/// What the leveled run (and its faulty clone) measured.
#[derive(Debug, Default)]
struct Run {
    satellite_epochs: usize,
    identical: usize,
    differing_without_closure_failure: usize,
    closure_failures_clean: usize,
    /// The injection: network, auxiliary, satellite, first epoch.
    injected: Option<(String, String, Sat, GpsTime)>,
    faulty_failures_on_sat: usize,
    faulty_withheld_on_sat: usize,
    clean_failures_after_injection: usize,
    l1_resolved: usize,
    l1_right: usize,
    wl_resolved: usize,
    wl_right: usize,
    late_pairs: usize,
    late_fixed: usize,
    late_wl_fixed: usize,
}

/// `∇Δ(N − N̂)` of one baseline pair on band 1 and 2: `[l1, l2]`.
fn true_dd(
    out: &EngineEpoch,
    truth: &Truth,
    (master, aux): (&str, &str),
    (sat, reference): (Sat, Sat),
    signals: (cnrtk_gnss::SignalCode, cnrtk_gnss::SignalCode),
) -> Option<[i64; 2]> {
    let t = out.snapshot.time;
    let n = |st: &str, s: Sat, sig| -> Option<i64> {
        let own = out
            .corrections
            .get(st)?
            .iter()
            .find(|c| c.sat == s && c.signal == sig)?
            .ambiguity_cycles?;
        Some(truth.ambiguity(st, t, s, sig)? - own)
    };
    let mut dd = [0; 2];
    for (k, sig) in [signals.0, signals.1].into_iter().enumerate() {
        dd[k] = (n(aux, sat, sig)? - n(aux, reference, sig)?)
            - (n(master, sat, sig)? - n(master, reference, sig)?);
    }
    Some(dd)
}

fn perturb(netar: &mut NetArEpoch, net: &str, aux: &str, sat: Sat) {
    for ns in netar.networks.iter_mut().filter(|n| n.network == net) {
        for b in ns.baselines.iter_mut().filter(|b| b.auxiliary == aux) {
            for p in b.pairs.iter_mut().filter(|p| p.sat == sat) {
                if let Some(v) = p.l1_cycles {
                    p.l1_cycles = Some(v + 1);
                }
            }
        }
    }
}

fn leveled_run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let sim = sim();
        let mut engine: Engine = sim
            .rec
            .engine(None, EngineOptions::default())
            .expect("engine");
        let mut run = Run::default();
        let mut faulty: Option<(Engine, usize)> = None;
        for (t, epochs) in sim.rec.epochs(None) {
            let out = engine.process(t, &epochs);
            let cmp = compare_epoch(&out, &sim.truth, LevelStatus::Leveled);
            run.satellite_epochs += cmp.counted;
            run.identical += cmp.identical;
            run.differing_without_closure_failure +=
                cmp.exceptions.iter().filter(|e| !e.closure_failure).count();
            let failures = out.leveling_l1.closure_failures.len()
                + out.leveling_wide_lane.closure_failures.len();
            run.closure_failures_clean += failures;

            // Resolution against the truth.
            for ns in &out.netar.networks {
                for b in &ns.baselines {
                    let (Some(r), Some(sigs)) = (b.reference, b.signals) else {
                        continue;
                    };
                    for p in &b.pairs {
                        if p.l1_cycles.is_none() && p.wide_lane_cycles.is_none() {
                            continue;
                        }
                        let Some(dd) = true_dd(
                            &out,
                            &sim.truth,
                            (&b.master, &b.auxiliary),
                            (p.sat, r),
                            sigs,
                        ) else {
                            continue;
                        };
                        if let Some(l1) = p.l1_cycles {
                            run.l1_resolved += 1;
                            run.l1_right += usize::from(l1 == dd[0]);
                        }
                        if let Some(wl) = p.wide_lane_cycles {
                            run.wl_resolved += 1;
                            run.wl_right += usize::from(wl == dd[0] - dd[1]);
                        }
                    }
                }
            }
            if t.diff_s(sim.start) >= DURATION_S - 1200.0 {
                for s in out.summaries.values() {
                    run.late_pairs += s.pairs;
                    run.late_fixed += s.fixed_pairs;
                    run.late_wl_fixed += s.wide_lane_fixed;
                }
            }

            // The faulty clone: from the first epoch at which a leveled
            // (not root) network has a fixed pair on an auxiliary baseline.
            if let Some((f, n)) = faulty.as_mut() {
                if *n < FAULTY_EPOCHS {
                    let (net, aux, sat, _) = run.injected.clone().expect("injected");
                    let fo = f.process_with(t, &epochs, &mut |ar| perturb(ar, &net, &aux, sat));
                    *n += 1;
                    run.faulty_failures_on_sat += fo
                        .leveling_l1
                        .closure_failures
                        .iter()
                        .filter(|c| c.sat == sat)
                        .count();
                    run.faulty_withheld_on_sat += fo
                        .snapshot
                        .networks
                        .values()
                        .filter(|n| n.withheld.contains(&sat))
                        .count();
                    run.clean_failures_after_injection += out.leveling_l1.closure_failures.len();
                }
            } else if t.diff_s(sim.start) >= INJECT_AFTER_S {
                let pick = out.netar.networks.iter().find_map(|ns| {
                    let leveled = out.leveling_l1.networks.get(&ns.network).is_some_and(|l| {
                        l.status == cnrtk_engine::leveling::NetworkStatus::Leveled
                    });
                    if !leveled {
                        return None;
                    }
                    ns.baselines.iter().find_map(|b| {
                        let p = b.pairs.iter().find(|p| p.l1_cycles.is_some())?;
                        Some((ns.network.clone(), b.auxiliary.clone(), p.sat))
                    })
                });
                if let Some((net, aux, sat)) = pick {
                    run.injected = Some((net, aux, sat, t));
                    faulty = Some((engine.clone(), 0));
                }
            }
        }
        run
    })
}

#[test]
fn leveled_master_errors_are_identical_in_all_70_networks() {
    let r = leveled_run();
    println!(
        "korea70 leveled: {} satellite-epochs compared, {} identical, {} differing without a closure failure, {} closure failures",
        r.satellite_epochs, r.identical, r.differing_without_closure_failure, r.closure_failures_clean
    );
    assert!(r.satellite_epochs >= 500, "too little leveled: {r:?}");
    assert_eq!(r.differing_without_closure_failure, 0, "{r:?}");
    assert!(
        r.identical as f64 >= 0.99 * r.satellite_epochs as f64,
        "{r:?}"
    );
}

#[test]
fn unleveled_master_errors_differ_between_networks() {
    let sim = sim();
    let mut opts = Table1Options {
        engine: EngineOptions::default(),
        start: None,
        end: Some(sim.start.add_s(600.0)),
    };
    opts.engine.leveling.mode = LevelingMode::Off;
    let res = evaluate(&sim.rec, &sim.truth, &opts, &mut |_| {}).expect("runs");
    let x = res.identical_fraction().expect("compared");
    println!(
        "korea70 leveling off: {} satellite-epochs, identical fraction {x:.3}",
        res.satellite_epochs
    );
    assert!(res.satellite_epochs >= 100);
    assert!(x < 0.1, "unleveled networks should not agree: {x}");
}

#[test]
fn an_injected_wrong_fix_is_caught_by_the_closure_check() {
    let r = leveled_run();
    let (net, aux, sat, t) = r
        .injected
        .clone()
        .expect("a leveled network to inject into");
    println!(
        "injected +1 cycle on {net} {aux} {sat} from TOW {:.0}: {} closure failures on {sat}, withheld in {} network-epochs (clean run: {})",
        t.tow_s(),
        r.faulty_failures_on_sat,
        r.faulty_withheld_on_sat,
        r.clean_failures_after_injection
    );
    assert_eq!(r.clean_failures_after_injection, 0);
    assert!(r.faulty_failures_on_sat > 0, "{r:?}");
    assert!(r.faulty_withheld_on_sat > 0, "{r:?}");
}

#[test]
fn resolved_double_differences_equal_the_truth() {
    let r = leveled_run();
    let l1 = r.l1_right as f64 / r.l1_resolved.max(1) as f64;
    let wl = r.wl_right as f64 / r.wl_resolved.max(1) as f64;
    println!(
        "korea70 resolution: L1 {}/{} right ({:.4}), wide lane {}/{} ({:.4}); last 20 min: L1 fixed {}/{} pairs ({:.3}), wide lane {:.3}",
        r.l1_right,
        r.l1_resolved,
        l1,
        r.wl_right,
        r.wl_resolved,
        wl,
        r.late_fixed,
        r.late_pairs,
        r.late_fixed as f64 / r.late_pairs.max(1) as f64,
        r.late_wl_fixed as f64 / r.late_pairs.max(1) as f64
    );
    assert!(r.l1_resolved >= 1000, "{r:?}");
    assert!(r.wl_resolved >= 1000, "{r:?}");
    assert!(l1 >= 0.99, "{r:?}");
    assert!(wl >= 0.99, "{r:?}");
}
