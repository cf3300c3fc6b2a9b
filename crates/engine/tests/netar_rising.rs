//! Network ambiguity resolution ([`cnrtk_engine::netar`], DESIGN §2.2): a
//! rising satellite whose early carrier data carry a slowly varying error
//! must not be fixed to a wrong L1 integer.
//!
//! Synthetic compact corrections of one 130 km baseline M → A, 30 s epochs,
//! 3 h: seven satellites at steady elevations and one satellite X rising
//! from 8° at 0.35°/min (as G27 over EBRE–GARR on CatNet 2010-03-18). At A,
//! the signals of X carry a non-dispersive error (an unmodelled troposphere
//! gradient: the same metres on code and carrier of both bands, so the
//! Melbourne–Wübbena wide lane does not see it), 32 cm at 10° falling as
//! `1/sin²(el)` (8 cm at 20°, 4 cm at 30°). The float of X,
//! averaged from its low-elevation epochs, is then biased by most of a
//! narrow-lane cycle after 30 min while its formal sigma (0.15 cycles) says
//! nothing of it, and it keeps drifting as the satellite rises. The real
//! case: X fixed from such a float, released by the residual check minutes
//! later and fixed one cycle apart — a flip without a slip.
//!
//! Checked against the known integers: with the default options no wrong
//! L1 or wide-lane integer is ever reported, and X is fixed (right) before
//! the end; the validation of before (no sigma bound, no stability test,
//! 30 min wait) does fix X wrong on the same data, so the scenario is one
//! that tells the two apart.

use cnrtk_engine::correction::Correction;
use cnrtk_engine::netar::{NetArOptions, NetworkAr, NetworkDef};
use cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
use cnrtk_gnss::coord::{geodetic_to_ecef, Geodetic};
use cnrtk_gnss::{GpsTime, Sat, SignalCode, System};
use std::collections::BTreeMap;

mod support;
use support::Rng;

const L1: f64 = SPEED_OF_LIGHT_M_S / 1575.42e6;
const L2: f64 = SPEED_OF_LIGHT_M_S / 1227.60e6;
const DT_S: f64 = 30.0;
const EPOCHS: usize = 360;
const RISING_PRN: u8 = 27;

fn gps(prn: u8) -> Sat {
    Sat::new(System::Gps, prn)
}

/// Elevation of a satellite at time `t` (seconds), degrees.
fn elevation_deg(prn: u8, t: f64) -> f64 {
    match prn {
        RISING_PRN => 8.0 + 0.35 * t / 60.0,
        _ => {
            let k = f64::from(prn % 7);
            35.0 + 6.0 * k + 0.04 * (k - 3.0) * t / 60.0
        }
    }
}

/// Station (id, north km, east km, residual zenith wet delay m).
const STATIONS: [(&str, f64, f64, f64); 2] = [("M", 0.0, 0.0, 0.03), ("A", 110.0, 70.0, 0.06)];
const PRNS: [u8; 8] = [2, 5, 9, 12, 15, 20, 24, RISING_PRN];

struct Sim {
    rng: Rng,
    /// (station, prn) → (N1 − N̂1, N2 − N̂2, N̂1, N̂2).
    ambiguity: BTreeMap<(usize, u8), (i64, i64, i64, i64)>,
}

impl Sim {
    fn positions() -> BTreeMap<String, [f64; 3]> {
        STATIONS
            .iter()
            .map(|(id, n, e, _)| {
                let g = Geodetic::from_degrees(
                    41.0 + n / 111.2,
                    1.0 + e / (111.3 * 41f64.to_radians().cos()),
                    100.0,
                );
                (id.to_string(), geodetic_to_ecef(g))
            })
            .collect()
    }

