//! End-to-end test support (issue #7 item 5): RTKLIB as the rover side —
//! `str2str` as an NTRIP rover sending GGA (`-in ntrip://... -p LAT LON H
//! -n 1`), `convbin` turning the recorded stream into RINEX and `rnx2rtkp`
//! solving a rover against it (RTKLIB 2.4.3 manual, appendix A) — an HTTP
//! client for the admin API (`POST/DELETE /admin/pin`, DESIGN §4), a
//! growing recording decoded frame by frame with cnrtk-proto (CRC-24Q
//! framing, RTCM 10403.3 MSM epochs, 1005/1006 DF003/DF025–DF027) and the
//! statistics around a network switch. Every RTKLIB tool must be installed:
//! a missing one fails the test with its name.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use cnrtk_gnss::coord::{ecef_to_enu, ecef_to_geodetic, Geodetic};
use cnrtk_gnss::GpsTime;
use cnrtk_proto::message::{DecodedItem, Message, RtcmDecoder, TimeReference};
use cnrtk_proto::station::StationMessage;
use cnrtk_tools::eval::rover::{EpochError, Q_FIX};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

/// A child process killed (and reaped) when dropped.
#[derive(Debug)]
pub struct Killed(pub Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Fails loudly unless `tool` is on the PATH.
pub fn require(tool: &str) {
    let found = std::env::var_os("PATH")
        .is_some_and(|paths| std::env::split_paths(&paths).any(|d| d.join(tool).is_file()));
    assert!(
        found,
        "{tool} is not installed: the end-to-end suites need RTKLIB 2.4.3 \
         (Debian package rtklib: str2str, convbin, rnx2rtkp)"
    );
}

/// A fresh scratch folder for one test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("cnrtk-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

/// `str2str` as an NTRIP 1.0 rover on `mount`, sending a GGA of `pos`
/// every second, writing the stream to `out`; its log goes to `log`.
pub fn str2str_rover(
    port: u16,
    mount: &str,
    user: &str,
    password: &str,
    pos: Geodetic,
    out: &Path,
    log: &Path,
) -> Killed {
    require("str2str");
    let err = std::fs::File::create(log).expect("str2str log");
    let child = Command::new("str2str")
        .arg("-in")
        .arg(format!(
            "ntrip://{user}:{password}@127.0.0.1:{port}/{mount}"
        ))
        .args(["-n", "1", "-p"])
        .arg(format!("{:.9}", pos.lat_rad.to_degrees()))
        .arg(format!("{:.9}", pos.lon_rad.to_degrees()))
        .arg(format!("{:.4}", pos.height_m))
        .arg("-out")
        .arg(format!("file://{}", out.display()))
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .expect("str2str must be installed (RTKLIB)");
    Killed(child)
}

/// One HTTP/1.0 request on the admin server: (status, body).
pub async fn http(addr: SocketAddr, method: &str, path: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).await.expect("connect admin");
    s.write_all(
        format!("{method} {path} HTTP/1.0\r\nHost: x\r\nContent-Length: 0\r\n\r\n").as_bytes(),
    )
    .await
    .expect("write");
    let mut buf = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut buf))
        .await
        .expect("admin answers")
        .expect("read");
    let text = String::from_utf8_lossy(&buf).into_owned();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("no HTTP status in {text:?}"));
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// A 1005/1006 seen in a stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arp {
    pub station_id: u16,
    pub pos_ecef_m: [f64; 3],
    pub virtual_station: bool,
    /// The last observation epoch before it (`None`: at the start).
    pub after: Option<GpsTime>,
}

/// A recorded stream, decoded as it grows.
#[derive(Debug)]
pub struct Recording {
    pub path: PathBuf,
    read: usize,
    decoder: RtcmDecoder,
    /// Observation epochs: time and DF003 station ID, in stream order.
    pub epochs: Vec<(GpsTime, u16)>,
    pub arps: Vec<Arp>,
    /// Message counts by number.
    pub messages: BTreeMap<u16, u64>,
    /// CRC-valid frames that did not decode.
    pub errors: u64,
}

impl Recording {
    pub fn new(path: &Path, near: GpsTime) -> Recording {
        Recording {
            path: path.to_path_buf(),
            read: 0,
            decoder: RtcmDecoder::new(TimeReference::Known(near)),
            epochs: Vec::new(),
            arps: Vec::new(),
            messages: BTreeMap::new(),
            errors: 0,
        }
    }

