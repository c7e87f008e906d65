//! Live point clouds from a Zenoh key: `sensor_msgs/PointCloud2` published by ROS 2 through
//! rmw_zenoh or zenoh-bridge-ros2dds, decoded into [`PointCloud`]s as they arrive.
//!
//! Sessions are peers with explicit endpoints and multicast scouting off: scouting is
//! unreliable in containers and CI, and a peer's default listen port is random.
//!
//! The blocking calls ([`LiveCloudSource::open`], [`LiveCloudSource::recv_timeout`],
//! [`publish_pointcloud2`]) use zenoh's `Wait`; do not call them from inside a
//! current-thread async runtime (use [`LiveCloudSource::recv`] there).

use std::time::Duration;

use zenoh::Wait;
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};

pub use zenoh::Session;

use super::PointCloud;
use super::formats::pointcloud2::{PointCloud2, decode_cdr, encode_cdr};
use crate::error::{Error, Result};

/// The DDS type name rmw_zenoh puts in PointCloud2 data keys.
pub const POINTCLOUD2_TYPE: &str = "sensor_msgs::msg::dds_::PointCloud2_";

/// How ROS 2 topics are mapped onto Zenoh key expressions.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum KeyStyle {
    /// rmw_zenoh: `<domain_id>/<topic>/<type name>/<type hash>`.
    RmwZenoh {
        /// The ROS domain (`ROS_DOMAIN_ID`).
        domain_id: u32,
        /// The type hash (`RIHS01_…` on Jazzy, `TypeHashNotSupported` on Humble); `None`
        /// subscribes to any hash with `*`.
        type_hash: Option<String>,
    },
    /// zenoh-bridge-ros2dds: the topic without its leading slash, under an optional namespace.
    Bridge {
        /// The bridge's `namespace` setting, if any.
        namespace: Option<String>,
    },
}

impl KeyStyle {
    /// The key expression carrying PointCloud2 messages of ROS topic `topic` (e.g. `/camera/depth/points`).
    pub fn pointcloud2_key(&self, topic: &str) -> Result<String> {
        match self {
            KeyStyle::RmwZenoh { domain_id, type_hash } => rmw_zenoh_key(*domain_id, topic, type_hash.as_deref()),
            KeyStyle::Bridge { namespace } => bridge_key(namespace.as_deref(), topic),
        }
    }
}

/// The rmw_zenoh data key of a PointCloud2 topic; `type_hash: None` gives the wildcard `*`,
/// which matches both Humble's `TypeHashNotSupported` and Jazzy's `RIHS01_…`.
pub fn rmw_zenoh_key(domain_id: u32, topic: &str, type_hash: Option<&str>) -> Result<String> {
    let topic = topic_chunks(topic)?;
    let hash = match type_hash {
        None => "*",
        Some(h) if h.is_empty() || h.contains(['/', '*', '$', '#', '?']) => {
            return Err(Error::Config(format!(
                "type hash '{h}' must be a single key chunk (no '/', '*', '$', '#', '?')"
            )));
        }
        Some(h) => h,
    };
    checked_key(format!("{domain_id}/{topic}/{POINTCLOUD2_TYPE}/{hash}"))
}

/// The zenoh-bridge-ros2dds key of a topic: `<namespace/>topic` without leading slashes.
pub fn bridge_key(namespace: Option<&str>, topic: &str) -> Result<String> {
    let topic = topic_chunks(topic)?;
    match namespace.map(|ns| ns.trim_matches('/')).filter(|ns| !ns.is_empty()) {
        Some(ns) => checked_key(format!("{ns}/{topic}")),
        None => checked_key(topic.to_string()),
    }
}

/// A ROS topic name without its leading (and any trailing) slash; wildcards are refused
/// because a topic names one stream, and the caller builds wildcard keys on purpose.
fn topic_chunks(topic: &str) -> Result<&str> {
    let t = topic.trim_matches('/');
    if t.is_empty() || t.contains(['*', '$', '#', '?']) || t.contains("//") {
        return Err(Error::Config(format!(
            "ROS topic '{topic}' is not a plain topic name (empty, '//' or a Zenoh wildcard character)"
        )));
    }
    Ok(t)
}

