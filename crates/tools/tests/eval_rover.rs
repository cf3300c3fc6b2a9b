//! `cnrtk eval rover` on real RTKLIB output: `rnx2rtkp` (run here, RTKLIB
//! must be installed) solves CatNet MATA kinematically against GARR (51 km,
//! L1+L2, 06:00–07:30 GPST), and the summary `cnrtk eval rover` prints is
//! checked against an independent computation in this file (its own
//! solution-file reading, ECEF→geodetic and ENU rotation, fix-loss count).
//! The same solution written in three RTKLIB forms (week/tow + degrees,
//! calendar GPST + ECEF, calendar UTC + d m s) gives the same figures; a
//! removed fixed epoch counts as a fix loss; the scenario's `[user]
//! station` and a moving `--ref-track` are used as truth; the SVG plot is
//! well-formed with one path per series inside its view box; garbage,
//! empty and truncated files fail with a clear message.

use cnrtk_tools::data::data_file;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

const DIR: &str = "rinex/catnet_2010-03-18";
/// MATA header APPROX POSITION XYZ and ANTENNA: DELTA H (SOURCES.md).
const MATA_APPROX: [f64; 3] = [4776835.5870, 202618.9947, 4207574.6304];
const MATA_DH: f64 = 0.030;
const GARR_APPROX: [f64; 3] = [4796983.5767, 160309.1177, 4187340.3773];
const GARR_DH: f64 = 0.054;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cnrtk-eval-rover-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

// ---- independent geodesy (WGS84), written here on purpose ----

const A: f64 = 6_378_137.0;
const F: f64 = 1.0 / 298.257_223_563;

/// Latitude, longitude (rad) and height of an ECEF point (Bowring, iterated).
fn geodetic(p: [f64; 3]) -> (f64, f64, f64) {
    let e2 = F * (2.0 - F);
    let lon = p[1].atan2(p[0]);
    let r = p[0].hypot(p[1]);
    let mut lat = (p[2] / (r * (1.0 - e2))).atan();
    let mut h = 0.0;
    for _ in 0..10 {
        let n = A / (1.0 - e2 * lat.sin().powi(2)).sqrt();
        h = r / lat.cos() - n;
        lat = (p[2] / (r * (1.0 - e2 * n / (n + h)))).atan();
    }
    (lat, lon, h)
}

fn ecef(lat: f64, lon: f64, h: f64) -> [f64; 3] {
    let e2 = F * (2.0 - F);
    let n = A / (1.0 - e2 * lat.sin().powi(2)).sqrt();
    [
        (n + h) * lat.cos() * lon.cos(),
        (n + h) * lat.cos() * lon.sin(),
        (n * (1.0 - e2) + h) * lat.sin(),
    ]
}

fn enu(at: [f64; 3], p: [f64; 3]) -> [f64; 3] {
    let (lat, lon, _) = geodetic(at);
    let d = [p[0] - at[0], p[1] - at[1], p[2] - at[2]];
    let east = [-lon.sin(), lon.cos(), 0.0];
    let north = [-lat.sin() * lon.cos(), -lat.sin() * lon.sin(), lat.cos()];
    let up = [lat.cos() * lon.cos(), lat.cos() * lon.sin(), lat.sin()];
    let dot = |u: [f64; 3]| u[0] * d[0] + u[1] * d[1] + u[2] * d[2];
    [dot(east), dot(north), dot(up)]
}

/// Antenna reference point: marker + dH along the local vertical.
fn arp(approx: [f64; 3], dh: f64) -> [f64; 3] {
    let (lat, lon, h) = geodetic(approx);
    ecef(lat, lon, h + dh)
}

// ---- RTKLIB ----

