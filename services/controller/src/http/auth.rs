//! Bearer tokens for the operator API.
//!
//! Writes (and reading the audit log) need `Authorization: Bearer <token>`; so do the
//! other reads (vehicles, rules, parameters, metrics) when the controller runs with
//! `--api-reads-need-token`, while health, readiness and the API document stay open for
//! probes. Tokens come
//! from a file ([`Tokens::from_file`], [`Tokens::parse`]) or an environment variable's
//! value ([`Tokens::from_env_value`]); each has a name, which the audit log records as
//! the actor, and scopes ([`Scope`]): what it may do. A token without the scope a
//! request needs gets 403 `insufficient_scope` naming the scope. With no token
//! configured the API refuses every write: an operator must choose a secret before
//! anyone can change what the vehicles do.
//!
//! # Formats
//!
//! File: one entry per line, `name:scopes:token`, `name:token` or a bare `token` (named
//! `token-N`, N counting entries from 1); `scopes` is one or more of `read`,
//! `rules.write`, `params.write` and `audit.read` joined by `+`, or `all`; an entry
//! without scopes has all of them. The scopes are independent: a token for a dashboard
//! is `read`, one for an operator who edits rules behind `--api-reads-need-token` is
//! `read+rules.write`. Blank lines and lines starting with `#` are ignored (there are no
//! trailing comments: `#` may be part of a token). Environment value: the same entries
//! separated by commas.
//!
//! A token is [`MIN_TOKEN_LEN`] to [`MAX_TOKEN_LEN`] printable ASCII characters without
//! spaces, commas or colons (e.g. `openssl rand -hex 32`); a name is 1 to
//! [`MAX_NAME_LEN`] characters of `A-Z a-z 0-9 . _ - @`. Names and tokens must be unique.
//! Error messages name the line or entry, never the token.

use std::fmt;
use std::path::{Path, PathBuf};

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};

use super::error::{ApiError, BEARER_CHALLENGE, BEARER_INVALID_REQUEST};
use super::ApiState;

/// Shortest token accepted: 16 characters of a random hex string are 64 bits, the
/// least that resists guessing over the network.
pub const MIN_TOKEN_LEN: usize = 16;
/// Longest token accepted.
pub const MAX_TOKEN_LEN: usize = 1024;
/// Longest token name (the audit actor) accepted.
pub const MAX_NAME_LEN: usize = 64;

/// The configured API tokens. `Debug` shows the names only.
#[derive(Clone, Default)]
pub struct Tokens {
    entries: Vec<Entry>,
}

#[derive(Clone)]
struct Entry {
    name: String,
    scopes: Scopes,
    secret: Box<[u8]>,
}

/// What a token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Scope {
    /// Read the vehicles, the rules, the parameters and the metrics, when the controller
    /// runs with `--api-reads-need-token` (else anyone may).
    Read,
    /// Set states' rules and remove their overrides (`PUT /v1/rules/{state}`, `DELETE
    /// /v1/rules/{state}/override`).
    RulesWrite,
    /// Replace the controller parameters (`PUT /v1/params`).
    ParamsWrite,
    /// Read the audit log (`GET /v1/audit`).
    AuditRead,
}

impl Scope {
    pub const ALL: [Scope; 4] = [
        Scope::Read,
        Scope::RulesWrite,
        Scope::ParamsWrite,
        Scope::AuditRead,
    ];

    /// The scope's name in a token file.
    pub fn as_str(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::RulesWrite => "rules.write",
            Scope::ParamsWrite => "params.write",
            Scope::AuditRead => "audit.read",
        }
    }

    fn parse(text: &str) -> Option<Scope> {
        Scope::ALL.into_iter().find(|scope| scope.as_str() == text)
    }

    fn bit(self) -> u8 {
        1 << (self as u8)
    }

    /// The `WWW-Authenticate` challenge of a token that lacks this scope (RFC 6750).
    fn challenge(self) -> &'static str {
        match self {
            Scope::Read => {
                "Bearer realm=\"crosswalk\", error=\"insufficient_scope\", scope=\"read\""
            }
            Scope::RulesWrite => {
                "Bearer realm=\"crosswalk\", error=\"insufficient_scope\", scope=\"rules.write\""
            }
            Scope::ParamsWrite => {
                "Bearer realm=\"crosswalk\", error=\"insufficient_scope\", scope=\"params.write\""
            }
            Scope::AuditRead => {
                "Bearer realm=\"crosswalk\", error=\"insufficient_scope\", scope=\"audit.read\""
            }
        }
    }
}

