//! Real graphs of real stage processes over real shared memory: completion, every schema crossing a
//! process boundary, queue policies, failures, signals and cleanup, two runs side by side.

mod common;

use std::time::{Duration, Instant};

use common::*;

fn three_stage_graph(count: u64, emit_delay_ms: u64, extra_relay: &str) -> String {
    format!(
        r#"
[[stage]]
id = "emit"
exec = "troupe-test-emit"
config = {{ count = {count}, delay_ms = {emit_delay_ms} }}

[[stage]]
id = "relay"
exec = "troupe-test-relay"
inputs.frames = "emit.frames"
{extra_relay}

[[stage]]
id = "check"
exec = "troupe-test-check"
inputs.frames = "relay.frames"
"#
    )
}

#[test]
fn three_stage_graph_ends_by_itself_with_every_frame() {
    let run = run_graph_ok(&three_stage_graph(20, 0, ""), &[]);
    let (r, out) = (&run.result, &run.out);
    let report = read_report(out, "check");
    assert_eq!(report.frames, (0..20).collect::<Vec<u64>>());
    assert_eq!(report.intact.get("FRAM"), Some(&20));
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    assert!(
        r.stderr.contains("check 20"),
        "progress should count 20 frames:\n{}",
        r.stderr
    );
    assert!(
        leftovers(&r.run_id()).is_empty(),
        "left behind: {:?}",
        leftovers(&r.run_id())
    );
    for pid in all_pids(out) {
        assert!(!alive(pid), "process {pid} of the run is still alive");
    }
}

#[test]
fn every_schema_round_trips_between_processes() {
    let run = run_graph_ok(
        r#"
[[stage]]
id = "emit"
exec = "troupe-test-emit"
config = { count = 20 }

[[stage]]
id = "check"
exec = "troupe-test-check"
inputs = { frames = "emit.frames", people = "emit.people", meshes = "emit.meshes", contacts = "emit.contacts", scene = "emit.scene" }
"#,
        &[],
    );
    let out = &run.out;
    let report = read_report(out, "check");
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    for schema in ["FRAM", "PEOP", "MESH", "CONT", "SCEN"] {
        assert_eq!(
            report.intact.get(schema),
            Some(&20),
            "{schema}: {:?}",
            report.intact
        );
    }
}

#[test]
fn large_frames_grow_the_shared_memory() {
    // 2048 x 2048 RGB = 12 MiB per message, far above the initial 64 KiB payload
    let run = run_graph_ok(
        r#"
[[stage]]
id = "emit"
exec = "troupe-test-emit"
config = { count = 3, width = 2048, height = 2048 }

[[stage]]
id = "check"
exec = "troupe-test-check"
inputs.frames = "emit.frames"
"#,
        &[],
    );
    let out = &run.out;
    let report = read_report(out, "check");
    assert_eq!(report.intact.get("FRAM"), Some(&3), "{:?}", report);
}

#[test]
fn latest_policy_keeps_up_with_a_fast_producer_and_still_ends() {
    let run = run_graph_ok(
        r#"
[[stage]]
id = "emit"
exec = "troupe-test-emit"
config = { count = 200 }

[[stage]]
id = "check"
exec = "troupe-test-check"
config = { delay_ms = 20 }
inputs.frames = { from = "emit.frames", policy = "latest", depth = 1 }
"#,
        &[],
    );
    let out = &run.out;
    let report = read_report(out, "check");
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    let n = report.frames.len();
    assert!(
        (1..200).contains(&n),
        "latest should skip frames of a fast producer, got {n}"
    );
    assert!(
        report.frames.windows(2).all(|w| w[0] < w[1]),
        "frames out of order: {:?}",
        report.frames
    );
}

#[test]
fn a_failing_stage_names_itself_its_status_and_its_last_lines() {
    let run = run_graph(&three_stage_graph(50, 0, "config = { fail_at = 3 }"), &[]);
    let (r, out) = (&run.result, &run.out);
    assert_eq!(r.status.code(), Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("stage `relay` failed: exit status 1"),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr.contains("about to fail on purpose"),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr.contains("failing on purpose at frame 3"),
        "{}",
        r.stderr
    );
    assert!(
        leftovers(&r.run_id()).is_empty(),
        "{:?}",
        leftovers(&r.run_id())
    );
    for pid in all_pids(out) {
        assert!(!alive(pid), "process {pid} of the run is still alive");
    }
}

