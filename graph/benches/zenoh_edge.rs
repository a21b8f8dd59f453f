//! One graph edge across hosts (Zenoh over a veth pair between two network namespaces, through the
//! bridges of `troupe_graph::remote`) beside the same edge in shared memory on one host.
//!
//! `cargo bench -p troupe-graph --bench zenoh_edge` (as root: it makes two network namespaces,
//! `troupe_tests::netns`; without them it says so and measures nothing) prints, for 64 B, 1 MB and
//! 12 MB payloads, the median and p99 latency and the messages per second of each.
//!
//! Measured as `handoff` measures: the producer stage fills the message in shared memory, stamps
//! the monotonic clock (one clock for both namespaces: one kernel) into its first 8 bytes and sends
//! it; the consumer stage reads the clock when the message is in its hands. Latency runs keep one
//! message in flight (depth 1: under `all` the producer waits for the consumer's acknowledgement,
//! which across hosts is the credit travelling back); throughput runs keep up to 4 in flight.
//! Across hosts the path is: producer -> shared memory -> bridge (first namespace) -> Zenoh TCP ->
//! bridge (second namespace) -> shared memory -> consumer.

#![allow(clippy::unwrap_used)] // run by hand: a panic with its message is the report

use std::io::Write;
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use troupe_graph::remote::{open_session, start_bridges};
use troupe_graph::transport::{create_node, EdgeReceiver, EdgeSender, EdgeSpec, RunResources};
use troupe_graph::QueuePolicy;
use troupe_schemas::{MessageHeader, FLAG_END_OF_STREAM};
use troupe_tests::netns::{TwoHosts, SECOND_ADDRESS};

const SIZES: [(usize, &str, usize); 3] = [
    (64, "64 B", 2_000),
    (1 << 20, "1 MB", 300),
    (2048 * 2048 * 3, "12 MB", 60),
];

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the timespec we pass.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn spec(depth: usize) -> EdgeSpec {
    EdgeSpec {
        name: "bench/in".into(),
        policy: QueuePolicy::All,
        depth,
    }
}

fn env(name: &str) -> String {
    std::env::var(name).unwrap()
}

fn endpoint() -> String {
    format!("tcp/{SECOND_ADDRESS}:7448")
}

/// The producing process: `count` messages of `size` bytes, then end-of-stream.
fn produce(run: &str, cross: bool, size: usize, count: usize, depth: usize) {
    let stop = Arc::new(AtomicBool::new(false));
    let resources = RunResources::new(&format!("{run}_a"));
    let _bridges = cross.then(|| {
        let session = open_session(None, &[endpoint()]).unwrap();
        let b = start_bridges(&session, &resources, run, &[], &[spec(depth)], &stop).unwrap();
        (session, b)
    });
    let node = create_node("producer", &resources.config().unwrap()).unwrap();
    let mut tx = EdgeSender::create(&node, &spec(depth), size).unwrap();
    let header = MessageHeader::default();
    for _ in 0..count {
        tx.send_with(&header, size, &stop, |buf| {
            for b in buf.iter_mut() {
                b.write(0);
            }
            for (b, v) in buf.iter_mut().zip(now_ns().to_le_bytes()) {
                b.write(v);
            }
        })
        .unwrap();
    }
    let eos = MessageHeader {
        flags: FLAG_END_OF_STREAM,
        ..Default::default()
    };
    tx.send_with(&eos, 0, &stop, |_| {}).unwrap();
    tx.flush(&stop, Duration::from_secs(30)).unwrap();
    drop((tx, node));
    if let Some((_session, bridges)) = _bridges {
        for b in bridges {
            b.thread.join().unwrap().unwrap();
        }
    }
    resources.remove_all();
}

