//! Collision shapes of URDF links and of 3D obstacles as parry shapes: primitives in MoveIt's
//! and URDF's conventions, and meshes used as their convex hulls.

use crate::ranges::MAX_COORDINATE;
use parry3d_f64::math::{Pose as Pose3, Rot3, Vector as Vec3};
use parry3d_f64::shape::{Ball, Capsule, ConvexPolyhedron, Cuboid, Cylinder, SharedShape};

/// The most vertices a mesh or a `convex` obstacle may have.
pub const MAX_MESH_VERTICES: usize = 200_000;

/// What a collision shape was made from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ShapeKind {
    /// A box.
    Box,
    /// A cylinder.
    Cylinder,
    /// A capsule.
    Capsule,
    /// A sphere.
    Sphere,
    /// The convex hull of a mesh or of a point set.
    ConvexHull,
}

impl ShapeKind {
    /// The name used in the API.
    pub fn as_str(self) -> &'static str {
        match self {
            ShapeKind::Box => "box",
            ShapeKind::Cylinder => "cylinder",
            ShapeKind::Capsule => "capsule",
            ShapeKind::Sphere => "sphere",
            ShapeKind::ConvexHull => "convex_hull",
        }
    }
}

/// A convex shape rigidly attached to a link.
#[derive(Clone)]
pub struct CollisionShape {
    /// Index of the link it belongs to.
    pub link: usize,
    /// Its pose in the link's frame (the URDF's `<origin>`, with the axis convention of the
    /// primitive folded in).
    pub local: Pose3,
    /// The parry shape.
    pub shape: SharedShape,
    /// What it was made from.
    pub kind: ShapeKind,
    /// Radius of a sphere about the link frame's origin that holds the shape.
    pub bounding_radius: f64,
}

impl std::fmt::Debug for CollisionShape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CollisionShape")
            .field("link", &self.link)
            .field("kind", &self.kind)
            .field("local", &self.local)
            .finish()
    }
}

/// How one mesh of the URDF was used.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshUse {
    /// The filename exactly as the URDF writes it.
    pub filename: String,
    /// The link whose collision element names it.
    pub link: String,
    /// Distinct vertices of the file's faces.
    pub vertices: usize,
    /// Vertices of the convex hull that stands for it.
    pub hull_vertices: usize,
}

/// A primitive's parry shape and the rotation that puts the parry shape's axis on the
/// convention's: parry's cylinder stands along y, URDF's and MoveIt's along z.
pub(crate) fn primitive(kind: Primitive) -> Result<(SharedShape, Pose3, ShapeKind), String> {
    let positive = |what: &str, x: f64| {
        if x.is_finite() && x > 0.0 && x <= MAX_COORDINATE {
            Ok(x)
        } else {
            Err(format!(
                "{what} must be > 0 and at most {MAX_COORDINATE:e}, got {x}"
            ))
        }
    };
    let y_to_z = Pose3::from_rotation(Rot3::from_rotation_x(std::f64::consts::FRAC_PI_2));
    Ok(match kind {
        Primitive::Box(size) => {
            let h = [
                positive("box size x", size[0])?,
                positive("box size y", size[1])?,
                positive("box size z", size[2])?,
            ];
            let shape = SharedShape::new(Cuboid::new(Vec3::new(h[0], h[1], h[2]) * 0.5));
            (shape, Pose3::IDENTITY, ShapeKind::Box)
        }
        Primitive::Cylinder { radius, length } => {
            let (r, l) = (positive("radius", radius)?, positive("length", length)?);
            (
                SharedShape::new(Cylinder::new(0.5 * l, r)),
                y_to_z,
                ShapeKind::Cylinder,
            )
        }
        Primitive::Capsule { radius, length } => {
            let r = positive("radius", radius)?;
            if !(length.is_finite() && (0.0..=MAX_COORDINATE).contains(&length)) {
                return Err(format!("capsule length must be >= 0, got {length}"));
            }
            let capsule = Capsule::new_z(0.5 * length, r);
            (
                SharedShape::new(capsule),
                Pose3::IDENTITY,
                ShapeKind::Capsule,
            )
        }
        Primitive::Sphere(radius) => {
            let r = positive("radius", radius)?;
            (
                SharedShape::new(Ball::new(r)),
                Pose3::IDENTITY,
                ShapeKind::Sphere,
            )
        }
    })
}

