//! Zenoh alone, in Rust: what carrying a fleet's traffic costs with no work done on it.
//!
//!     cargo run --release -p crosswalk-bus --example zenoh_echo_floor -- \
//!         [--vehicles N] [--layout own-keys|batch] [--rate-hz 50] [--duration-s 10]
//!         [--tick-us 250] [--json]
//!
//! The floor under `deploy/local/bench.sh`: the same traffic between two processes on
//! 127.0.0.1 (peer sessions, multicast scouting off), with an echo where the controller
//! would be. No crosswalk code and no decoding: the load process sends each vehicle's
//! payload (a perception's size, 96 bytes) at the rate, staggered over the period and
//! sent on the fleet simulator's tick (a quarter of a millisecond on own keys, a
//! millisecond through batch keys; `--tick-us` sets another); the echo process
//! returns every payload untouched. `own-keys`: each vehicle publishes on
//! `demo/vehicle/<id>/perception` and is answered on `demo/vehicle/<id>/command`, the
//! echo declaring each vehicle's keys and publisher when it first hears it, as the
//! controller does. `batch`: what falls due in a tick goes out in messages of up to 256
//! payloads on one key, each answered as one message.
//!
//! Reported: the round trip (p50, p99, max, all and once every vehicle has had its
//! first answer), answers missing (not back within the vehicle's period, as the bench
//! counts a command missing that has not arrived by the vehicle's next step), the join
//! (until every vehicle has had an answer), and each process's CPU per perception over
//! the run (user and system time of all its threads, from `/proc`), beside which the
//! services' figures can be read: what is left above this floor is theirs.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

use common::{config, free_endpoint};

/// A perception's size on the wire, about: the simulator's are 90 to 100 bytes.
const PAYLOAD_BYTES: usize = 96;
/// As the simulator: what falls due within a tick leaves together (`--tick-us`), a
/// quarter of a millisecond on each vehicle's own keys and a millisecond through batch
/// keys.
const SEND_TICK_US: u64 = 250;
const BATCH_SEND_TICK_US: u64 = 1000;
/// As the simulator: most perceptions in one batch message.
const BATCH_PERCEPTIONS: usize = 256;
/// Send times are kept in buckets this long, to count what was answered once joined.
const BUCKET_NS: u64 = 10_000_000;

#[derive(Clone, Copy, PartialEq)]
enum Layout {
    OwnKeys,
    Batch,
}

impl Layout {
    /// As `--layout` names it.
    fn as_str(self) -> &'static str {
        match self {
            Layout::OwnKeys => "own-keys",
            Layout::Batch => "batch",
        }
    }
}

struct Args {
    vehicles: usize,
    layout: Layout,
    rate_hz: f64,
    duration_s: f64,
    tick_us: u64,
    json: bool,
    /// `Some(endpoint)`: this process is the echo, connecting there.
    echo_of: Option<String>,
}

