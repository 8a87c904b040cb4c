//! fleetd's configuration: one typed struct loaded from the environment.
//!
//! Every variable, with its default:
//!
//! | variable | default | meaning |
//! | --- | --- | --- |
//! | `DATABASE_URL` | `sqlite://sustain.db` | `sqlite://PATH` (created if missing, WAL) or `postgres://…` |
//! | `BIND` | `127.0.0.1:8080` | listen address; port 0 picks a free port (the bound address is logged) |
//! | `PUBLIC_URL` | `http://<BIND>` | base of the absolute URLs in GBFS feeds |
//! | `LOG_FORMAT` | `text` | `text` or `json` (one JSON object per line on stderr) |
//! | `RESERVATION_TTL_S` | `900` | a reservation not unlocked within this time expires |
//! | `LOST_CONTACT_AFTER_S` | `14400` | an active rental with no lock report after this becomes `lost_contact` |
//! | `SWEEP_INTERVAL_S` | `5` | how often (real seconds) expiries and lost contacts are swept |
//! | `LONG_POLL_MAX_S` | `25` | longest wait of `GET /v1/bikes/{id}/commands` |
//! | `REQUEST_TIMEOUT_S` | `30` | whole-request timeout (above the long-poll maximum) |
//! | `MAX_BODY_BYTES` | `262144` | request body limit (GPX routes fit) |
//! | `CLOCK` | `system` | `system`, or `manual` (simulated time, driven through `PUT /v1/clock`) |
//! | `CLOCK_START` | now | RFC 3339 start of the manual clock |
//! | `STATS_MIN_RENTALS` | `20` | completed rentals needed before measured fleet statistics replace the defaults |
//! | `STATS_WINDOW_S` | `604800` | window of bike-reported ride times the fleet statistics use |
//! | `STATS_CACHE_S` | `300` | how long (on fleetd's clock) computed fleet statistics are reused |
//! | `LOW_SOC` | `0.2` | "bikes at risk" threshold and `battery_low` event level |
//! | `CHARGED_SOC` | `0.8` | `battery_charged` event level |
//! | `SOC_CORRECTION_GAIN` | `0.25` | K of the per-bike correction of the fleet goal (0 turns it off; DESIGN.md "Settled readings") |
//! | `NEARBY_NEED_BONUS_M` | `300` | how many metres of walking a fully needy bike is worth in the nearby ranking |
//! | `VEHICLE_MAX_RANGE_M` | `60000` | fallback GBFS max_range_meters when ems-core's range estimate fails |
//! | `GBFS_SYSTEM_ID` | `sustain` | GBFS `system_id` |
//! | `GBFS_NAME` | `sustain e-bikes` | GBFS system name |
//! | `GBFS_LANGUAGE` | `en` | the feeds' language |
//! | `GBFS_TIMEZONE` | `Etc/UTC` | IANA time zone of the system |
//! | `GBFS_OPENING_HOURS` | `24/7` | OSM opening hours |
//! | `GBFS_EMAIL` | `operator@example.org` | feed contact e-mail |
//! | `GBFS_TTL_S` | `60` | `ttl` of the feeds |
//! | `GBFS_CACHE_S` | `1` | longest time (real seconds) this process serves a rendered `vehicle_status`, or the fleet gauges of `/metrics`, again; its own writes refresh them at once (0: every request reads the database) |
//! | `DASHBOARD_REFRESH_S` | `10` | how often the dashboard reloads itself |
//! | `PLAN_MAX_DISTANCE_M` | `5000` | longest ride `POST /v1/plans` and routed reservations with elevations plan (planner time grows with distance) |
//! | `PLAN_EXACT_MAX_DURATION_S` | `600` | longest time budget `POST /v1/plans` computes the exact optimum for (`exact: true`; its cost grows with the duration, not the distance) |
//! | `PLAN_CONCURRENCY` | `2` | plans computed at once per process; more get 503 with `Retry-After` |
//! | `TOKEN_CACHE_TTL_S` | `5` | how long a process trusts a token it looked up (0: every request reads the database); a token revoked through another replica or the CLI stops working here within this time |

use std::net::SocketAddr;
use std::time::Duration;

