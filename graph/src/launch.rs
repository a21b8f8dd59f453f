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
use crate::remote::{Exit, HostEvent, HostLink};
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

/// One stage of the run: a child process of this one, or (`host`) a process another host's agent
/// runs and reports on (`remote`).
pub(crate) struct Running {
    pub(crate) id: String,
    host: Option<String>,
    child: Option<Child>,
    pub(crate) status: Option<Exit>,
    tail: Arc<Mutex<VecDeque<String>>>,
    frames: Arc<Mutex<u64>>,
    /// Frames a source expects to send in all (`@troupe expect N`), when it knows.
    expected: Arc<Mutex<Option<u64>>>,
    readers: Vec<std::thread::JoinHandle<()>>,
}

impl Running {
    fn remote(id: &str, host: &str) -> Self {
        Self {
            id: id.into(),
            host: Some(host.into()),
            child: None,
            status: None,
            tail: Arc::default(),
            frames: Arc::default(),
            expected: Arc::default(),
            readers: Vec::new(),
        }
    }

    /// Takes in the child's exit, if it has exited; true when it just did.
    pub(crate) fn poll(&mut self) -> bool {
        if self.status.is_some() {
            return false;
        }
        if let Some(child) = &mut self.child {
            if let Ok(Some(status)) = child.try_wait() {
                self.status = Some(exit_of(&status));
                return true;
            }
        }
        false
    }

    pub(crate) fn frames(&self) -> u64 {
        self.frames.lock().map(|f| *f).unwrap_or(0)
    }

    pub(crate) fn expected(&self) -> Option<u64> {
        self.expected.lock().ok().and_then(|e| *e)
    }

    pub(crate) fn tail(&self) -> Vec<String> {
        self.tail
            .lock()
            .map(|t| t.iter().cloned().collect())
            .unwrap_or_default()
    }

    /// `stage `x`` or `stage `x` on host `h``.
    fn named(&self) -> String {
        match &self.host {
            Some(h) => format!("stage `{}` on host `{h}`", self.id),
            None => format!("stage `{}`", self.id),
        }
    }
}

fn exit_of(s: &ExitStatus) -> Exit {
    Exit {
        success: s.success(),
        code: s.code(),
        description: describe_status(s),
    }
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
                resources_id: None,
            };
            (s.id.clone(), s.exec.clone(), launch)
        })
        .collect()
}

/// The other hosts of a run, seen from the launcher.
struct Hosts {
    session: zenoh::Session,
    links: Vec<HostLink>,
    heartbeat: crate::remote::Heartbeat,
    /// Hosts that went silent: not waited for at the end.
    lost: Vec<String>,
}

/// The edges that cross hosts: (producer's host, consumer's host, edge), `None` the launcher's.
fn cross_edges(graph: &ResolvedGraph) -> Vec<crate::remote::CrossEdge> {
    let host_of = |id: &str| {
        graph
            .stages
            .iter()
            .find(|s| s.id == id)
            .and_then(|s| s.host.clone())
    };
    let mut edges = Vec::new();
    for s in &graph.stages {
        for i in &s.inputs {
            let from = host_of(&i.from_stage);
            if from != s.host {
                edges.push((
                    from,
                    s.host.clone(),
                    EdgeSpec {
                        name: format!("{}/{}", s.id, i.name),
                        policy: i.policy,
                        depth: i.depth,
                    },
                ));
            }
        }
    }
    edges
}

