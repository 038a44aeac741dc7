//! TensorBoard event files, written by hand.
//!
//! An event file is a sequence of TFRecords, each an `Event` protobuf:
//!
//! ```text
//! u64 LE  length of data
//! u32 LE  masked crc32c of the 8 length bytes
//! bytes   data (a serialised Event)
//! u32 LE  masked crc32c of data
//! ```
//!
//! with `mask(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8` (wrapping). The first event
//! carries `file_version = "brain.Event:2"`; scalars are `Summary.Value { tag, simple_value }`.
//! Only the fields of TensorFlow's `event.proto` / `summary.proto` that scalars need are
//! declared; field numbers follow those files.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use prost::Message;

use super::error::{HarnessError, Result};

/// The `file_version` of the first event in every file.
pub const FILE_VERSION: &str = "brain.Event:2";

/// `tensorflow.Event`: one record of an event file.
#[derive(Clone, PartialEq, Message)]
pub struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// Global step.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// What the event carries.
    #[prost(oneof = "EventWhat", tags = "3, 5")]
    pub what: Option<EventWhat>,
}

/// The `what` oneof of [`Event`] (the variants scalars need).
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum EventWhat {
    /// The file header, `brain.Event:2`.
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// Summaries (scalars).
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// `tensorflow.Summary`: a set of values logged at one step.
#[derive(Clone, PartialEq, Message)]
pub struct Summary {
    /// The values.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`: one tagged value.
#[derive(Clone, PartialEq, Message)]
pub struct SummaryValue {
    /// The series name, e.g. `eval/mean_return`.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// The value (only scalars are written).
    #[prost(oneof = "SummaryValueKind", tags = "2")]
    pub value: Option<SummaryValueKind>,
}

/// The `value` oneof of [`SummaryValue`].
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum SummaryValueKind {
    /// A scalar.
    #[prost(float, tag = "2")]
    SimpleValue(f32),
}

impl Event {
    /// The scalars of a summary event as `(tag, value)`.
    pub fn scalars(&self) -> Vec<(&str, f32)> {
        match &self.what {
            Some(EventWhat::Summary(s)) => s
                .value
                .iter()
                .filter_map(|v| v.value.as_ref().map(|SummaryValueKind::SimpleValue(x)| (v.tag.as_str(), *x)))
                .collect(),
            _ => Vec::new(),
        }
    }
}

/// TFRecord's CRC mask: rotate right by 15 bits, add a constant.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// Appends one TFRecord holding `data` to `out`.
pub fn write_record(out: &mut impl Write, data: &[u8]) -> std::io::Result<()> {
    let len = (data.len() as u64).to_le_bytes();
    out.write_all(&len)?;
    out.write_all(&masked_crc32c(&len).to_le_bytes())?;
    out.write_all(data)?;
    out.write_all(&masked_crc32c(data).to_le_bytes())
}

/// Splits a TFRecord stream into its records, checking both CRCs of each.
pub fn read_records(bytes: &[u8]) -> std::result::Result<Vec<&[u8]>, String> {
    let mut records = Vec::new();
    let mut pos = 0;
    while pos < bytes.len() {
        let header = bytes.get(pos..pos + 12).ok_or_else(|| format!("truncated record header at byte {pos}"))?;
        let (len_bytes, len_crc) = header.split_at(8);
        let expected = u32::from_le_bytes([len_crc[0], len_crc[1], len_crc[2], len_crc[3]]);
        if masked_crc32c(len_bytes) != expected {
            return Err(format!("length CRC mismatch at byte {pos}"));
        }
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(len_bytes);
        let len = usize::try_from(u64::from_le_bytes(len8)).map_err(|_| format!("record too long at byte {pos}"))?;
        let start = pos + 12;
        let end = start.checked_add(len).ok_or_else(|| format!("record too long at byte {pos}"))?;
        let data = bytes.get(start..end).ok_or_else(|| format!("truncated record data at byte {start}"))?;
        let crc = bytes.get(end..end + 4).ok_or_else(|| format!("truncated data CRC at byte {end}"))?;
        if masked_crc32c(data) != u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]) {
            return Err(format!("data CRC mismatch in the record at byte {pos}"));
        }
        records.push(data);
        pos = end + 4;
    }
    Ok(records)
}

