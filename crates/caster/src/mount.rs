//! Mountpoints: what a rover's `GET /MOUNT` is served from, and the
//! sourcetable (NTRIP 2.0, RTCM 10410.1 §2.3: `STR`, `CAS`, `NET` records)
//! built from the configuration and the live station state.
//!
//! Kinds: `station` relays one station's frames unchanged; `near` serves the
//! nearest up station to the rover's GGA position re-encoded as the mount's
//! `format` (MSM7 or MSM4, ephemerides passed through; see
//! [`crate::batch::Reencoder`]), switching only when another station is
//! `hysteresis_m` nearer and the current one has been served for `dwell_s`,
//! and sends the new station's 1005/1006 right after a switch; `vrs` serves
//! each rover a virtual reference station from the network engine
//! ([`crate::vrs`]).

use std::time::{Duration, Instant};

use cnrtk_gnss::coord::ecef_to_geodetic;
use cnrtk_gnss::System;
use cnrtk_proto::message::{is_ephemeris, is_station};
use cnrtk_proto::msm::{msm_msg_type, msm_type, MsmKind};
use cnrtk_proto::sourcetable::{
    Authentication, CasRecord, NetRecord, Record, Sourcetable, StrRecord,
};

use crate::config::{Config, MountKind, MsmFormat};
use crate::hub::{Hub, StationHandle};

/// How a mount is served.
#[derive(Debug, Clone, PartialEq)]
pub enum MountPlan {
    /// Relay this station.
    Relay { station: String },
    /// The nearest up station, re-encoded as `format`.
    Near {
        hysteresis_m: f64,
        dwell: Duration,
        format: MsmFormat,
    },
    /// A virtual reference station per rover ([`crate::vrs`]).
    Vrs(crate::vrs::VrsPlan),
    /// Not served yet: answered 503 with this body.
    Unavailable { reason: &'static str },
}

/// What a mount of the configuration is served by.
pub fn plan(kind: &MountKind) -> MountPlan {
    match kind {
        MountKind::Station { station } => MountPlan::Relay {
            station: station.clone(),
        },
        MountKind::Near {
            hysteresis_m,
            dwell,
            format,
        } => MountPlan::Near {
            hysteresis_m: *hysteresis_m,
            dwell: *dwell,
            format: *format,
        },
        MountKind::Vrs { .. } => match crate::vrs::VrsPlan::of(kind) {
            Some(p) => MountPlan::Vrs(p),
            None => MountPlan::Unavailable {
                reason: "this vrs mount cannot be served",
            },
        },
    }
}

/// Whether the mount needs the rover's position (sourcetable `nmea` flag).
pub fn needs_gga(kind: &MountKind) -> bool {
    !matches!(kind, MountKind::Station { .. })
}

/// A station candidate for [`NearSelector::update`].
#[derive(Debug, Clone, Copy)]
pub struct Candidate<'a> {
    pub id: &'a str,
    pub pos_ecef_m: [f64; 3],
    pub up: bool,
}

