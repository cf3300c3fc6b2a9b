//! VRS synthesis (DESIGN §2.3, §2.5) on the real CatNet data of 2010-03-18:
//! GARR (master), CREU and EBRE form a network; MATA — known coordinates,
//! not in the network, 51 km from GARR and 114 km from CREU, on the line
//! between them — is the user. Pipeline: [`StationCorrector`] per station
//! → [`NetworkAr`] (GARR–CREU, GARR–EBRE) → auxiliaries shifted to the
//! master's level where their double-difference integers are fixed →
//! [`StationSnapshot`] → [`VrsGenerator`] at MATA → MSM7 → decoded.
//!
//! Checks:
//! - the VRS at MATA, double-differenced against MATA's own observations
//!   as a rover would (known MATA position), leaves after removing one
//!   integer per arc a cm–dm residual (the interpolation error of
//!   atmosphere and orbit over 51–114 km), smaller than a single-base VRS
//!   from GARR alone gives;
//! - a VRS at a station's own position from that station alone gives back
//!   its observations up to its B̂ and N̂;
//! - every VRS epoch fits MSM7 and decodes back to the same values.
//!
//! Window: 06:00–09:00 GPST (360 epochs; network AR needs ~30 min of data
//! before its first fixes). Satellites of an auxiliary whose integers are
//! not fixed are not served (level `Float`). Measured on this window (L1 /
//! L2 DD residual rms, p95): network, along-line weights (MATA: GARR 0.683,
//! CREU 0.317, EBRE 0) 4.7 / 7.0 cm, 8.7 / 13.3 cm; inverse distance 4.2 /
//! 6.6 cm, 8.8 / 13.3 cm; without troposphere restore 8.2 / 10.5 cm; GARR
//! alone on the same satellites 4.9 / 7.8 cm, p95 10.7 / 17.0 cm. The
//! integer per arc is the rounded arc median, so an arc bias beyond half a
//! wavelength (9.5 cm on L1) would be hidden in a wrong integer; the p95
//! figures stay below that.

use cnrtk_engine::correction::{Correction, CorrectionOptions, StationCorrector};
use cnrtk_engine::interp::{InterpOptions, InterpolationMethod};
use cnrtk_engine::netar::{NetArOptions, NetworkAr, NetworkDef};
use cnrtk_engine::snapshot::{LevelStatus, NetworkSnapshot, Snapshot, StationSnapshot};
use cnrtk_engine::vrs::{VrsGenerator, VrsOptions};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::{ObsEpoch, Sat, SatObs, SignalCode, System};
use cnrtk_proto::msm::{decode_msm, MsmKind};
use cnrtk_proto::msm_encode::{encode_msm_payloads, MsmEncodeOptions};
use cnrtk_tools::data::data_file;
use cnrtk_tools::rinex::nav::read_nav;
use cnrtk_tools::rinex::obs::read_obs;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::OnceLock;

const DIR: &str = "rinex/catnet_2010-03-18";
const START_TOW_S: f64 = 4.0 * 86_400.0 + 6.0 * 3600.0; // Thursday 06:00 GPST
const END_TOW_S: f64 = START_TOW_S + 3.0 * 3600.0;
const L1: SignalCode = SignalCode::new('1', 'C');

struct Station {
    pos_ecef_m: [f64; 3],
    /// Epochs of the window by whole second of week.
    epochs: BTreeMap<i64, ObsEpoch>,
}

fn load(name: &str) -> Station {
    let f = read_obs(&data_file(&format!("{DIR}/{name}0770.10o.gz"))).expect("read obs");
    let pos_ecef_m = f.header.antenna_pos_ecef_m().expect("header position");
    let epochs = f
        .epochs
        .into_iter()
        .filter(|e| (START_TOW_S..END_TOW_S).contains(&e.time.tow_s()))
        .map(|e| (e.time.tow_s().round() as i64, e))
        .collect();
    Station { pos_ecef_m, epochs }
}

struct Data {
    store: EphemerisStore,
    stations: BTreeMap<&'static str, Station>,
}

fn data() -> &'static Data {
    static DATA: OnceLock<Data> = OnceLock::new();
    DATA.get_or_init(|| {
        let store = read_nav(&data_file(&format!("{DIR}/brdc0770.10n.gz")))
            .expect("read nav")
            .store();
        let stations = ["GARR", "CREU", "EBRE", "MATA"]
            .into_iter()
            .map(|n| (n, load(n)))
            .collect();
        Data { store, stations }
    })
}

