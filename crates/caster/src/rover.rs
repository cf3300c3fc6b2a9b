//! The NTRIP port: NTRIP 1.0 and 2.0 clients on the same listener (RTCM
//! 10410.1; v1 is told apart by its request line and headers, parsed by
//! cnrtk-proto's `parse_request` with its size caps). Requests: the
//! sourcetable (`GET /`), a rover stream (`GET /MOUNT`, Basic auth against
//! the users' argon2id hashes, per-user mount lists), and station uploads
//! (`SOURCE pass /MOUNT`, `POST /MOUNT`). Connection limits (total, per
//! address, per user) and a handshake timeout guard against floods and
//! slowloris clients.
//!
//! A rover gets one write per epoch batch. A relay rover's epochs are
//! written into its socket by the station's publisher
//! ([`crate::hub::RelaySlot`]); its task wakes only to read GGA lines or to
//! finish epochs the socket could not take at once. A `near` rover's task
//! reads the re-encoded broadcast of its station. Either queue is bounded
//! (a socket send buffer of `rover_queue_bytes` / 2, and a ring or queue
//! of epochs that drops the stale ones); a rover still behind
//! `rover_max_lag` is disconnected and counted, without slowing any other. GGA arrives in the `Ntrip-GGA` header or as lines in the stream;
//! a malformed one is counted and the session kept.

use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use cnrtk_gnss::coord::{geodetic_to_ecef, Geodetic};
use cnrtk_proto::chunked::ChunkedDecoder;
use cnrtk_proto::gga::{Gga, MAX_SENTENCE_LEN};
use cnrtk_proto::ntrip::{
    self, NtripError, NtripRequest, NtripVersion, Parsed, Reply, RequestKind, Role, AGENT,
};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::broadcast::error::RecvError;
use tracing::{debug, info, warn, Instrument};

use crate::auth::AuthOutcome;
use crate::config::{Source, User};
use crate::hub::{RelaySlot, SlotWork, StationHandle};
use crate::ingest::{pump, FrameSink};
use crate::metrics::Metrics;
use crate::mount::{near_candidates, plan, Candidate, MountPlan, NearSelector};
use crate::run::Shared;
use crate::session::{ConnGuard, SessionInfo, SessionKind};

/// Realm of the `WWW-Authenticate` challenge.
const REALM: &str = "cnrtk";

