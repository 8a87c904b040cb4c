-- Kept parallel to migrations/postgres/0004_lock_guard.sql, which adds
-- fleetd_refuse for PostgreSQL's one-statement lock writes. SQLite runs the
-- lock writes inside a transaction on its single writer and checks their row
-- count instead, so it needs no function; this migration changes nothing.
SELECT 1;
