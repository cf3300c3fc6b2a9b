//! Book-keeping of live connections: the limits on connections in total,
//! per address and per user (RAII guards release a slot when a session
//! ends), and the registry of rover and upload sessions that `/status` lists
//! and a configuration reload walks to end the sessions it invalidates.

use std::collections::{BTreeMap, HashMap};
use std::net::{IpAddr, SocketAddr};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, OnceLock, Weak};

use tokio_util::sync::CancellationToken;

use crate::hub::RelaySlot;

/// Connection counters; `try_*` take a slot and return a guard.
#[derive(Debug, Default)]
pub struct ConnCounters {
    total: AtomicUsize,
    per_addr: Mutex<HashMap<IpAddr, u32>>,
    per_user: Mutex<HashMap<String, u32>>,
}

/// Releases a total + per-address slot on drop.
#[derive(Debug)]
pub struct ConnGuard {
    counters: Arc<ConnCounters>,
    addr: IpAddr,
}

impl Drop for ConnGuard {
    fn drop(&mut self) {
        self.counters.total.fetch_sub(1, Ordering::Relaxed);
        if let Ok(mut m) = self.counters.per_addr.lock() {
            if let Some(n) = m.get_mut(&self.addr) {
                *n -= 1;
                if *n == 0 {
                    m.remove(&self.addr);
                }
            }
        }
    }
}

/// Releases a per-user slot on drop.
#[derive(Debug)]
pub struct UserGuard {
    counters: Arc<ConnCounters>,
    user: String,
}

impl Drop for UserGuard {
    fn drop(&mut self) {
        if let Ok(mut m) = self.counters.per_user.lock() {
            if let Some(n) = m.get_mut(&self.user) {
                *n -= 1;
                if *n == 0 {
                    m.remove(&self.user);
                }
            }
        }
    }
}

impl ConnCounters {
    /// A connection from `addr`, if under both limits.
    pub fn try_connection(
        self: &Arc<Self>,
        addr: IpAddr,
        max_total: u32,
        max_per_addr: u32,
    ) -> Option<ConnGuard> {
        let mut m = self.per_addr.lock().ok()?;
        if self.total.load(Ordering::Relaxed) >= max_total as usize {
            return None;
        }
        let n = m.entry(addr).or_insert(0);
        if *n >= max_per_addr {
            if *n == 0 {
                m.remove(&addr);
            }
            return None;
        }
        *n += 1;
        self.total.fetch_add(1, Ordering::Relaxed);
        Some(ConnGuard {
            counters: self.clone(),
            addr,
        })
    }

    /// A session of `user`, if under `max`.
    pub fn try_user(self: &Arc<Self>, user: &str, max: u32) -> Option<UserGuard> {
        let mut m = self.per_user.lock().ok()?;
        let n = m.entry(user.to_string()).or_insert(0);
        if *n >= max {
            if *n == 0 {
                m.remove(user);
            }
            return None;
        }
        *n += 1;
        Some(UserGuard {
            counters: self.clone(),
            user: user.to_string(),
        })
    }

    /// Open connections.
    pub fn total(&self) -> usize {
        self.total.load(Ordering::Relaxed)
    }
}

/// What a session is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SessionKind {
    Rover { user: String, mount: String },
    Upload { station: String },
}

/// One live session.
#[derive(Debug)]
pub struct SessionInfo {
    pub kind: SessionKind,
    pub peer: SocketAddr,
    pub started_unix_ms: u64,
    /// Bytes sent (rover) or received (upload), but for what a relay
    /// rover's publisher wrote ([`SessionInfo::bytes_sent`] adds it).
    pub bytes: AtomicU64,
    /// A relay rover's slot, while the session lives.
    pub relay: OnceLock<Weak<RelaySlot>>,
    /// The station a rover is served from now.
    pub station: Mutex<Option<String>>,
    /// Ends this session (reload, shutdown).
    pub kick: CancellationToken,
}

impl SessionInfo {
    /// A session starting now, with nothing sent or received yet; `kick`
    /// ends it.
    pub fn new(
        kind: SessionKind,
        peer: SocketAddr,
        station: Option<String>,
        kick: CancellationToken,
    ) -> SessionInfo {
        SessionInfo {
            kind,
            peer,
            started_unix_ms: crate::hub::unix_ms(),
            bytes: AtomicU64::new(0),
            relay: OnceLock::new(),
            station: Mutex::new(station),
            kick,
        }
    }
}

/// All live sessions by id.
#[derive(Debug, Default)]
pub struct Sessions {
    next_id: AtomicU64,
    map: Mutex<BTreeMap<u64, Arc<SessionInfo>>>,
}

/// Removes its session from the registry on drop.
#[derive(Debug)]
pub struct SessionGuard {
    sessions: Arc<Sessions>,
    id: u64,
    pub info: Arc<SessionInfo>,
}

impl Drop for SessionGuard {
    fn drop(&mut self) {
        if let Ok(mut m) = self.sessions.map.lock() {
            m.remove(&self.id);
        }
    }
}

impl SessionInfo {
    /// Bytes sent (rover) or received (upload) so far.
    pub fn bytes_sent(&self) -> u64 {
        let relay = self
            .relay
            .get()
            .and_then(Weak::upgrade)
            .map_or(0, |s| s.bytes_sent());
        self.bytes.load(Ordering::Relaxed) + relay
    }
}

impl Sessions {
    pub fn register(self: &Arc<Self>, info: SessionInfo) -> SessionGuard {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let info = Arc::new(info);
        if let Ok(mut m) = self.map.lock() {
            m.insert(id, info.clone());
        }
        SessionGuard {
            sessions: self.clone(),
            id,
            info,
        }
    }

    /// Every live session.
    pub fn all(&self) -> Vec<Arc<SessionInfo>> {
        self.map
            .lock()
            .map(|m| m.values().cloned().collect())
            .unwrap_or_default()
    }

    /// Rovers per mount.
    pub fn rovers_per_mount(&self) -> BTreeMap<String, u64> {
        let mut out = BTreeMap::new();
        for s in self.all() {
            if let SessionKind::Rover { mount, .. } = &s.kind {
                *out.entry(mount.clone()).or_insert(0) += 1;
            }
        }
        out
    }

    /// Ends every session for which `kick` says so; returns how many.
    pub fn kick_where(&self, kick: impl Fn(&SessionKind) -> bool) -> usize {
        let mut n = 0;
        for s in self.all() {
            if kick(&s.kind) {
                s.kick.cancel();
                n += 1;
            }
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_release_slots_on_drop() {
        let c = Arc::new(ConnCounters::default());
        let a: IpAddr = "10.0.0.1".parse().expect("ip");
        let b: IpAddr = "10.0.0.2".parse().expect("ip");
        let g1 = c.try_connection(a, 3, 2).expect("first");
        let _g2 = c.try_connection(a, 3, 2).expect("second");
        assert!(c.try_connection(a, 3, 2).is_none(), "per-address limit");
        let _g3 = c.try_connection(b, 3, 2).expect("other address");
        assert!(c.try_connection(b, 3, 2).is_none(), "total limit");
        drop(g1);
        assert!(c.try_connection(a, 3, 2).is_some());
        let u1 = c.try_user("u", 1).expect("user slot");
        assert!(c.try_user("u", 1).is_none());
        drop(u1);
        assert!(c.try_user("u", 1).is_some());
    }
}
