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
/// carry the line, column and field). TOML's `nan` and `inf` are refused, naming the
/// field: no length, angle, pose or rate of these files may be one, and a NaN passes
/// every comparison a range check makes.
pub fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    path: &std::path::Path,
) -> Result<T, ConfigError> {
    let parsed: T = toml::from_str(text)
        .map_err(|e| ConfigError::invalid(path, e.to_string().trim_end().to_owned()))?;
    if let Some((field, v)) = crate::io::non_finite_in_toml(text) {
        return Err(ConfigError::invalid(
            path,
            format!("{field} = {v}: must be a finite number"),
        ));
    }
    Ok(parsed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize)]
    #[allow(dead_code)]
    struct T {
        a: f64,
        b: Vec<f64>,
        c: Option<Inner>,
    }
    #[derive(serde::Deserialize)]
    #[allow(dead_code)]
    struct Inner {
        d: Vec<[f64; 2]>,
    }

    #[test]
    fn nan_and_inf_are_refused_naming_the_field() {
        let p = std::path::Path::new("s.toml");
        assert!(parse_toml::<T>("a = 1.0\nb = [2.0]\n[c]\nd = [[1.0, 2.0]]\n", p).is_ok());
        for (text, field) in [
            ("a = nan\nb = []", "a = NaN"),
            ("a = 1.0\nb = [0.0, -inf]", "b[1] = -inf"),
            (
                "a = 1.0\nb = []\n[c]\nd = [[1.0, 2.0], [nan, 0.0]]",
                "c.d[1][0] = NaN",
            ),
        ] {
            let e = parse_toml::<T>(text, p).err().expect("refused").to_string();
            assert!(e.contains("s.toml") && e.contains(field), "{text}: {e}");
        }
    }
}
