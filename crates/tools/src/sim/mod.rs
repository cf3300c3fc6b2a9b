//! `cnrtk sim`: synthetic reference stations, static users and vehicles with
//! known truth (DESIGN §4, issue #6 item 1).
//!
//! Satellites are the GPS, Galileo and BeiDou satellites of a real
//! broadcast navigation file (default: CatNet `brdc0770.10n.gz`, 2010-03-18,
//! GPS only; for all three systems the mixed RINEX 3.04 file of the Hong Kong
//! CORS HKSC, [`MULTI_GNSS_NAV`], with ephemerides of all three systems from
//! about 01:00 to 06:00 GPST on 2021-06-10, [`MULTI_GNSS_START`]). Which
//! systems are simulated is [`SimOptions::systems`] (`--systems G,E,C`);
//! by default every system of [`SIM_SYSTEMS`] with a healthy ephemeris at
//! the start, so the CatNet default stays GPS only. The simulated signals
//! ([`signals_of`]) are GPS L1 C/A `1C` and L2 P(Y) `2W`, Galileo E1 `1C`
//! and E5a `5Q`, BeiDou B1I `2I` and B3I `6I`. The "true" orbit and clock
//! are the broadcast ones plus a simulated broadcast error ([`model`]). For
//! every receiver, satellite, signal and epoch the observations are
//!
//! ```text
//! P = ρ + c·dtr − c·dts + orbit − c·δts + T + I_f + mp_P + ε_P
//! L = (ρ + c·dtr − c·dts + orbit − c·δts + T − I_f + mp_L + ε_L) / λ + N
//! ```
//!
//! with ρ the geometric range from the receiver at the true reception time
//! (epoch − dtr) to the broadcast satellite position at the transmit time
//! (`cnrtk_gnss::travel::geometry`: light time, Sagnac), dts the broadcast
//! clock (with relativity, no group delay), I_f the ionosphere of the shared
//! STEC scaled by 1/f² of the signal's carrier, N an integer per
//! receiver/satellite/signal arc. The error model is the same for every
//! system. The truth file has every term of that sum, so a test can rebuild
//! the phase. Everything comes from the seeded counter-based [`rng`], so one
//! seed gives byte-identical files.
//!
//! Orbits: at every epoch each satellite's broadcast orbit is the ephemeris
//! `EphemerisStore::select` picks for that epoch from the navigation file
//! (nearest toe within the system's validity; Galileo: the latest I/NAV
//! batch with toe ≤ t), and that very ephemeris is what the station
//! broadcasts: whenever the choice changes the new one goes out (1019 GPS,
//! 1046 Galileo I/NAV, 1042 BeiDou) before the epoch's MSM7, and the
//! navigation file is copied to the output. Nothing is shifted or
//! extrapolated. Galileo and BeiDou ephemerides are flown as they come out
//! of their RTCM message ([`broadcast_store`]), so a decoder of the stream
//! gets bit for bit the orbits and clocks the observations were made from
//! (from the copied file, within ~0.1 mm); the
//! simulated window must lie where the file has ephemerides (for the HKSC
//! file about 01:00–06:00 GPST; satellites whose ephemeris is missing or
//! unhealthy at an epoch are not simulated at that epoch). A switch of
//! ephemeris moves the broadcast orbit by its fit difference (cm–dm); the
//! truth file's `range_m` follows it. Times: every output time is GPST (the
//! RINEX epochs, the truth `gps_week`/`tow_s`); the MSM7 epoch fields are
//! the systems' own (Galileo GST = GPST seconds, BeiDou BDT = GPST − 14 s,
//! `cnrtk_proto::msm_encode`), BeiDou toe/toc BDT in 1042.
//!
//! A vehicle's antenna is where its track puts it at the true reception
//! time; `ID_track.csv` gives that position with both the epoch and the true
//! time.
//!
//! Outputs in `--out DIR`: `ID.obs` (RINEX 3.03, mixed when several
//! systems) per receiver, `ID.rtcm3` (1006 + ephemerides + MSM7 1077, 1097,
//! 1127 in that order, DF393 set on all but the epoch's last) per station
//! and user, `truth.csv`, `receivers.csv`,
//! per vehicle `ID_track.csv` and `ID.nmea` (GGA), a copy of the navigation
//! file, and with `--scenario-out FILE` a scenario file (DESIGN §4).
//! With `--upload` or `--serve` the stations' RTCM is also streamed live
//! while it is generated ([`live`]). (The network engine resolves GPS only;
//! it carries the Galileo and BeiDou observations as float, so they are
//! there for rover engines and tests, not served by the VRS.)

pub mod layout;
pub mod live;
pub mod model;
pub mod rinex_out;
pub mod rng;
pub mod scenario_out;

