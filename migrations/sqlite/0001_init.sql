-- fleetd schema, SQLite flavour. Kept line for line parallel to
-- migrations/postgres/0001_init.sql: the two differ only where the SQL dialects
-- do (auto-increment keys, trigger syntax). Times are integer milliseconds since
-- the Unix epoch (UTC) in the clock fleetd runs on, so both backends store and
-- compare them the same way; JSON documents are TEXT.

-- Riders. A retired rider keeps their history (receipts are records) but can no
-- longer reserve.
CREATE TABLE riders (
    id          TEXT PRIMARY KEY,
    name        TEXT NOT NULL DEFAULT '',
    rider_type  TEXT,
    created_at  BIGINT NOT NULL,
    retired_at  BIGINT
);

-- The rider's energy profile ψ (CS paper Eq. 15) and how many rides shaped it.
-- `version` is the row version: every update says which version it read
-- (UPDATE ... WHERE version = ?), so two concurrent lock reports can never both
-- apply their EMA to the same old ψ and lose an update.
CREATE TABLE profiles (
    rider_id    TEXT PRIMARY KEY REFERENCES riders(id),
    psi         TEXT NOT NULL,
    ride_count  BIGINT NOT NULL CHECK (ride_count >= 0),
    version     BIGINT NOT NULL CHECK (version >= 1),
    updated_at  BIGINT NOT NULL
);

-- Bikes. SoC is a fraction (DESIGN.md: SoC 0..1 everywhere) and positions are
-- WGS84; the checks keep a buggy client from poisoning fleet statistics.
-- `public_id` is the rotating GBFS vehicle_id (changed after every trip for
-- rider privacy); unique so a feed never shows two bikes under one id.
CREATE TABLE bikes (
    id            TEXT PRIMARY KEY,
    bike_type     TEXT NOT NULL CHECK (bike_type IN ('parallel', 'series')),
    soc           DOUBLE PRECISION NOT NULL CHECK (soc >= 0 AND soc <= 1),
    lat           DOUBLE PRECISION NOT NULL CHECK (lat >= -90 AND lat <= 90),
    lon           DOUBLE PRECISION NOT NULL CHECK (lon >= -180 AND lon <= 180),
    status        TEXT NOT NULL CHECK (status IN ('in_service', 'retired')),
    fault         TEXT,
    public_id     TEXT NOT NULL,
    last_reported BIGINT NOT NULL,
    created_at    BIGINT NOT NULL,
    CONSTRAINT bikes_public_id_unique UNIQUE (public_id)
);

-- Rentals: the state machine reserved → unlocking → active → completed, with
-- the side exits cancelled / expired (before the ride) and lost_contact /
-- force_closed (a ride whose lock never arrived; a late lock still completes it).
CREATE TABLE rentals (
    id                  TEXT PRIMARY KEY,
    bike_id             TEXT NOT NULL REFERENCES bikes(id),
    rider_id            TEXT NOT NULL REFERENCES riders(id),
    state               TEXT NOT NULL CHECK (state IN ('reserved', 'unlocking', 'active', 'completed',
                                                       'cancelled', 'expired', 'lost_contact', 'force_closed')),
    reserved_at         BIGINT NOT NULL,
    expires_at          BIGINT NOT NULL,
    unlock_requested_at BIGINT,
    started_at          BIGINT,
    closed_at           BIGINT,
    idempotency_key     TEXT,
    request_json        TEXT NOT NULL,
    route_json          TEXT,
    setpoint_json       TEXT NOT NULL,
    soc_start           DOUBLE PRECISION NOT NULL CHECK (soc_start >= 0 AND soc_start <= 1),
    -- The lock report as the bike sent it (canonical JSON) and fleetd's first
    -- answer to it: a retry is compared with the first and gets the same answer.
    lock_report_json    TEXT,
    lock_response_json  TEXT,
    -- Ride summary, from the bike's report (fleet statistics use these, never
    -- the server clock, so a simulated fleet faster than real time is measured right).
    ride_ended_at       BIGINT,
    duration_s          DOUBLE PRECISION CHECK (duration_s >= 0),
    distance_m          DOUBLE PRECISION CHECK (distance_m >= 0),
    soc_end             DOUBLE PRECISION CHECK (soc_end >= 0 AND soc_end <= 1),
    charged_wh          DOUBLE PRECISION,
    assist_wh           DOUBLE PRECISION CHECK (assist_wh >= 0),
    -- A completed rental always carries its report: receipts and statistics rely on it.
    CONSTRAINT rentals_completed_has_report CHECK (
        state <> 'completed' OR (lock_report_json IS NOT NULL AND ride_ended_at IS NOT NULL
                                 AND duration_s IS NOT NULL AND soc_end IS NOT NULL)),
    -- A ride starts only once the bike acknowledged the unlock.
    CONSTRAINT rentals_active_has_start CHECK (
        state NOT IN ('active', 'completed', 'lost_contact') OR started_at IS NOT NULL),
    -- A retried reservation (same Idempotency-Key) finds its first rental.
    CONSTRAINT rentals_idempotency_unique UNIQUE (rider_id, idempotency_key)
);

