//! The deployment (`deploy/`) against the services it deploys.
//!
//! The test suite runs no container engine, so this test is what keeps the files in
//! `deploy/` honest. It reads the Dockerfiles, the compose file and the Kubernetes
//! manifests as data and checks them against the real thing: every command line a
//! container is given goes through the binary's own clap parser (and the service's
//! validation); every environment variable is one the binary reads; every file a
//! container is pointed at is mounted from a file that exists, and every Zenoh
//! configuration loads with `zenoh::Config::from_file`; the ports agree from `--http` to
//! the Dockerfile's `EXPOSE`, the health checks, the probes and the Services; the images
//! are the ones the Dockerfiles build, from real workspace binaries; and no secret is
//! committed, while every secret path a service is given is where its secret is mounted.
//!
//! Every failure names the file and the thing in it that is wrong.

use std::collections::{BTreeMap, BTreeSet};
use std::ffi::OsString;
use std::path::{Path, PathBuf};

use clap::FromArgMatches;
use serde_json::Value;

const COMPOSE: &str = "deploy/compose/docker-compose.yml";
const KUSTOMIZATION: &str = "deploy/kustomization.yaml";
/// The sharded study's Jobs: applied on their own, so deploying the services starts no
/// study.
const STUDY_KUSTOMIZATION: &str = "deploy/k8s/study/kustomization.yaml";
const README: &str = "deploy/README.md";
const MAKE_SECRETS: &str = "deploy/compose/make-secrets.sh";
const ROUTER_CONFIG: &str = "deploy/zenoh/router.json5";
/// The fleet registry the router's configuration is made from.
const FLEET: &str = "deploy/zenoh/fleet.toml";
const CLIENT_CONFIG: &str = "deploy/zenoh/client.json5";
/// Where make-secrets.sh writes; git-ignored.
const SECRETS_DIR: &str = "deploy/compose/secrets";
/// The Secret the operator creates from make-secrets.sh's files (deploy/README.md).
const K8S_SECRET: &str = "crosswalk-zenoh";
const NAMESPACE: &str = "crosswalk";
/// Our images' prefix; the only other image is the Zenoh router's.
const OUR_IMAGES: &str = "crosswalk/";
const ROUTER_IMAGE: &str = "eclipse/zenoh";
/// Read by every binary outside clap: `tracing`'s filter, and Zenoh's own convention.
const ALWAYS_READ_ENV: [&str; 2] = ["RUST_LOG", "ZENOH_CONFIG"];

// ---------------------------------------------------------------------------------------
// Reading the repository.

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ has a parent")
        .to_owned()
}

fn read(rel: &str) -> String {
    let path = root().join(rel);
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{rel}: cannot read: {e}"))
}

/// Every document of a YAML file, as JSON values (null documents dropped).
fn yaml(rel: &str) -> Vec<Value> {
    let text = read(rel);
    serde_yaml_ng::Deserializer::from_str(&text)
        .enumerate()
        .map(|(i, doc)| {
            serde::Deserialize::deserialize(doc)
                .unwrap_or_else(|e| panic!("{rel}: document {}: not valid YAML: {e}", i + 1))
        })
        .filter(|doc: &Value| !doc.is_null())
        .collect()
}

fn toml_file(rel: &str) -> toml::Table {
    read(rel)
        .parse()
        .unwrap_or_else(|e| panic!("{rel}: not valid TOML: {e}"))
}

/// A YAML scalar as the string a program would see (`8080` and `"8080"` alike).
fn scalar(value: &Value) -> Option<String> {
    match value {
        Value::String(s) => Some(s.clone()),
        Value::Number(n) => Some(n.to_string()),
        Value::Bool(b) => Some(b.to_string()),
        _ => None,
    }
}

fn strings(value: &Value, what: &str) -> Vec<String> {
    match value {
        Value::Null => Vec::new(),
        Value::Array(items) => items
            .iter()
            .map(|v| scalar(v).unwrap_or_else(|| panic!("{what}: {v} is not a scalar")))
            .collect(),
        other => panic!("{what}: expected a list, got {other}"),
    }
}

fn port_number(value: &Value, what: &str) -> u16 {
    value
        .as_u64()
        .and_then(|p| u16::try_from(p).ok())
        .unwrap_or_else(|| panic!("{what}: {value} is not a port number"))
}

/// The files of the workspace's lock file: `name` → versions.
fn locked_versions(name: &str) -> Vec<String> {
    let lock = toml_file("Cargo.lock");
    lock["package"]
        .as_array()
        .expect("Cargo.lock: [[package]]")
        .iter()
        .filter(|p| p["name"].as_str() == Some(name))
        .filter_map(|p| p["version"].as_str().map(str::to_owned))
        .collect()
}

/// The workspace's packages and their binaries: package name → bin names.
fn workspace_bins() -> BTreeMap<String, BTreeSet<String>> {
    let manifest = toml_file("Cargo.toml");
    let members = manifest["workspace"]["members"]
        .as_array()
        .expect("Cargo.toml: workspace.members");
    let mut bins = BTreeMap::new();
    for member in members {
        let dir = member.as_str().expect("a member is a path");
        let rel = format!("{dir}/Cargo.toml");
        let package = toml_file(&rel);
        let name = package["package"]["name"]
            .as_str()
            .unwrap_or_else(|| panic!("{rel}: package.name"))
            .to_owned();
        let declared: BTreeSet<String> = package
            .get("bin")
            .and_then(|b| b.as_array())
            .into_iter()
            .flatten()
            .filter_map(|b| b["name"].as_str().map(str::to_owned))
            .collect();
        let implicit = root().join(dir).join("src/main.rs").exists() && declared.is_empty();
        let mut names = declared;
        if implicit {
            names.insert(name.clone());
        }
        bins.insert(name, names);
    }
    bins
}

// ---------------------------------------------------------------------------------------
// The binaries: their real parsers.

/// A binary of ours and its command line.
struct Binary {
    name: String,
    command: fn() -> clap::Command,
}

fn binaries() -> Vec<Binary> {
    vec![
        Binary {
            name: "crosswalk-controller".to_owned(),
            command: crosswalk_controller::cli::command,
        },
        Binary {
            name: "crosswalk-fleet-sim".to_owned(),
            command: crosswalk_fleet_sim::cli::command,
        },
    ]
}

fn binary(name: &str, what: &str) -> Binary {
    binaries()
        .into_iter()
        .find(|b| b.name == name)
        .unwrap_or_else(|| {
            panic!(
                "{what}: runs {name:?}, which is neither crosswalk-controller nor crosswalk-fleet-sim"
            )
        })
}

/// Every environment variable the command line reads (clap's `env`), in any subcommand.
fn env_names(command: &clap::Command) -> BTreeSet<String> {
    let mut names: BTreeSet<String> = command
        .get_arguments()
        .filter_map(|a| a.get_env())
        .map(|e| e.to_string_lossy().into_owned())
        .collect();
    for sub in command.get_subcommands() {
        names.extend(env_names(sub));
    }
    names
}

/// One parsed command line: the subcommand's name, its matches, and its clap definition
/// (to find a flag's id by its long name).
struct Parsed {
    subcommand: String,
    matches: clap::ArgMatches,
    definition: clap::Command,
}

impl Parsed {
    fn values(&self, long: &str) -> Vec<String> {
        let Some(arg) = self
            .definition
            .get_arguments()
            .find(|a| a.get_long() == Some(long))
        else {
            return Vec::new();
        };
        self.matches
            .get_raw(arg.get_id().as_str())
            .into_iter()
            .flatten()
            .map(|v| v.to_string_lossy().into_owned())
            .collect()
    }

    fn value(&self, long: &str) -> Option<String> {
        self.values(long).into_iter().last()
    }
}

/// Parses `argv` (argv[0] is the binary) with the binary's own parser, and validates
/// what the service validates before it starts: `serve`'s flags, the simulator's bus
/// flags.
fn parse(argv: &[String], what: &str) -> Parsed {
    let program = argv
        .first()
        .unwrap_or_else(|| panic!("{what}: empty command line"));
    let program = program.rsplit('/').next().unwrap_or(program);
    let binary = binary(program, what);
    let command = (binary.command)();
    assert_eq!(
        command.get_name(),
        binary.name,
        "the parser of {} names itself {:?}",
        binary.name,
        command.get_name()
    );
    let matches = command
        .clone()
        .try_get_matches_from(argv.iter().map(OsString::from))
        .unwrap_or_else(|e| panic!("{what}: {argv:?} does not parse:\n{e}"));
    let (subcommand, given) = matches
        .subcommand()
        .unwrap_or_else(|| panic!("{what}: {argv:?} names no subcommand"));
    let definition = command
        .find_subcommand(subcommand)
        .expect("a parsed subcommand exists")
        .clone();
    // The services read the password file while they validate their flags; the path
    // itself is checked against the mounts elsewhere, so validate with a real file there.
    let validation = command
        .clone()
        .try_get_matches_from(with_password_file(argv).iter().map(OsString::from))
        .unwrap_or_else(|e| panic!("{what}: {argv:?} does not parse:\n{e}"));
    let (_, sub_matches) = validation.subcommand().expect("the same subcommand");
    if binary.name == "crosswalk-controller" && subcommand == "serve" {
        crosswalk_controller::config::ServeArgs::from_arg_matches(sub_matches)
            .unwrap_or_else(|e| panic!("{what}: {argv:?}: {e}"))
            .validate()
            .unwrap_or_else(|e| panic!("{what}: {argv:?} is refused by the service: {e}"));
    }
    if binary.name == "crosswalk-fleet-sim" && ["run", "bench", "study"].contains(&subcommand) {
        crosswalk_fleet_sim::bus::BusArgs::from_arg_matches(sub_matches)
            .unwrap_or_else(|e| panic!("{what}: {argv:?}: {e}"))
            .validate()
            .unwrap_or_else(|e| panic!("{what}: {argv:?} is refused by the simulator: {e}"));
    }
    Parsed {
        subcommand: subcommand.to_owned(),
        // The flags as the manifest gives them (not the stand-in password file).
        matches: given.clone(),
        definition,
    }
}

/// `argv` with its `--zenoh-password-file` pointed at a temporary file holding a password.
fn with_password_file(argv: &[String]) -> Vec<String> {
    static FILE: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    let file = FILE.get_or_init(|| {
        let path = std::env::temp_dir().join(format!(
            "crosswalk-deploy-manifests-{}-password",
            std::process::id()
        ));
        std::fs::write(&path, "not-a-real-password\n").expect("a temporary password file");
        path.display().to_string()
    });
    let mut out = Vec::with_capacity(argv.len());
    let mut replace_next = false;
    for arg in argv {
        if replace_next {
            out.push(file.clone());
            replace_next = false;
        } else if arg == "--zenoh-password-file" {
            out.push(arg.clone());
            replace_next = true;
        } else if arg.starts_with("--zenoh-password-file=") {
            out.push(format!("--zenoh-password-file={file}"));
        } else {
            out.push(arg.clone());
        }
    }
    out
}

