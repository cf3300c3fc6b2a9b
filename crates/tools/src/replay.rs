//! `cnrtk replay`: recorded data (RINEX observation files or RTCM 3
//! recordings, with RINEX navigation files) played back as live reference
//! stations (DESIGN §4, issue #6 item 2).
//!
//! Every station of a scenario ([`crate::scenario`]) becomes one RTCM 3
//! stream: per epoch MSM7 or MSM4 for each system present (RTCM 10403.3
//! §3.5.12, the DF393 multiple-message bit set on all but the last message
//! of the epoch), 1006 (ARP and antenna height, DF025–DF028) and 1033
//! (antenna and receiver descriptors, DF030/DF228...) at the start and every
//! [`ReplayOptions::station_every`] epochs, and broadcast ephemerides (1019,
//! 1020, 1042, 1044–1046) at the start, whenever the ephemeris in use for an
//! observed satellite changes, and every [`ReplayOptions::ephemeris_every_s`]
//! seconds of data. Carrier phases keep the recorded value up to one whole
//! number of cycles per arc ([`PhaseAligner`]), chosen so the phase fits the
//! MSM phase-range window; lock times not recorded (RINEX) are counted from
//! the start of each arc.
//!
//! All stations run on one epoch clock: epoch `t` of every station is sent
//! before epoch `t + 1` of any, paced at the data rate × `speed` of the wall
//! clock (`speed = 0`: as fast as the receiver accepts, each connection's
//! TCP back-pressure holding the clock). With `looped` the data restart
//! shifted forward by their span rounded up to whole hours
//! ([`loop_shift_ms`]), observations and ephemerides alike (the Keplerian Ω₀
//! compensated for the shifted toe so orbits stay the same in ECEF), so time
//! never goes backwards; every arc restarts with lock time 0.
//!
//! Outputs: [`Output::Upload`] pushes each station to an NTRIP caster as a
//! source on the mountpoint named by its id (NTRIP 1 `SOURCE`, NTRIP 2
//! `POST` with a chunked body; RTCM 10410.1), reconnecting with exponential
//! backoff when the caster goes away and failing with the caster's answer
//! when it refuses the upload. [`Output::Serve`] is a tiny NTRIP 1/2 caster
//! serving each station as a mountpoint; it starts the clock when the first
//! rover connects, so nothing is lost before anyone listens.

