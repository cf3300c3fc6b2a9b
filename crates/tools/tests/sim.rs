//! `cnrtk sim`: the layouts have the shape the paper describes, the same
//! seed gives the same bytes, the truth file rebuilds every simulated code
//! and phase (with the geometry recomputed independently from the navigation
//! file), and the RTCM output decodes — with our `cnrtk dump` and with
//! RTKLIB `convbin` — to the observations of the RINEX files.

use cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
use cnrtk_gnss::coord::{geodetic_to_ecef, norm, sub};
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, Sat, SignalCode};
use cnrtk_tools::rinex::nav::read_nav;
use cnrtk_tools::rinex::obs::read_obs;
use cnrtk_tools::sim::layout::{korea70, metro2, Layout};
use cnrtk_tools::sim::{simulate, SimOptions, SimSummary};
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};

mod sim_support;
use sim_support::*;

fn run_sim(
    layout: Layout,
    seed: u64,
    dir: &Path,
    duration_s: f64,
    slips: f64,
    gaps: f64,
) -> SimSummary {
    let mut o = SimOptions::new(layout, seed, dir.to_path_buf());
    o.duration_s = duration_s;
    o.slip_rate_per_h = slips;
    o.gap_rate_per_h = gaps;
    o.scenario_out = Some(dir.join("scenario.toml"));
    simulate(&o).expect("simulation runs")
}

#[test]
fn korea70_has_70_triangles_of_50_to_70_km_and_at_most_six_per_station() {
    let l = korea70();
    l.validate().expect("valid layout");
    assert_eq!(l.networks.len(), 70);
    let mut per_station: BTreeMap<&str, usize> = BTreeMap::new();
    let (mut shortest, mut longest) = (f64::MAX, 0.0f64);
    for n in &l.networks {
        let ids: Vec<&str> = n.stations().collect();
        assert_eq!(ids.len(), 3, "{} is a triangle", n.id);
        // Master by rule: the lowest-numbered vertex.
        let min_rtcm = ids
            .iter()
            .map(|id| l.station(id).expect("known").rtcm_id)
            .min();
        assert_eq!(
            Some(l.station(&n.master).expect("master").rtcm_id),
            min_rtcm
        );
        for (i, a) in ids.iter().enumerate() {
            *per_station.entry(a).or_default() += 1;
            let b = ids[(i + 1) % 3];
            let d = norm(sub(
                l.station(a).expect("a").pos_ecef_m(),
                l.station(b).expect("b").pos_ecef_m(),
            ));
            shortest = shortest.min(d);
            longest = longest.max(d);
        }
    }
    assert!(
        shortest >= 50_000.0 && longest <= 70_000.0,
        "sides {shortest:.0}..{longest:.0} m"
    );
    assert!(per_station.values().all(|&n| n <= 6));
    assert!(
        per_station.values().any(|&n| n == 6),
        "interior stations are shared by six triangles"
    );
    // Over South Korea.
    for s in &l.stations {
        let (lat, lon) = (s.pos.lat_rad.to_degrees(), s.pos.lon_rad.to_degrees());
        assert!(
            (33.5..39.0).contains(&lat) && (125.5..130.5).contains(&lon),
            "{} at {lat},{lon}",
            s.id
        );
    }
    // The user sits on an edge shared by two networks.
    let u = &l.users[0];
    let near = cnrtk_tools::sim::scenario_out::networks_by_distance(&l, u);
    let (a, b) = (
        l.networks.iter().find(|n| n.id == near[0]).expect("n0"),
        l.networks.iter().find(|n| n.id == near[1]).expect("n1"),
    );
    let shared = a
        .stations()
        .filter(|s| b.stations().any(|t| t == *s))
        .count();
    assert_eq!(shared, 2);
}