/// The port of an `http://host:port/path` URL, and its host.
fn url_host_port(url: &str, what: &str) -> (String, u16) {
    let rest = url
        .strip_prefix("http://")
        .unwrap_or_else(|| panic!("{what}: {url:?} is not an http:// URL"));
    let authority = rest.split('/').next().unwrap_or(rest);
    let (host, port) = authority
        .rsplit_once(':')
        .unwrap_or_else(|| panic!("{what}: {url:?} names no port"));
    let port = port
        .parse()
        .unwrap_or_else(|_| panic!("{what}: {url:?}: {port:?} is not a port"));
    (host.to_owned(), port)
}

fn url_path(url: &str) -> String {
    let rest = url.split_once("://").map_or(url, |(_, r)| r);
    rest.find('/')
        .map_or("/".to_owned(), |i| rest[i..].to_owned())
}

/// The port of a `host:port` socket address (`--http`).
fn socket_port(addr: &str, what: &str) -> u16 {
    addr.parse::<std::net::SocketAddr>()
        .unwrap_or_else(|e| panic!("{what}: --http {addr:?}: {e}"))
        .port()
}

/// The host and port of a Zenoh endpoint like `tcp/[::]:7447` or `tls/host:7447#...`.
fn endpoint_host_port(endpoint: &str, what: &str) -> (String, u16) {
    let address = endpoint
        .split_once('/')
        .map(|(_, a)| a)
        .unwrap_or_else(|| panic!("{what}: {endpoint:?} is not a Zenoh endpoint"));
    let address = address.split(['?', '#']).next().unwrap_or(address);
    let (host, port) = address
        .rsplit_once(':')
        .unwrap_or_else(|| panic!("{what}: {endpoint:?} names no port"));
    let port = port
        .parse()
        .unwrap_or_else(|_| panic!("{what}: {endpoint:?}: {port:?} is not a port"));
    (host.trim_matches(['[', ']']).to_owned(), port)
}

// ---------------------------------------------------------------------------------------
// Dockerfiles.

struct Instruction {
    line: usize,
    keyword: String,
    args: String,
}

struct Stage {
    from: String,
    name: Option<String>,
    instructions: Vec<Instruction>,
}

impl Stage {
    fn all<'a>(&'a self, keyword: &'a str) -> impl Iterator<Item = &'a Instruction> {
        self.instructions
            .iter()
            .filter(move |i| i.keyword == keyword)
    }

    fn last<'a>(&'a self, keyword: &'a str) -> Option<&'a Instruction> {
        self.all(keyword).last()
    }
}

struct Dockerfile {
    path: String,
    /// The ARGs before the first FROM, with their defaults.
    global_args: BTreeMap<String, String>,
    stages: Vec<Stage>,
}

impl Dockerfile {
    /// Instructions with their continuation lines joined and comments dropped, in stages.
    fn load(rel: &str) -> Dockerfile {
        let text = read(rel);
        let mut stages: Vec<Stage> = Vec::new();
        let mut global_args = BTreeMap::new();
        let mut pending: Option<(usize, String)> = None;
        for (i, line) in text.lines().enumerate() {
            let trimmed = line.trim();
            // Comments and blank lines end nothing, even inside a continued instruction.
            if trimmed.is_empty() || trimmed.starts_with('#') {
                continue;
            }
            let (start, mut joined) = pending.take().unwrap_or((i + 1, String::new()));
            if let Some(body) = trimmed.strip_suffix('\\') {
                joined.push_str(body);
                joined.push(' ');
                pending = Some((start, joined));
                continue;
            }
            joined.push_str(trimmed);
            let (keyword, args) = joined
                .split_once(char::is_whitespace)
                .unwrap_or((&joined, ""));
            let instruction = Instruction {
                line: start,
                keyword: keyword.to_ascii_uppercase(),
                args: args.trim().to_owned(),
            };
            if instruction.keyword == "FROM" {
                let words: Vec<&str> = instruction.args.split_whitespace().collect();
                let name = match words.as_slice() {
                    [_, as_, name] if as_.eq_ignore_ascii_case("as") => Some(name.to_string()),
                    [_] => None,
                    _ => panic!(
                        "{rel}:{start}: FROM {:?} is not `image [AS name]`",
                        instruction.args
                    ),
                };
                stages.push(Stage {
                    from: words[0].to_owned(),
                    name,
                    instructions: Vec::new(),
                });
            } else if stages.is_empty() && instruction.keyword == "ARG" {
                let (name, default) = instruction
                    .args
                    .split_once('=')
                    .unwrap_or((&instruction.args, ""));
                global_args.insert(name.trim().to_owned(), default.trim().to_owned());
            } else {
                stages
                    .last_mut()
                    .unwrap_or_else(|| panic!("{rel}:{start}: {keyword} before any FROM"))
                    .instructions
                    .push(instruction);
            }
        }
        assert!(pending.is_none(), "{rel}: ends inside a continued line");
        assert!(!stages.is_empty(), "{rel}: no FROM");
        Dockerfile {
            path: rel.to_owned(),
            global_args,
            stages,
        }
    }

    fn runtime(&self) -> &Stage {
        self.stages.last().expect("at least one stage")
    }

    /// The stage named `name`, following `FROM ${ARG} AS name` to the stage the ARG's
    /// default names (what a build without --build-arg builds).
    fn stage(&self, name: &str) -> &Stage {
        let stage = self
            .stages
            .iter()
            .find(|s| s.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("{}: no stage named {name:?}", self.path));
        match stage
            .from
            .strip_prefix("${")
            .and_then(|f| f.strip_suffix('}'))
        {
            Some(arg) => {
                let default = self.global_args.get(arg).unwrap_or_else(|| {
                    panic!(
                        "{}: stage {name:?} is FROM ${{{arg}}}, which no ARG before the first FROM gives a default",
                        self.path
                    )
                });
                self.stage(default)
            }
            None => stage,
        }
    }

    fn at(&self, instruction: &Instruction) -> String {
        format!(
            "{}:{} ({})",
            self.path, instruction.line, instruction.keyword
        )
    }

    /// The JSON (exec) form of an instruction's arguments.
    fn exec_form(&self, instruction: &Instruction, args: &str) -> Vec<String> {
        serde_json::from_str(args).unwrap_or_else(|_| {
            panic!(
                "{}: {args:?} is not the exec (JSON) form, which runs without a shell",
                self.at(instruction)
            )
        })
    }

    fn entrypoint(&self) -> Vec<String> {
        let stage = self.runtime();
        let instruction = stage
            .last("ENTRYPOINT")
            .unwrap_or_else(|| panic!("{}: the runtime stage has no ENTRYPOINT", self.path));
        self.exec_form(instruction, &instruction.args)
    }

    fn cmd(&self) -> Vec<String> {
        self.runtime()
            .last("CMD")
            .map(|i| self.exec_form(i, &i.args))
            .unwrap_or_default()
    }

    /// `HEALTHCHECK [--opt=v]... CMD [...]`: the command, or `None` for `HEALTHCHECK NONE`.
    fn healthcheck(&self) -> Option<(Vec<String>, &Instruction)> {
        let instruction = self
            .runtime()
            .last("HEALTHCHECK")
            .unwrap_or_else(|| panic!("{}: no HEALTHCHECK (say NONE if there is none)", self.path));
        let mut rest = instruction.args.as_str();
        while let Some(option) = rest.strip_prefix("--") {
            let end = option.find(char::is_whitespace).unwrap_or(option.len());
            rest = option[end..].trim_start();
        }
        if rest.eq_ignore_ascii_case("NONE") {
            return None;
        }
        let body = rest
            .strip_prefix("CMD")
            .unwrap_or_else(|| panic!("{}: HEALTHCHECK without CMD", self.at(instruction)))
            .trim();
        Some((self.exec_form(instruction, body), instruction))
    }

    fn exposed(&self) -> BTreeSet<u16> {
        self.runtime()
            .all("EXPOSE")
            .flat_map(|i| {
                i.args.split_whitespace().map(move |p| {
                    let number = p.split('/').next().unwrap_or(p);
                    number
                        .parse::<u16>()
                        .unwrap_or_else(|_| panic!("{}: {p:?} is not a port", self.at(i)))
                })
            })
            .collect()
    }

    fn workdir(&self) -> String {
        let instruction = self
            .runtime()
            .last("WORKDIR")
            .unwrap_or_else(|| panic!("{}: the runtime stage has no WORKDIR", self.path));
        instruction.args.clone()
    }

    /// The runtime stage's user as a uid, after checking it is not root.
    fn user_id(&self) -> u32 {
        let instruction = self.runtime().last("USER").unwrap_or_else(|| {
            panic!(
                "{}: the runtime stage has no USER: it runs as root",
                self.path
            )
        });
        let user = instruction.args.split(':').next().unwrap_or("");
        let uid: u32 = user.parse().unwrap_or_else(|_| {
            panic!(
                "{}: USER {user:?}: use a numeric uid, so Kubernetes' runAsNonRoot can verify it",
                self.at(instruction)
            )
        });
        assert_ne!(uid, 0, "{}: USER is root", self.at(instruction));
        let created = self
            .runtime()
            .all("RUN")
            .any(|r| r.args.contains("useradd") && r.args.contains(&format!("--uid {uid}")));
        assert!(
            created,
            "{}: USER {uid}, but no RUN useradd --uid {uid} creates that user",
            self.at(instruction)
        );
        uid
    }
}

/// The Dockerfiles under deploy/docker.
fn dockerfiles() -> Vec<Dockerfile> {
    let dir = root().join("deploy/docker");
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("deploy/docker: {e}"))
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".Dockerfile"))
        .map(|n| format!("deploy/docker/{n}"))
        .collect();
    files.sort();
    assert!(!files.is_empty(), "deploy/docker: no *.Dockerfile");
    files.iter().map(|f| Dockerfile::load(f)).collect()
}

/// The binary a Dockerfile puts in its image (the one its ENTRYPOINT runs), after
/// checking the builder builds it from a real workspace package.
fn image_binary(dockerfile: &Dockerfile) -> String {
    let path = &dockerfile.path;
    let bins = workspace_bins();
    let entry = dockerfile.entrypoint();
    let binary = entry
        .first()
        .unwrap_or_else(|| panic!("{path}: empty ENTRYPOINT"))
        .clone();
    // The runtime stage copies `/usr/local/bin/<binary>` from a build stage.
    let copy = dockerfile
        .runtime()
        .all("COPY")
        .find(|c| c.args.starts_with("--from=") && c.args.ends_with(&format!("/usr/local/bin/{binary}")))
        .unwrap_or_else(|| {
            panic!("{path}: ENTRYPOINT runs {binary:?}, but no COPY --from puts /usr/local/bin/{binary} in the image")
        });
    let from = copy.args["--from=".len()..]
        .split_whitespace()
        .next()
        .unwrap_or("");
    let builder = dockerfile.stage(from);
    // The build: `cargo build --release --locked -p <package>`, then the binary installed
    // where the COPY takes it.
    let build = builder
        .all("RUN")
        .find(|r| r.args.contains("cargo build"))
        .unwrap_or_else(|| panic!("{path}: stage {from:?} runs no cargo build"));
    let words: Vec<&str> = build.args.split_whitespace().collect();
    for flag in ["--release", "--locked"] {
        assert!(
            words.contains(&flag),
            "{}: cargo build without {flag} (CI builds with it; the image must match)",
            dockerfile.at(build)
        );
    }
    let packages: Vec<&str> = words
        .windows(2)
        .filter(|w| w[0] == "-p" || w[0] == "--package")
        .map(|w| w[1])
        .collect();
    let [package] = packages.as_slice() else {
        panic!(
            "{}: build exactly one package with -p, got {packages:?}",
            dockerfile.at(build)
        );
    };
    let package_bins = bins.get(*package).unwrap_or_else(|| {
        panic!(
            "{}: -p {package} is not a workspace package ({:?})",
            dockerfile.at(build),
            bins.keys().collect::<Vec<_>>()
        )
    });
    assert!(
        package_bins.contains(&binary),
        "{path}: the image runs {binary:?}, which package {package} does not build (its bins: {package_bins:?})"
    );
    let source = format!("target/release/{binary}");
    assert!(
        build.args.contains(&source) && build.args.contains(&format!("/usr/local/bin/{binary}")),
        "{}: the build does not install {source} as /usr/local/bin/{binary}",
        dockerfile.at(build)
    );
    // The stage deploy/local/containers.sh builds from (BINARIES=prebuilt) puts the same
    // file in the same place, so the containers it runs are the users' images.
    let prebuilt = dockerfile.stage("prebuilt");
    assert!(
        prebuilt
            .all("COPY")
            .any(|c| c.args == format!("bin/{binary} /usr/local/bin/{binary}")),
        "{path}: the prebuilt stage does not COPY bin/{binary} to /usr/local/bin/{binary}"
    );
    binary
}

