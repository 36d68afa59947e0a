//! The scripted expert: the nominal policy that pushes the T into the goal on purpose.
//!
//! It plays the role of the paper's trained policy, so it sees only what a policy would see (the
//! reported agent position and the T's pose, plus its own memory of the last observation) and
//! never the fault. Each step it:
//!
//! 1. estimates where the T will come to rest if let go now (pose plus velocity over the nominal
//!    damping), so that it stops pushing early enough for the slide to finish the job;
//! 2. scores every contact point on the T's edges by how well a push there moves the T towards
//!    the goal in position and angle together (see [`crate::plan::push_score`]): pushing off the
//!    centre of mass is how it turns the T;
//! 3. travels to the chosen point's pre-contact spot around the T (never through it), pushes
//!    along the face normal at a speed that shrinks with the remaining error, and switches
//!    contact when another push would do much better;
//! 4. once the T is in place, backs off and holds still, and pushes again only if the T leaves.

use rapier2d::math::Vector;

use crate::geometry::{AGENT_RADIUS, GOAL_POSE, Placement, coverage, t_radius_of_gyration, wrap_angle};
use crate::plan::{Contact, Obstacle, PRECONTACT_GAP, contacts, push_score};
use crate::world::NOMINAL_LINEAR_DAMPING;

/// What a policy sees at one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// The (reported) agent position, in workspace units.
    pub agent: [f32; 2],
    /// The T's pose `(x, y, angle)`.
    pub t_pose: [f32; 3],
}

/// Coverage at which the expert stops and backs off.
const DONE_COVERAGE: f32 = 0.975;
/// Coverage below which a parked expert pushes again.
const REENGAGE_COVERAGE: f32 = 0.955;
/// A push is given up when its score falls below this.
const MIN_SCORE: f32 = 0.25;
/// A push is given up when another contact scores this much better.
const SWITCH_MARGIN: f32 = 0.4;
/// Cost of travel in score units per workspace side travelled.
const TRAVEL_COST: f32 = 0.15;
/// Push speed: `gain * error`, clamped, in units/s.
const PUSH_GAIN: f32 = 3.0;
const PUSH_MIN_SPEED: f32 = 4.0;
const PUSH_MAX_SPEED: f32 = 110.0;
/// Travel speed in units/s.
const TRAVEL_SPEED: f32 = 250.0;
/// The agent has arrived at a pre-contact spot when this close and this slow (units, units/s).
const ARRIVE_DISTANCE: f32 = 3.0;
const ARRIVE_SPEED: f32 = 30.0;
/// The PD tracker's lag per unit of speed, `kd / kp` (see `world`).
const TRACKING_LAG: f32 = 0.2;
/// A push that has not moved the T (below `STUCK_SPEED` units/s) for `STUCK_TIME` s is stuck,
/// e.g. against a wall; its contact is then left alone for `BAN_TIME` s.
const STUCK_SPEED: f32 = 0.5;
const STUCK_TIME: f32 = 0.5;
const BAN_TIME: f32 = 3.0;
/// After `LOST_TIME` s of pushing, an agent more than `LOST_DISTANCE` from its contact has lost it.
const LOST_TIME: f32 = 0.3;
const LOST_DISTANCE: f32 = 10.0;

/// What the expert is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    /// About to choose a contact.
    Choose,
    /// Travelling to contact `c`'s pre-contact spot.
    Approach { c: usize },
    /// Pushing at contact `c` for `steps` steps, `still` of them without the T moving.
    Push { c: usize, steps: u32, still: u32 },
    /// The T is in place: holding at `at`.
    Park { at: [f32; 2] },
}

/// The scripted Push-T expert. One per episode: it remembers the last observation.
#[derive(Debug, Clone)]
pub struct Expert {
    dt: f32,
    /// Speed relative to nominal: travel and push speeds are scaled by it.
    pace: f32,
    goal: [f32; 3],
    rho: f32,
    contacts: Vec<Contact>,
    mode: Mode,
    last: Option<Observation>,
    /// Contacts that got stuck (e.g. pushing into a wall), with the step they are free again.
    banned: Vec<(usize, u32)>,
    step: u32,
}

