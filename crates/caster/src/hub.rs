//! The live stations: for each configured station, a broadcast channel of
//! per-epoch [`Batch`]es (one shared `Arc` per epoch; a rover that falls
//! behind the channel's capacity loses the oldest epochs, it never holds the
//! others back), its counters (bytes, frames, CRC failures, skipped bytes),
//! up/down state, and what is known of it: position (configuration, else the
//! last 1005/1006) and the last 1005/1006 frame, which the `near` mount
//! sends right after switching a rover to this station. Besides the frames
//! as received, a station has one channel per re-encoded format (MSM7,
//! MSM4) that `near` rovers listen to; it is filled only while someone
//! listens ([`crate::batch::Reencoder`]).
//!
//! Relay rovers are not woken per epoch: the station's publisher writes each
//! epoch straight into every relay rover's socket ([`RelaySlot`], one
//! non-blocking `write` each, the `Arc` of the batch shared). Only a rover
//! whose socket cannot take the whole epoch is handed the rest, and the
//! epochs after it (a bounded queue that drops the oldest whole epochs), for
//! its own task to finish within the lag limit — it never holds up the
//! others. From [`FANOUT_MIN_ROVERS`] relay rovers on, one epoch's writes
//! are shared between the publisher and helper threads, one per further
//! core, in chunks taken from one counter.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{SystemTime, UNIX_EPOCH};

use tokio::net::TcpStream;
use tokio::sync::{broadcast, Notify};

use crate::batch::{format_index, Batch};
use crate::config::MsmFormat;

/// Relay rovers of a station from which one epoch's writes are spread
/// over the cores ([`crate::fanout`]); fewer are written by the publisher
/// alone.
const FANOUT_MIN_ROVERS: usize = 512;
/// Relay rovers a writing thread takes at a time.
const FANOUT_CHUNK: usize = 64;

/// Counters of one station (monotonic except `up`).
#[derive(Debug, Default)]
pub struct StationStats {
    pub up: AtomicBool,
    pub bytes: AtomicU64,
    pub frames: AtomicU64,
    pub crc_errors: AtomicU64,
    pub bytes_skipped: AtomicU64,
    pub batches: AtomicU64,
    pub connects: AtomicU64,
    pub disconnects: AtomicU64,
    pub stalls: AtomicU64,
    /// Unix time in ms of the last frame, 0 = never.
    pub last_frame_unix_ms: AtomicU64,
    /// Bytes the publisher wrote into relay rovers' sockets.
    pub relay_bytes: AtomicU64,
}

/// One station as the rovers see it.
#[derive(Debug)]
pub struct StationHandle {
    pub id: String,
    tx: broadcast::Sender<Arc<Batch>>,
    /// Re-encoded streams, by [`crate::batch::FORMATS`] index.
    encoded_tx: [broadcast::Sender<Arc<Batch>>; 2],
    pub stats: StationStats,
    /// ECEF position from the configuration (fixed) or the stream.
    configured_pos_ecef_m: RwLock<Option<[f64; 3]>>,
    learned_pos_ecef_m: RwLock<Option<[f64; 3]>>,
    /// The last 1005/1006 frame received.
    position_frame: Mutex<Option<Arc<[u8]>>>,
    /// Message types seen, with counts (sourcetable format details).
    msg_types: Mutex<BTreeMap<u16, u64>>,
    /// An upload session feeds this station now.
    pub upload_active: AtomicBool,
    /// Relay rovers written to by [`StationHandle::publish`].
    relay: Mutex<Vec<Arc<RelaySlot>>>,
    /// Epochs a relay rover that fell behind may have queued.
    queue_epochs: usize,
}

/// What the publisher did with one epoch for a relay rover.
enum Offer {
    /// Written whole (bytes).
    Sent(usize),
    /// Queued for the rover's task (after this many bytes were written).
    Queued(usize),
    /// The rover is gone.
    Closed,
}

/// [`RelaySlot::state`]: the publisher writes into the socket itself.
const FREE: u8 = 0;
/// The rover's task is finishing earlier epochs: new ones queue.
const BEHIND: u8 = 1;
/// The socket failed or the session ended: nothing more is written.
const CLOSED: u8 = 2;

#[derive(Debug, Default)]
struct SlotQueue {
    /// Epochs with the offset already written (only the first may have one).
    queue: VecDeque<(Arc<Batch>, usize)>,
    /// Whole epochs dropped from a full queue, not yet counted.
    dropped: u64,
}

