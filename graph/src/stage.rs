//! The runtime every stage binary uses: `--describe`, typed ports over iceoryx2 edges, event-driven
//! waiting, joins of inputs on (stream id, frame index), end-of-stream, stop on SIGINT/SIGTERM, and
//! the Rerun recording.
//!
//! A stage's `main` is one call:
//! ```no_run
//! use troupe_graph::stage;
//! use troupe_schemas::{Frame, FrameSchema};
//!
//! troupe_graph::stage_spec! {
//!     SPEC: "count", "counts frames";
//!     inputs: FRAMES: FrameSchema = required("frames");
//!     outputs: ;
//!     paths: ;
//! }
//!
//! #[derive(Default, serde::Serialize, serde::Deserialize)]
//! struct Config {}
//!
//! fn main() -> std::process::ExitCode {
//!     stage::main(&SPEC, |stage, _config: Config| {
//!         let mut n = 0;
//!         stage.for_each_frame(|_ctx, joined| {
//!             let frame: Frame = joined.get(FRAMES)?;
//!             n += frame.pixels.len();
//!             Ok(())
//!         })
//!     })
//! }
//! ```

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::process::ExitCode;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::{anyhow, bail, Context as _};
use iceoryx2::prelude::*;
use troupe_schemas::{
    layout_arrays, payload_len_for, Decode, Encode, FrameKey, MessageHeader, Schema,
    FLAG_END_OF_STREAM,
};

use crate::describe::{Describe, PortDescribe};
use crate::file::QueuePolicy;
use crate::recording::{Recorder, RerunSink};
use crate::transport::{
    create_node, write_message, EdgeReceiver, EdgeSender, EdgeSpec, Ipc, Received, RunResources,
    TransportError, WAKE_INTERVAL,
};

/// The environment variable through which the launcher hands a stage its [`Launch`].
pub const LAUNCH_ENV: &str = "TROUPE_LAUNCH";

/// One port of a stage as `--describe` and the graph checks see it: its name and schema.
/// Stages declare their ports as typed [`Input`]s and [`Output`]s with [`stage_spec!`](crate::stage_spec).
#[derive(Debug, Clone, Copy)]
pub struct Port {
    pub name: &'static str,
    /// Schema name, e.g. `"FRAM"`.
    pub schema: &'static str,
    /// Inputs only: the graph must connect it.
    pub required: bool,
}

/// An input port whose messages have schema `S` (e.g. [`troupe_schemas::FrameSchema`]): reading it
/// ([`Joined::get`]) gives only that schema's message type.
pub struct Input<S> {
    pub name: &'static str,
    required: bool,
    schema: PhantomData<fn() -> S>,
}

/// An output port whose messages have schema `S`: [`Context::send`] accepts only that schema's
/// message type, so sending People on a Meshes port does not compile:
/// ```compile_fail,E0271
/// use troupe_graph::stage::{Context, Output};
/// use troupe_schemas::{FrameKey, MeshesSchema, People};
///
/// const MESHES: Output<MeshesSchema> = Output::new("meshes");
///
/// fn send_people_as_meshes(ctx: &mut Context, people: &People) -> anyhow::Result<()> {
///     let key = FrameKey { stream_id: 0, frame_index: 0 };
///     ctx.send(MESHES, key, 0, people)
/// }
/// ```
/// while the same function with a People port compiles:
/// ```
/// use troupe_graph::stage::{Context, Output};
/// use troupe_schemas::{FrameKey, People, PeopleSchema};
///
/// const PEOPLE: Output<PeopleSchema> = Output::new("people");
///
/// fn send_people(ctx: &mut Context, people: &People) -> anyhow::Result<()> {
///     let key = FrameKey { stream_id: 0, frame_index: 0 };
///     ctx.send(PEOPLE, key, 0, people)
/// }
/// ```
pub struct Output<S> {
    pub name: &'static str,
    schema: PhantomData<fn() -> S>,
}

