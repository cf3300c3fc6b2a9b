//! User-correction interpolation (DESIGN §2.3, paper eqs. 4–5) on
//! synthetic fields whose value at the user is known: linear fields,
//! station values, sliver and collinear geometry, troposphere
//! remove/restore across heights, late stations.

use cnrtk_engine::interp::{
    interpolate_with, station_weights, InterpOptions, InterpolationMethod, WeightKind,
};
use cnrtk_engine::snapshot::{
    LevelStatus, NetworkSnapshot, SignalSnapshot, Snapshot, StationSnapshot,
};
use cnrtk_engine::EngineError;
use cnrtk_gnss::atmosphere::{fractional_day_of_year, tropo_slant_m};
use cnrtk_gnss::coord::{ecef_to_enu, ecef_to_geodetic, enu_to_ecef, geodetic_to_ecef, Geodetic};
use cnrtk_gnss::{GpsTime, Sat, SignalCode, System};
use std::collections::{BTreeMap, BTreeSet};

/// A point `e_km` east, `n_km` north of 41.5°N 2°E at ellipsoidal height `h_m`.
fn point(e_km: f64, n_km: f64, h_m: f64) -> [f64; 3] {
    let o = Geodetic::from_degrees(41.5, 2.0, 0.0);
    let o_ecef = geodetic_to_ecef(o);
    let d = enu_to_ecef(o, [e_km * 1e3, n_km * 1e3, 0.0]);
    let p = [o_ecef[0] + d[0], o_ecef[1] + d[1], o_ecef[2] + d[2]];
    let mut g = ecef_to_geodetic(p);
    g.height_m = h_m;
    geodetic_to_ecef(g)
}

/// East/north of `p` in the local frame of `user`, metres.
fn en(user: [f64; 3], p: [f64; 3]) -> [f64; 2] {
    let d = [p[0] - user[0], p[1] - user[1], p[2] - user[2]];
    let e = ecef_to_enu(ecef_to_geodetic(user), d);
    [e[0], e[1]]
}

fn positions(st: &[(&str, [f64; 3])]) -> BTreeMap<String, [f64; 3]> {
    st.iter().map(|(n, p)| (n.to_string(), *p)).collect()
}

fn linear() -> InterpOptions {
    InterpOptions {
        method: InterpolationMethod::Linear,
        ..InterpOptions::default()
    }
}

fn idw() -> InterpOptions {
    InterpOptions {
        method: InterpolationMethod::InverseDistance,
        ..InterpOptions::default()
    }
}

const L1: SignalCode = SignalCode::new('1', 'C');

fn gps(prn: u8) -> Sat {
    Sat::new(System::Gps, prn)
}

fn signal(code_m: f64, phase_m: f64, el_rad: f64, tropo_m: f64) -> SignalSnapshot {
    SignalSnapshot {
        code_m: Some(code_m),
        phase_m: Some(phase_m),
        code_rate_m_s: Some(0.0),
        phase_rate_m_s: Some(0.0),
        wavelength_m: Some(0.190_293_672_798_364_9),
        azimuth_rad: 1.0,
        elevation_rad: el_rad,
        tropo_m,
        ambiguity_cycles: Some(0),
        slip: false,
        lock_s: 300.0,
        level: LevelStatus::Leveled,
        iode: 1,
    }
}

fn t0() -> GpsTime {
    GpsTime::new(1575, 302_400.0)
}

