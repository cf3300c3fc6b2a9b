//! Station ingest: one task per station, independent of the others. Sources:
//! an upstream NTRIP caster (v1 `ICY 200 OK` or v2 HTTP/1.1 with chunked
//! transfer coding, Basic authentication; RTCM 10410.1), a raw TCP stream, a
//! recorded file paced at `rate_hz` epochs per second, and uploads into our
//! caster (`SOURCE` / `POST`, served by [`crate::rover`] and pumped here).
//! An NTRIP source with `gga = true` sends the station's position as an
//! NMEA GGA sentence (cnrtk-proto's `Gga` writer) with the request (v1:
//! right after the head, v2: `Ntrip-GGA`) and then every `gga_interval_s`
//! in the stream, for upstream mounts that need a rover position.
//!
//! The `[limits]` a station task reads (stall timeout, back-off) come
//! through a `watch` channel, so a reload reaches running tasks without
//! restarting them.
//!
//! Bytes go through cnrtk-proto's `FrameScanner`: only whole CRC-valid
//! frames are forwarded, garbage and CRC failures are counted and skipped,
//! and the bytes of a frame cut by a lost connection are thrown away with
//! the scanner. Frames are grouped per epoch ([`crate::batch`]) and, while
//! a `near` rover listens, re-encoded ([`crate::batch::Reencoder`]). A lost or
//! silent (`stall_timeout`) source is retried with capped exponential
//! back-off and jitter.

use std::hash::{BuildHasher, Hasher};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use cnrtk_gnss::coord::ecef_to_geodetic;
use cnrtk_proto::chunked::ChunkedDecoder;
use cnrtk_proto::frame::{FrameScanner, ScanStats};
use cnrtk_proto::gga::Gga;
use cnrtk_proto::ntrip::{self, Credentials, GetRequest, Parsed, ServerReply};
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tracing::{debug, info, warn, Instrument};

use crate::batch::{Batch, EpochBatcher, Reencoder, FORMATS};
use crate::config::{FileSource, Limits, NtripSource, NtripVersion, Source, Station, TcpSource};
use crate::hub::StationHandle;

/// How long an epoch whose last message has not arrived is held at most.
pub const EPOCH_IDLE: Duration = Duration::from_millis(20);
/// Time allowed to connect to an upstream and get its answer.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// Read buffer of a source.
const READ_BUF: usize = 16 * 1024;