    /// Decodes what was appended since the last call.
    pub fn poll(&mut self) {
        let Ok(bytes) = std::fs::read(&self.path) else {
            return;
        };
        if bytes.len() > self.read {
            self.decoder.push(&bytes[self.read..]);
            self.read = bytes.len();
        }
        self.drain();
    }

    /// Decodes the rest (the last epoch too).
    pub fn finish(&mut self) {
        self.poll();
        self.decoder.flush();
        self.drain();
    }

    fn drain(&mut self) {
        while let Some(item) = self.decoder.next_item() {
            match item {
                DecodedItem::Epoch(e) => self.epochs.push((e.time, e.station_id)),
                DecodedItem::Message { message, .. } => {
                    *self.messages.entry(message.msg_type()).or_default() += 1;
                    if let Message::Station(StationMessage::Arp(a)) = message {
                        self.arps.push(Arp {
                            station_id: a.station_id,
                            pos_ecef_m: a.pos_ecef_m,
                            virtual_station: a.reference_station_virtual,
                            after: self.epochs.last().map(|e| e.0),
                        });
                    }
                }
                DecodedItem::Error { .. } => self.errors += 1,
            }
        }
    }

    /// The latest observation epoch so far.
    pub fn latest(&self) -> Option<GpsTime> {
        self.epochs.last().map(|e| e.0)
    }

    /// Bytes read so far.
    pub fn len(&self) -> usize {
        self.read
    }

    pub fn is_empty(&self) -> bool {
        self.read == 0
    }
}

/// `yyyy/mm/dd` and `hh:mm:ss` of a GPST time, as RTKLIB takes them.
pub fn rtklib_time(t: GpsTime) -> [String; 2] {
    let c = t.to_calendar();
    [
        format!("{:04}/{:02}/{:02}", c.year, c.month, c.day),
        format!(
            "{:02}:{:02}:{:02}",
            c.hour,
            c.minute,
            c.second.round() as u32
        ),
    ]
}

/// `convbin` of an RTCM 3 recording to RINEX 3.03 observations (and
/// navigation); `near` resolves the GPS week. Returns the RINEX path and
/// the number of observation epochs in it.
pub fn convbin(rtcm: &Path, near: GpsTime, out_obs: &Path, out_nav: &Path) -> usize {
    require("convbin");
    let [day, time] = rtklib_time(near);
    let o = Command::new("convbin")
        .args([
            "-r", "rtcm3", "-tr", &day, &time, "-v", "3.03", "-od", "-os",
        ])
        .arg("-o")
        .arg(out_obs)
        .arg("-n")
        .arg(out_nav)
        .arg(rtcm)
        .output()
        .expect("RTKLIB convbin must be installed");
    assert!(o.status.success(), "convbin failed: {o:?}");
    let text = std::fs::read_to_string(out_obs).expect("convbin wrote the RINEX");
    text.lines()
        .skip_while(|l| !l.contains("END OF HEADER"))
        .filter(|l| l.starts_with('>'))
        .count()
}

/// How the rover engine resolves its ambiguities.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RoverAr {
    /// RTKLIB's default: continuous, each epoch anew, no hold.
    Continuous,
    /// Fix-and-hold (`-h`), a satellite entering ambiguity resolution only
    /// after this many epochs of lock (`pos2-arlockcnt`): how a moving
    /// rover keeps its fix while satellites are added to what it receives.
    HoldAfterLock(u32),
}

/// `rnx2rtkp` kinematic GPS L1/L2 (`-p 2 -f 2 -sys G`, 15° mask,
/// ambiguity resolution as `ar` says), ECEF output with GPST times (`-e`),
/// the base at `base_ecef_m` (the stream's 1006), over `[from, to]`.
pub fn rnx2rtkp(
    rover_obs: &Path,
    base_obs: &Path,
    nav: &[&Path],
    base_ecef_m: [f64; 3],
    window: (GpsTime, GpsTime),
    ar: RoverAr,
    out_pos: &Path,
) {
    require("rnx2rtkp");
    let [d0, t0] = rtklib_time(window.0);
    let [d1, t1] = rtklib_time(window.1);
    let mut cmd = Command::new("rnx2rtkp");
    if let RoverAr::HoldAfterLock(epochs) = ar {
        // A configuration file sets every option it does not name to
        // RTKLIB's table defaults, the output time form among them.
        let conf = out_pos.with_extension("conf");
        std::fs::write(
            &conf,
            format!("pos2-arlockcnt     ={epochs}\nout-timeform       =tow\n"),
        )
        .expect("rnx2rtkp configuration");
        cmd.arg("-k").arg(&conf).arg("-h");
    }
    let o = cmd
        .args(["-p", "2", "-f", "2", "-m", "15", "-sys", "G", "-e"])
        .args(["-ts", &d0, &t0, "-te", &d1, &t1])
        .arg("-r")
        .args(base_ecef_m.map(|v| format!("{v:.4}")))
        .arg("-o")
        .arg(out_pos)
        .arg(rover_obs)
        .arg(base_obs)
        .args(nav)
        .output()
        .expect("RTKLIB rnx2rtkp must be installed");
    assert!(o.status.success(), "rnx2rtkp failed: {o:?}");
}

