//! ROS 2 bags in MCAP: PointCloud2 messages on one topic, CDR-encoded, with the
//! `sensor_msgs/msg/PointCloud2` schema in `ros2msg` encoding (as rosbag2 writes them).
//!
//! Chunks are written uncompressed: the `mcap` crate is built without its zstd and lz4
//! features (no C builds), so compressed bags from elsewhere are rejected with an error
//! naming the compression.

use std::collections::BTreeMap;
use std::io::{Cursor, Seek, Write};
use std::path::Path;

use super::pointcloud2::{PointCloud2, decode_cdr, encode_cdr};
use crate::error::{Error, Result};

const FORMAT: &str = "MCAP";

/// The channel message encoding of ROS 2 messages.
pub const MESSAGE_ENCODING: &str = "cdr";
/// The schema name rosbag2 gives PointCloud2.
pub const SCHEMA_NAME: &str = "sensor_msgs/msg/PointCloud2";
/// The schema encoding of ROS 2 message definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";

/// The PointCloud2 definition with its dependencies, concatenated the way rosbag2 does.
pub const SCHEMA_TEXT: &str = "\
std_msgs/Header header
uint32 height
uint32 width
PointField[] fields
bool    is_bigendian
uint32  point_step
uint32  row_step
uint8[] data
bool is_dense
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: sensor_msgs/PointField
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8
string name
uint32 offset
uint8  datatype
uint32 count
";

fn mcap_err(context: &str, e: ::mcap::McapError) -> Error {
    Error::Format {
        format: FORMAT,
        reason: format!("{context}: {e}"),
    }
}

/// Writes `(log_time_ns, message)` pairs on `topic` as an MCAP file into `w`, returning it.
pub fn write_pointcloud2s<W: Write + Seek>(w: W, topic: &str, messages: &[(u64, PointCloud2)]) -> Result<W> {
    let options = ::mcap::WriteOptions::new().compression(None).profile("ros2");
    let mut writer = options.create(w).map_err(|e| mcap_err("starting the file", e))?;
    let schema = writer
        .add_schema(SCHEMA_NAME, SCHEMA_ENCODING, SCHEMA_TEXT.as_bytes())
        .map_err(|e| mcap_err("writing the schema", e))?;
    let channel = writer
        .add_channel(schema, topic, MESSAGE_ENCODING, &BTreeMap::new())
        .map_err(|e| mcap_err("writing the channel", e))?;
    for (i, (time, msg)) in messages.iter().enumerate() {
        let header = ::mcap::records::MessageHeader {
            channel_id: channel,
            sequence: i as u32,
            log_time: *time,
            publish_time: *time,
        };
        writer
            .write_to_known_channel(&header, &encode_cdr(msg))
            .map_err(|e| mcap_err(&format!("writing message {i}"), e))?;
    }
    writer.finish().map_err(|e| mcap_err("writing the summary", e))?;
    Ok(writer.into_inner())
}

/// Encodes `(log_time_ns, message)` pairs on `topic` as MCAP bytes.
pub fn encode_pointcloud2s(topic: &str, messages: &[(u64, PointCloud2)]) -> Result<Vec<u8>> {
    Ok(write_pointcloud2s(Cursor::new(Vec::new()), topic, messages)?.into_inner())
}

/// Writes `(log_time_ns, message)` pairs on `topic` to an MCAP file at `path`.
pub fn write_pointcloud2s_file(path: &Path, topic: &str, messages: &[(u64, PointCloud2)]) -> Result<()> {
    let bytes = encode_pointcloud2s(topic, messages)?;
    crate::store::write_atomic(path, &bytes)
}

/// Reads every message on `topic` as `(log_time_ns, PointCloud2)`, in file order.
///
/// A topic absent from the file is an error listing the topics present; a channel on the
/// topic that is not CDR-encoded PointCloud2 is an error too.
pub fn read_pointcloud2s(bytes: &[u8], topic: &str) -> Result<Vec<(u64, PointCloud2)>> {
    check_framing(bytes)?;
    let stream = ::mcap::MessageStream::new(bytes).map_err(|e| mcap_err("reading the file", e))?;
    let mut topics = std::collections::BTreeSet::new();
    let mut out = Vec::new();
    for (i, m) in stream.enumerate() {
        let m = m.map_err(|e| mcap_err(&format!("reading message {i}"), e))?;
        if m.channel.topic != topic {
            topics.insert(m.channel.topic.clone());
            continue;
        }
        if m.channel.message_encoding != MESSAGE_ENCODING {
            return Err(Error::Format {
                format: FORMAT,
                reason: format!(
                    "topic {topic}: message encoding '{}', expected '{MESSAGE_ENCODING}'",
                    m.channel.message_encoding
                ),
            });
        }
        if let Some(schema) = &m.channel.schema
            && schema.name != SCHEMA_NAME
        {
            return Err(Error::Format {
                format: FORMAT,
                reason: format!("topic {topic}: schema '{}', expected '{SCHEMA_NAME}'", schema.name),
            });
        }
        let msg = decode_cdr(&m.data).map_err(|e| Error::Format {
            format: FORMAT,
            reason: format!("topic {topic} message {i} (log time {} ns): {e}", m.log_time),
        })?;
        out.push((m.log_time, msg));
    }
    if out.is_empty() {
        // Channels without messages appear only in the summary; list them too.
        if let Ok(Some(summary)) = ::mcap::Summary::read(bytes) {
            topics.extend(summary.channels.values().map(|c| c.topic.clone()));
        }
        if !topics.contains(topic) {
            let list: Vec<&str> = topics.iter().map(String::as_str).collect();
            return Err(Error::Format {
                format: FORMAT,
                reason: format!(
                    "no topic '{topic}' in the file; topics present: {}",
                    if list.is_empty() {
                        "none".to_string()
                    } else {
                        list.join(", ")
                    }
                ),
            });
        }
    }
    Ok(out)
}

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
const OP_FOOTER: u8 = 0x02;
const OP_CHUNK: u8 = 0x06;
const OP_ATTACHMENT: u8 = 0x09;

