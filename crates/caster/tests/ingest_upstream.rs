//! Station ingest from upstreams that misbehave: a raw TCP source that
//! sends garbage and a corrupted frame and then vanishes in the middle of a
//! frame (the caster reconnects and no partial frame reaches a rover), NTRIP
//! v1 and v2 (chunked) upstream casters with Basic authentication, an
//! upstream that goes silent (stall timeout, reconnect), an upstream mount
//! that needs a GGA (the station's position is sent with the request and
//! then every `gga_interval_s`), and a reload whose new `[limits]` reach a
//! running station task without restarting it.

mod support;

use std::time::Duration;

use base64::Engine as _;
use cnrtk_gnss::coord::{geodetic_to_ecef, norm, sub};
use cnrtk_proto::gga::Gga;
use cnrtk_proto::ntrip::{self, NtripVersion, Parsed};
use support::*;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

const WAIT: Duration = Duration::from_secs(10);

fn toml(source: &str, hash: &str) -> String {
    format!(
        r#"
[limits]
reconnect_backoff_min_s = 0.1
reconnect_backoff_max_s = 0.2
stall_timeout_s = 0.5

[[station]]
id = "UP"
source = {source}

[[mount]]
name = "UP0"
kind = "station"
station = "UP"

[[user]]
name = "r"
password_hash = "{hash}"
mounts = ["UP0"]
"#
    )
}

/// The recording's epochs (each the bytes of its whole frames).
fn recording_epochs() -> Vec<Vec<u8>> {
    let file = std::fs::read(stream_file()).expect("recording (CNRTK_DATA)");
    let (writes, _, _) = recording_writes(&file);
    // Drop the partial bytes before the first and after the last frame.
    writes[1..writes.len() - 1].to_vec()
}

