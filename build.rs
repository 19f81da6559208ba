fn main() {
    // A new migration must trigger a rebuild: the SQL is embedded at compile time.
    for dir in ["migrations", "migrations/sqlite", "migrations/postgres"] {
        println!("cargo:rerun-if-changed={dir}");
    }
}
