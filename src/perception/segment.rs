//! Segmentation (Sec. III-B): RANSAC removal of the large planes (tables, walls), then
//! Euclidean clustering of what is left; the large, elongated clusters are arm candidates.

use rustc_hash::{FxHashMap as HashMap, FxHashSet as HashSet};

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::config::SegmentationConfig;
use crate::error::{Error, Result};
use crate::rng::{Draw, SimRng, stream};
use crate::sensor::{DepthCamera, NoiseModel, PointCloud};

type V3 = Vector3<f32>;

/// A plane `normal · p = offset` found in the cloud (camera frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal, oriented towards the camera.
    pub normal: [f32; 3],
    /// Offset along the normal, metres.
    pub offset: f32,
    /// Points assigned to it.
    pub inliers: usize,
}

impl Plane {
    /// Signed distance of `p` from the plane (positive on the camera's side).
    pub fn distance(&self, p: &[f32; 3]) -> f32 {
        self.normal[0] * p[0] + self.normal[1] * p[1] + self.normal[2] * p[2] - self.offset
    }
}

/// A cluster of points left after plane removal.
#[derive(Debug, Clone, PartialEq)]
pub struct Cluster {
    /// Indices into the cloud's points.
    pub indices: Vec<u32>,
    /// Centroid, camera frame.
    pub centroid: [f32; 3],
    /// Extent along the cluster's main axis, metres.
    pub extent_m: f32,
}

/// What segmentation found in one cloud.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Segmentation {
    /// Planes removed, largest first.
    pub planes: Vec<Plane>,
    /// Arm candidates: large, elongated clusters, largest first.
    pub arms: Vec<Cluster>,
    /// Clusters kept as clutter (large enough, but compact).
    pub clutter: Vec<Cluster>,
    /// Points dropped as small blobs.
    pub dropped: usize,
}

/// Stateful segmenter, seeded so the same cloud always gives the same answer.
pub struct Segmenter {
    cfg: SegmentationConfig,
    noise: NoiseModel,
    inv_f: f32,
    rng: SimRng,
}

impl Segmenter {
    /// A segmenter for clouds from `camera`, whose noise model sizes the plane inlier band.
    pub fn new(cfg: SegmentationConfig, camera: &DepthCamera) -> Self {
        // Never narrower than the real sensor's band, even for a noise-free simulation.
        let noise = NoiseModel {
            axial_scale: camera.noise.axial_scale.max(1.0),
            lateral_px: camera.noise.lateral_px.max(0.5),
            ..camera.noise
        };
        Self {
            cfg,
            noise,
            inv_f: (1.0 / camera.intrinsics.fx.min(camera.intrinsics.fy)) as f32,
            rng: stream(0x5e6, 0),
        }
    }

    /// Inlier band for `p` against a plane of unit normal `n`: the spread of a point's
    /// distance to the plane that the sensor's axial and lateral noise cause there.
    fn band(&self, p: &[f32; 3], n: &[f32; 3]) -> f32 {
        let v = V3::from(*p);
        let (z, r) = (v.z.max(0.3), v.norm().max(0.3));
        let cos = (V3::from(*n).dot(&v) / r).abs().min(1.0);
        let theta = crate::sensor::camera::acos_fast(cos).min(self.noise.cutoff_rad);
        let axial = self.noise.axial_sigma_m(z, theta) * cos * r / z;
        let lateral = self.noise.lateral_px * z * self.inv_f * (1.0 - cos * cos).sqrt();
        self.cfg.plane_sigmas as f32 * (axial * axial + lateral * lateral).sqrt() + self.cfg.plane_floor_m as f32
    }

