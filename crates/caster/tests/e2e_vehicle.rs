//! End to end with a simulated moving vehicle (issue #7 item 5, the
//! paper's user 1): `cnrtk sim --layout metro2` (in-process, seed
//! [`SEED`], 1 Hz) streams its four stations live into cnrtkd (upload
//! sources; N1 = A → B, C and N2 = D → B, C share the B–C side at
//! 127.00° E) while it generates them; the vehicle V1 waits at its start
//! (126.93° E, inside N1) for [`DEPART_S`] — the engine's network AR
//! converges meanwhile — and then drives east at 20 m/s into N2 (127.07°
//! E). Our test client sends the vehicle's GGA to the `vrs` mount epoch by
//! epoch (its position at each received epoch, from the layout's track
//! model, the same one the sim's `V1_track.csv` is written from) and
//! records the stream, so cnrtkd chooses the network from GGA alone.
//! `convbin` turns the recording into RINEX, `rnx2rtkp` (kinematic GPS
//! L1/L2, fix-and-hold after 30 epochs of lock) solves V1's simulated observations against it and
//! `cnrtk_tools::eval::rover` takes the errors against the true track.
//!
//! The switch epoch is the network change `/status` reports for the
//! session when it reports one, else the epoch the GGA crosses the B–C
//! side. Checks as in `e2e_catnet.rs`: a standard stream, a 1006 at the
//! first GGA; with `leveling = "master"` the station ID and the fix survive
//! the switch without a position jump beyond the tolerance from the
//! measured epoch-to-epoch noise; with `"off"` a new station ID is
//! announced at the switch. Figures as one JSON line per run (and with
//! `CNRTK_E2E_OUT=DIR` the details and a plot of the horizontal error).

#[path = "../src/demo.rs"]
#[allow(dead_code)]
mod demo;
#[path = "support/e2e.rs"]
mod e2e;
mod support;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use cnrtk_gnss::coord::geodetic_to_ecef;
use cnrtk_gnss::GpsTime;
use cnrtk_proto::gga::Gga;
use cnrtk_proto::message::{DecodedItem, RtcmDecoder, TimeReference};
use cnrtk_proto::ntrip::NtripVersion;
use cnrtk_tools::eval::rover::{self, read_track, RoverOptions, Truth};
use cnrtk_tools::replay::Output;
use cnrtk_tools::sim::layout::{metro2, Layout};
use cnrtk_tools::sim::live::{simulate_live, LiveOptions};
use cnrtk_tools::sim::SimOptions;
use e2e::*;
use serde_json::json;
use support::{connect_rover, phc, Answer, TestCaster};
use tokio::io::AsyncWriteExt;

const SEED: u64 = 7;
/// The vehicle leaves this long after the start of the simulation.
const DEPART_S: f64 = 900.0;
/// Data after the vehicle stops.
const TAIL_S: f64 = 60.0;
/// Data seconds per wall second.
const SPEED: f64 = 25.0;
/// The rover solution starts this long after the start (the engine's
/// first network fixes), the statistics 300 s later.
const SOLVE_FROM_S: f64 = 300.0;
const SKIP_S: f64 = 300.0;
/// Epochs either side of the switch in the switch statistics (30 s).
const SWITCH_WINDOW: usize = 30;
const MOUNT: &str = "CNRTK_VRS";
/// The mount's hysteresis: the rover changes network once N2's triangle is
/// this much nearer than N1's (the default 5 km would leave the switch to
/// the last seconds of the drive).
const SWITCH_MARGIN_M: f64 = 1000.0;
/// The mount's dwell time; cnrtkd counts it in wall time, which runs
/// [`SPEED`] times slower than the data here (2 s = 50 s of data).
const DWELL_S: f64 = 2.0;
/// The rover engine's ambiguity resolution: fix-and-hold, a satellite
/// entering it after 30 epochs (30 s) of lock. The VRS adds a satellite
/// when the network has fixed it; with RTKLIB's default (continuous AR,
/// every satellite at once) each added satellite puts the rover float for
/// minutes, wherever it drives (measured: seed 7, G08 added at 02:20:34
/// — fix rate 0.47 after 02:15 continuous, 1.00 with this setting).
const ROVER_AR_LOCK_EPOCHS: u32 = 30;
/// How late (data seconds) `/status` may show the network change.
const STATUS_LAG_S: f64 = 8.0;

