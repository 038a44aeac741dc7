//! Byte snapshots of run-time state, for resuming a run exactly where it stopped.
//!
//! A training run's future depends on more than its weights: the environments' physical
//! states, episode counters and random generators, the vector env's current observations,
//! running statistics, the replay buffer. Everything that can continue bit for bit writes
//! itself into a [`SnapshotWriter`] and reads itself back from a [`SnapshotReader`] in the
//! same order. Each component opens with a named section, so reading a snapshot into the
//! wrong stack (another env, another wrapper order) fails naming both sides instead of
//! misreading numbers.
//!
//! [`write_file`] frames the bytes (magic, format, length, CRC-32C) and writes them to a
//! temporary file that is renamed into place; [`read_file`] refuses a torn or corrupt file.

use std::path::Path;

use crate::error::{CoreError, Result};
use crate::seeding::DeepRng;

/// Appends state to a byte buffer (little-endian).
#[derive(Debug, Default)]
pub struct SnapshotWriter {
    bytes: Vec<u8>,
}

impl SnapshotWriter {
    /// An empty snapshot.
    pub fn new() -> Self {
        Self::default()
    }

    /// Opens a named section (a component's state follows).
    pub fn section(&mut self, name: &str) {
        self.usize(name.len());
        self.bytes.extend_from_slice(name.as_bytes());
    }

    /// One `u64`.
    pub fn u64(&mut self, value: u64) {
        self.bytes.extend_from_slice(&value.to_le_bytes());
    }

    /// One `usize` (stored as `u64`).
    pub fn usize(&mut self, value: usize) {
        self.u64(value as u64);
    }

    /// One `bool`.
    pub fn bool(&mut self, value: bool) {
        self.bytes.push(u8::from(value));
    }

    /// One `f64`, bit for bit.
    pub fn f64(&mut self, value: f64) {
        self.u64(value.to_bits());
    }

    /// A length-prefixed slice of `f64`.
    pub fn f64s(&mut self, values: &[f64]) {
        self.usize(values.len());
        self.bytes.reserve(values.len() * 8);
        for v in values {
            self.f64(*v);
        }
    }

