//! Where a store lives: an SQLite file on this machine, or a PostgreSQL database that
//! several machines share. Parsed from `--db` (or `DEMCAL_DATABASE_URL`); shown without its
//! password in every message.

use std::fmt;
use std::path::{Path, PathBuf};

/// The environment variable that names the database when `--db` is not given.
pub const DATABASE_URL_VAR: &str = "DEMCAL_DATABASE_URL";

/// The database file used when neither `--db` nor [`DATABASE_URL_VAR`] names one.
pub const DEFAULT_FILE: &str = "demcal.sqlite";

/// A database: a file or a server URL.
#[derive(Clone, PartialEq, Eq)]
pub enum Location {
    /// An SQLite file (`--db FILE` or `--db sqlite:FILE`).
    File(PathBuf),
    /// A PostgreSQL database (`--db postgres://user[:password]@host[:port]/dbname`).
    Postgres {
        /// The URL as given, password included (never printed).
        url: String,
        /// The URL without its password, for messages.
        shown: String,
    },
}

impl fmt::Debug for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Location({self})")
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::File(p) => write!(f, "{}", p.display()),
            Location::Postgres { shown, .. } => f.write_str(shown),
        }
    }
}

impl Location {
    /// Parse `--db`: a `postgres://` or `postgresql://` URL names a server database,
    /// `sqlite:PATH` or anything else a file. The error never repeats the text (it may hold
    /// a password).
    pub fn parse(text: &str) -> Result<Self, String> {
        let lower = text.to_ascii_lowercase();
        if lower.starts_with("postgres://") || lower.starts_with("postgresql://") {
            let parsed =
                url::Url::parse(text).map_err(|e| format!("not a valid PostgreSQL URL ({e})"))?;
            if parsed.host_str().is_none_or(str::is_empty) {
                return Err("a PostgreSQL URL needs a host: postgres://user@host/dbname".into());
            }
            return Ok(Location::Postgres {
                url: text.to_string(),
                shown: without_password(parsed),
            });
        }
        if let Some(rest) = text
            .strip_prefix("sqlite://")
            .or(text.strip_prefix("sqlite:"))
        {
            return Self::file(rest);
        }
        if lower.contains("://") {
            return Err("a database is a file or a postgres:// URL".into());
        }
        Self::file(text)
    }

    fn file(path: &str) -> Result<Self, String> {
        if path.trim().is_empty() {
            return Err("empty database path".into());
        }
        // A blank, a control character or a lone dash is a slip on the command line (a
        // missing value, stdin's conventional name), never a database someone means to make.
        if path.chars().any(char::is_control) {
            return Err("a database path may not hold control characters".into());
        }
        if path.starts_with('-') {
            return Err(format!(
                "'{path}' looks like an option, not a database path (write ./{path} for a file of that name)"
            ));
        }
        if path != path.trim() {
            return Err("a database path may not begin or end with blanks".into());
        }
        Ok(Location::File(PathBuf::from(path)))
    }

    /// `--db` if given, else [`DATABASE_URL_VAR`], else [`DEFAULT_FILE`].
    pub fn from_arg_or_env(arg: Option<&str>) -> Result<Self, String> {
        match arg {
            Some(a) => Self::parse(a).map_err(|e| format!("--db: {e}")),
            None => match std::env::var(DATABASE_URL_VAR) {
                Ok(v) if !v.is_empty() => {
                    Self::parse(&v).map_err(|e| format!("{DATABASE_URL_VAR}: {e}"))
                }
                _ => Ok(Location::File(PathBuf::from(DEFAULT_FILE))),
            },
        }
    }

    /// Whether the database is known to be absent: a file that does not exist. A server
    /// database is never known absent without connecting.
    pub fn is_missing_file(&self) -> bool {
        matches!(self, Location::File(p) if !p.exists())
    }

    /// The path by which errors about this database name it (a file's path, else the URL
    /// without its password).
    pub fn as_error_path(&self) -> PathBuf {
        match self {
            Location::File(p) => p.clone(),
            Location::Postgres { shown, .. } => PathBuf::from(shown),
        }
    }

    /// Whether this is a server database shared by several machines.
    pub fn is_server(&self) -> bool {
        matches!(self, Location::Postgres { .. })
    }
}

impl From<&Path> for Location {
    fn from(p: &Path) -> Self {
        Location::File(p.to_path_buf())
    }
}

impl From<PathBuf> for Location {
    fn from(p: PathBuf) -> Self {
        Location::File(p)
    }
}

/// The URL without a password, in the user part or as a `password=` query pair.
fn without_password(mut url: url::Url) -> String {
    let _ = url.set_password(None);
    let pairs: Vec<(String, String)> = url
        .query_pairs()
        .filter(|(k, _)| !k.eq_ignore_ascii_case("password"))
        .map(|(k, v)| (k.into_owned(), v.into_owned()))
        .collect();
    if url.query().is_some() {
        if pairs.is_empty() {
            url.set_query(None);
        } else {
            url.query_pairs_mut().clear().extend_pairs(pairs);
        }
    }
    url.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_server_url_is_shown_without_its_password_and_a_path_is_a_file() {
        let l = Location::parse("postgres://calib:s3cret@db.example:5433/studies").unwrap();
        assert!(l.is_server());
        assert_eq!(l.to_string(), "postgres://calib@db.example:5433/studies");
        assert!(!format!("{l:?}").contains("s3cret"));
        let q = Location::parse("postgresql://u@h/d?password=s3cret&sslmode=disable").unwrap();
        assert_eq!(q.to_string(), "postgresql://u@h/d?sslmode=disable");
        assert_eq!(
            Location::parse("runs/a.sqlite").unwrap(),
            Location::File("runs/a.sqlite".into())
        );
        assert_eq!(
            Location::parse("sqlite:a.sqlite").unwrap(),
            Location::File("a.sqlite".into())
        );
        let bad = Location::parse("postgres://u:s3cret@/d").unwrap_err();
        assert!(!bad.contains("s3cret"), "{bad}");
        assert!(Location::parse("mysql://u@h/d").is_err());
        assert!(Location::parse("").is_err());
    }

    #[test]
    fn blank_dashed_and_control_character_paths_are_refused() {
        for text in [
            "  ",
            "\t",
            "-",
            "--",
            "sqlite:  ",
            "sqlite:-",
            "a\nb.sqlite",
            " a.sqlite",
        ] {
            assert!(
                Location::parse(text).is_err(),
                "{text:?} must not name a database file"
            );
        }
        assert_eq!(
            Location::parse("./-").unwrap(),
            Location::File("./-".into())
        );
        assert_eq!(
            Location::parse("my studies.sqlite").unwrap(),
            Location::File("my studies.sqlite".into())
        );
    }
}