// by hand: derived `Clone`/`Copy` would require `S: Copy`
impl<S> Clone for Input<S> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<S> Copy for Input<S> {}
impl<S> Clone for Output<S> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<S> Copy for Output<S> {}

impl<S: Schema> Input<S> {
    /// An input the graph must connect.
    pub const fn required(name: &'static str) -> Self {
        Self {
            name,
            required: true,
            schema: PhantomData,
        }
    }
    /// An input the graph may leave unconnected ([`Joined::has`] tells).
    pub const fn optional(name: &'static str) -> Self {
        Self {
            name,
            required: false,
            schema: PhantomData,
        }
    }
    pub const fn port(self) -> Port {
        Port {
            name: self.name,
            schema: S::NAME,
            required: self.required,
        }
    }
}

impl<S: Schema> Output<S> {
    pub const fn new(name: &'static str) -> Self {
        Self {
            name,
            schema: PhantomData,
        }
    }
    pub const fn port(self) -> Port {
        Port {
            name: self.name,
            schema: S::NAME,
            required: false,
        }
    }
}

/// Declares a stage's typed port constants and its [`StageSpec`] together, so that every port is
/// named once: the spec lists exactly the ports the stage reads and sends.
/// ```
/// use troupe_schemas::{ContactsSchema, PeopleSchema};
///
/// troupe_graph::stage_spec! {
///     SPEC: "pairs", "counts pairs of people";
///     inputs: PEOPLE: PeopleSchema = required("people"), HINTS: ContactsSchema = optional("hints");
///     outputs: CONTACTS: ContactsSchema = "contacts";
///     paths: "model";
/// }
///
/// assert_eq!(SPEC.inputs.len(), 2);
/// assert!(SPEC.inputs[0].required && !SPEC.inputs[1].required);
/// assert_eq!((SPEC.outputs[0].name, SPEC.outputs[0].schema), ("contacts", "CONT"));
/// assert_eq!(PEOPLE.name, "people");
/// assert_eq!(SPEC.paths, &["model"]);
/// ```
/// The constants are private to the calling module: `const SPEC: StageSpec`, one
/// `const NAME: Input<Schema>` per input (`required` or `optional`) and one
/// `const NAME: Output<Schema>` per output.
#[macro_export]
macro_rules! stage_spec {
    (
        $spec:ident : $stage:literal, $about:literal;
        inputs: $($input:ident : $input_schema:ty = $need:ident ($input_name:literal)),* $(,)? ;
        outputs: $($output:ident : $output_schema:ty = $output_name:literal),* $(,)? ;
        paths: $($path:literal),* $(,)? ;
    ) => {
        $(
            const $input: $crate::stage::Input<$input_schema> =
                $crate::stage::Input::$need($input_name);
        )*
        $(
            const $output: $crate::stage::Output<$output_schema> =
                $crate::stage::Output::new($output_name);
        )*
        const $spec: $crate::stage::StageSpec = $crate::stage::StageSpec {
            stage: $stage,
            about: $about,
            inputs: &[$($input.port()),*],
            outputs: &[$($output.port()),*],
            paths: &[$($path),*],
        };
    };
}

/// What a stage binary is: its kind, ports and (given to [`main`]) config defaults.
#[derive(Debug, Clone, Copy)]
pub struct StageSpec {
    pub stage: &'static str,
    pub about: &'static str,
    pub inputs: &'static [Port],
    pub outputs: &'static [Port],
    /// Config keys (dotted into nested tables) whose values are file paths, a string or a list of
    /// strings: the launcher makes relative ones absolute (a default against the Troupe home, a
    /// graph file's value against the graph file's folder, a `--set` value against the current
    /// folder; `troupe_schemas::home`).
    pub paths: &'static [&'static str],
}

