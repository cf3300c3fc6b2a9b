//! Encoding of RTCM 3 Multiple Signal Messages MSM4 and MSM7 (RTCM 10403.3
//! section 3.5.12) from one [`ObsEpoch`] for one system: header (DF002,
//! DF003, epoch DF004 / DF248 / DF427 BDT / DF428 / GLONASS DF416 day of
//! week and DF034 Moscow time of day, DF393 multiple message, DF409, DF411, DF412,
//! DF417, DF418, DF394/DF395/DF396 masks), satellite data (DF397 rough range
//! in whole ms, MSM7 extended info = GLONASS channel + 7, DF398 rough range
//! mod 1 ms, MSM7 DF399 rough phase range rate) and signal data (MSM4 DF400
//! fine pseudorange 2⁻²⁴ ms, DF401 fine phase range 2⁻²⁹ ms, DF402 lock
//! indicator, DF403 C/N0 1 dB-Hz; MSM7 DF405 2⁻²⁹ ms, DF406 2⁻³¹ ms, DF407,
//! DF408 2⁻⁴ dB-Hz, DF404 fine phase range rate 0.1 mm/s; DF420 half-cycle).
//!
//! Phase in cycles becomes a range through the signal's wavelength, Doppler
//! becomes a phase range rate `−f_D·λ`. A value that does not fit its field
//! is an error ([`RtcmError::OutOfRange`]), never wrapped. An epoch with more
//! than 64 cells (satellites × signals) is split into several messages with
//! the multiple-message bit set on all but the last.

use crate::bits::BitWriter;
use crate::crc::crc24q;
use crate::error::RtcmError;
use crate::frame::{MAX_PAYLOAD, PREAMBLE};
use crate::msm::{lock_s_df402, lock_s_df407, msm_msg_type, MsmKind, RANGE_MS_M};
use cnrtk_gnss::signal::{msm_id, wavelength_m};
use cnrtk_gnss::{GpsTime, ObsEpoch, SatObs, SignalCode, SignalObs, System};
use std::cell::RefCell;

/// Options of [`encode_msm`]; `Default` gives zeros and `false` everywhere.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MsmEncodeOptions {
    /// More MSMs of other systems follow for this epoch: set DF393 on the
    /// last message too.
    pub more_systems_follow: bool,
    /// DF409 issue of data station (0..=7).
    pub iods: u8,
    /// DF411 clock steering indicator (0..=3).
    pub clock_steering: u8,
    /// DF412 external clock indicator (0..=3).
    pub external_clock: u8,
    /// DF417 divergence-free smoothing.
    pub smoothing: bool,
    /// DF418 smoothing interval indicator (0..=7).
    pub smoothing_interval: u8,
    /// Leave out signals that have no MSM signal ID for the system instead of
    /// failing.
    pub skip_unsupported_signals: bool,
}

/// Most cells one MSM can carry (DF396 is at most 64 bits).
pub const MAX_CELLS: usize = 64;

/// MSM satellite ID (1..=64) of a satellite of `system`.
fn msm_sat_id(system: System, prn: u8) -> Option<u8> {
    let id = match system {
        System::Sbas => prn.checked_sub(19)?,
        _ => prn,
    };
    (1..=64).contains(&id).then_some(id)
}

/// The largest DF402 indicator whose minimum lock time is at most `lock_s`.
pub fn df402_of_lock_s(lock_s: f64) -> u8 {
    (0..=15u8)
        .rev()
        .find(|&i| lock_s_df402(i) <= lock_s + 1e-9)
        .unwrap_or(0)
}

/// The largest DF407 indicator whose minimum lock time is at most `lock_s`.
pub fn df407_of_lock_s(lock_s: f64) -> u16 {
    let fits = |i: u16| lock_s_df407(i).is_some_and(|v| v <= lock_s + 1e-9);
    if fits(704) {
        return 704;
    }
    if !fits(0) {
        return 0;
    }
    // The table (RTCM 10403.3 table 3.5-74): indicators 0..=63 are 1 ms
    // apart; from 64 on, segment k ≥ 1 of 32 indicators covers 32·2^k to
    // 63·2^k ms in steps of 2^k ms. A first guess from that, then the exact
    // comparison with the table decides (a step or two at most).
    let ms = (lock_s * 1000.0).max(0.0) as u64;
    let guess = if ms < 64 {
        ms
    } else {
        let k = u64::from(63 - (ms / 32).leading_zeros());
        64 + 32 * (k - 1) + ((ms >> k) - 32).min(31)
    };
    let mut i = guess.min(703) as u16;
    while i < 704 && fits(i + 1) {
        i += 1;
    }
    while i > 0 && !fits(i) {
        i -= 1;
    }
    i
}

