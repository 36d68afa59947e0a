//! Geometry the expert plans with: push contacts on the T's edges, their effect on the T, and
//! collision-free paths for the agent around the block.
//!
//! Paths: the agent's centre must stay `AGENT_RADIUS` from the T, so the expert plans in the
//! T's convex hull grown by the radius plus a clearance (a mitred offset, a little larger than
//! the true grown shape, which only adds margin). Around a convex polygon the shortest path runs
//! through its corners, so a visibility graph over the grown corners and Dijkstra over at most
//! ten nodes gives the route; the expert steers to its first waypoint and replans every step.

use rapier2d::math::Vector;

use crate::geometry::{AGENT_RADIUS, Placement, T_OUTLINE, WORKSPACE_SIZE, outward_normal, signed_distance_to_t};

/// Extra distance between the agent's disc and the T's hull when travelling around it.
pub(crate) const TRAVEL_CLEARANCE: f32 = 8.0;
/// Gap between the disc and the face at the pre-contact point.
pub(crate) const PRECONTACT_GAP: f32 = 4.0;

/// A place to push: a point on one outline edge, with the edge's outward normal, in T-local units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Contact {
    /// Which outline edge (`T_OUTLINE[edge] -> T_OUTLINE[edge + 1]`).
    pub(crate) edge: usize,
    /// The point on the edge, local.
    pub(crate) point: [f32; 2],
    /// The edge's outward unit normal, local.
    pub(crate) normal: [f32; 2],
}

/// Contact points along every edge, at most 7.5 units apart, kept a disc's radius away from
/// concave corners (the disc cannot reach closer) and 3 units from convex ones.
pub(crate) fn contacts() -> Vec<Contact> {
    let v = T_OUTLINE.map(|p| Vector::new(p[0], p[1]));
    let mut out = Vec::new();
    for edge in 0..8 {
        let (prev, a, b, next) = (v[(edge + 7) % 8], v[edge], v[(edge + 1) % 8], v[(edge + 2) % 8]);
        // A corner is concave where the outline turns clockwise (the outline is counter-clockwise).
        let concave = |p: Vector, q: Vector, r: Vector| (q - p).perp_dot(r - q) < 0.0;
        let m_a = if concave(prev, a, b) { AGENT_RADIUS + 2.0 } else { 3.0 };
        let m_b = if concave(a, b, next) { AGENT_RADIUS + 2.0 } else { 3.0 };
        let len = (b - a).length();
        let usable = len - m_a - m_b;
        let n = outward_normal(a, b);
        let count = if usable <= 0.0 { 1 } else { (usable / 7.5).ceil() as usize + 1 };
        for k in 0..count {
            let s = if count == 1 { len / 2.0 } else { m_a + usable * k as f32 / (count - 1) as f32 };
            let p = a + (b - a) * (s / len);
            out.push(Contact { edge, point: [p.x, p.y], normal: [n.x, n.y] });
        }
    }
    out
}

/// How well pushing at `c` moves the T along the desired generalised displacement `want`
/// (`[dx, dy, rho * dtheta]`): the cosine between `want` and the push's wrench
/// `[d, (r x d) / rho]`. With equal linear and angular damping a damped body moves along its
/// wrench, so this is the direction the T would take.
pub(crate) fn push_score(c: &Contact, pl: &Placement, want: [f32; 3], rho: f32) -> f32 {
    let d = -pl.vector(c.normal);
    let r = pl.point(c.point) - pl.com();
    let w = [d.x, d.y, r.perp_dot(d) / rho];
    let dot = want[0] * w[0] + want[1] * w[1] + want[2] * w[2];
    let nw = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
    let nd = (want[0] * want[0] + want[1] * want[1] + want[2] * want[2]).sqrt();
    if nd <= 0.0 { 0.0 } else { dot / (nw * nd) }
}

/// The T's hull grown for travel, in workspace units, with helpers to route around it.
#[derive(Debug, Clone)]
pub(crate) struct Obstacle {
    /// Grown hull corners, counter-clockwise (positive shoelace area).
    corners: Vec<Vector>,
    /// Outward normals of the edges `corners[i] -> corners[i + 1]`.
    normals: Vec<Vector>,
    outline: [Vector; 8],
}

