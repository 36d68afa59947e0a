//! Diagnostics: the open-loop rollout error of every step of a list of episodes of a latent
//! cache. At each step t the scorer's window (the observed steps up to t) is rolled out
//! `K` steps: each predicted latent (the mixture mean) is pushed back as the next step, with
//! that step's observed state and action. The prediction for step t + j (after j - 1 fed-back
//! steps) is compared, when step t + j arrives, with what was observed: the MSE over the
//! standardised latent elements. Writes raw little-endian f32 `[steps, K]` per episode, in the
//! order of IDS.txt: row s holds, for j = 1..=K, the error at step s of the rollout started at
//! s - j (NaN where there is none). Column 1 is the one-step prediction error.
//!
//!     cargo run --release -p wmwatch-model --example rollout_dump -- MODEL CACHE IDS.txt K OUT.bin

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

mod dump;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    assert_eq!(a.len(), 6, "usage: rollout_dump MODEL CACHE IDS.txt K OUT.bin");
    let (model, cards) = wmwatch_model::Ensemble::load(Path::new(&a[1])).unwrap();
    let cache = wmwatch_latents::LatentCache::open(Path::new(&a[2]), Some(&cards[0].encoder)).unwrap();
    let ids: Vec<String> = std::fs::read_to_string(&a[3]).unwrap().lines().map(str::to_string).collect();
    let k: usize = a[4].parse().unwrap();
    let layout = model.layout();
    let out = dump::on_two_threads(&ids, 20, |_, id| {
        let lat = cache.episode(id).unwrap();
        let steps = lat.steps();
        let mut errors = vec![f32::NAN; steps * k];
        let mut observed = wmwatch_model::ScoreState::new();
        for t in 0..steps {
            observed.push(&model, input(&lat, t, lat.latents(t))).unwrap();
            // Roll the window out: predictions for t + 1 ..= t + k.
            let mut r = observed.clone();
            for j in 1..=k.min(steps - 1 - t) {
                let predicted = r.predicted_encoder_latents(&model).unwrap();
                let (mut p, mut o) = (Vec::new(), Vec::new());
                layout.patchify_into(&predicted, &mut p);
                layout.patchify_into(lat.latents(t + j), &mut o);
                let mse = p.iter().zip(&o).map(|(a, b)| (a - b) * (a - b)).sum::<f32>() / p.len() as f32;
                errors[(t + j) * k + (j - 1)] = mse;
                if j < k {
                    r.push(&model, input(&lat, t + j, &predicted)).unwrap();
                }
            }
        }
        errors
    });
    dump::write_f32s(Path::new(&a[5]), &out);
}

/// Step `t` of an episode, with the given latents (its own, or a predicted step's).
fn input<'a>(lat: &'a impl wmwatch_model::EpisodeSource, t: usize, latents: &'a [f32]) -> wmwatch_model::StepInput<'a> {
    wmwatch_model::StepInput { episode_id: "", step: t as u64, latents, state: lat.state(t), action: lat.action(t) }
}
