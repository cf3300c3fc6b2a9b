//! Grouping a station's CRC-valid RTCM 3 frames into per-epoch batches, so
//! that each rover gets one write per epoch. An epoch ends with the
//! observation message whose "multiple message" bit is clear (MSM DF393,
//! legacy 1001–1004/1009–1012 synchronous GNSS flag DF005, RTCM 10403.3
//! §3.5.2 and §3.5.16); messages outside an epoch (ephemerides, 1005/1006,
//! 1033...) are flushed as soon as the bytes read so far are used up, and a
//! started epoch whose end never comes is flushed by the caller after a short
//! idle time. Nothing here waits for more source data than that.
//!
//! [`Reencoder`] makes the stream of a `near` mount from a station's frames:
//! observation messages (MSM1–7, legacy 1001–1004/1009–1012) are decoded into
//! epochs by cnrtk-proto's `RtcmDecoder` and written again as MSM7 or MSM4
//! (RTCM 10403.3 §3.5.12, `msm_encode`), one message per system with DF393
//! set on all but the last; ephemerides (1019, 1020, 1042, 1044–1046) and
//! station messages (1005–1008, 1033, 1230) pass through unchanged, and the
//! station's last 1005/1006 is added when the stream carried none for
//! [`POSITION_EVERY`].

use std::sync::Arc;
use std::time::{Duration, Instant};

use cnrtk_gnss::time::Calendar;
use cnrtk_gnss::{GpsTime, ObsEpoch, System};
use cnrtk_proto::bits::BitReader;
use cnrtk_proto::chunked::encode_chunk;
use cnrtk_proto::frame::Frame;
use cnrtk_proto::legacy::is_legacy;
use cnrtk_proto::message::{is_ephemeris, is_station, DecodedItem, RtcmDecoder, TimeReference};
use cnrtk_proto::msm::{msm_type, MsmKind};
use cnrtk_proto::msm_encode::{encode_msm, MsmEncodeOptions, PhaseAligner};

use crate::config::MsmFormat;

/// One batch of whole frames as broadcast to the rovers of a station.
#[derive(Debug)]
pub struct Batch {
    /// The frames, back to back, exactly as received.
    pub bytes: Arc<[u8]>,
    /// The same bytes as one HTTP chunk (for NTRIP 2.0 rovers).
    pub chunked: Arc<[u8]>,
    /// When the last frame of the batch was read from the source.
    pub received: Instant,
    /// Number of frames.
    pub frames: u32,
    /// Whether the batch holds 1005/1006 (a station position).
    pub has_position: bool,
}

impl Batch {
    /// A batch of `bytes` (whole frames) received at `received`.
    pub fn new(bytes: Vec<u8>, frames: u32, has_position: bool, received: Instant) -> Batch {
        let mut chunked = Vec::with_capacity(bytes.len() + 12);
        encode_chunk(&bytes, &mut chunked);
        Batch {
            bytes: bytes.into(),
            chunked: chunked.into(),
            received,
            frames,
            has_position,
        }
    }
}

/// Whether an observation frame closes its epoch: `Some(true)` when its
/// multiple-message / synchronous flag is clear, `Some(false)` when more
/// messages of the epoch follow, `None` for a message that is not an
/// observation message (or too short to tell).
pub fn closes_epoch(msg_type: u16, payload: &[u8]) -> Option<bool> {
    // Bit offset of the flag: MSM and GPS legacy: 12 + 12 + 30; GLONASS
    // legacy: 12 + 12 + 27.
    let offset = if msm_type(msg_type).is_some() || matches!(msg_type, 1001..=1004) {
        54
    } else if is_legacy(msg_type) {
        51
    } else {
        return None;
    };
    let mut r = BitReader::new(payload);
    r.skip(offset).ok()?;
    let more = r.flag().ok()?;
    Some(!more)
}

/// Collects frames and says when a batch is complete.
#[derive(Debug, Default)]
pub struct EpochBatcher {
    pending: Vec<u8>,
    frames: u32,
    has_position: bool,
    /// An observation message with the multiple-message bit set was the last
    /// observation seen: the epoch is still open.
    open_epoch: bool,
}

impl EpochBatcher {
    pub fn new() -> EpochBatcher {
        EpochBatcher::default()
    }

    /// Adds one whole frame; returns a batch when this frame ends an epoch.
    pub fn push(&mut self, msg_type: u16, raw: &[u8], now: Instant) -> Option<Batch> {
        let payload = raw.get(3..raw.len().saturating_sub(3)).unwrap_or(&[]);
        self.pending.extend_from_slice(raw);
        self.frames += 1;
        if matches!(msg_type, 1005 | 1006) {
            self.has_position = true;
        }
        match closes_epoch(msg_type, payload) {
            Some(true) => {
                self.open_epoch = false;
                self.take(now)
            }
            Some(false) => {
                self.open_epoch = true;
                None
            }
            None => None,
        }
    }

