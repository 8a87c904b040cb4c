-- Two reads that grew with the whole history (docs/BENCHMARKS.md, "Storage at
-- scale"). Kept parallel to migrations/postgres/0010_storage_scale.sql; the two
-- differ in the trigger syntax and in the counter's shards (one here: SQLite
-- has one writer, so the counter rows are never waited on).

-- The event feed of one bike (GET /v1/events?bike_id=…, db/bikes.rs `events`)
-- reads that bike's events after the cursor, in id order. Without this index it
-- walked the whole log in id order and kept one bike's rows.
CREATE INDEX events_by_bike ON events (bike_id, id);

-- Rentals by state for /metrics and the fleet summary (db/fleet.rs,
-- `rentals_by_state`). The open states are counted from the rentals themselves:
-- at most one open rental per bike, found through an index on state. The
-- closed states grow with every rental ever made, so they are counted here, by
-- the triggers below, in the transaction of every state change: whatever
-- statement changes a rental (a lock report, the sweep's bulk updates, an
-- operator's close, a seed), its count moves with it and a reader sees both or
-- neither. Only closed states are allowed in: an open state counted here too
-- would count twice. `shard` is always 0 on SQLite; PostgreSQL spreads each
-- count over shards so that concurrent transactions do not queue on one row.
-- No check on `n`: on PostgreSQL one shard may hold the -1 of a rental that
-- left lost_contact and another its +1, and only the sum is meaningful.
CREATE TABLE rental_state_counts (
    state TEXT NOT NULL CHECK (state IN ('completed', 'cancelled', 'expired', 'lost_contact', 'force_closed')),
    shard INTEGER NOT NULL,
    n     BIGINT NOT NULL,
    CONSTRAINT rental_state_counts_pkey PRIMARY KEY (state, shard)
);

-- A rental inserted closed (seeded history; the API inserts only reservations).
CREATE TRIGGER rental_state_counts_insert AFTER INSERT ON rentals
WHEN NEW.state NOT IN ('reserved', 'unlocking', 'active')
BEGIN
    INSERT INTO rental_state_counts (state, shard, n) VALUES (NEW.state, 0, 1)
        ON CONFLICT (state, shard) DO UPDATE SET n = n + 1;
END;

-- A change of state that leaves or enters a closed state (lost_contact and
-- force_closed may still become completed). Moves between open states fire
-- nothing.
CREATE TRIGGER rental_state_counts_update AFTER UPDATE OF state ON rentals
WHEN OLD.state <> NEW.state
 AND (OLD.state NOT IN ('reserved', 'unlocking', 'active') OR NEW.state NOT IN ('reserved', 'unlocking', 'active'))
BEGIN
    INSERT INTO rental_state_counts (state, shard, n)
        SELECT OLD.state, 0, -1 WHERE OLD.state NOT IN ('reserved', 'unlocking', 'active')
        ON CONFLICT (state, shard) DO UPDATE SET n = n - 1;
    INSERT INTO rental_state_counts (state, shard, n)
        SELECT NEW.state, 0, 1 WHERE NEW.state NOT IN ('reserved', 'unlocking', 'active')
        ON CONFLICT (state, shard) DO UPDATE SET n = n + 1;
END;

-- fleetd never deletes a rental (receipts are records); a deletion by hand
-- still keeps the count exact.
CREATE TRIGGER rental_state_counts_delete AFTER DELETE ON rentals
WHEN OLD.state NOT IN ('reserved', 'unlocking', 'active')
BEGIN
    INSERT INTO rental_state_counts (state, shard, n) VALUES (OLD.state, 0, -1)
        ON CONFLICT (state, shard) DO UPDATE SET n = n - 1;
END;

-- A database migrated from 0009 already holds closed rentals: count them once.
-- The migration runs in one transaction on the only write connection, so no
-- state change falls between the count and the triggers.
INSERT INTO rental_state_counts (state, shard, n)
    SELECT state, 0, COUNT(*) FROM rentals
    WHERE state NOT IN ('reserved', 'unlocking', 'active')
    GROUP BY state;
