//! Graphs that span machines: the `[hosts]` of a graph file, `troupe agent`, and graph edges that
//! cross hosts over Zenoh.
//!
//! One launcher (`troupe run`, on the machine where the run is started) coordinates the run: it
//! gives out the run id and the Rerun recording id, asks every other host's agent to start that
//! host's stages ([`StartRequest`], a Zenoh query to `troupe/agent/<host>/start`), watches them
//! through the events the agent publishes ([`HostEvent`]: log lines, progress, exits, a heartbeat)
//! and stops them ([`LauncherEvent::Stop`]). Either side that hears nothing from the other for
//! [`HOST_TIMEOUT`] takes the run down: the launcher names the host and its stages, an agent stops
//! its stages and removes their shared memory.
//!
//! Edges between two stages of one host stay iceoryx2 shared memory. An edge that crosses hosts is
//! bridged: on the producer's host a bridge thread is the edge's consumer ([`bridge_out`]), on
//! the consumer's host another is its producer ([`bridge_in`]); between them each message travels
//! as one Zenoh sample, the [`MessageHeader`]'s bytes followed by the payload, so neither stage can
//! tell. Under `all` the producer's bridge acknowledges a message only when the remote consumer
//! has consumed it (the consumer's bridge publishes its count of consumed messages, the credits),
//! so the producer never has more than `depth` messages unconsumed across both hosts. Under
//! `latest` the producer's bridge acknowledges at once and publishes with Zenoh's `Drop`
//! congestion control, and the consumer's bridge keeps only the newest `depth` samples.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use troupe_schemas::MessageHeader;
use zenoh::qos::CongestionControl;
use zenoh::Wait;

use crate::file::QueuePolicy;
use crate::stage::Launch;
use crate::transport::{
    create_node, event_notifier, EdgeReceiver, EdgeSender, EdgeSpec, RunResources, TransportError,
    WAKE_INTERVAL,
};

/// Silence after which a host (or, seen from an agent, the launcher) counts as gone.
pub const HOST_TIMEOUT: Duration = Duration::from_secs(2);
/// How often both sides say they are alive.
pub const HEARTBEAT: Duration = Duration::from_millis(250);
/// How long the consumer's bridge of a `latest` edge waits, after end-of-stream, for messages the
/// queue may have overwritten (they are never acknowledged).
const LATEST_GRACE: Duration = Duration::from_secs(2);
/// How long the launcher tries to reach a host's agent at start-up.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("cannot open a Zenoh session ({what}): {why}")]
    Session { what: String, why: String },
    #[error("Zenoh `{key}`: {why}")]
    Zenoh { key: String, why: String },
    #[error(transparent)]
    Transport(#[from] TransportError),
}

/// Host names: lower-case letters, digits, `_` and `-`, at most 32 (they become part of file
/// names and Zenoh keys).
pub fn valid_host_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 32
        && name
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_' || c == '-')
}

/// Checks a Zenoh TCP endpoint, `tcp/<address>:<port>` (`tcp/192.168.1.20:7447`,
/// `tcp/[fe80::1]:7447`, `tcp/gpu.local:7447`), and returns its address and port.
pub fn parse_endpoint(endpoint: &str) -> Result<(String, u16), String> {
    let expected = || {
        format!("`{endpoint}` is not a Zenoh TCP endpoint; write `tcp/<address>:<port>`, e.g. `tcp/192.168.1.20:7447`")
    };
    let rest = endpoint.strip_prefix("tcp/").ok_or_else(expected)?;
    let (host, port) = rest.rsplit_once(':').ok_or_else(expected)?;
    let port: u16 = port.parse().map_err(|_| expected())?;
    let bare = host.trim_start_matches('[').trim_end_matches(']');
    if bare.is_empty()
        || port == 0
        || !bare
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || ".-:_".contains(c))
    {
        return Err(expected());
    }
    Ok((host.to_string(), port))
}

