//! The file's shape, exactly as written: one serde struct per section, every
//! struct `deny_unknown_fields`, every key optional so that a missing key is
//! reported by validation together with all other problems.

use serde::Deserialize;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawCaster {
    pub name: Option<String>,
    pub listen: Option<Vec<String>>,
    pub admin_listen: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawAdmin {
    pub listen: Option<String>,
    pub token_env: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLimits {
    pub max_connections: Option<i64>,
    pub max_connections_per_user: Option<i64>,
    pub max_connections_per_address: Option<i64>,
    pub handshake_timeout_s: Option<f64>,
    pub gga_timeout_s: Option<f64>,
    pub rover_queue_bytes: Option<i64>,
    pub rover_max_lag_s: Option<f64>,
    pub reconnect_backoff_min_s: Option<f64>,
    pub reconnect_backoff_max_s: Option<f64>,
    pub stall_timeout_s: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawEngine {
    pub leveling: Option<String>,
    pub interpolation: Option<String>,
    pub root_network: Option<String>,
    pub elevation_mask_deg: Option<f64>,
    pub epoch_deadline_s: Option<f64>,
    pub max_extrapolation_s: Option<f64>,
    pub max_distance_km: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawLog {
    pub level: Option<String>,
    pub format: Option<String>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawStation {
    pub id: Option<String>,
    pub position_ecef_m: Option<Vec<f64>>,
    pub source: Option<RawSource>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawSource {
    pub ntrip: Option<String>,
    pub upload: Option<String>,
    pub tcp: Option<String>,
    pub file: Option<String>,
    pub password_env: Option<String>,
    pub password_hash: Option<String>,
    pub version: Option<i64>,
    pub rate_hz: Option<f64>,
    #[serde(rename = "loop")]
    pub looped: Option<bool>,
    pub gga: Option<bool>,
    pub gga_interval_s: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawNetwork {
    pub id: Option<String>,
    pub master: Option<String>,
    pub auxiliaries: Option<Vec<String>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawMount {
    pub name: Option<String>,
    pub kind: Option<String>,
    pub station: Option<String>,
    pub format: Option<String>,
    pub networks: Option<Vec<String>>,
    pub snap_m: Option<f64>,
    pub hysteresis_m: Option<f64>,
    pub dwell_s: Option<f64>,
    pub switch_margin_m: Option<f64>,
    pub arp_interval_s: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct RawUser {
    pub name: Option<String>,
    pub password_hash: Option<String>,
    pub mounts: Option<Vec<String>>,
    pub max_connections: Option<i64>,
}