/// A snapshot of one network "N" whose stations carry, for each satellite,
/// `field(sat, station position)` plus the troposphere model at the
/// station's height for elevation `el(sat)`.
fn snapshot(
    stations: &[(&str, [f64; 3])],
    sats: &[Sat],
    field: &dyn Fn(Sat, [f64; 3]) -> f64,
    el: &dyn Fn(Sat) -> f64,
) -> Snapshot {
    let t = t0();
    let doy = fractional_day_of_year(t);
    let mut map = BTreeMap::new();
    for (name, p) in stations {
        let g = ecef_to_geodetic(*p);
        let signals = sats
            .iter()
            .map(|&s| {
                let tropo = tropo_slant_m(g, el(s), doy);
                let v = field(s, *p) + tropo;
                ((s, L1), signal(v + 0.5, v, el(s), tropo))
            })
            .collect();
        map.insert(
            name.to_string(),
            StationSnapshot {
                time: t,
                pos_ecef_m: *p,
                signals,
            },
        );
    }
    let mut networks = BTreeMap::new();
    networks.insert(
        "N".to_string(),
        NetworkSnapshot {
            master: stations[0].0.to_string(),
            auxiliaries: stations[1..].iter().map(|s| s.0.to_string()).collect(),
            leveled: true,
            withheld: BTreeSet::new(),
            levels: BTreeMap::new(),
        },
    );
    Snapshot {
        time: t,
        stations: map,
        networks,
    }
}

fn sum(w: &BTreeMap<String, f64>) -> f64 {
    w.values().sum()
}

#[test]
fn barycentric_weights_are_exact_for_a_linear_field() {
    let st = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(60.0, 10.0, 300.0)),
        ("C", point(20.0, 55.0, 600.0)),
    ];
    for user in [
        point(25.0, 20.0, 50.0),
        point(5.0, 3.0, 0.0),
        point(40.0, 30.0, 900.0),
    ] {
        let w = station_weights(user, &positions(&st), &linear());
        assert_eq!(w.kind, WeightKind::Plane);
        assert!(!w.fell_back);
        assert!((sum(&w.by_station) - 1.0).abs() < 1e-12);
        // Reproduce the user's own coordinates (both components of the plane).
        for axis in 0..2 {
            let v: f64 = st
                .iter()
                .map(|(n, p)| w.by_station[*n] * en(user, *p)[axis])
                .sum();
            assert!(v.abs() < 1e-6, "axis {axis}: {v} m");
        }
        // A field 0.7 m + 3 cm/km east − 5 cm/km north, through eq. 4.
        let field = |_: Sat, p: [f64; 3]| {
            let q = en(user, p);
            0.7 + 3e-5 * q[0] - 5e-5 * q[1]
        };
        let snap = snapshot(&st, &[gps(3)], &field, &|_| 0.6);
        let opts = InterpOptions {
            tropo_restore: false,
            ..linear()
        };
        let u = interpolate_with(&snap, "N", user, &|_, _| Some(0.6), &opts).expect("interp");
        let c = &u.corrections[0];
        // Without tropo restore the interpolation is the weighted sum of
        // what the stations hold (eq. 4 with weights summing to one).
        let held: f64 = st
            .iter()
            .map(|(n, _)| {
                w.by_station[*n]
                    * snap.stations[*n].signals[&(gps(3), L1)]
                        .phase_m
                        .expect("phase")
            })
            .sum();
        assert!((c.phase_m.expect("phase") - held).abs() < 1e-9);
        // With restore, the tropo goes and comes back: the field itself at u.
        let u = interpolate_with(&snap, "N", user, &|_, _| Some(0.6), &linear()).expect("interp");
        let c = &u.corrections[0];
        let doy = fractional_day_of_year(t0());
        let expected = 0.7 + tropo_slant_m(ecef_to_geodetic(user), 0.6, doy);
        assert!(
            (c.phase_m.expect("phase") - expected).abs() < 1e-6,
            "phase {} vs {}",
            c.phase_m.expect("phase"),
            expected
        );
        assert!((c.code_m.expect("code") - expected - 0.5).abs() < 1e-6);
    }
}

