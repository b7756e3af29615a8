-- driftlab store, version 3 (PostgreSQL dialect of migrations/20261201000000_job_lease.sql):
-- jobs shared by several replicas. Workers claim with SELECT ... FOR UPDATE SKIP LOCKED and
-- hold a lease (Unix milliseconds) that their heartbeat renews; a running job whose lease has
-- ended is claimed again by another replica. cancel_requested asks the replica running the
-- job to stop (its heartbeat reads it; a takeover keeps it). job_runs logs one row per
-- attempt.

ALTER TABLE jobs ADD COLUMN worker TEXT;
ALTER TABLE jobs ADD COLUMN lease_until_ms BIGINT;
ALTER TABLE jobs ADD COLUMN cancel_requested BOOLEAN NOT NULL DEFAULT FALSE;

-- The claim looks for queued jobs and for running jobs with an ended lease, oldest first.
CREATE INDEX jobs_by_lease ON jobs (status, lease_until_ms);

CREATE TABLE job_runs (
    job_id       TEXT NOT NULL,
    attempt      BIGINT NOT NULL,
    worker       TEXT,
    started_ms   BIGINT NOT NULL,
    finished_ms  BIGINT,
    outcome      TEXT,
    PRIMARY KEY (job_id, attempt)
);
