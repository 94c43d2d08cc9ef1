//! `data.yaml`, the ultralytics dataset description: `path` (dataset root; relative to the
//! yaml file's folder), `train`/`val`/`test` (each an image folder, a list file of image
//! paths, or a list of those; relative to `path`), and `names` (a map `{0: apple}` or a
//! list `[apple]`).

use crate::check::LoadOptions;
use crate::dataset::load_yolo_split;
use crate::error::DatasetError;
use crate::report::CheckReport;
use crate::sample::Dataset;
use crate::textfile::read_text_within;
use citrus_core::fs::MAX_CONFIG_BYTES;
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
    /// Reads and resolves a `data.yaml` (at most `citrus_core::fs::MAX_CONFIG_BYTES`).
    /// Errors name the file (and the line for yaml syntax).
    pub fn from_yaml(path: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let path = path.as_ref();
        let text = read_text_within(path, MAX_CONFIG_BYTES)?;
        Self::from_yaml_str(&text, path)
    }

    /// Parses yaml `text` as if read from `yaml_path` (which anchors relative paths). Text
    /// nested deeper than [`MAX_YAML_DEPTH`] is refused before it is parsed.
    pub fn from_yaml_str(text: &str, yaml_path: &Path) -> Result<Self, DatasetError> {
        let bad = |m: String| DatasetError::invalid(yaml_path, m);
        check_depth(text, yaml_path)?;
        let doc: Value =
            serde_norway::from_str(text).map_err(|e| DatasetError::yaml(yaml_path, &e))?;
        let map = match &doc {
            Value::Mapping(m) => m,
            other => {
                return Err(bad(format!(
                    "expected a mapping with `path`, `train`, `val`, `names`, found {}",
                    kind(other)
                )));
            }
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
            Some(other) => {
                return Err(bad(format!(
                    "`path` must be a string, found {}",
                    kind(other)
                )));
            }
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
                        other => Err(bad(format!(
                            "`{key}` entries must be strings, found {}",
                            kind(other)
                        ))),
                    })
                    .collect::<Result<_, _>>()?,
                Some(other) => {
                    return Err(bad(format!(
                        "`{key}` must be a folder, list file or list of them, found {}",
                        kind(other)
                    )));
                }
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
        let class_names = parse_names(get("names")).map_err(bad)?;
        if let Some(nc) = get("nc") {
            let nc = nc.as_u64().ok_or_else(|| {
                bad(format!(
                    "`nc` must be a non-negative integer, found {}",
                    kind(nc)
                ))
            })?;
            if nc != class_names.len() as u64 {
                return Err(bad(format!(
                    "`nc` is {nc} but `names` lists {} classes",
                    class_names.len()
                )));
            }
        }
        if splits.is_empty() {
            return Err(bad("no `train`, `val` or `test` split".into()));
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
    pub fn split(&self, name: &str) -> Result<(Dataset, CheckReport), DatasetError> {
        self.split_with(name, &self.options)
    }

    /// Loads and checks one split with the given options.
    pub fn split_with(
        &self,
        name: &str,
        options: &LoadOptions,
    ) -> Result<(Dataset, CheckReport), DatasetError> {
        let sources = self.splits.get(name).ok_or_else(|| DatasetError::NoSplit {
            yaml: self.yaml.clone(),
            split: name.to_string(),
            available: self.split_names().iter().map(|s| s.to_string()).collect(),
        })?;
        load_yolo_split(name, sources, &self.root, &self.class_names, options).map_err(|e| {
            DatasetError::Split {
                yaml: self.yaml.clone(),
                split: name.to_string(),
                err: Box::new(e),
            }
        })
    }
}

/// Deepest nesting a data.yaml may have: flow brackets (`[`, `{`) and block levels
/// (indentation, `- ` entries) together. A data.yaml needs 3; the YAML parser's time grows
/// with the square of the depth (a 300 kB `path: [[[[...` ran for minutes), so deeper text
/// is refused by a linear scan before it is parsed.
pub const MAX_YAML_DEPTH: usize = 64;

/// Whether `c`, followed by `next`, is an indicator after which a node begins (so a quote,
/// bracket or block-scalar sign there starts one), rather than a character of a plain scalar
/// (`it's`, `foo[1]`, `a,b`); `flow`: inside brackets.
fn opens_node(c: char, next: Option<char>, flow: bool) -> bool {
    let spaced = next.is_none_or(char::is_whitespace);
    match c {
        '[' | '{' => true,
        ',' => flow,
        ':' => spaced || flow,
        '-' | '?' => spaced,
        _ => false,
    }
}

