-- GET /v1/bikes/nearby asks for the free bikes in a bounding box around the
-- rider (db/bikes.rs, free_bikes_in_box). Without an index every request read
-- the whole bikes table and ran the open-rental and lost-contact checks on
-- every bike; with it only the latitude band of the box is read. At 1 000
-- bikes in a 7 x 8 km city and a 1.5 km radius that is about 45 % of the rows;
-- the query on a cold SQLite page cache (as after every write by another
-- connection) took 1.1 ms instead of 2.8 ms (sqlite3 shell, docs/BENCHMARKS.md).
CREATE INDEX bikes_by_position ON bikes (lat, lon);
