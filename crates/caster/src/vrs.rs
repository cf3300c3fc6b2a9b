//! `vrs` mountpoints (DESIGN §2.5, issue #7 items 2 and 4): one virtual
//! reference station per rover session, built from the engine's published
//! snapshot ([`crate::engine_task`]) by cnrtk-engine's `VrsGenerator`
//! (`L_v = (ρ_v − c·dt + δφ_u)/λ`, `P_v = ρ_v − c·dt + δρ_u`).
//!
//! - The rover's GGA chooses the network ([`crate::coverage`]: the polygon
//!   of its stations that holds it, else the nearest, with the mount's
//!   `switch_margin_m` and `dwell_s`); an operator's pin
//!   (`/admin/pin`) overrides it from the next epoch on.
//! - The virtual position v is the first GGA position, snapped to a
//!   `snap_m` grid of latitude/longitude (0 = exact), and kept for the
//!   session; the corrections are interpolated at the latest GGA.
//! - Each epoch: MSM7 or MSM4 (mount `format`, RTCM 10403.3 §3.5.12) for
//!   every system of the virtual epoch except GLONASS (so no 1230 is ever
//!   due), DF393 set on all but the last message; 1006 (DF025–DF028, DF141
//!   "non-physical station" set) and 1033 (DF228 receiver "CNRTK VRS") at
//!   the start, every `arp_interval_s` and whenever the station changes.
//! - A network change keeps the station ID and the generator's arcs when
//!   both networks sit on the common level (`NetworkSnapshot::leveled`),
//!   have their master's corrections and withhold no satellite; otherwise
//!   the rover is told by a new station: new DF003, fresh generator, its
//!   1006/1033 first — never a silent level jump.
//! - No GGA within `gga_timeout_s`, or a position farther than
//!   `[engine] max_distance_km` from every network: the session is closed,
//!   logged and counted; a position given in the request head (the v2
//!   `Ntrip-GGA` header) that is outside coverage is answered `403` with a
//!   text body before any stream starts.
//!
//! Per rover and epoch the work is interpolation, synthesis and encoding
//! on a borrowed snapshot (never a copy of it); what is the same for every
//! rover of an epoch (satellite states, the networks' served signals) is
//! built once by the engine thread and published with the snapshot
//! (`Published::geometry`, cnrtk-engine's `EpochGeometry`). The sessions
//! are tasks of the multi-thread runtime, so one epoch's rovers spread
//! over the cores; each epoch goes out as one write per rover.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use cnrtk_engine::snapshot::{LevelStatus, Snapshot};
use cnrtk_engine::vrs::{VrsGenerator, VrsOptions};
use cnrtk_gnss::coord::{ecef_to_geodetic, geodetic_to_ecef, Geodetic};
use cnrtk_gnss::{ObsEpoch, System};
use cnrtk_proto::msm::MsmKind;
use cnrtk_proto::msm_encode::{encode_msm, MsmEncodeOptions};
use cnrtk_proto::ntrip::{self, NtripRequest, NtripVersion, Reply, Role};
use cnrtk_proto::station::{encode_frame_of, ReceiverAntenna, StationArp, StationMessage};
use serde_json::{json, Value};
use std::fmt::Write as _;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tracing::{debug, info, warn};

use crate::config::{MountKind, MsmFormat};
use crate::coverage::{Coverage, NetworkSelector, Selection};
use crate::engine_task::{EngineService, Published};
use crate::hub::unix_ms;
use crate::metrics::{label, Histogram, Metrics};
use crate::rover::{line_gga, write_with_body, GgaLines};
use crate::run::Shared;
use crate::session::{SessionInfo, SessionKind};

/// Receiver type descriptor (DF228) of the virtual station.
pub const RECEIVER: &str = "CNRTK VRS";
/// Antenna descriptor (DF030): the IGS name of a null antenna (no phase
/// centre model), as virtual stations use.
pub const ANTENNA: &str = "ADVNULLANTENNA";
/// Upper bounds of the delay histogram (epoch published → rover write
/// done), seconds.
const DELAY_BUCKETS_S: [f64; 9] = [0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0];

/// How a `vrs` mount serves its rovers.
#[derive(Debug, Clone, PartialEq)]
pub struct VrsPlan {
    pub format: MsmFormat,
    /// Networks this mount may serve (empty: all).
    pub networks: Vec<String>,
    pub snap_m: f64,
    pub switch_margin_m: f64,
    pub dwell: Duration,
    pub arp_interval: Duration,
}

impl VrsPlan {
    /// The plan of a `vrs` mount kind.
    pub fn of(kind: &MountKind) -> Option<VrsPlan> {
        match kind {
            MountKind::Vrs {
                format,
                networks,
                snap_m,
                switch_margin_m,
                dwell,
                arp_interval,
            } => Some(VrsPlan {
                format: *format,
                networks: networks.clone(),
                snap_m: *snap_m,
                switch_margin_m: *switch_margin_m,
                dwell: *dwell,
                arp_interval: *arp_interval,
            }),
            _ => None,
        }
    }
}

