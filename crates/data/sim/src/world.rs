//! The Push-T physics: a rapier2d world with the T block, the round agent and four walls.
//!
//! The table is seen from above, so there is no gravity; the table's friction on the T is
//! modelled by the T's linear and angular damping, which is what the friction faults change. The
//! agent is a kinematic body that tracks the commanded target with gym-pusht's PD law
//! (`a = kp (target - x) - kd v`, `kp = 100`, `kd = 20`), so it always wins against the T, as a
//! position-controlled robot would. Physics runs at a fixed ~100 Hz whatever the frame rate, in a
//! whole number of substeps per control step.
//!
//! Determinism: rapier is run single-threaded (no `parallel` feature) with sleeping off, and
//! nothing here reads the clock or iterates a hash map, so one binary replays a configuration
//! bit for bit.

use std::fmt;

use rapier2d::prelude::*;

use crate::geometry::{AGENT_RADIUS, BAR_CENTRE, BAR_HALF, STEM_CENTRE, STEM_HALF, T_AREA, WORKSPACE_SIZE};

/// Nominal linear damping of the T, in 1/s: with it a T let go at 100 units/s slides about 18
/// units and is at rest (speed below 1%) within a second.
pub const NOMINAL_LINEAR_DAMPING: f32 = 6.0;
/// Nominal angular damping of the T, in 1/s (equal to the linear one, so a push moves the T along
/// its contact wrench).
pub const NOMINAL_ANGULAR_DAMPING: f32 = 6.0;
/// Physics substep rate the simulator aims for, in Hz.
pub const PHYSICS_HZ: f64 = 100.0;

/// The agent's PD gains (gym-pusht's) and its speed limit in units/s.
const AGENT_KP: f32 = 100.0;
const AGENT_KD: f32 = 20.0;
const AGENT_MAX_SPEED: f32 = 400.0;
/// Thickness of the walls around the workspace: thick, so nothing tunnels through.
const WALL_THICKNESS: f32 = 100.0;
/// rapier's length unit: the T's scale, so its tolerances fit a 512-unit world.
const LENGTH_UNIT: f32 = 30.0;
/// Friction between the agent and the T (rapier averages the two coefficients).
const CONTACT_FRICTION: f32 = 0.6;

/// The physical state of one Push-T scene.
pub(crate) struct World {
    physics: PhysicsWorld,
    block: RigidBodyHandle,
    block_collider: ColliderHandle,
    agent: RigidBodyHandle,
    agent_collider: ColliderHandle,
    agent_pos: Vector,
    agent_vel: Vector,
    substeps: u32,
    damping_scale: f32,
}

impl fmt::Debug for World {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("World")
            .field("t_pose", &self.t_pose())
            .field("agent_pos", &self.agent_pos)
            .field("agent_vel", &self.agent_vel)
            .field("substeps", &self.substeps)
            .field("damping_scale", &self.damping_scale)
            .finish_non_exhaustive()
    }
}

