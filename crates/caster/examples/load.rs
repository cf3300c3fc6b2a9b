//! Load test of a relay mount, for operators: starts `cnrtkd` (a separate
//! process, so its CPU and memory are measured alone) with a temporary
//! configuration on loopback, uploads a real recording into it as an NTRIP
//! 1.0 source at `--rate` epochs per second, and connects `--rovers` NTRIP
//! 1.0 rovers plus one deliberately stalled rover that never reads.
//!
//! Prints: CPU of cnrtkd per rover-epoch (utime + stime from
//! `/proc/PID/stat` over the streaming window, divided by rovers × epochs),
//! resident memory per rover (VmRSS after the rovers connected minus before),
//! the delay from the source's write of an epoch to each rover's receipt of
//! its last byte (p50, p99, max), how many rovers got every byte, and
//! whether the stalled rover was dropped.
//!
//! Before cnrtkd starts, the same sends are timed without a caster (the
//! floor, `--floor N` epochs, 0 to skip): as many socket pairs over
//! loopback as rovers, each epoch written into every socket by this
//! process with one `write` each, by one thread and then by two (chunks of
//! 64 taken from one counter, as cnrtkd's publisher shares them), read by
//! the same reader. On loopback the kernel does the receiving socket's
//! work, and the ACK coming back, in the writer's context, so the writing
//! threads' CPU per rover-epoch (`/proc/thread-self/schedstat`) is what the
//! machine charges for a send before any caster code. The floor moves
//! with the machine (on the 2-core test machine by ±15 % from one minute
//! to the next, and by more than half over hours), so it is printed with
//! every run: what cnrtkd costs above it is its own, within that drift.
//!
//! ```text
//! cargo build --release -p cnrtk-caster --bins --examples
//! target/release/examples/load --rovers 5000 --epochs 60
//! ```
//! Options: `--rovers N` (200), `--epochs N` (30), `--rate HZ` (1),
//! `--cnrtkd PATH` (next to this example's folder), `--file RTCM3` (the
//! Mount Stromlo STR17 recording under `CNRTK_DATA`), `--floor N` (8),
//! `--json` (one JSON line only).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use argon2::password_hash::{PasswordHasher, SaltString};
use cnrtk_proto::frame::FrameScanner;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpSocket, TcpStream};

struct Args {
    rovers: usize,
    epochs: usize,
    rate_hz: f64,
    cnrtkd: PathBuf,
    file: PathBuf,
    json: bool,
    reader: Reader,
    poll_gap: Duration,
    floor_epochs: usize,
}

/// How the load generator reads its rovers' sockets.
#[derive(Clone, Copy, PartialEq)]
enum Reader {
    /// One thread, one epoll set of every rover (mio), no async runtime.
    Poll,
    /// One tokio task per rover on a one-worker runtime (the older reader).
    Tokio,
}

fn parse_args() -> Result<Args> {
    let exe = std::env::current_exe()?;
    let default_bin = exe
        .parent()
        .and_then(|p| p.parent())
        .map(|p| p.join("cnrtkd"))
        .ok_or_else(|| anyhow!("cannot locate cnrtkd"))?;
    let data = std::env::var_os("CNRTK_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    let mut a = Args {
        rovers: 200,
        epochs: 30,
        rate_hz: 1.0,
        cnrtkd: default_bin,
        file: data.join("rtcm3/swiftnav_stromlo_2018-07-14/week-rollover-STR17.rtcm3"),
        json: false,
        reader: Reader::Poll,
        poll_gap: Duration::from_millis(1),
        floor_epochs: 8,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut val = || it.next().ok_or_else(|| anyhow!("{arg} needs a value"));
        match arg.as_str() {
            "--rovers" => a.rovers = val()?.parse()?,
            "--epochs" => a.epochs = val()?.parse()?,
            "--rate" => a.rate_hz = val()?.parse()?,
            "--cnrtkd" => a.cnrtkd = PathBuf::from(val()?),
            "--file" => a.file = PathBuf::from(val()?),
            "--json" => a.json = true,
            "--reader" => {
                a.reader = match val()?.as_str() {
                    "poll" => Reader::Poll,
                    "tokio" => Reader::Tokio,
                    other => bail!("--reader poll|tokio, not {other:?}"),
                }
            }
            "--poll-gap-ms" => a.poll_gap = Duration::from_secs_f64(val()?.parse::<f64>()? / 1e3),
            "--floor" => a.floor_epochs = val()?.parse()?,
            "-h" | "--help" => {
                println!("usage: load [--rovers N] [--epochs N] [--rate HZ] [--cnrtkd PATH] [--file RTCM3] [--reader poll|tokio] [--poll-gap-ms MS] [--floor N] [--json]");
                std::process::exit(0);
            }
            other => bail!("unknown argument {other:?}"),
        }
    }
    Ok(a)
}

