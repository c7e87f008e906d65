//! Sensor formats: round trips of simulated clouds through PCD, PLY, PointCloud2 (CDR) and
//! MCAP, clear errors for malformed input, and property tests that decoders never panic.

mod common;
use common::{assert_same, sim_clouds, small_cloud};

use morph::sensor::formats::pointcloud2::{Header, decode_cdr, encode_cdr, encode_cdr_endian};
use morph::sensor::formats::{self, Format, PcdEncoding, PlyEncoding, PointCloud2, PointField, Time, mcap, pcd, ply};
use morph::sensor::{PointCloud, Source};
use morph::{Error, Result};
use proptest::prelude::*;
use std::sync::OnceLock;

fn sim_cloud() -> &'static PointCloud {
    &sim_clouds()[0]
}

/// The valid points of the simulated cloud, as an unorganized cloud.
fn unorganized() -> PointCloud {
    let c = sim_cloud();
    let keep: Vec<usize> = (0..c.points.len())
        .filter(|&i| PointCloud::is_valid(&c.points[i]))
        .collect();
    PointCloud {
        width: keep.len(),
        height: 1,
        points: keep.iter().map(|&i| c.points[i]).collect(),
        sources: keep.iter().map(|&i| c.sources[i]).collect(),
    }
}

#[track_caller]
fn format_error<T: std::fmt::Debug>(r: Result<T>) -> String {
    match r {
        Err(e @ Error::Format { .. }) => e.to_string(),
        other => panic!("expected a format error, got {other:?}"),
    }
}

#[track_caller]
fn assert_err_contains<T: std::fmt::Debug>(r: Result<T>, needle: &str) {
    let msg = format_error(r);
    assert!(msg.contains(needle), "error {msg:?} does not mention {needle:?}");
}

#[test]
fn the_simulated_cloud_is_a_demanding_test_case() {
    let c = sim_cloud();
    assert!(c.height > 1 && c.width > 1);
    let valid = c.valid_count();
    assert!(
        valid > 1000 && valid < c.points.len(),
        "{valid} valid of {}",
        c.points.len()
    );
    assert!(c.sources.iter().any(|s| s.is_arm()));
}

// ---- PCD ----

#[test]
fn pcd_round_trips_in_both_encodings() {
    for enc in [PcdEncoding::Ascii, PcdEncoding::Binary] {
        for cloud in [sim_cloud().clone(), unorganized()] {
            assert_same(&pcd::read(&pcd::write(&cloud, enc)).unwrap(), &cloud);
        }
    }
    // Without sources no label field is written, and none is read back.
    let mut c = small_cloud(0);
    c.sources.clear();
    let bytes = pcd::write(&c, PcdEncoding::Binary);
    assert!(!String::from_utf8_lossy(&bytes).contains("label"));
    assert_same(&pcd::read(&bytes).unwrap(), &c);
}

const PCD_HEAD: &str = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\n";

