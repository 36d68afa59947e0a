//! Property tests of [`RobotKey`], the per-sample paths' integer form of a robot id: every valid
//! id survives id -> shared-memory slot -> key -> id unchanged, two ids have equal keys only if
//! they are equal, and keys order as their ids do (so a batch sorted by key is the batch sorted
//! by name).

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use proptest::prelude::*;
use wmwatch_proto::shm::ShmId;
use wmwatch_proto::{RobotId, RobotKey};

fn id_string() -> impl Strategy<Value = String> {
    "[A-Za-z0-9_][A-Za-z0-9_.-]{0,47}"
}

proptest! {
    #[test]
    fn a_robot_id_round_trips_through_its_slot_and_key(s in id_string()) {
        let id = RobotId::new(s.as_str()).unwrap();
        let key = ShmId::new(id.as_str()).robot_key().unwrap();
        prop_assert_eq!(key, RobotKey::new(&id));
        prop_assert_eq!(key.to_string(), s);
        prop_assert_eq!(key.to_robot_id(), id);
    }

    #[test]
    fn keys_are_equal_and_ordered_as_their_ids(a in id_string(), b in id_string()) {
        let (ia, ib) = (RobotId::new(a.as_str()).unwrap(), RobotId::new(b.as_str()).unwrap());
        let (ka, kb) = (RobotKey::new(&ia), RobotKey::new(&ib));
        prop_assert_eq!(ka == kb, a == b);
        prop_assert_eq!(ka.cmp(&kb), a.cmp(&b));
    }

    #[test]
    fn an_id_and_its_extension_have_different_keys(a in id_string(), tail in "[A-Za-z0-9_.-]{1,47}") {
        let long: String = (a.clone() + &tail).chars().take(48).collect();
        prop_assume!(long != a);
        let (ka, kl) = (RobotKey::new(&a.parse().unwrap()), RobotKey::new(&long.parse().unwrap()));
        prop_assert!(ka != kl && ka < kl);
    }
}
