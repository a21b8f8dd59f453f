"""One graph edge over iceoryx2, exactly as `graph/src/transport.rs` opens it, so that a Python stage
and a Rust stage meet on the same services: the message publish-subscribe (`[u8]` with the
`MessageHeader` user header, payload aligned to 16), the data event, and the acknowledgement
publish-subscribe (`u64`) with its event. Settings that iceoryx2 compares when a service is opened
(type names, sizes, alignment, overflow, buffer sizes, ports) are the Rust side's."""

from __future__ import annotations

import ctypes
import time
from typing import Any, Callable

import iceoryx2 as iox2

from . import wire

WAKE_INTERVAL = iox2.Duration.from_millis(100)
PAYLOAD = iox2.Slice[ctypes.c_uint8]


class TransportError(Exception):
    pass


class ConsumerGone(TransportError):
    """The stage consuming an edge has gone away (exit status 3)."""


class Stopped(TransportError):
    """A stop was requested (SIGINT, SIGTERM)."""


def run_config(run_id: str) -> Any:
    """The iceoryx2 config of one run: its own file prefix and root folder (`RunResources`)."""
    c = iox2.config.default()
    g = c.global_cfg
    g.prefix = iox2.FileName.new(f"troupe_{run_id}_")
    g.root_path = iox2.Path.new(f"/tmp/iceoryx2/troupe_{run_id}/")
    return c


def create_node(stage: str, config: Any) -> Any:
    try:
        return (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(stage))
            .config(config)
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
    except Exception as e:
        raise TransportError(f"cannot create the iceoryx2 node of stage `{stage}`: {e!r}") from e


class EdgeSpec:
    def __init__(self, d: dict):
        self.name: str = d["name"]
        self.policy: str = d["policy"]
        self.depth: int = int(d["depth"])

    def to_json(self) -> dict:
        return {"name": self.name, "policy": self.policy, "depth": self.depth}


class _Services:
    def __init__(self, node: Any, spec: EdgeSpec):
        def name(n: str) -> Any:
            return iox2.ServiceName.new(n)

        try:
            self.data = (
                node.service_builder(name(spec.name))
                .publish_subscribe(PAYLOAD)
                .user_header(wire.MessageHeader)
                .payload_alignment(iox2.Alignment.new(wire.ARRAY_ALIGN))
                .enable_safe_overflow(spec.policy == "latest")
                .subscriber_max_buffer_size(spec.depth + 1)
                .subscriber_max_borrowed_samples(spec.depth + 2)
                .history_size(0)
                .max_publishers(1)
                .max_subscribers(1)
                .open_or_create()
            )
            self.data_event = node.service_builder(name(f"{spec.name}/data")).event().open_or_create()
            self.ack = (
                node.service_builder(name(f"{spec.name}/ack"))
                .publish_subscribe(ctypes.c_uint64)
                .enable_safe_overflow(True)
                .subscriber_max_buffer_size(2)
                .history_size(0)
                .max_publishers(1)
                .max_subscribers(1)
                .open_or_create()
            )
            self.ack_event = (
                node.service_builder(name(f"{spec.name}/ack/event")).event().open_or_create()
            )
        except Exception as e:
            raise TransportError(f"cannot open edge `{spec.name}`: {e!r}") from e


