//! The `near` mount: a rover is served the nearest up station to its GGA
//! position re-encoded as the mount's `format`, receives that station's
//! 1005/1006 first, is switched to the next nearest station (again
//! 1005/1006 first) when its station goes down, and to a nearer station only
//! after `dwell_s`. Two real recordings (Mount Stromlo STR17 and STR24) tell
//! the stations apart by their 1006 frames; the re-encoded observations are
//! compared with the recording's, decoded from its own MSM7 frames.

mod support;

use std::time::Duration;

use cnrtk_gnss::coord::ecef_to_geodetic;
use cnrtk_gnss::time::Calendar;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SignalCode};
use cnrtk_proto::gga::Gga;
use cnrtk_proto::message::{DecodedItem, RtcmDecoder, TimeReference};
use cnrtk_proto::ntrip::NtripVersion;
use support::*;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpListener;

const WAIT: Duration = Duration::from_secs(10);

/// The first 1006 frame of a recording.
fn position_frame(bytes: &[u8]) -> Vec<u8> {
    valid_frames(bytes)
        .into_iter()
        .map(|(_, f)| f)
        .find(|f| (u16::from(f[3]) << 4 | u16::from(f[4]) >> 4) == 1006)
        .expect("a 1006 frame")
        .to_vec()
}

fn first_frame(data: &[u8]) -> Vec<u8> {
    valid_frames(data).first().expect("a frame").1.to_vec()
}

fn msg_type(frame: &[u8]) -> u16 {
    u16::from(frame[3]) << 4 | u16::from(frame[4]) >> 4
}

/// The epochs of a stream, decoded.
fn epochs_of(bytes: &[u8]) -> Vec<ObsEpoch> {
    // The recordings are of 2018-07-14.
    let day = GpsTime::from_calendar(Calendar::new(2018, 7, 14, 12, 0, 0.0)).expect("date");
    let mut d = RtcmDecoder::new(TimeReference::Known(day));
    d.push(bytes);
    let mut out = Vec::new();
    let mut take = |d: &mut RtcmDecoder| {
        while let Some(item) = d.next_item() {
            if let DecodedItem::Epoch(e) = item {
                out.push(e);
            }
        }
    };
    take(&mut d);
    d.flush();
    take(&mut d);
    out
}

/// Pseudoranges by (satellite, signal) of an epoch.
fn ranges(e: &ObsEpoch) -> Vec<((Sat, SignalCode), f64)> {
    e.sats
        .iter()
        .flat_map(|s| {
            s.signals
                .iter()
                .filter_map(move |o| Some(((s.sat, o.code), o.pseudorange_m?)))
        })
        .collect()
}

