//! Watchdogs of the rt thread (ARCHITECTURE.md "Watchdogs"; issue 6): UGV feedback age, arm state
//! age, camera frame age (time a requested capture is outstanding) and planner job age (time the
//! oldest submitted job is outstanding). Each has a configured limit; a trip is reported once and
//! the mission reacts with SafeStop (zero UGV motion + arm `StopAndClearBuffer`).

use std::time::Duration;

/// Limits (from config). `None` disables a watchdog.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WatchdogLimits {
    pub ugv_feedback: Option<Duration>,
    pub arm_state: Option<Duration>,
    pub camera_frame: Option<Duration>,
    pub planner_job: Option<Duration>,
}

/// Which watchdog fired and how old the datum was.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum WatchdogTrip {
    UgvFeedback {
        age_ms: u64,
    },
    ArmState {
        age_ms: u64,
    },
    CameraFrame {
        age_ms: u64,
    },
    PlannerJob {
        age_ms: u64,
    },
    /// No sample ever arrived within the limit after start.
    UgvNeverSeen,
    ArmNeverSeen,
}

/// What the watchdog looks at in one tick.
#[derive(Clone, Copy, Debug, Default)]
pub struct WatchInputs {
    pub ugv_stamp: Option<Duration>,
    pub arm_stamp: Option<Duration>,
    /// Submit time of the outstanding capture, if any.
    pub capture_since: Option<Duration>,
    /// Submit time of the oldest outstanding planner job, if any.
    pub job_since: Option<Duration>,
}

fn age(now: Duration, t: Duration) -> Duration {
    now.checked_sub(t).unwrap_or_default()
}

/// The watchdog set.
#[derive(Clone, Copy, Debug)]
pub struct Watchdogs {
    pub limits: WatchdogLimits,
    started: Duration,
}

impl Watchdogs {
    pub fn new(limits: WatchdogLimits, started: Duration) -> Self {
        Watchdogs { limits, started }
    }

    /// First tripped watchdog at `now`, if any.
    pub fn check(&self, now: Duration, w: &WatchInputs) -> Option<WatchdogTrip> {
        let ms = |d: Duration| d.as_millis() as u64;
        if let Some(lim) = self.limits.ugv_feedback {
            match w.ugv_stamp {
                Some(t) if age(now, t) > lim => {
                    return Some(WatchdogTrip::UgvFeedback {
                        age_ms: ms(age(now, t)),
                    })
                }
                None if age(now, self.started) > lim => return Some(WatchdogTrip::UgvNeverSeen),
                _ => {}
            }
        }
        if let Some(lim) = self.limits.arm_state {
            match w.arm_stamp {
                Some(t) if age(now, t) > lim => {
                    return Some(WatchdogTrip::ArmState {
                        age_ms: ms(age(now, t)),
                    })
                }
                None if age(now, self.started) > lim => return Some(WatchdogTrip::ArmNeverSeen),
                _ => {}
            }
        }
        if let (Some(lim), Some(t)) = (self.limits.camera_frame, w.capture_since) {
            if age(now, t) > lim {
                return Some(WatchdogTrip::CameraFrame {
                    age_ms: ms(age(now, t)),
                });
            }
        }
        if let (Some(lim), Some(t)) = (self.limits.planner_job, w.job_since) {
            if age(now, t) > lim {
                return Some(WatchdogTrip::PlannerJob {
                    age_ms: ms(age(now, t)),
                });
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_watchdog_trips_past_its_limit_only() {
        let ms = Duration::from_millis;
        let w = Watchdogs::new(
            WatchdogLimits {
                ugv_feedback: Some(ms(100)),
                arm_state: Some(ms(50)),
                camera_frame: Some(ms(500)),
                planner_job: Some(ms(1000)),
            },
            ms(0),
        );
        let fresh = WatchInputs {
            ugv_stamp: Some(ms(990)),
            arm_stamp: Some(ms(990)),
            capture_since: Some(ms(600)),
            job_since: Some(ms(100)),
        };
        assert_eq!(w.check(ms(1000), &fresh), None);
        let mut i = fresh;
        i.ugv_stamp = Some(ms(800));
        assert_eq!(
            w.check(ms(1000), &i),
            Some(WatchdogTrip::UgvFeedback { age_ms: 200 })
        );
        let mut i = fresh;
        i.arm_stamp = None;
        assert_eq!(w.check(ms(1000), &i), Some(WatchdogTrip::ArmNeverSeen));
        let mut i = fresh;
        i.capture_since = Some(ms(400));
        assert_eq!(
            w.check(ms(1000), &i),
            Some(WatchdogTrip::CameraFrame { age_ms: 600 })
        );
        assert_eq!(
            w.check(ms(1200), &fresh),
            Some(WatchdogTrip::UgvFeedback { age_ms: 210 })
        );
    }
}
