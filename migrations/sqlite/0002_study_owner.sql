-- The process that runs a study now (`host:pid`) and when it last said so (Unix seconds): a
-- second `calibrate` or `resume` of the same study refuses while that process is alive,
-- instead of computing every trial a second time.
ALTER TABLE studies ADD COLUMN owner TEXT;
ALTER TABLE studies ADD COLUMN owner_seen_s REAL;
