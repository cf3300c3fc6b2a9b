//! `cnrtk sim` with GPS, Galileo and BeiDou (issue #6): on the real mixed
//! broadcast file of the Hong Kong CORS HKSC (2021-06-10) the simulation
//! writes MSM7 1077/1097/1127 and the ephemerides 1019/1046/1042; the RTCM
//! decodes with our `cnrtk dump` and with RTKLIB `convbin` to the RINEX
//! observations of every system; the truth file rebuilds every Galileo and
//! BeiDou code and phase with integer ambiguities, and the orbits behind the
//! truth ranges are exactly the ephemerides decoded from the RTCM stream
//! (and those RTKLIB decodes); one seed gives byte-identical files; RTKLIB
//! `rnx2rtkp` finds a station by DGPS with Galileo and BeiDou alone. The
//! window 02:29–02:31 GPST spans a Galileo I/NAV batch change (02:30) and the
//! BeiDou switch to the 03:00 ephemeris, so ephemeris changes are covered.

use cnrtk_gnss::constants::SPEED_OF_LIGHT_M_S;
use cnrtk_gnss::ephemeris::Ephemeris;
use cnrtk_gnss::signal::carrier_hz;
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, Sat, SignalCode, System};
use cnrtk_proto::frame::FrameScanner;
use cnrtk_proto::msm::{decode_msm_header, msm_type};
use cnrtk_tools::rinex::nav::read_nav;
use cnrtk_tools::rinex::obs::read_obs;
use cnrtk_tools::sim::layout::metro2;
use cnrtk_tools::sim::{
    choose_systems, simulate, SimError, SimOptions, SimSummary, MULTI_GNSS_NAV, MULTI_GNSS_START,
};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;

mod sim_support;
use sim_support::*;

const START: &str = "2021-06-10T02:29:00";
const DURATION_S: f64 = 120.0;

fn options(seed: u64, dir: &Path, duration_s: f64) -> SimOptions {
    let mut o = SimOptions::new(metro2(), seed, dir.to_path_buf());
    o.nav_path = cnrtk_tools::data::data_file(MULTI_GNSS_NAV);
    o.start = cnrtk_tools::scenario::parse_gpst(START).expect("start");
    o.duration_s = duration_s;
    o.slip_rate_per_h = 30.0;
    o.gap_rate_per_h = 30.0;
    o
}

/// One shared multi-GNSS run (default systems: all three have ephemerides).
fn shared_run() -> &'static (PathBuf, SimSummary) {
    static RUN: OnceLock<(PathBuf, SimSummary)> = OnceLock::new();
    RUN.get_or_init(|| {
        // A fixed place in the target's temporary directory: runs replace,
        // not pile up, their files.
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("sim_gnss_shared");
        let _ = std::fs::remove_dir_all(&dir);
        let summary = simulate(&options(21, &dir, DURATION_S)).expect("simulation runs");
        (dir, summary)
    })
}

fn rinex_of(dir: &Path, id: &str) -> ObsMap {
    obs_index(
        &read_obs(&dir.join(format!("{id}.obs")))
            .expect("rinex")
            .epochs,
    )
}

fn systems_in(m: &ObsMap) -> BTreeMap<System, BTreeSet<Sat>> {
    let mut out: BTreeMap<System, BTreeSet<Sat>> = BTreeMap::new();
    for (_, sat, _) in m.keys() {
        out.entry(sat.system).or_default().insert(*sat);
    }
    out
}

/// `cnrtk dump` of a multi-GNSS file: the MSM7 of all three systems.
fn dump_obs_gnss(path: &Path) -> (ObsMap, BTreeSet<u64>) {
    dump_obs(path, "2021-06-10", &[1077, 1097, 1127])
}

fn convbin(dir: &Path, id: &str) -> (PathBuf, PathBuf) {
    let obs = dir.join(format!("{id}_convbin.obs"));
    let nav = dir.join(format!("{id}_convbin.nav"));
    let status = Command::new("convbin")
        .args([
            "-r",
            "rtcm3",
            "-v",
            "3.04",
            "-tr",
            "2021/06/10",
            "02:29:00",
            "-o",
        ])
        .arg(&obs)
        .arg("-n")
        .arg(&nav)
        .arg(dir.join(format!("{id}.rtcm3")))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("RTKLIB convbin must be installed (apt install rtklib)");
    assert!(status.success(), "convbin {id}");
    (obs, nav)
}

