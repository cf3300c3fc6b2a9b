//! The network engine inside cnrtkd (DESIGN §3, issue #7 item 1): the
//! stations' RTCM 3 streams are tapped from their hub channels (one small
//! tokio task per network station forwards each epoch batch), decoded with
//! cnrtk-proto's `RtcmDecoder` (MSM/legacy observations into epochs,
//! 1019/1020/1042/1044–1046 ephemerides, 1005/1006 positions) and fed to
//! [`cnrtk_engine::driver::Engine`] on its own OS thread — the engine is CPU
//! work and never runs on a tokio worker.
//!
//! Epoch `t` is processed once every expected station has delivered it, or
//! `epoch_deadline_s` (wall clock) after the first station did; the expected
//! stations are the network stations that delivered one of the last three
//! processed epochs (all of them before the first). A late station is
//! served from its last corrections, extrapolated with their rates up to
//! `max_extrapolation_s` by the interpolation, then dropped for that epoch
//! (DESIGN §3 "Time"); an epoch arriving after its time was processed is
//! counted and dropped. Station positions come from the configuration
//! (`position_ecef_m`), else from the stream's 1005/1006
//! (`Engine::set_position`).
//!
//! Each epoch's [`Snapshot`] is published with the ephemeris store (a new
//! `Arc` only when `ephemeris_generation()` changed) and the networks'
//! coverage polygons as one `Arc<Published>` on a `tokio::sync::watch`
//! channel: ingest never waits for rovers, rovers read the latest epoch.
//! The thread also keeps what `/status` and `/metrics` show (per network:
//! fixed pairs, wide lanes, level status, withheld satellites, stations
//! present; per station: last epoch, latency, slips) and the operators'
//! pins of users to networks (`/admin/pin`).

use crate::metrics::{label, Histogram};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use cnrtk_engine::driver::{Engine, EngineOptions, NetworkSummary};
use cnrtk_engine::geometry::EpochGeometry;
use cnrtk_engine::interp::{InterpOptions, InterpolationMethod};
use cnrtk_engine::leveling::{LevelingMode, NetworkStatus};
use cnrtk_engine::netar::NetworkDef;
use cnrtk_engine::snapshot::Snapshot;
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::{GpsTime, ObsEpoch, System};
use cnrtk_proto::message::{DecodedItem, Message, RtcmDecoder, TimeReference};
use cnrtk_proto::station::StationMessage;
use serde_json::{json, Value};
use tokio::sync::broadcast::error::RecvError;
use tokio::sync::watch;
use tracing::{debug, error, info, warn};

use crate::config::{Config, Interpolation, Leveling};
use crate::coverage::Coverage;
use crate::hub::unix_ms;
use crate::run::Shared;

/// Epoch batches queued to the engine thread at most.
const INPUT_QUEUE: usize = 4096;
/// Processed epochs whose stations are expected at the next one.
const RECENT_EPOCHS: usize = 3;
/// Upper bounds of the processing-time histogram, seconds.
const PROCESS_BUCKETS_S: [f64; 10] = [0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0];

/// One engine epoch as the rover sessions get it.
#[derive(Debug)]
pub struct Published {
    /// Counts the published epochs.
    pub seq: u64,
    pub snapshot: Snapshot,
    /// The ephemerides the corrections were made with.
    pub store: Arc<EphemerisStore>,
    /// The networks' areas from the known station positions.
    pub coverage: Arc<Coverage>,
    pub summaries: BTreeMap<String, NetworkSummary>,
    /// The per-epoch work every `vrs` session shares (satellite states,
    /// the networks' served signals), built with the serving options.
    pub geometry: EpochGeometry,
    /// When the engine finished the epoch (delay measurements).
    pub processed_at: Instant,
}

/// What the engine thread is sent.
#[derive(Debug)]
enum Input {
    /// One epoch batch of a station's frames.
    Batch { station: Arc<str>, bytes: Arc<[u8]> },
}

