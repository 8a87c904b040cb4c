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
use bike_agent::hal::{ControlClock, MotorDriver, SensorBus, SimulatedBike};
use bike_agent::runtime::{RuntimeStats, run_ride};
use bike_agent::session::{Assist, RideOutcome, SessionError};
use ems_core::controller::{ConventionalAssist, MotorCommand, MotorController, Sensors};
use ems_core::ems::{Ems, RideSetpoint};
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

/// What a ride produced, with the lowest charge the bike had during it.
#[derive(Debug)]
pub struct Ridden {
    /// The bike after the ride.
    pub bike: SimulatedBike,
    /// The ride's totals, the EMS's summary and the runtime's counters.
    pub outcome: RideOutcome,
    /// Lowest SoC at any control tick of the ride, its start and end
    /// included. A climb can drain the battery below both ends of a ride that
    /// regenerates it back before the lock, and the fleet's `soc_min` and
    /// "ever below 5 %" are about the battery, not its value at unlock and lock.
    pub soc_min: f64,
}

/// The bike after the ride and what the ride produced.
pub type Done = Result<Ridden, String>;

/// A simulated bike whose control loop also records its lowest charge.
///
/// ems-core's `RideSummary` and bike-agent's `RideOutcome` carry the SoC at
/// unlock and at lock only, so the minimum is taken here, at each tick of
/// the runtime's loop, by wrapping the hardware it drives (the loop and the
/// bike are bike-agent's own, unchanged).
struct MinSocBike<'a> {
    bike: &'a mut SimulatedBike,
    soc_min: f64,
}

impl SensorBus for MinSocBike<'_> {
    fn read(&mut self) -> Sensors {
        self.bike.read()
    }
}

impl MotorDriver for MinSocBike<'_> {
    fn apply(&mut self, command: MotorCommand) {
        self.bike.apply(command);
    }
}

impl ControlClock for MinSocBike<'_> {
    fn wait_tick(&mut self) -> bool {
        let more = self.bike.wait_tick();
        self.soc_min = self.soc_min.min(self.bike.soc());
        more
    }

    fn period_s(&self) -> f64 {
        self.bike.period_s()
    }
}

/// Run `controller` over the ride started on `bike`; the runtime's counters
/// and the lowest SoC of the ride.
fn run_tracking_min<C: MotorController + ?Sized>(
    controller: &mut C,
    bike: &mut SimulatedBike,
) -> (RuntimeStats, f64) {
    let mut tracked = MinSocBike {
        soc_min: bike.soc(),
        bike,
    };
    let stats = run_ride(controller, &mut tracked);
    (stats, tracked.soc_min)
}

/// Ride `cfg` on `bike` with the chosen assist (the EMS built from
/// `setpoint`): bike-agent's `session::ride_bike`, the same controllers and
/// the same loop, plus the ride's lowest SoC.
pub fn ride_bike_tracking_min(
    bike: &mut SimulatedBike,
    setpoint: &RideSetpoint,
    cfg: RideConfig,
    assist: Assist,
) -> Result<(RideOutcome, f64), SessionError> {
    bike.start_ride(cfg)?;
    let (runtime, ems, soc_min) = match assist {
        Assist::Ems => {
            let mut ems = Ems::from_setpoint(setpoint, *bike.params())?;
            let (stats, min) = run_tracking_min(&mut ems, bike);
            (stats, Some(ems.finish()), min)
        }
        Assist::Conventional => {
            let mut c = ConventionalAssist::new(*bike.params());
            let (stats, min) = run_tracking_min(&mut c, bike);
            (stats, None, min)
        }
    };
    let ride = bike.finish_ride().expect("a ride was started above");
    let soc_min = soc_min.min(ride.soc_start).min(ride.soc_end);
    Ok((RideOutcome { ride, ems, runtime }, soc_min))
}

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
                            let out = ride_bike_tracking_min(
                                &mut job.bike,
                                &job.setpoint,
                                job.ride,
                                job.assist,
                            )
                            .map(|(outcome, soc_min)| Ridden {
                                bike: job.bike,
                                outcome,
                                soc_min,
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

#[cfg(test)]
mod tests {
    use super::*;
    use bike_agent::session::ride_bike;
    use ems_core::ems::profile::Profile;
    use ems_core::ems::{SetpointInput, compute_setpoint};
    use ems_core::params::BikeParams;
    use ems_core::rider::RiderType;

    /// Full assistance for the first half of the ride, regeneration for the
    /// second: the battery dips and comes back up.
    struct DipThenRecover {
        half_s: f64,
        t_s: f64,
    }

    impl MotorController for DipThenRecover {
        fn step(&mut self, _s: &Sensors, dt: f64) -> MotorCommand {
            self.t_s += dt;
            MotorCommand {
                current_a: if self.t_s < self.half_s { 15.0 } else { -8.0 },
            }
        }
    }

    #[test]
    fn a_ride_that_dips_and_recovers_reports_its_minimum_at_the_dip() {
        let cfg = RideConfig::new(RiderType::Athletic, 1200.0, 3);
        let mut bike = SimulatedBike::new(BikeParams::default(), 0.5).unwrap();
        bike.start_ride(cfg).unwrap();
        let (_, soc_min) = run_tracking_min(
            &mut DipThenRecover {
                half_s: 600.0,
                t_s: 0.0,
            },
            &mut bike,
        );
        let s = bike.finish_ride().unwrap();
        assert!(
            s.soc_end > soc_min + 0.005,
            "no recovery: {s:?} min {soc_min}"
        );
        assert!(
            soc_min < s.soc_start.min(s.soc_end) - 0.005,
            "the dip is missed: start {} end {} min {soc_min}",
            s.soc_start,
            s.soc_end
        );
    }

    #[test]
    fn tracking_the_minimum_leaves_the_ride_as_bike_agent_rides_it() {
        let cfg = RideConfig::new(RiderType::Fit, 300.0, 9);
        let setpoint = compute_setpoint(&SetpointInput::new(
            Profile::default_for(RiderType::Fit),
            0.6,
        ))
        .unwrap();
        for assist in [Assist::Ems, Assist::Conventional] {
            let mut a = SimulatedBike::new(BikeParams::default(), 0.6).unwrap();
            let mut b = a.clone();
            let (tracked, soc_min) =
                ride_bike_tracking_min(&mut a, &setpoint, cfg, assist).unwrap();
            let plain = ride_bike(&mut b, &setpoint, cfg, assist).unwrap();
            assert_eq!(tracked.ride, plain.ride);
            assert_eq!(tracked.runtime.ticks, plain.runtime.ticks);
            assert!(soc_min <= tracked.ride.soc_start.min(tracked.ride.soc_end));
        }
    }
}
