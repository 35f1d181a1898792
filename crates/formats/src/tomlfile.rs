//! TOML diagnostics shared by the daemon config (`imupose_daemon::config`), the session file
//! (`session`) and the tuning file (`tuning`): one error type naming the file, the line and
//! column, the key and what is expected, in plain words.
//!
//! [`from_str`] reads a file as the shape its serde struct declares: `toml_edit` parses it
//! (keeping every key's and value's place) and [`de`] builds the struct with a structured
//! error (what kind of fault, the key path, the span), from which the message is made; no
//! serde message text is read. Only TOML syntax errors have their wording (`string
//! values must be quoted`) translated: `toml_edit`'s error holds a message and a span
//! only, and the parser under it (`toml_parser::ParseError`) has no kind either, just a
//! description text and a list of expected tokens, so the wording is all there is.
//!
//! Each file kind declares each key once, with [`toml_table!`](crate::toml_table): its
//! name, its type, how it is checked (range, default, required) and what it expects in
//! plain words. The macro writes the serde shape (every key optional, with its place),
//! the validated struct, the [`KeySpec`] table the messages quote and the checks; a new
//! key is one line there.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

pub mod de;
mod keys;

pub use keys::*;
pub use toml::Spanned;

/// A fault in a TOML file: file, 1-based line and column (when known), dotted key (when
/// known), and what is wrong or expected, in plain words. Displayed on one line as
/// `FILE:LINE:COL: key `KEY`: MESSAGE`.
#[derive(Debug, Clone, PartialEq)]
pub struct TomlError {
    /// The file.
    pub file: PathBuf,
    /// 1-based line and column of the fault, when it has a place in the file.
    pub line_col: Option<(usize, usize)>,
    /// Dotted key path at fault (`serve.tcp`, `sensor[1].name`), when known.
    pub key: Option<String>,
    /// What is wrong, and what is expected.
    pub message: String,
}

impl fmt::Display for TomlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some((l, c)) = self.line_col {
            write!(f, ":{l}:{c}")?;
        }
        if let Some(k) = &self.key {
            write!(f, ": key `{k}`")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for TomlError {}

/// One key of a file kind and what it expects, in plain words (`"a number of seconds,
/// above 0"`), with the keys below it (a table's keys). `key` is one segment; `*` matches
/// any one segment (`sensors = { tibia = 0 }`: `dongle.sensors.*`). Written by
/// [`toml_table!`](crate::toml_table), which declares each key once.
#[derive(Debug, Clone, Copy)]
pub struct KeySpec {
    /// The key's name in its table (one segment), or `*`.
    pub key: &'static str,
    /// What a valid value looks like.
    pub expect: &'static str,
    /// The keys of the table (or map) this key holds; empty for plain values.
    pub sub: &'static [KeySpec],
}

/// What `key` (dotted, array indices allowed: `sensor[2].port`) expects according to
/// `keys` (the file's top-level keys, each with its table's keys below).
pub fn expectation(keys: &[KeySpec], key: &str) -> Option<&'static str> {
    let norm = strip_indices(key);
    let mut level = keys;
    let mut found = None;
    for seg in norm.split('.') {
        let spec = level
            .iter()
            .find(|k| k.key == seg)
            .or_else(|| level.iter().find(|k| k.key == "*"))?;
        found = Some(spec.expect);
        level = spec.sub;
    }
    found
}

fn strip_indices(key: &str) -> String {
    let mut out = String::with_capacity(key.len());
    let mut depth = 0;
    for c in key.chars() {
        match c {
            '[' => depth += 1,
            ']' => depth -= 1,
            _ if depth == 0 => out.push(c),
            _ => {}
        }
    }
    out
}

/// 1-based line and column of byte offset `pos` in `text`.
pub fn line_col(text: &str, pos: usize) -> (usize, usize) {
    let mut pos = pos.min(text.len());
    while !text.is_char_boundary(pos) {
        pos -= 1;
    }
    let before = &text[..pos];
    let line = before.matches('\n').count() + 1;
    let col = before[before.rfind('\n').map_or(0, |i| i + 1)..]
        .chars()
        .count()
        + 1;
    (line, col)
}

/// A table header line (`[serve]`, `[[sensor]]`): its name and whether it is an array
/// of tables.
fn header(line: &str) -> Option<(String, bool)> {
    let l = line.trim();
    if !l.starts_with('[') {
        return None;
    }
    let array = l.starts_with("[[");
    let inner = l.trim_start_matches('[');
    let end = inner.find(']')?;
    Some((inner[..end].trim().to_string(), array))
}

