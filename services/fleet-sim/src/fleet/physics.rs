//! Ride physics on worker threads.
//!
//! A ride's physics (trip, rider, plant and EMS at the plant rate, on a
//! parallel or a series bike alike) depends only on what is known when the
//! bike unlocks: the bike's state, the set-point fleetd sent and the ride's
//! seed. So the event loop hands it to
//! this pool the moment the ride starts and goes on with other events; it
//! needs the result only when the ride can have ended. Every ride gives the
//! same result on any thread, so the run does not depend on the number of
//! workers, only its wall time does.

use super::bikes::{Bike, Outcome, Setpoint};
use super::cores::Cores;
use bike_agent::session::{Assist, Trip, ride_bike, ride_series_bike};
use ems_core::ride::RideConfig;
use ems_core::series::ride::SeriesRideConfig;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use tokio::sync::oneshot;

/// One ride to simulate, on a bike of either type.
#[derive(Debug)]
pub struct Job {
    /// The bike (moved to the worker and back).
    pub bike: Bike,
    /// The set-point of the unlock command, in the bike type's form.
    pub setpoint: Setpoint,
    /// The trip: who rides, for how long, drawn how.
    pub trip: Trip,
    /// The controller.
    pub assist: Assist,
}

impl Job {
    /// Ride it: bike-agent's ride of the bike's type (`ride_bike` on the
    /// parallel EMS, `ride_series_bike` on π_s), on the trip the rider's
    /// type, duration and seed draw. A function of the job alone, so any
    /// worker gives the same result.
    pub fn ride(self) -> Done {
        let Trip {
            rider,
            duration_s,
            seed,
            rate_hz,
        } = self.trip;
        match (self.bike, self.setpoint) {
            (Bike::Parallel(mut bike), Setpoint::Parallel(sp)) => {
                let mut cfg = RideConfig::new(rider, duration_s, seed);
                cfg.rate_hz = rate_hz;
                let outcome = ride_bike(&mut bike, &sp, cfg, self.assist);
                outcome
                    .map(|o| Ridden {
                        bike: Bike::Parallel(bike),
                        outcome: Outcome::Parallel(o),
                    })
                    .map_err(|e| e.to_string())
            }
            (Bike::Series(mut bike), Setpoint::Series(sp)) => {
                let mut cfg = SeriesRideConfig::new(rider, duration_s, seed);
                cfg.rate_hz = rate_hz;
                let outcome = ride_series_bike(&mut bike, &sp, cfg, self.assist);
                outcome
                    .map(|o| Ridden {
                        bike: Bike::Series(bike),
                        outcome: Outcome::Series(o),
                    })
                    .map_err(|e| e.to_string())
            }
            _ => Err("the unlock command's set-point is for the other bike type".into()),
        }
    }
}

/// What a ride produced.
#[derive(Debug)]
pub struct Ridden {
    /// The bike after the ride.
    pub bike: Bike,
    /// The ride's totals (its lowest SoC included: [`Outcome::soc_min`]),
    /// the EMS's summary and the runtime's counters.
    pub outcome: Outcome,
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
                            let Ok((job, reply)) = task else { return };
                            let _ = reply.send(job.ride());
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
