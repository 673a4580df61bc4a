//! The report's manifest (`docs/report.toml`): the benchmark, and per method and view either
//! given weights or a training recipe.
//!
//! ```toml
//! [benchmark]
//! name = "synthetic-v2"
//! data = "data/synthetic-v2"
//!
//! [methods.rtw]            # methods appear in the tables in the order of the file
//! label = "RTW"
//! kind = "rtw"             # rtw | rf | ref (the REF family: direct, IEF, REF)
//! paper = "rtw"            # the paper's figures to show next to it: rtw | rf | ief | ref
//!
//! [methods.rtw.top]        # views: front (= side) and top; a view left out is "not trained"
//! weights = "rtw-top.rtw"  # used when the file exists ...
//! [methods.rtw.top.train]  # ... otherwise trained into --work from these flags of
//! data = "data/top20k"   # `tools baseline train` (kind rtw / rf) or `tools train` (ref)
//! frames = 500
//! ```
//!
//! The file is read with the `toml` crate (its `preserve_order` feature keeps the methods in
//! file order, the order of the tables' columns); syntax errors are toml's, with line and
//! column. The tables then go through serde (unknown or mistyped fields are serde's errors,
//! prefixed with the table's path).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use serde::Deserialize;

/// A manifest value: TOML's, less what the manifest has no use for (dates).
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A string.
    Str(String),
    /// An integer.
    Int(i64),
    /// A float.
    Float(f64),
    /// A boolean.
    Bool(bool),
    /// An array of values.
    Array(Vec<Value>),
    /// A table.
    Table(Table),
}

/// A table, its entries in file order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Table {
    /// Entries in file order: key, value.
    pub entries: Vec<(String, Value)>,
}

impl Table {
    /// The value of `key`.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }
}

fn from_toml(key: &str, v: &toml::Value) -> Result<Value, String> {
    Ok(match v {
        toml::Value::String(s) => Value::Str(s.clone()),
        toml::Value::Integer(i) => Value::Int(*i),
        toml::Value::Float(f) => Value::Float(*f),
        toml::Value::Boolean(b) => Value::Bool(*b),
        toml::Value::Array(a) => Value::Array(
            a.iter()
                .map(|x| from_toml(key, x))
                .collect::<Result<_, _>>()?,
        ),
        toml::Value::Table(t) => Value::Table(table_from_toml(t)?),
        toml::Value::Datetime(_) => return Err(format!("`{key}`: dates have no use here")),
    })
}

fn table_from_toml(t: &toml::Table) -> Result<Table, String> {
    let entries = t
        .iter()
        .map(|(k, v)| Ok((k.clone(), from_toml(k, v)?)))
        .collect::<Result<_, String>>()?;
    Ok(Table { entries })
}

/// Parses TOML text into a [`Table`] in file order.
///
/// # Errors
/// toml's syntax error (with line and column), or a date value.
pub fn parse_toml(text: &str) -> Result<Table, String> {
    let t: toml::Table = text.parse().map_err(|e: toml::de::Error| e.to_string())?;
    table_from_toml(&t)
}

/// The scalar entries of `t` as JSON, for serde (sub-tables are left to the caller).
fn scalars_json(t: &Table) -> serde_json::Value {
    fn conv(v: &Value) -> serde_json::Value {
        match v {
            Value::Str(s) => serde_json::Value::String(s.clone()),
            Value::Int(i) => serde_json::Value::from(*i),
            Value::Float(f) => serde_json::Number::from_f64(*f)
                .map_or(serde_json::Value::Null, serde_json::Value::Number),
            Value::Bool(b) => serde_json::Value::Bool(*b),
            Value::Array(a) => serde_json::Value::Array(a.iter().map(conv).collect()),
            Value::Table(t) => scalars_json(t),
        }
    }
    let mut m = serde_json::Map::new();
    for (k, v) in &t.entries {
        if !matches!(v, Value::Table(_)) {
            m.insert(k.clone(), conv(v));
        }
    }
    serde_json::Value::Object(m)
}

/// Deserialises the scalar fields of the table at `path` (for error messages).
fn fields<T: for<'de> Deserialize<'de>>(t: &Table, path: &str) -> Result<T> {
    serde_json::from_value(scalars_json(t)).map_err(|e| anyhow::anyhow!("[{path}]: {e}"))
}

