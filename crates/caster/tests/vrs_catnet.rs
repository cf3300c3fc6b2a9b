//! `vrs` mounts end to end on real data (issue #7 items 1, 2, 4): the CatNet
//! stations GARR, CREU and EBRE of 2010-03-18 (06:00–07:30 GPST, 30 s, GPS
//! L1/L2; `$CNRTK_DATA`, SOURCES.md set A) are replayed into an in-process
//! cnrtkd as NTRIP uploads (cnrtk-tools' replay, 600× real time; positions
//! from their 1006 only), configured as two networks over the same stations
//! with different masters (N1 = GARR → CREU, EBRE; N2 = EBRE → GARR, CREU).
//! Rovers on the `vrs` mount send MATA's position as GGA: our own client,
//! and in the leveled run RTKLIB's `str2str` too. When the virtual epochs
//! reach 06:50 the user is pinned from N1 to N2 over the admin API.
//!
//! Checked: every byte received is a CRC-valid frame, every frame decodes
//! (cnrtk-proto, and RTKLIB `convbin` gives one RINEX epoch per virtual
//! epoch, with the 1006 position in its header); 1006 carries the GGA
//! position and the virtual flag; the station ID is the same before and
//! after the pin with `leveling = "master"` and changes (announced by a
//! 1006 of the new ID before its first MSM) with `leveling = "off"`;
//! `/status` and `/metrics` show the engine and the rover's new network.
//! RTKLIB must be installed: the tests fail otherwise.

mod support;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use cnrtk_gnss::coord::{ecef_to_geodetic, geodetic_to_ecef, Geodetic};
use cnrtk_proto::gga::Gga;
use cnrtk_proto::message::{DecodedItem, Message, RtcmDecoder, TimeReference};
use cnrtk_proto::ntrip::NtripVersion;
use cnrtk_proto::station::StationMessage;
use cnrtk_tools::replay::{self, Output, ReplayOptions};
use support::*;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// MATA's ARP (RINEX header), the user's position.
const MATA_ECEF_M: [f64; 3] = [4776835.5870, 202618.9947, 4207574.6304];
/// 2010-03-18 06:00 GPST as time of week, and the pin at 06:50.
const START_TOW_S: f64 = 4.0 * 86_400.0 + 6.0 * 3600.0;
const PIN_TOW_S: f64 = START_TOW_S + 50.0 * 60.0;

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cnrtk-vrs-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}

/// The scenario of the replay (GARR, CREU, EBRE; 06:00–07:30).
fn scenario(dir: &Path) -> cnrtk_tools::scenario::Scenario {
    let d = data_dir().join("rinex/catnet_2010-03-18");
    let mut text = format!(
        "nav = [\"{}\"]\nstart = \"2010-03-18T06:00:00\"\nend = \"2010-03-18T07:30:00\"\n",
        d.join("brdc0770.10n.gz").display()
    );
    for (k, id) in ["GARR", "CREU", "EBRE"].iter().enumerate() {
        text.push_str(&format!(
            "[[station]]\nid = \"{id}\"\nobs = \"{}\"\nstation_id = {}\n",
            d.join(format!("{id}0770.10o.gz")).display(),
            k + 1
        ));
    }
    let path = dir.join("catnet.toml");
    std::fs::write(&path, text).expect("write scenario");
    cnrtk_tools::scenario::load(&path).expect("scenario (CNRTK_DATA)")
}

fn caster_toml(leveling: &str, hash: &str) -> String {
    let mut t = format!(
        r#"
[limits]
gga_timeout_s = 20.0
rover_max_lag_s = 30.0

[engine]
leveling = "{leveling}"
epoch_deadline_s = 0.5
max_extrapolation_s = 60.0

[[network]]
id = "N1"
master = "GARR"
auxiliaries = ["CREU", "EBRE"]

[[network]]
id = "N2"
master = "EBRE"
auxiliaries = ["GARR", "CREU"]

[[mount]]
name = "VRS"
kind = "vrs"
format = "msm7"
arp_interval_s = 2.0

[[user]]
name = "fleet"
password_hash = "{hash}"
mounts = ["VRS"]
"#
    );
    for id in ["GARR", "CREU", "EBRE"] {
        t.push_str(&format!(
            "\n[[station]]\nid = \"{id}\"\nsource = {{ upload = \"{id}\", password_env = \"UP_PW\" }}\n"
        ));
    }
    t
}