/// The recording's epochs as whole-frame byte runs (an epoch ends at the
/// MSM with the multiple-message bit clear).
fn epochs_of(bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut scanner = FrameScanner::new();
    scanner.push(bytes);
    let mut out = Vec::new();
    let mut cur = Vec::new();
    for f in scanner.by_ref() {
        cur.extend_from_slice(&f.raw);
        if cnrtk_caster::batch::closes_epoch(f.msg_type, &f.payload) == Some(true) {
            out.push(std::mem::take(&mut cur));
        }
    }
    out
}

fn proc_cpu_s(pid: u32) -> Result<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))?;
    let after = stat.rsplit_once(')').map(|x| x.1).unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    // Fields 14 and 15 of stat; `after` starts at field 3.
    let utime: f64 = f.get(11).ok_or_else(|| anyhow!("stat"))?.parse()?;
    let stime: f64 = f.get(12).ok_or_else(|| anyhow!("stat"))?.parse()?;
    Ok((utime + stime) / 100.0)
}

fn proc_rss_kib(pid: u32) -> Result<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let line = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .ok_or_else(|| anyhow!("no VmRSS"))?;
    Ok(line
        .split_whitespace()
        .nth(1)
        .ok_or_else(|| anyhow!("VmRSS"))?
        .parse()?)
}

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i] as f64 / 1000.0
}

async fn http_get(addr: SocketAddr, path: &str) -> Result<String> {
    let mut s = TcpStream::connect(addr).await?;
    s.write_all(format!("GET {path} HTTP/1.0\r\n\r\n").as_bytes())
        .await?;
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await?;
    Ok(String::from_utf8_lossy(&buf).into_owned())
}

fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or(f64::NAN)
}