/// A Zenoh peer session that only talks to the endpoints it is given: no multicast scouting,
/// TCP only. `listen`: where an agent accepts its launcher; `connect`: the agents a launcher reaches.
pub fn open_session(
    listen: Option<&str>,
    connect: &[String],
) -> Result<zenoh::Session, RemoteError> {
    let what = match listen {
        Some(l) => format!("listening on {l}"),
        None => format!("connecting to {}", connect.join(", ")),
    };
    let fail = |why: String| RemoteError::Session {
        what: what.clone(),
        why,
    };
    let mut config = zenoh::Config::default();
    let json = |v: &[&str]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let listen: Vec<&str> = listen.into_iter().collect();
    let connect: Vec<&str> = connect.iter().map(String::as_str).collect();
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("listen/endpoints", json(&listen)),
        ("connect/endpoints", json(&connect)),
        // Zenoh closes a link it has not heard from for its lease (10 s by default): a network
        // cut then held the run's stop for 10 s; 2 s matches the hosts' own `HOST_TIMEOUT`
        (
            "transport/link/tx/lease",
            HOST_TIMEOUT.as_millis().to_string(),
        ),
    ] {
        config
            .insert_json5(key, &value)
            .map_err(|e| fail(format!("config `{key}`: {e}")))?;
    }
    zenoh::open(config).wait().map_err(|e| fail(e.to_string()))
}

fn zenoh_error(key: &str) -> impl Fn(zenoh::Error) -> RemoteError + '_ {
    move |e| RemoteError::Zenoh {
        key: key.into(),
        why: e.to_string(),
    }
}

/// The id under which host `host`'s stages of run `run_id` keep their iceoryx2 resources: as long
/// as a run id (16 hex digits), since iceoryx2's socket paths may not grow (108 bytes at most), and
/// different from the run id, so that two hosts sharing one `/dev/shm` never meet.
pub fn host_resources_id(run_id: &str, host: &str) -> String {
    let mut z = format!("{run_id}/{host}")
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
        });
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    format!("{:016x}", z ^ (z >> 31))
}

/// The key an agent answers start requests on.
pub fn start_key(host: &str) -> String {
    format!("troupe/agent/{host}/start")
}

/// The key a host publishes its [`HostEvent`]s on.
pub fn host_events_key(run_id: &str, host: &str) -> String {
    format!("troupe/run/{run_id}/host/{host}")
}

/// The key the launcher publishes its [`LauncherEvent`]s on.
pub fn launcher_key(run_id: &str) -> String {
    format!("troupe/run/{run_id}/launcher")
}

fn edge_key(run_id: &str, edge: &str, what: &str) -> String {
    format!("troupe/run/{run_id}/edge/{edge}/{what}")
}

/// One stage a host runs.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RemoteStage {
    pub id: String,
    /// The executable as the launcher's machine found it; an agent that has no such file looks
    /// for one of the same name beside itself or on its `PATH`.
    pub exec: PathBuf,
    pub launch: Launch,
}

/// What the launcher asks of a host's agent.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StartRequest {
    pub run_id: String,
    pub host: String,
    pub stages: Vec<RemoteStage>,
    /// Edges whose consumer is on this host and producer elsewhere.
    pub bridges_in: Vec<EdgeSpec>,
    /// Edges whose producer is on this host and consumer elsewhere.
    pub bridges_out: Vec<EdgeSpec>,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub enum StartReply {
    Started,
    Refused(String),
}

/// How a stage process ended, on whichever host.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Exit {
    pub success: bool,
    pub code: Option<i32>,
    /// `exit status 1`, `killed by signal 9 (SIGKILL)`.
    pub description: String,
}

/// What an agent tells the launcher.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub enum HostEvent {
    Alive,
    Line {
        stage: String,
        line: String,
    },
    Progress {
        stage: String,
        frames: u64,
    },
    Expect {
        stage: String,
        frames: u64,
    },
    Exited {
        stage: String,
        exit: Exit,
        tail: Vec<String>,
    },
    /// The host's stages have stopped and its shared memory is removed (`problems`: what was not).
    Finished {
        problems: Vec<String>,
    },
}