impl World {
    /// A world with the T at `t_pose` at rest and the agent at `agent` at rest, stepped in
    /// `substeps` physics steps per control period of `control_dt` seconds.
    pub(crate) fn new(t_pose: [f32; 3], agent: [f32; 2], control_dt: f64) -> Self {
        let substeps = ((control_dt * PHYSICS_HZ).ceil() as u32).max(1);
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::ZERO;
        physics.integration_parameters.dt = (control_dt / f64::from(substeps)) as f32;
        physics.integration_parameters.length_unit = LENGTH_UNIT;

        let walls = physics.bodies.insert(RigidBodyBuilder::fixed());
        let (s, h) = (WORKSPACE_SIZE, WALL_THICKNESS / 2.0);
        let long = s / 2.0 + WALL_THICKNESS;
        for (centre, half) in [
            (Vector::new(-h, s / 2.0), Vector::new(h, long)),
            (Vector::new(s + h, s / 2.0), Vector::new(h, long)),
            (Vector::new(s / 2.0, -h), Vector::new(long, h)),
            (Vector::new(s / 2.0, s + h), Vector::new(long, h)),
        ] {
            let wall = ColliderBuilder::cuboid(half.x, half.y).translation(centre).friction(0.0).restitution(0.0);
            physics.colliders.insert_with_parent(wall, walls, &mut physics.bodies);
        }

        let block = physics.bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(Vector::new(t_pose[0], t_pose[1]))
                .rotation(t_pose[2])
                .linear_damping(NOMINAL_LINEAR_DAMPING)
                .angular_damping(NOMINAL_ANGULAR_DAMPING)
                .can_sleep(false),
        );
        let shape = ColliderBuilder::compound(vec![
            (Pose::translation(BAR_CENTRE[0], BAR_CENTRE[1]), SharedShape::cuboid(BAR_HALF[0], BAR_HALF[1])),
            (Pose::translation(STEM_CENTRE[0], STEM_CENTRE[1]), SharedShape::cuboid(STEM_HALF[0], STEM_HALF[1])),
        ])
        // Unit mass: the kinematic agent does not care, the walls' contacts are better scaled.
        .density(1.0 / T_AREA)
        .friction(CONTACT_FRICTION)
        .restitution(0.0);
        let block_collider = physics.colliders.insert_with_parent(shape, block, &mut physics.bodies);

        let agent_pos = clamp_agent(Vector::new(agent[0], agent[1]));
        let agent_body = physics.bodies.insert(RigidBodyBuilder::kinematic_position_based().translation(agent_pos));
        let agent_collider = physics.colliders.insert_with_parent(
            ColliderBuilder::ball(AGENT_RADIUS).friction(CONTACT_FRICTION).restitution(0.0),
            agent_body,
            &mut physics.bodies,
        );
        Self {
            physics,
            block,
            block_collider,
            agent: agent_body,
            agent_collider,
            agent_pos,
            agent_vel: Vector::ZERO,
            substeps,
            damping_scale: 1.0,
        }
    }

    /// Scale the T's damping (the table's friction) relative to nominal; `0` makes it slide freely.
    pub(crate) fn set_damping_scale(&mut self, scale: f32) {
        let scale = scale.max(0.0);
        if scale != self.damping_scale {
            self.damping_scale = scale;
            let body = &mut self.physics.bodies[self.block];
            body.set_linear_damping(NOMINAL_LINEAR_DAMPING * scale);
            body.set_angular_damping(NOMINAL_ANGULAR_DAMPING * scale);
        }
    }

    /// Advance one control period with the agent tracking `target`; returns whether the agent
    /// touched the T during any substep.
    pub(crate) fn step(&mut self, target: [f32; 2]) -> bool {
        let target = clamp_agent(Vector::new(target[0], target[1]));
        let dt = self.physics.integration_parameters.dt;
        let mut contact = false;
        for _ in 0..self.substeps {
            let acc = (target - self.agent_pos) * AGENT_KP - self.agent_vel * AGENT_KD;
            self.agent_vel = (self.agent_vel + acc * dt).clamp_length_max(AGENT_MAX_SPEED);
            let next = self.agent_pos + self.agent_vel * dt;
            let clamped = clamp_agent(next);
            // A wall stops the agent along the axis it hit.
            if clamped.x != next.x {
                self.agent_vel.x = 0.0;
            }
            if clamped.y != next.y {
                self.agent_vel.y = 0.0;
            }
            self.agent_pos = clamped;
            self.physics.bodies[self.agent].set_next_kinematic_translation(clamped);
            self.physics.step();
            contact |= self
                .physics
                .narrow_phase
                .contact_pair(self.agent_collider, self.block_collider)
                .is_some_and(|pair| pair.has_any_active_contact());
        }
        contact
    }

    /// The T's pose `(x, y, angle)` with the angle wrapped to `(-pi, pi]`.
    pub(crate) fn t_pose(&self) -> [f32; 3] {
        let body = &self.physics.bodies[self.block];
        let t = body.translation();
        [t.x, t.y, body.rotation().angle()]
    }

    /// The agent's true position.
    pub(crate) fn agent(&self) -> [f32; 2] {
        [self.agent_pos.x, self.agent_pos.y]
    }
}

