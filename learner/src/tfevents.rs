//! TensorBoard event files: a writer of scalar summaries and a checking reader, with the
//! TFRecord framing and the few protobuf fields of `tensorflow.Event` encoded by hand.
//!
//! A file is a sequence of records, each
//! `u64 LE length | u32 LE masked CRC-32C of the length bytes | data | u32 LE masked CRC-32C
//! of data`, where `mask(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8`. The data of a record
//! is a serialised `Event`: `wall_time` (field 1, double), `step` (2, int64), `file_version`
//! (3, string, `brain.Event:2` in the first record) and `summary` (5, a `Summary` whose
//! repeated field 1 holds `Value { tag = 1 (string), simple_value = 2 (float) }`). Only these
//! fields are written; the reader skips any others.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// The `file_version` of the first record, which TensorBoard checks.
pub const FILE_VERSION: &str = "brain.Event:2";

/// The constant TFRecord adds to a rotated CRC (see [`masked_crc`]).
const MASK_DELTA: u32 = 0xa282_ead8;

/// Errors from reading an event file.
#[derive(Debug, thiserror::Error)]
pub enum TfEventsError {
    /// The file could not be read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        #[source]
        source: io::Error,
    },
    /// The file ends inside a record.
    #[error("record {index} at byte {offset} is truncated: {what}")]
    Truncated {
        /// Number of the record, from 0.
        index: usize,
        /// Byte offset where the record starts.
        offset: u64,
        /// Which part is cut short.
        what: String,
    },
    /// A stored checksum does not match the bytes it covers.
    #[error(
        "record {index} at byte {offset}: CRC of its {part} is {found:#010x}, expected {expected:#010x}"
    )]
    BadCrc {
        /// Number of the record, from 0.
        index: usize,
        /// Byte offset where the record starts.
        offset: u64,
        /// `length` or `data`.
        part: &'static str,
        /// The masked CRC stored in the file.
        found: u32,
        /// The masked CRC of the bytes as read.
        expected: u32,
    },
    /// A record's data is not a well-formed `Event` protobuf.
    #[error("record {index} at byte {offset}: bad Event protobuf: {what}")]
    Protobuf {
        /// Number of the record, from 0.
        index: usize,
        /// Byte offset where the record starts.
        offset: u64,
        /// What is wrong.
        what: String,
    },
}

/// One decoded `Event`: the fields this module writes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Event {
    /// Seconds since the Unix epoch.
    pub wall_time: f64,
    /// The global step (env steps, in stride's files).
    pub step: i64,
    /// `file_version`, set in a file's first record only.
    pub file_version: Option<String>,
    /// The summary's scalar values as (tag, simple_value).
    pub scalars: Vec<(String, f32)>,
}

/// The TFRecord checksum: CRC-32C rotated right by 15 bits plus a constant.
pub fn masked_crc(data: &[u8]) -> u32 {
    mask(crc32c::crc32c(data))
}

fn mask(crc: u32) -> u32 {
    crc.rotate_right(15).wrapping_add(MASK_DELTA)
}

/// Appends scalar summaries to a new event file that TensorBoard reads.
pub struct EventWriter {
    out: BufWriter<File>,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `dir` if needed and a new file in it named
    /// `events.out.tfevents.<unix seconds>.<hostname>.<pid>` (a `.N` suffix is added rather
    /// than overwrite an existing file), and writes the `file_version` record.
    pub fn create(dir: &Path) -> io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        let base = format!(
            "events.out.tfevents.{}.{}.{}",
            now.as_secs(),
            hostname(),
            std::process::id()
        );
        let mut attempt = 0u32;
        let (file, path) = loop {
            let name = match attempt {
                0 => base.clone(),
                n => format!("{base}.{n}"),
            };
            let path = dir.join(name);
            match OpenOptions::new().write(true).create_new(true).open(&path) {
                Ok(file) => break (file, path),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists && attempt < 1000 => {
                    attempt += 1;
                }
                Err(e) => return Err(e),
            }
        };
        let mut writer = Self {
            out: BufWriter::new(file),
            path,
        };
        let first = Event {
            wall_time: now.as_secs_f64(),
            file_version: Some(FILE_VERSION.to_string()),
            ..Event::default()
        };
        writer.write_record(&encode_event(&first))?;
        writer.flush()?;
        Ok(writer)
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one scalar `value` under `tag` at `step`, stamped `wall_time` (Unix seconds).
    pub fn scalar(&mut self, tag: &str, step: i64, value: f32, wall_time: f64) -> io::Result<()> {
        self.scalars(step, wall_time, &[(tag, value)])
    }

