//! The corpus record schema, version 1 (documented in docs/corpus-schema.md).
//!
//! Records use plain arrays, not library types, so the wire format stays stable while the
//! code evolves; conversions to and from the library's types validate on the way in.

use nalgebra::{Isometry3, Quaternion, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::chain::{Chain, Joint, JointKind, Link};
use crate::config::MotionKind;
use crate::error::{Error, Result};
use crate::sensor::{DepthCamera, Intrinsics, NoiseModel};
use crate::sim::scene::{Blob, Rect, Scene};
use crate::sim::{JointObservability, SequenceSetup};

/// `schema` field of every shard.
pub const SHARD_SCHEMA: &str = "morph.corpus.shard";
/// `schema` field of the manifest.
pub const MANIFEST_SCHEMA: &str = "morph.corpus.manifest";
/// Current version of both.
pub const SCHEMA_VERSION: u32 = 1;

/// One shard file: a run of consecutive sequences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shard {
    /// Always [`SHARD_SCHEMA`].
    pub schema: String,
    /// Always [`SCHEMA_VERSION`] for this code.
    pub version: u32,
    /// Shard number from 0; the file is `shard-{index:05}.cbor`.
    pub index: u32,
    /// Id of the first sequence; ids are consecutive.
    pub first_sequence: u64,
    /// The sequences.
    pub sequences: Vec<SequenceRecord>,
}

/// One recorded sequence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceRecord {
    /// Sequence id within the corpus.
    pub id: u64,
    /// Seed of the sequence's own random streams (re-renders it exactly).
    pub seed: u64,
    /// Motion generator.
    pub motion: MotionKind,
    /// The chain: link lengths and radii, joint types, axes and limits (constant per sequence).
    pub chain: ChainRecord,
    /// The camera model (its pose is per frame).
    pub camera: CameraRecord,
    /// Table, wall and clutter, world frame.
    pub scene: SceneRecord,
    /// Per joint: was it observable over the sequence.
    pub observability: Vec<ObservabilityRecord>,
    /// The frames.
    pub frames: Vec<FrameRecord>,
}

/// A pose: translation (m) and unit quaternion (x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseRecord {
    /// Translation, metres.
    pub translation: [f64; 3],
    /// Rotation quaternion (x, y, z, w).
    pub rotation_xyzw: [f64; 4],
}

/// A link.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkRecord {
    /// Joint-to-joint length, metres.
    pub length_m: f64,
    /// Radius, metres.
    pub radius_m: f64,
}

/// A joint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointRecord {
    /// "revolute" or "prismatic".
    pub kind: JointKind,
    /// Axis in the parent link's frame (unit).
    pub axis: [f64; 3],
    /// Position limits (radians or metres).
    pub limits: [f64; 2],
}

/// A chain.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChainRecord {
    /// Base link pose in the world.
    pub base: PoseRecord,
    /// Links, base first.
    pub links: Vec<LinkRecord>,
    /// Joints, j_0 first.
    pub joints: Vec<JointRecord>,
}

/// Camera model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraRecord {
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// Focal lengths and principal point, px: [fx, fy, cx, cy].
    pub fx_fy_cx_cy: [f64; 4],
    /// Valid range, metres.
    pub range_m: [f32; 2],
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// Axial noise scale, lateral σ (px), grazing fade and cutoff (rad).
    pub noise: [f32; 4],
}

/// A rectangle (table top or wall).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RectRecord {
    /// Centre, m.
    pub center: [f64; 3],
    /// First in-plane unit axis.
    pub e1: [f64; 3],
    /// Second in-plane unit axis.
    pub e2: [f64; 3],
    /// Half extents, m.
    pub half: [f64; 2],
}

impl RectRecord {
    /// Checks the rectangle can be rendered: finite, unit axes at right angles, positive
    /// half extents; the error names what is wrong.
    pub fn check(&self) -> std::result::Result<(), String> {
        // The axes are written from unit vectors in f64: far tighter than this.
        const TOL: f64 = 1e-6;
        let all = [self.center, self.e1, self.e2].into_iter().flatten().chain(self.half);
        if !all.into_iter().all(f64::is_finite) {
            return Err("a centre, axis or half extent is not finite".into());
        }
        for (name, e) in [("e1", self.e1), ("e2", self.e2)] {
            if (Vector3::from(e).norm() - 1.0).abs() > TOL {
                return Err(format!("axis {name} {e:?} is not a unit vector"));
            }
        }
        if Vector3::from(self.e1).dot(&Vector3::from(self.e2)).abs() > TOL {
            return Err(format!(
                "axes e1 {:?} and e2 {:?} are not at right angles",
                self.e1, self.e2
            ));
        }
        if !self.half.iter().all(|&h| h > 0.0) {
            return Err(format!("half extents {:?} must be positive", self.half));
        }
        Ok(())
    }
}