    fn epoch(&mut self, k: usize) -> (GpsTime, BTreeMap<String, Vec<Correction>>) {
        let t = k as f64 * DT_S;
        let time = GpsTime::new(1575, 345_600.0 + t);
        let sat_clock: Vec<f64> = PRNS.iter().map(|_| 0.5 * self.rng.normal()).collect();
        let mut out = BTreeMap::new();
        for (si, (id, north_km, _, zwd_m)) in STATIONS.iter().enumerate() {
            let rx_clock_m = 3.0 * self.rng.normal();
            let mut list = Vec::new();
            for (pi, prn) in PRNS.iter().enumerate() {
                // About 0.1° of elevation difference per 100 km.
                let el = (elevation_deg(*prn, t) + 1e-3 * north_km).to_radians();
                if el < 5f64.to_radians() {
                    continue;
                }
                let sin = el.sin();
                let iono_v_m = 2.0 + 1e-3 * north_km;
                let i1 = iono_v_m / (1.0 - (0.94 * el.cos()).powi(2)).sqrt();
                let i2 = i1 * (L2 / L1).powi(2);
                let tropo_model = 2.3 / sin;
                let common = tropo_model + zwd_m / sin + rx_clock_m - sat_clock[pi];
                // The slowly varying carrier error of the rising satellite at A.
                let systematic = if si == 1 && *prn == RISING_PRN {
                    0.32 * (10f64.to_radians().sin() / sin).powi(2)
                } else {
                    0.0
                };
                let rng = &mut self.rng;
                let mut slip = false;
                let (n1, n2, nh1, nh2) = *self.ambiguity.entry((si, *prn)).or_insert_with(|| {
                    slip = true;
                    (
                        rng.int(-20, 20),
                        rng.int(-20, 20),
                        rng.int(-1_000_000, 1_000_000),
                        rng.int(-1_000_000, 1_000_000),
                    )
                });
                let sigma_phase = 0.002 / sin.sqrt();
                let phase1 = common - i1 + systematic + L1 * n1 as f64 + sigma_phase * rng.normal();
                let phase2 = common - i2 + systematic + L2 * n2 as f64 + sigma_phase * rng.normal();
                let code1 = common + i1 + systematic + 0.3 * rng.normal();
                let code2 = common + i2 + systematic + 0.3 * rng.normal();
                for (sig, lam, code, phase, nh) in [
                    (SignalCode::new('1', 'C'), L1, code1, phase1, nh1),
                    (SignalCode::new('2', 'W'), L2, code2, phase2, nh2),
                ] {
                    list.push(Correction {
                        time,
                        sat: gps(*prn),
                        signal: sig,
                        azimuth_rad: f64::from(*prn),
                        elevation_rad: el,
                        code_m: Some(code),
                        phase_m: Some(phase),
                        ambiguity_cycles: Some(nh),
                        slip,
                        wavelength_m: Some(lam),
                        tropo_m: tropo_model,
                        iode: 0,
                    });
                }
            }
            out.insert(id.to_string(), list);
        }
        (time, out)
    }

    /// Truth `∇Δ (N − N̂)` (wide lane, L1) of `sat` against `reference`.
    fn truth(&self, sat: u8, reference: u8) -> (i64, i64) {
        let n = |s: usize, p: u8| self.ambiguity[&(s, p)];
        let (ai, ar, mi, mr) = (n(1, sat), n(1, reference), n(0, sat), n(0, reference));
        let l1 = (ai.0 - mi.0) - (ar.0 - mr.0);
        let l2 = (ai.1 - mi.1) - (ar.1 - mr.1);
        (l1 - l2, l1)
    }
}

#[derive(Debug, Default)]
struct Tally {
    l1_fixed: usize,
    l1_wrong: usize,
    wl_wrong: usize,
    rising_wrong: usize,
    rising_right: usize,
    first_rising_fix_deg: Option<f64>,
}

fn run(opts: NetArOptions) -> Tally {
    let mut sim = Sim {
        rng: Rng(11),
        ambiguity: BTreeMap::new(),
    };
    let net = NetworkDef {
        id: "N".into(),
        master: "M".into(),
        auxiliaries: vec!["A".into()],
    };
    let mut ar = NetworkAr::new(&[net], &Sim::positions(), opts).expect("network");
    let mut tally = Tally::default();
    for k in 0..EPOCHS {
        let (time, corr) = sim.epoch(k);
        let res = ar.process(time, &corr);
        let b = &res.networks[0].baselines[0];
        let Some(r) = b.reference else { continue };
        for p in &b.pairs {
            let (wl, l1) = sim.truth(p.sat.prn, r.prn);
            if p.wide_lane_cycles.is_some_and(|w| w != wl) {
                tally.wl_wrong += 1;
            }
            let Some(n1) = p.l1_cycles else { continue };
            tally.l1_fixed += 1;
            let right = n1 == l1 && p.wide_lane_cycles == Some(wl);
            if !right {
                tally.l1_wrong += 1;
            }
            if p.sat.prn == RISING_PRN {
                if right {
                    tally.rising_right += 1;
                } else {
                    tally.rising_wrong += 1;
                }
                if tally.first_rising_fix_deg.is_none() {
                    tally.first_rising_fix_deg = Some(p.elevation_rad.to_degrees());
                }
            }
        }
    }
    tally
}

#[test]
fn rising_satellite_with_drifting_float_is_not_fixed_wrong() {
    let t = run(NetArOptions::default());
    eprintln!("rising satellite, default options: {t:?}");
    assert_eq!(t.rising_wrong, 0, "rising satellite fixed wrong: {t:?}");
    assert_eq!(t.l1_wrong, 0, "wrong L1 integers: {t:?}");
    assert_eq!(t.wl_wrong, 0, "wrong wide lanes: {t:?}");
    assert!(t.rising_right > 20, "rising satellite hardly fixed: {t:?}");
    assert!(t.l1_fixed > 1000, "too few fixes: {t:?}");
}

#[test]
fn validation_without_sigma_and_stability_tests_fixes_the_rising_satellite_wrong() {
    // The options of before: the scenario must be one they get wrong.
    let old = NetArOptions {
        nl_min_epochs: 60,
        nl_max_sigma_cycles: f64::INFINITY,
        nl_stable_epochs: 0,
        ..NetArOptions::default()
    };
    let t = run(old);
    eprintln!("rising satellite, validation of before: {t:?}");
    assert!(
        t.rising_wrong > 0,
        "the scenario does not trap the old validation: {t:?}"
    );
}