    /// Segments `cloud`. Errors only when it holds no finite point.
    pub fn segment(&mut self, cloud: &PointCloud) -> Result<Segmentation> {
        self.rng = stream(0x5e6, 0); // same cloud, same answer
        let mut idx: Vec<u32> = (0..cloud.points.len() as u32)
            .filter(|&i| PointCloud::is_valid(&cloud.points[i as usize]))
            .collect();
        if idx.is_empty() {
            return Err(Error::Cloud(if cloud.points.is_empty() {
                "the cloud is empty".into()
            } else {
                format!("none of the cloud's {} points is finite", cloud.points.len())
            }));
        }
        let pts = &cloud.points;
        let total = idx.len();
        let min_plane = ((self.cfg.min_plane_fraction * total as f64) as usize).max(self.cfg.min_plane_points.max(3));
        let mut seg = Segmentation::default();
        let mut plane_points: Vec<u32> = Vec::new();
        while seg.planes.len() < self.cfg.max_planes && idx.len() >= min_plane {
            let Some(hypothesis) = self.ransac(pts, &idx) else {
                break;
            };
            // Refine on every inlier by least squares, then take the refined plane's inliers.
            let (first, _) = self.inlier_mask(&hypothesis, pts, &idx);
            let plane =
                fit_plane(pts, idx.iter().zip(&first).filter(|(_, k)| **k).map(|(&i, _)| i)).unwrap_or(hypothesis);
            let (mask, spread) = self.inlier_mask(&plane, pts, &idx);
            let inliers: Vec<u32> = idx.iter().zip(&mask).filter(|(_, k)| **k).map(|(&i, _)| i).collect();
            if inliers.len() < min_plane || !self.is_surface(pts, &inliers, spread) {
                break;
            }
            let mut keep = mask.iter().map(|k| !k);
            idx.retain(|_| keep.next().unwrap_or(true));
            seg.planes.push(Plane {
                inliers: inliers.len(),
                ..plane
            });
            plane_points.extend(inliers);
        }
        self.cluster(pts, &idx, &mut seg);
        self.reclaim(pts, &plane_points, &mut seg);
        Ok(seg)
    }

    /// Which of `idx` lie within the noise band of `plane`, and the RMS of their distance
    /// in units of their band. Most points are far outside or well inside every band, so
    /// the exact band is computed only in between.
    fn inlier_mask(&self, plane: &Plane, pts: &[[f32; 3]], idx: &[u32]) -> (Vec<bool>, f64) {
        let (narrowest, widest) = self.band_limits();
        let (mut sum, mut n, mut seen) = (0f64, 0usize, 0usize);
        let mask = idx
            .iter()
            .map(|&i| {
                let p = &pts[i as usize];
                let d = plane.distance(p).abs();
                if d > widest {
                    return false;
                }
                // The spread needs only a sample; the exact band only near its edge.
                seen += 1;
                let sampled = seen % 8 == 0;
                if (d <= narrowest || d <= self.band_floor(p[2])) && !sampled {
                    return true;
                }
                let band = self.band(p, &plane.normal);
                let inside = d <= band;
                if inside && sampled {
                    sum += f64::from(d / band).powi(2);
                    n += 1;
                }
                inside
            })
            .collect();
        (mask, (sum / n.max(1) as f64).sqrt())
    }

    /// A cheap lower bound of `band` for a point at depth `z`, whatever the incidence: the
    /// band's noise term is at least the smaller of the face-on axial σ and the lateral σ.
    #[inline]
    fn band_floor(&self, z: f32) -> f32 {
        let z = z.max(0.3);
        let axial = self.noise.axial_scale * (1.5 - 0.5 * z + 0.3 * z * z) * 1e-3;
        let lateral = self.noise.lateral_px * z * self.inv_f;
        self.cfg.plane_sigmas as f32 * axial.min(lateral) + self.cfg.plane_floor_m as f32
    }

    /// The narrowest and widest band any point in range can have.
    fn band_limits(&self) -> (f32, f32) {
        // The axial term shrinks with incidence (its cosine factor), so only the floor is
        // a safe lower bound.
        let near = self.cfg.plane_floor_m as f32;
        let grazing = self.noise.cutoff_rad.sin();
        let far = [0.0, 4.5 * grazing, 4.5 * self.noise.cutoff_rad.cos()];
        let widest = self
            .band(&[0.0, 0.0, 4.5], &[0.0, 0.0, 1.0])
            .max(self.band(&[0.0, 0.0, 4.5], &far.map(|x| x / 4.5)));
        (near, widest.max(0.1))
    }

    /// Whether plane inliers form a surface (a table top or a wall) rather than a slab cut
    /// through round links: a surface's distances are the sensor's noise, about a third of
    /// the band in RMS, while a slab through cylinders fills the band evenly (RMS 0.58);
    /// and it spans at least `min_plane_width_m` in both directions.
    fn is_surface(&self, pts: &[[f32; 3]], inliers: &[u32], spread: f64) -> bool {
        if spread > self.cfg.max_plane_spread {
            return false;
        }
        // The extent needs only a sample.
        let (_, cov, _) = moments(pts, inliers.iter().step_by(8).copied());
        let mut ev: Vec<f64> = SymmetricEigen::new(cov).eigenvalues.iter().copied().collect();
        ev.sort_by(f64::total_cmp);
        (ev[1].max(0.0) * 12.0).sqrt() >= self.cfg.min_plane_width_m
    }

