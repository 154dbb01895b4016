//! The deployment's topology with real processes and a real network: the `zenohd` router
//! (with `deploy/zenoh/router.json5`, its access control and user/password
//! authentication) in one network namespace, two controller shards in two others and
//! the fleet simulator in a fourth, each joined to the router by a veth pair; every
//! service uses `deploy/zenoh/client.json5`. The test's own sessions (an observer and a
//! rogue) reach the router over one more veth from the test's namespace.
//!
//! It checks what a deployment promises: every vehicle is answered by exactly one
//! shard; the ACL (made from `deploy/zenoh/fleet.toml`) denies a rogue's commands, and a
//! vehicle with a credential of its own can neither put another vehicle's perception nor
//! hear another's commands; a killed controller's vehicles find their
//! commands expired within the command horizon (and go on to the commands' fallbacks, then
//! their own FAIL_SAFE) and a restarted controller takes them back; a restarted router
//! carries traffic again within 2 s.
//!
//! A second test puts faults from the kernel on one shard's link, in turn: random drops
//! by netfilter (`iptables -m statistic`) of 5 % and then 20 %; where python3 has the
//! netfilterqueue module, latency and jitter of 20 ± 10 ms each way from netfilter's
//! queue (`tests/python/delay_queue.py`); a `tbf` bandwidth cap below the commands'
//! traffic; the link down for 500 ms; and every packet dropped for 12 s, past Zenoh's
//! lease, so the transport is reopened. The fleet keeps crossing, and
//! every vehicle whose commands lapsed is commanded again within 5 s of each fault's
//! end, and no contact is made that an escape could have avoided from the
//! instant the pedestrian stepped off (the safety envelope's judgement).
//!
//! A third test removes a vehicle from the registry, makes the router's configuration
//! again with `crosswalk-controller acl` and restarts the router: the removed vehicle is
//! refused, the rest of the fleet is not.
//!
//! Every namespace uses a loss-based TCP congestion control (cubic, or reno where the
//! host allows no other), as `deploy/README.md` advises for the deployment's hosts.
//!
//! Needs root (network namespaces), `zenohd` 1.10.2 and iptables
//! (`deploy/local/install-test-tools.sh` installs both).
//! Where namespaces cannot be made it says so and passes without running.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use zenoh::sample::Sample;
use zenoh::{Config, Session, Wait};

use crosswalk_tests::workspace_bin;

const STALE_MS: u64 = 200;
/// How long each command holds on the vehicle (the controllers' `--command-horizon-ms`).
const HORIZON_MS: u64 = 200;
const RATE_HZ: f64 = 20.0;
const VEHICLES: usize = 8;
/// Zenoh's default lease (`transport/link/tx/lease`), which neither configuration sets.
const LEASE: Duration = Duration::from_secs(10);

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap_or_else(|| panic!("tests/ has no parent"))
        .to_path_buf()
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

