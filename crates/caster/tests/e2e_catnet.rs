//! End to end on real data, a static user (issue #7 item 5, the paper's
//! user 2): `cnrtk replay` (in-process) uploads the CatNet stations GARR,
//! CREU and EBRE of 2010-03-18 into cnrtkd at high speed; two networks
//! N1 = GARR → CREU, EBRE and N2 = EBRE → GARR, CREU serve a `vrs` mount;
//! RTKLIB `str2str` connects as the rover sending MATA's GGA and records
//! the stream; when the recording reaches the switch epoch the rover is
//! pinned from N1 to N2 (`POST /admin/pin`); `convbin` turns the recording
//! into RINEX and `rnx2rtkp` (kinematic GPS L1/L2, continuous AR) solves
//! MATA's own observations against it; `cnrtk_tools::eval::rover`
//! compares with MATA's known coordinates (its RINEX header ARP).
//!
//! The data move by whole GPS weeks to the week of the wall clock before
//! they are replayed (cnrtkd resolves the week of GPS-only streams from its
//! clock); times of week stay, so `convbin -tr 2010/03/18` gives the
//! recording its 2010 times back.
//!
//! Window 07:00–11:00 GPST (480 epochs at 30 s), switch at 10:00,
//! statistics after 08:00 (the engine's network AR and the rover's float
//! solution converge in the first hour). Data time runs at
//! [`SPEED`] × wall time; the pin is sent when the recorded stream reaches
//! the switch epoch, and the switch is taken at the first recorded epoch
//! after the pin was answered.
//!
//! Checks, both leveling modes: the stream is standard (every byte belongs
//! to a CRC-valid frame, every frame decodes, `convbin` gives one RINEX
//! epoch per recorded epoch, 1006 carries the virtual position = the GGA
//! position). With `leveling = "master"`: the station ID is the same
//! before and after the switch, and the fix survives it: every epoch from
//! the last before to [`SWITCH_WINDOW`] after is fixed and no step between
//! consecutive fixed epochs there exceeds the tolerance [`jump_tolerance`]
//! derived from the steps measured away from the switch. With
//! `leveling = "off"` the stream announces a new station ID at the switch
//! and the figures show what the rover does with it. Figures (fix rate,
//! 2DRMS, vertical RMS, the switch statistics) are printed as one JSON
//! line per run; with `CNRTK_E2E_OUT=DIR` the details and an SVG of the
//! horizontal error over time are written there.

#[path = "../src/demo.rs"]
#[allow(dead_code)]
mod demo;
#[path = "support/e2e.rs"]
mod e2e;
mod support;

use std::path::{Path, PathBuf};

use std::time::{Duration, Instant};

use cnrtk_gnss::coord::ecef_to_geodetic;
use cnrtk_gnss::GpsTime;
use cnrtk_proto::ntrip::NtripVersion;
use cnrtk_tools::eval::rover::{self, RoverOptions, Truth};
use cnrtk_tools::replay::{self, Output, ReplayOptions};
use cnrtk_tools::scenario::{self, parse_gpst};
use e2e::*;
use serde_json::json;
use support::{phc, TestCaster};

/// Data seconds per wall second.
const SPEED: f64 = 120.0;
const START: &str = "2010-03-18T07:00:00";
const END: &str = "2010-03-18T11:00:00";
const SWITCH: &str = "2010-03-18T10:00:00";
/// Convergence left out of the statistics.
const SKIP_S: f64 = 3600.0;
/// Epochs after the switch that must stay fixed (5 min at 30 s).
const SWITCH_WINDOW: usize = 10;
const MOUNT: &str = "CNRTK_VRS";

/// The mount the rover reads: the `vrs` mount; `CNRTK_E2E_MOUNT=GARR0`
/// debugs the harness against the GARR relay (a single-base baseline:
/// the VRS-only checks and the pin answer are then skipped).
fn mount() -> String {
    std::env::var("CNRTK_E2E_MOUNT").unwrap_or_else(|_| MOUNT.to_string())
}

fn catnet() -> scenario::Scenario {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/scenarios/catnet.toml");
    // ${CNRTK_DATA} in the file: the variable, else ../shared/data beside
    // the workspace root.
    let mut scn = scenario::load(&file).expect("config/scenarios/catnet.toml loads");
    scn.start = parse_gpst(START);
    scn.end = parse_gpst(END);
    scn
}

