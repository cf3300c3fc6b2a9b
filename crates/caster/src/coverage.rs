//! Which network serves a `vrs` rover (DESIGN §2.5, issue #7 item 2): each
//! network covers the convex polygon (triangle for three stations) of its
//! stations' horizontal positions, in a local east-north plane at the
//! stations' centroid (ECEF → ENU, a plane is good to metres over the
//! 30–150 km of a MAC network). A rover inside a polygon is at distance 0
//! from that network, outside it at its horizontal distance to the polygon;
//! the rover goes to the nearest network (ties by network id).
//!
//! [`NetworkSelector`] adds hysteresis and a dwell time so that a vehicle
//! driving along a boundary does not flap: the current network is kept
//! until another one is nearer by more than `switch_margin_m` and the rover
//! has been in the current one for `dwell`. A rover farther than
//! `max_distance_m` from every network is outside coverage. Sans-I/O: time
//! is passed in.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use cnrtk_gnss::coord::{ecef_to_enu, ecef_to_geodetic, sub, Geodetic};

/// One network's area.
#[derive(Debug, Clone, PartialEq)]
struct Area {
    origin: Geodetic,
    origin_ecef_m: [f64; 3],
    /// Convex hull, counter-clockwise, east/north metres (1 or 2 points for
    /// degenerate networks).
    hull: Vec<[f64; 2]>,
}

/// The areas of all networks, by network id.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Coverage {
    areas: BTreeMap<String, Area>,
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Convex hull (Andrew's monotone chain), counter-clockwise.
fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup_by(|a, b| (a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6);
    if pts.len() < 3 {
        return pts;
    }
    let mut lower: Vec<[f64; 2]> = Vec::new();
    for p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], *p) <= 0.0 {
            lower.pop();
        }
        lower.push(*p);
    }
    let mut upper: Vec<[f64; 2]> = Vec::new();
    for p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], *p) <= 0.0 {
            upper.pop();
        }
        upper.push(*p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let len2 = d[0] * d[0] + d[1] * d[1];
    let t = if len2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * d[0], a[1] + t * d[1]];
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
}

impl Area {
    fn of(stations_ecef_m: &[[f64; 3]]) -> Option<Area> {
        if stations_ecef_m.is_empty() {
            return None;
        }
        let n = stations_ecef_m.len() as f64;
        let mut c = [0.0; 3];
        for p in stations_ecef_m {
            for i in 0..3 {
                c[i] += p[i] / n;
            }
        }
        let origin = ecef_to_geodetic(c);
        let pts = stations_ecef_m
            .iter()
            .map(|p| {
                let e = ecef_to_enu(origin, sub(*p, c));
                [e[0], e[1]]
            })
            .collect();
        Some(Area {
            origin,
            origin_ecef_m: c,
            hull: convex_hull(pts),
        })
    }

    /// Horizontal distance from the polygon (0 inside), metres.
    fn distance_m(&self, pos_ecef_m: [f64; 3]) -> f64 {
        let e = ecef_to_enu(self.origin, sub(pos_ecef_m, self.origin_ecef_m));
        let p = [e[0], e[1]];
        let h = &self.hull;
        match h.len() {
            0 => f64::INFINITY,
            1 => ((p[0] - h[0][0]).powi(2) + (p[1] - h[0][1]).powi(2)).sqrt(),
            2 => segment_distance(p, h[0], h[1]),
            n => {
                let inside = (0..n).all(|i| cross(h[i], h[(i + 1) % n], p) >= 0.0);
                if inside {
                    0.0
                } else {
                    (0..n)
                        .map(|i| segment_distance(p, h[i], h[(i + 1) % n]))
                        .fold(f64::INFINITY, f64::min)
                }
            }
        }
    }
}