fn run(args: &[&str]) -> Result<(), String> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| format!("{}: {e}", args[0]))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`{}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn ip(args: &[&str]) {
    let mut all = vec!["ip"];
    all.extend_from_slice(args);
    run(&all).unwrap_or_else(|e| panic!("{e}"));
}

/// The namespaces and links of one run; dropped, it kills what runs in them and deletes
/// them (a veth pair goes with its namespace).
struct Network {
    tag: String,
    namespaces: Vec<String>,
    /// `10.<octet>.<link>.0/24` per link.
    octet: u8,
    children: Vec<Child>,
}

/// The router's namespace, and the hosts that link to it.
const ROUTER: &str = "r";
const HOSTS: [(&str, u8); 3] = [("a", 1), ("b", 2), ("s", 3)];
const TEST_LINK: u8 = 4;
const SIM_LINK: u8 = 3;
const TLS_PORT: u16 = 7443;

/// The tests here run one after the other: each is a closed loop with timing bounds, and
/// two at once on a small machine would share its cores.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

impl Network {
    /// `None` where this process may not create network namespaces. `name` tells this
    /// process's networks apart: their namespaces, links and addresses.
    fn create(name: char) -> Option<Network> {
        let pid = std::process::id();
        let tag = format!("cw{}{name}", pid % 100_000);
        let probe = format!("{tag}probe");
        if let Err(err) = run(&["ip", "netns", "add", &probe]) {
            eprintln!(
                "SKIPPED netns_topology: cannot create network namespaces here ({err}); run as root with iproute2"
            );
            return None;
        }
        let _ = run(&["ip", "netns", "del", &probe]);
        let mut net = Network {
            tag: tag.clone(),
            namespaces: Vec::new(),
            octet: if name == 't' { 200 } else { 150 } + (pid % 50) as u8,
            children: Vec::new(),
        };
        let router = net.ns(ROUTER);
        ip(&["netns", "add", &router]);
        net.namespaces.push(router.clone());
        ip(&["-n", &router, "link", "set", "lo", "up"]);
        for (host, link) in HOSTS {
            let ns = net.ns(host);
            ip(&["netns", "add", &ns]);
            net.namespaces.push(ns.clone());
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            let (near, far) = (format!("{tag}r{host}"), format!("{tag}{host}r"));
            ip(&[
                "link", "add", &near, "netns", &router, "type", "veth", "peer", "name", &far,
                "netns", &ns,
            ]);
            net.address(Some(&router), &near, link, 1);
            net.address(Some(&ns), &far, link, 2);
        }
        // deploy/README.md's host setting: a loss-based congestion control, not BBR,
        // which takes the bandwidth cap below for a policer and goes on sending at the
        // capped rate for 48 round trips after it lifts. A namespace may only choose
        // from the host's allowed list, which always has reno.
        for ns in &net.namespaces {
            let set = |algorithm: &str| {
                let setting = format!("net.ipv4.tcp_congestion_control={algorithm}");
                run(&["ip", "netns", "exec", ns, "sysctl", "-q", "-w", &setting])
            };
            if set("cubic").is_err() {
                set("reno").unwrap_or_else(|e| panic!("{e}"));
            }
        }
        // The test's own link, from this namespace.
        let (near, far) = (format!("{tag}rt"), format!("{tag}tr"));
        ip(&[
            "link", "add", &near, "netns", &router, "type", "veth", "peer", "name", &far,
        ]);
        net.address(Some(&router), &near, TEST_LINK, 1);
        net.address(None, &far, TEST_LINK, 2);
        Some(net)
    }

    /// Waits up to `within` for child `index` to exit, and fails with its log unless it
    /// succeeded.
    fn await_success(&mut self, index: usize, log: &Path, within: Duration) {
        let deadline = Instant::now() + within;
        loop {
            match self.children[index].try_wait() {
                Ok(Some(status)) => {
                    let log = std::fs::read_to_string(log).unwrap_or_default();
                    assert!(status.success(), "the simulator failed ({status}):\n{log}");
                    return;
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(200))
                }
                other => panic!("the simulator did not finish: {other:?}"),
            }
        }
    }

    fn ns(&self, host: &str) -> String {
        format!("{}{host}", self.tag)
    }

    fn address(&self, ns: Option<&str>, device: &str, link: u8, host: u8) {
        let address = format!("10.{}.{link}.{host}/24", self.octet);
        let mut prefix = vec![];
        if let Some(ns) = ns {
            prefix = vec!["-n", ns];
        }
        let mut add = prefix.clone();
        add.extend(["addr", "add", &address, "dev", device]);
        ip(&add);
        let mut up = prefix;
        up.extend(["link", "set", device, "up"]);
        ip(&up);
    }

    fn router_ip(&self, link: u8) -> String {
        format!("10.{}.{link}.1", self.octet)
    }

    /// The router's TCP endpoint as seen over `link`.
    fn router_endpoint(&self, link: u8) -> String {
        format!("tcp/{}:7447", self.router_ip(link))
    }

    /// The router's TLS endpoint as seen over `link`.
    fn router_tls_endpoint(&self, link: u8) -> String {
        format!("tls/{}:{TLS_PORT}", self.router_ip(link))
    }

    /// Starts `program` in host `host`'s namespace, stdout and stderr both to `log`.
    fn spawn(&mut self, host: &str, program: &Path, args: &[String], log: &Path) -> usize {
        let out = std::fs::File::create(log).unwrap_or_else(|e| panic!("{}: {e}", log.display()));
        let err = out.try_clone().unwrap_or_else(|e| panic!("{e}"));
        self.spawn_to(host, program, args, out, err)
    }

    fn spawn_to(
        &mut self,
        host: &str,
        program: &Path,
        args: &[String],
        out: std::fs::File,
        err: std::fs::File,
    ) -> usize {
        let child = Command::new("ip")
            .args(["netns", "exec", &self.ns(host)])
            .arg(program)
            .args(args)
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .unwrap_or_else(|e| panic!("{}: {e}", program.display()));
        self.children.push(child);
        self.children.len() - 1
    }

    /// SIGKILL: `ip netns exec` execs the program, so the child is the program itself.
    fn kill(&mut self, index: usize) {
        let child = &mut self.children[index];
        let _ = child.kill();
        let _ = child.wait();
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
        for ns in &self.namespaces {
            let _ = run(&["ip", "netns", "del", ns]);
        }
    }
}

/// The test's own certificate authority and the router's certificate, made for this run
/// only (no key is ever committed), plus a second authority the router's certificate
/// does not chain to.
struct TestCertificates {
    ca: PathBuf,
    other_ca: PathBuf,
    router_certificate: PathBuf,
    router_key: PathBuf,
}

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl")
        .current_dir(dir)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("openssl (needed to make the test's TLS certificates): {e}"));
    assert!(
        out.status.success(),
        "openssl {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

const EC_KEY: [&str; 5] = [
    "-newkey",
    "ec",
    "-pkeyopt",
    "ec_paramgen_curve:prime256v1",
    "-nodes",
];

fn make_certificates(dir: &Path, router_ips: &[String]) -> TestCertificates {
    for (name, subject) in [
        ("ca", "/CN=crosswalk test CA"),
        ("other-ca", "/CN=someone else"),
    ] {
        let (key, cert) = (format!("{name}.key"), format!("{name}.pem"));
        let mut args = vec!["req", "-x509"];
        args.extend(EC_KEY);
        args.extend([
            "-keyout", &key, "-out", &cert, "-days", "1", "-subj", subject,
        ]);
        openssl(dir, &args);
    }
    let mut args = vec!["req"];
    args.extend(EC_KEY);
    args.extend([
        "-keyout",
        "router.key",
        "-out",
        "router.csr",
        "-subj",
        "/CN=zenoh-router",
    ]);
    openssl(dir, &args);
    let san: Vec<String> = router_ips.iter().map(|ip| format!("IP:{ip}")).collect();
    std::fs::write(
        dir.join("router.ext"),
        format!(
            "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth\nsubjectAltName={}\n",
            san.join(",")
        ),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    openssl(
        dir,
        &[
            "x509",
            "-req",
            "-in",
            "router.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            "router.pem",
            "-days",
            "1",
            "-extfile",
            "router.ext",
        ],
    );
    TestCertificates {
        ca: dir.join("ca.pem"),
        other_ca: dir.join("other-ca.pem"),
        router_certificate: dir.join("router.pem"),
        router_key: dir.join("router.key"),
    }
}

fn random_password() -> String {
    use std::io::Read;
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .unwrap_or_else(|e| panic!("/dev/urandom: {e}"));
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A session of the test's own, authenticated as `user`, connecting once (no retry);
/// over TLS, `root_ca` is the authority it trusts.
fn session_with(
    endpoint: &str,
    credentials: Option<(&str, &str)>,
    root_ca: Option<&Path>,
) -> zenoh::Result<Session> {
    let mut config = Config::default();
    let set = |config: &mut Config, key: &str, value: String| {
        config
            .insert_json5(key, &value)
            .unwrap_or_else(|e| panic!("{key}: {e}"))
    };
    set(&mut config, "mode", "\"client\"".into());
    set(
        &mut config,
        "connect/endpoints",
        format!("[\"{endpoint}\"]"),
    );
    set(&mut config, "scouting/multicast/enabled", "false".into());
    set(&mut config, "connect/timeout_ms", "3000".into());
    set(&mut config, "connect/exit_on_failure", "true".into());
    if let Some((user, password)) = credentials {
        set(
            &mut config,
            "transport/auth/usrpwd/user",
            format!("{user:?}"),
        );
        set(
            &mut config,
            "transport/auth/usrpwd/password",
            format!("{password:?}"),
        );
    }
    if let Some(root_ca) = root_ca {
        set(
            &mut config,
            "transport/link/tls/root_ca_certificate",
            format!("{:?}", root_ca.display().to_string()),
        );
    }
    zenoh::open(config).wait()
}

fn session(endpoint: &str, credentials: Option<(&str, &str)>) -> zenoh::Result<Session> {
    session_with(endpoint, credentials, None)
}

/// Retries opening a session until the router answers.
fn session_when_up(endpoint: &str, user: &str, password: &str) -> Session {
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match session(endpoint, Some((user, password))) {
            Ok(session) => return session,
            Err(err) if Instant::now() < deadline => {
                eprintln!("router not up yet: {err}");
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(err) => panic!("no session with the router at {endpoint}: {err}"),
        }
    }
}

fn controllers_alive(session: &Session) -> BTreeSet<String> {
    let mut alive = BTreeSet::new();
    if let Ok(replies) = session
        .liveliness()
        .get("crosswalk/v1/controller/*")
        .timeout(Duration::from_secs(1))
        .wait()
    {
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                alive.insert(
                    sample
                        .key_expr()
                        .as_str()
                        .rsplit('/')
                        .next()
                        .unwrap_or("")
                        .to_owned(),
                );
            }
        }
    }
    alive
}

fn await_controllers(session: &Session, wanted: &[&str], within: Duration) {
    let deadline = Instant::now() + within;
    loop {
        let alive = controllers_alive(session);
        if wanted.iter().all(|w| alive.contains(*w)) {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "controllers {wanted:?} not all alive within {within:?}: {alive:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Vehicle id → how many controllers answered its status query.
fn status_answers(session: &Session) -> BTreeMap<String, usize> {
    let mut answers = BTreeMap::new();
    let replies = session
        .get("crosswalk/v1/vehicle/*/status")
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap_or_else(|e| panic!("status query: {e}"));
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            let key = sample.key_expr().as_str();
            let id = key
                .strip_prefix("crosswalk/v1/vehicle/")
                .and_then(|rest| rest.strip_suffix("/status"))
                .unwrap_or_else(|| panic!("status reply on {key}"));
            *answers.entry(id.to_owned()).or_insert(0) += 1;
        }
    }
    answers
}

fn info_vehicles(session: &Session, instance: &str) -> u64 {
    let replies = session
        .get(format!("crosswalk/v1/controller/{instance}/info"))
        .timeout(Duration::from_secs(2))
        .wait()
        .unwrap_or_else(|e| panic!("info query: {e}"));
    let reply = replies
        .recv()
        .unwrap_or_else(|e| panic!("no info from {instance}: {e}"));
    let sample = reply
        .result()
        .unwrap_or_else(|e| panic!("info error from {instance}: {e:?}"));
    let info: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes())
        .unwrap_or_else(|e| panic!("info from {instance}: {e}"));
    info["vehicles"]
        .as_u64()
        .unwrap_or_else(|| panic!("info from {instance} without vehicles: {info}"))
}

/// Counts what arrives on `key` at a subscriber of the test's.
struct Counter {
    count: std::sync::Arc<std::sync::atomic::AtomicU64>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl Counter {
    fn new(session: &Session, key: &str) -> Counter {
        Counter::from_others(session, key, |_| true)
    }

    /// Counts the samples on `key` from other sessions whose key `counts`: a session's
    /// own puts, and what reaches it for one of its subscriptions, also meet its other
    /// subscriptions that match, without the router in between.
    fn from_others(
        session: &Session,
        key: &str,
        counts: impl Fn(&str) -> bool + Send + Sync + 'static,
    ) -> Counter {
        let count = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let seen = std::sync::Arc::clone(&count);
        let subscriber = session
            .declare_subscriber(key.to_owned())
            .allowed_origin(zenoh::sample::Locality::Remote)
            .callback(move |sample: Sample| {
                if counts(sample.key_expr().as_str()) {
                    seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                }
            })
            .wait()
            .unwrap_or_else(|e| panic!("subscriber {key}: {e}"));
        Counter {
            count,
            _subscriber: subscriber,
        }
    }

    fn get(&self) -> u64 {
        self.count.load(std::sync::atomic::Ordering::Relaxed)
    }
}

fn put_times(session: &Session, key: &str, times: usize) {
    for _ in 0..times {
        session
            .put(key, vec![0u8; 16])
            .wait()
            .unwrap_or_else(|e| panic!("put {key}: {e}"));
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// TLS, seen from the test's link: a client that trusts the test's authority gets in,
/// with its password; one that trusts another authority, or has no password, does not.
fn check_tls(endpoint: &str, certificates: &TestCertificates, passwords: &Passwords) {
    let deadline = Instant::now() + Duration::from_secs(20);
    let trusted = loop {
        match session_with(
            endpoint,
            Some(("monitor", &passwords["monitor"])),
            Some(&certificates.ca),
        ) {
            Ok(session) => break session,
            Err(err) if Instant::now() < deadline => {
                eprintln!("router's TLS listener not up yet: {err}");
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(err) => panic!("no TLS session with the router at {endpoint}: {err}"),
        }
    };
    let _ = trusted.close().wait();
    assert!(
        session_with(
            endpoint,
            Some(("monitor", &passwords["monitor"])),
            Some(&certificates.other_ca)
        )
        .is_err(),
        "a client that does not trust the router's authority connected over TLS"
    );
    assert!(
        session_with(endpoint, None, Some(&certificates.ca)).is_err(),
        "a TLS session without credentials was let in"
    );
}

/// Every identity of the deployment's fleet registry, with a password made for this run.
type Passwords = BTreeMap<String, String>;

/// The ACL, seen from the test's link: who may put what, and who may connect at all.
fn check_access_control(endpoint: &str, passwords: &Passwords) {
    assert!(
        session(endpoint, None).is_err(),
        "a session without credentials was let in"
    );
    assert!(
        session(endpoint, Some(("simulator", "not-the-password"))).is_err(),
        "a session with a wrong password was let in"
    );
    let login = |user: &str| session_when_up(endpoint, user, &passwords[user]);
    let observer = login("monitor");
    let rogue = login("simulator");
    let controller = login("controller");
    // A vehicle the simulator speaks for (its prefix `a-`), and two vehicles on their own.
    let probe = "crosswalk/v1/vehicle/a-acl-probe";
    let commands = Counter::new(&observer, &format!("{probe}/command"));
    let modes = Counter::new(&observer, &format!("{probe}/mode"));
    let perceptions = Counter::new(&observer, &format!("{probe}/perception"));
    let batch_commands = Counter::new(&observer, "crosswalk/v1/batch/a-acl-probe/command");
    let batch_perceptions = Counter::new(&observer, "crosswalk/v1/batch/a-acl-probe/perception");
    let (car_1, car_2) = (login("car-1"), login("car-2"));
    let car_2_perceptions = Counter::new(&observer, "crosswalk/v1/vehicle/car-2/perception");
    let car_1_commands = Counter::new(&car_1, "crosswalk/v1/vehicle/car-1/command");
    let car_2_commands = Counter::new(&car_2, "crosswalk/v1/vehicle/car-2/command");
    // An impostor with a credential of its own listens for another's commands, by name
    // and by wildcard: the router refuses both subscriptions.
    let not_car_1 = |key: &str| !key.starts_with("crosswalk/v1/vehicle/car-1/");
    let overheard = Counter::new(&car_1, "crosswalk/v1/vehicle/car-2/command");
    let overheard_all = Counter::from_others(&car_1, "crosswalk/v1/vehicle/*/command", not_car_1);
    let overheard_perceptions =
        Counter::from_others(&car_1, "crosswalk/v1/vehicle/*/perception", not_car_1);
    std::thread::sleep(Duration::from_millis(500));

    put_times(&rogue, &format!("{probe}/command"), 20);
    put_times(&rogue, &format!("{probe}/mode"), 20);
    // The same session may put what a vehicle puts: the path works, the ACL picks.
    put_times(&rogue, &format!("{probe}/perception"), 20);
    put_times(&controller, &format!("{probe}/command"), 20);
    // A controller may not pose as a vehicle.
    put_times(&controller, &format!("{probe}/perception"), 20);
    // The same for batches: a gateway's perceptions, a controller's answers.
    put_times(&rogue, "crosswalk/v1/batch/a-acl-probe/command", 20);
    put_times(&rogue, "crosswalk/v1/batch/a-acl-probe/perception", 20);
    put_times(&controller, "crosswalk/v1/batch/a-acl-probe/command", 20);
    put_times(&controller, "crosswalk/v1/batch/a-acl-probe/perception", 20);
    // car-1 poses as car-2, which a gateway may not either; car-2 speaks for itself.
    put_times(&car_1, "crosswalk/v1/vehicle/car-2/perception", 20);
    put_times(&rogue, "crosswalk/v1/vehicle/car-2/perception", 20);
    put_times(&car_2, "crosswalk/v1/vehicle/car-2/perception", 20);
    put_times(&controller, "crosswalk/v1/vehicle/car-1/command", 20);
    put_times(&controller, "crosswalk/v1/vehicle/car-2/command", 20);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(modes.get(), 0, "the ACL let a simulator put on .../mode");
    assert_eq!(
        commands.get(),
        20,
        "commands at the observer: the controller's 20 and none of the rogue's"
    );
    assert_eq!(
        perceptions.get(),
        20,
        "perceptions at the observer: the simulator's 20 and none of the controller's"
    );
    assert_eq!(
        batch_commands.get(),
        20,
        "command batches at the observer: the controller's 20 and none of the rogue's"
    );
    assert_eq!(
        batch_perceptions.get(),
        20,
        "perception batches at the observer: the simulator's 20 and none of the controller's"
    );
    assert_eq!(
        car_2_perceptions.get(),
        20,
        "car-2's perceptions at the observer: its own 20, none of car-1's or the simulator's"
    );
    assert_eq!(car_1_commands.get(), 20, "car-1 hears its own commands");
    assert_eq!(car_2_commands.get(), 20, "car-2 hears its own commands");
    assert_eq!(
        (
            overheard.get(),
            overheard_all.get(),
            overheard_perceptions.get()
        ),
        (0, 0, 0),
        "car-1 overheard car-2's commands, or the fleet's commands or perceptions"
    );
    for s in [observer, rogue, controller, car_1, car_2] {
        let _ = s.close().wait();
    }
}

#[derive(Debug)]
struct VehicleEvent {
    kind: String,
    vehicle_id: String,
    wall_ns: u64,
}

fn read_events(path: &Path) -> Vec<VehicleEvent> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .filter_map(|line| {
            let value: serde_json::Value =
                serde_json::from_str(line).unwrap_or_else(|e| panic!("event {line:?}: {e}"));
            Some(VehicleEvent {
                kind: value["event"].as_str()?.to_owned(),
                vehicle_id: value["vehicle_id"].as_str()?.to_owned(),
                wall_ns: value["wall_ns"].as_u64()?,
            })
        })
        .collect()
}

fn ms_after(t: u64, since: u64) -> f64 {
    (t as f64 - since as f64) / 1e6
}

/// A fresh directory for one test's files (kept when it fails, for the post-mortem).
fn scratch_dir(tag: char) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("crosswalk-netns-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}

/// The deployment's fleet registry, `deploy/zenoh/fleet.toml`.
fn fleet_registry() -> crosswalk_bus::acl::Registry {
    let path = repo_root().join(FLEET);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{FLEET}: {e}"));
    crosswalk_bus::acl::Registry::parse(&text).unwrap_or_else(|e| panic!("{FLEET}: {e}"))
}

const FLEET: &str = "deploy/zenoh/fleet.toml";

/// The router's password dictionary, without the identities in `revoked`.
fn write_dictionary(path: &Path, passwords: &Passwords, revoked: &[&str]) {
    let dictionary: String = passwords
        .iter()
        .filter(|(user, _)| !revoked.contains(&user.as_str()))
        .map(|(u, p)| format!("{u}:{p}\n"))
        .collect();
    std::fs::write(path, dictionary).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}

/// The deployment's router configuration with credentials made for this run only (no
/// password or key is ever committed): the users file, one password file per user, the
/// router's TLS certificate, and the router's arguments.
struct Deployment {
    passwords: Passwords,
    certificates: TestCertificates,
    router_args: Vec<String>,
    client_config: PathBuf,
}

impl Deployment {
    fn prepare(net: &Network, dir: &Path) -> Deployment {
        let root = repo_root();
        let router_config = root.join("deploy/zenoh/router.json5");
        // Fresh credentials for this run only, one for each identity of the registry the
        // router's configuration is made from.
        let passwords: Passwords = fleet_registry()
            .user_names()
            .map(|user| (user.to_owned(), random_password()))
            .collect();
        write_dictionary(&dir.join("users"), &passwords, &[]);
        for (user, password) in &passwords {
            std::fs::write(
                dir.join(format!("{user}.password")),
                format!("{password}\n"),
            )
            .unwrap_or_else(|e| panic!("{e}"));
        }
        let certificates =
            make_certificates(dir, &[net.router_ip(SIM_LINK), net.router_ip(TEST_LINK)]);
        let s = |text: &str| text.to_owned();
        let quoted = |path: &Path| format!("{:?}", path.display().to_string());
        let router_args = vec![
            s("-c"),
            router_config.display().to_string(),
            format!(
                "--cfg=transport/auth/usrpwd/dictionary_file:{}",
                quoted(&dir.join("users"))
            ),
            // The deployment's TCP listener, and TLS beside it with the test's certificate.
            format!("--cfg=listen/endpoints:[\"tcp/[::]:7447\",\"tls/[::]:{TLS_PORT}\"]"),
            format!(
                "--cfg=transport/link/tls/listen_certificate:{}",
                quoted(&certificates.router_certificate)
            ),
            format!(
                "--cfg=transport/link/tls/listen_private_key:{}",
                quoted(&certificates.router_key)
            ),
        ];
        Deployment {
            passwords,
            certificates,
            router_args,
            client_config: root.join("deploy/zenoh/client.json5"),
        }
    }

    /// `run` for `VEHICLES` vehicles split among the id prefixes `<shard>-`, for
    /// `duration_s`, with its events log at `events` and its JSON report on stdout.
    fn sim_args(
        &self,
        dir: &Path,
        endpoint: &str,
        shards: &[&str],
        duration_s: u32,
        events: &Path,
    ) -> Vec<String> {
        let s = |text: &str| text.to_owned();
        let mut args = vec![
            s("run"),
            s("--zenoh-config"),
            self.client_config.display().to_string(),
            s("--connect"),
            s(endpoint),
            s("--zenoh-user"),
            s("simulator"),
            s("--zenoh-password-file"),
            dir.join("simulator.password").display().to_string(),
            s("--vehicles"),
            VEHICLES.to_string(),
            s("--rate-hz"),
            RATE_HZ.to_string(),
            s("--duration"),
            duration_s.to_string(),
        ];
        for shard in shards {
            args.extend([s("--id-prefix"), format!("{shard}-")]);
        }
        args.extend([
            s("--command-timeout-ms"),
            STALE_MS.to_string(),
            s("--events"),
            events.display().to_string(),
            s("--json"),
        ]);
        args
    }

    /// `serve` for the shard serving the ids `<shard>-...`, joined to the router at
    /// `endpoint`.
    fn controller_args(&self, dir: &Path, endpoint: &str, shard: &str) -> Vec<String> {
        let s = |text: &str| text.to_owned();
        vec![
            s("serve"),
            s("--zenoh-config"),
            self.client_config.display().to_string(),
            s("--connect"),
            s(endpoint),
            s("--zenoh-user"),
            s("controller"),
            s("--zenoh-password-file"),
            dir.join("controller.password").display().to_string(),
            s("--vehicles"),
            format!("{shard}-$*"),
            s("--instance-id"),
            format!("shard-{shard}"),
            s("--stale-after-ms"),
            STALE_MS.to_string(),
            s("--command-horizon-ms"),
            HORIZON_MS.to_string(),
            s("--http"),
            s("127.0.0.1:8080"),
            s("--data-dir"),
            dir.join(format!("data-{shard}")).display().to_string(),
            s("--fleet-registry"),
            repo_root().join(FLEET).display().to_string(),
        ]
    }
}

#[test]
fn two_shards_behind_a_router_with_access_control_survive_kills_and_restarts() {
    let _alone = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let Some(mut net) = Network::create('t') else {
        return;
    };
    let zenohd = crosswalk_tests::zenohd();
    let controller_bin = workspace_bin("crosswalk-controller");
    let sim_bin = workspace_bin("crosswalk-fleet-sim");
    let dir = scratch_dir('t');

    let deployment = Deployment::prepare(&net, &dir);
    let passwords = &deployment.passwords;
    let certificates = &deployment.certificates;
    let router_args = deployment.router_args.clone();
    let start_router = |net: &mut Network, generation: u32| {
        net.spawn(
            ROUTER,
            &zenohd,
            &router_args,
            &dir.join(format!("router-{generation}.log")),
        )
    };
    let router = start_router(&mut net, 0);
    let test_endpoint = net.router_endpoint(TEST_LINK);
    check_access_control(&test_endpoint, passwords);
    check_tls(&net.router_tls_endpoint(TEST_LINK), certificates, passwords);
    let observer = session_when_up(&test_endpoint, "monitor", &passwords["monitor"]);

    let octet = net.octet;
    let net_endpoint = move |link: u8| format!("tcp/10.{octet}.{link}.1:7447");
    let a_args = deployment.controller_args(&dir, &net_endpoint(1), "a");
    let b_args = deployment.controller_args(&dir, &net_endpoint(2), "b");
    let controller_a = net.spawn(
        "a",
        &controller_bin,
        &a_args,
        &dir.join("controller-a-0.log"),
    );
    net.spawn("b", &controller_bin, &b_args, &dir.join("controller-b.log"));
    await_controllers(&observer, &["shard-a", "shard-b"], Duration::from_secs(20));

    // The simulator over TCP, as the deployment's client configuration has it. Over TLS
    // Zenoh's transmit thread can die of SIGILL, in rustls code, as the router goes
    // down: zenoh-link-tls reads and writes one rustls stream from two tasks at once
    // (eclipse-zenoh/zenoh#2557, open against 1.10). The TLS listener, its authority and
    // its passwords are checked above, with sessions that end cleanly.
    let events = dir.join("events.jsonl");
    let report = dir.join("report.json");
    let sim_args = deployment.sim_args(&dir, &net_endpoint(SIM_LINK), &["a", "b"], 20, &events);
    // The simulator's JSON report goes to stdout: a file of its own.
    let sim = {
        let out = std::fs::File::create(&report).unwrap_or_else(|e| panic!("{e}"));
        let err = std::fs::File::create(dir.join("sim.log")).unwrap_or_else(|e| panic!("{e}"));
        net.spawn_to("s", &sim_bin, &sim_args, out, err)
    };

    // Steady state: every vehicle answered by exactly one shard.
    let deadline = Instant::now() + Duration::from_secs(15);
    let answers = loop {
        std::thread::sleep(Duration::from_millis(500));
        let answers = status_answers(&observer);
        if answers.len() >= VEHICLES || Instant::now() > deadline {
            break answers;
        }
    };
    assert_eq!(
        answers.len(),
        VEHICLES,
        "vehicles with a status: {answers:?}"
    );
    assert!(
        answers.values().all(|&n| n == 1),
        "a vehicle answered by more than one shard: {answers:?}"
    );
    let per_shard = (
        info_vehicles(&observer, "shard-a"),
        info_vehicles(&observer, "shard-b"),
    );
    assert_eq!(
        per_shard,
        (VEHICLES as u64 / 2, VEHICLES as u64 / 2),
        "vehicles per shard (a, b)"
    );
    std::thread::sleep(Duration::from_secs(1));

    // Kill shard a; its vehicles fail safe on their own; restart it.
    let killed_a = wall_ns();
    net.kill(controller_a);
    std::thread::sleep(Duration::from_millis(1500));
    let restarted_a = wall_ns();
    net.spawn(
        "a",
        &controller_bin,
        &a_args,
        &dir.join("controller-a-1.log"),
    );
    await_controllers(&observer, &["shard-a"], Duration::from_secs(20));
    std::thread::sleep(Duration::from_secs(2));

    // Restart the router, after long enough down for every vehicle to fail safe, so
    // that every vehicle's return is timed.
    assert!(
        matches!(net.children[sim].try_wait(), Ok(None)),
        "the simulator ended before the router restart: lengthen its run"
    );
    let _ = observer.close().wait();
    let killed_router = wall_ns();
    net.kill(router);
    std::thread::sleep(Duration::from_millis(3 * STALE_MS));
    let restarted_router = wall_ns();
    start_router(&mut net, 1);

    // The simulator's run ends on its own.
    net.await_success(sim, &dir.join("sim.log"), Duration::from_secs(60));

    let events = read_events(&events);
    let ids: BTreeSet<&str> = answers.keys().map(String::as_str).collect();
    let shard_a: Vec<&str> = ids
        .iter()
        .copied()
        .filter(|id| id.starts_with("a-"))
        .collect();
    let shard_b: Vec<&str> = ids
        .iter()
        .copied()
        .filter(|id| id.starts_with("b-"))
        .collect();
    assert_eq!((shard_a.len(), shard_b.len()), (VEHICLES / 2, VEHICLES / 2));
    let first = |kind: &str, id: &str, after: u64| {
        events
            .iter()
            .filter(|e| e.kind == kind && e.vehicle_id == id && e.wall_ns > after)
            .map(|e| e.wall_ns)
            .min()
    };
    // "Within the command horizon": the horizon itself, one perception period for the
    // vehicle's next step to notice, and scheduling slack.
    let expired_bound_ms = HORIZON_MS as f64 + 1e3 / RATE_HZ + 150.0;
    let mut expired_after_ms = Vec::new();
    let mut taken_back_after_ms = Vec::new();
    let mut resumed_after_ms = Vec::new();
    for id in &shard_a {
        let entered = first("expired", id, killed_a)
            .unwrap_or_else(|| panic!("{id}'s commands never expired after shard a was killed"));
        let after = ms_after(entered, killed_a);
        expired_after_ms.push(after);
        assert!(
            after <= expired_bound_ms,
            "{id}'s commands expired {after:.0} ms after shard a was killed (bound {expired_bound_ms:.0} ms)"
        );
        let back = first("commanded", id, restarted_a)
            .unwrap_or_else(|| panic!("{id} was never commanded again after shard a restarted"));
        taken_back_after_ms.push(ms_after(back, restarted_a));
        assert!(
            back < killed_router,
            "{id} was taken back only after the router restart"
        );
    }
    for id in &shard_b {
        assert!(
            events.iter().all(|e| e.vehicle_id != *id
                || e.kind != "expired"
                || e.wall_ns < killed_a
                || e.wall_ns > killed_router),
            "{id}, of shard b, went without commands while only shard a was down"
        );
    }
    for id in &ids {
        assert!(
            first("expired", id, killed_router).is_some(),
            "{id}'s commands did not expire while the router was down"
        );
        let back = first("commanded", id, killed_router)
            .unwrap_or_else(|| panic!("{id} was never commanded again after the router restart"));
        let after = ms_after(back, restarted_router);
        resumed_after_ms.push(after);
        assert!(
            after <= 2000.0,
            "{id}: commands resumed {after:.0} ms after the router restarted (bound 2000 ms)"
        );
    }
    let span = |name: &str, values: &[f64]| {
        let max = values.iter().copied().fold(f64::MIN, f64::max);
        let min = values.iter().copied().fold(f64::MAX, f64::min);
        eprintln!("{name}: {min:.0} to {max:.0} ms");
    };
    span(
        "shard a killed -> its vehicles' commands expired",
        &expired_after_ms,
    );
    span(
        "shard a restarted -> its vehicles commanded again",
        &taken_back_after_ms,
    );
    span(
        "router restarted -> every vehicle commanded again",
        &resumed_after_ms,
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap_or_else(|e| panic!("{e}")))
            .unwrap_or_else(|e| panic!("the simulator's report: {e}"));
    assert_eq!(
        report["contacts_avoidable"], 0,
        "contacts an escape could have avoided, in the guarded profile: {report}"
    );
    assert!(
        report["command_expiries"].as_u64().unwrap_or(0) >= (VEHICLES / 2) as u64,
        "the report counts the shard-a vehicles' expired commands: {report}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_vehicle_removed_from_the_registry_is_refused_once_the_router_restarts() {
    let _alone = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let Some(mut net) = Network::create('v') else {
        return;
    };
    let zenohd = crosswalk_tests::zenohd();
    let controller_bin = workspace_bin("crosswalk-controller");
    let dir = scratch_dir('v');
    let deployment = Deployment::prepare(&net, &dir);
    let passwords = &deployment.passwords;
    let endpoint = net.router_endpoint(TEST_LINK);
    let router = net.spawn(
        ROUTER,
        &zenohd,
        &deployment.router_args,
        &dir.join("router-0.log"),
    );
    let car_2 = session_when_up(&endpoint, "car-2", &passwords["car-2"]);
    let _ = car_2.close().wait();

    // car-2 leaves the fleet: out of the registry, the router's configuration made again
    // from it by the controller's own command, its password out of the dictionary, the
    // router restarted.
    let fleet =
        std::fs::read_to_string(repo_root().join(FLEET)).unwrap_or_else(|e| panic!("{FLEET}: {e}"));
    let entry = "[[vehicle]]\nid = \"car-2\"\n";
    assert!(fleet.contains(entry), "{FLEET} has no car-2 entry");
    let revoked_fleet = dir.join("fleet.toml");
    std::fs::write(&revoked_fleet, fleet.replace(entry, "")).unwrap_or_else(|e| panic!("{e}"));
    let revoked_config = dir.join("router.json5");
    let made = Command::new(&controller_bin)
        .arg("acl")
        .arg("--fleet")
        .arg(&revoked_fleet)
        .arg("--out")
        .arg(&revoked_config)
        .status()
        .unwrap_or_else(|e| panic!("{}: {e}", controller_bin.display()));
    assert!(made.success(), "crosswalk-controller acl: {made}");
    write_dictionary(&dir.join("users"), passwords, &["car-2"]);
    net.kill(router);
    let mut router_args = deployment.router_args.clone();
    router_args[1] = revoked_config.display().to_string();
    net.spawn(ROUTER, &zenohd, &router_args, &dir.join("router-1.log"));

    let monitor = session_when_up(&endpoint, "monitor", &passwords["monitor"]);
    let car_1 = session_when_up(&endpoint, "car-1", &passwords["car-1"]);
    assert!(
        session(&endpoint, Some(("car-2", &passwords["car-2"]))).is_err(),
        "the router let in a vehicle removed from the registry"
    );
    // The rest of the fleet is as it was.
    let car_1_seen = Counter::new(&monitor, "crosswalk/v1/vehicle/car-1/perception");
    let car_2_seen = Counter::new(&monitor, "crosswalk/v1/vehicle/car-2/perception");
    std::thread::sleep(Duration::from_millis(500));
    put_times(&car_1, "crosswalk/v1/vehicle/car-1/perception", 20);
    put_times(&car_1, "crosswalk/v1/vehicle/car-2/perception", 20);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(
        (car_1_seen.get(), car_2_seen.get()),
        (20, 0),
        "car-1's own perceptions reach the fleet; none put as the revoked car-2"
    );
    for s in [monitor, car_1] {
        let _ = s.close().wait();
    }
    drop(net);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A fault on one link, run in its namespace; `undo` clears it.
struct Fault {
    name: &'static str,
    apply: Vec<Vec<String>>,
    undo: Vec<Vec<String>>,
    lasts: Duration,
}

impl Fault {
    /// How long the loop runs on after the fault before the next: three seconds, five
    /// after one that outlasts the lease, for the transport's reopening.
    fn settle(&self) -> Duration {
        Duration::from_secs(if self.lasts > LEASE { 5 } else { 3 })
    }
}

fn in_ns(ns: &str, command: &[&str]) -> Vec<String> {
    let mut all = vec!["ip".to_owned(), "netns".into(), "exec".into(), ns.into()];
    all.extend(command.iter().map(|part| (*part).to_owned()));
    all
}

fn run_all(commands: &[Vec<String>]) {
    for command in commands {
        let parts: Vec<&str> = command.iter().map(String::as_str).collect();
        run(&parts).unwrap_or_else(|e| panic!("{e}"));
    }
}

/// A netfilter rule on `device` both ways (`rule`: the match and the target), flushed
/// again when the fault ends.
fn netfilter(name: &'static str, ns: &str, device: &str, rule: &[&str], lasts: Duration) -> Fault {
    let both_ways = |chain: &str, direction: &str| {
        let mut command = vec!["iptables", "-A", chain, direction, device];
        command.extend_from_slice(rule);
        in_ns(ns, &command)
    };
    Fault {
        name,
        apply: vec![both_ways("INPUT", "-i"), both_ways("OUTPUT", "-o")],
        undo: vec![
            in_ns(ns, &["iptables", "-F", "INPUT"]),
            in_ns(ns, &["iptables", "-F", "OUTPUT"]),
        ],
        lasts,
    }
}

/// Random drops of `probability` both ways on `device`, by the kernel's netfilter.
fn loss(ns: &str, device: &str, probability: &str, lasts: Duration) -> Fault {
    let name = if probability == "0.05" {
        "loss 5 %"
    } else {
        "loss 20 %"
    };
    let rule = [
        "-m",
        "statistic",
        "--mode",
        "random",
        "--probability",
        probability,
        "-j",
        "DROP",
    ];
    netfilter(name, ns, device, &rule, lasts)
}

/// The netfilter queue that `tests/python/delay_queue.py` serves in the controller's
/// namespace.
const DELAY_QUEUE: u16 = 7;

/// Starts `tests/python/delay_queue.py` in host `a`'s namespace, holding each packet of
/// queue [`DELAY_QUEUE`] 20 ± 10 ms: latency and jitter from the kernel's own queue,
/// which the latency fault's rules send the controller's link through. `false` where
/// python3 has no netfilterqueue module: the test then runs without that fault.
fn delay_queue(net: &mut Network, dir: &Path) -> bool {
    let importable = Command::new("python3")
        .args(["-c", "import netfilterqueue"])
        .output()
        .is_ok_and(|out| out.status.success());
    if !importable {
        eprintln!(
            "SKIPPED the latency fault: python3 has no netfilterqueue module (deploy/local/install-test-tools.sh installs it)"
        );
        return false;
    }
    let script = repo_root().join("tests/python/delay_queue.py");
    let log = dir.join("delay.log");
    let args: Vec<String> = [
        script.display().to_string(),
        "--queue".into(),
        DELAY_QUEUE.to_string(),
        "--delay-ms".into(),
        "20".into(),
        "--jitter-ms".into(),
        "10".into(),
        "--seed".into(),
        "1".into(),
    ]
    .into();
    let index = net.spawn("a", Path::new("python3"), &args, &log);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !std::fs::read_to_string(&log)
        .unwrap_or_default()
        .contains("ready")
    {
        if let Ok(Some(status)) = net.children[index].try_wait() {
            panic!(
                "delay_queue.py exited ({status}):\n{}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        }
        assert!(
            Instant::now() < deadline,
            "delay_queue.py not ready within 10 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    true
}

#[test]
fn a_shard_behind_a_lossy_capped_and_cut_link_keeps_its_fleet_commanded() {
    let _alone = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    let Some(mut net) = Network::create('f') else {
        return;
    };
    if let Err(err) = run(&["iptables", "-V"]) {
        eprintln!(
            "SKIPPED the network-fault topology test: no iptables ({err}); deploy/local/install-test-tools.sh installs it"
        );
        return;
    }
    let zenohd = crosswalk_tests::zenohd();
    let controller_bin = workspace_bin("crosswalk-controller");
    let sim_bin = workspace_bin("crosswalk-fleet-sim");
    let dir = scratch_dir('f');
    let deployment = Deployment::prepare(&net, &dir);
    net.spawn(
        ROUTER,
        &zenohd,
        &deployment.router_args,
        &dir.join("router.log"),
    );
    let observer = session_when_up(
        &net.router_endpoint(TEST_LINK),
        "monitor",
        &deployment.passwords["monitor"],
    );
    let controller_args = deployment.controller_args(&dir, &net.router_endpoint(1), "a");
    net.spawn(
        "a",
        &controller_bin,
        &controller_args,
        &dir.join("controller.log"),
    );
    await_controllers(&observer, &["shard-a"], Duration::from_secs(20));
    let _ = observer.close().wait();

    let events = dir.join("events.jsonl");
    let report = dir.join("report.json");

    // The controller's end of its link to the router.
    let ns = net.ns("a");
    let device = format!("{}ar", net.tag);
    let (ns, device) = (ns.as_str(), device.as_str());
    // Below the commands' own traffic (VEHICLES at RATE_HZ, some 100 bytes each).
    let cap_bits_per_s = "48kbit";
    let mut faults = vec![
        loss(ns, device, "0.05", Duration::from_secs(4)),
        loss(ns, device, "0.2", Duration::from_secs(4)),
        Fault {
            name: "bandwidth cap",
            apply: vec![in_ns(
                ns,
                &[
                    "tc",
                    "qdisc",
                    "add",
                    "dev",
                    device,
                    "root",
                    "tbf",
                    "rate",
                    cap_bits_per_s,
                    "burst",
                    "2kb",
                    "latency",
                    "100ms",
                ],
            )],
            undo: vec![in_ns(ns, &["tc", "qdisc", "del", "dev", device, "root"])],
            lasts: Duration::from_secs(4),
        },
        Fault {
            name: "link down",
            apply: vec![vec![
                "ip".into(),
                "-n".into(),
                ns.into(),
                "link".into(),
                "set".into(),
                device.into(),
                "down".into(),
            ]],
            undo: vec![vec![
                "ip".into(),
                "-n".into(),
                ns.into(),
                "link".into(),
                "set".into(),
                device.into(),
                "up".into(),
            ]],
            lasts: Duration::from_millis(500),
        },
        // Longer than Zenoh's lease (10 s): a connection that delivers nothing, so the
        // controller's transport is closed and opened again once the link carries.
        netfilter(
            "black hole",
            ns,
            device,
            &["-j", "DROP"],
            Duration::from_secs(12),
        ),
    ];
    if delay_queue(&mut net, &dir) {
        let number = DELAY_QUEUE.to_string();
        let rule = ["-j", "NFQUEUE", "--queue-num", &number, "--queue-bypass"];
        let latency = "latency 20 ± 10 ms";
        // Before the cap, which then starts on a loop running a step late.
        faults.insert(
            2,
            netfilter(latency, ns, device, &rule, Duration::from_secs(4)),
        );
    }
    // The fleet joins, then each fault in turn with its settling time after it; the run
    // ends 4.5 s after the last.
    let join = Duration::from_secs(6);
    let schedule: Duration = faults.iter().map(|f| f.lasts + f.settle()).sum();
    let duration_s = (join + schedule + Duration::from_millis(4500))
        .as_secs_f64()
        .ceil() as u32;
    let sim_args = deployment.sim_args(
        &dir,
        &net.router_endpoint(SIM_LINK),
        &["a"],
        duration_s,
        &events,
    );
    let sim = {
        let out = std::fs::File::create(&report).unwrap_or_else(|e| panic!("{e}"));
        let err = std::fs::File::create(dir.join("sim.log")).unwrap_or_else(|e| panic!("{e}"));
        net.spawn_to("s", &sim_bin, &sim_args, out, err)
    };
    std::thread::sleep(join);
    let mut windows = Vec::new();
    for fault in &faults {
        let from = wall_ns();
        run_all(&fault.apply);
        std::thread::sleep(fault.lasts);
        run_all(&fault.undo);
        windows.push((fault.name, from, wall_ns()));
        std::thread::sleep(fault.settle());
    }
    net.await_success(sim, &dir.join("sim.log"), Duration::from_secs(60));

    let events = read_events(&events);
    let ids: BTreeSet<&str> = events
        .iter()
        .filter(|e| e.kind == "commanded" || e.kind == "expired")
        .map(|e| e.vehicle_id.as_str())
        .collect();
    for (name, from, to) in &windows {
        let expired = events
            .iter()
            .filter(|e| e.kind == "expired" && (*from..*to).contains(&e.wall_ns))
            .count();
        let mut slowest_ms: f64 = 0.0;
        // The closed loop runs on: every vehicle whose commands expired during the fault
        // is commanded again within 5 s of its end.
        for id in &ids {
            let lapsed = events.iter().any(|e| {
                e.vehicle_id == *id && e.kind == "expired" && (*from..*to).contains(&e.wall_ns)
            });
            if !lapsed {
                continue;
            }
            let back = events
                .iter()
                .filter(|e| e.vehicle_id == *id && e.kind == "commanded" && e.wall_ns > *from)
                .map(|e| e.wall_ns)
                .min()
                .unwrap_or_else(|| panic!("{id} was never commanded again after the {name}"));
            let after = ms_after(back, *to);
            slowest_ms = slowest_ms.max(after);
            // TCP backs its retransmissions off under loss; the bound leaves room for
            // a backed-off retransmission on a loaded machine.
            assert!(
                after <= 5000.0,
                "{id}: commanded again {after:.0} ms after the {name} ended (bound 5000 ms)"
            );
        }
        eprintln!(
            "{name}: {expired} commands expired during it; every vehicle commanded again within {slowest_ms:.0} ms of its end"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap_or_else(|e| panic!("{e}")))
            .unwrap_or_else(|e| panic!("the simulator's report: {e}"));
    eprintln!(
        "through the faults: {} crossings, {} collisions ({} avoidable, {} unavoidable), {} expiries, {} steps on a fallback, {} on the own brake, closest {} m",
        report["crossings"],
        report["collisions"],
        report["contacts_avoidable"],
        report["contacts_unavoidable"],
        report["command_expiries"],
        report["fallback_steps"],
        report["vehicle_fail_safe_steps"],
        report["min_distance_m"]
    );
    let contacts: Vec<String> = std::fs::read_to_string(dir.join("events.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter(|line| line.contains(r#""event":"contact""#))
        .map(str::to_owned)
        .collect();
    for contact in &contacts {
        eprintln!("contact: {contact}");
    }
    // A pedestrian who steps off with the bumper at the crosswalk's edge cannot be
    // missed whatever the vehicle does; any other contact is the loop's failure.
    assert_eq!(
        report["contacts_avoidable"].as_u64(),
        Some(0),
        "contacts an escape could have avoided from the pedestrian's step-off, through the faults:\n{}\n{report}",
        contacts.join("\n")
    );
    assert!(
        report["crossings"].as_u64().unwrap_or(0) >= VEHICLES as u64,
        "the fleet kept crossing: {report}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
