//! The `crosswalk-controller` command line as operators use it: the real binary, its
//! exit codes, stdout and stderr.

use std::collections::BTreeSet;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::Value;

fn controller<S: AsRef<OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_crosswalk-controller"))
        .args(args)
        .output()
        .expect("run crosswalk-controller")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

fn stdout_ok<S: AsRef<OsStr> + std::fmt::Debug>(args: &[S]) -> String {
    let out = controller(args);
    assert!(
        out.status.success(),
        "{args:?} exited with {:?}; stderr:\n{}",
        out.status.code(),
        text(&out.stderr)
    );
    text(&out.stdout)
}

fn json_ok<S: AsRef<OsStr> + std::fmt::Debug>(args: &[S]) -> Value {
    let stdout = stdout_ok(args);
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("{args:?}: stdout is not one JSON value ({e}):\n{stdout}"))
}

/// Asserts exit code 2, nothing on stdout, and stderr containing every one of `needles`.
fn assert_refused<S: AsRef<OsStr> + std::fmt::Debug>(args: &[S], needles: &[&str]) {
    let out = controller(args);
    let stderr = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{args:?} should exit 2; stderr:\n{stderr}"
    );
    assert!(
        out.stdout.is_empty(),
        "{args:?} printed on stdout:\n{}",
        text(&out.stdout)
    );
    for needle in needles {
        assert!(
            stderr.contains(needle),
            "{args:?}: stderr should mention {needle:?}:\n{stderr}"
        );
    }
}

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(label: &str) -> TempDir {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let path = std::env::temp_dir().join(format!(
            "crosswalk-controller-{label}-{}-{nanos}",
            std::process::id()
        ));
        std::fs::create_dir_all(&path).expect("create temp dir");
        TempDir(path)
    }

    fn write(&self, name: &str, contents: &str) -> PathBuf {
        let path = self.0.join(name);
        std::fs::write(&path, contents).expect("write temp file");
        path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn check_file(path: &Path) -> Output {
    controller(&[
        OsStr::new("params"),
        OsStr::new("--check"),
        path.as_os_str(),
    ])
}

/// The experimental table as `params` prints it: a valid parameter file.
fn experimental_params_text() -> String {
    stdout_ok(&["params", "--profile", "experimental"])
}

/// The experimental table with `comfort_accel_mps2` replaced by `value` (raw JSON text).
fn with_comfort_accel(value: &str) -> String {
    let valid = experimental_params_text();
    let field = "\"comfort_accel_mps2\": 2.0";
    assert!(valid.contains(field), "unexpected params layout:\n{valid}");
    valid.replace(field, &format!("\"comfort_accel_mps2\": {value}"))
}

// ---- rules --------------------------------------------------------------------------

#[test]
fn rules_json_lists_the_51_jurisdictions() {
    let rules = json_ok(&["rules", "--json"]);
    let rows = rules.as_array().expect("rules --json is an array");
    assert_eq!(rows.len(), 51);
    let codes: BTreeSet<&str> = rows
        .iter()
        .map(|r| r["state_code"].as_str().expect("state_code string"))
        .collect();
    assert_eq!(codes.len(), 51, "state codes are unique");
    assert!(codes.contains("DC") && codes.contains("CA") && codes.contains("WY"));
    for row in rows {
        assert!(row["state_name"].is_string(), "{row}");
        let obligation = &row["rule"]["obligation"];
        assert!(obligation == "stop" || obligation == "yield", "{row}");
        assert!(row["rule"]["zone"]["kind"].is_string(), "{row}");
        assert!(row["verified"].is_boolean(), "{row}");
    }
}

#[test]
fn rules_text_prints_one_line_per_jurisdiction() {
    let stdout = stdout_ok(&["rules"]);
    assert_eq!(stdout.lines().count(), 51, "{stdout}");
}

#[test]
fn rules_state_lowercase_gives_california_yield() {
    let rules = json_ok(&["rules", "--state", "ca", "--json"]);
    let rows = rules.as_array().expect("array");
    assert_eq!(rows.len(), 1, "{rules}");
    assert_eq!(rows[0]["state_code"], "CA");
    assert_eq!(rows[0]["state_name"], "California");
    assert_eq!(rows[0]["rule"]["obligation"], "yield");
    assert_eq!(rows[0]["verified"], true);
}

#[test]
fn rules_state_without_statute_is_flagged_unverified() {
    let rules = json_ok(&["rules", "--state", "ND", "--json"]);
    assert_eq!(rules[0]["state_code"], "ND");
    assert_eq!(rules[0]["verified"], false, "{rules}");
    // Unverified rows carry the conservative default: stop, full roadway.
    assert_eq!(rules[0]["rule"]["obligation"], "stop");
    assert_eq!(rules[0]["rule"]["zone"]["kind"], "full_roadway");

    let stdout = stdout_ok(&["rules", "--state", "ND"]);
    assert!(stdout.contains("UNVERIFIED"), "{stdout}");
}

#[test]
fn rules_unknown_state_is_refused() {
    assert_refused(&["rules", "--state", "ZZ"], &["ZZ"]);
}

#[test]
fn rules_malformed_state_code_is_refused() {
    assert_refused(&["rules", "--state", "C1"], &["C1", "two-letter"]);
}

// ---- params -------------------------------------------------------------------------

#[test]
fn params_experimental_profile_has_half_second_brake_delay() {
    let params = json_ok(&["params", "--profile", "experimental"]);
    assert_eq!(params["brake_delay_s"], 0.5, "{params}");
    assert_eq!(params["speed_limit_mps"], 7.0, "{params}");
}

#[test]
fn params_default_profile_is_simulation() {
    let params = json_ok(&["params"]);
    assert_eq!(params["brake_delay_s"], 0.0, "{params}");
    assert_eq!(params, json_ok(&["params", "--profile", "simulation"]));
}

#[test]
fn params_check_accepts_a_valid_file_and_echoes_it() {
    let dir = TempDir::new("params-valid");
    let valid = experimental_params_text();
    let path = dir.write("valid.json", &valid);
    let out = check_file(&path);
    assert_eq!(out.status.code(), Some(0), "{}", text(&out.stderr));
    let echoed: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    assert_eq!(echoed, serde_json::from_str::<Value>(&valid).unwrap());
}

#[test]
fn params_check_out_of_range_value_is_refused_naming_the_field() {
    let dir = TempDir::new("params-range");
    let path = dir.write("comfort50.json", &with_comfort_accel("50"));
    let out = check_file(&path);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(out.stdout.is_empty());
    let stderr = text(&out.stderr);
    assert!(stderr.contains("comfort_accel_mps2"), "{stderr}");
    assert!(stderr.contains("50"), "{stderr}");
}

#[test]
fn params_check_non_numeric_value_is_refused_naming_the_field() {
    // NaN is not JSON, 1e999 overflows f64, and null is what serde_json writes for NaN.
    let dir = TempDir::new("params-nan");
    for (name, value) in [("nan", "NaN"), ("huge", "1e999"), ("null", "null")] {
        let path = dir.write(&format!("{name}.json"), &with_comfort_accel(value));
        let out = check_file(&path);
        let stderr = text(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{value}: {stderr}");
        assert!(out.stdout.is_empty(), "{value}");
        assert!(stderr.contains("comfort_accel_mps2"), "{value}: {stderr}");
    }
}

#[test]
fn params_check_unknown_field_is_refused() {
    let dir = TempDir::new("params-unknown");
    let mut params: Value = serde_json::from_str(&experimental_params_text()).unwrap();
    params["brake_lag_s"] = Value::from(0.5);
    let path = dir.write("unknown.json", &params.to_string());
    let out = check_file(&path);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(out.stdout.is_empty());
    assert!(stderr.contains("brake_lag_s"), "{stderr}");
}

#[test]
fn params_check_missing_file_is_refused() {
    let dir = TempDir::new("params-missing");
    let path = dir.0.join("absent.json");
    let out = check_file(&path);
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));
    assert!(text(&out.stderr).contains("absent.json"));
}