/// Refuses `text` nested deeper than [`MAX_YAML_DEPTH`], naming the line and column where
/// the limit is passed. A cheap scan, not a parser: quotes, comments and block scalars are
/// skipped so that brackets inside them do not count; it errs toward counting.
fn check_depth(text: &str, path: &Path) -> Result<(), DatasetError> {
    let too_deep = |line: usize, column: usize, what: &str| DatasetError::Syntax {
        path: path.to_path_buf(),
        line: Some(line),
        column: Some(column),
        format: "YAML",
        message: format!(
            "nested more than {MAX_YAML_DEPTH} levels deep ({what}); a data.yaml needs 3, \
             and deeper nesting is refused before parsing"
        ),
    };
    let mut flow = 0usize;
    let mut blocks: Vec<usize> = Vec::new();
    let mut base = 0usize;
    let mut quote: Option<char> = None;
    // The indentation of the line that opened a `|` or `>` block scalar.
    let mut block_scalar: Option<usize> = None;
    for (n, line) in text.lines().enumerate() {
        let indent = line.len() - line.trim_start_matches(' ').len();
        let rest = &line[indent..];
        if let Some(owner) = block_scalar {
            if rest.trim().is_empty() || indent > owner {
                continue;
            }
            block_scalar = None;
        }
        if quote.is_none() && flow == 0 && !rest.trim().is_empty() && !rest.starts_with('#') {
            while blocks.last().is_some_and(|&b| b > indent) {
                blocks.pop();
            }
            if blocks.last().is_none_or(|&b| b < indent) {
                blocks.push(indent);
            }
            // `- - - x`: each dash opens a sequence one level deeper on the same line.
            let mut dashes = 0;
            let mut r = rest;
            while let Some(t) = r.strip_prefix("- ").or_else(|| (r == "-").then_some("")) {
                dashes += 1;
                r = t.trim_start_matches(' ');
            }
            base = blocks.len() + dashes;
            if base > MAX_YAML_DEPTH {
                return Err(too_deep(n + 1, indent + 1, "indentation and `- ` entries"));
            }
        }
        // Whether a node may begin here: at the line's start, after an indicator.
        let mut at_node = true;
        let mut chars = line
            .char_indices()
            .skip_while(|(i, _)| *i < indent)
            .peekable();
        while let Some((i, c)) = chars.next() {
            if let Some(q) = quote {
                match c {
                    '\\' if q == '"' => {
                        chars.next();
                    }
                    '\'' if q == '\'' && chars.peek().is_some_and(|&(_, d)| d == '\'') => {
                        chars.next();
                    }
                    c if c == q => quote = None,
                    _ => {}
                }
                at_node = false;
                continue;
            }
            if c.is_whitespace() {
                continue;
            }
            let node = at_node;
            at_node = opens_node(c, chars.peek().map(|&(_, d)| d), flow > 0);
            match c {
                '#' if i == indent || line[..i].ends_with([' ', '\t']) => break,
                '\'' | '"' if node => quote = Some(c),
                '[' | '{' if flow > 0 || node => {
                    flow += 1;
                    if base + flow > MAX_YAML_DEPTH {
                        return Err(too_deep(
                            n + 1,
                            line[..i].chars().count() + 1,
                            "brackets `[` and `{`",
                        ));
                    }
                }
                '[' | '{' => at_node = false,
                ']' | '}' if flow > 0 => flow -= 1,
                '|' | '>' if flow == 0 && node => {
                    block_scalar = Some(indent);
                    break;
                }
                _ => {}
            }
        }
    }
    Ok(())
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

/// `names: {0: a, 1: b}` or `names: [a, b]`; ids must be 0..n-1 without gaps. The error is
/// the message (the caller names the file).
fn parse_names(v: Option<&Value>) -> Result<Vec<String>, String> {
    let name_of = |v: &Value| -> Result<String, String> {
        match v {
            Value::String(s) => Ok(s.clone()),
            Value::Number(n) => Ok(n.to_string()),
            Value::Bool(b) => Ok(b.to_string()),
            other => Err(format!(
                "class names must be strings, found {}",
                kind(other)
            )),
        }
    };
    let names: Vec<String> = match v {
        None | Some(Value::Null) => return Err("missing `names` (class names)".into()),
        Some(Value::Sequence(items)) => items.iter().map(name_of).collect::<Result<_, _>>()?,
        Some(Value::Mapping(m)) => {
            let mut by_id = BTreeMap::new();
            for (k, v) in m {
                let id = match k {
                    Value::Number(n) => n.as_u64(),
                    Value::String(s) => s.trim().parse::<u64>().ok(),
                    _ => None,
                }
                .ok_or_else(|| {
                    format!(
                        "`names` key {} is not a class id (a whole number from 0)",
                        short(k)
                    )
                })?;
                if by_id.insert(id, name_of(v)?).is_some() {
                    return Err(format!("class id {id} named twice in `names`"));
                }
            }
            for (i, id) in by_id.keys().enumerate() {
                if *id != i as u64 {
                    return Err(format!(
                        "class ids in `names` must be 0..{} without gaps, missing {i}",
                        by_id.len() - 1
                    ));
                }
            }
            by_id.into_values().collect()
        }
        Some(other) => {
            return Err(format!(
                "`names` must be a mapping or a list, found {}",
                kind(other)
            ));
        }
    };
    if names.len() as u64 > citrus_core::bounds::MAX_CLASSES {
        return Err(format!(
            "`names` lists {} classes, more than the {} a model may have",
            names.len(),
            citrus_core::bounds::MAX_CLASSES
        ));
    }
    Ok(names)
}

/// A YAML value in a message: its text when short, else its kind.
fn short(v: &Value) -> String {
    match serde_norway::to_string(v) {
        Ok(t) if t.trim().len() <= 40 => t.trim().to_string(),
        _ => kind(v).to_string(),
    }
}

/// Writes a `data.yaml` with `path: .`, the given split list files (relative to the yaml's
/// folder) and `names` as a map `{0: name}`.
pub fn write_data_yaml(
    path: &Path,
    splits: &[(&str, &str)],
    class_names: &[String],
    comment: &str,
) -> Result<(), DatasetError> {
    let text = data_yaml_text(path, splits, class_names, comment)?;
    citrus_core::fs::write_atomic(path, text.as_bytes()).map_err(|e| DatasetError::output(path, e))
}

/// The text [`write_data_yaml`] writes to `path`.
pub(crate) fn data_yaml_text(
    path: &Path,
    splits: &[(&str, &str)],
    class_names: &[String],
    comment: &str,
) -> Result<String, DatasetError> {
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
    text.push_str(
        &serde_norway::to_string(&Value::Mapping(m)).map_err(|e| DatasetError::write(path, e))?,
    );
    Ok(text)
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
            ("train: a\nnames: {0: a, 0: b}\n", "invalid YAML"),
            ("train: a\nnames: [[a]]\n", "must be strings, found a list"),
            (
                "train: a\nnames: {x: a}\n",
                "`names` key x is not a class id",
            ),
            (
                "train: [a, 3]\nnames: [a]\n",
                "entries must be strings, found a number",
            ),
            (
                "path: [1]\ntrain: a\nnames: [a]\n",
                "`path` must be a string",
            ),
            (
                "train: a\nnames: [a]\nnc: -1\n",
                "`nc` must be a non-negative integer",
            ),
            ("\"just text\"\n", "expected a mapping"),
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
        assert!(
            matches!(e, DatasetError::Syntax { line: Some(_), .. }),
            "{e}"
        );
        assert!(e.to_string().starts_with("/d/data.yaml:"), "{e}");
    }

    #[test]
    fn nesting_past_the_limit_is_refused_before_parsing() {
        let p = Path::new("/d/data.yaml");
        let deep = |n: usize| format!("train: a\nnames: [a]\npath: {}\n", "[".repeat(n));
        // 300 000 unclosed brackets: refused at the 64th (the top mapping is a level), at once.
        let t = std::time::Instant::now();
        let e = DataConfig::from_yaml_str(&deep(300_000), p).unwrap_err();
        assert!(t.elapsed().as_secs_f64() < 1.0, "{:?}", t.elapsed());
        assert_eq!(
            e.to_string(),
            "/d/data.yaml:3:70: invalid YAML: nested more than 64 levels deep (brackets `[` and \
             `{`); a data.yaml needs 3, and deeper nesting is refused before parsing"
        );
        // 63 levels under the top mapping parse (and fail for what they are).
        let ok = format!(
            "path: {}x{}\ntrain: a\nnames: [a]\n",
            "[".repeat(63),
            "]".repeat(63)
        );
        let e = DataConfig::from_yaml_str(&ok, p).unwrap_err().to_string();
        assert!(e.contains("`path` must be a string"), "{e}");
        // Indentation and `- ` entries count too.
        let mut block = String::from("train: a\nnames: [a]\nx:\n");
        for k in 1..=70 {
            block.push_str(&format!("{}k{k}:\n", " ".repeat(k)));
        }
        let e = DataConfig::from_yaml_str(&block, p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("data.yaml:67:") && e.contains("indentation"),
            "{e}"
        );
        let dashes = format!("train: a\nnames: [a]\nx: \n{}y\n", "- ".repeat(80));
        let e = DataConfig::from_yaml_str(&dashes, p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("data.yaml:4:1:") && e.contains("`- ` entries"),
            "{e}"
        );
        // Brackets in quotes, comments, block scalars and plain scalars do not count.
        let many = "[".repeat(100);
        let text = format!(
            "# {many}\ntrain: 'a{many}'\nval: \"b{many}\"  # {many}\ntest: c{many}\n\
             note: |\n  {many}\n  {many}\nnames: ['it''s [', \"x\\\"[\"]\n"
        );
        let c = DataConfig::from_yaml_str(&text, p).unwrap();
        assert_eq!(c.class_names, ["it's [", "x\"["]);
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
