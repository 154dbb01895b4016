//! What a `PerceptionBatch` must pass before any of its perceptions is looked at, and
//! what a vehicle id inside one must be. Pure, so the bus and the fuzz targets share it.

use crosswalk_proto::{self as wire, Message};

use crate::metrics::BatchFault;

/// A batch refused whole.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{detail}")]
pub struct Refused {
    pub fault: BatchFault,
    pub detail: String,
}

/// Decodes a batch payload within [`wire::MAX_BATCH_BYTES`] and
/// [`wire::MAX_BATCH_PERCEPTIONS`].
pub fn decode(payload: &[u8]) -> Result<wire::PerceptionBatch, Refused> {
    if payload.len() > wire::MAX_BATCH_BYTES {
        return Err(Refused {
            fault: BatchFault::Payload,
            detail: format!(
                "{} bytes, more than {}",
                payload.len(),
                wire::MAX_BATCH_BYTES
            ),
        });
    }
    let batch = wire::PerceptionBatch::decode(payload).map_err(|err| Refused {
        fault: BatchFault::Payload,
        detail: format!("not a PerceptionBatch: {err}"),
    })?;
    if batch.perceptions.len() > wire::MAX_BATCH_PERCEPTIONS {
        return Err(Refused {
            fault: BatchFault::Size,
            detail: format!(
                "{} perceptions, more than {}",
                batch.perceptions.len(),
                wire::MAX_BATCH_PERCEPTIONS
            ),
        });
    }
    Ok(batch)
}

/// Whether `id` can name a vehicle: what a vehicle's own key would have as its id
/// chunk, within [`wire::MAX_VEHICLE_ID_BYTES`].
pub fn is_vehicle_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= wire::MAX_VEHICLE_ID_BYTES
        && !id.contains(['/', '*', '$', '?', '#'])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn perception(id: &str) -> wire::Perception {
        wire::Perception {
            vehicle_id: id.to_owned(),
            sequence: 1,
            ..wire::Perception::default()
        }
    }

    #[test]
    fn a_batch_within_the_limits_decodes_whole() {
        let batch = wire::PerceptionBatch {
            perceptions: vec![perception("a"), perception("b")],
        };
        assert_eq!(decode(&batch.encode_to_vec()), Ok(batch));
        assert_eq!(decode(&[]).map(|b| b.perceptions.len()), Ok(0));
    }

    #[test]
    fn each_limit_is_refused_with_its_fault() {
        let fault = |payload: &[u8]| decode(payload).map_err(|r| r.fault).err();
        assert_eq!(fault(&[0xff; 16]), Some(BatchFault::Payload));
        assert_eq!(
            fault(&vec![0; wire::MAX_BATCH_BYTES + 1]),
            Some(BatchFault::Payload)
        );
        let too_many = wire::PerceptionBatch {
            perceptions: vec![perception("a"); wire::MAX_BATCH_PERCEPTIONS + 1],
        };
        assert_eq!(fault(&too_many.encode_to_vec()), Some(BatchFault::Size));
        let most = wire::PerceptionBatch {
            perceptions: vec![perception("a"); wire::MAX_BATCH_PERCEPTIONS],
        };
        assert_eq!(fault(&most.encode_to_vec()), None);
    }

    #[test]
    fn a_vehicle_id_is_one_key_chunk_of_at_most_128_bytes() {
        assert!(is_vehicle_id("car-1"));
        assert!(is_vehicle_id(&"x".repeat(wire::MAX_VEHICLE_ID_BYTES)));
        assert!(!is_vehicle_id(&"x".repeat(wire::MAX_VEHICLE_ID_BYTES + 1)));
        for bad in ["", "a/b", "a*", "$*", "a?b", "a#b"] {
            assert!(!is_vehicle_id(bad), "{bad:?}");
        }
    }
}
