//! Process-wide counters and their Prometheus text exposition (format 0.0.4:
//! `# HELP`, `# TYPE`, one sample per line, labels quoted and escaped).
//! Per-message work only counts here; it never logs above `debug`.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::hub::Hub;

/// Counters of the caster as a whole.
#[derive(Debug, Default)]
pub struct Metrics {
    pub connections_accepted: AtomicU64,
    pub connections_refused_limit: AtomicU64,
    pub handshake_errors: AtomicU64,
    pub handshake_timeouts: AtomicU64,
    pub auth_failures: AtomicU64,
    pub auth_rate_limited: AtomicU64,
    pub auth_verifications: AtomicU64,
    pub auth_cache_hits: AtomicU64,
    pub sourcetable_requests: AtomicU64,
    pub unknown_mounts: AtomicU64,
    pub rover_sessions: AtomicU64,
    /// Epoch batches a slow rover skipped (stale data dropped).
    pub rover_epochs_dropped: AtomicU64,
    /// Rovers disconnected for lagging past `rover_max_lag`.
    pub rover_lag_disconnects: AtomicU64,
    pub rover_bytes_sent: AtomicU64,
    pub gga_received: AtomicU64,
    pub gga_malformed: AtomicU64,
    pub near_switches: AtomicU64,
    pub upload_sessions: AtomicU64,
    pub upload_refused: AtomicU64,
    pub reloads: AtomicU64,
    pub reloads_rejected: AtomicU64,
    /// 1 while the file in force has settings a reload cannot apply.
    pub restart_needed: AtomicU64,
}

fn add(counter: &AtomicU64) {
    counter.fetch_add(1, Ordering::Relaxed);
}

impl Metrics {
    pub fn inc(counter: &AtomicU64) {
        add(counter)
    }
}

