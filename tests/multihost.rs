//! A fleet across hosts, on this machine: network namespaces for a router, robot hosts, a
//! central host and a technician, joined by veth links on a bridge in the router's namespace
//! (10.77.x.1 the router, .2 on the hosts). Every Zenoh link off a host is mutual TLS to the
//! router (`wmwatch router`), with the certificates and access control of `wmwatch certs`.
//! Each robot host's processes also get their own /dev/shm and /tmp/iceoryx2 (a mount namespace), so
//! two hosts share no iceoryx2 service, as two machines would not.
//!
//! - `local_layout_...`: one robot host runs ingest, tokenizer, scorer and alerter (`wmwatch
//!   run`, the alerter with its own certificate). The technician receives live alarms and the
//!   history through the router; a client without a certificate and a guest with a valid
//!   certificate but no right can neither subscribe to alarms nor forge one, and a robot's
//!   certificate cannot publish an alarm. With access control switched off on the router, the
//!   same forged alarm does reach the technician: the checks above are what the ACL does.
//! - `site_router_chain_...`: the robot host reaches a site router, which links up to the
//!   central router (router to router, mutual TLS both ways); the technician at the central
//!   router gets the alarms and the history, and the site router keeps the robot's rights.
//! - `central_layout_...`: two robot hosts run ingest and tokenizer only and publish latents on
//!   Zenoh; a central host runs the scorer (`--latents-from zenoh`) and the alerter; the
//!   technician gets alarms of both hosts' robots.
//!
//! Needs root (network and mount namespaces, as CI has). Without it the tests say so and
//! fail when `CI` is set, and are skipped otherwise.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use wmwatch_tests::{ChildGuard, bin};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// Whether namespaces can be made here; else the test is skipped (failed under CI).
fn can_run() -> bool {
    // SAFETY: geteuid has no preconditions.
    let ok = unsafe { libc::geteuid() } == 0
        && Command::new("ip").args(["netns", "list"]).stdout(Stdio::null()).status().is_ok_and(|s| s.success());
    if !ok {
        assert!(std::env::var_os("CI").is_none(), "the multi-host tests need root and iproute2 (ip netns) in CI");
        eprintln!("skipped: needs root and iproute2 (ip netns)");
    }
    ok
}

fn sh(args: &[&str]) {
    let out = Command::new(args[0]).args(&args[1..]).output().expect("run");
    assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
}

/// The namespaces of one test; deleted on drop.
struct Net {
    tag: String,
    hosts: Vec<String>,
}

impl Net {
    /// A router namespace `<tag>r` with a bridge on 10.77.`subnet`.1, and one namespace per host
    /// at .2, .3, ... in the order given.
    fn new(tag: &str, subnet: u8, hosts: &[&str]) -> Net {
        let net = Net { tag: tag.into(), hosts: hosts.iter().map(|h| h.to_string()).collect() };
        net.down();
        let r = net.ns("r");
        sh(&["ip", "netns", "add", &r]);
        sh(&["ip", "-n", &r, "link", "set", "lo", "up"]);
        sh(&["ip", "-n", &r, "link", "add", "br0", "type", "bridge"]);
        sh(&["ip", "-n", &r, "link", "set", "br0", "up"]);
        sh(&["ip", "-n", &r, "addr", "add", &format!("10.77.{subnet}.1/24"), "dev", "br0"]);
        for (i, h) in hosts.iter().enumerate() {
            let (n, v, p) = (net.ns(h), format!("{tag}v{i}"), format!("{tag}p{i}"));
            sh(&["ip", "netns", "add", &n]);
            sh(&["ip", "-n", &n, "link", "set", "lo", "up"]);
            sh(&["ip", "link", "add", &v, "type", "veth", "peer", "name", &p]);
            sh(&["ip", "link", "set", &v, "netns", &n]);
            sh(&["ip", "link", "set", &p, "netns", &r]);
            sh(&["ip", "-n", &r, "link", "set", &p, "master", "br0"]);
            sh(&["ip", "-n", &r, "link", "set", &p, "up"]);
            sh(&["ip", "-n", &n, "addr", "add", &format!("10.77.{subnet}.{}/24", i + 2), "dev", &v]);
            sh(&["ip", "-n", &n, "link", "set", &v, "up"]);
        }
        net
    }