/// Decompressed copies of the CatNet files RTKLIB reads.
fn rinex_inputs(dir: &Path) -> [PathBuf; 3] {
    ["MATA0770.10o", "GARR0770.10o", "brdc0770.10n"].map(|f| {
        let out = dir.join(f);
        let text = cnrtk_tools::rinex::read_text(&data_file(&format!("{DIR}/{f}.gz")))
            .expect("read CatNet file");
        std::fs::write(&out, text).expect("write");
        out
    })
}

/// Runs `rnx2rtkp` kinematic L1+L2 with GARR as base; `extra` picks the
/// output form.
fn rnx2rtkp(inputs: &[PathBuf; 3], out: &Path, extra: &[&str]) {
    let base = arp(GARR_APPROX, GARR_DH);
    let mut c = Command::new("rnx2rtkp");
    c.args(["-p", "2", "-f", "2", "-m", "15", "-sys", "G"])
        .args([
            "-ts",
            "2010/03/18",
            "06:00:00",
            "-te",
            "2010/03/18",
            "07:30:00",
        ])
        .arg("-r")
        .args(base.map(|v| format!("{v:.4}")))
        .args(extra)
        .arg("-o")
        .arg(out)
        .args(inputs);
    let o = c
        .output()
        .expect("rnx2rtkp must be installed (Debian package rtklib)");
    assert!(o.status.success(), "rnx2rtkp failed: {o:?}");
}

// ---- the independent statistics ----

#[derive(Debug, Clone)]
struct Sol {
    sod_s: f64,
    pos: [f64; 3],
    q: u32,
}

/// Reads an `rnx2rtkp -e -t` file: `yyyy/mm/dd hh:mm:ss.sss x y z Q ...`.
fn read_ecef_calendar(path: &Path) -> Vec<Sol> {
    let text = std::fs::read_to_string(path).expect("pos");
    text.lines()
        .filter(|l| !l.starts_with('%') && !l.trim().is_empty())
        .map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let hms: Vec<f64> = f[1].split(':').map(|v| v.parse().expect("hms")).collect();
            Sol {
                sod_s: hms[0] * 3600.0 + hms[1] * 60.0 + hms[2],
                pos: [
                    f[2].parse().expect("x"),
                    f[3].parse().expect("y"),
                    f[4].parse().expect("z"),
                ],
                q: f[5].parse().expect("Q"),
            }
        })
        .collect()
}

#[derive(Debug)]
struct Expected {
    epochs: usize,
    fixed: usize,
    fix_rate: f64,
    h_2drms: f64,
    v_rms: f64,
    h_2drms_all: f64,
    losses: usize,
}

fn expected(sols: &[Sol], truth: &dyn Fn(f64) -> [f64; 3], skip_s: f64) -> Expected {
    let t0 = sols[0].sod_s + skip_s;
    let used: Vec<&Sol> = sols.iter().filter(|s| s.sod_s >= t0 - 1e-6).collect();
    let errs: Vec<(u32, [f64; 3])> = used
        .iter()
        .map(|s| (s.q, enu(truth(s.sod_s), s.pos)))
        .collect();
    let fixed: Vec<[f64; 3]> = errs.iter().filter(|e| e.0 == 1).map(|e| e.1).collect();
    let h = |v: &[[f64; 3]]| {
        2.0 * (v.iter().map(|e| e[0] * e[0] + e[1] * e[1]).sum::<f64>() / v.len() as f64).sqrt()
    };
    let all: Vec<[f64; 3]> = errs.iter().map(|e| e.1).collect();
    let v_rms = (fixed.iter().map(|e| e[2] * e[2]).sum::<f64>() / fixed.len() as f64).sqrt();
    // Losses: fixed followed by non-fixed, or by a gap over 30 s (the data rate).
    let losses = used
        .windows(2)
        .filter(|w| w[0].q == 1 && (w[1].q != 1 || w[1].sod_s - w[0].sod_s > 45.0))
        .count();
    Expected {
        epochs: used.len(),
        fixed: fixed.len(),
        fix_rate: fixed.len() as f64 / used.len() as f64,
        h_2drms: h(&fixed),
        v_rms,
        h_2drms_all: h(&all),
        losses,
    }
}