#[test]
fn a_user_at_a_station_gets_that_station_exactly_with_both_methods() {
    let st = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(60.0, 10.0, 300.0)),
        ("C", point(20.0, 55.0, 600.0)),
    ];
    let field = |s: Sat, p: [f64; 3]| f64::from(s.prn) * 0.01 + p[0] * 1e-7;
    let snap = snapshot(&st, &[gps(3), gps(9)], &field, &|s| {
        0.2 + 0.05 * f64::from(s.prn)
    });
    for opts in [linear(), idw()] {
        for (name, p) in &st {
            let w = station_weights(*p, &positions(&st), &opts);
            assert_eq!(w.kind, WeightKind::AtStation);
            assert_eq!(w.by_station[*name], 1.0);
            assert!((sum(&w.by_station) - 1.0).abs() < 1e-15);
            let u = interpolate_with(
                &snap,
                "N",
                *p,
                &|s, _| Some(0.2 + 0.05 * f64::from(s.prn)),
                &opts,
            )
            .expect("interp");
            assert_eq!(u.corrections.len(), 2);
            for c in &u.corrections {
                let own = &snap.stations[*name].signals[&(c.sat, c.signal)];
                assert!((c.phase_m.expect("phase") - own.phase_m.expect("phase")).abs() < 1e-12);
                assert!((c.code_m.expect("code") - own.code_m.expect("code")).abs() < 1e-12);
            }
        }
    }
}

#[test]
fn inverse_distance_weights_follow_eq5_and_sum_to_one() {
    let st = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(60.0, 10.0, 300.0)),
        ("C", point(20.0, 55.0, 600.0)),
        ("D", point(-30.0, 40.0, 10.0)),
    ];
    let user = point(10.0, 12.0, 50.0);
    let w = station_weights(user, &positions(&st), &idw());
    assert_eq!(w.kind, WeightKind::InverseDistance);
    assert!((sum(&w.by_station) - 1.0).abs() < 1e-12);
    let inv: BTreeMap<&str, f64> = st
        .iter()
        .map(|(n, p)| {
            let q = en(user, *p);
            (*n, 1.0 / q[0].hypot(q[1]))
        })
        .collect();
    let total: f64 = inv.values().sum();
    for (n, x) in &inv {
        let wk = w.by_station[*n];
        assert!(wk > 0.0 && wk < 1.0);
        assert!((wk - x / total).abs() < 1e-12, "{n}: {wk} vs {}", x / total);
    }
}

#[test]
fn a_sliver_triangle_falls_back_to_along_line_weights_that_stay_bounded() {
    // Three stations 150 km along a line, the middle one 0.5 km off it
    // (CatNet-like); a user 15 km off the line.
    let st = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(75.0, 0.5, 600.0)),
        ("C", point(150.0, 0.0, 130.0)),
    ];
    let user = point(100.0, 15.0, 50.0);
    let opts = linear();
    // The plain plane solution through this sliver has huge weights.
    let plane = station_weights(
        user,
        &positions(&st),
        &InterpOptions {
            min_spread_ratio: 0.0,
            max_abs_weight: f64::INFINITY,
            ..linear()
        },
    );
    assert_eq!(plane.kind, WeightKind::Plane);
    let plane_max = plane
        .by_station
        .values()
        .fold(0.0f64, |m, w| m.max(w.abs()));
    assert!(
        plane_max > 10.0,
        "plane weights should blow up: {plane_max}"
    );
    let w = station_weights(user, &positions(&st), &opts);
    assert!(
        w.spread_ratio < opts.min_spread_ratio,
        "ratio {}",
        w.spread_ratio
    );
    assert_eq!(w.kind, WeightKind::AlongLine);
    assert!(w.fell_back);
    assert!((sum(&w.by_station) - 1.0).abs() < 1e-12);
    assert!(w
        .by_station
        .values()
        .all(|x| x.abs() <= opts.max_abs_weight));
    // The weighted station positions give the user's foot point on the
    // line: the offset from the user is perpendicular to the line, and the
    // point lies on it (B is 0.5 km off, so within 0.5 km).
    let q: Vec<[f64; 2]> = st.iter().map(|(_, p)| en(user, *p)).collect();
    let foot = st.iter().zip(&q).fold([0.0, 0.0], |f, ((n, _), p)| {
        [
            f[0] + w.by_station[*n] * p[0],
            f[1] + w.by_station[*n] * p[1],
        ]
    });
    let d = [q[2][0] - q[0][0], q[2][1] - q[0][1]];
    let len = d[0].hypot(d[1]);
    let along = (foot[0] * d[0] + foot[1] * d[1]) / len;
    assert!(
        along.abs() < 5.0,
        "foot point {along} m along the line from the user"
    );
    let off = ((foot[0] - q[0][0]) * d[1] - (foot[1] - q[0][1]) * d[0]) / len;
    assert!(off.abs() < 500.0, "foot point {off} m off the line");
    assert!(
        foot[0].hypot(foot[1]) > 14e3,
        "the user is 15 km off the line"
    );
    // Exactly collinear stations: no NaN, same fallback.
    let line = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(75.0, 0.0, 600.0)),
        ("C", point(150.0, 0.0, 130.0)),
    ];
    let w = station_weights(user, &positions(&line), &opts);
    assert_eq!(w.kind, WeightKind::AlongLine);
    assert!(w
        .by_station
        .values()
        .all(|x| x.is_finite() && x.abs() <= 2.0));
}