/// A GGA sentence at an ECEF position.
fn gga_at(pos_ecef_m: [f64; 3]) -> String {
    Gga::from_position(ecef_to_geodetic(pos_ecef_m), 1.0)
        .to_sentence()
        .trim_end()
        .to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn near_serves_the_nearest_station_and_switches_when_it_goes_down() {
    let dir = data_dir().join("rtcm3/swiftnav_stromlo_2018-07-14");
    let a_bytes = std::fs::read(dir.join("missing-beidou-STR17.rtcm3")).expect("STR17");
    let b_bytes = std::fs::read(dir.join("week-rollover-STR24.rtcm3")).expect("STR24");
    let (a_epochs, _, _) = recording_writes(&a_bytes);
    let a_1006 = position_frame(&a_bytes);
    let b_1006 = position_frame(&b_bytes);
    assert_ne!(a_1006, b_1006);

    let upstream = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = upstream.local_addr().expect("addr").port();
    // A (Canberra) and B (configured 50 km away); the rover stands at A.
    let toml = format!(
        r#"
[limits]
reconnect_backoff_min_s = 5.0
reconnect_backoff_max_s = 5.0

[[station]]
id = "A"
position_ecef_m = [-4467102.3061, 2683039.5304, -3666949.9820]
source = {{ tcp = "127.0.0.1:{port}" }}

[[station]]
id = "B"
position_ecef_m = [-4430000.0, 2700000.0, -3700000.0]
source = {{ file = "rtcm3/swiftnav_stromlo_2018-07-14/week-rollover-STR24.rtcm3", rate_hz = 20.0, loop = true }}

[[mount]]
name = "NEAR"
kind = "near"
format = "msm4"
hysteresis_m = 1000.0

[[user]]
name = "r"
password_hash = "{}"
mounts = ["NEAR"]
"#,
        phc("pw")
    );
    let caster = TestCaster::start(&toml, &[]).await;
    let (mut a_src, _) = upstream.accept().await.expect("A connects");
    // A streams its first epochs (its first 1006 is in epoch 21) before the rover comes.
    for e in &a_epochs[1..25] {
        a_src.write_all(e).await.expect("write");
    }
    caster
        .wait_metric("cnrtk_station_up{station=\"A\"}", |v| v == 1.0)
        .await;
    caster
        .wait_metric("cnrtk_station_epochs_total{station=\"B\"}", |v| v >= 40.0)
        .await;

    // GGA at A (Mount Stromlo, -35.3206 S 149.0098 E).
    let gga = "$GPGGA,000001.00,3519.2363,S,14900.5861,E,1,12,0.8,760.0,M,0.0,M,,*46";
    let (a, r) = connect_rover(caster.ntrip, "NEAR", "r", "pw", NtripVersion::V2, Some(gga)).await;
    assert!(matches!(a, Answer::Stream), "{a:?}");
    let mut rover = r.expect("rover");
    assert!(rover.read_at_least(a_1006.len(), WAIT).await);
    assert_eq!(
        first_frame(&rover.data),
        a_1006,
        "the station's 1006 comes first"
    );
    for e in &a_epochs[25..35] {
        a_src.write_all(e).await.expect("write");
    }
    // A's epochs come as MSM4: the same satellites, signals and times as
    // the recording's MSM7, pseudoranges within MSM4's 2^-24 ms (0.018 m).
    let source = epochs_of(&a_epochs[25..35].concat());
    assert_eq!(source.len(), 10);
    let got = loop {
        let tail = &rover.data[a_1006.len()..];
        let whole = valid_frames(tail)
            .iter()
            .map(|(_, f)| f.len())
            .sum::<usize>()
            == tail.len();
        let got = epochs_of(tail);
        if (got.len() >= 10 && whole) || !rover.read_at_least(rover.data.len() + 1, WAIT).await {
            break got;
        }
    };
    let obs_types: Vec<u16> = valid_frames(&rover.data[a_1006.len()..])
        .iter()
        .map(|(_, f)| msg_type(f))
        .filter(|t| (1071..=1137).contains(t))
        .collect();
    assert!(!obs_types.is_empty());
    assert!(
        obs_types.iter().all(|t| t % 10 == 4),
        "a near mount of format msm4 sent {obs_types:?}"
    );
    assert_eq!(got.len(), 10, "epochs re-encoded");
    let mut compared = 0;
    for g in &got {
        let s = source
            .iter()
            .find(|s| s.time.diff_s(g.time).abs() < 1e-3)
            .expect("an epoch of the source");
        let (want_r, got_r) = (ranges(s), ranges(g));
        assert_eq!(
            got_r.iter().map(|x| x.0).collect::<Vec<_>>(),
            want_r.iter().map(|x| x.0).collect::<Vec<_>>(),
            "satellites and signals of the epoch"
        );
        for ((_, a), (_, b)) in got_r.iter().zip(&want_r) {
            assert!((a - b).abs() < 0.02, "pseudorange {a} vs {b}");
            compared += 1;
        }
    }
    assert!(compared > 100, "{compared} pseudoranges compared");
    let want = rover.data.len();

    // A goes down; the next GGA moves the rover to B, 1006 first.
    drop(a_src);
    caster
        .wait_metric("cnrtk_station_up{station=\"A\"}", |v| v == 0.0)
        .await;
    rover
        .stream
        .write_all(format!("{gga}\r\n").as_bytes())
        .await
        .expect("GGA");
    caster
        .wait_metric("cnrtk_near_switches_total", |v| v == 1.0)
        .await;
    assert!(rover.read_at_least(want + b_1006.len(), WAIT).await);
    assert_eq!(
        first_frame(&rover.data[want..]),
        b_1006,
        "B's 1006 right after the switch"
    );
    caster.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn near_switches_to_a_nearer_station_only_after_the_dwell_time() {
    let dir = data_dir().join("rtcm3/swiftnav_stromlo_2018-07-14");
    let a_bytes = std::fs::read(dir.join("missing-beidou-STR17.rtcm3")).expect("STR17");
    let b_bytes = std::fs::read(dir.join("week-rollover-STR24.rtcm3")).expect("STR24");
    let b_1006 = position_frame(&b_bytes);
    assert_ne!(position_frame(&a_bytes), b_1006);
    let a_pos = [-4467102.3061, 2683039.5304, -3666949.9820];
    let b_pos = [-4430000.0, 2700000.0, -3700000.0];
    let toml = format!(
        r#"
[[station]]
id = "A"
position_ecef_m = {a_pos:?}
source = {{ file = "rtcm3/swiftnav_stromlo_2018-07-14/missing-beidou-STR17.rtcm3", rate_hz = 20.0, loop = true }}

[[station]]
id = "B"
position_ecef_m = {b_pos:?}
source = {{ file = "rtcm3/swiftnav_stromlo_2018-07-14/week-rollover-STR24.rtcm3", rate_hz = 20.0, loop = true }}

[[mount]]
name = "NEAR"
kind = "near"
format = "msm7"
hysteresis_m = 1000.0
dwell_s = 3.0

[[user]]
name = "r"
password_hash = "{}"
mounts = ["NEAR"]
"#,
        phc("pw")
    );
    let caster = TestCaster::start(&toml, &[]).await;
    for id in ["A", "B"] {
        caster
            .wait_metric(&format!("cnrtk_station_up{{station=\"{id}\"}}"), |v| {
                v == 1.0
            })
            .await;
    }
    let (a, r) = connect_rover(
        caster.ntrip,
        "NEAR",
        "r",
        "pw",
        NtripVersion::V1,
        Some(&gga_at(a_pos)),
    )
    .await;
    assert!(matches!(a, Answer::Stream), "{a:?}");
    let mut rover = r.expect("rover");
    assert!(rover.read_at_least(20_000, WAIT).await);
    let obs_types: Vec<u16> = valid_frames(&rover.data)
        .iter()
        .map(|(_, f)| msg_type(f))
        .filter(|t| (1071..=1137).contains(t))
        .collect();
    assert!(
        !obs_types.is_empty() && obs_types.iter().all(|t| t % 10 == 7),
        "a near mount of format msm7 sent {obs_types:?}"
    );
    // The rover drives to B at once: B is 50 km nearer, but A has been
    // served for less than dwell_s.
    let t0 = std::time::Instant::now();
    let ggas = caster.metric("cnrtk_gga_received_total").await;
    let to_b = format!("{}\r\n", gga_at(b_pos));
    rover.stream.write_all(to_b.as_bytes()).await.expect("GGA");
    caster
        .wait_metric("cnrtk_gga_received_total", |v| v > ggas)
        .await;
    assert_eq!(caster.metric("cnrtk_near_switches_total").await, 0.0);
    assert!(
        t0.elapsed() < Duration::from_secs(2),
        "the check came too late"
    );
    // After the dwell time the next GGA switches it, B's 1006 first.
    // (Reading on meanwhile, so that what follows the switch is not queued
    // behind seconds of A.)
    assert!(
        !rover.read_to_close(Duration::from_millis(3200)).await,
        "the session ended"
    );
    let mark = rover.data.len();
    rover.stream.write_all(to_b.as_bytes()).await.expect("GGA");
    caster
        .wait_metric("cnrtk_near_switches_total", |v| v == 1.0)
        .await;
    assert!(rover.read_at_least(mark + 20_000, WAIT).await);
    let frames: Vec<Vec<u8>> = valid_frames(&rover.data[mark..])
        .iter()
        .map(|(_, f)| f.to_vec())
        .collect();
    assert!(frames.contains(&b_1006), "B's 1006 after the switch");
    caster.stop().await;
}
