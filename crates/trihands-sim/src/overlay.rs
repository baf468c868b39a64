//! Drawing on frames: points, clipped lines, the 21-joint hand skeleton (Ego-Exo4D order), and a
//! nearest-neighbour upscale so that tiny rendered frames stay legible in reports.
//!
//! Coordinates follow trihands' pixel convention: integer coordinates are pixel centres, so the image
//! covers `[-0.5, W-0.5] × [-0.5, H-0.5]`. Nothing here panics on points outside the image or NaN.

use image::{Rgb, RgbImage};
use nalgebra::Vector2;
use trihands_triangulation::NUM_JOINTS;
use trihands_triangulation::joints::JOINT_PARENTS;

use crate::error::{Result, SimError};
use crate::scene::Rgb8;

/// Sets a pixel if it lies inside the image.
fn put(img: &mut RgbImage, x: i64, y: i64, colour: Rgb8) {
    if x >= 0 && y >= 0 && x < i64::from(img.width()) && y < i64::from(img.height()) {
        img.put_pixel(x as u32, y as u32, Rgb(colour));
    }
}

fn finite(p: &Vector2<f64>) -> bool {
    p.x.is_finite() && p.y.is_finite()
}

/// A filled disc: every pixel whose centre lies within `radius` of `p`, and always the pixel that
/// contains `p` (so small radii still leave a mark). Clipped to the image; nothing for non-finite input.
pub fn draw_point(img: &mut RgbImage, p: Vector2<f64>, radius: f64, colour: [u8; 3]) {
    if !finite(&p) || !radius.is_finite() {
        return;
    }
    let radius = radius.max(0.0);
    let (w, h) = (f64::from(img.width()), f64::from(img.height()));
    // Clip the disc's bounding box first, so that far-away points cost nothing.
    let x0 = (p.x - radius).ceil().max(0.0);
    let x1 = (p.x + radius).floor().min(w - 1.0);
    let y0 = (p.y - radius).ceil().max(0.0);
    let y1 = (p.y + radius).floor().min(h - 1.0);
    if x0 <= x1 && y0 <= y1 {
        for y in y0 as i64..=y1 as i64 {
            for x in x0 as i64..=x1 as i64 {
                let (dx, dy) = (x as f64 - p.x, y as f64 - p.y);
                if dx * dx + dy * dy <= radius * radius {
                    put(img, x, y, colour);
                }
            }
        }
    }
    if p.x.abs() < 1e9 && p.y.abs() < 1e9 {
        put(img, p.x.round() as i64, p.y.round() as i64, colour);
    }
}

/// Clips the segment `a`–`b` to the image rectangle `[-0.5, W-0.5] × [-0.5, H-0.5]` (Liang–Barsky);
/// `None` when it lies outside or an end is not finite.
fn clip(img: &RgbImage, a: Vector2<f64>, b: Vector2<f64>) -> Option<(Vector2<f64>, Vector2<f64>)> {
    let d = b - a;
    if !finite(&a) || !finite(&b) || !finite(&d) || img.width() == 0 || img.height() == 0 {
        return None;
    }
    let (xmax, ymax) = (f64::from(img.width()) - 0.5, f64::from(img.height()) - 0.5);
    // (p, q, boundary, is_x) for x ≥ −0.5, x ≤ xmax, y ≥ −0.5, y ≤ ymax: inside where p·t ≤ q.
    let constraints = [
        (-d.x, a.x + 0.5, -0.5, true),
        (d.x, xmax - a.x, xmax, true),
        (-d.y, a.y + 0.5, -0.5, false),
        (d.y, ymax - a.y, ymax, false),
    ];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    let (mut enter, mut leave) = (None, None);
    for (p, q, boundary, is_x) in constraints {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 && r > t0 {
                t0 = r;
                enter = Some((boundary, is_x));
            } else if p > 0.0 && r < t1 {
                t1 = r;
                leave = Some((boundary, is_x));
            }
        }
    }
    if t0 > t1 {
        return None;
    }
    // Clipped ends are computed on their boundary from the slope, not as a + d·t: for far-away ends
    // a + d·t cancels catastrophically.
    let on_boundary = |end: Vector2<f64>, hit: Option<(f64, bool)>| {
        let p = match hit {
            None => end,
            Some((x, true)) => Vector2::new(x, a.y + (x - a.x) * (d.y / d.x)),
            Some((y, false)) => Vector2::new(a.x + (y - a.y) * (d.x / d.y), y),
        };
        Vector2::new(p.x.clamp(-0.5, xmax), p.y.clamp(-0.5, ymax))
    };
    Some((on_boundary(a, enter), on_boundary(b, leave)))
}

