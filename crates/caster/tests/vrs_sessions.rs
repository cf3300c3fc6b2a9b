//! Session handling of the `vrs` epoch server (issue #7, the redesign for
//! 5,000 rovers in `src/vrs.rs`: one "cnrtk-vrs" thread serves every epoch
//! to all live sessions, reads their GGA lines with non-blocking reads and
//! writes each epoch with one non-blocking write; what a socket does not
//! take is finished by the session's task within `rover_max_lag_s`).
//!
//! Real data: the CatNet stations GARR, CREU and EBRE (and MATA where two
//! networks need distinct areas) of 2010-03-18 from 06:00 GPST, 30 s, GPS
//! L1/L2 (`$CNRTK_DATA`, SOURCES.md set A), moved by whole GPS weeks to the
//! week of the wall clock (cnrtkd takes the week of GPS-only streams from
//! its clock) and uploaded into an in-process cnrtkd by cnrtk-tools' replay
//! at [`SPEED`]× real time (10 epochs a wall second). Networks as in
//! `vrs_catnet.rs`: N1 = GARR → CREU, EBRE and N2 = EBRE → GARR, CREU; the
//! GGA test uses the triangles GARR–CREU–MATA (N1) and EBRE–GARR–MATA (N2)
//! of `config/scenarios/catnet.toml`, which share only the GARR–MATA side.
//!
//! The rovers' streams are cut into RTCM frames with cnrtk-proto's
//! `FrameScanner` (CRC-24Q); a virtual epoch is the run of MSM frames up
//! to the one with DF393 (multiple message bit) clear, identified by its
//! GPS epoch time DF004 (RTCM 10403.3 §3.5.12.2, MSM header: DF002 12 bits,
//! DF003 12 bits, DF004 30 bits, DF393 1 bit). NTRIP 2.0 bodies are
//! decoded as HTTP/1.1 chunked transfer coding (RFC 9112 §7.1).
//!
//! Checked:
//! - a rover with a 2 KiB receive buffer that stops reading after its first
//!   GGA (`rover_queue_bytes` 4096, `rover_max_lag_s` 1) is disconnected
//!   (EOF once it reads again), `cnrtk_vrs_lag_disconnects_total` is 1, and
//!   the five NTRIP 1.0 and one NTRIP 2.0 rovers reading meanwhile received
//!   the same epochs, in order, without a 30 s gap, through and past the
//!   stalled rover's lifetime, in CRC-valid frames (the 2.0 body valid
//!   chunked coding);
//! - a rover that closes is removed from `/status` and `cnrtk_vrs_rovers`
//!   within a few epochs while the others keep receiving;
//! - GGA lines sent on the same connection after the first are read by the
//!   epoch server: the rover moves from N1 to N2 (`/status`, and
//!   `cnrtk_vrs_network_switches_total` = 1); sentences with a bad checksum,
//!   an over-long line and junk with a `$` are counted in
//!   `cnrtk_gga_malformed_total`, junk without one is skipped, and the
//!   session keeps receiving epochs;
//! - shutting the caster down ends an NTRIP 2.0 rover with the last chunk
//!   (`0\r\n\r\n`) and EOF, an NTRIP 1.0 rover with EOF.
//!
//! The tests run one at a time (a caster and its engine each, on a shared
//! 2-core machine).

mod support;

use std::net::SocketAddr;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use cnrtk_caster::batch::wall_clock_gpst;
use cnrtk_gnss::coord::{ecef_to_geodetic, Geodetic};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_proto::bits::BitReader;
use cnrtk_proto::chunked::ChunkedDecoder;
use cnrtk_proto::frame::FrameScanner;
use cnrtk_proto::gga::Gga;
use cnrtk_proto::ntrip::{self, Credentials, GetRequest, NtripVersion};
use cnrtk_tools::replay::{self, Output, ReplayOptions, StationData};
use support::*;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// Data seconds per wall second: ten 30 s epochs a second.
const SPEED: f64 = 300.0;
/// The loaded window, GPST.
const START: &str = "2010-03-18T06:00:00";
const END: &str = "2010-03-18T07:00:00";
/// 30 s epochs, as DF004 milliseconds.
const INTERVAL_MS: u32 = 30_000;
const WEEK_S: f64 = 604_800.0;