/// A set of [`Scope`]s.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Scopes(u8);

impl Scopes {
    pub const ALL: Scopes = Scopes(0b1111);

    pub fn contains(self, scope: Scope) -> bool {
        self.0 & scope.bit() != 0
    }

    /// `rules.write+params.write`, or `all`.
    fn parse(text: &str) -> Result<Scopes, String> {
        if text == "all" {
            return Ok(Scopes::ALL);
        }
        let mut bits = 0;
        for part in text.split('+') {
            let scope = Scope::parse(part).ok_or_else(|| {
                // A part as long as a token may be one, put where the scopes go: it is
                // never echoed.
                let named = if part.len() < MIN_TOKEN_LEN {
                    format!("{part:?} is not a scope")
                } else {
                    "an unknown scope".to_owned()
                };
                format!(
                    "{named} (the scopes are read, rules.write, params.write, audit.read, or all)"
                )
            })?;
            bits |= scope.bit();
        }
        Ok(Scopes(bits))
    }

    fn names(self) -> String {
        let names: Vec<&str> = Scope::ALL
            .into_iter()
            .filter(|s| self.contains(*s))
            .map(Scope::as_str)
            .collect();
        names.join("+")
    }
}

/// The tokens in force, replaced whole when the operator rotates them (SIGHUP): a
/// request checks its token against the set in force when it arrives.
pub type TokenSource = crate::live::Live<Tokens>;

/// A token file or value that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum TokensError {
    #[error("API token file {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// `origin` is the file (with its line) or "environment entry N".
    #[error("API tokens, {origin}: {message}")]
    Invalid { origin: String, message: String },
}

impl fmt::Debug for Tokens {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Tokens")
            .field(
                "names",
                &self.entries.iter().map(|e| &e.name).collect::<Vec<_>>(),
            )
            .finish()
    }
}

impl Tokens {
    /// No tokens: every write is refused.
    pub fn none() -> Tokens {
        Tokens::default()
    }

    /// Parses the file format (see the module documentation).
    pub fn parse(text: &str) -> Result<Tokens, TokensError> {
        Tokens::parse_entries(text.lines().enumerate().filter_map(|(i, line)| {
            let line = line.trim();
            (!line.is_empty() && !line.starts_with('#')).then(|| (format!("line {}", i + 1), line))
        }))
    }

    /// Parses an environment variable's value: entries separated by commas.
    pub fn from_env_value(value: &str) -> Result<Tokens, TokensError> {
        Tokens::parse_entries(
            value
                .split(',')
                .map(str::trim)
                .filter(|entry| !entry.is_empty())
                .enumerate()
                .map(|(i, entry)| (format!("environment entry {}", i + 1), entry)),
        )
    }

