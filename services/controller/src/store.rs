//! The durable store behind the operator API: per-state rule overrides, the controller
//! parameters, and an audit log of every change, in one SQLite database
//! (`<data-dir>/crosswalk.sqlite3`).
//!
//! # Durability
//!
//! An acknowledged write must survive `kill -9` and power loss, so the database runs in
//! WAL mode with `synchronous=FULL`: every commit fsyncs the write-ahead log before
//! [`Store::put_rule`] and friends return. Each write (the row and its audit entry) is
//! one `BEGIN IMMEDIATE` transaction, so a crash leaves either both or neither, and the
//! revision check and the write cannot interleave with another writer (a second
//! controller instance or an operator's `sqlite3` shell on the same file).
//!
//! # Revisions
//!
//! A single global counter (`meta.revision`) is bumped by every write; the new value is
//! the write's revision and is stored on the row it wrote and on its audit entry, so
//! revisions are strictly increasing across rules and params and can serve as ETags.
//! A state without an override is at [`SHIPPED_REVISION`] (0): its effective rule is the
//! shipped row, which no write has touched. Params that were never stored are also at
//! revision 0. Deleting an override therefore puts the state back at revision 0; that is
//! sound for `If-Match`, because a client holding ETag 0 saw the shipped rule, and that
//! is again the state's content.
//!
//! # Validation
//!
//! Rules and params are validated before they are written ([`StoreError::Invalid`]), and
//! everything read back is parsed and validated again: a row that fails is reported as
//! [`StoreError::Corrupt`] naming the row, never a panic and never silently skipped, so a
//! damaged database stops the service instead of driving with a rule nobody chose.
//! Writes that need the previous row (for the audit log) refuse to overwrite a corrupt
//! one for the same reason; repair such a row by hand (see [`StoreError::Corrupt`]).

use std::collections::BTreeMap;
use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{Connection, OptionalExtension, Transaction, TransactionBehavior};
use serde::Serialize;

use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{ControllerParams, RightOfWayRule};

/// The database file inside the data directory.
pub const DB_FILE_NAME: &str = "crosswalk.sqlite3";

/// The revision of a state without an override (its shipped row) and of params that were
/// never stored. Real writes start at 1.
pub const SHIPPED_REVISION: u64 = 0;

/// Largest page [`Store::audit`] returns; larger limits are clamped so one request cannot
/// pull the whole log into memory.
pub const MAX_AUDIT_PAGE: usize = 1000;

/// Longest actor name accepted, bytes.
pub const MAX_ACTOR_LEN: usize = 256;

/// How long a write waits for another connection's lock before failing with `SQLITE_BUSY`.
/// Writes are tiny, so a lock held longer than this means something is stuck.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(5);

/// The `action` column of audit entries.
pub mod action {
    /// A rule override was written (`target` = `rules/<STATE>`).
    pub const PUT_RULE: &str = "put_rule";
    /// A rule override was removed, restoring the shipped row (`target` = `rules/<STATE>`).
    pub const DELETE_RULE: &str = "delete_rule";
    /// The controller parameters were written (`target` = `params`).
    pub const PUT_PARAMS: &str = "put_params";

    /// The operator API scope a token needs for `action`, which the token that made an
    /// entry therefore held (`None`: an action this version does not know).
    pub fn scope(action: &str) -> Option<&'static str> {
        match action {
            PUT_RULE | DELETE_RULE => Some("rules.write"),
            PUT_PARAMS => Some("params.write"),
            _ => None,
        }
    }
}

/// The `target` of params audit entries.
pub const PARAMS_TARGET: &str = "params";

/// The `target` of a state's audit entries: the operator API path, `rules/<STATE>`.
pub fn rule_target(code: StateCode) -> String {
    format!("rules/{code}")
}