#[test]
fn same_seed_gives_identical_files_and_another_seed_different_ones() {
    let (d1, d2, d3) = (
        temp_dir("sim", "seed-a"),
        temp_dir("sim", "seed-b"),
        temp_dir("sim", "seed-c"),
    );
    run_sim(metro2(), 7, &d1, 60.0, 30.0, 30.0);
    run_sim(metro2(), 7, &d2, 60.0, 30.0, 30.0);
    run_sim(metro2(), 8, &d3, 60.0, 30.0, 30.0);
    let mut names: Vec<String> = std::fs::read_dir(&d1)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    for want in [
        "A.obs",
        "A.rtcm3",
        "U1.rtcm3",
        "V1.obs",
        "V1_track.csv",
        "V1.nmea",
        "truth.csv",
        "scenario.toml",
    ] {
        assert!(
            names.iter().any(|n| n == want),
            "{want} missing from {names:?}"
        );
    }
    for n in &names {
        let a = std::fs::read(d1.join(n)).expect("a");
        let b = std::fs::read(d2.join(n)).expect("b");
        assert!(a == b, "{n} differs between two runs with the same seed");
    }
    for n in ["truth.csv", "A.obs", "A.rtcm3", "D.rtcm3"] {
        let a = std::fs::read(d1.join(n)).expect("a");
        let c = std::fs::read(d3.join(n)).expect("c");
        assert!(a != c, "{n} is the same for seeds 7 and 8");
    }
    for d in [d1, d2, d3] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn truth_components_rebuild_every_rinex_code_and_phase() {
    let dir = temp_dir("sim", "truth");
    let summary = run_sim(metro2(), 11, &dir, 300.0, 30.0, 30.0);
    assert!(summary.slips > 0 && summary.gap_epochs > 0, "{summary:?}");
    let nav = read_nav(&dir.join("brdc0770.10n.gz")).expect("nav copy");
    let store = nav.store();
    let receivers: BTreeMap<String, [f64; 3]> = read_csv(&dir.join("receivers.csv"))
        .iter()
        .map(|r| (r["id"].clone(), [f(r, "x_m"), f(r, "y_m"), f(r, "z_m")]))
        .collect();
    let truth = read_csv(&dir.join("truth.csv"));
    assert_eq!(truth.len() as u64, summary.observations);
    let mut rinex = BTreeMap::new();
    for id in ["A", "B", "C", "D", "U1", "V1"] {
        rinex.insert(
            id.to_string(),
            obs_index_lli(
                &read_obs(&dir.join(format!("{id}.obs")))
                    .expect("rinex")
                    .epochs,
            ),
        );
    }
    let track: BTreeMap<i64, [f64; 3]> = read_csv(&dir.join("V1_track.csv"))
        .iter()
        .map(|r| {
            (
                secs(GpsTime::new(f(r, "gps_week") as i32, f(r, "tow_s"))),
                [f(r, "x_m"), f(r, "y_m"), f(r, "z_m")],
            )
        })
        .collect();
    let mut last_n: BTreeMap<(String, String, String), (f64, i64)> = BTreeMap::new();
    let (mut worst_phase, mut worst_code, mut worst_range) = (0.0f64, 0.0f64, 0.0f64);
    let mut slips_seen = 0;
    for r in &truth {
        let id = &r["receiver"];
        let t_s = secs(GpsTime::new(f(r, "gps_week") as i32, f(r, "tow_s")));
        let sat: Sat = r["sat"].parse().expect("sat");
        let code: SignalCode = r["signal"].parse().expect("signal");
        let lambda = f(r, "wavelength_m");
        let common = f(r, "range_m") + f(r, "rcv_clock_m") - f(r, "sat_clock_m") + f(r, "orbit_m")
            - f(r, "sat_clock_error_m")
            + f(r, "tropo_m");
        let n = f(r, "ambiguity_cycles");
        assert_eq!(n, n.round(), "integer ambiguity");
        let phase = (common - f(r, "iono_m") + f(r, "phase_multipath_m") + f(r, "phase_noise_m"))
            / lambda
            + n;
        let code_m = common + f(r, "iono_m") + f(r, "code_multipath_m") + f(r, "code_noise_m");
        let (p, l, lli) = rinex[id]
            .get(&(t_s, sat, code))
            .copied()
            .unwrap_or_else(|| panic!("{id} {sat} {code} at {t_s} not in RINEX"));
        worst_phase = worst_phase.max((phase - l).abs());
        worst_code = worst_code.max((code_m - p).abs());
        // The ambiguity only changes at a flagged slip (or a new arc after a gap in tracking).
        let slip = r["slip"] == "1";
        assert_eq!(slip, lli, "LLI of {id} {sat} {code} at {t_s}");
        let key = (id.clone(), r["sat"].clone(), r["signal"].clone());
        if let Some((prev_n, prev_t)) = last_n.get(&key) {
            if *prev_n != n && t_s - prev_t <= 60 {
                assert!(slip, "{key:?} changed ambiguity at {t_s} without a slip");
            }
        }
        if slip {
            slips_seen += 1;
        }
        last_n.insert(key, (n, t_s));
        // Geometry recomputed from the navigation file at the true reception time.
        let pos = if id == "V1" {
            track[&t_s]
        } else {
            receivers[id.as_str()]
        };
        let t = GpsTime::new(f(r, "gps_week") as i32, f(r, "tow_s"));
        let t_true = t.add_s(-f(r, "rcv_clock_m") / SPEED_OF_LIGHT_M_S);
        let eph = store.select(sat, t).expect("ephemeris");
        let g = geometry(eph, pos, t_true).expect("geometry");
        worst_range = worst_range.max((g.range_m - f(r, "range_m")).abs());
        assert!((SPEED_OF_LIGHT_M_S * g.state.clock_bias_s - f(r, "sat_clock_m")).abs() < 1e-5);
        assert!((g.elevation_rad.to_degrees() - f(r, "elevation_deg")).abs() < 1e-3);
    }
    assert!(slips_seen > 0);
    // RINEX keeps 3 decimals; the truth columns 6.
    assert!(
        worst_phase < 1e-3,
        "phase rebuilt within {worst_phase} cycles"
    );
    assert!(worst_code < 1e-3, "code rebuilt within {worst_code} m");
    assert!(
        worst_range < 1e-4,
        "range recomputed within {worst_range} m"
    );
    // Every RINEX observation has its truth row.
    let in_rinex: usize = rinex.values().map(BTreeMap::len).sum();
    assert_eq!(in_rinex, truth.len());
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn rtcm_output_decodes_with_cnrtk_dump_to_the_rinex_observations() {
    let dir = temp_dir("sim", "dump");
    run_sim(metro2(), 5, &dir, 120.0, 30.0, 30.0);
    for id in ["A", "D", "U1"] {
        let ours = obs_index(
            &read_obs(&dir.join(format!("{id}.obs")))
                .expect("rinex")
                .epochs,
        );
        let (theirs, types) = dump_obs(&dir.join(format!("{id}.rtcm3")), "2010-03-18", &[1077]);
        assert!(
            types.contains(&1006) && types.contains(&1019) && types.contains(&1077),
            "{types:?}"
        );
        compare(&format!("{id} dump"), &ours, &theirs);
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn convbin_turns_the_rtcm_output_into_the_same_observations() {
    let dir = temp_dir("sim", "convbin");
    run_sim(metro2(), 5, &dir, 120.0, 30.0, 30.0);
    for id in ["B", "C"] {
        let conv = dir.join(format!("{id}_convbin.obs"));
        let status = Command::new("convbin")
            .args([
                "-r",
                "rtcm3",
                "-v",
                "3.04",
                "-tr",
                "2010/03/18",
                "02:00:00",
                "-o",
            ])
            .arg(&conv)
            .arg(dir.join(format!("{id}.rtcm3")))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .expect("RTKLIB convbin must be installed (apt install rtklib)");
        assert!(status.success());
        let theirs = obs_index(&read_obs(&conv).expect("convbin RINEX").epochs);
        let ours = obs_index(
            &read_obs(&dir.join(format!("{id}.obs")))
                .expect("rinex")
                .epochs,
        );
        compare(&format!("{id} convbin"), &ours, &theirs);
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn vehicle_track_and_gga_follow_the_configured_line_at_road_speed() {
    let dir = temp_dir("sim", "vehicle");
    run_sim(metro2(), 2, &dir, 100.0, 0.0, 0.0);
    let v = metro2().vehicles[0].clone();
    let track = read_csv(&dir.join("V1_track.csv"));
    assert_eq!(track.len(), 101);
    let p = |r: &BTreeMap<String, String>| [f(r, "x_m"), f(r, "y_m"), f(r, "z_m")];
    // The track keeps its height and advances 20 m per second along the
    // straight line (on the ellipsoid) from `from` towards `to`.
    let start = geodetic_to_ecef(v.from);
    let end = geodetic_to_ecef(v.to);
    let total = norm(sub(end, start));
    for (k, r) in track.iter().enumerate() {
        let from_start = norm(sub(p(r), start));
        // Positions are at the true reception time (epoch − receiver clock).
        let elapsed_s = (f(r, "true_tow_s") - f(&track[0], "tow_s")).max(0.0);
        assert!((f(r, "tow_s") - f(r, "true_tow_s")).abs() <= 0.5e-3 + 1e-9);
        let to_end = norm(sub(end, p(r)));
        assert!(
            (from_start - 20.0 * elapsed_s).abs() < 1e-3,
            "epoch {k}: {from_start} m from the start"
        );
        assert!(
            (from_start + to_end - total).abs() < 0.01,
            "epoch {k}: off the line"
        );
        assert!((f(r, "height_m") - 60.0).abs() < 1e-3);
        assert!(k == 0 || (f(r, "speed_m_s") - 20.0).abs() < 1e-9);
    }
    let nmea = std::fs::read_to_string(dir.join("V1.nmea")).expect("nmea");
    let ggas: Vec<_> = nmea
        .lines()
        .map(|l| cnrtk_proto::gga::Gga::parse(l.as_bytes()).expect("valid GGA"))
        .collect();
    assert_eq!(ggas.len(), track.len());
    for (g, r) in ggas.iter().zip(&track) {
        let pos = g.position().expect("position");
        assert!((pos.lat_rad.to_degrees() - f(r, "lat_deg")).abs() < 1e-6);
        assert!((pos.lon_rad.to_degrees() - f(r, "lon_deg")).abs() < 1e-6);
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn scenario_file_is_read_by_the_scenario_parser() {
    let dir = temp_dir("sim", "scenario");
    run_sim(metro2(), 1, &dir, 30.0, 0.0, 0.0);
    let sc = cnrtk_tools::scenario::load(&dir.join("scenario.toml")).expect("scenario loads");
    assert_eq!(sc.networks.len(), 2);
    assert_eq!(sc.stations.len(), 5);
    let user = sc.user.clone().expect("user");
    assert_eq!(user.station, "U1");
    let sw = user.switch.expect("switch");
    assert_ne!(sw.from, sw.to);
    assert!(sc.in_window(sw.at));
    assert_eq!(sc.station("D").map(|s| s.station_id), Some(4));
    let _ = std::fs::remove_dir_all(dir);
}