/// The table in force at byte `line_start` (the last header before it), with the index of
/// an array of tables (`sensor[1]`).
fn table_at(text: &str, line_start: usize) -> Option<String> {
    let before = &text[..line_start];
    let (name, array) = before.lines().rev().find_map(header)?;
    if !array {
        return Some(name);
    }
    let n = before
        .lines()
        .filter_map(header)
        .filter(|(h, a)| *a && *h == name)
        .count();
    Some(format!("{name}[{}]", n.saturating_sub(1)))
}

/// The dotted key whose line holds byte `pos`: the table in force plus the key before `=`
/// on that line (or the key that starts at `pos`); a header line gives its table.
pub fn key_at(text: &str, pos: usize) -> Option<String> {
    let mut pos = pos.min(text.len());
    while !text.is_char_boundary(pos) {
        pos -= 1;
    }
    let line_start = text[..pos].rfind('\n').map_or(0, |i| i + 1);
    let line_end = text[pos..].find('\n').map_or(text.len(), |i| pos + i);
    let line = &text[line_start..line_end];
    if header(line).is_some() {
        return table_at(text, (line_end + 1).min(text.len()));
    }
    let key = match line.find('=') {
        Some(eq) if !line[..eq].trim().is_empty() => {
            let mut k = line[..eq].trim().trim_matches('"').to_string();
            // Inside an inline table (`sensors = { tibia = 0, thigh = "1" }`): its key too.
            let upto = &line[..pos - line_start];
            if let Some(brace) = upto.rfind('{')
                && upto[brace..].rfind('}').is_none()
            {
                let inner = &upto[brace + 1..];
                let item = inner.rsplit(',').next().unwrap_or(inner);
                if let Some((name, _)) = item.split_once('=') {
                    let name = name.trim().trim_matches('"');
                    if !name.is_empty() {
                        k = format!("{k}.{name}");
                    }
                }
            }
            k
        }
        _ => {
            let rest = &text[pos..line_end];
            rest.split(|c: char| c.is_whitespace() || c == '=')
                .next()?
                .to_string()
        }
    };
    if key.is_empty() || key.starts_with('#') {
        return None;
    }
    Some(match table_at(text, line_start) {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key,
    })
}

/// An error at byte range `span` of `text`.
pub fn error_at(
    file: &Path,
    text: &str,
    span: Range<usize>,
    key: &str,
    message: impl Into<String>,
) -> TomlError {
    TomlError {
        file: file.to_path_buf(),
        line_col: Some(line_col(text, span.start)),
        key: Some(key.to_string()),
        message: message.into(),
    }
}

/// Reads `text` (the file `file`) as the shape `T` declares (serde derive with
/// `deny_unknown_fields`; `toml::Spanned` fields get their value's place): the TOML is
/// parsed by `toml_edit`, which keeps every key's and value's place, and `T` is built by
/// [`de`], whose errors say what kind of fault, at which key and where. The message is
/// made from those parts and `keys`, which says what each key expects.
pub fn from_str<T: serde::de::DeserializeOwned>(
    file: &Path,
    text: &str,
    keys: &[KeySpec],
) -> Result<T, TomlError> {
    let doc = toml_edit::Document::parse(text).map_err(|e| {
        syntax_error(
            file,
            text,
            e.span(),
            e.message().trim().replace('\n', " ").as_str(),
            keys,
        )
    })?;
    de::from_table(doc.as_table()).map_err(|e| shape_error(file, text, &e, keys))
}

/// The dotted key of a path: `sensor[1].name`.
fn dotted(path: &[de::Seg]) -> String {
    let mut out = String::new();
    for s in path {
        match s {
            de::Seg::Key(k) => {
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(k);
            }
            de::Seg::Index(i) => out.push_str(&format!("[{i}]")),
        }
    }
    out
}

/// A value found where another was expected, in plain words.
fn found_words(f: &de::Found) -> String {
    match f {
        de::Found::Text(s) => format!("the text {s:?}"),
        de::Found::Int(i) => format!("the whole number {i}"),
        de::Found::Float(x) => {
            // As written in TOML: always with a decimal point.
            let t = x.to_string();
            if t.contains(['.', 'e', 'E']) || !x.is_finite() {
                format!("the number {t}")
            } else {
                format!("the number {t}.0")
            }
        }
        de::Found::Bool(b) => b.to_string(),
        de::Found::Table => "a table".into(),
        de::Found::List => "a list".into(),
        de::Found::Other(o) => o.clone(),
    }
}