    /// Reads and parses a token file. On Unix, a file that others can read is accepted
    /// but logged as a warning: the tokens grant write access to every vehicle's rules.
    pub fn from_file(path: &Path) -> Result<Tokens, TokensError> {
        let text = std::fs::read_to_string(path).map_err(|source| TokensError::Io {
            path: path.to_owned(),
            source,
        })?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            if let Ok(meta) = std::fs::metadata(path) {
                if meta.permissions().mode() & 0o077 != 0 {
                    tracing::warn!(
                        path = %path.display(),
                        "the API token file is readable by other users; chmod 600 it"
                    );
                }
            }
        }
        Tokens::parse(&text).map_err(|err| match err {
            TokensError::Invalid { origin, message } => TokensError::Invalid {
                origin: format!("{} {origin}", path.display()),
                message,
            },
            other => other,
        })
    }

    /// Adds `other`'s tokens to these (e.g. a file's and the environment's); names and
    /// tokens must stay unique.
    pub fn merged(mut self, other: Tokens) -> Result<Tokens, TokensError> {
        for entry in other.entries {
            self.check_unique(&entry, &format!("token {:?}", entry.name))?;
            self.entries.push(entry);
        }
        Ok(self)
    }

    fn parse_entries<'a>(
        entries: impl Iterator<Item = (String, &'a str)>,
    ) -> Result<Tokens, TokensError> {
        let mut tokens = Tokens::none();
        for (origin, text) in entries {
            let invalid = |message: String| TokensError::Invalid {
                origin: origin.clone(),
                message,
            };
            // Neither names nor tokens hold a colon, so the parts are unambiguous.
            let parts: Vec<&str> = text.split(':').map(str::trim).collect();
            let (name, scopes, secret) = match parts[..] {
                [secret] => (
                    format!("token-{}", tokens.entries.len() + 1),
                    Scopes::ALL,
                    secret,
                ),
                [name, secret] => (name.to_owned(), Scopes::ALL, secret),
                [name, scopes, secret] => (
                    name.to_owned(),
                    Scopes::parse(scopes).map_err(&invalid)?,
                    secret,
                ),
                _ => {
                    return Err(invalid(
                        "an entry is name:scopes:token, name:token or token".to_owned(),
                    ))
                }
            };
            check_name(&name).map_err(&invalid)?;
            check_secret(secret).map_err(&invalid)?;
            let entry = Entry {
                name,
                scopes,
                secret: secret.as_bytes().into(),
            };
            tokens.check_unique(&entry, &origin)?;
            tokens.entries.push(entry);
        }
        Ok(tokens)
    }

    fn check_unique(&self, entry: &Entry, origin: &str) -> Result<(), TokensError> {
        for existing in &self.entries {
            let message = if existing.name == entry.name {
                format!("the name {:?} is used twice", entry.name)
            } else if existing.secret == entry.secret {
                format!(
                    "the token of {:?} is the same as that of {:?}",
                    entry.name, existing.name
                )
            } else {
                continue;
            };
            return Err(TokensError::Invalid {
                origin: origin.to_owned(),
                message,
            });
        }
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// The token names, in order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|e| e.name.as_str())
    }

    /// The name and scopes of the token equal to `presented`, compared in constant time:
    /// every configured token is compared, each over its whole length, so the time taken
    /// does not tell an attacker how much of a guess was right, or which token it was
    /// near.
    pub fn authenticate(&self, presented: &[u8]) -> Option<(&str, Scopes)> {
        let mut found = None;
        for entry in &self.entries {
            if constant_time_eq(&entry.secret, presented) {
                found = Some((entry.name.as_str(), entry.scopes));
            }
        }
        found
    }
}

fn check_name(name: &str) -> Result<(), String> {
    let ok_char = |c: char| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-' | '@');
    if name.is_empty() {
        Err("the name before ':' is empty".into())
    } else if name.len() > MAX_NAME_LEN {
        Err(format!("the name is longer than {MAX_NAME_LEN} characters"))
    } else if !name.chars().all(ok_char) {
        Err(format!(
            "the name {:?} may only hold A-Z a-z 0-9 . _ - @",
            name.chars().take(MAX_NAME_LEN).collect::<String>()
        ))
    } else {
        Ok(())
    }
}

fn check_secret(secret: &str) -> Result<(), String> {
    if secret.len() < MIN_TOKEN_LEN {
        Err(format!(
            "the token is shorter than {MIN_TOKEN_LEN} characters (use e.g. `openssl rand -hex 32`)"
        ))
    } else if secret.len() > MAX_TOKEN_LEN {
        Err(format!(
            "the token is longer than {MAX_TOKEN_LEN} characters"
        ))
    } else if !secret
        .bytes()
        .all(|b| b.is_ascii_graphic() && b != b',' && b != b':')
    {
        Err("the token may only hold printable ASCII without spaces, commas or colons".into())
    } else {
        Ok(())
    }
}

