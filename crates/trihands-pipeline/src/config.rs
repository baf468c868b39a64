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