impl StageSpec {
    pub fn describe(&self, config_defaults: &serde_json::Value) -> Describe {
        let ports = |ps: &[Port]| {
            ps.iter()
                .map(|p| PortDescribe {
                    name: p.name.into(),
                    schema: p.schema.into(),
                    required: p.required,
                })
                .collect()
        };
        Describe {
            stage: self.stage.into(),
            about: self.about.into(),
            inputs: ports(self.inputs),
            outputs: ports(self.outputs),
            config: config_defaults.clone(),
            paths: self.paths.iter().map(|p| p.to_string()).collect(),
        }
    }
}

/// Everything the launcher tells a stage process.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Launch {
    pub run_id: String,
    pub recording_id: String,
    /// This stage's id in the graph.
    pub stage_id: String,
    /// The graph's config for this stage, merged deeply over the stage's defaults when it starts.
    pub config: serde_json::Value,
    /// Input name -> the edge feeding it.
    pub inputs: BTreeMap<String, EdgeSpec>,
    /// Output name -> the edges it feeds (one per consuming input).
    pub outputs: BTreeMap<String, Vec<EdgeSpec>>,
    pub rerun: RerunSink,
    /// The run's output folder.
    pub out_dir: std::path::PathBuf,
    /// The id under which this stage's iceoryx2 resources live, when it is not `run_id`: a host
    /// of a graph that spans machines gives its stages their own (`remote::host_resources_id`), so
    /// that two hosts that share `/dev/shm` (two network namespaces of one machine) never meet.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resources_id: Option<String>,
}

/// Config structs hold `f32`s, which serde turns into the nearest `f64` (0.3 becomes
/// 0.30000001192092896). Numbers that are exactly an `f32` get that `f32`'s shortest decimal back, so
/// `--describe` and the graph tools show the value the stage's author wrote.
fn shortest_f32_decimals(value: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match value {
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or_default();
            let single = x as f32;
            if single as f64 == x && single.is_finite() {
                let shortest: f64 = single.to_string().parse().unwrap_or(x);
                serde_json::Number::from_f64(shortest).map_or(Value::Number(n), Value::Number)
            } else {
                Value::Number(n)
            }
        }
        Value::Array(items) => Value::Array(items.into_iter().map(shortest_f32_decimals).collect()),
        Value::Object(map) => Value::Object(
            map.into_iter()
                .map(|(k, v)| (k, shortest_f32_decimals(v)))
                .collect(),
        ),
        other => other,
    }
}

