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
//! (`Published::geometry`, cnrtk-engine's `EpochGeometry`).
//!
//! No rover's task is woken per epoch. After the first GGA a session hands
//! its socket (non-blocking, taken off the runtime) to a [`VrsSlot`] in the
//! [`VrsBook`]; one OS thread, the epoch server ([`spawn_server`]), gets
//! every published epoch and serves all live slots, spread over the cores
//! ([`crate::fanout`]): for each rover it reads the GGA lines sent since the
//! last epoch, chooses the network, makes and encodes the virtual epoch and
//! writes it with one non-blocking write. Only what a socket does not take
//! goes back to the session's task, which finishes it within
//! `rover_max_lag_s` (the server skips that rover's epochs meanwhile, and
//! counts them) or drops the rover as lagging. A rover that closed is
//! noticed by the server's read at the next epoch, or, while no epoch
//! comes, by the server's read of every rover each [`IDLE_READ`] (no
//! session has a timer of its own).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use cnrtk_engine::snapshot::{LevelStatus, Snapshot};
use cnrtk_engine::vrs::{VrsBuffers, VrsGenerator, VrsOptions};
use cnrtk_gnss::coord::{ecef_to_geodetic, geodetic_to_ecef, Geodetic};
use cnrtk_gnss::{ObsEpoch, System};
use cnrtk_proto::msm::MsmKind;
use cnrtk_proto::msm_encode::{encode_msm_into, MsmEncodeOptions};
use cnrtk_proto::ntrip::{self, NtripRequest, NtripVersion, Reply, Role};
use cnrtk_proto::station::{encode_frame_of, ReceiverAntenna, StationArp, StationMessage};
use serde_json::{json, Value};
use std::fmt::Write as _;
use std::io::{Read as _, Write as _};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::Notify;
use tracing::{debug, error, info, warn};

use crate::config::{MountKind, MsmFormat};
use crate::coverage::{Coverage, NetworkSelector, Selection};
use crate::engine_task::{EngineService, Published};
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
    /// Epochs a rover missed because its socket had not taken the one
    /// before yet.
    pub epochs_skipped: AtomicU64,
    delay: Histogram<{ DELAY_BUCKETS_S.len() }>,
    next_id: AtomicU64,
    /// The live sessions, by id: what the epoch server serves.
    live: Mutex<BTreeMap<u64, Arc<VrsSlot>>>,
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
            epochs_skipped: AtomicU64::new(0),
            delay: Histogram::new(DELAY_BUCKETS_S),
            next_id: AtomicU64::new(0),
            live: Mutex::new(BTreeMap::new()),
        }
    }
}

fn inc(c: &AtomicU64) {
    Metrics::inc(c);
}

