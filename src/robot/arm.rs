//! One UR3 arm loaded from its URDF with urdf-rs and posed with k.

use std::path::Path;
use std::sync::Mutex;

use nalgebra::{Isometry3, Point3, Unit, UnitQuaternion, Vector3};

use super::{Joints, RobotError};

/// Names of the six revolute joints, base to wrist (the UR ROS description's names).
pub(crate) const JOINT_NAMES: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];

/// The flange link (DH frame 6).
pub(crate) const FLANGE_LINK: &str = "tool0";
pub(crate) const BASE_LINK: &str = "base_link";

/// A drawable primitive of a link [m].
#[derive(Debug, Clone, PartialEq)]
pub enum VisualShape {
    /// Along the local z axis, centred on the origin (URDF convention).
    Cylinder {
        radius: f64,
        length: f64,
    },
    Box {
        size: [f64; 3],
    },
    Sphere {
        radius: f64,
    },
    /// Along the local z axis, centred on the origin.
    Capsule {
        radius: f64,
        length: f64,
    },
    Mesh {
        filename: String,
    },
}

/// One visual element of a link: its shape, its pose in the link frame and its colour.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkVisual {
    pub link: String,
    pub origin: Isometry3<f64>,
    pub shape: VisualShape,
    pub rgba: [f32; 4],
}

/// The URDF's path from `base_link` to the flange as a flat list of steps: what k computes
/// for the flange and the joint origins, without its locking and name lookups (the planner's
/// IK calls forward kinematics thousands of times per plan).
/// A joint's fixed origin in its parent link, and for an arm joint its index into the joint
/// vector and its rotation axis (`None` for a fixed joint).
type ChainStep = (Isometry3<f64>, Option<(usize, Unit<Vector3<f64>>)>);

#[derive(Debug, Clone)]
struct SerialChain {
    /// Each joint on the path, base first: its fixed origin in the parent link and, for the six
    /// arm joints, the index into the joint vector and the rotation axis (fixed joints: `None`).
    steps: Vec<ChainStep>,
}

impl SerialChain {
    /// The path from `base_link` to `tool0` if it holds the six arm joints in order and
    /// otherwise only fixed joints; `None` for any other structure (k then does the work).
    fn from_urdf(robot: &urdf_rs::Robot) -> Option<SerialChain> {
        let mut path = Vec::new();
        let mut link = FLANGE_LINK.to_string();
        while link != BASE_LINK {
            let j = robot.joints.iter().find(|j| j.child.link == link)?;
            path.push(j);
            link = j.parent.link.clone();
            if path.len() > robot.joints.len() {
                return None;
            }
        }
        path.reverse();
        let mut steps = Vec::new();
        let mut next = 0;
        for j in path {
            let origin = k::urdf::isometry_from(&j.origin);
            let axis = match j.joint_type {
                urdf_rs::JointType::Fixed => None,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous
                    if next < 6 && j.name == JOINT_NAMES[next] =>
                {
                    next += 1;
                    Some((next - 1, Unit::try_new(Vector3::from(j.axis.xyz.0), 1e-12)?))
                }
                _ => return None,
            };
            steps.push((origin, axis));
        }
        (next == 6).then_some(SerialChain { steps })
    }

    /// The six joint frames and the flange, in the base frame.
    fn frames(&self, q: &Joints) -> ([Isometry3<f64>; 6], Isometry3<f64>) {
        let mut t = Isometry3::identity();
        let mut joints = [Isometry3::identity(); 6];
        for (origin, axis) in &self.steps {
            t *= origin;
            if let Some((i, a)) = axis {
                t *= UnitQuaternion::from_axis_angle(a, q[*i]);
                joints[*i] = t;
            }
        }
        (joints, t)
    }
}

/// A UR3 arm: the parsed URDF, its k chain, joint limits and visuals.
pub struct ArmModel {
    robot: urdf_rs::Robot,
    chain: Mutex<k::Chain<f64>>,
    serial: Option<SerialChain>,
    limits: [(f64, f64); 6],
    visuals: Vec<LinkVisual>,
    links: Vec<String>,
    /// The URDF's flange pose equals the UR3 DH table's (see [`ArmModel::matches_dh`]).
    dh_exact: bool,
}

/// Agreement with the DH table below which [`ArmModel::matches_dh`] holds (the UR3 URDF
/// agrees to about 1e-15).
pub(crate) const DH_EXACT: f64 = 1e-12;

impl std::fmt::Debug for ArmModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmModel")
            .field("limits", &self.limits)
            .field("links", &self.links)
            .finish()
    }
}

impl Clone for ArmModel {
    fn clone(&self) -> Self {
        // Cloning a k chain shares its nodes; build an independent one from the URDF instead.
        ArmModel {
            chain: Mutex::new(k::Chain::from(&self.robot)),
            robot: self.robot.clone(),
            serial: self.serial.clone(),
            limits: self.limits,
            visuals: self.visuals.clone(),
            links: self.links.clone(),
            dh_exact: self.dh_exact,
        }
    }
}