/// Runs a stage: answers `--describe` (with `C::default()` as the config's defaults), or reads its
/// [`Launch`], opens its ports and recording, and calls `body` with the stage and its config (the
/// defaults, the graph file's table and `--set`, merged deeply). Errors are printed once, with their
/// causes; the exit code is 1 on error, 0 when the stage ended or was asked to stop.
pub fn main<C>(spec: &StageSpec, body: impl FnOnce(&mut Stage, C) -> anyhow::Result<()>) -> ExitCode
where
    C: Default + serde::Serialize + serde::de::DeserializeOwned,
{
    let config_defaults = match serde_json::to_value(C::default()) {
        Ok(v) => shortest_f32_decimals(v),
        Err(e) => {
            eprintln!("error: the stage's config defaults are not JSON: {e}");
            return ExitCode::FAILURE;
        }
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--describe") {
        let d = spec.describe(&config_defaults);
        println!("{}", serde_json::to_string_pretty(&d).unwrap_or_default());
        return ExitCode::SUCCESS;
    }
    if args.iter().any(|a| a == "--help" || a == "-h") || std::env::var_os(LAUNCH_ENV).is_none() {
        eprintln!(
            "{}: Troupe `{}` stage: {}\n\nStages are started by the launcher: `troupe run GRAPH.toml`.\n`--describe` prints this stage's ports and config as JSON.",
            std::env::args().next().unwrap_or_default(),
            spec.stage,
            spec.about
        );
        return if args.is_empty() {
            ExitCode::from(2)
        } else {
            ExitCode::SUCCESS
        };
    }
    crate::signal::catch_stop_signals();
    let result = Stage::open(spec, config_defaults).and_then(|mut stage| {
        let r = stage
            .ctx
            .config::<C>()
            .and_then(|config| body(&mut stage, config));
        let finished = stage.finish(r.is_ok());
        r.and(finished)
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if is_stop(&e) => ExitCode::SUCCESS,
        Err(e) if is_peer_gone(&e) => {
            eprintln!("stopping: {e:#}");
            ExitCode::from(PEER_GONE_EXIT)
        }
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Exit status of a stage that stopped because a stage it feeds went away: a consequence of another
/// failure, which the launcher reports instead where it can.
pub const PEER_GONE_EXIT: u8 = 3;

fn is_peer_gone(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        matches!(
            c.downcast_ref::<TransportError>(),
            Some(TransportError::ConsumerGone { .. })
        )
    })
}

fn is_stop(e: &anyhow::Error) -> bool {
    matches!(
        e.downcast_ref::<TransportError>(),
        Some(TransportError::Stopped)
    )
}

/// What a stage body gets: its config, outputs and recording ([`Context`]) and its inputs.
pub struct Stage {
    pub ctx: Context,
    inputs: Vec<EdgeReceiver>,
    input_names: Vec<String>,
    _node: Node<Ipc>,
}

/// A stage's outputs, config and recording; handed to the per-frame handler.
pub struct Context {
    pub stage_id: String,
    pub run_id: u64,
    pub out_dir: std::path::PathBuf,
    pub recorder: Recorder,
    config: serde_json::Value,
    /// Output name -> its schema name and the edges it feeds.
    outputs: BTreeMap<String, (&'static str, Vec<EdgeSender>)>,
    frames_done: u64,
    last_key: Option<FrameKey>,
    counts_sends: bool,
}

impl Stage {
    /// Whether the graph connects `input` (an optional input may be left unconnected).
    pub fn has_input<S>(&self, input: Input<S>) -> bool {
        self.input_names.iter().any(|n| n == input.name)
    }

    fn open(spec: &StageSpec, defaults: serde_json::Value) -> anyhow::Result<Self> {
        let raw = std::env::var(LAUNCH_ENV).unwrap_or_default();
        let launch: Launch = serde_json::from_str(&raw)
            .with_context(|| format!("{LAUNCH_ENV} does not hold a stage launch description"))?;
        // deeply: a graph's `joint = { iterations = 30 }` keeps this stage's own `joint.tolerance`
        let config = crate::config::merged(&defaults, &launch.config);
        let resources = RunResources::new(launch.resources_id.as_ref().unwrap_or(&launch.run_id));
        let node = create_node(&launch.stage_id, &resources.config()?)?;
        let mut inputs = Vec::new();
        let mut input_names = Vec::new();
        for (name, edge) in &launch.inputs {
            if !spec.inputs.iter().any(|p| p.name == name) {
                bail!("the launcher connected unknown input `{name}`");
            }
            inputs.push(EdgeReceiver::create(&node, edge)?);
            input_names.push(name.clone());
        }
        let mut outputs = BTreeMap::new();
        for p in spec.outputs {
            let mut senders = Vec::new();
            for edge in launch.outputs.get(p.name).into_iter().flatten() {
                senders.push(EdgeSender::create(&node, edge, 64 * 1024)?);
            }
            outputs.insert(p.name.to_string(), (p.schema, senders));
        }
        let recorder = Recorder::open(&launch.rerun, &launch.recording_id, &launch.stage_id)
            .map_err(|e| anyhow!("Rerun recording: {e}"))?;
        Ok(Self {
            ctx: Context {
                run_id: run_id_number(&launch.run_id),
                stage_id: launch.stage_id,
                out_dir: launch.out_dir,
                recorder,
                config,
                outputs,
                frames_done: 0,
                last_key: None,
                counts_sends: inputs.is_empty(),
            },
            inputs,
            input_names,
            _node: node,
        })
    }

    /// Waits for inputs and calls `handler` once per frame key for which every connected input has a
    /// message, in key order, until every input has ended (or a stop is requested).
    pub fn for_each_frame(
        &mut self,
        mut handler: impl FnMut(&mut Context, &Joined) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let n = self.inputs.len();
        if n == 0 {
            bail!(
                "stage `{}` has no connected inputs to wait for",
                self.ctx.stage_id
            );
        }
        let any_latest = self
            .inputs
            .iter()
            .any(|i| i.policy() == QueuePolicy::Latest);
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Ipc>()
            .map_err(|e| anyhow!("cannot create a wait set: {e:?}"))?;
        let mut guards = Vec::new();
        for i in &self.inputs {
            guards.push(
                waitset
                    .attach_notification(i.listener())
                    .map_err(|e| anyhow!("cannot wait on `{}`: {e:?}", i.name()))?,
            );
        }
        let mut pending: BTreeMap<FrameKey, Vec<Option<Received>>> = BTreeMap::new();
        let mut ended = vec![false; n];
        // every stage's time per frame, one curve per stage under `timing/`
        let timing_path = format!("timing/{}", self.ctx.stage_id);
        if self.ctx.recorder.enabled() {
            // drawn as a line with a marker at each frame: a photo's one point per stage shows too
            let path = timing_path.clone();
            self.ctx.recorder.log(move |rec| {
                rec.log_static(path.as_str(), &rerun::SeriesLines::new().with_widths([1.5]))
                    .ok();
                rec.log_static(
                    path.as_str(),
                    &rerun::SeriesPoints::new().with_marker_sizes([4.0]),
                )
                .ok();
            });
        }
        let mut stale = 0u64;
        // time from each frame's capture (its header's wall-clock timestamp) to its handling here
        let mut latencies_ms = Samples::default();
        // and the time the handler took per frame
        let mut handled_ms = Samples::default();
        let loop_started = std::time::Instant::now();
        loop {
            // drain every input
            for (i, input) in self.inputs.iter().enumerate() {
                input.clear_event();
                while let Some(sample) = input.receive()? {
                    let header = *sample.user_header();
                    if header.is_end_of_stream() {
                        ended[i] = true;
                        drop(sample);
                        input.ack(1)?;
                        continue;
                    }
                    let slot = pending
                        .entry(header.key())
                        .or_insert_with(|| (0..n).map(|_| None).collect());
                    if slot[i].replace(sample).is_some() {
                        // a second message for one key on one input replaces the first
                        input.ack(1)?;
                    }
                    // `latest`: keep only the newest `depth` waiting messages of this input,
                    // at once: a fast producer refills the queue while it is drained, and every
                    // message kept counts against the subscriber's borrow limit (depth + 2).
                    if input.policy() == QueuePolicy::Latest {
                        let dropped = drop_oldest(&mut pending, i, input.depth());
                        input.ack(dropped)?;
                        stale += dropped;
                    }
                }
            }
            // handle every complete key, oldest first
            let complete: Vec<FrameKey> = pending
                .iter()
                .filter(|(_, s)| s.iter().all(Option::is_some))
                .map(|(k, _)| *k)
                .collect();
            for key in complete {
                let Some(samples) = pending.remove(&key) else {
                    continue;
                };
                let joined = Joined {
                    key,
                    names: &self.input_names,
                    samples,
                };
                let started = std::time::Instant::now();
                self.ctx.recorder.set_capture_time(joined.timestamp_ns());
                handler(&mut self.ctx, &joined).with_context(|| {
                    format!("frame {} of stream {}", key.frame_index, key.stream_id)
                })?;
                if self.ctx.recorder.enabled() {
                    let ms = started.elapsed().as_secs_f64() * 1e3;
                    let path = timing_path.clone();
                    self.ctx.recorder.log_frame(key, move |rec| {
                        rec.log(path.as_str(), &rerun::Scalars::new([ms])).ok();
                    });
                }
                handled_ms.push(started.elapsed().as_secs_f64() * 1e3);
                let captured = joined.timestamp_ns();
                if captured > 0 {
                    let now = std::time::SystemTime::now()
                        .duration_since(std::time::UNIX_EPOCH)
                        .map_or(0, |d| d.as_nanos() as u64);
                    latencies_ms.push(now.saturating_sub(captured) as f64 * 1e-6);
                }
                drop(joined);
                for input in self.inputs.iter() {
                    input.ack(1)?;
                }
                self.ctx.frame_done(key);
                if any_latest {
                    // live inputs: older incomplete frames will never be wanted
                    let older: Vec<FrameKey> = pending.range(..key).map(|(k, _)| *k).collect();
                    for k in older {
                        if let Some(s) = pending.remove(&k) {
                            for (i, slot) in s.into_iter().enumerate() {
                                if slot.is_some() {
                                    self.inputs[i].ack(1)?;
                                    stale += 1;
                                }
                            }
                        }
                    }
                }
            }
            if ended.iter().all(|&e| e) {
                break;
            }
            if crate::signal::stop_requested() {
                return Err(TransportError::Stopped.into());
            }
            waitset
                .wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, WAKE_INTERVAL)
                .map_err(|e| anyhow!("waiting for inputs failed: {e:?}"))?;
        }
        if !pending.is_empty() {
            let missing: Vec<String> = pending
                .iter()
                .map(|(k, s)| {
                    let absent: Vec<&str> = s
                        .iter()
                        .zip(&self.input_names)
                        .filter(|(x, _)| x.is_none())
                        .map(|(_, n)| n.as_str())
                        .collect();
                    format!("frame {} (no {})", k.frame_index, absent.join(", "))
                })
                .collect();
            eprintln!(
                "warning: {} frame(s) never had all inputs and were not processed: {}",
                missing.len(),
                missing.join("; ")
            );
        }
        if stale > 0 {
            eprintln!(
                "info: {stale} older message(s) were skipped under the `latest` queue policy"
            );
        }
        if handled_ms.count > 0 {
            let busy = handled_ms.sum / (loop_started.elapsed().as_secs_f64() * 1e3);
            eprintln!(
                "info: {} frames handled in {:.1} ms each (median), busy {:.0} % of the time",
                handled_ms.count,
                handled_ms.quantile(0.5),
                100.0 * busy
            );
        }
        if latencies_ms.count > 0 {
            eprintln!(
                "info: latency from capture to handled here: median {:.0} ms, p90 {:.0} ms, max {:.0} ms over {} frames",
                latencies_ms.quantile(0.5),
                latencies_ms.quantile(0.9),
                latencies_ms.quantile(1.0),
                latencies_ms.count
            );
        }
        Ok(())
    }

    /// Sends end-of-stream on every output and waits until consumers have taken what is in flight.
    fn finish(&mut self, ok: bool) -> anyhow::Result<()> {
        let mut result = Ok(());
        if ok {
            let header = MessageHeader {
                flags: FLAG_END_OF_STREAM,
                run_id: self.ctx.run_id,
                ..Default::default()
            };
            for (_, senders) in self.ctx.outputs.values_mut() {
                for s in senders.iter_mut() {
                    if let Err(e) = s.send_with(&header, 0, crate::signal::stop_flag(), |_| {}) {
                        result = Err(e.into());
                    }
                }
            }
            for (_, senders) in self.ctx.outputs.values_mut() {
                for s in senders.iter_mut() {
                    if let Err(e) = s.flush(crate::signal::stop_flag(), Duration::from_secs(30)) {
                        if !matches!(e, TransportError::ConsumerGone { .. }) {
                            result = Err(e.into());
                        }
                    }
                }
            }
        }
        let recorder = std::mem::replace(
            &mut self.ctx.recorder,
            Recorder::open(&RerunSink::Off, "", "").map_err(|e| anyhow!(e))?,
        );
        recorder.close();
        result
    }
}

/// Messages of all inputs for one frame key.
pub struct Joined<'s> {
    pub key: FrameKey,
    names: &'s [String],
    samples: Vec<Option<Received>>,
}