/// The epoch field (30 bits) of `system` for GPS time `t`.
fn epoch_field(system: System, t: GpsTime) -> Result<u32, RtcmError> {
    let out = |value| RtcmError::OutOfRange {
        field: "MSM epoch time (not on a millisecond)",
        value,
    };
    let ms_f = (t.tow_s() * 1000.0).round();
    if (ms_f * 0.001 - t.tow_s()).abs() > 1e-6 {
        return Err(out(t.tow_s()));
    }
    // Snap to the millisecond so the conversions below are exact.
    let t = GpsTime::new(t.week(), ms_f / 1000.0);
    let ms = |s: f64| (s * 1000.0).round() as u64;
    Ok(match system {
        System::Glonass => {
            let (dow, tod) = t.to_glonass_tod();
            let mut tod_ms = ms(tod);
            let mut dow = u64::from(dow);
            if tod_ms >= 86_400_000 {
                tod_ms -= 86_400_000;
                dow = (dow + 1) % 7;
            }
            ((dow << 27) | tod_ms) as u32
        }
        System::BeiDou => (ms(t.to_bdt().sow) % 604_800_000) as u32,
        _ => (ms(t.tow_s()) % 604_800_000) as u32,
    })
}

/// One signal cell ready to write, in field units.
#[derive(Debug, Clone, Copy)]
struct Cell {
    sig_id: u8,
    fine_pr: i64,
    fine_cp: i64,
    lock: u16,
    half: bool,
    cnr: u16,
    fine_rate: i64,
}

/// One satellite ready to write; its cells are `cells_start..cells_end` of
/// the encoder's cell list, ascending signal ID.
#[derive(Debug, Clone, Copy)]
struct SatRecord {
    id: u8,
    rough_int: u8,
    rough_mod: u16,
    ext_info: u8,
    rough_rate: i64,
    cells_start: usize,
    cells_end: usize,
}

/// Field layout of one MSM kind.
struct Layout {
    pr_bits: usize,
    pr_p2: i32,
    cp_bits: usize,
    cp_p2: i32,
    extended: bool,
    rates: bool,
}

fn layout(kind: MsmKind) -> Result<Layout, RtcmError> {
    match kind {
        MsmKind::Msm4 => Ok(Layout {
            pr_bits: 15,
            pr_p2: -24,
            cp_bits: 22,
            cp_p2: -29,
            extended: false,
            rates: false,
        }),
        MsmKind::Msm7 => Ok(Layout {
            pr_bits: 20,
            pr_p2: -29,
            cp_bits: 24,
            cp_p2: -31,
            extended: true,
            rates: true,
        }),
        other => Err(RtcmError::Unsupported {
            msg_type: 1070 + u16::from(other.number()),
        }),
    }
}

/// Rounds `value × 2^-p2` into a two's-complement field of `bits` bits whose
/// most negative value is the "invalid" sentinel (so it is not available).
fn fit(field: &'static str, value: f64, p2: i32, bits: usize) -> Result<i64, RtcmError> {
    let x = (value * 2f64.powi(-p2)).round();
    let lim = (1i64 << (bits - 1)) as f64;
    if !x.is_finite() || x <= -lim || x >= lim {
        return Err(RtcmError::OutOfRange { field, value });
    }
    Ok(x as i64)
}

fn sentinel(bits: usize) -> i64 {
    -(1i64 << (bits - 1))
}

fn check_small(field: &'static str, v: u8, bits: u32) -> Result<u64, RtcmError> {
    if u32::from(v) >> bits != 0 {
        return Err(RtcmError::OutOfRange {
            field,
            value: f64::from(v),
        });
    }
    Ok(u64::from(v))
}