/// One relay rover's socket as the station's publisher sees it.
///
/// What the publisher reads for a rover that keeps up — the state, the
/// byte counter and the socket — is in the first cache line of the slot,
/// so writing an epoch to it touches one line of the caster's memory
/// (5,000 rovers' slots do not stay in the caches from one epoch to the
/// next). The queue and its lock are used only by a rover that fell
/// behind.
#[derive(Debug)]
#[repr(C, align(64))]
pub struct RelaySlot {
    /// [`FREE`], [`BEHIND`] or [`CLOSED`]; set to `BEHIND` only by the
    /// publisher, back to `FREE` only by the rover's task once its queue
    /// is empty (after its last write).
    state: AtomicU8,
    /// NTRIP 2.0: the chunked form of each batch.
    chunked: bool,
    /// Bytes the publisher wrote into the socket.
    sent: AtomicU64,
    /// The rover's socket; the rover's task reads its GGA lines from it.
    pub stream: TcpStream,
    inner: Mutex<SlotQueue>,
    /// Woken when epochs are queued or the socket failed.
    pub wake: Notify,
}

/// The next thing a relay rover's task must do ([`RelaySlot::next`]).
#[derive(Debug)]
pub enum SlotWork {
    /// Write the rest of this batch from this offset.
    Write(Arc<Batch>, usize),
    /// Nothing queued: the publisher writes again.
    Idle,
    /// The socket failed.
    Closed,
}

impl RelaySlot {
    pub fn new(stream: TcpStream, chunked: bool) -> RelaySlot {
        RelaySlot {
            state: AtomicU8::new(FREE),
            chunked,
            sent: AtomicU64::new(0),
            stream,
            inner: Mutex::new(SlotQueue::default()),
            wake: Notify::new(),
        }
    }

    /// The bytes of a batch this rover gets.
    pub fn bytes_of<'a>(&self, batch: &'a Batch) -> &'a [u8] {
        if self.chunked {
            &batch.chunked
        } else {
            &batch.bytes
        }
    }

    /// Bytes the publisher wrote into this rover's socket.
    pub fn bytes_sent(&self) -> u64 {
        self.sent.load(Ordering::Relaxed)
    }

    /// Bytes the publisher wrote, counted from zero again.
    pub fn take_bytes_sent(&self) -> u64 {
        self.sent.swap(0, Ordering::Relaxed)
    }

    fn offer(&self, batch: &Arc<Batch>, max_queue: usize) -> Offer {
        if self.state.load(Ordering::Acquire) == FREE {
            let bytes = self.bytes_of(batch);
            // One non-blocking `send` on the socket itself (the rover's
            // task waits on the runtime's readiness only after it was
            // handed a rest, and a `WouldBlock` there re-arms it).
            let sent = socket2::SockRef::from(&self.stream).send_with_flags(bytes, SEND_FLAGS);
            let Some(sent) = bytes_taken(sent) else {
                self.close();
                self.wake.notify_one();
                return Offer::Closed;
            };
            self.sent.fetch_add(sent as u64, Ordering::Relaxed);
            if sent == bytes.len() {
                return Offer::Sent(sent);
            }
            return self.queue(batch, sent, max_queue);
        }
        self.queue(batch, 0, max_queue)
    }

    /// Queues (the rest of) an epoch for the rover's task.
    fn queue(&self, batch: &Arc<Batch>, offset: usize, max_queue: usize) -> Offer {
        let Ok(mut q) = self.inner.lock() else {
            return Offer::Closed;
        };
        if self.state.load(Ordering::Acquire) == CLOSED {
            return Offer::Closed;
        }
        if q.queue.len() >= max_queue {
            // Drop the oldest whole epoch (never one partly written).
            let at = usize::from(q.queue.front().is_some_and(|f| f.1 > 0));
            if q.queue.remove(at).is_some() {
                q.dropped += 1;
            }
        }
        q.queue.push_back((batch.clone(), offset));
        self.state.store(BEHIND, Ordering::Release);
        drop(q);
        self.wake.notify_one();
        Offer::Queued(offset)
    }

    /// Takes the next queued epoch; when none is left the publisher writes
    /// again. Also returns the count of epochs dropped since the last call.
    pub fn next(&self) -> (SlotWork, u64) {
        let Ok(mut q) = self.inner.lock() else {
            return (SlotWork::Closed, 0);
        };
        let dropped = std::mem::take(&mut q.dropped);
        if self.state.load(Ordering::Acquire) == CLOSED {
            return (SlotWork::Closed, dropped);
        }
        match q.queue.pop_front() {
            Some((b, off)) => (SlotWork::Write(b, off), dropped),
            None => {
                // After this task's last write: the publisher's next one
                // follows it in the socket.
                self.state.store(FREE, Ordering::Release);
                (SlotWork::Idle, dropped)
            }
        }
    }

    /// Marks the rover gone: the publisher skips it from now on.
    pub fn close(&self) {
        self.state.store(CLOSED, Ordering::Release);
        if let Ok(mut q) = self.inner.lock() {
            q.queue.clear();
        }
    }
}

