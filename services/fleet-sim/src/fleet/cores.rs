//! Which cores the fleet simulation's threads run on.
//!
//! The run has two kinds of work. The *critical path* is the event loop, the
//! in-process fleetd it talks to over loopback and fleetd's SQLite connection
//! threads: they take turns, a hand-over (a futex wake-up) for every SQL
//! statement and every HTTP exchange, a few thousand a second. The *ride
//! physics* is CPU-bound and has a deep queue.
//!
//! Left to the scheduler, the critical path's threads wake each other across
//! cores. On a virtual machine every such wake-up is an inter-processor
//! interrupt through the hypervisor, and the threads' caches go cold: measured
//! on the 2-vCPU VM (docs/BENCHMARKS.md, "Fleet simulation"), the loop and the
//! SQLite threads used 1.5 times the CPU of the same work on one core, and the
//! second core bought nothing (100 × 7: about 95 rides/s on two cores, 86 on
//! one). So the event loop pins itself to the first core it may use *before*
//! fleetd starts, and every thread it spawns afterwards (SQLite connection
//! threads, tokio's blocking pool) inherits that core: their hand-overs are
//! same-core switches. Physics workers get the other cores. One more worker
//! shares the loop's core under `SCHED_IDLE`, the Linux policy that runs a
//! thread only when nothing else on the core wants it, so the critical path
//! never waits for it and physics still gets every cycle the loop leaves idle.
//!
//! Placement changes only the wall time, never the results: every ride gives
//! the same outcome on any worker. Where the OS refuses (another platform, a
//! single allowed core, a restricted container) nothing is pinned and the
//! workers run at nice 10, the behaviour before placement existed.

/// The cores of one run: the event loop's and the physics workers'.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Cores {
    /// The core the event loop is pinned to (None: nothing pinned).
    loop_cpu: Option<usize>,
    /// The cores reserved for physics (empty when nothing is pinned).
    physics_cpus: Vec<usize>,
}

/// How one physics worker was placed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorkerPlace {
    /// On the physics cores, at nice 10.
    Physics,
    /// On the event loop's core, under `SCHED_IDLE`.
    Scavenger,
    /// Not pinned, at nice 10.
    Floating,
}

impl Cores {
    /// Pin the calling thread (the one that will run the event loop and start
    /// fleetd) to the first allowed core and keep the others for physics.
    /// With fewer than two allowed cores, or if the OS refuses, pins nothing.
    pub fn pin_event_loop() -> Self {
        let allowed = os::allowed_cpus();
        match allowed.split_first() {
            Some((&first, rest)) if !rest.is_empty() && os::pin_current_thread(&[first]) => Self {
                loop_cpu: Some(first),
                physics_cpus: rest.to_vec(),
            },
            _ => Self::default(),
        }
    }

    /// The default number of physics workers. Pinned: one per physics core
    /// plus the scavenger on the loop's core. Not pinned: every core but one
    /// (at least one), since unpinned workers on every core slowed the
    /// critical path's hand-overs even at nice 10.
    pub fn default_workers(&self) -> usize {
        if self.loop_cpu.is_some() {
            self.physics_cpus.len() + 1
        } else {
            std::thread::available_parallelism()
                .map(|n| n.get().saturating_sub(1))
                .unwrap_or(1)
                .max(1)
        }
    }

    /// Where worker `index` goes: the first workers on the physics cores
    /// (one per core), any further ones on the loop's core as scavengers.
    pub fn place_of(&self, index: usize) -> WorkerPlace {
        match self.loop_cpu {
            None => WorkerPlace::Floating,
            Some(_) if index < self.physics_cpus.len() => WorkerPlace::Physics,
            Some(_) => WorkerPlace::Scavenger,
        }
    }

    /// Place the calling thread as worker `index`; returns where it went.
    /// A refusal by the OS leaves the thread floating (only speed changes).
    pub fn place_current_worker(&self, index: usize) -> WorkerPlace {
        let place = self.place_of(index);
        let placed = match place {
            WorkerPlace::Physics => os::pin_current_thread(&self.physics_cpus),
            WorkerPlace::Scavenger => {
                self.loop_cpu.is_some_and(|c| os::pin_current_thread(&[c]))
                    && os::idle_policy_current_thread()
            }
            WorkerPlace::Floating => false,
        };
        if placed && place == WorkerPlace::Scavenger {
            return place;
        }
        if !placed && place != WorkerPlace::Floating {
            // Undo a half-done placement: back on every allowed core.
            let mut all = self.physics_cpus.clone();
            all.extend(self.loop_cpu);
            os::pin_current_thread(&all);
        }
        nice_10_current_thread();
        if placed { place } else { WorkerPlace::Floating }
    }
}

