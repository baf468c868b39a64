//! Stage config files: JSON or TOML (by extension), every field optional (defaults fill the rest),
//! unknown fields refused; and the full default config written out for `--print-config`.

use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::error::{PipelineError, Result};

/// A config file's syntax.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigFormat {
    /// JSON (`.json`).
    Json,
    /// TOML (`.toml`).
    Toml,
}

impl ConfigFormat {
    /// The format called `name` (`json` or `toml`, any case), as a `--print-config FORMAT` flag names it.
    pub fn named(name: &str) -> Result<Self> {
        match name.to_ascii_lowercase().as_str() {
            "json" => Ok(Self::Json),
            "toml" => Ok(Self::Toml),
            _ => Err(PipelineError::InvalidConfig(format!("config format `{name}`: use json or toml"))),
        }
    }

    /// The format a file's extension names (`.toml` is TOML, anything else JSON).
    pub fn of(path: &Path) -> Self {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("toml") => Self::Toml,
            _ => Self::Json,
        }
    }
}

/// Reads a stage config; parse errors name the file with the parser's line and column.
pub fn load<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| PipelineError::io(path, e))?;
    parse(&text, ConfigFormat::of(path)).map_err(|message| PipelineError::Config { path: path.into(), message })
}

/// Parses a stage config from text.
pub fn parse<T: DeserializeOwned>(text: &str, format: ConfigFormat) -> std::result::Result<T, String> {
    match format {
        ConfigFormat::Json => serde_json::from_str(text).map_err(|e| e.to_string()),
        ConfigFormat::Toml => toml::from_str(text).map_err(|e| e.to_string()),
    }
}

/// A config written out in full (what `--print-config` prints).
pub fn render<T: Serialize>(config: &T, format: ConfigFormat) -> Result<String> {
    match format {
        ConfigFormat::Json => serde_json::to_string_pretty(config)
            .map(|s| s + "\n")
            .map_err(|e| PipelineError::InvalidConfig(e.to_string())),
        ConfigFormat::Toml => toml::to_string_pretty(config).map_err(|e| PipelineError::InvalidConfig(e.to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::FitStageConfig;
    use crate::human::HumanBuildConfig;
    use crate::robot_import::RobotImportStageConfig;

    /// Every default survives render → parse in both formats.
    fn round_trips<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug + Default>() {
        let c = T::default();
        for format in [ConfigFormat::Json, ConfigFormat::Toml] {
            let text = render(&c, format).unwrap();
            assert_eq!(parse::<T>(&text, format).unwrap(), c, "{format:?}:\n{text}");
        }
    }

    #[test]
    fn stage_configs_round_trip_and_partial_files_keep_the_defaults() {
        round_trips::<FitStageConfig>();
        round_trips::<RobotImportStageConfig>();
        round_trips::<HumanBuildConfig>();

        let fit: FitStageConfig =
            parse("min_joints = 9\n[ik]\nmax_iterations = 7\n[sequence]\n", ConfigFormat::Toml).unwrap();
        assert_eq!((fit.min_joints, fit.ik.max_iterations), (9, 7));
        assert_eq!(fit.ik.pose_prior_weight, FitStageConfig::default().ik.pose_prior_weight);
        assert_eq!(fit.sequence, Some(trihands_mano::SequenceOptions::default()), "an empty [sequence] turns it on");

        let robot: RobotImportStageConfig = parse(
            r#"{"build": {"chunk": {"horizon": 12}}, "import": {"carry": ["observation.images.head"]}}"#,
            ConfigFormat::Json,
        )
        .unwrap();
        assert_eq!(robot.build.chunk.horizon, 12);
        assert_eq!(robot.import.pose_key, "action");
        assert_eq!(robot.import.carry, ["observation.images.head"]);

        let err = parse::<FitStageConfig>("[ik]\nmax_iteration = 7\n", ConfigFormat::Toml).unwrap_err();
        assert!(err.contains("max_iteration"), "{err}");
        // A joint-space source must name its zero convention: there is no safe default.
        let err = parse::<RobotImportStageConfig>(
            r#"{"joint_space": {"joints_key": "action", "base_from_camera": "cam.json"}}"#,
            ConfigFormat::Json,
        )
        .unwrap_err();
        assert!(err.contains("zero"), "{err}");
        assert!(ConfigFormat::named("yaml").is_err());
        assert_eq!(ConfigFormat::named("TOML").unwrap(), ConfigFormat::Toml);
    }
}
