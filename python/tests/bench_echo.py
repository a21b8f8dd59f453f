"""The Python end of the handoff bench (`cargo bench -p troupe-graph --bench handoff`): receives
each message on `bench/frames`, reads its clock stamp through a numpy array over the shared memory,
checks that the array's data pointer is the sample's payload address (no copy was made), and
answers with the stamp on `bench/back` (64 bytes). With `TROUPE_BENCH_COPY=1` it first copies the
payload out (`np.array(view)`), to show what one copy costs at each size."""

import ctypes
import os
import sys

import numpy as np

from troupe_stage import transport, wire

run_id = os.environ["TROUPE_BENCH_ADDR"]
count = int(os.environ["TROUPE_BENCH_COUNT"])
copy = os.environ.get("TROUPE_BENCH_COPY") == "1"
node = transport.create_node("python", transport.run_config(run_id))
rx = transport.EdgeReceiver(node, transport.EdgeSpec({"name": "bench/frames", "policy": "all", "depth": 1}))
tx = transport.EdgeSender(node, transport.EdgeSpec({"name": "bench/back", "policy": "all", "depth": 1}), 64)
never = lambda: False
done = 0
checked = 0
while done < count:
    rx.listener.timed_wait(transport.WAKE_INTERVAL)
    while (sample := rx.receive()) is not None:
        address, length = transport.payload_of(sample)
        view = wire.payload_view(address, length, writeable=False)
        if view.__array_interface__["data"][0] != address:
            sys.exit(f"numpy array at {view.__array_interface__['data'][0]:#x}, payload at {address:#x}")
        checked += 1
        data = np.array(view) if copy else view
        stamp = int(data[:8].view(np.uint64)[0])
        del view, data
        sample.delete()
        rx.ack(1)
        reply = tx.loan(64, never)
        a, n = transport.payload_of(reply)
        out = wire.payload_view(a, n, writeable=True)
        out[:] = 0
        out[:8].view(np.uint64)[0] = stamp
        ctypes.memset(reply.user_header_ptr, 0, ctypes.sizeof(wire.MessageHeader))
        transport.header_of(reply).payload_len = 64
        tx.send(reply)
        done += 1
tx.flush(never, 30.0)
print(f"python: {checked} messages read in place (numpy data pointer == payload address)", file=sys.stderr)