impl Joined<'_> {
    fn sample(&self, input: &str) -> anyhow::Result<&Received> {
        let i = self
            .names
            .iter()
            .position(|n| n == input)
            .ok_or_else(|| anyhow!("input `{input}` is not connected in this graph"))?;
        self.samples[i]
            .as_ref()
            .ok_or_else(|| anyhow!("input `{input}` has no message for this frame"))
    }

    /// Whether the graph connects `input`.
    pub fn has<S>(&self, input: Input<S>) -> bool {
        self.names.iter().any(|n| n == input.name)
    }

    /// Header of `input`'s message.
    pub fn header<S>(&self, input: Input<S>) -> anyhow::Result<&MessageHeader> {
        Ok(self.sample(input.name)?.user_header())
    }

    /// `input`'s message, read in place.
    pub fn get<'a, S: Schema, M: Decode<'a, Schema = S>>(
        &'a self,
        input: Input<S>,
    ) -> anyhow::Result<M> {
        let s = self.sample(input.name)?;
        M::decode(s.user_header(), s.payload()).with_context(|| format!("input `{}`", input.name))
    }

    /// The timestamp of the frame (from the first input).
    pub fn timestamp_ns(&self) -> u64 {
        self.samples
            .iter()
            .flatten()
            .next()
            .map(|s| s.user_header().timestamp_ns)
            .unwrap_or(0)
    }
}

