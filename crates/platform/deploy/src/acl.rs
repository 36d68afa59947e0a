//! The routers' access control: deny by default, each client's rights by its certificate's
//! common name, key expressions from [`wmwatch_proto::keys`].
//!
//! Zenoh checks egress messages against the receiving subject, so each right that delivers
//! something to a role is an egress rule of that role: the samples it subscribes to, the
//! replies to its queries, and, for a role that publishes, the subscriber declarations of its
//! keys (without them a client's publisher learns of no subscriber and sends nothing after its
//! first sample).

use serde_json::{Value, json};
use wmwatch_proto::FleetId;
use wmwatch_proto::keys::{self, Leaf, ServiceKind};

use crate::plan::{Client, Role};

/// The central router's certificate common name (a site router's access control names it).
pub const CENTRAL_ROUTER_CN: &str = "wmwatch-router";

/// A message kind of Zenoh's access control.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Message {
    /// A sample.
    Put,
    /// A deletion.
    Delete,
    /// A subscriber's declaration.
    DeclareSubscriber,
    /// A query.
    Query,
    /// A reply to a query.
    Reply,
    /// A queryable's declaration.
    DeclareQueryable,
    /// A liveliness token.
    LivelinessToken,
    /// A liveliness subscriber's declaration.
    DeclareLivelinessSubscriber,
    /// A liveliness query.
    LivelinessQuery,
}

impl Message {
    /// Every message kind.
    pub const ALL: [Message; 9] = [
        Message::Put,
        Message::Delete,
        Message::DeclareSubscriber,
        Message::Query,
        Message::Reply,
        Message::DeclareQueryable,
        Message::LivelinessToken,
        Message::DeclareLivelinessSubscriber,
        Message::LivelinessQuery,
    ];

    /// Its name in a Zenoh config.
    pub fn as_str(self) -> &'static str {
        match self {
            Message::Put => "put",
            Message::Delete => "delete",
            Message::DeclareSubscriber => "declare_subscriber",
            Message::Query => "query",
            Message::Reply => "reply",
            Message::DeclareQueryable => "declare_queryable",
            Message::LivelinessToken => "liveliness_token",
            Message::DeclareLivelinessSubscriber => "declare_liveliness_subscriber",
            Message::LivelinessQuery => "liveliness_query",
        }
    }
}

/// Which way a message goes, seen from the router.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Flow {
    /// From the subject to the router.
    Ingress,
    /// From the router to the subject.
    Egress,
}

impl Flow {
    /// Its name in a Zenoh config.
    pub fn as_str(self) -> &'static str {
        match self {
            Flow::Ingress => "ingress",
            Flow::Egress => "egress",
        }
    }
}

/// One allowing rule: message kinds, flow, key expressions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rule {
    /// The message kinds it allows.
    pub messages: &'static [Message],
    /// Which way.
    pub flow: Flow,
    /// On which keys.
    pub key_exprs: Vec<String>,
}

impl Rule {
    fn new(messages: &'static [Message], flow: Flow, key_exprs: Vec<String>) -> Rule {
        Rule { messages, flow, key_exprs }
    }
}

/// The data leaves a robot host publishes for its robots.
const ROBOT_LEAVES: [Leaf; 4] = [Leaf::Frames, Leaf::Status, Leaf::Latents, Leaf::Score];

