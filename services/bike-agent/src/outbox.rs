//! The durable outbox: messages the server must receive exactly once (the
//! lock report above all) wait here until the server acknowledges them.
//!
//! Storage is an append-only log of JSON lines in one file: `put` records
//! queue a message, `ack` records retire it. A `put` is fsynced before
//! [`Outbox::push`] returns, so a message the caller was told is queued
//! survives a crash of the agent, a power cut or a server outage. An `ack` is
//! written but not fsynced: it survives a crash of the agent (the kernel has
//! it), and if a power cut loses it the message is simply sent again, which
//! the server's idempotency key makes harmless. Half the fsyncs, the same
//! guarantee. A simulated bike may ask for less ([`Durability::ProcessCrash`]:
//! nothing fsynced), since its power cut is the simulator's own crash. On open the log is replayed; a torn last line (a crash in the
//! middle of an append, whose call therefore never returned) is ignored.
//! When the log holds many retired records it is compacted: the pending
//! messages are written to a temporary file, fsynced, renamed over the log
//! and the directory is fsynced, so the log is always either the old or the
//! new one.
//!
//! One process owns an outbox at a time: [`Outbox::open`] takes an exclusive
//! advisory lock (flock) on a sidecar file `<log>.lock` and holds it until the
//! outbox is dropped; a second agent started on the same log (a
//! misconfigured unit, a restart racing the old process) is refused with
//! [`OutboxError::Busy`] instead of interleaving its appends and compactions
//! with the first one's, which loses messages. The lock is on a sidecar, not
//! on the log, because compaction renames a new file over the log and a lock
//! on the old inode would stop guarding it. The kernel drops the lock when the
//! process dies, so a crash never leaves the outbox locked; the sidecar file
//! itself stays and is harmless.
//!
//! Messages carry an idempotency key (e.g. `lock:<rental id>`): pushing the
//! same key twice queues it once, and the server applies a key once, so a
//! message resent after a crash between "server applied" and "ack written"
//! changes nothing the second time.

use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Compact the log once it holds this many records more than pending messages.
const COMPACT_AFTER_RETIRED: usize = 256;

/// Errors of the outbox (all I/O: the caller must not consider a message queued).
#[derive(Debug, Error)]
pub enum OutboxError {
    /// Reading or writing the log failed.
    #[error("outbox {path}: {source}")]
    Io {
        /// The log file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A message could not be serialised.
    #[error("outbox: {0}")]
    Encode(#[from] serde_json::Error),
    /// Another process (or another `Outbox` in this one) holds the log.
    #[error("outbox {path} is in use by another agent (lock {lock})")]
    Busy {
        /// The log file.
        path: PathBuf,
        /// The lock file held by the other owner.
        lock: PathBuf,
    },
}

/// What a queued message must survive: how far an append reaches before
/// [`Outbox::push`] returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Durability {
    /// A power cut: `put` records and compactions are fsynced. What a real
    /// bike needs, and the default.
    #[default]
    PowerCut,
    /// A crash of the process, not of the OS: records are written to the
    /// kernel and never fsynced. For simulated bikes, whose "power" is the
    /// simulator's own process (fleet-sim; like its fleetd's
    /// `synchronous=normal`), where an fsync per ride only costs time.
    ProcessCrash,
}

/// Whether an append must reach the disk before it returns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fsync {
    /// fsync (the data and the file's new length).
    Data,
    /// Written to the kernel only (survives a crash of the process).
    No,
}

/// One queued message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OutboxEntry {
    /// Idempotency key, unique per message.
    pub key: String,
    /// What it is (e.g. `lock_report`), for logs and routing.
    pub kind: String,
    /// Server path relative to the base URL, e.g. `/v1/rentals/42/lock`.
    pub path: String,
    /// JSON body.
    pub body: serde_json::Value,
    /// Order of queuing (oldest first).
    pub seq: u64,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case")]
enum Record {
    Put(OutboxEntry),
    Ack { key: String },
}

