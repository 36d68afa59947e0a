//! What the diagnostic dumps share: a function of each episode of a list on two threads, and
//! the raw little-endian f32 file of the results.

use std::io::Write;
use std::path::Path;

/// `per_episode(i, id)` for every id of `ids` on two threads, in the order of `ids` (progress on
/// stderr every `every` episodes).
pub fn on_two_threads(
    ids: &[String],
    every: usize,
    per_episode: impl Fn(usize, &str) -> Vec<f32> + Sync,
) -> Vec<Vec<f32>> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let out = std::sync::Mutex::new(vec![Vec::new(); ids.len()]);
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(id) = ids.get(i) else { break };
                    let buf = per_episode(i, id);
                    out.lock().unwrap()[i] = buf;
                    if i.is_multiple_of(every) {
                        eprintln!("{i}/{}", ids.len());
                    }
                }
            });
        }
    });
    out.into_inner().unwrap()
}

/// Writes every buffer, one after the other, as raw little-endian f32.
pub fn write_f32s(path: &Path, bufs: &[Vec<f32>]) {
    let mut w = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    for v in bufs.iter().flatten() {
        w.write_all(&v.to_le_bytes()).unwrap();
    }
    w.flush().unwrap();
}