/// Checks that `key` is a valid Zenoh key expression, so a bad topic fails here with its name.
fn checked_key(key: String) -> Result<String> {
    zenoh::key_expr::KeyExpr::try_from(key.as_str())
        .map_err(|e| Error::Config(format!("'{key}' is not a valid Zenoh key expression: {e}")))?;
    Ok(key)
}

/// The rmw_zenoh attachment: i64 LE sequence number, i64 LE source timestamp (ns), u8 GID
/// length (16), the 16-byte publisher GID.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RmwAttachment {
    /// The publisher's message sequence number.
    pub sequence: i64,
    /// When the publisher sent the message, nanoseconds since the epoch.
    pub timestamp_ns: i64,
    /// The publisher's global id.
    pub gid: [u8; 16],
}

const ATTACHMENT_LEN: usize = 8 + 8 + 1 + 16;

impl RmwAttachment {
    /// The attachment's wire bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(ATTACHMENT_LEN);
        out.extend_from_slice(&self.sequence.to_le_bytes());
        out.extend_from_slice(&self.timestamp_ns.to_le_bytes());
        out.push(16);
        out.extend_from_slice(&self.gid);
        out
    }

    /// Parses an attachment, refusing any length or GID length other than the layout above.
    pub fn parse(bytes: &[u8]) -> Result<Self> {
        let bad = |reason: String| Error::Format {
            format: "rmw_zenoh attachment",
            reason,
        };
        if bytes.len() != ATTACHMENT_LEN {
            return Err(bad(format!("{} bytes, expected {ATTACHMENT_LEN}", bytes.len())));
        }
        let (seq, rest) = bytes
            .split_first_chunk::<8>()
            .ok_or_else(|| bad("no sequence".into()))?;
        let (ts, rest) = rest
            .split_first_chunk::<8>()
            .ok_or_else(|| bad("no timestamp".into()))?;
        let (&gid_len, gid) = rest.split_first().ok_or_else(|| bad("no GID length".into()))?;
        if gid_len != 16 {
            return Err(bad(format!("GID length {gid_len}, expected 16")));
        }
        let gid: [u8; 16] = gid.try_into().map_err(|_| bad("GID is not 16 bytes".into()))?;
        Ok(RmwAttachment {
            sequence: i64::from_le_bytes(*seq),
            timestamp_ns: i64::from_le_bytes(*ts),
            gid,
        })
    }
}

/// Where a Zenoh peer session connects and listens.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LiveConfig {
    /// Endpoints to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`; empty listens nowhere.
    pub listen: Vec<String>,
}

impl LiveConfig {
    /// The endpoints, for error messages.
    fn describe(&self) -> String {
        format!(
            "connect [{}], listen [{}]",
            self.connect.join(", "),
            self.listen.join(", ")
        )
    }

    /// The zenoh configuration: peer mode, these endpoints only, multicast scouting off.
    pub fn to_zenoh(&self) -> Result<zenoh::Config> {
        let endpoints = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
        let mut cfg = zenoh::Config::default();
        let set = |cfg: &mut zenoh::Config, key: &str, value: &str| {
            cfg.insert_json5(key, value)
                .map_err(|e| Error::Config(format!("zenoh {key} = {value} ({}): {e}", self.describe())))
        };
        set(&mut cfg, "mode", r#""peer""#)?;
        set(&mut cfg, "connect/endpoints", &endpoints(&self.connect))?;
        set(&mut cfg, "listen/endpoints", &endpoints(&self.listen))?;
        set(&mut cfg, "scouting/multicast/enabled", "false")?;
        Ok(cfg)
    }

    /// Opens a peer session with this configuration.
    pub fn open(&self) -> Result<Session> {
        let cfg = self.to_zenoh()?;
        zenoh::open(cfg)
            .wait()
            .map_err(|e| Error::Network(format!("opening a zenoh session ({}): {e}", self.describe())))
    }
}

/// One decoded message.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveFrame {
    /// The key the message was published on (concrete, not the subscribed wildcard).
    pub key: String,
    /// The message's header stamp, nanoseconds since the epoch.
    pub stamp_ns: i64,
    /// The rmw_zenoh sequence number, when the message carried a valid attachment.
    pub sequence: Option<i64>,
    /// The points.
    pub cloud: PointCloud,
}

