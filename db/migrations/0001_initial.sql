-- slamopt experiment history, schema version 1.
-- Times are Unix seconds (REAL, UTC). Every child row is deleted with its run (ON DELETE CASCADE).

CREATE TABLE experiments (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    description TEXT NOT NULL DEFAULT '',
    created_at  REAL NOT NULL
);

-- One row per distinct configuration: canonical JSON (sorted keys, defaults filled) and its hash.
CREATE TABLE configs (
    id             INTEGER PRIMARY KEY,
    hash           TEXT NOT NULL UNIQUE,
    canonical_json TEXT NOT NULL,
    created_at     REAL NOT NULL
);

CREATE TABLE runs (
    id              INTEGER PRIMARY KEY,
    experiment_id   INTEGER REFERENCES experiments(id) ON DELETE SET NULL,
    config_id       INTEGER REFERENCES configs(id),
    name            TEXT NOT NULL DEFAULT '',
    kind            TEXT NOT NULL CHECK (kind IN ('slam', 'import')),
    status          TEXT NOT NULL CHECK (status IN
                        ('queued', 'running', 'done', 'lost', 'failed', 'cancelled', 'stale')),
    error           TEXT,
    pid             INTEGER,
    heartbeat_at    REAL,
    created_at      REAL NOT NULL,
    started_at      REAL,
    finished_at     REAL,
    out_dir         TEXT,
    -- provenance
    slamopt_version TEXT NOT NULL,
    git_commit      TEXT,
    git_dirty       INTEGER,
    host            TEXT NOT NULL,
    cpu_model       TEXT,
    os              TEXT NOT NULL,
    config_hash     TEXT,
    dataset_path    TEXT,
    dataset_hash    TEXT,
    sensor          TEXT,
    seed            INTEGER
);
CREATE INDEX runs_status ON runs(status);
CREATE INDEX runs_config_hash ON runs(config_hash);
CREATE INDEX runs_dataset ON runs(dataset_path);

-- The solver configuration each task of a run used (JSON of TaskSolverConfig).
CREATE TABLE task_configs (
    run_id      INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    task        TEXT NOT NULL,
    config_json TEXT NOT NULL,
    PRIMARY KEY (run_id, task)
);

CREATE TABLE frame_timings (
    run_id      INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    frame_index INTEGER NOT NULL,
    stamp       REAL NOT NULL,
    tracking_ms REAL NOT NULL,
    tracked     INTEGER NOT NULL,
    PRIMARY KEY (run_id, frame_index)
);

-- One row per TaskReport (problems::task): a call of one optimisation task.
CREATE TABLE task_calls (
    id            INTEGER PRIMARY KEY,
    run_id        INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    seq           INTEGER NOT NULL,
    task          TEXT NOT NULL,
    backend       TEXT NOT NULL,
    method        TEXT NOT NULL,
    schedule      TEXT NOT NULL,
    linear_solver TEXT NOT NULL,
    wall_time_s   REAL NOT NULL,
    cpu_time_s    REAL NOT NULL,
    iterations    INTEGER NOT NULL,
    initial_cost  REAL NOT NULL,
    final_cost    REAL NOT NULL,
    vertices      INTEGER NOT NULL,
    edges         INTEGER NOT NULL,
    inliers       INTEGER NOT NULL,
    outliers      INTEGER NOT NULL,
    outcome       TEXT NOT NULL,
    termination   TEXT,
    rounds_json   TEXT NOT NULL,
    UNIQUE (run_id, seq)
);
CREATE INDEX task_calls_run_task ON task_calls(run_id, task);

-- A trajectory of a run: its TUM rows (trajectory_poses) and/or the file it came from.
CREATE TABLE trajectories (
    id        INTEGER PRIMARY KEY,
    run_id    INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    kind      TEXT NOT NULL CHECK (kind IN ('camera', 'keyframe')),
    file_path TEXT,
    UNIQUE (run_id, kind)
);

