//! CDR as rmw_zenoh and zenoh-bridge-ros2dds carry it: XCDR1 with the 4-byte
//! encapsulation header (`00 01 00 00`, plain CDR little-endian; `00 00 00 00` is
//! big-endian), then the message, every primitive aligned to its size from the byte after
//! the header. The encoding itself is the `cdr-encoding` crate's.

use byteorder::{BigEndian, LittleEndian};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// The header of a little-endian plain-CDR payload.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Largest payload decoded, bytes: a perception with a full set of tracks is some 1.2 KB.
pub const MAX_PAYLOAD_BYTES: usize = 64 * 1024;

/// A payload that is not the message it should be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("{0} bytes, more than {MAX_PAYLOAD_BYTES}")]
    TooLarge(usize),
    #[error("no CDR encapsulation header")]
    Truncated,
    #[error("encapsulation {0:02x?} is not plain CDR (00 00 or 00 01)")]
    Encapsulation([u8; 2]),
    #[error("not the message: {0}")]
    Body(String),
}

/// `message` as a little-endian CDR payload, header included.
pub fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, CdrError> {
    let body = cdr_encoding::to_vec::<T, LittleEndian>(message)
        .map_err(|err| CdrError::Body(err.to_string()))?;
    let mut payload = Vec::with_capacity(HEADER_LE.len() + body.len());
    payload.extend_from_slice(&HEADER_LE);
    payload.extend_from_slice(&body);
    Ok(payload)
}

/// A CDR payload as `T`, in either byte order. Padding after the message (a sender may
/// round its payload up to a multiple of 4) is ignored.
pub fn decode<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    if payload.len() > MAX_PAYLOAD_BYTES {
        return Err(CdrError::TooLarge(payload.len()));
    }
    let (Some(header), Some(body)) = (payload.get(..4), payload.get(4..)) else {
        return Err(CdrError::Truncated);
    };
    let decoded = match [header[0], header[1]] {
        [0x00, 0x01] => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        [0x00, 0x00] => cdr_encoding::from_bytes::<T, BigEndian>(body),
        other => return Err(CdrError::Encapsulation(other)),
    };
    decoded
        .map(|(message, _consumed)| message)
        .map_err(|err| CdrError::Body(err.to_string()))
}