impl Context {
    /// The stage's config: the stage's defaults overridden by the graph file and `--set`.
    pub fn config<T: serde::de::DeserializeOwned>(&self) -> anyhow::Result<T> {
        serde_json::from_value(self.config.clone()).map_err(|e| {
            anyhow!(
                "config of stage `{}`: {e}; fix the stage's `config` table in the graph file",
                self.stage_id
            )
        })
    }

    /// Whether a stop (SIGINT, SIGTERM) has been requested; long computations should check it.
    pub fn stopping(&self) -> bool {
        crate::signal::stop_requested()
    }

    /// Sends `msg` for frame `key` on `output` to every input it feeds. The message type must be
    /// `output`'s; an output that is not in the stage's spec, or that the spec lists with another
    /// schema, is an error naming the port.
    pub fn send<S: Schema, M: Encode<Schema = S>>(
        &mut self,
        output: Output<S>,
        key: FrameKey,
        timestamp_ns: u64,
        msg: &M,
    ) -> anyhow::Result<()> {
        let name = output.name;
        let (schema, senders) = self
            .outputs
            .get_mut(name)
            .ok_or_else(|| anyhow!("stage `{}` has no output `{name}`", self.stage_id))?;
        if *schema != S::NAME {
            bail!(
                "stage `{}` sent a {} message on output `{name}`, which its spec declares as {}",
                self.stage_id,
                S::TITLE,
                troupe_schemas::schema_title(schema)
            );
        }
        let arrays = msg.arrays();
        let lens: Vec<usize> = arrays.iter().map(|a| a.len()).collect();
        let mut header = MessageHeader {
            run_id: self.run_id,
            stream_id: key.stream_id,
            frame_index: key.frame_index,
            timestamp_ns,
            ..Default::default()
        };
        layout_arrays::<S>(&mut header, &lens);
        let len = payload_len_for(&lens);
        for s in senders.iter_mut() {
            s.send_with(&header, len, crate::signal::stop_flag(), |payload| {
                write_message(&arrays, payload)
            })?;
        }
        // sources count a frame when they send it; stages with inputs count in `for_each_frame`
        if self.counts_sends && self.last_key != Some(key) {
            self.frame_done(key);
        }
        Ok(())
    }

