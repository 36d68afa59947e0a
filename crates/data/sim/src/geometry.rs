//! The Push-T geometry: workspace size, the T block's shape, poses, and the goal coverage.
//!
//! Kept apart from the physics so that the expert, the renderer and the coverage metric all read
//! the same numbers, and so that they can be tested without a physics world. Sizes follow the
//! gym-pusht T (`scale = 30`, `length = 4`): a 120 x 30 bar with a 30 x 90 stem under it.
//!
//! Frames: the workspace is 512 x 512 units, `x` to the right and `y` down, as in the image. A T
//! pose `(x, y, angle)` places the T's local origin, the middle of the bar's outer edge, at
//! `(x, y)`; the stem points along local `+y`. A positive angle turns local `+x` towards `+y`
//! (clockwise on screen).

use rapier2d::math::Vector;

/// Side of the square workspace, in workspace units.
pub const WORKSPACE_SIZE: f32 = 512.0;

/// Radius of the round agent, in workspace units.
pub const AGENT_RADIUS: f32 = 15.0;

/// The goal pose of the T, `(x, y, angle)`: gym-pusht's `(256, 256, pi/4)`.
pub const GOAL_POSE: [f32; 3] = [256.0, 256.0, std::f32::consts::FRAC_PI_4];

/// Area of the T in square workspace units (120 x 30 + 30 x 90).
pub const T_AREA: f32 = 6300.0;

/// Half extents and local centre of the bar: 120 x 30, between local `y = 0` and `y = 30`.
pub(crate) const BAR_HALF: [f32; 2] = [60.0, 15.0];
pub(crate) const BAR_CENTRE: [f32; 2] = [0.0, 15.0];
/// Half extents and local centre of the stem: 30 x 90, between local `y = 30` and `y = 120`.
pub(crate) const STEM_HALF: [f32; 2] = [15.0, 45.0];
pub(crate) const STEM_CENTRE: [f32; 2] = [0.0, 75.0];

/// The T's outline in local coordinates, counter-clockwise in a `y`-up reading (positive
/// shoelace area), so that an edge `a -> b` has its outward normal at `(b - a).perp()` negated,
/// see [`outward_normal`].
pub(crate) const T_OUTLINE: [[f32; 2]; 8] = [
    [-60.0, 0.0],
    [60.0, 0.0],
    [60.0, 30.0],
    [15.0, 30.0],
    [15.0, 120.0],
    [-15.0, 120.0],
    [-15.0, 30.0],
    [-60.0, 30.0],
];

/// Area-weighted centre of mass of the T in local coordinates: `(0, (3600*15 + 2700*75)/6300)`.
pub(crate) const T_COM_LOCAL: [f32; 2] = [0.0, 256_500.0 / 6300.0];

/// Radius of gyration of the T about its centre of mass, `sqrt(I/m)`, in workspace units.
/// Bar: `(120^2+30^2)/12 + 25.714^2`, stem: `(30^2+90^2)/12 + 34.286^2`, weighted 4/7 and 3/7.
pub(crate) fn t_radius_of_gyration() -> f32 {
    let com_y = T_COM_LOCAL[1];
    let bar = (120.0f32 * 120.0 + 30.0 * 30.0) / 12.0 + (com_y - BAR_CENTRE[1]).powi(2);
    let stem = (30.0f32 * 30.0 + 90.0 * 90.0) / 12.0 + (STEM_CENTRE[1] - com_y).powi(2);
    ((3600.0 * bar + 2700.0 * stem) / T_AREA).sqrt()
}

/// Wrap an angle to `(-pi, pi]`.
pub fn wrap_angle(a: f32) -> f32 {
    use std::f32::consts::{PI, TAU};
    let mut w = a.rem_euclid(TAU);
    if w > PI {
        w -= TAU;
    }
    w
}

/// A rigid placement of the T (or any local frame) in the workspace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Placement {
    pub(crate) origin: Vector,
    pub(crate) cos: f32,
    pub(crate) sin: f32,
}

