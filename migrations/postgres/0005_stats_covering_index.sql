-- The fleet-statistics aggregate (db/fleet.rs, ride_aggregate) reads the
-- duration of every completed ride in the window: with duration_s in the index
-- it is answered from the index alone, without fetching each (wide) rental row.
DROP INDEX rentals_by_state;
CREATE INDEX rentals_by_state ON rentals (state, ride_ended_at, duration_s);