/// A distractor sphere.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BlobRecord {
    /// Centre, m.
    pub center: [f64; 3],
    /// Radius, m.
    pub radius: f64,
}

/// Scene besides the arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneRecord {
    /// Table top (when it emits points).
    pub table: Option<RectRecord>,
    /// Wall.
    pub wall: Option<RectRecord>,
    /// Distractor blobs.
    pub clutter: Vec<BlobRecord>,
}

/// Observability of one joint over the sequence.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservabilityRecord {
    /// Whether the joint was observable.
    pub observable: bool,
    /// Frames with both adjacent links visible.
    pub visible_frames: u32,
    /// Position range seen while visible (rad or m).
    pub motion: f64,
    /// Largest bend seen while visible, rad.
    pub max_bend_rad: f64,
}

/// One frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameRecord {
    /// Frame number from 0.
    pub frame: u32,
    /// Time since the first frame, s.
    pub time_s: f64,
    /// Joint positions (rad or m), j_0 first.
    pub joint_positions: Vec<f64>,
    /// n + 1 link endpoint vertices, world frame, base first (joints at inner vertices).
    pub vertices: Vec<[f32; 3]>,
    /// Joint axes in the world frame at this pose.
    pub joint_axes: Vec<[f32; 3]>,
    /// Camera (optical frame) pose in the world.
    pub camera_pose: PoseRecord,
    /// Valid returns per link.
    pub link_points: Vec<u32>,
    /// Skeleton points, camera frame, base first.
    pub skeleton: Vec<[f32; 3]>,
    /// The full cloud, when generated with `--clouds`.
    pub cloud: Option<CloudRecord>,
}

/// The valid returns of one frame, packed little-endian.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CloudRecord {
    /// Pixel index (v · width + u) of each point, u32 LE.
    #[serde(with = "serde_bytes")]
    pub pixels: Vec<u8>,
    /// x, y, z per point, f32 LE, camera optical frame, metres.
    #[serde(with = "serde_bytes")]
    pub points: Vec<u8>,
    /// Source label per point, u16 LE (see `sensor::Source`).
    #[serde(with = "serde_bytes")]
    pub sources: Vec<u8>,
}

impl PoseRecord {
    /// From an isometry.
    pub fn from_isometry(p: &Isometry3<f64>) -> Self {
        let q = p.rotation.quaternion();
        Self {
            translation: p.translation.vector.into(),
            rotation_xyzw: [q.i, q.j, q.k, q.w],
        }
    }

    /// To an isometry; the quaternion must be finite and non-zero.
    pub fn to_isometry(&self) -> Result<Isometry3<f64>> {
        let [x, y, z, w] = self.rotation_xyzw;
        let q = Quaternion::new(w, x, y, z);
        if !(q.coords.iter().all(|v| v.is_finite())
            && q.norm() > 1e-9
            && self.translation.iter().all(|v| v.is_finite()))
        {
            return Err(Error::Chain(format!("pose {self:?} is not a valid rigid transform")));
        }
        Ok(Isometry3::from_parts(
            Translation3::from(Vector3::from(self.translation)),
            UnitQuaternion::from_quaternion(q),
        ))
    }
}

impl ChainRecord {
    /// From a chain.
    pub fn from_chain(c: &Chain) -> Self {
        Self {
            base: PoseRecord::from_isometry(&c.base),
            links: c
                .links
                .iter()
                .map(|l| LinkRecord {
                    length_m: l.length,
                    radius_m: l.radius,
                })
                .collect(),
            joints: c
                .joints
                .iter()
                .map(|j| JointRecord {
                    kind: j.kind,
                    axis: j.axis.into_inner().into(),
                    limits: j.limits,
                })
                .collect(),
        }
    }

    /// To a validated chain.
    pub fn to_chain(&self) -> Result<Chain> {
        let links = self
            .links
            .iter()
            .map(|l| Link {
                length: l.length_m,
                radius: l.radius_m,
            })
            .collect();
        let joints = self
            .joints
            .iter()
            .enumerate()
            .map(|(i, j)| Joint::from_parts(i, j.kind, j.axis, j.limits))
            .collect::<Result<Vec<_>>>()?;
        Chain::new(self.base.to_isometry()?, links, joints)
    }
}

impl CameraRecord {
    /// From a camera (its pose goes per frame).
    pub fn from_camera(c: &DepthCamera) -> Self {
        let i = &c.intrinsics;
        Self {
            width: i.width as u32,
            height: i.height as u32,
            fx_fy_cx_cy: [i.fx, i.fy, i.cx, i.cy],
            range_m: c.range_m,
            rate_hz: c.rate_hz,
            noise: [
                c.noise.axial_scale,
                c.noise.lateral_px,
                c.noise.fade_rad,
                c.noise.cutoff_rad,
            ],
        }
    }

