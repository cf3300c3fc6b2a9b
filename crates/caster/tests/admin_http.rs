//! The admin HTTP server: `/health`, `/metrics` in the Prometheus text
//! format with per-station and per-mount samples, `/status` as JSON with
//! stations, mounts and rovers, the HTML status page, and 404 elsewhere.
//! `curl` (an independent HTTP client) reads `/metrics`.

mod support;

use std::process::Command;
use std::time::Duration;

use cnrtk_proto::ntrip::NtripVersion;
use support::*;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn admin_endpoints_report_live_state() {
    let toml = format!(
        r#"
[caster]
name = "cnrtk-test"

[[station]]
id = "STR17"
source = {{ file = "rtcm3/swiftnav_stromlo_2018-07-14/missing-beidou-STR17.rtcm3", rate_hz = 20.0, loop = true }}

[[mount]]
name = "RELAY"
kind = "station"
station = "STR17"

[[user]]
name = "u"
password_hash = "{}"
mounts = ["RELAY"]
"#,
        phc("pw")
    );
    let caster = TestCaster::start(&toml, &[]).await;
    let (a, r) = connect_rover(caster.ntrip, "RELAY", "u", "pw", NtripVersion::V1, None).await;
    assert!(matches!(a, Answer::Stream), "{a:?}");
    let mut rover = r.expect("rover");
    assert!(rover.read_at_least(2000, Duration::from_secs(5)).await);

    assert_eq!(caster.admin_get("/health").await, (200, "ok\n".to_string()));

    let out = Command::new("curl")
        .args(["-s", "-i", &format!("http://{}/metrics", caster.admin)])
        .output()
        .expect("curl must be installed");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
    assert!(
        text.to_ascii_lowercase()
            .contains("content-type: text/plain; version=0.0.4"),
        "{text}"
    );
    assert!(
        text.contains("# TYPE cnrtk_station_frames_total counter"),
        "{text}"
    );
    assert!(text.contains("cnrtk_rovers{mount=\"RELAY\"} 1\n"), "{text}");
    assert!(text.contains("cnrtk_stations_up 1\n"), "{text}");
    let frames = caster
        .metric("cnrtk_station_frames_total{station=\"STR17\"}")
        .await;
    assert!(frames > 0.0);

    // The first 1006 of the recording is in epoch 21.
    caster
        .wait_metric("cnrtk_station_epochs_total{station=\"STR17\"}", |v| {
            v >= 30.0
        })
        .await;
    let (status, body) = caster.admin_get("/status").await;
    assert_eq!(status, 200);
    let v: serde_json::Value = serde_json::from_str(&body).expect("status is JSON");
    assert_eq!(v["caster"], "cnrtk-test");
    assert_eq!(v["stations"][0]["id"], "STR17");
    assert_eq!(v["stations"][0]["up"], true);
    assert_eq!(v["stations"][0]["source"], "file");
    assert!(v["stations"][0]["frames"].as_u64().expect("frames") > 0);
    // The recording's 1006 position is learnt from the stream.
    let pos = v["stations"][0]["position_ecef_m"]
        .as_array()
        .expect("position learnt");
    assert!(
        (pos[0].as_f64().expect("x") - -4467102.3).abs() < 10.0,
        "{pos:?}"
    );
    assert_eq!(v["mounts"][0]["name"], "RELAY");
    assert_eq!(v["mounts"][0]["rovers"], 1);
    assert_eq!(v["rovers"][0]["user"], "u");
    assert_eq!(v["rovers"][0]["station"], "STR17");
    // The station's publisher writes into the relay rover's socket: what
    // it wrote counts, at least what the rover has read so far.
    let sent = v["rovers"][0]["bytes_sent"].as_u64().expect("bytes_sent");
    assert!(
        sent >= rover.data.len() as u64 && sent >= 2000,
        "bytes_sent {sent}, the rover read {}",
        rover.data.len()
    );

    let (status, page) = caster.admin_get("/").await;
    assert_eq!(status, 200);
    assert!(page.contains("<table>") && page.contains("STR17") && page.contains("RELAY"));
    assert_eq!(caster.admin_get("/nope").await.0, 404);
    caster.stop().await;
}
