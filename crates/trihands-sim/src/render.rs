//! A ray-casting renderer through any [`CameraModel`].
//!
//! Every pixel centre (integer coordinates, trihands' convention) is unprojected by the camera model
//! itself, so a fisheye renders with its real distortion and pixels outside its valid field of view
//! stay black. Rays are intersected analytically with the table top (z = 0 inside the table
//! rectangle), the floor ([`FLOOR_Z`]) and every body; the nearest hit wins. Shading is Lambert with
//! the scene light ([`AMBIENT`] + [`DIFFUSE`]·max(0, n·l)); the table and the floor also get a hard
//! shadow test towards the light so that objects look grounded. Rays that hit nothing get the sky.
//!
//! [`first_hit`] and [`depth_map`] share the intersection code, for visibility and occlusion checks.

use image::RgbImage;
use nalgebra::{Point3, Vector2, Vector3};
use rayon::prelude::*;
use trihands_geometry::{CameraModel, Pose};

use crate::scene::{Body, Material, Rgb8, Scene, Shape, Texture};

/// Height of the floor (m): 0.75 m below the table top.
pub const FLOOR_Z: f64 = -0.75;
/// Ambient share of the shading (all a surface in shadow gets).
pub const AMBIENT: f64 = 0.35;
/// Diffuse share of the shading, scaled by max(0, n·l).
pub const DIFFUSE: f64 = 0.65;

/// Hits closer than this along a ray are ignored (self-intersection guard).
const T_MIN: f64 = 1e-9;
/// How far shadow rays start off their surface, along its normal (m).
const SHADOW_OFFSET: f64 = 1e-6;
/// Direction components below this are treated as parallel to a plane or slab.
const PARALLEL: f64 = 1e-15;

/// The nearest surface along a ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance from the ray origin (m).
    pub distance: f64,
    /// The hit point in the world.
    pub point: Point3<f64>,
    /// Unit surface normal in the world, facing the incoming ray (n·dir ≤ 0).
    pub normal: Vector3<f64>,
    /// Index into `scene.bodies`; `None` for the table top or the floor.
    pub body: Option<usize>,
}

/// What a ray hit (internal: the public [`Hit`] folds table and floor together).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Surface {
    Table,
    Floor,
    Body(usize),
}

#[derive(Debug, Clone, Copy)]
struct SurfaceHit {
    t: f64,
    /// World normal facing the ray.
    normal: Vector3<f64>,
    surface: Surface,
    /// The hit point in the body frame (texture coordinates); the world point for table and floor.
    local: Point3<f64>,
}

/// The world ray through a pixel: its origin (the camera centre) and unit direction; `None` where the
/// camera cannot unproject the pixel (outside a fisheye's valid field of view).
pub fn camera_ray(
    camera: &dyn CameraModel,
    world_from_camera: &Pose,
    pixel: &Vector2<f64>,
) -> Option<(Point3<f64>, Vector3<f64>)> {
    let ray = camera.unproject(pixel)?;
    let dir = (world_from_camera.rotation * ray).try_normalize(1e-300)?;
    dir.iter().all(|v| v.is_finite()).then(|| (Point3::from(world_from_camera.translation.vector), dir))
}

/// The nearest surface (table top, floor or body) along the ray from `origin` in direction `dir` (need
/// not be unit; distances are in metres). `None` when nothing is hit, or for a zero or non-finite ray.
pub fn first_hit(scene: &Scene, origin: &Point3<f64>, dir: &Vector3<f64>) -> Option<Hit> {
    if !origin.coords.iter().all(|v| v.is_finite()) {
        return None;
    }
    let d = dir.try_normalize(1e-300).filter(|d| d.iter().all(|v| v.is_finite()))?;
    trace(scene, origin, &d, true).map(|h| Hit {
        distance: h.t,
        point: origin + d * h.t,
        normal: h.normal,
        body: match h.surface {
            Surface::Body(i) => Some(i),
            Surface::Table | Surface::Floor => None,
        },
    })
}

/// Renders `scene` as seen by `camera` placed at `world_from_camera` (camera coordinates → world).
/// Pixels the camera cannot unproject are black.
pub fn render(scene: &Scene, camera: &dyn CameraModel, world_from_camera: &Pose) -> RgbImage {
    render_where(scene, camera, world_from_camera, None)
}

/// [`render`] of only the pixels where `mask` (row-major, one entry per pixel) is true; the others stay
/// black. A mask of the wrong length renders nothing.
pub fn render_masked(scene: &Scene, camera: &dyn CameraModel, world_from_camera: &Pose, mask: &[bool]) -> RgbImage {
    render_where(scene, camera, world_from_camera, Some(mask))
}

