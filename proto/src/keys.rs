//! Zenoh key expressions and iceoryx2 service names, built in one place.
//!
//! Layout: `wmwatch/<fleet>/<robot>/<leaf>` for per-robot data (`frames`, `status`, `score`,
//! `alarm`, `latents`), and `wmwatch/<fleet>/<robot>/alive/<service>` for liveliness tokens. Ids are
//! validated ([`crate::ids`]), so every string built here is a valid key expression.

use crate::ids::{FleetId, RobotId};

/// Root segment of every key.
pub const ROOT: &str = "wmwatch";

/// The processes of the pipeline, as they name themselves in liveliness tokens.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum ServiceKind {
    /// Camera ingest.
    Ingest,
    /// Image tokenizer.
    Tokenizer,
    /// World-model scorer.
    Scorer,
    /// Conformal alerter.
    Alerter,
    /// Alarm clip recorder.
    Recorder,
}

impl ServiceKind {
    /// The key segment.
    pub fn as_str(self) -> &'static str {
        match self {
            ServiceKind::Ingest => "ingest",
            ServiceKind::Tokenizer => "tokenizer",
            ServiceKind::Scorer => "scorer",
            ServiceKind::Alerter => "alerter",
            ServiceKind::Recorder => "recorder",
        }
    }
}

/// Per-robot data streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Leaf {
    /// [`crate::messages::Frame`] messages.
    Frames,
    /// [`crate::messages::StreamStatus`] messages.
    Status,
    /// Score samples.
    Score,
    /// Alarms.
    Alarm,
    /// [`crate::messages::LatentSample`] messages (latents for a scorer on another host).
    Latents,
}

impl Leaf {
    /// The key segment.
    pub fn as_str(self) -> &'static str {
        match self {
            Leaf::Frames => "frames",
            Leaf::Status => "status",
            Leaf::Score => "score",
            Leaf::Alarm => "alarm",
            Leaf::Latents => "latents",
        }
    }
}

/// `wmwatch/<fleet>/<robot>/<leaf>`.
pub fn robot_key(fleet: &FleetId, robot: &RobotId, leaf: Leaf) -> String {
    format!("{ROOT}/{fleet}/{robot}/{}", leaf.as_str())
}

/// `wmwatch/<fleet>/*/<leaf>`: the leaf for every robot of a fleet.
pub fn fleet_key(fleet: &FleetId, leaf: Leaf) -> String {
    format!("{ROOT}/{fleet}/*/{}", leaf.as_str())
}

/// `wmwatch/<fleet>/<robot>/alive/<service>`: a liveliness token.
pub fn liveliness_key(fleet: &FleetId, robot: &RobotId, service: ServiceKind) -> String {
    format!("{ROOT}/{fleet}/{robot}/alive/{}", service.as_str())
}

/// `wmwatch/<fleet>/*/alive/**`: every liveliness token of a fleet.
pub fn fleet_liveliness(fleet: &FleetId) -> String {
    format!("{ROOT}/{fleet}/*/alive/**")
}

/// `wmwatch/<fleet>/<robot>/alive/*`: every liveliness token of one robot.
pub fn robot_liveliness(fleet: &FleetId, robot: &RobotId) -> String {
    format!("{ROOT}/{fleet}/{robot}/alive/*")
}

/// `wmwatch/<fleet>/*/alive/<service>`: one service's liveliness token for every robot of a fleet.
pub fn fleet_service_liveliness(fleet: &FleetId, service: ServiceKind) -> String {
    format!("{ROOT}/{fleet}/*/alive/{}", service.as_str())
}

/// `wmwatch/<fleet>/<service>/alive/<service>`: a service's readiness, its own liveliness token
/// (its name where a robot's would be), declared by every stage once its endpoints are open
/// (`wmwatch_runtime::ready`). The alerter's stands for the alerter, which serves the whole
/// fleet, not one robot.
pub fn service_liveliness_key(fleet: &FleetId, service: ServiceKind) -> String {
    format!("{ROOT}/{fleet}/{0}/alive/{0}", service.as_str())
}

/// `wmwatch/<fleet>/**`: every key of a fleet.
pub fn fleet_tree(fleet: &FleetId) -> String {
    format!("{ROOT}/{fleet}/**")
}

/// Robot id from a key built by [`robot_key`] or [`liveliness_key`], if it is one.
pub fn robot_of(key: &str) -> Option<RobotId> {
    let mut parts = key.split('/');
    (parts.next()? == ROOT).then_some(())?;
    parts.next()?;
    parts.next()?.parse().ok()
}

