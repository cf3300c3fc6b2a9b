//! Network ambiguity resolution ([`cnrtk_engine::netar`], DESIGN §2.2) on
//! synthetic compact corrections with known double-difference integers.
//!
//! One network, master M with auxiliaries A (≈ 60 km) and B (≈ 120 km),
//! 3 h of 30 s epochs, 11 GPS satellites rising and setting. Each station's
//! corrections hold: the troposphere model (given in `tropo_m`) plus a
//! residual zenith wet delay per station (3–6 cm, drifting) mapped with
//! 1/sin(el); an ionosphere whose between-station part grows with distance
//! (per-satellite gradients of 1–3 mm/km of vertical delay, drifting, so that
//! double-differenced L1 ionosphere reaches tens of centimetres on the long
//! baseline); orbit errors projected on the baseline; satellite and receiver
//! clock errors; carrier noise 2 mm/sin(el)^½, code noise 0.3 m; integer
//! ambiguity errors `N − N̂` drawn per station and arc; and a cycle slip
//! (new N̂, flagged) of one satellite at one auxiliary half-way, and an
//! undetected jump of one cycle on both carriers (no flag, N̂ unchanged) at
//! the other auxiliary at 2 h 15 min, which only the residual check of the
//! held integer can catch.
//! The truth of every reported integer is known exactly.

use cnrtk_engine::correction::Correction;
use cnrtk_engine::netar::{AmbiguityStatus, NetArEpoch, NetArOptions, NetworkAr, NetworkDef};
use cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
use cnrtk_gnss::coord::{geodetic_to_ecef, Geodetic};
use cnrtk_gnss::{GpsTime, Sat, SignalCode, System};
use std::collections::BTreeMap;

mod support;
use support::Rng;

const L1: f64 = SPEED_OF_LIGHT_M_S / 1575.42e6;
const L2: f64 = SPEED_OF_LIGHT_M_S / 1227.60e6;
const EPOCHS: usize = 360;
const DT_S: f64 = 30.0;
const SLIP_EPOCH: usize = 180;
const SLIP_STATION: usize = 1;
const SLIP_PRN: u8 = 5;
/// An undetected half-cycle-free jump (+1 cycle on both carriers, no flag,
/// N̂ unchanged): only the residual check of the held integer can see it.
const JUMP_EPOCH: usize = 270;
const JUMP_STATION: usize = 2;
const JUMP_PRN: u8 = 11;

struct Pass {
    prn: u8,
    t_center_s: f64,
    half_s: f64,
    el_max_rad: f64,
    az0_rad: f64,
    iono_gradient_m_per_km: [f64; 2],
    orbit_error_m: f64,
}

impl Pass {
    fn elevation(&self, t: f64) -> f64 {
        let x = (t - self.t_center_s) / self.half_s;
        if x.abs() >= 1.0 {
            return -1.0;
        }
        self.el_max_rad * (x * std::f64::consts::FRAC_PI_2).cos()
    }
}

struct Station {
    id: &'static str,
    east_km: f64,
    north_km: f64,
    zwd_m: f64,
}

struct Sim {
    stations: Vec<Station>,
    passes: Vec<Pass>,
    /// (station, prn) → (N1 − N̂1, N2 − N̂2, N̂1, N̂2) of the current arc.
    ambiguity: BTreeMap<(usize, u8), (i64, i64, i64, i64)>,
    rng: Rng,
}

fn gps(prn: u8) -> Sat {
    Sat::new(System::Gps, prn)
}