class EdgeSender:
    """The producing end of an edge."""

    def __init__(self, node: Any, spec: EdgeSpec, initial_len: int):
        self.spec = spec
        self.services = s = _Services(node, spec)
        try:
            # listener and ack subscriber first: the consumer's hello cannot be missed
            self.ack_listener = s.ack_event.listener_builder().create()
            self.ack_subscriber = s.ack.subscriber_builder().create()
            self.publisher = (
                s.data.publisher_builder()
                .initial_max_slice_len(max(initial_len, 1))
                .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
                .max_loaned_samples(2)
                .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
                .create()
            )
            self.notifier = s.data_event.notifier_builder().create()
        except Exception as e:
            raise TransportError(f"cannot open edge `{spec.name}`: {e!r}") from e
        self.connected = False
        self.sent = 0
        self.acked = 0

    def _consumer_present(self) -> bool:
        return self.services.data.dynamic_config.number_of_subscribers > 0

    def _drain_acks(self) -> None:
        self.ack_listener.try_wait()
        while True:
            s = self.ack_subscriber.receive()
            if s is None:
                return
            self.acked = max(self.acked, int(s.payload().contents.value))
            s.delete()

    def _wait_until(self, stop: Callable[[], bool], ready: Callable[[], bool]) -> None:
        while True:
            self._drain_acks()
            if ready():
                return
            if stop():
                raise Stopped("stopped by a termination signal")
            if self.connected and not self._consumer_present():
                raise ConsumerGone(f"the stage consuming edge `{self.spec.name}` has gone away")
            try:
                self.ack_listener.timed_wait(WAKE_INTERVAL)
            except iox2.ListenerWaitError as e:
                # a signal (SIGTERM, SIGINT) interrupted the wait: the loop's `stop()` says so
                if "InterruptSignal" not in str(e):
                    raise

    def wait_connected(self, stop: Callable[[], bool]) -> None:
        if not self.connected:
            self._wait_until(stop, self._consumer_present)
            self.connected = True

    def loan(self, length: int, stop: Callable[[], bool]) -> Any:
        """Waits for room (`all`) and loans a sample of `length` payload bytes."""
        self.wait_connected(stop)
        if self.spec.policy == "all":
            self._wait_until(stop, lambda: self.sent - self.acked < self.spec.depth)
        try:
            return self.publisher.loan_slice_uninit(max(length, 0))
        except Exception as e:
            raise TransportError(
                f"cannot send on edge `{self.spec.name}`: cannot loan {length} bytes: {e!r}"
            ) from e

    def send(self, sample: Any) -> None:
        """Sends a loaned sample whose every byte has been written."""
        try:
            sample.assume_init().send()
            self.sent += 1
            self.notifier.notify()
        except Exception as e:
            raise TransportError(f"cannot send on edge `{self.spec.name}`: {e!r}") from e

    def flush(self, stop: Callable[[], bool], timeout_s: float) -> None:
        until = time.monotonic() + timeout_s
        sent = self.sent
        self._wait_until(stop, lambda: self.acked >= sent or time.monotonic() > until)


class EdgeReceiver:
    """The consuming end of an edge."""

    def __init__(self, node: Any, spec: EdgeSpec):
        self.spec = spec
        self.services = s = _Services(node, spec)
        try:
            self.listener = s.data_event.listener_builder().create()
            self.subscriber = s.data.subscriber_builder().buffer_size(spec.depth + 1).create()
            self.ack_publisher = s.ack.publisher_builder().create()
            self.ack_notifier = s.ack_event.notifier_builder().create()
        except Exception as e:
            raise TransportError(f"cannot open edge `{spec.name}`: {e!r}") from e
        self.consumed = 0
        # hello: wakes a producer that waits for its consumer
        self.ack_notifier.notify()

    def clear_event(self) -> None:
        self.listener.try_wait()

    def receive(self) -> Any:
        try:
            return self.subscriber.receive()
        except Exception as e:
            raise TransportError(f"cannot receive on edge `{self.spec.name}`: {e!r}") from e

    def ack(self, n: int) -> None:
        if n == 0:
            return
        self.consumed += n
        try:
            self.ack_publisher.send_copy(ctypes.c_uint64(self.consumed))
            self.ack_notifier.notify()
        except Exception as e:
            raise TransportError(f"cannot send on edge `{self.spec.name}/ack`: {e!r}") from e


def remove_run(run_id: str) -> None:
    """Removes what a run left (stale nodes through iceoryx2): for tests and benchmarks."""
    config = run_config(run_id)
    try:
        for state in iox2.Node.list(iox2.ServiceType.Ipc, config):
            dead = getattr(state, "dead", None)
            if dead is not None:
                dead.try_remove_stale_resources()
    except Exception:
        pass


def header_of(sample: Any) -> Any:
    """The sample's `MessageHeader` in place (a ctypes structure over the shared memory)."""
    return wire.MessageHeader.from_address(sample.user_header_ptr)


def payload_of(sample: Any) -> tuple[int, int]:
    """Address and length in bytes of a sample's payload."""
    p = sample.payload()
    return p.as_ptr(), p.len()