fn eval(args: &[&str]) -> (bool, Value, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cnrtk"))
        .arg("eval")
        .arg("rover")
        .args(args)
        .output()
        .expect("run cnrtk");
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    let last = stdout.lines().last().unwrap_or("null").to_string();
    let v = serde_json::from_str(&last).unwrap_or(Value::Null);
    (o.status.success(), v, stderr)
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} missing in {v}"))
}

fn check(v: &Value, e: &Expected, tol_m: f64) {
    assert_eq!(v["epochs"].as_u64(), Some(e.epochs as u64), "{v}");
    assert_eq!(v["fixed_epochs"].as_u64(), Some(e.fixed as u64), "{v}");
    assert!(
        (num(v, "fix_rate") - e.fix_rate).abs() < 1e-12,
        "{v} vs {e:?}"
    );
    assert!(
        (num(v, "h_2drms_m") - e.h_2drms).abs() < tol_m,
        "{v} vs {e:?}"
    );
    assert!((num(v, "v_rms_m") - e.v_rms).abs() < tol_m, "{v} vs {e:?}");
    assert!(
        (num(v, "h_2drms_m_all") - e.h_2drms_all).abs() < tol_m,
        "{v} vs {e:?}"
    );
    assert_eq!(
        v["fix_losses"].as_u64(),
        Some(e.losses as u64),
        "{v} vs {e:?}"
    );
    assert_eq!(
        v["loss_epochs"].as_array().map(Vec::len),
        Some(e.losses),
        "{v}"
    );
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn rover_stats_of_rnx2rtkp_match_an_independent_computation_in_every_format() {
    let dir = scratch("formats");
    let inputs = rinex_inputs(&dir);
    let llh = dir.join("llh.pos");
    let xyz = dir.join("xyz.pos");
    let dms = dir.join("dms_utc.pos");
    rnx2rtkp(&inputs, &llh, &[]);
    rnx2rtkp(&inputs, &xyz, &["-e", "-t"]);
    rnx2rtkp(&inputs, &dms, &["-g", "-t", "-u"]);

    let truth = arp(MATA_APPROX, MATA_DH);
    let sols = read_ecef_calendar(&xyz);
    assert!(sols.len() > 150, "{} solutions", sols.len());
    let exp = expected(&sols, &|_| truth, 0.0);
    // A real 51 km baseline: some fixes, some float, cm-level fixed error.
    assert!(exp.fixed > 10 && exp.fixed < exp.epochs, "{exp:?}");
    assert!(exp.h_2drms < 0.5, "{exp:?}");
    let r = format!("{},{},{}", truth[0], truth[1], truth[2]);

    let out = dir.join("out");
    let (ok, v_xyz, err) = eval(&["--pos", s(&xyz), "--ref", &r, "--out", s(&out)]);
    assert!(ok, "{err}");
    check(&v_xyz, &exp, 1e-6);
    // The week/tow + degrees and the UTC + d m s forms of the same solution:
    // the same epochs (times converted to GPST) and positions within the
    // files' rounding.
    for f in [&llh, &dms] {
        let (ok, v, err) = eval(&["--pos", s(f), "--ref", &r]);
        assert!(ok, "{}: {err}", f.display());
        check(&v, &exp, 2e-3);
        assert_eq!(v["loss_epochs"], v_xyz["loss_epochs"], "{}", f.display());
        assert_eq!(v["first_epoch"].as_str(), Some("2010-03-18T06:00:00.000"));
    }

    // Convergence time left out.
    let (ok, v, err) = eval(&["--pos", s(&xyz), "--ref", &r, "--skip-s", "900"]);
    assert!(ok, "{err}");
    check(&v, &expected(&sols, &|_| truth, 900.0), 1e-6);
    assert_eq!(v["skipped_epochs"].as_u64(), Some(30), "{v}");

    // Details: per-epoch ENU errors and Q, and the plot.
    let details: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("rover.json")).expect("details"))
            .expect("details JSON");
    let epochs = details["epochs"].as_array().expect("epochs");
    assert_eq!(epochs.len(), sols.len());
    for (d, sol) in epochs.iter().zip(&sols) {
        let e = enu(truth, sol.pos);
        assert_eq!(d["q"].as_u64(), Some(u64::from(sol.q)));
        for (k, name) in ["e_m", "n_m", "u_m"].iter().enumerate() {
            assert!((num(d, name) - e[k]).abs() < 1e-6, "{d}");
        }
    }
    let svg = std::fs::read_to_string(out.join("rover_h_error.svg")).expect("svg");
    check_svg(&svg, 3);
}