fn toml(leveling: &str, hash: &str) -> String {
    let station = |id: &str| {
        format!("[[station]]\nid = \"{id}\"\nsource = {{ upload = \"{id}\", password_env = \"UP_PW\" }}\n")
    };
    format!(
        r#"
[limits]
rover_max_lag_s = 120.0
rover_queue_bytes = 4194304

[engine]
leveling = "{leveling}"
root_network = "N1"
# The data run 120× faster than real time: a 0.1 s wait for a late station
# is 12 s of data (the default 2 s would be 4 min).
epoch_deadline_s = 0.1

{}{}{}
[[network]]
id = "N1"
master = "GARR"
auxiliaries = ["CREU", "EBRE"]

[[network]]
id = "N2"
master = "EBRE"
auxiliaries = ["GARR", "CREU"]

[[mount]]
name = "{MOUNT}"
kind = "vrs"
format = "msm7"

[[mount]]
name = "GARR0"
kind = "station"
station = "GARR"

[[user]]
name = "rover"
password_hash = "{hash}"
mounts = ["{MOUNT}", "GARR0"]
"#,
        station("GARR"),
        station("CREU"),
        station("EBRE"),
    )
}

/// What one run recorded.
struct Run {
    dir: PathBuf,
    /// Engine states (network status/stations present, the rover's network)
    /// as `/status` gave them, with the engine's latest epoch.
    timeline: Vec<EngineState>,
    recording: Recording,
    /// The first recorded epoch after the pin was answered.
    switch_at: GpsTime,
    pin_status: u16,
    replay: replay::ReplayStats,
}

/// One change of what `/status` says about the networks and the rover.
#[derive(Debug, Clone, PartialEq)]
struct EngineState {
    recorded: Option<GpsTime>,
    state: String,
}

fn engine_state(status: &serde_json::Value, near: GpsTime) -> Option<EngineState> {
    let nets = status["engine"]["networks"].as_array()?;
    // The engine's latest epoch, back in the recording's (2010) weeks.
    let recorded = status["engine"]["last_epoch"]["tow_s"]
        .as_f64()
        .map(|tow| GpsTime::nearest_with_tow(tow, near));
    let mut state: Vec<String> = nets
        .iter()
        .map(|n| {
            format!(
                "{}:{}/{}",
                n["id"].as_str().unwrap_or("?"),
                n["status"].as_str().unwrap_or("?"),
                n["stations_present"].as_u64().unwrap_or(0)
            )
        })
        .collect();
    if let Some(r) = status["rovers"].as_array().and_then(|r| r.first()) {
        state.push(format!("rover:{}", r["station"].as_str().unwrap_or("-")));
    }
    Some(EngineState {
        recorded,
        state: state.join(" "),
    })
}

/// A station silent over `[from, to)` GPST (its upload sends nothing for
/// those epochs).
#[derive(Debug, Clone, Copy)]
struct Gap {
    station: &'static str,
    from: &'static str,
    to: &'static str,
}

async fn run(leveling: &str) -> Run {
    run_with(leveling, "", &[]).await
}

