-- Two reads that grew with the whole history (docs/BENCHMARKS.md, "Storage at
-- scale"). Kept parallel to migrations/sqlite/0010_storage_scale.sql; the two
-- differ in the trigger syntax, in the feed index (PostgreSQL serves the feed
-- in (xid, id) order, see 0009) and in the counter's shards.

-- The event feed of one bike (GET /v1/events?bike_id=…, db/bikes.rs `events`)
-- reads that bike's events after the cursor in the feed's (xid, id) order.
-- Without this index it walked the whole log in that order (events_feed) and
-- kept one bike's rows; with it the bike's rows are read in order from the
-- cursor and the scan stops at the page's LIMIT.
CREATE INDEX events_by_bike ON events (bike_id, xid, id);

-- Rentals by state for /metrics and the fleet summary (db/fleet.rs,
-- `rentals_by_state`). The open states are counted from the rentals themselves:
-- at most one open rental per bike, found through an index on state. The
-- closed states grow with every rental ever made, so they are counted here, by
-- the triggers below, in the transaction of every state change: whatever
-- statement changes a rental (the lock report's one-statement CTE, the
-- sweep's bulk updates, an operator's close, a seed), its count moves with it,
-- and a reader's snapshot sees both or neither. Only closed states are allowed
-- in: an open state counted here too would count twice.
--
-- `shard`: an updated row stays locked until its transaction commits, so one
-- row per state would make every concurrent lock report wait for the previous
-- one's commit (its WAL flush) at the 'completed' row, and PostgreSQL could no
-- longer flush many commits at once. Each change therefore goes to one of 64
-- rows of its state, picked at random; two transactions meet on a row only by
-- chance (1 in 64 per pair), and the reader sums at most 5 × 64 rows. No check
-- on `n`: one shard may hold the -1 of a rental that left lost_contact and
-- another its +1; only the sum is meaningful.
CREATE TABLE rental_state_counts (
    state TEXT NOT NULL CHECK (state IN ('completed', 'cancelled', 'expired', 'lost_contact', 'force_closed')),
    shard INTEGER NOT NULL,
    n     BIGINT NOT NULL,
    CONSTRAINT rental_state_counts_pkey PRIMARY KEY (state, shard)
);

CREATE FUNCTION rental_state_counts_track() RETURNS trigger AS $$
DECLARE
    s INTEGER := floor(random() * 64)::integer;
BEGIN
    IF TG_OP IN ('UPDATE', 'DELETE') AND OLD.state NOT IN ('reserved', 'unlocking', 'active') THEN
        INSERT INTO rental_state_counts AS c (state, shard, n) VALUES (OLD.state, s, -1)
            ON CONFLICT (state, shard) DO UPDATE SET n = c.n - 1;
    END IF;
    IF TG_OP IN ('INSERT', 'UPDATE') AND NEW.state NOT IN ('reserved', 'unlocking', 'active') THEN
        INSERT INTO rental_state_counts AS c (state, shard, n) VALUES (NEW.state, s, 1)
            ON CONFLICT (state, shard) DO UPDATE SET n = c.n + 1;
    END IF;
    RETURN NULL;
END;
$$ LANGUAGE plpgsql;

-- A rental inserted closed (seeded history; the API inserts only reservations).
CREATE TRIGGER rental_state_counts_insert AFTER INSERT ON rentals
    FOR EACH ROW WHEN (NEW.state NOT IN ('reserved', 'unlocking', 'active'))
    EXECUTE FUNCTION rental_state_counts_track();

-- A change of state that leaves or enters a closed state (lost_contact and
-- force_closed may still become completed). Moves between open states (an
-- unlock, its acknowledgement) do not call the function at all.
CREATE TRIGGER rental_state_counts_update AFTER UPDATE OF state ON rentals
    FOR EACH ROW WHEN (OLD.state <> NEW.state
        AND (OLD.state NOT IN ('reserved', 'unlocking', 'active')
             OR NEW.state NOT IN ('reserved', 'unlocking', 'active')))
    EXECUTE FUNCTION rental_state_counts_track();

-- fleetd never deletes a rental (receipts are records); a deletion by hand
-- still keeps the count exact.
CREATE TRIGGER rental_state_counts_delete AFTER DELETE ON rentals
    FOR EACH ROW WHEN (OLD.state NOT IN ('reserved', 'unlocking', 'active'))
    EXECUTE FUNCTION rental_state_counts_track();

-- A database migrated from 0009 already holds closed rentals: count them once.
-- After the triggers, on purpose: CREATE TRIGGER locks the rentals table
-- against writes until this migration commits (and waits for writers in
-- flight), so the count below (a new snapshot, READ COMMITTED) sees every
-- change made before and none is made between it and the triggers, even with
-- other replicas running.
INSERT INTO rental_state_counts (state, shard, n)
    SELECT state, 0, COUNT(*) FROM rentals
    WHERE state NOT IN ('reserved', 'unlocking', 'active')
    GROUP BY state;
