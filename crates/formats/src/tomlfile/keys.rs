//! Keys declared once: [`toml_table!`](crate::toml_table) and the checks its fields name.
//!
//! A table is declared as a struct whose every field is one key: its name, its validated
//! type, the check that turns the value as written into that type (range, default,
//! required, …) and what it expects in plain words. From that one declaration the macro
//! writes the serde shape the file is read as (every key optional, each with its place,
//! unknown keys refused), the [`KeySpec`] table the error messages quote, and the
//! conversion that runs the checks in declaration order. Rules across keys (one source
//! kind, unique names, …) stay as code in the file kind's module.

use core::net::SocketAddr; // a value type (core): no network here
use std::fmt::Debug;
use std::marker::PhantomData;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

use super::{KeySpec, Spanned, TomlError, line_col};

/// The file being read: its name (for messages), its text (lines and columns) and its
/// directory (relative paths resolve against it).
#[derive(Debug, Clone)]
pub struct Doc<'a> {
    /// The file, as named to the user.
    pub file: &'a Path,
    /// Its text.
    pub text: &'a str,
    /// The directory relative paths in it resolve against (the file's own, made absolute
    /// against the current directory).
    pub dir: PathBuf,
}

impl<'a> Doc<'a> {
    /// The document `text` read from `file`.
    pub fn new(file: &'a Path, text: &'a str) -> Doc<'a> {
        let abs = if file.is_absolute() {
            file.to_path_buf()
        } else {
            std::env::current_dir()
                .map(|d| d.join(file))
                .unwrap_or_else(|_| file.to_path_buf())
        };
        let dir = abs
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        Doc { file, text, dir }
    }

    /// An error at byte range `span` of the text (no place when `None`), at `key`.
    pub fn error(
        &self,
        span: Option<Range<usize>>,
        key: &str,
        message: impl Into<String>,
    ) -> TomlError {
        TomlError {
            file: self.file.to_path_buf(),
            line_col: span.map(|s| line_col(self.text, s.start)),
            key: (!key.is_empty()).then(|| key.to_string()),
            message: message.into(),
        }
    }

    /// `p` resolved against [`Doc::dir`] when relative.
    pub fn resolve(&self, p: &str) -> PathBuf {
        let p = Path::new(p);
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.dir.join(p)
        }
    }
}

/// One key being checked: its dotted path (`sensor[1].port`), its name in its table, what
/// it expects and the byte span of its table (where a missing key is reported).
#[derive(Debug, Clone)]
pub struct Key {
    /// Dotted path from the document's root, with array indices.
    pub path: String,
    /// The key's name in its table.
    pub name: &'static str,
    /// What a valid value looks like, in plain words.
    pub expect: &'static str,
    /// Byte span of the table holding the key, when it is written in the file.
    pub table: Option<Range<usize>>,
}

impl Key {
    /// Key `name` of the table at dotted path `table_path` (`""`: the root).
    pub fn new(
        table_path: &str,
        name: &'static str,
        expect: &'static str,
        table: Option<Range<usize>>,
    ) -> Key {
        let path = if table_path.is_empty() {
            name.to_string()
        } else {
            format!("{table_path}.{name}")
        };
        Key {
            path,
            name,
            expect,
            table,
        }
    }
}

/// How a key's value is written in the file (its serde shape) and which keys it holds.
/// Implemented for the plain types, `Option`, `Vec` and every table [`toml_table!`]
/// declares; a field of another type names its shape with `as`.
///
/// [`toml_table!`]: crate::toml_table
pub trait TomlValue {
    /// The value as written.
    type Raw: DeserializeOwned;
    /// The keys below this one (a table's keys; none for plain values).
    const KEYS: &'static [KeySpec] = &[];
}

macro_rules! plain {
    ($($t:ty => $raw:ty),* $(,)?) => {
        $(impl TomlValue for $t {
            type Raw = $raw;
        })*
    };
}
plain!(
    f64 => f64,
    bool => bool,
    String => String,
    PathBuf => String,
    SocketAddr => String,
    u8 => i64,
    u16 => i64,
    u32 => i64,
    u64 => i64,
    usize => i64,
    i64 => i64,
);