    /// Best plane by RANSAC on an even subsample, with an adaptive iteration count.
    fn ransac(&mut self, pts: &[[f32; 3]], idx: &[u32]) -> Option<Plane> {
        let m = self.cfg.ransac_sample.min(idx.len());
        let sample: Vec<[f32; 3]> = (0..m).map(|k| pts[idx[k * idx.len() / m] as usize]).collect();
        // Hypotheses are scored with the face-on band (cheap); the refit uses the full one.
        let bands: Vec<f32> = sample.iter().map(|p| self.band(p, &[0.0, 0.0, 1.0])).collect();
        let mut best: Option<(usize, Plane)> = None;
        let mut needed = self.cfg.ransac_max_iterations;
        let mut it = 0;
        while it < needed {
            it += 1;
            let a = V3::from(sample[self.rng.int_in(0, m - 1)]);
            let b = V3::from(sample[self.rng.int_in(0, m - 1)]);
            let c = V3::from(sample[self.rng.int_in(0, m - 1)]);
            let n = (b - a).cross(&(c - a));
            let len = n.norm();
            if len < 1e-6 {
                continue;
            }
            let mut n = n / len;
            if n.dot(&a) > 0.0 {
                n = -n; // face the camera at the origin
            }
            let plane = Plane {
                normal: n.into(),
                offset: n.dot(&a),
                inliers: 0,
            };
            let count = sample
                .iter()
                .zip(&bands)
                .filter(|(p, band)| plane.distance(p).abs() <= **band)
                .count();
            if best.as_ref().is_none_or(|(c, _)| count > *c) {
                best = Some((count, plane));
                // Iterations for the wanted confidence at the best inlier ratio so far.
                let w = (count as f64 / m as f64).clamp(1e-6, 1.0 - 1e-9);
                let k = (1.0 - self.cfg.ransac_confidence).ln() / (1.0 - w * w * w).ln();
                needed = (k.ceil() as usize).clamp(1, self.cfg.ransac_max_iterations);
            }
        }
        // Least-squares refit on the sample's inliers: a full pass over the cloud would
        // cost as much as all the hypotheses together.
        best.map(|(_, plane)| {
            let inliers: Vec<[f32; 3]> = sample
                .iter()
                .zip(&bands)
                .filter(|(p, band)| plane.distance(p).abs() <= **band)
                .map(|(p, _)| *p)
                .collect();
            let idx: Vec<u32> = (0..inliers.len() as u32).collect();
            fit_plane(&inliers, idx.into_iter()).unwrap_or(plane)
        })
    }