async fn connect_rover(addr: SocketAddr, stalled: bool) -> Result<TcpStream> {
    let sock = TcpSocket::new_v4()?;
    if stalled {
        sock.set_recv_buffer_size(4096)?;
    }
    let mut s = sock.connect(addr).await?;
    s.write_all(
        b"GET /LOAD HTTP/1.0\r\nUser-Agent: NTRIP cnrtk-load\r\nAuthorization: Basic bG9hZDpsb2FkLXB3\r\n\r\n",
    )
    .await?;
    let mut head = [0u8; 12];
    s.read_exact(&mut head).await?;
    if &head != b"ICY 200 OK\r\n" {
        bail!("rover refused: {:?}", String::from_utf8_lossy(&head));
    }
    Ok(s)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() -> Result<()> {
    let args = parse_args()?;
    let recording =
        std::fs::read(&args.file).with_context(|| format!("{}", args.file.display()))?;
    let mut epochs = epochs_of(&recording);
    if epochs.len() < args.epochs {
        bail!("the recording has only {} epochs", epochs.len());
    }
    epochs.truncate(args.epochs);
    let total_bytes: usize = epochs.iter().map(Vec::len).sum();
    let mut ends = Vec::new();
    let mut acc = 0usize;
    for e in &epochs {
        acc += e.len();
        ends.push(acc);
    }
    let ends = Arc::new(ends);

    let floor = if args.floor_epochs > 0 {
        let n = args.floor_epochs.min(epochs.len());
        let one = send_floor(&epochs[..n], args.rovers, 1, &args)?;
        let two = send_floor(&epochs[..n], args.rovers, 2, &args)?;
        Some([one, two])
    } else {
        None
    };

    let dir = std::env::temp_dir().join(format!("cnrtk-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let salt = SaltString::encode_b64(b"cnrtk-load-salt!").map_err(|e| anyhow!("{e}"))?;
    let hash = argon2::Argon2::default()
        .hash_password(b"load-pw", &salt)
        .map_err(|e| anyhow!("{e}"))?
        .to_string();
    let config = dir.join("load.toml");
    std::fs::write(
        &config,
        format!(
            r#"[caster]
listen = ["127.0.0.1:0"]
admin_listen = "127.0.0.1:0"

[limits]
max_connections = {max}
max_connections_per_user = {max}
max_connections_per_address = {max}
rover_queue_bytes = 16384
rover_max_lag_s = 3.0

[log]
level = "warn"
format = "json"

[[station]]
id = "SRC"
source = {{ upload = "SRC", password_env = "CNRTK_LOAD_UPLOAD_PW" }}

[[mount]]
name = "LOAD"
kind = "station"
station = "SRC"

[[user]]
name = "load"
password_hash = "{hash}"
mounts = ["LOAD"]
"#,
            max = args.rovers + 100
        ),
    )?;
    let mut child = Command::new(&args.cnrtkd)
        .args(["--config", &config.display().to_string()])
        .env("CNRTK_LOAD_UPLOAD_PW", "upload")
        .env("RUST_LOG", "warn,cnrtk_caster::run=info")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("running {}", args.cnrtkd.display()))?;
    let pid = child.id();
    let stderr = child.stderr.take().ok_or_else(|| anyhow!("stderr"))?;
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if line.contains("listener ready") {
                let _ = tx.send(line);
            }
        }
    });
    let mut ntrip = None;
    let mut admin = None;
    while ntrip.is_none() || admin.is_none() {
        let line = rx
            .recv_timeout(Duration::from_secs(10))
            .map_err(|_| anyhow!("cnrtkd did not report its listeners"))?;
        let v: serde_json::Value = serde_json::from_str(&line)?;
        let addr: SocketAddr = v["addr"].as_str().unwrap_or("").parse()?;
        if line.contains("NTRIP") {
            ntrip = Some(addr);
        } else {
            admin = Some(addr);
        }
    }
    let (ntrip, admin) = (
        ntrip.ok_or_else(|| anyhow!("no NTRIP address"))?,
        admin.ok_or_else(|| anyhow!("no admin address"))?,
    );
    let rss_before = proc_rss_kib(pid)?;

    // Rovers, connected one after the other (the caster writes to them in
    // this order).
    let mut streams = Vec::with_capacity(args.rovers);
    let t_connect = Instant::now();
    for i in 0..args.rovers {
        streams.push(
            connect_rover(ntrip, false)
                .await
                .with_context(|| format!("rover {i}"))?,
        );
    }
    let connect_s = t_connect.elapsed().as_secs_f64();
    let _stalled = connect_rover(ntrip, true).await?;
    let reader = match args.reader {
        Reader::Poll => {
            let std_streams = streams
                .into_iter()
                .map(|s| s.into_std())
                .collect::<std::io::Result<Vec<_>>>()?;
            let (ends, gap) = (ends.clone(), args.poll_gap);
            let t = std::thread::spawn(move || poll_reader(std_streams, &ends, gap));
            tokio::task::spawn_blocking(move || {
                t.join()
                    .map_err(|_| anyhow!("the reader thread panicked"))?
            })
        }
        Reader::Tokio => {
            let tasks: Vec<_> = streams
                .into_iter()
                .map(|s| tokio::spawn(tokio_rover(s, ends.clone())))
                .collect();
            tokio::spawn(async move {
                let mut all = Vec::with_capacity(tasks.len());
                for t in tasks {
                    all.push(t.await?);
                }
                Ok(all)
            })
        }
    };
    // Let the caster settle, then measure memory with every rover in.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let rss_rovers = proc_rss_kib(pid)?;

    // Source.
    let mut src = TcpStream::connect(ntrip).await?;
    src.set_nodelay(true)?;
    src.write_all(b"SOURCE upload /SRC\r\nSource-Agent: NTRIP cnrtk-load\r\n\r\n")
        .await?;
    let mut ok = [0u8; 12];
    src.read_exact(&mut ok).await?;
    if &ok != b"ICY 200 OK\r\n" {
        bail!("upload refused: {:?}", String::from_utf8_lossy(&ok));
    }
    let me = std::process::id();
    let cpu0 = proc_cpu_s(pid)?;
    let gen_cpu0 = proc_cpu_s(me)?;
    let t0 = Instant::now();
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let mut tick = tokio::time::interval(period);
    let mut send_times = Vec::with_capacity(epochs.len());
    for e in &epochs {
        tick.tick().await;
        send_times.push(Instant::now());
        src.write_all(e).await?;
    }
    // Wait for the last epoch to arrive everywhere.
    let receipts = reader.await??;
    let stream_s = t0.elapsed().as_secs_f64();
    let cpu1 = proc_cpu_s(pid)?;
    let gen_cpu1 = proc_cpu_s(me)?;
    let rss_end = proc_rss_kib(pid)?;
    let metrics = http_get(admin, "/metrics").await?;
    let lag_drops = metric(&metrics, "cnrtk_rover_lag_disconnects_total");
    let epoch_drops = metric(&metrics, "cnrtk_rover_epochs_dropped_total");
    drop(src);
    let _ = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status();
    let exit = child.wait()?;
    let _ = std::fs::remove_dir_all(&dir);

    // Delays from the source's write to the read of each epoch's last byte.
    let delay_us = |r: &Option<Instant>, e: usize| {
        r.map(|t| t.saturating_duration_since(send_times[e]).as_micros() as u64)
    };
    let complete = receipts
        .iter()
        .filter(|r| r.iter().all(Option::is_some))
        .count();
    let mut all: Vec<u64> = receipts
        .iter()
        .flat_map(|r| r.iter().enumerate().filter_map(|(e, t)| delay_us(t, e)))
        .collect();
    all.sort_unstable();
    // The median delay of each tenth of the rovers in connection order.
    let tenths: Vec<f64> = receipts
        .chunks(args.rovers.div_ceil(10).max(1))
        .map(|c| {
            let mut d: Vec<u64> = c
                .iter()
                .flat_map(|r| r.iter().enumerate().filter_map(|(e, t)| delay_us(t, e)))
                .collect();
            d.sort_unstable();
            percentile(&d, 0.5)
        })
        .collect();
    let rover_epochs = (args.rovers * epochs.len()) as f64;
    let cpu_us_per_rover_epoch = (cpu1 - cpu0) * 1e6 / rover_epochs;
    let gen_cpu_us_per_rover_epoch = (gen_cpu1 - gen_cpu0) * 1e6 / rover_epochs;
    let kib_per_rover = (rss_rovers - rss_before) / args.rovers as f64;
    let result = serde_json::json!({
        "rovers": args.rovers,
        "epochs": epochs.len(),
        "bytes_per_epoch": total_bytes as f64 / epochs.len() as f64,
        "reader": match args.reader { Reader::Poll => "poll", Reader::Tokio => "tokio" },
        "poll_gap_ms": args.poll_gap.as_secs_f64() * 1e3,
        "rovers_complete": complete,
        "cpu_us_per_rover_epoch": cpu_us_per_rover_epoch,
        "cpu_s": cpu1 - cpu0,
        "generator_cpu_us_per_rover_epoch": gen_cpu_us_per_rover_epoch,
        "generator_cpu_s": gen_cpu1 - gen_cpu0,
        "stream_s": stream_s,
        "rss_kib_before": rss_before,
        "rss_kib_with_rovers": rss_rovers,
        "rss_kib_end": rss_end,
        "kib_per_rover": kib_per_rover,
        "delay_ms_p50": percentile(&all, 0.50),
        "delay_ms_p99": percentile(&all, 0.99),
        "delay_ms_max": percentile(&all, 1.0),
        "delay_ms_p50_by_tenth": tenths,
        "stalled_rover_dropped": lag_drops >= 1.0,
        "epochs_dropped": epoch_drops,
        "connect_s": connect_s,
        "cnrtkd_exit_ok": exit.success(),
        "floor": floor.as_ref().map(|f| f.iter().map(Floor::json).collect::<Vec<_>>()),
    });
    if !args.json {
        let mut out = std::io::stdout().lock();
        writeln!(
            out,
            "rovers                 {} (+1 stalled), {} epochs at {} Hz, {:.0} B/epoch",
            args.rovers,
            epochs.len(),
            args.rate_hz,
            total_bytes as f64 / epochs.len() as f64
        )?;
        writeln!(out, "rovers complete        {complete}/{}", args.rovers)?;
        writeln!(
            out,
            "CPU per rover-epoch    {cpu_us_per_rover_epoch:.2} µs ({:.2} s over {stream_s:.1} s)",
            cpu1 - cpu0
        )?;
        writeln!(
            out,
            "generator CPU          {gen_cpu_us_per_rover_epoch:.2} µs per rover-epoch ({:.2} s)",
            gen_cpu1 - gen_cpu0
        )?;
        writeln!(out, "memory per rover       {kib_per_rover:.2} KiB (RSS {rss_before:.0} → {rss_rovers:.0} KiB)")?;
        writeln!(
            out,
            "delay p50 / p99 / max  {:.2} / {:.2} / {:.2} ms",
            percentile(&all, 0.5),
            percentile(&all, 0.99),
            percentile(&all, 1.0)
        )?;
        let t: Vec<String> = tenths.iter().map(|d| format!("{d:.1}")).collect();
        writeln!(out, "p50 by tenth of rovers {} ms", t.join(" "))?;
        writeln!(out, "stalled rover dropped  {}", lag_drops >= 1.0)?;
        for f in floor.iter().flatten() {
            writeln!(
                out,
                "floor, {} thread{}       {:.2} µs per rover-epoch, delay p50 / p99 {:.2} / {:.2} ms (bare sends, no caster)",
                f.threads,
                if f.threads == 1 { " " } else { "s" },
                f.cpu_us_per_rover_epoch,
                f.delay_ms_p50,
                f.delay_ms_p99
            )?;
        }
    }
    println!("{result}");
    Ok(())
}