fn corrector_options() -> CorrectionOptions {
    CorrectionOptions {
        elevation_mask_rad: 10f64.to_radians(),
        ..CorrectionOptions::default()
    }
}

/// What one pass of the pipeline produced per epoch.
struct Pass {
    /// VRS at MATA from the network, as synthesized.
    vrs: BTreeMap<i64, ObsEpoch>,
    /// VRS at MATA from GARR alone (single base, troposphere restored).
    single: BTreeMap<i64, ObsEpoch>,
    /// MATA's own corrections.
    mata: BTreeMap<i64, Vec<Correction>>,
    /// VRS at MATA from the network by inverse distance (paper eq. 5).
    idw: BTreeMap<i64, ObsEpoch>,
    /// VRS at MATA from the network without the troposphere remove/restore.
    no_tropo: BTreeMap<i64, ObsEpoch>,
    /// VRS at GARR from GARR alone, with GARR's corrections and B̂ (m).
    zero: BTreeMap<i64, (ObsEpoch, Vec<Correction>, f64)>,
    weight_kinds: BTreeSet<String>,
    /// (fixed, total) auxiliary satellite signals above the mask.
    fixed_signals: (usize, usize),
}

fn vrs_options(method: InterpolationMethod) -> VrsOptions {
    VrsOptions {
        interp: InterpOptions {
            method,
            ..InterpOptions::default()
        },
        max_level: LevelStatus::NetworkFixed,
        station_id: 100,
        ..VrsOptions::default()
    }
}

/// Shifts the auxiliary's N̂ by the fixed double-difference integers of its
/// baseline; returns the satellites now on the master's level.
fn shift_to_master(
    corrections: &mut [Correction],
    pairs: &[(Sat, i64, i64)],
    reference: Option<Sat>,
) -> BTreeSet<Sat> {
    let mut on_level: BTreeSet<Sat> = pairs.iter().map(|p| p.0).collect();
    if on_level.is_empty() {
        return on_level;
    }
    on_level.extend(reference);
    for c in corrections.iter_mut() {
        let Some(&(_, n1, n2)) = pairs.iter().find(|p| p.0 == c.sat) else {
            continue;
        };
        let n = match c.signal.band_number() {
            1 => n1,
            2 => n2,
            _ => continue,
        };
        if let (Some(p), Some(lam), Some(a)) = (c.phase_m, c.wavelength_m, c.ambiguity_cycles) {
            c.phase_m = Some(p - lam * n as f64);
            c.ambiguity_cycles = Some(a + n);
        }
    }
    on_level
}

