//! The caster runtime: takes bound listeners, the validated configuration
//! and a cancellation token (STYLE "main binds, the library receives"),
//! starts one ingest task per station, accepts NTRIP connections and serves
//! the admin HTTP server. Every task is tracked (tokio-util `TaskTracker`);
//! when the token fires the listeners stop accepting, sessions are told to
//! end and the tasks get a grace period to drain. A new configuration
//! received on the reload channel (SIGHUP) is applied without touching
//! sessions it does not affect.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use tokio::net::TcpListener;
use tokio::sync::{mpsc, watch};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tracing::{error, info, warn};

use crate::auth::Authenticator;
use crate::config::{Config, Limits, MountKind, Source, Station};
use crate::hub::{Hub, StationHandle};
use crate::metrics::Metrics;
use crate::session::{ConnCounters, SessionKind, Sessions};

/// Default time the sessions get to finish after shutdown starts.
pub const DEFAULT_GRACE: Duration = Duration::from_secs(5);

/// The bound sockets the caster serves.
#[derive(Debug)]
pub struct Listeners {
    /// NTRIP (rovers and uploading stations).
    pub ntrip: Vec<TcpListener>,
    /// Admin/status HTTP.
    pub admin: Option<TcpListener>,
}

/// What [`run`] needs besides its listeners.
pub struct Settings {
    pub config: Config,
    /// New, already validated configurations to apply (SIGHUP).
    pub reload: Option<mpsc::Receiver<Config>>,
    /// Drain time after cancellation.
    pub grace: Duration,
    /// Called once every listener is being served (sd_notify READY=1).
    pub on_ready: Option<Box<dyn FnOnce() + Send>>,
}

impl Settings {
    pub fn new(config: Config) -> Settings {
        Settings {
            config,
            reload: None,
            grace: DEFAULT_GRACE,
            on_ready: None,
        }
    }
}

impl std::fmt::Debug for Settings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Settings")
            .field("config", &self.config)
            .field("reload", &self.reload.is_some())
            .field("grace", &self.grace)
            .field("on_ready", &self.on_ready.is_some())
            .finish()
    }
}

/// Errors of [`run`].
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("no NTRIP listener given")]
    NoListener,
    #[error("reading a listener's address: {0}")]
    LocalAddr(std::io::Error),
    #[error("{tasks} tasks did not finish within the {grace:?} grace period")]
    DrainTimeout { tasks: usize, grace: Duration },
}

/// State shared by every task.
#[derive(Debug)]
pub struct Shared {
    config: RwLock<Arc<Config>>,
    /// The configuration the daemon started with: what a reload cannot
    /// change (listen addresses, engine, networks, logging) is still this.
    started_config: Arc<Config>,
    /// The settings of the file in force that differ from the ones started
    /// with and wait for a restart.
    restart_needed: RwLock<Vec<&'static str>>,
    pub hub: Hub,
    pub auth: Authenticator,
    pub metrics: Arc<Metrics>,
    pub conns: Arc<ConnCounters>,
    pub sessions: Arc<Sessions>,
    pub tracker: TaskTracker,
    /// Fires at shutdown.
    pub shutdown: CancellationToken,
    pub started: Instant,
    /// The first NTRIP listener's address (sourcetable CAS record).
    pub ntrip_addr: SocketAddr,
    /// Ingest tasks' tokens, by station id.
    station_tasks: std::sync::Mutex<BTreeMap<String, CancellationToken>>,
    /// The network engine thread (`None` without networks).
    pub engine: Option<Arc<crate::engine_task::EngineService>>,
    /// The `[limits]` in force, watched by running station and upload
    /// tasks (a reload reaches them without a restart).
    limits: watch::Sender<Limits>,
}

impl Shared {
    /// The configuration in force.
    pub fn config(&self) -> Arc<Config> {
        match self.config.read() {
            Ok(c) => c.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }

    /// The settings of the file in force that take effect only after a
    /// restart (empty when the daemon runs what the file says).
    pub fn restart_needed(&self) -> Vec<&'static str> {
        match self.restart_needed.read() {
            Ok(r) => r.clone(),
            Err(poisoned) => poisoned.into_inner().clone(),
        }
    }

    /// A watch of the `[limits]` in force.
    pub fn limits(&self) -> watch::Receiver<Limits> {
        self.limits.subscribe()
    }

    /// The broadcast ring size for the rover queue limit (epochs of ~2 kB).
    fn ring_capacity(config: &Config) -> usize {
        (config.limits.rover_queue_bytes / 2048).clamp(4, 4096)
    }

