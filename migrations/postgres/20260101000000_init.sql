-- driftlab store, version 1 (PostgreSQL dialect of migrations/20260101000000_init.sql):
-- traces (samples live in the sample store) and jobs. Times are Unix milliseconds (UTC).
-- Ids are the UUIDs' text, as in SQLite, so that both stores order them alike.

CREATE TABLE traces (
    id               TEXT PRIMARY KEY NOT NULL,
    name             TEXT,
    format           TEXT NOT NULL,
    column_name      TEXT,
    unit             TEXT NOT NULL,
    scale_nm_per_v   DOUBLE PRECISION,
    rate_hz          DOUBLE PRECISION NOT NULL,
    samples          BIGINT NOT NULL,
    bytes            BIGINT NOT NULL,
    checksum_sha256  TEXT NOT NULL,
    created_ms       BIGINT NOT NULL
);

CREATE TABLE jobs (
    id                         TEXT PRIMARY KEY NOT NULL,
    trace_id                   TEXT NOT NULL,
    status                     TEXT NOT NULL
        CHECK (status IN ('queued', 'running', 'done', 'failed', 'cancelled')),
    options_json               TEXT NOT NULL,
    samples                    BIGINT NOT NULL,
    rate_hz                    DOUBLE PRECISION NOT NULL,
    attempts                   BIGINT NOT NULL DEFAULT 0,
    created_ms                 BIGINT NOT NULL,
    started_ms                 BIGINT,
    finished_ms                BIGINT,
    error_kind                 TEXT,
    error                      TEXT,
    result_json                TEXT,
    corrected_checksum_sha256  TEXT
);

CREATE INDEX jobs_by_status ON jobs (status, id);
CREATE INDEX jobs_by_trace ON jobs (trace_id);
