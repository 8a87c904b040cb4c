//! Rentals the server may have started and this bike holds no lock report
//! of: from just before the unlock acknowledgement until the lock report is
//! queued, and after that for an acknowledgement that never got an answer.
//! Kept on disk beside the outbox (`<log>.unconfirmed`), so that a restart
//! still asks the server about them ([`crate::agent`] closes a ride the
//! server started but the lock never opened for, or that the agent stopped in
//! the middle of).
//!
//! The file is a JSON array, rewritten whole (temporary file, fsync, rename,
//! directory fsync) on every change: twice per ride, and once more for a
//! server unreachable during an unlock. One agent owns it, as it owns the outbox whose lock
//! guards both. A file that cannot be read costs its entries, with a warning,
//! not the start-up, and is copied to `<log>.unconfirmed.corrupt` first (the
//! next save rewrites the list, and the rentals it named are then readable
//! only there, for an operator); a write that fails keeps the list in memory,
//! so only a restart before the next successful write would forget it.

use ems_core::ems::RideSetpoint;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

/// One rental to ask about, with its set-point in the bike's own form `S`
/// (a [`RideSetpoint`] on a parallel bike, a
/// [`ems_core::series::setpoint::SeriesSetpoint`] on a series bike).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(bound(deserialize = "S: DeserializeOwned"))]
pub struct Entry<S = RideSetpoint> {
    /// The rental.
    pub rental_id: String,
    /// Its set-point (a parallel bike's gives the ψ its lock report carries).
    pub setpoint: S,
}

/// The list and its file.
#[derive(Debug)]
pub struct Unconfirmed<S = RideSetpoint> {
    path: PathBuf,
    entries: Vec<Entry<S>>,
}

impl Unconfirmed {
    /// The list of a parallel bike kept beside the outbox log at
    /// `outbox_path` ([`Unconfirmed::open_for`] with [`RideSetpoint`]s).
    pub fn open(outbox_path: &Path) -> Self {
        Self::open_for(outbox_path)
    }
}

impl<S: Serialize + DeserializeOwned> Unconfirmed<S> {
    /// The list kept beside the outbox log at `outbox_path`, as left by the
    /// last run (empty if there is none or it cannot be read: a list written
    /// by a bike of another type, too).
    pub fn open_for(outbox_path: &Path) -> Self {
        let path = crate::outbox::sidecar(outbox_path, ".unconfirmed");
        let entries = match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).unwrap_or_else(|e| {
                tracing::warn!(path = %path.display(), error = %e, "unreadable list of unconfirmed unlocks; starting empty");
                keep_aside(&path, &bytes);
                Vec::new()
            }),
            Err(_) => Vec::new(),
        };
        Self { path, entries }
    }

    /// Whether there is nothing to ask about.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// The rentals to ask about.
    pub fn entries(&self) -> &[Entry<S>] {
        &self.entries
    }

    /// Remember `rental_id` (once).
    pub fn add(&mut self, rental_id: &str, setpoint: S) {
        if self.entries.iter().any(|e| e.rental_id == rental_id) {
            return;
        }
        self.entries.push(Entry {
            rental_id: rental_id.to_string(),
            setpoint,
        });
        self.save();
    }

    /// Keep only the entries `keep` says to.
    pub fn retain(&mut self, keep: impl FnMut(&Entry<S>) -> bool) {
        let before = self.entries.len();
        self.entries.retain(keep);
        if self.entries.len() != before {
            self.save();
        }
    }

    fn save(&self) {
        if let Err(e) = self.write() {
            tracing::warn!(path = %self.path.display(), error = %e, "could not save the unconfirmed unlocks; kept in memory");
        }
    }

    fn write(&self) -> std::io::Result<()> {
        let tmp = self.path.with_extension("unconfirmed-tmp");
        {
            let mut f = File::create(&tmp)?;
            f.write_all(&serde_json::to_vec(&self.entries)?)?;
            f.sync_all()?;
        }
        std::fs::rename(&tmp, &self.path)?;
        crate::outbox::sync_dir_of(&self.path)
    }
}

/// Append an unreadable list to `<path>.corrupt` (best effort, as the
/// outbox keeps its unreadable records): it may name rentals a newer agent
/// wrote in its own format, which the next save would overwrite.
fn keep_aside(path: &Path, bytes: &[u8]) {
    let aside = crate::outbox::sidecar(path, ".corrupt");
    let kept = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&aside)
        .and_then(|mut f| {
            f.write_all(bytes)?;
            f.write_all(b"\n")?;
            f.sync_all()
        });
    match kept {
        Ok(()) => {
            tracing::warn!(path = %aside.display(), "unreadable list of unconfirmed unlocks kept aside")
        }
        Err(e) => {
            tracing::error!(path = %aside.display(), error = %e, "unreadable list of unconfirmed unlocks could not be kept aside")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ems_core::ems::profile::Profile;
    use ems_core::ems::{SetpointInput, compute_setpoint};
    use ems_core::rider::RiderType;

    fn setpoint() -> RideSetpoint {
        compute_setpoint(&SetpointInput::new(
            Profile::default_for(RiderType::Fit),
            0.6,
        ))
        .unwrap()
    }

    #[test]
    fn the_list_survives_a_restart_and_forgets_what_was_settled() {
        let dir = tempfile::tempdir().unwrap();
        let outbox = dir.path().join("o.log");
        let mut u = Unconfirmed::open(&outbox);
        assert!(u.is_empty());
        u.add("r1", setpoint());
        u.add("r2", setpoint());
        u.add("r1", setpoint());
        drop(u);
        let mut u = Unconfirmed::open(&outbox);
        let ids: Vec<_> = u.entries().iter().map(|e| e.rental_id.clone()).collect();
        assert_eq!(ids, ["r1", "r2"]);
        assert_eq!(u.entries()[0].setpoint, setpoint());
        u.retain(|e| e.rental_id != "r1");
        drop(u);
        let u = Unconfirmed::open(&outbox);
        assert_eq!(u.entries().len(), 1);
        assert_eq!(u.entries()[0].rental_id, "r2");
    }

    #[test]
    fn an_unreadable_list_costs_its_entries_not_the_start_up() {
        let dir = tempfile::tempdir().unwrap();
        let outbox = dir.path().join("o.log");
        std::fs::write(
            dir.path().join("o.log.unconfirmed"),
            b"[{\"rental_id\": \xff",
        )
        .unwrap();
        let mut list = Unconfirmed::open(&outbox);
        assert!(list.is_empty());
        // Kept aside, and still there after the next save rewrote the list.
        list.add("rnt_1", setpoint());
        let aside = std::fs::read(dir.path().join("o.log.unconfirmed.corrupt")).unwrap();
        assert_eq!(aside, b"[{\"rental_id\": \xff\n");
        assert_eq!(Unconfirmed::open(&outbox).entries().len(), 1);
    }
}