/// What `/status` shows of one `vrs` rover.
#[derive(Debug, Clone)]
struct RoverView {
    user: String,
    mount: String,
    peer: SocketAddr,
    network: Option<String>,
    station_id: u16,
    virtual_pos_ecef_m: [f64; 3],
    pinned: Option<String>,
    switches: u64,
    new_stations: u64,
    epochs: u64,
}

/// Counters and live sessions of the `vrs` mounts.
#[derive(Debug)]
pub struct VrsBook {
    pub sessions: AtomicU64,
    pub no_gga: AtomicU64,
    pub out_of_coverage: AtomicU64,
    pub switches_kept: AtomicU64,
    pub switches_new_station: AtomicU64,
    /// Rovers moved off a network because its master was down.
    pub master_fallbacks: AtomicU64,
    pub epochs_sent: AtomicU64,
    pub synthesis_errors: AtomicU64,
    pub encode_errors: AtomicU64,
    pub lag_disconnects: AtomicU64,
    delay: Histogram<{ DELAY_BUCKETS_S.len() }>,
    next_id: AtomicU64,
    live: Mutex<BTreeMap<u64, RoverView>>,
}

impl Default for VrsBook {
    fn default() -> VrsBook {
        VrsBook {
            sessions: AtomicU64::new(0),
            no_gga: AtomicU64::new(0),
            out_of_coverage: AtomicU64::new(0),
            switches_kept: AtomicU64::new(0),
            switches_new_station: AtomicU64::new(0),
            master_fallbacks: AtomicU64::new(0),
            epochs_sent: AtomicU64::new(0),
            synthesis_errors: AtomicU64::new(0),
            encode_errors: AtomicU64::new(0),
            lag_disconnects: AtomicU64::new(0),
            delay: Histogram::new(DELAY_BUCKETS_S),
            next_id: AtomicU64::new(0),
            live: Mutex::new(BTreeMap::new()),
        }
    }
}

fn inc(c: &AtomicU64) {
    Metrics::inc(c);
}

impl VrsBook {
    fn observe_delay(&self, d: Duration) {
        self.delay.observe(d);
    }

    fn update(&self, id: u64, f: impl FnOnce(&mut RoverView)) {
        if let Ok(mut m) = self.live.lock() {
            if let Some(v) = m.get_mut(&id) {
                f(v);
            }
        }
    }

    /// The live `vrs` rovers (for `/status`).
    pub fn sessions_json(&self) -> Value {
        let Ok(m) = self.live.lock() else {
            return Value::Null;
        };
        Value::Array(
            m.values()
                .map(|v| {
                    let g = ecef_to_geodetic(v.virtual_pos_ecef_m);
                    json!({
                        "user": v.user,
                        "mount": v.mount,
                        "peer": v.peer.to_string(),
                        "network": v.network,
                        "station_id": v.station_id,
                        "virtual_position_ecef_m": v.virtual_pos_ecef_m,
                        "virtual_position_deg": [g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.height_m],
                        "pinned": v.pinned,
                        "switches": v.switches,
                        "new_stations": v.new_stations,
                        "epochs": v.epochs,
                    })
                })
                .collect(),
        )
    }

