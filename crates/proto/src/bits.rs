//! Bit-level reading and writing of RTCM 3 payloads: big-endian, MSB first,
//! unsigned (DF uint), two's-complement signed (DF int) and sign-magnitude
//! (DF intS) fields (RTCM 10403.3 table 3.3-1).

/// Reads fields from a payload. Reading past the end is reported, never a panic.
#[derive(Debug, Clone)]
pub struct BitReader<'a> {
    data: &'a [u8],
    pos: usize,
}

/// Reading past the end of a payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutOfBits {
    pub needed_bits: usize,
    pub have_bits: usize,
}

impl<'a> BitReader<'a> {
    pub fn new(data: &'a [u8]) -> BitReader<'a> {
        BitReader { data, pos: 0 }
    }

    /// Bit position from the start.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bits left to read.
    pub fn remaining(&self) -> usize {
        self.data.len() * 8 - self.pos.min(self.data.len() * 8)
    }

    /// Fails unless `n` more bits are available.
    pub fn ensure(&self, n: usize) -> Result<(), OutOfBits> {
        if self.pos + n > self.data.len() * 8 {
            Err(OutOfBits {
                needed_bits: self.pos + n,
                have_bits: self.data.len() * 8,
            })
        } else {
            Ok(())
        }
    }

    /// Skips `n` bits.
    pub fn skip(&mut self, n: usize) -> Result<(), OutOfBits> {
        self.ensure(n)?;
        self.pos += n;
        Ok(())
    }

    /// An unsigned field of `n` ≤ 64 bits.
    pub fn u(&mut self, n: usize) -> Result<u64, OutOfBits> {
        debug_assert!(n <= 64);
        self.ensure(n)?;
        let mut v = 0u64;
        for _ in 0..n {
            let byte = self.data[self.pos / 8];
            let bit = (byte >> (7 - (self.pos % 8))) & 1;
            v = (v << 1) | u64::from(bit);
            self.pos += 1;
        }
        Ok(v)
    }

    /// An unsigned field of `n` ≤ 32 bits.
    pub fn u32(&mut self, n: usize) -> Result<u32, OutOfBits> {
        debug_assert!(n <= 32);
        Ok(self.u(n)? as u32)
    }

    /// A two's-complement signed field of `n` ≤ 64 bits.
    pub fn i(&mut self, n: usize) -> Result<i64, OutOfBits> {
        let v = self.u(n)?;
        if n == 0 {
            return Ok(0);
        }
        if n < 64 && v & (1u64 << (n - 1)) != 0 {
            Ok((v as i64) - (1i64 << n))
        } else {
            Ok(v as i64)
        }
    }

    /// A sign-magnitude field (intS) of `n` bits: MSB is the sign.
    pub fn sm(&mut self, n: usize) -> Result<i64, OutOfBits> {
        let v = self.u(n)?;
        let mag = (v & ((1u64 << (n - 1)) - 1)) as i64;
        Ok(if v >> (n - 1) & 1 == 1 { -mag } else { mag })
    }

    /// A single bit as bool.
    pub fn flag(&mut self) -> Result<bool, OutOfBits> {
        Ok(self.u(1)? == 1)
    }
}

/// Writes fields into a growing payload, MSB first.
///
/// Fields collect in a 64-bit register and go to the payload a whole byte
/// at a time (at most 7 bits wait in the register between calls), so a
/// field costs a shift and a few byte pushes whatever its width.
#[derive(Debug, Clone, Default)]
pub struct BitWriter {
    data: Vec<u8>,
    /// The low `pending` bits are written but not yet in `data`; the bits
    /// above them are stale (already in `data`).
    acc: u64,
    pending: u32,
    bits: usize,
}

impl BitWriter {
    pub fn new() -> BitWriter {
        BitWriter::default()
    }

    /// A writer appending to `data` (from its end, a byte boundary):
    /// [`Self::into_bytes`] gives `data` back with the fields after it, so
    /// one buffer can take many messages without an allocation each.
    pub fn append_to(data: Vec<u8>) -> BitWriter {
        let bits = data.len() * 8;
        BitWriter {
            data,
            acc: 0,
            pending: 0,
            bits,
        }
    }

