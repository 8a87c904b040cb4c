-- The event feed (GET /v1/events, db/bikes.rs `events`) must not skip an event.
-- BIGSERIAL ids are handed out at insert, not at commit: a transaction holding
-- id 10 may commit after one holding id 11, and a consumer that read 11 and
-- asked for ids after it never saw 10. Each event now carries the id of the
-- transaction that wrote it; the feed serves only events of transactions older
-- than every transaction still running (xid < pg_snapshot_xmin of its snapshot),
-- a set that no later commit can add to, in (xid, id) order. The index serves
-- that order.
ALTER TABLE events ADD COLUMN xid xid8 NOT NULL DEFAULT pg_current_xact_id();
CREATE INDEX events_feed ON events (xid, id);
