//! `data.yaml`, the ultralytics dataset description: `path` (dataset root; relative to the
//! yaml file's folder), `train`/`val`/`test` (each an image folder, a list file of image
//! paths, or a list of those; relative to `path`), and `names` (a map `{0: apple}` or a
//! list `[apple]`).

use crate::dataset::{Dataset, LoadOptions, load_yolo_split};
use crate::report::CheckReport;
use anyhow::{Context, Result, bail};
use serde_norway::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A parsed `data.yaml`, with every path resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct DataConfig {
    /// The yaml file itself.
    pub yaml: PathBuf,
    /// Dataset root (`path`), made absolute-or-relative like the yaml's own path.
    pub root: PathBuf,
    /// Split name to its sources (folders or list files), resolved against `root`.
    pub splits: BTreeMap<String, Vec<PathBuf>>,
    /// Class names, index = class id.
    pub class_names: Vec<String>,
    /// How splits are loaded (check tolerances, cache).
    pub options: LoadOptions,
}

impl DataConfig {
    /// Reads and resolves a `data.yaml`. Errors name the file (and the line for yaml syntax).
    pub fn from_yaml(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read dataset file {}", path.display()))?;
        Self::from_yaml_str(&text, path)
    }

    /// Parses yaml `text` as if read from `yaml_path` (which anchors relative paths).
    pub fn from_yaml_str(text: &str, yaml_path: &Path) -> Result<Self> {
        let show = yaml_path.display();
        let doc: Value =
            serde_norway::from_str(text).with_context(|| format!("{show}: invalid YAML"))?;
        let map = match &doc {
            Value::Mapping(m) => m,
            _ => bail!("{show}: expected a mapping with `path`, `train`, `val`, `names`"),
        };
        let get = |k: &str| map.get(Value::String(k.to_string()));
        let yaml_dir = yaml_path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let yaml_dir = if yaml_dir.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            yaml_dir
        };
        let root = match get("path") {
            None | Some(Value::Null) => yaml_dir.clone(),
            Some(Value::String(p)) => {
                let p = PathBuf::from(p);
                if p.is_absolute() { p } else { yaml_dir.join(p) }
            }
            Some(other) => bail!("{show}: `path` must be a string, found {}", kind(other)),
        };
        let mut splits = BTreeMap::new();
        for key in ["train", "val", "test"] {
            let sources: Vec<String> = match get(key) {
                None | Some(Value::Null) => continue,
                Some(Value::String(s)) if s.trim().is_empty() => continue,
                Some(Value::String(s)) => vec![s.clone()],
                Some(Value::Sequence(items)) => items
                    .iter()
                    .map(|v| match v {
                        Value::String(s) => Ok(s.clone()),
                        other => bail!(
                            "{show}: `{key}` entries must be strings, found {}",
                            kind(other)
                        ),
                    })
                    .collect::<Result<_>>()?,
                Some(other) => bail!(
                    "{show}: `{key}` must be a folder, list file or list of them, found {}",
                    kind(other)
                ),
            };
            let resolved = sources
                .iter()
                .map(|s| {
                    let p = PathBuf::from(s);
                    if p.is_absolute() { p } else { root.join(p) }
                })
                .collect();
            splits.insert(key.to_string(), resolved);
        }
        let class_names = parse_names(get("names"), &show.to_string())?;
        if let Some(nc) = get("nc") {
            let nc = nc
                .as_u64()
                .with_context(|| format!("{show}: `nc` must be a non-negative integer"))?;
            if nc as usize != class_names.len() {
                bail!(
                    "{show}: `nc` is {nc} but `names` lists {} classes",
                    class_names.len()
                );
            }
        }
        if splits.is_empty() {
            bail!("{show}: no `train`, `val` or `test` split");
        }
        Ok(Self {
            yaml: yaml_path.to_path_buf(),
            root,
            splits,
            class_names,
            options: LoadOptions::default(),
        })
    }

    /// Names of the splits present, e.g. `["test", "train", "val"]`.
    pub fn split_names(&self) -> Vec<&str> {
        self.splits.keys().map(String::as_str).collect()
    }

    /// Loads and checks one split with `self.options`.
    pub fn split(&self, name: &str) -> Result<(Dataset, CheckReport)> {
        self.split_with(name, &self.options)
    }

    /// Loads and checks one split with the given options.
    pub fn split_with(&self, name: &str, options: &LoadOptions) -> Result<(Dataset, CheckReport)> {
        let sources = self.splits.get(name).with_context(|| {
            format!(
                "{}: no split `{name}` (has {})",
                self.yaml.display(),
                self.split_names().join(", ")
            )
        })?;
        load_yolo_split(name, sources, &self.root, &self.class_names, options)
            .with_context(|| format!("{}: split `{name}`", self.yaml.display()))
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "nothing",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Sequence(_) => "a list",
        Value::Mapping(_) => "a mapping",
        Value::Tagged(_) => "a tagged value",
    }
}

