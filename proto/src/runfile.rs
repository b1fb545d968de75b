//! The run's TOML file as every process reads it: top-level sections checked against
//! [`ALL_SECTIONS`](crate::sections::ALL_SECTIONS), `--set section.field=value` overrides applied,
//! and one section deserialised at a time with errors that name the file, the section and the
//! field.

use serde::de::DeserializeOwned;
use std::path::Path;

/// A bad run file or override.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}: {field}: {message}")]
pub struct RunFileError {
    /// The file.
    pub file: String,
    /// Section or dotted field.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

/// A parsed run file.
#[derive(Debug, Clone)]
pub struct RunFile {
    /// Where it came from (for errors).
    pub file: String,
    /// The top-level table, overrides applied.
    pub table: toml::Table,
}

impl RunFile {
    /// Reads `path` and applies `overrides` (`section.field=value`, value in TOML syntax, or a
    /// bare string).
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, RunFileError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| RunFileError {
            file: file.clone(),
            field: "(file)".into(),
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, &file, overrides)
    }

    /// Parses TOML text; `file` names it in errors.
    pub fn parse(text: &str, file: &str, overrides: &[String]) -> Result<Self, RunFileError> {
        let error = |field: &str, message: String| RunFileError { file: file.into(), field: field.into(), message };
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| error("(syntax)", e.to_string()))?;
        for item in overrides {
            let (key, value) =
                item.split_once('=').ok_or_else(|| error(item, "override must be section.field=value".into()))?;
            let value: toml::Value = format!("v = {value}")
                .parse::<toml::Table>()
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(value.to_string()));
            let mut parts = key.trim().split('.').peekable();
            let mut node = &mut table;
            while let Some(part) = parts.next() {
                if parts.peek().is_none() {
                    node.insert(part.to_string(), value.clone());
                    break;
                }
                let entry = node.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
                node = entry.as_table_mut().ok_or_else(|| error(key, format!("`{part}` is not a section")))?;
            }
        }
        for key in table.keys() {
            if !crate::sections::ALL_SECTIONS.contains(&key.as_str()) {
                return Err(error(
                    key,
                    format!("unknown section, expected one of: {}", crate::sections::ALL_SECTIONS.join(", ")),
                ));
            }
        }
        Ok(Self { file: file.into(), table })
    }

    /// Deserialises section `name` (defaults when absent).
    pub fn section<T: DeserializeOwned + Default>(&self, name: &str) -> Result<T, RunFileError> {
        match self.table.get(name) {
            None => Ok(T::default()),
            Some(value) => T::deserialize(value.clone()).map_err(|e| RunFileError {
                file: self.file.clone(),
                field: name.into(),
                message: e.message().to_string(),
            }),
        }
    }

    /// The table back as TOML text (for parsers that take text, such as the simulator's).
    pub fn to_toml(&self) -> String {
        toml::to_string(&self.table).expect("a parsed table serialises")
    }

    /// Wraps a section's validation error with the file name.
    pub fn invalid(&self, error: crate::sections::SectionError) -> RunFileError {
        RunFileError { file: self.file.clone(), field: error.field, message: error.message }
    }
}
