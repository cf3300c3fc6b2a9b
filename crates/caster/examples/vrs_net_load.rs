//! Over-the-network `vrs` load benchmark (issue #7): `cnrtkd` (the release
//! binary, a separate process) on loopback serves a `vrs` mount from the
//! CatNet networks N1 = GARR → CREU, EBRE and N2 = EBRE → GARR, CREU
//! (`config/scenarios/catnet.toml`, 2010-03-18); this program uploads the
//! three stations into it (cnrtk-tools' `StationEncoder`, NTRIP v1
//! `SOURCE`, data moved by whole GPS weeks to the wall clock's week as the
//! e2e suite does), and connects N NTRIP rovers to the mount, each sending
//! its own moving GGA (start within ±5 km of MATA, 10 m/s east, one GGA a
//! second, the rovers' seconds spread evenly). The rovers connect from
//! tokio tasks, then one thread runs them all from one epoll set (mio),
//! sleeping `--poll-gap-ms` (1 ms) after a wake-up that found data, as the
//! relay load tool does: on loopback the writer pays for waking the
//! reader, which a real fleet of rovers elsewhere would not cost it.
//!
//! Phases: warm-up (06:00–07:00 data at 20 epochs a second, no rovers:
//! network AR fixes); a baseline of `--baseline` epochs at the paced rate
//! without rovers (the engine's own CPU per epoch); the rovers connect;
//! then `--epochs` epochs at the paced rate, one 30 s CatNet epoch per
//! wall second by default (`--period-ms`).
//!
//! Delay of an epoch at a rover: from the moment the last station's epoch
//! was written into cnrtkd's upload sockets ("epoch completion", a
//! superset of the engine's time) to the receipt of the last byte of that
//! epoch's last MSM frame (DF393 = 0) at the rover. CPU per rover-epoch is
//! cnrtkd's utime + stime (`/proc/PID/stat`) over the measured epochs, less
//! the baseline's per-epoch engine CPU, over rovers × epochs; memory per
//! rover is cnrtkd's RSS with the rovers connected minus before, over N.
//! Prints one JSON line.
//!
//! `cargo build --release -p cnrtk-caster --bin cnrtkd --example vrs_net_load`
//! then `target/release/examples/vrs_net_load --rovers 1000 --epochs 30`.

use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream as StdTcpStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use cnrtk_caster::batch::wall_clock_gpst;
use cnrtk_gnss::coord::{ecef_to_geodetic, enu_to_ecef};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::{GpsTime, ObsEpoch};
use cnrtk_proto::frame::FrameScanner;
use cnrtk_proto::gga::Gga;
use cnrtk_proto::msm::MsmKind;
use cnrtk_proto::ntrip::{
    self, Credentials, GetRequest, NtripVersion, Parsed, ServerReply, SourceRequest,
};
use cnrtk_tools::replay::{self, ReplayOptions, StationEncoder};
use cnrtk_tools::scenario::{self, parse_gpst};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::{mpsc, Semaphore};

const WEEK_S: f64 = 604_800.0;
const MOUNT: &str = "CNRTK_VRS";
const USER: &str = "fleet1";
/// The password of the hash in `config/minimal.toml`.
const PASSWORD: &str = "fleet1-example";
const HASH: &str = "$argon2id$v=19$m=19456,t=2,p=1$LiE7hKb/woZnt3FXQfDilA$llKQW8FMhoV8xsqbbnHeH2g0Zhtlayufn8sfHZLMCFs";
const UPLOAD_PW: &str = "up";
const START: &str = "2010-03-18T06:00:00";
/// Data seconds of warm-up before the measured epochs.
const WARM_UP_S: f64 = 3600.0;
const INTERVAL_S: f64 = 30.0;

#[derive(Debug, Clone)]
struct Args {
    rovers: usize,
    epochs: usize,
    baseline: usize,
    period: Duration,
    port: u16,
    cnrtkd: PathBuf,
    /// The rover thread's sleep after a wake-up that found data.
    poll_gap: Duration,
}

