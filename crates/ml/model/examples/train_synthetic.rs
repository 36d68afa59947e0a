//! Trains the world model on synthetic blob episodes and prints each epoch's losses and time:
//! a demo, and a way to size an epoch on a machine.
//!
//! ```text
//! cargo run --release -p wmwatch-model --example train_synthetic -- \
//!     [--preset tiny|push-t] [--episodes N] [--steps S] [--epochs E] [--samples N] [--val-samples N] [--batch B] [--lr LR]
//!     [--double-every E] [--max-horizon K] [--patch P] [--log-sigma-min L] [--clip C (0: none)]
//! ```

#![allow(clippy::unwrap_used)] // an example: a failed unwrap stops a run nobody serves

use std::time::Instant;

use wmwatch_latents::EncoderIdentity;
use wmwatch_model::synthetic::blob_episode;
use wmwatch_model::{DataShape, EpisodeSource, TrainConfig, TrainData, TrainEvent, WorldModelConfig, train};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |name: &str| args.iter().position(|a| a == name).map(|i| args[i + 1].clone());
    let num = |name: &str, default: f64| arg(name).map(|v| v.parse::<f64>().expect("a number")).unwrap_or(default);
    let preset = arg("--preset").unwrap_or_else(|| "tiny".into());
    let model = match preset.as_str() {
        "push-t" => WorldModelConfig::default(),
        _ => WorldModelConfig {
            channels: 2,
            latent_height: 8,
            latent_width: 8,
            history: 3,
            d_model: 32,
            heads: 2,
            mlp_ratio: 2,
            ..Default::default()
        },
    };
    let model = WorldModelConfig {
        log_sigma_min: num("--log-sigma-min", model.log_sigma_min as f64) as f32,
        patch: num("--patch", model.patch as f64) as usize,
        ..model
    };
    let (episodes, steps) = (num("--episodes", 6.0) as u64, num("--steps", 40.0) as usize);
    let shape = DataShape::of_config(&model);
    let ep = |seed| Box::new(blob_episode(shape, steps, seed)) as Box<dyn EpisodeSource>;
    let data = TrainData {
        train: (0..episodes).map(ep).collect(),
        val: (1000..1000 + (episodes / 4).max(1)).map(ep).collect(),
        dataset: format!("synthetic-blob {episodes}x{steps}"),
        encoder: EncoderIdentity {
            name: "synthetic".into(),
            hash: "0".into(),
            input: [0, 0],
            latent: [shape.latent[0] as u32, shape.latent[1] as u32, shape.latent[2] as u32],
        },
    };
    let cfg = TrainConfig {
        model,
        batch_size: num("--batch", 16.0) as usize,
        lr: num("--lr", 3e-3),
        max_epochs: num("--epochs", 20.0) as u32,
        samples_per_epoch: arg("--samples").map(|v| v.parse().expect("a count")),
        val_samples: arg("--val-samples").map(|v| v.parse().expect("a count")),
        patience: 1000,
        curriculum: wmwatch_model::Curriculum {
            double_every: num("--double-every", 16.0) as u32,
            max_horizon: num("--max-horizon", 32.0) as usize,
            ..Default::default()
        },
        grad_clip: arg("--clip").map(|v| v.parse().expect("a number")).filter(|&c: &f64| c > 0.0),
        ..Default::default()
    };
    println!("{preset}: {} parameters {:?}", cfg.model.param_count(), cfg.model.param_breakdown());
    let started = Instant::now();
    let mut batch_start = Instant::now();
    let out = train(cfg, &data, &mut |e| match e {
        TrainEvent::EpochStarted { .. } => batch_start = Instant::now(),
        TrainEvent::EpochFinished { record: r, .. } => println!(
            "epoch {:3} h {:2} samples {:6} {:7.2} s ({:6.1} samples/s)  train {:8.4} (z {:.6} nll {:7.3} kl {:6.3} s {:.5})  val {:8.4} (z {:.6})",
            r.epoch,
            r.horizon,
            r.samples,
            r.seconds,
            r.samples as f64 / batch_start.elapsed().as_secs_f64(),
            r.train.total,
            r.train.latent,
            r.train.nll,
            r.train.kl,
            r.train.proprio,
            r.val.total,
            r.val.latent
        ),
        _ => {}
    })
    .expect("training");
    println!("best epoch {:?}, {:.1} s in all", out.card.best_epoch, started.elapsed().as_secs_f64());
}
