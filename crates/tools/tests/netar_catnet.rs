//! Network ambiguity resolution ([`cnrtk_engine::netar`], DESIGN §2.2) on
//! the real CatNet stations of 2010-03-18 (GPS L1 C/A + codeless L2 P(Y),
//! 30 s), four hours 06:00–10:00 GPST, after the compact corrections of
//! [`StationCorrector`] at each station's header position.
//!
//! Networks: N1 = GARR → {MATA (51 km), CREU (163 km)}, N2 = GARR → {MATA,
//! EBRE (131 km)}, N3 = MATA → {CREU (114 km)} (N3 only closes the triangle
//! GARR–MATA–CREU). Nobody knows the true integers of real data, so what is
//! checked is what must hold if they are right:
//! - consistency in time: after the first hour, a double difference between
//!   two satellites that stays on the same carrier arcs at both stations
//!   never takes two different fixed values (no flip without a slip);
//! - triangle closure: the L1 and wide-lane integers of GARR→CREU equal
//!   those of GARR→MATA plus MATA→CREU whenever all three are fixed;
//! - the two independent solutions of GARR→MATA (in N1 and N2) agree;
//! - the wide-lane and L1 fix rates above 15° after the first hour are
//!   printed, and floors measured on this data asserted.

use cnrtk_engine::correction::{Correction, CorrectionOptions, StationCorrector};
use cnrtk_engine::netar::{NetArEpoch, NetArOptions, NetworkAr, NetworkDef};
use cnrtk_gnss::atmosphere::{fractional_day_of_year, niell_mapping};
use cnrtk_gnss::coord::{ecef_to_geodetic, Geodetic};
use cnrtk_gnss::{GpsTime, Sat};
use cnrtk_tools::data::data_file;
use cnrtk_tools::rinex::nav::read_nav;
use cnrtk_tools::rinex::obs::read_obs;
use std::collections::{BTreeMap, BTreeSet};

const DIR: &str = "rinex/catnet_2010-03-18";
const STATIONS: [&str; 4] = ["CREU", "EBRE", "GARR", "MATA"];
/// 2010-03-18 (Thursday) 00:00 GPST = GPS week 1575, 4 days.
const DAY_TOW_S: f64 = 4.0 * 86_400.0;
const CONVERGENCE_S: f64 = 3600.0;

/// What one window gives.
#[derive(Debug)]
struct Summary {
    epochs: usize,
    flips: usize,
    closures: usize,
    closure_errors: usize,
    disagree: usize,
    wl_rate: f64,
    l1_rate: f64,
    residuals: usize,
    rms_m: f64,
    p99_m: f64,
}

/// The fixed (wide lane, L1) integers of one baseline and epoch per satellite.
type Fixed = BTreeMap<Sat, (i64, i64)>;

/// A double difference on given carrier arcs: (network, auxiliary, sat i,
/// sat j, arc counters of i and j at master and auxiliary).
type DdArc = (String, String, Sat, Sat, [u32; 4]);

/// Per baseline (network, master, aux) and epoch: satellite → (WL, L1) with
/// the reference at zero; and per pair the elevation and whether fixed.
#[derive(Default)]
struct Run {
    /// (network, aux) → tow → sat → (wl, l1) of fixed L1 pairs (reference included as 0,0).
    fixed: BTreeMap<(String, String), BTreeMap<i64, Fixed>>,
    pairs_above_15: usize,
    wl_fixed_above_15: usize,
    l1_fixed_above_15: usize,
}

/// Ionosphere-free carrier correction of a satellite minus the troposphere
/// model, metres, the wavelengths (first band-1 and band-2 phases) and the elevation.
fn iono_free(list: &[Correction], sat: Sat) -> Option<(f64, f64, f64, f64)> {
    let pick = |band: u8| {
        list.iter()
            .find(|c| c.sat == sat && c.signal.band_number() == band && c.phase_m.is_some())
    };
    let (a, b) = (pick(1)?, pick(2)?);
    let (l1, l2) = (a.wavelength_m?, b.wavelength_m?);
    let g = (l2 / l1).powi(2);
    let value = (g * (a.phase_m? - a.tropo_m) - (b.phase_m? - b.tropo_m)) / (g - 1.0);
    Some((value, l1, l2, a.elevation_rad))
}

fn arcs_key(arcs: &BTreeMap<(String, Sat), u32>, st: &str, sat: Sat) -> u32 {
    arcs.get(&(st.to_string(), sat)).copied().unwrap_or(0)
}