#[test]
fn pcd_errors_name_the_problem() {
    let pcd = |s: &str| pcd::read(s.as_bytes());
    assert_err_contains(pcd(&format!("{PCD_HEAD}DATA binary_compressed\n")), "binary_compressed");
    assert_err_contains(pcd(&format!("{PCD_HEAD}DATA binary_compressed\n")), "not supported");
    assert_err_contains(
        pcd(&(PCD_HEAD.replace("x y z", "x y intensity") + "DATA ascii\n1 2 3\n4 5 6\n")),
        "no 'z' field",
    );
    assert_err_contains(
        pcd(&format!("{PCD_HEAD}DATA ascii\n1 2 3\n")),
        "1 points, POINTS says 2",
    );
    assert_err_contains(
        pcd(&format!("{PCD_HEAD}DATA ascii\n1 2 3\n4 5\n")),
        "2 values, expected 3",
    );
    assert_err_contains(
        pcd(&format!("{PCD_HEAD}DATA ascii\n1 2 3\n4 five 6\n")),
        "'five' is not a valid F32",
    );
    assert_err_contains(
        pcd(&format!("{PCD_HEAD}DATA binary\n{}", "x".repeat(20))),
        "binary data has 20 bytes, expected 24",
    );
    assert_err_contains(pcd(PCD_HEAD), "no DATA line");
    assert_err_contains(
        pcd(&(PCD_HEAD.replace("SIZE 4 4 4", "SIZE 4 4") + "DATA ascii\n")),
        "SIZE has 2 entries",
    );
    assert_err_contains(
        pcd(&(PCD_HEAD.replace("SIZE 4 4 4", "SIZE 4 4 3") + "DATA ascii\n")),
        "field 'z': unsupported TYPE F with SIZE 3",
    );
    assert_err_contains(
        pcd(&(PCD_HEAD.replace("TYPE F F F", "TYPE F F Q") + "DATA ascii\n")),
        "unknown type 'Q'",
    );
    assert_err_contains(
        pcd(&(PCD_HEAD.replace("POINTS 2", "POINTS 3") + "DATA ascii\n")),
        "POINTS 3 ≠ WIDTH 2 × HEIGHT 1",
    );
    let huge = PCD_HEAD.replace("WIDTH 2\nHEIGHT 1\nPOINTS 2", "WIDTH 18446744073709551615\nHEIGHT 2");
    assert_err_contains(pcd(&(huge + "DATA binary\n")), "overflows");
    let huge = PCD_HEAD.replace("WIDTH 2\nHEIGHT 1\nPOINTS 2", "WIDTH 4294967296\nHEIGHT 4294967296");
    assert_err_contains(pcd(&(huge + "DATA binary\n")), "overflows");
    let many = PCD_HEAD.replace("WIDTH 2\nHEIGHT 1\nPOINTS 2", "WIDTH 100000000000\nHEIGHT 1");
    assert_err_contains(pcd(&(many.clone() + "DATA binary\n")), "binary data has 0 bytes");
    assert_err_contains(
        pcd(&(many + "DATA ascii\n1 2 3\n")),
        "1 points, POINTS says 100000000000",
    );
    assert_err_contains(
        pcd("WIDTH 2\nHEIGHT 1\nBOGUS 1\nDATA ascii\n"),
        "header line 3 (BOGUS): unknown header keyword",
    );
    assert_err_contains(
        pcd(&(PCD_HEAD.replace("WIDTH 2", "WIDTH -2") + "DATA ascii\n")),
        "header line 6 (WIDTH)",
    );
    let label = "FIELDS x y z label\nSIZE 4 4 4 4\nTYPE F F F I\nWIDTH 1\nDATA ascii\n1 2 3 -1\n";
    assert_err_contains(pcd(label), "label -1 is not a u16");
}

#[test]
fn pcd_reads_mixed_types_binary_organized() {
    // PCL-style: padding field, doubles, a u8, label u4; 2 × 2 organized.
    let head = "# comment\nVERSION 0.7\nFIELDS _ z y x label rgb\nSIZE 1 8 4 4 4 1\nTYPE U F F F U U\n\
                COUNT 3 1 1 1 1 4\nWIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA binary\n";
    let mut bytes = head.as_bytes().to_vec();
    let want: Vec<[f32; 3]> = vec![[1.0, 2.0, 3.0], [f32::NAN; 3], [-1.5, 0.25, 9.0], [0.0, 0.0, 0.5]];
    for (i, p) in want.iter().enumerate() {
        bytes.extend_from_slice(&[9, 9, 9]);
        bytes.extend_from_slice(&f64::from(p[2]).to_le_bytes());
        bytes.extend_from_slice(&p[1].to_le_bytes());
        bytes.extend_from_slice(&p[0].to_le_bytes());
        bytes.extend_from_slice(&(0x1000u32 + i as u32).to_le_bytes());
        bytes.extend_from_slice(&[1, 2, 3, 4]);
    }
    let c = pcd::read(&bytes).unwrap();
    let sources = (0..4).map(|i| Source(0x1000 + i)).collect();
    assert_same(
        &c,
        &PointCloud {
            width: 2,
            height: 2,
            points: want,
            sources,
        },
    );
}

