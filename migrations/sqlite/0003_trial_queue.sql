-- The trial queue shared by worker processes: who holds a running trial, until when its
-- lease runs (Unix seconds on the database's clock), how many times it was claimed, and the
-- trial format a worker must understand to run it.
ALTER TABLE trials ADD COLUMN claimed_by TEXT;
ALTER TABLE trials ADD COLUMN lease_until_s REAL;
ALTER TABLE trials ADD COLUMN attempts INTEGER NOT NULL DEFAULT 0;
ALTER TABLE trials ADD COLUMN format INTEGER NOT NULL DEFAULT 1;
CREATE INDEX trials_queue ON trials (status, lease_until_s);