/// One test at a time: each runs a caster, its engine and a replay.
static SERIAL: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// The CatNet data of [`START`]–[`END`] (GARR, CREU, EBRE, MATA) and the
/// broadcast ephemerides, moved to the wall clock's GPS week; loaded once.
fn data() -> &'static (Vec<StationData>, EphemerisStore) {
    static DATA: OnceLock<(Vec<StationData>, EphemerisStore)> = OnceLock::new();
    DATA.get_or_init(|| {
        let d = data_dir().join("rinex/catnet_2010-03-18");
        let mut text = format!(
            "nav = [\"{}\"]\nstart = \"{START}\"\nend = \"{END}\"\n",
            d.join("brdc0770.10n.gz").display()
        );
        for (k, id) in ["GARR", "CREU", "EBRE", "MATA"].iter().enumerate() {
            text.push_str(&format!(
                "[[station]]\nid = \"{id}\"\nobs = \"{}\"\nstation_id = {}\n",
                d.join(format!("{id}0770.10o.gz")).display(),
                k + 1
            ));
        }
        let dir = std::env::temp_dir().join(format!("cnrtk-vrs-sessions-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let path = dir.join("catnet.toml");
        std::fs::write(&path, text).expect("write scenario");
        let scn = cnrtk_tools::scenario::load(&path).expect("scenario (CNRTK_DATA)");
        let (mut stations, store) = replay::load(&scn).expect("CatNet RINEX (CNRTK_DATA)");
        let start = scn.start.expect("window");
        let dt_s = (wall_clock_gpst().diff_s(start) / WEEK_S).round() * WEEK_S;
        let shifted = replay::shift_recording(&mut stations, &store, dt_s);
        (stations, shifted)
    })
}

fn station(id: &str) -> &'static StationData {
    data()
        .0
        .iter()
        .find(|s| s.id == id)
        .unwrap_or_else(|| panic!("{id} loaded"))
}

/// The first `epochs` epochs of `ids`, for one replay.
fn stations(ids: &[&str], epochs: usize) -> Vec<StationData> {
    ids.iter()
        .map(|id| {
            let mut s = station(id).clone();
            s.epochs.truncate(epochs);
            s
        })
        .collect()
}

/// Replays `stations` into the caster at [`SPEED`].
fn start_replay(
    caster: &TestCaster,
    stations: Vec<StationData>,
) -> JoinHandle<Result<replay::ReplayStats, replay::ReplayError>> {
    let addr = caster.ntrip.to_string();
    tokio::task::spawn_blocking(move || {
        replay::replay(
            &stations,
            &data().1,
            Output::Upload {
                addr,
                version: NtripVersion::V1,
                password: "up-pw".to_string(),
            },
            &ReplayOptions {
                speed: SPEED,
                ..ReplayOptions::default()
            },
        )
    })
}

async fn finish_replay(r: JoinHandle<Result<replay::ReplayStats, replay::ReplayError>>) {
    let stats = tokio::time::timeout(Duration::from_secs(60), r)
        .await
        .expect("the replay ends within a minute")
        .expect("replay thread")
        .expect("replay runs");
    assert_eq!(stats.dropped, 0, "{stats:?}");
}

/// The caster: `stations` uploaded, networks `nets` (id, master,
/// auxiliaries), one `vrs` mount `VRS` switching at once (100 m margin, no
/// dwell), user `fleet`; `limits` go into `[limits]`.
fn caster_toml(stations: &[&str], nets: &[(&str, &str, [&str; 2])], limits: &str) -> String {
    let mut t = format!(
        r#"
[limits]
gga_timeout_s = 20.0
max_connections_per_user = 50
{limits}

[engine]
leveling = "master"
epoch_deadline_s = 0.5
max_extrapolation_s = 60.0

[[mount]]
name = "VRS"
kind = "vrs"
format = "msm7"
arp_interval_s = 1.0
switch_margin_m = 100.0
dwell_s = 0.0

[[user]]
name = "fleet"
password_hash = "{}"
mounts = ["VRS"]
"#,
        phc("fleet-pw")
    );
    for (id, master, aux) in nets {
        t.push_str(&format!(
            "\n[[network]]\nid = \"{id}\"\nmaster = \"{master}\"\nauxiliaries = [\"{}\", \"{}\"]\n",
            aux[0], aux[1]
        ));
    }
    for id in stations {
        t.push_str(&format!(
            "\n[[station]]\nid = \"{id}\"\nsource = {{ upload = \"{id}\", password_env = \"UP_PW\" }}\n"
        ));
    }
    t
}

