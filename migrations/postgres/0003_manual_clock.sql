-- The manual clock's reading (CLOCK=manual), so a restarted fleetd resumes at
-- the simulated time it had instead of going back to CLOCK_START: expiries,
-- lost contacts and the event log assume time never runs backwards. One row,
-- written by PUT /v1/clock, read at start; the update only moves it forward.
CREATE TABLE manual_clock (
    id      INTEGER PRIMARY KEY CHECK (id = 1),
    now_ms  BIGINT NOT NULL
);