/// The outbox on disk.
#[derive(Debug)]
pub struct Outbox {
    path: PathBuf,
    file: File,
    /// Holds the exclusive lock on `<log>.lock` for the outbox's lifetime.
    _lock: File,
    pending: BTreeMap<u64, OutboxEntry>,
    next_seq: u64,
    records: usize,
    durability: Durability,
    /// An append failed: the log may end in part of a record (a short write
    /// on a full disk) that the next append would glue onto. Or a compaction
    /// failed after its rename: `file` may be the old log, unlinked.
    torn: bool,
    /// Failed deliveries in a row, by key, since this process opened the
    /// outbox (not on disk: after a restart every message has a fresh start).
    failures: HashMap<String, u32>,
    /// Unreadable lines of the log that could not be kept aside in
    /// `<log>.corrupt` at open (a full disk, a `.corrupt` the agent may not
    /// write): every compaction writes them back into the log as they were,
    /// and the next open tries again to keep them aside. Before, the
    /// compaction at open rewrote the log without them all the same, and on
    /// a full disk with nothing else queued (an empty compaction needs no
    /// space) a lock report in a newer agent's format was erased for good.
    unkept: Vec<Vec<u8>>,
    /// Test hook: the reopen after a compaction's rename fails, as it does
    /// when the process is out of file descriptors.
    #[cfg(test)]
    fail_reopen: bool,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutboxError + '_ {
    move |source| OutboxError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Tries, and the pause between them, before a held outbox lock means
/// another owner (about one second in all).
const LOCK_ATTEMPTS: u32 = 50;
const LOCK_RETRY: std::time::Duration = std::time::Duration::from_millis(20);

/// `<log><suffix>` beside the log at `path` (`o.log` → `o.log.lock`).
pub(crate) fn sidecar(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    path.with_file_name(name)
}

/// Keep the records the replay could not read in `<log>.corrupt` (appended,
/// fsynced) before compaction rewrites the log without them. A torn tail is
/// a crash's half-written append that nobody was told was queued; a line
/// unreadable in the middle is flash corruption or a newer agent's format
/// (a rollback), and may be a lock report that was. Erasing it would lose
/// it beyond any operator's reach; here it can be read and replayed by hand.
/// Best effort: a bike that cannot keep them still starts, and the log keeps
/// them instead (see `Outbox::unkept`). Whether they are kept aside.
fn keep_unreadable(path: &Path, lines: &[Vec<u8>]) -> bool {
    if lines.is_empty() {
        return true;
    }
    let corrupt = sidecar(path, ".corrupt");
    let kept = OpenOptions::new()
        .create(true)
        .append(true)
        .open(&corrupt)
        .and_then(|mut f| {
            for l in lines {
                f.write_all(l)?;
                f.write_all(b"\n")?;
            }
            f.sync_all()
        });
    match kept {
        Ok(()) => {
            tracing::warn!(path = %corrupt.display(), records = lines.len(), "outbox: unreadable records kept aside");
            true
        }
        Err(e) => {
            tracing::error!(path = %corrupt.display(), error = %e, records = lines.len(), "outbox: unreadable records could not be kept aside; they stay in the log");
            false
        }
    }
}

/// Take the exclusive lock on the sidecar of the log at `path`.
///
/// A file system without flock support (some network mounts) gets no lock
/// rather than no outbox: a bike that cannot start loses more than one that
/// is merely unguarded against a second copy of itself.
fn lock_exclusively(path: &Path) -> Result<File, OutboxError> {
    let lock_path = sidecar(path, ".lock");
    let file = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(io(&lock_path))?;
    // A lock held for a moment is let go of: the old agent of a restart that
    // is still exiting, or a child process forked by another thread of this
    // one, which shares the lock's open file until it execs. Only a holder
    // that keeps it for a second is another owner.
    let mut attempts = 0;
    let locked = loop {
        match file.try_lock() {
            Err(std::fs::TryLockError::WouldBlock) if attempts < LOCK_ATTEMPTS => {
                attempts += 1;
                std::thread::sleep(LOCK_RETRY);
            }
            other => break other,
        }
    };
    match locked {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => Err(OutboxError::Busy {
            path: path.to_path_buf(),
            lock: lock_path,
        }),
        Err(std::fs::TryLockError::Error(e)) if e.kind() == std::io::ErrorKind::Unsupported => {
            tracing::warn!(lock = %lock_path.display(), "outbox: no file locking here; a second agent on this log would not be refused");
            Ok(file)
        }
        Err(std::fs::TryLockError::Error(e)) => Err(io(&lock_path)(e)),
    }
}

impl Outbox {
    /// Open (or create) the outbox at `path` and replay its log; messages
    /// survive a power cut ([`Durability::PowerCut`]).
    pub fn open(path: impl AsRef<Path>) -> Result<Self, OutboxError> {
        Self::open_with(path, Durability::PowerCut)
    }