/// Compares two byte strings in time that depends only on their lengths.
fn constant_time_eq(expected: &[u8], presented: &[u8]) -> bool {
    let mut diff = u8::from(expected.len() != presented.len());
    for (i, &byte) in expected.iter().enumerate() {
        // Compare against the presented byte at the same place, or against a byte that
        // differs if the presented token is shorter: the loop runs over the whole
        // expected token either way.
        let other = presented.get(i).copied().unwrap_or(!byte);
        diff |= byte ^ other;
    }
    std::hint::black_box(diff) == 0
}

/// What a request needs its token to grant.
pub trait Needs {
    const SCOPE: Scope;
}

/// [`Scope::RulesWrite`].
pub struct RulesWrite;
/// [`Scope::ParamsWrite`].
pub struct ParamsWrite;
/// [`Scope::AuditRead`].
pub struct AuditRead;

impl Needs for RulesWrite {
    const SCOPE: Scope = Scope::RulesWrite;
}
impl Needs for ParamsWrite {
    const SCOPE: Scope = Scope::ParamsWrite;
}
impl Needs for AuditRead {
    const SCOPE: Scope = Scope::AuditRead;
}

/// A request that reads the fleet, the rules, the parameters or the metrics: let through
/// unless the controller runs with `--api-reads-need-token`, and then only with a token
/// that grants [`Scope::Read`].
#[derive(Debug, Clone, Copy)]
pub struct Reader;

impl FromRequestParts<ApiState> for Reader {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &ApiState) -> Result<Self, ApiError> {
        if state.reads_need_token {
            authorize(&state.tokens.current(), &parts.headers, Scope::Read)?;
        }
        Ok(Reader)
    }
}

/// The authenticated caller of a request whose token grants `N`'s scope: the token's
/// name (the audit actor).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Actor<N>(pub String, pub(crate) std::marker::PhantomData<N>);

impl<N: Needs + Send + Sync> FromRequestParts<ApiState> for Actor<N> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &ApiState) -> Result<Self, ApiError> {
        let tokens = state.tokens.current();
        authorize(&tokens, &parts.headers, N::SCOPE)
            .map(|name| Actor(name.to_owned(), std::marker::PhantomData))
    }
}

/// Checks a request's bearer token: 403 if no token is configured at all, 401 (with a
/// `WWW-Authenticate` challenge) without or with a malformed `Authorization` header, 403
/// for a token that is not configured, and 403 `insufficient_scope` (naming the scope,
/// with the challenge RFC 6750 gives it) for one that does not grant `needed`.
pub fn authorize<'t>(
    tokens: &'t Tokens,
    headers: &HeaderMap,
    needed: Scope,
) -> Result<&'t str, ApiError> {
    if tokens.is_empty() {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "no_tokens_configured",
            "writes are disabled: no API token is configured on this controller (give it a \
             token file or token environment variable and restart it)",
        ));
    }
    let Some(value) = headers.get(header::AUTHORIZATION) else {
        return Err(ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "this request needs an API token: send Authorization: Bearer <token>",
        )
        .with_challenge(BEARER_CHALLENGE));
    };
    let malformed = || {
        ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "the Authorization header must be Bearer <token>",
        )
        .with_challenge(BEARER_INVALID_REQUEST)
    };
    let value = value.as_bytes();
    let (scheme, rest) = value
        .iter()
        .position(|&b| b == b' ')
        .map(|at| value.split_at(at))
        .ok_or_else(malformed)?;
    if !scheme.eq_ignore_ascii_case(b"bearer") {
        return Err(malformed());
    }
    let presented = rest.trim_ascii();
    if presented.is_empty() {
        return Err(malformed());
    }
    let (name, scopes) = tokens.authenticate(presented).ok_or_else(|| {
        tracing::warn!("operator API request with a token that is not configured");
        ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            "the API token is not one this controller accepts",
        )
    })?;
    if !scopes.contains(needed) {
        tracing::warn!(
            token = name,
            scope = needed.as_str(),
            "operator API request outside its token's scopes"
        );
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "insufficient_scope",
            format!(
                "this request needs the {} scope; the token {name:?} has {}",
                needed.as_str(),
                scopes.names()
            ),
        )
        .with_scope(needed.as_str())
        .with_challenge(needed.challenge()));
    }
    Ok(name)
}