fn render_where(scene: &Scene, camera: &dyn CameraModel, world_from_camera: &Pose, mask: Option<&[bool]>) -> RgbImage {
    let size = camera.image_size();
    let mut image = RgbImage::new(size.width, size.height);
    let width = size.width as usize;
    if width == 0 || size.height == 0 || mask.is_some_and(|m| m.len() != width * size.height as usize) {
        return image;
    }
    let light = scene.light();
    image.par_chunks_mut(3 * width).enumerate().for_each(|(y, row)| {
        for (x, pixel) in row.chunks_exact_mut(3).enumerate() {
            if mask.is_some_and(|m| !m[y * width + x]) {
                continue;
            }
            let centre = Vector2::new(x as f64, y as f64);
            if let Some((origin, dir)) = camera_ray(camera, world_from_camera, &centre) {
                pixel.copy_from_slice(&shade(scene, &light, &origin, &dir));
            }
        }
    });
    image
}

/// Distance along each pixel's ray to the first hit (m), row-major `width × height`;
/// `f32::INFINITY` where nothing is hit or the camera cannot unproject the pixel.
pub fn depth_map(scene: &Scene, camera: &dyn CameraModel, world_from_camera: &Pose) -> Vec<f32> {
    let size = camera.image_size();
    let width = size.width as usize;
    let mut depth = vec![f32::INFINITY; width * size.height as usize];
    if width == 0 {
        return depth;
    }
    depth.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
        for (x, value) in row.iter_mut().enumerate() {
            let centre = Vector2::new(x as f64, y as f64);
            if let Some(hit) = camera_ray(camera, world_from_camera, &centre)
                .and_then(|(origin, dir)| trace(scene, &origin, &dir, true))
            {
                *value = hit.t as f32;
            }
        }
    });
    depth
}

/// The colour a ray sees.
fn shade(scene: &Scene, light: &Vector3<f64>, origin: &Point3<f64>, dir: &Vector3<f64>) -> Rgb8 {
    let Some(hit) = trace(scene, origin, dir, true) else { return scene.sky };
    let base = match hit.surface {
        Surface::Table => material_colour(&scene.table.cloth, hit.local.x, hit.local.y),
        Surface::Floor => scene.table.floor,
        Surface::Body(i) => material_colour(&scene.bodies[i].material, hit.local.x, hit.local.y),
    };
    let mut lambert = hit.normal.dot(light).max(0.0);
    if lambert > 0.0 && matches!(hit.surface, Surface::Table | Surface::Floor) {
        let start = origin + dir * hit.t + hit.normal * SHADOW_OFFSET;
        // The floor can be shadowed by the table top; the table top cannot shadow itself.
        if trace(scene, &start, light, hit.surface == Surface::Floor).is_some() {
            lambert = 0.0;
        }
    }
    scale_colour(base, AMBIENT + DIFFUSE * lambert)
}

/// `colour · factor`, rounded and clamped to 0..=255.
fn scale_colour(colour: Rgb8, factor: f64) -> Rgb8 {
    colour.map(|c| (f64::from(c) * factor).round().clamp(0.0, 255.0) as u8)
}

/// A material's colour at local surface coordinates (x, y). Stripes alternate every half period along
/// x (the base colour on [0, period/2)); checker tiles alternate with the parity of ⌊x/tile⌋ + ⌊y/tile⌋
/// (the base colour on even tiles). A non-positive period or tile size renders solid.
fn material_colour(material: &Material, x: f64, y: f64) -> Rgb8 {
    match material.texture {
        Texture::Solid => material.colour,
        Texture::Stripes { period_m, other } if period_m > 0.0 => {
            if (2.0 * x / period_m).floor().rem_euclid(2.0) >= 1.0 { other } else { material.colour }
        }
        Texture::Checker { tile_m, other } if tile_m > 0.0 => {
            // Parity in f64: the i64 sum of two saturated floors could overflow for absurd coordinates.
            if ((x / tile_m).floor() + (y / tile_m).floor()).rem_euclid(2.0) >= 1.0 { other } else { material.colour }
        }
        Texture::Stripes { .. } | Texture::Checker { .. } => material.colour,
    }
}

/// The nearest hit along a ray with unit direction `d`; the table top takes part only if `with_table`.
fn trace(scene: &Scene, o: &Point3<f64>, d: &Vector3<f64>, with_table: bool) -> Option<SurfaceHit> {
    let mut best: Option<SurfaceHit> = None;
    let mut t_max = f64::INFINITY;
    if d.z.abs() > PARALLEL {
        let facing = Vector3::new(0.0, 0.0, -d.z.signum());
        let table = &scene.table;
        let t = -o.z / d.z;
        if with_table && t > T_MIN {
            let p = o + d * t;
            if (p.x - table.centre_xy_m[0]).abs() <= table.half_extent_m[0]
                && (p.y - table.centre_xy_m[1]).abs() <= table.half_extent_m[1]
            {
                best = Some(SurfaceHit { t, normal: facing, surface: Surface::Table, local: p });
                t_max = t;
            }
        }
        let t = (FLOOR_Z - o.z) / d.z;
        if t > T_MIN && t < t_max {
            best = Some(SurfaceHit { t, normal: facing, surface: Surface::Floor, local: o + d * t });
            t_max = t;
        }
    }
    for (i, body) in scene.bodies.iter().enumerate() {
        if let Some((t, normal, local)) = intersect_body(body, o, d, t_max) {
            best = Some(SurfaceHit { t, normal, surface: Surface::Body(i), local });
            t_max = t;
        }
    }
    best
}

