-- POST /v1/tokens takes an Idempotency-Key too (db/registrations.rs, kind
-- 'token'): a retry whose first answer was lost gets a fresh token and the
-- lost one is revoked, instead of a second live token nobody knows of.
-- SQLite cannot change a CHECK in place, so the table is rebuilt; the key
-- keeps its name (error mapping by columns, db/mod.rs).
CREATE TABLE registrations_new (
    kind            TEXT NOT NULL CHECK (kind IN ('bike', 'rider', 'token')),
    idempotency_key TEXT NOT NULL,
    subject_id      TEXT NOT NULL,
    request_json    TEXT NOT NULL,
    token_id        TEXT NOT NULL,
    created_at      BIGINT NOT NULL,
    CONSTRAINT registrations_pkey PRIMARY KEY (kind, idempotency_key)
);
INSERT INTO registrations_new (kind, idempotency_key, subject_id, request_json, token_id, created_at)
    SELECT kind, idempotency_key, subject_id, request_json, token_id, created_at FROM registrations;
DROP TABLE registrations;
ALTER TABLE registrations_new RENAME TO registrations;
