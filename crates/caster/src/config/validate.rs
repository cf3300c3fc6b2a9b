//! From TOML text to a validated [`Config`]: parse with spans, deserialize
//! each section and each `[[item]]` on its own (so one bad item does not hide
//! the problems of the others), then check values and cross-references,
//! collecting every problem.

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use serde::de::DeserializeOwned;
use toml::de::{DeTable, DeValue, ValueDeserializer};
use toml::Spanned;

use super::problem::{Problem, ProblemKind, Section};
use super::raw::*;
use super::secret::{PasswordHash, Secret};
use super::source::{
    is_name, parse_host_port, parse_ntrip_url, FileSource, NtripSource, NtripVersion, Source,
    TcpSource, UploadAuth, UploadSource,
};
use super::*;

const TOP_LEVEL_KEYS: &str =
    "`caster`, `admin`, `limits`, `engine`, `log`, `station`, `network`, `mount`, `user`";

/// Default `gga_interval_s` of an NTRIP source with `gga = true`, seconds.
pub(super) const DEFAULT_GGA_INTERVAL_S: f64 = 10.0;

/// Default `dwell_s` of a `near` mount, seconds.
pub(super) const DEFAULT_NEAR_DWELL_S: f64 = 30.0;
/// Defaults of a `vrs` mount's network handover and 1006 interval.
pub(super) const DEFAULT_VRS_SWITCH_MARGIN_M: f64 = 5000.0;
pub(super) const DEFAULT_VRS_DWELL_S: f64 = 60.0;
pub(super) const DEFAULT_VRS_ARP_INTERVAL_S: f64 = 10.0;

/// Default NTRIP listener.
pub(super) const DEFAULT_LISTEN: &str = "0.0.0.0:2101";

/// Earth-surface band for `position_ecef_m` plausibility, metres from the centre.
const EARTH_RADIUS_RANGE_M: (f64, f64) = (6.3e6, 6.4e6);

pub(super) fn parse(
    text: &str,
    base_dir: &Path,
    env: &dyn Fn(&str) -> Option<String>,
) -> Result<Config, Vec<Problem>> {
    let lines = LineIndex::new(text);
    // Only the first syntax error: what a parser reports after it is mostly
    // the echo of the first one.
    let doc = match DeTable::parse(text) {
        Ok(doc) => doc,
        Err(e) => {
            let (line, column) = e
                .span()
                .map(|s| lines.line_column(s.start))
                .unwrap_or((0, 0));
            return Err(vec![Problem {
                section: Section::Syntax,
                key: None,
                line: None,
                kind: ProblemKind::Syntax {
                    line,
                    column,
                    message: e.message().to_string(),
                },
            }]);
        }
    };

    let mut v = Validator {
        problems: Vec::new(),
        lines,
        base_dir,
        env,
        sections: BTreeMap::new(),
    };
    let mut doc_raw = RawDoc::default();
    for (key, value) in doc.get_ref().iter() {
        let name: &str = key.get_ref().as_ref();
        if matches!(name, "caster" | "admin" | "limits" | "engine" | "log") {
            let at = At {
                section: Section::TopLevel,
                line: v.line_of(key.span()),
                key_lines: v.key_lines(value),
            };
            v.sections.insert(name.to_string(), at);
        }
        match name {
            "caster" => doc_raw.caster = v.table(Section::Caster, value),
            "admin" => doc_raw.admin = Some(v.table(Section::Admin, value)),
            "limits" => doc_raw.limits = v.table(Section::Limits, value),
            "engine" => doc_raw.engine = v.table(Section::Engine, value),
            "log" => doc_raw.log = v.table(Section::Log, value),
            "station" => {
                doc_raw.stations = v.items(name, value, "id", |index, id| Section::Station {
                    index,
                    id,
                })
            }
            "network" => {
                doc_raw.networks = v.items(name, value, "id", |index, id| Section::Network {
                    index,
                    id,
                })
            }
            "mount" => {
                doc_raw.mounts = v.items(name, value, "name", |index, name| Section::Mount {
                    index,
                    name,
                })
            }
            "user" => {
                doc_raw.users = v.items(name, value, "name", |index, name| Section::User {
                    index,
                    name,
                })
            }
            other => {
                let line = Some(v.lines.line_column(key.span().start).0);
                v.problems.push(Problem {
                    section: Section::TopLevel,
                    key: None,
                    line,
                    kind: ProblemKind::UnknownKey {
                        key: other.to_string(),
                        expected: TOP_LEVEL_KEYS.to_string(),
                    },
                });
            }
        }
    }
    let config = v.check(doc_raw);
    let mut problems = v.problems;
    if problems.is_empty() {
        if let Some(config) = config {
            return Ok(config);
        }
    }
    // File order; problems without a line (whole-file checks) last.
    problems.sort_by_key(|p| p.line.unwrap_or(usize::MAX));
    Err(problems)
}

/// Byte offset → 1-based line and column.
struct LineIndex {
    starts: Vec<usize>,
    text: String,
}

impl LineIndex {
    fn new(text: &str) -> LineIndex {
        let mut starts = vec![0];
        starts.extend(text.match_indices('\n').map(|(i, _)| i + 1));
        LineIndex {
            starts,
            text: text.to_string(),
        }
    }

    fn line_column(&self, offset: usize) -> (usize, usize) {
        let line = self.starts.partition_point(|&s| s <= offset).max(1);
        let start = self.starts[line - 1];
        let end = offset.min(self.text.len());
        let column = self
            .text
            .get(start..end)
            .map(|s| s.chars().count())
            .unwrap_or(0)
            + 1;
        (line, column)
    }
}

/// One `[[item]]` as read: where it is, its id if it has a string one, and
/// its fields if it had the right shape.
struct Item<T> {
    section: Section,
    line: Option<usize>,
    key_lines: BTreeMap<String, usize>,
    label: Option<String>,
    raw: Option<T>,
}