// ---- PLY ----

#[test]
fn ply_round_trips_in_all_three_encodings() {
    for enc in [
        PlyEncoding::Ascii,
        PlyEncoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian,
    ] {
        for cloud in [sim_cloud().clone(), unorganized()] {
            assert_same(&ply::read(&ply::write(&cloud, enc)).unwrap(), &cloud);
        }
    }
}

#[test]
fn ply_without_the_morph_comment_is_unorganized() {
    let c = small_cloud(0);
    let text = String::from_utf8(ply::write(&c, PlyEncoding::Ascii)).unwrap();
    let stripped: String = text
        .lines()
        .filter(|l| !l.starts_with("comment morph"))
        .map(|l| format!("{l}\n"))
        .collect();
    let got = ply::read(stripped.as_bytes()).unwrap();
    assert_eq!((got.width, got.height), (12, 1));
    assert_same(
        &got,
        &PointCloud {
            width: 12,
            height: 1,
            ..c
        },
    );
}

#[test]
fn ply_errors_name_the_problem() {
    let head =
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let ply = |s: &str| ply::read(s.as_bytes());
    assert_err_contains(ply("plx\nformat ascii 1.0\nend_header\n"), "'ply' magic");
    assert_err_contains(ply(""), "empty input");
    assert_err_contains(ply(&head.replace("property float z\n", "")), "no 'z' property");
    assert_err_contains(ply(&head.replace("vertex", "point")), "no 'element vertex'");
    assert_err_contains(
        ply(&head.replace("float y", "quad y")),
        "header line 5 'property quad y': unknown property type 'quad'",
    );
    assert_err_contains(ply(&head.replace("ascii", "binary_middle_endian")), "unknown format");
    assert_err_contains(ply(&head.replace("end_header\n", "")), "no end_header");
    assert_err_contains(
        ply(&format!("{head}1 2 3\n4 5\n")),
        "vertex 1 property 'z': the ascii data ends after line 9",
    );
    assert_err_contains(
        ply(&format!("{head}1 2 3\n4 x 6\n")),
        "vertex 1 property 'y' (line 9): 'x' is not a valid F32",
    );
    let bin = head.replace("ascii", "binary_little_endian");
    assert_err_contains(
        ply(&format!("{bin}{}", "abcdefghijklmnopqrstu")),
        "vertex 1 property 'z': binary data truncated at byte 20",
    );
    assert_err_contains(
        ply(&head.replace("end_header", "comment morph width 3 height 1\nend_header")),
        "comment morph width 3 height 1 does not match 2 vertices",
    );
    assert_err_contains(
        ply(&head.replace("element vertex 2", "element vertex 99999999999999")),
        "the ascii data ends",
    );
    let list_xyz = head.replace("property float x", "property list uchar float x");
    assert_err_contains(ply(&list_xyz), "vertex property 'x' is a list");
}

// ---- PointCloud2 ----

fn stamp() -> Time {
    Time {
        sec: 1_700_000_123,
        nanosec: 456_789,
    }
}

#[test]
fn pointcloud2_round_trips_both_byte_orders_organized_and_not() {
    for cloud in [sim_cloud().clone(), unorganized()] {
        for data_be in [false, true] {
            let msg = PointCloud2::from_cloud(&cloud, stamp(), "camera_depth_optical_frame", data_be);
            assert_eq!(msg.is_bigendian, data_be);
            assert_eq!(msg.height as usize, cloud.height);
            assert_eq!(msg.is_dense, cloud.height == 1);
            for cdr_be in [false, true] {
                let bytes = encode_cdr_endian(&msg, cdr_be);
                assert_eq!(&bytes[..2], if cdr_be { [0, 0] } else { [0, 1] });
                let back = decode_cdr(&bytes).unwrap();
                assert_eq!(back, msg);
                assert_same(&back.to_cloud().unwrap(), &cloud);
            }
        }
    }
}