impl ArmModel {
    /// Loads a UR arm from a URDF file.
    pub fn load(path: &Path) -> Result<ArmModel, RobotError> {
        let robot = urdf_rs::read_file(path).map_err(|e| RobotError::File {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        ArmModel::from_urdf(&robot, path)
    }

    /// Builds the model from a parsed URDF; `path` is used in error messages.
    pub fn from_urdf(robot: &urdf_rs::Robot, path: &Path) -> Result<ArmModel, RobotError> {
        let field_err = |field: &str, message: String| RobotError::Field {
            path: path.to_path_buf(),
            field: field.to_string(),
            message,
        };
        let mut limits = [(0.0, 0.0); 6];
        for (i, name) in JOINT_NAMES.iter().enumerate() {
            let j = robot
                .joints
                .iter()
                .find(|j| j.name == *name)
                .ok_or_else(|| field_err(&format!("joint {name}"), "missing".into()))?;
            if !matches!(
                j.joint_type,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous
            ) {
                return Err(field_err(
                    &format!("joint {name}"),
                    "must be revolute".into(),
                ));
            }
            let (lo, hi) = (j.limit.lower, j.limit.upper);
            if !(lo < hi) {
                return Err(field_err(
                    &format!("joint {name}.limit"),
                    format!("lower {lo} is not below upper {hi}"),
                ));
            }
            limits[i] = (lo, hi);
        }
        for link in [BASE_LINK, FLANGE_LINK] {
            if !robot.links.iter().any(|l| l.name == link) {
                return Err(field_err(&format!("link {link}"), "missing".into()));
            }
        }
        let mut visuals = Vec::new();
        for link in &robot.links {
            for v in &link.visual {
                let shape = match &v.geometry {
                    urdf_rs::Geometry::Box { size } => VisualShape::Box { size: size.0 },
                    urdf_rs::Geometry::Cylinder { radius, length } => VisualShape::Cylinder {
                        radius: *radius,
                        length: *length,
                    },
                    urdf_rs::Geometry::Capsule { radius, length } => VisualShape::Capsule {
                        radius: *radius,
                        length: *length,
                    },
                    urdf_rs::Geometry::Sphere { radius } => VisualShape::Sphere { radius: *radius },
                    urdf_rs::Geometry::Mesh { filename, .. } => VisualShape::Mesh {
                        filename: filename.clone(),
                    },
                };
                let rgba = material_rgba(robot, v.material.as_ref());
                visuals.push(LinkVisual {
                    link: link.name.clone(),
                    origin: k::urdf::isometry_from(&v.origin),
                    shape,
                    rgba,
                });
            }
        }
        let chain = k::Chain::<f64>::from(robot);
        for name in JOINT_NAMES {
            if chain.find(name).is_none() {
                return Err(field_err(
                    &format!("joint {name}"),
                    "not reachable from the root".into(),
                ));
            }
        }
        if chain.find_link(FLANGE_LINK).is_none() {
            return Err(field_err(
                &format!("link {FLANGE_LINK}"),
                "not connected to the chain".into(),
            ));
        }
        let links = robot.links.iter().map(|l| l.name.clone()).collect();
        let serial = SerialChain::from_urdf(robot);
        let mut arm = ArmModel {
            robot: robot.clone(),
            chain: Mutex::new(chain),
            serial,
            limits,
            visuals,
            links,
            dh_exact: false,
        };
        arm.dh_exact = arm.deviation_from_dh() < DH_EXACT;
        Ok(arm)
    }

    /// Whether this arm's forward kinematics equal the UR3 DH table's (to [`DH_EXACT`], over a
    /// fixed spread of joint configurations): then the closed-form IK is exact for it, and a
    /// pose it finds no branch for is out of reach, with no need for a numerical search.
    pub fn matches_dh(&self) -> bool {
        self.dh_exact
    }

    /// Largest flange difference (position [m] or rotation-matrix entry) between the URDF and
    /// the DH table over 64 joint configurations spread over `[-pi, pi)^6`.
    pub fn deviation_from_dh(&self) -> f64 {
        (0..64)
            .map(|r| {
                let q: Joints = std::array::from_fn(|i| {
                    let u = ((r as f64 + 0.5) * (0.618_033_988_75 + 0.137 * i as f64)).fract();
                    -std::f64::consts::PI + 2.0 * std::f64::consts::PI * u
                });
                let urdf = self.fk_flange(&q).to_homogeneous();
                let dh = super::dh::fk_matrix(&super::dh::UR3, &q);
                (urdf - dh).abs().max()
            })
            .fold(0.0, f64::max)
    }

    /// Joint limits `(lower, upper)` [rad].
    pub fn limits(&self) -> &[(f64, f64); 6] {
        &self.limits
    }

    /// An error naming the first joint outside its limits.
    pub fn check_limits(&self, q: &Joints) -> Result<(), RobotError> {
        for (i, (v, (lo, hi))) in q.iter().zip(self.limits.iter()).enumerate() {
            if !(v >= lo && v <= hi) {
                return Err(RobotError::OutOfLimit {
                    joint: JOINT_NAMES[i].into(),
                    value: *v,
                    min: *lo,
                    max: *hi,
                });
            }
        }
        Ok(())
    }

    pub fn within_limits(&self, q: &Joints) -> bool {
        self.check_limits(q).is_ok()
    }

    /// Names of every link of the URDF.
    pub fn link_names(&self) -> &[String] {
        &self.links
    }

    pub fn visuals(&self) -> &[LinkVisual] {
        &self.visuals
    }

    /// Poses of the named links in `base_link` (the DH base frame) for joints `q`.
    fn with_chain<R>(&self, q: &Joints, f: impl FnOnce(&k::Chain<f64>) -> R) -> R {
        let chain = self.chain.lock().unwrap_or_else(|e| e.into_inner());
        for (name, v) in JOINT_NAMES.iter().zip(q) {
            if let Some(node) = chain.find(name) {
                node.set_joint_position_unchecked(*v);
            }
        }
        chain.update_transforms();
        f(&chain)
    }

    /// Flange (`tool0`) pose in the DH base frame.
    pub fn fk_flange(&self, q: &Joints) -> Isometry3<f64> {
        if let Some(s) = &self.serial {
            return s.frames(q).1;
        }
        self.fk_flange_k(q)
    }

    /// [`ArmModel::fk_flange`] computed by k (the reference the serial chain is tested against).
    pub fn fk_flange_k(&self, q: &Joints) -> Isometry3<f64> {
        self.with_chain(q, |c| {
            c.find_link(FLANGE_LINK)
                .and_then(|n| n.world_transform())
                .unwrap_or_else(Isometry3::identity)
        })
    }

    /// Every link's pose in the DH base frame, in URDF order.
    pub(crate) fn link_poses(&self, q: &Joints) -> Vec<(String, Isometry3<f64>)> {
        self.with_chain(q, |c| {
            self.links
                .iter()
                .map(|name| {
                    let pose = if name == BASE_LINK {
                        Isometry3::identity()
                    } else {
                        c.find_link(name)
                            .and_then(|n| n.world_transform())
                            .unwrap_or_else(Isometry3::identity)
                    };
                    (name.clone(), pose)
                })
                .collect()
        })
    }

    /// Origins of the joint frames (shoulder ... wrist 3) and the flange in the DH base frame:
    /// the skeleton used for collision checks.
    pub fn skeleton(&self, q: &Joints) -> Vec<Point3<f64>> {
        if let Some(s) = &self.serial {
            let (joints, flange) = s.frames(q);
            return joints
                .iter()
                .chain([&flange])
                .map(|t| t.translation.vector.into())
                .collect();
        }
        self.skeleton_k(q)
    }

    /// [`ArmModel::skeleton`] computed by k.
    pub fn skeleton_k(&self, q: &Joints) -> Vec<Point3<f64>> {
        self.with_chain(q, |c| {
            let mut pts: Vec<Point3<f64>> = JOINT_NAMES
                .iter()
                .filter_map(|n| c.find(n).and_then(|n| n.world_transform()))
                .map(|t| t.translation.vector.into())
                .collect();
            if let Some(t) = c.find_link(FLANGE_LINK).and_then(|n| n.world_transform()) {
                pts.push(t.translation.vector.into());
            }
            pts
        })
    }
}

impl ArmModel {
    /// The flange pose and the geometric Jacobian of the flange (rows: linear velocity, then
    /// angular velocity, both in the base frame; columns: joints), or `None` when the URDF's
    /// chain is not a plain serial one.
    pub fn fk_jacobian(&self, q: &Joints) -> Option<(Isometry3<f64>, nalgebra::Matrix6<f64>)> {
        let s = self.serial.as_ref()?;
        let (joints, flange) = s.frames(q);
        let mut j = nalgebra::Matrix6::zeros();
        let pe = flange.translation.vector;
        for (idx, a) in s.steps.iter().filter_map(|(_, axis)| *axis) {
            let t = &joints[idx];
            let z = t.rotation * a.into_inner();
            let v = z.cross(&(pe - t.translation.vector));
            for r in 0..3 {
                j[(r, idx)] = v[r];
                j[(r + 3, idx)] = z[r];
            }
        }
        Some((flange, j))
    }
}

fn material_rgba(robot: &urdf_rs::Robot, m: Option<&urdf_rs::Material>) -> [f32; 4] {
    let default = [0.7, 0.7, 0.7, 1.0];
    let Some(m) = m else { return default };
    let color = m.color.clone().or_else(|| {
        robot
            .materials
            .iter()
            .find(|g| g.name == m.name)
            .and_then(|g| g.color.clone())
    });
    color.map(|c| c.rgba.0.map(|v| v as f32)).unwrap_or(default)
}