#[test]
fn a_stage_that_ignores_sigterm_is_killed_after_the_grace_period_and_cleaned_up() {
    // relay fails at frame 10; the launcher then sends SIGTERM to the rest, and `stubborn` (holding
    // an input edge, so shared memory of its own) ignores it. Only `ignore.for_s` is set: the
    // stage's nested `ignore.sigterm = true` must survive the merge for it to stay stubborn.
    let graph = r#"
[[stage]]
id = "emit"
exec = "troupe-test-emit"
config = { count = 100000, delay_ms = 2 }

[[stage]]
id = "relay"
exec = "troupe-test-relay"
inputs.frames = "emit.frames"
config = { fail_at = 10 }

[[stage]]
id = "stubborn"
exec = "troupe-test-stubborn"
inputs.frames = { from = "emit.frames", policy = "latest", depth = 1 }
config = { ignore = { for_s = 120 } }
"#;
    let started = Instant::now();
    let run = run_graph(graph, &[]);
    let took = started.elapsed();
    let (r, out) = (&run.result, &run.out);
    assert_eq!(r.status.code(), Some(1), "{}", r.stderr);
    assert!(
        r.stderr.contains("stage `relay` failed: exit status 1"),
        "{}",
        r.stderr
    );
    assert!(
        r.stderr
            .contains("[stubborn] stubborn: got SIGTERM; ignoring it"),
        "the stage never saw SIGTERM:\n{}",
        r.stderr
    );
    assert!(
        r.stderr
            .contains("troupe: stage `stubborn` did not stop within 3s; killing it"),
        "{}",
        r.stderr
    );
    assert!(
        took >= Duration::from_secs(3),
        "the run ended after {took:?}, before the 3 s grace period"
    );
    assert!(
        took < Duration::from_secs(60),
        "the launcher waited {took:?}: it did not escalate, the stage ended by itself"
    );
    let stubborn = wait_for_pid(out, "stubborn", Duration::from_secs(1));
    assert!(
        !alive(stubborn),
        "the stubborn stage ({stubborn}) is still alive"
    );
    for pid in all_pids(out) {
        assert!(!alive(pid), "process {pid} of the run is still alive");
    }
    let left = leftovers(&r.run_id());
    assert!(left.is_empty(), "files of the run remain: {left:?}");
}

#[test]
fn sigkill_of_a_middle_stage_takes_the_run_down_cleanly() {
    let dir = temp();
    let graph = write_graph(dir.path(), "g.toml", &three_stage_graph(100_000, 2, ""));
    let out = dir.path().join("out");
    let child = spawn_troupe(&[
        "run",
        graph.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--rerun",
        "off",
    ]);
    let relay = wait_for_pid(&out, "relay", Duration::from_secs(30));
    wait_for_pid(&out, "check", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(300));
    let killed_at = Instant::now();
    // SAFETY: kill(2) on a pid our run started.
    unsafe {
        libc::kill(relay, libc::SIGKILL);
    }
    let r = wait_with_watchdog(child, Duration::from_secs(60));
    let took = killed_at.elapsed();
    assert!(!r.status.success());
    assert!(
        r.stderr
            .contains("stage `relay` failed: killed by signal 9 (SIGKILL)"),
        "{}",
        r.stderr
    );
    assert!(
        took < Duration::from_secs(5),
        "the launcher took {took:?} to notice"
    );
    for pid in all_pids(&out) {
        assert!(!alive(pid), "process {pid} of the run is still alive");
    }
    let left = leftovers(&r.run_id());
    assert!(left.is_empty(), "files of the run remain: {left:?}");
}

#[test]
fn sigint_to_the_launcher_stops_everything_and_cleans_up() {
    let dir = temp();
    let graph = write_graph(dir.path(), "g.toml", &three_stage_graph(100_000, 2, ""));
    let out = dir.path().join("out");
    let child = spawn_troupe(&[
        "run",
        graph.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--rerun",
        "off",
    ]);
    let launcher = child.id() as i32;
    wait_for_pid(&out, "check", Duration::from_secs(30));
    wait_for_pid(&out, "relay", Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: kill(2) on the launcher we started.
    unsafe {
        libc::kill(launcher, libc::SIGINT);
    }
    let r = wait_with_watchdog(child, Duration::from_secs(60));
    assert_eq!(r.status.code(), Some(130), "{}", r.stderr);
    assert!(r.stderr.contains("interrupted"), "{}", r.stderr);
    for pid in all_pids(&out) {
        assert!(!alive(pid), "process {pid} of the run is still alive");
    }
    let left = leftovers(&r.run_id());
    assert!(left.is_empty(), "files of the run remain: {left:?}");
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let dir = temp();
    let graph = write_graph(dir.path(), "g.toml", &three_stage_graph(30, 1, ""));
    let outs = [dir.path().join("a"), dir.path().join("b")];
    let children: Vec<_> = outs
        .iter()
        .map(|o| {
            spawn_troupe(&[
                "run",
                graph.to_str().unwrap(),
                "--out",
                o.to_str().unwrap(),
                "--rerun",
                "off",
            ])
        })
        .collect();
    let results: Vec<_> = children
        .into_iter()
        .map(|c| wait_with_watchdog(c, Duration::from_secs(120)))
        .collect();
    for (r, o) in results.iter().zip(&outs) {
        assert!(r.status.success(), "{}", r.stderr);
        let report = read_report(o, "check");
        assert_eq!(report.frames, (0..30).collect::<Vec<u64>>());
        assert!(report.errors.is_empty(), "{:?}", report.errors);
    }
    assert_ne!(results[0].run_id(), results[1].run_id());
}