use crate::args::Args;
use crate::rinex::nav::read_nav;
use crate::rinex::RinexError;
use cnrtk_gnss::atmosphere::fractional_day_of_year;
use cnrtk_gnss::coord::{dot, geodetic_to_ecef, norm, sub, Geodetic};
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::signal::{carrier_hz, wavelength_m};
use cnrtk_gnss::travel::geometry;
use cnrtk_gnss::{GpsTime, ObsEpoch, Sat, SatObs, SignalCode, SignalObs, System};
use cnrtk_proto::error::RtcmError;
use cnrtk_proto::msm::MsmKind;
use cnrtk_proto::msm_encode::{encode_msm, MsmEncodeOptions};
use cnrtk_proto::station::{encode_frame_of, StationArp, StationMessage};
use layout::{FixedSite, Layout, Vehicle};
use model::{sat_key, ErrorModel, C_M_S};
use rng::Stream;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors of the simulator (the cause of a wrapped error is its `source`).
#[derive(Debug, Error)]
pub enum SimError {
    #[error("{path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("layout file {path}")]
    LayoutParse {
        path: PathBuf,
        #[source]
        source: Box<toml::de::Error>,
    },
    #[error("duplicate id {id:?} in the layout")]
    DuplicateId { id: String },
    #[error("network {network:?} names unknown station {station:?}")]
    UnknownStation { network: String, station: String },
    #[error("network {network:?} needs a master and at least two distinct auxiliaries")]
    BadNetwork { network: String },
    #[error("station {id:?}: RTCM station id {rtcm_id} exceeds 4095")]
    BadRtcmId { id: String, rtcm_id: u16 },
    #[error("no healthy {system:?} ephemeris in {path} at {time}")]
    NoEphemeris {
        system: System,
        path: PathBuf,
        time: GpsTime,
    },
    #[error("no simulated system has a healthy ephemeris in {path} at {time}")]
    NoSystem { path: PathBuf, time: GpsTime },
    #[error("system {system:?} cannot be simulated (only GPS, Galileo, BeiDou)")]
    UnsupportedSystem { system: System },
    #[error("bad value for --{option}: {value:?}")]
    BadOption { option: &'static str, value: String },
    #[error("writing the scenario file: {message}")]
    ScenarioToml { message: String },
    #[error(transparent)]
    Rinex(#[from] RinexError),
    #[error("RTCM encoding at {receiver}")]
    Rtcm {
        receiver: String,
        #[source]
        source: RtcmError,
    },
    #[error("live output")]
    Live {
        #[source]
        source: crate::replay::ReplayError,
    },
}

/// Receives the RTCM bytes of every receiver with an RTCM output (stations
/// and users), epoch by epoch as they are generated — the same bytes the
/// `ID.rtcm3` files get (live output, [`live`]).
pub trait EpochSink {
    /// The frames of receiver `id` at epoch `t` (1006 when due, new
    /// ephemerides, MSM7); `ephemerides` repeats the ephemeris frames by
    /// satellite. Not called while the receiver is in a data gap.
    fn receiver_epoch(
        &mut self,
        id: &str,
        kind: ReceiverKind,
        t: GpsTime,
        bytes: &[u8],
        ephemerides: &[(Sat, Vec<u8>)],
    ) -> Result<(), SimError>;

    /// Every receiver of epoch `t` has been generated.
    fn epoch_end(&mut self, t: GpsTime) -> Result<(), SimError>;
}

/// The simulated signals: GPS L1 C/A and L2 P(Y) (what CatNet-era receivers track).
pub const SIGNALS: [SignalCode; 2] = [SignalCode::new('1', 'C'), SignalCode::new('2', 'W')];
/// The simulated Galileo signals: E1 C (pilot) and E5a Q (pilot).
pub const GALILEO_SIGNALS: [SignalCode; 2] = [SignalCode::new('1', 'C'), SignalCode::new('5', 'Q')];
/// The simulated BeiDou signals: B1I and B3I (the B3I is what the broadcast
/// clock refers to).
pub const BEIDOU_SIGNALS: [SignalCode; 2] = [SignalCode::new('2', 'I'), SignalCode::new('6', 'I')];
/// The systems the simulator can simulate, in output order.
pub const SIM_SYSTEMS: [System; 3] = [System::Gps, System::Galileo, System::BeiDou];

/// The simulated signals of a system (empty for a system not simulated).
pub fn signals_of(system: System) -> &'static [SignalCode] {
    match system {
        System::Gps => &SIGNALS,
        System::Galileo => &GALILEO_SIGNALS,
        System::BeiDou => &BEIDOU_SIGNALS,
        _ => &[],
    }
}

/// Default navigation file, relative to the data directory.
pub const DEFAULT_NAV: &str = "rinex/catnet_2010-03-18/brdc0770.10n.gz";
/// Default start, GPST.
pub const DEFAULT_START: &str = "2010-03-18T02:00:00";
/// A navigation file with GPS, Galileo and BeiDou ephemerides (relative to
/// the data directory): the mixed RINEX 3.04 file of the Hong Kong CORS
/// HKSC, 2021-06-10, usable from about 01:00 to 06:00 GPST.
pub const MULTI_GNSS_NAV: &str = "rover/hongkong_2021-06-10_f9p/hksc1610.nav.gz";
/// A start, GPST, that suits [`MULTI_GNSS_NAV`].
pub const MULTI_GNSS_START: &str = "2021-06-10T02:00:00";

/// What to simulate.
#[derive(Debug, Clone)]
pub struct SimOptions {
    pub layout: Layout,
    pub seed: u64,
    pub out_dir: PathBuf,
    pub nav_path: PathBuf,
    pub start: GpsTime,
    pub duration_s: f64,
    pub interval_s: f64,
    pub elevation_mask_deg: f64,
    /// Cycle slips per satellite-arc hour (each slip hits every signal).
    pub slip_rate_per_h: f64,
    /// Data gaps per receiver hour (5–60 s each).
    pub gap_rate_per_h: f64,
    /// 1006 repetition, seconds.
    pub arp_every_s: f64,
    pub scenario_out: Option<PathBuf>,
    /// The systems to simulate (of [`SIM_SYSTEMS`]); `None`: every one of
    /// them with a healthy ephemeris at the start.
    pub systems: Option<Vec<System>>,
}

impl SimOptions {
    /// Defaults for a layout, seed and output directory.
    pub fn new(layout: Layout, seed: u64, out_dir: PathBuf) -> SimOptions {
        SimOptions {
            layout,
            seed,
            out_dir,
            nav_path: crate::data::data_file(DEFAULT_NAV),
            start: GpsTime::new(1575, 4.0 * 86_400.0 + 2.0 * 3600.0),
            duration_s: 600.0,
            interval_s: 1.0,
            elevation_mask_deg: 10.0,
            slip_rate_per_h: 0.2,
            gap_rate_per_h: 0.5,
            arp_every_s: 30.0,
            scenario_out: None,
            systems: None,
        }
    }

