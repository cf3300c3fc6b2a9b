//! `cnrtkd --demo` (issue #7 item 3) as a user meets it: the binary is
//! started on free ports, the rover command it prints (RTKLIB `str2str`
//! with a GGA position) is run as printed — only its output file moved
//! into a scratch folder — and what it records must be a standard VRS
//! stream: CRC-valid RTCM 3 frames only, MSM observation epochs and a 1006
//! whose position is the printed GGA position. SIGTERM then stops the
//! daemon with exit 0. The demo runs at 3× real time here (`--speed 3`) so
//! that the engine's first network fixes, after about a minute of data,
//! come within ~20 s. RTKLIB's `str2str` must be installed.

#[path = "support/e2e.rs"]
mod e2e;
mod support;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use cnrtk_gnss::coord::{geodetic_to_ecef, Geodetic};
use cnrtk_gnss::GpsTime;
use e2e::{horizontal_m, require, scratch, Killed, Recording};

/// How long the rover records at most.
const RECORD_FOR: Duration = Duration::from_secs(90);
/// Simulated seconds per second: the engine serves the VRS after about a
/// minute of data (its first network fixes); at 3× the test waits ~20 s.
const DEMO_SPEED: f64 = 3.0;
/// MSM epochs wanted before stopping early.
const WANT_EPOCHS: usize = 15;

#[test]
fn demo_prints_a_rover_command_that_receives_vrs_msm_and_1006() {
    require("str2str");
    let dir = scratch("demo");
    let mut daemon = Killed(
        Command::new(env!("CARGO_BIN_EXE_cnrtkd"))
            .args([
                "--demo",
                "--listen",
                "127.0.0.1:0",
                "--admin",
                "127.0.0.1:0",
                "--speed",
                &DEMO_SPEED.to_string(),
            ])
            .env("CNRTK_DATA", support::data_dir())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start cnrtkd --demo"),
    );
    let stdout = daemon.0.stdout.take().expect("stdout");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                return;
            }
        }
    });
    let mut banner = Vec::new();
    let command = loop {
        let line = rx
            .recv_timeout(Duration::from_secs(60))
            .unwrap_or_else(|_| panic!("no rover command printed; got {banner:#?}"));
        banner.push(line.clone());
        if let Some(cmd) = line.trim_start().strip_prefix("str2str ") {
            break cmd.to_string();
        }
    };
    let mut args: Vec<String> = command.split_whitespace().map(String::from).collect();
    let out = dir.join("rover.rtcm3");
    let i = args
        .iter()
        .position(|a| a == "-out")
        .expect("the command has -out");
    args[i + 1] = format!("file://{}", out.display());
    let p = args
        .iter()
        .position(|a| a == "-p")
        .expect("the command sends a GGA position (-p)");
    let deg = |k: usize| args[p + k].parse::<f64>().expect("-p LAT LON H");
    let gga = geodetic_to_ecef(Geodetic::from_degrees(deg(1), deg(2), deg(3)));
    assert!(
        args.iter()
            .any(|a| a.starts_with("ntrip://") && a.contains("/CNRTK_VRS")),
        "the rover reads the VRS mount: {command}"
    );

    let log = std::fs::File::create(dir.join("str2str.log")).expect("log");
    let rover = Killed(
        Command::new("str2str")
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("str2str must be installed (RTKLIB)"),
    );
    // The simulation's data day (2010-03-18) resolves the GPS week.
    let mut rec = Recording::new(&out, GpsTime::new(1575, 4.0 * 86_400.0));
    let t0 = Instant::now();
    while t0.elapsed() < RECORD_FOR {
        std::thread::sleep(Duration::from_millis(250));
        rec.poll();
        if rec.epochs.len() >= WANT_EPOCHS && !rec.arps.is_empty() {
            break;
        }
    }
    drop(rover);
    rec.finish();
    let bytes = std::fs::read(&out).unwrap_or_default();
    let framed: usize = support::valid_frames(&bytes)
        .iter()
        .map(|(_, f)| f.len())
        .sum();
    println!(
        "demo: {} bytes, {} epochs, messages {:?}, after {:.1} s",
        bytes.len(),
        rec.epochs.len(),
        rec.messages,
        t0.elapsed().as_secs_f64()
    );
    assert!(!bytes.is_empty(), "the rover received nothing");
    assert_eq!(framed, bytes.len(), "bytes outside CRC-valid frames");
    assert_eq!(rec.errors, 0, "frames that do not decode");
    let msm: u64 = rec
        .messages
        .iter()
        .filter(|(t, _)| (1071..=1137).contains(*t))
        .map(|(_, n)| n)
        .sum();
    assert!(
        msm >= 5 && rec.epochs.len() >= 5,
        "too few MSM epochs: {:?}",
        rec.messages
    );
    let arp = rec.arps.first().expect("a 1006 in the stream");
    let off = horizontal_m(gga, arp.pos_ecef_m);
    assert!(
        off < 1.0,
        "1006 {:?} is {off} m from the GGA",
        arp.pos_ecef_m
    );

    let pid = daemon.0.id().to_string();
    let killed = Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill");
    assert!(killed.success());
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = daemon.0.try_wait().expect("wait") {
            break s;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(20),
            "no exit after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(status.success(), "cnrtkd --demo exit: {status}");
}