    fn start_station(self: &Arc<Self>, station: &Station) {
        let config = self.config();
        let handle = match self.hub.get(&station.id) {
            Some(h) => {
                h.set_configured_pos(station.position_ecef_m);
                h
            }
            None => {
                let h = Arc::new(StationHandle::new(
                    &station.id,
                    station.position_ecef_m,
                    Self::ring_capacity(&config),
                ));
                self.hub.insert(h.clone());
                h
            }
        };
        if matches!(station.source, Source::Upload(_)) {
            return;
        }
        let token = self.shutdown.child_token();
        if let Ok(mut t) = self.station_tasks.lock() {
            if let Some(old) = t.insert(station.id.clone(), token.clone()) {
                old.cancel();
            }
        }
        self.tracker.spawn(crate::ingest::run_station(
            station.clone(),
            handle,
            self.limits(),
            token,
        ));
    }

    fn stop_station(&self, id: &str) {
        if let Ok(mut t) = self.station_tasks.lock() {
            if let Some(token) = t.remove(id) {
                token.cancel();
            }
        }
        self.sessions
            .kick_where(|k| matches!(k, SessionKind::Upload { station } if station == id));
    }

    /// Applies a new configuration: stations, mounts and users that changed
    /// are restarted or have their sessions ended; the rest is untouched.
    pub fn apply(self: &Arc<Self>, new: Config) {
        let old = self.config();
        let pending = needs_restart(&self.started_config, &new);
        if !pending.is_empty() {
            warn!(
                settings = pending.join(", "),
                "these settings differ from the ones the daemon started with and take effect only after a restart"
            );
        }
        self.metrics
            .restart_needed
            .store(u64::from(!pending.is_empty()), Ordering::Relaxed);
        if let Ok(mut r) = self.restart_needed.write() {
            *r = pending;
        }
        if let Ok(mut c) = self.config.write() {
            *c = Arc::new(new.clone());
        }
        // Running station and upload tasks read their limits from here.
        self.limits.send_if_modified(|l| {
            let changed = *l != new.limits;
            *l = new.limits.clone();
            changed
        });
        // Stations.
        for (id, st) in &old.stations {
            match new.stations.get(id) {
                None => {
                    self.stop_station(id);
                    self.hub.remove(id);
                    info!(station = %id, "station removed");
                }
                Some(n) if n != st => {
                    self.stop_station(id);
                    self.start_station(n);
                    info!(station = %id, "station changed");
                }
                Some(_) => {}
            }
        }
        for (id, st) in &new.stations {
            if !old.stations.contains_key(id) {
                self.start_station(st);
                info!(station = %id, "station added");
            }
        }
        // Rover sessions whose user, password, mount or access changed.
        let kicked = self.sessions.kick_where(|k| match k {
            SessionKind::Rover { user, mount } => {
                let user_ok = match (old.users.get(user), new.users.get(user)) {
                    (Some(o), Some(n)) => {
                        o.password_hash == n.password_hash && n.mounts.contains(mount)
                    }
                    _ => false,
                };
                let mount_ok = old.mounts.get(mount) == new.mounts.get(mount)
                    && mount_stations_same(&old, &new, mount);
                !(user_ok && mount_ok)
            }
            SessionKind::Upload { station } => !new.stations.contains_key(station),
        });
        Metrics::inc(&self.metrics.reloads);
        info!(
            stations = new.stations.len(),
            mounts = new.mounts.len(),
            users = new.users.len(),
            sessions_ended = kicked,
            "configuration reloaded"
        );
    }
}

/// The parts of `new` a reload cannot apply that differ from `started`:
/// the listeners are bound, the engine thread and its networks built and
/// the log subscriber installed once, at start.
fn needs_restart(started: &Config, new: &Config) -> Vec<&'static str> {
    let mut out = Vec::new();
    if started.caster.listen != new.caster.listen {
        out.push("caster.listen");
    }
    // The admin token is read per request; only the address is bound.
    if started.admin.as_ref().map(|a| a.listen) != new.admin.as_ref().map(|a| a.listen) {
        out.push("admin.listen");
    }
    // Without a network in either file no engine runs, nor would after a
    // restart: its settings are then nothing to wait for.
    let any_network = !started.networks.is_empty() || !new.networks.is_empty();
    if started.engine != new.engine && any_network {
        out.push("engine");
    }
    if started.networks != new.networks {
        out.push("network");
    }
    if started.log != new.log {
        out.push("log");
    }
    out
}

/// Whether the station behind a `station` mount kept its configuration.
fn mount_stations_same(old: &Config, new: &Config, mount: &str) -> bool {
    match new.mounts.get(mount).map(|m| &m.kind) {
        Some(MountKind::Station { station }) => {
            old.stations.contains_key(station) == new.stations.contains_key(station)
        }
        _ => true,
    }
}