    /// Appends the `vrs` metrics (Prometheus text).
    pub fn render_metrics(&self, out: &mut String) {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        for (name, help, v) in [
            (
                "cnrtk_vrs_sessions_total",
                "vrs rover sessions started",
                g(&self.sessions),
            ),
            (
                "cnrtk_vrs_no_gga_total",
                "vrs rovers closed because no GGA came within gga_timeout_s",
                g(&self.no_gga),
            ),
            (
                "cnrtk_vrs_out_of_coverage_total",
                "vrs rovers refused or closed for a position outside coverage",
                g(&self.out_of_coverage),
            ),
            (
                "cnrtk_vrs_epochs_sent_total",
                "virtual station epochs written to rovers",
                g(&self.epochs_sent),
            ),
            (
                "cnrtk_vrs_synthesis_errors_total",
                "rover epochs not served because the network could not be interpolated",
                g(&self.synthesis_errors),
            ),
            (
                "cnrtk_vrs_encode_errors_total",
                "virtual epochs that could not be encoded",
                g(&self.encode_errors),
            ),
            (
                "cnrtk_vrs_lag_disconnects_total",
                "vrs rovers disconnected for lagging past rover_max_lag_s",
                g(&self.lag_disconnects),
            ),
        ] {
            crate::metrics::counter(out, name, help, v);
        }
        let name = "cnrtk_vrs_network_switches_total";
        let _ = writeln!(
            out,
            "# HELP {name} vrs rovers moved to another network, by whether the station was kept\n# TYPE {name} counter"
        );
        let _ = writeln!(
            out,
            "{name}{{continuity=\"kept\"}} {}",
            g(&self.switches_kept)
        );
        let _ = writeln!(
            out,
            "{name}{{continuity=\"new_station\"}} {}",
            g(&self.switches_new_station)
        );
        let name = "cnrtk_vrs_master_fallbacks_total";
        let _ = writeln!(
            out,
            "# HELP {name} vrs rovers moved to another network because the master of theirs was down\n# TYPE {name} counter\n{name} {}",
            g(&self.master_fallbacks)
        );
        let name = "cnrtk_vrs_rovers";
        let _ = writeln!(
            out,
            "# HELP {name} vrs rovers being served, per network\n# TYPE {name} gauge"
        );
        let mut per_net: BTreeMap<String, u64> = BTreeMap::new();
        if let Ok(m) = self.live.lock() {
            for v in m.values() {
                *per_net
                    .entry(v.network.clone().unwrap_or_default())
                    .or_insert(0) += 1;
            }
        }
        for (n, c) in per_net {
            let _ = writeln!(out, "{name}{{network=\"{}\"}} {c}", label(&n));
        }
        self.delay.render(
            out,
            "cnrtk_vrs_delay_seconds",
            "engine epoch published to the last byte written to a vrs rover",
        );
    }
}

/// Removes a session from the book on drop.
struct Registered<'a> {
    book: &'a VrsBook,
    id: u64,
}

impl Drop for Registered<'_> {
    fn drop(&mut self) {
        if let Ok(mut m) = self.book.live.lock() {
            m.remove(&self.id);
        }
    }
}

/// `pos_ecef_m` with latitude and longitude rounded to a grid of about
/// `snap_m` metres (height kept); unchanged for `snap_m <= 0`.
pub fn snap(pos_ecef_m: [f64; 3], snap_m: f64) -> [f64; 3] {
    if snap_m <= 0.0 {
        return pos_ecef_m;
    }
    const R_M: f64 = 6_371_000.0;
    let g = ecef_to_geodetic(pos_ecef_m);
    let dlat = snap_m / R_M;
    let dlon = snap_m / (R_M * g.lat_rad.cos().max(1e-3));
    geodetic_to_ecef(Geodetic {
        lat_rad: (g.lat_rad / dlat).round() * dlat,
        lon_rad: (g.lon_rad / dlon).round() * dlon,
        height_m: g.height_m,
    })
}

/// Whether network `id` has its master's corrections, fresh (not older
/// than `max_age_s`).
pub fn master_fresh(snapshot: &Snapshot, id: &str, max_age_s: f64) -> bool {
    snapshot.networks.get(id).is_some_and(|n| {
        snapshot
            .stations
            .get(&n.master)
            .is_some_and(|m| (0.0..=max_age_s).contains(&(snapshot.time - m.time)))
    })
}

/// Whether a rover may move from network `from` to `to` without a new
/// station: both on the common level, their masters' corrections present
/// and fresh, no satellite withheld.
pub fn continuity_kept(snapshot: &Snapshot, from: &str, to: &str, max_age_s: f64) -> bool {
    let ok = |id: &str| {
        snapshot.networks.get(id).is_some_and(|n| {
            n.leveled
                && n.withheld.is_empty()
                && snapshot
                    .stations
                    .get(&n.master)
                    .is_some_and(|m| (0.0..=max_age_s).contains(&(snapshot.time - m.time)))
        })
    };
    ok(from) && ok(to)
}

/// The 1006 and 1033 frames of a virtual station.
pub fn station_frames(station_id: u16, pos_ecef_m: [f64; 3], galileo: bool) -> Vec<u8> {
    let mut out = Vec::new();
    let arp = StationMessage::Arp(StationArp {
        station_id,
        itrf_year: 0,
        gps: true,
        glonass: false,
        galileo,
        reference_station_virtual: true,
        pos_ecef_m,
        single_receiver_oscillator: true,
        reserved: false,
        quarter_cycle: 0,
        antenna_height_m: Some(0.0),
    });
    let descr = StationMessage::ReceiverAntenna(ReceiverAntenna {
        station_id,
        antenna: ANTENNA.to_string(),
        setup_id: 0,
        antenna_serial: String::new(),
        receiver: RECEIVER.to_string(),
        firmware: env!("CARGO_PKG_VERSION").to_string(),
        receiver_serial: String::new(),
    });
    for m in [arp, descr] {
        // Fixed-size fields within their ranges: cannot fail.
        if let Ok(f) = encode_frame_of(&m) {
            out.extend_from_slice(&f);
        }
    }
    out
}

