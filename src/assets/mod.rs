//! Objects: parametric definitions in `assets/objects/*.toml` that generate a
//! render mesh and a collision shape (a set of convex parts), and the library
//! that finds them by name. Users add objects by writing files, not code.

pub mod mesh;
mod objects;

pub use objects::{
    Category, CollisionPart, ConvexShape, Material, ObjectDef, ObjectLibrary, ShapeDef,
};

use std::path::PathBuf;

/// An error in a configuration file (scene, object, rig), naming the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("unknown object `{name}`; known objects: {}", known.join(", "))]
    UnknownObject { name: String, known: Vec<String> },
}

impl ConfigError {
    pub fn invalid(path: impl Into<PathBuf>, message: impl Into<String>) -> Self {
        ConfigError::Invalid {
            path: path.into(),
            message: message.into(),
        }
    }
}

/// Parses TOML into `T`, with the file named in any error (toml's messages
/// carry the line, column and field).
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    path: &std::path::Path,
) -> Result<T, ConfigError> {
    toml::from_str(text)
        .map_err(|e| ConfigError::invalid(path, e.to_string().trim_end().to_owned()))
}