/// Escapes a label value (backslash, quote, newline).
pub(crate) fn label(v: &str) -> String {
    v.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn header(out: &mut String, name: &str, kind: &str, help: &str) {
    let _ = writeln!(out, "# HELP {name} {help}");
    let _ = writeln!(out, "# TYPE {name} {kind}");
}

/// A Prometheus histogram of durations over the upper bounds `bounds`
/// (seconds): cumulative buckets, count and sum.
#[derive(Debug)]
pub(crate) struct Histogram<const N: usize> {
    bounds: [f64; N],
    buckets: [AtomicU64; N],
    count: AtomicU64,
    sum_us: AtomicU64,
}

impl<const N: usize> Histogram<N> {
    pub(crate) fn new(bounds: [f64; N]) -> Histogram<N> {
        Histogram {
            bounds,
            buckets: std::array::from_fn(|_| AtomicU64::new(0)),
            count: AtomicU64::new(0),
            sum_us: AtomicU64::new(0),
        }
    }

    pub(crate) fn observe(&self, d: std::time::Duration) {
        let s = d.as_secs_f64();
        for (b, le) in self.buckets.iter().zip(self.bounds) {
            if s <= le {
                add(b);
            }
        }
        add(&self.count);
        self.sum_us
            .fetch_add(d.as_micros() as u64, Ordering::Relaxed);
    }

    /// Adds many samples at once (one atomic add per bucket, not per
    /// sample: for the per-epoch batch of a worker thread).
    pub(crate) fn observe_all(&self, samples: &[std::time::Duration]) {
        if samples.is_empty() {
            return;
        }
        let mut counts = [0u64; N];
        let mut sum_us = 0u64;
        for d in samples {
            let s = d.as_secs_f64();
            for (c, le) in counts.iter_mut().zip(self.bounds) {
                *c += u64::from(s <= le);
            }
            sum_us += d.as_micros() as u64;
        }
        for (b, c) in self.buckets.iter().zip(counts) {
            b.fetch_add(c, Ordering::Relaxed);
        }
        self.count
            .fetch_add(samples.len() as u64, Ordering::Relaxed);
        self.sum_us.fetch_add(sum_us, Ordering::Relaxed);
    }

    /// The histogram with its HELP and TYPE lines.
    pub(crate) fn render(&self, out: &mut String, name: &str, help: &str) {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        header(out, name, "histogram", help);
        for (b, le) in self.buckets.iter().zip(self.bounds) {
            let _ = writeln!(out, "{name}_bucket{{le=\"{le}\"}} {}", g(b));
        }
        let count = g(&self.count);
        let _ = writeln!(out, "{name}_bucket{{le=\"+Inf\"}} {count}");
        let _ = writeln!(out, "{name}_sum {}", g(&self.sum_us) as f64 / 1e6);
        let _ = writeln!(out, "{name}_count {count}");
    }
}

/// One unlabelled counter with its HELP and TYPE lines.
pub(crate) fn counter(out: &mut String, name: &str, help: &str, value: u64) {
    header(out, name, "counter", help);
    let _ = writeln!(out, "{name} {value}");
}

/// Renders all metrics. `rovers_per_mount` is (mount, count).
pub fn render(m: &Metrics, hub: &Hub, rovers_per_mount: &[(String, u64)]) -> String {
    let mut out = String::with_capacity(4096);
    let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
    let counters: [(&str, &str, &AtomicU64); 21] = [
        (
            "cnrtk_connections_accepted_total",
            "TCP connections accepted on the NTRIP listeners",
            &m.connections_accepted,
        ),
        (
            "cnrtk_connections_refused_total",
            "connections refused by a connection limit",
            &m.connections_refused_limit,
        ),
        (
            "cnrtk_handshake_errors_total",
            "NTRIP requests that could not be parsed or were too large",
            &m.handshake_errors,
        ),
        (
            "cnrtk_handshake_timeouts_total",
            "NTRIP requests not finished within the handshake timeout",
            &m.handshake_timeouts,
        ),
        (
            "cnrtk_auth_failures_total",
            "logins refused (wrong user or password)",
            &m.auth_failures,
        ),
        (
            "cnrtk_auth_rate_limited_total",
            "logins refused without checking because the address failed too often",
            &m.auth_rate_limited,
        ),
        (
            "cnrtk_auth_verifications_total",
            "argon2id verifications run",
            &m.auth_verifications,
        ),
        (
            "cnrtk_auth_cache_hits_total",
            "logins accepted from the cache of verified credentials",
            &m.auth_cache_hits,
        ),
        (
            "cnrtk_sourcetable_requests_total",
            "sourcetables sent",
            &m.sourcetable_requests,
        ),
        (
            "cnrtk_unknown_mount_requests_total",
            "requests for a mount that does not exist",
            &m.unknown_mounts,
        ),
        (
            "cnrtk_rover_sessions_total",
            "rover sessions started",
            &m.rover_sessions,
        ),
        (
            "cnrtk_rover_epochs_dropped_total",
            "epochs a slow rover skipped (stale data dropped)",
            &m.rover_epochs_dropped,
        ),
        (
            "cnrtk_rover_lag_disconnects_total",
            "rovers disconnected for lagging past rover_max_lag",
            &m.rover_lag_disconnects,
        ),
        (
            "cnrtk_rover_bytes_sent_total",
            "bytes of RTCM sent to rovers",
            &m.rover_bytes_sent,
        ),
        (
            "cnrtk_gga_received_total",
            "GGA sentences received from rovers",
            &m.gga_received,
        ),
        (
            "cnrtk_gga_malformed_total",
            "malformed GGA sentences received from rovers",
            &m.gga_malformed,
        ),
        (
            "cnrtk_near_switches_total",
            "near-mount rovers switched to another station",
            &m.near_switches,
        ),
        (
            "cnrtk_upload_sessions_total",
            "station uploads accepted",
            &m.upload_sessions,
        ),
        (
            "cnrtk_upload_refused_total",
            "station uploads refused",
            &m.upload_refused,
        ),
        (
            "cnrtk_reloads_total",
            "configuration reloads applied",
            &m.reloads,
        ),
        (
            "cnrtk_reloads_rejected_total",
            "configuration reloads rejected (invalid file)",
            &m.reloads_rejected,
        ),
    ];
    let stations = hub.all();
    // Relay rovers' bytes are counted per station by its publisher.
    let relay_bytes: u64 = stations
        .iter()
        .map(|s| s.stats.relay_bytes.load(Ordering::Relaxed))
        .sum();
    for (name, help, c) in counters {
        header(&mut out, name, "counter", help);
        let extra = if std::ptr::eq(c, &m.rover_bytes_sent) {
            relay_bytes
        } else {
            0
        };
        let _ = writeln!(out, "{name} {}", g(c) + extra);
    }

    type Field = fn(&crate::hub::StationStats) -> &AtomicU64;
    let per_station: [(&str, &str, &str, Field); 7] = [
        (
            "cnrtk_station_bytes_total",
            "counter",
            "bytes received from the station",
            |s| &s.bytes,
        ),
        (
            "cnrtk_station_frames_total",
            "counter",
            "CRC-valid RTCM frames received",
            |s| &s.frames,
        ),
        (
            "cnrtk_station_crc_errors_total",
            "counter",
            "RTCM frame candidates with a bad CRC",
            |s| &s.crc_errors,
        ),
        (
            "cnrtk_station_bytes_skipped_total",
            "counter",
            "bytes that were not part of a valid frame",
            |s| &s.bytes_skipped,
        ),
        (
            "cnrtk_station_epochs_total",
            "counter",
            "epoch batches broadcast",
            |s| &s.batches,
        ),
        (
            "cnrtk_station_connects_total",
            "counter",
            "times the station's source connected",
            |s| &s.connects,
        ),
        (
            "cnrtk_station_stalls_total",
            "counter",
            "times the station's source went silent past stall_timeout",
            |s| &s.stalls,
        ),
    ];
    header(
        &mut out,
        "cnrtk_config_restart_needed",
        "gauge",
        "1 when the configuration in force has changes that take effect only after a restart",
    );
    let _ = writeln!(out, "cnrtk_config_restart_needed {}", g(&m.restart_needed));
    header(
        &mut out,
        "cnrtk_station_up",
        "gauge",
        "1 when the station delivers data",
    );
    for s in &stations {
        let _ = writeln!(
            out,
            "cnrtk_station_up{{station=\"{}\"}} {}",
            label(&s.id),
            u8::from(s.is_up())
        );
    }
    header(
        &mut out,
        "cnrtk_stations_up",
        "gauge",
        "stations delivering data",
    );
    let _ = writeln!(
        out,
        "cnrtk_stations_up {}",
        stations.iter().filter(|s| s.is_up()).count()
    );
    for (name, kind, help, f) in per_station {
        header(&mut out, name, kind, help);
        for s in &stations {
            let _ = writeln!(
                out,
                "{name}{{station=\"{}\"}} {}",
                label(&s.id),
                g(f(&s.stats))
            );
        }
    }
    header(
        &mut out,
        "cnrtk_rovers",
        "gauge",
        "rovers connected, per mount",
    );
    for (mount, n) in rovers_per_mount {
        let _ = writeln!(out, "cnrtk_rovers{{mount=\"{}\"}} {n}", label(mount));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hub::StationHandle;
    use std::sync::Arc;

    #[test]
    fn a_batch_of_samples_renders_as_the_samples_one_by_one() {
        use std::time::Duration;
        let bounds = [0.001, 0.01, 0.1, 1.0];
        let samples: Vec<Duration> = [0.0005, 0.001, 0.004, 0.02, 0.5, 2.0, 0.0999]
            .iter()
            .map(|s| Duration::from_secs_f64(*s))
            .collect();
        let one = Histogram::new(bounds);
        for d in &samples {
            one.observe(*d);
        }
        let batch = Histogram::new(bounds);
        batch.observe_all(&samples[..3]);
        batch.observe_all(&[]);
        batch.observe_all(&samples[3..]);
        let (mut a, mut b) = (String::new(), String::new());
        one.render(&mut a, "x_seconds", "x");
        batch.render(&mut b, "x_seconds", "x");
        assert_eq!(a, b);
        assert!(a.contains("x_seconds_bucket{le=\"0.01\"} 3\n"), "{a}");
        assert!(a.contains("x_seconds_count 7\n"), "{a}");
    }

    #[test]
    fn renders_station_and_mount_labels() {
        let m = Metrics::default();
        Metrics::inc(&m.auth_failures);
        let hub = Hub::default();
        hub.insert(Arc::new(StationHandle::new("GA\"RR", None, 4)));
        let text = render(&m, &hub, &[("M1".to_string(), 3)]);
        assert!(text.contains("cnrtk_auth_failures_total 1\n"));
        assert!(text.contains("cnrtk_station_up{station=\"GA\\\"RR\"} 0\n"));
        assert!(text.contains("cnrtk_rovers{mount=\"M1\"} 3\n"));
        for line in text.lines().filter(|l| !l.starts_with('#')) {
            let value = line.rsplit(' ').next().expect("a value");
            assert!(value.parse::<f64>().is_ok(), "bad sample line {line:?}");
        }
    }
}