/// The cost of the bare sends on this machine now ([`send_floor`]).
struct Floor {
    threads: usize,
    cpu_us_per_rover_epoch: f64,
    delay_ms_p50: f64,
    delay_ms_p99: f64,
}

impl Floor {
    fn json(&self) -> serde_json::Value {
        serde_json::json!({
            "threads": self.threads,
            "cpu_us_per_rover_epoch": self.cpu_us_per_rover_epoch,
            "delay_ms_p50": self.delay_ms_p50,
            "delay_ms_p99": self.delay_ms_p99,
        })
    }
}

/// CPU time of the calling thread, in seconds (`/proc/thread-self/schedstat`:
/// nanoseconds on a CPU).
fn thread_cpu_s() -> Result<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat")?;
    let ns: u64 = s
        .split_whitespace()
        .next()
        .ok_or_else(|| anyhow!("empty schedstat"))?
        .parse()?;
    Ok(ns as f64 / 1e9)
}

/// Writes `epochs` at the load's rate into `rovers` loopback socket pairs
/// with no caster between, from `threads` threads (chunks of 64 from one
/// counter), the other ends read by [`poll_reader`]; returns the writing
/// threads' CPU per rover-epoch and the delays from the start of an epoch's
/// writes to each receipt.
fn send_floor(epochs: &[Vec<u8>], rovers: usize, threads: usize, args: &Args) -> Result<Floor> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    let addr = listener.local_addr()?;
    let mut writers = Vec::with_capacity(rovers);
    let mut readers = Vec::with_capacity(rovers);
    for _ in 0..rovers {
        let r = std::net::TcpStream::connect(addr)?;
        let (w, _) = listener.accept()?;
        w.set_nonblocking(true)?;
        writers.push(w);
        readers.push(r);
    }
    let mut ends = Vec::new();
    let mut acc = 0usize;
    for e in epochs {
        acc += e.len();
        ends.push(acc);
    }
    let gap = args.poll_gap;
    let reader = std::thread::spawn(move || poll_reader(readers, &ends, gap));
    std::thread::sleep(Duration::from_millis(300));
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let mut starts = Vec::with_capacity(epochs.len());
    let mut cpu_s = 0.0;
    let mut short = 0usize;
    let start = Instant::now();
    for (k, e) in epochs.iter().enumerate() {
        let at = start + period.mul_f64(k as f64);
        std::thread::sleep(at.saturating_duration_since(Instant::now()));
        let next = AtomicUsize::new(0);
        let work = || -> Result<(f64, usize)> {
            let c0 = thread_cpu_s()?;
            let mut short = 0;
            loop {
                let i = next.fetch_add(64, Ordering::Relaxed);
                if i >= writers.len() {
                    break;
                }
                for mut w in &writers[i..(i + 64).min(writers.len())] {
                    if !matches!(w.write(e), Ok(n) if n == e.len()) {
                        short += 1;
                    }
                }
            }
            Ok((thread_cpu_s()? - c0, short))
        };
        starts.push(Instant::now());
        let parts: Vec<Result<(f64, usize)>> = std::thread::scope(|s| {
            let helpers: Vec<_> = (1..threads).map(|_| s.spawn(work)).collect();
            let mut out = vec![work()];
            for h in helpers {
                out.push(
                    h.join()
                        .unwrap_or_else(|_| Err(anyhow!("a writer panicked"))),
                );
            }
            out
        });
        for p in parts {
            let (c, n) = p?;
            cpu_s += c;
            short += n;
        }
    }
    let receipts = reader
        .join()
        .map_err(|_| anyhow!("the floor's reader panicked"))??;
    if short > 0 {
        bail!("{short} floor writes were short (socket buffers full)");
    }
    let mut delays: Vec<u64> = receipts
        .iter()
        .flat_map(|r| {
            r.iter().enumerate().filter_map(|(e, t)| {
                t.map(|t| t.saturating_duration_since(starts[e]).as_micros() as u64)
            })
        })
        .collect();
    if delays.len() != rovers * epochs.len() {
        bail!("the floor's reader missed epochs");
    }
    delays.sort_unstable();
    Ok(Floor {
        threads,
        cpu_us_per_rover_epoch: cpu_s * 1e6 / (rovers * epochs.len()) as f64,
        delay_ms_p50: percentile(&delays, 0.5),
        delay_ms_p99: percentile(&delays, 0.99),
    })
}

