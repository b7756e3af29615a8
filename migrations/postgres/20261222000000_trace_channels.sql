-- driftlab store, version 4 (PostgreSQL dialect of migrations/20261222000000_trace_channels.sql):
-- every channel of a trace, one row each, numbered from 0 in file order with the trace's
-- primary channel first. Channel 0 is the trace's own row (its sample file traces/<id>.f64);
-- channel k > 0 has the sample file traces/<id>.<k>.f64. Traces of earlier versions have one
-- channel, filled in from their rows here, once.

CREATE TABLE trace_channels (
    trace_id         TEXT NOT NULL,
    idx              BIGINT NOT NULL,
    name             TEXT,
    unit             TEXT NOT NULL,
    scale_nm_per_v   DOUBLE PRECISION,
    samples          BIGINT NOT NULL,
    bytes            BIGINT NOT NULL,
    checksum_sha256  TEXT NOT NULL,
    PRIMARY KEY (trace_id, idx)
);

INSERT INTO trace_channels
    (trace_id, idx, name, unit, scale_nm_per_v, samples, bytes, checksum_sha256)
SELECT id, 0, column_name, unit, scale_nm_per_v, samples, bytes, checksum_sha256 FROM traces;