/// What a non-blocking write into a rover's socket took: a full socket (or
/// an interrupted call) took nothing; `None` is a failed socket.
pub(crate) fn bytes_taken(r: std::io::Result<usize>) -> Option<usize> {
    match r {
        Ok(n) => Some(n),
        Err(e)
            if matches!(
                e.kind(),
                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::Interrupted
            ) =>
        {
            Some(0)
        }
        Err(_) => None,
    }
}

/// `send(2)` flags of the publisher's writes: no `SIGPIPE` for a rover
/// that left (the error is handled).
#[cfg(any(target_os = "linux", target_os = "android"))]
const SEND_FLAGS: i32 = libc::MSG_NOSIGNAL;
#[cfg(not(any(target_os = "linux", target_os = "android")))]
const SEND_FLAGS: i32 = 0;

impl StationHandle {
    /// A station with a broadcast ring of `capacity` batches.
    pub fn new(id: &str, pos_ecef_m: Option<[f64; 3]>, capacity: usize) -> StationHandle {
        let (tx, _) = broadcast::channel(capacity.max(1));
        let encoded_tx = [
            broadcast::channel(capacity.max(1)).0,
            broadcast::channel(capacity.max(1)).0,
        ];
        StationHandle {
            id: id.to_string(),
            tx,
            encoded_tx,
            stats: StationStats::default(),
            configured_pos_ecef_m: RwLock::new(pos_ecef_m),
            learned_pos_ecef_m: RwLock::new(None),
            position_frame: Mutex::new(None),
            msg_types: Mutex::new(BTreeMap::new()),
            upload_active: AtomicBool::new(false),
            relay: Mutex::new(Vec::new()),
            queue_epochs: capacity.max(1),
        }
    }

    /// Adds a relay rover: it gets every epoch published from now on.
    pub fn attach(&self, slot: Arc<RelaySlot>) {
        if let Ok(mut r) = self.relay.lock() {
            r.push(slot);
        }
    }

    /// Removes a relay rover.
    pub fn detach(&self, slot: &Arc<RelaySlot>) {
        slot.close();
        if let Ok(mut r) = self.relay.lock() {
            if let Some(i) = r.iter().position(|s| Arc::ptr_eq(s, slot)) {
                r.swap_remove(i);
            }
        }
    }

    /// Relay rovers attached now.
    pub fn relay_rovers(&self) -> usize {
        self.relay.lock().map(|r| r.len()).unwrap_or(0)
    }

    /// A new receiver of this station's batches (from the next one on).
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Batch>> {
        self.tx.subscribe()
    }

    /// A new receiver of this station's epochs re-encoded as `format`.
    pub fn subscribe_format(&self, format: MsmFormat) -> broadcast::Receiver<Arc<Batch>> {
        self.encoded_tx[format_index(format)].subscribe()
    }

    /// Rovers (and other tasks) listening now: relay rovers, broadcast
    /// receivers of the frames and of the re-encoded streams.
    pub fn receivers(&self) -> usize {
        self.relay_rovers()
            + self.tx.receiver_count()
            + self
                .encoded_tx
                .iter()
                .map(|t| t.receiver_count())
                .sum::<usize>()
    }

    /// Which re-encoded formats have listeners, by
    /// [`crate::batch::FORMATS`] index.
    pub fn formats_listened(&self) -> [bool; 2] {
        [
            self.encoded_tx[0].receiver_count() > 0,
            self.encoded_tx[1].receiver_count() > 0,
        ]
    }

    /// Sends a re-encoded batch to the rovers of `format`.
    pub fn publish_format(&self, format: MsmFormat, batch: Batch) {
        let _ = self.encoded_tx[format_index(format)].send(Arc::new(batch));
    }