impl Expert {
    /// An expert acting every `1 / fps` seconds towards the standard goal pose.
    pub fn new(fps: f64) -> Self {
        Self::with_pace(fps, 1.0)
    }

    /// An expert moving `pace` times as fast as the nominal one (travel and push speeds scaled;
    /// its planning and timing rules unchanged): nominal variation in pace, as a slower or
    /// faster operator's demonstrations would show.
    pub fn with_pace(fps: f64, pace: f32) -> Self {
        Self {
            dt: (1.0 / fps) as f32,
            pace,
            goal: GOAL_POSE,
            rho: t_radius_of_gyration(),
            contacts: contacts(),
            mode: Mode::Choose,
            last: None,
            banned: Vec::new(),
            step: 0,
        }
    }

    /// The next commanded target position for the agent, in workspace units.
    pub fn act(&mut self, obs: &Observation) -> [f32; 2] {
        let last = self.last.replace(*obs);
        let rest = self.rest_pose(obs, last.as_ref());
        let agent = Vector::new(obs.agent[0], obs.agent[1]);
        let agent_speed = last.map_or(0.0, |l| (agent - Vector::new(l.agent[0], l.agent[1])).length() / self.dt);
        let t_moved = last.map_or(f32::INFINITY, |l| {
            let (dx, dy) = (obs.t_pose[0] - l.t_pose[0], obs.t_pose[1] - l.t_pose[1]);
            (dx * dx + dy * dy).sqrt() + self.rho * wrap_angle(obs.t_pose[2] - l.t_pose[2]).abs()
        });
        self.step += 1;
        let step = self.step;
        self.banned.retain(|&(_, until)| until > step);

        let now = Placement::new(obs.t_pose);
        let at_rest = Placement::new(rest);
        let want = self.want(rest);
        let cov = coverage(rest, self.goal);
        let obstacle = Obstacle::new(&now);

        // Up to a few mode changes per step, so a decision takes effect at once.
        for _ in 0..4 {
            match self.mode {
                Mode::Park { at } => {
                    if cov < REENGAGE_COVERAGE {
                        self.mode = Mode::Choose;
                        continue;
                    }
                    return at;
                }
                Mode::Choose => {
                    if cov >= DONE_COVERAGE {
                        let at = if obstacle.contains(agent) { obstacle.exit_point(agent) } else { agent };
                        self.mode = Mode::Park { at: [at.x, at.y] };
                        continue;
                    }
                    match self.choose(agent, &now, &at_rest, want, &obstacle) {
                        Some(c) => self.mode = Mode::Approach { c },
                        // Nowhere to push from: hold still and look again next step.
                        None => return obs.agent,
                    }
                }
                Mode::Approach { c } => {
                    if cov >= DONE_COVERAGE || push_score(&self.contacts[c], &at_rest, want, self.rho) < MIN_SCORE {
                        self.mode = Mode::Choose;
                        continue;
                    }
                    let Some((pre, n)) = self.precontact(c, &now) else {
                        self.mode = Mode::Choose;
                        continue;
                    };
                    if (agent - pre).length() < ARRIVE_DISTANCE && agent_speed < ARRIVE_SPEED {
                        self.mode = Mode::Push { c, steps: 0, still: 0 };
                        continue;
                    }
                    let Some((wp, corner)) = self.waypoint(agent, c, pre, n, &now, &obstacle) else {
                        self.mode = Mode::Choose;
                        continue;
                    };
                    let lag = TRAVEL_SPEED * self.pace * TRACKING_LAG;
                    // Sweep past the hull's corners at speed (outside a corner is outside the
                    // hull); slow down only where the agent must stop.
                    if corner {
                        let t = agent + (wp - agent).normalize_or_zero() * lag;
                        return [t.x, t.y];
                    }
                    return towards(agent, wp, lag);
                }
                Mode::Push { c, steps, still } => {
                    let score = push_score(&self.contacts[c], &at_rest, want, self.rho);
                    // Compare with what could be done instead, reachable contacts only: a better
                    // push behind a wall is no reason to stop this one.
                    let best = match self.choose(agent, &now, &at_rest, want, &obstacle) {
                        Some(b) if b != c => push_score(&self.contacts[b], &at_rest, want, self.rho),
                        _ => score,
                    };
                    let contact = &self.contacts[c];
                    let n = now.vector(contact.normal);
                    let centre = now.point(contact.point) + n * AGENT_RADIUS;
                    let still = if t_moved < STUCK_SPEED * self.dt { still + 1 } else { 0 };
                    let stuck = still as f32 * self.dt >= STUCK_TIME;
                    if cov >= DONE_COVERAGE {
                        self.mode = Mode::Choose;
                        continue;
                    }
                    let lost = steps as f32 * self.dt >= LOST_TIME && (agent - centre).length() > LOST_DISTANCE;
                    if score < MIN_SCORE || best > score + SWITCH_MARGIN || lost || stuck {
                        if stuck {
                            self.banned.push((c, step + (BAN_TIME / self.dt).round() as u32));
                        }
                        self.mode = Mode::Choose;
                        continue;
                    }
                    self.mode = Mode::Push { c, steps: steps + 1, still };
                    let err = (want[0] * want[0] + want[1] * want[1] + want[2] * want[2]).sqrt();
                    let speed = (PUSH_GAIN * err * score * self.pace)
                        .clamp(PUSH_MIN_SPEED * self.pace, PUSH_MAX_SPEED * self.pace);
                    let target = centre - n * (speed * TRACKING_LAG + 1.0);
                    return [target.x, target.y];
                }
            }
        }
        obs.agent
    }

