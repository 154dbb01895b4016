//! The operator's console in a real browser: Debian's Chromium, headless, driven over
//! WebDriver (chromedriver, through fantoccini) against a real controller with a live
//! fleet on a loopback Zenoh bus.
//!
//! The browser runs in a network namespace of its own whose only way out is a veth
//! link to the controller's HTTP port (netfilter refuses everything else), so the page,
//! the map, the live fleet and the API reference must load with nothing but the
//! controller to talk to: no CDN, no internet. Where this process may not create
//! network namespaces (not root) the browser runs on loopback instead and the test
//! says so.
//!
//! What an operator does, checked: the map shows the 51 jurisdictions coloured by
//! rule; an override made in the page is in the API and in the audit log; a wrong token,
//! a stale revision and an out-of-range field show their messages (the last beside the
//! field); the parameters show their ranges and units; the fleet view shows a
//! vehicle's mode change within a second of the perception that caused it; the audit
//! log pages; the API reference renders; and the page works behind a proxy that serves
//! the API under a path prefix.
//!
//! It takes a screenshot of each view into `target/console-screenshots/`, or into
//! `$CROSSWALK_SCREENSHOTS` (`CROSSWALK_SCREENSHOTS=docs/console cargo test -p
//! crosswalk-tests --test console_browser` makes the ones the README links to).
//!
//! Needs `chromium` and `chromedriver` (Debian's `chromium` and `chromium-driver`;
//! `deploy/local/install-test-tools.sh` installs them).

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};

use crosswalk_tests::{free_port, peer, perception, send, temp_dir, RunningController, TOKEN};

/// Generous for a loaded 2-core machine: each is a bound on something that takes well
/// under a second when the machine is idle.
const PATIENCE: Duration = Duration::from_secs(20);
/// The promise for the fleet view, measured in the page itself (the time the
/// page applied the change, against the time the perception was published).
const MODE_CHANGE_WITHIN: Duration = Duration::from_secs(1);
const WRONG_TOKEN: &str = "not-the-operator-token-0123456789";
const DRIVER_PORT: u16 = 9515;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

