//! Edges between stages over iceoryx2 shared memory.
//!
//! Every graph edge (one output feeding one input) is its own set of iceoryx2 services, named after
//! the input it feeds (`<stage>/<input>`), so that each input has its own queue depth and policy:
//! - `<edge>` publish-subscribe of `[u8]` with a [`MessageHeader`] user header: the messages;
//! - `<edge>/data` event: the producer wakes the consumer after each message;
//! - `<edge>/ack` publish-subscribe of `u64` and `<edge>/ack/event`: the consumer tells the producer
//!   how many messages it has consumed. For the `all` policy the producer keeps at most `depth`
//!   messages unconsumed and waits (on the event, not polling) when it has none left, so nothing is
//!   lost; for `latest` the queue overwrites its oldest message and the producer never waits.
//!
//! All resources of a run live under a per-run file prefix and root folder (see [`RunResources`]),
//! so two runs never meet and the launcher can remove every trace of a run, also after a SIGKILL.

use std::mem::MaybeUninit;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use troupe_schemas::{MessageHeader, ARRAY_ALIGN};

use crate::file::QueuePolicy;

pub type Ipc = ipc::Service;
pub type Received = Sample<Ipc, [u8], MessageHeader>;

/// How long a wait sleeps at most before it looks at the stop flag again.
pub const WAKE_INTERVAL: Duration = Duration::from_millis(100);

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("cannot set up shared memory for run `{run_id}`: {why}")]
    Config { run_id: String, why: String },
    #[error("cannot create the iceoryx2 node of stage `{stage}`: {why}")]
    Node { stage: String, why: String },
    #[error("cannot open edge `{edge}`: {why}")]
    Open { edge: String, why: String },
    #[error("cannot send on edge `{edge}`: {why}")]
    Send { edge: String, why: String },
    #[error("cannot receive on edge `{edge}`: {why}")]
    Receive { edge: String, why: String },
    #[error("the stage consuming edge `{edge}` has gone away")]
    ConsumerGone { edge: String },
    #[error("stopped by a termination signal")]
    Stopped,
}

/// Where the iceoryx2 files of one run live, and how to remove them.
#[derive(Debug, Clone)]
pub struct RunResources {
    pub run_id: String,
}

impl RunResources {
    pub fn new(run_id: &str) -> Self {
        Self {
            run_id: run_id.into(),
        }
    }

    /// Prefix of every file the run creates in `/dev/shm` and in its root folder.
    pub fn file_prefix(&self) -> String {
        format!("troupe_{}_", self.run_id)
    }

    /// The run's own folder under iceoryx2's root (`/tmp/iceoryx2/`).
    pub fn root_dir(&self) -> std::path::PathBuf {
        std::path::PathBuf::from(format!("/tmp/iceoryx2/troupe_{}/", self.run_id))
    }

    pub fn config(&self) -> Result<Config, TransportError> {
        let fail = |why: String| TransportError::Config {
            run_id: self.run_id.clone(),
            why,
        };
        let mut c = Config::default();
        c.global.prefix = FileName::new(self.file_prefix().as_bytes())
            .map_err(|e| fail(format!("bad file prefix: {e:?}")))?;
        let root = self.root_dir();
        c.global.set_root_path(
            &Path::new(root.to_string_lossy().as_bytes())
                .map_err(|e| fail(format!("bad root folder: {e:?}")))?,
        );
        Ok(c)
    }

    /// Every file of this run still on disk.
    pub fn leftover_files(&self) -> Vec<std::path::PathBuf> {
        let prefix = self.file_prefix();
        let mut found = Vec::new();
        for dir in ["/dev/shm", "/tmp/iceoryx2"] {
            if let Ok(entries) = std::fs::read_dir(dir) {
                for e in entries.flatten() {
                    if e.file_name().to_string_lossy().contains(&*self.run_id)
                        || e.file_name().to_string_lossy().starts_with(&prefix)
                    {
                        found.push(e.path());
                    }
                }
            }
        }
        found
    }

    /// Removes the run's resources: first through iceoryx2 (stale nodes of dead processes and their
    /// services), then whatever files remain under the run's prefix and folder.
    pub fn remove_all(&self) -> Vec<String> {
        let mut problems = Vec::new();
        if let Ok(config) = self.config() {
            let _ = Node::<Ipc>::list(&config, |state| {
                if let NodeState::Dead(dead) = state {
                    if let Err(e) = dead.try_remove_stale_resources() {
                        problems.push(format!("iceoryx2 could not clean a dead node: {e:?}"));
                    }
                }
                CallbackProgression::Continue
            });
        }
        for path in self.leftover_files() {
            let r = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            if let Err(e) = r {
                if e.kind() != std::io::ErrorKind::NotFound {
                    problems.push(format!("cannot remove {}: {e}", path.display()));
                }
            }
        }
        problems
    }
}