/// What the launcher tells the agents.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub enum LauncherEvent {
    Alive,
    Stop,
}

fn decode_json<T: serde::de::DeserializeOwned>(bytes: &zenoh::bytes::ZBytes) -> Option<T> {
    serde_json::from_slice(&bytes.to_bytes()).ok()
}

/// The launcher's side of one remote host: start, events, stop.
pub struct HostLink {
    pub name: String,
    pub address: String,
    events: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    pub last_heard: Instant,
}

impl HostLink {
    /// Subscribes to the host's events, then asks its agent to start `request` (retrying until
    /// [`CONNECT_TIMEOUT`] while the agent cannot be reached). The error says what to do.
    pub fn start(
        session: &zenoh::Session,
        address: &str,
        request: &StartRequest,
    ) -> Result<Self, String> {
        let name = request.host.clone();
        let key = host_events_key(&request.run_id, &name);
        let events = session
            .declare_subscriber(&key)
            .wait()
            .map_err(|e| format!("host `{name}`: cannot subscribe to its events: {e}"))?;
        let payload = serde_json::to_vec(request).map_err(|e| e.to_string())?;
        let key = start_key(&name);
        let until = Instant::now() + CONNECT_TIMEOUT;
        loop {
            let replies = session
                .get(&key)
                .payload(payload.clone())
                // the answer as soon as it comes, not when the query is closed
                .consolidation(zenoh::query::ConsolidationMode::None)
                .timeout(CONNECT_TIMEOUT)
                .wait()
                .map_err(|e| format!("host `{name}`: cannot send it the run: {e}"))?;
            let mut answered = None;
            if let Ok(reply) = replies.recv() {
                answered = Some(match reply.result() {
                    Ok(sample) => {
                        decode_json::<StartReply>(sample.payload()).unwrap_or_else(|| {
                            StartReply::Refused(
                                "its answer was not understood (is it the same version of troupe?)"
                                    .into(),
                            )
                        })
                    }
                    Err(e) => StartReply::Refused(
                        String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
                    ),
                });
            }
            match answered {
                Some(StartReply::Started) => {
                    return Ok(Self {
                        name,
                        address: address.into(),
                        events,
                        last_heard: Instant::now(),
                    })
                }
                Some(StartReply::Refused(why)) => {
                    return Err(format!("host `{name}` ({address}) refused the run: {why}"))
                }
                None if Instant::now() < until => std::thread::sleep(Duration::from_millis(100)),
                None => {
                    return Err(format!(
                        "host `{name}` ({address}) did not answer within {}s: start `troupe agent --name {name} --listen {address}` on it, or correct its address in the graph's [hosts]",
                        CONNECT_TIMEOUT.as_secs()
                    ))
                }
            }
        }
    }

    /// Events that arrived since the last call.
    pub fn events(&mut self) -> Vec<HostEvent> {
        let mut out = Vec::new();
        while let Ok(Some(sample)) = self.events.try_recv() {
            self.last_heard = Instant::now();
            if let Some(e) = decode_json(sample.payload()) {
                out.push(e);
            }
        }
        out
    }

    pub fn silent_for(&self) -> Duration {
        self.last_heard.elapsed()
    }
}