/// Calls `f` once per pixel column (or row, whichever the segment spans more of) of the clipped
/// segment, with the point of the segment at that pixel centre: one pixel per step, ends included.
fn walk_segment(img: &RgbImage, a: Vector2<f64>, b: Vector2<f64>, mut f: impl FnMut(Vector2<f64>)) {
    let Some((a, b)) = clip(img, a, b) else { return };
    let d = b - a;
    let x_major = d.x.abs() >= d.y.abs();
    let (major, last) = if x_major { (0, img.width() - 1) } else { (1, img.height() - 1) };
    let (lo, hi) = if d[major] >= 0.0 { (a, b) } else { (b, a) };
    let span = hi - lo;
    // Both ends lie in the image after clipping, so this range is at most W (or H) long.
    let first = lo[major].round().clamp(0.0, f64::from(last)) as u32;
    let end = hi[major].round().clamp(0.0, f64::from(last)) as u32;
    for i in first..=end {
        let t = if span[major] > 0.0 { ((f64::from(i) - lo[major]) / span[major]).clamp(0.0, 1.0) } else { 0.0 };
        let mut p = lo + span * t;
        p[major] = f64::from(i);
        f(p);
    }
}

/// A one-pixel line from `a` to `b`, clipped to the image; both ends are coloured when inside it.
/// Nothing for non-finite ends.
pub fn draw_line(img: &mut RgbImage, a: Vector2<f64>, b: Vector2<f64>, colour: [u8; 3]) {
    let mut pixels = Vec::new();
    walk_segment(img, a, b, |p| pixels.push((p.x.round() as i64, p.y.round() as i64)));
    for (x, y) in pixels {
        put(img, x, y, colour);
    }
}

/// A line `width` pixels wide (a disc of diameter `width` swept along it), clipped like [`draw_line`].
pub fn draw_thick_line(img: &mut RgbImage, a: Vector2<f64>, b: Vector2<f64>, width: f64, colour: [u8; 3]) {
    let mut points = Vec::new();
    walk_segment(img, a, b, |p| points.push(p));
    for p in points {
        draw_point(img, p, 0.5 * width, colour);
    }
}

/// The 21-joint hand in Ego-Exo4D order ([`JOINT_PARENTS`]): a bone from each joint to its parent where
/// both are known, and a dot at each known joint. Line width and dot size grow with the image so that
/// the skeleton stays visible on full-resolution fisheye frames.
pub fn draw_hand(img: &mut RgbImage, keypoints: &[Option<Vector2<f64>>; NUM_JOINTS], colour: [u8; 3]) {
    let scale = (f64::from(img.width().max(img.height())) / 400.0).max(1.0);
    for (joint, parent) in JOINT_PARENTS.iter().enumerate() {
        if let (Some(p), Some(c)) = (parent.and_then(|p| keypoints[p]), keypoints[joint]) {
            if scale > 1.0 {
                draw_thick_line(img, p, c, scale, colour);
            } else {
                draw_line(img, p, c, colour);
            }
        }
    }
    // Joints a little lighter than the bones, so they read as dots.
    let dot = colour.map(|c| c.saturating_add((255 - c) / 2));
    for p in keypoints.iter().flatten() {
        draw_point(img, *p, 1.5 * scale, dot);
    }
}