fn run(tows: impl Iterator<Item = i64>) -> Pass {
    let d = data();
    let names = ["GARR", "CREU", "EBRE", "MATA"];
    let mut correctors: BTreeMap<&str, StationCorrector> = names
        .iter()
        .map(|n| {
            (
                *n,
                StationCorrector::new(d.stations[n].pos_ecef_m, corrector_options()),
            )
        })
        .collect();
    let positions: BTreeMap<String, [f64; 3]> = names
        .iter()
        .map(|n| (n.to_string(), d.stations[n].pos_ecef_m))
        .collect();
    let net = NetworkDef {
        id: "N1".into(),
        master: "GARR".into(),
        auxiliaries: vec!["CREU".into(), "EBRE".into()],
    };
    let mut ar = NetworkAr::new(&[net], &positions, NetArOptions::default()).expect("network AR");
    let mata_pos = d.stations["MATA"].pos_ecef_m;
    let garr_pos = d.stations["GARR"].pos_ecef_m;
    let mut vrs = VrsGenerator::new(mata_pos, vrs_options(InterpolationMethod::Linear));
    let mut single = VrsGenerator::new(mata_pos, vrs_options(InterpolationMethod::Linear));
    let mut zero = VrsGenerator::new(garr_pos, vrs_options(InterpolationMethod::Linear));
    let mut idw = VrsGenerator::new(mata_pos, vrs_options(InterpolationMethod::InverseDistance));
    let mut no_tropo_opts = vrs_options(InterpolationMethod::Linear);
    no_tropo_opts.interp.tropo_restore = false;
    let mut no_tropo = VrsGenerator::new(mata_pos, no_tropo_opts);
    let mut prev: BTreeMap<String, StationSnapshot> = BTreeMap::new();
    let mut pass = Pass {
        vrs: BTreeMap::new(),
        single: BTreeMap::new(),
        mata: BTreeMap::new(),
        idw: BTreeMap::new(),
        no_tropo: BTreeMap::new(),
        zero: BTreeMap::new(),
        weight_kinds: BTreeSet::new(),
        fixed_signals: (0, 0),
    };
    for tow in tows {
        let Some(time) = d.stations["GARR"].epochs.get(&tow).map(|e| e.time) else {
            continue;
        };
        let mut corr: BTreeMap<String, Vec<Correction>> = BTreeMap::new();
        for n in names {
            if let Some(e) = d.stations[n].epochs.get(&tow) {
                let c = correctors
                    .get_mut(n)
                    .expect("corrector")
                    .process(e, &d.store);
                corr.insert(n.to_string(), c);
            }
        }
        if let Some(m) = corr.remove("MATA") {
            pass.mata.insert(tow, m);
        }
        let res = ar.process(time, &corr);
        let mut stations = BTreeMap::new();
        for (name, list) in corr.iter_mut() {
            let mut on_level: Option<BTreeSet<Sat>> = None;
            for b in res.networks.iter().flat_map(|n| &n.baselines) {
                if &b.auxiliary == name {
                    let pairs: Vec<(Sat, i64, i64)> = b
                        .pairs
                        .iter()
                        .filter_map(|p| Some((p.sat, p.l1_cycles?, p.l2_cycles()?)))
                        .collect();
                    on_level = Some(shift_to_master(list, &pairs, b.reference));
                }
            }
            let mut snap = StationSnapshot::from_corrections(
                time,
                positions[name],
                list,
                prev.get(name),
                LevelStatus::NetworkFixed,
            );
            if let Some(ok) = &on_level {
                for ((sat, _), s) in snap.signals.iter_mut() {
                    pass.fixed_signals.1 += 1;
                    if ok.contains(sat) {
                        pass.fixed_signals.0 += 1;
                    } else {
                        s.level = LevelStatus::Float;
                    }
                }
            }
            stations.insert(name.clone(), snap);
        }
        prev = stations.clone();
        let network = |master: &str, aux: &[&str]| NetworkSnapshot {
            master: master.into(),
            auxiliaries: aux.iter().map(|a| a.to_string()).collect(),
            leveled: false,
            withheld: BTreeSet::new(),
            levels: BTreeMap::new(),
        };
        let snapshot = Snapshot {
            time,
            stations,
            networks: [
                ("N1".to_string(), network("GARR", &["CREU", "EBRE"])),
                ("GARR".to_string(), network("GARR", &[])),
            ]
            .into_iter()
            .collect(),
        };
        let user = cnrtk_engine::interp::interpolate(
            &snapshot,
            "N1",
            mata_pos,
            &d.store,
            &vrs_options(InterpolationMethod::Linear).interp,
        )
        .expect("interpolate");
        pass.weight_kinds.insert(format!(
            "{:?} {}",
            user.weights.kind,
            user.weights
                .by_station
                .iter()
                .map(|(n, w)| format!("{n}={w:.3}"))
                .collect::<Vec<_>>()
                .join(" ")
        ));
        let e = vrs.epoch(&snapshot, "N1", mata_pos, &d.store).expect("vrs");
        pass.vrs.insert(tow, e);
        let e = single
            .epoch(&snapshot, "GARR", mata_pos, &d.store)
            .expect("single");
        pass.single.insert(tow, e);
        let e = zero
            .epoch(&snapshot, "GARR", garr_pos, &d.store)
            .expect("zero");
        let clock_m = correctors["GARR"].receiver_clock_m().expect("GARR clock");
        pass.zero.insert(tow, (e, corr["GARR"].clone(), clock_m));
        let e = idw.epoch(&snapshot, "N1", mata_pos, &d.store).expect("idw");
        pass.idw.insert(tow, e);
        let e = no_tropo
            .epoch(&snapshot, "N1", mata_pos, &d.store)
            .expect("no tropo");
        pass.no_tropo.insert(tow, e);
    }
    pass
}

