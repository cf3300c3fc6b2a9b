//! `cnrtkd --demo` (DESIGN §4, issue #7 item 3): the whole system on one
//! machine. The simulator of `cnrtk sim` (`cnrtk_tools::sim`, the paper's
//! two-network metropolitan layout `metro2`: N1 = A → B, C and N2 = D →
//! B, C, GPS L1/L2 at 1 Hz) runs in-process and uploads every station into
//! the caster over loopback as an NTRIP 1.0 source (RTCM 10410.1 `SOURCE`,
//! 1006 + 1019 + MSM7) at the data rate, [`PASS_S`] seconds of data from
//! 02:00 GPST of the navigation day, then again from the start. The caster serves a `vrs` mount
//! [`MOUNT`], one relay mount per station (`A0`...`D0`) and the user
//! [`USER`] / [`PASSWORD`], prints an RTKLIB `str2str` rover command with a
//! GGA position inside N1, and runs until SIGINT/SIGTERM.
//!
//! Time: the broadcast orbits of the shared data are of 2010-03-18, but the
//! caster resolves the week of GPS-only streams from its wall clock (MSM
//! carries the time of week only, 1019 a 10-bit week). The demo therefore
//! moves the navigation file and the simulation by whole GPS weeks to the
//! week of the wall clock ([`shift_nav_weeks`]): times of week, and with
//! them every orbit and clock, stay exactly as broadcast.
//!
//! The simulator writes its usual files into a scratch folder under the
//! system temp directory (removed after each pass); the large ones (the
//! stations' RINEX and RTCM files and `truth.csv`) are links to
//! `/dev/null`, so a 20 h pass takes no disk space.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use argon2::password_hash::{PasswordHasher, SaltString};
use cnrtk_caster::config::Config;
use cnrtk_gnss::coord::Geodetic;
use cnrtk_gnss::time::Calendar;
use cnrtk_gnss::GpsTime;
use cnrtk_proto::ntrip::NtripVersion;
use cnrtk_tools::replay::Output;
use cnrtk_tools::sim::layout::{metro2, Layout};
use cnrtk_tools::sim::live::{simulate_live, LiveOptions};
use cnrtk_tools::sim::SimOptions;

/// The demo's `vrs` mount.
pub const MOUNT: &str = "CNRTK_VRS";
/// The demo rover account.
pub const USER: &str = "demo";
pub const PASSWORD: &str = "demo";
/// Seconds of simulated data per pass (20 h: 02:00–22:00 GPST, inside the
/// day of the broadcast orbits).
pub const PASS_S: f64 = 72_000.0;
/// Where the printed rover command puts the rover: inside N1 (A, B, C),
/// 13 km west of the B–C side the two networks share.
pub const ROVER_LAT_DEG: f64 = 37.55;
pub const ROVER_LON_DEG: f64 = 126.85;
pub const ROVER_HEIGHT_M: f64 = 60.0;

/// Exit codes as in `main`.
const EXIT_USAGE: u8 = 64;
const EXIT_UNAVAILABLE: u8 = 69;

/// How the demo runs (`cnrtkd --demo [--listen ADDR] [--admin ADDR]
/// [--speed X]`).
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOptions {
    /// NTRIP listener (rovers and the simulated stations).
    pub listen: SocketAddr,
    /// Admin/status HTTP listener.
    pub admin: SocketAddr,
    /// Simulated data seconds per wall second.
    pub speed: f64,
}

impl Default for DemoOptions {
    fn default() -> DemoOptions {
        DemoOptions {
            listen: SocketAddr::from(([127, 0, 0, 1], 2101)),
            admin: SocketAddr::from(([127, 0, 0, 1], 8080)),
            speed: 1.0,
        }
    }
}

