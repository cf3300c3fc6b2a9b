//! Ambiguity level adjustment between networks (DESIGN §2.4; Song, Park & Kee
//! 2013, eqs. 7–9).
//!
//! Networks are the nodes of a graph, joined when they share a station. For a
//! station A shared by networks 1 (master C) and 2 (master B) and a satellite i,
//! `R1 = ∇_A Δ_C N + ∇N̂_C` and `R2 = ∇_A Δ_B N + ∇N̂_B` (eq. 8; `∇` between
//! satellite i and the leveling reference satellite, `∇_A Δ_C N` the double
//! difference integer resolved by network AR); `x = R1 − R2` is the integer
//! discontinuity `∇δN_C − ∇δN_B` of the two masters, and adding `x` to network
//! 2's N̂ puts it on network 1's level. The special cases of eq. 9 fall out of
//! the same formula: for a shared master both double differences are zero
//! (`x = ∇N̂_C − ∇N̂_B = 0`), and when A is one network's master that side's
//! double difference is zero.
//!
//! Per satellite, starting from the networks whose level carries over from the
//! previous epoch (or, when none does, from the root network), the graph is
//! walked breadth first: each network adjacent to the leveled ones takes the
//! shift voted by its shared stations (one vote per station, the majority of
//! its links to leveled networks), the network with the largest vote margin
//! first (most supported first), so that a wrong fix — which corrupts every
//! link through one station of one network — is outvoted. Every link whose two
//! ends are leveled is a closure check; a disagreement is a wrong fix: it is
//! reported and the satellite is withheld from the network(s) to blame.
//! The level persists in time: a network's shift is carried over while its
//! master's N̂ of that satellite (and of the reference satellite) is unchanged;
//! after a master slip, a rising satellite or an outage it is set again from
//! any fixed link to a leveled network — never from the master alone. Without
//! such a link the satellite is unleveled in that network.
//!
//! One [`Leveler`] handles one kind of ambiguity (L1, or wide lane): run one per
//! kind. Pure and deterministic: ordered maps only, no clock.

use cnrtk_gnss::Sat;
use std::collections::{BTreeMap, BTreeSet};

/// Leveling on, or every network on its own level (for comparison).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LevelingMode {
    #[default]
    On,
    Off,
}

/// Options of the leveling.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LevelingOptions {
    pub mode: LevelingMode,
    /// Root network; `None`: the first network by id.
    pub root: Option<String>,
    /// Leveling reference satellite; `None`: keep the previous one while any
    /// master tracks it, else the satellite tracked by the most masters
    /// (ties: the smallest).
    pub reference: Option<Sat>,
}

/// What network AR provides for one network at one epoch.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct NetworkInput {
    /// Station id of the master C.
    pub master: String,
    /// Reference satellite r of the network's double differences (`None`:
    /// the baselines cannot be interpreted and are not used).
    pub reference: Option<Sat>,
    /// The master's current N̂ per satellite (undifferenced, cycles, as used in
    /// its compact corrections, DESIGN §2.1). A satellite not tracked by the
    /// master is absent; a master outage is an empty map.
    pub master_ambiguity: BTreeMap<Sat, i64>,
    /// Satellites on which the master's N̂ began a new arc at this epoch (a
    /// slip, even if the new integer happens to equal the old one).
    pub master_slips: BTreeSet<Sat>,
    /// Per auxiliary station k, per satellite i ≠ r, the fixed double
    /// difference integer `∇Δ_{kC} N^{ir} = (N_k^i − N_k^r) − (N_C^i − N_C^r)`,
    /// i.e. what makes `∇N̂_k = ∇N̂_C + ∇Δ_{kC} N` put k on the master's level.
    /// A satellite without a fix is absent; a station outage is an absent or
    /// empty entry.
    pub baselines: BTreeMap<String, BTreeMap<Sat, i64>>,
}

/// All networks at one epoch, by network id.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LevelingEpoch {
    pub networks: BTreeMap<String, NetworkInput>,
}

/// How a network stands after the epoch's leveling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum NetworkStatus {
    /// The root network: its level is the common level (at least one
    /// satellite leveled).
    Root,
    /// On the root's level for at least one satellite.
    Leveled,
    /// No satellite leveled (no fixed link, or leveling off).
    Unleveled,
}