/// What is known of one station (for `/status` and `/metrics`).
#[derive(Debug, Clone, Default)]
struct StationState {
    epochs: u64,
    last_epoch: Option<GpsTime>,
    last_arrival_unix_ms: u64,
    /// Wall clock (as GPST) minus the epoch time at its arrival, seconds.
    latency_s: Option<f64>,
    /// Arrival after the epoch's first station, seconds.
    arrival_delay_s: f64,
    /// Signals flagged as slipped in the station's corrections.
    slips: u64,
    /// Epochs that arrived after their time was processed.
    late_epochs: u64,
    /// Epochs processed without this expected station.
    missed_epochs: u64,
    position_from: Option<&'static str>,
}

/// The engine's state as shown.
#[derive(Debug, Default)]
struct EngineStatus {
    last_time: Option<GpsTime>,
    summaries: BTreeMap<String, NetworkSummary>,
    leveled: BTreeMap<String, bool>,
    stations: BTreeMap<String, StationState>,
    resolving: bool,
    ephemerides: usize,
}

/// Counters of the engine thread.
#[derive(Debug)]
pub struct EngineMetrics {
    pub epochs_processed: AtomicU64,
    pub epochs_late: AtomicU64,
    pub batches_dropped: AtomicU64,
    pub decode_errors: AtomicU64,
    pub ephemerides_added: AtomicU64,
    process: Histogram<{ PROCESS_BUCKETS_S.len() }>,
}

impl Default for EngineMetrics {
    fn default() -> EngineMetrics {
        EngineMetrics {
            epochs_processed: AtomicU64::new(0),
            epochs_late: AtomicU64::new(0),
            batches_dropped: AtomicU64::new(0),
            decode_errors: AtomicU64::new(0),
            ephemerides_added: AtomicU64::new(0),
            process: Histogram::new(PROCESS_BUCKETS_S),
        }
    }
}

impl EngineMetrics {
    fn observe(&self, d: Duration) {
        self.process.observe(d);
    }
}

/// How the engine serves the `vrs` mounts.
#[derive(Debug, Clone)]
pub struct ServeSettings {
    pub interp: InterpOptions,
    pub max_distance_m: f64,
    pub leveling: Leveling,
}

/// The engine as the rest of the caster sees it.
#[derive(Debug)]
pub struct EngineService {
    input: Mutex<Option<SyncSender<Input>>>,
    published: watch::Receiver<Option<Arc<Published>>>,
    status: Arc<Mutex<EngineStatus>>,
    pub metrics: Arc<EngineMetrics>,
    /// `vrs` rover counters and sessions.
    pub vrs: crate::vrs::VrsBook,
    /// Each published epoch, for the `vrs` epoch server.
    vrs_signal: Arc<crate::vrs::EpochSignal>,
    pins: RwLock<BTreeMap<String, String>>,
    next_station_id: AtomicU32,
    stop: Arc<AtomicBool>,
    /// Network ids, and every station of some network.
    networks: Vec<String>,
    network_stations: BTreeSet<String>,
    pub serve: ServeSettings,
}