/// Schema migrations, in order: `MIGRATIONS[i]` takes `user_version` from `i` to `i + 1`.
/// Append only; never edit a shipped entry.
const MIGRATIONS: &[&str] = &[
    // Version 1.
    "
    CREATE TABLE meta (
        id INTEGER PRIMARY KEY CHECK (id = 1),
        revision INTEGER NOT NULL CHECK (revision >= 0)
    ) STRICT;
    INSERT INTO meta (id, revision) VALUES (1, 0);

    CREATE TABLE rule_overrides (
        state_code TEXT PRIMARY KEY,
        rule_json TEXT NOT NULL,
        revision INTEGER NOT NULL,
        updated_at_ns INTEGER NOT NULL,
        updated_by TEXT NOT NULL
    ) STRICT;

    CREATE TABLE params (
        id INTEGER PRIMARY KEY CHECK (id = 1),
        params_json TEXT NOT NULL,
        revision INTEGER NOT NULL,
        updated_at_ns INTEGER NOT NULL,
        updated_by TEXT NOT NULL
    ) STRICT;

    CREATE TABLE audit (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        at_ns INTEGER NOT NULL,
        actor TEXT NOT NULL,
        action TEXT NOT NULL,
        target TEXT NOT NULL,
        before_json TEXT,
        after_json TEXT,
        revision INTEGER NOT NULL
    ) STRICT;
    ",
];

/// The newest schema version this build reads and writes.
pub const SCHEMA_VERSION: i64 = MIGRATIONS.len() as i64;

/// Why a store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The data directory could not be created or synced.
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    /// SQLite failed (I/O error, disk full, lock held past [`BUSY_TIMEOUT`], not a
    /// database file, ...).
    #[error("sqlite: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The caller's expected revision is stale; nothing was written.
    #[error("revision conflict: the current revision is {current}")]
    Conflict { current: u64 },
    /// The caller's value (rule, params, actor, time) was refused; nothing was written.
    /// The message names the field.
    #[error("invalid: {0}")]
    Invalid(String),
    /// The state code is not in the shipped table (50 states and DC).
    #[error("{0} is not a state of the shipped rule table")]
    UnknownState(StateCode),
    /// A stored value does not parse or validate. `what` names the table and row; fix
    /// or delete that row by hand (e.g. `sqlite3 crosswalk.sqlite3 "DELETE FROM
    /// rule_overrides WHERE state_code = 'CA'"` restores the shipped rule).
    #[error("corrupt database: {what}")]
    Corrupt { what: String },
    /// The database was written by a newer build; opening it could misread or damage it.
    #[error("database schema version {found} is newer than this build supports ({supported}); refusing to open it (upgrade the controller or point --data-dir elsewhere)")]
    NewerSchema { found: i64, supported: i64 },
    /// SQLite did not accept a setting the durability guarantees depend on (e.g. WAL on a
    /// file system without shared memory).
    #[error("PRAGMA {pragma}: wanted {wanted}, SQLite reports {found}")]
    Pragma {
        pragma: &'static str,
        wanted: &'static str,
        found: String,
    },
}

fn corrupt(what: impl Into<String>) -> StoreError {
    StoreError::Corrupt { what: what.into() }
}

/// A stored value and the revision that wrote it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Versioned<T> {
    pub value: T,
    pub revision: u64,
}

/// Everything the store holds, read in one snapshot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StoredConfig {
    /// Overrides by state; a state absent here uses its shipped row at
    /// [`SHIPPED_REVISION`].
    pub rules: BTreeMap<StateCode, Versioned<RightOfWayRule>>,
    /// The stored params, if any were ever written; `None` means the service's defaults
    /// at revision 0.
    pub params: Option<Versioned<ControllerParams>>,
    /// The global revision: that of the newest write (0 for a new store).
    pub revision: u64,
}

impl StoredConfig {
    /// The revision of a state's effective rule: its override's, or [`SHIPPED_REVISION`].
    pub fn rule_revision(&self, code: StateCode) -> u64 {
        self.rules
            .get(&code)
            .map_or(SHIPPED_REVISION, |stored| stored.revision)
    }

