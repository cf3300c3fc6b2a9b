//! The admin/status HTTP server (hyper 1, HTTP/1.1) on its own listener:
//! `/metrics` (Prometheus text format 0.0.4), `/status` (JSON: stations,
//! mounts, rovers, the network engine, pins), `/health` (200 `ok`), `/` (a
//! small HTML status page), and the operator endpoints of DESIGN §4:
//! `POST /admin/pin?user=NAME&network=ID` pins every session of a user
//! (current and future) to a network, `DELETE /admin/pin?user=NAME` unpins
//! (400 for bad parameters, 404 for an unknown network; with `[admin]
//! token_env` set they need `Authorization: Bearer TOKEN`, else 401).

use std::convert::Infallible;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use http_body_util::Full;
use hyper::body::{Bytes, Incoming};
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::TokioIo;
use serde_json::{json, Value};
use tokio::net::TcpListener;
use tracing::{debug, info, warn};

use crate::run::Shared;
use crate::session::SessionKind;

/// Serves the admin HTTP listener until shutdown.
pub async fn serve(listener: TcpListener, shared: Arc<Shared>) {
    loop {
        tokio::select! {
            _ = shared.shutdown.cancelled() => return,
            r = listener.accept() => match r {
                Ok((stream, peer)) => {
                    let s = shared.clone();
                    let shutdown = shared.shutdown.clone();
                    shared.tracker.spawn(async move {
                        let service = hyper::service::service_fn(move |req| {
                            let s = s.clone();
                            async move { Ok::<_, Infallible>(route(&s, req)) }
                        });
                        let conn = hyper::server::conn::http1::Builder::new()
                            .serve_connection(TokioIo::new(stream), service);
                        let mut conn = std::pin::pin!(conn);
                        let r = tokio::select! {
                            r = conn.as_mut() => r,
                            _ = shutdown.cancelled() => {
                                conn.as_mut().graceful_shutdown();
                                conn.await
                            }
                        };
                        if let Err(e) = r {
                            debug!(peer = %peer, error = %e, "admin connection error");
                        }
                    });
                }
                Err(e) => {
                    warn!(error = %e, "admin accept failed");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                }
            }
        }
    }
}

fn response(status: StatusCode, content_type: &str, body: String) -> Response<Full<Bytes>> {
    let mut r = Response::new(Full::new(Bytes::from(body)));
    *r.status_mut() = status;
    if let Ok(v) = hyper::header::HeaderValue::from_str(content_type) {
        r.headers_mut().insert(hyper::header::CONTENT_TYPE, v);
    }
    r
}

/// The `key=value` pairs of a query (names need no percent-decoding:
/// anything but `A-Z a-z 0-9 _ - .` is refused by the callers).
fn query_pairs(query: Option<&str>) -> Vec<(&str, &str)> {
    query
        .unwrap_or("")
        .split('&')
        .filter(|p| !p.is_empty())
        .map(|p| p.split_once('=').unwrap_or((p, "")))
        .collect()
}

fn json_response(status: StatusCode, body: Value) -> Response<Full<Bytes>> {
    response(status, "application/json", format!("{body}\n"))
}