/// Reads and decodes every event of an event file, checking the record framing.
pub fn read_events(path: &Path) -> Result<Vec<Event>> {
    let bytes = std::fs::read(path).map_err(|e| HarnessError::io(path, e))?;
    read_records(&bytes)
        .map_err(|reason| HarnessError::parse(path, reason))?
        .into_iter()
        .map(|data| Event::decode(data).map_err(|e| HarnessError::parse(path, format!("bad Event: {e}"))))
        .collect()
}

fn unix_time(t: SystemTime) -> f64 {
    t.duration_since(UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

fn hostname() -> String {
    let name = std::fs::read_to_string("/etc/hostname").ok().map(|s| s.trim().to_string()).unwrap_or_default();
    let name: String = name.chars().filter(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_')).collect();
    if name.is_empty() { "localhost".into() } else { name }
}

/// Writes scalars to `events.out.tfevents.<unix seconds>.<host>.<pid>.<n>` in a folder.
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
    /// Reused encoding buffer, so logging a scalar allocates only the tag.
    buf: Vec<u8>,
}

impl EventWriter {
    /// Creates a new event file in `dir` and writes the `brain.Event:2` header. The name ends
    /// in a per-process counter, so two writers started in the same second never collide.
    pub fn create(dir: &Path) -> Result<Self> {
        static COUNTER: AtomicU64 = AtomicU64::new(0);
        let now = SystemTime::now();
        let secs = now.duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
        let host = hostname();
        let pid = std::process::id();
        loop {
            let n = COUNTER.fetch_add(1, Ordering::Relaxed);
            let path = dir.join(format!("events.out.tfevents.{secs}.{host}.{pid}.{n}"));
            match Self::create_file(&path, now) {
                Err(HarnessError::Io { source, .. }) if source.kind() == std::io::ErrorKind::AlreadyExists => continue,
                other => return other,
            }
        }
    }

    /// Creates the event file `path` (its name should contain `tfevents` for TensorBoard to
    /// find it), with the header's wall time `now`.
    pub fn create_file(path: &Path, now: SystemTime) -> Result<Self> {
        let file = OpenOptions::new().write(true).create_new(true).open(path).map_err(|e| HarnessError::io(path, e))?;
        let mut writer = EventWriter { out: BufWriter::new(file), path: path.to_path_buf(), buf: Vec::new() };
        let header =
            Event { wall_time: unix_time(now), step: 0, what: Some(EventWhat::FileVersion(FILE_VERSION.into())) };
        writer.write_event(&header)?;
        writer.flush()?;
        Ok(writer)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one event.
    pub fn write_event(&mut self, event: &Event) -> Result<()> {
        self.buf.clear();
        event.encode(&mut self.buf).map_err(|e| HarnessError::InvalidArgument(format!("cannot encode event: {e}")))?;
        write_record(&mut self.out, &self.buf).map_err(|e| HarnessError::io(&self.path, e))
    }

    /// Appends a scalar `tag = value` at `step`, stamped with the current time.
    pub fn add_scalar(&mut self, tag: &str, value: f32, step: i64) -> Result<()> {
        self.add_scalar_at(tag, value, step, SystemTime::now())
    }

    /// Appends a scalar with an explicit wall time.
    pub fn add_scalar_at(&mut self, tag: &str, value: f32, step: i64, time: SystemTime) -> Result<()> {
        let event = Event {
            wall_time: unix_time(time),
            step,
            what: Some(EventWhat::Summary(Summary {
                value: vec![SummaryValue { tag: tag.to_string(), value: Some(SummaryValueKind::SimpleValue(value)) }],
            })),
        };
        self.write_event(&event)
    }

    /// Writes buffered events to the file.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| HarnessError::io(&self.path, e))
    }
}

impl Drop for EventWriter {
    fn drop(&mut self) {
        // Errors cannot be reported from drop; call `flush` to see them.
        let _ = self.out.flush();
    }
}
