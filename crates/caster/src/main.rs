//! cnrtkd: the cnrtk NTRIP caster daemon. `--check-config FILE` validates a
//! configuration (exit 0, or every problem and exit 64 = EX_USAGE as in
//! DESIGN.md §4); `--config FILE` validates it, binds the listeners (exit 69 =
//! EX_UNAVAILABLE if one cannot be bound) and runs the caster until SIGTERM or
//! SIGINT (exit 0 after draining); SIGHUP reloads the file. `--demo` runs
//! the self-contained demo ([`demo`]: simulated stations streaming into the
//! caster over loopback, a VRS mount, a printed rover command).

mod demo;

use std::path::Path;
use std::process::ExitCode;

use cnrtk_caster::config::{Config, ConfigError};

/// Bad usage or a bad configuration (sysexits EX_USAGE; DESIGN.md §4).
const EXIT_CONFIG: u8 = 64;
/// The service cannot run (sysexits EX_UNAVAILABLE).
const EXIT_UNAVAILABLE: u8 = 69;

const USAGE: &str = "usage: cnrtkd --config FILE        run the caster with this configuration
       cnrtkd --check-config FILE  validate a configuration: exit 0, or print every problem and exit 64
       cnrtkd --demo [--listen IP:PORT] [--admin IP:PORT] [--speed X]
                                   run a self-contained demo (simulated stations, a VRS
                                   mount; defaults 127.0.0.1:2101, admin 127.0.0.1:8080,
                                   real time) and print the rover command to try
       cnrtkd --help | --version

Passwords and tokens come from the environment variables named by the
configuration's *_env keys; see docs/config.md.";

enum Mode<'a> {
    Run(&'a str),
    Check(&'a str),
    Demo(demo::DemoOptions),
    Help,
    Version,
}

fn parse_args(args: &[String]) -> Result<Mode<'_>, String> {
    let mut it = args.iter();
    let mode = match it.next().map(String::as_str) {
        Some("--config") => Mode::Run(it.next().ok_or("--config needs a FILE")?),
        Some("--check-config") => Mode::Check(it.next().ok_or("--check-config needs a FILE")?),
        Some("--demo") => {
            let rest: Vec<String> = it.cloned().collect();
            return demo::DemoOptions::parse(&rest).map(Mode::Demo);
        }
        Some("-h" | "--help") => Mode::Help,
        Some("-V" | "--version") => Mode::Version,
        Some(other) => return Err(format!("unknown argument {other:?}")),
        None => return Err("no mode given".to_string()),
    };
    match it.next() {
        Some(extra) => Err(format!("unexpected argument {extra:?}")),
        None => Ok(mode),
    }
}

fn load(path: &str) -> Result<Config, ExitCode> {
    Config::load(Path::new(path)).map_err(|e| {
        match &e {
            ConfigError::Read { .. } => eprintln!("cnrtkd: {e}"),
            ConfigError::Invalid { .. } => eprintln!("cnrtkd: {path}: {e}"),
        }
        ExitCode::from(EXIT_CONFIG)
    })
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mode = match parse_args(&args) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("cnrtkd: {e}\n\n{USAGE}");
            return ExitCode::from(EXIT_CONFIG);
        }
    };
    match mode {
        Mode::Help => {
            println!("{USAGE}");
            ExitCode::SUCCESS
        }
        Mode::Version => {
            println!("cnrtkd {}", env!("CARGO_PKG_VERSION"));
            ExitCode::SUCCESS
        }
        Mode::Demo(opts) => demo::run(opts),
        Mode::Check(path) => match load(path) {
            Ok(config) => {
                println!("{path}: configuration OK: {}", config.summary());
                ExitCode::SUCCESS
            }
            Err(code) => code,
        },
        Mode::Run(path) => match load(path) {
            Ok(config) => serve(Path::new(path), config),
            Err(code) => code,
        },
    }
}

/// Binds the listeners (STYLE: main binds, the library receives), then runs
/// the caster with signal handling and systemd notification.
fn serve(path: &Path, config: Config) -> ExitCode {
    cnrtk_caster::logging::init(&config.log);
    eprintln!("cnrtkd: configuration loaded: {}", config.summary());
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("cnrtkd: cannot start the runtime: {e}");
            return ExitCode::from(EXIT_UNAVAILABLE);
        }
    };
    runtime.block_on(async move {
        let mut ntrip = Vec::new();
        for addr in &config.caster.listen {
            match tokio::net::TcpListener::bind(addr).await {
                Ok(l) => ntrip.push(l),
                Err(e) => {
                    eprintln!("cnrtkd: cannot listen on {addr}: {e}");
                    return ExitCode::from(EXIT_UNAVAILABLE);
                }
            }
        }
        let admin = match &config.admin {
            Some(a) => match tokio::net::TcpListener::bind(a.listen).await {
                Ok(l) => Some(l),
                Err(e) => {
                    eprintln!("cnrtkd: cannot listen on {} (admin): {e}", a.listen);
                    return ExitCode::from(EXIT_UNAVAILABLE);
                }
            },
            None => None,
        };
        let cancel = tokio_util::sync::CancellationToken::new();
        let (reload_tx, reload_rx) = tokio::sync::mpsc::channel(4);
        let signals = tokio::spawn(cnrtk_caster::signals::handle_signals(
            path.to_path_buf(),
            reload_tx,
            cancel.clone(),
            Default::default(),
        ));
        let watchdog = cnrtk_caster::notify::watchdog_interval().map(|every| {
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(every);
                loop {
                    tick.tick().await;
                    cnrtk_caster::notify::notify("WATCHDOG=1");
                }
            })
        });
        let mut settings = cnrtk_caster::Settings::new(config);
        settings.reload = Some(reload_rx);
        settings.on_ready = Some(Box::new(|| {
            cnrtk_caster::notify::notify("READY=1");
        }));
        let result = cnrtk_caster::run(
            cnrtk_caster::Listeners { ntrip, admin },
            settings,
            cancel.clone(),
        )
        .await;
        cnrtk_caster::notify::notify("STOPPING=1");
        cancel.cancel();
        let _ = signals.await;
        if let Some(w) = watchdog {
            w.abort();
        }
        match result {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("cnrtkd: {e}");
                ExitCode::from(EXIT_UNAVAILABLE)
            }
        }
    })
}
