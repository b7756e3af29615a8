-- driftlab store, version 4: every channel of a trace. A multi-channel upload (CSV columns,
-- 2-D npy, TDMS and HDF5 channels) keeps all its channels, one row each, numbered from 0 in
-- file order with the trace's primary channel first. Channel 0 is the trace's own row (its
-- sample file traces/<id>.f64, its column, unit, samples and checksum); channel k > 0 has the
-- sample file traces/<id>.<k>.f64. All channels of a trace share its rate and length.
-- Traces of earlier versions have one channel, filled in from their rows here, once.

CREATE TABLE trace_channels (
    trace_id         TEXT NOT NULL,
    idx              INTEGER NOT NULL,
    name             TEXT,
    unit             TEXT NOT NULL,
    scale_nm_per_v   REAL,
    samples          INTEGER NOT NULL,
    bytes            INTEGER NOT NULL,
    checksum_sha256  TEXT NOT NULL,
    PRIMARY KEY (trace_id, idx)
);

INSERT INTO trace_channels
    (trace_id, idx, name, unit, scale_nm_per_v, samples, bytes, checksum_sha256)
SELECT id, 0, column_name, unit, scale_nm_per_v, samples, bytes, checksum_sha256 FROM traces;