async fn run_with(leveling: &str, name: &str, gaps: &[Gap]) -> Run {
    for tool in ["str2str", "convbin", "rnx2rtkp"] {
        require(tool);
    }
    let dir = scratch(&format!("e2e-catnet-{leveling}{name}"));
    let scn = catnet();
    let (mut stations, store) = replay::load(&scn).expect("CatNet RINEX (CNRTK_DATA)");
    stations.retain(|s| ["GARR", "CREU", "EBRE"].contains(&s.id.as_str()));
    for g in gaps {
        let (from, to) = (
            parse_gpst(g.from).expect("gap"),
            parse_gpst(g.to).expect("gap"),
        );
        let st = stations
            .iter_mut()
            .find(|s| s.id == g.station)
            .expect("gap station");
        st.epochs
            .retain(|e| e.time.diff_s(from) < 0.0 || e.time.diff_s(to) >= 0.0);
    }
    assert_eq!(stations.len(), 3);
    // cnrtkd takes the GPS week of a GPS-only stream from its wall clock:
    // the data move by whole weeks to the current one (times of week, and
    // so orbits, clocks and the recording's RINEX times, stay as recorded).
    let dt_s = f64::from(demo::weeks_to_now(scn.start.expect("window"))) * demo::WEEK_S;
    let store = replay::shift_recording(&mut stations, &store, dt_s);
    let mata = cnrtk_tools::eval::station_position_ecef_m(&scn, "MATA").expect("MATA ARP");
    let start = scn.start.expect("window");
    let switch = parse_gpst(SWITCH).expect("switch time");

    let caster = TestCaster::start(&toml(leveling, &phc("rover-pw")), &[("UP_PW", "up")]).await;
    let rec_path = dir.join("rover.rtcm3");
    let mount = mount();
    let _rover = str2str_rover(
        caster.ntrip.port(),
        &mount,
        "rover",
        "rover-pw",
        ecef_to_geodetic(mata),
        &rec_path,
        &dir.join("str2str.log"),
    );
    caster
        .wait_metric(&format!("cnrtk_rovers{{mount=\"{mount}\"}}"), |v| v == 1.0)
        .await;

    let addr = caster.ntrip.to_string();
    let replayer = tokio::task::spawn_blocking(move || {
        let opts = ReplayOptions {
            speed: SPEED,
            ..ReplayOptions::default()
        };
        replay::replay(
            &stations,
            &store,
            Output::Upload {
                addr,
                version: NtripVersion::V1,
                password: "up".to_string(),
            },
            &opts,
        )
    });

    let mut recording = Recording::new(&rec_path, start);
    let mut pinned: Option<(u16, Option<GpsTime>)> = None;
    let mut switch_at = None;
    let mut quiet_since = Instant::now();
    let mut last_len = 0;
    let mut timeline = Vec::new();
    let mut last_status = Instant::now();
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        tokio::time::sleep(Duration::from_millis(40)).await;
        recording.poll();
        if recording.len() != last_len {
            last_len = recording.len();
            quiet_since = Instant::now();
        }
        let latest = recording.latest();
        if pinned.is_none() && latest.is_some_and(|t| t.diff_s(switch) >= -1e-6) {
            let (status, body) =
                http(caster.admin, "POST", "/admin/pin?user=rover&network=N2").await;
            assert!(
                status == 200 || mount != MOUNT,
                "pin refused: {status} {body}"
            );
            recording.poll();
            pinned = Some((status, recording.latest()));
        }
        if let (Some((_, at_pin)), None) = (pinned, switch_at) {
            switch_at = recording
                .epochs
                .iter()
                .map(|e| e.0)
                .find(|t| at_pin.is_none_or(|p| t.diff_s(p) > 1e-6));
        }
        if last_status.elapsed() > Duration::from_millis(200) {
            last_status = Instant::now();
            let (_, body) = caster.admin_get("/status").await;
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&body) {
                if let Some(entry) = engine_state(&v, start) {
                    if timeline
                        .last()
                        .is_none_or(|l: &EngineState| l.state != entry.state)
                    {
                        timeline.push(entry);
                    }
                }
            }
        }
        let done = replayer.is_finished();
        if done && quiet_since.elapsed() > Duration::from_millis(1500) {
            break;
        }
        assert!(Instant::now() < deadline, "the run took more than 10 min");
    }
    let stats = replayer
        .await
        .expect("replay thread")
        .expect("replay into cnrtkd");
    let (_, status) = caster.admin_get("/status").await;
    std::fs::write(dir.join("status.json"), status).expect("write status");
    drop(_rover);
    caster.stop().await;
    recording.finish();
    let (pin_status, _) = pinned.expect("the recording reached the switch epoch");
    Run {
        dir,
        timeline,
        recording,
        switch_at: switch_at.expect("epochs after the pin"),
        pin_status,
        replay: stats,
    }
}

