//! Real graphs of real stage processes over real shared memory: completion, every schema crossing a
//! process boundary, queue policies, failures, signals and cleanup, two runs side by side.

mod common;

use std::path::{Path, PathBuf};
use std::process::Child;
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

/// Runs `emit` (configured with `emit_config`) into `check` (inputs and config in `check_lines`),
/// asserting that the run succeeds; returns what `check` received.
fn checked(emit_config: &str, check_lines: &str) -> troupe_tests::CheckReport {
    let run = run_graph_ok(
        &emit_and(emit_config, "check", "troupe-test-check", check_lines),
        &[],
    );
    read_report(&run.out, "check")
}

/// Starts the three-stage graph with a source that does not end, in `dir`; returns the launcher and
/// the run's output folder once relay and check run.
fn start_endless_run(dir: &Path) -> (Child, PathBuf) {
    let graph = write_graph(dir, "g.toml", &three_stage_graph(100_000, 2, ""));
    let out = dir.join("out");
    let child = spawn_graph_file(&graph, &out, &[]);
    for stage in ["relay", "check"] {
        wait_for_pid(&out, stage, Duration::from_secs(30));
    }
    std::thread::sleep(Duration::from_millis(300));
    (child, out)
}

#[test]
fn three_stage_graph_ends_by_itself_with_every_frame() {
    let run = run_graph_ok(&three_stage_graph(20, 0, ""), &[]);
    let (r, out) = (&run.result, &run.out);
    let report = read_report(out, "check");
    assert_eq!(report.frames, (0..20).collect::<Vec<u64>>());
    assert_eq!(report.intact.get("FRAM"), Some(&20));
    assert!(report.errors.is_empty(), "{:?}", report.errors);
    // progress counts 20 frames
    assert_logged(r, &["check 20"]);
    assert_cleaned_up(r, out);
}

#[test]
fn every_schema_round_trips_between_processes() {
    let report = checked(
        "count = 20",
        r#"inputs = { frames = "emit.frames", people = "emit.people", meshes = "emit.meshes", contacts = "emit.contacts", scene = "emit.scene" }"#,
    );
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
    let report = checked(
        "count = 3, width = 2048, height = 2048",
        r#"inputs.frames = "emit.frames""#,
    );
    assert_eq!(report.intact.get("FRAM"), Some(&3), "{:?}", report);
}

#[test]
fn latest_policy_keeps_up_with_a_fast_producer_and_still_ends() {
    let report = checked(
        "count = 200",
        r#"config = { delay_ms = 20 }
inputs.frames = { from = "emit.frames", policy = "latest", depth = 1 }"#,
    );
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
    assert_failed(
        r,
        &[
            "stage `relay` failed: exit status 1",
            "about to fail on purpose",
            "failing on purpose at frame 3",
        ],
    );
    assert_cleaned_up(r, out);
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
    // the stage saw SIGTERM, ignored it, and was killed
    assert_failed(
        r,
        &[
            "stage `relay` failed: exit status 1",
            "[stubborn] stubborn: got SIGTERM; ignoring it",
            "troupe: stage `stubborn` did not stop within 3s; killing it",
        ],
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
    assert_cleaned_up(r, out);
}

#[test]
fn sigkill_of_a_middle_stage_takes_the_run_down_cleanly() {
    let dir = temp();
    let (child, out) = start_endless_run(dir.path());
    let relay = wait_for_pid(&out, "relay", Duration::from_secs(1));
    let killed_at = Instant::now();
    // SAFETY: kill(2) on a pid our run started.
    unsafe {
        libc::kill(relay, libc::SIGKILL);
    }
    let r = wait_with_watchdog(child, Duration::from_secs(60));
    let took = killed_at.elapsed();
    assert!(!r.status.success());
    assert_logged(&r, &["stage `relay` failed: killed by signal 9 (SIGKILL)"]);
    assert!(
        took < Duration::from_secs(5),
        "the launcher took {took:?} to notice"
    );
    assert_cleaned_up(&r, &out);
}

#[test]
fn sigint_to_the_launcher_stops_everything_and_cleans_up() {
    let dir = temp();
    let (child, out) = start_endless_run(dir.path());
    let launcher = child.id() as i32;
    // SAFETY: kill(2) on the launcher we started.
    unsafe {
        libc::kill(launcher, libc::SIGINT);
    }
    let r = wait_with_watchdog(child, Duration::from_secs(60));
    assert_eq!(r.status.code(), Some(130), "{}", r.stderr);
    assert_logged(&r, &["interrupted"]);
    assert_cleaned_up(&r, &out);
}

#[test]
fn two_runs_at_once_do_not_interfere() {
    let dir = temp();
    let graph = write_graph(dir.path(), "g.toml", &three_stage_graph(30, 1, ""));
    let outs = [dir.path().join("a"), dir.path().join("b")];
    let children: Vec<_> = outs
        .iter()
        .map(|o| spawn_graph_file(&graph, o, &[]))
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
