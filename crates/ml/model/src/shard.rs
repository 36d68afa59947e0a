//! Scoring on several threads: a batch's robots cut into as many contiguous shards as there are
//! threads, each scored by [`score_batch`] on a thread of a pool made once. A robot's scores do
//! not depend on the other robots of its batch (see [`score_batch`]), so a sharded batch gives
//! the scores one thread gives, in the same order.

use crate::ensemble::Ensemble;
use crate::error::ModelError;
use crate::score::{ScoreState, StepInput, StepScores, score_batch};

/// Most scoring threads.
pub const MAX_SCORING_THREADS: usize = 64;

/// The threads a scorer scores on: one (the caller's) or a pool of its own.
#[derive(Debug)]
pub struct ScoringThreads {
    pool: Option<rayon::ThreadPool>,
    threads: usize,
}

impl ScoringThreads {
    /// `threads` scoring threads (1 to [`MAX_SCORING_THREADS`]); 1 scores on the caller's
    /// thread and makes no pool.
    pub fn new(threads: usize) -> Result<Self, ModelError> {
        if !(1..=MAX_SCORING_THREADS).contains(&threads) {
            return Err(ModelError::Threads(format!("{threads} is out of range 1..={MAX_SCORING_THREADS}")));
        }
        let pool = if threads > 1 {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(|i| format!("wm-score-{i}"))
                    .build()
                    .map_err(|e| ModelError::Threads(e.to_string()))?,
            )
        } else {
            None
        };
        Ok(Self { pool, threads })
    }

    /// The thread count.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// [`score_batch`] with the robots shared out over the threads, the scores in input order.
    pub fn score(
        &self,
        model: &Ensemble,
        states: &mut [&mut ScoreState],
        inputs: &[StepInput<'_>],
    ) -> Result<Vec<StepScores>, ModelError> {
        let Some(pool) = self.pool.as_ref().filter(|_| states.len() > 1 && states.len() == inputs.len()) else {
            return score_batch(model, states, inputs);
        };
        let shard = states.len().div_ceil(self.threads);
        let mut results: Vec<Option<Result<Vec<StepScores>, ModelError>>> =
            (0..states.len().div_ceil(shard)).map(|_| None).collect();
        pool.scope(|s| {
            for ((st, inp), out) in states.chunks_mut(shard).zip(inputs.chunks(shard)).zip(results.iter_mut()) {
                s.spawn(move |_| *out = Some(score_batch(model, st, inp)));
            }
        });
        let mut scores = Vec::with_capacity(inputs.len());
        for r in results {
            scores.extend(r.expect("every shard ran")?);
        }
        Ok(scores)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Device;

    use super::*;
    use crate::net::tests::tiny;
    use crate::{DataShape, EpisodeSource, WorldModel};

    #[test]
    fn sharded_scores_equal_one_thread_in_order() {
        // 7 robots over 1, 2 and 3 threads (shards of 7, 4 + 3, 3 + 3 + 1): the same scores,
        // bit for bit, in the same order, over several steps (the windows fill).
        let c = tiny();
        let model =
            Ensemble::new((0..2).map(|s| WorldModel::new(c.clone(), s, &Device::Cpu).unwrap()).collect()).unwrap();
        let shape = DataShape::of_config(&c);
        let eps: Vec<_> = (0..7).map(|s| crate::synthetic::blob_episode(shape, 6, s)).collect();
        let ids: Vec<String> = (0..7).map(|i| format!("r{i}")).collect();
        let run = |threads: usize| {
            let pool = ScoringThreads::new(threads).unwrap();
            assert_eq!(pool.threads(), threads);
            let mut states: Vec<ScoreState> = (0..7).map(|_| ScoreState::new()).collect();
            let mut all = Vec::new();
            for t in 0..6 {
                let inputs: Vec<StepInput<'_>> = eps
                    .iter()
                    .zip(&ids)
                    .map(|(e, id)| StepInput {
                        episode_id: id,
                        step: t as u64,
                        latents: e.latents(t),
                        state: e.state(t),
                        action: e.action(t),
                    })
                    .collect();
                let mut refs: Vec<&mut ScoreState> = states.iter_mut().collect();
                all.extend(pool.score(&model, &mut refs, &inputs).unwrap());
            }
            all
        };
        let one = run(1);
        assert_eq!(one.len(), 42);
        // Robots differ, so a reordering would show.
        assert_ne!(one[35].uncertainty, one[36].uncertainty);
        assert_eq!(run(2), one);
        assert_eq!(run(3), one);
    }

    #[test]
    fn thread_counts_out_of_range_are_refused() {
        assert!(ScoringThreads::new(0).is_err());
        assert!(ScoringThreads::new(MAX_SCORING_THREADS + 1).is_err());
    }
}