#[test]
fn pointcloud2_cdr_layout_matches_ros() {
    // A hand-built message, bytes as rclcpp would serialise it (little-endian CDR).
    let msg = PointCloud2 {
        header: Header {
            stamp: Time { sec: 1, nanosec: 2 },
            frame_id: "ab".into(),
        },
        height: 1,
        width: 1,
        fields: vec![PointField::new("x", 0, PointField::FLOAT32, 1)],
        is_bigendian: false,
        point_step: 4,
        row_step: 4,
        data: vec![0, 0, 128, 63],
        is_dense: true,
    };
    #[rustfmt::skip]
    let want: Vec<u8> = vec![
        0, 1, 0, 0,          // encapsulation: CDR little-endian
        1, 0, 0, 0,          // stamp.sec
        2, 0, 0, 0,          // stamp.nanosec
        3, 0, 0, 0, b'a', b'b', 0, // frame_id, length incl. NUL
        0,                   // pad to 4
        1, 0, 0, 0,          // height
        1, 0, 0, 0,          // width
        1, 0, 0, 0,          // fields length
        2, 0, 0, 0, b'x', 0, // name
        0, 0,                // pad
        0, 0, 0, 0,          // offset
        7,                   // datatype FLOAT32
        0, 0, 0,             // pad
        1, 0, 0, 0,          // count
        0,                   // is_bigendian
        0, 0, 0,             // pad
        4, 0, 0, 0,          // point_step
        4, 0, 0, 0,          // row_step
        4, 0, 0, 0, 0, 0, 128, 63, // data
        1,                   // is_dense
    ];
    assert_eq!(encode_cdr(&msg), want);
    assert_eq!(decode_cdr(&want).unwrap(), msg);
}

/// Points packed as z, x, y (f32) then 4 bytes of padding, in the given byte order.
fn zxy_message(points: &[[f32; 3]], width: u32, height: u32, big_endian: bool) -> PointCloud2 {
    let mut data = Vec::new();
    for p in points {
        for v in [p[2], p[0], p[1]] {
            data.extend_from_slice(&if big_endian { v.to_be_bytes() } else { v.to_le_bytes() });
        }
        data.extend_from_slice(&[0xAA; 4]);
    }
    PointCloud2 {
        header: Header {
            stamp: stamp(),
            frame_id: "f".into(),
        },
        height,
        width,
        fields: vec![
            PointField::new("z", 0, PointField::FLOAT32, 1),
            PointField::new("x", 4, PointField::FLOAT32, 1),
            PointField::new("y", 8, PointField::FLOAT32, 1),
        ],
        is_bigendian: big_endian,
        point_step: 16,
        row_step: 16 * width,
        data,
        is_dense: false,
    }
}

#[test]
fn pointcloud2_with_fields_in_unusual_order_decodes() {
    let pts = [
        [1.0, 2.0, 3.0],
        [f32::NAN; 3],
        [-4.0, 5.5, 0.125],
        [7.0, 8.0, 9.0],
        [0.0, -0.0, 1e-3],
        [1.0; 3],
    ];
    for be in [false, true] {
        let msg = zxy_message(&pts, 3, 2, be);
        let c = decode_cdr(&encode_cdr(&msg)).unwrap().to_cloud().unwrap();
        assert_same(
            &c,
            &PointCloud {
                width: 3,
                height: 2,
                points: pts.to_vec(),
                sources: vec![],
            },
        );
    }
    // FLOAT64 coordinates and a label after a row padding of 3 bytes.
    let mut data = Vec::new();
    for (i, p) in pts.iter().enumerate().take(2) {
        data.extend_from_slice(&(i as u16 + 0x1000).to_le_bytes());
        for v in p {
            data.extend_from_slice(&f64::from(*v).to_le_bytes());
        }
    }
    data.extend_from_slice(&[0; 3]);
    let msg = PointCloud2 {
        height: 1,
        width: 2,
        fields: vec![
            PointField::new("label", 0, PointField::UINT16, 1),
            PointField::new("x", 2, PointField::FLOAT64, 1),
            PointField::new("y", 10, PointField::FLOAT64, 1),
            PointField::new("z", 18, PointField::FLOAT64, 1),
        ],
        point_step: 26,
        row_step: 55,
        data,
        ..Default::default()
    };
    let c = msg.to_cloud().unwrap();
    assert_same(
        &c,
        &PointCloud {
            width: 2,
            height: 1,
            points: pts[..2].to_vec(),
            sources: vec![Source(0x1000), Source(0x1001)],
        },
    );
}