    /// Appends one event carrying several (tag, value) scalars at `step`.
    pub fn scalars(&mut self, step: i64, wall_time: f64, values: &[(&str, f32)]) -> io::Result<()> {
        let event = Event {
            wall_time,
            step,
            file_version: None,
            scalars: values.iter().map(|&(t, v)| (t.to_string(), v)).collect(),
        };
        self.write_record(&encode_event(&event))
    }

    /// Writes buffered records to the file, so that a TensorBoard reading it sees them.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    fn write_record(&mut self, data: &[u8]) -> io::Result<()> {
        let len = (data.len() as u64).to_le_bytes();
        self.out.write_all(&len)?;
        self.out.write_all(&masked_crc(&len).to_le_bytes())?;
        self.out.write_all(data)?;
        self.out.write_all(&masked_crc(data).to_le_bytes())
    }
}

/// The machine's name for the file name: `/etc/hostname`, or `localhost` when that is missing
/// or empty. Characters other than letters, digits, `-` and `.` become `_`.
fn hostname() -> String {
    let name = std::fs::read_to_string("/etc/hostname").unwrap_or_default();
    let name: String = name
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                c
            } else {
                '_'
            }
        })
        .collect();
    if name.is_empty() {
        "localhost".to_string()
    } else {
        name
    }
}

/// Reads every record of an event file, checking both CRCs of each, and decodes the events.
pub fn read_events(path: &Path) -> Result<Vec<Event>, TfEventsError> {
    let bytes = std::fs::read(path).map_err(|source| TfEventsError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse_records(&bytes)
}

/// Splits `bytes` into records, verifies them and decodes each as an [`Event`].
pub fn parse_records(bytes: &[u8]) -> Result<Vec<Event>, TfEventsError> {
    let mut events = Vec::new();
    let mut pos = 0usize;
    while pos < bytes.len() {
        let index = events.len();
        let offset = pos as u64;
        let truncated = |what: String| TfEventsError::Truncated {
            index,
            offset,
            what,
        };
        let rest = &bytes[pos..];
        if rest.len() < 12 {
            return Err(truncated(format!(
                "{} of the 12 header bytes present",
                rest.len()
            )));
        }
        let len_bytes = &rest[..8];
        let check = |part, stored: &[u8], covered: &[u8]| {
            let found = u32::from_le_bytes([stored[0], stored[1], stored[2], stored[3]]);
            let expected = masked_crc(covered);
            if found == expected {
                Ok(())
            } else {
                Err(TfEventsError::BadCrc {
                    index,
                    offset,
                    part,
                    found,
                    expected,
                })
            }
        };
        check("length", &rest[8..12], len_bytes)?;
        let mut len_le = [0u8; 8];
        len_le.copy_from_slice(len_bytes);
        let len = u64::from_le_bytes(len_le);
        let available = rest.len() as u64 - 12;
        if len.saturating_add(4) > available {
            return Err(truncated(format!(
                "length {len} + 4 CRC bytes, {available} bytes left"
            )));
        }
        let len = len as usize;
        let data = &rest[12..12 + len];
        check("data", &rest[12 + len..16 + len], data)?;
        let event = decode_event(data).map_err(|what| TfEventsError::Protobuf {
            index,
            offset,
            what,
        })?;
        events.push(event);
        pos += 16 + len;
    }
    Ok(events)
}

// Protobuf wire types.
const VARINT: u8 = 0;
const FIXED64: u8 = 1;
const LEN: u8 = 2;
const FIXED32: u8 = 5;

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

fn put_key(out: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(out, (u64::from(field) << 3) | u64::from(wire));
}

fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_key(out, field, LEN);
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// Serialises an [`Event`] (fields in number order, defaults left out as proto3 does).
fn encode_event(event: &Event) -> Vec<u8> {
    let mut out = Vec::new();
    put_key(&mut out, 1, FIXED64);
    out.extend_from_slice(&event.wall_time.to_le_bytes());
    if event.step != 0 {
        put_key(&mut out, 2, VARINT);
        // int64 is encoded as the two's-complement bits, so negatives take 10 bytes.
        put_varint(&mut out, event.step as u64);
    }
    if let Some(version) = &event.file_version {
        put_bytes(&mut out, 3, version.as_bytes());
    }
    if !event.scalars.is_empty() {
        let mut summary = Vec::new();
        for (tag, value) in &event.scalars {
            let mut v = Vec::new();
            put_bytes(&mut v, 1, tag.as_bytes());
            put_key(&mut v, 2, FIXED32);
            v.extend_from_slice(&value.to_le_bytes());
            put_bytes(&mut summary, 1, &v);
        }
        put_bytes(&mut out, 5, &summary);
    }
    out
}

/// A cursor over protobuf bytes.
struct Wire<'a> {
    buf: &'a [u8],
    pos: usize,
}

