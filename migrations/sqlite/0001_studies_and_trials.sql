-- Studies, their trials and the curves of finished trials. Plain SQL, so that the same
-- schema serves a shared server database later; SQLite-only settings live in the
-- connection setup.

CREATE TABLE studies (
    id              INTEGER PRIMARY KEY,
    name            TEXT    NOT NULL UNIQUE,
    target_path     TEXT    NOT NULL,
    target_json     TEXT    NOT NULL,
    config_json     TEXT    NOT NULL,
    config_hash     TEXT    NOT NULL,
    program_version TEXT    NOT NULL,
    optimiser       TEXT    NOT NULL,
    status          TEXT    NOT NULL CHECK (status IN ('running', 'done', 'stopped', 'failed')),
    stop_reason     TEXT,
    created_at      TEXT    NOT NULL,
    updated_at      TEXT    NOT NULL
);

CREATE TABLE trials (
    id           INTEGER PRIMARY KEY,
    study_id     INTEGER NOT NULL REFERENCES studies (id) ON DELETE CASCADE,
    sequence     INTEGER NOT NULL,
    iteration    INTEGER NOT NULL,
    role         TEXT    NOT NULL,
    -- Parameter vector in physical units (JSON) and its exact bit pattern (hex), the key
    -- under which a resumed study finds the trial again.
    params_json  TEXT    NOT NULL,
    params_key   TEXT    NOT NULL,
    config_hash  TEXT    NOT NULL,
    status       TEXT    NOT NULL CHECK (status IN ('pending', 'running', 'done', 'failed')),
    metrics_json TEXT,
    residuals_json TEXT,
    cost         REAL,
    worker       INTEGER,
    started_at   TEXT,
    finished_at  TEXT,
    seconds      REAL,
    error        TEXT,
    UNIQUE (study_id, config_hash, params_key),
    UNIQUE (study_id, sequence)
);

CREATE INDEX trials_by_study ON trials (study_id, status);

CREATE TABLE curves (
    trial_id INTEGER NOT NULL REFERENCES trials (id) ON DELETE CASCADE,
    name     TEXT    NOT NULL,
    columns  TEXT    NOT NULL,
    rows_json TEXT   NOT NULL,
    PRIMARY KEY (trial_id, name)
);
