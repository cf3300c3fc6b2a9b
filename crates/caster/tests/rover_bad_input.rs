//! Bad rover input gets a clear answer and does not disturb a healthy rover
//! on the same caster: wrong password (401), a mount the user may not read
//! (401), unknown mounts (v2: 404 + sourcetable, v1: sourcetable), garbage
//! and oversized request heads (400), a head that never ends (408 after the
//! handshake timeout), a vrs mount (503 with a reason), malformed GGA
//! (counted, session kept), and the per-address connection limit.

mod support;

use std::time::Duration;

use cnrtk_proto::ntrip::NtripVersion;
use support::*;
use tokio::io::AsyncWriteExt;

fn toml(hash: &str, hash2: &str) -> String {
    format!(
        r#"
[limits]
handshake_timeout_s = 0.5
max_connections_per_address = 40

[[station]]
id = "STR17"
source = {{ file = "rtcm3/swiftnav_stromlo_2018-07-14/missing-beidou-STR17.rtcm3", rate_hz = 20.0, loop = true }}

[[station]]
id = "B"
source = {{ upload = "B", password_env = "UP_PW" }}

[[station]]
id = "C"
source = {{ upload = "C", password_env = "UP_PW" }}

[[network]]
id = "N1"
master = "STR17"
auxiliaries = ["B", "C"]

[[mount]]
name = "RELAY"
kind = "station"
station = "STR17"

[[mount]]
name = "OTHER"
kind = "station"
station = "STR17"

[[mount]]
name = "VRS"
kind = "vrs"

[[user]]
name = "good"
password_hash = "{hash}"
mounts = ["RELAY", "VRS"]

[[user]]
name = "limited"
password_hash = "{hash2}"
mounts = ["RELAY"]
"#
    )
}

