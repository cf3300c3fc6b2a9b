//! The cnrtkd configuration: one strict TOML file (DESIGN.md §5) read into
//! typed settings. Unknown keys are errors, every problem of a file is
//! reported at once with its section, key and line, secrets print as `***`
//! (the shape follows rathole's `config.rs`). Stations, networks, mounts and
//! users are kept in maps keyed by their id so that a reload can diff old and
//! new settings (`PartialEq`).
//!
//! The keys, their types and defaults are documented in `docs/config.md`.

mod problem;
mod raw;
mod secret;
mod source;
mod validate;

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

pub use problem::{ConfigError, Problem, ProblemKind, Section};
pub use secret::{PasswordHash, Secret, ARGON2ID};
pub use source::{
    is_name, parse_host_port, parse_ntrip_url, FileSource, NtripSource, NtripUrl, NtripVersion,
    Source, TcpSource, UploadAuth, UploadSource, NTRIP_DEFAULT_PORT,
};

/// The whole, validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub caster: Caster,
    /// The admin/status HTTP server, if enabled.
    pub admin: Option<Admin>,
    pub limits: Limits,
    pub engine: Engine,
    pub log: Log,
    /// Keyed by station id.
    pub stations: BTreeMap<String, Station>,
    /// Keyed by network id.
    pub networks: BTreeMap<String, Network>,
    /// Keyed by mount name.
    pub mounts: BTreeMap<String, Mount>,
    /// Keyed by user name.
    pub users: BTreeMap<String, User>,
}

/// `[caster]`: the NTRIP listeners.
#[derive(Debug, Clone, PartialEq)]
pub struct Caster {
    /// The caster's name in the sourcetable and the `Server:` header.
    pub name: String,
    pub listen: Vec<SocketAddr>,
}

/// `[admin]` / `caster.admin_listen`: the admin and status HTTP server.
#[derive(Debug, Clone, PartialEq)]
pub struct Admin {
    pub listen: SocketAddr,
    /// Bearer token required by the `/admin/*` endpoints, from `token_env`.
    pub token: Option<Secret>,
}

/// `[limits]`: connection limits, timeouts and back-off.
#[derive(Debug, Clone, PartialEq)]
pub struct Limits {
    pub max_connections: u32,
    pub max_connections_per_user: u32,
    pub max_connections_per_address: u32,
    pub handshake_timeout: Duration,
    pub gga_timeout: Duration,
    pub rover_queue_bytes: usize,
    pub rover_max_lag: Duration,
    pub reconnect_backoff_min: Duration,
    pub reconnect_backoff_max: Duration,
    pub stall_timeout: Duration,
}

/// Master-ambiguity leveling between networks (DESIGN §2.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Leveling {
    /// Level every network's master to one common level (the paper).
    Master,
    /// No leveling (for comparison).
    Off,
}

/// Interpolation of the network corrections to the user (DESIGN §2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interpolation {
    /// Linear (plane) interpolation.
    Linear,
    /// Inverse-distance weighting (paper eq. 5).
    Idw,
}

/// `[engine]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Engine {
    pub leveling: Leveling,
    pub interpolation: Interpolation,
    /// The network leveling starts from; the first network by id if absent.
    pub root_network: Option<String>,
    pub elevation_mask_deg: f64,
    /// How long an epoch waits for late stations.
    pub epoch_deadline: Duration,
    /// How far a late station's corrections may be extrapolated.
    pub max_extrapolation: Duration,
    /// A `vrs` rover farther than this from every network's stations is
    /// outside coverage (`max_distance_km`), metres.
    pub max_distance_m: f64,
}

/// Log verbosity.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    Error,
    Warn,
    Info,
    Debug,
    Trace,
}

/// Log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogFormat {
    Text,
    Json,
}

/// `[log]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Log {
    pub level: LogLevel,
    pub format: LogFormat,
}

/// `[[station]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Station {
    pub id: String,
    /// Known ARP position; else taken from the stream's 1005/1006.
    pub position_ecef_m: Option<[f64; 3]>,
    pub source: Source,
}

/// `[[network]]`: one master and two or more auxiliaries (MAC).
#[derive(Debug, Clone, PartialEq)]
pub struct Network {
    pub id: String,
    pub master: String,
    pub auxiliaries: Vec<String>,
}