    fn ns(&self, host: &str) -> String {
        format!("{}{host}", self.tag)
    }

    fn down(&self) {
        for h in self.hosts.iter().map(String::as_str).chain(["r"]) {
            let _ = Command::new("ip").args(["netns", "del", &self.ns(h)]).stderr(Stdio::null()).status();
        }
    }

    /// `wmwatch ARGS` in a host's namespace, output into `log`.
    fn spawn(&self, host: &str, args: &[String], log: &Path) -> ChildGuard {
        self.spawn_with(host, false, args, log)
    }

    /// As [`Net::spawn`]; with `own_shm`, in a mount namespace of its own with a fresh /dev/shm
    /// and /tmp/iceoryx2 (what a robot host's processes share with each other and with no other
    /// host).
    fn spawn_with(&self, host: &str, own_shm: bool, args: &[String], log: &Path) -> ChildGuard {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.ns(host)]);
        if own_shm {
            cmd.args(["unshare", "--mount", "--propagation", "private", "--kill-child", "sh", "-c"]);
            // Not a tmpfs on all of /tmp: the checkout (and this test's files) may live there.
            cmd.arg(
                "mount -t tmpfs none /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs none /tmp/iceoryx2 \
                 && exec \"$@\"",
            )
            .arg("sh");
        }
        let out = std::fs::File::create(log).unwrap();
        cmd.arg(bin("wmwatch")).args(args).current_dir(repo()).stdin(Stdio::null());
        cmd.stdout(out.try_clone().unwrap()).stderr(out);
        ChildGuard(cmd.spawn().expect("spawn"))
    }

    /// `wmwatch ARGS` in a host's namespace to the end; its stdout and whether it succeeded.
    fn output(&self, host: &str, args: &[String]) -> (String, bool) {
        self.program_output(host, &bin("wmwatch"), args)
    }

    /// `program ARGS` in a host's namespace to the end; its stdout and whether it succeeded.
    fn program_output(&self, host: &str, program: &Path, args: &[String]) -> (String, bool) {
        let out = Command::new("ip")
            .args(["netns", "exec", &self.ns(host)])
            .arg(program)
            .args(args)
            .current_dir(repo())
            .output()
            .expect("run");
        let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
        (text, out.status.success())
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        self.down();
    }
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

fn args(v: &[&str]) -> Vec<String> {
    v.iter().map(|x| x.to_string()).collect()
}

/// Polls a log file until `f` finds what it wants in it, or panics with the log.
fn wait_log(what: &str, log: &Path, timeout: Duration, f: impl Fn(&str) -> bool) -> String {
    let end = Instant::now() + timeout;
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if f(&text) {
            return text;
        }
        assert!(Instant::now() < end, "timed out after {timeout:?} waiting for {what}; {}:\n{text}", log.display());
        std::thread::sleep(Duration::from_millis(250));
    }
}

/// A count printed by `wmwatch probe` (`received N`, `replies N`, `tokens N`).
fn count(text: &str, word: &str) -> u64 {
    text.lines()
        .find_map(|l| l.strip_prefix(word).and_then(|r| r.split_whitespace().next()).and_then(|n| n.parse().ok()))
        .unwrap_or_else(|| panic!("no `{word} N` in:\n{text}"))
}

/// `wmwatch probe --fleet F --zenoh-config FILE WHAT...` (the flags belong to `probe`, before
/// its subcommand).
fn probe(fleet: &str, zenoh_file: &str, what: &[&str]) -> Vec<String> {
    let mut a = args(&["probe", "--fleet", fleet, "--zenoh-config", zenoh_file]);
    a.extend(args(what));
    a
}

/// A Zenoh file for the router's TLS port that trusts the CA but presents no certificate.
fn no_certificate_file(dir: &Path, technician_file: &Path) -> PathBuf {
    let text = std::fs::read_to_string(technician_file).unwrap();
    let body = &text[text.find('{').unwrap()..];
    let mut v: serde_json::Value = serde_json::from_str(body).unwrap();
    let tls = v["transport"]["link"]["tls"].as_object_mut().unwrap();
    tls.remove("connect_certificate");
    tls.remove("connect_private_key");
    let path = dir.join("no-certificate.json5");
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    path
}