impl<const N: usize> TomlValue for [f64; N]
where
    [f64; N]: DeserializeOwned,
{
    type Raw = [f64; N];
}

impl<T: TomlValue> TomlValue for Option<T> {
    type Raw = T::Raw;
    const KEYS: &'static [KeySpec] = T::KEYS;
}

impl<T: TomlValue> TomlValue for Vec<T> {
    type Raw = Vec<Spanned<T::Raw>>;
    const KEYS: &'static [KeySpec] = T::KEYS;
}

/// A table declared by [`toml_table!`](crate::toml_table): its shape as written, what
/// its checks need from the rest of the file, its keys, and its checked construction.
pub trait TomlTable: Sized {
    /// The table as written: every key optional, with its place.
    type Raw: DeserializeOwned + Default;
    /// What its checks need from outside the table (a tuple; `()` for none).
    type Args: Clone;
    /// Its keys, each with what it expects.
    const KEYS: &'static [KeySpec];
    /// Checks `raw` (`None`: the table is not in the file, every key takes its default),
    /// written at byte `span`, at dotted path `path`.
    fn from_toml(
        raw: Option<&Self::Raw>,
        span: Option<Range<usize>>,
        doc: &Doc<'_>,
        path: &str,
        args: Self::Args,
    ) -> Result<Self, TomlError>;
}

/// Reads `text` (the file `file`) as the top-level table `T`: the shape (types, unknown
/// keys) first, then each key's check. Returns the checked table and the table as
/// written (its places, for rules across keys).
pub fn read<T: TomlTable>(
    file: &Path,
    text: &str,
    args: T::Args,
) -> Result<(T, T::Raw), TomlError> {
    let raw: T::Raw = super::from_str(file, text, T::KEYS)?;
    let doc = Doc::new(file, text);
    let t = T::from_toml(Some(&raw), None, &doc, "", args)?;
    Ok((t, raw))
}

