//! The technician's side of the recorder: a clip asked for over Zenoh
//! ([`keys::clip_key`]), waiting while the recorder still records it, and saved atomically.
//! `wmwatch alarms --clips DIR` saves each alarm's clip through these.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use wmwatch_proto::keys;
use wmwatch_proto::{FleetId, RobotId};

/// How a clip query ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fetched {
    /// The clip's bytes.
    Clip(Vec<u8>),
    /// A recorder answered that it has none for this alarm (its words).
    Refused(String),
    /// Nobody answered (no recorder for the robot, or this identity may not ask).
    NoAnswer,
}

/// Asks for the clip of `robot`'s alarm `seq` until it comes, a recorder refuses it for good,
/// or `wait` has passed; while a recorder answers that it is still recording the clip, asks
/// again every second.
pub async fn fetch_clip(
    session: &zenoh::Session,
    fleet: &FleetId,
    robot: &RobotId,
    seq: u64,
    wait: Duration,
) -> anyhow::Result<Fetched> {
    let key = keys::clip_key(fleet, robot, seq);
    let deadline = tokio::time::Instant::now() + wait;
    loop {
        // This round's answer only: a round that nobody answers (a busy recorder) after one
        // that said "being recorded" is asked again, not taken as a refusal.
        let mut last = Fetched::NoAnswer;
        let replies = session
            .get(key.as_str())
            .timeout(Duration::from_secs(5))
            .await
            .map_err(anyhow::Error::from_boxed)
            .with_context(|| format!("clip query {key}"))?;
        let mut recording = false;
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => return Ok(Fetched::Clip(sample.payload().to_bytes().to_vec())),
                Err(e) => {
                    let text = e.payload().try_to_string().map(|s| s.to_string()).unwrap_or_default();
                    recording |= text.contains(crate::BEING_RECORDED);
                    last = Fetched::Refused(text);
                }
            }
        }
        let again = recording || last == Fetched::NoAnswer;
        if !again || tokio::time::Instant::now() + Duration::from_secs(1) > deadline {
            return Ok(last);
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

/// Writes `bytes` as `<dir>/<robot>/<seq>.mcap` atomically ([`wmwatch_clip::write_file`]);
/// returns the path.
pub fn save_clip(dir: &Path, robot: &RobotId, seq: u64, bytes: &[u8]) -> anyhow::Result<PathBuf> {
    let folder = dir.join(robot.as_str());
    std::fs::create_dir_all(&folder).with_context(|| format!("clip folder {}", folder.display()))?;
    let path = folder.join(format!("{seq}.mcap"));
    wmwatch_clip::write_file(&path, bytes)?;
    Ok(path)
}