#[test]
fn a_missing_fixed_epoch_is_a_fix_loss() {
    let dir = scratch("gap");
    let inputs = rinex_inputs(&dir);
    let xyz = dir.join("xyz.pos");
    rnx2rtkp(&inputs, &xyz, &["-e", "-t"]);
    let text = std::fs::read_to_string(&xyz).expect("pos");
    let lines: Vec<&str> = text.lines().collect();
    // A fixed epoch with fixed neighbours, removed.
    let q = |l: &str| l.split_whitespace().nth(5).map(str::to_string);
    let k = (1..lines.len() - 1)
        .find(|&i| {
            !lines[i - 1].starts_with('%')
                && [i - 1, i, i + 1]
                    .iter()
                    .all(|&j| q(lines[j]).as_deref() == Some("1"))
        })
        .expect("a fixed run of three epochs");
    let cut: String = lines
        .iter()
        .enumerate()
        .filter(|(i, _)| *i != k)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    let gapped = dir.join("gapped.pos");
    std::fs::write(&gapped, cut).expect("write");
    let truth = arp(MATA_APPROX, MATA_DH);
    let r = format!("{},{},{}", truth[0], truth[1], truth[2]);
    let (ok, full, err) = eval(&["--pos", s(&xyz), "--ref", &r]);
    assert!(ok, "{err}");
    let (ok, cut, err) = eval(&["--pos", s(&gapped), "--ref", &r]);
    assert!(ok, "{err}");
    assert_eq!(
        cut["fix_losses"].as_u64(),
        full["fix_losses"].as_u64().map(|n| n + 1),
        "{full}\n{cut}"
    );
    assert_eq!(
        cut["missing_epochs"].as_u64(),
        full["missing_epochs"].as_u64().map(|n| n + 1)
    );
    let removed = lines[k]
        .split_whitespace()
        .take(2)
        .collect::<Vec<_>>()
        .join("T");
    let removed = removed.replace('/', "-");
    assert!(
        cut["loss_epochs"]
            .as_array()
            .expect("losses")
            .iter()
            .any(|l| l.as_str() == Some(removed.as_str())),
        "{removed} not in {cut}"
    );
    // Independent count on the cut file.
    check(
        &cut,
        &expected(&read_ecef_calendar(&gapped), &|_| truth, 0.0),
        1e-6,
    );
}