/// Errors of [`EngineService::start`].
#[derive(Debug, thiserror::Error)]
pub enum EngineStartError {
    #[error("the network engine refused the networks: {0}")]
    Engine(#[from] cnrtk_engine::EngineError),
    #[error("starting the engine thread: {0}")]
    Thread(std::io::Error),
}

/// The engine options of the configuration (DESIGN §5 `[engine]`).
pub fn engine_options(config: &Config) -> EngineOptions {
    let mut opts = EngineOptions::default();
    opts.leveling.mode = match config.engine.leveling {
        Leveling::Master => LevelingMode::On,
        Leveling::Off => LevelingMode::Off,
    };
    opts.leveling.root = config.engine.root_network.clone();
    opts.correction.elevation_mask_rad = config.engine.elevation_mask_deg.to_radians();
    opts.correction.systems = vec![System::Gps, System::Galileo, System::BeiDou];
    opts
}

/// The interpolation options of the configuration.
pub fn interp_options(config: &Config) -> InterpOptions {
    InterpOptions {
        method: match config.engine.interpolation {
            Interpolation::Linear => InterpolationMethod::Linear,
            Interpolation::Idw => InterpolationMethod::InverseDistance,
        },
        max_age_s: config.engine.max_extrapolation.as_secs_f64(),
        ..InterpOptions::default()
    }
}

impl EngineService {
    /// Starts the engine thread for the configuration's networks (`None`
    /// when there are none: no `vrs` service).
    pub fn start(config: &Config) -> Result<Option<Arc<EngineService>>, EngineStartError> {
        if config.networks.is_empty() {
            return Ok(None);
        }
        let defs: Vec<NetworkDef> = config
            .networks
            .values()
            .map(|n| NetworkDef {
                id: n.id.clone(),
                master: n.master.clone(),
                auxiliaries: n.auxiliaries.clone(),
            })
            .collect();
        let network_stations: BTreeSet<String> = config
            .networks
            .values()
            .flat_map(|n| n.stations().map(str::to_string))
            .collect();
        let configured: BTreeMap<String, [f64; 3]> = config
            .stations
            .values()
            .filter_map(|s| Some((s.id.clone(), s.position_ecef_m?)))
            .collect();
        let engine = Engine::new(defs.clone(), configured.clone(), engine_options(config))?;
        let (tx, rx) = mpsc::sync_channel(INPUT_QUEUE);
        let (pub_tx, pub_rx) = watch::channel(None);
        let status = Arc::new(Mutex::new(EngineStatus::default()));
        let metrics = Arc::new(EngineMetrics::default());
        let stop = Arc::new(AtomicBool::new(false));
        let vrs_signal = Arc::new(crate::vrs::EpochSignal::default());
        let mut runner = Runner {
            engine,
            defs,
            decoders: BTreeMap::new(),
            configured: configured.keys().cloned().collect(),
            network_stations: network_stations.clone(),
            pending: BTreeMap::new(),
            last_key: None,
            recent: VecDeque::new(),
            store: Arc::new(EphemerisStore::new()),
            store_generation: u64::MAX,
            coverage: Arc::new(Coverage::default()),
            coverage_positions: BTreeMap::new(),
            eph_reference: None,
            seq: 0,
            deadline: config.engine.epoch_deadline,
            interp: interp_options(config),
            tx: pub_tx,
            vrs_signal: vrs_signal.clone(),
            status: status.clone(),
            metrics: metrics.clone(),
        };
        for id in configured.keys() {
            if let Ok(mut s) = status.lock() {
                s.stations.entry(id.clone()).or_default().position_from = Some("config");
            }
        }
        let stop_thread = stop.clone();
        std::thread::Builder::new()
            .name("cnrtk-engine".to_string())
            .spawn(move || {
                // However the thread ends (even by a panic), the vrs
                // epoch server learns that no epoch will come.
                let _stopped = crate::vrs::StopOnDrop(runner.vrs_signal.clone());
                runner.run(rx, &stop_thread)
            })
            .map_err(EngineStartError::Thread)?;
        info!(
            networks = config.networks.len(),
            stations = network_stations.len(),
            "network engine started"
        );
        Ok(Some(Arc::new(EngineService {
            input: Mutex::new(Some(tx)),
            published: pub_rx,
            status,
            metrics,
            vrs: crate::vrs::VrsBook::default(),
            vrs_signal,
            pins: RwLock::new(BTreeMap::new()),
            next_station_id: AtomicU32::new(0),
            stop,
            networks: config.networks.keys().cloned().collect(),
            network_stations,
            serve: ServeSettings {
                interp: interp_options(config),
                max_distance_m: config.engine.max_distance_m,
                leveling: config.engine.leveling,
            },
        })))
    }

    /// Starts one tap per network station on its hub channel, and the
    /// task that stops the thread at shutdown (all on the caster's tracker).
    pub fn spawn_feeders(self: &Arc<Self>, shared: &Arc<Shared>) {
        let Some(tx) = self.input.lock().ok().and_then(|mut t| t.take()) else {
            return;
        };
        if let Err(e) =
            crate::vrs::spawn_server(self, self.vrs_signal.clone(), shared.metrics.clone())
        {
            error!(error = %e, "cannot start the vrs epoch server thread: vrs rovers get no epochs");
        }
        for id in &self.network_stations {
            let tx = tx.clone();
            let shared2 = shared.clone();
            let metrics = self.metrics.clone();
            let station: Arc<str> = id.as_str().into();
            shared
                .tracker
                .spawn(feed_station(station, shared2, tx, metrics));
        }
        let stop = self.stop.clone();
        let shutdown = shared.shutdown.clone();
        shared.tracker.spawn(async move {
            shutdown.cancelled().await;
            stop.store(true, Ordering::Relaxed);
        });
    }