    /// The revision of the params: the stored row's, or [`SHIPPED_REVISION`].
    pub fn params_revision(&self) -> u64 {
        self.params
            .as_ref()
            .map_or(SHIPPED_REVISION, |stored| stored.revision)
    }
}

/// One audit log entry: who changed what, when, from what to what.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AuditEntry {
    /// Increasing with time; pass the last one seen as `before_id` to page back.
    pub id: i64,
    /// The caller's clock at the write, ns since the Unix epoch.
    pub at_ns: u64,
    pub actor: String,
    /// One of the [`action`] constants.
    pub action: String,
    /// The scope under which the actor's token made the change ([`action::scope`]).
    pub scope: Option<&'static str>,
    /// `rules/<STATE>` or `params`.
    pub target: String,
    /// The revision the write created.
    pub revision: u64,
    /// The effective value before the write (a state's shipped rule if it had no
    /// override; `None` for params never stored before).
    pub before: Option<serde_json::Value>,
    /// The effective value after the write (the shipped rule after a delete).
    pub after: Option<serde_json::Value>,
}

/// The store: one SQLite connection. Not `Sync`; the service wraps it in a mutex and
/// calls it from a blocking task.
#[derive(Debug)]
pub struct Store {
    conn: Connection,
    path: PathBuf,
    shipped: RuleTable,
}