/// Creates the iceoryx2 node of one stage process. Signals are handled by the stage runtime.
pub fn create_node(stage: &str, config: &Config) -> Result<Node<Ipc>, TransportError> {
    let fail = |why: String| TransportError::Node {
        stage: stage.into(),
        why,
    };
    let name = NodeName::new(stage).map_err(|e| fail(format!("{e:?}")))?;
    NodeBuilder::new()
        .name(&name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| fail(format!("{e:?}")))
}

/// The type names iceoryx2 compares when a process opens an edge's message service (with each
/// type's size and alignment): the payload's element type (`u8` of `[u8]`) and the user header.
/// Stages written in another language (the Python SDK, `python/`) must declare the same names.
pub fn edge_type_names() -> (&'static str, &'static str) {
    // SAFETY: `type_name` only returns the name iceoryx2 records for the type.
    unsafe {
        (
            <u8 as ZeroCopySend>::type_name(),
            <MessageHeader as ZeroCopySend>::type_name(),
        )
    }
}

/// Settings both ends of an edge agree on.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct EdgeSpec {
    /// Service name: `<consumer stage>/<input>`.
    pub name: String,
    pub policy: QueuePolicy,
    pub depth: usize,
}

struct EdgeServices {
    data: PubSubFactory<Ipc, [u8], MessageHeader>,
    data_event: iceoryx2::service::port_factory::event::PortFactory<Ipc>,
    ack: PubSubFactory<Ipc, u64, ()>,
    ack_event: iceoryx2::service::port_factory::event::PortFactory<Ipc>,
}

fn service_name(name: &str) -> Result<ServiceName, String> {
    ServiceName::new(name).map_err(|e| format!("bad service name `{name}`: {e:?}"))
}

fn open_services(node: &Node<Ipc>, spec: &EdgeSpec) -> Result<EdgeServices, TransportError> {
    let fail = |why: String| TransportError::Open {
        edge: spec.name.clone(),
        why,
    };
    let align = Alignment::new(ARRAY_ALIGN).ok_or_else(|| fail("bad alignment".into()))?;
    let data = node
        .service_builder(&service_name(&spec.name).map_err(fail)?)
        .publish_subscribe::<[u8]>()
        .user_header::<MessageHeader>()
        .payload_alignment(align)
        .enable_safe_overflow(spec.policy == QueuePolicy::Latest)
        .subscriber_max_buffer_size(spec.depth + 1)
        .subscriber_max_borrowed_samples(spec.depth + 2)
        .history_size(0)
        .max_publishers(1)
        .max_subscribers(1)
        .open_or_create()
        .map_err(|e| fail(format!("{e:?}")))?;
    let data_event = node
        .service_builder(&service_name(&format!("{}/data", spec.name)).map_err(fail)?)
        .event()
        .open_or_create()
        .map_err(|e| fail(format!("{e:?}")))?;
    let ack = node
        .service_builder(&service_name(&format!("{}/ack", spec.name)).map_err(fail)?)
        .publish_subscribe::<u64>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(2)
        .history_size(0)
        .max_publishers(1)
        .max_subscribers(1)
        .open_or_create()
        .map_err(|e| fail(format!("{e:?}")))?;
    let ack_event = node
        .service_builder(&service_name(&format!("{}/ack/event", spec.name)).map_err(fail)?)
        .event()
        .open_or_create()
        .map_err(|e| fail(format!("{e:?}")))?;
    Ok(EdgeServices {
        data,
        data_event,
        ack,
        ack_event,
    })
}

/// The producing end of an edge.
pub struct EdgeSender {
    spec: EdgeSpec,
    services: EdgeServices,
    publisher: Publisher<Ipc, [u8], MessageHeader>,
    notifier: Notifier<Ipc>,
    ack_subscriber: Subscriber<Ipc, u64, ()>,
    ack_listener: Listener<Ipc>,
    connected: bool,
    sent: u64,
    acked: u64,
}

