//! An independent reader of TensorBoard event files, for checking what a real run wrote:
//! the TFRecord framing (with both masked CRC-32C checks) and TensorFlow's `Event` and
//! `Summary` messages declared here with prost, field numbers as in TensorFlow's
//! `event.proto` and `summary.proto`. It shares no code with the learner's writer, so a
//! mistake there in the framing, a checksum or a field number shows up as a failure here.

use prost::Message;

/// `tensorflow.Event`, the fields TensorBoard's scalar dashboard reads.
#[derive(Clone, PartialEq, Message)]
pub struct Event {
    /// Seconds since the Unix epoch.
    #[prost(double, tag = "1")]
    pub wall_time: f64,
    /// The global step.
    #[prost(int64, tag = "2")]
    pub step: i64,
    /// What the event carries.
    #[prost(oneof = "What", tags = "3, 5")]
    pub what: Option<What>,
}

/// `Event.what`: the file version of a file's first record, or a summary.
#[derive(Clone, PartialEq, prost::Oneof)]
pub enum What {
    /// `file_version`, e.g. `brain.Event:2`.
    #[prost(string, tag = "3")]
    FileVersion(String),
    /// `summary`.
    #[prost(message, tag = "5")]
    Summary(Summary),
}

/// `tensorflow.Summary`.
#[derive(Clone, PartialEq, Message)]
pub struct Summary {
    /// `value`.
    #[prost(message, repeated, tag = "1")]
    pub value: Vec<SummaryValue>,
}

/// `tensorflow.Summary.Value`, scalar kind only.
#[derive(Clone, PartialEq, Message)]
pub struct SummaryValue {
    /// `tag`.
    #[prost(string, tag = "1")]
    pub tag: String,
    /// `simple_value`; `None` for values of other kinds.
    #[prost(float, optional, tag = "2")]
    pub simple_value: Option<f32>,
}

impl Event {
    /// The (tag, value) pairs of the event's scalar summary values.
    pub fn scalars(&self) -> Vec<(String, f32)> {
        match &self.what {
            Some(What::Summary(s)) => s
                .value
                .iter()
                .filter_map(|v| v.simple_value.map(|x| (v.tag.clone(), x)))
                .collect(),
            _ => Vec::new(),
        }
    }
}

/// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), bit by bit.
fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in data {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// TFRecord's masked CRC: `((crc >> 15) | (crc << 17)) + 0xa282ead8`.
fn masked(data: &[u8]) -> u32 {
    let crc = crc32c(data);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn le_u32(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Splits an event file into records (`u64 LE length`, masked CRC of the length bytes, the
/// data, masked CRC of the data), checks both CRCs and decodes each record as an [`Event`].
pub fn parse(bytes: &[u8]) -> Result<Vec<Event>, String> {
    let mut events = Vec::new();
    let mut rest = bytes;
    while !rest.is_empty() {
        let n = events.len();
        if rest.len() < 12 {
            return Err(format!("record {n}: {} header bytes", rest.len()));
        }
        let (head, tail) = rest.split_at(12);
        if le_u32(&head[8..]) != masked(&head[..8]) {
            return Err(format!("record {n}: bad length CRC"));
        }
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[..8]);
        let len = usize::try_from(u64::from_le_bytes(len))
            .map_err(|_| format!("record {n}: length overflows"))?;
        if tail.len() < len + 4 {
            return Err(format!("record {n}: {len} data bytes announced, file ends"));
        }
        let (data, tail) = tail.split_at(len);
        if le_u32(tail) != masked(data) {
            return Err(format!("record {n}: bad data CRC"));
        }
        events.push(Event::decode(data).map_err(|e| format!("record {n}: {e}"))?);
        rest = &tail[4..];
    }
    Ok(events)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crc_of_the_check_string_is_the_published_one() {
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn a_record_written_by_hand_is_read_back_and_a_flipped_byte_is_caught() {
        let event = Event {
            wall_time: 1.5,
            step: 300,
            what: Some(What::Summary(Summary {
                value: vec![SummaryValue {
                    tag: "a/b".into(),
                    simple_value: Some(-2.0),
                }],
            })),
        };
        let data = event.encode_to_vec();
        let len = (data.len() as u64).to_le_bytes();
        let mut file = Vec::new();
        file.extend_from_slice(&len);
        file.extend_from_slice(&masked(&len).to_le_bytes());
        file.extend_from_slice(&data);
        file.extend_from_slice(&masked(&data).to_le_bytes());
        let read = parse(&file).expect("parses");
        assert_eq!(read, vec![event]);
        assert_eq!(read[0].scalars(), vec![("a/b".to_string(), -2.0)]);
        let mut bad = file.clone();
        bad[14] ^= 1;
        assert!(parse(&bad).expect_err("flipped").contains("data CRC"));
        assert!(parse(&file[..file.len() - 1]).is_err());
    }
}