impl Store {
    /// Opens (creating if needed) `data_dir/crosswalk.sqlite3`, sets the durability
    /// pragmas and brings the schema to [`SCHEMA_VERSION`].
    ///
    /// A database from a newer build is refused with [`StoreError::NewerSchema`] before
    /// anything in it is changed.
    pub fn open(data_dir: &Path) -> Result<Store, StoreError> {
        create_dir(data_dir)?;
        let path = data_dir.join(DB_FILE_NAME);
        let fresh = !path.exists();
        let mut conn = Connection::open(&path)?;
        // Before anything else, so that every later statement waits out a lock held by
        // another instance instead of failing at once.
        conn.busy_timeout(BUSY_TIMEOUT)?;

        // Refuse a newer schema before switching journal modes or touching anything.
        check_version(user_version(&conn)?)?;

        let mode: String =
            conn.pragma_update_and_check(None, "journal_mode", "WAL", |row| row.get(0))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::Pragma {
                pragma: "journal_mode",
                wanted: "wal",
                found: mode,
            });
        }
        set_and_check(&conn, "synchronous", "FULL", 2, "2 (FULL)")?;
        set_and_check(&conn, "foreign_keys", "ON", 1, "1 (ON)")?;
        // macOS only: make fsync reach the platter. A no-op elsewhere.
        conn.pragma_update(None, "fullfsync", "ON")?;

        migrate(&mut conn)?;
        if fresh {
            // The new file's directory entry must itself be durable.
            sync_dir(data_dir)?;
        }
        Ok(Store {
            conn,
            path,
            shipped: RuleTable::shipped(),
        })
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The shipped rule table the store checks state codes against and records as the
    /// `before`/`after` of audit entries for states without an override.
    pub fn shipped(&self) -> &RuleTable {
        &self.shipped
    }

    /// Reads every override, the params and the global revision in one snapshot,
    /// re-validating each value.
    pub fn load(&self) -> Result<StoredConfig, StoreError> {
        // A read transaction: the three reads see the same commit.
        let tx = self.conn.unchecked_transaction()?;
        let revision = current_revision(&tx)?;

        let mut rules = BTreeMap::new();
        {
            let mut stmt = tx.prepare(
                "SELECT state_code, rule_json, revision FROM rule_overrides ORDER BY state_code",
            )?;
            let mut rows = stmt.query([])?;
            while let Some(row) = rows.next()? {
                let code_text: String = row.get(0)?;
                let json: String = row.get(1)?;
                let row_revision: i64 = row.get(2)?;
                let code = self.stored_code(&code_text)?;
                let stored = parse_rule(&code_text, &json, row_revision, revision)?;
                rules.insert(code, stored);
            }
        }
        let params = read_params(&tx, revision)?;
        Ok(StoredConfig {
            rules,
            params,
            revision,
        })
    }

    /// Writes `rule` as `code`'s override and returns the new revision.
    ///
    /// With `expected_revision` set, the write happens only if the state's current
    /// revision (its override's, or [`SHIPPED_REVISION`] for the shipped row) equals it;
    /// otherwise [`StoreError::Conflict`] with the current revision, and nothing is
    /// written. A PUT always writes, even a rule equal to the current one: an override
    /// equal to the shipped row still pins the state against later table changes.
    pub fn put_rule(
        &mut self,
        code: StateCode,
        rule: &RightOfWayRule,
        expected_revision: Option<u64>,
        actor: &str,
        now_ns: u64,
    ) -> Result<u64, StoreError> {
        let shipped = self.shipped_rule(code)?;
        rule.validate()
            .map_err(|err| StoreError::Invalid(err.to_string()))?;
        let after = encode(rule, "rule", |read_back| {
            read_back.validate().map_err(|err| err.to_string())
        })?;
        let at_ns = check_write_args(actor, now_ns)?;

        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let global = current_revision(&tx)?;
        let existing = read_override(&tx, code, global)?;
        let current = existing.map_or(SHIPPED_REVISION, |stored| stored.revision);
        check_expected(expected_revision, current)?;
        let before = to_json(&existing.map_or(shipped, |stored| stored.value), "rule")?;

        let revision = next_revision(&tx)?;
        let stored_revision = to_i64(revision, "revision")?;
        tx.execute(
            "INSERT INTO rule_overrides (state_code, rule_json, revision, updated_at_ns, updated_by)
             VALUES (?1, ?2, ?3, ?4, ?5)
             ON CONFLICT (state_code) DO UPDATE SET
                 rule_json = excluded.rule_json,
                 revision = excluded.revision,
                 updated_at_ns = excluded.updated_at_ns,
                 updated_by = excluded.updated_by",
            rusqlite::params![code.as_str(), after, stored_revision, at_ns, actor],
        )?;
        insert_audit(
            &tx,
            at_ns,
            actor,
            action::PUT_RULE,
            &rule_target(code),
            Some(before.as_str()),
            Some(after.as_str()),
            stored_revision,
        )?;
        tx.commit()?;
        Ok(revision)
    }

    /// Removes `code`'s override, restoring its shipped row, and returns the global
    /// revision afterwards.
    ///
    /// `expected_revision` is checked as in [`Store::put_rule`] (0 for "no override").
    /// Deleting when there is no override is idempotent: `Ok` with the unchanged global
    /// revision, and nothing is written, audit included. The audit log records changes to
    /// the effective configuration, and a no-op changes nothing; bumping the revision for
    /// it would also invalidate every client's ETag for nothing.
    pub fn delete_rule(
        &mut self,
        code: StateCode,
        expected_revision: Option<u64>,
        actor: &str,
        now_ns: u64,
    ) -> Result<u64, StoreError> {
        let shipped = self.shipped_rule(code)?;
        let at_ns = check_write_args(actor, now_ns)?;

        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let global = current_revision(&tx)?;
        let existing = read_override(&tx, code, global)?;
        let current = existing.map_or(SHIPPED_REVISION, |stored| stored.revision);
        check_expected(expected_revision, current)?;
        let Some(existing) = existing else {
            // Nothing to delete; the read transaction is simply dropped.
            return Ok(global);
        };
        let before = to_json(&existing.value, "rule")?;
        let after = to_json(&shipped, "rule")?;

        let revision = next_revision(&tx)?;
        let stored_revision = to_i64(revision, "revision")?;
        tx.execute(
            "DELETE FROM rule_overrides WHERE state_code = ?1",
            [code.as_str()],
        )?;
        insert_audit(
            &tx,
            at_ns,
            actor,
            action::DELETE_RULE,
            &rule_target(code),
            Some(before.as_str()),
            Some(after.as_str()),
            stored_revision,
        )?;
        tx.commit()?;
        Ok(revision)
    }

    /// Writes the controller parameters, validated as a whole, and returns the new
    /// revision. `expected_revision` is checked against the stored row's revision, or 0
    /// if params were never stored.
    pub fn put_params(
        &mut self,
        params: &ControllerParams,
        expected_revision: Option<u64>,
        actor: &str,
        now_ns: u64,
    ) -> Result<u64, StoreError> {
        params
            .validate()
            .map_err(|err| StoreError::Invalid(err.to_string()))?;
        let after = encode(params, "params", |read_back| {
            read_back
                .validate()
                .map(|_| ())
                .map_err(|err| err.to_string())
        })?;
        let at_ns = check_write_args(actor, now_ns)?;

        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)?;
        let global = current_revision(&tx)?;
        let existing = read_params(&tx, global)?;
        let current = existing
            .as_ref()
            .map_or(SHIPPED_REVISION, |stored| stored.revision);
        check_expected(expected_revision, current)?;
        let before = existing
            .map(|stored| to_json(&stored.value, "params"))
            .transpose()?;

        let revision = next_revision(&tx)?;
        let stored_revision = to_i64(revision, "revision")?;
        tx.execute(
            "INSERT INTO params (id, params_json, revision, updated_at_ns, updated_by)
             VALUES (1, ?1, ?2, ?3, ?4)
             ON CONFLICT (id) DO UPDATE SET
                 params_json = excluded.params_json,
                 revision = excluded.revision,
                 updated_at_ns = excluded.updated_at_ns,
                 updated_by = excluded.updated_by",
            rusqlite::params![after, stored_revision, at_ns, actor],
        )?;
        insert_audit(
            &tx,
            at_ns,
            actor,
            action::PUT_PARAMS,
            PARAMS_TARGET,
            before.as_deref(),
            Some(after.as_str()),
            stored_revision,
        )?;
        tx.commit()?;
        Ok(revision)
    }

    /// Up to `limit` audit entries (at most [`MAX_AUDIT_PAGE`]), newest first, older than
    /// `before_id` if given: pass the last entry's `id` to get the next page.
    pub fn audit(
        &self,
        limit: usize,
        before_id: Option<i64>,
    ) -> Result<Vec<AuditEntry>, StoreError> {
        let limit = limit.min(MAX_AUDIT_PAGE);
        if limit == 0 {
            return Ok(Vec::new());
        }
        let mut stmt = self.conn.prepare(
            "SELECT id, at_ns, actor, action, target, before_json, after_json, revision
             FROM audit WHERE id < ?1 ORDER BY id DESC LIMIT ?2",
        )?;
        // Both fit an i64: limit <= MAX_AUDIT_PAGE.
        let limit = i64::try_from(limit).unwrap_or(i64::MAX);
        let mut rows = stmt.query(rusqlite::params![before_id.unwrap_or(i64::MAX), limit])?;
        let mut entries = Vec::new();
        while let Some(row) = rows.next()? {
            let id: i64 = row.get(0)?;
            let at_ns: i64 = row.get(1)?;
            let before: Option<String> = row.get(5)?;
            let after: Option<String> = row.get(6)?;
            let revision: i64 = row.get(7)?;
            let action: String = row.get(3)?;
            let what = |column: &str| format!("audit row {id}: {column}");
            entries.push(AuditEntry {
                id,
                at_ns: u64::try_from(at_ns)
                    .map_err(|_| corrupt(format!("{} = {at_ns} is negative", what("at_ns"))))?,
                actor: row.get(2)?,
                scope: action::scope(&action),
                action,
                target: row.get(4)?,
                revision: u64::try_from(revision).map_err(|_| {
                    corrupt(format!("{} = {revision} is negative", what("revision")))
                })?,
                before: parse_json_value(before.as_deref(), || what("before_json"))?,
                after: parse_json_value(after.as_deref(), || what("after_json"))?,
            });
        }
        Ok(entries)
    }

    /// The shipped rule for `code`, or [`StoreError::UnknownState`]: overrides exist only
    /// for states the table knows, so a typo cannot create a rule no vehicle will use.
    fn shipped_rule(&self, code: StateCode) -> Result<RightOfWayRule, StoreError> {
        self.shipped
            .get(code)
            .map(|row| row.rule)
            .ok_or(StoreError::UnknownState(code))
    }

    /// A stored state code, which must parse and be in the shipped table.
    fn stored_code(&self, text: &str) -> Result<StateCode, StoreError> {
        match StateCode::parse(text) {
            Ok(code) if code.as_str() == text && self.shipped.get(code).is_some() => Ok(code),
            _ => Err(corrupt(format!(
                "rule_overrides row {text:?}: not a state code of the shipped table"
            ))),
        }
    }
}