/// `wmwatch/<fleet>/alarms/history`: the alerter's queryable for alarm history (selector
/// parameters `since_seq=N`, `since_ns=T`, `robot=R`).
pub fn alarm_history_key(fleet: &FleetId) -> String {
    format!("{ROOT}/{fleet}/alarms/history")
}

/// `wmwatch/<fleet>/<robot>/clip/<seq>`: the clip cut for alarm `seq` of the alerter's journal,
/// served by the recorder of the robot's host.
pub fn clip_key(fleet: &FleetId, robot: &RobotId, seq: u64) -> String {
    format!("{ROOT}/{fleet}/{robot}/clip/{seq}")
}

/// `wmwatch/<fleet>/<robot>/clip/*`: every clip of one robot (a recorder's queryable).
pub fn robot_clips(fleet: &FleetId, robot: &RobotId) -> String {
    format!("{ROOT}/{fleet}/{robot}/clip/*")
}

/// `wmwatch/<fleet>/*/clip/*`: every clip of a fleet.
pub fn fleet_clips(fleet: &FleetId) -> String {
    format!("{ROOT}/{fleet}/*/clip/*")
}

/// The robot and alarm sequence number of a key built by [`clip_key`], if it is one.
pub fn clip_of(key: &str) -> Option<(RobotId, u64)> {
    let mut parts = key.split('/');
    (parts.next()? == ROOT).then_some(())?;
    parts.next()?;
    let robot = parts.next()?.parse().ok()?;
    (parts.next()? == "clip").then_some(())?;
    let seq = parts.next()?.parse().ok()?;
    parts.next().is_none().then_some((robot, seq))
}

/// iceoryx2 service carrying the fleet's frames (one publisher per robot stream).
pub fn shm_frames_service(fleet: &FleetId) -> String {
    format!("{ROOT}/{fleet}/frames")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_have_the_documented_shape() {
        let f: FleetId = "site-a".parse().unwrap();
        let r: RobotId = "wr1-07".parse().unwrap();
        assert_eq!(robot_key(&f, &r, Leaf::Alarm), "wmwatch/site-a/wr1-07/alarm");
        assert_eq!(fleet_key(&f, Leaf::Score), "wmwatch/site-a/*/score");
        assert_eq!(liveliness_key(&f, &r, ServiceKind::Ingest), "wmwatch/site-a/wr1-07/alive/ingest");
        assert_eq!(robot_of("wmwatch/site-a/wr1-07/alive/ingest"), Some(r.clone()));
        assert_eq!(robot_of("other/site-a/wr1-07"), None);
        assert_eq!(shm_frames_service(&f), "wmwatch/site-a/frames");
        assert_eq!(clip_key(&f, &r, 12), "wmwatch/site-a/wr1-07/clip/12");
        assert_eq!(clip_of("wmwatch/site-a/wr1-07/clip/12"), Some((r.clone(), 12)));
        assert_eq!(clip_of("wmwatch/site-a/wr1-07/clip/x"), None);
        assert_eq!(clip_of("wmwatch/site-a/wr1-07/clip/12/more"), None);
        assert_eq!(clip_of("wmwatch/site-a/wr1-07/alarm"), None);
        assert_eq!(robot_clips(&f, &r), "wmwatch/site-a/wr1-07/clip/*");
        assert_eq!(fleet_clips(&f), "wmwatch/site-a/*/clip/*");
    }

    #[test]
    fn wildcard_keys_have_the_documented_shape() {
        let f: FleetId = "site-a".parse().unwrap();
        let r: RobotId = "wr1-07".parse().unwrap();
        assert_eq!(robot_liveliness(&f, &r), "wmwatch/site-a/wr1-07/alive/*");
        assert_eq!(fleet_service_liveliness(&f, ServiceKind::Scorer), "wmwatch/site-a/*/alive/scorer");
        assert_eq!(fleet_liveliness(&f), "wmwatch/site-a/*/alive/**");
        assert_eq!(service_liveliness_key(&f, ServiceKind::Alerter), "wmwatch/site-a/alerter/alive/alerter");
        assert_eq!(fleet_tree(&f), "wmwatch/site-a/**");
    }

    #[test]
    fn a_service_token_is_a_liveliness_key_under_the_service_name() {
        let f: FleetId = "site-a".parse().unwrap();
        for s in [
            ServiceKind::Ingest,
            ServiceKind::Tokenizer,
            ServiceKind::Scorer,
            ServiceKind::Alerter,
            ServiceKind::Recorder,
        ] {
            let me: RobotId = s.as_str().parse().unwrap();
            assert_eq!(service_liveliness_key(&f, s), liveliness_key(&f, &me, s));
            assert_eq!(robot_of(&service_liveliness_key(&f, s)), Some(me));
        }
    }
}