#[test]
fn along_line_weights_use_the_two_stations_that_bracket_the_user() {
    // CatNet-like: four stations almost on a line, the user between the
    // second and third (as MATA lies between GARR and CREU).
    let st = [
        ("EBRE", point(-130.0, -1.0, 108.0)),
        ("GARR", point(0.0, 0.0, 635.0)),
        ("CREU", point(165.0, 1.5, 133.0)),
        ("X", point(250.0, 0.0, 10.0)),
    ];
    let user = point(55.0, 0.5, 124.0);
    let w = station_weights(user, &positions(&st), &linear());
    assert_eq!(w.kind, WeightKind::AlongLine);
    assert_eq!(w.by_station["EBRE"], 0.0);
    assert_eq!(w.by_station["X"], 0.0);
    // 55 of 165 km from GARR: 2/3 GARR, 1/3 CREU (to the frame's curvature).
    assert!(
        (w.by_station["GARR"] - 2.0 / 3.0).abs() < 0.01,
        "{:?}",
        w.by_station
    );
    assert!((sum(&w.by_station) - 1.0).abs() < 1e-12);
    // Beyond the end: extrapolated from the two end stations, bounded.
    let w = station_weights(point(-160.0, 0.0, 0.0), &positions(&st), &linear());
    assert_eq!(w.kind, WeightKind::AlongLine);
    assert!(w.by_station["EBRE"] > 1.0 && w.by_station["GARR"] < 0.0);
    assert_eq!(w.by_station["CREU"], 0.0);
}

#[test]
fn a_user_far_outside_the_network_gets_inverse_distance_weights() {
    let st = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(60.0, 10.0, 300.0)),
        ("C", point(20.0, 55.0, 600.0)),
    ];
    let user = point(400.0, -300.0, 0.0);
    let w = station_weights(user, &positions(&st), &linear());
    assert_eq!(w.kind, WeightKind::InverseDistance);
    assert!(w.fell_back);
    assert!(w.by_station.values().all(|x| (0.0..=1.0).contains(x)));
    assert!((sum(&w.by_station) - 1.0).abs() < 1e-12);
}

#[test]
fn tropo_restore_at_the_users_height_removes_the_height_error() {
    // CatNet heights (108–635 m); a user at 950 m, higher than all, inside
    // the triangle. The network's corrections are a 1 cm/km linear field
    // plus the troposphere at each station; the true value at the user is
    // the field plus the troposphere at the user's height.
    let st = [
        ("A", point(0.0, 0.0, 108.0)),
        ("B", point(60.0, 10.0, 635.0)),
        ("C", point(20.0, 55.0, 133.0)),
    ];
    let user = point(28.0, 22.0, 950.0);
    let field = |_: Sat, p: [f64; 3]| {
        let q = en(user, p);
        0.3 + 1e-5 * (q[0] + q[1])
    };
    let el = |s: Sat| f64::from(s.prn).to_radians() * 2.0; // 10°, 30°, 60°
    let sats = [gps(5), gps(15), gps(30)];
    let snap = snapshot(&st, &sats, &field, &el);
    let doy = fractional_day_of_year(t0());
    let g = ecef_to_geodetic(user);
    let restored =
        interpolate_with(&snap, "N", user, &|s, _| Some(el(s)), &linear()).expect("interp");
    let plain = interpolate_with(
        &snap,
        "N",
        user,
        &|s, _| Some(el(s)),
        &InterpOptions {
            tropo_restore: false,
            ..linear()
        },
    )
    .expect("interp");
    for (r, p) in restored.corrections.iter().zip(&plain.corrections) {
        let truth = 0.3 + tropo_slant_m(g, el(r.sat), doy);
        let err_restored = r.phase_m.expect("phase") - truth;
        let err_plain = p.phase_m.expect("phase") - truth;
        assert!(
            err_restored.abs() < 1e-6,
            "{}: restored error {err_restored} m",
            r.sat.prn
        );
        // Without it, hundreds of metres of height become centimetres to
        // decimetres (more at low elevation).
        assert!(
            err_plain > 0.05,
            "{}: plain error only {err_plain} m",
            p.sat.prn
        );
    }
}