#[cfg(test)]
mod tests {
    use super::*;

    const A: &str = "aaaaaaaaaaaaaaaa1";
    const B: &str = "bbbbbbbbbbbbbbbb2";

    #[test]
    fn file_format_names_bare_tokens_and_skips_comments() {
        let tokens = Tokens::parse(&format!("# operators\n\nalice:{A}\n  {B}  \n")).unwrap();
        assert_eq!(tokens.names().collect::<Vec<_>>(), ["alice", "token-2"]);
        assert_eq!(
            tokens.authenticate(A.as_bytes()),
            Some(("alice", Scopes::ALL))
        );
        assert_eq!(
            tokens.authenticate(B.as_bytes()),
            Some(("token-2", Scopes::ALL))
        );
        assert_eq!(tokens.authenticate(b"aaaaaaaaaaaaaaaa"), None);
        assert_eq!(tokens.authenticate(b""), None);
    }

    #[test]
    fn an_entry_names_its_scopes() {
        let tokens = Tokens::parse(&format!(
            "ops:rules.write+params.write:{A}\nauditor:audit.read:{B}\nroot:all:ccccccccccccccccc3"
        ))
        .unwrap();
        let (_, ops) = tokens.authenticate(A.as_bytes()).unwrap();
        assert!(ops.contains(Scope::RulesWrite) && ops.contains(Scope::ParamsWrite));
        assert!(!ops.contains(Scope::AuditRead));
        let (_, auditor) = tokens.authenticate(B.as_bytes()).unwrap();
        assert_eq!(auditor.names(), "audit.read");
        let (_, root) = tokens.authenticate(b"ccccccccccccccccc3").unwrap();
        assert_eq!(root, Scopes::ALL);
        for bad in [
            format!("ops:rules.read:{A}"),
            format!("ops::{A}"),
            format!("ops:rules.write+:{A}"),
            format!("a:b:c:{A}"),
            // The token where the scopes go, and the scopes where the token goes.
            format!("ops:{A}:rules.write"),
        ] {
            let err = Tokens::parse(&bad).unwrap_err().to_string();
            assert!(err.contains("line 1"), "{bad}: {err}");
            assert!(!err.contains("aaaaaaaaaaaaaaaa"), "{err}");
        }
        let env = Tokens::from_env_value(&format!("ci:params.write:{A},{B}")).unwrap();
        assert_eq!(
            env.authenticate(A.as_bytes()).unwrap().1.names(),
            "params.write"
        );
    }

    #[test]
    fn env_value_is_comma_separated() {
        let tokens = Tokens::from_env_value(&format!("{A}, ci:{B},")).unwrap();
        assert_eq!(tokens.names().collect::<Vec<_>>(), ["token-1", "ci"]);
    }

    #[test]
    fn bad_entries_are_refused_without_echoing_the_token() {
        for text in [
            "short",
            "bad name:aaaaaaaaaaaaaaaaaaaa",
            &format!("{A}\n{A}"),
            &format!("x:{A}\nx:{B}"),
            ":aaaaaaaaaaaaaaaaaaaa",
        ] {
            let err = Tokens::parse(text).unwrap_err().to_string();
            assert!(!err.contains("aaaaaaaaaaaaaaaa"), "{err}");
        }
        let merged = Tokens::parse(&format!("a:{A}"))
            .unwrap()
            .merged(Tokens::parse(&format!("b:{A}")).unwrap());
        assert!(merged.is_err());
    }

    #[test]
    fn debug_shows_names_only() {
        let tokens = Tokens::parse(&format!("alice:{A}")).unwrap();
        let text = format!("{tokens:?}");
        assert!(text.contains("alice") && !text.contains(A));
    }

    #[test]
    fn constant_time_eq_is_equality() {
        assert!(constant_time_eq(b"abc", b"abc"));
        assert!(!constant_time_eq(b"abc", b"abd"));
        assert!(!constant_time_eq(b"abc", b"ab"));
        assert!(!constant_time_eq(b"abc", b"abcd"));
        assert!(!constant_time_eq(b"\xff", b""));
    }
}
