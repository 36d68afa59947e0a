//! The Random baseline: a uniform [0, 1) score per step, which no failure moves.

use wmwatch_conformal::SplitMix64;

use crate::ScoreFile;

/// The Random baseline's score name.
pub const RANDOM: &str = "random";

/// Adds the Random baseline to every episode of `file`: as many steps as its longest series,
/// seeded per episode from `seed` and the episode's position in the file.
pub fn add_random(file: &mut ScoreFile, seed: u64) {
    for (k, e) in file.episodes.iter_mut().enumerate() {
        let n = e.scores.values().map(Vec::len).max().unwrap_or(0);
        // Streams 2^32 draws apart: splitmix64 seeds that differ by a multiple of its increment
        // would give shifted copies of one sequence.
        let mut rng = SplitMix64::new(seed.wrapping_add((k as u64) << 32));
        e.scores.insert(RANDOM.into(), (0..n).map(|_| Some(rng.next_f64())).collect());
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use wmwatch_dataset::Label;

    use super::*;
    use crate::EpisodeScores;

    #[test]
    fn one_draw_per_step_of_the_longest_series() {
        let episode = |steps: usize| EpisodeScores {
            id: format!("e{steps}"),
            split: None,
            label: Label::Nominal,
            fault_mode: "nominal".into(),
            fault_onset_step: None,
            fps: 10.0,
            scores: BTreeMap::from([("a".to_string(), vec![None; steps]), ("b".to_string(), vec![Some(1.0); 2])]),
        };
        let mut file = ScoreFile {
            model: String::new(),
            model_hash: String::new(),
            dataset: String::new(),
            episodes: vec![episode(3), episode(1)],
        };
        add_random(&mut file, 7);
        let r0 = &file.episodes[0].scores[RANDOM];
        let r1 = &file.episodes[1].scores[RANDOM];
        assert_eq!((r0.len(), r1.len()), (3, 2));
        // Episode 0 draws from seed 7 itself, episode 1 from 7 + 2^32.
        let mut rng = SplitMix64::new(7);
        assert_eq!(r0[0], Some(rng.next_f64()));
        let mut rng = SplitMix64::new(7 + (1 << 32));
        assert_eq!(r1[0], Some(rng.next_f64()));
        assert!(r0.iter().chain(r1).all(|v| v.is_some_and(|x| (0.0..1.0).contains(&x))));
    }
}