/// A decoded field value.
enum Field<'a> {
    Varint(u64),
    Fixed64([u8; 8]),
    Fixed32([u8; 4]),
    Bytes(&'a [u8]),
}

impl<'a> Wire<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.buf.len())
            .ok_or_else(|| format!("{n} bytes needed at byte {}", self.pos))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn varint(&mut self) -> Result<u64, String> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let b = self.take(1)?[0];
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(format!(
            "varint longer than 10 bytes before byte {}",
            self.pos
        ))
    }

    /// The next (field number, value), or `None` at the end.
    fn field(&mut self) -> Result<Option<(u64, Field<'a>)>, String> {
        if self.pos == self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let value = match (key & 7) as u8 {
            VARINT => Field::Varint(self.varint()?),
            FIXED64 => Field::Fixed64(self.take(8)?.try_into().map_err(|_| "fixed64")?),
            FIXED32 => Field::Fixed32(self.take(4)?.try_into().map_err(|_| "fixed32")?),
            LEN => {
                let n = usize::try_from(self.varint()?).map_err(|_| "length overflows")?;
                Field::Bytes(self.take(n)?)
            }
            wire => {
                return Err(format!(
                    "unsupported wire type {wire} of field {}",
                    key >> 3
                ));
            }
        };
        Ok(Some((key >> 3, value)))
    }
}