/// The family of a method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Random Tree Walk (`tools baseline --method rtw`).
    Rtw,
    /// Shotton forest (`tools baseline --method rf`).
    Rf,
    /// The REF model family (`tools train`, `tools eval`): direct, iterative, recurrent.
    Ref,
}

/// Whose published figures go next to a method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PaperMethod {
    /// RTW.
    Rtw,
    /// RF.
    Rf,
    /// IEF.
    Ief,
    /// REF ("Ours").
    Ref,
}

/// The two views of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ViewKey {
    /// The front view (`side` in `tools`' file names).
    Front,
    /// The top (ceiling) view.
    Top,
}

impl ViewKey {
    /// Both, in table order.
    pub const ALL: [ViewKey; 2] = [ViewKey::Front, ViewKey::Top];

    /// The manifest's name.
    pub fn key(self) -> &'static str {
        match self {
            ViewKey::Front => "front",
            ViewKey::Top => "top",
        }
    }

    /// `tools`' name (`side` / `top`), as in `ITOP_{view}_*`.
    pub fn tools_name(self) -> &'static str {
        match self {
            ViewKey::Front => "side",
            ViewKey::Top => "top",
        }
    }

    /// Index in [`ViewKey::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// A training recipe: the flags of `tools baseline train` or `tools train`, in key order.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    /// `--key value` pairs (a `true` flag is `--key` alone; `false` is left out), keys sorted.
    pub args: Vec<String>,
}

/// Where one view's model comes from.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewSpec {
    /// Given weights (used if they exist).
    pub weights: Option<PathBuf>,
    /// The recipe (used when `weights` is absent or missing).
    pub train: Option<Recipe>,
    /// A free-text description of the model's provenance, shown in the report.
    pub note: Option<String>,
    /// The manifest path of this table, for errors (`methods.rtw.top`).
    pub path: String,
}

/// One method (a column of the tables).
#[derive(Debug, Clone, PartialEq)]
pub struct MethodSpec {
    /// Manifest id (`rtw`, `ief`, ...).
    pub id: String,
    /// Column label.
    pub label: String,
    /// Family.
    pub kind: Kind,
    /// The paper's figures to show next to it.
    pub paper: Option<PaperMethod>,
    /// A column of Table 1 (default true).
    pub table1: bool,
    /// A row of the feedback ablation (default: kind ref).
    pub ablation: bool,
    /// Its front model is also scored on the top test set (default true).
    pub transfer: bool,
    /// Per view, in [`ViewKey::ALL`] order; `None` = not trained.
    pub views: [Option<ViewSpec>; 2],
}