/// The consuming process: prints one latency (ns) per message, then the messages per second.
fn consume(run: &str, cross: bool, depth: usize) {
    let stop = Arc::new(AtomicBool::new(false));
    let resources = RunResources::new(&format!("{run}_{}", if cross { "b" } else { "a" }));
    let bridges = cross.then(|| {
        let session = open_session(Some(&endpoint()), &[]).unwrap();
        let b = start_bridges(&session, &resources, run, &[spec(depth)], &[], &stop).unwrap();
        (session, b)
    });
    let node = create_node("consumer", &resources.config().unwrap()).unwrap();
    let rx = EdgeReceiver::create(&node, &spec(depth)).unwrap();
    let mut lat = Vec::new();
    let (mut first, mut last) = (None, Instant::now());
    'outer: loop {
        rx.listener()
            .timed_wait(|_| {}, Duration::from_millis(100))
            .ok();
        while let Some(s) = rx.receive().unwrap() {
            let t = now_ns();
            if s.user_header().flags & FLAG_END_OF_STREAM != 0 {
                drop(s);
                rx.ack(1).unwrap();
                break 'outer;
            }
            let stamp = u64::from_le_bytes(s.payload()[..8].try_into().unwrap());
            lat.push(t.saturating_sub(stamp));
            drop(s);
            rx.ack(1).unwrap();
            first.get_or_insert_with(Instant::now);
            last = Instant::now();
        }
    }
    let secs = first.map(|f| (last - f).as_secs_f64()).unwrap_or(0.0);
    let rate = if secs > 0.0 {
        (lat.len() - 1) as f64 / secs
    } else {
        0.0
    };
    let mut out = std::io::stdout();
    for l in &lat {
        writeln!(out, "{l}").ok();
    }
    writeln!(out, "rate {rate}").ok();
    out.flush().ok();
    drop((rx, node));
    // the bridge ends after end-of-stream; keep the session until it has sent its last credit
    if let Some((_session, bridges)) = bridges {
        for b in bridges {
            b.thread.join().unwrap().unwrap();
        }
    }
    resources.remove_all();
}

/// One measurement: (median us, p99 us, messages per second).
fn measure(
    hosts: &TwoHosts,
    cross: bool,
    size: usize,
    count: usize,
    depth: usize,
) -> (f64, f64, f64) {
    let run = format!("zb{}{}", std::process::id(), now_ns() % 1_000_000);
    let exe = std::env::current_exe().unwrap();
    let role = |c: &mut Command, r: &str| {
        c.env("TROUPE_BENCH_ROLE", r)
            .env("TROUPE_BENCH_RUN", &run)
            .env("TROUPE_BENCH_CROSS", if cross { "1" } else { "0" })
            .env("TROUPE_BENCH_SIZE", size.to_string())
            .env("TROUPE_BENCH_COUNT", count.to_string())
            .env("TROUPE_BENCH_DEPTH", depth.to_string());
    };
    let mut c = if cross {
        hosts.command_in_second(&exe)
    } else {
        hosts.command_in_first(&exe)
    };
    role(&mut c, "consumer");
    let consumer = c.stdout(Stdio::piped()).spawn().unwrap();
    let mut p = hosts.command_in_first(&exe);
    role(&mut p, "producer");
    let producer = p.status().unwrap();
    assert!(producer.success());
    let out = consumer.wait_with_output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lat: Vec<f64> = Vec::new();
    let mut rate = 0.0;
    for l in text.lines() {
        match l.strip_prefix("rate ") {
            Some(r) => rate = r.parse().unwrap(),
            None => lat.push(l.parse::<f64>().unwrap() / 1e3),
        }
    }
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize];
    (q(0.5), q(0.99), rate)
}

fn main() {
    if let Ok(role) = std::env::var("TROUPE_BENCH_ROLE") {
        let (run, cross) = (env("TROUPE_BENCH_RUN"), env("TROUPE_BENCH_CROSS") == "1");
        let depth: usize = env("TROUPE_BENCH_DEPTH").parse().unwrap();
        if role == "producer" {
            let size = env("TROUPE_BENCH_SIZE").parse().unwrap();
            let count = env("TROUPE_BENCH_COUNT").parse().unwrap();
            produce(&run, cross, size, count, depth);
        } else {
            consume(&run, cross, depth);
        }
        return;
    }
    if std::env::args().any(|a| a == "--list") {
        println!("zenoh_edge: bench");
        return;
    }
    let hosts = match TwoHosts::new("zb") {
        Ok(h) => h,
        Err(why) => {
            println!("zenoh_edge: skipped, cannot create two network namespaces ({why}); run it as root with iproute2");
            return;
        }
    };
    println!("One edge: shared memory on one host, and across two hosts (Zenoh over a veth pair)");
    println!("latency: median / p99 with one message in flight; throughput: up to 4 in flight");
    println!(
        "{:>6} | {:>36} | {:>36}",
        "size", "shared memory (one host)", "Zenoh across hosts"
    );
    for (size, label, count) in SIZES {
        let mut cells = Vec::new();
        for cross in [false, true] {
            let (median, p99, _) = measure(&hosts, cross, size, count, 1);
            let (_, _, rate) = measure(&hosts, cross, size, count, 4);
            cells.push(format!("{median:>9.1} us / {p99:>8.1} us, {rate:>7.0}/s"));
        }
        println!("{label:>6} | {:>36} | {:>36}", cells[0], cells[1]);
    }
}