fn parse_args() -> anyhow::Result<Args> {
    let exe = std::env::current_exe()?;
    // target/release/examples/vrs_net_load → target/release/cnrtkd
    let default_cnrtkd = exe
        .parent()
        .and_then(|p| p.parent())
        .map(|p| p.join("cnrtkd"))
        .unwrap_or_else(|| PathBuf::from("cnrtkd"));
    let mut a = Args {
        rovers: 100,
        epochs: 30,
        baseline: 5,
        period: Duration::from_millis(1000),
        port: 24_101,
        cnrtkd: default_cnrtkd,
        poll_gap: Duration::from_millis(1),
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || it.next().ok_or_else(|| anyhow!("{k} needs a value"));
        match k.as_str() {
            "--rovers" => a.rovers = v()?.parse()?,
            "--epochs" => a.epochs = v()?.parse()?,
            "--baseline" => a.baseline = v()?.parse()?,
            "--period-ms" => a.period = Duration::from_millis(v()?.parse()?),
            "--port" => a.port = v()?.parse()?,
            "--cnrtkd" => a.cnrtkd = PathBuf::from(v()?),
            "--poll-gap-ms" => a.poll_gap = Duration::from_millis(v()?.parse()?),
            other => bail!(
                "unknown argument {other}; use --rovers N --epochs K [--baseline B] [--period-ms MS] [--poll-gap-ms MS] [--port P] [--cnrtkd PATH]"
            ),
        }
    }
    Ok(a)
}

fn config(port: u16, rovers: usize) -> String {
    let station = |id: &str| {
        format!("[[station]]\nid = \"{id}\"\nsource = {{ upload = \"{id}\", password_env = \"UP_PW\" }}\n")
    };
    format!(
        r#"[caster]
listen = ["127.0.0.1:{port}"]
admin_listen = "127.0.0.1:{admin}"

[log]
level = "warn"

[limits]
max_connections = {max}
max_connections_per_user = {max}
max_connections_per_address = {max}
gga_timeout_s = 60.0

[engine]
leveling = "master"
root_network = "N1"
epoch_deadline_s = 0.5

{}{}{}
[[network]]
id = "N1"
master = "GARR"
auxiliaries = ["CREU", "EBRE"]

[[network]]
id = "N2"
master = "EBRE"
auxiliaries = ["GARR", "CREU"]

[[mount]]
name = "{MOUNT}"
kind = "vrs"
format = "msm7"

[[user]]
name = "{USER}"
password_hash = "{HASH}"
mounts = ["{MOUNT}"]
"#,
        station("GARR"),
        station("CREU"),
        station("EBRE"),
        admin = port + 1,
        max = rovers + 100,
    )
}