/// Checks the stream and solves MATA against it; returns the summary.
fn evaluate(leveling: &str, run: &Run) -> serde_json::Value {
    let scn = catnet();
    let start = scn.start.expect("window");
    let end = scn.end.expect("window");
    let mata = cnrtk_tools::eval::station_position_ecef_m(&scn, "MATA").expect("MATA ARP");
    let rec = &run.recording;

    // A standard stream, the virtual station at the GGA position.
    assert_standard_stream(rec, true);
    // The VRS starts once the engine serves the network (its first network
    // fixes); it must cover the statistics window to the end.
    let first_epoch = rec.epochs[0].0;
    let last_epoch = rec.epochs[rec.epochs.len() - 1].0;
    assert!(
        first_epoch.diff_s(start) <= SKIP_S && end.diff_s(last_epoch) < 60.0,
        "the stream covers {} to {} only",
        rover::calendar_string(first_epoch),
        rover::calendar_string(last_epoch)
    );
    let base = rec.arps[0].pos_ecef_m;
    let gga_offset_m = horizontal_m(mata, base);
    assert!(
        gga_offset_m < 0.5 || mount() != MOUNT,
        "1006 {base:?} is {gga_offset_m} m from the GGA position"
    );
    let (ids_before, ids_after) = station_ids(rec, run.switch_at);

    // convbin decodes every epoch.
    let obs = run.dir.join("vrs.obs");
    let rinex_epochs = convbin(&rec.path, start, &obs, &run.dir.join("vrs.nav"));
    assert_eq!(
        rinex_epochs,
        distinct_epochs(rec),
        "convbin epochs vs recorded epochs"
    );

    // rnx2rtkp: MATA (its own RINEX) against the VRS, broadcast orbits.
    let rover_obs = unpacked("rinex/catnet_2010-03-18/MATA0770.10o.gz", &run.dir);
    let nav = unpacked("rinex/catnet_2010-03-18/brdc0770.10n.gz", &run.dir);
    let pos = run.dir.join("mata.pos");
    rnx2rtkp(
        &rover_obs,
        &obs,
        &[&nav],
        base,
        (start, end),
        RoverAr::Continuous,
        &pos,
    );
    let sol = rover::read_pos(&pos).expect("rnx2rtkp solution");
    let opts = RoverOptions {
        from: Some(start),
        to: Some(end),
        skip_s: SKIP_S,
    };
    let (stats, errors) =
        rover::evaluate(&sol, &Truth::Fixed(mata), &opts, &pos).expect("eval rover");
    let switch_at = run.switch_at;
    let sw = switch_stats(&errors, switch_at, SWITCH_WINDOW);
    let tol_h = jump_tolerance(sw.step_h_rms_m, 0.03);
    let tol_v = jump_tolerance(sw.step_v_rms_m, 0.05);
    let summary = json!({
        "suite": "catnet",
        "leveling": leveling,
        "mount": mount(),
        "speed": SPEED,
        "window": [START, END],
        "switch_requested": SWITCH,
        "switch_at": rover::calendar_string(run.switch_at),
        "pin_status": run.pin_status,
        "recorded_epochs": rec.epochs.len(),
        "first_epoch": rover::calendar_string(first_epoch),
        "rinex_epochs": rinex_epochs,
        "messages": rec.messages,
        "replay_dropped": run.replay.dropped,
        "station_ids_before": ids_before,
        "station_ids_after": ids_after,
        "vrs_offset_from_gga_m": gga_offset_m,
        "fix_rate": stats.fix_rate,
        "h_2drms_m": stats.h_2drms_m,
        "v_rms_m": stats.v_rms_m,
        "fix_losses": stats.fix_losses,
        "loss_epochs": stats.loss_epochs,
        "h_2drms_m_all": stats.h_2drms_m_all,
        "v_rms_m_all": stats.v_rms_m_all,
        "epochs": stats.epochs,
        "switch": switch_json(&sw, tol_h, tol_v),
        "gf_jump_near_switch": largest_gf_jump(&obs, switch_at, 2, 30.0)
            .map(|(t, median, jumps)| json!({"epoch": rover::calendar_string(t), "median_m": median, "jumps_m": jumps})),
        "status_timeline": run
            .timeline
            .iter()
            .map(|e| json!([e.recorded.map(rover::calendar_string), e.state]))
            .collect::<Vec<_>>(),
    });
    println!("{summary}");
    write_figures(
        &format!("e2e_catnet_{leveling}"),
        &format!(
            "CatNet MATA vs cnrtkd VRS, leveling {leveling}, pin N1→N2 at {}",
            rover::calendar_string(run.switch_at)
        ),
        &stats,
        &errors,
        &summary,
    );
    summary
}

/// The mission's claim on real data: with leveling the rover keeps its
/// virtual station, its fix and its position through the network change.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn leveled_vrs_keeps_its_station_id_and_the_fix_through_a_pinned_network_change() {
    let run = run("master").await;
    let s = evaluate("master", &run);
    assert_switch_survived(&s);
    // The rover fixes with this stream at all (measured 0.50 after the
    // network AR's stricter L1 validation, 0.64 before: the VRS serves only
    // network-fixed signals, 4–5 satellites here).
    assert!(s["fix_rate"].as_f64().unwrap_or(0.0) > 0.4, "{s}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unleveled_vrs_announces_a_new_station_at_a_pinned_network_change() {
    let run = run("off").await;
    let s = evaluate("off", &run);
    assert_new_station_announced(&s);
}