#[test]
fn pointcloud2_errors_name_the_problem() {
    let good = zxy_message(&[[1.0, 2.0, 3.0]; 4], 2, 2, false);
    let with = |f: &dyn Fn(&mut PointCloud2)| {
        let mut m = good.clone();
        f(&mut m);
        m.to_cloud()
    };
    assert_err_contains(
        with(&|m| m.fields.retain(|f| f.name != "y")),
        "no 'y' field (fields: z, x)",
    );
    assert_err_contains(
        with(&|m| m.data.pop().map(drop).unwrap_or(())),
        "data has 63 bytes, expected row_step 32 × height 2 = 64",
    );
    assert_err_contains(with(&|m| m.row_step = 31), "row_step 31 < width 2 × point_step 16 = 32");
    assert_err_contains(
        with(&|m| m.fields[1].offset = 13),
        "field 'x' (offset 13, 1 × 4 bytes) extends past point_step 16",
    );
    assert_err_contains(
        with(&|m| m.fields[2].count = 3),
        "field 'y' (offset 8, 3 × 4 bytes) extends past point_step 16",
    );
    assert_err_contains(with(&|m| m.fields[0].datatype = 9), "field 'z' has unknown datatype 9");
    assert_err_contains(
        with(&|m| m.fields[0].datatype = PointField::INT16),
        "coordinates must be FLOAT32 or FLOAT64",
    );
    assert_err_contains(
        with(&|m| {
            m.width = u32::MAX;
            m.height = u32::MAX;
            m.point_step = u32::MAX;
            m.row_step = u32::MAX;
        }),
        // On 64-bit targets the product fits; on 32-bit ones it is reported as an overflow.
        if cfg!(target_pointer_width = "64") {
            "row_step 4294967295 < width 4294967295 × point_step"
        } else {
            "overflows"
        },
    );
    assert_err_contains(
        with(&|m| {
            m.width = 1 << 20;
            m.height = 1 << 20;
            m.row_step = 16 << 20;
        }),
        "data has 64 bytes",
    );
    // CDR-level errors.
    let bytes = encode_cdr(&good);
    assert_err_contains(
        decode_cdr(&bytes[..2]),
        "too short for the 4-byte CDR encapsulation header",
    );
    let mut bad = bytes.clone();
    bad[1] = 3;
    assert_err_contains(decode_cdr(&bad), "bad encapsulation header 00 03");
    assert_err_contains(decode_cdr(&bytes[..6]), "truncated CDR while reading header.stamp.sec");
    assert_err_contains(decode_cdr(&bytes[..17]), "truncated CDR while reading header.frame_id");
    assert_err_contains(decode_cdr(&bytes[..40]), "truncated CDR while reading fields[0]");
    assert_err_contains(
        decode_cdr(&bytes[..bytes.len() - 10]),
        "truncated CDR while reading data",
    );
    assert_err_contains(
        decode_cdr(&bytes[..bytes.len() - 1]),
        "truncated CDR while reading is_dense",
    );
    let mut bad = bytes.clone();
    *bad.last_mut().unwrap() = 7;
    assert_err_contains(decode_cdr(&bad), "is_dense at offset");
    // A data length that claims 4 GiB must not allocate it.
    let mut m = good.clone();
    m.data.clear();
    let mut bytes = encode_cdr(&m);
    let at = bytes.len() - 5;
    bytes[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    assert_err_contains(decode_cdr(&bytes), "while reading data: needs 4294967295 bytes");
}

// ---- MCAP ----

#[test]
fn mcap_round_trips_several_messages() {
    let msgs: Vec<(u64, PointCloud2)> = sim_clouds()
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let t = 1_700_000_000_000_000_000 + i as u64 * 33_333_333;
            (t, PointCloud2::from_cloud(c, Time::from_nanos(t), "camera", i % 2 == 1))
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bag.mcap");
    mcap::write_pointcloud2s_file(&path, "/camera/depth/points", &msgs).unwrap();
    let back = mcap::read_pointcloud2s_file(&path, "/camera/depth/points").unwrap();
    assert_eq!(back, msgs);
    for ((_, m), c) in back.iter().zip(sim_clouds()) {
        assert_same(&m.to_cloud().unwrap(), c);
    }
    assert_eq!(
        msgs[1].1.header.stamp,
        Time {
            sec: 1_700_000_000,
            nanosec: 33_333_333
        }
    );

    // The file is a ROS 2 bag: schema and encodings as rosbag2 writes them.
    let bytes = std::fs::read(&path).unwrap();
    let summary = ::mcap::Summary::read(&bytes).unwrap().unwrap();
    let channel = summary.channels.values().next().unwrap();
    assert_eq!(channel.message_encoding, "cdr");
    let schema = channel.schema.as_ref().unwrap();
    assert_eq!(
        (schema.name.as_str(), schema.encoding.as_str()),
        ("sensor_msgs/msg/PointCloud2", "ros2msg")
    );

    assert_err_contains(
        mcap::read_pointcloud2s(&bytes, "/points"),
        "no topic '/points' in the file; topics present: /camera/depth/points",
    );
    assert!(
        mcap::read_pointcloud2s(&mcap::encode_pointcloud2s("/a", &[]).unwrap(), "/a")
            .unwrap()
            .is_empty()
    );
}

#[test]
fn mcap_rejects_other_encodings_and_schemas() {
    let write = |schema: &str, encoding: &str| {
        let mut w = ::mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
        let s = w.add_schema(schema, "ros2msg", b"").unwrap();
        let ch = w.add_channel(s, "/t", encoding, &Default::default()).unwrap();
        let header = ::mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 0,
            log_time: 5,
            publish_time: 5,
        };
        w.write_to_known_channel(&header, &encode_cdr(&PointCloud2::default()))
            .unwrap();
        w.finish().unwrap();
        w.into_inner().into_inner()
    };
    assert_err_contains(
        mcap::read_pointcloud2s(&write("sensor_msgs/msg/Image", "cdr"), "/t"),
        "schema 'sensor_msgs/msg/Image'",
    );
    assert_err_contains(
        mcap::read_pointcloud2s(&write("sensor_msgs/msg/PointCloud2", "json"), "/t"),
        "message encoding 'json'",
    );
    let ok = mcap::read_pointcloud2s(&write("sensor_msgs/msg/PointCloud2", "cdr"), "/t").unwrap();
    assert_eq!(ok, vec![(5, PointCloud2::default())]);
    assert_err_contains(
        mcap::read_pointcloud2s(b"not an mcap file", "/t"),
        "missing the MCAP magic",
    );
}

