//! The operator API's durable store, on real files in a unique temporary directory.

use std::collections::{BTreeMap, BTreeSet};
use std::error::Error;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};

use crosswalk_controller::store::{
    action, AuditEntry, Store, StoreError, DB_FILE_NAME, MAX_AUDIT_PAGE, SCHEMA_VERSION,
    SHIPPED_REVISION,
};
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{ControllerParams, DecisionProfile, Obligation, RightOfWayRule, Zone};

type TestResult = Result<(), Box<dyn Error>>;

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |elapsed| elapsed.as_nanos());
        let path = std::env::temp_dir().join(format!(
            "crosswalk-store-{name}-{}-{}-{nanos}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        TempDir(path)
    }

    fn path(&self) -> &Path {
        &self.0
    }

    fn raw(&self) -> rusqlite::Connection {
        rusqlite::Connection::open(self.0.join(DB_FILE_NAME)).unwrap()
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn code(text: &str) -> StateCode {
    StateCode::parse(text).unwrap()
}

fn shipped(text: &str) -> RightOfWayRule {
    RuleTable::shipped().get(code(text)).unwrap().rule
}

const YIELD_FULL: RightOfWayRule = RightOfWayRule {
    obligation: Obligation::Yield,
    zone: Zone::FullRoadway,
};

const STOP_HALF_MARGIN: RightOfWayRule = RightOfWayRule {
    obligation: Obligation::Stop,
    zone: Zone::HalfRoadway {
        extra_lane: true,
        extra_margin_m: 3.048,
    },
};

const YIELD_LANES: RightOfWayRule = RightOfWayRule {
    obligation: Obligation::Yield,
    zone: Zone::Lanes { adjacent: 2 },
};

fn tuned_params() -> ControllerParams {
    ControllerParams {
        speed_limit_mps: 6.25,
        decision: DecisionProfile::Paper,
        ..ControllerParams::EXPERIMENTAL
    }
}

fn json<T: serde::Serialize>(value: &T) -> serde_json::Value {
    serde_json::to_value(value).unwrap()
}

/// Every audit entry, newest first, paging through the whole log.
fn whole_audit(store: &Store) -> Result<Vec<AuditEntry>, StoreError> {
    let mut all = Vec::new();
    let mut before = None;
    loop {
        let page = store.audit(MAX_AUDIT_PAGE, before)?;
        match page.last() {
            Some(last) => before = Some(last.id),
            None => return Ok(all),
        }
        all.extend(page);
    }
}

#[test]
fn fresh_store_is_empty_at_revision_zero() -> TestResult {
    let dir = TempDir::new("fresh");
    // A nested directory that does not exist yet.
    let data_dir = dir.path().join("a").join("b");
    let store = Store::open(&data_dir)?;
    assert_eq!(store.path(), data_dir.join(DB_FILE_NAME));
    assert!(store.path().is_file());
    let config = store.load()?;
    assert!(config.rules.is_empty());
    assert_eq!(config.params, None);
    assert_eq!(config.revision, 0);
    assert_eq!(config.rule_revision(code("CA")), SHIPPED_REVISION);
    assert_eq!(config.params_revision(), SHIPPED_REVISION);
    assert!(store.audit(10, None)?.is_empty());
    drop(store);

    let raw = rusqlite::Connection::open(data_dir.join(DB_FILE_NAME))?;
    let version: i64 = raw.pragma_query_value(None, "user_version", |row| row.get(0))?;
    let mode: String = raw.pragma_query_value(None, "journal_mode", |row| row.get(0))?;
    assert_eq!(version, SCHEMA_VERSION);
    assert_eq!(mode, "wal", "WAL is persistent in the file");
    Ok(())
}

#[test]
fn rules_and_params_round_trip_across_reopen() -> TestResult {
    let dir = TempDir::new("round-trip");
    let (ca, ma, va, params) = {
        let mut store = Store::open(dir.path())?;
        let ca = store.put_rule(code("CA"), &STOP_HALF_MARGIN, None, "alice", 10)?;
        let ma = store.put_rule(code("ma"), &YIELD_FULL, None, "bob", 20)?;
        let va = store.put_rule(code("VA"), &YIELD_LANES, None, "carol", 30)?;
        let params = store.put_params(&tuned_params(), None, "dave", 40)?;
        (ca, ma, va, params)
    };

    let store = Store::open(dir.path())?;
    let config = store.load()?;
    let got: BTreeMap<_, _> = config
        .rules
        .iter()
        .map(|(code, stored)| (code.as_str().to_owned(), (stored.value, stored.revision)))
        .collect();
    let want: BTreeMap<_, _> = [
        ("CA".to_owned(), (STOP_HALF_MARGIN, ca)),
        ("MA".to_owned(), (YIELD_FULL, ma)),
        ("VA".to_owned(), (YIELD_LANES, va)),
    ]
    .into_iter()
    .collect();
    assert_eq!(got, want);
    let stored = config.params.unwrap();
    assert_eq!(stored.value, tuned_params());
    assert_eq!(stored.revision, params);
    assert_eq!(config.revision, params);
    assert_eq!(config.rule_revision(code("CA")), ca);
    assert_eq!(config.rule_revision(code("NY")), SHIPPED_REVISION);
    // The snapshot serializes with state codes as keys (what GET /v1/rules can return).
    let value = json(&config);
    assert_eq!(value["rules"]["CA"]["revision"], ca);
    assert_eq!(value["rules"]["MA"]["value"]["obligation"], "yield");
    Ok(())
}

#[test]
fn revisions_strictly_increase_across_rules_and_params() -> TestResult {
    let dir = TempDir::new("revisions");
    let mut revisions = Vec::new();
    {
        let mut store = Store::open(dir.path())?;
        revisions.push(store.put_rule(code("CA"), &YIELD_FULL, None, "a", 1)?);
        revisions.push(store.put_rule(code("CA"), &STOP_HALF_MARGIN, None, "a", 2)?);
        revisions.push(store.put_params(&tuned_params(), None, "a", 3)?);
        revisions.push(store.put_rule(code("TX"), &YIELD_LANES, None, "a", 4)?);
        revisions.push(store.delete_rule(code("CA"), None, "a", 5)?);
        revisions.push(store.put_params(&ControllerParams::SIMULATION, None, "a", 6)?);
    }
    // And across a reopen: the counter is stored, not rebuilt.
    let mut store = Store::open(dir.path())?;
    revisions.push(store.put_rule(code("CA"), &YIELD_FULL, None, "a", 7)?);
    assert!(
        revisions.windows(2).all(|pair| pair[0] < pair[1]),
        "{revisions:?}"
    );
    assert!(revisions[0] > SHIPPED_REVISION);
    assert_eq!(store.load()?.revision, *revisions.last().unwrap());
    // Every audit entry carries the revision its write created.
    let mut audited: Vec<u64> = whole_audit(&store)?.iter().map(|e| e.revision).collect();
    audited.reverse();
    assert_eq!(audited, revisions);
    Ok(())
}

#[test]
fn stale_expected_revision_conflicts_and_writes_nothing() -> TestResult {
    let dir = TempDir::new("conflict");
    let mut store = Store::open(dir.path())?;
    let ca = code("CA");

    // No override yet: the shipped row is at revision 0.
    assert!(matches!(
        store.put_rule(ca, &YIELD_FULL, Some(3), "a", 1),
        Err(StoreError::Conflict { current: 0 })
    ));
    let first = store.put_rule(ca, &YIELD_FULL, Some(SHIPPED_REVISION), "a", 1)?;
    let second = store.put_rule(ca, &STOP_HALF_MARGIN, Some(first), "b", 2)?;
    assert!(second > first);

    let before = store.load()?;
    let audit_before = whole_audit(&store)?;
    // A writer that still holds the first revision loses.
    let err = store
        .put_rule(ca, &YIELD_LANES, Some(first), "c", 3)
        .unwrap_err();
    assert!(
        matches!(err, StoreError::Conflict { current } if current == second),
        "{err}"
    );
    assert!(matches!(
        store.delete_rule(ca, Some(first), "c", 3),
        Err(StoreError::Conflict { current }) if current == second
    ));
    // Params: never stored is revision 0.
    assert!(matches!(
        store.put_params(&tuned_params(), Some(second), "c", 3),
        Err(StoreError::Conflict { current: 0 })
    ));
    assert_eq!(store.load()?, before, "a conflict writes nothing");
    assert_eq!(whole_audit(&store)?, audit_before, "nor audits anything");

    let params = store.put_params(&tuned_params(), Some(SHIPPED_REVISION), "c", 4)?;
    assert!(matches!(
        store.put_params(&ControllerParams::SIMULATION, Some(SHIPPED_REVISION), "d", 5),
        Err(StoreError::Conflict { current }) if current == params
    ));
    assert_eq!(store.load()?.params.unwrap().value, tuned_params());
    store.put_params(&ControllerParams::SIMULATION, Some(params), "d", 5)?;
    Ok(())
}

#[test]
fn two_handles_on_one_directory_share_revisions_and_conflicts() -> TestResult {
    // Two controller instances (or a restart racing a straggler) on one data directory.
    let dir = TempDir::new("two-handles");
    let mut one = Store::open(dir.path())?;
    let mut two = Store::open(dir.path())?;
    let seen = one.load()?.rule_revision(code("OR"));
    let won = two.put_rule(code("OR"), &YIELD_FULL, Some(seen), "two", 1)?;
    assert!(matches!(
        one.put_rule(code("OR"), &YIELD_LANES, Some(seen), "one", 2),
        Err(StoreError::Conflict { current }) if current == won
    ));
    assert_eq!(one.load()?.rules[&code("OR")].value, YIELD_FULL);
    let next = one.put_params(&tuned_params(), None, "one", 3)?;
    assert!(next > won);
    assert_eq!(two.load()?.revision, next);
    Ok(())
}

#[test]
fn delete_restores_the_shipped_row() -> TestResult {
    let dir = TempDir::new("delete");
    let mut store = Store::open(dir.path())?;
    let ny = code("NY");
    let put = store.put_rule(ny, &YIELD_LANES, None, "alice", 100)?;
    let deleted = store.delete_rule(ny, Some(put), "bob", 200)?;
    assert!(deleted > put);

    let config = store.load()?;
    assert!(!config.rules.contains_key(&ny));
    assert_eq!(config.rule_revision(ny), SHIPPED_REVISION);
    assert_eq!(config.revision, deleted);

    let entry = &store.audit(1, None)?[0];
    assert_eq!(entry.action, action::DELETE_RULE);
    assert_eq!(entry.target, "rules/NY");
    assert_eq!(entry.actor, "bob");
    assert_eq!(entry.at_ns, 200);
    assert_eq!(entry.revision, deleted);
    assert_eq!(entry.before, Some(json(&YIELD_LANES)));
    assert_eq!(entry.after, Some(json(&shipped("NY"))));

    // Deleting again is idempotent: Ok, the same global revision, nothing audited.
    let audit_len = whole_audit(&store)?.len();
    assert_eq!(store.delete_rule(ny, None, "carol", 300)?, deleted);
    assert_eq!(
        store.delete_rule(ny, Some(SHIPPED_REVISION), "carol", 300)?,
        deleted
    );
    assert_eq!(whole_audit(&store)?.len(), audit_len);
    assert_eq!(store.load()?.revision, deleted);
    // ...but a stale expectation is still a conflict.
    assert!(matches!(
        store.delete_rule(ny, Some(put), "carol", 300),
        Err(StoreError::Conflict { current: 0 })
    ));
    // The restored shipped row accepts a write that expects revision 0 again.
    store.put_rule(ny, &YIELD_FULL, Some(SHIPPED_REVISION), "carol", 400)?;
    Ok(())
}

#[test]
fn audit_records_actor_before_and_after_newest_first() -> TestResult {
    let dir = TempDir::new("audit");
    let mut store = Store::open(dir.path())?;
    let r1 = store.put_rule(code("CA"), &STOP_HALF_MARGIN, None, "alice", 1_000)?;
    let r2 = store.put_rule(code("CA"), &YIELD_LANES, None, "bob", 2_000)?;
    let r3 = store.put_params(&tuned_params(), None, "carol", 3_000)?;
    let r4 = store.put_params(&ControllerParams::SIMULATION, None, "dave", 4_000)?;

    let entries = store.audit(10, None)?;
    let summary: Vec<_> = entries
        .iter()
        .map(|e| {
            (
                e.revision,
                e.actor.as_str(),
                e.action.as_str(),
                e.target.as_str(),
                e.at_ns,
            )
        })
        .collect();
    assert_eq!(
        summary,
        [
            (r4, "dave", action::PUT_PARAMS, "params", 4_000),
            (r3, "carol", action::PUT_PARAMS, "params", 3_000),
            (r2, "bob", action::PUT_RULE, "rules/CA", 2_000),
            (r1, "alice", action::PUT_RULE, "rules/CA", 1_000),
        ]
    );
    assert!(entries.windows(2).all(|pair| pair[0].id > pair[1].id));
    // First override: before is the shipped row.
    assert_eq!(entries[3].before, Some(json(&shipped("CA"))));
    assert_eq!(entries[3].after, Some(json(&STOP_HALF_MARGIN)));
    assert_eq!(entries[2].before, Some(json(&STOP_HALF_MARGIN)));
    assert_eq!(entries[2].after, Some(json(&YIELD_LANES)));
    // First params: nothing stored before.
    assert_eq!(entries[1].before, None);
    assert_eq!(entries[1].after, Some(json(&tuned_params())));
    assert_eq!(entries[0].before, Some(json(&tuned_params())));
    assert_eq!(entries[0].after, Some(json(&ControllerParams::SIMULATION)));
    // Serializes for GET /v1/audit-style responses.
    let value = json(&entries[0]);
    assert_eq!(value["actor"], "dave");
    assert_eq!(value["after"]["decision"], "guarded");
    Ok(())
}

#[test]
fn audit_pages_back_with_before_id() -> TestResult {
    let dir = TempDir::new("pages");
    let mut store = Store::open(dir.path())?;
    let codes: Vec<StateCode> = store.shipped().iter().map(|row| row.state_code).collect();
    let mut revisions = Vec::new();
    for (i, state) in codes.iter().take(7).enumerate() {
        revisions.push(store.put_rule(*state, &YIELD_FULL, None, "pager", i as u64)?);
    }
    revisions.reverse();

    let mut pages = Vec::new();
    let mut before = None;
    loop {
        let page = store.audit(3, before)?;
        if page.is_empty() {
            break;
        }
        before = page.last().map(|entry| entry.id);
        pages.push(page.iter().map(|e| e.revision).collect::<Vec<_>>());
    }
    assert_eq!(
        pages,
        [
            revisions[0..3].to_vec(),
            revisions[3..6].to_vec(),
            revisions[6..].to_vec()
        ]
    );
    assert!(store.audit(0, None)?.is_empty());
    assert_eq!(
        store.audit(usize::MAX, None)?.len(),
        7,
        "clamped, not refused"
    );
    assert!(store.audit(10, Some(i64::MIN))?.is_empty());
    Ok(())
}

#[test]
fn invalid_rules_are_refused_without_writing() -> TestResult {
    let dir = TempDir::new("invalid-rule");
    let mut store = Store::open(dir.path())?;
    let nan_margin = RightOfWayRule {
        obligation: Obligation::Yield,
        zone: Zone::HalfRoadway {
            extra_lane: false,
            extra_margin_m: f64::NAN,
        },
    };
    let err = store
        .put_rule(code("CA"), &nan_margin, None, "a", 1)
        .unwrap_err();
    assert!(
        matches!(&err, StoreError::Invalid(message) if message.contains("zone.extra_margin_m")),
        "{err}"
    );
    let too_many_lanes = RightOfWayRule {
        obligation: Obligation::Stop,
        zone: Zone::Lanes { adjacent: 17 },
    };
    let err = store
        .put_rule(code("CA"), &too_many_lanes, None, "a", 1)
        .unwrap_err();
    assert!(
        matches!(&err, StoreError::Invalid(message) if message.contains("zone.adjacent")),
        "{err}"
    );
    // The writer and the clock are checked too.
    for actor in ["", "   ", "bad\nactor", &"x".repeat(300)] {
        assert!(matches!(
            store.put_rule(code("CA"), &YIELD_FULL, None, actor, 1),
            Err(StoreError::Invalid(_))
        ));
    }
    assert!(matches!(
        store.put_rule(code("CA"), &YIELD_FULL, None, "a", u64::MAX),
        Err(StoreError::Invalid(_))
    ));
    // A code outside the shipped table.
    let err = store
        .put_rule(code("ZZ"), &YIELD_FULL, None, "a", 1)
        .unwrap_err();
    assert!(
        matches!(err, StoreError::UnknownState(state) if state.as_str() == "ZZ"),
        "{err}"
    );
    assert!(matches!(
        store.delete_rule(code("ZZ"), None, "a", 1),
        Err(StoreError::UnknownState(_))
    ));

    let config = store.load()?;
    assert!(config.rules.is_empty());
    assert_eq!(config.revision, 0);
    assert!(store.audit(10, None)?.is_empty());
    Ok(())
}

#[test]
fn invalid_params_are_refused_without_writing() -> TestResult {
    let dir = TempDir::new("invalid-params");
    let mut store = Store::open(dir.path())?;
    let good = store.put_params(&tuned_params(), None, "a", 1)?;
    let nan = ControllerParams {
        comfort_accel_mps2: f64::NAN,
        ..ControllerParams::SIMULATION
    };
    let err = store.put_params(&nan, None, "b", 2).unwrap_err();
    assert!(
        matches!(&err, StoreError::Invalid(message) if message.contains("comfort_accel_mps2")),
        "{err}"
    );
    let negative_delay = ControllerParams {
        brake_delay_s: -0.5,
        ..ControllerParams::SIMULATION
    };
    assert!(matches!(
        store.put_params(&negative_delay, Some(good), "b", 2),
        Err(StoreError::Invalid(message)) if message.contains("brake_delay_s")
    ));
    let config = store.load()?;
    assert_eq!(config.params.unwrap().value, tuned_params());
    assert_eq!(config.revision, good);
    assert_eq!(store.audit(10, None)?.len(), 1);
    Ok(())
}

#[test]
fn corrupt_rows_are_reported_not_panicked() -> TestResult {
    let dir = TempDir::new("corrupt");
    {
        let mut store = Store::open(dir.path())?;
        store.put_rule(code("CA"), &YIELD_FULL, None, "a", 1)?;
        store.put_params(&tuned_params(), None, "a", 2)?;
    }
    let corrupt_what = |store: &Store| match store.load() {
        Err(StoreError::Corrupt { what }) => what,
        other => panic!("expected Corrupt, got {other:?}"),
    };

    // Not JSON.
    dir.raw().execute(
        "UPDATE rule_overrides SET rule_json = '{not json' WHERE state_code = 'CA'",
        [],
    )?;
    let mut store = Store::open(dir.path())?;
    let what = corrupt_what(&store);
    assert!(
        what.contains("rule_overrides") && what.contains("CA"),
        "{what}"
    );
    // A write that would overwrite it refuses too, rather than papering over it.
    assert!(matches!(
        store.put_rule(code("CA"), &YIELD_LANES, None, "a", 3),
        Err(StoreError::Corrupt { .. })
    ));
    assert!(matches!(
        store.delete_rule(code("CA"), None, "a", 3),
        Err(StoreError::Corrupt { .. })
    ));

    // JSON, but not a valid rule: the validation runs on the way out too.
    dir.raw().execute(
        "UPDATE rule_overrides SET rule_json = ?1 WHERE state_code = 'CA'",
        [r#"{"obligation":"stop","zone":{"kind":"lanes","adjacent":200}}"#],
    )?;
    let what = corrupt_what(&store);
    assert!(
        what.contains("CA") && what.contains("zone.adjacent"),
        "{what}"
    );

    // A state the shipped table does not have.
    dir.raw().execute_batch(
        "UPDATE rule_overrides SET rule_json = '{\"obligation\":\"stop\",\"zone\":{\"kind\":\"full_roadway\"}}';
         INSERT INTO rule_overrides VALUES ('XX', '{\"obligation\":\"stop\",\"zone\":{\"kind\":\"full_roadway\"}}', 1, 0, 'x');",
    )?;
    let what = corrupt_what(&store);
    assert!(what.contains("XX"), "{what}");
    dir.raw()
        .execute("DELETE FROM rule_overrides WHERE state_code = 'XX'", [])?;
    assert!(store.load().is_ok(), "repaired by hand");

    // A revision from the future (ahead of the global counter).
    dir.raw().execute(
        "UPDATE rule_overrides SET revision = 99 WHERE state_code = 'CA'",
        [],
    )?;
    let what = corrupt_what(&store);
    assert!(what.contains("CA") && what.contains("revision"), "{what}");
    dir.raw().execute(
        "UPDATE rule_overrides SET revision = 1 WHERE state_code = 'CA'",
        [],
    )?;

    // Params out of range.
    dir.raw().execute(
        "UPDATE params SET params_json = json_set(params_json, '$.speed_limit_mps', -1.0)",
        [],
    )?;
    let what = corrupt_what(&store);
    assert!(
        what.contains("params") && what.contains("speed_limit_mps"),
        "{what}"
    );
    assert!(matches!(
        store.put_params(&tuned_params(), None, "a", 4),
        Err(StoreError::Corrupt { .. })
    ));

    // An audit row whose JSON is damaged.
    dir.raw()
        .execute("UPDATE audit SET after_json = '[1,' WHERE id = 1", [])?;
    match store.audit(10, None) {
        Err(StoreError::Corrupt { what }) => {
            assert!(
                what.contains("audit row 1") && what.contains("after_json"),
                "{what}"
            )
        }
        other => panic!("expected Corrupt, got {other:?}"),
    }

    // The meta row gone.
    dir.raw().execute("DELETE FROM meta", [])?;
    assert!(matches!(
        store.put_rule(code("NY"), &YIELD_FULL, None, "a", 5),
        Err(StoreError::Corrupt { what }) if what.contains("meta")
    ));
    Ok(())
}

#[test]
fn newer_schema_is_refused_and_left_untouched() -> TestResult {
    let dir = TempDir::new("newer");
    drop(Store::open(dir.path())?);
    dir.raw()
        .pragma_update(None, "user_version", SCHEMA_VERSION + 1)?;
    let err = Store::open(dir.path()).unwrap_err();
    assert!(
        matches!(err, StoreError::NewerSchema { found, supported }
            if found == SCHEMA_VERSION + 1 && supported == SCHEMA_VERSION),
        "{err}"
    );
    assert!(err.to_string().contains("newer"), "{err}");
    let version: i64 = dir
        .raw()
        .pragma_query_value(None, "user_version", |row| row.get(0))?;
    assert_eq!(version, SCHEMA_VERSION + 1);
    Ok(())
}

#[test]
fn files_that_are_not_a_store_are_errors() -> TestResult {
    // Garbage where the database should be.
    let dir = TempDir::new("garbage");
    std::fs::create_dir_all(dir.path())?;
    std::fs::write(dir.path().join(DB_FILE_NAME), vec![0x5a_u8; 8192])?;
    assert!(matches!(
        Store::open(dir.path()),
        Err(StoreError::Sqlite(_))
    ));

    // Some other program's SQLite database.
    let dir = TempDir::new("foreign");
    std::fs::create_dir_all(dir.path())?;
    dir.raw().execute_batch("CREATE TABLE notes (body TEXT);")?;
    assert!(matches!(
        Store::open(dir.path()),
        Err(StoreError::Corrupt { .. })
    ));

    // A file where the directory should be.
    let dir = TempDir::new("file");
    std::fs::write(dir.path(), b"not a directory")?;
    let err = Store::open(dir.path()).unwrap_err();
    let _ = std::fs::remove_file(dir.path());
    assert!(matches!(err, StoreError::Io { .. }), "{err}");
    Ok(())
}

/// Set in the child process of `acknowledged_writes_survive_sigkill`: the data directory
/// the writer writes to.
const WRITER_ENV: &str = "CROSSWALK_STORE_DURABILITY_WRITER_DIR";
/// More writes than the child can finish before the parent kills it.
const WRITER_WRITES: usize = 1_000_000;
/// Starts each acknowledgement the writer prints.
const ACK_MARKER: &str = "crosswalk-store-ack:";
/// Acknowledgements the parent waits for before killing the child.
const ACKS_BEFORE_KILL: usize = 40;

fn writer_rule(i: usize) -> RightOfWayRule {
    match i % 3 {
        0 => YIELD_FULL,
        1 => RightOfWayRule {
            obligation: Obligation::Stop,
            zone: Zone::HalfRoadway {
                extra_lane: i % 2 == 0,
                extra_margin_m: (i % 50) as f64 * 0.5,
            },
        },
        _ => RightOfWayRule {
            obligation: Obligation::Yield,
            zone: Zone::Lanes {
                adjacent: (i % 17) as u8,
            },
        },
    }
}

/// Not a test on its own: the writer half of `acknowledged_writes_survive_sigkill`, run
/// in a child process (this test binary, re-executed with `WRITER_ENV` set). Without the
/// variable it does nothing.
#[test]
fn durability_writer_child() {
    let Some(dir) = std::env::var_os(WRITER_ENV) else {
        return;
    };
    let mut store = Store::open(Path::new(&dir)).unwrap();
    let codes: Vec<StateCode> = store.shipped().iter().map(|row| row.state_code).collect();
    let mut out = std::io::stdout().lock();
    for i in 0..WRITER_WRITES {
        let state = codes[i % codes.len()];
        let revision = store
            .put_rule(state, &writer_rule(i), None, "durability-writer", i as u64)
            .unwrap();
        // put_rule has returned: the write is acknowledged. Say so at once.
        writeln!(out, "{ACK_MARKER}{i} {state} {revision}").unwrap();
        out.flush().unwrap();
    }
}

/// Kills the child if the test fails before it does.
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Reads one line of the writer's output, recording it if it is a complete
/// acknowledgement. False at end of output.
fn read_ack(
    stdout: &mut impl BufRead,
    acks: &mut Vec<(usize, StateCode, u64)>,
) -> Result<bool, Box<dyn Error>> {
    let mut line = String::new();
    if stdout.read_line(&mut line)? == 0 {
        return Ok(false);
    }
    // A line cut short by the kill was never acknowledged. The harness's own output
    // ("running 1 test", and "test durability_writer_child ... " with no newline, which
    // the first acknowledgement follows on the same line) is skipped.
    let complete = line.strip_suffix('\n');
    if let Some((_, ack)) = complete.and_then(|l| l.split_once(ACK_MARKER)) {
        let mut fields = ack.split(' ');
        let index: usize = fields.next().ok_or("index")?.parse()?;
        let state = StateCode::parse(fields.next().ok_or("state")?)?;
        let revision: u64 = fields.next().ok_or("revision")?.parse()?;
        acks.push((index, state, revision));
    }
    Ok(true)
}

#[test]
fn acknowledged_writes_survive_sigkill() -> TestResult {
    let dir = TempDir::new("sigkill");
    // The harness names a test by its path below the crate root: `store::...`.
    let module = module_path!()
        .split_once("::")
        .map_or("", |(_crate, module)| module);
    let writer_test = format!("{module}::durability_writer_child");
    let child = Command::new(std::env::current_exe()?)
        .args([
            writer_test.as_str(),
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(WRITER_ENV, dir.path())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let mut child = KillOnDrop(child);
    let mut stdout = BufReader::new(child.0.stdout.take().ok_or("no stdout")?);

    // (write index, state, revision) for every acknowledgement.
    let mut acks: Vec<(usize, StateCode, u64)> = Vec::new();
    while acks.len() < ACKS_BEFORE_KILL {
        if !read_ack(&mut stdout, &mut acks)? {
            return Err(format!("the writer stopped after {} acknowledgements", acks.len()).into());
        }
    }
    // SIGKILL, mid-stream: no destructors, no flush, no checkpoint.
    child.0.kill()?;
    // Lines already in the pipe were acknowledged before the kill.
    while read_ack(&mut stdout, &mut acks)? {}
    let status = child.0.wait()?;
    #[cfg(unix)]
    {
        use std::os::unix::process::ExitStatusExt;
        assert_eq!(status.signal(), Some(9), "the writer was killed, {status}");
    }
    assert!(!status.success());
    assert!(acks.len() >= ACKS_BEFORE_KILL);
    assert_eq!(
        acks[0].0, 0,
        "every acknowledgement is seen, the first included"
    );
    assert!(acks.len() < WRITER_WRITES, "killed before it finished");

    let store = Store::open(dir.path())?;
    let config = store.load()?;
    let audit = whole_audit(&store)?;
    let audited: BTreeMap<u64, &AuditEntry> = audit.iter().map(|e| (e.revision, e)).collect();
    let mut last_by_state: BTreeMap<StateCode, (usize, u64)> = BTreeMap::new();
    for &(index, state, revision) in &acks {
        let entry = audited
            .get(&revision)
            .ok_or_else(|| format!("acknowledged revision {revision} (write {index}) is lost"))?;
        assert_eq!(entry.target, format!("rules/{state}"));
        assert_eq!(entry.after, Some(json(&writer_rule(index))));
        last_by_state.insert(state, (index, revision));
    }
    for (state, (index, revision)) in last_by_state {
        let stored = config.rules[&state];
        // The row holds this write or a later one the writer committed but had not yet
        // acknowledged when it died.
        assert!(stored.revision >= revision, "{state}");
        if stored.revision == revision {
            assert_eq!(stored.value, writer_rule(index));
        }
    }
    let max_acked = acks.iter().map(|ack| ack.2).max().unwrap_or(0);
    assert!(config.revision >= max_acked);
    let distinct: BTreeSet<u64> = acks.iter().map(|ack| ack.2).collect();
    assert_eq!(distinct.len(), acks.len(), "revisions are unique");
    Ok(())
}