/// The ephemeris in force for each (GPS second, satellite) of a station's
/// RTCM stream: the latest one decoded (with `cnrtk_proto::navmsg`) before
/// that epoch's MSM; also checks DF393 (set on all but an epoch's last MSM)
/// and returns the MSM types seen.
fn broadcast_in_force(path: &Path) -> (BTreeMap<(i64, Sat), Ephemeris>, BTreeSet<u16>) {
    let near = cnrtk_tools::scenario::parse_gpst(START).expect("start");
    let mut sc = FrameScanner::new();
    sc.push(&std::fs::read(path).expect("rtcm"));
    let mut current: BTreeMap<Sat, Ephemeris> = BTreeMap::new();
    let mut in_force = BTreeMap::new();
    let mut msm_types = BTreeSet::new();
    let mut epoch_open: Option<i64> = None;
    while let Some(fr) = sc.next_frame() {
        if [1019, 1042, 1046, 1045].contains(&fr.msg_type) {
            let eph = cnrtk_proto::navmsg::decode(fr.msg_type, &fr.payload, near).expect("eph");
            current.insert(eph.sat(), eph);
            continue;
        }
        let Some((system, _)) = msm_type(fr.msg_type) else {
            continue;
        };
        msm_types.insert(fr.msg_type);
        let (h, _) = decode_msm_header(&fr.payload).expect("msm header");
        let sow = h.system_time_s() + if system == System::BeiDou { 14.0 } else { 0.0 };
        // Same week throughout the window (Thursday).
        let t = secs(GpsTime::new(near.week(), sow));
        if let Some(open) = epoch_open {
            assert_eq!(open, t, "an MSM of a new epoch after DF393 = 1");
        }
        epoch_open = h.multiple_message.then_some(t);
        for &id in &h.sat_ids {
            let sat = cnrtk_proto::msm::msm_sat(system, id).expect("sat");
            let eph = current
                .get(&sat)
                .unwrap_or_else(|| panic!("{sat} observed before its ephemeris"));
            in_force.insert((t, sat), eph.clone());
        }
    }
    assert!(epoch_open.is_none(), "last MSM has DF393 set");
    (in_force, msm_types)
}