fn layout() -> Layout {
    let mut l = metro2();
    l.vehicles[0].depart_s = DEPART_S;
    l
}

fn sim_options(dir: &std::path::Path) -> SimOptions {
    let l = layout();
    let v = &l.vehicles[0];
    let drive_s = v.length_m() / v.speed_m_s;
    let mut o = SimOptions::new(l, SEED, dir.to_path_buf());
    o.duration_s = (DEPART_S + drive_s + TAIL_S).ceil();
    o.gap_rate_per_h = 0.0;
    // The orbits (2010-03-18) and the simulation move by whole GPS weeks to
    // the week of the wall clock, from which cnrtkd resolves the week of
    // GPS-only streams (as `cnrtkd --demo` does).
    let weeks = demo::weeks_to_now(o.start);
    o.nav_path = demo::write_shifted_nav(&o.nav_path, weeks, dir.parent().unwrap_or(dir))
        .expect("shifted nav");
    o.start = o.start.add_s(f64::from(weeks) * demo::WEEK_S);
    o
}

fn toml(layout: &Layout, leveling: &str, hash: &str) -> String {
    let mut t = format!(
        "[limits]\nrover_max_lag_s = 120.0\nrover_queue_bytes = 4194304\n\n\
         [engine]\nleveling = \"{leveling}\"\nroot_network = \"N1\"\n\n"
    );
    for s in &layout.stations {
        t += &format!(
            "[[station]]\nid = \"{0}\"\nsource = {{ upload = \"{0}\", password_env = \"UP_PW\" }}\n\n",
            s.id
        );
    }
    for n in &layout.networks {
        let aux: Vec<String> = n.auxiliaries.iter().map(|a| format!("\"{a}\"")).collect();
        t += &format!(
            "[[network]]\nid = \"{}\"\nmaster = \"{}\"\nauxiliaries = [{}]\n\n",
            n.id,
            n.master,
            aux.join(", ")
        );
    }
    t += &format!(
        "[[mount]]\nname = \"{MOUNT}\"\nkind = \"vrs\"\nformat = \"msm7\"\nswitch_margin_m = {SWITCH_MARGIN_M:.1}\ndwell_s = {DWELL_S:.1}\n\n\
         [[user]]\nname = \"car\"\npassword_hash = \"{hash}\"\nmounts = [\"{MOUNT}\"]\n"
    );
    t
}

/// The network the first rover session is on, as `/status` gives it.
fn status_network(status: &serde_json::Value) -> Option<String> {
    let rover = status["rovers"].as_array()?.first()?;
    ["station", "network"]
        .iter()
        .find_map(|k| rover[*k].as_str().map(String::from))
}

struct Run {
    dir: PathBuf,
    recording: Recording,
    /// (first epoch seen on it, network) as `/status` reported.
    networks: Vec<(GpsTime, String)>,
    ggas_sent: usize,
    start: GpsTime,
    end: GpsTime,
}