#[derive(Default)]
struct RawDoc {
    caster: Option<RawCaster>,
    /// `Some(None)`: an `[admin]` section that did not deserialize.
    admin: Option<Option<RawAdmin>>,
    limits: Option<RawLimits>,
    engine: Option<RawEngine>,
    log: Option<RawLog>,
    stations: Vec<Item<RawStation>>,
    networks: Vec<Item<RawNetwork>>,
    mounts: Vec<Item<RawMount>>,
    users: Vec<Item<RawUser>>,
}

/// Where a problem is reported: the section, its line, and the line of each
/// key in it (`source.ntrip` for keys of an inline table).
#[derive(Clone)]
struct At {
    section: Section,
    line: Option<usize>,
    key_lines: BTreeMap<String, usize>,
}

impl At {
    fn of<T>(item: &Item<T>) -> At {
        At {
            section: item.section.clone(),
            line: item.line,
            key_lines: item.key_lines.clone(),
        }
    }

    /// The line of `key` (`listen[0]` is on the line of `listen`), else of
    /// the section.
    fn line_of_key(&self, key: Option<&str>) -> Option<usize> {
        key.and_then(|k| {
            let base = k.split('[').next().unwrap_or(k);
            self.key_lines.get(base).copied()
        })
        .or(self.line)
    }
}

struct Validator<'a> {
    problems: Vec<Problem>,
    lines: LineIndex,
    base_dir: &'a Path,
    env: &'a dyn Fn(&str) -> Option<String>,
    /// `[caster]`, `[admin]`...: where they are in the file.
    sections: BTreeMap<String, At>,
}