    /// A receiver of the published epochs.
    pub fn subscribe(&self) -> watch::Receiver<Option<Arc<Published>>> {
        self.published.clone()
    }

    /// The latest published epoch.
    pub fn latest(&self) -> Option<Arc<Published>> {
        self.published.borrow().clone()
    }

    /// Subscriptions the engine holds on a station's hub channel.
    pub fn taps(&self, station: &str) -> usize {
        usize::from(self.network_stations.contains(station))
    }

    /// The configured network ids.
    pub fn networks(&self) -> &[String] {
        &self.networks
    }

    /// Pins every session of `user` to `network` (a known network id).
    pub fn pin(&self, user: &str, network: &str) {
        if let Ok(mut p) = self.pins.write() {
            p.insert(user.to_string(), network.to_string());
        }
    }

    /// Removes the pin of `user`; whether there was one.
    pub fn unpin(&self, user: &str) -> bool {
        self.pins
            .write()
            .map(|mut p| p.remove(user).is_some())
            .unwrap_or(false)
    }

    /// The network `user` is pinned to.
    pub fn pinned(&self, user: &str) -> Option<String> {
        self.pins.read().ok()?.get(user).cloned()
    }

    /// Every pin, user → network.
    pub fn pins(&self) -> BTreeMap<String, String> {
        self.pins.read().map(|p| p.clone()).unwrap_or_default()
    }

    /// A DF003 station ID for a new virtual station (1..=4095, cycling).
    pub fn next_station_id(&self) -> u16 {
        let n = self.next_station_id.fetch_add(1, Ordering::Relaxed);
        (n % 4095 + 1) as u16
    }

    /// The engine part of `/status`.
    pub fn status_json(&self) -> Value {
        let Ok(s) = self.status.lock() else {
            return Value::Null;
        };
        let wall = crate::batch::wall_clock_gpst();
        let networks: Vec<Value> = s
            .summaries
            .iter()
            .map(|(id, n)| {
                json!({
                    "id": id,
                    "status": status_name(n.status),
                    "leveled": s.leveled.get(id).copied().unwrap_or(false),
                    "fixed_pairs": n.fixed_pairs,
                    "pairs": n.pairs,
                    "wide_lane_fixed": n.wide_lane_fixed,
                    "leveled_satellites": n.leveled_sats,
                    "withheld": n.withheld.iter().map(|s| s.to_string()).collect::<Vec<_>>(),
                    "stations_present": n.stations_present,
                    "stations": n.stations,
                })
            })
            .collect();
        let stations: Vec<Value> = s
            .stations
            .iter()
            .map(|(id, st)| {
                json!({
                    "id": id,
                    "epochs": st.epochs,
                    "last_epoch": st.last_epoch.map(|t| json!({"gps_week": t.week(), "tow_s": t.tow_s()})),
                    "last_arrival_unix_ms": st.last_arrival_unix_ms,
                    "latency_s": st.latency_s,
                    "age_s": st.last_epoch.map(|t| wall - t),
                    "arrival_delay_s": st.arrival_delay_s,
                    "slips": st.slips,
                    "late_epochs": st.late_epochs,
                    "missed_epochs": st.missed_epochs,
                    "position_from": st.position_from,
                })
            })
            .collect();
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        json!({
            "leveling": match self.serve.leveling { Leveling::Master => "master", Leveling::Off => "off" },
            "resolving": s.resolving,
            "epochs_processed": g(&self.metrics.epochs_processed),
            "last_epoch": s.last_time.map(|t| json!({"gps_week": t.week(), "tow_s": t.tow_s()})),
            "ephemerides": s.ephemerides,
            "networks": networks,
            "stations": stations,
            "pins": self.pins(),
            "vrs_rovers": self.vrs.sessions_json(),
        })
    }