// ---------------------------------------------------------------------------------------
// Containers, from compose and from Kubernetes.

/// Where a path inside a container comes from.
#[derive(Debug, Clone)]
enum Source {
    /// A repository file or folder (a compose bind mount).
    Repo(PathBuf),
    /// A compose named volume.
    Volume,
    /// A compose secret: its name and its `file:` (relative to the repository).
    ComposeSecret {
        name: String,
        file: String,
    },
    /// A Kubernetes ConfigMap or Secret volume: its kind, name, and `items` (key → path;
    /// empty: every key as a file of its own name).
    Keys {
        kind: &'static str,
        name: String,
        items: Vec<(String, String)>,
    },
    EmptyDir,
    /// A Kubernetes PersistentVolumeClaim: its claim's name.
    Claim(String),
}

#[derive(Debug, Clone)]
struct Mount {
    target: String,
    source: Source,
    read_only: bool,
}

/// What a mounted path resolves to.
#[derive(Debug)]
enum Resolved {
    RepoFile(PathBuf),
    ComposeSecret {
        name: String,
        file: String,
    },
    Key {
        kind: &'static str,
        name: String,
        key: String,
    },
    Writable,
}

struct Container {
    /// Where it is declared, for messages: `file: service x` or `file: Deployment/x`.
    origin: String,
    image: String,
    /// The process's full command line: entrypoint and arguments.
    argv: Vec<String>,
    env: BTreeMap<String, String>,
    mounts: Vec<Mount>,
    /// Container ports (Kubernetes: name → port; compose: the container side of `ports`).
    ports: BTreeMap<String, u16>,
    /// Health checks and probes that run a command in the container.
    check_commands: Vec<Vec<String>>,
    /// Health checks and probes by HTTP: (path, port as written).
    http_probes: Vec<(String, String, Value)>,
    /// TCP probes: port as written.
    tcp_probes: Vec<Value>,
}

impl Container {
    fn ours(&self) -> bool {
        self.image.starts_with(OUR_IMAGES)
    }

    fn is_router(&self) -> bool {
        self.image.split(':').next() == Some(ROUTER_IMAGE)
    }

    /// The mount a path inside the container is on (the longest matching target).
    fn resolve(&self, path: &str) -> Resolved {
        let mount = self
            .mounts
            .iter()
            .filter(|m| {
                path == m.target
                    || path.starts_with(&format!("{}/", m.target.trim_end_matches('/')))
            })
            .max_by_key(|m| m.target.len())
            .unwrap_or_else(|| panic!("{}: {path} is on no volume or mount", self.origin));
        let rest = path[mount.target.len()..].trim_start_matches('/');
        match &mount.source {
            // A file mounted on its own: `join("")` would add a trailing slash.
            Source::Repo(file) if rest.is_empty() => Resolved::RepoFile(file.clone()),
            Source::Repo(dir) => Resolved::RepoFile(dir.join(rest)),
            Source::Volume | Source::EmptyDir | Source::Claim(_) => {
                assert!(
                    !mount.read_only,
                    "{}: {path} is on a read-only mount",
                    self.origin
                );
                Resolved::Writable
            }
            Source::ComposeSecret { name, file } => {
                assert!(
                    rest.is_empty(),
                    "{}: {path} is inside secret {name}, a file",
                    self.origin
                );
                Resolved::ComposeSecret {
                    name: name.clone(),
                    file: file.clone(),
                }
            }
            Source::Keys { kind, name, items } => {
                let key = if items.is_empty() {
                    rest.to_owned()
                } else {
                    items
                        .iter()
                        .find(|(_, p)| p == rest)
                        .map(|(k, _)| k.clone())
                        .unwrap_or_else(|| {
                            panic!(
                                "{}: {path}: {kind} {name} mounted at {} has no item at {rest:?} (items {items:?})",
                                self.origin, mount.target
                            )
                        })
                };
                assert!(
                    !key.is_empty(),
                    "{}: {path} is a {kind} folder, not a file",
                    self.origin
                );
                Resolved::Key {
                    kind,
                    name: name.clone(),
                    key,
                }
            }
        }
    }
}

/// Undoes compose's interpolation on a literal: `$$` is `$`; any other `$` would be a
/// variable of the host's environment, which the deployment must not depend on (and a
/// lone `$` is an error in compose).
fn compose_literal(text: &str, what: &str) -> String {
    let mut out = String::new();
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c != '$' {
            out.push(c);
            continue;
        }
        match chars.next() {
            Some('$') => out.push('$'),
            next => panic!(
                "{what}: {text:?}: `${}` is compose interpolation (write a literal $ as $$)",
                next.map(String::from).unwrap_or_default()
            ),
        }
    }
    out
}

fn compose() -> Value {
    let mut docs = yaml(COMPOSE);
    assert_eq!(docs.len(), 1, "{COMPOSE}: one document");
    docs.remove(0)
}

/// Compose resolves relative paths from the compose file's folder.
fn compose_path(relative: &str) -> PathBuf {
    let base = root().join("deploy/compose");
    normalize(&base.join(relative))
}

fn normalize(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for part in path.components() {
        match part {
            std::path::Component::ParentDir => {
                out.pop();
            }
            std::path::Component::CurDir => {}
            other => out.push(other),
        }
    }
    out
}

fn repo_relative(path: &Path) -> String {
    path.strip_prefix(root())
        .map(|p| p.display().to_string())
        .unwrap_or_else(|_| path.display().to_string())
}

/// The image each Dockerfile builds, from compose's `build:` sections: image → Dockerfile.
fn built_images() -> BTreeMap<String, String> {
    let compose = compose();
    let mut images = BTreeMap::new();
    for (service, spec) in compose["services"].as_object().expect("services") {
        let what = format!("{COMPOSE}: service {service}");
        let Some(build) = spec.get("build") else {
            continue;
        };
        let context = build["context"]
            .as_str()
            .unwrap_or_else(|| panic!("{what}: build.context"));
        let context = compose_path(context);
        for file in ["Cargo.toml", "Cargo.lock"] {
            assert!(
                context.join(file).exists(),
                "{what}: build context {} has no {file}: the Dockerfiles build from the repository root",
                context.display()
            );
        }
        let dockerfile = build["dockerfile"]
            .as_str()
            .unwrap_or_else(|| panic!("{what}: build.dockerfile"));
        assert!(
            context.join(dockerfile).exists(),
            "{what}: build.dockerfile {dockerfile} does not exist in the context"
        );
        let image = spec["image"]
            .as_str()
            .unwrap_or_else(|| panic!("{what}: builds an image without naming it (image:)"));
        let dockerfile = repo_relative(&context.join(dockerfile));
        if let Some(other) = images.insert(image.to_owned(), dockerfile.clone()) {
            assert_eq!(
                other, dockerfile,
                "{what}: image {image} is built from two Dockerfiles"
            );
        }
    }
    images
}

/// A Dockerfile by its path.
fn dockerfile_of_image(image: &str, what: &str) -> Dockerfile {
    let images = built_images();
    let path = images.get(image).unwrap_or_else(|| {
        panic!(
            "{what}: image {image} is not one the compose file builds ({:?})",
            images.keys().collect::<Vec<_>>()
        )
    });
    Dockerfile::load(path)
}