    /// Epoch count (start and every interval up to start + duration).
    pub fn epochs(&self) -> u64 {
        (self.duration_s / self.interval_s + 1e-9).floor() as u64 + 1
    }
}

/// Counts of what was simulated.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct SimSummary {
    pub receivers: usize,
    pub networks: usize,
    pub epochs: u64,
    /// Satellite-signal observations written.
    pub observations: u64,
    pub slips: u64,
    pub gap_epochs: u64,
    pub clock_jumps: u64,
}

/// Kind of a simulated receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReceiverKind {
    Station,
    User,
    Vehicle,
}

impl ReceiverKind {
    pub fn name(self) -> &'static str {
        match self {
            ReceiverKind::Station => "station",
            ReceiverKind::User => "user",
            ReceiverKind::Vehicle => "vehicle",
        }
    }
}

/// Key of a receiver for the random streams: FNV-1a of its id, so that a
/// receiver's errors do not depend on its position in the layout.
pub fn receiver_key(id: &str) -> u64 {
    id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

#[derive(Debug)]
enum Where {
    Fixed(FixedSite),
    Moving(Vehicle),
}

#[derive(Debug, Clone, Copy)]
struct Arc {
    ambiguity: i64,
    lock_start: GpsTime,
    slipped: bool,
}

struct Receiver {
    id: String,
    kind: ReceiverKind,
    key: u64,
    rtcm_id: Option<u16>,
    place: Where,
    wet_walk_m: f64,
    gap_until: Option<u64>,
    prev_clock_s: Option<f64>,
    arcs: BTreeMap<(Sat, usize), Arc>,
    /// Issue of data and toe (whole GPS seconds) of the ephemeris last sent
    /// per satellite: BeiDou AODE can repeat from one hourly toe to the next.
    sent_eph: BTreeMap<Sat, (u32, i64)>,
    rinex: Output,
    rtcm: Option<Output>,
    track: Option<Output>,
    nmea: Option<Output>,
}

/// A buffered output file that remembers its path for errors.
struct Output {
    path: PathBuf,
    w: BufWriter<File>,
}

impl Output {
    fn create(path: PathBuf) -> Result<Output, SimError> {
        let f = File::create(&path).map_err(|source| SimError::Io {
            path: path.clone(),
            source,
        })?;
        Ok(Output {
            path,
            w: BufWriter::new(f),
        })
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), SimError> {
        self.w.write_all(bytes).map_err(|source| SimError::Io {
            path: self.path.clone(),
            source,
        })
    }
    fn finish(mut self) -> Result<(), SimError> {
        self.w.flush().map_err(|source| SimError::Io {
            path: self.path.clone(),
            source,
        })
    }
}

/// Column names of `truth.csv`.
pub const TRUTH_HEADER: &str =
    "receiver,gps_week,tow_s,sat,signal,wavelength_m,elevation_deg,azimuth_deg,\
range_m,rcv_clock_m,sat_clock_m,orbit_m,sat_clock_error_m,tropo_m,iono_m,\
code_multipath_m,code_noise_m,phase_multipath_m,phase_noise_m,ambiguity_cycles,slip,\
pseudorange_m,phase_cycles";

/// Runs a simulation and writes every output file.
pub fn simulate(opts: &SimOptions) -> Result<SimSummary, SimError> {
    simulate_with(opts, None)
}

/// [`simulate`], handing every epoch's RTCM bytes to `sink` as well.
pub fn simulate_with(
    opts: &SimOptions,
    mut sink: Option<&mut dyn EpochSink>,
) -> Result<SimSummary, SimError> {
    opts.layout.validate()?;
    if !opts.interval_s.is_finite()
        || opts.interval_s <= 0.0
        || !opts.duration_s.is_finite()
        || opts.duration_s < 0.0
    {
        return Err(SimError::BadOption {
            option: "interval",
            value: format!("{} s over {} s", opts.interval_s, opts.duration_s),
        });
    }
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| SimError::Io { path, source }
    };
    std::fs::create_dir_all(&opts.out_dir).map_err(io(&opts.out_dir))?;
    let nav = read_nav(&opts.nav_path)?;
    let store = broadcast_store(&nav.ephemerides);
    let nav_name = opts
        .nav_path
        .file_name()
        .map_or_else(|| "nav".into(), |n| n.to_string_lossy().into_owned());
    std::fs::copy(&opts.nav_path, opts.out_dir.join(&nav_name))
        .map_err(io(&opts.out_dir.join(&nav_name)))?;

    let systems = choose_systems(opts, &store)?;
    let mut all_sats: Vec<Sat> = store
        .sats()
        .filter(|s| systems.contains(&s.system))
        .collect();
    all_sats.sort_by_key(|s| (SIM_SYSTEMS.iter().position(|x| *x == s.system), s.prn));
    all_sats.dedup();

    let layout = &opts.layout;
    let centre = centroid(layout);
    let model = ErrorModel::new(opts.seed, centre);
    let epochs = opts.epochs();
    let types: Vec<rinex_out::ObsTypes> = systems
        .iter()
        .map(|&system| rinex_out::ObsTypes {
            system,
            signals: signals_of(system).iter().map(|s| s.to_string()).collect(),
        })
        .collect();

    let mut receivers = Vec::new();
    let sites = layout
        .stations
        .iter()
        .map(|s| (ReceiverKind::Station, s))
        .chain(layout.users.iter().map(|s| (ReceiverKind::User, s)));
    for (kind, s) in sites {
        receivers.push(Receiver::new(
            &s.id,
            kind,
            Some(s.rtcm_id),
            Where::Fixed(s.clone()),
            opts,
            &types,
        )?);
    }
    for v in &layout.vehicles {
        receivers.push(Receiver::new(
            &v.id,
            ReceiverKind::Vehicle,
            None,
            Where::Moving(v.clone()),
            opts,
            &types,
        )?);
    }
    write_receivers_csv(opts, &receivers)?;

    let mut truth = Output::create(opts.out_dir.join("truth.csv"))?;
    truth.write(TRUTH_HEADER.as_bytes())?;
    truth.write(b"\n")?;
    let mut summary = SimSummary {
        receivers: receivers.len(),
        networks: layout.networks.len(),
        epochs,
        ..SimSummary::default()
    };
    let arp_every = ((opts.arp_every_s / opts.interval_s).round() as u64).max(1);
    let mask_rad = opts.elevation_mask_deg.to_radians();
    let slip_p = opts.slip_rate_per_h * opts.interval_s / 3600.0;
    let gap_p = opts.gap_rate_per_h * opts.interval_s / 3600.0;
    let rng = *model.rng();
    let mut row = String::new();

    for k in 0..epochs {
        let tau_s = k as f64 * opts.interval_s;
        let t = opts.start.add_s(tau_s);
        let doy = fractional_day_of_year(t);
        let sats = usable_sats(&store, &all_sats, t);
        for rx in receivers.iter_mut() {
            let (dtr_s, drift) = model.receiver_clock_s(rx.key, tau_s);
            if let Some(prev) = rx.prev_clock_s {
                if (dtr_s - prev - drift * opts.interval_s).abs() > 0.5e-3 {
                    summary.clock_jumps += 1;
                }
            }
            rx.prev_clock_s = Some(dtr_s);
            if k > 0 {
                rx.wet_walk_m += model.wet_walk_step_m(rx.key, k, opts.interval_s);
            }
            // Data gaps: the receiver delivers nothing; carrier lock is kept.
            if rx.gap_until.is_some_and(|end| k >= end) {
                rx.gap_until = None;
            }
            if rx.gap_until.is_none() && k > 0 && rng.uniform(Stream::Gap, &[rx.key, k]) < gap_p {
                let dur_s = rng.range(Stream::Gap, &[rx.key, k, 1], 5.0, 60.0);
                rx.gap_until = Some(k + ((dur_s / opts.interval_s).ceil() as u64).max(1));
            }
            let (pos, vel) = match &rx.place {
                Where::Fixed(s) => (s.pos, [0.0; 3]),
                // Where the antenna is when the signals arrive (true GPST).
                Where::Moving(v) => v.state_at(tau_s - dtr_s),
            };
            let pos_ecef = geodetic_to_ecef(pos);
            if let (Some(track), Some(nmea)) = (rx.track.as_mut(), rx.nmea.as_mut()) {
                let line = format!(
                    "{},{:.3},{:.9},{:.9},{:.9},{:.4},{:.4},{:.4},{:.4},{:.3}\n",
                    t.week(),
                    t.tow_s(),
                    t.add_s(-dtr_s).tow_s(),
                    pos.lat_rad.to_degrees(),
                    pos.lon_rad.to_degrees(),
                    pos.height_m,
                    pos_ecef[0],
                    pos_ecef[1],
                    pos_ecef[2],
                    dot(vel, vel).sqrt()
                );
                track.write(line.as_bytes())?;
                let gga = cnrtk_proto::gga::Gga::from_position_at(pos, t).to_sentence();
                nmea.write(gga.as_bytes())?;
            }
            if rx.gap_until.is_some() {
                summary.gap_epochs += 1;
                continue;
            }
            let t_true = t.add_s(-dtr_s);
            let rcv_clock_m = C_M_S * dtr_s;
            let mut sats_obs = Vec::new();
            let mut new_ephs = Vec::new();
            for &(sat, eph) in &sats {
                let Ok(geo) = geometry(eph, pos_ecef, t_true) else {
                    continue;
                };
                let sys_signals = signals_of(sat.system);
                if geo.elevation_rad < mask_rad {
                    for j in 0..sys_signals.len() {
                        rx.arcs.remove(&(sat, j));
                    }
                    continue;
                }
                let toe = eph.toe();
                let issue = (
                    eph.iode(),
                    (f64::from(toe.week()) * 604_800.0 + toe.tow_s()).round() as i64,
                );
                if rx.sent_eph.get(&sat) != Some(&issue) {
                    rx.sent_eph.insert(sat, issue);
                    new_ephs.push(eph.clone());
                }
                let sk = sat_key(sat);
                let slip = rx.arcs.contains_key(&(sat, 0))
                    && rng.uniform(Stream::Slip, &[rx.key, sk, k]) < slip_p;
                if slip {
                    summary.slips += 1;
                }
                let dr = model.orbit_error_ecef_m(sk, &geo.state, tau_s);
                let orbit_m = dot(geo.los_unit, dr);
                let clk_err_m = model.sat_clock_error_m(sk, tau_s);
                let sat_clock_m = C_M_S * geo.state.clock_bias_s;
                let stec = model.stec_tecu(pos, geo.azimuth_rad, geo.elevation_rad, tau_s);
                let tropo_m = model.tropo_m(pos, geo.elevation_rad, doy, rx.wet_walk_m);
                let common =
                    geo.range_m + rcv_clock_m - sat_clock_m + orbit_m - clk_err_m + tropo_m;
                let range_rate = dot(geo.los_unit, sub(geo.state.vel_ecef_m_s, vel))
                    + C_M_S * (drift - geo.state.clock_drift);
                let mut signals = Vec::new();
                for (j, code) in sys_signals.iter().enumerate() {
                    let (Some(f_hz), Some(lambda)) = (
                        carrier_hz(sat.system, *code, None),
                        wavelength_m(sat.system, *code, None),
                    ) else {
                        continue;
                    };
                    let jk = j as u64;
                    let arc = rx.arcs.entry((sat, j)).or_insert_with(|| Arc {
                        ambiguity: rng.int(Stream::Ambiguity, &[rx.key, sk, jk, k], -1000, 1000),
                        lock_start: t,
                        slipped: false,
                    });
                    arc.slipped = false;
                    if slip {
                        let mut jump = rng.int(Stream::Slip, &[rx.key, sk, jk, k, 1], -50, 49);
                        if jump >= 0 {
                            jump += 1;
                        }
                        arc.ambiguity += jump;
                        arc.lock_start = t;
                        arc.slipped = true;
                    }
                    let iono_m = ErrorModel::iono_delay_m(stec, f_hz);
                    let el = geo.elevation_rad;
                    let mp_code = model.multipath_m(rx.key, sk, jk, el, tau_s, false);
                    let mp_phase = model.multipath_m(rx.key, sk, jk, el, tau_s, true);
                    let n_code = model.noise_m(rx.key, sk, jk, k, el, false);
                    let n_phase = model.noise_m(rx.key, sk, jk, k, el, true);
                    let pseudorange_m = common + iono_m + mp_code + n_code;
                    let phase_cycles =
                        (common - iono_m + mp_phase + n_phase) / lambda + arc.ambiguity as f64;
                    let cnr = 32.0 + 16.0 * el.sin() - 6.0 * jk as f64;
                    signals.push(SignalObs {
                        code: *code,
                        pseudorange_m: Some(pseudorange_m),
                        phase_cycles: Some(phase_cycles),
                        doppler_hz: Some(-range_rate / lambda),
                        cnr_dbhz: Some((cnr * 4.0).round() / 4.0),
                        lock_s: Some(t.diff_s(arc.lock_start)),
                        half_cycle: false,
                        loss_of_lock: arc.slipped,
                    });
                    summary.observations += 1;
                    row.clear();
                    let _ = writeln!(
                        row,
                        "{},{},{:.3},{},{},{},{:.4},{:.4},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{},{},{:.6},{:.6}",
                        rx.id,
                        t.week(),
                        t.tow_s(),
                        sat,
                        code,
                        lambda,
                        el.to_degrees(),
                        geo.azimuth_rad.to_degrees(),
                        geo.range_m,
                        rcv_clock_m,
                        sat_clock_m,
                        orbit_m,
                        clk_err_m,
                        tropo_m,
                        iono_m,
                        mp_code,
                        n_code,
                        mp_phase,
                        n_phase,
                        arc.ambiguity,
                        u8::from(arc.slipped),
                        pseudorange_m,
                        phase_cycles
                    );
                    truth.write(row.as_bytes())?;
                }
                sats_obs.push(SatObs {
                    sat,
                    glo_channel: None,
                    signals,
                });
            }
            let epoch = ObsEpoch {
                time: t,
                station_id: rx.rtcm_id.unwrap_or(0),
                sats: sats_obs,
            };
            rx.rinex
                .write(rinex_out::epoch(&types, &epoch).as_bytes())?;
            if let (Some(rtcm), Some(station_id)) = (rx.rtcm.as_mut(), rx.rtcm_id) {
                let err = |source| SimError::Rtcm {
                    receiver: rx.id.clone(),
                    source,
                };
                let mut bytes = Vec::new();
                let mut eph_frames = Vec::new();
                if k % arp_every == 0 {
                    let arp = StationMessage::Arp(StationArp {
                        station_id,
                        itrf_year: 0,
                        gps: true,
                        glonass: false,
                        galileo: systems.contains(&System::Galileo),
                        reference_station_virtual: false,
                        pos_ecef_m: pos_ecef,
                        single_receiver_oscillator: true,
                        reserved: false,
                        quarter_cycle: 0,
                        antenna_height_m: Some(0.0),
                    });
                    bytes.extend(encode_frame_of(&arp).map_err(err)?);
                }
                for eph in &new_ephs {
                    let payload = cnrtk_proto::navmsg::encode(eph).map_err(err)?;
                    let frame = cnrtk_proto::frame::encode_frame(&payload).map_err(err)?;
                    bytes.extend_from_slice(&frame);
                    eph_frames.push((eph.sat(), frame));
                }
                for (i, &system) in systems.iter().enumerate() {
                    // DF393: more MSMs of this epoch follow from a later system.
                    let more = epoch
                        .sats
                        .iter()
                        .any(|s| systems[i + 1..].contains(&s.sat.system));
                    let msm_opts = MsmEncodeOptions {
                        more_systems_follow: more,
                        ..MsmEncodeOptions::default()
                    };
                    let frames = encode_msm(&epoch, system, MsmKind::Msm7, station_id, &msm_opts)
                        .map_err(err)?;
                    for f in frames {
                        bytes.extend(f);
                    }
                }
                rtcm.write(&bytes)?;
                if let Some(sink) = sink.as_deref_mut() {
                    sink.receiver_epoch(&rx.id, rx.kind, t, &bytes, &eph_frames)?;
                }
            }
        }
        if let Some(sink) = sink.as_deref_mut() {
            sink.epoch_end(t)?;
        }
    }
    truth.finish()?;
    for rx in receivers {
        rx.finish()?;
    }
    if let Some(path) = &opts.scenario_out {
        scenario_out::write(opts, path, &nav_name)?;
    }
    Ok(summary)
}