/// The MSM signal ID of `code`, remembered per (system, code) in `memo`
/// ([`msm_id`] compares the code as text).
fn memo_msm_id(
    memo: &mut Vec<(System, SignalCode, Option<u8>)>,
    system: System,
    code: SignalCode,
) -> Option<u8> {
    if let Some(m) = memo.iter().find(|m| m.0 == system && m.1 == code) {
        return m.2;
    }
    let id = msm_id(system, code);
    memo.push((system, code, id));
    id
}

/// The header fields every message of one (system, epoch) shares.
struct Header {
    msg_type: u16,
    station_id: u16,
    epoch_ms: u32,
}

/// Reusable working memory of the MSM encoder: satellite records, cells and
/// message groups of the last call, kept so that encoding in the steady
/// state allocates nothing ([`Self::encode_into`]). One per thread;
/// [`encode_msm_into`] keeps one of its own per thread.
#[derive(Debug, Clone, Default)]
pub struct MsmEncoder {
    recs: Vec<SatRecord>,
    cells: Vec<Cell>,
    /// Per satellite: (signal ID, index in `SatObs::signals`, wavelength).
    sigs: Vec<(u8, usize, Option<f64>)>,
    /// End (exclusive index into `recs`) of each message's satellites.
    group_ends: Vec<usize>,
    /// MSM signal IDs already looked up.
    ids: Vec<(System, SignalCode, Option<u8>)>,
}

impl MsmEncoder {
    pub fn new() -> MsmEncoder {
        MsmEncoder::default()
    }

    /// Appends the MSM4 or MSM7 frames of `system` in `epoch` to `out`
    /// (complete RTCM 3 frames, in order; see [`encode_msm`]) and gives
    /// their number. On error nothing is appended.
    pub fn encode_into(
        &mut self,
        epoch: &ObsEpoch,
        system: System,
        kind: MsmKind,
        station_id: u16,
        opts: &MsmEncodeOptions,
        out: &mut Vec<u8>,
    ) -> Result<usize, RtcmError> {
        let start = out.len();
        let r = self.encode_frames(epoch, system, kind, station_id, opts, out);
        if r.is_err() {
            out.truncate(start);
        }
        r
    }

    fn encode_frames(
        &mut self,
        epoch: &ObsEpoch,
        system: System,
        kind: MsmKind,
        station_id: u16,
        opts: &MsmEncodeOptions,
        out: &mut Vec<u8>,
    ) -> Result<usize, RtcmError> {
        let lay = layout(kind)?;
        if station_id > 4095 {
            return Err(RtcmError::OutOfRange {
                field: "DF003 station id",
                value: f64::from(station_id),
            });
        }
        let epoch_ms = epoch_field(system, epoch.time)?;
        self.recs.clear();
        self.cells.clear();
        for s in epoch.sats.iter().filter(|s| s.sat.system == system) {
            if let Some(r) = self.sat_record(system, s, &lay, opts)? {
                if self.recs.iter().any(|x| x.id == r.id) {
                    return Err(RtcmError::BadField {
                        msg_type: msm_msg_type(system, kind),
                        field: "satellite",
                        detail: format!("{} given twice", s.sat),
                    });
                }
                self.recs.push(r);
            }
        }
        // Satellite IDs are distinct (checked above).
        self.recs.sort_unstable_by_key(|r| r.id);
        // Group satellites so that satellites × signals ≤ 64 in each message.
        self.group_ends.clear();
        let mut group_len = 0usize;
        let mut sig_mask = 0u32;
        for (i, r) in self.recs.iter().enumerate() {
            let mask_r = self.cells[r.cells_start..r.cells_end]
                .iter()
                .fold(0u32, |m, c| m | (1u32 << (32 - u32::from(c.sig_id))));
            let union = sig_mask | mask_r;
            if group_len > 0 && (group_len + 1) * union.count_ones() as usize > MAX_CELLS {
                self.group_ends.push(i);
                group_len = 0;
                sig_mask = mask_r;
            } else {
                sig_mask = union;
            }
            group_len += 1;
        }
        if group_len > 0 {
            self.group_ends.push(self.recs.len());
        }
        let head = Header {
            msg_type: msm_msg_type(system, kind),
            station_id,
            epoch_ms,
        };
        let n = self.group_ends.len();
        let mut from = 0;
        for (gi, &to) in self.group_ends.iter().enumerate() {
            let more = gi + 1 < n || opts.more_systems_follow;
            // The frame (RTCM 10403.3 section 4) is written in place: header
            // with the length filled in after the payload, then the CRC.
            let frame_start = out.len();
            out.extend_from_slice(&[PREAMBLE, 0, 0]);
            let mut w = BitWriter::append_to(std::mem::take(out));
            let written = write_message(
                &mut w,
                &head,
                more,
                &self.recs[from..to],
                &self.cells,
                &lay,
                opts,
            );
            *out = w.into_bytes();
            written?;
            let len = out.len() - frame_start - 3;
            if len > MAX_PAYLOAD {
                return Err(RtcmError::PayloadTooLong { len });
            }
            out[frame_start + 1] = ((len >> 8) & 0x03) as u8;
            out[frame_start + 2] = (len & 0xFF) as u8;
            let crc = crc24q(&out[frame_start..]);
            out.extend_from_slice(&[(crc >> 16) as u8, (crc >> 8) as u8, crc as u8]);
            from = to;
        }
        Ok(n)
    }

