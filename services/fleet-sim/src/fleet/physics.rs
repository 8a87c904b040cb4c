//! Ride physics on worker threads.
//!
//! A ride's physics (trip, rider, plant and EMS at the plant rate) depends
//! only on what is known when the bike unlocks: the bike's state, the
//! set-point fleetd sent and the ride's seed. So the event loop hands it to
//! this pool the moment the ride starts and goes on with other events; it
//! needs the result only when the ride can have ended. Every ride gives the
//! same result on any thread, so the run does not depend on the number of
//! workers, only its wall time does.

use super::cores::Cores;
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

/// What a ride produced.
#[derive(Debug)]
pub struct Ridden {
    /// The bike after the ride.
    pub bike: SimulatedBike,
    /// The ride's totals (its lowest SoC included: `outcome.ride.soc_min`),
    /// the EMS's summary and the runtime's counters.
    pub outcome: RideOutcome,
}

/// The bike after the ride and what the ride produced.
pub type Done = Result<Ridden, String>;

type Task = (Job, oneshot::Sender<Done>);

/// A fixed pool of worker threads.
#[derive(Debug)]
pub struct Pool {
    tx: Option<mpsc::Sender<Task>>,
    workers: Vec<std::thread::JoinHandle<()>>,
}

impl Pool {
    /// `threads` workers (at least one), placed on `cores`.
    pub fn new(threads: usize, cores: &Cores) -> Self {
        let (tx, rx) = mpsc::channel::<Task>();
        let rx = Arc::new(Mutex::new(rx));
        let workers = (0..threads.max(1))
            .map(|i| {
                let rx = rx.clone();
                let cores = cores.clone();
                std::thread::Builder::new()
                    .name(format!("ride-physics-{i}"))
                    .spawn(move || {
                        cores.place_current_worker(i);
                        loop {
                            let task = rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
                            let Ok((mut job, reply)) = task else { return };
                            let out = ride_bike(&mut job.bike, &job.setpoint, job.ride, job.assist)
                                .map(|outcome| Ridden {
                                    bike: job.bike,
                                    outcome,
                                })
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

impl Drop for Pool {
    fn drop(&mut self) {
        self.tx.take();
        for w in self.workers.drain(..) {
            let _ = w.join();
        }
    }
}