impl DemoOptions {
    /// The options after `--demo`.
    pub fn parse(args: &[String]) -> Result<DemoOptions, String> {
        let mut o = DemoOptions::default();
        let mut it = args.iter();
        while let Some(a) = it.next() {
            let mut value = |name: &str| {
                it.next()
                    .cloned()
                    .ok_or_else(|| format!("{name} needs a value"))
            };
            match a.as_str() {
                "--listen" => {
                    let v = value("--listen")?;
                    o.listen = v
                        .parse()
                        .map_err(|_| format!("--listen {v:?}: give IP:PORT"))?;
                }
                "--admin" => {
                    let v = value("--admin")?;
                    o.admin = v
                        .parse()
                        .map_err(|_| format!("--admin {v:?}: give IP:PORT"))?;
                }
                "--speed" => {
                    let v = value("--speed")?;
                    o.speed = v
                        .parse::<f64>()
                        .ok()
                        .filter(|s| s.is_finite() && *s > 0.0)
                        .ok_or_else(|| format!("--speed {v:?}: give a number > 0"))?;
                }
                other => return Err(format!("unexpected argument {other:?} after --demo")),
            }
        }
        Ok(o)
    }
}

/// The demo layout: metro2's stations and networks (its user and vehicle
/// are left out: nothing here needs their files).
pub fn layout() -> Layout {
    let mut l = metro2();
    l.users.clear();
    l.vehicles.clear();
    l
}

/// The caster configuration of the demo (upload password from
/// `DEMO_UPLOAD_PW`, the rover password as an argon2id hash).
pub fn config_toml(layout: &Layout, opts: &DemoOptions, password_hash: &str) -> String {
    let mut t = format!(
        "[caster]\nname = \"cnrtk-demo\"\nlisten = [\"{}\"]\nadmin_listen = \"{}\"\n\n\
         [log]\nlevel = \"warn\"\n\n\
         [engine]\nleveling = \"master\"\nroot_network = \"{}\"\n\n",
        opts.listen,
        opts.admin,
        layout.networks.first().map_or("N1", |n| n.id.as_str()),
    );
    let mut mounts = vec![format!("\"{MOUNT}\"")];
    for s in &layout.stations {
        let p = s.pos_ecef_m();
        t += &format!(
            "[[station]]\nid = \"{id}\"\nposition_ecef_m = [{:.4}, {:.4}, {:.4}]\n\
             source = {{ upload = \"{id}\", password_env = \"DEMO_UPLOAD_PW\" }}\n\n\
             [[mount]]\nname = \"{id}0\"\nkind = \"station\"\nstation = \"{id}\"\n\n",
            p[0],
            p[1],
            p[2],
            id = s.id
        );
        mounts.push(format!("\"{}0\"", s.id));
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
        "[[mount]]\nname = \"{MOUNT}\"\nkind = \"vrs\"\nformat = \"msm7\"\n\n\
         [[user]]\nname = \"{USER}\"\npassword_hash = \"{password_hash}\"\nmounts = [{}]\n",
        mounts.join(", ")
    );
    t
}

/// The RTKLIB rover command printed for the user to try.
pub fn rover_command(listen: SocketAddr, rover: Geodetic) -> String {
    let host = if listen.ip().is_unspecified() {
        "127.0.0.1".to_string()
    } else {
        listen.ip().to_string()
    };
    format!(
        "str2str -in ntrip://{USER}:{PASSWORD}@{host}:{}/{MOUNT} -n 1 -p {:.4} {:.4} {:.1} -out file://cnrtk-demo.rtcm3",
        listen.port(),
        rover.lat_rad.to_degrees(),
        rover.lon_rad.to_degrees(),
        rover.height_m
    )
}

fn demo_hash() -> Result<String, String> {
    let salt = SaltString::encode_b64(b"cnrtk-demo-salt!").map_err(|e| e.to_string())?;
    argon2::Argon2::default()
        .hash_password(PASSWORD.as_bytes(), &salt)
        .map(|h| h.to_string())
        .map_err(|e| e.to_string())
}