/// Appends the MSM frames of `epoch` (every system but GLONASS, in the
/// epoch's order, DF393 set on all but the last); the number of encoding
/// failures.
pub fn encode_epoch(epoch: &ObsEpoch, format: MsmFormat, out: &mut Vec<u8>) -> u32 {
    let kind = match format {
        MsmFormat::Msm7 => MsmKind::Msm7,
        MsmFormat::Msm4 => MsmKind::Msm4,
    };
    let mut systems: Vec<System> = epoch
        .sats
        .iter()
        .map(|s| s.sat.system)
        .filter(|s| *s != System::Glonass)
        .collect();
    systems.dedup();
    let last = systems.len().saturating_sub(1);
    let mut errors = 0;
    for (k, system) in systems.into_iter().enumerate() {
        let opts = MsmEncodeOptions {
            more_systems_follow: k < last,
            skip_unsupported_signals: true,
            ..MsmEncodeOptions::default()
        };
        match encode_msm(epoch, system, kind, epoch.station_id, &opts) {
            Ok(frames) => {
                for f in frames {
                    out.extend_from_slice(&f);
                }
            }
            Err(_) => errors += 1,
        }
    }
    errors
}

/// The coverage to judge a position by: the engine's latest, else one
/// built from the stations' configured or learnt positions.
fn coverage_now(engine: &EngineService, shared: &Shared) -> Arc<Coverage> {
    if let Some(p) = engine.latest() {
        return p.coverage.clone();
    }
    let cfg = shared.config();
    Arc::new(Coverage::new(cfg.networks.values().map(|n| {
        let pts = n
            .stations()
            .filter_map(|s| shared.hub.get(s)?.pos_ecef_m())
            .collect();
        (n.id.as_str(), pts)
    })))
}

/// The nearest network's distance when `pos` is outside coverage (`None`
/// inside, or while no station position is known).
fn outside(
    engine: &EngineService,
    shared: &Shared,
    plan: &VrsPlan,
    pos: [f64; 3],
) -> Option<Option<f64>> {
    let d = coverage_now(engine, shared).distances_m(pos, &plan.networks);
    let nearest = d
        .iter()
        .map(|x| x.1)
        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.min(x))));
    match nearest {
        // No station position known yet: judged at the first epoch.
        None => None,
        Some(n) if n <= engine.serve.max_distance_m => None,
        other => Some(other),
    }
}

fn vrs_options(engine: &EngineService, station_id: u16) -> VrsOptions {
    VrsOptions {
        interp: engine.serve.interp.clone(),
        max_level: LevelStatus::NetworkFixed,
        station_id,
        ..VrsOptions::default()
    }
}

/// Why a session ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum End {
    RoverClosed,
    Kicked,
    NoGga,
    OutsideCoverage,
    Lagging,
    EngineStopped,
}

impl End {
    fn reason(self) -> &'static str {
        match self {
            End::RoverClosed => "rover closed",
            End::Kicked => "session ended by the caster",
            End::NoGga => "no GGA before the GGA timeout",
            End::OutsideCoverage => "position outside coverage",
            End::Lagging => "rover lagging",
            End::EngineStopped => "network engine stopped",
        }
    }
}

