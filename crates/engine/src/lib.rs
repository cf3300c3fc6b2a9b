//! cnrtk-engine: compact corrections, network ambiguity resolution, ambiguity
//! leveling across networks and VRS synthesis (DESIGN §2). Deterministic: data
//! time is passed in; no clocks, no I/O.

pub mod correction;
pub mod driver;
pub mod error;
pub mod geometry;
pub mod interp;
pub mod lambda;
pub mod leveling;
pub mod netar;
pub mod snapshot;
pub mod spp;
pub mod vrs;
pub mod widelane;

pub use error::EngineError;