fn pass() -> &'static Pass {
    static PASS: OnceLock<Pass> = OnceLock::new();
    PASS.get_or_init(|| run((START_TOW_S as i64..END_TOW_S as i64).step_by(30)))
}

/// `λφ − (ρ − c·dt)` of a VRS signal, metres (zero clock, zero ambiguity,
/// so this is δφ_u), recomputed from the observation with our own range.
fn vrs_residual_m(e: &ObsEpoch, sat: Sat, code: SignalCode, pos: [f64; 3]) -> Option<(f64, bool)> {
    let d = data();
    let o = e.sat(sat)?.signal(code)?;
    let lam = cnrtk_gnss::signal::wavelength_m(sat.system, code, None)?;
    let eph = d.store.select(sat, e.time)?;
    let g = cnrtk_gnss::travel::geometry(eph, pos, e.time).ok()?;
    let base = g.range_m - cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S * g.state.clock_bias_s
        + cnrtk_engine::spp::group_delay_m(eph, code);
    Some((
        lam * o.phase_cycles? - base,
        o.lock_s? == 0.0 || o.loss_of_lock,
    ))
}

/// Double differences VRS − MATA against the highest common satellite per
/// epoch, one integer per arc removed (the rounded arc median); arcs end at
/// any slip of either side or a change of reference. Returns the residuals
/// (metres) of arcs with at least `min_epochs` epochs and the per-arc
/// scatter about the arc mean.
fn dd_residuals(
    vrs: &BTreeMap<i64, ObsEpoch>,
    code: SignalCode,
    min_epochs: usize,
) -> (Vec<f64>, Vec<f64>) {
    let d = data();
    let mata_pos = d.stations["MATA"].pos_ecef_m;
    let p = pass();
    // arc key → values
    let mut arcs: BTreeMap<(Sat, Sat, usize), Vec<f64>> = BTreeMap::new();
    let mut arc_no: BTreeMap<(Sat, Sat), usize> = BTreeMap::new();
    let mut last_ref: Option<Sat> = None;
    let mut lam = 0.0;
    for (tow, e) in vrs {
        let Some(m) = p.mata.get(tow) else { continue };
        let mut sd: BTreeMap<Sat, (f64, bool, f64)> = BTreeMap::new();
        for c in m.iter().filter(|c| c.signal == code) {
            let (Some(ph), Some(l), Some(n)) = (c.phase_m, c.wavelength_m, c.ambiguity_cycles)
            else {
                continue;
            };
            let Some((v, vslip)) = vrs_residual_m(e, c.sat, code, mata_pos) else {
                continue;
            };
            lam = l;
            // MATA: λφ − (ρ + B̂ − c·dt); B̂ cancels between satellites.
            sd.insert(
                c.sat,
                (ph + l * n as f64 - v, c.slip || vslip, c.elevation_rad),
            );
        }
        let Some((&r, _)) = sd
            .iter()
            .filter(|(_, x)| x.2 > 25f64.to_radians())
            .max_by(|a, b| a.1 .2.total_cmp(&b.1 .2))
        else {
            continue;
        };
        // Keep the reference while it stays high.
        let r = match last_ref {
            Some(l) if sd.get(&l).is_some_and(|x| x.2 > 25f64.to_radians() && !x.1) => l,
            _ => r,
        };
        let ref_changed = last_ref != Some(r);
        last_ref = Some(r);
        let (ref_sd, ref_slip, _) = sd[&r];
        for (&s, &(v, slip, _)) in &sd {
            if s == r {
                continue;
            }
            let no = arc_no.entry((s, r)).or_insert(0);
            if slip || ref_slip || ref_changed {
                *no += 1;
            }
            arcs.entry((s, r, *no)).or_default().push(v - ref_sd);
        }
    }
    let mut res = Vec::new();
    let mut scatter = Vec::new();
    for v in arcs.values().filter(|v| v.len() >= min_epochs) {
        let mut sorted = v.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let n = (median / lam).round();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        for x in v {
            res.push(x - n * lam);
            scatter.push(x - mean);
        }
    }
    (res, scatter)
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt()
}

fn p95(v: &[f64]) -> f64 {
    let mut a: Vec<f64> = v.iter().map(|x| x.abs()).collect();
    a.sort_by(f64::total_cmp);
    a.get(a.len() * 95 / 100).copied().unwrap_or(f64::NAN)
}