/// Serves one rover of a `vrs` mount (after authentication) until it goes.
#[allow(clippy::too_many_arguments)]
pub(crate) async fn serve(
    mut stream: TcpStream,
    peer: SocketAddr,
    shared: Arc<Shared>,
    req: NtripRequest,
    leftover: Vec<u8>,
    mount: String,
    user: String,
    plan: VrsPlan,
    span: tracing::Span,
) {
    let version = req.version;
    let v2 = version == NtripVersion::V2;
    let Some(engine) = shared.engine.clone() else {
        let mut out = Vec::new();
        write_with_body(
            &mut out,
            version,
            503,
            "Service Unavailable",
            "text/plain",
            "503 the network engine is not running\r\n",
        );
        let _ = tokio::time::timeout(Duration::from_secs(5), stream.write_all(&out)).await;
        return;
    };
    let limits = shared.config().limits.clone();
    let metrics = shared.metrics.clone();
    let book = &engine.vrs;
    let mut gga = GgaLines::default();
    let mut pos = req
        .gga
        .as_deref()
        .and_then(|g| line_gga(g.as_bytes(), &metrics));
    if let Some(p) = gga.push(&leftover, &metrics) {
        pos = Some(p);
    }
    // A position in the request head is judged before the stream starts,
    // so the rover gets the reason as the HTTP status.
    if let Some(p) = pos {
        if let Some(nearest) = outside(&engine, &shared, &plan, p) {
            inc(&book.out_of_coverage);
            span.in_scope(|| {
                warn!(
                    nearest_km = nearest.map(|d| d / 1000.0),
                    "vrs rover refused: position outside coverage"
                )
            });
            let mut out = Vec::new();
            let body = format!(
                "403 position outside coverage: {} km from the nearest network, the limit is {} km\r\n",
                nearest.map_or("unknown".to_string(), |d| format!("{:.1}", d / 1000.0)),
                engine.serve.max_distance_m / 1000.0
            );
            write_with_body(&mut out, version, 403, "Forbidden", "text/plain", &body);
            let _ = tokio::time::timeout(Duration::from_secs(5), async {
                let _ = stream.write_all(&out).await;
                let _ = stream.shutdown().await;
            })
            .await;
            return;
        }
    }
    let _ = socket2::SockRef::from(&stream)
        .set_send_buffer_size((limits.rover_queue_bytes / 2).max(4096));
    let mut out = Vec::new();
    ntrip::write_reply(&mut out, version, Role::Rover, &Reply::Stream);
    if stream.write_all(&out).await.is_err() {
        return;
    }
    Metrics::inc(&metrics.rover_sessions);
    inc(&book.sessions);
    let guard = shared.sessions.register(SessionInfo {
        kind: SessionKind::Rover {
            user: user.clone(),
            mount: mount.clone(),
        },
        peer,
        started_unix_ms: unix_ms(),
        bytes: Default::default(),
        station: Default::default(),
        kick: shared.shutdown.child_token(),
    });
    let info = guard.info.clone();
    let kick = info.kick.clone();
    let (mut rd, mut wr) = stream.split();
    let mut buf = [0u8; 512];

    // The first GGA gives the virtual position.
    let deadline = tokio::time::Instant::now() + limits.gga_timeout;
    let mut end = None;
    while pos.is_none() && end.is_none() {
        tokio::select! {
            _ = kick.cancelled() => end = Some(End::Kicked),
            _ = tokio::time::sleep_until(deadline) => end = Some(End::NoGga),
            r = rd.read(&mut buf) => match r {
                Ok(0) | Err(_) => end = Some(End::RoverClosed),
                Ok(n) => pos = gga.push(&buf[..n], &metrics),
            },
        }
    }
    let first = match (pos, end) {
        (Some(p), None) => p,
        (_, e) => {
            let e = e.unwrap_or(End::RoverClosed);
            if e == End::NoGga {
                inc(&book.no_gga);
                span.in_scope(|| {
                    warn!(
                        gga_timeout_s = limits.gga_timeout.as_secs_f64(),
                        "vrs rover closed: no GGA before the GGA timeout"
                    )
                });
            }
            finish(&mut wr, v2, e, &info, &span).await;
            return;
        }
    };
    if let Some(nearest) = outside(&engine, &shared, &plan, first) {
        inc(&book.out_of_coverage);
        span.in_scope(|| {
            warn!(
                nearest_km = nearest.map(|d| d / 1000.0),
                "vrs rover closed: position outside coverage"
            )
        });
        finish(&mut wr, v2, End::OutsideCoverage, &info, &span).await;
        return;
    }
    let virtual_pos = snap(first, plan.snap_m);
    let mut station_id = engine.next_station_id();
    let mut generator = VrsGenerator::new(virtual_pos, vrs_options(&engine, station_id));
    let session_id = book.next_id.fetch_add(1, Ordering::Relaxed);
    if let Ok(mut m) = book.live.lock() {
        m.insert(
            session_id,
            RoverView {
                user: user.clone(),
                mount: mount.clone(),
                peer,
                network: None,
                station_id,
                virtual_pos_ecef_m: virtual_pos,
                pinned: None,
                switches: 0,
                new_stations: 0,
                epochs: 0,
            },
        );
    }
    let _registered = Registered {
        book,
        id: session_id,
    };
    {
        let g = ecef_to_geodetic(virtual_pos);
        span.in_scope(|| {
            info!(
                station_id,
                lat_deg = g.lat_rad.to_degrees(),
                lon_deg = g.lon_rad.to_degrees(),
                height_m = g.height_m,
                "vrs rover connected"
            )
        });
    }
    let mut selector = NetworkSelector::new(
        plan.switch_margin_m,
        plan.dwell,
        engine.serve.max_distance_m,
    );
    let max_age_s = engine.serve.interp.max_age_s;
    let max_lag = limits.rover_max_lag;
    let mut network: Option<String> = None;
    let mut latest = first;
    let mut last_arp: Option<Instant> = None;
    let mut galileo = false;
    let mut rx = engine.subscribe();
    // An epoch published before the rover came is served at once.
    rx.mark_changed();
    let mut frames: Vec<u8> = Vec::with_capacity(4096);
    let mut chunk: Vec<u8> = Vec::new();
    let end = 'session: loop {
        tokio::select! {
            biased;
            _ = kick.cancelled() => break End::Kicked,
            r = rx.changed() => {
                if r.is_err() {
                    break End::EngineStopped;
                }
                let Some(p) = rx.borrow_and_update().clone() else { continue };
                let now = Instant::now();
                // The network of this epoch: the pin, else the coverage.
                let pinned = engine
                    .pinned(&user)
                    .filter(|n| plan.networks.is_empty() || plan.networks.contains(n))
                    .filter(|n| p.snapshot.networks.contains_key(n));
                let target = match &pinned {
                    Some(n) => {
                        selector.set_current(n, now);
                        n.clone()
                    }
                    None => match selector.update(&p.coverage.distances_m(latest, &plan.networks), now) {
                        Selection::Network { id, .. } => id,
                        // No network position known yet: nothing to serve.
                        Selection::OutsideCoverage { nearest_m: None } => continue,
                        Selection::OutsideCoverage { nearest_m } => {
                            inc(&book.out_of_coverage);
                            span.in_scope(|| warn!(nearest_km = nearest_m.map(|d| d / 1000.0), "vrs rover closed: position outside coverage"));
                            break End::OutsideCoverage;
                        }
                    },
                };
                // A network whose master is down cannot be served: fall back
                // to the nearest network of the mount whose master is up (a
                // new station, as continuity cannot be kept), and say so.
                let target = if pinned.is_none() && !master_fresh(&p.snapshot, &target, max_age_s) {
                    let alt = p
                        .coverage
                        .distances_m(latest, &plan.networks)
                        .into_iter()
                        .filter(|(id, d)| {
                            *id != target
                                && *d <= engine.serve.max_distance_m
                                && master_fresh(&p.snapshot, id, max_age_s)
                        })
                        .min_by(|a, b| a.1.total_cmp(&b.1).then_with(|| a.0.cmp(&b.0)));
                    match alt {
                        Some((alt, _)) => {
                            if network.as_deref() != Some(alt.as_str()) {
                                inc(&book.master_fallbacks);
                                span.in_scope(|| warn!(network = %target, fallback = %alt, "vrs rover: master of its network is down, serving the nearest network with a master"));
                            }
                            selector.set_current(&alt, now);
                            alt
                        }
                        None => target,
                    }
                } else {
                    target
                };
                let mut new_station = last_arp.is_none();
                if let Some(from) = network.as_deref().filter(|f| *f != target) {
                    if continuity_kept(&p.snapshot, from, &target, max_age_s) {
                        inc(&book.switches_kept);
                        span.in_scope(|| info!(from, network = %target, station_id, "vrs rover changed network, station kept (common level)"));
                    } else {
                        inc(&book.switches_new_station);
                        let old = station_id;
                        station_id = engine.next_station_id();
                        generator = VrsGenerator::new(virtual_pos, vrs_options(&engine, station_id));
                        new_station = true;
                        span.in_scope(|| info!(from, network = %target, old_station_id = old, station_id, "vrs rover changed network, new station (level continuity not available)"));
                    }
                    book.update(session_id, |v| {
                        v.switches += 1;
                        v.new_stations += u64::from(new_station);
                    });
                }
                if network.as_deref() != Some(target.as_str()) {
                    if let Ok(mut s) = info.station.lock() {
                        *s = Some(target.clone());
                    }
                    book.update(session_id, |v| {
                        v.network = Some(target.clone());
                        v.station_id = station_id;
                    });
                    network = Some(target.clone());
                }
                book.update(session_id, |v| v.pinned = pinned.clone());
                let epoch = match generator.epoch_with(&p.snapshot, &target, latest, &p.store, &p.geometry) {
                    Ok(e) => e,
                    Err(e) => {
                        inc(&book.synthesis_errors);
                        debug!(network = %target, error = %e, "no virtual epoch");
                        continue;
                    }
                };
                frames.clear();
                let has_gal = epoch.sats.iter().any(|s| s.sat.system == System::Galileo);
                let arp_due = last_arp.is_none_or(|t| now.duration_since(t) >= plan.arp_interval);
                if new_station || arp_due || has_gal != galileo {
                    galileo = has_gal;
                    frames.extend_from_slice(&station_frames(station_id, virtual_pos, galileo));
                    last_arp = Some(now);
                }
                let errors = encode_epoch(&epoch, plan.format, &mut frames);
                if errors > 0 {
                    book.encode_errors.fetch_add(u64::from(errors), Ordering::Relaxed);
                }
                if frames.is_empty() {
                    continue;
                }
                let bytes: &[u8] = if v2 {
                    chunk.clear();
                    cnrtk_proto::chunked::encode_chunk(&frames, &mut chunk);
                    &chunk
                } else {
                    &frames
                };
                match write_epoch(&mut wr, bytes, &p, max_lag, &kick).await {
                    Ok(()) => {}
                    Err(e) => {
                        if e == End::Lagging {
                            inc(&book.lag_disconnects);
                            Metrics::inc(&metrics.rover_lag_disconnects);
                        }
                        break 'session e;
                    }
                }
                book.observe_delay(p.processed_at.elapsed());
                inc(&book.epochs_sent);
                book.update(session_id, |v| v.epochs += 1);
                info.bytes.fetch_add(bytes.len() as u64, Ordering::Relaxed);
                metrics.rover_bytes_sent.fetch_add(bytes.len() as u64, Ordering::Relaxed);
            }
            r = rd.read(&mut buf) => match r {
                Ok(0) | Err(_) => break End::RoverClosed,
                Ok(n) => {
                    if let Some(p) = gga.push(&buf[..n], &metrics) {
                        latest = p;
                    }
                }
            },
        }
    };
    finish(&mut wr, v2, end, &info, &span).await;
    drop(guard);
}

