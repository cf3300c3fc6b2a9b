//! VRS synthesis (DESIGN §2.5) on synthetic corrections with hand-made
//! GPS orbits: the observation equations, the Doppler sign and size against
//! the phase change, and lock-time continuity (continuous within a level,
//! a new lock at every slip or level change, none at a leveled network change).

use cnrtk_engine::interp::{InterpOptions, InterpolationMethod};
use cnrtk_engine::snapshot::{
    LevelStatus, NetworkSnapshot, SignalLevel, SignalSnapshot, Snapshot, StationSnapshot,
};
use cnrtk_engine::vrs::{VrsGenerator, VrsOptions};
use cnrtk_gnss::atmosphere::{fractional_day_of_year, tropo_slant_m};
use cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
use cnrtk_gnss::coord::{ecef_to_geodetic, enu_to_ecef, geodetic_to_ecef, Geodetic};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::ephemeris::{Ephemeris, KeplerEphemeris, KeplerKind};
use cnrtk_gnss::signal::wavelength_m;
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SignalCode, System};
use std::collections::{BTreeMap, BTreeSet};

const L1: SignalCode = SignalCode::new('1', 'C');

fn t0() -> GpsTime {
    GpsTime::new(1575, 302_400.0)
}

fn point(e_km: f64, n_km: f64, h_m: f64) -> [f64; 3] {
    let o = Geodetic::from_degrees(41.5, 2.0, 0.0);
    let oe = geodetic_to_ecef(o);
    let d = enu_to_ecef(o, [e_km * 1e3, n_km * 1e3, 0.0]);
    let mut g = ecef_to_geodetic([oe[0] + d[0], oe[1] + d[1], oe[2] + d[2]]);
    g.height_m = h_m;
    geodetic_to_ecef(g)
}

fn ephemeris(prn: u8, omega0_rad: f64, m0_rad: f64) -> Ephemeris {
    Ephemeris::Kepler(KeplerEphemeris {
        sat: Sat::new(System::Gps, prn),
        kind: KeplerKind::GpsLnav,
        toe: t0(),
        toc: t0(),
        iode: 40 + u32::from(prn),
        iodc: 40 + u32::from(prn),
        sqrt_a_m05: 5153.7,
        e: 0.01,
        i0_rad: 55f64.to_radians(),
        omega0_rad,
        omega_rad: 0.3,
        m0_rad,
        delta_n_rad_s: 4.5e-9,
        idot_rad_s: 0.0,
        omega_dot_rad_s: -8.0e-9,
        cuc_rad: 0.0,
        cus_rad: 0.0,
        crc_m: 0.0,
        crs_m: 0.0,
        cic_rad: 0.0,
        cis_rad: 0.0,
        af0_s: 1.2e-4,
        af1: 3e-11,
        af2_s_1: 0.0,
        tgd_s: [-5e-9, 0.0],
        health: 0,
        accuracy_m: 2.0,
        fit_interval_h: 4.0,
    })
}

/// A store with up to `n` satellites above 15° at `v`.
fn store(v: [f64; 3], n: usize) -> (EphemerisStore, Vec<Sat>) {
    let mut s = EphemerisStore::new();
    let mut sats = Vec::new();
    let mut prn = 1;
    'outer: for k in 0..12 {
        for j in 0..24 {
            let e = ephemeris(prn, f64::from(k) * 0.52, f64::from(j) * 0.26);
            let g = geometry(&e, v, t0()).expect("geometry");
            if g.elevation_rad > 15f64.to_radians() {
                sats.push(e.sat());
                s.insert(e);
                prn += 1;
                if sats.len() == n {
                    break 'outer;
                }
                continue 'outer;
            }
        }
    }
    assert_eq!(sats.len(), n, "found {} visible satellites", sats.len());
    (s, sats)
}

#[derive(Clone, Copy)]
struct Sig {
    code_m: f64,
    phase_m: f64,
    phase_rate_m_s: f64,
    n: i64,
    slip: bool,
    level: LevelStatus,
}

fn sig(phase_m: f64) -> Sig {
    Sig {
        code_m: phase_m + 0.8,
        phase_m,
        phase_rate_m_s: 0.0,
        n: 0,
        slip: false,
        level: LevelStatus::Leveled,
    }
}

/// A station of a test snapshot: name, position, signals.
type TestStation<'a> = (&'a str, [f64; 3], Vec<(Sat, Sig)>);

