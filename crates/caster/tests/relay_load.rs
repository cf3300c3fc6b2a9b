//! Small load runs (the operator's tool is `examples/load.rs`): 200 NTRIP
//! 1.0 rovers on one relay mount each receive every byte of a real stream
//! while one rover that never reads is disconnected for lagging, without
//! holding the others back; the same with 600 rovers, where the station's
//! publisher shares each epoch's writes with helper threads (from 512
//! relay rovers on, `src/fanout.rs`).

mod support;

use std::time::Duration;

use support::*;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

const EPOCHS: usize = 80;
/// Relay rovers from which the publisher fans the writes out (`src/hub.rs`).
const FANOUT_ROVERS: usize = 600;

async fn rover(addr: std::net::SocketAddr, stalled: bool) -> TcpStream {
    let sock = TcpSocket::new_v4().expect("socket");
    if stalled {
        sock.set_recv_buffer_size(4096).expect("rcvbuf");
    }
    let mut s = sock.connect(addr).await.expect("connect");
    // user "load", password "load-pw"
    s.write_all(b"GET /LOAD HTTP/1.0\r\nUser-Agent: NTRIP load\r\nAuthorization: Basic bG9hZDpsb2FkLXB3\r\n\r\n")
        .await
        .expect("request");
    let mut head = [0u8; 12];
    s.read_exact(&mut head).await.expect("answer");
    assert_eq!(&head, b"ICY 200 OK\r\n");
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_hundred_rovers_get_every_byte_and_a_stalled_rover_is_dropped() {
    every_byte_and_stalled_rover_dropped(200).await;
}

/// The soft limit of open files of this process (`/proc/self/limits`).
fn open_file_limit() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/self/limits").ok()?;
    let line = text.lines().find(|l| l.starts_with("Max open files"))?;
    line.split_whitespace().nth(3)?.parse().ok()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn six_hundred_rovers_written_by_the_fanned_out_publisher_get_every_byte() {
    // Both ends of every connection are in this process, beside the other
    // tests of the file.
    let need = 4 * (FANOUT_ROVERS as u64 + 200);
    match open_file_limit() {
        Some(n) if n >= need => every_byte_and_stalled_rover_dropped(FANOUT_ROVERS).await,
        other => eprintln!(
            "SKIPPED: {FANOUT_ROVERS} relay rovers need about {need} open files, the limit is {other:?} (raise `ulimit -n`)"
        ),
    }
}

async fn every_byte_and_stalled_rover_dropped(rovers: usize) {
    let file = std::fs::read(stream_file()).expect("recording (CNRTK_DATA)");
    let (writes, _, _) = recording_writes(&file);
    let epochs: Vec<Vec<u8>> = writes[1..=EPOCHS].to_vec();
    let expected: Vec<u8> = epochs.concat();
    let toml = format!(
        r#"
[limits]
max_connections_per_address = 1000
max_connections_per_user = 1000
rover_queue_bytes = 16384
rover_max_lag_s = 1.0

[[station]]
id = "SRC"
source = {{ upload = "SRC", password_env = "UP_PW" }}

[[mount]]
name = "LOAD"
kind = "station"
station = "SRC"

[[user]]
name = "load"
password_hash = "{}"
mounts = ["LOAD"]
"#,
        phc("load-pw")
    );
    let caster = TestCaster::start(&toml, &[("UP_PW", "up")]).await;
    let mut readers = tokio::task::JoinSet::new();
    for _ in 0..rovers {
        let mut s = rover(caster.ntrip, false).await;
        let n = expected.len();
        readers.spawn(async move {
            let mut got = Vec::with_capacity(n);
            let mut buf = vec![0u8; 16 * 1024];
            while got.len() < n {
                match tokio::time::timeout(Duration::from_secs(20), s.read(&mut buf)).await {
                    Ok(Ok(k)) if k > 0 => got.extend_from_slice(&buf[..k]),
                    _ => break,
                }
            }
            got
        });
    }
    let _stalled = rover(caster.ntrip, true).await;
    caster
        .wait_metric("cnrtk_rovers{mount=\"LOAD\"}", |v| v == (rovers + 1) as f64)
        .await;
    let mut up = upload_v1(caster.ntrip, "SRC", "up").await.expect("upload");
    for e in &epochs {
        up.write_all(e).await.expect("upload");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let mut complete = 0;
    while let Some(r) = readers.join_next().await {
        let got = r.expect("reader");
        assert!(
            got == expected,
            "a rover got {} of {} bytes or different bytes",
            got.len(),
            expected.len()
        );
        complete += 1;
    }
    assert_eq!(complete, rovers);
    caster
        .wait_metric("cnrtk_rover_lag_disconnects_total", |v| v == 1.0)
        .await;
    caster.stop().await;
}
