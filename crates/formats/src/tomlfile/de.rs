//! A serde deserializer over a parsed TOML document (`toml_edit`, which keeps every key's
//! and value's place in the text) whose error is structured: what kind of fault, at which
//! key path, at which byte span. The messages of [`super`] are built from these parts, not
//! from any parser's wording.
//!
//! `toml::Spanned<T>` fields get the span of their value (tables: of their header), as
//! with the `toml` crate's own deserializer.

use std::fmt;
use std::ops::Range;

use serde::de::{self, DeserializeSeed, IntoDeserializer, Unexpected, Visitor};
use toml_edit::{Item, Table, Value};

/// One step of a key path: a key, or an index into an array (of tables).
#[derive(Debug, Clone, PartialEq)]
pub enum Seg {
    /// A table's key.
    Key(String),
    /// An array's element.
    Index(usize),
}

/// What a value was, in the document, when it was not what the shape wanted.
#[derive(Debug, Clone, PartialEq)]
pub enum Found {
    /// Text.
    Text(String),
    /// A whole number.
    Int(i64),
    /// A number with a fraction or exponent.
    Float(f64),
    /// true or false.
    Bool(bool),
    /// A table.
    Table,
    /// A list.
    List,
    /// Anything else, as serde names it.
    Other(String),
}

impl Found {
    fn of(u: Unexpected<'_>) -> Found {
        match u {
            Unexpected::Bool(b) => Found::Bool(b),
            Unexpected::Signed(i) => Found::Int(i),
            Unexpected::Unsigned(u) => {
                i64::try_from(u).map_or(Found::Other(u.to_string()), Found::Int)
            }
            Unexpected::Float(f) => Found::Float(f),
            Unexpected::Char(c) => Found::Text(c.to_string()),
            Unexpected::Str(s) => Found::Text(s.to_string()),
            Unexpected::Map => Found::Table,
            Unexpected::Seq => Found::List,
            other => Found::Other(other.to_string()),
        }
    }
}

/// The kind of a fault in a document's shape.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    /// A value of the wrong type, or of the right type but not allowed: what it was, and
    /// what the shape expected (serde's description of the type).
    Type {
        /// The value found.
        found: Found,
        /// What was expected, as serde describes the type.
        expected: String,
    },
    /// A list of the wrong length.
    Length {
        /// Its length.
        len: usize,
        /// What was expected.
        expected: String,
    },
    /// A key the table does not have.
    UnknownKey {
        /// The key.
        key: String,
        /// The keys the table has.
        known: &'static [&'static str],
    },
    /// A text that names none of the choices.
    UnknownChoice {
        /// The text.
        value: String,
        /// The choices.
        known: &'static [&'static str],
    },
    /// A required key that is not there (the path is its table's).
    Missing(&'static str),
    /// A key given twice.
    Duplicate(&'static str),
    /// Anything else a `Deserialize` impl says.
    Other(String),
}

/// A fault in a document's shape: its kind, the key path to it and its byte span.
#[derive(Debug, Clone, PartialEq)]
pub struct DeError {
    /// What is wrong.
    pub kind: Kind,
    /// Where, as keys and indices from the document's root.
    pub path: Vec<Seg>,
    /// Where, as a byte range of the text (the innermost place known).
    pub span: Option<Range<usize>>,
}

impl DeError {
    fn new(kind: Kind) -> DeError {
        DeError {
            kind,
            path: Vec::new(),
            span: None,
        }
    }

    /// This error, seen from one level up: `seg` before its path, `span` if it has none.
    fn at(mut self, seg: Seg, span: Option<Range<usize>>) -> DeError {
        self.path.insert(0, seg);
        if self.span.is_none() {
            self.span = span;
        }
        self
    }

    fn or_span(mut self, span: Option<Range<usize>>) -> DeError {
        if self.span.is_none() {
            self.span = span;
        }
        self
    }
}

impl fmt::Display for DeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:?} at {:?}", self.kind, self.path)
    }
}

impl std::error::Error for DeError {}