    /// [`Outbox::open`] with the given durability.
    pub fn open_with(path: impl AsRef<Path>, durability: Durability) -> Result<Self, OutboxError> {
        let path = path.as_ref().to_path_buf();
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io(&path))?;
        }
        // Before the replay: the owner may be compacting the log right now.
        let lock = lock_exclusively(&path)?;
        let mut pending = BTreeMap::new();
        let mut next_seq = 0;
        let mut records = 0;
        let mut unreadable = Vec::new();
        if path.exists() {
            let reader = BufReader::new(File::open(&path).map_err(io(&path))?);
            // Lines as bytes, not `lines()`: a stray byte that is not UTF-8
            // (flash corruption) would fail the whole open and keep the agent
            // from starting, instead of costing one record.
            for line in reader.split(b'\n') {
                let line = line.map_err(io(&path))?;
                let Ok(record) = serde_json::from_slice::<Record>(&line) else {
                    // A torn append from a crash (its caller never got an
                    // Ok), or worse: kept aside, see `keep_unreadable`.
                    tracing::warn!(path = %path.display(), "outbox: ignoring an unreadable record");
                    if !line.iter().all(u8::is_ascii_whitespace) {
                        unreadable.push(line);
                    }
                    continue;
                };
                records += 1;
                match record {
                    Record::Put(mut e) => {
                        if !pending.values().any(|p: &OutboxEntry| p.key == e.key) {
                            // Numbered again in the order of the log, which is
                            // the order of queuing (appends, and compactions
                            // that write oldest first), not by the `seq` on
                            // disk: a corrupt but readable record whose `seq`
                            // repeats another's replaced that message in
                            // `pending` (and the next compaction erased it),
                            // and one with `seq` u64::MAX overflowed
                            // `seq + 1` (a panic at every start in a debug
                            // build, a wrap to 0 in release). One number per
                            // line read: this cannot overflow.
                            e.seq = next_seq;
                            next_seq += 1;
                            pending.insert(e.seq, e);
                        }
                    }
                    Record::Ack { key } => pending.retain(|_, e| e.key != key),
                }
            }
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io(&path))?;
        let mut outbox = Self {
            path,
            file,
            _lock: lock,
            pending,
            next_seq,
            records,
            durability,
            torn: false,
            failures: HashMap::new(),
            unkept: Vec::new(),
            #[cfg(test)]
            fail_reopen: false,
        };
        if !keep_unreadable(&outbox.path, &unreadable) {
            outbox.unkept = unreadable;
        }
        // A torn tail would glue onto the next append; compacting rewrites it
        // clean. On a full disk it cannot: the agent starts anyway and
        // delivers from memory, and the first append compacts first (`torn`).
        if let Err(e) = outbox.compact() {
            tracing::warn!(path = %outbox.path.display(), error = %e, "outbox: cannot compact at open; going on from memory");
            outbox.torn = true;
        }
        Ok(outbox)
    }

    /// Queue a message under `key`; returns false if that key is already queued.
    pub fn push(
        &mut self,
        key: &str,
        kind: &str,
        path: &str,
        body: serde_json::Value,
    ) -> Result<bool, OutboxError> {
        if self.contains(key) {
            return Ok(false);
        }
        let entry = OutboxEntry {
            key: key.to_string(),
            kind: kind.to_string(),
            path: path.to_string(),
            body,
            seq: self.next_seq,
        };
        self.append(&Record::Put(entry.clone()), Fsync::Data)?;
        self.next_seq += 1;
        self.pending.insert(entry.seq, entry);
        Ok(true)
    }

    /// The server acknowledged `key`: retire it (no-op if it is not queued).
    pub fn ack(&mut self, key: &str) -> Result<(), OutboxError> {
        if !self.contains(key) {
            return Ok(());
        }
        // Not fsynced: a lost ack only resends an idempotent message. For the
        // same reason the entry is retired in memory even when the ack cannot
        // be written (a full disk): kept, it was resent on every flush.
        let written = self.append(
            &Record::Ack {
                key: key.to_string(),
            },
            Fsync::No,
        );
        self.pending.retain(|_, e| e.key != key);
        self.failures.remove(key);
        written?;
        if self.records - self.pending.len() > COMPACT_AFTER_RETIRED {
            self.compact()?;
        }
        Ok(())
    }

    /// Whether a message is queued under `key`.
    pub fn contains(&self, key: &str) -> bool {
        self.pending.values().any(|e| e.key == key)
    }

    /// Count a failed delivery of `key`; how many failed in a row since it
    /// was queued (or the outbox opened). Forgotten when it is acknowledged.
    pub fn delivery_failed(&mut self, key: &str) -> u32 {
        let n = self.failures.entry(key.to_string()).or_default();
        *n = n.saturating_add(1);
        *n
    }

    /// Queued messages, oldest first.
    pub fn pending(&self) -> Vec<OutboxEntry> {
        self.pending.values().cloned().collect()
    }

    /// Number of queued messages.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Whether nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.pending.is_empty()
    }

    /// The log file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn append(&mut self, record: &Record, sync: Fsync) -> Result<(), OutboxError> {
        if self.torn {
            // Rewrite the log from memory first: appended after a partial
            // record, this one would be unreadable on replay, and lost
            // although it was fsynced and reported queued.
            self.compact()?;
        }
        let mut line = serde_json::to_vec(record)?;
        line.push(b'\n');
        let written = self.file.write_all(&line).and_then(|()| {
            if sync == Fsync::Data && self.durability == Durability::PowerCut {
                self.file.sync_data()
            } else {
                Ok(())
            }
        });
        if let Err(e) = written {
            self.torn = true;
            return Err(io(&self.path)(e));
        }
        self.records += 1;
        Ok(())
    }

    /// Rewrite the log with only the pending messages, atomically.
    fn compact(&mut self) -> Result<(), OutboxError> {
        let tmp = self.path.with_extension("compact");
        {
            let mut f = File::create(&tmp).map_err(io(&tmp))?;
            // Whole lines (a torn tail gets its newline): unreadable again
            // at the next open, which keeps them aside if it can.
            for l in &self.unkept {
                f.write_all(l).map_err(io(&tmp))?;
                f.write_all(b"\n").map_err(io(&tmp))?;
            }
            for e in self.pending.values() {
                let mut line = serde_json::to_vec(&Record::Put(e.clone()))?;
                line.push(b'\n');
                f.write_all(&line).map_err(io(&tmp))?;
            }
            if self.durability == Durability::PowerCut {
                f.sync_all().map_err(io(&tmp))?;
            }
        }
        std::fs::rename(&tmp, &self.path).map_err(io(&self.path))?;
        // Until this compaction is done, the next append compacts first: if
        // the reopen fails, `file` is still the old log, which the rename
        // unlinked, and appends to it would return Ok and vanish on reopen; if
        // the directory's fsync fails, a power cut may bring the old log back.
        self.torn = true;
        #[cfg(test)]
        if self.fail_reopen {
            return Err(io(&self.path)(std::io::Error::other("test: no reopen")));
        }
        self.file = OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(io(&self.path))?;
        self.records = self.pending.len();
        if self.durability == Durability::PowerCut {
            sync_dir_of(&self.path).map_err(io(&self.path))?;
        }
        self.torn = false;
        Ok(())
    }
}