/// A snapshot: stations (name, position, per-satellite signal) and
/// networks (id, master, auxiliaries); tropo_m is the model at the station.
fn snapshot(
    t: GpsTime,
    store: &EphemerisStore,
    stations: &[TestStation],
    networks: &[(&str, &str, &[&str])],
) -> Snapshot {
    let doy = fractional_day_of_year(t);
    let mut map = BTreeMap::new();
    for (name, pos, sigs) in stations {
        let mut signals = BTreeMap::new();
        for (sat, s) in sigs {
            let eph = store.select(*sat, t).expect("eph");
            let g = geometry(eph, *pos, t).expect("geometry");
            let tropo = tropo_slant_m(ecef_to_geodetic(*pos), g.elevation_rad, doy);
            signals.insert(
                (*sat, L1),
                SignalSnapshot {
                    code_m: Some(s.code_m + tropo),
                    phase_m: Some(s.phase_m + tropo),
                    code_rate_m_s: Some(0.0),
                    phase_rate_m_s: Some(s.phase_rate_m_s),
                    wavelength_m: wavelength_m(System::Gps, L1, None),
                    azimuth_rad: g.azimuth_rad,
                    elevation_rad: g.elevation_rad,
                    tropo_m: tropo,
                    ambiguity_cycles: Some(s.n),
                    slip: s.slip,
                    lock_s: 0.0,
                    level: s.level,
                    iode: eph.iode(),
                },
            );
        }
        map.insert(
            name.to_string(),
            StationSnapshot {
                time: t,
                pos_ecef_m: *pos,
                signals,
            },
        );
    }
    let networks = networks
        .iter()
        .map(|(id, m, aux)| {
            (
                id.to_string(),
                NetworkSnapshot {
                    master: m.to_string(),
                    auxiliaries: aux.iter().map(|a| a.to_string()).collect(),
                    leveled: true,
                    withheld: BTreeSet::new(),
                    levels: BTreeMap::new(),
                },
            )
        })
        .collect();
    Snapshot {
        time: t,
        stations: map,
        networks,
    }
}

fn opts() -> VrsOptions {
    VrsOptions {
        interp: InterpOptions {
            method: InterpolationMethod::InverseDistance,
            ..InterpOptions::default()
        },
        ..VrsOptions::default()
    }
}

fn l1(e: &ObsEpoch, sat: Sat) -> &cnrtk_gnss::SignalObs {
    e.sat(sat).and_then(|s| s.signal(L1)).expect("signal")
}

#[test]
fn virtual_observations_are_range_minus_clock_plus_corrections() {
    let v = point(0.0, 0.0, 200.0);
    let (store, sats) = store(v, 4);
    let sigs: Vec<(Sat, Sig)> = sats
        .iter()
        .enumerate()
        .map(|(i, s)| (*s, sig(0.1 * i as f64 - 0.2)))
        .collect();
    let snap = snapshot(t0(), &store, &[("A", v, sigs)], &[("N", "A", &[])]);
    let mut vrs = VrsGenerator::new(v, opts());
    let e = vrs.epoch(&snap, "N", v, &store).expect("vrs");
    assert_eq!(e.time, t0());
    assert_eq!(e.sats.len(), 4);
    let lam = wavelength_m(System::Gps, L1, None).expect("wl");
    for (i, sat) in sats.iter().enumerate() {
        let eph = store.select(*sat, t0()).expect("eph");
        let g = geometry(eph, v, t0()).expect("geometry");
        let Ephemeris::Kepler(k) = eph else {
            panic!("kepler")
        };
        let base = g.range_m - SPEED_OF_LIGHT_M_S * (g.state.clock_bias_s - k.tgd_s[0]);
        let o = l1(&e, *sat);
        let dphi = 0.1 * i as f64 - 0.2;
        // The troposphere is taken out and put back at the same place.
        let tropo = snap.stations["A"].signals[&(*sat, L1)].tropo_m;
        let p = o.pseudorange_m.expect("P");
        assert!(
            (p - (base + dphi + 0.8 + tropo)).abs() < 1e-6,
            "P off by {}",
            p - base
        );
        let l = o.phase_cycles.expect("L") * lam;
        assert!(
            (l - (base + dphi + tropo)).abs() < 1e-6,
            "L off by {}",
            l - base
        );
        assert_eq!(o.lock_s, Some(0.0));
        assert!(!o.loss_of_lock);
    }
}