use chrono::{DateTime, Utc};

/// Which clock fleetd runs on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ClockMode {
    /// The system's wall clock.
    System,
    /// A manual clock starting at the given instant, moved by `PUT /v1/clock`.
    Manual(DateTime<Utc>),
}

/// GBFS system information.
#[derive(Debug, Clone, PartialEq)]
pub struct GbfsConfig {
    /// `system_id`.
    pub system_id: String,
    /// Localised name (in `language`).
    pub name: String,
    /// Feed language (BCP 47).
    pub language: String,
    /// IANA time zone.
    pub timezone: String,
    /// OSM opening hours.
    pub opening_hours: String,
    /// Contact e-mail.
    pub email: String,
    /// `ttl`, seconds.
    pub ttl_s: u32,
    /// `GBFS_CACHE_S` (`gbfs::cache`).
    pub cache: Duration,
    /// Declared assisted range of a fully charged bike, m.
    pub vehicle_max_range_m: f64,
}

/// The whole configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// `DATABASE_URL`.
    pub database_url: String,
    /// `BIND`.
    pub bind: SocketAddr,
    /// `PUBLIC_URL` (no trailing slash); `None`: derived from the bound address.
    pub public_url: Option<String>,
    /// `LOG_FORMAT=json`.
    pub log_json: bool,
    /// `RESERVATION_TTL_S`.
    pub reservation_ttl: Duration,
    /// `LOST_CONTACT_AFTER_S`.
    pub lost_contact_after: Duration,
    /// `SWEEP_INTERVAL_S`.
    pub sweep_interval: Duration,
    /// `LONG_POLL_MAX_S`.
    pub long_poll_max: Duration,
    /// `REQUEST_TIMEOUT_S`.
    pub request_timeout: Duration,
    /// `MAX_BODY_BYTES`.
    pub max_body_bytes: usize,
    /// `CLOCK`, `CLOCK_START`.
    pub clock: ClockMode,
    /// `STATS_MIN_RENTALS`.
    pub stats_min_rentals: u32,
    /// `STATS_WINDOW_S`.
    pub stats_window: Duration,
    /// `STATS_CACHE_S`.
    pub stats_cache: Duration,
    /// `LOW_SOC`.
    pub low_soc: f64,
    /// `CHARGED_SOC`.
    pub charged_soc: f64,
    /// `SOC_CORRECTION_GAIN`: K of the per-bike correction, dimensionless, ≥ 0.
    pub soc_correction_gain: f64,
    /// `NEARBY_NEED_BONUS_M`.
    pub nearby_need_bonus_m: f64,
    /// `DASHBOARD_REFRESH_S`.
    pub dashboard_refresh_s: u32,
    /// `PLAN_MAX_DISTANCE_M`: the longest distance a plan may imply, m.
    pub plan_max_distance_m: f64,
    /// `PLAN_EXACT_MAX_DURATION_S`.
    pub plan_exact_max_duration: Duration,
    /// `PLAN_CONCURRENCY`: plans at once per process (≥ 1).
    pub plan_concurrency: usize,
    /// `TOKEN_CACHE_TTL_S`: the longest a looked-up token is trusted without reading the database.
    pub token_cache_ttl: Duration,
    /// GBFS settings.
    pub gbfs: GbfsConfig,
}

/// A variable had a value fleetd cannot use.
#[derive(Debug, thiserror::Error)]
#[error("{var}: {reason} (got {value:?})")]
pub struct ConfigError {
    /// Variable name.
    pub var: &'static str,
    /// Its value.
    pub value: String,
    /// What is wrong.
    pub reason: &'static str,
}

impl Default for Config {
    fn default() -> Self {
        Self::from_lookup(|_| None).expect("defaults are valid")
    }
}

impl Config {
    /// Load from the process environment.
    pub fn from_env() -> Result<Self, ConfigError> {
        Self::from_lookup(|k| std::env::var(k).ok())
    }