async fn run(leveling: &str) -> Run {
    for tool in ["convbin", "rnx2rtkp"] {
        require(tool);
    }
    let dir = scratch(&format!("e2e-vehicle-{leveling}"));
    let opts = sim_options(&dir.join("sim"));
    std::fs::create_dir_all(&opts.out_dir).expect("sim dir");
    let start = opts.start;
    let end = start.add_s(opts.duration_s);
    let layout = opts.layout.clone();
    let vehicle = layout.vehicles[0].clone();

    let caster =
        TestCaster::start(&toml(&layout, leveling, &phc("car-pw")), &[("UP_PW", "up")]).await;
    let first = Gga::from_position_at(vehicle.state_at(0.0).0, start).to_sentence();
    let (answer, rover) = connect_rover(
        caster.ntrip,
        MOUNT,
        "car",
        "car-pw",
        NtripVersion::V2,
        Some(first.trim_end()),
    )
    .await;
    assert!(matches!(answer, Answer::Stream), "vrs mount: {answer:?}");
    let mut rover = rover.expect("rover stream");

    let addr = caster.ntrip.to_string();
    let sim = tokio::task::spawn_blocking(move || {
        let mut live = LiveOptions::new(Output::Upload {
            addr,
            version: NtripVersion::V1,
            password: "up".to_string(),
        });
        live.speed = SPEED;
        live.max_backoff = Duration::from_secs(1);
        simulate_live(&opts, live)
    });

    // The client: a GGA of the vehicle at every epoch it receives.
    let rec_path = dir.join("vehicle.rtcm3");
    let mut decoder = RtcmDecoder::new(TimeReference::Known(start));
    let mut fed = 0usize;
    let mut ggas_sent = 1usize;
    let mut networks: Vec<(GpsTime, String)> = Vec::new();
    let mut latest: Option<GpsTime> = None;
    let mut last_status = Instant::now();
    let mut quiet_since = Instant::now();
    let deadline = Instant::now() + Duration::from_secs(900);
    loop {
        let want = rover.data.len() + 1;
        if rover.read_at_least(want, Duration::from_millis(100)).await {
            quiet_since = Instant::now();
        }
        decoder.push(&rover.data[fed..]);
        fed = rover.data.len();
        while let Some(item) = decoder.next_item() {
            if let DecodedItem::Epoch(e) = item {
                if latest.is_some_and(|l| e.time.diff_s(l) <= 1e-6) {
                    continue;
                }
                latest = Some(e.time);
                let pos = vehicle.state_at(e.time.diff_s(start) + 1.0).0;
                let gga = Gga::from_position_at(pos, e.time).to_sentence();
                let line = if gga.ends_with("\r\n") {
                    gga
                } else {
                    format!("{}\r\n", gga.trim_end())
                };
                rover
                    .stream
                    .write_all(line.as_bytes())
                    .await
                    .expect("send GGA");
                ggas_sent += 1;
            }
        }
        if last_status.elapsed() > Duration::from_millis(250) {
            last_status = Instant::now();
            let (_, body) = caster.admin_get("/status").await;
            if let (Ok(v), Some(t)) = (serde_json::from_str::<serde_json::Value>(&body), latest) {
                if let Some(n) = status_network(&v) {
                    if networks.last().is_none_or(|l| l.1 != n) {
                        networks.push((t, n));
                    }
                }
            }
        }
        if sim.is_finished() && quiet_since.elapsed() > Duration::from_millis(1500) {
            break;
        }
        assert!(Instant::now() < deadline, "the run took more than 15 min");
    }
    let (summary, live) = sim
        .await
        .expect("sim thread")
        .expect("sim live upload into cnrtkd");
    assert!(summary.epochs > 0 && live.packets > 0);
    std::fs::write(&rec_path, &rover.data).expect("write recording");
    drop(rover);
    caster.stop().await;
    let mut recording = Recording::new(&rec_path, start);
    recording.finish();
    Run {
        dir,
        recording,
        networks,
        ggas_sent,
        start,
        end,
    }
}

