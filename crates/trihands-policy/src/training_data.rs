//! What a checkpoint was trained on: for every training set, the columns that fed the policy and the set's
//! own normaliser. A checkpoint trained from training sets carries it ([`DATA_FILE`], checksummed like
//! the weights), so whoever runs the policy encodes observations and decodes chunks exactly as training
//! encoded them — in the robot's own units, without the training sets at hand.

use serde::{Deserialize, Serialize};
use trihands_dataset::Normalizer;
use trihands_dataset::action::ActionSpace;

use crate::config::Embodiment;
use crate::data::SourceConfig;
use crate::error::{PolicyError, Result};

/// Checkpoint file holding a [`TrainingData`] (optional: checkpoints of the synthetic task have none).
pub const DATA_FILE: &str = "training_data.json";

/// One training set of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingSetInfo {
    /// Where it was read from (as given to the trainer).
    pub path: String,
    /// Which columns fed the policy.
    pub source: SourceConfig,
    /// How its actions encode a camera-frame tool pose and grasp.
    pub space: ActionSpace,
    /// The set's action normaliser (per-dataset mean-centring and ±1 scaling; rotations untouched).
    pub normalizer: Normalizer,
    /// Samples the policy trained on (after the percentile filter and the validation hold-out).
    pub samples: usize,
    /// Samples dropped by the percentile filter.
    pub dropped: usize,
}

/// Every training set of a run, per embodiment.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TrainingData {
    /// Robot training sets, in the order given.
    pub robot: Vec<TrainingSetInfo>,
    /// Human training sets, in the order given (empty for robot-only runs).
    pub human: Vec<TrainingSetInfo>,
}

impl TrainingData {
    /// The sets of one embodiment.
    pub fn sets(&self, embodiment: Embodiment) -> &[TrainingSetInfo] {
        match embodiment {
            Embodiment::Robot => &self.robot,
            Embodiment::Human => &self.human,
        }
    }

    /// Set `index` of `embodiment`, or a clear error naming how many there are.
    pub fn set(&self, embodiment: Embodiment, index: usize) -> Result<&TrainingSetInfo> {
        let sets = self.sets(embodiment);
        sets.get(index).ok_or_else(|| {
            PolicyError::Config(format!(
                "the checkpoint was trained on {} {} training set(s); there is no set {index}",
                sets.len(),
                embodiment.name()
            ))
        })
    }
}