/// The router's file with access control switched off.
fn acl_off_file(dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(zenoh_file(dir, "router")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text[text.find('{').unwrap()..]).unwrap();
    v["access_control"]["enabled"] = false.into();
    let path = dir.join("router-acl-off.json5");
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
    path
}

/// `<stem>.json5` where `wmwatch certs` puts it: the router's and a site router's in their own
/// folder, a client's (`<role>-<host>`) in its host's `hosts/<host>/`.
fn zenoh_file(certs: &Path, stem: &str) -> String {
    let folder = if stem == "router" || stem.starts_with("site-router-") {
        PathBuf::from(stem)
    } else {
        Path::new("hosts").join(stem.split_once('-').unwrap().1)
    };
    s(&certs.join(folder).join(format!("{stem}.json5")))
}

/// `wmwatch certs` for `fleet` into `d/certs` (run on the technician host), the router at
/// `router`, the hosts and people `extra` names.
fn make_certs(net: &Net, d: &Path, fleet: &str, router: &str, extra: &[&str]) -> PathBuf {
    let certs = d.join("certs");
    let mut a = args(&["certs", "--out", &s(&certs), "--fleet", fleet, "--router-address", router]);
    a.extend(args(extra));
    let (out, ok) = net.output("t", &a);
    assert!(ok, "{out}");
    certs
}

/// `wmwatch router --config FILE` in `host`'s namespace, once it says its access control is on.
fn start_router(net: &Net, host: &str, config: &str, log: &Path) -> ChildGuard {
    let router = net.spawn(host, &args(&["router", "--config", config]), log);
    wait_log("the router", log, Duration::from_secs(30), |t| t.contains("access control on"));
    router
}

/// The technician in `t`, following the fleet's alarms as JSON lines into `log`.
fn follow_alarms(net: &Net, fleet: &str, zenoh_file: &str, log: &Path) -> ChildGuard {
    net.spawn(
        "t",
        &args(&["alarms", "--follow", "--json", "--seconds", "150", "--fleet", fleet, "--zenoh-config", zenoh_file]),
        log,
    )
}

/// Robot host `a` running every stage (`wmwatch run` with its own /dev/shm and /tmp/iceoryx2): robots
/// pusht-0 and pusht-1, pusht-1 with a fault from 3 s on; the alerter with its own certificate.
fn robot_host_pipeline(net: &Net, fleet: &str, certs: &Path, d: &Path) -> ChildGuard {
    let file = |stem: &str| zenoh_file(certs, stem);
    net.spawn_with(
        "a",
        true,
        &args(&[
            "run",
            "--robots",
            "2",
            "--fault",
            "pusht-1=recolor-orange@3",
            "--fleet",
            fleet,
            "--zenoh-config",
            &file("robots-host-a"),
            "--alerter-zenoh-config",
            &file("alerter-host-a"),
            "--journal",
            &s(&d.join("journal")),
            "--seconds",
            "150",
        ]),
        &d.join("run.log"),
    )
}

/// Waits for pusht-1's raised alarm in the technician's log.
fn wait_for_pusht1_alarm(tech_log: &Path, what: &str) -> String {
    wait_log(what, tech_log, Duration::from_secs(120), |t| {
        t.contains("\"robot\":\"pusht-1\"") && t.contains("\"kind\":\"raised\"")
    })
}

/// After forged alarms: a legitimate one (the alerter's certificate from host `a`, robot
/// `marker`, on the same routers) put after them, waited for in the technician's log. Once it
/// is there, a forgery that got through would be too: each went to the routers before it.
/// The technician's log then.
fn after_forgeries(net: &Net, fleet: &str, alerter_file: &str, tech_log: &Path) -> String {
    let key = format!("wmwatch/{fleet}/marker/alarm");
    let (out, ok) = net.output("a", &probe(fleet, alerter_file, &["put", &key, "--alarm", "marker"]));
    assert!(ok, "{out}");
    wait_log("the legitimate alarm put after the forgeries", tech_log, Duration::from_secs(60), |t| {
        t.contains("\"robot\":\"marker\"")
    })
}