/// `/admin/pin` (see the module notes).
fn pin(shared: &Shared, req: &Request<Incoming>) -> Response<Full<Bytes>> {
    let config = shared.config();
    if let Some(token) = config.admin.as_ref().and_then(|a| a.token.as_ref()) {
        let given = req
            .headers()
            .get(hyper::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        let ok = given.is_some_and(|g| {
            let (a, b) = (g.as_bytes(), token.expose().as_bytes());
            a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
        });
        if !ok {
            return json_response(
                StatusCode::UNAUTHORIZED,
                json!({"error": "a valid Authorization: Bearer token is required"}),
            );
        }
    }
    let Some(engine) = shared.engine.as_ref() else {
        return json_response(
            StatusCode::NOT_FOUND,
            json!({"error": "no network engine runs (no [[network]] configured)"}),
        );
    };
    let pairs = query_pairs(req.uri().query());
    let get = |k: &str| pairs.iter().find(|(key, _)| *key == k).map(|(_, v)| *v);
    let known = |k: &str| matches!(k, "user" | "network");
    if let Some((k, _)) = pairs.iter().find(|(k, _)| !known(k)) {
        return json_response(
            StatusCode::BAD_REQUEST,
            json!({"error": format!("unknown parameter {k:?}")}),
        );
    }
    let Some(user) = get("user").filter(|u| crate::config::is_name(u)) else {
        return json_response(
            StatusCode::BAD_REQUEST,
            json!({"error": "user=NAME is required (A-Z a-z 0-9 _ - .)"}),
        );
    };
    match *req.method() {
        Method::POST => {
            let Some(network) = get("network") else {
                return json_response(
                    StatusCode::BAD_REQUEST,
                    json!({"error": "network=ID is required"}),
                );
            };
            if !engine.networks().iter().any(|n| n == network) {
                return json_response(
                    StatusCode::NOT_FOUND,
                    json!({"error": format!("unknown network {network:?}"), "networks": engine.networks()}),
                );
            }
            engine.pin(user, network);
            info!(user, network, "sessions of the user pinned to a network");
            json_response(StatusCode::OK, json!({"user": user, "network": network}))
        }
        Method::DELETE => {
            if get("network").is_some() {
                return json_response(
                    StatusCode::BAD_REQUEST,
                    json!({"error": "DELETE takes only user=NAME"}),
                );
            }
            let was = engine.unpin(user);
            if was {
                info!(user, "user unpinned");
            }
            json_response(StatusCode::OK, json!({"user": user, "was_pinned": was}))
        }
        _ => response(
            StatusCode::METHOD_NOT_ALLOWED,
            "text/plain",
            "POST or DELETE\n".to_string(),
        ),
    }
}

fn route(shared: &Shared, req: Request<Incoming>) -> Response<Full<Bytes>> {
    if req.uri().path() == "/admin/pin" {
        return pin(shared, &req);
    }
    if req.method() != Method::GET && req.method() != Method::HEAD {
        return response(
            StatusCode::METHOD_NOT_ALLOWED,
            "text/plain",
            "method not allowed\n".to_string(),
        );
    }
    match req.uri().path() {
        "/metrics" => {
            let rovers: Vec<(String, u64)> = rovers_per_mount(shared);
            let mut text = crate::metrics::render(&shared.metrics, &shared.hub, &rovers);
            if let Some(engine) = &shared.engine {
                engine.render_metrics(&mut text);
            }
            response(StatusCode::OK, "text/plain; version=0.0.4", text)
        }
        "/status" => response(
            StatusCode::OK,
            "application/json",
            status(shared).to_string(),
        ),
        "/health" => response(StatusCode::OK, "text/plain", "ok\n".to_string()),
        "/" => response(StatusCode::OK, "text/html; charset=utf-8", page(shared)),
        _ => response(
            StatusCode::NOT_FOUND,
            "text/plain",
            "not found\n".to_string(),
        ),
    }
}

/// Rovers per configured mount (0 included).
fn rovers_per_mount(shared: &Shared) -> Vec<(String, u64)> {
    let live = shared.sessions.rovers_per_mount();
    shared
        .config()
        .mounts
        .keys()
        .map(|m| (m.clone(), live.get(m).copied().unwrap_or(0)))
        .collect()
}

/// Rovers listening to a station (the engine's tap is not a rover).
fn rovers_of(shared: &Shared, h: &crate::hub::StationHandle) -> usize {
    let taps = shared.engine.as_ref().map_or(0, |e| e.taps(&h.id));
    h.receivers().saturating_sub(taps)
}

/// The `/status` document.
pub fn status(shared: &Shared) -> Value {
    let config = shared.config();
    let stations: Vec<Value> = shared
        .hub
        .all()
        .iter()
        .map(|h| {
            let s = &h.stats;
            let g = |c: &std::sync::atomic::AtomicU64| c.load(Ordering::Relaxed);
            json!({
                "id": h.id,
                "up": h.is_up(),
                "source": config.stations.get(&h.id).map(|st| st.source.kind()),
                "bytes": g(&s.bytes),
                "frames": g(&s.frames),
                "crc_errors": g(&s.crc_errors),
                "bytes_skipped": g(&s.bytes_skipped),
                "epochs": g(&s.batches),
                "connects": g(&s.connects),
                "stalls": g(&s.stalls),
                "last_frame_unix_ms": g(&s.last_frame_unix_ms),
                "position_ecef_m": h.pos_ecef_m(),
                "rovers": rovers_of(shared, h),
            })
        })
        .collect();
    let live = shared.sessions.rovers_per_mount();
    let mounts: Vec<Value> = config
        .mounts
        .values()
        .map(|m| {
            json!({
                "name": m.name,
                "kind": m.kind.name(),
                "rovers": live.get(&m.name).copied().unwrap_or(0),
            })
        })
        .collect();
    let mut rovers = Vec::new();
    let mut uploads = Vec::new();
    for s in shared.sessions.all() {
        let station = s.station.lock().ok().and_then(|x| x.clone());
        match &s.kind {
            SessionKind::Rover { user, mount } => rovers.push(json!({
                "user": user,
                "mount": mount,
                "peer": s.peer.to_string(),
                "station": station,
                "since_unix_ms": s.started_unix_ms,
                "bytes_sent": s.bytes_sent(),
            })),
            SessionKind::Upload { station } => uploads.push(json!({
                "station": station,
                "peer": s.peer.to_string(),
                "since_unix_ms": s.started_unix_ms,
            })),
        }
    }
    json!({
        "caster": config.caster.name,
        "version": env!("CARGO_PKG_VERSION"),
        "uptime_s": shared.started.elapsed().as_secs_f64(),
        "restart_needed": shared.restart_needed(),
        "connections": shared.conns.total(),
        "stations": stations,
        "mounts": mounts,
        "rovers": rovers,
        "uploads": uploads,
        "engine": shared.engine.as_ref().map(|e| e.status_json()),
        "pins": shared.engine.as_ref().map(|e| e.pins()).unwrap_or_default(),
    })
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn page(shared: &Shared) -> String {
    let config = shared.config();
    let mut rows = String::new();
    for h in shared.hub.all() {
        rows.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            esc(&h.id),
            if h.is_up() { "up" } else { "down" },
            h.stats.bytes.load(Ordering::Relaxed),
            h.stats.frames.load(Ordering::Relaxed),
            h.stats.crc_errors.load(Ordering::Relaxed),
            rovers_of(shared, &h),
        ));
    }
    let mut mounts = String::new();
    let live = shared.sessions.rovers_per_mount();
    for m in config.mounts.values() {
        mounts.push_str(&format!(
            "<tr><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            esc(&m.name),
            m.kind.name(),
            live.get(&m.name).copied().unwrap_or(0)
        ));
    }
    format!(
        "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>{name} status</title>\
<style>body{{font-family:sans-serif}}table{{border-collapse:collapse}}td,th{{border:1px solid #999;padding:2px 8px}}</style>\
</head><body><h1>{name}</h1><p>cnrtkd {ver}, up {up:.0} s, {conns} connections. \
<a href=\"/status\">status JSON</a> · <a href=\"/metrics\">metrics</a></p>\
<h2>Stations</h2><table><tr><th>station</th><th>state</th><th>bytes</th><th>frames</th><th>CRC errors</th><th>rovers</th></tr>\n{rows}</table>\
<h2>Mounts</h2><table><tr><th>mount</th><th>kind</th><th>rovers</th></tr>\n{mounts}</table></body></html>\n",
        name = esc(&config.caster.name),
        ver = env!("CARGO_PKG_VERSION"),
        up = shared.started.elapsed().as_secs_f64(),
        conns = shared.conns.total(),
    )
}
