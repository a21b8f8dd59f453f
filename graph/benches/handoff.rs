//! Frame hand-off between two processes: Troupe's iceoryx2 edge against a Unix domain socket, and a
//! round trip through a Python stage (the `troupe-stage` SDK, `python/`) against the same round trip
//! through a Rust process.
//!
//! `cargo bench -p troupe-graph --bench handoff` prints, for 64 B, 1 MB and 12 MB payloads (the last
//! is a 2048 x 2048 RGB frame): median and p99 latency and messages per second for each transport,
//! and the socket / iceoryx2 ratio. A second table gives the round trip (Rust sends the message,
//! the other process reads its stamp in place and answers with a 64-byte message, Rust reads the
//! answer) through a Rust echo, through the Python echo (`python/tests/bench_echo.py`, which reads
//! through a numpy array over the shared memory and checks that the array's data pointer is the
//! payload's address), and through the Python echo copying the payload out first (what one copy
//! costs). A round trip that stays flat from 64 B to 12 MB copies nothing. The Python is
//! `$TROUPE_PYTHON`, else the repository's `.venv/bin/python`; the table is skipped without it.
//!
//! Both transports are measured the same way. The producer fills the message (in shared memory for
//! iceoryx2, in a heap buffer for the socket), stamps the monotonic clock into its first 8 bytes and
//! hands it over; the consumer, woken by the transport (an iceoryx2 event or a blocking read), reads
//! the clock when the whole message is in its hands: that difference is the latency. Latency runs are
//! ping-pong (one message in flight); throughput runs keep up to 4 in flight and count messages per
//! second, filling included.

#![allow(clippy::unwrap_used)] // run by hand: a panic with its message is the report

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use troupe_graph::transport::{create_node, EdgeReceiver, EdgeSender, EdgeSpec, RunResources};
use troupe_graph::QueuePolicy;
use troupe_schemas::MessageHeader;

const SIZES: [(usize, &str, usize); 3] = [
    (64, "64 B", 20_000),
    (1 << 20, "1 MB", 2_000),
    (2048 * 2048 * 3, "12 MB", 300),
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

#[derive(Clone, Copy)]
enum Role {
    Iceoryx,
    Socket,
}

fn main() {
    if let Ok(role) = std::env::var("TROUPE_BENCH_CONSUMER") {
        let size: usize = std::env::var("TROUPE_BENCH_SIZE").unwrap().parse().unwrap();
        let count: usize = std::env::var("TROUPE_BENCH_COUNT")
            .unwrap()
            .parse()
            .unwrap();
        let depth: usize = std::env::var("TROUPE_BENCH_DEPTH")
            .unwrap()
            .parse()
            .unwrap();
        let addr = std::env::var("TROUPE_BENCH_ADDR").unwrap();
        if role == "echo" {
            echo_iceoryx(&addr, count);
            return;
        }
        let lat = match role.as_str() {
            "iceoryx" => consume_iceoryx(&addr, size, count, depth),
            _ => consume_socket(&addr, size, count, depth),
        };
        let mut out = std::io::stdout();
        for l in lat {
            writeln!(out, "{l}").ok();
        }
        return;
    }
    if std::env::args().any(|a| a == "--list") {
        println!("handoff: bench");
        return;
    }
    println!("Frame hand-off between two processes (median / p99 latency, messages per second)");
    println!(
        "{:>6} | {:>34} | {:>34} | {:>13}",
        "size", "iceoryx2 edge (Troupe)", "Unix domain socket", "socket/iox2"
    );
    for (size, label, count) in SIZES {
        let (ice, ice_rate) = measure(Role::Iceoryx, size, count);
        let (sock, sock_rate) = measure(Role::Socket, size, count);
        let ratio = sock.0 / ice.0;
        println!(
            "{label:>6} | {:>9.1} us / {:>7.1} us, {:>7.0}/s | {:>9.1} us / {:>7.1} us, {:>7.0}/s | {:>10.1}x",
            ice.0, ice.1, ice_rate, sock.0, sock.1, sock_rate, ratio
        );
    }
    round_trips();
}

/// The second table: round trips through a Rust echo and the Python echo.
fn round_trips() {
    let python = std::env::var_os("TROUPE_PYTHON")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| repo().join(".venv/bin/python"));
    let script = repo().join("python/tests/bench_echo.py");
    if !python.exists() {
        println!(
            "(no Python at {}: round trips through Python skipped; run tools/python-env.sh)",
            python.display()
        );
        return;
    }
    println!();
    println!("Round trip Rust -> echo -> Rust (median / p99, round trips per second)");
    println!(
        "{:>6} | {:>34} | {:>34} | {:>34}",
        "size", "Rust echo", "Python echo (numpy, in place)", "Python echo, copying the payload"
    );
    for (size, label, count) in SIZES {
        let count = count.min(2_000);
        let rust = round_trip(Echo::Rust, size, count);
        let py = round_trip(
            Echo::Python {
                python: &python,
                script: &script,
                copy: false,
            },
            size,
            count,
        );
        let py_copy = round_trip(
            Echo::Python {
                python: &python,
                script: &script,
                copy: true,
            },
            size,
            count,
        );
        let cell =
            |((m, p), r): ((f64, f64), f64)| format!("{m:>9.1} us / {p:>7.1} us, {r:>7.0}/s");
        println!(
            "{label:>6} | {} | {} | {}",
            cell(rust),
            cell(py),
            cell(py_copy)
        );
    }
}

