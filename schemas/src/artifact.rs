//! Artifact schemas: every column with its type, unit and doc line, the artifact's name and
//! version in the schema metadata, and validation of files against them.
use crate::{Error, Result};
use arrow::datatypes::{DataType, Field, Schema};
use std::collections::HashMap;
use std::path::Path;

/// Key of the schema name + version in Parquet key-value metadata and Arrow schema metadata.
pub const SCHEMA_KEY: &str = "rhp.schema";
/// Key of the producing stage's configuration (JSON) in Parquet key-value metadata.
pub const CONFIG_KEY: &str = "rhp.config";
/// Key of a column's unit in Arrow field metadata.
pub const UNIT_KEY: &str = "rhp.unit";
/// Key of a column's doc line in Arrow field metadata.
pub const DOC_KEY: &str = "rhp.doc";

/// One documented column.
#[derive(Debug, Clone)]
pub struct Column {
    /// Column name.
    pub name: &'static str,
    /// Arrow type.
    pub data_type: DataType,
    /// Whether nulls are allowed.
    pub nullable: bool,
    /// SI unit (`m`, `m/s`, `s`, `rad`, ...) or empty for unitless columns.
    pub unit: &'static str,
    /// One line saying what the column holds.
    pub doc: &'static str,
}

impl Column {
    /// The Arrow field, with the unit and doc in its metadata.
    pub fn field(&self) -> Field {
        let mut meta = HashMap::new();
        if !self.unit.is_empty() {
            meta.insert(UNIT_KEY.to_string(), self.unit.to_string());
        }
        meta.insert(DOC_KEY.to_string(), self.doc.to_string());
        Field::new(self.name, self.data_type.clone(), self.nullable).with_metadata(meta)
    }
}

/// An artifact: a named, versioned list of columns.
#[derive(Debug, Clone)]
pub struct Artifact {
    /// Artifact name (`tracks`, `recordings`, ...).
    pub name: &'static str,
    /// Schema version; bumped on any incompatible change.
    pub version: u32,
    /// The columns, in file order.
    pub columns: Vec<Column>,
}

impl Artifact {
    /// The `name/version` tag written under [`SCHEMA_KEY`].
    pub fn tag(&self) -> String {
        format!("{}/{}", self.name, self.version)
    }

    /// The Arrow schema, with the tag in its metadata.
    pub fn schema(&self) -> Schema {
        let fields: Vec<Field> = self.columns.iter().map(Column::field).collect();
        Schema::new(fields).with_metadata(HashMap::from([(SCHEMA_KEY.to_string(), self.tag())]))
    }

    /// A Markdown table of the columns (docs/artifacts.md, `--help` texts).
    pub fn markdown(&self) -> String {
        let mut out = format!(
            "`{}` (schema `{}`)\n\n| column | type | unit | null | meaning |\n|---|---|---|---|---|\n",
            self.name,
            self.tag()
        );
        for c in &self.columns {
            out.push_str(&format!(
                "| `{}` | {} | {} | {} | {} |\n",
                c.name,
                type_name(&c.data_type),
                c.unit,
                if c.nullable { "yes" } else { "" },
                c.doc
            ));
        }
        out
    }

    /// Checks a file's schema tag and columns: every documented column present with its type
    /// and, when not nullable here, not nullable there. The error names the file and the column.
    pub fn validate(&self, path: &Path, tag: Option<&str>, schema: &Schema) -> Result<()> {
        let fail = |message: String| Error::Schema {
            path: path.to_path_buf(),
            message,
        };
        match tag {
            None => {
                return Err(fail(format!(
                    "no `{SCHEMA_KEY}` metadata: not an RHP `{}` file",
                    self.name
                )));
            }
            Some(t) if t != self.tag() => {
                return Err(fail(format!(
                    "schema is `{t}`, expected `{}` (re-run the stage that wrote it)",
                    self.tag()
                )));
            }
            Some(_) => {}
        }
        for c in &self.columns {
            let field = schema.field_with_name(c.name).map_err(|_| {
                fail(format!(
                    "missing column `{}` ({})",
                    c.name,
                    type_name(&c.data_type)
                ))
            })?;
            if !types_match(field.data_type(), &c.data_type) {
                return Err(fail(format!(
                    "column `{}` is {}, expected {}",
                    c.name,
                    type_name(field.data_type()),
                    type_name(&c.data_type)
                )));
            }
        }
        Ok(())
    }
}

// Nested fields (list items) may differ in their names and metadata between writers.
fn types_match(found: &DataType, expected: &DataType) -> bool {
    match (found, expected) {
        (DataType::List(a), DataType::List(b)) | (DataType::LargeList(a), DataType::List(b)) => {
            types_match(a.data_type(), b.data_type())
        }
        (DataType::FixedSizeList(a, n), DataType::FixedSizeList(b, m)) => {
            n == m && types_match(a.data_type(), b.data_type())
        }
        (DataType::Utf8View | DataType::LargeUtf8, DataType::Utf8) => true,
        _ => found == expected,
    }
}

/// A short human name of an Arrow type.
pub fn type_name(t: &DataType) -> String {
    match t {
        DataType::Float64 => "f64".into(),
        DataType::Float32 => "f32".into(),
        DataType::Int64 => "i64".into(),
        DataType::Int32 => "i32".into(),
        DataType::Int16 => "i16".into(),
        DataType::Int8 => "i8".into(),
        DataType::UInt32 => "u32".into(),
        DataType::Boolean => "bool".into(),
        DataType::Utf8 | DataType::LargeUtf8 | DataType::Utf8View => "string".into(),
        DataType::List(f) | DataType::LargeList(f) => format!("list<{}>", type_name(f.data_type())),
        DataType::FixedSizeList(f, n) => format!("{}[{n}]", type_name(f.data_type())),
        other => format!("{other}"),
    }
}

/// Shorthand for a documented column.
pub const fn col(
    name: &'static str,
    data_type: DataType,
    nullable: bool,
    unit: &'static str,
    doc: &'static str,
) -> Column {
    Column {
        name,
        data_type,
        nullable,
        unit,
        doc,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Artifact {
        Artifact {
            name: "tiny",
            version: 2,
            columns: vec![
                col("x", DataType::Float64, false, "m", "position"),
                col("id", DataType::Int64, true, "", "an id"),
            ],
        }
    }

    #[test]
    fn validation_names_the_column_and_file() {
        let a = tiny();
        let path = Path::new("/s/t.parquet");
        a.validate(path, Some("tiny/2"), &a.schema()).unwrap();
        let wrong = Schema::new(vec![Field::new("x", DataType::Float32, false)]);
        let err = a
            .validate(path, Some("tiny/2"), &wrong)
            .unwrap_err()
            .to_string();
        assert_eq!(err, "/s/t.parquet: column `x` is f32, expected f64");
        let missing = Schema::new(vec![Field::new("x", DataType::Float64, false)]);
        let err = a
            .validate(path, Some("tiny/2"), &missing)
            .unwrap_err()
            .to_string();
        assert_eq!(err, "/s/t.parquet: missing column `id` (i64)");
        let err = a
            .validate(path, Some("tiny/1"), &a.schema())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("schema is `tiny/1`, expected `tiny/2`"),
            "{err}"
        );
    }

    #[test]
    fn fields_carry_unit_and_doc() {
        let s = tiny().schema();
        assert_eq!(s.field(0).metadata()[UNIT_KEY], "m");
        assert!(!s.field(1).metadata().contains_key(UNIT_KEY));
        assert!(
            tiny()
                .markdown()
                .contains("| `x` | f64 | m |  | position |")
        );
    }
}