#[test]
fn a_satellite_missing_at_one_station_is_not_served_and_weights_stay_common() {
    let st = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(60.0, 10.0, 300.0)),
        ("C", point(20.0, 55.0, 600.0)),
    ];
    let mut snap = snapshot(&st, &[gps(1), gps(2), gps(3)], &|_, _| 0.1, &|_| 0.7);
    snap.stations
        .get_mut("B")
        .expect("B")
        .signals
        .remove(&(gps(2), L1));
    snap.networks
        .get_mut("N")
        .expect("N")
        .withheld
        .insert(gps(3));
    let u = interpolate_with(
        &snap,
        "N",
        point(20.0, 20.0, 0.0),
        &|_, _| Some(0.7),
        &linear(),
    )
    .expect("interp");
    let served: Vec<u8> = u.corrections.iter().map(|c| c.sat.prn).collect();
    assert_eq!(served, vec![1]);
    assert_eq!(u.weights.by_station.len(), 3);
}

#[test]
fn late_stations_are_extrapolated_up_to_the_age_limit_then_dropped() {
    let st = [
        ("A", point(0.0, 0.0, 100.0)),
        ("B", point(60.0, 10.0, 300.0)),
        ("C", point(20.0, 55.0, 600.0)),
    ];
    let mut snap = snapshot(&st, &[gps(1)], &|_, _| 0.1, &|_| 0.7);
    let user = point(20.0, 20.0, 0.0);
    let opts = InterpOptions {
        tropo_restore: false,
        ..linear()
    };
    let fresh = interpolate_with(&snap, "N", user, &|_, _| Some(0.7), &opts).expect("interp");
    // B is 5 s late, its phase then was 5 s × 2 mm/s lower.
    {
        let b = snap.stations.get_mut("B").expect("B");
        b.time = t0().add_s(-5.0);
        let s = b.signals.get_mut(&(gps(1), L1)).expect("sig");
        s.phase_rate_m_s = Some(0.002);
        *s.phase_m.as_mut().expect("phase") -= 0.010;
    }
    let late = interpolate_with(&snap, "N", user, &|_, _| Some(0.7), &opts).expect("interp");
    assert_eq!(late.weights.by_station.len(), 3);
    let d =
        late.corrections[0].phase_m.expect("phase") - fresh.corrections[0].phase_m.expect("phase");
    assert!(d.abs() < 1e-12, "extrapolated {d}");
    // 30 s late (beyond 10 s): B is left out.
    snap.stations.get_mut("B").expect("B").time = t0().add_s(-30.0);
    let dropped = interpolate_with(&snap, "N", user, &|_, _| Some(0.7), &opts).expect("interp");
    assert_eq!(dropped.weights.by_station.len(), 2);
    assert!(!dropped.weights.by_station.contains_key("B"));
    // A late master cannot be left out.
    snap.stations.get_mut("A").expect("A").time = t0().add_s(-30.0);
    let err = interpolate_with(&snap, "N", user, &|_, _| Some(0.7), &opts);
    assert_eq!(
        err,
        Err(EngineError::StationMissing {
            network: "N".into(),
            station: "A".into()
        })
    );
}