fn evaluate(leveling: &str, run: &Run) -> serde_json::Value {
    let layout = layout();
    let vehicle = &layout.vehicles[0];
    let rec = &run.recording;
    assert_standard_stream(rec, true);
    let base = rec.arps[0].pos_ecef_m;
    let first_gga = geodetic_to_ecef(vehicle.state_at(0.0).0);
    let gga_offset_m = horizontal_m(first_gga, base);
    assert!(
        gga_offset_m < 1.0,
        "1006 {base:?} is {gga_offset_m} m from the first GGA"
    );

    // The switch: as /status tells, else where the GGA crosses 127.00° E.
    let crossing = {
        let (a, b) = (vehicle.from.lon_rad, vehicle.to.lon_rad);
        let f = (127.0f64.to_radians() - a) / (b - a);
        run.start
            .add_s(DEPART_S + f * vehicle.length_m() / vehicle.speed_m_s)
    };
    let status_switch = run.networks.get(1).map(|n| n.0);
    // `/status` is polled every 250 ms wall time, [`SPEED`] × that in data:
    // the switch happened up to ~6 s of data before it was seen.
    let switch_at = status_switch.map_or(crossing, |t| t.add_s(-STATUS_LAG_S));
    let (ids_before, _) = station_ids(rec, switch_at.add_s(-STATUS_LAG_S));
    let (_, ids_after) = station_ids(rec, switch_at.add_s(STATUS_LAG_S));

    let obs = run.dir.join("vrs.obs");
    let rinex_epochs = convbin(&rec.path, run.start, &obs, &run.dir.join("vrs.nav"));
    assert_eq!(rinex_epochs, distinct_epochs(rec), "convbin epochs");

    let sim_dir = run.dir.join("sim");
    let nav = run.dir.join("nav-shifted.rnx");
    let pos = run.dir.join("vehicle.pos");
    let from = run.start.add_s(SOLVE_FROM_S);
    rnx2rtkp(
        &sim_dir.join("V1.obs"),
        &obs,
        &[&nav],
        base,
        (from, run.end),
        RoverAr::HoldAfterLock(ROVER_AR_LOCK_EPOCHS),
        &pos,
    );
    let sol = rover::read_pos(&pos).expect("rnx2rtkp solution");
    let track = read_track(&sim_dir.join("V1_track.csv")).expect("V1 track");
    let opts = RoverOptions {
        from: Some(from),
        to: Some(run.end),
        skip_s: SKIP_S,
    };
    let (stats, errors) =
        rover::evaluate(&sol, &Truth::Track(track), &opts, &pos).expect("eval rover");
    let sw = switch_stats(&errors, switch_at, SWITCH_WINDOW);
    let tol_h = jump_tolerance(sw.step_h_rms_m, 0.03);
    let tol_v = jump_tolerance(sw.step_v_rms_m, 0.05);
    let summary = json!({
        "suite": "vehicle",
        "leveling": leveling,
        "seed": SEED,
        "speed": SPEED,
        "depart_s": DEPART_S,
        "ggas_sent": run.ggas_sent,
        "status_networks": run.networks.iter().map(|(t, n)| json!([rover::calendar_string(*t), n])).collect::<Vec<_>>(),
        "crossing": rover::calendar_string(crossing),
        "switch_at": rover::calendar_string(switch_at),
        "switch_from_status": status_switch.is_some(),
        "recorded_epochs": rec.epochs.len(),
        "rinex_epochs": rinex_epochs,
        "messages": rec.messages,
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
        "gf_jump_near_switch": largest_gf_jump(&obs, switch_at, 5, 1.0)
            .map(|(t, median, jumps)| json!({"epoch": rover::calendar_string(t), "median_m": median, "jumps_m": jumps})),
    });
    println!("{summary}");
    write_figures(
        &format!("e2e_vehicle_{leveling}"),
        &format!(
            "metro2 vehicle V1 vs cnrtkd VRS, leveling {leveling}, switch at {}",
            rover::calendar_string(switch_at)
        ),
        &stats,
        &errors,
        &summary,
    );
    summary
}

/// The mission's claim for a vehicle: with leveling the rover keeps its
/// virtual station, its fix and its position through the network change
/// that cnrtkd makes from its GGA.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn leveled_vrs_keeps_a_driving_rover_fixed_with_its_station_id_across_the_network_boundary() {
    let run = run("master").await;
    let s = evaluate("master", &run);
    assert_switch_survived(&s);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unleveled_vrs_announces_a_new_station_when_the_rover_changes_network() {
    let run = run("off").await;
    let s = evaluate("off", &run);
    assert_new_station_announced(&s);
}