#[test]
fn default_systems_are_those_with_ephemerides_and_catnet_stays_gps_only() {
    let dir = temp_dir("simgnss", "systems");
    let catnet = SimOptions::new(metro2(), 1, dir.clone());
    let store = read_nav(&catnet.nav_path).expect("catnet nav").store();
    assert_eq!(
        choose_systems(&catnet, &store).expect("gps"),
        vec![System::Gps]
    );
    let mut asked = catnet.clone();
    asked.systems = Some(vec![System::Gps, System::Galileo]);
    assert!(matches!(
        choose_systems(&asked, &store),
        Err(SimError::NoEphemeris {
            system: System::Galileo,
            ..
        })
    ));
    asked.systems = Some(vec![System::Glonass]);
    assert!(matches!(
        choose_systems(&asked, &store),
        Err(SimError::UnsupportedSystem { .. })
    ));
    let hk = options(1, &dir, 0.0);
    let hk_store = read_nav(&hk.nav_path).expect("hksc nav").store();
    assert_eq!(
        choose_systems(&hk, &hk_store).expect("all"),
        vec![System::Gps, System::Galileo, System::BeiDou]
    );
    // The documented multi-GNSS start also has all three.
    let mut doc = hk.clone();
    doc.start = cnrtk_tools::scenario::parse_gpst(MULTI_GNSS_START).expect("start");
    assert_eq!(choose_systems(&doc, &hk_store).expect("all").len(), 3);
    // Asking for BeiDou alone simulates BeiDou alone.
    let mut only_c = options(1, &dir, 5.0);
    only_c.systems = Some(vec![System::BeiDou]);
    simulate(&only_c).expect("runs");
    let sys = systems_in(&rinex_of(&dir, "A"));
    assert_eq!(
        sys.keys().copied().collect::<Vec<_>>(),
        vec![System::BeiDou]
    );
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn multi_gnss_rtcm_decodes_with_cnrtk_dump_to_the_rinex_observations() {
    let (dir, _) = shared_run();
    for id in ["A", "U1"] {
        let ours = rinex_of(dir, id);
        let sys = systems_in(&ours);
        assert!(
            sys.get(&System::Galileo).map_or(0, BTreeSet::len) >= 4
                && sys.get(&System::BeiDou).map_or(0, BTreeSet::len) >= 8
                && sys.get(&System::Gps).map_or(0, BTreeSet::len) >= 6,
            "{id}: {sys:?}"
        );
        let (theirs, types) = dump_obs_gnss(&dir.join(format!("{id}.rtcm3")));
        for want in [1006, 1019, 1042, 1046, 1077, 1097, 1127] {
            assert!(types.contains(&want), "{id}: {want} missing from {types:?}");
        }
        compare(&format!("{id} dump"), &ours, &theirs);
    }
}

#[test]
fn convbin_gives_the_galileo_and_beidou_observations_and_ephemerides() {
    let (dir, _) = shared_run();
    for id in ["B", "D"] {
        let (obs, nav) = convbin(dir, id);
        let theirs = obs_index(&read_obs(&obs).expect("convbin RINEX").epochs);
        let sys = systems_in(&theirs);
        assert!(
            sys.contains_key(&System::Galileo) && sys.contains_key(&System::BeiDou),
            "{id}: {sys:?}"
        );
        compare(&format!("{id} convbin"), &rinex_of(dir, id), &theirs);
        // RTKLIB's decoding of our 1046/1042 gives the orbits we simulated
        // from: compare with the ephemerides in force in our stream.
        let rtk_store = read_nav(&nav).expect("convbin nav").store();
        let (in_force, _) = broadcast_in_force(&dir.join(format!("{id}.rtcm3")));
        let mut checked = BTreeSet::new();
        let mut worst = 0.0f64;
        for ((t_s, sat), eph) in &in_force {
            if sat.system == System::Gps {
                continue;
            }
            let t = GpsTime::new(2161, (*t_s - 2161 * 604_800) as f64);
            // RTKLIB's nav file holds every ephemeris it decoded; pick ours
            // by issue of data and reference time.
            let Some(rtk) = rtk_store.iter().find(|e| {
                e.sat() == *sat && e.iode() == eph.iode() && e.toe().diff_s(eph.toe()).abs() < 1.0
            }) else {
                panic!("{sat} iode {} not in convbin's nav", eph.iode());
            };
            let (a, b) = (eph.state(t), rtk.state(t));
            let d = (0..3)
                .map(|i| (a.pos_ecef_m[i] - b.pos_ecef_m[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            worst = worst.max(d);
            worst = worst.max(SPEED_OF_LIGHT_M_S * (a.clock_bias_s - b.clock_bias_s).abs());
            checked.insert(sat.system);
        }
        assert_eq!(checked.len(), 2, "{id}: E and C ephemerides compared");
        // RINEX nav prints 12 significant digits.
        assert!(worst < 1e-3, "{id}: RTKLIB's orbits within {worst} m");
    }
}

#[test]
fn truth_rebuilds_galileo_and_beidou_phases_from_integer_ambiguities_and_decoded_orbits() {
    let (dir, summary) = shared_run();
    assert!(summary.slips > 0 && summary.gap_epochs > 0, "{summary:?}");
    let truth = read_csv(&dir.join("truth.csv"));
    assert_eq!(truth.len() as u64, summary.observations);
    // Exact positions (receivers.csv rounds to 0.1 mm).
    let layout = metro2();
    let receivers: BTreeMap<String, [f64; 3]> = layout
        .stations
        .iter()
        .chain(&layout.users)
        .map(|s| (s.id.clone(), s.pos_ecef_m()))
        .collect();
    let mut rinex = BTreeMap::new();
    let mut broadcast = BTreeMap::new();
    for id in ["A", "B", "C", "D", "U1"] {
        rinex.insert(id.to_string(), rinex_of(dir, id));
        broadcast.insert(
            id.to_string(),
            broadcast_in_force(&dir.join(format!("{id}.rtcm3"))).0,
        );
    }
    // Ephemeris changes inside the window, so switching is exercised.
    let mut issues: BTreeMap<Sat, BTreeSet<u32>> = BTreeMap::new();
    for ((_, sat), eph) in &broadcast["A"] {
        issues.entry(*sat).or_default().insert(eph.iode());
    }
    for system in [System::Galileo, System::BeiDou] {
        assert!(
            issues
                .iter()
                .any(|(s, i)| s.system == system && i.len() >= 2),
            "no {system:?} ephemeris change in the window: {issues:?}"
        );
    }
    let (mut worst_col, mut worst_rinex, mut worst_range, mut worst_iono) =
        (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut worst_range_at = String::new();
    let mut worst_gps_range = 0.0f64;
    let mut per_system: BTreeMap<char, usize> = BTreeMap::new();
    let mut slips: BTreeMap<char, usize> = BTreeMap::new();
    let mut first_iono: BTreeMap<(String, String, i64), (f64, f64)> = BTreeMap::new();
    for r in &truth {
        let id = &r["receiver"];
        let sat: Sat = r["sat"].parse().expect("sat");
        let code: SignalCode = r["signal"].parse().expect("signal");
        let t = GpsTime::new(f(r, "gps_week") as i32, f(r, "tow_s"));
        *per_system.entry(sat.system.letter()).or_default() += 1;
        let lambda = f(r, "wavelength_m");
        let f_hz = carrier_hz(sat.system, code, None).expect("carrier");
        assert!((SPEED_OF_LIGHT_M_S / f_hz - lambda).abs() < 1e-9);
        let n = f(r, "ambiguity_cycles");
        assert_eq!(n, n.round(), "integer ambiguity");
        let common = f(r, "range_m") + f(r, "rcv_clock_m") - f(r, "sat_clock_m") + f(r, "orbit_m")
            - f(r, "sat_clock_error_m")
            + f(r, "tropo_m");
        let phase = (common - f(r, "iono_m") + f(r, "phase_multipath_m") + f(r, "phase_noise_m"))
            / lambda
            + n;
        let code_m = common + f(r, "iono_m") + f(r, "code_multipath_m") + f(r, "code_noise_m");
        worst_col = worst_col
            .max((phase - f(r, "phase_cycles")).abs() * lambda)
            .max((code_m - f(r, "pseudorange_m")).abs());
        if r["slip"] == "1" {
            *slips.entry(sat.system.letter()).or_default() += 1;
        }
        // Ionosphere: one STEC per receiver/satellite/epoch, scaled by 1/f².
        let key = (id.clone(), r["sat"].clone(), secs(t));
        let k = f(r, "iono_m") * f_hz * f_hz;
        match first_iono.get(&key) {
            Some((k0, _)) => worst_iono = worst_iono.max((k / k0 - 1.0).abs()),
            None => {
                first_iono.insert(key, (k, 0.0));
            }
        }
        if id == "V1" {
            continue;
        }
        let (p, l) = rinex[id]
            .get(&(secs(t), sat, code))
            .copied()
            .unwrap_or_else(|| panic!("{id} {sat} {code} at {t:?} not in RINEX"));
        worst_rinex = worst_rinex.max((phase - l).abs()).max((code_m - p).abs());
        // The orbit behind the truth is the one the station broadcast.
        let eph = &broadcast[id][&(secs(t), sat)];
        let t_true = t.add_s(-f(r, "rcv_clock_m") / SPEED_OF_LIGHT_M_S);
        let g = geometry(eph, receivers[id.as_str()], t_true).expect("geometry");
        let dr = (g.range_m - f(r, "range_m")).abs();
        let dc = (SPEED_OF_LIGHT_M_S * g.state.clock_bias_s - f(r, "sat_clock_m")).abs();
        if sat.system == System::Gps {
            // GPS is flown from the file's values (the CatNet default must
            // not change), which sit off the RTCM grid by up to ~0.1 mm.
            worst_gps_range = worst_gps_range.max(dr).max(dc);
        } else if dr.max(dc) > worst_range {
            worst_range = dr.max(dc);
            worst_range_at = format!("{id} {sat} {code} at {:.0}", t.tow_s());
        }
    }
    for sys in ['E', 'C'] {
        assert!(
            per_system.get(&sys).copied().unwrap_or(0) > 1000,
            "{per_system:?}"
        );
        assert!(
            slips.get(&sys).copied().unwrap_or(0) > 0,
            "{sys}: {slips:?}"
        );
    }
    // Truth columns have 6 decimals (metres), RINEX 3.
    assert!(
        worst_col < 2e-5,
        "truth columns rebuild within {worst_col} m"
    );
    assert!(worst_rinex < 1e-3, "RINEX rebuilt within {worst_rinex}");
    // Exact up to the 6 decimals of the truth columns.
    assert!(
        worst_range < 5e-6,
        "E/C decoded orbit and clock within {worst_range} m ({worst_range_at})"
    );
    assert!(worst_gps_range < 1e-3, "GPS within {worst_gps_range} m");
    eprintln!(
        "truth: columns {worst_col:.2e} m, RINEX {worst_rinex:.2e}, E/C orbit+clock vs \
decoded {worst_range:.2e} m, GPS {worst_gps_range:.2e} m, iono ratio {worst_iono:.2e}; \
rows {per_system:?}, slips {slips:?}"
    );
    assert!(worst_iono < 1e-3, "iono scaling off by {worst_iono}");
}

#[test]
fn same_seed_gives_byte_identical_multi_gnss_files() {
    let (d1, d2, d3) = (
        temp_dir("simgnss", "seed-a"),
        temp_dir("simgnss", "seed-b"),
        temp_dir("simgnss", "seed-c"),
    );
    for (d, seed) in [(&d1, 9), (&d2, 9), (&d3, 10)] {
        simulate(&options(seed, d, 30.0)).expect("runs");
    }
    let mut names: Vec<String> = std::fs::read_dir(&d1)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert!(names.len() >= 12, "{names:?}");
    for n in &names {
        let a = std::fs::read(d1.join(n)).expect("a");
        let b = std::fs::read(d2.join(n)).expect("b");
        assert!(a == b, "{n} differs between two runs with the same seed");
    }
    for n in ["truth.csv", "A.obs", "A.rtcm3"] {
        let a = std::fs::read(d1.join(n)).expect("a");
        let c = std::fs::read(d3.join(n)).expect("c");
        assert!(a != c, "{n} is the same for seeds 9 and 10");
    }
    let rows = read_csv(&d1.join("truth.csv"));
    assert!(rows.iter().any(|r| r["sat"].starts_with('E')));
    assert!(rows.iter().any(|r| r["sat"].starts_with('C')));
    for d in [d1, d2, d3] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn rnx2rtkp_dgps_with_galileo_and_beidou_alone_finds_the_station() {
    let (dir, _) = shared_run();
    let (rover_obs, rover_nav) = convbin(dir, "A");
    let base = dir.join("C_dgps.obs");
    let status = Command::new("convbin")
        .args([
            "-r",
            "rtcm3",
            "-v",
            "3.04",
            "-tr",
            "2021/06/10",
            "02:29:00",
            "-o",
        ])
        .arg(&base)
        .arg(dir.join("C.rtcm3"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("RTKLIB convbin must be installed");
    assert!(status.success());
    let receivers: BTreeMap<String, [f64; 3]> = read_csv(&dir.join("receivers.csv"))
        .iter()
        .map(|r| (r["id"].clone(), [f(r, "x_m"), f(r, "y_m"), f(r, "z_m")]))
        .collect();
    let b = receivers["C"];
    let conf = dir.join("dgps_ec.conf");
    // navsys 8 + 32: Galileo and BeiDou only.
    std::fs::write(
        &conf,
        format!(
            "pos1-posmode=dgps\npos1-navsys=40\npos1-elmask=10\npos1-ionoopt=brdc\n\
pos1-tropopt=saas\nant2-postype=xyz\nant2-pos1={}\nant2-pos2={}\nant2-pos3={}\nout-solformat=xyz\n",
            b[0], b[1], b[2]
        ),
    )
    .expect("conf");
    let pos = dir.join("dgps_ec.pos");
    let status = Command::new("rnx2rtkp")
        .arg("-k")
        .arg(&conf)
        .arg("-o")
        .arg(&pos)
        .arg(&rover_obs)
        .arg(&base)
        .arg(&rover_nav)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("RTKLIB rnx2rtkp must be installed");
    assert!(status.success());
    let a = receivers["A"];
    let text = std::fs::read_to_string(&pos).expect("pos");
    let mut worst = 0.0f64;
    let mut n = 0;
    for l in text.lines().filter(|l| !l.starts_with('%')) {
        let v: Vec<f64> = l
            .split_whitespace()
            .skip(2)
            .take(5)
            .map(|x| x.parse().expect("number"))
            .collect();
        // Quality 4 = DGPS (5, single, where the base is in a data gap);
        // nsat ≥ 10 from E and C alone.
        if v[3] != 4.0 {
            continue;
        }
        assert!(v[4] >= 10.0, "{l}");
        let d = ((v[0] - a[0]).powi(2) + (v[1] - a[1]).powi(2) + (v[2] - a[2]).powi(2)).sqrt();
        worst = worst.max(d);
        n += 1;
    }
    assert!(n >= 30, "{n} DGPS epochs");
    assert!(worst < 3.0, "E+C DGPS within {worst} m");
}