impl de::Error for DeError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        DeError::new(Kind::Other(msg.to_string()))
    }
    fn invalid_type(unexp: Unexpected<'_>, exp: &dyn de::Expected) -> Self {
        DeError::new(Kind::Type {
            found: Found::of(unexp),
            expected: exp.to_string(),
        })
    }
    fn invalid_value(unexp: Unexpected<'_>, exp: &dyn de::Expected) -> Self {
        Self::invalid_type(unexp, exp)
    }
    fn invalid_length(len: usize, exp: &dyn de::Expected) -> Self {
        DeError::new(Kind::Length {
            len,
            expected: exp.to_string(),
        })
    }
    fn unknown_variant(variant: &str, expected: &'static [&'static str]) -> Self {
        DeError::new(Kind::UnknownChoice {
            value: variant.to_string(),
            known: expected,
        })
    }
    fn unknown_field(field: &str, expected: &'static [&'static str]) -> Self {
        DeError::new(Kind::UnknownKey {
            key: field.to_string(),
            known: expected,
        })
    }
    fn missing_field(field: &'static str) -> Self {
        DeError::new(Kind::Missing(field))
    }
    fn duplicate_field(field: &'static str) -> Self {
        DeError::new(Kind::Duplicate(field))
    }
}

/// Deserializes `T` from the root table of a parsed document.
pub fn from_table<T: de::DeserializeOwned>(root: &Table) -> Result<T, DeError> {
    T::deserialize(ItemDe::Table(root))
}

/// A deserializer for one place of the document.
#[derive(Clone, Copy)]
enum ItemDe<'a> {
    /// A table (`[x]`, `[[x]]` element, the root, a dotted table).
    Table(&'a Table),
    /// A value (inline tables and arrays included).
    Value(&'a Value),
    /// An array of tables.
    Tables(&'a toml_edit::ArrayOfTables),
    /// No item (a parsed document binds none to a key; kept total all the same).
    Nothing,
}

impl<'a> ItemDe<'a> {
    fn of(item: &'a Item) -> ItemDe<'a> {
        match item {
            Item::Table(t) => ItemDe::Table(t),
            Item::ArrayOfTables(a) => ItemDe::Tables(a),
            Item::Value(v) => ItemDe::Value(v),
            Item::None => ItemDe::Nothing,
        }
    }

    fn span(&self) -> Option<Range<usize>> {
        match self {
            ItemDe::Table(t) => t.span(),
            ItemDe::Value(v) => v.span(),
            ItemDe::Tables(a) => a.span().or_else(|| a.iter().next().and_then(Table::span)),
            ItemDe::Nothing => None,
        }
    }
}

impl<'de> IntoDeserializer<'de, DeError> for ItemDe<'_> {
    type Deserializer = Self;
    fn into_deserializer(self) -> Self {
        self
    }
}

impl<'de> de::Deserializer<'de> for ItemDe<'_> {
    type Error = DeError;

    fn deserialize_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DeError> {
        let span = self.span();
        let r = match self {
            ItemDe::Nothing => visitor.visit_unit(),
            ItemDe::Table(t) => visitor.visit_map(TableAccess::of_table(t)),
            ItemDe::Tables(a) => visitor.visit_seq(SeqAccess {
                items: a.iter().map(ItemDe::Table).collect(),
                at: 0,
            }),
            ItemDe::Value(v) => match v {
                Value::String(s) => visitor.visit_str(s.value()),
                Value::Integer(i) => visitor.visit_i64(*i.value()),
                Value::Float(x) => visitor.visit_f64(*x.value()),
                Value::Boolean(b) => visitor.visit_bool(*b.value()),
                Value::Datetime(d) => visitor.visit_str(&d.value().to_string()),
                Value::Array(a) => visitor.visit_seq(SeqAccess {
                    items: a.iter().map(ItemDe::Value).collect(),
                    at: 0,
                }),
                Value::InlineTable(t) => visitor.visit_map(TableAccess::of_inline(t)),
            },
        };
        r.map_err(|e| e.or_span(span))
    }

    fn deserialize_option<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DeError> {
        match self {
            ItemDe::Nothing => visitor.visit_none(),
            some => visitor.visit_some(some),
        }
    }

    fn deserialize_newtype_struct<V: Visitor<'de>>(
        self,
        _name: &'static str,
        visitor: V,
    ) -> Result<V::Value, DeError> {
        visitor.visit_newtype_struct(self)
    }

    fn deserialize_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, DeError> {
        if serde_spanned::de::is_spanned(name) {
            let span = self.span().unwrap_or(0..0);
            return visitor.visit_map(serde_spanned::de::SpannedDeserializer::new(self, span));
        }
        let _ = fields;
        self.deserialize_any(visitor)
    }

    fn deserialize_enum<V: Visitor<'de>>(
        self,
        _name: &'static str,
        _variants: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, DeError> {
        let span = self.span();
        match self {
            ItemDe::Value(Value::String(s)) => visitor
                .visit_enum(s.value().as_str().into_deserializer())
                .map_err(|e: DeError| e.or_span(span)),
            other => other.deserialize_any(visitor),
        }
    }

    fn deserialize_ignored_any<V: Visitor<'de>>(self, visitor: V) -> Result<V::Value, DeError> {
        visitor.visit_unit()
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string
        bytes byte_buf unit unit_struct seq tuple tuple_struct map identifier
    }
}