    /// Load from any key lookup (tests pass a map).
    pub fn from_lookup(get: impl Fn(&str) -> Option<String>) -> Result<Self, ConfigError> {
        let s = |k: &str, d: &str| {
            get(k)
                .filter(|v| !v.is_empty())
                .unwrap_or_else(|| d.to_owned())
        };
        fn num<T: std::str::FromStr>(var: &'static str, v: String) -> Result<T, ConfigError> {
            v.trim().parse().map_err(|_| ConfigError {
                var,
                value: v,
                reason: "not a number",
            })
        }
        let secs = |var: &'static str, d: &str| -> Result<Duration, ConfigError> {
            let v: f64 = num(var, s(var, d))?;
            if !(0.0..1e9).contains(&v) {
                return Err(ConfigError {
                    var,
                    value: v.to_string(),
                    reason: "must be a non-negative number of seconds",
                });
            }
            Ok(Duration::from_secs_f64(v))
        };
        let frac = |var: &'static str, d: &str| -> Result<f64, ConfigError> {
            let v: f64 = num(var, s(var, d))?;
            if !(0.0..=1.0).contains(&v) {
                return Err(ConfigError {
                    var,
                    value: v.to_string(),
                    reason: "must be a fraction in 0..1",
                });
            }
            Ok(v)
        };
        let bind_s = s("BIND", "127.0.0.1:8080");
        let bind = bind_s.parse().map_err(|_| ConfigError {
            var: "BIND",
            value: bind_s.clone(),
            reason: "not a socket address like 127.0.0.1:8080",
        })?;
        let log = s("LOG_FORMAT", "text");
        let log_json = match log.as_str() {
            "text" => false,
            "json" => true,
            _ => {
                return Err(ConfigError {
                    var: "LOG_FORMAT",
                    value: log,
                    reason: "must be text or json",
                });
            }
        };
        let clock = match s("CLOCK", "system").as_str() {
            "system" => ClockMode::System,
            "manual" => {
                let start = match get("CLOCK_START").filter(|v| !v.is_empty()) {
                    None => Utc::now(),
                    Some(v) => DateTime::parse_from_rfc3339(&v)
                        .map_err(|_| ConfigError {
                            var: "CLOCK_START",
                            value: v.clone(),
                            reason: "not an RFC 3339 time",
                        })?
                        .with_timezone(&Utc),
                };
                ClockMode::Manual(start)
            }
            other => {
                return Err(ConfigError {
                    var: "CLOCK",
                    value: other.to_owned(),
                    reason: "must be system or manual",
                });
            }
        };
        let public_url = get("PUBLIC_URL")
            .filter(|v| !v.is_empty())
            .map(|v| v.trim_end_matches('/').to_owned());
        if let Some(u) = &public_url {
            if !(u.starts_with("http://") || u.starts_with("https://")) {
                return Err(ConfigError {
                    var: "PUBLIC_URL",
                    value: u.clone(),
                    reason: "must be an absolute http(s) URL",
                });
            }
        }
        let long_poll_max = secs("LONG_POLL_MAX_S", "25")?;
        let request_timeout = secs("REQUEST_TIMEOUT_S", "30")?;
        if request_timeout <= long_poll_max {
            return Err(ConfigError {
                var: "REQUEST_TIMEOUT_S",
                value: request_timeout.as_secs_f64().to_string(),
                reason: "must exceed LONG_POLL_MAX_S, or long polls would time out",
            });
        }
        let max_range: f64 = num("VEHICLE_MAX_RANGE_M", s("VEHICLE_MAX_RANGE_M", "60000"))?;
        if !(max_range.is_finite() && max_range > 0.0) {
            return Err(ConfigError {
                var: "VEHICLE_MAX_RANGE_M",
                value: max_range.to_string(),
                reason: "must be a positive number of metres",
            });
        }
        Ok(Self {
            database_url: s("DATABASE_URL", "sqlite://sustain.db"),
            bind,
            public_url,
            log_json,
            reservation_ttl: secs("RESERVATION_TTL_S", "900")?,
            lost_contact_after: secs("LOST_CONTACT_AFTER_S", "14400")?,
            sweep_interval: secs("SWEEP_INTERVAL_S", "5")?.max(Duration::from_millis(10)),
            long_poll_max,
            request_timeout,
            max_body_bytes: num("MAX_BODY_BYTES", s("MAX_BODY_BYTES", "262144"))?,
            clock,
            stats_min_rentals: num("STATS_MIN_RENTALS", s("STATS_MIN_RENTALS", "20"))?,
            stats_window: secs("STATS_WINDOW_S", "604800")?,
            stats_cache: secs("STATS_CACHE_S", "300")?,
            low_soc: frac("LOW_SOC", "0.2")?,
            charged_soc: frac("CHARGED_SOC", "0.8")?,
            soc_correction_gain: {
                let k: f64 = num("SOC_CORRECTION_GAIN", s("SOC_CORRECTION_GAIN", "0.25"))?;
                if !(k.is_finite() && (0.0..=10.0).contains(&k)) {
                    return Err(ConfigError {
                        var: "SOC_CORRECTION_GAIN",
                        value: k.to_string(),
                        reason: "must be a number in 0..=10",
                    });
                }
                k
            },
            nearby_need_bonus_m: num("NEARBY_NEED_BONUS_M", s("NEARBY_NEED_BONUS_M", "300"))?,
            dashboard_refresh_s: num("DASHBOARD_REFRESH_S", s("DASHBOARD_REFRESH_S", "10"))?,
            token_cache_ttl: secs("TOKEN_CACHE_TTL_S", "5")?,
            plan_max_distance_m: {
                let m: f64 = num("PLAN_MAX_DISTANCE_M", s("PLAN_MAX_DISTANCE_M", "5000"))?;
                if !(m.is_finite() && m > 0.0) {
                    return Err(ConfigError {
                        var: "PLAN_MAX_DISTANCE_M",
                        value: m.to_string(),
                        reason: "must be a positive number of metres",
                    });
                }
                m
            },
            plan_exact_max_duration: secs("PLAN_EXACT_MAX_DURATION_S", "600")?,
            plan_concurrency: num::<usize>("PLAN_CONCURRENCY", s("PLAN_CONCURRENCY", "2"))?.max(1),
            gbfs: GbfsConfig {
                system_id: s("GBFS_SYSTEM_ID", "sustain"),
                name: s("GBFS_NAME", "sustain e-bikes"),
                language: s("GBFS_LANGUAGE", "en"),
                timezone: s("GBFS_TIMEZONE", "Etc/UTC"),
                opening_hours: s("GBFS_OPENING_HOURS", "24/7"),
                email: s("GBFS_EMAIL", "operator@example.org"),
                ttl_s: num("GBFS_TTL_S", s("GBFS_TTL_S", "60"))?,
                cache: secs("GBFS_CACHE_S", "1")?,
                vehicle_max_range_m: max_range,
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_the_documented_table() {
        let c = Config::default();
        assert_eq!(c.database_url, "sqlite://sustain.db");
        assert_eq!(c.bind.to_string(), "127.0.0.1:8080");
        assert_eq!(c.reservation_ttl, Duration::from_secs(900));
        assert_eq!(c.clock, ClockMode::System);
        assert!(!c.log_json);
        assert_eq!(c.soc_correction_gain, 0.25);
    }

    #[test]
    fn rejects_bad_values_naming_the_variable() {
        let e = Config::from_lookup(|k| (k == "LOW_SOC").then(|| "1.5".to_owned())).unwrap_err();
        assert_eq!(e.var, "LOW_SOC");
        let e = Config::from_lookup(|k| (k == "BIND").then(|| "nope".to_owned())).unwrap_err();
        assert_eq!(e.var, "BIND");
        let e = Config::from_lookup(|k| (k == "CLOCK").then(|| "sundial".to_owned())).unwrap_err();
        assert_eq!(e.var, "CLOCK");
        for bad in ["-0.1", "NaN", "inf"] {
            let e = Config::from_lookup(|k| (k == "SOC_CORRECTION_GAIN").then(|| bad.to_owned()))
                .unwrap_err();
            assert_eq!(e.var, "SOC_CORRECTION_GAIN");
        }
        let c =
            Config::from_lookup(|k| (k == "SOC_CORRECTION_GAIN").then(|| "0".to_owned())).unwrap();
        assert_eq!(c.soc_correction_gain, 0.0);
    }
}
