//! `cnrtk sim ... --upload HOST:PORT | --serve ADDR`: the simulated
//! stations streamed live while they are generated (issue #6 item 1,
//! "outputs: ... live"), each to the mountpoint named by its id — uploaded
//! to a caster as an NTRIP source (NTRIP 1 `SOURCE`, NTRIP 2 chunked `POST`;
//! RTCM 10410.1) or served by a small built-in caster. The transport is the
//! replay's ([`crate::replay::LiveSink`]: reconnects with backoff, refusal
//! reported with the caster's answer, serving starts when the first rover
//! connects).
//!
//! What is sent is exactly what the `ID.rtcm3` files get (1006 every
//! `arp_every_s`, each new ephemeris as RTCM 1019 / 1046 / 1042, MSM7
//! 1077 / 1097 / 1127), epoch by epoch on one shared clock: epoch `t` of every station is handed over before
//! any station's `t + interval`, at wall time `(t − start) / speed` after
//! the first (`speed = 0`: as fast as the receiver accepts). A receiver
//! that connects later (or an upload that reconnects) first gets the latest
//! ephemeris of every satellite, then the live stream; its 1006 follows
//! with the next repetition. Stations only, unless `include_users`.

use super::layout::Layout;
use super::{simulate_with, EpochSink, ReceiverKind, SimError, SimOptions, SimSummary};
use crate::args::Args;
use crate::replay::{LiveSink, MountSpec, Output, Packet};
use cnrtk_gnss::{GpsTime, Sat};
use cnrtk_proto::ntrip::NtripVersion;
use std::collections::BTreeMap;
use std::net::TcpListener;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How the live output runs.
#[derive(Debug)]
pub struct LiveOptions {
    pub output: Output,
    /// Data seconds per wall second; 0 = as fast as the receiver accepts.
    pub speed: f64,
    /// Stream the layout's user stations too.
    pub include_users: bool,
    /// Longest reconnect backoff of an upload.
    pub max_backoff: Duration,
}

impl LiveOptions {
    /// Real-time pacing, stations only.
    pub fn new(output: Output) -> LiveOptions {
        LiveOptions {
            output,
            speed: 1.0,
            include_users: false,
            max_backoff: Duration::from_secs(30),
        }
    }
}

/// What the live output did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct LiveStats {
    /// Streams (mountpoints).
    pub mounts: usize,
    /// Epochs of the shared clock sent.
    pub epochs: u64,
    /// Station epochs handed over.
    pub packets: u64,
    pub bytes: u64,
    /// Station epochs not delivered: no rover on a served mount, a receiver
    /// not keeping up (`speed > 0`), or an upload reconnecting.
    pub dropped: u64,
}

/// The streams of a layout: its stations (and users), each on the
/// mountpoint named by its id.
pub fn live_mounts(layout: &Layout, include_users: bool) -> Vec<MountSpec> {
    let users: &[_] = if include_users { &layout.users } else { &[] };
    layout
        .stations
        .iter()
        .chain(users)
        .map(|s| MountSpec {
            name: s.id.clone(),
            pos_ecef_m: s.pos_ecef_m(),
            station_frames: Vec::new(),
        })
        .collect()
}

/// Paces the simulator's epochs onto a [`LiveSink`].
struct Streamer {
    sink: LiveSink,
    index: BTreeMap<String, usize>,
    include_users: bool,
    pending: Vec<(usize, Packet)>,
    speed: f64,
    clock: Option<(Instant, GpsTime)>,
    stats: LiveStats,
}

impl Streamer {
    fn live(source: crate::replay::ReplayError) -> SimError {
        SimError::Live { source }
    }
}

impl EpochSink for Streamer {
    fn receiver_epoch(
        &mut self,
        id: &str,
        kind: ReceiverKind,
        _t: GpsTime,
        bytes: &[u8],
        ephemerides: &[(Sat, Vec<u8>)],
    ) -> Result<(), SimError> {
        let wanted = match kind {
            ReceiverKind::Station => true,
            ReceiverKind::User => self.include_users,
            ReceiverKind::Vehicle => false,
        };
        if let (true, Some(&i)) = (wanted, self.index.get(id)) {
            self.pending.push((
                i,
                Packet {
                    ephemerides: ephemerides.to_vec(),
                    bytes: Arc::new(bytes.to_vec()),
                },
            ));
        }
        Ok(())
    }

