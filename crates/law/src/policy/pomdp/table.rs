//! The solved Q table as bytes, for the service's cache on disk.
//!
//! Layout, little-endian:
//!
//! | bytes | field |
//! |---|---|
//! | 8 | magic `CWQMDP\0\0` |
//! | 4 | format version |
//! | 4 | actions |
//! | 8 | model key ([`PomdpModel::key`]) |
//! | 4 | speed cells |
//! | 4 | pedestrian states x postures |
//! | 4 | distance cells |
//! | 4 | value-iteration sweeps |
//! | 8 | final Bellman residual (f64) |
//! | 8 | number of Q entries |
//! | 8 | FNV-1a of the Q bytes |
//! | 8 n | Q entries (f64) |
//!
//! A table is accepted only for the model it was solved for (same key, same grid),
//! whole (the length matches) and intact (the checksum matches, every entry finite).

use super::model::{Fnv64, PomdpModel, ACTION_COUNT, PEDESTRIAN_STATES, POSTURES};
use super::solve::QTable;

const MAGIC: &[u8; 8] = b"CWQMDP\0\0";
/// Version of the byte layout.
pub const TABLE_FORMAT_VERSION: u32 = 1;
const HEADER_LEN: usize = 8 + 4 + 4 + 8 + 4 + 4 + 4 + 4 + 8 + 8 + 8;

/// Why cached bytes were not taken.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    #[error("{0} bytes is shorter than the {HEADER_LEN}-byte header")]
    Truncated(usize),
    #[error("not a Q table (bad magic)")]
    Magic,
    #[error("format version {found}, this build reads {TABLE_FORMAT_VERSION}")]
    Version { found: u32 },
    #[error("solved for model {found:016x}, the parameters now give {expected:016x}")]
    Key { found: u64, expected: u64 },
    #[error("grid {found:?} does not match the model's {expected:?}")]
    Grid { found: [u32; 4], expected: [u32; 4] },
    #[error("{found} bytes of entries, the header announces {expected}")]
    Length { found: usize, expected: usize },
    #[error("checksum {found:016x} does not match the entries' {computed:016x}")]
    Checksum { found: u64, computed: u64 },
    #[error("entry {index} is not a finite number")]
    NotFinite { index: usize },
}

fn grid_of(model: &PomdpModel) -> [u32; 4] {
    [
        ACTION_COUNT as u32,
        model.speed_cells() as u32,
        (PEDESTRIAN_STATES * POSTURES.len()) as u32,
        model.distance_cells() as u32,
    ]
}

fn checksum(bytes: &[u8]) -> u64 {
    let mut hash = Fnv64::new();
    hash.write(bytes);
    hash.finish()
}

