//! The 21 hand keypoints and their orders.
//!
//! * **MANO + tips** (the order this crate computes): the 16 MANO joints (wrist, index1-3, middle1-3,
//!   pinky1-3, ring1-3, thumb1-3), then the fingertips thumb, index, middle, ring, pinky (indices 16..20).
//! * **Ego-Exo4D** (= OpenPose order, by name): wrist, thumb 1-4, index 1-4, middle 1-4, ring 1-4, pinky 1-4,
//!   where `*_4` is the tip and `*_1` of a finger is its MCP (the thumb's `_1` is the CMC side).
//!
//! `egoexo[i] = mano[MANO_INDEX_OF_EGOEXO4D[i]]`.

/// Number of keypoints per hand.
pub const NUM_KEYPOINTS: usize = 21;

/// For each Ego-Exo4D keypoint, its index in "MANO + tips" order.
pub const MANO_INDEX_OF_EGOEXO4D: [usize; NUM_KEYPOINTS] =
    [0, 13, 14, 15, 16, 1, 2, 3, 17, 4, 5, 6, 18, 10, 11, 12, 19, 7, 8, 9, 20];

/// For each "MANO + tips" keypoint, its index in Ego-Exo4D order (the inverse of [`MANO_INDEX_OF_EGOEXO4D`]).
pub const EGOEXO4D_INDEX_OF_MANO: [usize; NUM_KEYPOINTS] =
    [0, 5, 6, 7, 9, 10, 11, 17, 18, 19, 13, 14, 15, 1, 2, 3, 4, 8, 12, 16, 20];

/// Ego-Exo4D keypoint names without the `{hand}_` prefix, in Ego-Exo4D order.
pub const EGOEXO4D_NAMES: [&str; NUM_KEYPOINTS] = [
    "wrist", "thumb_1", "thumb_2", "thumb_3", "thumb_4", "index_1", "index_2", "index_3", "index_4", "middle_1",
    "middle_2", "middle_3", "middle_4", "ring_1", "ring_2", "ring_3", "ring_4", "pinky_1", "pinky_2", "pinky_3",
    "pinky_4",
];

/// Keypoint names in "MANO + tips" order (smplx joint names, then the tips).
pub const MANO_KEYPOINT_NAMES: [&str; NUM_KEYPOINTS] = [
    "wrist",
    "index1",
    "index2",
    "index3",
    "middle1",
    "middle2",
    "middle3",
    "pinky1",
    "pinky2",
    "pinky3",
    "ring1",
    "ring2",
    "ring3",
    "thumb1",
    "thumb2",
    "thumb3",
    "thumb_tip",
    "index_tip",
    "middle_tip",
    "ring_tip",
    "pinky_tip",
];

/// Keypoint order of a set of 21 points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointOrder {
    /// 16 MANO joints, then tips thumb, index, middle, ring, pinky.
    Mano,
    /// Ego-Exo4D (= OpenPose) order.
    EgoExo4d,
}

/// Reorders "MANO + tips" keypoints into Ego-Exo4D order.
pub fn mano_to_egoexo4d<T: Copy>(mano: &[T; NUM_KEYPOINTS]) -> [T; NUM_KEYPOINTS] {
    std::array::from_fn(|i| mano[MANO_INDEX_OF_EGOEXO4D[i]])
}

/// Reorders Ego-Exo4D keypoints into "MANO + tips" order.
pub fn egoexo4d_to_mano<T: Copy>(egoexo: &[T; NUM_KEYPOINTS]) -> [T; NUM_KEYPOINTS] {
    std::array::from_fn(|i| egoexo[EGOEXO4D_INDEX_OF_MANO[i]])
}

/// Reorders keypoints from `from` to "MANO + tips" order.
pub fn to_mano_order<T: Copy>(points: &[T; NUM_KEYPOINTS], from: KeypointOrder) -> [T; NUM_KEYPOINTS] {
    match from {
        KeypointOrder::Mano => *points,
        KeypointOrder::EgoExo4d => egoexo4d_to_mano(points),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn orders_are_inverse_and_match_names() {
        let ids: [usize; NUM_KEYPOINTS] = std::array::from_fn(|i| i);
        assert_eq!(egoexo4d_to_mano(&mano_to_egoexo4d(&ids)), ids);
        assert_eq!(mano_to_egoexo4d(&egoexo4d_to_mano(&ids)), ids);
        let names = mano_to_egoexo4d(&MANO_KEYPOINT_NAMES);
        // Same finger in both names, and tips map to `_4`.
        for (e, m) in EGOEXO4D_NAMES.iter().zip(names) {
            let finger = e.split('_').next().unwrap_or("");
            assert!(m.starts_with(finger), "{e} ↔ {m}");
            assert_eq!(e.ends_with("_4"), m.ends_with("_tip"), "{e} ↔ {m}");
        }
        assert_eq!(names[9], "middle1");
        assert_eq!(names[17], "pinky1");
        assert_eq!(names[13], "ring1");
    }
}