/// The entries of a table, with each key's span.
struct TableAccess<'a> {
    entries: Vec<(&'a str, Option<Range<usize>>, ItemDe<'a>)>,
    at: usize,
}

impl<'a> TableAccess<'a> {
    fn of_table(t: &'a Table) -> TableAccess<'a> {
        let entries = t
            .iter()
            .map(|(k, item)| {
                let span = t.get_key_value(k).and_then(|(key, _)| key.span());
                (k, span, ItemDe::of(item))
            })
            .collect();
        TableAccess { entries, at: 0 }
    }

    fn of_inline(t: &'a toml_edit::InlineTable) -> TableAccess<'a> {
        let entries = t
            .iter()
            .map(|(k, v)| {
                let span = t.get_key_value(k).and_then(|(key, _)| key.span());
                (k, span, ItemDe::Value(v))
            })
            .collect();
        TableAccess { entries, at: 0 }
    }
}

impl<'de> de::MapAccess<'de> for TableAccess<'_> {
    type Error = DeError;

    fn next_key_seed<K: DeserializeSeed<'de>>(
        &mut self,
        seed: K,
    ) -> Result<Option<K::Value>, DeError> {
        let Some((k, span, _)) = self.entries.get(self.at) else {
            return Ok(None);
        };
        let key: de::value::StrDeserializer<'_, DeError> = (*k).into_deserializer();
        seed.deserialize(key)
            .map(Some)
            .map_err(|e| e.at(Seg::Key(k.to_string()), span.clone()))
    }

    fn next_value_seed<V: DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, DeError> {
        let (k, _, item) = self.entries[self.at].clone();
        self.at += 1;
        let span = item.span();
        seed.deserialize(item)
            .map_err(|e| e.at(Seg::Key(k.to_string()), span))
    }
}

/// The elements of an array, or the tables of an array of tables.
struct SeqAccess<'a> {
    items: Vec<ItemDe<'a>>,
    at: usize,
}

impl<'de> de::SeqAccess<'de> for SeqAccess<'_> {
    type Error = DeError;

    fn next_element_seed<T: DeserializeSeed<'de>>(
        &mut self,
        seed: T,
    ) -> Result<Option<T::Value>, DeError> {
        let Some(item) = self.items.get(self.at).copied() else {
            return Ok(None);
        };
        let i = self.at;
        self.at += 1;
        let span = item.span();
        seed.deserialize(item)
            .map(Some)
            .map_err(|e| e.at(Seg::Index(i), span))
    }

    fn size_hint(&self) -> Option<usize> {
        Some(self.items.len() - self.at)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Raw {
        #[serde(default)]
        s: Vec<S>,
        t: Option<toml::Spanned<f64>>,
    }
    #[derive(serde::Deserialize, Debug)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct S {
        port: String,
    }

    fn err(text: &str) -> DeError {
        let doc = toml_edit::Document::parse(text).unwrap();
        from_table::<Raw>(doc.as_table()).unwrap_err()
    }

    #[test]
    fn errors_carry_kind_path_and_span() {
        let text = "[[s]]\nport = \"a\"\n[[s]]\nport = 7\n";
        let e = err(text);
        assert_eq!(
            e.kind,
            Kind::Type {
                found: Found::Int(7),
                expected: "a string".into()
            }
        );
        assert_eq!(
            e.path,
            [Seg::Key("s".into()), Seg::Index(1), Seg::Key("port".into())]
        );
        assert_eq!(&text[e.span.unwrap()], "7");
        let text = "t = 1.5\nu = 2\n";
        let e = err(text);
        assert!(
            matches!(e.kind, Kind::UnknownKey { ref key, known } if key == "u" && known == ["s", "t"])
        );
        assert_eq!(&text[e.span.unwrap()], "u");
        let e = err("[[s]]\n");
        assert_eq!(e.kind, Kind::Missing("port"));
        assert_eq!(e.path, [Seg::Key("s".into()), Seg::Index(0)]);
        // A Spanned value gets its value's place.
        let text = "t = 2.5\n";
        let doc = toml_edit::Document::parse(text).unwrap();
        let r: Raw = from_table(doc.as_table()).unwrap();
        assert_eq!(&text[r.t.unwrap().span()], "2.5");
    }
}
