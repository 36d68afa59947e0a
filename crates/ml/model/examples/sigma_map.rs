//! Where the predictive standard deviation sits: for chosen steps of one cached episode, the
//! mean over each token's elements (a `(h/p) x (w/p)` grid per view) of the members' mixture
//! std, and of the members' disagreement alone.
//!
//! ```text
//! cargo run --release -p wmwatch-model --example sigma_map -- MODEL CACHE EPISODE STEP...
//! ```

#![allow(clippy::unwrap_used)] // an example: a failed unwrap stops a run nobody serves

use std::path::PathBuf;

use wmwatch_latents::LatentCache;
use wmwatch_model::{Ensemble, ScoreState, StepInput};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 5 {
        eprintln!("usage: sigma_map MODEL CACHE EPISODE STEP...");
        std::process::exit(2);
    }
    let (model, _) = Ensemble::load(&PathBuf::from(&args[1]))?;
    let cache = LatentCache::open(&PathBuf::from(&args[2]), None)?;
    let e = cache.episode(&args[3])?;
    let steps: Vec<usize> = args[4..].iter().map(|s| s.parse()).collect::<Result<_, _>>()?;
    let c = model.config().clone();
    let (n, f) = (c.tokens_per_step(), c.token_features());
    let side = c.latent_width / c.patch;
    let mut st = ScoreState::new();
    for t in 0..=*steps.iter().max().unwrap_or(&0) {
        let input = StepInput {
            episode_id: "x",
            step: t as u64,
            latents: e.latents(t),
            state: e.state(t),
            action: e.action(t),
        };
        let s = st.push(&model, input)?;
        if steps.contains(&t) {
            let (mix, spread) = st.last_token_spread(&model).expect("a prediction");
            println!("step {t}: uncertainty {:.4}, state {:?}", s.uncertainty, e.state(t));
            for (what, v) in [("mixture std", &mix), ("disagreement", &spread)] {
                println!("  {what} per token:");
                for row in v.chunks(side) {
                    println!("   {}", row.iter().map(|x| format!("{x:6.3}")).collect::<Vec<_>>().join(" "));
                }
            }
            let _ = (n, f);
        }
    }
    Ok(())
}
