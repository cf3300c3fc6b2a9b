//! `cnrtk eval table1` (DESIGN §4/§6 figure 1, paper Table 1) through the
//! command line, on the simulator's 70-network national grid (`korea70`,
//! one hour at 30 s, known truth): with the engine's leveling every
//! (satellite, epoch) served by several networks at the common level has
//! the same master `∇δN` in all of them; with `--leveling off` each master
//! keeps its own level and the values differ. The last stdout line is the
//! JSON summary of the contract, `--out` writes the details and the plot.
//! More checks of the engine on the same grid are in `engine_sim.rs`.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cnrtk-eval-table1-{name}-{}", std::process::id()));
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

/// The last stdout line as JSON.
fn summary(stdout: &str) -> Value {
    let last = stdout.lines().last().expect("some output");
    serde_json::from_str(last).expect("last line is JSON")
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

fn korea70(dir: &Path, seed: &str) -> PathBuf {
    let scn = dir.join("scenario.toml");
    let (ok, out, err) = cnrtk(&[
        "sim",
        "--layout",
        "korea70",
        "--seed",
        seed,
        "--out",
        s(dir),
        "--duration",
        "3600",
        "--interval",
        "30",
        "--scenario-out",
        s(&scn),
    ]);
    assert!(ok, "sim failed: {out}{err}");
    scn
}

#[test]
fn leveled_masters_have_identical_errors_and_unleveled_ones_do_not() {
    let dir = scratch("korea70");
    let scn = korea70(&dir, "5");
    let details = dir.join("details");
    let (ok, out, err) = cnrtk(&[
        "eval",
        "table1",
        "--scenario",
        s(&scn),
        "--out",
        s(&details),
    ]);
    assert!(ok, "eval table1 failed: {out}{err}");
    let on = summary(&out);
    println!("leveled: {on}");
    assert_eq!(on["networks"], 70);
    let m = on["satellite_epochs"].as_u64().expect("satellite_epochs");
    assert!(m >= 100, "too few compared satellite-epochs: {on}");
    let x = on["identical_fraction"]
        .as_f64()
        .expect("identical_fraction");
    // 1.0, except (satellite, epoch) withheld after a closure failure.
    assert_eq!(on["differing_unexplained"], 0, "{on}");
    assert!(x >= 0.99, "{on}");
    assert!(details.join("table1.svg").exists());
    let json: Value = serde_json::from_str(
        &std::fs::read_to_string(details.join("table1.json")).expect("details"),
    )
    .expect("details JSON");
    assert!(json["table"]["T01"].is_object(), "per-network table");

    let (ok, out, err) = cnrtk(&[
        "eval",
        "table1",
        "--scenario",
        s(&scn),
        "--leveling",
        "off",
        "--duration-s",
        "1200",
    ]);
    assert!(ok, "eval table1 --leveling off failed: {out}{err}");
    let off = summary(&out);
    println!("unleveled: {off}");
    let y = off["identical_fraction"]
        .as_f64()
        .expect("identical_fraction");
    assert!(
        off["satellite_epochs"].as_u64().unwrap_or(0) >= 100,
        "{off}"
    );
    assert!(y < 0.5, "unleveled masters should differ: {off}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_truth_file_or_bad_leveling_fails_clearly() {
    let dir = scratch("bad");
    let scn = dir.join("scenario.toml");
    std::fs::write(
        &scn,
        format!(
            "nav = [\"{}\"]\n[[station]]\nid = \"A\"\nobs = \"{}\"\n",
            s(&cnrtk_tools::data::data_file(
                "rinex/catnet_2010-03-18/brdc0770.10n.gz"
            )),
            s(&cnrtk_tools::data::data_file(
                "rinex/catnet_2010-03-18/MATA0770.10o.gz"
            )),
        ),
    )
    .expect("scenario");
    let (ok, _, err) = cnrtk(&["eval", "table1", "--scenario", s(&scn)]);
    assert!(!ok);
    assert!(err.contains("truth.csv"), "{err}");
    let (ok, _, err) = cnrtk(&[
        "eval",
        "table1",
        "--scenario",
        s(&scn),
        "--leveling",
        "sideways",
    ]);
    assert!(!ok);
    assert!(err.contains("--leveling"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Seed 11 has a slip of K14 (master of T22 and T23) on G29 at TOW 355710,
/// an epoch at which the auxiliary K20 has a data gap. Regression: network
/// AR skipped the K14 → K20 baseline that epoch and so missed the new arc;
/// next epoch it still held the old arc's integer (−3, truth 49), the
/// leveling re-leveled G29 of T22/T23 from that link and served a wrong
/// level (∇δN off by 52/65 cycles, identical fraction 0.981, 192 closure
/// failures elsewhere).
#[test]
fn leveled_masters_stay_identical_through_a_master_slip_during_an_auxiliary_gap() {
    let dir = scratch("korea70-seed11");
    let scn = korea70(&dir, "11");
    let (ok, out, err) = cnrtk(&["eval", "table1", "--scenario", s(&scn)]);
    assert!(ok, "eval table1 failed: {out}{err}");
    let on = summary(&out);
    println!("leveled, seed 11: {on}");
    assert_eq!(on["differing_unexplained"], 0, "{on}");
    assert_eq!(on["closure_failures"], 0, "{on}");
    assert!(on["satellite_epochs"].as_u64().unwrap_or(0) >= 300, "{on}");
    let _ = std::fs::remove_dir_all(&dir);
}
