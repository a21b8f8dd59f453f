"""The stage protocol, as `graph/src/stage.rs` speaks it: `--describe`, the `Launch` from
`TROUPE_LAUNCH`, inputs joined on (stream id, frame index) in key order, acknowledgements, the
`latest` policy, end-of-stream on every output at the end, `@troupe progress N` lines on stdout,
SIGINT/SIGTERM, the Rerun recording, and the exit statuses (0 done or stopped, 1 error, 3 a stage
this one feeds went away)."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import iceoryx2 as iox2
import numpy as np

from . import messages, transport, wire
from .recording import Recorder
from .wire import Schema, schema_of

LAUNCH_ENV = "TROUPE_LAUNCH"
PEER_GONE_EXIT = 3
INITIAL_PAYLOAD = 64 * 1024

_stop = False


def stop_requested() -> bool:
    return _stop


def _on_signal(signum: int, frame: Any) -> None:
    global _stop
    _stop = True


@dataclass(frozen=True)
class Input:
    """An input port: its message type and whether the graph must connect it."""

    schema: Schema | str
    required: bool = True


def merged(defaults: Any, overrides: Any) -> Any:
    """The deep merge of `graph/src/config.rs`: tables key by key, anything else replaces."""
    if isinstance(defaults, dict) and isinstance(overrides, dict):
        out = dict(defaults)
        for k, v in overrides.items():
            out[k] = merged(defaults[k], v) if k in defaults else v
        return out
    return overrides


class Loaned:
    """A message being written in place: `arrays` are numpy views of the loaned shared memory, in
    the message's shapes' flat form; fill them, then `send()`."""

    def __init__(self, ctx: "Context", output: str, samples: list, arrays: dict[str, np.ndarray]):
        self._ctx, self._output, self._samples, self.arrays = ctx, output, samples, arrays

    def send(self) -> None:
        senders = self._ctx._outputs[self._output][1]
        if not self._samples:  # an output that feeds no input: nothing to send, as in Rust
            self._ctx._sent(self._ctx._key_of_send)
            return
        first, payload, length = self._samples[0]
        for (sample, p, _), s in zip(self._samples[1:], senders[1:]):
            p[:length] = payload[:length]  # fan-out: one copy per extra consumer, as in Rust
        for (sample, _, _), s in zip(self._samples, senders):
            s.send(sample)
        self._ctx._sent(self._ctx._key_of_send)


class Context:
    """What a handler gets besides its inputs: config, outputs, the recording, the frame's key."""

    def __init__(self, launch: dict, config: Any, node: Any, spec: "StageSpec"):
        self.stage_id: str = launch["stage_id"]
        self.run_id: int = _run_id_number(launch["run_id"])
        self.out_dir: str = launch["out_dir"]
        self.config = config
        self.recorder = Recorder(launch["rerun"], launch["recording_id"], self.stage_id)
        self._outputs: dict[str, tuple[Schema, list[transport.EdgeSender]]] = {}
        for name, schema in spec.outputs.items():
            edges = [transport.EdgeSpec(e) for e in launch["outputs"].get(name, [])]
            senders = [transport.EdgeSender(node, e, INITIAL_PAYLOAD) for e in edges]
            self._outputs[name] = (schema, senders)
        self.key: tuple[int, int] = (0, 0)
        self.timestamp_ns = 0
        self._frames_done = 0
        self._last_key: tuple[int, int] | None = None
        self._counts_sends = False
        self._key_of_send = (0, 0)

    def stopping(self) -> bool:
        return _stop

    def is_connected(self, output: str) -> bool:
        return bool(self._outputs.get(output, (None, []))[1])

    def _port(self, output: str) -> tuple[Schema, list[transport.EdgeSender]]:
        try:
            return self._outputs[output]
        except KeyError:
            raise KeyError(
                f"stage `{self.stage_id}` has no output `{output}`; its outputs: {sorted(self._outputs)}"
            ) from None

    def loan(
        self,
        output: str,
        lengths: Mapping[str, int],
        key: tuple[int, int] | None = None,
        timestamp_ns: int | None = None,
    ) -> Loaned:
        """Loans `output`'s message with `lengths[name]` elements per array (absent: 0) and returns
        numpy views of the shared memory to fill in place, gaps already zeroed."""
        schema, senders = self._port(output)
        key = self.key if key is None else key
        ts = self.timestamp_ns if timestamp_ns is None else timestamp_ns
        dts = [wire.element_dtype(e) for _, e in schema.arrays]
        lens = [int(lengths.get(n, 0)) * dt.itemsize for (n, _), dt in zip(schema.arrays, dts)]
        ranges, end = wire.layout(lens)
        samples = []
        for s in senders:
            sample = s.loan(end, stop_requested)
            header = transport.header_of(sample)
            _fill_key(header, self.run_id, key, ts)
            wire.fill_header(header, schema, ranges, end)
            addr, n = transport.payload_of(sample)
            payload = wire.payload_view(addr, n, writeable=True)
            payload[:] = 0
            samples.append((sample, payload, end))
        arrays = {}
        if samples:
            payload = samples[0][1]
            for (name, _), dt, (off, n) in zip(schema.arrays, dts, ranges):
                arrays[name] = payload[off : off + n].view(dt)
        self._key_of_send = key
        return Loaned(self, output, samples, arrays)

    def send(
        self,
        output: str,
        message: "messages.Message | Mapping[str, Any]",
        key: tuple[int, int] | None = None,
        timestamp_ns: int | None = None,
    ) -> None:
        """Sends a message on `output` to every input it feeds: a received `Message` of the port's
        type, or its arrays by name (numpy arrays in any shape, records, bytes, text). Each array
        is copied once, into the shared memory, as the Rust runtime does."""
        schema, senders = self._port(output)
        if isinstance(message, messages.Message):
            if message.schema != schema:
                raise TypeError(
                    f"stage `{self.stage_id}` sent a {message.schema.title} message on output "
                    f"`{output}`, which it declares as {schema.title}"
                )
            arrays: Mapping[str, Any] = {
                n: message.arrays[n] if n != "info" else np.asarray([message.arrays[n]])
                for n in schema.array_names
            }
        else:
            arrays = message
        key = self.key if key is None else key
        ts = self.timestamp_ns if timestamp_ns is None else timestamp_ns
        data = [
            wire.as_bytes(_record_array(arrays.get(n), wire.element_dtype(e)), wire.element_dtype(e))
            for n, e in schema.arrays
        ]
        unknown = set(arrays) - set(schema.array_names)
        if unknown:
            raise KeyError(
                f"{schema.title} has no array {sorted(unknown)}; its arrays: {schema.array_names}"
            )
        ranges, end = wire.layout([len(d) for d in data])
        for s in senders:
            sample = s.loan(end, stop_requested)
            header = transport.header_of(sample)
            _fill_key(header, self.run_id, key, ts)
            addr, n = transport.payload_of(sample)
            payload = wire.payload_view(addr, n, writeable=True)
            cursor = 0
            for (off, length), d in zip(ranges, data):
                payload[cursor:off] = 0
                payload[off : off + length] = d
                cursor = off + length
            payload[cursor:] = 0
            wire.fill_header(header, schema, ranges, end)
            s.send(sample)
        self._sent(key)

    def _sent(self, key: tuple[int, int]) -> None:
        # sources count a frame when they send it; stages with inputs count per handled frame
        if self._counts_sends and self._last_key != key:
            self.frame_done(key)

    def frame_done(self, key: tuple[int, int]) -> None:
        self._last_key = key
        self._frames_done += 1
        print(f"@troupe progress {self._frames_done}", flush=True)

    def expect_frames(self, total: int) -> None:
        print(f"@troupe expect {total}", flush=True)

    def log(self, path: str, *archetypes: Any) -> None:
        """Logs to the run's Rerun recording on this frame's `frame` / `capture_time` timelines."""
        self.recorder.log(path, *archetypes)


