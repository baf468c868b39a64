//! The 21-joint hand layout of Ego-Exo4D (egopose order) and the two hands.

use serde::{Deserialize, Serialize};

/// Joints per hand.
pub const NUM_JOINTS: usize = 21;

/// Joint names in Ego-Exo4D egopose order: 0 wrist, 1–4 thumb, 5–8 index, 9–12 middle, 13–16 ring,
/// 17–20 pinky; 1 is next to the palm, 4 the fingertip (cameras.md §4.5). Prefix with `right_`/`left_`
/// for the annotation keys.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "wrist", "thumb_1", "thumb_2", "thumb_3", "thumb_4", "index_1", "index_2", "index_3", "index_4", "middle_1",
    "middle_2", "middle_3", "middle_4", "ring_1", "ring_2", "ring_3", "ring_4", "pinky_1", "pinky_2", "pinky_3",
    "pinky_4",
];

/// Parent of each joint in the kinematic tree (`None` for the wrist): wrist→{1,5,9,13,17}, k→k+1 within a finger.
pub const JOINT_PARENTS: [Option<usize>; NUM_JOINTS] = [
    None,
    Some(0),
    Some(1),
    Some(2),
    Some(3),
    Some(0),
    Some(5),
    Some(6),
    Some(7),
    Some(0),
    Some(9),
    Some(10),
    Some(11),
    Some(0),
    Some(13),
    Some(14),
    Some(15),
    Some(0),
    Some(17),
    Some(18),
    Some(19),
];

/// Left or right hand. Arrays indexed by hand use [`Hand::index`]: right = 0, left = 1 (egopose puts the
/// right hand first).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Hand {
    /// The right hand (index 0).
    Right,
    /// The left hand (index 1).
    Left,
}

impl Hand {
    /// Both hands, in index order.
    pub const BOTH: [Hand; 2] = [Hand::Right, Hand::Left];

    /// 0 for right, 1 for left.
    pub fn index(self) -> usize {
        match self {
            Hand::Right => 0,
            Hand::Left => 1,
        }
    }

    /// `"right"` or `"left"`.
    pub fn name(self) -> &'static str {
        match self {
            Hand::Right => "right",
            Hand::Left => "left",
        }
    }

    /// Parses `"right"`/`"left"` (case-insensitive).
    pub fn parse(s: &str) -> Option<Hand> {
        match s.to_ascii_lowercase().as_str() {
            "right" => Some(Hand::Right),
            "left" => Some(Hand::Left),
            _ => None,
        }
    }
}

/// Index of a joint name without hand prefix (`"index_3"` → 7).
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|n| *n == name)
}

/// Splits an Ego-Exo4D joint key such as `"right_index_3"` into its hand and joint index.
pub fn parse_joint_key(key: &str) -> Option<(Hand, usize)> {
    let (hand, rest) = key.split_once('_')?;
    Some((Hand::parse(hand)?, joint_index(rest)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_keys_round_trip() {
        for hand in Hand::BOTH {
            for (j, name) in JOINT_NAMES.iter().enumerate() {
                assert_eq!(parse_joint_key(&format!("{}_{name}", hand.name())), Some((hand, j)));
            }
        }
        assert_eq!(parse_joint_key("right_index_5"), None);
        assert_eq!(parse_joint_key("middle_wrist"), None);
        for (j, p) in JOINT_PARENTS.iter().enumerate() {
            assert!(p.is_none_or(|p| p < j));
        }
    }
}