#[test]
fn doppler_is_minus_the_phase_rate() {
    let v = point(0.0, 0.0, 200.0);
    let (store, sats) = store(v, 3);
    let phase_at = |t: GpsTime| {
        let sigs: Vec<(Sat, Sig)> = sats
            .iter()
            .map(|s| {
                let mut x = sig(0.3 + 0.004 * (t - t0()));
                x.phase_rate_m_s = 0.004;
                (*s, x)
            })
            .collect();
        let snap = snapshot(t, &store, &[("A", v, sigs)], &[("N", "A", &[])]);
        VrsGenerator::new(v, opts())
            .epoch(&snap, "N", v, &store)
            .expect("vrs")
    };
    let (a, mid, b) = (
        phase_at(t0().add_s(-0.5)),
        phase_at(t0()),
        phase_at(t0().add_s(0.5)),
    );
    for sat in &sats {
        let dl = l1(&b, *sat).phase_cycles.expect("L") - l1(&a, *sat).phase_cycles.expect("L");
        let d = l1(&mid, *sat).doppler_hz.expect("D");
        assert!(d.abs() > 10.0, "a moving satellite has a Doppler: {d}");
        // Troposphere changes with elevation are not in the Doppler (mHz).
        assert!(
            (d + dl).abs() < 0.05,
            "{sat:?}: D {d} Hz vs −dL/dt {} Hz",
            -dl
        );
    }
}

#[test]
fn lock_runs_on_within_a_level_and_restarts_at_each_slip_or_level_change() {
    let a_pos = point(0.0, 0.0, 100.0);
    let b_pos = point(40.0, 0.0, 300.0);
    let c_pos = point(80.0, 0.0, 200.0);
    let v = point(30.0, 5.0, 150.0);
    let (store, sats) = store(v, 2);
    let (s1, s2) = (sats[0], sats[1]);
    let mut vrs = VrsGenerator::new(v, opts());
    let nets: &[(&str, &str, &[&str])] = &[("N1", "A", &["B"]), ("N2", "C", &["B"])];
    let mut run = |k: u32, sigs: &dyn Fn(&str) -> Vec<(Sat, Sig)>, net: &str| {
        let t = t0().add_s(30.0 * f64::from(k));
        let stations = [
            ("A", a_pos, sigs("A")),
            ("B", b_pos, sigs("B")),
            ("C", c_pos, sigs("C")),
        ];
        let snap = snapshot(t, &store, &stations, nets);
        let e = vrs.epoch(&snap, net, v, &store).expect("vrs");
        [s1, s2].map(|s| {
            let o = l1(&e, s);
            (o.lock_s.expect("lock"), o.loss_of_lock)
        })
    };
    let plain = |_: &str| vec![(s1, sig(0.1)), (s2, sig(0.2))];
    assert_eq!(run(0, &plain, "N1"), [(0.0, false), (0.0, false)]);
    assert_eq!(run(1, &plain, "N1"), [(30.0, false), (30.0, false)]);
    // A slip at one contributing station: new lock on that satellite only.
    let slip_b = |st: &str| {
        let mut x = sig(0.1);
        x.slip = st == "B";
        vec![(s1, x), (s2, sig(0.2))]
    };
    assert_eq!(run(2, &slip_b, "N1"), [(0.0, true), (60.0, false)]);
    // Change of network while both are leveled: the level is common, no slip.
    assert_eq!(run(3, &plain, "N2"), [(30.0, false), (90.0, false)]);
    // Unleveled (network-fixed) corrections: a new N̂ at a station without a
    // slip flag is a level change — new lock.
    let fixed = |n: i64| {
        move |st: &str| {
            let mut x = sig(0.1);
            x.level = LevelStatus::NetworkFixed;
            x.n = if st == "C" { n } else { 0 };
            vec![(s1, x), (s2, sig(0.2))]
        }
    };
    assert_eq!(run(4, &fixed(0), "N2"), [(0.0, true), (120.0, false)]);
    assert_eq!(run(5, &fixed(0), "N2"), [(30.0, false), (150.0, false)]);
    assert_eq!(run(6, &fixed(3), "N2"), [(0.0, true), (180.0, false)]);
    // Unleveled corrections across a network change: new lock.
    assert_eq!(run(7, &fixed(3), "N1"), [(0.0, true), (210.0, false)]);
    // A gap longer than max_gap_s (60 s): new lock.
    assert_eq!(run(10, &plain, "N1"), [(0.0, true), (0.0, true)]);
}