/// utime + stime of a process, seconds.
fn cpu_s(pid: u32) -> f64 {
    let Ok(s) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
        return f64::NAN;
    };
    // Fields after the parenthesised command name.
    let rest = s.rsplit_once(')').map_or("", |r| r.1);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| {
        f.get(i)
            .and_then(|x| x.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    // utime, stime are fields 14 and 15 (1-based): 12 and 13 after ')'.
    (tick(11) + tick(12)) / 100.0
}

/// Resident set of a process, KiB.
fn rss_kib(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(f64::NAN)
}

fn load_avg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

/// Kills cnrtkd when dropped.
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// One upload connection (NTRIP v1 `SOURCE`).
fn source(addr: SocketAddr, mount: &str) -> anyhow::Result<StdTcpStream> {
    let mut s = StdTcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_nodelay(true)?;
    let mut head = Vec::new();
    let host = addr.to_string();
    let creds = Credentials::new(mount, UPLOAD_PW);
    ntrip::write_source(
        &mut head,
        &SourceRequest {
            version: NtripVersion::V1,
            host: &host,
            mount,
            credentials: &creds,
            ntrip_str: None,
            agent: ntrip::AGENT,
        },
    )?;
    s.write_all(&head)?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut buf = Vec::new();
    let mut chunk = [0u8; 512];
    loop {
        let n = s.read(&mut chunk)?;
        if n == 0 {
            bail!(
                "upload {mount} refused: {:?}",
                String::from_utf8_lossy(&buf)
            );
        }
        buf.extend_from_slice(&chunk[..n]);
        match ntrip::parse_source_response(&buf)? {
            Parsed::Complete {
                value: ServerReply::SourceAccepted { .. },
                ..
            } => break,
            Parsed::Complete { .. } => bail!("upload {mount} refused"),
            Parsed::Incomplete => {}
        }
    }
    s.set_read_timeout(None)?;
    Ok(s)
}

/// What the uploader tells the main task.
#[derive(Debug)]
enum Phase {
    WarmedUp,
    BaselineDone,
    Done,
}

/// Epoch (GPS time of week, ms) → when its last station's bytes were written.
type Completion = Arc<Mutex<BTreeMap<u32, Instant>>>;

/// Plays the stations: warm-up fast, then `baseline` paced epochs, waits for
/// `go`, then `epochs` paced epochs (completion times recorded).
#[allow(clippy::too_many_arguments)]
fn upload(
    addr: SocketAddr,
    stations: Vec<replay::StationData>,
    store: EphemerisStore,
    start: GpsTime,
    args: Args,
    completion: Completion,
    tx: mpsc::Sender<Phase>,
    mut go: mpsc::Receiver<()>,
) -> anyhow::Result<()> {
    let mut socks = Vec::new();
    let mut encs = Vec::new();
    for st in &stations {
        socks.push(source(addr, &st.id)?);
        encs.push(StationEncoder::new(st, MsmKind::Msm7)?);
    }
    // Epochs merged by time: key = ms after start.
    let mut by_time: BTreeMap<i64, Vec<(usize, &ObsEpoch)>> = BTreeMap::new();
    for (i, st) in stations.iter().enumerate() {
        for e in &st.epochs {
            let k = (e.time.diff_s(start) * 1000.0).round() as i64;
            by_time.entry(k).or_default().push((i, e));
        }
    }
    let opts = ReplayOptions::default();
    let warm_end_ms = (WARM_UP_S * 1000.0) as i64;
    let mut baseline_left = args.baseline;
    let mut measured_left = args.epochs;
    let (mut told_warm, mut told_baseline) = (false, false);
    let mut next = Instant::now();
    for (k, group) in &by_time {
        let warm = *k < warm_end_ms;
        if warm {
            std::thread::sleep(Duration::from_millis(50));
        } else {
            if !told_warm {
                told_warm = true;
                tx.blocking_send(Phase::WarmedUp)?;
                go.blocking_recv();
                next = Instant::now();
            }
            if baseline_left == 0 && !told_baseline {
                // Baseline over: wait for the rovers.
                told_baseline = true;
                tx.blocking_send(Phase::BaselineDone)?;
                go.blocking_recv();
                next = Instant::now();
            }
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            }
            next += args.period;
        }
        let mut tow_ms = 0;
        for &(i, e) in group {
            let p = encs[i].encode(e, &store, 0.0, 0, &opts);
            socks[i].write_all(&p.bytes)?;
            tow_ms = (e.time.tow_s() * 1000.0).round() as u32;
        }
        let done = Instant::now();
        if !warm {
            if baseline_left > 0 {
                baseline_left -= 1;
            } else {
                if let Ok(mut c) = completion.lock() {
                    c.insert(tow_ms, done);
                }
                measured_left -= 1;
                if measured_left == 0 {
                    break;
                }
            }
        }
    }
    tx.blocking_send(Phase::Done)?;
    // Keep the sockets a moment so that the last epoch is not cut.
    std::thread::sleep(Duration::from_millis(500));
    Ok(())
}

/// `len` bits at bit `start` of `p`, MSB first.
fn bits(p: &[u8], start: usize, len: usize) -> u64 {
    let mut v = 0u64;
    for b in start..start + len {
        let byte = p.get(b / 8).copied().unwrap_or(0);
        v = (v << 1) | u64::from((byte >> (7 - b % 8)) & 1);
    }
    v
}

/// What one rover saw.
#[derive(Debug, Default)]
struct RoverLog {
    /// (GPS time of week of the epoch, ms; receipt of its last byte).
    epochs: Vec<(u32, Instant)>,
    bytes: u64,
    error: Option<String>,
}

/// The moving GGA of rover `i`: start within ±5 km of MATA, 10 m/s east
/// (wrapping within the ±5 km square), `s` seconds after `t0`.
fn gga_line(i: usize, mata: [f64; 3], s: f64) -> String {
    let origin = ecef_to_geodetic(mata);
    let e0 = ((i * 7919) % 10_000) as f64 - 5000.0;
    let n0 = ((i * 104_729) % 10_000) as f64 - 5000.0;
    let e = (e0 + 10.0 * s + 5000.0).rem_euclid(10_000.0) - 5000.0;
    let d = enu_to_ecef(origin, [e, n0, 0.0]);
    let p = ecef_to_geodetic([mata[0] + d[0], mata[1] + d[1], mata[2] + d[2]]);
    let mut line = Gga::from_position_at(p, wall_clock_gpst()).to_sentence();
    if !line.ends_with('\n') {
        line.push_str("\r\n");
    }
    line
}

