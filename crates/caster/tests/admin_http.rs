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

/// A reload that changes what only a restart applies (here `[log]` and
/// `[engine]`) is applied for the rest and says so: `/status`
/// `restart_needed` names the settings and `cnrtk_config_restart_needed`
/// is 1; a users-only change does not set it, and a file back to the
/// settings the daemon started with clears it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reload_names_the_settings_that_wait_for_a_restart() {
    let text = |level: &str, deadline_s: f64, users: &[&str]| {
        let mut t = format!(
            r#"
[log]
level = "{level}"

[engine]
epoch_deadline_s = {deadline_s:?}

[[station]]
id = "STR17"
source = {{ file = "rtcm3/swiftnav_stromlo_2018-07-14/missing-beidou-STR17.rtcm3", rate_hz = 20.0, loop = true }}

[[mount]]
name = "RELAY"
kind = "station"
station = "STR17"
"#
        );
        for u in users {
            t.push_str(&format!(
                "\n[[user]]\nname = \"{u}\"\npassword_hash = \"{}\"\nmounts = [\"RELAY\"]\n",
                phc("pw")
            ));
        }
        t
    };
    let caster = TestCaster::start(&text("info", 0.5, &["a"]), &[]).await;
    assert!(restart_needed(&caster).await.is_empty());
    assert_eq!(caster.metric("cnrtk_config_restart_needed").await, 0.0);
    // Users only: applied, nothing waits.
    reload(&caster, text("info", 0.5, &["a", "b"]), 1.0).await;
    assert!(restart_needed(&caster).await.is_empty());
    assert_eq!(caster.metric("cnrtk_config_restart_needed").await, 0.0);
    // Log level and engine deadline: the log level is named (no network
    // runs an engine here, so its deadline is nothing to wait for; see
    // run.rs's unit test), the new user still applied.
    reload(&caster, text("debug", 0.8, &["a", "b", "c"]), 2.0).await;
    assert_eq!(restart_needed(&caster).await, ["log"]);
    assert_eq!(caster.metric("cnrtk_config_restart_needed").await, 1.0);
    let (a, _r) = connect_rover(caster.ntrip, "RELAY", "c", "pw", NtripVersion::V1, None).await;
    assert!(
        matches!(a, Answer::Stream),
        "user c added by the reload: {a:?}"
    );
    // Back to the settings started with: nothing waits any more.
    reload(&caster, text("info", 0.5, &["a"]), 3.0).await;
    assert!(restart_needed(&caster).await.is_empty());
    assert_eq!(caster.metric("cnrtk_config_restart_needed").await, 0.0);
    caster.stop().await;
}

/// `/status` `restart_needed`.
async fn restart_needed(caster: &TestCaster) -> Vec<String> {
    let (code, body) = caster.admin_get("/status").await;
    assert_eq!(code, 200, "{body}");
    let v: serde_json::Value = serde_json::from_str(&body).expect("status JSON");
    v["restart_needed"]
        .as_array()
        .expect("restart_needed list")
        .iter()
        .map(|s| s.as_str().expect("name").to_string())
        .collect()
}

/// Sends a new configuration and waits until it is the `n`th applied.
async fn reload(caster: &TestCaster, toml: String, n: f64) {
    caster
        .reload
        .send(config(&toml, &[]))
        .await
        .expect("reload");
    caster.wait_metric("cnrtk_reloads_total", |v| v == n).await;
}
