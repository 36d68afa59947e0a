//! A synthetic source: moving patterns, for load tests and the WR1-shaped default stream.

use wmwatch_proto::shm::{FrameShape, FrameWriter};
use wmwatch_proto::{EpisodeId, RobotId};
use wmwatch_shm::frames::{FrameMeta, fill_uninit};

use super::{FrameSource, SourceError};

/// Moving patterns that cost about one memset per image row: horizontal grey bands that
/// scroll with time, a coloured square that moves across each view, smooth state and action.
/// Cheap on purpose, so that load tests measure the pipeline and not the generator.
#[derive(Debug)]
pub struct PatternSource {
    robot: RobotId,
    shape: FrameShape,
    episode_steps: u64,
    episode_index: u64,
    episode: EpisodeId,
    step: u64,
    t: u64,
    state: Vec<f32>,
    action: Vec<f32>,
    fps: f64,
}

impl PatternSource {
    /// Sets the native rate (default 10 fps).
    pub fn with_fps(mut self, fps: f64) -> Self {
        self.fps = fps;
        self
    }

    /// A generator for `robot` at `shape`; a new episode every `episode_steps` (0 = never).
    pub fn new(robot: &RobotId, shape: FrameShape, episode_steps: u64) -> Self {
        Self {
            robot: robot.clone(),
            shape,
            episode_steps,
            episode_index: 0,
            episode: episode_id(robot, 0),
            step: 0,
            t: 0,
            state: vec![0.0; shape.state_dim as usize],
            action: vec![0.0; shape.action_dim as usize],
            fps: 10.0,
        }
    }
}

fn episode_id(robot: &RobotId, index: u64) -> EpisodeId {
    // The robot part is cut, not the suffix: cutting the whole id gave a robot id of 40 or
    // more characters one episode id for every episode.
    EpisodeId::suffixed(robot.as_str(), &format!("-ep{index:06}"))
        .expect("robot ids are valid episode ids plus a suffix")
}

impl FrameSource for PatternSource {
    fn shape(&self) -> FrameShape {
        self.shape
    }

    fn native_fps(&self) -> f64 {
        self.fps
    }

    fn fill(&mut self, out: &mut FrameWriter<'_>) -> Result<Option<FrameMeta>, SourceError> {
        if self.episode_steps > 0 && self.step == self.episode_steps {
            self.episode_index += 1;
            self.episode = episode_id(&self.robot, self.episode_index);
            self.step = 0;
        }
        let (h, w) = (self.shape.height as usize, self.shape.width as usize);
        let row = w * 3;
        let t = self.t as usize;
        let side = (h.min(w) / 8).max(1);
        for v in 0..self.shape.views as usize {
            let view = out.view_mut(v);
            for (y, line) in view.chunks_exact_mut(row).enumerate() {
                fill_uninit(line, ((y + 2 * t + 37 * v) / 8 % 256) as u8);
            }
            // The square: walks along the diagonal, one pixel per frame.
            let (x0, y0) = ((t * 3 + v * 50) % (w - side + 1), (t + v * 30) % (h - side + 1));
            let color = [(200 + 5 * v) as u8, (40 * v % 256) as u8, 60];
            for y in y0..y0 + side {
                let line = &mut view[y * row + x0 * 3..y * row + (x0 + side) * 3];
                for px in line.chunks_exact_mut(3) {
                    wmwatch_proto::shm::write_bytes(px, &color);
                }
            }
        }
        let phase = self.t as f32 * 0.05;
        for (i, s) in self.state.iter_mut().enumerate() {
            *s = (phase + i as f32 * 0.3).sin();
        }
        for (i, a) in self.action.iter_mut().enumerate() {
            *a = (phase + i as f32 * 0.7).cos();
        }
        out.write_vectors(&self.state, &self.action);
        let meta = FrameMeta {
            episode: self.episode.clone(),
            step: self.step,
            capture_time_ns: wmwatch_runtime::unix_time_ns(),
        };
        self.step += 1;
        self.t += 1;
        Ok(Some(meta))
    }
}

#[cfg(test)]
mod tests {
    use std::mem::MaybeUninit;

    use wmwatch_proto::shm::{FrameHeader, FrameView};

    use super::*;

    #[test]
    fn a_long_robot_id_still_gives_each_episode_its_own_id() {
        let robot: RobotId = "r".repeat(wmwatch_proto::ids::MAX_ID_LEN).parse().unwrap();
        assert_ne!(episode_id(&robot, 1), episode_id(&robot, 2));
        assert!(episode_id(&robot, 2).as_str().ends_with("-ep000002"));
    }

    #[test]
    fn pattern_writes_every_byte_and_rolls_episodes() {
        let shape = FrameShape { views: 2, height: 24, width: 40, state_dim: 3, action_dim: 2 };
        let robot: RobotId = "r".parse().unwrap();
        let mut src = PatternSource::new(&robot, shape, 2);
        let mut episodes = vec![];
        for _ in 0..5 {
            // Poison the buffer: every byte must be overwritten by the source.
            let mut buf = vec![MaybeUninit::new(0xAAu8); shape.payload_len()];
            let meta = src.fill(&mut FrameWriter::new(shape, &mut buf)).unwrap().unwrap();
            // SAFETY: the buffer was initialised (poisoned) when it was made.
            let bytes: Vec<u8> = buf.iter().map(|b| unsafe { b.assume_init() }).collect();
            let header = FrameHeader::new(&robot, &meta.episode, 0, meta.step, shape);
            let view = FrameView::parse(&header, &bytes).unwrap();
            assert_eq!(view.state().len(), 3);
            assert!(!bytes.contains(&0xAA), "a poisoned byte was left unwritten");
            // The bottom-right pixel is outside the square: a grey band, all channels equal.
            let img = view.image(1);
            let px = &img[img.len() - 3..];
            assert!(px[0] == px[1] && px[1] == px[2], "{px:?}");
            episodes.push((meta.episode.to_string(), meta.step));
        }
        assert_eq!(
            episodes,
            vec![
                ("r-ep000000".into(), 0),
                ("r-ep000000".into(), 1),
                ("r-ep000001".into(), 0),
                ("r-ep000001".into(), 1),
                ("r-ep000002".into(), 0)
            ]
        );
    }
}