#[test]
fn scenario_user_station_and_moving_track_are_used_as_truth() {
    let dir = scratch("truth");
    let inputs = rinex_inputs(&dir);
    let xyz = dir.join("xyz.pos");
    rnx2rtkp(&inputs, &xyz, &["-e", "-t"]);
    let sols = read_ecef_calendar(&xyz);
    let truth = arp(MATA_APPROX, MATA_DH);

    // [user] station = MATA: its header ARP, and the scenario window.
    let scn = dir.join("s.toml");
    std::fs::write(
        &scn,
        format!(
            "start = \"2010-03-18T06:30:00\"\nend = \"2010-03-18T07:00:00\"\n\
             [[station]]\nid = \"MATA\"\nobs = {:?}\n[user]\nstation = \"MATA\"\n",
            data_file(&format!("{DIR}/MATA0770.10o.gz"))
                .display()
                .to_string()
        ),
    )
    .expect("scenario");
    let (ok, v, err) = eval(&["--pos", s(&xyz), "--scenario", s(&scn)]);
    assert!(ok, "{err}");
    let window: Vec<Sol> = sols
        .iter()
        .filter(|x| (23_400.0..=25_200.0).contains(&x.sod_s))
        .cloned()
        .collect();
    assert_eq!(window.len(), 61);
    check(&v, &expected(&window, &|_| truth, 0.0), 1e-6);

    // A truth moving 2 m/h east and 1 m/h up, given as a sim-style track
    // every 10 s; the receiver clock column (true_tow_s) equals tow_s here.
    let (lat, lon, _) = geodetic(truth);
    let east = [-lon.sin(), lon.cos(), 0.0];
    let up = [lat.cos() * lon.cos(), lat.cos() * lon.sin(), lat.sin()];
    let t0 = 6.0 * 3600.0;
    let moving = move |sod: f64| {
        let (de, du) = (2.0 * (sod - t0) / 3600.0, (sod - t0) / 3600.0);
        [0, 1, 2].map(|k| truth[k] + de * east[k] + du * up[k])
    };
    let mut csv =
        String::from("gps_week,tow_s,true_tow_s,lat_deg,lon_deg,height_m,x_m,y_m,z_m,speed_m_s\n");
    let day_tow = 4.0 * 86_400.0; // 2010-03-18 is a Thursday
    for k in 0..=560 {
        let sod = t0 - 60.0 + 10.0 * f64::from(k);
        let p = moving(sod);
        csv.push_str(&format!(
            "1575,{:.3},{:.9},0,0,0,{:.4},{:.4},{:.4},0.0006\n",
            day_tow + sod,
            day_tow + sod,
            p[0],
            p[1],
            p[2]
        ));
    }
    let track = dir.join("V1_track.csv");
    std::fs::write(&track, csv).expect("track");
    let (ok, v, err) = eval(&["--pos", s(&xyz), "--ref-track", s(&track)]);
    assert!(ok, "{err}");
    check(&v, &expected(&sols, &moving, 0.0), 1e-4);
    // Against the static point the moving truth would be metres off.
    let (_, fixed_v, _) = eval(&[
        "--pos",
        s(&xyz),
        "--ref",
        &format!("{},{},{}", truth[0], truth[1], truth[2]),
    ]);
    assert!((num(&fixed_v, "h_2drms_m_all") - num(&v, "h_2drms_m_all")).abs() > 0.5);
}