/// The rules of one client of `fleet`, by its role.
pub fn rights(fleet: &FleetId, client: &Client) -> Vec<Rule> {
    use Flow::{Egress, Ingress};
    use Message::*;
    let history = keys::alarm_history_key(fleet);
    let every = |leaf| vec![keys::fleet_key(fleet, leaf)];
    let scorer_tokens = || vec![keys::fleet_service_liveliness(fleet, ServiceKind::Scorer)];
    match client.role {
        Role::Robots => {
            let data =
                client.robots.iter().flat_map(|r| ROBOT_LEAVES.map(|leaf| keys::robot_key(fleet, r, leaf))).collect();
            let alive = client.robots.iter().map(|r| keys::robot_liveliness(fleet, r)).collect();
            // Subscribers declare the fleet's pattern (`<fleet>/*/score`): the declaration must
            // be allowed to reach the robot as that pattern, not only its own keys.
            let patterns = ROBOT_LEAVES.map(|leaf| keys::fleet_key(fleet, leaf)).to_vec();
            // The recorder: its own robots' scores and alarms in, their clips served out.
            let heard: Vec<String> = client
                .robots
                .iter()
                .flat_map(|r| [Leaf::Score, Leaf::Alarm].map(|leaf| keys::robot_key(fleet, r, leaf)))
                .collect();
            let clips: Vec<String> = client.robots.iter().map(|r| keys::robot_clips(fleet, r)).collect();
            vec![
                Rule::new(&[Put], Ingress, data),
                Rule::new(&[DeclareSubscriber], Egress, patterns),
                Rule::new(&[LivelinessToken], Ingress, alive),
                Rule::new(&[DeclareSubscriber], Ingress, heard.clone()),
                Rule::new(&[Put], Egress, heard),
                Rule::new(&[DeclareQueryable, Reply], Ingress, clips.clone()),
                Rule::new(&[Query], Egress, clips),
            ]
        }
        Role::Scorer => vec![
            Rule::new(&[DeclareSubscriber], Ingress, every(Leaf::Latents)),
            Rule::new(&[Put], Egress, every(Leaf::Latents)),
            Rule::new(&[Put], Ingress, every(Leaf::Score)),
            Rule::new(&[DeclareSubscriber], Egress, every(Leaf::Score)),
            Rule::new(&[LivelinessToken], Ingress, scorer_tokens()),
        ],
        Role::Alerter => vec![
            Rule::new(&[DeclareSubscriber], Ingress, every(Leaf::Score)),
            Rule::new(&[Put], Egress, every(Leaf::Score)),
            Rule::new(&[Put], Ingress, every(Leaf::Alarm)),
            Rule::new(&[DeclareSubscriber], Egress, every(Leaf::Alarm)),
            Rule::new(&[DeclareQueryable, Reply], Ingress, vec![history.clone()]),
            Rule::new(&[Query], Egress, vec![history]),
            Rule::new(&[LivelinessToken], Ingress, vec![keys::service_liveliness_key(fleet, ServiceKind::Alerter)]),
            // Its stale alarms: a robot whose scorer's token goes.
            Rule::new(&[DeclareLivelinessSubscriber], Ingress, scorer_tokens()),
            Rule::new(&[LivelinessToken], Egress, scorer_tokens()),
        ],
        Role::Technician => vec![
            // The alarms, each robot stream's status (rate, drops, lag of its camera) and the
            // scores (the live view plots them against their thresholds).
            Rule::new(
                &[DeclareSubscriber],
                Ingress,
                [every(Leaf::Alarm), every(Leaf::Status), every(Leaf::Score)].concat(),
            ),
            Rule::new(&[Put], Egress, [every(Leaf::Alarm), every(Leaf::Status), every(Leaf::Score)].concat()),
            Rule::new(&[Query], Ingress, vec![history.clone()]),
            Rule::new(&[Reply, DeclareQueryable], Egress, vec![history]),
            Rule::new(&[DeclareLivelinessSubscriber, LivelinessQuery], Ingress, vec![keys::fleet_liveliness(fleet)]),
            Rule::new(&[LivelinessToken], Egress, vec![keys::fleet_liveliness(fleet)]),
            // Alarm clips, from the recorders of the robot hosts.
            Rule::new(&[Query], Ingress, vec![keys::fleet_clips(fleet)]),
            Rule::new(&[Reply, DeclareQueryable], Egress, vec![keys::fleet_clips(fleet)]),
        ],
        Role::Guest => Vec::new(),
    }
}

/// The rules of a router trusted with everything of `fleet`, both ways (the other end of a
/// router link).
pub fn trusted_router(fleet: &FleetId) -> Vec<Rule> {
    vec![
        Rule::new(&Message::ALL, Flow::Ingress, vec![keys::fleet_tree(fleet)]),
        Rule::new(&Message::ALL, Flow::Egress, vec![keys::fleet_tree(fleet)]),
    ]
}