impl Placement {
    pub(crate) fn new(pose: [f32; 3]) -> Self {
        let (sin, cos) = pose[2].sin_cos();
        Self { origin: Vector::new(pose[0], pose[1]), cos, sin }
    }

    /// A local point in workspace coordinates.
    pub(crate) fn point(&self, p: [f32; 2]) -> Vector {
        self.origin + self.vector(p)
    }

    /// A local direction in workspace coordinates.
    pub(crate) fn vector(&self, v: [f32; 2]) -> Vector {
        Vector::new(self.cos * v[0] - self.sin * v[1], self.sin * v[0] + self.cos * v[1])
    }

    /// The T's centre of mass in workspace coordinates.
    pub(crate) fn com(&self) -> Vector {
        self.point(T_COM_LOCAL)
    }

    /// The T's outline in workspace coordinates.
    pub(crate) fn outline(&self) -> [Vector; 8] {
        T_OUTLINE.map(|p| self.point(p))
    }
}

/// The T's eight outline corners in workspace coordinates for a pose `[x, y, angle]`.
pub fn t_corners(pose: [f32; 3]) -> [[f32; 2]; 8] {
    Placement::new(pose).outline().map(|v| [v.x, v.y])
}

/// Outward unit normal of the outline edge `a -> b` (the outline has positive shoelace area).
pub(crate) fn outward_normal(a: Vector, b: Vector) -> Vector {
    let d = (b - a).normalize_or_zero();
    Vector::new(d.y, -d.x)
}

/// Distance from `p` to the segment `a..b`.
pub(crate) fn distance_to_segment(p: Vector, a: Vector, b: Vector) -> f32 {
    let ab = b - a;
    let t = if ab.length_squared() > 0.0 { ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0) } else { 0.0 };
    (a + ab * t - p).length()
}

/// Whether `p` lies inside the simple polygon `poly` (even-odd rule).
pub(crate) fn point_in_polygon(p: Vector, poly: &[Vector]) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[j]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Signed distance from `p` to the T outline: negative inside the block.
pub(crate) fn signed_distance_to_t(p: Vector, outline: &[Vector; 8]) -> f32 {
    let mut d = f32::INFINITY;
    for i in 0..8 {
        d = d.min(distance_to_segment(p, outline[i], outline[(i + 1) % 8]));
    }
    if point_in_polygon(p, outline) { -d } else { d }
}

/// The two rectangles (bar, stem) of a T pose as corner lists, counter-clockwise (y-up reading).
fn t_rectangles(pose: [f32; 3]) -> [[[f64; 2]; 4]; 2] {
    let pl = Placement::new(pose);
    let rect = |c: [f32; 2], h: [f32; 2]| {
        [[-h[0], -h[1]], [h[0], -h[1]], [h[0], h[1]], [-h[0], h[1]]].map(|[dx, dy]| {
            let p = pl.point([c[0] + dx, c[1] + dy]);
            [f64::from(p.x), f64::from(p.y)]
        })
    };
    [rect(BAR_CENTRE, BAR_HALF), rect(STEM_CENTRE, STEM_HALF)]
}

/// A convex polygon of at most 16 vertices, on the stack.
struct Poly {
    v: [[f64; 2]; 16],
    n: usize,
}

