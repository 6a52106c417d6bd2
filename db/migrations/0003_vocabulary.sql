-- slamopt experiment history, schema version 3: the bag-of-words vocabulary of a run.
-- New nullable columns only: runs of earlier versions keep NULL (their vocabulary was the
-- built-in synthetic one, not recorded).

ALTER TABLE runs ADD COLUMN vocabulary TEXT;
ALTER TABLE runs ADD COLUMN vocabulary_hash TEXT;