/// Runs the caster until `cancel` fires, then drains.
pub async fn run(
    listeners: Listeners,
    settings: Settings,
    cancel: CancellationToken,
) -> Result<(), RunError> {
    let Settings {
        config,
        mut reload,
        grace,
        on_ready,
    } = settings;
    let first = listeners.ntrip.first().ok_or(RunError::NoListener)?;
    let ntrip_addr = first.local_addr().map_err(RunError::LocalAddr)?;
    let metrics = Arc::new(Metrics::default());
    let shared = Arc::new(Shared {
        config: RwLock::new(Arc::new(config.clone())),
        started_config: Arc::new(config.clone()),
        restart_needed: RwLock::new(Vec::new()),
        hub: Hub::default(),
        auth: Authenticator::new(metrics.clone()),
        metrics,
        conns: Arc::new(ConnCounters::default()),
        sessions: Arc::new(Sessions::default()),
        tracker: TaskTracker::new(),
        shutdown: cancel.clone(),
        started: Instant::now(),
        ntrip_addr,
        station_tasks: std::sync::Mutex::new(BTreeMap::new()),
        limits: watch::channel(config.limits.clone()).0,
        engine: crate::engine_task::start_or_log(&config),
    });
    for station in config.stations.values() {
        shared.start_station(station);
    }
    if let Some(engine) = &shared.engine {
        engine.spawn_feeders(&shared);
    }
    for listener in listeners.ntrip {
        if let Ok(addr) = listener.local_addr() {
            info!(addr = %addr, "NTRIP listener ready");
        }
        shared
            .tracker
            .spawn(crate::rover::accept_loop(listener, shared.clone()));
    }
    if let Some(admin) = listeners.admin {
        if let Ok(addr) = admin.local_addr() {
            info!(addr = %addr, "admin listener ready");
        }
        shared
            .tracker
            .spawn(crate::admin::serve(admin, shared.clone()));
    }
    if let Some(ready) = on_ready {
        ready();
    }
    loop {
        tokio::select! {
            _ = cancel.cancelled() => break,
            new = async {
                match reload.as_mut() {
                    Some(rx) => rx.recv().await,
                    None => std::future::pending().await,
                }
            } => match new {
                Some(new) => shared.apply(new),
                None => reload = None,
            },
        }
    }
    info!(
        grace_s = grace.as_secs_f64(),
        connections = shared.conns.total(),
        "shutting down"
    );
    shared.tracker.close();
    match tokio::time::timeout(grace, shared.tracker.wait()).await {
        Ok(()) => {
            info!("shutdown complete");
            Ok(())
        }
        Err(_) => {
            let tasks = shared.tracker.len();
            error!(tasks, "tasks still running after the grace period");
            Err(RunError::DrainTimeout { tasks, grace })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// A configuration of three TCP stations, optionally one network over
    /// them, with the given `[engine]` epoch deadline and log level.
    fn config(network: bool, deadline_s: f64, level: &str) -> Config {
        let mut text =
            format!("[log]\nlevel = \"{level}\"\n\n[engine]\nepoch_deadline_s = {deadline_s:?}\n");
        for id in ["A", "B", "C"] {
            text.push_str(&format!(
                "\n[[station]]\nid = \"{id}\"\nsource = {{ tcp = \"127.0.0.1:9\" }}\n"
            ));
        }
        if network {
            text.push_str(
                "\n[[network]]\nid = \"N\"\nmaster = \"A\"\nauxiliaries = [\"B\", \"C\"]\n",
            );
        }
        Config::from_toml(&text, Path::new("."), &|_| None)
            .unwrap_or_else(|e| panic!("test config: {e}"))
    }

    #[test]
    fn engine_settings_wait_for_a_restart_only_where_an_engine_runs() {
        // No network before or after: no engine, nothing to wait for.
        assert!(needs_restart(&config(false, 0.5, "info"), &config(false, 0.8, "info")).is_empty());
        // The engine runs: its settings wait.
        assert_eq!(
            needs_restart(&config(true, 0.5, "info"), &config(true, 0.8, "info")),
            ["engine"]
        );
        // A network added (and the engine changed with it) waits too.
        assert_eq!(
            needs_restart(&config(false, 0.5, "info"), &config(true, 0.8, "debug")),
            ["engine", "network", "log"]
        );
        assert!(needs_restart(&config(true, 0.5, "info"), &config(true, 0.5, "info")).is_empty());
    }
}