fn compose_containers() -> Vec<Container> {
    let compose = compose();
    let secrets = compose["secrets"].as_object().cloned().unwrap_or_default();
    let mut containers = Vec::new();
    for (service, spec) in compose["services"].as_object().expect("services") {
        let origin = format!("{COMPOSE}: service {service}");
        let image = spec["image"]
            .as_str()
            .unwrap_or_else(|| panic!("{origin}: no image"))
            .to_owned();
        let command: Vec<String> = match &spec["command"] {
            Value::String(s) => {
                panic!("{origin}: command {s:?}: use the list form, which compose does not split")
            }
            other => strings(other, &format!("{origin}: command"))
                .iter()
                .map(|a| compose_literal(a, &format!("{origin}: command")))
                .collect(),
        };
        let argv = if image.starts_with(OUR_IMAGES) {
            let dockerfile = dockerfile_of_image(&image, &origin);
            let mut argv = dockerfile.entrypoint();
            argv.extend(if command.is_empty() {
                dockerfile.cmd()
            } else {
                command
            });
            argv
        } else {
            command
        };
        let env: BTreeMap<String, String> = match &spec["environment"] {
            Value::Null => BTreeMap::new(),
            Value::Object(map) => map
                .iter()
                .map(|(k, v)| (k.clone(), scalar(v).unwrap_or_default()))
                .collect(),
            Value::Array(list) => list
                .iter()
                .map(|item| {
                    let item = item
                        .as_str()
                        .unwrap_or_else(|| panic!("{origin}: environment item {item}"));
                    let (k, v) = item.split_once('=').unwrap_or((item, ""));
                    (k.to_owned(), v.to_owned())
                })
                .collect(),
            other => panic!("{origin}: environment {other}"),
        };
        let env = env
            .into_iter()
            .map(|(k, v)| {
                let v = compose_literal(&v, &format!("{origin}: environment {k}"));
                (k, v)
            })
            .collect();
        let mut mounts = Vec::new();
        for volume in spec["volumes"].as_array().into_iter().flatten() {
            let (kind, source, target, read_only) = match volume {
                Value::String(short) => {
                    let parts: Vec<&str> = short.split(':').collect();
                    let kind = if parts[0].starts_with('.') || parts[0].starts_with('/') {
                        "bind"
                    } else {
                        "volume"
                    };
                    (
                        kind.to_owned(),
                        parts[0].to_owned(),
                        parts.get(1).copied().unwrap_or("").to_owned(),
                        parts.get(2) == Some(&"ro"),
                    )
                }
                long => (
                    long["type"].as_str().unwrap_or("volume").to_owned(),
                    long["source"].as_str().unwrap_or("").to_owned(),
                    long["target"].as_str().unwrap_or("").to_owned(),
                    long["read_only"].as_bool().unwrap_or(false),
                ),
            };
            assert!(
                target.starts_with('/'),
                "{origin}: volume {volume}: no absolute target"
            );
            let source = match kind.as_str() {
                "bind" => {
                    let path = compose_path(&source);
                    assert!(
                        path.exists(),
                        "{origin}: bind mount {source} ({}) does not exist",
                        repo_relative(&path)
                    );
                    Source::Repo(path)
                }
                "volume" => {
                    assert!(
                        compose["volumes"].get(&source).is_some(),
                        "{origin}: volume {source} is not declared under the top-level volumes"
                    );
                    Source::Volume
                }
                other => panic!("{origin}: volume type {other} is not checked by this test"),
            };
            mounts.push(Mount {
                target,
                source,
                read_only,
            });
        }
        for secret in spec["secrets"].as_array().into_iter().flatten() {
            let (name, target) = match secret {
                Value::String(name) => (name.clone(), name.clone()),
                long => (
                    long["source"]
                        .as_str()
                        .unwrap_or_else(|| panic!("{origin}: secret {long}: source"))
                        .to_owned(),
                    long["target"]
                        .as_str()
                        .or(long["source"].as_str())
                        .unwrap_or("")
                        .to_owned(),
                ),
            };
            let target = if target.starts_with('/') {
                target
            } else {
                format!("/run/secrets/{target}")
            };
            let file = secrets
                .get(&name)
                .and_then(|s| s["file"].as_str())
                .unwrap_or_else(|| {
                    panic!("{origin}: secret {name} is not a top-level secret with a file")
                });
            mounts.push(Mount {
                target,
                source: Source::ComposeSecret {
                    name: name.clone(),
                    file: repo_relative(&compose_path(file)),
                },
                read_only: true,
            });
        }
        let mut ports = BTreeMap::new();
        for port in spec["ports"].as_array().into_iter().flatten() {
            let container_port = match port {
                Value::Object(long) => port_number(&long["target"], &format!("{origin}: ports")),
                short => {
                    let text = scalar(short).unwrap_or_default();
                    let text = text.split('/').next().unwrap_or("").to_owned();
                    let container = text.rsplit(':').next().unwrap_or("");
                    container
                        .parse()
                        .unwrap_or_else(|_| panic!("{origin}: ports {text:?}"))
                }
            };
            ports.insert(container_port.to_string(), container_port);
        }
        let mut check_commands = Vec::new();
        if let Some(test) = spec.get("healthcheck").map(|h| &h["test"]) {
            let test = strings(test, &format!("{origin}: healthcheck.test"));
            match test.first().map(String::as_str) {
                Some("CMD") => check_commands.push(
                    test[1..]
                        .iter()
                        .map(|a| compose_literal(a, &format!("{origin}: healthcheck")))
                        .collect(),
                ),
                Some("NONE") => {}
                other => panic!("{origin}: healthcheck.test {other:?}: use [\"CMD\", ...] (no shell in the check)"),
            }
        }
        containers.push(Container {
            origin,
            image,
            argv,
            env,
            mounts,
            ports,
            check_commands,
            http_probes: Vec::new(),
            tcp_probes: Vec::new(),
        });
    }
    containers
}

/// The kustomization: its resource files and its generated ConfigMaps (name → key → file).
struct Kustomization {
    resources: Vec<String>,
    config_maps: BTreeMap<String, BTreeMap<String, String>>,
}

fn kustomization() -> Kustomization {
    let mut all = Kustomization {
        resources: Vec::new(),
        config_maps: BTreeMap::new(),
    };
    for file in [KUSTOMIZATION, STUDY_KUSTOMIZATION] {
        let one = kustomization_in(file);
        all.resources.extend(one.resources);
        all.config_maps.extend(one.config_maps);
    }
    all
}

fn kustomization_in(file: &str) -> Kustomization {
    let mut docs = yaml(file);
    assert_eq!(docs.len(), 1, "{file}: one document");
    let doc = docs.remove(0);
    assert_eq!(doc["kind"], "Kustomization", "{file}: kind");
    assert_eq!(doc["namespace"], NAMESPACE, "{file}: namespace");
    let base = Path::new(file).parent().expect("its folder");
    let resources = strings(&doc["resources"], &format!("{file}: resources"))
        .into_iter()
        .map(|r| base.join(r).display().to_string())
        .collect();
    let mut config_maps = BTreeMap::new();
    for generator in doc["configMapGenerator"].as_array().into_iter().flatten() {
        let name = generator["name"]
            .as_str()
            .expect("configMapGenerator name")
            .to_owned();
        let mut keys = BTreeMap::new();
        for entry in strings(
            &generator["files"],
            &format!("{file}: configMapGenerator {name}"),
        ) {
            let (key, path) = entry.split_once('=').unwrap_or_else(|| {
                (
                    Path::new(&entry)
                        .file_name()
                        .and_then(|f| f.to_str())
                        .unwrap_or(""),
                    entry.as_str(),
                )
            });
            let path = base.join(path).display().to_string();
            assert!(
                root().join(&path).is_file(),
                "{file}: ConfigMap {name} key {key}: {path} does not exist"
            );
            keys.insert(key.to_owned(), path);
        }
        config_maps.insert(name, keys);
    }
    Kustomization {
        resources,
        config_maps,
    }
}

/// Every object of the Kubernetes manifests, with the file it is in.
fn k8s_objects() -> Vec<(String, Value)> {
    let kustomization = kustomization();
    let mut objects = Vec::new();
    for file in &kustomization.resources {
        assert!(
            root().join(file).is_file(),
            "{KUSTOMIZATION}: resource {file} does not exist"
        );
        for doc in yaml(file) {
            assert!(
                doc["apiVersion"].is_string()
                    && doc["kind"].is_string()
                    && doc["metadata"]["name"].is_string(),
                "{file}: a document without apiVersion, kind and metadata.name"
            );
            objects.push((file.clone(), doc));
        }
    }
    objects
}

fn k8s_name(object: &Value) -> String {
    format!(
        "{}/{}",
        object["kind"].as_str().unwrap_or("?"),
        object["metadata"]["name"].as_str().unwrap_or("?")
    )
}

/// The pod template of a Deployment or Job.
fn pod_spec(object: &Value) -> Option<&Value> {
    match object["kind"].as_str() {
        Some("Deployment" | "Job" | "StatefulSet" | "DaemonSet") => {
            Some(&object["spec"]["template"]["spec"])
        }
        _ => None,
    }
}

fn k8s_containers() -> Vec<Container> {
    let mut containers = Vec::new();
    for (file, object) in k8s_objects() {
        let Some(pod) = pod_spec(&object) else {
            continue;
        };
        let volumes: BTreeMap<String, Value> = pod["volumes"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|v| (v["name"].as_str().unwrap_or("").to_owned(), v.clone()))
            .collect();
        let all = pod["initContainers"]
            .as_array()
            .into_iter()
            .flatten()
            .chain(pod["containers"].as_array().into_iter().flatten());
        for spec in all {
            let origin = format!(
                "{file}: {} container {}",
                k8s_name(&object),
                spec["name"].as_str().unwrap_or("?")
            );
            let image = spec["image"]
                .as_str()
                .unwrap_or_else(|| panic!("{origin}: no image"))
                .to_owned();
            let command = strings(&spec["command"], &format!("{origin}: command"));
            let args = strings(&spec["args"], &format!("{origin}: args"));
            let argv = if image.starts_with(OUR_IMAGES) {
                let dockerfile = dockerfile_of_image(&image, &origin);
                let mut argv = if command.is_empty() {
                    dockerfile.entrypoint()
                } else {
                    command
                };
                argv.extend(if args.is_empty() && spec["command"].is_null() {
                    dockerfile.cmd()
                } else {
                    args
                });
                argv
            } else {
                command.into_iter().chain(args).collect()
            };
            let env = spec["env"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|e| {
                    assert!(
                        e.get("valueFrom").is_none(),
                        "{origin}: env {}: valueFrom is not checked by this test",
                        e["name"]
                    );
                    (
                        e["name"].as_str().unwrap_or("").to_owned(),
                        scalar(&e["value"]).unwrap_or_default(),
                    )
                })
                .collect();
            let mut mounts = Vec::new();
            for mount in spec["volumeMounts"].as_array().into_iter().flatten() {
                let name = mount["name"].as_str().unwrap_or("");
                let volume = volumes.get(name).unwrap_or_else(|| {
                    panic!("{origin}: volumeMount {name} names no volume of the pod")
                });
                assert!(
                    mount.get("subPath").is_none(),
                    "{origin}: volumeMount {name}: subPath is not checked by this test"
                );
                let items = |v: &Value| -> Vec<(String, String)> {
                    v["items"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|i| {
                            (
                                i["key"].as_str().unwrap_or("").to_owned(),
                                i["path"].as_str().unwrap_or("").to_owned(),
                            )
                        })
                        .collect()
                };
                let source = if volume.get("emptyDir").is_some() {
                    Source::EmptyDir
                } else if let Some(claim) = volume.get("persistentVolumeClaim") {
                    Source::Claim(claim["claimName"].as_str().unwrap_or("").to_owned())
                } else if let Some(cm) = volume.get("configMap") {
                    Source::Keys {
                        kind: "ConfigMap",
                        name: cm["name"].as_str().unwrap_or("").to_owned(),
                        items: items(cm),
                    }
                } else if let Some(secret) = volume.get("secret") {
                    Source::Keys {
                        kind: "Secret",
                        name: secret["secretName"].as_str().unwrap_or("").to_owned(),
                        items: items(secret),
                    }
                } else {
                    panic!("{origin}: volume {name}: only emptyDir, persistentVolumeClaim, configMap and secret are checked by this test")
                };
                mounts.push(Mount {
                    target: mount["mountPath"].as_str().unwrap_or("").to_owned(),
                    source,
                    read_only: mount["readOnly"].as_bool().unwrap_or(false),
                });
            }
            let ports = spec["ports"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|p| {
                    let number =
                        port_number(&p["containerPort"], &format!("{origin}: containerPort"));
                    (
                        p["name"].as_str().map_or(number.to_string(), str::to_owned),
                        number,
                    )
                })
                .collect();
            let mut check_commands = Vec::new();
            let mut http_probes = Vec::new();
            let mut tcp_probes = Vec::new();
            for kind in ["livenessProbe", "readinessProbe", "startupProbe"] {
                let probe = &spec[kind];
                if let Some(exec) = probe.get("exec") {
                    check_commands.push(strings(&exec["command"], &format!("{origin}: {kind}")));
                }
                if let Some(http) = probe.get("httpGet") {
                    http_probes.push((
                        kind.to_owned(),
                        http["path"].as_str().unwrap_or("/").to_owned(),
                        http["port"].clone(),
                    ));
                }
                if let Some(tcp) = probe.get("tcpSocket") {
                    tcp_probes.push(tcp["port"].clone());
                }
            }
            containers.push(Container {
                origin,
                image,
                argv,
                env,
                mounts,
                ports,
                check_commands,
                http_probes,
                tcp_probes,
            });
        }
    }
    containers
}

fn all_containers() -> Vec<Container> {
    let mut all = compose_containers();
    all.extend(k8s_containers());
    all
}