impl QTable {
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut entries = Vec::with_capacity(self.values.len() * 8);
        for q in &self.values {
            entries.extend_from_slice(&q.to_le_bytes());
        }
        let [actions, speeds, pedestrian, distances] = grid_of(&self.model);
        let mut out = Vec::with_capacity(HEADER_LEN + entries.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&TABLE_FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&actions.to_le_bytes());
        out.extend_from_slice(&self.model.key().to_le_bytes());
        out.extend_from_slice(&speeds.to_le_bytes());
        out.extend_from_slice(&pedestrian.to_le_bytes());
        out.extend_from_slice(&distances.to_le_bytes());
        out.extend_from_slice(&self.iterations.to_le_bytes());
        out.extend_from_slice(&self.residual.to_le_bytes());
        out.extend_from_slice(&(self.values.len() as u64).to_le_bytes());
        out.extend_from_slice(&checksum(&entries).to_le_bytes());
        out.extend_from_slice(&entries);
        out
    }

    /// The table in `bytes`, if it is whole, intact and solved for `model`.
    pub fn from_bytes(bytes: &[u8], model: &PomdpModel) -> Result<QTable, TableError> {
        if bytes.len() < HEADER_LEN {
            return Err(TableError::Truncated(bytes.len()));
        }
        let mut reader = Reader { bytes, at: 0 };
        if reader.take::<8>() != *MAGIC {
            return Err(TableError::Magic);
        }
        let version = u32::from_le_bytes(reader.take());
        if version != TABLE_FORMAT_VERSION {
            return Err(TableError::Version { found: version });
        }
        let actions = u32::from_le_bytes(reader.take());
        let key = u64::from_le_bytes(reader.take());
        if key != model.key() {
            return Err(TableError::Key {
                found: key,
                expected: model.key(),
            });
        }
        let speeds = u32::from_le_bytes(reader.take());
        let pedestrian = u32::from_le_bytes(reader.take());
        let distances = u32::from_le_bytes(reader.take());
        let found = [actions, speeds, pedestrian, distances];
        if found != grid_of(model) {
            return Err(TableError::Grid {
                found,
                expected: grid_of(model),
            });
        }
        let iterations = u32::from_le_bytes(reader.take());
        let residual = f64::from_le_bytes(reader.take());
        let count = u64::from_le_bytes(reader.take());
        let stored_checksum = u64::from_le_bytes(reader.take());
        let entries = &bytes[HEADER_LEN..];
        let expected_len = model.table_len() * 8;
        if count != model.table_len() as u64 || entries.len() != expected_len {
            return Err(TableError::Length {
                found: entries.len(),
                expected: expected_len,
            });
        }
        let computed = checksum(entries);
        if computed != stored_checksum {
            return Err(TableError::Checksum {
                found: stored_checksum,
                computed,
            });
        }
        let mut values = Vec::with_capacity(model.table_len());
        for (index, chunk) in entries.chunks_exact(8).enumerate() {
            let mut raw = [0u8; 8];
            raw.copy_from_slice(chunk);
            let q = f64::from_le_bytes(raw);
            if !q.is_finite() {
                return Err(TableError::NotFinite { index });
            }
            values.push(q);
        }
        Ok(QTable {
            model: *model,
            values,
            iterations,
            residual,
        })
    }
}

/// Reads the fixed-size header fields in order (the length was checked up front).
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.bytes[self.at..self.at + N]);
        self.at += N;
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::pomdp::rates::PedestrianRates;
    use crate::policy::pomdp::solve::solve;
    use crate::ControllerParams;

    fn solved() -> (PomdpModel, QTable) {
        let params = ControllerParams::SIMULATION
            .validate()
            .unwrap_or_else(|e| panic!("{e}"));
        let rates = PedestrianRates::shipped().unwrap_or_else(|e| panic!("{e}"));
        let model = PomdpModel::new(&params, &rates).unwrap_or_else(|e| panic!("{e}"));
        let table = solve(&model).unwrap_or_else(|e| panic!("{e}"));
        (model, table)
    }

    #[test]
    fn a_table_round_trips_bit_for_bit() {
        let (model, table) = solved();
        let bytes = table.to_bytes();
        assert_eq!(bytes.len(), HEADER_LEN + 8 * model.table_len());
        let loaded = QTable::from_bytes(&bytes, &model).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(loaded.iterations(), table.iterations());
        assert_eq!(loaded.residual().to_bits(), table.residual().to_bits());
        assert!(loaded
            .values()
            .iter()
            .zip(table.values())
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    #[test]
    fn damaged_or_foreign_tables_are_refused_with_the_reason() {
        let (model, table) = solved();
        let bytes = table.to_bytes();
        assert!(matches!(
            QTable::from_bytes(&bytes[..20], &model),
            Err(TableError::Truncated(20))
        ));
        assert!(matches!(
            QTable::from_bytes(&bytes[..bytes.len() - 8], &model),
            Err(TableError::Length { .. })
        ));
        let mut flipped = bytes.clone();
        let last = flipped.len() - 3;
        flipped[last] ^= 0x10;
        assert!(matches!(
            QTable::from_bytes(&flipped, &model),
            Err(TableError::Checksum { .. })
        ));
        let mut magic = bytes.clone();
        magic[0] = b'X';
        assert_eq!(QTable::from_bytes(&magic, &model), Err(TableError::Magic));
        let mut version = bytes.clone();
        version[8] = 9;
        assert_eq!(
            QTable::from_bytes(&version, &model),
            Err(TableError::Version { found: 9 })
        );
        let mut other = model;
        other.reference_speed_mps = 7.0;
        assert!(matches!(
            QTable::from_bytes(&bytes, &other),
            Err(TableError::Key { .. })
        ));
    }
}