/// Checks that every record, and every record inside an uncompressed chunk, lies within
/// its container.
///
/// The `mcap` crate (0.26) trusts inner record lengths: one longer than the rest of its
/// chunk underflows a subtraction and panics. This pass finds such framing errors first
/// and reports them with byte offsets.
fn check_framing(bytes: &[u8]) -> Result<()> {
    let bad = |reason: String| Error::Format { format: FORMAT, reason };
    if !bytes.starts_with(MAGIC) {
        return Err(bad("missing the MCAP magic at the start of the file".into()));
    }
    let mut pos = MAGIC.len();
    while let Some((op, body, next)) = record(bytes, pos, "file").map_err(bad)? {
        match op {
            OP_FOOTER => break,
            OP_CHUNK => check_chunk(body).map_err(|e| bad(format!("chunk at byte {pos}: {e}")))?,
            OP_ATTACHMENT => check_attachment(body).map_err(|e| bad(format!("attachment at byte {pos}: {e}")))?,
            _ => {}
        }
        pos = next;
    }
    Ok(())
}

/// Checks that an attachment's body holds its header, its data and the CRC after them (the
/// crate slices the body on the header's word and would panic on one that is too short).
fn check_attachment(body: &[u8]) -> Result<(), String> {
    // log time, create time (u64 each), name and media type (u32 length + bytes each),
    // data length (u64), data, crc (u32).
    let mut at = 16usize;
    for field in ["name", "media type"] {
        let len = u32_at(body, at).ok_or_else(|| format!("truncated {field} length"))? as usize;
        at = at
            .checked_add(4 + len)
            .filter(|&end| end <= body.len())
            .ok_or_else(|| format!("{field} of {len} bytes exceeds the record"))?;
    }
    let data_len = u64_at(body, at).ok_or("truncated data length")?;
    let room = body.len() - (at + 8);
    if room < 4 || data_len > (room - 4) as u64 {
        return Err(format!(
            "{data_len} bytes of data and a 4-byte CRC do not fit the {room} bytes left in the record"
        ));
    }
    Ok(())
}

/// The little-endian u32 at byte `at` of `buf`, if it lies within.
fn u32_at(buf: &[u8], at: usize) -> Option<u32> {
    buf.get(at..at.checked_add(4)?)?.try_into().ok().map(u32::from_le_bytes)
}

/// The little-endian u64 at byte `at` of `buf`, if it lies within.
fn u64_at(buf: &[u8], at: usize) -> Option<u64> {
    buf.get(at..at.checked_add(8)?)?.try_into().ok().map(u64::from_le_bytes)
}

/// A record's opcode, its body and the position after it.
type Record<'a> = (u8, &'a [u8], usize);

/// The record at `pos` of `buf`; `None` at the end.
fn record<'a>(buf: &'a [u8], pos: usize, within: &str) -> Result<Option<Record<'a>>, String> {
    let Some(rest) = buf.get(pos..).filter(|r| !r.is_empty()) else {
        return Ok(None);
    };
    let (op, len) = match rest {
        [op, l0, l1, l2, l3, l4, l5, l6, l7, ..] => (*op, u64::from_le_bytes([*l0, *l1, *l2, *l3, *l4, *l5, *l6, *l7])),
        _ => return Err(format!("truncated record header at byte {pos} of the {within}")),
    };
    let body = usize::try_from(len)
        .ok()
        .and_then(|len| rest.get(9..9usize.checked_add(len)?))
        .ok_or_else(|| {
            format!(
                "record at byte {pos} of the {within} (opcode 0x{op:02x}) claims {len} bytes; {} remain",
                rest.len().saturating_sub(9)
            )
        })?;
    Ok(Some((op, body, pos + 9 + body.len())))
}

/// Walks the records of an uncompressed chunk (compressed ones the crate rejects itself).
fn check_chunk(body: &[u8]) -> Result<(), String> {
    // start time, end time, uncompressed size (u64 each), crc (u32), then the compression name.
    let name_len = u32_at(body, 28).ok_or("truncated chunk header")? as usize;
    let name_end = 32usize.checked_add(name_len).ok_or("compression name too long")?;
    let compression = body.get(32..name_end).ok_or("truncated compression name")?;
    let records_len = u64_at(body, name_end).ok_or("truncated records length")?;
    let records = usize::try_from(records_len)
        .ok()
        .and_then(|len| body.get(name_end + 8..(name_end + 8).checked_add(len)?))
        .ok_or_else(|| format!("records length {records_len} exceeds the chunk"))?;
    if !compression.is_empty() {
        return Ok(());
    }
    let mut pos = 0;
    while let Some((_, _, next)) = record(records, pos, "chunk")? {
        pos = next;
    }
    Ok(())
}

/// Reads every message on `topic` from the MCAP file at `path`.
pub fn read_pointcloud2s_file(path: &Path, topic: &str) -> Result<Vec<(u64, PointCloud2)>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    read_pointcloud2s(&bytes, topic)
}
