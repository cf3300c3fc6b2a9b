//! cnrtk-tools: the toolbox library behind the `cnrtk` command — RINEX
//! reading, single-point positioning, Compact RTK corrections at a station,
//! RTCM dumps, and (later) replay, simulation and evaluation.

pub mod args;
pub mod corrections;
pub mod data;
pub mod dump;
pub mod eval;
pub mod passwd;
pub mod pipeline;
pub mod plot;
pub mod replay;
pub mod rinex;
pub mod scenario;
pub mod sim;
pub mod spp;