    /// Appends the engine's and the `vrs` mounts' metrics (Prometheus text).
    pub fn render_metrics(&self, out: &mut String) {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let m = &self.metrics;
        for (name, help, v) in [
            (
                "cnrtk_engine_epochs_processed_total",
                "epochs processed by the network engine",
                g(&m.epochs_processed),
            ),
            (
                "cnrtk_engine_epochs_late_total",
                "station epochs that arrived after their time was processed",
                g(&m.epochs_late),
            ),
            (
                "cnrtk_engine_batches_dropped_total",
                "station batches dropped because the engine queue was full",
                g(&m.batches_dropped),
            ),
            (
                "cnrtk_engine_decode_errors_total",
                "RTCM frames the engine tap could not decode",
                g(&m.decode_errors),
            ),
            (
                "cnrtk_engine_ephemerides_added_total",
                "new broadcast ephemerides given to the engine",
                g(&m.ephemerides_added),
            ),
        ] {
            crate::metrics::counter(out, name, help, v);
        }
        m.process.render(
            out,
            "cnrtk_engine_process_seconds",
            "time the engine took per epoch",
        );
        if let Ok(s) = self.status.lock() {
            type NetField = fn(&NetworkSummary) -> f64;
            let per_net: [(&str, &str, NetField); 6] = [
                (
                    "cnrtk_network_fixed_pairs",
                    "satellite pairs with a fixed L1 integer",
                    |n| n.fixed_pairs as f64,
                ),
                (
                    "cnrtk_network_pairs",
                    "satellite pairs in the baselines' filters",
                    |n| n.pairs as f64,
                ),
                ("cnrtk_network_wide_lanes_fixed", "wide lanes fixed", |n| {
                    n.wide_lane_fixed as f64
                }),
                (
                    "cnrtk_network_leveled_satellites",
                    "satellites on the common level",
                    |n| n.leveled_sats as f64,
                ),
                (
                    "cnrtk_network_withheld_satellites",
                    "satellites withheld after a failed closure",
                    |n| n.withheld.len() as f64,
                ),
                (
                    "cnrtk_network_stations_present",
                    "network stations that delivered the last epoch",
                    |n| n.stations_present as f64,
                ),
            ];
            for (name, help, f) in per_net {
                let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge");
                for (id, n) in &s.summaries {
                    let _ = writeln!(out, "{name}{{network=\"{}\"}} {}", label(id), f(n));
                }
            }
            let name = "cnrtk_network_leveled";
            let _ = writeln!(
                out,
                "# HELP {name} 1 when the network sits on the common level\n# TYPE {name} gauge"
            );
            for (id, l) in &s.leveled {
                let _ = writeln!(out, "{name}{{network=\"{}\"}} {}", label(id), u8::from(*l));
            }
            type StField = fn(&StationState) -> f64;
            let per_station: [(&str, &str, &str, StField); 5] = [
                (
                    "cnrtk_engine_station_epochs_total",
                    "counter",
                    "epochs of the station given to the engine",
                    |s| s.epochs as f64,
                ),
                (
                    "cnrtk_engine_station_slips_total",
                    "counter",
                    "signals flagged as slipped in the station's corrections",
                    |s| s.slips as f64,
                ),
                (
                    "cnrtk_engine_station_late_epochs_total",
                    "counter",
                    "station epochs that came after their time was processed",
                    |s| s.late_epochs as f64,
                ),
                (
                    "cnrtk_engine_station_missed_epochs_total",
                    "counter",
                    "epochs processed without this expected station",
                    |s| s.missed_epochs as f64,
                ),
                (
                    "cnrtk_engine_station_arrival_delay_seconds",
                    "gauge",
                    "arrival of the last epoch after the epoch's first station",
                    |s| s.arrival_delay_s,
                ),
            ];
            for (name, kind, help, f) in per_station {
                let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
                for (id, st) in &s.stations {
                    let _ = writeln!(out, "{name}{{station=\"{}\"}} {}", label(id), f(st));
                }
            }
            let name = "cnrtk_engine_station_latency_seconds";
            let _ = writeln!(
                out,
                "# HELP {name} wall clock minus the data time of the station's last epoch at its arrival\n# TYPE {name} gauge"
            );
            for (id, st) in &s.stations {
                if let Some(l) = st.latency_s {
                    let _ = writeln!(out, "{name}{{station=\"{}\"}} {l}", label(id));
                }
            }
        }
        self.vrs.render_metrics(out);
    }
}

fn status_name(s: NetworkStatus) -> &'static str {
    match s {
        NetworkStatus::Root => "root",
        NetworkStatus::Leveled => "leveled",
        NetworkStatus::Unleveled => "unleveled",
    }
}