    /// A length-prefixed slice of `f32`.
    pub fn f32s(&mut self, values: &[f32]) {
        self.usize(values.len());
        self.bytes.reserve(values.len() * 4);
        for v in values {
            self.bytes.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }

    /// A length-prefixed slice of `u64`.
    pub fn u64s(&mut self, values: &[u64]) {
        self.usize(values.len());
        for v in values {
            self.u64(*v);
        }
    }

    /// A length-prefixed slice of `usize`.
    pub fn usizes(&mut self, values: &[usize]) {
        self.usize(values.len());
        for v in values {
            self.usize(*v);
        }
    }

    /// A length-prefixed slice of `bool`.
    pub fn bools(&mut self, values: &[bool]) {
        self.usize(values.len());
        self.bytes.extend(values.iter().map(|&b| u8::from(b)));
    }

    /// A length-prefixed UTF-8 string.
    pub fn str(&mut self, value: &str) {
        self.usize(value.len());
        self.bytes.extend_from_slice(value.as_bytes());
    }

    /// A random generator's whole state (seed, stream, position), so it continues its stream.
    pub fn rng(&mut self, rng: &DeepRng) {
        self.bytes.extend_from_slice(&rng.get_seed());
        self.u64(rng.get_stream());
        self.bytes.extend_from_slice(&rng.get_word_pos().to_le_bytes());
    }

    /// An optional `u64` (a flag, then the value).
    pub fn opt_u64(&mut self, value: Option<u64>) {
        self.bool(value.is_some());
        self.u64(value.unwrap_or(0));
    }

    /// Bytes written so far.
    pub fn len(&self) -> usize {
        self.bytes.len()
    }

    /// Whether nothing was written.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// The bytes.
    pub fn into_bytes(self) -> Vec<u8> {
        self.bytes
    }
}

/// Reads state back in the order a [`SnapshotWriter`] wrote it; every read checks that the
/// bytes are there, so a short or foreign snapshot is an error, never a panic.
#[derive(Debug)]
pub struct SnapshotReader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> SnapshotReader<'a> {
    /// Reads `bytes` from the start.
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, pos: 0 }
    }

    fn error(&self, what: impl std::fmt::Display) -> CoreError {
        CoreError::Snapshot(format!("{what} (at byte {} of {})", self.pos, self.bytes.len()))
    }

    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&end| end <= self.bytes.len());
        let Some(end) = end else {
            return Err(self.error(format!("the snapshot ends before {what} ({n} bytes)")));
        };
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        let mut out = [0u8; N];
        out.copy_from_slice(self.take(N, what)?);
        Ok(out)
    }

    /// Expects the section `name`; errors naming both if another one is there.
    pub fn section(&mut self, name: &str) -> Result<()> {
        let start = self.pos;
        if start == self.bytes.len() {
            return Err(self.error(format!("expected the state of {name}, found the end of the snapshot")));
        }
        let len = self.usize()?;
        if len > 256 {
            self.pos = start;
            return Err(self.error(format!("expected the state of {name}, found no section name")));
        }
        let found = self.take(len, "a section name")?;
        if found != name.as_bytes() {
            let found = String::from_utf8_lossy(found).into_owned();
            self.pos = start;
            return Err(self.error(format!("expected the state of {name}, found the state of {found}")));
        }
        Ok(())
    }

    /// One `u64`.
    pub fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.array("a number")?))
    }

    /// One `usize`; errors if it does not fit this machine's `usize`.
    pub fn usize(&mut self) -> Result<usize> {
        let v = self.u64()?;
        usize::try_from(v).map_err(|_| self.error(format!("count {v} does not fit in memory")))
    }

    /// One `bool`.
    pub fn bool(&mut self) -> Result<bool> {
        match self.take(1, "a flag")?[0] {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(self.error(format!("flag byte {b} is neither 0 nor 1"))),
        }
    }

    /// One `f64`.
    pub fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_bits(self.u64()?))
    }

    /// A length prefix of elements of `width` bytes, checked against what is left.
    fn count(&mut self, width: usize, what: &str) -> Result<usize> {
        let n = self.usize()?;
        if n.saturating_mul(width) > self.bytes.len() - self.pos {
            return Err(self.error(format!("{what}: {n} values claimed, fewer bytes left")));
        }
        Ok(n)
    }

    /// A slice of `f64`.
    pub fn f64s(&mut self) -> Result<Vec<f64>> {
        let n = self.count(8, "f64 values")?;
        (0..n).map(|_| self.f64()).collect()
    }

    /// A slice of `f64` into `out`, which must have the saved length.
    pub fn f64s_into(&mut self, out: &mut [f64], what: &str) -> Result<()> {
        let values = self.f64s()?;
        self.check_len(values.len(), out.len(), what)?;
        out.copy_from_slice(&values);
        Ok(())
    }

    /// A slice of `f32`.
    pub fn f32s(&mut self) -> Result<Vec<f32>> {
        let n = self.count(4, "f32 values")?;
        let bytes = self.take(n * 4, "f32 values")?;
        Ok(bytes.chunks_exact(4).map(|c| f32::from_bits(u32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect())
    }

    /// A slice of `f32` into `out`, which must have the saved length.
    pub fn f32s_into(&mut self, out: &mut [f32], what: &str) -> Result<()> {
        let values = self.f32s()?;
        self.check_len(values.len(), out.len(), what)?;
        out.copy_from_slice(&values);
        Ok(())
    }

    /// A slice of `u64`.
    pub fn u64s(&mut self) -> Result<Vec<u64>> {
        let n = self.count(8, "u64 values")?;
        (0..n).map(|_| self.u64()).collect()
    }

    /// A slice of `usize`.
    pub fn usizes(&mut self) -> Result<Vec<usize>> {
        let n = self.count(8, "counts")?;
        (0..n).map(|_| self.usize()).collect()
    }

    /// A slice of `bool`.
    pub fn bools(&mut self) -> Result<Vec<bool>> {
        let n = self.count(1, "flags")?;
        (0..n).map(|_| self.bool()).collect()
    }

    /// A string saved by [`SnapshotWriter::str`].
    pub fn string(&mut self) -> Result<String> {
        let n = self.count(1, "a string")?;
        let bytes = self.take(n, "a string")?;
        String::from_utf8(bytes.to_vec()).map_err(|_| self.error("a string that is not UTF-8"))
    }

    /// A random generator saved by [`SnapshotWriter::rng`].
    pub fn rng(&mut self) -> Result<DeepRng> {
        use rand::SeedableRng;
        let seed: [u8; 32] = self.array("a generator seed")?;
        let stream = self.u64()?;
        let word_pos = u128::from_le_bytes(self.array("a generator position")?);
        let mut rng = DeepRng::from_seed(seed);
        rng.set_stream(stream);
        rng.set_word_pos(word_pos);
        Ok(rng)
    }

    /// An optional `u64`.
    pub fn opt_u64(&mut self) -> Result<Option<u64>> {
        let some = self.bool()?;
        let v = self.u64()?;
        Ok(some.then_some(v))
    }

    /// Errors unless `found == expected`, naming `what`.
    pub fn check_len(&self, found: usize, expected: usize, what: &str) -> Result<()> {
        if found != expected {
            return Err(self.error(format!("{what}: the snapshot holds {found} values, this run has {expected}")));
        }
        Ok(())
    }

    /// Errors if bytes are left over (the snapshot belongs to a larger state).
    pub fn finish(&self) -> Result<()> {
        if self.pos != self.bytes.len() {
            return Err(self.error(format!("{} bytes left over after the last component", self.bytes.len() - self.pos)));
        }
        Ok(())
    }
}

const MAGIC: &[u8; 8] = b"DRLSNAP\0";
const FORMAT: u32 = 1;
const HEADER: usize = 8 + 4 + 8 + 4;

/// Frames `bytes` (magic, format, length, CRC-32C) and writes them to `path` through a
/// temporary file renamed into place, so `path` is never half-written.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |e| CoreError::Io { path: path.display().to_string(), source: e };
    let mut framed = Vec::with_capacity(HEADER + bytes.len());
    framed.extend_from_slice(MAGIC);
    framed.extend_from_slice(&FORMAT.to_le_bytes());
    framed.extend_from_slice(&(bytes.len() as u64).to_le_bytes());
    framed.extend_from_slice(&crc32c::crc32c(bytes).to_le_bytes());
    framed.extend_from_slice(bytes);
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    std::fs::write(&tmp, &framed).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// Reads a file written by [`write_file`], checking its frame and checksum.
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    let parse = |reason: String| CoreError::Parse { path: path.display().to_string(), reason };
    let framed = std::fs::read(path).map_err(|e| CoreError::Io { path: path.display().to_string(), source: e })?;
    if framed.len() < HEADER || &framed[..8] != MAGIC {
        return Err(parse("not a deeprl state snapshot (bad header)".into()));
    }
    let format = u32::from_le_bytes([framed[8], framed[9], framed[10], framed[11]]);
    if format != FORMAT {
        return Err(parse(format!("snapshot format {format}, this build reads {FORMAT}")));
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&framed[12..20]);
    let len = u64::from_le_bytes(len);
    let crc = u32::from_le_bytes([framed[20], framed[21], framed[22], framed[23]]);
    let body = &framed[HEADER..];
    if body.len() as u64 != len {
        return Err(parse(format!("torn snapshot: {} of {len} bytes", body.len())));
    }
    if crc32c::crc32c(body) != crc {
        return Err(parse("corrupt snapshot: checksum mismatch".into()));
    }
    Ok(body.to_vec())
}