fn create_dir(dir: &Path) -> Result<(), StoreError> {
    if dir.is_dir() {
        return Ok(());
    }
    std::fs::create_dir_all(dir).map_err(|source| StoreError::Io {
        path: dir.to_owned(),
        source,
    })?;
    // Make the new directory's entry durable in its parent.
    match dir.parent() {
        Some(parent) if !parent.as_os_str().is_empty() => sync_dir(parent),
        _ => Ok(()),
    }
}

/// fsyncs a directory so that entries created in it survive power loss (Unix only; other
/// platforms do not allow opening a directory and journal their metadata).
fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    #[cfg(unix)]
    {
        std::fs::File::open(dir)
            .and_then(|handle| handle.sync_all())
            .map_err(|source| StoreError::Io {
                path: dir.to_owned(),
                source,
            })?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

fn user_version(conn: &Connection) -> Result<i64, StoreError> {
    Ok(conn.pragma_query_value(None, "user_version", |row| row.get(0))?)
}

fn check_version(found: i64) -> Result<(), StoreError> {
    if found > SCHEMA_VERSION {
        Err(StoreError::NewerSchema {
            found,
            supported: SCHEMA_VERSION,
        })
    } else if found < 0 {
        Err(corrupt(format!("user_version {found} is negative")))
    } else {
        Ok(())
    }
}

fn set_and_check(
    conn: &Connection,
    pragma: &'static str,
    value: &'static str,
    expected: i64,
    wanted: &'static str,
) -> Result<(), StoreError> {
    conn.pragma_update(None, pragma, value)?;
    let found: i64 = conn.pragma_query_value(None, pragma, |row| row.get(0))?;
    if found == expected {
        Ok(())
    } else {
        Err(StoreError::Pragma {
            pragma,
            wanted,
            found: found.to_string(),
        })
    }
}

/// Applies the migrations the file lacks, in one transaction with the `user_version`
/// bump, so a crash mid-migration leaves the old schema intact.
fn migrate(conn: &mut Connection) -> Result<(), StoreError> {
    let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
    // Again under the write lock: another process may have migrated meanwhile.
    let found = user_version(&tx)?;
    check_version(found)?;
    if found == 0 {
        let tables: i64 = tx.query_row(
            "SELECT count(*) FROM sqlite_schema WHERE name NOT LIKE 'sqlite_%'",
            [],
            |row| row.get(0),
        )?;
        if tables > 0 {
            return Err(corrupt(
                "the file has tables but no schema version: not a crosswalk store",
            ));
        }
    }
    let start = usize::try_from(found).unwrap_or(usize::MAX);
    for sql in MIGRATIONS.iter().skip(start) {
        tx.execute_batch(sql)?;
    }
    if found < SCHEMA_VERSION {
        tx.pragma_update(None, "user_version", SCHEMA_VERSION)?;
    }
    tx.commit()?;
    Ok(())
}

fn current_revision(conn: &Connection) -> Result<u64, StoreError> {
    let revision: Option<i64> = conn
        .query_row("SELECT revision FROM meta WHERE id = 1", [], |row| {
            row.get(0)
        })
        .optional()?;
    let revision = revision.ok_or_else(|| corrupt("meta: the revision row is missing"))?;
    u64::try_from(revision).map_err(|_| corrupt(format!("meta: revision {revision} is negative")))
}

/// Bumps the global revision and returns the new value (inside the caller's transaction).
fn next_revision(tx: &Transaction<'_>) -> Result<u64, StoreError> {
    let revision: Option<i64> = tx
        .query_row(
            "UPDATE meta SET revision = revision + 1 WHERE id = 1 RETURNING revision",
            [],
            |row| row.get(0),
        )
        .optional()?;
    let revision = revision.ok_or_else(|| corrupt("meta: the revision row is missing"))?;
    u64::try_from(revision).map_err(|_| corrupt(format!("meta: revision {revision} is negative")))
}

fn check_expected(expected: Option<u64>, current: u64) -> Result<(), StoreError> {
    match expected {
        Some(expected) if expected != current => Err(StoreError::Conflict { current }),
        _ => Ok(()),
    }
}

/// Checks the actor and clock of a write; returns the time as stored.
fn check_write_args(actor: &str, now_ns: u64) -> Result<i64, StoreError> {
    if actor.trim().is_empty() {
        return Err(StoreError::Invalid("actor must not be empty".into()));
    }
    if actor.len() > MAX_ACTOR_LEN {
        return Err(StoreError::Invalid(format!(
            "actor is {} bytes long, more than {MAX_ACTOR_LEN}",
            actor.len()
        )));
    }
    if actor.chars().any(char::is_control) {
        return Err(StoreError::Invalid(
            "actor must not contain control characters".into(),
        ));
    }
    i64::try_from(now_ns)
        .map_err(|_| StoreError::Invalid(format!("now_ns = {now_ns} is past the year 2262")))
}

fn to_i64(value: u64, what: &str) -> Result<i64, StoreError> {
    i64::try_from(value).map_err(|_| corrupt(format!("{what} {value} does not fit SQLite")))
}

/// Serializes a value about to be written and checks that the value [`Store::load`]
/// will read back from that text still validates.
///
/// serde_json's float parser is exact only with its `float_roundtrip` feature, which the
/// workspace enables; without it, it is off by one ulp for about one f64 in ten, so a
/// value at the edge of a range (a `comfort_accel_mps2` one ulp below `max_accel_mps2`)
/// could pass validation here and fail it on the way back in: an acknowledged write that
/// then loads as [`StoreError::Corrupt`]. Such a write is refused instead, whichever
/// parser the build gets.
fn encode<T>(
    value: &T,
    what: &str,
    validate: impl FnOnce(&T) -> Result<(), String>,
) -> Result<String, StoreError>
where
    T: Serialize + serde::de::DeserializeOwned,
{
    let json = to_json(value, what)?;
    let read_back: T = serde_json::from_str(&json).map_err(|err| {
        StoreError::Invalid(format!("{what} does not read back from JSON: {err}"))
    })?;
    validate(&read_back).map_err(|err| {
        StoreError::Invalid(format!(
            "{what} would not read back valid from JSON (float precision): {err}"
        ))
    })?;
    Ok(json)
}

fn to_json<T: Serialize>(value: &T, what: &str) -> Result<String, StoreError> {
    serde_json::to_string(value)
        .map_err(|err| StoreError::Invalid(format!("{what} cannot be written as JSON: {err}")))
}

/// Parses and validates one override row; `global` is the store's revision, which no
/// row's may exceed.
fn parse_rule(
    code: &str,
    json: &str,
    revision: i64,
    global: u64,
) -> Result<Versioned<RightOfWayRule>, StoreError> {
    let what = format!("rule_overrides row {code:?}");
    let rule: RightOfWayRule = serde_json::from_str(json)
        .map_err(|err| corrupt(format!("{what}: rule_json is not a rule: {err}")))?;
    rule.validate()
        .map_err(|err| corrupt(format!("{what}: {err}")))?;
    let revision = check_row_revision(revision, global, &what)?;
    Ok(Versioned {
        value: rule,
        revision,
    })
}

fn check_row_revision(revision: i64, global: u64, what: &str) -> Result<u64, StoreError> {
    match u64::try_from(revision) {
        Ok(revision) if revision > SHIPPED_REVISION && revision <= global => Ok(revision),
        _ => Err(corrupt(format!(
            "{what}: revision {revision} is outside 1..={global}"
        ))),
    }
}

fn read_override(
    conn: &Connection,
    code: StateCode,
    global: u64,
) -> Result<Option<Versioned<RightOfWayRule>>, StoreError> {
    let row: Option<(String, i64)> = conn
        .query_row(
            "SELECT rule_json, revision FROM rule_overrides WHERE state_code = ?1",
            [code.as_str()],
            |row| Ok((row.get(0)?, row.get(1)?)),
        )
        .optional()?;
    row.map(|(json, revision)| parse_rule(code.as_str(), &json, revision, global))
        .transpose()
}

fn read_params(
    conn: &Connection,
    global: u64,
) -> Result<Option<Versioned<ControllerParams>>, StoreError> {
    let row: Option<(String, i64)> = conn
        .query_row(
            "SELECT params_json, revision FROM params WHERE id = 1",
            [],
            |row| Ok((row.get(0)?, row.get(1)?)),
        )
        .optional()?;
    let Some((json, revision)) = row else {
        return Ok(None);
    };
    let what = "params row";
    let params: ControllerParams = serde_json::from_str(&json)
        .map_err(|err| corrupt(format!("{what}: params_json is not params: {err}")))?;
    params
        .validate()
        .map_err(|err| corrupt(format!("{what}: {err}")))?;
    let revision = check_row_revision(revision, global, what)?;
    Ok(Some(Versioned {
        value: params,
        revision,
    }))
}

fn parse_json_value(
    text: Option<&str>,
    what: impl FnOnce() -> String,
) -> Result<Option<serde_json::Value>, StoreError> {
    text.map(|text| {
        serde_json::from_str(text).map_err(|err| corrupt(format!("{} is not JSON: {err}", what())))
    })
    .transpose()
}

#[allow(clippy::too_many_arguments)]
fn insert_audit(
    tx: &Transaction<'_>,
    at_ns: i64,
    actor: &str,
    action: &str,
    target: &str,
    before: Option<&str>,
    after: Option<&str>,
    revision: i64,
) -> Result<(), StoreError> {
    tx.execute(
        "INSERT INTO audit (at_ns, actor, action, target, before_json, after_json, revision)
         VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)",
        rusqlite::params![at_ns, actor, action, target, before, after, revision],
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |elapsed| elapsed.as_nanos());
        std::env::temp_dir().join(format!(
            "crosswalk-store-unit-{name}-{}-{nanos}",
            std::process::id()
        ))
    }

    /// The durability settings hold on the store's own connection (`synchronous` and
    /// `foreign_keys` are per connection, so only this module can see them).
    #[test]
    fn connection_has_the_durability_pragmas() -> Result<(), StoreError> {
        let dir = temp_dir("pragmas");
        let store = Store::open(&dir)?;
        let mode: String = store
            .conn
            .pragma_query_value(None, "journal_mode", |row| row.get(0))?;
        let synchronous: i64 = store
            .conn
            .pragma_query_value(None, "synchronous", |row| row.get(0))?;
        let foreign_keys: i64 = store
            .conn
            .pragma_query_value(None, "foreign_keys", |row| row.get(0))?;
        let busy: i64 = store
            .conn
            .pragma_query_value(None, "busy_timeout", |row| row.get(0))?;
        drop(store);
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!(mode, "wal");
        assert_eq!(synchronous, 2, "synchronous=FULL");
        assert_eq!(foreign_keys, 1);
        assert_eq!(busy, 5000);
        Ok(())
    }
}