    /// Builds the satellite record of one satellite (its cells appended to
    /// `self.cells`), or `None` if it has no range to send.
    fn sat_record(
        &mut self,
        system: System,
        s: &SatObs,
        lay: &Layout,
        opts: &MsmEncodeOptions,
    ) -> Result<Option<SatRecord>, RtcmError> {
        let id = msm_sat_id(system, s.sat.prn).ok_or(RtcmError::OutOfRange {
            field: "MSM satellite id",
            value: f64::from(s.sat.prn),
        })?;
        // Signals with an MSM ID and something to send, ascending ID.
        let sigs = &mut self.sigs;
        sigs.clear();
        for (k, o) in s.signals.iter().enumerate() {
            if o.pseudorange_m.is_none() && o.phase_cycles.is_none() {
                continue;
            }
            let Some(sig_id) = memo_msm_id(&mut self.ids, system, o.code) else {
                if opts.skip_unsupported_signals {
                    continue;
                }
                return Err(RtcmError::BadField {
                    msg_type: 0,
                    field: "signal",
                    detail: format!("{} {} has no MSM signal ID", s.sat, o.code),
                });
            };
            if sigs.iter().any(|(i, _, _)| *i == sig_id) {
                return Err(RtcmError::BadField {
                    msg_type: 0,
                    field: "signal",
                    detail: format!("{} {} given twice", s.sat, o.code),
                });
            }
            let wl = wavelength_m(system, o.code, s.glo_channel);
            if wl.is_none() && (o.phase_cycles.is_some() || o.doppler_hz.is_some()) {
                return Err(RtcmError::BadField {
                    msg_type: 0,
                    field: "wavelength",
                    detail: format!(
                        "{} {}: no wavelength (GLONASS channel unknown?) for phase/Doppler",
                        s.sat, o.code
                    ),
                });
            }
            sigs.push((sig_id, k, wl));
        }
        // Signal IDs are distinct (checked above).
        sigs.sort_unstable_by_key(|(i, _, _)| *i);
        let sig = |k: usize| &s.signals[k];
        // Rough range: mean pseudorange, else mean phase range, in ms,
        // rounded to 2^-10 ms (sums in ascending signal ID).
        let mean = |f: &dyn Fn(&SignalObs, Option<f64>) -> Option<f64>| {
            let (mut sum, mut n) = (0.0, 0usize);
            for &(_, k, wl) in sigs.iter() {
                if let Some(x) = f(sig(k), wl) {
                    sum += x;
                    n += 1;
                }
            }
            (n > 0).then(|| sum / n as f64)
        };
        let Some(mean_m) =
            mean(&|o, _| o.pseudorange_m).or_else(|| mean(&|o, wl| Some(o.phase_cycles? * wl?)))
        else {
            return Ok(None);
        };
        let rough_units = (mean_m / RANGE_MS_M * 1024.0).round();
        if !(0.0..255.0 * 1024.0).contains(&rough_units) {
            return Err(RtcmError::OutOfRange {
                field: "DF397 rough range",
                value: mean_m,
            });
        }
        let rough_units = rough_units as u32;
        let rough_ms = f64::from(rough_units) / 1024.0;
        // Rough phase range rate: mean of −f_D·λ, whole m/s.
        let rough_rate = match mean(&|o, wl| Some(-o.doppler_hz? * wl?)) {
            Some(mean_rate) if lay.rates => {
                let r = mean_rate.round();
                if r.abs() >= 8191.0 || !r.is_finite() {
                    return Err(RtcmError::OutOfRange {
                        field: "DF399 rough phase range rate",
                        value: r,
                    });
                }
                Some(r)
            }
            _ => None,
        };
        let ext_info = if system == System::Glonass {
            match s.glo_channel {
                Some(c) if (-7..=6).contains(&c) => (c + 7) as u8,
                Some(c) => {
                    return Err(RtcmError::OutOfRange {
                        field: "GLONASS frequency channel",
                        value: f64::from(c),
                    })
                }
                None => 15,
            }
        } else {
            0
        };
        let cells_start = self.cells.len();
        for &(sig_id, k, wl) in sigs.iter() {
            let o = sig(k);
            let fine_pr = match o.pseudorange_m {
                Some(pr) => fit(
                    if lay.extended {
                        "DF405 fine pseudorange"
                    } else {
                        "DF400 fine pseudorange"
                    },
                    pr / RANGE_MS_M - rough_ms,
                    lay.pr_p2,
                    lay.pr_bits,
                )?,
                None => sentinel(lay.pr_bits),
            };
            let fine_cp = match (o.phase_cycles, wl) {
                (Some(cp), Some(wl)) => fit(
                    if lay.extended {
                        "DF406 fine phase range"
                    } else {
                        "DF401 fine phase range"
                    },
                    cp * wl / RANGE_MS_M - rough_ms,
                    lay.cp_p2,
                    lay.cp_bits,
                )?,
                _ => sentinel(lay.cp_bits),
            };
            let lock_s = if o.loss_of_lock {
                0.0
            } else {
                o.lock_s.unwrap_or(0.0)
            };
            let lock = if lay.extended {
                df407_of_lock_s(lock_s)
            } else {
                u16::from(df402_of_lock_s(lock_s))
            };
            let cnr = match o.cnr_dbhz {
                Some(c) => {
                    let (steps, bits) = if lay.extended { (16.0, 10) } else { (1.0, 6) };
                    let x = (c * steps).round();
                    if !(0.0..f64::from(1u32 << bits)).contains(&x) {
                        return Err(RtcmError::OutOfRange {
                            field: if lay.extended {
                                "DF408 C/N0"
                            } else {
                                "DF403 C/N0"
                            },
                            value: c,
                        });
                    }
                    x as u16
                }
                None => 0,
            };
            let fine_rate = match (rough_rate, o.doppler_hz, wl) {
                (Some(rr), Some(d), Some(wl)) => {
                    let fine = -d * wl - rr;
                    let x = (fine * 1e4).round();
                    if !x.is_finite() || x.abs() >= 16_384.0 {
                        return Err(RtcmError::OutOfRange {
                            field: "DF404 fine phase range rate",
                            value: fine,
                        });
                    }
                    x as i64
                }
                _ => sentinel(15),
            };
            self.cells.push(Cell {
                sig_id,
                fine_pr,
                fine_cp,
                lock,
                half: o.half_cycle,
                cnr,
                fine_rate,
            });
        }
        Ok(Some(SatRecord {
            id,
            rough_int: (rough_units / 1024) as u8,
            rough_mod: (rough_units % 1024) as u16,
            ext_info,
            rough_rate: rough_rate.map_or(-8192, |r| r as i64),
            cells_start,
            cells_end: self.cells.len(),
        }))
    }
}