    /// Called when the bytes read so far are used up: returns what is
    /// pending unless an epoch is still open (then the caller waits a short
    /// idle time and calls [`EpochBatcher::flush`]).
    pub fn end_of_read(&mut self, now: Instant) -> Option<Batch> {
        if self.open_epoch {
            None
        } else {
            self.take(now)
        }
    }

    /// Whether frames of an open epoch are held.
    pub fn holds_open_epoch(&self) -> bool {
        self.open_epoch && !self.pending.is_empty()
    }

    /// Returns whatever is pending (idle timeout, end of stream).
    pub fn flush(&mut self, now: Instant) -> Option<Batch> {
        self.open_epoch = false;
        self.take(now)
    }

    fn take(&mut self, now: Instant) -> Option<Batch> {
        if self.pending.is_empty() {
            return None;
        }
        let bytes = std::mem::take(&mut self.pending);
        let batch = Batch::new(bytes, self.frames, self.has_position, now);
        self.frames = 0;
        self.has_position = false;
        Some(batch)
    }
}

/// Longest a re-encoded stream goes without the station's 1005/1006.
pub const POSITION_EVERY: Duration = Duration::from_secs(10);
/// Longest gap that keeps a phase arc when re-encoding, seconds.
const ARC_GAP_S: f64 = 30.0;

/// The formats a station's frames are re-encoded to, in index order.
pub const FORMATS: [MsmFormat; 2] = [MsmFormat::Msm7, MsmFormat::Msm4];

/// Index of a format in [`FORMATS`].
pub fn format_index(format: MsmFormat) -> usize {
    match format {
        MsmFormat::Msm7 => 0,
        MsmFormat::Msm4 => 1,
    }
}

fn msm_kind(format: MsmFormat) -> MsmKind {
    match format {
        MsmFormat::Msm7 => MsmKind::Msm7,
        MsmFormat::Msm4 => MsmKind::Msm4,
    }
}

/// The wall clock as GPST, a first guess of the data's week (the decoder
/// replaces it by the first Galileo or BeiDou ephemeris time).
pub fn wall_clock_gpst() -> GpsTime {
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    match GpsTime::from_calendar(Calendar::new(1970, 1, 1, 0, 0, 0.0)) {
        Ok(epoch) => {
            let utc = epoch.add_s(unix_s);
            utc.add_s(f64::from(utc.leap_seconds()))
        }
        Err(_) => GpsTime::new(2000, 0.0),
    }
}

/// One re-encoded output being collected.
#[derive(Debug, Default)]
struct Pending {
    bytes: Vec<u8>,
    frames: u32,
    has_position: bool,
}

/// Re-encodes a station's frames as MSM7 / MSM4 streams (see the module
/// notes). Sans-I/O: frames in, batches out; `now` is passed in.
#[derive(Debug)]
pub struct Reencoder {
    decoder: RtcmDecoder,
    aligner: PhaseAligner,
    out: [Pending; 2],
    /// When the stream last carried (or was given) a 1005/1006.
    last_position: Option<Instant>,
    /// Observation messages decoded, epochs written, encoding failures.
    pub epochs: u64,
    pub encode_errors: u64,
}

impl Default for Reencoder {
    fn default() -> Reencoder {
        Reencoder::new()
    }
}

impl Reencoder {
    pub fn new() -> Reencoder {
        Reencoder {
            decoder: RtcmDecoder::new(TimeReference::Guess(wall_clock_gpst())),
            aligner: PhaseAligner::new(),
            out: Default::default(),
            last_position: None,
            epochs: 0,
            encode_errors: 0,
        }
    }

    /// Adds one CRC-valid frame; `active[i]` says whether [`FORMATS`]`[i]`
    /// is listened to (only those are written).
    pub fn push(&mut self, frame: &Frame, active: [bool; 2], now: Instant) {
        let t = frame.msg_type;
        if is_ephemeris(t) || is_station(t) {
            if matches!(t, 1005 | 1006) {
                self.last_position = Some(now);
            }
            // Ephemerides also feed the decoder (GLONASS channels, week).
            if is_ephemeris(t) {
                self.decoder.push_frame(frame);
            }
            for (i, o) in self.out.iter_mut().enumerate() {
                if active[i] {
                    o.bytes.extend_from_slice(&frame.raw);
                    o.frames += 1;
                    o.has_position |= matches!(t, 1005 | 1006);
                }
            }
        } else if msm_type(t).is_some() || is_legacy(t) {
            self.decoder.push_frame(frame);
        }
        self.drain(active);
    }

