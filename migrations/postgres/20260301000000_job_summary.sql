-- driftlab store, version 2 (PostgreSQL dialect of migrations/20260301000000_job_summary.sql):
-- what the job list shows without reading the reports. The SQLite version also fills these
-- columns in for rows written by version 1; the PostgreSQL store first shipped with version 3,
-- so no PostgreSQL database holds such rows and the columns are only added.

ALTER TABLE jobs ADD COLUMN trace_name TEXT;
ALTER TABLE jobs ADD COLUMN channel TEXT;
ALTER TABLE jobs ADD COLUMN model TEXT;
ALTER TABLE jobs ADD COLUMN variance_ratio DOUBLE PRECISION;
ALTER TABLE jobs ADD COLUMN allan_1s_before_nm DOUBLE PRECISION;
ALTER TABLE jobs ADD COLUMN allan_1s_after_nm DOUBLE PRECISION;