/// The journal sequence number of `robot`'s first raised alarm in a log of JSON alarm lines.
fn first_raised_seq(log: &str, robot: &str) -> u64 {
    log.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["robot"] == robot && v["kind"] == "raised")
        .and_then(|v| v["seq"].as_u64())
        .unwrap_or_else(|| panic!("no raised alarm of {robot} in:\n{log}"))
}

/// The history as the technician gets it holds pusht-1's alarm.
fn assert_history_has_pusht1(net: &Net, fleet: &str, zenoh_file: &str) {
    let (hist, ok) = net.output("t", &args(&["alarms", "--json", "--fleet", fleet, "--zenoh-config", zenoh_file]));
    assert!(ok && hist.contains("\"robot\":\"pusht-1\""), "history without pusht-1's alarm:\n{hist}");
}

fn tmp(tag: &str) -> tempfile::TempDir {
    tempfile::Builder::new().prefix(tag).tempdir_in(env!("CARGO_TARGET_TMPDIR")).unwrap()
}

#[test]
fn local_layout_alarms_reach_a_technician_over_mtls_and_nobody_else_can_read_or_forge_them() {
    if !can_run() {
        return;
    }
    let dir = tmp("mh-local");
    let d = dir.path();
    let fleet = format!("mhl{}", std::process::id() % 100_000);
    let tag = format!("wl{}", std::process::id() % 1000);
    let net = Net::new(&tag, 61, &["a", "t"]);
    let certs = make_certs(
        &net,
        d,
        &fleet,
        "10.77.61.1",
        &[
            "--robot-host",
            "host-a=pusht-0,pusht-1",
            "--alerter-host",
            "host-a",
            "--technician",
            "alice",
            "--guest",
            "eve",
        ],
    );
    let file = |stem: &str| zenoh_file(&certs, stem);
    let _router = start_router(&net, "r", &file("router"), &d.join("router.log"));

    // The technician follows alarms; the guest and a client without a certificate try to.
    let tech_log = d.join("technician.log");
    let _tech = follow_alarms(&net, &fleet, &file("technician-alice"), &tech_log);
    let alarm_key = format!("wmwatch/{fleet}/*/alarm");
    let guest_log = d.join("guest.log");
    let _guest =
        net.spawn("t", &probe(&fleet, &file("guest-eve"), &["sub", &alarm_key, "--seconds", "60"]), &guest_log);
    let no_cert = no_certificate_file(d, Path::new(&file("technician-alice")));
    let (out, ok) = net.output("t", &probe(&fleet, &s(&no_cert), &["sub", &alarm_key, "--seconds", "2"]));
    assert!(!ok, "a client without a certificate opened a session to the mTLS router:\n{out}");

    // The robot host: the pipeline, robot pusht-1 with a fault from 3 s on.
    let _run = robot_host_pipeline(&net, &fleet, &certs, d);
    let text = wait_for_pusht1_alarm(&tech_log, "a live alarm of pusht-1 at the technician");
    assert!(!text.contains("-probe"), "{text}");

    // Forgeries: a robot's certificate, the guest's, and no certificate put fake alarms.
    let fake = |who: &str| -> Vec<String> {
        let k = format!("wmwatch/{fleet}/pusht-0/alarm");
        let zenoh_file = if who == "none" { s(&no_cert) } else { file(who) };
        probe(&fleet, &zenoh_file, &["put", &k, "--alarm", "pusht-0"])
    };
    let (out, ok) = net.output("a", &fake("robots-host-a"));
    assert!(ok, "{out}");
    let (out, ok) = net.output("t", &fake("guest-eve"));
    assert!(ok, "{out}");
    let (_, ok) = net.output("t", &fake("none"));
    assert!(!ok, "a client without a certificate could open a session");

    // History and liveliness: the technician gets them, the guest gets nothing.
    let history = format!("wmwatch/{fleet}/alarms/history");
    let (out, _) = net.output("t", &probe(&fleet, &file("technician-alice"), &["query", &history]));
    assert!(count(&out, "replies") >= 1, "{out}");
    let (out, _) = net.output("t", &probe(&fleet, &file("guest-eve"), &["query", &history]));
    assert_eq!(count(&out, "replies"), 0, "{out}");
    assert_history_has_pusht1(&net, &fleet, &file("technician-alice"));
    let alive = format!("wmwatch/{fleet}/*/alive/**");
    let (out, _) = net.output("t", &probe(&fleet, &file("technician-alice"), &["liveliness", &alive]));
    assert!(count(&out, "tokens") >= 4, "ingest, tokenizer and scorer of 2 robots and the alerter:\n{out}");
    let (out, _) = net.output("t", &probe(&fleet, &file("guest-eve"), &["liveliness", &alive]));
    assert_eq!(count(&out, "tokens"), 0, "{out}");

    // The alarm's clip, cut on the robot host by its recorder: the technician fetches it over
    // the router (mutual TLS), a guest's and a robot host's certificates get nothing.
    let seq = first_raised_seq(&std::fs::read_to_string(&tech_log).unwrap(), "pusht-1");
    let clips = d.join("clips-at-technician");
    let (out, ok) = net.output(
        "t",
        &args(&[
            "alarms",
            "--json",
            "--robot",
            "pusht-1",
            "--since-seq",
            &(seq - 1).to_string(),
            "--fleet",
            &fleet,
            "--zenoh-config",
            &file("technician-alice"),
            "--clips",
            &s(&clips),
            "--clip-wait",
            "60",
        ]),
    );
    assert!(ok && out.contains(&format!("clip of #{seq} (pusht-1) saved:")), "{out}");
    let clip = wmwatch_clip::Clip::read(&clips.join("pusht-1").join(format!("{seq}.mcap"))).unwrap();
    assert_eq!(
        (clip.meta.robot.as_str(), clip.meta.alarm_seq, clip.meta.fleet.as_str()),
        ("pusht-1", seq, fleet.as_str())
    );
    assert!(clip.alarm_frame().is_some(), "the clip has no frame at the alarm's step: {:?}", clip.meta);
    assert!(clip.alarms.iter().any(|a| a.seq == seq), "{:?}", clip.alarms);
    let clip_key = format!("wmwatch/{fleet}/pusht-1/clip/{seq}");
    for (host, who) in [("t", "guest-eve"), ("a", "robots-host-a")] {
        let (out, _) = net.output(host, &probe(&fleet, &file(who), &["query", &clip_key]));
        assert!(
            out.contains(&format!("replies 0 errors 0 for {clip_key}")),
            "{who} got an answer for the clip:\n{out}"
        );
    }

    // The live view where the technician is: pusht-1's scores with the detector's statistic and
    // threshold, over the router's mutual TLS with the technician's certificate, decoded by the
    // Foxglove ecosystem's client. The robot host runs the default detector (`wmwatch run`'s
    // DEFAULT_MODEL): its thresholds are the ones whose model hash the scores carry.
    let thresholds = repo().join("models/pusht-wm-fast/thresholds.json");
    let view_log = d.join("view.log");
    let _view = net.spawn(
        "t",
        &args(&[
            "view",
            "--fleet",
            &fleet,
            "--zenoh-config",
            &file("technician-alice"),
            "--robot",
            "pusht-1",
            "--thresholds",
            &s(&thresholds),
            "--seconds",
            "120",
        ]),
        &view_log,
    );
    wait_log("the live view", &view_log, Duration::from_secs(30), |t| t.contains("live view of fleet"));
    let client = repo().join("tests/foxglove-client/client.js");
    let (out, ok) = net.program_output(
        "t",
        Path::new("node"),
        &args(&[
            &s(&client),
            "--url",
            "ws://127.0.0.1:8765",
            "--topic",
            "/pusht-1/scores",
            "--count",
            "3",
            "--timeout-s",
            "60",
        ]),
    );
    assert!(ok, "the technician's live view gave no scores:\n{out}");
    let score = out
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["topic"] == "/pusht-1/scores")
        .find(|v| v["message"]["threshold"]["wm_event"].is_number())
        .unwrap_or_else(|| panic!("no score with the detector's threshold:\n{out}"));
    let m = &score["message"];
    assert!(m["scores"]["wm_uncertainty"].is_number() && m["filtered"]["wm_event"].is_number(), "{score}");
    drop(_view);

    // Nothing forged arrived (the forgeries are pusht-0's); the guest saw no alarm at all.
    let text = after_forgeries(&net, &fleet, &file("alerter-host-a"), &tech_log);
    assert!(!text.contains("pusht-0-probe"), "a forged alarm reached the technician:\n{text}");
    drop(_guest);
    let guest = std::fs::read_to_string(&guest_log).unwrap();
    assert!(!guest.contains("first sample"), "the guest received alarms:\n{guest}");

    // The run's own summary counts what the alerter raised, though the robot host's identity
    // may not receive alarms: Ctrl-C (SIGINT to `wmwatch run` itself, not its unshare parent)
    // and the closing summary.
    sh(&["pkill", "-INT", "-f", &format!("^{} run .*--fleet {fleet} ", bin("wmwatch").display())]);
    let run_log = d.join("run.log");
    let text = wait_log("the run's summary", &run_log, Duration::from_secs(60), |t| t.contains("faults caught:"));
    assert!(text.contains("faults caught: 1 of 1"), "{text}");
    let raised = |t: &str| -> u64 {
        t.lines()
            .find_map(|l| l.strip_prefix("alarms raised: "))
            .and_then(|r| r.split_whitespace().next()?.parse().ok())
            .unwrap_or_else(|| panic!("no `alarms raised: N` line:\n{t}"))
    };
    assert!(raised(&text) >= 1, "{text}");
    let heard = std::fs::read_to_string(&tech_log).unwrap();
    let technician = heard.lines().filter(|l| l.contains("\"kind\":\"raised\"") && !l.contains("marker")).count();
    assert_eq!(raised(&text), technician as u64, "the run's count and the technician's differ:\n{text}\n{heard}");

    // The control: the same router without access control lets the robot's forgery through.
    drop(_router);
    let _open = net.spawn("r", &args(&["router", "--config", &s(&acl_off_file(&certs))]), &d.join("router-off.log"));
    wait_log("the router without ACL", &d.join("router-off.log"), Duration::from_secs(30), |t| {
        t.contains("access control off")
    });
    let sub_log = d.join("control.log");
    let _sub =
        net.spawn("t", &probe(&fleet, &file("technician-alice"), &["sub", &alarm_key, "--seconds", "20"]), &sub_log);
    wait_log("the control subscriber", &sub_log, Duration::from_secs(20), |t| t.contains("subscribed"));
    let (out, ok) = net.output("a", &fake("robots-host-a"));
    assert!(ok, "{out}");
    wait_log("the forged alarm without access control", &sub_log, Duration::from_secs(30), |t| {
        t.contains("first sample on") && t.contains("pusht-0/alarm")
    });
}