/// fsync the directory holding `path`: a rename into it is durable only once
/// the directory is. A bare file name ("o.log") has the empty path as its
/// parent: that is the working directory, which must be synced too.
pub(crate) fn sync_dir_of(path: &Path) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    File::open(dir)?.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn a_queued_message_survives_reopening_until_acknowledged() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("outbox.log");
        {
            let mut o = Outbox::open(&path).unwrap();
            assert!(
                o.push(
                    "lock:1",
                    "lock_report",
                    "/v1/rentals/1/lock",
                    json!({"soc": 0.6})
                )
                .unwrap()
            );
            assert!(
                o.push(
                    "lock:2",
                    "lock_report",
                    "/v1/rentals/2/lock",
                    json!({"soc": 0.7})
                )
                .unwrap()
            );
        } // dropped without ack: as if the agent crashed
        let mut o = Outbox::open(&path).unwrap();
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["lock:1", "lock:2"]);
        o.ack("lock:1").unwrap();
        drop(o);
        let o = Outbox::open(&path).unwrap();
        assert_eq!(o.pending().len(), 1);
        assert_eq!(o.pending()[0].body, json!({"soc": 0.7}));
    }

    #[test]
    fn an_ack_lost_in_a_power_cut_only_resends_the_message() {
        // Acks are not fsynced: model the power cut by cutting the log back to
        // its fsynced part (the put), then reopen as the agent would.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        let synced_len = {
            let mut o = Outbox::open(&path).unwrap();
            o.push(
                "lock:7",
                "lock_report",
                "/v1/rentals/7/lock",
                json!({"soc": 0.5}),
            )
            .unwrap();
            let len = std::fs::metadata(&path).unwrap().len();
            o.ack("lock:7").unwrap();
            assert!(
                std::fs::metadata(&path).unwrap().len() > len,
                "the ack is written"
            );
            len
        };
        let f = OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(synced_len).unwrap();
        drop(f);
        let mut o = Outbox::open(&path).unwrap();
        let pending = o.pending();
        assert_eq!(pending.len(), 1, "the message is pending again");
        assert_eq!(pending[0].key, "lock:7", "with its idempotency key");
        o.ack("lock:7").unwrap();
        assert!(o.is_empty());
    }

    #[test]
    fn a_process_crash_outbox_keeps_its_messages_across_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        {
            let mut o = Outbox::open_with(&path, Durability::ProcessCrash).unwrap();
            for k in 0..300 {
                o.push(&format!("lock:{k}"), "lock_report", "/p", json!(k))
                    .unwrap();
                if k % 2 == 0 {
                    o.ack(&format!("lock:{k}")).unwrap(); // and compactions
                }
            }
        } // the process "crashed": dropped without acks for the odd keys
        let o = Outbox::open_with(&path, Durability::ProcessCrash).unwrap();
        assert_eq!(o.len(), 150);
        assert!(
            o.pending()
                .iter()
                .all(|e| e.body.as_u64().unwrap() % 2 == 1)
        );
    }

    #[test]
    fn a_second_owner_of_the_same_log_is_refused_until_the_first_is_gone() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        let mut first = Outbox::open(&path).unwrap();
        first.push("a", "lock_report", "/a", json!(1)).unwrap();
        match Outbox::open(&path) {
            Err(OutboxError::Busy { path: p, lock }) => {
                assert_eq!(p, path);
                assert_eq!(lock, dir.path().join("o.log.lock"));
            }
            other => panic!("a second owner was let in: {other:?}"),
        }
        // The refused open changed nothing: the owner goes on, and the log
        // still holds its message.
        first.push("b", "lock_report", "/b", json!(2)).unwrap();
        drop(first);
        let o = Outbox::open(&path).expect("free once the owner is gone");
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a", "b"]);
        // Another log in the same directory has its own lock.
        Outbox::open(dir.path().join("other.log")).unwrap();
    }

    #[test]
    fn the_same_key_is_queued_once() {
        let dir = tempfile::tempdir().unwrap();
        let mut o = Outbox::open(dir.path().join("o.log")).unwrap();
        assert!(o.push("k", "lock_report", "/p", json!(1)).unwrap());
        assert!(!o.push("k", "lock_report", "/p", json!(2)).unwrap());
        assert_eq!(o.len(), 1);
        assert_eq!(o.pending()[0].body, json!(1));
    }

    #[test]
    fn a_torn_last_record_is_ignored_and_the_log_stays_usable() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        {
            let mut o = Outbox::open(&path).unwrap();
            o.push("a", "lock_report", "/a", json!({"x": 1})).unwrap();
        }
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"{\"op\":\"put\",\"key\":\"b\",\"ki").unwrap();
        drop(f);
        let mut o = Outbox::open(&path).unwrap();
        assert_eq!(o.len(), 1);
        o.push("c", "lock_report", "/c", json!(3)).unwrap();
        drop(o);
        let o = Outbox::open(&path).unwrap();
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a", "c"]);
    }

    #[test]
    fn bytes_that_are_not_utf8_are_skipped_like_any_unreadable_record() {
        // Flash corruption, or a torn write inside a multi-byte character.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        {
            let mut o = Outbox::open(&path).unwrap();
            o.push("a", "lock_report", "/a", json!({"x": 1})).unwrap();
        }
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"\xff\xfe garbage \xc3\n").unwrap();
        drop(f);
        let o = Outbox::open(&path).expect("the agent can start");
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a"]);
    }

    #[test]
    fn an_append_that_failed_half_way_does_not_swallow_the_next_one() {
        // A full disk: the write stops part-way through the record. Modelled
        // in a child whose file-size limit is 512 bytes (SIGXFSZ ignored, so
        // the write fails with EFBIG after a short write), lifted by the
        // parent with prlimit(1) before the child appends again.
        const CHILD: &str = "BIKE_AGENT_TORN_APPEND_DIR";
        const NAME: &str =
            "outbox::tests::an_append_that_failed_half_way_does_not_swallow_the_next_one";
        if let Some(dir) = std::env::var_os(CHILD) {
            let mut o = Outbox::open(Path::new(&dir).join("o.log")).unwrap();
            o.push("a", "lock_report", "/a", json!(1)).unwrap();
            let big = json!("x".repeat(4096));
            assert!(o.push("b", "lock_report", "/b", big).is_err());
            println!("\nOUTBOX-TORN");
            std::io::stdout().flush().unwrap();
            let mut line = String::new();
            std::io::stdin().read_line(&mut line).unwrap();
            assert!(o.push("c", "lock_report", "/c", json!(3)).unwrap());
            return;
        }
        // Fails rather than skips: a skipped test reads as a passed one.
        let prlimit = std::process::Command::new("prlimit")
            .arg("--version")
            .output();
        assert!(
            prlimit.is_ok_and(|o| o.status.success()),
            "this test needs prlimit(1), from util-linux"
        );
        let dir = tempfile::tempdir().unwrap();
        let mut child = std::process::Command::new("sh")
            .arg("-c")
            .arg("trap '' XFSZ; ulimit -S -f 1 && exec \"$0\" \"$@\"")
            .arg(std::env::current_exe().unwrap())
            .args(["--exact", NAME, "--nocapture", "--test-threads=1"])
            .env(CHILD, dir.path())
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let mut out = BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        while line.trim() != "OUTBOX-TORN" {
            line.clear();
            assert!(
                out.read_line(&mut line).unwrap() > 0,
                "the child ended early"
            );
        }
        let lifted = std::process::Command::new("prlimit")
            .arg(format!("--pid={}", child.id()))
            .arg("--fsize=unlimited")
            .status()
            .unwrap();
        assert!(lifted.success());
        child.stdin.take().unwrap().write_all(b"go\n").unwrap();
        assert!(child.wait().unwrap().success(), "the child failed");
        let o = Outbox::open(dir.path().join("o.log")).unwrap();
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a", "c"], "c was fsynced and reported queued");
    }

    /// A record unreadable in the middle of the log (flash corruption, a
    /// newer agent's format) is kept aside in `<log>.corrupt`, not erased by
    /// the compaction at open; the readable ones around it stay queued.
    #[test]
    fn unreadable_records_are_kept_aside_not_erased() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        let mut o = Outbox::open(&path).unwrap();
        o.push("a", "lock_report", "/a", json!(1)).unwrap();
        drop(o);
        let garbage = br#"{"v":2,"put":{"key":"x","compressed":"..."}}"#;
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(garbage).unwrap();
        f.write_all(b"\n").unwrap();
        drop(f);
        let mut o = Outbox::open(&path).unwrap();
        o.push("b", "lock_report", "/b", json!(2)).unwrap();
        drop(o);
        let o = Outbox::open(&path).unwrap();
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a", "b"]);
        let kept = std::fs::read(dir.path().join("o.log.corrupt")).unwrap();
        assert_eq!(
            kept,
            [&garbage[..], b"\n"].concat(),
            "kept once, byte for byte"
        );
    }

    /// On a full disk (a child whose file-size limit is 0, SIGXFSZ ignored):
    /// an outbox with a queued report still opens (its compaction cannot be
    /// written) so the bike can deliver it, and an ack that cannot be
    /// written still retires the entry, which was otherwise resent on every
    /// flush.
    #[test]
    fn a_full_disk_neither_keeps_the_outbox_shut_nor_its_delivered_entries_queued() {
        const CHILD: &str = "BIKE_AGENT_FULL_DISK_DIR";
        const NAME: &str = "outbox::tests::a_full_disk_neither_keeps_the_outbox_shut_nor_its_delivered_entries_queued";
        if let Some(dir) = std::env::var_os(CHILD) {
            let mut o = Outbox::open(Path::new(&dir).join("o.log")).expect("opens on a full disk");
            assert_eq!(o.len(), 1);
            assert!(o.ack("a").is_err(), "the ack cannot be written");
            assert!(o.is_empty(), "but the entry is retired");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let mut o = Outbox::open(dir.path().join("o.log")).unwrap();
        o.push("a", "lock_report", "/a", json!(1)).unwrap();
        drop(o);
        on_a_full_disk(NAME, CHILD, dir.path());
    }

    /// Run the test `name` again in a child whose file-size limit is 0
    /// (SIGXFSZ ignored: a write fails with EFBIG, as on a full disk), with
    /// `dir` in the environment variable `child`; fail if the child fails.
    fn on_a_full_disk(name: &str, child: &str, dir: &Path) {
        // Output through pipes: the file-size limit would also refuse the
        // child's writes to a stdout that is a regular file (CI's log).
        let out = std::process::Command::new("sh")
            .arg("-c")
            .arg("trap '' XFSZ; ulimit -S -f 0 && exec \"$0\" \"$@\"")
            .arg(std::env::current_exe().unwrap())
            .args(["--exact", name, "--nocapture", "--test-threads=1"])
            .env(child, dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "the child failed: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// On a full disk, an unreadable record (here a lock report in a newer
    /// agent's format, alone in the log) cannot be kept aside in
    /// `<log>.corrupt`; the compaction at open, which needs no space with
    /// nothing else queued, then erased it. It stays in the log until it can
    /// be kept aside.
    #[test]
    fn an_unreadable_record_that_cannot_be_kept_aside_is_not_erased() {
        const CHILD: &str = "BIKE_AGENT_UNKEPT_DIR";
        const NAME: &str =
            "outbox::tests::an_unreadable_record_that_cannot_be_kept_aside_is_not_erased";
        let newer = br#"{"v":2,"put":{"key":"lock:r9","compressed":"..."}}"#;
        if let Some(dir) = std::env::var_os(CHILD) {
            let o = Outbox::open(Path::new(&dir).join("o.log")).expect("opens on a full disk");
            assert!(o.is_empty());
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        std::fs::write(&path, [&newer[..], b"\n"].concat()).unwrap();
        on_a_full_disk(NAME, CHILD, dir.path());
        let log = std::fs::read(&path).unwrap();
        assert!(
            log.windows(newer.len()).any(|w| w == newer),
            "the record was erased: log {:?}",
            String::from_utf8_lossy(&log)
        );
        // With space again, the next open keeps it aside, once.
        let o = Outbox::open(&path).unwrap();
        assert!(o.is_empty());
        drop(o);
        let kept = std::fs::read(dir.path().join("o.log.corrupt")).unwrap();
        assert_eq!(kept, [&newer[..], b"\n"].concat());
    }

    /// Two readable records with the same `seq` (flash corruption, a log
    /// edited by hand): the second replaced the first in memory, and the
    /// compaction at open erased it. One with `seq` u64::MAX overflowed.
    #[test]
    fn records_whose_seq_repeats_or_is_huge_are_all_replayed_in_log_order() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        let put = |key: &str, seq: u64| {
            let e = OutboxEntry {
                key: key.into(),
                kind: "lock_report".into(),
                path: format!("/{key}"),
                body: json!(key),
                seq,
            };
            let mut l = serde_json::to_vec(&Record::Put(e)).unwrap();
            l.push(b'\n');
            l
        };
        let log = [put("a", 3), put("b", 3), put("c", u64::MAX), put("d", 0)].concat();
        std::fs::write(&path, log).unwrap();
        let mut o = Outbox::open(&path).unwrap();
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a", "b", "c", "d"]);
        assert!(o.push("e", "lock_report", "/e", json!(5)).unwrap());
        drop(o);
        let o = Outbox::open(&path).unwrap();
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a", "b", "c", "d", "e"]);
    }

    /// A compaction (here the one an ack triggers) whose reopen fails after
    /// the rename left `file` on the old log, unlinked: the next push
    /// returned Ok and was gone on reopen. It now compacts again first.
    #[test]
    fn an_append_after_a_compaction_that_failed_half_way_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        let mut o = Outbox::open(&path).unwrap();
        o.push("a", "lock_report", "/a", json!(1)).unwrap();
        o.fail_reopen = true;
        let compaction_failed = (0..2 * COMPACT_AFTER_RETIRED).any(|k| {
            let key = format!("k{k}");
            o.push(&key, "lock_report", "/k", json!(k)).unwrap();
            o.ack(&key).is_err()
        });
        assert!(compaction_failed, "no compaction was triggered");
        o.fail_reopen = false;
        assert!(o.push("b", "lock_report", "/b", json!(2)).unwrap());
        drop(o);
        let o = Outbox::open(&path).unwrap();
        let keys: Vec<_> = o.pending().into_iter().map(|e| e.key).collect();
        assert_eq!(keys, ["a", "b"], "b was fsynced and reported queued");
    }

    #[test]
    fn compaction_keeps_exactly_the_pending_messages() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.log");
        let mut o = Outbox::open(&path).unwrap();
        for k in 0..600 {
            o.push(&format!("k{k}"), "lock_report", "/p", json!(k))
                .unwrap();
            if k % 3 != 0 {
                o.ack(&format!("k{k}")).unwrap();
            }
        }
        drop(o);
        let lines = std::fs::read_to_string(&path).unwrap().lines().count();
        assert!(lines < 600, "compacted: {lines} lines");
        let o = Outbox::open(&path).unwrap();
        assert_eq!(o.len(), 200);
        assert!(
            o.pending()
                .iter()
                .all(|e| e.key[1..].parse::<u32>().unwrap() % 3 == 0)
        );
    }
}
