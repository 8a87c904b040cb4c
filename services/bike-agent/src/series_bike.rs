//! A simulated series-hybrid (chainless) bike: rides on ems-core's
//! [`SeriesRide`] (speed regulator, battery circuit, heart rate), idles on
//! the battery of Eq. (4) drawing the idle load. The counterpart of
//! [`crate::hal::SimulatedBike`] for a bike registered as `"series"`.

use crate::hal::{ControlClock, GeneratorDriver, SeriesSensorBus};
use ems_core::error::{ParamError, check_range};
use ems_core::params::LoadParams;
use ems_core::series::SeriesParams;
use ems_core::series::ride::{SeriesRide, SeriesRideConfig, SeriesRideSummary, parked_soc};
use ems_core::series::system::SeriesRideSensors;

/// A series bike whose physics is simulated.
#[derive(Debug, Clone)]
pub struct SimulatedSeriesBike {
    params: SeriesParams,
    /// Power drawn while parked, W (the fleet's P_idle: the series paper
    /// gives none, and the bike's electronics are the same box).
    idle_w: f64,
    soc: f64,
    ride: Option<SeriesRide>,
    gen_request_w: f64,
}

impl SimulatedSeriesBike {
    /// A parked bike at `soc`, drawing the fleet's idle load when parked.
    pub fn new(params: SeriesParams, soc: f64) -> Result<Self, ParamError> {
        params.validate()?;
        check_range("bike.soc", soc, 0.0, 1.0)?;
        Ok(Self {
            params,
            idle_w: LoadParams::default().idle_w,
            soc,
            ride: None,
            gen_request_w: 0.0,
        })
    }

    /// State of charge now.
    pub fn soc(&self) -> f64 {
        match &self.ride {
            Some(r) => r.soc(),
            None => self.soc,
        }
    }

    /// The bike's parameters.
    pub fn params(&self) -> &SeriesParams {
        &self.params
    }

    /// Start a ride: `cfg.params` and `cfg.soc_start` are taken from this bike.
    pub fn start_ride(&mut self, mut cfg: SeriesRideConfig) -> Result<(), ParamError> {
        cfg.params = self.params;
        cfg.soc_start = self.soc;
        self.ride = Some(SeriesRide::new(&cfg)?);
        self.gen_request_w = 0.0;
        Ok(())
    }

    /// Whether a ride is under way.
    pub fn riding(&self) -> bool {
        self.ride.is_some()
    }

    /// End the ride (the rider locked the bike) and return its totals.
    pub fn finish_ride(&mut self) -> Option<SeriesRideSummary> {
        let ride = self.ride.take()?;
        let summary = ride.summary();
        self.soc = summary.soc_end;
        Some(summary)
    }

    /// Stand idle for `dt_s` seconds, drawing the idle load.
    pub fn idle(&mut self, dt_s: f64) {
        if self.ride.is_none() && dt_s > 0.0 {
            self.soc = parked_soc(&self.params, self.soc, self.idle_w, dt_s);
        }
    }
}

impl SeriesSensorBus for SimulatedSeriesBike {
    fn read_series(&mut self) -> SeriesRideSensors {
        match &self.ride {
            Some(r) => r.sensors(),
            None => SeriesRideSensors {
                soc: self.soc,
                hr_bpm: self.params.hr_base_bpm,
                ..SeriesRideSensors::default()
            },
        }
    }
}

impl GeneratorDriver for SimulatedSeriesBike {
    fn apply_gen_power(&mut self, gen_power_w: f64) {
        self.gen_request_w = gen_power_w;
    }
}

impl ControlClock for SimulatedSeriesBike {
    fn wait_tick(&mut self) -> bool {
        let Some(ride) = self.ride.as_mut() else {
            return false;
        };
        let _ = ride.step(self.gen_request_w);
        !ride.is_finished()
    }

    fn period_s(&self) -> f64 {
        self.ride.as_ref().map(|r| r.dt_s()).unwrap_or(0.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ems_core::rider::RiderType;

    #[test]
    fn idle_drains_the_idle_load_through_the_battery_circuit() {
        let p = SeriesParams::default();
        let mut b = SimulatedSeriesBike::new(p, 0.6).unwrap();
        b.idle(86_400.0);
        // 0.3 W for a day is 25.9 kJ; at v_oc(0.6) = 40 V out of 10 Ah
        // that is 1.8 % of charge.
        let expected = 0.3 * 86_400.0 / (p.ocv_v(0.6) * p.capacity_c());
        // (v_oc falls by 0.1 V over the day: within 0.5 %.)
        assert!(
            (0.6 - b.soc() - expected).abs() < 0.005 * expected,
            "{}",
            b.soc()
        );
    }

    #[test]
    fn a_ride_starts_from_the_bikes_charge_and_leaves_it_there() {
        let mut b = SimulatedSeriesBike::new(SeriesParams::default(), 0.7).unwrap();
        b.start_ride(SeriesRideConfig::new(RiderType::Fit, 120.0, 1))
            .unwrap();
        let mut n = 0;
        while b.wait_tick() {
            n += 1;
        }
        let s = b.finish_ride().unwrap();
        assert_eq!(s.soc_start, 0.7);
        assert!(n > 1000 && s.soc_end < 0.7, "{n} {s:?}");
        assert_eq!(b.soc(), s.soc_end);
        assert!(!b.riding());
    }
}