thread_local! {
    /// The working memory of [`encode_msm_into`] on this thread.
    static ENCODER: RefCell<MsmEncoder> = RefCell::new(MsmEncoder::new());
}

/// As [`encode_msm`], the frames appended to `out` (nothing on error), with
/// no allocation in the steady state (a per-thread [`MsmEncoder`]; `out`
/// grows only when it has to). Gives the number of frames.
pub fn encode_msm_into(
    epoch: &ObsEpoch,
    system: System,
    kind: MsmKind,
    station_id: u16,
    opts: &MsmEncodeOptions,
    out: &mut Vec<u8>,
) -> Result<usize, RtcmError> {
    ENCODER.with(|e| match e.try_borrow_mut() {
        Ok(mut e) => e.encode_into(epoch, system, kind, station_id, opts, out),
        // Only reachable through re-entry on this thread: a fresh encoder.
        Err(_) => MsmEncoder::new().encode_into(epoch, system, kind, station_id, opts, out),
    })
}

/// The frames of a buffer written by [`encode_msm_into`] (complete, in order).
fn split_frames(bytes: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut rest = bytes;
    std::iter::from_fn(move || {
        if rest.len() < 6 {
            return None;
        }
        let len = (usize::from(rest[1] & 0x03) << 8) | usize::from(rest[2]);
        let (frame, tail) = rest.split_at((len + 6).min(rest.len()));
        rest = tail;
        Some(frame)
    })
}

