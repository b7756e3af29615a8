-- driftlab store, version 3: jobs shared by several replicas through one database.
-- A worker that claims a job writes its name and a lease (Unix milliseconds) and renews the
-- lease while the job runs; a running job whose lease has ended belongs to a dead replica and
-- may be claimed again. cancel_requested asks whichever replica runs the job to stop (its
-- heartbeat reads it; a takeover keeps it). job_runs logs every claim: one row per attempt,
-- closed with the outcome when the attempt is recorded, so "ran exactly once" can be read
-- from the database. A single process (SQLite, the embedded default) leaves worker and
-- lease_until_ms empty.

ALTER TABLE jobs ADD COLUMN worker TEXT;
ALTER TABLE jobs ADD COLUMN lease_until_ms INTEGER;
ALTER TABLE jobs ADD COLUMN cancel_requested INTEGER NOT NULL DEFAULT 0;

-- The claim looks for queued jobs and for running jobs with an ended lease, oldest first.
CREATE INDEX jobs_by_lease ON jobs (status, lease_until_ms);

CREATE TABLE job_runs (
    job_id       TEXT NOT NULL,
    attempt      INTEGER NOT NULL,
    worker       TEXT,
    started_ms   INTEGER NOT NULL,
    finished_ms  INTEGER,
    outcome      TEXT,
    PRIMARY KEY (job_id, attempt)
);
