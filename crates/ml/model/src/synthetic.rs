//! Synthetic episodes for tests, benches and demos: a Gaussian blob that moves across each
//! view's latent map as the action pushes it, so the next latent follows from the window and
//! the action, as a world model expects.
//!
//! Dynamics: position `p_{t+1} = clamp(p_t + a_t)` in map cells; the action is a smooth random
//! walk of speed below one cell per step; the state is the position scaled to `[0, 1]` (its
//! first two entries; further entries are 0). Channel `c` of view `v` is
//! `(1 + 0.2 c) exp(-|cell - p - offset_v|^2 / 2)`, with values below 1e-6 set to 0: far from
//! the blob the exponential would be an f32 subnormal, and arithmetic on subnormals slows the
//! matmuls that read them (one scoring step in the bench: 2.50 ms with them, 1.86 ms without).

use wmwatch_rng::SplitMix64;

use crate::data::{DataShape, MemoryEpisode};

/// One synthetic episode of `steps` steps with the given shapes (`state_dim`, `action_dim` >= 2
/// for the position and velocity to show; smaller ones keep what fits).
pub fn blob_episode(shape: DataShape, steps: usize, seed: u64) -> MemoryEpisode {
    let [c, h, w] = shape.latent;
    let mut rng = SplitMix64::new(seed);
    let (hf, wf) = ((h - 1) as f64, (w - 1) as f64);
    let mut pos = [rng.next_f64() * wf, rng.next_f64() * hf];
    let mut vel = [0.0f64; 2];
    let (mut latents, mut states, mut actions) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..steps {
        for v in 0..shape.views {
            let off = v as f64 * 0.5;
            for ch in 0..c {
                for i in 0..h {
                    for j in 0..w {
                        let (dx, dy) = (j as f64 - pos[0] - off, i as f64 - pos[1] - off);
                        let v = (1.0 + 0.2 * ch as f64) * (-(dx * dx + dy * dy) / 2.0).exp();
                        latents.push(if v < 1e-6 { 0.0 } else { v as f32 });
                    }
                }
            }
        }
        let state = [pos[0] / wf.max(1.0), pos[1] / hf.max(1.0)];
        states.extend((0..shape.state_dim).map(|k| state.get(k).copied().unwrap_or(0.0) as f32));
        for v in &mut vel {
            *v = (0.8 * *v + 0.3 * (2.0 * rng.next_f64() - 1.0)).clamp(-0.9, 0.9);
        }
        actions.extend((0..shape.action_dim).map(|k| vel.get(k).copied().unwrap_or(0.0) as f32));
        pos = [(pos[0] + vel[0]).clamp(0.0, wf), (pos[1] + vel[1]).clamp(0.0, hf)];
    }
    MemoryEpisode::new(shape, latents, states, actions).expect("sizes follow the shape")
}