/// Why a source session ended.
#[derive(Debug, thiserror::Error)]
pub enum IngestError {
    #[error("connecting to {addr}: {source}")]
    Connect {
        addr: String,
        source: std::io::Error,
    },
    #[error("connecting to {addr} timed out")]
    ConnectTimeout { addr: String },
    #[error("upstream refused the request: {0}")]
    Ntrip(#[from] ntrip::NtripError),
    #[error("upstream has no such mount (sent its sourcetable)")]
    SourcetableInstead,
    #[error("upstream closed the connection during the handshake")]
    ClosedInHandshake,
    #[error("upstream sent a bad chunked body: {0}")]
    Chunked(#[from] cnrtk_proto::chunked::ChunkedError),
    #[error("reading from the source: {0}")]
    Read(std::io::Error),
    #[error("the source sent nothing for {0:?}")]
    Stalled(Duration),
    #[error("the source closed the stream")]
    Closed,
    #[error("reading the file {path}: {source}")]
    File {
        path: String,
        source: std::io::Error,
    },
}

/// Scanner, epoch batcher and counters between a source and its station.
#[derive(Debug)]
pub struct FrameSink {
    station: Arc<StationHandle>,
    scanner: FrameScanner,
    batcher: EpochBatcher,
    counted: ScanStats,
    /// Present while a re-encoded format of the station is listened to.
    reencoder: Option<Box<Reencoder>>,
    /// The formats listened to during the current read.
    active: [bool; 2],
}

impl FrameSink {
    pub fn new(station: Arc<StationHandle>) -> FrameSink {
        FrameSink {
            station,
            scanner: FrameScanner::new(),
            batcher: EpochBatcher::new(),
            counted: ScanStats::default(),
            reencoder: None,
            active: [false; 2],
        }
    }

    /// Feeds received bytes; publishes every epoch completed by them.
    pub fn feed(&mut self, bytes: &[u8], now: Instant) {
        let s = &self.station.stats;
        s.bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
        self.scanner.push(bytes);
        self.active = self.station.formats_listened();
        if self.active.iter().any(|&a| a) {
            self.reencoder.get_or_insert_with(Default::default);
        } else {
            self.reencoder = None;
        }
        while let Some(frame) = self.scanner.next_frame() {
            self.station.saw_frame(frame.msg_type, &frame.raw);
            if let Some(r) = self.reencoder.as_mut() {
                r.push(&frame, self.active, now);
            }
            if let Some(batch) = self.batcher.push(frame.msg_type, &frame.raw, now) {
                self.publish(batch);
            }
        }
        self.count();
        if let Some(batch) = self.batcher.end_of_read(now) {
            self.publish(batch);
        }
    }

    fn publish(&mut self, batch: Batch) {
        self.station.stats.up.store(true, Ordering::Relaxed);
        if let Some(r) = self.reencoder.as_mut() {
            let position = self.station.position_frame();
            let encoded = r.finish(self.active, position.as_deref(), batch.received);
            for (format, b) in FORMATS.iter().zip(encoded) {
                if let Some(b) = b {
                    self.station.publish_format(*format, b);
                }
            }
        }
        self.station.publish(batch);
    }

    fn count(&mut self) {
        let st = self.scanner.stats();
        let s = &self.station.stats;
        s.crc_errors.fetch_add(
            st.crc_failures - self.counted.crc_failures,
            Ordering::Relaxed,
        );
        s.bytes_skipped.fetch_add(
            st.bytes_skipped - self.counted.bytes_skipped,
            Ordering::Relaxed,
        );
        self.counted = st;
    }

    /// Whether an epoch is open (the caller flushes it after [`EPOCH_IDLE`]).
    pub fn holds_open_epoch(&self) -> bool {
        self.batcher.holds_open_epoch()
    }

    /// Publishes the frames of an open epoch.
    pub fn flush(&mut self, now: Instant) {
        if let Some(batch) = self.batcher.flush(now) {
            self.publish(batch);
        }
    }

    /// The source is gone: whole frames already read are published, the
    /// bytes of a cut frame are dropped with the scanner.
    pub fn source_lost(&mut self, now: Instant) {
        self.flush(now);
        let cut = self.scanner.buffered() as u64;
        self.station
            .stats
            .bytes_skipped
            .fetch_add(cut, Ordering::Relaxed);
        self.scanner = FrameScanner::new();
        self.counted = ScanStats::default();
    }
}

/// Reads `reader` into `sink` until it ends, stalls or `cancel` fires.
/// `chunked` decodes an HTTP chunked body first. The stall timeout is read
/// from `limits` as it is now (a reload shortens or lengthens a running
/// wait).
pub async fn pump<R: AsyncRead + Unpin>(
    reader: &mut R,
    leftover: &[u8],
    mut chunked: Option<ChunkedDecoder>,
    sink: &mut FrameSink,
    mut limits: watch::Receiver<Limits>,
    cancel: &CancellationToken,
) -> Result<(), IngestError> {
    let mut buf = vec![0u8; READ_BUF];
    let mut body = Vec::new();
    let mut feed = |sink: &mut FrameSink, data: &[u8]| -> Result<bool, IngestError> {
        match chunked.as_mut() {
            Some(dec) => {
                body.clear();
                dec.decode(data, &mut body)?;
                sink.feed(&body, Instant::now());
                Ok(dec.is_done())
            }
            None => {
                sink.feed(data, Instant::now());
                Ok(false)
            }
        }
    };
    if !leftover.is_empty() && feed(sink, leftover)? {
        return Err(IngestError::Closed);
    }
    let mut last_data = Instant::now();
    let mut limits_alive = true;
    loop {
        let stall_timeout = limits.borrow().stall_timeout;
        let wait = if sink.holds_open_epoch() {
            EPOCH_IDLE
        } else {
            stall_timeout.saturating_sub(last_data.elapsed())
        };
        tokio::select! {
            _ = cancel.cancelled() => return Ok(()),
            r = limits.changed(), if limits_alive => {
                // New limits: compute the wait again.
                limits_alive = r.is_ok();
            }
            r = tokio::time::timeout(wait, reader.read(&mut buf)) => match r {
                Err(_) => {
                    if sink.holds_open_epoch() {
                        sink.flush(Instant::now());
                    }
                    if last_data.elapsed() >= stall_timeout {
                        return Err(IngestError::Stalled(stall_timeout));
                    }
                }
                Ok(Ok(0)) => return Err(IngestError::Closed),
                Ok(Ok(n)) => {
                    last_data = Instant::now();
                    if feed(sink, &buf[..n])? {
                        return Err(IngestError::Closed);
                    }
                }
                Ok(Err(e)) => return Err(IngestError::Read(e)),
            }
        }
    }
}

/// Capped exponential back-off with jitter (each wait drawn between half
/// and all of the current step).
#[derive(Debug, Clone)]
pub struct Backoff {
    min: Duration,
    max: Duration,
    step: Duration,
}

impl Backoff {
    pub fn new(min: Duration, max: Duration) -> Backoff {
        Backoff {
            min,
            max: max.max(min),
            step: min,
        }
    }

    /// The next wait.
    pub fn next_wait(&mut self) -> Duration {
        let step = self.step;
        self.step = (self.step * 2).min(self.max);
        let r = std::collections::hash_map::RandomState::new()
            .build_hasher()
            .finish();
        let fraction = 0.5 + 0.5 * (r as f64 / u64::MAX as f64);
        step.mul_f64(fraction)
    }

    /// After a session that delivered data: start from the minimum again.
    pub fn reset(&mut self) {
        self.step = self.min;
    }

    /// New bounds (a reload); the current step is kept within them.
    pub fn set_bounds(&mut self, min: Duration, max: Duration) {
        self.min = min;
        self.max = max.max(min);
        self.step = self.step.clamp(self.min, self.max);
    }
}

/// The GGA sentence of a position now (UTC time of day of the wall clock).
pub fn gga_sentence(pos_ecef_m: [f64; 3]) -> String {
    let tod_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
        % 86_400.0;
    Gga::from_position(ecef_to_geodetic(pos_ecef_m), tod_s).to_sentence()
}

/// Writes the GGA of `pos_ecef_m` every `interval` (the first one after
/// `interval`: the request carried one); never returns. A failed write
/// stops the writing, the reader then sees the connection end.
async fn send_gga<W: AsyncWrite + Unpin>(writer: &mut W, gga: Option<([f64; 3], Duration)>) {
    if let Some((pos, interval)) = gga {
        let mut tick = tokio::time::interval_at(tokio::time::Instant::now() + interval, interval);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tick.tick().await;
            if writer
                .write_all(gga_sentence(pos).as_bytes())
                .await
                .is_err()
            {
                break;
            }
        }
    }
    std::future::pending::<()>().await
}

async fn connect(host: &str, port: u16) -> Result<TcpStream, IngestError> {
    let addr = format!("{host}:{port}");
    match tokio::time::timeout(CONNECT_TIMEOUT, TcpStream::connect((host, port))).await {
        Err(_) => Err(IngestError::ConnectTimeout { addr }),
        Ok(Err(source)) => Err(IngestError::Connect { addr, source }),
        Ok(Ok(s)) => {
            let _ = s.set_nodelay(true);
            Ok(s)
        }
    }
}

/// Connects to an upstream caster and reads its answer; returns the stream,
/// the bytes after the head, and whether the body is chunked.
async fn ntrip_connect(
    src: &NtripSource,
    gga: Option<&str>,
) -> Result<(TcpStream, Vec<u8>, bool), IngestError> {
    let mut stream = connect(&src.host, src.port).await?;
    let creds = src
        .user
        .as_ref()
        .map(|u| Credentials::new(u, src.password.as_ref().map(|p| p.expose()).unwrap_or("")));
    let host = format!("{}:{}", src.host, src.port);
    let mut req = Vec::new();
    ntrip::write_get(
        &mut req,
        &GetRequest {
            version: match src.version {
                NtripVersion::V1 => ntrip::NtripVersion::V1,
                NtripVersion::V2 => ntrip::NtripVersion::V2,
            },
            host: &host,
            mount: &src.mount,
            credentials: creds.as_ref(),
            gga,
            user_agent: ntrip::AGENT,
        },
    )?;
    let handshake = async {
        stream.write_all(&req).await.map_err(IngestError::Read)?;
        let mut buf = Vec::with_capacity(1024);
        let mut tmp = [0u8; 1024];
        loop {
            let n = stream.read(&mut tmp).await.map_err(IngestError::Read)?;
            if n == 0 {
                return match ntrip::parse_response_at_eof(&buf)? {
                    Parsed::Complete { value, .. } => match value {
                        ServerReply::Sourcetable { .. } => Err(IngestError::SourcetableInstead),
                        _ => Err(IngestError::ClosedInHandshake),
                    },
                    Parsed::Incomplete => Err(IngestError::ClosedInHandshake),
                };
            }
            buf.extend_from_slice(&tmp[..n]);
            if let Parsed::Complete { value, consumed } = ntrip::parse_response(&buf)? {
                return match value {
                    ServerReply::Stream { chunked, .. } => Ok((buf.split_off(consumed), chunked)),
                    ServerReply::Sourcetable { .. } => Err(IngestError::SourcetableInstead),
                    ServerReply::SourceAccepted { .. } => Ok((buf.split_off(consumed), false)),
                };
            }
        }
    };
    let (leftover, chunked) = tokio::time::timeout(CONNECT_TIMEOUT, handshake)
        .await
        .map_err(|_| IngestError::ConnectTimeout { addr: host.clone() })??;
    Ok((stream, leftover, chunked))
}

/// The epochs of a recorded file, as batches of raw bytes.
fn file_epochs(bytes: &[u8]) -> Vec<Vec<u8>> {
    let mut scanner = FrameScanner::new();
    let mut batcher = EpochBatcher::new();
    let now = Instant::now();
    scanner.push(bytes);
    let mut out = Vec::new();
    while let Some(f) = scanner.next_frame() {
        if let Some(b) = batcher.push(f.msg_type, &f.raw, now) {
            out.push(b.bytes.to_vec());
        }
    }
    if let Some(b) = batcher.flush(now) {
        out.push(b.bytes.to_vec());
    }
    out
}

async fn run_file(
    src: &FileSource,
    sink: &mut FrameSink,
    cancel: &CancellationToken,
) -> Result<(), IngestError> {
    let bytes = tokio::fs::read(&src.path)
        .await
        .map_err(|source| IngestError::File {
            path: src.path.display().to_string(),
            source,
        })?;
    let epochs = file_epochs(&bytes);
    if epochs.is_empty() {
        return Err(IngestError::Closed);
    }
    let period = Duration::from_secs_f64(1.0 / src.rate_hz.max(1e-3));
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        for epoch in &epochs {
            tokio::select! {
                _ = cancel.cancelled() => return Ok(()),
                _ = tick.tick() => sink.feed(epoch, Instant::now()),
            }
        }
        if !src.looped {
            return Err(IngestError::Closed);
        }
    }
}