const WAIT: Duration = Duration::from_secs(5);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_clear_answers_and_leave_other_rovers_alone() {
    let caster = TestCaster::start(
        &toml(&phc("good-pw"), &phc("limited-pw")),
        &[("UP_PW", "x")],
    )
    .await;
    let (answer, healthy) = connect_rover(
        caster.ntrip,
        "RELAY",
        "good",
        "good-pw",
        NtripVersion::V1,
        None,
    )
    .await;
    assert!(matches!(answer, Answer::Stream), "{answer:?}");
    let mut healthy = healthy.expect("healthy rover");
    assert!(
        healthy.read_at_least(1000, WAIT).await,
        "healthy rover receives data"
    );

    // Wrong password, both versions.
    for v in [NtripVersion::V1, NtripVersion::V2] {
        let (a, _) = connect_rover(caster.ntrip, "RELAY", "good", "nope", v, None).await;
        match a {
            Answer::Refused(text) => {
                assert!(text.contains(" 401 "), "{text}");
                assert!(text.contains("WWW-Authenticate: Basic"), "{text}");
            }
            other => panic!("wrong password answered {other:?}"),
        }
    }
    // A mount the user may not read.
    let (a, _) = connect_rover(
        caster.ntrip,
        "OTHER",
        "limited",
        "limited-pw",
        NtripVersion::V2,
        None,
    )
    .await;
    assert!(
        matches!(&a, Answer::Refused(t) if t.contains(" 401 ")),
        "{a:?}"
    );

    // Unknown mount: v2 404 with the sourcetable, v1 the sourcetable.
    let reply = raw_exchange(
        caster.ntrip,
        b"GET /NOSUCH HTTP/1.1\r\nHost: x\r\nNtrip-Version: Ntrip/2.0\r\nUser-Agent: NTRIP t\r\n\r\n",
        WAIT,
    )
    .await;
    let text = String::from_utf8_lossy(&reply);
    assert!(text.starts_with("HTTP/1.1 404 "), "{text}");
    assert!(
        text.contains("STR;RELAY;") && text.contains("ENDSOURCETABLE"),
        "{text}"
    );
    let (a, _) = connect_rover(
        caster.ntrip,
        "NOSUCH",
        "good",
        "good-pw",
        NtripVersion::V1,
        None,
    )
    .await;
    match a {
        Answer::Sourcetable(body) => assert!(body.contains("STR;RELAY;"), "{body}"),
        other => panic!("v1 unknown mount answered {other:?}"),
    }

    // Garbage and oversized heads.
    let reply = raw_exchange(caster.ntrip, b"\x00\x01garbage\xff\r\n\r\n", WAIT).await;
    assert!(
        String::from_utf8_lossy(&reply).contains(" 400 "),
        "{reply:?}"
    );
    let mut big = b"GET /RELAY HTTP/1.0\r\n".to_vec();
    for i in 0..400 {
        big.extend_from_slice(format!("X-Filler-{i}: {}\r\n", "a".repeat(40)).as_bytes());
    }
    let reply = raw_exchange(caster.ntrip, &big, WAIT).await;
    assert!(
        String::from_utf8_lossy(&reply).contains(" 400 "),
        "{:?}",
        String::from_utf8_lossy(&reply)
    );

    // A head that never ends: 408 after the handshake timeout.
    let t0 = std::time::Instant::now();
    let reply = raw_exchange(
        caster.ntrip,
        b"GET /RELAY HTTP/1.0\r\nUser-Agent: NTRIP slow\r\n",
        WAIT,
    )
    .await;
    let took = t0.elapsed();
    assert!(
        String::from_utf8_lossy(&reply).contains(" 408 "),
        "{reply:?}"
    );
    assert!(
        took >= Duration::from_millis(400) && took < Duration::from_secs(3),
        "{took:?}"
    );

    // vrs is served by the network engine: the stream starts and waits
    // for the rover's GGA (tests/vrs_faults.rs checks the GGA timeout).
    let (a, _) = connect_rover(
        caster.ntrip,
        "VRS",
        "good",
        "good-pw",
        NtripVersion::V2,
        None,
    )
    .await;
    assert!(matches!(&a, Answer::Stream), "{a:?}");

    // Malformed GGA in the stream: counted, the session is kept.
    let before = caster.metric("cnrtk_gga_malformed_total").await;
    let (_, r) = connect_rover(
        caster.ntrip,
        "RELAY",
        "good",
        "good-pw",
        NtripVersion::V1,
        None,
    )
    .await;
    let mut gga_rover = r.expect("rover");
    gga_rover
        .stream
        .write_all(b"$GPGGA,not,a,valid,sentence*00\r\n$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n")
        .await
        .expect("send GGA");
    caster
        .wait_metric("cnrtk_gga_malformed_total", |v| v >= before + 1.0)
        .await;
    caster
        .wait_metric("cnrtk_gga_received_total", |v| v >= 1.0)
        .await;
    let have = gga_rover.data.len();
    assert!(
        gga_rover.read_at_least(have + 1000, WAIT).await,
        "session kept after a malformed GGA"
    );

    // Per-address limit: 40 connections, the healthy and GGA rovers hold two.
    let mut held = Vec::new();
    for _ in 0..38 {
        held.push(
            tokio::net::TcpStream::connect(caster.ntrip)
                .await
                .expect("connect"),
        );
    }
    let mut open = 0;
    for _ in 0..500 {
        let (_, status) = caster.admin_get("/status").await;
        let v: serde_json::Value = serde_json::from_str(&status).expect("status JSON");
        open = v["connections"].as_u64().expect("connections");
        if open == 40 {
            break;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(open, 40);
    let reply = raw_exchange(caster.ntrip, b"GET / HTTP/1.0\r\n\r\n", WAIT).await;
    assert!(
        String::from_utf8_lossy(&reply).contains(" 503 "),
        "{:?}",
        String::from_utf8_lossy(&reply)
    );
    drop(held);

    // The healthy rover was never disturbed and is still fed.
    let have = healthy.data.len();
    assert!(
        healthy.read_at_least(have + 1000, WAIT).await,
        "healthy rover still receives"
    );
    assert!(caster.metric("cnrtk_handshake_errors_total").await >= 2.0);
    assert!(caster.metric("cnrtk_handshake_timeouts_total").await >= 1.0);
    assert!(caster.metric("cnrtk_auth_failures_total").await >= 3.0);
    assert_eq!(
        caster.metric("cnrtk_rover_lag_disconnects_total").await,
        0.0
    );
    caster.stop().await;
}