/// Encodes the observations of `system` in `epoch` as MSM4 or MSM7 frames
/// (complete RTCM 3 frames, in order). More than 64 cells are split over
/// several messages, the multiple-message bit set on all but the last (and
/// on the last too when `opts.more_systems_follow`). An epoch without
/// satellites of `system` gives no message. [`encode_msm_into`] appends
/// the same frames to a buffer instead.
pub fn encode_msm(
    epoch: &ObsEpoch,
    system: System,
    kind: MsmKind,
    station_id: u16,
    opts: &MsmEncodeOptions,
) -> Result<Vec<Vec<u8>>, RtcmError> {
    let mut buf = Vec::new();
    encode_msm_into(epoch, system, kind, station_id, opts, &mut buf)?;
    Ok(split_frames(&buf).map(<[u8]>::to_vec).collect())
}

/// As [`encode_msm`], giving the payloads instead of frames.
pub fn encode_msm_payloads(
    epoch: &ObsEpoch,
    system: System,
    kind: MsmKind,
    station_id: u16,
    opts: &MsmEncodeOptions,
) -> Result<Vec<Vec<u8>>, RtcmError> {
    let mut buf = Vec::new();
    encode_msm_into(epoch, system, kind, station_id, opts, &mut buf)?;
    Ok(split_frames(&buf)
        .map(|f| f[3..f.len() - 3].to_vec())
        .collect())
}

fn write_message(
    w: &mut BitWriter,
    head: &Header,
    more: bool,
    sats: &[SatRecord],
    cells: &[Cell],
    lay: &Layout,
    opts: &MsmEncodeOptions,
) -> Result<(), RtcmError> {
    w.u(12, u64::from(head.msg_type));
    w.u(12, u64::from(head.station_id));
    w.u(30, u64::from(head.epoch_ms));
    w.flag(more);
    w.u(3, check_small("DF409 IODS", opts.iods, 3)?);
    w.u(7, 0);
    w.u(
        2,
        check_small("DF411 clock steering", opts.clock_steering, 2)?,
    );
    w.u(
        2,
        check_small("DF412 external clock", opts.external_clock, 2)?,
    );
    w.flag(opts.smoothing);
    w.u(
        3,
        check_small("DF418 smoothing interval", opts.smoothing_interval, 3)?,
    );
    let cells_of = |s: &SatRecord| &cells[s.cells_start..s.cells_end];
    let sat_mask = sats
        .iter()
        .fold(0u64, |m, s| m | (1u64 << (64 - u32::from(s.id))));
    let sig_mask = sats
        .iter()
        .flat_map(|s| cells_of(s).iter())
        .fold(0u32, |m, c| m | (1u32 << (32 - u32::from(c.sig_id))));
    w.u(64, sat_mask);
    w.u(32, u64::from(sig_mask));
    // Cell mask: per satellite, per signal of the message (ascending ID),
    // whether the satellite has it; its cells are in that order.
    for s in sats {
        let mut own = cells_of(s).iter().peekable();
        for id in (1..=32u8).filter(|i| sig_mask >> (32 - u32::from(*i)) & 1 == 1) {
            let has = own.next_if(|c| c.sig_id == id).is_some();
            w.flag(has);
        }
    }
    let all_cells = || sats.iter().flat_map(|s| cells_of(s).iter());
    for s in sats {
        w.u(8, u64::from(s.rough_int));
    }
    if lay.rates {
        for s in sats {
            w.u(4, u64::from(s.ext_info));
        }
    }
    for s in sats {
        w.u(10, u64::from(s.rough_mod));
    }
    if lay.rates {
        for s in sats {
            w.i(14, s.rough_rate);
        }
    }
    for c in all_cells() {
        w.i(lay.pr_bits, c.fine_pr);
    }
    for c in all_cells() {
        w.i(lay.cp_bits, c.fine_cp);
    }
    for c in all_cells() {
        w.u(if lay.extended { 10 } else { 4 }, u64::from(c.lock));
    }
    for c in all_cells() {
        w.flag(c.half);
    }
    for c in all_cells() {
        w.u(if lay.extended { 10 } else { 6 }, u64::from(c.cnr));
    }
    if lay.rates {
        for c in all_cells() {
            w.i(15, c.fine_rate);
        }
    }
    Ok(())
}