/// `sh -c 'until "$0" "$@"; do sleep 2; done' CMD ARGS...`: a retry around a command of
/// ours; the command is what runs.
fn unwrap_shell(argv: &[String], what: &str) -> Vec<String> {
    match argv {
        [sh, c, script, rest @ ..] if sh.rsplit('/').next() == Some("sh") && c == "-c" => {
            assert!(
                script.contains("\"$0\" \"$@\"") && !rest.is_empty(),
                "{what}: sh -c {script:?}: only the retry form `sh -c '... \"$0\" \"$@\" ...' CMD ARGS` is checked"
            );
            rest.to_vec()
        }
        _ => argv.to_vec(),
    }
}

/// A container's command and its checks, as parsed commands of ours.
/// Whether a command of ours joins Zenoh: all do but the health check and the
/// simulator's in-process work (a study run in-process, an envelope, a merge).
fn joins_the_bus(main: &Parsed) -> bool {
    match main.subcommand.as_str() {
        "healthcheck" | "merge" | "envelope" => false,
        "study" => main.value("via").as_deref() == Some("zenoh"),
        _ => true,
    }
}

fn our_commands(container: &Container) -> (Parsed, Vec<(Vec<String>, Parsed)>) {
    let argv = unwrap_shell(&container.argv, &container.origin);
    let main = parse(&argv, &container.origin);
    let checks = container
        .check_commands
        .iter()
        .map(|c| {
            let what = format!("{}: health check", container.origin);
            (c.clone(), parse(c, &what))
        })
        .collect();
    (main, checks)
}

fn zenoh_config(path: &Path, what: &str) -> zenoh::Config {
    zenoh::Config::from_file(path).unwrap_or_else(|e| {
        panic!(
            "{what}: {} does not load as a Zenoh configuration: {e}",
            repo_relative(path)
        )
    })
}

/// Every string in a Zenoh configuration value (endpoints may be a list or per mode).
fn config_strings(config: &zenoh::Config, key: &str) -> Vec<String> {
    fn collect(value: &Value, out: &mut Vec<String>) {
        match value {
            Value::String(s) => out.push(s.clone()),
            Value::Array(items) => items.iter().for_each(|v| collect(v, out)),
            Value::Object(map) => map.values().for_each(|v| collect(v, out)),
            _ => {}
        }
    }
    let json = config
        .get_json(key)
        .unwrap_or_else(|e| panic!("zenoh config: {key}: {e}"));
    let value: Value = serde_json::from_str(&json).expect("get_json returns JSON");
    let mut out = Vec::new();
    collect(&value, &mut out);
    out
}

fn config_value(config: &zenoh::Config, key: &str) -> Value {
    let json = config
        .get_json(key)
        .unwrap_or_else(|e| panic!("zenoh config: {key}: {e}"));
    serde_json::from_str(&json).expect("get_json returns JSON")
}

/// The router's listening port, from its configuration.
fn router_port() -> u16 {
    let config = zenoh_config(&root().join(ROUTER_CONFIG), ROUTER_CONFIG);
    let ports: BTreeSet<u16> = config_strings(&config, "listen/endpoints")
        .iter()
        .map(|e| endpoint_host_port(e, &format!("{ROUTER_CONFIG}: listen")).1)
        .collect();
    assert_eq!(
        ports.len(),
        1,
        "{ROUTER_CONFIG}: listen on one port, got {ports:?}"
    );
    ports.into_iter().next().expect("one port")
}

/// Where each container's Zenoh configuration file is, inside the container.
fn zenoh_config_path(container: &Container, parsed: &Parsed) -> Option<String> {
    parsed
        .value("zenoh-config")
        .or_else(|| container.env.get("ZENOH_CONFIG").cloned())
}

/// The router container's `-c` file.
fn router_config_arg(container: &Container) -> String {
    let argv = &container.argv;
    let at = argv
        .iter()
        .position(|a| a == "-c" || a == "--config")
        .unwrap_or_else(|| {
            panic!(
                "{}: zenohd is not given its configuration (-c FILE): {argv:?}",
                container.origin
            )
        });
    argv.get(at + 1)
        .unwrap_or_else(|| panic!("{}: -c without a file", container.origin))
        .clone()
}

/// What a mounted file's content is: the repository file behind it.
fn mounted_repo_file(container: &Container, path: &str, kustomization: &Kustomization) -> PathBuf {
    match container.resolve(path) {
        Resolved::RepoFile(file) => file,
        Resolved::Key {
            kind: "ConfigMap",
            name,
            key,
        } => {
            let keys = kustomization.config_maps.get(&name).unwrap_or_else(|| {
                panic!(
                    "{}: {path}: ConfigMap {name} is not generated by {KUSTOMIZATION} ({:?})",
                    container.origin,
                    kustomization.config_maps.keys().collect::<Vec<_>>()
                )
            });
            let file = keys.get(&key).unwrap_or_else(|| {
                panic!(
                    "{}: {path}: ConfigMap {name} has no key {key} ({:?})",
                    container.origin,
                    keys.keys().collect::<Vec<_>>()
                )
            });
            root().join(file)
        }
        other => panic!(
            "{}: {path} should be a configuration file of the repository, is {other:?}",
            container.origin
        ),
    }
}

// ---------------------------------------------------------------------------------------
// The tests.

#[test]
fn every_command_a_container_runs_parses_with_the_binarys_own_parser() {
    let containers = all_containers();
    let ours: Vec<&Container> = containers.iter().filter(|c| c.ours()).collect();
    assert!(
        ours.iter()
            .filter(|c| c.origin.starts_with(COMPOSE))
            .count()
            >= 3,
        "{COMPOSE}: expected the two controllers and the simulator"
    );
    for container in &ours {
        let (main, checks) = our_commands(container);
        for (argv, check) in &checks {
            assert_eq!(
                check.subcommand, "healthcheck",
                "{}: the health check {argv:?} is not the controller's `healthcheck`",
                container.origin
            );
        }
        // The image runs the binary the command names.
        let dockerfile = dockerfile_of_image(&container.image, &container.origin);
        let binary = image_binary(&dockerfile);
        let argv = unwrap_shell(&container.argv, &container.origin);
        assert_eq!(
            argv[0].rsplit('/').next(),
            Some(binary.as_str()),
            "{}: runs {:?}, but image {} ({}) holds {binary}",
            container.origin,
            argv[0],
            container.image,
            dockerfile.path
        );
        let _ = main;
    }
    // And the images' own defaults: ENTRYPOINT + CMD, and HEALTHCHECK.
    for dockerfile in dockerfiles() {
        let mut argv = dockerfile.entrypoint();
        let cmd = dockerfile.cmd();
        if !cmd.is_empty() && cmd != ["--help"] {
            argv.extend(cmd);
            parse(&argv, &format!("{}: ENTRYPOINT + CMD", dockerfile.path));
        }
        if let Some((check, instruction)) = dockerfile.healthcheck() {
            let parsed = parse(&check, &dockerfile.at(instruction));
            assert_eq!(
                parsed.subcommand,
                "healthcheck",
                "{}: not the `healthcheck` subcommand",
                dockerfile.at(instruction)
            );
        }
    }
}

#[test]
fn every_environment_variable_set_is_one_the_binary_reads() {
    for container in all_containers() {
        let allowed: BTreeSet<String> = if container.ours() {
            let argv = unwrap_shell(&container.argv, &container.origin);
            let program = argv[0].rsplit('/').next().unwrap_or(&argv[0]).to_owned();
            let mut names = env_names(&(binary(&program, &container.origin).command)());
            names.extend(ALWAYS_READ_ENV.map(String::from));
            names
        } else if container.is_router() {
            // zenohd reads its log filter; its configuration comes from -c.
            BTreeSet::from(["RUST_LOG".to_owned()])
        } else {
            panic!(
                "{}: image {} is neither ours nor the Zenoh router",
                container.origin, container.image
            )
        };
        for name in container.env.keys() {
            assert!(
                allowed.contains(name),
                "{}: sets {name}, which the program does not read (it reads {allowed:?})",
                container.origin
            );
        }
    }
    // The Dockerfiles set none that the binary does not read either.
    for dockerfile in dockerfiles() {
        let binary = image_binary(&dockerfile);
        let mut allowed = env_names(&(binary_of(&binary).command)());
        allowed.extend(ALWAYS_READ_ENV.map(String::from));
        for stage in dockerfile.stages.iter().skip(dockerfile.stages.len() - 1) {
            for env in stage.all("ENV") {
                let name = env.args.split(['=', ' ']).next().unwrap_or("");
                assert!(
                    allowed.contains(name),
                    "{}: ENV {name} is not read by {binary}",
                    dockerfile.at(env)
                );
            }
        }
    }
}

fn binary_of(name: &str) -> Binary {
    binary(name, "a Dockerfile")
}

#[test]
fn every_file_a_container_is_given_is_mounted_from_a_file_that_exists() {
    let kustomization = kustomization();
    for container in all_containers() {
        if container.is_router() {
            let path = router_config_arg(&container);
            let file = mounted_repo_file(&container, &path, &kustomization);
            assert_eq!(
                repo_relative(&file),
                ROUTER_CONFIG,
                "{}: zenohd's -c {path} is not {ROUTER_CONFIG}",
                container.origin
            );
            zenoh_config(&file, &container.origin);
            continue;
        }
        let (main, _) = our_commands(&container);
        if !joins_the_bus(&main) {
            continue;
        }
        // The Zenoh configuration: mounted, from the client configuration, and it loads.
        let path = zenoh_config_path(&container, &main).unwrap_or_else(|| {
            panic!(
                "{}: no Zenoh configuration (ZENOH_CONFIG or --zenoh-config)",
                container.origin
            )
        });
        let file = mounted_repo_file(&container, &path, &kustomization);
        assert_eq!(
            repo_relative(&file),
            CLIENT_CONFIG,
            "{}: {path} is not {CLIENT_CONFIG}",
            container.origin
        );
        zenoh_config(&file, &container.origin);
        // The data folder: writable, and the image's WORKDIR.
        if let Some(dir) = main.value("data-dir") {
            assert!(
                matches!(container.resolve(&dir), Resolved::Writable),
                "{}: --data-dir {dir} is not on a writable volume",
                container.origin
            );
            let dockerfile = dockerfile_of_image(&container.image, &container.origin);
            assert_eq!(
                dir,
                dockerfile.workdir(),
                "{}: --data-dir {dir} is not the image's WORKDIR ({})",
                container.origin,
                dockerfile.path
            );
        }
    }
    // Every manifest is part of the kustomization, so `kubectl apply -k deploy` applies all.
    let listed: BTreeSet<String> = kustomization.resources.iter().cloned().collect();
    for entry in std::fs::read_dir(root().join("deploy/k8s")).expect("deploy/k8s") {
        let name = entry
            .expect("an entry")
            .file_name()
            .to_string_lossy()
            .into_owned();
        if name.ends_with(".yaml") || name.ends_with(".yml") {
            let rel = format!("deploy/k8s/{name}");
            assert!(
                listed.contains(&rel),
                "{rel} is not in {KUSTOMIZATION}'s resources"
            );
        }
    }
}

