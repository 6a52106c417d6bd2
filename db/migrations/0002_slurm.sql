-- slamopt experiment history, schema version 2: sweeps executed as Slurm job arrays.
-- Only new tables: databases of version 1 gain them and keep everything else.

-- A sweep run by the Slurm executor: its folder (beside the database, on the shared file
-- system) and the submission options.
CREATE TABLE slurm_sweeps (
    sweep_id         INTEGER PRIMARY KEY REFERENCES sweeps(id) ON DELETE CASCADE,
    folder           TEXT NOT NULL,
    program          TEXT NOT NULL,
    partition        TEXT,
    max_parallel     INTEGER,
    sbatch_args_json TEXT NOT NULL,
    created_at       REAL NOT NULL
);

-- One sbatch call: an array job whose task t runs member index_offset + t, for the listed
-- members, as attempt `attempt` (1 for the first submission, then one more per resubmission).
CREATE TABLE slurm_submissions (
    id                  INTEGER PRIMARY KEY,
    sweep_id            INTEGER NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
    attempt             INTEGER NOT NULL,
    job_id              TEXT NOT NULL,
    index_offset        INTEGER NOT NULL,
    array_spec          TEXT NOT NULL,
    member_indices_json TEXT NOT NULL,
    script_path         TEXT NOT NULL,
    submitted_at        REAL NOT NULL
);
CREATE INDEX slurm_submissions_sweep ON slurm_submissions(sweep_id, attempt);

-- A collected shard: what one array task produced (its run, or only an error when no run
-- could be made) and where it ran. The key makes collecting idempotent.
CREATE TABLE slurm_member_runs (
    sweep_id      INTEGER NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
    member_index  INTEGER NOT NULL,
    attempt       INTEGER NOT NULL,
    run_id        INTEGER REFERENCES runs(id) ON DELETE SET NULL,
    status        TEXT NOT NULL,
    error         TEXT,
    job_id        TEXT,
    array_job_id  TEXT,
    array_task_id INTEGER,
    node          TEXT,
    shard_path    TEXT NOT NULL,
    collected_at  REAL NOT NULL,
    PRIMARY KEY (sweep_id, member_index, attempt)
);
CREATE INDEX slurm_member_runs_run ON slurm_member_runs(run_id);
