//! The service's solved POMDP tables: in memory per model, on disk per model key, so
//! a restart loads the table instead of solving it again.
//!
//! The pure library ([`crosswalk_law::policy::pomdp`]) turns bytes into a table and back and
//! says why bytes were refused; the file I/O is here. A file that cannot be read or is
//! refused (truncated, corrupted, another version, another model) is logged with the
//! reason and replaced by a fresh solve.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use crosswalk_law::policy::pomdp::{model_for, PedestrianRates, PomdpError, QmdpPolicy};
use crosswalk_law::Params;

/// Where a policy came from, for logs and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Provenance {
    /// Already in memory.
    Memory,
    /// Loaded from the cache file.
    Cache,
    /// Solved now (and, with a cache directory, written there).
    Solved,
}

/// Solved tables, shared by every settings snapshot.
#[derive(Debug)]
pub struct PomdpTables {
    cache_dir: Option<PathBuf>,
    rates: PedestrianRates,
    loaded: Mutex<HashMap<u64, Arc<QmdpPolicy>>>,
}

impl PomdpTables {
    /// Tables for the shipped pedestrian rates, cached under `cache_dir` (none: solve
    /// on every start).
    pub fn new(cache_dir: Option<PathBuf>, rates: PedestrianRates) -> PomdpTables {
        PomdpTables {
            cache_dir,
            rates,
            loaded: Mutex::new(HashMap::new()),
        }
    }

    /// The cache file of the table for `params`.
    pub fn cache_path(&self, params: &Params) -> Result<Option<PathBuf>, PomdpError> {
        let key = model_for(params, &self.rates)?.key();
        Ok(self.cache_dir.as_ref().map(|dir| file_for(dir, key)))
    }

    /// The policy for `params`, already in memory or not. Does not load or solve.
    pub fn get(&self, params: &Params) -> Option<Arc<QmdpPolicy>> {
        let key = model_for(params, &self.rates).ok()?.key();
        self.lock().get(&key).cloned()
    }

    /// The policy for `params`: from memory, else the cache file, else solved (and
    /// written to the cache). Solving takes a moment: call it off the control loop.
    pub fn policy_for(&self, params: &Params) -> Result<(Arc<QmdpPolicy>, Provenance), PomdpError> {
        let model = model_for(params, &self.rates)?;
        let key = model.key();
        if let Some(policy) = self.lock().get(&key) {
            return Ok((Arc::clone(policy), Provenance::Memory));
        }
        let path = self.cache_dir.as_ref().map(|dir| file_for(dir, key));
        let cached = path
            .as_deref()
            .and_then(|path| load(path, params, &self.rates));
        let (policy, provenance) = match cached {
            Some(policy) => (policy, Provenance::Cache),
            None => {
                let started = Instant::now();
                let policy = QmdpPolicy::solve(params, &self.rates)?;
                tracing::info!(
                    key = format!("{key:016x}"),
                    sweeps = policy.table().iterations(),
                    residual = policy.table().residual(),
                    elapsed_ms = started.elapsed().as_secs_f64() * 1e3,
                    "POMDP solved by value iteration"
                );
                if let Some(path) = &path {
                    if let Err(err) = store(path, &policy.table().to_bytes()) {
                        tracing::warn!(path = %path.display(), error = %err, "POMDP table not cached");
                    }
                }
                (policy, Provenance::Solved)
            }
        };
        let policy = Arc::new(policy);
        self.lock().insert(key, Arc::clone(&policy));
        Ok((policy, provenance))
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<u64, Arc<QmdpPolicy>>> {
        // A panic while holding the lock left the map whole: entries are inserted
        // complete.
        match self.loaded.lock() {
            Ok(guard) => guard,
            Err(poisoned) => poisoned.into_inner(),
        }
    }
}

fn file_for(dir: &Path, key: u64) -> PathBuf {
    dir.join(format!("qmdp-{key:016x}.bin"))
}

fn load(path: &Path, params: &Params, rates: &PedestrianRates) -> Option<QmdpPolicy> {
    let bytes = match std::fs::read(path) {
        Ok(bytes) => bytes,
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => {
            tracing::info!(path = %path.display(), "no cached POMDP table: solving");
            return None;
        }
        Err(err) => {
            tracing::warn!(path = %path.display(), error = %err, "cached POMDP table unreadable: solving again");
            return None;
        }
    };
    match QmdpPolicy::from_cached(&bytes, params, rates) {
        Ok(policy) => {
            tracing::info!(path = %path.display(), "POMDP table loaded from the cache");
            Some(policy)
        }
        Err(err) => {
            tracing::warn!(path = %path.display(), error = %err, "cached POMDP table refused: solving again");
            None
        }
    }
}

/// Writes the table beside its final name, then renames it into place, so a reader
/// never sees half a file.
fn store(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let partial = path.with_extension(format!("partial-{}", std::process::id()));
    std::fs::write(&partial, bytes)?;
    std::fs::rename(&partial, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crosswalk_law::ControllerParams;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("crosswalk-pomdp-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn params() -> Params {
        ControllerParams::SIMULATION
            .validate()
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn rates() -> PedestrianRates {
        PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn a_restart_loads_the_cached_table_bit_for_bit() {
        let dir = scratch("restart");
        let first = PomdpTables::new(Some(dir.clone()), rates());
        let (solved, how) = first
            .policy_for(&params())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(how, Provenance::Solved);
        let (again, how) = first
            .policy_for(&params())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(how, Provenance::Memory);
        assert!(Arc::ptr_eq(&solved, &again));
        let restarted = PomdpTables::new(Some(dir.clone()), rates());
        let (loaded, how) = restarted
            .policy_for(&params())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(how, Provenance::Cache);
        assert!(loaded
            .table()
            .values()
            .iter()
            .zip(solved.table().values())
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_corrupted_cache_file_is_refused_and_solved_again() {
        let dir = scratch("corrupt");
        let tables = PomdpTables::new(Some(dir.clone()), rates());
        let (solved, _) = tables
            .policy_for(&params())
            .unwrap_or_else(|e| panic!("{e}"));
        let path = tables
            .cache_path(&params())
            .unwrap_or_else(|e| panic!("{e}"))
            .unwrap_or_else(|| panic!("a cache directory was given"));
        let mut bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{e}"));
        let middle = bytes.len() / 2;
        bytes[middle] ^= 0xff;
        std::fs::write(&path, &bytes).unwrap_or_else(|e| panic!("{e}"));
        let restarted = PomdpTables::new(Some(dir.clone()), rates());
        let (resolved, how) = restarted
            .policy_for(&params())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(how, Provenance::Solved);
        assert_eq!(resolved.table().values(), solved.table().values());
        // The fresh solve replaced the damaged file.
        let repaired = std::fs::read(&path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(repaired, solved.table().to_bytes());
        // A truncated file is refused too.
        std::fs::write(&path, &repaired[..100]).unwrap_or_else(|e| panic!("{e}"));
        let (_, how) = PomdpTables::new(Some(dir.clone()), rates())
            .policy_for(&params())
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(how, Provenance::Solved);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