#[test]
fn the_zenoh_configurations_load_and_point_at_the_router() {
    let mut files: Vec<PathBuf> = std::fs::read_dir(root().join("deploy/zenoh"))
        .expect("deploy/zenoh")
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json5"))
        .collect();
    files.sort();
    assert!(
        files.len() >= 2,
        "deploy/zenoh: expected router.json5 and client.json5"
    );
    for file in &files {
        let what = repo_relative(file);
        let config = zenoh_config(file, &what);
        assert_eq!(
            config_value(&config, "scouting/multicast/enabled"),
            Value::Bool(false),
            "{what}: multicast scouting must be off (the deployment names its endpoints)"
        );
    }
    let router = zenoh_config(&root().join(ROUTER_CONFIG), ROUTER_CONFIG);
    assert_eq!(
        config_value(&router, "mode"),
        "router",
        "{ROUTER_CONFIG}: mode"
    );
    let client = zenoh_config(&root().join(CLIENT_CONFIG), CLIENT_CONFIG);
    assert_eq!(
        config_value(&client, "mode"),
        "client",
        "{CLIENT_CONFIG}: mode"
    );
    let port = router_port();
    let connect = config_strings(&client, "connect/endpoints");
    assert!(!connect.is_empty(), "{CLIENT_CONFIG}: no connect endpoint");
    // The router's name is its compose service and its Kubernetes Service.
    let compose = compose();
    let k8s_services: BTreeSet<String> = k8s_objects()
        .iter()
        .filter(|(_, o)| o["kind"] == "Service")
        .map(|(_, o)| o["metadata"]["name"].as_str().unwrap_or("").to_owned())
        .collect();
    for endpoint in &connect {
        let (host, endpoint_port) = endpoint_host_port(endpoint, CLIENT_CONFIG);
        assert_eq!(
            endpoint_port, port,
            "{CLIENT_CONFIG}: {endpoint} is not the router's port {port} ({ROUTER_CONFIG})"
        );
        let service = host.split('.').next().unwrap_or(&host);
        assert!(
            compose["services"].get(service).is_some_and(|s| s["image"]
                .as_str()
                .is_some_and(|i| i.starts_with(ROUTER_IMAGE))),
            "{CLIENT_CONFIG}: {endpoint}: {service} is not the router's service in {COMPOSE}"
        );
        assert!(
            k8s_services.contains(service),
            "{CLIENT_CONFIG}: {endpoint}: {service} is not a Kubernetes Service"
        );
        assert!(
            host == service || host == format!("{service}.{NAMESPACE}.svc.cluster.local"),
            "{CLIENT_CONFIG}: {endpoint}: {host} resolves in neither compose nor namespace {NAMESPACE}"
        );
    }
}

#[test]
fn the_ports_agree_from_the_flag_to_the_service() {
    let port = router_port();
    let controller_dockerfile = dockerfiles()
        .into_iter()
        .find(|d| image_binary(d) == "crosswalk-controller")
        .expect("a controller Dockerfile");
    let exposed = controller_dockerfile.exposed();
    let path = &controller_dockerfile.path;
    assert_eq!(exposed.len(), 1, "{path}: EXPOSE one port, got {exposed:?}");
    let http_port = *exposed.iter().next().expect("one port");
    // The image's default command and health check use that port.
    let mut argv = controller_dockerfile.entrypoint();
    argv.extend(controller_dockerfile.cmd());
    let default = parse(&argv, &format!("{path}: CMD"));
    let http = default
        .value("http")
        .unwrap_or_else(|| panic!("{path}: CMD without --http"));
    assert_eq!(
        socket_port(&http, path),
        http_port,
        "{path}: CMD --http {http} is not EXPOSE {http_port}"
    );
    let (check, instruction) = controller_dockerfile
        .healthcheck()
        .unwrap_or_else(|| panic!("{path}: HEALTHCHECK NONE"));
    let url = parse(&check, &controller_dockerfile.at(instruction))
        .value("url")
        .unwrap_or_else(|| panic!("{}: no --url", controller_dockerfile.at(instruction)));
    let (host, check_port) = url_host_port(&url, &controller_dockerfile.at(instruction));
    assert_eq!(
        check_port,
        http_port,
        "{}: {url} is not EXPOSE {http_port}",
        controller_dockerfile.at(instruction)
    );
    assert!(
        ["127.0.0.1", "localhost", "[::1]"].contains(&host.as_str()),
        "{}: {url}: the check runs inside the container, so it asks loopback",
        controller_dockerfile.at(instruction)
    );

    let mut host_ports = BTreeSet::new();
    let compose = compose();
    for container in all_containers() {
        let origin = &container.origin;
        if container.is_router() {
            for p in container.ports.values() {
                assert_eq!(*p, port, "{origin}: port {p} is not the router's listening port {port} ({ROUTER_CONFIG})");
            }
            assert!(
                container.ports.values().any(|p| *p == port) || origin.starts_with(COMPOSE),
                "{origin}: no containerPort {port}"
            );
            for probe in &container.tcp_probes {
                assert_eq!(
                    resolve_port(&container, probe),
                    port,
                    "{origin}: the tcp probe is not on {port}"
                );
            }
            if !origin.starts_with(COMPOSE) {
                assert!(
                    !container.tcp_probes.is_empty(),
                    "{origin}: no tcp probe on {port}"
                );
            }
            continue;
        }
        if !container.ours() {
            continue;
        }
        let (main, checks) = our_commands(&container);
        if main.subcommand != "serve" {
            assert!(
                container.ports.is_empty() && container.http_probes.is_empty(),
                "{origin}: publishes a port or probes HTTP, but {} serves none",
                main.subcommand
            );
            continue;
        }
        let http = main
            .value("http")
            .unwrap_or_else(|| panic!("{origin}: serve without --http"));
        let listen = socket_port(&http, origin);
        assert!(
            http.starts_with("0.0.0.0:") || http.starts_with("[::]:"),
            "{origin}: --http {http} is not reachable from outside the container"
        );
        assert_eq!(
            listen, http_port,
            "{origin}: --http {http} is not the image's EXPOSE {http_port}"
        );
        assert_eq!(
            container.ports.values().copied().collect::<Vec<_>>(),
            vec![listen],
            "{origin}: the container port is not --http's {listen}"
        );
        for (argv, check) in &checks {
            let url = check
                .value("url")
                .unwrap_or_else(|| panic!("{origin}: {argv:?} without --url"));
            assert_eq!(
                url_host_port(&url, origin).1,
                listen,
                "{origin}: health check {url} is not --http's port {listen}"
            );
        }
        for (kind, _, probe_port) in &container.http_probes {
            assert_eq!(
                resolve_port(&container, probe_port),
                listen,
                "{origin}: {kind} is not on --http's port {listen}"
            );
        }
        if origin.starts_with(COMPOSE) {
            let service = origin.rsplit(' ').next().unwrap_or("");
            for mapping in compose["services"][service]["ports"]
                .as_array()
                .into_iter()
                .flatten()
            {
                let text = scalar(mapping).unwrap_or_default();
                let published = text
                    .rsplit_once(':')
                    .map_or("", |(published, _)| published)
                    .rsplit(':')
                    .next()
                    .unwrap_or("")
                    .to_owned();
                assert!(
                    host_ports.insert(published.clone()),
                    "{origin}: host port {published} is published twice"
                );
            }
        }
    }
    // Each Service reaches a container port of the pods it selects, and the router's
    // Service is the router's port.
    let objects = k8s_objects();
    let containers = k8s_containers();
    for (file, service) in objects.iter().filter(|(_, o)| o["kind"] == "Service") {
        let name = k8s_name(service);
        let selector = service["spec"]["selector"]
            .as_object()
            .cloned()
            .unwrap_or_default();
        assert!(!selector.is_empty(), "{file}: {name} selects no pod");
        let selected: Vec<&(String, Value)> = objects
            .iter()
            .filter(|(_, o)| {
                pod_spec(o).is_some()
                    && selector
                        .iter()
                        .all(|(k, v)| o["spec"]["template"]["metadata"]["labels"][k] == *v)
            })
            .collect();
        assert_eq!(
            selected.len(),
            1,
            "{file}: {name} selects {} workloads, not one",
            selected.len()
        );
        let workload = k8s_name(&selected[0].1);
        let pod_containers: Vec<&Container> = containers
            .iter()
            .filter(|c| c.origin.contains(&format!(" {workload} container ")))
            .collect();
        for service_port in service["spec"]["ports"].as_array().into_iter().flatten() {
            let target = &service_port["targetPort"];
            let target = if target.is_null() {
                &service_port["port"]
            } else {
                target
            };
            let resolved = pod_containers
                .iter()
                .find_map(|c| match target {
                    Value::String(n) => c.ports.get(n).copied(),
                    v => v
                        .as_u64()
                        .and_then(|p| c.ports.values().find(|cp| u64::from(**cp) == p).copied()),
                })
                .unwrap_or_else(|| {
                    panic!("{file}: {name} targetPort {target} is no container port of {workload}")
                });
            if pod_containers.iter().any(|c| c.is_router()) {
                assert_eq!(
                    resolved, port,
                    "{file}: {name} does not reach the router's port {port}"
                );
                assert_eq!(
                    port_number(&service_port["port"], &name),
                    port,
                    "{file}: {name} port is not {port}, the port {CLIENT_CONFIG} connects to"
                );
            }
        }
    }
}

/// A probe's port, resolving a port name through the container's ports.
fn resolve_port(container: &Container, port: &Value) -> u16 {
    match port {
        Value::String(name) => *container.ports.get(name).unwrap_or_else(|| {
            panic!(
                "{}: probe port {name} is not a named container port",
                container.origin
            )
        }),
        other => port_number(other, &container.origin),
    }
}

#[test]
fn the_images_are_the_ones_the_dockerfiles_build() {
    let built = built_images();
    assert!(!built.is_empty(), "{COMPOSE}: builds no image");
    // Every Dockerfile is built by compose, under one image name.
    for dockerfile in dockerfiles() {
        assert!(
            built.values().any(|d| *d == dockerfile.path),
            "{}: no compose service builds it",
            dockerfile.path
        );
        let runtime = dockerfile.runtime();
        assert_eq!(
            runtime.from, "debian:bookworm-slim",
            "{}: runtime base",
            dockerfile.path
        );
        let builder = &dockerfile.stages[0];
        let rust = builder.from.strip_prefix("rust:").unwrap_or_else(|| {
            panic!(
                "{}: the builder is not a rust image: {}",
                dockerfile.path, builder.from
            )
        });
        assert!(
            rust.ends_with("-bookworm"),
            "{}: builder {} is not bookworm, the runtime's glibc",
            dockerfile.path,
            builder.from
        );
        let wanted = toml_file("Cargo.toml")["workspace"]["package"]["rust-version"]
            .as_str()
            .expect("workspace rust-version")
            .to_owned();
        let version =
            |v: &str| -> Vec<u32> { v.split('.').map(|p| p.parse().unwrap_or(0)).collect() };
        assert!(
            version(rust.trim_end_matches("-bookworm")) >= version(&wanted),
            "{}: builder {} is older than the workspace's rust-version {wanted}",
            dockerfile.path,
            builder.from
        );
        image_binary(&dockerfile);
        dockerfile.user_id();
    }
    // Every image of ours that compose or Kubernetes runs is one compose builds.
    let zenoh = locked_versions("zenoh");
    assert_eq!(zenoh.len(), 1, "Cargo.lock: one zenoh, got {zenoh:?}");
    for container in all_containers() {
        if container.ours() {
            assert!(
                built.contains_key(&container.image),
                "{}: image {} is not built by {COMPOSE} ({:?})",
                container.origin,
                container.image,
                built.keys().collect::<Vec<_>>()
            );
        } else if container.is_router() {
            let tag = container.image.split(':').nth(1).unwrap_or("latest");
            assert_eq!(
                tag, zenoh[0],
                "{}: {} is not the Zenoh version the services are built with (Cargo.lock: {})",
                container.origin, container.image, zenoh[0]
            );
        } else {
            panic!(
                "{}: image {} is neither ours nor the Zenoh router",
                container.origin, container.image
            );
        }
    }
}