/// Keep the agent's centre where the whole disc is inside the walls.
fn clamp_agent(p: Vector) -> Vector {
    let (lo, hi) = (AGENT_RADIUS, WORKSPACE_SIZE - AGENT_RADIUS);
    Vector::new(p.x.clamp(lo, hi), p.y.clamp(lo, hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// How far a T let go at 50 units/s slides in one second, with the damping scaled by `scale`.
    fn slide(scale: f32) -> f32 {
        let mut w = World::new([256.0, 200.0, 0.0], [40.0, 40.0], 0.1);
        w.set_damping_scale(scale);
        w.physics.bodies[w.block].set_linvel(Vector::new(50.0, 0.0), true);
        for _ in 0..10 {
            w.step([40.0, 40.0]);
        }
        w.t_pose()[0] - 256.0
    }

    #[test]
    fn the_slide_after_letting_go_follows_the_damping() {
        // rapier moves the T by v dt, then scales v by q = 1 / (1 + dt b), each 0.01 s substep,
        // so the slide over N substeps is v dt (1 - q^N) / (1 - q) = (v / b)(1 + dt b)(1 - q^N).
        let expected = |b: f32| {
            let q = 1.0 / (1.0 + 0.01 * b);
            if b == 0.0 { 50.0 } else { 50.0 / b * (1.0 + 0.01 * b) * (1.0 - q.powi(100)) }
        };
        for (scale, b) in [(1.0, 6.0), (0.5, 3.0), (0.0, 0.0)] {
            let got = slide(scale);
            // By hand: 8.807 (nominal), 16.27 (half), 50 (none).
            assert!((got - expected(b)).abs() < 0.005 * expected(b), "scale {scale}: {got} vs {}", expected(b));
        }
    }

    #[test]
    fn agent_tracks_a_target_without_touching_the_t() {
        let mut w = World::new([400.0, 300.0, 0.0], [100.0, 100.0], 0.1);
        for _ in 0..20 {
            assert!(!w.step([150.0, 120.0]));
        }
        let a = w.agent();
        assert!((a[0] - 150.0).abs() < 0.5 && (a[1] - 120.0).abs() < 0.5, "{a:?}");
        let p = w.t_pose();
        assert!((p[0] - 400.0).abs() < 1e-3 && (p[1] - 300.0).abs() < 1e-3 && p[2].abs() < 1e-4, "{p:?}");
    }

    #[test]
    fn pushing_the_bar_moves_the_t() {
        // The bar's outer edge is the row y = 200; the agent comes from above and pushes down
        // through the centre line, so the T moves down without turning much.
        let mut w = World::new([256.0, 200.0, 0.0], [256.0, 150.0], 0.1);
        let mut touched = false;
        for _ in 0..20 {
            touched |= w.step([256.0, 260.0]);
        }
        let p = w.t_pose();
        assert!(touched);
        assert!(p[1] > 230.0, "{p:?}");
        assert!(p[2].abs() < 0.05, "{p:?}");
        assert!((p[0] - 256.0).abs() < 1.0, "{p:?}");
    }

    #[test]
    fn the_agent_stays_inside_the_walls() {
        let mut w = World::new([256.0, 256.0, 0.0], [30.0, 30.0], 0.1);
        for _ in 0..30 {
            w.step([-100.0, 600.0]);
            let a = w.agent();
            assert!(a.iter().all(|v| (AGENT_RADIUS..=WORKSPACE_SIZE - AGENT_RADIUS).contains(v)), "{a:?}");
        }
        let a = w.agent();
        assert!((a[0] - AGENT_RADIUS).abs() < 0.01 && (a[1] - (WORKSPACE_SIZE - AGENT_RADIUS)).abs() < 0.01, "{a:?}");
    }
}