/// The states `/status` gave while the recording was inside `[from, to)`,
/// and the last one before.
fn states_within(run: &Run, from: GpsTime, to: GpsTime) -> Vec<String> {
    let mut out = Vec::new();
    for (i, e) in run.timeline.iter().enumerate() {
        let t = e.recorded;
        let inside = t.is_some_and(|t| t.diff_s(from) >= 0.0 && t.diff_s(to) < 0.0);
        let next_inside = run.timeline.get(i + 1).is_some_and(|n| {
            n.recorded
                .is_some_and(|t| t.diff_s(from) >= 0.0 && t.diff_s(to) < 0.0)
        });
        if inside || (next_inside && t.is_none_or(|t| t.diff_s(from) < 0.0)) {
            out.push(e.state.clone());
        }
    }
    out
}

/// Whether a timeline state shows `network` with 2 of its 3 stations.
fn short_of_a_station(state: &str, network: &str) -> bool {
    state
        .split_whitespace()
        .any(|t| t.starts_with(&format!("{network}:")) && t.ends_with("/2"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rovers_keep_receiving_through_station_outages_and_status_reports_them() {
    // CREU (auxiliary of N1 and N2) silent 08:20–08:30, GARR (master of
    // N1, the rover's network until the pin at 10:00) silent 09:00–09:10.
    let aux = Gap {
        station: "CREU",
        from: "2010-03-18T08:20:00",
        to: "2010-03-18T08:30:00",
    };
    let master = Gap {
        station: "GARR",
        from: "2010-03-18T09:00:00",
        to: "2010-03-18T09:10:00",
    };
    let run = run_with("master", "-faults", &[aux, master]).await;
    assert_standard_stream(&run.recording, true);
    let t = |s: &str| parse_gpst(s).expect("time");
    let epochs_in = |from: GpsTime, to: GpsTime| {
        run.recording
            .epochs
            .iter()
            .filter(|e| e.0.diff_s(from) >= 0.0 && e.0.diff_s(to) < 0.0)
            .count()
    };
    let ids_in = |from: GpsTime, to: GpsTime| {
        run.recording
            .epochs
            .iter()
            .filter(|e| e.0.diff_s(from) >= 0.0 && e.0.diff_s(to) < 0.0)
            .map(|e| e.1)
            .collect::<std::collections::BTreeSet<u16>>()
    };
    let aux_states = states_within(&run, t(aux.from), t(aux.to));
    let master_states = states_within(&run, t(master.from), t(master.to));
    let summary = json!({
        "suite": "catnet-faults",
        "aux_gap": [aux.station, aux.from, aux.to],
        "epochs_during_aux_gap": epochs_in(t(aux.from), t(aux.to)),
        "ids_around_aux_gap": ids_in(t(aux.from).add_s(-600.0), t(aux.to).add_s(600.0)),
        "status_during_aux_gap": aux_states,
        "master_gap": [master.station, master.from, master.to],
        "epochs_during_master_gap": epochs_in(t(master.from), t(master.to)),
        "ids_around_master_gap": ids_in(t(master.from).add_s(-600.0), t(master.to).add_s(600.0)),
        "status_during_master_gap": master_states,
        "status_timeline": run
            .timeline
            .iter()
            .map(|e| json!([e.recorded.map(rover::calendar_string), e.state]))
            .collect::<Vec<_>>(),
    });
    println!("{summary}");
    // /status shows N1 short of a station during each outage.
    assert!(
        aux_states.iter().any(|s| short_of_a_station(s, "N1")),
        "/status does not show N1 short of CREU: {summary}"
    );
    assert!(
        master_states.iter().any(|s| short_of_a_station(s, "N1")),
        "/status does not show N1 without its master: {summary}"
    );
    // The rover keeps its station ID and keeps receiving through the
    // auxiliary's outage (20 epochs).
    assert_eq!(
        ids_in(t(aux.from).add_s(-600.0), t(aux.to).add_s(600.0)).len(),
        1,
        "the auxiliary outage changed the station ID: {summary}"
    );
    assert_eq!(
        epochs_in(t(aux.from), t(aux.to)),
        20,
        "epochs lost during the auxiliary outage: {summary}"
    );
    // The master's outage: the rover falls back to the other network (N2,
    // master EBRE) as a new station and keeps receiving (the first epoch
    // may be lost to the deadline).
    assert!(
        epochs_in(t(master.from), t(master.to)) >= 18,
        "epochs lost during the master outage: {summary}"
    );
    assert_eq!(
        ids_in(t(master.from).add_s(-600.0), t(master.to).add_s(600.0)).len(),
        2,
        "the fallback from N1 to N2 must announce a new station: {summary}"
    );
    assert!(
        master_states.iter().any(|s| s.ends_with("rover:N2")),
        "/status does not show the rover moved to N2: {summary}"
    );
}
