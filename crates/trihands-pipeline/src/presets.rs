//! Named policy configurations a stage config can refer to.

use serde::{Deserialize, Serialize};
use trihands_policy::PolicyConfig;
use trihands_policy::config::{EgoBridgeConfig, Variant};

/// A named policy architecture.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyPreset {
    /// The test-size configuration (224² ego images, 9-D actions): [`PolicyConfig::tiny`].
    Tiny,
    /// The paper's ≈ 850 M-parameter configuration: [`PolicyConfig::paper`].
    Paper,
    /// The demo's configuration ([`demo_policy_config`]): tiny at 32² ego and 16² wrist images, 10-D actions.
    #[default]
    Demo,
}

impl PolicyPreset {
    /// The configuration.
    pub fn config(self) -> PolicyConfig {
        match self {
            Self::Tiny => PolicyConfig::tiny(),
            Self::Paper => PolicyConfig::paper(),
            Self::Demo => demo_policy_config(),
        }
    }
}

/// How the embodiments share the network (the paper's design and its baselines).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VariantName {
    /// Embodiment-specific encoders and decoders (the paper's).
    #[default]
    Separate,
    /// One shared encoder/decoder set (pi0-style).
    Shared,
    /// One attention-pooled vision token.
    Cls,
    /// EgoBridge latent alignment (default settings).
    Egobridge,
}

impl VariantName {
    /// The policy variant.
    pub fn variant(self) -> Variant {
        match self {
            Self::Separate => Variant::Separate,
            Self::Shared => Variant::SharedHeads,
            Self::Cls => Variant::ClsToken,
            Self::Egobridge => Variant::EgoBridge(EgoBridgeConfig::default()),
        }
    }
}

/// The demo's policy: the tiny test configuration with 32² ego and 16² wrist images and 10-D actions
/// (xyz, 6-D rotation, grasp) for both embodiments, blind to the proprioceptive pose.
pub fn demo_policy_config() -> PolicyConfig {
    let mut c = PolicyConfig::tiny();
    c.vision.image_size = 32;
    c.vision.patch_size = 8;
    c.wrist_image_size = 16;
    c.human.action_dim = 10;
    c.human.proprio_dim = 10;
    c.robot.action_dim = 10;
    c.robot.proprio_dim = 10;
    // Augmentation stays off: at 32² a random crop moves the 2-px cube by centimetres (see ARCHITECTURE).
    c.augment = None;
    // The model sees only the gripper opening (feature 9) of the proprioception: with the pose visible it
    // learned "move to where the cube usually is" instead of looking (ARCHITECTURE, "The diagnosis ladder").
    c.masked_proprio = (0..9).collect();
    // 25 of each 30-step chunk run open loop before the next policy call (the paper runs 15): chosen on the
    // checkpoints of an earlier run, where re-planning more often made the flow policy stall (ARCHITECTURE).
    c.execute = 25;
    c
}