#[test]
fn vrs_at_mata_from_the_network_matches_mata_in_double_differences() {
    let p = pass();
    for k in &p.weight_kinds {
        println!("weights: {k}");
    }
    println!(
        "auxiliary signals on the master level: {} of {}",
        p.fixed_signals.0, p.fixed_signals.1
    );
    let l2: SignalCode = SignalCode::new('2', 'W');
    // GARR alone serves also the satellites not fixed at the auxiliaries:
    // compare on the network VRS's satellites.
    let single: BTreeMap<i64, ObsEpoch> = p
        .single
        .iter()
        .filter_map(|(tow, e)| {
            let net = p.vrs.get(tow)?;
            let mut e = e.clone();
            e.sats.retain(|s| net.sat(s.sat).is_some());
            Some((*tow, e))
        })
        .collect();
    let mut figures = BTreeMap::new();
    for (name, vrs) in [
        ("linear", &p.vrs),
        ("idw", &p.idw),
        ("linear, no tropo restore", &p.no_tropo),
        ("GARR only", &single),
        ("GARR only, all satellites", &p.single),
    ] {
        for code in [L1, l2] {
            let (res, scatter) = dd_residuals(vrs, code, 20);
            figures.insert((name, code), (rms(&res), p95(&res), res.len()));
            println!(
                "{name} {code}: {} DD residuals, rms {:.3} m, p95 {:.3} m; scatter about arc mean rms {:.3} m",
                res.len(),
                rms(&res),
                p95(&res),
                rms(&scatter)
            );
        }
    }
    let (net, _) = dd_residuals(&p.vrs, L1, 20);
    assert!(
        net.len() > 1000,
        "too few double differences: {}",
        net.len()
    );
    for code in [L1, l2] {
        let (rms_net, p95_net, _) = figures[&("linear", code)];
        let (_, p95_single, _) = figures[&("GARR only", code)];
        let (rms_no_tropo, _, _) = figures[&("linear, no tropo restore", code)];
        // Interpolation error of a 51–114 km network: cm to dm.
        assert!(
            rms_net < 0.08 && p95_net < 0.15,
            "{code}: rms {rms_net} m, p95 {p95_net} m"
        );
        // The network does better than the nearest station alone on the
        // same satellites (measured: rms 4.7 vs 4.9 cm on L1, p95 8.7 vs
        // 10.7 cm), and the troposphere restore at MATA's height matters.
        assert!(
            p95_net < p95_single,
            "{code}: network p95 {p95_net} m vs GARR only {p95_single} m"
        );
        assert!(
            rms_net < rms_no_tropo,
            "{code}: {rms_net} m vs no tropo restore {rms_no_tropo} m"
        );
    }
}

#[test]
fn vrs_at_a_station_from_that_station_alone_gives_back_its_observations() {
    let d = data();
    let p = pass();
    let garr = &d.stations["GARR"];
    let (mut worst_code, mut worst_phase, mut n) = (0.0f64, 0.0f64, 0usize);
    let mut slips = (0usize, 0usize);
    for (tow, (vrs, corr, clock_m)) in &p.zero {
        let obs = &garr.epochs[tow];
        for c in corr {
            let Some(v) = vrs.sat(c.sat).and_then(|s| s.signal(c.signal)) else {
                continue;
            };
            let o = obs
                .sat(c.sat)
                .and_then(|s| s.signal(c.signal))
                .expect("observed");
            let lam = c.wavelength_m.expect("wavelength");
            // The VRS is tagged at true time with a zero clock, the station
            // at its receiver time: P_v − P = −B̂ + ρ̇·B̂/c.
            let rate = -v.doppler_hz.expect("doppler") * lam;
            let expected = -clock_m + rate * clock_m / cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
            if let (Some(pv), Some(po)) = (v.pseudorange_m, o.pseudorange_m) {
                worst_code = worst_code.max((pv - po - expected).abs());
            }
            let lv = v.phase_cycles.expect("phase") * lam;
            let lo = (o.phase_cycles.expect("phase") - c.ambiguity_cycles.expect("N") as f64) * lam;
            worst_phase = worst_phase.max((lv - lo - expected).abs());
            n += 1;
            slips.0 += usize::from(c.slip);
            slips.1 += usize::from(v.loss_of_lock);
        }
    }
    println!(
        "zero length: {n} signals, worst code {worst_code:.2e} m, worst phase {worst_phase:.2e} m; station slips {}, VRS new locks {}",
        slips.0, slips.1
    );
    assert!(n > 5_000, "{n} signals");
    assert!(
        worst_code < 1e-3 && worst_phase < 1e-3,
        "{worst_code} m, {worst_phase} m"
    );
    // The VRS restarts a lock only where the station did (station slips
    // include the first epoch of each arc, VRS restarts do not).
    assert!(
        slips.1 <= slips.0,
        "{} VRS new locks for {} station slips",
        slips.1,
        slips.0
    );
}