/// The launcher's heartbeat and stop: a thread that publishes [`LauncherEvent::Alive`] every
/// [`HEARTBEAT`] until dropped.
pub struct Heartbeat {
    session: zenoh::Session,
    key: String,
    done: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Heartbeat {
    pub fn start(session: &zenoh::Session, run_id: &str) -> std::io::Result<Self> {
        let done = Arc::new(AtomicBool::new(false));
        let key = launcher_key(run_id);
        let (s, k, d) = (session.clone(), key.clone(), done.clone());
        let thread = std::thread::Builder::new()
            .name("heartbeat".into())
            .spawn(move || {
                let alive = serde_json::to_vec(&LauncherEvent::Alive).unwrap_or_default();
                while !d.load(Ordering::Relaxed) {
                    s.put(&k, alive.clone()).wait().ok();
                    std::thread::sleep(HEARTBEAT);
                }
            })?;
        Ok(Self {
            session: session.clone(),
            key,
            done,
            thread: Some(thread),
        })
    }

    /// Tells every agent of the run to stop its stages.
    pub fn stop_hosts(&self) {
        if let Ok(stop) = serde_json::to_vec(&LauncherEvent::Stop) {
            self.session.put(&self.key, stop).wait().ok();
        }
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
    }
}

/// A running bridge thread; it ends by itself after end-of-stream, or when `stop` is set.
pub struct Bridge {
    pub edge: String,
    pub thread: std::thread::JoinHandle<Result<(), RemoteError>>,
}

/// Starts one bridge thread per edge: [`bridge_out`] for `outs`, [`bridge_in`] for `ins`.
pub fn start_bridges(
    session: &zenoh::Session,
    resources: &RunResources,
    run_id: &str,
    ins: &[EdgeSpec],
    outs: &[EdgeSpec],
    stop: &Arc<AtomicBool>,
) -> std::io::Result<Vec<Bridge>> {
    let mut bridges = Vec::new();
    for (edge, incoming) in ins
        .iter()
        .map(|e| (e, true))
        .chain(outs.iter().map(|e| (e, false)))
    {
        let (s, r, id, e, st) = (
            session.clone(),
            resources.clone(),
            run_id.to_string(),
            edge.clone(),
            stop.clone(),
        );
        let thread = std::thread::Builder::new()
            .name(format!("bridge {}", edge.name))
            .spawn(move || {
                if incoming {
                    bridge_in(&s, &r, &id, &e, &st)
                } else {
                    bridge_out(&s, &r, &id, &e, &st)
                }
            })?;
        bridges.push(Bridge {
            edge: edge.name.clone(),
            thread,
        });
    }
    Ok(bridges)
}

/// One message as a Zenoh payload: the header's bytes, then the payload.
pub fn encode_sample(header: &MessageHeader, payload: &[u8]) -> Vec<u8> {
    let size = std::mem::size_of::<MessageHeader>();
    let mut bytes = Vec::with_capacity(size + payload.len());
    // SAFETY: `MessageHeader` is `#[repr(C)]` plain integers without padding (its size is the sum
    // of its fields'), so its bytes are initialised and may be read as `u8`.
    let raw =
        unsafe { std::slice::from_raw_parts((header as *const MessageHeader).cast::<u8>(), size) };
    bytes.extend_from_slice(raw);
    bytes.extend_from_slice(payload);
    bytes
}

/// The header and payload of a Zenoh payload made by [`encode_sample`].
pub fn decode_sample(bytes: &[u8]) -> Option<(MessageHeader, &[u8])> {
    let size = std::mem::size_of::<MessageHeader>();
    if bytes.len() < size {
        return None;
    }
    // SAFETY: `bytes` holds at least `size` bytes; every bit pattern is a valid `MessageHeader`
    // (plain integers); `read_unaligned` needs no alignment.
    let header = unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<MessageHeader>()) };
    Some((header, &bytes[size..]))
}