impl Receiver {
    fn new(
        id: &str,
        kind: ReceiverKind,
        rtcm_id: Option<u16>,
        place: Where,
        opts: &SimOptions,
        types: &[rinex_out::ObsTypes],
    ) -> Result<Receiver, SimError> {
        let dir = &opts.out_dir;
        let approx = match &place {
            Where::Fixed(s) => s.pos_ecef_m(),
            Where::Moving(v) => geodetic_to_ecef(v.from),
        };
        let mut rinex = Output::create(dir.join(format!("{id}.obs")))?;
        let header = rinex_out::RinexHeader {
            marker: id.to_string(),
            approx_pos_ecef_m: approx,
            interval_s: opts.interval_s,
            first_epoch: opts.start,
            types: types.to_vec(),
            comments: vec![format!(
                "cnrtk sim layout {} seed {} ({})",
                opts.layout.name,
                opts.seed,
                kind.name()
            )],
        };
        rinex.write(rinex_out::header(&header).as_bytes())?;
        let (rtcm, track, nmea) = match kind {
            ReceiverKind::Vehicle => {
                let mut track = Output::create(dir.join(format!("{id}_track.csv")))?;
                track.write(
                    b"gps_week,tow_s,true_tow_s,lat_deg,lon_deg,height_m,x_m,y_m,z_m,speed_m_s\n",
                )?;
                let nmea = Output::create(dir.join(format!("{id}.nmea")))?;
                (None, Some(track), Some(nmea))
            }
            _ => (
                Some(Output::create(dir.join(format!("{id}.rtcm3")))?),
                None,
                None,
            ),
        };
        Ok(Receiver {
            id: id.to_string(),
            kind,
            key: receiver_key(id),
            rtcm_id,
            place,
            wet_walk_m: 0.0,
            gap_until: None,
            prev_clock_s: None,
            arcs: BTreeMap::new(),
            sent_eph: BTreeMap::new(),
            rinex,
            rtcm,
            track,
            nmea,
        })
    }