impl Network {
    /// The master, then the auxiliaries.
    pub fn stations(&self) -> impl Iterator<Item = &str> {
        std::iter::once(self.master.as_str()).chain(self.auxiliaries.iter().map(String::as_str))
    }
}

/// RTCM 3 observation messages of a generated stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MsmFormat {
    /// MSM7 (1077, 1087, 1097, 1127...): full resolution with Doppler.
    Msm7,
    /// MSM4 (1074, 1084...).
    Msm4,
}

/// What a mount serves.
#[derive(Debug, Clone, PartialEq)]
pub enum MountKind {
    /// Relay one station's stream as received.
    Station { station: String },
    /// A virtual reference station at the rover's position (DESIGN §2.5).
    Vrs {
        format: MsmFormat,
        /// Networks served; empty means all.
        networks: Vec<String>,
        /// Grid the virtual position is snapped to (0: no snapping).
        snap_m: f64,
        /// A rover changes network only when the other network is this much
        /// nearer (distance to its stations' polygon, `switch_margin_m`).
        switch_margin_m: f64,
        /// Shortest time a rover stays in a network before a switch
        /// (`dwell_s`).
        dwell: Duration,
        /// 1006 and 1033 of the virtual station every this long
        /// (`arp_interval_s`), besides the start and any change.
        arp_interval: Duration,
    },
    /// The nearest station, re-encoded, with hysteresis and a dwell time.
    Near {
        format: MsmFormat,
        hysteresis_m: f64,
        /// Shortest time a rover stays on a station before a switch to a
        /// nearer one (`dwell_s`).
        dwell: Duration,
    },
}

impl MountKind {
    /// The kind as written in the file.
    pub fn name(&self) -> &'static str {
        match self {
            MountKind::Station { .. } => "station",
            MountKind::Vrs { .. } => "vrs",
            MountKind::Near { .. } => "near",
        }
    }
}

/// `[[mount]]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Mount {
    pub name: String,
    pub kind: MountKind,
}

/// `[[user]]`: a rover account.
#[derive(Debug, Clone, PartialEq)]
pub struct User {
    pub name: String,
    pub password_hash: PasswordHash,
    /// Mounts this user may read.
    pub mounts: Vec<String>,
    /// Overrides `limits.max_connections_per_user`.
    pub max_connections: Option<u32>,
}

impl Config {
    /// Reads and validates `path`, taking secrets from the process
    /// environment and relative paths from the file's folder.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        Config::load_with_env(path, &|var| std::env::var(var).ok())
    }

    /// As [`Config::load`], with `env` looking up environment variables.
    pub fn load_with_env(
        path: &Path,
        env: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let base_dir = path.parent().unwrap_or(Path::new("."));
        Config::from_toml(&text, base_dir, env)
    }

    /// Parses and validates TOML `text`; relative file paths are taken from
    /// `base_dir`, `env` looks up the variables named by `*_env` keys.
    pub fn from_toml(
        text: &str,
        base_dir: &Path,
        env: &dyn Fn(&str) -> Option<String>,
    ) -> Result<Config, ConfigError> {
        validate::parse(text, base_dir, env).map_err(|problems| ConfigError::Invalid { problems })
    }

    /// One line describing the configuration (no secrets).
    pub fn summary(&self) -> String {
        let listen: Vec<String> = self.caster.listen.iter().map(|a| a.to_string()).collect();
        let admin = match &self.admin {
            Some(a) => format!("admin on {}", a.listen),
            None => "no admin server".to_string(),
        };
        format!(
            "{} station{}, {} network{}, {} mount{}, {} user{}; NTRIP on {}; {}; leveling {}, interpolation {}",
            self.stations.len(),
            plural(self.stations.len()),
            self.networks.len(),
            plural(self.networks.len()),
            self.mounts.len(),
            plural(self.mounts.len()),
            self.users.len(),
            plural(self.users.len()),
            listen.join(", "),
            admin,
            match self.engine.leveling {
                Leveling::Master => "master",
                Leveling::Off => "off",
            },
            match self.engine.interpolation {
                Interpolation::Linear => "linear",
                Interpolation::Idw => "idw",
            },
        )
    }
}

fn plural(n: usize) -> &'static str {
    if n == 1 {
        ""
    } else {
        "s"
    }
}
