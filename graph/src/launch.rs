//! `troupe run`: starts every stage of a checked graph as its own process, shows progress, and takes
//! the run down cleanly when it ends, when a stage fails, or on Ctrl-C.

use std::collections::{BTreeMap, VecDeque};
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::PathBuf;
use std::process::{Child, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::file::ResolvedGraph;
use crate::recording::RerunSink;
use crate::stage::{new_run_id, Launch, LAUNCH_ENV, PEER_GONE_EXIT};
use crate::transport::{EdgeSpec, RunResources};

/// Lines of each stage's log kept to show when it fails.
const TAIL_LINES: usize = 20;
/// How long stages get to stop after SIGTERM before they are killed.
const STOP_GRACE: Duration = Duration::from_secs(3);

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out_dir: PathBuf,
    pub rerun: RerunSink,
    /// Print a progress line (on by default when stderr is a terminal, else every few seconds).
    pub quiet: bool,
}

/// How a run ended.
#[derive(Debug)]
pub enum RunOutcome {
    /// Every stage ended by itself with status 0.
    Completed,
    /// Stopped by SIGINT or SIGTERM.
    Interrupted,
    /// A stage failed; the message names it, its status and its last log lines.
    Failed(String),
}

struct Running {
    id: String,
    child: Child,
    status: Option<ExitStatus>,
    tail: Arc<Mutex<VecDeque<String>>>,
    frames: Arc<Mutex<u64>>,
    /// Frames a source expects to send in all (`@troupe expect N`), when it knows.
    expected: Arc<Mutex<Option<u64>>>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

fn describe_status(s: &ExitStatus) -> String {
    if let Some(sig) = s.signal() {
        let name = match sig {
            libc::SIGKILL => " (SIGKILL)",
            libc::SIGTERM => " (SIGTERM)",
            libc::SIGINT => " (SIGINT)",
            libc::SIGSEGV => " (SIGSEGV)",
            libc::SIGABRT => " (SIGABRT)",
            _ => "",
        };
        format!("killed by signal {sig}{name}")
    } else {
        format!("exit status {}", s.code().unwrap_or(-1))
    }
}

/// Builds each stage's [`Launch`].
pub fn launches(
    graph: &ResolvedGraph,
    run_id: &str,
    recording_id: &str,
    options: &RunOptions,
) -> Vec<(String, PathBuf, Launch)> {
    let edge_of = |stage: &str, input: &str| -> EdgeSpec {
        let s = graph.stages.iter().find(|s| s.id == stage);
        let i = s.and_then(|s| s.inputs.iter().find(|i| i.name == input));
        EdgeSpec {
            name: format!("{stage}/{input}"),
            policy: i.map(|i| i.policy).unwrap_or(crate::file::QueuePolicy::All),
            depth: i.map(|i| i.depth).unwrap_or(crate::file::DEFAULT_DEPTH),
        }
    };
    graph
        .stages
        .iter()
        .map(|s| {
            let inputs: BTreeMap<String, EdgeSpec> = s
                .inputs
                .iter()
                .map(|i| (i.name.clone(), edge_of(&s.id, &i.name)))
                .collect();
            let outputs: BTreeMap<String, Vec<EdgeSpec>> = s
                .consumers
                .iter()
                .map(|(out, to)| {
                    (
                        out.clone(),
                        to.iter().map(|(st, inp)| edge_of(st, inp)).collect(),
                    )
                })
                .collect();
            let launch = Launch {
                run_id: run_id.into(),
                recording_id: recording_id.into(),
                stage_id: s.id.clone(),
                config: s.config.clone(),
                inputs,
                outputs,
                rerun: options.rerun.clone(),
                out_dir: options.out_dir.clone(),
            };
            (s.id.clone(), s.exec.clone(), launch)
        })
        .collect()
}

/// Runs the graph to its end. Always removes the run's shared-memory resources before returning.
pub fn run_graph(graph: &ResolvedGraph, options: &RunOptions) -> anyhow::Result<RunOutcome> {
    crate::signal::catch_stop_signals();
    std::fs::create_dir_all(&options.out_dir).map_err(|e| {
        anyhow::anyhow!(
            "cannot create the output folder {}: {e}",
            options.out_dir.display()
        )
    })?;
    let run_id = new_run_id();
    let recording_id = format!("troupe-{}-{run_id}", graph.name);
    let resources = RunResources::new(&run_id);
    // the viewer layout first, so that a live viewer shows it before any stage's data arrives; kept
    // (for `connect`) until the run ends
    let _layout = crate::layout::send_layout(&options.rerun, &recording_id)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    eprintln!(
        "troupe: run {run_id} of {} ({} stages) -> {}",
        graph.file.display(),
        graph.stages.len(),
        options.out_dir.display()
    );

    let mut running: Vec<Running> = Vec::new();
    let mut outcome = None;
    for (id, exec, launch) in launches(graph, &run_id, &recording_id, options) {
        match spawn_stage(&id, &exec, &launch) {
            Ok(r) => running.push(r),
            Err(e) => {
                outcome = Some(RunOutcome::Failed(format!(
                    "cannot start stage `{id}` ({}): {e}",
                    exec.display()
                )));
                break;
            }
        }
    }

    let started = Instant::now();
    let mut last_report = Instant::now();
    let tty = std::io::stderr().is_terminal();
    let mut last_line = String::new();
    while outcome.is_none() {
        if crate::signal::stop_requested() {
            outcome = Some(RunOutcome::Interrupted);
            break;
        }
        for r in running.iter_mut().filter(|r| r.status.is_none()) {
            if let Ok(Some(status)) = r.child.try_wait() {
                r.status = Some(status);
            }
        }
        if let Some(first) = running
            .iter()
            .position(|r| r.status.is_some_and(|s| !s.success()))
        {
            // A stage that stopped because the stage it feeds went away is a consequence: give the
            // cause a moment to show, and report it instead.
            let secondary =
                |r: &Running| r.status.and_then(|s| s.code()) == Some(PEER_GONE_EXIT as i32);
            let mut culprit = first;
            if secondary(&running[first]) {
                let until = Instant::now() + Duration::from_secs(1);
                while Instant::now() < until {
                    for r in running.iter_mut().filter(|r| r.status.is_none()) {
                        if let Ok(Some(status)) = r.child.try_wait() {
                            r.status = Some(status);
                        }
                    }
                    if let Some(i) = running
                        .iter()
                        .position(|r| r.status.is_some_and(|s| !s.success()) && !secondary(r))
                    {
                        culprit = i;
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            // let the log readers catch the last lines
            std::thread::sleep(Duration::from_millis(100));
            let r = &running[culprit];
            let status = r.status.expect("failed stage has a status");
            let tail: Vec<String> = r
                .tail
                .lock()
                .map(|t| t.iter().cloned().collect())
                .unwrap_or_default();
            outcome = Some(RunOutcome::Failed(format!(
                "stage `{}` failed: {}{}",
                r.id,
                describe_status(&status),
                if tail.is_empty() {
                    String::from(" (it printed nothing)")
                } else {
                    format!("; its last log lines:\n  | {}", tail.join("\n  | "))
                }
            )));
        }
        if outcome.is_some() {
            break;
        }
        if running.iter().all(|r| r.status.is_some()) {
            outcome = Some(RunOutcome::Completed);
            break;
        }
        let every = if tty {
            Duration::from_millis(500)
        } else {
            Duration::from_secs(5)
        };
        if !options.quiet && last_report.elapsed() >= every {
            let line = progress_line(&running, started.elapsed());
            if line != last_line {
                if tty {
                    eprint!("\r\x1b[2K{line}");
                } else {
                    eprintln!("{line}");
                }
                std::io::stderr().flush().ok();
                last_line = line;
            }
            last_report = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    if tty && !last_line.is_empty() {
        eprintln!();
    }

    // stop whatever still runs: SIGTERM, then SIGKILL after the grace period
    for r in running.iter_mut().filter(|r| r.status.is_none()) {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe {
            libc::kill(r.child.id() as i32, libc::SIGTERM);
        }
    }
    let deadline = Instant::now() + STOP_GRACE;
    loop {
        for r in running.iter_mut().filter(|r| r.status.is_none()) {
            if let Ok(Some(s)) = r.child.try_wait() {
                r.status = Some(s);
            }
        }
        if running.iter().all(|r| r.status.is_some()) {
            break;
        }
        if Instant::now() > deadline {
            for r in running.iter_mut().filter(|r| r.status.is_none()) {
                eprintln!(
                    "troupe: stage `{}` did not stop within {STOP_GRACE:?}; killing it",
                    r.id
                );
                r.child.kill().ok();
                r.status = r.child.wait().ok();
            }
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for r in running.iter_mut() {
        for t in r.readers.drain(..) {
            t.join().ok();
        }
    }

    for problem in resources.remove_all() {
        eprintln!("troupe: warning: {problem}");
    }
    let outcome = outcome.unwrap_or(RunOutcome::Completed);
    if matches!(outcome, RunOutcome::Completed) {
        eprintln!(
            "{}",
            progress_line(&running, started.elapsed()).replacen("progress", "done", 1)
        );
    }
    Ok(outcome)
}

fn progress_line(running: &[Running], elapsed: Duration) -> String {
    let secs = elapsed.as_secs_f64().max(1e-3);
    let parts: Vec<String> = running
        .iter()
        .map(|r| {
            let n = r.frames.lock().map(|f| *f).unwrap_or(0);
            format!("{} {n} ({:.1}/s)", r.id, n as f64 / secs)
        })
        .collect();
    let mut line = format!("progress [{:.1}s] frames: {}", secs, parts.join(" | "));
    // an ETA when the sources know how many frames they send: at the slowest stage's pace
    let expected: Vec<u64> = running
        .iter()
        .filter_map(|r| r.expected.lock().ok().and_then(|e| *e))
        .collect();
    let slowest = running
        .iter()
        .map(|r| r.frames.lock().map(|f| *f).unwrap_or(0))
        .min()
        .unwrap_or(0);
    if !expected.is_empty() && slowest > 0 {
        let total: u64 = expected.iter().sum();
        let left = total.saturating_sub(slowest) as f64;
        line += &format!(
            " | ETA {:.0} s ({slowest} of {total} frames)",
            left / (slowest as f64 / secs)
        );
    }
    line
}

fn spawn_stage(id: &str, exec: &std::path::Path, launch: &Launch) -> anyhow::Result<Running> {
    // a `.py` stage runs under the home's Python (`describe::stage_command`)
    let mut cmd = crate::describe::stage_command(exec);
    cmd.env(LAUNCH_ENV, serde_json::to_string(launch)?)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    // a Ctrl-C reaches the launcher only, which stops the stages in order; a stage dies with its
    // launcher, even one killed by SIGKILL
    crate::signal::stop_with_this_process(&mut cmd);
    let mut child = cmd.spawn()?;
    let tail = Arc::new(Mutex::new(VecDeque::new()));
    let frames = Arc::new(Mutex::new(0u64));
    let expected = Arc::new(Mutex::new(None));
    let mut readers = Vec::new();
    if let Some(out) = child.stdout.take() {
        let (frames, tail, id) = (frames.clone(), tail.clone(), id.to_string());
        let expected = expected.clone();
        readers.push(
            std::thread::Builder::new()
                .name(format!("{id}-stdout"))
                .spawn(move || {
                    for line in BufReader::new(out).lines().map_while(Result::ok) {
                        if let Some(n) = line.strip_prefix("@troupe progress ") {
                            if let (Ok(n), Ok(mut f)) = (n.trim().parse::<u64>(), frames.lock()) {
                                *f = n;
                            }
                        } else if let Some(n) = line.strip_prefix("@troupe expect ") {
                            if let (Ok(n), Ok(mut e)) = (n.trim().parse::<u64>(), expected.lock()) {
                                *e = Some(n);
                            }
                        } else {
                            forward(&id, &line, &tail);
                        }
                    }
                })?,
        );
    }
    if let Some(err) = child.stderr.take() {
        let (tail, id) = (tail.clone(), id.to_string());
        readers.push(
            std::thread::Builder::new()
                .name(format!("{id}-stderr"))
                .spawn(move || {
                    for line in BufReader::new(err).lines().map_while(Result::ok) {
                        forward(&id, &line, &tail);
                    }
                })?,
        );
    }
    Ok(Running {
        id: id.into(),
        child,
        status: None,
        tail,
        frames,
        expected,
        readers,
    })
}

fn forward(id: &str, line: &str, tail: &Mutex<VecDeque<String>>) {
    eprintln!("[{id}] {line}");
    if let Ok(mut t) = tail.lock() {
        if t.len() == TAIL_LINES {
            t.pop_front();
        }
        t.push_back(line.to_string());
    }
}