impl EdgeSender {
    /// `initial_len`: expected payload size; larger payloads grow the shared memory (power of two).
    pub fn create(
        node: &Node<Ipc>,
        spec: &EdgeSpec,
        initial_len: usize,
    ) -> Result<Self, TransportError> {
        let fail = |why: String| TransportError::Open {
            edge: spec.name.clone(),
            why,
        };
        let services = open_services(node, spec)?;
        // listener and ack subscriber first: the consumer's hello cannot be missed
        let ack_listener = services
            .ack_event
            .listener_builder()
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        let ack_subscriber = services
            .ack
            .subscriber_builder()
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        let publisher = services
            .data
            .publisher_builder()
            .initial_max_slice_len(initial_len.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        let notifier = services
            .data_event
            .notifier_builder()
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        Ok(Self {
            spec: spec.clone(),
            services,
            publisher,
            notifier,
            ack_subscriber,
            ack_listener,
            connected: false,
            sent: 0,
            acked: 0,
        })
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    fn consumer_present(&self) -> bool {
        self.services.data.dynamic_config().number_of_subscribers() > 0
    }

    fn drain_acks(&mut self) -> Result<(), TransportError> {
        self.ack_listener.try_wait(|_| {}).ok();
        loop {
            match self.ack_subscriber.receive() {
                Ok(Some(s)) => self.acked = self.acked.max(*s.payload()),
                Ok(None) => return Ok(()),
                Err(e) => {
                    return Err(TransportError::Receive {
                        edge: self.spec.name.clone(),
                        why: format!("{e:?}"),
                    });
                }
            }
        }
    }

    /// Waits (event-driven, waking every [`WAKE_INTERVAL`] to look at `stop`) until `ready` holds.
    fn wait_until(
        &mut self,
        stop: &AtomicBool,
        mut ready: impl FnMut(&mut Self) -> bool,
    ) -> Result<(), TransportError> {
        loop {
            self.drain_acks()?;
            if ready(self) {
                return Ok(());
            }
            if stop.load(Ordering::Relaxed) {
                return Err(TransportError::Stopped);
            }
            if self.connected && !self.consumer_present() {
                return Err(TransportError::ConsumerGone {
                    edge: self.spec.name.clone(),
                });
            }
            self.ack_listener.timed_wait(|_| {}, WAKE_INTERVAL).ok();
        }
    }

    /// Waits until the consumer has connected (it says hello on the ack event).
    pub fn wait_connected(&mut self, stop: &AtomicBool) -> Result<(), TransportError> {
        if !self.connected {
            self.wait_until(stop, |s| s.consumer_present())?;
            self.connected = true;
        }
        Ok(())
    }

    /// Sends one message of `len` payload bytes written by `write`. Under the `all` policy it first
    /// waits until the consumer has room.
    pub fn send_with(
        &mut self,
        header: &MessageHeader,
        len: usize,
        stop: &AtomicBool,
        write: impl FnOnce(&mut [MaybeUninit<u8>]),
    ) -> Result<(), TransportError> {
        self.wait_connected(stop)?;
        if self.spec.policy == QueuePolicy::All {
            let depth = self.spec.depth as u64;
            self.wait_until(stop, |s| s.sent - s.acked < depth)?;
        }
        let fail = |why: String| TransportError::Send {
            edge: self.spec.name.clone(),
            why,
        };
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| fail(format!("cannot loan {len} bytes: {e:?}")))?;
        *sample.user_header_mut() = *header;
        write(sample.payload_mut());
        // SAFETY: `write` initialised every byte of the payload (see `write_message`).
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| fail(format!("{e:?}")))?;
        self.sent += 1;
        self.notifier.notify().map_err(|e| fail(format!("{e:?}")))?;
        Ok(())
    }

    /// Waits until the consumer has consumed everything sent (at most `timeout`), so that nothing
    /// in flight is lost when this process exits.
    pub fn flush(&mut self, stop: &AtomicBool, timeout: Duration) -> Result<(), TransportError> {
        let until = Instant::now() + timeout;
        let sent = self.sent;
        self.wait_until(stop, |s| s.acked >= sent || Instant::now() > until)
    }

    pub fn unconsumed(&self) -> u64 {
        self.sent - self.acked
    }

    /// How many messages the consumer has consumed so far.
    pub fn consumed(&self) -> u64 {
        self.acked
    }

    /// Waits at most `timeout` for an acknowledgement (or any notification on the edge's ack
    /// event, see [`event_notifier`]), then takes in what arrived; returns [`Self::consumed`].
    pub fn wait_acks(&mut self, timeout: Duration) -> Result<u64, TransportError> {
        self.drain_acks()?;
        self.ack_listener.timed_wait(|_| {}, timeout).ok();
        self.drain_acks()?;
        Ok(self.acked)
    }
}