/// A body hit closer than `t_max`: distance, world normal facing the ray, and the local hit point.
fn intersect_body(
    body: &Body,
    o: &Point3<f64>,
    d: &Vector3<f64>,
    t_max: f64,
) -> Option<(f64, Vector3<f64>, Point3<f64>)> {
    let pose = &body.world_from_body;
    // Cheap rejection against a bounding sphere around the body origin before the exact test.
    let to_centre = o - Point3::from(pose.translation.vector);
    let bound = bounding_radius(&body.shape);
    let b = to_centre.dot(d);
    let c = to_centre.norm_squared() - bound * bound;
    if c > 0.0 && (b > 0.0 || b * b < c) {
        return None;
    }
    // Rotations preserve length, so distances in the body frame are world distances.
    let ol = pose.inverse_transform_point(o);
    let dl = pose.inverse_transform_vector(d);
    let (t, n_local) = intersect_shape(&body.shape, &ol, &dl, t_max)?;
    let n = pose.transform_vector(&n_local);
    let n = if n.dot(d) > 0.0 { -n } else { n };
    Some((t, n, ol + dl * t))
}

/// Radius of a sphere around the body origin that contains the shape.
fn bounding_radius(shape: &Shape) -> f64 {
    match *shape {
        Shape::Cuboid { half_extents } => Vector3::from(half_extents).norm(),
        Shape::Cylinder { radius, half_height } => radius.hypot(half_height),
        Shape::Sphere { radius } => radius,
        Shape::Capsule { a, b, radius } => Vector3::from(a).norm().max(Vector3::from(b).norm()) + radius,
    }
}

/// The nearest hit in `(T_MIN, t_max)` of a unit ray with a shape in its own frame: distance and the
/// outward unit normal (local frame).
fn intersect_shape(shape: &Shape, o: &Point3<f64>, d: &Vector3<f64>, t_max: f64) -> Option<(f64, Vector3<f64>)> {
    match *shape {
        Shape::Sphere { radius } => intersect_sphere(&o.coords, d, radius, t_max),
        Shape::Cuboid { half_extents } => intersect_cuboid(o, d, &half_extents, t_max),
        Shape::Cylinder { radius, half_height } => intersect_cylinder(o, d, radius, half_height, t_max),
        Shape::Capsule { a, b, radius } => intersect_capsule(o, d, &Vector3::from(a), &Vector3::from(b), radius, t_max),
    }
}

/// The roots of t² + 2bt + c = 0 (a unit ray against a sphere-like quadric), smaller first.
fn unit_quadratic_roots(b: f64, c: f64) -> Option<(f64, f64)> {
    let disc = b * b - c;
    if disc < 0.0 || disc.is_nan() {
        return None;
    }
    let s = disc.sqrt();
    Some((-b - s, -b + s))
}

/// The first root in `(T_MIN, t_max)`.
fn first_in_range(roots: (f64, f64), t_max: f64) -> Option<f64> {
    [roots.0, roots.1].into_iter().find(|&t| t > T_MIN && t < t_max)
}

/// A sphere of `radius` centred at the origin; `o` is the ray origin relative to the centre.
fn intersect_sphere(o: &Vector3<f64>, d: &Vector3<f64>, radius: f64, t_max: f64) -> Option<(f64, Vector3<f64>)> {
    let roots = unit_quadratic_roots(o.dot(d), o.norm_squared() - radius * radius)?;
    let t = first_in_range(roots, t_max)?;
    Some((t, (o + d * t) / radius))
}

/// Slab test against the box `[-h, h]`; from inside, the exit face.
fn intersect_cuboid(o: &Point3<f64>, d: &Vector3<f64>, h: &[f64; 3], t_max: f64) -> Option<(f64, Vector3<f64>)> {
    let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut near_normal, mut far_normal) = (Vector3::zeros(), Vector3::zeros());
    for axis in 0..3 {
        if d[axis].abs() < PARALLEL {
            if o[axis].abs() > h[axis] {
                return None;
            }
            continue;
        }
        let t1 = (-h[axis] - o[axis]) / d[axis];
        let t2 = (h[axis] - o[axis]) / d[axis];
        let (enter, exit) = if t1 < t2 { (t1, t2) } else { (t2, t1) };
        if enter > t_near {
            t_near = enter;
            near_normal = Vector3::zeros();
            near_normal[axis] = -d[axis].signum();
        }
        if exit < t_far {
            t_far = exit;
            far_normal = Vector3::zeros();
            far_normal[axis] = d[axis].signum();
        }
    }
    if t_near > t_far || t_near.is_nan() || t_far.is_nan() {
        return None;
    }
    if t_near > T_MIN && t_near < t_max {
        Some((t_near, near_normal))
    } else if t_near <= T_MIN && t_far > T_MIN && t_far < t_max {
        Some((t_far, far_normal))
    } else {
        None
    }
}