/// The keys of a table, in a message: `a, b, c`.
fn keys_here(known: &[&str]) -> String {
    match known {
        [] => "; this table takes no keys".into(),
        [one] => format!("; the only key here is {one}"),
        many => format!("; the keys here are {}", many.join(", ")),
    }
}

/// A fault in the document's shape, placed, with its message built from its parts.
fn shape_error(file: &Path, text: &str, e: &de::DeError, keys: &[KeySpec]) -> TomlError {
    let mut key = dotted(&e.path);
    // A missing key is reported on its table: name the key itself.
    if let de::Kind::Missing(field) = &e.kind {
        key = if key.is_empty() {
            field.to_string()
        } else {
            format!("{key}.{field}")
        };
    }
    let expect = expectation(keys, &key);
    let want = |serde_says: &str| match expect {
        Some(x) => x.to_string(),
        None => plain_expected(serde_says),
    };
    let message = match &e.kind {
        de::Kind::Type { found, expected } => {
            format!("expected {}, found {}", want(expected), found_words(found))
        }
        de::Kind::Length { len, expected } => {
            format!("expected {}, found a list of {len} values", want(expected))
        }
        de::Kind::UnknownKey { key: name, known } => format!(
            "unknown key `{name}` (misspelt, or not a key of this file){}",
            keys_here(known)
        ),
        de::Kind::UnknownChoice { value, known } => match expect {
            Some(x) => format!("expected {x}, found the text {value:?}"),
            None => format!(
                "expected one of {}, found the text {value:?}",
                known.join(", ")
            ),
        },
        de::Kind::Missing(field) => match expect {
            Some(x) => format!("the required key `{field}` is missing: expected {x}"),
            None => format!("the required key `{field}` is missing"),
        },
        de::Kind::Duplicate(_) => "this key is given twice".into(),
        de::Kind::Other(m) => match expect {
            Some(x) => format!("not valid here: expected {x}"),
            None => format!("not valid here ({m})"),
        },
    };
    TomlError {
        file: file.to_path_buf(),
        line_col: e.span.as_ref().map(|s| line_col(text, s.start)),
        key: (!key.is_empty()).then_some(key),
        message,
    }
}

/// A TOML syntax error (the parser's message `raw` at `span`), placed and put in plain
/// words. The key is the one on the line at fault.
fn syntax_error(
    file: &Path,
    text: &str,
    span: Option<Range<usize>>,
    raw: &str,
    keys: &[KeySpec],
) -> TomlError {
    let key = span.clone().and_then(|s| key_at(text, s.start));
    let expect = key.as_deref().and_then(|k| expectation(keys, k));
    let message = syntax_message(raw, expect, key.as_deref());
    TomlError {
        file: file.to_path_buf(),
        line_col: span.map(|s| line_col(text, s.start)),
        key,
        message,
    }
}

/// A syntax error of `toml` (a file read as `toml::Value`, which any well-formed TOML
/// is), placed and put in plain words.
pub fn parse_error(file: &Path, text: &str, e: &toml::de::Error, keys: &[KeySpec]) -> TomlError {
    syntax_error(
        file,
        text,
        e.span(),
        e.message().trim().replace('\n', " ").as_str(),
        keys,
    )
}

/// serde's description of an expected type in plain words, for a key no table describes.
fn plain_expected(exp: &str) -> String {
    let e = exp.trim();
    match e {
        "a boolean" => "true or false".into(),
        "a string" => "text in double quotes".into(),
        "i8" | "i16" | "i32" | "i64" | "u8" | "u16" | "u32" | "u64" | "usize" | "isize" => {
            "a whole number".into()
        }
        "f32" | "f64" => "a number".into(),
        "a sequence" => "a list in brackets, e.g. [1.0, 0.0]".into(),
        _ if e.starts_with("struct ") || e.starts_with("a map") => "a table".into(),
        _ if e.starts_with("an array of length ") => {
            format!(
                "a list of {} numbers",
                e.trim_start_matches("an array of length ")
            )
        }
        _ => e.trim_matches('`').to_string(),
    }
}