    /// Gives back to each arm the plane inliers that touch it: where a base stands on the
    /// table its lowest centimetres fall inside the table's noise band.
    fn reclaim(&self, pts: &[[f32; 3]], plane_points: &[u32], seg: &mut Segmentation) {
        let v = self.cfg.voxel_m as f32;
        let key = |p: &[f32; 3]| {
            [
                (p[0] / v).floor() as i32,
                (p[1] / v).floor() as i32,
                (p[2] / v).floor() as i32,
            ]
        };
        for arm in &mut seg.arms {
            // The arm's voxels, dilated by one: a lookup per plane point instead of a search.
            let mut near: HashSet<[i32; 3]> =
                HashSet::with_capacity_and_hasher(arm.indices.len() * 4, Default::default());
            let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
            for &i in &arm.indices {
                let p = &pts[i as usize];
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k] - v);
                    hi[k] = hi[k].max(p[k] + v);
                }
                near.extend(voxel_and_neighbours(key(p)));
            }
            let inside = |p: &[f32; 3]| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]);
            arm.indices.extend(
                plane_points
                    .iter()
                    .copied()
                    .filter(|&i| inside(&pts[i as usize]) && near.contains(&key(&pts[i as usize]))),
            );
        }
    }

    /// Euclidean clustering on voxel centroids with a kd-tree.
    fn cluster(&self, pts: &[[f32; 3]], idx: &[u32], seg: &mut Segmentation) {
        let v = self.cfg.voxel_m as f32;
        let mut voxel_of: HashMap<[i32; 3], u32> = HashMap::with_capacity_and_hasher(idx.len() / 4, Default::default());
        let mut sums: Vec<[f32; 4]> = Vec::new();
        let mut point_voxel = Vec::with_capacity(idx.len());
        for &i in idx {
            let p = pts[i as usize];
            let key = [
                (p[0] / v).floor() as i32,
                (p[1] / v).floor() as i32,
                (p[2] / v).floor() as i32,
            ];
            let id = *voxel_of.entry(key).or_insert_with(|| {
                sums.push([0.0; 4]);
                (sums.len() - 1) as u32
            });
            let s = &mut sums[id as usize];
            s[0] += p[0];
            s[1] += p[1];
            s[2] += p[2];
            s[3] += 1.0;
            point_voxel.push(id);
        }
        let centroids: Vec<[f32; 3]> = sums.iter().map(|s| [s[0] / s[3], s[1] / s[3], s[2] / s[3]]).collect();
        if centroids.is_empty() {
            return;
        }
        let Some((label, clusters)) = crate::spatial::euclidean_labels(&centroids, self.cfg.cluster_tolerance_m) else {
            return;
        };
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); clusters];
        for (&i, &vox) in idx.iter().zip(&point_voxel) {
            members[label[vox as usize] as usize].push(i);
        }
        members.sort_by_key(|m| std::cmp::Reverse(m.len()));
        let mut small = Vec::new();
        for indices in members {
            if indices.len() < self.cfg.min_cluster_points {
                small.push(indices);
                continue;
            }
            let (centroid, [extent_m, second]) = shape(pts, &indices);
            let c = Cluster {
                indices,
                centroid,
                extent_m,
            };
            let (e, e2) = (f64::from(extent_m), f64::from(second));
            let elongated = e >= self.cfg.short_arm_extent_m && e >= self.cfg.min_elongation * e2;
            if e >= self.cfg.min_arm_extent_m || elongated {
                seg.arms.push(c);
            } else {
                seg.clutter.push(c);
            }
        }
        self.attach_pieces(pts, small, seg);
    }

    /// Small pieces next to an arm are parts of it cut off by occlusion (a link seen
    /// through a gap in another): they join that arm; the rest are dropped as blobs.
    fn attach_pieces(&self, pts: &[[f32; 3]], pieces: Vec<Vec<u32>>, seg: &mut Segmentation) {
        let cell = self.cfg.attach_m as f32;
        let key = |p: &[f32; 3]| {
            [
                (p[0] / cell).floor() as i32,
                (p[1] / cell).floor() as i32,
                (p[2] / cell).floor() as i32,
            ]
        };
        let mut cells: HashMap<[i32; 3], usize> = HashMap::default();
        for (a, arm) in seg.arms.iter().enumerate() {
            for &i in &arm.indices {
                cells.entry(key(&pts[i as usize])).or_insert(a);
            }
        }
        let mut owner: HashMap<[i32; 3], usize> = HashMap::default();
        for (c, a) in cells {
            for n in voxel_and_neighbours(c) {
                // Lowest arm index wins, whatever order the cells come in.
                let e = owner.entry(n).or_insert(a);
                *e = (*e).min(a);
            }
        }
        for piece in pieces {
            match piece.iter().find_map(|&i| owner.get(&key(&pts[i as usize])).copied()) {
                Some(a) => seg.arms[a].indices.extend(piece),
                None => seg.dropped += piece.len(),
            }
        }
    }
}

/// Least-squares plane through points (smallest principal axis), oriented to the camera.
fn fit_plane(pts: &[[f32; 3]], idx: impl Iterator<Item = u32>) -> Option<Plane> {
    let (mean, cov, n) = moments(pts, idx);
    if n < 3 {
        return None;
    }
    let eig = SymmetricEigen::new(cov);
    let k = eig.eigenvalues.imin();
    let mut normal: Vector3<f64> = eig.eigenvectors.column(k).into();
    if normal.dot(&mean) > 0.0 {
        normal = -normal;
    }
    let normal = normal.cast::<f32>();
    Some(Plane {
        normal: normal.into(),
        offset: normal.dot(&mean.cast::<f32>()),
        inliers: n,
    })
}

fn moments(pts: &[[f32; 3]], idx: impl Iterator<Item = u32>) -> (Vector3<f64>, Matrix3<f64>, usize) {
    let (mut s, mut ss, mut n) = (Vector3::<f64>::zeros(), Matrix3::<f64>::zeros(), 0usize);
    for i in idx {
        let p = Vector3::from(pts[i as usize]).cast::<f64>();
        s += p;
        ss += p * p.transpose();
        n += 1;
    }
    if n == 0 {
        return (s, ss, 0);
    }
    let mean = s / n as f64;
    (mean, ss / n as f64 - mean * mean.transpose(), n)
}