#[test]
fn params_unknown_profile_is_refused() {
    assert_refused(&["params", "--profile", "bogus"], &["--profile", "bogus"]);
}

#[test]
fn unknown_subcommand_is_refused() {
    assert_refused(&["frobnicate"], &["frobnicate", "subcommand"]);
    assert_refused(
        &["serve", "--policy", "qmdp"],
        &["--policy", "qmdp", "hybrid or pomdp"],
    );
}

// ---- serve --------------------------------------------------------------------------

#[test]
fn serve_with_a_bad_flag_exits_2_and_names_it() {
    assert_refused(
        &["serve", "--stale-after-ms", "1", "--http", "off"],
        &["--stale-after-ms"],
    );
}

#[test]
fn serve_that_cannot_take_its_http_port_exits_1_and_says_which() {
    // The port is held here, so the service's bind fails after its flags were accepted:
    // a failure of the machine, not of the caller's input.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    let addr = taken.local_addr().expect("its address").to_string();
    let data = TempDir::new("serve-port-taken");
    let out = controller(&[
        OsStr::new("serve"),
        OsStr::new("--http"),
        OsStr::new(&addr),
        OsStr::new("--data-dir"),
        data.0.as_os_str(),
        OsStr::new("--listen"),
        OsStr::new("tcp/127.0.0.1:0"),
        OsStr::new("--no-multicast-scouting"),
    ]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    assert!(
        stderr.contains("HTTP API") && stderr.contains(&addr),
        "stderr should name the HTTP address:\n{stderr}"
    );
}

const FLEET: &str = r#"
[router]
listen = ["tcp/[::]:7447"]
users_file = "/run/secrets/zenoh-users"

[[controller]]
name = "controller"

[[vehicle]]
id = "car-1"
"#;

#[test]
fn acl_makes_the_routers_configuration_and_tells_a_stale_one() {
    let dir = TempDir::new("acl");
    let fleet = dir.write("fleet.toml", FLEET);
    let out = dir.0.join("router.json5");
    let printed = stdout_ok(&[OsStr::new("acl"), OsStr::new("--fleet"), fleet.as_os_str()]);
    let json: String = printed
        .lines()
        .filter(|line| !line.starts_with("//"))
        .collect();
    let config: Value = serde_json::from_str(&json).unwrap_or_else(|e| panic!("{e}: {printed}"));
    let users: Vec<&str> = config["access_control"]["subjects"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|s| s["usernames"].as_array().unwrap())
        .map(|u| u.as_str().unwrap())
        .collect();
    assert_eq!(users, ["controller", "car-1"]);
    stdout_ok(&[
        OsStr::new("acl"),
        OsStr::new("--fleet"),
        fleet.as_os_str(),
        OsStr::new("--out"),
        out.as_os_str(),
    ]);
    assert_eq!(std::fs::read_to_string(&out).unwrap(), printed);
    let check = |expected: i32| {
        let result = controller(&[
            OsStr::new("acl"),
            OsStr::new("--fleet"),
            fleet.as_os_str(),
            OsStr::new("--check"),
            out.as_os_str(),
        ]);
        assert_eq!(
            result.status.code(),
            Some(expected),
            "{}",
            text(&result.stderr)
        );
        text(&result.stderr)
    };
    check(0);
    // A vehicle added to the registry: the configuration made before it is stale.
    dir.write(
        "fleet.toml",
        &format!("{FLEET}\n[[vehicle]]\nid = \"car-2\"\n"),
    );
    let stderr = check(1);
    assert!(stderr.contains("make it again with --out"), "{stderr}");
}

#[test]
fn acl_refuses_a_registry_that_would_give_two_identities_one_name() {
    let dir = TempDir::new("acl-bad");
    let fleet = dir.write(
        "fleet.toml",
        &format!("{FLEET}\n[[vehicle]]\nid = \"car-1\"\n"),
    );
    assert_refused(
        &[OsStr::new("acl"), OsStr::new("--fleet"), fleet.as_os_str()],
        &["fleet.toml", "\"car-1\"", "taken by a vehicle"],
    );
    assert_refused(
        &[
            OsStr::new("acl"),
            OsStr::new("--fleet"),
            OsStr::new("/nonexistent/fleet.toml"),
        ],
        &["/nonexistent/fleet.toml"],
    );
}

/// The status of one HTTP request to `addr`, or `None` where nothing answered.
#[cfg(unix)]
fn http_status(addr: &str, path: &str, token: &str) -> Option<u16> {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).ok()?;
    stream
        .set_read_timeout(Some(std::time::Duration::from_secs(5)))
        .ok()?;
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {token}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut reply = String::new();
    stream.read_to_string(&mut reply).ok()?;
    reply.split_whitespace().nth(1)?.parse().ok()
}