const CATNET: [&str; 3] = ["GARR", "CREU", "EBRE"];
const CATNET_NETS: [(&str, &str, [&str; 2]); 2] = [
    ("N1", "GARR", ["CREU", "EBRE"]),
    ("N2", "EBRE", ["GARR", "CREU"]),
];

async fn start_caster(
    stations: &[&str],
    nets: &[(&str, &str, [&str; 2])],
    limits: &str,
) -> TestCaster {
    TestCaster::start(&caster_toml(stations, nets, limits), &[("UP_PW", "up-pw")]).await
}

/// A GGA sentence with CR LF at an ECEF position.
fn gga_at(pos_ecef_m: [f64; 3]) -> String {
    let g: Geodetic = ecef_to_geodetic(pos_ecef_m);
    format!("{}\r\n", Gga::from_position(g, 21_600.0).to_sentence())
}

fn centroid(ids: &[&str]) -> [f64; 3] {
    let mut c = [0.0; 3];
    for id in ids {
        let p = station(id).arp_ecef_m;
        for i in 0..3 {
            c[i] += p[i] / ids.len() as f64;
        }
    }
    c
}

/// Inside the GARR–CREU–EBRE triangle (both CATNET networks).
fn inside_catnet() -> [f64; 3] {
    centroid(&CATNET)
}

/// A rover that connected, sent its first GGA, and is read by a task.
struct Reading {
    stop: CancellationToken,
    task: JoinHandle<Received>,
}

/// What a rover received until it stopped reading.
#[derive(Debug, Default)]
struct Received {
    /// The stream (de-chunked for NTRIP 2.0).
    data: Vec<u8>,
    /// The caster closed the connection (EOF or reset).
    closed: bool,
    /// ... with an orderly EOF.
    eof: bool,
    /// NTRIP 2.0: the body was not valid chunked coding.
    chunk_error: Option<String>,
    /// NTRIP 2.0: the last chunk (`0\r\n\r\n`) came.
    last_chunk: bool,
}

impl Reading {
    async fn stop(self) -> Received {
        self.stop.cancel();
        tokio::time::timeout(Duration::from_secs(30), self.task)
            .await
            .expect("reader stops")
            .expect("reader task")
    }

    /// Waits until the caster closes the connection.
    async fn until_closed(self, timeout: Duration) -> Received {
        let r = tokio::time::timeout(timeout, self.task).await;
        match r {
            Ok(r) => r.expect("reader task"),
            Err(_) => panic!("the caster did not close the rover within {timeout:?}"),
        }
    }
}

/// Reads `stream` until `stop` or the caster closes it.
fn read_all(
    mut stream: TcpStream,
    mut chunked: Option<ChunkedDecoder>,
    data: Vec<u8>,
    stop: CancellationToken,
) -> JoinHandle<Received> {
    tokio::spawn(async move {
        let mut r = Received {
            data,
            ..Received::default()
        };
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            let n = tokio::select! {
                _ = stop.cancelled() => break,
                n = stream.read(&mut buf) => n,
            };
            match n {
                Ok(0) => {
                    (r.closed, r.eof) = (true, true);
                    break;
                }
                Err(_) => {
                    r.closed = true;
                    break;
                }
                Ok(n) => match chunked.as_mut() {
                    Some(d) if r.chunk_error.is_none() => {
                        if let Err(e) = d.decode(&buf[..n], &mut r.data) {
                            r.chunk_error = Some(e.to_string());
                        }
                        r.last_chunk = d.is_done();
                    }
                    Some(_) => {}
                    None => r.data.extend_from_slice(&buf[..n]),
                },
            }
        }
        r
    })
}