#[test]
fn garbage_empty_and_truncated_files_fail_clearly() {
    let dir = scratch("bad");
    let r = "4776835.6,202619.0,4207574.7";
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("binary.pos", (0..=255u8).cycle().take(4000).collect(), "no column header"),
        ("empty.pos", Vec::new(), "no column header"),
        (
            "header_only.pos",
            b"% program   : rnx2rtkp\n%  GPST          latitude(deg) longitude(deg)  height(m)   Q  ns\n".to_vec(),
            "no solution epochs",
        ),
        (
            "truncated.pos",
            b"%  GPST          latitude(deg) longitude(deg)  height(m)   Q  ns\n1575 367200.000   41.539929265    2.428853240   122.9303   2   6\n1575 367230.000   41.5399".to_vec(),
            "truncated.pos:3:",
        ),
        (
            "badq.pos",
            b"%  GPST  x-ecef(m) y-ecef(m) z-ecef(m) Q ns\n2010/03/18 06:00:00.000 4776835.1 202618.5 4207574.1 9 6\n".to_vec(),
            "solution status",
        ),
        (
            "baseline.pos",
            b"%  GPST  e-baseline(m) n-baseline(m) u-baseline(m) Q ns\n".to_vec(),
            "unsupported position columns",
        ),
    ];
    for (name, bytes, needle) in cases {
        let f = dir.join(name);
        std::fs::write(&f, bytes).expect("write");
        let (ok, _, err) = eval(&["--pos", s(&f), "--ref", r]);
        assert!(!ok, "{name} accepted");
        assert!(err.contains(needle), "{name}: {err:?} lacks {needle:?}");
    }
    let (ok, _, err) = eval(&["--pos", s(&dir.join("none.pos")), "--ref", r]);
    assert!(!ok && err.contains("none.pos"), "{err}");
    let (ok, _, err) = eval(&["--pos", s(&dir.join("none.pos")), "--ref", "1,2"]);
    assert!(!ok && err.contains("--ref"), "{err}");
    let (ok, _, err) = eval(&["--pos", s(&dir.join("none.pos"))]);
    assert!(!ok && err.contains("exactly one of"), "{err}");
    // The figures of the other engineer's part answer clearly until built.
    let o = Command::new(env!("CARGO_BIN_EXE_cnrtk"))
        .args(["eval", "nonsense"])
        .output()
        .expect("run");
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown figure"));
}

#[test]
fn line_chart_is_well_formed_svg_with_one_path_per_series() {
    use cnrtk_tools::plot::{line_chart, Series};
    let s = [
        Series::line(
            "sine",
            (0..200)
                .map(|i| (f64::from(i) * 0.1, (f64::from(i) * 0.1).sin()))
                .collect(),
        ),
        Series::scatter("dots & more", vec![(3.0, 0.5), (-2.0, -1.5), (25.0, 2.25)]),
        Series::line("empty", vec![]),
    ];
    let svg = line_chart("A <chart>", "x (s)", "y (m)", &s);
    check_svg(&svg, 3);
}

/// Minimal XML check: balanced tags, quoted attributes, `n` `<path>`
/// elements whose coordinates lie inside the root's viewBox.
fn check_svg(svg: &str, n: usize) {
    let body = svg
        .trim_start()
        .strip_prefix("<?xml")
        .and_then(|r| r.split_once("?>"))
        .map_or(svg, |(_, r)| r);
    let mut stack: Vec<String> = Vec::new();
    let mut paths = Vec::new();
    let mut view_box = None;
    let mut rest = body;
    while let Some(i) = rest.find('<') {
        assert!(!rest[..i].contains('>'), "stray '>' in text");
        rest = &rest[i + 1..];
        let j = rest.find('>').expect("unclosed tag");
        let tag = &rest[..j];
        rest = &rest[j + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            assert_eq!(
                stack.pop().as_deref(),
                Some(name.trim()),
                "mismatched </{name}>"
            );
            continue;
        }
        let self_closing = tag.ends_with('/');
        let tag = tag.trim_end_matches('/');
        let name = tag.split_whitespace().next().expect("tag name").to_string();
        // Attributes: name="value" pairs only.
        let mut attrs = tag[name.len()..].trim();
        let mut d = None;
        while !attrs.is_empty() {
            let (k, v) = attrs.split_once("=\"").expect("quoted attribute");
            let (val, after) = v.split_once('"').expect("closed quote");
            assert!(!val.contains('<'), "'<' in an attribute");
            match k.trim() {
                "d" => d = Some(val.to_string()),
                "viewBox" if name == "svg" => view_box = Some(val.to_string()),
                _ => {}
            }
            attrs = after.trim();
        }
        if name == "path" {
            paths.push(d.expect("path without d"));
        }
        if !self_closing {
            stack.push(name);
        }
    }
    assert!(stack.is_empty(), "unclosed {stack:?}");
    assert_eq!(paths.len(), n, "paths");
    let vb: Vec<f64> = view_box
        .expect("viewBox")
        .split_whitespace()
        .map(|v| v.parse().expect("number"))
        .collect();
    let mut coords = 0;
    for d in &paths {
        // Commands M/L take x y; the scatter dots' "h0" adds nothing.
        let nums: Vec<f64> = d
            .replace("h0", " ")
            .split(|c: char| c == 'M' || c == 'L' || c.is_whitespace())
            .filter(|t| !t.is_empty())
            .map(|t| t.parse().expect("path number"))
            .collect();
        assert_eq!(nums.len() % 2, 0, "odd coordinate count in {d}");
        for xy in nums.chunks(2) {
            assert!(
                xy[0] >= vb[0] && xy[0] <= vb[0] + vb[2],
                "x {} outside {vb:?}",
                xy[0]
            );
            assert!(
                xy[1] >= vb[1] && xy[1] <= vb[1] + vb[3],
                "y {} outside {vb:?}",
                xy[1]
            );
            coords += 1;
        }
    }
    assert!(coords > 0, "no coordinates in any path");
}