/// Accepts NTRIP connections until shutdown.
pub async fn accept_loop(listener: TcpListener, shared: Arc<Shared>) {
    loop {
        tokio::select! {
            _ = shared.shutdown.cancelled() => return,
            r = listener.accept() => match r {
                Ok((stream, peer)) => {
                    Metrics::inc(&shared.metrics.connections_accepted);
                    let cfg = shared.config();
                    let guard = shared.conns.try_connection(
                        peer.ip(),
                        cfg.limits.max_connections,
                        cfg.limits.max_connections_per_address,
                    );
                    let s = shared.clone();
                    shared.tracker.spawn(async move {
                        match guard {
                            Some(g) => handle(stream, peer, s, g).await,
                            None => {
                                Metrics::inc(&s.metrics.connections_refused_limit);
                                debug!(peer = %peer, "connection refused by a limit");
                                let mut out = Vec::new();
                                write_with_body(&mut out, NtripVersion::V1, 503, "Service Unavailable",
                                    "text/plain", "503 too many connections\r\n");
                                let mut stream = stream;
                                let _ = tokio::time::timeout(Duration::from_secs(2), stream.write_all(&out)).await;
                            }
                        }
                    });
                }
                Err(e) => {
                    warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }
    }
}

/// An HTTP answer with a body (our own statuses the proto writer lacks:
/// 404 + sourcetable for v2, 503 and 408 with an explanation).
pub fn write_with_body(
    out: &mut Vec<u8>,
    version: NtripVersion,
    status: u16,
    reason: &str,
    content_type: &str,
    body: &str,
) {
    let head = match version {
        NtripVersion::V1 => format!("HTTP/1.0 {status} {reason}\r\n"),
        NtripVersion::V2 => format!("HTTP/1.1 {status} {reason}\r\nNtrip-Version: Ntrip/2.0\r\n"),
    };
    out.extend_from_slice(head.as_bytes());
    out.extend_from_slice(
        format!(
            "Server: {AGENT}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            body.len()
        )
        .as_bytes(),
    );
    out.extend_from_slice(body.as_bytes());
}

enum HeadError {
    Timeout,
    Parse(NtripError),
    Closed,
}

async fn read_head(
    stream: &mut TcpStream,
    timeout: Duration,
) -> Result<(NtripRequest, Vec<u8>), HeadError> {
    let mut buf = Vec::with_capacity(512);
    let mut tmp = [0u8; 1024];
    let read = async {
        loop {
            let n = stream.read(&mut tmp).await.map_err(|_| HeadError::Closed)?;
            if n == 0 {
                return Err(HeadError::Closed);
            }
            buf.extend_from_slice(&tmp[..n]);
            match ntrip::parse_request(&buf) {
                Ok(Parsed::Complete { value, consumed }) => {
                    return Ok((value, buf.split_off(consumed)))
                }
                Ok(Parsed::Incomplete) => {
                    if buf.len() > ntrip::MAX_HEAD_BYTES {
                        return Err(HeadError::Parse(NtripError::HeadTooLong {
                            max: ntrip::MAX_HEAD_BYTES,
                        }));
                    }
                }
                Err(e) => return Err(HeadError::Parse(e)),
            }
        }
    };
    tokio::time::timeout(timeout, read)
        .await
        .unwrap_or(Err(HeadError::Timeout))
}

async fn send(stream: &mut TcpStream, out: &[u8]) {
    let _ = tokio::time::timeout(Duration::from_secs(5), async {
        let _ = stream.write_all(out).await;
        let _ = stream.shutdown().await;
    })
    .await;
}

async fn reply(stream: &mut TcpStream, version: NtripVersion, role: Role, r: Reply<'_>) {
    let mut out = Vec::new();
    ntrip::write_reply(&mut out, version, role, &r);
    send(stream, &out).await;
}

async fn handle(mut stream: TcpStream, peer: SocketAddr, shared: Arc<Shared>, guard: ConnGuard) {
    let _ = stream.set_nodelay(true);
    let cfg = shared.config();
    let (req, leftover) = tokio::select! {
        _ = shared.shutdown.cancelled() => return,
        r = read_head(&mut stream, cfg.limits.handshake_timeout) => match r {
            Ok(x) => x,
            Err(HeadError::Timeout) => {
                Metrics::inc(&shared.metrics.handshake_timeouts);
                debug!(peer = %peer, "handshake timed out");
                let mut out = Vec::new();
                write_with_body(&mut out, NtripVersion::V1, 408, "Request Timeout", "text/plain",
                    "408 the request was not completed in time\r\n");
                send(&mut stream, &out).await;
                return;
            }
            Err(HeadError::Parse(e)) => {
                Metrics::inc(&shared.metrics.handshake_errors);
                debug!(peer = %peer, error = %e, "bad request");
                reply(&mut stream, NtripVersion::V1, Role::Rover, Reply::BadRequest).await;
                return;
            }
            Err(HeadError::Closed) => return,
        },
    };
    match req.kind.clone() {
        RequestKind::Sourcetable => {
            Metrics::inc(&shared.metrics.sourcetable_requests);
            let body = sourcetable_body(&shared);
            reply(
                &mut stream,
                req.version,
                Role::Rover,
                Reply::Sourcetable { body: &body },
            )
            .await;
        }
        RequestKind::Stream { mount } => {
            rover(stream, peer, shared, req, leftover, mount, guard).await
        }
        RequestKind::Source { mount } => {
            upload(stream, peer, shared, req, leftover, mount, guard).await
        }
    }
}

fn sourcetable_body(shared: &Shared) -> String {
    let cfg = shared.config();
    crate::mount::sourcetable(
        &cfg,
        &shared.hub,
        &shared.ntrip_addr.ip().to_string(),
        shared.ntrip_addr.port(),
    )
}

#[allow(clippy::too_many_arguments)]
async fn rover(
    mut stream: TcpStream,
    peer: SocketAddr,
    shared: Arc<Shared>,
    req: NtripRequest,
    leftover: Vec<u8>,
    mount: String,
    _guard: ConnGuard,
) {
    let cfg = shared.config();
    let version = req.version;
    let Some(m) = cfg.mounts.get(&mount) else {
        Metrics::inc(&shared.metrics.unknown_mounts);
        debug!(peer = %peer, mount = %mount, "unknown mount");
        let body = sourcetable_body(&shared);
        match version {
            NtripVersion::V1 => {
                reply(
                    &mut stream,
                    version,
                    Role::Rover,
                    Reply::Sourcetable { body: &body },
                )
                .await
            }
            NtripVersion::V2 => {
                let mut out = Vec::new();
                write_with_body(
                    &mut out,
                    version,
                    404,
                    "Not Found",
                    "gnss/sourcetable",
                    &body,
                );
                send(&mut stream, &out).await;
            }
        }
        return;
    };
    let Some(creds) = req.credentials.as_ref() else {
        Metrics::inc(&shared.metrics.auth_failures);
        reply(
            &mut stream,
            version,
            Role::Rover,
            Reply::Unauthorized { realm: REALM },
        )
        .await;
        return;
    };
    let user: Option<&User> = cfg.users.get(&creds.user);
    match shared.auth.login(user, &creds.password, peer.ip()).await {
        AuthOutcome::Accepted => {}
        outcome => {
            warn!(peer = %peer, user = %creds.user, mount = %mount, limited = outcome == AuthOutcome::RateLimited, "rover login refused");
            reply(
                &mut stream,
                version,
                Role::Rover,
                Reply::Unauthorized { realm: REALM },
            )
            .await;
            return;
        }
    }
    let Some(user) = user else { return };
    if !user.mounts.iter().any(|x| x == &mount) {
        Metrics::inc(&shared.metrics.auth_failures);
        warn!(peer = %peer, user = %user.name, mount = %mount, "user may not read this mount");
        reply(
            &mut stream,
            version,
            Role::Rover,
            Reply::Unauthorized { realm: REALM },
        )
        .await;
        return;
    }
    let max = user
        .max_connections
        .unwrap_or(cfg.limits.max_connections_per_user);
    let Some(_user_guard) = shared.conns.try_user(&user.name, max) else {
        Metrics::inc(&shared.metrics.connections_refused_limit);
        let mut out = Vec::new();
        write_with_body(
            &mut out,
            version,
            503,
            "Service Unavailable",
            "text/plain",
            "503 too many sessions for this user\r\n",
        );
        send(&mut stream, &out).await;
        return;
    };
    let plan = plan(&m.kind);
    if let MountPlan::Unavailable { reason } = plan {
        let mut out = Vec::new();
        write_with_body(
            &mut out,
            version,
            503,
            "Service Unavailable",
            "text/plain",
            &format!("503 {reason}\r\n"),
        );
        send(&mut stream, &out).await;
        return;
    }
    let span = tracing::info_span!("rover", mount = %mount, user = %user.name, peer = %peer);
    let user_name = user.name.clone();
    drop(cfg);
    // The span is entered only around the session's log events, not on
    // every poll of its (hot) loop.
    if let MountPlan::Vrs(vrs) = plan {
        crate::vrs::serve(
            stream, peer, shared, req, leftover, mount, user_name, vrs, span,
        )
        .await;
        return;
    }
    rover_session(
        stream, peer, shared, req, leftover, mount, user_name, plan, span,
    )
    .await;
}

/// GGA lines from a rover's stream.
#[derive(Debug, Default)]
pub(crate) struct GgaLines {
    line: Vec<u8>,
    overflow: bool,
}

impl GgaLines {
    /// Feeds bytes; returns the last valid position (ECEF) among the lines
    /// completed by them.
    pub(crate) fn push(&mut self, bytes: &[u8], metrics: &Metrics) -> Option<[f64; 3]> {
        let mut pos = None;
        for &b in bytes {
            if b == b'\n' || b == b'\r' {
                if self.overflow {
                    Metrics::inc(&metrics.gga_malformed);
                } else if let Some(p) = line_gga(&self.line, metrics) {
                    pos = Some(p);
                }
                self.line.clear();
                self.overflow = false;
            } else if self.line.len() >= MAX_SENTENCE_LEN {
                self.overflow = true;
            } else {
                self.line.push(b);
            }
        }
        pos
    }
}

/// Parses one line if it holds a sentence (from its `$`).
pub(crate) fn line_gga(line: &[u8], metrics: &Metrics) -> Option<[f64; 3]> {
    let start = line.iter().position(|&b| b == b'$')?;
    let sentence = &line[start..];
    match Gga::parse(sentence) {
        Ok(g) => {
            Metrics::inc(&metrics.gga_received);
            let (lat, lon) = (g.lat_deg?, g.lon_deg?);
            let h = g.ellipsoidal_height_m().or(g.altitude_msl_m).unwrap_or(0.0);
            Some(geodetic_to_ecef(Geodetic::from_degrees(lat, lon, h)))
        }
        Err(e) => {
            Metrics::inc(&metrics.gga_malformed);
            debug!(error = %e, "malformed GGA");
            None
        }
    }
}

fn choose_near(
    selector: &mut NearSelector,
    shared: &Shared,
    pos: [f64; 3],
) -> Option<Arc<StationHandle>> {
    let stations = shared.hub.all();
    let cands = near_candidates(&stations);
    let c: Vec<Candidate<'_>> = cands
        .iter()
        .map(|(id, p, up)| Candidate {
            id,
            pos_ecef_m: *p,
            up: *up,
        })
        .collect();
    let id = selector.update(pos, &c, Instant::now())?;
    shared.hub.get(&id)
}

#[allow(clippy::too_many_arguments)]
async fn rover_session(
    mut stream: TcpStream,
    peer: SocketAddr,
    shared: Arc<Shared>,
    req: NtripRequest,
    leftover: Vec<u8>,
    mount: String,
    user: String,
    plan: MountPlan,
    span: tracing::Span,
) {
    let cfg = shared.config();
    let limits = cfg.limits.clone();
    drop(cfg);
    let v2 = req.version == NtripVersion::V2;
    let metrics = shared.metrics.clone();
    let _ = socket2::SockRef::from(&stream)
        .set_send_buffer_size((limits.rover_queue_bytes / 2).max(4096));
    let relay = match &plan {
        MountPlan::Relay { station } => match shared.hub.get(station) {
            Some(h) => Some(h),
            None => return,
        },
        _ => None,
    };
    // The proto writer owns the reply: `ICY 200 OK\r\n` and the data right
    // after it (v1), or the HTTP/1.1 head of a chunked body (v2).
    let mut out = Vec::new();
    ntrip::write_reply(&mut out, req.version, Role::Rover, &Reply::Stream);
    if stream.write_all(&out).await.is_err() {
        return;
    }
    Metrics::inc(&metrics.rover_sessions);
    let guard = shared.sessions.register(SessionInfo::new(
        SessionKind::Rover {
            user,
            mount: mount.clone(),
        },
        peer,
        None,
        shared.shutdown.child_token(),
    ));
    let info = guard.info.clone();
    let kick = info.kick.clone();
    let mut gga = GgaLines::default();
    let mut pos = req
        .gga
        .as_deref()
        .and_then(|g| line_gga(g.as_bytes(), &metrics));
    if let Some(p) = gga.push(&leftover, &metrics) {
        pos = Some(p);
    }
    if let Some(handle) = relay {
        let _ = pos;
        span.in_scope(|| info!(station = %handle.id, "rover connected"));
        if let Ok(mut s) = info.station.lock() {
            *s = Some(handle.id.clone());
        }
        let reason = relay_session(stream, &handle, &info, gga, &limits, v2, &metrics).await;
        let _enter = span.enter();
        if reason == "rover lagging" {
            warn!(
                max_lag_s = limits.rover_max_lag.as_secs_f64(),
                "rover disconnected: lagging"
            );
        } else {
            info!(
                reason,
                bytes = info.bytes.load(Ordering::Relaxed),
                "rover disconnected"
            );
        }
        drop(guard);
        return;
    }
    let (mut rd, mut wr) = stream.split();
    let mut buf = [0u8; 512];
    let mut selector = None;
    let handle = match &plan {
        MountPlan::Relay { .. } => None,
        MountPlan::Near {
            hysteresis_m,
            dwell,
            ..
        } => {
            let mut sel = NearSelector::new(*hysteresis_m, *dwell);
            let deadline = tokio::time::Instant::now() + limits.gga_timeout;
            let mut chosen = None;
            loop {
                if let Some(p) = pos {
                    chosen = choose_near(&mut sel, &shared, p);
                    if chosen.is_some() {
                        break;
                    }
                }
                tokio::select! {
                    _ = kick.cancelled() => break,
                    _ = tokio::time::sleep_until(deadline) => {
                        span.in_scope(|| info!("no GGA (or no station up) before the GGA timeout"));
                        break;
                    }
                    r = rd.read(&mut buf) => match r {
                        Ok(0) | Err(_) => break,
                        Ok(n) => pos = gga.push(&buf[..n], &metrics),
                    },
                }
            }
            selector = Some(sel);
            chosen
        }
        MountPlan::Unavailable { .. } | MountPlan::Vrs(_) => None,
    };
    let Some(mut handle) = handle else {
        return;
    };
    span.in_scope(|| info!(station = %handle.id, "rover connected"));
    if let Ok(mut s) = info.station.lock() {
        *s = Some(handle.id.clone());
    }
    // A `near` rover gets the station re-encoded as the mount's format.
    let format = match &plan {
        MountPlan::Near { format, .. } => Some(*format),
        _ => None,
    };
    let subscribe = |h: &StationHandle| match format {
        Some(f) => h.subscribe_format(f),
        None => h.subscribe(),
    };
    let mut rx = subscribe(&handle);
    let mut send_position = selector.is_some();
    let max_lag = limits.rover_max_lag;
    let mut reason = "rover closed";
    'session: loop {
        if send_position {
            send_position = false;
            if let Some(f) = handle.position_frame() {
                let mut chunk = Vec::new();
                let bytes: &[u8] = if v2 {
                    cnrtk_proto::chunked::encode_chunk(&f, &mut chunk);
                    &chunk
                } else {
                    &f
                };
                match tokio::time::timeout(max_lag, wr.write_all(bytes)).await {
                    Ok(Ok(())) => {
                        info.bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
                    }
                    _ => break 'session,
                }
            }
        }
        tokio::select! {
            biased;
            _ = kick.cancelled() => {
                reason = "session ended by the caster";
                break;
            }
            r = rx.recv() => match r {
                Ok(batch) => {
                    let age = batch.received.elapsed();
                    if age > max_lag {
                        Metrics::inc(&metrics.rover_lag_disconnects);
                        reason = "rover lagging";
                        break;
                    }
                    let bytes: &[u8] = if v2 { &batch.chunked } else { &batch.bytes };
                    // Fast path: the socket takes the whole epoch at once
                    // (no timer); else wait for it, at most until the lag
                    // limit, and never past a kick or shutdown.
                    let sent = match wr.try_write(bytes) {
                        Ok(n) => n,
                        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => 0,
                        Err(_) => break,
                    };
                    if sent < bytes.len() {
                        let rest = &bytes[sent..];
                        tokio::select! {
                            biased;
                            _ = kick.cancelled() => {
                                reason = "session ended by the caster during a write";
                                break;
                            }
                            r = tokio::time::timeout(max_lag - age, wr.write_all(rest)) => match r {
                                Ok(Ok(())) => {}
                                Ok(Err(_)) => break,
                                Err(_) => {
                                    Metrics::inc(&metrics.rover_lag_disconnects);
                                    reason = "rover lagging";
                                    break;
                                }
                            },
                        }
                    }
                    info.bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
                    metrics.rover_bytes_sent.fetch_add(bytes.len() as u64, Ordering::Relaxed);
                }
                Err(RecvError::Lagged(n)) => {
                    metrics.rover_epochs_dropped.fetch_add(n, Ordering::Relaxed);
                }
                Err(RecvError::Closed) => {
                    reason = "station removed";
                    break;
                }
            },
            r = rd.read(&mut buf) => match r {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    let Some(p) = gga.push(&buf[..n], &metrics) else { continue };
                    let Some(sel) = selector.as_mut() else { continue };
                    if let Some(next) = choose_near(sel, &shared, p) {
                        if next.id != handle.id {
                            Metrics::inc(&metrics.near_switches);
                            span.in_scope(|| info!(from = %handle.id, station = %next.id, "near rover switched station"));
                            handle = next;
                            rx = subscribe(&handle);
                            send_position = true;
                            if let Ok(mut s) = info.station.lock() {
                                *s = Some(handle.id.clone());
                            }
                        }
                    }
                }
            },
        }
    }
    if v2 && reason == "session ended by the caster" {
        let _ = tokio::time::timeout(Duration::from_millis(500), wr.write_all(b"0\r\n\r\n")).await;
    }
    let _enter = span.enter();
    if reason == "rover lagging" {
        warn!(
            max_lag_s = max_lag.as_secs_f64(),
            "rover disconnected: lagging"
        );
    } else {
        info!(
            reason,
            bytes = info.bytes.load(Ordering::Relaxed),
            "rover disconnected"
        );
    }
    drop(guard);
}

