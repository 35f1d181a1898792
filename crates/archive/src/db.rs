//! The two databases behind [`crate::Archive`]: SQLite beside the recordings (the default)
//! and a clinic's PostgreSQL server (`[archive] url`). One small interface over both:
//! statements are written once with SQLite's `?N` placeholders (turned into `$N` for
//! PostgreSQL), their parameters and columns are [`Val`]ues.

use std::cell::RefCell;

use anyhow::{Context, Result, bail};
use postgres::types::{IsNull, ToSql, Type, to_sql_checked};

/// A parameter or a column's value.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Val {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
    Bytes(Vec<u8>),
}

impl From<&str> for Val {
    fn from(v: &str) -> Val {
        Val::Text(v.to_string())
    }
}
impl From<&String> for Val {
    fn from(v: &String) -> Val {
        Val::Text(v.clone())
    }
}
impl From<String> for Val {
    fn from(v: String) -> Val {
        Val::Text(v)
    }
}
impl From<i64> for Val {
    fn from(v: i64) -> Val {
        Val::Int(v)
    }
}
impl From<f64> for Val {
    fn from(v: f64) -> Val {
        Val::Real(v)
    }
}
impl From<bool> for Val {
    fn from(v: bool) -> Val {
        Val::Int(i64::from(v))
    }
}
impl From<Vec<u8>> for Val {
    fn from(v: Vec<u8>) -> Val {
        Val::Bytes(v)
    }
}
impl<T: Into<Val>> From<Option<T>> for Val {
    fn from(v: Option<T>) -> Val {
        v.map_or(Val::Null, Into::into)
    }
}

/// The parameters of a statement: `vals![a, b, c]`.
macro_rules! vals {
    ($($v:expr),* $(,)?) => { &[$($crate::db::Val::from($v)),*][..] };
}
pub(crate) use vals;

/// What a column's [`Val`] becomes.
pub(crate) trait FromVal: Sized {
    fn from_val(v: &Val) -> Option<Self>;
}
impl FromVal for i64 {
    fn from_val(v: &Val) -> Option<i64> {
        match v {
            Val::Int(i) => Some(*i),
            _ => None,
        }
    }
}
impl FromVal for f64 {
    fn from_val(v: &Val) -> Option<f64> {
        match v {
            Val::Real(x) => Some(*x),
            Val::Int(i) => Some(*i as f64),
            _ => None,
        }
    }
}
impl FromVal for bool {
    fn from_val(v: &Val) -> Option<bool> {
        match v {
            Val::Int(i) => Some(*i != 0),
            _ => None,
        }
    }
}
impl FromVal for String {
    fn from_val(v: &Val) -> Option<String> {
        match v {
            Val::Text(s) => Some(s.clone()),
            _ => None,
        }
    }
}
impl FromVal for Vec<u8> {
    fn from_val(v: &Val) -> Option<Vec<u8>> {
        match v {
            Val::Bytes(b) => Some(b.clone()),
            Val::Text(s) => Some(s.clone().into_bytes()),
            _ => None,
        }
    }
}
impl<T: FromVal> FromVal for Option<T> {
    fn from_val(v: &Val) -> Option<Option<T>> {
        match v {
            Val::Null => Some(None),
            v => T::from_val(v).map(Some),
        }
    }
}

/// One result row.
#[derive(Clone, Debug)]
pub(crate) struct Row(pub Vec<Val>);

impl Row {
    /// Column `i` as a `T`; an error names the column when it is missing or of another
    /// type (a damaged or foreign database).
    pub fn get<T: FromVal>(&self, i: usize) -> Result<T> {
        let v = self
            .0
            .get(i)
            .with_context(|| format!("the archive's query has no column {i}"))?;
        T::from_val(v).with_context(|| {
            format!(
                "the archive's column {i} holds {v:?}, not a {}",
                std::any::type_name::<T>()
            )
        })
    }
}

/// An open database.
pub(crate) enum Db {
    Lite(rusqlite::Connection),
    /// A PostgreSQL client (its calls take `&mut`: one archive is used by one thread).
    Pg(RefCell<postgres::Client>),
}

/// `?N` → `$N` (the statements hold no `?` elsewhere).
fn pg_sql(sql: &str) -> String {
    sql.replace('?', "$")
}