/// A short-baseline simulated layout (stations 1–2 km apart) with a vehicle.
const SHORT_LAYOUT: &str = r#"
name = "short"
[[station]]
id = "A"
lat_deg = 37.55
lon_deg = 126.60
height_m = 40.0
[[station]]
id = "B"
lat_deg = 37.56
lon_deg = 126.61
height_m = 45.0
[[station]]
id = "C"
lat_deg = 37.54
lon_deg = 126.61
height_m = 50.0
[[network]]
id = "N1"
stations = ["A", "B", "C"]
[[vehicle]]
id = "V1"
from = [37.548, 126.598, 45.0]
to = [37.548, 126.630, 45.0]
speed_m_s = 15.0
"#;

#[test]
fn simulated_vehicle_solved_by_rnx2rtkp_is_fixed_on_its_track() {
    use cnrtk_tools::sim::layout::from_file;
    use cnrtk_tools::sim::{simulate, SimOptions};
    let dir = scratch("vehicle");
    let layout_file = dir.join("short.toml");
    std::fs::write(&layout_file, SHORT_LAYOUT).expect("layout");
    let mut o = SimOptions::new(from_file(&layout_file).expect("layout"), 4, dir.clone());
    o.duration_s = 180.0;
    o.slip_rate_per_h = 0.0;
    o.gap_rate_per_h = 0.0;
    simulate(&o).expect("simulation");
    let base: Vec<String> = std::fs::read_to_string(dir.join("receivers.csv"))
        .expect("receivers")
        .lines()
        .find(|l| l.starts_with("A,"))
        .expect("station A")
        .split(',')
        .skip(6)
        .map(String::from)
        .collect();
    let pos = dir.join("V1.pos");
    let st = Command::new("rnx2rtkp")
        .args(["-p", "2", "-f", "2", "-m", "10", "-e", "-d", "6", "-r"])
        .args(&base)
        .arg("-o")
        .arg(&pos)
        .arg(dir.join("V1.obs"))
        .arg(dir.join("A.obs"))
        .arg(dir.join("brdc0770.10n.gz"))
        .output()
        .expect("rnx2rtkp must be installed (Debian package rtklib)");
    assert!(st.status.success(), "{st:?}");
    let track = dir.join("V1_track.csv");
    let (ok, v, err) = eval(&["--pos", s(&pos), "--ref-track", s(&track)]);
    assert!(ok, "{err}");
    println!("vehicle: {v}");
    assert_eq!(v["no_truth_epochs"].as_u64(), Some(0), "{v}");
    assert!(num(&v, "fix_rate") > 0.9, "{v}");
    // Centimetre-level on a 1–2 km baseline, against the track at the true
    // (clock-corrected) solution time; 15 m/s makes a time error visible.
    assert!(num(&v, "h_2drms_m") < 0.03, "{v}");
    assert!(num(&v, "v_rms_m") < 0.03, "{v}");
}
