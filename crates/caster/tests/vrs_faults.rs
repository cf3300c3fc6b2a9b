//! `vrs` mounts without data (fast): the refusals of DESIGN §2.5 / issue #7
//! item 2 and the pin endpoints of item 4, over loopback against an
//! in-process cnrtkd whose CatNet stations have configured positions (the
//! RINEX header coordinates of SOURCES.md, set A) but send nothing.
//! - a rover that sends no GGA is closed after `gga_timeout_s`, counted;
//! - a GGA 1000 km away: a v2 rover with `Ntrip-GGA` gets `403` and the
//!   reason before any stream, a v1 rover sending it in the stream is closed;
//!   both counted;
//! - `POST/DELETE /admin/pin`: 400 for bad parameters, 404 for an unknown
//!   network, 401 without the admin token; pins listed in `/status`.

mod support;

use std::time::{Duration, Instant};

use cnrtk_gnss::coord::Geodetic;
use cnrtk_proto::gga::Gga;
use cnrtk_proto::ntrip::NtripVersion;
use support::*;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

fn toml(hash: &str) -> String {
    format!(
        r#"
[admin]
listen = "127.0.0.1:0"
token_env = "ADMIN_TOKEN"

[limits]
gga_timeout_s = 1.0

[[station]]
id = "GARR"
position_ecef_m = [4796983.5767, 160309.1177, 4187340.3773]
source = {{ upload = "GARR", password_env = "UP_PW" }}

[[station]]
id = "CREU"
position_ecef_m = [4715420.3054, 273177.8809, 4271946.7957]
source = {{ upload = "CREU", password_env = "UP_PW" }}

[[station]]
id = "EBRE"
position_ecef_m = [4833520.1197, 41537.2015, 4147461.6263]
source = {{ upload = "EBRE", password_env = "UP_PW" }}

[[network]]
id = "N1"
master = "GARR"
auxiliaries = ["CREU", "EBRE"]

[[network]]
id = "N2"
master = "EBRE"
auxiliaries = ["GARR", "CREU"]

[engine]
max_distance_km = 100

[[mount]]
name = "VRS"
kind = "vrs"

[[user]]
name = "fleet"
password_hash = "{hash}"
mounts = ["VRS"]
"#
    )
}

const ENV: &[(&str, &str)] = &[("UP_PW", "up"), ("ADMIN_TOKEN", "tok-123")];

async fn caster() -> TestCaster {
    TestCaster::start(&toml(&phc("fleet-pw")), ENV).await
}

/// A GGA sentence (with CR LF) at latitude/longitude in degrees.
fn gga(lat_deg: f64, lon_deg: f64, h_m: f64) -> String {
    format!(
        "{}\r\n",
        Gga::from_position(Geodetic::from_degrees(lat_deg, lon_deg, h_m), 36_000.0).to_sentence()
    )
}