/// One connected rover: its socket, and the stream bytes that came with
/// the `200` reply.
struct Connected {
    stream: StdTcpStream,
    first_bytes: Vec<u8>,
}

/// Connects rover `i` and sends its request with its first GGA (NTRIP v1).
async fn connect_rover(
    i: usize,
    addr: SocketAddr,
    mata: [f64; 3],
    t0: Instant,
    connect: Arc<Semaphore>,
    connected: Arc<AtomicUsize>,
) -> Result<Connected, String> {
    let _permit = connect.acquire().await;
    let mut stream = match tokio::time::timeout(
        Duration::from_secs(30),
        tokio::net::TcpStream::connect(addr),
    )
    .await
    {
        Ok(Ok(s)) => s,
        Ok(Err(e)) => return Err(format!("connect: {e}")),
        Err(_) => return Err("connect timeout".into()),
    };
    let _ = stream.set_nodelay(true);
    let mut head = Vec::new();
    let host = addr.to_string();
    let creds = Credentials::new(USER, PASSWORD);
    let first = gga_line(i, mata, t0.elapsed().as_secs_f64());
    ntrip::write_get(
        &mut head,
        &GetRequest {
            version: NtripVersion::V1,
            host: &host,
            mount: MOUNT,
            credentials: Some(&creds),
            gga: Some(first.as_str()),
            user_agent: ntrip::AGENT,
        },
    )
    .map_err(|e| format!("request: {e}"))?;
    stream
        .write_all(&head)
        .await
        .map_err(|_| "write request".to_string())?;
    let mut buf = vec![0u8; 8192];
    let mut acc = Vec::new();
    let data_start = loop {
        let n = match tokio::time::timeout(Duration::from_secs(60), stream.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => n,
            _ => return Err("no answer".into()),
        };
        acc.extend_from_slice(&buf[..n]);
        match ntrip::parse_response(&acc) {
            Ok(Parsed::Complete {
                value: ServerReply::Stream { .. },
                consumed,
            }) => break consumed,
            Ok(Parsed::Incomplete) => {}
            other => {
                return Err(format!(
                    "refused: {other:?} {:?}",
                    String::from_utf8_lossy(&acc)
                ))
            }
        }
    };
    connected.fetch_add(1, Ordering::Relaxed);
    let stream = stream.into_std().map_err(|e| format!("into_std: {e}"))?;
    Ok(Connected {
        stream,
        first_bytes: acc[data_start..].to_vec(),
    })
}

/// Finds the epochs in a rover's stream: the GPS MSM's time of week, and
/// the last MSM frame of the epoch (DF393 = 0).
#[derive(Default)]
struct EpochScanner {
    scanner: FrameScanner,
    gps_tow: Option<u32>,
}

impl EpochScanner {
    fn push(&mut self, bytes: &[u8], log: &mut RoverLog, at: Instant) {
        log.bytes += bytes.len() as u64;
        self.scanner.push(bytes);
        while let Some(f) = self.scanner.next_frame() {
            let p = &f.payload;
            if (1071..=1077).contains(&f.msg_type) {
                self.gps_tow = Some(bits(p, 24, 30) as u32);
            }
            let msm = (1071..=1137).contains(&f.msg_type) && (1..=7).contains(&(f.msg_type % 10));
            if msm && bits(p, 54, 1) == 0 {
                if let Some(t) = self.gps_tow.take() {
                    log.epochs.push((t, at));
                }
            }
        }
    }
}