#[test]
fn signals_worse_than_the_served_level_are_left_out() {
    let v = point(0.0, 0.0, 200.0);
    let (store, sats) = store(v, 2);
    let mut float = sig(0.1);
    float.level = LevelStatus::Float;
    let sigs = vec![(sats[0], sig(0.1)), (sats[1], float)];
    let snap = snapshot(t0(), &store, &[("A", v, sigs)], &[("N", "A", &[])]);
    let mut vrs = VrsGenerator::new(
        v,
        VrsOptions {
            max_level: LevelStatus::NetworkFixed,
            ..opts()
        },
    );
    let e = vrs.epoch(&snap, "N", v, &store).expect("vrs");
    let served: Vec<Sat> = e.sats.iter().map(|s| s.sat).collect();
    assert_eq!(served, vec![sats[0]]);
}

#[test]
fn a_whole_cycle_jump_common_to_a_band_is_absorbed_and_a_single_one_is_not() {
    let a_pos = point(0.0, 0.0, 100.0);
    let b_pos = point(40.0, 0.0, 300.0);
    let v = point(20.0, 5.0, 150.0);
    let (store, sats) = store(v, 5);
    let lam = wavelength_m(System::Gps, L1, None).expect("L1");
    let mut vrs = VrsGenerator::new(v, opts());
    let nets: &[(&str, &str, &[&str])] = &[("N1", "A", &["B"]), ("N2", "B", &["A"])];
    // Phase corrections per satellite, plus whole cycles per epoch.
    let mut run_in =
        |k: u32, extra: &dyn Fn(usize) -> f64, net: &str, nets: &[(&str, &str, &[&str])]| {
            let t = t0().add_s(f64::from(k)); // 1 Hz: the troposphere at the user barely moves
            let sigs: Vec<(Sat, Sig)> = sats
                .iter()
                .enumerate()
                .map(|(i, s)| (*s, sig(0.01 * i as f64 + lam * extra(i))))
                .collect();
            let stations = [("A", a_pos, sigs.clone()), ("B", b_pos, sigs)];
            let snap = snapshot(t, &store, &stations, nets);
            let e = vrs.epoch(&snap, net, v, &store).expect("vrs");
            // Phase minus the geometric part, cycles (what a rover differences).
            sats.iter()
                .map(|s| {
                    let o = l1(&e, *s);
                    let g = geometry(store.select(*s, t).expect("eph"), v, t).expect("geometry");
                    let clock = SPEED_OF_LIGHT_M_S * g.state.clock_bias_s;
                    (
                        o.phase_cycles.expect("phase") - (g.range_m - clock) / lam,
                        o.loss_of_lock,
                    )
                })
                .collect::<Vec<_>>()
        };
    let mut run = |k: u32, extra: &dyn Fn(usize) -> f64, net: &str| run_in(k, extra, net, nets);
    let before = run(0, &|_| 0.0, "N1");
    // Every satellite 3 cycles up at a network change: one integer common to
    // the band, taken into the virtual ambiguity — no jump, no slip.
    let after = run(1, &|_| 3.0, "N2");
    for (b, a) in before.iter().zip(&after) {
        assert!(
            (a.0 - b.0).abs() < 0.05,
            "served phase moved {} cycles",
            a.0 - b.0
        );
        assert!(!a.1, "loss of lock at a common jump");
    }
    // One satellite 2 cycles more: its own jump, not absorbed.
    let single = run(2, &|i| if i == 0 { 5.0 } else { 3.0 }, "N2");
    assert!((single[0].0 - after[0].0 - 2.0).abs() < 0.05);
    for (s, a) in single[1..].iter().zip(&after[1..]) {
        assert!((s.0 - a.0).abs() < 0.05);
    }
    // A common jump of 0.37 cycle within one network: not whole cycles, not
    // taken (it is what the corrections say).
    let same = run(3, &|i| if i == 0 { 5.37 } else { 3.37 }, "N2");
    for (s, b) in same.iter().zip(&single) {
        assert!((s.0 - b.0 - 0.37).abs() < 0.05, "moved {}", s.0 - b.0);
    }
    // The same 0.37-cycle step at a change of network, in both networks
    // alike: what the corrections say, not taken either.
    let back = run(4, &|i| if i == 0 { 5.74 } else { 3.74 }, "N1");
    for (s, b) in back.iter().zip(&same) {
        assert!(
            (s.0 - b.0 - 0.37).abs() < 0.05,
            "moved {} at a network change",
            s.0 - b.0
        );
        assert!(!s.1);
    }
    // A change of network whose previous network is no longer there: the
    // common step against the prediction is taken, the phase continues.
    let n2_only: &[(&str, &str, &[&str])] = &[("N2", "B", &["A"])];
    let gone = run_in(5, &|i| if i == 0 { 6.11 } else { 4.11 }, "N2", n2_only);
    for (s, b) in gone.iter().zip(&back) {
        assert!(
            (s.0 - b.0).abs() < 0.05,
            "moved {} at a change from a network that is gone",
            s.0 - b.0
        );
        assert!(!s.1);
    }
}

