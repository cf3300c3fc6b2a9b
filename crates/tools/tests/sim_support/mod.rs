//! What the `cnrtk sim` test suites (`sim.rs`, `sim_gnss.rs`) share: the
//! truth and track CSV files read as rows, RINEX/`cnrtk dump` observations
//! keyed by (GPS seconds, satellite, signal), and their comparison within
//! RINEX + MSM7 resolution.
#![allow(dead_code)]

use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SignalCode};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::Command;

/// (GPS seconds, satellite, signal) → (pseudorange m, phase cycles).
pub type ObsMap = BTreeMap<(i64, Sat, SignalCode), (f64, f64)>;

/// A fresh, empty directory `cnrtk-PREFIX-NAME-PID` under the temp dir.
pub fn temp_dir(prefix: &str, name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cnrtk-{prefix}-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Whole GPS seconds of `t`.
pub fn secs(t: GpsTime) -> i64 {
    (f64::from(t.week()) * 604_800.0 + t.tow_s()).round() as i64
}

/// Rows of a CSV file as column-name → value maps.
pub fn read_csv(path: &Path) -> Vec<BTreeMap<String, String>> {
    let text = std::fs::read_to_string(path).expect("csv");
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .expect("header")
        .split(',')
        .map(String::from)
        .collect();
    lines
        .map(|l| {
            head.iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

/// A numeric column of a CSV row.
pub fn f(row: &BTreeMap<String, String>, k: &str) -> f64 {
    row[k]
        .parse()
        .unwrap_or_else(|_| panic!("{k} = {:?}", row[k]))
}

/// Every signal with code and phase, with its loss-of-lock flag.
pub fn obs_index_lli(epochs: &[ObsEpoch]) -> BTreeMap<(i64, Sat, SignalCode), (f64, f64, bool)> {
    let mut m = BTreeMap::new();
    for e in epochs {
        for s in &e.sats {
            for o in &s.signals {
                if let (Some(p), Some(l)) = (o.pseudorange_m, o.phase_cycles) {
                    m.insert((secs(e.time), s.sat, o.code), (p, l, o.loss_of_lock));
                }
            }
        }
    }
    m
}

/// Every signal with code and phase.
pub fn obs_index(epochs: &[ObsEpoch]) -> ObsMap {
    obs_index_lli(epochs)
        .into_iter()
        .map(|(k, (p, l, _))| (k, (p, l)))
        .collect()
}

/// Same keys, and code/phase within RINEX + MSM7 resolution.
pub fn compare(what: &str, ours: &ObsMap, theirs: &ObsMap) {
    assert_eq!(ours.len(), theirs.len(), "{what}: observation count");
    let (mut dp, mut dl) = (0.0f64, 0.0f64);
    for (k, (p, l)) in ours {
        let (tp, tl) = theirs
            .get(k)
            .unwrap_or_else(|| panic!("{what}: {k:?} missing"));
        dp = dp.max((p - tp).abs());
        dl = dl.max((l - tl).abs());
    }
    // RINEX 1 mm / 0.001 cycle, MSM7 0.56 mm code and 0.14 mm phase.
    assert!(
        dp < 2e-3 && dl < 2e-3,
        "{what}: code within {dp} m, phase within {dl} cycles"
    );
}

/// `cnrtk dump --date DATE` of an RTCM file: the observations of its MSM
/// messages of the types `msm` and every message type seen.
pub fn dump_obs(path: &Path, date: &str, msm: &[u64]) -> (ObsMap, BTreeSet<u64>) {
    let out = Command::new(env!("CARGO_BIN_EXE_cnrtk"))
        .args(["dump", "--date", date])
        .arg(path)
        .output()
        .expect("cnrtk dump runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut m = BTreeMap::new();
    let mut types = BTreeSet::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let v: Value = serde_json::from_str(line).expect("json line");
        let ty = v["type"].as_u64().expect("type");
        types.insert(ty);
        if !msm.contains(&ty) {
            continue;
        }
        let t = GpsTime::new(
            v["gps_week"].as_i64().expect("week") as i32,
            v["tow_s"].as_f64().expect("tow"),
        );
        for o in v["obs"].as_array().expect("obs") {
            let sat: Sat = o["sat"].as_str().expect("sat").parse().expect("sat");
            let code: SignalCode = o["signal"]
                .as_str()
                .expect("signal")
                .parse()
                .expect("signal");
            m.insert(
                (secs(t), sat, code),
                (
                    o["pseudorange_m"].as_f64().expect("P"),
                    o["phase_cycles"].as_f64().expect("L"),
                ),
            );
        }
    }
    (m, types)
}