-- One open rental per bike and per rider (DESIGN.md): enforced here, so two
-- replicas racing to reserve the same bike cannot both win.
CREATE UNIQUE INDEX rentals_one_open_per_bike ON rentals (bike_id)
    WHERE state IN ('reserved', 'unlocking', 'active');
CREATE UNIQUE INDEX rentals_one_open_per_rider ON rentals (rider_id)
    WHERE state IN ('reserved', 'unlocking', 'active');
CREATE INDEX rentals_by_rider ON rentals (rider_id, reserved_at);
CREATE INDEX rentals_by_state ON rentals (state, ride_ended_at);

-- A rental changes state only along the state machine; a bug in code (or a
-- second replica with an older view) cannot resurrect a closed rental.
CREATE TRIGGER rentals_state_transition BEFORE UPDATE OF state ON rentals
WHEN NOT (NEW.state = OLD.state
       OR (OLD.state = 'reserved' AND NEW.state IN ('unlocking', 'cancelled', 'expired', 'force_closed'))
       OR (OLD.state = 'unlocking' AND NEW.state IN ('active', 'cancelled', 'expired', 'force_closed'))
       OR (OLD.state = 'active' AND NEW.state IN ('completed', 'lost_contact', 'force_closed'))
       OR (OLD.state IN ('lost_contact', 'force_closed') AND NEW.state = 'completed'))
BEGIN
    SELECT RAISE(ABORT, 'rentals_state_transition');
END;

-- SoC time series of each bike (idle reports, lock reports, registration).
CREATE TABLE bike_reports (
    id      INTEGER PRIMARY KEY AUTOINCREMENT,
    bike_id TEXT NOT NULL REFERENCES bikes(id),
    at      BIGINT NOT NULL,
    soc     DOUBLE PRECISION NOT NULL CHECK (soc >= 0 AND soc <= 1),
    lat     DOUBLE PRECISION NOT NULL CHECK (lat >= -90 AND lat <= 90),
    lon     DOUBLE PRECISION NOT NULL CHECK (lon >= -180 AND lon <= 180),
    source  TEXT NOT NULL CHECK (source IN ('register', 'idle', 'lock'))
);
CREATE INDEX bike_reports_by_bike ON bike_reports (bike_id, at);
CREATE INDEX bike_reports_by_time ON bike_reports (at);

-- The MDS-like vehicle event log. Append-only: the triggers below refuse
-- updates and deletes, so a consumer paging by id never misses or re-reads one.
CREATE TABLE events (
    id            INTEGER PRIMARY KEY AUTOINCREMENT,
    bike_id       TEXT NOT NULL REFERENCES bikes(id),
    event_type    TEXT NOT NULL CHECK (event_type IN ('reservation_start', 'reservation_cancel', 'trip_start',
                                                      'trip_end', 'comms_lost', 'comms_restored',
                                                      'battery_low', 'battery_charged', 'register', 'retire')),
    reason        TEXT,
    at            BIGINT NOT NULL,
    rental_id     TEXT,
    battery_level DOUBLE PRECISION CHECK (battery_level >= 0 AND battery_level <= 1),
    lat           DOUBLE PRECISION,
    lon           DOUBLE PRECISION
);
CREATE TRIGGER events_append_only_update BEFORE UPDATE ON events
BEGIN
    SELECT RAISE(ABORT, 'events_append_only');
END;
CREATE TRIGGER events_append_only_delete BEFORE DELETE ON events
BEGIN
    SELECT RAISE(ABORT, 'events_append_only');
END;

-- Bearer tokens. Only the SHA-256 of a token is stored: a leaked database
-- does not leak credentials. A token names exactly the subject its role needs.
CREATE TABLE api_tokens (
    id          TEXT PRIMARY KEY,
    token_hash  TEXT NOT NULL,
    role        TEXT NOT NULL CHECK (role IN ('operator', 'rider', 'bike')),
    rider_id    TEXT REFERENCES riders(id),
    bike_id     TEXT REFERENCES bikes(id),
    created_at  BIGINT NOT NULL,
    expires_at  BIGINT,
    revoked_at  BIGINT,
    CONSTRAINT api_tokens_hash_unique UNIQUE (token_hash),
    CONSTRAINT api_tokens_subject CHECK (
        (role = 'operator' AND rider_id IS NULL AND bike_id IS NULL)
     OR (role = 'rider' AND rider_id IS NOT NULL AND bike_id IS NULL)
     OR (role = 'bike' AND bike_id IS NOT NULL AND rider_id IS NULL))
);