/// Decodes one sample; errors name the key so a caller that skips bad messages can log them.
fn decode_sample(sample: &Sample) -> Result<LiveFrame> {
    let key = sample.key_expr().as_str().to_string();
    let named = |e: Error| match e {
        Error::Format { format, reason } => Error::Format {
            format,
            reason: format!("on key '{key}': {reason}"),
        },
        other => other,
    };
    let msg = decode_cdr(&sample.payload().to_bytes()).map_err(named)?;
    let cloud = msg.to_cloud().map_err(named)?;
    let sequence = sample
        .attachment()
        .and_then(|a| match RmwAttachment::parse(&a.to_bytes()) {
            Ok(att) => Some(att.sequence),
            Err(e) => {
                // Non-rmw publishers may attach anything; the cloud is still good.
                tracing::warn!("ignoring attachment on key '{key}': {e}");
                None
            }
        });
    let stamp = msg.header.stamp;
    Ok(LiveFrame {
        key,
        stamp_ns: i64::from(stamp.sec) * 1_000_000_000 + i64::from(stamp.nanosec),
        sequence,
        cloud,
    })
}

/// A subscription to PointCloud2 messages on a key expression, yielding decoded clouds.
pub struct LiveCloudSource {
    /// Kept so the session lives as long as the subscription.
    session: Session,
    subscriber: Subscriber<FifoChannelHandler<Sample>>,
    key: String,
}

impl LiveCloudSource {
    /// Opens a peer session from `config` and subscribes to `key` (wildcards allowed).
    pub fn open(config: &LiveConfig, key: &str) -> Result<Self> {
        Self::from_session(config.open()?, key)
    }

    /// Subscribes to `key` on an existing session (a clone of a `Session` shares it).
    pub fn from_session(session: Session, key: &str) -> Result<Self> {
        let subscriber = session
            .declare_subscriber(key)
            .wait()
            .map_err(|e| Error::Network(format!("subscribing to '{key}': {e}")))?;
        Ok(LiveCloudSource {
            session,
            subscriber,
            key: key.to_string(),
        })
    }

    /// The subscribed key expression.
    pub fn key(&self) -> &str {
        &self.key
    }

    /// The session the subscription lives on.
    pub fn session(&self) -> &Session {
        &self.session
    }

    fn closed(&self, e: impl std::fmt::Display) -> Error {
        Error::Network(format!("subscription to '{}' closed: {e}", self.key))
    }

    /// Waits for the next message; a payload that does not decode is an `Error::Format`
    /// naming its key, after which the source is still usable.
    pub async fn recv(&self) -> Result<LiveFrame> {
        loop {
            let sample = self.subscriber.recv_async().await.map_err(|e| self.closed(e))?;
            // Deletes carry no cloud (a bridge may forward them); wait for the next put.
            if sample.kind() == SampleKind::Put {
                return decode_sample(&sample);
            }
        }
    }

    /// Waits up to `timeout` for the next message (`Ok(None)` when none came), blocking.
    pub fn recv_timeout(&self, timeout: Duration) -> Result<Option<LiveFrame>> {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            match self.subscriber.recv_deadline(deadline).map_err(|e| self.closed(e))? {
                None => return Ok(None),
                Some(s) if s.kind() == SampleKind::Put => return decode_sample(&s).map(Some),
                Some(_) => {}
            }
        }
    }

    /// Blocking iterator over messages, ending when the subscription closes.
    pub fn iter(&self) -> impl Iterator<Item = Result<LiveFrame>> + '_ {
        self.subscriber
            .iter()
            .filter(|s| s.kind() == SampleKind::Put)
            .map(|s| decode_sample(&s))
    }
}

