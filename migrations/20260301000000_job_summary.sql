-- driftlab store, version 2: what the job list shows without reading the reports.
-- trace_name and channel are the trace's name and analysed column, copied at submit (they
-- outlive the trace's deletion); model, variance_ratio and the Allan deviations at tau = 1 s
-- are the report's headline, stored when the job finishes. Rows of version 1 are filled in
-- from their traces and reports here, once.

ALTER TABLE jobs ADD COLUMN trace_name TEXT;
ALTER TABLE jobs ADD COLUMN channel TEXT;
ALTER TABLE jobs ADD COLUMN model TEXT;
ALTER TABLE jobs ADD COLUMN variance_ratio REAL;
ALTER TABLE jobs ADD COLUMN allan_1s_before_nm REAL;
ALTER TABLE jobs ADD COLUMN allan_1s_after_nm REAL;

UPDATE jobs SET
    trace_name = (SELECT name FROM traces WHERE traces.id = jobs.trace_id),
    channel = (SELECT column_name FROM traces WHERE traces.id = jobs.trace_id);

-- The same names as src/jobs/summary.rs gives: "drift: level + AR(1)", "ARMA(2,1)", "AR(1)".
UPDATE jobs SET
    model = CASE
        WHEN json_type(result_json, '$.drift') = 'object' THEN
            'drift: ' || json_extract(result_json, '$.drift.fit.drift') || ' + AR('
            || json_extract(result_json, '$.drift.fit.ar_order') || ')'
        WHEN json_array_length(result_json, '$.compensation.model.theta') > 0 THEN
            'ARMA(' || json_array_length(result_json, '$.compensation.model.phi') || ','
            || json_array_length(result_json, '$.compensation.model.theta') || ')'
        ELSE 'AR(' || json_array_length(result_json, '$.compensation.model.phi') || ')'
    END,
    variance_ratio = CASE
        WHEN json_type(result_json, '$.drift') = 'object' THEN
            json_extract(result_json, '$.drift.variance_before_nm2')
            / NULLIF(json_extract(result_json, '$.drift.variance_after_nm2'), 0)
        ELSE json_extract(result_json, '$.compensation.reduction_ratio')
    END,
    allan_1s_before_nm = json_extract(result_json, '$.allan.at_1s_before_nm'),
    allan_1s_after_nm = json_extract(result_json, '$.allan.at_1s_after_nm')
WHERE status = 'done' AND result_json IS NOT NULL AND json_valid(result_json);