    fn finish(self) -> Result<(), SimError> {
        self.rinex.finish()?;
        for o in [self.rtcm, self.track, self.nmea].into_iter().flatten() {
            o.finish()?;
        }
        Ok(())
    }
}

/// The systems to simulate: those asked for (each must be one of
/// [`SIM_SYSTEMS`] and have a healthy ephemeris at the start), else every
/// system of [`SIM_SYSTEMS`] that has one; in [`SIM_SYSTEMS`] order.
pub fn choose_systems(opts: &SimOptions, store: &EphemerisStore) -> Result<Vec<System>, SimError> {
    let has_eph = |system: System| {
        store
            .sats()
            .any(|s| s.system == system && store.select(s, opts.start).is_some())
    };
    match &opts.systems {
        Some(asked) => {
            if let Some(&system) = asked.iter().find(|s| !SIM_SYSTEMS.contains(s)) {
                return Err(SimError::UnsupportedSystem { system });
            }
            let mut out = Vec::new();
            for system in SIM_SYSTEMS.into_iter().filter(|s| asked.contains(s)) {
                if !has_eph(system) {
                    return Err(SimError::NoEphemeris {
                        system,
                        path: opts.nav_path.clone(),
                        time: opts.start,
                    });
                }
                out.push(system);
            }
            if out.is_empty() {
                return Err(SimError::NoSystem {
                    path: opts.nav_path.clone(),
                    time: opts.start,
                });
            }
            Ok(out)
        }
        None => {
            let out: Vec<System> = SIM_SYSTEMS.into_iter().filter(|s| has_eph(*s)).collect();
            if out.is_empty() {
                return Err(SimError::NoSystem {
                    path: opts.nav_path.clone(),
                    time: opts.start,
                });
            }
            Ok(out)
        }
    }
}