fn run(args: &[&str]) -> Result<String, String> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .map_err(|e| format!("{}: {e}", args[0]))?;
    if out.status.success() {
        Ok(String::from_utf8_lossy(&out.stdout).into_owned())
    } else {
        Err(format!(
            "`{}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

fn must(args: &[&str]) {
    run(args).unwrap_or_else(|e| panic!("{e}"));
}

fn wall_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1e3)
}

/// Where the browser runs: a namespace whose one link leads to the host's end of a
/// veth pair, or (without the right to make one) loopback.
struct Place {
    namespace: Option<String>,
    /// The address the browser reaches the controller at.
    host_ip: String,
    /// The address the test reaches chromedriver at.
    driver_ip: String,
}

impl Place {
    fn isolated(allowed_ports: &[u16]) -> Option<Place> {
        let pid = std::process::id();
        let ns = format!("cwcon{pid}");
        if let Err(err) = run(&["ip", "netns", "add", &ns]) {
            println!("no network namespace ({err}): the browser runs on loopback");
            return None;
        }
        let place = Place {
            namespace: Some(ns.clone()),
            host_ip: format!("10.251.{}.1", pid % 250),
            driver_ip: format!("10.251.{}.2", pid % 250),
        };
        let (near, far) = (format!("cwc{pid}h"), format!("cwc{pid}n"));
        must(&[
            "ip", "link", "add", &near, "type", "veth", "peer", "name", &far, "netns", &ns,
        ]);
        must(&[
            "ip",
            "addr",
            "add",
            &format!("{}/30", place.host_ip),
            "dev",
            &near,
        ]);
        must(&["ip", "link", "set", &near, "up"]);
        let inside = |args: &[&str]| {
            let mut all = vec!["ip", "netns", "exec", ns.as_str()];
            all.extend_from_slice(args);
            must(&all);
        };
        inside(&[
            "ip",
            "addr",
            "add",
            &format!("{}/30", place.driver_ip),
            "dev",
            &far,
        ]);
        inside(&["ip", "link", "set", &far, "up"]);
        inside(&["ip", "link", "set", "lo", "up"]);
        // Out of the namespace: only the controller's ports, and chromedriver's answers
        // to the test. No route leads anywhere else either.
        inside(&["iptables", "-P", "OUTPUT", "DROP"]);
        inside(&["iptables", "-A", "OUTPUT", "-o", "lo", "-j", "ACCEPT"]);
        let driver_port = DRIVER_PORT.to_string();
        inside(&[
            "iptables",
            "-A",
            "OUTPUT",
            "-p",
            "tcp",
            "--sport",
            &driver_port,
            "-j",
            "ACCEPT",
        ]);
        for port in allowed_ports {
            inside(&[
                "iptables",
                "-A",
                "OUTPUT",
                "-p",
                "tcp",
                "-d",
                &place.host_ip,
                "--dport",
                &port.to_string(),
                "-j",
                "ACCEPT",
            ]);
        }
        // Refused at once rather than dropped: a blocked fetch fails in milliseconds,
        // so the page shows its error and the test does not wait on TCP's retries.
        inside(&[
            "iptables",
            "-A",
            "OUTPUT",
            "-p",
            "tcp",
            "-j",
            "REJECT",
            "--reject-with",
            "tcp-reset",
        ]);
        inside(&["iptables", "-A", "OUTPUT", "-j", "REJECT"]);
        Some(place)
    }

    fn loopback() -> Place {
        Place {
            namespace: None,
            host_ip: "127.0.0.1".into(),
            driver_ip: "127.0.0.1".into(),
        }
    }

    fn chromedriver(&self, port: u16, log: &Path) -> Child {
        let mut command = match &self.namespace {
            Some(ns) => {
                let mut command = Command::new("ip");
                command.args(["netns", "exec", ns, "chromedriver"]);
                command
            }
            None => Command::new("chromedriver"),
        };
        command
            .arg(format!("--port={port}"))
            .arg(format!("--allowed-ips={}", self.host_ip))
            .arg("--allowed-origins=*")
            .arg(format!("--log-path={}", log.display()))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .process_group(0)
            .spawn()
            .unwrap_or_else(|e| {
                panic!("chromedriver does not start ({e}): install chromium and chromium-driver (deploy/local/install-test-tools.sh)")
            })
    }
}

impl Drop for Place {
    fn drop(&mut self) {
        if let Some(ns) = &self.namespace {
            // The veth pair goes with the namespace.
            let _ = run(&["ip", "netns", "del", ns]);
        }
    }
}

/// Kills chromedriver and the Chromium it started when the test ends, however it
/// ends: chromedriver leads a process group of its own, which its browsers join, and
/// a failed test never asks the browser to quit.
struct Reaper(Child);

impl Drop for Reaper {
    fn drop(&mut self) {
        let group = format!("-{}", self.0.id());
        let _ = Command::new("kill").args(["-KILL", "--", &group]).status();
        let _ = self.0.wait();
    }
}

async fn browser(driver: &str) -> Client {
    let mut capabilities = serde_json::Map::new();
    capabilities.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": "/usr/bin/chromium",
            "args": [
                "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--window-size=1440,1000", "--hide-scrollbars", "--force-device-scale-factor=1",
            ],
        }),
    );
    let started = Instant::now();
    loop {
        let connector = hyper_util::client::legacy::connect::HttpConnector::new();
        match ClientBuilder::new(connector)
            .capabilities(capabilities.clone())
            .connect(driver)
            .await
        {
            Ok(client) => return client,
            Err(err) if started.elapsed() < PATIENCE => {
                let _ = err;
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(err) => panic!("no WebDriver session at {driver}: {err}"),
        }
    }
}