/// Starts the stages of the other hosts through their agents, and this host's bridges.
fn start_hosts(
    graph: &ResolvedGraph,
    run_id: &str,
    all: &[(String, PathBuf, Launch)],
    resources: &RunResources,
    stop_bridges: &Arc<std::sync::atomic::AtomicBool>,
    bridges: &mut Vec<crate::remote::Bridge>,
    running: &mut Vec<Running>,
) -> Result<Option<Hosts>, String> {
    let used = graph.used_hosts();
    if used.is_empty() {
        return Ok(None);
    }
    let endpoints: Vec<String> = used.values().cloned().collect();
    let session = crate::remote::open_session(None, &endpoints).map_err(|e| e.to_string())?;
    let edges = cross_edges(graph);
    let side = |host: &Option<String>, incoming: bool| -> Vec<EdgeSpec> {
        edges
            .iter()
            .filter(|(from, to, _)| if incoming { to == host } else { from == host })
            .map(|(_, _, e)| e.clone())
            .collect()
    };
    bridges.extend(
        crate::remote::start_bridges(
            &session,
            resources,
            run_id,
            &side(&None, true),
            &side(&None, false),
            stop_bridges,
        )
        .map_err(|e| format!("cannot start a bridge thread: {e}"))?,
    );
    let heartbeat = crate::remote::Heartbeat::start(&session, run_id)
        .map_err(|e| format!("cannot start the heartbeat thread: {e}"))?;
    let mut links = Vec::new();
    for (host, address) in &used {
        let stages: Vec<crate::remote::RemoteStage> = graph
            .stages
            .iter()
            .filter(|s| s.host.as_ref() == Some(host))
            .filter_map(|s| all.iter().find(|(id, _, _)| *id == s.id))
            .map(|(id, exec, launch)| crate::remote::RemoteStage {
                id: id.clone(),
                exec: exec.clone(),
                launch: launch.clone(),
            })
            .collect();
        let request = crate::remote::StartRequest {
            run_id: run_id.into(),
            host: host.clone(),
            stages: stages.clone(),
            bridges_in: side(&Some(host.clone()), true),
            bridges_out: side(&Some(host.clone()), false),
        };
        // started hosts are stopped by the heartbeat's Stop on the way out
        let link = HostLink::start(&session, address, &request)?;
        for s in &stages {
            running.push(Running::remote(&s.id, host));
        }
        eprintln!(
            "troupe: host `{host}` ({address}) runs {}",
            stages
                .iter()
                .map(|s| s.id.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        );
        links.push(link);
    }
    Ok(Some(Hosts {
        session,
        links,
        heartbeat,
        lost: Vec::new(),
    }))
}

/// Takes in what the other hosts said; a host silent for [`crate::remote::HOST_TIMEOUT`] is a
/// failure naming it and its stages.
fn hear_hosts(hosts: &mut Hosts, running: &mut [Running]) -> Option<String> {
    for link in &mut hosts.links {
        for event in link.events() {
            let find = |running: &mut [Running], stage: &str| -> Option<usize> {
                running
                    .iter()
                    .position(|r| r.id == stage && r.host.as_ref() == Some(&link.name))
            };
            match event {
                HostEvent::Alive | HostEvent::Finished { .. } => {}
                HostEvent::Line { stage, line } => {
                    if let Some(i) = find(running, &stage) {
                        forward(&format!("{stage}@{}", link.name), &line, &running[i].tail);
                    }
                }
                HostEvent::Progress { stage, frames } => {
                    if let Some(i) = find(running, &stage) {
                        if let Ok(mut f) = running[i].frames.lock() {
                            *f = frames;
                        }
                    }
                }
                HostEvent::Expect { stage, frames } => {
                    if let Some(i) = find(running, &stage) {
                        if let Ok(mut e) = running[i].expected.lock() {
                            *e = Some(frames);
                        }
                    }
                }
                HostEvent::Exited { stage, exit, .. } => {
                    if let Some(i) = find(running, &stage) {
                        running[i].status = Some(exit);
                    }
                }
            }
        }
    }
    for link in &hosts.links {
        if link.silent_for() > crate::remote::HOST_TIMEOUT && !hosts.lost.contains(&link.name) {
            hosts.lost.push(link.name.clone());
            let stages: Vec<String> = running
                .iter_mut()
                .filter(|r| r.host.as_ref() == Some(&link.name) && r.status.is_none())
                .map(|r| {
                    r.status = Some(Exit {
                        success: false,
                        code: None,
                        description: "lost with its host".into(),
                    });
                    format!("`{}`", r.id)
                })
                .collect();
            return Some(format!(
                "host `{}` ({}) went silent: nothing heard from it for {:.1}s (a network cut, or the machine or its agent died); its stages {} are lost",
                link.name,
                link.address,
                link.silent_for().as_secs_f64(),
                if stages.is_empty() { "(none still running)".to_string() } else { stages.join(", ") },
            ));
        }
    }
    None
}

/// Waits (at most `timeout`) until every host not lost has said its stages stopped and its
/// shared memory is gone.
fn finish_hosts(hosts: &mut Hosts, timeout: Duration) {
    hosts.heartbeat.stop_hosts();
    let until = Instant::now() + timeout;
    let mut waiting: Vec<String> = hosts
        .links
        .iter()
        .map(|l| l.name.clone())
        .filter(|n| !hosts.lost.contains(n))
        .collect();
    while !waiting.is_empty() && Instant::now() < until {
        for link in &mut hosts.links {
            for event in link.events() {
                match event {
                    HostEvent::Finished { problems } => {
                        for p in problems {
                            eprintln!("troupe: warning: host `{}`: {p}", link.name);
                        }
                        waiting.retain(|n| *n != link.name);
                    }
                    HostEvent::Line { stage, line } => {
                        eprintln!("[{stage}@{}] {line}", link.name);
                    }
                    _ => {}
                }
            }
            if link.silent_for() > crate::remote::HOST_TIMEOUT {
                waiting.retain(|n| *n != link.name);
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    for host in waiting {
        eprintln!("troupe: warning: host `{host}` did not confirm that its stages stopped");
    }
    let _ = &hosts.session;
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
    let all = launches(graph, &run_id, &recording_id, options);
    let stop_bridges = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut bridges = Vec::new();
    let mut hosts = match start_hosts(
        graph,
        &run_id,
        &all,
        &resources,
        &stop_bridges,
        &mut bridges,
        &mut running,
    ) {
        Ok(h) => h,
        Err(why) => {
            outcome = Some(RunOutcome::Failed(why));
            None
        }
    };
    for (id, exec, launch) in &all {
        if outcome.is_some() {
            break;
        }
        if graph.stages.iter().any(|s| s.id == *id && s.host.is_some()) {
            continue;
        }
        match spawn_stage(id, exec, launch, None) {
            Ok(r) => running.push(r),
            Err(e) => {
                outcome = Some(RunOutcome::Failed(format!(
                    "cannot start stage `{id}` ({}): {e}",
                    exec.display()
                )));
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
        for r in running.iter_mut() {
            r.poll();
        }
        if let Some(h) = &mut hosts {
            if let Some(why) = hear_hosts(h, &mut running) {
                outcome = Some(RunOutcome::Failed(why));
                break;
            }
        }
        if let Some(first) = running
            .iter()
            .position(|r| r.status.as_ref().is_some_and(|s| !s.success))
        {
            // A stage that stopped because the stage it feeds went away is a consequence: give the
            // cause a moment to show, and report it instead.
            let secondary =
                |r: &Running| r.status.as_ref().and_then(|s| s.code) == Some(PEER_GONE_EXIT as i32);
            let mut culprit = first;
            if secondary(&running[first]) {
                let until = Instant::now() + Duration::from_secs(1);
                while Instant::now() < until {
                    for r in running.iter_mut() {
                        r.poll();
                    }
                    if let Some(h) = &mut hosts {
                        if let Some(why) = hear_hosts(h, &mut running) {
                            outcome = Some(RunOutcome::Failed(why));
                            break;
                        }
                    }
                    if let Some(i) = running.iter().position(|r| {
                        r.status.as_ref().is_some_and(|s| !s.success) && !secondary(r)
                    }) {
                        culprit = i;
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            if outcome.is_some() {
                break;
            }
            // let the log readers catch the last lines
            std::thread::sleep(Duration::from_millis(100));
            if let Some(h) = &mut hosts {
                hear_hosts(h, &mut running);
            }
            let r = &running[culprit];
            let description = r
                .status
                .as_ref()
                .map(|s| s.description.clone())
                .unwrap_or_default();
            let tail = r.tail();
            outcome = Some(RunOutcome::Failed(format!(
                "{} failed: {description}{}",
                r.named(),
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

    if let Some(h) = &hosts {
        h.heartbeat.stop_hosts();
    }
    stop_all(&mut running);
    if let Some(h) = &mut hosts {
        finish_hosts(h, STOP_GRACE + Duration::from_secs(2));
    }
    stop_bridges.store(true, std::sync::atomic::Ordering::Relaxed);
    for b in bridges {
        // a bridge blocked in Zenoh towards a lost host is left behind: the process ends soon
        let until = Instant::now() + Duration::from_secs(1);
        while !b.thread.is_finished() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(10));
        }
        if b.thread.is_finished() {
            b.thread.join().ok();
        }
    }
    drop(hosts);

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

/// Stops this host's stages that still run: SIGTERM, then SIGKILL after the grace period; then
/// joins their log readers.
pub(crate) fn stop_all(running: &mut [Running]) {
    for r in running.iter_mut().filter(|r| r.status.is_none()) {
        if let Some(child) = &r.child {
            // SAFETY: plain kill(2) on our own child's pid.
            unsafe {
                libc::kill(child.id() as i32, libc::SIGTERM);
            }
        }
    }
    let local = |r: &Running| r.status.is_none() && r.child.is_some();
    let deadline = Instant::now() + STOP_GRACE;
    loop {
        for r in running.iter_mut() {
            r.poll();
        }
        if !running.iter().any(local) {
            break;
        }
        if Instant::now() > deadline {
            for r in running.iter_mut().filter(|r| local(r)) {
                eprintln!(
                    "troupe: stage `{}` did not stop within {STOP_GRACE:?}; killing it",
                    r.id
                );
                if let Some(child) = &mut r.child {
                    child.kill().ok();
                    r.status = child.wait().ok().map(|s| exit_of(&s));
                }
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

/// Starts one stage process. `lines`: where its log lines also go, as (stage, line) (an agent
/// sends them on to the launcher).
pub(crate) fn spawn_stage(
    id: &str,
    exec: &std::path::Path,
    launch: &Launch,
    lines: Option<crossbeam_channel::Sender<(String, String)>>,
) -> anyhow::Result<Running> {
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
        let lines = lines.clone();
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
                            if let Some(l) = &lines {
                                l.send((id.clone(), line)).ok();
                            }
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
                        if let Some(l) = &lines {
                            l.send((id.clone(), line)).ok();
                        }
                    }
                })?,
        );
    }
    Ok(Running {
        id: id.into(),
        host: None,
        child: Some(child),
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