/// The ephemerides the simulation flies and broadcasts: GPS ones as read
/// from the navigation file; Galileo and BeiDou ones as they come out of
/// their RTCM message (1045/1046, 1042: encoded, then decoded), so that the
/// orbit and clock behind the observations are bit for bit what a decoder of
/// the stream computes (the file's values are not all on the RTCM grid: up
/// to ~0.1 mm of range over an hour). An ephemeris RTCM cannot carry is left
/// out.
pub fn broadcast_store(ephemerides: &[cnrtk_gnss::ephemeris::Ephemeris]) -> EphemerisStore {
    let mut store = EphemerisStore::new();
    for eph in ephemerides {
        let sat = eph.sat();
        if !matches!(sat.system, System::Galileo | System::BeiDou) {
            store.insert(eph.clone());
            continue;
        }
        let msg_type = cnrtk_proto::navmsg::msg_type_of(eph);
        let decoded = cnrtk_proto::navmsg::encode(eph)
            .and_then(|p| cnrtk_proto::navmsg::decode(msg_type, &p, eph.toe()));
        if let Ok(d) = decoded {
            store.insert(d);
        }
    }
    store
}

/// The satellites of `sats` with a healthy ephemeris at `t`, leaving out a
/// satellite whose broadcast orbit puts it within 1 km of a lower-numbered
/// one: merged broadcast files (e.g. CatNet's `brdc0770.10n`) carry a few
/// records of one satellite under another's PRN, and two satellites in one
/// place would make a nonsensical sky.
pub fn usable_sats<'a>(
    store: &'a EphemerisStore,
    sats: &[Sat],
    t: GpsTime,
) -> Vec<(Sat, &'a cnrtk_gnss::ephemeris::Ephemeris)> {
    let mut out: Vec<(Sat, &cnrtk_gnss::ephemeris::Ephemeris, [f64; 3])> = Vec::new();
    for &sat in sats {
        let Some(eph) = store.select(sat, t) else {
            continue;
        };
        let p = eph.state(t).pos_ecef_m;
        if out.iter().any(|(_, _, q)| norm(sub(p, *q)) < 1_000.0) {
            continue;
        }
        out.push((sat, eph, p));
    }
    out.into_iter().map(|(s, e, _)| (s, e)).collect()
}