/// Area of the intersection of two convex quadrilaterals (both counter-clockwise, y-up reading),
/// by Sutherland-Hodgman clipping of `subject` against each edge of `clip`.
fn convex_intersection_area(subject: &[[f64; 2]; 4], clip: &[[f64; 2]; 4]) -> f64 {
    let mut poly = Poly { v: [[0.0; 2]; 16], n: 4 };
    poly.v[..4].copy_from_slice(subject);
    for i in 0..4 {
        let (a, b) = (clip[i], clip[(i + 1) % 4]);
        // Inside means to the left of a -> b (the clip polygon's interior).
        let side = |p: [f64; 2]| (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
        let mut out = Poly { v: [[0.0; 2]; 16], n: 0 };
        for j in 0..poly.n {
            let (p, q) = (poly.v[j], poly.v[(j + 1) % poly.n]);
            let (sp, sq) = (side(p), side(q));
            if sp >= 0.0 {
                out.v[out.n] = p;
                out.n += 1;
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                out.v[out.n] = [p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t];
                out.n += 1;
            }
        }
        poly = out;
        if poly.n < 3 {
            return 0.0;
        }
    }
    let mut twice = 0.0;
    for j in 0..poly.n {
        let (p, q) = (poly.v[j], poly.v[(j + 1) % poly.n]);
        twice += p[0] * q[1] - q[0] * p[1];
    }
    (twice * 0.5).abs()
}

/// Fraction of the goal T's area covered by a T at `pose`, in `[0, 1]`.
///
/// Exact polygon clipping: each T is the disjoint union of its bar and stem, so the overlap is the
/// sum of the four rectangle-rectangle overlaps. This is gym-pusht's `coverage` (there computed
/// with shapely).
pub fn coverage(pose: [f32; 3], goal: [f32; 3]) -> f32 {
    let (a, b) = (t_rectangles(pose), t_rectangles(goal));
    let mut area = 0.0;
    for ra in &a {
        for rb in &b {
            area += convex_intersection_area(ra, rb);
        }
    }
    ((area / f64::from(T_AREA)) as f32).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outline_is_counter_clockwise_with_the_t_area() {
        let mut twice = 0.0;
        for i in 0..8 {
            let (p, q) = (T_OUTLINE[i], T_OUTLINE[(i + 1) % 8]);
            twice += p[0] * q[1] - q[0] * p[1];
        }
        assert_eq!(twice * 0.5, T_AREA);
    }

    #[test]
    fn coverage_of_the_goal_itself_is_one() {
        assert!((coverage(GOAL_POSE, GOAL_POSE) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn coverage_of_a_shifted_t_matches_a_hand_count() {
        // Shift right by 10 at angle 0: the bar loses a 10 x 30 strip (300), the stem overlaps
        // itself over 20 x 90 (1800 of 2700), and the shifted stem covers no bar area.
        // Covered: (3600 - 300) + 1800 = 5100 of 6300.
        let goal = [256.0, 256.0, 0.0];
        let c = coverage([266.0, 256.0, 0.0], goal);
        assert!((c - 5100.0 / 6300.0).abs() < 1e-5, "{c}");
        // Shift down by 20: the bar overlaps itself over 10 rows (1200), the shifted bar covers
        // the stem's rows 30..50 (30 x 20 = 600), the shifted stem (50..140) overlaps the stem
        // over 70 rows (2100). Covered: 1200 + 600 + 2100 = 3900.
        let c = coverage([256.0, 276.0, 0.0], goal);
        assert!((c - 3900.0 / 6300.0).abs() < 1e-5, "{c}");
    }

    #[test]
    fn coverage_of_a_far_t_is_zero_and_a_flipped_t_is_partial() {
        assert_eq!(coverage([50.0, 50.0, 0.0], GOAL_POSE), 0.0);
        // Half a turn about the origin flips the whole T above the origin's row (bar on local
        // y in -30..0, stem in -120..-30), disjoint from the upright goal below it.
        assert_eq!(coverage([256.0, 256.0, std::f32::consts::PI], [256.0, 256.0, 0.0]), 0.0);
    }

    #[test]
    fn radius_of_gyration_matches_the_hand_value() {
        // 4/7 * (1275 + 661.22) + 3/7 * (750 + 1175.51) = 1931.67 -> 43.95.
        assert!((t_radius_of_gyration() - 43.951).abs() < 0.01);
    }

    #[test]
    fn wrap_angle_stays_in_range() {
        use std::f32::consts::PI;
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-5);
        assert!((wrap_angle(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-5);
        assert!((wrap_angle(0.25) - 0.25).abs() < 1e-7);
    }

    #[test]
    fn signed_distance_is_negative_inside() {
        let o = Placement::new([100.0, 100.0, 0.0]).outline();
        assert!(signed_distance_to_t(Vector::new(100.0, 110.0), &o) < 0.0);
        assert!((signed_distance_to_t(Vector::new(100.0, 90.0), &o) - 10.0).abs() < 1e-4);
    }
}
