//! The synthetic tabletop world: a table with a tablecloth, simple rigid bodies with colours and
//! textures, and the conventions every other module shares.
//!
//! World frame: metres, z up, the table surface is the plane z = 0, the robot base sits at the origin
//! with x pointing away from it across the table. Bodies rest on the table unless attached to a
//! gripper or hand.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use trihands_geometry::Pose;

/// An sRGB colour.
pub type Rgb8 = [u8; 3];

/// A procedural surface pattern, evaluated in the body's (or the table's) own frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Texture {
    /// One colour.
    Solid,
    /// Stripes along the local x axis with this period (m), alternating with `other`.
    Stripes {
        /// Period (m).
        period_m: f64,
        /// Second colour.
        other: Rgb8,
    },
    /// A checkerboard in local x–y with this tile size (m), alternating with `other`.
    Checker {
        /// Tile size (m).
        tile_m: f64,
        /// Second colour.
        other: Rgb8,
    },
}

/// Colour and pattern of a surface.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    /// Base colour.
    pub colour: Rgb8,
    /// Pattern.
    pub texture: Texture,
}

impl Material {
    /// A plain material.
    pub fn solid(colour: Rgb8) -> Self {
        Self { colour, texture: Texture::Solid }
    }
}

/// A body's geometry in its own frame (centred at the origin).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Shape {
    /// An axis-aligned box with these half extents (m).
    Cuboid {
        /// Half extents along x, y, z (m).
        half_extents: [f64; 3],
    },
    /// A cylinder along the local z axis.
    Cylinder {
        /// Radius (m).
        radius: f64,
        /// Half height (m).
        half_height: f64,
    },
    /// A sphere.
    Sphere {
        /// Radius (m).
        radius: f64,
    },
    /// A capsule: the segment from `a` to `b` (local frame) swept by a sphere.
    Capsule {
        /// Segment start (m).
        a: [f64; 3],
        /// Segment end (m).
        b: [f64; 3],
        /// Radius (m).
        radius: f64,
    },
}

impl Shape {
    /// Half of the body's height along its local z axis (how far its centre sits above the table when
    /// resting upright).
    pub fn half_height(&self) -> f64 {
        match *self {
            Shape::Cuboid { half_extents } => half_extents[2],
            Shape::Cylinder { half_height, .. } => half_height,
            Shape::Sphere { radius } => radius,
            Shape::Capsule { a, b, radius } => a[2].abs().max(b[2].abs()) + radius,
        }
    }
}

/// A rigid body placed in the world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Body {
    /// Name (unique within a scene).
    pub name: String,
    /// Geometry.
    pub shape: Shape,
    /// Placement.
    #[serde(with = "pose_serde")]
    pub world_from_body: Pose,
    /// Surface.
    pub material: Material,
}

impl Body {
    /// The body's centre in the world.
    pub fn centre(&self) -> Point3<f64> {
        Point3::from(self.world_from_body.translation.vector)
    }
}

/// The table: the plane z = 0 inside `half_extent_m` of the origin, covered by a tablecloth; outside
/// it (and below it) the floor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Table {
    /// Half size of the table top along x and y (m), centred at `centre_xy_m`.
    pub half_extent_m: [f64; 2],
    /// Table-top centre in the world x–y plane (m).
    pub centre_xy_m: [f64; 2],
    /// The tablecloth.
    pub cloth: Material,
    /// Floor colour (seen past the table's edge), 0.75 m below the table top.
    pub floor: Rgb8,
}

/// A whole scene: table, bodies, the light, and the colour of rays that hit nothing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    /// The table.
    pub table: Table,
    /// Rigid bodies (task objects, and transient ones such as the gripper or the hand's bones).
    pub bodies: Vec<Body>,
    /// Direction *towards* the light (world frame; need not be unit).
    pub light_towards: [f64; 3],
    /// Colour of rays that hit nothing.
    pub sky: Rgb8,
}

impl Scene {
    /// The body called `name`.
    pub fn body(&self, name: &str) -> Option<&Body> {
        self.bodies.iter().find(|b| b.name == name)
    }

    /// The body called `name`, mutably.
    pub fn body_mut(&mut self, name: &str) -> Option<&mut Body> {
        self.bodies.iter_mut().find(|b| b.name == name)
    }

    /// The unit light direction.
    pub fn light(&self) -> Vector3<f64> {
        Vector3::from(self.light_towards).try_normalize(1e-12).unwrap_or_else(Vector3::z)
    }
}

/// Serde for [`Pose`] as `[tx, ty, tz, qw, qx, qy, qz]`.
pub mod pose_serde {
    use nalgebra::{Quaternion, Translation3, UnitQuaternion};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};
    use trihands_geometry::Pose;

    /// Serialises a pose.
    pub fn serialize<S: Serializer>(p: &Pose, s: S) -> Result<S::Ok, S::Error> {
        to_array(p).serialize(s)
    }

    /// Deserialises a pose (the quaternion is renormalised; a zero quaternion is an error).
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Pose, D::Error> {
        let a = <[f64; 7]>::deserialize(d)?;
        from_array(&a).ok_or_else(|| serde::de::Error::custom("pose quaternion is zero or not finite"))
    }

    /// `[tx, ty, tz, qw, qx, qy, qz]`.
    pub fn to_array(p: &Pose) -> [f64; 7] {
        let t = p.translation.vector;
        let q = p.rotation.quaternion();
        [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
    }

    /// The inverse of [`to_array`].
    pub fn from_array(a: &[f64; 7]) -> Option<Pose> {
        if !a.iter().all(|v| v.is_finite()) {
            return None;
        }
        let q = Quaternion::new(a[3], a[4], a[5], a[6]);
        if q.norm() < 1e-12 {
            return None;
        }
        Some(Pose::from_parts(Translation3::new(a[0], a[1], a[2]), UnitQuaternion::from_quaternion(q)))
    }
}