fn text(bytes: &[u8], what: &str) -> Result<String, String> {
    String::from_utf8(bytes.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
}

fn decode_event(data: &[u8]) -> Result<Event, String> {
    let mut event = Event::default();
    let mut wire = Wire::new(data);
    while let Some((number, value)) = wire.field()? {
        match (number, value) {
            (1, Field::Fixed64(b)) => event.wall_time = f64::from_le_bytes(b),
            (2, Field::Varint(v)) => event.step = v as i64,
            (3, Field::Bytes(b)) => event.file_version = Some(text(b, "file_version")?),
            (5, Field::Bytes(b)) => decode_summary(b, &mut event.scalars)?,
            (1 | 2 | 3 | 5, _) => return Err(format!("field {number} has the wrong wire type")),
            _ => {}
        }
    }
    Ok(event)
}

fn decode_summary(data: &[u8], scalars: &mut Vec<(String, f32)>) -> Result<(), String> {
    let mut wire = Wire::new(data);
    while let Some((number, value)) = wire.field()? {
        if let (1, Field::Bytes(b)) = (number, value) {
            let mut tag = String::new();
            let mut simple = None;
            let mut inner = Wire::new(b);
            while let Some((n, v)) = inner.field()? {
                match (n, v) {
                    (1, Field::Bytes(t)) => tag = text(t, "tag")?,
                    (2, Field::Fixed32(f)) => simple = Some(f32::from_le_bytes(f)),
                    _ => {}
                }
            }
            // Values of other kinds (images, histograms) carry no simple_value.
            if let Some(value) = simple {
                scalars.push((tag, value));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("stride-tfevents-{name}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        dir
    }

    fn write_sample(dir: &Path) -> PathBuf {
        let mut w = EventWriter::create(dir).expect("create");
        w.scalar("charts/episodic_return", 2048, -97.5, 1.7e9)
            .expect("scalar");
        w.scalars(
            4096,
            1.7e9 + 1.25,
            &[("losses/entropy", 5.67), ("charts/SPS", 12_000.0)],
        )
        .expect("scalars");
        w.scalar("negative/step", -3, f32::NAN, 0.5)
            .expect("scalar");
        w.flush().expect("flush");
        w.path().to_path_buf()
    }

    #[test]
    fn crc32c_and_mask_of_the_check_string() {
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // The spec's shift formula, written out to check the code's rotate_right against it.
        #[allow(clippy::manual_rotate)]
        let rotated = (0xE306_9283u32 >> 15) | (0xE306_9283u32 << 17);
        assert_eq!(rotated, 0x2507_C60D);
        assert_eq!(
            masked_crc(b"123456789"),
            0x2507_C60Du32.wrapping_add(0xa282_ead8)
        );
        assert_eq!(masked_crc(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn events_round_trip_through_a_file() {
        let dir = temp_dir("roundtrip");
        let path = write_sample(&dir);
        let name = path.file_name().and_then(|n| n.to_str()).expect("name");
        assert!(name.starts_with("events.out.tfevents."), "{name}");
        assert!(
            name.ends_with(&format!(".{}", std::process::id())),
            "{name}"
        );
        let events = read_events(&path).expect("read");
        assert_eq!(events.len(), 4);
        assert_eq!(events[0].file_version.as_deref(), Some(FILE_VERSION));
        assert!(events[0].scalars.is_empty());
        assert_eq!(events[1].step, 2048);
        assert_eq!(events[1].wall_time, 1.7e9);
        assert_eq!(
            events[1].scalars,
            vec![("charts/episodic_return".to_string(), -97.5)]
        );
        assert_eq!(events[2].wall_time, 1.7e9 + 1.25);
        assert_eq!(events[2].scalars.len(), 2);
        assert_eq!(events[2].scalars[1], ("charts/SPS".to_string(), 12_000.0));
        assert_eq!(events[3].step, -3);
        assert!(events[3].scalars[0].1.is_nan());
        // A second writer in the same second and process does not overwrite the first file.
        let other = EventWriter::create(&dir).expect("second");
        assert_ne!(other.path(), path);
        assert_eq!(read_events(&path).expect("reread").len(), 4);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_known_event_encodes_to_the_expected_bytes() {
        let event = Event {
            wall_time: 0.0,
            step: 300,
            file_version: None,
            scalars: vec![("a".to_string(), 1.0)],
        };
        let mut expected = vec![0x09, 0, 0, 0, 0, 0, 0, 0, 0, 0x10, 0xAC, 0x02];
        // summary (5, len 10) > value (1, len 8) > tag "a", simple_value 1.0f32.
        expected.extend([0x2A, 10, 0x0A, 8, 0x0A, 1, b'a', 0x15, 0, 0, 0x80, 0x3F]);
        assert_eq!(encode_event(&event), expected);
        assert_eq!(decode_event(&expected).expect("decode"), event);
    }

    #[test]
    fn a_flipped_byte_is_reported_with_its_record() {
        let dir = temp_dir("flip");
        let path = write_sample(&dir);
        let good = std::fs::read(&path).expect("read");
        let first_len = 16 + u64::from_le_bytes(good[..8].try_into().expect("8")) as usize;
        // A byte in the second record's data, then one in its length.
        for (at, part) in [(first_len + 14, "data"), (first_len + 1, "length")] {
            let mut bad = good.clone();
            bad[at] ^= 0x01;
            match parse_records(&bad) {
                Err(TfEventsError::BadCrc {
                    index,
                    offset,
                    part: p,
                    ..
                }) => {
                    assert_eq!((index, offset, p), (1, first_len as u64, part));
                }
                other => panic!("flip at {at}: {other:?}"),
            }
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_truncated_file_is_reported_with_its_record() {
        let dir = temp_dir("truncated");
        let path = write_sample(&dir);
        let good = std::fs::read(&path).expect("read");
        for cut in [good.len() - 1, good.len() - 20, 5] {
            match parse_records(&good[..cut]) {
                Err(e @ TfEventsError::Truncated { .. }) => {
                    let message = e.to_string();
                    assert!(message.contains("truncated"), "{message}");
                }
                other => panic!("cut at {cut}: {other:?}"),
            }
        }
        assert!(parse_records(&[]).expect("empty").is_empty());
        let missing = read_events(&dir.join("nope"));
        assert!(matches!(missing, Err(TfEventsError::Io { .. })));
        std::fs::remove_dir_all(&dir).ok();
    }
}