/// The level of one network.
#[derive(Debug, Clone, PartialEq)]
pub struct NetworkLevel {
    pub status: NetworkStatus,
    /// Per leveled satellite, the integer `x` to add to the master's N̂ of
    /// that satellite — and, the network being on one level after network AR,
    /// to every station's N̂ of it — to put the network on the common level.
    /// Between-satellite with respect to [`LevelingOutput::reference`], whose
    /// own shift is 0.
    pub shifts: BTreeMap<Sat, i64>,
    /// Satellites the master tracks that could not be leveled.
    pub unleveled: BTreeSet<Sat>,
    /// Satellites not to be served from this network (failed closure).
    pub withheld: BTreeSet<Sat>,
    /// Leveled satellites whose shift is new or differs from the previous
    /// epoch (a new level of the N̂: corrections are not continuous there
    /// unless the master's N̂ changed by the opposite amount).
    pub changed: BTreeSet<Sat>,
}

/// A cycle in the graph whose two paths disagree: a wrong fix somewhere.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct ClosureFailure {
    /// The two networks of the failing link.
    pub networks: (String, String),
    /// The shared station of the link.
    pub station: String,
    pub sat: Sat,
    /// Shift of `networks.1` as leveled.
    pub x_a: i64,
    /// Shift of `networks.1` implied by this link from `networks.0`.
    pub x_b: i64,
}

/// The result of one epoch.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LevelingOutput {
    /// Reference satellite of the shifts.
    pub reference: Option<Sat>,
    pub networks: BTreeMap<String, NetworkLevel>,
    /// Number of links checked (links whose two networks are leveled).
    pub links_checked: usize,
    pub closure_failures: Vec<ClosureFailure>,
}

/// What is carried from one epoch to the next for one network.
#[derive(Debug, Clone, PartialEq)]
struct Carried {
    master: String,
    /// Between-satellite shifts vs the reference (reference itself absent).
    shifts: BTreeMap<Sat, i64>,
    /// The master's between-satellite N̂ the shifts belong to.
    master_dn: BTreeMap<Sat, i64>,
}

/// The state carried between epochs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LevelingState {
    reference: Option<Sat>,
    networks: BTreeMap<String, Carried>,
}

/// Stateful leveler: [`level_epoch`] with its state kept across epochs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Leveler {
    opts: LevelingOptions,
    state: LevelingState,
}

impl Leveler {
    pub fn new(opts: LevelingOptions) -> Leveler {
        Leveler {
            opts,
            state: LevelingState::default(),
        }
    }

    /// Levels one epoch and keeps the state for the next.
    pub fn update(&mut self, epoch: &LevelingEpoch) -> LevelingOutput {
        let (state, out) = level_epoch(&self.opts, &self.state, epoch);
        self.state = state;
        out
    }

    pub fn state(&self) -> &LevelingState {
        &self.state
    }
}

/// One link between two networks through a shared station, for one
/// satellite: `x_b = x_a + offset`.
#[derive(Debug, Clone)]
struct Link<'a> {
    /// Index of network a among the satellite's networks.
    a: usize,
    /// Index of network b.
    b: usize,
    station: &'a str,
    offset: i64,
}

/// Chooses the leveling reference satellite.
fn choose_reference(
    opts: &LevelingOptions,
    prev: Option<Sat>,
    epoch: &LevelingEpoch,
) -> Option<Sat> {
    let mut count: BTreeMap<Sat, usize> = BTreeMap::new();
    for net in epoch.networks.values() {
        for sat in net.master_ambiguity.keys() {
            *count.entry(*sat).or_insert(0) += 1;
        }
    }
    if let Some(r) = opts.reference {
        if count.contains_key(&r) {
            return Some(r);
        }
    }
    if let Some(r) = prev {
        if count.contains_key(&r) {
            return Some(r);
        }
    }
    let mut best: Option<(Sat, usize)> = None;
    for (sat, c) in count {
        if best.is_none_or(|(_, bc)| c > bc) {
            best = Some((sat, c));
        }
    }
    best.map(|(s, _)| s)
}