/// How one key is checked and what it becomes: raw value `R` (absent: `None`) to `O`.
pub trait Check<R, O> {
    /// Checks the value of `key` (absent: `None`).
    fn check(&self, doc: &Doc<'_>, key: &Key, v: Option<&Spanned<R>>) -> Result<O, TomlError>;
}

/// A check of a present value: `Ok`, or what is wrong in plain words (the caller places
/// it at the value). `expect` is the key's expectation.
pub trait Value<R, O> {
    /// Checks `raw`.
    fn value(&self, doc: &Doc<'_>, raw: &R, expect: &str) -> Result<O, String>;
}

/// What to do when the key is absent: required, optional or a default.
pub trait Absent: Sized {
    /// Absent is an error: ``the required key `K` is missing: expected …``, on its table.
    fn required(self) -> Required<Self> {
        Required(self)
    }
    /// Absent is `None`.
    fn optional(self) -> Optional<Self> {
        Optional(self)
    }
    /// Absent is `default`.
    fn or<O>(self, default: O) -> Or<Self, O> {
        Or(self, default)
    }
}

/// See [`Absent::required`].
#[derive(Debug, Clone)]
pub struct Required<V>(V);
/// See [`Absent::optional`].
#[derive(Debug, Clone)]
pub struct Optional<V>(V);
/// See [`Absent::or`].
#[derive(Debug, Clone)]
pub struct Or<V, O>(V, O);

fn present<R, O, V: Value<R, O>>(
    v: &V,
    doc: &Doc<'_>,
    key: &Key,
    s: &Spanned<R>,
) -> Result<O, TomlError> {
    v.value(doc, s.get_ref(), key.expect)
        .map_err(|m| doc.error(Some(s.span()), &key.path, m))
}

/// ``the required key `K` is missing: expected …``, placed on the key's table.
pub fn missing(doc: &Doc<'_>, key: &Key) -> TomlError {
    doc.error(
        key.table.clone(),
        &key.path,
        format!(
            "the required key `{}` is missing: expected {}",
            key.name, key.expect
        ),
    )
}

impl<R, O, V: Value<R, O>> Check<R, O> for Required<V> {
    fn check(&self, doc: &Doc<'_>, key: &Key, v: Option<&Spanned<R>>) -> Result<O, TomlError> {
        match v {
            Some(s) => present(&self.0, doc, key, s),
            None => Err(missing(doc, key)),
        }
    }
}

impl<R, O, V: Value<R, O>> Check<R, Option<O>> for Optional<V> {
    fn check(
        &self,
        doc: &Doc<'_>,
        key: &Key,
        v: Option<&Spanned<R>>,
    ) -> Result<Option<O>, TomlError> {
        v.map(|s| present(&self.0, doc, key, s)).transpose()
    }
}

impl<R, O: Clone, V: Value<R, O>> Check<R, O> for Or<V, O> {
    fn check(&self, doc: &Doc<'_>, key: &Key, v: Option<&Spanned<R>>) -> Result<O, TomlError> {
        match v {
            Some(s) => present(&self.0, doc, key, s),
            None => Ok(self.1.clone()),
        }
    }
}

/// A number (`f64`, or each number of a list `[f64; N]`) within bounds; never NaN,
/// infinite only when allowed. Out of bounds: ``expected EXPECT, found X (out of
/// range)``.
#[derive(Debug, Clone, Copy, Default)]
pub struct Real {
    lo: Option<(f64, bool)>,
    hi: Option<(f64, bool)>,
    infinite: bool,
    use_at_most: Option<f64>,
}

/// Any finite number; narrow it with [`Real::above`], [`Real::at_most`], ….
pub fn real() -> Real {
    Real::default()
}

impl Real {
    /// Above `x` (exclusive).
    pub fn above(mut self, x: f64) -> Real {
        self.lo = Some((x, false));
        self
    }
    /// At least `x`.
    pub fn at_least(mut self, x: f64) -> Real {
        self.lo = Some((x, true));
        self
    }
    /// Below `x` (exclusive).
    pub fn below(mut self, x: f64) -> Real {
        self.hi = Some((x, false));
        self
    }
    /// At most `x`.
    pub fn at_most(mut self, x: f64) -> Real {
        self.hi = Some((x, true));
        self
    }
    /// From `lo` to `hi`, both included.
    pub fn within(self, lo: f64, hi: f64) -> Real {
        self.at_least(lo).at_most(hi)
    }
    /// `inf` (positive) is accepted too (e.g. "off").
    pub fn or_infinite(mut self) -> Real {
        self.infinite = true;
        self
    }
    /// Accepted above `x`, but `x` is what is used then.
    pub fn use_at_most(mut self, x: f64) -> Real {
        self.use_at_most = Some(x);
        self
    }

    fn fits(&self, x: f64) -> bool {
        let finite = x.is_finite() || (self.infinite && x == f64::INFINITY);
        let lo = self
            .lo
            .is_none_or(|(l, incl)| if incl { x >= l } else { x > l });
        let hi = match self.hi {
            Some(_) if x == f64::INFINITY && self.infinite => true,
            Some((h, incl)) => {
                if incl {
                    x <= h
                } else {
                    x < h
                }
            }
            None => true,
        };
        finite && lo && hi
    }