fn repo() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

enum Echo<'a> {
    Rust,
    Python {
        python: &'a std::path::Path,
        script: &'a std::path::Path,
        copy: bool,
    },
}

/// Ping-pong of `count` messages of `size` bytes through `echo`: ((median us, p99 us), per second).
fn round_trip(echo: Echo, size: usize, count: usize) -> ((f64, f64), f64) {
    let id = format!("bench{}{}", std::process::id(), now_ns() % 1_000_000);
    let mut cmd = match echo {
        Echo::Rust => {
            let mut c = Command::new(std::env::current_exe().unwrap());
            c.env("TROUPE_BENCH_CONSUMER", "echo");
            c
        }
        Echo::Python {
            python,
            script,
            copy,
        } => {
            let mut c = Command::new(python);
            c.arg(script)
                .env("TROUPE_BENCH_COPY", if copy { "1" } else { "0" });
            c
        }
    };
    cmd.env("TROUPE_BENCH_ADDR", &id)
        .env("TROUPE_BENCH_SIZE", size.to_string())
        .env("TROUPE_BENCH_COUNT", count.to_string())
        .env("TROUPE_BENCH_DEPTH", "1")
        .stdout(Stdio::null());
    let mut child = cmd.spawn().unwrap();
    let stop = AtomicBool::new(false);
    let res = RunResources::new(&id);
    let node = create_node("producer", &res.config().unwrap()).unwrap();
    let mut tx = EdgeSender::create(&node, &spec(1), size).unwrap();
    let rx = EdgeReceiver::create(&node, &back_spec()).unwrap();
    let header = MessageHeader::default();
    let mut us = Vec::with_capacity(count);
    let start = Instant::now();
    for i in 0..count {
        let mut stamped = 0;
        tx.send_with(&header, size, &stop, |p| {
            fill(p, i as u8);
            stamped = now_ns();
            for (d, s) in p.iter_mut().zip(stamped.to_le_bytes()) {
                d.write(s);
            }
        })
        .unwrap();
        let back = loop {
            if let Some(s) = rx.receive().unwrap() {
                break s;
            }
            rx.listener()
                .timed_wait(|_| {}, Duration::from_millis(100))
                .ok();
        };
        let t = now_ns();
        let echoed = u64::from_le_bytes(back.payload()[..8].try_into().unwrap());
        assert_eq!(echoed, stamped, "the echo answered another message");
        drop(back);
        rx.ack(1).unwrap();
        us.push(t.saturating_sub(stamped) as f64 / 1000.0);
    }
    let rate = count as f64 / start.elapsed().as_secs_f64();
    tx.flush(&stop, Duration::from_secs(30)).unwrap();
    assert!(child.wait().unwrap().success(), "the echo failed");
    drop((tx, rx, node));
    res.remove_all();
    us.sort_by(f64::total_cmp);
    let p99 = us[(us.len() * 99 / 100).min(us.len() - 1)];
    ((us[us.len() / 2], p99), rate)
}