impl ToSql for Val {
    fn to_sql(
        &self,
        ty: &Type,
        out: &mut postgres::types::private::BytesMut,
    ) -> std::result::Result<IsNull, Box<dyn std::error::Error + Sync + Send>> {
        match self {
            Val::Null => Ok(IsNull::Yes),
            Val::Int(i) if *ty == Type::INT4 => i32::try_from(*i)?.to_sql(ty, out),
            Val::Int(i) if *ty == Type::INT2 => i16::try_from(*i)?.to_sql(ty, out),
            Val::Int(i) if *ty == Type::FLOAT8 => (*i as f64).to_sql(ty, out),
            Val::Int(i) if *ty == Type::BOOL => (*i != 0).to_sql(ty, out),
            Val::Int(i) => i.to_sql(ty, out),
            Val::Real(x) if *ty == Type::FLOAT4 => (*x as f32).to_sql(ty, out),
            Val::Real(x) => x.to_sql(ty, out),
            Val::Text(s) => s.as_str().to_sql(ty, out),
            Val::Bytes(b) => b.as_slice().to_sql(ty, out),
        }
    }

    fn accepts(_: &Type) -> bool {
        // each value is checked against the column's type in `to_sql` (through the
        // checked conversion of the inner value)
        true
    }

    to_sql_checked!();
}

/// A PostgreSQL column as a [`Val`].
fn pg_val(row: &postgres::Row, i: usize) -> Result<Val> {
    let ty = row.columns()[i].type_();
    let v = if *ty == Type::INT8 {
        row.try_get::<_, Option<i64>>(i)?.map(Val::Int)
    } else if *ty == Type::INT4 {
        row.try_get::<_, Option<i32>>(i)?
            .map(|v| Val::Int(v.into()))
    } else if *ty == Type::INT2 {
        row.try_get::<_, Option<i16>>(i)?
            .map(|v| Val::Int(v.into()))
    } else if *ty == Type::FLOAT8 {
        row.try_get::<_, Option<f64>>(i)?.map(Val::Real)
    } else if *ty == Type::FLOAT4 {
        row.try_get::<_, Option<f32>>(i)?
            .map(|v| Val::Real(v.into()))
    } else if *ty == Type::BOOL {
        row.try_get::<_, Option<bool>>(i)?
            .map(|v| Val::Int(v.into()))
    } else if *ty == Type::BYTEA {
        row.try_get::<_, Option<Vec<u8>>>(i)?.map(Val::Bytes)
    } else if [Type::TEXT, Type::VARCHAR, Type::BPCHAR, Type::NAME].contains(ty) {
        row.try_get::<_, Option<String>>(i)?.map(Val::Text)
    } else {
        bail!("the archive's column {i} has PostgreSQL type {ty}, which it does not use");
    };
    Ok(v.unwrap_or(Val::Null))
}

fn lite_val(v: rusqlite::types::ValueRef<'_>) -> Val {
    use rusqlite::types::ValueRef;
    match v {
        ValueRef::Null => Val::Null,
        ValueRef::Integer(i) => Val::Int(i),
        ValueRef::Real(x) => Val::Real(x),
        ValueRef::Text(t) => Val::Text(String::from_utf8_lossy(t).into_owned()),
        ValueRef::Blob(b) => Val::Bytes(b.to_vec()),
    }
}

impl rusqlite::ToSql for Val {
    fn to_sql(&self, a: rusqlite::types::Assign<'_>) -> rusqlite::Result<()> {
        match self {
            Val::Null => a.assign_null(),
            Val::Int(i) => a.assign_int(*i),
            Val::Real(x) => a.assign_real(*x),
            Val::Text(s) => a.assign_transient_text(s),
            Val::Bytes(b) => a.assign_transient_blob(b),
        }
    }
}

impl Db {
    /// True for PostgreSQL.
    pub fn is_pg(&self) -> bool {
        matches!(self, Db::Pg(_))
    }

    /// Runs one statement; returns the rows it changed.
    pub fn exec(&self, sql: &str, params: &[Val]) -> Result<u64> {
        match self {
            Db::Lite(c) => Ok(c.execute(sql, rusqlite::params_from_iter(params.iter()))? as u64),
            Db::Pg(c) => {
                let p: Vec<&(dyn ToSql + Sync)> =
                    params.iter().map(|v| v as &(dyn ToSql + Sync)).collect();
                Ok(c.borrow_mut().execute(pg_sql(sql).as_str(), &p)?)
            }
        }
    }