#[cfg(test)]
mod tests {
    use rand::{RngExt, SeedableRng};

    use super::*;

    #[test]
    fn values_and_generators_round_trip_bit_for_bit() -> Result<()> {
        let mut rng = DeepRng::seed_from_u64(7);
        let _: u64 = rng.random();
        let mut w = SnapshotWriter::new();
        w.section("thing");
        w.f64(-0.0);
        w.f64s(&[1.5, f64::NAN, f64::INFINITY]);
        w.f32s(&[0.1, -3.0]);
        w.usizes(&[3, 4]);
        w.bools(&[true, false]);
        w.rng(&rng);
        w.opt_u64(Some(9));
        w.str("train/loss");
        let bytes = w.into_bytes();
        let mut r = SnapshotReader::new(&bytes);
        r.section("thing")?;
        assert_eq!(r.f64()?.to_bits(), (-0.0f64).to_bits());
        let v = r.f64s()?;
        assert_eq!((v[0], v[1].is_nan(), v[2]), (1.5, true, f64::INFINITY));
        assert_eq!(r.f32s()?, vec![0.1, -3.0]);
        assert_eq!(r.usizes()?, vec![3, 4]);
        assert_eq!(r.bools()?, vec![true, false]);
        let mut restored = r.rng()?;
        assert_eq!(r.opt_u64()?, Some(9));
        assert_eq!(r.string()?, "train/loss");
        r.finish()?;
        assert_eq!(restored.random::<u64>(), rng.random::<u64>());
        Ok(())
    }

    #[test]
    fn wrong_sections_short_bytes_and_leftovers_are_errors() {
        let mut w = SnapshotWriter::new();
        w.section("TimeLimit");
        w.f64s(&[1.0, 2.0]);
        let bytes = w.into_bytes();
        let err = SnapshotReader::new(&bytes).section("CartPole-v1").unwrap_err().to_string();
        assert!(err.contains("expected the state of CartPole-v1, found the state of TimeLimit"), "{err}");
        let mut r = SnapshotReader::new(&bytes[..bytes.len() - 3]);
        r.section("TimeLimit").unwrap();
        assert!(r.f64s().unwrap_err().to_string().contains("fewer bytes left"));
        let mut r = SnapshotReader::new(&bytes);
        r.section("TimeLimit").unwrap();
        assert!(r.finish().unwrap_err().to_string().contains("left over"));
        // A huge claimed length is refused before anything is allocated.
        let mut huge = Vec::new();
        huge.extend_from_slice(&u64::MAX.to_le_bytes());
        assert!(SnapshotReader::new(&huge).f64s().is_err());
    }

    #[test]
    fn files_are_framed_and_torn_or_corrupt_ones_refused() -> Result<()> {
        let dir = std::env::temp_dir().join(format!("deeprl-snapshot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| CoreError::Io { path: dir.display().to_string(), source: e })?;
        let path = dir.join("state.bin");
        write_file(&path, b"hello state")?;
        assert_eq!(read_file(&path)?, b"hello state");
        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        assert!(read_file(&path).unwrap_err().to_string().contains("checksum"));
        std::fs::write(&path, &bytes[..bytes.len() - 4]).unwrap();
        assert!(read_file(&path).unwrap_err().to_string().contains("torn"));
        std::fs::write(&path, b"junk").unwrap();
        assert!(read_file(&path).unwrap_err().to_string().contains("not a deeprl state snapshot"));
        std::fs::remove_dir_all(&dir).ok();
        Ok(())
    }
}