    /// Where the T would come to rest if let go now: its pose plus its velocity (from the last
    /// two observations) over the nominal damping.
    fn rest_pose(&self, obs: &Observation, last: Option<&Observation>) -> [f32; 3] {
        let Some(l) = last else { return obs.t_pose };
        let k = 1.0 / (NOMINAL_LINEAR_DAMPING * self.dt);
        let p = obs.t_pose;
        [p[0] + (p[0] - l.t_pose[0]) * k, p[1] + (p[1] - l.t_pose[1]) * k, p[2] + wrap_angle(p[2] - l.t_pose[2]) * k]
    }

    /// The generalised displacement `[dx, dy, rho * dtheta]` of the T's centre of mass to the goal.
    fn want(&self, pose: [f32; 3]) -> [f32; 3] {
        let (now, goal) = (Placement::new(pose).com(), Placement::new(self.goal).com());
        let e = goal - now;
        [e.x, e.y, self.rho * wrap_angle(self.goal[2] - pose[2])]
    }

    /// The pre-contact spot of contact `c` and the face's outward normal, if the disc fits there
    /// and it is inside the walls.
    fn precontact(&self, c: usize, now: &Placement) -> Option<(Vector, Vector)> {
        let contact = &self.contacts[c];
        let n = now.vector(contact.normal);
        let pre = now.point(contact.point) + n * (AGENT_RADIUS + PRECONTACT_GAP);
        let (lo, hi) = (AGENT_RADIUS + 1.0, crate::geometry::WORKSPACE_SIZE - AGENT_RADIUS - 1.0);
        if !(lo..=hi).contains(&pre.x) || !(lo..=hi).contains(&pre.y) {
            return None;
        }
        let obstacle_distance = crate::geometry::signed_distance_to_t(pre, &now.outline());
        (obstacle_distance >= AGENT_RADIUS + PRECONTACT_GAP - 0.5).then_some((pre, n))
    }

