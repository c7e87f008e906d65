//! `sensor_msgs/msg/PointCloud2`: the message, its CDR encoding (as carried by ROS 2 over
//! DDS, Zenoh and in MCAP bags) and conversion to and from [`PointCloud`].
//!
//! CDR layout (XCDR1): a 4-byte encapsulation header (`00 01 00 00` little-endian,
//! `00 00 00 00` big-endian), then the fields in declaration order, each primitive aligned
//! to its size counted from the end of the header; strings are a u32 length that includes
//! the terminating NUL, then the bytes and the NUL; sequences are a u32 count then elements.

use super::scalar::{Scalar, has_labels, label_to_source, shape};
use crate::error::{Error, Result};
use crate::sensor::{PointCloud, Source};

const FORMAT: &str = "sensor_msgs/PointCloud2";

fn err(reason: impl Into<String>) -> Error {
    Error::Format {
        format: FORMAT,
        reason: reason.into(),
    }
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Time {
    /// Seconds since the epoch.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The time `ns` nanoseconds after the epoch (seconds saturate at `i32::MAX`).
    pub fn from_nanos(ns: u64) -> Self {
        Time {
            sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// The coordinate frame the points are expressed in.
    pub frame_id: String,
}

/// `sensor_msgs/msg/PointField`: one named, typed channel of a point record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    /// Field name, e.g. `x` or `label`.
    pub name: String,
    /// Byte offset within the point record.
    pub offset: u32,
    /// One of the datatype constants ([`PointField::FLOAT32`], …).
    pub datatype: u8,
    /// Number of elements (1 for a scalar).
    pub count: u32,
}

impl PointField {
    /// Datatype `INT8`.
    pub const INT8: u8 = 1;
    /// Datatype `UINT8`.
    pub const UINT8: u8 = 2;
    /// Datatype `INT16`.
    pub const INT16: u8 = 3;
    /// Datatype `UINT16`.
    pub const UINT16: u8 = 4;
    /// Datatype `INT32`.
    pub const INT32: u8 = 5;
    /// Datatype `UINT32`.
    pub const UINT32: u8 = 6;
    /// Datatype `FLOAT32`.
    pub const FLOAT32: u8 = 7;
    /// Datatype `FLOAT64`.
    pub const FLOAT64: u8 = 8;

    /// A field of `count` elements of `datatype` at `offset`.
    pub fn new(name: &str, offset: u32, datatype: u8, count: u32) -> Self {
        PointField {
            name: name.to_string(),
            offset,
            datatype,
            count,
        }
    }

    fn scalar(&self) -> Result<Scalar> {
        Ok(match self.datatype {
            Self::INT8 => Scalar::I8,
            Self::UINT8 => Scalar::U8,
            Self::INT16 => Scalar::I16,
            Self::UINT16 => Scalar::U16,
            Self::INT32 => Scalar::I32,
            Self::UINT32 => Scalar::U32,
            Self::FLOAT32 => Scalar::F32,
            Self::FLOAT64 => Scalar::F64,
            d => {
                return Err(err(format!(
                    "field '{}' has unknown datatype {d} (expected 1..=8)",
                    self.name
                )));
            }
        })
    }
}

/// `sensor_msgs/msg/PointCloud2`, field for field.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PointCloud2 {
    /// Stamp and frame.
    pub header: Header,
    /// Rows (1 for an unorganized cloud).
    pub height: u32,
    /// Columns, or the point count of an unorganized cloud.
    pub width: u32,
    /// The layout of one point record.
    pub fields: Vec<PointField>,
    /// Whether `data` is big-endian.
    pub is_bigendian: bool,
    /// Bytes per point record.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// `row_step × height` bytes of point records.
    pub data: Vec<u8>,
    /// True when no point is invalid (NaN).
    pub is_dense: bool,
}

/// Reads CDR primitives, naming the field being read when the buffer runs out.
struct CdrReader<'a> {
    /// The body after the encapsulation header; alignment is relative to its start.
    buf: &'a [u8],
    pos: usize,
    big_endian: bool,
}