/// Runs every connected rover on this one thread from one epoll set (mio)
/// until `stop`: reads their streams (receipt time of each epoch's last
/// byte) and sends each rover's moving GGA once a second, the rovers'
/// seconds spread evenly. After a wake-up that found data the thread
/// sleeps `gap` before it polls again, so a burst of thousands of writes
/// costs it tens of wake-ups rather than one each (on loopback the writer
/// pays for waking the reader). A receipt is late by up to the gap and the
/// loop's own time, never early.
fn fleet(
    rovers: Vec<(usize, Connected)>,
    mata: [f64; 3],
    t0: Instant,
    gap: Duration,
    stop: &std::sync::atomic::AtomicBool,
) -> anyhow::Result<Vec<(usize, RoverLog)>> {
    use mio::{Events, Interest, Poll, Token};
    let mut poll = Poll::new()?;
    let n = rovers.len();
    let mut socks = Vec::with_capacity(n);
    let mut logs = Vec::with_capacity(n);
    let mut scanners: Vec<EpochScanner> = Vec::with_capacity(n);
    let start = Instant::now();
    for (k, (i, c)) in rovers.into_iter().enumerate() {
        c.stream.set_nonblocking(true)?;
        let mut m = mio::net::TcpStream::from_std(c.stream);
        poll.registry()
            .register(&mut m, Token(k), Interest::READABLE)?;
        socks.push(m);
        let mut log = RoverLog::default();
        let mut sc = EpochScanner::default();
        sc.push(&c.first_bytes, &mut log, start);
        logs.push((i, log));
        scanners.push(sc);
    }
    let mut open = vec![true; n];
    let mut events = Events::with_capacity(n.max(64));
    let mut buf = vec![0u8; 16384];
    // Rover k sends at start + k/n s + whole seconds.
    let mut next_gga = 0usize;
    let mut gga_round = 1u64;
    while !stop.load(Ordering::Relaxed) {
        let due = |round: u64, k: usize| {
            start + Duration::from_secs_f64(round as f64 + k as f64 / n.max(1) as f64)
        };
        let now = Instant::now();
        while n > 0 && due(gga_round, next_gga) <= now {
            let k = next_gga;
            if open[k] {
                let line = gga_line(logs[k].0, mata, t0.elapsed().as_secs_f64());
                // A GGA line fits any socket buffer; a failed write ends the rover.
                if socks[k].write(line.as_bytes()).is_err() {
                    open[k] = false;
                    logs[k].1.error = Some("GGA write".into());
                }
            }
            next_gga += 1;
            if next_gga == n {
                next_gga = 0;
                gga_round += 1;
            }
        }
        let wait = if n > 0 {
            due(gga_round, next_gga)
                .saturating_duration_since(Instant::now())
                .min(Duration::from_millis(100))
        } else {
            Duration::from_millis(100)
        };
        poll.poll(&mut events, Some(wait))?;
        let mut any = false;
        for ev in events.iter() {
            let k = ev.token().0;
            if !open[k] {
                continue;
            }
            loop {
                match socks[k].read(&mut buf) {
                    Ok(0) => {
                        open[k] = false;
                        logs[k].1.error = Some("stream closed".into());
                        break;
                    }
                    Ok(r) => {
                        any = true;
                        let at = Instant::now();
                        scanners[k].push(&buf[..r], &mut logs[k].1, at);
                        if r < buf.len() {
                            break;
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(e) => {
                        open[k] = false;
                        logs[k].1.error = Some(format!("read: {e}"));
                        break;
                    }
                }
            }
        }
        if any && !gap.is_zero() {
            std::thread::sleep(gap);
        }
    }
    Ok(logs)
}

fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    if !args.cnrtkd.exists() {
        bail!(
            "{} not found: build it first (cargo build --release -p cnrtk-caster --bin cnrtkd)",
            args.cnrtkd.display()
        );
    }
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/catnet.toml");
    let mut scn = scenario::load(&path)?;
    let start = parse_gpst(START).ok_or_else(|| anyhow!("start time"))?;
    let data_s = WARM_UP_S + (args.baseline + args.epochs + 4) as f64 * INTERVAL_S;
    scn.start = Some(start);
    scn.end = Some(start.add_s(data_s));
    let (mut stations, store) = replay::load(&scn).context("CatNet data (CNRTK_DATA)")?;
    stations.retain(|s| ["GARR", "CREU", "EBRE"].contains(&s.id.as_str()));
    if stations.len() != 3 {
        bail!("GARR, CREU and EBRE expected in the CatNet scenario");
    }
    let mata = cnrtk_tools::eval::station_position_ecef_m(&scn, "MATA")?;
    // cnrtkd takes the week of a GPS-only stream from its clock: move the
    // data by whole weeks to the current one.
    let dt_s = (wall_clock_gpst().diff_s(start) / WEEK_S).round() * WEEK_S;
    let shifted = replay::shift_recording(&mut stations, &store, dt_s);
    let start = start.add_s(dt_s);

    let dir = std::env::temp_dir().join(format!("vrs_net_load-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let cfg = dir.join("cnrtkd.toml");
    std::fs::write(&cfg, config(args.port, args.rovers))?;
    let log_file = std::fs::File::create(dir.join("cnrtkd.log"))?;
    let child = Command::new(&args.cnrtkd)
        .arg("--config")
        .arg(&cfg)
        .env("UP_PW", UPLOAD_PW)
        .stdout(Stdio::null())
        .stderr(log_file)
        .spawn()
        .with_context(|| format!("starting {}", args.cnrtkd.display()))?;
    let daemon = Daemon(child);
    let pid = daemon.0.id();
    let addr: SocketAddr = format!("127.0.0.1:{}", args.port).parse()?;
    let t_wait = Instant::now();
    while StdTcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
        if t_wait.elapsed() > Duration::from_secs(20) {
            bail!("cnrtkd did not listen on {addr} (see {})", dir.display());
        }
        std::thread::sleep(Duration::from_millis(100));
    }

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let completion: Completion = Arc::default();
    let (phase_tx, mut phase_rx) = mpsc::channel(4);
    let (go_tx, go_rx) = mpsc::channel(4);
    let up = {
        let (args, completion) = (args.clone(), completion.clone());
        std::thread::spawn(move || {
            upload(
                addr, stations, shifted, start, args, completion, phase_tx, go_rx,
            )
        })
    };
    let out = rt.block_on(async {
        let next = |p: Option<Phase>| p.ok_or_else(|| anyhow!("uploader stopped"));
        let p = next(phase_rx.recv().await)?;
        if !matches!(p, Phase::WarmedUp) {
            bail!("unexpected {p:?}");
        }
        // Baseline: paced epochs, no rovers.
        let cpu_b0 = cpu_s(pid);
        let tb0 = Instant::now();
        go_tx.send(()).await?;
        let p = next(phase_rx.recv().await)?;
        if !matches!(p, Phase::BaselineDone) {
            bail!("unexpected {p:?}");
        }
        let engine_cpu_per_epoch_s = (cpu_s(pid) - cpu_b0) / args.baseline.max(1) as f64;
        let _ = tb0;
        let rss0 = rss_kib(pid);
        // Rovers: connected by tokio tasks, then run by one epoll thread.
        let connect = Arc::new(Semaphore::new(256));
        let connected = Arc::new(AtomicUsize::new(0));
        let t_conn = Instant::now();
        let mut handles = Vec::with_capacity(args.rovers);
        for i in 0..args.rovers {
            handles.push(tokio::spawn(connect_rover(
                i,
                addr,
                mata,
                t_conn,
                connect.clone(),
                connected.clone(),
            )));
        }
        let mut ready = Vec::with_capacity(args.rovers);
        let mut failed: Vec<(usize, RoverLog)> = Vec::new();
        for (i, h) in handles.into_iter().enumerate() {
            match h.await {
                Ok(Ok(c)) => ready.push((i, c)),
                Ok(Err(e)) => failed.push((
                    i,
                    RoverLog {
                        error: Some(e),
                        ..RoverLog::default()
                    },
                )),
                Err(e) => failed.push((
                    i,
                    RoverLog {
                        error: Some(format!("task: {e}")),
                        ..RoverLog::default()
                    },
                )),
            }
        }
        let connect_s = t_conn.elapsed().as_secs_f64();
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let runner = {
            let stop = stop.clone();
            let gap = args.poll_gap;
            std::thread::spawn(move || fleet(ready, mata, t_conn, gap, &stop))
        };
        // Let the sessions settle (first GGA, first epoch served).
        tokio::time::sleep(Duration::from_secs(2)).await;
        let rss1 = rss_kib(pid);
        let cpu0 = cpu_s(pid);
        let own0 = cpu_s(std::process::id());
        let t_meas = Instant::now();
        go_tx.send(()).await?;
        let p = next(phase_rx.recv().await)?;
        if !matches!(p, Phase::Done) {
            bail!("unexpected {p:?}");
        }
        // The last epoch's bytes.
        tokio::time::sleep(Duration::from_millis(1000)).await;
        let cpu1 = cpu_s(pid);
        let own_cpu = cpu_s(std::process::id()) - own0;
        let wall_s = t_meas.elapsed().as_secs_f64();
        let rss2 = rss_kib(pid);
        stop.store(true, Ordering::Relaxed);
        let mut logs = runner
            .join()
            .map_err(|_| anyhow!("rover thread panicked"))??;
        logs.extend(failed);
        let logs: Vec<RoverLog> = logs.into_iter().map(|(_, l)| l).collect();
        Ok((
            own_cpu,
            engine_cpu_per_epoch_s,
            rss0,
            rss1,
            rss2,
            cpu0,
            cpu1,
            wall_s,
            connect_s,
            logs,
        ))
    });
    let up_result = up.join().map_err(|_| anyhow!("uploader panicked"))?;
    let (own_cpu, engine_cpu_per_epoch_s, rss0, rss1, rss2, cpu0, cpu1, wall_s, connect_s, logs) =
        out?;
    up_result?;
    let completion = completion.lock().map_err(|_| anyhow!("lock"))?.clone();
    let measured: BTreeSet<u32> = completion.keys().copied().collect();
    let mut delays_ms: Vec<f64> = Vec::new();
    let mut complete = 0usize;
    let mut errors: BTreeMap<String, usize> = BTreeMap::new();
    let mut bytes = 0u64;
    for l in &logs {
        bytes += l.bytes;
        if let Some(e) = &l.error {
            let key: String = e.chars().take(40).collect();
            *errors.entry(key).or_default() += 1;
        }
        let mut got = BTreeSet::new();
        for (tow, at) in &l.epochs {
            if let Some(done) = completion.get(tow) {
                if got.insert(*tow) {
                    delays_ms.push(at.saturating_duration_since(*done).as_secs_f64() * 1e3);
                }
            }
        }
        if got.len() == measured.len() && !measured.is_empty() {
            complete += 1;
        }
    }
    delays_ms.sort_by(f64::total_cmp);
    let n = args.rovers as f64;
    let k = measured.len() as f64;
    let cpu = cpu1 - cpu0;
    let net_cpu = cpu - engine_cpu_per_epoch_s * k;
    let out = serde_json::json!({
        "utc": chrono_like_utc(),
        "load_avg": load_avg(),
        "rovers": args.rovers,
        "epochs": measured.len(),
        "period_ms": args.period.as_millis() as u64,
        "poll_gap_ms": args.poll_gap.as_millis() as u64,
        "connect_s": connect_s,
        "delay_ms": {
            "p50": quantile(&delays_ms, 0.5),
            "p99": quantile(&delays_ms, 0.99),
            "max": delays_ms.last().copied().unwrap_or(f64::NAN),
            "samples": delays_ms.len(),
        },
        "rovers_with_every_epoch": complete,
        "cnrtkd_cpu_s": cpu,
        "cnrtkd_cpu_share_of_2_cores": cpu / wall_s / 2.0,
        "engine_cpu_ms_per_epoch": engine_cpu_per_epoch_s * 1e3,
        "cpu_us_per_rover_epoch": cpu / (n * k) * 1e6,
        "cpu_us_per_rover_epoch_less_engine": net_cpu / (n * k) * 1e6,
        "generator_cpu_us_per_rover_epoch": own_cpu / (n * k) * 1e6,
        "rss_kib_before": rss0,
        "rss_kib_with_rovers": rss1,
        "rss_kib_end": rss2,
        "rss_kib_per_rover": (rss1 - rss0) / n,
        "bytes_per_rover_epoch": bytes as f64 / (n * k.max(1.0)),
        "errors": errors,
    });
    println!("{out}");
    drop(daemon);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

/// The wall clock as `YYYY-MM-DDTHH:MM:SSZ` (UTC).
fn chrono_like_utc() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let days = (secs / 86_400) as i64;
    let tod = secs % 86_400;
    // Civil from days (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = if m <= 2 { y + 1 } else { y };
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        tod / 3600,
        tod % 3600 / 60,
        tod % 60
    )
}