#[test]
fn containers_run_as_the_images_non_root_user_with_the_images_data_folder() {
    let dockerfiles = dockerfiles();
    let uids: BTreeSet<u32> = dockerfiles.iter().map(Dockerfile::user_id).collect();
    for (file, object) in k8s_objects() {
        let Some(pod) = pod_spec(&object) else {
            continue;
        };
        let name = k8s_name(&object);
        let context = &pod["securityContext"];
        assert_eq!(
            context["runAsNonRoot"], true,
            "{file}: {name}: runAsNonRoot"
        );
        let uid = context["runAsUser"].as_u64().unwrap_or(0);
        assert_ne!(uid, 0, "{file}: {name}: runAsUser");
        let uses_ours = pod["containers"].as_array().into_iter().flatten().any(|c| {
            c["image"]
                .as_str()
                .is_some_and(|i| i.starts_with(OUR_IMAGES))
        });
        if uses_ours {
            assert!(
                uids.contains(&(uid as u32)),
                "{file}: {name}: runAsUser {uid} is not the images' USER ({uids:?})"
            );
        }
        for container in pod["initContainers"]
            .as_array()
            .into_iter()
            .flatten()
            .chain(pod["containers"].as_array().into_iter().flatten())
        {
            let security = &container["securityContext"];
            let what = format!(
                "{file}: {name} container {}",
                container["name"].as_str().unwrap_or("?")
            );
            assert_eq!(
                security["readOnlyRootFilesystem"], true,
                "{what}: readOnlyRootFilesystem"
            );
            assert_eq!(
                security["allowPrivilegeEscalation"], false,
                "{what}: allowPrivilegeEscalation"
            );
            for kind in ["requests", "limits"] {
                for resource in ["cpu", "memory"] {
                    assert!(
                        container["resources"][kind][resource].is_string(),
                        "{what}: no resources.{kind}.{resource}"
                    );
                }
            }
        }
    }
    // Every namespaced object is in the crosswalk namespace.
    for (file, object) in k8s_objects() {
        let name = k8s_name(&object);
        if object["kind"] == "Namespace" {
            assert_eq!(object["metadata"]["name"], NAMESPACE, "{file}: {name}");
        } else {
            assert_eq!(
                object["metadata"]["namespace"], NAMESPACE,
                "{file}: {name}: namespace"
            );
        }
    }
}

#[test]
fn the_probes_and_checks_ask_routes_the_controller_serves() {
    let document = crosswalk_controller::http::openapi();
    let paths = document["paths"].as_object().expect("paths");
    let served = |path: &str| paths.get(path).is_some_and(|p| p.get("get").is_some());
    for container in all_containers().iter().filter(|c| c.ours()) {
        for (kind, path, _) in &container.http_probes {
            assert!(
                served(path),
                "{}: {kind} GET {path} is not a route of the controller",
                container.origin
            );
        }
        let (main, checks) = our_commands(container);
        let urls = checks.iter().filter_map(|(_, c)| c.value("url")).chain(
            (main.subcommand == "healthcheck")
                .then(|| main.value("url"))
                .flatten(),
        );
        for url in urls {
            let path = url_path(&url);
            assert!(
                served(&path),
                "{}: health check {url}: GET {path} is not a route of the controller",
                container.origin
            );
        }
    }
    for dockerfile in dockerfiles() {
        if let Some((check, instruction)) = dockerfile.healthcheck() {
            let url = parse(&check, &dockerfile.at(instruction))
                .value("url")
                .unwrap_or_default();
            assert!(
                served(&url_path(&url)),
                "{}: {url} is not a route of the controller",
                dockerfile.at(instruction)
            );
        }
    }
    // Kubernetes probes both: liveness on /healthz, readiness on /readyz.
    for container in k8s_containers()
        .iter()
        .filter(|c| c.ours() && !c.http_probes.is_empty())
    {
        let by_kind: BTreeMap<&str, &str> = container
            .http_probes
            .iter()
            .map(|(k, p, _)| (k.as_str(), p.as_str()))
            .collect();
        assert_eq!(
            by_kind.get("livenessProbe"),
            Some(&"/healthz"),
            "{}: livenessProbe",
            container.origin
        );
        assert_eq!(
            by_kind.get("readinessProbe"),
            Some(&"/readyz"),
            "{}: readinessProbe",
            container.origin
        );
    }
}

