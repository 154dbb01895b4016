//! Reading a fuzz input as a sequence of numbers and byte strings.

/// Reads a fuzz input front to back; past its end every read is zero, so any input is a
/// whole case.
pub(crate) struct Input<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Input<'a> {
    pub(crate) fn new(data: &'a [u8]) -> Input<'a> {
        Input { data, at: 0 }
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.at >= self.data.len()
    }

    pub(crate) fn u8(&mut self) -> u8 {
        let byte = self.data.get(self.at).copied().unwrap_or(0);
        self.at += 1;
        byte
    }

    pub(crate) fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    pub(crate) fn u64(&mut self) -> u64 {
        let mut bytes = [0; 8];
        for byte in &mut bytes {
            *byte = self.u8();
        }
        u64::from_le_bytes(bytes)
    }

    /// Up to `len` bytes (fewer at the end of the input).
    pub(crate) fn bytes(&mut self, len: usize) -> &'a [u8] {
        let start = self.at.min(self.data.len());
        let end = start.saturating_add(len).min(self.data.len());
        self.at = end;
        &self.data[start..end]
    }

    pub(crate) fn rest(&mut self) -> &'a [u8] {
        self.bytes(usize::MAX)
    }

    /// A number in `[low, high]` most of the time, and now and then one of the values
    /// that break arithmetic: NaN, the infinities, -0, the extremes, a subnormal.
    pub(crate) fn number(&mut self, low: f64, high: f64) -> f64 {
        let selector = self.u8();
        if selector >= 0xF8 {
            return [
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                -0.0,
                f64::MAX,
                f64::MIN,
                f64::MIN_POSITIVE / 2.0,
                f64::from_bits(self.u64()),
            ][usize::from(selector - 0xF8)];
        }
        let fraction = f64::from(self.u16()) / f64::from(u16::MAX);
        low + (high - low) * fraction
    }
}
