//! Which part of RDD a run trains (the paper trains in two stages, section 3.4).
use std::fmt;
use std::str::FromStr;

/// Prefix of the descriptor branch's state_dict names.
pub const DESCRIPTOR_PREFIX: &str = "descriptor.";
/// Prefix of the keypoint branch's state_dict names (the reference calls it `detector`).
pub const KEYPOINT_PREFIX: &str = "detector.";

/// A training stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Stage {
    /// Stage 1: the descriptor branch (descriptor and matchability losses).
    #[default]
    Descriptor,
    /// Stage 2: the keypoint branch, the descriptor branch frozen
    /// (reprojection, reliability and dispersity peak losses).
    Keypoint,
    /// Both stages at once: `L_D + L_K` in one step, `L_K` seeing the
    /// descriptor outputs detached, so that each branch gets exactly its own
    /// stage's gradient (one run instead of two on a small machine).
    Both,
}

impl Stage {
    /// Whether the state_dict tensor `name` is trained in this stage.
    pub fn trains(&self, name: &str) -> bool {
        match self {
            Stage::Descriptor => name.starts_with(DESCRIPTOR_PREFIX),
            Stage::Keypoint => name.starts_with(KEYPOINT_PREFIX),
            Stage::Both => name.starts_with(DESCRIPTOR_PREFIX) || name.starts_with(KEYPOINT_PREFIX),
        }
    }

    /// Whether the stage-1 losses are computed.
    pub fn has_descriptor_loss(&self) -> bool {
        matches!(self, Stage::Descriptor | Stage::Both)
    }

    /// Whether the stage-2 losses are computed.
    pub fn has_keypoint_loss(&self) -> bool {
        matches!(self, Stage::Keypoint | Stage::Both)
    }
}

impl fmt::Display for Stage {
    /// `1`, `2` or `both`: the `--stage` values, also stored in checkpoints.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Stage::Descriptor => "1",
            Stage::Keypoint => "2",
            Stage::Both => "both",
        })
    }
}

impl FromStr for Stage {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "1" => Ok(Stage::Descriptor),
            "2" => Ok(Stage::Keypoint),
            "both" => Ok(Stage::Both),
            other => Err(format!("stage `{other}`: expected 1, 2 or both")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stages_train_their_branches_and_round_trip_as_text() {
        assert!(Stage::Descriptor.trains("descriptor.encoder.x") && !Stage::Descriptor.trains("detector.block1.conv1.weight"));
        assert!(Stage::Keypoint.trains("detector.block1.conv1.weight") && !Stage::Keypoint.trains("descriptor.encoder.x"));
        assert!(Stage::Both.trains("detector.a") && Stage::Both.trains("descriptor.a"));
        for s in [Stage::Descriptor, Stage::Keypoint, Stage::Both] {
            assert_eq!(s.to_string().parse::<Stage>(), Ok(s));
        }
        assert!("3".parse::<Stage>().is_err());
    }
}