    fn frame_done(&mut self, key: FrameKey) {
        self.last_key = Some(key);
        self.frames_done += 1;
        // progress for the launcher, on stdout (logs go to stderr)
        println!("@troupe progress {}", self.frames_done);
    }

    /// Tells the launcher how many frames this source will send in all (an estimate is fine), so
    /// that its progress line gives an ETA; call it again when the estimate changes.
    pub fn expect_frames(&self, total: u64) {
        println!("@troupe expect {total}");
    }

    /// Whether `output` feeds any input in this graph.
    pub fn is_connected<S>(&self, output: Output<S>) -> bool {
        self.outputs
            .get(output.name)
            .is_some_and(|(_, s)| !s.is_empty())
    }
}

/// The folder that the relative file paths left in a stage's config resolve against: the Troupe
/// home (`troupe_schemas::home`), else the current folder. The launcher makes the paths it knows of
/// ([`StageSpec::paths`]) absolute, so this matters for stages started some other way.
pub fn files_root() -> std::path::PathBuf {
    troupe_schemas::home::home()
        .map(std::path::Path::to_path_buf)
        .or_else(|_| std::env::current_dir())
        .unwrap_or_default()
}

/// A new run id: 16 hex digits from the clock and the process id.
pub fn new_run_id() -> String {
    let t = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0);
    let mixed = (t as u64) ^ ((std::process::id() as u64) << 40) ^ ((t >> 64) as u64);
    // splitmix64 so that runs started in the same nanosecond range still differ
    let mut z = mixed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    format!("{:016x}", z ^ (z >> 31))
}

