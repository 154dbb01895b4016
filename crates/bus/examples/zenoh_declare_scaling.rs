//! Zenoh alone, in Rust: what declaring one more publisher costs as a session holds more.
//!
//!     cargo run --release -p crosswalk-bus --example zenoh_declare_scaling -- [--keys N] [--nested] [--json]
//!
//! The Rust twin of `deploy/local/zenoh_declare_scaling.py`, and the reproduction that
//! `deploy/local/zenoh-patch.sh` builds against Zenoh as released and as patched
//! (`deploy/zenoh-patch/`). No crosswalk code: two peer sessions on 127.0.0.1 (multicast
//! scouting off), the second subscribing to `demo/vehicle/*/perception` as a controller
//! does; the first declares N publishers on `demo/vehicle/<id>/perception`, timing each
//! thousand, then the second answers a query once every declaration has reached it, so
//! the figure covers both sessions' routing tables. `--nested` puts the ids a hundred to
//! a level (`demo/vehicle/g<id / 100>/v<id>/perception`), the control.

mod common;

use std::time::{Duration, Instant};

use zenoh::Wait;

use common::{config, free_endpoint};

struct Args {
    keys: usize,
    nested: bool,
    json: bool,
}

fn args() -> Result<Args, String> {
    let mut parsed = Args {
        keys: 5000,
        nested: false,
        json: false,
    };
    let mut argv = std::env::args().skip(1);
    while let Some(arg) = argv.next() {
        match arg.as_str() {
            "--keys" => {
                let value = argv.next().ok_or("--keys needs a value")?;
                parsed.keys = value
                    .parse()
                    .map_err(|_| format!("--keys: not a count: {value}"))?;
            }
            "--nested" => parsed.nested = true,
            "--json" => parsed.json = true,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    if parsed.keys == 0 || parsed.keys % 1000 != 0 {
        return Err("--keys must be a positive multiple of 1000".into());
    }
    Ok(parsed)
}

fn main() {
    let args = match args() {
        Ok(args) => args,
        Err(message) => {
            eprintln!("zenoh_declare_scaling: {message}");
            std::process::exit(2);
        }
    };
    let endpoint = free_endpoint();
    let session = zenoh::open(config("listen", &endpoint))
        .wait()
        .expect("first session");
    let remote = zenoh::open(config("connect", &endpoint))
        .wait()
        .expect("second session");
    let pattern = if args.nested {
        "demo/vehicle/*/*/perception"
    } else {
        "demo/vehicle/*/perception"
    };
    let subscriber = remote
        .declare_subscriber(pattern)
        .callback(|_| ())
        .wait()
        .expect("subscriber");
    // The second session's queryable tells when every earlier declaration has reached it:
    // the link delivers in order, so its reply follows them.
    let _queryable = remote
        .declare_queryable("demo/done")
        .callback(|query| {
            let _ = query.reply("demo/done", "").wait();
        })
        .wait()
        .expect("queryable");
    std::thread::sleep(Duration::from_millis(500));

    let mut publishers = Vec::with_capacity(args.keys);
    let mut per_thousand_ms = Vec::new();
    let started = Instant::now();
    let mut last = started;
    for i in 0..args.keys {
        let key = if args.nested {
            format!("demo/vehicle/g{}/v{i}/perception", i / 100)
        } else {
            format!("demo/vehicle/v{i}/perception")
        };
        publishers.push(session.declare_publisher(key).wait().expect("publisher"));
        if (i + 1) % 1000 == 0 {
            let now = Instant::now();
            per_thousand_ms.push(1000.0 * (now - last).as_secs_f64());
            last = now;
        }
    }
    let declared_s = started.elapsed().as_secs_f64();
    let replies = session
        .get("demo/done")
        .timeout(Duration::from_secs(600))
        .wait()
        .expect("query");
    let answered = replies.recv().is_ok();
    let total_s = started.elapsed().as_secs_f64();

    if args.json {
        let report = serde_json::json!({
            "keys": args.keys,
            "nested": args.nested,
            "per_thousand_ms": per_thousand_ms.iter().map(|ms| (ms * 10.0).round() / 10.0).collect::<Vec<_>>(),
            "declared_s": (declared_s * 1000.0).round() / 1000.0,
            "total_s": (total_s * 1000.0).round() / 1000.0,
            "answered": answered,
        });
        println!("{report}");
    } else {
        for (k, ms) in per_thousand_ms.iter().enumerate() {
            println!(
                "publishers {:>6} to {:>6}: {ms:7.0} ms",
                1000 * k + 1,
                1000 * (k + 1)
            );
        }
        println!(
            "{} publishers declared in {declared_s:.2} s, reached the second session by {total_s:.2} s{}",
            args.keys,
            if answered { "" } else { " (its query was not answered)" }
        );
    }
    drop(publishers);
    drop(subscriber);
}