/// Connects a rover on `VRS`, sends `gga` in the stream and starts reading.
async fn rover(addr: SocketAddr, version: NtripVersion, gga: &str) -> (Reading, RoverTx) {
    let (answer, rover) = connect_rover(addr, "VRS", "fleet", "fleet-pw", version, None).await;
    assert!(matches!(answer, Answer::Stream), "{answer:?}");
    let rover = rover.expect("rover");
    if version == NtripVersion::V2 {
        assert!(rover.chunked.is_some(), "NTRIP 2.0 stream is chunked");
    }
    let mut stream = rover.stream;
    stream.write_all(gga.as_bytes()).await.expect("send GGA");
    let std = stream.into_std().expect("std socket");
    let tx = RoverTx(std.try_clone().expect("clone socket"));
    let stream = TcpStream::from_std(std).expect("tokio socket");
    let stop = CancellationToken::new();
    let task = read_all(stream, rover.chunked, rover.data, stop.clone());
    (Reading { stop, task }, tx)
}

/// The sending side of a rover's socket (GGA lines, garbage), and closing.
struct RoverTx(std::net::TcpStream);

impl RoverTx {
    fn send(&self, bytes: &[u8]) {
        use std::io::Write as _;
        let mut s = &self.0;
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut rest = bytes;
        while !rest.is_empty() {
            match s.write(rest) {
                Ok(n) => rest = &rest[n..],
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                    assert!(Instant::now() < deadline, "rover socket stays full");
                    std::thread::sleep(Duration::from_millis(5));
                }
                Err(e) => panic!("rover send: {e}"),
            }
        }
    }

    /// Closes the connection (both directions).
    fn close(self) {
        let _ = self.0.shutdown(std::net::Shutdown::Both);
    }
}

/// A rover whose receive buffer is small (set before connecting), which
/// sends its first GGA and then reads nothing.
async fn stalled_rover(addr: SocketAddr, gga: &str) -> TcpStream {
    let sock =
        socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).expect("socket");
    sock.set_recv_buffer_size(2048).expect("SO_RCVBUF");
    sock.connect(&addr.into()).expect("connect");
    sock.set_nonblocking(true).expect("non-blocking");
    let mut stream = TcpStream::from_std(sock.into()).expect("tokio socket");
    let creds = Credentials::new("fleet", "fleet-pw");
    let host = addr.to_string();
    let mut req = Vec::new();
    ntrip::write_get(
        &mut req,
        &GetRequest {
            version: NtripVersion::V1,
            host: &host,
            mount: "VRS",
            credentials: Some(&creds),
            gga: None,
            user_agent: ntrip::AGENT,
        },
    )
    .expect("request");
    stream.write_all(&req).await.expect("send request");
    let mut head = [0u8; 12];
    tokio::time::timeout(Duration::from_secs(10), stream.read_exact(&mut head))
        .await
        .expect("caster answers")
        .expect("read");
    assert_eq!(&head, b"ICY 200 OK\r\n");
    stream.write_all(gga.as_bytes()).await.expect("send GGA");
    stream
}

/// The virtual epochs of a stream, in order: the DF004 time of each run
/// of MSM frames closed by one with DF393 = 0; and the number of MSM
/// frames of a run whose DF004 differs from the run's first.
fn epochs(data: &[u8]) -> (Vec<u32>, usize) {
    let mut scanner = FrameScanner::new();
    scanner.push(data);
    let (mut out, mut mixed) = (Vec::new(), 0);
    let mut open: Option<u32> = None;
    while let Some(f) = scanner.next_frame() {
        if !(1071..=1137).contains(&f.msg_type) {
            continue;
        }
        let mut r = BitReader::new(&f.payload);
        let (Ok(_), Ok(_), Ok(t), Ok(more)) = (r.u32(12), r.u32(12), r.u32(30), r.flag()) else {
            continue;
        };
        match open {
            Some(o) if o != t => mixed += 1,
            _ => {}
        }
        let first = *open.get_or_insert(t);
        if !more {
            out.push(first);
            open = None;
        }
    }
    (out, mixed)
}

