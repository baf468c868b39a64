//! Boxes, detections and chirality.

use nalgebra::Vector2;
use serde::{Deserialize, Serialize};
use trihands_geometry::ImageSize;

use crate::error::{HandsError, Result};

/// An axis-aligned box in image pixels, in the geometry crate's convention: integer coordinates are pixel
/// centres, so an image spans `[-0.5, W−0.5] × [-0.5, H−0.5]` and a box `(x0, y0)–(x1, y1)` covers the
/// continuous region between its corners. Always finite with `x1 > x0`, `y1 > y0`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoundingBox {
    /// Left edge.
    pub x0: f64,
    /// Top edge.
    pub y0: f64,
    /// Right edge.
    pub x1: f64,
    /// Bottom edge.
    pub y1: f64,
}

impl BoundingBox {
    /// A box from its corners; empty, inverted or non-finite boxes are refused.
    pub fn new(x0: f64, y0: f64, x1: f64, y1: f64) -> Result<Self> {
        if ![x0, y0, x1, y1].iter().all(|v| v.is_finite()) || x1 <= x0 || y1 <= y0 {
            return Err(HandsError::InvalidBox(format!("({x0}, {y0})–({x1}, {y1})")));
        }
        Ok(Self { x0, y0, x1, y1 })
    }

    /// A box from its centre and size.
    pub fn from_center_size(cx: f64, cy: f64, width: f64, height: f64) -> Result<Self> {
        Self::new(cx - width / 2.0, cy - height / 2.0, cx + width / 2.0, cy + height / 2.0)
    }

    /// Width in pixels.
    pub fn width(&self) -> f64 {
        self.x1 - self.x0
    }

    /// Height in pixels.
    pub fn height(&self) -> f64 {
        self.y1 - self.y0
    }

    /// Centre in pixels.
    pub fn center(&self) -> Vector2<f64> {
        Vector2::new((self.x0 + self.x1) / 2.0, (self.y0 + self.y1) / 2.0)
    }

    /// Area in square pixels.
    pub fn area(&self) -> f64 {
        self.width() * self.height()
    }

    /// Intersection over union, as OpenCV's `rectOverlap` (continuous areas, no +1).
    pub fn iou(&self, other: &Self) -> f64 {
        let w = self.x1.min(other.x1) - self.x0.max(other.x0);
        let h = self.y1.min(other.y1) - self.y0.max(other.y0);
        let inter = if w > 0.0 && h > 0.0 { w * h } else { 0.0 };
        let union = self.area() + other.area() - inter;
        if union > 0.0 { inter / union } else { 0.0 }
    }

    /// The part inside an image (`[-0.5, W−0.5] × [-0.5, H−0.5]`), or an error when nothing is left.
    pub fn clip_to(&self, size: ImageSize) -> Result<Self> {
        let (w, h) = (f64::from(size.width) - 0.5, f64::from(size.height) - 0.5);
        Self::new(self.x0.max(-0.5), self.y0.max(-0.5), self.x1.min(w), self.y1.min(h))
            .map_err(|_| HandsError::InvalidBox(format!("{self:?} lies off the {}×{} image", size.width, size.height)))
    }
}

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Chirality {
    /// Left hand.
    Left,
    /// Right hand.
    Right,
}

impl Chirality {
    /// WiLoR's detector classes: 0 = left, 1 = right; `None` for any other class.
    pub fn from_class(class: usize) -> Option<Self> {
        match class {
            0 => Some(Self::Left),
            1 => Some(Self::Right),
            _ => None,
        }
    }
}

/// A detected box with its score (objectness × class score) and class.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    /// The box in original-image pixels.
    pub bbox: BoundingBox,
    /// Confidence in `[0, 1]` for sigmoid outputs.
    pub score: f32,
    /// Index of the best class.
    pub class: usize,
}

impl Detection {
    /// The hand of the class ([`Chirality::from_class`]).
    pub fn chirality(&self) -> Option<Chirality> {
        Chirality::from_class(self.class)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_boxes_are_errors() {
        assert!(BoundingBox::new(0.0, 0.0, 0.0, 1.0).is_err());
        assert!(BoundingBox::new(0.0, 0.0, 1.0, f64::NAN).is_err());
        assert!(BoundingBox::new(2.0, 0.0, 1.0, 1.0).is_err());
        let off = BoundingBox::new(100.0, 100.0, 120.0, 130.0).unwrap();
        assert!(off.clip_to(ImageSize::new(64, 48)).is_err());
    }

    #[test]
    fn iou_of_half_overlap() {
        let a = BoundingBox::new(0.0, 0.0, 2.0, 1.0).unwrap();
        let b = BoundingBox::new(1.0, 0.0, 3.0, 1.0).unwrap();
        assert!((a.iou(&b) - 1.0 / 3.0).abs() < 1e-15);
        assert_eq!(a.iou(&BoundingBox::new(5.0, 5.0, 6.0, 6.0).unwrap()), 0.0);
        assert_eq!(a.iou(&a), 1.0);
    }
}