fn back_spec() -> EdgeSpec {
    EdgeSpec {
        name: "bench/back".into(),
        policy: QueuePolicy::All,
        depth: 1,
    }
}

/// The Rust echo: reads each message's stamp in place and answers with it in 64 bytes.
fn echo_iceoryx(id: &str, count: usize) {
    let stop = AtomicBool::new(false);
    let res = RunResources::new(id);
    let node = create_node("echo", &res.config().unwrap()).unwrap();
    let rx = EdgeReceiver::create(&node, &spec(1)).unwrap();
    let mut tx = EdgeSender::create(&node, &back_spec(), 64).unwrap();
    let header = MessageHeader::default();
    let mut done = 0;
    while done < count {
        rx.listener()
            .timed_wait(|_| {}, Duration::from_millis(100))
            .ok();
        while let Some(s) = rx.receive().unwrap() {
            let stamp: [u8; 8] = s.payload()[..8].try_into().unwrap();
            drop(s);
            rx.ack(1).unwrap();
            tx.send_with(&header, 64, &stop, |p| {
                for (i, d) in p.iter_mut().enumerate() {
                    d.write(if i < 8 { stamp[i] } else { 0 });
                }
            })
            .unwrap();
            done += 1;
        }
    }
    tx.flush(&stop, Duration::from_secs(30)).unwrap();
}

/// Returns ((median us, p99 us), messages per second).
fn measure(role: Role, size: usize, count: usize) -> ((f64, f64), f64) {
    let lat = run_pair(role, size, count, 1);
    let mut us: Vec<f64> = lat.iter().map(|&ns| ns as f64 / 1000.0).collect();
    us.sort_by(f64::total_cmp);
    let median = us[us.len() / 2];
    let p99 = us[(us.len() * 99 / 100).min(us.len() - 1)];
    let start = Instant::now();
    let n = run_pair(role, size, count, 4).len();
    let rate = n as f64 / start.elapsed().as_secs_f64();
    ((median, p99), rate)
}

fn run_pair(role: Role, size: usize, count: usize, depth: usize) -> Vec<u64> {
    let id = format!("bench{}{}", std::process::id(), now_ns() % 1_000_000);
    let exe = std::env::current_exe().unwrap();
    let mut cmd = Command::new(exe);
    cmd.env("TROUPE_BENCH_SIZE", size.to_string())
        .env("TROUPE_BENCH_COUNT", count.to_string())
        .env("TROUPE_BENCH_DEPTH", depth.to_string())
        .stdout(Stdio::piped());
    let lat = match role {
        Role::Iceoryx => {
            cmd.env("TROUPE_BENCH_CONSUMER", "iceoryx")
                .env("TROUPE_BENCH_ADDR", &id);
            let child = cmd.spawn().unwrap();
            produce_iceoryx(&id, size, count, depth);
            collect(child)
        }
        Role::Socket => {
            let path = std::env::temp_dir().join(format!("troupe-{id}.sock"));
            let listener = UnixListener::bind(&path).unwrap();
            cmd.env("TROUPE_BENCH_CONSUMER", "socket")
                .env("TROUPE_BENCH_ADDR", &path);
            let child = cmd.spawn().unwrap();
            let (stream, _) = listener.accept().unwrap();
            produce_socket(stream, size, count, depth);
            std::fs::remove_file(&path).ok();
            collect(child)
        }
    };
    if let Role::Iceoryx = role {
        RunResources::new(&id).remove_all();
    }
    lat
}