impl Coverage {
    /// The areas of `networks` (id → its stations' known ECEF positions; a
    /// network without any known position has no area).
    pub fn new<'a>(networks: impl IntoIterator<Item = (&'a str, Vec<[f64; 3]>)>) -> Coverage {
        let areas = networks
            .into_iter()
            .filter_map(|(id, pts)| Some((id.to_string(), Area::of(&pts)?)))
            .collect();
        Coverage { areas }
    }

    /// Horizontal distance of `pos_ecef_m` from each network's polygon (0
    /// inside), metres, by network id; only networks in `allowed` (all
    /// when empty).
    pub fn distances_m(&self, pos_ecef_m: [f64; 3], allowed: &[String]) -> Vec<(&str, f64)> {
        self.areas
            .iter()
            .filter(|(id, _)| allowed.is_empty() || allowed.contains(id))
            .map(|(id, a)| (id.as_str(), a.distance_m(pos_ecef_m)))
            .collect()
    }

    /// Whether the network has an area.
    pub fn contains_network(&self, id: &str) -> bool {
        self.areas.contains_key(id)
    }
}

/// The nearest network of `distances` (ties by id), if any.
fn nearest<'a>(distances: &[(&'a str, f64)]) -> Option<(&'a str, f64)> {
    distances
        .iter()
        .copied()
        // Distances equal to the millimetre are a tie (networks over the
        // same stations differ only by rounding).
        .min_by(|a, b| {
            let mm = |d: f64| (d * 1000.0).round();
            mm(a.1).total_cmp(&mm(b.1)).then_with(|| a.0.cmp(b.0))
        })
}

/// Outcome of [`NetworkSelector::update`]; the id borrows from the
/// distances it was given (no allocation per rover-epoch).
#[derive(Debug, Clone, PartialEq)]
pub enum Selection<'a> {
    /// Serve this network (`changed`: it differs from the previous one).
    Network { id: &'a str, changed: bool },
    /// The rover is farther than the limit from every network.
    OutsideCoverage { nearest_m: Option<f64> },
}

/// Chooses a rover's network with hysteresis and a dwell time.
#[derive(Debug, Clone)]
pub struct NetworkSelector {
    switch_margin_m: f64,
    dwell: Duration,
    max_distance_m: f64,
    current: Option<(String, Instant)>,
}

impl NetworkSelector {
    pub fn new(switch_margin_m: f64, dwell: Duration, max_distance_m: f64) -> NetworkSelector {
        NetworkSelector {
            switch_margin_m,
            dwell,
            max_distance_m,
            current: None,
        }
    }

    /// The network chosen last.
    pub fn current(&self) -> Option<&str> {
        self.current.as_ref().map(|(id, _)| id.as_str())
    }

    /// Forces the current network (a pin), restarting the dwell time.
    pub fn set_current(&mut self, id: &str, now: Instant) {
        if self.current() != Some(id) {
            self.current = Some((id.to_string(), now));
        }
    }