    fn epoch_end(&mut self, t: GpsTime) -> Result<(), SimError> {
        let (wall0, t0) = match self.clock {
            Some(c) => c,
            None => {
                self.sink.wait_for_start().map_err(Streamer::live)?;
                let c = (Instant::now(), t);
                self.clock = Some(c);
                c
            }
        };
        if self.speed > 0.0 {
            let due = Duration::from_secs_f64((t.diff_s(t0) / self.speed).max(0.0));
            if let Some(wait) = due.checked_sub(wall0.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        let block = self.speed == 0.0;
        for (i, packet) in self.pending.drain(..) {
            self.stats.packets += 1;
            self.stats.bytes += packet.bytes.len() as u64;
            if !self.sink.send(i, packet, block).map_err(Streamer::live)? {
                self.stats.dropped += 1;
            }
        }
        self.stats.epochs += 1;
        Ok(())
    }
}

/// Simulates (writing every file, as [`super::simulate`]) and streams the
/// stations live to `live.output`; returns when the simulation ends and
/// every stream is closed.
pub fn simulate_live(
    opts: &SimOptions,
    live: LiveOptions,
) -> Result<(SimSummary, LiveStats), SimError> {
    let mounts = live_mounts(&opts.layout, live.include_users);
    let sink = LiveSink::open(live.output, &mounts, live.max_backoff).map_err(Streamer::live)?;
    let mut streamer = Streamer {
        sink,
        index: mounts
            .iter()
            .enumerate()
            .map(|(i, m)| (m.name.clone(), i))
            .collect(),
        include_users: live.include_users,
        pending: Vec::new(),
        speed: live.speed,
        clock: None,
        stats: LiveStats {
            mounts: mounts.len(),
            ..LiveStats::default()
        },
    };
    let result = simulate_with(opts, Some(&mut streamer));
    let Streamer { sink, stats, .. } = streamer;
    let finished = sink.finish().map_err(Streamer::live);
    let summary = result?;
    finished?;
    Ok((summary, stats))
}

/// The live options of `cnrtk sim` (`None`: files only). With `--serve`
/// the listener is bound here and a line `{"serving":ADDR,"mounts":[...]}`
/// is printed.
pub fn options_from(a: &Args, layout: &Layout) -> anyhow::Result<Option<LiveOptions>> {
    use anyhow::{anyhow, bail, Context};
    let password = match a.optional("password-env") {
        Some(var) => Some(
            std::env::var(var)
                .with_context(|| format!("--password-env {var}: variable not set"))?,
        ),
        None => None,
    };
    let version = match a.optional("ntrip-version").unwrap_or("1") {
        "1" => NtripVersion::V1,
        "2" => NtripVersion::V2,
        v => bail!("--ntrip-version {v:?}: give 1 or 2"),
    };
    let include_users = a.switch("live-users");
    let output = match (a.optional("upload"), a.optional("serve")) {
        (Some(addr), None) => Output::Upload {
            addr: addr.to_string(),
            version,
            password: password.ok_or_else(|| anyhow!("--upload needs --password-env VAR"))?,
        },
        (None, Some(addr)) => {
            let listener = TcpListener::bind(addr).with_context(|| format!("--serve {addr}"))?;
            let local = listener.local_addr()?;
            let mounts: Vec<String> = live_mounts(layout, include_users)
                .into_iter()
                .map(|m| m.name)
                .collect();
            println!(
                "{}",
                serde_json::json!({ "serving": local.to_string(), "mounts": mounts })
            );
            Output::Serve { listener, password }
        }
        (Some(_), Some(_)) => bail!("give --upload or --serve, not both"),
        (None, None) => {
            for o in ["password-env", "ntrip-version", "speed"] {
                if a.optional(o).is_some() {
                    bail!("--{o} needs --upload HOST:PORT or --serve ADDR");
                }
            }
            if include_users {
                bail!("--live-users needs --upload HOST:PORT or --serve ADDR");
            }
            return Ok(None);
        }
    };
    let mut live = LiveOptions::new(output);
    live.include_users = include_users;
    if let Some(s) = a.optional("speed") {
        live.speed = s
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| anyhow!("--speed {s:?}: give a number ≥ 0"))?;
    }
    Ok(Some(live))
}
