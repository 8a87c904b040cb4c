-- Reservations expire stale rentals of the bike being reserved, and GBFS and
-- the bike list join each bike to its open rental: both look rentals up by
-- bike and state. Without this index they scan every rental ever made.
CREATE INDEX rentals_by_bike ON rentals (bike_id, state);
