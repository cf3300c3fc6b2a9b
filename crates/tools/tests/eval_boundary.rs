//! `cnrtk eval boundary` (DESIGN §6 figure 2, paper Table 2 / Figs. 7–8)
//! through the command line.
//!
//! Real data, CatNet (`config/scenarios/catnet.toml`, N1 = GARR → CREU,
//! EBRE; N2 = EBRE → GARR, CREU; 06:00–12:00): along the default path from
//! GARR (a station both networks share) to MATA, the jump in the
//! between-satellite corrections when switching N1 → N2 at the same point
//! has an integer part ≥ 1 cycle on some satellite pairs with leveling off
//! (the two masters' own levels) and 0 with leveling; at the shared
//! station GARR, where both networks give GARR's own correction, the whole
//! leveled jump is below 0.05 cycle. (All three stations are shared, so the
//! interpolation weights are the same in both networks and the fractional
//! part is rounding noise everywhere; that is measured and asserted too.)
//!
//! Simulation, `metro2` (N1 = A → B, C and N2 = D → B, C): on the shared
//! edge B–C the linear interpolation of either network depends on B and C
//! only, so the leveled jump is below 0.05 cycle all along it, and the
//! unleveled one is whole cycles.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cnrtk-eval-boundary-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch folder");
    d
}

fn cnrtk(args: &[&str]) -> (bool, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cnrtk"))
        .args(args)
        .output()
        .expect("cnrtk runs");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn summary(stdout: &str) -> Value {
    let last = stdout.lines().last().expect("some output");
    serde_json::from_str(last).expect("last line is JSON")
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("no number {k} in {v}"))
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn catnet() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/catnet.toml")
}

#[test]
fn catnet_switch_jumps_whole_cycles_unleveled_and_nothing_leveled() {
    let dir = scratch("catnet");
    let (ok, out, err) = cnrtk(&[
        "eval",
        "boundary",
        "--scenario",
        s(&catnet()),
        "--points",
        "6",
        "--out",
        s(&dir),
    ]);
    assert!(ok, "eval boundary failed: {out}{err}");
    let v = summary(&out);
    println!("catnet boundary: {v}");
    assert!(v["jumps_leveled"].as_u64().unwrap_or(0) >= 1000, "{v}");
    assert!(v["jumps_unleveled"].as_u64().unwrap_or(0) >= 1000, "{v}");
    // Integer part: the level difference.
    assert_eq!(v["max_integer_cycles_leveled"], 0, "{v}");
    assert!(num(&v, "max_integer_cycles_unleveled") >= 1.0, "{v}");
    assert!(num(&v, "integer_jump_fraction_unleveled") > 0.0, "{v}");
    // At the shared station GARR (the path's start) the whole jump.
    assert!(
        num(&v, "max_jump_at_shared_station_cycles_leveled") < 0.05,
        "{v}"
    );
    assert!(
        num(&v, "max_jump_at_shared_station_cycles_unleveled") >= 1.0,
        "{v}"
    );
    // Same stations, same weights: no fractional difference anywhere.
    assert!(num(&v, "max_jump_cycles_leveled") < 0.05, "{v}");
    assert!(num(&v, "max_fraction_cycles_unleveled") < 0.05, "{v}");
    assert!(num(&v, "max_jump_cycles_unleveled") >= 1.0, "{v}");
    for f in ["boundary.json", "boundary.svg", "boundary_time.svg"] {
        assert!(dir.join(f).exists(), "{f} written");
    }
    let svg = std::fs::read_to_string(dir.join("boundary.svg")).expect("svg");
    assert!(svg.matches("<path").count() >= 2, "two series");
    let details: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("boundary.json")).expect("details"))
            .expect("JSON");
    assert_eq!(details["leveled"]["per_point"][0]["shared_station"], "GARR");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn metro2_shared_edge_has_no_leveled_jump() {
    let dir = scratch("metro2");
    let scn = dir.join("scenario.toml");
    let (ok, out, err) = cnrtk(&[
        "sim",
        "--layout",
        "metro2",
        "--seed",
        "3",
        "--out",
        s(&dir),
        "--duration",
        "7200",
        "--interval",
        "30",
        "--scenario-out",
        s(&scn),
    ]);
    assert!(ok, "sim failed: {out}{err}");
    // B (37.78, 127.00) to C (37.33, 127.00): snapped onto the stations.
    let (ok, out, err) = cnrtk(&[
        "eval",
        "boundary",
        "--scenario",
        s(&scn),
        "--networks",
        "N1,N2",
        "--path",
        "37.78,127.00:37.33,127.00",
        "--points",
        "5",
    ]);
    assert!(ok, "eval boundary failed: {out}{err}");
    let v = summary(&out);
    println!("metro2 boundary B–C: {v}");
    assert!(v["jumps_leveled"].as_u64().unwrap_or(0) >= 100, "{v}");
    assert!(num(&v, "max_jump_cycles_leveled") < 0.05, "{v}");
    assert!(
        num(&v, "max_jump_at_shared_station_cycles_leveled") < 0.05,
        "{v}"
    );
    assert!(num(&v, "max_integer_cycles_unleveled") >= 1.0, "{v}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_bad_path_or_unknown_network_fails_clearly() {
    let (ok, _, err) = cnrtk(&[
        "eval",
        "boundary",
        "--scenario",
        s(&catnet()),
        "--path",
        "41.3,1.9",
    ]);
    assert!(!ok);
    assert!(err.contains("--path"), "{err}");
    let (ok, _, err) = cnrtk(&[
        "eval",
        "boundary",
        "--scenario",
        s(&catnet()),
        "--networks",
        "N1,N9",
        "--duration-s",
        "60",
    ]);
    assert!(!ok);
    assert!(err.contains("N9"), "{err}");
}