    /// Sends a batch to every rover of the station: written into each relay
    /// rover's socket now, and to the broadcast receivers. Returns the bytes
    /// written to relay rovers.
    pub fn publish(&self, batch: Batch) -> u64 {
        self.stats.batches.fetch_add(1, Ordering::Relaxed);
        let batch = Arc::new(batch);
        let mut written = 0u64;
        if let Ok(relay) = self.relay.lock() {
            // Many rovers: the writes are spread over the cores.
            let threads = if relay.len() >= FANOUT_MIN_ROVERS {
                crate::fanout::default_threads()
            } else {
                1
            };
            let counts =
                crate::fanout::for_each(&relay, threads, FANOUT_CHUNK, |slot, n: &mut u64| {
                    match slot.offer(&batch, self.queue_epochs) {
                        Offer::Sent(k) | Offer::Queued(k) => *n += k as u64,
                        Offer::Closed => {}
                    }
                });
            written = counts.iter().sum();
        }
        self.stats.relay_bytes.fetch_add(written, Ordering::Relaxed);
        // No receivers is not an error: nobody listens right now.
        let _ = self.tx.send(batch);
        written
    }

    /// Records one CRC-valid frame.
    pub fn saw_frame(&self, msg_type: u16, raw: &[u8]) {
        self.stats.frames.fetch_add(1, Ordering::Relaxed);
        self.stats
            .last_frame_unix_ms
            .store(unix_ms(), Ordering::Relaxed);
        if let Ok(mut m) = self.msg_types.lock() {
            *m.entry(msg_type).or_insert(0) += 1;
        }
        if matches!(msg_type, 1005 | 1006) {
            if let Ok(mut f) = self.position_frame.lock() {
                *f = Some(raw.into());
            }
            let payload = raw.get(3..raw.len().saturating_sub(3)).unwrap_or(&[]);
            if let Ok(cnrtk_proto::station::StationMessage::Arp(arp)) =
                cnrtk_proto::station::decode(msg_type, payload)
            {
                if let Ok(mut p) = self.learned_pos_ecef_m.write() {
                    *p = Some(arp.pos_ecef_m);
                }
            }
        }
    }

    /// The station's position: configured, else learnt from 1005/1006.
    pub fn pos_ecef_m(&self) -> Option<[f64; 3]> {
        let configured = self.configured_pos_ecef_m.read().ok().and_then(|p| *p);
        configured.or_else(|| self.learned_pos_ecef_m.read().ok().and_then(|p| *p))
    }

    /// Replaces the configured position (reload).
    pub fn set_configured_pos(&self, pos: Option<[f64; 3]>) {
        if let Ok(mut p) = self.configured_pos_ecef_m.write() {
            *p = pos;
        }
    }

    /// The last 1005/1006 frame.
    pub fn position_frame(&self) -> Option<Arc<[u8]>> {
        self.position_frame.lock().ok().and_then(|f| f.clone())
    }

    /// Message types seen so far, ascending, with counts.
    pub fn msg_types(&self) -> Vec<(u16, u64)> {
        self.msg_types
            .lock()
            .map(|m| m.iter().map(|(&k, &v)| (k, v)).collect())
            .unwrap_or_default()
    }

    pub fn is_up(&self) -> bool {
        self.stats.up.load(Ordering::Relaxed)
    }
}

/// Milliseconds since the Unix epoch (wall clock, for status display only).
pub fn unix_ms() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

/// All stations, by id.
#[derive(Debug, Default)]
pub struct Hub {
    stations: RwLock<BTreeMap<String, Arc<StationHandle>>>,
}

impl Hub {
    pub fn get(&self, id: &str) -> Option<Arc<StationHandle>> {
        self.stations.read().ok()?.get(id).cloned()
    }

    /// Every station, by id.
    pub fn all(&self) -> Vec<Arc<StationHandle>> {
        self.stations
            .read()
            .map(|s| s.values().cloned().collect())
            .unwrap_or_default()
    }

    pub fn insert(&self, handle: Arc<StationHandle>) {
        if let Ok(mut s) = self.stations.write() {
            s.insert(handle.id.clone(), handle);
        }
    }

    pub fn remove(&self, id: &str) -> Option<Arc<StationHandle>> {
        self.stations.write().ok()?.remove(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_the_publisher_reads_of_a_slot_is_in_its_first_cache_line() {
        assert_eq!(std::mem::align_of::<RelaySlot>(), 64);
        let hot_end = std::mem::offset_of!(RelaySlot, stream) + std::mem::size_of::<TcpStream>();
        assert!(
            hot_end <= 64,
            "state, counter and socket end at byte {hot_end}"
        );
        assert!(std::mem::offset_of!(RelaySlot, sent) < 64);
    }
}