fn args() -> Result<Args, String> {
    let mut parsed = Args {
        vehicles: 1000,
        layout: Layout::OwnKeys,
        rate_hz: 50.0,
        duration_s: 10.0,
        tick_us: 0,
        json: false,
        echo_of: None,
    };
    let mut argv = std::env::args().skip(1);
    while let Some(arg) = argv.next() {
        let mut value = |name: &str| argv.next().ok_or(format!("{name} needs a value"));
        match arg.as_str() {
            "--vehicles" => {
                let v = value("--vehicles")?;
                parsed.vehicles = v.parse().map_err(|_| format!("--vehicles: {v}"))?;
            }
            "--layout" => {
                parsed.layout = match value("--layout")?.as_str() {
                    "own-keys" => Layout::OwnKeys,
                    "batch" => Layout::Batch,
                    other => {
                        return Err(format!("--layout: {other} is neither own-keys nor batch"))
                    }
                }
            }
            "--rate-hz" => {
                let v = value("--rate-hz")?;
                parsed.rate_hz = v.parse().map_err(|_| format!("--rate-hz: {v}"))?;
            }
            "--duration-s" => {
                let v = value("--duration-s")?;
                parsed.duration_s = v.parse().map_err(|_| format!("--duration-s: {v}"))?;
            }
            "--tick-us" => {
                let v = value("--tick-us")?;
                parsed.tick_us = v
                    .parse()
                    .ok()
                    .filter(|us| (10..=100_000).contains(us))
                    .ok_or(format!("--tick-us must be 10 to 100000, not {v}"))?;
            }
            "--json" => parsed.json = true,
            "--echo-of" => parsed.echo_of = Some(value("--echo-of")?),
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if parsed.vehicles == 0 || parsed.vehicles > 100_000 {
        return Err("--vehicles must be 1 to 100000".into());
    }
    if !(parsed.rate_hz > 0.0 && parsed.rate_hz <= 1000.0) {
        return Err("--rate-hz must be above 0 and at most 1000".into());
    }
    if !(parsed.duration_s >= 1.0 && parsed.duration_s <= 3600.0) {
        return Err("--duration-s must be 1 to 3600".into());
    }
    // 0: not given.
    if parsed.tick_us == 0 {
        parsed.tick_us = match parsed.layout {
            Layout::OwnKeys => SEND_TICK_US,
            Layout::Batch => BATCH_SEND_TICK_US,
        };
    }
    Ok(parsed)
}

/// User and system time of every thread of process `pid` (`self` for this one), s.
fn cpu_seconds(pid: &str) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let Some(end) = stat.rfind(')') else {
        return 0.0;
    };
    let fields: Vec<&str> = stat[end + 1..].split_whitespace().collect();
    // utime and stime, fields 14 and 15 of proc(5), counted after the name (field 2),
    // in USER_HZ ticks (100 on every Linux ABI).
    let ticks = |field: usize| {
        fields
            .get(field - 3)
            .and_then(|f| f.parse::<u64>().ok())
            .unwrap_or(0)
    };
    (ticks(14) + ticks(15)) as f64 / 100.0
}

/// The echo: every payload back, untouched, on the answering key.
fn echo(endpoint: &str, layout: Layout) {
    let session = zenoh::open(config("connect", endpoint))
        .wait()
        .expect("echo session");
    let session_in_callback = session.clone();
    let _subscriber = match layout {
        Layout::OwnKeys => {
            // Each vehicle's keys, declared when it is first heard, as the controller does.
            let declared: Mutex<std::collections::HashMap<String, (Publisher<'static>, _)>> =
                Mutex::new(std::collections::HashMap::new());
            session
                .declare_subscriber("demo/vehicle/*/perception")
                .callback(move |sample| {
                    let key = sample.key_expr().as_str();
                    let Some(id) = key
                        .strip_prefix("demo/vehicle/")
                        .and_then(|rest| rest.strip_suffix("/perception"))
                    else {
                        return;
                    };
                    let mut declared = declared.lock().unwrap_or_else(|p| p.into_inner());
                    if !declared.contains_key(id) {
                        let command = session_in_callback
                            .declare_keyexpr(format!("demo/vehicle/{id}/command"))
                            .wait()
                            .expect("command key");
                        let publisher = session_in_callback
                            .declare_publisher(command)
                            .priority(Priority::RealTime)
                            .congestion_control(CongestionControl::Drop)
                            .wait()
                            .expect("command publisher");
                        let perception = session_in_callback
                            .declare_keyexpr(format!("demo/vehicle/{id}/perception"))
                            .wait()
                            .expect("perception key");
                        declared.insert(id.to_owned(), (publisher, perception));
                    }
                    if let Some((publisher, _)) = declared.get(id) {
                        let _ = publisher.put(sample.payload().clone()).wait();
                    }
                })
                .wait()
                .expect("echo subscriber")
        }
        Layout::Batch => {
            let command = session
                .declare_keyexpr("demo/batch/command")
                .wait()
                .expect("batch command key");
            let publisher = session
                .declare_publisher(command)
                .priority(Priority::InteractiveHigh)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .expect("batch publisher");
            let perception = session
                .declare_keyexpr("demo/batch/perception")
                .wait()
                .expect("batch perception key");
            session
                .declare_subscriber(perception)
                .callback(move |sample| {
                    let _ = publisher.put(sample.payload().clone()).wait();
                })
                .wait()
                .expect("echo subscriber")
        }
    };
    // Ready: the load starts when it reads this line; it ends the echo by closing stdin.
    println!("ready");
    let _ = std::io::stdout().flush();
    let mut line = String::new();
    let _ = std::io::stdin().read_line(&mut line);
}

/// What the load's subscriber records: each answer's round trip, by when it was sent.
struct Answers {
    started: Instant,
    /// An answer later than this (the vehicle's period) counts as missing, as in the
    /// fleet simulator's bench: the vehicle stepped without it.
    in_time_ns: u64,
    round_trips_us: Mutex<Vec<(u64, u32)>>,
    answered_by_bucket: Vec<AtomicU64>,
    first_answer_ns: Vec<AtomicU64>,
}

impl Answers {
    /// Every payload begins with the vehicle's index (or, in a batch, the batch's first
    /// vehicle and its count) and its send time since `started`, ns.
    fn record(&self, vehicle: usize, sent_ns: u64, count: usize) {
        let now_ns = self.started.elapsed().as_nanos() as u64;
        let rtt_us = (now_ns.saturating_sub(sent_ns) / 1000).min(u32::MAX as u64) as u32;
        {
            let mut trips = self
                .round_trips_us
                .lock()
                .unwrap_or_else(|p| p.into_inner());
            for _ in 0..count {
                trips.push((sent_ns, rtt_us));
            }
        }
        if now_ns.saturating_sub(sent_ns) > self.in_time_ns {
            return;
        }
        if let Some(bucket) = self.answered_by_bucket.get((sent_ns / BUCKET_NS) as usize) {
            bucket.fetch_add(count as u64, Ordering::Relaxed);
        }
        for first in self.first_answer_ns.iter().skip(vehicle).take(count) {
            let _ = first.compare_exchange(0, now_ns.max(1), Ordering::Relaxed, Ordering::Relaxed);
        }
    }
}

fn header(payload: &[u8]) -> Option<(usize, u64, usize)> {
    let word = |at: usize| -> Option<u64> {
        Some(u64::from_le_bytes(
            payload.get(at..at + 8)?.try_into().ok()?,
        ))
    };
    Some((word(0)? as usize, word(8)?, word(16)? as usize))
}

fn payload(vehicle: usize, sent_ns: u64, count: usize) -> Vec<u8> {
    let mut bytes = vec![0u8; PAYLOAD_BYTES * count];
    bytes[0..8].copy_from_slice(&(vehicle as u64).to_le_bytes());
    bytes[8..16].copy_from_slice(&sent_ns.to_le_bytes());
    bytes[16..24].copy_from_slice(&(count as u64).to_le_bytes());
    bytes
}

fn quantile(sorted: &[u32], q: f64) -> Option<u32> {
    if sorted.is_empty() {
        return None;
    }
    let at = ((sorted.len() as f64 * q).ceil() as usize).clamp(1, sorted.len()) - 1;
    Some(sorted[at])
}

fn start_echo(endpoint: &str, args: &Args) -> Child {
    let exe = std::env::current_exe().expect("this example's path");
    let mut child = Command::new(exe)
        .args(["--echo-of", endpoint, "--layout", args.layout.as_str()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("the echo process");
    let mut ready = String::new();
    let stdout = child.stdout.take().expect("the echo's stdout");
    BufReader::new(stdout)
        .read_line(&mut ready)
        .expect("the echo's ready line");
    assert_eq!(ready.trim(), "ready", "the echo did not start");
    child
}

fn main() {
    let args = match args() {
        Ok(args) => args,
        Err(message) => {
            eprintln!("zenoh_echo_floor: {message}");
            std::process::exit(2);
        }
    };
    if let Some(endpoint) = &args.echo_of {
        echo(endpoint, args.layout);
        return;
    }
    let endpoint = free_endpoint();
    let session = zenoh::open(config("listen", &endpoint))
        .wait()
        .expect("load session");
    let mut echo_process = start_echo(&endpoint, &args);
    let echo_pid = echo_process.id().to_string();

    let duration_ns = (args.duration_s * 1e9) as u64;
    let started = Instant::now();
    let period_ns = (1e9 / args.rate_hz) as u64;
    let answers = Arc::new(Answers {
        started,
        in_time_ns: period_ns,
        round_trips_us: Mutex::new(Vec::with_capacity(
            (args.vehicles as f64 * args.rate_hz * args.duration_s) as usize + 1,
        )),
        answered_by_bucket: (0..=duration_ns / BUCKET_NS + 1)
            .map(|_| AtomicU64::new(0))
            .collect(),
        first_answer_ns: (0..args.vehicles).map(|_| AtomicU64::new(0)).collect(),
    });
    let in_callback = Arc::clone(&answers);
    let answer_key = match args.layout {
        Layout::OwnKeys => "demo/vehicle/*/command",
        Layout::Batch => "demo/batch/command",
    };
    let _subscriber = session
        .declare_subscriber(answer_key)
        .callback(move |sample| {
            if let Some((vehicle, sent_ns, count)) = header(&sample.payload().to_bytes()) {
                in_callback.record(vehicle, sent_ns, count);
            }
        })
        .wait()
        .expect("answer subscriber");
    // Each vehicle's keys, declared up front as the simulator does.
    let mut publishers = Vec::new();
    let mut keys = Vec::new();
    let declare = |key: String| session.declare_keyexpr(key).wait().expect("key");
    match args.layout {
        Layout::OwnKeys => {
            for i in 0..args.vehicles {
                let perception = declare(format!("demo/vehicle/v{i}/perception"));
                keys.push(declare(format!("demo/vehicle/v{i}/command")));
                publishers.push(
                    session
                        .declare_publisher(perception)
                        .priority(Priority::RealTime)
                        .congestion_control(CongestionControl::Drop)
                        .wait()
                        .expect("perception publisher"),
                );
            }
        }
        Layout::Batch => {
            keys.push(declare("demo/batch/command".into()));
            publishers.push(
                session
                    .declare_publisher(declare("demo/batch/perception".into()))
                    .priority(Priority::RealTime)
                    .congestion_control(CongestionControl::Drop)
                    .wait()
                    .expect("batch publisher"),
            );
        }
    }

    let offset_ns = |i: usize| period_ns * i as u64 / args.vehicles as u64;
    let mut sent_by_bucket = vec![0u64; answers.answered_by_bucket.len()];
    let mut sent = 0u64;
    let mut round = 0u64;
    let mut cursor = 0usize;
    let cpu_before = (cpu_seconds("self"), cpu_seconds(&echo_pid));
    // Sending starts now: send times are measured from `started`, so shift the schedule.
    let base_ns = started.elapsed().as_nanos() as u64;
    loop {
        let now_ns = started.elapsed().as_nanos() as u64;
        if now_ns >= base_ns + duration_ns {
            break;
        }
        let mut due = Vec::new();
        while base_ns + round * period_ns + offset_ns(cursor) <= now_ns {
            due.push(cursor);
            cursor += 1;
            if cursor == args.vehicles {
                cursor = 0;
                round += 1;
            }
        }
        let sent_ns = started.elapsed().as_nanos() as u64;
        match args.layout {
            Layout::OwnKeys => {
                for &vehicle in &due {
                    let _ = publishers[vehicle].put(payload(vehicle, sent_ns, 1)).wait();
                }
            }
            Layout::Batch => {
                // A batch names its first vehicle and its count; the due ones run on in
                // order, wrapping at the end of the fleet, so split at the wrap.
                for run in due.chunk_by(|a, b| b == &(a + 1)) {
                    for chunk in run.chunks(BATCH_PERCEPTIONS) {
                        let _ = publishers[0]
                            .put(payload(chunk[0], sent_ns, chunk.len()))
                            .wait();
                    }
                }
            }
        }
        sent += due.len() as u64;
        if let Some(bucket) = sent_by_bucket.get_mut((sent_ns / BUCKET_NS) as usize) {
            *bucket += due.len() as u64;
        }
        let next_ns = base_ns + round * period_ns + offset_ns(cursor);
        let after_ns = started.elapsed().as_nanos() as u64;
        let wake_ns = next_ns.max(now_ns + args.tick_us * 1000);
        if wake_ns > after_ns {
            std::thread::sleep(Duration::from_nanos(wake_ns - after_ns));
        }
    }
    let sending_s = (started.elapsed().as_nanos() as u64 - base_ns) as f64 / 1e9;
    let cpu_after = (cpu_seconds("self"), cpu_seconds(&echo_pid));
    // Answers still on their way: a second is past any round trip that counts.
    std::thread::sleep(Duration::from_secs(1));
    drop(echo_process.stdin.take());
    let _ = echo_process.wait();

    let firsts: Vec<u64> = answers
        .first_answer_ns
        .iter()
        .map(|f| f.load(Ordering::Relaxed))
        .collect();
    let joined_ns = if firsts.iter().all(|&f| f > 0) {
        firsts.iter().max().copied()
    } else {
        None
    };
    let trips = std::mem::take(
        &mut *answers
            .round_trips_us
            .lock()
            .unwrap_or_else(|p| p.into_inner()),
    );
    let received = trips.len() as u64;
    let mut all: Vec<u32> = trips.iter().map(|&(_, rtt)| rtt).collect();
    all.sort_unstable();
    // Once joined: perceptions sent after the bucket in which the last vehicle joined.
    let joined_bucket = joined_ns.map(|ns| (ns / BUCKET_NS + 1) as usize);
    let mut once_joined: Vec<u32> = trips
        .iter()
        .filter(|&&(sent_ns, _)| joined_bucket.is_some_and(|b| (sent_ns / BUCKET_NS) as usize >= b))
        .map(|&(_, rtt)| rtt)
        .collect();
    once_joined.sort_unstable();
    let missing_from = |first: usize| {
        (first..sent_by_bucket.len())
            .map(|i| {
                sent_by_bucket[i]
                    .saturating_sub(answers.answered_by_bucket[i].load(Ordering::Relaxed))
            })
            .sum::<u64>()
    };
    let missing = missing_from(0);
    let missing_once_joined = joined_bucket.map(missing_from);
    let per_perception_us = |seconds: f64| 1e6 * seconds / sent.max(1) as f64;
    let load_cpu_s = cpu_after.0 - cpu_before.0;
    let echo_cpu_s = cpu_after.1 - cpu_before.1;
    let layout = args.layout.as_str();
    let report = serde_json::json!({
        "vehicles": args.vehicles,
        "layout": layout,
        "rate_hz": args.rate_hz,
        "duration_s": args.duration_s,
        "tick_us": args.tick_us,
        "sent": sent,
        "received": received,
        "late": received.saturating_sub(sent.saturating_sub(missing)),
        "missing": missing,
        "missing_once_joined": missing_once_joined,
        "joined_after_s": joined_ns.map(|ns| ns.saturating_sub(base_ns) as f64 / 1e9),
        "round_trip_us": {
            "p50": quantile(&all, 0.5), "p99": quantile(&all, 0.99), "max": all.last(),
        },
        "round_trip_once_joined_us": {
            "p50": quantile(&once_joined, 0.5), "p99": quantile(&once_joined, 0.99),
        },
        "echo_cpu_us_per_perception": per_perception_us(echo_cpu_s),
        "load_cpu_us_per_perception": per_perception_us(load_cpu_s),
        "echo_cores": echo_cpu_s / sending_s,
        "load_cores": load_cpu_s / sending_s,
    });
    if args.json {
        println!("{report}");
    } else {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_default()
        );
    }
    drop(publishers);
    drop(keys);
}