/// A loopback address nothing listens on now.
#[cfg(unix)]
fn free_loopback_addr() -> String {
    let probe = std::net::TcpListener::bind("127.0.0.1:0").expect("a loopback port");
    probe.local_addr().expect("its address").to_string()
}

/// `serve` with its API on `addr`, its store under `dir`, quiet, on a bus of its own,
/// with `extra` flags.
#[cfg(unix)]
fn spawn_serve(dir: &TempDir, addr: &str, extra: &[&OsStr]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_crosswalk-controller"))
        .args(["serve", "--http", addr, "--listen", "tcp/127.0.0.1:0"])
        .arg("--no-multicast-scouting")
        .arg("--data-dir")
        .arg(dir.0.join("data"))
        .args(extra)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start crosswalk-controller serve")
}

#[cfg(unix)]
fn hangup(child: &std::process::Child) {
    let sent = Command::new("kill")
        .args(["-HUP", &child.id().to_string()])
        .status()
        .expect("kill -HUP");
    assert!(sent.success());
}

#[cfg(unix)]
#[test]
fn serve_reads_its_tokens_again_on_sighup() {
    use std::time::{Duration, Instant};
    let old = "old-0123456789abcdef";
    let new = "new-fedcba9876543210";
    let dir = TempDir::new("token-rotation");
    let tokens = dir.write("tokens", &format!("auditor:audit.read:{old}\n"));
    let addr = free_loopback_addr();
    let mut child = spawn_serve(
        &dir,
        &addr,
        &[OsStr::new("--api-tokens-file"), tokens.as_os_str()],
    );
    let until = |wanted: &[(&str, u16)], within: Duration| {
        let deadline = Instant::now() + within;
        loop {
            let now: Vec<Option<u16>> = wanted
                .iter()
                .map(|(token, _)| http_status(&addr, "/v1/audit", token))
                .collect();
            if wanted
                .iter()
                .zip(&now)
                .all(|((_, s), got)| *got == Some(*s))
            {
                return;
            }
            assert!(Instant::now() < deadline, "wanted {wanted:?}, got {now:?}");
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    until(&[(old, 200), (new, 403)], Duration::from_secs(30));
    // Rotated: the new token in, the old one out, at the next SIGHUP.
    dir.write("tokens", &format!("auditor:audit.read:{new}\n"));
    hangup(&child);
    until(&[(old, 403), (new, 200)], Duration::from_secs(10));
    // A file that cannot be used leaves the tokens in force as they were.
    dir.write("tokens", "auditor:audit.read:short\n");
    hangup(&child);
    std::thread::sleep(Duration::from_millis(500));
    until(&[(old, 403), (new, 200)], Duration::from_secs(1));
    let _ = child.kill();
    let _ = child.wait();
}

/// A CA and a server certificate it signs for `localhost` and 127.0.0.1, as PEM: (CA
/// certificate, server certificate, server key).
fn test_certificates(ca_name: &str) -> (String, String, String) {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, DnType, IsCa, KeyPair};
    let mut ca = CertificateParams::new(Vec::<String>::new()).expect("CA parameters");
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name.push(DnType::CommonName, ca_name);
    let ca = CertifiedIssuer::self_signed(ca, KeyPair::generate().expect("a CA key"))
        .expect("the CA certificate");
    let key = KeyPair::generate().expect("a server key");
    let server = CertificateParams::new(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])
        .expect("server parameters")
        .signed_by(&key, &ca)
        .expect("the server certificate");
    (ca.pem(), server.pem(), key.serialize_pem())
}

