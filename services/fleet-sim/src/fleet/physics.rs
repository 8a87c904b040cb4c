//! Ride physics on worker threads.
//!
//! A ride's physics (trip, rider, plant and EMS at the plant rate) depends
//! only on what is known when the bike unlocks: the bike's state, the
//! set-point fleetd sent and the ride's seed. So the event loop hands it to
//! this pool the moment the ride starts and goes on with other events; it
//! needs the result only when the ride can have ended. Every ride gives the
//! same result on any thread, so the run does not depend on the number of
//! workers, only its wall time does.

use bike_agent::hal::SimulatedBike;
use bike_agent::session::{Assist, RideOutcome, ride_bike};
use ems_core::ems::RideSetpoint;
use ems_core::ride::RideConfig;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use tokio::sync::oneshot;

/// One ride to simulate.
#[derive(Debug)]
pub struct Job {
    /// The bike (moved to the worker and back).
    pub bike: SimulatedBike,
    /// The set-point of the unlock command.
    pub setpoint: RideSetpoint,
    /// The ride.
    pub ride: RideConfig,
    /// The controller.
    pub assist: Assist,
}

/// The bike after the ride and what the ride produced.
pub type Done = Result<(SimulatedBike, RideOutcome), String>;

type Task = (Job, oneshot::Sender<Done>);

/// A fixed pool of worker threads.
#[derive(Debug)]
pub struct Pool {
    tx: Option<mpsc::Sender<Task>>,
    workers: Vec<std::thread::JoinHandle<()>>,
}

impl Pool {
    /// `threads` workers (at least one).
    pub fn new(threads: usize) -> Self {
        let (tx, rx) = mpsc::channel::<Task>();
        let rx = Arc::new(Mutex::new(rx));
        let workers = (0..threads.max(1))
            .map(|i| {
                let rx = rx.clone();
                std::thread::Builder::new()
                    .name(format!("ride-physics-{i}"))
                    .spawn(move || {
                        lower_priority();
                        loop {
                            let task = rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
                            let Ok((mut job, reply)) = task else { return };
                            let out = ride_bike(&mut job.bike, &job.setpoint, job.ride, job.assist)
                                .map(|o| (job.bike, o))
                                .map_err(|e| e.to_string());
                            let _ = reply.send(out);
                        }
                    })
                    .expect("spawning a physics worker")
            })
            .collect();
        Self {
            tx: Some(tx),
            workers,
        }
    }

    /// Start a ride; its result arrives on the receiver.
    pub fn submit(&self, job: Job) -> oneshot::Receiver<Done> {
        let (reply, rx) = oneshot::channel();
        if let Some(tx) = &self.tx {
            // Workers only stop when the pool is dropped, so the send succeeds.
            let _ = tx.send((job, reply));
        }
        rx
    }
}

/// Run this thread at nice 10.
///
/// The event loop and the in-process fleetd's SQLite threads take turns on
/// the run's critical path: every SQL statement hands over to a connection
/// thread and back, a few hundred hand-overs a second. With as many physics
/// workers as cores, each hand-over had to win a core from a CPU-bound
/// physics thread. Physics has a deep queue of rides and is needed only when
/// a ride can end, so it yields: at nice 10 it still gets every cycle the loop
/// leaves idle. Lowering one's own priority needs no privilege; if the OS
/// refuses anyway the worker runs at normal priority (only the speed changes,
/// never the results).
fn lower_priority() {
    use thread_priority::{ThreadPriority, ThreadPriorityValue, set_current_thread_priority};
    // Crossplatform 24 of 0..99 maps to nice 10 on Linux.
    if let Ok(p) = ThreadPriorityValue::try_from(24u8) {
        let _ = set_current_thread_priority(ThreadPriority::Crossplatform(p));
    }
}

impl Drop for Pool {
    fn drop(&mut self) {
        self.tx.take();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}