/// The leveled-by-network between-satellite N̂ `R_{n,A}^i` (eq. 8) of every
/// station of one network, per satellite, vs reference `g`.
fn station_levels(net: &NetworkInput, g: Sat) -> BTreeMap<&str, BTreeMap<Sat, i64>> {
    let mut out = BTreeMap::new();
    let Some(&ng) = net.master_ambiguity.get(&g) else {
        return out;
    };
    let master_dn: BTreeMap<Sat, i64> = net
        .master_ambiguity
        .iter()
        .filter(|(s, _)| **s != g)
        .map(|(s, v)| (*s, v - ng))
        .collect();
    for (aux, dd) in &net.baselines {
        if *aux == net.master || net.reference.is_none() {
            continue;
        }
        // Re-reference the double differences from r to g:
        // DD^{ig} = DD^{ir} − DD^{gr}, with DD^{rr} = 0.
        let dd_of = |s: Sat| -> Option<i64> {
            if Some(s) == net.reference {
                Some(0)
            } else {
                dd.get(&s).copied()
            }
        };
        let Some(dd_g) = dd_of(g) else { continue };
        let mut levels = BTreeMap::new();
        for (sat, dn) in &master_dn {
            if let Some(d) = dd_of(*sat) {
                levels.insert(*sat, dn + d - dd_g);
            }
        }
        out.insert(aux.as_str(), levels);
    }
    out.insert(net.master.as_str(), master_dn);
    out
}