/// Writes all of `bytes` through a shared socket.
async fn write_all_shared(stream: &TcpStream, mut bytes: &[u8]) -> std::io::Result<()> {
    while !bytes.is_empty() {
        stream.writable().await?;
        match stream.try_write(bytes) {
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// A relay rover's slot in its station's publisher, for as long as this
/// lives: also when the session's task panics or is dropped, the publisher
/// stops writing into the socket (the slot owns it) and the socket closes.
struct Attached<'a> {
    handle: &'a StationHandle,
    slot: Arc<RelaySlot>,
}

impl<'a> Attached<'a> {
    fn new(handle: &'a StationHandle, slot: &Arc<RelaySlot>) -> Attached<'a> {
        handle.attach(slot.clone());
        Attached {
            handle,
            slot: slot.clone(),
        }
    }
}

impl Drop for Attached<'_> {
    fn drop(&mut self) {
        self.handle.detach(&self.slot);
    }
}

/// A relay rover after its `200`: attached to the station's publisher,
/// which writes each epoch into its socket; this task only reads GGA lines,
/// and finishes the epochs its socket could not take at once, within the
/// lag limit. Returns why the session ended.
async fn relay_session(
    stream: TcpStream,
    handle: &Arc<StationHandle>,
    info: &Arc<SessionInfo>,
    mut gga: GgaLines,
    limits: &crate::config::Limits,
    v2: bool,
    metrics: &Arc<Metrics>,
) -> &'static str {
    let slot = Arc::new(RelaySlot::new(stream, v2));
    // `/status` counts what the publisher wrote while the session lives.
    let _ = info.relay.set(Arc::downgrade(&slot));
    let attached = Attached::new(handle, &slot);
    let stream = &slot.stream;
    let kick = info.kick.clone();
    let max_lag = limits.rover_max_lag;
    let mut buf = [0u8; 512];
    let reason = 'session: loop {
        tokio::select! {
            biased;
            _ = kick.cancelled() => break "session ended by the caster",
            _ = slot.wake.notified() => loop {
                let (work, dropped) = slot.next();
                if dropped > 0 {
                    metrics.rover_epochs_dropped.fetch_add(dropped, Ordering::Relaxed);
                }
                let (batch, offset) = match work {
                    SlotWork::Idle => break,
                    SlotWork::Closed => break 'session "rover closed",
                    SlotWork::Write(b, o) => (b, o),
                };
                let age = batch.received.elapsed();
                if age > max_lag {
                    Metrics::inc(&metrics.rover_lag_disconnects);
                    break 'session "rover lagging";
                }
                let rest = &slot.bytes_of(&batch)[offset..];
                tokio::select! {
                    biased;
                    _ = kick.cancelled() => break 'session "session ended by the caster during a write",
                    r = tokio::time::timeout(max_lag - age, write_all_shared(stream, rest)) => match r {
                        Ok(Ok(())) => {
                            info.bytes.fetch_add(rest.len() as u64, Ordering::Relaxed);
                            metrics.rover_bytes_sent.fetch_add(rest.len() as u64, Ordering::Relaxed);
                        }
                        Ok(Err(_)) => break 'session "rover closed",
                        Err(_) => {
                            Metrics::inc(&metrics.rover_lag_disconnects);
                            break 'session "rover lagging";
                        }
                    },
                }
            },
            r = stream.readable() => {
                if r.is_err() {
                    break "rover closed";
                }
                match stream.try_read(&mut buf) {
                    Ok(0) => break "rover closed",
                    Ok(n) => {
                        // A relay mount needs no position; GGA is only counted.
                        let _ = gga.push(&buf[..n], metrics);
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                    Err(_) => break "rover closed",
                }
            }
        }
    };
    // The publisher writes nothing after this (not after the last chunk).
    drop(attached);
    if v2 && reason == "session ended by the caster" {
        let _ = tokio::time::timeout(
            Duration::from_millis(500),
            write_all_shared(stream, b"0\r\n\r\n"),
        )
        .await;
    }
    // What the publisher wrote moves to the session's own count.
    info.bytes
        .fetch_add(slot.take_bytes_sent(), Ordering::Relaxed);
    reason
}

#[allow(clippy::too_many_arguments)]
async fn upload(
    mut stream: TcpStream,
    peer: SocketAddr,
    shared: Arc<Shared>,
    req: NtripRequest,
    leftover: Vec<u8>,
    mount: String,
    _guard: ConnGuard,
) {
    let cfg = shared.config();
    let version = req.version;
    let found = cfg.stations.values().find_map(|s| match &s.source {
        Source::Upload(u) if u.mount == mount => Some((s.id.clone(), u.auth.clone())),
        _ => None,
    });
    let Some((station_id, auth)) = found else {
        Metrics::inc(&shared.metrics.upload_refused);
        warn!(peer = %peer, mount = %mount, "upload to an unknown mount");
        reply(&mut stream, version, Role::Source, Reply::NotFound).await;
        return;
    };
    let password = req
        .credentials
        .as_ref()
        .map(|c| c.password.as_str())
        .unwrap_or("");
    if shared.auth.upload(&auth, password, peer.ip()).await != AuthOutcome::Accepted {
        Metrics::inc(&shared.metrics.upload_refused);
        warn!(peer = %peer, station = %station_id, "upload refused: bad password");
        reply(
            &mut stream,
            version,
            Role::Source,
            Reply::Unauthorized { realm: REALM },
        )
        .await;
        return;
    }
    let Some(handle) = shared.hub.get(&station_id) else {
        reply(&mut stream, version, Role::Source, Reply::Unavailable).await;
        return;
    };
    if handle.upload_active.swap(true, Ordering::AcqRel) {
        Metrics::inc(&shared.metrics.upload_refused);
        warn!(peer = %peer, station = %station_id, "upload refused: the mount already has a source");
        reply(&mut stream, version, Role::Source, Reply::MountInUse).await;
        return;
    }
    struct Active(Arc<StationHandle>);
    impl Drop for Active {
        fn drop(&mut self) {
            self.0.upload_active.store(false, Ordering::Release);
        }
    }
    let _active = Active(handle.clone());
    let mut out = Vec::new();
    ntrip::write_reply(&mut out, version, Role::Source, &Reply::SourceAccepted);
    if stream.write_all(&out).await.is_err() {
        return;
    }
    Metrics::inc(&shared.metrics.upload_sessions);
    let guard = shared.sessions.register(SessionInfo::new(
        SessionKind::Upload {
            station: station_id.clone(),
        },
        peer,
        Some(station_id.clone()),
        shared.shutdown.child_token(),
    ));
    let span = tracing::info_span!("station", station = %station_id, peer = %peer);
    drop(cfg);
    async {
        info!("station upload started");
        handle.stats.connects.fetch_add(1, Ordering::Relaxed);
        let mut sink = FrameSink::new(handle.clone());
        let dec = req.chunked.then(ChunkedDecoder::new);
        let r = pump(
            &mut stream,
            &leftover,
            dec,
            &mut sink,
            shared.limits(),
            &guard.info.kick,
        )
        .await;
        sink.source_lost(Instant::now());
        if handle.stats.up.swap(false, Ordering::Relaxed) {
            handle.stats.disconnects.fetch_add(1, Ordering::Relaxed);
        }
        match r {
            Ok(()) => info!("station upload ended by the caster"),
            Err(e) => warn!(error = %e, "station upload ended"),
        }
    }
    .instrument(span)
    .await;
    drop(guard);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::Batch;

    #[tokio::test]
    async fn a_relay_slot_leaves_the_publisher_when_its_session_is_dropped() {
        let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let addr = listener.local_addr().expect("addr");
        let client = TcpStream::connect(addr).await.expect("connect");
        let (served, _) = listener.accept().await.expect("accept");
        let handle = StationHandle::new("S", None, 4);
        let slot = Arc::new(RelaySlot::new(served, false));
        // A session future dropped before it ends (a panic unwinds the same
        // way) still detaches its slot.
        let session = async {
            let _attached = Attached::new(&handle, &slot);
            std::future::pending::<()>().await;
        };
        let mut session = Box::pin(session);
        assert!(futures_poll_once(session.as_mut()).await);
        assert_eq!(handle.relay_rovers(), 1);
        drop(session);
        assert_eq!(handle.relay_rovers(), 0);
        // Nothing is written into the socket any more.
        handle.publish(Batch::new(vec![0xd3, 0, 0], 1, false, Instant::now()));
        drop(slot);
        let mut buf = [0u8; 8];
        let mut client = client;
        let n = tokio::time::timeout(Duration::from_secs(5), client.read(&mut buf))
            .await
            .expect("the socket closes")
            .expect("read");
        assert_eq!(n, 0, "the rover got {:?}", &buf[..n]);
    }

    /// Polls a future once; true if it is still pending.
    async fn futures_poll_once<F: std::future::Future>(mut f: std::pin::Pin<&mut F>) -> bool {
        std::future::poll_fn(|cx| std::task::Poll::Ready(f.as_mut().poll(cx).is_pending())).await
    }
}