/// For each rover, when the last byte of each epoch was read (`None`:
/// never).
type Receipts = Vec<Vec<Option<Instant>>>;

/// Reads every rover's socket on this one thread from one epoll set (mio),
/// until each rover has every epoch, closed, or all were silent for 30 s.
/// After a wake-up that found data the thread sleeps `gap` before it polls
/// again, so that a burst of thousands of writes costs it tens of wake-ups
/// rather than one each (on loopback the writer pays for waking the
/// reader). A receipt time is taken when the read that completes an epoch
/// returns: late by up to the gap and the loop's own time, never early.
fn poll_reader(
    streams: Vec<std::net::TcpStream>,
    ends: &[usize],
    gap: Duration,
) -> Result<Receipts> {
    use mio::{Events, Interest, Poll, Token};
    let mut poll = Poll::new()?;
    let mut socks = Vec::with_capacity(streams.len());
    for (i, s) in streams.into_iter().enumerate() {
        s.set_nonblocking(true)?;
        let mut m = mio::net::TcpStream::from_std(s);
        poll.registry()
            .register(&mut m, Token(i), Interest::READABLE)?;
        socks.push(m);
    }
    let n = socks.len();
    let mut got = vec![0usize; n];
    let mut next = vec![0usize; n];
    let mut done = vec![false; n];
    let mut open = n;
    let mut receipts: Receipts = vec![vec![None; ends.len()]; n];
    let mut events = Events::with_capacity(n.max(64));
    let mut buf = vec![0u8; 16384];
    while open > 0 {
        poll.poll(&mut events, Some(Duration::from_secs(30)))?;
        if events.is_empty() {
            break;
        }
        for ev in events.iter() {
            let i = ev.token().0;
            if done[i] {
                continue;
            }
            loop {
                match socks[i].read(&mut buf) {
                    Ok(0) => {
                        done[i] = true;
                        open -= 1;
                        break;
                    }
                    Ok(k) => {
                        let now = Instant::now();
                        got[i] += k;
                        while next[i] < ends.len() && got[i] >= ends[next[i]] {
                            receipts[i][next[i]] = Some(now);
                            next[i] += 1;
                        }
                        if next[i] == ends.len() {
                            done[i] = true;
                            open -= 1;
                            break;
                        }
                        // A short read drained the socket; new data raises
                        // a new edge.
                        if k < buf.len() {
                            break;
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                    Err(_) => {
                        done[i] = true;
                        open -= 1;
                        break;
                    }
                }
            }
        }
        if !gap.is_zero() {
            std::thread::sleep(gap);
        }
    }
    Ok(receipts)
}

/// One rover as a tokio task (`--reader tokio`): reads until it has every
/// epoch, closed, or was silent for 30 s.
async fn tokio_rover(mut s: TcpStream, ends: Arc<Vec<usize>>) -> Vec<Option<Instant>> {
    let mut receipts = vec![None; ends.len()];
    let mut got = 0usize;
    let mut next = 0usize;
    let mut buf = vec![0u8; 8192];
    while next < ends.len() {
        let n = match tokio::time::timeout(Duration::from_secs(30), s.read(&mut buf)).await {
            Ok(Ok(n)) if n > 0 => n,
            _ => break,
        };
        let now = Instant::now();
        got += n;
        while next < ends.len() && got >= ends[next] {
            receipts[next] = Some(now);
            next += 1;
        }
    }
    receipts
}