impl Validator<'_> {
    fn push(&mut self, at: &At, key: impl Into<Option<String>>, kind: ProblemKind) {
        let key = key.into();
        self.problems.push(Problem {
            section: at.section.clone(),
            line: at.line_of_key(key.as_deref()),
            key,
            kind,
        });
    }

    /// Where to report problems of a `[name]` section (no line if absent).
    fn at_section(&self, section: Section, name: &str) -> At {
        match self.sections.get(name) {
            Some(at) => At {
                section,
                ..at.clone()
            },
            None => At {
                section,
                line: None,
                key_lines: BTreeMap::new(),
            },
        }
    }

    /// The line of every key of a table, and of the keys of its inline
    /// tables as `outer.inner`.
    fn key_lines(&self, value: &Spanned<DeValue<'_>>) -> BTreeMap<String, usize> {
        let mut out = BTreeMap::new();
        let Some(table) = value.get_ref().as_table() else {
            return out;
        };
        for (k, v) in table.iter() {
            let name: &str = k.get_ref().as_ref();
            if let Some(line) = self.line_of(k.span()) {
                out.insert(name.to_string(), line);
            }
            if let Some(inner) = v.get_ref().as_table() {
                for (k2, _) in inner.iter() {
                    let name2: &str = k2.get_ref().as_ref();
                    if let Some(line) = self.line_of(k2.span()) {
                        out.insert(format!("{name}.{name2}"), line);
                    }
                }
            }
        }
        out
    }

    fn line_of(&self, span: std::ops::Range<usize>) -> Option<usize> {
        Some(self.lines.line_column(span.start).0)
    }

    fn deserialize<T: DeserializeOwned>(
        &mut self,
        section: &Section,
        value: &Spanned<DeValue<'_>>,
    ) -> Option<T> {
        match T::deserialize(ValueDeserializer::from(value.clone())) {
            Ok(t) => Some(t),
            Err(e) => {
                let line = e
                    .span()
                    .and_then(|s| self.line_of(s))
                    .or_else(|| self.line_of(value.span()));
                self.problems.push(Problem {
                    section: section.clone(),
                    key: None,
                    line,
                    kind: ProblemKind::Shape {
                        message: e.message().to_string(),
                    },
                });
                None
            }
        }
    }

    fn table<T: DeserializeOwned>(
        &mut self,
        section: Section,
        value: &Spanned<DeValue<'_>>,
    ) -> Option<T> {
        if !value.get_ref().is_table() {
            let line = self.line_of(value.span());
            self.problems.push(Problem {
                section,
                key: None,
                line,
                kind: ProblemKind::WrongType {
                    expected: "a table",
                    found: value.get_ref().type_str(),
                },
            });
            return None;
        }
        self.deserialize(&section, value)
    }

    fn items<T: DeserializeOwned>(
        &mut self,
        table: &str,
        value: &Spanned<DeValue<'_>>,
        label_key: &str,
        section: impl Fn(usize, Option<String>) -> Section,
    ) -> Vec<Item<T>> {
        let Some(array) = value.get_ref().as_array() else {
            let line = self.line_of(value.span());
            self.problems.push(Problem {
                section: Section::TopLevel,
                key: Some(table.to_string()),
                line,
                kind: ProblemKind::WrongType {
                    expected: "an array of tables ([[...]])",
                    found: value.get_ref().type_str(),
                },
            });
            return Vec::new();
        };
        let mut out = Vec::new();
        for (i, element) in array.iter().enumerate() {
            let label = element
                .get_ref()
                .get(label_key)
                .and_then(|v| v.get_ref().as_str())
                .map(str::to_string);
            let section = section(i + 1, label.clone());
            let line = self.line_of(element.span());
            let raw = if element.get_ref().is_table() {
                self.deserialize(&section, element)
            } else {
                self.problems.push(Problem {
                    section: section.clone(),
                    key: None,
                    line,
                    kind: ProblemKind::WrongType {
                        expected: "a table",
                        found: element.get_ref().type_str(),
                    },
                });
                None
            };
            let key_lines = self.key_lines(element);
            out.push(Item {
                section,
                line,
                key_lines,
                label,
                raw,
            });
        }
        out
    }

    /// Checks everything; `Some` when every part was valid.
    fn check(&mut self, doc: RawDoc) -> Option<Config> {
        let station_ids = self.unique_labels(&doc.stations, "station id");
        let network_ids = self.unique_labels(&doc.networks, "network id");
        let mount_names = self.unique_labels(&doc.mounts, "mount name");
        self.unique_labels(&doc.users, "user name");

        let (caster, admin_listen) = self.caster(doc.caster.unwrap_or_default());
        let admin = self.admin(admin_listen, doc.admin);
        let limits = self.limits(doc.limits.unwrap_or_default());
        let engine = self.engine(doc.engine.unwrap_or_default(), &network_ids);
        let log = self.log(doc.log.unwrap_or_default());

        let mut stations = BTreeMap::new();
        let mut upload_mounts: BTreeMap<String, usize> = BTreeMap::new();
        for item in &doc.stations {
            if let Some(s) = self.station(item) {
                if let Source::Upload(u) = &s.source {
                    let index = section_index(&item.section);
                    if let Some(&first_index) = upload_mounts.get(&u.mount) {
                        self.push(
                            &At::of(item),
                            Some("source.upload".to_string()),
                            ProblemKind::Duplicate {
                                what: "upload mount",
                                id: u.mount.clone(),
                                first_index,
                            },
                        );
                    } else {
                        upload_mounts.insert(u.mount.clone(), index);
                    }
                }
                stations.insert(s.id.clone(), s);
            }
        }
        let mut networks = BTreeMap::new();
        for item in &doc.networks {
            if let Some(n) = self.network(item, &station_ids) {
                networks.insert(n.id.clone(), n);
            }
        }
        let mut mounts = BTreeMap::new();
        for item in &doc.mounts {
            if let Some(m) = self.mount(item, &station_ids, &network_ids) {
                mounts.insert(m.name.clone(), m);
            }
        }
        let mut users = BTreeMap::new();
        for item in &doc.users {
            if let Some(u) = self.user(item, &mount_names) {
                users.insert(u.name.clone(), u);
            }
        }
        if !self.problems.is_empty() {
            return None;
        }
        Some(Config {
            caster: caster?,
            admin: admin?,
            limits: limits?,
            engine: engine?,
            log: log?,
            stations,
            networks,
            mounts,
            users,
        })
    }

    /// The labels of `items`, reporting duplicates (first occurrence wins).
    fn unique_labels<T>(&mut self, items: &[Item<T>], what: &'static str) -> BTreeSet<String> {
        let mut first: BTreeMap<String, usize> = BTreeMap::new();
        for item in items {
            let Some(label) = &item.label else { continue };
            let index = section_index(&item.section);
            match first.get(label) {
                Some(&first_index) => self.push(
                    &At::of(item),
                    None,
                    ProblemKind::Duplicate {
                        what,
                        id: label.clone(),
                        first_index,
                    },
                ),
                None => {
                    first.insert(label.clone(), index);
                }
            }
        }
        first.into_keys().collect()
    }

    fn name(&mut self, at: &At, key: &str, value: &Option<String>) -> Option<String> {
        match value {
            None => {
                self.push(at, Some(key.to_string()), ProblemKind::Required);
                None
            }
            Some(v) if !is_name(v) => {
                self.push(
                    at,
                    Some(key.to_string()),
                    ProblemKind::BadName { value: v.clone() },
                );
                None
            }
            Some(v) => Some(v.clone()),
        }
    }

    fn socket_addr(&mut self, at: &At, key: &str, value: &str) -> Option<SocketAddr> {
        match value.parse::<SocketAddr>() {
            Ok(a) => Some(a),
            Err(_) => {
                self.push(
                    at,
                    Some(key.to_string()),
                    ProblemKind::BadSocketAddr {
                        value: value.to_string(),
                    },
                );
                None
            }
        }
    }

    /// The value of the environment variable named by `key = var`.
    fn env_secret(&mut self, at: &At, key: &str, var: &str) -> Option<Secret> {
        let valid = var
            .chars()
            .next()
            .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
            && var.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
        if !valid {
            self.push(
                at,
                Some(key.to_string()),
                ProblemKind::BadEnvName {
                    value: var.to_string(),
                },
            );
            return None;
        }
        match (self.env)(var) {
            None => {
                self.push(
                    at,
                    Some(key.to_string()),
                    ProblemKind::EnvNotSet {
                        var: var.to_string(),
                    },
                );
                None
            }
            Some(v) if v.is_empty() => {
                self.push(
                    at,
                    Some(key.to_string()),
                    ProblemKind::EnvEmpty {
                        var: var.to_string(),
                    },
                );
                None
            }
            Some(v) => Some(Secret::new(v)),
        }
    }

    fn choice<T: Copy>(
        &mut self,
        at: &At,
        key: &str,
        value: &Option<String>,
        default: T,
        options: &[(&str, T)],
        allowed: &'static str,
    ) -> Option<T> {
        let Some(v) = value else {
            return Some(default);
        };
        match options.iter().find(|(name, _)| name == v) {
            Some((_, t)) => Some(*t),
            None => {
                self.push(
                    at,
                    Some(key.to_string()),
                    ProblemKind::BadChoice {
                        value: v.clone(),
                        allowed,
                    },
                );
                None
            }
        }
    }

    fn number(
        &mut self,
        at: &At,
        key: &str,
        value: Option<f64>,
        default: f64,
        (min, max): (f64, f64),
    ) -> Option<f64> {
        let v = value.unwrap_or(default);
        if (min..=max).contains(&v) {
            Some(v)
        } else {
            self.push(
                at,
                Some(key.to_string()),
                ProblemKind::OutOfRange { value: v, min, max },
            );
            None
        }
    }

    fn seconds(
        &mut self,
        at: &At,
        key: &str,
        value: Option<f64>,
        default_s: f64,
        range_s: (f64, f64),
    ) -> Option<Duration> {
        self.number(at, key, value, default_s, range_s)
            .map(Duration::from_secs_f64)
    }

    /// An integer setting; the range check and its problem are `number`'s
    /// (every allowed range is far inside f64's exact integers).
    fn count(
        &mut self,
        at: &At,
        key: &str,
        value: Option<i64>,
        default: i64,
        (min, max): (i64, i64),
    ) -> Option<i64> {
        self.number(
            at,
            key,
            value.map(|v| v as f64),
            default as f64,
            (min as f64, max as f64),
        )
        .map(|v| v as i64)
    }

    fn caster(&mut self, raw: RawCaster) -> (Option<Caster>, Option<Option<SocketAddr>>) {
        let at = self.at_section(Section::Caster, "caster");
        let name = match &raw.name {
            None => Some("cnrtk".to_string()),
            n => self.name(&at, "name", n),
        };
        let given = raw
            .listen
            .unwrap_or_else(|| vec![DEFAULT_LISTEN.to_string()]);
        if given.is_empty() {
            self.push(&at, Some("listen".to_string()), ProblemKind::Empty);
        }
        let mut listen = Vec::new();
        let mut ok = !given.is_empty();
        for (i, a) in given.iter().enumerate() {
            match self.socket_addr(&at, &format!("listen[{i}]"), a) {
                Some(addr) if listen.contains(&addr) => {
                    self.push(
                        &at,
                        Some(format!("listen[{i}]")),
                        ProblemKind::ListedTwice { value: a.clone() },
                    );
                    ok = false;
                }
                Some(addr) => listen.push(addr),
                None => ok = false,
            }
        }
        let admin_listen = match &raw.admin_listen {
            None => Some(None),
            Some(a) => self.socket_addr(&at, "admin_listen", a).map(Some),
        };
        let caster = match (name, ok) {
            (Some(name), true) => Some(Caster { name, listen }),
            _ => None,
        };
        (caster, admin_listen)
    }

    /// `caster.admin_listen` (already parsed: `None` = bad) and `[admin]`.
    fn admin(
        &mut self,
        caster_listen: Option<Option<SocketAddr>>,
        raw: Option<Option<RawAdmin>>,
    ) -> Option<Option<Admin>> {
        let at = self.at_section(Section::Admin, "admin");
        let caster_listen = caster_listen?;
        let raw = match raw {
            None => RawAdmin::default(),
            Some(None) => return None,
            Some(Some(r)) => r,
        };
        let section_listen = match &raw.listen {
            None => Some(None),
            Some(a) => self.socket_addr(&at, "listen", a).map(Some),
        };
        let token = match &raw.token_env {
            None => Some(None),
            Some(var) => self.env_secret(&at, "token_env", var).map(Some),
        };
        let listen = match (caster_listen, section_listen?) {
            (Some(_), Some(_)) => {
                self.push(
                    &at,
                    Some("listen".to_string()),
                    ProblemKind::Conflict {
                        first: "caster.admin_listen",
                        second: "admin.listen",
                    },
                );
                return None;
            }
            (Some(a), None) | (None, Some(a)) => Some(a),
            (None, None) => None,
        };
        let token = token?;
        match listen {
            Some(listen) => Some(Some(Admin { listen, token })),
            None if token.is_some() => {
                self.push(
                    &at,
                    Some("listen".to_string()),
                    ProblemKind::RequiredFor {
                        reason: "is required with `token_env` (or give caster.admin_listen)",
                    },
                );
                None
            }
            None => Some(None),
        }
    }

    fn limits(&mut self, raw: RawLimits) -> Option<Limits> {
        let at = self.at_section(Section::Limits, "limits");
        const COUNT: (i64, i64) = (1, 1_000_000);
        const TIMEOUT_S: (f64, f64) = (0.1, 3600.0);
        let max_connections = self.count(&at, "max_connections", raw.max_connections, 1000, COUNT);
        let per_user = self.count(
            &at,
            "max_connections_per_user",
            raw.max_connections_per_user,
            10,
            COUNT,
        );
        let per_address = self.count(
            &at,
            "max_connections_per_address",
            raw.max_connections_per_address,
            100,
            COUNT,
        );
        let handshake = self.seconds(
            &at,
            "handshake_timeout_s",
            raw.handshake_timeout_s,
            10.0,
            TIMEOUT_S,
        );
        let gga = self.seconds(&at, "gga_timeout_s", raw.gga_timeout_s, 30.0, TIMEOUT_S);
        let queue = self.count(
            &at,
            "rover_queue_bytes",
            raw.rover_queue_bytes,
            262_144,
            (1024, 64 * 1024 * 1024),
        );
        let lag = self.seconds(&at, "rover_max_lag_s", raw.rover_max_lag_s, 10.0, TIMEOUT_S);
        let backoff_min = self.seconds(
            &at,
            "reconnect_backoff_min_s",
            raw.reconnect_backoff_min_s,
            1.0,
            (0.01, 3600.0),
        );
        let backoff_max = self.seconds(
            &at,
            "reconnect_backoff_max_s",
            raw.reconnect_backoff_max_s,
            60.0,
            (0.01, 86400.0),
        );
        let stall = self.seconds(&at, "stall_timeout_s", raw.stall_timeout_s, 30.0, TIMEOUT_S);
        for (key, value) in [
            ("max_connections_per_user", per_user),
            ("max_connections_per_address", per_address),
        ] {
            if let (Some(v), Some(total)) = (value, max_connections) {
                if v > total {
                    self.push(
                        &at,
                        Some(key.to_string()),
                        ProblemKind::Exceeds {
                            value: v as f64,
                            other: "max_connections",
                            limit: total as f64,
                        },
                    );
                }
            }
        }
        if let (Some(lo), Some(hi)) = (backoff_min, backoff_max) {
            if lo > hi {
                self.push(
                    &at,
                    Some("reconnect_backoff_min_s".to_string()),
                    ProblemKind::Exceeds {
                        value: lo.as_secs_f64(),
                        other: "reconnect_backoff_max_s",
                        limit: hi.as_secs_f64(),
                    },
                );
            }
        }
        Some(Limits {
            max_connections: u32::try_from(max_connections?).ok()?,
            max_connections_per_user: u32::try_from(per_user?).ok()?,
            max_connections_per_address: u32::try_from(per_address?).ok()?,
            handshake_timeout: handshake?,
            gga_timeout: gga?,
            rover_queue_bytes: usize::try_from(queue?).ok()?,
            rover_max_lag: lag?,
            reconnect_backoff_min: backoff_min?,
            reconnect_backoff_max: backoff_max?,
            stall_timeout: stall?,
        })
    }

    fn engine(&mut self, raw: RawEngine, network_ids: &BTreeSet<String>) -> Option<Engine> {
        let at = self.at_section(Section::Engine, "engine");
        let leveling = self.choice(
            &at,
            "leveling",
            &raw.leveling,
            Leveling::Master,
            &[("master", Leveling::Master), ("off", Leveling::Off)],
            "\"master\", \"off\"",
        );
        let interpolation = self.choice(
            &at,
            "interpolation",
            &raw.interpolation,
            Interpolation::Linear,
            &[
                ("linear", Interpolation::Linear),
                ("idw", Interpolation::Idw),
            ],
            "\"linear\", \"idw\"",
        );
        let root_network = match &raw.root_network {
            None => Some(None),
            Some(id) if network_ids.contains(id) => Some(Some(id.clone())),
            Some(id) => {
                self.push(
                    &at,
                    Some("root_network".to_string()),
                    ProblemKind::UnknownNetwork { id: id.clone() },
                );
                None
            }
        };
        let elevation_mask_deg = self.number(
            &at,
            "elevation_mask_deg",
            raw.elevation_mask_deg,
            10.0,
            (0.0, 90.0),
        );
        let epoch_deadline = self.seconds(
            &at,
            "epoch_deadline_s",
            raw.epoch_deadline_s,
            2.0,
            (0.0, 60.0),
        );
        let max_extrapolation = self.seconds(
            &at,
            "max_extrapolation_s",
            raw.max_extrapolation_s,
            10.0,
            (0.0, 300.0),
        );
        let max_distance_km = self.number(
            &at,
            "max_distance_km",
            raw.max_distance_km,
            100.0,
            (0.0, 20_000.0),
        );
        Some(Engine {
            leveling: leveling?,
            interpolation: interpolation?,
            root_network: root_network?,
            elevation_mask_deg: elevation_mask_deg?,
            epoch_deadline: epoch_deadline?,
            max_extrapolation: max_extrapolation?,
            max_distance_m: max_distance_km? * 1000.0,
        })
    }

    fn log(&mut self, raw: RawLog) -> Option<Log> {
        let at = self.at_section(Section::Log, "log");
        let level = self.choice(
            &at,
            "level",
            &raw.level,
            LogLevel::Info,
            &[
                ("error", LogLevel::Error),
                ("warn", LogLevel::Warn),
                ("info", LogLevel::Info),
                ("debug", LogLevel::Debug),
                ("trace", LogLevel::Trace),
            ],
            "\"error\", \"warn\", \"info\", \"debug\", \"trace\"",
        );
        let format = self.choice(
            &at,
            "format",
            &raw.format,
            LogFormat::Text,
            &[("text", LogFormat::Text), ("json", LogFormat::Json)],
            "\"text\", \"json\"",
        );
        Some(Log {
            level: level?,
            format: format?,
        })
    }

    fn station(&mut self, item: &Item<RawStation>) -> Option<Station> {
        let raw = item.raw.as_ref()?;
        let at = At::of(item);
        let id = self.name(&at, "id", &raw.id);
        let position_ecef_m = match &raw.position_ecef_m {
            None => Some(None),
            Some(p) if p.len() != 3 => {
                self.push(
                    &at,
                    Some("position_ecef_m".to_string()),
                    ProblemKind::WrongLength {
                        expected: 3,
                        found: p.len(),
                    },
                );
                None
            }
            Some(p) => {
                let pos = [p[0], p[1], p[2]];
                let radius_m = cnrtk_gnss::coord::norm(pos);
                let (lo, hi) = EARTH_RADIUS_RANGE_M;
                if (lo..=hi).contains(&radius_m) {
                    Some(Some(pos))
                } else {
                    self.push(
                        &at,
                        Some("position_ecef_m".to_string()),
                        ProblemKind::ImplausiblePosition { radius_m },
                    );
                    None
                }
            }
        };
        let source = match &raw.source {
            None => {
                self.push(&at, Some("source".to_string()), ProblemKind::Required);
                None
            }
            Some(s) => self.source(&at, s),
        };
        if let (Some(Source::Ntrip(n)), Some(None)) = (&source, &position_ecef_m) {
            if n.gga_interval.is_some() {
                self.push(
                    &at,
                    Some("source.gga".to_string()),
                    ProblemKind::RequiredFor {
                        reason: "`gga = true` sends the station's position: set `position_ecef_m`",
                    },
                );
            }
        }
        Some(Station {
            id: id?,
            position_ecef_m: position_ecef_m?,
            source: source?,
        })
    }

    fn source(&mut self, at: &At, raw: &RawSource) -> Option<Source> {
        let kinds: Vec<&str> = [
            ("ntrip", raw.ntrip.is_some()),
            ("upload", raw.upload.is_some()),
            ("tcp", raw.tcp.is_some()),
            ("file", raw.file.is_some()),
        ]
        .iter()
        .filter(|(_, given)| *given)
        .map(|(k, _)| *k)
        .collect();
        if kinds.len() != 1 {
            let found = if kinds.is_empty() {
                "none".to_string()
            } else {
                kinds
                    .iter()
                    .map(|k| format!("`{k}`"))
                    .collect::<Vec<_>>()
                    .join(" and ")
            };
            self.push(
                at,
                Some("source".to_string()),
                ProblemKind::SourceKind { found },
            );
            return None;
        }
        let kind = kinds[0];
        let reason: &'static str = match kind {
            "ntrip" => "to an ntrip source",
            "upload" => "to an upload source",
            "tcp" => "to a tcp source",
            _ => "to a file source",
        };
        let not_applicable = |v: &mut Self, key: &str, given: bool| {
            if given {
                v.push(
                    at,
                    Some(format!("source.{key}")),
                    ProblemKind::NotApplicable { reason },
                );
            }
        };
        let pw_env = raw.password_env.is_some();
        let pw_hash = raw.password_hash.is_some();
        let file_opts = [
            ("rate_hz", raw.rate_hz.is_some()),
            ("loop", raw.looped.is_some()),
        ];
        let ntrip_opts = [
            ("gga", raw.gga.is_some()),
            ("gga_interval_s", raw.gga_interval_s.is_some()),
        ];
        match (kind, &raw.ntrip, &raw.upload, &raw.tcp, &raw.file) {
            ("ntrip", Some(url), _, _, _) => {
                not_applicable(self, "password_hash", pw_hash);
                for (k, given) in file_opts {
                    not_applicable(self, k, given);
                }
                let parsed = match parse_ntrip_url(url) {
                    Ok(u) => Some(u),
                    Err(reason) => {
                        self.push(
                            at,
                            Some("source.ntrip".to_string()),
                            ProblemKind::BadNtripUrl {
                                value: url.clone(),
                                reason,
                            },
                        );
                        None
                    }
                };
                let version = match raw.version {
                    None | Some(1) => Some(NtripVersion::V1),
                    Some(2) => Some(NtripVersion::V2),
                    Some(other) => {
                        self.push(
                            at,
                            Some("source.version".to_string()),
                            ProblemKind::BadNumberChoice {
                                value: other,
                                allowed: "1, 2",
                            },
                        );
                        None
                    }
                };
                let password = match &raw.password_env {
                    None => Some(None),
                    Some(var) => self.env_secret(at, "source.password_env", var).map(Some),
                };
                let interval = self.seconds(
                    at,
                    "source.gga_interval_s",
                    raw.gga_interval_s,
                    DEFAULT_GGA_INTERVAL_S,
                    (1.0, 3600.0),
                );
                let gga_interval = match raw.gga {
                    Some(true) => interval.map(Some),
                    _ => {
                        if raw.gga_interval_s.is_some() {
                            self.push(
                                at,
                                Some("source.gga_interval_s".to_string()),
                                ProblemKind::NotApplicable {
                                    reason: "without `gga = true`",
                                },
                            );
                        }
                        Some(None)
                    }
                };
                let url = parsed?;
                Some(Source::Ntrip(NtripSource {
                    host: url.host,
                    port: url.port,
                    mount: url.mount,
                    user: url.user,
                    password: password?,
                    version: version?,
                    gga_interval: gga_interval?,
                }))
            }
            ("upload", _, Some(mount), _, _) => {
                not_applicable(self, "version", raw.version.is_some());
                for (k, given) in ntrip_opts {
                    not_applicable(self, k, given);
                }
                for (k, given) in file_opts {
                    not_applicable(self, k, given);
                }
                let mount = if is_name(mount) {
                    Some(mount.clone())
                } else {
                    self.push(
                        at,
                        Some("source.upload".to_string()),
                        ProblemKind::BadName {
                            value: mount.clone(),
                        },
                    );
                    None
                };
                let auth = match (&raw.password_env, &raw.password_hash) {
                    (Some(_), Some(_)) => {
                        self.push(
                            at,
                            Some("source".to_string()),
                            ProblemKind::Conflict {
                                first: "password_env",
                                second: "password_hash",
                            },
                        );
                        None
                    }
                    (Some(var), None) => self
                        .env_secret(at, "source.password_env", var)
                        .map(UploadAuth::Password),
                    (None, Some(hash)) => match PasswordHash::parse(hash) {
                        Ok(h) => Some(UploadAuth::Hash(h)),
                        Err(kind) => {
                            self.push(at, Some("source.password_hash".to_string()), kind);
                            None
                        }
                    },
                    (None, None) => {
                        self.push(
                            at,
                            Some("source".to_string()),
                            ProblemKind::RequiredFor {
                                reason: "an upload source needs `password_env` or `password_hash`",
                            },
                        );
                        None
                    }
                };
                Some(Source::Upload(UploadSource {
                    mount: mount?,
                    auth: auth?,
                }))
            }
            ("tcp", _, _, Some(hostport), _) => {
                not_applicable(self, "password_env", pw_env);
                for (k, given) in ntrip_opts {
                    not_applicable(self, k, given);
                }
                not_applicable(self, "password_hash", pw_hash);
                not_applicable(self, "version", raw.version.is_some());
                for (k, given) in file_opts {
                    not_applicable(self, k, given);
                }
                match parse_host_port(hostport) {
                    Ok((host, port)) => Some(Source::Tcp(TcpSource { host, port })),
                    Err(reason) => {
                        self.push(
                            at,
                            Some("source.tcp".to_string()),
                            ProblemKind::BadHostPort {
                                value: hostport.clone(),
                                reason,
                            },
                        );
                        None
                    }
                }
            }
            (_, _, _, _, Some(path)) => {
                not_applicable(self, "password_env", pw_env);
                for (k, given) in ntrip_opts {
                    not_applicable(self, k, given);
                }
                not_applicable(self, "password_hash", pw_hash);
                not_applicable(self, "version", raw.version.is_some());
                if path.is_empty() {
                    self.push(at, Some("source.file".to_string()), ProblemKind::Empty);
                }
                let rate_hz = self.number(at, "source.rate_hz", raw.rate_hz, 1.0, (0.001, 1000.0));
                if path.is_empty() {
                    return None;
                }
                Some(Source::File(FileSource {
                    path: self.base_dir.join(path),
                    rate_hz: rate_hz?,
                    looped: raw.looped.unwrap_or(false),
                }))
            }
            _ => None,
        }
    }

    fn network(
        &mut self,
        item: &Item<RawNetwork>,
        station_ids: &BTreeSet<String>,
    ) -> Option<Network> {
        let raw = item.raw.as_ref()?;
        let at = At::of(item);
        let id = self.name(&at, "id", &raw.id);
        let mut ok = true;
        let master = match &raw.master {
            None => {
                self.push(&at, Some("master".to_string()), ProblemKind::Required);
                None
            }
            Some(m) if !station_ids.contains(m) => {
                self.push(
                    &at,
                    Some("master".to_string()),
                    ProblemKind::UnknownStation { id: m.clone() },
                );
                None
            }
            Some(m) => Some(m.clone()),
        };
        let mut auxiliaries: Vec<String> = Vec::new();
        match &raw.auxiliaries {
            None => {
                self.push(&at, Some("auxiliaries".to_string()), ProblemKind::Required);
                ok = false;
            }
            Some(list) => {
                for (i, a) in list.iter().enumerate() {
                    let key = Some(format!("auxiliaries[{i}]"));
                    if !station_ids.contains(a) {
                        self.push(&at, key, ProblemKind::UnknownStation { id: a.clone() });
                        ok = false;
                    } else if raw.master.as_ref() == Some(a) {
                        self.push(
                            &at,
                            key,
                            ProblemKind::MasterIsAuxiliary { station: a.clone() },
                        );
                        ok = false;
                    } else if auxiliaries.contains(a) {
                        self.push(&at, key, ProblemKind::ListedTwice { value: a.clone() });
                        ok = false;
                    } else {
                        auxiliaries.push(a.clone());
                    }
                }
                let distinct: BTreeSet<&String> = list
                    .iter()
                    .filter(|a| raw.master.as_ref() != Some(*a))
                    .collect();
                if distinct.len() < 2 {
                    self.push(
                        &at,
                        Some("auxiliaries".to_string()),
                        ProblemKind::TooFewAuxiliaries {
                            count: distinct.len(),
                        },
                    );
                    ok = false;
                }
            }
        }
        if !ok {
            return None;
        }
        Some(Network {
            id: id?,
            master: master?,
            auxiliaries,
        })
    }

    fn mount(
        &mut self,
        item: &Item<RawMount>,
        station_ids: &BTreeSet<String>,
        network_ids: &BTreeSet<String>,
    ) -> Option<Mount> {
        let raw = item.raw.as_ref()?;
        let at = At::of(item);
        let name = self.name(&at, "name", &raw.name);
        let Some(kind) = &raw.kind else {
            self.push(&at, Some("kind".to_string()), ProblemKind::Required);
            return None;
        };
        let reason: &'static str = match kind.as_str() {
            "station" => "to a mount of kind \"station\"",
            "vrs" => "to a mount of kind \"vrs\"",
            "near" => "to a mount of kind \"near\"",
            "mac" | "compact" => {
                self.push(
                    &at,
                    Some("kind".to_string()),
                    ProblemKind::NotYetSupported {
                        value: kind.clone(),
                    },
                );
                return None;
            }
            _ => {
                self.push(
                    &at,
                    Some("kind".to_string()),
                    ProblemKind::BadChoice {
                        value: kind.clone(),
                        allowed: "\"station\", \"vrs\", \"near\"",
                    },
                );
                return None;
            }
        };
        let not_applicable = |v: &mut Self, key: &str, given: bool| {
            if given {
                v.push(
                    &at,
                    Some(key.to_string()),
                    ProblemKind::NotApplicable { reason },
                );
            }
        };
        let formats = [("msm7", MsmFormat::Msm7), ("msm4", MsmFormat::Msm4)];
        const FORMATS: &str = "\"msm7\", \"msm4\"";
        let mount_kind = match kind.as_str() {
            "station" => {
                not_applicable(self, "format", raw.format.is_some());
                not_applicable(self, "networks", raw.networks.is_some());
                not_applicable(self, "snap_m", raw.snap_m.is_some());
                not_applicable(self, "hysteresis_m", raw.hysteresis_m.is_some());
                not_applicable(self, "dwell_s", raw.dwell_s.is_some());
                not_applicable(self, "switch_margin_m", raw.switch_margin_m.is_some());
                not_applicable(self, "arp_interval_s", raw.arp_interval_s.is_some());
                match &raw.station {
                    None => {
                        self.push(
                            &at,
                            Some("station".to_string()),
                            ProblemKind::RequiredFor {
                                reason: "is required for a mount of kind \"station\"",
                            },
                        );
                        None
                    }
                    Some(s) if !station_ids.contains(s) => {
                        self.push(
                            &at,
                            Some("station".to_string()),
                            ProblemKind::UnknownStation { id: s.clone() },
                        );
                        None
                    }
                    Some(s) => Some(MountKind::Station { station: s.clone() }),
                }
            }
            "vrs" => {
                not_applicable(self, "station", raw.station.is_some());
                not_applicable(self, "hysteresis_m", raw.hysteresis_m.is_some());
                let switch_margin_m = self.number(
                    &at,
                    "switch_margin_m",
                    raw.switch_margin_m,
                    DEFAULT_VRS_SWITCH_MARGIN_M,
                    (0.0, 1.0e6),
                );
                let dwell = self.seconds(
                    &at,
                    "dwell_s",
                    raw.dwell_s,
                    DEFAULT_VRS_DWELL_S,
                    (0.0, 86_400.0),
                );
                let arp_interval = self.seconds(
                    &at,
                    "arp_interval_s",
                    raw.arp_interval_s,
                    DEFAULT_VRS_ARP_INTERVAL_S,
                    (1.0, 3600.0),
                );
                let format = self.choice(
                    &at,
                    "format",
                    &raw.format,
                    MsmFormat::Msm7,
                    &formats,
                    FORMATS,
                );
                let snap_m = self.number(&at, "snap_m", raw.snap_m, 0.0, (0.0, 100_000.0));
                let mut networks: Vec<String> = Vec::new();
                let mut ok = true;
                for (i, n) in raw.networks.iter().flatten().enumerate() {
                    let key = Some(format!("networks[{i}]"));
                    if !network_ids.contains(n) {
                        self.push(&at, key, ProblemKind::UnknownNetwork { id: n.clone() });
                        ok = false;
                    } else if networks.contains(n) {
                        self.push(&at, key, ProblemKind::ListedTwice { value: n.clone() });
                        ok = false;
                    } else {
                        networks.push(n.clone());
                    }
                }
                if network_ids.is_empty() {
                    self.push(
                        &at,
                        Some("kind".to_string()),
                        ProblemKind::NeedsAtLeastOne {
                            what: "[[network]]",
                        },
                    );
                    ok = false;
                }
                match (format, snap_m, switch_margin_m, dwell, arp_interval, ok) {
                    (
                        Some(format),
                        Some(snap_m),
                        Some(switch_margin_m),
                        Some(dwell),
                        Some(arp_interval),
                        true,
                    ) => Some(MountKind::Vrs {
                        format,
                        networks,
                        snap_m,
                        switch_margin_m,
                        dwell,
                        arp_interval,
                    }),
                    _ => None,
                }
            }
            _ => {
                not_applicable(self, "station", raw.station.is_some());
                not_applicable(self, "networks", raw.networks.is_some());
                not_applicable(self, "snap_m", raw.snap_m.is_some());
                not_applicable(self, "switch_margin_m", raw.switch_margin_m.is_some());
                not_applicable(self, "arp_interval_s", raw.arp_interval_s.is_some());
                let format = self.choice(
                    &at,
                    "format",
                    &raw.format,
                    MsmFormat::Msm7,
                    &formats,
                    FORMATS,
                );
                let hysteresis_m =
                    self.number(&at, "hysteresis_m", raw.hysteresis_m, 2000.0, (0.0, 1.0e6));
                let dwell = self.seconds(
                    &at,
                    "dwell_s",
                    raw.dwell_s,
                    DEFAULT_NEAR_DWELL_S,
                    (0.0, 86_400.0),
                );
                if station_ids.is_empty() {
                    self.push(
                        &at,
                        Some("kind".to_string()),
                        ProblemKind::NeedsAtLeastOne {
                            what: "[[station]]",
                        },
                    );
                    return None;
                }
                Some(MountKind::Near {
                    format: format?,
                    hysteresis_m: hysteresis_m?,
                    dwell: dwell?,
                })
            }
        };
        Some(Mount {
            name: name?,
            kind: mount_kind?,
        })
    }

    fn user(&mut self, item: &Item<RawUser>, mount_names: &BTreeSet<String>) -> Option<User> {
        let raw = item.raw.as_ref()?;
        let at = At::of(item);
        let name = self.name(&at, "name", &raw.name);
        let password_hash = match &raw.password_hash {
            None => {
                self.push(
                    &at,
                    Some("password_hash".to_string()),
                    ProblemKind::Required,
                );
                None
            }
            Some(h) => match PasswordHash::parse(h) {
                Ok(h) => Some(h),
                Err(kind) => {
                    self.push(&at, Some("password_hash".to_string()), kind);
                    None
                }
            },
        };
        let mut mounts: Vec<String> = Vec::new();
        let mut ok = true;
        match &raw.mounts {
            None => {
                self.push(&at, Some("mounts".to_string()), ProblemKind::Required);
                ok = false;
            }
            Some(list) => {
                for (i, m) in list.iter().enumerate() {
                    let key = Some(format!("mounts[{i}]"));
                    if !mount_names.contains(m) {
                        self.push(&at, key, ProblemKind::UnknownMount { name: m.clone() });
                        ok = false;
                    } else if mounts.contains(m) {
                        self.push(&at, key, ProblemKind::ListedTwice { value: m.clone() });
                        ok = false;
                    } else {
                        mounts.push(m.clone());
                    }
                }
            }
        }
        let max_connections = match raw.max_connections {
            None => Some(None),
            Some(n) => self
                .count(&at, "max_connections", Some(n), n, (1, 1_000_000))
                .and_then(|n| u32::try_from(n).ok())
                .map(Some),
        };
        if !ok {
            return None;
        }
        Some(User {
            name: name?,
            password_hash: password_hash?,
            mounts,
            max_connections: max_connections?,
        })
    }
}

/// The 1-based index of an item section.
fn section_index(section: &Section) -> usize {
    match section {
        Section::Station { index, .. }
        | Section::Network { index, .. }
        | Section::Mount { index, .. }
        | Section::User { index, .. } => *index,
        _ => 0,
    }
}
