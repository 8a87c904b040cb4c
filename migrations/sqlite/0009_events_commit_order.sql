-- Nothing to change on SQLite; the file keeps the numbering parallel to
-- migrations/postgres/. PostgreSQL's 0009 makes the event feed wait for
-- transactions that took an event id and have not committed yet; SQLite has one
-- writer at a time, so events commit in id order and a consumer paging by id
-- never passes one that commits later.
SELECT 1;
