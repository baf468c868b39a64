//! Temporal gap filling (Algorithm 1, stage 4): per hand and per joint, a run of missing frames between two
//! frames that have the joint is filled by linear interpolation when the run is at most `max_gap` frames long
//! (12 by default: 0.4 s at 30 fps). Longer runs, and runs at the start or end of the take, stay missing.
//!
//! Gap length is measured in frame numbers: between valid frames a and b, the gap is b − a − 1 frames. Only
//! frames present in the input sequence are filled (a take whose annotations skip frame numbers does not
//! gain frames), and the interpolation weight uses frame numbers, so unevenly sampled frames interpolate
//! correctly.

use nalgebra::Vector3;

/// Default longest gap that is filled (frames).
pub const DEFAULT_MAX_GAP: usize = 12;

/// Fills gaps of one joint's track in place; returns which entries were filled.
///
/// `frames[i]` is the frame number of `track[i]`; frames must increase strictly (otherwise nothing is filled).
pub fn fill_gaps(frames: &[u64], track: &mut [Option<Vector3<f64>>], max_gap: usize) -> Vec<bool> {
    let n = track.len().min(frames.len());
    let mut filled = vec![false; track.len()];
    if frames.windows(2).take(n.saturating_sub(1)).any(|w| w[1] <= w[0]) {
        return filled;
    }
    let mut last: Option<usize> = None;
    for i in 0..n {
        if track[i].is_none() {
            continue;
        }
        if let Some(a) = last
            && i > a + 1
        {
            let (fa, fb) = (frames[a], frames[i]);
            let gap = fb - fa - 1;
            if gap as usize <= max_gap
                && let (Some(pa), Some(pb)) = (track[a], track[i])
            {
                for k in (a + 1)..i {
                    let t = (frames[k] - fa) as f64 / (fb - fa) as f64;
                    track[k] = Some(pa + (pb - pa) * t);
                    filled[k] = true;
                }
            }
        }
        last = Some(i);
    }
    filled
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track_with_gap(len: usize, gap_start: usize, gap: usize) -> (Vec<u64>, Vec<Option<Vector3<f64>>>) {
        let frames: Vec<u64> = (0..len as u64).collect();
        let track = (0..len)
            .map(|i| (i < gap_start || i >= gap_start + gap).then(|| Vector3::new(i as f64, 2.0 * i as f64, -1.0)))
            .collect();
        (frames, track)
    }

    #[test]
    fn gaps_of_1_and_12_are_filled_linearly_13_is_not() {
        for (gap, expect_filled) in [(1, true), (12, true), (13, false)] {
            let (frames, mut track) = track_with_gap(40, 10, gap);
            let filled = fill_gaps(&frames, &mut track, DEFAULT_MAX_GAP);
            for i in 0..40 {
                let in_gap = (10..10 + gap).contains(&i);
                assert_eq!(filled[i], in_gap && expect_filled, "gap {gap} frame {i}");
                if in_gap && !expect_filled {
                    assert!(track[i].is_none());
                } else {
                    let p = track[i].expect("present");
                    assert!((p - Vector3::new(i as f64, 2.0 * i as f64, -1.0)).norm() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn edges_and_uneven_frames() {
        let frames = [0, 1, 2, 5, 6];
        let mut track = vec![None, Some(Vector3::zeros()), None, Some(Vector3::new(3.0, 0.0, 0.0)), None];
        let filled = fill_gaps(&frames, &mut track, 12);
        assert_eq!(filled, vec![false, false, true, false, false]);
        // Frame 2 lies a quarter of the way from frame 1 to frame 5.
        assert!((track[2].unwrap().x - 0.75).abs() < 1e-12);
        assert!(track[0].is_none() && track[4].is_none());
        // A gap in frame numbers (frames 1..=14: one present but dropped, 13 absent) counts as 14 missing frames.
        let frames = [0, 1, 15];
        let mut track = vec![Some(Vector3::zeros()), None, Some(Vector3::zeros())];
        assert_eq!(fill_gaps(&frames, &mut track, 12), vec![false; 3]);
        let mut bad = vec![Some(Vector3::zeros()), None, Some(Vector3::zeros())];
        assert_eq!(fill_gaps(&[0, 2, 1], &mut bad, 12), vec![false; 3]);
    }
}