    /// Ends a batch of the source (its epoch is complete): returns the
    /// re-encoded batch of each active format (`None` where nothing was
    /// written). `position` is the station's last 1005/1006, added when the
    /// stream has not carried one for [`POSITION_EVERY`].
    pub fn finish(
        &mut self,
        active: [bool; 2],
        position: Option<&[u8]>,
        received: Instant,
    ) -> [Option<Batch>; 2] {
        self.decoder.flush();
        self.drain(active);
        let due = self
            .last_position
            .is_none_or(|t| received.duration_since(t) >= POSITION_EVERY);
        let has_obs = self.out.iter().any(|o| o.frames > 0);
        if let (true, true, Some(frame)) = (due, has_obs, position) {
            self.last_position = Some(received);
            for (i, o) in self.out.iter_mut().enumerate() {
                if active[i] && !o.has_position {
                    o.bytes.extend_from_slice(frame);
                    o.frames += 1;
                    o.has_position = true;
                }
            }
        }
        let mut batches = [None, None];
        for (i, o) in self.out.iter_mut().enumerate() {
            let p = std::mem::take(o);
            if !p.bytes.is_empty() {
                batches[i] = Some(Batch::new(p.bytes, p.frames, p.has_position, received));
            }
        }
        batches
    }

    fn drain(&mut self, active: [bool; 2]) {
        while let Some(item) = self.decoder.next_item() {
            if let DecodedItem::Epoch(epoch) = item {
                self.epochs += 1;
                let aligned = self.aligner.align(&epoch, ARC_GAP_S);
                for (i, format) in FORMATS.iter().enumerate() {
                    if active[i] {
                        self.encode(&aligned, *format, i);
                    }
                }
            }
        }
    }

    fn encode(&mut self, epoch: &ObsEpoch, format: MsmFormat, index: usize) {
        let mut systems: Vec<System> = epoch.sats.iter().map(|s| s.sat.system).collect();
        systems.dedup();
        let last = systems.len().saturating_sub(1);
        for (k, system) in systems.into_iter().enumerate() {
            let opts = MsmEncodeOptions {
                more_systems_follow: k < last,
                ..MsmEncodeOptions::default()
            };
            match encode_msm(epoch, system, msm_kind(format), epoch.station_id, &opts) {
                Ok(frames) => {
                    let o = &mut self.out[index];
                    for f in frames {
                        o.bytes.extend_from_slice(&f);
                        o.frames += 1;
                    }
                }
                Err(_) => self.encode_errors += 1,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cnrtk_proto::bits::BitWriter;
    use cnrtk_proto::frame::encode_frame;

    fn msm_frame(msg_type: u16, more: bool) -> Vec<u8> {
        let mut w = BitWriter::new();
        w.u(12, u64::from(msg_type));
        w.u(12, 7);
        w.u(30, 123_000);
        w.flag(more);
        w.u(3 + 7 + 2 + 2 + 1 + 3, 0);
        w.u(64, 0);
        w.u(32, 0);
        encode_frame(&w.into_bytes()).expect("small payload")
    }

    #[test]
    fn batch_ends_at_msm_with_multiple_message_bit_clear() {
        let now = Instant::now();
        let mut b = EpochBatcher::new();
        let f1 = msm_frame(1077, true);
        let f2 = msm_frame(1087, true);
        let f3 = msm_frame(1097, false);
        assert!(b.push(1077, &f1, now).is_none());
        assert!(b.push(1087, &f2, now).is_none());
        assert!(b.end_of_read(now).is_none(), "open epoch must be held");
        let batch = b.push(1097, &f3, now).expect("epoch closed");
        assert_eq!(batch.frames, 3);
        assert_eq!(&batch.bytes[..], &[f1, f2, f3].concat()[..]);
        assert!(b.flush(now).is_none());
    }

    #[test]
    fn non_observation_frames_flush_at_end_of_read() {
        let now = Instant::now();
        let mut b = EpochBatcher::new();
        let eph = encode_frame(&[0x3F, 0xB0, 0, 0]).expect("payload"); // 1019
        assert!(b.push(1019, &eph, now).is_none());
        let batch = b.end_of_read(now).expect("flushed");
        assert_eq!(&batch.bytes[..], &eph[..]);
        // The chunked form is one HTTP chunk of the same bytes.
        let head = format!("{:x}\r\n", eph.len());
        assert!(batch.chunked.starts_with(head.as_bytes()));
        assert!(batch.chunked.ends_with(b"\r\n"));
    }

    #[test]
    fn legacy_flags_are_read_at_their_offsets() {
        let mut w = BitWriter::new();
        w.u(12, 1004);
        w.u(12, 1);
        w.u(30, 0);
        w.flag(true);
        w.u(20, 0);
        assert_eq!(closes_epoch(1004, &w.into_bytes()), Some(false));
        let mut w = BitWriter::new();
        w.u(12, 1012);
        w.u(12, 1);
        w.u(27, 0);
        w.flag(false);
        w.u(20, 0);
        assert_eq!(closes_epoch(1012, &w.into_bytes()), Some(true));
        assert_eq!(closes_epoch(1005, &[0; 20]), None);
    }
}