#[test]
fn central_layout_one_scorer_and_alerter_take_latents_from_two_robot_hosts() {
    if !can_run() {
        return;
    }
    let dir = tmp("mh-central");
    let d = dir.path();
    let fleet = format!("mhc{}", std::process::id() % 100_000);
    let tag = format!("wc{}", std::process::id() % 1000);
    let net = Net::new(&tag, 62, &["a", "b", "c", "t"]);
    let certs = make_certs(
        &net,
        d,
        &fleet,
        "10.77.62.1",
        &[
            "--robot-host",
            "host-a=a-0",
            "--robot-host",
            // b-1 runs nowhere: the key another host tries to speak for.
            "host-b=b-0,b-1",
            "--scorer-host",
            "hq",
            "--alerter-host",
            "hq",
            "--technician",
            "alice",
        ],
    );
    let file = |stem: &str| zenoh_file(&certs, stem);
    let _router = start_router(&net, "r", &file("router"), &d.join("router.log"));
    let z = |f: String| args(&["--fleet", &fleet, "--zenoh-config", &f]);
    let tech_log = d.join("technician.log");
    let _tech = follow_alarms(&net, &fleet, &file("technician-alice"), &tech_log);
    // The central host: scorer on Zenoh latents, alerter with the shipped thresholds.
    let model = repo().join("models/pusht-wm");
    let _scorer = net.spawn(
        "c",
        &[
            args(&["scorer", "--model", &s(&model), "--encoder", "mobilenet", "--latents-from", "zenoh"]),
            z(file("scorer-hq")),
        ]
        .concat(),
        &d.join("scorer.log"),
    );
    let _alerter = net.spawn(
        "c",
        &[
            args(&["alerter", "--thresholds", &s(&model.join("thresholds.json")), "--journal", &s(&d.join("journal"))]),
            z(file("alerter-hq")),
        ]
        .concat(),
        &d.join("alerter.log"),
    );
    // Two robot hosts, ingest and tokenizer only, latents on Zenoh; each robot with a fault.
    let robot_host = |host: &str, prefix: &str| {
        net.spawn_with(
            host,
            true,
            &args(&[
                "run",
                "--robots",
                "1",
                "--robot-prefix",
                prefix,
                "--no-detection",
                "--encoder",
                "mobilenet",
                "--fault",
                &format!("{prefix}-0=recolor-orange@3"),
                "--fleet",
                &fleet,
                "--zenoh-config",
                &file(&format!("robots-host-{host}")),
                "--zenoh-latents",
                "--seconds",
                "150",
            ]),
            &d.join(format!("run-{host}.log")),
        )
    };
    let _a = robot_host("a", "a");
    let _b = robot_host("b", "b");
    wait_log("alarms of both hosts' robots at the technician", &tech_log, Duration::from_secs(120), |t| {
        t.contains("\"robot\":\"a-0\"") && t.contains("\"robot\":\"b-0\"")
    });
    // A robot host publishes only under its own robots' keys: host-a's latents for b-1 (host-b's
    // robot) reach no scorer; host-b's own do (the control).
    let key = format!("wmwatch/{fleet}/b-1/latents");
    let received_from = |host: &str| -> u64 {
        let log = d.join(format!("b-1-from-{host}.log"));
        let _sub = net.spawn("c", &probe(&fleet, &file("scorer-hq"), &["sub", &key, "--seconds", "6"]), &log);
        wait_log("the scorer's subscriber", &log, Duration::from_secs(20), |t| t.contains("subscribed"));
        let (out, ok) = net.output(host, &probe(&fleet, &file(&format!("robots-host-{host}")), &["put", &key]));
        assert!(ok, "{out}");
        count(
            &wait_log("the subscriber's count", &log, Duration::from_secs(30), |t| t.contains("received ")),
            "received",
        )
    };
    assert_eq!(received_from("a"), 0, "host-a published under host-b's robot");
    assert!(received_from("b") > 0, "host-b's own robot's latents did not arrive: the check above proves nothing");
}