#[test]
fn the_simulator_drives_every_shard_and_waits_until_they_are_ready() {
    // Compose: `--id-prefix P` for each controller's `--vehicles P$*`, and the simulator
    // starts once every controller is healthy.
    for platform in ["compose", "kubernetes"] {
        let containers = if platform == "compose" {
            compose_containers()
        } else {
            k8s_containers()
        };
        let mut shards = BTreeMap::new();
        let mut simulators = Vec::new();
        for container in containers.iter().filter(|c| c.ours()) {
            let (main, _) = our_commands(container);
            match main.subcommand.as_str() {
                "serve" => {
                    let filter = main.value("vehicles").unwrap_or_else(|| "*".to_owned());
                    shards.insert(filter, container);
                }
                "bench" | "run" => simulators.push((container, main)),
                _ => {}
            }
        }
        assert_eq!(
            shards.len(),
            2,
            "{platform}: two controller shards, got {:?}",
            shards.keys().collect::<Vec<_>>()
        );
        assert_eq!(simulators.len(), 1, "{platform}: one simulator");
        let (simulator, parsed) = &simulators[0];
        let prefixes: BTreeSet<String> = parsed
            .values("id-prefix")
            .into_iter()
            .map(|p| format!("{p}$*"))
            .collect();
        let filters: BTreeSet<String> = shards.keys().cloned().collect();
        assert_eq!(
            prefixes, filters,
            "{}: the simulator's --id-prefix values are not the controllers' --vehicles shards",
            simulator.origin
        );
        if platform == "compose" {
            let compose = compose();
            let service = simulator.origin.rsplit(' ').next().unwrap_or("");
            for shard in shards.values() {
                let controller = shard.origin.rsplit(' ').next().unwrap_or("");
                assert_eq!(
                    compose["services"][service]["depends_on"][controller]["condition"],
                    "service_healthy",
                    "{}: does not wait for {controller} to be healthy",
                    simulator.origin
                );
                assert!(
                    !shard.check_commands.is_empty(),
                    "{}: no healthcheck to wait for",
                    shard.origin
                );
            }
            assert_eq!(
                compose["services"][service]["restart"], "no",
                "{}: restart",
                simulator.origin
            );
        } else {
            // Init containers wait on each controller's Service.
            let objects = k8s_objects();
            let waits: Vec<&Container> = containers
                .iter()
                .filter(|c| c.ours() && c.origin.contains(" container wait"))
                .collect();
            for shard in shards.values() {
                let workload = shard
                    .origin
                    .split(": ")
                    .nth(1)
                    .unwrap_or("")
                    .split(" container")
                    .next()
                    .unwrap_or("");
                let service = objects
                    .iter()
                    .find(|(_, o)| {
                        o["kind"] == "Service"
                            && o["spec"]["selector"].as_object().is_some_and(|sel| {
                                objects.iter().any(|(_, w)| {
                                    k8s_name(w) == workload
                                        && sel.iter().all(|(k, v)| {
                                            w["spec"]["template"]["metadata"]["labels"][k] == *v
                                        })
                                })
                            })
                    })
                    .unwrap_or_else(|| panic!("{}: no Service selects it", shard.origin));
                let service_name = service.1["metadata"]["name"].as_str().unwrap_or("");
                let service_port =
                    port_number(&service.1["spec"]["ports"][0]["port"], service_name);
                let waited = waits.iter().any(|w| {
                    let (parsed, _) = our_commands(w);
                    parsed.value("url").is_some_and(|url| {
                        let (host, port) = url_host_port(&url, &w.origin);
                        host.split('.').next() == Some(service_name)
                            && port == service_port
                            && url_path(&url) == "/readyz"
                    })
                });
                assert!(
                    waited,
                    "{}: no init container waits for http://{service_name}:{service_port}/readyz",
                    simulator.origin
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Secrets.

/// Every committed file under deploy/ (the git-ignored secrets folder excepted).
fn deploy_files() -> Vec<PathBuf> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let path = entry.expect("an entry").path();
            if path == root().join(SECRETS_DIR) {
                continue;
            }
            if path.is_dir() {
                walk(&path, out);
            } else {
                out.push(path);
            }
        }
    }
    let mut files = Vec::new();
    walk(&root().join("deploy"), &mut files);
    files
}

/// The users of the router's dictionary (make-secrets.sh's), with a temporary copy of the
/// script run for real: file name → content.
fn generated_secrets() -> BTreeMap<String, String> {
    let dir = std::env::temp_dir().join(format!(
        "crosswalk-deploy-secrets-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos())
    ));
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let script = dir.join("make-secrets.sh");
    std::fs::copy(root().join(MAKE_SECRETS), &script).expect("copy make-secrets.sh");
    let run = |args: &[&str]| {
        std::process::Command::new("bash")
            .arg(&script)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("{MAKE_SECRETS}: cannot run bash: {e}"))
    };
    let read_all = || -> BTreeMap<String, String> {
        std::fs::read_dir(dir.join("secrets"))
            .unwrap_or_else(|e| panic!("{MAKE_SECRETS}: wrote no secrets folder: {e}"))
            .filter_map(|e| e.ok())
            .map(|e| {
                (
                    e.file_name().to_string_lossy().into_owned(),
                    std::fs::read_to_string(e.path()).expect("a secret file"),
                )
            })
            .collect()
    };
    let first = run(&[]);
    assert!(
        first.status.success(),
        "{MAKE_SECRETS}: failed: {}",
        String::from_utf8_lossy(&first.stderr)
    );
    let generated = read_all();
    // Not overwritten without --force; replaced with it.
    let again = run(&[]);
    assert!(
        again.status.success(),
        "{MAKE_SECRETS}: a second run failed"
    );
    assert_eq!(
        read_all(),
        generated,
        "{MAKE_SECRETS}: a second run without --force changed the secrets"
    );
    let forced = run(&["--force"]);
    assert!(forced.status.success(), "{MAKE_SECRETS}: --force failed");
    let replaced = read_all();
    assert_eq!(
        replaced.keys().collect::<Vec<_>>(),
        generated.keys().collect::<Vec<_>>()
    );
    for (name, content) in &replaced {
        assert_ne!(
            Some(content),
            generated.get(name),
            "{MAKE_SECRETS}: --force kept {name}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
    replaced
}

/// The keys of the Secret `crosswalk-zenoh` as deploy/README.md tells the operator to
/// create it: key → the make-secrets.sh file it is made from.
fn documented_secret_keys() -> BTreeMap<String, String> {
    let readme = read(README);
    let command = readme
        .split("kubectl create secret generic")
        .nth(1)
        .unwrap_or_else(|| {
            panic!("{README}: no `kubectl create secret generic {K8S_SECRET}` command")
        });
    let command: String = command
        .lines()
        .take_while(|l| l.trim_end().ends_with('\\') || !l.trim().is_empty())
        .take_while(|l| !l.trim_start().starts_with("```"))
        .collect::<Vec<_>>()
        .join(" ");
    assert!(
        command.split_whitespace().next() == Some(K8S_SECRET),
        "{README}: the command creates {:?}, not {K8S_SECRET}",
        command.split_whitespace().next()
    );
    command
        .split_whitespace()
        .filter_map(|w| w.strip_prefix("--from-file="))
        .map(|spec| {
            let (key, path) = spec
                .split_once('=')
                .unwrap_or_else(|| panic!("{README}: --from-file={spec}: name the key (KEY=FILE)"));
            (key.to_owned(), path.to_owned())
        })
        .collect()
}

#[test]
fn the_routers_configuration_is_what_the_fleet_registry_makes() {
    let fleet = crosswalk_bus::acl::Registry::parse(&read(FLEET))
        .unwrap_or_else(|e| panic!("{FLEET}: {e}"));
    assert!(
        read(ROUTER_CONFIG) == fleet.router_config(FLEET),
        "{ROUTER_CONFIG} is not what {FLEET} makes: edit the registry, then run \
         `crosswalk-controller acl --fleet {FLEET} --out {ROUTER_CONFIG}`"
    );
}

#[test]
fn no_secret_is_committed_and_make_secrets_writes_the_dictionary() {
    let secrets = generated_secrets();
    let users: BTreeMap<String, String> = secrets["zenoh-users"]
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let (user, password) = l.split_once(':').unwrap_or_else(|| {
                panic!("{MAKE_SECRETS}: zenoh-users line {l:?} is not user:password")
            });
            (user.to_owned(), password.to_owned())
        })
        .collect();
    // One password for each identity the router's configuration is made for.
    let fleet = crosswalk_bus::acl::Registry::parse(&read(FLEET))
        .unwrap_or_else(|e| panic!("{FLEET}: {e}"));
    let registered: BTreeSet<&str> = fleet.user_names().collect();
    assert_eq!(
        users.keys().map(String::as_str).collect::<BTreeSet<_>>(),
        registered,
        "{MAKE_SECRETS}: the dictionary's users are not {FLEET}'s identities"
    );
    for (user, password) in &users {
        let file = format!("zenoh-{user}-password");
        assert_eq!(
            secrets.get(&file).map(|p| p.trim()),
            Some(password.as_str()),
            "{MAKE_SECRETS}: {file} is not {user}'s password in zenoh-users"
        );
        assert!(
            password.len() >= 24 && password.chars().all(|c| c.is_ascii_alphanumeric()),
            "{MAKE_SECRETS}: {user}'s password is short or has characters a dictionary or shell could mangle"
        );
    }
    // Nothing committed under deploy/ is a private key or holds a password dictionary.
    for file in deploy_files() {
        let rel = repo_relative(&file);
        let Ok(text) = std::fs::read_to_string(&file) else {
            continue;
        };
        for (i, line) in text.lines().enumerate() {
            assert!(
                !(line.contains("-----BEGIN") && line.contains("PRIVATE KEY")),
                "{rel}:{}: a private key is committed",
                i + 1
            );
            let entry = line.trim().split_once(':').filter(|(user, password)| {
                users.contains_key(*user)
                    && !password.is_empty()
                    && !password.contains(char::is_whitespace)
                    && password.chars().all(|c| c.is_ascii_alphanumeric())
            });
            assert!(
                entry.is_none(),
                "{rel}:{}: looks like a password dictionary entry",
                i + 1
            );
        }
        for password in users.values() {
            assert!(
                !text.contains(password.as_str()),
                "{rel}: holds a generated password"
            );
        }
    }
    // The secrets folder is ignored by git and by the image builds.
    let ignored = |file: &str| {
        read(file)
            .lines()
            .any(|l| l.trim().trim_matches('/') == SECRETS_DIR)
    };
    assert!(
        ignored(".gitignore"),
        ".gitignore: {SECRETS_DIR} is not ignored"
    );
    assert!(
        ignored(".dockerignore"),
        ".dockerignore: {SECRETS_DIR} is not left out of the build context"
    );
    // The README's Secret is made from these files.
    for (key, path) in documented_secret_keys() {
        let name = path
            .strip_prefix(&format!("{SECRETS_DIR}/"))
            .unwrap_or_else(|| {
                panic!("{README}: --from-file={key}={path}: not a file of {SECRETS_DIR}")
            });
        assert!(
            secrets.contains_key(name),
            "{README}: --from-file={key}={path}: {MAKE_SECRETS} writes no {name}"
        );
    }
}

#[test]
fn every_secret_a_service_is_given_is_mounted_where_it_looks() {
    let documented = documented_secret_keys();
    let generated: BTreeSet<String> = [
        "zenoh-users",
        "zenoh-controller-password",
        "zenoh-simulator-password",
    ]
    .map(String::from)
    .into();
    let router = zenoh_config(&root().join(ROUTER_CONFIG), ROUTER_CONFIG);
    let dictionary = config_value(&router, "transport/auth/usrpwd/dictionary_file");
    let dictionary = dictionary
        .as_str()
        .unwrap_or_else(|| panic!("{ROUTER_CONFIG}: no transport.auth.usrpwd.dictionary_file"))
        .to_owned();
    let check = |container: &Container, path: &str, wanted_file: &str| match container.resolve(path)
    {
        Resolved::ComposeSecret { name, file } => {
            assert_eq!(
                file,
                format!("{SECRETS_DIR}/{wanted_file}"),
                "{}: {path} is compose secret {name} from {file}, not {SECRETS_DIR}/{wanted_file}",
                container.origin
            );
        }
        Resolved::Key {
            kind: "Secret",
            name,
            key,
        } => {
            assert_eq!(
                name, K8S_SECRET,
                "{}: {path} is from Secret {name}",
                container.origin
            );
            let made_from = documented.get(&key).unwrap_or_else(|| {
                panic!("{}: {path} is key {key} of {K8S_SECRET}, which {README}'s command does not create", container.origin)
            });
            assert_eq!(
                made_from,
                &format!("{SECRETS_DIR}/{wanted_file}"),
                "{}: {path} is key {key}, made from {made_from}",
                container.origin
            );
        }
        other => panic!("{}: {path} is not a secret: {other:?}", container.origin),
    };
    let mut checked = 0;
    for container in all_containers() {
        if container.is_router() {
            check(&container, &dictionary, "zenoh-users");
            checked += 1;
            continue;
        }
        let (main, _) = our_commands(&container);
        let Some(file) = main.value("zenoh-password-file") else {
            assert!(
                !joins_the_bus(&main),
                "{}: {} joins Zenoh without --zenoh-password-file",
                container.origin,
                main.subcommand
            );
            continue;
        };
        let user = main.value("zenoh-user").unwrap_or_else(|| {
            panic!(
                "{}: --zenoh-password-file without --zenoh-user",
                container.origin
            )
        });
        let wanted = format!("zenoh-{user}-password");
        assert!(
            generated.contains(&wanted),
            "{}: user {user} has no password file of make-secrets.sh",
            container.origin
        );
        check(&container, &file, &wanted);
        checked += 1;
    }
    assert!(checked >= 8, "expected the router, two controllers and the simulator in compose and Kubernetes, checked {checked}");
}

/// The sharded study: an Indexed Job whose pods each run their part of one study into a
/// shared claim (`--shards N`, N the Job's completions), and a merge that waits on the
/// same claim for the parts that Job writes.
#[test]
fn the_sharded_study_job_runs_every_part_and_merges_them_from_a_shared_claim() {
    let objects = k8s_objects();
    let containers = k8s_containers();
    let job = |name: &str| {
        objects
            .iter()
            .map(|(_, o)| o)
            .find(|o| o["kind"] == "Job" && o["metadata"]["name"] == name)
            .unwrap_or_else(|| panic!("{STUDY_KUSTOMIZATION}: no Job {name}"))
    };
    let container_of = |name: &str| {
        let origin = format!("Job/{name} container");
        containers
            .iter()
            .find(|c| c.origin.contains(&origin))
            .unwrap_or_else(|| panic!("Job {name}: no container"))
    };
    // The claim a path is on, in a container.
    let claim_of = |container: &Container, path: &str| -> String {
        container
            .mounts
            .iter()
            .filter(|m| path.starts_with(&m.target) && !m.read_only)
            .max_by_key(|m| m.target.len())
            .and_then(|m| match &m.source {
                Source::Claim(name) => Some(name.clone()),
                _ => None,
            })
            .unwrap_or_else(|| {
                panic!(
                    "{}: {path} is not on a writable PersistentVolumeClaim",
                    container.origin
                )
            })
    };

    let parts = job("fleet-sim-study");
    let spec = &parts["spec"];
    assert_eq!(spec["completionMode"], "Indexed", "fleet-sim-study");
    let completions = spec["completions"].as_u64().expect("completions");
    assert!(spec["parallelism"].as_u64().unwrap_or(1) <= completions);
    let part = container_of("fleet-sim-study");
    let (study, _) = our_commands(part);
    assert_eq!(study.subcommand, "study", "{}", part.origin);
    assert_eq!(
        study.value("shards"),
        Some(completions.to_string()),
        "{}: --shards is not the Job's completions",
        part.origin
    );
    let out = study.value("out").expect("study --out");
    let claim = claim_of(part, &out);

    let merge = container_of("fleet-sim-study-merge");
    let (merged, _) = our_commands(merge);
    assert_eq!(merged.subcommand, "merge", "{}", merge.origin);
    assert_eq!(
        merged.value("parts"),
        Some(out.clone()),
        "{}: --parts is not where the parts go",
        merge.origin
    );
    assert_eq!(
        claim_of(merge, &out),
        claim,
        "the merge reads another claim"
    );
    let merged_out = merged.value("out").expect("merge --out");
    assert_eq!(claim_of(merge, &merged_out), claim);
    let wait: f64 = merged
        .value("wait-s")
        .and_then(|w| w.parse().ok())
        .unwrap_or(0.0);
    assert!(
        wait > 0.0,
        "{}: the merge starts with the parts and must wait for them (--wait-s)",
        merge.origin
    );
    let pvc = objects
        .iter()
        .map(|(_, o)| o)
        .find(|o| o["kind"] == "PersistentVolumeClaim" && o["metadata"]["name"] == claim.as_str())
        .unwrap_or_else(|| panic!("no PersistentVolumeClaim {claim}"));
    assert!(
        strings(&pvc["spec"]["accessModes"], "accessModes").contains(&"ReadWriteMany".to_owned()),
        "{claim}: pods on several nodes write it: ReadWriteMany"
    );
}