use crate::rinex::nav::read_nav;
use crate::rinex::obs::read_obs;
use crate::rinex::RinexError;
use crate::scenario::{self, Scenario, ScenarioError, StationSource};
use cnrtk_gnss::constants::OMEGA_EARTH_RAD_S;
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::ephemeris::{Ephemeris, KeplerKind};
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SignalCode, System};
use cnrtk_proto::chunked::{encode_chunk, encode_last_chunk};
use cnrtk_proto::frame::encode_frame;
use cnrtk_proto::message::{DecodedItem, Message, RtcmDecoder, TimeReference};
use cnrtk_proto::msm::MsmKind;
use cnrtk_proto::msm_encode::{encode_msm, MsmEncodeOptions, PhaseAligner};
use cnrtk_proto::navmsg;
use cnrtk_proto::ntrip::{
    self, Credentials, NtripError, NtripVersion, Parsed, Reply, RequestKind, Role, ServerReply,
    SourceRequest,
};
use cnrtk_proto::station::{self, ReceiverAntenna, StationArp, StationMessage};
use cnrtk_proto::RtcmError;
use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::net::{Shutdown, TcpListener, TcpStream, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// Errors of a replay.
#[derive(Debug, Error)]
pub enum ReplayError {
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    #[error(transparent)]
    Rinex(#[from] RinexError),
    #[error("{file}: {source}")]
    RtcmFile {
        file: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("station {station}: no position (give position_ecef_m in the scenario)")]
    NoPosition { station: String },
    #[error("station {station}: no observation epochs in the window")]
    NoEpochs { station: String },
    #[error("station {station}: cannot encode {what}: {source}")]
    Encode {
        station: String,
        what: &'static str,
        #[source]
        source: RtcmError,
    },
    #[error("mount {mount}: the caster refused the upload: {answer}")]
    Refused { mount: String, answer: String },
    #[error("mount {mount}: {source}")]
    Ntrip {
        mount: String,
        #[source]
        source: NtripError,
    },
    #[error("cannot resolve caster address {addr:?}")]
    BadAddress { addr: String },
    #[error("{context}: {source}")]
    Io {
        context: String,
        #[source]
        source: std::io::Error,
    },
    #[error("a replay thread stopped unexpectedly")]
    ThreadPanicked,
}

/// How a replay runs.
#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// Data seconds per wall-clock second; 0 = as fast as the receiver accepts.
    pub speed: f64,
    /// MSM4 or MSM7.
    pub msm: MsmKind,
    /// Restart at the end, shifted forward by the data span.
    pub looped: bool,
    /// Stop after this many passes when looping (`None`: forever).
    pub max_passes: Option<u32>,
    /// 1006 and 1033 every this many epochs (and at the start).
    pub station_every: u32,
    /// All ephemerides in use again every this many data seconds.
    pub ephemeris_every_s: f64,
    /// Longest reconnect backoff.
    pub max_backoff: Duration,
}

impl Default for ReplayOptions {
    fn default() -> ReplayOptions {
        ReplayOptions {
            speed: 1.0,
            msm: MsmKind::Msm7,
            looped: false,
            max_passes: None,
            station_every: 10,
            ephemeris_every_s: 300.0,
            max_backoff: Duration::from_secs(30),
        }
    }
}

/// Where the streams go.
#[derive(Debug)]
pub enum Output {
    /// Upload every station to a caster at `addr` (`host:port`).
    Upload {
        addr: String,
        version: NtripVersion,
        password: String,
    },
    /// Serve every station as a mountpoint on `listener`; rovers must give
    /// `password` (any user name) when set.
    Serve {
        listener: TcpListener,
        password: Option<String>,
    },
}

/// One station ready to play.
#[derive(Debug, Clone)]
pub struct StationData {
    /// Station name and mountpoint.
    pub id: String,
    /// DF003.
    pub station_id: u16,
    /// Antenna reference point, ECEF metres (DF025–DF027).
    pub arp_ecef_m: [f64; 3],
    /// ARP height above the marker, metres (DF028).
    pub antenna_height_m: f64,
    pub antenna: String,
    pub receiver: String,
    /// Epochs inside the window, increasing time.
    pub epochs: Vec<ObsEpoch>,
    /// Nominal epoch interval, seconds.
    pub interval_s: f64,
}

/// Loads every station of a scenario and the ephemerides of its nav files
/// (plus those recorded in RTCM files).
pub fn load(scn: &Scenario) -> Result<(Vec<StationData>, EphemerisStore), ReplayError> {
    let mut store = EphemerisStore::with_limit(10_000);
    for n in &scn.nav {
        for e in read_nav(n)?.ephemerides {
            store.insert(e);
        }
    }
    let mut out = Vec::new();
    for s in &scn.stations {
        let mut st = match &s.source {
            StationSource::Rinex(path) => {
                let f = read_obs(path)?;
                let arp = s.position_ecef_m.or_else(|| f.header.antenna_pos_ecef_m());
                let Some(arp_ecef_m) = arp else {
                    return Err(ReplayError::NoPosition {
                        station: s.id.clone(),
                    });
                };
                StationData {
                    id: s.id.clone(),
                    station_id: s.station_id,
                    arp_ecef_m,
                    antenna_height_m: f.header.antenna_delta_hen_m[0],
                    antenna: f.header.antenna.clone(),
                    receiver: f.header.receiver.clone(),
                    epochs: f.epochs,
                    interval_s: f.header.interval_s.unwrap_or(0.0),
                }
            }
            StationSource::Rtcm(path) => load_rtcm(s, path, scn.start, &mut store)?,
        };
        st.epochs.retain(|e| scn.in_window(e.time));
        st.epochs
            .sort_by(|a, b| a.time.diff_s(b.time).total_cmp(&0.0));
        if st.epochs.is_empty() {
            return Err(ReplayError::NoEpochs { station: st.id });
        }
        if st.interval_s <= 0.0 {
            st.interval_s = median_interval_s(&st.epochs);
        }
        out.push(st);
    }
    Ok((out, store))
}

fn median_interval_s(epochs: &[ObsEpoch]) -> f64 {
    let mut d: Vec<f64> = epochs
        .windows(2)
        .map(|w| w[1].time.diff_s(w[0].time))
        .filter(|d| *d > 0.0)
        .collect();
    d.sort_by(f64::total_cmp);
    d.get(d.len() / 2).copied().unwrap_or(1.0)
}

fn load_rtcm(
    s: &scenario::Station,
    path: &PathBuf,
    start: Option<GpsTime>,
    store: &mut EphemerisStore,
) -> Result<StationData, ReplayError> {
    let bytes = std::fs::read(path).map_err(|source| ReplayError::RtcmFile {
        file: path.clone(),
        source,
    })?;
    let reference = match start {
        Some(t) => TimeReference::Known(t),
        None => TimeReference::Guess(GpsTime::new(2000, 0.0)),
    };
    let mut dec = RtcmDecoder::new(reference);
    dec.push(&bytes);
    let mut epochs = Vec::new();
    let mut arp = None;
    let (mut antenna, mut receiver) = (String::new(), String::new());
    let mut take = |item, epochs: &mut Vec<ObsEpoch>| match item {
        DecodedItem::Epoch(e) => epochs.push(e),
        DecodedItem::Message { message, .. } => match message {
            Message::Ephemeris(e) => {
                store.insert(e);
            }
            Message::Station(StationMessage::Arp(a)) => {
                arp.get_or_insert((a.pos_ecef_m, a.antenna_height_m.unwrap_or(0.0)));
            }
            Message::Station(StationMessage::ReceiverAntenna(r)) => {
                antenna = r.antenna;
                receiver = r.receiver;
            }
            Message::Station(StationMessage::Antenna(a)) if antenna.is_empty() => {
                antenna = a.descriptor;
            }
            _ => {}
        },
        DecodedItem::Error { .. } => {}
    };
    while let Some(item) = dec.next_item() {
        take(item, &mut epochs);
    }
    dec.flush();
    while let Some(item) = dec.next_item() {
        take(item, &mut epochs);
    }
    let (arp_ecef_m, antenna_height_m) = match (s.position_ecef_m, arp) {
        (Some(p), a) => (p, a.map_or(0.0, |a| a.1)),
        (None, Some(a)) => a,
        (None, None) => {
            return Err(ReplayError::NoPosition {
                station: s.id.clone(),
            })
        }
    };
    Ok(StationData {
        id: s.id.clone(),
        station_id: s.station_id,
        arp_ecef_m,
        antenna_height_m,
        antenna,
        receiver,
        epochs,
        interval_s: 0.0,
    })
}

/// Moves loaded stations' epochs and their ephemerides forward by `dt_s`
/// (whole weeks, for a caster that takes the week of a GPS-only stream from
/// its clock: times of week, orbits and clocks stay as recorded); returns
/// the moved ephemerides.
pub fn shift_recording(
    stations: &mut [StationData],
    store: &EphemerisStore,
    dt_s: f64,
) -> EphemerisStore {
    for s in stations {
        for e in &mut s.epochs {
            e.time = e.time.add_s(dt_s);
        }
    }
    let mut shifted = EphemerisStore::with_limit(10_000);
    for e in store.iter() {
        shifted.insert(shift_ephemeris(e, dt_s, 0));
    }
    shifted
}

/// An ephemeris moved forward by `dt_s` for pass `pass` of a looped replay:
/// toe/toc/tof shifted, Ω₀ compensated for the Earth rotation over the
/// change of the toe's seconds of week (so the orbit in ECEF is unchanged),
/// and, on odd passes, the issue of data moved by half its range (IODE and
/// the IODC low byte +128, Galileo IODnav +512, BeiDou AODE +16) — receivers
/// (RTKLIB among them) ignore an ephemeris whose issue of data they hold.
pub fn shift_ephemeris(eph: &Ephemeris, dt_s: f64, pass: u32) -> Ephemeris {
    match eph {
        Ephemeris::Kepler(k) => {
            let mut k = k.clone();
            if pass % 2 == 1 {
                let (half, modulo) = match k.kind {
                    KeplerKind::GpsLnav | KeplerKind::QzssLnav => (128, 256),
                    KeplerKind::GalileoInav | KeplerKind::GalileoFnav => (512, 1024),
                    KeplerKind::BeiDou => (16, 32),
                };
                k.iode = (k.iode + half) % modulo;
                if matches!(k.kind, KeplerKind::GpsLnav | KeplerKind::QzssLnav) {
                    k.iodc = (k.iodc & !0xff) | k.iode;
                }
            }
            let toe = k.toe.add_s(dt_s);
            k.omega0_rad += OMEGA_EARTH_RAD_S * (toe.tow_s() - k.toe.tow_s());
            k.toe = toe;
            k.toc = k.toc.add_s(dt_s);
            Ephemeris::Kepler(k)
        }
        Ephemeris::Glonass(g) => {
            let mut g = g.clone();
            g.toe = g.toe.add_s(dt_s);
            g.tof = g.tof.add_s(dt_s);
            Ephemeris::Glonass(g)
        }
    }
}

/// The bytes of one station epoch.
#[derive(Debug, Clone, Default)]
pub struct Packet {
    /// Ephemeris frames sent in this packet, by satellite (also in `bytes`).
    pub ephemerides: Vec<(Sat, Vec<u8>)>,
    /// Every frame of the epoch, in order: 1006, 1033, ephemerides, MSMs.
    pub bytes: Arc<Vec<u8>>,
}

/// Turns one station's epochs into RTCM frames.
#[derive(Debug)]
pub struct StationEncoder {
    station: String,
    station_id: u16,
    msm: MsmKind,
    max_gap_s: f64,
    station_frames: Vec<u8>,
    aligner: PhaseAligner,
    arcs: BTreeMap<(Sat, SignalCode), (GpsTime, GpsTime)>,
    epochs: u64,
    next_station_epoch: u64,
    sent_eph: BTreeMap<Sat, (GpsTime, u32)>,
    last_eph_all: Option<GpsTime>,
    /// Epochs or systems that could not be encoded.
    pub encode_errors: u64,
    /// The first such error.
    pub first_error: Option<ReplayError>,
}

impl StationEncoder {
    pub fn new(st: &StationData, msm: MsmKind) -> Result<StationEncoder, ReplayError> {
        let enc = |what, source| ReplayError::Encode {
            station: st.id.clone(),
            what,
            source,
        };
        let arp = StationMessage::Arp(StationArp {
            station_id: st.station_id,
            itrf_year: 0,
            gps: true,
            glonass: true,
            galileo: true,
            reference_station_virtual: false,
            pos_ecef_m: st.arp_ecef_m,
            single_receiver_oscillator: false,
            reserved: false,
            quarter_cycle: 0,
            antenna_height_m: Some(st.antenna_height_m.max(0.0)),
        });
        let mut station_frames = station::encode_frame_of(&arp).map_err(|e| enc("1006", e))?;
        let clip = |s: &str| {
            s.trim()
                .chars()
                .take(station::MAX_STRING_CHARS)
                .collect::<String>()
        };
        // RINEX "REC # / TYPE / VERS" holds the type in 20 columns, then the version.
        let (receiver, firmware) = match st.receiver.char_indices().nth(20) {
            Some((i, _)) => st.receiver.split_at(i),
            None => (st.receiver.as_str(), ""),
        };
        let ra = StationMessage::ReceiverAntenna(ReceiverAntenna {
            station_id: st.station_id,
            antenna: clip(&st.antenna),
            setup_id: 0,
            antenna_serial: String::new(),
            receiver: clip(receiver),
            firmware: clip(firmware),
            receiver_serial: String::new(),
        });
        station_frames.extend(station::encode_frame_of(&ra).map_err(|e| enc("1033", e))?);
        Ok(StationEncoder {
            station: st.id.clone(),
            station_id: st.station_id,
            msm,
            max_gap_s: (3.0 * st.interval_s).max(3.0),
            station_frames,
            aligner: PhaseAligner::new(),
            arcs: BTreeMap::new(),
            epochs: 0,
            next_station_epoch: 0,
            sent_eph: BTreeMap::new(),
            last_eph_all: None,
            encode_errors: 0,
            first_error: None,
        })
    }

    /// The 1006 and 1033 frames.
    pub fn station_frames(&self) -> &[u8] {
        &self.station_frames
    }

    fn note(&mut self, what: &'static str, source: RtcmError) {
        self.encode_errors += 1;
        if self.first_error.is_none() {
            self.first_error = Some(ReplayError::Encode {
                station: self.station.clone(),
                what,
                source,
            });
        }
    }

    /// Starts every arc anew (a looped replay jumps back in the data): the
    /// next epoch reports lock time 0 everywhere, which receivers read as a
    /// loss of lock.
    pub fn restart(&mut self) {
        self.aligner = PhaseAligner::new();
        self.arcs.clear();
        self.last_eph_all = None;
    }

    /// Encodes `epoch` (recorded time) as sent `shift_s` seconds later, in
    /// pass `pass` (0 = the data as recorded) of a looped replay.
    pub fn encode(
        &mut self,
        epoch: &ObsEpoch,
        store: &EphemerisStore,
        shift_s: f64,
        pass: u32,
        opts: &ReplayOptions,
    ) -> Packet {
        let t = epoch.time;
        let mut bytes = Vec::new();
        // 1006 + 1033 on the first epoch and every `station_every` epochs.
        if self.epochs == self.next_station_epoch {
            bytes.extend_from_slice(&self.station_frames);
            self.next_station_epoch += u64::from(opts.station_every.max(1));
        }
        self.epochs += 1;

        // Ephemerides of the observed satellites: new ones, and all periodically.
        let all = self
            .last_eph_all
            .is_none_or(|l| t.diff_s(l) >= opts.ephemeris_every_s || t.diff_s(l) < 0.0);
        if all {
            self.last_eph_all = Some(t);
        }
        let mut ephemerides = Vec::new();
        for s in &epoch.sats {
            let Some(eph) = store.select(s.sat, t) else {
                continue;
            };
            let issue = (eph.toe(), eph.iode());
            if !all && self.sent_eph.get(&s.sat) == Some(&issue) {
                continue;
            }
            let shifted;
            let e = if shift_s != 0.0 {
                shifted = shift_ephemeris(eph, shift_s, pass);
                &shifted
            } else {
                eph
            };
            match navmsg::encode(e).and_then(|p| encode_frame(&p)) {
                Ok(f) => {
                    self.sent_eph.insert(s.sat, issue);
                    bytes.extend_from_slice(&f);
                    ephemerides.push((s.sat, f));
                }
                Err(err) => self.note("an ephemeris", err),
            }
        }

        // Observations: phases aligned per arc, lock times per arc.
        let mut aligned = self.aligner.align(epoch, self.max_gap_s);
        for s in &mut aligned.sats {
            for o in &mut s.signals {
                if o.phase_cycles.is_none() {
                    continue;
                }
                let key = (s.sat, o.code);
                let start = match self.arcs.get(&key) {
                    Some(&(start, last)) if !o.loss_of_lock && t.diff_s(last) <= self.max_gap_s => {
                        start
                    }
                    _ => t,
                };
                self.arcs.insert(key, (start, t));
                if o.lock_s.is_none() {
                    o.lock_s = Some(t.diff_s(start).max(0.0));
                }
            }
        }
        aligned.time = t.add_s(shift_s);
        aligned.station_id = self.station_id;
        let systems: BTreeSet<System> = aligned.sats.iter().map(|s| s.sat.system).collect();
        let n = systems.len();
        for (i, system) in systems.into_iter().enumerate() {
            let mo = MsmEncodeOptions {
                more_systems_follow: i + 1 < n,
                skip_unsupported_signals: true,
                ..MsmEncodeOptions::default()
            };
            match encode_msm(&aligned, system, self.msm, self.station_id, &mo) {
                Ok(frames) => frames.iter().for_each(|f| bytes.extend_from_slice(f)),
                Err(err) => self.note("an MSM", err),
            }
        }
        Packet {
            ephemerides,
            bytes: Arc::new(bytes),
        }
    }
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ReplayStats {
    pub stations: usize,
    /// Station epochs encoded.
    pub epochs: u64,
    /// Bytes produced (over all stations, once each).
    pub bytes: u64,
    pub passes: u32,
    /// Station epochs not delivered (receiver not keeping up, or disconnected).
    pub dropped: u64,
    pub encode_errors: u64,
}

/// Plays `stations` to `output` (see the module notes). Returns when the data
/// end (never with `looped` unless `max_passes`), or at the first fatal error.
pub fn replay(
    stations: &[StationData],
    store: &EphemerisStore,
    output: Output,
    opts: &ReplayOptions,
) -> Result<ReplayStats, ReplayError> {
    let mut encoders = stations
        .iter()
        .map(|s| StationEncoder::new(s, opts.msm))
        .collect::<Result<Vec<_>, _>>()?;
    let mut sink = match output {
        Output::Upload {
            addr,
            version,
            password,
        } => Sink::upload(
            &addr,
            version,
            &password,
            &mount_specs(stations, &encoders),
            opts.max_backoff,
        )?,
        Output::Serve { listener, password } => {
            Sink::serve(listener, password, &mount_specs(stations, &encoders))?
        }
    };
    let result = play(stations, store, &mut encoders, &mut sink, opts);
    let finish = sink.finish();
    let mut stats = result?;
    finish?;
    stats.encode_errors = encoders.iter().map(|e| e.encode_errors).sum();
    for e in &mut encoders {
        if let Some(err) = e.first_error.take() {
            eprintln!(
                "cnrtk replay: {} epochs or messages not encoded, first: {err}",
                e.encode_errors
            );
        }
    }
    Ok(stats)
}

/// The shift between passes of a looped replay: the data span rounded up to
/// a whole multiple of both the epoch interval and one hour, so that every
/// shifted ephemeris time stays representable (GPS/QZSS toe 16 s, Galileo
/// 60 s, BeiDou 8 s, GLONASS tb 15 min) and epochs stay on their grid.
pub fn loop_shift_ms(span_ms: i64, interval_ms: i64) -> i64 {
    fn gcd(a: i64, b: i64) -> i64 {
        if b == 0 {
            a
        } else {
            gcd(b, a % b)
        }
    }
    let hour = 3_600_000;
    let i = interval_ms.max(1);
    let step = i / gcd(i, hour) * hour;
    let span = span_ms.max(1);
    (span + step - 1) / step * step
}

fn ms_of(t: GpsTime) -> i64 {
    (t.diff_s(GpsTime::new(0, 0.0)) * 1000.0).round() as i64
}

fn play(
    stations: &[StationData],
    store: &EphemerisStore,
    encoders: &mut [StationEncoder],
    sink: &mut Sink,
    opts: &ReplayOptions,
) -> Result<ReplayStats, ReplayError> {
    let mut stats = ReplayStats {
        stations: stations.len(),
        ..ReplayStats::default()
    };
    let times: BTreeSet<i64> = stations
        .iter()
        .flat_map(|s| s.epochs.iter().map(|e| ms_of(e.time)))
        .collect();
    let (Some(&first), Some(&last)) = (times.first(), times.last()) else {
        return Ok(stats);
    };
    let interval_ms = stations
        .iter()
        .map(|s| (s.interval_s * 1000.0).round() as i64)
        .filter(|i| *i > 0)
        .min()
        .unwrap_or(1000);
    let span_ms = loop_shift_ms(last - first + interval_ms, interval_ms);
    sink.wait_for_start()?;
    let wall0 = Instant::now();
    let mut pass = 0u32;
    loop {
        let shift_ms = span_ms * i64::from(pass);
        let shift_s = shift_ms as f64 / 1000.0;
        let mut next = vec![0usize; stations.len()];
        if pass > 0 {
            encoders.iter_mut().for_each(StationEncoder::restart);
        }
        for &t in &times {
            if opts.speed > 0.0 {
                let due =
                    Duration::from_secs_f64(((t - first + shift_ms) as f64 / 1000.0) / opts.speed);
                if let Some(wait) = due.checked_sub(wall0.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            for (i, st) in stations.iter().enumerate() {
                let Some(e) = st.epochs.get(next[i]) else {
                    continue;
                };
                if ms_of(e.time) != t {
                    continue;
                }
                next[i] += 1;
                let packet = encoders[i].encode(e, store, shift_s, pass, opts);
                stats.epochs += 1;
                stats.bytes += packet.bytes.len() as u64;
                if !sink.send(i, packet, opts.speed == 0.0)? {
                    stats.dropped += 1;
                }
            }
        }
        pass += 1;
        stats.passes = pass;
        if !opts.looped || opts.max_passes.is_some_and(|m| pass >= m) {
            return Ok(stats);
        }
    }
}

fn mount_specs(stations: &[StationData], encoders: &[StationEncoder]) -> Vec<MountSpec> {
    stations
        .iter()
        .zip(encoders)
        .map(|(s, e)| MountSpec {
            name: s.id.clone(),
            pos_ecef_m: s.arp_ecef_m,
            station_frames: e.station_frames().to_vec(),
        })
        .collect()
}

/// One outgoing stream of a [`LiveSink`].
#[derive(Debug, Clone, PartialEq)]
pub struct MountSpec {
    /// Mountpoint (and upload user name).
    pub name: String,
    /// Position for the sourcetable, ECEF metres.
    pub pos_ecef_m: [f64; 3],
    /// Frames every new connection starts with (e.g. 1006 + 1033), before
    /// the latest ephemerides seen in [`Packet::ephemerides`].
    pub station_frames: Vec<u8>,
}

/// The upload and serve machinery of the replay, for any per-station frame
/// source (`cnrtk sim` live output): stream `i` of the mounts given to
/// [`LiveSink::open`] is fed by [`LiveSink::send`]`(i, ..)`; the caller
/// paces the epochs.
pub struct LiveSink(Sink);

impl std::fmt::Debug for LiveSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match &self.0 {
            Sink::Upload { .. } => "upload",
            Sink::Serve(..) => "serve",
        };
        f.debug_tuple("LiveSink").field(&kind).finish()
    }
}

impl LiveSink {
    /// Starts the uploaders (one thread and connection per mount) or the
    /// built-in caster on `output`'s listener.
    pub fn open(
        output: Output,
        mounts: &[MountSpec],
        max_backoff: Duration,
    ) -> Result<LiveSink, ReplayError> {
        Ok(LiveSink(match output {
            Output::Upload {
                addr,
                version,
                password,
            } => Sink::upload(&addr, version, &password, mounts, max_backoff)?,
            Output::Serve { listener, password } => Sink::serve(listener, password, mounts)?,
        }))
    }

    /// Blocks until the first rover is connected (serve), at once (upload).
    pub fn wait_for_start(&mut self) -> Result<(), ReplayError> {
        self.0.wait_for_start()
    }

    /// Hands one epoch's bytes to stream `i`; `block` waits for a slow
    /// receiver instead of dropping (`Ok(false)`: dropped). A failed
    /// uploader (refused, bad address) is returned as its error.
    pub fn send(&mut self, i: usize, packet: Packet, block: bool) -> Result<bool, ReplayError> {
        self.0.send(i, packet, block)
    }

    /// Ends every stream (uploads flushed and closed, rovers disconnected)
    /// and waits for the threads.
    pub fn finish(mut self) -> Result<(), ReplayError> {
        self.0.finish()
    }
}

/// The uploaders or the built-in caster.
enum Sink {
    Upload {
        senders: Vec<Option<SyncSender<Packet>>>,
        threads: Vec<Option<JoinHandle<Result<(), ReplayError>>>>,
    },
    Serve(Arc<Hub>, Option<JoinHandle<()>>),
}

impl Sink {
    fn upload(
        addr: &str,
        version: NtripVersion,
        password: &str,
        mounts: &[MountSpec],
        max_backoff: Duration,
    ) -> Result<Sink, ReplayError> {
        if addr
            .to_socket_addrs()
            .map_or(true, |mut a| a.next().is_none())
        {
            return Err(ReplayError::BadAddress {
                addr: addr.to_string(),
            });
        }
        let mut senders = Vec::new();
        let mut threads = Vec::new();
        for m in mounts {
            let (tx, rx) = mpsc::sync_channel::<Packet>(64);
            let up = Uploader {
                addr: addr.to_string(),
                mount: m.name.clone(),
                version,
                credentials: Credentials::new(&m.name, password),
                station_frames: m.station_frames.clone(),
                max_backoff,
            };
            let handle = std::thread::Builder::new()
                .name(format!("upload {}", m.name))
                .spawn(move || up.run(rx))
                .map_err(|source| ReplayError::Io {
                    context: "cannot start an upload thread".into(),
                    source,
                })?;
            senders.push(Some(tx));
            threads.push(Some(handle));
        }
        Ok(Sink::Upload { senders, threads })
    }

    fn serve(
        listener: TcpListener,
        password: Option<String>,
        mounts: &[MountSpec],
    ) -> Result<Sink, ReplayError> {
        let (started_tx, started_rx) = mpsc::sync_channel(1);
        let hub = Arc::new(Hub {
            mounts: Mutex::new(
                mounts
                    .iter()
                    .map(|m| MountState {
                        name: m.name.clone(),
                        pos_ecef_m: m.pos_ecef_m,
                        station_frames: m.station_frames.clone(),
                        ephemerides: BTreeMap::new(),
                        clients: Vec::new(),
                    })
                    .collect(),
            ),
            password,
            started: Mutex::new((Some(started_tx), Some(started_rx))),
            closing: AtomicBool::new(false),
            handlers: Mutex::new(Vec::new()),
            local: listener.local_addr().map_err(|source| ReplayError::Io {
                context: "listener address".into(),
                source,
            })?,
            next_client: std::sync::atomic::AtomicU64::new(0),
        });
        let h = Arc::clone(&hub);
        let acceptor = std::thread::Builder::new()
            .name("serve accept".into())
            .spawn(move || h.accept(listener))
            .map_err(|source| ReplayError::Io {
                context: "cannot start the accept thread".into(),
                source,
            })?;
        Ok(Sink::Serve(hub, Some(acceptor)))
    }

    fn wait_for_start(&mut self) -> Result<(), ReplayError> {
        if let Sink::Serve(hub, _) = self {
            let rx = hub
                .started
                .lock()
                .map_err(|_| ReplayError::ThreadPanicked)?
                .1
                .take();
            if let Some(rx) = rx {
                // Blocks until the first rover is accepted.
                let _ = rx.recv();
            }
        }
        Ok(())
    }

    /// Hands a packet to station `i`; `Ok(false)` when it was dropped.
    fn send(&mut self, i: usize, packet: Packet, block: bool) -> Result<bool, ReplayError> {
        match self {
            Sink::Upload { senders, threads } => {
                let Some(tx) = senders.get(i).and_then(Option::as_ref) else {
                    return Ok(false);
                };
                let gone = if block {
                    tx.send(packet).is_err()
                } else {
                    match tx.try_send(packet) {
                        Ok(()) => false,
                        Err(TrySendError::Full(_)) => return Ok(false),
                        Err(TrySendError::Disconnected(_)) => true,
                    }
                };
                if gone {
                    // The uploader ended: that is always an error.
                    senders[i] = None;
                    let res = threads[i].take().map(|h| h.join());
                    return match res {
                        Some(Ok(Err(e))) => Err(e),
                        _ => Err(ReplayError::ThreadPanicked),
                    };
                }
                Ok(true)
            }
            Sink::Serve(hub, _) => hub.publish(i, packet, block),
        }
    }

    fn finish(&mut self) -> Result<(), ReplayError> {
        match self {
            Sink::Upload { senders, threads } => {
                senders.clear();
                let mut first = Ok(());
                for h in threads.iter_mut().filter_map(Option::take) {
                    let r = h.join().unwrap_or(Err(ReplayError::ThreadPanicked));
                    if first.is_ok() {
                        first = r;
                    }
                }
                first
            }
            Sink::Serve(hub, acceptor) => {
                hub.close();
                if let Some(a) = acceptor.take() {
                    let _ = a.join();
                }
                let handlers = std::mem::take(
                    &mut *hub
                        .handlers
                        .lock()
                        .map_err(|_| ReplayError::ThreadPanicked)?,
                );
                for h in handlers {
                    let _ = h.join();
                }
                Ok(())
            }
        }
    }
}

/// Writes RTCM bytes as a raw (v1) or chunked (v2) body.
fn write_body(s: &mut TcpStream, chunked: bool, data: &[u8]) -> std::io::Result<()> {
    if data.is_empty() {
        return Ok(());
    }
    if chunked {
        let mut out = Vec::with_capacity(data.len() + 16);
        encode_chunk(data, &mut out);
        s.write_all(&out)
    } else {
        s.write_all(data)
    }
}

/// One station's upload connection.
struct Uploader {
    addr: String,
    mount: String,
    version: NtripVersion,
    credentials: Credentials,
    station_frames: Vec<u8>,
    max_backoff: Duration,
}

/// Why a connection ended.
enum Ended {
    /// No more data: done.
    Finished,
    /// The caster went away; try again.
    Lost(String),
}

impl Uploader {
    fn run(self, rx: Receiver<Packet>) -> Result<(), ReplayError> {
        let mut ephemerides: BTreeMap<Sat, Vec<u8>> = BTreeMap::new();
        let mut backoff = Duration::from_millis(500);
        loop {
            match self.connect() {
                Ok(stream) => {
                    backoff = Duration::from_millis(500);
                    match self.stream(stream, &rx, &mut ephemerides) {
                        Ended::Finished => return Ok(()),
                        Ended::Lost(why) => {
                            eprintln!(
                                "cnrtk replay: mount {}: caster lost ({why}), reconnecting",
                                self.mount
                            )
                        }
                    }
                }
                Err(Attempt::Fatal(e)) => return Err(e),
                Err(Attempt::Retry(why)) => {
                    eprintln!(
                        "cnrtk replay: mount {}: cannot upload to {} ({why}), retrying in {:.1} s",
                        self.mount,
                        self.addr,
                        backoff.as_secs_f64()
                    );
                }
            }
            // Back off, keeping only the newest ephemerides of what arrives meanwhile.
            let until = Instant::now() + backoff;
            loop {
                let left = until.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                match rx.recv_timeout(left) {
                    Ok(p) => {
                        for (sat, f) in &p.ephemerides {
                            ephemerides.insert(*sat, f.clone());
                        }
                    }
                    Err(mpsc::RecvTimeoutError::Timeout) => break,
                    Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
                }
            }
            backoff = (backoff * 2).min(self.max_backoff);
        }
    }

    fn connect(&self) -> Result<TcpStream, Attempt> {
        let addrs: Vec<_> = self
            .addr
            .to_socket_addrs()
            .map_err(|e| Attempt::Retry(e.to_string()))?
            .collect();
        let mut last = String::from("no address");
        let mut stream = None;
        for a in addrs {
            match TcpStream::connect_timeout(&a, Duration::from_secs(10)) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = e.to_string(),
            }
        }
        let mut s = stream.ok_or(Attempt::Retry(last))?;
        let _ = s.set_nodelay(true);
        let mut head = Vec::new();
        ntrip::write_source(
            &mut head,
            &SourceRequest {
                version: self.version,
                host: &self.addr,
                mount: &self.mount,
                credentials: &self.credentials,
                ntrip_str: None,
                agent: ntrip::AGENT,
            },
        )
        .map_err(|source| {
            Attempt::Fatal(ReplayError::Ntrip {
                mount: self.mount.clone(),
                source,
            })
        })?;
        s.write_all(&head)
            .map_err(|e| Attempt::Retry(e.to_string()))?;
        let _ = s.set_read_timeout(Some(Duration::from_secs(10)));
        let mut buf = Vec::new();
        let mut chunk = [0u8; 1024];
        loop {
            let n = match s.read(&mut chunk) {
                Ok(n) => n,
                Err(e) => return Err(Attempt::Retry(format!("no answer: {e}"))),
            };
            if n == 0 {
                if buf.is_empty() {
                    return Err(Attempt::Retry("closed without an answer".into()));
                }
                return Err(Attempt::Fatal(self.refused(&buf, None)));
            }
            buf.extend_from_slice(&chunk[..n]);
            match ntrip::parse_source_response(&buf) {
                Ok(Parsed::Complete {
                    value: ServerReply::SourceAccepted { .. },
                    ..
                }) => break,
                Ok(Parsed::Complete { .. }) => {
                    return Err(Attempt::Fatal(self.refused(&buf, None)))
                }
                Ok(Parsed::Incomplete) if buf.len() < ntrip::MAX_HEAD_BYTES => {}
                Ok(Parsed::Incomplete) => return Err(Attempt::Fatal(self.refused(&buf, None))),
                Err(e) => return Err(Attempt::Fatal(self.refused(&buf, Some(e)))),
            }
        }
        let _ = s.set_read_timeout(None);
        let _ = s.set_write_timeout(Some(Duration::from_secs(30)));
        Ok(s)
    }

    fn refused(&self, answer: &[u8], err: Option<NtripError>) -> ReplayError {
        let text = String::from_utf8_lossy(answer);
        let first = text.lines().next().unwrap_or("").trim().to_string();
        let answer = match err {
            Some(e) => format!("{first:?} ({e})"),
            None => format!("{first:?}"),
        };
        ReplayError::Refused {
            mount: self.mount.clone(),
            answer,
        }
    }

    fn stream(
        &self,
        mut s: TcpStream,
        rx: &Receiver<Packet>,
        ephemerides: &mut BTreeMap<Sat, Vec<u8>>,
    ) -> Ended {
        let chunked = self.version == NtripVersion::V2;
        let mut start = self.station_frames.clone();
        ephemerides
            .values()
            .for_each(|f| start.extend_from_slice(f));
        if let Err(e) = write_body(&mut s, chunked, &start) {
            return Ended::Lost(e.to_string());
        }
        // Closing by the caster shows up as a failed write; a reader thread
        // is not needed.
        loop {
            let p = match rx.recv() {
                Ok(p) => p,
                Err(_) => {
                    if chunked {
                        let mut end = Vec::new();
                        encode_last_chunk(&mut end);
                        let _ = s.write_all(&end);
                    }
                    let _ = s.flush();
                    let _ = s.shutdown(Shutdown::Write);
                    // Let the caster read everything before the socket closes.
                    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
                    let mut sink = [0u8; 256];
                    while matches!(s.read(&mut sink), Ok(n) if n > 0) {}
                    return Ended::Finished;
                }
            };
            for (sat, f) in &p.ephemerides {
                ephemerides.insert(*sat, f.clone());
            }
            if let Err(e) = write_body(&mut s, chunked, &p.bytes) {
                return Ended::Lost(e.to_string());
            }
        }
    }
}

enum Attempt {
    Retry(String),
    Fatal(ReplayError),
}

/// One mountpoint of the built-in caster.
struct MountState {
    name: String,
    pos_ecef_m: [f64; 3],
    station_frames: Vec<u8>,
    ephemerides: BTreeMap<Sat, Vec<u8>>,
    clients: Vec<(u64, SyncSender<Arc<Vec<u8>>>)>,
}

/// The built-in caster's shared state.
struct Hub {
    mounts: Mutex<Vec<MountState>>,
    password: Option<String>,
    #[allow(clippy::type_complexity)]
    started: Mutex<(Option<SyncSender<()>>, Option<Receiver<()>>)>,
    closing: AtomicBool,
    handlers: Mutex<Vec<JoinHandle<()>>>,
    local: std::net::SocketAddr,
    next_client: std::sync::atomic::AtomicU64,
}

impl Hub {
    fn accept(self: Arc<Hub>, listener: TcpListener) {
        for conn in listener.incoming() {
            if self.closing.load(Ordering::SeqCst) {
                return;
            }
            let Ok(conn) = conn else {
                continue;
            };
            let hub = Arc::clone(&self);
            if let Ok(h) = std::thread::Builder::new()
                .name("serve rover".into())
                .spawn(move || hub.serve_client(conn))
            {
                if let Ok(mut hs) = self.handlers.lock() {
                    hs.retain(|h| !h.is_finished());
                    hs.push(h);
                }
            }
        }
    }

    fn close(&self) {
        self.closing.store(true, Ordering::SeqCst);
        if let Ok(mut m) = self.mounts.lock() {
            for mount in m.iter_mut() {
                mount.clients.clear();
            }
        }
        // Wake the accept loop.
        let _ = TcpStream::connect_timeout(&self.local, Duration::from_secs(1));
    }

    fn sourcetable(&self) -> String {
        let mut body = String::new();
        if let Ok(m) = self.mounts.lock() {
            for mount in m.iter() {
                let g = cnrtk_gnss::coord::ecef_to_geodetic(mount.pos_ecef_m);
                let auth = if self.password.is_some() { "B" } else { "N" };
                body.push_str(&format!(
                    "STR;{0};{0};RTCM 3.3;;2;GPS+GLO+GAL+BDS+QZS;cnrtk;;{1:.2};{2:.2};0;0;cnrtk replay;none;{auth};N;0;\r\n",
                    mount.name,
                    g.lat_rad.to_degrees(),
                    g.lon_rad.to_degrees()
                ));
            }
        }
        body.push_str(cnrtk_proto::sourcetable::END);
        body.push_str("\r\n");
        body
    }

    fn serve_client(&self, mut conn: TcpStream) {
        let _ = conn.set_read_timeout(Some(Duration::from_secs(10)));
        let mut buf = Vec::new();
        let mut chunk = [0u8; 1024];
        let req = loop {
            match conn.read(&mut chunk) {
                Ok(0) | Err(_) => return,
                Ok(n) => buf.extend_from_slice(&chunk[..n]),
            }
            match ntrip::parse_request(&buf) {
                Ok(Parsed::Complete { value, .. }) => break value,
                Ok(Parsed::Incomplete) => continue,
                Err(_) => {
                    let mut out = Vec::new();
                    ntrip::write_reply(&mut out, NtripVersion::V1, Role::Rover, &Reply::BadRequest);
                    let _ = conn.write_all(&out);
                    return;
                }
            }
        };
        let mut out = Vec::new();
        let reply =
            |out: &mut Vec<u8>, role, r: &Reply<'_>| ntrip::write_reply(out, req.version, role, r);
        let mount = match &req.kind {
            RequestKind::Sourcetable => {
                let body = self.sourcetable();
                reply(&mut out, Role::Rover, &Reply::Sourcetable { body: &body });
                let _ = conn.write_all(&out);
                return;
            }
            RequestKind::Source { .. } => {
                reply(&mut out, Role::Source, &Reply::BadRequest);
                let _ = conn.write_all(&out);
                return;
            }
            RequestKind::Stream { mount } => mount.clone(),
        };
        if let Some(pw) = &self.password {
            if req.credentials.as_ref().is_none_or(|c| &c.password != pw) {
                reply(
                    &mut out,
                    Role::Rover,
                    &Reply::Unauthorized {
                        realm: "cnrtk replay",
                    },
                );
                let _ = conn.write_all(&out);
                return;
            }
        }
        let (tx, rx) = mpsc::sync_channel::<Arc<Vec<u8>>>(256);
        let start = {
            let Ok(mut mounts) = self.mounts.lock() else {
                return;
            };
            let Some(m) = mounts.iter_mut().find(|m| m.name == mount) else {
                drop(mounts);
                reply(&mut out, Role::Rover, &Reply::NotFound);
                let _ = conn.write_all(&out);
                return;
            };
            if self.closing.load(Ordering::SeqCst) {
                return;
            }
            m.clients
                .push((self.next_client.fetch_add(1, Ordering::SeqCst), tx));
            let mut start = m.station_frames.clone();
            m.ephemerides
                .values()
                .for_each(|f| start.extend_from_slice(f));
            start
        };
        reply(&mut out, Role::Rover, &Reply::Stream);
        let chunked = req.version == NtripVersion::V2;
        let _ = conn.set_write_timeout(Some(Duration::from_secs(30)));
        if conn.write_all(&out).is_err() || write_body(&mut conn, chunked, &start).is_err() {
            return;
        }
        if let Ok(mut s) = self.started.lock() {
            if let Some(tx) = s.0.take() {
                let _ = tx.try_send(());
            }
        }
        // A rover may send GGA lines; they are read and ignored so its
        // socket buffer never fills.
        if let Ok(mut reader) = conn.try_clone() {
            let _ = reader.set_read_timeout(None);
            std::thread::spawn(move || {
                let mut b = [0u8; 512];
                while matches!(reader.read(&mut b), Ok(n) if n > 0) {}
            });
        }
        loop {
            let data = match rx.try_recv() {
                Ok(d) => d,
                Err(TryRecvError::Empty) => match rx.recv() {
                    Ok(d) => d,
                    Err(_) => break,
                },
                Err(TryRecvError::Disconnected) => break,
            };
            if write_body(&mut conn, chunked, &data).is_err() {
                return;
            }
        }
        if chunked {
            let mut end = Vec::new();
            encode_last_chunk(&mut end);
            let _ = conn.write_all(&end);
        }
        let _ = conn.flush();
        let _ = conn.shutdown(Shutdown::Both);
    }

    fn publish(&self, i: usize, packet: Packet, block: bool) -> Result<bool, ReplayError> {
        let clients = {
            let mut mounts = self
                .mounts
                .lock()
                .map_err(|_| ReplayError::ThreadPanicked)?;
            let Some(m) = mounts.get_mut(i) else {
                return Ok(false);
            };
            for (sat, f) in packet.ephemerides {
                m.ephemerides.insert(sat, f);
            }
            m.clients.clone()
        };
        let mut delivered = !clients.is_empty();
        let mut dead = Vec::new();
        for (id, c) in &clients {
            let ok = if block {
                c.send(Arc::clone(&packet.bytes)).is_ok()
            } else {
                match c.try_send(Arc::clone(&packet.bytes)) {
                    Ok(()) => true,
                    Err(TrySendError::Full(_)) => {
                        delivered = false;
                        true
                    }
                    Err(TrySendError::Disconnected(_)) => false,
                }
            };
            if !ok {
                delivered = false;
                dead.push(*id);
            }
        }
        if !dead.is_empty() {
            let mut mounts = self
                .mounts
                .lock()
                .map_err(|_| ReplayError::ThreadPanicked)?;
            if let Some(m) = mounts.get_mut(i) {
                m.clients.retain(|(id, _)| !dead.contains(id));
            }
        }
        Ok(delivered)
    }
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &[
    "scenario",
    "upload",
    "serve",
    "password-env",
    "speed",
    "ntrip-version",
    "format",
    "passes",
];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &["loop"];

/// `cnrtk replay --scenario FILE (--upload HOST:PORT | --serve ADDR)
/// [--password-env VAR] [--speed X] [--ntrip-version 1|2] [--loop]
/// [--format msm7|msm4]`.
pub fn run(args: &[String]) -> anyhow::Result<()> {
    use anyhow::{anyhow, bail, Context};
    let a = crate::args::Args::parse(args, OPTIONS, SWITCHES)?;
    let scn = scenario::load(std::path::Path::new(a.required("scenario")?))?;
    let mut opts = ReplayOptions {
        looped: a.switch("loop"),
        ..ReplayOptions::default()
    };
    if let Some(s) = a.optional("speed") {
        opts.speed = s
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| anyhow!("--speed {s:?}: give a number ≥ 0"))?;
    }
    if let Some(p) = a.optional("passes") {
        opts.max_passes = Some(
            p.parse()
                .map_err(|_| anyhow!("--passes {p:?}: give a whole number"))?,
        );
    }
    opts.msm = match a.optional("format").unwrap_or("msm7") {
        "msm7" => MsmKind::Msm7,
        "msm4" => MsmKind::Msm4,
        f => bail!("--format {f:?}: give msm7 or msm4"),
    };
    let version = match a.optional("ntrip-version").unwrap_or("1") {
        "1" => NtripVersion::V1,
        "2" => NtripVersion::V2,
        v => bail!("--ntrip-version {v:?}: give 1 or 2"),
    };
    let password = match a.optional("password-env") {
        Some(var) => Some(
            std::env::var(var)
                .with_context(|| format!("--password-env {var}: variable not set"))?,
        ),
        None => None,
    };
    let (stations, store) = load(&scn)?;
    let output = match (a.optional("upload"), a.optional("serve")) {
        (Some(addr), None) => Output::Upload {
            addr: addr.to_string(),
            version,
            password: password.ok_or_else(|| anyhow!("--upload needs --password-env VAR"))?,
        },
        (None, Some(addr)) => {
            let listener = TcpListener::bind(addr).with_context(|| format!("--serve {addr}"))?;
            let local = listener.local_addr()?;
            let mounts: Vec<_> = scn.stations.iter().map(|s| s.id.clone()).collect();
            println!(
                "{}",
                serde_json::json!({ "serving": local.to_string(), "mounts": mounts })
            );
            Output::Serve { listener, password }
        }
        (Some(_), Some(_)) => bail!("give --upload or --serve, not both"),
        (None, None) => bail!("missing --upload HOST:PORT (or --serve ADDR)"),
    };
    let stats = replay(&stations, &store, output, &opts)?;
    println!(
        "{}",
        serde_json::json!({
            "stations": stats.stations,
            "epochs": stats.epochs,
            "bytes": stats.bytes,
            "passes": stats.passes,
            "dropped": stats.dropped,
            "encode_errors": stats.encode_errors,
        })
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::data_file;

    #[test]
    fn loop_shift_is_the_span_rounded_up_to_hours_and_epochs() {
        assert_eq!(loop_shift_ms(1_800_000, 30_000), 3_600_000);
        assert_eq!(loop_shift_ms(86_400_000, 30_000), 86_400_000);
        assert_eq!(loop_shift_ms(3_600_001, 1_000), 7_200_000);
        // 7 s epochs: a multiple of both 7 s and one hour.
        assert_eq!(loop_shift_ms(1_000, 7_000), 25_200_000);
    }

    #[test]
    fn shifted_ephemerides_give_the_same_orbit_and_clock() {
        let nav = read_nav(&data_file("rinex/catnet_2010-03-18/brdc0770.10n.gz")).expect("nav");
        let mut n = 0;
        for eph in nav.ephemerides.iter().step_by(7) {
            for dt in [3600.0, 86_400.0, 5.0 * 86_400.0] {
                let t = eph.toe().add_s(1234.0);
                let a = eph.state(t);
                let b = shift_ephemeris(eph, dt, 1).state(t.add_s(dt));
                for k in 0..3 {
                    assert!(
                        (a.pos_ecef_m[k] - b.pos_ecef_m[k]).abs() < 1e-3,
                        "{:?}",
                        eph.sat()
                    );
                }
                assert!((a.clock_bias_s - b.clock_bias_s).abs() < 1e-15);
                let (Ephemeris::Kepler(k0), Ephemeris::Kepler(k1), Ephemeris::Kepler(k2)) = (
                    eph,
                    shift_ephemeris(eph, dt, 1),
                    shift_ephemeris(eph, dt, 2),
                ) else {
                    panic!("GPS")
                };
                assert_eq!(k1.iode, (k0.iode + 128) % 256);
                assert_eq!(k1.iodc & 0xff, k1.iode);
                assert_eq!((k2.iode, k2.iodc), (k0.iode, k0.iodc));
                n += 1;
            }
        }
        assert!(n > 100);
        // Without the Ω₀ compensation the orbit would turn with the Earth.
        let eph = &nav.ephemerides[0];
        let Ephemeris::Kepler(k) = eph else {
            panic!("GPS")
        };
        let mut raw = k.clone();
        raw.toe = raw.toe.add_s(3600.0);
        raw.toc = raw.toc.add_s(3600.0);
        let t = eph.toe();
        let a = eph.state(t);
        let b = Ephemeris::Kepler(raw).state(t.add_s(3600.0));
        assert!((a.pos_ecef_m[0] - b.pos_ecef_m[0]).abs() > 1000.0);
    }
}