/// Runs the demo until SIGINT/SIGTERM.
pub fn run(opts: DemoOptions) -> ExitCode {
    let layout = layout();
    let upload_pw = format!("demo-upload-{}", std::process::id());
    let hash = match demo_hash() {
        Ok(h) => h,
        Err(e) => {
            eprintln!("cnrtkd --demo: cannot hash the demo password: {e}");
            return ExitCode::from(EXIT_UNAVAILABLE);
        }
    };
    let text = config_toml(&layout, &opts, &hash);
    let env_pw = upload_pw.clone();
    let config = match Config::from_toml(&text, &std::env::temp_dir(), &move |var| {
        (var == "DEMO_UPLOAD_PW").then(|| env_pw.clone())
    }) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("cnrtkd --demo: the demo configuration is invalid: {e}");
            return ExitCode::from(EXIT_USAGE);
        }
    };
    let mut sim = SimOptions::new(layout.clone(), 1, PathBuf::new());
    if !sim.nav_path.is_file() {
        eprintln!(
            "cnrtkd --demo: the simulator needs the broadcast orbits {} (the shared data \
             folder: set CNRTK_DATA)",
            sim.nav_path.display()
        );
        return ExitCode::from(EXIT_UNAVAILABLE);
    }
    sim.duration_s = PASS_S - sim.interval_s;
    let weeks = weeks_to_now(sim.start.add_s(PASS_S / 2.0));
    let nav_dir = std::env::temp_dir().join(format!("cnrtkd-demo-{}", std::process::id()));
    match write_shifted_nav(&sim.nav_path, weeks, &nav_dir) {
        Ok(p) => sim.nav_path = p,
        Err(e) => {
            eprintln!("cnrtkd --demo: {e}");
            return ExitCode::from(EXIT_UNAVAILABLE);
        }
    }
    sim.start = sim.start.add_s(f64::from(weeks) * WEEK_S);
    sim.gap_rate_per_h = 0.0;
    cnrtk_caster::logging::init(&config.log);
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cnrtkd --demo: cannot start the runtime: {e}");
            return ExitCode::from(EXIT_UNAVAILABLE);
        }
    };
    runtime.block_on(async move {
        let ntrip = match tokio::net::TcpListener::bind(opts.listen).await {
            Ok(l) => l,
            Err(e) => {
                eprintln!("cnrtkd --demo: cannot listen on {}: {e}", opts.listen);
                return ExitCode::from(EXIT_UNAVAILABLE);
            }
        };
        let admin = match tokio::net::TcpListener::bind(opts.admin).await {
            Ok(l) => l,
            Err(e) => {
                eprintln!("cnrtkd --demo: cannot listen on {} (admin): {e}", opts.admin);
                return ExitCode::from(EXIT_UNAVAILABLE);
            }
        };
        let (Ok(ntrip_addr), Ok(admin_addr)) = (ntrip.local_addr(), admin.local_addr()) else {
            eprintln!("cnrtkd --demo: cannot read the bound addresses");
            return ExitCode::from(EXIT_UNAVAILABLE);
        };
        let cancel = tokio_util::sync::CancellationToken::new();
        let stations: Vec<&str> = layout.stations.iter().map(|s| s.id.as_str()).collect();
        let networks: Vec<String> = layout
            .networks
            .iter()
            .map(|n| format!("{} = {} → {}", n.id, n.master, n.auxiliaries.join(", ")))
            .collect();
        let rover = Geodetic::from_degrees(ROVER_LAT_DEG, ROVER_LON_DEG, ROVER_HEIGHT_M);
        println!(
            "cnrtkd --demo: simulated stations {} ({} layout; networks {}) stream into the caster over loopback",
            stations.join(", "),
            layout.name,
            networks.join("; ")
        );
        println!("NTRIP caster on {ntrip_addr}: mount {MOUNT} (VRS), relay mounts {}; user {USER}, password {PASSWORD}",
            stations.iter().map(|s| format!("{s}0")).collect::<Vec<_>>().join(", "));
        println!("status: http://{admin_addr}/status");
        println!("Try a rover (RTKLIB) at {ROVER_LAT_DEG}° N {ROVER_LON_DEG}° E, inside N1:");
        println!("  {}", rover_command(ntrip_addr, rover));
        println!("Ctrl-C stops the demo.");
        let sim_thread = spawn_simulator(sim, ntrip_addr, upload_pw, opts.speed, cancel.clone());
        let signals = tokio::spawn(wait_for_signal(cancel.clone()));
        let result = cnrtk_caster::run(
            cnrtk_caster::Listeners {
                ntrip: vec![ntrip],
                admin: Some(admin),
            },
            cnrtk_caster::Settings::new(config),
            cancel.clone(),
        )
        .await;
        cancel.cancel();
        let _ = signals.await;
        // The simulator thread is left to the process exit: a pass cannot
        // be interrupted and its uploads fail once the caster is gone.
        drop(sim_thread);
        match result {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("cnrtkd --demo: {e}");
                ExitCode::from(EXIT_UNAVAILABLE)
            }
        }
    })
}