impl Obstacle {
    /// The obstacle the T at `pl` makes for the agent's centre.
    pub(crate) fn new(pl: &Placement) -> Self {
        let outline = pl.outline();
        let hull = convex_hull(&outline);
        let grow = AGENT_RADIUS + TRAVEL_CLEARANCE;
        let k = hull.len();
        let normals: Vec<Vector> = (0..k).map(|i| outward_normal(hull[i], hull[(i + 1) % k])).collect();
        let corners = (0..k)
            .map(|i| {
                let (n0, n1) = (normals[(i + k - 1) % k], normals[i]);
                hull[i] + (n0 + n1) * (grow / (1.0 + n0.dot(n1)))
            })
            .collect();
        Self { corners, normals, outline }
    }

    /// Signed distance from `p` to the T itself (negative inside).
    pub(crate) fn t_distance(&self, p: Vector) -> f32 {
        signed_distance_to_t(p, &self.outline)
    }

    /// Whether `p` is inside the grown hull.
    pub(crate) fn contains(&self, p: Vector) -> bool {
        (0..self.corners.len()).all(|i| self.normals[i].dot(p - self.corners[i]) < 0.0)
    }

    /// Distance from an inside point `p` along unit `u` to the grown hull's boundary.
    fn exit_distance(&self, p: Vector, u: Vector) -> f32 {
        let mut t = f32::INFINITY;
        for i in 0..self.corners.len() {
            let den = self.normals[i].dot(u);
            if den > 1e-6 {
                t = t.min(-self.normals[i].dot(p - self.corners[i]) / den);
            }
        }
        t.max(0.0)
    }

    /// Where an agent inside the grown hull gets out: straight away from the nearest part of the
    /// T, 2 units past the boundary.
    pub(crate) fn exit_point(&self, p: Vector) -> Vector {
        let mut nearest = self.outline[0];
        let mut best = f32::INFINITY;
        for i in 0..8 {
            let (a, b) = (self.outline[i], self.outline[(i + 1) % 8]);
            let ab = b - a;
            let t = ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
            let q = a + ab * t;
            if (q - p).length() < best {
                best = (q - p).length();
                nearest = q;
            }
        }
        let mut u = (p - nearest).normalize_or_zero();
        if u == Vector::ZERO || self.t_distance(p) < 0.0 {
            // On or inside the T: leave away from the hull's centre instead.
            let centre = self.corners.iter().copied().sum::<Vector>() / self.corners.len() as f32;
            u = (p - centre).normalize_or(Vector::X);
        }
        p + u * (self.exit_distance(p, u) + 2.0)
    }

    /// Where the straight approach to a face's pre-contact point `pre` (outward normal `n`)
    /// leaves the grown hull, 2 units outside it.
    pub(crate) fn entry_point(&self, pre: Vector, n: Vector) -> Vector {
        if !self.contains(pre) {
            return pre;
        }
        pre + n * (self.exit_distance(pre, n) + 2.0)
    }

    /// Whether the segment `a..b` stays out of the grown hull's interior (shrunk by half a unit,
    /// so paths along its boundary count as clear).
    fn clear(&self, a: Vector, b: Vector) -> bool {
        let (mut t0, mut t1) = (0.0f32, 1.0f32);
        let ab = b - a;
        for i in 0..self.corners.len() {
            let n = self.normals[i];
            let num = n.dot(a - self.corners[i]) + 0.5;
            let den = n.dot(ab);
            if den.abs() < 1e-9 {
                if num > 0.0 {
                    return true;
                }
            } else if den < 0.0 {
                t0 = t0.max(-num / den);
            } else {
                t1 = t1.min(-num / den);
            }
            if t0 >= t1 - 1e-6 {
                return true;
            }
        }
        false
    }