    /// Bits written so far.
    pub fn len_bits(&self) -> usize {
        self.bits
    }

    /// Writes the low `n` ≤ 64 bits of `v`.
    pub fn u(&mut self, n: usize, v: u64) {
        debug_assert!(n <= 64, "field of {n} bits");
        if n > 56 {
            // With up to 7 bits waiting, more than 57 would not fit.
            self.u(n - 32, v >> 32);
            self.u(32, v & 0xFFFF_FFFF);
            return;
        }
        if n == 0 {
            return;
        }
        let n32 = n as u32;
        self.acc = (self.acc << n32) | (v & ((1u64 << n32) - 1));
        self.pending += n32;
        self.bits += n;
        while self.pending >= 8 {
            self.pending -= 8;
            self.data.push((self.acc >> self.pending) as u8);
        }
    }

    /// Writes a two's-complement signed value in `n` bits (the caller has range-checked it).
    pub fn i(&mut self, n: usize, v: i64) {
        let mask = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
        self.u(n, (v as u64) & mask);
    }

    /// Writes a sign-magnitude value in `n` bits.
    pub fn sm(&mut self, n: usize, v: i64) {
        let sign = u64::from(v < 0);
        self.u(1, sign);
        self.u(n - 1, v.unsigned_abs());
    }

    /// Writes one bit.
    pub fn flag(&mut self, b: bool) {
        self.u(1, u64::from(b));
    }

    /// The payload, zero-padded to whole bytes.
    pub fn into_bytes(mut self) -> Vec<u8> {
        if self.pending > 0 {
            self.data.push((self.acc << (8 - self.pending)) as u8);
        }
        self.data
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_fields_of_every_width() {
        let mut w = BitWriter::new();
        w.u(12, 1077);
        w.i(22, -1_234_567);
        w.sm(11, -300);
        w.flag(true);
        w.u(64, u64::MAX - 5);
        w.i(1, -1);
        let bytes = w.into_bytes();
        let mut r = BitReader::new(&bytes);
        assert_eq!(r.u(12), Ok(1077));
        assert_eq!(r.i(22), Ok(-1_234_567));
        assert_eq!(r.sm(11), Ok(-300));
        assert_eq!(r.flag(), Ok(true));
        assert_eq!(r.u(64), Ok(u64::MAX - 5));
        assert_eq!(r.i(1), Ok(-1));
        assert!(r.u(8).is_err());
    }

    /// The writer against a bit-at-a-time reference, over fields of every
    /// width (0–64) in pseudo-random order and alignment, values with bits
    /// set above the width (which must be ignored), appended after a
    /// prefix.
    #[test]
    fn matches_a_bit_at_a_time_writer() {
        fn reference(prefix: &[u8], fields: &[(usize, u64)]) -> Vec<u8> {
            let mut out = prefix.to_vec();
            let mut bit = 0usize;
            for &(n, v) in fields {
                for k in (0..n).rev() {
                    if bit.is_multiple_of(8) {
                        out.push(0);
                    }
                    if v >> k & 1 == 1 {
                        let last = out.len() - 1;
                        out[last] |= 0x80 >> (bit % 8);
                    }
                    bit += 1;
                }
            }
            out
        }
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        for round in 0..200 {
            let fields: Vec<(usize, u64)> = (0..(round % 40))
                .map(|_| ((next() % 65) as usize, next()))
                .collect();
            let prefix = [0xD3, round as u8];
            let mut w = BitWriter::append_to(prefix.to_vec());
            for &(n, v) in &fields {
                w.u(n, v);
            }
            let total: usize = fields.iter().map(|f| f.0).sum();
            assert_eq!(w.len_bits(), 16 + total);
            assert_eq!(w.into_bytes(), reference(&prefix, &fields), "round {round}");
        }
    }

    #[test]
    fn reports_reading_past_the_end() {
        let mut r = BitReader::new(&[0xFF]);
        assert_eq!(r.u(4), Ok(15));
        assert_eq!(
            r.u(5),
            Err(OutOfBits {
                needed_bits: 9,
                have_bits: 8
            })
        );
        assert_eq!(r.remaining(), 4);
    }
}