/// The pure per-epoch update: the new state and the epoch's result from the
/// previous state and the networks' inputs.
pub fn level_epoch(
    opts: &LevelingOptions,
    prev: &LevelingState,
    epoch: &LevelingEpoch,
) -> (LevelingState, LevelingOutput) {
    let g = choose_reference(opts, prev.reference, epoch);
    let mut out = LevelingOutput {
        reference: g,
        ..LevelingOutput::default()
    };
    let Some(g) = g else {
        for (id, net) in &epoch.networks {
            out.networks.insert(id.clone(), unleveled(net));
        }
        return (LevelingState::default(), out);
    };
    if opts.mode == LevelingMode::Off {
        for (id, net) in &epoch.networks {
            let mut level = unleveled(net);
            if net.master_ambiguity.contains_key(&g) {
                level.shifts = net.master_ambiguity.keys().map(|s| (*s, 0)).collect();
                level.unleveled.clear();
            }
            out.networks.insert(id.clone(), level);
        }
        return (LevelingState::default(), out);
    }

    let root: Option<&str> = opts
        .root
        .as_deref()
        .filter(|r| epoch.networks.contains_key(*r))
        .or_else(|| epoch.networks.keys().next().map(String::as_str));

    // Per network: master's between-satellite N̂ and the stations' levels.
    let levels: BTreeMap<&str, BTreeMap<&str, BTreeMap<Sat, i64>>> = epoch
        .networks
        .iter()
        .map(|(id, net)| (id.as_str(), station_levels(net, g)))
        .collect();

    // Carried shifts, re-referenced to g when the reference changed.
    let mut carried: BTreeMap<&str, BTreeMap<Sat, i64>> = BTreeMap::new();
    for (id, net) in &epoch.networks {
        let Some(c) = prev.networks.get(id) else {
            continue;
        };
        if c.master != net.master || net.master_slips.contains(&g) {
            continue;
        }
        let Some(master_dn) = levels
            .get(id.as_str())
            .and_then(|l| l.get(net.master.as_str()))
        else {
            continue;
        };
        let (shifts, dn) = match prev.reference {
            Some(pg) if pg == g => (c.shifts.clone(), c.master_dn.clone()),
            Some(_) => {
                let (Some(&xg), Some(&dg)) = (c.shifts.get(&g), c.master_dn.get(&g)) else {
                    continue;
                };
                let pg = prev.reference.expect("matched Some above");
                let mut s: BTreeMap<Sat, i64> =
                    c.shifts.iter().map(|(k, v)| (*k, v - xg)).collect();
                let mut d: BTreeMap<Sat, i64> =
                    c.master_dn.iter().map(|(k, v)| (*k, v - dg)).collect();
                s.remove(&g);
                d.remove(&g);
                s.insert(pg, -xg);
                d.insert(pg, -dg);
                (s, d)
            }
            None => continue,
        };
        let mut valid = BTreeMap::new();
        for (sat, x) in shifts {
            if net.master_slips.contains(&sat) {
                continue;
            }
            if dn.contains_key(&sat) && dn.get(&sat) == master_dn.get(&sat) {
                valid.insert(sat, x);
            }
        }
        carried.insert(id.as_str(), valid);
    }

    // Stations → networks containing them (with a level for the station).
    let mut by_station: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
    for (id, st) in &levels {
        for station in st.keys() {
            by_station.entry(station).or_default().push(id);
        }
    }

    let mut sats: BTreeSet<Sat> = BTreeSet::new();
    for st in levels.values() {
        for lv in st.values() {
            sats.extend(lv.keys().copied());
        }
    }

    let mut shifts: BTreeMap<&str, BTreeMap<Sat, i64>> = BTreeMap::new();
    let mut withheld: BTreeMap<&str, BTreeSet<Sat>> = BTreeMap::new();
    for &sat in &sats {
        // Nodes: networks whose master has a between-satellite N̂ of `sat`.
        let names: Vec<&str> = levels
            .iter()
            .filter(|(id, st)| {
                let master = epoch.networks[**id].master.as_str();
                st.get(master).is_some_and(|m| m.contains_key(&sat))
            })
            .map(|(id, _)| *id)
            .collect();
        let index: BTreeMap<&str, usize> = names.iter().enumerate().map(|(i, n)| (*n, i)).collect();
        // Links through shared stations.
        let mut links: Vec<Link> = Vec::new();
        for (station, nets) in &by_station {
            for (ia, a) in nets.iter().enumerate() {
                for b in &nets[ia + 1..] {
                    let (Some(&na), Some(&nb)) = (index.get(a), index.get(b)) else {
                        continue;
                    };
                    let ra = levels[a][station].get(&sat);
                    let rb = levels[b][station].get(&sat);
                    if let (Some(ra), Some(rb)) = (ra, rb) {
                        links.push(Link {
                            a: na,
                            b: nb,
                            station,
                            offset: ra - rb,
                        });
                    }
                }
            }
        }
        let mut adjacency: Vec<Vec<usize>> = vec![Vec::new(); names.len()];
        for (li, l) in links.iter().enumerate() {
            adjacency[l.a].push(li);
            adjacency[l.b].push(li);
        }
        // Anchors: carried shifts; if none anywhere, seed the root (or the
        // first network tracking the satellite) at 0.
        let mut det: Vec<Option<i64>> = names
            .iter()
            .map(|n| carried.get(n).and_then(|c| c.get(&sat)).copied())
            .collect();
        if det.iter().all(Option::is_none) {
            let seed = root
                .and_then(|r| index.get(r).copied())
                .or(if names.is_empty() { None } else { Some(0) });
            if let Some(s) = seed {
                det[s] = Some(0);
            }
        }
        // Votes of the links from leveled networks: per undetermined network,
        // (shared station, implied shift) → number of links.
        let mut votes: Vec<BTreeMap<(&str, i64), usize>> = vec![BTreeMap::new(); names.len()];
        for n in 0..names.len() {
            add_votes(n, &det, &links, &adjacency, &mut votes);
        }
        // Breadth first, most supported first. A wrong fix corrupts every
        // link through one station of one network: each station votes once
        // (its links' majority, none on a tie). The network with the largest
        // margin (winner − runner-up over station votes), then the most
        // links, then the smallest id, is leveled next.
        loop {
            let mut pick: Option<(usize, i64, (usize, usize))> = None;
            for (n, v) in votes.iter().enumerate() {
                if det[n].is_some() || v.is_empty() {
                    continue;
                }
                let mut station_votes: BTreeMap<i64, usize> = BTreeMap::new();
                let mut link_votes: BTreeMap<i64, usize> = BTreeMap::new();
                let mut per_value: BTreeMap<i64, usize> = BTreeMap::new();
                let mut current: Option<&str> = None;
                let flush = |per_value: &mut BTreeMap<i64, usize>,
                             station_votes: &mut BTreeMap<i64, usize>| {
                    if let (Some((x, _)), margin) = winner_and_margin(per_value) {
                        if margin > 0 {
                            *station_votes.entry(x).or_insert(0) += 1;
                        }
                    }
                    per_value.clear();
                };
                for (&(station, x), &c) in v {
                    if current != Some(station) {
                        flush(&mut per_value, &mut station_votes);
                        current = Some(station);
                    }
                    *per_value.entry(x).or_insert(0) += c;
                    *link_votes.entry(x).or_insert(0) += c;
                }
                flush(&mut per_value, &mut station_votes);
                let links_n: usize = link_votes.values().sum();
                let (x, margin) = match winner_and_margin(&station_votes) {
                    (Some((x, _)), m) => (x, m),
                    (None, _) => match winner_and_margin(&link_votes) {
                        (Some((x, _)), _) => (x, 0),
                        (None, _) => continue,
                    },
                };
                let key = (margin, links_n);
                if pick.is_none_or(|(_, _, k)| key > k) {
                    pick = Some((n, x, key));
                }
            }
            let Some((n, x, _)) = pick else { break };
            det[n] = Some(x);
            votes[n].clear();
            add_votes(n, &det, &links, &adjacency, &mut votes);
        }
        // Closure checks.
        let mut total = vec![0usize; names.len()];
        let mut failed = vec![0usize; names.len()];
        let mut failing: Vec<&Link> = Vec::new();
        for l in &links {
            let (Some(xa), Some(xb)) = (det[l.a], det[l.b]) else {
                continue;
            };
            out.links_checked += 1;
            total[l.a] += 1;
            total[l.b] += 1;
            if xb != xa + l.offset {
                failed[l.a] += 1;
                failed[l.b] += 1;
                failing.push(l);
                out.closure_failures.push(ClosureFailure {
                    networks: (names[l.a].to_string(), names[l.b].to_string()),
                    station: l.station.to_string(),
                    sat,
                    x_a: xb,
                    x_b: xa + l.offset,
                });
            }
        }
        // Blame the end with the larger share of failing links (both if equal).
        let share = |n: usize| failed[n] as f64 / total[n].max(1) as f64;
        for l in failing {
            let (sa, sb) = (share(l.a), share(l.b));
            if sa >= sb {
                withheld.entry(names[l.a]).or_default().insert(sat);
            }
            if sb >= sa {
                withheld.entry(names[l.b]).or_default().insert(sat);
            }
        }
        for (n, x) in det.iter().enumerate() {
            if let Some(x) = x {
                shifts.entry(names[n]).or_default().insert(sat, *x);
            }
        }
    }

    // Assemble the output and the next state.
    let mut state = LevelingState {
        reference: Some(g),
        networks: BTreeMap::new(),
    };
    for (id, net) in &epoch.networks {
        let sh = shifts.remove(id.as_str()).unwrap_or_default();
        let master_dn = levels
            .get(id.as_str())
            .and_then(|l| l.get(net.master.as_str()))
            .cloned()
            .unwrap_or_default();
        let prev_shifts = carried.get(id.as_str());
        let changed: BTreeSet<Sat> = sh
            .iter()
            .filter(|(s, x)| prev_shifts.and_then(|p| p.get(*s)) != Some(*x))
            .map(|(s, _)| *s)
            .collect();
        let unleveled: BTreeSet<Sat> = master_dn
            .keys()
            .filter(|s| !sh.contains_key(*s))
            .copied()
            .collect();
        let status = if sh.is_empty() {
            NetworkStatus::Unleveled
        } else if Some(id.as_str()) == root {
            NetworkStatus::Root
        } else {
            NetworkStatus::Leveled
        };
        let mut out_shifts = sh.clone();
        if !sh.is_empty() {
            out_shifts.insert(g, 0);
        }
        out.networks.insert(
            id.clone(),
            NetworkLevel {
                status,
                shifts: out_shifts,
                unleveled: if net.master_ambiguity.contains_key(&g) {
                    unleveled
                } else {
                    net.master_ambiguity.keys().copied().collect()
                },
                withheld: withheld.remove(id.as_str()).unwrap_or_default(),
                changed,
            },
        );
        if !sh.is_empty() {
            state.networks.insert(
                id.clone(),
                Carried {
                    master: net.master.clone(),
                    shifts: sh,
                    master_dn,
                },
            );
        }
    }
    out.closure_failures.sort();
    (state, out)
}