#[cfg(unix)]
#[test]
fn serve_speaks_tls_with_its_certificate_and_takes_a_renewed_one_on_sighup() {
    use std::time::{Duration, Instant};
    let dir = TempDir::new("api-tls");
    let (ca_1, cert_1, key_1) = test_certificates("crosswalk test CA 1");
    let (ca_2, cert_2, key_2) = test_certificates("crosswalk test CA 2");
    let ca_1 = dir.write("ca-1.pem", &ca_1);
    let ca_2 = dir.write("ca-2.pem", &ca_2);
    let cert = dir.write("server.pem", &cert_1);
    let key = dir.write("server.key", &key_1);
    let addr = free_loopback_addr();
    let mut child = spawn_serve(
        &dir,
        &addr,
        &[
            OsStr::new("--api-tls-cert"),
            cert.as_os_str(),
            OsStr::new("--api-tls-key"),
            key.as_os_str(),
        ],
    );
    let https = format!("https://{addr}/healthz");
    let probe = |url: &str, ca: &Path, server_name: Option<&str>| {
        let mut args: Vec<&OsStr> = vec![
            OsStr::new("healthcheck"),
            OsStr::new("--url"),
            OsStr::new(url),
            OsStr::new("--ca-file"),
            ca.as_os_str(),
        ];
        if let Some(name) = server_name {
            args.extend([OsStr::new("--server-name"), OsStr::new(name)]);
        }
        controller(&args).status.code()
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while probe(&https, &ca_1, None) != Some(0) {
        assert!(Instant::now() < deadline, "no TLS answer from {https}");
        std::thread::sleep(Duration::from_millis(100));
    }
    // The name checked is the URL's host, or the one given.
    assert_eq!(probe(&https, &ca_1, Some("localhost")), Some(0));
    assert_eq!(probe(&https, &ca_1, Some("controller.example")), Some(1));
    // A certificate from another CA is not trusted; plain HTTP gets no answer.
    assert_eq!(probe(&https, &ca_2, None), Some(1));
    assert_eq!(http_status(&addr, "/healthz", "none"), None);

    // Renewed: a SIGHUP puts the new certificate in force for new connections.
    dir.write("server.pem", &cert_2);
    dir.write("server.key", &key_2);
    hangup(&child);
    let deadline = Instant::now() + Duration::from_secs(10);
    while probe(&https, &ca_2, None) != Some(0) {
        assert!(
            Instant::now() < deadline,
            "the renewed certificate is not served"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(probe(&https, &ca_1, None), Some(1));
    // A key that does not belong to the certificate leaves the one in force.
    dir.write("server.key", &key_1);
    hangup(&child);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(probe(&https, &ca_2, None), Some(0));
    let _ = child.kill();
    let _ = child.wait();
}

#[test]
fn serve_refuses_tls_files_it_cannot_use_and_healthcheck_https_without_a_ca() {
    let dir = TempDir::new("api-tls-bad");
    let (ca, cert, key) = test_certificates("crosswalk test CA");
    let (_, _, other_key) = test_certificates("another CA");
    let cert = dir.write("server.pem", &cert);
    let key = dir.write("server.key", &key);
    let other_key = dir.write("other.key", &other_key);
    let not_pem = dir.write("garbage.pem", "not a certificate\n");
    let ca = dir.write("ca.pem", &ca);
    let data = dir.0.join("data");
    let serve = |cert: &Path, key: &Path| -> Vec<std::ffi::OsString> {
        vec![
            "serve".into(),
            "--http".into(),
            "127.0.0.1:0".into(),
            "--listen".into(),
            "tcp/127.0.0.1:0".into(),
            "--no-multicast-scouting".into(),
            "--data-dir".into(),
            data.clone().into(),
            "--api-tls-cert".into(),
            cert.into(),
            "--api-tls-key".into(),
            key.into(),
        ]
    };
    assert_refused(
        &serve(&not_pem, &key),
        &["garbage.pem", "no PEM certificate"],
    );
    assert_refused(&serve(&cert, &not_pem), &["garbage.pem"]);
    assert_refused(&serve(&cert, &other_key), &["TLS"]);
    // One without the other.
    assert_refused(
        &[
            OsStr::new("serve"),
            OsStr::new("--api-tls-cert"),
            cert.as_os_str(),
        ],
        &["--api-tls-key"],
    );
    assert_refused(
        &["healthcheck", "--url", "https://127.0.0.1:1/healthz"],
        &["--ca-file"],
    );
    assert_refused(
        &[
            OsStr::new("healthcheck"),
            OsStr::new("--url"),
            OsStr::new("http://127.0.0.1:1/healthz"),
            OsStr::new("--ca-file"),
            ca.as_os_str(),
        ],
        &["https"],
    );
}