/// An HTTP request on the admin port: (status, body).
async fn admin(
    caster: &TestCaster,
    method: &str,
    path: &str,
    token: Option<&str>,
) -> (u16, String) {
    let mut s = TcpStream::connect(caster.admin)
        .await
        .expect("connect admin");
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    s.write_all(
        format!("{method} {path} HTTP/1.1\r\nHost: x\r\n{auth}Content-Length: 0\r\nConnection: close\r\n\r\n")
            .as_bytes(),
    )
    .await
    .expect("write");
    let mut buf = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut buf))
        .await
        .expect("admin answers")
        .expect("read");
    let text = String::from_utf8_lossy(&buf).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("status");
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rover_without_gga_is_closed_after_the_timeout_and_counted() {
    let caster = caster().await;
    let (answer, rover) = connect_rover(
        caster.ntrip,
        "VRS",
        "fleet",
        "fleet-pw",
        NtripVersion::V1,
        None,
    )
    .await;
    assert!(matches!(answer, Answer::Stream), "{answer:?}");
    let mut rover = rover.expect("rover");
    let t0 = Instant::now();
    assert!(
        rover.read_to_close(Duration::from_secs(10)).await,
        "caster closes the rover"
    );
    let waited = t0.elapsed();
    assert!(
        waited >= Duration::from_millis(900) && waited < Duration::from_secs(5),
        "closed after {waited:?} (gga_timeout_s = 1)"
    );
    assert!(rover.data.is_empty(), "no data without a position");
    caster
        .wait_metric("cnrtk_vrs_no_gga_total", |v| v == 1.0)
        .await;
    caster.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gga_1000_km_away_gets_the_coverage_error() {
    let caster = caster().await;
    // 1000 km north of GARR (about 9° of latitude).
    let far = gga(41.2929 + 9.0, 1.914, 600.0);
    // v2 with the position in the head: refused with the reason.
    let (answer, rover) = connect_rover(
        caster.ntrip,
        "VRS",
        "fleet",
        "fleet-pw",
        NtripVersion::V2,
        Some(far.trim_end()),
    )
    .await;
    assert!(rover.is_none());
    match answer {
        Answer::Refused(text) => {
            assert!(text.starts_with("HTTP/1.1 403"), "{text}");
            assert!(text.contains("outside coverage"), "{text}");
        }
        other => panic!("expected a 403, got {other:?}"),
    }
    caster
        .wait_metric("cnrtk_vrs_out_of_coverage_total", |v| v == 1.0)
        .await;
    // v1 sending it in the stream: the stream has started, so it is closed.
    let (answer, rover) = connect_rover(
        caster.ntrip,
        "VRS",
        "fleet",
        "fleet-pw",
        NtripVersion::V1,
        None,
    )
    .await;
    assert!(matches!(answer, Answer::Stream), "{answer:?}");
    let mut rover = rover.expect("rover");
    rover
        .stream
        .write_all(far.as_bytes())
        .await
        .expect("send GGA");
    assert!(rover.read_to_close(Duration::from_secs(5)).await, "closed");
    assert!(rover.data.is_empty());
    caster
        .wait_metric("cnrtk_vrs_out_of_coverage_total", |v| v == 2.0)
        .await;
    // A rover inside the networks (MATA) is kept open (no data: no station
    // sends anything).
    let (answer, rover) = connect_rover(
        caster.ntrip,
        "VRS",
        "fleet",
        "fleet-pw",
        NtripVersion::V1,
        None,
    )
    .await;
    assert!(matches!(answer, Answer::Stream), "{answer:?}");
    let mut rover = rover.expect("rover");
    rover
        .stream
        .write_all(gga(41.53993, 2.428859, 123.6).as_bytes())
        .await
        .expect("send GGA");
    assert!(
        !rover.read_to_close(Duration::from_millis(1500)).await,
        "kept open"
    );
    let (_, status) = caster.admin_get("/status").await;
    let status: serde_json::Value = serde_json::from_str(&status).expect("json");
    let vrs = status["engine"]["vrs_rovers"]
        .as_array()
        .expect("vrs rovers");
    assert_eq!(vrs.len(), 1, "{status}");
    let deg = vrs[0]["virtual_position_deg"].as_array().expect("position");
    assert!((deg[0].as_f64().expect("lat") - 41.53993).abs() < 1e-6);
    assert!((deg[1].as_f64().expect("lon") - 2.428859).abs() < 1e-6);
    assert_eq!(caster.metric("cnrtk_vrs_out_of_coverage_total").await, 2.0);
    caster.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pins_are_set_listed_and_removed_through_admin_http() {
    let caster = caster().await;
    let tok = Some("tok-123");
    assert_eq!(
        admin(&caster, "POST", "/admin/pin?user=fleet&network=N2", None)
            .await
            .0,
        401
    );
    assert_eq!(
        admin(
            &caster,
            "POST",
            "/admin/pin?user=fleet&network=N2",
            Some("wrong")
        )
        .await
        .0,
        401
    );
    assert_eq!(
        admin(&caster, "POST", "/admin/pin?user=fleet&network=N9", tok)
            .await
            .0,
        404
    );
    assert_eq!(
        admin(&caster, "POST", "/admin/pin?user=fleet", tok).await.0,
        400
    );
    assert_eq!(
        admin(&caster, "POST", "/admin/pin?network=N2", tok).await.0,
        400
    );
    assert_eq!(
        admin(&caster, "POST", "/admin/pin?user=a%20b&network=N2", tok)
            .await
            .0,
        400
    );
    assert_eq!(
        admin(&caster, "POST", "/admin/pin?user=fleet&network=N2&x=1", tok)
            .await
            .0,
        400
    );
    let (_, status) = caster.admin_get("/status").await;
    assert!(status.contains("\"pins\":{}"), "{status}");
    let (code, body) = admin(&caster, "POST", "/admin/pin?user=fleet&network=N2", tok).await;
    assert_eq!(code, 200, "{body}");
    let (_, status) = caster.admin_get("/status").await;
    let v: serde_json::Value = serde_json::from_str(&status).expect("json");
    assert_eq!(v["pins"]["fleet"], "N2", "{status}");
    let (code, body) = admin(&caster, "DELETE", "/admin/pin?user=fleet", tok).await;
    assert_eq!(code, 200);
    assert!(body.contains("\"was_pinned\":true"), "{body}");
    let (code, body) = admin(&caster, "DELETE", "/admin/pin?user=fleet", tok).await;
    assert_eq!(code, 200);
    assert!(body.contains("\"was_pinned\":false"), "{body}");
    let (_, status) = caster.admin_get("/status").await;
    let v: serde_json::Value = serde_json::from_str(&status).expect("json");
    assert!(v["pins"].as_object().expect("pins").is_empty(), "{status}");
    caster.stop().await;
}