/// Runs the three networks from `start_h` GPST for `hours`.
fn run_window(start_h: f64, hours: f64) -> Summary {
    let nav = read_nav(&data_file(&format!("{DIR}/brdc0770.10n.gz"))).expect("nav");
    let store = nav.store();
    let start = GpsTime::new(1575, DAY_TOW_S + start_h * 3600.0);
    let end = start.add_s(hours * 3600.0);
    let mut epochs: BTreeMap<String, BTreeMap<i64, cnrtk_gnss::ObsEpoch>> = BTreeMap::new();
    let mut positions = BTreeMap::new();
    for st in STATIONS {
        let obs = read_obs(&data_file(&format!("{DIR}/{st}0770.10o.gz"))).expect("obs");
        positions.insert(
            st.to_string(),
            obs.header.antenna_pos_ecef_m().expect("header position"),
        );
        let m = epochs.entry(st.to_string()).or_default();
        for e in obs.epochs {
            if e.time - start >= -1e-6 && e.time - end <= 1e-6 {
                m.insert((e.time - start).round() as i64, e);
            }
        }
    }
    let net = |id: &str, master: &str, aux: &[&str]| NetworkDef {
        id: id.into(),
        master: master.into(),
        auxiliaries: aux.iter().map(|s| s.to_string()).collect(),
    };
    let nets = [
        net("N1", "GARR", &["MATA", "CREU"]),
        net("N2", "GARR", &["MATA", "EBRE"]),
        net("N3", "MATA", &["CREU"]),
    ];
    let mut ar = NetworkAr::new(&nets, &positions, NetArOptions::default()).expect("networks");
    let mut correctors: BTreeMap<String, StationCorrector> = positions
        .iter()
        .map(|(s, p)| {
            (
                s.clone(),
                StationCorrector::new(*p, CorrectionOptions::default()),
            )
        })
        .collect();
    let geodetic: BTreeMap<String, Geodetic> = positions
        .iter()
        .map(|(s, p)| (s.clone(), ecef_to_geodetic(*p)))
        .collect();
    let times: BTreeSet<i64> = epochs.values().flat_map(|m| m.keys().copied()).collect();
    // Carrier-arc counters per station and satellite (a slip on either band).
    let mut arcs: BTreeMap<(String, Sat), u32> = BTreeMap::new();
    // (baseline, sat i, sat j, arcs of i and j at both stations) → values seen.
    let mut seen: BTreeMap<DdArc, BTreeSet<(i64, i64)>> = BTreeMap::new();
    let mut run = Run::default();
    let mut results: Vec<NetArEpoch> = Vec::new();
    // Ionosphere-free double-difference residuals of the fixed pairs, metres.
    let mut if_residuals: Vec<f64> = Vec::new();
    for t in &times {
        let mut corr: BTreeMap<String, Vec<Correction>> = BTreeMap::new();
        for (st, m) in &epochs {
            let Some(e) = m.get(t) else { continue };
            let c = correctors
                .get_mut(st)
                .expect("corrector")
                .process(e, &store);
            for x in &c {
                if x.slip {
                    *arcs.entry((st.clone(), x.sat)).or_insert(0) += 1;
                }
            }
            corr.insert(st.clone(), c);
        }
        let Some(time) = corr.values().find_map(|v| v.first().map(|c| c.time)) else {
            continue;
        };
        let res = ar.process(time, &corr);
        let converged = (*t as f64) >= CONVERGENCE_S;
        for n in &res.networks {
            for b in &n.baselines {
                let Some(r) = b.reference else { continue };
                let mut fixed = BTreeMap::from([(r, (0i64, 0i64))]);
                for p in &b.pairs {
                    if converged && p.elevation_rad >= 15f64.to_radians() {
                        run.pairs_above_15 += 1;
                        run.wl_fixed_above_15 += usize::from(p.wide_lane_cycles.is_some());
                        run.l1_fixed_above_15 += usize::from(p.l1_cycles.is_some());
                    }
                    if let (Some(w), Some(l1)) = (p.wide_lane_cycles, p.l1_cycles) {
                        fixed.insert(p.sat, (w, l1));
                        // Recomputed here from the corrections: the DD
                        // ionosphere-free carrier minus the fixed integers
                        // leaves DD troposphere residual, orbit and noise.
                        let (cm, ca) = (&corr[&b.master], &corr[&b.auxiliary]);
                        if let (Some(ai), Some(ar), Some(mi), Some(mr)) = (
                            iono_free(ca, p.sat),
                            iono_free(ca, r),
                            iono_free(cm, p.sat),
                            iono_free(cm, r),
                        ) {
                            let (l1w, l2w) = (ai.1, ai.2);
                            let nl = l1w * l2w / (l1w + l2w);
                            let beta = l1w * l1w * l2w / (l2w * l2w - l1w * l1w);
                            // The wet delay the filter estimated, mapped
                            // with Niell at each station's elevations.
                            let doy = fractional_day_of_year(time);
                            let wet = |g: Geodetic, el: f64| niell_mapping(g, el, doy).wet;
                            let (gm, ga) = (geodetic[&b.master], geodetic[&b.auxiliary]);
                            let tropo = b.residual_zwd_m[1] * (wet(ga, ai.3) - wet(ga, ar.3))
                                - b.residual_zwd_m[0] * (wet(gm, mi.3) - wet(gm, mr.3));
                            let dd = (ai.0 - ar.0) - (mi.0 - mr.0) - tropo;
                            if converged && p.elevation_rad >= 15f64.to_radians() {
                                if_residuals.push(dd - nl * l1 as f64 - beta * w as f64);
                            }
                        }
                    }
                }
                if !converged {
                    continue;
                }
                let sats: Vec<Sat> = fixed.keys().copied().collect();
                for (a, i) in sats.iter().enumerate() {
                    for j in &sats[a + 1..] {
                        let key = (
                            n.network.clone(),
                            b.auxiliary.clone(),
                            *i,
                            *j,
                            [
                                arcs_key(&arcs, &b.master, *i),
                                arcs_key(&arcs, &b.auxiliary, *i),
                                arcs_key(&arcs, &b.master, *j),
                                arcs_key(&arcs, &b.auxiliary, *j),
                            ],
                        );
                        let (fi, fj) = (fixed[i], fixed[j]);
                        seen.entry(key)
                            .or_default()
                            .insert((fi.0 - fj.0, fi.1 - fj.1));
                    }
                }
                run.fixed
                    .entry((n.network.clone(), b.auxiliary.clone()))
                    .or_default()
                    .insert(*t, fixed);
            }
        }
        results.push(res);
    }
    let epochs = results.len();
    // Consistency in time.
    let flips: Vec<_> = seen.iter().filter(|(_, v)| v.len() > 1).collect();
    for (k, v) in flips.iter().take(10) {
        eprintln!(
            "flip: {} {} {}-{} arcs {:?}: {v:?}",
            k.0, k.1, k.2, k.3, k.4
        );
    }
    // Triangle GARR→CREU = GARR→MATA + MATA→CREU, and N1 vs N2 on GARR→MATA.
    let get = |net: &str, aux: &str| &run.fixed[&(net.to_string(), aux.to_string())];
    let (gc, gm, mc, gm2) = (
        get("N1", "CREU"),
        get("N1", "MATA"),
        get("N3", "CREU"),
        get("N2", "MATA"),
    );
    let (mut closures, mut closure_errors, mut agree, mut disagree) =
        (0usize, 0usize, 0usize, 0usize);
    for (t, f_gc) in gc {
        let (Some(f_gm), Some(f_mc)) = (gm.get(t), mc.get(t)) else {
            continue;
        };
        let common: Vec<Sat> = f_gc
            .keys()
            .filter(|s| f_gm.contains_key(s) && f_mc.contains_key(s))
            .copied()
            .collect();
        let Some(first) = common.first() else {
            continue;
        };
        let d = |f: &Fixed, i: &Sat| (f[i].0 - f[first].0, f[i].1 - f[first].1);
        for i in &common[1..] {
            closures += 1;
            let (a, b, c) = (d(f_gc, i), d(f_gm, i), d(f_mc, i));
            if a.0 != b.0 + c.0 || a.1 != b.1 + c.1 {
                closure_errors += 1;
                if closure_errors <= 10 {
                    eprintln!("closure error at {t}: {i} vs {first}: GC {a:?} GM {b:?} MC {c:?}");
                }
            }
        }
    }
    for (t, f1) in gm {
        let Some(f2) = gm2.get(t) else { continue };
        let common: Vec<Sat> = f1.keys().filter(|s| f2.contains_key(s)).copied().collect();
        let Some(first) = common.first() else {
            continue;
        };
        for i in &common[1..] {
            let d1 = (f1[i].0 - f1[first].0, f1[i].1 - f1[first].1);
            let d2 = (f2[i].0 - f2[first].0, f2[i].1 - f2[first].1);
            if d1 == d2 {
                agree += 1;
            } else {
                disagree += 1;
            }
        }
    }
    let wl_rate = run.wl_fixed_above_15 as f64 / run.pairs_above_15.max(1) as f64;
    let l1_rate = run.l1_fixed_above_15 as f64 / run.pairs_above_15.max(1) as f64;
    eprintln!(
        "CatNet from {start_h} h GPST for {hours} h, after 1 h, pairs above 15°: {} ; WL fix rate {:.3}, L1 fix rate {:.3}; \
         {} DD arcs checked, {} flips; triangle GARR-MATA-CREU: {closures} closures, {closure_errors} \
         non-zero; GARR-MATA N1 vs N2: {agree} agree, {disagree} differ",
        run.pairs_above_15,
        wl_rate,
        l1_rate,
        seen.len(),
        flips.len()
    );
    let per_baseline: Vec<String> = run
        .fixed
        .iter()
        .map(|(k, v)| {
            let n: usize = v.values().map(|m| m.len().saturating_sub(1)).sum();
            format!("{}:{} {n}", k.0, k.1)
        })
        .collect();
    eprintln!("fixed L1 pair-epochs after 1 h per baseline: {per_baseline:?}");
    let n_res = if_residuals.len();
    let rms = (if_residuals.iter().map(|x| x * x).sum::<f64>() / n_res.max(1) as f64).sqrt();
    let mut abs: Vec<f64> = if_residuals.iter().map(|x| x.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let p99 = abs.get(n_res * 99 / 100).copied().unwrap_or(f64::NAN);
    let max = abs.last().copied().unwrap_or(f64::NAN);
    eprintln!(
        "DD ionosphere-free residual of fixed pairs above 15° (estimated wet delays removed): {n_res} values, rms {rms:.4} m, \
         p99 {p99:.4} m, max {max:.4} m (a wrong L1 integer would add 0.107 m, a wrong wide lane 0.378 m)"
    );
    Summary {
        epochs,
        flips: flips.len(),
        closures,
        closure_errors,
        disagree,
        wl_rate,
        l1_rate,
        residuals: n_res,
        rms_m: rms,
        p99_m: p99,
    }
}

#[test]
fn catnet_network_integers_are_consistent_and_close_triangles() {
    let s = run_window(6.0, 4.0);
    assert!(s.epochs >= 470, "epochs processed: {}", s.epochs);
    assert_eq!(s.flips, 0, "double differences flipped without a slip");
    assert_eq!(s.closure_errors, 0, "triangle closures not zero");
    assert_eq!(s.disagree, 0, "N1 and N2 disagree on GARR-MATA");
    assert!(s.closures > 1000, "only {} triangle closures", s.closures);
    // Floors measured on this window (WL 0.938, L1 0.859; residual rms
    // 0.015 m, p99 0.04 m), with a margin. Half a narrow-lane cycle is
    // 0.054 m: a residual rms well below it is what right integers give.
    assert!(s.wl_rate >= 0.90, "wide-lane fix rate {}", s.wl_rate);
    assert!(s.l1_rate >= 0.85, "L1 fix rate {}", s.l1_rate);
    assert!(
        s.residuals > 8000,
        "residuals of fixed pairs: {}",
        s.residuals
    );
    assert!(
        s.rms_m <= 0.02,
        "DD ionosphere-free residual rms {} m",
        s.rms_m
    );
    assert!(
        s.p99_m <= 0.05,
        "DD ionosphere-free residual p99 {} m",
        s.p99_m
    );
}

/// The whole day: no double difference takes two values on the same
/// carrier arcs, triangle closures and the N1/N2 agreement hold all day.
/// (Before the sigma bound and the stability test of the L1 search, the
/// rising G27 on EBRE→GARR, 131 km, was fixed at 21° near 17:25 GPST from a
/// float still drifting towards the next integer, released by the residual
/// check 7 minutes later and fixed one L1 cycle apart at 34° with no slip
/// at either station: 4 flips, all with G27.)
#[test]
fn catnet_full_day_closures_hold_and_no_flips() {
    let s = run_window(0.0, 24.0);
    assert!(s.epochs >= 2870, "epochs processed: {}", s.epochs);
    assert_eq!(s.flips, 0, "double differences flipped without a slip");
    assert_eq!(s.closure_errors, 0, "triangle closures not zero");
    assert_eq!(s.disagree, 0, "N1 and N2 disagree on GARR-MATA");
    assert!(s.closures > 10_000, "only {} triangle closures", s.closures);
    assert!(s.wl_rate >= 0.90, "wide-lane fix rate {}", s.wl_rate);
    assert!(s.l1_rate >= 0.85, "L1 fix rate {}", s.l1_rate);
    assert!(
        s.rms_m <= 0.02,
        "DD ionosphere-free residual rms {} m",
        s.rms_m
    );
    assert!(
        s.p99_m <= 0.05,
        "DD ionosphere-free residual p99 {} m",
        s.p99_m
    );
}