    /// Runs one query; returns its rows.
    pub fn query(&self, sql: &str, params: &[Val]) -> Result<Vec<Row>> {
        match self {
            Db::Lite(c) => {
                let mut st = c.prepare(sql)?;
                let n = st.column_count();
                let rows = st.query_map(rusqlite::params_from_iter(params.iter()), |r| {
                    (0..n)
                        .map(|i| r.get_ref(i).map(lite_val))
                        .collect::<rusqlite::Result<Vec<Val>>>()
                        .map(Row)
                })?;
                Ok(rows.collect::<rusqlite::Result<_>>()?)
            }
            Db::Pg(c) => {
                let p: Vec<&(dyn ToSql + Sync)> =
                    params.iter().map(|v| v as &(dyn ToSql + Sync)).collect();
                let rows = c.borrow_mut().query(pg_sql(sql).as_str(), &p)?;
                rows.iter()
                    .map(|r| (0..r.len()).map(|i| pg_val(r, i)).collect::<Result<_>>())
                    .map(|r| r.map(Row))
                    .collect()
            }
        }
    }

    /// The first row of a query, if any.
    pub fn query_opt(&self, sql: &str, params: &[Val]) -> Result<Option<Row>> {
        Ok(self.query(sql, params)?.into_iter().next())
    }

    /// The first column of the first row.
    #[cfg(test)]
    pub fn one<T: FromVal>(&self, sql: &str, params: &[Val]) -> Result<T> {
        self.query_opt(sql, params)?
            .context("the archive's query returned no row")?
            .get(0)
    }

    /// Statements without parameters, separated by `;`.
    pub fn batch(&self, sql: &str) -> Result<()> {
        match self {
            Db::Lite(c) => c.execute_batch(sql)?,
            Db::Pg(c) => c.borrow_mut().batch_execute(sql)?,
        }
        Ok(())
    }

    /// Runs `f` in a transaction: committed when it returns `Ok`, rolled back otherwise.
    pub fn transaction<T>(&self, f: impl FnOnce(&Db) -> Result<T>) -> Result<T> {
        self.batch("BEGIN")?;
        match f(self) {
            Ok(v) => {
                self.batch("COMMIT")?;
                Ok(v)
            }
            Err(e) => {
                let _ = self.batch("ROLLBACK");
                Err(e)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn placeholders_and_values_round_trip_on_sqlite() {
        assert_eq!(pg_sql("a = ?1 OR b = ?12"), "a = $1 OR b = $12");
        let db = Db::Lite(rusqlite::Connection::open_in_memory().unwrap());
        db.batch("CREATE TABLE t (i INTEGER, x REAL, s TEXT, b BLOB)")
            .unwrap();
        db.exec(
            "INSERT INTO t VALUES (?1, ?2, ?3, ?4)",
            vals![7i64, 1.5, "é", vec![0u8, 255]],
        )
        .unwrap();
        db.exec(
            "INSERT INTO t VALUES (?1, ?2, ?3, ?4)",
            vals![None::<i64>, None::<f64>, None::<String>, None::<Vec<u8>>],
        )
        .unwrap();
        let rows = db
            .query("SELECT i, x, s, b FROM t ORDER BY i", &[])
            .unwrap();
        assert_eq!(rows[0].get::<Option<i64>>(0).unwrap(), None);
        assert_eq!(rows[1].get::<i64>(0).unwrap(), 7);
        assert_eq!(rows[1].get::<f64>(1).unwrap(), 1.5);
        assert_eq!(rows[1].get::<String>(2).unwrap(), "é");
        assert_eq!(rows[1].get::<Vec<u8>>(3).unwrap(), vec![0, 255]);
        // a wrong type is an error naming the column, not a panic
        let e = rows[1].get::<i64>(2).unwrap_err();
        assert!(format!("{e:#}").contains("column 2"), "{e:#}");
        assert!(rows[1].get::<i64>(9).is_err());
    }

    #[test]
    fn a_failed_transaction_is_rolled_back() {
        let db = Db::Lite(rusqlite::Connection::open_in_memory().unwrap());
        db.batch("CREATE TABLE t (i INTEGER)").unwrap();
        let r: Result<()> = db.transaction(|d| {
            d.exec("INSERT INTO t VALUES (1)", &[])?;
            bail!("no")
        });
        assert!(r.is_err());
        assert_eq!(db.one::<i64>("SELECT COUNT(*) FROM t", &[]).unwrap(), 0);
    }
}