/// Mean position of the stations (or users, vehicles) of a layout.
fn centroid(layout: &Layout) -> Geodetic {
    let pts: Vec<[f64; 3]> = layout
        .stations
        .iter()
        .chain(&layout.users)
        .map(FixedSite::pos_ecef_m)
        .chain(layout.vehicles.iter().map(|v| geodetic_to_ecef(v.from)))
        .collect();
    if pts.is_empty() {
        return Geodetic::from_degrees(0.0, 0.0, 0.0);
    }
    let n = pts.len() as f64;
    let s = pts.iter().fold([0.0; 3], |a, p| {
        [a[0] + p[0] / n, a[1] + p[1] / n, a[2] + p[2] / n]
    });
    let mut g = cnrtk_gnss::coord::ecef_to_geodetic(s);
    g.height_m = 0.0;
    g
}

fn write_receivers_csv(opts: &SimOptions, receivers: &[Receiver]) -> Result<(), SimError> {
    let mut out = Output::create(opts.out_dir.join("receivers.csv"))?;
    out.write(b"id,kind,rtcm_id,lat_deg,lon_deg,height_m,x_m,y_m,z_m\n")?;
    for rx in receivers {
        let pos = match &rx.place {
            Where::Fixed(s) => s.pos,
            Where::Moving(v) => v.from,
        };
        let p = geodetic_to_ecef(pos);
        let line = format!(
            "{},{},{},{:.9},{:.9},{:.4},{:.4},{:.4},{:.4}\n",
            rx.id,
            rx.kind.name(),
            rx.rtcm_id.map_or(String::new(), |i| i.to_string()),
            pos.lat_rad.to_degrees(),
            pos.lon_rad.to_degrees(),
            pos.height_m,
            p[0],
            p[1],
            p[2]
        );
        out.write(line.as_bytes())?;
    }
    out.finish()
}