/// Horizontal distance between two ECEF points, metres.
pub fn horizontal_m(a: [f64; 3], b: [f64; 3]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let enu = ecef_to_enu(ecef_to_geodetic(a), d);
    enu[0].hypot(enu[1])
}

/// What the solution does around a network switch at `at`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwitchStats {
    /// Fixed epochs among the `window` epochs before / after.
    pub fixed_before: usize,
    pub fixed_after: usize,
    pub epochs_before: usize,
    pub epochs_after: usize,
    /// Whether every epoch from the last before to the `window`-th after is
    /// fixed.
    pub fix_kept: bool,
    /// Largest horizontal and vertical change between consecutive fixed
    /// epochs across the switch (the last before to the `window`-th after).
    pub jump_h_m: f64,
    pub jump_v_m: f64,
    /// The same change between consecutive fixed epochs away from the
    /// switch: RMS and maximum (the noise the jump is judged against).
    pub step_h_rms_m: f64,
    pub step_h_max_m: f64,
    pub step_v_rms_m: f64,
    pub step_v_max_m: f64,
}

/// Epoch-to-epoch changes of the solution error (`errors`, counted epochs
/// only) around the switch at `at`, `window` epochs either side.
pub fn switch_stats(errors: &[EpochError], at: GpsTime, window: usize) -> SwitchStats {
    let counted: Vec<&EpochError> = errors.iter().filter(|e| e.counted).collect();
    let i = counted.partition_point(|e| e.time.diff_s(at) < -1e-6);
    let before = &counted[i.saturating_sub(window)..i];
    let after = &counted[i..(i + window).min(counted.len())];
    let around = &counted[i.saturating_sub(1)..(i + window).min(counted.len())];
    let fixed = |s: &[&EpochError]| s.iter().filter(|e| e.q == Q_FIX).count();
    let step = |a: &EpochError, b: &EpochError| {
        (
            (b.enu_m[0] - a.enu_m[0]).hypot(b.enu_m[1] - a.enu_m[1]),
            (b.enu_m[2] - a.enu_m[2]).abs(),
        )
    };
    let (mut jump_h_m, mut jump_v_m) = (0.0f64, 0.0f64);
    for w in around.windows(2) {
        if w[0].q == Q_FIX && w[1].q == Q_FIX {
            let (h, v) = step(w[0], w[1]);
            jump_h_m = jump_h_m.max(h);
            jump_v_m = jump_v_m.max(v);
        }
    }
    let lo = i.saturating_sub(window + 1);
    let hi = i + window;
    let (mut sh, mut sv, mut mh, mut mv, mut n) = (0.0, 0.0, 0.0f64, 0.0f64, 0usize);
    for (k, w) in counted.windows(2).enumerate() {
        if (lo..hi).contains(&k) || w[0].q != Q_FIX || w[1].q != Q_FIX {
            continue;
        }
        let (h, v) = step(w[0], w[1]);
        sh += h * h;
        sv += v * v;
        mh = mh.max(h);
        mv = mv.max(v);
        n += 1;
    }
    let rms = |s: f64| {
        if n > 0 {
            (s / n as f64).sqrt()
        } else {
            f64::NAN
        }
    };
    SwitchStats {
        fixed_before: fixed(before),
        fixed_after: fixed(after),
        epochs_before: before.len(),
        epochs_after: after.len(),
        fix_kept: !around.is_empty() && around.iter().all(|e| e.q == Q_FIX),
        jump_h_m,
        jump_v_m,
        step_h_rms_m: rms(sh),
        step_h_max_m: mh,
        step_v_rms_m: rms(sv),
        step_v_max_m: mv,
    }
}