/// Phase–range difference beyond which [`PhaseAligner`] starts a new arc,
/// metres (DF401/DF406 hold ±1171 m around the rough range).
const REALIGN_LIMIT_M: f64 = 1000.0;

/// Keeps carrier phases within the MSM phase-range window: receivers (and
/// RINEX files) may carry phases with any integer ambiguity, while an MSM
/// fine phase range must lie within ±1171 m of the rough range. For each
/// continuous arc of a satellite signal the aligner removes one whole number
/// of cycles, chosen at the start of the arc so that phase and pseudorange
/// agree, and keeps it until loss of lock, a gap, or a drift beyond 1000 m
/// (then it starts a new arc and flags loss of lock, with lock time 0, so a
/// rover sees the changed ambiguity as a slip).
#[derive(Debug, Clone, Default)]
pub struct PhaseAligner {
    /// Cycles removed per (satellite, signal), with the epoch last seen.
    offsets: std::collections::BTreeMap<(cnrtk_gnss::Sat, cnrtk_gnss::SignalCode), (f64, GpsTime)>,
}

impl PhaseAligner {
    pub fn new() -> PhaseAligner {
        PhaseAligner::default()
    }

    /// The epoch with its phases shifted by their arcs' whole cycles.
    /// `max_gap_s` is the longest gap that does not end an arc.
    pub fn align(&mut self, epoch: &ObsEpoch, max_gap_s: f64) -> ObsEpoch {
        let mut out = epoch.clone();
        for s in &mut out.sats {
            for o in &mut s.signals {
                let (Some(cp), Some(pr)) = (o.phase_cycles, o.pseudorange_m) else {
                    continue;
                };
                let Some(wl) = wavelength_m(s.sat.system, o.code, s.glo_channel) else {
                    continue;
                };
                let key = (s.sat, o.code);
                let prev = self.offsets.get(&key).copied();
                let keep = prev.filter(|(n, last)| {
                    !o.loss_of_lock
                        && (epoch.time - *last).abs() <= max_gap_s
                        && ((cp - n) * wl - pr).abs() < REALIGN_LIMIT_M
                });
                let n = match keep {
                    Some((n, _)) => n,
                    None => {
                        let n = (cp - pr / wl).round();
                        if prev.is_some_and(|(m, _)| m != n) {
                            o.loss_of_lock = true;
                            o.lock_s = Some(0.0);
                        }
                        n
                    }
                };
                self.offsets.insert(key, (n, epoch.time));
                o.phase_cycles = Some(cp - n);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lock_indicators_invert_the_decoder_tables() {
        for i in 0..=15u8 {
            assert_eq!(df402_of_lock_s(lock_s_df402(i)), i);
        }
        for i in 0..=704u16 {
            let s = lock_s_df407(i).expect("defined");
            assert_eq!(df407_of_lock_s(s), i);
        }
        assert_eq!(df402_of_lock_s(1e9), 15);
        assert_eq!(df407_of_lock_s(1e9), 704);
        assert_eq!(df402_of_lock_s(0.031), 0);
    }

    #[test]
    fn df407_indicator_is_the_largest_whose_lock_time_fits() {
        let by_search = |lock_s: f64| {
            (0..=704u16)
                .rev()
                .find(|&i| lock_s_df407(i).is_some_and(|v| v <= lock_s + 1e-9))
                .unwrap_or(0)
        };
        let mut lock_s = 0.0;
        while lock_s < 80_000.0 {
            assert_eq!(df407_of_lock_s(lock_s), by_search(lock_s), "{lock_s}");
            lock_s = lock_s * 1.013 + 0.000_7;
        }
        for i in 0..=704u16 {
            let s = lock_s_df407(i).expect("defined");
            for x in [s - 1e-6, s - 1e-10, s, s + 1e-10, s + 0.000_999] {
                assert_eq!(df407_of_lock_s(x), by_search(x), "{x}");
            }
        }
        assert_eq!(df407_of_lock_s(-1.0), 0);
        assert_eq!(df407_of_lock_s(f64::NAN), 0);
    }

    #[test]
    fn aligner_keeps_one_offset_per_arc_and_restarts_at_a_slip() {
        use cnrtk_gnss::{Sat, SatObs, SignalObs};
        let code = "1C".parse().expect("code");
        let wl = wavelength_m(System::Gps, code, None).expect("wl");
        let epoch = |t: f64, pr: f64, cp: f64, lol: bool| {
            let mut o = SignalObs::empty(code);
            o.pseudorange_m = Some(pr);
            o.phase_cycles = Some(cp);
            o.lock_s = Some(t);
            o.loss_of_lock = lol;
            ObsEpoch {
                time: GpsTime::new(2010, t),
                station_id: 1,
                sats: vec![SatObs {
                    sat: Sat::new(System::Gps, 3),
                    glo_channel: None,
                    signals: vec![o],
                }],
            }
        };
        let opts = MsmEncodeOptions::default();
        let raw = epoch(10.0, 2.1e7, 1.0e9, false);
        // 1e9 cycles is far from the range: MSM cannot carry it as it is.
        assert!(encode_msm(&raw, System::Gps, MsmKind::Msm7, 1, &opts).is_err());
        let mut a = PhaseAligner::new();
        let e1 = a.align(&raw, 5.0);
        let cp1 = e1.sats[0].signals[0].phase_cycles.expect("cp");
        assert!((cp1 * wl - 2.1e7).abs() < wl);
        assert!(encode_msm(&e1, System::Gps, MsmKind::Msm7, 1, &opts).is_ok());
        // Same arc: the same whole number of cycles is removed.
        let e2 = a.align(
            &epoch(11.0, 2.1e7 + 700.0, 1.0e9 + 700.0 / wl + 0.3, false),
            5.0,
        );
        let cp2 = e2.sats[0].signals[0].phase_cycles.expect("cp");
        assert!((cp2 - cp1 - 700.0 / wl - 0.3).abs() < 1e-6);
        assert!(!e2.sats[0].signals[0].loss_of_lock);
        // After a slip the offset is chosen again.
        let e3 = a.align(&epoch(12.0, 2.1e7, 5.0e8, true), 5.0);
        let cp3 = e3.sats[0].signals[0].phase_cycles.expect("cp");
        assert!((cp3 * wl - 2.1e7).abs() < wl);
        assert!(e3.sats[0].signals[0].loss_of_lock);
    }

    #[test]
    fn epoch_field_uses_each_system_time() {
        let t = GpsTime::new(2010, 3600.0 + 18.0); // Sunday 01:00:18 GPST
        assert_eq!(epoch_field(System::Gps, t).expect("ok"), 3_618_000);
        assert_eq!(epoch_field(System::BeiDou, t).expect("ok"), 3_604_000);
        // 01:00:00 UTC = 04:00:00 Moscow, Sunday (day 0).
        assert_eq!(epoch_field(System::Glonass, t).expect("ok"), 14_400_000);
        assert!(epoch_field(System::Gps, GpsTime::new(2010, 1.0005)).is_err());
    }
}