#[cfg(target_os = "linux")]
mod os {
    use nix::sched::{CpuSet, sched_getaffinity, sched_setaffinity};
    use nix::unistd::Pid;

    /// The cores this thread may run on, in ascending order.
    pub fn allowed_cpus() -> Vec<usize> {
        match sched_getaffinity(Pid::from_raw(0)) {
            Ok(set) => (0..CpuSet::count())
                .filter(|&c| set.is_set(c).unwrap_or(false))
                .collect(),
            Err(_) => Vec::new(),
        }
    }

    /// Restrict the calling thread to `cpus`.
    pub fn pin_current_thread(cpus: &[usize]) -> bool {
        let mut set = CpuSet::new();
        for &c in cpus {
            if set.set(c).is_err() {
                return false;
            }
        }
        // Pid 0 is the calling thread.
        sched_setaffinity(Pid::from_raw(0), &set).is_ok()
    }

    /// `SCHED_IDLE` for the calling thread (needs no privilege).
    pub fn idle_policy_current_thread() -> bool {
        use thread_priority::unix::{
            NormalThreadSchedulePolicy, ThreadSchedulePolicy, set_thread_priority_and_policy,
            thread_native_id,
        };
        set_thread_priority_and_policy(
            thread_native_id(),
            thread_priority::ThreadPriority::Min,
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Idle),
        )
        .is_ok()
    }
}

#[cfg(not(target_os = "linux"))]
mod os {
    pub fn allowed_cpus() -> Vec<usize> {
        Vec::new()
    }
    pub fn pin_current_thread(_cpus: &[usize]) -> bool {
        false
    }
    pub fn idle_policy_current_thread() -> bool {
        false
    }
}

/// Run the calling thread at nice 10: lowering one's own priority needs no
/// privilege; if the OS refuses anyway only the speed changes.
fn nice_10_current_thread() {
    use thread_priority::{ThreadPriority, ThreadPriorityValue, set_current_thread_priority};
    // Crossplatform 24 of 0..99 maps to nice 10 on Linux.
    if let Ok(p) = ThreadPriorityValue::try_from(24u8) {
        let _ = set_current_thread_priority(ThreadPriority::Crossplatform(p));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pinned(loop_cpu: usize, physics: &[usize]) -> Cores {
        Cores {
            loop_cpu: Some(loop_cpu),
            physics_cpus: physics.to_vec(),
        }
    }

    #[test]
    fn workers_fill_the_physics_cores_then_scavenge_on_the_loop_core() {
        let c = pinned(0, &[1]);
        assert_eq!(c.default_workers(), 2);
        assert_eq!(c.place_of(0), WorkerPlace::Physics);
        assert_eq!(c.place_of(1), WorkerPlace::Scavenger);
        assert_eq!(c.place_of(2), WorkerPlace::Scavenger);
        let c = pinned(2, &[3, 5, 7]);
        assert_eq!(c.default_workers(), 4);
        assert_eq!(
            (0..4).map(|i| c.place_of(i)).collect::<Vec<_>>(),
            [
                WorkerPlace::Physics,
                WorkerPlace::Physics,
                WorkerPlace::Physics,
                WorkerPlace::Scavenger
            ]
        );
    }

    #[test]
    fn unpinned_workers_float_and_leave_a_core_for_the_loop() {
        let c = Cores::default();
        assert_eq!(c.place_of(0), WorkerPlace::Floating);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(c.default_workers(), cores.saturating_sub(1).max(1));
    }

    /// On the real OS, in a thread of its own (pinning is per thread): the
    /// loop takes the first allowed core, and a worker placed afterwards
    /// really runs where `place_of` says.
    #[cfg(target_os = "linux")]
    #[test]
    fn pinning_really_restricts_the_threads() {
        std::thread::spawn(|| {
            let allowed = os::allowed_cpus();
            let cores = Cores::pin_event_loop();
            if allowed.len() < 2 {
                assert_eq!(cores, Cores::default());
                return;
            }
            assert_eq!(os::allowed_cpus(), [allowed[0]]);
            assert_eq!(cores.physics_cpus, allowed[1..]);
            let (c, a) = (cores.clone(), allowed.clone());
            let worker = std::thread::spawn(move || {
                // Inherited from the loop until placed.
                assert_eq!(os::allowed_cpus(), [a[0]]);
                let place = c.place_current_worker(0);
                (place, os::allowed_cpus())
            });
            let (place, cpus) = worker.join().unwrap();
            assert_eq!(place, WorkerPlace::Physics);
            assert_eq!(cpus, allowed[1..]);
            let c = cores.clone();
            let scav = std::thread::spawn(move || c.place_current_worker(1));
            assert_eq!(scav.join().unwrap(), WorkerPlace::Scavenger);
        })
        .join()
        .unwrap();
    }
}