#[test]
fn mcap_rejects_a_chunk_record_longer_than_its_chunk() {
    // The mcap crate itself panics on this (found by the property tests below).
    let mut bytes = mcap::encode_pointcloud2s("/p", &[(1, PointCloud2::default())]).unwrap();
    // The first chunk's first inner record: magic 8, header record 9 + body, chunk record 9 + 40-byte fixed part.
    let header_len = u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
    let chunk = 8 + 9 + header_len;
    assert_eq!(bytes[chunk], 0x06, "expected a chunk record");
    let inner = chunk + 9 + 8 + 8 + 8 + 4 + 4 + 8;
    bytes[inner + 1..inner + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    assert_err_contains(
        mcap::read_pointcloud2s(&bytes, "/p"),
        &format!("chunk at byte {chunk}: record at byte 0 of the chunk"),
    );
}

#[test]
fn mcap_rejects_an_attachment_too_short_for_its_crc() {
    // The mcap crate slices such an attachment past its end and panics.
    let bytes = mcap::encode_pointcloud2s("/p", &[(1, PointCloud2::default())]).unwrap();
    let header_len = u64::from_le_bytes(bytes[9..17].try_into().unwrap()) as usize;
    let at = 8 + 9 + header_len;
    // Log and create time, name "a", media type "b", no data, then 2 of the CRC's 4 bytes.
    let mut body = vec![0u8; 16];
    for field in [b"a", b"b"] {
        body.extend_from_slice(&1u32.to_le_bytes());
        body.extend_from_slice(field);
    }
    body.extend_from_slice(&0u64.to_le_bytes());
    body.extend_from_slice(&[0, 0]);
    let mut record = vec![0x09];
    record.extend_from_slice(&(body.len() as u64).to_le_bytes());
    record.extend_from_slice(&body);
    let mut crafted = bytes[..at].to_vec();
    crafted.extend_from_slice(&record);
    crafted.extend_from_slice(&bytes[at..]);
    assert_err_contains(
        mcap::read_pointcloud2s(&crafted, "/p"),
        &format!("attachment at byte {at}: 0 bytes of data and a 4-byte CRC do not fit the 2 bytes"),
    );
}

// ---- read_file ----

#[test]
fn read_file_dispatches_on_extension() {
    let dir = tempfile::tempdir().unwrap();
    let c = small_cloud(0);
    let pcd_path = dir.path().join("a.PCD");
    std::fs::write(&pcd_path, pcd::write(&c, PcdEncoding::Binary)).unwrap();
    let ply_path = dir.path().join("a.ply");
    std::fs::write(&ply_path, ply::write(&c, PlyEncoding::BinaryBigEndian)).unwrap();
    assert_eq!(Format::from_path(&pcd_path), Some(Format::Pcd));
    assert_same(&formats::read_file(&pcd_path).unwrap(), &c);
    assert_same(&formats::read_file(&ply_path).unwrap(), &c);
    assert_err_contains(formats::read_file(&dir.path().join("a.xyz")), "unknown extension");
    let bad = dir.path().join("bad.ply");
    std::fs::write(&bad, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
    assert_err_contains(formats::read_file(&bad), "bad.ply: no 'element vertex'");
    assert!(matches!(
        formats::read_file(&dir.path().join("missing.pcd")),
        Err(Error::Io { .. })
    ));
}

// ---- Fuzzing: decoders return, whatever the bytes ----

/// Every valid encoding of the small cloud, for mutation.
fn encodings() -> &'static [(&'static str, Vec<u8>)] {
    static ENC: OnceLock<Vec<(&'static str, Vec<u8>)>> = OnceLock::new();
    ENC.get_or_init(|| {
        let c = small_cloud(0);
        let msg = PointCloud2::from_cloud(&c, stamp(), "cam", false);
        let msgs = vec![(1, msg.clone()), (2, PointCloud2::from_cloud(&c, stamp(), "cam", true))];
        vec![
            ("pcd", pcd::write(&c, PcdEncoding::Ascii)),
            ("pcd", pcd::write(&c, PcdEncoding::Binary)),
            ("ply", ply::write(&c, PlyEncoding::Ascii)),
            ("ply", ply::write(&c, PlyEncoding::BinaryLittleEndian)),
            ("ply", ply::write(&c, PlyEncoding::BinaryBigEndian)),
            ("cdr", encode_cdr(&msg)),
            (
                "cdr",
                encode_cdr_endian(&PointCloud2::from_cloud(&c, stamp(), "cam", true), true),
            ),
            ("mcap", mcap::encode_pointcloud2s("/p", &msgs).unwrap()),
        ]
    })
}

/// Runs the decoder for `kind`; only returning matters.
fn decode(kind: &str, bytes: &[u8]) {
    match kind {
        "pcd" => drop(pcd::read(bytes)),
        "ply" => drop(ply::read(bytes)),
        "cdr" => {
            if let Ok(m) = decode_cdr(bytes) {
                let _ = m.to_cloud();
            }
        }
        _ => {
            if let Ok(msgs) = mcap::read_pointcloud2s(bytes, "/p") {
                for (_, m) in msgs {
                    let _ = m.to_cloud();
                }
            }
        }
    }
}

/// A mutation of a valid encoding: byte edits, a digit run replaced, then a truncation.
#[derive(Debug, Clone)]
struct Mutation {
    which: usize,
    edits: Vec<(usize, u8)>,
    number: Option<(usize, u64)>,
    truncate: Option<usize>,
}

fn mutation() -> impl Strategy<Value = Mutation> {
    (
        any::<usize>(),
        prop::collection::vec((any::<usize>(), any::<u8>()), 0..6),
        prop::option::of((any::<usize>(), any::<u64>())),
        prop::option::weighted(0.5, any::<usize>()),
    )
        .prop_map(|(which, edits, number, truncate)| Mutation {
            which,
            edits,
            number,
            truncate,
        })
}

fn apply(m: &Mutation) -> (&'static str, Vec<u8>) {
    let all = encodings();
    let (kind, orig) = &all[m.which % all.len()];
    let mut b = orig.clone();
    if let Some((at, value)) = m.number {
        // Replace the digit run nearest `at` (a header number, in text formats) by `value`.
        let start = at % b.len();
        if let Some(i) = (start..b.len()).find(|&i| b[i].is_ascii_digit()) {
            let end = (i..b.len()).find(|&j| !b[j].is_ascii_digit()).unwrap_or(b.len());
            b.splice(i..end, value.to_string().into_bytes());
        }
    }
    for &(at, v) in &m.edits {
        let len = b.len();
        b[at % len] = v;
    }
    if let Some(t) = m.truncate {
        b.truncate(t % (b.len() + 1));
    }
    (kind, b)
}

proptest! {
    // PROPTEST_CASES raises the count for a longer local run.
    #![proptest_config(ProptestConfig {
        cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(1024),
        ..ProptestConfig::default()
    })]

    #[test]
    fn decoders_never_panic_on_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        for kind in ["pcd", "ply", "cdr", "mcap"] {
            decode(kind, &bytes);
        }
        // Inputs that start like a real file reach past the magic checks.
        for prefix in [&b"ply\nformat ascii 1.0\n"[..], b"ply\nformat binary_big_endian 1.0\n", b"FIELDS x y z\n", b"\x00\x01\x00\x00", b"\x89MCAP0\r\n"] {
            let input = [prefix, &bytes].concat();
            for kind in ["pcd", "ply", "cdr", "mcap"] {
                decode(kind, &input);
            }
        }
    }

    #[test]
    fn decoders_never_panic_on_mutated_valid_input(m in mutation()) {
        let (kind, bytes) = apply(&m);
        decode(kind, &bytes);
    }

    #[test]
    fn unmutated_encodings_decode(which in 0usize..8) {
        let (kind, bytes) = &encodings()[which];
        let ok = match *kind {
            "pcd" => pcd::read(bytes).is_ok(),
            "ply" => ply::read(bytes).is_ok(),
            "cdr" => decode_cdr(bytes).and_then(|m| m.to_cloud()).is_ok(),
            _ => mcap::read_pointcloud2s(bytes, "/p").is_ok(),
        };
        prop_assert!(ok, "{kind} encoding {which} fails to decode");
    }
}