/// Locks a mutex, taking the data of a poisoned one as it is (a panic in
/// one rover's work must not stop the others).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl VrsBook {
    /// The live sessions now.
    fn slots(&self) -> Vec<Arc<VrsSlot>> {
        lock(&self.live).values().cloned().collect()
    }

    /// The live `vrs` rovers (for `/status`).
    pub fn sessions_json(&self) -> Value {
        Value::Array(
            self.slots()
                .iter()
                .map(|slot| {
                    let st = lock(&slot.state);
                    let g = ecef_to_geodetic(st.virtual_pos);
                    json!({
                        "user": slot.user,
                        "mount": slot.mount,
                        "peer": slot.peer.to_string(),
                        "network": st.network,
                        "station_id": st.station_id,
                        "virtual_position_ecef_m": st.virtual_pos,
                        "virtual_position_deg": [g.lat_rad.to_degrees(), g.lon_rad.to_degrees(), g.height_m],
                        "pinned": st.pinned,
                        "switches": st.switches,
                        "new_stations": st.new_stations,
                        "epochs": st.epochs,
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
                "cnrtk_vrs_epochs_skipped_total",
                "rover epochs not served because the rover's socket had not taken the epoch before",
                g(&self.epochs_skipped),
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
        for slot in self.slots() {
            let network = lock(&slot.state).network.clone().unwrap_or_default();
            *per_net.entry(network).or_insert(0) += 1;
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
        lock(&self.book.live).remove(&self.id);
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
    // The epoch's systems in order, once each (no allocation).
    let systems = || {
        let mut last = None;
        epoch
            .sats
            .iter()
            .map(|s| s.sat.system)
            .filter(|s| *s != System::Glonass)
            .filter(move |s| {
                let new = last != Some(*s);
                last = Some(*s);
                new
            })
    };
    let count = systems().count();
    let mut errors = 0;
    for (k, system) in systems().enumerate() {
        let opts = MsmEncodeOptions {
            more_systems_follow: k + 1 < count,
            skip_unsupported_signals: true,
            ..MsmEncodeOptions::default()
        };
        if encode_msm_into(epoch, system, kind, epoch.station_id, &opts, out).is_err() {
            errors += 1;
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
    let coverage = coverage_now(engine, shared);
    let d = coverage.distances_m(pos, &plan.networks);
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
    /// Serving the rover's epoch panicked (a bug): only this rover is ended.
    Internal,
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
            End::Internal => "internal error while serving the rover",
        }
    }
}

/// An epoch the rover's socket did not take whole: the session's task
/// writes the rest, and the epoch server skips the rover meanwhile.
#[derive(Debug)]
struct Behind {
    rest: Vec<u8>,
    /// When its epoch was published (the lag limit counts from there).
    processed_at: Instant,
    /// The bytes hold observations (MSM), not only station frames: the
    /// epoch counts as served once they are written.
    observations: bool,
}

/// The virtual station of one session, as the epoch server keeps it.
#[derive(Debug)]
struct SlotState {
    /// The rover's GGA lines as they come, and the latest position (ECEF).
    gga: GgaLines,
    latest: [f64; 3],
    /// When the socket was last read.
    last_read: Instant,
    generator: VrsGenerator,
    selector: NetworkSelector,
    network: Option<String>,
    station_id: u16,
    virtual_pos: [f64; 3],
    pinned: Option<String>,
    last_arp: Option<Instant>,
    galileo: bool,
    /// The last epoch served (`Published::seq`).
    last_seq: Option<u64>,
    frames: Vec<u8>,
    chunk: Vec<u8>,
    behind: Option<Behind>,
    end: Option<End>,
    switches: u64,
    new_stations: u64,
    epochs: u64,
}

/// One `vrs` rover session as the epoch server sees it: its socket (shared
/// with the session's task, which finishes what the socket did not take at
/// once and reads the GGA lines while no epoch comes), its latest position
/// and its virtual station.
#[derive(Debug)]
pub(crate) struct VrsSlot {
    /// Non-blocking, and no longer registered with the runtime: nothing
    /// wakes for the rover's GGA lines, the epoch server reads them.
    stream: std::net::TcpStream,
    v2: bool,
    user: String,
    mount: String,
    peer: SocketAddr,
    plan: VrsPlan,
    max_lag: Duration,
    span: tracing::Span,
    info: Arc<SessionInfo>,
    state: Mutex<SlotState>,
    /// Woken when the slot has bytes left for the session's task, or ended.
    wake: Notify,
}

/// What one worker thread counted over one epoch's rovers, and its
/// scratch buffers for the virtual epochs (reused from rover to rover).
#[derive(Debug, Default)]
struct Tally {
    epochs: u64,
    bytes: u64,
    delays: Vec<Duration>,
    bufs: VrsBuffers,
}

impl Tally {
    fn flush(self, book: &VrsBook, metrics: &Metrics) {
        book.epochs_sent.fetch_add(self.epochs, Ordering::Relaxed);
        metrics
            .rover_bytes_sent
            .fetch_add(self.bytes, Ordering::Relaxed);
        book.delay.observe_all(&self.delays);
    }
}

/// What every rover of one epoch shares.
struct EpochCtx<'a> {
    engine: &'a EngineService,
    metrics: &'a Metrics,
    p: &'a Published,
    pins: BTreeMap<String, String>,
    max_age_s: f64,
}

impl<'a> EpochCtx<'a> {
    fn new(engine: &'a EngineService, metrics: &'a Metrics, p: &'a Published) -> EpochCtx<'a> {
        EpochCtx {
            engine,
            metrics,
            p,
            pins: engine.pins(),
            max_age_s: engine.serve.interp.max_age_s,
        }
    }
}

impl VrsSlot {
    /// Ends the session (the epoch server skips it from now on) and wakes
    /// its task.
    fn end(&self, st: &mut SlotState, end: End) {
        if st.end.is_none() {
            st.end = Some(end);
        }
        self.wake.notify_one();
    }

    /// Ends the session as lagging, counted once whichever side (the epoch
    /// server or the session's task) finds it first.
    fn end_lagging(&self, st: &mut SlotState, book: &VrsBook, metrics: &Metrics) {
        if st.end.is_none() {
            inc(&book.lag_disconnects);
            Metrics::inc(&metrics.rover_lag_disconnects);
        }
        self.end(st, End::Lagging);
    }

    /// Why the session was ended by the server, if it was.
    fn ended(&self) -> Option<End> {
        lock(&self.state).end
    }

    /// Serves epoch `ctx.p` to this rover: chooses its network, makes and
    /// encodes the virtual epoch, and writes it with one non-blocking write
    /// (what the socket does not take is left to the session's task).
    fn serve_epoch(&self, ctx: &EpochCtx<'_>, tally: &mut Tally) {
        let mut guard = lock(&self.state);
        let st = &mut *guard;
        let p = ctx.p;
        let book = &ctx.engine.vrs;
        if st.end.is_some() || st.last_seq == Some(p.seq) {
            return;
        }
        if let Err(e) = self.read_gga(st, ctx.metrics) {
            self.end(st, e);
            return;
        }
        let latest = st.latest;
        if let Some(b) = &st.behind {
            if b.processed_at.elapsed() > self.max_lag {
                self.end_lagging(st, book, ctx.metrics);
            } else {
                inc(&book.epochs_skipped);
            }
            return;
        }
        st.last_seq = Some(p.seq);
        let now = Instant::now();
        let engine = ctx.engine;
        let plan = &self.plan;
        let span = &self.span;
        // The network of this epoch: the pin, else the coverage.
        let pinned = ctx
            .pins
            .get(&self.user)
            .filter(|n| plan.networks.is_empty() || plan.networks.contains(n))
            .filter(|n| p.snapshot.networks.contains_key(*n));
        // Borrowed from the pins or the epoch's coverage: no allocation
        // per rover-epoch while the network stays the same.
        let target: &str = match pinned {
            Some(n) => {
                st.selector.set_current(n, now);
                n
            }
            None => match st
                .selector
                .update(&p.coverage.distances_m(latest, &plan.networks), now)
            {
                Selection::Network { id, .. } => id,
                // No network position known yet: nothing to serve.
                Selection::OutsideCoverage { nearest_m: None } => return,
                Selection::OutsideCoverage { nearest_m } => {
                    inc(&book.out_of_coverage);
                    span.in_scope(|| {
                        warn!(
                            nearest_km = nearest_m.map(|d| d / 1000.0),
                            "vrs rover closed: position outside coverage"
                        )
                    });
                    self.end(st, End::OutsideCoverage);
                    return;
                }
            },
        };
        // A network whose master is down cannot be served: fall back to
        // the nearest network of the mount whose master is up (a new
        // station, as continuity cannot be kept), and say so.
        let target = if pinned.is_none() && !master_fresh(&p.snapshot, target, ctx.max_age_s) {
            let alt = p
                .coverage
                .distances_m(latest, &plan.networks)
                .into_iter()
                .filter(|(id, d)| {
                    *id != target
                        && *d <= engine.serve.max_distance_m
                        && master_fresh(&p.snapshot, id, ctx.max_age_s)
                })
                .min_by(|a, b| a.1.total_cmp(&b.1).then_with(|| a.0.cmp(b.0)));
            match alt {
                Some((alt, _)) => {
                    if st.network.as_deref() != Some(alt) {
                        inc(&book.master_fallbacks);
                        span.in_scope(|| warn!(network = %target, fallback = %alt, "vrs rover: master of its network is down, serving the nearest network with a master"));
                    }
                    st.selector.set_current(alt, now);
                    alt
                }
                None => target,
            }
        } else {
            target
        };
        let mut new_station = st.last_arp.is_none();
        if let Some(from) = st.network.as_deref().filter(|f| *f != target) {
            if continuity_kept(&p.snapshot, from, target, ctx.max_age_s) {
                inc(&book.switches_kept);
                span.in_scope(|| info!(from, network = %target, station_id = st.station_id, "vrs rover changed network, station kept (common level)"));
            } else {
                inc(&book.switches_new_station);
                let old = st.station_id;
                st.station_id = engine.next_station_id();
                st.generator =
                    VrsGenerator::new(st.virtual_pos, vrs_options(engine, st.station_id));
                new_station = true;
                span.in_scope(|| info!(from, network = %target, old_station_id = old, station_id = st.station_id, "vrs rover changed network, new station (level continuity not available)"));
            }
            st.switches += 1;
            st.new_stations += u64::from(new_station);
        }
        if st.network.as_deref() != Some(target) {
            *lock(&self.info.station) = Some(target.to_string());
            st.network = Some(target.to_string());
        }
        if st.pinned.as_ref() != pinned {
            st.pinned = pinned.cloned();
        }
        let epoch = match st.generator.epoch_into(
            &p.snapshot,
            target,
            latest,
            &p.store,
            &p.geometry,
            &mut tally.bufs,
        ) {
            Ok(e) => e,
            Err(e) => {
                inc(&book.synthesis_errors);
                debug!(network = %target, error = %e, "no virtual epoch");
                return;
            }
        };
        st.frames.clear();
        let has_gal = epoch.sats.iter().any(|s| s.sat.system == System::Galileo);
        let arp_due = st
            .last_arp
            .is_none_or(|t| now.duration_since(t) >= plan.arp_interval);
        if new_station || arp_due || has_gal != st.galileo {
            st.galileo = has_gal;
            let frames = station_frames(st.station_id, st.virtual_pos, st.galileo);
            st.frames.extend_from_slice(&frames);
            st.last_arp = Some(now);
        }
        let msm_from = st.frames.len();
        let errors = encode_epoch(epoch, plan.format, &mut st.frames);
        let observations = st.frames.len() > msm_from;
        if errors > 0 {
            book.encode_errors
                .fetch_add(u64::from(errors), Ordering::Relaxed);
        }
        if st.frames.is_empty() {
            return;
        }
        if p.processed_at.elapsed() > self.max_lag {
            self.end_lagging(st, book, ctx.metrics);
            return;
        }
        let bytes: &[u8] = if self.v2 {
            st.chunk.clear();
            cnrtk_proto::chunked::encode_chunk(&st.frames, &mut st.chunk);
            &st.chunk
        } else {
            &st.frames
        };
        // Full, or interrupted: the session's task writes the rest.
        let Some(sent) = crate::hub::bytes_taken((&self.stream).write(bytes)) else {
            self.end(st, End::RoverClosed);
            return;
        };
        self.info.bytes.fetch_add(sent as u64, Ordering::Relaxed);
        tally.bytes += sent as u64;
        if sent == bytes.len() {
            if observations {
                st.epochs += 1;
                tally.epochs += 1;
                tally.delays.push(p.processed_at.elapsed());
            }
        } else {
            st.behind = Some(Behind {
                rest: bytes[sent..].to_vec(),
                processed_at: p.processed_at,
                observations,
            });
            self.wake.notify_one();
        }
    }

    /// [`Self::serve_epoch`], with a panic (a bug) ending this rover's
    /// session only: the epoch server and the other rovers go on.
    fn serve_epoch_guarded(&self, ctx: &EpochCtx<'_>, tally: &mut Tally) {
        let served = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            self.serve_epoch(ctx, tally)
        }));
        if served.is_err() {
            self.span.in_scope(|| {
                error!("serving a vrs rover's epoch failed (internal error): session ended")
            });
            let mut st = lock(&self.state);
            self.end(&mut st, End::Internal);
        }
    }

    /// Takes the GGA lines the rover sent since the last epoch (non-blocking
    /// reads, at most [`GGA_READ_MAX`] bytes an epoch: a rover that sends
    /// more is slowed by TCP, never read without end). Rover sessions read
    /// here rather than in their tasks, so no task is woken per GGA line.
    fn read_gga(&self, st: &mut SlotState, metrics: &Metrics) -> Result<(), End> {
        let mut buf = [0u8; 1024];
        let mut taken = 0;
        st.last_read = Instant::now();
        while taken < GGA_READ_MAX {
            match (&self.stream).read(&mut buf) {
                Ok(0) => return Err(End::RoverClosed),
                Ok(n) => {
                    taken += n;
                    if let Some(p) = st.gga.push(&buf[..n], metrics) {
                        st.latest = p;
                    }
                    // A short read drained the socket: no second call to
                    // learn that it is empty.
                    if n < buf.len() {
                        break;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(_) => return Err(End::RoverClosed),
            }
        }
        Ok(())
    }

    /// Writes what the socket did not take of an epoch (the session's
    /// task), within the lag limit and never past a kick.
    async fn finish_behind(
        &self,
        book: &VrsBook,
        metrics: &Metrics,
        kick: &tokio_util::sync::CancellationToken,
    ) -> Result<(), End> {
        let (rest, processed_at, observations) = match &lock(&self.state).behind {
            Some(b) => (b.rest.clone(), b.processed_at, b.observations),
            None => return Ok(()),
        };
        let age = processed_at.elapsed();
        let lagging = || {
            self.end_lagging(&mut lock(&self.state), book, metrics);
            End::Lagging
        };
        if age > self.max_lag {
            return Err(lagging());
        }
        tokio::select! {
            biased;
            _ = kick.cancelled() => return Err(End::Kicked),
            r = tokio::time::timeout(self.max_lag - age, write_all_polled(&self.stream, &rest)) => match r {
                Ok(Ok(())) => {}
                Ok(Err(_)) => return Err(End::RoverClosed),
                Err(_) => return Err(lagging()),
            },
        }
        let served = u64::from(observations);
        let mut st = lock(&self.state);
        st.behind = None;
        st.epochs += served;
        drop(st);
        self.info
            .bytes
            .fetch_add(rest.len() as u64, Ordering::Relaxed);
        Tally {
            epochs: served,
            bytes: rest.len() as u64,
            delays: if observations {
                vec![processed_at.elapsed()]
            } else {
                Vec::new()
            },
            ..Tally::default()
        }
        .flush(book, metrics);
        Ok(())
    }
}

/// How often the epoch server reads the rovers' GGA lines while no epoch
/// is published (a rover that left is noticed then).
const IDLE_READ: Duration = Duration::from_secs(5);

/// Bytes of GGA lines read from one rover per epoch at most.
const GGA_READ_MAX: usize = 8192;

/// Rovers per chunk a worker thread takes at a time.
const SERVE_CHUNK: usize = 32;

impl VrsBook {
    /// Serves one published epoch to every live `vrs` rover, spread over
    /// `threads` threads (the epoch server).
    fn serve_all(&self, engine: &EngineService, metrics: &Metrics, p: &Published, threads: usize) {
        let slots = self.slots();
        let ctx = EpochCtx::new(engine, metrics, p);
        let tallies = crate::fanout::for_each(&slots, threads, SERVE_CHUNK, |slot, tally| {
            slot.serve_epoch_guarded(&ctx, tally)
        });
        for t in tallies {
            t.flush(self, metrics);
        }
    }

    /// Reads the GGA lines of every live rover not read for [`IDLE_READ`]
    /// (no epoch came), ending the sessions of rovers that left.
    fn read_idle(&self, metrics: &Metrics) {
        for slot in self.slots() {
            let mut st = lock(&slot.state);
            if st.end.is_none() && st.last_read.elapsed() >= IDLE_READ {
                if let Err(e) = slot.read_gga(&mut st, metrics) {
                    slot.end(&mut st, e);
                }
            }
        }
    }

    /// Tells every live session that the engine stopped.
    fn engine_stopped(&self) {
        for slot in self.slots() {
            let mut st = lock(&slot.state);
            slot.end(&mut st, End::EngineStopped);
        }
    }
}

/// The newest published epoch for the epoch server, latest wins.
#[derive(Debug, Default)]
pub(crate) struct EpochSignal {
    inbox: Mutex<(Option<Arc<Published>>, bool)>,
    ready: Condvar,
}

impl EpochSignal {
    /// Hands a newly published epoch to the server (replacing one it has
    /// not started yet).
    pub(crate) fn offer(&self, p: Arc<Published>) {
        lock(&self.inbox).0 = Some(p);
        self.ready.notify_one();
    }

    /// The engine thread stopped: no more epochs.
    pub(crate) fn stop(&self) {
        lock(&self.inbox).1 = true;
        self.ready.notify_one();
    }

    /// Waits up to `idle` for the next epoch.
    fn wait(&self, idle: Duration) -> Wait {
        let deadline = Instant::now() + idle;
        let mut inbox = lock(&self.inbox);
        loop {
            if let Some(p) = inbox.0.take() {
                return Wait::Epoch(p);
            }
            if inbox.1 {
                return Wait::Stopped;
            }
            let Some(left) = deadline.checked_duration_since(Instant::now()) else {
                return Wait::Idle;
            };
            inbox = self
                .ready
                .wait_timeout(inbox, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }
}

/// What [`EpochSignal::wait`] found.
#[derive(Debug)]
enum Wait {
    Epoch(Arc<Published>),
    /// No epoch within the time given.
    Idle,
    /// The engine thread stopped.
    Stopped,
}

/// Stops an [`EpochSignal`] when dropped (held by the engine thread).
#[derive(Debug)]
pub(crate) struct StopOnDrop(pub(crate) Arc<EpochSignal>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.stop();
    }
}

/// Starts the epoch server of the `vrs` mounts: an OS thread that serves
/// every published epoch to all live rovers at once (with helper threads
/// for the other cores), so no rover's task is woken per epoch. It ends
/// when the engine thread does, and then ends every live session.
pub(crate) fn spawn_server(
    engine: &Arc<EngineService>,
    signal: Arc<EpochSignal>,
    metrics: Arc<Metrics>,
) -> std::io::Result<()> {
    let weak = Arc::downgrade(engine);
    let threads = crate::fanout::default_threads();
    std::thread::Builder::new()
        .name("cnrtk-vrs".to_string())
        .spawn(move || {
            loop {
                let wait = signal.wait(IDLE_READ);
                let Some(engine) = weak.upgrade() else { return };
                match wait {
                    Wait::Epoch(p) => engine.vrs.serve_all(&engine, &metrics, &p, threads),
                    Wait::Idle => engine.vrs.read_idle(&metrics),
                    Wait::Stopped => break,
                }
            }
            if let Some(engine) = weak.upgrade() {
                engine.vrs.engine_stopped();
            }
            debug!("vrs epoch server stopped");
        })
        .map(|_| ())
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
    let guard = shared.sessions.register(SessionInfo::new(
        SessionKind::Rover {
            user: user.clone(),
            mount: mount.clone(),
        },
        peer,
        None,
        shared.shutdown.child_token(),
    ));
    let info = guard.info.clone();
    let kick = info.kick.clone();
    let mut buf = [0u8; 512];

    // The first GGA gives the virtual position.
    let deadline = tokio::time::Instant::now() + limits.gga_timeout;
    let mut end = None;
    while pos.is_none() && end.is_none() {
        tokio::select! {
            _ = kick.cancelled() => end = Some(End::Kicked),
            _ = tokio::time::sleep_until(deadline) => end = Some(End::NoGga),
            r = stream.read(&mut buf) => match r {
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
            finish(stream, v2, e, &info, &span).await;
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
        finish(stream, v2, End::OutsideCoverage, &info, &span).await;
        return;
    }
    let virtual_pos = snap(first, plan.snap_m);
    let station_id = engine.next_station_id();
    let selector = NetworkSelector::new(
        plan.switch_margin_m,
        plan.dwell,
        engine.serve.max_distance_m,
    );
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
    // From here on the socket is not the runtime's: nothing wakes for the
    // rover's GGA lines (the epoch server reads them before each epoch).
    let stream = match stream.into_std() {
        Ok(s) => s,
        Err(e) => {
            span.in_scope(|| warn!(error = %e, "vrs rover closed: socket unusable"));
            return;
        }
    };
    let slot = Arc::new(VrsSlot {
        stream,
        v2,
        user,
        mount,
        peer,
        plan,
        max_lag: limits.rover_max_lag,
        span: span.clone(),
        info: info.clone(),
        state: Mutex::new(SlotState {
            gga,
            latest: first,
            last_read: Instant::now(),
            generator: VrsGenerator::new(virtual_pos, vrs_options(&engine, station_id)),
            selector,
            network: None,
            station_id,
            virtual_pos,
            pinned: None,
            last_arp: None,
            galileo: false,
            last_seq: None,
            frames: Vec::with_capacity(1024),
            chunk: Vec::new(),
            behind: None,
            end: None,
            switches: 0,
            new_stations: 0,
            epochs: 0,
        }),
        wake: Notify::new(),
    });
    let session_id = book.next_id.fetch_add(1, Ordering::Relaxed);
    lock(&book.live).insert(session_id, slot.clone());
    let _registered = Registered {
        book,
        id: session_id,
    };
    // An epoch published before the rover came is served at once; the
    // epoch server serves the ones after.
    if let Some(p) = engine.latest() {
        let ctx = EpochCtx::new(&engine, &metrics, &p);
        let mut tally = Tally::default();
        slot.serve_epoch_guarded(&ctx, &mut tally);
        tally.flush(book, &metrics);
    }
    // The epoch server reads the rover's GGA lines before each epoch, and
    // every IDLE_READ while no epoch comes: this task wakes only for a
    // rover that fell behind or a session that ended.
    let end = loop {
        tokio::select! {
            biased;
            _ = kick.cancelled() => break End::Kicked,
            _ = slot.wake.notified() => {
                if let Some(e) = slot.ended() {
                    break e;
                }
                if let Err(e) = slot.finish_behind(book, &metrics, &kick).await {
                    break e;
                }
            }
        }
    };
    {
        // The server skips the slot from now on.
        let mut st = lock(&slot.state);
        if st.end.is_none() {
            st.end = Some(end);
        }
    }
    drop(_registered);
    finish_std(&slot.stream, v2, end, &info, &span).await;
    drop(guard);
}

/// How often a write to a rover's socket that was full is retried.
const WRITE_RETRY: Duration = Duration::from_millis(5);

/// Writes all of `bytes` to a non-blocking socket that is not registered
/// with the runtime, retrying every [`WRITE_RETRY`] while it is full (the
/// slow path of a rover that fell behind; the caller bounds the time).
async fn write_all_polled(stream: &std::net::TcpStream, mut bytes: &[u8]) -> std::io::Result<()> {
    while !bytes.is_empty() {
        match (&*stream).write(bytes) {
            Ok(0) => return Err(std::io::ErrorKind::WriteZero.into()),
            Ok(n) => bytes = &bytes[n..],
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                tokio::time::sleep(WRITE_RETRY).await
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

/// Ends a session that had not started its virtual station yet: its
/// socket leaves the runtime and ends as a served one does.
async fn finish(stream: TcpStream, v2: bool, end: End, info: &SessionInfo, span: &tracing::Span) {
    match stream.into_std() {
        Ok(s) => finish_std(&s, v2, end, info, span).await,
        // The socket is gone with the error; only the log is left.
        Err(_) => log_end(end, info, span),
    }
}

/// Ends a served session: the last chunk of an NTRIP 2.0 stream, then the
/// socket's write side.
async fn finish_std(
    stream: &std::net::TcpStream,
    v2: bool,
    end: End,
    info: &SessionInfo,
    span: &tracing::Span,
) {
    if v2 && end != End::RoverClosed {
        let _ = tokio::time::timeout(
            Duration::from_millis(500),
            write_all_polled(stream, b"0\r\n\r\n"),
        )
        .await;
    }
    let _ = stream.shutdown(std::net::Shutdown::Write);
    log_end(end, info, span);
}

fn log_end(end: End, info: &SessionInfo, span: &tracing::Span) {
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