fn run_id_number(run_id: &str) -> u64 {
    u64::from_str_radix(run_id, 16).unwrap_or_else(|_| {
        run_id.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
        })
    })
}

/// Drops (releases) the oldest waiting messages of input `i` beyond the newest `keep`; returns
/// how many.
/// Per-frame figures of a run for its end-of-run summary: the count and sum of all, and the last
/// [`Samples::KEPT`] for quantiles, so that a stream that runs for days does not grow the stage.
#[derive(Default)]
struct Samples {
    recent: std::collections::VecDeque<f64>,
    count: u64,
    sum: f64,
}

impl Samples {
    const KEPT: usize = 10_000;

    fn push(&mut self, v: f64) {
        self.count += 1;
        self.sum += v;
        if self.recent.len() == Self::KEPT {
            self.recent.pop_front();
        }
        self.recent.push_back(v);
    }

    /// The `q` quantile (0: min, 1: max) of the recent samples.
    fn quantile(&self, q: f64) -> f64 {
        let mut v: Vec<f64> = self.recent.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        v.get(((v.len().saturating_sub(1)) as f64 * q).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    }
}

fn drop_oldest(
    pending: &mut BTreeMap<FrameKey, Vec<Option<Received>>>,
    i: usize,
    keep: usize,
) -> u64 {
    let waiting = pending.values().filter(|s| s[i].is_some()).count();
    let mut excess = waiting.saturating_sub(keep);
    let mut dropped = 0;
    for s in pending.values_mut() {
        if excess == 0 {
            break;
        }
        if s[i].take().is_some() {
            excess -= 1;
            dropped += 1;
        }
    }
    dropped
}

#[cfg(test)]
mod tests {
    use super::shortest_f32_decimals;

    #[test]
    fn f32_config_values_keep_their_written_decimals() {
        #[derive(serde::Serialize)]
        struct Config {
            threshold: f32,
            scale: f64,
            list: Vec<f32>,
            count: u32,
        }
        let value = serde_json::to_value(Config {
            threshold: 0.3,
            scale: 0.1,
            list: vec![1.7, 0.25],
            count: 4,
        })
        .unwrap();
        assert_eq!(value["threshold"].as_f64(), Some(0.30000001192092896));
        let fixed = shortest_f32_decimals(value);
        assert_eq!(
            fixed.to_string(),
            r#"{"count":4,"list":[1.7,0.25],"scale":0.1,"threshold":0.3}"#
        );
    }
}
