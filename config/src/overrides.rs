//! The one `key=value` override parser for every config struct: `learner --set a.b=v` over the
//! run config and `models pretrain --wm key=v` over the world model's config both go through
//! [`apply_override`]. Overrides are applied to the serialised tree before it is deserialised, so
//! an unknown key or a value of the wrong type is an error naming the key, never ignored (every
//! config struct also denies unknown fields).

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Why an override could not be applied.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum OverrideError {
    #[error("override {0:?} is not of the form key=value (or section.key=value)")]
    NotKeyValue(String),
    #[error("override {key}: {why}")]
    Path { key: String, why: String },
    #[error("invalid configuration: {0}")]
    Invalid(String),
}

/// Applies `a.b.c=value` to `tree`: `value` is parsed as a TOML value (`3`, `0.5`, `true`,
/// `"text"`, `[1, 2]`), else taken as a bare string. The key must already exist.
pub fn apply_override(tree: &mut toml::Value, o: &str) -> Result<(), OverrideError> {
    let (key, raw) = o.split_once('=').ok_or_else(|| OverrideError::NotKeyValue(o.into()))?;
    let key = key.trim();
    if key.is_empty() {
        return Err(OverrideError::NotKeyValue(o.into()));
    }
    let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let parts: Vec<&str> = key.split('.').collect();
    let mut node = tree;
    for (i, part) in parts.iter().enumerate() {
        let table = node.as_table_mut().ok_or_else(|| OverrideError::Path {
            key: key.into(),
            why: format!("{} is not a section", parts[..i].join(".")),
        })?;
        if i + 1 == parts.len() {
            if !table.contains_key(*part) {
                let known: Vec<&str> = table.keys().map(String::as_str).collect();
                return Err(OverrideError::Path {
                    key: key.into(),
                    why: format!("no such key (keys here: {})", known.join(", ")),
                });
            }
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .get_mut(*part)
            .ok_or_else(|| OverrideError::Path { key: key.into(), why: format!("no section {part}") })?;
    }
    unreachable!("split yields at least one part")
}

/// `value` with every override applied.
pub fn with_overrides<T: Serialize + DeserializeOwned>(
    value: &T,
    overrides: &[String],
) -> Result<T, OverrideError> {
    let mut tree = toml::Value::try_from(value).map_err(|e| OverrideError::Invalid(e.to_string()))?;
    for o in overrides {
        apply_override(&mut tree, o)?;
    }
    tree.try_into().map_err(|e: toml::de::Error| OverrideError::Invalid(e.message().to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Inner {
        rate: f64,
        name: String,
    }

    #[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Outer {
        steps: u64,
        inner: Inner,
    }

    #[test]
    fn overrides_apply_by_path_and_typos_are_errors() {
        let v = Outer { steps: 1, inner: Inner { rate: 0.5, name: "a".into() } };
        let got = with_overrides(&v, &["steps=7".into(), "inner.rate=0.25".into(), "inner.name=bee".into()])
            .unwrap();
        assert_eq!(got, Outer { steps: 7, inner: Inner { rate: 0.25, name: "bee".into() } });
        let e = with_overrides(&v, &["inner.rat=1".into()]).unwrap_err().to_string();
        assert!(e.contains("inner.rat") && e.contains("no such key") && e.contains("rate"), "{e}");
        let e = with_overrides(&v, &["steps=\"x\"".into()]).unwrap_err().to_string();
        assert!(e.contains("invalid"), "{e}");
        let e = with_overrides(&v, &["steps.x=1".into()]).unwrap_err().to_string();
        assert!(e.contains("not a section"), "{e}");
        assert!(matches!(with_overrides(&v, &["nokey".into()]), Err(OverrideError::NotKeyValue(_))));
    }
}