/// Each pixel repeated `factor × factor` times. Errors for `factor == 0` or a result too large to
/// address.
pub fn upscale_nearest(img: &RgbImage, factor: u32) -> Result<RgbImage> {
    let (w, h) = img.dimensions();
    let size = (w.checked_mul(factor), h.checked_mul(factor));
    let (Some(nw), Some(nh)) = size else {
        return Err(SimError::InvalidConfig(format!("upscaling {w}×{h} by {factor} overflows")));
    };
    if factor == 0 {
        return Err(SimError::InvalidConfig("upscale factor must be at least 1".into()));
    }
    if u64::from(nw) * u64::from(nh) * 3 > isize::MAX as u64 {
        return Err(SimError::InvalidConfig(format!("upscaled image {nw}×{nh} is too large")));
    }
    Ok(RgbImage::from_fn(nw, nh, |x, y| *img.get_pixel(x / factor, y / factor)))
}

#[cfg(test)]
mod tests {
    use super::*;

    const RED: Rgb8 = [255, 0, 0];

    fn coloured(img: &RgbImage) -> Vec<(u32, u32)> {
        img.enumerate_pixels().filter(|(_, _, p)| p.0 != [0, 0, 0]).map(|(x, y, _)| (x, y)).collect()
    }

    fn distance_to_segment(p: Vector2<f64>, a: Vector2<f64>, b: Vector2<f64>) -> f64 {
        let d = b - a;
        let t = ((p - a).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
        (p - (a + d * t)).norm()
    }

    #[test]
    fn a_line_colours_its_endpoints_and_is_connected() {
        let mut img = RgbImage::new(20, 12);
        draw_line(&mut img, Vector2::new(2.0, 3.0), Vector2::new(17.0, 9.0), RED);
        assert_eq!(img.get_pixel(2, 3).0, RED);
        assert_eq!(img.get_pixel(17, 9).0, RED);
        let px = coloured(&img);
        // One pixel per column along the major axis.
        assert_eq!(px.len(), 16);
        let mut columns: Vec<u32> = px.iter().map(|p| p.0).collect();
        columns.sort_unstable();
        assert_eq!(columns, (2..=17).collect::<Vec<_>>());
        for &(x, y) in &px {
            let d = distance_to_segment(
                Vector2::new(f64::from(x), f64::from(y)),
                Vector2::new(2.0, 3.0),
                Vector2::new(17.0, 9.0),
            );
            assert!(d <= 0.5, "({x}, {y}) is {d} px off the line");
        }
    }

    #[test]
    fn lines_are_clipped_to_the_image() {
        // Enters through the left edge at y = 1.8, leaves through the bottom edge at x = 18.75.
        let (a, b) = (Vector2::new(-30.0, -10.0), Vector2::new(50.0, 22.0));
        let mut img = RgbImage::new(20, 10);
        draw_line(&mut img, a, b, RED);
        let px = coloured(&img);
        assert_eq!(px.len(), 19, "{px:?}");
        assert_eq!(img.get_pixel(0, 2).0, RED);
        assert_eq!(img.get_pixel(18, 9).0, RED);
        for &(x, y) in &px {
            assert!(distance_to_segment(Vector2::new(f64::from(x), f64::from(y)), a, b) <= 0.75);
        }
        // Entirely outside, non-finite, and absurdly far ends: nothing drawn, no panic.
        let mut img = RgbImage::new(20, 10);
        draw_line(&mut img, Vector2::new(-5.0, -5.0), Vector2::new(30.0, -1.0), RED);
        draw_line(&mut img, Vector2::new(f64::NAN, 1.0), Vector2::new(5.0, 5.0), RED);
        draw_line(&mut img, Vector2::new(1.0, 1.0), Vector2::new(f64::INFINITY, 5.0), RED);
        draw_thick_line(&mut img, Vector2::new(-1e300, 5.0), Vector2::new(-1e299, 5.0), 3.0, RED);
        assert!(coloured(&img).is_empty());
        // A huge span across the image is clipped to it (and does not loop 1e300 times).
        draw_line(&mut img, Vector2::new(-1e300, 4.0), Vector2::new(1e300, 4.0), RED);
        assert_eq!(coloured(&img).len(), 20);
        assert!(coloured(&img).iter().all(|p| p.1 == 4));
        // Empty images are fine too.
        let mut empty = RgbImage::new(0, 0);
        draw_line(&mut empty, Vector2::new(0.0, 0.0), Vector2::new(3.0, 3.0), RED);
        draw_point(&mut empty, Vector2::new(0.0, 0.0), 2.0, RED);
    }

    #[test]
    fn points_are_discs_clipped_to_the_image() {
        let mut img = RgbImage::new(12, 12);
        draw_point(&mut img, Vector2::new(5.0, 5.0), 2.0, RED);
        let px = coloured(&img);
        // Centres within 2 px: 1 + 4 + 4 + 4.
        assert_eq!(px.len(), 13);
        assert!(px.iter().all(|&(x, y)| (f64::from(x) - 5.0).hypot(f64::from(y) - 5.0) <= 2.0));
        let mut img = RgbImage::new(12, 12);
        draw_point(&mut img, Vector2::new(0.0, 0.0), 2.0, RED);
        let mut px = coloured(&img);
        px.sort_unstable();
        assert_eq!(px, vec![(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (2, 0)]);
        let mut img = RgbImage::new(12, 12);
        draw_point(&mut img, Vector2::new(-10.0, -10.0), 3.0, RED);
        draw_point(&mut img, Vector2::new(3.0, f64::NAN), 3.0, RED);
        draw_point(&mut img, Vector2::new(3.0, 3.0), f64::NAN, RED);
        assert!(coloured(&img).is_empty());
        // A tiny radius still marks the pixel containing the point.
        draw_point(&mut img, Vector2::new(7.4, 2.6), 0.1, RED);
        assert_eq!(coloured(&img), vec![(7, 3)]);
    }

    #[test]
    fn a_hand_draws_its_bones_and_skips_missing_joints() {
        let mut keypoints = [None; NUM_JOINTS];
        // Wrist at the bottom, the thumb chain going right, the index chain going up.
        keypoints[0] = Some(Vector2::new(10.0, 40.0));
        for k in 1..=4 {
            keypoints[k] = Some(Vector2::new(10.0 + 6.0 * k as f64, 40.0));
            keypoints[k + 4] = Some(Vector2::new(10.0, 40.0 - 7.0 * k as f64));
        }
        keypoints[7] = None;
        let mut img = RgbImage::new(50, 50);
        draw_hand(&mut img, &keypoints, RED);
        // Wrist → thumb_1 and along the thumb: every pixel of row 40 from x = 10 to 34.
        assert!((10..=34).all(|x| img.get_pixel(x, 40).0 != [0, 0, 0]));
        // index_1 (y = 33), index_2 (y = 26) connected; index_3 missing, so nothing between 26 and 12
        // except the dots around index_2 and index_4 (y = 12).
        assert!((26..=40).all(|y| img.get_pixel(10, y).0 != [0, 0, 0]));
        assert!((15..=23).all(|y| img.get_pixel(10, y).0 == [0, 0, 0]));
        assert_ne!(img.get_pixel(10, 12).0, [0, 0, 0]);
        // Joints are drawn lighter than bones.
        assert_eq!(img.get_pixel(10, 12).0, [255, 127, 127]);
        assert_eq!(img.get_pixel(13, 40).0, RED);
        // No other fingers exist: the top-right quadrant is empty.
        assert!(img.enumerate_pixels().filter(|(x, y, _)| *x > 20 && *y < 30).all(|(_, _, p)| p.0 == [0, 0, 0]));
    }

    #[test]
    fn upscale_repeats_pixels() {
        let mut img = RgbImage::new(2, 1);
        img.put_pixel(0, 0, Rgb(RED));
        img.put_pixel(1, 0, Rgb([0, 0, 255]));
        let big = upscale_nearest(&img, 3).unwrap();
        assert_eq!(big.dimensions(), (6, 3));
        for (x, y, p) in big.enumerate_pixels() {
            assert_eq!(p, img.get_pixel(x / 3, y / 3), "({x}, {y})");
        }
        assert_eq!(upscale_nearest(&img, 1).unwrap(), img);
        assert!(upscale_nearest(&img, 0).is_err());
        assert!(upscale_nearest(&img, u32::MAX).is_err());
    }
}