fn parse_num<T: std::str::FromStr>(
    a: &Args,
    option: &'static str,
    default: T,
) -> Result<T, SimError> {
    match a.optional(option) {
        None => Ok(default),
        Some(v) => v.parse().map_err(|_| SimError::BadOption {
            option,
            value: v.to_string(),
        }),
    }
}

/// The options this command takes (each `--NAME VALUE`); `cnrtk help`
/// names every one (tested).
pub const OPTIONS: &[&str] = &[
    "layout",
    "seed",
    "out",
    "start",
    "duration",
    "interval",
    "scenario-out",
    "nav",
    "mask",
    "slip-rate",
    "gap-rate",
    "upload",
    "serve",
    "password-env",
    "ntrip-version",
    "speed",
    "systems",
];
/// Its switches (`--NAME`, no value).
pub const SWITCHES: &[&str] = &["live-users"];

/// Every option `cnrtk sim` takes (the live ones: [`live::options_from`]).
fn parse_args(args: &[String]) -> anyhow::Result<Args> {
    Args::parse(args, OPTIONS, SWITCHES)
}

/// Options of `cnrtk sim` from the command line.
pub fn options_from_args(args: &[String]) -> anyhow::Result<SimOptions> {
    options_from(&parse_args(args)?)
}

fn options_from(a: &Args) -> anyhow::Result<SimOptions> {
    let layout = Layout::load(a.required("layout")?)?;
    let seed = parse_num(a, "seed", 1u64)?;
    let mut o = SimOptions::new(layout, seed, PathBuf::from(a.required("out")?));
    if let Some(s) = a.optional("start") {
        o.start = crate::dump::parse_date(s)?;
    }
    if let Some(n) = a.optional("nav") {
        o.nav_path = PathBuf::from(n);
    }
    o.duration_s = parse_num(a, "duration", o.duration_s)?;
    o.interval_s = parse_num(a, "interval", o.interval_s)?;
    o.elevation_mask_deg = parse_num(a, "mask", o.elevation_mask_deg)?;
    o.slip_rate_per_h = parse_num(a, "slip-rate", o.slip_rate_per_h)?;
    o.gap_rate_per_h = parse_num(a, "gap-rate", o.gap_rate_per_h)?;
    o.scenario_out = a.optional("scenario-out").map(PathBuf::from);
    if let Some(v) = a.optional("systems") {
        o.systems = Some(parse_systems(v)?);
    }
    Ok(o)
}

/// `--systems`: RINEX system letters separated by commas, e.g. `G,E,C`.
pub fn parse_systems(text: &str) -> Result<Vec<System>, SimError> {
    let bad = || SimError::BadOption {
        option: "systems",
        value: text.to_string(),
    };
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim) {
        let mut chars = part.chars();
        let (Some(c), None) = (chars.next(), chars.next()) else {
            return Err(bad());
        };
        let system = System::from_letter(c.to_ascii_uppercase()).ok_or_else(bad)?;
        if !out.contains(&system) {
            out.push(system);
        }
    }
    Ok(out)
}

/// `cnrtk sim --layout korea70|metro2|FILE --seed N --out DIR [--start T]
/// [--duration S] [--interval S] [--scenario-out FILE] [--nav FILE]
/// [--mask DEG] [--slip-rate PER_H] [--gap-rate PER_H] [--systems G,E,C]
/// [--upload HOST:PORT
/// --password-env VAR | --serve ADDR] [--ntrip-version 1|2] [--speed X]
/// [--live-users]`: simulates and prints one JSON summary line (with a
/// `live` object when streaming).
pub fn run(args: &[String]) -> anyhow::Result<()> {
    let a = parse_args(args)?;
    let opts = options_from(&a)?;
    match live::options_from(&a, &opts.layout)? {
        None => {
            let summary = simulate(&opts)?;
            println!("{}", serde_json::to_string(&summary)?);
        }
        Some(l) => {
            let (summary, stats) = live::simulate_live(&opts, l)?;
            let mut v = serde_json::to_value(&summary)?;
            v["live"] = serde_json::to_value(&stats)?;
            println!("{v}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_start_is_the_documented_calendar_time() {
        let o = SimOptions::new(layout::metro2(), 1, PathBuf::from("x"));
        assert_eq!(crate::scenario::parse_gpst(DEFAULT_START), Some(o.start));
        assert_eq!(o.epochs(), 601);
    }

    #[test]
    fn systems_option_takes_letters_and_rejects_the_rest() {
        assert_eq!(
            parse_systems("G,e, C").expect("ok"),
            vec![System::Gps, System::Galileo, System::BeiDou]
        );
        assert!(parse_systems("G,X").is_err());
        assert!(parse_systems("GE").is_err());
        assert!(parse_systems("").is_err());
    }

    #[test]
    fn receiver_keys_depend_on_the_id_only() {
        assert_eq!(receiver_key("A"), receiver_key("A"));
        assert_ne!(receiver_key("A"), receiver_key("B"));
    }
}
