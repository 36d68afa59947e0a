//! Diagnostics: every step's per-token prediction error and surprise for a list of episodes of a
//! latent cache, as raw little-endian f32 `[steps, 4, tokens]` (error, surprise, drift5, drift10) per episode (NaN at step 0).
//!
//!     cargo run --release -p wmwatch-model --example token_dump -- MODEL CACHE IDS.txt OUT.bin

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

mod dump;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let (model, cards) = wmwatch_model::Ensemble::load(Path::new(&a[1])).unwrap();
    let cache = wmwatch_latents::LatentCache::open(Path::new(&a[2]), Some(&cards[0].encoder)).unwrap();
    let ids: Vec<String> = std::fs::read_to_string(&a[3]).unwrap().lines().map(str::to_string).collect();
    let f = model.config().token_features();
    let n = model.config().tokens_per_step();
    let out = dump::on_two_threads(&ids, 50, |_, id| {
        let lat = cache.episode(id).unwrap();
        let mut st = wmwatch_model::ScoreState::with_token_scores(f);
        let mut buf = Vec::with_capacity(lat.steps() * 4 * n);
        for t in 0..lat.steps() {
            let input = wmwatch_model::StepInput {
                episode_id: id,
                step: t as u64,
                latents: lat.latents(t),
                state: lat.state(t),
                action: lat.action(t),
            };
            st.push(&model, input).unwrap();
            match st.token_scores() {
                Some(ts) => {
                    buf.extend_from_slice(&ts.error);
                    buf.extend_from_slice(&ts.surprise);
                    buf.extend_from_slice(&ts.drift5);
                    buf.extend_from_slice(&ts.drift10);
                }
                None => buf.extend(std::iter::repeat_n(f32::NAN, 4 * n)),
            }
        }
        buf
    });
    dump::write_f32s(Path::new(&a[4]), &out);
}