/// Writes one epoch: at once if the socket takes it, else waiting at most
/// until the epoch is `max_lag` old (never past a kick).
async fn write_epoch(
    wr: &mut tokio::net::tcp::WriteHalf<'_>,
    bytes: &[u8],
    p: &Published,
    max_lag: Duration,
    kick: &tokio_util::sync::CancellationToken,
) -> Result<(), End> {
    let age = p.processed_at.elapsed();
    if age > max_lag {
        return Err(End::Lagging);
    }
    let sent = match wr.try_write(bytes) {
        Ok(n) => n,
        Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => 0,
        Err(_) => return Err(End::RoverClosed),
    };
    if sent == bytes.len() {
        return Ok(());
    }
    tokio::select! {
        biased;
        _ = kick.cancelled() => Err(End::Kicked),
        r = tokio::time::timeout(max_lag - age, wr.write_all(&bytes[sent..])) => match r {
            Ok(Ok(())) => Ok(()),
            Ok(Err(_)) => Err(End::RoverClosed),
            Err(_) => Err(End::Lagging),
        },
    }
}

async fn finish(
    wr: &mut tokio::net::tcp::WriteHalf<'_>,
    v2: bool,
    end: End,
    info: &SessionInfo,
    span: &tracing::Span,
) {
    if v2 && end != End::RoverClosed {
        let _ = tokio::time::timeout(Duration::from_millis(500), wr.write_all(b"0\r\n\r\n")).await;
    }
    let _ = tokio::time::timeout(Duration::from_millis(500), wr.shutdown()).await;
    span.in_scope(|| {
        info!(
            reason = end.reason(),
            bytes = info.bytes.load(Ordering::Relaxed),
            "rover disconnected"
        )
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shared per-epoch geometry (what cnrtkd publishes with every
    /// epoch) gives the virtual observations of the unshared path, on the
    /// real CatNet networks: 20 rovers within ±5 km of MATA, moving, half of
    /// them moved from N1 to N2 halfway (the previous network is then
    /// interpolated too), every signal level served.
    #[test]
    fn shared_epoch_geometry_gives_the_same_virtual_observations_on_catnet() {
        use cnrtk_engine::driver::EngineOptions;
        use cnrtk_engine::geometry::EpochGeometry;
        use cnrtk_gnss::coord::enu_to_ecef;
        use cnrtk_tools::pipeline::Recorded;
        use cnrtk_tools::scenario::{self, parse_gpst};

        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../config/scenarios/catnet.toml");
        let mut scn = scenario::load(&path).expect("config/scenarios/catnet.toml");
        scn.start = parse_gpst("2010-03-18T06:00:00");
        scn.end = parse_gpst("2010-03-18T06:30:00");
        let rec = Recorded::load(&scn).expect("CatNet data (CNRTK_DATA)");
        let mut engine = rec.engine(None, EngineOptions::default()).expect("engine");
        let feed = ["GARR", "CREU", "EBRE"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let mut snaps = Vec::new();
        rec.run(&mut engine, Some(&feed), |_, out| {
            snaps.push(out.snapshot.clone())
        });
        let store = engine.ephemerides().clone();
        let mata = rec.station("MATA").expect("MATA").arp_ecef_m;
        let origin = ecef_to_geodetic(mata);
        let at = |e: f64, n: f64| {
            let d = enu_to_ecef(origin, [e, n, 0.0]);
            [mata[0] + d[0], mata[1] + d[1], mata[2] + d[2]]
        };
        let opts = VrsOptions {
            max_level: LevelStatus::Float,
            ..VrsOptions::default()
        };
        let mut rovers: Vec<(VrsGenerator, VrsGenerator, [f64; 2])> = (0..20)
            .map(|i| {
                let e = ((i * 7919) % 10_000) as f64 - 5000.0;
                let n = ((i * 104_729) % 10_000) as f64 - 5000.0;
                let g = VrsGenerator::new(at(e, n), opts.clone());
                (g.clone(), g, [e, n])
            })
            .collect();
        let half = snaps.len() / 2;
        let (mut compared, mut worst_m, mut worst_doppler_hz) = (0usize, 0.0f64, 0.0f64);
        for (k, snap) in snaps.iter().enumerate() {
            let shared = EpochGeometry::new(snap, &store, &opts.interp);
            for (i, (plain, with, en)) in rovers.iter_mut().enumerate() {
                let user = at(en[0] + 10.0 * k as f64, en[1]);
                let net = if i % 2 == 1 && k >= half { "N2" } else { "N1" };
                let a = plain.epoch(snap, net, user, &store);
                let b = with.epoch_with(snap, net, user, &store, &shared);
                let (a, b) = match (a, b) {
                    (Ok(a), Ok(b)) => (a, b),
                    (Err(x), Err(y)) => {
                        assert_eq!(x, y);
                        continue;
                    }
                    other => panic!("one path failed: {other:?}"),
                };
                assert_eq!(a.sats.len(), b.sats.len());
                for (sa, sb) in a.sats.iter().zip(&b.sats) {
                    assert_eq!(sa.sat, sb.sat);
                    assert_eq!(sa.signals.len(), sb.signals.len());
                    for (oa, ob) in sa.signals.iter().zip(&sb.signals) {
                        assert_eq!(oa.code, ob.code);
                        assert_eq!(oa.loss_of_lock, ob.loss_of_lock);
                        assert_eq!(oa.lock_s, ob.lock_s);
                        let lam = cnrtk_gnss::signal::wavelength_m(sa.sat.system, oa.code, None)
                            .expect("GPS wavelength");
                        let d = |x: Option<f64>, y: Option<f64>| match (x, y) {
                            (Some(x), Some(y)) => (x - y).abs(),
                            (None, None) => 0.0,
                            _ => f64::INFINITY,
                        };
                        worst_m = worst_m
                            .max(d(oa.pseudorange_m, ob.pseudorange_m))
                            .max(d(oa.phase_cycles, ob.phase_cycles) * lam);
                        worst_doppler_hz = worst_doppler_hz.max(d(oa.doppler_hz, ob.doppler_hz));
                        compared += 1;
                    }
                }
            }
        }
        assert!(compared > 10_000, "only {compared} observations compared");
        assert!(worst_m <= 1e-4, "observations differ by up to {worst_m} m");
        assert!(
            worst_doppler_hz <= 1e-4,
            "Doppler differs by up to {worst_doppler_hz} Hz"
        );
    }

    #[test]
    fn snap_rounds_to_grid_and_zero_keeps_position() {
        let p = geodetic_to_ecef(Geodetic::from_degrees(41.53993, 2.428859, 123.6));
        assert_eq!(snap(p, 0.0), p);
        let s = snap(p, 1000.0);
        let d = ((s[0] - p[0]).powi(2) + (s[1] - p[1]).powi(2) + (s[2] - p[2]).powi(2)).sqrt();
        assert!(d > 0.0 && d < 800.0, "moved {d} m");
        // Two nearby positions in one cell snap to the same point.
        let q = geodetic_to_ecef(Geodetic::from_degrees(41.53993, 2.428859 + 1e-5, 123.6));
        let t = snap(q, 1000.0);
        let d = ((t[0] - s[0]).powi(2) + (t[1] - s[1]).powi(2) + (t[2] - s[2]).powi(2)).sqrt();
        assert!(d < 1e-6, "{d} m apart");
    }

    #[test]
    fn station_frames_decode_as_virtual_1006_and_1033() {
        let pos = [4776835.5870, 202618.9947, 4207574.6304];
        let bytes = station_frames(77, pos, false);
        let mut scanner = cnrtk_proto::frame::FrameScanner::new();
        scanner.push(&bytes);
        let a = scanner.next_frame().expect("1006");
        let b = scanner.next_frame().expect("1033");
        assert!(scanner.next_frame().is_none());
        match cnrtk_proto::station::decode(a.msg_type, &a.payload).expect("decodes") {
            StationMessage::Arp(arp) => {
                assert_eq!(a.msg_type, 1006);
                assert_eq!(arp.station_id, 77);
                assert!(arp.reference_station_virtual);
                for (got, want) in arp.pos_ecef_m.iter().zip(pos) {
                    assert!((got - want).abs() < 1e-4);
                }
            }
            other => panic!("{other:?}"),
        }
        match cnrtk_proto::station::decode(b.msg_type, &b.payload).expect("decodes") {
            StationMessage::ReceiverAntenna(r) => {
                assert_eq!(r.receiver, RECEIVER);
                assert_eq!(r.station_id, 77);
            }
            other => panic!("{other:?}"),
        }
    }
}