def _record_array(value: Any, dtype: np.dtype) -> Any:
    if value is None:
        return np.zeros(0, dtype)
    if dtype.names is not None and isinstance(value, np.void):
        return np.asarray([value], dtype)
    return value


def _fill_key(header: Any, run_id: int, key: tuple[int, int], ts: int) -> None:
    header.run_id = run_id
    header.stream_id = int(key[0])
    header.frame_index = int(key[1])
    header.timestamp_ns = int(ts)
    header.flags = 0
    header.reserved = 0


def _run_id_number(run_id: str) -> int:
    try:
        return int(run_id, 16) & 0xFFFFFFFFFFFFFFFF
    except ValueError:
        h = 0xCBF29CE484222325
        for b in run_id.encode():
            h = ((h ^ b) * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
        return h


@dataclass
class StageSpec:
    stage: str
    about: str
    inputs: dict[str, Input]
    outputs: dict[str, Schema]
    config: dict
    paths: list[str]

    def describe(self) -> dict:
        return {
            "stage": self.stage,
            "about": self.about,
            "inputs": [
                {"name": n, "schema": schema_of(i.schema).name, "required": i.required}
                for n, i in self.inputs.items()
            ],
            "outputs": [
                {"name": n, "schema": s.name, "required": False} for n, s in self.outputs.items()
            ],
            "config": self.config,
            "paths": self.paths,
        }


class StageProgram:
    """A decorated handler: `main()` runs the stage (called by `run` when its file is the program)."""

    def __init__(self, spec: StageSpec, handler: Callable[..., Any]):
        self.spec = spec
        self.handler = handler

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return self.handler(*args, **kwargs)

    def main(self, argv: list[str] | None = None) -> int:
        argv = sys.argv[1:] if argv is None else argv
        if "--describe" in argv:
            print(json.dumps(self.spec.describe(), indent=2))
            return 0
        if "--help" in argv or "-h" in argv or LAUNCH_ENV not in os.environ:
            print(
                f"{sys.argv[0]}: Troupe `{self.spec.stage}` stage (Python): {self.spec.about}\n\n"
                "Stages are started by the launcher: `troupe run GRAPH.toml`.\n"
                "`--describe` prints this stage's ports and config as JSON.",
                file=sys.stderr,
            )
            return 0 if argv else 2
        signal.signal(signal.SIGINT, _on_signal)
        signal.signal(signal.SIGTERM, _on_signal)
        try:
            _run(self.spec, self.handler)
            return 0
        except transport.Stopped:
            return 0
        except transport.ConsumerGone as e:
            print(f"stopping: {e}", file=sys.stderr)
            return PEER_GONE_EXIT
        except Exception as e:
            # the traceback of the cause (the handler's own frames), then the whole chain in one line
            root = e
            while root.__cause__ is not None:
                root = root.__cause__
            traceback.print_exception(type(root), root, root.__traceback__, file=sys.stderr)
            print(f"error: {_chain(e)}", file=sys.stderr)
            return 1

    def run(self) -> None:
        """`sys.exit(main())`."""
        sys.stdout.reconfigure(line_buffering=True)
        sys.exit(self.main())


def _chain(e: BaseException) -> str:
    parts = []
    while e is not None:
        parts.append(str(e) or type(e).__name__)
        e = e.__cause__
    return ": ".join(parts)


class FrameError(Exception):
    pass


def stage(
    name: str,
    about: str,
    *,
    inputs: Mapping[str, Input | Schema | str] | None = None,
    outputs: Mapping[str, Schema | str] | None = None,
    config: Mapping[str, Any] | None = None,
    paths: list[str] | None = None,
) -> Callable[[Callable[..., Any]], StageProgram]:
    """Makes a function a stage. With inputs, it is called once per complete frame key as
    `handler(ctx, **messages)` (a `Message` per connected input, `None` for an unconnected optional
    one) and may return `{output: message or arrays}` to send; without inputs (a source) it is
    called once as `handler(ctx)` and sends with `ctx.send`."""

    def wrap(handler: Callable[..., Any]) -> StageProgram:
        ins = {
            n: (i if isinstance(i, Input) else Input(i))
            for n, i in (inputs or {}).items()
        }
        ins = {n: Input(schema_of(i.schema), i.required) for n, i in ins.items()}
        outs = {n: schema_of(s) for n, s in (outputs or {}).items()}
        spec = StageSpec(name, about, ins, outs, dict(config or {}), list(paths or []))
        return StageProgram(spec, handler)

    return wrap


def _run(spec: StageSpec, handler: Callable[..., Any]) -> None:
    raw = os.environ.get(LAUNCH_ENV, "")
    try:
        launch = json.loads(raw)
    except json.JSONDecodeError as e:
        raise RuntimeError(f"{LAUNCH_ENV} does not hold a stage launch description") from e
    config = merged(spec.config, launch.get("config") or {})
    # a host of a graph that spans machines gives its stages their own resource id (`Launch`)
    resources_id = launch.get("resources_id") or launch["run_id"]
    node = transport.create_node(launch["stage_id"], transport.run_config(resources_id))
    receivers: list[transport.EdgeReceiver] = []
    names: list[str] = []
    for name, edge in sorted(launch["inputs"].items()):
        if name not in spec.inputs:
            raise RuntimeError(f"the launcher connected unknown input `{name}`")
        receivers.append(transport.EdgeReceiver(node, transport.EdgeSpec(edge)))
        names.append(name)
    ctx = Context(launch, config, node, spec)
    ctx._counts_sends = not receivers
    ok = False
    try:
        if receivers:
            _for_each_frame(ctx, spec, receivers, names, handler)
        else:
            handler(ctx)
        ok = True
    finally:
        _finish(ctx, ok)


def _finish(ctx: Context, ok: bool) -> None:
    error: Exception | None = None
    if ok:
        for _, senders in ctx._outputs.values():
            for s in senders:
                try:
                    sample = s.loan(0, stop_requested)
                    h = transport.header_of(sample)
                    _fill_key(h, ctx.run_id, (0, 0), 0)
                    wire.fill_header(h, wire.Frame, [], 0)
                    h.schema_id = h.schema_version = 0
                    h.flags = wire.FLAG_END_OF_STREAM
                    s.send(sample)
                except Exception as e:
                    error = error or e
        for _, senders in ctx._outputs.values():
            for s in senders:
                try:
                    s.flush(stop_requested, 30.0)
                except transport.ConsumerGone:
                    pass
                except Exception as e:
                    error = error or e
    ctx.recorder.close()
    if error is not None:
        raise error


def _for_each_frame(
    ctx: Context,
    spec: StageSpec,
    inputs: list[transport.EdgeReceiver],
    names: list[str],
    handler: Callable[..., Any],
) -> None:
    n = len(inputs)
    any_latest = any(i.spec.policy == "latest" for i in inputs)
    waitset = (
        iox2.WaitSetBuilder.new()
        .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        .create(iox2.ServiceType.Ipc)
    )
    guards = [waitset.attach_notification(i.listener) for i in inputs]
    pending: dict[tuple[int, int], list[Any]] = {}
    ended = [False] * n
    stale = 0
    handled_ms: list[float] = []
    started_loop = time.monotonic()
    timing_path = f"timing/{ctx.stage_id}"
    if ctx.recorder.enabled:
        import rerun as rr

        # as the Rust stages draw it: a line with a marker at each frame
        ctx.recorder.log_static(timing_path, rr.SeriesLines(widths=[1.5]), rr.SeriesPoints(marker_sizes=[4.0]))
    unconnected = {k: None for k in spec.inputs if k not in names}

    def release(i: int, sample: Any) -> None:
        sample.delete()
        inputs[i].ack(1)

    while True:
        for i, edge in enumerate(inputs):
            edge.clear_event()
            while True:
                sample = edge.receive()
                if sample is None:
                    break
                h = transport.header_of(sample)
                if h.flags & wire.FLAG_END_OF_STREAM:
                    ended[i] = True
                    release(i, sample)
                    continue
                key = (int(h.stream_id), int(h.frame_index))
                slot = pending.setdefault(key, [None] * n)
                if slot[i] is not None:
                    # a second message for one key on one input replaces the first
                    release(i, slot[i])
                slot[i] = sample
                if edge.spec.policy == "latest":
                    waiting = [k for k in sorted(pending) if pending[k][i] is not None]
                    for k in waiting[: max(0, len(waiting) - edge.spec.depth)]:
                        release(i, pending[k][i])
                        pending[k][i] = None
                        stale += 1
        for key in sorted(k for k, s in pending.items() if all(x is not None for x in s)):
            samples = pending.pop(key)
            msgs = {}
            for name, sample, (port_name) in zip(names, samples, names):
                schema = schema_of(spec.inputs[port_name].schema)
                addr, length = transport.payload_of(sample)
                try:
                    msgs[name] = messages.decode(
                        schema, transport.header_of(sample), addr, length
                    )
                except wire.ReadError as e:
                    raise FrameError(f"frame {key[1]} of stream {key[0]}: input `{name}`") from e
            h0 = transport.header_of(samples[0])
            ctx.key, ctx.timestamp_ns = key, int(h0.timestamp_ns)
            ctx.recorder.set_frame(key[1], ctx.timestamp_ns)
            t0 = time.monotonic()
            try:
                out = handler(ctx, **msgs, **unconnected)
                if out:
                    for output, message in out.items():
                        ctx.send(output, message)
            except (transport.Stopped, transport.ConsumerGone):
                raise  # a stop or a consumer gone while sending: exit 0 or 3, not a frame's error
            except Exception as e:
                raise FrameError(f"frame {key[1]} of stream {key[0]}") from e
            ms = (time.monotonic() - t0) * 1e3
            handled_ms.append(ms)
            if ctx.recorder.enabled:
                import rerun as rr

                ctx.recorder.log(timing_path, rr.Scalars([ms]))
            msgs.clear()
            for i, sample in enumerate(samples):
                release(i, sample)
            ctx.frame_done(key)
            if any_latest:
                for k in [k for k in pending if k < key]:
                    for i, sample in enumerate(pending.pop(k)):
                        if sample is not None:
                            release(i, sample)
                            stale += 1
        if all(ended):
            break
        if _stop:
            raise transport.Stopped("stopped by a termination signal")
        waitset.wait_and_process_with_timeout(transport.WAKE_INTERVAL)
    del guards
    if pending:
        missing = "; ".join(
            f"frame {k[1]} (no {', '.join(nm for nm, x in zip(names, s) if x is None)})"
            for k, s in sorted(pending.items())
        )
        print(
            f"warning: {len(pending)} frame(s) never had all inputs and were not processed: {missing}",
            file=sys.stderr,
        )
    if stale:
        print(
            f"info: {stale} older message(s) were skipped under the `latest` queue policy",
            file=sys.stderr,
        )
    if handled_ms:
        busy = sum(handled_ms) / ((time.monotonic() - started_loop) * 1e3)
        print(
            f"info: {len(handled_ms)} frames handled in {float(np.median(handled_ms)):.1f} ms each "
            f"(median), busy {100 * busy:.0f} % of the time",
            file=sys.stderr,
        )