/// A router's `access_control` section: deny by default, each subject's rules by its
/// certificate's common name (a subject without rules is left out: denied everything).
pub fn access_control(subjects: &[(String, Vec<Rule>)]) -> Value {
    let (mut rules, mut subject_ids, mut policies) = (Vec::new(), Vec::new(), Vec::new());
    for (cn, subject_rules) in subjects {
        if subject_rules.is_empty() {
            continue;
        }
        let subject = format!("subject-{cn}");
        subject_ids.push(json!({ "id": subject, "cert_common_names": [cn], "link_protocols": ["tls"] }));
        let mut ids = Vec::new();
        for (i, rule) in subject_rules.iter().enumerate() {
            let id = format!("{cn}-{i}");
            let messages: Vec<&str> = rule.messages.iter().map(|m| m.as_str()).collect();
            rules.push(json!({
                "id": id, "messages": messages, "flows": [rule.flow.as_str()], "permission": "allow",
                "key_exprs": rule.key_exprs,
            }));
            ids.push(id);
        }
        policies.push(json!({ "id": format!("policy-{cn}"), "rules": ids, "subjects": [subject] }));
    }
    json!({
        "enabled": true, "default_permission": "deny", "rules": rules, "subjects": subject_ids, "policies": policies,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fleet() -> FleetId {
        "site-a".parse().unwrap()
    }

    fn keys_of(rules: &[Rule], messages: &[Message], flow: Flow) -> Vec<String> {
        rules.iter().filter(|r| r.messages == messages && r.flow == flow).flat_map(|r| r.key_exprs.clone()).collect()
    }

    #[test]
    fn a_robot_host_publishes_its_own_robots_only() {
        let c = Client::parse_robot_host("host-a=wr1-01,wr1-02").unwrap();
        let rules = rights(&fleet(), &c);
        let puts = keys_of(&rules, &[Message::Put], Flow::Ingress);
        assert_eq!(puts.len(), 8);
        assert!(puts.contains(&"wmwatch/site-a/wr1-01/frames".to_string()));
        assert!(puts.contains(&"wmwatch/site-a/wr1-02/score".to_string()));
        assert!(puts.iter().all(|k| k.contains("/wr1-01/") || k.contains("/wr1-02/")), "{puts:?}");
        assert_eq!(
            keys_of(&rules, &[Message::LivelinessToken], Flow::Ingress),
            ["wmwatch/site-a/wr1-01/alive/*", "wmwatch/site-a/wr1-02/alive/*"]
        );
        assert_eq!(
            keys_of(&rules, &[Message::DeclareSubscriber], Flow::Egress),
            [
                "wmwatch/site-a/*/frames",
                "wmwatch/site-a/*/status",
                "wmwatch/site-a/*/latents",
                "wmwatch/site-a/*/score"
            ]
        );
    }

    #[test]
    fn the_alerter_serves_the_history_and_hears_scorer_tokens() {
        let c = Client::parse_named(Role::Alerter, "hq").unwrap();
        let rules = rights(&fleet(), &c);
        assert_eq!(
            keys_of(&rules, &[Message::DeclareQueryable, Message::Reply], Flow::Ingress),
            ["wmwatch/site-a/alarms/history"]
        );
        assert_eq!(
            keys_of(&rules, &[Message::LivelinessToken], Flow::Ingress),
            ["wmwatch/site-a/alerter/alive/alerter"]
        );
        assert_eq!(keys_of(&rules, &[Message::LivelinessToken], Flow::Egress), ["wmwatch/site-a/*/alive/scorer"]);
        // It publishes no score and takes no latents.
        assert!(keys_of(&rules, &[Message::Put], Flow::Ingress).iter().all(|k| k.ends_with("/alarm")));
    }

    #[test]
    fn a_technician_follows_alarms_and_stream_status_and_publishes_nothing() {
        use Flow::{Egress, Ingress};
        use Message::{DeclareSubscriber, Put};
        let c = Client::parse_named(Role::Technician, "alice").unwrap();
        let rules = rights(&fleet(), &c);
        let follows = ["wmwatch/site-a/*/alarm", "wmwatch/site-a/*/status", "wmwatch/site-a/*/score"];
        assert_eq!(keys_of(&rules, &[DeclareSubscriber], Ingress), follows);
        assert_eq!(keys_of(&rules, &[Put], Egress), follows);
        assert!(keys_of(&rules, &[Put], Ingress).is_empty());
        // The status publishers (robot hosts) hear of its subscriber.
        let robots = rights(&fleet(), &Client::parse_robot_host("h=wr1-01").unwrap());
        assert!(keys_of(&robots, &[DeclareSubscriber], Egress).contains(&follows[1].to_string()));
    }

    #[test]
    fn a_robot_host_serves_its_own_robots_clips_and_a_technician_may_ask_for_any() {
        use Flow::{Egress, Ingress};
        use Message::{DeclareQueryable, DeclareSubscriber, Put, Query, Reply};
        let robots = rights(&fleet(), &Client::parse_robot_host("h=wr1-01").unwrap());
        assert_eq!(keys_of(&robots, &[DeclareQueryable, Reply], Ingress), ["wmwatch/site-a/wr1-01/clip/*"]);
        assert_eq!(keys_of(&robots, &[Query], Egress), ["wmwatch/site-a/wr1-01/clip/*"]);
        // Its recorder hears its own robots' scores and alarms, no other robot's.
        let heard = ["wmwatch/site-a/wr1-01/score", "wmwatch/site-a/wr1-01/alarm"];
        assert_eq!(keys_of(&robots, &[DeclareSubscriber], Ingress), heard);
        assert_eq!(keys_of(&robots, &[Put], Egress), heard);
        assert!(keys_of(&robots, &[Query], Ingress).is_empty(), "a robot host may not ask for clips");
        let tech = rights(&fleet(), &Client::parse_named(Role::Technician, "alice").unwrap());
        assert_eq!(keys_of(&tech, &[Query], Ingress), ["wmwatch/site-a/alarms/history", "wmwatch/site-a/*/clip/*"]);
        assert_eq!(
            keys_of(&tech, &[Reply, DeclareQueryable], Egress),
            ["wmwatch/site-a/alarms/history", "wmwatch/site-a/*/clip/*"]
        );
        for role in [Role::Scorer, Role::Alerter, Role::Guest] {
            let r = rights(&fleet(), &Client::parse_named(role, "x").unwrap());
            assert!(r.iter().flat_map(|r| &r.key_exprs).all(|k| !k.contains("/clip")), "{role:?}");
        }
    }

    #[test]
    fn a_guest_has_no_right_and_no_subject() {
        let guest = Client::parse_named(Role::Guest, "eve").unwrap();
        assert!(rights(&fleet(), &guest).is_empty());
        let tech = Client::parse_named(Role::Technician, "alice").unwrap();
        let acl = access_control(&[
            (guest.common_name(), rights(&fleet(), &guest)),
            (tech.common_name(), rights(&fleet(), &tech)),
        ]);
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(acl["enabled"], true);
        assert_eq!(acl["subjects"].as_array().unwrap().len(), 1);
        assert_eq!(acl["subjects"][0]["cert_common_names"][0], "technician.alice");
        assert_eq!(acl["subjects"][0]["link_protocols"][0], "tls");
        let rules = acl["rules"].as_array().unwrap();
        assert_eq!(rules.len(), 8);
        assert_eq!(rules[0]["id"], "technician.alice-0");
        assert_eq!(rules[0]["messages"], json!(["declare_subscriber"]));
        assert_eq!(rules[0]["flows"], json!(["ingress"]));
        assert_eq!(
            rules[0]["key_exprs"],
            json!(["wmwatch/site-a/*/alarm", "wmwatch/site-a/*/status", "wmwatch/site-a/*/score"])
        );
        assert_eq!(rules[0]["permission"], "allow");
        assert_eq!(acl["policies"][0]["rules"].as_array().unwrap().len(), 8);
        assert_eq!(acl["policies"][0]["subjects"], json!(["subject-technician.alice"]));
    }

    #[test]
    fn a_trusted_router_has_every_message_on_the_fleet_both_ways() {
        let rules = trusted_router(&fleet());
        assert_eq!(rules.len(), 2);
        for (rule, flow) in rules.iter().zip([Flow::Ingress, Flow::Egress]) {
            assert_eq!(rule.flow, flow);
            assert_eq!(rule.messages.len(), 9);
            assert_eq!(rule.key_exprs, ["wmwatch/site-a/**"]);
        }
    }
}