/// Checks that a recording is a standard stream — every byte belongs to a
/// CRC-valid frame, every frame decodes, each epoch comes with MSM, at
/// least one 1005/1006 and one reference position throughout (where it
/// says `same_position`) — and returns the MSM message count.
pub fn assert_standard_stream(rec: &Recording, same_position: bool) -> u64 {
    let bytes = std::fs::read(&rec.path).expect("recording");
    let framed: usize = super::support::valid_frames(&bytes)
        .iter()
        .map(|(_, f)| f.len())
        .sum();
    assert_eq!(
        framed,
        bytes.len(),
        "bytes outside CRC-valid frames in the stream"
    );
    assert_eq!(
        rec.errors, 0,
        "frames that do not decode: {:?}",
        rec.messages
    );
    let msm: u64 = rec
        .messages
        .iter()
        .filter(|(t, _)| (1071..=1137).contains(*t))
        .map(|(_, n)| n)
        .sum();
    assert!(
        msm as usize >= rec.epochs.len() && !rec.epochs.is_empty(),
        "{} epochs, messages {:?}",
        rec.epochs.len(),
        rec.messages
    );
    let first = rec.arps.first().expect("no 1005/1006 in the stream");
    if same_position {
        for a in &rec.arps {
            assert!(
                horizontal_m(a.pos_ecef_m, first.pos_ecef_m) < 1e-3,
                "the reference position moved: {a:?} vs {first:?}"
            );
        }
    }
    msm
}

/// The DF003 station IDs of the epochs before and at/after `at`.
pub fn station_ids(
    rec: &Recording,
    at: GpsTime,
) -> (
    std::collections::BTreeSet<u16>,
    std::collections::BTreeSet<u16>,
) {
    let before = rec
        .epochs
        .iter()
        .filter(|e| e.0.diff_s(at) < 0.0)
        .map(|e| e.1)
        .collect();
    let after = rec
        .epochs
        .iter()
        .filter(|e| e.0.diff_s(at) >= 0.0)
        .map(|e| e.1)
        .collect();
    (before, after)
}

/// Distinct epoch times of a recording.
pub fn distinct_epochs(rec: &Recording) -> usize {
    let mut t: Vec<i64> = rec
        .epochs
        .iter()
        .map(|e| (e.0.diff_s(GpsTime::new(0, 0.0)) * 1000.0).round() as i64)
        .collect();
    t.sort_unstable();
    t.dedup();
    t.len()
}

/// The switch statistics as JSON, with the tolerances applied.
pub fn switch_json(sw: &SwitchStats, tol_h_m: f64, tol_v_m: f64) -> serde_json::Value {
    serde_json::json!({
        "fix_kept": sw.fix_kept,
        "fixed_before": sw.fixed_before,
        "epochs_before": sw.epochs_before,
        "fixed_after": sw.fixed_after,
        "epochs_after": sw.epochs_after,
        "jump_h_m": sw.jump_h_m,
        "jump_v_m": sw.jump_v_m,
        "step_h_rms_m": sw.step_h_rms_m,
        "step_h_max_m": sw.step_h_max_m,
        "step_v_rms_m": sw.step_v_rms_m,
        "step_v_max_m": sw.step_v_max_m,
        "tolerance_h_m": tol_h_m,
        "tolerance_v_m": tol_v_m,
    })
}

/// With leveling, from a run's summary (`station_ids_*`, `switch` as
/// [`switch_json`] writes it): the rover keeps its virtual station, its
/// fix and its position through the switch.
pub fn assert_switch_survived(s: &serde_json::Value) {
    assert_eq!(
        s["station_ids_before"], s["station_ids_after"],
        "with leveling the station ID survives the switch: {s}"
    );
    let sw = &s["switch"];
    assert!(
        sw["fix_kept"].as_bool() == Some(true),
        "the fix did not survive the switch: {s}"
    );
    let f = |k: &str| sw[k].as_f64().unwrap_or(f64::NAN);
    assert!(
        f("jump_h_m") <= f("tolerance_h_m") && f("jump_v_m") <= f("tolerance_v_m"),
        "position jump at the switch: {s}"
    );
}