async fn wait_for_signal(cancel: tokio_util::sync::CancellationToken) {
    use tokio::signal::unix::{signal, SignalKind};
    let (Ok(mut term), Ok(mut int)) = (
        signal(SignalKind::terminate()),
        signal(SignalKind::interrupt()),
    ) else {
        eprintln!("cnrtkd --demo: cannot install signal handlers");
        cancel.cancel();
        return;
    };
    tokio::select! {
        _ = cancel.cancelled() => {}
        _ = term.recv() => cancel.cancel(),
        _ = int.recv() => cancel.cancel(),
    }
}

/// The simulator thread: passes of [`PASS_S`] seconds uploaded to `addr`,
/// one after the other, until `cancel`.
fn spawn_simulator(
    base: SimOptions,
    addr: SocketAddr,
    password: String,
    speed: f64,
    cancel: tokio_util::sync::CancellationToken,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let root = std::env::temp_dir().join(format!("cnrtkd-demo-{}", std::process::id()));
        let mut pass = 0u32;
        while !cancel.is_cancelled() {
            let mut o = base.clone();
            o.out_dir = root.join(format!("pass{pass}"));
            if let Err(e) = scratch_dir(&o) {
                eprintln!("cnrtkd --demo: cannot prepare {}: {e}", o.out_dir.display());
                return;
            }
            let mut live = LiveOptions::new(Output::Upload {
                addr: addr.to_string(),
                version: NtripVersion::V1,
                password: password.clone(),
            });
            live.speed = speed;
            live.max_backoff = Duration::from_secs(2);
            let r = simulate_live(&o, live);
            let _ = std::fs::remove_dir_all(&o.out_dir);
            if let Err(e) = r {
                if !cancel.is_cancelled() {
                    eprintln!("cnrtkd --demo: simulator stopped: {e}");
                }
                return;
            }
            pass += 1;
        }
        let _ = std::fs::remove_dir_all(&root);
    })
}

/// The simulator's output folder, its large files linked to `/dev/null`.
fn scratch_dir(o: &SimOptions) -> std::io::Result<()> {
    std::fs::create_dir_all(&o.out_dir)?;
    let mut names = vec!["truth.csv".to_string()];
    for s in &o.layout.stations {
        names.push(format!("{}.obs", s.id));
        names.push(format!("{}.rtcm3", s.id));
    }
    for n in names {
        std::os::unix::fs::symlink("/dev/null", o.out_dir.join(n))?;
    }
    Ok(())
}

/// Seconds in a GPS week.
pub const WEEK_S: f64 = 604_800.0;

/// The wall clock as GPS time.
pub use cnrtk_caster::batch::wall_clock_gpst;

/// The whole number of GPS weeks that brings `t` nearest to the wall clock.
pub fn weeks_to_now(t: GpsTime) -> i32 {
    (wall_clock_gpst().diff_s(t) / WEEK_S).round() as i32
}