/// Forwards a station's epoch batches to the engine thread (never blocks:
/// a full queue drops the batch and counts it). The station's hub entry is
/// looked up again when it goes away (reload).
async fn feed_station(
    station: Arc<str>,
    shared: Arc<Shared>,
    tx: SyncSender<Input>,
    metrics: Arc<EngineMetrics>,
) {
    loop {
        // Only the receiver is kept: a removed station closes it.
        let rx = shared.hub.get(&station).map(|h| h.subscribe());
        if let Some(mut rx) = rx {
            loop {
                tokio::select! {
                    _ = shared.shutdown.cancelled() => return,
                    r = rx.recv() => match r {
                        Ok(batch) => {
                            let input = Input::Batch { station: station.clone(), bytes: batch.bytes.clone() };
                            match tx.try_send(input) {
                                Ok(()) => {}
                                Err(TrySendError::Full(_)) => {
                                    metrics.batches_dropped.fetch_add(1, Ordering::Relaxed);
                                }
                                Err(TrySendError::Disconnected(_)) => return,
                            }
                        }
                        Err(RecvError::Lagged(n)) => {
                            metrics.batches_dropped.fetch_add(n, Ordering::Relaxed);
                        }
                        Err(RecvError::Closed) => break,
                    },
                }
            }
        }
        tokio::select! {
            _ = shared.shutdown.cancelled() => return,
            _ = tokio::time::sleep(Duration::from_secs(1)) => {}
        }
    }
}

/// `t`'s time of week in the week that puts it nearest to `reference`.
/// Observation messages carry only the time of week (MSM DF004, legacy
/// DF004) and the decoder takes the week from the wall clock; the GPS
/// ephemeris week (1019 DF076) is 10 bits, resolved near that clock too.
/// For recorded data (replays) the two can disagree by many weeks, so the
/// observations follow the ephemerides, whose toe lies within hours of them.
pub fn week_near(t: GpsTime, reference: GpsTime) -> GpsTime {
    const WEEK_S: f64 = 604_800.0;
    let weeks = ((reference - t) / WEEK_S).round();
    if weeks == 0.0 {
        t
    } else {
        t + weeks * WEEK_S
    }
}

/// Epoch key: GPS week and millisecond of week.
type Key = (i32, i64);

fn key_of(t: GpsTime) -> Key {
    (t.week(), (t.tow_s() * 1000.0).round() as i64)
}

#[derive(Debug)]
struct Pending {
    time: GpsTime,
    first_arrival: Instant,
    epochs: BTreeMap<String, ObsEpoch>,
}

/// The engine thread's state.
struct Runner {
    engine: Engine,
    defs: Vec<NetworkDef>,
    decoders: BTreeMap<String, RtcmDecoder>,
    configured: BTreeSet<String>,
    network_stations: BTreeSet<String>,
    pending: BTreeMap<Key, Pending>,
    last_key: Option<Key>,
    recent: VecDeque<BTreeSet<String>>,
    store: Arc<EphemerisStore>,
    store_generation: u64,
    coverage: Arc<Coverage>,
    coverage_positions: BTreeMap<String, [f64; 3]>,
    /// Newest ephemeris reference time: the week of the observations.
    eph_reference: Option<GpsTime>,
    seq: u64,
    deadline: Duration,
    /// The interpolation options of the `vrs` sessions (for the shared
    /// per-epoch geometry).
    interp: InterpOptions,
    tx: watch::Sender<Option<Arc<Published>>>,
    vrs_signal: Arc<crate::vrs::EpochSignal>,
    status: Arc<Mutex<EngineStatus>>,
    metrics: Arc<EngineMetrics>,
}