    /// To a camera at `pose`.
    pub fn to_camera(&self, pose: Isometry3<f64>) -> DepthCamera {
        let [fx, fy, cx, cy] = self.fx_fy_cx_cy;
        DepthCamera {
            intrinsics: Intrinsics {
                width: self.width as usize,
                height: self.height as usize,
                fx,
                fy,
                cx,
                cy,
            },
            range_m: self.range_m,
            rate_hz: self.rate_hz,
            noise: NoiseModel {
                axial_scale: self.noise[0],
                lateral_px: self.noise[1],
                fade_rad: self.noise[2],
                cutoff_rad: self.noise[3],
            },
            world_from_camera: pose,
        }
    }
}

fn rect_record(r: &Rect) -> RectRecord {
    RectRecord {
        center: r.center.coords.into(),
        e1: r.e1.into_inner().into(),
        e2: r.e2.into_inner().into(),
        half: r.half,
    }
}

fn rect_from(r: &RectRecord) -> Rect {
    Rect {
        center: r.center.into(),
        e1: Unit::new_normalize(r.e1.into()),
        e2: Unit::new_normalize(r.e2.into()),
        half: r.half,
    }
}

impl SceneRecord {
    /// From a scene.
    pub fn from_scene(s: &Scene) -> Self {
        Self {
            table: s.table.as_ref().map(rect_record),
            wall: s.wall.as_ref().map(rect_record),
            clutter: s
                .clutter
                .iter()
                .map(|b| BlobRecord {
                    center: b.center.coords.into(),
                    radius: b.radius,
                })
                .collect(),
        }
    }

    /// To a scene.
    pub fn to_scene(&self) -> Scene {
        Scene {
            table: self.table.as_ref().map(rect_from),
            wall: self.wall.as_ref().map(rect_from),
            clutter: self
                .clutter
                .iter()
                .map(|b| Blob {
                    center: b.center.into(),
                    radius: b.radius,
                })
                .collect(),
        }
    }
}

impl From<&JointObservability> for ObservabilityRecord {
    fn from(o: &JointObservability) -> Self {
        Self {
            observable: o.observable,
            visible_frames: o.visible_frames,
            motion: o.motion,
            max_bend_rad: o.max_bend_rad,
        }
    }
}

impl SequenceRecord {
    /// Number of links of the recorded chain.
    pub fn link_count(&self) -> usize {
        self.chain.links.len()
    }

    /// Whether every joint was observable.
    pub fn fully_observable(&self) -> bool {
        self.observability.iter().all(|o| o.observable)
    }

    /// The smallest share of the frames in which any joint was visible (both its links
    /// showing); `None` for a chain without joints or a sequence without frames.
    pub fn least_visible_share(&self) -> Option<f64> {
        let frames = self.frames.len();
        (frames > 0)
            .then(|| {
                self.observability
                    .iter()
                    .map(|o| o.visible_frames as f64 / frames as f64)
                    .reduce(f64::min)
            })
            .flatten()
    }

    /// The smallest range any revolute joint moved through while visible, radians;
    /// `None` for a chain without revolute joints.
    pub fn least_revolute_motion_rad(&self) -> Option<f64> {
        self.chain
            .joints
            .iter()
            .zip(&self.observability)
            .filter(|(j, _)| j.kind == JointKind::Revolute)
            .map(|(_, o)| o.motion)
            .reduce(f64::min)
    }

    /// The setup needed to re-render this sequence (camera at its first frame's pose).
    pub fn setup(&self) -> Result<SequenceSetup> {
        let pose = match self.frames.first() {
            Some(f) => f.camera_pose.to_isometry()?,
            None => Isometry3::identity(),
        };
        Ok(SequenceSetup {
            chain: self.chain.to_chain()?,
            camera: self.camera.to_camera(pose),
            scene: self.scene.to_scene(),
            motion: self.motion,
        })
    }

