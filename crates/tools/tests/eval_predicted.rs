//! `cnrtk eval predicted` (DESIGN §6 figure 3, paper eq. 10) through the
//! command line on the real CatNet data (`config/scenarios/catnet.toml`):
//! MATA, a station with known coordinates in no network, is the user; it is
//! resolved as one more auxiliary of N1 and N2, and its own corrections are
//! compared with those interpolated at its position from N1 until 09:00 and
//! from N2 after (the scenario's forced switch). Checks, from the paper's
//! figures (≤ 8 cm leveled, 40–50 cm not): with leveling the horizontal
//! 2DRMS stays at the decimetre level on both sides of the switch; with
//! leveling off it is the same before the switch (same network, same
//! level) and far larger after it (the two masters' levels differ by whole
//! cycles).

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("no number {k} in {v}"))
}

#[test]
fn leveling_keeps_the_predicted_error_small_across_the_network_switch() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("cnrtk-eval-predicted-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let scn = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/catnet.toml");
    let o = Command::new(env!("CARGO_BIN_EXE_cnrtk"))
        .args(["eval", "predicted", "--scenario"])
        .arg(&scn)
        .arg("--out")
        .arg(&dir)
        .output()
        .expect("cnrtk runs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "eval predicted failed: {stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: Value =
        serde_json::from_str(stdout.lines().last().expect("output")).expect("JSON summary");
    println!("catnet predicted: {v}");
    assert_eq!(v["user"], "MATA");
    assert!(v["epochs_leveled"].as_u64().unwrap_or(0) >= 300, "{v}");
    let lev = num(&v, "h_2drms_m_leveled");
    let lev_after = num(&v, "h_2drms_m_leveled_after_switch");
    let unl_before = num(&v, "h_2drms_m_unleveled_before_switch");
    let unl_after = num(&v, "h_2drms_m_unleveled_after_switch");
    assert!(lev <= 0.10, "leveled 2DRMS {lev} m");
    assert!(
        lev_after <= 0.10,
        "leveled 2DRMS after the switch {lev_after} m"
    );
    assert!(num(&v, "v_rms_m_leveled") <= 0.15, "{v}");
    assert!(unl_before <= 0.15, "before the switch nothing differs: {v}");
    assert!(
        unl_after >= 0.3 && unl_after >= 5.0 * lev_after,
        "unleveled switch should cost decimetres or more: {v}"
    );
    assert!(num(&v, "h_2drms_m_unleveled") > lev);
    for f in ["predicted.json", "predicted.svg"] {
        assert!(dir.join(f).exists(), "{f} written");
    }
    let svg = std::fs::read_to_string(dir.join("predicted.svg")).expect("svg");
    assert!(
        svg.matches("<path").count() >= 2,
        "leveled and unleveled series"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