impl Sim {
    fn new(seed: u64) -> Sim {
        let mut rng = Rng(seed);
        let stations = vec![
            Station {
                id: "M",
                east_km: 0.0,
                north_km: 0.0,
                zwd_m: 0.03,
            },
            Station {
                id: "A",
                east_km: 55.0,
                north_km: 20.0,
                zwd_m: 0.05,
            },
            Station {
                id: "B",
                east_km: 40.0,
                north_km: -113.0,
                zwd_m: 0.01,
            },
        ];
        let mut passes = Vec::new();
        for (k, prn) in [1u8, 3, 5, 8, 11, 14, 17, 20, 23, 27, 31]
            .into_iter()
            .enumerate()
        {
            let t_center_s = -2000.0 + 1300.0 * k as f64 + 600.0 * rng.uniform();
            passes.push(Pass {
                prn,
                t_center_s,
                half_s: 9000.0 + 4000.0 * rng.uniform(),
                el_max_rad: (35.0 + 50.0 * rng.uniform()).to_radians(),
                az0_rad: rng.uniform() * std::f64::consts::TAU,
                iono_gradient_m_per_km: [
                    (1.0 + 2.0 * rng.uniform())
                        * 1e-3
                        * if rng.uniform() < 0.5 { -1.0 } else { 1.0 },
                    (1.0 + 2.0 * rng.uniform())
                        * 1e-3
                        * if rng.uniform() < 0.5 { -1.0 } else { 1.0 },
                ],
                orbit_error_m: 2.0 * rng.normal(),
            });
        }
        Sim {
            stations,
            passes,
            ambiguity: BTreeMap::new(),
            rng,
        }
    }

    fn positions(&self) -> BTreeMap<String, [f64; 3]> {
        self.stations
            .iter()
            .map(|s| {
                let g = Geodetic::from_degrees(
                    41.0 + s.north_km / 111.2,
                    1.0 + s.east_km / (111.3 * 41f64.to_radians().cos()),
                    100.0,
                );
                (s.id.to_string(), geodetic_to_ecef(g))
            })
            .collect()
    }