/// What a rover's stream holds.
#[derive(Debug, Default)]
struct Stream {
    /// Per virtual epoch: time of week, DF003, satellites, signals with the
    /// loss-of-lock flag.
    epochs: Vec<(f64, u16, usize, usize)>,
    /// Per 1006: index of the next epoch, DF003, position, virtual flag.
    arps: Vec<(usize, u16, [f64; 3], bool)>,
    receivers: Vec<String>,
    errors: usize,
}

impl Stream {
    fn take(&mut self, dec: &mut RtcmDecoder) {
        while let Some(item) = dec.next_item() {
            match item {
                DecodedItem::Epoch(e) => {
                    let lol = e
                        .sats
                        .iter()
                        .flat_map(|s| &s.signals)
                        .filter(|o| o.loss_of_lock)
                        .count();
                    self.epochs
                        .push((e.time.tow_s(), e.station_id, e.sats.len(), lol));
                }
                DecodedItem::Message {
                    message: Message::Station(StationMessage::Arp(a)),
                    ..
                } => self.arps.push((
                    self.epochs.len(),
                    a.station_id,
                    a.pos_ecef_m,
                    a.reference_station_virtual,
                )),
                DecodedItem::Message {
                    message: Message::Station(StationMessage::ReceiverAntenna(r)),
                    ..
                } => self.receivers.push(r.receiver),
                DecodedItem::Error { .. } => self.errors += 1,
                _ => {}
            }
        }
    }

    fn decode(bytes: &[u8]) -> Stream {
        let mut s = Stream::default();
        let mut dec = RtcmDecoder::new(TimeReference::Guess(cnrtk_gnss::GpsTime::new(2400, 0.0)));
        dec.push(bytes);
        s.take(&mut dec);
        dec.flush();
        s.take(&mut dec);
        s
    }
}

fn distance_m(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// RTKLIB `convbin` on a recording: (epochs, APPROX POSITION XYZ).
fn convbin(file: &Path) -> (usize, [f64; 3]) {
    let out = file.with_extension("obs");
    let _ = std::fs::remove_file(&out);
    let status = Command::new("convbin")
        .args([
            "-r",
            "rtcm3",
            "-v",
            "3.03",
            "-tr",
            "2010/03/18",
            "06:00:00",
            "-o",
        ])
        .arg(&out)
        .arg(file)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .expect("RTKLIB convbin must be installed");
    assert!(status.success(), "convbin failed: {status}");
    let text = std::fs::read_to_string(&out).expect("convbin output");
    let epochs = text.lines().filter(|l| l.starts_with("> ")).count();
    let pos = text
        .lines()
        .find(|l| l.contains("APPROX POSITION XYZ"))
        .map(|l| {
            let v: Vec<f64> = l[..42]
                .split_whitespace()
                .filter_map(|x| x.parse().ok())
                .collect();
            [v[0], v[1], v[2]]
        })
        .expect("APPROX POSITION XYZ in the header");
    (epochs, pos)
}

/// A plain HTTP request on the admin port: status.
async fn admin_request(addr: std::net::SocketAddr, method: &str, path: &str) -> u16 {
    let mut s = TcpStream::connect(addr).await.expect("admin");
    s.write_all(
        format!(
            "{method} {path} HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
        )
        .as_bytes(),
    )
    .await
    .expect("write");
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut buf)).await;
    String::from_utf8_lossy(&buf)
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("status")
}

struct Outcome {
    leveling: &'static str,
    ours: Vec<u8>,
    gga_pos: [f64; 3],
    status: serde_json::Value,
    metrics: String,
    str2str: Option<PathBuf>,
    dir: PathBuf,
}