/// Waits until `publisher` has a subscriber on the other host (Zenoh sends nothing to subscribers
/// it does not yet know of, so a message put before would be lost), or `stop`.
fn wait_matching(
    publisher: &zenoh::pubsub::Publisher<'_>,
    stop: &AtomicBool,
) -> Result<(), RemoteError> {
    while !publisher
        .matching_status()
        .wait()
        .is_ok_and(|m| m.matching())
    {
        if stop.load(Ordering::Relaxed) {
            return Err(TransportError::Stopped.into());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}

/// The producer's host side of a cross-host edge: the local edge's consumer, each message
/// published over Zenoh; under `all` acknowledged to the producer as the remote consumer's credits
/// come back.
pub fn bridge_out(
    session: &zenoh::Session,
    resources: &RunResources,
    run_id: &str,
    edge: &EdgeSpec,
    stop: &AtomicBool,
) -> Result<(), RemoteError> {
    let config = resources.config()?;
    let node = create_node("troupe-bridge-out", &config)?;
    let data_key = edge_key(run_id, &edge.name, "data");
    let publisher = session
        .declare_publisher(&data_key)
        .congestion_control(match edge.policy {
            QueuePolicy::All => CongestionControl::Block,
            QueuePolicy::Latest => CongestionControl::Drop,
        })
        .wait()
        .map_err(zenoh_error(&data_key))?;
    // the producer starts sending once this consumer has said hello: only when the other host
    // listens
    wait_matching(&publisher, stop)?;
    let receiver = EdgeReceiver::create(&node, edge)?;
    // credits: a helper thread takes them from Zenoh and wakes this one on the edge's data event
    let credits = Arc::new(Mutex::new(0u64));
    let done = Arc::new(AtomicBool::new(false));
    let helper = {
        let (session, credits, done) = (session.clone(), credits.clone(), done.clone());
        let credit_key = edge_key(run_id, &edge.name, "credit");
        let subscriber = session
            .declare_subscriber(&credit_key)
            .wait()
            .map_err(zenoh_error(&credit_key))?;
        let (config, event) = (config.clone(), format!("{}/data", edge.name));
        std::thread::Builder::new()
            .name(format!("credits {}", edge.name))
            .spawn(move || -> Result<(), RemoteError> {
                let node = create_node("troupe-bridge-credits", &config)?;
                let wake = event_notifier(&node, &event)?;
                while !done.load(Ordering::Relaxed) {
                    if let Ok(Some(sample)) = subscriber.recv_timeout(WAKE_INTERVAL) {
                        let bytes = sample.payload().to_bytes();
                        if let Ok(count) = <[u8; 8]>::try_from(&bytes[..]) {
                            if let Ok(mut c) = credits.lock() {
                                *c = (*c).max(u64::from_le_bytes(count));
                            }
                            wake.notify().ok();
                        }
                    }
                }
                Ok(())
            })
            .map_err(|e| RemoteError::Zenoh {
                key: data_key.clone(),
                why: e.to_string(),
            })?
    };
    let result = (|| -> Result<(), RemoteError> {
        let (mut forwarded, mut acked, mut ended) = (0u64, 0u64, false);
        loop {
            receiver.clear_event();
            while let Some(sample) = receiver.receive()? {
                let header = *sample.user_header();
                publisher
                    .put(encode_sample(&header, sample.payload()))
                    .wait()
                    .map_err(zenoh_error(&data_key))?;
                drop(sample);
                forwarded += 1;
                ended |= header.is_end_of_stream();
                if edge.policy == QueuePolicy::Latest {
                    receiver.ack(1)?;
                    acked += 1;
                }
            }
            if edge.policy == QueuePolicy::All {
                let credit = credits.lock().map(|c| *c).unwrap_or(acked);
                if credit > acked {
                    receiver.ack(credit - acked)?;
                    acked = credit;
                }
            }
            if ended && acked >= forwarded {
                return Ok(());
            }
            if stop.load(Ordering::Relaxed) {
                return Err(TransportError::Stopped.into());
            }
            receiver.listener().timed_wait(|_| {}, WAKE_INTERVAL).ok();
        }
    })();
    done.store(true, Ordering::Relaxed);
    helper.join().ok();
    result
}

/// The consumer's host side of a cross-host edge: the local edge's producer, fed from Zenoh;
/// publishes how many messages its consumer has consumed (the credits).
pub fn bridge_in(
    session: &zenoh::Session,
    resources: &RunResources,
    run_id: &str,
    edge: &EdgeSpec,
    stop: &AtomicBool,
) -> Result<(), RemoteError> {
    let config = resources.config()?;
    let node = create_node("troupe-bridge-in", &config)?;
    let mut sender = EdgeSender::create(&node, edge, 64 * 1024)?;
    let credit_key = edge_key(run_id, &edge.name, "credit");
    let credit = session
        .declare_publisher(&credit_key)
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zenoh_error(&credit_key))?;
    // arrivals: a helper thread takes them from Zenoh into `queue` and wakes this one on the
    // edge's ack event
    let queue: Arc<Mutex<VecDeque<Vec<u8>>>> = Arc::new(Mutex::new(VecDeque::new()));
    let done = Arc::new(AtomicBool::new(false));
    let data_key = edge_key(run_id, &edge.name, "data");
    let helper = {
        let (queue, done) = (queue.clone(), done.clone());
        let subscriber = session
            .declare_subscriber(&data_key)
            .wait()
            .map_err(zenoh_error(&data_key))?;
        let (config, event) = (config.clone(), format!("{}/ack/event", edge.name));
        let keep = match edge.policy {
            QueuePolicy::All => usize::MAX,
            QueuePolicy::Latest => edge.depth,
        };
        std::thread::Builder::new()
            .name(format!("arrivals {}", edge.name))
            .spawn(move || -> Result<(), RemoteError> {
                let node = create_node("troupe-bridge-arrivals", &config)?;
                let wake = event_notifier(&node, &event)?;
                while !done.load(Ordering::Relaxed) {
                    if let Ok(Some(sample)) = subscriber.recv_timeout(WAKE_INTERVAL) {
                        if let Ok(mut q) = queue.lock() {
                            q.push_back(sample.payload().to_bytes().into_owned());
                            // `latest`: the stale ones go first (end-of-stream is never dropped)
                            while q.len() > keep {
                                let eos = q
                                    .front()
                                    .and_then(|b| decode_sample(b))
                                    .is_some_and(|(h, _)| h.is_end_of_stream());
                                if eos {
                                    break;
                                }
                                q.pop_front();
                            }
                        }
                        wake.notify().ok();
                    }
                }
                Ok(())
            })
            .map_err(|e| RemoteError::Zenoh {
                key: data_key.clone(),
                why: e.to_string(),
            })?
    };
    let result = (|| -> Result<(), RemoteError> {
        // after the data subscription above: the other side waits for that one first
        wait_matching(&credit, stop)?;
        let (mut published, mut ended) = (0u64, None::<Instant>);
        loop {
            let consumed = sender.wait_acks(WAKE_INTERVAL)?;
            if consumed > published {
                credit
                    .put(consumed.to_le_bytes().to_vec())
                    .wait()
                    .map_err(zenoh_error(&credit_key))?;
                published = consumed;
            }
            // everything consumed; under `latest` the queue may have overwritten some, which are
            // never acknowledged: then a short grace for the last ones
            if let Some(at) = ended {
                let grace = edge.policy == QueuePolicy::Latest && at.elapsed() > LATEST_GRACE;
                if sender.unconsumed() == 0 || grace {
                    return Ok(());
                }
            }
            if stop.load(Ordering::Relaxed) {
                return Err(TransportError::Stopped.into());
            }
            loop {
                let next = queue.lock().ok().and_then(|mut q| q.pop_front());
                let Some(bytes) = next else { break };
                let Some((header, payload)) = decode_sample(&bytes) else {
                    return Err(RemoteError::Zenoh {
                        key: data_key.clone(),
                        why: format!("a sample of {} bytes is shorter than a header", bytes.len()),
                    });
                };
                sender.send_with(&header, payload.len(), stop, |out| {
                    crate::transport::write_message(&[payload], out)
                })?;
                if header.is_end_of_stream() {
                    ended = Some(Instant::now());
                }
            }
        }
    })();
    done.store(true, Ordering::Relaxed);
    helper.join().ok();
    result
}

/// The edges of a graph that cross hosts, as (producer's host, consumer's host, edge); `None`
/// is the launcher's machine.
pub type CrossEdge = (Option<String>, Option<String>, EdgeSpec);

/// `troupe agent --name NAME --listen ENDPOINT`: serves runs, one at a time, until SIGINT/SIGTERM.
pub fn agent_main(name: &str, listen: &str) -> anyhow::Result<()> {
    crate::signal::catch_stop_signals();
    if !valid_host_name(name) {
        anyhow::bail!(
            "`--name {name}`: a host name may only hold lower-case letters, digits, `_` and `-` (at most 32), as in the graph's [hosts]"
        );
    }
    parse_endpoint(listen).map_err(|e| anyhow::anyhow!("`--listen`: {e}"))?;
    let session = open_session(Some(listen), &[])?;
    let key = start_key(name);
    let queryable = session
        .declare_queryable(&key)
        .wait()
        .map_err(zenoh_error(&key))?;
    eprintln!("troupe agent `{name}`: listening on {listen}");
    while !crate::signal::stop_requested() {
        let Ok(Some(query)) = queryable.recv_timeout(WAKE_INTERVAL) else {
            continue;
        };
        let request: Option<StartRequest> = query.payload().and_then(decode_json);
        let reply = |r: &StartReply| {
            if let Ok(bytes) = serde_json::to_vec(r) {
                query.reply(query.key_expr().clone(), bytes).wait().ok();
            }
        };
        let Some(request) = request else {
            reply(&StartReply::Refused(
                "the run request was not understood (is it the same version of troupe?)".into(),
            ));
            continue;
        };
        if request.host != name {
            reply(&StartReply::Refused(format!(
                "this agent is host `{name}`, not `{}`",
                request.host
            )));
            continue;
        }
        serve_run(&session, name, &request, &queryable, query);
    }
    eprintln!("troupe agent `{name}`: stopped");
    Ok(())
}

/// Runs one host's part of a run until the launcher stops it or goes silent.
fn serve_run(
    session: &zenoh::Session,
    host: &str,
    request: &StartRequest,
    queryable: &zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    query: zenoh::query::Query,
) {
    // answered once, then closed (the launcher waits for the answer, not for the close)
    let query = std::cell::RefCell::new(Some(query));
    let reply = |r: &StartReply| {
        if let (Some(q), Ok(bytes)) = (query.borrow_mut().take(), serde_json::to_vec(r)) {
            q.reply(q.key_expr().clone(), bytes).wait().ok();
        }
    };
    let run_id = &request.run_id;
    let resources = RunResources::new(&host_resources_id(run_id, host));
    let events_key = host_events_key(run_id, host);
    // events are never dropped on a busy link (log lines, exits)
    let events = match session
        .declare_publisher(events_key.clone())
        .congestion_control(CongestionControl::Block)
        .wait()
    {
        Ok(p) => p,
        Err(e) => {
            reply(&StartReply::Refused(format!(
                "cannot publish its events: {e}"
            )));
            return;
        }
    };
    let publish = |e: &HostEvent| {
        if let Ok(bytes) = serde_json::to_vec(e) {
            events.put(bytes).wait().ok();
        }
    };
    // Zenoh sends a publication only to subscribers it knows of: wait (briefly) until the
    // launcher's subscription has reached this host, so that no early event is lost
    let until = Instant::now() + CONNECT_TIMEOUT;
    while Instant::now() < until && !events.matching_status().wait().is_ok_and(|m| m.matching()) {
        std::thread::sleep(Duration::from_millis(10));
    }
    let launcher = match session.declare_subscriber(launcher_key(run_id)).wait() {
        Ok(s) => s,
        Err(e) => {
            reply(&StartReply::Refused(format!(
                "cannot hear the launcher: {e}"
            )));
            return;
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let (lines_tx, lines_rx) = crossbeam_channel::unbounded::<(String, String)>();
    let mut bridges = Vec::new();
    let mut running = Vec::new();
    let started = (|| -> Result<(), String> {
        bridges = start_bridges(
            session,
            &resources,
            run_id,
            &request.bridges_in,
            &request.bridges_out,
            &stop,
        )
        .map_err(|e| format!("cannot start a bridge thread: {e}"))?;
        for s in &request.stages {
            let exec = if s.exec.is_file() {
                s.exec.clone()
            } else {
                let file = s.exec.file_name().unwrap_or_default().to_string_lossy();
                crate::describe::find_executable(&file, std::path::Path::new("."))
                    .map_err(|e| format!("stage `{}`: {e}", s.id))?
            };
            let mut launch = s.launch.clone();
            launch.resources_id = Some(resources.run_id.clone());
            let r = crate::launch::spawn_stage(&s.id, &exec, &launch, Some(lines_tx.clone()))
                .map_err(|e| format!("cannot start stage `{}` ({}): {e}", s.id, exec.display()))?;
            running.push(r);
        }
        Ok(())
    })();
    let stages: Vec<&str> = request.stages.iter().map(|s| s.id.as_str()).collect();
    match &started {
        Ok(()) => {
            eprintln!(
                "troupe agent `{host}`: run {run_id}: started {}",
                stages.join(", ")
            );
            reply(&StartReply::Started);
        }
        Err(why) => reply(&StartReply::Refused(why.clone())),
    }
    let mut last_heard = Instant::now();
    let mut last_beat = Instant::now() - HEARTBEAT;
    let mut reported: BTreeMap<String, (u64, Option<u64>)> = BTreeMap::new();
    let why_stopped = loop {
        if started.is_err() {
            break "it could not start".to_string();
        }
        if crate::signal::stop_requested() {
            break "the agent was asked to stop".into();
        }
        let mut stop_asked = false;
        while let Ok(Some(sample)) = launcher.try_recv() {
            last_heard = Instant::now();
            stop_asked |= matches!(decode_json(sample.payload()), Some(LauncherEvent::Stop));
        }
        if stop_asked {
            break "the launcher stopped the run".into();
        }
        if last_heard.elapsed() > HOST_TIMEOUT {
            break format!(
                "the launcher went silent for {:.1}s",
                last_heard.elapsed().as_secs_f64()
            );
        }
        // another launcher asking meanwhile is turned away
        while let Ok(Some(q)) = queryable.try_recv() {
            let same = q
                .payload()
                .and_then(decode_json::<StartRequest>)
                .is_some_and(|r| r.run_id == *run_id);
            let answer = if same {
                StartReply::Started
            } else {
                StartReply::Refused(format!("host `{host}` is busy with run {run_id}"))
            };
            if let Ok(bytes) = serde_json::to_vec(&answer) {
                q.reply(q.key_expr().clone(), bytes).wait().ok();
            }
        }
        while let Ok((stage, line)) = lines_rx.try_recv() {
            publish(&HostEvent::Line { stage, line });
        }
        for r in running.iter_mut() {
            let frames = r.frames();
            let expected = r.expected();
            let last = reported.entry(r.id.clone()).or_insert((0, None));
            if frames != last.0 {
                publish(&HostEvent::Progress {
                    stage: r.id.clone(),
                    frames,
                });
            }
            if let (Some(n), None) = (expected, last.1) {
                publish(&HostEvent::Expect {
                    stage: r.id.clone(),
                    frames: n,
                });
            }
            *last = (frames, expected);
            if r.status.is_none() && r.poll() {
                // the last lines first
                std::thread::sleep(Duration::from_millis(50));
                while let Ok((stage, line)) = lines_rx.try_recv() {
                    publish(&HostEvent::Line { stage, line });
                }
                if let Some(exit) = &r.status {
                    publish(&HostEvent::Exited {
                        stage: r.id.clone(),
                        exit: exit.clone(),
                        tail: r.tail(),
                    });
                }
            }
        }
        if last_beat.elapsed() >= HEARTBEAT {
            publish(&HostEvent::Alive);
            last_beat = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    crate::launch::stop_all(&mut running);
    stop.store(true, Ordering::Relaxed);
    for b in bridges {
        b.thread.join().ok();
    }
    let problems = resources.remove_all();
    for p in &problems {
        eprintln!("troupe agent `{host}`: warning: {p}");
    }
    publish(&HostEvent::Finished { problems });
    eprintln!(
        "troupe agent `{host}`: run {run_id} ended ({why_stopped}); its stages stopped, its shared memory removed"
    );
}