    /// The shortest collision-free route from `from` (outside the grown hull) to `to` (outside
    /// it) through in-bounds grown corners: `(length, first waypoint)`, or `None` if walls block
    /// every way round.
    pub(crate) fn route(&self, from: Vector, to: Vector) -> Option<(f32, Vector)> {
        if self.clear(from, to) {
            return Some(((to - from).length(), to));
        }
        let lo = AGENT_RADIUS + 1.0;
        let hi = WORKSPACE_SIZE - AGENT_RADIUS - 1.0;
        let mut nodes = vec![from, to];
        for &c in &self.corners {
            // One unit further out, so corner-to-corner legs clear the shrunk test polygon.
            let centre_dir =
                (c - self.corners.iter().copied().sum::<Vector>() / self.corners.len() as f32).normalize_or_zero();
            let c = c + centre_dir;
            if (lo..=hi).contains(&c.x) && (lo..=hi).contains(&c.y) {
                nodes.push(c);
            }
        }
        let k = nodes.len();
        let mut dist = vec![f32::INFINITY; k];
        let mut first = vec![usize::MAX; k];
        let mut done = vec![false; k];
        dist[0] = 0.0;
        loop {
            let mut u = usize::MAX;
            for i in 0..k {
                if !done[i] && dist[i].is_finite() && (u == usize::MAX || dist[i] < dist[u]) {
                    u = i;
                }
            }
            if u == usize::MAX {
                return None;
            }
            if u == 1 {
                return Some((dist[1], nodes[first[1]]));
            }
            done[u] = true;
            for v in 0..k {
                if done[v] || !self.clear(nodes[u], nodes[v]) {
                    continue;
                }
                let d = dist[u] + (nodes[v] - nodes[u]).length();
                if d < dist[v] {
                    dist[v] = d;
                    first[v] = if u == 0 { v } else { first[u] };
                }
            }
        }
    }
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in a y-up reading.
fn convex_hull(points: &[Vector]) -> Vec<Vector> {
    let mut p: Vec<Vector> = points.to_vec();
    p.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    let cross = |o: Vector, a: Vector, b: Vector| (a - o).perp_dot(b - o);
    let mut hull: Vec<Vector> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &Vector>> =
            if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
        for &q in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 1e-4 {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hull_of_a_t_has_six_corners() {
        let pl = Placement::new([200.0, 200.0, 0.3]);
        assert_eq!(convex_hull(&pl.outline()).len(), 6);
    }

    #[test]
    fn contacts_cover_every_edge_and_face_outwards() {
        let cs = contacts();
        for edge in 0..8 {
            assert!(cs.iter().any(|c| c.edge == edge));
        }
        // The top edge (y = 0) faces up (-y), the stem's bottom (y = 120) faces down.
        assert!(cs.iter().filter(|c| c.edge == 0).all(|c| c.normal == [0.0, -1.0]));
        assert!(cs.iter().filter(|c| c.edge == 4).all(|c| c.normal == [0.0, 1.0]));
    }

    #[test]
    fn pushing_the_top_through_the_centre_scores_pure_translation() {
        let pl = Placement::new([256.0, 256.0, 0.0]);
        let c = Contact { edge: 0, point: [0.0, 0.0], normal: [0.0, -1.0] };
        let rho = crate::geometry::t_radius_of_gyration();
        assert!((push_score(&c, &pl, [0.0, 10.0, 0.0], rho) - 1.0).abs() < 1e-5);
        assert!(push_score(&c, &pl, [0.0, -10.0, 0.0], rho) < -0.99);
        // Off-centre at x = +50 the push also turns the T (towards positive angles is r x d > 0).
        let c = Contact { edge: 0, point: [50.0, 0.0], normal: [0.0, -1.0] };
        assert!(push_score(&c, &pl, [0.0, 0.0, 1.0], rho) > 0.5);
    }

    #[test]
    fn routes_go_around_the_t_and_never_through_it() {
        let pl = Placement::new([256.0, 256.0, 0.0]);
        let obs = Obstacle::new(&pl);
        let (from, to) = (Vector::new(256.0, 150.0), Vector::new(256.0, 450.0));
        assert!(!obs.contains(from) && !obs.contains(to));
        let (len, wp) = obs.route(from, to).unwrap();
        assert!(len > 300.0, "{len}");
        assert!(obs.clear(from, wp));
        assert!(obs.route(from, Vector::new(100.0, 150.0)).unwrap().0 < 157.0);
    }
}