/// Publishes `msg` on `key` as CDR (encoding `application/cdr`), with the rmw_zenoh
/// attachment when given, blocking until zenoh has taken it. Congestion blocks rather
/// than drops (zenoh's default for puts), so a replayed recording loses no frame when the
/// link is slow; a driver that prefers fresh frames to complete ones should not use this.
pub fn publish_pointcloud2(
    session: &Session,
    key: &str,
    msg: &PointCloud2,
    attachment: Option<&RmwAttachment>,
) -> Result<()> {
    session
        .put(key, encode_cdr(msg))
        .encoding(Encoding::APPLICATION_CDR)
        .attachment(attachment.map(RmwAttachment::to_bytes))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(|e| Error::Network(format!("publishing on '{key}': {e}")))
}

/// How long [`wait_for_subscriber`] polls between checks.
const MATCH_POLL: Duration = Duration::from_millis(10);

/// Waits until some subscriber matches `key` (so a first message is not lost before the
/// peers have exchanged interests); `false` when none appeared within `timeout`.
pub fn wait_for_subscriber(session: &Session, key: &str, timeout: Duration) -> Result<bool> {
    let publisher = session
        .declare_publisher(key)
        .wait()
        .map_err(|e| Error::Network(format!("declaring a publisher on '{key}': {e}")))?;
    let deadline = std::time::Instant::now() + timeout;
    loop {
        let status = publisher
            .matching_status()
            .wait()
            .map_err(|e| Error::Network(format!("matching status of '{key}': {e}")))?;
        if status.matching() {
            return Ok(true);
        }
        if std::time::Instant::now() >= deadline {
            return Ok(false);
        }
        std::thread::sleep(MATCH_POLL);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rmw_keys() {
        assert_eq!(
            rmw_zenoh_key(0, "/camera/depth/points", None).unwrap(),
            "0/camera/depth/points/sensor_msgs::msg::dds_::PointCloud2_/*"
        );
        assert_eq!(
            rmw_zenoh_key(7, "points", Some("TypeHashNotSupported")).unwrap(),
            "7/points/sensor_msgs::msg::dds_::PointCloud2_/TypeHashNotSupported"
        );
        assert!(rmw_zenoh_key(0, "/", None).is_err());
        assert!(rmw_zenoh_key(0, "/a/*", None).is_err());
        assert!(rmw_zenoh_key(0, "/a", Some("x/y")).is_err());
    }

    #[test]
    fn bridge_keys() {
        assert_eq!(bridge_key(None, "/camera/points").unwrap(), "camera/points");
        assert_eq!(
            bridge_key(Some("/robot1/"), "/camera/points").unwrap(),
            "robot1/camera/points"
        );
        assert_eq!(bridge_key(Some(""), "points").unwrap(), "points");
        let style = KeyStyle::Bridge {
            namespace: Some("bot".into()),
        };
        assert_eq!(style.pointcloud2_key("/p").unwrap(), "bot/p");
    }

    #[test]
    fn attachment_round_trip_and_rejects() {
        let a = RmwAttachment {
            sequence: -3,
            timestamp_ns: 1_700_000_000_123_456_789,
            gid: *b"0123456789abcdef",
        };
        let bytes = a.to_bytes();
        assert_eq!(bytes.len(), 33);
        assert_eq!(bytes[16], 16);
        assert_eq!(RmwAttachment::parse(&bytes).unwrap(), a);
        assert!(RmwAttachment::parse(&bytes[..32]).is_err());
        let mut bad_len = bytes.clone();
        bad_len[16] = 8;
        assert!(RmwAttachment::parse(&bad_len).is_err());
        assert!(RmwAttachment::parse(&[]).is_err());
    }

    #[test]
    fn config_is_peer_without_multicast() {
        let cfg = LiveConfig {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec![],
        }
        .to_zenoh()
        .unwrap();
        assert_eq!(cfg.get_json("mode").unwrap(), r#""peer""#);
        assert_eq!(cfg.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert!(
            cfg.get_json("connect/endpoints")
                .unwrap()
                .contains("tcp/127.0.0.1:7447")
        );
    }
}