/// The whole manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    /// Benchmark name (for the text).
    pub benchmark: String,
    /// Benchmark test-set directory (`--data` overrides).
    pub data: Option<PathBuf>,
    /// A sentence about the benchmark.
    pub benchmark_note: Option<String>,
    /// Hand-written notes included verbatim at the end of the report.
    pub notes: Option<PathBuf>,
    /// A description of the machine added to the measured one (e.g. that it is shared).
    pub machine: Option<String>,
    /// Methods in file order.
    pub methods: Vec<MethodSpec>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct BenchmarkFields {
    name: String,
    data: Option<PathBuf>,
    note: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ReportFields {
    notes: Option<PathBuf>,
    machine: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MethodFields {
    label: String,
    kind: Kind,
    paper: Option<PaperMethod>,
    table1: Option<bool>,
    ablation: Option<bool>,
    transfer: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ViewFields {
    weights: Option<PathBuf>,
    note: Option<String>,
}

/// Flags the report sets itself: a recipe may not give them.
const RESERVED: [&str; 4] = ["method", "view", "out", "help"];

fn recipe(t: &Table, path: &str) -> Result<Recipe> {
    let mut keys: Vec<&(String, Value)> = t.entries.iter().collect();
    keys.sort_by(|a, b| a.0.cmp(&b.0));
    let mut args = Vec::new();
    for (k, v) in keys {
        if RESERVED.contains(&k.as_str()) {
            bail!("[{path}]: `{k}` is set by the report, not the recipe");
        }
        let flag = format!("--{}", k.replace('_', "-"));
        match v {
            Value::Bool(true) => args.push(flag),
            Value::Bool(false) => {}
            Value::Str(s) => args.extend([flag, s.clone()]),
            Value::Int(i) => args.extend([flag, i.to_string()]),
            Value::Float(f) => args.extend([flag, f.to_string()]),
            Value::Array(_) | Value::Table(_) => {
                bail!("[{path}]: `{k}` must be a string, number or boolean")
            }
        }
    }
    Ok(Recipe { args })
}

fn view_spec(t: &Table, path: &str) -> Result<ViewSpec> {
    let f: ViewFields = fields(t, path)?;
    let mut train = None;
    for (k, v) in &t.entries {
        if let Value::Table(sub) = v {
            if k == "train" {
                train = Some(recipe(sub, &format!("{path}.train"))?);
            } else {
                bail!("[{path}.{k}]: unknown table (expected [{path}.train])");
            }
        }
    }
    if f.weights.is_none() && train.is_none() {
        bail!(
            "[{path}]: needs `weights` or a [{path}.train] recipe (leave the view out to report \
             it as not trained)"
        );
    }
    Ok(ViewSpec {
        weights: f.weights,
        train,
        note: f.note,
        path: path.to_string(),
    })
}

fn method_spec(id: &str, t: &Table) -> Result<MethodSpec> {
    let path = format!("methods.{id}");
    let f: MethodFields = fields(t, &path)?;
    let mut views: [Option<ViewSpec>; 2] = [None, None];
    for (k, v) in &t.entries {
        if let Value::Table(sub) = v {
            let view = match k.as_str() {
                "front" => ViewKey::Front,
                "top" => ViewKey::Top,
                other => bail!("[{path}.{other}]: unknown view `{other}` (expected front or top)"),
            };
            views[view.index()] = Some(view_spec(sub, &format!("{path}.{k}"))?);
        }
    }
    Ok(MethodSpec {
        id: id.to_string(),
        label: f.label,
        kind: f.kind,
        paper: f.paper,
        table1: f.table1.unwrap_or(true),
        ablation: f.ablation.unwrap_or(f.kind == Kind::Ref),
        transfer: f.transfer.unwrap_or(true),
        views,
    })
}

impl Manifest {
    /// Reads and checks a manifest.
    ///
    /// # Errors
    /// Syntax errors (naming the line), unknown or mistyped keys (naming the key and table),
    /// a view without weights or recipe.
    pub fn parse(text: &str) -> Result<Manifest> {
        let root = parse_toml(text).map_err(anyhow::Error::msg)?;
        let mut m = Manifest {
            benchmark: "benchmark".into(),
            data: None,
            benchmark_note: None,
            notes: None,
            machine: None,
            methods: Vec::new(),
        };
        for (k, v) in &root.entries {
            match (k.as_str(), v) {
                ("benchmark", Value::Table(t)) => {
                    let b: BenchmarkFields = fields(t, "benchmark")?;
                    m.benchmark = b.name;
                    m.data = b.data;
                    m.benchmark_note = b.note;
                }
                ("report", Value::Table(t)) => {
                    let r: ReportFields = fields(t, "report")?;
                    m.notes = r.notes;
                    m.machine = r.machine;
                }
                ("methods", Value::Table(t)) => {
                    for (id, v) in &t.entries {
                        let Value::Table(mt) = v else {
                            bail!("`methods.{id}` must be a table [methods.{id}]");
                        };
                        m.methods.push(method_spec(id, mt)?);
                    }
                }
                _ => bail!(
                    "unknown top-level key `{k}` (expected [benchmark], [report] or \
                     [methods.ID] tables)"
                ),
            }
        }
        if m.methods.is_empty() {
            bail!("no [methods.ID] table: nothing to report");
        }
        Ok(m)
    }

    /// Reads `path`.
    ///
    /// # Errors
    /// As [`Manifest::parse`], prefixed with the file name.
    pub fn load(path: &Path) -> Result<Manifest> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the manifest {}", path.display()))?;
        Manifest::parse(&text).with_context(|| format!("manifest {}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_keep_file_order_and_syntax_errors_name_the_line() {
        let t = parse_toml("z = 1\n[m.b]\nn = 1_000\nlist = ['p', 3]\n[a]\n").unwrap();
        let keys: Vec<&str> = t.entries.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(keys, ["z", "m", "a"]);
        let Some(Value::Table(m)) = t.get("m") else {
            panic!("m")
        };
        let Some(Value::Table(b)) = m.get("b") else {
            panic!("b")
        };
        assert_eq!(b.get("n"), Some(&Value::Int(1000)));
        assert_eq!(
            b.get("list"),
            Some(&Value::Array(vec![Value::Str("p".into()), Value::Int(3)]))
        );
        let e = parse_toml("a = 1\na = 2\n").unwrap_err();
        assert!(e.contains("line 2"), "{e}");
        let e = parse_toml("d = 1979-05-27\n").unwrap_err();
        assert!(e.contains("`d`: dates"), "{e}");
    }

    const GOOD: &str = r#"
[benchmark]
name = "synthetic-v2"
data = "/data/v2"

[methods.rtw]
label = "RTW"
kind = "rtw"
paper = "rtw"
[methods.rtw.top.train]
data = "/data/top"
min_leaf = 200
frames = 500

[methods.ref]
label = "REF"
kind = "ref"
paper = "ref"
[methods.ref.front]
weights = "models/edge-side"
note = "run side-v2"
[methods.ref.top]
weights = "models/edge-top"
[methods.ref.top.train]
no_stn = true
augment = false
"#;

    #[test]
    fn a_manifest_reads_in_file_order_with_defaults() {
        let m = Manifest::parse(GOOD).unwrap();
        assert_eq!(m.benchmark, "synthetic-v2");
        assert_eq!(m.data, Some(PathBuf::from("/data/v2")));
        let ids: Vec<&str> = m.methods.iter().map(|x| x.id.as_str()).collect();
        assert_eq!(ids, ["rtw", "ref"]);
        let rtw = &m.methods[0];
        assert!(rtw.views[ViewKey::Front.index()].is_none());
        assert!(rtw.table1 && rtw.transfer && !rtw.ablation);
        let top = rtw.views[ViewKey::Top.index()].as_ref().unwrap();
        assert_eq!(
            top.train.as_ref().unwrap().args,
            [
                "--data",
                "/data/top",
                "--frames",
                "500",
                "--min-leaf",
                "200"
            ]
        );
        let r = &m.methods[1];
        assert!(r.ablation);
        let top = r.views[ViewKey::Top.index()].as_ref().unwrap();
        assert_eq!(top.train.as_ref().unwrap().args, ["--no-stn"]);
        assert_eq!(
            r.views[0].as_ref().unwrap().note.as_deref(),
            Some("run side-v2")
        );
    }

    #[test]
    fn manifest_errors_name_the_key() {
        for (from, to, want) in [
            (
                "label = \"RTW\"",
                "lable = \"RTW\"",
                "[methods.rtw]: unknown field `lable`",
            ),
            (
                "kind = \"rtw\"",
                "kind = \"rtx\"",
                "[methods.rtw]: unknown variant `rtx`",
            ),
            (
                "weights = \"models/edge-side\"",
                "wieghts = \"x\"",
                "[methods.ref.front]: unknown field `wieghts`",
            ),
            (
                "min_leaf = 200",
                "view = \"top\"",
                "[methods.rtw.top.train]: `view` is set by the report",
            ),
            (
                "[methods.ref.front]",
                "[methods.ref.side]",
                "unknown view `side`",
            ),
            (
                "frames = 500",
                "frames = [500]",
                "`frames` must be a string, number or boolean",
            ),
            (
                "name = \"synthetic-v2\"",
                "name = 2",
                "[benchmark]: invalid type: integer `2`, expected a string",
            ),
        ] {
            let text = GOOD.replacen(from, to, 1);
            assert_ne!(text, GOOD, "{from}");
            let e = format!("{:#}", Manifest::parse(&text).unwrap_err());
            assert!(e.contains(want), "{to}: {e}");
        }
        let no_source = GOOD.replace(
            "weights = \"models/edge-side\"\nnote = \"run side-v2\"\n",
            "note = \"x\"\n",
        );
        let e = format!("{:#}", Manifest::parse(&no_source).unwrap_err());
        assert!(
            e.contains(
                "[methods.ref.front]: needs `weights` or a [methods.ref.front.train] recipe"
            ),
            "{e}"
        );
    }
}