/// `names: {0: a, 1: b}` or `names: [a, b]`; ids must be 0..n-1 without gaps.
fn parse_names(v: Option<&Value>, show: &str) -> Result<Vec<String>> {
    let name_of = |v: &Value| -> Result<String> {
        match v {
            Value::String(s) => Ok(s.clone()),
            Value::Number(n) => Ok(n.to_string()),
            Value::Bool(b) => Ok(b.to_string()),
            other => bail!("{show}: class names must be strings, found {}", kind(other)),
        }
    };
    match v {
        None | Some(Value::Null) => bail!("{show}: missing `names` (class names)"),
        Some(Value::Sequence(items)) => items.iter().map(name_of).collect(),
        Some(Value::Mapping(m)) => {
            let mut by_id = BTreeMap::new();
            for (k, v) in m {
                let id = match k {
                    Value::Number(n) => n.as_u64(),
                    Value::String(s) => s.trim().parse::<u64>().ok(),
                    _ => None,
                }
                .with_context(|| format!("{show}: `names` key {k:?} is not a class id"))?;
                if by_id.insert(id, name_of(v)?).is_some() {
                    bail!("{show}: class id {id} named twice");
                }
            }
            for (i, id) in by_id.keys().enumerate() {
                if *id != i as u64 {
                    bail!(
                        "{show}: class ids in `names` must be 0..{} without gaps, missing {i}",
                        by_id.len() - 1
                    );
                }
            }
            Ok(by_id.into_values().collect())
        }
        Some(other) => bail!(
            "{show}: `names` must be a mapping or a list, found {}",
            kind(other)
        ),
    }
}

/// Writes a `data.yaml` with `path: .`, the given split list files (relative to the yaml's
/// folder) and `names` as a map `{0: name}`.
pub fn write_data_yaml(
    path: &Path,
    splits: &[(&str, &str)],
    class_names: &[String],
    comment: &str,
) -> Result<()> {
    let mut m = serde_norway::Mapping::new();
    m.insert("path".into(), ".".into());
    for (k, v) in splits {
        m.insert((*k).into(), (*v).into());
    }
    let mut names = serde_norway::Mapping::new();
    for (i, n) in class_names.iter().enumerate() {
        names.insert(Value::Number((i as u64).into()), n.as_str().into());
    }
    m.insert("names".into(), Value::Mapping(names));
    let mut text = String::new();
    for line in comment.lines() {
        text.push_str(&format!("# {line}\n"));
    }
    text.push_str(&serde_norway::to_string(&Value::Mapping(m))?);
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_as_map_or_list_and_relative_path() {
        let c = DataConfig::from_yaml_str(
            "path: ds\ntrain: train.txt\nval: [a, b]\nnames:\n  0: apple\n  1: pear\n",
            Path::new("/x/y/data.yaml"),
        )
        .unwrap();
        assert_eq!(c.root, PathBuf::from("/x/y/ds"));
        assert_eq!(c.class_names, vec!["apple", "pear"]);
        assert_eq!(c.splits["train"], vec![PathBuf::from("/x/y/ds/train.txt")]);
        assert_eq!(c.splits["val"].len(), 2);
        assert!(!c.splits.contains_key("test"));
        let c = DataConfig::from_yaml_str(
            "train: /abs/imgs\nnames: [a, b, c]\nnc: 3\n",
            Path::new("d/data.yaml"),
        )
        .unwrap();
        assert_eq!(c.root, PathBuf::from("d"));
        assert_eq!(c.splits["train"], vec![PathBuf::from("/abs/imgs")]);
        assert_eq!(c.class_names.len(), 3);
    }

    #[test]
    fn bad_yaml_is_a_clear_error() {
        let cases = [
            ("train: a\nnames: [a\n", "invalid YAML"),
            ("train: a\n", "missing `names`"),
            ("train: a\nnames: {0: a, 2: b}\n", "without gaps"),
            ("train: a\nnames: [a]\nnc: 2\n", "`nc` is 2"),
            ("names: [a]\n", "no `train`"),
            ("- a\n- b\n", "expected a mapping"),
            ("train: 5\nnames: [a]\n", "must be a folder"),
        ];
        for (text, want) in cases {
            let e = DataConfig::from_yaml_str(text, Path::new("/d/data.yaml")).unwrap_err();
            let msg = format!("{e:#}");
            assert!(
                msg.contains(want) && msg.contains("/d/data.yaml"),
                "{text:?}: {msg}"
            );
        }
        let e = DataConfig::from_yaml_str("train: a\nnames: [a\n", Path::new("/d/data.yaml"))
            .unwrap_err();
        assert!(format!("{e:#}").contains("line"), "{e:#}");
    }

    #[test]
    fn written_yaml_reads_back() {
        let d = std::env::temp_dir().join(format!("citrus-yaml-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("data.yaml");
        write_data_yaml(
            &p,
            &[("train", "train.txt"), ("val", "val.txt")],
            &["citrus".into(), "a: b".into()],
            "synthetic\norchard",
        )
        .unwrap();
        let c = DataConfig::from_yaml(&p).unwrap();
        assert_eq!(c.class_names, vec!["citrus", "a: b"]);
        assert_eq!(c.root, d.join("."));
        assert_eq!(c.splits["val"], vec![d.join("./val.txt")]);
        let _ = std::fs::remove_dir_all(&d);
    }
}