/// Runs one station's ingest until `cancel` (upload stations are fed by
/// their upload sessions instead; this returns at once for them).
pub async fn run_station(
    station: Station,
    handle: Arc<StationHandle>,
    mut limits: watch::Receiver<Limits>,
    cancel: CancellationToken,
) {
    let span = tracing::info_span!("station", station = %station.id);
    async move {
        let bounds = |l: &Limits| (l.reconnect_backoff_min, l.reconnect_backoff_max);
        let (min, max) = bounds(&limits.borrow_and_update());
        let mut backoff = Backoff::new(min, max);
        let mut sink = FrameSink::new(handle.clone());
        loop {
            let (min, max) = bounds(&limits.borrow_and_update());
            backoff.set_bounds(min, max);
            let frames_before = handle.stats.frames.load(Ordering::Relaxed);
            let result = match &station.source {
                Source::Upload(_) => return,
                Source::File(f) => {
                    handle.stats.connects.fetch_add(1, Ordering::Relaxed);
                    run_file(f, &mut sink, &cancel).await
                }
                Source::Tcp(TcpSource { host, port }) => {
                    session(&cancel, &handle, &mut sink, &limits, None, async {
                        connect(host, *port).await.map(|s| (s, Vec::new(), false))
                    })
                    .await
                }
                Source::Ntrip(n) => {
                    let gga = n
                        .gga_interval
                        .zip(station.position_ecef_m)
                        .map(|(interval, pos)| (pos, interval));
                    let first = gga.map(|(pos, _)| gga_sentence(pos));
                    let connecting = ntrip_connect(n, first.as_deref());
                    session(&cancel, &handle, &mut sink, &limits, gga, connecting).await
                }
            };
            sink.source_lost(Instant::now());
            if handle.stats.up.swap(false, Ordering::Relaxed) {
                handle.stats.disconnects.fetch_add(1, Ordering::Relaxed);
            }
            if cancel.is_cancelled() {
                return;
            }
            if let Source::File(f) = &station.source {
                if !f.looped && matches!(result, Err(IngestError::Closed)) {
                    info!("station file replayed to its end");
                    cancel.cancelled().await;
                    return;
                }
            }
            if handle.stats.frames.load(Ordering::Relaxed) > frames_before {
                backoff.reset();
            }
            let (min, max) = bounds(&limits.borrow_and_update());
            backoff.set_bounds(min, max);
            let wait = backoff.next_wait();
            match &result {
                Err(IngestError::Stalled(_)) => {
                    handle.stats.stalls.fetch_add(1, Ordering::Relaxed);
                    warn!(wait_s = wait.as_secs_f64(), "station stalled");
                }
                Err(e) => warn!(error = %e, wait_s = wait.as_secs_f64(), "station source lost"),
                Ok(()) => {}
            }
            let mut changed = limits.clone();
            tokio::select! {
                _ = cancel.cancelled() => return,
                _ = tokio::time::sleep(wait) => {}
                // New back-off limits: the wait is drawn again from them
                // (a reload shortens a long wait at once).
                Ok(()) = changed.changed() => {}
            }
        }
    }
    .instrument(span)
    .await
}

async fn session(
    cancel: &CancellationToken,
    handle: &StationHandle,
    sink: &mut FrameSink,
    limits: &watch::Receiver<Limits>,
    gga: Option<([f64; 3], Duration)>,
    connecting: impl std::future::Future<Output = Result<(TcpStream, Vec<u8>, bool), IngestError>>,
) -> Result<(), IngestError> {
    let (mut stream, leftover, chunked) = tokio::select! {
        _ = cancel.cancelled() => return Ok(()),
        r = connecting => r?,
    };
    handle.stats.connects.fetch_add(1, Ordering::Relaxed);
    info!("station connected");
    let dec = chunked.then(ChunkedDecoder::new);
    let (mut rd, mut wr) = stream.split();
    let r = tokio::select! {
        r = pump(&mut rd, &leftover, dec, sink, limits.clone(), cancel) => r,
        _ = send_gga(&mut wr, gga) => Ok(()),
    };
    debug!("station session ended");
    r
}