/// A cylinder along z with flat caps at ±`half_height`.
fn intersect_cylinder(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    radius: f64,
    half_height: f64,
    t_max: f64,
) -> Option<(f64, Vector3<f64>)> {
    let mut best: Option<(f64, Vector3<f64>)> = None;
    let mut limit = t_max;
    let a = d.x * d.x + d.y * d.y;
    if a > PARALLEL {
        let b = (o.x * d.x + o.y * d.y) / a;
        let c = (o.x * o.x + o.y * o.y - radius * radius) / a;
        if let Some((t0, t1)) = unit_quadratic_roots(b, c) {
            for t in [t0, t1] {
                let p = o + d * t;
                if t > T_MIN && t < limit && p.z.abs() <= half_height {
                    best = Some((t, Vector3::new(p.x / radius, p.y / radius, 0.0)));
                    limit = t;
                    break;
                }
            }
        }
    }
    if d.z.abs() > PARALLEL {
        for z in [-half_height, half_height] {
            let t = (z - o.z) / d.z;
            let p = o + d * t;
            if t > T_MIN && t < limit && p.x * p.x + p.y * p.y <= radius * radius {
                best = Some((t, Vector3::new(0.0, 0.0, z.signum())));
                limit = t;
            }
        }
    }
    best
}

/// The segment `a`–`b` swept by a sphere: the side of the cylinder around the segment and the two end
/// spheres. From outside, the nearest of these is the capsule's entry point, since every candidate lies
/// on the closed capsule.
fn intersect_capsule(
    o: &Point3<f64>,
    d: &Vector3<f64>,
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    radius: f64,
    t_max: f64,
) -> Option<(f64, Vector3<f64>)> {
    let mut best = intersect_sphere(&(o.coords - a), d, radius, t_max);
    let mut limit = best.map_or(t_max, |h| h.0);
    if let Some(h) = intersect_sphere(&(o.coords - b), d, radius, limit) {
        limit = h.0;
        best = Some(h);
    }
    let axis = b - a;
    let length = axis.norm();
    if length < 1e-12 {
        return best;
    }
    let u = axis / length;
    let oa = o.coords - a;
    let d_perp = d - u * d.dot(&u);
    let o_perp = oa - u * oa.dot(&u);
    let qa = d_perp.norm_squared();
    if qa > PARALLEL
        && let Some((t0, t1)) =
            unit_quadratic_roots(o_perp.dot(&d_perp) / qa, (o_perp.norm_squared() - radius * radius) / qa)
    {
        for t in [t0, t1] {
            let p = oa + d * t;
            let s = p.dot(&u);
            if t > T_MIN && t < limit && (0.0..=length).contains(&s) {
                best = Some((t, (p - u * s) / radius));
                break;
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{Material, Table};
    use nalgebra::{Rotation3, Translation3, UnitQuaternion};
    use proptest::prelude::*;
    use trihands_geometry::{AnyCamera, Fisheye624, ImageSize, KannalaBrandt, Pinhole};

    const CLOTH: Rgb8 = [200, 180, 150];
    const FLOOR: Rgb8 = [90, 100, 110];
    const SKY: Rgb8 = [150, 190, 230];

    fn scene(bodies: Vec<Body>, cloth: Material, half_extent: f64) -> Scene {
        Scene {
            table: Table { half_extent_m: [half_extent; 2], centre_xy_m: [0.0, 0.0], cloth, floor: FLOOR },
            bodies,
            light_towards: [0.0, 0.0, 1.0],
            sky: SKY,
        }
    }

    fn body(shape: Shape, pose: Pose, colour: Rgb8) -> Body {
        Body { name: "b".into(), shape, world_from_body: pose, material: Material::solid(colour) }
    }

    fn at(x: f64, y: f64, z: f64) -> Pose {
        Pose::translation(x, y, z)
    }

    /// A camera at (x, y, height) looking straight down: camera x = world x, camera y = world −y.
    fn looking_down(x: f64, y: f64, height: f64) -> Pose {
        Pose::from_parts(
            Translation3::new(x, y, height),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)),
        )
    }

    fn pinhole(f: f64, width: u32, height: u32) -> Pinhole {
        Pinhole::centered(f, f, ImageSize::new(width, height)).unwrap()
    }

    fn pixel(image: &RgbImage, x: u32, y: u32) -> Rgb8 {
        image.get_pixel(x, y).0
    }

    fn assert_close(actual: Rgb8, expected: Rgb8, tolerance: u8) {
        for c in 0..3 {
            assert!(actual[c].abs_diff(expected[c]) <= tolerance, "{actual:?} vs {expected:?}");
        }
    }

    #[test]
    fn sphere_renders_its_colour_at_its_projection_and_the_table_elsewhere() {
        let centre = Vector3::new(0.15, -0.1, 0.1);
        let red = [220, 40, 30];
        let mut s = scene(
            vec![body(Shape::Sphere { radius: 0.1 }, at(centre.x, centre.y, centre.z), red)],
            Material::solid(CLOTH),
            3.0,
        );
        let pose = looking_down(0.0, 0.0, 1.2);
        // Light from the camera: the ray through the sphere's centre meets the surface head-on (n·l = 1).
        let light = (pose.translation.vector - centre).normalize();
        s.light_towards = light.into();
        let camera = pinhole(300.0, 160, 120);
        let image = render(&s, &camera, &pose);
        let px = camera.project(&pose.inverse_transform_point(&Point3::from(centre)).coords).unwrap();
        assert_close(pixel(&image, px.x.round() as u32, px.y.round() as u32), red, 2);
        let table = scale_colour(CLOTH, AMBIENT + DIFFUSE * light.z);
        for (x, y) in [(0, 0), (159, 0), (0, 119), (159, 119), (20, 60)] {
            assert_eq!(pixel(&image, x, y), table, "pixel ({x}, {y})");
        }
    }

    #[test]
    fn sphere_silhouette_matches_the_analytic_radius() {
        let (r, distance, f) = (0.1, 1.0, 200.0);
        let s = scene(
            vec![body(Shape::Sphere { radius: r }, at(0.0, 0.0, 0.3), [10, 200, 10])],
            Material::solid(CLOTH),
            3.0,
        );
        let pose = looking_down(0.0, 0.0, 0.3 + distance);
        let camera = pinhole(f, 121, 121);
        // Image radius of a sphere seen on axis: f·tan(asin(r/d)).
        let expected = f * r / (distance * distance - r * r).sqrt();
        let mut inside = 0;
        for y in 0..121 {
            for x in 0..121 {
                let (o, d) = camera_ray(&camera, &pose, &Vector2::new(f64::from(x), f64::from(y))).unwrap();
                let on_sphere = first_hit(&s, &o, &d).unwrap().body == Some(0);
                let rho = (f64::from(x) - 60.0).hypot(f64::from(y) - 60.0);
                assert_eq!(on_sphere, rho < expected, "pixel ({x}, {y}) at {rho:.3} px, silhouette {expected:.3} px");
                inside += usize::from(on_sphere);
            }
        }
        // Sanity: the silhouette area is about π R².
        let area = std::f64::consts::PI * expected * expected;
        assert!((inside as f64 - area).abs() < 2.0 * std::f64::consts::PI * expected, "{inside} vs {area}");
    }

    #[test]
    fn cuboid_from_above_covers_the_expected_pixel_rectangle() {
        let blue = [30, 60, 200];
        // Half extents 0.205 × 0.105 turned by 90° about z: 0.105 along world x, 0.205 along world y.
        let pose = Pose::from_parts(
            Translation3::new(0.1, 0.0, 0.05),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
        );
        let s = scene(
            vec![body(Shape::Cuboid { half_extents: [0.205, 0.105, 0.05] }, pose, blue)],
            Material::solid(CLOTH),
            3.0,
        );
        // Top face at z = 0.1, one metre below the camera: 1 px = 1 cm there, edges fall between pixel centres.
        let camera = pinhole(100.0, 101, 101);
        let image = render(&s, &camera, &looking_down(0.0, 0.0, 1.1));
        for y in 0..101u32 {
            for x in 0..101u32 {
                let wx = (f64::from(x) - 50.0) / 100.0;
                let wy = -(f64::from(y) - 50.0) / 100.0;
                let inside = (wx - 0.1).abs() < 0.105 && wy.abs() < 0.205;
                assert_eq!(pixel(&image, x, y), if inside { blue } else { CLOTH }, "pixel ({x}, {y})");
            }
        }
        // Columns 50..=70 (x from −0.005 to 0.205 m), rows 30..=70 (y from 0.205 to −0.205 m).
        assert_eq!(pixel(&image, 50, 30), blue);
        assert_eq!(pixel(&image, 70, 70), blue);
        assert_eq!(pixel(&image, 49, 50), CLOTH);
        assert_eq!(pixel(&image, 71, 50), CLOTH);
        assert_eq!(pixel(&image, 55, 29), CLOTH);
        assert_eq!(pixel(&image, 55, 71), CLOTH);
    }

    #[test]
    fn fisheyes_render_black_exactly_outside_their_valid_field_of_view() {
        let size = ImageSize::new(200, 200);
        let mut params = [0.0; 15];
        params[..3].copy_from_slice(&[60.0, 99.5, 99.5]);
        let cameras: [AnyCamera; 2] = [
            Fisheye624::new(params, size, 1.0, None).unwrap().into(),
            KannalaBrandt::new(50.0, 50.0, 99.5, 99.5, [0.0; 4], size).unwrap().into(),
        ];
        let s = scene(
            vec![body(Shape::Sphere { radius: 0.1 }, at(0.0, 0.0, 0.1), [200, 50, 50])],
            Material::solid(CLOTH),
            0.5,
        );
        let pose = looking_down(0.0, 0.0, 0.8);
        for camera in &cameras {
            let image = render(&s, camera, &pose);
            let (mut valid, mut invalid) = (0, 0);
            for (x, y, p) in image.enumerate_pixels() {
                let ok = camera.unproject(&Vector2::new(f64::from(x), f64::from(y))).is_some();
                assert_eq!(p.0 != [0, 0, 0], ok, "{} pixel ({x}, {y})", camera.model_name());
                if ok { valid += 1 } else { invalid += 1 }
            }
            assert!(valid > 10_000 && invalid > 1_000, "{}: {valid} valid, {invalid} invalid", camera.model_name());
            assert_eq!(pixel(&image, 0, 0), [0, 0, 0]);
            assert_close(pixel(&image, 100, 100), [200, 50, 50], 2);
        }
    }

    #[test]
    fn depth_map_matches_the_analytic_plane_distance() {
        let (f, height) = (100.0, 1.3);
        let camera = pinhole(f, 64, 48);
        // A small table: the centre sees the table top, the corners see the floor past its edge.
        let s = scene(Vec::new(), Material::solid(CLOTH), 0.1);
        let depth = depth_map(&s, &camera, &looking_down(0.0, 0.0, height));
        assert_eq!(depth.len(), 64 * 48);
        for y in 0..48 {
            for x in 0..64 {
                let (xn, yn) = ((x as f64 - 31.5) / f, (y as f64 - 23.5) / f);
                let on_table = (xn * height).abs() <= 0.1 && (yn * height).abs() <= 0.1;
                let plane = if on_table { height } else { height - FLOOR_Z };
                let expected = plane * (1.0 + xn * xn + yn * yn).sqrt();
                let got = f64::from(depth[y * 64 + x]);
                assert!((got - expected).abs() < 1e-5, "pixel ({x}, {y}): {got} vs {expected}");
            }
        }
        assert!((f64::from(depth[24 * 64 + 32]) - height * (1.0 + 0.005f64.powi(2) * 2.0).sqrt()).abs() < 1e-5);
        // Looking up at the sky: nothing is hit.
        let up = Pose::from_parts(Translation3::new(0.0, 0.0, 1.0), UnitQuaternion::identity());
        assert!(depth_map(&s, &camera, &up).iter().all(|d| d.is_infinite()));
    }

    #[test]
    fn checker_cloth_alternates_at_the_tile_boundaries() {
        let other = [40, 40, 40];
        let cloth = Material { colour: CLOTH, texture: Texture::Checker { tile_m: 0.1, other } };
        let s = scene(Vec::new(), cloth, 3.0);
        // Offset by half a centimetre so tile boundaries fall between pixel centres (1 px = 1 cm on the table).
        let image = render(&s, &pinhole(100.0, 101, 101), &looking_down(0.005, 0.005, 1.0));
        let mut seen = [0; 2];
        for y in 0..101u32 {
            for x in 0..101u32 {
                let wx = 0.005 + (f64::from(x) - 50.0) / 100.0;
                let wy = 0.005 - (f64::from(y) - 50.0) / 100.0;
                let odd = ((wx / 0.1).floor() as i64 + (wy / 0.1).floor() as i64).rem_euclid(2) == 1;
                assert_eq!(pixel(&image, x, y), if odd { other } else { CLOTH }, "pixel ({x}, {y})");
                seen[usize::from(odd)] += 1;
            }
        }
        assert!(seen[0] > 4000 && seen[1] > 4000, "{seen:?}");
        // x = 0.095 → 0.105 m between columns 59 and 60 crosses a boundary.
        assert_ne!(pixel(&image, 59, 50), pixel(&image, 60, 50));
        assert_eq!(pixel(&image, 58, 50), pixel(&image, 59, 50));
    }

    #[test]
    fn textures_are_evaluated_in_the_body_frame() {
        let stripes = Material { colour: [255, 0, 0], texture: Texture::Stripes { period_m: 0.2, other: [0, 0, 255] } };
        assert_eq!(material_colour(&stripes, 0.05, 7.0), [255, 0, 0]);
        assert_eq!(material_colour(&stripes, 0.15, -3.0), [0, 0, 255]);
        assert_eq!(material_colour(&stripes, -0.05, 0.0), [0, 0, 255]);
        assert_eq!(material_colour(&stripes, 0.25, 0.0), [255, 0, 0]);
        let degenerate = Material { colour: [1, 2, 3], texture: Texture::Checker { tile_m: 0.0, other: [9, 9, 9] } };
        assert_eq!(material_colour(&degenerate, 0.5, 0.5), [1, 2, 3]);
        assert_eq!(material_colour(&stripes, f64::NAN, 1e300), [255, 0, 0]);
        // A striped box turned 90° about z: its stripes vary along world y, not world x.
        let mut b = body(
            Shape::Cuboid { half_extents: [0.3, 0.3, 0.05] },
            Pose::from_parts(
                Translation3::new(0.0, 0.0, 0.05),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
            ),
            [0, 0, 0],
        );
        b.material = stripes;
        let s = scene(vec![b], Material::solid(CLOTH), 3.0);
        let image = render(&s, &pinhole(100.0, 41, 41), &looking_down(0.0, 0.0, 1.1));
        // Local x = world y; world y = 0.05 − … : rows 15 (y = +0.05) and 25 (y = −0.05) differ, columns do not.
        assert_eq!(pixel(&image, 20, 15), [255, 0, 0]);
        assert_eq!(pixel(&image, 20, 25), [0, 0, 255]);
        assert_eq!(pixel(&image, 5, 15), pixel(&image, 35, 15));
    }

    #[test]
    fn capsule_side_and_cap_hits_are_analytic() {
        let (r, half) = (0.05, 0.1);
        let capsule = Shape::Capsule { a: [0.0, 0.0, -half], b: [0.0, 0.0, half], radius: r };
        let s = scene(vec![body(capsule, at(0.2, 0.1, 0.5), [1, 2, 3])], Material::solid(CLOTH), 3.0);
        let hit = first_hit(&s, &Point3::new(-0.8, 0.1, 0.53), &Vector3::new(2.0, 0.0, 0.0)).unwrap();
        assert_eq!(hit.body, Some(0));
        assert!((hit.distance - 0.95).abs() < 1e-12, "{}", hit.distance);
        assert!((hit.normal - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((hit.point - Point3::new(0.15, 0.1, 0.53)).norm() < 1e-12);
        // Past the segment's end, the hemispherical cap: x = −√(r² − 0.03²) from the axis.
        let hit = first_hit(&s, &Point3::new(-0.8, 0.1, 0.63), &Vector3::x()).unwrap();
        let expected = 1.0 - (r * r - 0.03f64 * 0.03).sqrt();
        assert!((hit.distance - expected).abs() < 1e-12, "{} vs {expected}", hit.distance);
        // Just above the cap: a miss of the capsule, then the sky.
        assert!(first_hit(&s, &Point3::new(-0.8, 0.1, 0.651), &Vector3::x()).is_none());
        // A capsule lying along world x, hit from the side along world y.
        let lying = Pose::from_parts(
            Translation3::new(0.0, 0.0, 0.3),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2),
        );
        let s = scene(vec![body(capsule, lying, [1, 2, 3])], Material::solid(CLOTH), 3.0);
        let hit = first_hit(&s, &Point3::new(0.08, -1.0, 0.3), &Vector3::y()).unwrap();
        assert!((hit.distance - (1.0 - r)).abs() < 1e-12, "{}", hit.distance);
        assert!((hit.normal + Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn cylinder_side_and_cap_hits_are_analytic() {
        let cylinder = Shape::Cylinder { radius: 0.04, half_height: 0.1 };
        let s = scene(vec![body(cylinder, at(0.0, 0.0, 0.1), [1, 2, 3])], Material::solid(CLOTH), 3.0);
        let side = first_hit(&s, &Point3::new(0.0, -1.0, 0.05), &Vector3::y()).unwrap();
        assert_eq!(side.body, Some(0));
        assert!((side.distance - 0.96).abs() < 1e-12);
        let cap = first_hit(&s, &Point3::new(0.01, 0.02, 1.0), &-Vector3::z()).unwrap();
        assert!((cap.distance - 0.8).abs() < 1e-12);
        assert!((cap.normal - Vector3::z()).norm() < 1e-12);
        // Beside the cylinder the ray reaches the table top.
        let table = first_hit(&s, &Point3::new(0.05, 0.0, 1.0), &-Vector3::z()).unwrap();
        assert_eq!(table.body, None);
        assert!((table.distance - 1.0).abs() < 1e-12);
    }

    #[test]
    fn table_and_floor_are_shadowed_by_what_lies_towards_the_light() {
        let centre = Vector3::new(0.0, 0.0, 0.3);
        let mut s = scene(
            vec![body(Shape::Sphere { radius: 0.1 }, at(centre.x, centre.y, centre.z), [200, 200, 200])],
            Material::solid(CLOTH),
            0.5,
        );
        let light = Vector3::new(1.0, 0.0, 1.0).normalize();
        s.light_towards = light.into();
        let camera = pinhole(200.0, 201, 201);
        let pose = looking_down(-0.2, 0.0, 1.5);
        let image = render(&s, &camera, &pose);
        let colour_at = |world: Point3<f64>| {
            let px = camera.project(&pose.inverse_transform_point(&world).coords).unwrap();
            let (x, y) = (px.x.round() as u32, px.y.round() as u32);
            let (o, d) = camera_ray(&camera, &pose, &Vector2::new(f64::from(x), f64::from(y))).unwrap();
            (pixel(&image, x, y), first_hit(&s, &o, &d).unwrap())
        };
        // The shadow of the sphere's centre on the table: centre − l·(z / l_z).
        let shadow = Point3::from(centre - light * (centre.z / light.z));
        let (colour, hit) = colour_at(shadow);
        assert_eq!(hit.body, None);
        assert_eq!(colour, scale_colour(CLOTH, AMBIENT));
        let (colour, _) = colour_at(Point3::new(-0.2, 0.3, 0.0));
        assert_eq!(colour, scale_colour(CLOTH, AMBIENT + DIFFUSE * light.z));
        // Floor seen past the table's edge: at x = −1 the way to the light crosses z = 0 at x = −0.25,
        // under the table top, so it is in shadow; at y = 0.9 the way to the light misses the table.
        let (colour, hit) = colour_at(Point3::new(-1.0, 0.0, FLOOR_Z));
        assert!((hit.point.z - FLOOR_Z).abs() < 1e-9);
        assert_eq!(colour, scale_colour(FLOOR, AMBIENT));
        let (colour, hit) = colour_at(Point3::new(-0.2, 0.9, FLOOR_Z));
        assert!((hit.point.z - FLOOR_Z).abs() < 1e-9);
        assert_eq!(colour, scale_colour(FLOOR, AMBIENT + DIFFUSE * light.z));
    }

    #[test]
    fn degenerate_inputs_do_not_panic() {
        let s = scene(Vec::new(), Material::solid(CLOTH), 1.0);
        assert!(first_hit(&s, &Point3::origin(), &Vector3::zeros()).is_none());
        assert!(first_hit(&s, &Point3::new(f64::NAN, 0.0, 1.0), &-Vector3::z()).is_none());
        assert!(first_hit(&s, &Point3::new(0.0, 0.0, 1.0), &Vector3::new(f64::INFINITY, 0.0, -1.0)).is_none());
        let camera = pinhole(10.0, 0, 5);
        assert_eq!(render(&s, &camera, &Pose::identity()).dimensions(), (0, 5));
        assert!(depth_map(&s, &camera, &Pose::identity()).is_empty());
    }

    proptest! {
        #[test]
        fn random_rays_against_random_spheres_agree_with_the_closed_form(
            c in (-1.0..1.0f64, -1.0..1.0f64, 0.5..2.0f64),
            r in 0.05..0.4f64,
            o in (-2.0..2.0f64, -2.0..2.0f64, 0.01..3.0f64),
            d in (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64),
            axis_angle in (-3.0..3.0f64, -3.0..3.0f64, -3.0..3.0f64),
        ) {
            let centre = Vector3::new(c.0, c.1, c.2);
            let origin = Point3::new(o.0, o.1, o.2);
            let dir = Vector3::new(d.0, d.1, d.2);
            prop_assume!(dir.norm() > 1e-3 && (origin.coords - centre).norm() > r + 1e-6);
            // The body's orientation must not matter for a sphere.
            let pose = Pose::from_parts(Translation3::from(centre), UnitQuaternion::from_scaled_axis(Vector3::new(axis_angle.0, axis_angle.1, axis_angle.2)));
            let s = scene(vec![body(Shape::Sphere { radius: r }, pose, [1, 1, 1])], Material::solid(CLOTH), 3.0);
            // Closed form: |o + t·u − c|² = r² for unit u, nearest t > 0.
            let u = dir.normalize();
            let oc = origin.coords - centre;
            let b = oc.dot(&u);
            let disc = b * b - (oc.norm_squared() - r * r);
            let expected = (disc >= 0.0).then(|| -b - disc.sqrt()).filter(|&t| t > 0.0);
            let hit = first_hit(&s, &origin, &dir);
            match expected {
                // Origin and sphere both lie above the table, so nothing else can come first.
                Some(t) => {
                    let hit = hit.expect("closed form hits");
                    prop_assert_eq!(hit.body, Some(0));
                    prop_assert!((hit.distance - t).abs() < 1e-9 * (1.0 + t), "{} vs {}", hit.distance, t);
                    prop_assert!(((hit.point.coords - centre).norm() - r).abs() < 1e-9);
                    prop_assert!((hit.normal - (hit.point.coords - centre) / r).norm() < 1e-9);
                }
                None => prop_assert!(hit.is_none_or(|h| h.body.is_none())),
            }
        }
    }
}
