//! The network engine ([`cnrtk_engine::driver::Engine`], DESIGN §2) run over
//! a scenario's recorded stations, epoch by epoch in data time: what
//! `cnrtk eval` and the engine's real-data and simulation tests share.
//!
//! Every station's epochs are merged on one epoch clock (the union of their
//! epoch times, to the millisecond); each engine epoch gets the stations
//! that have that time. All broadcast ephemerides of the scenario are given
//! to the engine before the first epoch.

use crate::replay::{self, ReplayError, StationData};
use crate::scenario::Scenario;
use cnrtk_engine::driver::{Engine, EngineEpoch, EngineOptions};
use cnrtk_engine::netar::NetworkDef;
use cnrtk_engine::EngineError;
use cnrtk_gnss::ephemeris::store::EphemerisStore;
use cnrtk_gnss::{GpsTime, ObsEpoch};
use std::collections::{BTreeMap, BTreeSet};
use thiserror::Error;

/// Errors of a scenario run.
#[derive(Debug, Error)]
pub enum PipelineError {
    #[error(transparent)]
    Load(#[from] ReplayError),
    #[error("engine: {0}")]
    Engine(#[from] EngineError),
}

/// A scenario's stations and ephemerides, loaded once, run any number of
/// times (e.g. with leveling on and off).
#[derive(Debug, Clone)]
pub struct Recorded {
    pub stations: Vec<StationData>,
    pub store: EphemerisStore,
    pub networks: Vec<NetworkDef>,
}

impl Recorded {
    /// Loads every station of the scenario (its window) and its ephemerides.
    pub fn load(scn: &Scenario) -> Result<Recorded, PipelineError> {
        let (stations, store) = replay::load(scn)?;
        let networks = scn
            .networks
            .iter()
            .map(|n| NetworkDef {
                id: n.id.clone(),
                master: n.master.clone(),
                auxiliaries: n.auxiliaries.clone(),
            })
            .collect();
        Ok(Recorded {
            stations,
            store,
            networks,
        })
    }

    /// The station called `id`.
    pub fn station(&self, id: &str) -> Option<&StationData> {
        self.stations.iter().find(|s| s.id == id)
    }

    /// Antenna positions of all stations, ECEF metres.
    pub fn positions(&self) -> BTreeMap<String, [f64; 3]> {
        self.stations
            .iter()
            .map(|s| (s.id.clone(), s.arp_ecef_m))
            .collect()
    }

    /// The epochs of the stations in `feed` (all when `None`) merged by time.
    pub fn epochs(
        &self,
        feed: Option<&BTreeSet<String>>,
    ) -> Vec<(GpsTime, BTreeMap<String, ObsEpoch>)> {
        let mut by_time: BTreeMap<(i32, i64), (GpsTime, BTreeMap<String, ObsEpoch>)> =
            BTreeMap::new();
        for s in &self.stations {
            if feed.is_some_and(|f| !f.contains(&s.id)) {
                continue;
            }
            for e in &s.epochs {
                let key = (e.time.week(), (e.time.tow_s() * 1000.0).round() as i64);
                by_time
                    .entry(key)
                    .or_insert_with(|| (e.time, BTreeMap::new()))
                    .1
                    .insert(s.id.clone(), e.clone());
            }
        }
        // One time per epoch: every station's epoch gets the first one's
        // exact time value (the engine matches stations by time).
        by_time
            .into_values()
            .map(|(t, mut m)| {
                for e in m.values_mut() {
                    e.time = t;
                }
                (t, m)
            })
            .collect()
    }

    /// A new engine over `networks` (the scenario's when `None`) with every
    /// station position and ephemeris known.
    pub fn engine(
        &self,
        networks: Option<Vec<NetworkDef>>,
        opts: EngineOptions,
    ) -> Result<Engine, PipelineError> {
        let nets = networks.unwrap_or_else(|| self.networks.clone());
        let mut engine = Engine::new(nets, self.positions(), opts)?;
        for e in self.store.iter() {
            engine.add_ephemeris(e.clone());
        }
        Ok(engine)
    }

    /// Runs an engine over every epoch of the stations in `feed`, calling
    /// `each` with the engine (after the epoch) and the epoch's result.
    pub fn run(
        &self,
        engine: &mut Engine,
        feed: Option<&BTreeSet<String>>,
        mut each: impl FnMut(&Engine, &EngineEpoch),
    ) {
        for (t, epochs) in self.epochs(feed) {
            let out = engine.process(t, &epochs);
            each(engine, &out);
        }
    }
}