fn distance_m(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Chooses the station of a `near` rover (sans-I/O: time is passed in).
#[derive(Debug, Clone)]
pub struct NearSelector {
    hysteresis_m: f64,
    min_dwell: Duration,
    current: Option<(String, Instant)>,
}

impl NearSelector {
    pub fn new(hysteresis_m: f64, min_dwell: Duration) -> NearSelector {
        NearSelector {
            hysteresis_m,
            min_dwell,
            current: None,
        }
    }

    /// The station served now.
    pub fn current(&self) -> Option<&str> {
        self.current.as_ref().map(|(id, _)| id.as_str())
    }

    /// Re-evaluates with the rover at `rover_ecef_m`; returns the new
    /// station when the rover must switch (or gets its first station).
    pub fn update(
        &mut self,
        rover_ecef_m: [f64; 3],
        candidates: &[Candidate<'_>],
        now: Instant,
    ) -> Option<String> {
        let nearest = candidates
            .iter()
            .filter(|c| c.up)
            .map(|c| (c, distance_m(rover_ecef_m, c.pos_ecef_m)))
            .min_by(|a, b| a.1.total_cmp(&b.1).then_with(|| a.0.id.cmp(b.0.id)))?;
        let switch = match &self.current {
            None => true,
            Some((id, _)) if id == nearest.0.id => false,
            Some((id, since)) => {
                match candidates.iter().find(|c| c.id == id.as_str() && c.up) {
                    // The current station went down or away: switch now.
                    None => true,
                    Some(cur) => {
                        let d_cur = distance_m(rover_ecef_m, cur.pos_ecef_m);
                        nearest.1 + self.hysteresis_m < d_cur
                            && now.duration_since(*since) >= self.min_dwell
                    }
                }
            }
        };
        if switch {
            self.current = Some((nearest.0.id.to_string(), now));
            Some(nearest.0.id.to_string())
        } else {
            None
        }
    }
}

/// The candidates of a `near` mount: every station with a known position.
pub fn near_candidates(
    stations: &[std::sync::Arc<StationHandle>],
) -> Vec<(String, [f64; 3], bool)> {
    stations
        .iter()
        .filter_map(|s| Some((s.id.clone(), s.pos_ecef_m()?, s.is_up())))
        .collect()
}

/// The message types a re-encoded stream of stations sending `types` holds:
/// observation messages become the `format` MSM of their system; other
/// messages pass through only if they are ephemerides or station messages.
fn reencoded_types(types: &[(u16, u64)], format: MsmFormat) -> Vec<(u16, u64)> {
    let kind = match format {
        MsmFormat::Msm7 => MsmKind::Msm7,
        MsmFormat::Msm4 => MsmKind::Msm4,
    };
    types
        .iter()
        .filter_map(|&(t, n)| {
            let system = match t {
                1001..=1004 => Some(System::Gps),
                1009..=1012 => Some(System::Glonass),
                _ => msm_type(t).map(|(s, _)| s),
            };
            match system {
                Some(s) => Some((msm_msg_type(s, kind), n)),
                None => (is_ephemeris(t) || is_station(t)).then_some((t, n)),
            }
        })
        .collect()
}

fn nav_systems(types: &[(u16, u64)]) -> String {
    let mut systems = Vec::new();
    let mut add = |name: &'static str| {
        if !systems.contains(&name) {
            systems.push(name);
        }
    };
    for &(t, _) in types {
        match t {
            1001..=1004 | 1019 | 1071..=1077 => add("GPS"),
            1009..=1012 | 1020 | 1081..=1087 => add("GLO"),
            1045 | 1046 | 1091..=1097 => add("GAL"),
            1042 | 1121..=1127 => add("BDS"),
            1044 | 1111..=1117 => add("QZS"),
            _ => {}
        }
    }
    systems.join("+")
}

fn lat_lon(pos: Option<[f64; 3]>) -> (f64, f64) {
    match pos {
        Some(p) => {
            let g = ecef_to_geodetic(p);
            (g.lat_rad.to_degrees(), g.lon_rad.to_degrees())
        }
        None => (0.0, 0.0),
    }
}

/// The sourcetable body (ending `ENDSOURCETABLE\r\n`) for `config` with the
/// live state of `hub`; `host`/`port` name this caster in the CAS record.
pub fn sourcetable(config: &Config, hub: &Hub, host: &str, port: u16) -> String {
    let mut records = Vec::new();
    let stations = hub.all();
    for mount in config.mounts.values() {
        let (identifier, pos, types, solution) = match &mount.kind {
            MountKind::Station { station } => {
                let h = hub.get(station);
                (
                    station.clone(),
                    h.as_ref().and_then(|h| h.pos_ecef_m()),
                    h.map(|h| h.msg_types()).unwrap_or_default(),
                    false,
                )
            }
            MountKind::Near { .. } | MountKind::Vrs { .. } => {
                // Centre of the stations with a known position.
                let known: Vec<[f64; 3]> = stations.iter().filter_map(|s| s.pos_ecef_m()).collect();
                let pos = (!known.is_empty()).then(|| {
                    let n = known.len() as f64;
                    let mut c = [0.0; 3];
                    for p in &known {
                        for i in 0..3 {
                            c[i] += p[i] / n;
                        }
                    }
                    c
                });
                let mut types: Vec<(u16, u64)> =
                    stations.iter().flat_map(|s| s.msg_types()).collect();
                if let MountKind::Near { format, .. } = &mount.kind {
                    types = reencoded_types(&types, *format);
                }
                types.sort_unstable();
                types.dedup_by_key(|t| t.0);
                (
                    mount.name.clone(),
                    pos,
                    types,
                    matches!(mount.kind, MountKind::Vrs { .. }),
                )
            }
        };
        let (latitude_deg, longitude_deg) = lat_lon(pos);
        let format_details: Vec<String> = types.iter().map(|(t, _)| t.to_string()).collect();
        records.push(Record::Str(StrRecord {
            mountpoint: mount.name.clone(),
            identifier,
            format: "RTCM 3.3".to_string(),
            format_details: format_details.join(","),
            carrier: 2,
            nav_system: nav_systems(&types),
            network: config.caster.name.clone(),
            country: String::new(),
            latitude_deg: (latitude_deg * 100.0).round() / 100.0,
            longitude_deg: (longitude_deg * 100.0).round() / 100.0,
            nmea: needs_gga(&mount.kind),
            network_solution: solution,
            generator: "cnrtk".to_string(),
            compression: "none".to_string(),
            authentication: Authentication::Basic,
            fee: false,
            bitrate_bps: 0,
            misc: mount.kind.name().to_string(),
        }));
    }
    records.push(Record::Cas(CasRecord {
        host: host.to_string(),
        port,
        identifier: config.caster.name.clone(),
        operator: config.caster.name.clone(),
        nmea: true,
        country: String::new(),
        latitude_deg: 0.0,
        longitude_deg: 0.0,
        fallback_host: String::new(),
        fallback_port: 0,
        misc: String::new(),
    }));
    records.push(Record::Net(NetRecord {
        identifier: config.caster.name.clone(),
        operator: config.caster.name.clone(),
        authentication: Authentication::Basic,
        fee: false,
        web_net: String::new(),
        web_str: String::new(),
        web_reg: String::new(),
        misc: String::new(),
    }));
    let table = Sourcetable { records };
    match table.write() {
        Ok(text) => text,
        // Names are validated by the configuration; a failure here is a bug,
        // answered with an empty table rather than a broken one.
        Err(_) => format!("{}\r\n", cnrtk_proto::sourcetable::END),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(id: &str, x: f64, up: bool) -> Candidate<'_> {
        Candidate {
            id,
            pos_ecef_m: [x, 0.0, 0.0],
            up,
        }
    }

    #[test]
    fn near_keeps_station_within_hysteresis_and_dwell() {
        let t0 = Instant::now();
        let mut s = NearSelector::new(1000.0, Duration::from_secs(30));
        let cands = [c("A", 0.0, true), c("B", 10_000.0, true)];
        assert_eq!(
            s.update([1000.0, 0.0, 0.0], &cands, t0),
            Some("A".to_string())
        );
        // B is nearer but by less than the hysteresis: stay.
        assert_eq!(
            s.update([5400.0, 0.0, 0.0], &cands, t0 + Duration::from_secs(60)),
            None
        );
        // B is much nearer but the dwell time has not passed: stay.
        let mut s2 = s.clone();
        assert_eq!(
            s2.update([9000.0, 0.0, 0.0], &cands, t0 + Duration::from_secs(1)),
            None
        );
        // After the dwell: switch.
        assert_eq!(
            s.update([9000.0, 0.0, 0.0], &cands, t0 + Duration::from_secs(60)),
            Some("B".to_string())
        );
        assert_eq!(s.current(), Some("B"));
    }

    #[test]
    fn near_leaves_a_station_that_went_down_at_once() {
        let t0 = Instant::now();
        let mut s = NearSelector::new(1000.0, Duration::from_secs(30));
        assert_eq!(
            s.update([0.0; 3], &[c("A", 0.0, true), c("B", 50_000.0, true)], t0),
            Some("A".to_string())
        );
        assert_eq!(
            s.update([0.0; 3], &[c("A", 0.0, false), c("B", 50_000.0, true)], t0),
            Some("B".to_string())
        );
        assert_eq!(s.update([0.0; 3], &[c("A", 0.0, false)], t0), None);
    }
}