async fn run(leveling: &'static str, with_str2str: bool) -> Outcome {
    let dir = temp_dir(leveling);
    let scn = scenario(&dir);
    let (stations, store) =
        tokio::task::spawn_blocking(move || replay::load(&scn).expect("replay load"))
            .await
            .expect("load");
    let caster = TestCaster::start(
        &caster_toml(leveling, &phc("fleet-pw")),
        &[("UP_PW", "up-pw")],
    )
    .await;
    // The rovers start in N1 (MATA lies on the common GARR–CREU edge of
    // both networks' triangles), and are moved to N2 at 06:50.
    assert_eq!(
        admin_request(caster.admin, "POST", "/admin/pin?user=fleet&network=N1").await,
        200
    );
    let mata = ecef_to_geodetic(MATA_ECEF_M);
    let gga = Gga::from_position(mata, 21_600.0).to_sentence();
    let parsed = Gga::parse(gga.as_bytes()).expect("own GGA");
    let gga_pos = geodetic_to_ecef(Geodetic::from_degrees(
        parsed.lat_deg.expect("lat"),
        parsed.lon_deg.expect("lon"),
        parsed.ellipsoidal_height_m().expect("height"),
    ));
    let (answer, rover) = connect_rover(
        caster.ntrip,
        "VRS",
        "fleet",
        "fleet-pw",
        NtripVersion::V1,
        Some(&gga),
    )
    .await;
    assert!(matches!(answer, Answer::Stream), "{answer:?}");
    let mut rover = rover.expect("rover");
    let str2str_out = dir.join("str2str.rtcm3");
    let _ = std::fs::remove_file(&str2str_out);
    let _str2str = with_str2str.then(|| {
        Killed(
            Command::new("str2str")
                .args([
                    "-in",
                    &format!(
                        "ntrip://fleet:fleet-pw@127.0.0.1:{}/VRS",
                        caster.ntrip.port()
                    ),
                    "-p",
                    &format!("{:.8}", mata.lat_rad.to_degrees()),
                    &format!("{:.8}", mata.lon_rad.to_degrees()),
                    &format!("{:.3}", mata.height_m),
                    "-n",
                    "1000",
                    "-out",
                    &format!("file://{}", str2str_out.display()),
                ])
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("RTKLIB str2str must be installed"),
        )
    });
    // Every rover has its virtual station before the data start.
    let want = if with_str2str { 2 } else { 1 };
    for _ in 0..500 {
        let (_, s) = caster.admin_get("/status").await;
        let v: serde_json::Value = serde_json::from_str(&s).expect("json");
        if v["engine"]["vrs_rovers"].as_array().map_or(0, Vec::len) == want {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let addr = caster.ntrip.to_string();
    let replayer = std::thread::spawn(move || {
        replay::replay(
            &stations,
            &store,
            Output::Upload {
                addr,
                version: NtripVersion::V1,
                password: "up-pw".to_string(),
            },
            &ReplayOptions {
                speed: 600.0,
                ..ReplayOptions::default()
            },
        )
    });
    // Read while the data play; pin the user to N2 at 06:50.
    let mut dec = RtcmDecoder::new(TimeReference::Guess(cnrtk_gnss::GpsTime::new(2400, 0.0)));
    let mut seen = Stream::default();
    let mut used = 0;
    let mut pinned = false;
    let mut tmp = vec![0u8; 65536];
    let mut idle = 0;
    loop {
        match tokio::time::timeout(Duration::from_millis(500), rover.stream.read(&mut tmp)).await {
            Ok(Ok(0)) | Ok(Err(_)) => break,
            Ok(Ok(n)) => {
                idle = 0;
                rover.data.extend_from_slice(&tmp[..n]);
                dec.push(&rover.data[used..]);
                used = rover.data.len();
                seen.take(&mut dec);
                if !pinned && seen.epochs.last().is_some_and(|e| e.0 >= PIN_TOW_S) {
                    let code =
                        admin_request(caster.admin, "POST", "/admin/pin?user=fleet&network=N2")
                            .await;
                    assert_eq!(code, 200);
                    pinned = true;
                }
            }
            Err(_) => {
                idle += 1;
                if replayer.is_finished() && idle >= 4 {
                    break;
                }
                assert!(idle < 120, "no data for a minute");
            }
        }
    }
    let stats = replayer
        .join()
        .expect("replay thread")
        .expect("replay runs");
    assert_eq!(stats.dropped, 0, "{stats:?}");
    let (_, status) = caster.admin_get("/status").await;
    if !pinned {
        let (_, metrics) = caster.admin_get("/metrics").await;
        panic!("the virtual epochs never reached 06:50: {seen:?}\n{status}\n{metrics}");
    }
    let status: serde_json::Value = serde_json::from_str(&status).expect("json");
    let (_, metrics) = caster.admin_get("/metrics").await;
    caster.stop().await;
    Outcome {
        leveling,
        ours: rover.data,
        gga_pos,
        status,
        metrics,
        str2str: with_str2str.then_some(str2str_out),
        dir,
    }
}

/// Checks common to both runs; returns the decoded stream.
fn check_stream(o: &Outcome) -> Stream {
    let frames = valid_frames(&o.ours);
    assert_eq!(
        frames.iter().map(|(_, f)| f.len()).sum::<usize>(),
        o.ours.len(),
        "every byte is part of a CRC-valid frame"
    );
    let s = Stream::decode(&o.ours);
    assert_eq!(s.errors, 0, "every frame decodes");
    let before = s.epochs.iter().filter(|e| e.0 < PIN_TOW_S).count();
    let after = s.epochs.iter().filter(|e| e.0 > PIN_TOW_S + 60.0).count();
    assert!(
        before >= 20 && after >= 20,
        "epochs before/after the pin: {before}/{after}"
    );
    let sats: Vec<(f64, usize, usize)> = s
        .epochs
        .iter()
        .map(|e| ((e.0 - START_TOW_S) / 60.0, e.2, e.3))
        .collect();
    eprintln!(
        "leveling {}: virtual epochs (minutes after 06:00, satellites, loss-of-lock signals): {sats:?}",
        o.leveling
    );
    // The network AR converges in the first half hour of the run (the L1
    // search waits 40 epochs and for a steady float): its first fixes come
    // with fewer satellites; from 06:32 on every epoch serves 4 or more.
    assert!(
        s.epochs
            .iter()
            .filter(|e| e.0 >= START_TOW_S + 32.0 * 60.0)
            .all(|e| e.2 >= 4),
        "at least 4 satellites per epoch from 06:32"
    );
    assert!(
        !s.arps.is_empty() && s.arps[0].0 == 0,
        "1006 before the first epoch"
    );
    for (_, _, pos, virt) in &s.arps {
        assert!(*virt, "DF141 marks a virtual station");
        assert!(
            distance_m(*pos, o.gga_pos) < 1e-3,
            "1006 at the GGA position"
        );
    }
    assert!(distance_m(o.gga_pos, MATA_ECEF_M) < 0.5);
    assert!(s.receivers.iter().all(|r| r == "CNRTK VRS") && !s.receivers.is_empty());
    // RTKLIB reads every virtual epoch and the 1006 position.
    let file = o.dir.join("ours.rtcm3");
    std::fs::write(&file, &o.ours).expect("write recording");
    let (epochs, pos) = convbin(&file);
    assert_eq!(epochs, s.epochs.len(), "convbin epochs");
    assert!(
        distance_m(pos, o.gga_pos) < 1e-3,
        "convbin header position {pos:?}"
    );
    // The engine state and the rover's network after the pin.
    let e = &o.status["engine"];
    assert!(
        e["epochs_processed"].as_u64().expect("epochs") >= 170,
        "{e}"
    );
    let nets = e["networks"].as_array().expect("networks");
    assert_eq!(nets.len(), 2);
    assert!(
        nets.iter()
            .all(|n| n["stations_present"] == 3 && n["pairs"].as_u64() > Some(0)),
        "{e}"
    );
    let stations = e["stations"].as_array().expect("stations");
    assert_eq!(stations.len(), 3, "{e}");
    assert!(
        stations
            .iter()
            .all(|s| s["epochs"].as_u64() >= Some(170) && s["position_from"] == "rtcm"),
        "{e}"
    );
    let vrs = e["vrs_rovers"].as_array().expect("vrs rovers");
    assert!(
        vrs.iter()
            .all(|r| r["network"] == "N2" && r["pinned"] == "N2"),
        "{e}"
    );
    assert_eq!(o.status["pins"]["fleet"], "N2");
    for sample in [
        "cnrtk_engine_epochs_processed_total ",
        "cnrtk_network_fixed_pairs{network=\"N1\"} ",
        "cnrtk_network_leveled{network=\"N2\"} ",
        "cnrtk_engine_station_slips_total{station=\"GARR\"} ",
        "cnrtk_engine_process_seconds_count ",
        "cnrtk_vrs_delay_seconds_count ",
    ] {
        assert!(o.metrics.contains(sample), "{sample} missing in /metrics");
    }
    // A daemon with stations, networks and vrs rovers exports every kind
    // of metric: each is in the operator's list (docs/operations.md).
    let undocumented = support::undocumented_metrics(&o.metrics);
    assert!(
        undocumented.is_empty(),
        "metrics not named in docs/operations.md: {undocumented:?}"
    );
    s
}

fn station_ids(s: &Stream) -> Vec<u16> {
    let mut ids: Vec<u16> = Vec::new();
    for e in &s.epochs {
        if ids.last() != Some(&e.1) {
            ids.push(e.1);
        }
    }
    ids
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn leveled_networks_keep_the_virtual_station_through_a_pin() {
    let o = run("master", true).await;
    let s = check_stream(&o);
    let ids = station_ids(&s);
    assert_eq!(
        ids.len(),
        1,
        "one station ID before and after the pin: {ids:?}"
    );
    assert!(s.arps.iter().all(|a| a.1 == ids[0]));
    assert!(
        o.metrics
            .contains("cnrtk_vrs_network_switches_total{continuity=\"kept\"} 2"),
        "{}",
        o.metrics
    );
    // Signals keep their lock across the switch (common level).
    let lol: usize = s
        .epochs
        .iter()
        .filter(|e| (e.0 - PIN_TOW_S).abs() < 90.0)
        .map(|e| e.3)
        .sum();
    eprintln!("loss-of-lock flags within 90 s of the pin: {lol}");
    let at_pin = s
        .epochs
        .iter()
        .find(|e| e.0 >= PIN_TOW_S)
        .expect("epoch after pin");
    assert_eq!(at_pin.3, 0, "the arcs continue across the leveled switch");
    // RTKLIB's str2str as the rover received the same kind of stream.
    let path = o.str2str.as_ref().expect("str2str output");
    let bytes = std::fs::read(path).expect("str2str output");
    let covered: usize = valid_frames(&bytes).iter().map(|(_, f)| f.len()).sum();
    assert!(
        bytes.len() - covered < 1100,
        "str2str recording: {} of {} bytes in frames",
        covered,
        bytes.len()
    );
    let t = Stream::decode(&bytes);
    eprintln!(
        "str2str: {} bytes, {} epochs from {:?} to {:?} min, 1006 ids {:?}",
        bytes.len(),
        t.epochs.len(),
        t.epochs.first().map(|e| (e.0 - START_TOW_S) / 60.0),
        t.epochs.last().map(|e| (e.0 - START_TOW_S) / 60.0),
        t.arps.iter().map(|a| a.1).collect::<Vec<_>>()
    );
    assert_eq!(t.errors, 0);
    assert!(
        t.epochs.len() >= 40,
        "str2str got {} epochs",
        t.epochs.len()
    );
    let tids = station_ids(&t);
    assert_eq!(tids.len(), 1, "{tids:?}");
    let mata_gga = t.arps.first().expect("1006 for str2str").2;
    assert!(
        distance_m(mata_gga, MATA_ECEF_M) < 0.5,
        "str2str's virtual station at its -p position"
    );
    let (epochs, _) = convbin(path);
    assert!(
        epochs + 1 >= t.epochs.len() && epochs > 0,
        "convbin reads str2str's recording"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unleveled_networks_announce_a_new_station_at_a_pin() {
    let o = run("off", false).await;
    let s = check_stream(&o);
    let ids = station_ids(&s);
    assert_eq!(ids.len(), 2, "a new station ID after the pin: {ids:?}");
    // The new station is announced (1006 + 1033) before its first epoch,
    // and only after the pin.
    let first_new = s.epochs.iter().position(|e| e.1 == ids[1]).expect("new id");
    assert!(s.epochs[first_new].0 >= PIN_TOW_S);
    let announced = s.arps.iter().any(|a| a.1 == ids[1] && a.0 == first_new);
    assert!(
        announced,
        "1006 of the new station right before its first epoch"
    );
    let ids_1006: BTreeSet<u16> = s.arps.iter().map(|a| a.1).collect();
    assert_eq!(ids_1006.len(), 2);
    assert!(
        o.metrics
            .contains("cnrtk_vrs_network_switches_total{continuity=\"new_station\"} 1"),
        "{}",
        o.metrics
    );
}