/// The primitives of URDF and of MoveIt's `SolidPrimitive`, with full lengths.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Primitive {
    /// Full edge lengths.
    Box([f64; 3]),
    /// Along z; `length` the full height.
    Cylinder { radius: f64, length: f64 },
    /// Along z; `length` the full length of the segment between the caps' centres.
    Capsule { radius: f64, length: f64 },
    /// A sphere of this radius.
    Sphere(f64),
}

/// The convex hull of `points` (at least four points not in one plane).
pub(crate) fn convex_hull(points: &[Vec3]) -> Result<(SharedShape, usize), String> {
    if points.len() < 4 {
        return Err(format!(
            "a convex hull needs at least 4 points, got {}",
            points.len()
        ));
    }
    if points.len() > MAX_MESH_VERTICES {
        return Err(format!(
            "at most {MAX_MESH_VERTICES} points, got {}",
            points.len()
        ));
    }
    if points
        .iter()
        .any(|p| !(p.is_finite() && p.abs().max_element() <= MAX_COORDINATE))
    {
        return Err(format!(
            "point coordinates must be finite and within +-{MAX_COORDINATE:e}"
        ));
    }
    if !spans_a_volume(points) {
        return Err("degenerate: the points have no volume (all in one plane?)".into());
    }
    let hull = ConvexPolyhedron::from_convex_hull(points)
        .ok_or_else(|| "degenerate: the points have no volume (all in one plane?)".to_string())?;
    let vertices = hull.points().len();
    Ok((SharedShape::new(hull), vertices))
}

/// Whether `points` span three dimensions: the farthest point from the first, the farthest
/// from the line through both, and the farthest from the plane through all three must each
/// stand out of the rounding of the points' scale.
fn spans_a_volume(points: &[Vec3]) -> bool {
    let scale = points
        .iter()
        .fold(1e-12f64, |m, p| m.max(p.abs().max_element()));
    let eps = 1e-9 * scale;
    let a = points[0];
    let farthest = |key: &dyn Fn(&Vec3) -> f64| {
        points
            .iter()
            .copied()
            .max_by(|p, q| key(p).total_cmp(&key(q)))
            .unwrap_or(a)
    };
    let b = farthest(&|p| (*p - a).length());
    let axis = b - a;
    if axis.length() <= eps {
        return false;
    }
    let off_line = |p: &Vec3| axis.cross(*p - a).length() / axis.length();
    let c = farthest(&off_line);
    if off_line(&c) <= eps {
        return false;
    }
    let normal = axis.cross(c - a).normalize();
    points.iter().any(|p| normal.dot(*p - a).abs() > eps)
}

/// The vertices of an OBJ or STL file (by its name's extension), scaled per axis.
pub(crate) fn mesh_vertices(
    filename: &str,
    bytes: &[u8],
    scale: [f64; 3],
) -> Result<Vec<Vec3>, String> {
    let lower = filename.to_ascii_lowercase();
    if !(lower.ends_with(".obj") || lower.ends_with(".stl")) {
        return Err("only OBJ and STL meshes are supported".into());
    }
    // The loader would read an OBJ's material library from the disk: refuse every read, so a
    // mesh can only ever be the bytes the client sent.
    let no_files = |_: &std::path::Path| -> std::io::Result<Vec<u8>> {
        Err(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            "material files are not read",
        ))
    };
    let loader = mesh_loader::Loader::default().custom_reader(no_files);
    let scene = loader
        .load_from_slice(bytes, filename)
        .map_err(|e| format!("cannot read the mesh: {e}"))?;
    let points: Vec<Vec3> = scene
        .meshes
        .iter()
        .flat_map(|m| m.vertices.iter())
        .map(|v| {
            Vec3::new(
                f64::from(v[0]) * scale[0],
                f64::from(v[1]) * scale[1],
                f64::from(v[2]) * scale[2],
            )
        })
        .collect();
    if points.is_empty() {
        return Err("the mesh has no vertices".into());
    }
    // the loaders give every face its own corners: count each vertex once
    let mut seen = std::collections::HashSet::new();
    let unique = points
        .into_iter()
        .filter(|p| seen.insert(p.to_array().map(f64::to_bits)))
        .collect();
    Ok(unique)
}

/// The radius of a sphere about the origin of `frame`'s parent that holds `shape` placed at
/// `pose`.
pub(crate) fn bounding_radius(shape: &SharedShape, pose: &Pose3) -> f64 {
    let aabb = shape.compute_aabb(pose);
    let corner = aabb.mins.abs().max(aabb.maxs.abs());
    corner.length()
}