/// A notifier on one of an edge's events (`<edge>/data` wakes its consumer, `<edge>/ack/event` its
/// producer) from a second node: the Zenoh bridges (`remote`) wake their own waiting thread with it.
pub fn event_notifier(node: &Node<Ipc>, event: &str) -> Result<Notifier<Ipc>, TransportError> {
    let fail = |why: String| TransportError::Open {
        edge: event.into(),
        why,
    };
    node.service_builder(&service_name(event).map_err(fail)?)
        .event()
        .open_or_create()
        .map_err(|e| fail(format!("{e:?}")))?
        .notifier_builder()
        .create()
        .map_err(|e| fail(format!("{e:?}")))
}

/// The consuming end of an edge.
pub struct EdgeReceiver {
    spec: EdgeSpec,
    _services: EdgeServices,
    subscriber: Subscriber<Ipc, [u8], MessageHeader>,
    listener: Listener<Ipc>,
    ack_publisher: Publisher<Ipc, u64, ()>,
    ack_notifier: Notifier<Ipc>,
    consumed: std::cell::Cell<u64>,
}

impl EdgeReceiver {
    pub fn create(node: &Node<Ipc>, spec: &EdgeSpec) -> Result<Self, TransportError> {
        let fail = |why: String| TransportError::Open {
            edge: spec.name.clone(),
            why,
        };
        let services = open_services(node, spec)?;
        let listener = services
            .data_event
            .listener_builder()
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        let subscriber = services
            .data
            .subscriber_builder()
            .buffer_size(spec.depth + 1)
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        let ack_publisher = services
            .ack
            .publisher_builder()
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        let ack_notifier = services
            .ack_event
            .notifier_builder()
            .create()
            .map_err(|e| fail(format!("{e:?}")))?;
        let r = Self {
            spec: spec.clone(),
            _services: services,
            subscriber,
            listener,
            ack_publisher,
            ack_notifier,
            consumed: std::cell::Cell::new(0),
        };
        // hello: wakes a producer that waits for its consumer
        r.ack_notifier.notify().ok();
        Ok(r)
    }

    pub fn name(&self) -> &str {
        &self.spec.name
    }

    pub fn policy(&self) -> QueuePolicy {
        self.spec.policy
    }

    pub fn depth(&self) -> usize {
        self.spec.depth
    }

    pub fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }

    /// Clears the wake-up event (call after waking, before draining with [`Self::receive`]).
    pub fn clear_event(&self) {
        self.listener.try_wait(|_| {}).ok();
    }

    pub fn receive(&self) -> Result<Option<Received>, TransportError> {
        self.subscriber
            .receive()
            .map_err(|e| TransportError::Receive {
                edge: self.spec.name.clone(),
                why: format!("{e:?}"),
            })
    }

    /// Tells the producer that `n` more messages are consumed (their samples dropped).
    pub fn ack(&self, n: u64) -> Result<(), TransportError> {
        if n == 0 {
            return Ok(());
        }
        self.consumed.set(self.consumed.get() + n);
        let fail = |why: String| TransportError::Send {
            edge: format!("{}/ack", self.spec.name),
            why,
        };
        self.ack_publisher
            .send_copy(self.consumed.get())
            .map_err(|e| fail(format!("{e:?}")))?;
        self.ack_notifier
            .notify()
            .map_err(|e| fail(format!("{e:?}")))?;
        Ok(())
    }
}

/// Lays `arrays` out in `payload` as [`troupe_schemas::encode_into`] does, writing every byte
/// (gaps are zeroed), without first initialising the shared memory.
pub fn write_message(arrays: &[&[u8]], payload: &mut [MaybeUninit<u8>]) {
    let mut cursor: usize = 0;
    for a in arrays {
        let start = cursor.div_ceil(ARRAY_ALIGN) * ARRAY_ALIGN;
        for b in &mut payload[cursor..start] {
            b.write(0);
        }
        // SAFETY: `payload[start..start + a.len()]` is in bounds (the caller loaned the laid-out
        // length) and does not overlap `a`, which lives outside the loaned sample.
        unsafe {
            std::ptr::copy_nonoverlapping(
                a.as_ptr(),
                payload[start..start + a.len()].as_mut_ptr().cast::<u8>(),
                a.len(),
            );
        }
        cursor = start + a.len();
    }
    for b in &mut payload[cursor..] {
        b.write(0);
    }
}
