-- POST /v1/tokens takes an Idempotency-Key too (db/registrations.rs, kind
-- 'token'): a retry whose first answer was lost gets a fresh token and the
-- lost one is revoked, instead of a second live token nobody knows of.
ALTER TABLE registrations DROP CONSTRAINT registrations_kind_check;
ALTER TABLE registrations ADD CONSTRAINT registrations_kind_check
    CHECK (kind IN ('bike', 'rider', 'token'));