    /// The reachable contact with the best score less travel cost.
    fn choose(
        &self,
        agent: Vector,
        now: &Placement,
        at_rest: &Placement,
        want: [f32; 3],
        obstacle: &Obstacle,
    ) -> Option<usize> {
        let mut best: Option<(f32, usize)> = None;
        for (i, c) in self.contacts.iter().enumerate() {
            if self.banned.iter().any(|&(b, _)| b == i) {
                continue;
            }
            let score = push_score(c, at_rest, want, self.rho);
            if score < MIN_SCORE + 0.1 || best.is_some_and(|(b, _)| score < b) {
                continue;
            }
            let Some((pre, n)) = self.precontact(i, now) else { continue };
            let Some(len) = self.travel_length(agent, i, pre, n, now, obstacle) else { continue };
            let value = score - TRAVEL_COST * len / crate::geometry::WORKSPACE_SIZE;
            if best.is_none_or(|(b, _)| value > b) {
                best = Some((value, i));
            }
        }
        best.map(|(_, i)| i)
    }

    /// Whether the agent can slide straight to the pre-contact spot: it is in front of the same
    /// face, clear of the T, no further out than the face's entry point.
    fn in_front_of(
        &self,
        agent: Vector,
        c: usize,
        pre: Vector,
        n: Vector,
        now: &Placement,
        obstacle: &Obstacle,
    ) -> bool {
        let contact = &self.contacts[c];
        let a = now.point(crate::geometry::T_OUTLINE[contact.edge]);
        let b = now.point(crate::geometry::T_OUTLINE[(contact.edge + 1) % 8]);
        let t = (b - a).normalize_or_zero();
        let s = (agent - a).dot(t);
        let along = (agent - a).dot(n);
        let reach = (obstacle.entry_point(pre, n) - a).dot(n) + 3.0;
        s >= 0.0
            && s <= (b - a).length()
            && along >= AGENT_RADIUS + 1.0
            && along <= reach
            && obstacle.t_distance(agent) >= AGENT_RADIUS - 1.0
    }

    /// Length of the way to contact `c`'s pre-contact spot, or `None` if walls block it.
    fn travel_length(
        &self,
        agent: Vector,
        c: usize,
        pre: Vector,
        n: Vector,
        now: &Placement,
        obstacle: &Obstacle,
    ) -> Option<f32> {
        if self.in_front_of(agent, c, pre, n, now, obstacle) {
            return Some((pre - agent).length());
        }
        let (start, extra) = if obstacle.contains(agent) {
            let e = obstacle.exit_point(agent);
            (e, (e - agent).length())
        } else {
            (agent, 0.0)
        };
        let entry = obstacle.entry_point(pre, n);
        let (len, _) = obstacle.route(start, entry)?;
        Some(extra + len + (pre - entry).length())
    }

    /// The next point to steer to on the way to contact `c`'s pre-contact spot, and whether it
    /// is a corner of the route (to sweep past) rather than a place to stop.
    fn waypoint(
        &self,
        agent: Vector,
        c: usize,
        pre: Vector,
        n: Vector,
        now: &Placement,
        obstacle: &Obstacle,
    ) -> Option<(Vector, bool)> {
        if self.in_front_of(agent, c, pre, n, now, obstacle) {
            return Some((pre, false));
        }
        if obstacle.contains(agent) {
            return Some((obstacle.exit_point(agent), false));
        }
        let entry = obstacle.entry_point(pre, n);
        if (agent - entry).length() < 2.0 {
            return Some((pre, false));
        }
        obstacle.route(agent, entry).map(|(_, wp)| (wp, wp != entry))
    }
}

/// A target `lag` units towards `wp` (or `wp` itself if closer): the PD tracker then moves at
/// about `lag / TRACKING_LAG` units/s and stops at `wp` without overshoot.
fn towards(agent: Vector, wp: Vector, lag: f32) -> [f32; 2] {
    let t = agent + (wp - agent).clamp_length_max(lag);
    [t.x, t.y]
}