    /// Structural checks a decoder cannot make: counts agree with the chain.
    pub fn check(&self) -> std::result::Result<(), String> {
        let chain = self
            .chain
            .to_chain()
            .map_err(|e| format!("sequence {}: {e}", self.id))?;
        let cam = &self.camera;
        let pixels = u64::from(cam.width) * u64::from(cam.height);
        if cam.width == 0 || cam.height == 0 || pixels > 1 << 24 {
            return Err(format!(
                "sequence {}: camera image {}×{} is not usable",
                self.id, cam.width, cam.height
            ));
        }
        if !cam.fx_fy_cx_cy.iter().all(|v| v.is_finite()) || cam.fx_fy_cx_cy[0] <= 0.0 || cam.fx_fy_cx_cy[1] <= 0.0 {
            return Err(format!(
                "sequence {}: camera intrinsics {:?} are not valid",
                self.id, cam.fx_fy_cx_cy
            ));
        }
        if !(cam.rate_hz.is_finite() && crate::config::RATE_HZ.contains(&cam.rate_hz)) {
            return Err(format!(
                "sequence {}: camera rate {} Hz (must lie in [{}, {}])",
                self.id,
                cam.rate_hz,
                crate::config::RATE_HZ.start(),
                crate::config::RATE_HZ.end()
            ));
        }
        let range = cam.range_m;
        let range_ok = range.iter().all(|r| r.is_finite()) && 0.0 < range[0] && range[0] < range[1];
        let noise_ok = cam.noise.iter().all(|v| v.is_finite() && *v >= 0.0);
        if !(range_ok && noise_ok) {
            return Err(format!(
                "sequence {}: camera range {:?} m or noise {:?} is not valid",
                self.id, cam.range_m, cam.noise
            ));
        }
        if self.scene.clutter.len() > crate::sim::scene::MAX_CLUTTER {
            return Err(format!(
                "sequence {}: {} clutter blobs (at most {})",
                self.id,
                self.scene.clutter.len(),
                crate::sim::scene::MAX_CLUTTER
            ));
        }
        for (what, rect) in [("table", &self.scene.table), ("wall", &self.scene.wall)] {
            if let Some(r) = rect
                && let Err(reason) = r.check()
            {
                return Err(format!("sequence {}: scene {what}: {reason}", self.id));
            }
        }
        for (i, b) in self.scene.clutter.iter().enumerate() {
            if !(b.center.iter().all(|v| v.is_finite()) && b.radius.is_finite() && b.radius > 0.0) {
                return Err(format!(
                    "sequence {}: clutter blob {i} (centre {:?}, radius {}) is not valid",
                    self.id, b.center, b.radius
                ));
            }
        }
        if self.observability.len() != chain.dof() {
            return Err(format!(
                "sequence {}: {} observability flags for {} joints",
                self.id,
                self.observability.len(),
                chain.dof()
            ));
        }
        for (j, o) in self.observability.iter().enumerate() {
            // A joint is observable only where it was seen.
            let seen_ok = o.visible_frames as usize <= self.frames.len() && (o.visible_frames > 0 || !o.observable);
            if !(seen_ok && o.motion.is_finite() && o.motion >= 0.0) {
                return Err(format!(
                    "sequence {}: joint {j} visible in {} of {} frames (observable: {}), motion {}",
                    self.id,
                    o.visible_frames,
                    self.frames.len(),
                    o.observable,
                    o.motion
                ));
            }
            if !(o.max_bend_rad.is_finite() && (0.0..=std::f64::consts::PI).contains(&o.max_bend_rad)) {
                return Err(format!(
                    "sequence {}: joint {j} largest bend {} rad (must lie in [0, π])",
                    self.id, o.max_bend_rad
                ));
            }
        }
        for (i, f) in self.frames.iter().enumerate() {
            let finite = |v: &[[f32; 3]]| v.iter().flatten().all(|x| x.is_finite());
            let bad = if f.frame as usize != i {
                Some(format!("frame number {} at position {i}", f.frame))
            } else if !f.time_s.is_finite()
                || !f.joint_positions.iter().all(|q| q.is_finite())
                || !finite(&f.vertices)
                || !finite(&f.joint_axes)
                || !finite(&f.skeleton)
            {
                Some("a time, joint position, vertex, axis or skeleton point is not finite".into())
            } else if f.joint_positions.len() != chain.dof() {
                Some(format!(
                    "{} joint positions for {} joints",
                    f.joint_positions.len(),
                    chain.dof()
                ))
            } else if f.vertices.len() != chain.link_count() + 1 {
                Some(format!(
                    "{} vertices for {} links",
                    f.vertices.len(),
                    chain.link_count()
                ))
            } else if f.joint_axes.len() != chain.dof() || f.link_points.len() != chain.link_count() {
                Some("joint axes or link point counts do not match the chain".into())
            } else if let Some(c) = &f.cloud {
                let n = c.pixels.len() / 4;
                let in_image = c
                    .pixels
                    .chunks_exact(4)
                    .all(|b| u64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])) < pixels);
                if c.pixels.len() % 4 != 0 || c.points.len() != n * 12 || c.sources.len() != n * 2 {
                    Some("cloud arrays disagree in length".to_string())
                } else {
                    (!in_image).then(|| "cloud pixel index outside the image".to_string())
                }
            } else {
                None
            };
            if let Some(why) = bad {
                return Err(format!("sequence {} frame {i}: {why}", self.id));
            }
        }
        Ok(())
    }
}
