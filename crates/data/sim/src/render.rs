//! Rasterising a Push-T scene into an RGB frame, as the one overhead camera sees it.
//!
//! The look follows common Push-T renderings: a light table, the goal T in light green, the block
//! T in steel blue and the agent as a darker blue disc on top. tiny-skia draws with
//! anti-aliasing; it is plain integer and float code, so a frame is the same bytes on every run
//! of one binary. Pixel `(col, row)` shows workspace point `((col + 0.5), (row + 0.5)) * 512 / size`.

use tiny_skia::{Color, FillRule, Paint, Path, PathBuilder, Pixmap, Transform};

use crate::geometry::{AGENT_RADIUS, GOAL_POSE, Placement, WORKSPACE_SIZE};

/// An sRGB colour.
pub type Rgb = [u8; 3];

/// The table.
pub const BACKGROUND: Rgb = [245, 245, 245];
/// The goal T (light green).
pub const GOAL_GREEN: Rgb = [144, 238, 144];
/// The block T, nominally (steel blue).
pub const BLOCK_BLUE: Rgb = [70, 130, 180];
/// The agent (a darker blue than the block).
pub const AGENT_BLUE: Rgb = [25, 50, 140];
/// The block under `recolor-orange` (dark orange).
pub const FAULT_ORANGE: Rgb = [255, 140, 0];
/// The block under `recolor-green` (forest green, unlike the goal's light green).
pub const FAULT_GREEN: Rgb = [34, 139, 34];

/// Smallest and largest accepted frame side, in pixels.
pub const MIN_IMAGE_SIZE: u32 = 16;
/// See [`MIN_IMAGE_SIZE`].
pub const MAX_IMAGE_SIZE: u32 = 512;

/// What one frame shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scene {
    /// The agent's centre, in workspace units.
    pub agent: [f32; 2],
    /// The block's pose `(x, y, angle)`.
    pub t_pose: [f32; 3],
    /// The block's colour.
    pub block_color: Rgb,
}

/// A frame side outside [`MIN_IMAGE_SIZE`]`..=`[`MAX_IMAGE_SIZE`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("image size {size} px is outside {MIN_IMAGE_SIZE}..={MAX_IMAGE_SIZE}")]
pub struct ImageSizeError {
    /// The size asked for.
    pub size: u32,
}

/// Draws scenes of one size; keeps its RGBA scratch canvas between frames.
pub struct Renderer {
    size: u32,
    canvas: Pixmap,
    goal: Path,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer").field("size", &self.size).finish_non_exhaustive()
    }
}

impl Renderer {
    /// A renderer of `size` x `size` frames.
    pub fn new(size: u32) -> Result<Self, ImageSizeError> {
        if !(MIN_IMAGE_SIZE..=MAX_IMAGE_SIZE).contains(&size) {
            return Err(ImageSizeError { size });
        }
        let canvas = Pixmap::new(size, size).ok_or(ImageSizeError { size })?;
        Ok(Self { size, canvas, goal: t_path(GOAL_POSE) })
    }

    /// The frame side in pixels.
    pub fn size(&self) -> u32 {
        self.size
    }

    /// Bytes in one frame: `size * size * 3`.
    pub fn frame_len(&self) -> usize {
        frame_len(self.size)
    }

    /// Draw `scene` into `out`, row-major RGB (HWC), overwriting every byte.
    ///
    /// # Panics
    /// If `out.len()` is not [`Renderer::frame_len`].
    pub fn render(&mut self, scene: &Scene, out: &mut [u8]) {
        assert_eq!(out.len(), self.frame_len(), "frame buffer must be size * size * 3 bytes");
        let s = self.size as f32 / WORKSPACE_SIZE;
        let transform = Transform::from_scale(s, s);
        self.canvas.fill(color(BACKGROUND));
        let mut paint = Paint { anti_alias: true, ..Paint::default() };
        paint.set_color(color(GOAL_GREEN));
        self.canvas.fill_path(&self.goal, &paint, FillRule::Winding, transform, None);
        paint.set_color(color(scene.block_color));
        self.canvas.fill_path(&t_path(scene.t_pose), &paint, FillRule::Winding, transform, None);
        if let Some(disc) = PathBuilder::from_circle(scene.agent[0], scene.agent[1], AGENT_RADIUS) {
            paint.set_color(color(AGENT_BLUE));
            self.canvas.fill_path(&disc, &paint, FillRule::Winding, transform, None);
        }
        // Everything drawn is opaque over an opaque table, so premultiplied RGBA is plain RGBA.
        for (px, o) in self.canvas.data().chunks_exact(4).zip(out.chunks_exact_mut(3)) {
            o.copy_from_slice(&px[..3]);
        }
    }
}

/// Bytes in one `size` x `size` RGB frame.
pub fn frame_len(size: u32) -> usize {
    size as usize * size as usize * 3
}

fn color(c: Rgb) -> Color {
    Color::from_rgba8(c[0], c[1], c[2], 255)
}

/// The T outline at `pose` as a closed path in workspace units.
fn t_path(pose: [f32; 3]) -> Path {
    let outline = Placement::new(pose).outline();
    let mut pb = PathBuilder::new();
    pb.move_to(outline[0].x, outline[0].y);
    for p in &outline[1..] {
        pb.line_to(p.x, p.y);
    }
    pb.close();
    // Eight finite points always make a path.
    pb.finish().expect("a T outline is a valid path")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(frame: &[u8], size: u32, x: f32, y: f32) -> Rgb {
        let s = size as f32 / WORKSPACE_SIZE;
        let (c, r) = ((x * s) as usize, (y * s) as usize);
        let i = (r * size as usize + c) * 3;
        [frame[i], frame[i + 1], frame[i + 2]]
    }

    #[test]
    fn every_byte_is_written_and_colours_land_where_the_shapes_are() {
        let mut r = Renderer::new(128).unwrap();
        let scene = Scene { agent: [60.0, 60.0], t_pose: [400.0, 380.0, 0.0], block_color: BLOCK_BLUE };
        let mut a = vec![0xAB; r.frame_len()];
        let mut b = vec![0x13; r.frame_len()];
        r.render(&scene, &mut a);
        r.render(&scene, &mut b);
        assert_eq!(a, b, "a poisoned buffer must be fully overwritten");
        assert_eq!(pixel(&a, 128, 60.0, 60.0), AGENT_BLUE);
        assert_eq!(pixel(&a, 128, 400.0, 395.0), BLOCK_BLUE); // in the bar
        assert_eq!(pixel(&a, 128, 400.0, 470.0), BLOCK_BLUE); // in the stem
        assert_eq!(pixel(&a, 128, 256.0, 270.0), GOAL_GREEN); // goal origin is the bar's edge
        assert_eq!(pixel(&a, 128, 20.0, 500.0), BACKGROUND);
    }

    #[test]
    fn sizes_outside_the_range_are_refused() {
        assert_eq!(Renderer::new(8).unwrap_err(), ImageSizeError { size: 8 });
        assert!(Renderer::new(513).is_err());
        for size in [16, 96, 128, 512] {
            let mut r = Renderer::new(size).unwrap();
            let mut f = vec![0; r.frame_len()];
            r.render(&Scene { agent: [256.0, 256.0], t_pose: [100.0, 100.0, 1.0], block_color: FAULT_GREEN }, &mut f);
        }
    }
}