/// Centroid of a cluster and its extents along its first two principal axes.
fn shape(pts: &[[f32; 3]], idx: &[u32]) -> ([f32; 3], [f32; 2]) {
    let (mean, cov, _) = moments(pts, idx.iter().copied());
    let eig = SymmetricEigen::new(cov);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut extents = [0f32; 2];
    for (e, &k) in extents.iter_mut().zip(&order) {
        let axis: Vector3<f64> = eig.eigenvectors.column(k).into();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &i in idx {
            let t = (Vector3::from(pts[i as usize]).cast::<f64>() - mean).dot(&axis);
            lo = lo.min(t);
            hi = hi.max(t);
        }
        *e = (hi - lo) as f32;
    }
    (mean.cast::<f32>().into(), extents)
}

/// Voxel `c` and its 26 neighbours. Keys saturate at the i32 range's ends: a point far
/// enough out (from a file, not the camera) would otherwise overflow them.
fn voxel_and_neighbours(c: [i32; 3]) -> impl Iterator<Item = [i32; 3]> {
    (-1..=1).flat_map(move |dx| {
        (-1..=1).flat_map(move |dy| {
            (-1..=1).map(move |dz| {
                [
                    c[0].saturating_add(dx),
                    c[1].saturating_add(dy),
                    c[2].saturating_add(dz),
                ]
            })
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::MotionKind;
    use crate::corpus::generate::sequence_seed;
    use crate::sim::{Renderer, SequenceSetup, SequenceSim};

    #[test]
    fn planes_and_clutter_are_removed_and_the_largest_candidate_is_the_arm() {
        let cfg = crate::bench::full_scene_config();
        let mut r = Renderer::new(DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity()).intrinsics);
        let (mut other, mut other_out) = (0usize, 0usize);
        for s in 0..6 {
            let setup = SequenceSetup::draw(&cfg, sequence_seed(77, s), None, MotionKind::Paper).unwrap();
            let mut seg = Segmenter::new(cfg.segmentation.clone(), &setup.camera);
            let mut sim = SequenceSim::new(&cfg, setup, s);
            let f = sim.step(&mut r);
            let out = seg.segment(f.frame.cloud).unwrap();
            let flat = f
                .frame
                .valid
                .iter()
                .filter(|&&i| f.frame.cloud.sources[i as usize].0 <= 2)
                .count();
            assert!(
                flat < 5000 || !out.planes.is_empty(),
                "scene {s}: {flat} table/wall points, no plane found"
            );
            let arm = out.arms.first().expect("an arm candidate");
            let on_arm = arm
                .indices
                .iter()
                .filter(|&&i| f.frame.cloud.sources[i as usize].is_arm())
                .count();
            assert!(
                on_arm * 100 >= arm.indices.len() * 95,
                "scene {s}: largest candidate is not the arm: {:?}",
                arm.indices
                    .iter()
                    .fold(std::collections::BTreeMap::<u16, usize>::new(), |mut m, &i| {
                        *m.entry(f.frame.cloud.sources[i as usize].0).or_default() += 1;
                        m
                    })
            );
            let mut in_arm = vec![false; f.frame.cloud.points.len()];
            for c in &out.arms {
                for &i in &c.indices {
                    in_arm[i as usize] = true;
                }
            }
            for &i in f.frame.valid {
                if !f.frame.cloud.sources[i as usize].is_arm() {
                    other += 1;
                    other_out += usize::from(!in_arm[i as usize]);
                }
            }
        }
        assert!(
            other_out as f64 >= 0.99 * other as f64,
            "clutter rejection {}",
            other_out as f64 / other as f64
        );
    }

    #[test]
    fn empty_and_all_nan_clouds_are_errors() {
        let cfg = crate::config::Config::default();
        let cam = DepthCamera::from_config(&cfg.camera, nalgebra::Isometry3::identity());
        let mut seg = Segmenter::new(cfg.segmentation.clone(), &cam);
        let e = seg.segment(&PointCloud::default()).unwrap_err().to_string();
        assert!(e.contains("empty"), "{e}");
        let e = seg.segment(&PointCloud::organized(4, 3)).unwrap_err().to_string();
        assert!(e.contains("none of the cloud's 12 points is finite"), "{e}");
    }
}