/// Without leveling: the switch announces a new station ID.
pub fn assert_new_station_announced(s: &serde_json::Value) {
    let before = s["station_ids_before"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    let after = s["station_ids_after"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert!(
        !after.iter().all(|id| before.contains(id)),
        "with leveling off the switch must announce a new station ID: {s}"
    );
}

/// The largest step between consecutive fixed epochs allowed at a switch:
/// four times the RMS step measured away from it, never below `floor_m`.
/// (Not the largest step seen away from it: one wrong fix elsewhere in the
/// run would excuse any jump at the switch.)
pub fn jump_tolerance(rms_m: f64, floor_m: f64) -> f64 {
    let t = 4.0 * rms_m;
    if t.is_finite() {
        t.max(floor_m)
    } else {
        floor_m
    }
}

/// With `CNRTK_E2E_OUT=DIR`: the per-epoch details (JSON, with `summary`)
/// and the SVG plot of the horizontal error over time, as `DIR/NAME.*`.
pub fn write_figures(
    name: &str,
    title: &str,
    stats: &cnrtk_tools::eval::rover::RoverStats,
    errors: &[EpochError],
    summary: &serde_json::Value,
) {
    let Some(out) = std::env::var_os("CNRTK_E2E_OUT") else {
        return;
    };
    let out = PathBuf::from(out);
    std::fs::create_dir_all(&out).expect("CNRTK_E2E_OUT");
    let mut details = cnrtk_tools::eval::rover::details_json(stats, errors);
    details["e2e"] = summary.clone();
    std::fs::write(
        out.join(format!("{name}.json")),
        serde_json::to_string_pretty(&details).expect("json"),
    )
    .expect("write details");
    let svg = cnrtk_tools::eval::rover::horizontal_error_svg(errors, title);
    std::fs::write(out.join(format!("{name}.svg")), svg).expect("write svg");
}

/// A decompressed copy of a `.gz` data file in `dir`.
pub fn unpacked(data_rel: &str, dir: &Path) -> PathBuf {
    let src = super::support::data_dir().join(data_rel);
    let name = src
        .file_name()
        .and_then(|n| n.to_str())
        .map(|n| n.trim_end_matches(".gz").to_string())
        .expect("file name");
    let out = dir.join(name);
    let text = cnrtk_tools::rinex::read_text(&src).expect("data file (CNRTK_DATA)");
    std::fs::write(&out, text).expect("write");
    out
}

/// Change of the geometry-free phase combination L1·λ1 − L2·λ2 of each
/// GPS satellite of a (converted) stream from the epoch before `at` to the
/// first epoch at or after it, metres: a jump common to every satellite
/// cancels in double differences, but RTKLIB's geometry-free slip detector
/// (`detslp_gf`, 5 cm default) flags each satellite and resets it.
pub fn gf_jumps_m(obs: &Path, at: GpsTime) -> Vec<(String, f64)> {
    use cnrtk_gnss::signal::wavelength_m;
    // convbin writes a station change as a RINEX event record our reader
    // does not take: no figure then.
    let Ok(f) = cnrtk_tools::rinex::obs::read_obs(obs) else {
        return Vec::new();
    };
    let i = f.epochs.partition_point(|e| e.time.diff_s(at) < -1e-6);
    let (Some(a), Some(b)) = (
        i.checked_sub(1).and_then(|k| f.epochs.get(k)),
        f.epochs.get(i),
    ) else {
        return Vec::new();
    };
    let gf = |s: &cnrtk_gnss::SatObs| -> Option<f64> {
        let mut l = [None, None];
        for sig in &s.signals {
            let band = match sig.code.to_string().chars().next() {
                Some('1') => 0,
                Some('2') => 1,
                _ => continue,
            };
            if let (Some(p), Some(w)) =
                (sig.phase_cycles, wavelength_m(s.sat.system, sig.code, None))
            {
                l[band].get_or_insert(p * w);
            }
        }
        Some(l[0]? - l[1]?)
    };
    b.sats
        .iter()
        .filter_map(|sb| {
            let sa = a.sat(sb.sat)?;
            Some((sb.sat.to_string(), gf(sb)? - gf(sa)?))
        })
        .collect()
}

/// An epoch, the median geometry-free jump there (m) and each satellite's.
pub type GfJump = (GpsTime, f64, Vec<(String, f64)>);

/// The epoch within `epochs` epochs of `near` whose geometry-free jump
/// ([`gf_jumps_m`]) is largest in median over the satellites: (epoch, the
/// median jump in metres, the jumps).
pub fn largest_gf_jump(obs: &Path, near: GpsTime, epochs: i32, interval_s: f64) -> Option<GfJump> {
    let mut best: Option<GfJump> = None;
    for k in -epochs..=epochs {
        let t = near.add_s(f64::from(k) * interval_s);
        let j = gf_jumps_m(obs, t);
        if j.is_empty() {
            continue;
        }
        let mut v: Vec<f64> = j.iter().map(|x| x.1).collect();
        v.sort_by(f64::total_cmp);
        let median = v[v.len() / 2];
        if best.as_ref().is_none_or(|b| median.abs() > b.1.abs()) {
            best = Some((t, median, j));
        }
    }
    best
}
