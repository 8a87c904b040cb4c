-- Abort the current statement with `reason` as the message. The lock report
-- writes everything in one statement of data-modifying CTEs, outside an
-- explicit transaction; its final SELECT calls this when the rental or the
-- profile was no longer as the report's read found it, so the whole statement
-- (every CTE) is undone and fleetd retries from the read (StoreError
-- "lock_raced"). VOLATILE, so it is never evaluated ahead of the CASE that guards it.
CREATE FUNCTION fleetd_refuse(reason TEXT) RETURNS BIGINT
LANGUAGE plpgsql VOLATILE AS $$
BEGIN
    RAISE EXCEPTION '%', reason;
END;
$$;