/// Gaps in a sequence of epoch times (consecutive entries not one
/// [`INTERVAL_MS`] apart, modulo the week).
fn gaps(e: &[u32]) -> Vec<(u32, u32)> {
    e.windows(2)
        .filter(|w| w[1] != w[0] + INTERVAL_MS)
        .map(|w| (w[0], w[1]))
        .collect()
}

async fn status(caster: &TestCaster) -> serde_json::Value {
    let (code, body) = caster.admin_get("/status").await;
    assert_eq!(code, 200, "{body}");
    serde_json::from_str(&body).expect("status JSON")
}

fn vrs_rovers(status: &serde_json::Value) -> Vec<serde_json::Value> {
    status["engine"]["vrs_rovers"]
        .as_array()
        .cloned()
        .unwrap_or_default()
}

/// A metric: the sum of the samples of `name` (any labels); 0 if absent.
async fn metric_sum(caster: &TestCaster, name: &str) -> f64 {
    let (_, text) = caster.admin_get("/metrics").await;
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter_map(|l| {
            let (key, v) = l.rsplit_once(' ')?;
            let base = key.split('{').next()?;
            (base == name).then(|| v.parse::<f64>().ok())?
        })
        .sum()
}

/// Polls `cond` every 100 ms until it holds or `timeout` passes.
async fn wait_for<F, Fut>(timeout: Duration, what: &str, mut cond: F)
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = bool>,
{
    let deadline = Instant::now() + timeout;
    while !cond().await {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Epochs sent to rovers so far (all sessions).
async fn epochs_sent(caster: &TestCaster) -> f64 {
    metric_sum(caster, "cnrtk_vrs_epochs_sent_total").await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rover_that_leaves_is_removed_and_the_others_keep_receiving() {
    let _serial = SERIAL.lock().await;
    let _ = data();
    let caster = start_caster(&CATNET, &CATNET_NETS, "").await;
    let gga = gga_at(inside_catnet());
    let mut rovers = Vec::new();
    for _ in 0..3 {
        rovers.push(rover(caster.ntrip, NtripVersion::V1, &gga).await);
    }
    wait_for(Duration::from_secs(20), "3 vrs sessions", || async {
        vrs_rovers(&status(&caster).await).len() == 3
    })
    .await;
    let replay = start_replay(&caster, stations(&CATNET, 60));
    // Epochs flow to all three.
    wait_for(Duration::from_secs(60), "epochs to every rover", || async {
        vrs_rovers(&status(&caster).await)
            .iter()
            .all(|r| r["epochs"].as_u64() >= Some(3))
    })
    .await;
    let (leaving, tx) = rovers.remove(0);
    tx.close();
    let _ = leaving.stop().await;
    let sent_at_close = epochs_sent(&caster).await;
    wait_for(
        Duration::from_secs(20),
        "the session to be removed",
        || async { vrs_rovers(&status(&caster).await).len() == 2 },
    )
    .await;
    let sent_at_removal = epochs_sent(&caster).await;
    assert_eq!(
        metric_sum(&caster, "cnrtk_vrs_rovers").await,
        2.0,
        "cnrtk_vrs_rovers over the networks"
    );
    // "Within a few epochs": at most 5 epochs to each of the others.
    assert!(
        sent_at_removal - sent_at_close <= 2.0 * 5.0 + 2.0,
        "{} epochs went out before the session was removed",
        sent_at_removal - sent_at_close
    );
    // The others keep receiving.
    let before: Vec<u64> = vrs_rovers(&status(&caster).await)
        .iter()
        .map(|r| r["epochs"].as_u64().unwrap_or(0))
        .collect();
    wait_for(Duration::from_secs(30), "more epochs to the others", || {
        let before = before.clone();
        let caster = &caster;
        async move {
            let now: Vec<u64> = vrs_rovers(&status(caster).await)
                .iter()
                .map(|r| r["epochs"].as_u64().unwrap_or(0))
                .collect();
            now.len() == 2 && now.iter().zip(&before).all(|(n, b)| *n >= b + 3)
        }
    })
    .await;
    finish_replay(replay).await;
    for (r, _tx) in rovers {
        let got = r.stop().await;
        let (e, mixed) = epochs(&got.data);
        assert_eq!(mixed, 0);
        assert!(e.len() >= 10, "{} epochs", e.len());
        assert!(e.windows(2).all(|w| w[0] < w[1]), "epochs in order");
    }
    caster.stop().await;
}

/// While no epoch is published (no station streams), the epoch server
/// still reads every rover every few seconds: the GGA lines are taken and
/// a rover that left is removed, the other kept.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn while_no_epoch_comes_gga_is_read_and_a_rover_that_leaves_is_removed() {
    let _serial = SERIAL.lock().await;
    let _ = data();
    let caster = start_caster(&CATNET, &CATNET_NETS, "").await;
    let gga = gga_at(inside_catnet());
    let (staying, staying_tx) = rover(caster.ntrip, NtripVersion::V1, &gga).await;
    let (leaving, leaving_tx) = rover(caster.ntrip, NtripVersion::V2, &gga).await;
    wait_for(Duration::from_secs(20), "2 vrs sessions", || async {
        vrs_rovers(&status(&caster).await).len() == 2
    })
    .await;
    // A GGA line sent once the session runs is read by the server's idle
    // read (the session's task read the first one).
    let gga_before = metric_sum(&caster, "cnrtk_gga_received_total").await;
    staying_tx.send(gga.as_bytes());
    wait_for(
        Duration::from_secs(20),
        "the new GGA line to be read",
        || async { metric_sum(&caster, "cnrtk_gga_received_total").await > gga_before },
    )
    .await;
    assert_eq!(epochs_sent(&caster).await, 0.0, "no station streams");
    leaving_tx.close();
    let _ = leaving.stop().await;
    wait_for(
        Duration::from_secs(20),
        "the session of the rover that left to be removed",
        || async { vrs_rovers(&status(&caster).await).len() == 1 },
    )
    .await;
    // The one that stayed is still there a read later.
    tokio::time::sleep(Duration::from_secs(6)).await;
    assert_eq!(vrs_rovers(&status(&caster).await).len(), 1);
    let _ = staying.stop().await;
    caster.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_rover_is_dropped_for_lagging_and_the_others_lose_nothing() {
    let _serial = SERIAL.lock().await;
    let _ = data();
    // The smallest queue (the server's send buffer is then 4 KiB) and a
    // 1 s lag limit: the stalled rover's socket fills in a few seconds.
    let caster = start_caster(
        &CATNET,
        &CATNET_NETS,
        "rover_queue_bytes = 4096\nrover_max_lag_s = 1.0",
    )
    .await;
    let gga = gga_at(inside_catnet());
    let mut readers = Vec::new();
    for k in 0..6 {
        let v = if k == 5 {
            NtripVersion::V2
        } else {
            NtripVersion::V1
        };
        readers.push((v, rover(caster.ntrip, v, &gga).await));
    }
    let mut stalled = stalled_rover(caster.ntrip, &gga).await;
    wait_for(Duration::from_secs(20), "7 vrs sessions", || async {
        vrs_rovers(&status(&caster).await).len() == 7
    })
    .await;
    let replay = start_replay(&caster, stations(&CATNET, 110));
    wait_for(
        Duration::from_secs(60),
        "the stalled rover's lag disconnect",
        || async { metric_sum(&caster, "cnrtk_vrs_lag_disconnects_total").await >= 1.0 },
    )
    .await;
    wait_for(
        Duration::from_secs(20),
        "the stalled session to go",
        || async { vrs_rovers(&status(&caster).await).len() == 6 },
    )
    .await;
    let skipped = metric_sum(&caster, "cnrtk_vrs_epochs_skipped_total").await;
    // The stalled rover reads again: what was queued, then the end.
    let mut got = Vec::new();
    let closed = tokio::time::timeout(Duration::from_secs(20), stalled.read_to_end(&mut got))
        .await
        .is_ok();
    assert!(closed, "the stalled rover's connection was not closed");
    let (stalled_epochs, mixed) = epochs(&got);
    assert_eq!(mixed, 0);
    finish_replay(replay).await;
    // Let the last epoch go out, then stop reading.
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut last = epochs_sent(&caster).await;
    loop {
        tokio::time::sleep(Duration::from_millis(500)).await;
        let now = epochs_sent(&caster).await;
        if now == last {
            break;
        }
        last = now;
        assert!(Instant::now() < deadline, "the epochs never settled");
    }
    let lag = metric_sum(&caster, "cnrtk_vrs_lag_disconnects_total").await;
    let mut streams = Vec::new();
    for (v, (r, _tx)) in readers {
        let got = r.stop().await;
        assert!(!got.closed, "a reading rover ({v:?}) was disconnected");
        if v == NtripVersion::V2 {
            assert_eq!(
                got.chunk_error, None,
                "NTRIP 2.0 body is valid chunked coding"
            );
        }
        let (e, mixed) = epochs(&got.data);
        assert_eq!(mixed, 0);
        assert_eq!(
            valid_frames(&got.data)
                .iter()
                .map(|f| f.1.len())
                .sum::<usize>(),
            got.data.len(),
            "every byte is part of a CRC-valid frame"
        );
        streams.push((v, e));
    }
    caster.stop().await;
    eprintln!(
        "stalled rover: {} bytes, {} epochs ({:?}..{:?}); skipped {skipped}, lag disconnects {lag}; others: {} epochs each",
        got.len(),
        stalled_epochs.len(),
        stalled_epochs.first(),
        stalled_epochs.last(),
        streams[0].1.len()
    );
    assert_eq!(lag, 1.0, "one lag disconnect");
    assert!(
        !stalled_epochs.is_empty(),
        "the stalled rover was served first"
    );
    let reference = &streams[0].1;
    for (v, e) in &streams {
        assert_eq!(
            e, reference,
            "{v:?} rover's epochs differ from the first rover's"
        );
    }
    assert_eq!(
        gaps(reference),
        vec![],
        "gaps in the epochs of the reading rovers"
    );
    // The stalled rover's lifetime is inside theirs, and what it got is
    // in their order.
    let first = reference
        .iter()
        .position(|t| *t == stalled_epochs[0])
        .expect("the stalled rover's first epoch went to the others");
    let mut it = reference[first..].iter();
    assert!(
        stalled_epochs.iter().all(|t| it.any(|r| r == t)),
        "the stalled rover's epochs are in the others' order"
    );
    let stalled_last = *stalled_epochs.last().expect("epochs");
    assert!(
        reference.iter().filter(|t| **t > stalled_last).count() >= 10,
        "the others went on well past the stalled rover"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn gga_read_by_the_server_moves_the_rover_to_another_network_and_bad_lines_are_counted() {
    let _serial = SERIAL.lock().await;
    let _ = data();
    let nets = [
        ("N1", "GARR", ["CREU", "MATA"]),
        ("N2", "EBRE", ["GARR", "MATA"]),
    ];
    let four = ["GARR", "CREU", "EBRE", "MATA"];
    let caster = start_caster(&four, &nets, "").await;
    let in_n1 = centroid(&["GARR", "CREU", "MATA"]);
    let in_n2 = centroid(&["EBRE", "GARR", "MATA"]);
    let (reader, tx) = rover(caster.ntrip, NtripVersion::V1, &gga_at(in_n1)).await;
    wait_for(Duration::from_secs(20), "the vrs session", || async {
        vrs_rovers(&status(&caster).await).len() == 1
    })
    .await;
    let replay = start_replay(&caster, stations(&four, 80));
    wait_for(Duration::from_secs(60), "epochs from N1", || async {
        let r = vrs_rovers(&status(&caster).await);
        r.len() == 1 && r[0]["network"] == "N1" && r[0]["epochs"].as_u64() >= Some(3)
    })
    .await;
    let malformed0 = metric_sum(&caster, "cnrtk_gga_malformed_total").await;
    let received0 = metric_sum(&caster, "cnrtk_gga_received_total").await;
    // Garbage without a sentence, a sentence with a wrong checksum, an
    // over-long line, then the position in N2 (and once more).
    let mut bad_checksum = gga_at(in_n2);
    let star = bad_checksum.rfind('*').expect("checksum");
    bad_checksum.replace_range(star + 1..star + 3, "00");
    let n2 = gga_at(in_n2);
    let long = format!("$GPGGA,{}\r\n", "9".repeat(400));
    tx.send(b"\x00\xd3\x00\x13\xff garbage without a sentence\r\n");
    tx.send(bad_checksum.as_bytes());
    tx.send(b"$GPGGA,garbage,,,*7F\r\n");
    tx.send(long.as_bytes());
    tx.send(n2.as_bytes());
    let sent_malformed = 3.0;
    wait_for(Duration::from_secs(30), "the switch to N2", || async {
        let r = vrs_rovers(&status(&caster).await);
        r.len() == 1 && r[0]["network"] == "N2"
    })
    .await;
    let r = vrs_rovers(&status(&caster).await);
    assert!(r[0]["switches"].as_u64() >= Some(1), "{r:?}");
    let epochs_at_switch = r[0]["epochs"].as_u64().unwrap_or(0);
    tx.send(b"\xff\xfe$\xd3\r\n");
    tx.send(n2.as_bytes());
    let switches = metric_sum(&caster, "cnrtk_vrs_network_switches_total").await;
    assert_eq!(switches, 1.0, "cnrtk_vrs_network_switches_total");
    // The session keeps receiving epochs.
    wait_for(
        Duration::from_secs(30),
        "epochs after the switch",
        || async {
            let r = vrs_rovers(&status(&caster).await);
            r.len() == 1 && r[0]["epochs"].as_u64() >= Some(epochs_at_switch + 3)
        },
    )
    .await;
    let malformed = metric_sum(&caster, "cnrtk_gga_malformed_total").await - malformed0;
    let received = metric_sum(&caster, "cnrtk_gga_received_total").await - received0;
    finish_replay(replay).await;
    let got = reader.stop().await;
    assert!(!got.closed, "the rover was disconnected");
    caster.stop().await;
    let (e, mixed) = epochs(&got.data);
    eprintln!(
        "GGA rover: {} epochs, malformed {malformed}, received {received}",
        e.len()
    );
    assert_eq!(mixed, 0);
    assert!(e.windows(2).all(|w| w[0] < w[1]), "epochs in order");
    // The bad checksum, the bad sentence, the over-long line, and "$\xd3"
    // after the switch.
    assert_eq!(malformed, sent_malformed + 1.0, "cnrtk_gga_malformed_total");
    assert_eq!(received, 2.0, "cnrtk_gga_received_total");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_ends_v2_rovers_with_the_last_chunk_and_v1_rovers_with_eof() {
    let _serial = SERIAL.lock().await;
    let _ = data();
    let caster = start_caster(&CATNET, &CATNET_NETS, "").await;
    let gga = gga_at(inside_catnet());
    let (v1, _tx1) = rover(caster.ntrip, NtripVersion::V1, &gga).await;
    let (v2, _tx2) = rover(caster.ntrip, NtripVersion::V2, &gga).await;
    let replay = start_replay(&caster, stations(&CATNET, 60));
    wait_for(Duration::from_secs(60), "epochs to both rovers", || async {
        let r = vrs_rovers(&status(&caster).await);
        r.len() == 2 && r.iter().all(|r| r["epochs"].as_u64() >= Some(3))
    })
    .await;
    finish_replay(replay).await;
    caster.stop().await;
    let a = v1.until_closed(Duration::from_secs(20)).await;
    let b = v2.until_closed(Duration::from_secs(20)).await;
    assert!(a.eof, "NTRIP 1.0 rover: EOF");
    assert_eq!(
        b.chunk_error, None,
        "NTRIP 2.0 body is valid chunked coding"
    );
    assert!(
        b.last_chunk,
        "NTRIP 2.0 rover: the last chunk 0\\r\\n\\r\\n"
    );
    assert!(b.eof, "NTRIP 2.0 rover: EOF after the last chunk");
    for d in [&a.data, &b.data] {
        let (e, mixed) = epochs(d);
        assert_eq!(mixed, 0);
        assert!(e.len() >= 3, "{} epochs", e.len());
    }
}