#[test]
fn at_a_network_change_the_step_between_the_networks_at_that_epoch_is_taken_whatever_the_prediction(
) {
    let a_pos = point(0.0, 0.0, 100.0);
    let b_pos = point(40.0, 0.0, 300.0);
    let v = point(20.0, 5.0, 150.0);
    let (store, sats) = store(v, 6);
    let lam = wavelength_m(System::Gps, L1, None).expect("L1");
    let nets: &[(&str, &str, &[&str])] = &[("N1", "A", &["B"]), ("N2", "B", &["A"])];
    // Epochs 30 s apart whose phases wander by up to ±0.45 cycle per
    // satellite (what the rate does not predict, like the ionosphere over
    // 30 s); N2 carries every signal of both stations one cycle from N1's
    // level (a per-network constant common to the band).
    let snap_at = |k: u32| {
        let t = t0().add_s(30.0 * f64::from(k));
        let sigs: Vec<(Sat, Sig)> = sats
            .iter()
            .enumerate()
            .map(|(i, s)| {
                let wander = 0.45 * lam * (i as f64 * 1.7 + f64::from(k) * 2.3).sin();
                (*s, sig(0.01 * i as f64 + wander))
            })
            .collect();
        let stations = [("A", a_pos, sigs.clone()), ("B", b_pos, sigs)];
        let mut snap = snapshot(t, &store, &stations, nets);
        let n2 = snap.networks.get_mut("N2").expect("N2");
        for st in ["A", "B"] {
            let level = SignalLevel {
                shift_cycles: 1,
                level: LevelStatus::Leveled,
                slip: false,
                lock_s: 600.0,
            };
            n2.levels.insert(
                st.to_string(),
                sats.iter().map(|s| ((*s, L1), level)).collect(),
            );
        }
        (t, snap)
    };
    // Served phase minus the geometric part (cycles) and loss of lock.
    let served = |g: &mut VrsGenerator, k: u32, net: &str| {
        let (t, snap) = snap_at(k);
        let e = g.epoch(&snap, net, v, &store).expect("vrs");
        sats.iter()
            .map(|s| {
                let o = l1(&e, *s);
                let geo = geometry(store.select(*s, t).expect("eph"), v, t).expect("geometry");
                let clock = SPEED_OF_LIGHT_M_S * geo.state.clock_bias_s;
                (
                    o.phase_cycles.expect("phase") - (geo.range_m - clock) / lam,
                    o.loss_of_lock,
                )
            })
            .collect::<Vec<_>>()
    };
    // One rover changes from N1 to N2 at epoch 2, the other stays on N1:
    // their virtual phases stay the same, epoch by epoch.
    let mut switching = VrsGenerator::new(v, opts());
    let mut staying = VrsGenerator::new(v, opts());
    for k in 0..5 {
        let net = if k < 2 { "N1" } else { "N2" };
        let a = served(&mut switching, k, net);
        let b = served(&mut staying, k, "N1");
        for (i, ((x, lost), (y, _))) in a.iter().zip(&b).enumerate() {
            assert!(
                (x - y).abs() < 1e-6,
                "epoch {k}, satellite {i}: the rover that changed network is {} cycles off",
                x - y
            );
            assert!(!lost, "epoch {k}, satellite {i}: loss of lock");
        }
    }
}