CREATE TABLE trajectory_poses (
    trajectory_id INTEGER NOT NULL REFERENCES trajectories(id) ON DELETE CASCADE,
    idx           INTEGER NOT NULL,
    stamp         REAL NOT NULL,
    tx REAL NOT NULL, ty REAL NOT NULL, tz REAL NOT NULL,
    qx REAL NOT NULL, qy REAL NOT NULL, qz REAL NOT NULL, qw REAL NOT NULL,
    PRIMARY KEY (trajectory_id, idx)
);

-- APE / RPE results with their alignment metadata.
CREATE TABLE evaluations (
    id                    INTEGER PRIMARY KEY,
    run_id                INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    metric                TEXT NOT NULL CHECK (metric IN ('ape', 'rpe')),
    relation              TEXT NOT NULL,
    alignment             TEXT NOT NULL,
    matched               INTEGER NOT NULL,
    max_matches           INTEGER NOT NULL,
    rmse                  REAL NOT NULL,
    mean                  REAL NOT NULL,
    median                REAL NOT NULL,
    std                   REAL NOT NULL,
    min                   REAL NOT NULL,
    max                   REAL NOT NULL,
    sse                   REAL NOT NULL,
    scale                 REAL,
    alignment_matrix_json TEXT,
    t_max_diff            REAL NOT NULL,
    t_offset              REAL NOT NULL,
    delta                 REAL,
    delta_unit            TEXT,
    pairs                 INTEGER,
    ref_path_length       REAL NOT NULL,
    est_path_length       REAL NOT NULL,
    reference_path        TEXT
);
CREATE INDEX evaluations_run ON evaluations(run_id, metric);

CREATE TABLE run_metrics (
    run_id           INTEGER PRIMARY KEY REFERENCES runs(id) ON DELETE CASCADE,
    frames           INTEGER,
    tracked_frames   INTEGER,
    lost_frames      INTEGER,
    keyframes        INTEGER,
    map_points       INTEGER,
    loops            INTEGER,
    tracking_ms_mean   REAL,
    tracking_ms_median REAL,
    tracking_ms_p90    REAL,
    tracking_ms_max    REAL,
    mapping_ms       REAL,
    loop_ms          REAL,
    cpu_user_s       REAL,
    cpu_sys_s        REAL,
    peak_rss_mb      REAL,
    est_path_length  REAL,
    ref_path_length  REAL
);

-- A sweep and its stored expansion, so an interrupted sweep resumes.
CREATE TABLE sweeps (
    id         INTEGER PRIMARY KEY,
    name       TEXT NOT NULL DEFAULT '',
    spec_json  TEXT NOT NULL,
    status     TEXT NOT NULL CHECK (status IN ('pending', 'running', 'done', 'interrupted')),
    created_at REAL NOT NULL
);

CREATE TABLE sweep_members (
    id           INTEGER PRIMARY KEY,
    sweep_id     INTEGER NOT NULL REFERENCES sweeps(id) ON DELETE CASCADE,
    member_index INTEGER NOT NULL,
    config_id    INTEGER NOT NULL REFERENCES configs(id),
    dataset_path TEXT,
    repeat_index INTEGER NOT NULL,
    status       TEXT NOT NULL CHECK (status IN
                     ('queued', 'running', 'done', 'lost', 'failed', 'cancelled', 'stale')),
    run_id       INTEGER REFERENCES runs(id) ON DELETE SET NULL,
    attempts     INTEGER NOT NULL DEFAULT 0,
    UNIQUE (sweep_id, member_index)
);

CREATE TABLE tags (
    run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    tag    TEXT NOT NULL,
    PRIMARY KEY (run_id, tag)
);
CREATE INDEX tags_tag ON tags(tag);

CREATE TABLE notes (
    id         INTEGER PRIMARY KEY,
    run_id     INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
    text       TEXT NOT NULL,
    created_at REAL NOT NULL
);