    /// The corrections of every station at epoch `k`.
    fn epoch(&mut self, k: usize) -> (GpsTime, BTreeMap<String, Vec<Correction>>) {
        let t = k as f64 * DT_S;
        let time = GpsTime::new(1575, 345_600.0 + t);
        let mut out = BTreeMap::new();
        let sat_clock: Vec<f64> = self
            .passes
            .iter()
            .map(|_| 0.5 * self.rng.normal())
            .collect();
        for (si, st) in self.stations.iter().enumerate() {
            let rx_clock_m = 3.0 * self.rng.normal();
            let zwd = st.zwd_m + 0.02 * (t / 7200.0 + si as f64).sin();
            let mut list = Vec::new();
            for (pi, p) in self.passes.iter().enumerate() {
                // Elevation differs slightly between stations (≈ 1°/100 km).
                let el = p.elevation(t) + 1e-4 * (st.north_km * p.az0_rad.cos());
                if el < 5f64.to_radians() {
                    self.ambiguity.remove(&(si, p.prn));
                    continue;
                }
                let sin = el.sin();
                let drift = 1.0 + 0.3 * (t / 5000.0 + p.prn as f64).sin();
                let iono_v_m = 1.5
                    + drift
                        * (p.iono_gradient_m_per_km[0] * st.east_km
                            + p.iono_gradient_m_per_km[1] * st.north_km);
                let map_iono = 1.0 / (1.0 - (0.94 * el.cos()).powi(2)).sqrt();
                let i1 = iono_v_m * map_iono;
                let i2 = i1 * (L2 / L1).powi(2);
                let tropo_model = 2.3 / sin;
                let tropo = tropo_model + zwd / sin;
                let orbit = p.orbit_error_m * (st.east_km + st.north_km) / 20_000.0;
                let common = tropo + orbit + rx_clock_m - sat_clock[pi];
                let mut slip = false;
                let key = (si, p.prn);
                let rng = &mut self.rng;
                let entry = self.ambiguity.entry(key).or_insert_with(|| {
                    slip = true;
                    let (n1, n2) = (rng.int(-20, 20), rng.int(-20, 20));
                    (
                        n1,
                        n2,
                        rng.int(-1_000_000, 1_000_000),
                        rng.int(-1_000_000, 1_000_000),
                    )
                });
                if k == SLIP_EPOCH && si == SLIP_STATION && p.prn == SLIP_PRN {
                    // The true N jumps by (7, 5); the corrector picks new N̂.
                    slip = true;
                    let (n1, n2) = (rng.int(-20, 20), rng.int(-20, 20));
                    *entry = (
                        n1,
                        n2,
                        entry.2 + 7 - n1 + entry.0,
                        entry.3 + 5 - n2 + entry.1,
                    );
                }
                if k == JUMP_EPOCH && si == JUMP_STATION && p.prn == JUMP_PRN {
                    entry.0 += 1;
                    entry.1 += 1;
                }
                let (n1, n2, nh1, nh2) = *entry;
                let sigma_phase = 0.002 / sin.sqrt();
                let phase1 = common - i1 + L1 * n1 as f64 + sigma_phase * rng.normal();
                let phase2 = common - i2 + L2 * n2 as f64 + sigma_phase * rng.normal();
                let code1 = common + i1 + 0.3 * rng.normal();
                let code2 = common + i2 + 0.3 * rng.normal();
                for (sig, lam, code, phase, nh) in [
                    (SignalCode::new('1', 'C'), L1, code1, phase1, nh1),
                    (SignalCode::new('2', 'W'), L2, code2, phase2, nh2),
                ] {
                    list.push(Correction {
                        time,
                        sat: gps(p.prn),
                        signal: sig,
                        azimuth_rad: p.az0_rad,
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
            out.insert(st.id.to_string(), list);
        }
        (time, out)
    }

    /// Truth `∇Δ (N − N̂)` (L1, L2) of sat against reference on master 0 → aux.
    fn truth(&self, aux: usize, sat: u8, reference: u8) -> Option<(i64, i64)> {
        let n = |s: usize, p: u8| self.ambiguity.get(&(s, p)).map(|a| (a.0, a.1));
        let (a_i, a_r, m_i, m_r) = (
            n(aux, sat)?,
            n(aux, reference)?,
            n(0, sat)?,
            n(0, reference)?,
        );
        Some((
            (a_i.0 - m_i.0) - (a_r.0 - m_r.0),
            (a_i.1 - m_i.1) - (a_r.1 - m_r.1),
        ))
    }
}

#[derive(Debug, Default)]
struct Tally {
    wl_fixed: usize,
    wl_wrong: usize,
    l1_fixed: usize,
    l1_wrong: usize,
    pairs_above_15: usize,
    l1_fixed_above_15: usize,
    slipped_sat_refixed_epoch: Option<usize>,
    /// Epochs after the undetected jump with the old integer still held.
    jump_stale_epochs: usize,
    /// First epoch after the jump with the jumped pair fixed to the new truth.
    jump_refixed_epoch: Option<usize>,
}

fn run(seed: u64) -> (Vec<NetArEpoch>, Tally) {
    let mut sim = Sim::new(seed);
    let net = NetworkDef {
        id: "N".into(),
        master: "M".into(),
        auxiliaries: vec!["A".into(), "B".into()],
    };
    let mut ar =
        NetworkAr::new(&[net], &sim.positions(), NetArOptions::default()).expect("network");
    let mut tally = Tally::default();
    let mut out = Vec::new();
    for k in 0..EPOCHS {
        let (time, corr) = sim.epoch(k);
        let res = ar.process(time, &corr);
        let converged = k >= 60;
        for (bi, b) in res.networks[0].baselines.iter().enumerate() {
            let Some(r) = b.reference else { continue };
            for p in &b.pairs {
                let truth = sim
                    .truth(bi + 1, p.sat.prn, r.prn)
                    .expect("truth of a reported pair");
                if let Some(w) = p.wide_lane_cycles {
                    tally.wl_fixed += 1;
                    if w != truth.0 - truth.1 {
                        tally.wl_wrong += 1;
                    }
                }
                let jumped = bi + 1 == JUMP_STATION && (p.sat.prn == JUMP_PRN || r.prn == JUMP_PRN);
                if let Some(n1) = p.l1_cycles {
                    assert_ne!(p.status, AmbiguityStatus::Float);
                    let right = n1 == truth.0 && p.l2_cycles() == Some(truth.1);
                    if jumped && k >= JUMP_EPOCH && right && tally.jump_refixed_epoch.is_none() {
                        tally.jump_refixed_epoch = Some(k);
                    }
                    if jumped && k >= JUMP_EPOCH && !right && tally.jump_refixed_epoch.is_none() {
                        // The old integer, held until the residual check releases it.
                        tally.jump_stale_epochs = tally.jump_stale_epochs.max(k + 1 - JUMP_EPOCH);
                        continue;
                    }
                    tally.l1_fixed += 1;
                    if !right {
                        tally.l1_wrong += 1;
                        eprintln!(
                            "wrong fix epoch {k} {}-{} {} ref {}: {n1} vs {:?}",
                            b.master, b.auxiliary, p.sat, r, truth
                        );
                    }
                }
                if converged && p.elevation_rad >= 15f64.to_radians() {
                    tally.pairs_above_15 += 1;
                    if p.l1_cycles.is_some() {
                        tally.l1_fixed_above_15 += 1;
                    }
                }
                if bi + 1 == SLIP_STATION
                    && p.sat.prn == SLIP_PRN
                    && k > SLIP_EPOCH
                    && p.l1_cycles.is_some()
                    && tally.slipped_sat_refixed_epoch.is_none()
                {
                    tally.slipped_sat_refixed_epoch = Some(k);
                }
                if bi + 1 == SLIP_STATION && p.sat.prn == SLIP_PRN && k == SLIP_EPOCH {
                    assert_eq!(
                        p.l1_cycles, None,
                        "a slipped pair must not keep its old integer"
                    );
                }
            }
        }
        out.push(res);
    }
    (out, tally)
}

fn check(seed: u64, t: &Tally) {
    let fix_rate = t.l1_fixed_above_15 as f64 / t.pairs_above_15.max(1) as f64;
    eprintln!(
        "synthetic seed {seed}: WL fixed {} (wrong {}), L1 fixed {} (wrong {}), L1 fix rate above 15° after 30 min {:.3} \
         ({} of {}), slipped pair re-fixed at epoch {:?} (slip at {SLIP_EPOCH})",
        t.wl_fixed, t.wl_wrong, t.l1_fixed, t.l1_wrong, fix_rate, t.l1_fixed_above_15, t.pairs_above_15,
        t.slipped_sat_refixed_epoch
    );
    eprintln!(
        "  undetected jump at epoch {JUMP_EPOCH}: old integer held {} epochs, new one fixed at {:?}",
        t.jump_stale_epochs, t.jump_refixed_epoch
    );
    assert!(t.l1_fixed > 1000, "too few fixes: {}", t.l1_fixed);
    assert!(
        t.l1_wrong as f64 <= 0.01 * t.l1_fixed as f64,
        "wrong L1 fixes {} of {}",
        t.l1_wrong,
        t.l1_fixed
    );
    assert!(
        t.wl_wrong as f64 <= 0.01 * t.wl_fixed as f64,
        "wrong WL fixes {} of {}",
        t.wl_wrong,
        t.wl_fixed
    );
    assert!(fix_rate >= 0.8, "fix rate {fix_rate}");
    let refix = t
        .slipped_sat_refixed_epoch
        .expect("the slipped pair is fixed again");
    // The L1 search waits `nl_min_epochs` (40) of a new arc and a settled float.
    assert!(refix <= SLIP_EPOCH + 90, "re-fixed only at epoch {refix}");
    assert!(
        t.jump_stale_epochs <= 3,
        "old integer held {} epochs",
        t.jump_stale_epochs
    );
    let refix = t
        .jump_refixed_epoch
        .expect("the jumped pair is fixed again");
    assert!(
        refix <= JUMP_EPOCH + 90,
        "jumped pair re-fixed only at epoch {refix}"
    );
}

#[test]
fn resolves_synthetic_double_differences_with_slips() {
    for seed in [1, 2, 3, 4, 5] {
        let (_, t) = run(seed);
        check(seed, &t);
    }
}

#[test]
fn same_input_gives_identical_results() {
    let (first, t) = run(7);
    check(7, &t);
    let (second, _) = run(7);
    assert!(first == second, "two runs on the same input differ");
}
