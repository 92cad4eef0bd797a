//! One UR3 arm loaded from its URDF with urdf-rs and posed with k.

use std::path::Path;
use std::sync::Mutex;

use nalgebra::Isometry3;

use super::{Joints, RobotError};

/// Names of the six revolute joints, base to wrist (the UR ROS description's names).
pub const JOINT_NAMES: [&str; 6] = [
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
];

/// The flange link (DH frame 6).
pub const FLANGE_LINK: &str = "tool0";
pub const BASE_LINK: &str = "base_link";

/// A drawable primitive of a link [m].
#[derive(Debug, Clone, PartialEq)]
pub enum VisualShape {
    /// Along the local z axis, centred on the origin (URDF convention).
    Cylinder { radius: f64, length: f64 },
    Box { size: [f64; 3] },
    Sphere { radius: f64 },
    /// Along the local z axis, centred on the origin.
    Capsule { radius: f64, length: f64 },
    Mesh { filename: String },
}

/// One visual element of a link: its shape, its pose in the link frame and its colour.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkVisual {
    pub link: String,
    pub origin: Isometry3<f64>,
    pub shape: VisualShape,
    pub rgba: [f32; 4],
}

/// A UR3 arm: the parsed URDF, its k chain, joint limits and visuals.
pub struct ArmModel {
    robot: urdf_rs::Robot,
    chain: Mutex<k::Chain<f64>>,
    limits: [(f64, f64); 6],
    visuals: Vec<LinkVisual>,
    links: Vec<String>,
}

impl std::fmt::Debug for ArmModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmModel").field("limits", &self.limits).field("links", &self.links).finish()
    }
}

impl Clone for ArmModel {
    fn clone(&self) -> Self {
        // Cloning a k chain shares its nodes; build an independent one from the URDF instead.
        ArmModel {
            chain: Mutex::new(k::Chain::from(&self.robot)),
            robot: self.robot.clone(),
            limits: self.limits,
            visuals: self.visuals.clone(),
            links: self.links.clone(),
        }
    }
}

impl ArmModel {
    /// Loads a UR arm from a URDF file.
    pub fn load(path: &Path) -> Result<ArmModel, RobotError> {
        let robot = urdf_rs::read_file(path)
            .map_err(|e| RobotError::File { path: path.to_path_buf(), message: e.to_string() })?;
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
            if !matches!(j.joint_type, urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous) {
                return Err(field_err(&format!("joint {name}"), "must be revolute".into()));
            }
            let (lo, hi) = (j.limit.lower, j.limit.upper);
            if !(lo < hi) {
                return Err(field_err(&format!("joint {name}.limit"), format!("lower {lo} is not below upper {hi}")));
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
                    urdf_rs::Geometry::Cylinder { radius, length } => {
                        VisualShape::Cylinder { radius: *radius, length: *length }
                    }
                    urdf_rs::Geometry::Capsule { radius, length } => {
                        VisualShape::Capsule { radius: *radius, length: *length }
                    }
                    urdf_rs::Geometry::Sphere { radius } => VisualShape::Sphere { radius: *radius },
                    urdf_rs::Geometry::Mesh { filename, .. } => VisualShape::Mesh { filename: filename.clone() },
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
                return Err(field_err(&format!("joint {name}"), "not reachable from the root".into()));
            }
        }
        if chain.find_link(FLANGE_LINK).is_none() {
            return Err(field_err(&format!("link {FLANGE_LINK}"), "not connected to the chain".into()));
        }
        let links = robot.links.iter().map(|l| l.name.clone()).collect();
        Ok(ArmModel { robot: robot.clone(), chain: Mutex::new(chain), limits, visuals, links })
    }

    /// Joint limits `(lower, upper)` [rad].
    pub fn limits(&self) -> &[(f64, f64); 6] {
        &self.limits
    }

    /// An error naming the first joint outside its limits.
    pub fn check_limits(&self, q: &Joints) -> Result<(), RobotError> {
        for (i, (v, (lo, hi))) in q.iter().zip(self.limits.iter()).enumerate() {
            if !(v >= lo && v <= hi) {
                return Err(RobotError::OutOfLimit { joint: JOINT_NAMES[i].into(), value: *v, min: *lo, max: *hi });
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
        self.with_chain(q, |c| {
            c.find_link(FLANGE_LINK).and_then(|n| n.world_transform()).unwrap_or_else(Isometry3::identity)
        })
    }

    /// Every link's pose in the DH base frame, in URDF order.
    pub fn link_poses(&self, q: &Joints) -> Vec<(String, Isometry3<f64>)> {
        self.with_chain(q, |c| {
            self.links
                .iter()
                .map(|name| {
                    let pose = if name == BASE_LINK {
                        Isometry3::identity()
                    } else {
                        c.find_link(name).and_then(|n| n.world_transform()).unwrap_or_else(Isometry3::identity)
                    };
                    (name.clone(), pose)
                })
                .collect()
        })
    }

    /// Origins of the joint frames (shoulder ... wrist 3) and the flange in the DH base frame:
    /// the skeleton used for collision checks.
    pub fn skeleton(&self, q: &Joints) -> Vec<nalgebra::Point3<f64>> {
        self.with_chain(q, |c| {
            let mut pts: Vec<nalgebra::Point3<f64>> = JOINT_NAMES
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

fn material_rgba(robot: &urdf_rs::Robot, m: Option<&urdf_rs::Material>) -> [f32; 4] {
    let default = [0.7, 0.7, 0.7, 1.0];
    let Some(m) = m else { return default };
    let color = m.color.clone().or_else(|| robot.materials.iter().find(|g| g.name == m.name).and_then(|g| g.color.clone()));
    color.map(|c| c.rgba.0.map(|v| v as f32)).unwrap_or(default)
}