    fn used(&self, x: f64) -> f64 {
        self.use_at_most.map_or(x, |m| x.min(m))
    }
}
impl Absent for Real {}

impl Value<f64, f64> for Real {
    fn value(&self, _: &Doc<'_>, x: &f64, expect: &str) -> Result<f64, String> {
        if self.fits(*x) {
            Ok(self.used(*x))
        } else {
            Err(format!("expected {expect}, found {x:?} (out of range)"))
        }
    }
}

impl<const N: usize> Value<[f64; N], [f64; N]> for Real {
    fn value(&self, _: &Doc<'_>, v: &[f64; N], expect: &str) -> Result<[f64; N], String> {
        if v.iter().all(|x| self.fits(*x)) {
            Ok(v.map(|x| self.used(x)))
        } else {
            Err(format!("expected {expect}, found {v:?} (out of range)"))
        }
    }
}

/// A whole number from `lo` to `hi` (both included), as any integer type that holds
/// them. Out of range: ``expected EXPECT, found N (out of range)``.
#[derive(Debug, Clone, Copy)]
pub struct Int {
    lo: i64,
    hi: i64,
}

/// A whole number from `lo` to `hi`, both included.
pub fn int(lo: i64, hi: i64) -> Int {
    Int { lo, hi }
}
impl Absent for Int {}

impl<T: TryFrom<i64>> Value<i64, T> for Int {
    fn value(&self, _: &Doc<'_>, v: &i64, expect: &str) -> Result<T, String> {
        if (self.lo..=self.hi).contains(v) {
            T::try_from(*v).map_err(|_| format!("expected {expect}, found {v} (too large)"))
        } else {
            Err(format!("expected {expect}, found {v} (out of range)"))
        }
    }
}

/// true or false.
#[derive(Debug, Clone, Copy)]
pub struct Flag;
/// true or false.
pub fn flag() -> Flag {
    Flag
}
impl Absent for Flag {}
impl Value<bool, bool> for Flag {
    fn value(&self, _: &Doc<'_>, v: &bool, _: &str) -> Result<bool, String> {
        Ok(*v)
    }
}

/// Any text.
#[derive(Debug, Clone, Copy)]
pub struct Text;
/// Any text.
pub fn text() -> Text {
    Text
}
impl Absent for Text {}
impl Value<String, String> for Text {
    fn value(&self, _: &Doc<'_>, v: &String, _: &str) -> Result<String, String> {
        Ok(v.clone())
    }
}

/// An address `IP:PORT`.
#[derive(Debug, Clone, Copy)]
pub struct Address;
/// An address `IP:PORT` (surrounding spaces ignored).
pub fn address() -> Address {
    Address
}
impl Absent for Address {}
impl Value<String, SocketAddr> for Address {
    fn value(&self, _: &Doc<'_>, v: &String, expect: &str) -> Result<SocketAddr, String> {
        v.trim()
            .parse()
            .map_err(|_| format!("expected {expect}, found the text {v:?}"))
    }
}

/// A path, resolved against the file's directory when relative.
#[derive(Debug, Clone, Copy)]
pub struct FilePath {
    must_exist: bool,
    resolve: bool,
}
/// A file that must exist, resolved against the file's directory.
pub fn file() -> FilePath {
    FilePath {
        must_exist: true,
        resolve: true,
    }
}
/// A path, resolved against the file's directory, that need not exist.
pub fn path() -> FilePath {
    FilePath {
        must_exist: false,
        resolve: true,
    }
}
/// A non-empty path kept as written (a device: `/dev/ttyACM0`).
pub fn device() -> FilePath {
    FilePath {
        must_exist: false,
        resolve: false,
    }
}
impl Absent for FilePath {}
impl Value<String, PathBuf> for FilePath {
    fn value(&self, doc: &Doc<'_>, v: &String, expect: &str) -> Result<PathBuf, String> {
        if v.trim().is_empty() {
            return Err(format!("expected {expect}, found an empty text"));
        }
        if !self.resolve {
            return Ok(PathBuf::from(v));
        }
        let p = doc.resolve(v);
        if self.must_exist && !p.is_file() {
            return Err(format!("file not found: {}", p.display()));
        }
        Ok(p)
    }
}

/// A text that names a value: `parse` says which (`None`: ``expected EXPECT, found the
/// text "…"``).
#[derive(Debug, Clone, Copy)]
pub struct Parsed<F>(F);
/// A text that `parse` turns into a value.
pub fn parsed<O, F: Fn(&str) -> Option<O>>(parse: F) -> Parsed<F> {
    Parsed(parse)
}
impl<F> Absent for Parsed<F> {}
impl<O, F: Fn(&str) -> Option<O>> Value<String, O> for Parsed<F> {
    fn value(&self, _: &Doc<'_>, v: &String, expect: &str) -> Result<O, String> {
        (self.0)(v).ok_or_else(|| format!("expected {expect}, found the text {v:?}"))
    }
}

/// A value that `fit` accepts (`None`: ``expected EXPECT, found …``, the value as
/// written).
#[derive(Debug, Clone, Copy)]
pub struct Fits<F, R>(F, PhantomData<fn(&R)>);
/// A value that `fit` accepts and maps.
pub fn fits<R, O, F: Fn(&R) -> Option<O>>(fit: F) -> Fits<F, R> {
    Fits(fit, PhantomData)
}
impl<F, R> Absent for Fits<F, R> {}
impl<R: Debug, O, F: Fn(&R) -> Option<O>> Value<R, O> for Fits<F, R> {
    fn value(&self, _: &Doc<'_>, v: &R, expect: &str) -> Result<O, String> {
        (self.0)(v).ok_or_else(|| format!("expected {expect}, found {v:?}"))
    }
}

/// A value that `check` accepts, or says in plain words why not.
#[derive(Debug, Clone, Copy)]
pub struct Custom<F, R>(F, PhantomData<fn(&R)>);
/// A value that `check` accepts (`Err`: the whole message).
pub fn custom<R, O, F: Fn(&R) -> Result<O, String>>(check: F) -> Custom<F, R> {
    Custom(check, PhantomData)
}
impl<F, R> Absent for Custom<F, R> {}
impl<R, O, F: Fn(&R) -> Result<O, String>> Value<R, O> for Custom<F, R> {
    fn value(&self, _: &Doc<'_>, v: &R, _: &str) -> Result<O, String> {
        (self.0)(v)
    }
}

/// A check written out: `f` gets the document, the key and the value as written
/// (absent: `None`) and places its own errors (a map whose entries each have a place).
#[derive(Debug, Clone, Copy)]
pub struct With<F>(F);
/// A check written out (see [`With`]).
pub fn with<R, O, F>(f: F) -> With<F>
where
    F: Fn(&Doc<'_>, &Key, Option<&Spanned<R>>) -> Result<O, TomlError>,
{
    With(f)
}
impl<R, O, F> Check<R, O> for With<F>
where
    F: Fn(&Doc<'_>, &Key, Option<&Spanned<R>>) -> Result<O, TomlError>,
{
    fn check(&self, doc: &Doc<'_>, key: &Key, v: Option<&Spanned<R>>) -> Result<O, TomlError> {
        (self.0)(doc, key, v)
    }
}

/// A table declared by [`toml_table!`](crate::toml_table), given its `args`; absent,
/// every key takes its default.
#[derive(Debug, Clone, Copy)]
pub struct Sub<A>(A);
/// A sub-table (see [`Sub`]).
pub fn table<A>(args: A) -> Sub<A> {
    Sub(args)
}
impl<T: TomlTable> Check<T::Raw, T> for Sub<T::Args> {
    fn check(&self, doc: &Doc<'_>, key: &Key, v: Option<&Spanned<T::Raw>>) -> Result<T, TomlError> {
        T::from_toml(
            v.map(Spanned::get_ref),
            v.map(Spanned::span),
            doc,
            &key.path,
            self.0.clone(),
        )
    }
}

/// An optional table: `None` when absent.
#[derive(Debug, Clone, Copy)]
pub struct OptSub<A>(A);
/// An optional sub-table (see [`OptSub`]).
pub fn optional_table<A>(args: A) -> OptSub<A> {
    OptSub(args)
}
impl<T: TomlTable> Check<T::Raw, Option<T>> for OptSub<T::Args> {
    fn check(
        &self,
        doc: &Doc<'_>,
        key: &Key,
        v: Option<&Spanned<T::Raw>>,
    ) -> Result<Option<T>, TomlError> {
        v.map(|s| {
            T::from_toml(
                Some(s.get_ref()),
                Some(s.span()),
                doc,
                &key.path,
                self.0.clone(),
            )
        })
        .transpose()
    }
}

/// An array of tables (`[[sensor]]`), each checked; absent: none.
#[derive(Debug, Clone, Copy)]
pub struct Subs<A>(A);
/// An array of tables (see [`Subs`]).
pub fn tables<A>(args: A) -> Subs<A> {
    Subs(args)
}
impl<T: TomlTable> Check<Vec<Spanned<T::Raw>>, Vec<T>> for Subs<T::Args> {
    fn check(
        &self,
        doc: &Doc<'_>,
        key: &Key,
        v: Option<&Spanned<Vec<Spanned<T::Raw>>>>,
    ) -> Result<Vec<T>, TomlError> {
        let Some(all) = v else {
            return Ok(Vec::new());
        };
        all.get_ref()
            .iter()
            .enumerate()
            .map(|(i, s)| {
                T::from_toml(
                    Some(s.get_ref()),
                    Some(s.span()),
                    doc,
                    &format!("{}[{i}]", key.path),
                    self.0.clone(),
                )
            })
            .collect()
    }
}

/// Checks that a table's key list and its serde shape agree, through the parser: a file
/// setting an unknown key in each table must be refused naming exactly the declared
/// keys, and every key must say what it expects. For tests (`T` the top-level table);
/// `Err` says what disagrees.
pub fn keys_agree<T: TomlTable>() -> Result<(), String> {
    fn walk<R: DeserializeOwned>(keys: &[KeySpec], path: &str, depth: usize) -> Result<(), String> {
        let probe = "zz_not_a_key";
        let mut want: Vec<&str> = keys.iter().map(|k| k.key).collect();
        want.sort_unstable();
        if want.contains(&"*") {
            return Ok(());
        }
        let texts = if path.is_empty() {
            vec![format!("{probe} = 1\n")]
        } else {
            vec![
                format!("[{path}]\n{probe} = 1\n"),
                format!("[[{path}]]\n{probe} = 1\n"),
            ]
        };
        let mut known = None;
        for t in &texts {
            let doc = toml_edit::Document::parse(t.as_str()).map_err(|e| e.to_string())?;
            if let Err(e) = super::de::from_table::<R>(doc.as_table())
                && let super::de::Kind::UnknownKey { key, known: k } = e.kind
                && key == probe
            {
                known = Some(k);
                break;
            }
        }
        let Some(known) = known else {
            return Err(format!("`{path}`: an unknown key is not refused"));
        };
        let mut got: Vec<&str> = known.to_vec();
        got.sort_unstable();
        if got != want {
            return Err(format!(
                "`{path}`: the shape has keys {got:?}, the table {want:?}"
            ));
        }
        for k in keys {
            let p = if path.is_empty() {
                k.key.to_string()
            } else {
                format!("{path}.{}", k.key)
            };
            if k.expect.trim().is_empty() {
                return Err(format!("`{p}` says nothing of what it expects"));
            }
            if !k.sub.is_empty() && depth < 8 {
                walk::<R>(k.sub, &p, depth + 1)?;
            }
        }
        Ok(())
    }
    walk::<T::Raw>(T::KEYS, "", 0)
}

/// Declares a table of a TOML file, each key once (name, type, check, expectation), and
/// writes from it the validated struct, its serde shape `$raw` (every key optional, with
/// its place; unknown keys refused), its [`KeySpec`] table and its checked construction
/// ([`TomlTable`]). The crate using it needs `serde` (derive) as a dependency.
///
/// ```ignore
/// toml_table! {
///     /// `[serve]`: the live stream.
///     #[derive(Debug, Clone, PartialEq)]
///     pub struct Serve / RawServe () {
///         /// Most clients served at once.
///         pub max_clients: usize = int(1, 10_000).or(32), "a whole number of clients, 1 to 10000";
///         /// Kept as `looping`, written `loop`.
///         pub looping = "loop": bool = flag().or(true), "true or false";
///         /// A type written as another shape (`as`), with the expectation of its entries.
///         pub ids: Vec<(String, i64)> as BTreeMap<String, Spanned<i64>> = with(ids),
///             "a table of ids", "*" => "a whole number";
///     }
/// }
/// ```
///
/// The checks run in declaration order, as `let FIELD: TYPE = CHECK`: a check may use
/// the fields declared before it and the table's arguments (`(hw: bool)` after the raw
/// struct's name, given by whoever reads the table: [`table`]`((true,))`).
#[macro_export]
macro_rules! toml_table {
    (@raw $ty:ty) => { <$ty as $crate::tomlfile::TomlValue>::Raw };
    (@raw $ty:ty, $raw:ty) => { $raw };
    (@sub $ty:ty) => { <$ty as $crate::tomlfile::TomlValue>::KEYS };
    (@sub $ty:ty, $raw:ty) => { &[] };
    (@key $field:ident) => { stringify!($field) };
    (@key $field:ident, $key:literal) => { $key };
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident / $raw:ident ( $($arg:ident : $argty:ty),* $(,)? ) {
            $(
                $(#[$fmeta:meta])*
                $fvis:vis $field:ident $(= $key:literal)? : $ty:ty $(as $rty:ty)? = $check:expr,
                    $expect:literal $(, $subkey:literal => $subexpect:literal)* ;
            )*
        }
    ) => {
        $(#[$meta])*
        $vis struct $name {
            $( $(#[$fmeta])* $fvis $field: $ty, )*
        }

        #[doc = concat!("[`", stringify!($name), "`] as written in the file: every key optional, with its place.")]
        #[derive(::serde::Deserialize, Default, Debug)]
        #[serde(deny_unknown_fields)]
        $vis struct $raw {
            $(
                #[doc = $expect]
                $(#[serde(rename = $key)])?
                pub $field: ::core::option::Option<
                    $crate::tomlfile::Spanned<$crate::toml_table!(@raw $ty $(, $rty)?)>
                >,
            )*
        }

        impl $crate::tomlfile::TomlValue for $name {
            type Raw = $raw;
            const KEYS: &'static [$crate::tomlfile::KeySpec] =
                <$name as $crate::tomlfile::TomlTable>::KEYS;
        }

        impl $crate::tomlfile::TomlTable for $name {
            type Raw = $raw;
            type Args = ($($argty,)*);
            const KEYS: &'static [$crate::tomlfile::KeySpec] = &[
                $(
                    $crate::tomlfile::KeySpec {
                        key: $crate::toml_table!(@key $field $(, $key)?),
                        expect: $expect,
                        sub: {
                            const SUB: &[$crate::tomlfile::KeySpec] = &[
                                $($crate::tomlfile::KeySpec {
                                    key: $subkey,
                                    expect: $subexpect,
                                    sub: &[],
                                }),*
                            ];
                            if SUB.is_empty() {
                                $crate::toml_table!(@sub $ty $(, $rty)?)
                            } else {
                                SUB
                            }
                        },
                    },
                )*
            ];

            #[allow(unused_variables, clippy::unused_unit, clippy::let_unit_value)]
            fn from_toml(
                raw: ::core::option::Option<&$raw>,
                span: ::core::option::Option<::core::ops::Range<usize>>,
                doc: &$crate::tomlfile::Doc<'_>,
                path: &str,
                args: Self::Args,
            ) -> ::core::result::Result<Self, $crate::tomlfile::TomlError> {
                let ($($arg,)*) = args;
                let empty = <$raw as ::core::default::Default>::default();
                let raw = raw.unwrap_or(&empty);
                $(
                    let $field: $ty = $crate::tomlfile::Check::check(
                        &$check,
                        doc,
                        &$crate::tomlfile::Key::new(
                            path,
                            $crate::toml_table!(@key $field $(, $key)?),
                            $expect,
                            span.clone(),
                        ),
                        raw.$field.as_ref(),
                    )?;
                )*
                Ok($name { $($field),* })
            }
        }
    };
}