    /// Re-evaluates with the rover's distances to the networks.
    pub fn update<'a>(&mut self, distances: &[(&'a str, f64)], now: Instant) -> Selection<'a> {
        let Some((best, best_m)) = nearest(distances) else {
            return Selection::OutsideCoverage { nearest_m: None };
        };
        if best_m > self.max_distance_m {
            return Selection::OutsideCoverage {
                nearest_m: Some(best_m),
            };
        }
        let switch = match &self.current {
            None => true,
            Some((id, _)) if id == best => false,
            Some((id, since)) => match distances.iter().find(|(n, _)| *n == id) {
                // The current network is gone or out of range: switch now.
                None => true,
                Some((_, d)) if *d > self.max_distance_m => true,
                Some((_, d)) => {
                    best_m + self.switch_margin_m < *d && now.duration_since(*since) >= self.dwell
                }
            },
        };
        // Kept: the current network is among the distances (else `switch`).
        let id = match &self.current {
            Some((cur, _)) if !switch => distances
                .iter()
                .find(|(n, _)| n == cur)
                .map_or(best, |(n, _)| *n),
            _ => best,
        };
        if switch {
            self.current = Some((best.to_string(), now));
        }
        Selection::Network {
            id,
            changed: switch,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cnrtk_gnss::coord::{enu_to_ecef, geodetic_to_ecef};

    /// Points east/north of (41.5°N, 2°E), ECEF.
    fn at(e_m: f64, n_m: f64) -> [f64; 3] {
        let o = Geodetic::from_degrees(41.5, 2.0, 100.0);
        let c = geodetic_to_ecef(o);
        let d = enu_to_ecef(o, [e_m, n_m, 0.0]);
        [c[0] + d[0], c[1] + d[1], c[2] + d[2]]
    }

    fn two_triangles() -> Coverage {
        // West triangle and east triangle sharing the edge x = 0.
        Coverage::new([
            ("W", vec![at(-60e3, -30e3), at(0.0, -30e3), at(0.0, 30e3)]),
            ("E", vec![at(0.0, -30e3), at(60e3, 0.0), at(0.0, 30e3)]),
        ])
    }

    #[test]
    fn inside_a_triangle_is_distance_zero_and_outside_is_distance_to_edge() {
        let c = two_triangles();
        let d: BTreeMap<&str, f64> = c.distances_m(at(-10e3, -20e3), &[]).into_iter().collect();
        assert_eq!(d["W"], 0.0);
        assert!((d["E"] - 10e3).abs() < 50.0, "{d:?}");
        // 20 km south of the W triangle's south edge.
        let d: BTreeMap<&str, f64> = c.distances_m(at(-30e3, -50e3), &[]).into_iter().collect();
        assert!((d["W"] - 20e3).abs() < 50.0, "{d:?}");
        // Only the allowed networks are measured.
        assert_eq!(c.distances_m(at(0.0, 0.0), &["E".to_string()]).len(), 1);
    }

    #[test]
    fn boundary_vehicle_does_not_flap_within_margin_and_dwell() {
        let c = two_triangles();
        let t0 = Instant::now();
        let mut s = NetworkSelector::new(2000.0, Duration::from_secs(30), 100e3);
        let sel = s.update(&c.distances_m(at(-500.0, 0.0), &[]), t0);
        assert_eq!(
            sel,
            Selection::Network {
                id: "W",
                changed: true
            }
        );
        // Wobbling ±1 km around the shared edge: stays in W.
        for (k, e) in [800.0, -900.0, 1000.0, -200.0].into_iter().enumerate() {
            let t = t0 + Duration::from_secs(60 * (k as u64 + 1));
            let sel = s.update(&c.distances_m(at(e, 0.0), &[]), t);
            assert_eq!(
                sel,
                Selection::Network {
                    id: "W",
                    changed: false
                }
            );
        }
        // Well inside E but within the dwell of a fresh start: stays.
        let mut fresh = NetworkSelector::new(2000.0, Duration::from_secs(30), 100e3);
        fresh.update(&c.distances_m(at(-500.0, 0.0), &[]), t0);
        let sel = fresh.update(
            &c.distances_m(at(5e3, 0.0), &[]),
            t0 + Duration::from_secs(5),
        );
        assert_eq!(
            sel,
            Selection::Network {
                id: "W",
                changed: false
            }
        );
        // After the dwell: switches.
        let sel = s.update(
            &c.distances_m(at(5e3, 0.0), &[]),
            t0 + Duration::from_secs(600),
        );
        assert_eq!(
            sel,
            Selection::Network {
                id: "E",
                changed: true
            }
        );
    }

    #[test]
    fn far_rover_is_outside_coverage() {
        let c = two_triangles();
        let mut s = NetworkSelector::new(2000.0, Duration::from_secs(30), 100e3);
        match s.update(&c.distances_m(at(0.0, 1_000e3), &[]), Instant::now()) {
            Selection::OutsideCoverage { nearest_m: Some(d) } => {
                assert!((d - 970e3).abs() < 20e3, "{d}")
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            s.update(&[], Instant::now()),
            Selection::OutsideCoverage { nearest_m: None }
        );
    }
}
