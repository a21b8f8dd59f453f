//! A graph across two hosts over Zenoh: two network namespaces of this machine joined by a veth pair
//! stand for two machines (`troupe_tests::netns`). The launcher runs in the first, `troupe agent` in
//! the second. Where namespaces cannot be made (not root, no `ip`), each test prints why and is
//! skipped; with `TROUPE_REQUIRE_NETNS=1` it fails instead.

#![allow(clippy::unwrap_used)] // test helpers: a failed unwrap fails the test

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::*;
use troupe_graph::remote::host_resources_id;
use troupe_graph::transport::RunResources;
use troupe_tests::netns::{processes_of_run, skip_without_netns, TwoHosts};

const SECOND: &str = "tcp/10.213.77.2:7447";

/// `troupe agent --name second` in the second namespace.
fn start_agent(hosts: &TwoHosts, log: &Path) -> Child {
    hosts
        .command_in_second(&binary("troupe"))
        .args(["agent", "--name", "second", "--listen", SECOND])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap()
}

/// `troupe run GRAPH --out OUT --rerun off` in the first namespace.
fn spawn_run_in_first(hosts: &TwoHosts, graph: &Path, out: &Path) -> Child {
    hosts
        .command_in_first(&binary("troupe"))
        .args([
            "run",
            graph.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ])
        .args(["--rerun", "off"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// A long run of emit -> relay (on the second host) -> check, its agent and the agent's log, once
/// frames flow through the second host (relay started, then a second).
fn relay_on_second_host(hosts: &TwoHosts, dir: &Path) -> (Child, Child, PathBuf) {
    let graph = write_graph(
        dir,
        "g.toml",
        &format!(
            "[hosts]\nsecond = {{ address = \"{SECOND}\" }}\n\n{}",
            emit_and(
                "count = 100000, delay_ms = 5",
                "relay",
                "troupe-test-relay",
                "host = \"second\"\ninputs.frames = \"emit.frames\"\n\n\
                 [[stage]]\nid = \"check\"\nexec = \"troupe-test-check\"\ninputs.frames = \"relay.frames\"\n",
            )
        ),
    );
    let agent_log = dir.join("agent.log");
    let agent = start_agent(hosts, &agent_log);
    let run = spawn_run_in_first(hosts, &graph, &dir.join("out"));
    let until = Instant::now() + Duration::from_secs(60);
    while !std::fs::read_to_string(&agent_log)
        .unwrap_or_default()
        .contains("started relay")
    {
        assert!(Instant::now() < until, "the agent never started relay");
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_secs(1));
    (agent, run, agent_log)
}

/// The run ended within 5 s of losing the second host, failing and naming the host and its
/// stage `relay`.
fn assert_failed_naming_the_second_host(run: &Finished, took: Duration) {
    assert_failed(
        run,
        &[
            "host `second` (tcp/10.213.77.2:7447) went silent",
            "`relay`",
        ],
    );
    assert!(
        took < Duration::from_secs(5),
        "took {took:?}: {}",
        run.stderr
    );
}

fn stop(mut child: Child) {
    // SAFETY: plain kill(2) on our own child's pid.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    child.wait().ok();
}

/// Every file under `dir`, relative to it, sorted.
fn files_under(dir: &Path) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else {
                found.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    found.sort();
    found
}

/// `scene.json` without its times (`time_s`), for comparison.
fn without_times(text: &str) -> serde_json::Value {
    let mut v: serde_json::Value = serde_json::from_str(text).unwrap();
    if let Some(o) = v.as_object_mut() {
        o.remove("time_s");
    }
    v
}

#[test]
fn zenoh_image_graph_across_two_hosts_equals_the_one_host_run() {
    let Some(hosts) = skip_without_netns("zenoh_image_graph_across_two_hosts") else {
        return;
    };
    let dir = temp();
    let (one, two) = (dir.path().join("one"), dir.path().join("two"));
    // the one-host run
    let single = run_graph_file(&repo_root().join("graph/graphs/image.toml"), &one, &[]);
    let single_id = single.run_id();
    single.success();

    let agent_log = dir.path().join("agent.log");
    let agent = start_agent(&hosts, &agent_log);
    let graph = repo_root().join("graph/graphs/image_two_hosts.toml");
    let run = wait_with_watchdog(spawn_run_in_first(&hosts, &graph, &two), WATCHDOG);
    stop(agent);
    let agent_said = std::fs::read_to_string(&agent_log).unwrap_or_default();
    assert!(
        run.status.success(),
        "{}\nthe agent's log:\n{agent_said}",
        run.stderr
    );
    let run_id = run.run_id();
    // preprocess ran on the second host, its log came back through the launcher
    assert!(
        run.stderr
            .contains("host `second` (tcp/10.213.77.2:7447) runs preprocess"),
        "{}",
        run.stderr
    );
    assert!(run.stderr.contains("[preprocess@second]"), "{}", run.stderr);
    assert!(agent_said.contains("started preprocess"), "{agent_said}");

    // the same scene, file for file, byte for byte (scene.json: but for its times)
    let (a, b) = (one.join("scenes"), two.join("scenes"));
    let files = files_under(&a);
    assert!(files.iter().any(|f| f.ends_with("scene.json")), "{files:?}");
    assert_eq!(files, files_under(&b));
    for f in &files {
        let (x, y) = (
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
        );
        if f.ends_with("scene.json") {
            let (x, y) = (String::from_utf8(x).unwrap(), String::from_utf8(y).unwrap());
            assert_eq!(without_times(&x), without_times(&y), "{}", f.display());
        } else {
            assert!(x == y, "{} differs between the two runs", f.display());
        }
    }
    // nothing left behind on either host (they share this machine's /dev/shm)
    let second = host_resources_id(&run_id, "second");
    for id in [single_id, run_id.clone(), second] {
        assert!(leftovers(&id).is_empty(), "{:?}", leftovers(&id));
    }
    assert!(processes_of_run(&run_id).is_empty());
}

#[test]
fn zenoh_host_killed_mid_run_fails_the_run_naming_it() {
    let Some(hosts) = skip_without_netns("zenoh_host_killed_mid_run") else {
        return;
    };
    let dir = temp();
    let (mut agent, run, _agent_log) = relay_on_second_host(&hosts, dir.path());
    let launcher = run.id() as i32;
    agent.kill().unwrap();
    agent.wait().unwrap();
    let killed = Instant::now();
    let run = wait_with_watchdog(run, WATCHDOG);
    let took = killed.elapsed();
    assert_failed_naming_the_second_host(&run, took);
    // nothing of the run left on the first host: no shared memory, no process
    let run_id = run.run_id();
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
    let left = processes_of_run(&run_id);
    assert!(left.is_empty(), "processes of the run left: {left:?}");
    assert!(!alive(launcher));
    // the second host, SIGKILLed, could not clean up: its files are what a reboot of that machine
    // removes (here, sharing this machine's /dev/shm, the test removes them)
    RunResources::new(&host_resources_id(&run_id, "second")).remove_all();
}

#[test]
fn zenoh_network_cut_mid_run_fails_the_run_and_the_agent_cleans_up() {
    let Some(hosts) = skip_without_netns("zenoh_network_cut_mid_run") else {
        return;
    };
    let dir = temp();
    let (agent, run, agent_log) = relay_on_second_host(&hosts, dir.path());
    // no process dies and no connection is closed: the packets stop
    hosts.cut().unwrap();
    let cut = Instant::now();
    let run = wait_with_watchdog(run, WATCHDOG);
    let took = cut.elapsed();
    assert_failed_naming_the_second_host(&run, took);
    // both sides clean up on their own: the launcher's host at once, the agent once it has not
    // heard the launcher for a while (its stages stopped, its shared memory removed)
    let run_id = run.run_id();
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
    let second = host_resources_id(&run_id, "second");
    let until = Instant::now() + Duration::from_secs(10);
    while !(processes_of_run(&run_id).is_empty() && leftovers(&second).is_empty()) {
        assert!(
            Instant::now() < until,
            "10 s after the cut the second host still has processes {:?} and files {:?}; its log:\n{}",
            processes_of_run(&run_id),
            leftovers(&second),
            std::fs::read_to_string(&agent_log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    stop(agent);
}

#[test]
fn zenoh_unreachable_host_fails_at_start_naming_it() {
    let Some(hosts) = skip_without_netns("zenoh_unreachable_host") else {
        return;
    };
    let dir = temp();
    // no agent on the second host
    let graph = write_graph(
        dir.path(),
        "g.toml",
        &format!(
            "[hosts]\nsecond = {{ address = \"{SECOND}\" }}\n\n{}",
            emit_and(
                "count = 3",
                "check",
                "troupe-test-check",
                "host = \"second\"\ninputs.frames = \"emit.frames\"\n"
            )
        ),
    );
    let out = dir.path().join("out");
    let run = wait_with_watchdog(spawn_run_in_first(&hosts, &graph, &out), WATCHDOG);
    assert_eq!(run.status.code(), Some(1), "{}", run.stderr);
    assert!(
        run.stderr
            .contains("host `second` (tcp/10.213.77.2:7447) did not answer")
            && run
                .stderr
                .contains("troupe agent --name second --listen tcp/10.213.77.2:7447"),
        "{}",
        run.stderr
    );
    let run_id = run.run_id();
    assert!(leftovers(&run_id).is_empty(), "{:?}", leftovers(&run_id));
}