/// Polls `script` (a function body returning a value) until it returns something
/// truthy; returns that value.
async fn until(client: &Client, what: &str, script: &str) -> Value {
    let started = Instant::now();
    let mut last = Value::Null;
    while started.elapsed() < PATIENCE {
        match client.execute(script, vec![]).await {
            Ok(value) if truthy(&value) => return value,
            Ok(value) => last = value,
            Err(err) => last = Value::String(err.to_string()),
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("{what}: not within {PATIENCE:?} (last: {last})");
}

fn truthy(value: &Value) -> bool {
    match value {
        Value::Null => false,
        Value::Bool(b) => *b,
        Value::String(s) => !s.is_empty(),
        Value::Number(n) => n.as_f64().is_some_and(|x| x != 0.0),
        Value::Array(a) => !a.is_empty(),
        Value::Object(_) => true,
    }
}

async fn goto(client: &Client, url: &str) {
    client
        .goto(url)
        .await
        .unwrap_or_else(|e| panic!("goto {url}: {e}"));
}

async fn text(client: &Client, selector: &str) -> String {
    client
        .find(Locator::Css(selector))
        .await
        .unwrap_or_else(|e| panic!("{selector}: {e}"))
        .text()
        .await
        .unwrap_or_else(|e| panic!("{selector}: {e}"))
}

async fn click(client: &Client, selector: &str) {
    client
        .find(Locator::Css(selector))
        .await
        .unwrap_or_else(|e| panic!("{selector}: {e}"))
        .click()
        .await
        .unwrap_or_else(|e| panic!("click {selector}: {e}"));
}

async fn type_into(client: &Client, selector: &str, value: &str) {
    let input = client
        .find(Locator::Css(selector))
        .await
        .unwrap_or_else(|e| panic!("{selector}: {e}"));
    input.clear().await.unwrap_or_else(|e| panic!("{e}"));
    input
        .send_keys(value)
        .await
        .unwrap_or_else(|e| panic!("type into {selector}: {e}"));
}

async fn choose(client: &Client, selector: &str, value: &str) {
    client
        .find(Locator::Css(selector))
        .await
        .unwrap_or_else(|e| panic!("{selector}: {e}"))
        .select_by_value(value)
        .await
        .unwrap_or_else(|e| panic!("select {value} in {selector}: {e}"));
}

async fn use_token(client: &Client, token: &str) {
    type_into(client, "#token-input", token).await;
    click(client, "#token-use").await;
}

/// The status line under the state panel once it says something other than `Saving…`.
async fn rule_status(client: &Client) -> String {
    until(
        client,
        "the rule's status",
        "const s = document.querySelector('#rule-status'); \
         return s && s.textContent && !s.textContent.endsWith('…') ? s.textContent : null;",
    )
    .await
    .as_str()
    .unwrap_or_default()
    .to_owned()
}

async fn screenshot(client: &Client, name: &str) {
    let dir = std::env::var_os("CROSSWALK_SCREENSHOTS")
        .map(PathBuf::from)
        .map(|dir| {
            if dir.is_relative() {
                repo().join(dir)
            } else {
                dir
            }
        })
        .unwrap_or_else(|| repo().join("target/console-screenshots"));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    // The whole page, not only the window: size the window to the document first.
    let height = client
        .execute(
            "return Math.ceil(document.documentElement.scrollHeight);",
            vec![],
        )
        .await
        .ok()
        .and_then(|h| h.as_u64())
        .unwrap_or(1000)
        .clamp(600, 2400) as u32;
    let _ = client.set_window_size(1440, height).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let png = client
        .screenshot()
        .await
        .unwrap_or_else(|e| panic!("screenshot {name}: {e}"));
    let path = dir.join(format!("{name}.png"));
    std::fs::write(&path, png).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let _ = client.set_window_size(1440, 1000).await;
}

async fn get_json(url: &str, token: Option<&str>) -> Value {
    let mut request = reqwest::Client::new().get(url);
    if let Some(token) = token {
        request = request.bearer_auth(token);
    }
    request
        .send()
        .await
        .unwrap_or_else(|e| panic!("GET {url}: {e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("GET {url}: {e}"))
}

/// A reverse proxy that serves the controller's API under `/ops/`, as an operator's
/// ingress would: the console must find its files and the API relative to where it is.
async fn prefix_proxy(listener: tokio::net::TcpListener, upstream: String) {
    use axum::body::Body;
    use axum::extract::{Request, State};
    use axum::response::Response;

    async fn forward(State(upstream): State<String>, request: Request) -> Response {
        let path = request
            .uri()
            .path_and_query()
            .map_or("/", |p| p.as_str())
            .to_owned();
        let Some(rest) = path.strip_prefix("/ops") else {
            return Response::builder()
                .status(404)
                .body(Body::from("outside the prefix"))
                .unwrap_or_default();
        };
        let rest = if rest.is_empty() { "/" } else { rest };
        let method = request.method().clone();
        let mut outgoing = reqwest::Client::new().request(method, format!("{upstream}{rest}"));
        for (name, value) in request.headers() {
            if name != axum::http::header::HOST {
                outgoing = outgoing.header(name, value);
            }
        }
        let body = axum::body::to_bytes(request.into_body(), 1 << 20)
            .await
            .unwrap_or_default();
        let reply = match outgoing.body(body).send().await {
            Ok(reply) => reply,
            Err(err) => {
                return Response::builder()
                    .status(502)
                    .body(Body::from(err.to_string()))
                    .unwrap_or_default()
            }
        };
        let mut response = Response::builder().status(reply.status().as_u16());
        for (name, value) in reply.headers() {
            response = response.header(name, value);
        }
        response
            .body(Body::from_stream(reply.bytes_stream()))
            .unwrap_or_default()
    }

    let app = axum::Router::new().fallback(forward).with_state(upstream);
    let _ = axum::serve(listener, app).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_operator_uses_the_console_in_a_browser_cut_off_from_all_but_the_controller() {
    assert!(
        Command::new("chromium").arg("--version").output().is_ok(),
        "chromium is not installed (deploy/local/install-test-tools.sh installs it)"
    );
    let http_port = free_port();
    let proxy_port = free_port();
    let place = Place::isolated(&[http_port, proxy_port]).unwrap_or_else(Place::loopback);
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let controller = RunningController::start_serving(
        &endpoint,
        &temp_dir("console-controller"),
        &["--instance-id", "console"],
        &format!("{}:{http_port}", place.host_ip),
    )
    .await;
    let base = format!("http://{}:{http_port}", place.host_ip);
    let proxy_listener = tokio::net::TcpListener::bind((place.host_ip.as_str(), proxy_port))
        .await
        .unwrap_or_else(|e| panic!("proxy bind: {e}"));
    let proxy = tokio::spawn(prefix_proxy(proxy_listener, base.clone()));

    // The live fleet: three vehicles at 20 Hz; `console-1` meets a pedestrian when told.
    let session = peer(&[endpoint.as_str()]).await;
    let (pedestrian_tx, pedestrian_rx) = tokio::sync::watch::channel(None::<f64>);
    let fleet = tokio::spawn(async move {
        for sequence in 1.. {
            for vehicle in ["console-1", "console-2", "console-3"] {
                let crossing = vehicle == "console-1" && pedestrian_rx.borrow().is_some();
                let pedestrians: &[(f64, f64)] = if crossing { &[(-1.0, 1.2)] } else { &[] };
                send(
                    &session,
                    &perception(vehicle, sequence, 20.0, 4.5, pedestrians),
                )
                .await;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });

    let logs = temp_dir("console-browser");
    std::fs::create_dir_all(&logs).unwrap_or_else(|e| panic!("{e}"));
    let driver_log = logs.join("chromedriver.log");
    let _driver = Reaper(place.chromedriver(DRIVER_PORT, &driver_log));
    let client = browser(&format!("http://{}:{DRIVER_PORT}", place.driver_ip)).await;

    // The rules: the map's 51 jurisdictions, each coloured by its rule.
    goto(&client, &format!("{base}/console#rules")).await;
    let painted = until(
        &client,
        "the map painted",
        "const codes = new Set([...document.querySelectorAll('#map .state[data-state]')] \
           .filter(n => [...n.classList].some(c => c.startsWith('c-'))) \
           .map(n => n.getAttribute('data-state'))); \
         return codes.size >= 51 ? codes.size : null;",
    )
    .await;
    assert_eq!(painted, json!(51), "the map shows every jurisdiction");
    let table_rows = client
        .execute(
            "return document.querySelectorAll('#rules-table tbody tr').length;",
            vec![],
        )
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(table_rows, json!(51));
    // The legend counts add up to the table.
    let legend_total = client
        .execute(
            "return [...document.querySelectorAll('#legend li[data-legend]')] \
               .map(li => Number(li.textContent.match(/\\((\\d+)\\)/)[1])).reduce((a, b) => a + b, 0);",
            vec![],
        )
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(legend_total, json!(51));

    // A state's panel: its shipped row with the statute, chosen on the map.
    click(&client, "#map path.state[data-state='CA']").await;
    until(
        &client,
        "California's panel",
        "const h = document.querySelector('#state-panel h2'); return h && h.textContent.includes('California');",
    )
    .await;
    let shipped = get_json(&format!("{base}/v1/rules/CA"), None).await;
    let statute = shipped["shipped"]["statute"]
        .as_str()
        .unwrap_or_default()
        .to_owned();
    assert!(!statute.is_empty(), "{shipped}");
    assert!(text(&client, "#state-panel").await.contains(&statute));
    screenshot(&client, "rules").await;

    // Writing without a token asks for one; a wrong token is refused with the API's word.
    click(&client, "#rule-save").await;
    until(
        &client,
        "the token asked for",
        "const b = document.querySelector('#banner'); return !b.hidden && b.textContent.includes('needs a token');",
    )
    .await;
    use_token(&client, WRONG_TOKEN).await;
    click(&client, "#map path.state[data-state='CA']").await;
    choose(&client, "#rule-zone-kind", "lanes").await;
    type_into(&client, "#rule-adjacent", "1").await;
    click(&client, "#rule-save").await;
    let refused = rule_status(&client).await;
    assert!(refused.contains("The token was refused"), "{refused}");
    assert_eq!(
        get_json(&format!("{base}/v1/rules/CA"), None).await["overridden"],
        json!(false),
        "a refused write changed nothing"
    );

    // An out-of-range field: the API's refusal beside the field.
    use_token(&client, TOKEN).await;
    click(&client, "#map path.state[data-state='CA']").await;
    choose(&client, "#rule-zone-kind", "half_roadway").await;
    type_into(&client, "#rule-extra-margin", "99").await;
    click(&client, "#rule-save").await;
    let beside = until(
        &client,
        "the field's error",
        "const e = document.querySelector('[data-error-for=\"zone.extra_margin_m\"]'); return e && e.textContent;",
    )
    .await;
    assert!(
        beside
            .as_str()
            .unwrap_or_default()
            .contains("extra_margin_m"),
        "{beside}"
    );
    screenshot(&client, "rules-invalid-field").await;

    // The override made in the page is in the API and the audit log.
    choose(&client, "#rule-zone-kind", "lanes").await;
    type_into(&client, "#rule-adjacent", "1").await;
    click(&client, "#rule-save").await;
    let saved = rule_status(&client).await;
    assert!(saved.starts_with("Saved"), "{saved}");
    let rule = get_json(&format!("{base}/v1/rules/CA"), None).await;
    assert_eq!(rule["overridden"], json!(true), "{rule}");
    assert_eq!(
        rule["rule"]["zone"],
        json!({"kind": "lanes", "adjacent": 1}),
        "{rule}"
    );
    let audit = get_json(&format!("{base}/v1/audit?limit=1"), Some(TOKEN)).await;
    let newest = &audit["entries"][0];
    assert_eq!(newest["action"], json!("put_rule"), "{audit}");
    assert_eq!(newest["target"], json!("rules/CA"), "{audit}");
    assert_eq!(newest["after"], rule["rule"], "{audit}");
    until(
        &client,
        "the map shows the override",
        "return document.querySelector(\"#map path.state[data-state='CA']\").classList.contains('overridden');",
    )
    .await;

    // A stale revision: someone else writes California while the page shows revision N.
    let other = reqwest::Client::new()
        .put(format!("{base}/v1/rules/CA"))
        .bearer_auth(TOKEN)
        .json(&json!({"obligation": "stop", "zone": {"kind": "full_roadway"}}))
        .send()
        .await
        .unwrap_or_else(|e| panic!("PUT: {e}"));
    assert!(other.status().is_success(), "{}", other.status());
    choose(&client, "#rule-obligation", "yield").await;
    click(&client, "#rule-save").await;
    let stale = rule_status(&client).await;
    assert!(stale.contains("Someone else changed this"), "{stale}");
    // The page now shows what is in force, and the write it refused did not happen.
    let in_force = text(&client, "#rule-in-force").await;
    assert!(in_force.starts_with("Stop, whole crosswalk"), "{in_force}");
    assert_eq!(
        get_json(&format!("{base}/v1/rules/CA"), None).await["rule"]["obligation"],
        json!("stop")
    );
    screenshot(&client, "rules-stale-revision").await;

    // Restoring the shipped row from the page.
    click(&client, "#rule-restore").await;
    let restored = rule_status(&client).await;
    assert!(restored.starts_with("Restored"), "{restored}");
    assert_eq!(
        get_json(&format!("{base}/v1/rules/CA"), None).await["overridden"],
        json!(false)
    );

    // The parameters, with their ranges and units from the document.
    goto(&client, &format!("{base}/console#params")).await;
    let range = until(
        &client,
        "the parameters' form",
        "const f = document.querySelector('[data-field=\"speed_limit_mps\"] .range'); return f && f.textContent;",
    )
    .await;
    assert!(
        range.as_str().unwrap_or_default().contains("(0, 40]"),
        "{range}"
    );
    assert!(
        range.as_str().unwrap_or_default().contains("m/s"),
        "{range}"
    );
    // A bound between fields, refused by the controller and shown beside the field.
    type_into(&client, "#param-comfort_accel_mps2", "12").await;
    click(&client, "#params-save").await;
    let beside = until(
        &client,
        "the parameter's error",
        "const e = document.querySelector('[data-error-for=\"comfort_accel_mps2\"]'); return e && e.textContent;",
    )
    .await;
    assert!(
        beside
            .as_str()
            .unwrap_or_default()
            .contains("max_accel_mps2"),
        "{beside}"
    );
    screenshot(&client, "params").await;
    type_into(&client, "#param-comfort_accel_mps2", "1.5").await;
    click(&client, "#params-save").await;
    let saved = until(
        &client,
        "the parameters saved",
        "const s = document.querySelector('#params-status'); return s.classList.contains('ok') && s.textContent;",
    )
    .await;
    assert!(
        saved.as_str().unwrap_or_default().starts_with("Saved"),
        "{saved}"
    );
    assert_eq!(
        get_json(&format!("{base}/v1/params"), None).await["comfort_accel_mps2"],
        json!(1.5)
    );

    // The fleet, live: a vehicle's mode change shows within a second.
    goto(&client, &format!("{base}/console#fleet")).await;
    until(
        &client,
        "the fleet listed, driving",
        "return document.querySelectorAll('#fleet-table tr[data-mode=\"driving\"]').length === 3;",
    )
    .await;
    let published_ms = wall_ms();
    pedestrian_tx.send_replace(Some(published_ms));
    let seen = until(
        &client,
        "console-1's mode change",
        "const r = document.querySelector('#fleet-table tr[data-vehicle=\"console-1\"]'); \
         return r && r.dataset.mode !== 'driving' ? [r.dataset.mode, Number(r.dataset.modeSince)] : null;",
    )
    .await;
    let mode = seen[0].as_str().unwrap_or_default().to_owned();
    let shown_after_ms = seen[1].as_f64().unwrap_or(f64::INFINITY) - published_ms;
    println!("console-1 went {mode}; the page showed it {shown_after_ms:.0} ms after the first perception that caused it");
    assert!(
        shown_after_ms < MODE_CHANGE_WITHIN.as_secs_f64() * 1e3,
        "the page showed the mode change {shown_after_ms:.0} ms after the perception"
    );
    let reason = text(&client, "#fleet-table tr[data-vehicle='console-1']").await;
    assert!(
        reason.contains("m/s"),
        "the reason's numbers are shown: {reason}"
    );
    // A vehicle whose perceptions keep coming stays live however long the page is
    // open, though the stream sends it only when it changes.
    tokio::time::sleep(Duration::from_secs(1)).await;
    until(
        &client,
        "console-2, perceived at 20 Hz, shown live",
        "const c = document.querySelector(\"#fleet-table tr[data-vehicle='console-2'] td.age\"); \
         return c && c.textContent.startsWith('live') && !c.classList.contains('stale');",
    )
    .await;
    screenshot(&client, "fleet").await;

    // The audit log, newest first, paged.
    goto(&client, &format!("{base}/console#audit")).await;
    let rows = until(
        &client,
        "the audit log",
        "const rows = [...document.querySelectorAll('#audit-table tbody tr')]; \
         return rows.length ? rows.map(r => r.cells[3].textContent) : null;",
    )
    .await;
    let rows: Vec<String> = rows
        .as_array()
        .map(|a| {
            a.iter()
                .map(|v| v.as_str().unwrap_or_default().to_owned())
                .collect()
        })
        .unwrap_or_default();
    // Newest first: the params, then CA's delete, the other client's put, the page's put.
    assert_eq!(rows.len(), 4, "{rows:?}");
    assert!(rows[0].starts_with("put_params"), "{rows:?}");
    assert!(rows[1].starts_with("delete_rule"), "{rows:?}");
    assert!(rows[3].starts_with("put_rule"), "{rows:?}");
    screenshot(&client, "audit").await;

    // The API reference renders from the binary's own Swagger UI.
    goto(&client, &format!("{base}/docs")).await;
    let operations = until(
        &client,
        "the API reference",
        "const n = document.querySelectorAll('.swagger-ui .opblock').length; return n > 10 ? n : null;",
    )
    .await;
    println!("the API reference lists {operations} operations");
    screenshot(&client, "docs").await;

    // Behind a path-prefixing proxy: the same page from /ops/console, map and fleet.
    let proxied = format!("http://{}:{proxy_port}/ops/console", place.host_ip);
    goto(&client, &format!("{proxied}#fleet")).await;
    until(
        &client,
        "the fleet behind the proxy",
        "return document.querySelectorAll('#fleet-table tbody tr').length === 3;",
    )
    .await;
    goto(&client, &format!("{proxied}#rules")).await;
    until(
        &client,
        "the map behind the proxy",
        "return document.querySelectorAll('#map .state.c-stop-full_roadway, #map .state.c-yield-full_roadway, \
           #map .state.c-stop-half_roadway, #map .state.c-yield-half_roadway, #map .state.c-stop-lanes, \
           #map .state.c-yield-lanes').length >= 51;",
    )
    .await;

    // Something else listens on the controller's host, on a port the namespace does not
    // allow: the browser must not reach it (on loopback, without a namespace, it does).
    let bystander = tokio::net::TcpListener::bind((place.host_ip.as_str(), 0))
        .await
        .unwrap_or_else(|e| panic!("bind: {e}"));
    let bystander_port = bystander.local_addr().map_or(0, |a| a.port());
    let answering = tokio::spawn(async move {
        use tokio::io::AsyncWriteExt;
        while let Ok((mut stream, _)) = bystander.accept().await {
            let _ = stream
                .write_all(b"HTTP/1.1 200 OK\r\ncontent-length: 0\r\nconnection: close\r\n\r\n")
                .await;
        }
    });
    // From a blank page: the console's own policy would refuse the fetch by itself.
    goto(&client, "about:blank").await;
    let reached = client
        .execute_async(
            "const done = arguments[arguments.length - 1]; \
             const stop = new AbortController(); setTimeout(() => stop.abort(), 3000); \
             fetch(arguments[0], { signal: stop.signal, mode: 'no-cors' }) \
               .then(() => done('reached'), () => done('blocked'));",
            vec![json!(format!("http://{}:{bystander_port}/", place.host_ip))],
        )
        .await
        .unwrap_or_else(|e| panic!("{e}"));
    answering.abort();
    let expected = if place.namespace.is_some() {
        "blocked"
    } else {
        "reached"
    };
    assert_eq!(
        reached,
        json!(expected),
        "another port on the controller's host"
    );

    let _ = client.close().await;
    fleet.abort();
    proxy.abort();
    controller.stop().await;
}