/// A TOML syntax error in plain words; `expect` (from the key table) says what the key on
/// the line wants. The TOML grammar's faults have no structured form in the parser, so
/// its message is read here, for syntax only.
fn syntax_message(raw: &str, expect: Option<&str>, key: Option<&str>) -> String {
    if raw.contains("duplicate key") {
        return "this key is given twice".into();
    }
    let expected = expect
        .map(|x| format!(": expected {x}"))
        .unwrap_or_default();
    if raw.contains("string values must be quoted")
        || raw.contains("expected literal string")
        || raw.starts_with("invalid float")
        || raw.starts_with("invalid integer")
        || raw.starts_with("invalid number")
        || raw.starts_with("invalid boolean")
    {
        return format!(
            "not a value TOML understands (text goes in double quotes, numbers are written 1.5, switches true or false){expected}"
        );
    }
    if raw.contains("unclosed inline table") {
        return "a `{` is not closed by `}` on this line".into();
    }
    if raw.contains("unclosed table") || raw.contains("unclosed array") {
        return "a `[` is not closed by `]` on this line".into();
    }
    if raw.contains("basic string")
        || raw.contains("literal string")
        || raw.contains("unterminated")
    {
        return "a text value is not closed by its double quote on this line".into();
    }
    if raw.contains("keys cannot be empty") {
        return "a key name is missing before `=`".into();
    }
    if raw.contains("expected `=`") || raw.contains("expected `.`, `=`") {
        return "expected `key = value` on this line".into();
    }
    if raw.contains("expected newline") || raw.contains("unexpected key or value") {
        return "one `key = value` per line: something follows the value on this line".into();
    }
    if key.is_some()
        && let Some(x) = expect
    {
        return format!("not valid here: expected {x}");
    }
    let raw = raw.trim_end_matches('.').to_string();
    if raw.is_empty() {
        "not valid TOML here (see https://toml.io)".into()
    } else {
        format!("not valid TOML here ({raw})")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    crate::toml_table! {
        #[derive(Debug)]
        #[allow(dead_code)]
        struct A / RawA () {
            flag: Option<bool> = flag().optional(), "true or false";
            n: i64 = int(1, 9).or(5), "a whole number of things, 1 to 9";
            name: Option<String> = text().optional(), "a name in double quotes";
        }
    }
    crate::toml_table! {
        #[derive(Debug)]
        #[allow(dead_code)]
        struct S / RawS () {
            port: String = text().required(), "a port path in double quotes";
        }
    }
    crate::toml_table! {
        #[derive(Debug)]
        #[allow(dead_code)]
        struct T / RawT () {
            q: [f64; 4] = real().within(-1.0, 1.0).required(), "four numbers";
        }
    }
    crate::toml_table! {
        #[derive(Debug)]
        #[allow(dead_code)]
        struct Root / Raw () {
            a: A = table(()), "an [a] table";
            s: Vec<S> = tables(()), "[[s]] tables";
            t: BTreeMap<String, T> as BTreeMap<String, RawT> = with(|_, _, _| Ok(BTreeMap::new())),
                "[t.NAME] tables", "*" => "a table with q";
        }
    }
    const KEYS: &[KeySpec] = <Root as TomlTable>::KEYS;

    /// A table written by hand whose key table forgets a key of its shape, or says
    /// nothing of what one expects: what `keys_agree` is there to catch.
    struct Bad<const EMPTY: bool>;
    #[derive(serde::Deserialize, Default)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct RawBad {
        x: Option<i64>,
        y: Option<i64>,
    }
    impl<const EMPTY: bool> TomlTable for Bad<EMPTY> {
        type Raw = RawBad;
        type Args = ();
        const KEYS: &'static [KeySpec] = if EMPTY {
            &[
                KeySpec {
                    key: "x",
                    expect: "a number",
                    sub: &[],
                },
                KeySpec {
                    key: "y",
                    expect: " ",
                    sub: &[],
                },
            ]
        } else {
            &[KeySpec {
                key: "x",
                expect: "a number",
                sub: &[],
            }]
        };
        fn from_toml(
            _: Option<&RawBad>,
            _: Option<Range<usize>>,
            _: &Doc<'_>,
            _: &str,
            _: (),
        ) -> Result<Self, TomlError> {
            Ok(Bad)
        }
    }

    #[test]
    fn the_declared_keys_and_the_shape_agree() {
        keys_agree::<Root>().unwrap();
        let e = keys_agree::<Bad<false>>().unwrap_err();
        assert!(e.contains(r#"["x", "y"]"#) && e.contains(r#"["x"]"#), "{e}");
        let e = keys_agree::<Bad<true>>().unwrap_err();
        assert!(e.contains("`y` says nothing"), "{e}");
        assert_eq!(
            expectation(KEYS, "a.n"),
            Some("a whole number of things, 1 to 9")
        );
        assert_eq!(
            expectation(KEYS, "s[1].port"),
            Some("a port path in double quotes")
        );
        assert_eq!(expectation(KEYS, "t.x"), Some("a table with q"));
        assert_eq!(expectation(KEYS, "a.zz"), None);
        // Defaults, ranges and required keys: from the one declaration.
        let (r, _) = read::<Root>(Path::new("f.toml"), "[a]\n[[s]]\nport = \"p\"\n", ()).unwrap();
        assert_eq!((r.a.n, r.a.flag, r.s[0].port.as_str()), (5, None, "p"));
        let e = read::<Root>(Path::new("f.toml"), "[a]\nn = 10\n", ()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "f.toml:2:5: key `a.n`: expected a whole number of things, 1 to 9, found 10 (out of range)"
        );
        let e = read::<Root>(Path::new("f.toml"), "[[s]]\n", ()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "f.toml:1:1: key `s[0].port`: the required key `port` is missing: expected a port path in double quotes"
        );
    }

    fn err(text: &str) -> TomlError {
        read::<Root>(Path::new("f.toml"), text, ())
            .map(|_| ())
            .unwrap_err()
    }

    #[test]
    fn errors_name_line_key_and_expectation_in_plain_words() {
        let cases: &[(&str, usize, &str, &str)] = &[
            (
                "[a]\nflag = \"yes\"\n",
                2,
                "a.flag",
                "expected true or false, found the text \"yes\"",
            ),
            (
                "[a]\nn = 3.5\n",
                2,
                "a.n",
                "expected a whole number of things, 1 to 9, found the number 3.5",
            ),
            ("[a]\nname = bob\n", 2, "a.name", "double quotes"),
            (
                "[a]\nflag = true\nnmae = 1\n",
                3,
                "a.nmae",
                "unknown key `nmae`",
            ),
            (
                "[[s]]\nport = \"/dev/a\"\n[[s]]\nport = 7\n",
                4,
                "s[1].port",
                "expected a port path in double quotes, found the whole number 7",
            ),
            (
                "[[s]]\n",
                1,
                "s[0].port",
                "the required key `port` is missing: expected a port path",
            ),
            (
                "[t.x]\nq = [1.0, 0.0]\n",
                2,
                "t.x.q",
                "expected a list of 4 numbers, found a list of 2 values",
            ),
            ("[a]\nflag = true\nflag = false\n", 3, "a.flag", "twice"),
            (
                "[a]\nname = 127.0.0.1:7600\n",
                2,
                "a.name",
                "text goes in double quotes",
            ),
            (
                "[a]\nname = \"x\n",
                2,
                "a.name",
                "not closed by its double quote",
            ),
            ("[a]\nflag = tru\n", 2, "a.flag", "expected true or false"),
            (
                "[a]\nname = \"x\" y\n",
                2,
                "a.name",
                "one `key = value` per line",
            ),
        ];
        for (text, line, key, words) in cases {
            let e = err(text);
            let shown = e.to_string();
            assert_eq!(e.line_col.map(|l| l.0), Some(*line), "{text:?} -> {shown}");
            assert_eq!(e.key.as_deref(), Some(*key), "{text:?} -> {shown}");
            assert!(shown.contains(words), "{text:?} -> {shown}");
            assert!(shown.starts_with(&format!("f.toml:{line}:")), "{shown}");
            for raw in [
                "invalid type",
                "expected i64",
                "literal string",
                "expected a boolean",
                "missing field",
                "unknown field",
            ] {
                assert!(
                    !shown.contains(raw),
                    "{text:?} -> {shown}: parser wording `{raw}`"
                );
            }
            assert!(!shown.contains('\n'), "{shown}");
        }
    }

    #[test]
    fn key_at_and_line_col() {
        let t = "x = 1\n[serve]\ntcp = 2\n[[sensor]]\nname = 1\n[[sensor]]\nname = 2\n";
        assert_eq!(key_at(t, 0).as_deref(), Some("x"));
        assert_eq!(
            key_at(t, t.find("tcp").unwrap()).as_deref(),
            Some("serve.tcp")
        );
        assert_eq!(
            key_at(t, t.rfind("name").unwrap()).as_deref(),
            Some("sensor[1].name")
        );
        assert_eq!(
            key_at(t, t.find("name").unwrap()).as_deref(),
            Some("sensor[0].name")
        );
        let inline = "[[d]]\nids = { tibia = 0, thigh = \"1\" }\n";
        assert_eq!(
            key_at(inline, inline.find("\"1").unwrap()).as_deref(),
            Some("d[0].ids.thigh")
        );
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
        assert_eq!(line_col("é\nµx", 5), (2, 2));
        assert_eq!(expectation(KEYS, "t.tibia"), Some("a table with q"));
        assert_eq!(
            expectation(KEYS, "s[3].port"),
            Some("a port path in double quotes")
        );
        assert_eq!(expectation(KEYS, "s.q"), None);
    }
}