#[test]
fn site_router_chain_carries_alarms_to_a_technician_at_the_central_router_and_keeps_robot_rights() {
    if !can_run() {
        return;
    }
    let dir = tmp("mh-site");
    let d = dir.path();
    let fleet = format!("mhs{}", std::process::id() % 100_000);
    let tag = format!("ws{}", std::process::id() % 1000);
    // The central router in `r` (.1), the site router in `s` (.2), the robot host (.3), the
    // technician (.4).
    let net = Net::new(&tag, 63, &["s", "a", "t"]);
    let certs = make_certs(
        &net,
        d,
        &fleet,
        "10.77.63.1",
        &[
            "--site-router",
            "site1=10.77.63.2",
            "--robot-host",
            "host-a=pusht-0,pusht-1@site1",
            "--alerter-host",
            "host-a@site1",
            "--technician",
            "alice",
        ],
    );
    let file = |stem: &str| zenoh_file(&certs, stem);
    let _central = start_router(&net, "r", &file("router"), &d.join("central.log"));
    let _site = start_router(&net, "s", &file("site-router-site1"), &d.join("site.log"));
    let tech_log = d.join("technician.log");
    let _tech = follow_alarms(&net, &fleet, &file("technician-alice"), &tech_log);
    let _run = robot_host_pipeline(&net, &fleet, &certs, d);
    wait_for_pusht1_alarm(&tech_log, "pusht-1's alarm through the site and central routers");
    // The site router enforces the robot host's rights: its forged alarm stops there.
    let k = format!("wmwatch/{fleet}/pusht-0/alarm");
    let (out, ok) = net.output("a", &probe(&fleet, &file("robots-host-a"), &["put", &k, "--alarm", "pusht-0"]));
    assert!(ok, "{out}");
    let text = after_forgeries(&net, &fleet, &file("alerter-host-a"), &tech_log);
    assert!(!text.contains("pusht-0-probe"), "a robot's forged alarm crossed the site router:\n{text}");
    // The history through both routers.
    assert_history_has_pusht1(&net, &fleet, &file("technician-alice"));
}