#[test]
fn vrs_epochs_fit_msm7_and_decode_back() {
    let p = pass();
    let (mut cells, mut worst) = (0usize, [0.0f64; 3]);
    let mut last_lock: BTreeMap<(Sat, SignalCode), f64> = BTreeMap::new();
    for vrs in p.vrs.values() {
        let payloads = encode_msm_payloads(
            vrs,
            System::Gps,
            MsmKind::Msm7,
            100,
            &MsmEncodeOptions::default(),
        )
        .expect("the VRS epoch fits MSM7");
        let mut decoded: Vec<SatObs> = Vec::new();
        for pl in &payloads {
            let m = decode_msm(pl, &|_| None).expect("decode");
            assert_eq!(m.header.station_id, 100);
            assert_eq!(m.skipped_cells, 0);
            assert!((m.header.system_time_s() - vrs.time.tow_s()).abs() < 1e-3);
            decoded.extend(m.sats);
        }
        assert_eq!(decoded.len(), vrs.sats.len());
        for (a, b) in vrs.sats.iter().zip(&decoded) {
            assert_eq!(a.sat, b.sat);
            assert_eq!(a.signals.len(), b.signals.len());
            for (x, y) in a.signals.iter().zip(&b.signals) {
                assert_eq!(x.code, y.code);
                let lam = cnrtk_gnss::signal::wavelength_m(a.sat.system, x.code, None).expect("wl");
                let d =
                    |u: Option<f64>, v: Option<f64>| (u.expect("sent") - v.expect("decoded")).abs();
                worst[0] = worst[0].max(d(x.pseudorange_m, y.pseudorange_m));
                worst[1] = worst[1].max(d(x.phase_cycles, y.phase_cycles) * lam);
                worst[2] = worst[2].max(d(x.doppler_hz, y.doppler_hz) * lam);
                // Lock time: never more than sent, and a drop only where the VRS restarted.
                let lock = y.lock_s.expect("lock");
                assert!(lock <= x.lock_s.expect("lock") + 1e-9);
                let key = (a.sat, x.code);
                if let Some(&prev) = last_lock.get(&key) {
                    if lock < prev {
                        assert!(
                            x.loss_of_lock || x.lock_s == Some(0.0),
                            "{key:?}: lock drop without a restart"
                        );
                    }
                }
                last_lock.insert(key, lock);
                cells += 1;
            }
        }
    }
    println!(
        "MSM7 round trip: {cells} cells; worst |ΔP| {:.2e} m, |ΔL| {:.2e} m, |ΔD| {:.2e} m/s",
        worst[0], worst[1], worst[2]
    );
    assert!(cells > 3_000, "{cells} cells");
    assert!(
        worst[0] < 1e-3 && worst[1] < 1e-3 && worst[2] < 1e-3,
        "{worst:?}"
    );
}

#[test]
fn vrs_synthesis_is_deterministic() {
    let tows = || (START_TOW_S as i64 + 3600..START_TOW_S as i64 + 3600 + 40 * 30).step_by(30);
    let a = run(tows());
    let b = run(tows());
    assert_eq!(a.vrs.len(), 40);
    assert!(
        a.vrs.values().all(|e| !e.sats.is_empty()) || a.single.values().all(|e| !e.sats.is_empty())
    );
    assert_eq!(a.vrs, b.vrs);
    assert_eq!(a.single, b.single);
    assert_eq!(
        a.zero.keys().collect::<Vec<_>>(),
        b.zero.keys().collect::<Vec<_>>()
    );
}