/// Adds the votes of leveled network `n`'s links to its undetermined
/// neighbours: (shared station, implied shift) → number of links.
fn add_votes<'a>(
    n: usize,
    det: &[Option<i64>],
    links: &[Link<'a>],
    adjacency: &[Vec<usize>],
    votes: &mut [BTreeMap<(&'a str, i64), usize>],
) {
    let Some(xn) = det[n] else { return };
    for &li in &adjacency[n] {
        let l = &links[li];
        let (other, x) = if l.a == n {
            (l.b, xn + l.offset)
        } else {
            (l.a, xn - l.offset)
        };
        if det[other].is_none() {
            *votes[other].entry((l.station, x)).or_insert(0) += 1;
        }
    }
}

/// The value with the most votes (ties: the smallest value) and its margin
/// over the runner-up.
fn winner_and_margin(votes: &BTreeMap<i64, usize>) -> (Option<(i64, usize)>, usize) {
    let mut winner: Option<(i64, usize)> = None;
    let mut runner_up = 0;
    for (&x, &c) in votes {
        match winner {
            Some((_, wc)) if c <= wc => runner_up = runner_up.max(c),
            Some((_, wc)) => {
                runner_up = wc;
                winner = Some((x, c));
            }
            None => winner = Some((x, c)),
        }
    }
    let margin = winner.map_or(0, |(_, c)| c - runner_up);
    (winner, margin)
}

fn unleveled(net: &NetworkInput) -> NetworkLevel {
    NetworkLevel {
        status: NetworkStatus::Unleveled,
        shifts: BTreeMap::new(),
        unleveled: net.master_ambiguity.keys().copied().collect(),
        withheld: BTreeSet::new(),
        changed: BTreeSet::new(),
    }
}

/// Which integer of network AR a [`Leveler`] levels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AmbiguityKind {
    /// `∇Δ n1` (fixed or held).
    L1,
    /// `∇Δ (n1 − n2)`.
    WideLane,
}

impl NetworkInput {
    /// The input of one network from network AR's epoch state
    /// ([`crate::netar::NetworkArState`], pairs `Δ = auxiliary − master`)
    /// and every station's own N̂ of the same kind (`own`: station → sat →
    /// L1 N̂, or N̂1 − N̂2 for the wide lane, as in its compact corrections),
    /// plus the satellites on which the master's N̂ began a new arc.
    ///
    /// Network AR resolves the integer of the double-differenced compact
    /// corrections, `I = ∇Δ(N − N̂)`; the true double difference this input
    /// wants is `∇ΔN = I + ∇ΔN̂`. A satellite missing an own N̂ at the
    /// master or the auxiliary (or at either for the reference) is left out.
    pub fn from_network_ar(
        ar: &crate::netar::NetworkArState,
        master: &str,
        own: &BTreeMap<String, BTreeMap<Sat, i64>>,
        master_slips: BTreeSet<Sat>,
        kind: AmbiguityKind,
    ) -> NetworkInput {
        let empty = BTreeMap::new();
        let master_ambiguity = own.get(master).cloned().unwrap_or_default();
        let mut baselines = BTreeMap::new();
        for b in ar.baselines.iter().filter(|b| b.master == master) {
            let aux = own.get(&b.auxiliary).unwrap_or(&empty);
            let dd_own = |sat: Sat| -> Option<i64> {
                let r = b.reference?;
                Some(
                    (aux.get(&sat)? - aux.get(&r)?)
                        - (master_ambiguity.get(&sat)? - master_ambiguity.get(&r)?),
                )
            };
            let fixes: BTreeMap<Sat, i64> = b
                .pairs
                .iter()
                .filter_map(|p| {
                    let v = match kind {
                        AmbiguityKind::L1 => p.l1_cycles,
                        AmbiguityKind::WideLane => p.wide_lane_cycles,
                    };
                    Some((p.sat, v? + dd_own(p.sat)?))
                })
                .collect();
            baselines.insert(b.auxiliary.clone(), fixes);
        }
        NetworkInput {
            master: master.to_string(),
            reference: ar.reference,
            master_ambiguity,
            master_slips,
            baselines,
        }
    }
}
