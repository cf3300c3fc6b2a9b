//! cnrtk-caster: the library behind the `cnrtkd` daemon — configuration,
//! the runtime ([`run`]: listeners, station ingest, epoch broadcast, rover
//! sessions, mountpoints, admin HTTP), signals and systemd notification.
//! The network engine runs on its own thread ([`engine_task`]) and feeds
//! the `vrs` mounts ([`vrs`], network choice in [`coverage`]).

pub mod admin;
pub mod auth;
pub mod batch;
pub mod config;
pub mod coverage;
pub mod engine_task;
pub mod fanout;
pub mod hub;
pub mod ingest;
pub mod logging;
pub mod metrics;
pub mod mount;
pub mod notify;
pub mod rover;
pub mod run;
pub mod session;
pub mod signals;
pub mod vrs;

pub use run::{run, Listeners, RunError, Settings};