async fn rover_on(caster: &TestCaster) -> Rover {
    let (a, r) = connect_rover(caster.ntrip, "UP0", "r", "pw", NtripVersion::V1, None).await;
    assert!(matches!(a, Answer::Stream), "{a:?}");
    caster
        .wait_metric("cnrtk_rovers{mount=\"UP0\"}", |v| v == 1.0)
        .await;
    r.expect("rover")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn upstream_that_sends_garbage_and_vanishes_mid_frame_never_leaks_a_partial_frame() {
    let epochs = recording_epochs();
    let upstream = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = upstream.local_addr().expect("addr").port();
    let caster = TestCaster::start(
        &toml(&format!("{{ tcp = \"127.0.0.1:{port}\" }}"), &phc("pw")),
        &[],
    )
    .await;
    let (mut first, _) = upstream.accept().await.expect("first connection");
    let mut rover = rover_on(&caster).await;

    // Connection 1: garbage (with stray preambles), 20 epochs, a frame with
    // a broken CRC, then half of the next epoch's first frame.
    let mut expected = Vec::new();
    first
        .write_all(b"\xd3\x00garbage \xd3\xd3 not rtcm\r\n\x00\xff\xd3")
        .await
        .expect("write");
    for e in &epochs[..20] {
        first.write_all(e).await.expect("write");
        expected.extend_from_slice(e);
    }
    let mut bad = epochs[20].clone();
    let len = bad.len();
    bad[len - 1] ^= 0x55; // the epoch's last frame CRC is now wrong
    let frames_20 = valid_frames(&bad);
    for (_, f) in &frames_20 {
        expected.extend_from_slice(f);
    }
    first.write_all(&bad).await.expect("write");
    let next_frames = valid_frames(&epochs[21]);
    let first_frame = next_frames[0].1;
    let cut = &first_frame[..first_frame.len() / 2];
    first.write_all(cut).await.expect("write");
    first.flush().await.expect("flush");
    tokio::time::sleep(Duration::from_millis(100)).await;
    drop(first);

    // Connection 2: the caster reconnects; the remaining epochs.
    let (mut second, _) = tokio::time::timeout(WAIT, upstream.accept())
        .await
        .expect("caster reconnects")
        .expect("accept");
    for e in &epochs[21..60] {
        second.write_all(e).await.expect("write");
        expected.extend_from_slice(e);
    }
    assert!(
        rover.read_at_least(expected.len(), WAIT).await,
        "got {} of {}",
        rover.data.len(),
        expected.len()
    );
    assert!(
        rover.data == expected,
        "rover bytes are not exactly the whole valid frames"
    );
    let whole: usize = valid_frames(&rover.data).iter().map(|(_, f)| f.len()).sum();
    assert_eq!(whole, rover.data.len(), "rover stream is whole frames only");

    assert!(
        caster
            .metric("cnrtk_station_crc_errors_total{station=\"UP\"}")
            .await
            >= 1.0
    );
    assert!(
        caster
            .metric("cnrtk_station_bytes_skipped_total{station=\"UP\"}")
            .await
            >= 20.0
    );
    assert_eq!(
        caster
            .metric("cnrtk_station_connects_total{station=\"UP\"}")
            .await,
        2.0
    );
    assert_eq!(caster.metric("cnrtk_station_up{station=\"UP\"}").await, 1.0);
    caster.stop().await;
}

/// A fake upstream caster: checks the request, answers, streams `epochs`.
async fn fake_caster(listener: TcpListener, v2: bool, epochs: Vec<Vec<u8>>) -> String {
    let (mut s, _) = listener.accept().await.expect("accept");
    let mut head = Vec::new();
    let mut tmp = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = s.read(&mut tmp).await.expect("read");
        assert!(n > 0, "client closed during its request");
        head.extend_from_slice(&tmp[..n]);
    }
    let head = String::from_utf8_lossy(&head).into_owned();
    let expected_auth = format!(
        "Authorization: Basic {}",
        base64::engine::general_purpose::STANDARD.encode("upuser:up-secret")
    );
    if !head.contains(&expected_auth) {
        let _ = s
            .write_all(b"HTTP/1.1 401 Unauthorized\r\nContent-Length: 0\r\n\r\n")
            .await;
        return head;
    }
    if v2 {
        s.write_all(b"HTTP/1.1 200 OK\r\nNtrip-Version: Ntrip/2.0\r\nContent-Type: gnss/data\r\nTransfer-Encoding: chunked\r\n\r\n")
            .await
            .expect("write");
        // Chunks that cut frames anywhere.
        let all: Vec<u8> = epochs.concat();
        for piece in all.chunks(700) {
            let mut chunk = format!("{:x}\r\n", piece.len()).into_bytes();
            chunk.extend_from_slice(piece);
            chunk.extend_from_slice(b"\r\n");
            s.write_all(&chunk).await.expect("write");
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    } else {
        s.write_all(b"ICY 200 OK\r\n\r\n").await.expect("write");
        for e in &epochs {
            s.write_all(e).await.expect("write");
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }
    // Keep the connection open until the test ends.
    tokio::time::sleep(Duration::from_secs(30)).await;
    head
}

async fn ntrip_upstream_relays_every_frame(version: u8) {
    let epochs = recording_epochs()[..80].to_vec();
    let expected: Vec<u8> = epochs.concat();
    let upstream = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = upstream.local_addr().expect("addr").port();
    // The caster's connection waits in the listen queue; the fake caster
    // accepts it (and starts streaming) only once the rover is subscribed.
    let source = format!(
        "{{ ntrip = \"ntrip://upuser@127.0.0.1:{port}/UPSTREAM\", password_env = \"UP_PW\", version = {version} }}"
    );
    let caster = TestCaster::start(&toml(&source, &phc("pw")), &[("UP_PW", "up-secret")]).await;
    let mut rover = rover_on(&caster).await;
    let server = tokio::spawn(fake_caster(upstream, version == 2, epochs));
    assert!(
        rover.read_at_least(expected.len(), WAIT).await,
        "v{version}: got {} of {}",
        rover.data.len(),
        expected.len()
    );
    assert!(rover.data == expected, "v{version}: relayed bytes differ");
    caster.stop().await;
    server.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ntrip_v1_upstream_with_basic_auth_is_relayed() {
    ntrip_upstream_relays_every_frame(1).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ntrip_v2_chunked_upstream_is_relayed_across_chunk_boundaries() {
    ntrip_upstream_relays_every_frame(2).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn silent_upstream_is_marked_stalled_and_reconnected() {
    let upstream = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = upstream.local_addr().expect("addr").port();
    let caster = TestCaster::start(
        &toml(&format!("{{ tcp = \"127.0.0.1:{port}\" }}"), &phc("pw")),
        &[],
    )
    .await;
    let mut held: Vec<TcpStream> = Vec::new();
    for _ in 0..2 {
        let (s, _) = tokio::time::timeout(WAIT, upstream.accept())
            .await
            .expect("caster connects")
            .expect("accept");
        held.push(s);
    }
    caster
        .wait_metric("cnrtk_station_stalls_total{station=\"UP\"}", |v| v >= 1.0)
        .await;
    assert_eq!(caster.metric("cnrtk_station_up{station=\"UP\"}").await, 0.0);
    caster.stop().await;
}

/// The ECEF position of a GGA sentence.
fn gga_pos(line: &[u8]) -> [f64; 3] {
    let g = Gga::parse(line).unwrap_or_else(|e| {
        panic!(
            "not a GGA sentence ({e}): {:?}",
            String::from_utf8_lossy(line)
        )
    });
    geodetic_to_ecef(g.position().expect("GGA with a position"))
}

async fn upstream_gets_the_station_position_as_gga(version: u8) {
    let pos = [-4467102.3061, 2683039.5304, -3666949.9820];
    let upstream = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = upstream.local_addr().expect("addr").port();
    let toml = format!(
        r#"
[[station]]
id = "UP"
position_ecef_m = {pos:?}
source = {{ ntrip = "ntrip://127.0.0.1:{port}/NEEDSGGA", version = {version}, gga = true, gga_interval_s = 1.0 }}

[[mount]]
name = "UP0"
kind = "station"
station = "UP"

[[user]]
name = "r"
password_hash = "{}"
mounts = ["UP0"]
"#,
        phc("pw")
    );
    let caster = TestCaster::start(&toml, &[]).await;
    let (mut s, _) = tokio::time::timeout(WAIT, upstream.accept())
        .await
        .expect("caster connects")
        .expect("accept");
    // The request head, parsed by our server-side parser.
    let mut buf = Vec::new();
    let mut tmp = [0u8; 1024];
    let (req, mut rest) = loop {
        let n = tokio::time::timeout(WAIT, s.read(&mut tmp))
            .await
            .expect("request")
            .expect("read");
        assert!(n > 0, "caster closed before its request");
        buf.extend_from_slice(&tmp[..n]);
        if let Parsed::Complete { value, consumed } =
            ntrip::parse_request(&buf).expect("a valid request")
        {
            break (value, buf[consumed..].to_vec());
        }
    };
    assert_eq!(req.mount(), Some("NEEDSGGA"));
    let mut lines: Vec<Vec<u8>> = Vec::new();
    if version == 2 {
        let header = req.header("Ntrip-GGA").expect("Ntrip-GGA header");
        lines.push(header.as_bytes().to_vec());
        s.write_all(b"HTTP/1.1 200 OK\r\nNtrip-Version: Ntrip/2.0\r\nContent-Type: gnss/data\r\nTransfer-Encoding: chunked\r\n\r\n")
            .await
            .expect("write");
    } else {
        // The stream follows at once (a v1 head ends at its first data).
        let mut head = b"ICY 200 OK\r\n".to_vec();
        head.extend_from_slice(&recording_epochs()[0]);
        s.write_all(&head).await.expect("write");
    }
    // v1: the first GGA right after the head; then one per interval.
    let t0 = std::time::Instant::now();
    let want = 3;
    while lines.len() < want {
        while let Some(end) = rest.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = rest.drain(..=end).collect();
            lines.push(line.trim_ascii_end().to_vec());
        }
        if lines.len() >= want {
            break;
        }
        let n = tokio::time::timeout(WAIT, s.read(&mut tmp))
            .await
            .expect("periodic GGA")
            .expect("read");
        assert!(n > 0, "caster closed the upstream connection");
        rest.extend_from_slice(&tmp[..n]);
    }
    let elapsed = t0.elapsed();
    assert!(
        elapsed >= Duration::from_millis(1500) && elapsed < Duration::from_secs(5),
        "v{version}: {want} GGA in {elapsed:?} at a 1 s interval"
    );
    for line in &lines {
        let d = norm(sub(gga_pos(line), pos));
        assert!(d < 0.01, "v{version}: GGA {d} m from the station");
    }
    caster.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ntrip_v1_upstream_gets_the_station_position_as_gga() {
    upstream_gets_the_station_position_as_gga(1).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ntrip_v2_upstream_gets_the_station_position_as_gga() {
    upstream_gets_the_station_position_as_gga(2).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reload_gives_running_station_tasks_the_new_limits() {
    let upstream = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let port = upstream.local_addr().expect("addr").port();
    let text = |stall_s: f64, backoff_s: f64| {
        format!(
            r#"
[limits]
stall_timeout_s = {stall_s:?}
reconnect_backoff_min_s = {backoff_s:?}
reconnect_backoff_max_s = {backoff_s:?}

[[station]]
id = "UP"
source = {{ tcp = "127.0.0.1:{port}" }}

[[station]]
id = "F"
source = {{ file = "rtcm3/swiftnav_stromlo_2018-07-14/missing-beidou-STR17.rtcm3", rate_hz = 10.0, loop = true }}

[[mount]]
name = "UP0"
kind = "station"
station = "UP"

[[user]]
name = "r"
password_hash = "$argon2id$v=19$m=19456,t=2,p=1$Y25ydGstdGVzdC1zYWx0IQ$Xqcu4rS800Fc08iVP6Ze6i9Ynooyjj57Ay1DYpiRNWs"
mounts = ["UP0"]
"#
        )
    };
    // A silent upstream under a 60 s stall timeout and a 30 s back-off.
    let caster = TestCaster::start(&text(60.0, 30.0), &[]).await;
    let (first, _) = tokio::time::timeout(WAIT, upstream.accept())
        .await
        .expect("caster connects")
        .expect("accept");
    caster
        .wait_metric("cnrtk_station_connects_total{station=\"UP\"}", |v| v == 1.0)
        .await;
    caster
        .wait_metric("cnrtk_station_epochs_total{station=\"F\"}", |v| v >= 5.0)
        .await;
    // The new limits reach the running task: its connection stalls after
    // 0.3 s (not 60) and it reconnects after 0.1 s (not 30).
    let t0 = std::time::Instant::now();
    caster
        .reload
        .send(config(&text(0.3, 0.1), &[]))
        .await
        .expect("reload");
    caster
        .wait_metric("cnrtk_reloads_total", |v| v == 1.0)
        .await;
    caster
        .wait_metric("cnrtk_station_stalls_total{station=\"UP\"}", |v| v >= 1.0)
        .await;
    let (_second, _) = tokio::time::timeout(Duration::from_secs(5), upstream.accept())
        .await
        .expect("reconnected with the new back-off")
        .expect("accept");
    assert!(t0.elapsed() < Duration::from_secs(5), "{:?}", t0.elapsed());
    // The same task, not a restarted one: the first connection ended by
    // stalling, and the unaffected file station kept its one session.
    drop(first);
    assert_eq!(
        caster
            .metric("cnrtk_station_connects_total{station=\"F\"}")
            .await,
        1.0
    );
    caster.stop().await;
}