/// A RINEX 2 GPS navigation file moved by `weeks` whole GPS weeks: in every
/// record the epoch of the clock (toc, first line) and the GPS week
/// (broadcast orbit 5, third field) change; every time of week (toe,
/// transmission time) and so every orbit and clock stay the same
/// (RINEX 2.11 Table A4).
pub fn shift_nav_weeks(text: &str, weeks: i32) -> Result<String, String> {
    let mut out = String::with_capacity(text.len());
    let mut lines = text.lines();
    for line in lines.by_ref() {
        out.push_str(line);
        out.push('\n');
        if line.contains("END OF HEADER") {
            break;
        }
    }
    let body: Vec<&str> = lines.collect();
    let bad = |i: usize, what: &str| format!("navigation record line {}: {what}", i + 1);
    for (i, chunk) in body.chunks(8).enumerate() {
        if chunk.iter().all(|l| l.trim().is_empty()) {
            continue;
        }
        if chunk.len() < 8 {
            return Err(bad(i * 8, "short record"));
        }
        let first = chunk[0];
        let num = |a: usize, b: usize| -> Result<f64, String> {
            first
                .get(a..b)
                .and_then(|f| f.trim().parse::<f64>().ok())
                .ok_or_else(|| bad(i * 8, "bad epoch"))
        };
        let yy = num(2, 5)? as i32;
        let year = if yy < 80 { 2000 + yy } else { 1900 + yy };
        let toc = GpsTime::from_calendar(Calendar::new(
            year,
            num(5, 8)? as u32,
            num(8, 11)? as u32,
            num(11, 14)? as u32,
            num(14, 17)? as u32,
            num(17, 22)?,
        ))
        .map_err(|_| bad(i * 8, "bad epoch"))?
        .add_s(f64::from(weeks) * WEEK_S);
        let c = toc.to_calendar();
        let rest = first.get(22..).ok_or_else(|| bad(i * 8, "short line"))?;
        out.push_str(&format!(
            "{} {:02} {:2} {:2} {:2} {:2}{:5.1}{rest}\n",
            &first[..2],
            c.year % 100,
            c.month,
            c.day,
            c.hour,
            c.minute,
            c.second
        ));
        for (k, line) in chunk.iter().enumerate().skip(1) {
            if k == 5 {
                let field = line
                    .get(41..60)
                    .ok_or_else(|| bad(i * 8 + k, "short line"))?;
                let week: f64 = field
                    .trim()
                    .replace(['D', 'd'], "E")
                    .parse()
                    .map_err(|_| bad(i * 8 + k, "bad GPS week"))?;
                out.push_str(&line[..41]);
                out.push_str(&rinex_d19(week + f64::from(weeks)));
                out.push_str(&line[60..]);
            } else {
                out.push_str(line);
            }
            out.push('\n');
        }
    }
    Ok(out)
}

/// `v` as a RINEX D19.12 field (`0.157500000000E+04`).
fn rinex_d19(v: f64) -> String {
    if v == 0.0 {
        return format!("{:>19}", "0.000000000000E+00");
    }
    let exp = v.abs().log10().floor() as i32 + 1;
    let mantissa = v / 10f64.powi(exp);
    let sign = if exp < 0 { '-' } else { '+' };
    format!("{mantissa:15.12}E{sign}{:02}", exp.abs())
}

/// Reads the (possibly gzipped) navigation file `nav`, moves it by `weeks`
/// and writes it into `dir`; returns the new file.
pub fn write_shifted_nav(
    nav: &std::path::Path,
    weeks: i32,
    dir: &std::path::Path,
) -> Result<PathBuf, String> {
    let text = cnrtk_tools::rinex::read_text(nav).map_err(|e| format!("{}: {e}", nav.display()))?;
    let shifted = shift_nav_weeks(&text, weeks).map_err(|e| format!("{}: {e}", nav.display()))?;
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let out = dir.join("nav-shifted.rnx");
    std::fs::write(&out, shifted).map_err(|e| format!("{}: {e}", out.display()))?;
    Ok(out)
}