impl<'a> CdrReader<'a> {
    fn take(&mut self, n: usize, align: usize, what: &str) -> Result<&'a [u8]> {
        let start = self.pos.next_multiple_of(align);
        let bytes = start
            .checked_add(n)
            .and_then(|end| self.buf.get(start..end))
            .ok_or_else(|| {
                err(format!(
                    "truncated CDR while reading {what}: needs {n} bytes at offset {}, the message has {}",
                    start.saturating_add(4),
                    self.buf.len() + 4
                ))
            })?;
        self.pos = start + n;
        Ok(bytes)
    }

    fn u32(&mut self, what: &str) -> Result<u32> {
        let b: [u8; 4] = self
            .take(4, 4, what)?
            .try_into()
            .map_err(|_| err("internal: u32 slice"))?;
        Ok(if self.big_endian {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    }

    fn u8(&mut self, what: &str) -> Result<u8> {
        self.take(1, 1, what)?
            .first()
            .copied()
            .ok_or_else(|| err("internal: u8 slice"))
    }

    fn bool(&mut self, what: &str) -> Result<bool> {
        let at = self.pos + 4;
        match self.u8(what)? {
            0 => Ok(false),
            1 => Ok(true),
            b => Err(err(format!("{what} at offset {at} is {b}, expected a bool (0 or 1)"))),
        }
    }

    fn string(&mut self, what: &str) -> Result<String> {
        let len = self.u32(&format!("{what} length"))? as usize;
        let at = self.pos + 4;
        let bytes = self.take(len, 1, what)?;
        // The length counts the NUL; tolerate writers that omit it (or send length 0).
        let text = bytes.strip_suffix(&[0]).unwrap_or(bytes);
        std::str::from_utf8(text)
            .map(str::to_string)
            .map_err(|_| err(format!("{what} at offset {at} is not UTF-8")))
    }
}

/// Writes CDR primitives with alignment relative to the end of the encapsulation header.
struct CdrWriter {
    out: Vec<u8>,
    big_endian: bool,
}

impl CdrWriter {
    fn align(&mut self, n: usize) {
        let body = self.out.len() - 4;
        self.out.resize(4 + body.next_multiple_of(n), 0);
    }

    fn u32(&mut self, v: u32) {
        self.align(4);
        self.out.extend_from_slice(&if self.big_endian {
            v.to_be_bytes()
        } else {
            v.to_le_bytes()
        });
    }

    fn len(&mut self, n: usize) {
        // Messages over 4 GiB cannot be expressed in CDR; saturate rather than wrap.
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    fn string(&mut self, s: &str) {
        self.len(s.len() + 1);
        self.out.extend_from_slice(s.as_bytes());
        self.out.push(0);
    }
}

/// Decodes a CDR-encapsulated PointCloud2 (the payload of a ROS 2 message).
pub fn decode_cdr(bytes: &[u8]) -> Result<PointCloud2> {
    let (head, body) = bytes.split_first_chunk::<4>().ok_or_else(|| {
        err(format!(
            "{} bytes: too short for the 4-byte CDR encapsulation header",
            bytes.len()
        ))
    })?;
    let big_endian = match [head[0], head[1]] {
        [0, 0] => true,
        [0, 1] => false,
        [a, b] => {
            return Err(err(format!(
                "bad encapsulation header {a:02x} {b:02x}: expected 00 01 (CDR little-endian) or 00 00 (CDR big-endian)"
            )));
        }
    };
    let mut r = CdrReader {
        buf: body,
        pos: 0,
        big_endian,
    };
    let sec = r.u32("header.stamp.sec")? as i32;
    let nanosec = r.u32("header.stamp.nanosec")?;
    let frame_id = r.string("header.frame_id")?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let n_fields = r.u32("fields length")? as usize;
    // A field takes at least 13 bytes, so the message bounds the allocation.
    let mut fields = Vec::with_capacity(n_fields.min(body.len() / 13));
    for i in 0..n_fields {
        let name = r.string(&format!("fields[{i}].name"))?;
        let offset = r.u32(&format!("fields[{i}].offset"))?;
        let datatype = r.u8(&format!("fields[{i}].datatype"))?;
        let count = r.u32(&format!("fields[{i}].count"))?;
        fields.push(PointField {
            name,
            offset,
            datatype,
            count,
        });
    }
    let is_bigendian = r.bool("is_bigendian")?;
    let point_step = r.u32("point_step")?;
    let row_step = r.u32("row_step")?;
    let n_data = r.u32("data length")? as usize;
    let data = r.take(n_data, 1, "data")?.to_vec();
    let is_dense = r.bool("is_dense")?;
    Ok(PointCloud2 {
        header: Header {
            stamp: Time { sec, nanosec },
            frame_id,
        },
        height,
        width,
        fields,
        is_bigendian,
        point_step,
        row_step,
        data,
        is_dense,
    })
}

/// Encodes a PointCloud2 as little-endian CDR, the ROS 2 default.
pub fn encode_cdr(msg: &PointCloud2) -> Vec<u8> {
    encode_cdr_endian(msg, false)
}

/// Encodes a PointCloud2 as CDR of the given byte order (the message's `data` is copied
/// as is; its order is `is_bigendian`'s business).
pub fn encode_cdr_endian(msg: &PointCloud2, big_endian: bool) -> Vec<u8> {
    let mut w = CdrWriter {
        out: Vec::with_capacity(msg.data.len() + 128),
        big_endian,
    };
    w.out.extend_from_slice(&[0, u8::from(!big_endian), 0, 0]);
    w.u32(msg.header.stamp.sec as u32);
    w.u32(msg.header.stamp.nanosec);
    w.string(&msg.header.frame_id);
    w.u32(msg.height);
    w.u32(msg.width);
    w.len(msg.fields.len());
    for f in &msg.fields {
        w.string(&f.name);
        w.u32(f.offset);
        w.out.push(f.datatype);
        w.u32(f.count);
    }
    w.out.push(u8::from(msg.is_bigendian));
    w.u32(msg.point_step);
    w.u32(msg.row_step);
    w.len(msg.data.len());
    w.out.extend_from_slice(&msg.data);
    w.out.push(u8::from(msg.is_dense));
    w.out
}

impl PointCloud2 {
    /// Finds a field by name and checks it is a scalar that fits in the point record.
    fn field(&self, name: &str) -> Result<Option<(usize, Scalar)>> {
        let Some(f) = self.fields.iter().find(|f| f.name == name) else {
            return Ok(None);
        };
        Ok(Some((f.offset as usize, f.scalar()?)))
    }

    /// Converts to a [`PointCloud`]: float x/y/z at any offsets, either byte order,
    /// organized or not, NaN points kept; an integer `label` field becomes `sources`.
    pub fn to_cloud(&self) -> Result<PointCloud> {
        let (w, h) = (self.width as usize, self.height as usize);
        let (step, row) = (self.point_step as usize, self.row_step as usize);
        // Every field must be a known type and lie within the point record.
        for f in &self.fields {
            let size = f.scalar()?.size();
            let end = (f.count.max(1) as usize)
                .checked_mul(size)
                .and_then(|b| b.checked_add(f.offset as usize));
            if end.is_none_or(|end| end > step) {
                return Err(err(format!(
                    "field '{}' (offset {}, {} × {size} bytes) extends past point_step {step}",
                    f.name, f.offset, f.count
                )));
            }
        }
        let min_row = w
            .checked_mul(step)
            .ok_or_else(|| err(format!("width {w} × point_step {step} overflows")))?;
        if row < min_row {
            return Err(err(format!(
                "row_step {row} < width {w} × point_step {step} = {min_row}"
            )));
        }
        let size = row
            .checked_mul(h)
            .ok_or_else(|| err(format!("row_step {row} × height {h} overflows")))?;
        if self.data.len() != size {
            return Err(err(format!(
                "data has {} bytes, expected row_step {row} × height {h} = {size}",
                self.data.len()
            )));
        }
        let mut xyz = [(0usize, Scalar::F32); 3];
        for (slot, name) in xyz.iter_mut().zip(["x", "y", "z"]) {
            let (off, ty) = self.field(name)?.ok_or_else(|| {
                let present: Vec<&str> = self.fields.iter().map(|f| f.name.as_str()).collect();
                err(format!("no '{name}' field (fields: {})", present.join(", ")))
            })?;
            if !ty.is_float() {
                return Err(err(format!(
                    "field '{name}' has datatype {ty:?}; coordinates must be FLOAT32 or FLOAT64"
                )));
            }
            *slot = (off, ty);
        }
        let label = self.field("label")?;
        if let Some((_, ty)) = label
            && ty.is_float()
        {
            return Err(err("field 'label' must have an integer datatype (UINT16)"));
        }
        let n = w.checked_mul(h).ok_or_else(|| err("width × height overflows"))?;
        let mut points = Vec::with_capacity(n);
        let mut sources = Vec::with_capacity(if label.is_some() { n } else { 0 });
        let be = self.is_bigendian;
        let bad = |p: usize| err(format!("point {p} lies outside data"));
        // No rows when a row holds no points (a height of 2³² - 1 would walk them all).
        for r in 0..if w == 0 { 0 } else { h } {
            for c in 0..w {
                let p = r * w + c;
                let rec = self.data.get(r * row + c * step..).ok_or_else(|| bad(p))?;
                let mut q = [0f32; 3];
                for (v, &(off, ty)) in q.iter_mut().zip(&xyz) {
                    *v = rec.get(off..).and_then(|b| ty.read(b, be)).ok_or_else(|| bad(p))? as f32;
                }
                points.push(q);
                if let Some((off, ty)) = label {
                    let v = rec.get(off..).and_then(|b| ty.read(b, be)).ok_or_else(|| bad(p))?;
                    sources.push(label_to_source(v).ok_or_else(|| err(format!("point {p}: label {v} is not a u16")))?);
                }
            }
        }
        Ok(PointCloud {
            width: w,
            height: h,
            points,
            sources,
        })
    }

    /// Builds a message with FLOAT32 `x y z` and, when every point has a source, a UINT16
    /// `label`, packed without padding in the given byte order.
    pub fn from_cloud(cloud: &PointCloud, stamp: Time, frame_id: &str, big_endian: bool) -> PointCloud2 {
        let (width, height) = shape(cloud);
        let labels = has_labels(cloud);
        let mut fields = vec![
            PointField::new("x", 0, PointField::FLOAT32, 1),
            PointField::new("y", 4, PointField::FLOAT32, 1),
            PointField::new("z", 8, PointField::FLOAT32, 1),
        ];
        if labels {
            fields.push(PointField::new("label", 12, PointField::UINT16, 1));
        }
        let step = if labels { 14 } else { 12 };
        let mut data = Vec::with_capacity(cloud.points.len() * step);
        for (i, p) in cloud.points.iter().enumerate() {
            for c in p {
                data.extend_from_slice(&if big_endian { c.to_be_bytes() } else { c.to_le_bytes() });
            }
            if labels {
                let l = cloud.sources.get(i).copied().unwrap_or(Source::NONE).0;
                data.extend_from_slice(&if big_endian { l.to_be_bytes() } else { l.to_le_bytes() });
            }
        }
        // Clouds beyond u32 sizes would not fit in memory anyway; saturating keeps this total.
        let u = |v: usize| u32::try_from(v).unwrap_or(u32::MAX);
        PointCloud2 {
            header: Header {
                stamp,
                frame_id: frame_id.to_string(),
            },
            height: u(height),
            width: u(width),
            fields,
            is_bigendian: big_endian,
            point_step: u(step),
            row_step: u(step * width),
            data,
            is_dense: cloud.points.iter().all(PointCloud::is_valid),
        }
    }
}
