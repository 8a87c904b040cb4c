-- Registrations made with an Idempotency-Key (POST /v1/bikes, POST /v1/riders;
-- db/registrations.rs). The bike or rider and its first token are written in
-- one transaction with this row, so a retry whose first answer was lost finds
-- what was registered instead of a 409 or a second bike. Only the token's id
-- is kept, never its secret: a replay revokes that token (its answer never
-- arrived) and issues a fresh one.
CREATE TABLE registrations (
    kind            TEXT NOT NULL CHECK (kind IN ('bike', 'rider')),
    idempotency_key TEXT NOT NULL,
    subject_id      TEXT NOT NULL,
    request_json    TEXT NOT NULL,
    token_id        TEXT NOT NULL,
    created_at      BIGINT NOT NULL,
    CONSTRAINT registrations_pkey PRIMARY KEY (kind, idempotency_key)
);