impl Runner {
    fn run(&mut self, rx: mpsc::Receiver<Input>, stop: &AtomicBool) {
        let _span = tracing::info_span!("engine").entered();
        loop {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let now = Instant::now();
            let wait = self
                .pending
                .values()
                .map(|p| (p.first_arrival + self.deadline).saturating_duration_since(now))
                .min()
                .unwrap_or(Duration::from_millis(200))
                .min(Duration::from_millis(200));
            match rx.recv_timeout(wait) {
                Ok(Input::Batch { station, bytes }) => self.take(&station, &bytes),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            self.process_ready(Instant::now());
        }
        debug!("engine thread stopped");
    }

    /// Decodes one batch of a station.
    fn take(&mut self, station: &str, bytes: &[u8]) {
        let dec = self.decoders.entry(station.to_string()).or_insert_with(|| {
            RtcmDecoder::new(TimeReference::Guess(crate::batch::wall_clock_gpst()))
        });
        dec.push(bytes);
        let mut items = Vec::new();
        while let Some(i) = dec.next_item() {
            items.push(i);
        }
        dec.flush();
        while let Some(i) = dec.next_item() {
            items.push(i);
        }
        for item in items {
            match item {
                DecodedItem::Message { message, .. } => match message {
                    Message::Ephemeris(e) => {
                        let toe = e.toe();
                        if self.eph_reference.is_none_or(|t| toe - t > 0.0) {
                            self.eph_reference = Some(toe);
                        }
                        let added = u64::from(self.engine.add_ephemeris(e));
                        self.metrics
                            .ephemerides_added
                            .fetch_add(added, Ordering::Relaxed);
                    }
                    Message::Station(StationMessage::Arp(a))
                        if !self.configured.contains(station) =>
                    {
                        let known = self.engine.positions().get(station).copied();
                        self.engine.set_position(station, a.pos_ecef_m);
                        if known.is_none() {
                            info!(station, "station position taken from its 1005/1006");
                            if let Ok(mut s) = self.status.lock() {
                                s.stations
                                    .entry(station.to_string())
                                    .or_default()
                                    .position_from = Some("rtcm");
                            }
                        }
                    }
                    _ => {}
                },
                DecodedItem::Epoch(e) => self.add_epoch(station, e),
                DecodedItem::Error { .. } => {
                    self.metrics.decode_errors.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    fn add_epoch(&mut self, station: &str, mut e: ObsEpoch) {
        if !self.network_stations.contains(station) {
            return;
        }
        if let Some(r) = self.eph_reference {
            e.time = week_near(e.time, r);
        }
        let key = key_of(e.time);
        let now = Instant::now();
        let wall = crate::batch::wall_clock_gpst();
        let mut st = self.status.lock().ok();
        let state = st
            .as_mut()
            .map(|s| s.stations.entry(station.to_string()).or_default());
        if self.last_key.is_some_and(|k| key <= k) {
            self.metrics.epochs_late.fetch_add(1, Ordering::Relaxed);
            if let Some(s) = state {
                s.late_epochs += 1;
            }
            return;
        }
        let p = self.pending.entry(key).or_insert_with(|| Pending {
            time: e.time,
            first_arrival: now,
            epochs: BTreeMap::new(),
        });
        if let Some(s) = state {
            s.epochs += 1;
            s.last_epoch = Some(e.time);
            s.last_arrival_unix_ms = unix_ms();
            s.latency_s = Some(wall - e.time);
            s.arrival_delay_s = now.duration_since(p.first_arrival).as_secs_f64();
        }
        e.time = p.time;
        p.epochs.insert(station.to_string(), e);
    }

    fn expected(&self) -> BTreeSet<String> {
        if self.recent.is_empty() {
            return self.network_stations.clone();
        }
        self.recent.iter().flatten().cloned().collect()
    }

    fn process_ready(&mut self, now: Instant) {
        let expected = self.expected();
        let ready = self
            .pending
            .iter()
            .rev()
            .find(|(_, p)| {
                now >= p.first_arrival + self.deadline
                    || expected.iter().all(|s| p.epochs.contains_key(s))
            })
            .map(|(k, _)| *k);
        let Some(ready) = ready else { return };
        while let Some((&k, _)) = self.pending.first_key_value() {
            if k > ready {
                break;
            }
            if let Some(p) = self.pending.remove(&k) {
                self.process(k, p, &expected);
            }
        }
    }

    fn process(&mut self, key: Key, p: Pending, expected: &BTreeSet<String>) {
        let t0 = Instant::now();
        let out = self.engine.process(p.time, &p.epochs);
        let took = t0.elapsed();
        self.metrics.observe(took);
        self.metrics
            .epochs_processed
            .fetch_add(1, Ordering::Relaxed);
        self.last_key = Some(key);
        self.recent.push_back(p.epochs.keys().cloned().collect());
        while self.recent.len() > RECENT_EPOCHS {
            self.recent.pop_front();
        }
        let generation = self.engine.ephemeris_generation();
        if generation != self.store_generation {
            self.store_generation = generation;
            self.store = Arc::new(self.engine.ephemerides().clone());
        }
        let positions: BTreeMap<String, [f64; 3]> = self
            .engine
            .positions()
            .iter()
            .filter(|(id, _)| self.network_stations.contains(*id))
            .map(|(id, p)| (id.clone(), *p))
            .collect();
        if positions != self.coverage_positions {
            self.coverage = Arc::new(Coverage::new(self.defs.iter().map(|n| {
                let pts = std::iter::once(&n.master)
                    .chain(&n.auxiliaries)
                    .filter_map(|s| positions.get(s).copied())
                    .collect();
                (n.id.as_str(), pts)
            })));
            self.coverage_positions = positions;
        }
        if let Ok(mut s) = self.status.lock() {
            s.last_time = Some(p.time);
            s.summaries = out.summaries.clone();
            s.leveled = out
                .snapshot
                .networks
                .iter()
                .map(|(id, n)| (id.clone(), n.leveled))
                .collect();
            s.resolving = self.engine.resolving();
            s.ephemerides = self.store.len();
            for id in expected {
                if !p.epochs.contains_key(id) {
                    s.stations.entry(id.clone()).or_default().missed_epochs += 1;
                }
            }
            for (id, st) in &out.snapshot.stations {
                if st.time == p.time && p.epochs.contains_key(id) {
                    let slips = st.signals.values().filter(|g| g.slip).count() as u64;
                    s.stations.entry(id.clone()).or_default().slips += slips;
                }
            }
        }
        if self.seq == 0 {
            info!(epoch = %p.time, stations = p.epochs.len(), "first engine epoch");
        }
        if took > Duration::from_secs(1) {
            warn!(epoch = %p.time, took_s = took.as_secs_f64(), "engine epoch took longer than 1 s");
        }
        self.seq += 1;
        let geometry = EpochGeometry::new(&out.snapshot, &self.store, &self.interp);
        let published = Published {
            seq: self.seq,
            snapshot: out.snapshot,
            store: self.store.clone(),
            coverage: self.coverage.clone(),
            summaries: out.summaries,
            geometry,
            processed_at: Instant::now(),
        };
        let published = Arc::new(published);
        self.vrs_signal.offer(published.clone());
        // No receivers is fine: nobody is connected.
        self.tx.send_replace(Some(published));
    }
}

impl std::fmt::Debug for Runner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runner")
            .field("pending", &self.pending.len())
            .field("seq", &self.seq)
            .finish()
    }
}

/// Logs an engine that could not start (the caster runs without `vrs`).
pub fn start_or_log(config: &Config) -> Option<Arc<EngineService>> {
    match EngineService::start(config) {
        Ok(s) => s,
        Err(e) => {
            error!(error = %e, "network engine not started: vrs mounts answer 503");
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn observation_week_follows_the_ephemerides() {
        // Wall-clock week 2449, ephemerides resolved to week 2599 (10-bit
        // week of 2010 data): same time of week, the ephemerides' week.
        let obs = GpsTime::new(2449, 4.0 * 86_400.0 + 21_600.0);
        let toe = GpsTime::new(2599, 4.0 * 86_400.0 + 14_400.0);
        let t = week_near(obs, toe);
        assert_eq!(t.week(), 2599);
        assert_eq!(t.tow_s(), obs.tow_s());
        // Across the week boundary: a toe of next Sunday 01:00 keeps a
        // Saturday 23:30 epoch in its own week.
        let sat = GpsTime::new(2599, 604_800.0 - 1800.0);
        let sun = GpsTime::new(2600, 3600.0);
        assert_eq!(week_near(sat, sun), sat);
    }
}