fn collect(child: std::process::Child) -> Vec<u64> {
    let out = child.wait_with_output().unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.parse().ok())
        .collect()
}

fn fill(payload: &mut [std::mem::MaybeUninit<u8>], seed: u8) {
    for (i, b) in payload.iter_mut().enumerate() {
        b.write(seed.wrapping_add(i as u8));
    }
}

fn spec(depth: usize) -> EdgeSpec {
    EdgeSpec {
        name: "bench/frames".into(),
        policy: QueuePolicy::All,
        depth,
    }
}

fn produce_iceoryx(id: &str, size: usize, count: usize, depth: usize) {
    let stop = AtomicBool::new(false);
    let res = RunResources::new(id);
    let node = create_node("producer", &res.config().unwrap()).unwrap();
    let mut tx = EdgeSender::create(&node, &spec(depth), size).unwrap();
    let header = MessageHeader::default();
    let mut send_ns = Vec::with_capacity(count);
    for i in 0..count {
        let mut stamped = 0;
        tx.send_with(&header, size, &stop, |p| {
            fill(p, i as u8);
            stamped = now_ns();
            for (d, s) in p.iter_mut().zip(stamped.to_le_bytes()) {
                d.write(s);
            }
        })
        .unwrap();
        send_ns.push(now_ns() - stamped);
    }
    if std::env::var_os("TROUPE_BENCH_VERBOSE").is_some() {
        send_ns.sort_unstable();
        eprintln!(
            "  producer: stamp to send() returned, median {} ns",
            send_ns[count / 2]
        );
    }
    tx.flush(&stop, Duration::from_secs(30)).unwrap();
}

fn consume_iceoryx(id: &str, _size: usize, count: usize, depth: usize) -> Vec<u64> {
    let res = RunResources::new(id);
    let node = create_node("consumer", &res.config().unwrap()).unwrap();
    let rx = EdgeReceiver::create(&node, &spec(depth)).unwrap();
    let mut lat = Vec::with_capacity(count);
    while lat.len() < count {
        rx.listener()
            .timed_wait(|_| {}, Duration::from_millis(100))
            .ok();
        while let Some(s) = rx.receive().unwrap() {
            let t = now_ns();
            let sent = u64::from_le_bytes(s.payload()[..8].try_into().unwrap());
            lat.push(t.saturating_sub(sent));
            drop(s);
            rx.ack(1).unwrap();
        }
    }
    lat
}

fn produce_socket(mut stream: UnixStream, size: usize, count: usize, depth: usize) {
    let mut buf = vec![0u8; size.max(8)];
    let mut in_flight = 0;
    let mut ack = [0u8; 1];
    for i in 0..count {
        if in_flight == depth {
            stream.read_exact(&mut ack).unwrap();
            in_flight -= 1;
        }
        for (k, b) in buf.iter_mut().enumerate() {
            *b = (i as u8).wrapping_add(k as u8);
        }
        buf[..8].copy_from_slice(&now_ns().to_le_bytes());
        stream.write_all(&buf).unwrap();
        in_flight += 1;
    }
    while in_flight > 0 {
        stream.read_exact(&mut ack).unwrap();
        in_flight -= 1;
    }
}

fn consume_socket(path: &str, size: usize, count: usize, _depth: usize) -> Vec<u64> {
    let mut stream = UnixStream::connect(path).unwrap();
    let mut buf = vec![0u8; size.max(8)];
    let mut lat = Vec::with_capacity(count);
    for _ in 0..count {
        stream.read_exact(&mut buf).unwrap();
        let t = now_ns();
        let sent = u64::from_le_bytes(buf[..8].try_into().unwrap());
        lat.push(t.saturating_sub(sent));
        stream.write_all(&[1]).unwrap();
    }
    lat
}
